use std::collections::BTreeMap;

use openx_sound::error::{EpisodeErrorKind, Error};
use openx_sound::source::example;
use openx_sound::source::tfds::{self, Build, Skip};
use openx_sound::source::tfrecord::{write_record, Item, RecordError, RecordReader};

use crate::util;

fn ds_a_copy() -> (tempfile::TempDir, std::path::PathBuf) {
    util::copy_build(&util::fixtures().join("ds_a/1.0.0"))
}

const SHARD0: &str = "ds_a-train.tfrecord-00000-of-00002";
const SHARD1: &str = "ds_a-train.tfrecord-00001-of-00002";

/// Byte offsets of the records of a shard.
fn offsets(path: &std::path::Path) -> Vec<(u64, usize)> {
    let mut r = RecordReader::open(path).unwrap();
    let mut v = Vec::new();
    while let Some(Item::Record(rec)) = r.next_item().unwrap() {
        v.push((rec.offset, rec.data.len()));
    }
    v
}

fn episode_errors(skipped: &[Skip]) -> Vec<&openx_sound::error::EpisodeError> {
    skipped
        .iter()
        .filter_map(|s| {
            if let Skip::Episode(e) = s {
                Some(e.as_ref())
            } else {
                None
            }
        })
        .collect()
}

#[test]
fn flipped_data_byte_skips_exactly_that_episode() {
    let (_tmp, dir) = ds_a_copy();
    let shard = dir.join(SHARD0);
    let offs = offsets(&shard);
    let mut bytes = std::fs::read(&shard).unwrap();
    let (off, len) = offs[1];
    bytes[(off + 12) as usize + len / 2] ^= 0x20;
    std::fs::write(&shard, bytes).unwrap();
    let build = Build::open(&dir).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert_eq!(episodes.len(), 5);
    let errs = episode_errors(&skipped);
    assert_eq!(errs.len(), 1);
    let e = errs[0];
    assert_eq!(
        (e.record_index, e.offset, e.shard.as_str()),
        (1, off, SHARD0)
    );
    assert!(matches!(
        e.kind,
        EpisodeErrorKind::Record(RecordError::DataCrc { .. })
    ));
    let msg = e.to_string();
    assert!(
        msg.contains("data CRC")
            && msg.contains(&format!("byte offset {off}"))
            && msg.contains(SHARD0),
        "{msg}"
    );
    // The neighbours in the same shard are intact.
    assert!(episodes
        .iter()
        .any(|x| x.source.shard == SHARD0 && x.source.record_index == 2));
}

#[test]
fn flipped_length_byte_resyncs_and_keeps_the_rest() {
    let (_tmp, dir) = ds_a_copy();
    let shard = dir.join(SHARD0);
    let offs = offsets(&shard);
    let mut bytes = std::fs::read(&shard).unwrap();
    bytes[offs[1].0 as usize + 2] ^= 0x01;
    std::fs::write(&shard, bytes).unwrap();
    let build = Build::open(&dir).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert_eq!(episodes.len(), 5, "{skipped:?}");
    let errs = episode_errors(&skipped);
    assert!(
        matches!(
            errs[0].kind,
            EpisodeErrorKind::Record(RecordError::LengthCrc { .. })
        ),
        "{}",
        errs[0]
    );
    assert!(errs[0].to_string().contains("length CRC"));
    // The record after the bad one is found again at its true offset.
    let third = episodes
        .iter()
        .find(|x| x.source.shard == SHARD0 && x.source.offset == offs[2].0)
        .unwrap();
    assert_eq!(third.source.record_index, 2);
}

#[test]
fn truncated_shard_loses_only_its_last_episode() {
    let (_tmp, dir) = ds_a_copy();
    let shard = dir.join(SHARD1);
    let len = std::fs::metadata(&shard).unwrap().len();
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(&shard)
        .unwrap();
    f.set_len(len - 100).unwrap();
    let build = Build::open(&dir).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert_eq!(episodes.len(), 5);
    let errs = episode_errors(&skipped);
    assert!(
        matches!(
            errs[0].kind,
            EpisodeErrorKind::Record(RecordError::PastEnd { .. })
        ),
        "{}",
        errs[0]
    );
    assert!(errs[0].to_string().contains("truncated"));
}

