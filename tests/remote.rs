//! Remote sources against real servers on 127.0.0.1: an HTTP range server that injects
//! faults (tests/remote/serve.py) and moto's S3 server. A remote build must equal the local
//! build of the same fixture byte for byte; every fault ends in a retry or a clear error.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::util;

fn python() -> PathBuf {
    util::repo().join("target/pyenv/bin/python")
}

/// A server process, killed when the test ends however it ends.
struct Server {
    child: Child,
    port: u16,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Serves `root` with `args` (e.g. `--fault truncate --every 3`), logging requests to `log`.
fn serve(root: &Path, log: &Path, args: &[&str]) -> Server {
    let mut child = Command::new("python3")
        .arg(util::repo().join("tests/remote/serve.py"))
        .arg(root)
        .arg("--log")
        .arg(log)
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("python3 runs the test server");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line.trim().parse().expect("the server prints its port");
    Server { child, port }
}

/// The fixture the remote tests read: a real TFDS build (ds_a, two shards).
fn fixture() -> PathBuf {
    util::fixtures().join("ds_a/1.0.0")
}

/// Builds `path` into `dir/name` with `env`; returns (exit code, stderr, output folder).
fn build(dir: &Path, name: &str, path: &str, env: &[(&str, &str)]) -> (i32, String, PathBuf) {
    let manifest = dir.join(format!("{name}.yaml"));
    std::fs::write(
        &manifest,
        format!("version: 1\noutput: {name}\ndatasets:\n  - path: {path}\n    control_hz: 10\n"),
    )
    .unwrap();
    let mut cmd = util::bin();
    cmd.args(["build", "--manifest"]).arg(&manifest);
    // Small reads: a fixture shard takes many requests, so faults land mid-record.
    cmd.env("OPENX_SOUND_REMOTE_CHUNK", "65536");
    cmd.env_remove("OPENX_SOUND_CACHE");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let (code, err) = within(cmd, Duration::from_secs(300));
    (code, err, dir.join(name))
}

/// Runs `cmd`, killing it if it has not ended in `limit` (a hung read fails the test
/// instead of hanging it); gives its exit code and stderr.
fn within(mut cmd: Command, limit: Duration) -> (i32, String) {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr, &mut s).unwrap();
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "still running after {} s: {}",
                limit.as_secs(),
                reader.join().unwrap()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    (status.code().unwrap_or(-1), reader.join().unwrap())
}

/// Every file of a build's `data/` folder and its dataset.json minus the manifest's hash:
/// what must not depend on where the source was read from.
fn contents(out: &Path) -> Vec<(String, Vec<u8>)> {
    let files = util::built_contents(out);
    assert!(files.len() > 2, "a build with shards: {files:?}");
    files
}

fn faults_logged(log: &Path, fault: &str) -> usize {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.ends_with(&format!(" {fault}")))
        .count()
}

#[test]
fn http_build_equals_local_build_through_every_fault() {
    let tmp = tempfile::tempdir().unwrap();
    let root = fixture();
    let (code, err, local) = build(tmp.path(), "local", &root.display().to_string(), &[]);
    assert_eq!(code, 0, "{err}");
    let want = contents(&local);
    let served = root.parent().unwrap().parent().unwrap();
    for fault in ["none", "truncate", "drop", "error", "delay"] {
        let log = tmp.path().join(format!("{fault}.log"));
        let s = serve(
            served,
            &log,
            &["--fault", fault, "--every", "3", "--delay-ms", "200"],
        );
        let url = format!("http://127.0.0.1:{}/ds_a/1.0.0", s.port);
        let (code, err, out) = build(tmp.path(), fault, &url, &[]);
        assert_eq!(code, 0, "{fault}: {err}");
        if fault != "none" {
            assert!(
                faults_logged(&log, fault) >= 3,
                "{fault}: faults were injected"
            );
        }
        assert!(
            contents(&out) == want,
            "{fault}: the remote build differs from the local one"
        );
    }
}

