//! One decision of a per-agent network ([`crate::nn::LstmNet`]) by hand, for acting
//! (docs/benchmarks.md, "Acting by hand").
//!
//! A decision runs every agent's policy and value network one step: ReLU layers, the LSTM cell
//! and a linear head, each a vector-matrix product per agent. As tensor operations that is some
//! sixty small calls, each paying libtorch's dispatch and allocations, around batched
//! matrix-vector products. Here one agent's network runs start to end, then the next agent's;
//! rows of a weight whose input is zero (a ReLU that is off, a padded lane) are skipped. The
//! products stream each weight once per environment, so the cost is the weights' reading; the
//! actor-critic uses this for one environment and batched tensor products (which read each
//! weight once for all environments) for several. The cell is [`crate::lstm_kernel`]'s, with
//! its exp and tanh; sums run in a fixed order, so results do not depend on the CPU's vector
//! width.
use crate::lstm_kernel::{sigmoid, tanh};

/// `y = x W_a + b_a` for each agent a: `w` is `[A, n_in, n_out]`, `b` `[A, n_out]`, row-major.
#[derive(Debug, Clone, Copy)]
pub struct Dense<'a> {
    pub w: &'a [f32],
    pub b: &'a [f32],
    pub n_in: usize,
    pub n_out: usize,
}

/// One network's weights for all agents: the ReLU input layers in the order their outputs are
/// concatenated, the LSTM (`wx` `[A, Σ n_out, 4n]`, `wh` `[A, n, 4n]`, `b` `[A, 4n]`, gates in the
/// order i, f, o, u) and the linear head.
#[derive(Debug, Clone)]
pub struct Net<'a> {
    pub layers: Vec<Dense<'a>>,
    pub wx: &'a [f32],
    pub wh: &'a [f32],
    pub b: &'a [f32],
    pub n: usize,
    pub head: Dense<'a>,
    pub agents: usize,
}

/// One environment's step: its inputs (one `[A, n_in]` buffer per input layer), its LSTM state
/// (`[A, n]` each, advanced in place) and where the head's outputs go (`[A, head.n_out]`).
pub struct EnvStep<'a> {
    pub inputs: Vec<&'a [f32]>,
    pub h: &'a mut [f32],
    pub c: &'a mut [f32],
    pub out: &'a mut [f32],
}

#[derive(Debug, PartialEq, Eq)]
pub struct ShapeError(pub String);

impl Net<'_> {
    fn n_features(&self) -> usize {
        self.layers.iter().map(|l| l.n_out).sum()
    }

    /// Every buffer has the length its shape says.
    fn check(&self, envs: &[EnvStep]) -> Result<(), ShapeError> {
        let a = self.agents;
        let (n, g, f) = (self.n, 4 * self.n, self.n_features());
        let mut wrong = Vec::new();
        let mut expect = |what: String, len: usize, want: usize| {
            if len != want {
                wrong.push(format!("{what}: {len} values, {want} expected"));
            }
        };
        for (i, l) in self.layers.iter().chain(std::iter::once(&self.head)).enumerate() {
            expect(format!("layer {i} weight"), l.w.len(), a * l.n_in * l.n_out);
            expect(format!("layer {i} bias"), l.b.len(), a * l.n_out);
        }
        expect("lstm input weight".into(), self.wx.len(), a * f * g);
        expect("lstm recurrent weight".into(), self.wh.len(), a * n * g);
        expect("lstm bias".into(), self.b.len(), a * g);
        expect("head input".into(), self.head.n_in, n);
        for (e, env) in envs.iter().enumerate() {
            expect(format!("environment {e}: input count"), env.inputs.len(), self.layers.len());
            for (i, (x, l)) in env.inputs.iter().zip(&self.layers).enumerate() {
                expect(format!("environment {e}: input {i}"), x.len(), a * l.n_in);
            }
            expect(format!("environment {e}: h"), env.h.len(), a * n);
            expect(format!("environment {e}: c"), env.c.len(), a * n);
            expect(format!("environment {e}: outputs"), env.out.len(), a * self.head.n_out);
        }
        if wrong.is_empty() {
            Ok(())
        } else {
            Err(ShapeError(wrong.join("; ")))
        }
    }
}

/// Advances every environment's LSTM state by one step of `net` and writes the head's outputs.
pub fn step(net: &Net, envs: &mut [EnvStep]) -> Result<(), ShapeError> {
    net.check(envs)?;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been found to support AVX2.
        unsafe { step_avx2(net, envs) };
        return Ok(());
    }
    step_any(net, envs);
    Ok(())
}

/// [`step`] compiled for AVX2: the same operations in the same order (no fused multiply-add),
/// so the same bits as the SSE2 build.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn step_avx2(net: &Net, envs: &mut [EnvStep]) {
    step_any(net, envs)
}

