//! The build report: `report.json` and a self-contained `report.html` with inline SVG plots
//! (`html` writes the page, `plots` draws its plots); this file gathers the figures.
//!
//! Content figures (episodes in/out per dataset, skipped with reasons, durations, loudness,
//! peak, clipping, silence) come from the shard receipts, so they are the same for every
//! run of a plan. Timings, throughput and peak memory are of the runs that built it (one per
//! worker) and naturally differ between runs; they live only here, never in the dataset.

use crate::transform::synccheck::{self, SyncCheck, Verdict};
use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::sink::dataset::{self, EpisodeAudio, ShardReceipt};

mod html;
mod plots;

use html::render_html;

/// The model work of one dataset in one run: windows generated, the model-seconds they
/// cover, and the audio-seconds kept (the rest is padding cropped away).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelWork {
    pub dataset: String,
    pub episodes: u64,
    pub windows: u64,
    pub model_seconds: f64,
    pub audio_seconds: f64,
}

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
    #[serde(default)]
    pub sync_check_s: f64,
    pub write_s: f64,
    /// Per dataset: model-seconds computed against audio-seconds kept.
    #[serde(default)]
    pub model_work: Vec<ModelWork>,
    /// Model runs, and the share of their batch slots that held a window.
    #[serde(default)]
    pub batches: u64,
    #[serde(default)]
    pub batch_fill: f64,
    /// CPU of the whole process (user, system) by the end of its run.
    #[serde(default)]
    pub user_s: f64,
    #[serde(default)]
    pub sys_s: f64,
    /// Wall seconds of planning before the run (reading every record, or the plan cache).
    #[serde(default)]
    pub planning_s: f64,
    #[serde(default)]
    pub plan_from_cache: bool,
    pub peak_rss_mb: f64,
    pub provider: String,
    pub runtime_library: String,
    pub runtime_sha256: String,
}

pub fn run_figures_path(worker: usize) -> String {
    format!("reports/run-worker-{worker:03}.json")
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
    /// dataset.json without its per-episode index, which stays in dataset.json alone.
    pub dataset: dataset::DatasetDoc<dataset::NoIndex>,
    pub duration_s: Summary,
    pub rms_dbfs: Summary,
    pub peak: Summary,
    pub clip_fraction: Summary,
    pub silent_fraction: Summary,
    pub sync_check: SyncSummary,
    /// Written episodes per skill (`manifests/skills.yaml`; `other` = no skill matched).
    pub skills: std::collections::BTreeMap<String, u64>,
    /// Episodes written per robot (the registry's robot of each source dataset; `unknown`
    /// where it names none).
    #[serde(default)]
    pub robots: std::collections::BTreeMap<String, u64>,
    /// The robot mass range of the written episodes, over the robots the registry has a
    /// mass for.
    #[serde(default)]
    pub robot_mass: RobotMassSummary,
    pub runs: Vec<RunFigures>,
    /// `build --sync-model`: the learned sync model's offsets beside the check.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sync_model: Option<crate::audit::second_opinion::ModelReport>,
}

/// Where `build --sync-model` writes the model's offsets, beside dataset.json.
pub const SYNC_MODEL_FILE: &str = "sync-model.json";

/// Robot masses over a build's episodes (`min_kg`/`max_kg` are `None` when no episode's
/// robot has a recorded mass).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct RobotMassSummary {
    pub min_kg: Option<f64>,
    pub max_kg: Option<f64>,
    pub episodes_with_mass: u64,
    pub episodes_without_mass: u64,
    /// Each robot of the build with a recorded mass, in kg.
    pub kg: std::collections::BTreeMap<String, f64>,
}

impl RobotMassSummary {
    /// From episodes per robot, with the registry's masses.
    pub fn of(robots: &std::collections::BTreeMap<String, u64>) -> Self {
        let mut s = Self::default();
        for (robot, &n) in robots {
            let Some(m) = crate::source::registry::robot_mass(robot) else {
                s.episodes_without_mass += n;
                continue;
            };
            s.episodes_with_mass += n;
            s.kg.insert(robot.clone(), m.kg);
        }
        s.min_kg = s.kg.values().copied().reduce(f64::min);
        s.max_kg = s.kg.values().copied().reduce(f64::max);
        s
    }

