//! RLDS write-back: per source dataset a TFDS version directory holding every original feature of each episode plus its audio, which `tfds.builder_from_directory` loads.
//!
//! Each episode's source record is read again from the source dataset (where the plan
//! cache says it is) and checked against the sha256 the build recorded; its features go
//! into the new record unchanged (byte lists stay the JPEG/PNG bytes), with two more:
//! `steps/audio`, that step's samples `[n_t, n_{t+1})` as a variable-length float32 tensor
//! (`encoding: bytes`, one raw little-endian buffer per step, which TFDS decodes with
//! `decode_raw`), and `audio`, the whole 16 kHz track (a TFDS `Audio` feature). The
//! features.json is the source's with those two nodes added; `dataset_info.json` has the
//! exact `shardLengths` of what was written. One output shard per built shard and split,
//! written by one worker, whole or not at all (temp name, renamed), with a receipt so a
//! rerun keeps it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::Int64Type;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value as Json};
use sha2::{Digest, Sha256};

use super::{Done, ExportOptions, Skipped};
use crate::atomic::AtomicFile;
use crate::error::{Error, Result};
use crate::loader::Dataset;
use crate::sink::dataset::EpisodeEntry;
use crate::source::example::{self, Feature};
use crate::source::tfds::{self, shard_file_name, Build};
use crate::source::tfrecord::write_record;

const TEMPLATE: &str = "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}";

/// One output shard: a split's episodes of one built shard.
struct Shard {
    target: usize,
    split: String,
    index: usize,
    count: usize,
    episodes: Vec<EpisodeEntry>,
}

/// One source dataset's write-back.
struct Target {
    name: String,
    /// The source's step-sequence key (`steps`), where the per-step audio goes.
    steps_prefix: String,
    version: String,
    source: Build,
    dir: PathBuf,
}

/// What a written shard holds, kept beside the export (not in the TFDS folder).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Receipt {
    file: String,
    episodes: u64,
    bytes: u64,
    skipped: Vec<Skipped>,
}

/// The source folders the build read, by dataset name: its plan cache names them.
fn source_dirs(root: &Path) -> Result<BTreeMap<String, PathBuf>> {
    let path = root.join(crate::pipeline::cache::CACHE_FILE);
    let v: Json = crate::sink::dataset::read_json(&path).map_err(|e| {
        Error::Invalid(format!(
            "RLDS write-back reads each episode's source record again, from where the build read it; the plan cache that says where ({}) cannot be read: {e}",
            path.display()
        ))
    })?;
    Ok(v["plan"]["datasets"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|d| {
            Some((
                d["name"].as_str()?.to_string(),
                PathBuf::from(d["dir"].as_str()?),
            ))
        })
        .collect())
}

pub(super) fn export(
    ds: &Dataset,
    o: &ExportOptions,
    on_episode: &(dyn Fn() + Sync),
) -> Result<Done> {
    let dirs = source_dirs(&o.dataset)?;
    let mut targets = Vec::new();
    for d in &ds.manifest.datasets {
        let dir = dirs.get(&d.name).ok_or_else(|| {
            Error::Invalid(format!(
                "the plan cache names no source folder for {}",
                d.name
            ))
        })?;
        let source = Build::open(dir)?;
        let version = source.version.clone();
        targets.push(Target {
            steps_prefix: source
                .schema
                .steps_prefix
                .clone()
                .unwrap_or_else(|| "steps".into()),
            dir: o.out.join(&d.name).join(&version),
            name: d.name.clone(),
            version,
            source,
        });
    }
    let shards = shards_of(ds, &targets);
    let pool = crate::pipeline::run::Pool::new(o.jobs.max(1));
    let receipts = pool.map(&shards, |s| {
        write_shard(ds, o, &targets[s.target], s, on_episode)
    });
    let mut done = Done::default();
    let mut per_split: BTreeMap<(usize, String), Vec<Receipt>> = BTreeMap::new();
    for (s, r) in shards.iter().zip(receipts) {
        let (r, kept) = r?;
        done.kept += if kept { s.episodes.len() as u64 } else { 0 };
        done.files += 1;
        done.bytes += r.bytes;
        done.skipped.extend(r.skipped.iter().cloned());
        per_split
            .entry((s.target, s.split.clone()))
            .or_default()
            .push(r);
    }
    for (ti, t) in targets.iter().enumerate() {
        let splits: Vec<Json> = per_split
            .iter()
            .filter(|((i, _), _)| *i == ti)
            .map(|((_, split), rs)| {
                json!({
                    "name": split,
                    "filepathTemplate": TEMPLATE,
                    "shardLengths": rs.iter().map(|r| r.episodes.to_string()).collect::<Vec<_>>(),
                    "numBytes": rs.iter().map(|r| r.bytes).sum::<u64>().to_string(),
                })
            })
            .collect();
        write_metadata(t, splits)?;
        done.files += 2;
    }
    Ok(done)
}

