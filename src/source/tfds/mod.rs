//! A TFDS version directory: discovery, `dataset_info.json`, splits and shard files, and the episode stream.
//!
//! Reading is split in two so the pipeline can parallelise: [`RecordStream`] frames raw
//! records sequentially (one record in memory), and [`decode_episode`] is a pure function
//! from one record to an [`Episode`] that any worker can run.

use std::path::{Path, PathBuf};

use serde_json::Value as Json;

use crate::error::{Error, Result};
use crate::model::SourceRef;
use crate::source::features::Schema;
use crate::source::remote;

mod decode;
mod records;
pub use decode::*;
pub use records::*;

/// One split of a build and the shard files that hold it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Split {
    pub name: String,
    /// Episodes per shard, in shard order, from `shardLengths`.
    pub shard_lengths: Vec<u64>,
    pub num_bytes: Option<u64>,
    pub template: String,
    pub shards: Vec<PathBuf>,
}

impl Split {
    pub fn num_episodes(&self) -> u64 {
        self.shard_lengths.iter().sum()
    }
}

/// A TFDS version directory (`<name>[/<config>]/<version>/`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Build {
    pub dir: PathBuf,
    /// `dataset_info.json` → `name` (also the `{DATASET}` of shard file names).
    pub name: String,
    /// `dataset_info.json` → `version` (can disagree with the directory name).
    pub version: String,
    /// Name of the version directory itself.
    pub dir_version: String,
    pub config: Option<String>,
    pub description: Option<String>,
    pub splits: Vec<Split>,
    pub schema: Schema,
}

/// Finds TFDS version directories at or below `path` (at most three levels down), sorted.
pub fn discover(path: &Path) -> Result<Vec<PathBuf>> {
    if remote::is_remote(path) {
        // A store cannot be walked without listing (plain HTTP has none): a remote path
        // names the version folder itself.
        let info = path.join("dataset_info.json");
        return match remote::exists(&info) {
            Ok(true) => Ok(vec![path.to_path_buf()]),
            Ok(false) => Err(Error::Discovery {
                message: "no dataset_info.json at this URL: a remote path must name the TFDS version folder itself (e.g. gs://gresearch/robotics/bridge/0.1.0)".into(),
                path: path.to_path_buf(),
            }),
            Err(e) => Err(Error::io(e, "cannot open dataset path", path)),
        };
    }
    let meta =
        std::fs::metadata(path).map_err(|e| Error::io(e, "cannot open dataset path", path))?;
    if !meta.is_dir() {
        return Err(Error::Discovery {
            message: "expected a TFDS build directory (holding dataset_info.json), not a file"
                .into(),
            path: path.to_path_buf(),
        });
    }
    let mut found = Vec::new();
    walk(path, 0, &mut found)?;
    found.sort();
    if found.is_empty() {
        return Err(Error::Discovery {
            message:
                "no TFDS build here: no dataset_info.json in this directory or three levels below"
                    .into(),
            path: path.to_path_buf(),
        });
    }
    Ok(found)
}

fn walk(dir: &Path, depth: usize, found: &mut Vec<PathBuf>) -> Result<()> {
    if dir.join("dataset_info.json").is_file() {
        found.push(dir.to_path_buf());
        return Ok(());
    }
    if depth == 3 {
        return Ok(());
    }
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(e, "cannot list directory", dir))?;
    let mut subdirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    subdirs.sort();
    for sub in subdirs {
        walk(&sub, depth + 1, found)?;
    }
    Ok(())
}

/// Resolves `path` to exactly one build, or explains what was found instead.
pub fn resolve_one(path: &Path) -> Result<PathBuf> {
    let found = discover(path)?;
    if found.len() == 1 {
        return Ok(found.into_iter().next().unwrap_or_default());
    }
    let list: Vec<String> = found
        .iter()
        .map(|p| format!("    {}", p.display()))
        .collect();
    Err(Error::Discovery {
        message: format!(
            "this directory holds {} TFDS builds (datasets or versions); name one of them:\n{}",
            found.len(),
            list.join("\n")
        ),
        path: path.to_path_buf(),
    })
}

fn json_u64(v: &Json) -> Option<u64> {
    // proto3-JSON writes int64 as strings.
    match v {
        Json::String(s) => s.parse().ok(),
        Json::Number(n) => n.as_u64(),
        _ => None,
    }
}

