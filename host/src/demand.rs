//! From demand groups to vehicles: the mixer and the per-window sampler.
//!
//! All groups of a scenario are laid over one table of OD pairs, so a group is a rate vector
//! λ^(k) and a mixture is λ_mix = Σ_k w_k λ^(k). For a window of T seconds starting at t0, each
//! pair with rate λ gets a Poisson number of vehicles with mean λ·T/3600, departure times drawn
//! uniformly in [t0, t0 + T) and sorted, and a speed factor N(1, σ) clipped to SUMO's default
//! bounds [0.2, 2]. The sampler only reads its own seeded stream, never the simulation.
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Poisson};
use std::collections::HashMap;

use networks::{DemandGroup, EdgeName};

/// Standard deviation of the per-vehicle speed factor.
pub const SPEED_FACTOR_STD: f64 = 0.1;

/// Every OD pair of every group, with each group's rate per pair.
#[derive(Debug, Clone)]
pub struct DemandTable {
    pub pairs: Vec<(EdgeName, EdgeName)>,
    pub group_names: Vec<String>,
    /// `rates[k][p]`: veh/h of group k on pair p (its mean when it has a time profile).
    pub rates: Vec<Vec<f64>>,
    /// `profiles[k][w][p]`: veh/h of group k on pair p in window w of an episode (cycling);
    /// empty for a constant group.
    pub profiles: Vec<Vec<Vec<f64>>>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MixError {
    #[error("mixture has {got} weights, there are {expected} groups")]
    Length { expected: usize, got: usize },
    #[error("mixture weights must be finite, non-negative and sum to 1 (sum is {sum})")]
    NotSimplex { sum: f64 },
}

impl DemandTable {
    pub fn new<'a>(groups: impl IntoIterator<Item = &'a DemandGroup>) -> DemandTable {
        let groups: Vec<&DemandGroup> = groups.into_iter().collect();
        let mut index: HashMap<(EdgeName, EdgeName), usize> = HashMap::new();
        let mut pairs = Vec::new();
        for g in &groups {
            for p in &g.pairs {
                let key = (p.origin.clone(), p.dest.clone());
                if !index.contains_key(&key) {
                    index.insert(key.clone(), pairs.len());
                    pairs.push(key);
                }
            }
        }
        let spread = |g: &DemandGroup, value: &dyn Fn(usize) -> f64| {
            let mut r = vec![0.0; pairs.len()];
            for (i, p) in g.pairs.iter().enumerate() {
                // Duplicate rows for one pair add up.
                r[index[&(p.origin.clone(), p.dest.clone())]] += value(i);
            }
            r
        };
        let rates = groups.iter().map(|g| spread(g, &|i| g.pairs[i].veh_per_hour)).collect();
        let profiles = groups
            .iter()
            .map(|g| g.profile.iter().map(|w| spread(g, &|i| w.get(i).copied().unwrap_or(0.0))).collect::<Vec<_>>())
            .collect();
        DemandTable { pairs, group_names: groups.iter().map(|g| g.name.clone()).collect(), rates, profiles }
    }

    /// Group k's rates in window `w` of an episode: its profile's window (cycling), or its
    /// constant rates.
    pub fn rates_at(&self, k: usize, w: usize) -> Option<&[f64]> {
        match self.profiles.get(k) {
            Some(p) if !p.is_empty() => Some(&p[w % p.len()]),
            _ => self.rates.get(k).map(Vec::as_slice),
        }
    }

    pub fn n_groups(&self) -> usize {
        self.rates.len()
    }

    /// λ_mix = Σ_k w_k λ^(k) over the first `w.len()` groups, each at window `window` of the
    /// episode ([`DemandTable::rates_at`]); `w` must lie on the simplex.
    pub fn mix(&self, w: &[f64], window: usize) -> Result<Vec<f64>, MixError> {
        if w.len() > self.rates.len() || w.is_empty() {
            return Err(MixError::Length { expected: self.rates.len(), got: w.len() });
        }
        let sum: f64 = w.iter().sum();
        if w.iter().any(|x| !x.is_finite() || *x < 0.0) || (sum - 1.0).abs() > 1e-6 {
            return Err(MixError::NotSimplex { sum });
        }
        let mut out = vec![0.0; self.pairs.len()];
        for (k, wk) in w.iter().enumerate() {
            let Some(rk) = self.rates_at(k, window) else { continue };
            if *wk > 0.0 {
                out.iter_mut().zip(rk).for_each(|(o, r)| *o += wk * r);
            }
        }
        Ok(out)
    }
}

/// Where a window's demand comes from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum WindowDemand {
    /// Group k of the environment's demand table (0-based).
    Group(usize),
    /// Explicit per-pair rates (a mixture).
    Rates(Vec<f64>),
}

/// One vehicle to insert.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedVehicle {
    pub pair: usize,
    pub depart: f64,
    pub speed_factor: f64,
}

