//! Reading one dataset for a plan: its build, rate, camera and splits checked, every
//! record of the selected splits turned into a candidate unit (read whole, or skimmed past
//! the frames), the selection applied, and what planning read.

use std::path::PathBuf;

use crate::error::{Error, Result};
use crate::inspect::resolve_rate;
use crate::manifest::{DatasetSpec, Manifest, Planning};
use crate::pipeline::records;
use crate::source::registry::RateSource;
use crate::source::remote;
use crate::source::tfds::{self, Build, RecordStream, Skip};
use crate::time::Rate;

use super::camera::choose_camera;
use super::data::{PlannedDataset, PlanningRead, WorkUnit};
use super::limits::{plausible_rate, track_bound};
use super::notes::Notes;
use super::seed::episode_seed;
use super::select::{check_selection, check_splits, missing_ids, Candidate, Selector};
use crate::paths::safe_name;

pub(super) fn plan_dataset(
    manifest: &Manifest,
    di: usize,
    spec: &DatasetSpec,
    pool: &crate::pipeline::run::Pool,
    on_record: &(impl Fn() + Sync),
    emit: &mut dyn FnMut(WorkUnit) -> Result<()>,
) -> Result<PlannedDataset> {
    let at_path = |e: Error| manifest.error_at(spec.path_pos, with_causes(&e));
    let dir = tfds::resolve_one(&spec.path).map_err(at_path)?;
    let build = Build::open(&dir).map_err(at_path)?;
    let name = spec.name.clone().unwrap_or_else(|| build.name.clone());
    let explicit = spec
        .control_hz
        .map(|(r, p)| (r, RateSource::Manifest { line: Some(p.line) }));
    let (rate, rate_source) =
        resolve_rate(&build.name, explicit).map_err(|m| manifest.error_at(spec.pos, m))?;
    let rate_note = rate_note(&rate_source, &build.name, rate);
    // Before anything is claimed or written: the name becomes a folder under the output.
    safe_name(&name).map_err(|m| manifest.error_at(spec.pos, m))?;
    plausible_rate(&name, rate)
        .map_err(|m| manifest.error_at(spec.control_hz.map_or(spec.pos, |(_, p)| p), m))?;
    check_splits(manifest, spec, &build)?;
    let (camera, camera_source) = choose_camera(manifest, spec, &build)?;
    let at_selection = |m: String| manifest.error_at(spec.episodes_pos.unwrap_or(spec.pos), m);
    let mut selector = Selector::new(&spec.episodes).map_err(at_selection)?;
    let mut skipped = Vec::new();
    let mut available = 0u64;
    let seed = manifest.pipeline.seed;
    let by_instruction = spec.episodes.instruction.is_some();
    let facts = Facts {
        build: &build,
        rate,
        by_instruction,
        seed,
        name: &name,
        dataset: di,
    };
    let skim = planning_read(manifest, &build);
    let to_candidate = |item| facts.planned(skim.as_ref().ok(), item);
    let files = RecordStream::shards(&build, &spec.splits)?;
    // Episodes per split (the largest index seen + 1), to say when a range is past the end.
    let mut longest_split = 0u64;
    let mut notes = Notes::default();
    let mut undeclared = std::collections::BTreeMap::<String, u64>::new();
    let mut emit = |u: WorkUnit| {
        notes.unit(&u);
        emit(u)
    };
    let mut take = |results: Vec<std::result::Result<Candidate, String>>| -> Result<()> {
        for r in results {
            match r {
                Ok(c) => {
                    available += 1;
                    for key in &c.undeclared {
                        *undeclared.entry(key.clone()).or_default() += 1;
                    }
                    longest_split = longest_split.max(c.unit.index_in_split + 1);
                    if let Some(u) = selector.offer(c) {
                        emit(u)?;
                    }
                }
                Err(reason) => skipped.push(reason),
            }
        }
        Ok(())
    };
    let read = read_dataset(
        &build,
        &files,
        &skim,
        pool,
        on_record,
        &to_candidate,
        &mut take,
    )?;
    let past_end: Vec<(u64, u64)> = selector
        .ranges
        .iter()
        .filter(|(lo, _)| *lo >= longest_split && available > 0)
        .copied()
        .collect();
    let partial = partial_ranges(&selector.ranges, longest_split);
    let mut selected = selector.passed;
    let (sampled, missing) = selector.finish();
    missing_ids(&missing, &mut skipped).map_err(at_selection)?;
    for u in sampled {
        selected += 1;
        emit(u)?;
    }
    check_selection(&past_end, longest_split, selected, available, &name).map_err(at_selection)?;
    let planned = PlannedDataset {
        dir,
        name,
        version: build.version_label().to_string(),
        control_hz: rate,
        control_hz_source: rate_source,
        camera,
        camera_source,
        splits: if spec.splits.is_empty() {
            build.splits.iter().map(|s| s.name.clone()).collect()
        } else {
            spec.splits.clone()
        },
        available,
        selected,
        skipped,
        warnings: notes
            .lines(&undeclared, available)
            .into_iter()
            .chain(renamed_lines(&build.schema))
            .chain(rate_note)
            .chain(partial)
            .collect(),
        read,
    };
    Ok(planned)
}

