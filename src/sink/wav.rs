//! Plain 16 kHz WAV files for listening (hound), written atomically.

use std::path::Path;

use crate::atomic::AtomicFile;
use crate::model::AudioTrack;

/// Writes a track as 16-bit PCM mono (the most widely playable form; the float track stays the source of truth).
pub fn write(path: &Path, track: &AudioTrack) -> std::io::Result<()> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: track.sample_rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut file = AtomicFile::create(path)?;
    {
        let mut w = hound::WavWriter::new(&mut file, spec).map_err(std::io::Error::other)?;
        for &x in &track.samples {
            w.write_sample((x.clamp(-1.0, 1.0) * i16::MAX as f32).round() as i16)
                .map_err(std::io::Error::other)?;
        }
        w.finalize().map_err(std::io::Error::other)?;
    }
    file.commit()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::AudioStats;

    #[test]
    fn round_trips_through_hound() {
        let dir = tempfile::tempdir().unwrap();
        let samples: Vec<f32> = (0..1600).map(|i| (i as f32 * 0.05).sin() * 0.5).collect();
        let stats = AudioStats {
            peak: 0.5,
            rms_dbfs: -9.0,
            clip_fraction: 0.0,
            silent_fraction: 0.0,
            dc_offset: 0.0,
        };
        let t = AudioTrack {
            sample_rate: 16_000,
            samples: samples.clone(),
            boundaries: vec![0, 1600],
            stats,
            windows: vec![],
            fit_padded: 0,
            fit_trimmed: 0,
            sync: None,
            probe: None,
        };
        let p = dir.path().join("a.wav");
        write(&p, &t).unwrap();
        let mut r = hound::WavReader::open(&p).unwrap();
        assert_eq!(r.spec().sample_rate, 16_000);
        let back: Vec<i16> = r.samples::<i16>().map(|s| s.unwrap()).collect();
        assert_eq!(back.len(), 1600);
        assert!(back
            .iter()
            .zip(&samples)
            .all(|(&b, &s)| (b as f32 / 32767.0 - s).abs() < 1e-4));
    }
}
