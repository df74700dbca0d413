// Property tests ("fuzz targets" on stable Rust) over every parser of untrusted input,
// seeded from the real fixtures: TFRecord framing, Example decoding and frames,
// features.json, dataset_info.json, manifests, pack.json, annotators' sheets and Label
// Studio exports, and the ranged reader against a server spoiling its answers. Each must
// return an error, never panic; the framing must never lose an intact record, and a ranged
// read must give exactly the bytes asked or an error.
//
// Bounded for CI (`OXS_FUZZ_CASES`, default 400 cases per target and scale, seconds in a
// debug build); a long run: `OXS_FUZZ_CASES=10000 OXS_FUZZ_SEED=7 cargo test --test integration fuzz::`.

use std::path::{Path, PathBuf};

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use serde_json::Value;

use openx_sound::audit::key::Key;
use openx_sound::audit::{answers, score};
use openx_sound::manifest::Manifest;
use openx_sound::model::SourceRef;
use openx_sound::source::features::Schema;
use openx_sound::source::remote;
use openx_sound::source::tfds::{self, Build, RawEpisode, RecordStream};
use openx_sound::source::tfrecord::{masked_crc32c, write_record, Item, RecordReader};
use openx_sound::transform::pack::Pack;

use crate::util;

/// Cases per target and scale: `OXS_FUZZ_CASES`, 400 unless set.
fn base_cases() -> u32 {
    std::env::var("OXS_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(400u32)
}

fn runner(scale: u32) -> TestRunner {
    runner_of(base_cases() * scale)
}

fn runner_of(cases: u32) -> TestRunner {
    let config = Config {
        cases: cases.max(1),
        failure_persistence: None,
        ..Config::default()
    };
    // The same cases on every CI run; `OXS_FUZZ_SEED=N` explores others (a long run).
    let rng = match std::env::var("OXS_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    {
        None => TestRng::deterministic_rng(RngAlgorithm::ChaCha),
        Some(seed) => {
            let mut bytes = [0u8; 32];
            bytes[..8].copy_from_slice(&seed.to_le_bytes());
            TestRng::from_seed(RngAlgorithm::ChaCha, &bytes)
        }
    };
    TestRunner::new_with_rng(config, rng)
}

/// A byte-level edit: flip, set, insert or delete at a position (taken modulo the length).
#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Set(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Truncate(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(p, b)| Edit::Flip(p, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Set(p, b)),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..40)
        )
            .prop_map(|(p, v)| Edit::Insert(p, v)),
        (any::<usize>(), 1usize..2000).prop_map(|(p, n)| Edit::Delete(p, n)),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

fn apply(bytes: &mut Vec<u8>, edits: &[Edit]) {
    for e in edits {
        let len = bytes.len().max(1);
        match e {
            Edit::Flip(p, b) if !bytes.is_empty() => bytes[p % len] ^= b,
            Edit::Set(p, b) if !bytes.is_empty() => bytes[p % len] = *b,
            Edit::Insert(p, v) => {
                let at = p % (bytes.len() + 1);
                bytes.splice(at..at, v.iter().copied());
            }
            Edit::Delete(p, n) if !bytes.is_empty() => {
                let at = p % len;
                let end = (at + n).min(bytes.len());
                bytes.drain(at..end);
            }
            Edit::Truncate(p) => bytes.truncate(p % (bytes.len() + 1)),
            _ => {}
        }
    }
}

/// A value-level edit of a JSON document: at the k-th node (pre-order), one of a few
/// hostile replacements.
fn json_edit() -> impl Strategy<Value = (usize, u8)> {
    (any::<usize>(), 0u8..14)
}

fn hostile(kind: u8) -> Option<Value> {
    Some(match kind {
        0 => Value::Null,
        1 => serde_json::json!(0),
        2 => serde_json::json!(-1),
        3 => serde_json::json!(u64::MAX),
        4 => serde_json::json!(i64::MIN),
        5 => serde_json::json!(1e308),
        6 => serde_json::json!(""),
        7 => serde_json::json!("../../../../etc/passwd"),
        8 => serde_json::json!([]),
        9 => serde_json::json!({}),
        10 => serde_json::json!("18446744073709551616"),
        11 => serde_json::json!([2147483648u64, 0, -5]),
        12 => serde_json::json!(true),
        _ => return None, // delete the node
    })
}

