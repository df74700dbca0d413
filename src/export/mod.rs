//! Exports of a built dataset to the formats people train and look with (LeRobot v3, RLDS write-back, MCAP for Foxglove): the claim of the export folder, the per-episode loop, resume and the summary.
//!
//! Every export streams the built shards one episode per worker (memory bounded by
//! `--jobs` and the largest episode), writes each file through a temp name that is
//! renamed when complete, and keeps the files of an earlier run of the same export
//! (`export.json`'s claim says which dataset and options made them).

pub mod lerobot;
pub mod mcap;
pub mod rlds;
mod steps;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::loader::Dataset;
use crate::sink::dataset::EpisodeEntry;

/// The formats `export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Lerobot,
    Rlds,
    Mcap,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::Lerobot => "lerobot",
            Format::Rlds => "rlds",
            Format::Mcap => "mcap",
        }
    }
}

#[derive(Debug, Clone)]
pub struct ExportOptions {
    pub dataset: PathBuf,
    pub out: PathBuf,
    pub format: Format,
    pub jobs: usize,
    /// LeRobot: seconds of audio in each frame's causal window.
    pub audio_window_s: f64,
    /// LeRobot: skip (and report) datasets at a fractional rate instead of refusing.
    pub skip_fractional_fps: bool,
}

/// What an export is: written first (`.export-claim.json`), so a rerun with other inputs
/// or options is refused instead of mixing files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Claim {
    pub format: Format,
    pub tool: String,
    /// The built dataset's plan hash and pack: which audio this export holds.
    pub plan_hash: String,
    pub pack_sha256: String,
    pub episodes: u64,
    /// LeRobot's audio window W in samples (0 for the other formats).
    #[serde(default)]
    pub audio_window_samples: u64,
}

pub const CLAIM_FILE: &str = ".export-claim.json";
/// Written last: what was exported, and what was skipped with the reason.
pub const SUMMARY_FILE: &str = "export.json";

/// One episode that could not be exported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    pub episode_index: u64,
    pub identity: String,
    pub reason: String,
}

/// A source feature a format cannot carry faithfully, left out of the export (never
/// degraded): reported in export.json and on stderr.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NotExported {
    pub dataset: String,
    pub feature: String,
    pub reason: String,
}

/// What an export wrote.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub format: Format,
    pub tool: String,
    pub dataset_plan_hash: String,
    pub episodes: u64,
    pub files: u64,
    pub bytes: u64,
    pub skipped: Vec<Skipped>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub not_exported: Vec<NotExported>,
    /// The model behind the audio and its licences, as dataset.json states them: an export
    /// travels without its dataset.
    #[serde(default)]
    pub model: crate::sink::dataset::ModelProvenance,
    /// Episodes whose files an earlier run had already written (kept as they are). Not in
    /// export.json, which is the same whatever was resumed, and however fast.
    #[serde(skip)]
    pub kept: u64,
    #[serde(skip)]
    pub seconds: f64,
}

