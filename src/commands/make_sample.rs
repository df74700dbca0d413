//! `openx-sound make-sample`: the embedded sample, a larger synthetic set of its scenes, or a generated test set.

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

use openx_sound::sample;

pub fn run(
    dir: &Path,
    episodes: Option<usize>,
    side: u32,
    test_set: Option<&str>,
) -> anyhow::Result<ExitCode> {
    let name = match (test_set, episodes) {
        (Some(name), _) => {
            sample::write_fixture(dir, name)?;
            name
        }
        (None, Some(n)) => {
            sample::write_synthetic_sized(dir, n, side)?;
            sample::NAME
        }
        (None, None) => {
            sample::write(dir)?;
            sample::NAME
        }
    };
    writeln!(
        std::io::stdout().lock(),
        "wrote {}",
        dir.join(name).join(sample::VERSION).display()
    )?;
    Ok(ExitCode::SUCCESS)
}
