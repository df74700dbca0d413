//! Running a model pack over episodes: sessions, windows batched across episodes, one batch's
//! run, windows assembled into each episode's track. Rooms below: a batch's inputs
//! (`inputs.rs`), window layout and crossfades (`layout.rs`), noise, the ODE loop, outputs.
//!
//! Every episode is cut into model windows on the model's own timeline. Longer episodes get
//! overlapping windows (overlap = a quarter window, rounded to whole frames of every video
//! input); the crossfade between two windows keeps the power of the sum constant for however
//! alike the two are (equal-power when uncorrelated, equal-gain when identical) and spans the
//! middle half of their overlap, so neither window's edges (where a model lacks context) are
//! heard.
//! Shorter episodes are padded by repeating the last frame and cropped back. A pack whose
//! graphs take dynamic lengths (`window` in pack.json) instead gives an episode shorter than
//! the window the shortest granule-aligned window that covers it, and a long episode's last
//! window only what it must cover: model work then follows the audio kept, not the padding.
//! Windows of several episodes share a batch when the pack allows it, windows of one length
//! together; the batch composition is a pure function of the input order, so results do not
//! depend on threads.
//!
//! Noise for window `w` of an episode with seed `s` comes from ChaCha8 seeded with
//! `sha256(s, w)[..8]` and rand_distr's StandardNormal, so it is reproducible and
//! independent of other windows and episodes.

use crate::measure::CpuTimer;

use ort::session::Session;
use ort::value::{Tensor, TensorRef};

use crate::error::{Error, Result};
use crate::model::{AudioTrack, WindowRecord};
use crate::time::Rate;
use crate::transform::align::{Aligner, AudioError};
use crate::transform::pack::{Pack, PackKind};
use crate::transform::runtime::{self, Provider};
use crate::transform::synccheck;

#[cfg(feature = "cuda")]
mod cuda;
pub mod diffusion;
mod dump;
mod inputs;
mod layout;
mod noise;
mod ode;
mod outputs;
mod prepare;
mod units;
use inputs::*;
pub use layout::*;
pub use noise::*;
use ode::*;
pub use outputs::SynthError;
use outputs::*;
pub use prepare::*;

enum Graphs {
    Oneshot { model: Session },
    Iterative(Box<ode::Iterative>),
}

/// Time spent per stage since the synthesizer was loaded.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct StageTimes {
    /// Building input tensors and noise.
    pub inputs_s: f64,
    /// Inside ONNX Runtime.
    pub model_s: f64,
    /// Crossfading windows into episode tracks.
    pub assemble_s: f64,
    /// Resampling to 16 kHz, fitting to N, checks.
    pub align_s: f64,
    /// The automatic sync check (onsets, correlation; motion is taken in frame prep).
    pub sync_s: f64,
    /// Model runs, the windows they held, and the windows they could have held (the batch
    /// size each time): batch fill is `batch_windows / batch_slots`.
    pub batches: u64,
    pub batch_windows: u64,
    pub batch_slots: u64,
    /// Units of frames a unit encoder ran (`iterative.units`), and the units the windows
    /// held: the encoder ran `units_encoded / units_gathered` of what whole windows would.
    pub units_encoded: u64,
    pub units_gathered: u64,
    /// Of `model_s`, the time in unit encoders.
    pub units_s: f64,
}

impl StageTimes {
    /// Adds another synthesizer's times (a build sums its workers').
    pub fn add(&mut self, t: &StageTimes) {
        self.inputs_s += t.inputs_s;
        self.model_s += t.model_s;
        self.assemble_s += t.assemble_s;
        self.align_s += t.align_s;
        self.sync_s += t.sync_s;
        self.batches += t.batches;
        self.batch_windows += t.batch_windows;
        self.batch_slots += t.batch_slots;
        self.units_encoded += t.units_encoded;
        self.units_gathered += t.units_gathered;
        self.units_s += t.units_s;
    }
}

/// A loaded pack with its sessions, ready to generate.
pub struct Synth {
    pub pack: Pack,
    pub layout: WindowLayout,
    pub provider: Provider,
    /// Windows per model run (`BatchSpec::size` for the provider).
    batch: usize,
    pub times: StageTimes,
    graphs: Graphs,
    aligner: Aligner,
    /// A text-conditioned pack's tokenizer, from its tokenizer.json.
    tokenizer: Option<tokenizers::Tokenizer>,
    /// Input buffers kept between batches: a window's frames are ~10 MB, and fresh
    /// allocations of that size cost page faults that were a third of the input time.
    scratch: Scratch,
    /// Unit encoders' features of the current call's episodes.
    units: units::UnitCache,
    /// Where the next batch's tensors go (`synth --model-inputs`); taken by that batch.
    dump: Option<std::path::PathBuf>,
}

