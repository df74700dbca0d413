//! Sink stage: what the build writes (RLDS/TFDS builds so far).

pub mod atomic;
pub mod dataset;
pub mod parquet;
pub mod rlds;
pub mod wav;