fn apply_json(doc: &mut Value, edits: &[(usize, u8)]) {
    fn count(v: &Value) -> usize {
        1 + match v {
            Value::Array(a) => a.iter().map(count).sum(),
            Value::Object(o) => o.values().map(count).sum(),
            _ => 0,
        }
    }
    // Replaces (or deletes, in its parent) node number `k` in pre-order.
    fn edit(v: &mut Value, k: &mut usize, kind: u8) -> bool {
        let children: Vec<&mut Value> = match v {
            Value::Array(a) => a.iter_mut().collect(),
            Value::Object(o) => o.values_mut().collect(),
            _ => return false,
        };
        let mut delete = None;
        for (i, c) in children.into_iter().enumerate() {
            if *k == 0 {
                match hostile(kind) {
                    Some(h) => *c = h,
                    None => delete = Some(i),
                }
                *k = usize::MAX;
                break;
            }
            *k -= 1;
            if edit(c, k, kind) {
                return true;
            }
        }
        if let Some(i) = delete {
            match v {
                Value::Array(a) => {
                    a.remove(i);
                }
                Value::Object(o) => {
                    let key = o.keys().nth(i).cloned();
                    if let Some(key) = key {
                        o.remove(&key);
                    }
                }
                _ => {}
            }
        }
        *k == usize::MAX
    }
    for &(at, kind) in edits {
        let n = count(doc).saturating_sub(1).max(1);
        let mut k = at % n;
        edit(doc, &mut k, kind);
    }
}

fn fixture_records(dir: &Path, max: usize) -> Vec<Vec<u8>> {
    let build = Build::open(dir).unwrap();
    let shard = &build.splits[0].shards[0];
    let mut r = RecordReader::open(shard).unwrap();
    let mut out = Vec::new();
    while let (true, Some(Item::Record(rec))) = (out.len() < max, r.next_item().unwrap()) {
        out.push(rec.data);
    }
    out
}

#[test]
fn framing_never_loses_an_intact_record() {
    let records = proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 1..8);
    // Damage one record (or the gap before it), then every other record must come back,
    // in order, and nothing that was not written.
    let damage = prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(p, b)| (0u8, p, b as u64)),
        (any::<usize>(), 1usize..64).prop_map(|(p, n)| (1u8, p, n as u64)),
        (any::<usize>(), 1usize..64).prop_map(|(p, n)| (2u8, p, n as u64)),
        any::<u64>().prop_map(|l| (3u8, 0, l)),
        Just((3u8, 0, 2u64 << 30)),
        Just((3u8, 0, (2u64 << 30) + 1)),
    ];
    runner(4)
        .run(
            &(records, any::<usize>(), damage),
            |(records, pick, (kind, at, v))| {
                let r = pick % records.len();
                let mut file = Vec::new();
                let mut spans = Vec::new();
                for rec in &records {
                    let start = file.len();
                    write_record(&mut file, rec).unwrap();
                    spans.push(start..file.len());
                }
                let span = spans[r].clone();
                // A header claiming 8 bytes whose body is cut away, leaving the next
                // record's header right after it, frames as a valid record: that length
                // field and its CRC are 8 bytes and their masked CRC32C. The file is then
                // a different valid file, not a damaged one.
                prop_assume!(!(kind == 1 && records[r].len() == 8));
                let mut lost_r = true;
                let mut also_lost = None;
                match kind {
                    // A flipped byte inside the record (header, data or footer).
                    0 => file[span.start + at % span.len()] ^= v as u8,
                    // Bytes cut out of it.
                    1 => {
                        let a = span.start + at % span.len();
                        let b = (a + v as usize).min(span.end);
                        // Cutting [a, b) gives the same file as cutting it k bytes later
                        // while f[a..a+k] == f[b..b+k]: when that slides into the next
                        // record, the file is as much "the next record lost its first
                        // bytes" as "this one lost its last", and neither can be told.
                        let mut k = 0;
                        while b + k < file.len() && file[a + k] == file[b + k] {
                            k += 1;
                        }
                        if b + k > span.end {
                            also_lost = Some(r + 1);
                        }
                        file.drain(a..b);
                    }
                    // Stray bytes before it: the record itself stays intact.
                    2 => {
                        let junk: Vec<u8> =
                            (0..v).map(|i| (i as u8).wrapping_mul(37) ^ 0xA5).collect();
                        file.splice(span.start..span.start, junk);
                        lost_r = false;
                    }
                    // Its length replaced by another, with a valid CRC.
                    _ => {
                        let len = v.to_le_bytes();
                        file[span.start..span.start + 8].copy_from_slice(&len);
                        file[span.start + 8..span.start + 12]
                            .copy_from_slice(&masked_crc32c(&len).to_le_bytes());
                        lost_r = v != records[r].len() as u64;
                    }
                }
                let len = file.len() as u64;
                let mut reader = RecordReader::new(std::io::Cursor::new(file), len, "fuzz".into());
                let mut got = Vec::new();
                while let Some(item) = reader.next_item().unwrap() {
                    if let Item::Record(rec) = item {
                        got.push(rec.data);
                    }
                }
                let want: Vec<Vec<u8>> = records
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| (*i != r || !lost_r) && Some(*i) != also_lost)
                    .map(|(_, x)| x.clone())
                    .collect();
                // The damaged record may survive (a flip in a way that cancels, a cut of
                // nothing): everything wanted must be there, and only written records.
                let mut it = got.iter();
                for w in &want {
                    prop_assert!(it.any(|g| g == w), "lost an intact record");
                }
                for g in &got {
                    prop_assert!(records.contains(g), "a record that was never written");
                }
                Ok(())
            },
        )
        .unwrap();
}

