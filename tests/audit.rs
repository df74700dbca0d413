//! The audit: sample, previews checked with ffprobe, sheets that hide what they must, Label
//! Studio files, scoring against hand-computed figures, malformed sheets, determinism.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use openx_sound::audit::key::Key;
use serde_json::Value;

use crate::util;

/// The embedded sample and every real fixture built into one dataset (once per test run):
/// five source datasets at 3, 5 and 10 Hz, 64x64 to 640x480 views.
pub fn built() -> &'static Path {
    static BUILT: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &BUILT
        .get_or_init(|| {
            let tmp = tempfile::tempdir().unwrap();
            let f = util::fixtures();
            let m = tmp.path().join("subset.yaml");
            std::fs::write(
                &m,
                format!(
                    "version: 1\noutput: out\ndatasets:\n  - path: {}\n    control_hz: 10\n    splits: [train, val]\n  - path: {}\n    splits: [train, val]\n  - path: {}\n    control_hz: 3\n  - path: {}\n  - path: {}\n    control_hz: 10\n",
                    util::sample_build().display(),
                    f.join("octo_bridge_debug/bridge_dataset/1.0.0").display(),
                    f.join("ds_b/1.0.0").display(),
                    f.join("tfds_bridge_dummy/bridge/1.0.0").display(),
                    f.join("ds_a/1.0.0").display()
                ),
            )
            .unwrap();
            let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap(), "--jobs", "2"]);
            assert_eq!(code, 0, "{err}");
            let out = tmp.path().join("out");
            (tmp, out)
        })
        .1
}

/// Runs `audit` on the built dataset into `out` with `extra` flags.
pub fn audit(out: &Path, extra: &[&str]) -> (i32, String, String) {
    let mut args = vec![
        "audit",
        "-q",
        "--dataset",
        built().to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    util::run(&args)
}

/// The shared audit most tests read: 24 items of the built dataset, 3 controls.
pub fn shared_audit() -> &'static Path {
    static AUDIT: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &AUDIT
        .get_or_init(|| {
            let tmp = tempfile::tempdir().unwrap();
            let out = tmp.path().join("audit");
            let (code, _, err) = audit(
                &out,
                &[
                    "--sample",
                    "24",
                    "--controls",
                    "3",
                    "--jobs",
                    "2",
                    "--seed",
                    "5",
                ],
            );
            assert_eq!(code, 0, "{err}");
            (tmp, out)
        })
        .1
}

/// Every file under `dir` (relative path) with its bytes.
pub fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

fn key() -> Key {
    Key::read(&shared_audit().join("key.json")).unwrap()
}

