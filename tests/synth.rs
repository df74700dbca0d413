use openx_sound::source::tfds::{self, Build};
use openx_sound::time::Rate;
use openx_sound::transform::onsets;
use openx_sound::transform::pack::Pack;
use openx_sound::transform::runtime::Provider;
use openx_sound::transform::synccheck::{self, SyncCheck};
use openx_sound::transform::synth::{Prepared, Synth};
use serde_json::Value;

use crate::util;

fn reference() -> Synth {
    let pack = Pack::load(&util::repo().join("pipelines/reference")).unwrap();
    Synth::load(pack, Provider::Cpu).unwrap()
}

/// Impact onsets of every episode of a build vs the events.json ground truth.
/// Returns (matched errors in seconds, missed impacts).
fn impact_errors(
    dir: &std::path::Path,
    events: &std::path::Path,
    camera: &str,
    control: Rate,
) -> (Vec<f64>, usize, usize) {
    let ev: Value = serde_json::from_slice(&std::fs::read(events).unwrap()).unwrap();
    let build = Build::open(dir).unwrap();
    let (episodes, _) = tfds::read_all(&build, &[]).unwrap();
    let mut synth = reference();
    let mut errors = Vec::new();
    let mut missed = 0;
    let mut total_onsets = 0;
    for e in ev["episodes"].as_array().unwrap() {
        let ep = util::event_episode(&episodes, e);
        let prepared = Prepared::from_episode(ep, camera, control, 1, &synth.pack).unwrap();
        let track = synth.generate(&[prepared]).pop().unwrap().unwrap();
        let found = onsets::detect(&track.samples, 16_000);
        total_onsets += found.len();
        for x in e["events"].as_array().unwrap() {
            if !x["type"].as_str().unwrap().contains("impact") {
                continue;
            }
            let t = x["step"].as_f64().unwrap() / control.as_f64();
            let best = found
                .iter()
                .map(|&o| o as f64 / 16_000.0 - t)
                .min_by(|a, b| a.abs().total_cmp(&b.abs()));
            match best {
                Some(d) if d.abs() <= 1.0 / control.as_f64() => errors.push(d),
                _ => missed += 1,
            }
        }
    }
    (errors, missed, total_onsets)
}

fn assert_impacts(
    name: &str,
    dir: &std::path::Path,
    events: &std::path::Path,
    hz: u64,
    min_recall: f64,
) {
    let control = Rate::hz(hz);
    let (errs, missed, onsets) = impact_errors(dir, events, "observation/image", control);
    let recall = errs.len() as f64 / (errs.len() + missed) as f64;
    let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
    let worst = errs.iter().fold(0f64, |m, e| m.max(e.abs()));
    eprintln!(
        "{name} at {hz} Hz: {}/{} impacts have an onset (recall {recall:.2}), error mean {:.1} ms, worst {:.1} ms, {onsets} onsets in all",
        errs.len(),
        errs.len() + missed,
        mean * 1e3,
        worst * 1e3
    );
    assert!(recall >= min_recall, "{name}: recall {recall}");
    // Hold-last frames never show an event early and at most one model frame (40 ms at
    // 25 fps) late; the resampler adds under a sample.
    for e in &errs {
        assert!(*e >= -0.001 && *e <= 0.041, "{name}: onset error {e} s");
    }
}

#[test]
fn reference_onsets_land_at_the_sample_impacts() {
    assert_impacts(
        "sample",
        &util::sample_build(),
        &util::repo().join("sample/oxs_tabletop/events.json"),
        10,
        0.9,
    );
}

#[test]
fn reference_onsets_land_at_ds_a_impacts() {
    assert_impacts(
        "ds_a",
        &util::fixtures().join("ds_a/1.0.0"),
        &util::fixtures().join("ds_a/events.json"),
        10,
        0.9,
    );
}

#[test]
fn reference_onsets_land_at_ds_b_impacts_at_3_hz() {
    assert_impacts(
        "ds_b",
        &util::fixtures().join("ds_b/1.0.0"),
        &util::fixtures().join("ds_b/events.json"),
        3,
        0.9,
    );
}