#[inline(always)]
fn step_any(net: &Net, envs: &mut [EnvStep]) {
    let (n, g) = (net.n, 4 * net.n);
    let f = net.n_features();
    let mut features = vec![0.0f32; f];
    let mut z = vec![0.0f32; g];
    let mut nonzero = Vec::with_capacity(f.max(n));
    for a in 0..net.agents {
        let wx = &net.wx[a * f * g..(a + 1) * f * g];
        let wh = &net.wh[a * n * g..(a + 1) * n * g];
        for env in envs.iter_mut() {
            let mut at = 0;
            for (layer, x) in net.layers.iter().zip(&env.inputs) {
                let y = &mut features[at..at + layer.n_out];
                dense(layer, a, &x[a * layer.n_in..(a + 1) * layer.n_in], y, &mut nonzero);
                y.iter_mut().for_each(|v| *v = v.max(0.0));
                at += layer.n_out;
            }
            z.copy_from_slice(&net.b[a * g..(a + 1) * g]);
            add_nonzero_rows(&mut z, &features, wx, &mut nonzero);
            let (h, c) = (&mut env.h[a * n..(a + 1) * n], &mut env.c[a * n..(a + 1) * n]);
            add_nonzero_rows(&mut z, h, wh, &mut nonzero);
            for k in 0..n {
                let (i, fg, o, u) = (sigmoid(z[k]), sigmoid(z[n + k]), sigmoid(z[2 * n + k]), tanh(z[3 * n + k]));
                c[k] = fg * c[k] + i * u;
                h[k] = o * tanh(c[k]);
            }
            let m = net.head.n_out;
            dense(&net.head, a, h, &mut env.out[a * m..(a + 1) * m], &mut nonzero);
        }
    }
}

/// `y = b_a + x W_a` for agent `a` of `layer`.
#[inline(always)]
fn dense(layer: &Dense, a: usize, x: &[f32], y: &mut [f32], nonzero: &mut Vec<usize>) {
    let (i, o) = (layer.n_in, layer.n_out);
    y.copy_from_slice(&layer.b[a * o..(a + 1) * o]);
    add_nonzero_rows(y, x, &layer.w[a * i * o..(a + 1) * i * o], nonzero);
}

