//! The `openx-sound` binary: parse arguments, call the library, map outcomes to exit codes.
//!
//! Exit codes: 0 clean, 1 finished but some episodes were skipped (reported), 2 error.

mod cli;

use std::io::Write as _;
use std::process::ExitCode;

use clap::Parser as _;

use cli::{Cli, Command};
use openx_sound::pipeline::{plan, progress::Progress, run};
use openx_sound::sink::wav;
use openx_sound::transform::{pack::Pack, synth::Synth};
use openx_sound::{inspect, sample, source::tfds, Error};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(err) => {
            if let Some(io) = err.downcast_ref::<std::io::Error>() {
                if io.kind() == std::io::ErrorKind::BrokenPipe {
                    return ExitCode::SUCCESS;
                }
            }
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    match cli.command {
        Command::Inspect {
            path,
            json,
            control_hz,
            max_episodes,
        } => {
            let bar = Progress::new("episodes", None, cli.quiet);
            let report = inspect::inspect(&path, control_hz, max_episodes, || bar.inc())?;
            bar.finish();
            if json {
                serde_json::to_writer_pretty(&mut out, &report)?;
                writeln!(out)?;
            } else {
                write!(out, "{}", report.to_text())?;
            }
            let problems = report.builds.iter().any(|b| !b.problems.is_empty());
            Ok(if problems {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Dump { path, split } => {
            let mut skipped = false;
            for dir in tfds::discover(&path)? {
                let build = tfds::Build::open(&dir)?;
                for item in tfds::RecordStream::new(&build, &split)? {
                    match item.and_then(|raw| {
                        tfds::decode_episode(&build.schema, raw).map_err(tfds::Skip::Episode)
                    }) {
                        Ok(ep) => writeln!(out, "{}", inspect::dump_episode(&ep))?,
                        Err(s) => {
                            skipped = true;
                            eprintln!("skipped: {s}");
                        }
                    }
                }
            }
            Ok(if skipped {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Plan { manifest, json } => {
            let m = openx_sound::manifest::Manifest::load(&manifest)?;
            let bar = Progress::new("records", None, cli.quiet);
            let p = plan::plan(&m, || bar.inc())?;
            bar.finish();
            if json {
                serde_json::to_writer_pretty(&mut out, &p)?;
                writeln!(out)?;
            } else {
                write!(out, "{}", p.to_text())?;
            }
            let skipped = p.datasets.iter().any(|d| !d.skipped.is_empty());
            Ok(if skipped {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Synth {
            manifest,
            wav_dir,
            pack,
            limit,
            provider,
        } => {
            let m = openx_sound::manifest::Manifest::load(&manifest)?;
            let pack = match pack.or(m.pack.clone()) {
                Some(dir) => Pack::load(&dir)?,
                None => Pack::embedded()?,
            };
            let mut synth = Synth::load(pack, provider)?;
            let bar = Progress::new("records", None, cli.quiet);
            let p = plan::plan(&m, || bar.inc())?;
            bar.finish();
            std::fs::create_dir_all(&wav_dir)
                .map_err(|e| Error::io(e, "cannot create the WAV folder", &wav_dir))?;
            let total = limit.map_or(p.units.len(), |l| l.min(p.units.len()));
            let bar = Progress::new("episodes", Some(total as u64), cli.quiet);
            let mut lines = Vec::new();
            let mut skipped = 0;
            run::synthesize(&p, &mut synth, limit, |unit, outcome| {
                bar.inc();
                let d = &p.datasets[unit.dataset];
                let name = format!("{}-{}-{:06}.wav", d.name, unit.split, unit.index_in_split);
                let line = match outcome {
                    Ok(track) => {
                        let path = wav_dir.join(&name);
                        wav::write(&path, &track)
                            .map_err(|e| Error::io(e, "cannot write WAV", &path))?;
                        serde_json::json!({"identity": unit.identity, "wav": name, "seed": unit.seed, "samples": track.samples.len(), "track": track})
                    }
                    Err(reason) => {
                        skipped += 1;
                        eprintln!("skipped {}: {reason}", unit.identity);
                        serde_json::json!({"identity": unit.identity, "skipped": reason})
                    }
                };
                lines.push(line.to_string());
                Ok(())
            })?;
            bar.finish();
            lines.push(String::new());
            openx_sound::sink::atomic::write(
                &wav_dir.join("synth.jsonl"),
                lines.join("\n").as_bytes(),
            )
            .map_err(|e| Error::io(e, "cannot write synth.jsonl", &wav_dir))?;
            let (_, runtime) = openx_sound::transform::runtime::environment(provider)?;
            let summary = serde_json::json!({
                "pack": {"id": synth.pack.manifest.id, "version": synth.pack.manifest.version, "sha256": synth.pack.sha256, "dir": synth.pack.dir},
                "runtime": runtime,
                "manifest_sha256": m.sha256,
                "plan_hash": p.hash(),
                "episodes": total,
                "skipped": skipped,
                "stage_seconds": synth.times,
            });
            let mut bytes = serde_json::to_vec_pretty(&summary)?;
            bytes.push(b'\n');
            openx_sound::sink::atomic::write(&wav_dir.join("synth.json"), &bytes)
                .map_err(|e| Error::io(e, "cannot write synth.json", &wav_dir))?;
            writeln!(
                out,
                "{} episodes -> {} ({} skipped), pack {}",
                total,
                wav_dir.display(),
                skipped,
                synth.pack.label()
            )?;
            Ok(if skipped > 0 {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::MakeSample { out: dir } => {
            sample::write(&dir)?;
            writeln!(
                out,
                "wrote {}",
                dir.join(sample::NAME).join(sample::VERSION).display()
            )?;
            Ok(ExitCode::SUCCESS)
        }
    }
}
