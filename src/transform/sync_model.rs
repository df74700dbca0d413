//! The optional learned sync model (Synchformer, exported by pipelines/synchformer): each
//! episode's audio-visual offset as the field's DeSync measures it, through ONNX Runtime.
//!
//! The model classifies one 4.8 s window into 21 offsets, -2.0 to +2.0 s in 0.2 s steps, so
//! it cannot tell 100 ms from alignment: it is a second opinion beside the sync check, and a
//! dataset-level statistic. As av-benchmark scores an 8 s clip, an episode is judged on its
//! first window and, when longer, its last one; DeSync is the mean |offset| of the two.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::Tensor;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::time::{Rate, SAMPLE_RATE};
use crate::transform::frame_prep;
use crate::transform::frames;
use crate::transform::pack::{
    check_video_ranges, Dim, Files, GraphSpec, VideoSpec, MAX_MANIFEST_BYTES,
};
use crate::transform::runtime::{self, Provider};

/// `sync-model.json`, as export.py writes it.
#[derive(Debug, Clone, Deserialize)]
pub struct SyncModelManifest {
    pub format: String,
    pub format_version: u32,
    pub id: String,
    pub model: String,
    #[serde(default)]
    pub random_init: bool,
    pub graph: GraphSpec,
    pub video: VideoSpec,
    pub audio: AudioSpec,
    pub output: String,
    /// The offset (s) of each output class.
    pub offsets_s: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct AudioSpec {
    pub input: String,
    pub sample_rate: u32,
    pub samples: usize,
}

/// One window's prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowOffset {
    pub start_s: f64,
    /// The most likely class's offset, in Synchformer's sign convention.
    pub offset_s: f64,
    /// Its softmax probability.
    pub confidence: f64,
}

/// An episode's predictions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelOffset {
    pub windows: Vec<WindowOffset>,
    /// Mean |offset| over the windows (av-benchmark's DeSync of one clip).
    pub desync_s: f64,
}

impl SyncModelManifest {
    /// Every size the model is fed by, in range, each refusal naming its field (as a pack's
    /// are): the frames of one window, the audio, the offset classes.
    fn check(&self) -> std::result::Result<(), String> {
        if self.audio.sample_rate != SAMPLE_RATE || self.offsets_s.is_empty() {
            return Err(format!(
                "the model must take {SAMPLE_RATE} Hz audio and name its offset classes"
            ));
        }
        // Synchformer takes 16 frames of 224 x 224; a window's frames stay under 64 Mi values.
        check_video_ranges("video", &self.video, 1, 1 << 26)?;
        let max_audio = 60 * SAMPLE_RATE as usize;
        if !(1..=max_audio).contains(&self.audio.samples) {
            return Err(format!(
                "audio.samples is {}; it must be between 1 and {max_audio} (60 s)",
                self.audio.samples
            ));
        }
        if self.offsets_s.len() > 1000
            || self
                .offsets_s
                .iter()
                .any(|o| !o.is_finite() || o.abs() > 60.0)
        {
            return Err(format!(
                "offsets_s must be at most 1000 finite offsets within 60 s (it has {})",
                self.offsets_s.len()
            ));
        }
        // One offset per class: the output's last dim, where the graph fixes it.
        match self
            .graph
            .outputs
            .get(&self.output)
            .and_then(|t| t.shape.last())
        {
            None => Err(format!("the graph has no output {:?}", self.output)),
            Some(Dim::Fixed(n)) if *n as usize != self.offsets_s.len() => Err(format!(
                "the graph gives {n} classes and offsets_s names {}",
                self.offsets_s.len()
            )),
            Some(_) => Ok(()),
        }
    }
}

pub struct SyncModel {
    pub manifest: SyncModelManifest,
    pub dir: PathBuf,
    session: Session,
}

const FORMAT: &str = "openx-sound-sync-model";