/// A manifest rate the registry disagrees with sets every track's length: said, with both
/// rates and where the registry's comes from.
fn rate_note(source: &RateSource, name: &str, rate: crate::time::Rate) -> Option<String> {
    let RateSource::Manifest { line } = source else {
        return None;
    };
    let (known, _) = resolve_rate(name, None).ok()?;
    (known != rate).then(|| {
        format!(
            "control_hz {rate} ({}) {} the {known} Hz the OXE registry gives {name} (source: {}): every track's length follows the manifest's; drop control_hz to take the registry's",
            line.map_or("the command line".into(), |l| format!("manifest line {l}")),
            super::notes::RATE_DIFFERS,
            crate::source::registry::rate_source(name).unwrap_or("the registry")
        )
    })
}

/// A range that starts inside the split but ends past it takes fewer than it says.
fn partial_ranges(ranges: &[(u64, u64)], longest_split: u64) -> Vec<String> {
    ranges
        .iter()
        .filter(|(lo, hi)| *lo < longest_split && *hi > longest_split)
        .map(|(lo, hi)| {
            format!(
                "episodes range {lo}..{hi} {} {longest_split} episodes: it takes {}",
                super::notes::REACHES_PAST,
                longest_split - lo
            )
        })
        .collect()
}

/// Reads `files` of `build` as `skim` says, handing candidates to `take`; says what it read.
fn read_dataset<T: Send>(
    build: &Build,
    files: &[(usize, usize)],
    skim: &std::result::Result<records::Skim, Option<String>>,
    pool: &crate::pipeline::run::Pool,
    on_record: &(impl Fn() + Sync),
    to_candidate: &(impl Fn(records::Planned) -> T + Sync),
    take: &mut dyn FnMut(Vec<T>) -> Result<()>,
) -> Result<PlanningRead> {
    let sk = skim.as_ref().ok();
    // A skim of a remote shard waits on small ranged reads, not on the CPU: more shards in
    // flight than cores hide the round trips.
    let threads = if remote::is_remote(&build.dir) {
        pool.threads().max(REMOTE_SKIM_FILES)
    } else {
        pool.threads()
    };
    let fetched = remote::bytes_fetched();
    let with = sk.map(|s| (s, threads));
    records::read_records(build, files, with, pool, on_record, to_candidate, take)?;
    Ok(PlanningRead {
        skimmed: sk.is_some(),
        full_because: skim.as_ref().err().cloned().flatten(),
        bytes: sk.map_or(0, |s| s.read.load(std::sync::atomic::Ordering::Relaxed)),
        fetched: remote::bytes_fetched() - fetched,
    })
}

/// Shards of one remote dataset skimmed at once.
const REMOTE_SKIM_FILES: usize = 64;

/// Whether planning skims `spec`'s records, or why it reads them whole.
fn planning_read(
    manifest: &Manifest,
    build: &Build,
) -> std::result::Result<records::Skim, Option<String>> {
    let remote = remote::is_remote(&build.dir);
    match manifest.pipeline.planning {
        Some(Planning::Full) => Err(None),
        None if !remote => Err(None),
        _ => records::Skim::new(&build.schema).map_err(|why| Some(why.to_string())),
    }
}

/// What planning needs to turn one record into a candidate unit.
struct Facts<'a> {
    build: &'a Build,
    rate: Rate,
    /// Instructions are kept only for a selection by instruction: they can be longer than
    /// everything else a unit holds.
    by_instruction: bool,
    seed: u64,
    name: &'a str,
    dataset: usize,
}

