//! Transform stage: frames → model inputs → audio aligned to control time.

pub mod frames;
