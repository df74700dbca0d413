//! `openx-sound build`: plan → parallel synthesis → ordered shard writing → receipts → dataset.json, resumable.
//!
//! * The output directory records what it is a build of (`build.json`: plan hash, manifest
//!   and pack hashes). A rerun with anything different is refused, never mixed.
//! * A shard is finished when its receipt exists and both files match the receipt's sha256;
//!   finished shards are kept, anything else is rebuilt from scratch. Files appear under their
//!   final names only when complete, so a kill at any point leaves a resumable state.
//! * Work is split into tasks of one batch each (consecutive episodes of one shard, at most the
//!   pack's batch size): a pure function of the plan, so output bytes do not depend on `--jobs`.
//! * `--worker I --workers N` builds only shards with `ordinal % N == I`; `finalize` checks every
//!   receipt and writes dataset.json, so N workers + finalize equal one process.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::error::{Error, Result};
use crate::model::AudioTrack;
use crate::pipeline::plan::{Plan, ShardPlan, WorkUnit};
use crate::pipeline::run;
use crate::report::CpuTimer;
use crate::sink::dataset::{
    self, BuildIdentity, DatasetEntry, EpisodeAudio, EpisodeEntry, ShardEntry, ShardReceipt,
    SkippedEntry,
};
use crate::sink::parquet::{
    self, Encoded, Encoder, EpisodeRow, FileSummary, ShardWriter, SinkError, TableSchemas,
};
use crate::source::tfds::Build;
use crate::transform::pack::Pack;
use crate::transform::runtime::Provider;
use crate::transform::synth::{Prepared, StageTimes, Synth};

#[derive(Debug, Clone)]
pub struct BuildOptions {
    pub jobs: usize,
    /// `(worker, workers)`: build only this worker's share and do not finalize.
    pub worker: Option<(usize, usize)>,
    pub provider: Provider,
    /// How the plan was made, for the run's figures: wall seconds, and whether it was read
    /// from the plan cache instead of the records.
    pub planning: (f64, bool),
}

/// Which share of a multi-machine build this process runs: explicit flags win, then Slurm job
/// arrays (`SLURM_ARRAY_TASK_ID` / `_COUNT` / `_MIN` / `_MAX`), then Kubernetes Indexed Jobs
/// (`JOB_COMPLETION_INDEX`, with the count in `OXS_WORKERS`). `None` = the whole build.
pub fn worker_share(
    worker: Option<usize>,
    workers: Option<usize>,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<Option<(usize, usize)>> {
    let num = |k: &str| -> Result<Option<usize>> {
        env(k)
            .map(|v| {
                v.trim()
                    .parse::<usize>()
                    .map_err(|_| Error::Invalid(format!("{k}={v:?} is not a number")))
            })
            .transpose()
    };
    let share = match (worker, workers) {
        (Some(i), Some(n)) => Some((i, n)),
        (None, None) => {
            if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
                // With OXS_WORKERS set, the task id is the worker index: a single failed task
                // can be resubmitted (`--array=5`) and keep its share.
                if let Some(n) = num("OXS_WORKERS")? {
                    return check_share(Some((id, n)));
                }
                let count = num("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                    Error::Invalid(
                        "SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not".into(),
                    )
                })?;
                let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
                let max = num("SLURM_ARRAY_TASK_MAX")?.unwrap_or(min + count.saturating_sub(1));
                // Worker index = task id - min, which is only a dense 0..N-1 share for a dense array.
                if max + 1 - min != count {
                    return Err(Error::Invalid(format!(
                        "the Slurm array is not dense (ids {min}..={max}, {count} tasks); submit it as --array=0-{}",
                        count.saturating_sub(1)
                    )));
                }
                Some((id - min, count))
            } else if let Some(i) = num("JOB_COMPLETION_INDEX")? {
                let n = num("OXS_WORKERS")?.ok_or_else(|| Error::Invalid("JOB_COMPLETION_INDEX is set but OXS_WORKERS (the job's completions) is not".into()))?;
                Some((i, n))
            } else {
                None
            }
        }
        _ => return Err(Error::Invalid("--worker and --workers go together".into())),
    };
    check_share(share)
}

fn check_share(share: Option<(usize, usize)>) -> Result<Option<(usize, usize)>> {
    if let Some((i, n)) = share {
        if n == 0 || i >= n {
            return Err(Error::Invalid(format!(
                "worker {i} of {n} is not a valid share"
            )));
        }
    }
    Ok(share)
}

/// Per-stage wall time summed over workers, plus counts, for the report.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BuildTimes {
    pub read_decode_s: f64,
    pub frame_prep_s: f64,
    pub synth: StageTimesSum,
    pub write_s: f64,
    pub wall_s: f64,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct StageTimesSum {
    pub inputs_s: f64,
    pub model_s: f64,
    pub assemble_s: f64,
    pub align_s: f64,
    pub sync_s: f64,
}

