//! The build report: `report.json` and a self-contained `report.html` with inline SVG plots.
//!
//! Content figures (episodes in/out per dataset, skipped with reasons, durations, loudness,
//! peak, clipping, silence) come from the shard receipts, so they are the same for every
//! run of a plan. Timings, throughput and peak memory are of the runs that built it (one per
//! worker) and naturally differ between runs; they live only here, never in the dataset.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::sink::dataset::{self, DatasetManifest, EpisodeAudio, ShardReceipt};

/// What one process measured while building its share.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RunFigures {
    pub worker: usize,
    pub workers: usize,
    pub jobs: usize,
    pub episodes: u64,
    pub steps: u64,
    pub audio_seconds: f64,
    pub wall_s: f64,
    /// Stage times below are CPU seconds of the threads that ran them, summed.
    pub read_decode_s: f64,
    pub frame_prep_s: f64,
    pub inputs_s: f64,
    pub model_s: f64,
    pub assemble_s: f64,
    pub align_s: f64,
    pub write_s: f64,
    pub peak_rss_mb: f64,
    pub provider: String,
    pub runtime_library: String,
    pub runtime_sha256: String,
}

pub fn run_figures_path(worker: usize) -> String {
    format!("reports/run-worker-{worker:03}.json")
}

/// CPU time of the calling thread, in seconds. Stage times are CPU time, not wall time:
/// on a busy machine a preempted thread's wall clock keeps running, and the writer's waits
/// for the disk would count as work.
pub fn thread_cpu_s() -> f64 {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime only writes the timespec it is given, which we own.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        }
    }
    0.0
}

/// Measures the calling thread's CPU time from `start()`.
#[derive(Clone, Copy)]
pub struct CpuTimer(f64);

impl CpuTimer {
    pub fn start() -> CpuTimer {
        CpuTimer(thread_cpu_s())
    }

    /// CPU seconds since `start()`.
    pub fn secs(&self) -> f64 {
        (thread_cpu_s() - self.0).max(0.0)
    }
}

/// Peak resident memory of this process (VmHWM), in MB.
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub count: usize,
    pub min: f64,
    pub median: f64,
    pub mean: f64,
    pub max: f64,
}

