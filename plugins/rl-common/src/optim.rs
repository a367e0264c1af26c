//! Optimisers with TensorFlow 1 semantics (algorithms.md §9), written out so their state can be
//! checkpointed, and per-agent global-norm gradient clipping.
//!
//! Every parameter tensor has the agent axis first, so "per agent" means "per slice along dim 0".
use crate::nn::is_plain_cpu_float;
use tch::{Device, Kind, Tensor};

/// Runs `f` on the values of `targets` (written in place) and `source` (read), when all are
/// contiguous CPU float tensors of one length with distinct storage; returns false (nothing
/// done) otherwise, and the caller takes the tensor operations.
fn with_values(targets: &mut [&mut Tensor], source: &Tensor, f: impl FnOnce(&mut [&mut [f32]], &[f32])) -> bool {
    let n = source.numel();
    if !is_plain_cpu_float(source) || targets.iter().any(|t| !is_plain_cpu_float(t) || t.numel() != n) {
        return false;
    }
    let mut ptrs: Vec<*mut f32> = targets.iter_mut().map(|t| t.data_ptr() as *mut f32).collect();
    ptrs.push(source.data_ptr() as *mut f32);
    let mut sorted = ptrs.clone();
    sorted.sort();
    sorted.dedup();
    if n == 0 || sorted.len() != ptrs.len() || ptrs.iter().any(|p| p.is_null()) {
        return false;
    }
    let src = ptrs.pop().unwrap_or(std::ptr::null_mut());
    // SAFETY: each pointer is the start of a live, contiguous buffer of n f32 (checked above;
    // the tensors are borrowed for the whole call, so their storage outlives the slices), the
    // buffers are distinct tensors' storages (distinct start pointers; an optimiser's state
    // and a gradient never share storage with a parameter or each other), and nothing else
    // reads or writes them while `f` runs (libtorch is not called in between).
    let mut slices: Vec<&mut [f32]> =
        ptrs.into_iter().map(|p| unsafe { std::slice::from_raw_parts_mut(p, n) }).collect();
    let source = unsafe { std::slice::from_raw_parts(src as *const f32, n) };
    f(&mut slices, source);
    // Writes through raw memory are invisible to autograd: bump each target's version counter,
    // which a tensor shares with its views, by an in-place no-op on a one-element view, so
    // that a graph that saved the old values refuses to run backward instead of using the new.
    for t in targets.iter() {
        let _ = t.view([-1]).narrow(0, 0, 1).g_mul_scalar_(1.0);
    }
    true
}

