use serde_json::Value;

use crate::util;

#[test]
fn inspect_json_reports_counts_rate_and_formats() {
    let dir = util::fixtures().join("octo_bridge_debug");
    let (code, out, err) = util::run(&["inspect", dir.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 0, "{err}");
    let j: Value = serde_json::from_str(&out).unwrap();
    let b = &j["builds"][0];
    assert_eq!(b["name"], "bridge_dataset");
    assert_eq!(b["control_hz"], "5");
    assert_eq!(b["control_hz_source"]["kind"], "registry");
    let splits = b["splits"].as_array().unwrap();
    assert_eq!(splits.len(), 2);
    assert_eq!(splits[0]["episodes_read"], 25);
    assert_eq!(splits[0]["steps_total"], 250);
    let img3 = b["features"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["key"] == "steps/observation/image_3")
        .unwrap();
    assert_eq!(img3["sniffed"]["jpeg"], 500);
    assert_eq!(
        img3["blank_episodes"], 50,
        "image_3 is an all-black placeholder in real Bridge data"
    );
    let img0 = b["features"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["key"] == "steps/observation/image_0")
        .unwrap();
    assert_eq!(img0["blank_episodes"], 0);
}

#[test]
fn inspect_png_without_declared_format_is_sniffed() {
    let dir = util::fixtures().join("tfds_bridge_dummy");
    let (code, out, _) = util::run(&["inspect", dir.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 0);
    let j: Value = serde_json::from_str(&out).unwrap();
    let f = j["builds"][0]["features"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["key"] == "steps/observation/image")
        .unwrap()
        .clone();
    assert_eq!(f["declared_format"], Value::Null);
    assert_eq!(f["sniffed"]["png"], 3);
    assert_eq!(j["builds"][0]["version_in_info"], "0.0.1");
    assert_eq!(j["builds"][0]["version"], "1.0.0");
}

#[test]
fn unknown_rate_is_a_clear_error_until_given() {
    let dir = util::fixtures().join("ds_a");
    let (_, out, _) = util::run(&["inspect", dir.to_str().unwrap(), "-q"]);
    assert!(
        out.contains("control rate: unknown") && out.contains("control_hz"),
        "{out}"
    );
    let (code, out, _) = util::run(&[
        "inspect",
        dir.to_str().unwrap(),
        "--control-hz",
        "12.5",
        "-q",
    ]);
    assert_eq!(code, 0);
    assert!(out.contains("control rate: 12.5 Hz"), "{out}");
}

fn write_manifest(dir: &std::path::Path, body: &str) -> std::path::PathBuf {
    let p = dir.join("subset.yaml");
    std::fs::write(&p, body).unwrap();
    p
}

#[test]
fn plan_selects_ranges_ids_instructions_and_samples() {
    let tmp = tempfile::tempdir().unwrap();
    let fx = util::fixtures();
    let m = write_manifest(
        tmp.path(),
        &format!(
            "version: 1\noutput: out\ndatasets:\n  - path: {}\n    control_hz: 10\n    episodes:\n      ranges: [\"0..2\", \"4\"]\n  - path: {}\n    episodes:\n      instruction: {{contains: [\"carrot\"]}}\n  - path: {}\n    control_hz: 3\n    splits: [train]\n    episodes:\n      sample: {{k: 2, seed: 7}}\n",
            fx.join("ds_a/1.0.0").display(),
            fx.join("octo_bridge_debug").display(),
            fx.join("ds_b").display()
        ),
    );
    let (code, out, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 0, "{err}");
    let p: Value = serde_json::from_str(&out).unwrap();
    let units = p["units"].as_array().unwrap();
    let of = |d: u64| {
        units
            .iter()
            .filter(|u| u["dataset"] == d)
            .collect::<Vec<_>>()
    };
    let a: Vec<u64> = of(0)
        .iter()
        .map(|u| u["index_in_split"].as_u64().unwrap())
        .collect();
    assert_eq!(a, vec![0, 1, 4]);
    // N = floor(T * 16000 / 10) for ds_a's first episode of 44 steps.
    assert_eq!(of(0)[0]["num_samples"], 70400);
    assert!(!of(1).is_empty());
    assert_eq!(of(2).len(), 2);
    // ds_b at 3 Hz: N = floor(T * 16000 / 3), e.g. T=46 steps -> 245333.
    for u in of(2) {
        let t = u["num_steps"].as_u64().unwrap();
        assert_eq!(u["num_samples"].as_u64().unwrap(), t * 16000 / 3);
    }
    // The same manifest plans the same units.
    let (_, again, _) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(out, again);
}

#[test]
fn plan_selects_by_id_in_file_order_and_names_ids_it_cannot_find() {
    let tmp = tempfile::tempdir().unwrap();
    let ds_a = util::fixtures().join("ds_a/1.0.0");
    let plan_of = |episodes: &str| {
        let m = util::one_dataset_manifest(tmp.path(), "out", &ds_a, episodes);
        util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"])
    };
    let units = |out: &str| -> Vec<(u64, String)> {
        let p: Value = serde_json::from_str(out).unwrap();
        p["units"]
            .as_array()
            .unwrap()
            .iter()
            .map(|u| {
                let i = u["index_in_split"].as_u64().unwrap();
                (i, u["identity"].as_str().unwrap().to_string())
            })
            .collect()
    };
    let (code, out, err) = plan_of("");
    assert_eq!(code, 0, "{err}");
    let all = units(&out);
    assert_eq!(all.len(), 6);
    // Listed out of order: planned in file order.
    let (code, out, err) = plan_of(&format!(
        "    episodes:\n      ids: [{:?}, {:?}]\n",
        all[5].1, all[3].1
    ));
    assert_eq!(code, 0, "{err}");
    assert_eq!(units(&out), vec![all[3].clone(), all[5].clone()]);
    let (code, _, err) = plan_of(&format!(
        "    episodes:\n      ids: [{:?}, \"no/such/episode\"]\n",
        all[0].1
    ));
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("episode ids not found: no/such/episode") && err.contains("subset.yaml:"),
        "{err}"
    );
}

#[test]
fn manifest_typo_names_line_and_key() {
    let tmp = tempfile::tempdir().unwrap();
    let m = write_manifest(
        tmp.path(),
        "version: 1\noutput: out\ndatasets:\n  - path: x\n    splitz: [train]\n",
    );
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("subset.yaml:5:") && err.contains("splitz"),
        "{err}"
    );
}

