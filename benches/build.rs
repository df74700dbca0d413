//! End-to-end build throughput: episodes/s, frames/s, audio-seconds/s, time per stage and peak RSS,
//! for --jobs 1 and 2, on the embedded sample and on synthetic sets of 20 and 200 episodes.
//! Each build runs as a fresh `openx-sound build` process, so its peak RSS is its own.
//! `cargo bench --bench build`

use std::path::Path;
use std::time::Instant;

fn build(bin: &str, dir: &Path, sample: &Path, jobs: usize) -> serde_json::Value {
    let out = dir.join(format!("out-j{jobs}"));
    std::fs::remove_dir_all(&out).ok();
    let m = dir.join(format!("subset-j{jobs}.yaml"));
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: out-j{jobs}\ndatasets:\n  - path: {}\n    control_hz: 10\n",
            sample.display()
        ),
    )
    .expect("manifest");
    let t = Instant::now();
    let status = std::process::Command::new(bin)
        .args([
            "build",
            "--manifest",
            m.to_str().expect("utf-8"),
            "--jobs",
            &jobs.to_string(),
            "--quiet",
        ])
        .status()
        .expect("run");
    assert!(status.success(), "build failed");
    let wall = t.elapsed().as_secs_f64();
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).expect("report"))
            .expect("json");
    let mut run = report["runs"][0].clone();
    run["process_wall_s"] = serde_json::json!(wall);
    run
}

fn main() {
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = std::env::temp_dir().join(format!("oxs-bench-build-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("tmp");
    println!("openx-sound build benchmark (reference pack, CPU; release binary; each build a fresh process)");
    let mut sets = vec![(
        "embedded sample (6 ep)".to_string(),
        repo.join("sample/oxs_tabletop/1.0.0"),
    )];
    for n in [20usize, 200] {
        let d = tmp.join(format!("synthetic-{n}"));
        let t = Instant::now();
        openx_sound::sample::write_synthetic(&d, n).expect("synthetic");
        println!(
            "generated synthetic set of {n} episodes in {:.1} s",
            t.elapsed().as_secs_f64()
        );
        sets.push((format!("synthetic ({n} ep)"), d.join("oxs_tabletop/1.0.0")));
    }
    let mut rss = Vec::new();
    for (name, dir) in &sets {
        let work = tmp.join(name.replace([' ', '(', ')'], "_"));
        std::fs::create_dir_all(&work).expect("work");
        let mut walls = Vec::new();
        for jobs in [1usize, 2] {
            let r = build(bin, &work, dir, jobs);
            let f = |k: &str| r[k].as_f64().unwrap_or(0.0);
            let wall = f("process_wall_s");
            walls.push(wall);
            let frames = f("steps");
            let non_model = f("read_decode_s")
                + f("frame_prep_s")
                + f("inputs_s")
                + f("assemble_s")
                + f("align_s")
                + f("write_s");
            println!(
                "{name:<24} jobs {jobs}: {:>5.1} episodes/s {:>7.0} frames/s {:>6.1} audio-s/s | wall {wall:.2} s | stages (thread-s): read+decode {:.2} frame-prep {:.2} inputs {:.2} model {:.2} crossfade {:.2} resample {:.2} write {:.2} | non-model {:.2} | peak RSS {:.0} MB",
                f("episodes") / wall,
                frames / wall,
                f("audio_seconds") / wall,
                f("read_decode_s"),
                f("frame_prep_s"),
                f("inputs_s"),
                f("model_s"),
                f("assemble_s"),
                f("align_s"),
                f("write_s"),
                non_model,
                f("peak_rss_mb")
            );
            if jobs == 1 {
                rss.push((name.clone(), f("peak_rss_mb")));
            }
        }
        println!(
            "{name:<24} speed-up jobs 2 / jobs 1: {:.2}x",
            walls[0] / walls[1]
        );
    }
    if let (Some(a), Some(b)) = (
        rss.iter().find(|r| r.0.contains("20 ep")),
        rss.iter().find(|r| r.0.contains("200 ep")),
    ) {
        println!(
            "peak RSS 20 -> 200 episodes (jobs 1): {:.0} -> {:.0} MB ({:+.1}%)",
            a.1,
            b.1,
            (b.1 / a.1 - 1.0) * 100.0
        );
    }
    std::fs::remove_dir_all(&tmp).ok();
}
