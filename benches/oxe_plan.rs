//! Planning the proposed subset (`manifests/openx-sound.yaml`) at OXE's scale: a synthetic
//! stand-in with each dataset's published splits, episode and shard counts (the registry's
//! figures from each build's dataset_info.json), records of 8 steps with tiny frames, then
//! `openx-sound plan` on the manifest unchanged but for `pipeline.planning`, in full and
//! skimming. Prints wall time, peak RSS, episodes read and selected, and bytes read.
//! `cargo bench --bench oxe_plan` (the stand-in, ~1 GB per 300k episodes, is written once
//! under target/tmp).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use openx_sound::manifest::Manifest;
use openx_sound::source::example::{self, Feature, Kind};
use openx_sound::source::features::Schema;
use openx_sound::source::registry;
use openx_sound::source::tfrecord::write_record;

#[path = "common/mod.rs"]
#[allow(dead_code)]
mod common;

/// Steps per stand-in episode.
const STEPS: usize = 8;

/// Instructions cycled through the episodes: all but the last match some filter.
const INSTRUCTIONS: [&str; 8] = [
    "pick up the red block",
    "put the cup in the sink",
    "open the top drawer",
    "close the microwave",
    "push the button",
    "pour water into the bowl",
    "wipe the table",
    "hold still",
];

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A valid 8x8 JPEG.
fn tiny_jpeg(shade: u8) -> Vec<u8> {
    let img = image::RgbImage::from_pixel(8, 8, image::Rgb([shade, 128, 200 - shade]));
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 80)
        .encode_image(&img)
        .expect("jpeg");
    out
}

/// The sample's first record cut to `STEPS` steps with tiny frames, its main camera
/// renamed to `camera`: the template every stand-in record is made from.
fn template(schema: &Schema, camera: &str) -> BTreeMap<String, Feature> {
    let build = repo().join("sample/oxs_tabletop/1.0.0");
    let shard = build.join("oxs_tabletop-train.tfrecord-00000-of-00002");
    let bytes = std::fs::read(&shard).expect("sample shard");
    let len = u64::from_le_bytes(bytes[..8].try_into().expect("header")) as usize;
    let mut map =
        example::parse(bytes::Bytes::copy_from_slice(&bytes[12..12 + len])).expect("sample record");
    if let Some(img) = map.remove("steps/observation/image") {
        map.insert(format!("steps/{camera}"), img);
    }
    let frames: Vec<Vec<u8>> = (0..STEPS).map(|t| tiny_jpeg(40 + t as u8 * 10)).collect();
    for leaf in schema.leaves.iter().filter(|l| l.per_step) {
        let Some(f) = map.get_mut(&leaf.key) else {
            continue;
        };
        let per = leaf.known_len().unwrap_or(1).max(1);
        match &mut f.kind {
            Some(Kind::BytesList(b)) if leaf.kind == openx_sound::model::LeafKind::Image => {
                b.value = frames.iter().cloned().map(bytes::Bytes::from).collect();
            }
            Some(Kind::BytesList(b)) => b.value.truncate(STEPS),
            Some(Kind::FloatList(v)) => v.value.truncate(STEPS * per),
            Some(Kind::Int64List(v)) => v.value.truncate(STEPS * per),
            None => {}
        }
    }
    map
}

