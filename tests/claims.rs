//! Output folders: build, audit and export write only where they may, however the path is
//! written (`x/..`, relative, symlinked), claim a folder exclusively, refuse folders holding
//! other files, and sweep the temp files of killed runs.

use std::path::Path;
use std::process::Command;

use crate::audit::tree as files;
use crate::util;

/// The CLI run in `cwd`.
fn run_in(cwd: &Path, args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_openx-sound"))
        .current_dir(cwd)
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// A built copy of the sample (2 episodes are enough) under `dir/ds`.
fn built(dir: &Path) -> std::path::PathBuf {
    let m = util::one_dataset_manifest(
        dir,
        "ds",
        &util::sample_build(),
        "    episodes:\n      ranges: [\"0..2\"]\n",
    );
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    dir.join("ds")
}

#[test]
fn no_form_of_an_output_path_writes_over_a_users_files_or_into_the_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let ds = built(root);
    let victim = root.join("victim");
    std::fs::create_dir_all(victim.join("label-studio")).unwrap();
    for f in [
        "export.json",
        "key.json",
        "dataset_info.json",
        "label-studio/tasks.json",
        "notes.txt",
    ] {
        std::fs::write(victim.join(f), b"the user's own").unwrap();
    }
    std::os::unix::fs::symlink(&victim, root.join("link")).unwrap();
    std::os::unix::fs::symlink(&ds, root.join("dslink")).unwrap();
    let before = (files(&victim), files(&ds));
    let ds_s = ds.to_str().unwrap();
    let forms = [
        "victim/x/..",
        "./victim",
        "link",
        "link/../victim",
        "victim/a/b/../..",
    ];
    for out in forms {
        for (what, args) in [
            (
                "audit",
                vec![
                    "audit",
                    "-q",
                    "--dataset",
                    ds_s,
                    "--sample",
                    "2",
                    "--out",
                    out,
                ],
            ),
            (
                "export rlds",
                vec![
                    "export",
                    "-q",
                    "--dataset",
                    ds_s,
                    "--format",
                    "rlds",
                    "--out",
                    out,
                ],
            ),
            (
                "export mcap",
                vec![
                    "export",
                    "-q",
                    "--dataset",
                    ds_s,
                    "--format",
                    "mcap",
                    "--out",
                    out,
                ],
            ),
        ] {
            let (code, err) = run_in(root, &args);
            assert_eq!(code, 2, "{what} --out {out}: {err}");
            // The user's key.json is read as a key and refused; nothing else gets that far.
            assert!(
                err.contains("not empty") || err.contains("key.json"),
                "{what} --out {out}: {err}"
            );
        }
    }
    // Inside the dataset, however written: refused by both.
    for out in ["ds/newsub", "ds/data/x", "dslink/x", "victim/../ds/y"] {
        for args in [
            vec![
                "audit",
                "-q",
                "--dataset",
                "ds",
                "--sample",
                "2",
                "--out",
                out,
            ],
            vec![
                "export",
                "-q",
                "--dataset",
                "ds",
                "--format",
                "mcap",
                "--out",
                out,
            ],
        ] {
            let (code, err) = run_in(root, &args);
            assert_eq!(code, 2, "{args:?}: {err}");
            assert!(err.contains("is inside the dataset"), "{args:?}: {err}");
        }
    }
    // A build whose output is written to land on the user's folder.
    let m = root.join("m.yaml");
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: victim/x/..\ndatasets:\n  - path: {}\n",
            util::sample_build().display()
        ),
    )
    .unwrap();
    let (code, err) = run_in(root, &["build", "-q", "--manifest", "m.yaml"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not empty"), "{err}");
    assert_eq!((files(&victim), files(&ds)), before, "nothing was written");
    assert!(!victim.join("x").exists() && !ds.join("newsub").exists());
}

#[test]
fn an_audit_folder_is_claimed_by_one_audit_and_holds_nothing_else() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = built(tmp.path());
    let ds_s = ds.to_str().unwrap();
    // Two audits of different seeds started together: exactly one is done, the other refused.
    let out = tmp.path().join("a");
    let out_s = out.to_str().unwrap();
    let start = |seed: &str| {
        util::bin()
            .args([
                "audit",
                "-q",
                "--dataset",
                ds_s,
                "--sample",
                "2",
                "--out",
                out_s,
                "--seed",
                seed,
            ])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (start("1"), start("2"));
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let codes = [a.status.code(), b.status.code()];
    assert!(
        codes.contains(&Some(0)) && codes.contains(&Some(2)),
        "{codes:?}"
    );
    let loser = if a.status.code() == Some(2) { &a } else { &b };
    assert!(String::from_utf8_lossy(&loser.stderr).contains("holds another audit"));
    let key: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("key.json")).unwrap()).unwrap();
    let media = std::fs::read_dir(out.join("media")).unwrap().count();
    assert_eq!(
        media,
        2 * key["items"].as_array().unwrap().len(),
        "one audit's media only"
    );
    // A folder whose media/ holds the user's files is not an audit's.
    let mine = tmp.path().join("mine");
    std::fs::create_dir_all(mine.join("media")).unwrap();
    std::fs::write(mine.join("media/holiday.mp4"), b"mine").unwrap();
    let (code, _, err) = util::run(&[
        "audit",
        "-q",
        "--dataset",
        ds_s,
        "--sample",
        "2",
        "--out",
        mine.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("holds files no audit wrote") && err.contains("holiday.mp4"),
        "{err}"
    );
    assert_eq!(std::fs::read_dir(&mine).unwrap().count(), 1);
}

#[test]
fn a_rerun_sweeps_the_temp_files_a_killed_audit_or_export_left() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = built(tmp.path());
    let ds_s = ds.to_str().unwrap();
    let dead = ".i0123456789ab.mp4.4294967-1.partial";
    let audit = tmp.path().join("a");
    let args = [
        "audit",
        "-q",
        "--dataset",
        ds_s,
        "--sample",
        "2",
        "--out",
        audit.to_str().unwrap(),
    ];
    assert_eq!(util::run(&args).0, 0);
    std::fs::write(audit.join("media").join(dead), vec![0; 4096]).unwrap();
    assert_eq!(util::run(&args).0, 0);
    assert!(
        !audit.join("media").join(dead).exists(),
        "the audit's leftover stays"
    );
    for format in ["lerobot", "mcap", "rlds"] {
        let out = tmp.path().join(format);
        let args = [
            "export",
            "-q",
            "--dataset",
            ds_s,
            "--format",
            format,
            "--out",
            out.to_str().unwrap(),
        ];
        assert_eq!(util::run(&args).0, 0);
        let deepest = files(&out)
            .keys()
            .map(|k| out.join(k).parent().unwrap().to_path_buf())
            .max_by_key(|p| p.components().count())
            .unwrap();
        std::fs::write(deepest.join(".file-000.mp4.4294967-1.partial"), b"x").unwrap();
        let before = files(&out).len();
        assert_eq!(util::run(&args).0, 0);
        assert_eq!(
            files(&out).len(),
            before - 1,
            "{format}: the leftover stays"
        );
    }
}
