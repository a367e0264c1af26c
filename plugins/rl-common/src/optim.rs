//! Optimisers with TensorFlow 1 semantics (algorithms.md §9), written out so their state can be
//! checkpointed, and per-agent global-norm gradient clipping.
//!
//! Every parameter tensor has the agent axis first, so "per agent" means "per slice along dim 0".
use tch::{Kind, Tensor};

/// Scales each agent's gradients so their joint L2 norm is at most `max_norm`
/// (TF `clip_by_global_norm`, taken over one agent's variables). Returns the norms `[A]` before clipping.
pub fn clip_grad_norm_per_agent(grads: &mut [Tensor], max_norm: f64) -> Tensor {
    tch::no_grad(|| {
        let mut sq: Option<Tensor> = None;
        for g in grads.iter() {
            if !g.defined() {
                continue;
            }
            let dims: Vec<i64> = (1..g.dim() as i64).collect();
            let s = if dims.is_empty() {
                g.square()
            } else {
                g.square().sum_dim_intlist(dims.as_slice(), false, Kind::Float)
            };
            sq = Some(match sq {
                None => s,
                Some(acc) => acc + s,
            });
        }
        let Some(sq) = sq else { return Tensor::zeros([0], (Kind::Float, tch::Device::Cpu)) };
        let norms = sq.sqrt();
        // clip_norm / max(norm, clip_norm)
        let coef = norms.clamp_min(max_norm).reciprocal() * max_norm;
        for g in grads.iter_mut() {
            if !g.defined() {
                continue;
            }
            let mut shape = vec![coef.size()[0]];
            shape.extend(std::iter::repeat_n(1, g.dim() - 1));
            let _ = g.g_mul_(&coef.reshape(shape.as_slice()));
        }
        norms
    })
}

/// TF1 `RMSPropOptimizer`: ms starts at 1, ms ← ρ ms + (1 − ρ) g², θ ← θ − lr g / √(ms + ε).
#[derive(Debug)]
pub struct RmsPropTf1 {
    pub lr: f64,
    pub rho: f64,
    pub eps: f64,
    ms: Vec<Tensor>,
}

impl RmsPropTf1 {
    pub fn new(params: &[Tensor], lr: f64, rho: f64, eps: f64) -> Self {
        let ms = params.iter().map(|p| p.ones_like().detach()).collect();
        RmsPropTf1 { lr, rho, eps, ms }
    }

    /// One update of `params` with `grads` (same order and shapes).
    pub fn step(&mut self, params: &[Tensor], grads: &[Tensor]) {
        tch::no_grad(|| {
            for ((p, g), ms) in params.iter().zip(grads).zip(self.ms.iter_mut()) {
                if !g.defined() {
                    continue;
                }
                let _ = ms.g_mul_scalar_(self.rho).g_add_(&(g.square() * (1.0 - self.rho)));
                let update = g / (&*ms + self.eps).sqrt() * self.lr;
                let _ = p.shallow_clone().g_sub_(&update);
            }
        })
    }

    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        self.ms.iter().enumerate().map(|(i, t)| (format!("{prefix}.ms{i}"), t.shallow_clone())).collect()
    }

    pub fn load_state(&mut self, prefix: &str, named: &[(String, Tensor)]) -> Result<(), String> {
        for (i, ms) in self.ms.iter_mut().enumerate() {
            let key = format!("{prefix}.ms{i}");
            let src = named.iter().find(|(n, _)| *n == key).ok_or_else(|| format!("checkpoint lacks {key}"))?;
            tch::no_grad(|| ms.copy_(&src.1));
        }
        Ok(())
    }
}

/// TF1 `AdamOptimizer`: lr_t = lr √(1 − β2^t) / (1 − β1^t), θ ← θ − lr_t m / (√v + ε̂).
#[derive(Debug)]
pub struct AdamTf1 {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    t: i64,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl AdamTf1 {
    pub fn new(params: &[Tensor], lr: f64, eps: f64) -> Self {
        let zeros = || params.iter().map(|p| p.zeros_like().detach()).collect();
        AdamTf1 { lr, beta1: 0.9, beta2: 0.999, eps, t: 0, m: zeros(), v: zeros() }
    }

