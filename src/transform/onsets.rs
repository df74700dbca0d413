//! Audio onsets: where sudden sound events (knocks, impacts) start in a 16 kHz track.
//!
//! Two views of the same thing. [`detect`] lists onsets: a 1 ms peak envelope, an onset
//! where it rises well above both a floor (the track's median level) and everything in the
//! 30 ms before it, at most one per 60 ms (the audit's pictures, the reference pack's tests).
//! [`strength`] is what the sync check correlates: an onset strength every 10 ms that holds
//! up under the bed a V2A model lays under its events (room tone, broadband noise, hum):
//! spectral flux above 400 Hz (hum and its low harmonics left out), each frequency bin
//! against its own median level over the track, counted only where it stands five times
//! above it (a steady bed, noise or hum, almost never does; an event does in the bins it
//! fills), in log; a rise counts by how much it exceeds the rise 30-50 ms before (an onset
//! comes from next to nothing, a swell rises as much every 10 ms), and the local median
//! (250 ms each side) is taken off, so a slow swell (a slide, a drone) is not an onset.

use realfft::RealFftPlanner;

/// Detected onset positions, in samples.
pub fn detect(samples: &[f32], sample_rate: u32) -> Vec<u64> {
    let hop = (sample_rate / 1000).max(1) as usize;
    let env: Vec<f32> = samples
        .chunks(hop)
        .map(|c| c.iter().fold(0f32, |m, x| m.max(x.abs())))
        .collect();
    if env.is_empty() {
        return Vec::new();
    }
    let mut sorted = env.clone();
    sorted.sort_by(f32::total_cmp);
    let median = sorted[sorted.len() / 2];
    let floor = (6.0 * median).max(0.02);
    let (look_back, refractory) = (30usize, 60usize);
    let mut onsets = Vec::new();
    let mut last: Option<usize> = None;
    for m in 1..env.len() {
        if env[m] < floor || last.is_some_and(|l| m - l < refractory) {
            continue;
        }
        let before = env[m.saturating_sub(look_back)..m]
            .iter()
            .fold(0f32, |a, &b| a.max(b));
        if env[m] > 3.0 * before.max(median) {
            // Refine to the first sample of the frame that crosses half the frame's peak.
            let start = m * hop;
            let half = env[m] * 0.5;
            let off = samples[start..(start + hop).min(samples.len())]
                .iter()
                .position(|x| x.abs() >= half)
                .unwrap_or(0);
            onsets.push((start + off) as u64);
            last = Some(m);
        }
    }
    onsets
}

/// Analysis frame (16 ms), hop (10 ms: the sync check's grid) and the lowest bin kept.
const FRAME: usize = 256;
const HOP: usize = 160;
const LOW_HZ: f64 = 400.0;
/// A bin counts from this many times its median level (a Rayleigh magnitude, steady noise,
/// passes it once in 30 million draws).
const EXCESS: f32 = 5.0;
/// Cells of local median taken off each side (250 ms).
const MEDIAN_CELLS: usize = 25;

/// Strength below which a cell is the bed's own flicker (a few bins barely past five times
/// their level), and the strength one onset must reach: several bins ten times their level,
/// which steady noise of any loudness does not reach.
const FLOOR: f64 = 0.5;
const EVENT: f64 = 2.0;

/// Events a second above which a track is a texture (noise whose spectrum steps every few
/// tens of ms, rain, a rattle), not sounds that start at moments a video can show.
const MAX_EVENTS_PER_S: f64 = 4.0;

/// Whether something starts in the track: [`strength`] reaches an event somewhere, and its
/// events (50 ms apart at least) are sparse enough to be events.
pub fn any(samples: &[f32]) -> bool {
    let s = strength(samples);
    let mut events = 0usize;
    let mut last: Option<usize> = None;
    for (i, &v) in s.iter().enumerate() {
        if v >= EVENT && last.is_none_or(|l| i - l >= 5) {
            events += 1;
            last = Some(i);
        }
    }
    let seconds = samples.len() as f64 / 16_000.0;
    events > 0 && (events as f64) <= MAX_EVENTS_PER_S * seconds.max(1.0)
}

