//! The per-agent LSTM recurrence over a whole window, forward and backward, by hand and agent by
//! agent (docs/benchmarks.md, "Learner compute").
//!
//! Stepping all agents through time together, as batched tensor operations do, reads every
//! agent's recurrent weight (64 × 256 floats, 3.3 MB for PPO's 50 stacked LSTMs) from the L3
//! cache at every step, forward and backward: a matrix-vector product bound by memory, plus some
//! twenty small operations per step for the gates and autograd's bookkeeping. Here one agent's
//! sequences run start to end before the next agent's, so its weight and its gradient (64 KB
//! each) stay in the core's L2 cache for all steps. The arithmetic is the cell of
//! [`crate::nn::AgentLstm`]; the sums run in a fixed order that does not depend on the CPU's
//! vector width, so results are the same on every x86-64 machine.

/// Shapes: `agents` LSTMs of `n` units, each run over `seqs` sequences of `steps` steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub agents: usize,
    pub seqs: usize,
    pub steps: usize,
    pub n: usize,
}

impl Dims {
    fn g(&self) -> usize {
        4 * self.n
    }
    /// Rows of agent `a`'s sequence `s`: its first step's index into `[A, S, T, ·]` arrays.
    fn row(&self, a: usize, s: usize) -> usize {
        (a * self.seqs + s) * self.steps
    }
}

/// What the backward pass needs of the forward one, each `[A, S, T, ·]` row-major.
#[derive(Debug, Clone)]
pub struct Forward {
    pub dims: Dims,
    /// Hidden states h_t, `[A, S, T, n]`.
    pub h: Vec<f32>,
    /// Cell states c_t, `[A, S, T, n]`.
    pub c: Vec<f32>,
    /// tanh(c_t), `[A, S, T, n]`.
    pub tanh_c: Vec<f32>,
    /// Activated gates σ(i), σ(f), σ(o), tanh(u), `[A, S, T, 4n]`.
    pub gates: Vec<f32>,
    /// Starting states, `[A, S, n]`.
    pub h0: Vec<f32>,
    pub c0: Vec<f32>,
}

impl Forward {
    /// The last step's (c, h) of every sequence, `[A, S, n]` each.
    pub fn final_state(&self) -> (Vec<f32>, Vec<f32>) {
        let d = self.dims;
        let (mut c, mut h) = (Vec::with_capacity(d.agents * d.seqs * d.n), Vec::new());
        h.reserve(c.capacity());
        for a in 0..d.agents {
            for s in 0..d.seqs {
                if d.steps == 0 {
                    let at = (a * d.seqs + s) * d.n;
                    c.extend_from_slice(&self.c0[at..at + d.n]);
                    h.extend_from_slice(&self.h0[at..at + d.n]);
                } else {
                    let last = (d.row(a, s) + d.steps - 1) * d.n;
                    c.extend_from_slice(&self.c[last..last + d.n]);
                    h.extend_from_slice(&self.h[last..last + d.n]);
                }
            }
        }
        (c, h)
    }
}

/// e^x for the gates, without a library call so that loops over it vectorise: x = k ln 2 + r
/// with |r| ≤ ln 2 / 2 (ln 2 split in two for an exact k ln 2), e^r from its Taylor series to r⁶
/// (relative error below 2e-7, about one ulp), times 2^k built in the exponent bits. Arguments
/// are clamped to ±87, where e^x is still a normal float (NaN stays NaN).
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = x.clamp(-87.0, 87.0);
    let k = (x * std::f32::consts::LOG2_E).round();
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((k as i32 + 127) as u32) << 23)
}

#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh x = 1 − 2 / (e^{2x} + 1): an absolute error of about 1e-7 (its relative error grows
/// near 0, where the gates' values are compared with others of order 1 anyway).
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