    /// One update of `params` with `grads` (same order and shapes).
    pub fn step(&mut self, params: &[Tensor], grads: &[Tensor]) {
        self.t += 1;
        let lr_t = self.lr * (1.0 - self.beta2.powi(self.t as i32)).sqrt() / (1.0 - self.beta1.powi(self.t as i32));
        tch::no_grad(|| {
            for (((p, g), m), v) in params.iter().zip(grads).zip(self.m.iter_mut()).zip(self.v.iter_mut()) {
                if !g.defined() {
                    continue;
                }
                let _ = m.g_mul_scalar_(self.beta1).g_add_(&(g * (1.0 - self.beta1)));
                let _ = v.g_mul_scalar_(self.beta2).g_add_(&(g.square() * (1.0 - self.beta2)));
                let update = &*m / (v.sqrt() + self.eps) * lr_t;
                let _ = p.shallow_clone().g_sub_(&update);
            }
        })
    }

    pub fn steps(&self) -> i64 {
        self.t
    }

    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = vec![(format!("{prefix}.t"), Tensor::from_slice(&[self.t]))];
        v.extend(self.m.iter().enumerate().map(|(i, t)| (format!("{prefix}.m{i}"), t.shallow_clone())));
        v.extend(self.v.iter().enumerate().map(|(i, t)| (format!("{prefix}.v{i}"), t.shallow_clone())));
        v
    }

    pub fn load_state(&mut self, prefix: &str, named: &[(String, Tensor)]) -> Result<(), String> {
        let get = |key: String| {
            named.iter().find(|(n, _)| *n == key).map(|(_, t)| t).ok_or(format!("checkpoint lacks {key}"))
        };
        self.t = get(format!("{prefix}.t"))?.int64_value(&[0]);
        for (i, m) in self.m.iter_mut().enumerate() {
            let src = get(format!("{prefix}.m{i}"))?;
            tch::no_grad(|| m.copy_(src));
        }
        for (i, v) in self.v.iter_mut().enumerate() {
            let src = get(format!("{prefix}.v{i}"))?;
            tch::no_grad(|| v.copy_(src));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn param(values: &[f32], shape: &[i64]) -> Tensor {
        Tensor::from_slice(values).reshape(shape).set_requires_grad(true)
    }

    #[test]
    fn clipping_is_per_agent_by_hand() {
        // Agent 0's gradients (3, 4) have norm 5, agent 1's (0.3, 0.4) norm 0.5; clip at 1.
        let p = param(&[1.0, 1.0, 1.0, 1.0], &[2, 2]);
        let target = Tensor::from_slice(&[3.0f32, 4.0, 0.3, 0.4]).reshape([2, 2]);
        (&p * &target).sum(Kind::Float).backward();
        let mut grads = vec![p.grad().copy()];
        let norms = clip_grad_norm_per_agent(&mut grads, 1.0);
        assert!((norms.double_value(&[0]) - 5.0).abs() < 1e-5);
        let g: Vec<f32> = Vec::try_from(grads[0].flatten(0, -1)).unwrap();
        let expect = [0.6, 0.8, 0.3, 0.4];
        assert!(g.iter().zip(expect).all(|(a, b)| (a - b).abs() < 1e-5), "{g:?}");
    }

    #[test]
    fn rmsprop_tf1_step_by_hand() {
        // g = 2, ms0 = 1: ms = 0.99 + 0.01 * 4 = 1.03; θ = 1 - 0.1 * 2 / sqrt(1.03 + 1e-5).
        let p = param(&[1.0], &[1]);
        (&p * 2.0).sum(Kind::Float).backward();
        let mut opt = RmsPropTf1::new(std::slice::from_ref(&p), 0.1, 0.99, 1e-5);
        opt.step(std::slice::from_ref(&p), &[p.grad()]);
        let want = 1.0 - 0.1 * 2.0 / (1.03f64 + 1e-5).sqrt();
        assert!((p.double_value(&[0]) - want).abs() < 1e-6);
    }

    #[test]
    fn adam_tf1_step_by_hand_and_state_round_trip() {
        // Step 1 with g = 2: m = 0.2, v = 0.004, lr_t = lr * sqrt(0.001) / 0.1;
        // θ = 1 - lr_t * 0.2 / (sqrt(0.004) + ε) ≈ 1 - lr (the first Adam step is ~lr).
        let p = param(&[1.0], &[1]);
        (&p * 2.0).sum(Kind::Float).backward();
        let mut opt = AdamTf1::new(std::slice::from_ref(&p), 0.01, 1e-8);
        opt.step(std::slice::from_ref(&p), &[p.grad()]);
        let lr_t = 0.01 * (0.001f64).sqrt() / 0.1;
        let want = 1.0 - lr_t * 0.2 / ((0.004f64).sqrt() + 1e-8);
        assert!((p.double_value(&[0]) - want).abs() < 1e-6);
        let mut other = AdamTf1::new(std::slice::from_ref(&p), 0.01, 1e-8);
        other.load_state("adam", &opt.state("adam")).unwrap();
        assert_eq!(other.steps(), 1);
    }
}
