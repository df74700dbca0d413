//! `openx-sound build`: dry run, plan-only, a worker's share, a whole build, or finalize.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use openx_sound::manifest::Manifest;
use openx_sound::pipeline::phases::{self, BuildOptions, BuildOutcome};
use openx_sound::pipeline::plan::Plan;
use openx_sound::pipeline::progress::{BuildProgress, Progress};
use openx_sound::pipeline::{cache, run};
use openx_sound::transform::pack::Pack;
use openx_sound::transform::runtime::{self, Provider};
use openx_sound::Error;

use super::{counted, print_unreadable, unreadable_note};

pub struct Args {
    pub manifest: PathBuf,
    pub jobs: Option<usize>,
    pub dry_run: bool,
    pub json: bool,
    pub pack: Option<PathBuf>,
    pub provider: Provider,
    pub devices: Vec<u32>,
    pub worker: Option<usize>,
    pub workers: Option<usize>,
    pub finalize: bool,
    pub plan_only: bool,
    pub sync_model: Option<PathBuf>,
    pub quiet: bool,
}

/// Exit 1 when the build (or its finalize) finished with skipped episodes, unreadable
/// records or warnings; `--plan-only` exits 0 so a cluster's next job still runs.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if !a.devices.is_empty() && a.provider != Provider::Cuda {
        anyhow::bail!("--devices names GPUs: it needs --provider cuda");
    }
    let m = Manifest::load(&a.manifest)?;
    let jobs = a.jobs.unwrap_or_else(super::default_jobs).max(1);
    // Before planning creates the output folder and puts its temp file there: the output
    // must be this tool's to write, and the pack must load (a failed start leaves nothing).
    let pack = if a.dry_run {
        None
    } else {
        let sources: Vec<&std::path::Path> = m.datasets.iter().map(|d| d.path.as_path()).collect();
        phases::check_output(&m.output, &sources)?;
        Some(super::resolve_pack(a.pack.clone(), &m)?)
    };
    // Loading ONNX Runtime (dlopen, hashing the library) overlaps planning; a failure
    // here is reported again, with context, when the workers open their sessions.
    let provider = a.provider;
    let warm = (!a.dry_run && !a.finalize && !a.plan_only).then(|| {
        run::in_background(move || {
            let _ = runtime::environment(provider);
        })
    });
    let bar = Progress::new("planning", None, a.quiet);
    let planning_started = std::time::Instant::now();
    // A dry run shows what the sources hold now: always planned from the records.
    let planned = if a.dry_run {
        openx_sound::pipeline::plan::plan(&m, jobs, || bar.inc()).map(|p| (p, None))
    } else {
        let first = std::sync::Once::new();
        cache::plan(&m, jobs, || {
            first.call_once(|| super::remote_planning_notes(&m, &bar));
            bar.inc()
        })
    };
    bar.finish();
    let planning_s = planning_started.elapsed().as_secs_f64();
    // Joined before any error returns: exiting while the runtime is still loading on that
    // thread crashed its teardown (SIGSEGV/SIGABRT in 2-3 of 40 failed plans).
    if let Some(w) = warm {
        let _ = w.join();
    }
    let (p, fresh_key) = planned?;
    super::planning_read_notes(&p, a.quiet);
    let planning = (planning_s, !p.records_hashed);
    if a.dry_run {
        super::print_json_or_text(&mut std::io::stdout().lock(), a.json, &p, || p.to_text())?;
        if !a.json {
            let pack = super::resolve_pack(a.pack.clone(), &m)?;
            print!(
                "{}",
                openx_sound::pipeline::cost::estimate(&p, &pack).to_text()
            );
        }
        // Records no episode can come from: listed in the plan, exit 1 as for skips.
        let clean = super::print_warnings(&p);
        return Ok(super::clean_or_skipped(unreadable(&p).is_empty() && clean));
    }
    let pack = match pack {
        Some(p) => p,
        None => super::resolve_pack(a.pack.clone(), &m)?,
    };
    // A GPU that cannot take the pack must fail before the claim pins the provider: a
    // user who then falls back to the CPU would otherwise be refused the folder.
    if a.provider == Provider::Cuda && !a.finalize && !a.plan_only {
        let devices: Vec<Option<u32>> = if a.devices.is_empty() {
            vec![None]
        } else {
            a.devices.iter().copied().map(Some).collect()
        };
        for d in devices {
            openx_sound::transform::synth::Synth::load_on(pack.clone(), a.provider, d)?;
        }
    }
    // Loaded before any work or claim, so a bad model is refused before the tree is touched.
    let sync_model = match &a.sync_model {
        Some(dir) => Some(openx_sound::transform::sync_model::SyncModel::load(dir)?),
        None => None,
    };
    if !a.finalize {
        phases::claim(&p, &pack, a.provider)?;
        if let Some(key) = &fresh_key {
            cache::save(&p, key)
                .map_err(|e| Error::io(e, "cannot write the plan cache", cache::path(&p.output)))?;
            // The run goes on reading its units from the planning temp file: the same
            // lines the cache now holds, checked when they were read back.
        }
    }
    if a.plan_only {
        return plan_only(&p, fresh_key.is_some());
    }
    if a.finalize {
        let code = finalize(&p, &pack, jobs, a.quiet)?;
        if !second_opinion(&p.output, sync_model, jobs, a.quiet)? {
            return Ok(ExitCode::from(1));
        }
        return Ok(code);
    }
    let share = phases::worker_share(a.worker, a.workers, &|k| std::env::var(k).ok())?;
    let jobs = sized_jobs(a.jobs, &pack, a.quiet)?;
    let notice = phases::provenance(&pack).notice();
    let progress = BuildProgress::new(a.quiet);
    let opts = BuildOptions {
        jobs,
        worker: share,
        provider: a.provider,
        devices: a.devices.clone(),
        planning,
    };
    let outcome = phases::build(&p, pack, &opts, &progress)?;
    progress.finish();
    let clean = super::print_warning_lines(&outcome.warnings);
    let done = report_outcome(&outcome, share)?;
    let judged = !outcome.finalized || second_opinion(&outcome.output, sync_model, jobs, a.quiet)?;
    if let Some(n) = notice {
        eprintln!("note: {n}");
    }
    Ok(super::clean_or_skipped(done && clean && judged))
}

