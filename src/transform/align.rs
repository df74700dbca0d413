//! Model audio → the exact 16 kHz control-time track: delay compensation, rubato resampling, fit to N, boundaries, checks.
//!
//! The track of an episode of T steps at f_c has exactly `N = floor(T * 16000 / f_c)`
//! samples and step boundaries `n_t = floor(t * 16000 / f_c)` (docs/time.md, in [`crate::time`]).
//! The model's own declared output delay is removed first, then rubato's FFT resampler
//! (which trims its own integer delay) converts to 16 kHz, and the result is cut or
//! zero-padded at the end to N. The fit changes at most a couple of samples; anything more
//! means the model produced the wrong length, which fails the episode.

use rubato::audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Resampler};

use crate::model::{AudioStats, AudioTrack, WindowRecord};
use crate::time::{Rate, SAMPLE_RATE};

/// Why an episode's audio was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AudioError {
    #[error("model output is not finite at sample {index} (NaN or Inf)")]
    NonFinite { index: usize },
    #[error("model output of window {window} is not finite at its sample {index} (NaN or Inf)")]
    NonFiniteWindow { window: usize, index: usize },
    #[error("the overlap-add of finite windows overflowed at sample {index}: the model output peaks at {peak:.3e}, far outside audio's [-1, 1]")]
    Overflow { index: usize, peak: f32 },
    #[error("the pack's output_delay_samples ({delay}) is not shorter than the model output ({len} samples): no audio is left after removing it")]
    DelayPastEnd { delay: usize, len: usize },
    #[error(
        "the episode's track has 0 samples (N = floor(T * 16000 / f_c) = 0): nothing to generate"
    )]
    Empty,
    #[error("model output is silent (peak {peak:.2e})")]
    Silent { peak: f32 },
    #[error("model output has {got} samples at 16 kHz where the episode needs {want}")]
    WrongLength { got: usize, want: u64 },
    #[error("resampling failed: {0}")]
    Resample(String),
}

/// Peak below which a track counts as silent.
pub const SILENCE_PEAK: f32 = 1e-4;

/// Input chunk of the FFT resampler at `sr`: the rate's smallest whole block (`sr / gcd`
/// samples) times the power of two that reaches 1024 samples. rubato's FFT sizes are
/// multiples of the chunk, so a chunk of 1024 at 24 kHz gave FFTs of 2052 = 4*27*19 points,
/// twice as slow as 1536 = 3*512 with a longer (sharper) filter.
fn fft_chunk(sr: u32) -> usize {
    let g = crate::time::gcd(sr as u64, SAMPLE_RATE as u64).max(1);
    let block = (sr as u64 / g) as usize;
    let mut chunk = block.max(1);
    while chunk < 1024 {
        chunk *= 2;
    }
    chunk
}

/// Resamples model output to 16 kHz; keeps one FFT resampler per input rate.
#[derive(Default)]
pub struct Aligner {
    fft: Option<(u32, Fft<f32>)>,
}

impl Aligner {
    pub fn new() -> Aligner {
        Aligner::default()
    }

    /// Resamples `audio` (at `sr`) to 16 kHz. Output length is `ceil(len * 16000 / sr)`.
    pub fn resample(&mut self, audio: &[f32], sr: u32) -> Result<Vec<f32>, AudioError> {
        if sr == SAMPLE_RATE {
            return Ok(audio.to_vec());
        }
        if self.fft.as_ref().is_none_or(|(r, _)| *r != sr) {
            let f = Fft::<f32>::new(
                sr as usize,
                SAMPLE_RATE as usize,
                fft_chunk(sr),
                1,
                FixedSync::Both,
            )
            .map_err(|e| AudioError::Resample(e.to_string()))?;
            self.fft = Some((sr, f));
        }
        let Some((_, fft)) = self.fft.as_mut() else {
            return Err(AudioError::Resample("no resampler".into()));
        };
        let input = InterleavedSlice::new(audio, 1, audio.len())
            .map_err(|e| AudioError::Resample(e.to_string()))?;
        let out = fft
            .process_all(&input, audio.len(), None)
            .map_err(|e| AudioError::Resample(e.to_string()))?;
        Ok(out.take_data())
    }