#[test]
fn manifest_semantic_errors_point_at_the_line() {
    let tmp = tempfile::tempdir().unwrap();
    let fx = util::fixtures();
    let cases = [
        (format!("version: 1\noutput: out\ndatasets:\n  - path: {}\n", fx.join("ds_a").display()), "subset.yaml:4:", "control_hz"),
        (format!("version: 1\noutput: out\ndatasets:\n  - path: {}\n    control_hz: 10\n    splits: [test]\n", fx.join("ds_a").display()), "subset.yaml:6:", "split \"test\""),
        (format!("version: 1\noutput: out\ndatasets:\n  - path: {}\n    control_hz: 10\n    camera: observation/depth\n", fx.join("ds_a").display()), "subset.yaml:6:", "observation/wrist_image"),
        (format!("version: 1\noutput: out\ndatasets:\n  - path: {}\n", fx.display()), "subset.yaml:4:", "holds 4 TFDS builds"),
        ("version: 1\noutput: out\ndatasets:\n  - path: /no/such/dir\n".to_string(), "subset.yaml:4:", "/no/such/dir"),
    ];
    for (body, at, what) in cases {
        let m = write_manifest(tmp.path(), &body);
        let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
        assert_eq!(code, 2, "{body}");
        assert!(err.contains(at) && err.contains(what), "{body}\n---\n{err}");
    }
}

#[test]
fn shipped_manifests_parse_and_the_demo_plans() {
    for name in ["demo.yaml", "oxe_subset.example.yaml"] {
        openx_sound::manifest::Manifest::load(&util::repo().join("manifests").join(name)).unwrap();
    }
    let (code, out, err) = util::run(&[
        "plan",
        "--manifest",
        util::repo().join("manifests/demo.yaml").to_str().unwrap(),
        "--json",
        "-q",
    ]);
    assert_eq!(code, 0, "{err}");
    let p: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(p["units"].as_array().unwrap().len(), 6);
    assert_eq!(p["datasets"][0]["camera"], "observation/image");
    assert_eq!(
        p["datasets"][0]["control_hz_source"],
        serde_json::json!({"kind": "manifest", "line": 11})
    );
}

#[test]
fn synth_writes_exact_length_wavs_for_the_demo() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = util::repo().join("manifests/demo.yaml");
    let (code, out, err) = util::run(&[
        "synth",
        "--manifest",
        manifest.to_str().unwrap(),
        "--wav-dir",
        tmp.path().to_str().unwrap(),
        "--limit",
        "3",
        "-q",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("oxs-reference@1.3.0"), "{out}");
    let lines: Vec<Value> = std::fs::read_to_string(tmp.path().join("synth.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    for l in &lines {
        // Named as the LeRobot export names its WAVs: by the episode's index in the output.
        let i = l["episode_index"].as_u64().unwrap();
        assert_eq!(l["wav"], format!("episode-{i:06}.wav"));
        let wav = hound::WavReader::open(tmp.path().join(l["wav"].as_str().unwrap())).unwrap();
        assert_eq!(wav.spec().sample_rate, 16_000);
        let n = l["samples"].as_u64().unwrap();
        assert_eq!(wav.duration() as u64, n);
        let b = l["track"]["boundaries"].as_array().unwrap();
        assert_eq!(b.last().unwrap().as_u64().unwrap(), n);
        // 10 Hz: 1600 samples per step exactly.
        assert_eq!(n % 1600, 0);
    }
}

#[test]
fn synth_reports_a_record_it_could_not_plan_and_exits_1() {
    let (_src, sample, _) = util::sample_with_a_corrupt_first_record();
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &sample, "");
    let wavs = tmp.path().join("wavs");
    let (code, out, err) = util::run(&[
        "synth",
        "--manifest",
        m.to_str().unwrap(),
        "--wav-dir",
        wavs.to_str().unwrap(),
        "--limit",
        "1",
        "-q",
    ]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        err.contains("skipped while planning: train record 0") && err.contains("data CRC"),
        "{err}"
    );
    assert!(
        out.contains("(0 skipped, 1 unreadable while planning)"),
        "{out}"
    );
    let summary: Value =
        serde_json::from_slice(&std::fs::read(wavs.join("synth.json")).unwrap()).unwrap();
    assert_eq!(summary["unreadable"].as_array().map(Vec::len), Some(1));
}

