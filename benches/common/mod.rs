//! Shared by the benches: run the binary as a fresh process and measure it.

use std::path::Path;
use std::time::Instant;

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
