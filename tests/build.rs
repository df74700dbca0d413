use std::path::{Path, PathBuf};

use openx_sound::manifest::Manifest;
use openx_sound::pipeline::phases::{self, BuildOptions};
use openx_sound::pipeline::plan;
use openx_sound::transform::pack::Pack;
use openx_sound::transform::runtime::Provider;

use crate::util;

/// A manifest over a (possibly copied) sample build, output `out` next to it.
fn manifest_in(dir: &Path, sample: &Path, extra: &str) -> PathBuf {
    let p = dir.join("subset.yaml");
    let body = format!(
        "version: 1\noutput: out\npipeline:\n  seed: 3\n{extra}datasets:\n  - path: {}\n    control_hz: 10\n{}",
        sample.display(),
        util::all_splits(sample)
    );
    std::fs::write(&p, body).unwrap();
    p
}

/// A temp dir holding a manifest over the sample with small shards (several per build).
fn small_shards_sample() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let m = manifest_in(tmp.path(), &util::sample_build(), SMALL_SHARDS);
    (tmp, m)
}

/// The small-shards sample built in one process with one job: what every interrupted,
/// damaged or split build of it must end up equal to.
fn small_shards_reference() -> tempfile::TempDir {
    let (tmp, m) = small_shards_sample();
    build_with(&m, 1, None).unwrap();
    tmp
}

fn build_with(
    manifest: &Path,
    jobs: usize,
    worker: Option<(usize, usize)>,
) -> openx_sound::Result<phases::BuildOutcome> {
    let m = Manifest::load(manifest).unwrap();
    build_plan(&plan::plan(&m, 2, || {}).unwrap(), jobs, worker)
}

/// Builds `p` with the embedded pack on the CPU.
fn build_plan(
    p: &plan::Plan,
    jobs: usize,
    worker: Option<(usize, usize)>,
) -> openx_sound::Result<phases::BuildOutcome> {
    phases::build(
        p,
        Pack::embedded().unwrap(),
        &BuildOptions {
            jobs,
            worker,
            provider: Provider::Cpu,
            devices: Vec::new(),
            planning: (0.0, false),
        },
        &(),
    )
}

/// Every file under `dir`, relative path -> bytes.
fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(root).unwrap().display().to_string();
            // Reports carry timings and peak memory of the runs: meant to differ. The plan
            // cache is not part of the dataset: it names the manifest and source paths.
            if rel == "reports" || rel.starts_with("report.") || rel == ".openx-sound" {
                continue;
            }
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push((
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

pub fn assert_same_tree(a: &Path, b: &Path) {
    let (ta, tb) = (tree(a), tree(b));
    let names = |t: &[(String, Vec<u8>)]| t.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(&ta), names(&tb));
    for ((n, x), (_, y)) in ta.iter().zip(&tb) {
        assert!(x == y, "{n} differs");
    }
}

const SMALL_SHARDS: &str = "  shard_mb: 1.5\n";

#[test]
fn jobs_1_and_2_give_byte_identical_output() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (ma, mb) = (
        manifest_in(a.path(), &util::sample_build(), SMALL_SHARDS),
        manifest_in(b.path(), &util::sample_build(), SMALL_SHARDS),
    );
    let oa = build_with(&ma, 1, None).unwrap();
    let ob = build_with(&mb, 2, None).unwrap();
    assert!(
        oa.shards_built > 1,
        "want several shards, got {}",
        oa.shards_built
    );
    assert_eq!((oa.episodes_written, ob.episodes_written), (6, 6));
    assert_same_tree(&a.path().join("out"), &b.path().join("out"));
    assert!(openx_sound::sink::validate::validate(&a.path().join("out")).is_empty());
}

#[test]
fn workers_plus_finalize_equal_one_process() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (ma, mb) = (
        manifest_in(a.path(), &util::sample_build(), SMALL_SHARDS),
        manifest_in(b.path(), &util::sample_build(), SMALL_SHARDS),
    );
    build_with(&ma, 2, None).unwrap();
    let w0 = build_with(&mb, 1, Some((0, 3))).unwrap();
    assert!(!w0.finalized);
    // Finalizing before every worker is done names what is missing.
    let m = Manifest::load(&mb).unwrap();
    let p = plan::plan(&m, 2, || {}).unwrap();
    let e = phases::finalize(&p, &Pack::embedded().unwrap(), 2, &())
        .unwrap_err()
        .to_string();
    assert!(e.contains("not finished"), "{e}");
    // Missing shards are named with the worker that owns them (ordinal mod 3): shard 4 is
    // worker 1's, and worker 0 has finished its share.
    assert!(p.shards.len() > 3, "want a shard past the worker count");
    assert!(
        e.contains("shard 4 (worker 1 of 3)") && !e.contains("worker 0 of 3"),
        "{e}"
    );
    assert!(e.contains("(rerun the build, or workers 1, 2 of 3)"), "{e}");
    // Without the workers' run reports the count is unknown: plan ordinals, and the rule.
    let reports = b.path().join("out/reports");
    let aside = b.path().join("reports-aside");
    std::fs::rename(&reports, &aside).unwrap();
    let e = phases::finalize(&p, &Pack::embedded().unwrap(), 2, &())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("shard 4 (plan shard 4)") && e.contains("K mod N"),
        "{e}"
    );
    std::fs::rename(&aside, &reports).unwrap();
    build_with(&mb, 1, Some((2, 3))).unwrap();
    build_with(&mb, 1, Some((1, 3))).unwrap();
    phases::finalize(&p, &Pack::embedded().unwrap(), 2, &()).unwrap();
    assert_same_tree(&a.path().join("out"), &b.path().join("out"));
}

#[test]
fn killed_builds_resume_to_the_same_bytes() {
    let reference = small_shards_reference();
    for kill_after in [0u64, 1, 3, 5] {
        let (tmp, m) = small_shards_sample();
        let killed = util::bin()
            .args(["build", "--manifest", m.to_str().unwrap(), "-q"])
            .env("OXS_TEST_ABORT_AFTER", kill_after.to_string())
            .output()
            .unwrap();
        assert!(
            !killed.status.success(),
            "the hook should have killed the build"
        );
        // Nothing half-written is visible as finished output.
        assert!(!tmp.path().join("out/dataset.json").exists());
        let (code, out, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
        assert_eq!(code, 0, "{err}");
        assert!(out.contains("dataset.json written"), "{out}");
        assert_same_tree(&reference.path().join("out"), &tmp.path().join("out"));
        // The killed run had cached its plan before any work: the resume read no record to plan.
        let at = tmp
            .path()
            .join("out")
            .join(openx_sound::report::run_figures_path(0));
        let run: serde_json::Value = serde_json::from_slice(&std::fs::read(at).unwrap()).unwrap();
        assert_eq!(run["plan_from_cache"], true, "kill after {kill_after}");
    }
}

#[test]
fn a_damaged_finished_shard_is_rebuilt_on_rerun_and_refused_by_finalize() {
    let reference = small_shards_reference();
    let (tmp, m) = small_shards_sample();
    let out = tmp.path().join("out");
    let args = [
        "build",
        "--manifest",
        m.to_str().unwrap(),
        "-q",
        "--jobs",
        "2",
    ];
    assert_eq!(util::run(&args).0, 0);
    let shards = std::fs::read_dir(out.join("data/oxs_tabletop"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("steps-")
        })
        .count();
    assert!(shards > 2, "several shards to check side by side");
    // One flipped byte, same size: only its sha256 can tell.
    let f = out.join("data/oxs_tabletop/episodes-00001.parquet");
    let mut b = std::fs::read(&f).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 1;
    std::fs::write(&f, &b).unwrap();
    let (code, _, err) = util::run(&[
        "build",
        "--manifest",
        m.to_str().unwrap(),
        "-q",
        "--finalize",
        "--jobs",
        "2",
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains("1 of") && err.contains("shard 1 "),
        "finalize names the damaged shard: {err}"
    );
    let (code, stdout, err) = util::run(&args);
    assert_eq!(code, 0, "{err}");
    assert!(
        stdout.contains(&format!("1 shard built, {} kept", shards - 1)),
        "{stdout}"
    );
    assert_same_tree(&reference.path().join("out"), &out);
}

#[test]
fn real_sigkill_mid_build_then_resume() {
    let reference = small_shards_reference();
    let (tmp, m) = small_shards_sample();
    let mut child = util::bin()
        .args(["build", "--manifest", m.to_str().unwrap(), "-q"])
        .spawn()
        .unwrap();
    // Kill as soon as the first shard is finished (or the build ends first).
    let start = std::time::Instant::now();
    while start.elapsed().as_secs() < 60
        && !tmp
            .path()
            .join("out/data/oxs_tabletop/shard-00000.json")
            .exists()
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let finished_before_kill = tmp.path().join("out/dataset.json").exists();
    let (code, out, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    // "N shards built, K kept": the shard finished before the kill must be kept, not redone.
    let kept: usize = out
        .split(" kept")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|k| k.parse().ok())
        .unwrap_or_else(|| panic!("{out}"));
    if !finished_before_kill {
        assert!(kept >= 1, "the finished shard was redone: {out}");
    }
    assert_same_tree(&reference.path().join("out"), &tmp.path().join("out"));
}

#[test]
fn changed_manifest_is_refused_not_mixed() {
    let (_tmp, m) = small_shards_sample();
    build_with(&m, 1, None).unwrap();
    let text = std::fs::read_to_string(&m)
        .unwrap()
        .replace("seed: 3", "seed: 4");
    std::fs::write(&m, text).unwrap();
    let e = build_with(&m, 1, None).unwrap_err().to_string();
    assert!(
        e.contains("refusing to mix") && e.contains("the manifest's plan"),
        "{e}"
    );
    // Back to the built plan, but not to the same text: refused, and said so.
    let text = std::fs::read_to_string(&m)
        .unwrap()
        .replace("seed: 4", "seed: 3  # as built");
    std::fs::write(&m, text).unwrap();
    let e = build_with(&m, 1, None).unwrap_err().to_string();
    assert!(
        e.contains("the manifest's text changed (its plan did not)"),
        "{e}"
    );
}

#[test]
fn a_tree_from_an_older_generator_is_refused_not_resumed() {
    // Same plan, same pack, but code whose bytes differ (e.g. preprocessing changed).
    let (tmp, m) = small_shards_sample();
    build_with(&m, 1, None).unwrap();
    let build_json = tmp.path().join("out/build.json");
    let mut id: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&build_json).unwrap()).unwrap();
    assert!(id["generator"]
        .as_str()
        .unwrap()
        .starts_with("openx-sound "));
    // Resuming with the same code is fine.
    build_with(&m, 1, None).unwrap();
    id["generator"] = "openx-sound 0.0.9 r1".into();
    std::fs::write(&build_json, id.to_string()).unwrap();
    let e = build_with(&m, 1, None).unwrap_err().to_string();
    assert!(
        e.contains("refusing to mix") && e.contains("written by openx-sound 0.0.9 r1"),
        "{e}"
    );
    // Finalizing it is refused as well, for the same reason.
    let p = plan::plan(&Manifest::load(&m).unwrap(), 1, || {}).unwrap();
    let e = phases::finalize(&p, &Pack::embedded().unwrap(), 1, &())
        .unwrap_err()
        .to_string();
    assert!(e.contains("written by openx-sound 0.0.9 r1"), "{e}");
    // A tree from before the generator was recorded is refused too.
    id.as_object_mut().unwrap().remove("generator");
    std::fs::write(&build_json, id.to_string()).unwrap();
    let e = build_with(&m, 1, None).unwrap_err().to_string();
    assert!(e.contains("an earlier openx-sound"), "{e}");
    // A hand-edited build.json with a short hash is a refusal, not a panic.
    id["plan_hash"] = "abc".into();
    std::fs::write(&build_json, id.to_string()).unwrap();
    let e = build_with(&m, 1, None).unwrap_err().to_string();
    assert!(e.contains("plan abc in the tree"), "{e}");
}

