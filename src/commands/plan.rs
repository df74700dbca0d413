//! `openx-sound plan`: the ordered episodes a manifest resolves to.

use std::path::Path;
use std::process::ExitCode;

use openx_sound::manifest::Manifest;
use openx_sound::pipeline::{plan, progress::Progress};

/// Exit 1 when planning could not read some records, or warned (both listed in the plan).
pub fn run(
    manifest: &Path,
    json: bool,
    pack: Option<std::path::PathBuf>,
    quiet: bool,
) -> anyhow::Result<ExitCode> {
    let m = Manifest::load(manifest)?;
    let bar = Progress::new("records", None, quiet);
    // Before anything is read: what the selection should come to, by the published counts.
    let (expected, cap_warnings) = openx_sound::fetch::expected_selection(&m);
    for l in &expected {
        bar.note(&format!("plan: {l}"));
    }
    for w in &cap_warnings {
        eprintln!("warning: {w}");
    }
    let first = std::sync::Once::new();
    let p = plan::plan(&m, super::default_jobs(), || {
        first.call_once(|| super::remote_planning_notes(&m, &bar));
        bar.inc()
    })?;
    bar.finish();
    super::print_json_or_text(&mut std::io::stdout().lock(), json, &p, || p.to_text())?;
    // The cost with the pack (measured by `calibrate`, or said to be unknown).
    let pack = super::resolve_pack(pack, &m)?;
    let cost = openx_sound::pipeline::cost::estimate(&p, &pack);
    if json {
        eprint!("{}", cost.to_text());
    } else {
        print!("{}", cost.to_text());
    }
    let skipped = p.datasets.iter().any(|d| !d.skipped.is_empty());
    let warned = !super::print_warnings(&p) || !cap_warnings.is_empty();
    Ok(super::clean_or_skipped(!skipped && !warned))
}
