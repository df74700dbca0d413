// Exports checked without their consumers' heavy stacks: the RLDS write-back parsed by
// the project's own TFDS reader (the TensorFlow check is opt-in, tests/tfds), against the
// source records and the built tracks.

use std::path::{Path, PathBuf};

use openx_sound::loader::Dataset;
use openx_sound::model::Values;
use openx_sound::source::tfds::{self, Build};

use crate::util;

fn build(dir: &Path, source: &Path, hz: &str) -> PathBuf {
    let m = dir.join("subset.yaml");
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: out\npipeline:\n  shard_mb: 1.5\ndatasets:\n  - path: {}\n    control_hz: {hz}\n{}",
            source.display(),
            util::all_splits(source)
        ),
    )
    .unwrap();
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    dir.join("out")
}

fn export(root: &Path, format: &str, out: &Path, jobs: &str) -> String {
    let (code, stdout, err) = util::run(&[
        "export",
        "--dataset",
        root.to_str().unwrap(),
        "--format",
        format,
        "--out",
        out.to_str().unwrap(),
        "-q",
        "-j",
        jobs,
    ]);
    assert_eq!(code, 0, "{stdout}{err}");
    stdout
}

/// Every original feature of every episode, and the audio, against the source and the build.
fn check_write_back(source: &Path, root: &Path, out: &Path) {
    let ds = Dataset::open(root).unwrap();
    let name = &ds.manifest.datasets[0].name;
    let src = Build::open(source).unwrap();
    let dir = out.join(name).join(&src.version);
    let back = Build::open(&dir).unwrap();
    assert_eq!(back.name, *name);
    let (originals, _) = tfds::read_all(&src, &[]).unwrap();
    let (written, skipped) = tfds::read_all(&back, &[]).unwrap();
    assert!(skipped.is_empty(), "{skipped:?}");
    assert_eq!(written.len(), ds.episodes().len());
    // Exact shard lengths: each split's shards hold what dataset_info.json says.
    for s in &back.splits {
        let n = ds.episodes().iter().filter(|e| e.split == s.name).count() as u64;
        assert_eq!(s.num_episodes(), n, "split {}", s.name);
    }
    for (w, e) in written.iter().zip(ds.episodes()) {
        assert_eq!(w.identity, e.identity);
        // By the record's hash: Bridge's file_path identities repeat across splits.
        let orig = originals
            .iter()
            .find(|o| hex::encode(o.sha256) == e.source_sha256)
            .expect("the source episode");
        assert_eq!(w.num_steps, orig.num_steps);
        for col in orig.steps.iter().chain(&orig.meta) {
            let got = w
                .steps
                .iter()
                .chain(&w.meta)
                .find(|c| c.leaf.key == col.leaf.key)
                .unwrap_or_else(|| panic!("{} lost", col.leaf.key));
            assert_eq!(got, col, "{} of {}", col.leaf.key, e.identity);
        }
        let ep = ds.episode(e.episode_index).unwrap();
        let track = w.meta("audio").expect("the episode's track");
        assert_eq!(track.values, Values::F32(ep.audio.clone()));
        let per_step = w.step("steps/audio").expect("per-step audio");
        assert_eq!(per_step.steps(), w.num_steps);
        for t in 0..w.num_steps {
            let (a, b) = (ep.boundaries[t] as usize, ep.boundaries[t + 1] as usize);
            let Values::F32(v) = &per_step.values else {
                panic!("per-step audio is {:?}", per_step.values)
            };
            assert_eq!(&v[per_step.range(t).unwrap()], &ep.audio[a..b], "step {t}");
        }
    }
}

#[test]
fn rlds_write_back_holds_every_original_feature_and_the_audio() {
    for (source, hz) in [
        (util::sample_build(), "10"),
        (util::fixtures().join("ds_a/1.0.0"), "10"),
        (
            util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0"),
            "5",
        ),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let root = build(tmp.path(), &source, hz);
        let out = tmp.path().join("rlds");
        export(&root, "rlds", &out, "2");
        check_write_back(&source, &root, &out);
    }
}