/// Samples the vehicles of one window from per-pair rates (veh/h), in pair order and, within a
/// pair, by departure time.
pub fn sample_window(rates: &[f64], t0: f64, window_s: f64, seed: u64) -> Vec<PlannedVehicle> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let speed = Normal::new(1.0, SPEED_FACTOR_STD).unwrap_or_else(|_| unreachable!("valid std"));
    let mut out = Vec::new();
    for (pair, &rate) in rates.iter().enumerate() {
        let mean = rate * window_s / 3600.0;
        if mean <= 0.0 {
            continue;
        }
        let n = match Poisson::new(mean) {
            Ok(p) => p.sample(&mut rng) as usize,
            Err(_) => continue,
        };
        let mut times: Vec<f64> = (0..n).map(|_| t0 + rng.random::<f64>() * window_s).collect();
        times.sort_by(f64::total_cmp);
        for depart in times {
            let speed_factor = speed.sample(&mut rng).clamp(0.2, 2.0);
            out.push(PlannedVehicle { pair, depart, speed_factor });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use networks::OdRate;

    fn group(name: &str, rows: &[(&str, &str, f64)]) -> DemandGroup {
        DemandGroup {
            name: name.into(),
            pairs: rows
                .iter()
                .map(|(o, d, r)| OdRate { origin: (*o).into(), dest: (*d).into(), veh_per_hour: *r })
                .collect(),
            profile: Vec::new(),
        }
    }

    #[test]
    fn mixture_rates_by_hand() {
        let a = group("a", &[("o1", "d1", 100.0), ("o2", "d2", 40.0)]);
        let b = group("b", &[("o2", "d2", 10.0), ("o3", "d3", 60.0)]);
        let t = DemandTable::new([&a, &b]);
        assert_eq!(t.pairs.len(), 3);
        // 0.25 * (100, 40, 0) + 0.75 * (0, 10, 60) = (25, 17.5, 45)
        assert_eq!(t.mix(&[0.25, 0.75], 0).unwrap(), [25.0, 17.5, 45.0]);
        assert_eq!(t.mix(&[1.0, 0.0], 0).unwrap(), t.rates[0]);
        assert!(matches!(t.mix(&[0.5, 0.6], 0), Err(MixError::NotSimplex { .. })));
        assert!(matches!(t.mix(&[-0.5, 1.5], 0), Err(MixError::NotSimplex { .. })));
        assert!(matches!(t.mix(&[0.2, 0.3, 0.5], 0), Err(MixError::Length { .. })));
        assert!(matches!(t.mix(&[f64::NAN, 1.0], 0), Err(MixError::NotSimplex { .. })));
    }

    #[test]
    fn poisson_counts_have_the_right_mean_and_variance() {
        // 360 veh/h over 600 s: mean 60 per window. Over 400 windows the sample mean has std
        // sqrt(60/400) = 0.39, the variance estimate about 60 * sqrt(2/400) = 4.2.
        let counts: Vec<f64> = (0..400).map(|s| sample_window(&[360.0], 0.0, 600.0, s).len() as f64).collect();
        let mean = counts.iter().sum::<f64>() / counts.len() as f64;
        let var = counts.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / (counts.len() - 1) as f64;
        assert!((mean - 60.0).abs() < 2.0, "mean {mean}");
        assert!((var - 60.0).abs() < 15.0, "variance {var}");
    }

    #[test]
    fn departures_are_uniform_in_the_window_and_sorted() {
        let v = sample_window(&[3600.0 * 10.0], 600.0, 600.0, 3);
        assert!(v.windows(2).all(|w| w[0].depart <= w[1].depart));
        assert!(v.iter().all(|x| (600.0..1200.0).contains(&x.depart)));
        // Mean of U(600, 1200) is 900; with ~6000 draws its std is 173/sqrt(6000) = 2.2.
        let mean = v.iter().map(|x| x.depart).sum::<f64>() / v.len() as f64;
        assert!((mean - 900.0).abs() < 10.0, "{mean}");
        let first_half = v.iter().filter(|x| x.depart < 900.0).count() as f64 / v.len() as f64;
        assert!((first_half - 0.5).abs() < 0.03);
        let sf = v.iter().map(|x| x.speed_factor).sum::<f64>() / v.len() as f64;
        assert!((sf - 1.0).abs() < 0.01, "{sf}");
    }

    #[test]
    fn same_seed_same_vehicles_and_zero_rates_give_none() {
        assert_eq!(
            sample_window(&[100.0, 0.0, 50.0], 0.0, 600.0, 9),
            sample_window(&[100.0, 0.0, 50.0], 0.0, 600.0, 9)
        );
        assert_ne!(sample_window(&[100.0], 0.0, 600.0, 9), sample_window(&[100.0], 0.0, 600.0, 10));
        assert!(sample_window(&[0.0, 0.0], 0.0, 600.0, 1).is_empty());
        assert!(sample_window(&[100.0, 0.0], 0.0, 600.0, 1).iter().all(|v| v.pair == 0));
    }
}