/// Frames for the reference pack: grey, with a bright square that appears at `at` and stays.
fn appearing_square(steps: usize, at: usize) -> Vec<Vec<Vec<f32>>> {
    let plane = 64 * 64;
    let frame = |on: bool| {
        let mut f = vec![0.4f32; 3 * plane];
        if on {
            for c in 0..3 {
                for y in 20..36 {
                    for x in 20..36 {
                        f[c * plane + y * 64 + x] = 0.95;
                    }
                }
            }
        }
        f
    };
    vec![(0..steps).map(|t| frame(t >= at)).collect()]
}

#[test]
fn exact_length_boundaries_and_onset_at_every_rate() {
    let mut synth = reference();
    for rate in ["3", "3.75", "5", "10", "12.5", "15", "30"] {
        let r: Rate = rate.parse().unwrap();
        for steps in [7usize, 20, 61] {
            let at = steps / 2;
            let p = Prepared::from_frames(appearing_square(steps, at), r, 3).unwrap();
            let t = synth.generate(&[p]).pop().unwrap().unwrap();
            let n = r.track_len(steps as u64);
            assert_eq!(t.samples.len() as u64, n, "{rate} Hz {steps} steps");
            assert_eq!(t.boundaries.len(), steps + 1);
            for (k, &b) in t.boundaries.iter().enumerate() {
                assert_eq!(
                    b,
                    (k as u128 * 16000 * r.den() as u128 / r.num() as u128) as u64
                );
            }
            let onsets = onsets::detect(&t.samples, 16_000);
            let want = at as f64 / r.as_f64();
            let nearest = onsets
                .iter()
                .map(|&o| o as f64 / 16_000.0 - want)
                .min_by(|a, b| a.abs().total_cmp(&b.abs()));
            let err = nearest
                .unwrap_or_else(|| panic!("{rate} Hz {steps} steps: no onset in {onsets:?}"));
            assert!(
                (-0.001..=0.041).contains(&err),
                "{rate} Hz {steps} steps: onset error {err}"
            );
        }
    }
}

#[test]
fn long_episode_uses_overlapping_windows_and_keeps_timing() {
    let mut synth = reference();
    // 21 s at 10 Hz: three 8 s windows with a hop of 6 s.
    let (steps, at) = (210, 171);
    let p = Prepared::from_frames(appearing_square(steps, at), Rate::hz(10), 11).unwrap();
    let t = synth.generate(&[p]).pop().unwrap().unwrap();
    assert_eq!(t.windows.len(), 4);
    assert_eq!(t.windows[1].start_sample, 6 * 24_000);
    assert_eq!(t.windows[1].start_frame, 150);
    assert_eq!(t.samples.len(), 336_000);
    let onsets = onsets::detect(&t.samples, 16_000);
    let o = onsets
        .iter()
        .map(|&o| o as f64 / 16_000.0 - 17.1)
        .fold(
            f64::INFINITY,
            |m: f64, e| if e.abs() < m.abs() { e } else { m },
        );
    assert!(
        (-0.001..=0.041).contains(&o),
        "onset error {o} in {onsets:?}"
    );
    // Seeds differ per window and are recorded.
    assert_ne!(t.windows[0].seed, t.windows[1].seed);
}

#[test]
fn same_episode_gives_identical_samples_alone_or_batched() {
    let mut synth = reference();
    // On a CPU the pack runs one window at a time; a GPU runs its batch.max of 2.
    assert_eq!(synth.batch(), 1);
    synth.set_batch(2);
    assert_eq!(synth.batch(), 2);
    let build = Build::open(&util::sample_build()).unwrap();
    let (episodes, _) = tfds::read_all(&build, &[]).unwrap();
    let prep = |i: usize| {
        Prepared::from_episode(
            &episodes[i],
            "observation/image",
            Rate::hz(10),
            42 + i as u64,
            &synth.pack,
        )
        .unwrap()
    };
    let (a, b) = (prep(0), prep(1));
    let all: Vec<Prepared> = (0..episodes.len()).map(prep).collect();
    let alone = synth
        .generate(std::slice::from_ref(&a))
        .pop()
        .unwrap()
        .unwrap();
    let again = synth
        .generate(std::slice::from_ref(&a))
        .pop()
        .unwrap()
        .unwrap();
    assert_eq!(alone.samples, again.samples);
    let batched = synth.generate(&[b.clone(), a.clone()]);
    assert_eq!(
        batched[1].as_ref().unwrap().samples,
        alone.samples,
        "batching changed the output"
    );
    // Every episode of the sample, first and second in a batch: the model's reductions must
    // not depend on the batch size (a sum over a middle axis once did, by rounding).
    for i in 0..all.len() {
        let (x, y) = (&all[i], &all[(i + 1) % all.len()]);
        let solo = synth
            .generate(std::slice::from_ref(x))
            .pop()
            .unwrap()
            .unwrap();
        for pair in [[x.clone(), y.clone()], [y.clone(), x.clone()]] {
            let pos = if pair[0].seed == x.seed { 0 } else { 1 };
            let got = synth.generate(&pair);
            assert!(
                got[pos].as_ref().unwrap().samples == solo.samples,
                "episode {i} changed when batched at position {pos}"
            );
        }
    }
    let other_seed = Prepared::from_episode(
        &episodes[0],
        "observation/image",
        Rate::hz(10),
        7,
        &synth.pack,
    )
    .unwrap();
    assert_ne!(
        synth
            .generate(&[other_seed])
            .pop()
            .unwrap()
            .unwrap()
            .samples,
        alone.samples
    );
}