/// features.json of the sample with its main camera renamed to `camera`.
fn features(camera: &str) -> serde_json::Value {
    let path = repo().join("sample/oxs_tabletop/1.0.0/features.json");
    let mut f: serde_json::Value =
        serde_json::from_slice(&std::fs::read(path).expect("features")).expect("json");
    let obs = &mut f["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]
        ["features"]["observation"]["featuresDict"]["features"];
    let short = camera.strip_prefix("observation/").unwrap_or(camera);
    if let Some(o) = obs.as_object_mut() {
        if let Some(img) = o.remove("image") {
            o.insert(short.to_string(), img);
        }
    }
    f
}

/// Writes the stand-in of `name` `version` under `dir` with `splits` (split, episodes,
/// shards); returns its episodes.
fn write_build(
    dir: &Path,
    name: &str,
    version: &str,
    camera: &str,
    splits: &[(&str, u64, u64)],
) -> u64 {
    std::fs::create_dir_all(dir).expect("dir");
    let f = features(camera);
    std::fs::write(dir.join("features.json"), f.to_string()).expect("features.json");
    let schema = Schema::read(&dir.join("features.json")).expect("schema");
    let map = template(&schema, camera);
    check(&schema, &map);
    let mut info_splits = Vec::new();
    let mut total = 0;
    for &(split, episodes, shards) in splits {
        let mut lengths = Vec::new();
        let mut bytes = 0u64;
        let mut next = 0u64;
        for s in 0..shards {
            // Episodes spread evenly, as TFDS spreads them.
            let n = episodes * (s + 1) / shards - episodes * s / shards;
            let file = dir.join(format!("{name}-{split}.tfrecord-{s:05}-of-{shards:05}"));
            let mut w = std::io::BufWriter::new(std::fs::File::create(file).expect("shard"));
            for _ in 0..n {
                let mut m = map.clone();
                let id = format!("{name}/{split}/{next}");
                m.insert(
                    "episode_metadata/file_path".into(),
                    Feature::bytes(vec![id.into_bytes()]),
                );
                let text = INSTRUCTIONS[next as usize % INSTRUCTIONS.len()]
                    .as_bytes()
                    .to_vec();
                m.insert(
                    "steps/language_instruction".into(),
                    Feature::bytes(vec![text; STEPS]),
                );
                let rec = example::serialize(m);
                bytes += rec.len() as u64 + 16;
                write_record(&mut w, &rec).expect("record");
                next += 1;
            }
            lengths.push(n.to_string());
        }
        total += episodes;
        info_splits.push(serde_json::json!({
            "filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}",
            "name": split,
            "numBytes": bytes.to_string(),
            "shardLengths": lengths,
        }));
    }
    let info = serde_json::json!({
        "fileFormat": "tfrecord",
        "moduleName": "openx_sound_bench",
        "name": name,
        "splits": info_splits,
        "version": version,
    });
    std::fs::write(dir.join("dataset_info.json"), info.to_string()).expect("dataset_info.json");
    total
}

/// The template decodes whole, with `STEPS` steps: a full plan must not refuse it.
fn check(schema: &Schema, map: &BTreeMap<String, Feature>) {
    let data = example::serialize(map.clone());
    let raw = openx_sound::source::tfds::RawEpisode {
        source: openx_sound::model::SourceRef {
            dataset: "bench".into(),
            version: "1".into(),
            split: "train".into(),
            shard: "bench".into(),
            shard_index: 0,
            record_index: 0,
            offset: 0,
            index_in_split: 0,
        },
        file: PathBuf::from("bench"),
        crc: openx_sound::source::tfrecord::masked_crc32c(&data),
        data,
    };
    let ep = openx_sound::source::tfds::decode_episode(schema, raw).expect("template decodes");
    assert_eq!(ep.num_steps, STEPS);
    assert_eq!(ep.damaged_frames(), 0);
}

fn main() {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-oxe-plan");
    let src = repo().join("manifests/openx-sound.yaml");
    let m = Manifest::load(&src).expect("manifest");
    let text = std::fs::read_to_string(&src).expect("manifest text");
    println!("openx-sound OXE planning benchmark: manifests/openx-sound.yaml on a stand-in with the published counts");
    let episodes = stand_in(&root, &m);
    plans(&root, &m, &text, episodes);
    remote(&root, env!("CARGO_BIN_EXE_openx-sound"));
}

/// Writes (once) the stand-in of every dataset of `m` under `root/data/oxe`; returns the
/// episodes it holds.
fn stand_in(root: &Path, m: &Manifest) -> u64 {
    let mut episodes = 0u64;
    for d in &m.datasets {
        let version = d
            .path
            .file_name()
            .expect("version")
            .to_string_lossy()
            .into_owned();
        let name = d
            .path
            .parent()
            .and_then(Path::file_name)
            .expect("name")
            .to_string_lossy()
            .into_owned();
        // bridge_dataset (the Berkeley copy) publishes no figures here: the OXE copy's.
        let published = registry::published(&name).or_else(|| registry::published("bridge"));
        let published = published.expect("published figures");
        let splits: Vec<(&str, u64, u64)> =
            published.splits.iter().map(|s| (s.0, s.1, s.2)).collect();
        let camera = d
            .camera
            .as_ref()
            .map_or_else(|| "observation/image".to_string(), |c| c.0.clone());
        let dir = root.join("data/oxe").join(&name).join(&version);
        let n = if dir.join("dataset_info.json").exists() {
            splits.iter().map(|s| s.1).sum()
        } else {
            write_build(&dir, &name, &version, &camera, &splits)
        };
        println!(
            "  {name} {version}: {n} episodes in {} shards",
            splits.iter().map(|s| s.2).sum::<u64>()
        );
        episodes += n;
    }
    episodes
}

/// `plan` on the manifest in full and skimming, with what the real builds would cost.
fn plans(root: &Path, m: &Manifest, text: &str, episodes: u64) {
    // What the real builds hold, in the splits the manifest reads: a full plan's download.
    let real: u64 = m
        .datasets
        .iter()
        .filter_map(|d| {
            let name = d.path.parent()?.file_name()?.to_string_lossy().into_owned();
            let p = registry::published(&name).or_else(|| registry::published("bridge"))?;
            let splits = &d.splits;
            Some(
                p.splits
                    .iter()
                    .filter(|s| splits.is_empty() || splits.iter().any(|x| x == s.0))
                    .filter_map(|s| registry::size_bytes(s.3))
                    .sum::<u64>(),
            )
        })
        .sum();
    println!(
        "  the real builds of these splits hold {:.2} TB (published sizes)",
        real as f64 / 1e12
    );
    std::fs::create_dir_all(root.join("manifests")).expect("manifests dir");
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    for planning in ["full", "skim"] {
        // The entries read in place from the bucket read the stand-in on disk here.
        let body = text
            .replace("gs://gresearch/robotics/", "../data/oxe/")
            .replacen(
                "pipeline:\n",
                &format!("pipeline:\n  planning: {planning}\n"),
                1,
            );
        let mpath = root.join("manifests/openx-sound.yaml");
        std::fs::write(&mpath, body).expect("manifest copy");
        let (wall, rss) = common::run(
            bin,
            &[
                "plan",
                "--manifest",
                "manifests/openx-sound.yaml",
                "--quiet",
            ],
            root,
        );
        let text = std::process::Command::new(bin)
            .args([
                "plan",
                "--manifest",
                "manifests/openx-sound.yaml",
                "--quiet",
            ])
            .current_dir(root)
            .output()
            .expect("plan");
        let text = String::from_utf8_lossy(&text.stdout).into_owned();
        // "  NAME VERSION: S of A episodes, ..." per dataset.
        let selected: u64 = text
            .lines()
            .filter_map(|l| {
                let (_, rest) = l.strip_prefix("  ")?.split_once(": ")?;
                rest.split(' ').next()?.parse::<u64>().ok()
            })
            .sum();
        let read: u64 = text
            .lines()
            .filter_map(|l| {
                let mb = l.trim().strip_prefix("planning read ")?.split(' ').next()?;
                Some((mb.parse::<f64>().ok()? * 1e6) as u64)
            })
            .sum();
        println!(
            "  plan, {planning}: {episodes} episodes read, {selected} selected, {wall:.1} s = {:.0} episodes/s, peak RSS {rss:.0} MB{}",
            episodes as f64 / wall,
            if planning == "skim" {
                format!(", {:.1} MB read past the frames ({:.2} KB per episode)", read as f64 / 1e6, read as f64 / episodes as f64 / 1e3)
            } else {
                String::new()
            }
        );
    }
}

/// One dataset of the stand-in (toto: 1003 episodes in 467 shards) skimmed over HTTP with
/// 20 ms per ranged read: reads per episode and the wall time, to scale to the manifest.
fn remote(root: &Path, bin: &str) {
    let mut server = std::process::Command::new("python3")
        .arg(repo().join("tests/remote/serve.py"))
        .arg(root.join("data/oxe"))
        .args([
            "--fault",
            "delay",
            "--every",
            "1",
            "--delay-ms",
            "20",
            "--log",
        ])
        .arg(root.join("http.log"))
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("range server");
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(server.stdout.take().expect("stdout")),
        &mut line,
    )
    .expect("port");
    let _ = std::fs::write(root.join("http.log"), "");
    let m = root.join("manifests/remote.yaml");
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: ../out/remote\ndatasets:\n  - path: http://127.0.0.1:{}/toto/0.1.0\n",
            line.trim()
        ),
    )
    .expect("manifest");
    let (wall, rss) = common::run(
        bin,
        &["plan", "--manifest", "manifests/remote.yaml", "--quiet"],
        root,
    );
    let reads = std::fs::read_to_string(root.join("http.log"))
        .unwrap_or_default()
        .lines()
        .filter(|l| l.starts_with("GET") && l.contains(".tfrecord"))
        .count();
    let _ = server.kill();
    let _ = server.wait();
    println!(
        "  toto over HTTP, 20 ms per ranged read, skim (the remote default): 1003 episodes in 467 shards, {wall:.2} s, {reads} shard reads ({:.2} per episode), peak RSS {rss:.0} MB",
        reads as f64 / 1003.0
    );
}
