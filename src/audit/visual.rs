//! An episode's camera view read back from a built dataset: decoded frames for the preview,
//! the motion the pictures plot, and the visual impacts the sync check uses.
//!
//! Impacts are found as the build found them (frames prepared at the detector's own size,
//! [`crate::transform::impacts`]), so re-running the sync check on a built dataset
//! reproduces its `sync_*` columns whatever pack made the audio.

use arrow_array::cast::AsArray;
use arrow_array::Array as _;

use crate::loader::EpisodeData;
use crate::transform::frames;
use crate::transform::impacts;
use crate::transform::pack::VideoSpec;
use crate::transform::synccheck;

/// The camera frames of one episode, decoded.
pub struct Frames {
    pub width: u32,
    pub height: u32,
    /// Packed RGB24, one per step.
    pub rgb: Vec<Vec<u8>>,
}

/// The steps-table column of a camera key (`observation/image` → `observation.image`).
pub fn camera_column(camera: &str) -> String {
    camera.replace('/', ".")
}

/// Decodes every step's frame of `camera` (a key as dataset.json names it).
pub fn decode_frames(ep: &EpisodeData, camera: &str) -> Result<Frames, String> {
    let col = camera_column(camera);
    let bytes = ep
        .steps
        .column_by_name(&col)
        .and_then(|c| c.as_struct_opt())
        .and_then(|s| s.column_by_name("bytes"))
        .and_then(|b| b.as_binary_opt::<i32>())
        .ok_or_else(|| format!("the steps table has no image column {col:?}"))?;
    let mut rgb = Vec::with_capacity(bytes.len());
    let mut size = None;
    for t in 0..bytes.len() {
        let mut px = Vec::new();
        let (w, h) = frames::decode_rgb8_into(bytes.value(t), &mut px)
            .map_err(|e| format!("step {t} of {col}: {e}"))?;
        match size {
            None => size = Some((w, h)),
            Some(s) if s != (w, h) => {
                return Err(format!(
                    "step {t} of {col} is {w}x{h}, step 0 is {}x{}",
                    s.0, s.1
                ))
            }
            Some(_) => {}
        }
        rgb.push(px);
    }
    let (width, height) = size.ok_or_else(|| format!("{col} has no frames"))?;
    Ok(Frames { width, height, rgb })
}

/// Decodes every step's frame of the camera dataset.json names for the episode's dataset.
pub fn episode_frames(
    ds: &crate::loader::Dataset,
    ep: &EpisodeData,
    dataset: &str,
) -> Result<Frames, String> {
    let camera = ds
        .manifest
        .datasets
        .iter()
        .find(|d| d.name == dataset)
        .map(|d| d.camera.as_str())
        .ok_or_else(|| format!("its dataset {dataset:?} is not in dataset.json"))?;
    decode_frames(ep, camera)
}

/// The frame preparation motion is measured with: the reference pack's first video input.
pub fn reference_spec() -> crate::Result<VideoSpec> {
    crate::transform::pack::Pack::embedded()?
        .manifest
        .video
        .into_iter()
        .next()
        .ok_or_else(|| crate::Error::Invalid("the reference pack has no video input".into()))
}

/// Motion of every control interval, as the build's sync check saw it.
pub fn motion(frames: &Frames, spec: &VideoSpec) -> Result<Vec<f32>, String> {
    let n = spec.frame_len();
    let mut prepared = Vec::with_capacity(n * frames.rgb.len());
    for px in &frames.rgb {
        frames::prepare_rgb8(frames.width, frames.height, px, spec, &mut prepared)
            .map_err(|e| e.to_string())?;
    }
    Ok(synccheck::motion(&prepared, n))
}

/// Impact strength of every step, as the build's sync check saw it.
pub fn impacts(frames: &Frames) -> Result<Vec<f32>, String> {
    let mut tracker = impacts::Tracker::new();
    for px in &frames.rgb {
        tracker
            .push_rgb8(frames.width, frames.height, px)
            .map_err(|e| e.to_string())?;
    }
    Ok(tracker.finish().0)
}
