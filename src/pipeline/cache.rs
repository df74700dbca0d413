//! The plan cache: the plan a build made, kept in its output tree so that reruns, resumes,
//! other workers and `--finalize` need not read every source record again.
//!
//! Planning reads and hashes every record of the selected splits. On a cluster every array
//! task would do it again over the shared filesystem, and every resume too: at OXE scale,
//! hours of reading per task. The cache is keyed by what planning is a function of, taken
//! without reading a record: the manifest's bytes and path, the tool version, and per
//! dataset the resolved build folder with each file's size, mtime, ctime and inode. Any
//! write to a source file changes its ctime, which no tool can set back, so a changed source
//! misses the cache and is planned afresh. A build from a cached plan hashes each record
//! again as it reads it and skips, with a reason, any that differs from the plan.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::manifest::Manifest;
use crate::pipeline::plan::Plan;
use crate::source::{remote, tfds};

/// Where the cache lives, relative to the output folder: the plan without its units, and
/// beside it the units, one JSON line each, so a build reads a task's units when it runs
/// the task instead of holding every episode's.
pub const CACHE_FILE: &str = ".openx-sound/plan.json";
pub const UNITS_FILE: &str = ".openx-sound/units.jsonl";

/// Bumped when the files' layout or what the key covers changes.
const FORMAT: u32 = 2;

/// plan.json: `P` is `Plan` when reading, a view without units when writing.
#[derive(Serialize, Deserialize)]
struct CachedPlan<K, P> {
    format: u32,
    key: K,
    plan_hash: String,
    /// sha256 of units.jsonl: the pair is one cache only when this matches.
    units_sha256: String,
    plan: P,
}

/// A plan as plan.json holds it: everything but the units.
#[derive(Serialize)]
struct PlanHeader<'a> {
    manifest: &'a Path,
    manifest_sha256: &'a str,
    output: &'a Path,
    base_seed: u64,
    shard_bytes: u64,
    shard_episodes: u64,
    datasets: &'a [crate::pipeline::plan::PlannedDataset],
    shards: &'a [crate::pipeline::plan::ShardPlan],
}

impl<'a> PlanHeader<'a> {
    fn of(p: &'a Plan) -> PlanHeader<'a> {
        // Exhaustive: a field added to Plan fails to compile here until it is placed.
        let Plan {
            manifest,
            manifest_sha256,
            output,
            base_seed,
            shard_bytes,
            shard_episodes,
            datasets,
            units: _,
            shards,
            records_hashed: _,
            store: _,
        } = p;
        PlanHeader {
            manifest,
            manifest_sha256,
            output,
            base_seed: *base_seed,
            shard_bytes: *shard_bytes,
            shard_episodes: *shard_episodes,
            datasets,
            shards,
        }
    }
}

/// The cache key of `manifest`'s plan, or `None` when the inputs cannot be fingerprinted
/// (a dataset folder that does not resolve: planning then reports it, with its line).
pub fn key(manifest: &Manifest) -> Option<String> {
    let mut datasets = Vec::new();
    for spec in &manifest.datasets {
        let dir = tfds::resolve_one(&spec.path).ok()?;
        let (canonical, files) = if remote::is_remote(&dir) {
            (dir.clone(), remote_files(&dir)?)
        } else {
            (std::fs::canonicalize(&dir).ok()?, files(&dir)?)
        };
        datasets.push(serde_json::json!({
            "path": spec.path,
            "dir": dir,
            "canonical": canonical,
            "files": files,
        }));
    }
    let key = serde_json::json!({
        "format": FORMAT,
        "tool": env!("CARGO_PKG_VERSION"),
        "manifest": manifest.path,
        "manifest_sha256": manifest.sha256,
        "datasets": datasets,
    });
    Some(hex::encode(Sha256::digest(key.to_string().as_bytes())))
}

/// Name, size, mtime, ctime and inode of every entry of a build folder, by name.
#[cfg(unix)]
fn files(dir: &Path) -> Option<Vec<serde_json::Value>> {
    use std::os::unix::fs::MetadataExt as _;
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).ok()? {
        let e = e.ok()?;
        let m = e.metadata().ok()?;
        out.push(serde_json::json!([
            e.file_name().to_string_lossy(),
            m.len(),
            [m.mtime(), m.mtime_nsec()],
            [m.ctime(), m.ctime_nsec()],
            [m.dev(), m.ino()],
        ]));
    }
    out.sort_by_key(|v| v[0].as_str().unwrap_or_default().to_string());
    Some(out)
}