#[test]
fn a_diffusion_pack_samples_by_its_declared_dpm_solver_with_guidance() {
    use openx_sound::transform::synth::diffusion::{dpm_solver_pp_2m, Schedule};
    use openx_sound::transform::synth::{window_noise, window_seed};
    let pack = Pack::load(&util::repo().join("tests/data/packs/diffusion-linear")).unwrap();
    let mut synth = Synth::load(pack, Provider::Cpu).unwrap();
    let pixel = 0.3f32;
    let frames = vec![vec![vec![pixel; 3 * 4 * 4]; 8]];
    let seed = 5;
    let p = Prepared::from_frames(frames, Rate::hz(4), seed).unwrap();
    let t = synth.generate(&[p]).pop().unwrap().unwrap();
    assert_eq!(t.samples.len(), 32_000);
    // eps = (c + b) x, guided with s against the zero condition: (b + s c) x. The sampler's
    // result is then x times one factor, which the sampler itself gives on a closed form.
    let (b, s, c) = (0.5f32, 3.0f32, pixel);
    let k = b + s * c;
    let schedule = Schedule::scaled_linear(0.00085, 0.012, 1000);
    let x0 = window_noise(window_seed(seed, 0), 32_000);
    let want = dpm_solver_pp_2m(&schedule, x0.clone(), 10, |x: &[f32], _t: f32| {
        Ok::<_, ()>(x.iter().map(|v| k * v).collect())
    })
    .unwrap();
    let worst = t
        .samples
        .iter()
        .zip(&want)
        .map(|(g, w)| ((g - w).abs() / w.abs().max(1.0)) as f64)
        .fold(0f64, f64::max);
    assert!(worst < 1e-5, "relative error {worst}");
    // A wrong step rule would not land here: first-order steps differ by far more.
    assert!(
        t.samples.iter().zip(&x0).any(|(g, x)| (g - x).abs() > 1e-3),
        "the sampler moved the noise"
    );
}

#[test]
fn iterative_pack_matches_the_closed_form() {
    use openx_sound::transform::synth::{window_noise, window_seed};
    let pack = Pack::load(&util::repo().join("tests/data/packs/iterative-linear")).unwrap();
    let mut synth = Synth::load(pack, Provider::Cpu).unwrap();
    // 8 steps at 4 Hz = exactly one 2 s window at 16 kHz: the track is the decoder output.
    let pixel = 0.3f32;
    let frames = vec![vec![vec![pixel; 3 * 4 * 4]; 8]];
    let seed = 5;
    let p = Prepared::from_frames(frames, Rate::hz(4), seed).unwrap();
    let t = synth.generate(&[p]).pop().unwrap().unwrap();
    assert_eq!(t.samples.len(), 32_000);
    // v = (c + 0.5)(1 + t) x with CFG s: (s(c + b) + (1 - s) b)(1 + t) x = (b + s c)(1 + t) x.
    let (b, s, c, n) = (0.5f64, 3.0f64, pixel as f64, 10usize);
    let h = 1.0 / n as f64;
    let growth: f64 = (0..n)
        .map(|i| 1.0 + h * (b + s * c) * (1.0 + i as f64 * h))
        .product();
    let x0 = window_noise(window_seed(seed, 0), 32_000);
    let mut worst = 0f64;
    for (got, x) in t.samples.iter().zip(&x0) {
        let want = *x as f64 * growth;
        worst = worst.max((*got as f64 - want).abs() / want.abs().max(1.0));
    }
    assert!(worst < 1e-5, "relative error {worst}");
    // The pack takes half-second granules: 3 steps (0.75 s) run on a 1 s window, whose
    // noise is the first 16 000 values of the window's stream, and keep 12 000 samples.
    let short =
        Prepared::from_frames(vec![vec![vec![pixel; 3 * 4 * 4]; 3]], Rate::hz(4), 9).unwrap();
    let alone = synth
        .generate(std::slice::from_ref(&short))
        .pop()
        .unwrap()
        .unwrap();
    assert_eq!(alone.samples.len(), 12_000);
    assert_eq!(alone.windows[0].samples, 16_000);
    let x0 = window_noise(window_seed(9, 0), 16_000);
    for (got, x) in alone.samples.iter().zip(&x0) {
        let want = *x as f64 * growth;
        assert!((*got as f64 - want).abs() / want.abs().max(1.0) < 1e-5);
    }
    // Windows of two lengths in one call run in two batches, each as it runs alone.
    let long = Prepared::from_frames(frames_again(pixel), Rate::hz(4), seed).unwrap();
    let both = synth.generate(&[short, long]);
    assert!(both[0].as_ref().unwrap().samples == alone.samples);
    assert!(both[1].as_ref().unwrap().samples == t.samples);
}

