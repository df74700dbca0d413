//! The plan's data: datasets, work units and shards, the unit store a cached plan reads
//! from, and the plan's hash and invariants, checked one unit at a time.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::source::registry::RateSource;
use crate::time::Rate;
use sha2::Digest;

/// One dataset of the plan.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlannedDataset {
    pub dir: PathBuf,
    /// Name used in outputs (manifest `name`, else dataset_info `name`).
    pub name: String,
    pub version: String,
    pub control_hz: Rate,
    pub control_hz_source: RateSource,
    /// Step feature key of the camera view that feeds the model.
    pub camera: String,
    /// Why that view: named in the manifest, or the default rule and what it passed over.
    #[serde(default)]
    pub camera_source: String,
    pub splits: Vec<String>,
    /// Episodes the selected splits hold (read, not skipped).
    pub available: u64,
    pub selected: u64,
    /// Records or shards that could not be read while planning, one line each.
    pub skipped: Vec<String>,
    /// What is written but not as the source holds it, one line each: features the
    /// records carry that `features.json` does not declare (not in the output), frames cut
    /// short (decoded leniently). A build with any exits 1.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    /// How planning read the records (not part of the plan: a cached plan read nothing).
    #[serde(skip)]
    pub read: PlanningRead,
}

/// One episode to build.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorkUnit {
    /// Position in the plan; the episode's `episode_index` in the output (skipped episodes leave gaps).
    pub episode_index: u64,
    /// Global index of the episode's first step (`index` column), by plan order.
    pub first_step_index: u64,
    /// Index into `Plan::datasets`.
    pub dataset: usize,
    /// Output shard of its dataset.
    pub shard: usize,
    /// Size of the source record, for shard sizing.
    pub record_bytes: u64,
    pub split: String,
    pub shard_index: usize,
    pub record_index: u64,
    pub offset: u64,
    pub index_in_split: u64,
    pub identity: String,
    pub num_steps: u64,
    /// Exact audio length `N = floor(T * 16000 / f_c)`.
    pub num_samples: u64,
    /// sha256 of the source record (hex).
    pub source_sha256: String,
    /// The record's masked CRC32C (TFRecord framing): the run matches the record it reads to
    /// this one by CRC and length instead of hashing it again.
    pub source_crc32c: u32,
    /// Seed of this episode's generation, derived from the base seed and the identity.
    pub seed: u64,
    /// Frames of the episode (any camera) whose encoding is cut short
    /// ([`ImageFormat::is_complete`](crate::model::ImageFormat::is_complete)).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub damaged_frames: u64,
    /// Its skill, from its instruction by the shipped taxonomy ([`crate::skills`]).
    #[serde(default)]
    pub skill: String,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// One output shard: a steps file and an episodes file holding a run of consecutive units.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardPlan {
    /// Position among all shards of the build (datasets in manifest order).
    pub ordinal: usize,
    pub dataset: usize,
    /// Index among its dataset's shards (in the file name).
    pub index: usize,
    /// `Plan::units[units]`.
    pub units: std::ops::Range<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plan {
    pub manifest: PathBuf,
    pub manifest_sha256: String,
    pub output: PathBuf,
    pub base_seed: u64,
    /// Target size of one shard in bytes (source record bytes + 4 bytes per audio sample).
    pub shard_bytes: u64,
    /// Most episodes in one shard.
    pub shard_episodes: u64,
    pub datasets: Vec<PlannedDataset>,
    /// Every unit, in order; empty when they live in `store` (a build's plan: read from the
    /// cache, or spilled to a temp file while planning).
    #[serde(default)]
    pub units: Vec<WorkUnit>,
    pub shards: Vec<ShardPlan>,
    /// Whether this process hashed every record while planning (a plan read back from the
    /// plan cache did not, so a build hashes each record again when it reads it).
    #[serde(skip)]
    pub records_hashed: bool,
    /// Where the units are when they are not in memory.
    #[serde(skip)]
    pub store: Option<std::sync::Arc<UnitStore>>,
}

/// The units of a cached plan, read from the cache's units file when a task's turn comes:
/// a build then holds 8 bytes per episode instead of its ~280-byte plan entry. The file
/// stays open, so what is read is the inode that was checked, whatever renames follow.
#[derive(Debug)]
pub struct UnitStore {
    pub(crate) path: PathBuf,
    pub(crate) file: std::sync::Mutex<std::fs::File>,
    /// Byte offset of each unit's line, and the file's length last.
    pub(crate) offsets: Vec<u64>,
    /// (steps, samples) of each shard, for progress totals.
    pub(crate) shard_totals: Vec<(u64, u64)>,
    /// The plan hash, verified while the file was read.
    pub(crate) plan_hash: String,
}

