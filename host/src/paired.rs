//! Intervals over an evaluation's rollouts. Rollout r of group g has the same seeds for every
//! controller (eval.rs), so two controllers' rollouts pair up: the difference per rollout
//! removes the demand's own variation, and a t-interval of those differences says whether a
//! group got better or worse beyond the noise of the rollouts.
use serde::Serialize;

/// Mean and 95 % t-interval of a set of values (rollouts), or of paired differences.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    pub mean: f64,
    /// Half the width of the two-sided 95 % Student-t interval: t(0.975, n − 1) · sd / √n.
    pub half_width: f64,
    pub n: usize,
}

impl Interval {
    /// `None` for fewer than two values: one rollout gives no spread.
    pub fn of(values: &[f64]) -> Option<Interval> {
        let n = values.len();
        if n < 2 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        Some(Interval { mean, half_width: t_975(n - 1) * (var / n as f64).sqrt(), n })
    }

    /// `b − a` rollout by rollout; `None` unless both have the same two or more rollouts.
    pub fn paired(a: &[f64], b: &[f64]) -> Option<Interval> {
        if a.len() != b.len() {
            return None;
        }
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
        Interval::of(&d)
    }

    pub fn low(&self) -> f64 {
        self.mean - self.half_width
    }

    pub fn high(&self) -> f64 {
        self.mean + self.half_width
    }

    /// Whether 0 lies outside the interval (a difference beyond the rollouts' noise).
    pub fn excludes_zero(&self) -> bool {
        self.low() > 0.0 || self.high() < 0.0
    }
}

/// The 0.975 quantile of Student's t with `df` degrees of freedom (exact to the 3 decimals of
/// the usual tables up to 30, then the normal approximation's series in 1/df).
pub fn t_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => TABLE[df - 1],
        _ => {
            // Cornish–Fisher expansion around z = 1.959964.
            let z: f64 = 1.959964;
            let v = df as f64;
            z + (z.powi(3) + z) / (4.0 * v) + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * v * v)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_paired_interval_matches_one_computed_by_hand() {
        // Differences 1, 2, 0: mean 1, sd 1, n 3, t(2) = 4.303, half width 4.303 / √3 = 2.4843.
        let i = Interval::paired(&[1.0, 2.0, 3.0], &[2.0, 4.0, 3.0]).unwrap();
        assert_eq!(i.mean, 1.0);
        assert!((i.half_width - 4.303 / 3f64.sqrt()).abs() < 1e-12, "{i:?}");
        assert!(!i.excludes_zero(), "[-1.48, 3.48] holds 0");
        // The same shift on every rollout: no spread, so any shift is beyond the noise.
        let j = Interval::paired(&[10.0, 20.0], &[9.0, 19.0]).unwrap();
        assert_eq!((j.mean, j.half_width), (-1.0, 0.0));
        assert!(j.excludes_zero());
    }

    #[test]
    fn one_rollout_or_unpaired_rollouts_give_no_interval() {
        assert_eq!(Interval::of(&[3.0]), None);
        assert_eq!(Interval::paired(&[1.0, 2.0], &[1.0]), None);
    }

    #[test]
    fn the_t_quantile_meets_the_normal_one_smoothly() {
        // Tables: t(0.975, 40) = 2.021, t(0.975, 120) = 1.980.
        assert!((t_975(40) - 2.021).abs() < 2e-3, "{}", t_975(40));
        assert!((t_975(120) - 1.980).abs() < 1e-3, "{}", t_975(120));
        assert!(t_975(31) < t_975(30) && t_975(31) > 2.03, "{} {}", t_975(30), t_975(31));
    }
}
