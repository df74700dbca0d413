//! Export throughput: `export --format lerobot|rlds|mcap` of a 200-episode 256x256 synthetic
//! set (`make-sample --episodes 200 --side 256`, built once with the reference pack), each a
//! fresh process at `--jobs 2`: wall time, episodes/s, MB/s written and peak RSS, beside the
//! build's own write stage (encode + write seconds from its run report).
//! `cargo bench --bench export` (`OXS_BENCH_EXPORT_EPISODES=N` for another set size).

use std::path::Path;

#[path = "common/mod.rs"]
mod common;
use common::run;

fn dir_bytes(d: &Path) -> u64 {
    std::fs::read_dir(d)
        .map(|es| {
            es.filter_map(|e| e.ok())
                .map(|e| {
                    let p = e.path();
                    if p.is_dir() {
                        dir_bytes(&p)
                    } else {
                        p.metadata().map_or(0, |m| m.len())
                    }
                })
                .sum()
        })
        .unwrap_or(0)
}

fn main() {
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    let episodes: usize = std::env::var("OXS_BENCH_EXPORT_EPISODES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let dir = common::built_set(bin, &format!("bench-export-{episodes}"), episodes, 256);
    let built = dir.join("built");
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(built.join("reports/run-worker-000.json")).expect("run report"),
    )
    .expect("json");
    let data_mb = dir_bytes(&built.join("data")) as f64 / 1e6;
    let write_s =
        report["encode_s"].as_f64().unwrap_or(0.0) + report["write_s"].as_f64().unwrap_or(0.0);
    println!(
        "openx-sound export benchmark ({episodes}-episode 256x256 set, --jobs 2, fresh process)"
    );
    println!(
        "  build's write stage (encode + write, CPU-seconds over its workers): {write_s:.1} s for {data_mb:.0} MB = {:.0} MB/s, {:.0} episodes/s",
        data_mb / write_s.max(1e-9),
        episodes as f64 / write_s.max(1e-9)
    );
    for format in ["mcap", "rlds", "lerobot"] {
        let out = format!("export-{format}");
        std::fs::remove_dir_all(dir.join(&out)).ok();
        let args = [
            "export",
            "--quiet",
            "--dataset",
            "built",
            "--format",
            format,
            "--out",
            &out,
            "--jobs",
            "2",
        ];
        let (wall, rss) = run(bin, &args, &dir);
        let mb = dir_bytes(&dir.join(&out)) as f64 / 1e6;
        println!(
            "  {format:<8} {wall:6.1} s  {:6.1} episodes/s  {:6.1} MB/s written ({mb:.0} MB)  peak RSS {rss:.0} MB",
            episodes as f64 / wall,
            mb / wall
        );
        let (again, _) = run(bin, &args, &dir);
        println!("           rerun (all kept) {again:.1} s");
    }
}