#[test]
fn an_audit_is_byte_identical_across_jobs_and_a_rerun_keeps_its_previews() {
    let tmp = tempfile::tempdir().unwrap();
    let one = tmp.path().join("one");
    let (code, stdout, err) = audit(
        &one,
        &[
            "--sample",
            "24",
            "--controls",
            "3",
            "--jobs",
            "1",
            "--seed",
            "5",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("27 previews made, 0 kept"), "{stdout}");
    let (a, b) = (tree(&one), tree(shared_audit()));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in &a {
        assert!(
            bytes == &b[name],
            "{name} differs between --jobs 1 and --jobs 2"
        );
    }
    // A rerun keeps every finished preview; a damaged one is made again, the same.
    let victim = a.keys().find(|k| k.ends_with(".mp4")).unwrap().clone();
    std::fs::write(one.join(&victim), b"damaged").unwrap();
    let (code, stdout, err) = audit(
        &one,
        &[
            "--sample",
            "24",
            "--controls",
            "3",
            "--jobs",
            "2",
            "--seed",
            "5",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("1 previews made, 26 kept"), "{stdout}");
    assert_eq!(tree(&one), a);
    // Another seed is another audit: refused in this folder, other episodes elsewhere.
    let (code, _, err) = audit(&one, &["--sample", "24", "--seed", "6"]);
    assert_eq!(code, 2);
    assert!(err.contains("holds another audit"), "{err}");
    // A folder of someone else's files is not written into.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), b"mine").unwrap();
    let (code, _, err) = audit(&foreign, &["--sample", "4"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("not empty") && err.contains("notes.txt"),
        "{err}"
    );
    assert_eq!(std::fs::read_dir(&foreign).unwrap().count(), 1);
}

#[test]
fn the_sample_is_stratified_and_says_when_it_is_everything() {
    let k = key();
    let by: BTreeMap<&str, usize> = k
        .strata
        .iter()
        .map(|s| (s.dataset.as_str(), s.sampled))
        .collect();
    // 67 episodes: sample 6, bridge_dataset 50, ds_b 4, bridge 1, ds_a 6 -> 24 in proportion.
    let total: usize = k.strata.iter().map(|s| s.episodes).sum();
    assert_eq!(total, 67);
    assert_eq!(by.values().sum::<usize>(), 24);
    assert_eq!(by["bridge_dataset"], 18);
    assert!(k.note.is_none());
    let real = k.items.iter().filter(|i| i.control.is_none()).count();
    assert_eq!((real, k.items.len()), (24, 27));
    // Asking for more than there is: all of it, said plainly.
    let tmp = tempfile::tempdir().unwrap();
    let (code, _, err) = audit(
        &tmp.path().join("a"),
        &["--sample", "500", "--controls", "0", "--annotators", "1"],
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("500 asked for, the dataset has 67 written episodes: all of them are audited"),
        "{err}"
    );
}

fn ffprobe(path: &Path) -> Value {
    let out = std::process::Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-count_frames",
            "-show_streams",
            "-show_format",
            "-of",
            "json",
        ])
        .arg(path)
        .output()
        .expect("ffprobe (Debian's ffmpeg, scripts/setup.sh installs it)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn decoded_samples(path: &Path) -> usize {
    let out = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(path)
        .args(["-map", "0:a", "-f", "s16le", "-ac", "1", "-"])
        .output()
        .unwrap();
    out.stdout.len() / 2
}

/// Checks one preview against the episode: H.264 + AAC, constant f_c, one frame per step,
/// N samples of audio, both streams starting at 0.
fn check_preview(path: &Path, steps: u64, fc: (u64, u64)) {
    let p = ffprobe(path);
    let s = p["streams"].as_array().unwrap();
    let (v, a) = (&s[0], &s[1]);
    let at = path.display();
    assert_eq!(v["codec_name"], "h264", "{at}");
    assert_eq!(a["codec_name"], "aac", "{at}");
    assert_eq!(a["sample_rate"], "16000", "{at}");
    // Constant frame rate at exactly f_c.
    let rate = |r: &Value| -> (u64, u64) {
        let (n, d) = r.as_str().unwrap().split_once('/').unwrap();
        let (n, d): (u64, u64) = (n.parse().unwrap(), d.parse().unwrap());
        let g = gcd(n, d);
        (n / g, d / g)
    };
    let g = gcd(fc.0, fc.1);
    let fc = (fc.0 / g, fc.1 / g);
    assert_eq!(rate(&v["r_frame_rate"]), fc, "{at}");
    assert_eq!(rate(&v["avg_frame_rate"]), fc, "{at}");
    assert_eq!(
        v["nb_read_frames"]
            .as_str()
            .unwrap()
            .parse::<u64>()
            .unwrap(),
        steps,
        "{at}"
    );
    // The video lasts exactly T / f_c (the last frame keeps its duration).
    let vdur: f64 = v["duration"].as_str().unwrap().parse().unwrap();
    let want = steps as f64 * fc.1 as f64 / fc.0 as f64;
    assert!(
        (vdur - want).abs() < 1e-3,
        "{at}: video {vdur} s, {steps} steps at f_c last {want} s"
    );
    assert_eq!(v["start_time"], "0.000000", "{at}");
    assert_eq!(
        a["start_time"], "0.000000",
        "{at}: audio does not start with the first frame"
    );
    // N samples: the edit list hides the 1024 priming samples; the last AAC frame is padded.
    let n = steps * 16000 * fc.1 / fc.0;
    let ts = a["duration_ts"].as_u64().unwrap();
    assert!(
        ts.abs_diff(n) < 64,
        "{at}: audio duration {ts} samples, N = {n}"
    );
    let decoded = decoded_samples(path) as u64;
    assert!(
        decoded >= n && decoded < n + 2048,
        "{at}: decoded {decoded}, N = {n}"
    );
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

#[test]
fn every_preview_has_its_episodes_timing_and_track() {
    let k = key();
    let rates: BTreeMap<&str, (u64, u64)> = [("10", (10, 1)), ("5", (5, 1)), ("3", (3, 1))].into();
    let mut seen = std::collections::BTreeSet::new();
    for i in &k.items {
        let fc = rates[i.control_hz.as_str()];
        seen.insert(fc);
        check_preview(
            &shared_audit().join(format!("media/{}.mp4", i.item_id)),
            i.num_steps,
            fc,
        );
    }
    assert!(seen.len() >= 3, "rates covered: {seen:?}");
}

/// The frames of a video stream that are keyframes, in order.
pub fn keyframes(path: &Path) -> Vec<usize> {
    let out = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .args(["frame=key_frame", "-of", "csv=p=0"])
        .arg(path)
        .output()
        .unwrap();
    // One line per frame; side data adds empty lines, which are no frames.
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .filter(|(_, l)| l.trim_end_matches(',') == "1")
        .map(|(i, _)| i)
        .collect()
}

#[test]
fn a_scrubbing_annotator_lands_on_a_keyframe_within_a_second() {
    // Closed GOPs of one second: a seek decodes at most f_c frames, from a keyframe no
    // earlier frame leans on.
    let k = key();
    for i in k.items.iter().take(6) {
        let fc: f64 = i.control_hz.parse().unwrap();
        let every = fc.round().max(1.0) as usize;
        let p = shared_audit().join(format!("media/{}.mp4", i.item_id));
        let want: Vec<usize> = (0..i.num_steps as usize).step_by(every).collect();
        assert_eq!(keyframes(&p), want, "{}", p.display());
    }
}

#[test]
fn previews_at_fractional_rates_do_not_drift() {
    let tmp = tempfile::tempdir().unwrap();
    for (num, den, steps) in [(15u64, 4u64, 37u64), (25, 2, 101), (30, 1, 90)] {
        let rate = openx_sound::time::Rate::new(num, den).unwrap();
        let frames: Vec<Vec<u8>> = (0..steps)
            .map(|t| vec![(t * 7 % 256) as u8; 100 * 60 * 3])
            .collect();
        let n = rate.track_len(steps) as usize;
        let audio: Vec<f32> = (0..n).map(|i| (i as f32 * 0.05).sin() * 0.3).collect();
        let path = tmp.path().join(format!("p{num}-{den}.mp4"));
        let info =
            openx_sound::audit::preview::write_mp4(&path, 100, 60, &frames, rate, &audio).unwrap();
        // 100x60 is scaled up by a whole factor to at least 256 on its long side, kept even.
        assert_eq!((info.width, info.height), (300, 180));
        check_preview(&path, steps, (num, den));
    }
}

#[test]
fn sheets_and_pages_reveal_no_episode_control_or_verdict() {
    let k = key();
    let dir = shared_audit();
    assert_eq!(k.annotators.len(), 2);
    let mut orders = Vec::new();
    for a in &k.annotators {
        let csv = std::fs::read_to_string(dir.join(&a.name).join("sheet.csv")).unwrap();
        let page = std::fs::read_to_string(dir.join(&a.name).join("index.html")).unwrap();
        // The guide the page cites is beside it, the shipped one.
        assert!(page.contains("href=\"GUIDE.md\""));
        assert_eq!(
            std::fs::read_to_string(dir.join(&a.name).join("GUIDE.md")).unwrap(),
            std::fs::read_to_string(util::repo().join("audit/GUIDE.md")).unwrap()
        );
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "audit_id,annotator,item_id,dataset,synchronized,relevant,notes"
        );
        assert_eq!(lines.len(), 1 + k.items.len());
        let ids: Vec<&str> = lines[1..]
            .iter()
            .map(|l| l.split(',').nth(2).unwrap())
            .collect();
        assert_eq!(ids, a.items.iter().map(String::as_str).collect::<Vec<_>>());
        orders.push(ids.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        // What the page says of its items (its own code has a <video controls> attribute).
        let items = page
            .lines()
            .find(|l| l.starts_with("const ITEMS = "))
            .unwrap()
            .to_string();
        for text in [&csv, &items] {
            for secret in [
                "control",
                "shift",
                "swap",
                "in_sync",
                "out_of_sync",
                "verdict",
                "offset",
                "sample/train",
                "episode_0",
            ] {
                assert!(!text.contains(secret), "{} reveals {secret:?}", a.name);
            }
            for i in &k.items {
                assert!(
                    !text.contains(&i.identity),
                    "{} names episode {}",
                    a.name,
                    i.identity
                );
            }
        }
        assert!(page.contains(&k.audit_id) && page.contains("localStorage"));
    }
    assert_ne!(orders[0], orders[1], "both annotators see the same order");
    let mut sorted: Vec<Vec<String>> = orders.clone();
    for o in &mut sorted {
        o.sort();
    }
    assert_eq!(sorted[0], sorted[1]);
    // Previews of controls are named and tagged like every other preview.
    let ctl = k.items.iter().find(|i| i.control.is_some()).unwrap();
    let plain = k.items.iter().find(|i| i.control.is_none()).unwrap();
    let tags = |i: &openx_sound::audit::key::KeyItem| {
        ffprobe(&dir.join(format!("media/{}.mp4", i.item_id)))["format"]["tags"].clone()
    };
    assert_eq!(tags(ctl), tags(plain));
    // The Label Studio project: every item, no predictions.
    let tasks: Vec<Value> =
        serde_json::from_slice(&std::fs::read(dir.join("label-studio/tasks.json")).unwrap())
            .unwrap();
    assert_eq!(tasks.len(), k.items.len());
    assert!(tasks
        .iter()
        .all(|t| t.get("predictions").is_none() && t["data"]["audit_id"] == k.audit_id.as_str()));
    // Each task's media are the item's files under media/, where the project's storage is.
    for t in &tasks {
        let id = t["data"]["item_id"].as_str().unwrap();
        for (field, ext) in [("video", "mp4"), ("picture", "png")] {
            let url = t["data"][field].as_str().unwrap();
            assert_eq!(url, format!("/data/local-files/?d=media/{id}.{ext}"));
            assert!(dir.join(format!("media/{id}.{ext}")).is_file(), "{url}");
        }
    }
    let config = std::fs::read_to_string(dir.join("label-studio/config.xml")).unwrap();
    for tag in [
        "<Video name=\"video\" value=\"$video\"",
        "sync=\"audio\"",
        "<Audio name=\"audio\" value=\"$video\" sync=\"video\"",
        "<Image name=\"picture\" value=\"$picture\"",
        "<Choices name=\"synchronized\"",
        "<Choices name=\"relevant\"",
        "<TextArea name=\"notes\"",
    ] {
        assert!(config.contains(tag), "{tag}");
    }
}

/// Writes a filled sheet for annotator `a` of the shared audit: `answer(item)` gives
/// (synchronized, relevant).
pub fn filled_sheet(
    dir: &Path,
    a: usize,
    answer: &dyn Fn(&openx_sound::audit::key::KeyItem) -> (&'static str, &'static str),
) -> PathBuf {
    let k = key();
    let name = &k.annotators[a].name;
    let mut s = String::from("audit_id,annotator,item_id,dataset,synchronized,relevant,notes\n");
    for id in &k.annotators[a].items {
        let i = k.item(id).unwrap();
        let (x, y) = answer(i);
        s += &format!(
            "{},{name},{id},{},{x},{y},\"a note, with a comma\"\n",
            k.audit_id, i.dataset
        );
    }
    let p = dir.join(format!("{name}.csv"));
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn scoring_two_filled_sheets_gives_the_hand_computed_figures() {
    let k = key();
    let tmp = tempfile::tempdir().unwrap();
    let real: Vec<&str> = k
        .items
        .iter()
        .filter(|i| i.control.is_none())
        .map(|i| i.item_id.as_str())
        .collect();
    assert_eq!(real.len(), 24);
    // Annotator 1: "no" on the first 2 real items, "unsure" on the 3rd, "yes" on the rest,
    // and "no" on every control. Annotator 2: "no" on items 2 and 4, "yes" elsewhere,
    // misses one control. Relevance: both "yes" except annotator 2's "no" on item 1.
    let pos = |i: &openx_sound::audit::key::KeyItem| real.iter().position(|r| *r == i.item_id);
    let first_control = k
        .items
        .iter()
        .find(|i| i.control.is_some())
        .unwrap()
        .item_id
        .clone();
    let a1 = filled_sheet(tmp.path(), 0, &|i| match pos(i) {
        None => ("no", "yes"),
        Some(0 | 1) => ("no", "yes"),
        Some(2) => ("unsure", "yes"),
        Some(_) => ("yes", "yes"),
    });
    let fc = first_control.clone();
    let a2 = filled_sheet(tmp.path(), 1, &move |i| match pos(i) {
        None if i.item_id == fc => ("yes", "yes"),
        None => ("no", "yes"),
        Some(0) => ("yes", "no"),
        Some(1 | 3) => ("no", "yes"),
        Some(_) => ("yes", "yes"),
    });
    let html = tmp.path().join("s.html");
    let (code, stdout, err) = util::run(&[
        "audit",
        "score",
        "--json",
        "--html",
        html.to_str().unwrap(),
        "--key",
        shared_audit().join("key.json").to_str().unwrap(),
        a1.to_str().unwrap(),
        a2.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let s: Value = serde_json::from_str(&stdout).unwrap();
    // Headline: annotator 1 says yes to 21 of 24, annotator 2 to 22 of 24: 43 of 48.
    assert_eq!(
        (
            s["synchronized"]["k"].as_u64(),
            s["synchronized"]["n"].as_u64()
        ),
        (Some(43), Some(48))
    );
    // Split by rate: the two parts add up to the headline, and the first holds the ratings
    // of the stratified items at 10 Hz and above (the shared build has 3, 5 and 10 Hz sets).
    let split = &s["synchronized_by_rate"];
    let part = |k: &str, f: &str| split[k][f].as_u64().unwrap();
    let key: Value =
        serde_json::from_slice(&std::fs::read(shared_audit().join("key.json")).unwrap()).unwrap();
    let fast = key["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["selected"] == "stratified")
        .filter(|i| {
            let hz: openx_sound::time::Rate = i["control_hz"].as_str().unwrap().parse().unwrap();
            hz.as_f64() >= 10.0
        })
        .count() as u64;
    assert!(fast > 0 && fast < 24, "{fast}");
    assert_eq!(part("at_10hz_and_above", "n"), 2 * fast, "{split}");
    assert_eq!(part("below_10hz", "n"), 48 - 2 * fast, "{split}");
    assert_eq!(
        part("at_10hz_and_above", "k") + part("below_10hz", "k"),
        43,
        "{split}"
    );
    let (p, n, z) = (43.0 / 48.0, 48.0, 1.959963984540054f64);
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / (1.0 + z * z / n);
    let w = &s["synchronized"]["wilson95"];
    assert!((w[0].as_f64().unwrap() - (centre - half)).abs() < 1e-12);
    assert!((w[1].as_f64().unwrap() - (centre + half)).abs() < 1e-12);
    // Over items: both confirmed items 4..23 (20 of 24), at least one all but item 1.
    assert_eq!(s["synchronized_items_agreed"]["k"], 20);
    assert_eq!(s["synchronized_items_agreed"]["n"], 24);
    assert_eq!(s["synchronized_items_any"]["k"], 23);
    // The cluster bootstrap's interval holds the pooled share, and is the same every run.
    let c = &s["synchronized_cluster95"];
    let (lo, hi) = (c[0].as_f64().unwrap(), c[1].as_f64().unwrap());
    assert!(lo < p && p < hi && hi - lo > 0.05, "{c}");
    // Kappa and AC1 on "synchronized", 3 categories, 24 items. Table (rows a1, cols a2):
    // item 0: no/yes, 1: no/no, 2: unsure/yes, 3: yes/no, 4..23: yes/yes (20).
    let po = 21.0 / 24.0;
    let (r_yes, r_no, r_uns) = (21.0 / 24.0, 2.0 / 24.0, 1.0 / 24.0);
    let (c_yes, c_no, c_uns) = (22.0 / 24.0, 2.0 / 24.0, 0.0);
    let pe_k = r_yes * c_yes + r_no * c_no + r_uns * c_uns;
    let kappa = (po - pe_k) / (1.0 - pe_k);
    let pi = |r: f64, c: f64| (r + c) / 2.0;
    let pe_g = [pi(r_yes, c_yes), pi(r_no, c_no), pi(r_uns, c_uns)]
        .iter()
        .map(|p| p * (1.0 - p))
        .sum::<f64>()
        / 2.0;
    let ac1 = (po - pe_g) / (1.0 - pe_g);
    let pair = &s["pairs"][0]["synchronized"];
    assert!((pair["observed"].as_f64().unwrap() - po).abs() < 1e-12);
    assert!(
        (pair["cohen_kappa"].as_f64().unwrap() - kappa).abs() < 1e-12,
        "{pair} vs {kappa}"
    );
    assert!(
        (pair["gwet_ac1"].as_f64().unwrap() - ac1).abs() < 1e-12,
        "{pair} vs {ac1}"
    );
    // Controls: annotator 1 caught all 3, annotator 2 two.
    assert_eq!(s["annotators"][0]["controls_caught"]["k"], 3);
    assert_eq!(s["annotators"][1]["controls_caught"]["k"], 2);
    assert_eq!(s["annotators"][1]["controls_caught"]["n"], 3);
    // Disagreements: items 0 (both questions), 2 and 3 — item 1 is no/no.
    let dis: Vec<&str> = s["disagreements"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["item_id"].as_str().unwrap())
        .collect();
    let mut want = vec![real[0], real[2], real[3]];
    want.sort();
    let mut got = dis.clone();
    got.sort();
    assert_eq!(got, want);
    assert!(s["disagreements"][0]["identity"].is_string());
    // The text report and the HTML page carry the same headline.
    let (code, text, _) = util::run(&[
        "audit",
        "score",
        "--key",
        shared_audit().join("key.json").to_str().unwrap(),
        a1.to_str().unwrap(),
        a2.to_str().unwrap(),
        "--html",
        tmp.path().join("s.html").to_str().unwrap(),
    ]);
    assert_eq!(code, 0);
    assert!(text.contains("89.6% (43/48"), "{text}");
    assert!(std::fs::read_to_string(tmp.path().join("s.html"))
        .unwrap()
        .contains("89.6% (43/48"));
    // Without --html, scoring writes nothing, beside the key or anywhere.
    let before = tree(shared_audit());
    let (code, _, err) = util::run(&[
        "audit",
        "score",
        "--key",
        shared_audit().join("key.json").to_str().unwrap(),
        a1.to_str().unwrap(),
        a2.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(tree(shared_audit()), before);
    assert!(!shared_audit().join("score.html").exists());
}

#[test]
fn a_malformed_or_incomplete_sheet_is_an_error_naming_file_row_and_column() {
    let k = key();
    let tmp = tempfile::tempdir().unwrap();
    let good = filled_sheet(tmp.path(), 0, &|_| ("yes", "yes"));
    let text = std::fs::read_to_string(&good).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let key_path = shared_audit().join("key.json");
    let score = |name: &str, body: &str| -> String {
        let p = tmp.path().join(name);
        std::fs::write(&p, body).unwrap();
        let html = tmp.path().join("s.html");
        let (code, stdout, err) = util::run(&[
            "audit",
            "score",
            "--html",
            html.to_str().unwrap(),
            "--key",
            key_path.to_str().unwrap(),
            p.to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{name} was scored: {stdout}");
        assert!(err.contains(name), "{name}: {err}");
        err
    };
    let with_line = |i: usize, l: String| {
        let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        v[i] = l;
        v.join("\n") + "\n"
    };
    let e = score("missing.csv", &(lines[..lines.len() - 2].join("\n") + "\n"));
    assert!(e.contains("incomplete: 2 of 27 items have no row"), "{e}");
    let e = score(
        "unknown.csv",
        &with_line(
            3,
            lines[3].replace(&k.annotators[0].items[2], "i000000000000"),
        ),
    );
    assert!(
        e.contains("row 4, column item_id") && e.contains("not an item of this audit"),
        "{e}"
    );
    let e = score(
        "value.csv",
        &with_line(5, lines[5].replacen(",yes,", ",maybe,", 1)),
    );
    assert!(
        e.contains("row 6, column synchronized")
            && e.contains("\"maybe\" is not one of yes, no, unsure"),
        "{e}"
    );
    let e = score(
        "blank.csv",
        &with_line(2, lines[2].replacen(",yes,yes,", ",yes,,", 1)),
    );
    assert!(
        e.contains("row 3, column relevant") && e.contains("incomplete"),
        "{e}"
    );
    let e = score(
        "other.csv",
        &with_line(7, lines[7].replacen(&k.audit_id, "0123456789abcdef", 1)),
    );
    assert!(
        e.contains("row 8, column audit_id") && e.contains("another audit"),
        "{e}"
    );
    let e = score("twice.csv", &(text.clone() + lines[4] + "\n"));
    assert!(e.contains("second row"), "{e}");
    let e = score(
        "header.csv",
        &with_line(
            0,
            "audit_id,annotator,item,dataset,synchronized,relevant,notes".into(),
        ),
    );
    assert!(
        e.contains("row 1, column 3") && e.contains("\"item_id\""),
        "{e}"
    );
    let e = score(
        "who.csv",
        &with_line(9, lines[9].replacen("annotator-1", "annotator-2", 1)),
    );
    assert!(e.contains("row 10, column annotator"), "{e}");
    // And a Label Studio export from another audit.
    let e = score(
        "ls.json",
        r#"[{"data": {"audit_id": "nope", "item_id": "x"}, "annotations": []}]"#,
    );
    assert!(e.contains("task 1") && e.contains("another audit"), "{e}");
}

#[test]
fn a_label_studio_export_scores_like_the_csv_sheets() {
    let k = key();
    let tmp = tempfile::tempdir().unwrap();
    let tasks: Vec<Value> = serde_json::from_slice(
        &std::fs::read(shared_audit().join("label-studio/tasks.json")).unwrap(),
    )
    .unwrap();
    // Two annotators in one export, as Label Studio writes it: "yes"/"yes" from user 1,
    // user 2 says "no" to every control.
    let export: Vec<Value> = tasks
        .iter()
        .map(|t| {
            let id = t["data"]["item_id"].as_str().unwrap();
            let control = k.item(id).unwrap().control.is_some();
            let result = |s: &str| serde_json::json!([
                {"from_name": "synchronized", "to_name": "video", "type": "choices", "value": {"choices": [s]}},
                {"from_name": "relevant", "to_name": "video", "type": "choices", "value": {"choices": ["yes"]}},
                {"from_name": "notes", "to_name": "video", "type": "textarea", "value": {"text": ["ok"]}}
            ]);
            serde_json::json!({"id": 1, "data": t["data"], "annotations": [
                {"completed_by": 1, "result": result("yes"), "was_cancelled": false},
                {"completed_by": 2, "result": result(if control { "no" } else { "yes" }), "was_cancelled": false}
            ]})
        })
        .collect();
    let p = tmp.path().join("export.json");
    std::fs::write(&p, serde_json::to_vec(&export).unwrap()).unwrap();
    let html = tmp.path().join("s.html");
    let (code, stdout, err) = util::run(&[
        "audit",
        "score",
        "--json",
        "--html",
        html.to_str().unwrap(),
        "--key",
        shared_audit().join("key.json").to_str().unwrap(),
        p.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let s: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(s["annotators"].as_array().unwrap().len(), 2);
    assert_eq!(
        (
            s["synchronized"]["k"].as_u64(),
            s["synchronized"]["n"].as_u64()
        ),
        (Some(48), Some(48))
    );
    assert_eq!(s["annotators"][0]["controls_caught"]["k"], 0);
    assert_eq!(s["annotators"][1]["controls_caught"]["k"], 3);
}

#[test]
fn sync_check_flags_injected_offsets_and_never_passes_a_negative_control() {
    let (code, stdout, err) = util::run(&[
        "sync-check",
        "-q",
        "--json",
        "--dataset",
        built().to_str().unwrap(),
        "--shifts=-600..600:100",
    ]);
    assert_eq!(code, 0, "{err}");
    let r: Value = serde_json::from_str(&stdout).unwrap();
    let groups = r["groups"].as_array().unwrap();
    let mut conclusive_groups = 0;
    for g in groups {
        let name = format!("{} @ {}", g["dataset"], g["control_hz"]);
        for neg in [
            "swapped_in_sync",
            "silence_in_sync",
            "noise_in_sync",
            "static_in_sync",
        ] {
            assert_eq!(g[neg], 0, "{name}: {neg}");
        }
        // The reference pack's tracks (its targets are measured in sync_bar.rs). It knocks at
        // the arm's silent stops too, which line up with impacts at some shifts: 25 of 29
        // conclusive shifts >= 200 ms flagged here, 97% over 200 generated episodes.
        // Where a frame is longer than 100 ms the check judges by one frame (ds_b at 3 Hz:
        // 333 ms), so the shifts that must be flagged start past it.
        let frame = g["frame_ms"].as_f64().unwrap();
        let lo = if frame <= 100.0 {
            200
        } else {
            ((frame / 100.0).floor() as i64 + 1) * 100
        };
        let by = g["by_shift"].as_array().unwrap();
        let (k, n) = by
            .iter()
            .filter(|f| f["abs_shift_ms"].as_i64().unwrap() >= lo)
            .fold((0, 0), |(k, n), f| {
                (
                    k + f["flagged"].as_u64().unwrap(),
                    n + f["conclusive"].as_u64().unwrap(),
                )
            });
        if n == 0 {
            // Real Bridge episodes are 2 s: too short for any verdict, which is what it says.
            assert_eq!(g["inconclusive_share"], 1.0, "{name}");
            continue;
        }
        conclusive_groups += 1;
        assert!(
            k as f64 >= 0.8 * n as f64,
            "{name}: {k} of {n} shifts >= {lo} ms flagged"
        );
    }
    // The sample and ds_a at 10 Hz, ds_b at 3 Hz.
    assert_eq!(conclusive_groups, 3);
    // At 3 Hz a frame is 333 ms: every ds_b episode says its resolution is limited.
    let limited: Vec<&Value> = r["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["resolution_limited"] == true)
        .collect();
    assert_eq!(limited.len(), 4);
    assert!(limited.iter().all(|e| e["dataset"] == "ds_b"));
}

/// The decoded mono track of a preview, as floats.
fn decoded_track(path: &Path) -> Vec<f32> {
    let out = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(path)
        .args(["-map", "0:a", "-f", "s16le", "-ac", "1", "-"])
        .output()
        .unwrap();
    out.stdout
        .chunks_exact(2)
        .map(|b| f32::from(i16::from_le_bytes([b[0], b[1]])) / 32768.0)
        .collect()
}

/// The longest run of samples below 1e-3 at the start and at the end, in ms.
fn silent_ends_ms(x: &[f32]) -> (f64, f64) {
    let quiet = |s: &&f32| s.abs() < 1e-3;
    let ms = |n: usize| n as f64 * 1000.0 / 16_000.0;
    (
        ms(x.iter().take_while(quiet).count()),
        ms(x.iter().rev().take_while(quiet).count()),
    )
}

fn rms(x: &[f32]) -> f64 {
    (x.iter().map(|&s| f64::from(s) * f64::from(s)).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

#[test]
fn no_simple_statistic_tells_a_control_from_its_twin() {
    // Every episode sampled: the controls must reuse sampled episodes, so each has a twin
    // showing the same video with the true track, and the audit says so.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("all");
    let (code, _, err) = audit(
        &out,
        &[
            "--sample",
            "1000",
            "--controls",
            "8",
            "--seed",
            "3",
            "--jobs",
            "2",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("warning: 8 controls show a video"), "{err}");
    let k = Key::read(&out.join("key.json")).unwrap();
    assert_eq!(k.repeated_videos.len(), 8);
    assert!(k
        .note
        .as_deref()
        .unwrap_or("")
        .contains("see repeated_videos"));
    let size = |id: &str, ext: &str| {
        std::fs::metadata(out.join(format!("media/{id}.{ext}")))
            .unwrap()
            .len() as f64
    };
    let (mut shifts, mut smaller_mp4, mut larger_png) = (0, 0, 0);
    for r in &k.repeated_videos {
        let c = k.item(&r.control).unwrap();
        let twin = k.item(&r.twin).unwrap();
        assert_eq!(
            (c.dataset.as_str(), c.episode_index),
            (twin.dataset.as_str(), twin.episode_index)
        );
        let a = decoded_track(&out.join(format!("media/{}.mp4", r.control)));
        let b = decoded_track(&out.join(format!("media/{}.mp4", r.twin)));
        // Duration: the same to the sample.
        assert_eq!(a.len(), b.len(), "{}", r.control);
        // No silent end a control has and its twin has not (the old shift left 357-595 ms).
        let ((ca, cb), (ta, tb)) = (silent_ends_ms(&a), silent_ends_ms(&b));
        for (ctl, own) in [(ca, ta), (cb, tb)] {
            assert!(
                ctl < 250.0 || own >= 250.0,
                "{}: {ctl} ms silent, twin {own} ms",
                r.control
            );
        }
        let rel = |x: f64, y: f64| (x - y).abs() / y;
        if matches!(
            c.control,
            Some(openx_sound::audit::sample::Control::Shift { .. })
        ) {
            shifts += 1;
            // A shift moves the sound, it neither adds nor removes any.
            assert!(
                rel(rms(&a), rms(&b)) < 0.02,
                "{}: rms {} vs {}",
                r.control,
                rms(&a),
                rms(&b)
            );
            let (m, p) = (
                rel(size(&r.control, "mp4"), size(&r.twin, "mp4")),
                rel(size(&r.control, "png"), size(&r.twin, "png")),
            );
            eprintln!(
                "{}: mp4 {:+.2}%, png {:+.2}%",
                r.control,
                100.0 * (size(&r.control, "mp4") / size(&r.twin, "mp4") - 1.0),
                100.0 * (size(&r.control, "png") / size(&r.twin, "png") - 1.0)
            );
            assert!(
                m < 0.05 && p < 0.05,
                "{}: sizes differ by {m} (mp4), {p} (png)",
                r.control
            );
            smaller_mp4 += usize::from(size(&r.control, "mp4") < size(&r.twin, "mp4"));
            larger_png += usize::from(size(&r.control, "png") > size(&r.twin, "png"));
            // Pictures are padded to 16 KiB steps: a size says next to nothing.
            assert_eq!(size(&r.control, "png") as u64 % 16384, 0);
        }
    }
    assert!(shifts >= 4, "{shifts} shift controls");
    // Smaller files were a tell (18 of 18): now neither way wins every time.
    assert!(
        smaller_mp4 > 0 && smaller_mp4 < shifts,
        "{smaller_mp4} of {shifts} control videos smaller than their twin"
    );
    assert!(
        larger_png * 2 <= shifts,
        "{larger_png} of {shifts} control pictures larger than their twin"
    );
    // Label Studio lists tasks in file order: controls must not come as a block.
    let tasks: Vec<Value> =
        serde_json::from_slice(&std::fs::read(out.join("label-studio/tasks.json")).unwrap())
            .unwrap();
    let at: Vec<usize> = tasks
        .iter()
        .enumerate()
        .filter(|(_, t)| {
            k.item(t["data"]["item_id"].as_str().unwrap())
                .unwrap()
                .control
                .is_some()
        })
        .map(|(i, _)| i)
        .collect();
    let n = tasks.len();
    assert_eq!(at.len(), 8);
    assert!(
        at.iter().any(|&i| i < n / 2) && at.iter().any(|&i| i >= n / 2),
        "controls at {at:?} of {n}"
    );
}

/// Pixels of the detector's marks in a picture: visual events (red), onsets (green).
fn mark_pixels(path: &Path) -> (usize, usize) {
    let img = image::open(path).unwrap().to_rgb8();
    let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
    (count([255, 0, 0]), count([30, 150, 60]))
}

#[test]
fn annotators_see_plain_pictures_and_the_detector_marks_only_when_asked() {
    let dir = shared_audit();
    let k = key();
    let (mut review_marks, mut media_marks) = (0, 0);
    for i in &k.items {
        let (r, g) = mark_pixels(&dir.join(format!("review/{}.png", i.item_id)));
        review_marks += r.min(1) + g.min(1);
        let (r, g) = mark_pixels(&dir.join(format!("media/{}.png", i.item_id)));
        media_marks += r + g;
    }
    // The reviewer's copies carry events and onsets; the annotators' none at all.
    assert!(review_marks >= k.items.len(), "{review_marks}");
    assert_eq!(media_marks, 0);
    // --show-detector: the annotators' pictures carry them too, in an audit of its own.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("shown");
    let args = [
        "--sample",
        "4",
        "--controls",
        "1",
        "--seed",
        "5",
        "--show-detector",
    ];
    let (code, _, err) = audit(&out, &args);
    assert_eq!(code, 0, "{err}");
    let shown = Key::read(&out.join("key.json")).unwrap();
    assert_ne!(shown.audit_id, k.audit_id);
    let marked = shown
        .items
        .iter()
        .filter(|i| mark_pixels(&out.join(format!("media/{}.png", i.item_id))) != (0, 0))
        .count();
    assert!(marked >= 4, "{marked} of {}", shown.items.len());
}

#[test]
fn scoring_reads_no_more_than_an_audit_of_this_size_can_hold() {
    let tmp = tempfile::tempdir().unwrap();
    let k = key();
    let score = |sheet: &Path| {
        util::run(&[
            "audit",
            "score",
            "--key",
            shared_audit().join("key.json").to_str().unwrap(),
            sheet.to_str().unwrap(),
        ])
    };
    // A file far larger than the audit's items can fill is refused before it is read.
    let huge = tmp.path().join("huge.json");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(1 << 30)
        .unwrap();
    let (code, _, err) = score(&huge);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("more than an audit of") && err.contains("huge.json"),
        "{err}"
    );
    // A notes field beyond the limit, named by row and column.
    let sheet = filled_sheet(tmp.path(), 0, &|_| ("yes", "yes"));
    let text = std::fs::read_to_string(&sheet).unwrap();
    let long = "x".repeat(openx_sound::audit::answers::MAX_NOTES_CHARS + 1);
    std::fs::write(&sheet, text.replacen("a note, with a comma", &long, 1)).unwrap();
    let (code, _, err) = score(&sheet);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("row 2, column notes") && err.contains("characters"),
        "{err}"
    );
    // More Label Studio tasks than the audit has items.
    let task = serde_json::json!({"data": {"audit_id": k.audit_id, "item_id": k.items[0].item_id}, "annotations": []});
    let many: Vec<serde_json::Value> = vec![task; k.items.len() + 1];
    let ls = tmp.path().join("ls.json");
    std::fs::write(&ls, serde_json::to_vec(&many).unwrap()).unwrap();
    let (code, _, err) = score(&ls);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains(&format!("but the audit has {} items", k.items.len())),
        "{err}"
    );
}
