//! Reading sources: planning time and memory as the episode count grows, and read
//! throughput from a local S3 server (moto) and an HTTP range server against local disk.
//! Each figure is one fresh `openx-sound plan` process (which reads, CRC-checks, hashes and
//! decodes every selected record) at the default jobs.
//! `cargo bench --bench sources` (`OXS_BENCH_PLAN_EPISODES=a,b` for other planning sizes).
//! Needs `scripts/setup.sh` (moto_server and boto3 in target/pyenv).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

#[path = "common/mod.rs"]
// Only `run`: the sets here are sources, not built datasets.
#[allow(dead_code)]
mod common;
use common::run;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn dir_bytes(d: &Path) -> u64 {
    std::fs::read_dir(d)
        .map(|es| {
            es.filter_map(|e| e.ok())
                .map(|e| e.metadata().map_or(0, |m| m.len()))
                .sum()
        })
        .unwrap_or(0)
}

/// A synthetic source of `episodes` at `side` px, made once under the bench folder.
fn source(dir: &Path, episodes: usize, side: u32) -> PathBuf {
    let name = format!("src-{episodes}-{side}");
    let build = dir.join(&name).join("oxs_tabletop/1.0.0");
    if !build.join("dataset_info.json").exists() {
        let (n, s) = (episodes.to_string(), side.to_string());
        run(
            env!("CARGO_BIN_EXE_openx-sound"),
            &[
                "make-sample",
                "--out",
                &name,
                "--episodes",
                &n,
                "--side",
                &s,
                "--quiet",
            ],
            dir,
        );
    }
    build
}

/// `plan` over one dataset at `path` (with `env`): (wall s, peak RSS MB).
fn plan(dir: &Path, path: &str, env: &[(&str, &str)]) -> (f64, f64) {
    let m = dir.join("plan.yaml");
    std::fs::write(
        &m,
        format!("version: 1\noutput: out\ndatasets:\n  - path: {path}\n    control_hz: 10\n"),
    )
    .expect("manifest");
    for (k, v) in env {
        std::env::set_var(k, v);
    }
    let r = run(
        env!("CARGO_BIN_EXE_openx-sound"),
        &["plan", "--manifest", "plan.yaml", "--quiet"],
        dir,
    );
    for (k, _) in env {
        std::env::remove_var(k);
    }
    r
}

struct Server(Child);
impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("port")
}

fn main() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench-sources");
    std::fs::create_dir_all(&dir).expect("bench dir");
    println!("openx-sound sources benchmark (plan = read + CRC + sha256 + decode of every record)");
    let sizes: Vec<usize> = std::env::var("OXS_BENCH_PLAN_EPISODES")
        .ok()
        .map(|v| v.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_else(|| vec![1000, 4000]);
    for n in sizes {
        let src = source(&dir, n, 16);
        let mb = dir_bytes(&src) as f64 / 1e6;
        let (wall, rss) = plan(&dir, &src.display().to_string(), &[]);
        println!(
            "  planning {n} episodes ({mb:.0} MB, {:.0} KB/episode): {wall:.2} s = {:.0} episodes/s, {:.0} MB/s, peak RSS {rss:.0} MB; at 120 000 such episodes: {:.0} s",
            mb * 1e3 / n as f64,
            n as f64 / wall,
            mb / wall,
            120_000.0 * wall / n as f64
        );
    }
    // Throughput: the 200-episode 256x256 set from disk, from HTTP ranges, from S3.
    let src = source(&dir, 200, 256);
    let mb = dir_bytes(&src) as f64 / 1e6;
    let (wall, _) = plan(&dir, &src.display().to_string(), &[]);
    println!(
        "  local disk: {mb:.0} MB in {wall:.2} s = {:.0} MB/s",
        mb / wall
    );
    let root = src.parent().and_then(Path::parent).expect("root");
    let mut http = Command::new("python3")
        .arg(repo().join("tests/remote/serve.py"))
        .arg(root)
        .stdout(Stdio::piped())
        .spawn()
        .expect("range server");
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(http.stdout.take().expect("stdout")),
        &mut line,
    )
    .expect("port");
    let _http = Server(http);
    let url = format!("http://127.0.0.1:{}/oxs_tabletop/1.0.0", line.trim());
    let (wall, _) = plan(&dir, &url, &[]);
    println!(
        "  HTTP range server (Python, loopback): {mb:.0} MB in {wall:.2} s = {:.0} MB/s",
        mb / wall
    );
    let port = free_port();
    let endpoint = format!("http://127.0.0.1:{port}");
    let moto = Command::new(repo().join("target/pyenv/bin/moto_server"))
        .args(["-H", "127.0.0.1", "-p", &port.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("moto_server (scripts/setup.sh)");
    let _moto = Server(moto);
    let t = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t.elapsed().as_secs() < 60, "moto did not start");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let aws = [
        ("AWS_ACCESS_KEY_ID", "test"),
        ("AWS_SECRET_ACCESS_KEY", "test"),
        ("AWS_DEFAULT_REGION", "us-east-1"),
    ];
    let put = Command::new(repo().join("target/pyenv/bin/python"))
        .arg(repo().join("tests/remote/s3_put.py"))
        .args([&endpoint, "oxe-bench", "oxs_tabletop/1.0.0"])
        .arg(&src)
        .envs(aws)
        .output()
        .expect("upload");
    assert!(
        put.status.success(),
        "{}",
        String::from_utf8_lossy(&put.stderr)
    );
    let mut env = aws.to_vec();
    env.push(("AWS_ENDPOINT_URL", &endpoint));
    let (wall, _) = plan(&dir, "s3://oxe-bench/oxs_tabletop/1.0.0", &env);
    println!(
        "  S3 (moto, loopback): {mb:.0} MB in {wall:.2} s = {:.0} MB/s",
        mb / wall
    );
}
