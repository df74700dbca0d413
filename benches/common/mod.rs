//! Shared by the benches: run the binary as a fresh process and measure it.

#[allow(dead_code)] // not every bench builds long episodes
pub mod long;

use std::path::Path;
use std::time::Instant;

/// This process's own peak RSS so far (VmHWM), MB.
#[allow(dead_code)] // for the benches that measure in process
pub fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Runs the binary with `args`; (wall seconds, peak RSS in MB) of that process alone.
pub fn run(bin: &str, args: &[&str], cwd: &Path) -> (f64, f64) {
    let t = Instant::now();
    // Reaped by wait4 below, which also gives this child's own peak RSS.
    #[allow(clippy::zombie_processes)]
    let child = std::process::Command::new(bin)
        .args(args)
        .current_dir(cwd)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: wait4 writes only the status and the rusage we own; the child is ours.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
    assert!(
        r == pid && libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "{args:?} failed"
    );
    (t.elapsed().as_secs_f64(), ru.ru_maxrss as f64 / 1024.0)
}

/// A synthetic set of `episodes` at `side`x`side` (`make-sample`), built once at `--jobs 2`
/// into `DIR/built` under the bench's temp folder `name`; returns DIR. Later runs reuse it.
pub fn built_set(bin: &str, name: &str, episodes: usize, side: u32) -> std::path::PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    std::fs::create_dir_all(&dir).expect("bench dir");
    if dir.join("built/dataset.json").exists() {
        return dir;
    }
    std::fs::remove_dir_all(dir.join("data")).ok();
    let (n, s) = (episodes.to_string(), side.to_string());
    run(
        bin,
        &[
            "make-sample",
            "--out",
            "data",
            "--episodes",
            &n,
            "--side",
            &s,
        ],
        &dir,
    );
    std::fs::write(
        dir.join("subset.yaml"),
        "version: 1\noutput: built\ndatasets:\n  - path: data/oxs_tabletop/1.0.0\n    control_hz: 10\n",
    )
    .expect("manifest");
    let (wall, rss) = run(
        bin,
        &[
            "build",
            "--manifest",
            "subset.yaml",
            "--quiet",
            "--jobs",
            "2",
        ],
        &dir,
    );
    println!("built {episodes} episodes at {side}x{side} in {wall:.1} s (--jobs 2), peak RSS {rss:.0} MB");
    dir
}