#[test]
fn mmaudio_parity_when_its_source_is_given() {
    // Opt-in: MMAudio's code and torch (a 7 GB venv), and minutes of CPU per 8 s window.
    let Some(src) = std::env::var_os("OXS_MMAUDIO_SRC") else {
        eprintln!("mmaudio parity not run: set OXS_MMAUDIO_SRC to MMAudio's source folder");
        return;
    };
    let _ = std::fs::remove_file(util::repo().join("target/mmaudio/parity.json"));
    let status = std::process::Command::new("bash")
        .arg(util::repo().join("pipelines/mmaudio/parity.sh"))
        .env("OXS_MMAUDIO_SRC", src)
        .env("OXS_BIN", env!("CARGO_BIN_EXE_openx-sound"))
        .status()
        .unwrap();
    let r: Value = serde_json::from_slice(
        &std::fs::read(util::repo().join("target/mmaudio/parity.json")).unwrap(),
    )
    .unwrap();
    assert!(status.success(), "parity failed: {r}");
    assert_eq!(r["passed"], true, "{r}");
    assert!(r["relative"].as_f64().unwrap() <= 1e-4, "{r}");
}

/// The twin's empty features (little-endian f32 files of the pack).
fn twin_tensor(name: &str) -> Vec<f64> {
    let b = std::fs::read(
        util::repo()
            .join("tests/data/packs/mmaudio-twin")
            .join(name),
    )
    .unwrap();
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
        .collect()
}

