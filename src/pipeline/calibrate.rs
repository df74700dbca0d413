//! `openx-sound calibrate`: a few planned episodes of each dataset run through the pack on one
//! worker, as a build runs them (read, decode, prepare, model, align, check; not written), to
//! measure what a worker costs here: its memory before and after the pack loads and at its
//! peak, and CPU and model seconds per audio-second per dataset. `plan` and the build read
//! the result (`resources::calibration`), and the user can repeat it.

use crate::error::{Error, Result};
use crate::measure::CpuTimer;
use crate::pipeline::plan::Plan;
use crate::pipeline::resources::{Calibration, DatasetCost};
use crate::pipeline::units;
use crate::source::tfds::Build;
use crate::transform::pack::{Pack, Provider};
use crate::transform::synth::{Prepared, Synth, WindowLayout};

/// Resident memory now (VmRSS), in MB.
fn rss_mb() -> f64 {
    status_kb("VmRSS:") / 1024.0
}

fn status_kb(key: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix(key))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        })
        .unwrap_or(0.0)
}

/// Resets the process's peak RSS to its current RSS (Linux `clear_refs` 5), so a peak
/// measured after it belongs to what ran after it.
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|v| v.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Runs the first `per_dataset` planned episodes of each dataset through `pack`, one at a
/// time on this thread, and measures them.
pub fn calibrate(
    plan: &Plan,
    pack: &Pack,
    provider: Provider,
    per_dataset: usize,
    on_episode: &dyn Fn(),
) -> Result<Calibration> {
    reset_peak();
    let base = rss_mb();
    let mut synth = Synth::load(pack.clone(), provider)?;
    let loaded = status_kb("VmHWM:") / 1024.0;
    reset_peak();
    let layout = WindowLayout::for_pack(pack)?;
    let mut datasets = Vec::new();
    for (i, d) in plan.datasets.iter().enumerate() {
        let build = Build::open(&d.dir)?;
        let mut cost = DatasetCost {
            name: d.name.clone(),
            episodes: 0,
            audio_s: 0.0,
            windows: 0,
            cpu_s: 0.0,
            model_s: 0.0,
        };
        let picked: Vec<_> = plan
            .shards
            .iter()
            .filter(|s| s.dataset == i)
            .flat_map(|s| s.units.clone())
            .take(per_dataset)
            .collect();
        for k in picked {
            let unit = plan.units_in(k..k + 1).map_err(Error::Invalid)?.remove(0);
            let timer = CpuTimer::start();
            let model_before = synth.times.model_s;
            let ep = units::read_unit(&build, &unit, false).map_err(Error::Invalid)?;
            let p = Prepared::from_episode(&ep, &d.camera, d.control_hz, unit.seed, pack)
                .map_err(|e| Error::Invalid(format!("{}: {e}", ep.source)))?;
            let track = synth.generate(std::slice::from_ref(&p)).remove(0);
            track.map_err(|e| Error::Invalid(format!("{}: {e}", ep.source)))?;
            cost.cpu_s += timer.secs();
            cost.model_s += synth.times.model_s - model_before;
            cost.episodes += 1;
            cost.audio_s += unit.num_samples as f64 / f64::from(crate::time::SAMPLE_RATE);
            cost.windows +=
                layout.windows_for(synth.model_samples(unit.num_steps, d.control_hz)) as u64;
            on_episode();
        }
        if cost.episodes > 0 {
            datasets.push(cost);
        }
    }
    let runtime = crate::transform::runtime::environment(provider)
        .map(|(_, r)| r.library_sha256.clone())
        .unwrap_or_default();
    Ok(Calibration {
        pack_sha256: pack.sha256.clone(),
        pack: pack.label(),
        runtime_sha256: runtime,
        provider: format!("{provider:?}").to_lowercase(),
        cores: std::thread::available_parallelism().map_or(1, usize::from),
        cpu: cpu_name(),
        base_rss_mb: base,
        loaded_rss_mb: loaded,
        peak_rss_mb: status_kb("VmHWM:") / 1024.0,
        datasets,
    })
}