/// Asserts two folders' files are the same, naming those that are not (not megabytes of bytes).
fn same_files(a: &[(String, Vec<u8>)], b: &[(String, Vec<u8>)], what: &str) {
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(a), names(b), "{what}: the file lists differ");
    let differ: Vec<String> = a
        .iter()
        .zip(b)
        .filter(|((_, x), (_, y))| x != y)
        .map(|((name, x), (_, y))| format!("{name} ({} and {} bytes)", x.len(), y.len()))
        .collect();
    assert!(
        differ.is_empty(),
        "{what}: files differ: {}",
        differ.join(", ")
    );
}

#[test]
fn exports_are_the_same_bytes_across_jobs_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let root = build(tmp.path(), &util::sample_build(), "10");
    let files = |d: &Path| {
        let mut v: Vec<(String, Vec<u8>)> = walk(d)
            .into_iter()
            .map(|p| {
                (
                    p.strip_prefix(d).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    for (format, victim) in [("rlds", "-train.tfrecord-"), ("lerobot", "videos/")] {
        let (a, b) = (
            tmp.path().join(format!("{format}-a")),
            tmp.path().join(format!("{format}-b")),
        );
        export(&root, format, &a, "1");
        export(&root, format, &b, "2");
        let fa = files(&a);
        same_files(&fa, &files(&b), &format!("{format}: --jobs 1 and 2"));
        // A file removed is written again, the same; the others are kept.
        let gone = fa.iter().find(|(n, _)| n.contains(victim)).unwrap();
        std::fs::remove_file(a.join(&gone.0)).unwrap();
        let out = export(&root, format, &a, "2");
        assert!(out.contains("kept from an earlier run"), "{out}");
        same_files(&files(&a), &fa, &format!("{format}: the resumed export"));
    }
}

/// The video features an info.json declares.
fn video_features(info: &serde_json::Value) -> Vec<&String> {
    info["features"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, f)| f["dtype"] == "video")
        .map(|(k, _)| k)
        .collect()
}

fn walk(d: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(d).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn mcap_and_lerobot_exports_of_real_bridge_episodes_hold_every_step() {
    // Real BridgeData V2: 50 episodes of 10 steps at 5 Hz, four 64x64 JPEG views.
    let tmp = tempfile::tempdir().unwrap();
    let source = util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0");
    let root = build(tmp.path(), &source, "5");
    let ds = Dataset::open(&root).unwrap();
    let out = tmp.path().join("mcap");
    export(&root, "mcap", &out, "2");
    for e in ds.episodes() {
        let ep = ds.episode(e.episode_index).unwrap();
        let path = out.join(openx_sound::export::mcap::episode_path(
            &e.dataset,
            e.episode_index,
        ));
        let bytes = std::fs::read(&path).unwrap();
        let mut per_topic = std::collections::BTreeMap::<String, u64>::new();
        let mut audio_bytes = 0usize;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            *per_topic.entry(m.channel.topic.clone()).or_default() += 1;
            if m.channel.topic == "/audio" {
                audio_bytes += m.data.len();
            }
        }
        assert_eq!(per_topic.len(), 6, "{per_topic:?}");
        assert!(
            per_topic.values().all(|&n| n == e.num_steps),
            "{per_topic:?}"
        );
        // pcm-s16: two bytes a sample, plus each message's protobuf framing.
        assert!(audio_bytes > 2 * ep.audio.len(), "{audio_bytes}");
    }
    let out = tmp.path().join("lerobot");
    export(&root, "lerobot", &out, "2");
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("bridge_dataset/meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(info["fps"], 5);
    assert_eq!(info["total_episodes"], 50);
    // The source's splits, kept apart (not all merged into train).
    assert_eq!(
        info["splits"],
        serde_json::json!({"train": "0:25", "val": "25:50"})
    );
    assert_eq!(info["total_frames"], 500);
    // What resume keeps (the receipts, with each episode's stats of a 512-d embedding) is a
    // small part of the export, not the quarter it was as pretty JSON.
    let size = |d: &Path| {
        walk(d)
            .iter()
            .map(|p| p.metadata().unwrap().len())
            .sum::<u64>()
    };
    let (receipts, total) = (size(&out.join(".receipts")), size(&out));
    assert!(
        receipts * 20 < total,
        "receipts {receipts} of {total} bytes"
    );
    let videos = video_features(&info);
    // LeRobot's camera keys: observation.images.<view>.
    assert_eq!(
        videos,
        (0..4)
            .map(|i| format!("observation.images.image_{i}"))
            .collect::<Vec<_>>()
            .iter()
            .collect::<Vec<_>>()
    );
    // One data file per built shard (shard_mb 1.5 here): their rows are every frame.
    let rows: i64 = walk(&out.join("bridge_dataset/data"))
        .iter()
        .map(|p| {
            let f = std::fs::File::open(p).unwrap();
            parquet::file::reader::FileReader::metadata(
                &parquet::file::reader::SerializedFileReader::new(f).unwrap(),
            )
            .file_metadata()
            .num_rows()
        })
        .sum();
    assert_eq!(rows, 500);
    // Closed GOPs of openx_sound::media::video::KEYINT frames, however episodes fall.
    for v in walk(&out.join("bridge_dataset/videos")) {
        let k = crate::audit::keyframes(&v);
        let n = openx_sound::media::video::KEYINT as usize;
        assert!(
            k.len() > 1 && k.iter().enumerate().all(|(i, &f)| f == i * n),
            "{k:?}"
        );
    }
}

#[test]
fn lerobot_columns_have_the_shape_lerobot_reads_from_their_declaration() {
    // ds_b has shape-[1] tensors (gripper) and scalars (reward). LeRobot maps a declared
    // shape [1] to a scalar (datasets.Value) and [n] to a list of n: a one-element list
    // column fails its cast, so the column must be the scalar the declaration means.
    let tmp = tempfile::tempdir().unwrap();
    let (_, source) = &util::fixture_builds()[3];
    let root = build(tmp.path(), source, "3");
    let out = tmp.path().join("lr");
    export(&root, "lerobot", &out, "2");
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("ds_b/meta/info.json")).unwrap()).unwrap();
    let file = walk(&out.join("ds_b/data"))[0].clone();
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
        std::fs::File::open(&file).unwrap(),
    )
    .unwrap();
    let schema = reader.schema().clone();
    let (mut scalars, mut lists) = (0, 0);
    for (name, f) in info["features"].as_object().unwrap() {
        if f["dtype"] == "video" {
            continue;
        }
        let dt = schema.field_with_name(name).unwrap().data_type().clone();
        let shape: Vec<u64> = f["shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        match shape.as_slice() {
            [1] => {
                scalars += 1;
                assert!(
                    dt.is_primitive() || dt == arrow_schema::DataType::Boolean,
                    "{name}: {dt}"
                );
            }
            [n] => {
                lists += 1;
                assert!(
                    matches!(dt, arrow_schema::DataType::FixedSizeList(_, k) if k as u64 == *n),
                    "{name}: {dt}"
                );
            }
            other => panic!("{name}: shape {other:?}"),
        }
    }
    assert!(
        info["features"]["action.gripper_closedness_action"]["shape"] == serde_json::json!([1])
    );
    assert!(info["features"]["reward"]["shape"] == serde_json::json!([1]));
    assert!(
        scalars >= 8 && lists >= 4,
        "{scalars} scalars, {lists} lists"
    );
}

