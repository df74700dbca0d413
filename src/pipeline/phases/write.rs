//! The run phase: the shards to build become tasks of one batch each, workers (each with
//! its own model sessions) turn them into encoded episodes, and one ordered writer appends
//! them to shards and seals each shard with its receipt.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::measure::CpuTimer;
use crate::model::{AudioStats, AudioTrack};
use crate::pipeline::plan::{Plan, ShardPlan, WorkUnit};
use crate::pipeline::{run, units};
use crate::sink::dataset::{self, EpisodeAudio, EpisodeEntry, ShardReceipt, SkippedEntry};
use crate::sink::parquet::{
    self, Encoded, Encoder, EpisodeRow, ShardWriter, SinkError, TableSchemas,
};
use crate::source::tfds::Build;
use crate::transform::pack::Pack;
use crate::transform::synccheck::SyncCheck;
use crate::transform::synth::{Prepared, Synth};

use super::events::{Progress, Work};
use super::{BuildOptions, BuildTimes};

/// What the run phase did.
pub(super) struct Ran {
    /// Episodes written to the shards built now.
    pub written: u64,
    /// Episodes skipped in them, with the reason.
    pub skipped: Vec<SkippedEntry>,
    pub times: BuildTimes,
    /// Workers used: at most one per task.
    pub jobs: usize,
    /// Model work per dataset, for the report's padding ratio.
    pub model: Vec<crate::report::ModelWork>,
}

/// One task: one batch of consecutive units of one shard.
struct Task {
    units: std::ops::Range<usize>,
}

/// A written-to-be episode: its encoded rows and the figures the receipt keeps.
struct Done {
    encoded: Encoded,
    samples: u64,
    /// Model windows generated for the episode.
    windows: u64,
    /// Their model samples in all (the model's own rate).
    model_samples: u64,
    stats: AudioStats,
    sync: Option<SyncCheck>,
    probe: Option<crate::transform::synccheck::Probe>,
    /// sha256 of the source record, as read now (a skimming plan did not know it).
    source_sha256: String,
    /// Frames cut short, as read now (the same count a full plan made).
    damaged_frames: u64,
    /// Every camera frame is blank ([`Prepared::blank`]).
    blank_camera: bool,
    /// A text-conditioned pack got the empty text: the episode has no instruction.
    empty_text: bool,
}

/// Each unit of a task with its outcome; `Err` when the plan's units could not be read
/// (fatal: the plan cache changed under the build).
type TaskResult = std::result::Result<Vec<(WorkUnit, std::result::Result<Done, String>)>, String>;

/// One worker's state: it owns its sessions (ort's `run` needs `&mut`), readers and encoders.
struct Worker {
    synth: Model,
    builds: Vec<Build>,
    /// One Parquet encoder per dataset: encoding runs here, in parallel, not in the writer.
    encoders: Vec<Encoder>,
    read_s: f64,
    prep_s: f64,
    encode_s: f64,
}

/// A worker's model: its own sessions, or the one synthesizer every worker of the process
/// shares (a pack too large to hold once per worker; its runs use every core, one at a time).
enum Model {
    Own(Box<Synth>),
    Shared(std::sync::Arc<std::sync::Mutex<Synth>>),
}

impl Model {
    fn generate(
        &mut self,
        episodes: &[Prepared],
    ) -> Vec<std::result::Result<AudioTrack, crate::transform::synth::SynthError>> {
        match self {
            Model::Own(s) => s.generate(episodes),
            // A panic in another worker's run leaves the sessions as they were.
            Model::Shared(s) => s
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .generate(episodes),
        }
    }
}

/// Batches' worth of episodes per task when the pack batches: windows are grouped by length
/// within a task, so more batches per task fill more runs, at the cost of that many more
/// prepared episodes in flight per worker.
const LENGTH_BUCKET_BATCHES: usize = 4;

