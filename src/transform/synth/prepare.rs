//! An episode made ready for the model: each video input's frames preprocessed, and the visual
//! impacts the sync check reads.

use super::outputs::SynthError;
use crate::model::{DType, Episode};
use crate::time::Rate;
use crate::transform::frame_prep;
use crate::transform::frames;
use crate::transform::impacts;
use crate::transform::pack::Pack;

/// An episode ready for the model: its camera frames preprocessed for each video input.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub steps: u64,
    pub control: Rate,
    pub seed: u64,
    /// Per video input, every control step's C·H·W model values, back to back.
    pub(super) frames: Vec<InputFrames>,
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
        // A unit encoder's input is prepared when its units are encoded, from the camera's
        // encoded frames: held prepared, a 384² CLIP frame is ~1 MB a step.
        let lazy = pack.manifest.unit_inputs();
        let camera: std::sync::Arc<[bytes::Bytes]> = if lazy.contains(&true) {
            (0..ep.num_steps)
                .map(|t| col.bytes_step(t).map(bytes::Bytes::copy_from_slice))
                .collect::<Option<Vec<_>>>()
                .unwrap_or_default()
                .into()
        } else {
            std::sync::Arc::from(Vec::new())
        };
        let mut per_input: Vec<InputFrames> = pack
            .manifest
            .video
            .iter()
            .zip(&lazy)
            .map(|(v, &lazy)| match lazy {
                true => InputFrames::Encoded {
                    camera: camera.clone(),
                    spec: v.clone(),
                },
                false => InputFrames::Levels {
                    levels: Vec::with_capacity(ep.num_steps * v.frame_len()),
                    maps: Vec::with_capacity(ep.num_steps),
                },
            })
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
                    per_input[v]
                        .push(w, h, px, spec)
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
            frames: frames.into_iter().map(InputFrames::Floats).collect(),
            text: None,
            blank: false,
        })
    }
}

/// One video input's prepared frames. Kept as integer levels with each frame's map to the
/// model's floats (half their memory, the same bits: [`frame_prep::prepare_rgb8_levels`]), or
/// as the floats themselves when a level would not fit 16 bits or the frames came prepared,
/// or (a unit encoder's input) as the camera's encoded frames, prepared when read: the same
/// bits again, in memory that does not grow with the frame size.
#[derive(Debug, Clone)]
pub(super) enum InputFrames {
    Levels {
        levels: Vec<u16>,
        maps: Vec<frame_prep::Affine>,
    },
    Floats(Vec<f32>),
    Encoded {
        camera: std::sync::Arc<[bytes::Bytes]>,
        spec: crate::transform::pack::VideoSpec,
    },
}

impl InputFrames {
    /// Prepares and keeps the next frame.
    fn push(
        &mut self,
        w: u32,
        h: u32,
        px: &[u8],
        spec: &crate::transform::pack::VideoSpec,
    ) -> std::result::Result<(), frames::FrameError> {
        match self {
            InputFrames::Levels { levels, maps } => {
                if let Some(map) = frame_prep::prepare_rgb8_levels(w, h, px, spec, levels)? {
                    maps.push(map);
                    return Ok(());
                }
                // Too wide for levels: this input's frames so far become floats, as they are.
                let per = spec.frame_len().max(1);
                let mut floats = Vec::with_capacity(levels.len() + per);
                for (map, frame) in maps.iter().zip(levels.chunks_exact(per)) {
                    map.extend(frame, &mut floats);
                }
                frame_prep::prepare_rgb8(w, h, px, spec, &mut floats)?;
                *self = InputFrames::Floats(floats);
                Ok(())
            }
            InputFrames::Floats(floats) => frame_prep::prepare_rgb8(w, h, px, spec, floats),
            InputFrames::Encoded { .. } => Ok(()), // prepared when read
        }
    }

    /// Appends frame `k` (`per` values) as the model's floats; `None` past the end.
    pub(super) fn extend_frame(&self, k: usize, per: usize, out: &mut Vec<f32>) -> Option<()> {
        match self {
            InputFrames::Levels { levels, maps } => {
                maps.get(k)?
                    .extend(levels.get(k * per..(k + 1) * per)?, out);
            }
            InputFrames::Floats(floats) => {
                out.extend_from_slice(floats.get(k * per..(k + 1) * per)?)
            }
            InputFrames::Encoded { camera, spec } => {
                thread_local! {
                    static PIXELS: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
                }
                // Every frame decoded once when the episode was prepared: this cannot fail
                // but for memory.
                PIXELS.with(|px| {
                    let px = &mut *px.borrow_mut();
                    let (w, h) = frames::decode_rgb8_into(camera.get(k)?, px).ok()?;
                    frame_prep::prepare_rgb8(w, h, px, spec, out).ok()
                })?;
            }
        }
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transform::pack::{Filter, Resize, VideoSpec};

    #[test]
    fn frames_kept_as_levels_or_turned_to_floats_give_the_model_the_same_bits() {
        let spec = VideoSpec {
            input: "frames".into(),
            fps: Rate::hz(25),
            window_frames: 1,
            size: [2, 2],
            resize: Resize::Stretch,
            filter: Filter::Box,
            range: [-1.0, 1.0],
            mean: [0.48, 0.46, 0.41],
            std: [0.27, 0.26, 0.28],
            layout: "NTCHW".into(),
        };
        let frame = |side: usize, seed: usize| -> Vec<u8> {
            (0..side * side * 3)
                .map(|i| ((i * 31 + seed * 7) % 251) as u8)
                .collect()
        };
        // 32 px frames fit 16-bit levels; a 68 px frame does not, and turns the input to floats.
        let sides = [32usize, 32, 68, 32];
        let mut kept = InputFrames::Levels {
            levels: Vec::new(),
            maps: Vec::new(),
        };
        let mut levels_after_two = false;
        for (i, &side) in sides.iter().enumerate() {
            kept.push(side as u32, side as u32, &frame(side, i), &spec)
                .unwrap();
            if i == 1 {
                levels_after_two = matches!(kept, InputFrames::Levels { .. });
            }
        }
        assert!(levels_after_two);
        assert!(matches!(kept, InputFrames::Floats(_)));
        let per = spec.frame_len();
        for (i, &side) in sides.iter().enumerate() {
            let (mut got, mut want) = (Vec::new(), Vec::new());
            kept.extend_frame(i, per, &mut got).unwrap();
            frame_prep::prepare_rgb8(side as u32, side as u32, &frame(side, i), &spec, &mut want)
                .unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "frame {i}");
        }
        assert!(kept
            .extend_frame(sides.len(), per, &mut Vec::new())
            .is_none());
    }
}
