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

impl Optimiser {
    /// The CEM's refit, as an attack's progress file names it: kept costs were measured on
    /// the candidates a refit proposed, so a kept search resumes only under the same one.
    /// None for random search, whose candidates do not depend on costs.
    pub fn refit(self) -> Option<&'static str> {
        match self {
            Optimiser::Cem => Some("ranked-half"),
            Optimiser::Random => None,
        }
    }
}

/// The CEM's constants (docs/attack.md says why these).
/// The elites: the better half of a generation, weighted by rank (see `Recombination`).
pub const ELITE_FRACTION: f64 = 0.5;
pub const INITIAL_SIGMA: f64 = 2.0;
pub const MIN_SIGMA: f64 = 0.15;
/// Weight of the elites' fit against the previous distribution.
pub const SMOOTHING: f64 = 0.7;

/// How the CEM refits its distribution to a generation's elites.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recombination {
    /// Weights falling with the rank, ln(n + ½) − ln(i), over the better half (as in CMA-ES):
    /// the worst elite counts little, so two elites at different vertices do not pull the centre
    /// to the edge between them, where a cost high at the vertices is low.
    Ranked,
    /// The top quarter, equally weighted (the builds before this one; kept to measure against).
    TopQuarter,
}

pub struct Search {
    optimiser: Optimiser,
    recombination: Recombination,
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
            recombination: Recombination::Ranked,
            k,
            windows,
            mu: vec![0.0; d],
            sigma: vec![INITIAL_SIGMA; d],
            seed,
            generation: 0,
            latent: Vec::new(),
        }
    }

    /// The same search with another refit (to measure the choice against).
    pub fn with_recombination(mut self, recombination: Recombination) -> Search {
        self.recombination = recombination;
        self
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
        let weights = elite_weights(self.recombination, costs.len());
        let chosen: Vec<&Vec<f64>> = order[..weights.len()].iter().map(|&i| &self.latent[i]).collect();
        for d in 0..self.mu.len() {
            let mean = chosen.iter().zip(&weights).map(|(z, w)| w * z[d]).sum::<f64>();
            let var = chosen.iter().zip(&weights).map(|(z, w)| w * (z[d] - mean).powi(2)).sum::<f64>();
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

/// The refit's weights of the best, second best, … candidate of a generation of `n` (they sum
/// to 1; their number is the elites').
fn elite_weights(recombination: Recombination, n: usize) -> Vec<f64> {
    let raw: Vec<f64> = match recombination {
        Recombination::Ranked => {
            let elites = ((n as f64 * ELITE_FRACTION).floor() as usize).clamp(1, n);
            (1..=elites).map(|i| (elites as f64 + 0.5).ln() - (i as f64).ln()).collect()
        }
        Recombination::TopQuarter => vec![1.0; ((n as f64 * 0.25).ceil() as usize).clamp(1, n)],
    };
    let total: f64 = raw.iter().sum();
    raw.iter().map(|w| w / total).collect()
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

    /// A cost convex in the weights, Σ c_k w_k²: high at the vertices, low between them, as
    /// waiting is when demand piles onto few entry points (docs/results.md); its maximum is
    /// the vertex of the largest coefficient.
    fn convex(m: &Mixture, c: &[f64]) -> f64 {
        m.iter().map(|w| w.iter().zip(c).map(|(x, a)| a * x * x).sum::<f64>()).sum::<f64>() / m.len() as f64
    }

    /// A cost concave in the weights with its maximum 10 inside the simplex, at `peak`.
    fn interior(m: &Mixture, peak: &[f64]) -> f64 {
        let d: f64 = m.iter().map(|w| w.iter().zip(peak).map(|(a, b)| (a - b).powi(2)).sum::<f64>()).sum();
        10.0 - 20.0 * d / m.len() as f64
    }

    type Cost<'a> = &'a dyn Fn(&Mixture) -> f64;

    fn best_with(opt: Optimiser, r: Recombination, k: usize, cost: Cost, gp: (usize, usize), seed: u64) -> f64 {
        let mut s = Search::new(opt, k, 1, seed).with_recombination(r);
        let mut best = f64::NEG_INFINITY;
        for _ in 0..gp.0 {
            let cands = s.propose(gp.1);
            let costs: Vec<f64> = cands.iter().map(cost).collect();
            best = costs.iter().copied().fold(best, f64::max);
            s.tell(&costs);
        }
        best
    }

    fn best_after(opt: Optimiser, c: &[f64], generations: usize, pop: usize, seed: u64) -> f64 {
        best_with(opt, Recombination::Ranked, c.len(), &|m| linear(m, c), (generations, pop), seed)
    }

    fn mean_best(opt: Optimiser, r: Recombination, k: usize, cost: Cost, gp: (usize, usize), seeds: u64) -> f64 {
        (0..seeds).map(|seed| best_with(opt, r, k, cost, gp, seed)).sum::<f64>() / seeds as f64
    }

    /// 11 groups, group 7 costs most (10), the others 1.0 + 0.3 i.
    fn coefficients() -> Vec<f64> {
        (0..11).map(|i| if i == 7 { 10.0 } else { 1.0 + 0.3 * f64::from(i) }).collect()
    }

    /// A peak inside the simplex, like the queue's worst mixture found on the grid.
    fn peak() -> Vec<f64> {
        let mut p = vec![0.3 / 8.0; 11];
        (p[0], p[1], p[2]) = (0.3, 0.25, 0.15);
        p
    }

    #[test]
    fn the_refit_weights_fall_with_the_rank_by_hand() {
        // ln 4.5 − ln i for i = 1..4: 1.5041, 0.8109, 0.4055, 0.1178, summing to 2.8383.
        let w = elite_weights(Recombination::Ranked, 8);
        let by_hand = [0.52993, 0.28570, 0.14285, 0.04151];
        assert_eq!(w.len(), 4);
        for (a, b) in w.iter().zip(by_hand) {
            assert!((a - b).abs() < 1e-4, "{w:?}");
        }
        assert_eq!(elite_weights(Recombination::TopQuarter, 8), vec![0.5, 0.5]);
        assert_eq!(elite_weights(Recombination::Ranked, 1), vec![1.0]);
        assert_eq!(elite_weights(Recombination::Ranked, 3), vec![1.0]);
    }

    #[test]
    fn ranked_refit_finds_more_of_a_vertex_high_cost_than_the_top_quarter() {
        // The adversary protocol's 5 generations of 8 (docs/results.md), 40 seeds; the optimum
        // is the vertex e_7 at 10, the uniform mixture costs 0.26.
        let c = coefficients();
        let cost = |m: &Mixture| convex(m, &c);
        let ranked = mean_best(Optimiser::Cem, Recombination::Ranked, 11, &cost, (5, 8), 40);
        let quarter = mean_best(Optimiser::Cem, Recombination::TopQuarter, 11, &cost, (5, 8), 40);
        let random = mean_best(Optimiser::Random, Recombination::Ranked, 11, &cost, (5, 8), 40);
        assert!(ranked > quarter + 0.4, "ranked {ranked}, top quarter {quarter}");
        assert!(quarter > 2.0 * random, "top quarter {quarter}, random {random}");
        // Inside the simplex it loses nothing.
        let p = peak();
        let cost = |m: &Mixture| interior(m, &p);
        let ranked = mean_best(Optimiser::Cem, Recombination::Ranked, 11, &cost, (5, 8), 40);
        let quarter = mean_best(Optimiser::Cem, Recombination::TopQuarter, 11, &cost, (5, 8), 40);
        assert!(ranked > quarter - 0.1, "ranked {ranked}, top quarter {quarter}");
    }

    /// docs/attack.md's table: `cargo nextest run --release --workspace --run-ignored only -E 'test(cem_table)' --no-capture`.
    #[test]
    #[ignore]
    fn cem_table() {
        let c = coefficients();
        let p = peak();
        let costs: [(&str, Cost); 3] =
            [("linear", &|m| linear(m, &c)), ("convex", &|m| convex(m, &c)), ("interior", &|m| interior(m, &p))];
        for gp in [(5, 8), (6, 8), (12, 16)] {
            for (name, cost) in costs {
                let row = [
                    (Optimiser::Random, Recombination::Ranked),
                    (Optimiser::Cem, Recombination::TopQuarter),
                    (Optimiser::Cem, Recombination::Ranked),
                ]
                .map(|(o, r)| format!("{:.2}", mean_best(o, r, 11, cost, gp, 40)));
                println!("| {} × {} | {name} | {} |", gp.0, gp.1, row.join(" | "));
            }
        }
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
        let c = coefficients();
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
