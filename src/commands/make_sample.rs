//! `openx-sound make-sample`: the embedded sample, or a larger synthetic set of its scenes.

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

use openx_sound::sample;

pub fn run(dir: &Path, episodes: Option<usize>, side: u32) -> anyhow::Result<ExitCode> {
    match episodes {
        Some(n) => sample::write_synthetic_sized(dir, n, side)?,
        None => sample::write(dir)?,
    }
    writeln!(
        std::io::stdout().lock(),
        "wrote {}",
        dir.join(sample::NAME).join(sample::VERSION).display()
    )?;
    Ok(ExitCode::SUCCESS)
}
