//! An episode made ready for the model: each video input's frames preprocessed, and the visual
//! impacts the sync check reads.

use super::*;
use crate::model::{DType, Episode};
use crate::time::Rate;
use crate::transform::frames::{self};
use crate::transform::impacts;
use crate::transform::pack::Pack;

/// An episode ready for the model: its camera frames preprocessed for each video input.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub steps: u64,
    pub control: Rate,
    pub seed: u64,
    /// Per video input, every control step's C·H·W normalized floats, back to back.
    pub(super) frames: Vec<Vec<f32>>,
    /// Impact strength of every control step ([`impacts`]), for the sync check: measured on
    /// the detector's own frame size, whatever the pack's inputs are.
    pub impacts: Vec<f32>,
    /// The instruction a text-conditioned pack reads (`None`: the empty text).
    pub text: Option<String>,
    /// Every frame of the camera is blank (no value above 2): the audio is made from black
    /// frames, which the build reports for the episode.
    pub blank: bool,
}

impl Prepared {
    /// Decodes and preprocesses every frame of `camera` once (model frames that repeat a
    /// control step share it).
    pub fn from_episode(
        ep: &Episode,
        camera: &str,
        control: Rate,
        seed: u64,
        pack: &Pack,
    ) -> std::result::Result<Prepared, SynthError> {
        let col = ep
            .views()
            .find(|c| c.leaf.key == camera || c.leaf.short_key(&ep.steps_prefix) == camera)
            .ok_or_else(|| SynthError::NoCamera(camera.to_string()))?;
        if ep.num_steps == 0 {
            return Err(SynthError::NoSteps);
        }
        if col.leaf.dtype != DType::Uint8 {
            return Err(SynthError::Frame {
                key: col.leaf.key.clone(),
                step: 0,
                message: "a model's video input needs an 8-bit RGB camera view, not depth".into(),
            });
        }
        let mut per_input: Vec<Vec<f32>> = pack
            .manifest
            .video
            .iter()
            .map(|v| Vec::with_capacity(ep.num_steps * v.frame_len()))
            .collect();
        thread_local! {
            // Decoded pixels of the current frame; one allocation per worker thread.
            static PIXELS: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        let mut tracker = impacts::Tracker::new();
        let mut blank = true;
        PIXELS.with(|px| {
            let px = &mut *px.borrow_mut();
            for t in 0..ep.num_steps {
                let fail = |message: String| SynthError::Frame {
                    key: col.leaf.key.clone(),
                    step: t,
                    message,
                };
                let bytes = col.bytes_step(t).ok_or_else(|| fail("no frame".into()))?;
                let (w, h) =
                    frames::decode_rgb8_into(bytes, px).map_err(|e| fail(e.to_string()))?;
                // Stops at the first lit value: one comparison per frame of any real video.
                blank = blank && !px.iter().any(|&p| p > 2);
                for (v, spec) in pack.manifest.video.iter().enumerate() {
                    frames::prepare_rgb8(w, h, px, spec, &mut per_input[v])
                        .map_err(|e| fail(e.to_string()))?;
                }
                tracker
                    .push_rgb8(w, h, px)
                    .map_err(|e| fail(e.to_string()))?;
            }
            Ok::<(), SynthError>(())
        })?;
        Ok(Prepared {
            steps: ep.num_steps as u64,
            control,
            seed,
            frames: per_input,
            impacts: tracker.finish().0,
            text: pack.manifest.text.as_ref().and(ep.instruction()),
            blank,
        })
    }

    /// From already prepared frames (`[video input][step]`); for tests and other sources.
    pub fn from_frames(
        frames: Vec<Vec<Vec<f32>>>,
        control: Rate,
        seed: u64,
    ) -> std::result::Result<Prepared, SynthError> {
        let steps = frames.first().map_or(0, Vec::len) as u64;
        if steps == 0 {
            return Err(SynthError::NoSteps);
        }
        let frame_len = frames.first().and_then(|f| f.first()).map_or(0, Vec::len);
        let frames: Vec<Vec<f32>> = frames.into_iter().map(|v| v.concat()).collect();
        Ok(Prepared {
            steps,
            control,
            seed,
            // Frames of the detector's size are read by it; others give no visual events.
            impacts: frames
                .first()
                .filter(|_| frame_len == impacts::FRAME_LEN)
                .map_or_else(Vec::new, |f| impacts::strength(f)),
            frames,
            text: None,
            blank: false,
        })
    }
}
