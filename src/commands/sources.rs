//! `openx-sound sources`: what a manifest needs fetched from the OXE bucket, with the commands.

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;

use openx_sound::manifest::Manifest;

/// Exit 0 when every dataset is on disk, 1 when some must still be fetched.
pub fn run(manifest: &Path, json: bool) -> anyhow::Result<ExitCode> {
    let m = Manifest::load(manifest)?;
    let all = openx_sound::fetch::sources(&m);
    let mut out = std::io::stdout().lock();
    let t = openx_sound::fetch::totals(&all);
    if json {
        serde_json::to_writer_pretty(
            &mut out,
            &serde_json::json!({ "datasets": all, "total": t }),
        )?;
        writeln!(out)?;
    } else {
        for d in &all {
            write!(out, "{}", d.to_text())?;
        }
        writeln!(out, "{}", openx_sound::fetch::totals_line(&all))?;
        writeln!(
            out,
            "{} of {}: {} on disk, {} read in place from object storage, {} missing{}",
            t.on_disk + t.read_in_place,
            super::counted(all.len() as u64, "dataset"),
            t.on_disk,
            t.read_in_place,
            t.missing,
            if t.missing > 0 {
                "; run the commands of each missing dataset, then `openx-sound plan`"
            } else {
                ""
            }
        )?;
    }
    Ok(super::clean_or_skipped(all.iter().all(|d| d.present)))
}
