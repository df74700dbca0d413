//! An episode's generation seed, from the base seed and its identity.

use sha2::{Digest, Sha256};

/// Seed of one episode: the first 8 bytes of sha256(base seed, dataset, identity). Independent
/// of order and parallelism, and stable when other episodes are added or removed.
pub fn episode_seed(base: u64, dataset: &str, identity: &str) -> u64 {
    let mut h = Sha256::new();
    h.update(base.to_le_bytes());
    h.update(dataset.as_bytes());
    h.update([0]);
    h.update(identity.as_bytes());
    let d = h.finalize();
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[..8]);
    u64::from_le_bytes(b)
}
