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
            .contains("/data/raw/ds_a/train/episode_000.npy"),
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
    // ds_a's first episode has 44 steps.
    assert_eq!((key_a.as_str(), *steps_a), ("steps/action", 43));
    assert_eq!(*steps_b, 44);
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

/// Runs the CLI with a watchdog: a command that would wait forever (a FIFO) fails the test.
fn run_bounded(args: &[&str], secs: u64) -> (i32, String, String) {
    let mut child = util::bin()
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            child.kill().ok();
            panic!("{args:?} still running after {secs} s");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// Rewrites `dataset_info.json` of a copied build through `edit`.
fn edit_info(build: &std::path::Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let p = build.join("dataset_info.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
}

#[test]
fn a_dataset_name_that_is_not_one_folder_is_refused_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let long = "n".repeat(101);
    for name in ["../../escaped", "", "..", "a/b", ".hidden", long.as_str()] {
        let m = util::one_dataset_manifest(
            tmp.path(),
            "out",
            &util::sample_build(),
            &format!("    name: {name:?}\n"),
        );
        let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
        assert_eq!(code, 2, "{name:?}: {err}");
        assert!(
            err.contains("cannot be a folder of the output") && err.contains("subset.yaml:"),
            "{name:?}: {err}"
        );
        assert!(
            !tmp.path().join("out").exists(),
            "{name:?}: the output was created"
        );
        assert!(!tmp.path().join("escaped").exists());
    }
    // The same from dataset_info.json, with no name in the manifest.
    let (copy, build) = ds_a_copy();
    // (Its file names keep the real name, so the build opens and the name itself is judged.)
    edit_info(&build, |v| {
        v["name"] = "../../../escaped".into();
        v["splits"][0]["filepathTemplate"] = "ds_a-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}".into();
    });
    let m = util::one_dataset_manifest(copy.path(), "out", &build, "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("\"../../../escaped\"") && err.contains("path separator"),
        "{err}"
    );
    assert!(!copy.path().join("out").exists());
}

#[test]
fn an_output_that_is_not_this_tools_is_refused_and_left_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("mine");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("dataset.json"), b"my own file").unwrap();
    std::fs::write(out.join("notes.txt"), b"keep me").unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "mine", &util::sample_build(), "");
    for args in [vec!["build", "-q"], vec!["build", "-q", "--plan-only"]] {
        let mut a = args.clone();
        a.extend(["--manifest", m.to_str().unwrap()]);
        let (code, _, err) = util::run(&a);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains("not empty and holds no openx-sound build")
                && err.contains("dataset.json, notes.txt"),
            "{err}"
        );
    }
    let left: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into())
        .collect();
    assert_eq!(left.len(), 2, "{left:?}");
    assert_eq!(
        std::fs::read(out.join("dataset.json")).unwrap(),
        b"my own file"
    );
    // An output inside a source dataset's folder.
    let (copy, build) = ds_a_copy();
    let inside = build.join("out");
    let m = util::one_dataset_manifest(copy.path(), inside.to_str().unwrap(), &build, "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("inside the source dataset"), "{err}");
    assert!(!inside.exists());
}

#[test]
fn shard_paths_from_metadata_stay_inside_the_dataset_and_only_regular_files_are_read() {
    let (copy, build) = ds_a_copy();
    edit_info(&build, |v| {
        v["splits"][0]["filepathTemplate"] = "../../../../../../etc/passwd{SHARD_INDEX}".into()
    });
    let (code, _, err) = run_bounded(&["inspect", build.to_str().unwrap()], 30);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("not a file in the dataset's folder") && err.contains("dataset_info.json"),
        "{err}"
    );
    assert!(!err.contains("root:"), "bytes of the file leaked: {err}");
    drop(copy);
    // A FIFO where a shard should be: refused at once, the other shard still read.
    let (_copy, build) = ds_a_copy();
    let fifo = build.join(SHARD1);
    std::fs::remove_file(&fifo).unwrap();
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo reads the NUL-terminated path we own.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    let (code, stdout, err) = run_bounded(&["inspect", build.to_str().unwrap()], 30);
    assert_eq!(code, 1, "{stdout}{err}");
    assert!(stdout.contains("not a regular file"), "{stdout}");
    let m = util::one_dataset_manifest(_copy.path(), "out", &build, "");
    let (code, _, err) = run_bounded(&["build", "-q", "--manifest", m.to_str().unwrap()], 120);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("not a regular file"), "{err}");
}

