//! Read + decode throughput of the source stage: records/s, MB/s, frames decoded/s, peak RSS.
//!
//! Runs on the RLDS fixtures, the embedded sample, and a synthetic shard of large episodes
//! (300 steps of 640×480 JPEG each, ~20 records) to show that memory follows one record,
//! not the shard. Single-threaded: this is the per-core cost the parallel build multiplies.
//! `cargo bench --bench read`

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;
use std::time::Instant;

#[path = "common/mod.rs"]
#[allow(dead_code)]
mod common;
use common::peak_rss_mb;
use openx_sound::model::Values;
use openx_sound::sink::rlds;
use openx_sound::source::example::Feature;
use openx_sound::source::tfds::{self, Build, RecordStream};
use openx_sound::transform::frames;

struct Figures {
    records: u64,
    bytes: u64,
    frames: u64,
    read_s: f64,
    decode_s: f64,
    frames_s: f64,
}

/// Reads every record, decodes every episode, and decodes every frame of every view.
fn measure(dir: &Path, decode_frames: bool) -> Figures {
    let build = Build::open(dir).expect("open build");
    let mut f = Figures {
        records: 0,
        bytes: 0,
        frames: 0,
        read_s: 0.0,
        decode_s: 0.0,
        frames_s: 0.0,
    };
    let mut stream = RecordStream::new(&build, &[]).expect("stream");
    loop {
        let t0 = Instant::now();
        let Some(item) = stream.next() else { break };
        f.read_s += t0.elapsed().as_secs_f64();
        let Ok(raw) = item else { continue };
        f.records += 1;
        f.bytes += raw.data.len() as u64;
        let t1 = Instant::now();
        let ep = tfds::decode_episode(&build.schema, raw).expect("decode");
        f.decode_s += t1.elapsed().as_secs_f64();
        if decode_frames {
            let t2 = Instant::now();
            for view in ep.views() {
                if let Values::Bytes(b) = &view.values {
                    for bytes in b {
                        std::hint::black_box(
                            frames::decode(bytes, view.leaf.dtype).expect("frame"),
                        );
                        f.frames += 1;
                    }
                }
            }
            f.frames_s += t2.elapsed().as_secs_f64();
        }
    }
    f
}

fn report(name: &str, f: &Figures) {
    let rd = f.read_s + f.decode_s;
    println!(
        "{name:<28} {:>5} rec {:>8.1} MB | read+decode {:>8.0} rec/s {:>7.0} MB/s | frames {:>6} at {:>6.0}/s | peak RSS {:>6.1} MB",
        f.records,
        f.bytes as f64 / 1e6,
        f.records as f64 / rd,
        f.bytes as f64 / 1e6 / rd,
        f.frames,
        f.frames as f64 / f.frames_s.max(1e-9),
        peak_rss_mb()
    );
}

/// A 640×480 frame with texture and a moving block, JPEG quality 85 (~60 KB, like real OXE views).
fn large_frame(t: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(640, 480, |x, y| {
        let h = (x.wrapping_mul(2_654_435_761) ^ y.wrapping_mul(40503) ^ t.wrapping_mul(97)) >> 27;
        let inside = (x.wrapping_sub(100 + t)) < 80 && (y.wrapping_sub(200)) < 80;
        if inside {
            image::Rgb([200, 40, 40])
        } else {
            image::Rgb([
                (90 + h * 3) as u8,
                (110 + (x / 8) % 40) as u8,
                (120 + (y / 6) % 50) as u8,
            ])
        }
    });
    let mut out = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(Cursor::new(&mut out), 85);
    img.write_with_encoder(enc).expect("encode");
    out
}

