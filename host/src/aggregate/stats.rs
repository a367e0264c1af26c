//! Means over seeds with percentile-bootstrap confidence intervals, seeded.
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// A mean over seeds and its 95 % interval (equal to the mean for one seed: no interval).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    pub n: usize,
    pub mean: f64,
    pub ci_lo: f64,
    pub ci_hi: f64,
}

/// A paired difference A − B over shared seeds, and in how many seeds A was lower.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Diff {
    #[serde(flatten)]
    pub stat: Stat,
    pub a_lower: usize,
}

impl Diff {
    pub fn of(a: &[f64], b: &[f64], resamples: usize, seed: u64) -> Diff {
        let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        Diff { stat: bootstrap(&d, resamples, seed), a_lower: d.iter().filter(|v| **v < 0.0).count() }
    }

    /// Whether the interval leaves out 0 (with more than one seed).
    pub fn excludes_zero(&self) -> bool {
        self.stat.n > 1 && (self.stat.ci_lo > 0.0 || self.stat.ci_hi < 0.0)
    }
}

/// The mean of `values` and the 2.5 % and 97.5 % quantiles of the means of `resamples`
/// resamples with replacement (linear interpolation between order statistics).
pub fn bootstrap(values: &[f64], resamples: usize, seed: u64) -> Stat {
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n.max(1) as f64;
    if n < 2 || resamples == 0 {
        return Stat { n, mean, ci_lo: mean, ci_hi: mean };
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> =
        (0..resamples).map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64).collect();
    means.sort_by(f64::total_cmp);
    Stat { n, mean, ci_lo: quantile(&means, 0.025), ci_hi: quantile(&means, 0.975) }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos - pos.floor());
    let next = sorted[(i + 1).min(sorted.len() - 1)];
    sorted[i] + (next - sorted[i]) * frac
}

/// The stream of one statistic: from the master seed and the statistic's name, so an
/// interval does not change when other arms or metrics are added.
pub fn stream(master: u64, key: &str) -> u64 {
    crate::sweep::plan::fnv1a(key.as_bytes()) ^ master.wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_samples_match_their_exact_bootstrap() {
        // Three seeds: the resampled mean is 1 with probability 1/27 (3.7 % > 2.5 %) and 3
        // likewise, so the interval is exactly [1, 3].
        let s = bootstrap(&[1.0, 2.0, 3.0], 10_000, 7);
        assert_eq!((s.n, s.mean, s.ci_lo, s.ci_hi), (3, 2.0, 1.0, 3.0));
        // Two seeds: means 0, 5, 10 with probabilities 1/4, 1/2, 1/4.
        let s = bootstrap(&[0.0, 10.0], 10_000, 7);
        assert_eq!((s.mean, s.ci_lo, s.ci_hi), (5.0, 0.0, 10.0));
        let s = bootstrap(&[4.5; 6], 1000, 1);
        assert_eq!((s.ci_lo, s.ci_hi), (4.5, 4.5));
        let one = bootstrap(&[3.0], 1000, 1);
        assert_eq!((one.n, one.ci_lo, one.ci_hi), (1, 3.0, 3.0));
    }

    #[test]
    fn a_large_sample_approaches_the_normal_interval() {
        // 200 values 0..199: mean 99.5, sd 57.88; the normal 95 % half-width 1.96·sd/√n = 8.02.
        let v: Vec<f64> = (0..200).map(f64::from).collect();
        let s = bootstrap(&v, 20_000, 3);
        let half = (s.ci_hi - s.ci_lo) / 2.0;
        assert!((half - 8.02).abs() < 0.5, "half-width {half}");
        assert!(((s.ci_hi + s.ci_lo) / 2.0 - 99.5).abs() < 0.5);
    }

    #[test]
    fn same_seed_same_interval_and_pairs_count_wins() {
        // 20 distinct values: the resampled means are nearly all distinct, so another stream
        // moves the quantiles.
        let v: Vec<f64> = (0..20).map(|i| f64::from(i * i % 17) + 0.1 * f64::from(i)).collect();
        assert_eq!(bootstrap(&v, 500, 11), bootstrap(&v, 500, 11));
        assert_ne!(bootstrap(&v, 500, 11), bootstrap(&v, 500, 12));
        let d = Diff::of(&[1.0, 2.0, 3.0], &[2.0, 4.0, 3.5], 1000, 0);
        assert_eq!(d.a_lower, 3);
        assert!((d.stat.mean - (-3.5 / 3.0)).abs() < 1e-12);
        assert!(d.excludes_zero());
        assert!(!Diff::of(&[1.0, 5.0], &[2.0, 4.0], 1000, 0).excludes_zero());
    }
}