/// `z += x W` (`w` row-major `[x.len(), z.len()]`) over the rows whose input is not zero, each
/// output summed over them in order. Skipping a zero input leaves every sum as it was (up to
/// the sign of a zero). Row by row, so the weights stream from memory in order (each is read
/// once per environment and decision; `z` stays in L1).
#[inline(always)]
fn add_nonzero_rows(z: &mut [f32], x: &[f32], w: &[f32], nonzero: &mut Vec<usize>) {
    let g = z.len();
    nonzero.clear();
    nonzero.extend(x.iter().enumerate().filter(|(_, v)| **v != 0.0).map(|(k, _)| k));
    for &k in nonzero.iter() {
        let (xk, row) = (x[k], &w[k * g..(k + 1) * g]);
        for (zj, wj) in z.iter_mut().zip(row) {
            *zj += xk * wj;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(n: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    #[test]
    fn one_step_equals_the_cell_computed_in_f64() {
        // Two agents, inputs of width 3 and 2 (the second half zero, as ReLUs and padding
        // make them), 4 LSTM units, a head of 3: against the formulas written out in f64.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (a, n, g) = (2usize, 4usize, 16usize);
        let w0 = random(a * 3 * 5, &mut rng);
        let b0 = random(a * 5, &mut rng);
        let w1 = random(a * 2 * 2, &mut rng);
        let b1 = random(a * 2, &mut rng);
        let wx = random(a * 7 * g, &mut rng);
        let wh = random(a * n * g, &mut rng);
        let bl = random(a * g, &mut rng);
        let hw = random(a * n * 3, &mut rng);
        let hb = random(a * 3, &mut rng);
        let net = Net {
            layers: vec![Dense { w: &w0, b: &b0, n_in: 3, n_out: 5 }, Dense { w: &w1, b: &b1, n_in: 2, n_out: 2 }],
            wx: &wx,
            wh: &wh,
            b: &bl,
            n,
            head: Dense { w: &hw, b: &hb, n_in: n, n_out: 3 },
            agents: a,
        };
        let x0 = vec![0.5, -1.0, 0.0, 2.0, 0.0, 0.0];
        let x1 = vec![0.3, 0.0, 0.0, 0.0];
        let (h0, c0) = (random(a * n, &mut rng), random(a * n, &mut rng));
        let (mut h, mut c, mut out) = (h0.clone(), c0.clone(), vec![0.0; a * 3]);
        step(&net, &mut [EnvStep { inputs: vec![&x0, &x1], h: &mut h, c: &mut c, out: &mut out }]).unwrap();

        let d = |v: f32| f64::from(v);
        let lin = |x: &[f64], w: &[f32], b: &[f32], i: usize, o: usize, ag: usize| -> Vec<f64> {
            (0..o)
                .map(|j| d(b[ag * o + j]) + (0..i).map(|k| x[k] * d(w[ag * i * o + k * o + j])).sum::<f64>())
                .collect()
        };
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        for ag in 0..a {
            let xa: Vec<f64> = x0[ag * 3..ag * 3 + 3].iter().map(|&v| d(v)).collect();
            let xb: Vec<f64> = x1[ag * 2..ag * 2 + 2].iter().map(|&v| d(v)).collect();
            let mut feat: Vec<f64> = lin(&xa, &w0, &b0, 3, 5, ag).into_iter().map(|v| v.max(0.0)).collect();
            feat.extend(lin(&xb, &w1, &b1, 2, 2, ag).into_iter().map(|v| v.max(0.0)));
            let hp: Vec<f64> = h0[ag * n..ag * n + n].iter().map(|&v| d(v)).collect();
            let zx = lin(&feat, &wx, &bl, 7, g, ag);
            let zh = lin(&hp, &wh, &vec![0.0; a * g], n, g, ag);
            let z: Vec<f64> = zx.iter().zip(&zh).map(|(p, q)| p + q).collect();
            let mut hn = vec![0.0; n];
            for k in 0..n {
                let cn = sig(z[n + k]) * d(c0[ag * n + k]) + sig(z[k]) * z[3 * n + k].tanh();
                hn[k] = sig(z[2 * n + k]) * cn.tanh();
                assert!((d(c[ag * n + k]) - cn).abs() < 1e-5, "agent {ag} c[{k}]: {} vs {cn}", c[ag * n + k]);
                assert!((d(h[ag * n + k]) - hn[k]).abs() < 1e-5, "agent {ag} h[{k}]");
            }
            let o = lin(&hn, &hw, &hb, n, 3, ag);
            for j in 0..3 {
                assert!(
                    (d(out[ag * 3 + j]) - o[j]).abs() < 1e-5,
                    "agent {ag} out[{j}]: {} vs {}",
                    out[ag * 3 + j],
                    o[j]
                );
            }
        }
    }

    #[test]
    fn environments_in_one_call_equal_one_call_each() {
        // The agent-major loop over environments must not mix their states or inputs.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (a, n, g) = (3usize, 8usize, 32usize);
        let (w, b) = (random(a * 4 * 6, &mut rng), random(a * 6, &mut rng));
        let (wx, wh, bl) = (random(a * 6 * g, &mut rng), random(a * n * g, &mut rng), random(a * g, &mut rng));
        let (hw, hb) = (random(a * n * 2, &mut rng), random(a * 2, &mut rng));
        let net = Net {
            layers: vec![Dense { w: &w, b: &b, n_in: 4, n_out: 6 }],
            wx: &wx,
            wh: &wh,
            b: &bl,
            n,
            head: Dense { w: &hw, b: &hb, n_in: n, n_out: 2 },
            agents: a,
        };
        let xs: Vec<Vec<f32>> = (0..3).map(|_| random(a * 4, &mut rng)).collect();
        let hs: Vec<Vec<f32>> = (0..3).map(|_| random(a * n, &mut rng)).collect();
        let cs: Vec<Vec<f32>> = (0..3).map(|_| random(a * n, &mut rng)).collect();
        let (mut h1, mut c1, mut o1) = (hs.clone(), cs.clone(), vec![vec![0.0; a * 2]; 3]);
        for e in 0..3 {
            step(&net, &mut [EnvStep { inputs: vec![&xs[e]], h: &mut h1[e], c: &mut c1[e], out: &mut o1[e] }]).unwrap();
        }
        let (mut h3, mut c3, mut o3) = (hs.clone(), cs.clone(), vec![vec![0.0; a * 2]; 3]);
        let mut envs: Vec<EnvStep> = h3
            .iter_mut()
            .zip(c3.iter_mut())
            .zip(o3.iter_mut())
            .zip(&xs)
            .map(|(((h, c), out), x)| EnvStep { inputs: vec![x], h, c, out })
            .collect();
        step(&net, &mut envs).unwrap();
        drop(envs);
        assert_eq!((h1, c1, o1), (h3, c3, o3));
    }

    #[test]
    fn wrong_lengths_are_refused() {
        let w = vec![0.0; 4];
        let d = Dense { w: &w, b: &w[..2], n_in: 2, n_out: 2 };
        let net = Net { layers: vec![d], wx: &[], wh: &[], b: &[], n: 1, head: d, agents: 1 };
        let (mut h, mut c, mut out) = (vec![0.0], vec![0.0], vec![0.0; 2]);
        let x = vec![1.0; 2];
        let err = step(&net, &mut [EnvStep { inputs: vec![&x], h: &mut h, c: &mut c, out: &mut out }]).unwrap_err();
        assert!(err.0.contains("lstm input weight: 0 values, 8 expected"), "{}", err.0);
        assert!(err.0.contains("head input"), "{}", err.0);
    }
}