fn write_large(dir: &Path, episodes: usize) {
    let steps = 300;
    let frames: Vec<Vec<u8>> = (0..steps as u32).map(large_frame).collect();
    let mut ep = BTreeMap::new();
    ep.insert(
        "steps/observation/image".to_string(),
        Feature::bytes(frames),
    );
    ep.insert(
        "steps/action".to_string(),
        Feature::floats((0..steps * 7).map(|i| i as f32).collect()),
    );
    ep.insert(
        "steps/is_first".to_string(),
        Feature::ints((0..steps).map(|i| (i == 0) as i64).collect()),
    );
    ep.insert(
        "steps/language_embedding".to_string(),
        Feature::floats(vec![0.5; steps * 512]),
    );
    let mut w = rlds::SplitWriter::new(dir, "large", "train", 1);
    for _ in 0..episodes {
        w.push(ep.clone()).expect("write");
    }
    let split = w.finish().expect("write");
    use openx_sound::model::{DType, LeafKind};
    let leaves = [
        rlds::leaf(
            "observation/image",
            LeafKind::Image,
            DType::Uint8,
            &[480, 640, 3],
            "",
        ),
        rlds::leaf("action", LeafKind::Tensor, DType::Float32, &[7], ""),
        rlds::leaf("is_first", LeafKind::Tensor, DType::Bool, &[], ""),
        rlds::leaf(
            "language_embedding",
            LeafKind::Tensor,
            DType::Float32,
            &[512],
            "",
        ),
    ];
    rlds::write_metadata(
        dir,
        "large",
        "1.0.0",
        "benchmark",
        vec![split],
        &rlds::features_json(&leaves, &[]),
    )
    .expect("meta");
}

#[path = "../tests/shared/test_data.rs"]
mod test_data;

fn main() {
    // Child mode: measure one build in a fresh process, so its peak RSS is its own.
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--measure") {
        let dir = Path::new(&args[i + 1]);
        let frames = args.get(i + 2).is_some_and(|a| a == "frames");
        report(&args[i + 3], &measure(dir, frames));
        return;
    }
    let child = |dir: &Path, frames: bool, name: &str| {
        let status = std::process::Command::new(std::env::current_exe().expect("exe"))
            .args([
                "--measure",
                dir.to_str().expect("utf-8 path"),
                if frames { "frames" } else { "records" },
                name,
            ])
            .status()
            .expect("spawn");
        assert!(status.success());
    };
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let fixtures = test_data::rlds_fixtures(repo, openx_sound::sample::write_fixture);
    println!("openx-sound read benchmark (1 thread; each line measured in a fresh process)");
    for (name, rel) in [
        (
            "octo_bridge_debug (real)",
            "octo_bridge_debug/bridge_dataset/1.0.0",
        ),
        ("tfds_bridge_dummy (real)", "tfds_bridge_dummy/bridge/1.0.0"),
        ("ds_a", "ds_a/1.0.0"),
        ("ds_b (PNG)", "ds_b/1.0.0"),
    ] {
        let dir = fixtures.join(rel);
        if dir.is_dir() {
            child(&dir, true, name);
        }
    }
    child(
        &repo.join("sample/oxs_tabletop/1.0.0"),
        true,
        "embedded sample",
    );

    let tmp = std::env::temp_dir().join(format!("oxs-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("tmp");
    let t = Instant::now();
    let n = 20;
    write_large(&tmp, n);
    let shard_mb = std::fs::read_dir(&tmp)
        .expect("ls")
        .filter_map(|e| e.ok())
        .map(|e| e.metadata().map_or(0, |m| m.len()))
        .sum::<u64>() as f64
        / 1e6;
    println!("synthetic shard: {n} episodes x 300 steps of 640x480 JPEG, {shard_mb:.0} MB (written in {:.1} s)", t.elapsed().as_secs_f64());
    child(&tmp, false, "large, records only");
    child(&tmp, true, "large, + every frame");
    println!(
        "(one record of the large shard is {:.1} MB; peak RSS above is per process)",
        shard_mb / n as f64
    );
    std::fs::remove_dir_all(&tmp).ok();
}
