//! Model packs: a versioned `pack.json` plus its ONNX graphs, checksummed and checked against the graphs.
//!
//! The manifest declares everything the pipeline needs to feed and read a model: per video
//! input the fps, window length, frame size, resize rule, value range, mean/std and layout;
//! the noise input; the output sample rate, window and known delay; batch support; and, for
//! iterative (flow-matching) packs, the ODE settings. On load every file's sha256 is
//! verified and, once the runtime is up, every graph's input/output names, dtypes and
//! static dims are compared with the manifest, so a mismatch fails before any episode runs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};
use crate::time::Rate;

pub const PACK_FORMAT: &str = "openx-sound-pack";
pub const PACK_FORMAT_VERSION: u32 = 1;

/// Which execution provider sessions use: a pack sizes its batches per provider.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    /// ONNX Runtime's CPU provider (every build has it).
    #[default]
    Cpu,
    /// Needs a build with `--features cuda` and the GPU build of ONNX Runtime.
    Cuda,
}

impl Provider {
    /// The name `--provider` takes and reports carry.
    pub fn name(self) -> &'static str {
        match self {
            Provider::Cpu => "cpu",
            Provider::Cuda => "cuda",
        }
    }
}

impl std::str::FromStr for Provider {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Provider, String> {
        match s {
            "cpu" => Ok(Provider::Cpu),
            "cuda" => Ok(Provider::Cuda),
            other => Err(format!(
                "unknown execution provider {other:?} (cpu or cuda)"
            )),
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PackManifest {
    pub format: String,
    pub format_version: u32,
    pub id: String,
    pub version: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub license: BTreeMap<String, String>,
    pub kind: PackKind,
    pub audio: AudioSpec,
    pub video: Vec<VideoSpec>,
    pub noise: NoiseSpec,
    /// Extra inputs the pipeline fills from the episode (fed to the model, or the encoder).
    #[serde(default)]
    pub conditioning: Vec<ConditioningSpec>,
    #[serde(default)]
    pub batch: BatchSpec,
    #[serde(default)]
    pub iterative: Option<IterativeSpec>,
    /// Variable window lengths: present when the graphs' time dims are dynamic, so an
    /// episode shorter than the longest window runs on the shortest granule-aligned window
    /// that covers it instead of being padded to the longest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<WindowSpec>,
    pub graphs: BTreeMap<String, GraphSpec>,
}

/// The window lengths a pack with dynamic time dims accepts, in frames of its first video
/// input and in samples at its output rate: multiples of the granule from `min` to `max`
/// (`max` is `window_frames` / `window_samples`, the length fixed packs always use).
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WindowSpec {
    pub granule_frames: usize,
    pub granule_samples: usize,
    pub min_frames: usize,
    pub max_frames: usize,
    /// Frames past the end of an episode that still shape the model's output before it (its
    /// look-ahead: a smoothing kernel's half width, say). A window covers them too, so its
    /// audio is what a window padded to the longest would give.
    #[serde(default)]
    pub context_frames: usize,
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum PackKind {
    /// One graph: frames (+ noise) in, waveform out.
    Oneshot,
    /// Encoder once, velocity graph N times in an ODE loop here, then decoder.
    Iterative,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AudioSpec {
    pub sample_rate: u32,
    /// Samples of one model window (clip).
    pub window_samples: usize,
    /// The model's own output latency: events come out this many samples late.
    #[serde(default)]
    pub output_delay_samples: usize,
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Resize {
    /// Resize to exactly `size`, ignoring aspect ratio.
    Stretch,
    /// Resize the short side to the target, then crop the centre.
    ShortSideCenterCrop,
}

/// The resampling kernel of the resize: preprocessing must match what the model was trained
/// with. Each one widens with the scale when shrinking, so none aliases.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Filter {
    /// Triangle kernel (PIL's and torchvision's antialiased bilinear).
    #[default]
    Bilinear,
    /// Area average (PIL's BOX, OpenCV's INTER_AREA for whole factors).
    Box,
    /// Catmull-Rom cubic (PIL's BICUBIC).
    Bicubic,
    Lanczos3,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct VideoSpec {
    /// Graph input name.
    pub input: String,
    pub fps: Rate,
    pub window_frames: usize,
    /// `[height, width]`.
    pub size: [u32; 2],
    pub resize: Resize,
    /// Resize kernel; `bilinear` when absent.
    #[serde(default)]
    pub filter: Filter,
    /// Pixel values are mapped from [0, 255] to this range before mean/std.
    pub range: [f32; 2],
    pub mean: [f32; 3],
    pub std: [f32; 3],
    /// Only `NTCHW` (batch, time, channel, height, width) is supported.
    pub layout: String,
}

impl VideoSpec {
    /// Floats in one prepared frame: 3 · H · W.
    pub fn frame_len(&self) -> usize {
        3 * self.size[0] as usize * self.size[1] as usize
    }
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NoiseSpec {
    /// Graph input that takes the noise (oneshot), or the latent name (iterative).
    pub input: String,
    /// Only `standard_normal` (ChaCha8-seeded, rand_distr's StandardNormal) is supported.
    pub distribution: String,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ConditioningSpec {
    /// Graph input name; always a float32 `[B, 1]` tensor.
    pub input: String,
    pub value: ConditioningValue,
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ConditioningValue {
    /// Model frames per control step of the first video input: `fps / f_c`.
    ModelFramesPerControlStep,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BatchSpec {
    /// The most windows the graphs take in one run (the `B` of their shapes).
    pub max: usize,
    /// Windows per run on the CPU provider, when fewer than `max` run faster there (small
    /// models gain nothing from batching on a CPU and lose cache locality); GPU providers
    /// use `max`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<usize>,
}

impl Default for BatchSpec {
    fn default() -> Self {
        BatchSpec { max: 1, cpu: None }
    }
}

impl BatchSpec {
    /// Windows per run on `provider`: a pure function of pack and provider, both of which
    /// the build identity pins, so the batching of a build never changes between runs.
    pub fn size(&self, provider: Provider) -> usize {
        match provider {
            Provider::Cpu => self.cpu.unwrap_or(self.max),
            Provider::Cuda => self.max,
        }
        .clamp(1, self.max.max(1))
    }
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IterativeSpec {
    /// Shape of one latent, without the batch dim.
    pub latent_shape: Vec<usize>,
    /// Only `euler`.
    pub solver: String,
    pub steps: usize,
    pub t_start: f32,
    pub t_end: f32,
    /// Classifier-free guidance: `v = s * v_cond + (1 - s) * v_uncond`; 1 disables the unconditional pass.
    pub cfg_scale: f32,
    /// Encoder outputs passed to the velocity graph as conditions.
    pub conditions: Vec<String>,
    /// Unconditional conditions: only `zeros`.
    pub uncond: String,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GraphSpec {
    pub file: String,
    pub sha256: String,
    pub inputs: BTreeMap<String, TensorSpec>,
    pub outputs: BTreeMap<String, TensorSpec>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TensorSpec {
    pub dtype: String,
    /// Integers are static dims; strings are symbolic (dynamic) dims such as `"B"`.
    pub shape: Vec<Dim>,
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(untagged)]
pub enum Dim {
    Fixed(i64),
    Symbolic(String),
}

/// A loaded, checksummed pack with its graphs in memory (they are small next to the data).
#[derive(Debug, Clone)]
pub struct Pack {
    /// Where it was loaded from (`<embedded>/...` for the built-in reference pack).
    pub dir: PathBuf,
    pub manifest: PackManifest,
    /// sha256 of pack.json, which pins every graph by its own sha256.
    pub sha256: String,
    graphs: BTreeMap<String, Vec<u8>>,
}

/// The reference pack, compiled into the binary so the tool runs without the repository.
const EMBEDDED_MANIFEST: &[u8] = include_bytes!("../../pipelines/reference/pack.json");
const EMBEDDED_GRAPH: &[u8] = include_bytes!("../../pipelines/reference/reference.onnx");

impl Pack {
    /// The embedded reference pack (`pipelines/reference`).
    pub fn embedded() -> Result<Pack> {
        let dir = PathBuf::from("<embedded>/pipelines/reference");
        Pack::from_parts(dir, EMBEDDED_MANIFEST, |file| {
            if file == "reference.onnx" {
                Ok(EMBEDDED_GRAPH.to_vec())
            } else {
                Err(Error::Invalid(format!(
                    "the embedded pack has no file {file:?}"
                )))
            }
        })
    }

    /// Reads pack.json, checks its structure and every graph file's sha256.
    pub fn load(dir: &Path) -> Result<Pack> {
        let path = dir.join("pack.json");
        let bytes = std::fs::read(&path)
            .map_err(|e| Error::io(e, "cannot read model pack manifest", &path))?;
        Pack::from_parts(dir.to_path_buf(), &bytes, |file| {
            let p = dir.join(file);
            std::fs::read(&p).map_err(|e| Error::io(e, "cannot read a graph of the model pack", &p))
        })
    }

    fn from_parts(
        dir: PathBuf,
        bytes: &[u8],
        read: impl Fn(&str) -> Result<Vec<u8>>,
    ) -> Result<Pack> {
        let path = dir.join("pack.json");
        let manifest: PackManifest =
            serde_json::from_slice(bytes).map_err(|e| Error::json(&e, &path))?;
        let bad = |m: String| Error::schema(m, &path);
        if manifest.format != PACK_FORMAT || manifest.format_version != PACK_FORMAT_VERSION {
            return Err(bad(format!(
                "not an openx-sound pack of format version {PACK_FORMAT_VERSION} (format {:?} version {})",
                manifest.format, manifest.format_version
            )));
        }
        manifest.check().map_err(bad)?;
        let mut graphs = BTreeMap::new();
        for (name, g) in &manifest.graphs {
            let data = read(&g.file)?;
            let sha = hex::encode(Sha256::digest(&data));
            if sha != g.sha256 {
                return Err(Error::schema(
                    format!(
                        "graph {name:?}: sha256 is {sha}, pack.json says {}",
                        g.sha256
                    ),
                    dir.join(&g.file),
                ));
            }
            graphs.insert(name.clone(), data);
        }
        Ok(Pack {
            dir,
            manifest,
            sha256: hex::encode(Sha256::digest(bytes)),
            graphs,
        })
    }

    /// The checked bytes of one graph.
    pub fn graph(&self, name: &str) -> Option<&[u8]> {
        self.graphs.get(name).map(Vec::as_slice)
    }

    /// Short label for reports: `id@version (sha256 prefix)`.
    pub fn label(&self) -> String {
        format!(
            "{}@{} ({})",
            self.manifest.id,
            self.manifest.version,
            &self.sha256[..12]
        )
    }
}

impl PackManifest {
    /// Structural checks that need no runtime: graph roles, window arithmetic, supported options.
    pub fn check(&self) -> std::result::Result<(), String> {
        let need = |name: &str| {
            self.graphs
                .get(name)
                .ok_or_else(|| format!("a {:?} pack needs a graph named {name:?}", self.kind))
        };
        if self.video.is_empty() {
            return Err("the pack declares no video input".into());
        }
        if self.batch.max == 0 {
            return Err("batch.max must be at least 1".into());
        }
        if let Some(cpu) = self.batch.cpu.filter(|&c| c == 0 || c > self.batch.max) {
            return Err(format!(
                "batch.cpu is {cpu}; it must be between 1 and batch.max ({})",
                self.batch.max
            ));
        }
        if self.noise.distribution != "standard_normal" {
            return Err(format!(
                "noise distribution {:?} is not supported (standard_normal is)",
                self.noise.distribution
            ));
        }
        self.check_ranges()?;
        let sr = self.audio.sample_rate as u128;
        for v in &self.video {
            if v.layout != "NTCHW" {
                return Err(format!(
                    "video input {:?}: layout {:?} is not supported (NTCHW is)",
                    v.input, v.layout
                ));
            }
            if v.std.contains(&0.0) || v.size.contains(&0) || v.window_frames == 0 {
                return Err(format!(
                    "video input {:?}: zero std, size or window",
                    v.input
                ));
            }
            // window_frames / fps must be exactly window_samples / sample_rate.
            let lhs = v.window_frames as u128 * sr * v.fps.den() as u128;
            let rhs = self.audio.window_samples as u128 * v.fps.num() as u128;
            if lhs != rhs {
                return Err(format!(
                    "video input {:?}: {} frames at {} fps is not the audio window of {} samples at {} Hz",
                    v.input, v.window_frames, v.fps, self.audio.window_samples, sr
                ));
            }
        }
        if let Some(w) = &self.window {
            self.check_window(w)?;
        }
        let mut frame_inputs: Vec<&str> = self.video.iter().map(|v| v.input.as_str()).collect();
        frame_inputs.extend(self.conditioning.iter().map(|c| c.input.as_str()));
        match self.kind {
            PackKind::Oneshot => {
                let g = need("model")?;
                frame_inputs.push(&self.noise.input);
                expect_names("model", "inputs", g.inputs.keys(), &frame_inputs)?;
                expect_names("model", "outputs", g.outputs.keys(), &["audio"])?;
            }
            PackKind::Iterative => {
                let it = self
                    .iterative
                    .as_ref()
                    .ok_or("an iterative pack needs an `iterative` section")?;
                if it.solver != "euler" {
                    return Err(format!(
                        "solver {:?} is not supported (euler is)",
                        it.solver
                    ));
                }
                if it.steps == 0 {
                    return Err("iterative.steps must be at least 1".into());
                }
                if it.uncond != "zeros" {
                    return Err(format!(
                        "uncond {:?} is not supported (zeros is)",
                        it.uncond
                    ));
                }
                let enc = need("encoder")?;
                let vel = need("velocity")?;
                let dec = need("decoder")?;
                expect_names("encoder", "inputs", enc.inputs.keys(), &frame_inputs)?;
                let conds: Vec<&str> = it.conditions.iter().map(String::as_str).collect();
                expect_names("encoder", "outputs", enc.outputs.keys(), &conds)?;
                let mut vel_in = vec![self.noise.input.as_str(), "t"];
                vel_in.extend(&conds);
                expect_names("velocity", "inputs", vel.inputs.keys(), &vel_in)?;
                expect_names("velocity", "outputs", vel.outputs.keys(), &["v"])?;
                expect_names(
                    "decoder",
                    "inputs",
                    dec.inputs.keys(),
                    &[self.noise.input.as_str()],
                )?;
                expect_names("decoder", "outputs", dec.outputs.keys(), &["audio"])?;
            }
        }
        Ok(())
    }

    /// Every size the runtime multiplies or divides by, in range and with products that
    /// fit, each refusal naming its field: a zero would divide by zero or make empty chunks
    /// (a panic), a huge value an allocation that aborts the process.
    fn check_ranges(&self) -> std::result::Result<(), String> {
        let range = |field: &str, v: u64, lo: u64, hi: u64| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(format!("{field} is {v}; it must be between {lo} and {hi}"))
            }
        };
        range(
            "audio.sample_rate",
            u64::from(self.audio.sample_rate),
            1_000,
            384_000,
        )?;
        // A minute of model audio per window is far more than any V2A model's clip.
        let max_window = 60 * u64::from(self.audio.sample_rate);
        range(
            "audio.window_samples",
            self.audio.window_samples as u64,
            1,
            max_window,
        )?;
        range(
            "audio.output_delay_samples",
            self.audio.output_delay_samples as u64,
            0,
            self.audio.window_samples as u64 - 1,
        )?;
        range("batch.max", self.batch.max as u64, 1, 1024)?;
        // One window of one batch's frames for one input, in floats: at most 1 Gi.
        const MAX_ELEMENTS: u64 = 1 << 30;
        for (i, v) in self.video.iter().enumerate() {
            range(
                &format!("video[{i}].size[0]"),
                u64::from(v.size[0]),
                1,
                4096,
            )?;
            range(
                &format!("video[{i}].size[1]"),
                u64::from(v.size[1]),
                1,
                4096,
            )?;
            range(
                &format!("video[{i}].window_frames"),
                v.window_frames as u64,
                1,
                100_000,
            )?;
            let elements = [
                u64::from(v.size[0]),
                u64::from(v.size[1]),
                3,
                v.window_frames as u64,
                self.batch.max as u64,
            ]
            .iter()
            .try_fold(1u64, |a, &b| a.checked_mul(b))
            .filter(|&n| n <= MAX_ELEMENTS);
            if elements.is_none() {
                return Err(format!(
                    "video[{i}]: size {:?} x 3 x window_frames {} x batch.max {} is over {MAX_ELEMENTS} values per run",
                    v.size, v.window_frames, self.batch.max
                ));
            }
        }
        if let Some(it) = &self.iterative {
            let product = it
                .latent_shape
                .iter()
                .try_fold(1u64, |a, &b| a.checked_mul(b as u64));
            match product {
                _ if it.latent_shape.is_empty() => {
                    return Err("iterative.latent_shape is empty".into())
                }
                _ if it.latent_shape.contains(&0) => {
                    return Err(format!(
                        "iterative.latent_shape {:?} has a zero dimension",
                        it.latent_shape
                    ))
                }
                Some(n) if n <= MAX_ELEMENTS => {}
                _ => {
                    return Err(format!(
                        "iterative.latent_shape {:?} is over {MAX_ELEMENTS} values",
                        it.latent_shape
                    ))
                }
            }
            range("iterative.steps", it.steps as u64, 1, 10_000)?;
        }
        Ok(())
    }

    /// The `window` block against the video inputs and the audio: granules of whole frames
    /// of every input, bounds that are granules, the longest window the fixed one.
    fn check_window(&self, w: &WindowSpec) -> std::result::Result<(), String> {
        let v0 = &self.video[0];
        let sr = u128::from(self.audio.sample_rate);
        if w.granule_frames == 0 || w.min_frames == 0 {
            return Err("window: granule_frames and min_frames must be at least 1".into());
        }
        if w.max_frames != v0.window_frames {
            return Err(format!(
                "window.max_frames is {}, but video input {:?} has window_frames {}",
                w.max_frames, v0.input, v0.window_frames
            ));
        }
        if w.context_frames >= w.max_frames {
            return Err(format!(
                "window.context_frames {} must be fewer than max_frames {}",
                w.context_frames, w.max_frames
            ));
        }
        if !w.min_frames.is_multiple_of(w.granule_frames)
            || !w.max_frames.is_multiple_of(w.granule_frames)
            || w.min_frames > w.max_frames
        {
            return Err(format!(
                "window: min_frames {} and max_frames {} must be multiples of granule_frames {} with min <= max",
                w.min_frames, w.max_frames, w.granule_frames
            ));
        }
        // granule_frames / fps must be exactly granule_samples / sample_rate, and a whole
        // number of frames of every other input.
        for v in &self.video {
            let frames = w.granule_samples as u128 * v.fps.num() as u128;
            let per = sr * v.fps.den() as u128;
            let expect = if std::ptr::eq(v, v0) {
                Some(w.granule_frames as u128)
            } else {
                None
            };
            if !frames.is_multiple_of(per) || expect.is_some_and(|e| e != frames / per) {
                return Err(format!(
                    "window: a granule of {} samples at {} Hz is not {} whole frames of video input {:?} at {} fps",
                    w.granule_samples,
                    sr,
                    expect.map_or("a number of".to_string(), |e| e.to_string()),
                    v.input,
                    v.fps
                ));
            }
        }
        if let Some(it) = &self.iterative {
            let latent: usize = it.latent_shape.iter().product();
            let per_granule = latent as u128 * w.granule_samples as u128;
            if !per_granule.is_multiple_of(self.audio.window_samples as u128) {
                return Err(format!(
                    "window: the latent of {latent} values per {} samples has no whole number of values per granule",
                    self.audio.window_samples
                ));
            }
        }
        Ok(())
    }

    /// Number of noise values per window.
    pub fn noise_len(&self) -> usize {
        match (&self.kind, &self.iterative) {
            (PackKind::Iterative, Some(it)) => it.latent_shape.iter().product(),
            _ => self.audio.window_samples,
        }
    }

    /// Noise values for a window of `samples` model samples: the latent scales with the
    /// window (the pack's `window` check makes it whole for every granule).
    pub fn noise_len_for(&self, samples: usize) -> usize {
        let full = self.noise_len();
        if samples == self.audio.window_samples {
            full
        } else {
            (full as u128 * samples as u128 / self.audio.window_samples as u128) as usize
        }
    }
}

fn expect_names<'a>(
    graph: &str,
    what: &str,
    have: impl Iterator<Item = &'a String>,
    want: &[&str],
) -> std::result::Result<(), String> {
    let mut have: Vec<&str> = have.map(String::as_str).collect();
    let mut want: Vec<&str> = want.to_vec();
    have.sort_unstable();
    want.sort_unstable();
    want.dedup();
    if have != want {
        return Err(format!(
            "graph {graph:?} declares {what} {have:?}, but this pack kind needs {want:?}"
        ));
    }
    Ok(())
}

/// One graph's actual IO as the runtime reports it: name, dtype, dims (-1 = dynamic).
#[derive(Debug, Clone, PartialEq)]
pub struct ActualTensor {
    pub name: String,
    pub dtype: String,
    pub dims: Vec<i64>,
}

/// Compares a graph's real inputs/outputs with what pack.json declares, naming the tensor.
pub fn check_graph_io(
    graph: &str,
    spec: &GraphSpec,
    inputs: &[ActualTensor],
    outputs: &[ActualTensor],
) -> std::result::Result<(), String> {
    for (what, declared, actual) in [
        ("input", &spec.inputs, inputs),
        ("output", &spec.outputs, outputs),
    ] {
        let names: Vec<&str> = actual.iter().map(|a| a.name.as_str()).collect();
        for (name, t) in declared {
            let Some(a) = actual.iter().find(|a| &a.name == name) else {
                return Err(format!("graph {graph:?}: pack.json declares {what} {name:?}, but the graph's {what}s are {names:?}"));
            };
            if a.dtype != t.dtype {
                return Err(format!(
                    "graph {graph:?} {what} {name:?}: pack.json says dtype {}, the graph has {}",
                    t.dtype, a.dtype
                ));
            }
            let dims_ok = a.dims.len() == t.shape.len()
                && a.dims.iter().zip(&t.shape).all(|(&d, s)| match s {
                    // A fixed declaration over a dynamic graph dim promises to feed that size.
                    Dim::Fixed(v) => d == *v || d < 0,
                    Dim::Symbolic(_) => d < 0,
                });
            if !dims_ok {
                return Err(format!("graph {graph:?} {what} {name:?}: pack.json says shape {:?}, the graph has {:?} (-1 = dynamic)", t.shape, a.dims));
            }
        }
        if let Some(extra) = actual.iter().find(|a| !declared.contains_key(&a.name)) {
            return Err(format!(
                "graph {graph:?} has {what} {:?} that pack.json does not declare",
                extra.name
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    }

    #[test]
    fn shipped_packs_load_and_check() {
        let p = Pack::load(&repo().join("pipelines/reference")).unwrap();
        assert_eq!(p.manifest.kind, PackKind::Oneshot);
        assert_eq!(p.manifest.video[0].fps, Rate::hz(25));
        let it = Pack::load(&repo().join("tests/data/packs/iterative-linear")).unwrap();
        assert_eq!(it.manifest.iterative.as_ref().unwrap().steps, 10);
    }

    #[test]
    fn embedded_pack_is_the_shipped_one() {
        let e = Pack::embedded().unwrap();
        let d = Pack::load(&repo().join("pipelines/reference")).unwrap();
        assert_eq!(e.sha256, d.sha256);
        assert_eq!(e.graph("model"), d.graph("model"));
    }

    #[test]
    fn batch_size_follows_the_provider_and_is_checked() {
        let mut m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        assert_eq!(
            (m.batch.size(Provider::Cpu), m.batch.size(Provider::Cuda)),
            (1, 2)
        );
        m.batch.cpu = None;
        assert_eq!(m.batch.size(Provider::Cpu), 2);
        m.batch.cpu = Some(3);
        assert!(m.check().unwrap_err().contains("batch.cpu is 3"));
        m.batch.cpu = Some(0);
        assert!(m.check().is_err());
    }

    #[test]
    fn every_size_is_range_checked_and_named() {
        let base = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        type Edit = Box<dyn Fn(&mut PackManifest)>;
        let cases: Vec<(&str, Edit)> = vec![
            (
                "audio.sample_rate is 0",
                Box::new(|m| m.audio.sample_rate = 0),
            ),
            (
                "audio.window_samples is 0",
                Box::new(|m| m.audio.window_samples = 0),
            ),
            (
                "audio.window_samples is 99999999999",
                Box::new(|m| m.audio.window_samples = 99_999_999_999),
            ),
            (
                "audio.output_delay_samples is 192000",
                Box::new(|m| m.audio.output_delay_samples = 192_000),
            ),
            (
                "video[0].size[1] is 100000",
                Box::new(|m| m.video[0].size[1] = 100_000),
            ),
            ("batch.max is 5000", Box::new(|m| m.batch.max = 5000)),
            (
                "values per run",
                Box::new(|m| {
                    m.video[0].size = [4096, 4096];
                    m.batch.max = 64;
                }),
            ),
        ];
        for (want, edit) in cases {
            let mut m = base.clone();
            edit(&mut m);
            let e = m.check().unwrap_err();
            assert!(e.contains(want), "{want}: {e}");
        }
        let mut m = base.clone();
        m.iterative = Some(IterativeSpec {
            latent_shape: vec![0],
            solver: "euler".into(),
            steps: 4,
            t_start: 0.0,
            t_end: 1.0,
            cfg_scale: 1.0,
            uncond: "zeros".into(),
            conditions: vec![],
        });
        assert!(m.check().unwrap_err().contains("zero dimension"));
        if let Some(it) = m.iterative.as_mut() {
            it.latent_shape = vec![usize::MAX, 4];
        }
        assert!(m.check().unwrap_err().contains("over"));
    }

    #[test]
    fn window_arithmetic_is_checked() {
        let mut m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        m.video[0].window_frames = 199;
        assert!(m.check().unwrap_err().contains("is not the audio window"));
    }

    #[test]
    fn window_granules_are_checked() {
        let m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        m.check().unwrap();
        let with = |f: &dyn Fn(&mut WindowSpec)| {
            let mut m = m.clone();
            f(m.window.as_mut().unwrap());
            m.check().unwrap_err()
        };
        assert!(with(&|w| w.max_frames = 100).contains("window_frames 200"));
        assert!(with(&|w| w.min_frames = 7).contains("multiples of granule_frames"));
        assert!(with(&|w| w.granule_samples = 4000).contains("not 5 whole frames"));
        assert!(with(&|w| w.granule_frames = 0).contains("at least 1"));
        assert!(with(&|w| w.context_frames = usize::MAX).contains("fewer than max_frames"));
    }

    #[test]
    fn io_mismatch_names_the_tensor() {
        let m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        let spec = &m.graphs["model"];
        let ok_in = vec![
            ActualTensor {
                name: "frames".into(),
                dtype: "float32".into(),
                dims: vec![-1, -1, 3, 64, 64],
            },
            ActualTensor {
                name: "noise".into(),
                dtype: "float32".into(),
                dims: vec![-1, -1],
            },
            ActualTensor {
                name: "frames_per_step".into(),
                dtype: "float32".into(),
                dims: vec![-1, 1],
            },
        ];
        let out = vec![ActualTensor {
            name: "audio".into(),
            dtype: "float32".into(),
            dims: vec![-1, -1],
        }];
        check_graph_io("model", spec, &ok_in, &out).unwrap();
        let mut bad = ok_in.clone();
        bad[0].dims[3] = 100;
        let e = check_graph_io("model", spec, &bad, &out).unwrap_err();
        assert!(e.contains("\"frames\"") && e.contains("100"), "{e}");
        // A window length the pack declares variable must be variable in the graph.
        let mut bad = ok_in.clone();
        bad[0].dims[1] = 200;
        assert!(check_graph_io("model", spec, &bad, &out).is_err());
        // A fixed declaration over a dynamic graph dim is a promise to feed that size.
        let mut fixed = spec.clone();
        fixed.inputs.get_mut("frames").unwrap().shape[1] = Dim::Fixed(200);
        check_graph_io("model", &fixed, &ok_in, &out).unwrap();
        let mut bad = ok_in.clone();
        bad[1].name = "z".into();
        assert!(check_graph_io("model", spec, &bad, &out)
            .unwrap_err()
            .contains("\"noise\""));
    }
}