#[test]
fn a_server_that_always_cuts_bodies_short_is_a_clear_error_not_a_short_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log");
    let s = serve(&fixture(), &log, &["--fault", "truncate", "--every", "1"]);
    let url = format!("http://127.0.0.1:{}", s.port);
    let (code, err, out) = build(tmp.path(), "cut", &url, &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("after 5 attempts") && err.contains(&format!("{url}/ds_a-train.tfrecord")),
        "the error names the object, the range and the retries: {err}"
    );
    // Nothing was written from the partial bodies.
    let ds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(ds["episodes"].as_array().map(Vec::len), Some(0), "{ds}");
    assert!(faults_logged(&log, "truncate") >= 10);
}

#[test]
fn a_second_build_with_a_cache_downloads_no_shard_again() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log");
    let s = serve(&fixture(), &log, &[]);
    let url = format!("http://127.0.0.1:{}", s.port);
    let cache = tmp.path().join("cache");
    let cache_env = [("OPENX_SOUND_CACHE", cache.to_str().unwrap())];
    let (code, err, first) = build(tmp.path(), "first", &url, &cache_env);
    assert_eq!(code, 0, "{err}");
    let records: u64 = std::fs::read_dir(fixture())
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_name().to_string_lossy().contains(".tfrecord"))
        .map(|e| e.metadata().unwrap().len())
        .sum();
    let whole = format!(
        "the build reads the whole records (about {:.1} MB) once",
        records as f64 / 1e6
    );
    // Planning says what it is about to read from the store, and then what it read.
    assert!(
        err.contains(&format!(
            "planning reads the small features of each selected record of ds_a from {url}"
        )) && err.contains(&whole),
        "{err}"
    );
    assert!(
        err.contains("ds_a: planning read 0.0") && err.contains(" MB past the frames of 6 records"),
        "{err}"
    );
    assert!(shard_gets(&log) >= 2);
    let names: Vec<String> = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n != ".openx-sound-cache.key")
        .collect();
    assert_eq!(
        names.len(),
        4,
        "one copy and its record per shard: {names:?}"
    );
    assert_eq!(
        names.iter().filter(|n| n.ends_with(".sha256.json")).count(),
        2
    );
    // A partial copy a killed build left behind (its pid is gone) is swept by the next.
    std::fs::write(cache.join(".copy.999999999-0.partial"), b"partial").unwrap();
    std::fs::write(&log, "").unwrap();
    let (code, err, second) = build(tmp.path(), "second", &url, &cache_env);
    assert_eq!(code, 0, "{err}");
    assert_eq!(shard_gets(&log), 0, "every shard came from the cache");
    assert!(!cache.join(".copy.999999999-0.partial").exists());
    assert!(contents(&first) == contents(&second));
}

#[test]
fn a_remote_path_without_a_build_says_what_is_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let s = serve(&fixture(), &tmp.path().join("log"), &[]);
    let url = format!("http://127.0.0.1:{}/no/such/1.0.0", s.port);
    let (code, err, _) = build(tmp.path(), "missing", &url, &[]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(&url) && err.contains("no dataset_info.json at this URL"),
        "{err}"
    );
}