#[test]
fn missing_onnx_runtime_is_a_clear_error_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let manifest = util::repo().join("manifests/demo.yaml");
    let out = util::bin()
        .args([
            "synth",
            "--manifest",
            manifest.to_str().unwrap(),
            "--wav-dir",
            tmp.path().to_str().unwrap(),
            "-q",
        ])
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so.1.31.1")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("ORT_DYLIB_PATH") && err.contains("/nonexistent/libonnxruntime.so.1.31.1"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_run_writes_nothing_outside_its_output() {
    // ONNX Runtime 1.31 keeps a device id and a telemetry store in ~/.cache unless told not to.
    let tmp = tempfile::tempdir().unwrap();
    let home = tmp.path().join("home");
    std::fs::create_dir(&home).unwrap();
    let wavs = tmp.path().join("wavs");
    let manifest = util::repo().join("manifests/demo.yaml");
    let out = util::bin()
        .args(["synth", "--manifest", manifest.to_str().unwrap()])
        .args(["--wav-dir", wavs.to_str().unwrap(), "--limit", "1", "-q"])
        .env("HOME", &home)
        .env_remove("XDG_CACHE_HOME")
        .env_remove("ORT_DISABLE_TELEMETRY")
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let left: Vec<_> = walk(&home);
    assert!(left.is_empty(), "the run wrote into HOME: {left:?}");
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            v.extend(walk(&p));
        }
        v.push(p);
    }
    v
}

/// A copy of fixture build `src` that calls itself `name` `version` (its dataset_info name
/// and shard file names), in `root/name/version`: a stand-in of that OXE dataset's shape.
fn fixture_as(
    root: &std::path::Path,
    src: &std::path::Path,
    name: &str,
    version: &str,
) -> std::path::PathBuf {
    let dst = root.join(name).join(version);
    std::fs::create_dir_all(&dst).unwrap();
    let info: Value =
        serde_json::from_slice(&std::fs::read(src.join("dataset_info.json")).unwrap()).unwrap();
    let old = info["name"].as_str().unwrap().to_string();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let f =
            e.file_name()
                .to_string_lossy()
                .replacen(&format!("{old}-"), &format!("{name}-"), 1);
        std::fs::copy(e.path(), dst.join(f)).unwrap();
    }
    let mut info = info;
    info["name"] = name.into();
    info["version"] = version.into();
    std::fs::write(
        dst.join("dataset_info.json"),
        serde_json::to_vec(&info).unwrap(),
    )
    .unwrap();
    dst
}

