//! The sync check measured as a detector on generated scenes with exact impact times: knocks
//! at the true impacts (`--impulses`) must meet the targets, and the reference pack's tracks
//! are measured beside them (README, "How far to trust the sync check").

use serde_json::Value;

use crate::util;

/// 60 rendered episodes (make-sample --episodes), built with the reference pack.
fn built_scenes(tmp: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let scenes = tmp.join("scenes");
    let (code, _, err) = util::run(&[
        "make-sample",
        "-q",
        "--out",
        scenes.to_str().unwrap(),
        "--episodes",
        "60",
    ]);
    assert_eq!(code, 0, "{err}");
    let build = scenes.join("oxs_tabletop/1.0.0");
    let m = util::one_dataset_manifest(tmp, "out", &build, "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    (tmp.join("out"), scenes.join("oxs_tabletop/events.json"))
}

fn sync_check(out: &std::path::Path, extra: &[&str]) -> Value {
    let mut args = vec![
        "sync-check",
        "-q",
        "--json",
        "--dataset",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (code, stdout, err) = util::run(&args);
    assert_eq!(code, 0, "{err}");
    serde_json::from_str(&stdout).unwrap()
}

/// (flagged, conclusive) at |shift| in [lo, hi] ms.
fn detected(g: &Value, lo: i64, hi: i64) -> (u64, u64) {
    g["by_shift"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| (lo..=hi).contains(&f["abs_shift_ms"].as_i64().unwrap()))
        .fold((0, 0), |(k, n), f| {
            (
                k + f["flagged"].as_u64().unwrap(),
                n + f["conclusive"].as_u64().unwrap(),
            )
        })
}

/// (found, events) of one kind in a report's `events`.
fn found(ev: &Value, kind: &str) -> (u64, u64) {
    let k = ev["by_kind"]
        .as_array()
        .unwrap()
        .iter()
        .find(|k| k["kind"] == kind)
        .unwrap_or_else(|| panic!("no {kind} events: {ev}"));
    (k["found"].as_u64().unwrap(), k["events"].as_u64().unwrap())
}

fn assert_found(ev: &Value, kind: &str, share: f64) {
    let (f, n) = found(ev, kind);
    assert!(
        n > 0 && f as f64 >= share * n as f64,
        "{kind}: {f}/{n} found"
    );
}

#[test]
fn the_visual_impacts_are_found_on_the_test_sets_at_their_true_steps() {
    // ds_a (10 Hz, two views) and ds_b (3 Hz, PNG) with their events.json, as built for the
    // audit tests. Measured: ds_a impact 9/9, bounce 8/9; ds_b impact 3/4, bounce 4/4.
    let out = crate::audit::built();
    for (set, impacts, bounces) in [("ds_a", 0.85, 0.85), ("ds_b", 0.75, 0.75)] {
        let events = util::fixtures().join(set).join("events.json");
        let r = sync_check(
            out,
            &["--impulses", events.to_str().unwrap(), "--shifts=0..0:1"],
        );
        let ev = &r["events"];
        eprintln!("{set}: {ev}");
        assert_found(ev, "impact", impacts);
        assert_found(ev, "bounce_impact", bounces);
        assert_eq!(found(ev, "grasp_contact").0, 0, "{set}");
        let (spurious, detections) = (
            ev["spurious"].as_u64().unwrap(),
            ev["detections"].as_u64().unwrap(),
        );
        assert!(
            spurious * 5 <= detections,
            "{set}: {spurious} of {detections} spurious"
        );
    }
}

fn figures(name: &str, g: &Value) -> String {
    let d = |lo, hi| {
        let (k, n) = detected(g, lo, hi);
        format!("{k}/{n}")
    };
    format!(
        "{name}: +-200 ms {} flagged, +-500 ms {}, >= 200 ms {}, false alarms at 0 {:.3}, slope {:.3}, intercept {:+.1} ms, inconclusive {:.3}",
        d(200, 200),
        d(500, 500),
        d(200, 1000),
        g["false_alarm_rate"].as_f64().unwrap(),
        g["slope"].as_f64().unwrap(),
        g["intercept_ms"].as_f64().unwrap(),
        g["inconclusive_share"].as_f64().unwrap()
    )
}

#[test]
fn sync_check_meets_its_targets_on_knocks_at_true_impacts_and_measures_the_reference_pack() {
    let tmp = tempfile::tempdir().unwrap();
    let (out, events) = built_scenes(tmp.path());
    let shifts = "--shifts=-1000..1000:100";
    let knocks = sync_check(&out, &["--impulses", events.to_str().unwrap(), shifts]);
    let reference = sync_check(&out, &[shifts]);
    let (k, r) = (&knocks["all"], &reference["all"]);
    eprintln!("{}", figures("knocks at true impacts", k));
    eprintln!("{}", figures("reference pack", r));
    for g in [k, r] {
        for neg in ["silence_in_sync", "noise_in_sync", "static_in_sync"] {
            assert_eq!(g[neg], 0, "{neg}");
        }
    }
    // The targets, on knocks at the true impacts.
    for (lo, hi) in [(200, 200), (500, 500), (200, 1000)] {
        let (f, n) = detected(k, lo, hi);
        assert!(n > 0 && f as f64 >= 0.95 * n as f64, "{lo}..{hi}: {f}/{n}");
    }
    assert!(k["false_alarm_rate"].as_f64().unwrap() <= 0.05, "{k}");
    let slope = k["slope"].as_f64().unwrap();
    assert!((0.9..=1.1).contains(&slope), "slope {slope}");
    assert!(k["intercept_ms"].as_f64().unwrap().abs() <= 40.0);
    assert!(k["swapped_in_sync"].as_u64().unwrap() <= 3);
    assert!(k["inconclusive_share"].as_f64().unwrap() < 0.35);
    // What the check listens for, against every event the scenes record.
    let ev = &knocks["events"];
    eprintln!("{ev}");
    assert_found(ev, "impact", 0.95);
    assert_found(ev, "bounce_impact", 0.9);
    // A controlled descent onto a block is no impact.
    assert_eq!(found(ev, "grasp_contact").0, 0);
    let (spurious, detections) = (
        ev["spurious"].as_u64().unwrap(),
        ev["detections"].as_u64().unwrap(),
    );
    assert!(
        spurious * 10 <= detections,
        "{spurious} of {detections} spurious"
    );
    // The reference pack knocks at the arm's silent stops too (see the README): what it
    // reaches, measured, not its targets. +-200 ms shifts are still all caught.
    let (f, n) = detected(r, 200, 200);
    assert!(n > 0 && f as f64 >= 0.95 * n as f64, "{f}/{n}");
    // The MMAudio shape twin (random weights): its audio has no onset, and every check says
    // so instead of a verdict.
    let twin_dir = tmp.path().join("twin");
    std::fs::create_dir(&twin_dir).unwrap();
    let m = util::one_dataset_manifest(
        &twin_dir,
        "out",
        &tmp.path().join("scenes/oxs_tabletop/1.0.0"),
        "",
    );
    crate::build::build_with_pack(&m, &util::repo().join("tests/data/packs/mmaudio-twin"), &[]);
    let twin = sync_check(&twin_dir.join("out"), &[shifts]);
    let reasons: std::collections::BTreeSet<&str> = twin["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|e| e["shifted"].as_array().unwrap())
        .map(|c| c[1]["inconclusive"].as_str().unwrap_or("a verdict"))
        .collect();
    eprintln!("mmaudio twin: inconclusive for {reasons:?}");
    assert_eq!(twin["all"]["inconclusive_share"], 1.0);
    assert_eq!(reasons, ["no_onsets"].into());
}

#[test]
fn the_sync_model_judges_each_episodes_first_and_last_window_beside_the_check() {
    // The sync twin (make_packs.py) has Synchformer's IO and a closed form in the window's
    // mean square ms: logits[k] = 1000 ms (k - 10) - |k - 10|, so both its class and its
    // confidence say which 76800 samples it was given.
    let out = crate::audit::built();
    let twin = util::repo().join("tests/data/packs/sync-twin");
    let r = sync_check(out, &["--shifts=0..0:1", "--model", twin.to_str().unwrap()]);
    let m = &r["model"];
    assert_eq!(m["id"], "test-sync-twin");
    let ds = openx_sound::loader::Dataset::open(out).unwrap();
    let (mut judged, mut short) = (0, 0);
    for e in m["episodes"].as_array().unwrap() {
        let audio = ds
            .episode(e["episode_index"].as_u64().unwrap())
            .unwrap()
            .audio;
        const N: usize = 76800;
        if audio.len() < N {
            assert!(e["model"].is_null(), "{e}");
            short += 1;
            continue;
        }
        judged += 1;
        let mut starts = vec![0];
        if audio.len() > N {
            starts.push(audio.len() - N);
        }
        let windows = e["model"]["windows"].as_array().unwrap();
        assert_eq!(windows.len(), starts.len(), "{e}");
        for (w, &start) in windows.iter().zip(&starts) {
            let ms = audio[start..start + N]
                .iter()
                .map(|&x| f64::from(x) * f64::from(x))
                .sum::<f64>()
                / N as f64;
            let logits: Vec<f64> = (0..21)
                .map(|k| 1000.0 * ms * (k as f64 - 10.0) - (k as f64 - 10.0).abs())
                .collect();
            let (best, top) =
                logits
                    .iter()
                    .enumerate()
                    .fold((0, f64::MIN), |b, (k, &v)| if v > b.1 { (k, v) } else { b });
            let confidence = 1.0 / logits.iter().map(|v| (v - top).exp()).sum::<f64>();
            assert_eq!(w["start_s"].as_f64().unwrap(), start as f64 / 16000.0);
            let offset = w["offset_s"].as_f64().unwrap();
            assert!(
                (offset - (-2.0 + 0.2 * best as f64)).abs() < 1e-9,
                "{w} vs class {best}"
            );
            let got = w["confidence"].as_f64().unwrap();
            assert!(
                (got - confidence).abs() < 1e-3,
                "{w}: confidence {confidence}"
            );
        }
    }
    // The real Bridge episodes are 2 s: too short for a 4.8 s window.
    assert!(
        judged >= 10 && short >= 50,
        "{judged} judged, {short} too short"
    );
    let groups = m["groups"].as_array().unwrap();
    let total: u64 = groups.iter().map(|g| g["episodes"].as_u64().unwrap()).sum();
    assert_eq!(total as usize, judged + short);
}

#[test]
fn a_sync_model_whose_graph_is_not_the_one_it_names_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let twin = util::repo().join("tests/data/packs/sync-twin");
    for f in ["sync-model.json", "sync.onnx"] {
        std::fs::copy(twin.join(f), tmp.path().join(f)).unwrap();
    }
    let mut g = std::fs::read(tmp.path().join("sync.onnx")).unwrap();
    let last = g.len() - 1;
    g[last] ^= 1;
    std::fs::write(tmp.path().join("sync.onnx"), g).unwrap();
    let out = crate::audit::built();
    let (code, _, err) = util::run(&[
        "sync-check",
        "-q",
        "--dataset",
        out.to_str().unwrap(),
        "--shifts=0..0:1",
        "--model",
        tmp.path().to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("sync.onnx") && err.contains("sha256"), "{err}");
}

#[test]
fn a_sync_model_naming_fewer_offsets_than_its_classes_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let twin = util::repo().join("tests/data/packs/sync-twin");
    std::fs::copy(twin.join("sync.onnx"), tmp.path().join("sync.onnx")).unwrap();
    let mut m: Value =
        serde_json::from_slice(&std::fs::read(twin.join("sync-model.json")).unwrap()).unwrap();
    m["offsets_s"].as_array_mut().unwrap().pop();
    std::fs::write(tmp.path().join("sync-model.json"), m.to_string()).unwrap();
    let out = crate::audit::built();
    let (code, _, err) = util::run(&[
        "sync-check",
        "-q",
        "--dataset",
        out.to_str().unwrap(),
        "--model",
        tmp.path().to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains("sync-model.json") && err.contains("21 classes and offsets_s names 20"),
        "{err}"
    );
}

#[test]
fn a_build_with_a_sync_model_records_its_offsets_and_the_report_shows_both() {
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    let twin = util::repo().join("tests/data/packs/sync-twin");
    let (code, _, err) = util::run(&[
        "build",
        "-q",
        "--manifest",
        m.to_str().unwrap(),
        "--sync-model",
        twin.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let out = tmp.path().join("out");
    let recorded: Value =
        serde_json::from_slice(&std::fs::read(out.join("sync-model.json")).unwrap()).unwrap();
    let episodes = recorded["episodes"].as_array().unwrap();
    // Every written episode, each with the check's verdict beside the model's windows.
    assert_eq!(episodes.len(), 6);
    let judged = episodes.iter().filter(|e| !e["model"].is_null()).count();
    assert!(judged >= 3, "{recorded}");
    for e in episodes.iter().filter(|e| !e["model"].is_null()) {
        for w in e["model"]["windows"].as_array().unwrap() {
            let c = w["confidence"].as_f64().unwrap();
            assert!(c > 0.0 && c <= 1.0, "{w}");
        }
    }
    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["sync_model"], recorded);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("Second opinion: test-sync-twin"),
        "no model section"
    );
    // The same bytes from a second build of the same inputs.
    let tmp2 = tempfile::tempdir().unwrap();
    let m2 = util::one_dataset_manifest(tmp2.path(), "out", &util::sample_build(), "");
    let (code, _, err) = util::run(&[
        "build",
        "-q",
        "--manifest",
        m2.to_str().unwrap(),
        "--sync-model",
        twin.to_str().unwrap(),
        "--jobs",
        "1",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        std::fs::read(out.join("sync-model.json")).unwrap(),
        std::fs::read(tmp2.path().join("out/sync-model.json")).unwrap()
    );
}

/// `--tracks`: audio made elsewhere, one WAV per episode named by its index, judged without
/// touching the shards; the built tracks written as files give the built tracks' figures, and
/// a file that is not the episode's exact 16 kHz mono track is refused by name.
#[test]
fn tracks_made_elsewhere_are_checked_as_the_built_ones_and_bad_files_refused_by_name() {
    let out = crate::audit::built();
    let ds = openx_sound::loader::Dataset::open(out).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("tracks");
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, samples: &[f32], rate: u32, channels: u16, float: bool| {
        let spec = hound::WavSpec {
            channels,
            sample_rate: rate,
            bits_per_sample: if float { 32 } else { 16 },
            sample_format: if float {
                hound::SampleFormat::Float
            } else {
                hound::SampleFormat::Int
            },
        };
        let mut w = hound::WavWriter::create(dir.join(name), spec).unwrap();
        for &x in samples {
            for _ in 0..channels {
                if float {
                    w.write_sample(x).unwrap();
                } else {
                    w.write_sample((x * 32767.0).round() as i16).unwrap();
                }
            }
        }
        w.finalize().unwrap();
    };
    for e in ds.episodes() {
        let audio = ds.episode(e.episode_index).unwrap().audio;
        write(
            &format!("episode-{:06}.wav", e.episode_index),
            &audio,
            16_000,
            1,
            true,
        );
    }
    let dir_s = dir.to_str().unwrap();
    let built = sync_check(out, &["--shifts=-500..500:250"]);
    let files = sync_check(out, &["--shifts=-500..500:250", "--tracks", dir_s]);
    // The same samples as floats: the same checks, episode by episode.
    assert_eq!(built["episodes"], files["episodes"]);
    assert_eq!(files["tracks"], format!("files in {dir_s}"));
    // Every bad file named at once, the run refused before any work.
    let first = &ds.episodes()[0];
    let second = &ds.episodes()[1];
    let third = &ds.episodes()[2];
    let a = ds.episode(first.episode_index).unwrap().audio;
    write(
        &format!("episode-{:06}.wav", first.episode_index),
        &a[1..],
        16_000,
        1,
        true,
    );
    write(
        &format!("episode-{:06}.wav", second.episode_index),
        &a,
        48_000,
        1,
        false,
    );
    write(
        &format!("episode-{:06}.wav", third.episode_index),
        &a,
        16_000,
        2,
        false,
    );
    let gone = &ds.episodes()[3];
    std::fs::remove_file(dir.join(format!("episode-{:06}.wav", gone.episode_index))).unwrap();
    let (code, _, err) = util::run(&[
        "sync-check",
        "-q",
        "--dataset",
        out.to_str().unwrap(),
        "--tracks",
        dir_s,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(&format!(
            "episode-{:06}.wav: {} samples: episode {} has",
            first.episode_index,
            a.len() - 1,
            first.episode_index
        )) && err.contains(&format!(
            "episode-{:06}.wav: 48000 Hz",
            second.episode_index
        )) && err.contains(&format!(
            "episode-{:06}.wav: 2 channels",
            third.episode_index
        )) && err.contains(&format!(
            "no episode-{:06}.wav or episode-{:06}.flac",
            gone.episode_index, gone.episode_index
        )) && err.contains("4 of "),
        "{err}"
    );
}
