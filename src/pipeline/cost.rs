//! What a plan will cost before it runs, per dataset and in total: model windows, audio and
//! model seconds, CPU-hours on this machine, memory per worker and the workers that fit, and
//! the output's size. Time comes from `openx-sound calibrate` (measured here, per dataset,
//! with the pack), or is left unknown and said so; nothing is guessed.

use serde::Serialize;

use crate::pipeline::plan::Plan;
use crate::pipeline::resources::{self, Calibration, Machine, Need};
use crate::time::SAMPLE_RATE;
use crate::transform::pack::Pack;
use crate::transform::synth::WindowLayout;

/// One dataset's (or the total's) expected cost.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Cost {
    pub name: String,
    pub episodes: u64,
    pub audio_s: f64,
    pub windows: u64,
    /// Model-seconds generated (windows times the window's length): padding included.
    pub model_audio_s: f64,
    /// CPU-hours of the whole build and of the model alone, by the calibration of the
    /// dataset (or, for one it did not see, of the calibration's mean rate); None without one.
    pub cpu_hours: Option<f64>,
    pub model_cpu_hours: Option<f64>,
    /// The audio column (f32 at 16 kHz) and the shards (the source records copied, plus the
    /// audio), in bytes.
    pub audio_bytes: u64,
    pub shard_bytes: u64,
}

/// The cost of a plan with `pack` on this machine.
#[derive(Debug, Clone, Serialize)]
pub struct Estimate {
    pub datasets: Vec<Cost>,
    pub total: Cost,
    pub need: Need,
    pub machine: Machine,
    /// Workers that fit in memory (at most the cores) and the memory they need together.
    pub workers: usize,
    pub workers_bytes: u64,
    /// Wall hours with those workers, when time is known.
    pub wall_hours: Option<f64>,
    pub calibrated: bool,
}

/// The plan's cost with `pack`.
pub fn estimate(plan: &Plan, pack: &Pack) -> Estimate {
    let calib = resources::calibration(pack);
    let layout = WindowLayout::for_pack(pack).ok();
    let sr = f64::from(pack.manifest.audio.sample_rate.max(1));
    let mut datasets: Vec<Cost> = plan.datasets.iter().map(|d| Cost::zero(&d.name)).collect();
    // A shard's units at a time: a cached plan keeps them in its store, not in memory.
    for shard in &plan.shards {
        let Ok(units) = plan.units_in(shard.units.clone()) else {
            continue;
        };
        for u in &units {
            let (Some(c), Some(d)) = (datasets.get_mut(u.dataset), plan.datasets.get(u.dataset))
            else {
                continue;
            };
            c.episodes += 1;
            c.audio_s += u.num_samples as f64 / f64::from(SAMPLE_RATE);
            c.audio_bytes += u.num_samples * 4;
            c.shard_bytes += u.record_bytes + u.num_samples * 4;
            if let Some(l) = &layout {
                let total = (u.num_steps as u128 * sr as u128 * d.control_hz.den() as u128)
                    .div_ceil(d.control_hz.num().max(1) as u128)
                    as usize;
                let lens = l.lengths(total);
                c.windows += lens.len() as u64;
                c.model_audio_s += lens.iter().sum::<usize>() as f64 / sr;
            }
        }
    }
    if let Some(cal) = &calib {
        for c in &mut datasets {
            let (cpu, model) = rates(cal, &c.name);
            c.cpu_hours = Some(c.audio_s * cpu / 3600.0);
            c.model_cpu_hours = Some(c.audio_s * model / 3600.0);
        }
    }
    let mut total = Cost::zero("total");
    if calib.is_some() {
        (total.cpu_hours, total.model_cpu_hours) = (Some(0.0), Some(0.0));
    }
    for c in &datasets {
        total.add(c);
    }
    let need = resources::need(pack);
    let machine = resources::machine();
    // None fit: the estimate still says what one needs (the build refuses it).
    let (workers, _) = resources::choose_jobs(None, &need, &machine).unwrap_or((1, String::new()));
    Estimate {
        wall_hours: total.cpu_hours.map(|h| h / workers.max(1) as f64),
        workers_bytes: need.total(workers),
        datasets,
        total,
        need,
        machine,
        workers,
        calibrated: calib.is_some(),
    }
}

