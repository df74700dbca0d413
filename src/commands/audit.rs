//! `openx-sound audit` (make the audit) and `openx-sound audit score` (score its sheets).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use openx_sound::audit::{self, answers, key::Key, sample::SampleOptions, score};
use openx_sound::pipeline::progress::Progress;

use crate::cli::{AuditArgs, AuditCommand};

/// Exit 1 when some items could not be made (each reported; the rest is a complete audit).
pub fn run(a: AuditArgs, quiet: bool) -> anyhow::Result<ExitCode> {
    if let Some(AuditCommand::Score {
        key,
        sheets,
        json,
        html,
    }) = a.command
    {
        return score_sheets(&key, &sheets, json, html);
    }
    let (Some(dataset), Some(out)) = (a.dataset, a.out) else {
        anyhow::bail!("audit needs --dataset and --out");
    };
    if a.sample == 0 {
        anyhow::bail!("--sample 0 would make an audit with no item to judge: give the number of episodes to sample (e.g. --sample 500)");
    }
    if a.annotators == 0 {
        anyhow::bail!("--annotators 0 leaves nobody to judge the items: give at least 1 (the protocol uses 2)");
    }
    let opts = audit::AuditOptions {
        dataset,
        out,
        sample: SampleOptions {
            size: a.sample,
            seed: a.seed,
            per_dataset: a.per_dataset,
            include_flagged: a.include_flagged,
            controls: 0,
            annotators: a.annotators,
        },
        controls: a.controls,
        jobs: a.jobs.unwrap_or_else(super::default_jobs).max(1),
        media_url: a.media_url,
        show_detector: a.show_detector,
    };
    let bar = Progress::new("previews", None, quiet);
    let outcome = audit::run(&opts, &|| bar.inc())?;
    bar.finish();
    for (item, reason) in &outcome.failed {
        eprintln!("skipped item {item}: {reason}");
    }
    let k = &outcome.key;
    if let Some(note) = &k.note {
        eprintln!("note: {note}");
    }
    if !k.repeated_videos.is_empty() {
        // Loud: a clip seen twice with different sound tells the annotator which is the control.
        eprintln!(
            "warning: {} controls show a video the annotators also see as a normal item; draw a smaller --sample (or use a larger dataset) to keep the audit blind",
            k.repeated_videos.len()
        );
    }
    writeln!(
        std::io::stdout().lock(),
        "audit {} in {}: {} items ({} controls) for {} annotators; {} previews made, {} kept; give each annotator their annotator-K/ folder and media/, keep key.json",
        k.audit_id,
        opts.out.display(),
        k.items.len(),
        k.items.iter().filter(|i| i.control.is_some()).count(),
        k.annotators.len(),
        outcome.rendered,
        outcome.kept
    )?;
    Ok(super::clean_or_skipped(outcome.failed.is_empty()))
}

fn score_sheets(
    key: &Path,
    sheets: &[PathBuf],
    json: bool,
    html: Option<PathBuf>,
) -> anyhow::Result<ExitCode> {
    // The page is written over whatever --html names: never over the key (the only record
    // of which items are controls) or a sheet.
    if let Some(page) = &html {
        let target = openx_sound::paths::resolved(page);
        for input in std::iter::once(key).chain(sheets.iter().map(PathBuf::as_path)) {
            if openx_sound::paths::resolved(input) == target {
                anyhow::bail!(
                    "--html {} is one of the score's inputs ({}): give the page another name",
                    page.display(),
                    input.display()
                );
            }
        }
    }
    let k = Key::read(key)?;
    let sheets = answers::read_sheets(&k, sheets)?;
    let s = score::score(&k, &sheets);
    // Scoring reads; it writes a page only when asked (a rerun must not touch the audit).
    if let Some(html) = html {
        openx_sound::atomic::write(&html, s.to_html().as_bytes())
            .map_err(|e| openx_sound::Error::io(e, "cannot write", &html))?;
    }
    super::print_json_or_text(&mut std::io::stdout().lock(), json, &s, || s.to_text())?;
    Ok(ExitCode::SUCCESS)
}