impl StageTimesSum {
    fn add(&mut self, t: &StageTimes) {
        self.inputs_s += t.inputs_s;
        self.model_s += t.model_s;
        self.assemble_s += t.assemble_s;
        self.align_s += t.align_s;
        self.sync_s += t.sync_s;
    }
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct BuildOutcome {
    pub output: PathBuf,
    pub shards_built: usize,
    pub shards_kept: usize,
    pub episodes_written: u64,
    /// Episodes this run skipped.
    pub skipped: Vec<SkippedEntry>,
    /// Episodes an earlier run skipped in the shards this run kept: still missing from the
    /// dataset, so a rerun of a build with skips is not clean either.
    pub skipped_earlier: Vec<SkippedEntry>,
    /// Source records planning could not read (when this run finalized; a worker leaves
    /// them to finalize, which reports them once for the whole build).
    pub unreadable: Vec<String>,
    pub finalized: bool,
    /// Shards in this process's share, and in the whole plan: a worker of more workers than
    /// shards has none.
    pub share_shards: usize,
    pub plan_shards: usize,
    pub times: BuildTimes,
}

/// An amount of build work, counted three ways (as planned, so it sums to the plan's figures).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Work {
    pub episodes: u64,
    pub steps: u64,
    /// Audio samples at 16 kHz.
    pub samples: u64,
}

impl Work {
    pub fn of_units<'a>(units: impl IntoIterator<Item = &'a WorkUnit>) -> Work {
        units.into_iter().fold(Work::default(), |w, u| Work {
            episodes: w.episodes + 1,
            steps: w.steps + u.num_steps,
            samples: w.samples + u.num_samples,
        })
    }
}

/// Progress callbacks.
pub trait Progress: Sync {
    /// Once, before any `done`: this process's share of the plan, and the part of it that
    /// finished shards (kept on resume) already hold.
    fn begin(&self, _share: Work, _kept: Work) {}
    /// One episode is done, written or skipped.
    fn done(&self, _work: Work) {}
    /// Finished shards are about to be checked against their receipts (hashing every file).
    fn checking(&self, _shards: usize) {}
    /// One shard is checked, whatever the outcome.
    fn checked(&self) {}
}

impl Progress for () {}

/// Bumped whenever this code writes different bytes for the same plan and pack (frame
/// preprocessing, resampling, crossfades, the Parquet layout). It is part of the build
/// identity, so a newer binary never resumes a tree an older one started.
/// r2: the box filter at whole-number factors is the exact block mean.
/// r3: the sync check's columns in the episodes table and its results in shard receipts.
/// r4: crossfades adapt to the windows' correlation (equal-gain for alike windows).
/// r5: build.json and dataset.json name the execution provider and ONNX Runtime library.
/// r6: dataset.json lists each dataset's source records that could not be read.
pub const OUTPUT_REVISION: u32 = 6;

/// What a build of `plan` with `pack` on `provider` is; fails when the runtime is missing.
pub fn identity(plan: &Plan, pack: &Pack, provider: Provider) -> Result<BuildIdentity> {
    let (_, runtime_sha256) = crate::transform::runtime::library().map_err(Error::Invalid)?;
    Ok(BuildIdentity {
        provider: provider.name().to_string(),
        runtime_sha256: runtime_sha256.clone(),
        ..identity_of_plan(plan, pack)
    })
}

/// [`identity`] without the provider and runtime (left empty).
fn identity_of_plan(plan: &Plan, pack: &Pack) -> BuildIdentity {
    BuildIdentity {
        schema_version: parquet::SCHEMA_VERSION.to_string(),
        plan_hash: plan.hash(),
        manifest_sha256: plan.manifest_sha256.clone(),
        pack_id: pack.manifest.id.clone(),
        pack_version: pack.manifest.version.clone(),
        pack_sha256: pack.sha256.clone(),
        provider: String::new(),
        runtime_sha256: String::new(),
        shards: plan.shards.len(),
        generator: format!(
            "openx-sound {} r{OUTPUT_REVISION}",
            env!("CARGO_PKG_VERSION")
        ),
    }
}

/// Records in `plan`'s output folder that it holds this build (or checks that it does), as
/// a build does before any work: then the plan can be cached there.
pub fn claim(plan: &Plan, pack: &Pack, provider: Provider) -> Result<()> {
    claim_output(&plan.output, &identity(plan, pack, provider)?)
}

/// Checks or records what `out` is a build of.
fn claim_output(out: &Path, id: &BuildIdentity) -> Result<()> {
    std::fs::create_dir_all(out)
        .map_err(|e| Error::io(e, "cannot create the output directory", out))?;
    let path = out.join(dataset::BUILD_FILE);
    if path.exists() {
        let have: BuildIdentity = dataset::read_json(&path)?;
        if &have != id {
            return Err(Error::Invalid(format!(
                "{} already holds a different build ({}); refusing to mix them. \
                 Use a new output directory, or delete this one to rebuild.",
                out.display(),
                mismatch(&have, id)
            )));
        }
        return Ok(());
    }
    dataset::write_json(&path, id)
}

