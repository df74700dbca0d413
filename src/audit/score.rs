//! `audit score`: filled sheets (our CSV, or a Label Studio JSON export) against the key →
//! accuracy per annotator and pooled with a Wilson 95% interval, Cohen's kappa and Gwet's AC1
//! between annotators, agreement with the automatic check, the hidden controls each
//! annotator caught, and the disagreements.
//!
//! Rules, as the report states them: the headline is the share of answers "yes" to
//! "synchronized within 100 ms" over the stratified items (controls and `--include-flagged`
//! additions left out), every annotator's answers pooled; "unsure" counts as not confirmed.
//! Kappa and AC1 treat yes / no / unsure as three categories. A control is caught when the
//! answer is "no". Agreement with the automatic check counts items whose check was
//! conclusive and whose answer was yes or no.
//!
//! The sheets themselves are read and checked in `answers.rs`.

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

use crate::audit::answers::{Answer, Sheet};
use crate::audit::key::{Key, KeyItem, CHOICES};
use crate::audit::sample::{Control, Selected};

use crate::transform::synccheck::Verdict;

pub use crate::interval::Proportion;

/// Agreement between two annotators on one question.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Agreement {
    pub n: u64,
    pub observed: Option<f64>,
    /// None when chance agreement is 1 (both gave one answer throughout).
    pub cohen_kappa: Option<f64>,
    pub gwet_ac1: Option<f64>,
}

/// Cohen's kappa and Gwet's AC1 over the categories [`CHOICES`].
pub fn agreement(pairs: &[(&str, &str)]) -> Agreement {
    let q = CHOICES.len();
    let n = pairs.len();
    if n == 0 {
        return Agreement {
            n: 0,
            observed: None,
            cohen_kappa: None,
            gwet_ac1: None,
        };
    }
    let idx = |v: &str| CHOICES.iter().position(|c| *c == v).unwrap_or(0);
    let mut table = vec![vec![0f64; q]; q];
    for (a, b) in pairs {
        table[idx(a)][idx(b)] += 1.0;
    }
    let nf = n as f64;
    let po = (0..q).map(|k| table[k][k]).sum::<f64>() / nf;
    let row: Vec<f64> = (0..q).map(|k| table[k].iter().sum::<f64>() / nf).collect();
    let col: Vec<f64> = (0..q)
        .map(|k| (0..q).map(|j| table[j][k]).sum::<f64>() / nf)
        .collect();
    let pe_k: f64 = (0..q).map(|k| row[k] * col[k]).sum();
    let pe_g: f64 = (0..q)
        .map(|k| {
            let pi = (row[k] + col[k]) / 2.0;
            pi * (1.0 - pi)
        })
        .sum::<f64>()
        / (q - 1) as f64;
    let ratio = |pe: f64| ((1.0 - pe).abs() > 1e-12).then(|| (po - pe) / (1.0 - pe));
    Agreement {
        n: n as u64,
        observed: Some(po),
        cohen_kappa: ratio(pe_k),
        gwet_ac1: ratio(pe_g),
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct AnnotatorScore {
    pub annotator: String,
    pub file: String,
    /// "yes" to synchronized, over the stratified items.
    pub synchronized: Proportion,
    pub relevant: Proportion,
    pub unsure_synchronized: u64,
    /// Controls answered "no" (caught), per kind and all.
    pub controls_caught: Proportion,
    pub shifts_caught: Proportion,
    pub swaps_caught: Proportion,
    /// Agreement with the automatic verdict where both are decided.
    pub agrees_with_check: Proportion,
}

#[derive(Debug, Clone, Serialize)]
pub struct PairScore {
    pub annotators: (String, String),
    pub synchronized: Agreement,
    pub relevant: Agreement,
}

#[derive(Debug, Clone, Serialize)]
pub struct Disagreement {
    pub item_id: String,
    pub episode_index: u64,
    pub dataset: String,
    pub identity: String,
    pub answers: BTreeMap<String, Answer>,
}

/// Everything `audit score` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Score {
    pub audit_id: String,
    pub rules: &'static str,
    /// Stratified items, flagged additions and controls in the key.
    pub items: (usize, usize, usize),
    /// Every annotator's "yes" over the stratified items, pooled (ratings, not items: its
    /// Wilson interval treats 2 x 500 ratings as 1 000 trials; see `synchronized_cluster95`).
    pub synchronized: Proportion,
    /// The pooled share's 95% interval from a bootstrap over items (seeded by the audit id,
    /// 2 000 resamples): ratings of one item are not independent, so this is the interval
    /// to quote beside the paper-comparable pooled share.
    pub synchronized_cluster95: Option<(f64, f64)>,
    /// Items every annotator called synchronized, with a Wilson interval over items.
    pub synchronized_items_agreed: Proportion,
    /// Items at least one annotator called synchronized, over items.
    pub synchronized_items_any: Proportion,
    pub relevant: Proportion,
    /// The pooled headline split by control rate: items at 10 Hz and above, where a frame
    /// (100 ms or less) is within the question's 100 ms, and items below, where it is not.
    pub synchronized_by_rate: RateSplit,
    pub annotators: Vec<AnnotatorScore>,
    pub pairs: Vec<PairScore>,
    pub agrees_with_check: Proportion,
    pub disagreements: Vec<Disagreement>,
}

pub const RULES: &str = "headline = share of \"yes\" to synchronized-within-100-ms over the stratified items, all annotators' ratings pooled (the paper-comparable figure), with a cluster-robust 95% interval from a seeded bootstrap over items; over items, the shares every annotator and at least one annotator confirmed, each with a Wilson interval over items; \"unsure\" counts as not confirmed; controls and flagged additions are left out of it. Kappa and AC1 over yes/no/unsure as three categories. A control is caught by a \"no\". Agreement with the automatic check: items with a conclusive check and a yes/no answer.";

fn count(items: &[&KeyItem], s: &Sheet, q: fn(&Answer) -> &str, want: &str) -> Proportion {
    let k = items
        .iter()
        .filter(|i| s.answers.get(&i.item_id).is_some_and(|a| q(a) == want))
        .count() as u64;
    Proportion::of(k, items.len() as u64)
}

/// The pooled "synchronized" share of items at 10 Hz and above, and below.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RateSplit {
    pub at_10hz_and_above: Proportion,
    pub below_10hz: Proportion,
}

