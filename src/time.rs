//! The time rules of docs/time.md in exact rational arithmetic: control rates, sample indices, track length.
//!
//! Control rates such as 12.5, 3.75 or 66.6 Hz are not integers and 16000/f_c is often not
//! one either, so rates are kept as reduced fractions and every sample index is a single
//! floor of an integer quotient, never a running sum of rounded step durations.

use std::fmt;
use std::str::FromStr;

/// Audio sample rate of every OpenX-Sound track.
pub const SAMPLE_RATE: u32 = 16_000;

/// A positive rate in Hz as a reduced fraction `num / den`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Rate {
    num: u64,
    den: u64,
}

impl Rate {
    /// `num / den` Hz. Fails on a zero numerator or denominator.
    pub fn new(num: u64, den: u64) -> Result<Rate, String> {
        if num == 0 || den == 0 {
            return Err(format!("rate {num}/{den} Hz is not positive"));
        }
        let g = gcd(num, den);
        Ok(Rate {
            num: num / g,
            den: den / g,
        })
    }

    pub fn hz(num: u64) -> Rate {
        Rate::new(num.max(1), 1).unwrap_or(Rate { num: 1, den: 1 })
    }

    pub fn num(&self) -> u64 {
        self.num
    }

    pub fn den(&self) -> u64 {
        self.den
    }

    pub fn as_f64(&self) -> f64 {
        self.num as f64 / self.den as f64
    }

    /// Converts a float the way a person wrote it: the shortest decimal that round-trips
    /// (`66.6` → 333/5, not the binary value of 66.6).
    pub fn from_f64(v: f64) -> Result<Rate, String> {
        if !v.is_finite() || v <= 0.0 {
            return Err(format!("rate {v} Hz is not a positive finite number"));
        }
        format!("{v}").parse()
    }

    /// Samples at `SAMPLE_RATE` that step `t` starts at: `n_t = floor(t * f_s / f_c)`.
    pub fn sample_index(&self, t: u64) -> u64 {
        sample_index_at(t, SAMPLE_RATE, *self)
    }

    /// Exact length of a track of `steps` control steps: `N = n_T`.
    pub fn track_len(&self, steps: u64) -> u64 {
        self.sample_index(steps)
    }
}

/// `floor(t * fs / rate)`, computed as `floor(t * fs * den / num)` in 128-bit integers.
pub fn sample_index_at(t: u64, fs: u32, rate: Rate) -> u64 {
    // fs * den < 2^96 always fits; times t can pass 2^128 only for step counts no record
    // holds (a plan read from disk can claim any): saturate, never wrap.
    let n = (t as u128)
        .checked_mul(fs as u128 * rate.den as u128)
        .map_or(u128::MAX, |x| x / rate.num as u128);
    u64::try_from(n).unwrap_or(u64::MAX)
}

/// Greatest common divisor (0 with 0 gives 0).
pub fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

impl FromStr for Rate {
    type Err = String;

    /// Accepts `10`, `12.5`, `3.75`, `66.6` (exact decimals) and `30000/1001` (fractions).
    fn from_str(s: &str) -> Result<Rate, String> {
        let s = s.trim();
        let bad =
            || format!("cannot read {s:?} as a rate in Hz (write e.g. 10, 12.5 or 30000/1001)");
        if let Some((n, d)) = s.split_once('/') {
            let n: u64 = n.trim().parse().map_err(|_| bad())?;
            let d: u64 = d.trim().parse().map_err(|_| bad())?;
            return Rate::new(n, d);
        }
        let (int, frac) = s.split_once('.').unwrap_or((s, ""));
        if int.is_empty() && frac.is_empty()
            || !int.chars().chain(frac.chars()).all(|c| c.is_ascii_digit())
        {
            return Err(bad());
        }
        if frac.len() > 9 {
            return Err(format!("rate {s:?} has more than 9 decimals"));
        }
        let den = 10u64.pow(frac.len() as u32);
        let int_v: u64 = if int.is_empty() {
            0
        } else {
            int.parse().map_err(|_| bad())?
        };
        let frac_v: u64 = if frac.is_empty() {
            0
        } else {
            frac.parse().map_err(|_| bad())?
        };
        let num = int_v
            .checked_mul(den)
            .and_then(|v| v.checked_add(frac_v))
            .ok_or_else(bad)?;
        Rate::new(num, den)
    }
}

impl fmt::Display for Rate {
    /// Decimal when the rate has a finite short decimal form (`12.5`), else a fraction.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.den == 1 {
            return write!(f, "{}", self.num);
        }
        let mut d = self.den;
        let (mut twos, mut fives) = (0u32, 0u32);
        while d.is_multiple_of(2) {
            d /= 2;
            twos += 1;
        }
        while d.is_multiple_of(5) {
            d /= 5;
            fives += 1;
        }
        if d == 1 {
            let digits = twos.max(fives);
            let scale = 10u64.pow(digits);
            let scaled = self.num as u128 * scale as u128 / self.den as u128;
            let int = scaled / scale as u128;
            let frac = scaled % scale as u128;
            let frac = format!("{:0width$}", frac, width = digits as usize);
            return write!(f, "{int}.{}", frac.trim_end_matches('0'));
        }
        write!(f, "{}/{}", self.num, self.den)
    }
}