#[test]
fn duplicate_splits_and_empty_shard_lists_are_said_not_silently_read() {
    let (copy, build) = ds_a_copy();
    edit_info(&build, |v| {
        let first = v["splits"][0].clone();
        v["splits"].as_array_mut().unwrap().push(first);
    });
    let (code, _, err) = util::run(&["inspect", build.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("split \"train\" is listed twice"), "{err}");
    drop(copy);
    let (copy, build) = ds_a_copy();
    edit_info(&build, |v| {
        v["splits"][0]["shardLengths"] = serde_json::json!([])
    });
    let (code, _, err) = util::run(&["inspect", build.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        err.contains("declares no shards") && err.contains("2 files named ds_a-train.*"),
        "{err}"
    );
    drop(copy);
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(
        tmp.path(),
        "out",
        &util::sample_build(),
        "    splits: [train, val, train]\n",
    );
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        err.contains("split \"train\" is listed twice") && err.contains("subset.yaml:"),
        "{err}"
    );
}

#[test]
fn implausible_control_rates_are_refused_at_planning_with_the_dataset_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    for rate in ["1e9", "0.001"] {
        let p = tmp.path().join("subset.yaml");
        std::fs::write(
            &p,
            format!(
                "version: 1\noutput: out\ndatasets:\n  - path: {}\n    control_hz: {rate}\n",
                util::sample_build().display()
            ),
        )
        .unwrap();
        let (code, _, err) = util::run(&["plan", "--manifest", p.to_str().unwrap()]);
        assert_eq!(code, 2, "{rate}: {err}");
        assert!(
            err.contains("outside the plausible 0.1 to 1000 Hz")
                && err.contains("oxs_tabletop")
                && err.contains("subset.yaml:5"),
            "{rate}: {err}"
        );
    }
}

#[test]
fn every_failed_plan_exits_2_cleanly_with_the_runtime_loading_beside_it() {
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(
        tmp.path(),
        "out",
        &util::sample_build(),
        "    splits: [nope]\n",
    );
    for _ in 0..30 {
        let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
        assert_eq!(
            code, 2,
            "a failed plan ended otherwise (signal = -1): {err}"
        );
        assert!(err.contains("split \"nope\""), "{err}");
    }
}

