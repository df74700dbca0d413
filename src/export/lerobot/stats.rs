//! LeRobot's feature statistics (meta/stats.json and the per-episode stats columns): min, max,
//! mean, std, count and quantiles of numeric columns and of video frames, and their
//! aggregation across episodes as LeRobot's own aggregate_stats does.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value as Json};

pub(super) const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// One feature's statistics over some frames: per dimension (per channel for videos).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub(super) struct Stat {
    pub(super) min: Vec<f64>,
    pub(super) max: Vec<f64>,
    pub(super) mean: Vec<f64>,
    pub(super) std: Vec<f64>,
    pub(super) count: u64,
    /// q01, q10, q50, q90, q99.
    pub(super) quantiles: Vec<Vec<f64>>,
}

/// Stats of `values` (`frames` rows of `dims` values, row-major).
pub(super) fn stat_of(values: &[f64], dims: usize) -> Stat {
    let frames = values.len() / dims.max(1);
    let mut s = Stat {
        count: frames as u64,
        quantiles: vec![Vec::with_capacity(dims); QUANTILES.len()],
        ..Default::default()
    };
    let mut col = Vec::with_capacity(frames);
    for d in 0..dims {
        col.clear();
        col.extend((0..frames).map(|f| values[f * dims + d]));
        col.sort_by(f64::total_cmp);
        push_sorted(&mut s, &col);
    }
    s
}

/// Stats of a whole track, as [`stat_of`] gives for its values widened to f64, from one
/// sorted f32 copy: half the memory of a widened copy, for tracks up to an hour long.
pub(super) fn stat_of_track(audio: &[f32]) -> Stat {
    let mut col = audio.to_vec();
    // total_cmp orders f32 as it orders their exact f64 widenings: the same sequence.
    col.sort_by(f32::total_cmp);
    let mut s = Stat {
        count: col.len() as u64,
        quantiles: vec![Vec::with_capacity(1); QUANTILES.len()],
        ..Default::default()
    };
    push_sorted(&mut s, &col);
    s
}

/// Appends one dimension's min, max, mean, std and quantiles, from its sorted values
/// (sums taken in sorted order, so both callers give the same bits).
fn push_sorted<T: Copy + Into<f64>>(s: &mut Stat, col: &[T]) {
    let n = col.len().max(1) as f64;
    let mean = col.iter().map(|&x| x.into()).sum::<f64>() / n;
    let var = col
        .iter()
        .map(|&x| (x.into() - mean) * (x.into() - mean))
        .sum::<f64>()
        / n;
    s.min.push(col.first().map_or(0.0, |&x| x.into()));
    s.max.push(col.last().map_or(0.0, |&x| x.into()));
    s.mean.push(mean);
    s.std.push(var.sqrt());
    for (qi, (_, q)) in QUANTILES.iter().enumerate() {
        s.quantiles[qi].push(quantile(col, *q));
    }
}

/// Linear-interpolated quantile of sorted values (numpy's default).
pub(super) fn quantile<T: Copy + Into<f64>>(sorted: &[T], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let (a, b): (f64, f64) = (sorted[lo].into(), sorted[hi].into());
    a + (b - a) * (pos - lo as f64)
}

/// Per-channel stats of RGB frames on LeRobot's [0, 1] scale, from 256-bin histograms.
pub(super) fn image_stat(hist: &[[u64; 256]; 3], frames: u64) -> Stat {
    let mut s = Stat {
        count: frames,
        quantiles: vec![Vec::new(); QUANTILES.len()],
        ..Default::default()
    };
    for h in hist {
        let n = h.iter().sum::<u64>().max(1) as f64;
        let v = |i: usize| i as f64 / 255.0;
        let mean = h
            .iter()
            .enumerate()
            .map(|(i, &c)| v(i) * c as f64)
            .sum::<f64>()
            / n;
        let var = h
            .iter()
            .enumerate()
            .map(|(i, &c)| (v(i) - mean).powi(2) * c as f64)
            .sum::<f64>()
            / n;
        s.min.push(v(h.iter().position(|&c| c > 0).unwrap_or(0)));
        s.max.push(v(h.iter().rposition(|&c| c > 0).unwrap_or(0)));
        s.mean.push(mean);
        s.std.push(var.sqrt());
        for (qi, (_, q)) in QUANTILES.iter().enumerate() {
            let want = q * n;
            let mut acc = 0.0;
            let at = h
                .iter()
                .position(|&c| {
                    acc += c as f64;
                    acc >= want
                })
                .unwrap_or(255);
            s.quantiles[qi].push(v(at));
        }
    }
    s
}

/// LeRobot's aggregation of per-episode stats: min of mins, max of maxes, count-weighted
/// means and pooled variance, count-weighted quantiles.
pub(super) fn aggregate(stats: &[&Stat]) -> Stat {
    let Some(first) = stats.first() else {
        return Stat::default();
    };
    let dims = first.mean.len();
    let total: f64 = stats.iter().map(|s| s.count as f64).sum::<f64>().max(1.0);
    let w = |s: &Stat| s.count as f64 / total;
    let mut out = Stat {
        count: stats.iter().map(|s| s.count).sum(),
        quantiles: vec![vec![0.0; dims]; QUANTILES.len()],
        ..Default::default()
    };
    for d in 0..dims {
        let mean: f64 = stats.iter().map(|s| w(s) * s.mean[d]).sum();
        let second: f64 = stats
            .iter()
            .map(|s| w(s) * (s.std[d].powi(2) + s.mean[d].powi(2)))
            .sum();
        out.min
            .push(stats.iter().map(|s| s.min[d]).fold(f64::INFINITY, f64::min));
        out.max.push(
            stats
                .iter()
                .map(|s| s.max[d])
                .fold(f64::NEG_INFINITY, f64::max),
        );
        out.mean.push(mean);
        out.std.push((second - mean * mean).max(0.0).sqrt());
        for q in 0..QUANTILES.len() {
            out.quantiles[q][d] = stats.iter().map(|s| w(s) * s.quantiles[q][d]).sum();
        }
    }
    out
}

/// Stats as LeRobot's JSON: flat lists, or [C, 1, 1] for a video's channels.
pub(super) fn stat_json(s: &Stat, video: bool) -> Json {
    let v = |x: &Vec<f64>| {
        if video {
            json!(x.iter().map(|c| json!([[c]])).collect::<Vec<_>>())
        } else {
            json!(x)
        }
    };
    let mut m = serde_json::Map::new();
    m.insert("min".into(), v(&s.min));
    m.insert("max".into(), v(&s.max));
    m.insert("mean".into(), v(&s.mean));
    m.insert("std".into(), v(&s.std));
    m.insert("count".into(), json!([s.count]));
    for (i, (name, _)) in QUANTILES.iter().enumerate() {
        m.insert((*name).into(), v(&s.quantiles[i]));
    }
    Json::Object(m)
}
