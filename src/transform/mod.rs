//! Transform stage: frames → model inputs → audio aligned to control time.

pub mod align;
pub mod frame_prep;
pub mod frames;
pub mod impacts;
pub mod onsets;
pub mod pack;
pub mod runtime;
pub mod sync_model;
pub mod sync_pool;
pub mod synccheck;
pub mod synth;