#[test]
fn the_mmaudio_shaped_pack_matches_its_closed_form_through_text_conditions_and_guidance() {
    use openx_sound::transform::synth::{window_noise, window_seed};
    // The twin has MMAudio's structure: CLIP frames at 8 fps, sync frames at 25 fps, tokens,
    // a conditioner, learned empty features for CFG 4.5, 25 Euler steps, an external-data
    // decoder. Its graphs are linear enough to integrate here in f64.
    let pack = Pack::load(&util::repo().join("tests/data/packs/mmaudio-twin")).unwrap();
    let mut synth = Synth::load(pack, Provider::Cpu).unwrap();
    let p = 0.3f64;
    let q = (p - 0.5) / 0.5; // the sync input's mean/std 0.5
    let steps = 16; // 4 s at 4 Hz: one whole window
    let clip = vec![vec![p as f32; 3 * 8 * 8]; steps];
    let sync = vec![vec![q as f32; 3 * 8 * 8]; steps];
    let seed = 11;
    let mut prepared = Prepared::from_frames(vec![clip, sync], Rate::hz(4), seed).unwrap();
    prepared.text = Some("Pick up the red block".into());
    let track = synth.generate(&[prepared]).pop().unwrap().unwrap();
    assert_eq!(track.samples.len(), 64_000);

    // Conditional: clip_f = p [1, 1, 1, 0.25]; sync_c = q [1, 1, 1, 0.5]; text ids
    // <sot> pick up the red block <eot> = 2 4 5 6 7 10 3, then 70 pads of 0.
    let text_w = [
        0.05f32 as f64,
        -0.02f32 as f64,
        0.03f32 as f64,
        0.04f32 as f64,
    ];
    let mean_id = (2 + 4 + 5 + 6 + 7 + 10 + 3) as f64 / 77.0;
    let clip_g = [p, p, p, 0.25 * p];
    let sync_c = [q, q, q, 0.5 * q];
    // v = sync_c + clip_g + text_g + mean(clip_c) + mean(text_c) - (1 + t) x.
    let c: Vec<f64> = (0..4)
        .map(|d| sync_c[d] + 2.0 * clip_g[d] + 2.0 * mean_id * text_w[d])
        .collect();
    // Unconditional: the empty features through the same conditioner.
    let (ec, es, et) = (
        twin_tensor("empty_clip.f32"),
        twin_tensor("empty_sync.f32"),
        twin_tensor("empty_text.f32"),
    );
    let proj = [
        [1.0, 0.0, 0.0, 1.0],
        [0.0, 1.0, 0.0, -1.0],
        [0.0, 0.0, 1.0, 0.5],
    ];
    let u: Vec<f64> = (0..4)
        .map(|d| {
            let sync_u: f64 = (0..3).map(|k| es[k] * proj[k][d]).sum();
            let text_u: f64 = (0..77).map(|j| et[j * 4 + d]).sum::<f64>() / 77.0;
            sync_u + 2.0 * ec[d] + 2.0 * text_u
        })
        .collect();
    let s = 4.5;
    let k: Vec<f64> = (0..4).map(|d| s * c[d] + (1.0 - s) * u[d]).collect();
    let mut x: Vec<f64> = window_noise(window_seed(seed, 0), 125 * 4)
        .iter()
        .map(|&v| v as f64)
        .collect();
    let h = 1.0 / 25.0;
    for i in 0..25 {
        let t = i as f64 * h;
        for (j, xj) in x.iter_mut().enumerate() {
            *xj += h * (k[j % 4] - (1.0 + t) * *xj);
        }
    }
    let mut worst = 0f64;
    let mut peak = 0f64;
    for l in 0..125 {
        let m = (0..4).map(|d| x[l * 4 + d]).sum::<f64>() / 4.0;
        for j in 0..512 {
            let tap = 0.5 - 0.5 * (2.0 * std::f64::consts::PI * (j as f64 + 0.5) / 512.0).cos();
            let want = 0.1 * tap * m;
            peak = peak.max(want.abs());
            worst = worst.max((track.samples[l * 512 + j] as f64 - want).abs());
        }
    }
    assert!(peak > 0.01, "the expected track is silent ({peak})");
    assert!(
        worst < 1e-5 * peak.max(1.0),
        "error {worst} against a peak of {peak}"
    );

    // Without an instruction the text is the empty string (<sot> <eot>), as MMAudio's own
    // demo encodes prompt ''; the track must move by exactly that.
    let mut silent = Prepared::from_frames(
        vec![
            vec![vec![p as f32; 192]; steps],
            vec![vec![q as f32; 192]; steps],
        ],
        Rate::hz(4),
        seed,
    )
    .unwrap();
    silent.text = None;
    let other = synth.generate(&[silent]).pop().unwrap().unwrap();
    assert_ne!(other.samples, track.samples);
}

fn frames_again(pixel: f32) -> Vec<Vec<Vec<f32>>> {
    vec![vec![vec![pixel; 3 * 4 * 4]; 8]]
}

#[test]
fn pack_that_disagrees_with_its_graph_is_refused_naming_the_tensor() {
    let src = util::repo().join("tests/data/packs/iterative-linear");
    let (_tmp, dir) = util::copy_build(&src);
    let p = dir.join("pack.json");
    let text = std::fs::read_to_string(&p).unwrap();
    let mut j: Value = serde_json::from_str(&text).unwrap();
    j["graphs"]["encoder"]["outputs"]["cond"]["shape"] = serde_json::json!(["B", 2]);
    std::fs::write(&p, serde_json::to_vec(&j).unwrap()).unwrap();
    let pack = Pack::load(&dir).unwrap();
    let e = Synth::load(pack, Provider::Cpu).err().unwrap().to_string();
    assert!(
        e.contains("\"encoder\"") && e.contains("\"cond\"") && e.contains("shape"),
        "{e}"
    );
    // A graph file that does not match its checksum is refused before it is opened.
    std::fs::write(&p, &text).unwrap();
    let mut g = std::fs::read(dir.join("velocity.onnx")).unwrap();
    let last = g.len() - 1;
    g[last] ^= 1;
    std::fs::write(dir.join("velocity.onnx"), g).unwrap();
    let e = Pack::load(&dir).unwrap_err().to_string();
    assert!(e.contains("velocity") && e.contains("sha256"), "{e}");
}