/// report.json and report.html of a build with one skipped episode hold what the issue asks:
/// episodes in/out, the skip and its reason, audio statistics, stage times, throughput, peak
/// memory and the exact inputs; the page is self-contained, with its plots inline.
fn check_report(out: &Path, d: &openx_sound::sink::dataset::DatasetManifest) {
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let ds = &r["dataset"]["datasets"][0];
    assert_eq!(
        (ds["planned"].as_u64(), ds["written"].as_u64()),
        (Some(6), Some(5))
    );
    // dataset.json less its per-episode index, which the report does not repeat.
    let mut summary = serde_json::to_value(d).unwrap();
    summary.as_object_mut().unwrap().remove("episodes");
    assert_eq!(r["dataset"], summary);
    assert_eq!(ds["skipped"].as_u64(), Some(1));
    assert!(r["dataset"]["skipped"][0]["reason"]
        .as_str()
        .unwrap()
        .contains("data CRC"));
    // The duration summary is of the five written episodes, in seconds of audio.
    let secs: Vec<f64> = d
        .episodes
        .iter()
        .map(|e| e.num_samples as f64 / 16000.0)
        .collect();
    assert_eq!(r["duration_s"]["count"].as_u64(), Some(5));
    let max = secs.iter().copied().fold(0.0, f64::max);
    assert!((r["duration_s"]["max"].as_f64().unwrap() - max).abs() < 1e-9);
    for k in ["rms_dbfs", "peak", "clip_fraction", "silent_fraction"] {
        assert_eq!(r[k]["count"].as_u64(), Some(5), "{k}");
    }
    let peak = r["peak"]["max"].as_f64().unwrap();
    assert!(peak > 0.0 && peak.is_finite());
    let run = &r["runs"][0];
    assert_eq!(run["episodes"].as_u64(), Some(5));
    for k in [
        "wall_s",
        "read_decode_s",
        "frame_prep_s",
        "model_s",
        "write_s",
        "user_s",
        "sys_s",
        "peak_rss_mb",
    ] {
        assert!(run[k].as_f64().unwrap() > 0.0, "{k}: {}", run[k]);
    }
    assert_eq!(run["runtime_sha256"].as_str().unwrap().len(), 64);
    // Every written episode was sync-checked. The reference pack knocks at every motion stop
    // and the check listens for impacts: nothing is flagged, and an episode whose knocks
    // match its impacts at two lags is inconclusive, not a verdict.
    let s = &r["sync_check"];
    assert_eq!(s["checked"].as_u64(), Some(5), "{s}");
    let n = |k: &str| s[k].as_u64().unwrap();
    assert_eq!(n("in_sync") + n("out_of_sync") + n("inconclusive"), 5);
    assert!(n("in_sync") >= 1 && n("out_of_sync") == 0, "{s}");
    assert!(s["flagged"].as_array().unwrap().is_empty());
    assert_eq!(s["resolutions"][0]["resolution_ms"].as_f64(), Some(100.0));
    assert!(run["sync_check_s"].as_f64().unwrap() > 0.0);
    // The episodes table carries each verdict; they add up to the report's counts.
    let mut verdicts = Vec::new();
    for sh in &d.shards {
        let (_, episodes) = openx_sound::sink::parquet::shard_paths(&sh.dataset, sh.index);
        let f = std::fs::File::open(out.join(episodes)).unwrap();
        let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
            .unwrap()
            .build()
            .unwrap();
        for b in reader {
            let b = b.unwrap();
            let col = b.column_by_name("sync_verdict").unwrap();
            let col = col
                .as_any()
                .downcast_ref::<arrow_array::StringArray>()
                .unwrap();
            verdicts.extend(col.iter().map(|v| v.unwrap().to_string()));
        }
    }
    assert_eq!(verdicts.len(), 5);
    assert_eq!(
        verdicts.iter().filter(|v| *v == "in_sync").count() as u64,
        n("in_sync")
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for needle in [
        d.build.plan_hash.as_str(),
        d.build.manifest_sha256.as_str(),
        d.build.pack_sha256.as_str(),
        d.build.generator.as_str(),
        "data CRC",
        "aria-label=\"Episode duration\"",
        "aria-label=\"Estimated offset",
        "aria-label=\"CPU time per stage",
    ] {
        assert!(html.contains(needle), "report.html lacks {needle:?}");
    }
    assert!(html.matches("<svg").count() >= 3, "plots are inline SVG");
    // Self-contained: nothing fetched from elsewhere.
    for external in ["src=\"http", "href=\"http", "<script src", "<link"] {
        assert!(!html.contains(external), "report.html loads {external}");
    }
}

#[test]
fn corrupt_episode_is_skipped_and_reported_the_rest_lands() {
    let (_src_tmp, sample) = util::copy_build(&util::sample_build());
    let shard = sample.join("oxs_tabletop-train.tfrecord-00000-of-00002");
    let tmp = tempfile::tempdir().unwrap();
    let m = manifest_in(tmp.path(), &sample, "");
    // Plan first (the record is good), then corrupt it: the build must skip it, not abort.
    let manifest = Manifest::load(&m).unwrap();
    let p = plan::plan(&manifest, 1, || {}).unwrap();
    let unit = p
        .units
        .iter()
        .find(|u| u.split == "train" && u.shard_index == 0 && u.record_index == 1)
        .unwrap()
        .clone();
    let mut bytes = std::fs::read(&shard).unwrap();
    bytes[(unit.offset + 12 + 500) as usize] ^= 0x55;
    std::fs::write(&shard, bytes).unwrap();
    let outcome = build_plan(&p, 2, None).unwrap();
    assert_eq!(outcome.episodes_written, 5);
    assert_eq!(outcome.skipped.len(), 1);
    assert!(
        outcome.skipped[0].reason.contains("data CRC"),
        "{}",
        outcome.skipped[0].reason
    );
    let d = openx_sound::sink::dataset::DatasetManifest::read(&tmp.path().join("out")).unwrap();
    assert_eq!(d.skipped[0].episode_index, unit.episode_index);
    assert_eq!(d.episodes.len(), 5);
    assert!(openx_sound::sink::validate::validate(&tmp.path().join("out")).is_empty());
    check_report(&tmp.path().join("out"), &d);
    // A rerun plans afresh (the source changed), the bad record is now unreadable at
    // planning, so the plan differs and the tree is refused as another build.
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(
        code, 2,
        "a rerun plans differently (the bad record is gone) and is refused as a different build"
    );
    assert!(
        err.contains("the source records the manifest selects changed since this tree was planned"),
        "the refusal says the sources changed, not the manifest: {err}"
    );
}

/// A record already corrupt when the build plans never becomes a unit: it has no episode
/// index, and no receipt lists it. It must still be reported wherever a skipped episode is
/// (stderr, the summary line, exit status 1, dataset.json, the report), once per build:
/// by the one process, or by finalize after the workers (which exit 0 for their shares).
#[test]
fn a_record_unreadable_at_planning_is_reported_and_exits_1_in_one_process_and_on_finalize() {
    let (_src, sample, shard) = util::sample_with_a_corrupt_first_record();
    let (one, split) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (m1, m2) = (
        manifest_in(one.path(), &sample, SMALL_SHARDS),
        manifest_in(split.path(), &sample, SMALL_SHARDS),
    );
    let said = |err: &str| {
        err.matches("skipped while planning: train record 0 of shard oxs_tabletop-train.tfrecord-00000-of-00002 (byte offset 0): data CRC mismatch")
            .count()
    };

    // A dry run lists it with the plan and exits 1, as `plan` does.
    let (code, stdout, _) = util::run(&[
        "build",
        "--manifest",
        m1.to_str().unwrap(),
        "-q",
        "--dry-run",
    ]);
    assert_eq!(code, 1, "{stdout}");
    assert!(
        stdout.contains(
            "skipped: train record 0 of shard oxs_tabletop-train.tfrecord-00000-of-00002"
        ),
        "{stdout}"
    );
    assert!(!one.path().join("out").exists(), "a dry run writes nothing");
    let (code, stdout, err) = util::run(&["build", "--manifest", m1.to_str().unwrap(), "-q"]);
    assert_eq!(code, 1, "{stdout}{err}");
    assert_eq!(said(&err), 1, "{err}");
    assert!(
        stdout.contains("5 episodes written, 0 skipped, 1 unreadable while planning"),
        "{stdout}"
    );
    let out = one.path().join("out");
    let d = openx_sound::sink::dataset::DatasetManifest::read(&out).unwrap();
    assert_eq!(d.episodes.len(), 5);
    assert!(d.skipped.is_empty(), "no episode index to list it under");
    let [unreadable] = d.datasets[0].unreadable.as_slice() else {
        panic!("{:?}", d.datasets[0].unreadable)
    };
    assert!(
        unreadable.contains("data CRC mismatch")
            && unreadable.contains(&format!(
                "file: {}",
                shard.file_name().unwrap().to_string_lossy()
            ))
            && !unreadable.contains(&shard.display().to_string()),
        "named within its dataset, not by a local path: {unreadable}"
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("Unreadable while planning") && html.contains("data CRC mismatch"));
    assert_eq!(
        openx_sound::sink::validate::validate(&out),
        Vec::<String>::new()
    );
    // A rerun keeps every shard and says it again: the dataset still lacks that episode.
    let (code, _, err) = util::run(&["build", "--manifest", m1.to_str().unwrap(), "-q"]);
    assert_eq!((code, said(&err)), (1, 1), "{err}");

    // Plan, two workers, finalize: the plan step says it (and exits 0, so a cluster's next
    // job runs), the workers leave it to finalize, finalize says it and exits 1.
    let run2 = |extra: &[&str]| {
        util::run(&[&["build", "--manifest", m2.to_str().unwrap(), "-q"], extra].concat())
    };
    let (code, _, err) = run2(&["--plan-only"]);
    assert_eq!((code, said(&err)), (0, 1), "{err}");
    for w in ["0", "1"] {
        let (code, _, err) = run2(&["--worker", w, "--workers", "2"]);
        assert_eq!((code, said(&err)), (0, 0), "worker {w}: {err}");
    }
    let (code, stdout, err) = run2(&["--finalize"]);
    assert_eq!((code, said(&err)), (1, 1), "{stdout}{err}");
    assert!(stdout.contains("1 unreadable while planning"), "{stdout}");
    assert_eq!(
        std::fs::read(out.join("dataset.json")).unwrap(),
        std::fs::read(split.path().join("out/dataset.json")).unwrap()
    );
}

#[test]
fn finalize_names_the_first_missing_shards_not_all_of_them() {
    // 50 real Bridge V2 episodes, one a shard, planned and claimed but never built.
    let tmp = tempfile::tempdir().unwrap();
    let bridge = util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0");
    let p = tmp.path().join("subset.yaml");
    std::fs::write(
        &p,
        format!(
            "version: 1\noutput: out\npipeline:\n  shard_episodes: 1\ndatasets:\n  - path: {}\n    splits: [train, val]\n",
            bridge.display()
        ),
    )
    .unwrap();
    let m = p.to_str().unwrap();
    assert_eq!(
        util::run(&["build", "--manifest", m, "-q", "--plan-only"]).0,
        0
    );
    let (code, _, err) = util::run(&["build", "--manifest", m, "-q", "--finalize"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("50 of 50 shards are not finished"), "{err}");
    assert_eq!(err.matches("(plan shard ").count(), 20, "{err}");
    assert!(err.contains("plan shard 19), and 30 more"), "{err}");
}

#[test]
fn unwritable_output_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("file"), b"x").unwrap();
    let p = util::one_dataset_manifest(tmp.path(), "file/out", &util::sample_build(), "");
    let (code, _, err) = util::run(&["build", "--manifest", p.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("cannot create the output directory") && err.contains("file/out"),
        "{err}"
    );
}

#[test]
fn validate_catches_flipped_byte_missing_shard_and_wrong_row_count() {
    let (tmp, m) = small_shards_sample();
    build_with(&m, 2, None).unwrap();
    let out = tmp.path().join("out");
    let (code, stdout, _) = util::run(&["validate", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{stdout}");
    let copy = |name: &str| {
        let d = tmp.path().join(name);
        std::process::Command::new("cp")
            .args(["-r", out.to_str().unwrap(), d.to_str().unwrap()])
            .status()
            .unwrap();
        d
    };
    let flipped = copy("flipped");
    let f = flipped.join("data/oxs_tabletop/episodes-00001.parquet");
    let mut b = std::fs::read(&f).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 1;
    std::fs::write(&f, b).unwrap();
    let problems = openx_sound::sink::validate::validate(&flipped);
    assert!(
        problems
            .iter()
            .any(|p| p.contains("episodes-00001.parquet") && p.contains("sha256")),
        "{problems:?}"
    );
    let missing = copy("missing");
    std::fs::remove_file(missing.join("data/oxs_tabletop/steps-00000.parquet")).unwrap();
    let problems = openx_sound::sink::validate::validate(&missing);
    assert!(
        problems
            .iter()
            .any(|p| p.contains("steps-00000.parquet") && p.contains("missing")),
        "{problems:?}"
    );
    // A copy whose dataset.json `edit` changes; returns it and what validate finds.
    let edited = |name: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let d = copy(name);
        let path = d.join("dataset.json");
        let mut j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        edit(&mut j);
        std::fs::write(&path, serde_json::to_vec(&j).unwrap()).unwrap();
        (d.clone(), openx_sound::sink::validate::validate(&d))
    };
    let (rows, problems) = edited("rows", &|j| {
        j["shards"][0]["steps"]["rows"] =
            serde_json::json!(j["shards"][0]["steps"]["rows"].as_u64().unwrap() + 1);
    });
    assert!(
        problems
            .iter()
            .any(|p| p.contains("rows") && p.contains("steps-00000")),
        "{problems:?}"
    );
    let (code, stdout, _) = util::run(&["validate", rows.to_str().unwrap()]);
    assert_eq!(code, 2, "{stdout}");
    // An absurd step count in dataset.json is reported, not used to size the per-step checks.
    let (_, problems) = edited("steps", &|j| {
        j["episodes"][0]["num_steps"] = serde_json::json!(1u64 << 50);
    });
    assert!(
        problems
            .iter()
            .any(|p| p.contains("episode 0") && p.contains("1125899906842624")),
        "{problems:?}"
    );
}

#[test]
fn promised_arrow_schema_matches_the_snapshot_and_the_files() {
    use openx_sound::sink::parquet::{schema_json, TableSchemas};
    use openx_sound::source::tfds::Build;
    let build = Build::open(&util::sample_build()).unwrap();
    let s = TableSchemas::new(
        &build.schema,
        "oxs_tabletop",
        "1.0.0",
        openx_sound::time::Rate::hz(10),
    )
    .unwrap();
    let now =
        serde_json::json!({"steps": schema_json(&s.steps), "episodes": schema_json(&s.episodes)});
    let snap_path = util::repo().join("schemas/arrow/oxs_tabletop.json");
    if std::env::var_os("OXS_UPDATE_SNAPSHOTS").is_some() {
        std::fs::write(
            &snap_path,
            serde_json::to_string_pretty(&now).unwrap() + "\n",
        )
        .unwrap();
    }
    let snap: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&snap_path).unwrap()).unwrap();
    assert_eq!(
        now, snap,
        "the promised schema changed: review, then OXS_UPDATE_SNAPSHOTS=1 cargo test"
    );
    // The files the writer produced carry exactly this schema.
    let tmp = tempfile::tempdir().unwrap();
    let m = manifest_in(tmp.path(), &util::sample_build(), "");
    build_with(&m, 1, None).unwrap();
    let f =
        std::fs::File::open(tmp.path().join("out/data/oxs_tabletop/steps-00000.parquet")).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap();
    assert_eq!(schema_json(b.schema()), now["steps"]);
}