impl Facts<'_> {
    fn planned(
        &self,
        skim: Option<&records::Skim>,
        item: records::Planned,
    ) -> std::result::Result<Candidate, String> {
        match (item, skim) {
            (records::Planned::Record(r), _) => self.candidate(r),
            (
                records::Planned::Skimmed {
                    source,
                    file,
                    features,
                },
                Some(sk),
            ) => self.skimmed(sk, source, file, features),
            (records::Planned::Skimmed { source, .. }, None) => {
                Err(format!("{source}: skimmed without a skim"))
            }
        }
    }

    /// A candidate from a record's small features: the build learns its hash.
    fn skimmed(
        &self,
        sk: &records::Skim,
        source: crate::model::SourceRef,
        file: PathBuf,
        f: crate::source::skim::Features,
    ) -> std::result::Result<Candidate, String> {
        let at = (
            source.split.clone(),
            source.shard_index,
            f.record_index,
            f.offset,
        );
        let decoded = tfds::decode_skimmed(&sk.schema, source, file, f.kept, sk.naming)
            .map_err(|e| Skip::Episode(e).relative_to(&self.build.dir).to_string())?;
        let Some(ep) = decoded else {
            // No identity feature in this record: only its whole bytes name it.
            let raw = tfds::read_record(self.build, &at.0, at.1, at.2, at.3, Some(f.record_bytes));
            return self.candidate(raw);
        };
        let mut c = self.unit_of(ep, f.record_bytes, f.crc, String::new(), 0)?;
        c.undeclared = sk.undeclared(&f.keys);
        Ok(c)
    }

    fn candidate(
        &self,
        item: std::result::Result<tfds::RawEpisode, Skip>,
    ) -> std::result::Result<Candidate, String> {
        let record_bytes = item.as_ref().map_or(0, |r| r.data.len() as u64);
        let source_crc32c = item.as_ref().map_or(0, |r| r.crc);
        let ep = item
            .and_then(|raw| tfds::decode_episode(&self.build.schema, raw).map_err(Skip::Episode))
            .map_err(|skip| skip.relative_to(&self.build.dir).to_string())?;
        let damaged = ep.damaged_frames();
        let sha256 = hex::encode(ep.sha256);
        self.unit_of(ep, record_bytes, source_crc32c, sha256, damaged)
    }

    fn unit_of(
        &self,
        ep: crate::model::Episode,
        record_bytes: u64,
        source_crc32c: u32,
        source_sha256: String,
        damaged_frames: u64,
    ) -> std::result::Result<Candidate, String> {
        let t = ep.num_steps as u64;
        let n = track_bound(t, self.rate).map_err(|m| format!("{}: {m}", ep.source))?;
        let instruction = ep.instruction();
        let skill = crate::skills::classify(instruction.as_deref()).to_string();
        Ok(Candidate {
            undeclared: ep.undeclared_keys.clone(),
            instruction: if self.by_instruction {
                instruction
            } else {
                None
            },
            unit: WorkUnit {
                episode_index: 0,
                first_step_index: 0,
                shard: 0,
                record_bytes,
                dataset: self.dataset,
                split: ep.source.split.clone(),
                shard_index: ep.source.shard_index,
                record_index: ep.source.record_index,
                offset: ep.source.offset,
                index_in_split: ep.source.index_in_split,
                seed: episode_seed(self.seed, self.name, &ep.identity),
                identity: ep.identity,
                num_steps: t,
                num_samples: n,
                source_sha256,
                source_crc32c,
                damaged_frames,
                skill,
            },
        })
    }
}

/// An error with its causes (the OS's reason: no such file, permission denied), not only
/// its own "cannot open".
fn with_causes(e: &Error) -> String {
    let mut m = e.to_string();
    let mut cause = std::error::Error::source(e);
    while let Some(c) = cause {
        m = format!("{m}: {c}");
        cause = c.source();
    }
    m
}

/// A warning per source feature written under `source.<name>`: its plain name is a column
/// openx-sound adds (or another feature's).
fn renamed_lines(schema: &crate::source::features::Schema) -> Vec<String> {
    crate::sink::parquet::renamed_columns(schema)
        .into_iter()
        .map(|(key, column)| {
            format!(
                "feature {key} is written as column {column}: its plain name is a column openx-sound adds, or another feature's (schemas/README.md, reserved columns)"
            )
        })
        .collect()
}
