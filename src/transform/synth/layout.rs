//! How windows tile an episode's model timeline: sizes, hops, overlaps, crossfades.

use crate::error::{Error, Result};
use crate::transform::pack::Pack;

/// How windows tile the model timeline.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct WindowLayout {
    pub window_samples: usize,
    pub overlap_samples: usize,
    pub hop_samples: usize,
    /// Hop in frames, per video input.
    pub hop_frames: Vec<usize>,
    /// Dynamic packs: (granule, shortest window, context past the end) in model samples;
    /// `None` for fixed packs.
    pub granule: Option<(usize, usize, usize)>,
}

impl WindowLayout {
    pub fn for_pack(pack: &Pack) -> Result<WindowLayout> {
        let m = &pack.manifest;
        let sr = m.audio.sample_rate as u64;
        // Samples per frame must be whole for every input, so windows start on frame boundaries.
        let mut step = 1u64;
        for v in &m.video {
            let (num, den) = (sr * v.fps.den(), v.fps.num());
            if num % den != 0 {
                return Err(Error::Invalid(format!(
                    "pack {}: {} Hz audio is not a whole number of samples per frame at {} fps",
                    m.id, sr, v.fps
                )));
            }
            let spf = num / den;
            step = step / crate::time::gcd(step, spf) * spf;
        }
        let ws = m.audio.window_samples as u64;
        let overlap = (ws / 4) / step * step;
        let hop = ws - overlap;
        let hop_frames = m
            .video
            .iter()
            .map(|v| (hop * v.fps.num() / (sr * v.fps.den())) as usize)
            .collect();
        let granule = m.window.as_ref().map(|w| {
            let per_frame = w.granule_samples / w.granule_frames.max(1);
            (
                w.granule_samples,
                w.min_frames * per_frame,
                w.context_frames * per_frame,
            )
        });
        Ok(WindowLayout {
            window_samples: ws as usize,
            overlap_samples: overlap as usize,
            hop_samples: hop as usize,
            hop_frames,
            granule,
        })
    }

    /// Length of each window of an episode of `samples` model samples. Windows start at
    /// `w * hop_samples` whatever their length, so only the last can be shorter: it covers
    /// what is left (more than the overlap, or one window fewer would have done) and the
    /// pack's context past the end, rounded up to a granule.
    pub fn lengths(&self, samples: usize) -> Vec<usize> {
        let n = self.windows_for(samples);
        let mut out = vec![self.window_samples; n];
        if let (Some((granule, min, context)), Some(last)) = (self.granule, out.last_mut()) {
            let left = (samples + context).saturating_sub((n - 1) * self.hop_samples);
            *last = left
                .div_ceil(granule.max(1))
                .saturating_mul(granule)
                .clamp(min, self.window_samples);
        }
        out
    }

    /// Windows needed for `samples` model samples.
    pub fn windows_for(&self, samples: usize) -> usize {
        if samples <= self.window_samples {
            1
        } else {
            1 + (samples - self.window_samples).div_ceil(self.hop_samples)
        }
    }