/// A manifest over the four real fixture builds (61 episodes), output `out` in `dir`;
/// `ds_a_extra` adds lines to the ds_a entry.
fn all_fixtures_manifest(dir: &Path, ds_a_extra: &str) -> PathBuf {
    let f = util::fixtures();
    let p = dir.join("subset.yaml");
    std::fs::write(
        &p,
        format!(
            "version: 1\noutput: out\ndatasets:\n  - path: {}\n    splits: [train, val]\n  - path: {}\n    control_hz: 3\n  - path: {}\n  - path: {}\n    control_hz: 10\n{ds_a_extra}",
            f.join("octo_bridge_debug/bridge_dataset/1.0.0").display(),
            f.join("ds_b/1.0.0").display(),
            f.join("tfds_bridge_dummy/bridge/1.0.0").display(),
            f.join("ds_a/1.0.0").display()
        ),
    )
    .unwrap();
    p
}

#[test]
fn builds_and_validates_every_real_fixture() {
    let tmp = tempfile::tempdir().unwrap();
    let p = all_fixtures_manifest(tmp.path(), "    camera: observation/wrist_image\n");
    let outcome = build_with(&p, 2, None).unwrap();
    assert_eq!(outcome.episodes_written, 61);
    assert!(outcome.skipped.is_empty(), "{:?}", outcome.skipped);
    let out = tmp.path().join("out");
    assert_eq!(
        openx_sound::sink::validate::validate(&out),
        Vec::<String>::new()
    );
    let d = openx_sound::sink::dataset::DatasetManifest::read(&out).unwrap();
    // dataset.json is written streaming, its episode index copied from the receipts: the
    // bytes are those of `DatasetManifest` itself, every episode in plan order.
    let written = std::fs::read_to_string(out.join("dataset.json")).unwrap();
    assert_eq!(serde_json::to_string_pretty(&d).unwrap() + "\n", written);
    assert_eq!(d.episodes.len(), 61);
    assert!(d
        .episodes
        .windows(2)
        .all(|w| w[0].episode_index < w[1].episode_index));
    let rates: Vec<(&str, &str, &str)> = d
        .datasets
        .iter()
        .map(|x| (x.name.as_str(), x.control_hz.as_str(), x.camera.as_str()))
        .collect();
    assert_eq!(
        rates,
        vec![
            ("bridge_dataset", "5", "observation/image_0"),
            ("ds_b", "3", "observation/image"),
            ("bridge", "5", "observation/image"),
            ("ds_a", "10", "observation/wrist_image")
        ]
    );
    // Real Bridge: every view and the 512-d embedding survive; ds_b keeps its f64-declared state and dict actions.
    let ds = openx_sound::loader::Dataset::open(&out).unwrap();
    let bridge = ds.episode(0).unwrap();
    assert_eq!(bridge.frames(3).len(), 4);
    assert_eq!(
        openx_sound::loader::step_floats(&bridge.steps, "language_embedding", 9)
            .unwrap()
            .len(),
        512
    );
    assert_eq!(bridge.audio.len(), 10 * 16000 / 5);
    let b = d.episodes.iter().find(|e| e.dataset == "ds_b").unwrap();
    let ep = ds.episode(b.episode_index).unwrap();
    assert_eq!(
        openx_sound::loader::step_floats(&ep.steps, "observation.state", 0)
            .unwrap()
            .len(),
        7
    );
    assert_eq!(
        openx_sound::loader::step_floats(&ep.steps, "action.terminate_episode", 0)
            .unwrap()
            .len(),
        3
    );
    assert_eq!(ep.audio.len() as u64, b.num_steps * 16000 / 3);
    let q = openx_sound::loader::Query::paper(5, 2);
    let o = ep.observation(&q).unwrap();
    assert_eq!(
        (o.tbar, o.audio_window.len(), o.actions.len()),
        (3, 64_000, 32)
    );
    // ds_b has no `action` column: the chunk concatenates action.* (gripper 1 + rotation 3 + terminate 3 + world 3).
    assert_eq!(o.actions[0].len(), 10);
    // A step past the end is an error naming the range, not the last step.
    let past = openx_sound::loader::Query::paper(b.num_steps, 0);
    let e = ep.observation(&past).unwrap_err().to_string();
    let last = b.num_steps - 1;
    assert!(
        e.contains(&format!(
            "t_k = {} is not one of its steps 0..={last}",
            b.num_steps
        )),
        "{e}"
    );
    let e = ds.episode(1 << 40).err().unwrap().to_string();
    assert!(e.contains("valid episode indices"), "{e}");
    // The sync check per source dataset: the real Bridge episodes (2 s and 0.6 s) are too
    // short to judge; ds_b at 3 Hz is judged at 333 ms resolution; nothing is flagged.
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let s = &r["sync_check"];
    let per: Vec<(String, u64, u64, u64)> = s["per_dataset"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            let n = |k: &str| d[k].as_u64().unwrap();
            (
                d["dataset"].as_str().unwrap().to_string(),
                n("in_sync"),
                n("out_of_sync"),
                n("inconclusive"),
            )
        })
        .collect();
    assert_eq!(per.len(), 4, "{per:?}");
    for (name, ok, bad, unsure) in &per {
        assert_eq!(*bad, 0, "{name}: {per:?}");
        if name.starts_with("bridge") {
            assert_eq!(*ok, 0, "{name}: {per:?}");
        }
        let planned = d.datasets.iter().find(|x| &x.name == name).unwrap().written;
        assert_eq!(ok + bad + unsure, planned, "{name}");
    }
    let res: Vec<f64> = s["resolutions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["resolution_ms"].as_f64().unwrap())
        .collect();
    assert_eq!(res.len(), 3, "100, 200 and 333 ms: {res:?}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<th>inconclusive</th>"), "per-dataset table");
}

/// A small tmpfs, unmounted on drop.
struct SmallFs(PathBuf);

impl Drop for SmallFs {
    fn drop(&mut self) {
        std::process::Command::new("umount")
            .arg(&self.0)
            .status()
            .ok();
    }
}

#[test]
fn disk_full_is_a_clear_error_and_resumes_once_there_is_room() {
    let root = std::process::Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false);
    if !root {
        eprintln!("skipped: mounting a small tmpfs needs root (CI runs as root)");
        return;
    }
    let reference = small_shards_reference();
    let tmp = tempfile::tempdir().unwrap();
    let mnt = tmp.path().join("fs");
    std::fs::create_dir_all(&mnt).unwrap();
    let ok = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1500k", "tmpfs"])
        .arg(&mnt)
        .status()
        .unwrap();
    assert!(ok.success(), "mount failed");
    let _guard = SmallFs(mnt.clone());
    let m = manifest_in(&mnt, &util::sample_build(), SMALL_SHARDS);
    // A disk already full when planning writes its units: the error names the folder, and
    // the folders made for the plan are gone again.
    let filler = mnt.join("filler");
    {
        use std::io::Write as _;
        let mut f = std::fs::File::create(&filler).unwrap();
        while f.write_all(&[7u8; 4096]).is_ok() {}
        let _ = f.sync_all();
    }
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("cannot write the plan's temp file") && err.contains(".openx-sound"),
        "{err}"
    );
    assert!(!mnt.join("out").exists(), "nothing left behind");
    std::fs::remove_file(&filler).unwrap();
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("No space left") || err.contains("disk full"),
        "{err}"
    );
    // No partial file is left visible, and no dataset.json claims a finished build.
    let names: Vec<String> = tree(&mnt.join("out")).into_iter().map(|(n, _)| n).collect();
    assert!(names.iter().all(|n| !n.ends_with(".partial")), "{names:?}");
    assert!(!mnt.join("out/dataset.json").exists());
    // Every shard file that is visible is one a receipt vouches for.
    for n in names.iter().filter(|n| n.ends_with(".parquet")) {
        let receipt = n
            .replace("steps-", "shard-")
            .replace("episodes-", "shard-")
            .replace(".parquet", ".json");
        assert!(names.contains(&receipt), "{n} is visible without a receipt");
    }
    let grow = std::process::Command::new("mount")
        .args(["-o", "remount,size=64m"])
        .arg(&mnt)
        .status()
        .unwrap();
    assert!(grow.success());
    let (code, out, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("dataset.json written"), "{out}");
    assert_same_tree(&reference.path().join("out"), &mnt.join("out"));
}

