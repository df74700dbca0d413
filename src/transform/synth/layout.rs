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
