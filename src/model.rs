//! Plain data that flows between stages: episodes, their feature columns, and where they came from. No I/O.

use serde::Serialize;

/// Element type of a feature as declared in `features.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    Bool,
    Int8,
    Int16,
    Int32,
    Int64,
    Uint8,
    Uint16,
    Uint32,
    Uint64,
    Float16,
    Float32,
    Float64,
    String,
}

impl DType {
    pub fn parse(s: &str) -> Option<DType> {
        Some(match s {
            "bool" => DType::Bool,
            "int8" => DType::Int8,
            "int16" => DType::Int16,
            "int32" => DType::Int32,
            "int64" => DType::Int64,
            "uint8" => DType::Uint8,
            "uint16" => DType::Uint16,
            "uint32" => DType::Uint32,
            "uint64" => DType::Uint64,
            "float16" => DType::Float16,
            "float32" => DType::Float32,
            "float64" => DType::Float64,
            "string" => DType::String,
            _ => return None,
        })
    }

    pub fn name(&self) -> &'static str {
        match self {
            DType::Bool => "bool",
            DType::Int8 => "int8",
            DType::Int16 => "int16",
            DType::Int32 => "int32",
            DType::Int64 => "int64",
            DType::Uint8 => "uint8",
            DType::Uint16 => "uint16",
            DType::Uint32 => "uint32",
            DType::Uint64 => "uint64",
            DType::Float16 => "float16",
            DType::Float32 => "float32",
            DType::Float64 => "float64",
            DType::String => "string",
        }
    }

    /// Bytes per element in `ndarray.tobytes()` form (for `encoding: bytes|zlib`).
    pub fn size(&self) -> Option<usize> {
        Some(match self {
            DType::Bool | DType::Int8 | DType::Uint8 => 1,
            DType::Int16 | DType::Uint16 | DType::Float16 => 2,
            DType::Int32 | DType::Uint32 | DType::Float32 => 4,
            DType::Int64 | DType::Uint64 | DType::Float64 => 8,
            DType::String => return None,
        })
    }

    pub fn is_float(&self) -> bool {
        matches!(self, DType::Float16 | DType::Float32 | DType::Float64)
    }
}

/// What kind of TFDS feature connector produced a leaf.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LeafKind {
    Tensor,
    Image,
    Text,
    ClassLabel,
}

/// How a tensor's values are serialized (`Tensor.encoding`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    None,
    Bytes,
    Zlib,
}

/// Encoded image format, sniffed from magic bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    Jpeg,
    Png,
    Unknown,
}

impl ImageFormat {
    pub fn sniff(bytes: &[u8]) -> ImageFormat {
        if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
            ImageFormat::Jpeg
        } else if bytes.starts_with(&[0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A]) {
            ImageFormat::Png
        } else {
            ImageFormat::Unknown
        }
    }

    /// Whether an encoded frame ends as its format requires: a JPEG's last scan (`FF DA`)
    /// followed by its end-of-image marker (`FF D9`), a PNG's `IEND` chunk. A frame cut
    /// short still decodes (the JPEG decoder is lenient: the missing part comes out gray),
    /// so this is how such frames are counted. Entropy-coded JPEG data cannot hold `FF D9`
    /// (an `FF` there is stuffed or a restart marker), and an EXIF thumbnail's markers come
    /// before the main scan. Usually O(1): the marker is at the end.
    pub fn is_complete(&self, bytes: &[u8]) -> bool {
        const IEND: [u8; 8] = [b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82];
        match self {
            ImageFormat::Jpeg => {
                let last = |m: [u8; 2]| bytes.windows(2).rposition(|w| w == m);
                match last([0xFF, 0xD9]) {
                    None => false,
                    Some(eoi) => !bytes[eoi..].windows(2).any(|w| w == [0xFF, 0xDA]),
                }
            }
            ImageFormat::Png => bytes.ends_with(&IEND),
            ImageFormat::Unknown => true,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            ImageFormat::Jpeg => "jpeg",
            ImageFormat::Png => "png",
            ImageFormat::Unknown => "unknown",
        }
    }
}

