//! The dataset manifest (`dataset.json`), per-shard receipts, and the build identity: what a finished build promises.
//!
//! Everything here is deterministic (no timestamps, hostnames or hash-map orders), so two
//! builds of the same plan produce the same bytes. Timings live in the report instead.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::sink::parquet::FileSummary;

pub const DATASET_FILE: &str = "dataset.json";
pub const BUILD_FILE: &str = "build.json";

/// What a build directory is a build of; a rerun with different inputs is refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BuildIdentity {
    pub schema_version: String,
    pub plan_hash: String,
    pub manifest_sha256: String,
    pub pack_id: String,
    pub pack_version: String,
    pub pack_sha256: String,
    /// Execution provider (`cpu`, `cuda`) and sha256 of the ONNX Runtime library: another
    /// provider or runtime build computes other floats, so its shards must not be mixed in.
    #[serde(default)]
    pub provider: String,
    #[serde(default)]
    pub runtime_sha256: String,
    pub shards: usize,
    /// The code that turned plan and pack into bytes: `openx-sound <version> r<revision>`
    /// (see `pipeline::phases::OUTPUT_REVISION`). Empty in trees written before it was recorded.
    #[serde(default)]
    pub generator: String,
}

/// One episode as the shards hold it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeEntry {
    pub episode_index: u64,
    pub dataset: String,
    pub split: String,
    pub identity: String,
    /// Ordinal of its shard in `DatasetManifest::shards`.
    pub shard: usize,
    /// Row group of the episode in both the steps and the episodes file.
    pub row_group: u64,
    pub num_steps: u64,
    pub num_samples: u64,
    pub source_sha256: String,
    /// The episode's skill (`manifests/skills.yaml`, from its instruction).
    #[serde(default)]
    pub skill: String,
    /// Frames (any camera) whose encoding is cut short, written as the decoder fills them.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub damaged_frames: u64,
    /// Every frame of the dataset's camera is blank in this episode (a camera that failed):
    /// its audio is made from black frames. Reported; the dataset's camera is not re-decided.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub blank_camera: bool,
    /// The pack reads the instruction and the episode has none: it got the empty text.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub empty_text: bool,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SkippedEntry {
    pub episode_index: u64,
    pub dataset: String,
    pub identity: String,
    pub reason: String,
}

/// Loudness figures of one written episode, for reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeAudio {
    pub episode_index: u64,
    pub seconds: f64,
    pub peak: f32,
    pub rms_dbfs: f32,
    pub clip_fraction: f32,
    pub silent_fraction: f32,
    /// The automatic sync check (absent in receipts of builds that did not run it).
    #[serde(default)]
    pub sync: Option<crate::transform::synccheck::SyncCheck>,
    /// The check on the track shifted by known amounts (absent in receipts of older builds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probe: Option<crate::transform::synccheck::Probe>,
}

/// Written next to a finished shard; proves it is complete and says what it holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardReceipt {
    pub plan_hash: String,
    pub ordinal: usize,
    pub dataset: String,
    pub index: usize,
    pub steps: FileSummary,
    pub episodes: FileSummary,
    pub written: Vec<EpisodeEntry>,
    pub skipped: Vec<SkippedEntry>,
    pub audio: Vec<EpisodeAudio>,
}

pub fn receipt_path(dataset: &str, index: usize) -> String {
    format!("data/{dataset}/shard-{index:05}.json")
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardEntry {
    pub dataset: String,
    pub index: usize,
    pub steps: FileSummary,
    pub episodes: FileSummary,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetEntry {
    pub name: String,
    pub version: String,
    pub control_hz: String,
    pub camera: String,
    pub splits: Vec<String>,
    pub planned: u64,
    pub written: u64,
    /// Planned episodes the build skipped (listed in `DatasetDoc::skipped`).
    pub skipped: u64,
    /// Source records (or shard files) of the selected splits that could not be read while
    /// planning, one line each with its file and byte offset: episodes that never got an
    /// `episode_index`.
    #[serde(default)]
    pub unreadable: Vec<String>,
    /// What was written but not as the source holds it (undeclared features left out,
    /// frames cut short), one line each; a build with any exits 1.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    pub steps: u64,
    pub audio_seconds: f64,
    /// Written episodes without an instruction that a text-conditioned pack got the empty
    /// text for.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub empty_text: u64,
}

/// dataset.json, one field list for every way it is held. `E` is its episode index: a `Vec`
/// when read ([`DatasetManifest`]), streamed from the shard receipts when finalize writes
/// it, left out of the report's copy ([`NoIndex`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound(
    serialize = "E: Serialize + EpisodeIndex",
    deserialize = "E: Deserialize<'de>"
))]
pub struct DatasetDoc<E> {
    pub schema_version: String,
    pub tool: String,
    pub build: BuildIdentity,
    pub sample_rate: u32,
    pub datasets: Vec<DatasetEntry>,
    pub shards: Vec<ShardEntry>,
    #[serde(skip_serializing_if = "EpisodeIndex::omitted")]
    pub episodes: E,
    pub skipped: Vec<SkippedEntry>,
    /// Which model made the audio, under which licences (empty in trees written before it
    /// was recorded).
    #[serde(default)]
    pub model: ModelProvenance,
}

