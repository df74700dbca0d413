//! `openx-sound build`, in four phases a reader can follow top to bottom in [`build`]:
//!
//! 1. **claim** ([`claim`]): the output records what it is a build of (`build.json`: plan
//!    hash, manifest and pack hashes, provider and runtime). A rerun with anything different
//!    is refused, never mixed.
//! 2. **survey** ([`survey`]): a shard is finished when its receipt exists and both files
//!    match the receipt's sha256; finished shards are kept, partial files removed, and
//!    anything else is rebuilt from scratch.
//! 3. **run** ([`write`]): tasks of one batch each (consecutive episodes of one shard, at most
//!    the pack's batch size), a pure function of the plan, so output bytes do not depend on
//!    `--jobs`; one ordered writer seals each shard with its receipt. Files appear under
//!    their final names only when complete, so a kill at any point leaves a resumable state.
//! 4. **finalize** ([`finalize`]): every receipt checked, then dataset.json and the report.
//!
//! `--worker I --workers N` builds only shards with `ordinal % N == I` ([`share`]) and skips
//! finalize, so N workers + `--finalize` equal one process.

mod claim;
mod events;
mod finalize;
mod share;
mod survey;
mod write;

use std::path::PathBuf;
use std::time::Instant;

use crate::error::{Error, Result};
use crate::pipeline::plan::{Plan, ShardPlan};
use crate::report::RunFigures;
use crate::sink::dataset::{self, SkippedEntry};
use crate::transform::pack::{Pack, Provider};
use crate::transform::synth::StageTimes;

pub use claim::{check_output, claim, identity, OUTPUT_REVISION};
pub use events::{Progress, Work};
pub use finalize::{finalize, provenance, Finalized};
pub use share::worker_share;

#[derive(Debug, Clone)]
pub struct BuildOptions {
    pub jobs: usize,
    /// `(worker, workers)`: build only this worker's share and do not finalize.
    pub worker: Option<(usize, usize)>,
    pub provider: Provider,
    /// GPUs for `--provider cuda`: worker k opens its sessions on `devices[k % len]`
    /// (empty: every worker on the provider's default device).
    pub devices: Vec<u32>,
    /// How the plan was made, for the run's figures: wall seconds, and whether it was read
    /// from the plan cache instead of the records.
    pub planning: (f64, bool),
}

/// Per-stage wall time summed over workers, plus counts, for the report.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BuildTimes {
    pub read_decode_s: f64,
    pub frame_prep_s: f64,
    pub synth: StageTimes,
    pub write_s: f64,
    pub wall_s: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct BuildOutcome {
    pub output: PathBuf,
    pub shards_built: usize,
    pub shards_kept: usize,
    pub episodes_written: u64,
    /// Episodes this run skipped.
    pub skipped: Vec<SkippedEntry>,
    /// Episodes an earlier run skipped in the shards this run kept: still missing from the
    /// dataset, so a rerun of a build with skips is not clean either.
    pub skipped_earlier: Vec<SkippedEntry>,
    /// Source records planning could not read (when this run finalized; a worker leaves
    /// them to finalize, which reports them once for the whole build).
    pub unreadable: Vec<String>,
    /// Every dataset's warnings, each led by its name: dataset.json's when this run
    /// finalized (frames cut short counted as written), else the plan's.
    pub warnings: Vec<String>,
    pub finalized: bool,
    /// Shards in this process's share, and in the whole plan: a worker of more workers than
    /// shards has none.
    pub share_shards: usize,
    pub plan_shards: usize,
    pub times: BuildTimes,
}