/// Runs an export; `on_episode` is called once per episode done (for progress).
pub fn export(o: &ExportOptions, on_episode: &(dyn Fn() + Sync)) -> Result<Summary> {
    let started = std::time::Instant::now();
    // Every check and write on the folder the output really is (`victim/x/..` is `victim`).
    let o = &ExportOptions {
        out: crate::paths::resolved(&o.out),
        ..o.clone()
    };
    // Every shard checked against its sha256 before its episodes go out.
    let ds = Dataset::open(&o.dataset)?;
    let claim = Claim {
        format: o.format,
        tool: env!("CARGO_PKG_VERSION").to_string(),
        plan_hash: ds.manifest.build.plan_hash.clone(),
        pack_sha256: ds.manifest.build.pack_sha256.clone(),
        episodes: ds.episodes().len() as u64,
        audio_window_samples: match o.format {
            Format::Lerobot => window_samples(o.audio_window_s)?,
            _ => 0,
        },
    };
    claim_folder(&o.out, &o.dataset, &claim)?;
    // A killed run's temp files go now (a rerun keeps only finished files).
    crate::atomic::sweep_dead_partials(&o.out).map_err(|e| Error::io(e, "cannot clean", &o.out))?;
    let done = match o.format {
        Format::Mcap => mcap::export(&ds, o, on_episode)?,
        Format::Rlds => rlds::export(&ds, o, on_episode)?,
        Format::Lerobot => lerobot::export(&ds, o, &claim, on_episode)?,
    };
    let summary = Summary {
        format: o.format,
        tool: claim.tool.clone(),
        dataset_plan_hash: claim.plan_hash.clone(),
        episodes: ds.episodes().len() as u64 - done.skipped.len() as u64,
        kept: done.kept,
        files: done.files,
        bytes: done.bytes,
        skipped: done.skipped,
        not_exported: done.not_exported,
        model: ds.manifest.model.clone(),
        seconds: started.elapsed().as_secs_f64(),
    };
    crate::sink::dataset::write_json(&o.out.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

/// W = round(seconds * 16000): at least one sample, at most an hour.
fn window_samples(seconds: f64) -> Result<u64> {
    let w = (seconds * f64::from(crate::time::SAMPLE_RATE)).round();
    if !(1.0..=3600.0 * 16_000.0).contains(&w) {
        return Err(Error::Invalid(format!(
            "--audio-window-s {seconds} must give between 1 sample and an hour of audio"
        )));
    }
    Ok(w as u64)
}

/// What a format's loop did.
#[derive(Debug, Default)]
pub(crate) struct Done {
    pub kept: u64,
    pub files: u64,
    pub bytes: u64,
    pub skipped: Vec<Skipped>,
    pub not_exported: Vec<NotExported>,
}

/// Claims `out` for this export: new, empty, or holding the same export's claim. Anything
/// else (another export, another dataset's, the user's files, the dataset itself) is
/// refused, naming what is there.
fn claim_folder(out: &Path, dataset: &Path, claim: &Claim) -> Result<()> {
    if crate::paths::is_within(out, dataset) {
        return Err(Error::Invalid(format!(
            "the export folder {} is inside the dataset {}: choose another --out",
            out.display(),
            dataset.display()
        )));
    }
    let path = out.join(CLAIM_FILE);
    if out.exists() && !path.is_file() {
        let others: Vec<String> = std::fs::read_dir(out)
            .map_err(|e| Error::io(e, "cannot read the export folder", out))?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| {
                !crate::atomic::is_partial_of(n, CLAIM_FILE) && !crate::claim::is_claim_entry(n)
            })
            .collect();
        if !others.is_empty() {
            return Err(Error::Invalid(format!(
                "{} is not empty and holds no openx-sound export ({}): choose a new or empty --out",
                out.display(),
                others.into_iter().take(5).collect::<Vec<_>>().join(", ")
            )));
        }
    }
    std::fs::create_dir_all(out).map_err(|e| Error::io(e, "cannot create", out))?;
    let mut bytes = serde_json::to_vec_pretty(claim).map_err(|e| Error::Invalid(e.to_string()))?;
    bytes.push(b'\n');
    let owner = crate::claim::Owner::new(
        "export",
        hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes)),
    );
    crate::claim::claim(out, &owner)?;
    if !crate::atomic::create_new(&path, &bytes).map_err(|e| Error::io(e, "cannot write", &path))? {
        let have: Claim = crate::sink::dataset::read_json(&path)?;
        if &have != claim {
            return Err(Error::Invalid(format!(
                "{} holds another export ({} of plan {}…, audio window {}; this one is {} of plan {}…, window {}): use a new --out",
                out.display(),
                have.format.name(),
                have.plan_hash.get(..12).unwrap_or(&have.plan_hash),
                have.audio_window_samples,
                claim.format.name(),
                claim.plan_hash.get(..12).unwrap_or(&claim.plan_hash),
                claim.audio_window_samples,
            )));
        }
    }
    Ok(())
}

/// Runs `f` on every episode on `jobs` threads, in groups so at most a few episodes per
/// thread are in flight, and collects each outcome in episode order.
pub(crate) fn each_episode<R: Send>(
    ds: &Dataset,
    jobs: usize,
    on_episode: &(dyn Fn() + Sync),
    f: impl Fn(&EpisodeEntry) -> std::result::Result<R, String> + Sync,
) -> Vec<(EpisodeEntry, std::result::Result<R, String>)> {
    let pool = crate::pipeline::run::Pool::new(jobs.max(1));
    let mut out = Vec::with_capacity(ds.episodes().len());
    for group in ds.episodes().chunks(2 * jobs.max(1)) {
        let results = pool.map(group, |e| {
            let r = f(e);
            on_episode();
            r
        });
        out.extend(group.iter().cloned().zip(results));
    }
    out
}

/// Splits outcomes into the files' figures and the skipped episodes.
pub(crate) fn tally(
    results: Vec<(EpisodeEntry, std::result::Result<Written, String>)>,
) -> (Done, Vec<EpisodeEntry>) {
    let mut done = Done::default();
    let mut ok = Vec::new();
    for (e, r) in results {
        match r {
            Ok(w) => {
                done.kept += w.kept as u64;
                done.files += w.files;
                done.bytes += w.bytes;
                ok.push(e);
            }
            Err(reason) => done.skipped.push(Skipped {
                episode_index: e.episode_index,
                identity: e.identity.clone(),
                reason,
            }),
        }
    }
    (done, ok)
}

/// One episode's files.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Written {
    pub kept: bool,
    pub files: u64,
    pub bytes: u64,
}

/// Control time of step `k` in nanoseconds, exact (floor of k · 1e9 · den / num).
pub(crate) fn step_ns(k: u64, control: crate::time::Rate) -> u64 {
    (k as u128 * 1_000_000_000 * control.den() as u128 / control.num() as u128) as u64
}

/// Samples as 16-bit PCM: clipped to full scale, scaled by 32767, rounded half away from zero.
pub(crate) fn pcm16(samples: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(samples.len() * 2);
    for &x in samples {
        let v = (x.clamp(-1.0, 1.0) * 32767.0).round() as i16;
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_times_are_exact_at_fractional_rates() {
        let r = crate::time::Rate::new(15, 4).unwrap(); // 3.75 Hz
        assert_eq!(step_ns(0, r), 0);
        assert_eq!(step_ns(15, r), 4_000_000_000);
        assert_eq!(step_ns(1, r), 266_666_666);
    }

    #[test]
    fn pcm16_rounds_and_clips() {
        assert_eq!(
            pcm16(&[0.0, 1.0, -1.0, 2.0, 0.5]),
            [0i16, 32767, -32767, 32767, 16384]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect::<Vec<u8>>()
        );
    }
}