#[test]
fn a_long_episode_is_exported_a_row_group_at_a_time_with_every_window_exact() {
    // 300 steps cross the 256-frame group of the LeRobot data rows: the windows on both
    // sides of the cut, and the track's stats, equal what one pass over the episode gives.
    let tmp = tempfile::tempdir().unwrap();
    let source = crate::long::long_build(&tmp.path().join("src"), 300);
    let root = build(tmp.path(), &source, "10");
    let out = tmp.path().join("lr");
    export(&root, "lerobot", &out, "2");
    let ds = Dataset::open(&root).unwrap();
    let ep = ds.episode(0).unwrap();
    assert_eq!(ep.num_steps(), 300);
    let file = walk(&out.join("oxs_tabletop/data"))[0].clone();
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
        std::fs::File::open(&file).unwrap(),
    )
    .unwrap();
    let groups: Vec<i64> = builder
        .metadata()
        .row_groups()
        .iter()
        .map(|g| g.num_rows())
        .collect();
    assert_eq!(groups, vec![256, 44]);
    let window = 16000usize;
    let mut frame = 0usize;
    for batch in builder.build().unwrap() {
        let batch = batch.unwrap();
        let col = batch.column_by_name("observation.audio").unwrap();
        let lists = arrow_array::cast::AsArray::as_fixed_size_list(col);
        for r in 0..batch.num_rows() {
            let got = lists.value(r);
            let got =
                arrow_array::cast::AsArray::as_primitive::<arrow_array::types::Float32Type>(&got);
            let end = ep.boundaries[frame] as i64;
            let want: Vec<f32> = (end - window as i64 + 1..=end)
                .map(|i| if i < 0 { 0.0 } else { ep.audio[i as usize] })
                .collect();
            assert_eq!(got.values().as_ref(), want.as_slice(), "frame {frame}");
            frame += 1;
        }
    }
    assert_eq!(frame, 300);
    // The track's stats, from one sorted copy, as numpy gives them on the whole track.
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("oxs_tabletop/meta/stats.json")).unwrap())
            .unwrap();
    let a = &stats["observation.audio"];
    let mut sorted: Vec<f64> = ep.audio.iter().map(|&x| f64::from(x)).collect();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    let mean = sorted.iter().sum::<f64>() / n;
    assert_eq!(a["min"][0].as_f64().unwrap(), sorted[0]);
    assert_eq!(a["max"][0].as_f64().unwrap(), sorted[sorted.len() - 1]);
    assert_eq!(a["mean"][0].as_f64().unwrap(), mean);
    let pos = 0.5 * (n - 1.0);
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let q50 = sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64);
    assert_eq!(a["q50"][0].as_f64().unwrap(), q50);
}