/// The values of one feature, flattened across steps.
///
/// Following TFDS's own decoding: with `encoding: none` bools and ints arrive as int64 and
/// every float (float64 included) as float32, because that is all `tf.train.Example` holds.
/// `encoding: bytes|zlib` tensors keep their declared type exactly.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    I64(Vec<i64>),
    U64(Vec<u64>),
    F32(Vec<f32>),
    F64(Vec<f64>),
    /// One entry per element: encoded images, text, string tensors (slices of the record).
    Bytes(Vec<bytes::Bytes>),
}

impl Values {
    pub fn len(&self) -> usize {
        match self {
            Values::I64(v) => v.len(),
            Values::U64(v) => v.len(),
            Values::F32(v) => v.len(),
            Values::F64(v) => v.len(),
            Values::Bytes(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Name of the in-memory element type.
    pub fn storage(&self) -> &'static str {
        match self {
            Values::I64(_) => "int64",
            Values::U64(_) => "uint64",
            Values::F32(_) => "float32",
            Values::F64(_) => "float64",
            Values::Bytes(_) => "bytes",
        }
    }
}

/// Schema facts for one leaf feature, as read from `features.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Leaf {
    /// Full `/`-joined key as it appears in the `tf.train.Example` (`steps/observation/image`).
    pub key: String,
    /// True when the leaf sits below the episode's step sequence.
    pub per_step: bool,
    pub kind: LeafKind,
    pub dtype: DType,
    /// Declared shape of one element (one step for step features); `None` = unknown (-1).
    pub shape: Vec<Option<usize>>,
    pub encoding: Encoding,
    /// Declared `encodingFormat` of an image, when features.json has one.
    pub image_format: Option<String>,
    pub optional: bool,
    pub description: Option<String>,
}

impl Leaf {
    /// Number of values per element when every dim is known.
    pub fn known_len(&self) -> Option<usize> {
        self.shape
            .iter()
            .try_fold(1usize, |acc, d| d.and_then(|d| acc.checked_mul(d)))
    }

    /// The key without the step-sequence prefix (`observation/image` for `steps/observation/image`).
    pub fn short_key<'a>(&'a self, steps_prefix: &str) -> &'a str {
        if self.per_step {
            self.key
                .strip_prefix(steps_prefix)
                .and_then(|k| k.strip_prefix('/'))
                .unwrap_or(&self.key)
        } else {
            &self.key
        }
    }

    pub fn shape_string(&self) -> String {
        let dims: Vec<String> = self
            .shape
            .iter()
            .map(|d| d.map_or_else(|| "?".to_string(), |d| d.to_string()))
            .collect();
        format!("({})", dims.join(", "))
    }
}

/// One decoded feature of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    pub leaf: Leaf,
    pub values: Values,
    /// `offsets[t]..offsets[t+1]` indexes `values` for step `t` (for an episode-level
    /// feature there is one "step"). Row-major, as TFDS stacks them.
    pub offsets: Vec<usize>,
}

