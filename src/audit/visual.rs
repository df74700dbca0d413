//! An episode's camera view read back from a built dataset: decoded frames for the preview,
//! the motion the pictures plot, and the visual impacts the sync check uses.
//!
//! Impacts are found as the build found them (frames prepared at the detector's own size,
//! [`crate::transform::impacts`]), so re-running the sync check on a built dataset
//! reproduces its `sync_*` columns whatever pack made the audio.

use arrow_array::cast::AsArray;
use arrow_array::Array as _;

use crate::loader::EpisodeData;
use crate::transform::frame_prep;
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
    let mut rgb = Vec::new();
    let (width, height) = each_frame(ep, camera, |_, _, px| {
        rgb.push(px.to_vec());
        Ok(())
    })?;
    Ok(Frames { width, height, rgb })
}

/// Calls `f` with each step's frame of `camera` in turn, decoded into one reused buffer:
/// what is held is one frame, however long the episode. Returns the frame size.
pub fn each_frame(
    ep: &EpisodeData,
    camera: &str,
    mut f: impl FnMut(u32, u32, &[u8]) -> Result<(), String>,
) -> Result<(u32, u32), String> {
    let col = camera_column(camera);
    let bytes = ep
        .steps
        .column_by_name(&col)
        .and_then(|c| c.as_struct_opt())
        .and_then(|s| s.column_by_name("bytes"))
        .and_then(|b| b.as_binary_opt::<i32>())
        .ok_or_else(|| format!("the steps table has no image column {col:?}"))?;
    let mut px = Vec::new();
    let mut size = None;
    for t in 0..bytes.len() {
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
        f(w, h, &px)?;
    }
    size.ok_or_else(|| format!("{col} has no frames"))
}

/// The camera dataset.json names for `dataset`.
pub fn camera_of<'a>(ds: &'a crate::loader::Dataset, dataset: &str) -> Result<&'a str, String> {
    ds.manifest
        .datasets
        .iter()
        .find(|d| d.name == dataset)
        .map(|d| d.camera.as_str())
        .ok_or_else(|| format!("its dataset {dataset:?} is not in dataset.json"))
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

/// Motion of every control interval, as the build's sync check saw it, measured a frame at a
/// time: only the previous prepared frame is kept.
pub struct Motion<'a> {
    spec: &'a VideoSpec,
    previous: Vec<f32>,
    current: Vec<f32>,
    values: Vec<f32>,
}

impl<'a> Motion<'a> {
    pub fn new(spec: &'a VideoSpec) -> Motion<'a> {
        Motion {
            spec,
            previous: Vec::new(),
            current: Vec::new(),
            values: Vec::new(),
        }
    }

    pub fn push(&mut self, width: u32, height: u32, px: &[u8]) -> Result<(), String> {
        self.current.clear();
        frame_prep::prepare_rgb8(width, height, px, self.spec, &mut self.current)
            .map_err(|e| e.to_string())?;
        if !self.previous.is_empty() {
            self.values
                .push(synccheck::mean_abs_diff(&self.previous, &self.current));
        }
        std::mem::swap(&mut self.previous, &mut self.current);
        Ok(())
    }

    /// One value per interval between pushed frames.
    pub fn finish(self) -> Vec<f32> {
        self.values
    }
}

/// Impact strength of every step of the episode's camera, as the build's sync check saw it,
/// decoding one frame at a time.
pub fn episode_impacts(
    ds: &crate::loader::Dataset,
    ep: &EpisodeData,
    dataset: &str,
) -> Result<Vec<f32>, String> {
    let mut tracker = impacts::Tracker::new();
    each_frame(ep, camera_of(ds, dataset)?, |w, h, px| {
        tracker.push_rgb8(w, h, px).map_err(|e| e.to_string())
    })?;
    Ok(tracker.finish().0)
}