/// The model behind a build's audio, as its pack names it: what dataset.json and the report
/// carry so nobody mistakes the placeholder for V2A audio, or uses weights against their
/// licence.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelProvenance {
    /// `id version` of the pack.
    pub pack: String,
    /// `name variant` of the model the pack was exported from; empty when it names none.
    pub model: String,
    /// Where the model's code is.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub code: String,
    /// `code` and `weights` licences.
    pub license: BTreeMap<String, String>,
    /// Checkpoint role → sha256 of the file the weights came from.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub checkpoints: BTreeMap<String, String>,
    /// The audio is not a trained model's: the embedded reference graph's, or a test
    /// pack's (one whose model names no checkpoint its weights came from, or random ones).
    pub placeholder: bool,
    /// The pack's checkpoints are random weights of the model's shape.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub random_init: bool,
}

impl ModelProvenance {
    /// Whether the audio is the embedded reference graph's.
    pub fn is_reference(&self) -> bool {
        self.pack.split(' ').next() == Some(crate::transform::pack::REFERENCE_ID)
    }

    /// The line a report and a build summary print when the audio is not a V2A model's.
    pub fn notice(&self) -> Option<String> {
        if !self.placeholder {
            return None;
        }
        let fix = "build with a V2A pack (pipelines/mmaudio) for OpenX-Sound";
        Some(if self.is_reference() {
            format!(
                "the audio is the reference placeholder ({}), not a video-to-audio model: {fix}",
                self.pack
            )
        } else if self.model.is_empty() {
            format!(
                "the audio is test audio: pack {} names no model its weights came from: {fix}",
                self.pack
            )
        } else if self.random_init {
            format!(
                "the audio is test audio: pack {} ({}) was exported from random weights (pipelines/mmaudio/random_checkpoints.py), not the trained checkpoints: {fix}",
                self.pack, self.model
            )
        } else {
            format!(
                "the audio is test audio: pack {} ({}) names no checkpoint its weights came from (no learned weights): {fix}",
                self.pack, self.model
            )
        })
    }
}

/// dataset.json with every episode in memory, as loaders and validation read it.
pub type DatasetManifest = DatasetDoc<Vec<EpisodeEntry>>;

/// An episode index `DatasetDoc` can hold; `omitted` ones are not written at all.
pub trait EpisodeIndex {
    fn omitted(&self) -> bool {
        false
    }
}

impl EpisodeIndex for Vec<EpisodeEntry> {}

/// No episode index: read past unread (nothing is held), and not written. The report's copy
/// of dataset.json, where ~350 bytes per episode would be 40 MB of copy at 120k episodes.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NoIndex;

impl EpisodeIndex for NoIndex {
    fn omitted(&self) -> bool {
        true
    }
}

impl Serialize for NoIndex {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_unit()
    }
}

impl<'de> Deserialize<'de> for NoIndex {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<NoIndex, D::Error> {
        serde::de::IgnoredAny::deserialize(d).map(|_| NoIndex)
    }
}

/// The largest dataset.json read: ~1 KB an episode, so a million episodes fit.
pub const MAX_DATASET_JSON_BYTES: u64 = 2 << 30;

impl DatasetManifest {
    /// dataset.json of `dir`, with every name and file it gives checked (see
    /// [`check_names`]) and its episode index consistent: each episode of a listed dataset
    /// and shard, no `episode_index` twice.
    pub fn read(dir: &Path) -> crate::Result<DatasetManifest> {
        let path = dir.join(DATASET_FILE);
        let bytes = crate::paths::read_bounded(&path, MAX_DATASET_JSON_BYTES)
            .map_err(|e| crate::Error::io(e, "cannot read", &path))?;
        let m: DatasetManifest =
            serde_json::from_slice(&bytes).map_err(|e| crate::Error::json(&e, &path))?;
        check_names(dir, &m.datasets, &m.shards)?;
        check_episodes(dir, &m)?;
        Ok(m)
    }
}

