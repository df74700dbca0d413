//! Source stage: TFDS/RLDS builds on disk → episodes.

pub mod example;
pub mod features;
pub mod registry;
pub mod remote;
pub mod shard;
pub mod skim;
pub mod tfds;
pub mod tfrecord;