/// Builds every shard of `todo` from scratch: the tasks are a pure function of the plan and
/// pack, so output bytes do not depend on `--jobs`.
pub(super) fn run_shards(
    plan: &Plan,
    pack: &Pack,
    opts: &BuildOptions,
    todo: &[&ShardPlan],
    plan_hash: &str,
    me: usize,
    progress: &dyn Progress,
) -> Result<Ran> {
    // A task holds the episodes whose windows may share model runs. With batches, it holds
    // several batches' worth, so windows of one length from different episodes can fill a
    // run (synth sorts a task's windows by length): the wait for a full batch is bounded by
    // the task, and the task list stays a pure function of plan and pack.
    let batch = pack.manifest.batch.size(opts.provider);
    let per_task = if batch > 1 {
        batch * LENGTH_BUCKET_BATCHES
    } else {
        1
    };
    let tasks: Vec<Task> = todo
        .iter()
        .flat_map(|s| {
            let (a, b) = (s.units.start, s.units.end);
            (a..b).step_by(per_task).map(move |i| Task {
                units: i..(i + per_task).min(b),
            })
        })
        .collect();
    let jobs = opts.jobs.max(1).min(tasks.len().max(1));
    let schemas = table_schemas(plan)?;
    // All workers are created before any work starts, so a missing runtime or a bad pack
    // fails here, cleanly.
    // Workers take devices round-robin; which worker gets which does not change any bytes.
    let next = std::sync::atomic::AtomicUsize::new(0);
    // Weights once per process when they are large: one synthesizer, `jobs` threads a run.
    let shared = match crate::pipeline::resources::shared(pack) {
        true => Some(std::sync::Arc::new(std::sync::Mutex::new(
            Synth::load_with(
                pack.clone(),
                opts.provider,
                opts.devices.first().copied(),
                jobs,
            )?,
        ))),
        false => None,
    };
    let workers = run::start_each(jobs, || {
        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let device = (!opts.devices.is_empty()).then(|| opts.devices[k % opts.devices.len()]);
        new_worker(plan, pack, opts, device, &schemas, shared.clone())
    })?;
    let mut writer = OrderedWriter {
        plan,
        out: &plan.output,
        plan_hash,
        schemas: &schemas,
        shard_ends: todo.iter().map(|s| (s.ordinal, s.units.end)).collect(),
        current: None,
        written: 0,
        skipped: Vec::new(),
        handed: 0,
        abort_after: test_abort_after(me),
        progress,
        write_s: 0.0,
        model: BTreeMap::new(),
        model_rate: f64::from(pack.manifest.audio.sample_rate.max(1)),
    };
    // Two tasks per worker and two more: a worker that finished while the head of the line
    // (an episode of two windows, say) is still running keeps working instead of waiting for
    // it. With jobs + 1, the two cores were busy 1.87 of 2 at --jobs 2, with this 1.94, at
    // the same peak RSS (waiting results are encoded episodes, ~1 MB each here).
    let window = 2 * jobs + 2;
    let done = run::ordered(
        tasks,
        workers,
        window,
        |w, task| work(plan, pack, w, task),
        |_, results| writer.accept(results),
    )?;
    let mut times = BuildTimes {
        write_s: writer.write_s,
        ..BuildTimes::default()
    };
    for w in &done {
        times.read_decode_s += w.read_s;
        times.frame_prep_s += w.prep_s;
        times.write_s += w.encode_s;
        if let Model::Own(s) = &w.synth {
            times.synth.add(&s.times);
        }
    }
    if let Some(s) = &shared {
        times
            .synth
            .add(&s.lock().unwrap_or_else(|e| e.into_inner()).times);
    }
    Ok(Ran {
        written: writer.written,
        skipped: writer.skipped,
        model: writer.model.into_values().map(|(w, _)| w).collect(),
        times,
        jobs,
    })
}

/// Each dataset's table schemas, from its features.json.
fn table_schemas(plan: &Plan) -> Result<Vec<TableSchemas>> {
    plan.datasets
        .iter()
        .map(|d| {
            let b = Build::open(&d.dir)?;
            TableSchemas::new(&b.schema, &d.name, &d.version, d.control_hz)
                .map_err(|m| Error::schema(m, d.dir.join("features.json")))
        })
        .collect()
}

fn new_worker(
    plan: &Plan,
    pack: &Pack,
    opts: &BuildOptions,
    device: Option<u32>,
    schemas: &[TableSchemas],
    shared: Option<std::sync::Arc<std::sync::Mutex<Synth>>>,
) -> Result<Worker> {
    Ok(Worker {
        synth: match shared {
            Some(s) => Model::Shared(s),
            None => Model::Own(Box::new(Synth::load_on(
                pack.clone(),
                opts.provider,
                device,
            )?)),
        },
        builds: plan
            .datasets
            .iter()
            .map(|d| Build::open(&d.dir))
            .collect::<Result<Vec<_>>>()?,
        encoders: schemas
            .iter()
            .map(|t| Encoder::new(t.clone()).map_err(sink_error))
            .collect::<Result<_>>()?,
        read_s: 0.0,
        prep_s: 0.0,
        encode_s: 0.0,
    })
}

/// Test hook: abort the process (no cleanup, like `kill -9`) after this many episodes were
/// handed to the writer, so tests can kill a build at exact points. OXS_TEST_ABORT_WORKER
/// limits it to one worker of a multi-worker build.
fn test_abort_after(me: usize) -> Option<u64> {
    let abort_worker: Option<usize> = std::env::var("OXS_TEST_ABORT_WORKER")
        .ok()
        .and_then(|v| v.parse().ok());
    std::env::var("OXS_TEST_ABORT_AFTER")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|_| abort_worker.is_none_or(|w| w == me))
}

