//! `openx-sound export`: a built dataset in another tool's format (LeRobot v3, RLDS, MCAP).

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use openx_sound::export::{self, ExportOptions, Format};
use openx_sound::pipeline::progress::Progress;

use crate::cli::ExportFormat;

pub struct Args {
    pub dataset: PathBuf,
    pub format: ExportFormat,
    pub out: PathBuf,
    pub jobs: Option<usize>,
    pub audio_window_s: f64,
    pub skip_fractional_fps: bool,
    pub quiet: bool,
}

/// Exit 1 when an episode could not be exported (each reported, and listed in export.json).
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let format = match a.format {
        ExportFormat::Lerobot => Format::Lerobot,
        ExportFormat::Rlds => Format::Rlds,
        ExportFormat::Mcap => Format::Mcap,
    };
    let episodes = openx_sound::sink::dataset::DatasetManifest::read(&a.dataset)?
        .episodes
        .len() as u64;
    let bar = Progress::new(format.name(), Some(episodes), a.quiet);
    let s = export::export(
        &ExportOptions {
            dataset: a.dataset,
            out: a.out.clone(),
            format,
            jobs: a.jobs.unwrap_or_else(super::default_jobs).max(1),
            audio_window_s: a.audio_window_s,
            skip_fractional_fps: a.skip_fractional_fps,
        },
        &|| bar.inc(),
    )?;
    bar.finish();
    for k in &s.skipped {
        eprintln!(
            "skipped episode {} ({}): {}",
            k.episode_index, k.identity, k.reason
        );
    }
    for f in &s.not_exported {
        eprintln!(
            "warning: {} of {} is not exported: {}",
            f.feature, f.dataset, f.reason
        );
    }
    writeln!(
        std::io::stdout().lock(),
        "{}: {} {} exported ({} kept from an earlier run), {} files, {:.1} MB, {} skipped, in {:.1} s",
        a.out.display(),
        super::counted(s.episodes, "episode"),
        format.name(),
        s.kept,
        s.files,
        s.bytes as f64 / 1e6,
        s.skipped.len(),
        s.seconds
    )?;
    Ok(super::clean_or_skipped(s.skipped.is_empty()))
}