/// Whether an item's frame is within the 100 ms question (10 Hz and above): the sync check's
/// own rule, which judges slower data by one frame.
fn frame_within_tolerance(item: &KeyItem) -> bool {
    use crate::transform::synccheck::{tolerance_ms, TOLERANCE_MS};
    item.control_hz
        .parse::<crate::time::Rate>()
        .is_ok_and(|r| tolerance_ms(r) <= TOLERANCE_MS)
}

fn rate_split(real: &[&KeyItem], sheets: &[Sheet]) -> RateSplit {
    let pooled = |fast: bool| {
        let items: Vec<&KeyItem> = real
            .iter()
            .copied()
            .filter(|i| frame_within_tolerance(i) == fast)
            .collect();
        let (k, n) = sheets.iter().fold((0, 0), |(k, n), s| {
            let p = count(&items, s, sync_q, "yes");
            (k + p.k, n + p.n)
        });
        Proportion::of(k, n)
    };
    RateSplit {
        at_10hz_and_above: pooled(true),
        below_10hz: pooled(false),
    }
}

fn sync_q(a: &Answer) -> &str {
    &a.synchronized
}
fn relevant_q(a: &Answer) -> &str {
    &a.relevant
}

/// Agreement of one sheet with the automatic verdicts: (agreeing, compared).
fn with_check(items: &[&KeyItem], s: &Sheet) -> (u64, u64) {
    let mut agree = 0;
    let mut n = 0;
    for i in items {
        let (Some(c), Some(a)) = (i.auto, s.answers.get(&i.item_id)) else {
            continue;
        };
        let human = match a.synchronized.as_str() {
            "yes" => true,
            "no" => false,
            _ => continue,
        };
        let auto = match c.verdict {
            Verdict::InSync => true,
            Verdict::OutOfSync => false,
            Verdict::Inconclusive => continue,
        };
        n += 1;
        agree += u64::from(human == auto);
    }
    (agree, n)
}

/// Per stratified item, (yes ratings, ratings) to "synchronized".
fn item_ratings(items: &[&KeyItem], sheets: &[Sheet]) -> Vec<(u64, u64)> {
    items
        .iter()
        .map(|it| {
            sheets
                .iter()
                .filter_map(|s| s.answers.get(&it.item_id))
                .fold((0, 0), |(y, n), a| {
                    (y + u64::from(a.synchronized == "yes"), n + 1)
                })
        })
        .collect()
}