/// An episode's audio at the model's rate, before alignment, and the windows it came from.
pub type ModelAudio = (Vec<f32>, Vec<WindowRecord>);

impl Synth {
    /// The next batch's model inputs and audio go to `dir` as tensors (see `dump`).
    pub fn dump_next_batch(&mut self, dir: std::path::PathBuf) {
        self.dump = Some(dir);
    }

    /// Opens every graph of the pack and checks its IO against pack.json.
    pub fn load(pack: Pack, provider: Provider) -> Result<Synth> {
        Synth::load_on(pack, provider, None)
    }

    /// [`Synth::load`] with the sessions on GPU `device` (`None`: the provider's default).
    pub fn load_on(pack: Pack, provider: Provider, device: Option<u32>) -> Result<Synth> {
        Synth::load_with(pack, provider, device, 1)
    }

    /// [`Synth::load_on`] with `threads` threads inside each model run (a synthesizer the
    /// workers of a process share).
    pub fn load_with(
        pack: Pack,
        provider: Provider,
        device: Option<u32>,
        threads: usize,
    ) -> Result<Synth> {
        let layout = WindowLayout::for_pack(&pack)?;
        let open = |name: &str| {
            let spec = &pack.manifest.graphs[name];
            if !pack.has_graph(name) {
                return Err(Error::Invalid(format!(
                    "pack {} has no graph {name:?}",
                    pack.manifest.id
                )));
            }
            let bytes = pack.graph(name);
            let file = pack.dir.join(&spec.file);
            runtime::open_session_threads((provider, device), threads, bytes, &file, name, spec)
        };
        let graphs = match pack.manifest.kind {
            PackKind::Oneshot => Graphs::Oneshot {
                model: open("model")?,
            },
            PackKind::Iterative => {
                let it = pack.manifest.iterative.as_ref().ok_or_else(|| {
                    Error::Invalid("an iterative pack needs an `iterative` section".into())
                })?;
                let mut encoders = Vec::new();
                for name in it.encoder_graphs() {
                    encoders.push((name.to_string(), open(name)?));
                }
                Graphs::Iterative(Box::new(ode::Iterative {
                    encoders,
                    conditioner: it.conditioner.as_deref().map(&open).transpose()?,
                    velocity: open("velocity")?,
                    decoder: open("decoder")?,
                    uncond: Default::default(),
                }))
            }
        };
        let tokenizer = match pack.tokenizer_json() {
            Some(json) => Some(tokenizers::Tokenizer::from_bytes(json).map_err(|e| {
                Error::schema(
                    format!("the pack's tokenizer does not load: {e}"),
                    pack.dir.join("tokenizer.json"),
                )
            })?),
            None => None,
        };
        // A tokenizer that pads to another length would fail every episode: refused here.
        if let (Some(tok), Some(spec)) = (&tokenizer, &pack.manifest.text) {
            tokens(tok, "", spec.length).map_err(|e| {
                Error::schema(
                    format!("the pack's tokenizer does not fit its text input: {e}"),
                    pack.dir.join(&spec.tokenizer),
                )
            })?;
        }
        Ok(Synth {
            batch: pack.manifest.batch.size(provider),
            pack,
            layout,
            provider,
            times: StageTimes::default(),
            graphs,
            aligner: Aligner::new(),
            tokenizer,
            scratch: Scratch::default(),
            units: Default::default(),
            dump: None,
        })
    }

    /// Windows per model run.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Runs up to `n` windows per model run (at least 1, at most the pack's `batch.max`).
    pub fn set_batch(&mut self, n: usize) {
        self.batch = n.clamp(1, self.pack.manifest.batch.max.max(1));
    }

    /// Model-rate samples that cover an episode: `ceil(T * sr / f_c)`.
    pub fn model_samples(&self, steps: u64, control: Rate) -> usize {
        let sr = self.pack.manifest.audio.sample_rate as u128;
        (steps as u128 * sr * control.den() as u128).div_ceil(control.num() as u128) as usize
    }

