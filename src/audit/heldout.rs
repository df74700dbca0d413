//! The sync check on its held-out suite (`sample/eval.rs`): every episode with every audio
//! variant at known shifts, judged exactly as a build judges a track (the visual impacts of
//! its frames, then `synccheck::check`), and the figures per scene kind, view, rate and
//! variant, each with its counts and a 95% interval. The tuning half and the held-out half
//! are reported apart.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::interval::Proportion;
use crate::pipeline::run::Pool;
use crate::sample::eval::{self, Audio, Kind, View};
use crate::time::Rate;
use crate::transform::impacts::Tracker;
use crate::transform::synccheck::{self, SyncCheck, Verdict};

/// Shifts each episode's track is judged at, ms. Zero five times over (other noise each
/// time): false alarms need as many in-sync checks as the shifts give out-of-sync ones.
pub const SHIFTS_MS: [f64; 13] = [
    -800.0, -500.0, -300.0, -200.0, 200.0, 300.0, 500.0, 800.0, 0.0, 0.0, 0.0, 0.0, 0.0,
];

/// One judged track.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    pub kind: Kind,
    pub view: View,
    pub rate_hz: u64,
    pub audio: Audio,
    pub shift_ms: f64,
    pub held_out: bool,
    pub check: SyncCheck,
}

/// Which trials: the suite's episodes (`per` seeds of every kind, view and rate), filtered.
pub struct Selection<'a> {
    pub per: u64,
    pub kinds: &'a [Kind],
    pub views: &'a [View],
    pub rates: &'a [u64],
    pub audio: &'a [Audio],
    pub shifts: &'a [f64],
}

/// Runs the selection on `jobs` threads (results in suite order, whatever the threads).
pub fn run(sel: &Selection, jobs: usize) -> Vec<Trial> {
    let episodes: Vec<(Kind, View, Rate, u64)> = eval::suite(sel.per)
        .filter(|(k, v, r, _)| {
            sel.kinds.contains(k) && sel.views.contains(v) && sel.rates.contains(&r.num())
        })
        .collect();
    let per_episode = Pool::new(jobs).map(&episodes, |&(kind, view, rate, seed)| {
        let ep = eval::episode(kind, view, rate, seed);
        let mut t = Tracker::new();
        for f in &ep.frames {
            let _ = t.push_rgb8(eval::SIDE as u32, eval::SIDE as u32, f);
        }
        let strength = t.finish().0;
        let mut out = Vec::new();
        for &audio in sel.audio {
            for (rep, &shift) in sel.shifts.iter().enumerate() {
                let track = eval::track(&ep, audio, shift, rep as u64);
                out.push(Trial {
                    kind,
                    view,
                    rate_hz: rate.num(),
                    audio,
                    shift_ms: shift,
                    held_out: ep.held_out(),
                    check: synccheck::check(&strength, rate, &track),
                });
            }
        }
        out
    });
    per_episode.into_iter().flatten().collect()
}

/// The figures of a group of trials.
#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    pub trials: usize,
    /// Conclusive checks of |shift| >= 200 ms, and how many of them were called out of sync.
    pub flagged: Proportion,
    /// Conclusive checks at 0 ms called out of sync.
    pub false_alarms: Proportion,
    /// Checks of any shift that were inconclusive.
    pub inconclusive: Proportion,
    /// Conclusive checks where every reason was `no_onsets`: the audio side saw nothing.
    pub no_onsets: usize,
    /// Least-squares fit of the estimated offset on the shift, over conclusive checks with
    /// |shift| <= 500 ms (the ±1 s search wraps past that).
    pub slope: Option<f64>,
    pub intercept_ms: Option<f64>,
    /// Conclusive estimates within 100 ms of the shift.
    pub within_100ms: Proportion,
}