#[test]
fn a_damaged_shard_is_skipped_and_reported_by_every_export_and_the_audit() {
    let tmp = tempfile::tempdir().unwrap();
    let root = build(tmp.path(), &util::sample_build(), "10");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("dataset.json")).unwrap()).unwrap();
    assert!(m["shards"].as_array().unwrap().len() > 1);
    let victim = root.join(m["shards"][0]["steps"]["path"].as_str().unwrap());
    let in_shard0: Vec<u64> = m["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["shard"] == 0)
        .map(|e| e["episode_index"].as_u64().unwrap())
        .collect();
    // One byte flipped in the middle of the steps file (a frame's bytes): validate sees it.
    let mut bytes = std::fs::read(&victim).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x5a;
    std::fs::write(&victim, &bytes).unwrap();
    for format in ["mcap", "lerobot", "rlds"] {
        let out = tmp.path().join(format);
        let (code, stdout, err) = util::run(&[
            "export",
            "-q",
            "--dataset",
            root.to_str().unwrap(),
            "--format",
            format,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, 1, "{format}: {stdout}{err}");
        assert!(
            err.contains("sha256") && err.contains("damaged or changed"),
            "{format}: {err}"
        );
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("export.json")).unwrap()).unwrap();
        let skipped: Vec<u64> = summary["skipped"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["episode_index"].as_u64().unwrap())
            .collect();
        // Exactly the damaged shard's episodes; LeRobot loses the data file holding them.
        if format == "lerobot" {
            assert!(
                in_shard0.iter().all(|e| skipped.contains(e)),
                "{format}: {skipped:?}"
            );
        } else {
            assert_eq!(skipped, in_shard0, "{format}");
        }
    }
    let out = tmp.path().join("audit");
    let (code, _, err) = util::run(&[
        "audit",
        "-q",
        "--dataset",
        root.to_str().unwrap(),
        "--sample",
        "100",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("skipped item") && err.contains("sha256"),
        "{err}"
    );
}