/// The output shards in order: per dataset, per split (in the source's split order), one
/// per built shard holding episodes of that split.
fn shards_of(ds: &Dataset, targets: &[Target]) -> Vec<Shard> {
    let mut out = Vec::new();
    for (ti, t) in targets.iter().enumerate() {
        for split in &t.source.splits {
            let eps: Vec<&EpisodeEntry> = ds
                .episodes()
                .iter()
                .filter(|e| e.dataset == t.name && e.split == split.name)
                .collect();
            let mut groups: Vec<Vec<EpisodeEntry>> = Vec::new();
            let mut last = None;
            for e in eps {
                if last != Some(e.shard) {
                    groups.push(Vec::new());
                    last = Some(e.shard);
                }
                if let Some(g) = groups.last_mut() {
                    g.push(e.clone());
                }
            }
            let count = groups.len();
            for (index, episodes) in groups.into_iter().enumerate() {
                out.push(Shard {
                    target: ti,
                    split: split.name.clone(),
                    index,
                    count,
                    episodes,
                });
            }
        }
    }
    out
}

fn receipt_path(o: &ExportOptions, t: &Target, file: &str) -> PathBuf {
    o.out
        .join(".receipts")
        .join(&t.name)
        .join(format!("{file}.json"))
}

/// Writes one shard (or keeps the one a finished earlier run wrote); true when kept.
fn write_shard(
    ds: &Dataset,
    o: &ExportOptions,
    t: &Target,
    s: &Shard,
    on_episode: &(dyn Fn() + Sync),
) -> Result<(Receipt, bool)> {
    let file = shard_file_name(TEMPLATE, &t.name, &s.split, "tfrecord", s.index, s.count);
    let path = t.dir.join(&file);
    let receipt = receipt_path(o, t, &file);
    if let Ok(r) = crate::sink::dataset::read_json::<Receipt>(&receipt) {
        if std::fs::metadata(&path).is_ok_and(|m| m.len() == r.bytes) {
            for _ in &s.episodes {
                on_episode();
            }
            return Ok((r, true));
        }
    }
    for dir in [
        &t.dir,
        &receipt.parent().map(Path::to_path_buf).unwrap_or_default(),
    ] {
        crate::paths::create_dirs(dir).map_err(|e| Error::io(e, "cannot create", dir))?;
    }
    let mut f = AtomicFile::create(&path).map_err(|e| Error::io(e, "cannot create", &path))?;
    let mut r = Receipt {
        file: file.clone(),
        episodes: 0,
        bytes: 0,
        skipped: Vec::new(),
    };
    for e in &s.episodes {
        match episode_record(ds, t, e) {
            Ok(data) => {
                write_record(&mut f, &data).map_err(|x| Error::io(x, "cannot write", &path))?;
                r.episodes += 1;
                r.bytes += data.len() as u64 + 16;
            }
            Err(reason) => r.skipped.push(Skipped {
                episode_index: e.episode_index,
                identity: e.identity.clone(),
                reason,
            }),
        }
        on_episode();
    }
    f.commit()
        .map_err(|x| Error::io(x, "cannot write", &path))?;
    crate::sink::dataset::write_json(&receipt, &r)?;
    Ok((r, false))
}