/// CPU and model seconds per audio-second for `dataset`: its own calibration, else the mean
/// over the datasets calibrated (weighted by their audio).
fn rates(c: &Calibration, dataset: &str) -> (f64, f64) {
    if let Some(d) = c.datasets.iter().find(|d| d.name == dataset) {
        return (d.cpu_per_audio_s(), d.model_per_audio_s());
    }
    let audio: f64 = c.datasets.iter().map(|d| d.audio_s).sum::<f64>().max(1e-9);
    (
        c.datasets.iter().map(|d| d.cpu_s).sum::<f64>() / audio,
        c.datasets.iter().map(|d| d.model_s).sum::<f64>() / audio,
    )
}

impl Cost {
    fn zero(name: &str) -> Cost {
        Cost {
            name: name.to_string(),
            episodes: 0,
            audio_s: 0.0,
            windows: 0,
            model_audio_s: 0.0,
            cpu_hours: None,
            model_cpu_hours: None,
            audio_bytes: 0,
            shard_bytes: 0,
        }
    }

    fn add(&mut self, c: &Cost) {
        self.episodes += c.episodes;
        self.audio_s += c.audio_s;
        self.windows += c.windows;
        self.model_audio_s += c.model_audio_s;
        let sum = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a + b);
        self.cpu_hours = sum(self.cpu_hours, c.cpu_hours);
        self.model_cpu_hours = sum(self.model_cpu_hours, c.model_cpu_hours);
        self.audio_bytes += c.audio_bytes;
        self.shard_bytes += c.shard_bytes;
    }
}

fn hours(h: Option<f64>) -> String {
    match h {
        Some(h) if h >= 48.0 => format!("{:.1} CPU-days", h / 24.0),
        Some(h) if h >= 1.0 => format!("{h:.2} CPU-hours"),
        Some(h) if h >= 1.0 / 60.0 => format!("{:.1} CPU-minutes", h * 60.0),
        Some(h) => format!("{:.1} CPU-seconds", h * 3600.0),
        None => "unknown CPU time".into(),
    }
}

fn size(b: u64) -> String {
    let g = b as f64 / 1e9;
    if g >= 1.0 {
        format!("{g:.1} GB")
    } else {
        format!("{:.1} MB", b as f64 / 1e6)
    }
}

impl Estimate {
    /// The lines `plan` and `build --dry-run` print.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::from("cost, before the build:\n");
        for c in self.datasets.iter().chain(std::iter::once(&self.total)) {
            let _ = writeln!(
                s,
                "  {}: {} episodes, {:.1} s of audio in {} model windows ({:.1} model-seconds), {} ({} in the model); audio column {}, shards about {}",
                c.name,
                c.episodes,
                c.audio_s,
                c.windows,
                c.model_audio_s,
                hours(c.cpu_hours),
                hours(c.model_cpu_hours),
                size(c.audio_bytes),
                size(c.shard_bytes)
            );
        }
        let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
        let _ = writeln!(
            s,
            "  memory: {:.2} GiB for the model{}, {:.2} GiB a worker ({}); {} workers fit ({:.1} GiB of {:.1} GiB available, {} cores){}",
            gib(self.need.weights + self.need.run),
            if self.need.shared { ", held once and shared by the workers" } else { " in each worker" },
            gib(self.need.per_worker),
            self.need.source,
            self.workers,
            gib(self.workers_bytes),
            gib(self.machine.available_bytes),
            self.machine.cores,
            match self.wall_hours {
                Some(h) => format!("; about {} of wall time with them", hours(Some(h)).replace("CPU-", "")),
                None => String::new(),
            }
        );
        if !self.calibrated {
            let _ = writeln!(
                s,
                "  time: not measured for this pack here; `openx-sound calibrate --manifest M` measures it on a few episodes of each dataset"
            );
        }
        s
    }
}