#[test]
fn concurrent_worker_processes_share_one_output_tree() {
    // Regression: a starting worker once removed every *.partial file, including the
    // in-progress shards of workers already running, whose commits then failed.
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (ma, mb) = (
        manifest_in(a.path(), &util::sample_build(), SMALL_SHARDS),
        manifest_in(b.path(), &util::sample_build(), SMALL_SHARDS),
    );
    build_with(&ma, 1, None).unwrap();
    for _round in 0..3 {
        std::fs::remove_dir_all(b.path().join("out")).ok();
        let children: Vec<_> = (0..3)
            .map(|i| {
                util::bin()
                    .args([
                        "build",
                        "--manifest",
                        mb.to_str().unwrap(),
                        "-q",
                        "--worker",
                        &i.to_string(),
                        "--workers",
                        "3",
                    ])
                    .spawn()
                    .unwrap()
            })
            .collect();
        for mut c in children {
            assert!(c.wait().unwrap().success());
        }
        let (code, _, err) = util::run(&[
            "build",
            "--manifest",
            mb.to_str().unwrap(),
            "--finalize",
            "-q",
        ]);
        assert_eq!(code, 0, "{err}");
        assert_same_tree(&a.path().join("out"), &b.path().join("out"));
    }
}

#[test]
fn workers_started_after_plan_only_build_from_the_cached_plan_what_one_process_builds() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (ma, mb) = (
        manifest_in(a.path(), &util::sample_build(), SMALL_SHARDS),
        manifest_in(b.path(), &util::sample_build(), SMALL_SHARDS),
    );
    build_with(&ma, 2, None).unwrap();
    let mb = mb.to_str().unwrap();
    let (code, out, err) = util::run(&["build", "--manifest", mb, "--plan-only", "-q"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("saved to .openx-sound/plan.json"), "{out}");
    let cache = b.path().join("out/.openx-sound/plan.json");
    let saved = std::fs::read(&cache).unwrap();
    assert!(
        b.path().join("out/build.json").exists(),
        "the output is claimed"
    );
    assert!(!b.path().join("out/data").exists(), "and nothing is built");
    let (code, out, _) = util::run(&["build", "--manifest", mb, "--plan-only", "-q"]);
    assert_eq!(code, 0);
    assert!(out.contains("already in"), "{out}");
    for i in ["0", "1"] {
        let (code, _, err) = util::run(&[
            "build",
            "--manifest",
            mb,
            "-q",
            "--worker",
            i,
            "--workers",
            "2",
        ]);
        assert_eq!(code, 0, "{err}");
    }
    assert_eq!(
        std::fs::read(&cache).unwrap(),
        saved,
        "workers only read the cache"
    );
    for w in [0, 1] {
        let at = b
            .path()
            .join("out")
            .join(openx_sound::report::run_figures_path(w));
        let run: serde_json::Value = serde_json::from_slice(&std::fs::read(at).unwrap()).unwrap();
        assert_eq!(run["plan_from_cache"], true, "worker {w}");
        assert!(run["planning_s"].as_f64().unwrap() > 0.0);
    }
    let (code, _, err) = util::run(&["build", "--manifest", mb, "--finalize", "-q"]);
    assert_eq!(code, 0, "{err}");
    assert_same_tree(&a.path().join("out"), &b.path().join("out"));
    let page = std::fs::read_to_string(b.path().join("out/report.html")).unwrap();
    assert!(
        page.contains("(plan cache)"),
        "the runs table says where the plan came from"
    );
}

#[test]
fn plan_hash_is_the_sha256_of_the_sorted_json_of_the_plan() {
    // The hash is streamed unit by unit; it must stay the digest of the whole plan as one
    // canonical JSON value (what receipts and build.json of earlier builds carry).
    use sha2::{Digest, Sha256};
    let (_tmp, m) = small_shards_sample();
    let mut p = plan::plan(&Manifest::load(&m).unwrap(), 1, || {}).unwrap();
    assert!(p.shards.len() > 1, "several shards");
    let whole = |p: &plan::Plan| {
        // What planning observed rather than chose is not hashed (r10).
        let units: Vec<serde_json::Value> = p
            .units
            .iter()
            .map(|u| {
                let mut v = serde_json::to_value(u).unwrap();
                let m = v.as_object_mut().unwrap();
                assert!(m.remove("source_sha256").is_some());
                m.remove("damaged_frames");
                v
            })
            .collect();
        let v = serde_json::json!({
            "datasets": p.datasets.iter().map(|d| serde_json::json!({
                "name": d.name, "version": d.version, "control_hz": d.control_hz, "camera": d.camera,
            })).collect::<Vec<_>>(),
            "units": units,
            "shards": p.shards,
            "base_seed": p.base_seed,
        });
        hex::encode(Sha256::digest(v.to_string().as_bytes()))
    };
    assert_eq!(p.hash(), whole(&p));
    // And it still sees every field of every unit.
    let before = p.hash();
    p.units.last_mut().unwrap().seed ^= 1;
    assert_ne!(p.hash(), before);
    assert_eq!(p.hash(), whole(&p));
    // ... but not the record hash, which a skimming plan does not know.
    let before = p.hash();
    p.units.last_mut().unwrap().source_sha256.clear();
    assert_eq!(p.hash(), before);
}

#[test]
fn a_record_that_changed_since_planning_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let m = Manifest::load(&manifest_in(d.path(), &util::sample_build(), "")).unwrap();
    let p = plan::plan(&m, 1, || {}).unwrap();
    let build = openx_sound::source::tfds::Build::open(&p.datasets[0].dir).unwrap();
    let (a, b) = (&p.units[0], &p.units[1]);
    assert_eq!(
        (a.split.as_str(), a.shard_index),
        (b.split.as_str(), b.shard_index)
    );
    // As planned: read back, carrying the hash taken when planning.
    let ep = openx_sound::pipeline::units::read_unit(&build, a, false).unwrap();
    assert_eq!(ep.sha256_hex(), a.source_sha256);
    assert!(openx_sound::pipeline::units::read_unit(&build, a, true).is_ok());
    // The file now holds another record where `a` was: refused, naming the record.
    let mut moved = a.clone();
    (moved.offset, moved.record_index) = (b.offset, b.record_index);
    let e = openx_sound::pipeline::units::read_unit(&build, &moved, false).unwrap_err();
    assert!(
        e.contains("changed since planning (CRC32C or length"),
        "{e}"
    );
    // Same CRC and length but another step count (a stale plan) is refused too.
    let mut stale = a.clone();
    stale.num_steps += 1;
    let e = openx_sound::pipeline::units::read_unit(&build, &stale, false).unwrap_err();
    assert!(e.contains("(step count differs)"), "{e}");
    // A plan read back from disk (not hashed here) is held to the full hash: a record whose
    // CRC and length still match but whose planned sha256 does not is refused.
    let mut forged = a.clone();
    forged.source_sha256 = "00".repeat(32);
    assert!(openx_sound::pipeline::units::read_unit(&build, &forged, false).is_ok());
    let e = openx_sound::pipeline::units::read_unit(&build, &forged, true).unwrap_err();
    assert!(e.contains("(sha256 differs)"), "{e}");
}

fn plan_json(p: &plan::Plan) -> serde_json::Value {
    serde_json::to_value(p).unwrap()
}

#[test]
fn a_cached_plan_is_the_plan_and_any_change_to_the_inputs_misses_it() {
    use openx_sound::pipeline::cache;
    let (tmp, copy) = util::copy_build(&util::sample_build());
    let m = Manifest::load(&manifest_in(tmp.path(), &copy, SMALL_SHARDS)).unwrap();
    let key = cache::key(&m).unwrap();
    assert_eq!(
        cache::key(&m).unwrap(),
        key,
        "the key is a function of the inputs"
    );
    let (spilled, to_save) = cache::plan(&m, 2, || {}).unwrap();
    assert!(spilled.records_hashed);
    assert_eq!(to_save.as_deref(), Some(key.as_str()), "nothing cached yet");
    // A fresh plan's units wait in an unnamed temp file: nothing new is visible in the
    // output, and the plan is the one planned in memory.
    assert!(spilled.units.is_empty());
    let listed = |d: &std::path::Path| -> Vec<_> {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect()
    };
    assert!(listed(&m.output.join(".openx-sound")).is_empty());
    let fresh = plan::plan(&m, 1, || {}).unwrap();
    assert_eq!(spilled.hash(), fresh.hash());
    assert!(spilled.check().is_ok());
    assert_eq!(
        plan_json(&spilled.clone().into_loaded().unwrap()),
        plan_json(&fresh)
    );
    for s in &fresh.shards {
        assert_eq!(
            spilled.shard_totals(s.ordinal),
            fresh.shard_totals(s.ordinal)
        );
    }
    cache::save(&spilled, &key).unwrap();
    assert_eq!(listed(&m.output.join(".openx-sound")).len(), 2);
    let read = std::sync::atomic::AtomicUsize::new(0);
    let on_record = || {
        read.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    };
    let (cached, to_save) = cache::plan(&m, 2, on_record).unwrap();
    assert_eq!(read.into_inner(), 0, "a cached plan reads no record");
    assert_eq!(to_save, None);
    assert!(
        !cached.records_hashed,
        "so a build hashes each record again"
    );
    assert!(cached.units.is_empty(), "units stay in the cache's file");
    assert_eq!(cached.unit_count(), fresh.units.len());
    assert!(cached.check().is_ok());
    assert_eq!(cached.hash(), fresh.hash());
    assert_eq!(
        plan_json(&cached.clone().into_loaded().unwrap()),
        plan_json(&fresh)
    );

    // Damaged or edited cache files are misses, never errors or panics.
    let at = m.output.join(cache::CACHE_FILE);
    let good = std::fs::read(&at).unwrap();
    for bad in [&b"not json"[..], &good[..good.len() / 2], b"{}"] {
        std::fs::write(&at, bad).unwrap();
        assert!(cache::load(&m, &key).is_none());
        assert!(cache::plan(&m, 1, || {}).unwrap().0.records_hashed);
    }
    std::fs::write(&at, &good).unwrap();
    assert!(cache::load(&m, &key).is_some());
    // An edited unit: the units file no longer has the sha256 plan.json names, and with
    // that sha256 edited too, the plan hash no longer matches.
    let units_at = m.output.join(cache::UNITS_FILE);
    let units = std::fs::read_to_string(&units_at).unwrap();
    let mut first: serde_json::Value = serde_json::from_str(units.lines().next().unwrap()).unwrap();
    first["seed"] = 7.into();
    let edited_units = units.replacen(units.lines().next().unwrap(), &first.to_string(), 1);
    std::fs::write(&units_at, &edited_units).unwrap();
    assert!(cache::load(&m, &key).is_none(), "units file changed");
    let mut header: serde_json::Value = serde_json::from_slice(&good).unwrap();
    header["units_sha256"] = hex::encode(<sha2::Sha256 as sha2::Digest>::digest(
        edited_units.as_bytes(),
    ))
    .into();
    std::fs::write(&at, header.to_string()).unwrap();
    assert!(
        cache::load(&m, &key).is_none(),
        "plan hash no longer matches"
    );
    std::fs::write(&units_at, &units).unwrap();
    std::fs::write(&at, &good).unwrap();
    assert!(
        cache::load(&m, &key).is_some(),
        "both restored: a hit again"
    );
    // A loaded plan reads the units file it checked, even once that name is gone.
    let held = cache::load(&m, &key).unwrap();
    std::fs::remove_file(&units_at).unwrap();
    assert_eq!(held.units_in(0..2).unwrap(), fresh.units[0..2].to_vec());
    assert!(cache::load(&m, &key).is_none(), "no units file: a miss");
    std::fs::write(&units_at, &units).unwrap();
    // A consistent hash over an inconsistent plan (shard ranges past the units) is refused by
    // the plan's own check, before a build could index by it.
    assert!(fresh.check().is_ok());
    let mut broken = fresh.clone();
    broken.shards[0].units.end = broken.units.len() + 5;
    assert!(broken.check().is_err());
    assert!(fresh.shards.len() > 1, "want several shards");
    let mut twice = fresh.clone();
    twice.shards[1].index = 0;
    for u in &mut twice.units[twice.shards[1].units.clone()] {
        u.shard = 0;
    }
    assert!(
        twice.check().unwrap_err().contains("index 0"),
        "two shards, one file name"
    );
    cache::save(&broken, &key).unwrap();
    assert!(cache::load(&m, &key).is_none());
    // A temp file a killed save left behind is removed by the next save once it is old; a
    // young one may be another worker's save in progress and stays.
    let dir = at.parent().unwrap();
    let (old, young) = (
        dir.join(".plan.json.111-aa.partial"),
        dir.join(".plan.json.222-bb.partial"),
    );
    for p in [&old, &young] {
        std::fs::write(p, b"{").unwrap();
    }
    let hour_ago = std::time::SystemTime::now() - std::time::Duration::from_secs(3600);
    std::fs::File::options()
        .write(true)
        .open(&old)
        .unwrap()
        .set_modified(hour_ago)
        .unwrap();
    cache::save(&fresh, &key).unwrap();
    assert!(cache::load(&m, &key).is_some());
    assert!(!old.exists() && young.exists());

    // Another manifest is another key.
    let other = Manifest::load(&manifest_in(tmp.path(), &copy, "")).unwrap();
    let other_key = cache::key(&other).unwrap();
    assert_ne!(other_key, key);
    assert!(
        cache::load(&other, &other_key).is_none(),
        "the file holds the first one's plan"
    );
    // Rewriting a source file with the very same bytes and putting its mtime back still
    // misses: the ctime moved.
    std::thread::sleep(std::time::Duration::from_millis(20));
    let shard = std::fs::read_dir(&copy)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_string_lossy().contains(".tfrecord"))
        .unwrap();
    let mtime = std::fs::metadata(&shard).unwrap().modified().unwrap();
    std::fs::write(&shard, std::fs::read(&shard).unwrap()).unwrap();
    std::fs::File::options()
        .write(true)
        .open(&shard)
        .unwrap()
        .set_modified(mtime)
        .unwrap();
    let key2 = cache::key(&m).unwrap();
    assert_ne!(key2, key);
    let (replanned, to_save) = cache::plan(&m, 2, || {}).unwrap();
    assert!(replanned.records_hashed);
    assert_eq!(to_save, Some(key2));
    assert_eq!(
        plan_json(&replanned.into_loaded().unwrap()),
        plan_json(&fresh),
        "same bytes, same plan"
    );
}