/// What differs between the build a tree holds and this one, for refusals.
fn mismatch(have: &BuildIdentity, id: &BuildIdentity) -> String {
    let what = if have.plan_hash != id.plan_hash {
        let shards = if have.shards == id.shards {
            String::new()
        } else {
            format!("; {} shards now, {} then", id.shards, have.shards)
        };
        if have.manifest_sha256 == id.manifest_sha256 {
            // Same manifest, other plan: what it selects changed on disk.
            format!("the source records the manifest selects changed since this tree was planned: a shard file added, removed or rewritten, or a record now unreadable{shards}")
        } else {
            format!("the manifest's plan (datasets, selection, seed or shard size) changed{shards}")
        }
    } else if have.generator != id.generator {
        let old = if have.generator.is_empty() {
            "an earlier openx-sound"
        } else {
            &have.generator
        };
        format!(
            "it was written by {old}, whose output differs from {}",
            id.generator
        )
    } else if (&have.pack_id, &have.pack_version, &have.pack_sha256)
        != (&id.pack_id, &id.pack_version, &id.pack_sha256)
    {
        "the model pack changed".to_string()
    } else if (&have.provider, &have.runtime_sha256) != (&id.provider, &id.runtime_sha256) {
        let runtime = |i: &BuildIdentity| {
            let sha = i.runtime_sha256.get(..12).unwrap_or(&i.runtime_sha256);
            format!("provider {:?}, runtime {sha}", i.provider)
        };
        format!(
            "it was built on another execution provider or ONNX Runtime ({} vs {}), whose floats differ; a plan job, its workers and reruns must all use the same --provider and library",
            runtime(have),
            runtime(id)
        )
    } else if have.manifest_sha256 != id.manifest_sha256 {
        "the manifest's text changed (its plan did not)".to_string()
    } else {
        format!(
            "its schema or shard count differs ({} with {} shards vs {} with {})",
            have.schema_version, have.shards, id.schema_version, id.shards
        )
    };
    // build.json is read from disk: a short or hand-edited hash must not panic here.
    let short = |h: &str| h.get(..12).unwrap_or(h).to_string();
    format!(
        "{what}: plan {} vs {}, pack {} vs {}",
        short(&have.plan_hash),
        short(&id.plan_hash),
        short(&have.pack_sha256),
        short(&id.pack_sha256)
    )
}

/// Removes partial files a killed run left behind (they are never finished output).
fn remove_partials(out: &Path, plan: &Plan, mine: &[&ShardPlan]) -> Result<()> {
    // Only this worker's shards: other workers sharing the tree may be writing theirs now.
    for s in mine {
        let name = &plan.datasets[s.dataset].name;
        let (steps, episodes) = parquet::shard_paths(name, s.index);
        let receipt = dataset::receipt_path(name, s.index);
        let dir = out.join("data").join(name);
        let Ok(files) = std::fs::read_dir(&dir) else {
            continue;
        };
        let ours: Vec<String> = [steps, episodes, receipt]
            .iter()
            .filter_map(|p| {
                Path::new(p)
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
            })
            .collect();
        for f in files.filter_map(|e| e.ok()) {
            let file_name = f.file_name().to_string_lossy().into_owned();
            if ours
                .iter()
                .any(|n| crate::sink::atomic::is_partial_of(&file_name, n))
            {
                std::fs::remove_file(f.path())
                    .map_err(|e| Error::io(e, "cannot remove a partial file", f.path()))?;
            }
        }
    }
    Ok(())
}

/// sha256 and size of a file, streaming.
pub fn hash_file(path: &Path) -> std::io::Result<(String, u64)> {
    use sha2::Digest as _;
    use std::io::Read as _;
    let mut f = std::fs::File::open(path)?;
    let mut h = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf)?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((hex::encode(h.finalize()), n))
}

fn file_matches(out: &Path, f: &FileSummary) -> bool {
    hash_file(&out.join(&f.path)).is_ok_and(|(sha, n)| sha == f.sha256 && n == f.bytes)
}

/// Only the size: for files this process hashed itself (while writing or on resume).
fn size_matches(out: &Path, f: &FileSummary) -> bool {
    std::fs::metadata(out.join(&f.path)).is_ok_and(|m| m.len() == f.bytes)
}

/// The receipt of a finished shard, if the shard is really finished.
fn finished(out: &Path, plan_hash: &str, name: &str, shard: &ShardPlan) -> Option<ShardReceipt> {
    finished_with(out, plan_hash, name, shard, file_matches)
}

fn finished_with(
    out: &Path,
    plan_hash: &str,
    name: &str,
    shard: &ShardPlan,
    check: fn(&Path, &FileSummary) -> bool,
) -> Option<ShardReceipt> {
    let r: ShardReceipt =
        dataset::read_json(&out.join(dataset::receipt_path(name, shard.index))).ok()?;
    (r.plan_hash == plan_hash
        && r.ordinal == shard.ordinal
        && check(out, &r.steps)
        && check(out, &r.episodes))
    .then_some(r)
}

/// `f` over `shards` on `jobs` threads, results in shard order: checking a finished shard
/// hashes its files, which dominates a resume or a finalize of a large tree.
fn each_shard<T: Send>(
    shards: &[&ShardPlan],
    jobs: usize,
    f: impl Fn(&ShardPlan) -> T + Sync,
) -> Vec<T> {
    use rayon::prelude::*;
    let pool = (jobs > 1 && shards.len() > 1)
        .then(|| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(jobs)
                .build()
                .ok()
        })
        .flatten();
    match pool {
        Some(pool) => pool.install(|| shards.par_iter().map(|s| f(s)).collect()),
        None => shards.iter().map(|s| f(s)).collect(),
    }
}

/// One task: one batch of consecutive units of one shard.
struct Task {
    units: std::ops::Range<usize>,
}

/// The shard the ordered writer is filling.
struct OpenShard {
    ordinal: usize,
    writer: ShardWriter,
    written: Vec<EpisodeEntry>,
    skipped: Vec<SkippedEntry>,
    audio: Vec<EpisodeAudio>,
}

/// A written-to-be episode: its encoded rows and the figures the receipt keeps.
struct Done {
    encoded: Encoded,
    samples: u64,
    stats: crate::model::AudioStats,
    sync: Option<crate::transform::synccheck::SyncCheck>,
}

/// Each unit of a task with its outcome; `Err` when the plan's units could not be read
/// (fatal: the plan cache changed under the build).
type TaskResult = std::result::Result<Vec<(WorkUnit, std::result::Result<Done, String>)>, String>;

