//! Audio onsets: where sudden sound events (knocks, impacts) start in a 16 kHz track.
//!
//! A simple, transparent detector: a 1 ms peak envelope; an onset is a frame whose envelope
//! rises well above both a floor (the track's median level) and everything in the 30 ms
//! before it, with at most one onset per 60 ms. Used to check that generated impacts land
//! at the steps where the video shows them.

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
}
