//! The finalize phase: verify every shard's receipt and files, then write dataset.json
//! (atomically, last), streaming its episode index from the receipts.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::pipeline::plan::{BlankCameras, DamagedFrames, Plan, ShardPlan};
use crate::pipeline::run;
use crate::sink::dataset::{
    self, BuildIdentity, DatasetEntry, EpisodeEntry, ShardEntry, ShardReceipt, SkippedEntry,
};
use crate::sink::parquet;
use crate::transform::pack::Pack;

use super::events::Progress;
use super::{claim, survey};

/// Verifies every shard's receipt and files, then writes dataset.json (atomically, last).
/// Shards are checked on `jobs` threads.
pub fn finalize(
    plan: &Plan,
    pack: &Pack,
    jobs: usize,
    progress: &dyn Progress,
) -> Result<Finalized> {
    progress.checking(plan.shards.len());
    // The workers claimed the tree; finalizing writes under it the same way.
    crate::paths::guard(&plan.output);
    super::survey::remove_top_partials(&plan.output)?;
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

/// The identity of the build in the output tree, when it is this plan's with this pack.
fn tree_identity(plan: &Plan, pack: &Pack) -> Result<BuildIdentity> {
    let out = &plan.output;
    let have: BuildIdentity = dataset::read_json(&out.join(dataset::BUILD_FILE))?;
    // Finalizing runs no model: the provider and runtime are the ones the workers claimed
    // the tree with (each worker checked its own against them).
    let id = BuildIdentity {
        provider: have.provider.clone(),
        runtime_sha256: have.runtime_sha256.clone(),
        ..claim::identity_of_plan(plan, pack)
    };
    if have != id {
        return Err(Error::Invalid(format!(
            "{} holds a different build ({}); cannot finalize this one",
            out.display(),
            claim::mismatch(&have, &id)
        )));
    }
    Ok(id)
}

/// `hashed`: this process has hashed every shard file already, so only sizes are checked.
pub(super) fn finalize_verified(
    plan: &Plan,
    pack: &Pack,
    hashed: bool,
    jobs: usize,
    progress: &dyn Progress,
) -> Result<Finalized> {
    let out = &plan.output;
    let id = tree_identity(plan, pack)?;
    let mut shards = Vec::new();
    let mut skipped = Vec::new();
    let mut missing = Vec::new();
    // Per dataset: episodes, steps and samples written, and episodes given the empty text.
    let mut totals: HashMap<String, (u64, u64, u64, u64)> = HashMap::new();
    // Per dataset, the frames cut short in what was written, in episode order.
    let mut damaged: HashMap<String, DamagedFrames> = HashMap::new();
    // Per dataset, the episodes whose camera is blank in every frame.
    let mut blank: HashMap<String, BlankCameras> = HashMap::new();
    let all: Vec<&ShardPlan> = plan.shards.iter().collect();
    let check = if hashed {
        survey::size_matches
    } else {
        survey::file_matches
    };
    // Only each shard's totals are kept: dataset.json's episode index is copied from the
    // receipts one shard at a time as it is written, so finalizing holds one receipt, not
    // an entry per episode.
    let facts = run::each_ordered(&all, jobs, |s| {
        let name = &plan.datasets[s.dataset].name;
        let r = survey::finished_with(out, &id.plan_hash, name, s, check);
        progress.checked();
        r.map(|r| {
            let sum = |f: fn(&EpisodeEntry) -> u64| r.written.iter().map(f).sum::<u64>();
            let written = (
                r.written.len() as u64,
                sum(|e| e.num_steps),
                sum(|e| e.num_samples),
                sum(|e| u64::from(e.empty_text)),
            );
            let mut cut = DamagedFrames::default();
            let mut dark = BlankCameras::default();
            for e in &r.written {
                cut.add(&e.identity, e.damaged_frames);
                let id = if e.identity.is_empty() {
                    format!("#{}", e.episode_index)
                } else {
                    e.identity.clone()
                };
                dark.add(&id, e.blank_camera);
            }
            let entry = ShardEntry {
                dataset: r.dataset,
                index: r.index,
                steps: r.steps,
                episodes: r.episodes,
            };
            (entry, written, r.skipped, (cut, dark))
        })
    });
    for (s, f) in all.iter().zip(facts) {
        let name = &plan.datasets[s.dataset].name;
        match f {
            Some((entry, (n, steps, samples, empty), bad, (cut, dark))) => {
                let t = totals.entry(entry.dataset.clone()).or_default();
                *t = (t.0 + n, t.1 + steps, t.2 + samples, t.3 + empty);
                damaged
                    .entry(entry.dataset.clone())
                    .or_default()
                    .extend(cut);
                blank.entry(entry.dataset.clone()).or_default().extend(dark);
                shards.push((entry, n));
                skipped.extend(bad);
            }
            None => missing.push((name, *s)),
        }
    }
    if !missing.is_empty() {
        return Err(not_finished(out, plan, &missing));
    }
    let datasets = dataset_entries(plan, &totals, (&damaged, &blank), &skipped);
    let warnings = datasets
        .iter()
        .flat_map(|d| d.warnings.iter().map(move |w| format!("{}: {w}", d.name)))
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
        model: provenance(pack),
    };
    dataset::write_json(&out.join(dataset::DATASET_FILE), &m)?;
    Ok(Finalized {
        shards: m.shards.len(),
        episodes,
        skipped: m.skipped,
        unreadable: m.datasets.into_iter().flat_map(|d| d.unreadable).collect(),
        warnings,
        build: m.build,
        model: m.model,
    })
}