/// `z += h · W` with `w` a row-major `[h.len(), z.len()]` matrix (an agent's recurrent weight or
/// its transpose). Each output sums over the rows in order, whatever the vector width.
#[inline(always)]
fn add_row_times_matrix(z: &mut [f32], h: &[f32], w: &[f32]) {
    // Blocks of 32 outputs are summed in registers over all rows, then stored once: per row
    // the loop then only loads the weights (memory traffic, not arithmetic, bounds it).
    const B: usize = 32;
    let g = z.len();
    let mut j0 = 0;
    while j0 + B <= g {
        let mut acc = [0.0f32; B];
        acc.copy_from_slice(&z[j0..j0 + B]);
        for (k, &hk) in h.iter().enumerate() {
            let row = &w[k * g + j0..k * g + j0 + B];
            for l in 0..B {
                acc[l] += hk * row[l];
            }
        }
        z[j0..j0 + B].copy_from_slice(&acc);
        j0 += B;
    }
    for (k, &hk) in h.iter().enumerate() {
        for j in j0..g {
            z[j] += hk * w[k * g + j];
        }
    }
}

/// Runs every agent's LSTM over its sequences. `xw` (`[A, S, T, 4n]`) is the input projection
/// x Wx + b of every step, `wh` (`[A, n, 4n]`) the recurrent weights, `h0`/`c0` (`[A, S, n]`)
/// the starting states.
pub fn forward(dims: Dims, xw: &[f32], wh: &[f32], h0: &[f32], c0: &[f32]) -> Forward {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been found to support AVX2.
        return unsafe { forward_avx2(dims, xw, wh, h0, c0) };
    }
    forward_any(dims, xw, wh, h0, c0)
}

/// [`forward`] compiled for AVX2: the same operations in the same order (no fused multiply-add),
/// eight lanes at a time instead of four, so the results are the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn forward_avx2(dims: Dims, xw: &[f32], wh: &[f32], h0: &[f32], c0: &[f32]) -> Forward {
    forward_any(dims, xw, wh, h0, c0)
}

#[inline(always)]
fn forward_any(dims: Dims, xw: &[f32], wh: &[f32], h0: &[f32], c0: &[f32]) -> Forward {
    let Dims { agents, seqs, steps, n } = dims;
    let g = dims.g();
    let rows = agents * seqs * steps;
    let (mut h, mut c, mut tanh_c) = (vec![0.0f32; rows * n], vec![0.0f32; rows * n], vec![0.0f32; rows * n]);
    let mut gates = vec![0.0f32; rows * g];
    let mut z = vec![0.0f32; g];
    let (mut h_prev, mut c_prev) = (vec![0.0f32; n], vec![0.0f32; n]);
    for a in 0..agents {
        let w = &wh[a * n * g..(a + 1) * n * g];
        for s in 0..seqs {
            let start = (a * seqs + s) * n;
            let r0 = dims.row(a, s);
            for t in 0..steps {
                let r = r0 + t;
                z.copy_from_slice(&xw[r * g..(r + 1) * g]);
                if t == 0 {
                    h_prev.copy_from_slice(&h0[start..start + n]);
                    c_prev.copy_from_slice(&c0[start..start + n]);
                } else {
                    h_prev.copy_from_slice(&h[(r - 1) * n..r * n]);
                    c_prev.copy_from_slice(&c[(r - 1) * n..r * n]);
                }
                add_row_times_matrix(&mut z, &h_prev, w);
                let gt = &mut gates[r * g..(r + 1) * g];
                for j in 0..3 * n {
                    gt[j] = sigmoid(z[j]);
                }
                for j in 3 * n..g {
                    gt[j] = tanh(z[j]);
                }
                for k in 0..n {
                    let (i, f, o, u) = (gt[k], gt[n + k], gt[2 * n + k], gt[3 * n + k]);
                    let ck = f * c_prev[k] + i * u;
                    let tc = tanh(ck);
                    c[r * n + k] = ck;
                    tanh_c[r * n + k] = tc;
                    h[r * n + k] = o * tc;
                }
            }
        }
    }
    Forward { dims, h, c, tanh_c, gates, h0: h0.to_vec(), c0: c0.to_vec() }
}

/// Gradients of a loss through the recurrence, from its gradient `dh` (`[A, S, T, n]`) on every
/// hidden state: the pre-activations' (`[A, S, T, 4n]`, which is also the gradient of the
/// input projection `xw`) and the recurrent weights' (`[A, n, 4n]`, summed over sequences and
/// steps). The starting states are constants (rollouts start from detached states).
pub fn backward(fwd: &Forward, wh: &[f32], dh: &[f32]) -> (Vec<f32>, Vec<f32>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been found to support AVX2.
        return unsafe { backward_avx2(fwd, wh, dh) };
    }
    backward_any(fwd, wh, dh)
}