/// Builds this process's share of the plan's shards; finalizes unless it is one of several
/// workers.
pub fn build(
    plan: &Plan,
    pack: Pack,
    opts: &BuildOptions,
    progress: &dyn Progress,
) -> Result<BuildOutcome> {
    let started = Instant::now();
    let out = plan.output.clone();
    // 1. Claim: the tree holds this build, or is refused.
    let id = identity(plan, &pack, opts.provider)?;
    claim::claim_output(plan, &id)?;
    let (me, of) = opts.worker.unwrap_or((0, 1));
    share::check_share(Some((me, of)))?;
    // Held to the end: a second build of this plan and share waits, then keeps it all.
    let _lock = claim::lock_share(&out, (me, of), &|p| progress.waiting(p))?;
    let mine: Vec<&ShardPlan> = plan
        .shards
        .iter()
        .filter(|s| s.ordinal % of == me)
        .collect();
    // 2. Survey: what earlier runs finished, and what killed ones left half-written.
    if opts.worker.is_none_or(|(_, n)| n == 1) {
        survey::remove_top_partials(&out)?;
    }
    let found = survey::survey(plan, &id.plan_hash, &mine, opts.jobs, progress)?;
    progress.begin(
        survey::work_of(plan, &mine),
        survey::work_of(plan, &found.kept),
    );
    // 3. Run: the rest, through the ordered writer.
    let ran = write::run_shards(plan, &pack, opts, &found.todo, &id.plan_hash, me, progress)?;
    let mut times = ran.times.clone();
    times.wall_s = started.elapsed().as_secs_f64();
    if !found.todo.is_empty() {
        let figures = run_figures(plan, opts, &found.todo, &ran, &times, (me, of));
        crate::paths::create_dirs(out.join("reports"))
            .map_err(|e| Error::io(e, "cannot create the reports folder", &out))?;
        dataset::write_json(&out.join(crate::report::run_figures_path(me)), &figures)?;
    }
    // 4. Finalize, unless other workers share the tree.
    let finalized = opts.worker.is_none_or(|(_, n)| n == 1);
    let (mut unreadable, mut warnings) = (Vec::new(), plan.warnings());
    if finalized {
        // Every shard was hashed by this process, kept ones on resume and new ones while
        // written: reading them all again would be a serial pass over the whole output.
        let f = finalize::finalize_verified(plan, &pack, true, opts.jobs, &())?;
        (unreadable, warnings) = (f.unreadable, f.warnings);
        crate::report::write(&out)?;
    }
    Ok(BuildOutcome {
        unreadable,
        warnings,
        share_shards: mine.len(),
        plan_shards: plan.shards.len(),
        output: out,
        shards_built: found.todo.len(),
        shards_kept: found.kept.len(),
        episodes_written: ran.written,
        skipped: ran.skipped,
        skipped_earlier: found.skipped_earlier,
        finalized,
        times,
    })
}

/// This run's figures for `reports/`: work done, stage times, CPU, memory and runtime.
fn run_figures(
    plan: &Plan,
    opts: &BuildOptions,
    built: &[&ShardPlan],
    ran: &write::Ran,
    times: &BuildTimes,
    (me, of): (usize, usize),
) -> RunFigures {
    let (steps, audio_seconds) = write::built_totals(&plan.output, plan, built);
    let runtime = crate::transform::runtime::environment(opts.provider)
        .map(|(_, r)| r.clone())
        .ok();
    let cpu = crate::measure::process_cpu_s();
    RunFigures {
        worker: me,
        workers: of,
        jobs: ran.jobs,
        episodes: ran.written,
        steps,
        audio_seconds,
        wall_s: times.wall_s,
        read_decode_s: times.read_decode_s,
        frame_prep_s: times.frame_prep_s,
        inputs_s: times.synth.inputs_s,
        model_s: times.synth.model_s,
        assemble_s: times.synth.assemble_s,
        align_s: times.synth.align_s,
        sync_check_s: times.synth.sync_s,
        write_s: times.write_s,
        model_work: ran.model.clone(),
        batches: times.synth.batches,
        batch_fill: if times.synth.batch_slots == 0 {
            0.0
        } else {
            times.synth.batch_windows as f64 / times.synth.batch_slots as f64
        },
        user_s: cpu.0,
        sys_s: cpu.1,
        planning_s: opts.planning.0,
        plan_from_cache: opts.planning.1,
        peak_rss_mb: crate::measure::peak_rss_mb(),
        provider: format!("{:?}", opts.provider).to_lowercase(),
        runtime_library: runtime
            .as_ref()
            // By file name (it carries the version) and sha256: no local path published.
            .map(|r| {
                r.library
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
            })
            .unwrap_or_default(),
        runtime_sha256: runtime.map(|r| r.library_sha256).unwrap_or_default(),
    }
}