/// The first record of every fixture build and the sample, with its build's schema.
fn first_records() -> Vec<(Schema, Vec<u8>)> {
    util::fixture_builds()
        .iter()
        .chain([("sample", util::sample_build())].iter())
        .map(|(_, dir)| {
            let build = Build::open(dir).unwrap();
            let rec = fixture_records(dir, 1).remove(0);
            (build.schema.clone(), rec)
        })
        .collect()
}

/// Where a fuzzed record claims to come from.
fn fuzz_source() -> SourceRef {
    SourceRef {
        dataset: "fuzz".into(),
        version: "1".into(),
        split: "train".into(),
        shard: "fuzz-train.tfrecord-00000-of-00001".into(),
        shard_index: 0,
        record_index: 0,
        offset: 0,
        index_in_split: 0,
    }
}

#[test]
fn mutated_fixture_records_decode_or_fail_cleanly() {
    let inputs = first_records();
    let source = fuzz_source();
    runner(2)
        .run(
            &(0..inputs.len(), proptest::collection::vec(edit(), 1..6)),
            |(which, edits)| {
                let (schema, rec) = &inputs[which];
                let mut data = rec.clone();
                apply(&mut data, &edits);
                let raw = RawEpisode {
                    source: source.clone(),
                    file: PathBuf::from("fuzz"),
                    crc: masked_crc32c(&data),
                    data,
                };
                if let Ok(ep) = tfds::decode_episode(schema, raw) {
                    // Whatever decoded: its frames go through the decoders too.
                    let mut px = Vec::new();
                    for col in ep.views() {
                        for t in 0..ep.num_steps.min(3) {
                            if let Some(b) = col.bytes_step(t) {
                                let _ =
                                    openx_sound::transform::frames::decode_rgb8_into(b, &mut px);
                                let _ = openx_sound::model::ImageFormat::sniff(b).is_complete(b);
                            }
                        }
                    }
                    let _ = ep.instruction();
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn a_skim_of_a_mutated_record_agrees_with_its_full_read() {
    use openx_sound::pipeline::records::Skim;
    use openx_sound::source::skim::{Skimmed, Walker};
    // Mutated records framed with valid CRCs, so only the Example is damaged: the walk
    // never panics, and whenever the full read decodes the record and the walk reads it,
    // both see the same step count, identity and instruction.
    let inputs: Vec<(Schema, Skim, Vec<u8>)> = first_records()
        .into_iter()
        .map(|(schema, rec)| {
            let skim = Skim::new(&schema).unwrap();
            (schema, skim, rec)
        })
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("fuzz-train.tfrecord-00000-of-00001");
    runner(2)
        .run(
            &(0..inputs.len(), proptest::collection::vec(edit(), 1..6)),
            |(which, edits)| {
                let (schema, skim, rec) = &inputs[which];
                let mut data = rec.clone();
                apply(&mut data, &edits);
                let mut f = std::fs::File::create(&path).unwrap();
                write_record(&mut f, &data).unwrap();
                drop(f);
                let mut w = Walker::open(&path, 1 << 30).unwrap();
                let walked = w.next(&|k| skim.keeps(k)).unwrap();
                let raw = RawEpisode {
                    source: fuzz_source(),
                    file: path.clone(),
                    crc: masked_crc32c(&data),
                    data,
                };
                let (Ok(full), Some(Skimmed::Features(sk))) =
                    (tfds::decode_episode(schema, raw), walked)
                else {
                    return Ok(());
                };
                assert_eq!(sk.crc, full_crc(&path));
                match tfds::decode_skimmed(
                    &skim.schema,
                    fuzz_source(),
                    path.clone(),
                    sk.kept,
                    skim.naming,
                ) {
                    Ok(Some(ep)) => {
                        prop_assert_eq!(ep.num_steps, full.num_steps);
                        prop_assert_eq!(&ep.identity, &full.identity);
                        prop_assert_eq!(ep.instruction(), full.instruction());
                    }
                    Ok(None) => {}
                    Err(e) => prop_assert!(false, "the full read decoded, the skim did not: {e}"),
                }
                Ok(())
            },
        )
        .unwrap();
}

/// The stored data CRC of the one record in `path`.
fn full_crc(path: &Path) -> u32 {
    let mut r = RecordReader::open(path).unwrap();
    match r.next_item().unwrap() {
        Some(Item::Record(rec)) => rec.crc,
        other => panic!("{other:?}"),
    }
}

#[test]
fn mutated_frames_decode_or_fail_cleanly() {
    let frames: Vec<Vec<u8>> = util::fixture_builds()
        .iter()
        .map(|(_, dir)| {
            let build = Build::open(dir).unwrap();
            let (eps, _) = tfds::read_all(&build, &[]).unwrap();
            let ep = &eps[0];
            let col = ep.views().next().unwrap();
            col.bytes_step(0).unwrap().to_vec()
        })
        .collect();
    runner(2)
        .run(
            &(0..frames.len(), proptest::collection::vec(edit(), 1..5)),
            |(which, edits)| {
                let mut b = frames[which].clone();
                apply(&mut b, &edits);
                let mut px = Vec::new();
                if let Ok((w, h)) = openx_sound::transform::frames::decode_rgb8_into(&b, &mut px) {
                    prop_assert_eq!(px.len(), w as usize * h as usize * 3);
                }
                let _ =
                    openx_sound::transform::frames::decode(&b, openx_sound::model::DType::Uint8);
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn mutated_features_json_parses_or_fails_cleanly() {
    let docs: Vec<Value> = util::fixture_builds()
        .iter()
        .map(|(_, dir)| {
            serde_json::from_slice(&std::fs::read(dir.join("features.json")).unwrap()).unwrap()
        })
        .collect();
    runner(4)
        .run(
            &(0..docs.len(), proptest::collection::vec(json_edit(), 1..4)),
            |(which, edits)| {
                let mut doc = docs[which].clone();
                apply_json(&mut doc, &edits);
                let _ = Schema::from_json(&doc);
                Ok(())
            },
        )
        .unwrap();
}

/// A build folder whose metadata file `name` is `doc`, the rest linked to the fixture's.
fn build_with(src: &Path, name: &str, doc: &[u8]) -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        if e.file_name() != name {
            std::os::unix::fs::symlink(e.path(), tmp.path().join(e.file_name())).unwrap();
        }
    }
    std::fs::write(tmp.path().join(name), doc).unwrap();
    tmp
}

#[test]
fn mutated_dataset_info_opens_and_reads_or_fails_cleanly() {
    let builds = util::fixture_builds();
    let docs: Vec<Value> = builds
        .iter()
        .map(|(_, dir)| {
            serde_json::from_slice(&std::fs::read(dir.join("dataset_info.json")).unwrap()).unwrap()
        })
        .collect();
    runner(1)
        .run(
            &(0..docs.len(), proptest::collection::vec(json_edit(), 1..4)),
            |(which, edits)| {
                let mut doc = docs[which].clone();
                apply_json(&mut doc, &edits);
                let tmp = build_with(
                    &builds[which].1,
                    "dataset_info.json",
                    &serde_json::to_vec(&doc).unwrap(),
                );
                if let Ok(build) = Build::open(tmp.path()) {
                    // Whatever opened is read, a few records, with its (mutated) shard list.
                    if let Ok(stream) = RecordStream::new(&build, &[]) {
                        for raw in stream.take(3).flatten() {
                            let _ = tfds::decode_episode(&build.schema, raw);
                        }
                    }
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn mutated_manifests_parse_or_fail_cleanly() {
    let texts: Vec<String> = ["manifests/demo.yaml", "manifests/oxe_subset.example.yaml"]
        .iter()
        .map(|p| std::fs::read_to_string(util::repo().join(p)).unwrap())
        .collect();
    let path = util::repo().join("manifests/fuzz.yaml");
    runner(4)
        .run(
            &(0..texts.len(), proptest::collection::vec(edit(), 1..5)),
            |(which, edits)| {
                let mut b = texts[which].clone().into_bytes();
                apply(&mut b, &edits);
                let text = String::from_utf8_lossy(&b);
                let _ = Manifest::parse(&text, &path);
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn mutated_pack_json_loads_or_fails_cleanly() {
    let packs: Vec<PathBuf> = [
        "pipelines/reference",
        "tests/data/packs/iterative-linear",
        "tests/data/packs/nan-above-4hz",
        "tests/data/packs/mmaudio-twin",
    ]
    .iter()
    .map(|p| util::repo().join(p))
    .collect();
    let docs: Vec<Value> = packs
        .iter()
        .map(|d| serde_json::from_slice(&std::fs::read(d.join("pack.json")).unwrap()).unwrap())
        .collect();
    runner(1)
        .run(
            &(0..docs.len(), proptest::collection::vec(json_edit(), 1..3)),
            |(which, edits)| {
                let mut doc = docs[which].clone();
                apply_json(&mut doc, &edits);
                // Copied, not linked: a pack's files must lie inside its folder.
                let tmp = copy_with(
                    &packs[which],
                    "pack.json",
                    &serde_json::to_vec(&doc).unwrap(),
                );
                if let Ok(pack) = Pack::load(tmp.path()) {
                    // A pack that loads must give its window layout and sizes without
                    // overflow or a division by zero.
                    let _ = pack.manifest.check();
                    let _ = pack
                        .manifest
                        .batch
                        .size(openx_sound::transform::pack::Provider::Cpu);
                    if let Ok(layout) = openx_sound::transform::synth::WindowLayout::for_pack(&pack)
                    {
                        for samples in [0, 1, layout.window_samples, usize::MAX / 2] {
                            let _ = layout.windows_for(samples);
                        }
                        // Window lengths for episode sizes a record can hold.
                        for samples in [0, 1, layout.window_samples, 10 * layout.window_samples] {
                            let lens = layout.lengths(samples);
                            assert!(lens.iter().all(|&l| l <= layout.window_samples));
                        }
                    }
                }
                Ok(())
            },
        )
        .unwrap();
}

/// A folder holding `src`'s files (hard links for files, so a tree stays inside the folder
/// and costs no copy) with `name` replaced by `doc`.
fn copy_with(src: &Path, name: &str, doc: &[u8]) -> tempfile::TempDir {
    fn link(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            let t = to.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                link(&e.path(), &t);
            } else if std::fs::hard_link(e.path(), &t).is_err() {
                std::fs::copy(e.path(), &t).unwrap();
            }
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    link(src, tmp.path());
    let _ = std::fs::remove_file(tmp.path().join(name));
    std::fs::write(tmp.path().join(name), doc).unwrap();
    tmp
}

#[test]
fn mutated_dataset_json_reads_or_fails_cleanly_and_never_names_a_folder_outside() {
    use openx_sound::loader::Dataset;
    use openx_sound::sink::dataset::DatasetManifest;
    let built = crate::hostile::built();
    let doc: Value =
        serde_json::from_slice(&std::fs::read(built.join("dataset.json")).unwrap()).unwrap();
    runner(1)
        .run(&proptest::collection::vec(json_edit(), 1..4), |edits| {
            let mut d = doc.clone();
            apply_json(&mut d, &edits);
            let tmp = copy_with(built, "dataset.json", &serde_json::to_vec(&d).unwrap());
            if let Ok(m) = DatasetManifest::read(tmp.path()) {
                // What an export would make a folder of is one plain name.
                for ds in &m.datasets {
                    assert!(
                        openx_sound::paths::safe_name(&ds.name).is_ok(),
                        "{:?}",
                        ds.name
                    );
                }
                let ds = Dataset::of(tmp.path(), m);
                for e in ds.episodes().to_vec().iter().take(3) {
                    if let Ok(ep) = ds.episode(e.episode_index) {
                        assert_eq!(ep.steps.num_rows() as u64, e.num_steps);
                        assert_eq!(ep.audio.len() as u64, e.num_samples);
                    }
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn mutated_sync_model_json_loads_or_fails_cleanly() {
    use openx_sound::transform::sync_model::SyncModel;
    let src = util::repo().join("tests/data/packs/sync-twin");
    let doc: Value =
        serde_json::from_slice(&std::fs::read(src.join("sync-model.json")).unwrap()).unwrap();
    runner(1)
        .run(&proptest::collection::vec(json_edit(), 1..3), |edits| {
            let mut d = doc.clone();
            apply_json(&mut d, &edits);
            let tmp = copy_with(&src, "sync-model.json", &serde_json::to_vec(&d).unwrap());
            if let Ok(m) = SyncModel::load(tmp.path()) {
                assert!(m.window_s() > 0.0);
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn mutated_cache_records_are_accepted_only_as_written() {
    let meta = remote::Meta {
        size: 1234,
        etag: Some("\"abc\"".into()),
    };
    let (url, sha, key) = ("https://h/x/f.tfrecord", "ab".repeat(32), [7u8; 32]);
    let good = remote::record_for(url, &meta, &sha, &key);
    assert_eq!(
        remote::record_accepts(&good, url, &meta, &key).as_deref(),
        Some(sha.as_str())
    );
    // Another key (a record planted by whoever cannot read this cache's key) is refused.
    assert!(remote::record_accepts(&good, url, &meta, &[8u8; 32]).is_none());
    let doc: Value = serde_json::from_slice(&good).unwrap();
    runner(2)
        .run(
            &(
                proptest::collection::vec(json_edit(), 1..3),
                proptest::collection::vec(edit(), 0..3),
            ),
            |(edits, bytes)| {
                let mut d = doc.clone();
                apply_json(&mut d, &edits);
                let mut b = serde_json::to_vec(&d).unwrap();
                apply(&mut b, &bytes);
                if let Some(s) = remote::record_accepts(&b, url, &meta, &key) {
                    // Only a record equal in every field to the one written is accepted.
                    let back: Value = serde_json::from_slice(&b).unwrap();
                    assert_eq!(back, doc, "accepted {}", String::from_utf8_lossy(&b));
                    assert_eq!(s, sha);
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn json_edits_reach_every_node() {
    // The mutator itself: each node index edits a distinct node, so the runs above explore
    // the whole document rather than its first key.
    let doc = serde_json::json!({"a": [1, 2, {"b": 3}], "c": "x"});
    let mut seen = std::collections::BTreeSet::new();
    for k in 0..6 {
        let mut d = doc.clone();
        apply_json(&mut d, &[(k, 1)]);
        assert_ne!(d, doc, "node {k}");
        seen.insert(d.to_string());
    }
    assert_eq!(seen.len(), 6);
}

/// A filled sheet and a Label Studio export of the shared audit: the seeds of the scoring
/// targets (what annotators send back).
fn filled_answers(dir: &Path) -> (Key, Vec<u8>, Value) {
    let key_path = crate::audit::shared_audit().join("key.json");
    let key = Key::read(&key_path).unwrap();
    let csv = crate::audit::filled_sheet(dir, 0, &|i| {
        if i.control.is_some() {
            ("no", "yes")
        } else {
            ("yes", "no")
        }
    });
    let tasks: Vec<Value> = serde_json::from_slice(
        &std::fs::read(crate::audit::shared_audit().join("label-studio/tasks.json")).unwrap(),
    )
    .unwrap();
    let export: Vec<Value> = tasks
        .iter()
        .map(|t| {
            let choice = |f: &str, s: &str| serde_json::json!({"from_name": f, "to_name": "video", "type": "choices", "value": {"choices": [s]}});
            serde_json::json!({"id": 1, "data": t["data"], "annotations": [{
                "completed_by": 1,
                "was_cancelled": false,
                "result": [choice("synchronized", "yes"), choice("relevant", "no"),
                    {"from_name": "notes", "to_name": "video", "type": "textarea", "value": {"text": ["ok"]}}]
            }]})
        })
        .collect();
    (key, std::fs::read(csv).unwrap(), Value::Array(export))
}

#[test]
fn mutated_sheets_and_label_studio_exports_score_or_fail_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let (key, csv, export) = filled_answers(tmp.path());
    let sheet = tmp.path().join("annotator.csv");
    let ls = tmp.path().join("export.json");
    // The unmutated seeds read, so the targets start from inputs that pass.
    std::fs::write(&sheet, &csv).unwrap();
    std::fs::write(&ls, serde_json::to_vec(&export).unwrap()).unwrap();
    answers::read_csv(&key, &sheet).unwrap();
    answers::read_label_studio(&key, &ls).unwrap();
    runner(1)
        .run(&proptest::collection::vec(edit(), 1..6), |edits| {
            let mut b = csv.clone();
            apply(&mut b, &edits);
            std::fs::write(&sheet, &b).unwrap();
            if let Ok(s) = answers::read_csv(&key, &sheet) {
                // Whatever reads is scored, alone: a sheet that reads must score.
                let _ = score::score(&key, std::slice::from_ref(&s));
            }
            Ok(())
        })
        .unwrap();
    runner(1)
        .run(&proptest::collection::vec(json_edit(), 1..5), |edits| {
            let mut doc = export.clone();
            apply_json(&mut doc, &edits);
            std::fs::write(&ls, serde_json::to_vec(&doc).unwrap()).unwrap();
            if let Ok(sheets) = answers::read_label_studio(&key, &ls) {
                let _ = score::score(&key, &sheets);
            }
            Ok(())
        })
        .unwrap();
}

/// How the fuzz server spoils the first answer to a ranged GET (the retries get honest ones).
#[derive(Debug, Clone)]
struct Spoilt {
    status: u16,
    /// Content-Length: right (0), missing (1), one short (2), one long (3), huge (4), junk (5).
    length: u8,
    /// Content-Range: right (0), missing (1), shifted (2), wrong total (3), junk (4).
    range: u8,
    /// Body: exact (0), cut in half (1), extra bytes after (2), none (3).
    body: u8,
    /// ETag: right (0), another (1), missing (2).
    etag: u8,
    /// A junk header line (non-UTF-8, no colon).
    junk: bool,
    /// Every answer spoilt, not only the first (never with a status the store retries
    /// itself with backoff: those cases would take seconds each).
    every: bool,
}

fn spoilt() -> impl Strategy<Value = Spoilt> {
    (
        prop_oneof![
            Just(200u16),
            Just(206),
            Just(302),
            Just(404),
            Just(412),
            Just(416),
            Just(500),
            Just(503),
            100u16..600
        ],
        0u8..6,
        0u8..5,
        0u8..4,
        0u8..3,
        any::<bool>(),
        any::<bool>(),
    )
        .prop_map(|(status, length, range, body, etag, junk, every)| Spoilt {
            status,
            length,
            range,
            body,
            etag,
            junk,
            every: every && !(status >= 500 || status == 429 || status == 408),
        })
}

/// A one-object HTTP server on 127.0.0.1 answering ranged GETs, the next one spoilt as
/// `next` says; every connection is closed after one answer.
struct RangeServer {
    port: u16,
    next: std::sync::Arc<std::sync::Mutex<Option<Spoilt>>>,
}

const OBJECT_ETAG: &str = "\"fuzz-etag\"";

fn range_server(object: std::sync::Arc<Vec<u8>>) -> RangeServer {
    use std::io::{BufRead, BufReader, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let next: std::sync::Arc<std::sync::Mutex<Option<Spoilt>>> = Default::default();
    let spoil = next.clone();
    std::thread::spawn(move || {
        for conn in listener.incoming().flatten() {
            let mut reader = BufReader::new(conn.try_clone().unwrap());
            let mut range = None;
            let mut line = String::new();
            while reader.read_line(&mut line).is_ok_and(|n| n > 0) {
                if line == "\r\n" {
                    break;
                }
                if let Some(v) = line.to_ascii_lowercase().strip_prefix("range: bytes=") {
                    let (a, b) = v.trim().split_once('-').unwrap_or(("0", ""));
                    range = Some((
                        a.parse::<usize>().unwrap_or(0),
                        b.parse::<usize>().map_or(object.len(), |b| b + 1),
                    ));
                }
                line.clear();
            }
            let (start, end) = range.unwrap_or((0, object.len()));
            let end = end.min(object.len());
            let start = start.min(end);
            let s = {
                let mut next = spoil.lock().unwrap();
                match &*next {
                    Some(s) if s.every => Some(s.clone()),
                    _ => next.take(),
                }
            };
            let mut out = Vec::new();
            let body = &object[start..end];
            let n = body.len();
            let total = object.len();
            match &s {
                None => {
                    out.extend(format!("HTTP/1.1 206 Partial Content\r\nContent-Length: {n}\r\nContent-Range: bytes {start}-{}/{total}\r\nETag: {OBJECT_ETAG}\r\nConnection: close\r\n\r\n", end - 1).bytes());
                    out.extend_from_slice(body);
                }
                Some(s) => {
                    out.extend(format!("HTTP/1.1 {} X\r\n", s.status).bytes());
                    if s.status == 302 {
                        out.extend(format!("Location: http://127.0.0.1:{port}/object\r\n").bytes());
                    }
                    match s.length {
                        0 => out.extend(format!("Content-Length: {n}\r\n").bytes()),
                        1 => {}
                        2 => out
                            .extend(format!("Content-Length: {}\r\n", n.saturating_sub(1)).bytes()),
                        3 => out.extend(format!("Content-Length: {}\r\n", n + 1).bytes()),
                        4 => out.extend(b"Content-Length: 1099511627776\r\n"),
                        _ => out.extend(b"Content-Length: twelve\r\n"),
                    }
                    match s.range {
                        0 => out.extend(
                            format!("Content-Range: bytes {start}-{}/{total}\r\n", end - 1).bytes(),
                        ),
                        1 => {}
                        2 => out.extend(
                            format!("Content-Range: bytes {}-{}/{total}\r\n", start + 1, end)
                                .bytes(),
                        ),
                        3 => out.extend(
                            format!("Content-Range: bytes {start}-{}/{}\r\n", end - 1, total * 2)
                                .bytes(),
                        ),
                        _ => out.extend(b"Content-Range: bytes x-y/z\r\n"),
                    }
                    match s.etag {
                        0 => out.extend(format!("ETag: {OBJECT_ETAG}\r\n").bytes()),
                        1 => out.extend(b"ETag: \"other\"\r\n"),
                        _ => {}
                    }
                    if s.junk {
                        out.extend(b"\xff\xfe junk line\r\n");
                    }
                    out.extend(b"Connection: close\r\n\r\n");
                    match s.body {
                        0 => out.extend_from_slice(body),
                        1 => out.extend_from_slice(&body[..n / 2]),
                        2 => {
                            out.extend_from_slice(body);
                            out.extend(std::iter::repeat_n(0u8, 4096));
                        }
                        _ => {}
                    }
                }
            }
            let mut conn = conn;
            let _ = conn.write_all(&out);
            let _ = conn.shutdown(std::net::Shutdown::Both);
        }
    });
    RangeServer { port, next }
}

#[test]
fn a_ranged_read_from_a_misbehaving_server_is_exact_or_an_error() {
    let object: Vec<u8> = (0..256 * 1024u32)
        .map(|i| i.wrapping_mul(2654435761) as u8)
        .collect();
    let object = std::sync::Arc::new(object);
    let server = range_server(object.clone());
    let path = PathBuf::from(format!("http://127.0.0.1:{}/object", server.port));
    let meta = remote::Meta {
        size: object.len() as u64,
        etag: Some(OBJECT_ETAG.into()),
    };
    // Honest answers read exactly.
    let got = remote::read_range(&path, &meta, 1000..5000).unwrap();
    assert_eq!(&got[..], &object[1000..5000]);
    let accepted = std::cell::Cell::new(0);
    let refused = std::cell::Cell::new(0);
    // Each case waits out at least one retry's backoff: fewer cases than the other targets.
    runner_of(base_cases() / 10)
        .run(
            &(spoilt(), 0usize..200_000, 1usize..60_000),
            |(s, at, len)| {
                let range = at as u64..(at + len).min(object.len()) as u64;
                *server.next.lock().unwrap() = Some(s.clone());
                let (tx, rx) = std::sync::mpsc::channel();
                let (p, m, r) = (path.clone(), meta.clone(), range.clone());
                std::thread::spawn(move || {
                    let _ = tx.send(remote::read_range(&p, &m, r));
                });
                let got = rx
                    .recv_timeout(std::time::Duration::from_secs(60))
                    .unwrap_or_else(|_| panic!("{s:?}: the read did not end in 60 s"));
                match got {
                    Ok(b) => {
                        accepted.set(accepted.get() + 1);
                        prop_assert!(
                            b[..] == object[range.start as usize..range.end as usize],
                            "{s:?}: accepted bytes that are not the range asked"
                        );
                    }
                    Err(e) => {
                        refused.set(refused.get() + 1);
                        prop_assert!(!e.to_string().is_empty());
                    }
                }
                Ok(())
            },
        )
        .unwrap();
    eprintln!(
        "range reader: {} reads exact, {} refused with an error",
        accepted.get(),
        refused.get()
    );
    assert!(accepted.get() > 0 && refused.get() > 0);
}
