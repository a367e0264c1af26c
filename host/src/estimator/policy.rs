//! The estimator's distribution over the simplex, given the backbone's logits: sampling, the
//! log-density of what was sampled, and its gradient with respect to the logits and log σ.
//!
//! - Logistic-normal (the paper's softmax policy as the authors ran it, algorithms.md §3.4):
//!   z ~ N(μ, diag σ²) with μ the logits and a learnable state-independent log σ, w = softmax(z).
//!   The action is z; log μ(z|s) = Σ_k −½((z_k−μ_k)/σ_k)² − log σ_k − ½ log 2π.
//! - Dirichlet (an option): α_k = softplus(μ_k) + α_min, w ~ Dir(α), log-density of w on the simplex.
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Gamma, StandardNormal};

/// Which distribution the estimator samples from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    LogisticNormal,
    Dirichlet,
}

/// Smallest Dirichlet concentration, so a very negative logit cannot make α vanish.
pub const ALPHA_MIN: f64 = 1e-2;
/// Smallest weight used inside a logarithm.
const W_MIN: f64 = 1e-12;

/// What was sampled for one window: the action the log-density is taken of (z for the
/// logistic-normal, w for the Dirichlet) and the mixture weights it maps to.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sample {
    pub action: Vec<f64>,
    pub weights: Vec<f64>,
}

/// softmax, shifted by the maximum; uniform when the input is not finite.
pub fn softmax(z: &[f64]) -> Vec<f64> {
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return vec![1.0 / z.len() as f64; z.len()];
    }
    let e: Vec<f64> = z.iter().map(|x| (x - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|x| x / s).collect()
}