/// moto's S3 server on a free port, ready to answer.
fn moto() -> Server {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new(util::repo().join("target/pyenv/bin/moto_server"))
        .args(["-H", "127.0.0.1", "-p", &port.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("moto_server (scripts/setup.sh installs it)");
    let server = Server { child, port };
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "moto did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    server
}

const AWS: [(&str, &str); 3] = [
    ("AWS_ACCESS_KEY_ID", "test"),
    ("AWS_SECRET_ACCESS_KEY", "test"),
    ("AWS_DEFAULT_REGION", "us-east-1"),
];

#[test]
fn s3_build_equals_local_build() {
    let tmp = tempfile::tempdir().unwrap();
    let root = fixture();
    let (code, err, local) = build(tmp.path(), "local", &root.display().to_string(), &[]);
    assert_eq!(code, 0, "{err}");
    let s = moto();
    let endpoint = format!("http://127.0.0.1:{}", s.port);
    let put = Command::new(python())
        .arg(util::repo().join("tests/remote/s3_put.py"))
        .args([&endpoint, "oxe-test", "robotics/ds_a/1.0.0"])
        .arg(&root)
        .envs(AWS)
        .output()
        .unwrap();
    assert!(
        put.status.success(),
        "{}",
        String::from_utf8_lossy(&put.stderr)
    );
    let mut env = AWS.to_vec();
    env.push(("AWS_ENDPOINT_URL", &endpoint));
    let (code, err, remote) = build(tmp.path(), "s3", "s3://oxe-test/robotics/ds_a/1.0.0/", &env);
    assert_eq!(code, 0, "{err}");
    assert!(contents(&remote) == contents(&local));
    // Without credentials S3 refuses, and the error says where.
    let (code, err, _) = build(
        tmp.path(),
        "s3_anonymous",
        "s3://oxe-test/robotics/ds_a/1.0.0",
        &[("AWS_ENDPOINT_URL", &endpoint), ("AWS_ACCESS_KEY_ID", "")],
    );
    assert_ne!(code, 0);
    assert!(err.contains("s3://oxe-test/robotics/ds_a/1.0.0"), "{err}");
}

/// Every file under `dir` but those in `skip`, by relative path.
fn tree(dir: &Path, skip: &[&str]) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(dir).unwrap().display().to_string();
            if p.is_dir() {
                stack.push(p);
            } else if !skip.contains(&rel.as_str()) {
                files.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    files
}

#[test]
fn an_rlds_export_reads_a_remote_source_again_and_sources_says_nothing_to_fetch() {
    let tmp = tempfile::tempdir().unwrap();
    let root = fixture();
    let (code, err, local) = build(tmp.path(), "local", &root.display().to_string(), &[]);
    assert_eq!(code, 0, "{err}");
    let s = serve(&root, &tmp.path().join("log"), &[]);
    let url = format!("http://127.0.0.1:{}", s.port);
    let (code, err, remote) = build(tmp.path(), "remote", &url, &[]);
    assert_eq!(code, 0, "{err}");
    let export = |from: &Path, to: &str| {
        let out = tmp.path().join(to);
        let (code, _, err) = util::run(&[
            "export",
            "--dataset",
            from.to_str().unwrap(),
            "--format",
            "rlds",
            "--out",
            out.to_str().unwrap(),
            "-q",
        ]);
        assert_eq!(code, 0, "{err}");
        // The claim and summary name the dataset they came from; the files must not.
        tree(
            &out,
            &[
                "export.json",
                ".export-claim.json",
                ".openx-sound-claim.json",
            ],
        )
    };
    // The write-back re-reads every source record (from the store, for the remote build).
    assert!(export(&local, "ex_local") == export(&remote, "ex_remote"));
    let (code, out, err) = util::run(&[
        "sources",
        "--manifest",
        tmp.path().join("remote.yaml").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains(&format!("read from {url}"))
            && out.contains("nothing to fetch")
            && !out.contains("gsutil")
            && out.contains("ds_a-train.tfrecord-00000-of-00002  "),
        "{out}"
    );
    assert!(
        !out.contains("size unknown"),
        "sizes come from the store: {out}"
    );
}

#[test]
fn gs_paths_read_the_public_bucket_over_https_ranges() {
    // gs://B/K is read as <endpoint>/B/K, anonymously: here the endpoint is the test server
    // serving the fixtures' folder, so gs://octo_bridge_debug/bridge_dataset/1.0.0 names the
    // real Bridge V2 build.
    let tmp = tempfile::tempdir().unwrap();
    let root = util::fixtures();
    let bridge = root.join("octo_bridge_debug/bridge_dataset/1.0.0");
    let (code, err, local) = build(tmp.path(), "local", &bridge.display().to_string(), &[]);
    assert_eq!(code, 0, "{err}");
    let log = tmp.path().join("log");
    let s = serve(&root, &log, &[]);
    let endpoint = format!("http://127.0.0.1:{}", s.port);
    let env = [("OPENX_SOUND_GCS_ENDPOINT", endpoint.as_str())];
    let url = "gs://octo_bridge_debug/bridge_dataset/1.0.0";
    let (code, err, gs) = build(tmp.path(), "gs", url, &env);
    assert_eq!(code, 0, "{err}");
    assert!(contents(&gs) == contents(&local));
    let requests = std::fs::read_to_string(&log).unwrap();
    assert!(
        requests
            .contains("GET /octo_bridge_debug/bridge_dataset/1.0.0/bridge_dataset-train.tfrecord"),
        "{requests}"
    );
    // Planning skimmed past the frames and the build fetched each record once, in one
    // ranged read of exactly its bytes.
    let shards: u64 = std::fs::read_dir(&bridge)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().contains(".tfrecord"))
        .map(|p| std::fs::metadata(p).unwrap().len())
        .sum();
    let (gets, bytes) = shard_reads(&log);
    eprintln!("build: {gets} shard GETs, {bytes} of {shards} bytes");
    assert!(bytes < shards * 13 / 10, "{bytes} of {shards}");
    std::fs::write(&log, "").unwrap();
    let m = tmp.path().join("gs.yaml");
    let out = util::bin()
        .args(["plan", "--json", "--manifest"])
        .arg(&m)
        .env("OPENX_SOUND_GCS_ENDPOINT", &endpoint)
        .output()
        .unwrap();
    assert!(out.status.success());
    let (gets, bytes) = shard_reads(&log);
    eprintln!("plan: {gets} shard GETs, {bytes} of {shards} bytes");
    assert!(bytes * 4 < shards, "planning fetched {bytes} of {shards}");
    assert!(gets <= 4 * 100, "{gets} requests for 100 records");
    let plan: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // The train split's 25 episodes: an entry without `splits:` takes train only.
    assert_eq!(plan["units"].as_array().unwrap().len(), 25);
}

/// Ranged GETs of shard files in a server log, and the bytes they asked for.
fn shard_reads(log: &Path) -> (usize, u64) {
    let text = std::fs::read_to_string(log).unwrap();
    let ranges: Vec<(u64, u64)> = text
        .lines()
        .filter(|l| l.starts_with("GET") && l.contains(".tfrecord"))
        .filter_map(|l| {
            let r = l.split(' ').nth(2)?.strip_prefix("bytes=")?;
            let (a, b) = r.split_once('-')?;
            Some((a.parse().ok()?, b.parse().ok()?))
        })
        .collect();
    let bytes = ranges.iter().map(|(a, b)| b + 1 - a).sum();
    (ranges.len(), bytes)
}

/// GETs of shard files in a server log, ranged or not.
fn shard_gets(log: &Path) -> usize {
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .filter(|l| l.starts_with("GET") && l.contains(".tfrecord"))
        .count()
}

/// Asserts the build at `out` wrote no episode: how a build whose every shard the server
/// spoils must end.
fn assert_nothing_written(out: &Path) {
    let ds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(ds["episodes"].as_array().map(Vec::len), Some(0), "{ds}");
}

#[test]
fn a_server_claiming_more_bytes_than_dataset_info_publishes_fails_the_shard_before_reading_it() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log");
    // Every HEAD of a shard says 1 TiB; every GET body would never end.
    let s = serve(&fixture(), &log, &["--fault", "oversize", "--every", "1"]);
    let url = format!("http://127.0.0.1:{}", s.port);
    let cache = tmp.path().join("cache");
    let (code, err, out) = build(
        tmp.path(),
        "oversize",
        &url,
        &[("OPENX_SOUND_CACHE", cache.to_str().unwrap())],
    );
    assert_ne!(code, 0, "{err}");
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fixture().join("dataset_info.json")).unwrap())
            .unwrap();
    let num_bytes = info["splits"][0]["numBytes"].as_str().unwrap();
    assert!(
        err.contains(&format!("{url}/ds_a-train.tfrecord-00000-of-00002"))
            && err.contains("the server says it is 1099511627776 bytes")
            && err.contains(&format!("numBytes {num_bytes} plus 16 bytes of framing")),
        "the error names the shard and both figures: {err}"
    );
    let cached: u64 = std::fs::read_dir(&cache)
        .map(|d| d.map(|e| e.unwrap().metadata().unwrap().len()).sum())
        .unwrap_or(0);
    assert_eq!(cached, 0, "nothing was cached");
    assert_eq!(shard_gets(&log), 0, "no shard body was asked for");
    if out.join("dataset.json").exists() {
        assert_nothing_written(&out);
    }
}

