//! A share with its count and its Wilson 95% interval: how every rate the tool prints (the
//! audit's headline, the sync check's tables, the report) is stated.

use serde::Serialize;

/// A proportion with its Wilson 95% interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Proportion {
    pub k: u64,
    pub n: u64,
    pub p: Option<f64>,
    pub wilson95: Option<(f64, f64)>,
}

/// z for a two-sided 95% interval.
pub const Z95: f64 = 1.959_963_984_540_054;

impl Proportion {
    pub fn of(k: u64, n: u64) -> Proportion {
        if n == 0 {
            return Proportion {
                k,
                n,
                p: None,
                wilson95: None,
            };
        }
        let (kf, nf) = (k as f64, n as f64);
        let p = kf / nf;
        let z2 = Z95 * Z95;
        let centre = (p + z2 / (2.0 * nf)) / (1.0 + z2 / nf);
        let half = Z95 * (p * (1.0 - p) / nf + z2 / (4.0 * nf * nf)).sqrt() / (1.0 + z2 / nf);
        Proportion {
            k,
            n,
            p: Some(p),
            wilson95: Some(((centre - half).max(0.0), (centre + half).min(1.0))),
        }
    }
}
