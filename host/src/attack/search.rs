//! Black-box search over demand mixtures: the cross-entropy method on a logistic-normal
//! parametrisation of the simplex (each window's weights are the softmax of a Gaussian vector),
//! and uniform random search on the simplex as its baseline. Both propose a generation of
//! candidates, are told their costs, and propose the next; neither knows what a controller or a
//! simulation is, so they are tested here on costs worked by hand.
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A point of the search: per window, a weight vector on the simplex.
pub type Mixture = Vec<Vec<f64>>;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Optimiser {
    /// The cross-entropy method (logistic-normal, elite refit each generation).
    Cem,
    /// Uniform random mixtures (Dirichlet(1,…,1)) with the same episodes.
    Random,
}

/// The CEM's constants (docs/attack.md says why these).
pub const ELITE_FRACTION: f64 = 0.25;
pub const INITIAL_SIGMA: f64 = 2.0;
pub const MIN_SIGMA: f64 = 0.15;
/// Weight of the elites' fit against the previous distribution.
pub const SMOOTHING: f64 = 0.7;

pub struct Search {
    optimiser: Optimiser,
    /// K groups per window, W windows that vary (1 for one mixture held over the episode).
    k: usize,
    windows: usize,
    mu: Vec<f64>,
    sigma: Vec<f64>,
    seed: u64,
    generation: u64,
    /// The latent points of the generation waiting for costs (CEM).
    latent: Vec<Vec<f64>>,
}

impl Search {
    pub fn new(optimiser: Optimiser, k: usize, windows: usize, seed: u64) -> Search {
        let d = k * windows;
        Search {
            optimiser,
            k,
            windows,
            mu: vec![0.0; d],
            sigma: vec![INITIAL_SIGMA; d],
            seed,
            generation: 0,
            latent: Vec::new(),
        }
    }

    /// `n` candidates of the next generation, from its own stream.
    pub fn propose(&mut self, n: usize) -> Vec<Mixture> {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::derive(
            self.seed,
            crate::seeds::Stream::Attack,
            &[self.generation],
        ));
        self.generation += 1;
        match self.optimiser {
            Optimiser::Random => (0..n)
                .map(|_| {
                    (0..self.windows).map(|_| crate::estimator::policy::uniform_simplex(self.k, &mut rng)).collect()
                })
                .collect(),
            Optimiser::Cem => {
                self.latent = (0..n)
                    .map(|_| {
                        self.mu
                            .iter()
                            .zip(&self.sigma)
                            .map(|(m, s)| {
                                let e: f64 = StandardNormal.sample(&mut rng);
                                m + s * e
                            })
                            .collect()
                    })
                    .collect();
                self.latent.iter().map(|z| self.mixture(z)).collect()
            }
        }
    }

    /// The costs (higher: worse for the controller, what the search wants) of the last
    /// proposal, in its order.
    pub fn tell(&mut self, costs: &[f64]) {
        if self.optimiser != Optimiser::Cem || costs.len() != self.latent.len() || costs.is_empty() {
            return;
        }
        let mut order: Vec<usize> = (0..costs.len()).collect();
        order.sort_by(|a, b| costs[*b].total_cmp(&costs[*a]).then(a.cmp(b)));
        let elites = ((costs.len() as f64 * ELITE_FRACTION).ceil() as usize).clamp(1, costs.len());
        let chosen: Vec<&Vec<f64>> = order[..elites].iter().map(|&i| &self.latent[i]).collect();
        for d in 0..self.mu.len() {
            let mean = chosen.iter().map(|z| z[d]).sum::<f64>() / elites as f64;
            let var = chosen.iter().map(|z| (z[d] - mean).powi(2)).sum::<f64>() / elites as f64;
            self.mu[d] = SMOOTHING * mean + (1.0 - SMOOTHING) * self.mu[d];
            self.sigma[d] = (SMOOTHING * var.sqrt() + (1.0 - SMOOTHING) * self.sigma[d]).max(MIN_SIGMA);
        }
    }

    /// The distribution's centre as a mixture (CEM; uniform for random search).
    pub fn centre(&self) -> Mixture {
        self.mixture(&self.mu)
    }

    fn mixture(&self, z: &[f64]) -> Mixture {
        z.chunks(self.k).map(softmax).collect()
    }
}

fn softmax(z: &[f64]) -> Vec<f64> {
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = z.iter().map(|v| (v - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cost linear in the weights: its maximum is the vertex of the largest coefficient.
    fn linear(m: &Mixture, c: &[f64]) -> f64 {
        m.iter().map(|w| w.iter().zip(c).map(|(a, b)| a * b).sum::<f64>()).sum::<f64>() / m.len() as f64
    }

    fn best_after(opt: Optimiser, c: &[f64], generations: usize, pop: usize, seed: u64) -> f64 {
        let mut s = Search::new(opt, c.len(), 1, seed);
        let mut best = f64::NEG_INFINITY;
        for _ in 0..generations {
            let cands = s.propose(pop);
            let costs: Vec<f64> = cands.iter().map(|m| linear(m, c)).collect();
            best = costs.iter().copied().fold(best, f64::max);
            s.tell(&costs);
        }
        best
    }

    #[test]
    fn candidates_lie_on_the_simplex_and_repeat_with_the_seed() {
        for opt in [Optimiser::Cem, Optimiser::Random] {
            let mut a = Search::new(opt, 4, 3, 9);
            let mut b = Search::new(opt, 4, 3, 9);
            let (ca, cb) = (a.propose(5), b.propose(5));
            assert_eq!(ca, cb);
            for m in &ca {
                assert_eq!(m.len(), 3);
                for w in m {
                    assert_eq!(w.len(), 4);
                    assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12 && w.iter().all(|x| *x >= 0.0));
                }
            }
            // The next generation draws from another stream.
            assert_ne!(a.propose(5), ca);
        }
    }

    #[test]
    fn cem_climbs_to_the_worst_vertex_and_beats_random_search_on_the_same_episodes() {
        // 11 groups, group 7 costs most: the optimum is the vertex e_7 with cost 10; the
        // uniform mixture costs 2.91. 12 generations of 16, over 5 seeds.
        let c: Vec<f64> = (0..11).map(|i| if i == 7 { 10.0 } else { 1.0 + 0.3 * f64::from(i) }).collect();
        let (mut cem_sum, mut random_sum) = (0.0, 0.0);
        for seed in 0..5 {
            let cem = best_after(Optimiser::Cem, &c, 12, 16, seed);
            let random = best_after(Optimiser::Random, &c, 12, 16, seed);
            assert!(cem > random + 1.5, "seed {seed}: CEM {cem} vs random {random}");
            cem_sum += cem;
            random_sum += random;
        }
        assert!(cem_sum / 5.0 > 9.0, "CEM's mean best {}", cem_sum / 5.0);
        assert!(random_sum / 5.0 < 7.0, "random search's mean best {}", random_sum / 5.0);
        let mut s = Search::new(Optimiser::Cem, 11, 1, 5);
        for _ in 0..12 {
            let cands = s.propose(16);
            let costs: Vec<f64> = cands.iter().map(|m| linear(m, &c)).collect();
            s.tell(&costs);
        }
        let centre = s.centre();
        let top = centre[0].iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
        assert_eq!(top, 7, "{centre:?}");
        assert!(centre[0][7] > 0.8, "{centre:?}");
    }

    #[test]
    fn the_uniform_centre_starts_the_cem() {
        let s = Search::new(Optimiser::Cem, 4, 2, 1);
        assert_eq!(s.centre(), vec![vec![0.25; 4]; 2]);
    }
}
