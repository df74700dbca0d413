//! The seeded noise a window starts from: reproducible, independent of other windows and episodes.

use rand::SeedableRng as _;
use rand_distr::Distribution as _;
use sha2::{Digest, Sha256};

/// Seed of window `w` of an episode.
pub fn window_seed(episode_seed: u64, w: usize) -> u64 {
    let mut h = Sha256::new();
    h.update(episode_seed.to_le_bytes());
    h.update((w as u64).to_le_bytes());
    let d = h.finalize();
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[..8]);
    u64::from_le_bytes(b)
}

/// Fills `out` with the noise of the window with seed `seed`: the same values as `window_noise`.
pub(super) fn fill_noise(seed: u64, out: &mut [f32]) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for x in out {
        *x = rand_distr::StandardNormal.sample(&mut rng);
    }
}

/// The noise a window starts from: `len` standard-normal floats.
pub fn window_noise(seed: u64, len: usize) -> Vec<f32> {
    let mut v = vec![0.0; len];
    fill_noise(seed, &mut v);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_seeded_and_window_specific() {
        assert_eq!(
            window_noise(window_seed(7, 0), 16),
            window_noise(window_seed(7, 0), 16)
        );
        assert_ne!(
            window_noise(window_seed(7, 0), 16),
            window_noise(window_seed(7, 1), 16)
        );
        assert_ne!(window_seed(7, 0), window_seed(8, 0));
    }
}