struct Worker {
    synth: Synth,
    builds: Vec<Build>,
    /// One Parquet encoder per dataset: encoding runs here, in parallel, not in the writer.
    encoders: Vec<Encoder>,
    read_s: f64,
    prep_s: f64,
    encode_s: f64,
}

/// Builds this process's share of the plan's shards; finalizes unless it is one of several workers.
pub fn build(
    plan: &Plan,
    pack: Pack,
    opts: &BuildOptions,
    progress: &dyn Progress,
) -> Result<BuildOutcome> {
    let started = Instant::now();
    let out = plan.output.clone();
    let id = identity(plan, &pack, opts.provider)?;
    claim_output(&out, &id)?;
    let (me, of) = opts.worker.unwrap_or((0, 1));
    if of == 0 || me >= of {
        return Err(Error::Invalid(format!(
            "worker {me} of {of} is not a valid share"
        )));
    }
    let plan_hash = id.plan_hash.clone();
    let mine: Vec<&ShardPlan> = plan
        .shards
        .iter()
        .filter(|s| s.ordinal % of == me)
        .collect();
    remove_partials(&out, plan, &mine)?;
    let (mut kept_shards, mut todo) = (Vec::new(), Vec::new());
    let mut skipped_earlier = Vec::new();
    let receipt_of = |s: &ShardPlan| {
        out.join(dataset::receipt_path(
            &plan.datasets[s.dataset].name,
            s.index,
        ))
    };
    // Only shards with a receipt are checked (and counted): a fresh build has none.
    progress.checking(mine.iter().filter(|s| receipt_of(s).exists()).count());
    let checked = each_shard(&mine, opts.jobs, |s| {
        if !receipt_of(s).exists() {
            return None;
        }
        let kept = finished(&out, &plan_hash, &plan.datasets[s.dataset].name, s);
        progress.checked();
        kept.map(|r| r.skipped)
    });
    for (s, kept) in mine.iter().zip(checked) {
        match kept {
            Some(skipped) => {
                skipped_earlier.extend(skipped);
                kept_shards.push(*s);
            }
            None => todo.push(*s),
        }
    }
    let kept = kept_shards.len();
    let work_of = |shards: &[&ShardPlan]| {
        shards.iter().fold(Work::default(), |w, s| {
            let (steps, samples) = plan.shard_totals(s.ordinal);
            Work {
                episodes: w.episodes + s.units.len() as u64,
                steps: w.steps + steps,
                samples: w.samples + samples,
            }
        })
    };
    progress.begin(work_of(&mine), work_of(&kept_shards));
    let batch = pack.manifest.batch.size(opts.provider);
    let tasks: Vec<Task> = todo
        .iter()
        .flat_map(|s| {
            let (a, b) = (s.units.start, s.units.end);
            (a..b).step_by(batch).map(move |i| Task {
                units: i..(i + batch).min(b),
            })
        })
        .collect();
    // Every worker owns its sessions (ort's `run` needs `&mut`); all are created before any
    // work starts, so a missing runtime or a bad pack fails here, cleanly.
    let jobs = opts.jobs.max(1).min(tasks.len().max(1));
    let builds = || {
        plan.datasets
            .iter()
            .map(|d| Build::open(&d.dir))
            .collect::<Result<Vec<_>>>()
    };
    let schemas: Vec<TableSchemas> = plan
        .datasets
        .iter()
        .map(|d| {
            let b = Build::open(&d.dir)?;
            TableSchemas::new(&b.schema, &d.name, &d.version, d.control_hz)
                .map_err(|m| Error::schema(m, d.dir.join("features.json")))
        })
        .collect::<Result<_>>()?;
    let new_worker = || {
        Ok(Worker {
            synth: Synth::load(pack.clone(), opts.provider)?,
            builds: builds()?,
            encoders: schemas
                .iter()
                .map(|t| Encoder::new(t.clone()).map_err(sink_error))
                .collect::<Result<_>>()?,
            read_s: 0.0,
            prep_s: 0.0,
            encode_s: 0.0,
        })
    };
    // Opening sessions (graph optimization) takes tens of ms each: do it in parallel.
    let workers = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..jobs).map(|_| scope.spawn(new_worker)).collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(Error::Invalid("a worker failed to start".into())))
            })
            .collect::<Result<Vec<_>>>()
    })?;
    let shard_ends: std::collections::BTreeMap<usize, usize> =
        todo.iter().map(|s| (s.ordinal, s.units.end)).collect();
    let mut times = BuildTimes::default();
    let mut current: Option<OpenShard> = None;
    let mut written = 0u64;
    let mut skipped_all = Vec::new();
    let work = |w: &mut Worker, task: Task| -> TaskResult {
        let units = plan.units_in(task.units.clone())?;
        let mut eps = Vec::new();
        let mut prepared = Vec::new();
        let mut slots = Vec::new();
        for unit in &units {
            let d = &plan.datasets[unit.dataset];
            let t0 = CpuTimer::start();
            let ep = run::read_unit(&w.builds[unit.dataset], unit, !plan.records_hashed);
            w.read_s += t0.secs();
            let t1 = CpuTimer::start();
            let p = ep.and_then(|ep| {
                let p =
                    Prepared::from_episode(&ep, &d.camera, d.control_hz, unit.seed, &w.synth.pack)
                        .map_err(|e| format!("{}: {e}", ep.source))?;
                Ok((ep, p))
            });
            w.prep_s += t1.secs();
            match p {
                Ok((ep, p)) => {
                    slots.push(Ok(eps.len()));
                    eps.push(Some(ep));
                    prepared.push(p);
                }
                Err(e) => slots.push(Err(e)),
            }
        }
        let mut tracks: Vec<Option<std::result::Result<AudioTrack, String>>> = w
            .synth
            .generate(&prepared)
            .into_iter()
            .map(|r| Some(r.map_err(|e| e.to_string())))
            .collect();
        drop(prepared);
        Ok(slots
            .into_iter()
            .zip(units)
            .map(|(slot, unit)| {
                let r = slot.and_then(|i| {
                    let track = tracks[i]
                        .take()
                        .unwrap_or_else(|| Err("no result".into()))?;
                    let ep = eps[i].take().ok_or("no episode")?;
                    let d = &plan.datasets[unit.dataset];
                    let row = EpisodeRow {
                        episode_index: unit.episode_index as i64,
                        first_step_index: unit.first_step_index as i64,
                        dataset: &d.name,
                        dataset_version: &d.version,
                        control: d.control_hz,
                        camera: &d.camera,
                        pack_id: &pack.manifest.id,
                        pack_version: &pack.manifest.version,
                        pack_sha256: &pack.sha256,
                        seed: unit.seed,
                    };
                    let t0 = CpuTimer::start();
                    let (steps_file, _) = parquet::shard_paths(&d.name, unit.shard);
                    let encoded = w.encoders[unit.dataset]
                        .encode(&ep, &track, &row, &steps_file)
                        .map_err(|e| match e {
                            SinkError::Episode { message, .. } => message,
                            other => other.to_string(),
                        });
                    w.encode_s += t0.secs();
                    Ok(Done {
                        encoded: encoded?,
                        samples: track.samples.len() as u64,
                        stats: track.stats,
                        sync: track.sync,
                    })
                });
                (unit, r)
            })
            .collect())
    };
    let shard_of = |ordinal: usize| &plan.shards[ordinal];
    // Test hook: abort the process (no cleanup, like `kill -9`) after this many episodes
    // were handed to the writer, so tests can kill a build at exact points.
    // OXS_TEST_ABORT_WORKER limits it to one worker of a multi-worker build.
    let abort_worker: Option<usize> = std::env::var("OXS_TEST_ABORT_WORKER")
        .ok()
        .and_then(|v| v.parse().ok());
    let abort_after: Option<u64> = std::env::var("OXS_TEST_ABORT_AFTER")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|_| abort_worker.is_none_or(|w| w == me));
    let mut handed = 0u64;
    let sink = |_: usize, results: TaskResult| -> Result<()> {
        let t0 = CpuTimer::start();
        for (unit, r) in results.map_err(Error::Invalid)? {
            if abort_after == Some(handed) {
                std::process::abort();
            }
            handed += 1;
            let unit = &unit;
            let ui = unit.episode_index as usize;
            let d = &plan.datasets[unit.dataset];
            // Shards cover the units in order (the plan check).
            let ordinal = plan.shards.partition_point(|s| s.units.end <= ui);
            if current.as_ref().is_none_or(|c| c.ordinal != ordinal) {
                let sp = shard_of(ordinal);
                let w = ShardWriter::create(&out, &d.name, sp.index, schemas[unit.dataset].clone())
                    .map_err(sink_error)?;
                current = Some(OpenShard {
                    ordinal,
                    writer: w,
                    written: Vec::new(),
                    skipped: Vec::new(),
                    audio: Vec::new(),
                });
            }
            let Some(OpenShard {
                writer: w,
                written: ok,
                skipped: bad,
                audio,
                ..
            }) = current.as_mut()
            else {
                continue;
            };
            let skip = |reason: String| SkippedEntry {
                episode_index: unit.episode_index,
                dataset: d.name.clone(),
                identity: unit.identity.clone(),
                reason,
            };
            match r {
                Ok(done) => {
                    let row_group = w.rows().1;
                    let seconds = done.samples as f64 / crate::time::SAMPLE_RATE as f64;
                    match w.append(done.encoded) {
                        Ok(()) => {
                            audio.push(EpisodeAudio {
                                episode_index: unit.episode_index,
                                seconds,
                                peak: done.stats.peak,
                                rms_dbfs: done.stats.rms_dbfs,
                                clip_fraction: done.stats.clip_fraction,
                                silent_fraction: done.stats.silent_fraction,
                                sync: done.sync,
                            });
                            ok.push(EpisodeEntry {
                                episode_index: unit.episode_index,
                                dataset: d.name.clone(),
                                split: unit.split.clone(),
                                identity: unit.identity.clone(),
                                shard: ordinal,
                                row_group,
                                num_steps: unit.num_steps,
                                num_samples: unit.num_samples,
                                source_sha256: unit.source_sha256.clone(),
                            });
                        }
                        Err(SinkError::Episode { message, .. }) => bad.push(skip(message)),
                        Err(e) => return Err(sink_error(e)),
                    }
                }
                Err(reason) => bad.push(skip(reason)),
            }
            progress.done(Work::of_units([unit]));
            if shard_ends.get(&ordinal) == Some(&(ui + 1)) {
                if let Some(OpenShard {
                    ordinal,
                    writer: w,
                    written: ok,
                    skipped: bad,
                    audio,
                }) = current.take()
                {
                    let sp = shard_of(ordinal);
                    let (steps, episodes) = w.finish().map_err(sink_error)?;
                    written += ok.len() as u64;
                    skipped_all.extend(bad.iter().cloned());
                    let receipt = ShardReceipt {
                        plan_hash: plan_hash.clone(),
                        ordinal,
                        dataset: d.name.clone(),
                        index: sp.index,
                        steps,
                        episodes,
                        written: ok,
                        skipped: bad,
                        audio,
                    };
                    // The receipt goes last: its presence is what marks the shard finished.
                    dataset::write_json(
                        &out.join(dataset::receipt_path(&d.name, sp.index)),
                        &receipt,
                    )?;
                }
            }
        }
        times.write_s += t0.secs();
        Ok(())
    };
    // Two tasks per worker and two more: a worker that finished while the head of the line
    // (an episode of two windows, say) is still running keeps working instead of waiting for
    // it. With jobs + 1, the two cores were busy 1.87 of 2 at --jobs 2, with this 1.94, at
    // the same peak RSS (waiting results are encoded episodes, ~1 MB each here).
    let window = 2 * jobs + 2;
    let done = run::ordered(tasks, workers, window, work, sink)?;
    let (mut run_steps, mut run_audio) = (0u64, 0f64);
    for s in &todo {
        if let Ok(r) = dataset::read_json::<ShardReceipt>(&out.join(dataset::receipt_path(
            &plan.datasets[s.dataset].name,
            s.index,
        ))) {
            run_steps += r.written.iter().map(|e| e.num_steps).sum::<u64>();
            run_audio += r.audio.iter().map(|a| a.seconds).sum::<f64>();
        }
    }
    for w in &done {
        times.read_decode_s += w.read_s;
        times.frame_prep_s += w.prep_s;
        times.write_s += w.encode_s;
        times.synth.add(&w.synth.times);
    }
    times.wall_s = started.elapsed().as_secs_f64();
    let built = todo.len();
    let runtime = crate::transform::runtime::environment(opts.provider)
        .map(|(_, r)| r.clone())
        .ok();
    let cpu = crate::report::process_cpu_s();
    let figures = crate::report::RunFigures {
        worker: me,
        workers: of,
        jobs,
        episodes: written,
        steps: run_steps,
        audio_seconds: run_audio,
        wall_s: times.wall_s,
        read_decode_s: times.read_decode_s,
        frame_prep_s: times.frame_prep_s,
        inputs_s: times.synth.inputs_s,
        model_s: times.synth.model_s,
        assemble_s: times.synth.assemble_s,
        align_s: times.synth.align_s,
        sync_check_s: times.synth.sync_s,
        write_s: times.write_s,
        user_s: cpu.0,
        sys_s: cpu.1,
        planning_s: opts.planning.0,
        plan_from_cache: opts.planning.1,
        peak_rss_mb: crate::report::peak_rss_mb(),
        provider: format!("{:?}", opts.provider).to_lowercase(),
        runtime_library: runtime
            .as_ref()
            .map(|r| r.library.display().to_string())
            .unwrap_or_default(),
        runtime_sha256: runtime.map(|r| r.library_sha256).unwrap_or_default(),
    };
    if built > 0 {
        let path = out.join(crate::report::run_figures_path(me));
        std::fs::create_dir_all(out.join("reports"))
            .map_err(|e| Error::io(e, "cannot create the reports folder", &out))?;
        dataset::write_json(&path, &figures)?;
    }
    let finalized = opts.worker.is_none_or(|(_, n)| n == 1);
    let mut unreadable = Vec::new();
    if finalized {
        // Every shard was hashed by this process, kept ones on resume and new ones while
        // written: reading them all again would be a serial pass over the whole output.
        unreadable = finalize_verified(plan, &pack, true, opts.jobs, &())?.unreadable;
        crate::report::write(&out)?;
    }
    Ok(BuildOutcome {
        unreadable,
        share_shards: mine.len(),
        plan_shards: plan.shards.len(),
        output: out,
        shards_built: built,
        shards_kept: kept,
        episodes_written: written,
        skipped: skipped_all,
        skipped_earlier,
        finalized,
        times,
    })
}