impl Figures {
    pub fn of(trials: &[&Trial]) -> Figures {
        let conclusive = |t: &&&Trial| t.check.verdict != Verdict::Inconclusive;
        let big: Vec<&&Trial> = trials
            .iter()
            .filter(|t| t.shift_ms.abs() >= 200.0)
            .filter(conclusive)
            .collect();
        let zero: Vec<&&Trial> = trials
            .iter()
            .filter(|t| t.shift_ms == 0.0)
            .filter(conclusive)
            .collect();
        let fit: Vec<(f64, f64)> = trials
            .iter()
            .filter(conclusive)
            .filter(|t| t.shift_ms.abs() <= 500.0)
            .map(|t| (t.shift_ms, f64::from(t.check.offset_ms)))
            .collect();
        let (slope, intercept_ms) = fit_line(&fit);
        let all_conclusive: Vec<&&Trial> = trials.iter().filter(conclusive).collect();
        Figures {
            trials: trials.len(),
            flagged: Proportion::of(
                big.iter()
                    .filter(|t| t.check.verdict == Verdict::OutOfSync)
                    .count() as u64,
                big.len() as u64,
            ),
            false_alarms: Proportion::of(
                zero.iter()
                    .filter(|t| t.check.verdict == Verdict::OutOfSync)
                    .count() as u64,
                zero.len() as u64,
            ),
            inconclusive: Proportion::of(
                trials
                    .iter()
                    .filter(|t| t.check.verdict == Verdict::Inconclusive)
                    .count() as u64,
                trials.len() as u64,
            ),
            no_onsets: trials
                .iter()
                .filter(|t| t.check.inconclusive == Some(synccheck::Why::NoOnsets))
                .count(),
            slope,
            intercept_ms,
            within_100ms: Proportion::of(
                all_conclusive
                    .iter()
                    .filter(|t| (f64::from(t.check.offset_ms) - t.shift_ms).abs() <= 100.0)
                    .count() as u64,
                all_conclusive.len() as u64,
            ),
        }
    }

    /// Whether the figures meet the targets of a rate the check can resolve (10 Hz and up).
    pub fn meets_targets(&self) -> bool {
        let upper = |p: &Proportion| p.p.unwrap_or(1.0);
        self.flagged.p.is_some_and(|p| p >= 0.95)
            && upper(&self.false_alarms) <= 0.05
            && self.slope.is_some_and(|s| (0.9..=1.1).contains(&s))
            && self.intercept_ms.is_some_and(|b| b.abs() <= 40.0)
            && self.inconclusive.p.is_some_and(|p| p <= 0.30)
    }
}

/// Slope and intercept of y on x, least squares.
fn fit_line(xy: &[(f64, f64)]) -> (Option<f64>, Option<f64>) {
    let n = xy.len() as f64;
    if xy.len() < 3 {
        return (None, None);
    }
    let (mx, my) = (
        xy.iter().map(|p| p.0).sum::<f64>() / n,
        xy.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxx: f64 = xy.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return (None, None);
    }
    let sxy: f64 = xy.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let slope = sxy / sxx;
    (Some(slope), Some(my - slope * mx))
}

/// A table row: its group and figures.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub group: String,
    pub figures: Figures,
}

/// The trials of one half grouped by `key`, in key order.
pub fn table(trials: &[Trial], held_out: bool, key: impl Fn(&Trial) -> String) -> Vec<Row> {
    let mut groups: BTreeMap<String, Vec<&Trial>> = BTreeMap::new();
    for t in trials.iter().filter(|t| t.held_out == held_out) {
        groups.entry(key(t)).or_default().push(t);
    }
    groups
        .into_iter()
        .map(|(group, ts)| Row {
            group,
            figures: Figures::of(&ts),
        })
        .collect()
}

fn pct(p: &Proportion) -> String {
    match (p.p, p.wilson95) {
        (Some(v), Some((lo, hi))) => format!(
            "{:>5.1}% {:>3}/{:<3} [{:.0}-{:.0}]",
            100.0 * v,
            p.k,
            p.n,
            100.0 * lo,
            100.0 * hi
        ),
        _ => format!("{:>5}  {:>3}/{:<3}        ", "n/a", p.k, p.n),
    }
}

/// The rows as a text table, with its legend.
pub fn to_text(title: &str, rows: &[Row]) -> String {
    use std::fmt::Write as _;
    let mut s = format!("{title}\n");
    let _ = writeln!(
        s,
        "{:<34} {:>6} {:<24} {:<24} {:>6} {:>7} {:<24} {:<24}",
        "group",
        "trials",
        "flagged |d|>=200",
        "false alarms at 0",
        "slope",
        "icpt ms",
        "inconclusive",
        "within 100 ms"
    );
    for r in rows {
        let f = &r.figures;
        let _ = writeln!(
            s,
            "{:<34} {:>6} {:<24} {:<24} {:>6} {:>7} {:<24} {:<24}",
            r.group,
            f.trials,
            pct(&f.flagged),
            pct(&f.false_alarms),
            f.slope.map_or("n/a".into(), |v| format!("{v:.2}")),
            f.intercept_ms.map_or("n/a".into(), |v| format!("{v:.0}")),
            pct(&f.inconclusive),
            pct(&f.within_100ms),
        );
    }
    let _ = writeln!(
        s,
        "flagged: conclusive checks of a track shifted 200 ms or more called out of sync; false alarms: conclusive checks at 0 ms called out of sync; slope and intercept: estimated offset against the shift (conclusive, |shift| <= 500 ms); [..]: 95% Wilson interval"
    );
    s
}
