//! The bounds a plan holds an episode to: its track length and its control rate.

/// The longest track a build writes: an hour at 16 kHz. Generating one holds several
/// full-length copies of it (about 80 bytes per output sample), so this bounds an
/// episode's memory at about 4.6 GB and refuses an absurd rate or step count at planning,
/// before anything is allocated.
pub const MAX_TRACK_SAMPLES: u64 = 3600 * crate::time::SAMPLE_RATE as u64;

/// Control rates a robot dataset can have: OXE's range from 3 to 30 Hz, with room either
/// way. Outside it, a typo (`1e9`, `0.001`) would plan empty or endless tracks.
const RATE_RANGE_HZ: (f64, f64) = (0.1, 1000.0);

/// The track length N of `steps` at `rate`, if the build can make it (up to
/// [`MAX_TRACK_SAMPLES`] samples, and not empty while the episode has steps).
pub fn track_bound(steps: u64, rate: crate::time::Rate) -> std::result::Result<u64, String> {
    let n = rate.track_len(steps);
    // An episode without steps is planned and skipped by the build, which says why.
    if (n == 0 && steps > 0) || n > MAX_TRACK_SAMPLES {
        return Err(format!(
            "{steps} steps at {rate} Hz make a track of {n} samples, outside 1..={MAX_TRACK_SAMPLES} (an hour at 16 kHz)"
        ));
    }
    Ok(n)
}

pub(super) fn plausible_rate(
    dataset: &str,
    rate: crate::time::Rate,
) -> std::result::Result<(), String> {
    let hz = rate.as_f64();
    if hz < RATE_RANGE_HZ.0 || hz > RATE_RANGE_HZ.1 {
        return Err(format!(
            "dataset {dataset:?}: control rate {rate} Hz is outside the plausible {} to {} Hz",
            RATE_RANGE_HZ.0, RATE_RANGE_HZ.1
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::Rate;

    #[test]
    fn tracks_are_bounded_to_an_hour_and_never_empty() {
        assert_eq!(
            track_bound(36_000, Rate::hz(10)).unwrap(),
            MAX_TRACK_SAMPLES
        );
        assert!(track_bound(36_001, Rate::hz(10)).is_err());
        // 0.01 Hz: one step is 1.6 M samples; 688 billion would be 430 000 steps.
        assert!(track_bound(430_000, Rate::new(1, 100).unwrap()).is_err());
        assert!(track_bound(1, Rate::hz(100_000))
            .unwrap_err()
            .contains("0 samples"));
        assert_eq!(track_bound(0, Rate::hz(10)), Ok(0));
    }

    #[test]
    fn rates_outside_a_robots_range_are_refused() {
        assert!(plausible_rate("d", Rate::hz(3)).is_ok());
        assert!(plausible_rate("d", Rate::new(15, 4).unwrap()).is_ok());
        let e = plausible_rate("bridge", Rate::hz(1_000_000_000)).unwrap_err();
        assert!(e.contains("bridge") && e.contains("1000000000 Hz"), "{e}");
        assert!(plausible_rate("d", Rate::new(1, 1000).unwrap()).is_err());
    }
}
