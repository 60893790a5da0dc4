//! Success rates with their uncertainty.

use serde::Serialize;

/// A success rate from `successes` of `n` trials with its 95 % Wilson interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[allow(missing_docs)]
pub struct Rate {
    pub successes: u32,
    /// Trials.
    pub n: u32,
    /// successes / n (NaN for no trials).
    pub rate: f64,
    /// Lower end of the 95 % Wilson score interval.
    pub low: f64,
    /// Upper end.
    pub high: f64,
}

/// z of a two-sided 95 % interval.
const Z95: f64 = 1.959_963_984_540_054;

impl Rate {
    /// The rate and its Wilson interval (which, unlike the normal
    /// approximation, stays inside [0, 1] and is sensible at 0 or n successes).
    pub fn new(successes: u32, n: u32) -> Self {
        if n == 0 {
            return Self {
                successes,
                n,
                rate: f64::NAN,
                low: 0.0,
                high: 1.0,
            };
        }
        let (k, n_f) = (successes.min(n) as f64, n as f64);
        let p = k / n_f;
        let z2 = Z95 * Z95;
        let centre = (p + z2 / (2.0 * n_f)) / (1.0 + z2 / n_f);
        let half = Z95 * (p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt() / (1.0 + z2 / n_f);
        Self {
            successes,
            n,
            rate: p,
            low: (centre - half).max(0.0),
            high: (centre + half).min(1.0),
        }
    }

    /// `0.60 [0.31, 0.83] (6/10)`; `- (0/0)` without trials.
    pub fn cell(&self) -> String {
        if self.n == 0 {
            return format!("- ({}/0)", self.successes);
        }
        format!(
            "{:.2} [{:.2}, {:.2}] ({}/{})",
            self.rate, self.low, self.high, self.successes, self.n
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_intervals_match_known_values() {
        // 6 of 10: 0.313 .. 0.832; 0 of 10: 0 .. 0.278; 10 of 10: 0.722 .. 1.
        let r = Rate::new(6, 10);
        assert!(
            (r.low - 0.3127).abs() < 1e-3 && (r.high - 0.8318).abs() < 1e-3,
            "{r:?}"
        );
        let r = Rate::new(0, 10);
        assert!(
            r.low.abs() < 1e-12 && (r.high - 0.2775).abs() < 1e-3,
            "{r:?}"
        );
        let r = Rate::new(10, 10);
        assert!(
            (r.high - 1.0).abs() < 1e-12 && (r.low - 0.7225).abs() < 1e-3,
            "{r:?}"
        );
        assert!(Rate::new(0, 0).rate.is_nan());
        assert_eq!(Rate::new(6, 10).cell(), "0.60 [0.31, 0.83] (6/10)");
        assert_eq!(Rate::new(0, 0).cell(), "- (0/0)");
    }
}