impl UnitStore {
    fn count(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    fn read(&self, range: std::ops::Range<usize>) -> std::result::Result<Vec<WorkUnit>, String> {
        use std::io::{Read as _, Seek as _};
        let at = |e: std::io::Error| format!("{}: {e}", self.path.display());
        let (Some(&a), Some(&b)) = (self.offsets.get(range.start), self.offsets.get(range.end))
        else {
            return Err(format!("{}: no units {range:?}", self.path.display()));
        };
        let mut bytes = vec![0u8; b.saturating_sub(a) as usize];
        {
            let mut f = self.file.lock().unwrap_or_else(|e| e.into_inner());
            f.seek(std::io::SeekFrom::Start(a)).map_err(at)?;
            f.read_exact(&mut bytes).map_err(at)?;
        }
        let mut out = Vec::with_capacity(range.len());
        let mut lines = bytes.split(|&c| c == b'\n');
        for i in range {
            let u: WorkUnit = serde_json::from_slice(lines.next().unwrap_or_default())
                .map_err(|e| format!("{}: unit {i}: {e}", self.path.display()))?;
            if u.episode_index != i as u64 {
                return Err(format!(
                    "{}: unit {i} is not where it was",
                    self.path.display()
                ));
            }
            out.push(u);
        }
        Ok(out)
    }
}

impl Plan {
    /// The invariants a build indexes by, checked on a plan read back from disk so that a
    /// damaged or edited file is refused instead of panicking: units numbered in order with
    /// running step counts and exact track lengths, shards covering them in order, every
    /// index in range.
    pub fn check(&self) -> std::result::Result<(), String> {
        let mut c = UnitCheck::new(self, self.unit_count())?;
        // A store's units were checked one by one as the cache was read.
        if self.store.is_none() {
            for u in &self.units {
                c.next(u)?;
            }
        }
        Ok(())
    }

    /// This plan with every unit in memory (a cached plan's are read from its file).
    pub fn into_loaded(self) -> std::result::Result<Plan, String> {
        let Some(store) = &self.store else {
            return Ok(self);
        };
        let units = store.read(0..store.count())?;
        Ok(Plan {
            units,
            store: None,
            ..self
        })
    }

    /// How many units the plan has, in memory or in its store.
    pub fn unit_count(&self) -> usize {
        self.store.as_ref().map_or(self.units.len(), |s| s.count())
    }

    /// The units `range` (a task's, or a shard's), from memory or from the store.
    pub fn units_in(
        &self,
        range: std::ops::Range<usize>,
    ) -> std::result::Result<Vec<WorkUnit>, String> {
        match &self.store {
            Some(store) => store.read(range),
            None => self
                .units
                .get(range.clone())
                .map(<[WorkUnit]>::to_vec)
                .ok_or_else(|| format!("the plan has no units {range:?}")),
        }
    }

    /// (steps, samples) of the shard with this ordinal.
    pub fn shard_totals(&self, ordinal: usize) -> (u64, u64) {
        if let Some(store) = &self.store {
            return store.shard_totals.get(ordinal).copied().unwrap_or_default();
        }
        let units = self
            .shards
            .get(ordinal)
            .and_then(|s| self.units.get(s.units.clone()))
            .unwrap_or_default();
        units
            .iter()
            .fold((0, 0), |(t, n), u| (t + u.num_steps, n + u.num_samples))
    }

    /// sha256 over everything that determines the build's output, in canonical JSON (keys
    /// sorted at every level, as `serde_json::Value` writes them).
    pub fn hash(&self) -> String {
        if let Some(store) = &self.store {
            return store.plan_hash.clone();
        }
        let mut h = PlanHasher::new(self);
        for u in &self.units {
            h.unit(u);
        }
        h.finish()
    }

