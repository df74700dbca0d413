//! What a build tells whoever watches it: amounts of work, and the progress callbacks the
//! phases call (a room below them all, so that no phase imports the folder that runs it).

use std::path::Path;

use crate::pipeline::plan::WorkUnit;

/// An amount of build work, counted three ways (as planned, so it sums to the plan's figures).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Work {
    pub episodes: u64,
    pub steps: u64,
    /// Audio samples at 16 kHz.
    pub samples: u64,
}

impl Work {
    pub fn of_units<'a>(units: impl IntoIterator<Item = &'a WorkUnit>) -> Work {
        units.into_iter().fold(Work::default(), |w, u| Work {
            episodes: w.episodes + 1,
            steps: w.steps + u.num_steps,
            samples: w.samples + u.num_samples,
        })
    }
}

/// Progress callbacks.
pub trait Progress: Sync {
    /// Once, before any `done`: this process's share of the plan, and the part of it that
    /// finished shards (kept on resume) already hold.
    fn begin(&self, _share: Work, _kept: Work) {}
    /// One episode is done, written or skipped.
    fn done(&self, _work: Work) {}
    /// Finished shards are about to be checked against their receipts (hashing every file).
    fn checking(&self, _shards: usize) {}
    /// One shard is checked, whatever the outcome.
    fn checked(&self) {}
    /// Another build of this plan holds the tree's lock (`lock`): this one waits for it.
    fn waiting(&self, _lock: &Path) {}
}

impl Progress for () {}