/// 95% percentile interval of the pooled share, resampling items with replacement.
fn cluster_bootstrap95(per_item: &[(u64, u64)], seed: &str) -> Option<(f64, f64)> {
    use rand::{Rng as _, SeedableRng as _};
    if per_item.is_empty() {
        return None;
    }
    let digest = <sha2::Sha256 as sha2::Digest>::digest(seed.as_bytes());
    let mut rng = rand_chacha::ChaCha8Rng::from_seed(digest.into());
    let mut shares: Vec<f64> = (0..2000)
        .filter_map(|_| {
            let (mut y, mut n) = (0u64, 0u64);
            for _ in 0..per_item.len() {
                let (a, b) = per_item[rng.random_range(0..per_item.len())];
                y += a;
                n += b;
            }
            (n > 0).then(|| y as f64 / n as f64)
        })
        .collect();
    shares.sort_by(f64::total_cmp);
    let at = |q: f64| shares[((shares.len() - 1) as f64 * q).round() as usize];
    (!shares.is_empty()).then(|| (at(0.025), at(0.975)))
}

/// Scores `sheets` against `key`.
pub fn score(key: &Key, sheets: &[Sheet]) -> Score {
    let of = |sel: Selected| {
        key.items
            .iter()
            .filter(|i| i.selected == sel)
            .collect::<Vec<_>>()
    };
    let (real, flagged, controls) = (
        of(Selected::Stratified),
        of(Selected::Flagged),
        of(Selected::Control),
    );
    let kind = |shift: bool| -> Vec<&KeyItem> {
        controls
            .iter()
            .copied()
            .filter(|i| matches!(i.control, Some(Control::Shift { .. })) == shift)
            .collect()
    };
    let (shifts, swaps) = (kind(true), kind(false));
    let annotators: Vec<AnnotatorScore> = sheets
        .iter()
        .map(|s| {
            let (agree, n) = with_check(&real, s);
            AnnotatorScore {
                annotator: s.annotator.clone(),
                file: s.file.display().to_string(),
                synchronized: count(&real, s, sync_q, "yes"),
                relevant: count(&real, s, relevant_q, "yes"),
                unsure_synchronized: count(&real, s, sync_q, "unsure").k,
                controls_caught: count(&controls, s, sync_q, "no"),
                shifts_caught: count(&shifts, s, sync_q, "no"),
                swaps_caught: count(&swaps, s, sync_q, "no"),
                agrees_with_check: Proportion::of(agree, n),
            }
        })
        .collect();
    let pooled = |f: fn(&AnnotatorScore) -> &Proportion| {
        let (k, n) = annotators
            .iter()
            .fold((0, 0), |(k, n), a| (k + f(a).k, n + f(a).n));
        Proportion::of(k, n)
    };
    let mut pairs = Vec::new();
    for (i, a) in sheets.iter().enumerate() {
        for b in &sheets[i + 1..] {
            let answers = |q: fn(&Answer) -> &str| -> Vec<(&str, &str)> {
                real.iter()
                    .filter_map(|it| {
                        Some((
                            q(a.answers.get(&it.item_id)?),
                            q(b.answers.get(&it.item_id)?),
                        ))
                    })
                    .collect()
            };
            pairs.push(PairScore {
                annotators: (a.annotator.clone(), b.annotator.clone()),
                synchronized: agreement(&answers(sync_q)),
                relevant: agreement(&answers(relevant_q)),
            });
        }
    }
    let disagreements = real
        .iter()
        .chain(&flagged)
        .filter_map(|it| {
            let answers: BTreeMap<String, Answer> = sheets
                .iter()
                .filter_map(|s| Some((s.annotator.clone(), s.answers.get(&it.item_id)?.clone())))
                .collect();
            let differ =
                |q: fn(&Answer) -> &str| answers.values().map(q).collect::<BTreeSet<_>>().len() > 1;
            (differ(sync_q) || differ(relevant_q)).then(|| Disagreement {
                item_id: it.item_id.clone(),
                episode_index: it.episode_index,
                dataset: it.dataset.clone(),
                identity: it.identity.clone(),
                answers,
            })
        })
        .collect();
    let per_item = item_ratings(&real, sheets);
    let items_where = |ok: fn(u64, u64) -> bool| {
        let rated: Vec<&(u64, u64)> = per_item.iter().filter(|(_, n)| *n > 0).collect();
        Proportion::of(
            rated.iter().filter(|(y, n)| ok(*y, *n)).count() as u64,
            rated.len() as u64,
        )
    };
    Score {
        audit_id: key.audit_id.clone(),
        rules: RULES,
        items: (real.len(), flagged.len(), controls.len()),
        synchronized_cluster95: cluster_bootstrap95(&per_item, &key.audit_id),
        synchronized_items_agreed: items_where(|y, n| y == n),
        synchronized_items_any: items_where(|y, _| y > 0),
        synchronized: pooled(|a| &a.synchronized),
        synchronized_by_rate: rate_split(&real, sheets),
        relevant: pooled(|a| &a.relevant),
        agrees_with_check: pooled(|a| &a.agrees_with_check),
        annotators,
        pairs,
        disagreements,
    }
}

