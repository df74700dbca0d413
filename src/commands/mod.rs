//! One module per subcommand: each resolves its arguments, calls the library and maps the
//! outcome to an exit code. The exit-code and printing rules shared by all live here.

mod audit;
mod build;
mod calibrate;
mod datasets;
mod dump;
mod export;
mod inspect;
mod make_sample;
mod observe;
mod plan;
mod sources;
mod sync_check;
mod synth;
mod validate;

use std::process::ExitCode;

use crate::cli::{Cli, Command};
use openx_sound::manifest::Manifest;
use openx_sound::transform::pack::Pack;

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let quiet = cli.quiet;
    match cli.command {
        Command::Inspect {
            path,
            json,
            control_hz,
            max_episodes,
        } => inspect::run(&path, json, control_hz, max_episodes, quiet),
        Command::Dump { path, split } => dump::run(&path, &split),
        Command::Plan {
            manifest,
            json,
            pack,
        } => plan::run(&manifest, json, pack, quiet),
        Command::Calibrate {
            manifest,
            pack,
            episodes,
            provider,
        } => calibrate::run(&manifest, pack, episodes, provider, quiet),
        Command::Synth {
            manifest,
            wav_dir,
            pack,
            limit,
            provider,
            model_inputs,
        } => synth::run(&synth::Args {
            manifest,
            wav_dir,
            pack,
            limit,
            provider,
            model_inputs,
            quiet,
        }),
        Command::Build {
            manifest,
            jobs,
            dry_run,
            json,
            pack,
            provider,
            devices,
            worker,
            workers,
            finalize,
            plan_only,
            sync_model,
        } => build::run(build::Args {
            manifest,
            jobs,
            dry_run,
            json,
            pack,
            provider,
            devices,
            worker,
            workers,
            finalize,
            plan_only,
            sync_model,
            quiet,
        }),
        Command::Validate { dir } => validate::run(&dir),
        Command::Datasets { json, wide } => datasets::run(json, wide),
        Command::Sources { manifest, json } => sources::run(&manifest, json),
        Command::Observe { dir, queries } => observe::run(&dir, &queries),
        Command::MakeSample {
            out,
            episodes,
            side,
            test_set,
        } => make_sample::run(&out, episodes, side, test_set.as_deref()),
        Command::Audit(args) => audit::run(args, quiet),
        Command::SyncCheck {
            dataset,
            shifts,
            impulses,
            jitter_ms,
            tracks,
            jobs,
            model,
            json,
        } => sync_check::run(sync_check::Args {
            dataset,
            shifts,
            impulses,
            jitter_ms,
            tracks,
            jobs,
            model,
            json,
            quiet,
        }),
        Command::Export {
            dataset,
            format,
            out,
            jobs,
            audio_window_s,
            skip_fractional_fps,
        } => export::run(export::Args {
            dataset,
            format,
            out,
            jobs,
            audio_window_s,
            skip_fractional_fps,
            quiet,
        }),
    }
}

