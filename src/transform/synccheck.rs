//! Automatic synchronization check: each episode's audio-to-video offset, estimated from its
//! visual impacts and its audio onsets, with a confidence and the time resolution it had.
//!
//! Impact sounds come when a moving thing is arrested (a dropped object landing, a bounce),
//! so the visual side is the impact strength of each frame ([`crate::transform::impacts`]),
//! at the frame's time, not the end of the arm's motion. The audio side is the rise of the
//! 10 ms RMS envelope, spread by the same one-control-period triangle that interpolates the
//! visual side. Both go on a 100 Hz grid and are compared by normalized cross-correlation
//! over lags of +-1 s; the best lag is refined with a parabola. An offset within 100 ms, or
//! within one control period where a frame is longer, is in sync. A check with no visual
//! events, a silent or onset-free track, an episode shorter than the lags, or a weak or
//! ambiguous peak is inconclusive, and says which.

use serde::{Deserialize, Serialize};

use crate::time::{Rate, SAMPLE_RATE};

/// The comparison grid.
pub const GRID_HZ: u32 = 100;
/// Largest offset searched, either way.
pub const MAX_LAG_MS: f64 = 1000.0;
/// Offsets up to this are in sync (the paper's 100 ms tolerance).
pub const TOLERANCE_MS: f64 = 100.0;
/// Below this peak correlation, or peak-to-sidelobe ratio, a check is inconclusive.
const MIN_CORRELATION: f64 = 0.3;
const MIN_PSR: f64 = 3.0;
/// The best lag must beat every lag outside its main lobe by this factor.
const MIN_DISTINCT: f64 = 1.25;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    InSync,
    OutOfSync,
    Inconclusive,
}

impl Verdict {
    /// The name stored in the episodes table and receipts.
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::InSync => "in_sync",
            Verdict::OutOfSync => "out_of_sync",
            Verdict::Inconclusive => "inconclusive",
        }
    }
}

/// One episode's check.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SyncCheck {
    /// Estimated delay of the audio behind the video, ms (negative: audio early).
    pub offset_ms: f32,
    /// Normalized cross-correlation at the best lag.
    pub correlation: f32,
    /// How far the peak stands above the other lags (in their standard deviations).
    pub peak_to_sidelobe: f32,
    /// One control period: finer offsets are interpolated, not seen.
    pub resolution_ms: f32,
    pub verdict: Verdict,
    /// Why an inconclusive check could not decide (None for a verdict).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inconclusive: Option<Why>,
}

/// Why a check is inconclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Why {
    /// Shorter than the lags searched (2 s): no lag can be told from another.
    TooShort,
    /// The frames show no impact.
    NoVisualEvents,
    /// The track is silent.
    Silence,
    /// The track has sound but no onset (steady noise, swells).
    NoOnsets,
    /// Events on both sides, but no lag lines them up clearly.
    WeakPeak,
    /// Two lags, farther apart than an event, line the events up about as well.
    Ambiguous,
}

impl Why {
    /// The name stored in the episodes table and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Why::TooShort => "too_short",
            Why::NoVisualEvents => "no_visual_events",
            Why::Silence => "silence",
            Why::NoOnsets => "no_onsets",
            Why::WeakPeak => "weak_peak",
            Why::Ambiguous => "ambiguous",
        }
    }

    /// All reasons, in report order.
    pub const ALL: [Why; 6] = [
        Why::TooShort,
        Why::NoVisualEvents,
        Why::Silence,
        Why::NoOnsets,
        Why::WeakPeak,
        Why::Ambiguous,
    ];
}

/// Motion of every control interval: `out[k-1]` is the mean absolute difference between
/// frames `k-1` and `k`. `frames` holds `frame_len` values per step.
pub fn motion(frames: &[f32], frame_len: usize) -> Vec<f32> {
    if frame_len == 0 {
        return Vec::new();
    }
    let steps: Vec<&[f32]> = frames.chunks_exact(frame_len).collect();
    steps
        .windows(2)
        .map(|w| mean_abs_diff(w[0], w[1]))
        .collect()
}

/// Mean of `|a - b|`, summed in 8 lanes so the compiler vectorises it (a single running float
/// sum cannot be reordered); the fixed order keeps the result the same everywhere.
pub fn mean_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            lanes[k] += (x[k] - y[k]).abs();
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| (x - y).abs()).sum();
    (lanes.iter().sum::<f32>() + tail) / a.len().max(1) as f32
}