    /// Overlap-adds windows into a track of `total` samples with power-preserving crossfades
    /// over the middle half of each overlap.
    ///
    /// The law adapts to how alike the two windows are over the fade (their correlation rho,
    /// clamped to [0, 1]): gains `g cos`, `g sin` with `g = 1 / sqrt(1 + 2 rho cos sin)`
    /// keep the power of the sum constant. Uncorrelated windows (different noise) get the
    /// equal-power fade; identical ones (the same frame-driven knock in both) get an
    /// equal-gain fade, where an equal-power one would lift them by up to 3 dB, past full scale.
    pub fn assemble(&self, windows: &[Vec<f32>], total: usize) -> Vec<f32> {
        // Zeros written, not calloc'd: calloc leaves fresh pages unwritten, and the first `+=`
        // on one then maps the shared zero page and faults again to copy it, a TLB flush sent
        // to the other workers' cores each time (at --jobs 2, 2900 more per 2000 episodes).
        let mut out = Vec::with_capacity(total);
        out.resize(total, 0f32);
        let fade = self.overlap_samples / 2;
        // rho[i]: correlation of windows i and i + 1 over the fade between them.
        let rho: Vec<f32> = windows
            .windows(2)
            .enumerate()
            .map(|(i, pair)| {
                // The fade starts at track sample `at`: x0 into window i, y0 into window i + 1.
                let at = (i + 1) * self.hop_samples + self.overlap_samples / 4;
                let (x0, y0) = (at - i * self.hop_samples, at - (i + 1) * self.hop_samples);
                let len = fade
                    .min(pair[0].len().saturating_sub(x0))
                    .min(pair[1].len().saturating_sub(y0))
                    .min(total.saturating_sub(at));
                // Summed in 8 lanes so the compiler vectorises it, in a fixed order.
                let (mut xy, mut xx, mut yy) = ([0f32; 8], [0f32; 8], [0f32; 8]);
                let (a, b) = (&pair[0][x0..x0 + len], &pair[1][y0..y0 + len]);
                for (x, y) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
                    for k in 0..8 {
                        xy[k] += x[k] * y[k];
                        xx[k] += x[k] * x[k];
                        yy[k] += y[k] * y[k];
                    }
                }
                let tail = len - len % 8;
                let sum = |l: [f32; 8], f: &dyn Fn(f32, f32) -> f32| {
                    l.iter().map(|&v| f64::from(v)).sum::<f64>()
                        + a[tail..]
                            .iter()
                            .zip(&b[tail..])
                            .map(|(&x, &y)| f64::from(f(x, y)))
                            .sum::<f64>()
                };
                let xy = sum(xy, &|x, y| x * y);
                let xx = sum(xx, &|x, _| x * x);
                let yy = sum(yy, &|_, y| y * y);
                if xx > 0.0 && yy > 0.0 {
                    (xy / (xx * yy).sqrt()).clamp(0.0, 1.0) as f32
                } else {
                    0.0
                }
            })
            .collect();
        // Per seam, the fade-out gains of the window before it and the fade-in gains of the one after.
        let seams: Vec<(Vec<f32>, Vec<f32>)> = rho
            .iter()
            .map(|&rho| {
                (0..fade)
                    .map(|k| {
                        let p = k as f32 / fade as f32;
                        let (s, c) = (std::f32::consts::FRAC_PI_2 * p).sin_cos();
                        let g = 1.0 / (1.0 + 2.0 * rho * c * s).sqrt();
                        (g * c, g * s)
                    })
                    .unzip()
            })
            .collect();
        for (i, w) in windows.iter().enumerate() {
            let start = i * self.hop_samples;
            // Fade in where the previous window fades out; fade out before the next one.
            let fade_in = (i > 0).then(|| start + self.overlap_samples / 4);
            let fade_out = (i + 1 < windows.len())
                .then(|| (i + 1) * self.hop_samples + self.overlap_samples / 4);
            for (k, &x) in w.iter().enumerate() {
                let n = start + k;
                if n >= total {
                    break;
                }
                let mut g = 1.0f32;
                if let Some(a) = fade_in {
                    if n < a {
                        continue;
                    }
                    if n < a + fade {
                        g *= seams[i - 1].1[n - a];
                    }
                }
                if let Some(b) = fade_out {
                    if n >= b + fade {
                        break;
                    }
                    if n >= b {
                        g *= seams[i].0[n - b];
                    }
                }
                out[n] += g * x;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transform::align::AudioError;

    fn layout() -> WindowLayout {
        WindowLayout {
            window_samples: 800,
            overlap_samples: 200,
            hop_samples: 600,
            hop_frames: vec![6],
            granule: None,
        }
    }

    #[test]
    fn an_overflowing_overlap_add_is_not_called_a_non_finite_model() {
        // Finite windows whose fade correlation overflows f32: the sum turns NaN.
        let out = layout().assemble(&[vec![1e20f32; 800], vec![1e20f32; 800]], 1400);
        assert!(out.iter().any(|x| !x.is_finite()));
        let r = crate::transform::align::Aligner::new().align(
            &out,
            16_000,
            0,
            7,
            crate::time::Rate::hz(80),
            vec![],
        );
        assert!(matches!(r, Err(AudioError::Overflow { .. })), "{r:?}");
    }

    #[test]
    fn crossfade_preserves_power_for_alike_and_unlike_windows_and_covers_every_sample() {
        let l = layout();
        assert_eq!(l.windows_for(800), 1);
        assert_eq!(l.windows_for(801), 2);
        assert_eq!(l.windows_for(2000), 3);
        // Identical windows: the fade is equal-gain, so the track stays exactly at 1 (an
        // equal-power fade would peak at sqrt 2 mid-fade).
        let ones = vec![vec![1.0f32; 800]; 3];
        let out = l.assemble(&ones, 2000);
        for (n, &v) in out.iter().enumerate() {
            assert!((v - 1.0).abs() < 1e-5, "n={n} v={v}");
        }
        // Uncorrelated windows (independent noise): the sum keeps the power of one window.
        let noise = |seed: u64| -> Vec<f32> {
            let mut x = seed;
            (0..800)
                .map(|_| {
                    x = x
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    ((x >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
                })
                .collect()
        };
        let (p, q) = (noise(1), noise(2));
        let out = l.assemble(&[p.clone(), q.clone()], 1400);
        let power = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32;
        let (fade, before) = (power(&out[650..750]), power(&p[550..650]));
        assert!((fade / before - 1.0).abs() < 0.2, "{fade} vs {before}");
        // Power of crossfaded independent signals: sin^2 + cos^2 = 1.
        let a = vec![vec![1.0f32; 800], vec![0.0; 800]];
        let b = vec![vec![0.0f32; 800], vec![1.0; 800]];
        let (oa, ob) = (l.assemble(&a, 1400), l.assemble(&b, 1400));
        for n in 650..750 {
            assert!((oa[n] * oa[n] + ob[n] * ob[n] - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn dynamic_windows_cover_the_episode_with_granules_and_only_the_last_is_short() {
        let fixed = layout();
        assert_eq!(fixed.lengths(10), vec![800]);
        assert_eq!(fixed.lengths(2000), vec![800; 3]);
        let l = WindowLayout {
            granule: Some((50, 100, 0)),
            ..layout()
        };
        // Shorter than the window: the shortest granule multiple that covers it, at least min.
        assert_eq!(l.lengths(10), vec![100]);
        assert_eq!(l.lengths(101), vec![150]);
        assert_eq!(l.lengths(800), vec![800]);
        // Longer: full windows at the hop; the last covers what is left, rounded up.
        for total in [801, 1000, 1399, 2000, 2345] {
            let lens = l.lengths(total);
            assert_eq!(lens.len(), fixed.windows_for(total));
            let n = lens.len();
            assert!(lens[..n - 1].iter().all(|&x| x == 800));
            let end = (n - 1) * l.hop_samples + lens[n - 1];
            assert!(end >= total && end < total + 50, "{total}: {lens:?}");
            // The last window still spans the whole overlap with the one before it.
            assert!(lens[n - 1] > l.overlap_samples, "{total}: {lens:?}");
        }
        // Context past the end is covered too, up to the longest window.
        let c = WindowLayout {
            granule: Some((50, 100, 30)),
            ..layout()
        };
        assert_eq!(c.lengths(100), vec![150]);
        assert_eq!(c.lengths(790), vec![800]);
        assert_eq!(c.lengths(1000), vec![800, 450]);
    }
}
