// Hostile input of the shared surfaces, third pass: a downloaded dataset, pack or sync model
// must never write outside its folder, hang a reader, or change what was pinned. Each test
// is one reproducer of a defect found by trying the tool as a hostile user would.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use openx_sound::transform::pack::Pack;
use serde_json::{json, Value};

use crate::util;

/// The sample built once (6 episodes, two splits): the tree every dataset test edits a copy of.
pub fn built() -> &'static Path {
    static BUILT: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &BUILT
        .get_or_init(|| {
            let tmp = tempfile::tempdir().unwrap();
            let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
            let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
            assert_eq!(code, 0, "{err}");
            let out = tmp.path().join("out");
            (tmp, out)
        })
        .1
}

/// A copy of the built tree (files and folders), for a test to spoil.
fn copy_tree(dir: &Path) -> (tempfile::TempDir, PathBuf) {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            let t = to.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                copy(&e.path(), &t);
            } else {
                std::fs::copy(e.path(), &t).unwrap();
            }
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    copy(dir, &root);
    (tmp, root)
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

/// An error with its causes, as the CLI prints it.
fn full(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut at = e.source();
    while let Some(c) = at {
        out.push_str(&format!(": {c}"));
        at = c.source();
    }
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs the CLI with a deadline: a reader that hangs fails the test instead of the suite.
fn run_within(secs: u64, args: &[&str]) -> (i32, String, String) {
    let mut child = util::bin()
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let out = child.wait_with_output().unwrap();
            return (
                status.code().unwrap_or(-1),
                String::from_utf8_lossy(&out.stdout).into(),
                String::from_utf8_lossy(&out.stderr).into(),
            );
        }
        if start.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            panic!("{args:?} did not finish in {secs} s (a reader hung)");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Renames the tree's only dataset to `name` everywhere dataset.json names it.
fn rename_dataset(root: &Path, name: &str) {
    edit_json(&root.join("dataset.json"), |v| {
        v["datasets"][0]["name"] = json!(name);
        for sh in v["shards"].as_array_mut().unwrap() {
            sh["dataset"] = json!(name);
        }
        for e in v["episodes"].as_array_mut().unwrap() {
            e["dataset"] = json!(name);
        }
    });
}

#[test]
fn an_export_never_writes_where_a_dataset_json_name_points() {
    let (tmp, root) = copy_tree(built());
    let victim = tmp.path().join("victim");
    std::fs::create_dir_all(victim.join("meta")).unwrap();
    std::fs::write(victim.join("meta/info.json"), "the user's").unwrap();
    for name in [
        format!("../../{}", victim.file_name().unwrap().to_str().unwrap()),
        victim.display().to_string(),
        String::new(),
        ".".into(),
    ] {
        let (_t, r) = copy_tree(&root);
        rename_dataset(&r, &name);
        for format in ["lerobot", "mcap", "rlds"] {
            let out = r.parent().unwrap().join(format!("x-{format}"));
            let (code, stdout, err) = util::run(&[
                "export",
                "-q",
                "--dataset",
                s(&r),
                "--format",
                format,
                "--out",
                s(&out),
            ]);
            assert_eq!(code, 2, "{name:?} {format}: {stdout}{err}");
            assert!(err.contains("datasets[0].name"), "{name:?} {format}: {err}");
            assert!(!out.exists(), "{format}: the export claimed a folder first");
        }
        let (code, stdout, _) = util::run(&["validate", s(&r)]);
        assert_eq!(code, 2, "validate called {name:?} valid: {stdout}");
    }
    assert_eq!(
        std::fs::read_to_string(victim.join("meta/info.json")).unwrap(),
        "the user's"
    );
    // Episodes of a dataset no datasets[] entry has: refused, not "0 files" and exit 0.
    edit_json(&root.join("dataset.json"), |v| {
        v["episodes"][0]["dataset"] = json!("elsewhere");
    });
    let out = tmp.path().join("x");
    let (code, _, err) = util::run(&[
        "export",
        "-q",
        "--dataset",
        s(&root),
        "--format",
        "lerobot",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("episodes[0]"), "{err}");
}

#[test]
fn an_export_skips_an_episode_whose_step_count_is_not_its_shards() {
    let first = |v: &Value| v["episodes"][0]["num_steps"].as_u64().unwrap();
    for (what, value) in [
        ("one more", None),
        ("2^63", Some(1u64 << 63)),
        ("fewer", Some(3)),
    ] {
        let (tmp, root) = copy_tree(built());
        edit_json(&root.join("dataset.json"), |v| {
            let n = value.unwrap_or_else(|| first(v) + 1);
            v["episodes"][0]["num_steps"] = json!(n);
        });
        for format in ["mcap", "lerobot", "rlds"] {
            let out = tmp.path().join(format!("x-{format}"));
            let (code, stdout, err) = util::run(&[
                "export",
                "-q",
                "--dataset",
                s(&root),
                "--format",
                format,
                "--out",
                s(&out),
            ]);
            assert_eq!(code, 1, "{what} {format}: {stdout}{err}");
            assert!(
                format!("{stdout}{err}").contains("dataset.json says"),
                "{what} {format}: {stdout}{err}"
            );
        }
    }
}

#[test]
fn a_fifo_among_a_datasets_files_is_refused_by_type_not_waited_on() {
    let (tmp, root) = copy_tree(built());
    let m: Value =
        serde_json::from_slice(&std::fs::read(root.join("dataset.json")).unwrap()).unwrap();
    let shard = root.join(m["shards"][0]["steps"]["path"].as_str().unwrap());
    std::fs::remove_file(&shard).unwrap();
    let c = std::ffi::CString::new(s(&shard)).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    let (code, stdout, _) = run_within(60, &["validate", s(&root)]);
    assert_eq!(code, 2, "{stdout}");
    assert!(stdout.contains("not a regular file"), "{stdout}");
    for format in ["mcap", "lerobot", "rlds"] {
        let out = tmp.path().join(format!("x-{format}"));
        let (code, stdout, err) = run_within(
            60,
            &[
                "export",
                "-q",
                "--dataset",
                s(&root),
                "--format",
                format,
                "--out",
                s(&out),
            ],
        );
        assert_ne!(code, 0, "{format}: {stdout}{err}");
    }
    let (code, _, _) = run_within(
        60,
        &[
            "audit",
            "-q",
            "--dataset",
            s(&root),
            "--sample",
            "2",
            "--out",
            s(&tmp.path().join("a")),
        ],
    );
    assert_ne!(code, 0);
}

/// A copy of the iterative test pack whose velocity graph also names an external weight
/// file: one initializer appended (a protobuf message merges a field given twice), and
/// pack.json's sha256 of the graph updated so only the pinning can refuse it.
fn pack_naming_external(location: &str, declared: Option<&str>) -> (tempfile::TempDir, PathBuf) {
    let (tmp, dir) = util::copy_build(&util::repo().join("tests/data/packs/iterative-linear"));
    fn field(tag: u8, body: &[u8]) -> Vec<u8> {
        let mut out = vec![tag];
        let mut n = body.len();
        loop {
            let b = (n & 0x7f) as u8;
            n >>= 7;
            if n == 0 {
                out.push(b);
                break;
            }
            out.push(b | 0x80);
        }
        out.extend_from_slice(body);
        out
    }
    let entry = [field(0x0a, b"location"), field(0x12, location.as_bytes())].concat();
    let tensor = [
        field(0x0a, b"w_planted"),
        field(0x6a, &entry),
        vec![0x70, 1],
    ]
    .concat();
    let graph = field(0x2a, &tensor);
    let mut bytes = std::fs::read(dir.join("velocity.onnx")).unwrap();
    bytes.extend(field(0x3a, &graph));
    std::fs::write(dir.join("velocity.onnx"), &bytes).unwrap();
    std::fs::write(dir.join("weights.bin"), [0u8; 16]).unwrap();
    std::fs::write(dir.join("other.bin"), [1u8; 16]).unwrap();
    let sha = |b: &[u8]| openx_sound::digest::sha256_reader(b).unwrap().0;
    edit_json(&dir.join("pack.json"), |v| {
        v["graphs"]["velocity"]["sha256"] = json!(sha(&bytes));
        if let Some(file) = declared {
            let data = std::fs::read(dir.join(file)).unwrap();
            v["graphs"]["velocity"]["external_data"] = json!({"file": file, "sha256": sha(&data)});
            v["format_version"] = json!(2);
        }
    });
    (tmp, dir)
}

#[test]
fn a_pack_loads_only_weights_its_pack_json_pins() {
    // The graph names a file pack.json does not hash: refused.
    let (_t, dir) = pack_naming_external("weights.bin", None);
    let e = Pack::load(&dir).unwrap_err().to_string();
    assert!(
        e.contains("\"weights.bin\"") && e.contains("not pinned"),
        "{e}"
    );
    // It names another file than the one pack.json hashes for it: refused.
    let (_t, dir) = pack_naming_external("other.bin", Some("weights.bin"));
    let e = Pack::load(&dir).unwrap_err().to_string();
    assert!(
        e.contains("\"other.bin\"") && e.contains("weights.bin"),
        "{e}"
    );
    // Out of the folder, or absolute: refused even when it "matches".
    let (_t, dir) = pack_naming_external("../weights.bin", Some("weights.bin"));
    assert!(Pack::load(&dir).is_err());
    // Exactly the pinned file: the pack loads, and a changed weight file is caught.
    let (_t, dir) = pack_naming_external("./weights.bin", Some("weights.bin"));
    Pack::load(&dir).unwrap();
    std::fs::write(dir.join("weights.bin"), [9u8; 16]).unwrap();
    let e = Pack::load(&dir).unwrap_err().to_string();
    assert!(e.contains("external data") && e.contains("sha256"), "{e}");
}

#[test]
fn a_packs_files_are_confined_regular_and_bounded() {
    let src = util::repo().join("tests/data/packs/iterative-linear");
    type Spoil = Box<dyn Fn(&Path)>;
    let cases: Vec<(&str, Spoil, &str)> = vec![
        (
            "dotdot",
            Box::new(|d: &Path| {
                std::fs::copy(d.join("velocity.onnx"), d.parent().unwrap().join("v.onnx")).unwrap();
                edit_json(&d.join("pack.json"), |v| {
                    v["graphs"]["velocity"]["file"] = json!("../v.onnx")
                });
            }),
            "leads out",
        ),
        (
            "absolute",
            Box::new(|d: &Path| {
                edit_json(&d.join("pack.json"), |v| {
                    v["graphs"]["velocity"]["file"] = json!("/dev/zero")
                });
            }),
            "absolute",
        ),
        (
            "symlink out",
            Box::new(|d: &Path| {
                std::os::unix::fs::symlink("/dev/zero", d.join("zero.onnx")).unwrap();
                edit_json(&d.join("pack.json"), |v| {
                    v["graphs"]["velocity"]["file"] = json!("zero.onnx")
                });
            }),
            "symlink",
        ),
        (
            "fifo",
            Box::new(|d: &Path| {
                let c = std::ffi::CString::new(d.join("fifo.onnx").to_str().unwrap()).unwrap();
                assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
                edit_json(&d.join("pack.json"), |v| {
                    v["graphs"]["velocity"]["file"] = json!("fifo.onnx")
                });
            }),
            "not a regular file",
        ),
    ];
    for (what, spoil, want) in cases {
        let (_t, dir) = util::copy_build(&src);
        spoil(&dir);
        let started = Instant::now();
        let e = full(&Pack::load(&dir).unwrap_err());
        assert!(e.contains(want), "{what}: {e}");
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "{what}: took {:?}",
            started.elapsed()
        );
    }
    // A sync model's folder given as a pack says which it is.
    let e = Pack::load(&util::repo().join("tests/data/packs/sync-twin"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("sync model") && e.contains("--sync-model"),
        "{e}"
    );
}

#[test]
fn a_planted_symlink_under_an_output_is_refused_not_written_through() {
    let tmp = tempfile::tempdir().unwrap();
    let elsewhere = tmp.path().join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    // An audit whose media folder links elsewhere.
    let out = tmp.path().join("audit");
    std::fs::create_dir_all(&out).unwrap();
    std::os::unix::fs::symlink(&elsewhere, out.join("media")).unwrap();
    let (code, _, err) = util::run(&[
        "audit",
        "-q",
        "--dataset",
        s(built()),
        "--sample",
        "2",
        "--out",
        s(&out),
    ]);
    assert_ne!(code, 0, "{err}");
    assert!(
        std::fs::read_dir(&elsewhere).unwrap().next().is_none(),
        "written through media"
    );
    // A build whose own folder links elsewhere.
    let build_out = tmp.path().join("b");
    std::fs::create_dir_all(&build_out).unwrap();
    std::os::unix::fs::symlink(&elsewhere, build_out.join(".openx-sound")).unwrap();
    let m = util::one_dataset_manifest(tmp.path(), s(&build_out), &util::sample_build(), "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", s(&m)]);
    assert_ne!(code, 0, "{err}");
    assert!(err.contains("symlink"), "{err}");
    assert!(
        std::fs::read_dir(&elsewhere).unwrap().next().is_none(),
        "written through .openx-sound"
    );
}

#[test]
fn an_audit_and_an_export_never_share_a_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x");
    let (code, _, err) = util::run(&[
        "export",
        "-q",
        "--dataset",
        s(built()),
        "--format",
        "mcap",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = util::run(&[
        "audit",
        "-q",
        "--dataset",
        s(built()),
        "--sample",
        "2",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("claimed by openx-sound export") || err.contains("not empty"),
        "{err}"
    );
    // Started together on one empty folder, many times: never both.
    for round in 0..6 {
        let out = tmp.path().join(format!("race-{round}"));
        let a = util::bin()
            .args([
                "audit",
                "-q",
                "--dataset",
                s(built()),
                "--sample",
                "2",
                "--out",
                s(&out),
            ])
            .output();
        let e = util::bin()
            .args([
                "export",
                "-q",
                "--dataset",
                s(built()),
                "--format",
                "mcap",
                "--out",
                s(&out),
            ])
            .spawn()
            .unwrap()
            .wait()
            .unwrap();
        let a = a.unwrap();
        assert!(
            !(a.status.success() && e.success()),
            "round {round}: both claimed {}",
            out.display()
        );
    }
}

#[test]
fn audit_score_never_writes_its_page_over_an_input() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("a");
    let (code, _, err) = util::run(&[
        "audit",
        "-q",
        "--dataset",
        s(built()),
        "--sample",
        "4",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 0, "{err}");
    let key = out.join("key.json");
    let before = std::fs::read(&key).unwrap();
    let sheet = out.join("annotator-1/sheet.csv");
    let (code, _, err) = util::run(&[
        "audit",
        "score",
        "--key",
        s(&key),
        s(&sheet),
        "--html",
        s(&key),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("one of the score's inputs"), "{err}");
    assert_eq!(std::fs::read(&key).unwrap(), before);
    // --sample 0 and --annotators 0 are refused, not quietly bent.
    for flags in [["--sample", "0"], ["--annotators", "0"]] {
        let mut args = vec!["audit", "-q", "--dataset", s(built()), "--out"];
        let o = tmp.path().join(flags[0].trim_start_matches('-'));
        args.push(s(&o));
        args.extend_from_slice(&flags);
        let (code, _, err) = util::run(&args);
        assert_eq!(code, 2, "{flags:?}: {err}");
    }
}

#[test]
fn sync_check_refuses_a_bad_jitter_and_a_malformed_events_file() {
    let tmp = tempfile::tempdir().unwrap();
    let events = util::repo().join("sample/oxs_tabletop/events.json");
    for j in ["inf", "nan", "-1", "5000"] {
        let (code, _, err) = util::run(&[
            "sync-check",
            "-q",
            "--dataset",
            s(built()),
            "--impulses",
            s(&events),
            &format!("--jitter-ms={j}"),
        ]);
        assert_eq!(code, 2, "jitter {j}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let good: Value = serde_json::from_slice(&std::fs::read(&events).unwrap()).unwrap();
    type Edit = Box<dyn Fn(&mut Value)>;
    let spoil: Vec<(&str, Edit)> = vec![
        (
            "a string step",
            Box::new(|v: &mut Value| v["episodes"][0]["events"][0]["step"] = json!("3")),
        ),
        (
            "a negative step",
            Box::new(|v: &mut Value| v["episodes"][0]["events"][0]["step"] = json!(-2)),
        ),
        (
            "a step past the end",
            Box::new(|v: &mut Value| v["episodes"][0]["events"][0]["step"] = json!(100000)),
        ),
        (
            "an episode twice",
            Box::new(|v: &mut Value| {
                let e = v["episodes"][0].clone();
                v["episodes"].as_array_mut().unwrap().push(e);
            }),
        ),
    ];
    for (what, f) in spoil {
        let mut v = good.clone();
        f(&mut v);
        let p = tmp.path().join("events.json");
        std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
        let (code, stdout, err) = util::run(&[
            "sync-check",
            "-q",
            "--dataset",
            s(built()),
            "--impulses",
            s(&p),
        ]);
        assert_ne!(code, 0, "{what}: scored silently: {stdout}");
        assert!(!err.contains("panicked"), "{what}: {err}");
    }
}

#[test]
fn a_report_never_fails_on_a_second_opinion_it_cannot_read() {
    let (_t, root) = copy_tree(built());
    // What an older tool wrote for a model that gave NaN: a null confidence.
    std::fs::write(
        root.join("sync-model.json"),
        r#"{"id": "x", "episodes": [{"model": {"windows": [{"confidence": null}]}}]}"#,
    )
    .unwrap();
    openx_sound::report::write(&root).unwrap();
    assert!(root.join("report.html").is_file());
}
