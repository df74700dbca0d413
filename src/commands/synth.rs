//! `openx-sound synth`: one 16 kHz WAV per planned episode, plus synth.jsonl and synth.json.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use openx_sound::atomic;
use openx_sound::manifest::Manifest;
use openx_sound::pipeline::{plan, progress::Progress, units};
use openx_sound::sink::wav;
use openx_sound::transform::runtime::{self, Provider};
use openx_sound::transform::synth::Synth;
use openx_sound::Error;

pub struct Args {
    pub manifest: PathBuf,
    pub wav_dir: PathBuf,
    pub pack: Option<PathBuf>,
    pub limit: Option<usize>,
    pub provider: Provider,
    pub model_inputs: Option<PathBuf>,
    pub quiet: bool,
}

/// Exit 1 when an episode was skipped, a record was unreadable while planning, or the plan
/// warned.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let m = Manifest::load(&a.manifest)?;
    let mut synth = Synth::load(super::resolve_pack(a.pack.clone(), &m)?, a.provider)?;
    if let Some(dir) = &a.model_inputs {
        synth.dump_next_batch(dir.clone());
    }
    let bar = Progress::new("records", None, a.quiet);
    let p = plan::plan(&m, super::default_jobs(), || bar.inc())?;
    bar.finish();
    let unreadable: Vec<&String> = p.datasets.iter().flat_map(|d| &d.skipped).collect();
    super::print_unreadable(&unreadable);
    let clean = super::print_warnings(&p);
    std::fs::create_dir_all(&a.wav_dir)
        .map_err(|e| Error::io(e, "cannot create the WAV folder", &a.wav_dir))?;
    let total = a.limit.map_or(p.units.len(), |l| l.min(p.units.len()));
    let bar = Progress::new("episodes", Some(total as u64), a.quiet);
    let mut lines = Vec::new();
    let mut skipped = 0;
    units::synthesize(&p, &mut synth, a.limit, |unit, outcome| {
        bar.inc();
        // One naming rule for per-episode files, as the LeRobot export names its WAVs: the
        // episode's index in the output, which a build of the same plan gives it.
        let name = format!("episode-{:06}.wav", unit.episode_index);
        let line = match outcome {
            Ok(track) => {
                let path = a.wav_dir.join(&name);
                wav::write(&path, &track).map_err(|e| Error::io(e, "cannot write WAV", &path))?;
                serde_json::json!({"episode_index": unit.episode_index, "identity": unit.identity, "wav": name, "seed": unit.seed, "samples": track.samples.len(), "track": track})
            }
            Err(reason) => {
                skipped += 1;
                eprintln!("skipped {}: {reason}", unit.identity);
                serde_json::json!({"episode_index": unit.episode_index, "identity": unit.identity, "skipped": reason})
            }
        };
        lines.push(line.to_string());
        Ok(())
    })?;
    bar.finish();
    lines.push(String::new());
    atomic::write(&a.wav_dir.join("synth.jsonl"), lines.join("\n").as_bytes())
        .map_err(|e| Error::io(e, "cannot write synth.jsonl", &a.wav_dir))?;
    let (_, runtime) = runtime::environment(a.provider)?;
    let summary = serde_json::json!({
        "pack": {"id": synth.pack.manifest.id, "version": synth.pack.manifest.version, "sha256": synth.pack.sha256, "dir": synth.pack.dir},
        "runtime": runtime,
        "manifest_sha256": m.sha256,
        "plan_hash": p.hash(),
        "episodes": total,
        "skipped": skipped,
        "unreadable": unreadable,
        "stage_seconds": synth.times,
    });
    write_summary(&a.wav_dir, &summary)?;
    writeln!(
        std::io::stdout().lock(),
        "{} episodes -> {} ({} skipped{}), pack {}",
        total,
        a.wav_dir.display(),
        skipped,
        super::unreadable_note(unreadable.len()),
        synth.pack.label()
    )?;
    Ok(super::clean_or_skipped(
        skipped == 0 && unreadable.is_empty() && clean,
    ))
}

fn write_summary(dir: &Path, summary: &serde_json::Value) -> anyhow::Result<()> {
    let mut bytes = serde_json::to_vec_pretty(summary)?;
    bytes.push(b'\n');
    atomic::write(&dir.join("synth.json"), &bytes)
        .map_err(|e| Error::io(e, "cannot write synth.json", dir))?;
    Ok(())
}