fn summary(v: &[f64]) -> Summary {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Summary {
        count: n,
        min: s.first().copied().unwrap_or(0.0),
        median: if n == 0 { 0.0 } else { s[n / 2] },
        mean: if n == 0 {
            0.0
        } else {
            s.iter().sum::<f64>() / n as f64
        },
        max: s.last().copied().unwrap_or(0.0),
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub dataset: DatasetManifest,
    pub duration_s: Summary,
    pub rms_dbfs: Summary,
    pub peak: Summary,
    pub clip_fraction: Summary,
    pub silent_fraction: Summary,
    pub sync_check: &'static str,
    pub runs: Vec<RunFigures>,
}

fn svg_histogram(title: &str, unit: &str, values: &[f64], bins: usize) -> String {
    let (w, h, pad) = (420.0, 180.0, 36.0);
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" aria-label="{title}"><rect width="100%" height="100%" fill="#fff"/>"##
    );
    let _ = write!(
        s,
        r##"<text x="{pad}" y="16" font-size="13" font-family="sans-serif">{title}</text>"##
    );
    let vals: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if vals.is_empty() {
        let _ = write!(
            s,
            r##"<text x="{pad}" y="90" font-size="12" font-family="sans-serif">no data</text></svg>"##
        );
        return s;
    }
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = if hi > lo { hi - lo } else { 1.0 };
    let mut counts = vec![0usize; bins];
    for v in &vals {
        let b = (((v - lo) / span) * bins as f64).floor() as usize;
        counts[b.min(bins - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let bw = (w - 2.0 * pad) / bins as f64;
    for (i, &c) in counts.iter().enumerate() {
        let bh = (h - 2.0 * pad) * c as f64 / top;
        let x = pad + i as f64 * bw;
        let y = h - pad - bh;
        let _ = write!(
            s,
            r##"<rect x="{x:.1}" y="{y:.1}" width="{:.1}" height="{bh:.1}" fill="#4a78b5"><title>{c}</title></rect>"##,
            (bw - 1.0).max(1.0)
        );
    }
    let _ = write!(
        s,
        r##"<line x1="{pad}" y1="{y}" x2="{x2}" y2="{y}" stroke="#333"/><text x="{pad}" y="{ly}" font-size="11" font-family="sans-serif">{lo:.3}</text><text x="{x2}" y="{ly}" font-size="11" font-family="sans-serif" text-anchor="end">{hi:.3} {unit}</text><text x="{pad}" y="30" font-size="11" font-family="sans-serif" fill="#666">max bin {top} episodes</text></svg>"##,
        y = h - pad,
        x2 = w - pad,
        ly = h - pad + 14.0,
    );
    s
}

fn svg_bars(title: &str, items: &[(String, f64)]) -> String {
    let (w, row) = (420.0, 20.0);
    let h = 30.0 + row * items.len() as f64;
    let top = items.iter().map(|(_, v)| *v).fold(0.0, f64::max).max(1e-9);
    let mut s = format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" aria-label="{title}"><rect width="100%" height="100%" fill="#fff"/><text x="8" y="16" font-size="13" font-family="sans-serif">{title}</text>"##
    );
    for (i, (k, v)) in items.iter().enumerate() {
        let y = 26.0 + i as f64 * row;
        let bw = 220.0 * v / top;
        let _ = write!(
            s,
            r##"<text x="8" y="{:.1}" font-size="11" font-family="sans-serif">{k}</text><rect x="130" y="{y:.1}" width="{bw:.1}" height="14" fill="#5b9a5b"/><text x="{:.1}" y="{:.1}" font-size="11" font-family="sans-serif">{v:.2} s</text>"##,
            y + 11.0,
            134.0 + bw,
            y + 11.0
        );
    }
    s.push_str("</svg>");
    s
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Builds the report from a finalized dataset directory and writes report.json and report.html.
pub fn write(out: &Path) -> Result<Report> {
    let dataset = DatasetManifest::read(out)?;
    let mut audio: Vec<EpisodeAudio> = Vec::new();
    for s in &dataset.shards {
        let r: ShardReceipt =
            dataset::read_json(&out.join(dataset::receipt_path(&s.dataset, s.index)))?;
        audio.extend(r.audio);
    }
    let mut runs = Vec::new();
    if let Ok(entries) = std::fs::read_dir(out.join("reports")) {
        let mut paths: Vec<_> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "json"))
            .collect();
        paths.sort();
        for p in paths {
            if let Ok(r) = dataset::read_json::<RunFigures>(&p) {
                runs.push(r);
            }
        }
    }
    let col = |f: fn(&EpisodeAudio) -> f64| audio.iter().map(f).collect::<Vec<f64>>();
    let (dur, rms, peak, clip, silent) = (
        col(|a| a.seconds),
        col(|a| a.rms_dbfs as f64),
        col(|a| a.peak as f64),
        col(|a| a.clip_fraction as f64),
        col(|a| a.silent_fraction as f64),
    );
    let report = Report {
        duration_s: summary(&dur),
        rms_dbfs: summary(&rms),
        peak: summary(&peak),
        clip_fraction: summary(&clip),
        silent_fraction: summary(&silent),
        sync_check: "not run by this build (the automatic sync check is part of the audit stage)",
        runs,
        dataset,
    };
    dataset::write_json(&out.join("report.json"), &report)?;
    let mut h = String::new();
    let d = &report.dataset;
    let _ = write!(h, "<!doctype html><html><head><meta charset=\"utf-8\"><title>OpenX-Sound build report</title><style>body{{font-family:sans-serif;max-width:980px;margin:2em auto;color:#222}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}th{{background:#f3f3f3}}td:first-child{{text-align:left}}.plots svg{{margin:4px;border:1px solid #ddd}}code{{font-size:12px}}</style></head><body>");
    let _ = write!(
        h,
        "<h1>OpenX-Sound build report</h1><p>{} &middot; schema {} &middot; {} Hz audio</p>",
        esc(&d.tool),
        esc(&d.schema_version),
        d.sample_rate
    );
    // Everything here is read back from dataset.json, so it is escaped like any other text.
    let _ = write!(h, "<h2>Inputs</h2><table><tr><td>manifest sha256</td><td><code>{}</code></td></tr><tr><td>plan hash</td><td><code>{}</code></td></tr><tr><td>model pack</td><td>{} {} <code>{}</code></td></tr><tr><td>generator</td><td>{}</td></tr>", esc(&d.build.manifest_sha256), esc(&d.build.plan_hash), esc(&d.build.pack_id), esc(&d.build.pack_version), esc(&d.build.pack_sha256), esc(&d.build.generator));
    if let Some(r) = report.runs.first() {
        let _ = write!(
            h,
            "<tr><td>runtime</td><td>{} ({}) <code>{}</code></td></tr>",
            esc(&r.runtime_library),
            esc(&r.provider),
            esc(&r.runtime_sha256)
        );
    }
    h.push_str("</table><h2>Episodes per source dataset</h2><table><tr><th>dataset</th><th>version</th><th>control Hz</th><th>camera</th><th>planned</th><th>written</th><th>skipped</th><th>steps</th><th>audio s</th></tr>");
    for x in &d.datasets {
        let _ = write!(h, "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.1}</td></tr>", esc(&x.name), esc(&x.version), x.control_hz, esc(&x.camera), x.planned, x.written, x.skipped, x.steps, x.audio_seconds);
    }
    h.push_str("</table>");
    if !d.skipped.is_empty() {
        h.push_str("<h2>Skipped episodes</h2><table><tr><th>episode</th><th>dataset</th><th>identity</th><th>reason</th></tr>");
        for s in &d.skipped {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td style=\"text-align:left\">{}</td></tr>",
                s.episode_index,
                esc(&s.dataset),
                esc(&s.identity),
                esc(&s.reason)
            );
        }
        h.push_str("</table>");
    }
    h.push_str("<h2>Audio</h2><div class=\"plots\">");
    h.push_str(&svg_histogram("Episode duration", "s", &dur, 20));
    h.push_str(&svg_histogram("Loudness (RMS)", "dBFS", &rms, 20));
    h.push_str(&svg_histogram("Peak", "", &peak, 20));
    h.push_str(&svg_histogram("Clipped sample fraction", "", &clip, 20));
    h.push_str(&svg_histogram(
        "Silent 10 ms frame fraction",
        "",
        &silent,
        20,
    ));
    h.push_str("</div>");
    let _ = write!(h, "<p>Synchronization check: {}.</p>", report.sync_check);
    if !report.runs.is_empty() {
        h.push_str("<h2>Runs</h2><table><tr><th>worker</th><th>jobs</th><th>episodes</th><th>wall s</th><th>episodes/s</th><th>audio-s/s</th><th>peak RSS MB</th></tr>");
        for r in &report.runs {
            let _ = write!(h, "<tr><td>{}/{}</td><td>{}</td><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{:.1}</td><td>{:.0}</td></tr>", r.worker, r.workers, r.jobs, r.episodes, r.wall_s, r.episodes as f64 / r.wall_s.max(1e-9), r.audio_seconds / r.wall_s.max(1e-9), r.peak_rss_mb);
        }
        h.push_str("</table><div class=\"plots\">");
        let sum = |f: fn(&RunFigures) -> f64| report.runs.iter().map(f).sum::<f64>();
        let stages = vec![
            ("read + decode".to_string(), sum(|r| r.read_decode_s)),
            ("frame prep".to_string(), sum(|r| r.frame_prep_s)),
            ("model inputs".to_string(), sum(|r| r.inputs_s)),
            ("model (ORT)".to_string(), sum(|r| r.model_s)),
            ("crossfade".to_string(), sum(|r| r.assemble_s)),
            ("resample + align".to_string(), sum(|r| r.align_s)),
            ("write".to_string(), sum(|r| r.write_s)),
        ];
        h.push_str(&svg_bars(
            "CPU time per stage (summed over threads)",
            &stages,
        ));
        h.push_str("</div>");
    }
    h.push_str("</body></html>\n");
    crate::sink::atomic::write(&out.join("report.html"), h.as_bytes())
        .map_err(|e| crate::Error::io(e, "cannot write report.html", out))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_timer_counts_work_not_sleep() {
        let t = CpuTimer::start();
        std::thread::sleep(std::time::Duration::from_millis(60));
        let slept = t.secs();
        let t = CpuTimer::start();
        let mut x = 0u64;
        let wall = std::time::Instant::now();
        while wall.elapsed().as_millis() < 60 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let busy = t.secs();
        assert!(slept < 0.02, "sleeping counted {slept} s of CPU");
        assert!(busy > 0.03, "a 60 ms busy loop counted only {busy} s");
    }
}
