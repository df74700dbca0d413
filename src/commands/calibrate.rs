//! `openx-sound calibrate`: what a worker costs here, measured on a manifest's episodes.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use openx_sound::manifest::Manifest;
use openx_sound::pipeline::progress::Progress;
use openx_sound::pipeline::{calibrate, plan, resources};
use openx_sound::transform::runtime::Provider;

pub fn run(
    manifest: &Path,
    pack: Option<PathBuf>,
    episodes: usize,
    provider: Provider,
    quiet: bool,
) -> anyhow::Result<ExitCode> {
    if episodes == 0 {
        anyhow::bail!(
            "--episodes 0 measures nothing: give the episodes of each dataset to run (e.g. 2)"
        );
    }
    let m = Manifest::load(manifest)?;
    let pack = super::resolve_pack(pack, &m)?;
    let bar = Progress::new("records", None, quiet);
    let p = plan::plan(&m, super::default_jobs(), || bar.inc())?;
    bar.finish();
    let bar = Progress::new("episodes", None, quiet);
    let c = calibrate::calibrate(&p, &pack, provider, episodes, &|| bar.inc())?;
    bar.finish();
    let path = resources::calibration_path(&pack.sha256).ok_or_else(|| {
        anyhow::anyhow!("no folder to keep the calibration in: set OPENX_SOUND_STATE_DIR (or HOME)")
    })?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| openx_sound::Error::io(e, "cannot create", dir))?;
    }
    let mut bytes = serde_json::to_vec_pretty(&c)?;
    bytes.push(b'\n');
    openx_sound::atomic::write(&path, &bytes)
        .map_err(|e| openx_sound::Error::io(e, "cannot write", &path))?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "calibrated {} on {} ({} cores): memory {:.0} MB before the pack, {:.0} MB loaded, {:.0} MB at a worker's peak",
        c.pack, c.cpu, c.cores, c.base_rss_mb, c.loaded_rss_mb, c.peak_rss_mb
    )?;
    for d in &c.datasets {
        writeln!(
            out,
            "  {}: {} episodes, {:.1} s of audio, {} windows: {:.2} CPU s and {:.2} model s per audio-second",
            d.name,
            d.episodes,
            d.audio_s,
            d.windows,
            d.cpu_per_audio_s(),
            d.model_per_audio_s()
        )?;
    }
    writeln!(out, "kept in {} (plan and build read it)", path.display())?;
    Ok(ExitCode::SUCCESS)
}