/// One task on one worker: read and prepare each unit, run the model over the batch, and
/// encode each episode's rows.
fn work(plan: &Plan, pack: &Pack, w: &mut Worker, task: Task) -> TaskResult {
    let units = plan.units_in(task.units.clone())?;
    let mut eps = Vec::new();
    let mut prepared = Vec::new();
    let mut slots = Vec::new();
    for unit in &units {
        let d = &plan.datasets[unit.dataset];
        let t0 = CpuTimer::start();
        let ep = units::read_unit(&w.builds[unit.dataset], unit, !plan.records_hashed);
        w.read_s += t0.secs();
        let t1 = CpuTimer::start();
        let p = ep.and_then(|ep| {
            let p = Prepared::from_episode(&ep, &d.camera, d.control_hz, unit.seed, pack)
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
    let blank: Vec<bool> = prepared.iter().map(|p| p.blank).collect();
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
                let mut done = encode(plan, pack, w, &unit, &ep, track)?;
                done.blank_camera = blank[i];
                Ok(done)
            });
            (unit, r)
        })
        .collect())
}

/// One episode's rows, encoded on the worker.
fn encode(
    plan: &Plan,
    pack: &Pack,
    w: &mut Worker,
    unit: &WorkUnit,
    ep: &crate::model::Episode,
    track: AudioTrack,
) -> std::result::Result<Done, String> {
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
        skill: &unit.skill,
    };
    let t0 = CpuTimer::start();
    let (steps_file, _) = parquet::shard_paths(&d.name, unit.shard);
    let (samples, stats) = (track.samples.len() as u64, track.stats.clone());
    let (sync, probe) = (track.sync, track.probe);
    let windows = track.windows.len() as u64;
    let model_samples: u64 = track.windows.iter().map(|w| w.samples).sum();
    let encoded = w.encoders[unit.dataset]
        .encode(ep, track, &row, &steps_file)
        .map_err(|e| match e {
            SinkError::Episode { message, .. } => message,
            other => other.to_string(),
        });
    w.encode_s += t0.secs();
    Ok(Done {
        encoded: encoded?,
        samples,
        windows,
        model_samples,
        stats,
        sync,
        probe,
        source_sha256: ep.sha256_hex(),
        damaged_frames: ep.damaged_frames(),
        blank_camera: false,
        empty_text: pack.manifest.text.is_some()
            && ep.instruction().is_none_or(|t| t.trim().is_empty()),
    })
}

/// The shard the ordered writer is filling.
struct OpenShard {
    ordinal: usize,
    writer: ShardWriter,
    written: Vec<EpisodeEntry>,
    skipped: Vec<SkippedEntry>,
    audio: Vec<EpisodeAudio>,
}

/// Takes task results strictly in plan order: one shard open at a time, each sealed by its
/// receipt once its last unit is in.
struct OrderedWriter<'a> {
    plan: &'a Plan,
    out: &'a PathBuf,
    plan_hash: &'a str,
    schemas: &'a [TableSchemas],
    /// Ordinal of each shard to build → the end of its units.
    shard_ends: BTreeMap<usize, usize>,
    current: Option<OpenShard>,
    written: u64,
    skipped: Vec<SkippedEntry>,
    /// Episodes handed to the writer so far (for the abort test hook).
    handed: u64,
    abort_after: Option<u64>,
    progress: &'a dyn Progress,
    write_s: f64,
    /// Model work per dataset name.
    /// Model work per dataset, and its model samples (summed exactly, then turned into
    /// seconds, so the figures do not drift with the episode count).
    model: BTreeMap<String, (crate::report::ModelWork, u64)>,
    /// Seconds of model audio in one window.
    /// The pack's output rate, turning model samples into model-seconds.
    model_rate: f64,
}

