//! Audit throughput: `audit --sample 500` over a 500-episode 256x256 synthetic set
//! (`make-sample --episodes 500 --side 256`, built once with the reference pack), as a
//! fresh process: wall time, previews/s and peak RSS, and peak RSS at sample 100 (flat in
//! the sample size means memory holds the items in flight, not the audit). Then the sync
//! check as a detector over the first 200 episodes' build.
//! `cargo bench --bench audit` (`OXS_BENCH_AUDIT_EPISODES=N` for another set size).

#[path = "common/mod.rs"]
mod common;
use common::run;

fn main() {
    let bin = env!("CARGO_BIN_EXE_openx-sound");
    let episodes: usize = std::env::var("OXS_BENCH_AUDIT_EPISODES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(500);
    let dir = common::built_set(bin, &format!("bench-audit-{episodes}"), episodes, 256);
    println!("openx-sound audit benchmark ({episodes}-episode 256x256 set, --jobs 2, fresh process, 2 annotators, default controls)");
    for sample in [100, 500] {
        let out = format!("audit-{sample}");
        std::fs::remove_dir_all(dir.join(&out)).ok();
        let n = sample.to_string();
        let args = [
            "audit",
            "--quiet",
            "--dataset",
            "built",
            "--out",
            &out,
            "--sample",
            &n,
            "--jobs",
            "2",
        ];
        let (wall, rss) = run(bin, &args, &dir);
        let key: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(&out).join("key.json")).expect("key"))
                .expect("json");
        let items = key["items"].as_array().map_or(0, Vec::len);
        println!(
            "  --sample {sample:>3}: {items} items in {wall:.1} s = {:.1} previews/s, peak RSS {rss:.0} MB",
            items as f64 / wall
        );
        // A rerun keeps every finished preview: the cost of checking them.
        let (again, _) = run(bin, &args, &dir);
        println!("               rerun (all kept) {again:.1} s");
    }
    let (wall, rss) = run(
        bin,
        &[
            "sync-check",
            "--quiet",
            "--dataset",
            "built",
            "--jobs",
            "2",
            "--json",
        ],
        &dir,
    );
    println!(
        "  sync-check over {episodes} episodes, 41 shifts each: {wall:.1} s, peak RSS {rss:.0} MB"
    );
    let out = std::process::Command::new(bin)
        .args(["sync-check", "--quiet", "--dataset", "built", "--jobs", "2"])
        .current_dir(&dir)
        .output()
        .expect("sync-check");
    print!("{}", String::from_utf8_lossy(&out.stdout));
}
