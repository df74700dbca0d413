//! `openx-sound dump`: every episode's decoded values as JSON lines, for TFDS cross-checks.

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

use openx_sound::{inspect, source::tfds};

/// Exit 1 when an episode could not be decoded (each reported on stderr).
pub fn run(path: &Path, splits: &[String]) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    let mut skipped = false;
    for dir in tfds::discover(path)? {
        let build = tfds::Build::open(&dir)?;
        for item in tfds::RecordStream::new(&build, splits)? {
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
    Ok(super::clean_or_skipped(!skipped))
}