    /// Every dataset's warnings, each line led by its dataset's name.
    pub fn warnings(&self) -> Vec<String> {
        self.datasets
            .iter()
            .flat_map(|d| d.warnings.iter().map(move |w| format!("{}: {w}", d.name)))
            .collect()
    }

    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "plan for {} (manifest sha256 {})",
            self.manifest.display(),
            &self.manifest_sha256[..12]
        );
        let _ = writeln!(s, "  output: {}", self.output.display());
        for (i, d) in self.datasets.iter().enumerate() {
            let units: Vec<&WorkUnit> = self.units.iter().filter(|u| u.dataset == i).collect();
            let steps: u64 = units.iter().map(|u| u.num_steps).sum();
            let samples: u64 = units.iter().map(|u| u.num_samples).sum();
            let _ = writeln!(
                s,
                "  {} {}: {} of {} episodes, {} steps, {:.1} s of audio at {} Hz control ({}), camera {} ({})",
                d.name,
                d.version,
                d.selected,
                d.available,
                steps,
                samples as f64 / crate::time::SAMPLE_RATE as f64,
                d.control_hz,
                d.control_hz_source,
                d.camera,
                d.camera_source
            );
            if d.read.skimmed {
                let _ = writeln!(s, "    {}", d.read.line(d.available));
            }
            if let Some(why) = &d.read.full_because {
                let _ = writeln!(s, "    planning read every byte of each record: {why}");
            }
            for sk in &d.skipped {
                let _ = writeln!(s, "    skipped: {}", sk.replace('\n', "\n      "));
            }
            for w in &d.warnings {
                let _ = writeln!(s, "    warning: {w}");
            }
            for u in units.iter().take(20) {
                let _ = writeln!(
                    s,
                    "    episode {:>5}  {} #{:<5} source shard {} record {} @{}  -> shard {}  {} steps  {} samples  {}",
                    u.episode_index,
                    u.split,
                    u.index_in_split,
                    u.shard_index,
                    u.record_index,
                    u.offset,
                    u.shard,
                    u.num_steps,
                    u.num_samples,
                    u.identity
                );
            }
            if units.len() > 20 {
                let _ = writeln!(s, "    … {} more (use --json for all)", units.len() - 20);
            }
        }
        let _ = writeln!(
            s,
            "  {} work units, plan hash {}",
            self.unit_count(),
            &self.hash()[..16]
        );
        s
    }
}

/// The plan hash, fed one unit at a time: the canonical JSON (keys sorted at every level, as
/// `serde_json::Value` writes them) streamed into sha256. A `Value` of the whole plan costs
/// about 2 KB per unit, which at 120k episodes outweighs everything else a build holds.
pub(crate) struct PlanHasher {
    w: crate::sink::parquet::HashingWriter<std::io::Sink>,
    first: bool,
}

// Writing into the hasher cannot fail, and neither can turning these plain structs into
// values, so errors are dropped rather than threaded through.
impl PlanHasher {
    pub(crate) fn new(plan: &Plan) -> PlanHasher {
        use serde_json::Value;
        use std::io::Write as _;
        let mut w = crate::sink::parquet::HashingWriter::new(std::io::sink());
        let list = |w: &mut crate::sink::parquet::HashingWriter<std::io::Sink>,
                    items: Vec<Value>| {
            let _ = serde_json::to_writer(w, &Value::Array(items));
        };
        let datasets: Vec<Value> = plan
            .datasets
            .iter()
            .map(|d| serde_json::json!({"name": d.name, "version": d.version, "control_hz": d.control_hz, "camera": d.camera}))
            .collect();
        let _ = write!(w, "{{\"base_seed\":{},\"datasets\":", plan.base_seed);
        list(&mut w, datasets);
        let _ = w.write_all(b",\"shards\":");
        let shards = plan
            .shards
            .iter()
            .map(|s| serde_json::to_value(s).unwrap_or(Value::Null))
            .collect();
        list(&mut w, shards);
        let _ = w.write_all(b",\"units\":[");
        PlanHasher { w, first: true }
    }

    pub(crate) fn unit(&mut self, u: &WorkUnit) {
        use std::io::Write as _;
        if !std::mem::take(&mut self.first) {
            let _ = self.w.write_all(b",");
        }
        let mut v = serde_json::to_value(u).unwrap_or(serde_json::Value::Null);
        // What planning observed rather than chose: a plan that skimmed past the frames
        // knows neither, and builds the same bytes as one that read them.
        if let Some(m) = v.as_object_mut() {
            m.remove("source_sha256");
            m.remove("damaged_frames");
        }
        let _ = serde_json::to_writer(&mut self.w, &v);
    }

    pub(crate) fn finish(mut self) -> String {
        use std::io::Write as _;
        let _ = self.w.write_all(b"]}");
        hex::encode(self.w.hasher.finalize())
    }
}