impl SyncModel {
    /// Opens `dir/sync-model.json` and its graph (checked against its sha256 and IO).
    pub fn load(dir: &Path) -> Result<SyncModel> {
        let path = dir.join("sync-model.json");
        let bytes = crate::paths::read_bounded(&path, MAX_MANIFEST_BYTES)
            .map_err(|e| Error::io(e, "cannot read the sync model", &path))?;
        let manifest: SyncModelManifest =
            serde_json::from_slice(&bytes).map_err(|e| Error::json(&e, &path))?;
        let bad = |m: String| Error::schema(m, &path);
        if manifest.format != FORMAT || manifest.format_version != 1 {
            return Err(bad(format!(
                "not an {FORMAT} of version 1 (format {:?} version {})",
                manifest.format, manifest.format_version
            )));
        }
        manifest.check().map_err(bad)?;
        let files = Files::Dir {
            dir,
            manifest: "sync-model.json",
        };
        let (held, _) = files.graph("graph", &manifest.graph)?;
        let file = files.path("graph", &manifest.graph.file)?;
        let session = runtime::open_session(
            (Provider::Cpu, None),
            held.as_deref(),
            &file,
            "sync model",
            &manifest.graph,
        )?;
        Ok(SyncModel {
            manifest,
            dir: dir.to_path_buf(),
            session,
        })
    }

    /// The window length, s.
    pub fn window_s(&self) -> f64 {
        self.manifest.audio.samples as f64 / f64::from(SAMPLE_RATE)
    }

    /// The episode's offsets: `rgb` its decoded frames (`width` x `height`, one per control
    /// step), `audio` its 16 kHz track. None when the episode is shorter than one window.
    pub fn predict(
        &mut self,
        (width, height, rgb): (u32, u32, &[Vec<u8>]),
        control: Rate,
        audio: &[f32],
    ) -> Result<Option<ModelOffset>> {
        let n = self.manifest.audio.samples;
        if audio.len() < n || rgb.is_empty() {
            return Ok(None);
        }
        let mut starts = vec![0usize];
        if audio.len() > n {
            starts.push(audio.len() - n);
        }
        let mut windows = Vec::new();
        for start in starts {
            let frames = self.window_frames((width, height, rgb), control, start)?;
            let logits = self.run(frames, &audio[start..start + n])?;
            let start_s = start as f64 / f64::from(SAMPLE_RATE);
            windows.push(window_offset(&self.manifest, &logits, start_s)?);
        }
        let desync_s = windows.iter().map(|w| w.offset_s.abs()).sum::<f64>() / windows.len() as f64;
        Ok(Some(ModelOffset { windows, desync_s }))
    }

    /// The window's frames at the model's rate from sample `start` on: model frame j shows
    /// the control step at its time (hold-last), prepared as the manifest says.
    fn window_frames(
        &self,
        (width, height, rgb): (u32, u32, &[Vec<u8>]),
        control: Rate,
        start: usize,
    ) -> Result<Vec<f32>> {
        let v = &self.manifest.video;
        // The model frame of sample `start`, rounded down: the window starts on a frame.
        let first = (start as u128 * v.fps.num() as u128
            / (u128::from(SAMPLE_RATE) * v.fps.den() as u128)) as u64;
        let mut out = Vec::with_capacity(v.window_frames * v.frame_len());
        for j in 0..v.window_frames as u64 {
            let k = frames::source_index(first + j, v.fps, control).min(rgb.len() as u64 - 1);
            frame_prep::prepare_rgb8(width, height, &rgb[k as usize], v, &mut out)
                .map_err(|e| Error::Invalid(format!("step {k}: {e}")))?;
        }
        Ok(out)
    }