fn sink_error(e: SinkError) -> Error {
    match e {
        SinkError::Io {
            message,
            source,
            path,
        } => Error::Io {
            message,
            source,
            path,
        },
        other => Error::Invalid(other.to_string()),
    }
}

/// Verifies every shard's receipt and files, then writes dataset.json (atomically, last).
/// Shards are checked on `jobs` threads.
pub fn finalize(
    plan: &Plan,
    pack: &Pack,
    jobs: usize,
    progress: &dyn Progress,
) -> Result<Finalized> {
    progress.checking(plan.shards.len());
    finalize_verified(plan, pack, false, jobs, progress)
}

/// The worker count N that every worker run report in `out` names, if they agree on one.
fn workers_of(out: &Path) -> Option<usize> {
    let mut n = None;
    for e in std::fs::read_dir(out.join("reports")).ok()?.flatten() {
        let Ok(r) = dataset::read_json::<crate::report::RunFigures>(&e.path()) else {
            continue;
        };
        if r.workers > 1 {
            if n.is_some_and(|k| k != r.workers) {
                return None;
            }
            n = Some(r.workers);
        }
    }
    n
}

/// `hashed`: this process has hashed every shard file already, so only sizes are checked.
fn finalize_verified(
    plan: &Plan,
    pack: &Pack,
    hashed: bool,
    jobs: usize,
    progress: &dyn Progress,
) -> Result<Finalized> {
    let out = &plan.output;
    let have: BuildIdentity = dataset::read_json(&out.join(dataset::BUILD_FILE))?;
    // Finalizing runs no model: the provider and runtime are the ones the workers claimed
    // the tree with (each worker checked its own against them).
    let id = BuildIdentity {
        provider: have.provider.clone(),
        runtime_sha256: have.runtime_sha256.clone(),
        ..identity_of_plan(plan, pack)
    };
    if have != id {
        return Err(Error::Invalid(format!(
            "{} holds a different build ({}); cannot finalize this one",
            out.display(),
            mismatch(&have, &id)
        )));
    }
    let mut shards = Vec::new();
    let mut skipped = Vec::new();
    let mut missing = Vec::new();
    // Per dataset: episodes, steps and samples written.
    let mut totals: std::collections::HashMap<String, (u64, u64, u64)> = Default::default();
    let all: Vec<&ShardPlan> = plan.shards.iter().collect();
    let check = if hashed { size_matches } else { file_matches };
    // Only each shard's totals are kept: dataset.json's episode index is copied from the
    // receipts one shard at a time as it is written, so finalizing holds one receipt, not
    // an entry per episode.
    let facts = each_shard(&all, jobs, |s| {
        let name = &plan.datasets[s.dataset].name;
        let r = finished_with(out, &id.plan_hash, name, s, check);
        progress.checked();
        r.map(|r| {
            let sum = |f: fn(&EpisodeEntry) -> u64| r.written.iter().map(f).sum::<u64>();
            let written = (
                r.written.len() as u64,
                sum(|e| e.num_steps),
                sum(|e| e.num_samples),
            );
            let entry = ShardEntry {
                dataset: r.dataset,
                index: r.index,
                steps: r.steps,
                episodes: r.episodes,
            };
            (entry, written, r.skipped)
        })
    });
    for (s, f) in all.iter().zip(facts) {
        let name = &plan.datasets[s.dataset].name;
        match f {
            Some((entry, (n, steps, samples), bad)) => {
                let t = totals.entry(entry.dataset.clone()).or_default();
                *t = (t.0 + n, t.1 + steps, t.2 + samples);
                shards.push((entry, n));
                skipped.extend(bad);
            }
            None => missing.push((name, s)),
        }
    }
    if !missing.is_empty() {
        // A shard belongs to worker `ordinal % N`; N is what the workers' run reports say.
        let workers = workers_of(out);
        // At scale a whole worker's share can be missing (a thousand shards): name the
        // workers to rerun, and the first shards, not every one.
        const NAMED: usize = 20;
        let mut named: Vec<String> = missing
            .iter()
            .take(NAMED)
            .map(|(name, s)| match workers {
                Some(n) => format!("{name} shard {} (worker {} of {n})", s.index, s.ordinal % n),
                None => format!("{name} shard {} (plan shard {})", s.index, s.ordinal),
            })
            .collect();
        if missing.len() > NAMED {
            named.push(format!("and {} more", missing.len() - NAMED));
        }
        let rerun = match workers {
            Some(n) => {
                let mut owners: Vec<usize> = missing.iter().map(|(_, s)| s.ordinal % n).collect();
                owners.sort_unstable();
                owners.dedup();
                let list: Vec<String> = owners.iter().map(|w| w.to_string()).collect();
                format!(
                    "rerun the build, or worker{} {} of {n}",
                    if owners.len() == 1 { "" } else { "s" },
                    list.join(", ")
                )
            }
            None => "rerun the build, or the worker that owns them: plan shard K is worker K mod N's of N".to_string(),
        };
        return Err(Error::Invalid(format!(
            "cannot finalize: {} of {} shards are not finished ({rerun}): {}",
            missing.len(),
            plan.shards.len(),
            named.join(", ")
        )));
    }
    let datasets: Vec<DatasetEntry> = plan
        .datasets
        .iter()
        .map(|d| {
            let (written, steps, samples) = totals.get(&d.name).copied().unwrap_or_default();
            DatasetEntry {
                name: d.name.clone(),
                version: d.version.clone(),
                control_hz: d.control_hz.to_string(),
                camera: d.camera.clone(),
                splits: d.splits.clone(),
                planned: plan
                    .shards
                    .iter()
                    .filter(|s| plan.datasets[s.dataset].name == d.name)
                    .map(|s| s.units.len() as u64)
                    .sum(),
                written,
                skipped: skipped.iter().filter(|s| s.dataset == d.name).count() as u64,
                unreadable: d.skipped.clone(),
                steps,
                audio_seconds: samples as f64 / crate::time::SAMPLE_RATE as f64,
            }
        })
        .collect();
    let episodes = shards.iter().map(|(_, n)| n).sum();
    let entries: Vec<ShardEntry> = shards.iter().map(|(e, _)| e.clone()).collect();
    let plan_hash = id.plan_hash.clone();
    let m = dataset::DatasetDoc {
        schema_version: parquet::SCHEMA_VERSION.to_string(),
        tool: format!("openx-sound {}", env!("CARGO_PKG_VERSION")),
        build: id,
        sample_rate: crate::time::SAMPLE_RATE,
        datasets,
        shards: entries,
        episodes: FromReceipts {
            out,
            plan_hash,
            shards,
        },
        skipped,
    };
    dataset::write_json(&out.join(dataset::DATASET_FILE), &m)?;
    Ok(Finalized {
        shards: m.shards.len(),
        episodes,
        skipped: m.skipped,
        unreadable: m.datasets.into_iter().flat_map(|d| d.unreadable).collect(),
        build: m.build,
    })
}