/// √x correctly rounded to f32, as `f32::sqrt` is in the one-pass loops, so that both paths
/// give the same bits on every CPU: libtorch's vectorised f32 square root on AVX2 is not
/// correctly rounded (about one value in six is an ulp off; AVX-512's is exact). Through f64 it
/// is: libtorch's f64 root is within an f64 ulp, far closer than the root of an f32 can come to
/// an f32 rounding boundary.
fn sqrt_rounded(t: &Tensor) -> Tensor {
    t.to_kind(Kind::Double).sqrt().to_kind(Kind::Float)
}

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
        let Some(sq) = sq else { return Tensor::zeros([0], (Kind::Float, Device::Cpu)) };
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
                // Each constant rounded to f32 once, as libtorch does with a scalar operand.
                let (rho, keep, lr, eps) = (self.rho as f32, (1.0 - self.rho) as f32, self.lr as f32, self.eps as f32);
                let mut p = p.shallow_clone();
                // The operations below, in their order and f32 rounding, in one pass.
                let fused = with_values(&mut [&mut p, ms], g, |t, g| {
                    let [p, ms] = t else { return };
                    for ((p, ms), &g) in p.iter_mut().zip(ms.iter_mut()).zip(g) {
                        *ms = *ms * rho + g * g * keep;
                        *p -= g / (*ms + eps).sqrt() * lr;
                    }
                });
                if !fused {
                    let _ = ms.g_mul_scalar_(self.rho).g_add_(&(g.square() * (1.0 - self.rho)));
                    let update = g / sqrt_rounded(&(&*ms + self.eps)) * self.lr;
                    let _ = p.g_sub_(&update);
                }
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
                // Each constant rounded to f32 once, as libtorch does with a scalar operand.
                let (b1, c1) = (self.beta1 as f32, (1.0 - self.beta1) as f32);
                let (b2, c2) = (self.beta2 as f32, (1.0 - self.beta2) as f32);
                let (eps, lr) = (self.eps as f32, lr_t as f32);
                let mut p = p.shallow_clone();
                // The operations below, in their order and f32 rounding, in one pass.
                let fused = with_values(&mut [&mut p, m, v], g, |t, g| {
                    let [p, m, v] = t else { return };
                    for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                        *m = *m * b1 + g * c1;
                        *v = *v * b2 + g * g * c2;
                        *p -= *m / (v.sqrt() + eps) * lr;
                    }
                });
                if !fused {
                    let _ = m.g_mul_scalar_(self.beta1).g_add_(&(g * (1.0 - self.beta1)));
                    let _ = v.g_mul_scalar_(self.beta2).g_add_(&(g.square() * (1.0 - self.beta2)));
                    let update = &*m / (sqrt_rounded(v) + self.eps) * lr_t;
                    let _ = p.g_sub_(&update);
                }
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
    fn the_fused_steps_equal_the_tensor_formulas_bit_for_bit() {
        // Five steps on random gradients: the one-pass loops against the same update written
        // as tensor operations (the path non-contiguous or non-CPU tensors take).
        tch::manual_seed(3);
        let p0 = Tensor::randn([3, 7], (Kind::Float, Device::Cpu));
        let grads: Vec<Tensor> = (0..5).map(|_| Tensor::randn([3, 7], (Kind::Float, Device::Cpu)) * 0.1).collect();
        let bits = |t: &Tensor| -> Vec<u32> {
            Vec::<f32>::try_from(t.flatten(0, -1)).unwrap().iter().map(|x| x.to_bits()).collect()
        };
        // Adam.
        let p = p0.copy().set_requires_grad(true);
        let mut opt = AdamTf1::new(std::slice::from_ref(&p), 3e-3, 1e-5);
        let (want, mut m, mut v) = (p0.copy(), p0.zeros_like(), p0.zeros_like());
        for (t, g) in grads.iter().enumerate() {
            opt.step(std::slice::from_ref(&p), std::slice::from_ref(g));
            let t = t as i32 + 1;
            let lr_t = 3e-3 * (1.0 - 0.999f64.powi(t)).sqrt() / (1.0 - 0.9f64.powi(t));
            m = &m * 0.9 + g * (1.0 - 0.9);
            v = &v * 0.999 + g.square() * (1.0 - 0.999);
            let _ = want.shallow_clone().g_sub_(&(&m / (sqrt_rounded(&v) + 1e-5) * lr_t));
        }
        assert_eq!(bits(&p.detach()), bits(&want), "adam");
        assert_eq!(bits(&opt.state("a")[2].1), bits(&v), "adam's v");
        // RMSProp.
        let p = p0.copy().set_requires_grad(true);
        let mut opt = RmsPropTf1::new(std::slice::from_ref(&p), 7e-4, 0.99, 1e-5);
        let (want, mut ms) = (p0.copy(), p0.ones_like());
        for g in &grads {
            opt.step(std::slice::from_ref(&p), std::slice::from_ref(g));
            ms = &ms * 0.99 + g.square() * (1.0 - 0.99);
            let _ = want.shallow_clone().g_sub_(&(g / sqrt_rounded(&(&ms + 1e-5)) * 7e-4));
        }
        assert_eq!(bits(&p.detach()), bits(&want), "rmsprop");
        // A non-contiguous parameter takes the tensor operations and gets the same values.
        let wide = Tensor::zeros([7, 3], (Kind::Float, Device::Cpu));
        wide.shallow_clone().copy_(&p0.transpose(0, 1));
        let q = wide.transpose(0, 1).set_requires_grad(true);
        assert!(!q.is_contiguous());
        let mut opt = RmsPropTf1::new(std::slice::from_ref(&p0), 7e-4, 0.99, 1e-5);
        for g in &grads {
            opt.step(std::slice::from_ref(&q), std::slice::from_ref(g));
        }
        assert_eq!(bits(&q.detach().contiguous()), bits(&want), "rmsprop, tensor operations");
    }

    #[test]
    fn the_square_root_is_correctly_rounded() {
        // Against f32::sqrt (IEEE, correctly rounded) on a million values over many binades;
        // libtorch's own f32 sqrt differs on AVX2 machines.
        tch::manual_seed(5);
        let x = Tensor::rand([1 << 20], (Kind::Float, Device::Cpu)).exp2_() * Tensor::from(1e-3f32);
        let xs = Vec::<f32>::try_from(&x).unwrap();
        let got = Vec::<f32>::try_from(&sqrt_rounded(&x)).unwrap();
        let off = xs.iter().zip(&got).filter(|(x, r)| x.sqrt().to_bits() != r.to_bits()).count();
        assert_eq!(off, 0, "{off} of {} roots differ from f32::sqrt", xs.len());
    }

    #[test]
    fn a_step_in_one_pass_invalidates_graphs_that_saved_the_old_parameters() {
        // y = Σ p² saves p for its backward; a step written through raw memory must bump p's
        // version so that y.backward() fails, as it does after libtorch's own in-place ops.
        for adam in [true, false] {
            let p = Tensor::from_slice(&[1.0f32, -2.0, 3.0]).set_requires_grad(true);
            let before = p.internal_version();
            let y = (&p * &p).sum(Kind::Float);
            let g = Tensor::from_slice(&[0.5f32, 0.5, 0.5]);
            if adam {
                AdamTf1::new(std::slice::from_ref(&p), 1e-3, 1e-5)
                    .step(std::slice::from_ref(&p), std::slice::from_ref(&g));
            } else {
                RmsPropTf1::new(std::slice::from_ref(&p), 1e-3, 0.99, 1e-5)
                    .step(std::slice::from_ref(&p), std::slice::from_ref(&g));
            }
            assert!(p.internal_version() > before, "adam {adam}: version not bumped");
            let err = y.f_backward().expect_err("backward through a stale graph");
            assert!(err.to_string().contains("modified by an inplace operation"), "adam {adam}: {err}");
            // The values are the step's, and a fresh graph runs.
            assert!(Vec::<f32>::try_from(&p.detach()).unwrap().iter().zip([1.0f32, -2.0, 3.0]).all(|(a, b)| a < &b));
            (&p * &p).sum(Kind::Float).backward();
        }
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