    fn run(&mut self, frames: Vec<f32>, audio: &[f32]) -> Result<Vec<f32>> {
        let m = &self.manifest;
        let fail = |e: ort::Error| Error::Invalid(format!("sync model {}: {e}", m.id));
        let [h, w] = m.video.size;
        let video = Tensor::from_array((
            vec![
                1i64,
                m.video.window_frames as i64,
                3,
                i64::from(h),
                i64::from(w),
            ],
            frames,
        ))
        .map_err(fail)?;
        let sound =
            Tensor::from_array((vec![1i64, audio.len() as i64], audio.to_vec())).map_err(fail)?;
        let out = self
            .session
            .run(ort::inputs![m.video.input.as_str() => video, m.audio.input.as_str() => sound])
            .map_err(fail)?;
        let (_, logits) = out[m.output.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(fail)?;
        Ok(logits.to_vec())
    }
}

/// One window's offset from the model's logits: one per offset class, all finite. A NaN or
/// infinite logit has no most likely class, so it is an error for the episode, never an
/// offset computed from it (nor a `null` confidence in a file).
fn window_offset(m: &SyncModelManifest, logits: &[f32], start_s: f64) -> Result<WindowOffset> {
    if logits.len() != m.offsets_s.len() {
        return Err(Error::Invalid(format!(
            "sync model {}: {} logits for {} offset classes",
            m.id,
            logits.len(),
            m.offsets_s.len()
        )));
    }
    if let Some(i) = logits.iter().position(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!(
            "sync model {}: the window at {start_s:.2} s gave a non-finite output ({} at class {i})",
            m.id, logits[i]
        )));
    }
    let (class, confidence) = most_likely(logits);
    Ok(WindowOffset {
        start_s,
        offset_s: m.offsets_s[class],
        confidence,
    })
}

/// The most likely class and its softmax probability (the first on ties; 0 and 0 for none).
pub fn most_likely(logits: &[f32]) -> (usize, f64) {
    let Some((class, &top)) =
        logits
            .iter()
            .enumerate()
            .fold(None, |best: Option<(usize, &f32)>, (i, v)| match best {
                Some((_, b)) if *b >= *v => best,
                _ => Some((i, v)),
            })
    else {
        return (0, 0.0);
    };
    let sum: f64 = logits
        .iter()
        .map(|&v| (f64::from(v) - f64::from(top)).exp())
        .sum();
    (class, 1.0 / sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_most_likely_class_and_its_probability() {
        let (c, p) = most_likely(&[0.0, 2.0, 1.0, 2.0]);
        assert_eq!(c, 1);
        let e = [0.0f64, 2.0, 1.0, 2.0].map(f64::exp);
        assert!((p - e[1] / e.iter().sum::<f64>()).abs() < 1e-12);
        assert_eq!(most_likely(&[]), (0, 0.0));
        assert_eq!(most_likely(&[3.0]), (0, 1.0));
    }

    fn twin() -> SyncModelManifest {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/packs/sync-twin");
        serde_json::from_slice(&std::fs::read(dir.join("sync-model.json")).unwrap()).unwrap()
    }

    #[test]
    fn a_non_finite_output_is_an_error_not_an_offset() {
        let m = twin();
        let n = m.offsets_s.len();
        let mut logits = vec![0.0f32; n];
        logits[n / 2] = 1.0;
        let w = window_offset(&m, &logits, 0.0).unwrap();
        assert_eq!(w.offset_s, m.offsets_s[n / 2]);
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            logits[1] = bad;
            let e = window_offset(&m, &logits, 1.5).unwrap_err().to_string();
            assert!(e.contains("non-finite") && e.contains("1.50 s"), "{e}");
        }
        assert!(window_offset(&m, &[0.0; 2], 0.0).is_err());
    }

    #[test]
    fn a_sync_models_sizes_are_range_checked_as_a_packs_are() {
        twin().check().unwrap();
        type Edit = Box<dyn Fn(&mut SyncModelManifest)>;
        let cases: Vec<(&str, Edit)> = vec![
            (
                "video.size[0] is 4097",
                Box::new(|m| m.video.size = [4097, 224]),
            ),
            ("values per run", Box::new(|m| m.video.size = [4096, 4096])),
            (
                "video.window_frames is 0",
                Box::new(|m| m.video.window_frames = 0),
            ),
            ("audio.samples is 0", Box::new(|m| m.audio.samples = 0)),
            ("finite offsets", Box::new(|m| m.offsets_s[0] = f64::NAN)),
        ];
        for (want, edit) in cases {
            let mut m = twin();
            edit(&mut m);
            let e = m.check().unwrap_err();
            assert!(e.contains(want), "{want}: {e}");
        }
    }
}