/// Visual events on the grid: the impact strength (`strength[k]` at frame k, time k / f_c),
/// linearly interpolated; cells past the last frame are None.
fn visual_on_grid(strength: &[f32], control: Rate, cells: usize) -> Vec<Option<f64>> {
    let fc = control.as_f64();
    (0..cells)
        .map(|i| {
            let t = (i as f64 + 0.5) / f64::from(GRID_HZ);
            let x = t * fc;
            if strength.is_empty() || x > (strength.len() - 1) as f64 {
                return None;
            }
            let j = (x.floor() as usize).min(strength.len() - 1);
            let f = x - j as f64;
            let a = f64::from(strength[j]);
            let b = strength.get(j + 1).map_or(a, |&v| f64::from(v));
            Some(a + (b - a) * f)
        })
        .collect()
}

/// RMS of consecutive 10 ms frames of a 16 kHz track.
fn audio_envelope(samples: &[f32]) -> Vec<f64> {
    let hop = (SAMPLE_RATE / GRID_HZ) as usize;
    samples
        .chunks_exact(hop)
        .map(|c| (c.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>() / hop as f64).sqrt())
        .collect()
}

/// Audio onsets on the grid for a track whose onsets stand out of it (clean knocks): the
/// rise of the 10 ms RMS envelope, spread by the same
/// triangle (one control period each side) that interpolates the visual side, so a sharp
/// knock and a frame-resolution event can line up.
fn envelope_onsets_on_grid(samples: &[f32], control: Rate) -> Vec<f64> {
    let e = audio_envelope(samples);
    let rise: Vec<f64> = (0..e.len())
        .map(|i| {
            if i == 0 {
                0.0
            } else {
                (e[i] - e[i - 1]).max(0.0)
            }
        })
        .collect();
    spread(&rise, control)
}

/// Audio onsets on the grid for a track under a bed (noise, hum, room tone) that hides its
/// onsets from the envelope: the onset strength of [`crate::transform::onsets::strength`].
fn bed_onsets_on_grid(samples: &[f32], control: Rate) -> Vec<f64> {
    spread(&crate::transform::onsets::strength(samples), control)
}

/// `rise` spread by a triangle of one control period each side: the same that interpolates
/// the visual side, so a sharp knock and a frame-resolution event can line up.
fn spread(rise: &[f64], control: Rate) -> Vec<f64> {
    let h = (f64::from(GRID_HZ) / control.as_f64()).round().max(1.0) as isize;
    (0..rise.len() as isize)
        .map(|i| {
            (-h + 1..h)
                .filter_map(|d| {
                    let v = rise.get(usize::try_from(i + d).ok()?)?;
                    Some(v * (h - d.abs()) as f64 / h as f64)
                })
                .sum()
        })
        .collect()
}

/// The track's onsets on the grid: by its envelope where onsets stand out of the track (the
/// 1 ms peak detector finds some), else by the onset strength that holds up under a bed;
/// None when neither finds anything starting.
fn onsets_on_grid(samples: &[f32], control: Rate) -> Option<Vec<f64>> {
    if !crate::transform::onsets::detect(samples, SAMPLE_RATE).is_empty() {
        Some(envelope_onsets_on_grid(samples, control))
    } else if crate::transform::onsets::any(samples) {
        Some(bed_onsets_on_grid(samples, control))
    } else {
        None
    }
}