impl serde::Serialize for Rate {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> serde::Deserialize<'de> for Rate {
    /// Numbers (`12.5`) and strings (`"12.5"`, `"30000/1001"`) both work in manifests.
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Rate, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Rate;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a rate in Hz: a positive number or a fraction like \"30000/1001\"")
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Rate, E> {
                Rate::new(v, 1).map_err(E::custom)
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Rate, E> {
                let v = u64::try_from(v)
                    .map_err(|_| E::custom(format!("rate {v} Hz is not positive")))?;
                Rate::new(v, 1).map_err(E::custom)
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Rate, E> {
                Rate::from_f64(v).map_err(E::custom)
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Rate, E> {
                v.parse().map_err(E::custom)
            }
        }
        d.deserialize_any(V)
    }
}

/// The delayed step of a decision at `t_k` with delay `tau_sys`: `tbar_k = max(0, t_k - tau_sys)`.
pub fn delayed_step(t_k: u64, tau_sys: u64) -> u64 {
    t_k.saturating_sub(tau_sys)
}

/// Samples of a `t_win`-second window: `N_win = floor(16000 * T_win)`, with `T_win` exact
/// (seconds as a fraction, e.g. 4 or 0.5).
pub fn window_samples(t_win: Rate) -> u64 {
    // Here the "rate" is a duration in seconds; floor(16000 * num / den).
    (SAMPLE_RATE as u128 * t_win.num() as u128 / t_win.den() as u128) as u64
}

/// First sample index (may be negative: zero padding) of the audio window ending at the
/// latest sample of step `tbar`: `A[i] = audio[n_tbar - N_win + 1 + i]`.
pub fn window_start(n_tbar: u64, n_win: u64) -> i64 {
    n_tbar as i64 - n_win as i64 + 1
}

/// Samples that arrived between two delayed boundaries: `audio[n_prev + 1 ..= n_now]`
/// (from sample 0 when there is no previous decision). Empty when nothing new arrived.
pub fn stream_range(n_prev: Option<u64>, n_now: u64) -> std::ops::Range<u64> {
    let start = n_prev.map_or(0, |p| p + 1);
    start.min(n_now + 1)..n_now + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vsla_index_rules() {
        assert_eq!(delayed_step(5, 2), 3);
        assert_eq!(delayed_step(1, 3), 0);
        assert_eq!(window_samples("4".parse().unwrap()), 64_000);
        assert_eq!(window_samples("0.5".parse().unwrap()), 8_000);
        assert_eq!(window_start(100, 64_000), -63_899);
        assert_eq!(stream_range(None, 5), 0..6);
        assert_eq!(stream_range(Some(5), 9), 6..10);
        assert_eq!(stream_range(Some(9), 9), 10..10);
    }

    #[test]
    fn parses_decimals_exactly() {
        assert_eq!("12.5".parse::<Rate>().unwrap(), Rate::new(25, 2).unwrap());
        assert_eq!("3.75".parse::<Rate>().unwrap(), Rate::new(15, 4).unwrap());
        assert_eq!("66.6".parse::<Rate>().unwrap(), Rate::new(333, 5).unwrap());
        assert_eq!(
            "30000/1001".parse::<Rate>().unwrap(),
            Rate::new(30000, 1001).unwrap()
        );
        assert_eq!(Rate::from_f64(66.6).unwrap(), Rate::new(333, 5).unwrap());
        assert!("0".parse::<Rate>().is_err());
        assert!("ten".parse::<Rate>().is_err());
        assert!("-3".parse::<Rate>().is_err());
        assert!("1e3".parse::<Rate>().is_err());
    }

    #[test]
    fn displays_like_it_was_written() {
        for s in ["3", "3.75", "12.5", "66.6", "30000/1001", "15"] {
            assert_eq!(s.parse::<Rate>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn sample_indices_saturate_instead_of_wrapping() {
        let odd = Rate::new(1, u64::MAX).unwrap();
        assert_eq!(odd.track_len(u64::MAX), u64::MAX);
        assert_eq!(Rate::hz(10).track_len(u64::MAX), u64::MAX);
        assert_eq!(odd.track_len(0), 0);
    }

    #[test]
    fn track_length_and_boundaries_are_exact() {
        for rate in ["3", "3.75", "5", "10", "12.5", "15", "30"] {
            let r: Rate = rate.parse().unwrap();
            for t in 0..2000u64 {
                // floor(t * 16000 / f) with f = num/den, checked against f64 where it is exact enough.
                let want =
                    (t as f64 * 16000.0 * r.den() as f64 / r.num() as f64 + 1e-9).floor() as u64;
                assert_eq!(r.sample_index(t), want, "rate {rate} step {t}");
            }
            // Boundaries partition the track: the sum of step lengths is N.
            let steps = 1234;
            let total: u64 = (0..steps)
                .map(|t| r.sample_index(t + 1) - r.sample_index(t))
                .sum();
            assert_eq!(total, r.track_len(steps));
        }
        assert_eq!("3".parse::<Rate>().unwrap().track_len(3), 16000);
        assert_eq!("15".parse::<Rate>().unwrap().sample_index(1), 1066);
        assert_eq!("15".parse::<Rate>().unwrap().sample_index(2), 2133);
    }
}