#[test]
fn a_build_from_a_cached_plan_skips_a_record_whose_hash_is_not_the_planned_one() {
    use openx_sound::pipeline::cache;
    let tmp = tempfile::tempdir().unwrap();
    let m = Manifest::load(&manifest_in(tmp.path(), &util::sample_build(), "")).unwrap();
    let key = cache::key(&m).unwrap();
    let fresh = plan::plan(&m, 2, || {}).unwrap();
    // A plan in the cache whose sha256 for episode 1 is not that record's (as after a change
    // that kept the record's CRC32C and length).
    let mut forged = fresh.clone();
    forged.units[1].source_sha256 = "00".repeat(32);
    cache::save(&forged, &key).unwrap();
    let (p, _) = cache::plan(&m, 2, || {}).unwrap();
    assert!(p.units.is_empty(), "units stay in the cache's file");
    assert_eq!(
        p.units_in(1..2).unwrap()[0].source_sha256,
        "00".repeat(32),
        "read from the cache"
    );
    let outcome = build_plan(&p, 2, None).unwrap();
    assert_eq!(outcome.skipped.len(), 1, "{:?}", outcome.skipped);
    assert_eq!(outcome.skipped[0].episode_index, 1);
    assert!(
        outcome.skipped[0].reason.contains("(sha256 differs)"),
        "{}",
        outcome.skipped[0].reason
    );
    assert_eq!(outcome.episodes_written, p.unit_count() as u64 - 1);
}

#[test]
fn the_plan_is_the_same_whatever_the_jobs() {
    // Planning decodes records on a thread pool; on every real fixture (61 episodes, four
    // builds) the plan must not depend on how many threads did it. With 2 jobs the two-file
    // builds are read a file per thread and the one-file builds chunk-parallel; with 3 jobs
    // every build is chunk-parallel.
    let tmp = tempfile::tempdir().unwrap();
    let p = all_fixtures_manifest(tmp.path(), "");
    let m = Manifest::load(&p).unwrap();
    let plans: Vec<serde_json::Value> = [1usize, 2, 3]
        .iter()
        .map(|&jobs| serde_json::to_value(plan::plan(&m, jobs, || {}).unwrap()).unwrap())
        .collect();
    assert_eq!(plans[0]["units"].as_array().unwrap().len(), 61);
    assert_eq!(plans[0], plans[1]);
    assert_eq!(plans[0], plans[2]);
    // A build's fresh plan streams its units to a temp file as planning numbers them: the
    // same plan, whatever the jobs.
    use openx_sound::pipeline::cache;
    for jobs in [1usize, 2, 3] {
        let (spilled, to_save) = cache::plan(&m, jobs, || {}).unwrap();
        assert!(to_save.is_some() && spilled.units.is_empty());
        assert_eq!(
            serde_json::to_value(spilled.into_loaded().unwrap()).unwrap(),
            plans[0]
        );
    }
    // The plan cache keys and round-trips them too (real TFDS folders, Bridge among them).
    let key = cache::key(&m).expect("every fixture folder fingerprints");
    let fresh = plan::plan(&m, 2, || {}).unwrap();
    cache::save(&fresh, &key).unwrap();
    let cached = cache::load(&m, &key).expect("a hit");
    assert_eq!(
        serde_json::to_value(cached.into_loaded().unwrap()).unwrap(),
        plans[0]
    );
}

/// Records what a build reports through its progress callbacks.
#[derive(Default)]
struct Recorder {
    begun: std::sync::Mutex<Vec<(phases::Work, phases::Work)>>,
    done: std::sync::Mutex<phases::Work>,
}

impl phases::Progress for Recorder {
    fn begin(&self, share: phases::Work, kept: phases::Work) {
        self.begun.lock().unwrap().push((share, kept));
    }
    fn done(&self, w: phases::Work) {
        let mut d = self.done.lock().unwrap();
        d.episodes += w.episodes;
        d.steps += w.steps;
        d.samples += w.samples;
    }
}

#[test]
fn progress_counts_this_workers_share_and_starts_resumed_builds_at_what_was_kept() {
    let (_tmp, m) = small_shards_sample();
    let p = plan::plan(&Manifest::load(&m).unwrap(), 2, || {}).unwrap();
    assert!(p.shards.len() > 2, "want several shards");
    let run = |worker| {
        let rec = Recorder::default();
        let opts = BuildOptions {
            jobs: 2,
            worker,
            provider: Provider::Cpu,
            devices: Vec::new(),
            planning: (0.0, false),
        };
        phases::build(&p, Pack::embedded().unwrap(), &opts, &rec).unwrap();
        let begun = rec.begun.into_inner().unwrap();
        assert_eq!(begun.len(), 1, "begin is called once");
        (begun[0], rec.done.into_inner().unwrap())
    };
    let units_of = |pick: &dyn Fn(usize) -> bool| {
        phases::Work::of_units(
            p.shards
                .iter()
                .filter(|s| pick(s.ordinal))
                .flat_map(|s| &p.units[s.units.clone()]),
        )
    };
    let none = phases::Work::default();
    // Worker 0 of 2: its own shards only, all of them to do.
    let share0 = units_of(&|o| o % 2 == 0);
    assert!(share0.episodes > 0 && share0.episodes < p.units.len() as u64);
    assert_eq!(run(Some((0, 2))), ((share0, none), share0));
    // Run again: everything is kept, nothing is done.
    assert_eq!(run(Some((0, 2))), ((share0, share0), none));
    // One process over the whole plan resumes from worker 0's shards.
    let all = units_of(&|_| true);
    let rest = units_of(&|o| o % 2 == 1);
    assert_eq!(all.episodes, p.units.len() as u64);
    assert_eq!(all.steps, p.units.iter().map(|u| u.num_steps).sum::<u64>());
    assert_eq!(run(None), ((all, share0), rest));
}

#[test]
fn without_a_terminal_progress_is_plain_log_lines_with_counts_and_rates() {
    let (tmp, m) = small_shards_sample();
    let build = || util::run(&["build", "--manifest", m.to_str().unwrap()]);
    let (code, _, err) = build();
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains('\x1b'), "terminal codes in a log: {err:?}");
    assert!(
        !err.contains("check:"),
        "a fresh build has nothing to check: {err}"
    );
    let p = plan::plan(&Manifest::load(&m).unwrap(), 1, || {}).unwrap();
    let steps: u64 = p.units.iter().map(|u| u.num_steps).sum();
    let secs = p.units.iter().map(|u| u.num_samples).sum::<u64>() as f64 / 16000.0;
    let last = err
        .lines()
        .rfind(|l| l.starts_with("build: "))
        .unwrap_or_else(|| panic!("no progress line in {err}"));
    for part in [
        "build: 6/6 episodes (".to_string(),
        format!(" {steps}/{steps} steps ("),
        format!(" {secs:.0}/{secs:.0} s of audio ("),
        "/s), eta ".to_string(),
    ] {
        assert!(last.contains(&part), "{part:?} not in {last:?}");
    }
    // A resumed build says how much it kept.
    let receipt = tmp.path().join("out/data/oxs_tabletop/shard-00000.json");
    std::fs::remove_file(receipt).unwrap();
    let (code, _, err) = build();
    assert_eq!(code, 0, "{err}");
    let first_shard = p.units.iter().filter(|u| u.shard == 0).count() as u64;
    assert!(
        err.contains(&format!(
            "build: resuming, {} of 6 episodes are in finished shards",
            6 - first_shard
        )),
        "{err}"
    );
    // Before that, it says it is checking the shards that have receipts, and --finalize
    // says so for every shard.
    let n = p.shards.len();
    let checking = |k: usize| format!("check: {k} shards against their receipts");
    assert!(err.contains(&checking(n - 1)), "{err}");
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "--finalize"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains(&checking(n)), "{err}");
}

/// `pipeline.pack` = the NaN test pack, over real Bridge V2 episodes (5 Hz: the pack's
/// output is NaN) and then ds_b (3 Hz: finite); or over ds_b alone.
fn nan_pack_manifest(dir: &Path, with_bridge: bool) -> PathBuf {
    let f = util::fixtures();
    let bridge = format!(
        "  - path: {}\n    splits: [train, val]\n",
        f.join("octo_bridge_debug/bridge_dataset/1.0.0").display()
    );
    let p = dir.join("subset.yaml");
    std::fs::write(
        &p,
        format!(
            "version: 1\noutput: out\npipeline:\n  pack: {}\ndatasets:\n{}  - path: {}\n    control_hz: 3\n",
            util::repo().join("tests/data/packs/nan-above-4hz").display(),
            if with_bridge { bridge.as_str() } else { "" },
            f.join("ds_b/1.0.0").display()
        ),
    )
    .unwrap();
    p
}