/// Workers sized by memory: an explicit --jobs that does not fit is refused here, before any
/// work; the default is the most that fit, at most every core. Says what it chose and why.
fn sized_jobs(requested: Option<usize>, pack: &Pack, quiet: bool) -> anyhow::Result<usize> {
    use openx_sound::pipeline::resources;
    let need = resources::need(pack);
    let (jobs, why) = resources::choose_jobs(requested, &need, &resources::machine())?;
    if !quiet {
        eprintln!("build: --jobs {jobs}: {why}");
    }
    Ok(jobs)
}

/// `--sync-model`: the model on every episode of the finalized dataset at `out`, written to
/// sync-model.json, and the report written again with it.
fn second_opinion(
    out: &std::path::Path,
    model: Option<openx_sound::transform::sync_model::SyncModel>,
    jobs: usize,
    quiet: bool,
) -> anyhow::Result<bool> {
    let Some(mut model) = model else {
        return Ok(true);
    };
    let bar = openx_sound::pipeline::progress::Progress::new("sync model", None, quiet);
    let r = openx_sound::audit::detector::second_opinion(out, &mut model, jobs, &|| bar.inc())?;
    bar.finish();
    openx_sound::sink::dataset::write_json(&out.join(openx_sound::report::SYNC_MODEL_FILE), &r)?;
    openx_sound::report::write(out)?;
    let failed = r.failed();
    if failed > 0 {
        eprintln!(
            "warning: the sync model gave no offset for {failed} episodes (sync-model.json says why for each)"
        );
    }
    Ok(failed == 0)
}