#[test]
fn the_example_manifest_plans_against_fixtures_of_its_datasets_shapes() {
    let tmp = tempfile::tempdir().unwrap();
    let f = util::fixtures();
    // RT-1/fractal layout (ds_b), real Bridge debug episodes, and a 12.5 Hz stand-in.
    fixture_as(
        tmp.path(),
        &f.join("ds_b/1.0.0"),
        "fractal20220817_data",
        "0.1.0",
    );
    fixture_as(
        tmp.path(),
        &f.join("octo_bridge_debug/bridge_dataset/1.0.0"),
        "bridge_dataset",
        "1.0.0",
    );
    fixture_as(
        tmp.path(),
        &f.join("ds_a/1.0.0"),
        "asu_table_top_converted_externally_to_rlds",
        "0.1.0",
    );
    let text = std::fs::read_to_string(util::repo().join("manifests/oxe_subset.example.yaml"))
        .unwrap()
        .replace("/data/oxe/", &format!("{}/", tmp.path().display()))
        .replace(
            "/data/openx-sound/v1",
            &tmp.path().join("out").display().to_string(),
        )
        // The stand-in holds 6 episodes, the real dataset hundreds.
        .replace(r#""250..=299""#, r#""2..=4""#)
        // A pack this checkout has (the MMAudio-shaped twin), for the one the example names.
        .replace(
            "../packs/mmaudio-small-16k",
            &util::repo()
                .join("tests/data/packs/mmaudio-twin")
                .display()
                .to_string(),
        )
        // An identity the stand-in holds.
        .replace(
            r#""asu_table_top/episode_9""#,
            r#""/data/raw/ds_a/train/episode_001.npy""#,
        );
    let m = tmp.path().join("subset.yaml");
    std::fs::write(&m, text).unwrap();
    let (code, out, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 0, "{err}");
    let p: Value = serde_json::from_str(&out).unwrap();
    let cameras: Vec<&str> = p["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["camera"].as_str().unwrap())
        .collect();
    assert_eq!(
        cameras,
        [
            "observation/image",
            "observation/image_0",
            "observation/image"
        ]
    );
    assert!(!p["units"].as_array().unwrap().is_empty());
}

#[test]
fn the_default_camera_is_the_first_rgb_view_that_is_not_blank_and_a_depth_view_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    // ds_a with its first view declared as depth (uint16): passed over for the next.
    let (copy, build) = util::copy_build(&util::fixtures().join("ds_a/1.0.0"));
    let features = build.join("features.json");
    let mut v: Value = serde_json::from_slice(&std::fs::read(&features).unwrap()).unwrap();
    v["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]["features"]
        ["observation"]["featuresDict"]["features"]["image"]["image"]["dtype"] = "uint16".into();
    std::fs::write(&features, serde_json::to_vec(&v).unwrap()).unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &build, "");
    let (code, out, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("camera observation/wrist_image (default: the first 8-bit RGB view that is not blank (passed over observation/image depth))"),
        "{out}"
    );
    drop(copy);
    // TFDS's own Bridge test shard: its one view is blank throughout; said, not hidden.
    let m = util::one_dataset_manifest(
        tmp.path(),
        "out",
        &util::fixtures().join("tfds_bridge_dummy/bridge/1.0.0"),
        "",
    );
    let (code, out, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("every RGB view is blank in most sampled episodes: name a `camera`"),
        "{out}"
    );
    // A manifest that names a depth view: refused at plan time, with the RGB views.
    let (_copy, build) = util::copy_build(&util::fixtures().join("ds_a/1.0.0"));
    let features = build.join("features.json");
    let text = std::fs::read_to_string(&features).unwrap();
    let mut v: Value = serde_json::from_str(&text).unwrap();
    let wrist = &mut v["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]
        ["features"]["observation"]["featuresDict"]["features"]["wrist_image"]["image"];
    wrist["dtype"] = "uint16".into();
    std::fs::write(&features, serde_json::to_vec(&v).unwrap()).unwrap();
    let m = util::one_dataset_manifest(
        tmp.path(),
        "out",
        &build,
        "    camera: observation/wrist_image\n",
    );
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(
            "is a uint16 view (depth), not 8-bit RGB; its RGB views are: observation/image"
        ),
        "{err}"
    );
}

#[test]
fn a_selection_that_keeps_nothing_or_ranges_past_the_end_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    for (extra, want) in [
        ("    episodes:\n      ranges: [\"100\"]\n", "episode range 100..101 starts past the end of oxs_tabletop (its splits hold at most 5 episodes)"),
        ("    episodes:\n      instruction: { contains: [\"juggle\"] }\n", "the selection keeps none of the 6 episodes of oxs_tabletop"),
    ] {
        let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), extra);
        let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(want) && err.contains("subset.yaml:"), "{err}");
    }
}

#[test]
fn validate_and_inspect_say_what_a_folder_is() {
    let tmp = tempfile::tempdir().unwrap();
    let (code, out, _) = util::run(&["validate", tmp.path().to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        out.contains("no dataset.json: not an openx-sound dataset")
            && out.contains(": 1 problem\n"),
        "{out}"
    );
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = util::run(&["inspect", tmp.path().join("out").to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        err.contains("an openx-sound dataset, not a TFDS build: `openx-sound validate`"),
        "{err}"
    );
}

#[test]
fn a_failed_start_leaves_no_output_folder_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    let missing = tmp.path().join("no-such-pack");
    let (code, _, err) = util::run(&[
        "build",
        "-q",
        "--manifest",
        m.to_str().unwrap(),
        "--pack",
        missing.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no-such-pack"), "{err}");
    assert!(
        !tmp.path().join("out").exists(),
        "the failed start created the output folder"
    );
}

#[test]
fn zero_or_absurd_pipeline_sizes_are_refused_with_their_line() {
    let tmp = tempfile::tempdir().unwrap();
    for (pipeline, want) in [
        (
            "  shard_mb: 0\n",
            "pipeline.shard_mb is 0; it must be between 1 and 100000",
        ),
        ("  shard_mb: .nan\n", "pipeline.shard_mb is NaN"),
        (
            "  shard_episodes: 5000000\n",
            "pipeline.shard_episodes is 5000000",
        ),
    ] {
        let m = tmp.path().join("subset.yaml");
        std::fs::write(
            &m,
            format!("version: 1\noutput: out\npipeline:\n{pipeline}datasets:\n  - path: {}\n    control_hz: 10\n", util::sample_build().display()),
        )
        .unwrap();
        let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(want) && err.contains("subset.yaml:4"), "{err}");
    }
}

#[test]
fn help_lists_the_values_of_enum_flags() {
    for cmd in ["build", "synth"] {
        let (code, out, _) = util::run(&[cmd, "--help"]);
        assert_eq!(code, 0);
        assert!(
            out.contains("Possible values:") && out.contains("- cpu:") && out.contains("- cuda:"),
            "{cmd}: {out}"
        );
    }
}

#[test]
fn manifest_errors_say_the_position_once_name_the_file_and_say_what_to_do() {
    let tmp = tempfile::tempdir().unwrap();
    for (body, want) in [
        (
            "version: 1\nversion: 1\noutput: out\ndatasets:\n  - path: x\n",
            "subset.yaml:2:1: duplicate key `version` (each key once)",
        ),
        (
            "version: 1\noutput: out\npipeline:\n  seed: -1\ndatasets:\n  - path: x\n",
            "subset.yaml:4:9: expected a whole number from 0 to",
        ),
        (
            "version: 1\noutput: out\ndatasets:\n  - path: /no/such/dataset\n    control_hz: 10\n",
            "No such file or directory",
        ),
    ] {
        let m = write_manifest(tmp.path(), body);
        let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(want), "{err}");
        assert_eq!(err.matches("error:").count(), 1, "{err}");
        assert!(
            !err.contains("<input>") && !err.contains("DuplicateKeyPolicy"),
            "{err}"
        );
    }
}

#[test]
fn every_unknown_manifest_key_is_named_in_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let m = write_manifest(
        tmp.path(),
        "version: 1\noutput: out\ndatasets:\n  - path: x\n    splitz: [train]\n    cam: a\n    episodes:\n      range: [\"1\"]\nbogus: 2\n",
    );
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("subset.yaml:5:5: unknown field `splitz`"),
        "{err}"
    );
    assert!(
        err.contains("also unknown: `cam` (line 6), `range` (line 8), `bogus` (line 9)"),
        "{err}"
    );
}

