//! The full-size MMAudio pack's cost by control rate (opt-in): one 8 s episode at each rate
//! through the unit encoders, with the units encoded against the units its window holds,
//! model-seconds per audio-second, the pack's open time and the process's peak RSS; beside
//! MMAudio's own `generate()` when `parity.sh` has measured it (target/mmaudio/figures.json).
//! `OXS_MMAUDIO_PACK=DIR cargo bench --bench mmaudio_units` (default target/mmaudio/pack);
//! `OXS_MMAUDIO_RATES=3,5` picks rates, `OXS_MMAUDIO_SECONDS=60` the episode length,
//! `OXS_MMAUDIO_THREADS` the threads inside each run (default 1). Each episode is the
//! sample's first with its steps repeated (benches/common/long.rs), read and prepared as a
//! build does: the work depends on which steps the slots show, not on the pictures.

use std::time::Instant;

#[path = "common/mod.rs"]
#[allow(dead_code)]
mod common;
use common::long::long_build;
use common::peak_rss_mb;
use openx_sound::source::tfds::{self, Build};
use openx_sound::time::Rate;
use openx_sound::transform::pack::Pack;
use openx_sound::transform::runtime::Provider;
use openx_sound::transform::synth::{Prepared, Synth};

fn env_or(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

fn main() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::var_os("OXS_MMAUDIO_PACK")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| repo.join("target/mmaudio/pack"));
    if !dir.join("pack.json").exists() {
        println!(
            "mmaudio_units bench not run: no pack at {} (pipelines/mmaudio/parity.sh exports one)",
            dir.display()
        );
        return;
    }
    let rates: Vec<u64> = env_or("OXS_MMAUDIO_RATES", "3,5,10,15")
        .split(',')
        .filter_map(|r| r.trim().parse().ok())
        .collect();
    let seconds: u64 = env_or("OXS_MMAUDIO_SECONDS", "8").parse().unwrap_or(8);
    let threads: usize = env_or("OXS_MMAUDIO_THREADS", "1").parse().unwrap_or(1);
    let base = peak_rss_mb();
    let t = Instant::now();
    let pack = Pack::load(&dir).expect("pack");
    let mut synth = Synth::load_with(pack, Provider::Cpu, None, threads).expect("load");
    let open_s = t.elapsed().as_secs_f64();
    let loaded = peak_rss_mb();
    println!(
        "pack {} opened in {open_s:.1} s ({threads} thread(s) a run); RSS {base:.0} MB before, {loaded:.0} MB after",
        dir.display()
    );
    let mmaudio: Option<serde_json::Value> =
        std::fs::read(repo.join("target/mmaudio/figures.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
    let theirs = mmaudio
        .as_ref()
        .and_then(|f| f["mmaudio"]["model_s_per_audio_s"].as_f64());
    println!(
        "{:>5} {:>7} {:>9} {:>9} {:>9} {:>9} {:>11} {:>11} {:>10}",
        "Hz",
        "audio s",
        "CLIP+sync",
        "of units",
        "units s",
        "model s",
        "model s/aud",
        "vs MMAudio",
        "peak MB"
    );
    for hz in rates {
        let steps = (seconds * hz) as usize;
        let dir =
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("mmaudio-{steps}"));
        let build = Build::open(&long_build(&dir, steps)).expect("build");
        let (episodes, _) = tfds::read_all(&build, &[]).expect("read");
        let mut p = Prepared::from_episode(
            &episodes[0],
            "observation/image",
            Rate::hz(hz),
            hz,
            &synth.pack,
        )
        .expect("prepare");
        p.text = Some("put the pot on the stove".into());
        synth.times = Default::default();
        let track = synth.generate(std::slice::from_ref(&p)).pop().expect("one");
        let audio = steps as f64 / hz as f64;
        if let Err(e) = track {
            println!("{hz:>5} failed: {e}");
            continue;
        }
        let t = synth.times;
        let per = t.model_s / audio;
        println!(
            "{hz:>5} {audio:>7.1} {:>9} {:>9} {:>9.1} {:>9.1} {per:>11.2} {:>11} {:>10.0}",
            t.units_encoded,
            t.units_gathered,
            t.units_s,
            t.model_s,
            theirs.map_or("-".into(), |m| format!("{:.2}x", m / per)),
            peak_rss_mb()
        );
    }
    if theirs.is_none() {
        println!("(no target/mmaudio/figures.json: run pipelines/mmaudio/parity.sh for MMAudio's own figures)");
    }
}