/// The source records planning could not read, every dataset's.
fn unreadable(p: &Plan) -> Vec<&String> {
    p.datasets.iter().flat_map(|d| &d.skipped).collect()
}

/// `--plan-only`: the plan is saved (or was already); exit 0, since the build that
/// finalizes reports unreadable records and exits 1 for them.
fn plan_only(p: &Plan, saved_now: bool) -> anyhow::Result<ExitCode> {
    let unreadable = unreadable(p);
    print_unreadable(&unreadable);
    super::print_warnings(p);
    writeln!(
        std::io::stdout().lock(),
        "{}: plan of {} in {} {} {}{}",
        p.output.display(),
        counted(p.unit_count() as u64, "episode"),
        counted(p.shards.len() as u64, "shard"),
        if saved_now { "saved to" } else { "already in" },
        cache::CACHE_FILE,
        unreadable_note(unreadable.len())
    )?;
    Ok(ExitCode::SUCCESS)
}

/// `--finalize`: verify every worker's shards, write dataset.json and the report.
fn finalize(p: &Plan, pack: &Pack, jobs: usize, quiet: bool) -> anyhow::Result<ExitCode> {
    let progress = BuildProgress::new(quiet);
    let d = phases::finalize(p, pack, jobs, &progress)?;
    progress.finish();
    openx_sound::report::write(&p.output)?;
    print_unreadable(&d.unreadable);
    writeln!(
        std::io::stdout().lock(),
        "finalized {}: {} shards, {} episodes, {} skipped{}",
        p.output.display(),
        d.shards,
        d.episodes,
        d.skipped.len(),
        unreadable_note(d.unreadable.len())
    )?;
    let clean = super::print_warning_lines(&d.warnings);
    if let Some(n) = d.model.notice() {
        eprintln!("note: {n}");
    }
    Ok(super::clean_or_skipped(
        d.skipped.is_empty() && d.unreadable.is_empty() && clean,
    ))
}

/// Stderr lines for what was skipped, then the one-line summary on stdout; true when
/// nothing was skipped.
fn report_outcome(o: &BuildOutcome, share: Option<(usize, usize)>) -> anyhow::Result<bool> {
    if let (Some((me, of)), 0) = (share, o.share_shards) {
        // Not an error (an array may be sized before the plan is known), but an idle
        // machine the user is paying for.
        eprintln!(
            "worker {me} of {of} has no shards to build: the plan has {} for {of} workers (use at most {} workers, or a smaller pipeline.shard_mb)",
            counted(o.plan_shards as u64, "shard"),
            o.plan_shards
        );
    }
    for s in &o.skipped {
        eprintln!(
            "skipped episode {} ({}): {}",
            s.episode_index, s.identity, s.reason
        );
    }
    if !o.skipped_earlier.is_empty() {
        eprintln!(
            "{} in the kept shards were skipped by an earlier run (listed in {}; a rerun keeps finished shards as they are)",
            counted(o.skipped_earlier.len() as u64, "episode"),
            if o.finalized {
                "dataset.json"
            } else {
                "the shard receipts"
            }
        );
    }
    print_unreadable(&o.unreadable);
    writeln!(
        std::io::stdout().lock(),
        "{}: {} built, {} kept, {} written, {} skipped{}{}{}",
        o.output.display(),
        counted(o.shards_built as u64, "shard"),
        o.shards_kept,
        counted(o.episodes_written, "episode"),
        o.skipped.len(),
        match o.skipped_earlier.len() {
            0 => String::new(),
            n => format!(" ({n} more skipped earlier)"),
        },
        unreadable_note(o.unreadable.len()),
        if o.finalized {
            ", dataset.json written"
        } else {
            " (worker share; run --finalize when all workers are done)"
        }
    )?;
    Ok(o.skipped.is_empty() && o.skipped_earlier.is_empty() && o.unreadable.is_empty())
}