#[test]
fn the_missing_rate_hint_names_only_what_works() {
    let tmp = tempfile::tempdir().unwrap();
    let m = write_manifest(
        tmp.path(),
        &format!(
            "version: 1\noutput: out\ndatasets:\n  - path: {}\n",
            util::fixtures().join("ds_a/1.0.0").display()
        ),
    );
    for cmd in ["plan", "build"] {
        let (code, _, err) = util::run(&[cmd, "--manifest", m.to_str().unwrap(), "-q"]);
        assert_eq!(code, 2);
        assert!(
            err.contains("set `control_hz` for it in the manifest")
                && !err.contains("(or --control-hz)"),
            "{cmd}: {err}"
        );
        // And the flag it does name is one `inspect` has.
        let (_, help, _) = util::run(&["inspect", "--help"]);
        assert!(help.contains("--control-hz"));
    }
}

#[test]
fn datasets_prints_the_oxe_registry_with_exact_rates() {
    let (code, stdout, err) = util::run(&["datasets", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let list = v.as_array().unwrap();
    let rated: Vec<_> = list.iter().filter(|e| !e["hz"].is_null()).collect();
    assert!(rated.len() >= 68, "{}", rated.len());
    for e in &rated {
        assert!(e["hz_fraction"].is_array(), "{e}");
    }
    let find = |n: &str| list.iter().find(|e| e["name"] == n).unwrap();
    // Episode counts and sizes as each build's dataset_info.json publishes them.
    let fractal = &find("fractal20220817_data")["published"];
    assert_eq!(fractal["episodes"], 87212);
    assert_eq!(fractal["splits"][0]["shards"], 1024);
    assert!(fractal["source"]
        .as_str()
        .unwrap()
        .contains("dataset_info.json"));
    assert_eq!(find("bridge")["published"]["episodes"], 3475 + 25460);
    assert_eq!(find("kuka")["robot"]["name"], "Kuka iiwa");
    assert!(find("kuka")["robot"]["source"]
        .as_str()
        .unwrap()
        .contains("openx2lerobot"));
    // Masses with their source and what they cover; none where no source has one.
    let mass = &find("bridge")["robot"]["mass"];
    assert_eq!(mass["kg"], 2.13);
    assert!(
        mass["source"].as_str().unwrap().contains("wx250s.xml"),
        "{mass}"
    );
    assert!(find("fractal20220817_data")["robot"]["mass"].is_null());
    // Builds of the release the registry has no rate for are listed too, without one.
    let vima = find("vima_converted_externally_to_rlds");
    assert!(vima["hz"].is_null() && vima["published"]["episodes"] == 660103);
    assert!(vima["hz_source"]
        .as_str()
        .unwrap()
        .contains("primitive skills"));
    // Rates only the OXE spreadsheet gives, with that source.
    let conq = find("conq_hose_manipulation");
    assert_eq!(conq["hz_fraction"], serde_json::json!([30, 1]));
    assert!(conq["hz_source"].as_str().unwrap().contains("spreadsheet"));
    assert_eq!(
        find("asu_table_top_converted_externally_to_rlds")["hz_fraction"],
        serde_json::json!([25, 2])
    );
    assert_eq!(
        find("droid")["cameras"][0],
        "observation/exterior_image_1_left"
    );
    assert_eq!(
        find("droid")["bucket"][0],
        "gs://gresearch/robotics/droid/1.0.1"
    );
    // The default table fits the terminal; a build without a rate says why on its own line.
    let out = util::bin()
        .arg("datasets")
        .env("COLUMNS", "90")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("fractal20220817_data") && text.contains("datasets with rates"));
    assert!(text.contains("87212"), "{text}");
    let longest = text.lines().map(|l| l.chars().count()).max().unwrap();
    assert!(longest <= 90, "{longest} characters:\n{text}");
    // Names are never cut (they are pasted into manifests): a long one stands alone, its
    // figures on the next line.
    assert!(
        text.lines()
            .any(|l| l == "asu_table_top_converted_externally_to_rlds"),
        "{text}"
    );
    assert!(!text.contains('…'), "{text}");
    let lines: Vec<&str> = text.lines().collect();
    let at = lines.iter().position(|l| l.starts_with("vima_")).unwrap();
    let vima = if lines[at].trim() == "vima_converted_externally_to_rlds" {
        lines[at + 1]
    } else {
        lines[at]
    };
    assert!(
        vima.trim_end().ends_with(" -"),
        "no reason in the camera column: {vima}"
    );
    let reasons = text.split("no control rate").nth(1).unwrap();
    assert!(
        reasons.contains("vima_converted_externally_to_rlds: the OXE spreadsheet"),
        "{text}"
    );
    // --wide keeps every column, the robot and its mass among them.
    let (code, wide, _) = util::run(&["datasets", "--wide"]);
    assert_eq!(code, 0);
    assert!(
        wide.contains("Franka (17.45 kg)") && wide.contains("quirks"),
        "{wide}"
    );
}

#[test]
fn sources_and_plan_say_what_a_manifest_still_needs() {
    let tmp = tempfile::tempdir().unwrap();
    let m = tmp.path().join("m.yaml");
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: out\ndatasets:\n  - path: {}\n    splits: [val]\n    control_hz: 10\n  - path: oxe/fractal20220817_data/0.1.0\n  - path: oxe/droid/1.0.1\n    splits: [train]\n",
            util::sample_build().display()
        ),
    )
    .unwrap();
    let (code, stdout, err) = util::run(&["sources", "--manifest", m.to_str().unwrap(), "--json"]);
    assert_eq!(code, 1, "two are missing: {err}");
    let doc: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let v = &doc["datasets"];
    // On disk: exactly the files of the selected split, with sizes.
    let sample = &v[0];
    assert_eq!(sample["present"], true);
    let files: Vec<&str> = sample["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert!(
        files.iter().any(|f| f.contains("-val.tfrecord-")),
        "{files:?}"
    );
    assert!(
        !files.iter().any(|f| f.contains("-train.tfrecord-")),
        "{files:?}"
    );
    assert!(sample["bytes"].as_u64().unwrap() > 0);
    // Missing: named from the path, the bucket and its HTTPS form, commands for the split.
    let droid = &v[2];
    assert_eq!(droid["present"], false);
    assert_eq!(droid["bucket"], "gs://gresearch/robotics/droid/1.0.1");
    assert_eq!(
        droid["https"],
        "https://storage.googleapis.com/gresearch/robotics/droid/1.0.1"
    );
    let cmds = droid["commands"].to_string();
    // Its one published split is the one taken: the whole version folder, one copy.
    assert!(
        cmds.contains("gsutil -m cp -r 'gs://gresearch/robotics/droid/1.0.1'")
            && cmds.contains("rclone copy"),
        "{cmds}"
    );
    assert!(v[1]["commands"]
        .to_string()
        .contains("gcloud storage cp -r 'gs://gresearch/robotics/fractal20220817_data/0.1.0'"));
    // Berkeley's Bridge copy is not in the OXE bucket: its own HTTPS home and a wget.
    let b = tmp.path().join("b.yaml");
    std::fs::write(
        &b,
        "version: 1\noutput: out\ndatasets:\n  - path: oxe/bridge_dataset/1.0.0\n    splits: [train]\n",
    )
    .unwrap();
    let (code, bstdout, _) = util::run(&["sources", "--manifest", b.to_str().unwrap(), "--json"]);
    assert_eq!(code, 1);
    let bdoc: serde_json::Value = serde_json::from_str(&bstdout).unwrap();
    let bv = &bdoc["datasets"];
    let home =
        "https://rail.eecs.berkeley.edu/datasets/bridge_release/data/tfds/bridge_dataset/1.0.0";
    assert_eq!(bv[0]["bucket"], home);
    let bcmds = bv[0]["commands"].to_string();
    assert!(bcmds.contains("wget -r") && bcmds.contains(home), "{bcmds}");
    // Only the splits taken: the metadata and the train shards, never val.
    assert!(
        bcmds
            .contains("--accept 'dataset_info.json,features.json,bridge_dataset-train.tfrecord-*'"),
        "{bcmds}"
    );
    assert!(!bcmds.contains("gresearch"), "{bcmds}");
    let (_, _, err) = util::run(&["plan", "--manifest", b.to_str().unwrap(), "-q"]);
    assert!(
        err.contains(&format!("published (outside the OXE bucket) at {home}")),
        "{err}"
    );
    // What the bucket publishes for the splits a missing dataset reads.
    assert_eq!(droid["published"]["episodes"], 95658);
    assert_eq!(droid["published"]["shards"], 2048);
    assert!(droid["published"]["bytes"].as_u64().unwrap() > 1_800_000_000_000);
    assert!(
        sample.get("published").is_none(),
        "the sample is not an OXE build"
    );
    // Not OXE's, and on disk: no bucket and no command (one would copy over the folder).
    assert_eq!(sample["bucket"], serde_json::Value::Null);
    assert_eq!(sample["commands"], serde_json::json!([]));
    // Totals in the JSON, and the closing line counts what is read in place.
    assert_eq!(doc["total"]["datasets"], 3);
    assert_eq!(doc["total"]["missing"], 2);
    assert_eq!(doc["total"]["on_disk"], 1);
    let (_, text, _) = util::run(&["sources", "--manifest", m.to_str().unwrap()]);
    assert!(
        text.contains("1 of 3 datasets: 1 on disk, 0 read in place from object storage, 2 missing"),
        "{text}"
    );
    assert!(!text.contains("oxs_tabletop/1.0.0' 'sample"), "{text}");
    // plan names every missing dataset at once, with its line and where OXE has it.
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2);
    assert!(err.contains("2 of 3 datasets cannot be read"), "{err}");
    assert!(err.contains(": not on disk ("), "{err}");
    assert!(
        err.contains("line 7:")
            && err.contains("line 8:")
            && err.contains("gs://gresearch/robotics/droid/1.0.1"),
        "{err}"
    );
    assert!(err.contains("openx-sound sources --manifest"), "{err}");
}