/// Expands a TFDS `filepathTemplate` for shard `index` of `count`.
pub fn shard_file_name(
    template: &str,
    dataset: &str,
    split: &str,
    format: &str,
    index: usize,
    count: usize,
) -> String {
    let digits = 5.max(count.to_string().len());
    template
        .replace("{DATASET}", dataset)
        .replace("{SPLIT}", split)
        .replace("{FILEFORMAT}", format)
        .replace(
            "{SHARD_X_OF_Y}",
            &format!("{index:0digits$}-of-{count:0digits$}"),
        )
        .replace("{SHARD_INDEX}", &format!("{index:0digits$}"))
        .replace("{NUM_SHARDS}", &format!("{count:0digits$}"))
}

const DEFAULT_TEMPLATE: &str = "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}";

/// `dir/name` when `name` (from metadata) is a plain relative path that stays inside `dir`:
/// no root, no `..`, no empty or `.` component.
fn inside(dir: &Path, name: &str) -> Option<std::path::PathBuf> {
    use std::path::Component;
    let p = Path::new(name);
    let plain = !name.is_empty()
        && !name.contains('\0')
        && p.components().all(|c| matches!(c, Component::Normal(_)));
    plain.then(|| dir.join(p))
}

/// One entry of `dataset_info.json`'s `splits`: its shard lengths and the shard files its
/// `filepathTemplate` names, each checked to stay inside `dir`.
fn read_split(s: &Json, dir: &Path, name: &str, format: &str, info_path: &Path) -> Result<Split> {
    let bad = |m: String| Error::schema(m, info_path);
    let split = s
        .get("name")
        .and_then(Json::as_str)
        .ok_or_else(|| bad("a split has no name".into()))?;
    let shard_lengths = match s.get("shardLengths").and_then(Json::as_array) {
        Some(l) => l
            .iter()
            .map(|v| {
                json_u64(v)
                    .ok_or_else(|| bad(format!("split {split:?}: bad shardLengths entry {v}")))
            })
            .collect::<Result<Vec<u64>>>()?,
        None => return Err(bad(format!("split {split:?} has no shardLengths"))),
    };
    let template = s
        .get("filepathTemplate")
        .and_then(Json::as_str)
        .unwrap_or(DEFAULT_TEMPLATE)
        .to_string();
    let count = shard_lengths.len();
    let shards = (0..count)
            .map(|i| {
                let file = shard_file_name(&template, name, split, format, i, count);
                inside(dir, &file).ok_or_else(|| {
                    bad(format!(
                        "split {split:?}: filepathTemplate {template:?} names {file:?}, which is not a file in the dataset's folder"
                    ))
                })
            })
            .collect::<Result<Vec<_>>>()?;
    if count == 0 && !remote::is_remote(dir) {
        let prefix = format!("{name}-{split}.");
        let on_disk = std::fs::read_dir(dir)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                    .count()
            })
            .unwrap_or(0);
        if on_disk > 0 {
            return Err(bad(format!(
                    "split {split:?} declares no shards (shardLengths is empty), but {on_disk} files named {prefix}* are in the folder: its episodes would be ignored"
                )));
        }
    }
    let num_bytes = s.get("numBytes").and_then(json_u64);
    if let (Some(total), true) = (num_bytes, remote::is_remote(dir)) {
        // TFDS's numBytes counts the serialized examples; each record adds 16 bytes of
        // framing. A shard holds some of those examples, so it is at most that.
        for (shard, &records) in shards.iter().zip(&shard_lengths) {
            remote::limit_size(
                shard,
                remote::SizeLimit {
                    bytes: total.saturating_add(records.saturating_mul(16)),
                    source: info_path.display().to_string(),
                    why: format!(
                        "split {split:?}'s numBytes {total} plus 16 bytes of framing for each of the shard's {records} records"
                    ),
                },
            );
        }
    }
    Ok(Split {
        name: split.to_string(),
        shard_lengths,
        num_bytes,
        template,
        shards,
    })
}

