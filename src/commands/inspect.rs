//! `openx-sound inspect`: what a TFDS/RLDS download holds.

use std::path::Path;
use std::process::ExitCode;

use openx_sound::inspect;
use openx_sound::pipeline::progress::Progress;
use openx_sound::time::Rate;

/// Exit 1 when any build has problems (blank cameras, unreadable records...).
pub fn run(
    path: &Path,
    json: bool,
    control_hz: Option<Rate>,
    max_episodes: Option<u64>,
    quiet: bool,
) -> anyhow::Result<ExitCode> {
    if path.join("dataset.json").is_file() && path.join("build.json").is_file() {
        anyhow::bail!(
            "{} is an openx-sound dataset, not a TFDS build: `openx-sound validate` checks it",
            path.display()
        );
    }
    let bar = Progress::new("episodes", None, quiet);
    let report = inspect::inspect(path, control_hz, max_episodes, || bar.inc())?;
    bar.finish();
    super::print_json_or_text(&mut std::io::stdout().lock(), json, &report, || {
        report.to_text()
    })?;
    let problems = report.builds.iter().any(|b| !b.problems.is_empty());
    Ok(super::clean_or_skipped(!problems))
}