/// Name, size and ETag of every object a remote build is read from: the metadata and each
/// shard `dataset_info.json` names (a store is not listed). An object without an ETag
/// gives no sound fingerprint: no cache.
fn remote_files(dir: &Path) -> Option<Vec<serde_json::Value>> {
    let build = tfds::Build::open(dir).ok()?;
    let mut names = vec![dir.join("dataset_info.json"), dir.join("features.json")];
    names.extend(build.splits.iter().flat_map(|s| s.shards.iter().cloned()));
    let mut out = Vec::new();
    for p in names {
        let name = p.file_name()?.to_string_lossy().into_owned();
        match remote::head(&p) {
            Ok(m) => out.push(serde_json::json!([name, m.size, m.etag?])),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                out.push(serde_json::json!([name, null]))
            }
            Err(_) => return None,
        }
    }
    out.sort_by_key(|v| v[0].as_str().unwrap_or_default().to_string());
    Some(out)
}

/// Without ctime there is no sound fingerprint: no cache.
#[cfg(not(unix))]
fn files(_dir: &Path) -> Option<Vec<serde_json::Value>> {
    None
}

/// The cache file of the build whose output folder is `output`.
pub fn path(output: &Path) -> PathBuf {
    output.join(CACHE_FILE)
}

/// The cached plan of `manifest` when the cache holds one for exactly these inputs. Anything
/// else (no file, another key, a damaged or edited file) is a miss, never an error: the
/// caller plans afresh. The units stay in their file: the plan reads them as the build
/// needs them, after one pass here that checks and hashes them all.
pub fn load(manifest: &Manifest, key: &str) -> Option<Plan> {
    let file = std::fs::File::open(path(&manifest.output)).ok()?;
    let c: CachedPlan<String, Plan> =
        serde_json::from_reader(std::io::BufReader::new(file)).ok()?;
    if c.format != FORMAT || c.key != key || !c.plan.units.is_empty() {
        return None;
    }
    let units_path = manifest.output.join(UNITS_FILE);
    let units_file = std::fs::File::open(&units_path).ok()?;
    let (store, units_sha256) = read_units(&c.plan, units_file, units_path)?;
    (units_sha256 == c.units_sha256 && store.plan_hash == c.plan_hash).then(|| Plan {
        store: Some(std::sync::Arc::new(store)),
        ..c.plan
    })
}

/// One pass over a units file from its start: checks every unit against `plan`, hashes the
/// plan and the file, and records where each line starts. `None` for a file that is not
/// exactly `plan`'s units.
fn read_units(
    plan: &Plan,
    file: std::fs::File,
    path: PathBuf,
) -> Option<(crate::pipeline::plan::UnitStore, String)> {
    use std::io::{BufRead as _, Seek as _};
    let mut reader = file.try_clone().ok()?;
    reader.seek(std::io::SeekFrom::Start(0)).ok()?;
    let mut f = std::io::BufReader::new(reader);
    let count = plan.shards.last().map_or(0, |s| s.units.end);
    let mut check = crate::pipeline::plan::UnitCheck::new(plan, count).ok()?;
    let mut hasher = crate::pipeline::plan::PlanHasher::new(plan);
    let mut file_hash = Sha256::new();
    let mut offsets = Vec::with_capacity(count);
    let mut shard_totals = vec![(0u64, 0u64); plan.shards.len()];
    let (mut at, mut line) = (0u64, String::new());
    loop {
        line.clear();
        let n = f.read_line(&mut line).ok()?;
        if n == 0 {
            break;
        }
        file_hash.update(line.as_bytes());
        let u: crate::pipeline::plan::WorkUnit = serde_json::from_str(&line).ok()?;
        let shard = check.next(&u).ok()?;
        hasher.unit(&u);
        let t = shard_totals.get_mut(shard)?;
        *t = (t.0 + u.num_steps, t.1 + u.num_samples);
        offsets.push(at);
        at += n as u64;
    }
    let units = offsets.len();
    offsets.push(at);
    (units == count).then(|| {
        (
            crate::pipeline::plan::UnitStore {
                path,
                file: std::sync::Mutex::new(file),
                offsets,
                shard_totals,
                plan_hash: hasher.finish(),
            },
            hex::encode(file_hash.finalize()),
        )
    })
}

/// Writes `plan` to the cache under `key`: units.jsonl, then plan.json naming its sha256
/// (each atomically, so concurrent workers writing the same plan leave one whole copy).
pub fn save(plan: &Plan, key: &str) -> std::io::Result<()> {
    use std::io::Write as _;
    let dest = path(&plan.output);
    if let Some(dir) = dest.parent() {
        crate::paths::create_dirs(dir)?;
        remove_stale_partials(dir, &dest);
        remove_stale_partials(dir, &plan.output.join(UNITS_FILE));
    }
    let mut units = crate::sink::parquet::HashingWriter::new(crate::atomic::AtomicFile::create(
        &plan.output.join(UNITS_FILE),
    )?);
    // A chunk at a time: a plan from the cache reads its units from its own file.
    let n = plan.unit_count();
    for start in (0..n).step_by(1024) {
        for u in plan
            .units_in(start..(start + 1024).min(n))
            .map_err(std::io::Error::other)?
        {
            serde_json::to_writer(&mut units, &u).map_err(std::io::Error::other)?;
            units.write_all(b"\n")?;
        }
    }
    let units_sha256 = hex::encode(units.hasher.finalize());
    units.inner.commit()?;
    let c = CachedPlan {
        format: FORMAT,
        key,
        plan_hash: plan.hash(),
        units_sha256,
        plan: PlanHeader::of(plan),
    };
    let mut f = crate::atomic::AtomicFile::create(&dest)?;
    serde_json::to_writer(&mut f, &c).map_err(std::io::Error::other)?;
    f.commit()
}