    /// Builds the exact track of an episode from the model-rate audio that covers it.
    pub fn align(
        &mut self,
        model_audio: &[f32],
        sr: u32,
        delay: usize,
        steps: u64,
        control: Rate,
        windows: Vec<WindowRecord>,
    ) -> Result<AudioTrack, AudioError> {
        let n = control.track_len(steps);
        if n == 0 {
            return Err(AudioError::Empty);
        }
        if let Some(index) = model_audio.iter().position(|x| !x.is_finite()) {
            // Windows were checked finite before they were summed (`Layout::assemble`
            // callers), so here it is the sum that overflowed.
            let peak = model_audio
                .iter()
                .filter(|x| x.is_finite())
                .fold(0f32, |m, x| m.max(x.abs()));
            // Overflow needs |x| past ~1.8e19: its square passes f32's 3.4e38 in the
            // fade's correlation, and the gains turn NaN.
            return Err(if peak > 1e18 {
                AudioError::Overflow { index, peak }
            } else {
                AudioError::NonFinite { index }
            });
        }
        if delay >= model_audio.len() {
            return Err(AudioError::DelayPastEnd {
                delay,
                len: model_audio.len(),
            });
        }
        // The model emits events `delay` samples late: drop them from the front.
        let shifted = &model_audio[delay..];
        let mut samples = self.resample(shifted, sr)?;
        let got = samples.len();
        // Resampling rounds up and the delay shortens the input: a few samples either way
        // are expected; more is a length defect of the model output.
        let slack = 2 + (delay as u64 * SAMPLE_RATE as u64).div_ceil(sr as u64);
        if (got as u64).abs_diff(n) > slack {
            return Err(AudioError::WrongLength { got, want: n });
        }
        let (fit_padded, fit_trimmed) = if (got as u64) < n {
            (n - got as u64, 0)
        } else {
            (0, got as u64 - n)
        };
        samples.resize(n as usize, 0.0);
        let stats = stats(&samples);
        if stats.peak < SILENCE_PEAK {
            return Err(AudioError::Silent { peak: stats.peak });
        }
        let boundaries = (0..=steps).map(|t| control.sample_index(t)).collect();
        Ok(AudioTrack {
            sample_rate: SAMPLE_RATE,
            samples,
            boundaries,
            stats,
            windows,
            fit_padded,
            fit_trimmed,
            sync: None,
            probe: None,
        })
    }
}

