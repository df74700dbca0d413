//! `openx-sound validate`: every problem of a built dataset, one per line.

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

/// Exit 2 when the dataset has any problem: a damaged dataset is an error, not a skip.
pub fn run(dir: &Path) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    let problems = openx_sound::sink::validate::validate(dir);
    for p in &problems {
        writeln!(out, "{p}")?;
    }
    if problems.is_empty() {
        writeln!(out, "{}: valid", dir.display())?;
        Ok(ExitCode::SUCCESS)
    } else {
        let n = super::counted(problems.len() as u64, "problem");
        writeln!(out, "{}: {n}", dir.display())?;
        Ok(ExitCode::from(2))
    }
}