#[test]
fn model_output_that_is_not_finite_skips_the_episode_and_the_rest_lands() {
    let tmp = tempfile::tempdir().unwrap();
    let m = nan_pack_manifest(tmp.path(), true);
    let out = tmp.path().join("out");
    let p = plan::plan(&Manifest::load(&m).unwrap(), 1, || {}).unwrap();
    let bridge = p.units.iter().filter(|u| u.dataset == 0).count();
    let ds_b = p.units.len() - bridge;
    assert_eq!((bridge, ds_b), (50, 4));
    let (code, stdout, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(
        code, 1,
        "exit status 1: episodes were skipped\n{stdout}{err}"
    );
    assert!(
        err.contains("skipped episode 49")
            && err.contains("model output of window 0 is not finite at its sample 0"),
        "{err}"
    );
    let d = openx_sound::sink::dataset::DatasetManifest::read(&out).unwrap();
    assert_eq!(d.skipped.len(), 50);
    assert!(d
        .skipped
        .iter()
        .all(|s| s.dataset == "bridge_dataset" && s.reason.contains("not finite")));
    assert_eq!(d.episodes.len(), 4);
    assert!(d.episodes.iter().all(|e| e.dataset == "ds_b"));
    assert_eq!(
        openx_sound::sink::validate::validate(&out),
        Vec::<String>::new()
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let per: Vec<(Option<&str>, Option<u64>, Option<u64>)> = report["dataset"]["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| {
            (
                x["name"].as_str(),
                x["written"].as_u64(),
                x["skipped"].as_u64(),
            )
        })
        .collect();
    assert_eq!(
        per,
        vec![
            (Some("bridge_dataset"), Some(0), Some(50)),
            (Some("ds_b"), Some(4), Some(0))
        ]
    );
    // ds_b's episodes are the audio ds_b gets built alone (a NaN partner within one batch is
    // tests/synth.rs's case: batches never span shards, so never datasets).
    let alone = tempfile::tempdir().unwrap();
    let (code, _, err) = util::run(&[
        "build",
        "--manifest",
        nan_pack_manifest(alone.path(), false).to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(code, 0, "{err}");
    let (a, b) = (
        openx_sound::loader::Dataset::open(&out).unwrap(),
        openx_sound::loader::Dataset::open(&alone.path().join("out")).unwrap(),
    );
    for (x, y) in a.episodes().iter().zip(b.episodes()) {
        assert_eq!(x.identity, y.identity);
        let (ax, ay) = (
            a.episode(x.episode_index).unwrap().audio,
            b.episode(y.episode_index).unwrap().audio,
        );
        assert!(!ax.is_empty() && ax.iter().any(|v| *v != 0.0));
        assert!(
            ax == ay,
            "episode {} differs from the build of ds_b alone",
            x.identity
        );
    }
    // A rerun keeps both shards and is still not clean: the dataset still lacks 50 episodes.
    let before = tree(&out);
    let (code, stdout, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 1, "{stdout}{err}");
    assert!(
        stdout.contains("0 skipped (50 more skipped earlier)")
            && err.contains("50 episodes in the kept shards were skipped by an earlier run"),
        "{stdout}{err}"
    );
    assert!(tree(&out) == before, "the rerun changed the dataset");
}

/// Keeps the first `keep` steps of every `steps/*` feature of a serialized episode.
fn truncate_steps(data: &[u8], keep: usize) -> Vec<u8> {
    use openx_sound::source::example::{self, Kind};
    let mut f = example::parse(bytes::Bytes::copy_from_slice(data)).unwrap();
    let steps = match &f["steps/is_first"].kind {
        Some(Kind::Int64List(l)) => l.value.len(),
        _ => panic!("steps/is_first is not an int64 list"),
    };
    for (k, v) in f.iter_mut() {
        if !k.starts_with("steps/") {
            continue;
        }
        match &mut v.kind {
            Some(Kind::BytesList(l)) => {
                let per = l.value.len() / steps;
                l.value.truncate(per * keep)
            }
            Some(Kind::FloatList(l)) => {
                let per = l.value.len() / steps;
                l.value.truncate(per * keep)
            }
            Some(Kind::Int64List(l)) => {
                let per = l.value.len() / steps;
                l.value.truncate(per * keep)
            }
            None => {}
        }
    }
    example::serialize(f)
}

#[test]
fn an_episode_without_steps_is_skipped_and_a_one_step_episode_gets_its_exact_track() {
    use openx_sound::source::tfrecord::{self, Item, RecordReader};
    let (_src_tmp, sample) = util::copy_build(&util::sample_build());
    let shard = sample.join("oxs_tabletop-train.tfrecord-00000-of-00002");
    let mut records = Vec::new();
    let mut r = RecordReader::open(&shard).unwrap();
    while let Some(item) = r.next_item().unwrap() {
        let Item::Record(rec) = item else {
            panic!("the sample's records frame")
        };
        records.push(rec.data);
    }
    assert_eq!(records.len(), 3);
    records[1] = truncate_steps(&records[1], 0);
    records[2] = truncate_steps(&records[2], 1);
    let mut file = Vec::new();
    for rec in &records {
        tfrecord::write_record(&mut file, rec).unwrap();
    }
    std::fs::write(&shard, file).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let m = manifest_in(tmp.path(), &sample, "");
    let (code, stdout, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 1, "{stdout}{err}");
    let out = tmp.path().join("out");
    let d = openx_sound::sink::dataset::DatasetManifest::read(&out).unwrap();
    assert_eq!(d.skipped.len(), 1, "{:?}", d.skipped);
    assert_eq!(d.skipped[0].episode_index, 1);
    assert!(
        d.skipped[0].reason.contains("no steps"),
        "{}",
        d.skipped[0].reason
    );
    assert!(
        err.contains("skipped episode 1") && err.contains("no steps"),
        "{err}"
    );
    assert_eq!(d.episodes.len(), 5);
    assert_eq!(
        openx_sound::sink::validate::validate(&out),
        Vec::<String>::new()
    );
    // One step at 10 Hz is floor(1 * 16000 / 10) samples, the spec's exact length.
    let ds = openx_sound::loader::Dataset::open(&out).unwrap();
    let one = ds.episode(2).unwrap();
    assert_eq!((one.num_steps(), one.audio.len()), (1, 1600));
    assert_eq!(one.boundaries, vec![0, 1600]);
}

#[test]
fn a_tree_built_on_another_runtime_is_refused_not_resumed() {
    let (tmp, m) = small_shards_sample();
    build_with(&m, 1, None).unwrap();
    let build_json = tmp.path().join("out/build.json");
    let mut id: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&build_json).unwrap()).unwrap();
    // The identity names the library this process loaded, by its bytes.
    let lib = openx_sound::transform::runtime::find_library().unwrap();
    let sha = {
        use sha2::Digest;
        hex::encode(sha2::Sha256::digest(std::fs::read(&lib).unwrap()))
    };
    assert_eq!(
        (id["provider"].as_str(), id["runtime_sha256"].as_str()),
        (Some("cpu"), Some(sha.as_str()))
    );
    // Another ONNX Runtime build (or a GPU) computes other floats: resuming is refused.
    id["runtime_sha256"] = "ab".repeat(32).into();
    std::fs::write(&build_json, id.to_string()).unwrap();
    let e = build_with(&m, 1, None).unwrap_err().to_string();
    assert!(
        e.contains("refusing to mix")
            && e.contains("another execution provider or ONNX Runtime")
            && e.contains("runtime abababababab"),
        "{e}"
    );
    id["runtime_sha256"] = sha.clone().into();
    id["provider"] = "cuda".into();
    std::fs::write(&build_json, id.to_string()).unwrap();
    let e = build_with(&m, 1, None).unwrap_err().to_string();
    assert!(e.contains("provider \"cuda\""), "{e}");
    // Finalizing runs no model: it takes the runtime the tree was claimed with.
    let p = plan::plan(&Manifest::load(&m).unwrap(), 1, || {}).unwrap();
    let d = phases::finalize(&p, &Pack::embedded().unwrap(), 2, &()).unwrap();
    assert_eq!(d.build.provider, "cuda");
    // A plan job that named another provider than its workers: the workers are refused, and
    // told what must agree.
    let fresh = tempfile::tempdir().unwrap();
    let m = manifest_in(fresh.path(), &util::sample_build(), "");
    let m = m.to_str().unwrap();
    let (code, _, err) = util::run(&[
        "build",
        "--manifest",
        m,
        "--plan-only",
        "--provider",
        "cuda",
        "-q",
    ]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = util::run(&["build", "--manifest", m, "-q"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("provider \"cuda\"") && err.contains("must all use the same --provider"),
        "{err}"
    );
}

#[test]
fn shards_hold_at_most_shard_episodes_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let f = util::fixtures();
    let p = tmp.path().join("subset.yaml");
    let write = |extra: &str| {
        std::fs::write(
            &p,
            format!(
                "version: 1\noutput: out\npipeline:\n{extra}datasets:\n  - path: {}\n    splits: [train, val]\n",
                f.join("octo_bridge_debug/bridge_dataset/1.0.0").display()
            ),
        )
        .unwrap();
        Manifest::load(&p)
    };
    // Real Bridge V2 episodes are ~130 KB: 256 MB would hold all 50; the default caps at 128.
    let all = plan::plan(&write("  seed: 1\n").unwrap(), 1, || {}).unwrap();
    assert_eq!((all.shards.len(), all.shard_episodes), (1, 128));
    let capped = plan::plan(&write("  shard_episodes: 7\n").unwrap(), 1, || {}).unwrap();
    let sizes: Vec<usize> = capped.shards.iter().map(|s| s.units.len()).collect();
    assert_eq!(sizes, vec![7, 7, 7, 7, 7, 7, 7, 1]);
    assert!(capped.check().is_ok());
    let mut forged = capped.clone();
    forged.shard_episodes = 6;
    assert!(forged.check().unwrap_err().contains("more than 6"));
    // Zero is refused where it is written.
    let e = write("  shard_episodes: 0\n").unwrap_err().to_string();
    assert!(e.contains("subset.yaml:4:3"), "{e}");
    // A capped build writes and validates those shards.
    write("  shard_episodes: 20\n").unwrap();
    let outcome = build_with(&p, 2, None).unwrap();
    assert_eq!((outcome.shards_built, outcome.episodes_written), (3, 50));
    assert_eq!(
        openx_sound::sink::validate::validate(&tmp.path().join("out")),
        Vec::<String>::new()
    );
}

#[test]
fn a_build_whose_plan_fails_leaves_no_output_and_a_spilled_sample_is_the_planned_one() {
    use openx_sound::pipeline::cache;
    let tmp = tempfile::tempdir().unwrap();
    let with = |episodes: &str| {
        util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), episodes)
    };
    let m = with("    episodes:\n      ids: [\"no/such/episode\"]\n");
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no/such/episode"), "{err}");
    assert!(
        !tmp.path().join("out").exists(),
        "the folders made for the plan's temp file are gone"
    );
    // `sample` keeps its K best candidates while the others stream past: the same K, in
    // file order, as the plan made in memory, and the units around them numbered alike.
    let m = Manifest::load(&with("    episodes:\n      sample: {k: 3, seed: 11}\n")).unwrap();
    let (spilled, _) = cache::plan(&m, 2, || {}).unwrap();
    let fresh = plan::plan(&m, 1, || {}).unwrap();
    assert_eq!(fresh.units.len(), 3);
    let everything = plan::plan(&Manifest::load(&with("")).unwrap(), 1, || {}).unwrap();
    let position = |id: &str| everything.units.iter().position(|u| u.identity == id);
    let at: Vec<Option<usize>> = fresh.units.iter().map(|u| position(&u.identity)).collect();
    assert!(
        at.iter().all(Option::is_some) && at.windows(2).all(|w| w[0] < w[1]),
        "file order: {at:?}"
    );
    // The three are those with the smallest sha256(seed, split, 0, identity) of all six.
    let key = |u: &plan::WorkUnit| {
        use sha2::Digest as _;
        let mut h = sha2::Sha256::new();
        h.update(11u64.to_le_bytes());
        h.update(u.split.as_bytes());
        h.update([0]);
        h.update(u.identity.as_bytes());
        h.finalize().to_vec()
    };
    let mut keyed: Vec<(Vec<u8>, usize)> = everything
        .units
        .iter()
        .enumerate()
        .map(|(i, u)| (key(u), i))
        .collect();
    keyed.sort();
    let mut smallest: Vec<usize> = keyed.iter().take(3).map(|&(_, i)| i).collect();
    smallest.sort_unstable();
    assert_eq!(at, smallest.into_iter().map(Some).collect::<Vec<_>>());
    assert_eq!(
        plan_json(&spilled.into_loaded().unwrap()),
        plan_json(&fresh)
    );
}