/// Exit 0 when the work was clean, 1 when it finished but something was skipped (each
/// reported), as every command that reads many records does. Errors are exit 2 (main).
fn clean_or_skipped(clean: bool) -> ExitCode {
    if clean {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

/// Threads when `--jobs` is not given: every core.
fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

/// The model pack a command uses: `--pack`, else the manifest's `pipeline.pack`, else the
/// embedded reference pack.
fn resolve_pack(flag: Option<std::path::PathBuf>, m: &Manifest) -> anyhow::Result<Pack> {
    Ok(match flag.or(m.pack.clone()) {
        Some(dir) => Pack::load(&dir)?,
        None => Pack::embedded()?,
    })
}

/// Writes `value` as pretty JSON (`--json`) or its human-readable text.
fn print_json_or_text<T: serde::Serialize>(
    out: &mut impl std::io::Write,
    json: bool,
    value: &T,
    text: impl FnOnce() -> String,
) -> anyhow::Result<()> {
    if json {
        serde_json::to_writer_pretty(&mut *out, value)?;
        writeln!(out)?;
    } else {
        write!(out, "{}", text())?;
    }
    Ok(())
}

/// Source records planning could not read, one line each on stderr.
fn print_unreadable<S: AsRef<str>>(lines: &[S]) {
    for l in lines {
        eprintln!("skipped while planning: {}", l.as_ref());
    }
}

/// Stderr lines for the plan's warnings (written, but not as the source holds it); true
/// when there are none.
fn print_warnings(p: &openx_sound::pipeline::plan::Plan) -> bool {
    print_warning_lines(&p.warnings())
}

/// Stderr lines for `warnings`; true when none of them lost anything. A line that loses
/// nothing (a column kept under another name, a manifest rate the registry disagrees with)
/// is printed as a note and leaves the exit code 0, so `build && validate` goes on.
fn print_warning_lines(warnings: &[String]) -> bool {
    let mut clean = true;
    for l in warnings {
        if openx_sound::pipeline::plan::loses_nothing(l) {
            eprintln!("note: {l}");
        } else {
            eprintln!("warning: {l}");
            clean = false;
        }
    }
    clean
}

/// ", N unreadable while planning" for a summary line, or nothing. N counts the lines:
/// a record each, or a shard file's problem (missing, truncated, short of records).
fn unreadable_note(n: usize) -> String {
    match n {
        0 => String::new(),
        n => format!(", {n} unreadable while planning"),
    }
}

/// "1 shard", "7 shards".
fn counted(n: u64, what: &str) -> String {
    format!("{n} {what}{}", if n == 1 { "" } else { "s" })
}

/// Said when planning starts reading records: for each remote dataset, what planning reads
/// of it (the small features past the frames, or every byte and how much that is).
pub(crate) fn remote_planning_notes(
    m: &openx_sound::manifest::Manifest,
    bar: &openx_sound::pipeline::progress::Progress,
) {
    use openx_sound::source::{remote, tfds};
    for spec in m.datasets.iter().filter(|d| remote::is_remote(&d.path)) {
        let Ok(build) = tfds::Build::open(&spec.path) else {
            continue;
        };
        let bytes: Option<u64> = build
            .splits
            .iter()
            .filter(|s| spec.splits.is_empty() || spec.splits.contains(&s.name))
            .map(|s| s.num_bytes)
            .sum();
        let size = match bytes {
            None => "size not published".to_string(),
            Some(b) if b >= 1_000_000_000 => format!("about {:.1} GB", b as f64 / 1e9),
            Some(b) => format!("about {:.1} MB", b as f64 / 1e6),
        };
        let skim = m.pipeline.planning != Some(openx_sound::manifest::Planning::Full);
        match openx_sound::pipeline::records::Skim::new(&build.schema) {
            Ok(_) if skim => {
                bar.note(&format!(
                    "planning reads the small features of each selected record of {} from {} (step counts, identities, instructions) and skips its frames; the build reads the whole records ({size}) once",
                    build.name,
                    spec.path.display()
                ));
                continue;
            }
            Err(why) if skim => bar.note(&format!(
                "{}: every byte of each record is read while planning: {why}",
                build.name
            )),
            _ => {}
        }
        let reuse = if std::env::var_os(remote::CACHE_ENV).is_some() {
            format!("the build then reads the copies in {}", remote::CACHE_ENV)
        } else {
            format!(
                "set {}=DIR so the build reads that copy instead of downloading again",
                remote::CACHE_ENV
            )
        };
        bar.note(&format!(
            "planning reads every selected record of {} from {} ({size}): step counts, identities and hashes are in the records; {reuse}",
            build.name,
            spec.path.display()
        ));
    }
}

/// After planning: for each dataset planned past its frames, how much planning read.
pub(crate) fn planning_read_notes(p: &openx_sound::pipeline::plan::Plan, quiet: bool) {
    for d in p.datasets.iter().filter(|d| d.read.skimmed && !quiet) {
        eprintln!("{}: {}", d.name, d.read.line(d.available));
    }
}