/// ds_a with depth, as real OXE builds carry it: its wrist view made uint16 depth (16-bit
/// grey PNG, millimetres 0 to 1600) and a float32 depth view added (`observation/depth`,
/// metres, bitcast into an 8-bit RGBA PNG as TFDS writes it).
fn depth_build(dir: &Path) -> PathBuf {
    use openx_sound::source::example::{self, Feature, Kind};
    use openx_sound::source::tfrecord::{write_record, Item, RecordReader};
    let src = util::fixtures().join("ds_a/1.0.0");
    let out = dir.join("ds_a/1.0.0");
    std::fs::create_dir_all(&out).unwrap();
    let png = |img: image::DynamicImage| {
        let mut b = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut b), image::ImageFormat::Png)
            .unwrap();
        b
    };
    let mut bytes_total = 0u64;
    let mut shards: Vec<PathBuf> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().contains(".tfrecord-"))
        .collect();
    shards.sort();
    for shard in shards {
        let mut r = RecordReader::open(&shard).unwrap();
        let mut bytes = Vec::new();
        while let Some(Item::Record(rec)) = r.next_item().unwrap() {
            let mut ex = example::parse(rec.data.into()).unwrap();
            let steps = match &ex["steps/reward"].kind {
                Some(Kind::FloatList(l)) => l.value.len(),
                _ => panic!("reward"),
            };
            let wrist: Vec<Vec<u8>> = (0..steps)
                .map(|k| {
                    png(image::DynamicImage::ImageLuma16(
                        image::ImageBuffer::from_fn(128, 128, |x, y| {
                            image::Luma([((x * 13 + y * 7 + k as u32 * 31) % 1601) as u16])
                        }),
                    ))
                })
                .collect();
            let depth: Vec<Vec<u8>> = (0..steps)
                .map(|k| {
                    let raw: Vec<u8> = (0..32 * 32)
                        .flat_map(|i| (0.25 + i as f32 * 0.001 + k as f32 * 0.01).to_le_bytes())
                        .collect();
                    png(image::DynamicImage::ImageRgba8(
                        image::RgbaImage::from_raw(32, 32, raw).unwrap(),
                    ))
                })
                .collect();
            ex.insert(
                "steps/observation/wrist_image".into(),
                Feature::bytes(wrist),
            );
            ex.insert("steps/observation/depth".into(), Feature::bytes(depth));
            write_record(&mut bytes, &example::serialize(ex)).unwrap();
        }
        bytes_total += bytes.len() as u64;
        std::fs::write(out.join(shard.file_name().unwrap()), bytes).unwrap();
    }
    let mut v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(src.join("features.json")).unwrap()).unwrap();
    let obs = &mut v["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]
        ["features"]["observation"]["featuresDict"]["features"];
    let image = |dims: [&str; 3], dtype: &str| {
        serde_json::json!({"pythonClassName": "tensorflow_datasets.core.features.image_feature.Image",
            "image": {"shape": {"dimensions": dims}, "dtype": dtype, "encodingFormat": "png"}})
    };
    obs["wrist_image"] = image(["128", "128", "1"], "uint16");
    obs["depth"] = image(["32", "32", "1"], "float32");
    std::fs::write(out.join("features.json"), v.to_string()).unwrap();
    let mut info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(src.join("dataset_info.json")).unwrap()).unwrap();
    info["splits"][0]["numBytes"] = bytes_total.to_string().into();
    std::fs::write(out.join("dataset_info.json"), info.to_string()).unwrap();
    out
}

