//! What a build needs and what the machine has: a worker's memory (measured by `calibrate`, or
//! estimated from the pack's files, said as such), whether the workers of a process share one
//! copy of the model's weights, the memory and cores available, and the `--jobs` that fit.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::transform::pack::Pack;

/// A pack whose weights exceed this is held once per process and shared by its workers (each
/// run then uses every core); below it, each worker holds its own sessions (one core a run,
/// the fastest for small graphs).
pub const SHARED_WEIGHTS_ABOVE: u64 = 512 << 20;

/// Environment variable forcing the choice (`1`: share, `0`: one copy per worker).
pub const SHARED_ENV: &str = "OPENX_SOUND_SHARED_WEIGHTS";

/// What this process may use.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cores: usize,
    /// Memory available to the process: `MemAvailable`, lowered to the cgroup's limit left.
    pub available_bytes: u64,
    pub source: String,
}

/// The memory and cores this process may use.
pub fn machine() -> Machine {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
    let avail = meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map(|kb| kb * 1024);
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
    };
    // This process's own cgroup (v2: `0::/path`), where Slurm and Kubernetes set the limit.
    let group = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("0::").map(str::to_string))
        })
        .unwrap_or_default();
    let dir = format!("/sys/fs/cgroup{}", group.trim_end_matches('/'));
    let cgroup = read(&format!("{dir}/memory.max"))
        .map(|max| max.saturating_sub(read(&format!("{dir}/memory.current")).unwrap_or(0)));
    let (available_bytes, source) = match (avail, cgroup) {
        (Some(a), Some(c)) if c < a => (c, "the cgroup's memory.max less what it uses"),
        (Some(a), _) => (a, "MemAvailable"),
        (None, Some(c)) => (c, "the cgroup's memory.max less what it uses"),
        (None, None) => (u64::MAX, "unknown (no /proc/meminfo)"),
    };
    Machine {
        cores,
        available_bytes,
        source: source.into(),
    }
}

/// One pack's memory on this machine, measured by `openx-sound calibrate` (calibration.json).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Calibration {
    pub pack_sha256: String,
    pub pack: String,
    /// The ONNX Runtime library's sha256 and the provider it ran on.
    pub runtime_sha256: String,
    pub provider: String,
    pub cores: usize,
    pub cpu: String,
    /// Resident memory before the pack was loaded, after, and at the peak of one worker's
    /// run (a window at a time), in MB.
    pub base_rss_mb: f64,
    pub loaded_rss_mb: f64,
    pub peak_rss_mb: f64,
    /// Per dataset of the manifest calibrated on: what its episodes cost.
    pub datasets: Vec<DatasetCost>,
}

/// What a dataset's episodes cost one worker, measured.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DatasetCost {
    pub name: String,
    pub episodes: u64,
    pub audio_s: f64,
    pub windows: u64,
    /// CPU seconds of the whole episode (read, decode, frame preparation, model, alignment,
    /// sync check; writing left out), and of the model alone.
    pub cpu_s: f64,
    pub model_s: f64,
}

impl DatasetCost {
    pub fn cpu_per_audio_s(&self) -> f64 {
        self.cpu_s / self.audio_s.max(1e-9)
    }
    pub fn model_per_audio_s(&self) -> f64 {
        self.model_s / self.audio_s.max(1e-9)
    }
}

/// The calibration file of a pack (by its sha256).
pub fn calibration_path(pack_sha256: &str) -> Option<PathBuf> {
    crate::state::dir().map(|d| d.join("calibration").join(format!("{pack_sha256}.json")))
}

/// The pack's calibration on this machine's runtime, if one was made.
pub fn calibration(pack: &Pack) -> Option<Calibration> {
    let path = calibration_path(&pack.sha256)?;
    let bytes = crate::paths::read_bounded(&path, 1 << 20).ok()?;
    let c: Calibration = serde_json::from_slice(&bytes).ok()?;
    (c.pack_sha256 == pack.sha256).then_some(c)
}

/// What one build needs of memory.
#[derive(Debug, Clone, Serialize)]
pub struct Need {
    /// One copy of the model's weights and runtime, in bytes.
    pub weights: u64,
    /// What each further worker adds (its episodes, inputs, and its own copy of the model
    /// when weights are not shared).
    pub per_worker: u64,
    /// One model run's activations (with shared weights, one run at a time).
    pub run: u64,
    pub shared: bool,
    /// Where the figures come from: the calibration, or the pack's files.
    pub source: String,
}

impl Need {
    /// Bytes `jobs` workers need together.
    pub fn total(&self, jobs: usize) -> u64 {
        let jobs = jobs.max(1) as u64;
        if self.shared {
            self.weights + self.run + jobs * self.per_worker
        } else {
            jobs * (self.weights + self.run + self.per_worker)
        }
    }
}

/// Bytes one window's prepared frames take (every video input; 4 bytes a value): a unit
/// encoder's input is one chunk of units instead.
fn input_bytes(pack: &Pack) -> u64 {
    let m = &pack.manifest;
    m.video
        .iter()
        .map(|v| {
            let frames = m.unit_of(v).map_or(v.window_frames, |u| u.chunk * u.frames);
            v.frame_len() as u64 * frames as u64 * 4
        })
        .sum()
}