/// Normalized cross-correlation of `m[i]` with `a[i + lag]`: means and norms are those of
/// the whole signals, so a lag whose overlap is a sliver of the episode cannot score high on
/// a few cells. None when either side is flat.
fn correlations(m: &[Option<f64>], a: &[f64], max_lag: isize) -> Option<Vec<f64>> {
    let present: Vec<(usize, f64)> = m
        .iter()
        .enumerate()
        .filter_map(|(i, v)| Some((i, (*v)?)))
        .collect();
    if present.len() < 2 || a.len() < 2 {
        return None;
    }
    let mm = present.iter().map(|p| p.1).sum::<f64>() / present.len() as f64;
    let am = a.iter().sum::<f64>() / a.len() as f64;
    let mn = present
        .iter()
        .map(|p| (p.1 - mm).powi(2))
        .sum::<f64>()
        .sqrt();
    let an = a.iter().map(|v| (v - am).powi(2)).sum::<f64>().sqrt();
    if mn <= 1e-9 || an <= 1e-9 {
        return None;
    }
    // The visual side is present on one run of cells: centre both once, then each lag is a
    // dot product over the overlap.
    let (first, last) = (present[0].0, present[present.len() - 1].0);
    let mc: Vec<f64> = m[first..=last]
        .iter()
        .map(|v| v.map_or(0.0, |x| x - mm))
        .collect();
    let ac: Vec<f64> = a.iter().map(|y| y - am).collect();
    Some(
        (-max_lag..=max_lag)
            .map(|lag| {
                // Cells i of mc (grid first + i) pair with ac[first + i + lag].
                let start = -(first as isize + lag);
                let lo = start.max(0) as usize;
                let hi = (ac.len() as isize + start).clamp(0, mc.len() as isize) as usize;
                if lo >= hi {
                    return 0.0;
                }
                let off = (first as isize + lag + lo as isize) as usize;
                mc[lo..hi]
                    .iter()
                    .zip(&ac[off..off + (hi - lo)])
                    .map(|(x, y)| x * y)
                    .sum::<f64>()
                    / (mn * an)
            })
            .collect(),
    )
}

/// The tolerance a verdict is judged by at `control`: the audit's 100 ms, or one control
/// period where a frame is longer (below 10 Hz), since an offset under a frame is not seen.
pub fn tolerance_ms(control: Rate) -> f64 {
    TOLERANCE_MS.max(1000.0 / control.as_f64())
}

/// The lags searched (grid cells each way) for a track of `cells` cells, or `None` when it
/// is too short to judge: ±1 s, on a track longer than twice that. Searching a shorter
/// track over less was tried: on the real Bridge fixture's 2 s episodes at 5 Hz another
/// episode's track then lined up within a frame 22 times (swapped controls called in
/// sync), so a short track stays `too_short`.
fn max_lag(cells: usize, _control: Rate) -> Option<isize> {
    let full = (MAX_LAG_MS * f64::from(GRID_HZ) / 1000.0) as isize;
    (cells as isize > 2 * full).then_some(full)
}

/// The correlation at every lag (-1 s to +1 s on the grid), for diagnostics.
pub fn curve(strength: &[f32], control: Rate, samples: &[f32]) -> Option<Vec<f64>> {
    let max_lag = max_lag(samples.len() / (SAMPLE_RATE / GRID_HZ) as usize, control)?;
    let a = onsets_on_grid(samples, control)?;
    let m = visual_on_grid(strength, control, a.len());
    correlations(&m, &a, max_lag)
}

