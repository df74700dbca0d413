//! Planning past the frames (`pipeline.planning: skim`): the plan and the build equal the
//! full read's on every fixture, records that do not walk are read whole, and damage only a
//! full read sees is found by the build and skipped there, reported.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use openx_sound::manifest::Manifest;
use openx_sound::pipeline::plan::{self, Plan};
use openx_sound::source::example::{self, Feature};
use openx_sound::source::tfrecord::{write_record, Item, RecordReader};

use crate::util;

/// A manifest over `paths` (each at 10 Hz unless the registry knows it) with `planning`.
fn manifest(dir: &Path, name: &str, paths: &[&Path], planning: &str, extra: &str) -> PathBuf {
    let mut body = format!(
        "version: 1\noutput: out-{name}\npipeline:\n  seed: 3\n  planning: {planning}\ndatasets:\n"
    );
    for p in paths {
        body.push_str(&format!(
            "  - path: {}\n{}",
            p.display(),
            util::all_splits(p)
        ));
        if !p.to_string_lossy().contains("bridge") {
            body.push_str("    control_hz: 10\n");
        }
        body.push_str(extra);
    }
    let m = dir.join(format!("{name}.yaml"));
    std::fs::write(&m, body).unwrap();
    m
}

fn plan_of(m: &Path) -> Plan {
    plan::plan(&Manifest::load(m).unwrap(), 2, || {}).unwrap()
}

/// The units as JSON without what only a full read observes.
fn chosen(p: &Plan) -> Vec<serde_json::Value> {
    p.units
        .iter()
        .map(|u| {
            let mut v = serde_json::to_value(u).unwrap();
            let m = v.as_object_mut().unwrap();
            m.remove("source_sha256");
            m.remove("damaged_frames");
            v
        })
        .collect()
}

fn assert_same_plan(full: &Plan, skim: &Plan) {
    assert!(!full.units.is_empty());
    assert_eq!(chosen(full), chosen(skim));
    assert_eq!(
        serde_json::to_value(&full.shards).unwrap(),
        serde_json::to_value(&skim.shards).unwrap()
    );
    assert_eq!(full.hash(), skim.hash());
    for (a, b) in full.datasets.iter().zip(&skim.datasets) {
        assert_eq!(
            (&a.name, a.available, a.selected, &a.skipped, &a.warnings),
            (&b.name, b.available, b.selected, &b.skipped, &b.warnings)
        );
    }
}

#[test]
fn skimmed_plans_equal_full_plans_on_every_fixture_and_read_a_few_kb_per_record() {
    let tmp = tempfile::tempdir().unwrap();
    let mut builds: Vec<PathBuf> = util::fixture_builds().into_iter().map(|b| b.1).collect();
    builds.push(util::sample_build());
    for b in &builds {
        let full = plan_of(&manifest(tmp.path(), "full", &[b], "full", ""));
        let skim = plan_of(&manifest(tmp.path(), "skim", &[b], "skim", ""));
        assert_same_plan(&full, &skim);
        assert!(full.units.iter().all(|u| u.source_sha256.len() == 64));
        assert!(skim.units.iter().all(|u| u.source_sha256.is_empty()));
        let d = &skim.datasets[0];
        assert!(d.read.skimmed, "{}: {:?}", d.name, d.read);
        let record_bytes: u64 = full.units.iter().map(|u| u.record_bytes).sum();
        // Frames are most of every record; the skim reads a few percent of them.
        assert!(
            d.read.bytes * 10 < record_bytes,
            "{}: read {} of {record_bytes}",
            d.name,
            d.read.bytes
        );
    }
    // Selections that need record contents: an instruction filter, skills, a sample by
    // identity, ids.
    let bridge = &builds[0];
    let sels = [
        "    episodes: { instruction: { contains: [sink] } }\n",
        "    episodes: { skills: [place_sink, flip_pot], sample: { k: 7, seed: 2 } }\n",
        "    episodes: { ranges: [\"3..30\"], sample: { k: 5 } }\n",
    ];
    for sel in sels {
        let full = plan_of(&manifest(tmp.path(), "full", &[bridge], "full", sel));
        let skim = plan_of(&manifest(tmp.path(), "skim", &[bridge], "skim", sel));
        assert_same_plan(&full, &skim);
        assert!(full.units.len() < 50, "{sel}: the selection selects");
    }
}