#[test]
fn the_shipped_openx_sound_manifest_parses_and_explains_what_is_missing() {
    let m = util::repo().join("manifests/openx-sound.yaml");
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2);
    assert!(err.contains("of 19 datasets cannot be read"), "{err}");
    let (code, stdout, _) = util::run(&["sources", "--manifest", m.to_str().unwrap(), "--json"]);
    assert_eq!(code, 1);
    let doc: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let v = &doc["datasets"];
    // Every entry with published figures has its expected selection; none has a cap
    // above what its dataset publishes.
    for d in v.as_array().unwrap() {
        let name = d["name"].as_str().unwrap();
        assert_eq!(d["warnings"], serde_json::json!([]), "{name}");
        let e = &d["expected"];
        assert!(
            e["at_most"].as_u64().unwrap() <= e["published"].as_u64().unwrap(),
            "{name}"
        );
    }
    // Bridge, a quarter of the subset, has figures for its train split only (the one it
    // selects), and says they are not its dataset_info.json.
    let bridge = v
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["name"] == "bridge_dataset")
        .unwrap();
    assert_eq!(bridge["published"]["episodes"], 53192);
    assert_eq!(bridge["published"]["shards"], 1024);
    assert_eq!(bridge["expected"]["at_most"], 30000);
    assert!(bridge["published"]["source"]
        .as_str()
        .unwrap()
        .starts_with("not its dataset_info.json"));
    assert!(bridge["commands"][0]
        .as_str()
        .unwrap()
        .contains("--accept 'dataset_info.json,features.json,bridge_dataset-train.tfrecord-*'"));
    let (_, text, _) = util::run(&["sources", "--manifest", m.to_str().unwrap()]);
    let total: u64 = v
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|d| d["expected"]["at_most"].as_u64())
        .sum();
    assert!(
        text.contains(&format!("total: at most {total} of "))
            && !text.contains("without figures")
            && text.contains("public counts of the same build"),
        "{text}"
    );
    // The manifest's own comment states what the tool computes.
    let comment = std::fs::read_to_string(&m).unwrap();
    let spaced = format!("{} {:03}", total / 1000, total % 1000);
    assert!(
        comment.contains(&format!("at most {spaced} episodes")),
        "{spaced}"
    );
    // The heavily sampled datasets are read in place, as sources recommends.
    let kuka = v
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["name"] == "kuka")
        .unwrap();
    assert!(kuka["path"].as_str().unwrap().starts_with("gs://"));
    assert_eq!(kuka["expected"]["direct_recommended"], true);
    // Every entry is an OXE dataset the registry knows, at a published version.
    for d in v.as_array().unwrap() {
        let name = d["name"].as_str().unwrap();
        let e = openx_sound::source::registry::entry(name).unwrap_or_else(|| panic!("{name}"));
        assert!(
            e.versions.contains(&d["version"].as_str().unwrap()),
            "{name}"
        );
    }
}