impl Build {
    pub fn open(dir: &Path) -> Result<Build> {
        let info_path = dir.join("dataset_info.json");
        let text = crate::source::remote::read_regular(&info_path)
            .map_err(|e| Error::io(e, "cannot read dataset_info.json", &info_path))?;
        let info: Json = serde_json::from_str(&text).map_err(|e| Error::json(&e, &info_path))?;
        let bad = |m: String| Error::schema(m, &info_path);
        let name = info
            .get("name")
            .and_then(Json::as_str)
            .ok_or_else(|| bad("no \"name\" field".into()))?
            .to_string();
        let version = info
            .get("version")
            .and_then(Json::as_str)
            .unwrap_or("")
            .to_string();
        let format = info
            .get("fileFormat")
            .and_then(Json::as_str)
            .unwrap_or("tfrecord")
            .to_string();
        if format != "tfrecord" {
            return Err(bad(format!(
                "fileFormat {format:?} is not supported (OXE builds are tfrecord)"
            )));
        }
        let splits_json = info
            .get("splits")
            .and_then(Json::as_array)
            .ok_or_else(|| bad("no \"splits\" list".into()))?;
        let mut splits = Vec::new();
        for s in splits_json {
            let split = read_split(s, dir, &name, &format, &info_path)?;
            if splits.iter().any(|x: &Split| x.name == split.name) {
                return Err(bad(format!("split {:?} is listed twice", split.name)));
            }
            splits.push(split);
        }
        let features_path = dir.join("features.json");
        let has_features = if remote::is_remote(&features_path) {
            remote::exists(&features_path)
                .map_err(|e| Error::io(e, "cannot read features.json", &features_path))?
        } else {
            features_path.is_file()
        };
        let schema = if has_features {
            Schema::read(&features_path)?
        } else if let Some(f) = info.get("features") {
            // Very old TFDS kept the schema inside dataset_info.json.
            Schema::from_json(f).map_err(|m| Error::schema(m, &info_path))?
        } else {
            return Err(Error::schema(
                "features.json is missing (and dataset_info.json has no schema)",
                &features_path,
            ));
        };
        let dir_version = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // `<name>/<config>/<version>`: a config level sits between the name and the version.
        let parent_name = |p: Option<&Path>| {
            p.and_then(Path::file_name)
                .map(|n| n.to_string_lossy().into_owned())
        };
        let parent = parent_name(dir.parent());
        let grandparent = parent_name(dir.parent().and_then(Path::parent));
        let config = match (parent, grandparent) {
            (Some(p), Some(g)) if g == name && p != name => Some(p),
            _ => info
                .get("configName")
                .and_then(Json::as_str)
                .map(str::to_string),
        };
        Ok(Build {
            dir: dir.to_path_buf(),
            name,
            version,
            dir_version,
            config,
            description: info
                .get("description")
                .and_then(Json::as_str)
                .map(str::to_string),
            splits,
            schema,
        })
    }

    /// Where record `record_index` (at byte `offset`) of shard `shard` of split number `split` is.
    pub fn source_ref(
        &self,
        split: usize,
        shard: usize,
        record_index: u64,
        offset: u64,
    ) -> SourceRef {
        let s = &self.splits[split];
        let before: u64 = s.shard_lengths.iter().take(shard).sum();
        SourceRef {
            dataset: self.name.clone(),
            version: self.version_label().to_string(),
            split: s.name.clone(),
            shard: s
                .shards
                .get(shard)
                .and_then(|p| p.file_name())
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            shard_index: shard,
            record_index,
            offset,
            index_in_split: before + record_index,
        }
    }

    pub fn split(&self, name: &str) -> Option<&Split> {
        self.splits.iter().find(|s| s.name == name)
    }

    /// Version used in outputs: the directory's, since that is what users address.
    pub fn version_label(&self) -> &str {
        if self.dir_version.is_empty() {
            &self.version
        } else {
            &self.dir_version
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_names_follow_the_template() {
        assert_eq!(
            shard_file_name(DEFAULT_TEMPLATE, "bridge", "train", "tfrecord", 3, 1024),
            "bridge-train.tfrecord-00003-of-01024"
        );
        assert_eq!(
            shard_file_name(
                "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_INDEX}",
                "language_table",
                "train",
                "tfrecord",
                0,
                1
            ),
            "language_table-train.tfrecord-00000"
        );
        assert_eq!(
            shard_file_name(DEFAULT_TEMPLATE, "d", "s", "tfrecord", 7, 123456),
            "d-s.tfrecord-000007-of-123456"
        );
    }
}
