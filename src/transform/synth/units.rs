//! Unit encoders (`iterative.units`): each distinct unit of frames of an episode encoded
//! once, in chunks, and its features gathered into every window that holds it.
//!
//! A unit is named by the control steps its frames show (a held step repeats across 8 or
//! 25 fps slots, and overlapping windows share slots), so two units with the same steps are
//! the same input and get the same features. Chunks are cut from one episode's units in the
//! order its windows first meet them, so an episode's features never depend on the other
//! episodes of a call.

use std::collections::HashMap;

use ort::session::Session;
use ort::value::TensorRef;

use super::inputs::{Job, Named, Windows};
use super::outputs::{model_err, SynthError};
use super::prepare::Prepared;
use super::StageTimes;
use crate::measure::CpuTimer;
use crate::transform::frames::source_index;
use crate::transform::pack::{PackManifest, UnitSpec, VideoSpec};

/// One unit encoder's distinct units of one episode and their features.
struct Encoded {
    index: HashMap<Vec<u32>, usize>,
    values: Vec<f32>,
    /// The output's dims after N (`[k, D]`) and its values per unit.
    tail: Vec<i64>,
    per: usize,
}

/// The features of the current call's episodes, per episode and unit encoder.
#[derive(Default)]
pub(super) struct UnitCache {
    episodes: Vec<Option<Vec<Encoded>>>,
}

/// What a unit encoder needs to cut and run its units.
pub(super) struct UnitEncoder<'a> {
    pub(super) graph: &'a str,
    pub(super) unit: &'a UnitSpec,
    pub(super) video: usize,
    pub(super) spec: &'a VideoSpec,
    pub(super) output: String,
}

/// The unit encoders of a pack, in encoder order, with their video inputs.
pub(super) fn unit_encoders<'a>(
    m: &'a PackManifest,
    sessions: &[(String, Session)],
) -> Vec<UnitEncoder<'a>> {
    let Some(it) = &m.iterative else {
        return Vec::new();
    };
    sessions
        .iter()
        .filter_map(|(name, session)| {
            let (graph, unit) = it.units.get_key_value(name)?;
            let g = &m.graphs[graph];
            let input = g.inputs.keys().next()?;
            let video = m.video.iter().position(|v| &v.input == input)?;
            let output = session.outputs().first()?.name().to_string();
            Some(UnitEncoder {
                graph,
                unit,
                video,
                spec: &m.video[video],
                output,
            })
        })
        .collect()
}

/// The control steps each unit of a window shows: `frames` slots per unit, `stride` apart,
/// from the window's first slot (past the end of the episode, its last step).
fn window_units(u: &UnitEncoder, ep: &Prepared, first: u64, slots: usize) -> Vec<Vec<u32>> {
    let n = (slots.saturating_sub(u.unit.frames)) / u.unit.stride.max(1) + 1;
    (0..n)
        .map(|i| {
            (0..u.unit.frames)
                .map(|f| {
                    let slot = first + (i * u.unit.stride + f) as u64;
                    source_index(slot, u.spec.fps, ep.control).min(ep.steps.saturating_sub(1))
                        as u32
                })
                .collect()
        })
        .collect()
}

/// Slots of `spec` in a window of `samples` model samples at `sr`.
pub(super) fn slots(spec: &VideoSpec, samples: usize, sr: u64) -> usize {
    (samples as u64 * spec.fps.num() / (sr * spec.fps.den())) as usize
}

impl UnitCache {
    /// Forgets the previous call's episodes and makes room for `n`.
    pub(super) fn reset(&mut self, n: usize) {
        self.episodes.clear();
        self.episodes.resize_with(n, || None);
    }