#[test]
fn a_body_longer_than_the_range_asked_is_refused_at_once_not_collected() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log");
    let s = serve(&fixture(), &log, &["--fault", "endless", "--every", "1"]);
    let url = format!("http://127.0.0.1:{}", s.port);
    let (code, err, out) = build(tmp.path(), "endless", &url, &[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("the server sent more than the") && err.contains("ds_a-train.tfrecord"),
        "{err}"
    );
    assert!(!err.contains("attempts"), "not retried: {err}");
    assert_nothing_written(&out);
}

#[test]
fn a_dripping_server_is_a_stall_reported_at_once_even_when_quiet() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log");
    let s = serve(&fixture(), &log, &["--fault", "drip", "--every", "1"]);
    let url = format!("http://127.0.0.1:{}", s.port);
    let manifest = tmp.path().join("drip.yaml");
    std::fs::write(
        &manifest,
        format!("version: 1\noutput: drip\ndatasets:\n  - path: {url}\n    control_hz: 10\n"),
    )
    .unwrap();
    let mut cmd = util::bin();
    cmd.args(["build", "--quiet", "--manifest"])
        .arg(&manifest)
        .env("OPENX_SOUND_REMOTE_CHUNK", "65536")
        .env("OPENX_SOUND_REMOTE_STALL_SECS", "1")
        .env_remove("OPENX_SOUND_CACHE");
    let (code, err) = within(cmd, Duration::from_secs(120));
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("warning: reading bytes")
            && err.contains("stalled (")
            && err.contains("below 1024 bytes a second"),
        "the first stall is said, even with --quiet: {err}"
    );
    assert!(err.contains("after 2 stalled attempts"), "{err}");
    assert_eq!(
        err.matches("warning: reading bytes").count(),
        1,
        "said once: {err}"
    );
    assert_nothing_written(&tmp.path().join("drip"));
}