/// Refuses a dataset.json whose names could lead a reader or an export outside `dir`, naming
/// the field: every dataset's name and version one plain folder name (as a build makes
/// them), no name twice, every shard of a listed dataset, and its files confined to `dir`.
/// A downloaded dataset is input like any other, and its names become folders of exports.
fn check_names(dir: &Path, datasets: &[DatasetEntry], shards: &[ShardEntry]) -> crate::Result<()> {
    let file = dir.join(DATASET_FILE);
    let bad = |field: String, why: String| {
        crate::Error::Invalid(format!("{}: {field} {why}", file.display()))
    };
    let mut names = std::collections::BTreeSet::new();
    for (i, d) in datasets.iter().enumerate() {
        crate::paths::safe_name(&d.name).map_err(|why| bad(format!("datasets[{i}].name"), why))?;
        if let Some(why) = crate::paths::component(&d.version) {
            return Err(bad(
                format!("datasets[{i}].version {:?}", d.version),
                format!("cannot be a folder of an export: {why}"),
            ));
        }
        if !names.insert(d.name.as_str()) {
            return Err(bad(
                format!("datasets[{i}].name {:?}", d.name),
                "is listed twice".into(),
            ));
        }
    }
    for (i, s) in shards.iter().enumerate() {
        if !names.contains(s.dataset.as_str()) {
            return Err(bad(
                format!("shards[{i}].dataset {:?}", s.dataset),
                "is not a dataset of datasets[]".into(),
            ));
        }
        for (field, f) in [("steps", &s.steps), ("episodes", &s.episodes)] {
            crate::paths::confined(dir, &f.path)
                .map_err(|why| bad(format!("shards[{i}].{field}.path {:?}", f.path), why))?;
        }
    }
    Ok(())
}

/// Each episode of a listed dataset and shard (of that dataset), no `episode_index` twice:
/// an export keyed by either would otherwise write an episode into another's folder, or
/// drop one silently.
fn check_episodes(dir: &Path, m: &DatasetManifest) -> crate::Result<()> {
    let file = dir.join(DATASET_FILE);
    let bad = |i: usize, why: String| {
        crate::Error::Invalid(format!("{}: episodes[{i}] {why}", file.display()))
    };
    let mut seen = std::collections::HashSet::with_capacity(m.episodes.len());
    for (i, e) in m.episodes.iter().enumerate() {
        let Some(shard) = m.shards.get(e.shard) else {
            return Err(bad(
                i,
                format!(
                    "names shard {}, but dataset.json lists {}",
                    e.shard,
                    m.shards.len()
                ),
            ));
        };
        if shard.dataset != e.dataset {
            return Err(bad(
                i,
                format!(
                    "is of dataset {:?}, but its shard {} holds {:?}",
                    e.dataset, e.shard, shard.dataset
                ),
            ));
        }
        if !seen.insert(e.episode_index) {
            return Err(bad(i, format!("repeats episode_index {}", e.episode_index)));
        }
    }
    Ok(())
}

impl DatasetDoc<NoIndex> {
    /// dataset.json of `dir` without its episode index, streamed from the file.
    pub fn read_summary(dir: &Path) -> crate::Result<DatasetDoc<NoIndex>> {
        let path = dir.join(DATASET_FILE);
        let (f, _) = crate::paths::open_bounded(&path, MAX_DATASET_JSON_BYTES)
            .map_err(|e| crate::Error::io(e, "cannot read", &path))?;
        let doc: DatasetDoc<NoIndex> = serde_json::from_reader(std::io::BufReader::new(f))
            .map_err(|e| crate::Error::json(&e, &path))?;
        check_names(dir, &doc.datasets, &doc.shards)?;
        Ok(doc)
    }
}

/// Reads a JSON file into `T`, with positioned errors.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> crate::Result<T> {
    let bytes = std::fs::read(path).map_err(|e| crate::Error::io(e, "cannot read", path))?;
    serde_json::from_slice(&bytes).map_err(|e| crate::Error::json(&e, path))
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> crate::Result<()> {
    use std::io::Write;
    let io =
        |e: std::io::Error| crate::Error::io(e, "cannot write (disk full or read-only?)", path);
    // Streamed into the file: dataset.json lists every episode, ~350 bytes each.
    let mut f = crate::atomic::AtomicFile::create(path).map_err(io)?;
    serde_json::to_writer_pretty(&mut f, value).map_err(|e| {
        if e.is_io() {
            io(e.into())
        } else {
            crate::Error::Invalid(e.to_string())
        }
    })?;
    f.write_all(b"\n").map_err(io)?;
    f.commit().map_err(io)
}

/// sha256 and size of a file, streaming.
pub fn hash_file(path: &Path) -> std::io::Result<(String, u64)> {
    // A FIFO or a device among a tree's files would hang the hash or never end it.
    let (f, _) = crate::paths::open_bounded(path, u64::MAX)?;
    crate::digest::sha256_reader(f)
}

#[cfg(test)]
mod provenance_tests {
    use super::ModelProvenance;

    #[test]
    fn random_weights_are_test_audio_and_trained_ones_are_not() {
        let trained = ModelProvenance {
            pack: "mmaudio-small-16k 1".into(),
            model: "MMAudio small_16k".into(),
            checkpoints: [("flow".to_string(), "ab".repeat(32))].into(),
            ..ModelProvenance::default()
        };
        assert_eq!(trained.notice(), None);
        let random = ModelProvenance {
            placeholder: true,
            random_init: true,
            ..trained.clone()
        };
        let n = random.notice().unwrap();
        assert!(n.contains("exported from random weights"), "{n}");
        // A trained pack's dataset.json has no random_init key: its bytes are as before.
        let json = serde_json::to_string(&trained).unwrap();
        assert!(!json.contains("random_init"), "{json}");
    }
}