fn softplus(x: f64) -> f64 {
    if x > 30.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Dirichlet concentrations from logits.
pub fn concentrations(logits: &[f64]) -> Vec<f64> {
    logits.iter().map(|&l| softplus(l) + ALPHA_MIN).collect()
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error below 1e-13).
pub fn ln_gamma(x: f64) -> f64 {
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// ψ(x) = d ln Γ(x) / dx for x > 0: recurrence up to 10, then the asymptotic series.
pub fn digamma(mut x: f64) -> f64 {
    let mut acc = 0.0;
    while x < 10.0 {
        acc -= 1.0 / x;
        x += 1.0;
    }
    let f = 1.0 / (x * x);
    acc + x.ln() - 0.5 / x - f * (1.0 / 12.0 - f * (1.0 / 120.0 - f * (1.0 / 252.0 - f * (1.0 / 240.0 - f / 132.0))))
}

/// Draws a sample for one state.
pub fn sample(kind: PolicyKind, logits: &[f64], log_std: &[f64], rng: &mut ChaCha8Rng) -> Sample {
    match kind {
        PolicyKind::LogisticNormal => shifted(logits, log_std, &standard_normal(logits.len(), rng)),
        PolicyKind::Dirichlet => {
            let g: Vec<f64> = concentrations(logits)
                .iter()
                .map(|&a| Gamma::new(a, 1.0).map(|d| d.sample(rng)).unwrap_or(0.0).max(1e-300))
                .collect();
            let s: f64 = g.iter().sum();
            let w: Vec<f64> = if s > 0.0 && s.is_finite() {
                g.iter().map(|x| x / s).collect()
            } else {
                vec![1.0 / g.len() as f64; g.len()]
            };
            Sample { action: w.clone(), weights: w }
        }
    }
}

/// K independent N(0, 1) draws: the logistic-normal's noise before it is scaled by σ.
pub fn standard_normal(k: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..k).map(|_| StandardNormal.sample(rng)).collect()
}

/// The logistic-normal sample for given noise ε: z = μ + σ ⊙ ε, w = softmax(z). Noise drawn
/// ahead of the episode (shared over its windows, or mirrored between two environments) goes
/// through here, and so does [`sample`]'s own draw.
pub fn shifted(logits: &[f64], log_std: &[f64], noise: &[f64]) -> Sample {
    let z: Vec<f64> = logits.iter().zip(log_std).zip(noise).map(|((m, ls), e)| m + ls.exp() * e).collect();
    let w = softmax(&z);
    Sample { action: z, weights: w }
}

/// The mean action's weights (what the estimator "believes" without noise): softmax(μ) for the
/// logistic-normal, α / Σα for the Dirichlet.
pub fn mean_weights(kind: PolicyKind, logits: &[f64]) -> Vec<f64> {
    match kind {
        PolicyKind::LogisticNormal => softmax(logits),
        PolicyKind::Dirichlet => {
            let a = concentrations(logits);
            let s: f64 = a.iter().sum();
            a.iter().map(|x| x / s).collect()
        }
    }
}

/// log μ(action | s).
pub fn log_prob(kind: PolicyKind, logits: &[f64], log_std: &[f64], action: &[f64]) -> f64 {
    match kind {
        PolicyKind::LogisticNormal => logits
            .iter()
            .zip(log_std)
            .zip(action)
            .map(|((m, ls), z)| {
                let u = (z - m) / ls.exp();
                -0.5 * u * u - ls - 0.5 * (2.0 * std::f64::consts::PI).ln()
            })
            .sum(),
        PolicyKind::Dirichlet => {
            let a = concentrations(logits);
            let a0: f64 = a.iter().sum();
            ln_gamma(a0) - a.iter().map(|&x| ln_gamma(x)).sum::<f64>()
                + a.iter().zip(action).map(|(ak, w)| (ak - 1.0) * w.max(W_MIN).ln()).sum::<f64>()
        }
    }
}

/// (d log μ / d logits, d log μ / d log σ); the second is all zeros for the Dirichlet.
pub fn grad_log_prob(kind: PolicyKind, logits: &[f64], log_std: &[f64], action: &[f64]) -> (Vec<f64>, Vec<f64>) {
    match kind {
        PolicyKind::LogisticNormal => {
            let mut g_mu = Vec::with_capacity(logits.len());
            let mut g_ls = Vec::with_capacity(logits.len());
            for ((m, ls), z) in logits.iter().zip(log_std).zip(action) {
                let var = (2.0 * ls).exp();
                g_mu.push((z - m) / var);
                g_ls.push((z - m) * (z - m) / var - 1.0);
            }
            (g_mu, g_ls)
        }
        PolicyKind::Dirichlet => {
            let a = concentrations(logits);
            let a0: f64 = a.iter().sum();
            let psi0 = digamma(a0);
            let g = logits
                .iter()
                .zip(&a)
                .zip(action)
                .map(|((l, ak), w)| (psi0 - digamma(*ak) + w.max(W_MIN).ln()) * sigmoid(*l))
                .collect();
            (g, vec![0.0; log_std.len()])
        }
    }
}

/// KL(u ‖ p) from the uniform mixture u to the mean weights p = [`mean_weights`], and its
/// gradient in the logits: p_j − 1/K for the logistic-normal, (1/Σα − 1/(K α_j)) · sigmoid(l_j)
/// for the Dirichlet. Unlike the entropy of p, whose gradient vanishes as p reaches a vertex,
/// this pull towards uniform stays finite there, so it can hold a bandit off a vertex
/// (`kl_to_uniform`).
pub fn kl_to_uniform_grad(kind: PolicyKind, logits: &[f64]) -> (f64, Vec<f64>) {
    let p = mean_weights(kind, logits);
    let k = p.len() as f64;
    let kl = p.iter().map(|x| -(k * x.max(1e-300)).ln() / k).sum::<f64>();
    let g = match kind {
        PolicyKind::LogisticNormal => p.iter().map(|x| x - 1.0 / k).collect(),
        PolicyKind::Dirichlet => {
            let a = concentrations(logits);
            let s: f64 = a.iter().sum();
            a.iter().zip(logits).map(|(aj, l)| (1.0 / s - 1.0 / (k * aj)) * sigmoid(*l)).collect()
        }
    };
    (kl, g)
}

/// Uniformly random weights on the simplex (Dirichlet(1, …, 1)): the random-mixture ablation.
pub fn uniform_simplex(k: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let e: Vec<f64> = (0..k).map(|_| -(1.0 - rng.random::<f64>()).ln()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|x| x / s).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn finite_difference(f: impl Fn(&[f64]) -> f64, x: &[f64]) -> Vec<f64> {
        let h = 1e-6;
        (0..x.len())
            .map(|i| {
                let (mut a, mut b) = (x.to_vec(), x.to_vec());
                a[i] += h;
                b[i] -= h;
                (f(&a) - f(&b)) / (2.0 * h)
            })
            .collect()
    }

    fn close(a: &[f64], b: &[f64], tol: f64) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn special_functions_match_known_values() {
        // Γ(5) = 24, Γ(1/2) = √π, ψ(1) = −γ, ψ(1/2) = −γ − 2 ln 2.
        let gamma = 0.577_215_664_901_532_9;
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-12);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-12);
        assert!((ln_gamma(0.01) - 4.599_479_878_042_022).abs() < 1e-10);
        assert!((digamma(1.0) + gamma).abs() < 1e-12);
        assert!((digamma(0.5) + gamma + 2.0 * 2f64.ln()).abs() < 1e-12);
        // ψ is the derivative of ln Γ.
        for x in [0.03, 0.7, 3.2, 40.0] {
            let fd = (ln_gamma(x + 1e-6) - ln_gamma(x - 1e-6)) / 2e-6;
            assert!((digamma(x) - fd).abs() < 1e-5 * (1.0 + fd.abs()), "{x}");
        }
    }

    #[test]
    fn logistic_normal_log_prob_by_hand_and_gradient_by_finite_differences() {
        // One dimension, μ = 0, σ = 1, z = 1: −½ − ½ ln 2π.
        let lp = log_prob(PolicyKind::LogisticNormal, &[0.0], &[0.0], &[1.0]);
        assert!((lp - (-0.5 - 0.5 * (2.0 * std::f64::consts::PI).ln())).abs() < 1e-12);
        let mu = [0.3, -1.2, 0.8, 0.0];
        let ls = [-0.5, -0.2, 0.1, -0.9];
        let z = [0.1, -0.4, 1.7, -0.3];
        let (g_mu, g_ls) = grad_log_prob(PolicyKind::LogisticNormal, &mu, &ls, &z);
        close(&g_mu, &finite_difference(|m| log_prob(PolicyKind::LogisticNormal, m, &ls, &z), &mu), 1e-6);
        close(&g_ls, &finite_difference(|l| log_prob(PolicyKind::LogisticNormal, &mu, l, &z), &ls), 1e-6);
    }

    #[test]
    fn dirichlet_log_prob_by_hand_and_gradient_by_finite_differences() {
        // Dir(1, 1, 1) is uniform on the 2-simplex: density Γ(3) = 2 in (w1, w2) coordinates.
        // The logit with softplus(logit) + α_min = 1.
        let one = (1.0f64 - ALPHA_MIN).exp_m1().ln();
        let lp = log_prob(PolicyKind::Dirichlet, &[one; 3], &[0.0; 3], &[0.2, 0.3, 0.5]);
        assert!((lp - 2f64.ln()).abs() < 1e-9, "{lp}");
        let logits = [0.4, -0.7, 1.3];
        let w = [0.25, 0.15, 0.6];
        let (g, g_ls) = grad_log_prob(PolicyKind::Dirichlet, &logits, &[0.0; 3], &w);
        close(&g, &finite_difference(|m| log_prob(PolicyKind::Dirichlet, m, &[0.0; 3], &w), &logits), 1e-5);
        assert_eq!(g_ls, [0.0; 3]);
    }

    #[test]
    fn samples_lie_on_the_simplex_with_the_right_means() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let logits = [1.0, 0.0, -1.0];
        let n = 20_000;
        for kind in [PolicyKind::LogisticNormal, PolicyKind::Dirichlet] {
            let mut mean_action = [0.0; 3];
            let mut mean_w = [0.0; 3];
            for _ in 0..n {
                let s = sample(kind, &logits, &[-0.5; 3], &mut rng);
                assert!((s.weights.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                assert!(s.weights.iter().all(|w| *w >= 0.0));
                for k in 0..3 {
                    mean_action[k] += s.action[k] / n as f64;
                    mean_w[k] += s.weights[k] / n as f64;
                }
            }
            match kind {
                // E z = μ; the standard error is σ/√n = 0.004.
                PolicyKind::LogisticNormal => close(&mean_action, &logits, 0.02),
                // E w = α / Σα.
                PolicyKind::Dirichlet => close(&mean_w, &mean_weights(kind, &logits), 0.01),
            }
        }
        let u = uniform_simplex(5, &mut rng);
        assert!((u.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(softmax(&[f64::NAN, 1.0]).len(), 2);
        close(&softmax(&[0.0, 2f64.ln()]), &[1.0 / 3.0, 2.0 / 3.0], 1e-12);
    }

    #[test]
    fn a_shifted_sample_is_mu_plus_sigma_times_the_noise_and_sample_draws_it_so() {
        // z = μ + σ ε by hand: μ = (0, ln 2), σ = (1, 1/2), ε = (1, −2) gives z = (1, ln 2 − 1).
        let s = shifted(&[0.0, 2f64.ln()], &[0.0, 0.5f64.ln()], &[1.0, -2.0]);
        close(&s.action, &[1.0, 2f64.ln() - 1.0], 1e-12);
        let e = (2f64.ln() - 2.0).exp();
        close(&s.weights, &[1.0 / (1.0 + e), e / (1.0 + e)], 1e-12);
        // The same stream gives the same sample whether the noise is drawn ahead or by `sample`.
        let (logits, log_std) = ([0.3, -0.2, 1.1, 0.0], [-0.5, -1.0, 0.2, -0.3]);
        let a = sample(PolicyKind::LogisticNormal, &logits, &log_std, &mut ChaCha8Rng::seed_from_u64(9));
        let b = shifted(&logits, &log_std, &standard_normal(4, &mut ChaCha8Rng::seed_from_u64(9)));
        assert_eq!(a, b);
    }

    #[test]
    fn the_pull_to_uniform_matches_finite_differences_and_stays_at_a_vertex() {
        let logits = [0.3, -1.2, 2.0, 0.0, 0.7];
        for kind in [PolicyKind::LogisticNormal, PolicyKind::Dirichlet] {
            let (kl, g) = kl_to_uniform_grad(kind, &logits);
            assert!(kl > 0.0);
            for j in 0..logits.len() {
                let mut up = logits;
                let mut down = logits;
                up[j] += 1e-6;
                down[j] -= 1e-6;
                let fd = (kl_to_uniform_grad(kind, &up).0 - kl_to_uniform_grad(kind, &down).0) / 2e-6;
                assert!((fd - g[j]).abs() < 1e-6, "{kind:?} logit {j}: {fd} vs {}", g[j]);
            }
        }
        // Zero at uniform; near a vertex the gradient is about p − u, not 0.
        let (kl, g) = kl_to_uniform_grad(PolicyKind::LogisticNormal, &[0.5; 4]);
        assert!(kl.abs() < 1e-12 && g.iter().all(|x| x.abs() < 1e-12));
        let (_, g) = kl_to_uniform_grad(PolicyKind::LogisticNormal, &[20.0, 0.0, 0.0, 0.0]);
        assert!((g[0] - 0.75).abs() < 1e-6 && (g[1] + 0.25).abs() < 1e-6, "{g:?}");
    }
}
