//! What `pack.json` says: the manifest's types, as serde reads them, and the sizes they imply.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::time::Rate;

pub const PACK_FORMAT: &str = "openx-sound-pack";
/// The newest pack format this build reads. Version 1 packs load unchanged; version 2 adds
/// text conditioning, shipped tensors, several encoders, a conditioner, graphs with
/// external data and the model's provenance.
pub const PACK_FORMAT_VERSION: u32 = 2;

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
    /// Version 2: where the weights came from (carried into every dataset built with it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelInfo>,
    /// Version 2: the episode's instruction, tokenized, as one more model input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<TextSpec>,
    /// Version 2: float32 tensors shipped in the pack (little-endian, row-major), by name.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub tensors: BTreeMap<String, TensorFile>,
}

/// The model a pack was exported from, and the checkpoints its weights are.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    pub name: String,
    pub variant: String,
    /// Where its code is.
    pub code: String,
    /// Checkpoint role (`flow`, `vae`, ...) → file name and sha256.
    pub checkpoints: BTreeMap<String, FileRef>,
    /// The checkpoints are random weights of the model's own shape (for parity and cost
    /// checks): the pack's audio is test audio.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub random_init: bool,
}

/// A file of the pack or beside it, pinned by its sha256.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FileRef {
    pub file: String,
    pub sha256: String,
}

/// Text conditioning: the instruction tokenized by `tokenizer` (a tokenizers JSON) into
/// `length` int64 ids, padded and truncated as that file says.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TextSpec {
    /// Graph input name; an int64 `[B, length]` tensor.
    pub input: String,
    pub tokenizer: String,
    pub sha256: String,
    pub length: usize,
}

/// A float32 tensor file of the pack.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TensorFile {
    pub file: String,
    pub sha256: String,
    pub shape: Vec<usize>,
}

/// What the unconditional pass of classifier-free guidance is conditioned on.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(untagged)]
pub enum Uncond {
    /// Version 1: `zeros`, every condition zero.
    Named(String),
    /// Version 2: encoder features replaced by pack tensors (broadcast to the features'
    /// shapes), then through the conditioner like the conditional features.
    Features { features: BTreeMap<String, String> },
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
    /// `euler` (flow matching: the model graph gives a velocity `v`, integrated from
    /// `t_start` to `t_end`), or `dpm_solver++_2m` (diffusion: the model graph gives the noise
    /// `eps` at the discrete step index, sampled by multistep DPM-Solver++ of order 2 over
    /// the `diffusion` schedule, from t = 1 to 1/train_steps).
    pub solver: String,
    pub steps: usize,
    pub t_start: f32,
    pub t_end: f32,
    /// Classifier-free guidance: `v = s * v_cond + (1 - s) * v_uncond`; 1 disables the unconditional pass.
    pub cfg_scale: f32,
    /// Encoder outputs passed to the velocity graph as conditions (the conditioner's
    /// outputs when there is one).
    pub conditions: Vec<String>,
    pub uncond: Uncond,
    /// Version 2: the graphs run once per window on the video and text inputs, in order;
    /// their outputs are the features. Empty: the one graph named `encoder`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub encoders: Vec<String>,
    /// Version 2: a graph from the features to the conditions, run once per window for the
    /// conditional pass and once per window length for the unconditional one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conditioner: Option<String>,
    /// The noise schedule of a diffusion pack (`solver: dpm_solver++_2m`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diffusion: Option<DiffusionSpec>,
    /// Encoders (by graph name) whose batch is units of frames, each encoded on its own:
    /// MMAudio's CLIP reads one frame, its Synchformer 16-frame segments 8 apart. The
    /// pipeline encodes each distinct unit of an episode once and gathers its features into
    /// every window that holds it.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub units: BTreeMap<String, UnitSpec>,
}

/// How an encoder's batch is cut from a window: units of `frames` frames, `stride` apart
/// (a window of T frames holds `(T - frames) / stride + 1`, rounded down), `chunk` of them
/// per run. The
/// graph reads `[N, frames, 3, H, W]` and gives `[N, k, D]`; a window's feature is its
/// units' `k` rows back to back, `[1, units * k, D]`.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct UnitSpec {
    pub frames: usize,
    pub stride: usize,
    /// Units per run: bounds the activations (ViT-H at 384² holds about 0.3 GB of attention
    /// per frame), not the result.
    pub chunk: usize,
}

/// A diffusion model's training schedule, which its sampler needs.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DiffusionSpec {
    /// `scaled_linear`: LDM's "linear" betas, `linspace(sqrt(beta_start), sqrt(beta_end),
    /// train_steps)^2` (Stable Diffusion's and Diff-Foley's).
    pub schedule: String,
    pub beta_start: f64,
    pub beta_end: f64,
    pub train_steps: usize,
    /// `epsilon`: the model graph predicts the noise.
    pub prediction: String,
}

/// The solvers a pack may name.
pub const SOLVERS: [&str; 2] = ["euler", "dpm_solver++_2m"];

impl IterativeSpec {
    /// The model graph's output: a velocity for flow matching, the noise for diffusion.
    pub fn model_output(&self) -> &'static str {
        if self.diffusion.is_some() {
            "eps"
        } else {
            "v"
        }
    }

    /// The graphs that read the video and text, in run order.
    pub fn encoder_graphs(&self) -> Vec<&str> {
        if self.encoders.is_empty() {
            vec!["encoder"]
        } else {
            self.encoders.iter().map(String::as_str).collect()
        }
    }

    /// One window's latent dims for `noise_len` values: the first (time) dim scaled to the
    /// window, the others as declared.
    pub fn latent_dims(&self, noise_len: usize) -> Vec<i64> {
        let tail: usize = self.latent_shape[1..].iter().product();
        let mut dims = vec![(noise_len / tail.max(1)) as i64];
        dims.extend(self.latent_shape[1..].iter().map(|&d| d as i64));
        dims
    }
}

#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GraphSpec {
    pub file: String,
    pub sha256: String,
    /// Version 2: the weights of a graph over protobuf's 2 GB limit, in one file beside it
    /// (the graph is then opened from its path, so ONNX Runtime finds them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub external_data: Option<FileRef>,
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

impl PackManifest {
    /// The unit encoder's spec that reads video input `v` (`iterative.units`), if any.
    pub fn unit_of(&self, v: &VideoSpec) -> Option<&UnitSpec> {
        let it = self.iterative.as_ref()?;
        it.units
            .iter()
            .find(|(g, _)| {
                self.graphs
                    .get(*g)
                    .is_some_and(|g| g.inputs.contains_key(&v.input))
            })
            .map(|(_, u)| u)
    }

    /// Per video input, whether a unit encoder reads it.
    pub fn unit_inputs(&self) -> Vec<bool> {
        self.video
            .iter()
            .map(|v| self.unit_of(v).is_some())
            .collect()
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