#[test]
fn regenerating_the_packs_gives_the_same_graphs() {
    let python = util::repo().join("target/pyenv/bin/python");
    assert!(
        python.exists(),
        "run scripts/setup.sh first (it installs the pinned onnx generator)"
    );
    let tmp = tempfile::tempdir().unwrap();
    let status = std::process::Command::new(&python)
        .arg(util::repo().join("pipelines/tools/make_packs.py"))
        .arg(tmp.path())
        .status()
        .unwrap();
    assert!(status.success());
    for rel in [
        "pipelines/reference",
        "tests/data/packs/iterative-linear",
        "tests/data/packs/diffusion-linear",
        "tests/data/packs/diff-foley-twin",
        "tests/data/packs/nan-above-4hz",
        "tests/data/packs/mmaudio-twin",
        "tests/data/packs/mmaudio-twin-whole",
        "tests/data/packs/sync-twin",
    ] {
        for e in std::fs::read_dir(util::repo().join(rel)).unwrap() {
            let name = e.unwrap().file_name();
            let a = std::fs::read(util::repo().join(rel).join(&name)).unwrap();
            let b = std::fs::read(tmp.path().join(rel).join(&name)).unwrap();
            assert!(a == b, "{rel}/{name:?} differs from a fresh make_packs.py");
        }
    }
}

/// The sync check of every episode of a build, and of its track delayed by `shift_ms`
/// (negative: advanced).
fn sync_checks(
    dir: &std::path::Path,
    camera: &str,
    control: Rate,
    shift_ms: i64,
) -> Vec<(SyncCheck, SyncCheck)> {
    let build = Build::open(dir).unwrap();
    let (episodes, _) = tfds::read_all(&build, &[]).unwrap();
    let mut synth = reference();
    episodes
        .iter()
        .map(|ep| {
            let prepared = Prepared::from_episode(ep, camera, control, 1, &synth.pack).unwrap();
            let motion = prepared.impacts.clone();
            let track = synth.generate(&[prepared]).pop().unwrap().unwrap().samples;
            let n = (shift_ms.unsigned_abs() * 16) as usize;
            let shifted: Vec<f32> = if shift_ms >= 0 {
                std::iter::repeat_n(0.0, n)
                    .chain(track.iter().copied())
                    .take(track.len())
                    .collect()
            } else {
                track
                    .iter()
                    .copied()
                    .skip(n)
                    .chain(std::iter::repeat_n(0.0, n))
                    .collect()
            };
            (
                synccheck::check(&motion, control, &track),
                synccheck::check(&motion, control, &shifted),
            )
        })
        .collect()
}

#[test]
fn sync_check_is_never_wrong_about_reference_tracks_or_shifted_ones_on_the_event_fixtures() {
    use synccheck::Verdict::*;
    for (name, dir, hz) in [
        ("sample", util::sample_build(), 10),
        ("ds_a", util::fixtures().join("ds_a/1.0.0"), 10),
        ("ds_b", util::fixtures().join("ds_b/1.0.0"), 3),
    ] {
        for shift in [400i64, -300] {
            let checks = sync_checks(&dir, "observation/image", Rate::hz(hz), shift);
            let n = checks.len();
            let count = |f: &dyn Fn(&(SyncCheck, SyncCheck)) -> bool| {
                checks.iter().filter(|c| f(c)).count()
            };
            let in_sync = count(&|c| c.0.verdict == InSync);
            let caught = count(&|c| c.1.verdict == OutOfSync);
            eprintln!("{name} ({hz} Hz): {in_sync}/{n} aligned tracks in sync; shifted by {shift} ms: {caught}/{n} caught");
            for (aligned, shifted) in &checks {
                // A conclusive check is never wrong about which side of the tolerance it is.
                assert_ne!(aligned.verdict, OutOfSync, "{name}: {aligned:?}");
                // Within one frame where a frame is longer than 100 ms (3 Hz: 333 ms) a
                // shift is in sync by the rule, whatever the check measured.
                if shift.abs() as f64 > synccheck::tolerance_ms(Rate::hz(hz)) {
                    assert_ne!(shifted.verdict, InSync, "{name} {shift}: {shifted:?}");
                }
                if aligned.verdict == InSync {
                    // 50 ms, or a quarter frame where a frame is longer (333 ms at 3 Hz):
                    // video at that rate cannot place an event closer.
                    let bound = 50f32.max(aligned.resolution_ms / 4.0);
                    assert!(aligned.offset_ms.abs() < bound, "{name}: {aligned:?}");
                }
                if shifted.verdict == OutOfSync {
                    let err = f64::from(shifted.offset_ms) - shift as f64;
                    assert!(err.abs() < 60.0, "{name} {shift}: {shifted:?}");
                }
                assert_eq!(aligned.resolution_ms, (1000.0 / hz as f64) as f32);
            }
            // The reference pack knocks at every motion stop, the check listens for impacts:
            // where knocks match the impacts at two lags it says so (inconclusive); it is
            // never wrong, and it still decides some (the bar test in sync_bar.rs measures it).
            assert!(in_sync >= 1, "{name}: {in_sync}/{n} in sync");
        }
    }
}

