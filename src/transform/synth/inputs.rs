//! One batch's model inputs: each window's frames gathered from its episode (past the end,
//! the last frame held), its seeded noise, conditioning values, instruction tokens, and the
//! tensors `synth --model-inputs` writes for parity checks.

use crate::transform::frames::source_index;
use crate::transform::pack::{ConditioningValue, PackManifest, VideoSpec};

use super::dump;
use super::layout::WindowLayout;
use super::noise::{fill_noise, window_seed};
use super::outputs::SynthError;
use super::prepare::Prepared;

#[derive(Default)]
pub(super) struct Scratch {
    /// One `[b, frames, 3, H, W]` buffer per video input.
    pub(super) video: Vec<Vec<f32>>,
    pub(super) noise: Vec<f32>,
}

/// One model input by name: its shape and values (borrowed batch buffers, or computed).
pub(super) type RawInput<'a> = (&'a str, Vec<i64>, std::borrow::Cow<'a, [f32]>);

/// The frames of a video input in a window of the batch.
pub(super) type FramesOf<'a> = &'a dyn Fn(&VideoSpec) -> usize;

/// An episode's windows: (index, length in model samples).
pub(super) type Windows = Vec<(usize, usize)>;

/// A named float tensor: name, shape, values.
pub(super) type Named = (String, Vec<i64>, Vec<f32>);

/// One window to run: episode index in the call, window index, length in model samples.
#[derive(Clone, Copy)]
pub(super) struct Job {
    pub(super) episode: usize,
    pub(super) window: usize,
    pub(super) len: usize,
}

/// The batch's frames, one buffer per video input ([b, frames, 3, H, W]; past the end of an
/// episode its last frame repeats), and each window's seeded noise (`noise_len` values).
pub(super) fn fill_batch(
    scratch: &mut Scratch,
    m: &PackManifest,
    layout: &WindowLayout,
    (episodes, jobs): (&[Prepared], &[Job]),
    (frames_of, skip): (FramesOf, &[bool]),
    noise_len: usize,
) -> std::result::Result<(), SynthError> {
    scratch.video.resize_with(m.video.len(), Vec::new);
    for (v, spec) in m.video.iter().enumerate() {
        let per = spec.frame_len();
        let buf = &mut scratch.video[v];
        buf.clear();
        if skip.get(v).copied().unwrap_or(false) {
            continue;
        }
        for job in jobs {
            let ep = &episodes[job.episode];
            let start = (job.window * layout.hop_frames[v]) as u64;
            for f in 0..frames_of(spec) as u64 {
                let k = source_index(start + f, spec.fps, ep.control).min(ep.steps - 1) as usize;
                ep.frames[v].extend_frame(k, per, buf).ok_or_else(|| {
                    SynthError::Model(format!("video input {v} has no frame {k}"))
                })?;
            }
        }
    }
    scratch.noise.resize(jobs.len() * noise_len, 0.0);
    for (job, out) in jobs.iter().zip(scratch.noise.chunks_exact_mut(noise_len)) {
        fill_noise(window_seed(episodes[job.episode].seed, job.window), out);
    }
    Ok(())
}

/// Adds the batch's audio to its dumped inputs and writes them all.
pub(super) fn write_dump(
    dir: &std::path::Path,
    mut batch: dump::Batch,
    audio: &[Vec<f32>],
    (episodes, jobs): (&[Prepared], &[Job]),
) -> std::result::Result<(), SynthError> {
    let ws = audio.first().map_or(0, Vec::len);
    batch.f32(
        "audio",
        vec![audio.len() as i64, ws as i64],
        &audio.concat(),
    );
    let text: Vec<Option<String>> = jobs
        .iter()
        .map(|j| episodes[j.episode].text.clone())
        .collect();
    batch
        .write(dir, &text)
        .map_err(|e| SynthError::Model(format!("{}: {e}", dir.display())))
}

/// Each job's instruction as `length` token ids, back to back.
pub(super) fn batch_tokens(
    tok: &tokenizers::Tokenizer,
    episodes: &[Prepared],
    jobs: &[Job],
    length: usize,
) -> std::result::Result<Vec<i64>, SynthError> {
    let mut ids = Vec::with_capacity(jobs.len() * length);
    for job in jobs {
        let text = episodes[job.episode].text.as_deref().unwrap_or("");
        ids.extend(tokens(tok, text, length)?);
    }
    Ok(ids)
}

/// A batch's inputs as `synth --model-inputs` writes them (the audio is added after the run).
pub(super) fn dump_inputs(
    m: &PackManifest,
    raw: &[RawInput],
    text: Option<(&str, &[i64])>,
    noise: &[f32],
    b: usize,
    ws: usize,
) -> dump::Batch {
    let mut batch = dump::Batch::default();
    for (name, shape, data) in raw {
        batch.f32(name, shape.clone(), data);
    }
    if let Some((input, ids)) = text {
        batch.i64(input, vec![b as i64, (ids.len() / b.max(1)) as i64], ids);
    }
    let noise_len = m.noise_len_for(ws);
    let mut noise_shape = vec![b as i64];
    match &m.iterative {
        Some(it) => noise_shape.extend(it.latent_dims(noise_len)),
        None => noise_shape.push(noise_len as i64),
    }
    batch.f32(&m.noise.input, noise_shape, noise);
    batch
}

/// An instruction as exactly `length` token ids, as the pack's tokenizer pads and truncates.
pub(super) fn tokens(
    tok: &tokenizers::Tokenizer,
    text: &str,
    length: usize,
) -> std::result::Result<Vec<i64>, SynthError> {
    let enc = tok
        .encode(text, true)
        .map_err(|e| SynthError::Model(format!("tokenizing {text:?}: {e}")))?;
    let ids = enc.get_ids();
    if ids.len() != length {
        return Err(SynthError::Model(format!(
            "the tokenizer gave {} ids for {text:?}; the pack's text input takes {length} (its tokenizer.json must pad and truncate to that)",
            ids.len()
        )));
    }
    Ok(ids.iter().map(|&i| i64::from(i)).collect())
}

/// Every input of a batch but the noise, as (name, shape, values): the frames borrowed from
/// the batch buffers, the conditioning computed here.
pub(super) fn raw_inputs<'a>(
    m: &'a PackManifest,
    scratch: &'a Scratch,
    (episodes, jobs): (&[Prepared], &[Job]),
    frames_of: &dyn Fn(&VideoSpec) -> usize,
) -> Vec<RawInput<'a>> {
    let b = jobs.len();
    let mut raw: Vec<RawInput> = Vec::new();
    for (spec, buf) in m.video.iter().zip(&scratch.video) {
        if buf.is_empty() {
            continue; // a unit encoder's input, cut from the episode instead
        }
        let [h, w] = spec.size;
        let shape = vec![b as i64, frames_of(spec) as i64, 3, h as i64, w as i64];
        raw.push((spec.input.as_str(), shape, buf.as_slice().into()));
    }
    for cond in &m.conditioning {
        let values: Vec<f32> = jobs
            .iter()
            .map(|job| match cond.value {
                ConditioningValue::ModelFramesPerControlStep => {
                    (m.video[0].fps.as_f64() / episodes[job.episode].control.as_f64()) as f32
                }
            })
            .collect();
        raw.push((cond.input.as_str(), vec![b as i64, 1], values.into()));
    }
    raw
}