pub fn stats(samples: &[f32]) -> AudioStats {
    // Frame by frame (10 ms, in cache), each summed in 8 lanes: the compiler vectorises lanes,
    // not a single running float sum, and the fixed order keeps the result independent of
    // anything.
    let n = samples.len().max(1) as f64;
    let frame = (SAMPLE_RATE / 100) as usize;
    let (mut peak, mut clipped, mut quiet, mut frames) = (0f32, 0usize, 0usize, 0usize);
    let (mut sum_sq, mut sum) = (0f64, 0f64);
    for c in samples.chunks(frame) {
        let (mut sq, mut s) = ([0f64; 8], [0f64; 8]);
        let mut lanes = c.chunks_exact(8);
        for v in &mut lanes {
            for k in 0..8 {
                let x = v[k] as f64;
                sq[k] += x * x;
                s[k] += x;
            }
        }
        for (k, &x) in lanes.remainder().iter().enumerate() {
            sq[k] += x as f64 * x as f64;
            s[k] += x as f64;
        }
        let fsq: f64 = sq.iter().sum();
        for &x in c {
            peak = peak.max(x.abs());
            clipped += (x.abs() >= 0.999) as usize;
        }
        quiet += ((fsq / c.len() as f64).sqrt() < 1e-3) as usize;
        frames += 1;
        sum_sq += fsq;
        sum += s.iter().sum::<f64>();
    }
    let rms = (sum_sq / n).sqrt();
    AudioStats {
        peak,
        rms_dbfs: (20.0 * rms.max(1e-10).log10()) as f32,
        clip_fraction: (clipped as f64 / n) as f32,
        silent_fraction: (quiet as f64 / frames.max(1) as f64) as f32,
        dc_offset: (sum / n) as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampled_impulse_stays_where_it_was() {
        // An impulse at 0.5 s at 24 kHz must peak at 0.5 s at 16 kHz (sample 8000 ± 1).
        let mut a = Aligner::new();
        let mut x = vec![0f32; 24_000];
        x[12_000] = 1.0;
        let y = a.resample(&x, 24_000).unwrap();
        assert_eq!(y.len(), 16_000);
        let (peak_at, _) =
            y.iter().enumerate().fold(
                (0, 0f32),
                |b, (i, &v)| if v.abs() > b.1 { (i, v.abs()) } else { b },
            );
        assert!(peak_at.abs_diff(8000) <= 1, "peak at {peak_at}");
    }

    #[test]
    fn stats_of_a_known_signal() {
        // 1 s: 0.5 s of a full-scale square wave (clipped), then 0.5 s of silence.
        let mut x: Vec<f32> = (0..8000)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        x.extend(std::iter::repeat_n(0.0, 8000));
        x[100] = 0.25; // DC: (0.25 - 1) / 16000
        let s = stats(&x);
        assert_eq!(s.peak, 1.0);
        assert!((s.rms_dbfs - 20.0 * (7999.0625f64 / 16000.0).sqrt().log10() as f32).abs() < 1e-4);
        assert!((s.clip_fraction - 7999.0 / 16000.0).abs() < 1e-7);
        assert_eq!(s.silent_fraction, 0.5);
        assert!(
            (s.dc_offset - (-0.75 / 16000.0)).abs() < 1e-9,
            "{}",
            s.dc_offset
        );
        assert_eq!(stats(&[]).peak, 0.0);
    }

    #[test]
    fn resampler_blocks_have_smooth_fft_sizes() {
        assert_eq!(fft_chunk(24_000), 1536);
        assert_eq!(fft_chunk(48_000), 1536);
        assert_eq!(fft_chunk(44_100), 1764);
        assert_eq!(fft_chunk(22_050), 1764);
        assert_eq!(fft_chunk(32_000), 1024);
    }

    #[test]
    fn resampler_keeps_the_band_and_removes_what_16k_cannot_hold() {
        // A 1 kHz tone keeps its amplitude; a 10 kHz tone (above 8 kHz Nyquist) must not fold
        // back as an alias: at least 45 dB down (rubato's filter gives ~50 at every chunk
        // size tried). Measured on the middle second, away from the edges.
        let mut a = Aligner::new();
        for sr in [24_000u32, 44_100, 48_000] {
            let tone = |f: f32| -> Vec<f32> {
                (0..3 * sr as usize)
                    .map(|i| 0.5 * (std::f32::consts::TAU * f * i as f32 / sr as f32).sin())
                    .collect()
            };
            let rms = |y: &[f32]| {
                let mid = &y[16_000..32_000];
                (mid.iter().map(|&v| v as f64 * v as f64).sum::<f64>() / mid.len() as f64).sqrt()
            };
            let pass = rms(&a.resample(&tone(1000.0), sr).unwrap());
            assert!(
                (pass - 0.5 / 2f64.sqrt()).abs() < 0.005,
                "{sr}: 1 kHz rms {pass}"
            );
            let stop = rms(&a.resample(&tone(10_000.0), sr).unwrap());
            assert!(stop < 2e-3, "{sr}: 10 kHz leaks rms {stop}");
        }
    }

    #[test]
    fn aligned_track_has_exactly_n_samples_at_every_rate() {
        let mut a = Aligner::new();
        for rate in ["3", "3.75", "5", "10", "12.5", "15", "30"] {
            let r: Rate = rate.parse().unwrap();
            for steps in [1u64, 2, 7, 10, 33, 61] {
                for sr in [16_000u32, 24_000, 44_100, 48_000] {
                    let len = (steps as u128 * sr as u128 * r.den() as u128)
                        .div_ceil(r.num() as u128) as usize;
                    let audio: Vec<f32> =
                        (0..len).map(|i| ((i as f32) * 0.01).sin() * 0.3).collect();
                    let t = a.align(&audio, sr, 0, steps, r, vec![]).unwrap();
                    assert_eq!(
                        t.samples.len() as u64,
                        r.track_len(steps),
                        "{rate} Hz, {steps} steps, {sr}"
                    );
                    assert_eq!(t.boundaries.len() as u64, steps + 1);
                    assert_eq!(*t.boundaries.last().unwrap(), r.track_len(steps));
                    assert!(
                        t.fit_padded + t.fit_trimmed <= 2,
                        "{rate} {steps} {sr}: {t:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn declared_delay_is_removed() {
        let mut a = Aligner::new();
        let mut x = vec![0.001f32; 16_000 + 160];
        x[8_000 + 160] = 1.0;
        let t = a.align(&x, 16_000, 160, 10, Rate::hz(10), vec![]).unwrap();
        assert_eq!(t.samples[8_000], 1.0);
    }

    #[test]
    fn bad_output_is_refused_with_a_reason() {
        let mut a = Aligner::new();
        let mut x = vec![0.1f32; 16_000];
        x[77] = f32::NAN;
        assert_eq!(
            a.align(&x, 16_000, 0, 10, Rate::hz(10), vec![]),
            Err(AudioError::NonFinite { index: 77 })
        );
        assert!(matches!(
            a.align(&vec![0.0; 16_000], 16_000, 0, 10, Rate::hz(10), vec![]),
            Err(AudioError::Silent { .. })
        ));
        assert!(matches!(
            a.align(&vec![0.1; 8_000], 16_000, 0, 10, Rate::hz(10), vec![]),
            Err(AudioError::WrongLength {
                got: 8000,
                want: 16000
            })
        ));
    }

    #[test]
    fn each_failure_is_named_for_what_happened() {
        let mut a = Aligner::new();
        let ok = vec![0.1f32; 16_000];
        // No steps: an empty track, not "silent".
        assert_eq!(
            a.align(&ok, 16_000, 0, 0, Rate::hz(10), vec![]),
            Err(AudioError::Empty)
        );
        // A delay that eats the whole output: said, not "silent".
        assert_eq!(
            a.align(&ok, 16_000, 16_000, 10, Rate::hz(10), vec![]),
            Err(AudioError::DelayPastEnd {
                delay: 16_000,
                len: 16_000
            })
        );
        // Huge finite samples beside an infinite sum: the overlap-add overflowed.
        let mut x = vec![3e38f32; 16_000];
        x[5] = f32::INFINITY;
        assert!(matches!(
            a.align(&x, 16_000, 0, 10, Rate::hz(10), vec![]),
            Err(AudioError::Overflow { index: 5, .. })
        ));
    }
}