fn pct(p: &Proportion) -> String {
    match (p.p, p.wilson95) {
        (Some(v), Some((lo, hi))) => format!(
            "{} ({}/{}; Wilson 95% {:.1}-{:.1}%)",
            crate::report::percent(v),
            p.k,
            p.n,
            100.0 * lo,
            100.0 * hi
        ),
        _ => format!("n/a ({}/{})", p.k, p.n),
    }
}

fn num(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".into(), |x| format!("{x:.3}"))
}

impl Score {
    /// The human-readable report.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "audit {}: {} stratified items, {} flagged additions, {} hidden controls",
            self.audit_id, self.items.0, self.items.1, self.items.2
        );
        let _ = writeln!(
            s,
            "synchronized within 100 ms (pooled ratings, the paper-comparable figure): {}{}",
            pct(&self.synchronized),
            self.synchronized_cluster95
                .map(|(lo, hi)| format!(
                    "; over items (bootstrap) 95% {:.1}-{:.1}%",
                    100.0 * lo,
                    100.0 * hi
                ))
                .unwrap_or_default()
        );
        let r = &self.synchronized_by_rate;
        let _ = writeln!(
            s,
            "  at 10 Hz and above (a frame within 100 ms): {}; below 10 Hz (a frame longer than the 100 ms asked, so judged finer than the video shows): {}",
            pct(&r.at_10hz_and_above),
            pct(&r.below_10hz)
        );
        let _ = writeln!(
            s,
            "  items every annotator confirmed: {}; items at least one confirmed: {}",
            pct(&self.synchronized_items_agreed),
            pct(&self.synchronized_items_any)
        );
        let _ = writeln!(s, "sound relevant (pooled): {}", pct(&self.relevant));
        let _ = writeln!(
            s,
            "humans agree with the automatic check: {}",
            pct(&self.agrees_with_check)
        );
        for a in &self.annotators {
            let _ = writeln!(
                s,
                "  {}: synchronized {}; relevant {}; unsure {}; controls caught {} (shifts {}, swaps {}); agrees with check {}",
                a.annotator,
                pct(&a.synchronized),
                pct(&a.relevant),
                a.unsure_synchronized,
                pct(&a.controls_caught),
                pct(&a.shifts_caught),
                pct(&a.swaps_caught),
                pct(&a.agrees_with_check)
            );
        }
        for p in &self.pairs {
            let _ = writeln!(
                s,
                "  {} vs {}: synchronized agreement {} kappa {} AC1 {}; relevant agreement {} kappa {} AC1 {}",
                p.annotators.0,
                p.annotators.1,
                num(p.synchronized.observed),
                num(p.synchronized.cohen_kappa),
                num(p.synchronized.gwet_ac1),
                num(p.relevant.observed),
                num(p.relevant.cohen_kappa),
                num(p.relevant.gwet_ac1)
            );
        }
        let _ = writeln!(s, "disagreements: {}", self.disagreements.len());
        for d in &self.disagreements {
            let who: Vec<String> = d
                .answers
                .iter()
                .map(|(a, x)| format!("{a}: {}/{}", x.synchronized, x.relevant))
                .collect();
            let _ = writeln!(
                s,
                "  {} episode {} ({}, {}): {}",
                d.item_id,
                d.episode_index,
                d.dataset,
                d.identity,
                who.join("; ")
            );
        }
        let _ = writeln!(s, "rules: {}", self.rules);
        s
    }

    /// The report as a standalone HTML page.
    /// What the pooled share means, and the item-level shares beside it.
    fn item_level_line(&self) -> String {
        format!(
            "Pooled ratings (the paper-comparable figure); over items, 95% {}. Items every annotator confirmed: {}; at least one: {}.",
            self.synchronized_cluster95
                .map_or("n/a".into(), |(lo, hi)| format!("{:.1}-{:.1}% by a bootstrap", 100.0 * lo, 100.0 * hi)),
            pct(&self.synchronized_items_agreed),
            pct(&self.synchronized_items_any)
        )
    }

    pub fn to_html(&self) -> String {
        let esc = |t: &str| {
            t.replace('&', "&amp;")
                .replace('<', "&lt;")
                .replace('>', "&gt;")
                .replace('"', "&quot;")
        };
        let mut h = String::from("<!doctype html><html><head><meta charset=\"utf-8\"><title>OpenX-Sound audit score</title><style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}th{background:#f3f3f3}.big{font-size:22px}</style></head><body>");
        h += &format!("<h1>Audit {}</h1><p class=\"big\">Synchronized within 100 ms: <b>{}</b></p><p>{}</p><p>Sound relevant: {}<br>Humans agree with the automatic check: {}</p><p>{} stratified items, {} flagged additions, {} hidden controls.</p>", esc(&self.audit_id), esc(&pct(&self.synchronized)), esc(&self.item_level_line()), esc(&pct(&self.relevant)), esc(&pct(&self.agrees_with_check)), self.items.0, self.items.1, self.items.2);
        h += "<h2>Annotators</h2><table><tr><th>annotator</th><th>synchronized</th><th>relevant</th><th>unsure</th><th>controls caught</th><th>shifts</th><th>swaps</th><th>agrees with check</th></tr>";
        for a in &self.annotators {
            h += &format!("<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>", esc(&a.annotator), esc(&pct(&a.synchronized)), esc(&pct(&a.relevant)), a.unsure_synchronized, esc(&pct(&a.controls_caught)), esc(&pct(&a.shifts_caught)), esc(&pct(&a.swaps_caught)), esc(&pct(&a.agrees_with_check)));
        }
        h += "</table><h2>Between annotators</h2><table><tr><th>pair</th><th>question</th><th>n</th><th>agreement</th><th>Cohen's kappa</th><th>Gwet's AC1</th></tr>";
        for p in &self.pairs {
            for (q, a) in [("synchronized", &p.synchronized), ("relevant", &p.relevant)] {
                h += &format!("<tr><td>{} / {}</td><td>{q}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>", esc(&p.annotators.0), esc(&p.annotators.1), a.n, num(a.observed), num(a.cohen_kappa), num(a.gwet_ac1));
            }
        }
        h += &format!("</table><h2>Disagreements ({})</h2><table><tr><th>item</th><th>episode</th><th>dataset</th><th>identity</th><th>answers (synchronized/relevant)</th></tr>", self.disagreements.len());
        for d in &self.disagreements {
            let who: Vec<String> = d
                .answers
                .iter()
                .map(|(a, x)| format!("{a}: {}/{}", x.synchronized, x.relevant))
                .collect();
            h += &format!(
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&d.item_id),
                d.episode_index,
                esc(&d.dataset),
                esc(&d.identity),
                esc(&who.join("; "))
            );
        }
        h += &format!(
            "</table><p><small>{}</small></p></body></html>\n",
            esc(self.rules)
        );
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_the_published_intervals() {
        // the paper's figures: 987/1000 -> [97.8%, 99.2%]; 493/500 -> [97.1%, 99.3%].
        let p = Proportion::of(987, 1000);
        let (lo, hi) = p.wilson95.unwrap();
        assert!(
            (lo - 0.978).abs() < 0.0006 && (hi - 0.992).abs() < 0.0006,
            "{lo} {hi}"
        );
        let (lo, hi) = Proportion::of(493, 500).wilson95.unwrap();
        assert!(
            (lo - 0.971).abs() < 0.0006 && (hi - 0.993).abs() < 0.0006,
            "{lo} {hi}"
        );
        assert_eq!(Proportion::of(0, 0).p, None);
    }

    #[test]
    fn kappa_is_undefined_when_both_always_say_the_same_thing() {
        let a = agreement(&[("yes", "yes"); 5]);
        assert_eq!(a.observed, Some(1.0));
        assert_eq!(a.cohen_kappa, None);
        // AC1 stays defined under the kappa paradox.
        assert!(a.gwet_ac1.is_some_and(|v| (v - 1.0).abs() < 1e-12));
    }
}
