//! `validate`: checks a finished dataset against what its dataset.json promises: every
//! shard's sha256, size, rows and schema version, and per episode the time rules (N, the
//! step boundaries n_t) and the steps table.

use std::fs::File;
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::Int64Type;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::loader::{Dataset, EpisodeData};
use crate::sink::dataset::{self, DatasetManifest, EpisodeEntry};
use crate::sink::parquet::{FileSummary, META_KEY, SCHEMA_VERSION};
use crate::time::SAMPLE_RATE;

/// What a validation read, so "valid" says of what.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Checked {
    /// Shards whose two files were hashed, sized and opened as Parquet.
    pub shards: usize,
    /// Episodes read back and held to the time rules.
    pub episodes: u64,
    pub steps: u64,
    pub samples: u64,
}

/// Every problem `validate` finds in a dataset directory (empty = valid).
pub fn validate(root: &Path) -> Vec<String> {
    check(root).0
}

/// The problems, and what was checked.
pub fn check(root: &Path) -> (Vec<String>, Checked) {
    let mut problems = Vec::new();
    let mut checked = Checked::default();
    if !root.join(dataset::DATASET_FILE).exists() {
        return (vec![format!(
            "no dataset.json: not an openx-sound dataset (a build writes it last; an unfinished build has none)"
        )], checked);
    }
    let m = match DatasetManifest::read(root) {
        Ok(m) => m,
        Err(e) => return (vec![format!("dataset.json: {e}")], checked),
    };
    if m.schema_version != SCHEMA_VERSION {
        problems.push(format!(
            "dataset.json: schema version {} is not {SCHEMA_VERSION}",
            m.schema_version
        ));
    }
    if m.sample_rate != SAMPLE_RATE {
        problems.push(format!(
            "dataset.json: sample rate {} is not {SAMPLE_RATE}",
            m.sample_rate
        ));
    }
    // Episodes of a damaged shard are not read: its problem is already reported.
    let shard_ok: Vec<bool> = m
        .shards
        .iter()
        .map(|s| {
            // Both files are checked (and reported), whatever the first one's outcome.
            let ok = [&s.steps, &s.episodes].map(|f| check_file(root, f, &mut problems));
            ok.iter().all(|&b| b)
        })
        .collect();
    checked.shards = m.shards.len();
    let ds = Dataset::of(root, m.clone());
    let mut per_shard_rows = vec![0u64; m.shards.len()];
    for e in &m.episodes {
        if m.shards.get(e.shard).is_none() {
            problems.push(format!(
                "episode {}: shard {} is not listed",
                e.episode_index, e.shard
            ));
            continue;
        }
        per_shard_rows[e.shard] += 1;
        if shard_ok[e.shard] {
            check_episode(&ds, e, &mut problems);
            checked.episodes += 1;
            checked.steps += e.num_steps;
            checked.samples += e.num_samples;
        }
    }
    for (si, s) in m.shards.iter().enumerate() {
        if shard_ok[si] && per_shard_rows[si] != s.episodes.rows {
            problems.push(format!(
                "{}: holds {} episodes, dataset.json lists {} for it",
                s.episodes.path, s.episodes.rows, per_shard_rows[si]
            ));
        }
    }
    (problems, checked)
}

