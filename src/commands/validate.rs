//! `openx-sound validate`: every problem of a built dataset, one per line.

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

/// Exit 2 when the dataset has any problem: a damaged dataset is an error, not a skip.
pub fn run(dir: &Path) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    let (problems, c) = openx_sound::sink::validate::check(dir);
    for p in &problems {
        writeln!(out, "{p}")?;
    }
    if problems.is_empty() {
        writeln!(
            out,
            "{}: valid: {} (sha256, size, rows, schema), {} read back ({} steps, {} audio samples) against dataset.json and the time rules",
            dir.display(),
            super::counted(c.shards as u64, "shard"),
            super::counted(c.episodes, "episode"),
            c.steps,
            c.samples
        )?;
        Ok(ExitCode::SUCCESS)
    } else {
        let n = super::counted(problems.len() as u64, "problem");
        writeln!(out, "{}: {n}", dir.display())?;
        Ok(ExitCode::from(2))
    }
}
