//! How planned units are numbered and cut into output shards.

use super::data::{ShardPlan, WorkUnit};

/// Default target shard size: a few hundred MB keeps files easy to move and row groups
/// (one episode each) far below the 300 MB the HF viewer accepts.
pub const DEFAULT_SHARD_MB: f64 = 256.0;

/// Default most episodes per shard. The Parquet writer keeps ~38 KB of metadata per episode
/// (a row group in each file) until the shard closes: 128 bound that to ~5 MB, where 256 MB
/// of small episodes (64x64 Bridge frames are ~130 KB an episode) would hold ~2000 of them.
/// Real OXE episodes reach 256 MB first.
pub const DEFAULT_SHARD_EPISODES: u64 = 128;

/// Numbers units and cuts them into shards in plan order, one unit at a time: a new shard
/// when the dataset changes or the estimate would pass the target. A pure function of the
/// plan.
pub(super) struct ShardAssigner {
    target: u64,
    max_episodes: u64,
    pub(super) shards: Vec<ShardPlan>,
    /// Estimated bytes of the last shard.
    size: u64,
    /// Units and steps numbered so far.
    next: usize,
    step: u64,
}

impl ShardAssigner {
    pub(super) fn new(target: u64, max_episodes: u64) -> ShardAssigner {
        ShardAssigner {
            target,
            max_episodes,
            shards: Vec::new(),
            size: 0,
            next: 0,
            step: 0,
        }
    }

    pub(super) fn assign(&mut self, mut u: WorkUnit) -> WorkUnit {
        let i = self.next;
        u.episode_index = i as u64;
        u.first_step_index = self.step;
        self.step += u.num_steps;
        self.next += 1;
        let est = u.record_bytes + 4 * u.num_samples;
        let new_shard = match self.shards.last() {
            None => true,
            Some(last) => {
                last.dataset != u.dataset
                    || (self.size > 0 && self.size + est > self.target)
                    || last.units.len() as u64 >= self.max_episodes
            }
        };
        if new_shard {
            // A dataset's units come together, so its shards follow one another.
            let index = match self.shards.last() {
                Some(last) if last.dataset == u.dataset => last.index + 1,
                _ => 0,
            };
            self.shards.push(ShardPlan {
                ordinal: self.shards.len(),
                dataset: u.dataset,
                index,
                units: i..i,
            });
            self.size = 0;
        }
        self.size += est;
        if let Some(last) = self.shards.last_mut() {
            last.units.end = i + 1;
            u.shard = last.index;
        }
        u
    }
}
