//! One-episode TFDS builds of any length: the sample's first episode with its steps
//! repeated, for the benchmarks and tests that measure or cross long episodes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use openx_sound::source::example::{self, Kind};
use openx_sound::source::tfrecord::{write_record, Item, RecordReader};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Number of values in a feature's list.
fn len(k: &Option<Kind>) -> usize {
    match k {
        Some(Kind::BytesList(l)) => l.value.len(),
        Some(Kind::FloatList(l)) => l.value.len(),
        Some(Kind::Int64List(l)) => l.value.len(),
        None => 0,
    }
}

/// The first `n` of `per_step × steps` values, cycling through the source's.
fn stretch(k: &mut Option<Kind>, from: usize, to: usize) {
    fn cycle<T: Clone>(v: &mut Vec<T>, from: usize, to: usize) {
        let per = v.len() / from.max(1);
        let src = std::mem::take(v);
        *v = src.iter().cycle().take(per * to).cloned().collect();
    }
    match k {
        Some(Kind::BytesList(l)) => cycle(&mut l.value, from, to),
        Some(Kind::FloatList(l)) => cycle(&mut l.value, from, to),
        Some(Kind::Int64List(l)) => cycle(&mut l.value, from, to),
        None => {}
    }
}

/// A one-episode TFDS build of `steps` steps under `dir/oxs_tabletop/1.0.0`.
pub fn long_build(dir: &Path, steps: usize) -> PathBuf {
    let sample = repo().join("sample/oxs_tabletop/1.0.0");
    let out = dir.join("oxs_tabletop/1.0.0");
    if out.join("dataset_info.json").exists() {
        return out;
    }
    std::fs::create_dir_all(&out).expect("build dir");
    let shard = sample.join("oxs_tabletop-train.tfrecord-00000-of-00002");
    let mut r = RecordReader::open(&shard).expect("sample shard");
    let Some(Item::Record(rec)) = r.next_item().expect("a record") else {
        panic!("the sample's first record reads");
    };
    let mut ex: BTreeMap<_, _> = example::parse(rec.data.into()).expect("example");
    let t0 = len(&ex["steps/reward"].kind);
    for (k, f) in ex.iter_mut() {
        if k.starts_with("steps/") {
            stretch(&mut f.kind, t0, steps);
        }
    }
    let data = example::serialize(ex);
    let mut bytes = Vec::new();
    write_record(&mut bytes, &data).expect("record");
    std::fs::write(
        out.join("oxs_tabletop-train.tfrecord-00000-of-00001"),
        &bytes,
    )
    .expect("shard");
    std::fs::copy(sample.join("features.json"), out.join("features.json")).expect("features");
    let mut info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sample.join("dataset_info.json")).expect("info"))
            .expect("json");
    info["splits"] = serde_json::json!([{"name": "train", "shardLengths": ["1"],
        "numBytes": data.len().to_string(),
        "filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"}]);
    std::fs::write(out.join("dataset_info.json"), info.to_string()).expect("info");
    out
}
