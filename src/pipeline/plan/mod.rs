//! Manifest + datasets → the ordered list of work units (episodes) a build runs, printable and hashable.
//!
//! Planning streams every record of the selected splits once (selection by id or
//! instruction needs the content), turning each into small facts about its episode: where
//! its record is (shard, byte offset), its identity, step count and sample count. Selected
//! units are numbered and cut into shards as they come, and handed to a [`UnitSink`]: a
//! build's goes to a file, so planning holds a few shard files' worth, not the dataset's.
//! A build then reads exactly those records by offset.
//!
//! The rooms, bottom up (none imports one above it): `data` (the plan and its units,
//! hashing and checking them), `limits`, `names`, `seed`, `notes`, `shards` (how units are
//! cut into output shards), `select` (which episodes a selection keeps, how a sample is
//! drawn), `camera` (which view feeds the model, and why), `read` (one dataset's records
//! into candidate units), and this file, which runs them over a manifest.

mod camera;
mod data;
mod limits;
mod notes;
pub use notes::loses_nothing;
mod read;
mod seed;
mod select;
mod shards;

pub use crate::paths::safe_name;
pub use data::{Plan, PlannedDataset, PlanningRead, ShardPlan, UnitSink, UnitStore, WorkUnit};
pub(crate) use data::{PlanHasher, UnitCheck};
pub use limits::{track_bound, MAX_TRACK_SAMPLES};
pub use notes::{BlankCameras, DamagedFrames};
pub use seed::episode_seed;
pub use shards::{DEFAULT_SHARD_EPISODES, DEFAULT_SHARD_MB};

use crate::error::Result;
use crate::manifest::{DatasetSpec, Manifest};
use read::plan_dataset;
use shards::ShardAssigner;

/// Resolves a manifest into a plan held in memory (a dry run, tests; a build spills its
/// units to a file instead, see `cache::plan`).
/// Shard files are read and records decoded on `jobs` threads; the plan is the same for any
/// `jobs`. `on_record` is called once per record read, from those threads.
pub fn plan(manifest: &Manifest, jobs: usize, on_record: impl Fn() + Sync) -> Result<Plan> {
    let mut units = Vec::new();
    let head = plan_into(manifest, jobs, on_record, &mut units)?;
    Ok(Plan { units, ..head })
}

/// [`plan`], handing the units to `sink` as they are numbered instead of keeping them:
/// planning then holds a bounded number of shard files' candidates, whatever the dataset
/// size. The plan comes back without its units.
pub fn plan_into(
    manifest: &Manifest,
    jobs: usize,
    on_record: impl Fn() + Sync,
    sink: &mut dyn UnitSink,
) -> Result<Plan> {
    // One pool for the whole planning; without threads (one job, or it could not be built)
    // records are decoded on this thread, with the same result.
    let pool = crate::pipeline::run::Pool::new(jobs.max(1));
    let shard_bytes =
        (manifest.pipeline.shard_mb.unwrap_or(DEFAULT_SHARD_MB) * 1e6).max(1.0) as u64;
    let shard_episodes = manifest
        .pipeline
        .shard_episodes
        .map_or(DEFAULT_SHARD_EPISODES, |n| n.get());
    missing_sources(manifest)?;
    let mut shards = ShardAssigner::new(shard_bytes, shard_episodes);
    let mut datasets: Vec<PlannedDataset> = Vec::new();
    for (di, spec) in manifest.datasets.iter().enumerate() {
        let mut emit = |u: WorkUnit| sink.push(shards.assign(u));
        let planned = plan_dataset(manifest, di, spec, &pool, &on_record, &mut emit)?;
        // Two entries naming the same dataset would write the same episodes twice.
        if let Some(i) = datasets.iter().position(|a| a.name == planned.name) {
            let p = manifest
                .datasets
                .get(i)
                .map(|d| d.pos)
                .unwrap_or(crate::manifest::Pos { line: 1, column: 1 });
            return Err(manifest.error_at(
                p,
                format!(
                    "dataset name {:?} is used twice ({} and {}); give one a distinct `name`",
                    planned.name,
                    datasets[i].dir.display(),
                    planned.dir.display()
                ),
            ));
        }
        datasets.push(planned);
    }
    Ok(Plan {
        manifest: manifest.path.clone(),
        manifest_sha256: manifest.sha256.clone(),
        output: manifest.output.clone(),
        base_seed: manifest.pipeline.seed,
        shard_bytes,
        shard_episodes,
        datasets,
        units: Vec::new(),
        shards: shards.shards,
        records_hashed: true,
        store: None,
    })
}

/// Every dataset of the manifest that is not on disk, in one error: its line, path and
/// where OXE publishes it, so a first run on real data says all that is missing at once.
fn missing_sources(manifest: &Manifest) -> Result<()> {
    let missing: Vec<(&DatasetSpec, String)> = manifest
        .datasets
        .iter()
        .filter_map(|d| {
            let e = if crate::source::remote::is_remote(&d.path) {
                match crate::source::remote::exists(&d.path.join("dataset_info.json")) {
                    Ok(true) => return None,
                    Ok(false) => std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        "reached, but no dataset_info.json at this URL: check the name and version folder",
                    ),
                    Err(e) => std::io::Error::new(
                        e.kind(),
                        format!("cannot be reached ({e}): check the URL, the network and, for gs:// or s3://, the credentials"),
                    ),
                }
            } else {
                let e = std::fs::metadata(&d.path).err()?;
                // A typo in a version folder (1.0.O): the sibling that is there.
                let near = d.path.parent().zip(d.path.file_name()).and_then(|(dir, name)| {
                    let names: Vec<String> = std::fs::read_dir(dir)
                        .ok()?
                        .filter_map(|e| e.ok())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect();
                    crate::error::near_match(&name.to_string_lossy(), names.iter().map(String::as_str))
                        .map(|n| dir.join(n))
                });
                match near {
                    Some(n) => std::io::Error::new(
                        e.kind(),
                        format!("not on disk; did you mean {}?", n.display()),
                    ),
                    None => std::io::Error::new(
                        e.kind(),
                        format!("not on disk ({e}); `openx-sound sources` gives the commands that fetch it"),
                    ),
                }
            };
            let s = crate::fetch::dataset_sources(d);
            let bucket = s
                .bucket
                .as_deref()
                .filter(|_| !s.version.is_empty())
                .map_or(String::new(), |b| {
                    let at = if b.starts_with(crate::fetch::BUCKET) {
                        "OXE publishes it at"
                    } else {
                        "published (outside the OXE bucket) at"
                    };
                    format!("; {at} {b}")
                });
            Some((
                d,
                format!("  line {}: {}: {e}{bucket}", d.pos.line, d.path.display()),
            ))
        })
        .collect();
    let Some((first, _)) = missing.first() else {
        return Ok(());
    };
    let lines: Vec<&str> = missing.iter().map(|(_, l)| l.as_str()).collect();
    Err(manifest.error_at(
        first.path_pos,
        format!(
            "{} of {} datasets cannot be read (a local path not on disk, or a URL not reached):\n{}\n`openx-sound sources --manifest {}` lists the files each needs and the commands that fetch them",
            missing.len(),
            manifest.datasets.len(),
            lines.join("\n"),
            manifest.path.display()
        ),
    ))
}
