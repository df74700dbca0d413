// The model at the size it is for: workers sized by memory, weights once per process, and
// the cost known before the build.

use std::path::Path;

use crate::util;

fn build(m: &Path, pack: &Path, jobs: &str, env: &[(&str, &str)]) -> (i32, String) {
    let out = util::bin()
        .args([
            "build",
            "--manifest",
            m.to_str().unwrap(),
            "--pack",
            pack.to_str().unwrap(),
            "--jobs",
            jobs,
        ])
        .envs(env.iter().copied())
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn workers_sharing_one_copy_of_the_weights_give_the_same_bytes() {
    let pack = util::repo().join("tests/data/packs/mmaudio-twin");
    let state = tempfile::tempdir().unwrap();
    let st = state.path().to_str().unwrap();
    let run = |jobs: &str, shared: &str| {
        let tmp = tempfile::tempdir().unwrap();
        let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
        let (code, err) = build(
            &m,
            &pack,
            jobs,
            &[
                ("OPENX_SOUND_SHARED_WEIGHTS", shared),
                ("OPENX_SOUND_STATE_DIR", st),
            ],
        );
        assert_eq!(code, 0, "{err}");
        (tmp, err)
    };
    let (own, _) = run("1", "0");
    let (shared, err) = run("2", "1");
    assert!(
        err.contains("one copy of the weights shared by the workers"),
        "{err}"
    );
    crate::build::assert_same_tree(&own.path().join("out"), &shared.path().join("out"));
}

#[test]
fn a_jobs_that_does_not_fit_in_memory_is_refused_before_any_work_with_the_figures() {
    let state = tempfile::tempdir().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    // Calibrate the reference pack here, then make its peak absurd: the build must refuse.
    let st = state.path().to_str().unwrap();
    let out = util::bin()
        .args([
            "calibrate",
            "-q",
            "--manifest",
            m.to_str().unwrap(),
            "--episodes",
            "1",
        ])
        .env("OPENX_SOUND_STATE_DIR", st)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("CPU s and") && stdout.contains("kept in"),
        "{stdout}"
    );
    let calib = std::fs::read_dir(state.path().join("calibration"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let mut c: serde_json::Value = serde_json::from_slice(&std::fs::read(&calib).unwrap()).unwrap();
    // The plan states the cost it measured.
    let plan = util::bin()
        .args(["plan", "-q", "--manifest", m.to_str().unwrap()])
        .env("OPENX_SOUND_STATE_DIR", st)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&plan.stdout);
    assert!(
        text.contains("cost, before the build")
            && text.contains("CPU-")
            && text.contains("measured by openx-sound calibrate"),
        "{text}"
    );
    c["loaded_rss_mb"] = serde_json::json!(c["base_rss_mb"].as_f64().unwrap() + 1e9);
    std::fs::write(&calib, serde_json::to_vec(&c).unwrap()).unwrap();
    let out = util::bin()
        .args([
            "build",
            "-q",
            "--manifest",
            m.to_str().unwrap(),
            "--jobs",
            "1",
        ])
        .env("OPENX_SOUND_STATE_DIR", st)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--jobs 1 does not fit in memory")
            && err.contains("measured by openx-sound calibrate"),
        "{err}"
    );
    assert!(!tmp.path().join("out/data").exists(), "work started");
}