/// Onset strength of a 16 kHz track, one value per 10 ms cell (cell i covers samples
/// `[160 i, 160 (i + 1))`), zero where nothing starts.
pub fn strength(samples: &[f32]) -> Vec<f64> {
    let cells = samples.len() / HOP;
    if cells < 2 {
        return vec![0.0; cells];
    }
    let fft = RealFftPlanner::<f32>::new().plan_fft_forward(FRAME);
    let window: Vec<f32> = (0..FRAME)
        .map(|i| (0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / FRAME as f64).cos()) as f32)
        .collect();
    let low = (LOW_HZ * FRAME as f64 / 16_000.0).ceil() as usize;
    let bins = FRAME / 2 + 1 - low;
    // Magnitudes, cell by cell: the frame centred on the cell's middle.
    let mut mags = vec![0f32; cells * bins];
    let (mut input, mut spec) = (fft.make_input_vec(), fft.make_output_vec());
    for i in 0..cells {
        let centre = i * HOP + HOP / 2;
        for (k, v) in input.iter_mut().enumerate() {
            let at = (centre + k).checked_sub(FRAME / 2);
            *v = at.and_then(|a| samples.get(a)).copied().unwrap_or(0.0) * window[k];
        }
        if fft.process(&mut input, &mut spec).is_err() {
            return vec![0.0; cells];
        }
        for (b, c) in spec[low..].iter().enumerate() {
            mags[i * bins + b] = c.norm();
        }
    }
    // Each bin against its own median level: a steady bed is ~1, an event stands out.
    let mut col = vec![0f32; cells];
    let mut level = vec![0f32; bins];
    for (b, l) in level.iter_mut().enumerate() {
        for (i, c) in col.iter_mut().enumerate() {
            *c = mags[i * bins + b];
        }
        col.sort_by(f32::total_cmp);
        *l = col[cells / 2].max(1e-7);
    }
    // Each bin's log magnitude. A bin rises when it jumps to more than twice what it was in
    // the two frames before (a knock fills its bins within a frame; a swell, however loud,
    // rises a little each frame) and stands five times above its median level (steady
    // noise or hum of any loudness almost never does). The track's own start and end are no onsets: cells whose frame
    // reaches past either count 0 (a sound cut by the edge spreads into every bin).
    let log: Vec<f32> = mags.iter().map(|v| (v + 1e-9).ln()).collect();
    let jump = std::f32::consts::LN_2;
    let first = (FRAME / 2).div_ceil(HOP) + 2;
    let last = (samples.len().saturating_sub(FRAME / 2) / HOP).min(cells);
    let mut flux = vec![0f64; cells];
    for i in first..last {
        let row = |k: usize| &log[k * bins..(k + 1) * bins];
        let (a, b, c) = (row(i - 2), row(i - 1), row(i));
        flux[i] = (0..bins)
            .filter(|&k| mags[i * bins + k] > EXCESS * level[k])
            .map(|k| f64::from((c[k] - a[k].max(b[k]) - jump).max(0.0)))
            .sum();
    }
    // Less the local median: what stays is what starts.
    let mut out = vec![0f64; cells];
    let mut win = Vec::with_capacity(2 * MEDIAN_CELLS + 1);
    for i in 0..cells {
        win.clear();
        win.extend_from_slice(
            &flux[i.saturating_sub(MEDIAN_CELLS)..(i + MEDIAN_CELLS + 1).min(cells)],
        );
        win.sort_by(f64::total_cmp);
        let v = flux[i] - win[win.len() / 2];
        out[i] = if v >= FLOOR { v } else { 0.0 };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_clicks_in_noise_and_nothing_in_steady_noise() {
        let sr = 16_000;
        let mut x: Vec<f32> = (0..sr * 2)
            .map(|i| 0.002 * ((i as f32 * 12.9898).sin() * 43758.547).fract())
            .collect();
        let steady = detect(&x, sr as u32);
        assert!(steady.is_empty(), "{steady:?}");
        for &at in &[4000usize, 12000, 25000] {
            for k in 0..800 {
                x[at + k] += 0.6 * (-(k as f32) / 150.0).exp() * ((k as f32) * 0.3).sin().signum();
            }
        }
        let found = detect(&x, sr as u32);
        assert_eq!(found.len(), 3, "{found:?}");
        for (f, want) in found.iter().zip([4000u64, 12000, 25000]) {
            assert!(f.abs_diff(want) <= 16, "{f} vs {want}");
        }
    }

    #[test]
    fn onset_strength_stands_out_of_noise_and_hum_as_loud_as_the_knocks() {
        let sr = 16_000usize;
        let knock = |k: usize| {
            0.6 * (-(k as f32) / 400.0).exp()
                * (k as f32 * 2.0 * std::f32::consts::PI * 1800.0 / sr as f32).sin()
        };
        let at = [8000usize, 20000, 33000];
        let mut x = vec![0f32; sr * 3];
        for &a in &at {
            for k in 0..2000 {
                x[a + k] += knock(k);
            }
        }
        // Hum and white noise, each as loud as a knock over its first 20 ms.
        let p: f32 = (0..320).map(|k| knock(k).powi(2)).sum::<f32>() / 320.0;
        let mut seed = 1u64;
        for (i, v) in x.iter_mut().enumerate() {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = ((seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0;
            *v += u * (3.0 * p).sqrt();
            *v += (2.0 * p).sqrt()
                * (i as f32 * 2.0 * std::f32::consts::PI * 120.0 / sr as f32).sin();
        }
        let s = strength(&x);
        assert!(any(&x));
        // The same noise and hum without the knocks: nothing starts.
        let bed: Vec<f32> = x
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let k = at
                    .iter()
                    .find(|&&a| i >= a && i < a + 2000)
                    .map_or(0.0, |&a| knock(i - a));
                v - k
            })
            .collect();
        assert!(
            !any(&bed),
            "{:?}",
            strength(&bed).iter().cloned().fold(0.0, f64::max)
        );
        let mut best: Vec<usize> = (0..s.len()).collect();
        best.sort_by(|a, b| s[*b].total_cmp(&s[*a]));
        for &a in &at {
            let cell = a / 160;
            assert!(
                best[..6].iter().any(|&c| c.abs_diff(cell) <= 1),
                "{a}: {:?}",
                &best[..6]
            );
        }
    }
}
