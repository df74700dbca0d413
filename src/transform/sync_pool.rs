//! One offset per dataset: the median of its episodes' conclusive sync-check offsets, with a
//! distribution-free 95% interval (order statistics of the binomial), the figure a user quotes
//! beside the per-episode verdicts.

use serde::{Deserialize, Serialize};

/// A dataset's pooled audio-to-video offset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PooledOffset {
    /// Conclusive checks pooled.
    pub checks: usize,
    pub median_ms: f64,
    /// The 95% interval of the median, or `None` below [`MIN_CHECKS`] (where no pair of
    /// order statistics reaches 95%).
    pub interval_ms: Option<(f64, f64)>,
}

/// The fewest checks whose extreme order statistics bound the median at 95% or more
/// (1 - 2 / 2^6 = 96.9%; with 5 it is 93.8%).
pub const MIN_CHECKS: usize = 6;

/// Pools `offsets_ms` (finite values only), or `None` when there is none.
pub fn pool(offsets_ms: &[f64]) -> Option<PooledOffset> {
    let mut v: Vec<f64> = offsets_ms
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median_ms = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    let interval_ms = (n >= MIN_CHECKS).then(|| {
        let k = lower_rank(n);
        (v[k], v[n - 1 - k])
    });
    Some(PooledOffset {
        checks: n,
        median_ms,
        interval_ms,
    })
}

/// The 0-based index k of the lower bound: with r = k + 1 the largest rank such that
/// P(X <= r - 1) <= 2.5% for X ~ Binomial(n, 1/2), the interval [x_(r), x_(n+1-r)] (1-based)
/// covers the median with at least 95%. Needs n >= [`MIN_CHECKS`].
fn lower_rank(n: usize) -> usize {
    // log-space binomial terms: n is an episode count, and 0.5^n underflows past ~1074.
    let ln_half_n = n as f64 * 0.5f64.ln();
    let mut ln_choose = 0.0f64; // ln C(n, 0)
    let mut cdf = 0.0f64;
    let mut r = 0;
    for j in 0..n {
        cdf += (ln_choose + ln_half_n).exp();
        if cdf > 0.025 {
            break;
        }
        r = j + 1;
        ln_choose += ((n - j) as f64).ln() - ((j + 1) as f64).ln();
    }
    r.saturating_sub(1).min((n - 1) / 2)
}

impl PooledOffset {
    /// "+12 ms (95% interval -8 to +30 ms, 41 checks)".
    pub fn to_text(&self) -> String {
        match self.interval_ms {
            Some((lo, hi)) => format!(
                "{:+.0} ms (95% interval {:+.0} to {:+.0} ms, {} checks)",
                self.median_ms, lo, hi, self.checks
            ),
            None => format!(
                "{:+.0} ms ({} check{}: too few for a 95% interval, which needs {MIN_CHECKS})",
                self.median_ms,
                self.checks,
                if self.checks == 1 { "" } else { "s" }
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ranks_are_the_published_ones() {
        // Conover's table of the median's 95% interval: n = 6 -> ranks 1 and 6 (1-based),
        // 10 -> 2 and 9, 20 -> 6 and 15, 100 -> 40 and 61; 0-based lower indices here.
        for (n, k) in [(6, 0), (10, 1), (20, 5), (100, 39)] {
            assert_eq!(lower_rank(n), k, "n = {n}");
        }
    }

    #[test]
    fn the_median_and_its_interval_come_from_the_sorted_offsets() {
        let p = pool(&[30.0, -10.0, 0.0, 10.0, 20.0, f64::NAN, 40.0]).unwrap();
        assert_eq!(p.checks, 6);
        assert_eq!(p.median_ms, 15.0);
        assert_eq!(p.interval_ms, Some((-10.0, 40.0)));
        let few = pool(&[5.0, 7.0]).unwrap();
        assert_eq!((few.median_ms, few.interval_ms), (6.0, None));
        assert!(few.to_text().contains("too few"), "{}", few.to_text());
        assert_eq!(pool(&[]), None);
        // Many checks: the interval narrows around the median.
        let many: Vec<f64> = (0..1000).map(|i| f64::from(i % 100) - 50.0).collect();
        let p = pool(&many).unwrap();
        let (lo, hi) = p.interval_ms.unwrap();
        assert!(
            lo < p.median_ms && p.median_ms < hi && hi - lo <= 10.0,
            "{p:?}"
        );
    }
}
