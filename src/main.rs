//! The `openx-sound` binary: parse arguments, call the library, map outcomes to exit codes.
//!
//! Exit codes: 0 clean, 1 finished but some episodes were skipped (reported), 2 error.

mod cli;

use std::io::Write as _;
use std::process::ExitCode;

use clap::Parser as _;

use cli::{Cli, Command};
use openx_sound::pipeline::{plan, progress::Progress};
use openx_sound::{inspect, sample, source::tfds};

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