#[test]
fn plan_says_the_expected_selection_before_reading_and_warns_on_a_cap_above_the_published_count() {
    let tmp = tempfile::tempdir().unwrap();
    let m = tmp.path().join("m.yaml");
    std::fs::write(
        &m,
        "version: 1\noutput: out\ndatasets:\n  - path: oxe/viola/0.1.0\n    episodes:\n      sample: { k: 200, seed: 1 }\n  - path: oxe/kuka/0.1.0\n    episodes:\n      sample: { k: 10000, seed: 3 }\n",
    )
    .unwrap();
    // Nothing is on disk: the figures come from the registry alone.
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("plan: viola 0.1.0: selection: at most 135 of 135 episodes")
            && err.contains("plan: kuka 0.1.0: selection: at most 10000 of 580392 episodes")
            && err.contains("plan: expected: at most 10135 of 580527 published episodes")
            && err.contains("warning: viola: the sample cap k = 200 exceeds the 135 episodes"),
        "{err}"
    );
    let (_, text, _) = util::run(&["sources", "--manifest", m.to_str().unwrap()]);
    assert!(
        text.contains("warning: viola: the sample cap k = 200")
            && text.contains("total: at most 10135 of 580527 episodes"),
        "{text}"
    );
}

#[test]
fn skills_label_every_episode_and_select_in_the_manifest() {
    let tmp = tempfile::tempdir().unwrap();
    let bridge = util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0");
    let m = util::one_dataset_manifest(tmp.path(), "out", &bridge, "");
    let (code, stdout, err) =
        util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 0, "{err}");
    let p: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let skills: Vec<&str> = p["units"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| u["skill"].as_str().unwrap())
        .collect();
    assert_eq!(skills.len(), 50);
    assert!(skills.iter().all(|s| !s.is_empty()));
    let pick = skills[0];
    let want = skills.iter().filter(|s| **s == pick).count();
    let m = util::one_dataset_manifest(
        tmp.path(),
        "out2",
        &bridge,
        &format!("    episodes:\n      skills: [{pick}]\n"),
    );
    let (code, stdout, err) =
        util::run(&["plan", "--manifest", m.to_str().unwrap(), "--json", "-q"]);
    assert_eq!(code, 0, "{err}");
    let p: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let units = p["units"].as_array().unwrap();
    assert_eq!(units.len(), want);
    assert!(units.iter().all(|u| u["skill"] == pick));
    let m = util::one_dataset_manifest(
        tmp.path(),
        "out3",
        &bridge,
        "    episodes:\n      skills: [juggle]\n",
    );
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("skill \"juggle\" is not in manifests/skills.yaml") && err.contains(":7:"),
        "{err}"
    );
}