/// What `finalize` wrote, in counts (dataset.json holds the rest).
#[derive(Debug)]
pub struct Finalized {
    pub build: BuildIdentity,
    pub shards: usize,
    pub episodes: u64,
    pub skipped: Vec<SkippedEntry>,
    /// Source records planning could not read, every dataset's (as in dataset.json).
    pub unreadable: Vec<String>,
}

/// dataset.json's episode index as finalize writes it: each shard's written episodes, read
/// from its receipt one shard at a time.
struct FromReceipts<'a> {
    out: &'a Path,
    plan_hash: String,
    /// Each shard, with the episodes its receipt held when it was checked.
    shards: Vec<(ShardEntry, u64)>,
}

impl dataset::EpisodeIndex for FromReceipts<'_> {}

impl serde::Serialize for FromReceipts<'_> {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::{Error as _, SerializeSeq as _};
        let mut seq = ser.serialize_seq(None)?;
        for (s, n) in &self.shards {
            let path = self.out.join(dataset::receipt_path(&s.dataset, s.index));
            let r: ShardReceipt = dataset::read_json(&path).map_err(S::Error::custom)?;
            // The receipt was checked a moment ago; one rewritten since is not this build's.
            if r.plan_hash != self.plan_hash
                || r.written.len() as u64 != *n
                || (&r.steps, &r.episodes) != (&s.steps, &s.episodes)
            {
                return Err(S::Error::custom(format!(
                    "{} changed while the build was finalized",
                    path.display()
                )));
            }
            for e in &r.written {
                seq.serialize_element(e)?;
            }
        }
        seq.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            pairs
                .iter()
                .find(|(a, _)| *a == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn worker_share_from_flags_slurm_and_kubernetes() {
        assert_eq!(
            worker_share(Some(1), Some(3), &env(&[])).unwrap(),
            Some((1, 3))
        );
        assert_eq!(worker_share(None, None, &env(&[])).unwrap(), None);
        let slurm = [
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "2"),
        ];
        assert_eq!(
            worker_share(None, None, &env(&slurm)).unwrap(),
            Some((2, 3))
        );
        let offset = [
            ("SLURM_ARRAY_TASK_ID", "11"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_MAX", "12"),
        ];
        assert_eq!(
            worker_share(None, None, &env(&offset)).unwrap(),
            Some((1, 3))
        );
        let sparse = [
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "3"),
            ("SLURM_ARRAY_TASK_MAX", "10"),
        ];
        assert!(worker_share(None, None, &env(&sparse))
            .unwrap_err()
            .to_string()
            .contains("not dense"));
        let rerun = [
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "1"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "1"),
            ("OXS_WORKERS", "3"),
        ];
        assert_eq!(
            worker_share(None, None, &env(&rerun)).unwrap(),
            Some((1, 3))
        );
        let k8s = [("JOB_COMPLETION_INDEX", "4"), ("OXS_WORKERS", "5")];
        assert_eq!(worker_share(None, None, &env(&k8s)).unwrap(), Some((4, 5)));
        assert!(worker_share(None, None, &env(&[("JOB_COMPLETION_INDEX", "4")])).is_err());
        assert!(worker_share(Some(3), Some(3), &env(&[])).is_err());
        assert!(worker_share(Some(1), None, &env(&[])).is_err());
    }

    /// finalize checks each receipt, then copies its episodes into dataset.json in a second
    /// pass: a receipt rewritten in between (another build on the same tree) must stop the
    /// write, not put foreign episodes in the index, and leave no dataset.json behind.
    #[test]
    fn receipt_rewritten_between_check_and_write_stops_dataset_json() {
        let dir = tempfile::tempdir().unwrap();
        let file = |path: &str| FileSummary {
            path: path.into(),
            sha256: "ab".repeat(32),
            bytes: 10,
            rows: 1,
            row_groups: 1,
        };
        let episode = |i: u64| EpisodeEntry {
            episode_index: i,
            dataset: "ds".into(),
            split: "train".into(),
            identity: format!("train/{i}"),
            shard: 0,
            row_group: i,
            num_steps: 3,
            num_samples: 4800,
            source_sha256: "cd".repeat(32),
        };
        let receipt = ShardReceipt {
            plan_hash: "p1".into(),
            ordinal: 0,
            dataset: "ds".into(),
            index: 0,
            steps: file("data/ds/steps-00000.parquet"),
            episodes: file("data/ds/episodes-00000.parquet"),
            written: vec![episode(0), episode(1)],
            skipped: vec![],
            audio: vec![],
        };
        let path = dir.path().join(dataset::receipt_path("ds", 0));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let checked = ShardEntry {
            dataset: "ds".into(),
            index: 0,
            steps: receipt.steps.clone(),
            episodes: receipt.episodes.clone(),
        };
        let index = || FromReceipts {
            out: dir.path(),
            plan_hash: "p1".into(),
            shards: vec![(checked.clone(), 2)],
        };
        dataset::write_json(&path, &receipt).unwrap();
        let got: Vec<EpisodeEntry> =
            serde_json::from_slice(&serde_json::to_vec(&index()).unwrap()).unwrap();
        assert_eq!(got, receipt.written);

        // Another plan's receipt, fewer episodes, other files: each stops the write.
        let target = dir.path().join(dataset::DATASET_FILE);
        let rewritten = [
            ShardReceipt {
                plan_hash: "p2".into(),
                ..receipt.clone()
            },
            ShardReceipt {
                written: vec![episode(0)],
                ..receipt.clone()
            },
            ShardReceipt {
                steps: file("data/ds/steps-00001.parquet"),
                ..receipt.clone()
            },
        ];
        for r in rewritten {
            dataset::write_json(&path, &r).unwrap();
            let err = dataset::write_json(&target, &index())
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("changed while the build was finalized")
                    && err.contains("shard-00000.json"),
                "{err}"
            );
            assert!(!target.exists(), "a partial dataset.json is visible");
        }
    }
}