/// One shard file against its summary; false when the file cannot be trusted (missing,
/// other bytes, not Parquet), so its episodes are not read.
fn check_file(root: &Path, f: &FileSummary, problems: &mut Vec<String>) -> bool {
    let path = root.join(&f.path);
    let mut ok = true;
    match dataset::hash_file(&path) {
        Err(e) => {
            problems.push(format!("{}: missing or unreadable ({e})", f.path));
            return false;
        }
        Ok((sha, n)) => {
            if n != f.bytes {
                problems.push(format!(
                    "{}: {n} bytes, dataset.json says {}",
                    f.path, f.bytes
                ));
            }
            if sha != f.sha256 {
                problems.push(format!(
                    "{}: sha256 {sha} does not match dataset.json ({})",
                    f.path, f.sha256
                ));
                ok = false;
            }
        }
    }
    match File::open(&path)
        .map_err(|e| e.to_string())
        .and_then(|file| ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| e.to_string()))
    {
        Err(e) => {
            problems.push(format!("{}: not a readable Parquet file ({e})", f.path));
            ok = false;
        }
        Ok(b) => {
            let rows = b.metadata().file_metadata().num_rows() as u64;
            let groups = b.metadata().num_row_groups() as u64;
            if rows != f.rows || groups != f.row_groups {
                problems.push(format!(
                    "{}: {rows} rows in {groups} row groups, dataset.json says {} in {}",
                    f.path, f.rows, f.row_groups
                ));
            }
            let meta = b
                .schema()
                .metadata()
                .get(META_KEY)
                .cloned()
                .unwrap_or_default();
            if !meta.contains(SCHEMA_VERSION) {
                problems.push(format!(
                    "{}: schema metadata does not name {SCHEMA_VERSION}",
                    f.path
                ));
            }
        }
    }
    ok
}

/// One episode read back: its track length N, its boundaries n_t, its steps table and its
/// source hash against dataset.json and the time rules.
fn check_episode(ds: &Dataset, e: &EpisodeEntry, problems: &mut Vec<String>) {
    let at = format!("episode {} ({})", e.episode_index, e.identity);
    let ep = match ds.episode(e.episode_index) {
        Ok(ep) => ep,
        Err(err) => {
            problems.push(format!("{at}: {err}"));
            return;
        }
    };
    let want_n = ep.control.track_len(e.num_steps);
    if e.num_samples != want_n || ep.audio.len() as u64 != want_n {
        problems.push(format!(
            "{at}: audio has {} samples, dataset.json says {}, the time rule gives N = {want_n}",
            ep.audio.len(),
            e.num_samples
        ));
    }
    if ep.steps.num_rows() as u64 != e.num_steps {
        problems.push(format!(
            "{at}: {} step rows, expected {}",
            ep.steps.num_rows(),
            e.num_steps
        ));
        // The checks below are per step; a step count from disk that the file does not
        // bear out must not size an allocation.
        return;
    }
    let want_b: Vec<u64> = (0..=e.num_steps)
        .map(|t| ep.control.sample_index(t))
        .collect();
    if ep.boundaries != want_b {
        problems.push(format!(
            "{at}: step boundaries differ from n_t = floor(t * 16000 / f_c)"
        ));
    }
    if !steps_table_matches(&ep, e, &want_b) {
        problems.push(format!("{at}: steps table episode_index/frame_index/audio_start/audio_end do not match the boundaries"));
    }
    if let Some(src) = ep
        .row
        .column_by_name("source_sha256")
        .and_then(|c| c.as_string_opt::<i32>())
    {
        if src.value(0) != e.source_sha256 {
            problems.push(format!(
                "{at}: source sha256 in the shard differs from dataset.json"
            ));
        }
    }
}

/// The steps table's index columns agree with the boundaries, step by step.
fn steps_table_matches(ep: &EpisodeData, e: &EpisodeEntry, want_b: &[u64]) -> bool {
    let ints = |c: &str| {
        ep.steps
            .column_by_name(c)
            .and_then(|a| {
                a.as_primitive_opt::<Int64Type>()
                    .map(|p| p.values().to_vec())
            })
            .unwrap_or_default()
    };
    let (starts, ends, frames, idx) = (
        ints("audio_start"),
        ints("audio_end"),
        ints("frame_index"),
        ints("episode_index"),
    );
    // A missing or short column (a damaged file) is a mismatch, not an index panic.
    [&starts, &ends, &frames, &idx]
        .iter()
        .all(|v| v.len() as u64 == e.num_steps)
        && (0..e.num_steps as usize).all(|t| {
            starts[t] as u64 == want_b[t]
                && ends[t] as u64 == want_b[t + 1]
                && frames[t] == t as i64
                && idx[t] == e.episode_index as i64
        })
}