    /// Generates and aligns the audio of each episode. Windows of all given episodes are
    /// batched together up to the pack's batch size, in input order.
    pub fn generate(
        &mut self,
        episodes: &[Prepared],
    ) -> Vec<std::result::Result<AudioTrack, SynthError>> {
        let raw = self.generate_model_rate(episodes);
        let sr = self.pack.manifest.audio.sample_rate;
        let delay = self.pack.manifest.audio.output_delay_samples;
        let started = CpuTimer::start();
        let tracks: Vec<_> = raw
            .into_iter()
            .zip(episodes)
            .map(|(r, ep)| {
                let (audio, windows) = r?;
                Ok(self
                    .aligner
                    .align(&audio, sr, delay, ep.steps, ep.control, windows)?)
            })
            .collect();
        self.times.align_s += started.secs();
        let started = CpuTimer::start();
        let tracks = tracks
            .into_iter()
            .zip(episodes)
            .map(|(t, ep)| {
                t.map(|mut t: AudioTrack| {
                    t.sync = Some(synccheck::check(&ep.impacts, ep.control, &t.samples));
                    t.probe = Some(synccheck::probe(&ep.impacts, ep.control, &t.samples));
                    t
                })
            })
            .collect();
        self.times.sync_s += started.secs();
        tracks
    }

    /// Model-rate audio of each episode (before resampling), with its window records.
    pub fn generate_model_rate(
        &mut self,
        episodes: &[Prepared],
    ) -> Vec<std::result::Result<ModelAudio, SynthError>> {
        let mut jobs = Vec::new();
        let mut totals = Vec::with_capacity(episodes.len());
        let mut windows = Vec::with_capacity(episodes.len());
        for (e, ep) in episodes.iter().enumerate() {
            let total = self.model_samples(ep.steps, ep.control);
            totals.push(total);
            let lengths: Windows = self.layout.lengths(total).into_iter().enumerate().collect();
            for &(w, len) in &lengths {
                jobs.push(Job {
                    episode: e,
                    window: w,
                    len,
                });
            }
            windows.push(lengths);
        }
        self.units.reset(episodes.len());
        // One run takes windows of one length: longest first, input order within a length
        // (a stable sort, so a fixed pack's batches are exactly the input order).
        jobs.sort_by_key(|j| std::cmp::Reverse(j.len));
        let mut outputs: Vec<Vec<Option<Vec<f32>>>> = totals
            .iter()
            .map(|&t| vec![None; self.layout.windows_for(t)])
            .collect();
        let mut failed: Vec<Option<SynthError>> = vec![None; episodes.len()];
        let size = self.batch;
        let batches = jobs
            .chunk_by(|a, b| a.len == b.len)
            .flat_map(|same| same.chunks(size));
        for chunk in batches {
            self.times.batches += 1;
            self.times.batch_windows += chunk.len() as u64;
            self.times.batch_slots += self.batch as u64;
            let (started, model_before) = (CpuTimer::start(), self.times.model_s);
            let result = self.run_batch((episodes, &windows), chunk);
            // Everything in a batch that is not inside ONNX Runtime: tensors, noise, the ODE arithmetic.
            self.times.inputs_s += started.secs() - (self.times.model_s - model_before);
            match result {
                Ok(audio) => {
                    for (job, a) in chunk.iter().zip(audio) {
                        outputs[job.episode][job.window] = Some(a);
                    }
                }
                Err(e) => {
                    for job in chunk {
                        failed[job.episode] = Some(e.clone());
                    }
                }
            }
        }
        let fps0 = self.pack.manifest.video[0].fps;
        let sr = self.pack.manifest.audio.sample_rate as u64;
        outputs
            .into_iter()
            .zip(totals)
            .zip(failed)
            .enumerate()
            .map(|(e, ((windows, total), fail))| {
                if let Some(err) = fail {
                    return Err(err);
                }
                let windows: Vec<Vec<f32>> =
                    windows.into_iter().map(|w| w.unwrap_or_default()).collect();
                // Checked before the sum, so a window's own NaN is told from an overflow of
                // the overlap-add (finite but huge windows), which `align` reports.
                for (window, w) in windows.iter().enumerate() {
                    if let Some(index) = w.iter().position(|x| !x.is_finite()) {
                        return Err(AudioError::NonFiniteWindow { window, index }.into());
                    }
                }
                let records = (0..windows.len())
                    .map(|w| {
                        let start_sample = (w * self.layout.hop_samples) as u64;
                        WindowRecord {
                            index: w,
                            start_frame: start_sample * fps0.num() / (sr * fps0.den()),
                            start_sample,
                            seed: window_seed(episodes[e].seed, w),
                            samples: windows[w].len() as u64,
                        }
                    })
                    .collect();
                let started = CpuTimer::start();
                let audio = self.layout.assemble(&windows, total);
                self.times.assemble_s += started.secs();
                Ok((audio, records))
            })
            .collect()
    }