impl Column {
    /// Number of steps (or 1 for an episode-level feature).
    pub fn steps(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Index range into `values` of step `t`.
    pub fn range(&self, t: usize) -> Option<std::ops::Range<usize>> {
        let start = *self.offsets.get(t)?;
        let end = *self.offsets.get(t + 1)?;
        Some(start..end)
    }

    pub fn f32_step(&self, t: usize) -> Option<&[f32]> {
        match &self.values {
            Values::F32(v) => v.get(self.range(t)?),
            _ => None,
        }
    }

    pub fn bytes_step(&self, t: usize) -> Option<&[u8]> {
        match &self.values {
            Values::Bytes(v) => v.get(self.range(t)?.start).map(|b| b.as_ref()),
            _ => None,
        }
    }

    /// Converts numeric values of step `t` to f64 (for printing and proprioception).
    pub fn f64_step(&self, t: usize) -> Option<Vec<f64>> {
        let r = self.range(t)?;
        Some(match &self.values {
            Values::I64(v) => v.get(r)?.iter().map(|&x| x as f64).collect(),
            Values::U64(v) => v.get(r)?.iter().map(|&x| x as f64).collect(),
            Values::F32(v) => v.get(r)?.iter().map(|&x| x as f64).collect(),
            Values::F64(v) => v.get(r)?.to_vec(),
            Values::Bytes(_) => return None,
        })
    }
}

/// Where an episode came from, precisely enough to find and verify its source record.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SourceRef {
    pub dataset: String,
    pub version: String,
    pub split: String,
    /// File name of the shard.
    pub shard: String,
    pub shard_index: usize,
    /// Index of the record in its shard.
    pub record_index: u64,
    /// Byte offset of the record header in the shard file.
    pub offset: u64,
    /// Index of the episode in its split, in file order.
    pub index_in_split: u64,
}

impl std::fmt::Display for SourceRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}/{} episode {} (shard {}, record {}, byte offset {})",
            self.dataset,
            self.split,
            self.index_in_split,
            self.shard,
            self.record_index,
            self.offset
        )
    }
}

/// One RLDS episode with every feature it holds.
#[derive(Debug, Clone)]
pub struct Episode {
    pub source: SourceRef,
    /// Stable identity: `episode_metadata/file_path`, `episode_id`, or `split/<16 hex digits of a sha256 over its small features>`.
    pub identity: String,
    /// sha256 of the serialized source record.
    pub sha256: [u8; 32],
    pub num_steps: usize,
    /// Step features, sorted by key.
    pub steps: Vec<Column>,
    /// Episode-level features, sorted by key.
    pub meta: Vec<Column>,
    /// Keys present in the record but not declared in features.json, sorted.
    pub undeclared_keys: Vec<String>,
    /// Key prefix of the step sequence (`steps`).
    pub steps_prefix: String,
}

/// Step keys (below the step prefix) an episode's instruction is read from, first found.
pub const INSTRUCTION_KEYS: [&str; 3] = [
    "language_instruction",
    "observation/natural_language_instruction",
    "observation/instruction",
];

impl Episode {
    /// Step feature by its short key (`observation/image`) or full key (`steps/observation/image`).
    pub fn step(&self, key: &str) -> Option<&Column> {
        self.steps
            .iter()
            .find(|c| c.leaf.key == key || c.leaf.short_key(&self.steps_prefix) == key)
    }

    pub fn meta(&self, key: &str) -> Option<&Column> {
        self.meta.iter().find(|c| c.leaf.key == key)
    }

    /// Image step features (camera views), in key order.
    pub fn views(&self) -> impl Iterator<Item = &Column> {
        self.steps.iter().filter(|c| c.leaf.kind == LeafKind::Image)
    }

    /// The language instruction: step 0 of the usual OXE locations, or `None`.
    pub fn instruction(&self) -> Option<String> {
        for key in INSTRUCTION_KEYS {
            let Some(col) = self.step(key) else { continue };
            if let Some(b) = col.bytes_step(0) {
                return Some(String::from_utf8_lossy(b).into_owned());
            }
            // language_table stores character codes, zero padded.
            if let Values::I64(v) = &col.values {
                let r = col.range(0)?;
                let s: String = v
                    .get(r)?
                    .iter()
                    .take_while(|&&c| c != 0)
                    .filter_map(|&c| char::from_u32(c as u32))
                    .collect();
                return Some(s);
            }
        }
        None
    }

    /// Frames of the episode, any camera, whose encoding is cut short.
    pub fn damaged_frames(&self) -> u64 {
        let mut n = 0;
        for col in self.views() {
            for t in 0..self.num_steps {
                if let Some(b) = col.bytes_step(t) {
                    if !ImageFormat::sniff(b).is_complete(b) {
                        n += 1;
                    }
                }
            }
        }
        n
    }