/// Checks one episode: `strength` its visual impact strength per control step
/// ([`crate::transform::impacts`]), `samples` its 16 kHz track.
pub fn check(strength: &[f32], control: Rate, samples: &[f32]) -> SyncCheck {
    let resolution_ms = (1000.0 / control.as_f64()) as f32;
    let inconclusive = |why| SyncCheck {
        offset_ms: 0.0,
        correlation: 0.0,
        peak_to_sidelobe: 0.0,
        resolution_ms,
        verdict: Verdict::Inconclusive,
        inconclusive: Some(why),
    };
    // The reasons a reader can act on come first: what the episode lacks.
    let Some(max_lag) = max_lag(samples.len() / (SAMPLE_RATE / GRID_HZ) as usize, control) else {
        return inconclusive(Why::TooShort);
    };
    if !strength.iter().any(|&v| v > 0.0) {
        return inconclusive(Why::NoVisualEvents);
    }
    if samples.iter().all(|&x| x.abs() < 1e-4) {
        return inconclusive(Why::Silence);
    }
    // Nothing starts anywhere in the track: steady sound only (noise, a drone, a bed).
    let Some(a) = onsets_on_grid(samples, control) else {
        return inconclusive(Why::NoOnsets);
    };
    let m = visual_on_grid(strength, control, a.len());
    let Some(r) = correlations(&m, &a, max_lag) else {
        return inconclusive(Why::WeakPeak);
    };
    let Some((best, peak)) = r
        .iter()
        .copied()
        .enumerate()
        .max_by(|x, y| x.1.total_cmp(&y.1))
    else {
        return inconclusive(Why::WeakPeak);
    };
    // Parabolic refinement between the neighbouring lags.
    let refine = match (best.checked_sub(1).map(|i| r[i]), r.get(best + 1)) {
        (Some(l), Some(&h)) if l - 2.0 * peak + h < 0.0 => 0.5 * (l - h) / (l - 2.0 * peak + h),
        _ => 0.0,
    };
    let lag = best as f64 - max_lag as f64 + refine;
    // Sidelobes: every lag farther from the peak than one control period (or 50 ms).
    let guard = (f64::from(GRID_HZ) / control.as_f64()).max(5.0);
    let side: Vec<f64> = r
        .iter()
        .enumerate()
        .filter(|(i, _)| (*i as f64 - best as f64).abs() > guard)
        .map(|(_, v)| *v)
        .collect();
    let psr = if side.len() >= 2 {
        let mean = side.iter().sum::<f64>() / side.len() as f64;
        let sd =
            (side.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / side.len() as f64).sqrt();
        if sd > 0.0 {
            (peak - mean) / sd
        } else {
            0.0
        }
    } else {
        0.0
    };
    // The best rival outside the main lobe (two control periods each side): sparse events
    // (an impact and its bounce half a second later) line up at a second lag when one of
    // them is not seen, and a peak that does not stand clear of it is no measurement.
    let rival = r
        .iter()
        .enumerate()
        .filter(|(i, _)| (*i as f64 - best as f64).abs() > 2.0 * guard)
        .map(|(_, v)| *v)
        .fold(0f64, f64::max);
    let offset_ms = lag * 1000.0 / f64::from(GRID_HZ);
    let why = if peak < MIN_CORRELATION || psr < MIN_PSR {
        Some(Why::WeakPeak)
    } else if peak < MIN_DISTINCT * rival {
        Some(Why::Ambiguous)
    } else {
        None
    };
    let verdict = if why.is_some() {
        Verdict::Inconclusive
    } else if offset_ms.abs() <= tolerance_ms(control) {
        Verdict::InSync
    } else {
        Verdict::OutOfSync
    };
    SyncCheck {
        offset_ms: offset_ms as f32,
        correlation: peak as f32,
        peak_to_sidelobe: psr as f32,
        resolution_ms,
        verdict,
        inconclusive: why,
    }
}

/// The shifts a probe applies to an episode's own track, ms.
pub const PROBE_SHIFTS_MS: [i64; 4] = [-500, -200, 200, 500];

/// The check run again on the episode's own track shifted by each of [`PROBE_SHIFTS_MS`]: how
/// often a shift that large is caught on this very episode. Summed per dataset, it is the
/// check's measured rate on that data, which a reader weighs its verdicts by.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Probe {
    /// Shifted tracks the check called out of sync.
    pub caught: u32,
    /// Shifted tracks the check called in sync.
    pub missed: u32,
    /// Shifted tracks the check could not decide.
    pub inconclusive: u32,
}

/// Half the fade at a shifted track's seam: 5 ms, under one pixel of an audit picture.
const SEAM_FADE: usize = 80;

/// `samples` played `shift_ms` later (earlier when negative), circularly: the track's own
/// sound fills the gap, so only the timing differs from the original (a gap of silence
/// would give a shift away, to a listener and to a check alike). Where the end meets the
/// start, a 5 ms raised-cosine fade out and in keeps the jump from clicking.
pub fn shifted(samples: &[f32], shift_ms: i64) -> Vec<f32> {
    let mut out = samples.to_vec();
    let len = out.len();
    let d = (shift_ms.unsigned_abs() as usize * SAMPLE_RATE as usize / 1000) % len.max(1);
    if d == 0 {
        return out;
    }
    let seam = if shift_ms >= 0 {
        out.rotate_right(d);
        d
    } else {
        out.rotate_left(d);
        len - d
    };
    let w = SEAM_FADE.min(seam).min(len - seam);
    for i in 0..w {
        let g = (0.5 - 0.5 * (std::f64::consts::PI * (i as f64 + 0.5) / w as f64).cos()) as f32;
        out[seam - 1 - i] *= g;
        out[seam + i] *= g;
    }
    out
}