#[test]
fn missing_shard_is_reported_and_the_other_shard_reads() {
    let (_tmp, dir) = ds_a_copy();
    std::fs::remove_file(dir.join(SHARD1)).unwrap();
    let build = Build::open(&dir).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert_eq!(episodes.len(), 3);
    let Skip::Shard(s) = &skipped[0] else {
        panic!("{skipped:?}")
    };
    assert_eq!(s.index, 1);
    assert!(
        s.to_string().contains("3 episodes are skipped") && s.to_string().contains(SHARD1),
        "{s}"
    );
}

#[test]
fn malformed_features_json_names_file_and_position() {
    let (_tmp, dir) = ds_a_copy();
    let p = dir.join("features.json");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(
        &p,
        text.replacen("\"featuresDict\": {", "\"featuresDict\": {,", 1),
    )
    .unwrap();
    let e = Build::open(&dir).unwrap_err();
    let Error::Json { line, path, .. } = &e else {
        panic!("{e}")
    };
    assert_eq!(*line, 2);
    assert!(path.ends_with("features.json"));
    // And a dataset_info.json with a bad shardLengths entry.
    let (_tmp2, dir2) = ds_a_copy();
    let p = dir2.join("dataset_info.json");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, text.replacen("\"3\"", "\"three\"", 1)).unwrap();
    let e = Build::open(&dir2).unwrap_err().to_string();
    assert!(
        e.contains("shardLengths") && e.contains("dataset_info.json"),
        "{e}"
    );
}

#[test]
fn declared_but_absent_feature_names_the_key() {
    let (_tmp, dir) = ds_a_copy();
    let p = dir.join("features.json");
    let mut j: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    j["featuresDict"]["features"]["episode_metadata"]["featuresDict"]["features"]["operator"] = serde_json::json!({"pythonClassName": "tensorflow_datasets.core.features.text_feature.Text", "text": {}});
    std::fs::write(&p, serde_json::to_vec(&j).unwrap()).unwrap();
    let build = Build::open(&dir).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert!(episodes.is_empty());
    let errs = episode_errors(&skipped);
    assert_eq!(errs.len(), 6);
    assert_eq!(
        errs[0].kind,
        EpisodeErrorKind::MissingFeature {
            key: "episode_metadata/operator".into()
        }
    );
    assert!(
        errs[0]
            .to_string()
            .contains("/data/raw/ds_a/train/episode_005.npy"),
        "{}",
        errs[0]
    );
}

#[test]
fn inconsistent_step_lengths_name_both_keys() {
    let (_tmp, dir) = ds_a_copy();
    let shard = dir.join(SHARD0);
    let mut r = RecordReader::open(&shard).unwrap();
    let mut records = Vec::new();
    while let Some(Item::Record(rec)) = r.next_item().unwrap() {
        records.push(rec.data);
    }
    // Drop the last step of `steps/action` in record 0 only.
    let mut m: BTreeMap<String, example::Feature> =
        example::parse(records[0].clone().into()).unwrap();
    if let Some(example::Kind::FloatList(f)) = &mut m.get_mut("steps/action").unwrap().kind {
        f.value.truncate(f.value.len() - 7);
    }
    records[0] = example::serialize(m);
    let mut out = Vec::new();
    for rec in &records {
        write_record(&mut out, rec).unwrap();
    }
    std::fs::write(&shard, out).unwrap();
    let build = Build::open(&dir).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert_eq!(episodes.len(), 5);
    let errs = episode_errors(&skipped);
    let EpisodeErrorKind::InconsistentSteps {
        key_a,
        steps_a,
        key_b,
        steps_b,
    } = &errs[0].kind
    else {
        panic!("{}", errs[0])
    };
    assert_eq!((key_a.as_str(), *steps_a), ("steps/action", 59));
    assert_eq!(*steps_b, 60);
    assert!(key_b.starts_with("steps/"));
}

#[test]
fn directory_with_several_builds_is_refused_with_the_list() {
    let e = tfds::resolve_one(&util::fixtures())
        .unwrap_err()
        .to_string();
    assert!(e.contains("holds 4 TFDS builds"), "{e}");
    assert!(
        e.contains("ds_b/1.0.0") && e.contains("bridge_dataset/1.0.0"),
        "{e}"
    );
    // A dataset folder above its single version resolves to it.
    let one = tfds::resolve_one(&util::fixtures().join("ds_a")).unwrap();
    assert!(one.ends_with("ds_a/1.0.0"));
}