#[test]
fn two_builds_of_one_plan_at_once_do_the_work_once() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (ma, mb) = (
        manifest_in(a.path(), &util::sample_build(), SMALL_SHARDS),
        manifest_in(b.path(), &util::sample_build(), SMALL_SHARDS),
    );
    build_with(&ma, 1, None).unwrap();
    let children: Vec<_> = (0..2)
        .map(|_| {
            util::bin()
                .args([
                    "build",
                    "--manifest",
                    mb.to_str().unwrap(),
                    "-q",
                    "--jobs",
                    "1",
                ])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let outputs: Vec<_> = children
        .into_iter()
        .map(|c| c.wait_with_output().unwrap())
        .collect();
    let mut built = 0;
    for o in &outputs {
        let (out, err) = (
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr),
        );
        assert!(o.status.success(), "{out}{err}");
        // "out: N shards built, M kept, ..."
        let n: usize = out
            .split(": ")
            .nth(1)
            .and_then(|s| s.split(' ').next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("{out}"));
        built += n;
    }
    let plan_shards = std::fs::read_dir(a.path().join("out/data/oxs_tabletop"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "json")
        })
        .count();
    assert!(plan_shards > 1);
    assert_eq!(
        built, plan_shards,
        "every shard built once, by one of the two"
    );
    let waited = outputs
        .iter()
        .filter(|o| String::from_utf8_lossy(&o.stderr).contains("waiting for it"))
        .count();
    assert_eq!(waited, 1, "the second build waited for the first");
    assert_same_tree(&a.path().join("out"), &b.path().join("out"));
}

#[test]
fn the_report_accounts_model_seconds_against_audio_seconds_kept() {
    // Bridge's 10-step episodes at 5 Hz are 2 s; the reference pack's window is 8 s, and
    // its graph takes any whole number of 0.2 s granules, so each episode runs on 2.2 s
    // (2 s and the 2 frames of context the pack declares past the end).
    let tmp = tempfile::tempdir().unwrap();
    let m = tmp.path().join("m.yaml");
    std::fs::write(
        &m,
        format!(
            "version: 1\noutput: out\ndatasets:\n  - path: {}\n    control_hz: 5\n    splits: [train, val]\n",
            util::fixtures()
                .join("octo_bridge_debug/bridge_dataset/1.0.0")
                .display()
        ),
    )
    .unwrap();
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    let out = tmp.path().join("out");
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("reports/run-worker-000.json")).unwrap())
            .unwrap();
    let w = &r["model_work"][0];
    assert_eq!(
        (
            w["dataset"].as_str(),
            w["episodes"].as_u64(),
            w["windows"].as_u64()
        ),
        (Some("bridge_dataset"), Some(50), Some(50))
    );
    assert_eq!(w["model_seconds"].as_f64(), Some(110.0));
    assert_eq!(w["audio_seconds"].as_f64(), Some(100.0));
    assert!(r["batches"].as_u64().unwrap() >= 50 / 2);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("<h2>Model work</h2>") && html.contains("<td>1.10</td>"),
        "padding ratio shown"
    );
    // The same graph declared fixed pads every episode to 8 s: four times the model work,
    // and the very same audio (the windows cover all the model looks at).
    let fixed = util::fixed_reference_pack(tmp.path());
    let m2 = tmp.path().join("m2.yaml");
    let text = std::fs::read_to_string(&m).unwrap();
    std::fs::write(&m2, text.replace("output: out", "output: out_fixed")).unwrap();
    build_with_pack(&m2, &fixed, &[]);
    let out_fixed = tmp.path().join("out_fixed");
    let r2: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out_fixed.join("reports/run-worker-000.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(r2["model_work"][0]["model_seconds"].as_f64(), Some(400.0));
    assert_eq!(util::audio_digest(&out), util::audio_digest(&out_fixed));
    assert!(std::fs::read_to_string(out_fixed.join("report.html"))
        .unwrap()
        .contains("<td>4.00</td>"));
    assert!(html.contains("and waited") && html.contains("for its inputs"));
    // The statistics table and the episodes per skill, counted from the receipts.
    assert!(html.contains("<h2>Statistics</h2>") && html.contains("<td>episodes</td><td>50</td>"));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let total: u64 = report["skills"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(total, 50);
    // The Bridge V2 fixture's robot, from the registry.
    assert_eq!(report["robots"], serde_json::json!({"WidowX": 50}));
    assert!(
        html.contains("<td>robots</td><td>1: WidowX (50 episodes)</td>"),
        "{html}"
    );
    // Its mass, from the registry's source, in the table and in report.json.
    assert_eq!(report["robot_mass"]["min_kg"], 2.13);
    assert_eq!(report["robot_mass"]["episodes_with_mass"], 50);
    assert!(
        html.contains("<td>robot mass</td><td>2.13 kg (WidowX 2.13 kg)</td>"),
        "{html}"
    );
}

#[test]
fn a_fixed_pack_writes_the_bytes_it_wrote_before_dynamic_windows() {
    // The sample's audio and steps file as r9 built them with the fixed 8 s reference pack
    // (1.2.0): the regenerated graph declared fixed must give them byte for byte, and its
    // dynamic declaration (the default) the same audio.
    const R9_AUDIO_SHA256: &str =
        "1b815ec5146c78ff3631a63cb96f35566b51c7452fb9a736f00f5e86095e4e0a";
    const R9_STEPS_SHA256: &str =
        "138276e79ef833361135edcb76e8221cc4b1a3fe43d6f3146ff0b8e98afdc4ca";
    let tmp = tempfile::tempdir().unwrap();
    let fixed = util::fixed_reference_pack(tmp.path());
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    build_with_pack(&m, &fixed, &[]);
    let out = tmp.path().join("out");
    let steps = std::fs::read(out.join("data/oxs_tabletop/steps-00000.parquet")).unwrap();
    use sha2::Digest as _;
    assert_eq!(hex::encode(sha2::Sha256::digest(&steps)), R9_STEPS_SHA256);
    assert_eq!(util::audio_digest(&out), R9_AUDIO_SHA256);
    let m = util::one_dataset_manifest(tmp.path(), "dynamic", &util::sample_build(), "");
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        util::audio_digest(&tmp.path().join("dynamic")),
        R9_AUDIO_SHA256
    );
}

