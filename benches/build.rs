//! End-to-end build throughput: episodes/s, frames/s, audio-seconds/s, time per stage and peak
//! RSS for --jobs 1 and 2, the 2-job speed-up, and non-model overhead against decoding the
//! frames alone; on the embedded sample and on synthetic sets (20 and 200 episodes with the
//! sample's 128x128 camera, 200 with a 256x256 camera, Bridge V2's size).
//! Each build runs as a fresh `openx-sound build` process, so its peak RSS is its own; each
//! configuration runs `REPS` times (jobs 1 and 2 alternating) and the run with the median
//! wall time is shown.
//! `cargo bench --bench build` (`OXS_BENCH_SIDE=256` for the 256x256 set alone,
//! `OXS_BENCH_LARGE=1` to add a 2000-episode build for the next 10x step of peak RSS, and
//! one worker's share of it, for peak RSS under a 10x larger plan)

use std::path::Path;
use std::time::Instant;

use openx_sound::source::tfds::{self, Build, RecordStream};
use openx_sound::transform::frames;

const REPS: usize = 3;

/// Writes `dir/subset-{tag}.yaml` over `data` with output `out-{tag}` (removed first).
fn manifest(dir: &Path, data: &Path, tag: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let out = dir.join(format!("out-{tag}"));
    std::fs::remove_dir_all(&out).ok();
    let m = dir.join(format!("subset-{tag}.yaml"));
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: out-{tag}\ndatasets:\n  - path: {}\n    control_hz: 10\n",
            data.display()
        ),
    )
    .expect("manifest");
    (m, out)
}

/// Runs `openx-sound build --manifest m --quiet ARGS` as a fresh process; its wall seconds.
fn run_build(bin: &str, m: &Path, args: &[&str]) -> f64 {
    let t = Instant::now();
    let status = std::process::Command::new(bin)
        .args(["build", "--manifest", m.to_str().expect("utf-8"), "--quiet"])
        .args(args)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("run");
    assert!(status.success(), "build {args:?} failed");
    t.elapsed().as_secs_f64()
}

fn build(bin: &str, dir: &Path, data: &Path, jobs: usize) -> serde_json::Value {
    let (m, out) = manifest(dir, data, &format!("j{jobs}"));
    let wall = run_build(bin, &m, &["--jobs", &jobs.to_string()]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).expect("report"))
            .expect("json");
    let mut run = report["runs"][0].clone();
    run["process_wall_s"] = serde_json::json!(wall);
    run
}

/// Wall seconds of `build --plan-only` from an empty output folder (reads every record) and
/// again (reads the plan cache), each a fresh process.
fn plan_fresh_and_cached(bin: &str, dir: &Path, data: &Path) -> (f64, f64) {
    let (m, out) = manifest(dir, data, "plan");
    let fresh = run_build(bin, &m, &["--plan-only"]);
    let cached = run_build(bin, &m, &["--plan-only"]);
    std::fs::remove_dir_all(&out).ok();
    (fresh, cached)
}

/// Seconds to decode every frame of the camera the build uses (the first view), on one
/// thread, with the decoder the build uses: the floor any pipeline over these frames pays.
fn decode_alone(data: &Path) -> (f64, u64) {
    let build = Build::open(data).expect("open");
    let mut px = Vec::new();
    let (mut secs, mut n) = (0.0, 0u64);
    for raw in RecordStream::new(&build, &[]).expect("stream") {
        let ep = tfds::decode_episode(&build.schema, raw.expect("record")).expect("episode");
        let view = ep.views().next().expect("a camera");
        let t = Instant::now();
        for k in 0..ep.num_steps {
            frames::decode_rgb8_into(view.bytes_step(k).expect("frame"), &mut px).expect("decode");
            std::hint::black_box(&px);
        }
        secs += t.elapsed().as_secs_f64();
        n += ep.num_steps as u64;
    }
    (secs, n)
}

