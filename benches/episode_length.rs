//! Peak memory against episode length: one episode of 10 s, 1 min and 10 min at 10 Hz
//! (100, 600 and 6000 steps: the sample's first episode repeated), built with the
//! reference pack, audited (one item) and exported to LeRobot, each a fresh process:
//! wall time, peak RSS and peak RSS per output audio sample. Flat figures mean memory
//! holds the work in flight; figures that grow with the steps show what still holds the
//! whole episode. `cargo bench --bench episode_length`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use openx_sound::source::example::{self, Kind};
use openx_sound::source::tfrecord::{write_record, Item, RecordReader};

#[path = "common/mod.rs"]
#[allow(dead_code)]
mod common;
use common::run;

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
fn long_build(dir: &Path, steps: usize) -> PathBuf {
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

fn main() {
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    println!("openx-sound peak memory against episode length (one episode, 10 Hz, reference pack, fresh processes)");
    println!(
        "{:>6} {:>9} | {:>26} | {:>26} | {:>26}   (peak RSS, bytes per output sample, wall)",
        "steps", "samples", "build", "audit (1 item)", "LeRobot export"
    );
    for steps in [100usize, 600, 6000] {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("bench-length-{steps}"));
        let src = long_build(&dir.join("src"), steps);
        std::fs::write(
            dir.join("subset.yaml"),
            format!(
                "version: 1\noutput: built\ndatasets:\n  - path: {}\n    control_hz: 10\n",
                src.display()
            ),
        )
        .expect("manifest");
        for d in ["built", "audit", "lerobot"] {
            std::fs::remove_dir_all(dir.join(d)).ok();
        }
        let build = run(
            bin,
            &[
                "build",
                "--manifest",
                "subset.yaml",
                "--quiet",
                "--jobs",
                "2",
            ],
            &dir,
        );
        let audit = run(
            bin,
            &[
                "audit",
                "--quiet",
                "--dataset",
                "built",
                "--out",
                "audit",
                "--sample",
                "1",
                "--controls",
                "0",
            ],
            &dir,
        );
        let export = run(
            bin,
            &[
                "export",
                "--quiet",
                "--dataset",
                "built",
                "--format",
                "lerobot",
                "--out",
                "lerobot",
            ],
            &dir,
        );
        let samples = steps as u64 * 1600;
        let cell = |(wall, rss): (f64, f64)| {
            format!(
                "{rss:>6.0} MB {:>4.0} B/smp {wall:>5.1} s",
                rss * 1e6 / samples as f64
            )
        };
        println!(
            "{steps:>6} {samples:>9} | {} | {} | {}",
            cell(build),
            cell(audit),
            cell(export)
        );
    }
}