    pub fn sha256_hex(&self) -> String {
        hex::encode(self.sha256)
    }
}

/// One model window of an episode's audio, as generated.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct WindowRecord {
    pub index: usize,
    /// First model frame of the window (of the first video input).
    pub start_frame: u64,
    /// First sample of the window at the model's sample rate.
    pub start_sample: u64,
    /// Seed of this window's noise.
    pub seed: u64,
    /// Length of the window in model samples (shorter than the pack's window when its
    /// graphs take dynamic lengths).
    pub samples: u64,
}

/// Loudness and health figures of a track.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AudioStats {
    pub peak: f32,
    pub rms_dbfs: f32,
    /// Fraction of samples with |x| >= 0.999.
    pub clip_fraction: f32,
    /// Fraction of 10 ms frames quieter than -60 dBFS.
    pub silent_fraction: f32,
    pub dc_offset: f32,
}

/// The aligned audio of one episode: exactly `N = floor(T * 16000 / f_c)` samples at 16 kHz.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AudioTrack {
    pub sample_rate: u32,
    #[serde(skip)]
    pub samples: Vec<f32>,
    /// `n_t = floor(t * 16000 / f_c)` for t = 0..=T; step t owns `[n_t, n_{t+1})`.
    pub boundaries: Vec<u64>,
    pub stats: AudioStats,
    pub windows: Vec<WindowRecord>,
    /// Samples the fit to N added (zeros at the end) or cut, after resampling.
    pub fit_padded: u64,
    pub fit_trimmed: u64,
    /// The automatic sync check, when the track was generated from frames.
    pub sync: Option<crate::transform::synccheck::SyncCheck>,
    /// The check on the track shifted by known amounts, with the check.
    pub probe: Option<crate::transform::synccheck::Probe>,
}

impl Values {
    /// Canonical little-endian bytes used for hashing and cross-checks against TFDS.
    pub fn canonical_bytes(&self) -> Vec<u8> {
        match self {
            Values::I64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::U64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::F64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            Values::Bytes(v) => v
                .iter()
                .flat_map(|b| {
                    (b.len() as u64)
                        .to_le_bytes()
                        .into_iter()
                        .chain(b.iter().copied())
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sniffs_magic_bytes() {
        assert_eq!(
            ImageFormat::sniff(&[0xFF, 0xD8, 0xFF, 0xE0]),
            ImageFormat::Jpeg
        );
        assert_eq!(
            ImageFormat::sniff(b"\x89PNG\r\n\x1a\n...."),
            ImageFormat::Png
        );
        assert_eq!(ImageFormat::sniff(b"GIF89a"), ImageFormat::Unknown);
        assert_eq!(ImageFormat::sniff(b""), ImageFormat::Unknown);
    }

    #[test]
    fn frames_cut_short_are_told_from_whole_ones() {
        let mut jpg = Vec::new();
        image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(32, 32, |x, y| {
            image::Rgb([x as u8 * 8, y as u8 * 8, 99])
        }))
        .write_to(
            &mut std::io::Cursor::new(&mut jpg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
        let f = ImageFormat::Jpeg;
        assert!(f.is_complete(&jpg));
        // Trailing padding after the end marker is still a whole frame.
        let mut padded = jpg.clone();
        padded.extend_from_slice(&[0, 0, 0]);
        assert!(f.is_complete(&padded));
        for cut in [jpg.len() - 1, jpg.len() / 2, 200] {
            assert!(!f.is_complete(&jpg[..cut]), "cut at {cut}");
        }
        let mut png = Vec::new();
        image::DynamicImage::ImageRgb8(image::RgbImage::new(4, 4))
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        assert!(ImageFormat::Png.is_complete(&png));
        assert!(!ImageFormat::Png.is_complete(&png[..png.len() - 4]));
    }
}