/// Spoils a cached copy (its path, its record's path).
type Spoil = fn(&Path, &Path);

#[test]
fn a_cached_copy_that_is_not_the_object_is_fetched_again() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log");
    let s = serve(&fixture(), &log, &[]);
    let url = format!("http://127.0.0.1:{}", s.port);
    let cache = tmp.path().join("cache");
    let cache_env = [("OPENX_SOUND_CACHE", cache.to_str().unwrap())];
    let (code, err, first) = build(tmp.path(), "first", &url, &cache_env);
    assert_eq!(code, 0, "{err}");
    let want = contents(&first);
    let copies = || {
        let mut c: Vec<PathBuf> = std::fs::read_dir(&cache)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| !p.to_string_lossy().ends_with(".sha256.json"))
            // The cache's key (cache.rs) is not a copy.
            .filter(|p| {
                !p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('.'))
            })
            .collect();
        c.sort();
        c
    };
    let record = |p: &Path| PathBuf::from(format!("{}.sha256.json", p.display()));
    // Four ways a copy can be wrong, each of the same size as the object.
    let spoil: [(&str, Spoil); 4] = [
        ("garbage with its record", |copy, _| {
            let n = std::fs::metadata(copy).unwrap().len() as usize;
            std::fs::write(copy, vec![0x5a; n]).unwrap();
        }),
        (
            "the other shard's bytes, cut to size, without a record",
            |copy, record| {
                // A copy planted by hand: real TFRecord bytes, no record of what it is.
                let n = std::fs::metadata(copy).unwrap().len() as usize;
                let mut b =
                    std::fs::read(fixture().join("ds_a-train.tfrecord-00001-of-00002")).unwrap();
                b.resize(n, 0);
                std::fs::write(copy, b).unwrap();
                std::fs::remove_file(record).unwrap();
            },
        ),
        ("one flipped byte, record intact", |copy, _| {
            let mut b = std::fs::read(copy).unwrap();
            let mid = b.len() / 2;
            b[mid] ^= 1;
            std::fs::write(copy, b).unwrap();
        }),
        (
            "a changed copy planted with a record that matches it",
            |copy, record| {
                // What an unkeyed record allowed: the same size, other bytes, and a record
                // whose public facts and sha256 agree with them. Only the cache's key tells.
                let mut b = std::fs::read(copy).unwrap();
                let mid = b.len() / 2;
                b[mid] ^= 1;
                std::fs::write(copy, &b).unwrap();
                let mut r: serde_json::Value =
                    serde_json::from_slice(&std::fs::read(record).unwrap()).unwrap();
                r["sha256"] =
                    serde_json::json!(openx_sound::digest::sha256_reader(&b[..]).unwrap().0);
                std::fs::write(record, serde_json::to_vec(&r).unwrap()).unwrap();
            },
        ),
    ];
    for (i, (how, f)) in spoil.iter().enumerate() {
        let copy = copies()[0].clone();
        f(&copy, &record(&copy));
        std::fs::write(&log, "").unwrap();
        let (code, err, again) = build(tmp.path(), &format!("again{i}"), &url, &cache_env);
        assert_eq!(code, 0, "{how}: {err}");
        assert!(
            err.contains("is not used") && err.contains("fetching the object again"),
            "{how}: {err}"
        );
        assert!(shard_gets(&log) >= 1, "{how}: the copy was fetched again");
        assert!(
            contents(&again) == want,
            "{how}: the build read the spoiled copy"
        );
        assert!(
            record(&copies()[0]).exists(),
            "{how}: the new copy has its record"
        );
    }
}

