//! The survey phase: which of this process's shards are finished (receipt and files agree)
//! and kept, which are to build, and the partial files a killed run left to remove.

use std::path::Path;

use crate::error::{Error, Result};
use crate::pipeline::plan::{Plan, ShardPlan};
use crate::pipeline::run;
use crate::sink::dataset::{self, ShardReceipt, SkippedEntry};
use crate::sink::parquet::{self, FileSummary};

use super::events::{Progress, Work};

/// This process's shards, split by what the tree already holds.
pub(super) struct Survey<'p> {
    /// Finished shards, kept as they are.
    pub kept: Vec<&'p ShardPlan>,
    /// Shards to build (from scratch).
    pub todo: Vec<&'p ShardPlan>,
    /// Episodes an earlier run skipped in the kept shards.
    pub skipped_earlier: Vec<SkippedEntry>,
}

/// Removes this process's partial files, then checks every shard of `mine` that has a
/// receipt against it (hashing its files, on `jobs` threads). A fresh build has no receipts
/// and checks nothing.
pub(super) fn survey<'p>(
    plan: &Plan,
    plan_hash: &str,
    mine: &[&'p ShardPlan],
    jobs: usize,
    progress: &dyn Progress,
) -> Result<Survey<'p>> {
    let out = &plan.output;
    remove_partials(out, plan, mine)?;
    let receipt_of = |s: &ShardPlan| {
        out.join(dataset::receipt_path(
            &plan.datasets[s.dataset].name,
            s.index,
        ))
    };
    progress.checking(mine.iter().filter(|s| receipt_of(s).exists()).count());
    let checked = run::each_ordered(mine, jobs, |s| {
        if !receipt_of(s).exists() {
            return None;
        }
        let kept = finished(out, plan_hash, &plan.datasets[s.dataset].name, s);
        progress.checked();
        kept.map(|r| r.skipped)
    });
    let mut survey = Survey {
        kept: Vec::new(),
        todo: Vec::new(),
        skipped_earlier: Vec::new(),
    };
    for (s, kept) in mine.iter().zip(checked) {
        match kept {
            Some(skipped) => {
                survey.skipped_earlier.extend(skipped);
                survey.kept.push(*s);
            }
            None => survey.todo.push(*s),
        }
    }
    Ok(survey)
}

/// Removes the temp files a killed finalizing run could have left beside the tree's own
/// files (`.dataset.json.<pid>-<hex>.partial`, the report's, sync-model.json's, `reports/*`'s): only the
/// process that finalizes calls it, when no worker writes those any more.
pub(super) fn remove_top_partials(out: &Path) -> Result<()> {
    let own = [
        dataset::DATASET_FILE,
        dataset::BUILD_FILE,
        "report.json",
        "report.html",
        crate::report::SYNC_MODEL_FILE,
    ];
    let clean = |dir: &Path, any: bool| -> Result<()> {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return Ok(());
        };
        for e in entries.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().into_owned();
            let partial = if any {
                name.starts_with('.') && name.ends_with(".partial")
            } else {
                own.iter().any(|f| crate::atomic::is_partial_of(&name, f))
            };
            // A build of this plan still starting (claiming build.json, or another share's
            // worker) may be writing that temp file now: only dead processes' are removed.
            if partial && !crate::atomic::writer_alive(&name) {
                std::fs::remove_file(e.path())
                    .map_err(|err| Error::io(err, "cannot remove a partial file", e.path()))?;
            }
        }
        Ok(())
    };
    clean(out, false)?;
    clean(&out.join("reports"), true)
}

/// The work `shards` hold, as planned.
pub(super) fn work_of(plan: &Plan, shards: &[&ShardPlan]) -> Work {
    shards.iter().fold(Work::default(), |w, s| {
        let (steps, samples) = plan.shard_totals(s.ordinal);
        Work {
            episodes: w.episodes + s.units.len() as u64,
            steps: w.steps + steps,
            samples: w.samples + samples,
        }
    })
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
                .any(|n| crate::atomic::is_partial_of(&file_name, n))
            {
                std::fs::remove_file(f.path())
                    .map_err(|e| Error::io(e, "cannot remove a partial file", f.path()))?;
            }
        }
    }
    Ok(())
}

pub(super) fn file_matches(out: &Path, f: &FileSummary) -> bool {
    dataset::hash_file(&out.join(&f.path)).is_ok_and(|(sha, n)| sha == f.sha256 && n == f.bytes)
}

/// Only the size: for files this process hashed itself (while writing or on resume).
pub(super) fn size_matches(out: &Path, f: &FileSummary) -> bool {
    std::fs::metadata(out.join(&f.path)).is_ok_and(|m| m.len() == f.bytes)
}

/// The receipt of a finished shard, if the shard is really finished.
fn finished(out: &Path, plan_hash: &str, name: &str, shard: &ShardPlan) -> Option<ShardReceipt> {
    finished_with(out, plan_hash, name, shard, file_matches)
}

pub(super) fn finished_with(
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
        && consistent(&r, name, shard)
        && check(out, &r.steps)
        && check(out, &r.episodes))
    .then_some(r)
}

/// A receipt agrees with itself and its shard: its files are the shard's, its written and
/// skipped episodes are exactly the shard's units (each once), and the row counts it
/// promises are those one row group per episode gives. The file hashes prove the files;
/// this proves the counts dataset.json copies from the receipt.
fn consistent(r: &ShardReceipt, name: &str, shard: &ShardPlan) -> bool {
    let (steps_file, episodes_file) = parquet::shard_paths(name, shard.index);
    let n = r.written.len() as u64;
    let mut indices: Vec<u64> = r
        .written
        .iter()
        .map(|e| e.episode_index)
        .chain(r.skipped.iter().map(|s| s.episode_index))
        .collect();
    indices.sort_unstable();
    let expected: Vec<u64> = (shard.units.start as u64..shard.units.end as u64).collect();
    r.dataset == name
        && r.index == shard.index
        && r.steps.path == steps_file
        && r.episodes.path == episodes_file
        && indices == expected
        && r.audio.len() as u64 == n
        && (r.episodes.rows, r.episodes.row_groups, r.steps.row_groups) == (n, n, n)
        && r.steps.rows == r.written.iter().map(|e| e.num_steps).sum::<u64>()
        && r.written
            .iter()
            .all(|e| e.dataset == name && e.shard == shard.ordinal)
}