    /// The batch's features of every unit encoder, `[b, units * k, D]` each: an episode's
    /// units are encoded the first time one of its windows is run, from all its `windows`
    /// (window index, length).
    pub(super) fn features(
        &mut self,
        encoders: &[UnitEncoder],
        sessions: &mut [(String, Session)],
        (episodes, jobs): (&[Prepared], &[Job]),
        windows: &[Windows],
        (hop_frames, sr): (&[usize], u64),
        times: &mut StageTimes,
    ) -> Result<Vec<Named>, SynthError> {
        for job in jobs {
            if self.episodes[job.episode].is_some() {
                continue;
            }
            let ep = &episodes[job.episode];
            let mut all = Vec::with_capacity(encoders.len());
            for u in encoders {
                let mut keys: Vec<Vec<u32>> = Vec::new();
                let mut index = HashMap::new();
                for &(w, len) in &windows[job.episode] {
                    let first = (w * hop_frames[u.video]) as u64;
                    for key in window_units(u, ep, first, slots(u.spec, len, sr)) {
                        if !index.contains_key(&key) {
                            index.insert(key.clone(), keys.len());
                            keys.push(key);
                        }
                    }
                }
                let session = sessions
                    .iter_mut()
                    .find(|(n, _)| n == u.graph)
                    .map(|(_, s)| s)
                    .ok_or_else(|| SynthError::Model(format!("no session {:?}", u.graph)))?;
                let (values, tail) = encode(u, session, ep, &keys, times)?;
                let per = tail.iter().product::<i64>() as usize;
                times.units_encoded += keys.len() as u64;
                all.push(Encoded {
                    index,
                    values,
                    tail,
                    per,
                });
            }
            self.episodes[job.episode] = Some(all);
        }
        let mut out = Vec::with_capacity(encoders.len());
        for (e, u) in encoders.iter().enumerate() {
            let mut values = Vec::new();
            let mut units = 0;
            let mut tail = Vec::new();
            for job in jobs {
                let ep = &episodes[job.episode];
                let enc = &self.episodes[job.episode].as_ref().expect("encoded above")[e];
                let first = (job.window * hop_frames[u.video]) as u64;
                let keys = window_units(u, ep, first, slots(u.spec, job.len, sr));
                units = keys.len();
                for key in &keys {
                    let i = enc.index[key];
                    values.extend_from_slice(&enc.values[i * enc.per..(i + 1) * enc.per]);
                }
                times.units_gathered += keys.len() as u64;
                tail.clone_from(&enc.tail);
            }
            let mut shape = vec![
                jobs.len() as i64,
                units as i64 * tail.first().copied().unwrap_or(1),
            ];
            shape.extend(tail.iter().skip(1));
            out.push((u.output.clone(), shape, values));
        }
        Ok(out)
    }
}

/// Runs `keys` (units of `ep`) through the encoder, `chunk` at a time; returns the features
/// back to back and the output's dims after N.
fn encode(
    u: &UnitEncoder,
    session: &mut Session,
    ep: &Prepared,
    keys: &[Vec<u32>],
    times: &mut StageTimes,
) -> Result<(Vec<f32>, Vec<i64>), SynthError> {
    let per_frame = u.spec.frame_len();
    let [h, w] = u.spec.size;
    let input = u.spec.input.as_str();
    let mut values = Vec::new();
    let mut tail = Vec::new();
    let mut buf = Vec::with_capacity(u.unit.chunk * u.unit.frames * per_frame);
    for chunk in keys.chunks(u.unit.chunk.max(1)) {
        buf.clear();
        // A step held across slots is prepared once and copied (encoded frames are
        // prepared when read).
        let mut last: Option<(u32, usize)> = None;
        for &k in chunk.iter().flatten() {
            let at = buf.len();
            match last {
                Some((held, from)) if held == k => buf.extend_from_within(from..from + per_frame),
                _ => ep.frames[u.video]
                    .extend_frame(k as usize, per_frame, &mut buf)
                    .ok_or_else(|| {
                        SynthError::Model(format!("video input {input:?} has no frame {k}"))
                    })?,
            }
            last = Some((k, at));
        }
        let shape = vec![
            chunk.len() as i64,
            u.unit.frames as i64,
            3,
            h as i64,
            w as i64,
        ];
        let tensor = TensorRef::from_array_view((shape, buf.as_slice())).map_err(model_err)?;
        let started = CpuTimer::start();
        let result = session
            .run(vec![(
                std::borrow::Cow::from(input),
                ort::session::SessionInputValue::from(tensor),
            )])
            .map_err(model_err);
        let secs = started.secs();
        times.model_s += secs;
        times.units_s += secs;
        let out = result?;
        let (dims, data) = out[u.output.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(model_err)?;
        if dims.len() != 3 || dims[0] != chunk.len() as i64 {
            return Err(SynthError::Model(format!(
                "unit encoder {:?} gave {:?} for {} units; [N, k, D] expected",
                u.graph,
                dims.iter().collect::<Vec<_>>(),
                chunk.len()
            )));
        }
        tail = dims[1..].to_vec();
        values.extend_from_slice(data);
    }
    Ok((values, tail))
}