    /// Runs one batch of windows of one length; returns each window's audio.
    fn run_batch(
        &mut self,
        (episodes, windows): (&[Prepared], &[Windows]),
        jobs: &[Job],
    ) -> std::result::Result<Vec<Vec<f32>>, SynthError> {
        let Synth {
            pack,
            layout,
            times,
            graphs,
            scratch,
            provider,
            tokenizer,
            dump,
            units: unit_cache,
            ..
        } = self;
        #[cfg(not(feature = "cuda"))]
        let _ = provider;
        let m = &pack.manifest;
        let b = jobs.len();
        let ws = jobs.first().map_or(m.audio.window_samples, |j| j.len);
        let sr = u64::from(m.audio.sample_rate);
        // Frames of video input `v` in this batch's windows (whole: the pack checks granules).
        let frames_of = |v: &crate::transform::pack::VideoSpec| units::slots(v, ws, sr);
        let noise_len = m.noise_len_for(ws);
        // A unit encoder's input is cut from the episode's frames by `units`, not from the
        // window's: its window frames are built only for a dump.
        let unit_inputs: Vec<bool> = m
            .unit_inputs()
            .into_iter()
            .map(|u| u && dump.is_none())
            .collect();
        fill_batch(
            scratch,
            m,
            layout,
            (episodes, jobs),
            (&frames_of, &unit_inputs),
            noise_len,
        )?;
        #[cfg_attr(not(feature = "cuda"), allow(unused_mut))]
        let mut raw = raw_inputs(m, scratch, (episodes, jobs), &frames_of);
        // Token ids of a text-conditioned iterative pack: [b, length].
        let text_ids = match (&m.text, tokenizer.as_ref(), &*graphs) {
            (Some(spec), Some(tok), Graphs::Iterative(_)) => {
                Some((spec, batch_tokens(tok, episodes, jobs, spec.length)?))
            }
            _ => None,
        };
        let mut dumped = dump.take().map(|dir| {
            let text = text_ids
                .as_ref()
                .map(|(spec, ids)| (spec.input.as_str(), ids.as_slice()));
            (dir, dump_inputs(m, &raw, text, &scratch.noise, b, ws))
        });
        #[cfg(feature = "cuda")]
        if let (Provider::Cuda, Graphs::Oneshot { model }) = (*provider, &mut *graphs) {
            let shape = vec![b as i64, noise_len as i64];
            raw.push((
                m.noise.input.as_str(),
                shape,
                scratch.noise.as_slice().into(),
            ));
            let started = CpuTimer::start();
            let audio = cuda::run_pinned(model, &raw, "audio", b * ws)?;
            times.model_s += started.secs();
            return Ok(audio.chunks_exact(ws).map(<[f32]>::to_vec).collect());
        }
        let mut video = tensor_refs(&raw)?;
        let audio: Vec<Vec<f32>> = match graphs {
            Graphs::Oneshot { model } => {
                let mut inputs = video;
                inputs.push((
                    m.noise.input.as_str().into(),
                    TensorRef::from_array_view((
                        vec![b as i64, noise_len as i64],
                        scratch.noise.as_slice(),
                    ))
                    .map_err(model_err)?
                    .into(),
                ));
                let started = CpuTimer::start();
                let out = model.run(inputs).map_err(model_err)?;
                times.model_s += started.secs();
                extract_windows(&out, "audio", b, ws)?
            }
            Graphs::Iterative(it) => {
                if let Some((spec, ids)) = text_ids {
                    video.push((
                        spec.input.as_str().into(),
                        Tensor::from_array((vec![b as i64, spec.length as i64], ids))
                            .map_err(model_err)?
                            .into(),
                    ));
                }
                let encoders = units::unit_encoders(m, &it.encoders);
                let pre = if encoders.is_empty() {
                    Vec::new()
                } else {
                    unit_cache.features(
                        &encoders,
                        &mut it.encoders,
                        (episodes, jobs),
                        windows,
                        (&layout.hop_frames, sr),
                        times,
                    )?
                };
                run_iterative(pack, it, (video, pre), (&scratch.noise, ws), b, times)?
            }
        };
        if let Some((dir, batch)) = dumped.take() {
            write_dump(&dir, batch, &audio, (episodes, jobs))?;
        }
        Ok(audio)
    }
}

/// The batch's raw inputs as session inputs, borrowing their values.
fn tensor_refs<'a>(
    raw: &'a [RawInput<'a>],
) -> std::result::Result<
    Vec<(
        std::borrow::Cow<'a, str>,
        ort::session::SessionInputValue<'a>,
    )>,
    SynthError,
> {
    raw.iter()
        .map(|(name, shape, data)| {
            Ok((
                (*name).into(),
                TensorRef::from_array_view((shape.clone(), data.as_ref()))
                    .map_err(model_err)?
                    .into(),
            ))
        })
        .collect()
}
