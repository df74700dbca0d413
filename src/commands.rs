//! Command implementations: glue between the CLI definitions and the library.

use std::io::Write as _;
use std::process::ExitCode;

use crate::cli::{Cli, Command};
use openx_sound::pipeline::{build, cache, plan, progress::Progress, run};
use openx_sound::sink::wav;
use openx_sound::transform::{pack::Pack, synth::Synth};
use openx_sound::{inspect, sample, source::tfds, Error};

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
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
            print_json_or_text(&mut out, json, &report, || report.to_text())?;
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
            let p = plan::plan(&m, default_jobs(), || bar.inc())?;
            bar.finish();
            print_json_or_text(&mut out, json, &p, || p.to_text())?;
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
            let p = plan::plan(&m, default_jobs(), || bar.inc())?;
            bar.finish();
            let unreadable: Vec<&String> = p.datasets.iter().flat_map(|d| &d.skipped).collect();
            print_unreadable(&unreadable);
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
                "unreadable": unreadable,
                "stage_seconds": synth.times,
            });
            let mut bytes = serde_json::to_vec_pretty(&summary)?;
            bytes.push(b'\n');
            openx_sound::sink::atomic::write(&wav_dir.join("synth.json"), &bytes)
                .map_err(|e| Error::io(e, "cannot write synth.json", &wav_dir))?;
            writeln!(
                out,
                "{} episodes -> {} ({} skipped{}), pack {}",
                total,
                wav_dir.display(),
                skipped,
                unreadable_note(unreadable.len()),
                synth.pack.label()
            )?;
            Ok(if skipped > 0 || !unreadable.is_empty() {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Build {
            manifest,
            jobs,
            dry_run,
            json,
            pack,
            provider,
            worker,
            workers,
            finalize,
            plan_only,
        } => {
            let m = openx_sound::manifest::Manifest::load(&manifest)?;
            let jobs = jobs.unwrap_or_else(default_jobs).max(1);
            // Loading ONNX Runtime (dlopen, hashing the library) overlaps planning; a failure
            // here is reported again, with context, when the workers open their sessions.
            let warm = (!dry_run && !finalize && !plan_only).then(|| {
                std::thread::spawn(move || {
                    let _ = openx_sound::transform::runtime::environment(provider);
                })
            });
            let bar = Progress::new("planning", None, cli.quiet);
            let planning_started = std::time::Instant::now();
            // A dry run shows what the sources hold now: always planned from the records.
            let (p, fresh_key) = if dry_run {
                (plan::plan(&m, jobs, || bar.inc())?, None)
            } else {
                cache::plan(&m, jobs, || bar.inc())?
            };
            bar.finish();
            let planning_s = planning_started.elapsed().as_secs_f64();
            let cached = !p.records_hashed;
            if let Some(w) = warm {
                let _ = w.join();
            }
            // Records no episode can come from: the plan lists them; the build or finalize
            // that writes dataset.json records them there and exits 1, as for skipped episodes.
            let unreadable: Vec<&String> = p.datasets.iter().flat_map(|d| &d.skipped).collect();
            if dry_run {
                print_json_or_text(&mut out, json, &p, || p.to_text())?;
                return Ok(if unreadable.is_empty() {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(1)
                });
            }
            let pack = match pack.or(m.pack.clone()) {
                Some(dir) => Pack::load(&dir)?,
                None => Pack::embedded()?,
            };
            if !finalize {
                build::claim(&p, &pack, provider)?;
                if let Some(key) = &fresh_key {
                    cache::save(&p, key).map_err(|e| {
                        Error::io(e, "cannot write the plan cache", cache::path(&p.output))
                    })?;
                    // The run goes on reading its units from the planning temp file: the
                    // same lines the cache now holds, checked when they were read back.
                }
            }
            if plan_only {
                print_unreadable(&unreadable);
                writeln!(
                    out,
                    "{}: plan of {} in {} {} {}{}",
                    p.output.display(),
                    counted(p.unit_count() as u64, "episode"),
                    counted(p.shards.len() as u64, "shard"),
                    if fresh_key.is_some() {
                        "saved to"
                    } else {
                        "already in"
                    },
                    cache::CACHE_FILE,
                    unreadable_note(unreadable.len())
                )?;
                // Exit 0: the plan is saved and the build can go on (a cluster's next job
                // waits on this one); the build that finalizes exits 1 for these records.
                return Ok(ExitCode::SUCCESS);
            }
            if finalize {
                let progress = openx_sound::pipeline::progress::BuildProgress::new(cli.quiet);
                let d = build::finalize(&p, &pack, jobs, &progress)?;
                progress.finish();
                openx_sound::report::write(&p.output)?;
                print_unreadable(&d.unreadable);
                writeln!(
                    out,
                    "finalized {}: {} shards, {} episodes, {} skipped{}",
                    p.output.display(),
                    d.shards,
                    d.episodes,
                    d.skipped.len(),
                    unreadable_note(d.unreadable.len())
                )?;
                return Ok(if d.skipped.is_empty() && d.unreadable.is_empty() {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(1)
                });
            }
            let share = build::worker_share(worker, workers, &|k| std::env::var(k).ok())?;
            let progress = openx_sound::pipeline::progress::BuildProgress::new(cli.quiet);
            let opts = build::BuildOptions {
                jobs,
                worker: share,
                provider,
                planning: (planning_s, cached),
            };
            let outcome = build::build(&p, pack, &opts, &progress)?;
            progress.finish();
            if let (Some((me, of)), 0) = (share, outcome.share_shards) {
                // Not an error (an array may be sized before the plan is known), but an idle
                // machine the user is paying for.
                eprintln!(
                    "worker {me} of {of} has no shards to build: the plan has {} for {of} workers (use at most {} workers, or a smaller pipeline.shard_mb)",
                    counted(outcome.plan_shards as u64, "shard"),
                    outcome.plan_shards
                );
            }
            for s in &outcome.skipped {
                eprintln!(
                    "skipped episode {} ({}): {}",
                    s.episode_index, s.identity, s.reason
                );
            }
            if !outcome.skipped_earlier.is_empty() {
                eprintln!(
                    "{} in the kept shards were skipped by an earlier run (listed in {}; a rerun keeps finished shards as they are)",
                    counted(outcome.skipped_earlier.len() as u64, "episode"),
                    if outcome.finalized {
                        "dataset.json"
                    } else {
                        "the shard receipts"
                    }
                );
            }
            print_unreadable(&outcome.unreadable);
            writeln!(
                out,
                "{}: {} built, {} kept, {} written, {} skipped{}{}{}",
                outcome.output.display(),
                counted(outcome.shards_built as u64, "shard"),
                outcome.shards_kept,
                counted(outcome.episodes_written, "episode"),
                outcome.skipped.len(),
                match outcome.skipped_earlier.len() {
                    0 => String::new(),
                    n => format!(" ({n} more skipped earlier)"),
                },
                unreadable_note(outcome.unreadable.len()),
                if outcome.finalized {
                    ", dataset.json written"
                } else {
                    " (worker share; run --finalize when all workers are done)"
                }
            )?;
            Ok(
                if outcome.skipped.is_empty()
                    && outcome.skipped_earlier.is_empty()
                    && outcome.unreadable.is_empty()
                {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(1)
                },
            )
        }
        Command::Validate { dir } => {
            let problems = openx_sound::loader::validate(&dir);
            for p in &problems {
                writeln!(out, "{p}")?;
            }
            if problems.is_empty() {
                writeln!(out, "{}: valid", dir.display())?;
                Ok(ExitCode::SUCCESS)
            } else {
                writeln!(out, "{}: {} problems", dir.display(), problems.len())?;
                Ok(ExitCode::from(2))
            }
        }
        Command::Observe { dir, queries } => {
            let ds = openx_sound::loader::Dataset::open(&dir)?;
            let qs: Vec<serde_json::Value> = serde_json::from_slice(
                &std::fs::read(&queries)
                    .map_err(|e| Error::io(e, "cannot read queries", &queries))?,
            )?;
            let mut cache: std::collections::BTreeMap<u64, openx_sound::loader::EpisodeData> =
                Default::default();
            for q in qs {
                let index = q["episode"].as_u64().unwrap_or(0);
                let e = match cache.entry(index) {
                    std::collections::btree_map::Entry::Occupied(o) => o.into_mut(),
                    std::collections::btree_map::Entry::Vacant(v) => v.insert(ds.episode(index)?),
                };
                let get = |k: &str| q.get(k).and_then(|v| v.as_u64());
                let query = openx_sound::loader::Query {
                    t_k: get("t_k").unwrap_or(0),
                    tau_sys: get("tau_sys").unwrap_or(0),
                    t_win: q
                        .get("t_win")
                        .and_then(|v| {
                            v.as_str()
                                .map(str::to_string)
                                .or_else(|| v.as_f64().map(|f| f.to_string()))
                        })
                        .unwrap_or_else(|| "4".into())
                        .parse()
                        .map_err(Error::Invalid)?,
                    prev_t_k: get("prev_t_k"),
                    next_t_k: get("next_t_k"),
                    packet: get("packet").unwrap_or(640) as usize,
                    horizon: get("horizon").unwrap_or(32) as usize,
                    state_column: None,
                    action_column: None,
                    augment: None,
                };
                let o = e.observation(&query);
                let frames: Vec<serde_json::Value> = o
                    .frames
                    .iter()
                    .map(|(k, b)| {
                        serde_json::json!([
                            k,
                            hex::encode(<sha2::Sha256 as sha2::Digest>::digest(b))
                        ])
                    })
                    .collect();
                // Arrays as sha256 of their little-endian float32 bytes: bit-exact, and small.
                let digest = |v: &mut dyn Iterator<Item = f32>| {
                    let bytes: Vec<u8> = v.flat_map(f32::to_le_bytes).collect();
                    serde_json::json!({"len": bytes.len() / 4, "sha256": hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes))})
                };
                let line = serde_json::json!({
                    "episode": e.entry.episode_index, "t_k": o.t_k, "tbar": o.tbar, "frames": frames, "state": o.state,
                    "instruction": o.instruction, "packet_samples": o.packet_samples, "action_valid": o.action_valid,
                    "audio_window": digest(&mut o.audio_window.iter().copied()),
                    "packets": digest(&mut o.packets.iter().flatten().copied()),
                    "future_audio": digest(&mut o.future_audio.iter().copied()),
                    "actions": digest(&mut o.actions.iter().flatten().copied()),
                });
                writeln!(out, "{line}")?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::MakeSample {
            out: dir,
            episodes,
            side,
        } => {
            match episodes {
                Some(n) => sample::write_synthetic_sized(&dir, n, side)?,
                None => sample::write(&dir)?,
            }
            writeln!(
                out,
                "wrote {}",
                dir.join(sample::NAME).join(sample::VERSION).display()
            )?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Threads when `--jobs` is not given: every core.
fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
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