/// A save takes well under a second; a temp file of the cache this old was left by a killed
/// process. Younger ones may be another worker's save in progress, so they stay.
const STALE_PARTIAL: std::time::Duration = std::time::Duration::from_secs(600);

/// Removes temp files of `dest` that killed saves left behind (best effort: a failure only
/// leaves clutter).
fn remove_stale_partials(dir: &Path, dest: &Path) {
    let Some(name) = dest.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return;
    };
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let now = std::time::SystemTime::now();
    for e in entries.filter_map(|e| e.ok()) {
        let stale = e
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| now.duration_since(t).ok())
            .is_some_and(|age| age > STALE_PARTIAL);
        if stale && crate::atomic::is_partial_of(&e.file_name().to_string_lossy(), &name) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// The plan of `manifest` for a build: the cached one when the cache holds the plan of
/// exactly these inputs, else planned afresh (reading every record). The key comes back
/// with a fresh plan, for [`save`] once the build has claimed its output folder.
///
/// A fresh plan's units go, as planning numbers them, to an unnamed temp file in the cache's
/// folder (on the output's filesystem, not a /tmp that may be memory), and are read from
/// there as from the cache: planning holds a few shard files' candidates and 8 bytes per
/// episode, not ~1 KB per episode. The file vanishes with the process.
pub fn plan(
    manifest: &Manifest,
    jobs: usize,
    on_record: impl Fn() + Sync,
) -> crate::Result<(Plan, Option<String>)> {
    let key = key(manifest);
    if let Some(plan) = key.as_deref().and_then(|k| load(manifest, k)) {
        return Ok((plan, None));
    }
    let out = &manifest.output;
    let dir = path(out)
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| out.clone());
    // Folders this call creates go again if planning fails (a typo in the manifest, say),
    // so a failed plan leaves the disk as it found it.
    let created: Vec<PathBuf> = [out.clone(), dir.clone()]
        .into_iter()
        .filter(|d| !d.exists())
        .collect();
    let planned = spilled(manifest, jobs, on_record, &dir);
    if planned.is_err() {
        for d in created.iter().rev() {
            let _ = std::fs::remove_dir(d);
        }
    }
    Ok((planned?, key))
}

/// A fresh plan whose units are in an unnamed temp file in `dir`.
fn spilled(
    manifest: &Manifest,
    jobs: usize,
    on_record: impl Fn() + Sync,
    dir: &Path,
) -> crate::Result<Plan> {
    use crate::error::Error;
    use std::io::Write as _;
    let out = &manifest.output;
    crate::paths::create_dirs(out)
        .map_err(|e| Error::io(e, "cannot create the output directory", out))?;
    let spill = crate::paths::create_dirs(dir)
        .and_then(|_| tempfile::tempfile_in(dir))
        .map_err(|e| Error::io(e, "cannot write the plan's temp file", dir))?;
    let write_err =
        |e: std::io::Error| Error::io(e, "cannot write the plan's temp file (disk full?)", dir);
    let mut lines = JsonLines {
        w: std::io::BufWriter::new(spill.try_clone().map_err(write_err)?),
        dir,
    };
    let head = crate::pipeline::plan::plan_into(manifest, jobs, on_record, &mut lines)?;
    lines.w.flush().map_err(write_err)?;
    drop(lines);
    let (store, _) = read_units(&head, spill, dir.join("(the plan's unnamed temp file)"))
        .ok_or_else(|| {
            Error::Invalid(format!(
                "the plan written to a temp file in {} did not read back",
                dir.display()
            ))
        })?;
    Ok(Plan {
        store: Some(std::sync::Arc::new(store)),
        ..head
    })
}

/// Units as JSON lines, the units file's format.
struct JsonLines<'a> {
    w: std::io::BufWriter<std::fs::File>,
    dir: &'a Path,
}

impl crate::pipeline::plan::UnitSink for JsonLines<'_> {
    fn push(&mut self, unit: crate::pipeline::plan::WorkUnit) -> crate::Result<()> {
        use std::io::Write as _;
        serde_json::to_writer(&mut self.w, &unit)
            .map_err(std::io::Error::other)
            .and_then(|_| self.w.write_all(b"\n"))
            .map_err(|e| {
                crate::error::Error::io(
                    e,
                    "cannot write the plan's temp file (disk full?)",
                    self.dir,
                )
            })
    }
}