impl OrderedWriter<'_> {
    fn accept(&mut self, results: TaskResult) -> Result<()> {
        let t0 = CpuTimer::start();
        for (unit, r) in results.map_err(Error::Invalid)? {
            if self.abort_after == Some(self.handed) {
                std::process::abort();
            }
            self.handed += 1;
            let ui = unit.episode_index as usize;
            // Shards cover the units in order (the plan check).
            let ordinal = self.plan.shards.partition_point(|s| s.units.end <= ui);
            self.append(ordinal, &unit, r)?;
            self.progress.done(Work::of_units([&unit]));
            if self.shard_ends.get(&ordinal) == Some(&(ui + 1)) {
                if let Some(open) = self.current.take() {
                    self.seal(open)?;
                }
            }
        }
        self.write_s += t0.secs();
        Ok(())
    }

    /// Appends one episode (or records its skip) to the shard `ordinal`, opening it first.
    fn append(
        &mut self,
        ordinal: usize,
        unit: &WorkUnit,
        r: std::result::Result<Done, String>,
    ) -> Result<()> {
        let d = &self.plan.datasets[unit.dataset];
        if self.current.as_ref().is_none_or(|c| c.ordinal != ordinal) {
            let sp = &self.plan.shards[ordinal];
            let w = ShardWriter::create(
                self.out,
                &d.name,
                sp.index,
                self.schemas[unit.dataset].clone(),
            )
            .map_err(sink_error)?;
            self.current = Some(OpenShard {
                ordinal,
                writer: w,
                written: Vec::new(),
                skipped: Vec::new(),
                audio: Vec::new(),
            });
        }
        let Some(open) = self.current.as_mut() else {
            return Ok(());
        };
        let skip = |reason: String| SkippedEntry {
            episode_index: unit.episode_index,
            dataset: d.name.clone(),
            identity: unit.identity.clone(),
            reason,
        };
        let done = match r {
            Ok(done) => done,
            Err(reason) => {
                open.skipped.push(skip(reason));
                return Ok(());
            }
        };
        let row_group = open.writer.rows().1;
        let seconds = done.samples as f64 / crate::time::SAMPLE_RATE as f64;
        let rate = self.model_rate;
        let (work, model_samples) = self.model.entry(d.name.clone()).or_insert_with(|| {
            let w = crate::report::ModelWork {
                dataset: d.name.clone(),
                ..Default::default()
            };
            (w, 0)
        });
        *model_samples += done.model_samples;
        work.episodes += 1;
        work.windows += done.windows;
        work.model_seconds = *model_samples as f64 / rate;
        work.audio_seconds += seconds;
        match open.writer.append(done.encoded) {
            Ok(()) => {
                open.audio.push(EpisodeAudio {
                    episode_index: unit.episode_index,
                    seconds,
                    peak: done.stats.peak,
                    rms_dbfs: done.stats.rms_dbfs,
                    clip_fraction: done.stats.clip_fraction,
                    silent_fraction: done.stats.silent_fraction,
                    sync: done.sync,
                    probe: done.probe,
                });
                open.written.push(EpisodeEntry {
                    episode_index: unit.episode_index,
                    dataset: d.name.clone(),
                    split: unit.split.clone(),
                    identity: unit.identity.clone(),
                    shard: ordinal,
                    row_group,
                    num_steps: unit.num_steps,
                    num_samples: unit.num_samples,
                    source_sha256: done.source_sha256.clone(),
                    skill: unit.skill.clone(),
                    damaged_frames: done.damaged_frames,
                    blank_camera: done.blank_camera,
                    empty_text: done.empty_text,
                });
            }
            Err(SinkError::Episode { message, .. }) => open.skipped.push(skip(message)),
            Err(e) => return Err(sink_error(e)),
        }
        Ok(())
    }

    /// Finishes a shard's files, then writes its receipt.
    fn seal(&mut self, open: OpenShard) -> Result<()> {
        let sp = &self.plan.shards[open.ordinal];
        let name = &self.plan.datasets[sp.dataset].name;
        let (steps, episodes) = open.writer.finish().map_err(sink_error)?;
        self.written += open.written.len() as u64;
        self.skipped.extend(open.skipped.iter().cloned());
        let receipt = ShardReceipt {
            plan_hash: self.plan_hash.to_string(),
            ordinal: open.ordinal,
            dataset: name.clone(),
            index: sp.index,
            steps,
            episodes,
            written: open.written,
            skipped: open.skipped,
            audio: open.audio,
        };
        // The receipt goes last: its presence is what marks the shard finished.
        dataset::write_json(
            &self.out.join(dataset::receipt_path(name, sp.index)),
            &receipt,
        )
    }
}

/// Steps written and seconds of audio in the shards just built, from their receipts.
pub(super) fn built_totals(out: &Path, plan: &Plan, built: &[&ShardPlan]) -> (u64, f64) {
    let (mut steps, mut audio) = (0u64, 0f64);
    for s in built {
        if let Ok(r) = dataset::read_json::<ShardReceipt>(&out.join(dataset::receipt_path(
            &plan.datasets[s.dataset].name,
            s.index,
        ))) {
            steps += r.written.iter().map(|e| e.num_steps).sum::<u64>();
            audio += r.audio.iter().map(|a| a.seconds).sum::<f64>();
        }
    }
    (steps, audio)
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
