//! An episode made ready for the model: each video input's frames preprocessed, the motion the sync check reads.

use super::*;
use crate::model::{DType, Episode};
use crate::time::Rate;
use crate::transform::frames::{self};
use crate::transform::pack::Pack;
use crate::transform::synccheck;

/// An episode ready for the model: its camera frames preprocessed for each video input.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub steps: u64,
    pub control: Rate,
    pub seed: u64,
    /// Per video input, every control step's C·H·W normalized floats, back to back.
    pub(super) frames: Vec<Vec<f32>>,
    /// Motion of every control interval in the first video input, for the sync check.
    pub motion: Vec<f32>,
    /// The instruction a text-conditioned pack reads (`None`: the empty text).
    pub text: Option<String>,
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
        let mut motion = Vec::with_capacity(ep.num_steps.saturating_sub(1));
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
                for (v, spec) in pack.manifest.video.iter().enumerate() {
                    frames::prepare_rgb8(w, h, px, spec, &mut per_input[v])
                        .map_err(|e| fail(e.to_string()))?;
                }
                // While the last two frames are still in cache.
                if let (Some(f), Some(spec), true) =
                    (per_input.first(), pack.manifest.video.first(), t > 0)
                {
                    let n = spec.frame_len();
                    if let (Some(a), Some(b)) =
                        (f.get((t - 1) * n..t * n), f.get(t * n..(t + 1) * n))
                    {
                        motion.push(synccheck::mean_abs_diff(a, b));
                    }
                }
            }
            Ok::<(), SynthError>(())
        })?;
        Ok(Prepared {
            steps: ep.num_steps as u64,
            control,
            seed,
            frames: per_input,
            motion,
            text: pack.manifest.text.as_ref().and(ep.instruction()),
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
            motion: frames
                .first()
                .map_or_else(Vec::new, |f| synccheck::motion(f, frame_len)),
            frames,
            text: None,
        })
    }
}