#[test]
fn a_rerun_removes_the_temp_files_a_killed_finalize_left() {
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let out = tmp.path().join("out");
    let stray = [
        out.join(".dataset.json.4242-1a2b3c.partial"),
        out.join(".report.html.4242-1a2b3c.partial"),
        out.join("reports/.run-worker-000.json.4242-1a2b3c.partial"),
    ];
    for s in &stray {
        std::fs::write(s, b"half").unwrap();
    }
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    for s in &stray {
        assert!(!s.exists(), "{} is still there", s.display());
    }
    // --finalize cleans too.
    std::fs::write(&stray[0], b"half").unwrap();
    let (code, _, err) = util::run(&[
        "build",
        "-q",
        "--finalize",
        "--manifest",
        m.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(!stray[0].exists());
}

#[test]
fn a_receipt_whose_counts_disagree_with_itself_is_not_trusted() {
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let out = tmp.path().join("out");
    let before = std::fs::read(out.join("dataset.json")).unwrap();
    let receipt = out.join("data/oxs_tabletop/shard-00000.json");
    let good = std::fs::read(&receipt).unwrap();
    // The files still match their hashes; only the counts the receipt claims are wrong.
    let edits: [fn(&mut serde_json::Value); 3] = [
        |r| r["episodes"]["rows"] = (r["episodes"]["rows"].as_u64().unwrap() + 5).into(),
        |r| r["steps"]["rows"] = 1.into(),
        |r| {
            let e = r["written"][0].clone();
            r["written"].as_array_mut().unwrap().push(e);
        },
    ];
    for edit in edits {
        let mut r: serde_json::Value = serde_json::from_slice(&good).unwrap();
        edit(&mut r);
        std::fs::write(&receipt, serde_json::to_vec_pretty(&r).unwrap()).unwrap();
        let (code, stdout, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
        assert_eq!(code, 0, "{err}");
        assert!(stdout.contains("1 shard built, 0 kept"), "{stdout}");
        assert_eq!(std::fs::read(out.join("dataset.json")).unwrap(), before);
        assert_eq!(std::fs::read(&receipt).unwrap(), good);
    }
}

#[test]
fn ids_with_a_corrupt_record_cost_that_episode_not_the_build() {
    let (tmp, sample, _) = util::sample_with_a_corrupt_first_record();
    let m = util::one_dataset_manifest(
        tmp.path(),
        "out",
        &sample,
        "    episodes:\n      ids: [\"sample/train/episode_000\", \"sample/train/episode_001\"]\n",
    );
    let (code, stdout, err) =
        util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 1, "{err}");
    let p: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let ids: Vec<&str> = p["units"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| u["identity"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["sample/train/episode_001"]);
    let skipped = p["datasets"][0]["skipped"].to_string();
    assert!(
        skipped.contains("data CRC") || skipped.contains("CRC"),
        "{skipped}"
    );
    assert!(
        skipped.contains("not found among the readable records") && skipped.contains("episode_000"),
        "{skipped}"
    );
    // The build goes on with the readable one and exits 1, the CRC failure reported.
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("CRC"), "{err}");
}

#[test]
fn a_record_cut_short_costs_only_itself() {
    let (_tmp, dir) = ds_a_copy();
    let shard = dir.join(SHARD0);
    let offs = offsets(&shard);
    let mut bytes = std::fs::read(&shard).unwrap();
    // Cut 1000 bytes out of record 1's data: its length now reaches into record 2.
    let cut = (offs[1].0 + 12) as usize + offs[1].1 / 2;
    bytes.drain(cut..cut + 1000);
    std::fs::write(&shard, bytes).unwrap();
    let build = Build::open(&dir).unwrap();
    let (episodes, skipped) = tfds::read_all(&build, &[]).unwrap();
    assert_eq!(episodes.len(), 5, "{skipped:?}");
    let errs = episode_errors(&skipped);
    assert_eq!(errs.len(), 1, "{skipped:?}");
    assert!(matches!(
        errs[0].kind,
        EpisodeErrorKind::Record(RecordError::DataCrc { .. })
    ));
    // Record 2 is found at its (now earlier) offset, with its index.
    let third = episodes
        .iter()
        .find(|x| x.source.shard == SHARD0 && x.source.offset == offs[2].0 - 1000)
        .expect("the record after the torn one is kept");
    assert_eq!(third.source.record_index, 2);
}

#[test]
fn stray_bytes_do_not_change_the_identity_of_intact_records() {
    // ds_b has no identity feature, so its episodes are named by content.
    let (_tmp, dir) = util::copy_build(&util::fixtures().join("ds_b/1.0.0"));
    let shard = dir.join("ds_b-train.tfrecord-00000-of-00001");
    let before = tfds::read_all(&Build::open(&dir).unwrap(), &[]).unwrap().0;
    let offs = offsets(&shard);
    let mut bytes = std::fs::read(&shard).unwrap();
    let at = offs[1].0 as usize;
    bytes.splice(at..at, std::iter::repeat_n(0x5a, 37));
    std::fs::write(&shard, bytes).unwrap();
    let (after, skipped) = tfds::read_all(&Build::open(&dir).unwrap(), &[]).unwrap();
    assert!(!skipped.is_empty(), "the stray bytes are reported");
    let ids = |eps: &[openx_sound::model::Episode]| {
        eps.iter()
            .map(|e| (e.identity.clone(), e.sha256))
            .collect::<Vec<_>>()
    };
    assert_eq!(ids(&after), ids(&before));
    // Positions did shift: the identity is what stays.
    assert_ne!(after[1].source.record_index, before[1].source.record_index);
    assert!(before[0].identity.starts_with("train/") && before[0].identity.len() == 6 + 16);
}

#[test]
fn undeclared_features_and_frames_cut_short_are_reported_by_plan_and_build() {
    let (tmp, dir) = ds_a_copy();
    let shard = dir.join(SHARD0);
    let mut r = RecordReader::open(&shard).unwrap();
    let mut records = Vec::new();
    while let Some(Item::Record(rec)) = r.next_item().unwrap() {
        records.push(rec.data);
    }
    // Record 0: an undeclared feature, and its 3rd main-camera frame cut to half.
    let mut map = example::parse(bytes::Bytes::from(records[0].clone())).unwrap();
    map.insert(
        "steps/observation/extra_sensor".into(),
        example::Feature::floats(vec![1.0; 4]),
    );
    let Some(example::Kind::BytesList(frames)) =
        &mut map.get_mut("steps/observation/image").unwrap().kind
    else {
        panic!("no image bytes")
    };
    let cut = frames.value[2].slice(..frames.value[2].len() / 2);
    frames.value[2] = cut;
    records[0] = example::serialize(map);
    let mut out = Vec::new();
    for rec in &records {
        write_record(&mut out, rec).unwrap();
    }
    std::fs::write(&shard, out).unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &dir, "");
    let (code, stdout, err) =
        util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 1, "{err}");
    let p: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let warnings = p["datasets"][0]["warnings"].to_string();
    assert!(
        warnings.contains("steps/observation/extra_sensor (in 1 of 6 episodes)"),
        "{warnings}"
    );
    assert!(
        warnings.contains("1 frame of 1 episode cut short"),
        "{warnings}"
    );
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("warning: ds_a: features in the records"),
        "{err}"
    );
    let out = tmp.path().join("out");
    let d: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(d["datasets"][0]["warnings"].as_array().unwrap().len(), 2);
    // All six episodes are written, the damaged one too.
    assert_eq!(d["datasets"][0]["written"], 6);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<h2>Warnings</h2>") && html.contains("extra_sensor"));
}

#[test]
fn published_files_name_no_local_paths() {
    let (tmp, sample, _) = util::sample_with_a_corrupt_first_record();
    let m = util::one_dataset_manifest(tmp.path(), "out", &sample, "");
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 1, "{err}");
    let out = tmp.path().join("out");
    let lib = std::fs::canonicalize(util::repo().join("target/onnxruntime")).unwrap();
    let mut checked = 0;
    for rel in [
        "dataset.json",
        "report.json",
        "report.html",
        "reports/run-worker-000.json",
    ] {
        let text = std::fs::read_to_string(out.join(rel)).unwrap();
        for local in [tmp.path().to_str().unwrap(), lib.to_str().unwrap()] {
            assert!(!text.contains(local), "{rel} names {local}");
        }
        checked += 1;
    }
    assert_eq!(checked, 4);
    // The unreadable record is still named, by its file within the dataset.
    let d = std::fs::read_to_string(out.join("dataset.json")).unwrap();
    assert!(
        d.contains("file: oxs_tabletop-train.tfrecord-00000-of-00002"),
        "{d}"
    );
}