/// The episode's source record, checked against the build's sha256, with the audio
/// features added.
fn episode_record(
    ds: &Dataset,
    t: &Target,
    e: &EpisodeEntry,
) -> std::result::Result<Vec<u8>, String> {
    let ep = ds.episode(e.episode_index).map_err(|x| x.to_string())?;
    let int = |name: &str| {
        ep.row
            .column_by_name(name)
            .and_then(|c| c.as_primitive_opt::<Int64Type>())
            .map(|a| a.value(0) as u64)
            .ok_or_else(|| format!("the episodes table has no {name}"))
    };
    let shard_file = ep
        .row
        .column_by_name("source_shard")
        .and_then(|c| c.as_string_opt::<i32>())
        .map(|a| a.value(0).to_string())
        .ok_or("the episodes table has no source_shard")?;
    let split = t
        .source
        .split(&e.split)
        .ok_or_else(|| format!("the source has no split {}", e.split))?;
    let shard = split
        .shards
        .iter()
        .position(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy() == shard_file)
        })
        .ok_or_else(|| format!("the source has no shard {shard_file}"))?;
    let raw = tfds::read_record(
        &t.source,
        &e.split,
        shard,
        int("source_record_index")?,
        int("source_offset")?,
        None,
    )
    .map_err(|s| s.to_string())?;
    let sha = hex::encode(Sha256::digest(&raw.data));
    if sha != e.source_sha256 {
        return Err(format!(
            "the source record in {shard_file} is not the one the build read (sha256 {}…, the build recorded {}…)",
            &sha[..12],
            e.source_sha256.get(..12).unwrap_or("")
        ));
    }
    let mut map = example::parse(bytes::Bytes::from(raw.data)).map_err(|k| k.to_string())?;
    let prefix = &t.steps_prefix;
    let (step_key, track_key) = (format!("{prefix}/audio"), "audio".to_string());
    if map.contains_key(&step_key) || map.contains_key(&track_key) {
        return Err(format!(
            "the source record already has a feature {step_key} or {track_key}"
        ));
    }
    let per_step: Vec<Vec<u8>> = ep
        .boundaries
        .windows(2)
        .map(|w| {
            ep.audio[w[0] as usize..w[1] as usize]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect()
        })
        .collect();
    map.insert(step_key, Feature::bytes(per_step));
    map.insert(track_key, Feature::floats(ep.audio));
    Ok(example::serialize(map))
}

/// features.json (the source's, with the audio nodes) and dataset_info.json.
fn write_metadata(t: &Target, splits: Vec<Json>) -> Result<()> {
    let path = t.source.dir.join("features.json");
    // The source may be in object storage: read it as the build did.
    let text = crate::source::remote::read_regular(&path)
        .map_err(|e| Error::io(e, "cannot read", &path))?;
    let mut features: Json = serde_json::from_str(&text).map_err(|e| Error::json(&e, &path))?;
    let prefix = &t.steps_prefix;
    let bad = || Error::schema("no step sequence to add the audio to".to_string(), &path);
    let root = features["featuresDict"]["features"]
        .as_object_mut()
        .ok_or_else(bad)?;
    root.insert(
        "audio".into(),
        json!({"pythonClassName": "tensorflow_datasets.core.features.audio_feature.Audio",
               "audio": {"shape": {"dimensions": ["-1"]}, "dtype": "float32", "sampleRate": "16000", "encoding": "none"},
               "description": "OpenX-Sound: the episode's 16 kHz track, N = floor(T * 16000 / f_c) samples"}),
    );
    let steps = root
        .get_mut(prefix)
        .and_then(|s| s["sequence"]["feature"]["featuresDict"]["features"].as_object_mut())
        .ok_or_else(bad)?;
    steps.insert(
        "audio".into(),
        json!({"pythonClassName": "tensorflow_datasets.core.features.tensor_feature.Tensor",
               "tensor": {"shape": {"dimensions": ["-1"]}, "dtype": "float32", "encoding": "bytes"},
               "description": "OpenX-Sound: this step's samples [n_t, n_{t+1}) of the 16 kHz track"}),
    );
    let description = format!(
        "{}; with OpenX-Sound audio (16 kHz, per step and per episode), written by openx-sound {}.",
        t.source
            .description
            .as_deref()
            .unwrap_or(&t.name)
            .trim_end_matches(['.', ' ']),
        env!("CARGO_PKG_VERSION")
    );
    crate::sink::rlds::write_metadata(&t.dir, &t.name, &t.version, &description, splits, &features)
        .map_err(|e| Error::io(e, "cannot write", &t.dir))
}