#[test]
fn a_copy_spoiled_on_the_way_fails_its_record_check_and_is_fetched_again() {
    // The server flips a byte in each object's first whole fetch: the copy hashes to what
    // arrived, so only the records' own CRCs can tell, and a copy kept would skip an
    // episode on every run.
    let tmp = tempfile::tempdir().unwrap();
    let (code, err, local) = build(tmp.path(), "local", &fixture().display().to_string(), &[]);
    assert_eq!(code, 0, "{err}");
    let log = tmp.path().join("log");
    // Served as the local build's folder is named, so both name the dataset alike.
    let served = fixture().parent().unwrap().parent().unwrap().to_path_buf();
    let s = serve(&served, &log, &["--fault", "flip"]);
    let url = format!("http://127.0.0.1:{}/ds_a/1.0.0", s.port);
    let cache = tmp.path().join("cache");
    let cache_env = [("OPENX_SOUND_CACHE", cache.to_str().unwrap())];
    let (code, err, remote) = build(tmp.path(), "remote", &url, &cache_env);
    assert_eq!(code, 0, "{err}");
    assert!(
        faults_logged(&log, "flip") >= 1,
        "no fetch was spoiled: {}",
        std::fs::read_to_string(&log).unwrap()
    );
    assert!(
        err.contains("fails its check") && err.contains("fetching it again"),
        "{err}"
    );
    assert!(
        contents(&remote) == contents(&local),
        "a spoiled copy was read"
    );
    // The copies kept are the objects: a second build reads them and fetches nothing.
    std::fs::write(&log, "").unwrap();
    let (code, err, again) = build(tmp.path(), "again", &url, &cache_env);
    assert_eq!(code, 0, "{err}");
    assert_eq!(shard_gets(&log), 0, "every shard came from the cache");
    assert!(contents(&again) == contents(&local));
}