fn build(m: &Path, jobs: &str) -> (i32, String) {
    let out = util::bin()
        .args(["build", "--quiet", "--jobs", jobs, "--manifest"])
        .arg(m)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn a_skimmed_build_equals_a_full_build_byte_for_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let f = util::fixtures();
    let bridge = f.join("octo_bridge_debug/bridge_dataset/1.0.0");
    let ds_b = f.join("ds_b/1.0.0");
    let paths = [bridge.as_path(), ds_b.as_path()];
    let (code, err) = build(&manifest(tmp.path(), "full", &paths, "full", ""), "1");
    assert_eq!(code, 0, "{err}");
    let (code, err) = build(&manifest(tmp.path(), "skim", &paths, "skim", ""), "2");
    assert_eq!(code, 0, "{err}");
    let (full, skim) = (tmp.path().join("out-full"), tmp.path().join("out-skim"));
    let (a, b) = (util::built_contents(&full), util::built_contents(&skim));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(x == y, "{} differs", x.0);
    }
    // The hashes the skim did not know were learned by the build: validate checks each
    // episode's against the episodes table.
    let (code, _, err) = util::run(&["validate", skim.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let ds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(skim.join("dataset.json")).unwrap()).unwrap();
    let eps = ds["episodes"].as_array().unwrap();
    assert!(eps
        .iter()
        .all(|e| e["source_sha256"].as_str().unwrap().len() == 64));
}

/// A copy of ds_a's first shard rewritten by `edit` (raw record data in, records out).
fn rewrite_ds_a(edit: impl Fn(Vec<Vec<u8>>) -> Vec<Vec<u8>>) -> (tempfile::TempDir, PathBuf) {
    let (tmp, dir) = util::copy_build(&util::fixtures().join("ds_a/1.0.0"));
    let shard = dir.join("ds_a-train.tfrecord-00000-of-00002");
    let mut r = RecordReader::open(&shard).unwrap();
    let mut records = Vec::new();
    while let Some(Item::Record(rec)) = r.next_item().unwrap() {
        records.push(rec.data);
    }
    let mut f = std::fs::File::create(&shard).unwrap();
    for rec in edit(records) {
        write_record(&mut f, &rec).unwrap();
    }
    (tmp, dir)
}

/// Protobuf length-delimited field `n`.
fn field(n: u8, body: &[u8]) -> Vec<u8> {
    let mut out = vec![(n << 3) | 2];
    let mut len = body.len() as u64;
    loop {
        let b = (len & 0x7f) as u8;
        len >>= 7;
        out.push(if len > 0 { b | 0x80 } else { b });
        if len == 0 {
            break;
        }
    }
    out.extend_from_slice(body);
    out
}

#[test]
fn records_that_do_not_walk_are_read_whole_with_the_same_plan() {
    use prost::Message as _;
    // Record 0: every map entry written value first, then key (valid protobuf, which the
    // walk cannot decide on without reading the value). Record 1: an unknown top-level
    // field before the features, which the walk skips.
    let (tmp, dir) = rewrite_ds_a(|mut recs| {
        let map: BTreeMap<String, Feature> =
            example::parse(bytes::Bytes::from(recs[0].clone())).unwrap();
        let mut features = Vec::new();
        for (k, v) in &map {
            let entry = [field(2, &v.encode_to_vec()), field(1, k.as_bytes())].concat();
            features.extend(field(1, &entry));
        }
        recs[0] = field(1, &features);
        recs[1] = [field(7, b"ignored"), recs[1].clone()].concat();
        recs
    });
    let full = plan_of(&manifest(tmp.path(), "full", &[&dir], "full", ""));
    let skim = plan_of(&manifest(tmp.path(), "skim", &[&dir], "skim", ""));
    assert_same_plan(&full, &skim);
    assert_eq!(full.units.len(), 6);
    // The record read whole has its hash from planning; the others have none yet.
    let by_record = |p: &Plan, i| {
        p.units
            .iter()
            .find(|u| u.shard_index == 0 && u.record_index == i)
            .unwrap()
            .source_sha256
            .clone()
    };
    assert_eq!(by_record(&skim, 0), by_record(&full, 0));
    assert!(by_record(&skim, 1).is_empty());
}