#[test]
fn a_typo_in_a_manifest_gets_the_near_match_and_a_tab_the_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let sample = util::sample_build();
    let cases = [
        (
            format!("version: 1\noutput: o\ndatasets:\n  - path: {}\n    episods: {{}}\n", sample.display()),
            "did you mean `episodes`?",
        ),
        (
            format!("version: 1\noutput: o\ndatasets:\n\t- path: {}\n", sample.display()),
            "indent with spaces",
        ),
        (
            format!("version: 1\noutput: o\ndatasets:\n  - path: {}\n", sample.with_file_name("1.0.O").display()),
            &format!("did you mean {}?", sample.display()),
        ),
        (
            format!(
                "version: 1\noutput: o\ndatasets:\n  - path: {}\n    control_hz: 10\n    episodes:\n      skills: [pick_blok]\n",
                sample.display()
            ),
            "did you mean `pick_block`?",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let m = tmp.path().join(format!("m{i}.yaml"));
        std::fs::write(&m, text).unwrap();
        let (code, _, err) = util::run(&["plan", "-q", "--manifest", m.to_str().unwrap()]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(want), "{want:?} not in {err}");
    }
}

/// One rule for every command (README, "Exit codes"): 0 clean, notes included; 1 finished
/// with something skipped; 2 an error.
#[test]
fn exit_codes_follow_one_rule_and_notes_lose_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let bridge = util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0");
    // A rate the registry disagrees with, and a range past the split's end: both said, exit 0.
    let m = tmp.path().join("m.yaml");
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: out\ndatasets:\n  - path: {}\n    control_hz: 10\n    episodes:\n      ranges: [\"0..100\"]\n",
            bridge.display()
        ),
    )
    .unwrap();
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("note: bridge_dataset: control_hz 10 (manifest line 5) differs from the 5 Hz the OXE registry gives bridge_dataset (source: RDT")
            && err.contains("note: bridge_dataset: episodes range 0..100 reaches past the split's 25 episodes: it takes 25")
            && !err.contains("warning:"),
        "{err}"
    );
    let (code, _, err) = util::run(&["plan", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = util::run(&["sources", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "on disk: {out}{err}");
    let built = tmp.path().join("out");
    let (code, out, _) = util::run(&["validate", built.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}");
    // What "valid" covered: every shard, every episode's steps and samples.
    assert!(
        out.contains(": valid: 1 shard (sha256, size, rows, schema), 25 episodes read back (")
            && out.contains(" audio samples) against dataset.json and the time rules"),
        "{out}"
    );
    let (code, _, err) = util::run(&[
        "export",
        "-q",
        "--dataset",
        built.to_str().unwrap(),
        "--format",
        "mcap",
        "--out",
        tmp.path().join("mcap").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = util::run(&[
        "audit",
        "-q",
        "--dataset",
        built.to_str().unwrap(),
        "--sample",
        "2",
        "--out",
        tmp.path().join("audit").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    // A skipped record: 1.
    let (_keep, corrupt, _) = util::sample_with_a_corrupt_first_record();
    let m = util::one_dataset_manifest(tmp.path(), "skipped", &corrupt, "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 1, "{err}");
    // An error: 2, pointing at the key's own line.
    let m = tmp.path().join("bad.yaml");
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: out\npipeline:\n  seed: 3\n  shard_mb: 0\ndatasets:\n  - path: {}\n",
            bridge.display()
        ),
    )
    .unwrap();
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("bad.yaml:5:"), "{err}");
    // A sync model given as the pack: 2, saying which flag takes it.
    let sync = util::repo().join("tests/data/packs/sync-twin");
    let m = util::one_dataset_manifest(tmp.path(), "sync", &bridge, "");
    let (code, _, err) = util::run(&[
        "build",
        "-q",
        "--manifest",
        m.to_str().unwrap(),
        "--pack",
        sync.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(
            "holds a sync model (sync-model.json), not a model pack: give it as --sync-model"
        ),
        "{err}"
    );
}