/// The probe of one episode (see [`Probe`]).
pub fn probe(strength: &[f32], control: Rate, samples: &[f32]) -> Probe {
    let mut p = Probe::default();
    for d in PROBE_SHIFTS_MS {
        match check(strength, control, &shifted(samples, d)).verdict {
            Verdict::OutOfSync => p.caught += 1,
            Verdict::InSync => p.missed += 1,
            Verdict::Inconclusive => p.inconclusive += 1,
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Impact strength 1 at the given frames of an episode of `steps` steps.
    fn impacts_at(steps: usize, frames: &[usize]) -> Vec<f32> {
        (0..steps)
            .map(|k| if frames.contains(&k) { 1.0 } else { 0.0 })
            .collect()
    }

    #[test]
    fn verdict_and_reason_names_are_their_serde_names() {
        for v in [Verdict::InSync, Verdict::OutOfSync, Verdict::Inconclusive] {
            assert_eq!(serde_json::to_value(v).unwrap(), v.as_str());
        }
        for w in Why::ALL {
            assert_eq!(serde_json::to_value(w).unwrap(), w.as_str());
        }
    }

    #[test]
    fn motion_is_the_mean_absolute_frame_difference() {
        let frames = [0.0, 0.0, 1.0, 1.0, 1.0, 0.5];
        assert_eq!(motion(&frames, 2), vec![1.0, 0.25]);
        assert!(motion(&frames, 0).is_empty());
        assert!(motion(&frames[..2], 2).is_empty());
    }

    /// A track with a 20 ms burst centred on each of `times` (s).
    fn bursts(len_s: f64, times: &[f64]) -> Vec<f32> {
        let n = (len_s * 16000.0) as usize;
        (0..n)
            .map(|i| {
                let t = i as f64 / 16000.0;
                if times.iter().any(|c| (t - c).abs() < 0.01) {
                    ((i * 7919) % 13) as f32 / 13.0 - 0.5
                } else {
                    0.0
                }
            })
            .collect()
    }

    const FRAMES: [usize; 8] = [5, 14, 22, 37, 41, 58, 66, 80];

    #[test]
    fn a_shifted_track_is_detected_and_an_aligned_one_passes() {
        let control = Rate::hz(10);
        let m = impacts_at(90, &FRAMES);
        let at =
            |shift: f64| -> Vec<f64> { FRAMES.iter().map(|&k| k as f64 / 10.0 + shift).collect() };
        let aligned = check(&m, control, &bursts(9.0, &at(0.0)));
        assert_eq!(aligned.verdict, Verdict::InSync, "{aligned:?}");
        assert_eq!(aligned.inconclusive, None);
        assert!(aligned.offset_ms.abs() < 15.0, "{aligned:?}");
        assert_eq!(aligned.resolution_ms, 100.0);
        for shift in [0.3, -0.25, 0.6] {
            let c = check(&m, control, &bursts(9.0, &at(shift)));
            assert_eq!(c.verdict, Verdict::OutOfSync, "{shift}: {c:?}");
            assert!(
                (f64::from(c.offset_ms) - shift * 1000.0).abs() < 15.0,
                "{shift}: {c:?}"
            );
        }
    }

    #[test]
    fn a_shift_is_circular_and_the_probe_counts_each_shifted_check() {
        let x: Vec<f32> = (0..32_000).map(|n| n as f32).collect();
        let late = shifted(&x, 500);
        // 500 ms = 8000 samples: the end's sound fills the start, nothing is silent; only
        // the 5 ms each side of the seam fade.
        assert_eq!(late[0], 24_000.0);
        assert_eq!(late[8100], 100.0);
        assert!(late[7999] < 0.001 * 31_999.0 && late[7920] > 0.99 * 31_920.0);
        assert!(late[8001] < 0.001 && late[8079] > 0.99 * 79.0);
        assert_eq!(late[..7920], x[24_000..31_920]);
        let early = shifted(&x, -500);
        assert_eq!(early[0], 8000.0);
        assert_eq!(early[24_100], 100.0);
        assert_eq!(shifted(&x, 0), x);
        let m = impacts_at(90, &FRAMES);
        let at: Vec<f64> = FRAMES.iter().map(|&k| k as f64 / 10.0).collect();
        let p = probe(&m, Rate::hz(10), &bursts(9.0, &at));
        assert_eq!(p.caught + p.missed + p.inconclusive, 4);
        assert_eq!(p.caught, 4, "{p:?}");
        // Silence: nothing a shift can move.
        let p = probe(&m, Rate::hz(10), &vec![0.0; 144_000]);
        assert_eq!((p.caught, p.inconclusive), (0, 4));
    }

    #[test]
    fn a_slow_episode_is_judged_by_a_frame() {
        // 5 Hz: judged against one frame (200 ms), the finest a 5 Hz video shows.
        let control = Rate::hz(5);
        assert_eq!(tolerance_ms(control), 200.0);
        assert_eq!(tolerance_ms(Rate::hz(10)), 100.0);
        assert_eq!(max_lag(201, Rate::hz(10)), Some(100));
        assert_eq!(max_lag(200, control), None);
        // Impacts at irregular times over 4 s, knocks at them or later.
        let m = impacts_at(20, &[2, 5, 11, 16]);
        let at = |late: f64| bursts(4.0, &[0.4 + late, 1.0 + late, 2.2 + late, 3.2 + late]);
        let c = check(&m, control, &at(0.0));
        assert_eq!(c.verdict, Verdict::InSync, "{c:?}");
        let c = check(&m, control, &at(0.15));
        assert!(
            c.verdict != Verdict::OutOfSync,
            "150 ms is within a 5 Hz frame: {c:?}"
        );
        let c = check(&m, control, &at(0.4));
        assert_eq!(c.verdict, Verdict::OutOfSync, "{c:?}");
        assert!((c.offset_ms - 400.0).abs() <= 60.0, "{c:?}");
    }

    #[test]
    fn an_inconclusive_check_says_why() {
        let control = Rate::hz(10);
        let why = |m: &[f32], track: &[f32]| {
            let c = check(m, control, track);
            assert_eq!(c.verdict, Verdict::Inconclusive, "{c:?}");
            c.inconclusive.unwrap()
        };
        let m = impacts_at(50, &[10, 30]);
        assert_eq!(
            why(&[0.0; 50], &bursts(5.0, &[1.0, 2.0])),
            Why::NoVisualEvents
        );
        assert_eq!(why(&m, &vec![0.0; 80000]), Why::Silence);
        assert_eq!(why(&m, &[]), Why::TooShort);
        assert_eq!(why(&m, &bursts(1.5, &[1.0])), Why::TooShort);
        assert_eq!(why(&[], &bursts(5.0, &[1.0])), Why::NoVisualEvents);
        let steady: Vec<f32> = (0..80000)
            .map(|i| 0.05 * ((i * 7919) % 13) as f32 / 13.0)
            .collect();
        assert_eq!(why(&m, &steady), Why::NoOnsets);
        // One burst against impacts half a second apart is matched as well at two lags.
        let m = impacts_at(50, &[20, 25]);
        assert_eq!(why(&m, &bursts(5.0, &[2.25])), Why::Ambiguous);
    }

    #[test]
    fn swells_that_correlate_but_have_no_onset_are_inconclusive() {
        let control = Rate::hz(10);
        let m = impacts_at(90, &FRAMES);
        // Noise whose loudness swells slowly (raised cosines of 400 ms) around each event:
        // correlated with the impacts, but never the sharp rise of a sound's onset.
        let track: Vec<f32> = (0..9 * 16000)
            .map(|i| {
                let t = i as f64 / 16000.0;
                let swell: f64 = FRAMES
                    .iter()
                    .map(|&k| {
                        let d = (t - k as f64 / 10.0) / 0.2;
                        if d.abs() < 1.0 {
                            0.5 + 0.5 * (std::f64::consts::PI * d).cos()
                        } else {
                            0.0
                        }
                    })
                    .sum();
                (((i * 7919) % 13) as f64 / 13.0 - 0.5) as f32 * (0.02 + 0.3 * swell) as f32
            })
            .collect();
        assert!(crate::transform::onsets::detect(&track, 16000).is_empty());
        let c = check(&m, control, &track);
        assert_eq!(c.verdict, Verdict::Inconclusive, "{c:?}");
        assert_eq!(c.inconclusive, Some(Why::NoOnsets));
    }
}