#[test]
fn damage_a_skim_cannot_see_is_found_by_the_build_and_skipped_there() {
    // Record 1 of shard 0: a flipped byte in its middle (a frame); its data CRC fails. A
    // full plan refuses it while planning; a skim does not read that byte, so the build
    // finds it, skips that one episode with its file and offset, and writes the rest.
    let (tmp, dir) = rewrite_ds_a(|recs| recs);
    let shard = dir.join("ds_a-train.tfrecord-00000-of-00002");
    let mut bytes = std::fs::read(&shard).unwrap();
    let first = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize + 16;
    let second = u64::from_le_bytes(bytes[first..first + 8].try_into().unwrap()) as usize;
    bytes[first + 12 + second / 2] ^= 0x55;
    std::fs::write(&shard, bytes).unwrap();
    let full = plan_of(&manifest(tmp.path(), "full", &[&dir], "full", ""));
    assert_eq!((full.units.len(), full.datasets[0].skipped.len()), (5, 1));
    let m = manifest(tmp.path(), "skim", &[&dir], "skim", "");
    let skim = plan_of(&m);
    assert_eq!((skim.units.len(), skim.datasets[0].skipped.len()), (6, 0));
    let (code, err) = build(&m, "2");
    assert_eq!(code, 1, "one episode skipped: {err}");
    let out = tmp.path().join("out-skim");
    let ds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(ds["episodes"].as_array().unwrap().len(), 5);
    let report = std::fs::read_to_string(out.join("report.json")).unwrap();
    let at = format!("record 1 of shard ds_a-train.tfrecord-00000-of-00002 (byte offset {first})");
    assert!(report.contains(&at), "{at} in {report}");
    assert!(report.to_lowercase().contains("crc"), "{report}");
    let (code, _, err) = util::run(&["validate", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn broken_framing_mid_shard_is_read_whole_from_there_as_a_full_plan_does() {
    // 37 stray bytes before record 2 of shard 0: the walk stops at the bad header and the
    // full reader resynchronises from there, in both plans.
    let (tmp, dir) = rewrite_ds_a(|recs| recs);
    let shard = dir.join("ds_a-train.tfrecord-00000-of-00002");
    let mut bytes = std::fs::read(&shard).unwrap();
    let mut at = 0usize;
    for _ in 0..2 {
        at += u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize + 16;
    }
    bytes.splice(at..at, std::iter::repeat_n(0x5a, 37));
    std::fs::write(&shard, bytes).unwrap();
    let full = plan_of(&manifest(tmp.path(), "full", &[&dir], "full", ""));
    let skim = plan_of(&manifest(tmp.path(), "skim", &[&dir], "skim", ""));
    assert_same_plan(&full, &skim);
    assert_eq!(full.units.len(), 6);
    assert!(
        !full.datasets[0].skipped.is_empty(),
        "the stray bytes are reported"
    );
}

#[test]
fn frames_cut_short_are_warned_about_by_a_skimmed_build_as_by_a_full_one() {
    // Record 0: its 3rd main-camera frame cut to half. A full plan counts it while
    // planning; a skim never reads it, so the build counts what it writes, and finalize
    // words the warning the same.
    let (tmp, dir) = rewrite_ds_a(|mut recs| {
        let mut map = example::parse(bytes::Bytes::from(recs[0].clone())).unwrap();
        let Some(example::Kind::BytesList(frames)) =
            &mut map.get_mut("steps/observation/image").unwrap().kind
        else {
            panic!("no image bytes")
        };
        frames.value[2] = frames.value[2].slice(..frames.value[2].len() / 2);
        recs[0] = example::serialize(map);
        recs
    });
    let mut warned = Vec::new();
    for mode in ["full", "skim"] {
        let m = manifest(tmp.path(), mode, &[&dir], mode, "");
        let (code, err) = build(&m, "2");
        assert_eq!(code, 1, "{mode}: a warning exits 1: {err}");
        assert!(
            err.contains("1 frame of 1 episode cut short"),
            "{mode}: {err}"
        );
        let out = tmp.path().join(format!("out-{mode}"));
        let ds: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
        let damaged: Vec<_> = ds["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|e| e.get("damaged_frames"))
            .collect();
        assert_eq!(damaged, [&serde_json::json!(1)], "{mode}");
        warned.push(ds["datasets"][0]["warnings"].clone());
    }
    assert_eq!(warned[0], warned[1]);
    assert_eq!(warned[0].as_array().unwrap().len(), 1, "{}", warned[0]);
    // The full plan said so before building; the skimmed one could not.
    let full = plan_of(&manifest(tmp.path(), "full", &[&dir], "full", ""));
    let skim = plan_of(&manifest(tmp.path(), "skim", &[&dir], "skim", ""));
    assert_eq!((full.warnings().len(), skim.warnings().len()), (1, 0));
}