fn main() {
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = std::env::temp_dir().join(format!("oxs-bench-build-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("tmp");
    println!(
        "openx-sound build benchmark (reference pack, CPU, release binary; fresh process per build; median of {REPS})"
    );
    // OXS_BENCH_SIDE=256 (or 128) runs only the synthetic sets of that camera size.
    let only_side: Option<u32> = std::env::var("OXS_BENCH_SIDE")
        .ok()
        .and_then(|v| v.parse().ok());
    let mut sets = vec![(
        "sample (6 ep, 128px)".to_string(),
        repo.join("sample/oxs_tabletop/1.0.0"),
    )];
    if only_side.is_some() {
        sets.clear();
    }
    for (n, side) in [(20usize, 128u32), (200, 128), (200, 256)] {
        if only_side.is_some_and(|s| s != side) {
            continue;
        }
        let d = tmp.join(format!("synthetic-{n}-{side}"));
        let t = Instant::now();
        openx_sound::sample::write_synthetic_sized(&d, n, side).expect("synthetic");
        println!(
            "generated {n} synthetic episodes ({side}x{side} camera) in {:.1} s",
            t.elapsed().as_secs_f64()
        );
        sets.push((
            format!("synthetic ({n} ep, {side}px)"),
            d.join("oxs_tabletop/1.0.0"),
        ));
    }
    let mut rss = Vec::new();
    for (name, dir) in &sets {
        let work = tmp.join(name.replace([' ', '(', ')', ','], "_"));
        std::fs::create_dir_all(&work).expect("work");
        // The machine is shared and its speed drifts: the baseline is a median too, and the
        // --jobs 1 and 2 runs alternate so drift hits both alike.
        let mut decodes: Vec<(f64, u64)> = (0..REPS).map(|_| decode_alone(dir)).collect();
        decodes.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (decode_s, frames_n) = decodes[REPS / 2];
        let (fresh, cached) = plan_fresh_and_cached(bin, &work, dir);
        println!(
            "{name:<28} plan (--plan-only, all cores): {fresh:.3} s reading every record, {cached:.3} s from the plan cache"
        );
        let mut by_jobs: [Vec<serde_json::Value>; 2] = [Vec::new(), Vec::new()];
        for _ in 0..REPS {
            for (k, jobs) in [1usize, 2].into_iter().enumerate() {
                by_jobs[k].push(build(bin, &work, dir, jobs));
            }
        }
        let mut walls = Vec::new();
        // (cores kept busy, CPU seconds) of each median run: the speed-up is their product of
        // ratios, which says whether it is lost to idle cores or to costlier CPU seconds.
        let mut busy = Vec::new();
        for (k, jobs) in [1usize, 2].into_iter().enumerate() {
            let mut runs = std::mem::take(&mut by_jobs[k]);
            runs.sort_by(|a, b| {
                a["process_wall_s"]
                    .as_f64()
                    .partial_cmp(&b["process_wall_s"].as_f64())
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
            let r = &runs[REPS / 2];
            let f = |k: &str| r[k].as_f64().unwrap_or(0.0);
            let wall = f("process_wall_s");
            walls.push(wall);
            let cpu = f("user_s") + f("sys_s");
            busy.push((cpu / wall, cpu));
            // read, decode, resample, write (and the crossfade and sync check); model inputs
            // are separate.
            let non_model = f("read_decode_s")
                + f("frame_prep_s")
                + f("assemble_s")
                + f("align_s")
                + f("sync_check_s")
                + f("write_s");
            println!(
                "{name:<28} jobs {jobs}: {:>5.1} episodes/s {:>6.0} frames/s {:>6.1} audio-s/s | wall {wall:.2} s (runs {}) | thread-s: read {:.2} decode+prep {:.2} model-inputs {:.2} model {:.2} crossfade {:.2} resample {:.2} sync-check {:.3} write {:.2} | process user {:.2} sys {:.2} | peak RSS {:.0} MB",
                f("episodes") / wall,
                f("steps") / wall,
                f("audio_seconds") / wall,
                runs.iter()
                    .map(|r| format!("{:.2}", r["process_wall_s"].as_f64().unwrap_or(0.0)))
                    .collect::<Vec<_>>()
                    .join("/"),
                f("read_decode_s"),
                f("frame_prep_s"),
                f("inputs_s"),
                f("model_s"),
                f("assemble_s"),
                f("align_s"),
                f("sync_check_s"),
                f("write_s"),
                f("user_s"),
                f("sys_s"),
                f("peak_rss_mb")
            );
            if jobs == 1 {
                println!(
                    "{name:<28} decoding the {frames_n} frames alone: {decode_s:.2} s | non-model (read, decode+prep, crossfade, resample, sync check, write) {non_model:.2} s = {:.2}x | with model inputs (tensors, noise) {:.2} s = {:.2}x",
                    non_model / decode_s,
                    non_model + f("inputs_s"),
                    (non_model + f("inputs_s")) / decode_s
                );
                rss.push((name.clone(), f("peak_rss_mb")));
            }
        }
        println!(
            "{name:<28} speed-up jobs 2 / jobs 1: {:.2}x = cores busy {:.2} / {:.2} x CPU-s {:.2} / {:.2}",
            walls[0] / walls[1],
            busy[1].0,
            busy[0].0,
            busy[0].1,
            busy[1].1
        );
    }
    if let (Some(a), Some(b)) = (
        rss.iter().find(|r| r.0.contains("20 ep")),
        rss.iter().find(|r| r.0.contains("200 ep, 128")),
    ) {
        println!(
            "peak RSS 20 -> 200 episodes (jobs 1): {:.0} -> {:.0} MB ({:+.1}%)",
            a.1,
            b.1,
            (b.1 / a.1 - 1.0) * 100.0
        );
        // OXS_BENCH_LARGE=1: one more 10x step, 2000 episodes (16 shards; about 2 minutes).
        if std::env::var_os("OXS_BENCH_LARGE").is_some() {
            let d = tmp.join("synthetic-2000-128");
            openx_sound::sample::write_synthetic_sized(&d, 2000, 128).expect("synthetic");
            let work = tmp.join("large");
            std::fs::create_dir_all(&work).expect("work");
            let r = build(bin, &work, &d.join("oxs_tabletop/1.0.0"), 1);
            let rss = r["peak_rss_mb"].as_f64().unwrap_or(0.0);
            println!(
                "peak RSS 200 -> 2000 episodes (jobs 1): {:.0} -> {rss:.0} MB ({:+.1}%), {:.1} episodes/s",
                b.1,
                (rss / b.1 - 1.0) * 100.0,
                r["episodes"].as_f64().unwrap_or(0.0) / r["process_wall_s"].as_f64().unwrap_or(1.0)
            );
            // The same work in flight under a 10x larger plan: worker 0 of 8 builds 2 of the
            // 16 shards (256 episodes), as an array task of a cluster build does, while
            // holding the plan of all 2000.
            let (m, out) = manifest(&work, &d.join("oxs_tabletop/1.0.0"), "w0");
            run_build(bin, &m, &["--jobs", "1", "--worker", "0", "--workers", "8"]);
            let w: serde_json::Value = serde_json::from_slice(
                &std::fs::read(out.join("reports/run-worker-000.json")).expect("worker report"),
            )
            .expect("json");
            let wrss = w["peak_rss_mb"].as_f64().unwrap_or(0.0);
            println!(
                "peak RSS, worker 0 of 8 over the 2000-episode plan ({} episodes) against the 200-episode build: {wrss:.0} vs {:.0} MB ({:+.1}%)",
                w["episodes"],
                b.1,
                (wrss / b.1 - 1.0) * 100.0
            );
        }
    }
    std::fs::remove_dir_all(&tmp).ok();
}