/// [`backward`] compiled for AVX2 (the same bits, as [`forward_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn backward_avx2(fwd: &Forward, wh: &[f32], dh: &[f32]) -> (Vec<f32>, Vec<f32>) {
    backward_any(fwd, wh, dh)
}

#[inline(always)]
fn backward_any(fwd: &Forward, wh: &[f32], dh: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let Dims { agents, seqs, steps, n } = fwd.dims;
    let g = fwd.dims.g();
    let mut dz_all = vec![0.0f32; agents * seqs * steps * g];
    let mut dwh = vec![0.0f32; agents * n * g];
    let (mut dh_next, mut dc_next) = (vec![0.0f32; n], vec![0.0f32; n]);
    // Agent a's Whᵀ, `[4n, n]`.
    let mut wt = vec![0.0f32; n * g];
    for a in 0..agents {
        let w = &wh[a * n * g..(a + 1) * n * g];
        for k in 0..n {
            for j in 0..g {
                wt[j * n + k] = w[k * g + j];
            }
        }
        let dw = &mut dwh[a * n * g..(a + 1) * n * g];
        for s in 0..seqs {
            let start = (a * seqs + s) * n;
            let r0 = fwd.dims.row(a, s);
            dh_next.iter_mut().for_each(|x| *x = 0.0);
            dc_next.iter_mut().for_each(|x| *x = 0.0);
            for t in (0..steps).rev() {
                let r = r0 + t;
                let (h_prev, c_prev) = if t == 0 {
                    (&fwd.h0[start..start + n], &fwd.c0[start..start + n])
                } else {
                    (&fwd.h[(r - 1) * n..r * n], &fwd.c[(r - 1) * n..r * n])
                };
                let gt = &fwd.gates[r * g..(r + 1) * g];
                let dz = &mut dz_all[r * g..(r + 1) * g];
                for k in 0..n {
                    let (i, f, o, u) = (gt[k], gt[n + k], gt[2 * n + k], gt[3 * n + k]);
                    let tc = fwd.tanh_c[r * n + k];
                    let dhk = dh[r * n + k] + dh_next[k];
                    let dc = dc_next[k] + dhk * o * (1.0 - tc * tc);
                    dz[k] = dc * u * i * (1.0 - i);
                    dz[n + k] = dc * c_prev[k] * f * (1.0 - f);
                    dz[2 * n + k] = dhk * tc * o * (1.0 - o);
                    dz[3 * n + k] = dc * i * (1.0 - u * u);
                    dc_next[k] = dc * f;
                }
                // dWh += h_{t−1}ᵀ dz_t; dh_{t−1} = Wh dz_t, summed over the 4n gates in order
                // from Whᵀ's rows (vertical sums vectorise; a dot product per k does not).
                for k in 0..n {
                    let hk = h_prev[k];
                    let row = &mut dw[k * g..(k + 1) * g];
                    for (x, &d) in row.iter_mut().zip(dz.iter()) {
                        *x += hk * d;
                    }
                }
                dh_next.iter_mut().for_each(|x| *x = 0.0);
                add_row_times_matrix(&mut dh_next, dz, &wt);
            }
        }
    }
    (dz_all, dwh)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic pseudo-random fill in (−scale, scale).
    fn fill(len: usize, seed: u32, scale: f32) -> Vec<f32> {
        let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(12345);
        (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x as f32 / u32::MAX as f32 * 2.0 - 1.0) * scale
            })
            .collect()
    }

    #[test]
    fn exp_and_tanh_are_accurate_over_the_gates_range() {
        // Against f64 on a fine grid: e^x to a relative 3e-7, tanh and σ to an absolute 3e-7,
        // and the clamped ends stay finite.
        for i in -4000..=4000 {
            let x = i as f32 * 0.01;
            let e = (x as f64).exp();
            assert!(((exp(x) as f64 - e) / e).abs() < 3e-7, "exp({x})");
            assert!((tanh(x) as f64 - (x as f64).tanh()).abs() < 3e-7, "tanh({x})");
            assert!((sigmoid(x) as f64 - 1.0 / (1.0 + (-x as f64).exp())).abs() < 3e-7, "sigmoid({x})");
        }
        for x in [-1e30f32, -500.0, 500.0, 1e30] {
            assert!(exp(x).is_finite() && tanh(x).abs() <= 1.0 && (0.0..=1.0).contains(&sigmoid(x)), "{x}");
        }
        assert_eq!(tanh(1e30), 1.0);
        assert_eq!(tanh(-1e30), -1.0);
    }

    #[test]
    fn no_steps_leave_the_starting_state() {
        let dims = Dims { agents: 2, seqs: 1, steps: 0, n: 2 };
        let fwd = forward(dims, &[], &[0.5; 32], &[1.0, 2.0, 3.0, 4.0], &[5.0, 6.0, 7.0, 8.0]);
        assert_eq!(fwd.final_state(), (vec![5.0, 6.0, 7.0, 8.0], vec![1.0, 2.0, 3.0, 4.0]));
        let (dz, dwh) = backward(&fwd, &[0.5; 32], &[]);
        assert!(dz.is_empty() && dwh.iter().all(|x| *x == 0.0));
    }

    #[test]
    fn one_step_matches_the_cell_by_hand() {
        // One agent, n = 1: z = xw + h wh, gates i, f, o, u; the same numbers as nn.rs's test.
        let dims = Dims { agents: 1, seqs: 1, steps: 1, n: 1 };
        let fwd = forward(dims, &[0.5, -1.0, 2.0, 1.0], &[1.0, 0.5, 0.0, -1.0], &[0.2], &[0.3]);
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        let (i, f, o, u) = (sig(0.7), sig(-0.9), sig(2.0), 0.8f64.tanh());
        let c = f * 0.3 + i * u;
        assert!((fwd.c[0] as f64 - c).abs() < 1e-6);
        assert!((fwd.h[0] as f64 - o * c.tanh()).abs() < 1e-6);
        // d h / d z_o = σ'(o) tanh(c), by hand.
        let (dz, dwh) = backward(&fwd, &[1.0, 0.5, 0.0, -1.0], &[1.0]);
        assert!((dz[2] as f64 - o * (1.0 - o) * c.tanh()).abs() < 1e-6);
        // dWh = h0 · dz.
        for j in 0..4 {
            assert!((dwh[j] - 0.2 * dz[j]).abs() < 1e-7);
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        // Two agents, two sequences of three steps: the loss Σ r·h, its gradient with respect
        // to one input projection entry and one recurrent weight, against central differences
        // in f64-ish precision (f32, step 1e-2, loose tolerance).
        let dims = Dims { agents: 2, seqs: 2, steps: 3, n: 3 };
        let (g, rows) = (12, 2 * 2 * 3);
        let xw = fill(rows * g, 1, 1.0);
        let wh = fill(2 * 3 * g, 2, 0.7);
        let (h0, c0) = (fill(2 * 2 * 3, 3, 0.5), fill(2 * 2 * 3, 4, 0.5));
        let r = fill(rows * 3, 5, 1.0);
        let loss = |xw: &[f32], wh: &[f32]| -> f64 {
            let f = forward(dims, xw, wh, &h0, &c0);
            f.h.iter().zip(&r).map(|(h, r)| (*h as f64) * (*r as f64)).sum()
        };
        let fwd = forward(dims, &xw, &wh, &h0, &c0);
        let (dz, dwh) = backward(&fwd, &wh, &r);
        let eps = 1e-2f32;
        for &at in &[0usize, 7, g + 3, 5 * g + 11, 9 * g + 6] {
            let (mut up, mut down) = (xw.clone(), xw.clone());
            up[at] += eps;
            down[at] -= eps;
            let fd = (loss(&up, &wh) - loss(&down, &wh)) / (2.0 * eps as f64);
            assert!((fd - dz[at] as f64).abs() < 2e-3, "dxw[{at}]: {fd} vs {}", dz[at]);
        }
        for &at in &[0usize, 13, 2 * g + 5, 3 * g + 9, 5 * g + 11] {
            let (mut up, mut down) = (wh.clone(), wh.clone());
            up[at] += eps;
            down[at] -= eps;
            let fd = (loss(&xw, &up) - loss(&xw, &down)) / (2.0 * eps as f64);
            assert!((fd - dwh[at] as f64).abs() < 2e-3, "dwh[{at}]: {fd} vs {}", dwh[at]);
        }
    }
}