    /// The statistics table's cell: "2.13 to 17.45 kg (WidowX 2.13 kg, Franka 17.45 kg);
    /// 5 episodes' robots have no recorded mass".
    fn line(&self) -> String {
        let (Some(lo), Some(hi)) = (self.min_kg, self.max_kg) else {
            return "not recorded: no robot of this build has a mass in the registry".to_string();
        };
        let mut by: Vec<(&String, &f64)> = self.kg.iter().collect();
        by.sort_by(|a, b| a.1.total_cmp(b.1).then(a.0.cmp(b.0)));
        let each: Vec<String> = by.iter().map(|(r, kg)| format!("{r} {kg:.2} kg")).collect();
        let range = if lo == hi {
            format!("{lo:.2} kg")
        } else {
            format!("{lo:.2} to {hi:.2} kg")
        };
        let mut line = format!("{range} ({})", each.join(", "));
        if self.episodes_without_mass > 0 {
            let _ = write!(
                line,
                "; {} episodes' robots have no recorded mass",
                self.episodes_without_mass
            );
        }
        line
    }
}

/// The automatic sync check over every written episode.
#[derive(Debug, Clone, Serialize)]
pub struct SyncSummary {
    pub checked: usize,
    pub in_sync: usize,
    pub out_of_sync: usize,
    pub inconclusive: usize,
    pub tolerance_ms: f64,
    /// In sync among the conclusive checks; None when none was conclusive.
    pub in_sync_fraction: Option<f64>,
    /// |offset| of the conclusive checks.
    pub abs_offset_ms: Summary,
    /// How many episodes were checked at each resolution (one control period).
    pub resolutions: Vec<ResolutionCount>,
    /// The verdicts per source dataset, in order of first appearance.
    pub per_dataset: Vec<DatasetSync>,
    /// Every out-of-sync episode, largest offset first.
    pub flagged: Vec<FlaggedEpisode>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct DatasetSync {
    pub dataset: String,
    pub in_sync: usize,
    pub out_of_sync: usize,
    pub inconclusive: usize,
    /// The inconclusive checks by reason (`too_short`, `no_visual_events`, `silence`, ...).
    pub inconclusive_why: std::collections::BTreeMap<String, usize>,
    /// The check's measured rate on this dataset: its episodes' own tracks shifted by
    /// +-200 and +-500 ms, summed ([`synccheck::Probe`]).
    pub shifts_probed: synccheck::Probe,
    /// Episodes whose receipts carry a probe.
    pub probed_episodes: usize,
    /// The dataset's one offset: the median of its conclusive checks with its 95% interval.
    pub pooled: Option<crate::transform::sync_pool::PooledOffset>,
    /// The longest control period among its checks (ms): where it exceeds the tolerance,
    /// an offset under one frame cannot be seen and the verdicts say less.
    pub frame_ms: f32,
}

impl DatasetSync {
    /// Whether one control period is longer than the check's tolerance.
    pub fn frame_limited(&self) -> bool {
        f64::from(self.frame_ms) > synccheck::TOLERANCE_MS
    }
}

impl DatasetSync {
    /// Shifts caught among the probed shifts the check decided (None when it decided none).
    pub fn shifts_caught_share(&self) -> Option<f64> {
        let p = &self.shifts_probed;
        let decided = p.caught + p.missed;
        (decided > 0).then(|| f64::from(p.caught) / f64::from(decided))
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ResolutionCount {
    pub resolution_ms: f32,
    pub episodes: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct FlaggedEpisode {
    pub dataset: String,
    pub episode_index: u64,
    #[serde(flatten)]
    pub check: SyncCheck,
}

/// Signed offsets (ms) of the conclusive sync checks, in episode order.
fn conclusive_offsets(audio: &[(String, EpisodeAudio)]) -> Vec<f64> {
    audio
        .iter()
        .filter_map(|(_, a)| a.sync)
        .filter(|c| c.verdict != Verdict::Inconclusive)
        .map(|c| f64::from(c.offset_ms))
        .collect()
}

fn sync_summary(audio: &[(String, EpisodeAudio)]) -> SyncSummary {
    let checks: Vec<(&str, u64, SyncCheck, Option<synccheck::Probe>)> = audio
        .iter()
        .filter_map(|(d, a)| Some((d.as_str(), a.episode_index, a.sync?, a.probe)))
        .collect();
    let count = |v: Verdict| checks.iter().filter(|c| c.2.verdict == v).count();
    let (in_sync, out_of_sync) = (count(Verdict::InSync), count(Verdict::OutOfSync));
    let conclusive: Vec<f64> = conclusive_offsets(audio).iter().map(|o| o.abs()).collect();
    let mut resolutions: Vec<ResolutionCount> = Vec::new();
    for c in &checks {
        match resolutions
            .iter_mut()
            .find(|r| r.resolution_ms == c.2.resolution_ms)
        {
            Some(r) => r.episodes += 1,
            None => resolutions.push(ResolutionCount {
                resolution_ms: c.2.resolution_ms,
                episodes: 1,
            }),
        }
    }
    resolutions.sort_by(|a, b| a.resolution_ms.total_cmp(&b.resolution_ms));
    let mut per_dataset: Vec<DatasetSync> = Vec::new();
    for &(d, _, c, probe) in &checks {
        let i = match per_dataset.iter().position(|x| x.dataset == d) {
            Some(i) => i,
            None => {
                per_dataset.push(DatasetSync {
                    dataset: d.to_string(),
                    ..DatasetSync::default()
                });
                per_dataset.len() - 1
            }
        };
        let x = &mut per_dataset[i];
        x.frame_ms = x.frame_ms.max(c.resolution_ms);
        if let Some(p) = probe {
            x.probed_episodes += 1;
            x.shifts_probed.caught += p.caught;
            x.shifts_probed.missed += p.missed;
            x.shifts_probed.inconclusive += p.inconclusive;
        }
        match c.verdict {
            Verdict::InSync => x.in_sync += 1,
            Verdict::OutOfSync => x.out_of_sync += 1,
            Verdict::Inconclusive => {
                x.inconclusive += 1;
                let why = c.inconclusive.map_or("unknown", synccheck::Why::as_str);
                *x.inconclusive_why.entry(why.to_string()).or_default() += 1;
            }
        }
    }
    for x in &mut per_dataset {
        let offsets: Vec<f64> = checks
            .iter()
            .filter(|c| c.0 == x.dataset && c.2.verdict != Verdict::Inconclusive)
            .map(|c| f64::from(c.2.offset_ms))
            .collect();
        x.pooled = crate::transform::sync_pool::pool(&offsets);
    }
    let mut flagged: Vec<FlaggedEpisode> = checks
        .iter()
        .filter(|c| c.2.verdict == Verdict::OutOfSync)
        .map(|&(d, e, check, _)| FlaggedEpisode {
            dataset: d.to_string(),
            episode_index: e,
            check,
        })
        .collect();
    flagged.sort_by(|a, b| {
        b.check
            .offset_ms
            .abs()
            .total_cmp(&a.check.offset_ms.abs())
            .then(a.episode_index.cmp(&b.episode_index))
    });
    SyncSummary {
        checked: checks.len(),
        in_sync,
        out_of_sync,
        inconclusive: count(Verdict::Inconclusive),
        tolerance_ms: synccheck::TOLERANCE_MS,
        in_sync_fraction: (!conclusive.is_empty())
            .then(|| in_sync as f64 / conclusive.len() as f64),
        abs_offset_ms: summary(&conclusive),
        resolutions,
        per_dataset,
        flagged,
    }
}

/// Builds the report from a finalized dataset directory and writes report.json and report.html.
pub fn write(out: &Path) -> Result<Report> {
    let dataset = dataset::DatasetDoc::read_summary(out)?;
    let mut audio: Vec<(String, EpisodeAudio)> = Vec::new();
    let mut skills = std::collections::BTreeMap::new();
    for s in &dataset.shards {
        let r: ShardReceipt =
            dataset::read_json(&out.join(dataset::receipt_path(&s.dataset, s.index)))?;
        for e in &r.written {
            let k = if e.skill.is_empty() {
                crate::skills::OTHER
            } else {
                &e.skill
            };
            *skills.entry(k.to_string()).or_insert(0u64) += 1;
        }
        audio.extend(r.audio.into_iter().map(|a| (r.dataset.clone(), a)));
    }
    let mut robots = std::collections::BTreeMap::new();
    for d in &dataset.datasets {
        let r = crate::source::registry::robot(&d.name).unwrap_or("unknown");
        *robots.entry(r.to_string()).or_insert(0u64) += d.written;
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
    let [dur, rms, peak, clip, silent] = audio_columns(&audio);
    let report = Report {
        duration_s: summary(&dur),
        rms_dbfs: summary(&rms),
        peak: summary(&peak),
        clip_fraction: summary(&clip),
        silent_fraction: summary(&silent),
        sync_check: sync_summary(&audio),
        skills,
        robot_mass: RobotMassSummary::of(&robots),
        robots,
        runs,
        sync_model: {
            // A second opinion the report cannot read (an older tool's, or damaged) is left
            // out with a warning: the report of the dataset itself never fails on it.
            let p = out.join(SYNC_MODEL_FILE);
            match p.exists().then(|| dataset::read_json(&p)) {
                Some(Ok(r)) => Some(r),
                Some(Err(e)) => {
                    eprintln!("warning: the report leaves out the sync model's offsets: {e}");
                    None
                }
                None => None,
            }
        },
        dataset,
    };
    dataset::write_json(&out.join("report.json"), &report)?;
    let h = render_html(&report, &audio);
    crate::atomic::write(&out.join("report.html"), h.as_bytes())
        .map_err(|e| crate::Error::io(e, "cannot write report.html", out))?;
    Ok(report)
}

/// Per-episode duration, RMS, peak, clipped and silent fractions, in episode order.
fn audio_columns(audio: &[(String, EpisodeAudio)]) -> [Vec<f64>; 5] {
    let col = |f: fn(&EpisodeAudio) -> f64| audio.iter().map(|(_, a)| f(a)).collect::<Vec<f64>>();
    [
        col(|a| a.seconds),
        col(|a| a.rms_dbfs as f64),
        col(|a| a.peak as f64),
        col(|a| a.clip_fraction as f64),
        col(|a| a.silent_fraction as f64),
    ]
}

/// A share as a percentage that says what was measured: one decimal, more where one decimal
/// would round a miss away (5 of 15 834 missed is 99.97%, never 100.0%) or a hit to 0.
pub fn percent(share: f64) -> String {
    let p = 100.0 * share;
    let mut digits = 1;
    while digits < 6 {
        let shown = format!("{p:.digits$}");
        let v: f64 = shown.parse().unwrap_or(p);
        let rounded_away = (v == 100.0 && p < 100.0) || (v == 0.0 && p > 0.0);
        if !rounded_away {
            return format!("{shown}%");
        }
        digits += 1;
    }
    format!("{p:.digits$}%")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_mass_range_covers_the_robots_with_a_mass_and_counts_the_rest() {
        let robots: std::collections::BTreeMap<String, u64> = [
            ("WidowX", 50),
            ("Franka", 10),
            ("Google Robot", 5),
            ("unknown", 2),
        ]
        .into_iter()
        .map(|(r, n)| (r.to_string(), n))
        .collect();
        let s = RobotMassSummary::of(&robots);
        assert_eq!((s.min_kg, s.max_kg), (Some(2.13), Some(17.45)));
        assert_eq!((s.episodes_with_mass, s.episodes_without_mass), (60, 7));
        assert_eq!(
            s.line(),
            "2.13 to 17.45 kg (WidowX 2.13 kg, Franka 17.45 kg); 7 episodes' robots have no recorded mass"
        );
        let none = RobotMassSummary::of(&[("Google Robot".to_string(), 3)].into());
        assert_eq!((none.min_kg, none.episodes_without_mass), (None, 3));
        assert!(none.line().starts_with("not recorded"));
    }

    #[test]
    fn a_percentage_never_rounds_a_miss_or_a_hit_away() {
        assert_eq!(percent(1.0 - 5.0 / 15_834.0), "99.97%");
        assert_eq!(percent(1.0), "100.0%");
        assert_eq!(percent(0.5), "50.0%");
        assert_eq!(percent(0.0), "0.0%");
        assert_eq!(percent(1.0 / 100_000.0), "0.001%");
    }

    #[test]
    fn sync_summary_counts_verdicts_and_lists_the_flagged_largest_first() {
        let ep = |i: u64, offset_ms: f32, verdict: Verdict, resolution_ms: f32| {
            let a = EpisodeAudio {
                episode_index: i,
                seconds: 1.0,
                peak: 0.5,
                rms_dbfs: -20.0,
                clip_fraction: 0.0,
                silent_fraction: 0.0,
                sync: Some(SyncCheck {
                    offset_ms,
                    correlation: 0.6,
                    peak_to_sidelobe: 5.0,
                    resolution_ms,
                    verdict,
                    inconclusive: (verdict == Verdict::Inconclusive)
                        .then_some(synccheck::Why::NoVisualEvents),
                }),
                probe: Some(synccheck::Probe {
                    caught: 3,
                    missed: 1,
                    inconclusive: 0,
                }),
            };
            ("d".to_string(), a)
        };
        let mut audio = vec![
            ep(0, 10.0, Verdict::InSync, 100.0),
            ep(1, -250.0, Verdict::OutOfSync, 100.0),
            ep(2, 30.0, Verdict::Inconclusive, 333.33),
            ep(3, 600.0, Verdict::OutOfSync, 100.0),
            ep(4, -40.0, Verdict::InSync, 333.33),
        ];
        // An episode from a build without the check counts nowhere.
        let mut unchecked = ep(5, 0.0, Verdict::InSync, 100.0);
        unchecked.1.sync = None;
        audio.push(unchecked);
        audio[4].0 = "e".to_string();
        let s = sync_summary(&audio);
        assert_eq!(
            (s.checked, s.in_sync, s.out_of_sync, s.inconclusive),
            (5, 2, 2, 1)
        );
        assert_eq!(s.in_sync_fraction, Some(0.5));
        assert_eq!(s.abs_offset_ms.count, 4);
        assert_eq!(s.abs_offset_ms.max, 600.0);
        let flagged: Vec<u64> = s.flagged.iter().map(|f| f.episode_index).collect();
        assert_eq!(flagged, vec![3, 1]);
        // The probes of the checked episodes of each dataset, summed.
        let d = &s.per_dataset[0];
        assert_eq!((d.dataset.as_str(), d.probed_episodes), ("d", 4));
        assert_eq!((d.shifts_probed.caught, d.shifts_probed.missed), (12, 4));
        assert_eq!(d.shifts_caught_share(), Some(0.75));
        let res: Vec<(f32, usize)> = s
            .resolutions
            .iter()
            .map(|r| (r.resolution_ms, r.episodes))
            .collect();
        assert_eq!(res, vec![(100.0, 3), (333.33, 2)]);
        let per: Vec<(&str, usize, usize, usize)> = s
            .per_dataset
            .iter()
            .map(|d| (d.dataset.as_str(), d.in_sync, d.out_of_sync, d.inconclusive))
            .collect();
        assert_eq!(per, vec![("d", 1, 2, 1), ("e", 1, 0, 0)]);
        // The page lists the flagged episodes, largest offset first, and the per-dataset table.
        let mut h = String::new();
        html::sync_section(&mut h, &s, &audio);
        let row = |e: u64, ms: &str| format!("<tr><td>d</td><td>{e}</td><td>{ms}</td>");
        let (first, second) = (h.find(&row(3, "600")), h.find(&row(1, "-250")));
        assert!(first.is_some() && second.is_some() && first < second, "{h}");
        assert!(
            h.contains("<tr><td>e</td><td>333 (over the tolerance)</td><td>1</td><td>0</td><td>0</td><td></td><td>-40 ms (1 check: too few for a 95% interval, which needs 6)</td><td>75.0% (3 of 4; 95% interval 30.1-95.4%) of the decided; 0 undecided</td></tr>"),
            "{h}"
        );
        // Why the undecided one is undecided.
        assert!(
            h.contains(
                "<tr><td>d</td><td>333 (over the tolerance)</td><td>1</td><td>2</td><td>1</td><td>no visual events 1</td><td>+10 ms (3 checks: too few for a 95% interval, which needs 6)</td><td>75.0% (12 of 16; 95% interval 50.5-89.8%) of the decided; 0 undecided</td></tr>"
            ),
            "{h}"
        );
        assert!(
            h.contains(
                "of the conclusive checks, 50.0% (2 of 4; 95% interval 15.0-85.0%) are in sync"
            ),
            "{h}"
        );
        // A frame longer than the tolerance is said, with the datasets it holds for.
        assert!(
            h.contains("<b>Frame-limited:</b> one control period is longer than the 100 ms tolerance in d (333 ms a frame), e (333 ms a frame)"),
            "{h}"
        );
        assert_eq!(s.per_dataset[0].pooled.unwrap().median_ms, 10.0);
        assert_eq!(sync_summary(&[]).in_sync_fraction, None);
    }
}
