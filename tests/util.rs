use std::path::{Path, PathBuf};
use std::process::Command;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[path = "shared/test_data.rs"]
mod test_data;

/// Every RLDS test build in one folder: the vendored real ones and the generated ds_a and
/// ds_b (tests/shared/test_data.rs), prepared once per process.
pub fn fixtures() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| test_data::rlds_fixtures(&repo(), openx_sound::sample::write_fixture))
        .clone()
}

/// The four fixture builds with the name of their TFDS dump.
pub fn fixture_builds() -> Vec<(&'static str, PathBuf)> {
    let f = fixtures();
    vec![
        (
            "octo_bridge_debug",
            f.join("octo_bridge_debug/bridge_dataset/1.0.0"),
        ),
        (
            "tfds_bridge_dummy",
            f.join("tfds_bridge_dummy/bridge/1.0.0"),
        ),
        ("ds_a", f.join("ds_a/1.0.0")),
        ("ds_b", f.join("ds_b/1.0.0")),
    ]
}

pub fn sample_build() -> PathBuf {
    repo().join("sample/oxs_tabletop/1.0.0")
}

/// The manifest line taking every split of the local build at `build` (a manifest entry
/// without `splits:` takes train only): the tests build every episode of their fixtures.
/// Nothing for a path that is not a build folder (a tree of builds, a URL, a missing one).
pub fn all_splits(build: &Path) -> String {
    let Ok(text) = std::fs::read_to_string(build.join("dataset_info.json")) else {
        return String::new();
    };
    let info: serde_json::Value = serde_json::from_str(&text).unwrap();
    let names: Vec<&str> = info["splits"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|s| s["name"].as_str())
        .collect();
    format!("    splits: [{}]\n", names.join(", "))
}

/// Writes `dir/subset.yaml`: one dataset at `build` (10 Hz, every split), output `output`,
/// and `extra` lines under the dataset (an `episodes:` block, say).
pub fn one_dataset_manifest(dir: &Path, output: &str, build: &Path, extra: &str) -> PathBuf {
    let p = dir.join("subset.yaml");
    let body = format!(
        "version: 1\noutput: {output}\ndatasets:\n  - path: {}\n    control_hz: 10\n{}{extra}",
        build.display(),
        if extra.contains("splits:") {
            String::new()
        } else {
            all_splits(build)
        }
    );
    std::fs::write(&p, body).unwrap();
    p
}

/// A copy of the sample whose first train record has a flipped data byte (its data CRC
/// fails): the copy's temp dir, its build dir and the damaged shard file.
pub fn sample_with_a_corrupt_first_record() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let (tmp, sample) = copy_build(&sample_build());
    let shard = sample.join("oxs_tabletop-train.tfrecord-00000-of-00002");
    let mut bytes = std::fs::read(&shard).unwrap();
    let first_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    bytes[12 + first_len / 2] ^= 0x55;
    std::fs::write(&shard, bytes).unwrap();
    (tmp, sample, shard)
}

/// Copies a build directory into a fresh temp dir (tests never modify the shared test data).
pub fn copy_build(src: &Path) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dst = tmp.path().join(src.file_name().unwrap());
    std::fs::create_dir_all(&dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
    }
    (tmp, dst)
}

/// Heap a CLI run may use (`ulimit -d`, which covers brk and private mmaps): an unbounded
/// allocation then fails the test here instead of passing on a machine with room for it.
/// The largest test build peaks near 250 MB.
pub const CLI_DATA_LIMIT_KB: u64 = 2 << 20;

/// A state folder (calibrations) of this test run's own: a calibration the user made on this
/// machine must not change what the tests' builds choose.
fn state_dir() -> &'static Path {
    static DIR: std::sync::OnceLock<tempfile::TempDir> = std::sync::OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().unwrap()).path()
}

/// The CLI, run under [`CLI_DATA_LIMIT_KB`] (`exec` keeps its pid, for the kill tests).
pub fn bin() -> Command {
    let mut c = Command::new("bash");
    c.env("OPENX_SOUND_STATE_DIR", state_dir());
    c.args([
        "-c",
        &format!("ulimit -d {CLI_DATA_LIMIT_KB} && exec \"$0\" \"$@\""),
        env!("CARGO_BIN_EXE_openx-sound"),
    ]);
    c
}

/// Runs the CLI; returns (exit code, stdout, stderr).
pub fn run(args: &[&str]) -> (i32, String, String) {
    let out = bin().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// The decoded episode an events.json entry names (by shard file and record index).
pub fn event_episode<'a>(
    episodes: &'a [openx_sound::model::Episode],
    e: &serde_json::Value,
) -> &'a openx_sound::model::Episode {
    let shard = e["shard_file"].as_str().unwrap();
    let record = e["record_index_in_shard"].as_u64().unwrap();
    episodes
        .iter()
        .find(|x| x.source.shard == shard && x.source.record_index == record)
        .unwrap()
}

#[path = "shared/fixed_pack.rs"]
mod fixed_pack;

/// The reference pack declared fixed (every window padded to 8 s), written into `dir`.
pub fn fixed_reference_pack(dir: &Path) -> PathBuf {
    fixed_pack::fixed_reference_pack(&repo(), dir)
}

/// sha256 of every episode's audio track (f32, little-endian) in episode order: what a
/// build's audio is, whatever else its tables carry (pack identity, timings).
pub fn audio_digest(out: &Path) -> String {
    use sha2::Digest as _;
    let ds = openx_sound::loader::Dataset::open(out).unwrap();
    let mut h = sha2::Sha256::new();
    for e in ds.episodes() {
        for x in ds.episode(e.episode_index).unwrap().audio {
            h.update(x.to_le_bytes());
        }
    }
    hex::encode(h.finalize())
}

/// Every file of a build's `data/` folder, then its dataset.json without the manifest's
/// hash: what must not depend on how the source was read.
pub fn built_contents(out: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    let mut stack = vec![out.join("data")];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(out).unwrap().display().to_string();
                files.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    let mut ds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    ds["build"]["manifest_sha256"] = serde_json::Value::Null;
    files.push(("dataset.json".into(), ds.to_string().into_bytes()));
    files
}