#[test]
fn sync_check_of_real_bridge_episodes_too_short_to_judge_is_inconclusive() {
    // 10 steps at 5 Hz (2 s) and 3 steps: too little to tell a +-1 s offset.
    for (dir, camera) in [
        (
            util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0"),
            "observation/image_0",
        ),
        (
            util::fixtures().join("tfds_bridge_dummy/bridge/1.0.0"),
            "observation/image",
        ),
    ] {
        for (c, _) in sync_checks(&dir, camera, Rate::hz(5), 0) {
            assert!(
                c.offset_ms.is_finite() && c.correlation.is_finite(),
                "{c:?}"
            );
            assert_eq!(c.resolution_ms, 200.0);
            assert_eq!(
                c.verdict,
                synccheck::Verdict::Inconclusive,
                "{}: {c:?}",
                dir.display()
            );
        }
    }
}

#[test]
fn crossfaded_reference_tracks_stay_below_full_scale() {
    // With an equal-power fade the knock both windows carry rose by up to 3 dB at the seam:
    // the sample's two-window episode peaked at 1.09.
    let build = Build::open(&util::sample_build()).unwrap();
    let (episodes, _) = tfds::read_all(&build, &[]).unwrap();
    let mut synth = reference();
    let mut multi = 0;
    for ep in &episodes {
        let p =
            Prepared::from_episode(ep, "observation/image", Rate::hz(10), 1, &synth.pack).unwrap();
        let t = synth.generate(&[p]).pop().unwrap().unwrap();
        multi += usize::from(t.windows.len() > 1);
        assert!(
            t.stats.peak < 0.99,
            "{}: peak {}",
            ep.identity,
            t.stats.peak
        );
    }
    assert!(multi > 0, "the sample has a multi-window episode");
}

#[test]
fn an_episode_whose_model_output_is_nan_does_not_touch_its_batch_partner() {
    // The NaN test pack: finite at control rates up to 4 Hz, NaN above.
    let pack = Pack::load(&util::repo().join("tests/data/packs/nan-above-4hz")).unwrap();
    let mut synth = Synth::load(pack, Provider::Cpu).unwrap();
    assert_eq!(synth.batch(), 4);
    let frames = |steps: usize, level: f32| vec![vec![vec![level; 3 * 4 * 4]; steps]];
    let bad = Prepared::from_frames(frames(30, 0.2), Rate::hz(10), 1).unwrap();
    let good = Prepared::from_frames(frames(9, 0.7), Rate::hz(3), 2).unwrap();
    let alone = synth
        .generate(std::slice::from_ref(&good))
        .pop()
        .unwrap()
        .unwrap();
    assert!(alone.samples.iter().all(|x| x.is_finite()) && alone.samples.iter().any(|x| *x != 0.0));
    for pair in [[bad.clone(), good.clone()], [good.clone(), bad.clone()]] {
        let got = synth.generate(&pair);
        let (b, g) = if pair[0].seed == 1 {
            (&got[0], &got[1])
        } else {
            (&got[1], &got[0])
        };
        let e = b.as_ref().err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("window 0 is not finite at its sample 0"), "{e}");
        assert!(
            g.as_ref().unwrap().samples == alone.samples,
            "the finite episode changed beside a NaN one"
        );
    }
}