#[test]
fn depth_keeps_its_values_in_mcap_and_is_left_out_of_lerobot_and_said_so() {
    use prost::Message as _;
    #[derive(Clone, PartialEq, prost::Message)]
    struct Image {
        #[prost(bytes = "vec", tag = "2")]
        data: Vec<u8>,
        #[prost(string, tag = "3")]
        format: String,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Raw {
        #[prost(fixed32, tag = "2")]
        width: u32,
        #[prost(fixed32, tag = "3")]
        height: u32,
        #[prost(string, tag = "4")]
        encoding: String,
        #[prost(bytes = "vec", tag = "6")]
        data: Vec<u8>,
    }
    let tmp = tempfile::tempdir().unwrap();
    let source = depth_build(&tmp.path().join("src"));
    let root = build(tmp.path(), &source, "10");
    let ds = Dataset::open(&root).unwrap();
    let ep = ds.episode(0).unwrap();
    // MCAP: the uint16 view is its 16-bit PNG, the float32 view 32FC1, values exact.
    let mcap_out = tmp.path().join("mcap");
    export(&root, "mcap", &mcap_out, "2");
    let file = mcap_out.join(openx_sound::export::mcap::episode_path("ds_a", 0));
    let bytes = std::fs::read(&file).unwrap();
    let (mut wrist, mut depth) = (0, 0);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/camera/observation.wrist_image" => {
                let img = Image::decode(&m.data[..]).unwrap();
                assert_eq!(img.format, "png");
                let got = image::load_from_memory(&img.data).unwrap().into_luma16();
                let want: Vec<u16> = (0..128u32 * 128)
                    .map(|i| (((i % 128) * 13 + (i / 128) * 7 + wrist as u32 * 31) % 1601) as u16)
                    .collect();
                assert_eq!(got.into_raw(), want, "wrist depth at step {wrist}");
                wrist += 1;
            }
            "/camera/observation.depth" => {
                assert_eq!(m.channel.schema.as_ref().unwrap().name, "foxglove.RawImage");
                let raw = Raw::decode(&m.data[..]).unwrap();
                assert_eq!(
                    (raw.width, raw.height, raw.encoding.as_str()),
                    (32, 32, "32FC1")
                );
                let got: Vec<f32> = raw
                    .data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                let want: Vec<f32> = (0..32 * 32)
                    .map(|i| 0.25 + i as f32 * 0.001 + depth as f32 * 0.01)
                    .collect();
                assert_eq!(got, want, "float32 depth at step {depth}");
                depth += 1;
            }
            _ => {}
        }
    }
    assert_eq!((wrist, depth), (ep.num_steps(), ep.num_steps()));
    // LeRobot: no depth as an 8-bit video; both views named in export.json and on stderr.
    let lr = tmp.path().join("lr");
    let (code, _, err) = util::run(&[
        "export",
        "--dataset",
        root.to_str().unwrap(),
        "--format",
        "lerobot",
        "--out",
        lr.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(code, 0, "{err}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(lr.join("export.json")).unwrap()).unwrap();
    let left: Vec<&str> = summary["not_exported"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["feature"].as_str().unwrap())
        .collect();
    assert_eq!(left, ["observation.depth", "observation.wrist_image"]);
    assert!(
        err.contains(
            "warning: observation.wrist_image of ds_a is not exported: a uint16 depth view"
        ),
        "{err}"
    );
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(lr.join("ds_a/meta/info.json")).unwrap()).unwrap();
    let videos = video_features(&info);
    assert_eq!(videos, [&"observation.images.image".to_string()]);
    assert!(!lr
        .join("ds_a/videos/observation.images.wrist_image")
        .exists());
}

/// docs/exports.md quotes the demo's LeRobot export: its counts must be this tool's.
#[test]
fn the_demo_export_has_the_counts_the_docs_quote() {
    let tmp = tempfile::tempdir().unwrap();
    // The demo's own manifest, its paths made absolute.
    let text = std::fs::read_to_string(util::repo().join("manifests/demo.yaml")).unwrap();
    let text = text
        .replace("../out/demo", "out")
        .replace("../sample/", &format!("{}/sample/", util::repo().display()));
    let m = tmp.path().join("demo.yaml");
    std::fs::write(&m, text).unwrap();
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    let root = tmp.path().join("out");
    let out = tmp.path().join("lr");
    export(&root, "lerobot", &out, "2");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("export.json")).unwrap()).unwrap();
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("oxs_tabletop/meta/info.json")).unwrap())
            .unwrap();
    let files = walk(&out.join("oxs_tabletop"));
    let under = |d: &str| {
        files
            .iter()
            .filter(|f| f.starts_with(out.join("oxs_tabletop").join(d)))
            .count()
    };
    let line = format!(
        "**{} episodes, {} frames, {} files, {:.1} MB** (as `export.json` counts them): {} data\n  file, {} videos (one per view), {} WAVs and {} files under `meta/`.",
        summary["episodes"],
        info["total_frames"],
        files.len(),
        summary["bytes"].as_u64().unwrap() as f64 / 1e6,
        under("data"),
        under("videos"),
        under("audio"),
        under("meta"),
    );
    let docs = std::fs::read_to_string(util::repo().join("docs/exports.md")).unwrap();
    assert!(docs.contains(&line), "docs/exports.md should say:\n{line}");
}