/// [`Plan::check`], fed one unit at a time (a cached plan's units are checked as they are
/// read from its file).
pub(crate) struct UnitCheck<'a> {
    plan: &'a Plan,
    next: usize,
    step: u64,
    shard: usize,
}

impl<'a> UnitCheck<'a> {
    /// Checks the shards against each other and against `count` units.
    pub(crate) fn new(plan: &'a Plan, count: usize) -> std::result::Result<UnitCheck<'a>, String> {
        let mut next = 0usize;
        // Shards of a dataset are numbered 0, 1, ... in order: two with one index would
        // write the same files.
        let mut per_dataset = vec![0usize; plan.datasets.len()];
        for (k, s) in plan.shards.iter().enumerate() {
            if s.ordinal != k || s.units.start != next || s.units.is_empty() || s.units.end > count
            {
                return Err(format!("shard {k} does not follow the one before it"));
            }
            // The writer's memory bound.
            if s.units.len() as u64 > plan.shard_episodes {
                return Err(format!(
                    "shard {k} holds {} episodes, more than {}",
                    s.units.len(),
                    plan.shard_episodes
                ));
            }
            let before = per_dataset
                .get_mut(s.dataset)
                .ok_or_else(|| format!("shard {k} names dataset {}", s.dataset))?;
            if s.index != *before {
                return Err(format!(
                    "shard {k} has index {} of its dataset, not {before}",
                    s.index
                ));
            }
            *before += 1;
            next = s.units.end;
        }
        if next != count {
            return Err("the shards do not cover every unit".into());
        }
        Ok(UnitCheck {
            plan,
            next: 0,
            step: 0,
            shard: 0,
        })
    }

    /// The next unit, in order; the ordinal of its shard.
    pub(crate) fn next(&mut self, u: &WorkUnit) -> std::result::Result<usize, String> {
        let (i, plan) = (self.next, self.plan);
        let d = plan.datasets.get(u.dataset).ok_or_else(|| {
            format!(
                "unit {i} names dataset {} of {}",
                u.dataset,
                plan.datasets.len()
            )
        })?;
        if u.episode_index != i as u64 || u.first_step_index != self.step {
            return Err(format!("unit {i} is out of order"));
        }
        if u.num_samples != d.control_hz.track_len(u.num_steps) {
            return Err(format!(
                "unit {i} has a track length its step count does not give"
            ));
        }
        self.step = self
            .step
            .checked_add(u.num_steps)
            .ok_or_else(|| format!("unit {i}: step count overflows"))?;
        // `new` checked that the shards cover 0..count in order.
        while plan
            .shards
            .get(self.shard)
            .is_some_and(|s| s.units.end <= i)
        {
            self.shard += 1;
        }
        let s = plan
            .shards
            .get(self.shard)
            .ok_or_else(|| format!("unit {i} is in no shard"))?;
        if u.dataset != s.dataset || u.shard != s.index {
            return Err(format!("shard {} holds units of another shard", self.shard));
        }
        self.next += 1;
        Ok(self.shard)
    }
}

/// Where planning hands each unit, numbered and assigned to its shard, in plan order.
pub trait UnitSink {
    fn push(&mut self, unit: WorkUnit) -> Result<()>;
}

impl UnitSink for Vec<WorkUnit> {
    fn push(&mut self, unit: WorkUnit) -> Result<()> {
        Vec::push(self, unit);
        Ok(())
    }
}

/// How planning read a dataset.
#[derive(Debug, Clone, Default)]
pub struct PlanningRead {
    /// Whether planning skimmed past the frames (false too for a plan from the cache).
    pub skimmed: bool,
    /// Why every byte was read although skimming was asked for (or the default).
    pub full_because: Option<String>,
    /// Bytes of the shards read (not skipped) while skimming.
    pub bytes: u64,
    /// Bytes fetched from object storage while planning the dataset.
    pub fetched: u64,
}

impl PlanningRead {
    /// "planning read 1.2 MB past the frames of 25 records (48 KB each), 1.3 MB fetched".
    pub fn line(&self, records: u64) -> String {
        let mb = |b: u64| format!("{:.2} MB", b as f64 / 1e6);
        let mut s = format!(
            "planning read {} past the frames of {records} records ({:.1} KB each)",
            mb(self.bytes),
            self.bytes as f64 / records.max(1) as f64 / 1e3
        );
        if self.fetched > 0 {
            s.push_str(&format!(", {} fetched from the store", mb(self.fetched)));
        }
        s
    }
}
