//! `openx-sound sync-check`: the automatic sync check measured as a detector.

use std::path::PathBuf;
use std::process::ExitCode;

use openx_sound::audit::detector::{self, DetectorOptions, Tracks};
use openx_sound::pipeline::progress::Progress;

pub struct Args {
    pub dataset: PathBuf,
    pub shifts: String,
    pub impulses: Option<PathBuf>,
    pub jitter_ms: f64,
    pub tracks: Option<PathBuf>,
    pub jobs: Option<usize>,
    pub model: Option<PathBuf>,
    pub json: bool,
    pub quiet: bool,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let shifts = detector::parse_shifts(&a.shifts).map_err(anyhow::Error::msg)?;
    let opts = DetectorOptions {
        dataset: a.dataset,
        shifts,
        tracks: match (a.impulses, a.tracks) {
            (Some(events), _) => Tracks::Impulses {
                events,
                jitter_ms: a.jitter_ms,
            },
            (None, Some(dir)) => Tracks::Files { dir },
            (None, None) => Tracks::Built,
        },
        jobs: a.jobs.unwrap_or_else(super::default_jobs).max(1),
        model: a.model,
    };
    let bar = Progress::new("episodes", None, a.quiet);
    let report = detector::run(&opts, &|| bar.inc())?;
    bar.finish();
    super::print_json_or_text(&mut std::io::stdout().lock(), a.json, &report, || {
        report.to_text()
    })?;
    // Episodes the sync model failed on were judged by the check alone: not a clean run.
    let failed = report.model.as_ref().map_or(0, |m| m.failed());
    if failed > 0 {
        eprintln!("warning: the sync model gave no offset for {failed} episodes (their reasons are above)");
    }
    Ok(super::clean_or_skipped(failed == 0))
}