/// A test pack of tests/data/packs, loaded on the CPU.
fn test_pack(name: &str) -> Synth {
    let pack = Pack::load(&util::repo().join("tests/data/packs").join(name)).unwrap();
    Synth::load(pack, Provider::Cpu).unwrap()
}

#[test]
fn unit_encoders_give_the_bits_of_whole_window_encoders_and_encode_each_unit_once() {
    // The MMAudio twin encodes each distinct frame (CLIP) and 16-frame segment (Synchformer)
    // of an episode once and gathers them; its -whole twin encodes every window's copies.
    let (mut units, mut whole) = (test_pack("mmaudio-twin"), test_pack("mmaudio-twin-whole"));
    let build =
        Build::open(&util::fixtures().join("octo_bridge_debug/bridge_dataset/1.0.0")).unwrap();
    let (episodes, _) = tfds::read_all(&build, &[]).unwrap();
    let mut ratios = Vec::new();
    for hz in [3, 5, 10, 15] {
        let prepared: Vec<Prepared> = episodes
            .iter()
            .take(6)
            .enumerate()
            .map(|(i, ep)| {
                let mut p = Prepared::from_episode(
                    ep,
                    "observation/image_0",
                    Rate::hz(hz),
                    i as u64,
                    &units.pack,
                )
                .unwrap();
                p.text = Some("put the pot on the stove".into());
                p
            })
            .collect();
        units.times = Default::default();
        let a = units.generate(&prepared);
        let b = whole.generate(&prepared);
        for (i, (a, b)) in a.iter().zip(&b).enumerate() {
            let bits = |t: &openx_sound::model::AudioTrack| {
                t.samples.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            };
            let (a, b) = (a.as_ref().unwrap(), b.as_ref().unwrap());
            assert!(bits(a) == bits(b), "{hz} Hz, episode {i}: the bits differ");
        }
        let t = units.times;
        assert!(t.units_gathered > 0 && t.units_encoded <= t.units_gathered);
        ratios.push((hz, t.units_encoded as f64 / t.units_gathered as f64));
    }
    // Bridge's episodes are ~38 steps: at 3 and 5 Hz the 8 fps CLIP slots repeat held steps
    // and the windows overlap; at 10 and 15 Hz the one window holds the last step to its end.
    assert!(ratios.iter().all(|&(_, r)| r < 0.6), "{ratios:?}");
}

#[test]
fn a_long_episode_shares_the_units_of_its_overlapping_windows() {
    // 20 s at 2 Hz with a new picture every step: the twin's 4 s windows overlap by 1 s,
    // and every slot of the 8 fps CLIP input holds one of 40 steps.
    let (mut units, mut whole) = (test_pack("mmaudio-twin"), test_pack("mmaudio-twin-whole"));
    let steps = 40;
    let frame = |t: usize, c: f32| -> Vec<f32> {
        (0..3 * 8 * 8)
            .map(|i| ((t * 37 + i * 11) % 97) as f32 / 97.0 * c)
            .collect()
    };
    let clip: Vec<Vec<f32>> = (0..steps).map(|t| frame(t, 1.0)).collect();
    let sync: Vec<Vec<f32>> = (0..steps).map(|t| frame(t, 2.0)).collect();
    let prepared = Prepared::from_frames(vec![clip, sync], Rate::hz(2), 5).unwrap();
    let a = units
        .generate(std::slice::from_ref(&prepared))
        .pop()
        .unwrap()
        .unwrap();
    let b = whole.generate(&[prepared]).pop().unwrap().unwrap();
    assert_eq!(a.samples.len(), 320_000);
    assert!(a.samples == b.samples, "the bits differ");
    let t = units.times;
    // 7 windows 3 s apart: 7 x 32 CLIP slots of 40 distinct steps, and 7 x 11 segments,
    // distinct by the steps their 16 slots at 25 fps show (slot s shows step 2s/25, at
    // most the last).
    let mut segments = std::collections::BTreeSet::new();
    for w in 0..7u64 {
        for i in 0..11u64 {
            let key: Vec<u64> = (0..16)
                .map(|f| ((w * 75 + i * 8 + f) * 2 / 25).min(39))
                .collect();
            segments.insert(key);
        }
    }
    assert_eq!(t.units_gathered, 7 * 32 + 7 * 11);
    assert_eq!(t.units_encoded as usize, 40 + segments.len());
    assert!(segments.len() < 77);
}