#[test]
fn cli_reports_corrupt_episode_and_exits_1() {
    let (_tmp, dir) = ds_a_copy();
    let shard = dir.join(SHARD0);
    let offs = offsets(&shard);
    let mut bytes = std::fs::read(&shard).unwrap();
    bytes[(offs[0].0 + 12 + 100) as usize] ^= 0xff;
    std::fs::write(&shard, bytes).unwrap();
    let (code, out, _) = util::run(&["inspect", dir.to_str().unwrap(), "--control-hz", "10", "-q"]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("5 read, 1 SKIPPED"), "{out}");
    assert!(out.contains("data CRC mismatch at byte offset 0"), "{out}");
}

/// Deterministic xorshift, so a failing mutation can be replayed by its number.
struct Rng(u64);
impl Rng {
    fn below(&mut self, n: usize) -> usize {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 % n.max(1) as u64) as usize
    }
}

#[test]
fn mutated_records_of_every_fixture_never_panic_the_decoders() {
    // A record whose framing CRC is intact but whose Example is damaged (a writer bug, a
    // flipped bit before the CRC was taken) must come back as an error or an episode, and
    // its frames as errors or pixels: never a panic. Mutations: byte flips anywhere, bytes
    // in the first 1 KB (keys, tags, lengths), truncations and spliced copies.
    let fx = util::fixtures();
    let builds = [
        (fx.join("octo_bridge_debug/bridge_dataset/1.0.0"), 400),
        (fx.join("tfds_bridge_dummy/bridge/1.0.0"), 200),
        (fx.join("ds_b/1.0.0"), 40),
        (fx.join("ds_a/1.0.0"), 40),
    ];
    let (mut episodes, mut refused, mut frames_ok, mut frames_bad) = (0, 0, 0, 0);
    for (dir, mutations) in builds {
        let build = Build::open(&dir).unwrap();
        let raw = tfds::RecordStream::new(&build, &[])
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        for m in 0..mutations {
            let mut data = raw.data.clone();
            let n = data.len();
            match m % 4 {
                0 => {
                    let i = rng.below(n);
                    data[i] ^= 1 << rng.below(8);
                }
                1 => {
                    let i = rng.below(n.min(1024));
                    data[i] = rng.below(256) as u8;
                }
                2 => data.truncate(rng.below(n)),
                _ => {
                    let (a, len) = (rng.below(n), rng.below(64));
                    let piece: Vec<u8> = data[a..(a + len).min(n)].to_vec();
                    let at = rng.below(n);
                    data.splice(at..at, piece);
                }
            }
            let mutated = tfds::RawEpisode {
                data,
                ..raw.clone()
            };
            let decoded = std::panic::catch_unwind(|| tfds::decode_episode(&build.schema, mutated))
                .unwrap_or_else(|_| panic!("{}: mutation {m} panicked the decoder", dir.display()));
            let Ok(ep) = decoded else {
                refused += 1;
                continue;
            };
            episodes += 1;
            for view in ep.views() {
                for t in 0..ep.num_steps {
                    let Some(bytes) = view.bytes_step(t) else {
                        continue;
                    };
                    let r = std::panic::catch_unwind(|| {
                        openx_sound::transform::frames::decode_rgb8_into(bytes, &mut Vec::new())
                    })
                    .unwrap_or_else(|_| {
                        panic!(
                            "{}: mutation {m} step {t} panicked the frame decoder",
                            dir.display()
                        )
                    });
                    if r.is_ok() {
                        frames_ok += 1;
                    } else {
                        frames_bad += 1;
                    }
                }
            }
        }
    }
    eprintln!(
        "{episodes} decoded, {refused} refused; frames {frames_ok} decoded, {frames_bad} refused"
    );
    // The mutations reached both outcomes of both decoders.
    assert!(
        episodes > 0 && refused > 0,
        "{episodes} decoded, {refused} refused"
    );
    assert!(
        frames_ok > 0 && frames_bad > 0,
        "{frames_ok} frames decoded, {frames_bad} refused"
    );
}