#[test]
fn the_cuda_path_without_a_gpu_build_fails_at_once_with_what_to_do() {
    // This machine has no GPU and CI builds without `--features cuda`: asking for CUDA must
    // fail before planning writes anything, saying how to get it; `--devices` needs CUDA.
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    let (code, _, err) = util::run(&[
        "build",
        "--manifest",
        m.to_str().unwrap(),
        "--provider",
        "cuda",
        "--devices",
        "0,1",
        "-q",
    ]);
    assert_eq!(code, 2, "{err}");
    if cfg!(feature = "cuda") {
        assert!(err.contains("CUDA"), "{err}");
    } else {
        assert!(
            err.contains("built without CUDA support; rebuild with `--features cuda`"),
            "{err}"
        );
    }
    // Nothing is claimed: the same folder then builds on the CPU.
    assert!(!tmp.path().join("out/build.json").exists());
    assert!(!tmp.path().join("out/data").exists());
    let (code, _, err) = util::run(&["build", "--manifest", m.to_str().unwrap(), "-q"]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = util::run(&[
        "build",
        "--manifest",
        m.to_str().unwrap(),
        "--devices",
        "0",
        "-q",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--devices names GPUs: it needs --provider cuda"),
        "{err}"
    );
}

#[test]
fn a_batching_pack_with_windows_of_many_lengths_gives_the_same_bytes_whatever_the_jobs() {
    // The iterative test pack batches 4 windows per run and takes half-second granules: the
    // sample's episodes give windows of several lengths, grouped by length within a task.
    let pack = util::repo().join("tests/data/packs/iterative-linear");
    let run = |jobs: &str| {
        let tmp = tempfile::tempdir().unwrap();
        let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
        build_with_pack(&m, &pack, &["--jobs", jobs]);
        tmp
    };
    let (a, b) = (run("1"), run("2"));
    assert_same_tree(&a.path().join("out"), &b.path().join("out"));
    let r: serde_json::Value = serde_json::from_slice(
        &std::fs::read(a.path().join("out/reports/run-worker-000.json")).unwrap(),
    )
    .unwrap();
    let windows = r["model_work"][0]["windows"].as_u64().unwrap();
    let batches = r["batches"].as_u64().unwrap();
    assert!(
        batches < windows,
        "windows shared runs: {batches} runs for {windows} windows"
    );
}

/// Builds manifest `m` with the pack at `pack` (and `extra` flags), quietly; it must
/// succeed. Returns what it printed on stderr.
pub fn build_with_pack(m: &Path, pack: &Path, extra: &[&str]) -> String {
    let mut args = vec!["build", "--manifest", m.to_str().unwrap()];
    args.extend(["--pack", pack.to_str().unwrap(), "-q"]);
    args.extend(extra);
    let (code, _, err) = util::run(&args);
    assert_eq!(code, 0, "{err}");
    err
}

#[test]
fn the_mmaudio_shaped_pack_builds_audits_and_exports_with_its_provenance() {
    // The twin has the graph names, inputs and conditioning pipelines/mmaudio/export.py
    // writes, so this is the path a real MMAudio pack takes, at test size.
    let pack = util::repo().join("tests/data/packs/mmaudio-twin");
    let run = |jobs: &str| {
        let tmp = tempfile::tempdir().unwrap();
        let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
        let err = build_with_pack(&m, &pack, &["--jobs", jobs]);
        // Closed-form graphs, no learned weights: said, as the reference placeholder is.
        assert!(
            err.contains("note: the audio is test audio: pack test-mmaudio-twin 1.0.0 (MMAudio twin test) names no checkpoint"),
            "{err}"
        );
        tmp
    };
    let (a, b) = (run("1"), run("2"));
    let out = a.path().join("out");
    assert_same_tree(&out, &b.path().join("out"));
    let d: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(d["model"]["model"], "MMAudio twin test");
    assert_eq!(d["model"]["pack"], "test-mmaudio-twin 1.0.0");
    assert_eq!(d["model"]["placeholder"], true, "test audio: {d}");
    assert_eq!(
        d["model"]["license"]["weights"],
        "Apache-2.0 (no learned weights)"
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("MMAudio twin test")
            && html.contains("<b>Test audio, not a trained model's.</b>")
            && !html.contains("Placeholder audio"),
        "{html}"
    );
    // The tracks are the model's: not silent, and not the reference pack's.
    let ds = openx_sound::loader::Dataset::open(&out).unwrap();
    let ep = ds.episode(0).unwrap();
    assert!(ep.audio.iter().any(|s| s.abs() > 1e-3), "a silent track");
    for (format, summary) in audit_and_export(&out, a.path()) {
        // Every export carries the model and its licences (it travels without dataset.json).
        assert_eq!(summary["model"]["model"], "MMAudio twin test", "{format}");
        assert_eq!(
            summary["model"]["license"]["code"], "Apache-2.0",
            "{format}"
        );
    }
}

/// Audits the built dataset `out` (4 items) and exports it to LeRobot, MCAP and RLDS under
/// `dir`, each of which must succeed; returns each format's export.json.
fn audit_and_export(out: &Path, dir: &Path) -> Vec<(&'static str, serde_json::Value)> {
    let (code, _, err) = util::run(&[
        "audit",
        "-q",
        "--dataset",
        out.to_str().unwrap(),
        "--out",
        dir.join("audit").to_str().unwrap(),
        "--sample",
        "4",
    ]);
    assert_eq!(code, 0, "{err}");
    ["lerobot", "mcap", "rlds"]
        .into_iter()
        .map(|format| {
            let to = dir.join(format);
            let (code, _, err) = util::run(&[
                "export",
                "-q",
                "--dataset",
                out.to_str().unwrap(),
                "--format",
                format,
                "--out",
                to.to_str().unwrap(),
            ]);
            assert_eq!(code, 0, "{format}: {err}");
            let summary =
                serde_json::from_slice(&std::fs::read(to.join("export.json")).unwrap()).unwrap();
            (format, summary)
        })
        .collect()
}

#[test]
fn the_diff_foley_shaped_pack_builds_audits_and_exports_by_its_diffusion_sampler() {
    // Diff-Foley's contract (4 fps CAVP frames at 224x224, 8 s windows, context 768, a
    // 4x16x62 latent, DPM-Solver++ 2M with 25 steps and CFG 4.5) with closed-form graphs:
    // the path a Diff-Foley pack takes, at test size, through build, audit and every export.
    let pack = util::repo().join("tests/data/packs/diff-foley-twin");
    let run = |jobs: &str| {
        let tmp = tempfile::tempdir().unwrap();
        let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
        let err = build_with_pack(&m, &pack, &["--jobs", jobs]);
        assert!(
            err.contains("the audio is test audio: pack test-diff-foley-twin"),
            "{err}"
        );
        tmp
    };
    let (a, b) = (run("1"), run("2"));
    let out = a.path().join("out");
    assert_same_tree(&out, &b.path().join("out"));
    let ds = openx_sound::loader::Dataset::open(&out).unwrap();
    for e in ds.episodes() {
        let ep = ds.episode(e.episode_index).unwrap();
        assert!(ep.audio.iter().all(|s| s.is_finite()));
        assert!(ep.audio.iter().any(|s| s.abs() > 1e-3), "a silent track");
    }
    // Real BridgeData V2 episodes (four views, 2 s at 5 Hz) through the same sampler.
    let real = tempfile::tempdir().unwrap();
    let bridge = util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0");
    let m = util::one_dataset_manifest(real.path(), "out", &bridge, "");
    build_with_pack(&m, &pack, &[]);
    let (code, stdout, _) = util::run(&["validate", real.path().join("out").to_str().unwrap()]);
    assert_eq!(code, 0, "{stdout}");
    for (format, summary) in audit_and_export(&out, a.path()) {
        assert_eq!(
            summary["model"]["model"], "Diff-Foley twin test",
            "{format}"
        );
        assert_eq!(summary["model"]["placeholder"], true, "{format}");
    }
}

#[test]
fn a_build_with_the_reference_pack_says_its_audio_is_a_placeholder() {
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &util::sample_build(), "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("the audio is the reference placeholder (oxs-reference"),
        "{err}"
    );
    let out = tmp.path().join("out");
    let d: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(d["model"]["placeholder"], true);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("Placeholder audio"),
        "no notice in the report"
    );
}

/// ds_a with every main-camera frame of its first episode replaced by a black JPEG of the
/// same size: a camera that failed for one episode.
fn ds_a_with_a_blank_first_episode() -> (tempfile::TempDir, PathBuf) {
    use openx_sound::source::example::{self, Kind};
    use openx_sound::source::tfrecord::{write_record, Item, RecordReader};
    let (tmp, build) = util::copy_build(&util::fixtures().join("ds_a/1.0.0"));
    let shard = build.join("ds_a-train.tfrecord-00000-of-00002");
    let mut r = RecordReader::open(&shard).unwrap();
    let mut out = Vec::new();
    let mut first = true;
    while let Some(Item::Record(rec)) = r.next_item().unwrap() {
        let mut data = rec.data;
        if std::mem::take(&mut first) {
            let mut f = example::parse(data.into()).unwrap();
            let image = f.get_mut("steps/observation/image").unwrap();
            let Some(Kind::BytesList(list)) = &mut image.kind else {
                panic!("the main camera is a bytes list");
            };
            let frame = image::load_from_memory(&list.value[0]).unwrap();
            let mut black = Vec::new();
            image::RgbImage::new(frame.width(), frame.height())
                .write_to(
                    &mut std::io::Cursor::new(&mut black),
                    image::ImageFormat::Jpeg,
                )
                .unwrap();
            for v in &mut list.value {
                *v = black.clone().into();
            }
            data = example::serialize(f);
        }
        write_record(&mut out, &data).unwrap();
    }
    std::fs::write(&shard, out).unwrap();
    (tmp, build)
}

/// Each written episode's identity with the sha256 of its audio.
fn audio_by_identity(out: &Path) -> std::collections::BTreeMap<String, String> {
    use sha2::Digest as _;
    let ds = openx_sound::loader::Dataset::open(out).unwrap();
    ds.episodes()
        .iter()
        .map(|e| {
            let mut h = sha2::Sha256::new();
            for x in ds.episode(e.episode_index).unwrap().audio {
                h.update(x.to_le_bytes());
            }
            (e.identity.clone(), hex::encode(h.finalize()))
        })
        .collect()
}

#[test]
fn one_blank_episode_is_reported_and_moves_no_other_episodes_camera() {
    let tmp = tempfile::tempdir().unwrap();
    let build_of = |name: &str, src: &Path| {
        let m = util::one_dataset_manifest(tmp.path(), name, src, "");
        let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
        (code, err, tmp.path().join(name))
    };
    let (code, err, intact) = build_of("intact", &util::fixtures().join("ds_a/1.0.0"));
    assert_eq!(code, 0, "{err}");
    let (_keep, blanked) = ds_a_with_a_blank_first_episode();
    let (code, err, with_blank) = build_of("with_blank", &blanked);
    // Said, but nothing was skipped or lost: the source holds black frames.
    assert_eq!(code, 0, "a blank episode is a note: {err}");
    assert!(err.contains("note: ds_a: 1 episode shows a blank"), "{err}");
    let ds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(with_blank.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(ds["datasets"][0]["camera"], "observation/image", "{ds}");
    let blank: Vec<&serde_json::Value> = ds["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["blank_camera"] == true)
        .collect();
    assert_eq!(blank.len(), 1, "the blank episode is marked: {ds}");
    let id = blank[0]["identity"].as_str().unwrap().to_string();
    let warned = ds["datasets"][0]["warnings"].to_string();
    assert!(
        warned.contains("1 episode shows a blank observation/image")
            && warned.contains(&format!("first: episode {id}"))
            && err.contains("1 episode shows a blank observation/image"),
        "{warned}\n{err}"
    );
    // Every other episode has the same audio as in the intact dataset.
    let (a, mut b) = (audio_by_identity(&intact), audio_by_identity(&with_blank));
    assert!(b.remove(&id).is_some());
    assert_eq!(b.len(), 5);
    for (k, v) in &b {
        assert_eq!(a.get(k), Some(v), "episode {k}'s audio changed");
    }
}

/// ds_a whose steps carry a feature named after every reserved steps column and whose
/// episodes carry one named after every reserved episodes column (int64: 1000 × the
/// name's position + the step, or the name's position), as an MT-Opt-like build with a
/// top-level `skill` would.
fn ds_a_with_every_reserved_name() -> (tempfile::TempDir, PathBuf) {
    use openx_sound::sink::parquet::{reserved_episode_columns, reserved_step_columns};
    use openx_sound::source::example::{self, Feature, Kind};
    use openx_sound::source::tfrecord::{write_record, Item, RecordReader};
    let (tmp, build) = util::copy_build(&util::fixtures().join("ds_a/1.0.0"));
    let (steps, episodes) = (reserved_step_columns(), reserved_episode_columns());
    let fpath = build.join("features.json");
    let mut f: serde_json::Value = serde_json::from_slice(&std::fs::read(&fpath).unwrap()).unwrap();
    let scalar = serde_json::json!({"pythonClassName": "tensorflow_datasets.core.features.scalar.Scalar", "tensor": {"dtype": "int64", "encoding": "none", "shape": {}}});
    for n in &steps {
        f["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]["features"]
            [n.as_str()] = scalar.clone();
    }
    for n in &episodes {
        f["featuresDict"]["features"][n.as_str()] = scalar.clone();
    }
    std::fs::write(&fpath, serde_json::to_vec(&f).unwrap()).unwrap();
    for e in std::fs::read_dir(&build).unwrap() {
        let shard = e.unwrap().path();
        if !shard.to_string_lossy().contains(".tfrecord") {
            continue;
        }
        let mut r = RecordReader::open(&shard).unwrap();
        let mut out = Vec::new();
        while let Some(Item::Record(rec)) = r.next_item().unwrap() {
            let mut ex = example::parse(rec.data.into()).unwrap();
            let Some(Kind::FloatList(l)) = &ex["steps/reward"].kind else {
                panic!("reward is a float list");
            };
            let t = l.value.len() as i64;
            for (i, n) in steps.iter().enumerate() {
                let v = (0..t).map(|s| 1000 * i as i64 + s).collect();
                ex.insert(format!("steps/{n}"), Feature::ints(v));
            }
            for (i, n) in episodes.iter().enumerate() {
                ex.insert(n.clone(), Feature::ints(vec![i as i64]));
            }
            write_record(&mut out, &example::serialize(ex)).unwrap();
        }
        std::fs::write(&shard, out).unwrap();
    }
    (tmp, build)
}

#[test]
fn source_features_with_reserved_names_are_kept_under_source_and_warned_about() {
    use openx_sound::sink::parquet::{reserved_episode_columns, reserved_step_columns};
    let (_keep, src) = ds_a_with_every_reserved_name();
    let tmp = tempfile::tempdir().unwrap();
    let m = util::one_dataset_manifest(tmp.path(), "out", &src, "");
    let (code, _, err) = util::run(&["build", "-q", "--manifest", m.to_str().unwrap()]);
    // Kept under another name loses nothing: exit 0, so `build && validate` goes on.
    assert_eq!(code, 0, "written, with notes: {err}");
    let (steps, episodes) = (reserved_step_columns(), reserved_episode_columns());
    assert!(
        err.contains("note: ds_a: feature skill is written as column source.skill")
            && err.contains("feature steps/timestamp is written as column source.timestamp"),
        "{err}"
    );
    let out = tmp.path().join("out");
    let ds = openx_sound::loader::Dataset::open(&out).unwrap();
    assert_eq!(ds.episodes().len(), 6);
    for e in ds.episodes() {
        let ep = ds.episode(e.episode_index).unwrap();
        let t = ep.num_steps() as usize;
        // The project's columns are its own: the step timestamps are t / f_c, not the source's.
        for (i, n) in steps.iter().enumerate() {
            let col = format!("source.{n}");
            for s in [0, t - 1] {
                let v = openx_sound::loader::step_floats(&ep.steps, &col, s)
                    .unwrap_or_else(|| panic!("{col} is in the steps table"));
                assert_eq!(v, vec![(1000 * i + s) as f32], "{col} at step {s}");
            }
        }
        let ts = openx_sound::loader::step_floats(&ep.steps, "timestamp", t - 1).unwrap();
        assert!((ts[0] - (t - 1) as f32 / 10.0).abs() < 1e-6);
    }
    // The episodes table holds every source episode feature under source.<name>, and the
    // project's skill column stays the skill.
    let batch = ds.episode(ds.episodes()[0].episode_index).unwrap().row;
    for (i, n) in episodes.iter().enumerate() {
        let col = batch
            .column_by_name(&format!("source.{n}"))
            .unwrap_or_else(|| panic!("source.{n}"));
        let v = col
            .as_any()
            .downcast_ref::<arrow_array::Int64Array>()
            .unwrap();
        assert_eq!(v.value(0), i as i64, "source.{n}");
    }
    let skill = batch
        .column_by_name("skill")
        .unwrap()
        .as_any()
        .downcast_ref::<arrow_array::StringArray>()
        .unwrap()
        .value(0)
        .to_string();
    assert!(
        !skill.is_empty() && skill.parse::<i64>().is_err(),
        "{skill}"
    );
    // The documented list is the one the code reserves.
    let doc = std::fs::read_to_string(util::repo().join("schemas/README.md")).unwrap();
    let section = doc.split("## Reserved columns").nth(1).unwrap();
    let names = |table: &str| -> Vec<String> {
        let line_start = format!("- {table}: ");
        let block = section.split(&line_start).nth(1).unwrap();
        let block = block
            .split("\n- ")
            .next()
            .unwrap()
            .split("\n\n")
            .next()
            .unwrap();
        block
            .split(',')
            .map(|s| s.trim().trim_matches('`').to_string())
            .filter(|s| !s.is_empty())
            .collect()
    };
    assert_eq!(names("steps"), steps);
    assert_eq!(names("episodes"), episodes);
}