/// Whether the workers of a process share one copy of the pack's weights.
pub fn shared(pack: &Pack) -> bool {
    match std::env::var(SHARED_ENV).as_deref() {
        Ok("1") => true,
        Ok("0") => false,
        _ => pack.weight_bytes > SHARED_WEIGHTS_ABOVE,
    }
}

/// The memory a build with `pack` needs: measured when the pack was calibrated here, else
/// estimated from its files (weights once, twice their size while ONNX Runtime optimizes
/// them, and each worker's inputs and episodes).
pub fn need(pack: &Pack) -> Need {
    const MB: f64 = 1024.0 * 1024.0;
    let shared = shared(pack);
    // Episodes in flight, their frames decoded and prepared: measured near 100 MB a worker
    // on the fixtures (benches/episode_length), kept as the floor.
    let episodes = 128u64 << 20;
    let per_worker = episodes + 2 * input_bytes(pack);
    match calibration(pack) {
        Some(c) => {
            let weights = ((c.loaded_rss_mb - c.base_rss_mb).max(0.0) * MB) as u64;
            let run = ((c.peak_rss_mb - c.loaded_rss_mb).max(0.0) * MB) as u64;
            Need {
                weights,
                per_worker,
                run,
                shared,
                source: format!(
                    "measured by openx-sound calibrate on {} ({} cores)",
                    c.cpu, c.cores
                ),
            }
        }
        None => Need {
            weights: 2 * pack.weight_bytes + (64 << 20),
            per_worker,
            run: 4 * input_bytes(pack) + pack.weight_bytes / 4,
            shared,
            source: "estimated from the pack's files (run openx-sound calibrate to measure it)"
                .into(),
        },
    }
}

fn gib(b: u64) -> String {
    format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64)
}

/// The workers a build runs: `requested`, refused before any work when it does not fit in
/// memory, or the most that fit (never more than the cores). Also what to say of the choice.
pub fn choose_jobs(requested: Option<usize>, need: &Need, m: &Machine) -> Result<(usize, String)> {
    let fits = |j: usize| need.total(j) <= m.available_bytes;
    let how = if need.shared {
        "one copy of the weights shared by the workers"
    } else {
        "a copy of the model per worker"
    };
    let figures = |j: usize| {
        format!(
            "{j} workers need {} ({how}; {}), {} is available ({})",
            gib(need.total(j)),
            need.source,
            gib(m.available_bytes),
            m.source
        )
    };
    if let Some(j) = requested {
        let j = j.max(1);
        if !fits(j) {
            let most = (1..=j).rev().find(|&k| fits(k));
            return Err(Error::Invalid(format!(
                "--jobs {j} does not fit in memory: {}; {}",
                figures(j),
                match most {
                    Some(k) => format!("--jobs {k} does"),
                    None => "not even one worker fits".into(),
                }
            )));
        }
        return Ok((j, figures(j)));
    }
    let Some(most) = (1..=m.cores.max(1)).rev().find(|&k| fits(k)) else {
        return Err(Error::Invalid(format!(
            "not even one worker fits in memory: {}",
            figures(1)
        )));
    };
    let why = if most < m.cores {
        format!("{} of {} cores: {}", most, m.cores, figures(most))
    } else {
        format!("every core: {}", figures(most))
    };
    Ok((most, why))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn need(shared: bool) -> Need {
        Need {
            weights: 6 << 30,
            per_worker: 1 << 30,
            run: 2 << 30,
            shared,
            source: "test".into(),
        }
    }

    #[test]
    fn the_default_jobs_are_the_most_that_fit_and_an_explicit_one_that_does_not_is_refused() {
        let m = Machine {
            cores: 16,
            available_bytes: 24 << 30,
            source: "test".into(),
        };
        // A copy per worker: 9 GiB each, 2 fit in 24 GiB.
        assert_eq!(choose_jobs(None, &need(false), &m).unwrap().0, 2);
        let e = choose_jobs(Some(3), &need(false), &m)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--jobs 3 does not fit") && e.contains("--jobs 2 does"),
            "{e}"
        );
        // Shared weights: 8 GiB once and 1 GiB a worker, so all 16 cores fit.
        let (j, why) = choose_jobs(None, &need(true), &m).unwrap();
        assert_eq!(j, 16, "{why}");
        assert!(why.contains("shared"), "{why}");
        // Never more than the cores, and at least one.
        let small = Machine {
            cores: 2,
            available_bytes: 1 << 30,
            source: "t".into(),
        };
        assert!(choose_jobs(None, &need(true), &small)
            .unwrap_err()
            .to_string()
            .contains("not even one worker"));
        assert!(choose_jobs(Some(1), &need(true), &small).is_err());
    }

    #[test]
    fn the_machine_has_cores_and_memory() {
        let m = machine();
        assert!(m.cores >= 1 && m.available_bytes > 0, "{m:?}");
    }
}