#[test]
fn a_redirect_to_another_host_is_refused_unless_allowed_and_then_reported() {
    let tmp = tempfile::tempdir().unwrap();
    let root = fixture();
    let (code, err, local) = build(tmp.path(), "local", &root.display().to_string(), &[]);
    assert_eq!(code, 0, "{err}");
    // Served from the folder above the dataset, so the version folder keeps its name.
    let served = root.parent().unwrap().parent().unwrap();
    let other = serve(served, &tmp.path().join("other.log"), &[]);
    // The same machine by another name: another host to the client.
    let elsewhere = format!("http://localhost:{}", other.port);
    let first = serve(
        served,
        &tmp.path().join("first.log"),
        &["--redirect-to", &elsewhere],
    );
    let url = format!("http://127.0.0.1:{}/ds_a/1.0.0", first.port);
    let (code, err, out) = build(tmp.path(), "refused", &url, &[]);
    assert_ne!(code, 0, "{err}");
    assert!(
        err.contains("redirect to another host refused")
            && err.contains(&format!(
                "OPENX_SOUND_ALLOW_REDIRECTS=localhost:{}",
                other.port
            )),
        "the error names the hosts and the way to allow it: {err}"
    );
    let other_gets = || {
        std::fs::read_to_string(tmp.path().join("other.log"))
            .unwrap()
            .lines()
            .filter(|l| l.contains(".tfrecord"))
            .count()
    };
    assert_eq!(other_gets(), 0, "nothing was read from the other host");
    if out.join("dataset.json").exists() {
        assert_nothing_written(&out);
    }
    let allow = format!("localhost:{}", other.port);
    let (code, err, out) = build(
        tmp.path(),
        "allowed",
        &url,
        &[("OPENX_SOUND_ALLOW_REDIRECTS", &allow)],
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains(&format!(
            "redirects reads to http://localhost:{}",
            other.port
        )),
        "a followed redirect is reported: {err}"
    );
    assert!(other_gets() > 0);
    assert!(contents(&out) == contents(&local), "{err}");
}

#[test]
fn a_cut_transfer_resumes_where_it_stopped_instead_of_starting_over() {
    // Every second ranged GET sends half of what it is asked and closes: the retry must ask
    // only for the rest (before, a read cut short started again at its first byte, so a
    // slow link cut at each request's time limit never finished).
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log");
    let s = serve(&fixture(), &log, &["--fault", "truncate", "--every", "2"]);
    let name = "ds_a-train.tfrecord-00000-of-00002";
    let path = PathBuf::from(format!("http://127.0.0.1:{}/{name}", s.port));
    let meta = openx_sound::source::remote::head(&path).unwrap();
    let want = std::fs::read(fixture().join(name)).unwrap();
    let len = 200_000u64.min(meta.size);
    // The first GET is whole; the second is cut at half and resumed by the third.
    for range in [0..1000, 1000..len] {
        let got = openx_sound::source::remote::read_range(&path, &meta, range.clone()).unwrap();
        assert_eq!(&got[..], &want[range.start as usize..range.end as usize]);
    }
    let starts: Vec<u64> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .filter(|l| l.starts_with("GET"))
        .filter_map(|l| {
            l.split_whitespace()
                .nth(2)?
                .strip_prefix("bytes=")?
                .split('-')
                .next()?
                .parse()
                .ok()
        })
        .collect();
    let half = 1000 + (len - 1000) / 2;
    assert_eq!(
        starts,
        vec![0, 1000, half],
        "the retry asks only for the rest"
    );
}