/// The model behind the audio, from the pack's `model` section (version 2 packs).
pub fn provenance(pack: &Pack) -> dataset::ModelProvenance {
    let m = &pack.manifest;
    let model = m.model.as_ref();
    dataset::ModelProvenance {
        pack: format!("{} {}", m.id, m.version),
        model: model.map_or_else(String::new, |x| format!("{} {}", x.name, x.variant)),
        code: model.map_or_else(String::new, |x| x.code.clone()),
        license: m.license.clone(),
        checkpoints: model
            .map(|x| {
                x.checkpoints
                    .iter()
                    .map(|(role, f)| (role.clone(), f.sha256.clone()))
                    .collect()
            })
            .unwrap_or_default(),
        // Without a checkpoint nothing was learned (a shape twin's closed-form graphs), nor
        // with random ones.
        placeholder: m.id == crate::transform::pack::REFERENCE_ID
            || model.is_none_or(|x| x.checkpoints.is_empty() || x.random_init),
        random_init: model.is_some_and(|x| x.random_init),
    }
}

/// dataset.json's per-dataset lines: planned, written and skipped counts, and the records
/// planning could not read.
fn dataset_entries(
    plan: &Plan,
    totals: &HashMap<String, (u64, u64, u64, u64)>,
    (damaged, blank): (
        &HashMap<String, DamagedFrames>,
        &HashMap<String, BlankCameras>,
    ),
    skipped: &[SkippedEntry],
) -> Vec<DatasetEntry> {
    plan.datasets
        .iter()
        .map(|d| {
            let (written, steps, samples, empty_text) =
                totals.get(&d.name).copied().unwrap_or_default();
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
                // Frames cut short as the build read them: a skimming plan did not.
                warnings: d
                    .warnings
                    .iter()
                    .filter(|w| !DamagedFrames::is_line(w))
                    .cloned()
                    .chain(damaged.get(&d.name).and_then(DamagedFrames::line))
                    .chain(blank.get(&d.name).and_then(|b| b.line(&d.camera, written)))
                    .collect(),
                steps,
                audio_seconds: samples as f64 / crate::time::SAMPLE_RATE as f64,
                empty_text,
            }
        })
        .collect()
}

/// The error for unfinished shards: how many, which workers to rerun (a shard belongs to
/// worker `ordinal % N`, N from the workers' run reports), and the first few by name.
fn not_finished(out: &Path, plan: &Plan, missing: &[(&String, &ShardPlan)]) -> Error {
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
        None => {
            "rerun the build, or the worker that owns them: plan shard K is worker K mod N's of N"
                .to_string()
        }
    };
    Error::Invalid(format!(
        "cannot finalize: {} of {} shards are not finished ({rerun}): {}",
        missing.len(),
        plan.shards.len(),
        named.join(", ")
    ))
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
    /// Every dataset's warnings, each led by its name (as in dataset.json).
    pub warnings: Vec<String>,
    pub model: dataset::ModelProvenance,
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
    use crate::sink::dataset::{self, EpisodeEntry, ShardEntry, ShardReceipt};
    use crate::sink::parquet::FileSummary;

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
            damaged_frames: 0,
            blank_camera: false,
            skill: "other".into(),
            empty_text: false,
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
