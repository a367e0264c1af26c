//! Per-agent layers with every agent's parameters stacked along a leading agent axis, so one
//! batched matmul serves all agents while each keeps its own weights (algorithms.md §2.1).
use crate::{act_kernel, lstm_kernel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{Device, Kind, Tensor};

/// The trainable tensors of a model, in a fixed order, with names for checkpoints.
#[derive(Debug, Default)]
pub struct Params {
    pub names: Vec<String>,
    pub tensors: Vec<Tensor>,
}

impl Params {
    /// Registers `value` as a trainable tensor and returns a handle sharing its storage.
    pub fn add(&mut self, name: &str, value: Tensor) -> Tensor {
        let t = value.set_requires_grad(true);
        self.names.push(name.to_string());
        self.tensors.push(t.shallow_clone());
        t
    }

    pub fn zero_grad(&mut self) {
        for t in &mut self.tensors {
            t.zero_grad();
        }
    }

    /// (name, tensor) pairs for a checkpoint.
    pub fn named(&self) -> Vec<(String, Tensor)> {
        self.names.iter().cloned().zip(self.tensors.iter().map(|t| t.shallow_clone())).collect()
    }

    /// Copies values from a checkpoint into the parameters, by name and shape.
    pub fn load(&mut self, named: &[(String, Tensor)]) -> Result<(), String> {
        for (name, t) in self.names.iter().zip(&self.tensors) {
            let src = named
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, s)| s)
                .ok_or_else(|| format!("checkpoint lacks {name}"))?;
            if src.size() != t.size() {
                return Err(format!("{name} has shape {:?} in the checkpoint, {:?} here", src.size(), t.size()));
            }
            tch::no_grad(|| {
                let mut dst = t.shallow_clone();
                dst.copy_(src);
            });
        }
        Ok(())
    }
}

/// A `rows × cols` matrix with orthonormal rows or columns (whichever are fewer), times `scale`:
/// Lasagne's orthogonal initialisation, computed here from a seeded Gaussian by Gram–Schmidt so
/// it does not depend on libtorch's random stream.
pub fn orthogonal(rows: usize, cols: usize, scale: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let (long, short) = (rows.max(cols), rows.min(cols));
    // `short` vectors of length `long`, orthonormalised.
    let mut vs: Vec<Vec<f64>> = Vec::with_capacity(short);
    while vs.len() < short {
        let mut v: Vec<f64> = (0..long).map(|_| StandardNormal.sample(rng)).collect();
        for u in &vs {
            let d: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= d * b);
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-8 {
            v.iter_mut().for_each(|a| *a /= norm);
            vs.push(v);
        }
    }
    let mut m = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let x = if rows >= cols { vs[c][r] } else { vs[r][c] };
            m[r * cols + c] = (x * scale) as f32;
        }
    }
    m
}

/// The init scale of every weight (Lasagne orthogonal × √2).
pub const INIT_SCALE: f64 = std::f64::consts::SQRT_2;

/// Weights `[A, in_max, out]` where agent a's top `in_dims[a]` rows are an orthogonal
/// `in_dims[a] × out` block and the padding rows are zero.
pub fn agent_weights(in_dims: &[usize], in_max: usize, out: usize, rng: &mut ChaCha8Rng, device: Device) -> Tensor {
    let mut w = vec![0.0f32; in_dims.len() * in_max * out];
    for (a, &d) in in_dims.iter().enumerate() {
        if d == 0 {
            continue;
        }
        let block = orthogonal(d, out, INIT_SCALE, rng);
        w[a * in_max * out..a * in_max * out + d * out].copy_from_slice(&block);
    }
    Tensor::from_slice(&w).reshape([in_dims.len() as i64, in_max as i64, out as i64]).to_device(device)
}

/// `y = x W_a + b_a` per agent a: x `[A, B, in]` → `[A, B, out]`.
#[derive(Debug)]
pub struct AgentLinear {
    pub w: Tensor,
    pub b: Tensor,
}

impl AgentLinear {
    pub fn new(
        params: &mut Params,
        name: &str,
        in_dims: &[usize],
        in_max: usize,
        out: usize,
        rng: &mut ChaCha8Rng,
        device: Device,
    ) -> Self {
        let w = params.add(&format!("{name}.w"), agent_weights(in_dims, in_max, out, rng, device));
        let b =
            params.add(&format!("{name}.b"), Tensor::zeros([in_dims.len() as i64, out as i64], (Kind::Float, device)));
        AgentLinear { w, b }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.matmul(&self.w) + self.b.unsqueeze(1)
    }
}

/// The authors' LSTM cell per agent, gates in the order i, f, o, u (not torch's i, f, g, o):
/// z = x Wx + h Wh + b; c' = σ(f) c + σ(i) tanh(u); h' = σ(o) tanh(c'). No forget-gate bias.
#[derive(Debug)]
pub struct AgentLstm {
    pub wx: Tensor,
    pub wh: Tensor,
    pub b: Tensor,
    pub n: i64,
}

/// LSTM state (c, h), each `[A, n]`.
#[derive(Debug)]
pub struct LstmState {
    pub c: Tensor,
    pub h: Tensor,
}

impl LstmState {
    pub fn zeros(agents: usize, n: i64, device: Device) -> Self {
        LstmState {
            c: Tensor::zeros([agents as i64, n], (Kind::Float, device)),
            h: Tensor::zeros([agents as i64, n], (Kind::Float, device)),
        }
    }
    /// A copy that shares no autograd history.
    pub fn detached(&self) -> Self {
        LstmState { c: self.c.detach().copy(), h: self.h.detach().copy() }
    }
}

impl AgentLstm {
    pub fn new(
        params: &mut Params,
        name: &str,
        agents: usize,
        n_in: usize,
        n: usize,
        rng: &mut ChaCha8Rng,
        device: Device,
    ) -> Self {
        let dims = vec![n_in; agents];
        let wx = params.add(&format!("{name}.wx"), agent_weights(&dims, n_in, 4 * n, rng, device));
        let dims = vec![n; agents];
        let wh = params.add(&format!("{name}.wh"), agent_weights(&dims, n, 4 * n, rng, device));
        let b = params.add(&format!("{name}.b"), Tensor::zeros([agents as i64, 4 * n as i64], (Kind::Float, device)));
        AgentLstm { wx, wh, b, n: n as i64 }
    }

    /// Two LSTMs of equal sizes as one over `A₁ + A₂` agents (their weights concatenated along
    /// the agent axis, gradients flowing back to each): the policy's and the value's LSTM then
    /// take one product per step instead of two.
    pub fn stacked(first: &AgentLstm, second: &AgentLstm) -> AgentLstm {
        AgentLstm {
            wx: Tensor::cat(&[&first.wx, &second.wx], 0),
            wh: Tensor::cat(&[&first.wh, &second.wh], 0),
            b: Tensor::cat(&[&first.b, &second.b], 0),
            n: first.n,
        }
    }

    /// One step from the input projection `xw = x Wx` (`[A, 4n]`).
    fn cell(&self, xw: &Tensor, s: &LstmState) -> LstmState {
        let z = xw + s.h.unsqueeze(1).bmm(&self.wh).squeeze_dim(1) + &self.b;
        gates(&z, &s.c, 1)
    }

    /// Runs the cell over `xs` (`[A, T, in]`) from `s0`; returns all h (`[A, T, n]`) and the
    /// final state. The input projection is computed for all steps in one matmul.
    pub fn unroll(&self, xs: &Tensor, s0: &LstmState) -> (Tensor, LstmState) {
        // unbind, not select: select's backward would build a full-sequence zero tensor per step.
        let xw = xs.matmul(&self.wx).unbind(1);
        let mut s = LstmState { c: s0.c.shallow_clone(), h: s0.h.shallow_clone() };
        let mut hs = Vec::with_capacity(xw.len());
        for x in &xw {
            s = self.cell(x, &s);
            hs.push(s.h.shallow_clone());
        }
        (Tensor::stack(&hs, 1), s)
    }

    /// Like [`AgentLstm::unroll`], for learning: the recurrent weight enters each step detached
    /// and the steps' pre-activations z_t are kept, so its gradient Σ_t h_{t−1}ᵀ dz_t can be
    /// formed in one batched product ([`Tape::recurrent_grad`]) instead of autograd adding 120
    /// per-step outer products into it (the dominant cost of BPTT here).
    pub fn unroll_taped(&self, xs: &Tensor, s0: &LstmState) -> (Tensor, LstmState, Tape) {
        let xw = (xs.matmul(&self.wx) + self.b.unsqueeze(1)).unbind(1);
        let wh = self.wh.detach();
        let steps = xw.len();
        let mut s = LstmState { c: s0.c.shallow_clone(), h: s0.h.shallow_clone() };
        let mut hs = Vec::with_capacity(steps);
        let (mut tz, mut th) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        for x in &xw {
            let z = x + s.h.unsqueeze(1).bmm(&wh).squeeze_dim(1);
            th.push(s.h.detach());
            s = gates(&z, &s.c, 1);
            tz.push(z);
            hs.push(s.h.shallow_clone());
        }
        (Tensor::stack(&hs, 1), s, Tape::Ops { z: tz, h_prev: th })
    }

    /// [`AgentLstm::unroll_taped`] over `n_seq` sequences of equal length side by side (one per
    /// environment, `--envs`): `xs` is `[A, N·T, in]`, sequence by sequence; `s0` holds
    /// `[A, N, n]` states. Returns every h (`[A, N·T, n]`, the same order), the final states
    /// (`[A, N, n]`) and the tape, each of whose steps covers all N sequences. One product per
    /// step serves every environment, so the weights are read once, not N times.
    pub fn unroll_batch(&self, xs: &Tensor, s0: &LstmState, n_seq: i64) -> (Tensor, LstmState, Tape) {
        let (a, rows) = (xs.size()[0], xs.size()[1]);
        let steps = rows / n_seq.max(1);
        let xw = (xs.matmul(&self.wx) + self.b.unsqueeze(1)).reshape([a, n_seq, steps, 4 * self.n]).unbind(2);
        let wh = self.wh.detach();
        let mut s = LstmState { c: s0.c.shallow_clone(), h: s0.h.shallow_clone() };
        let mut hs = Vec::with_capacity(xw.len());
        let (mut tz, mut th) = (Vec::with_capacity(xw.len()), Vec::with_capacity(xw.len()));
        for x in &xw {
            let z = x + s.h.bmm(&wh);
            th.push(s.h.detach());
            s = gates(&z, &s.c, 2);
            tz.push(z);
            hs.push(s.h.shallow_clone());
        }
        (Tensor::stack(&hs, 2).reshape([a, rows, self.n]), s, Tape::Ops { z: tz, h_prev: th })
    }

    /// The unroll for learning: `n_seq` sequences side by side as in [`AgentLstm::unroll_batch`]
    /// (`s0` is `[A, n]` when `n_seq` is 1, else `[A, N, n]`; the final state has its shape).
    /// One sequence on the CPU (the paper's protocol) runs in [`lstm_kernel`], agent by agent
    /// with the weights in cache; several sequences run through tensor operations, whose
    /// per-step products then read each weight once for all of them and are faster than the
    /// kernel (docs/benchmarks.md), as is any other device. [`gradients`] takes either tape.
    pub fn unroll_learn(&self, xs: &Tensor, s0: &LstmState, n_seq: i64) -> (Tensor, LstmState, Tape) {
        if n_seq > 1 {
            return self.unroll_batch(xs, s0, n_seq);
        }
        if self.wx.device() != Device::Cpu {
            return self.unroll_taped(xs, s0);
        }
        self.unroll_kernel(xs, s0, n_seq)
    }

    /// [`AgentLstm::unroll_learn`] through [`lstm_kernel`], for any number of sequences.
    pub fn unroll_kernel(&self, xs: &Tensor, s0: &LstmState, n_seq: i64) -> (Tensor, LstmState, Tape) {
        let (a, rows) = (xs.size()[0], xs.size()[1]);
        let n_seq = n_seq.max(1);
        let dims = lstm_kernel::Dims {
            agents: a as usize,
            seqs: n_seq as usize,
            steps: (rows / n_seq) as usize,
            n: self.n as usize,
        };
        let xw = xs.matmul(&self.wx) + self.b.unsqueeze(1);
        let wh = host_values(&self.wh);
        let fwd = lstm_kernel::forward(dims, &host_values(&xw), &wh, &host_values(&s0.h), &host_values(&s0.c));
        let hs = Tensor::from_slice(&fwd.h).reshape([a, rows, self.n]).set_requires_grad(true);
        let (c, h) = fwd.final_state();
        let shape = s0.h.size();
        let last = LstmState { c: Tensor::from_slice(&c).reshape(&shape), h: Tensor::from_slice(&h).reshape(&shape) };
        (hs.shallow_clone(), last, Tape::Kernel { xw, hs, fwd, wh })
    }
}

/// What a learning unroll keeps for [`gradients`]: how the recurrent weight's gradient is formed.
#[derive(Debug)]
pub enum Tape {
    /// From tensor operations ([`AgentLstm::unroll_taped`], [`AgentLstm::unroll_batch`]): each
    /// step's pre-activations (whose gradients autograd returns) and previous hidden state.
    Ops { z: Vec<Tensor>, h_prev: Vec<Tensor> },
    /// From [`lstm_kernel`] on the CPU ([`AgentLstm::unroll_learn`]): autograd stops at the
    /// hidden states `hs` (a leaf), the kernel carries their gradient back through the
    /// recurrence, and it enters the input projection `xw` (still on autograd's graph).
    Kernel { xw: Tensor, hs: Tensor, fwd: lstm_kernel::Forward, wh: Vec<f32> },
}

impl Tape {
    /// dL/dWh = Σ_t h_{t−1}ᵀ dz_t as one `[A, n, T] × [A, T, 4n]` product (`T·N` rows for the
    /// N sequences of [`AgentLstm::unroll_batch`]).
    fn recurrent_grad(h_prev: &[Tensor], dz: &[Tensor]) -> Tensor {
        let h = Tensor::stack(h_prev, 1); // [A, T, n] or [A, T, N, n]
        let d = Tensor::stack(dz, 1);
        let (a, n, four_n) = (h.size()[0], h.size()[h.dim() - 1], d.size()[d.dim() - 1]);
        h.reshape([a, -1, n]).transpose(1, 2).bmm(&d.reshape([a, -1, four_n]))
    }
}

/// A contiguous float tensor on the CPU: one whose values the hand-written loops (the
/// optimisers' single pass, [`act_kernel`]) can read and write in place.
pub(crate) fn is_plain_cpu_float(t: &Tensor) -> bool {
    t.defined() && t.kind() == Kind::Float && t.device() == Device::Cpu && t.is_contiguous()
}

/// The values of a contiguous CPU float tensor, borrowed without a copy; `None` for any other
/// tensor (another device or kind, a strided view), whose caller takes the tensor operations.
pub fn plain_values(t: &Tensor) -> Option<&[f32]> {
    if !is_plain_cpu_float(t) {
        return None;
    }
    let (ptr, n) = (t.data_ptr() as *const f32, t.numel());
    if n == 0 {
        return Some(&[]);
    }
    if ptr.is_null() {
        return None;
    }
    // SAFETY: `ptr` starts a live, contiguous buffer of n f32 (checked above) that the borrowed
    // tensor keeps alive for the slice's lifetime. Its storage may be shared with other handles
    // (a model's parameters are held twice), but the controllers are single-threaded and only
    // their optimiser step writes parameters, never while a decision borrows them.
    Some(unsafe { std::slice::from_raw_parts(ptr, n) })
}

/// A float tensor's values in row-major order, on the host.
pub(crate) fn host_values(t: &Tensor) -> Vec<f32> {
    let t = t.detach().to_kind(Kind::Float).to_device(Device::Cpu).contiguous().view(-1);
    Vec::<f32>::try_from(&t).unwrap_or_else(|_| vec![0.0; t.numel()])
}

/// The per-agent network of IA2C, MA2C and PPO (one for the policy, one for the value):
/// FC 128 on the wave part, FC 64 on neighbour fingerprints (MA2C), FC 32 on the wait part,
/// each ReLU, concatenated into a 64-unit LSTM, then a linear head.
#[derive(Debug)]
pub struct LstmNet {
    fc_wave: AgentLinear,
    fc_fp: Option<AgentLinear>,
    fc_wait: Option<AgentLinear>,
    pub lstm: AgentLstm,
    head: AgentLinear,
}

/// Layer sizes (the authors' num_fw, num_fp, num_ft, num_lstm).
#[derive(Debug, Clone, Copy)]
pub struct NetSizes {
    pub fc_wave: usize,
    pub fc_fp: usize,
    pub fc_wait: usize,
    pub lstm: usize,
}

/// One time slice of network inputs, each `[A, B, width]` (B = 1 when acting, T when learning).
pub struct NetInput<'a> {
    pub wave: &'a Tensor,
    pub fp: Option<&'a Tensor>,
    pub wait: Option<&'a Tensor>,
}

impl LstmNet {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        params: &mut Params,
        name: &str,
        layout: &crate::inputs::InputLayout,
        sizes: NetSizes,
        use_fp: bool,
        out: &[usize],
        out_max: usize,
        rng: &mut ChaCha8Rng,
        device: Device,
    ) -> Self {
        let a = layout.n_agents;
        let fc_wave = AgentLinear::new(
            params,
            &format!("{name}.fc_wave"),
            &layout.wave_dims,
            layout.max_wave,
            sizes.fc_wave,
            rng,
            device,
        );
        let fc_fp = (use_fp && layout.max_fp > 0).then(|| {
            AgentLinear::new(params, &format!("{name}.fc_fp"), &layout.fp_dims, layout.max_fp, sizes.fc_fp, rng, device)
        });
        let fc_wait = (layout.max_wait > 0).then(|| {
            AgentLinear::new(
                params,
                &format!("{name}.fc_wait"),
                &layout.wait_dims,
                layout.max_wait,
                sizes.fc_wait,
                rng,
                device,
            )
        });
        let n_in =
            sizes.fc_wave + fc_fp.as_ref().map_or(0, |_| sizes.fc_fp) + fc_wait.as_ref().map_or(0, |_| sizes.fc_wait);
        let lstm = AgentLstm::new(params, &format!("{name}.lstm"), a, n_in, sizes.lstm, rng, device);
        let dims = vec![sizes.lstm; a];
        let head = {
            let w = params.add(&format!("{name}.head.w"), head_weights(&dims, out, out_max, rng, device));
            let b =
                params.add(&format!("{name}.head.b"), Tensor::zeros([a as i64, out_max as i64], (Kind::Float, device)));
            AgentLinear { w, b }
        };
        LstmNet { fc_wave, fc_fp, fc_wait, lstm, head }
    }

    /// The inputs of the LSTM, `[A, B, n_in]`: the ReLU layers' outputs side by side.
    pub fn features(&self, x: &NetInput) -> Tensor {
        let mut parts = vec![self.fc_wave.forward(x.wave).relu()];
        if let (Some(fc), Some(fp)) = (&self.fc_fp, x.fp) {
            parts.push(fc.forward(fp).relu());
        }
        if let (Some(fc), Some(w)) = (&self.fc_wait, x.wait) {
            parts.push(fc.forward(w).relu());
        }
        Tensor::cat(&parts, 2)
    }

    /// Outputs `[A, T, out_max]` over a sequence, and the final LSTM state.
    pub fn unroll(&self, x: &NetInput, s0: &LstmState) -> (Tensor, LstmState) {
        let (hs, s) = self.lstm.unroll(&self.features(x), s0);
        (self.head.forward(&hs), s)
    }

    /// The linear head on LSTM outputs `[A, B, n]`.
    pub fn head(&self, hs: &Tensor) -> Tensor {
        self.head.forward(hs)
    }

    /// This network's weights as [`act_kernel`] reads them, borrowed; `None` unless every one is
    /// a contiguous CPU float tensor.
    pub fn act_net(&self) -> Option<act_kernel::Net<'_>> {
        fn dense(l: &AgentLinear) -> Option<act_kernel::Dense<'_>> {
            let size = l.w.size();
            let [_, n_in, n_out] = size[..] else { return None };
            let (w, b) = (plain_values(&l.w)?, plain_values(&l.b)?);
            Some(act_kernel::Dense { w, b, n_in: n_in as usize, n_out: n_out as usize })
        }
        let mut layers = vec![dense(&self.fc_wave)?];
        for l in [&self.fc_fp, &self.fc_wait].into_iter().flatten() {
            layers.push(dense(l)?);
        }
        Some(act_kernel::Net {
            layers,
            wx: plain_values(&self.lstm.wx)?,
            wh: plain_values(&self.lstm.wh)?,
            b: plain_values(&self.lstm.b)?,
            n: self.lstm.n as usize,
            head: dense(&self.head)?,
            agents: self.lstm.wx.size().first().copied().unwrap_or(0) as usize,
        })
    }

    /// Outputs `[A, N·T, out_max]` of N sequences side by side, their final states `[A, N, n]`
    /// and the tape ([`AgentLstm::unroll_batch`]).
    pub fn unroll_batch(&self, x: &NetInput, s0: &LstmState, n_seq: i64) -> (Tensor, LstmState, Tape) {
        let (hs, s, tape) = self.lstm.unroll_batch(&self.features(x), s0, n_seq);
        (self.head.forward(&hs), s, tape)
    }
}

/// Head weights: orthogonal `lstm × out[a]` blocks in the first `out[a]` columns of each agent.
fn head_weights(in_dims: &[usize], out: &[usize], out_max: usize, rng: &mut ChaCha8Rng, device: Device) -> Tensor {
    let n_in = in_dims.first().copied().unwrap_or(0);
    let mut w = vec![0.0f32; in_dims.len() * n_in * out_max];
    for (a, &k) in out.iter().enumerate() {
        let block = orthogonal(n_in, k, INIT_SCALE, rng);
        for r in 0..n_in {
            for c in 0..k {
                w[a * n_in * out_max + r * out_max + c] = block[r * k + c];
            }
        }
    }
    Tensor::from_slice(&w).reshape([in_dims.len() as i64, n_in as i64, out_max as i64]).to_device(device)
}

/// An additive mask `[A, 1, max]`: 0 for an agent's real actions, −1e9 for padding.
pub fn action_mask(n_actions: &[usize], max: usize, device: Device) -> Tensor {
    let mut m = vec![0.0f32; n_actions.len() * max];
    for (a, &k) in n_actions.iter().enumerate() {
        for x in &mut m[a * max + k..(a + 1) * max] {
            *x = -1e9;
        }
    }
    Tensor::from_slice(&m).reshape([n_actions.len() as i64, 1, max as i64]).to_device(device)
}

/// A seeded initialisation stream.
pub fn init_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// `[A, B, width]` tensor from a row-major buffer of `A × width` (B = 1).
pub fn batch1(data: &[f32], agents: usize, width: usize, device: Device) -> Tensor {
    Tensor::from_slice(data).reshape([agents as i64, 1, width as i64]).to_device(device)
}

/// Gradients of `loss` for every tensor of `params`, in order. Each `(tape, names)` says that
/// the parameters `names` are LSTM recurrent weights applied through `tape`, stacked in that
/// order along its agent axis (one name for one LSTM, two for [`AgentLstm::stacked`]); their
/// gradients are formed from the tape, every other one comes from autograd. Parameters the loss
/// does not reach get 0.
pub fn gradients(params: &Params, loss: &Tensor, tapes: &[(&Tape, &[&str])]) -> Vec<Tensor> {
    let taped = |name: &str| {
        tapes.iter().enumerate().find_map(|(k, (_, names))| names.iter().position(|n| *n == name).map(|j| (k, j)))
    };
    let free: Vec<usize> = (0..params.names.len()).filter(|&i| taped(&params.names[i]).is_none()).collect();
    let mut inputs: Vec<Tensor> = free.iter().map(|&i| params.tensors[i].shallow_clone()).collect();
    // Where autograd stops for each tape: every step's pre-activations, or the hidden states.
    let mut offsets = Vec::new();
    for (tape, _) in tapes {
        offsets.push(inputs.len());
        match tape {
            Tape::Ops { z, .. } => inputs.extend(z.iter().map(|z| z.shallow_clone())),
            Tape::Kernel { hs, .. } => inputs.push(hs.shallow_clone()),
        }
    }
    let grads = Tensor::run_backward(&[loss], &inputs, false, false);
    let grad_or_zeros = |at: usize, like: &Tensor| {
        if grads[at].defined() {
            grads[at].shallow_clone()
        } else {
            like.zeros_like()
        }
    };
    let mut free_grads: Vec<Tensor> =
        free.iter().enumerate().map(|(k, &i)| grad_or_zeros(k, &params.tensors[i])).collect();
    // Per tape, the recurrent gradient of its stacked weights (split back by name), and for the
    // kernel's tapes the gradient that enters the input projections.
    let mut surrogate: Option<Tensor> = None;
    let recurrent: Vec<Vec<Tensor>> = tapes
        .iter()
        .zip(&offsets)
        .map(|((tape, names), &at)| {
            let whole = match tape {
                Tape::Ops { z, h_prev } => {
                    let dz: Vec<Tensor> = (0..z.len()).map(|j| grad_or_zeros(at + j, &z[j])).collect();
                    Tape::recurrent_grad(h_prev, &dz)
                }
                Tape::Kernel { xw, hs, fwd, wh } => {
                    let dh = host_values(&grad_or_zeros(at, hs));
                    let (dz, dwh) = lstm_kernel::backward(fwd, wh, &dh);
                    let term = (xw * Tensor::from_slice(&dz).reshape(xw.size())).sum(Kind::Float);
                    surrogate = Some(match surrogate.take() {
                        Some(s) => s + term,
                        None => term,
                    });
                    let d = fwd.dims;
                    Tensor::from_slice(&dwh).reshape([d.agents as i64, d.n as i64, 4 * d.n as i64])
                }
            };
            whole.chunk(names.len() as i64, 0)
        })
        .collect();
    // Σ xw · dz has the gradient dz at xw: one more backward carries it into Wx, b and below.
    if let Some(s) = surrogate {
        let more = Tensor::run_backward(&[s], &inputs[..free.len()], false, false);
        for (g, m) in free_grads.iter_mut().zip(&more) {
            if m.defined() {
                *g = &*g + m;
            }
        }
    }
    let mut free_grads = free_grads.into_iter();
    params
        .names
        .iter()
        .map(|name| match taped(name) {
            Some((k, j)) => recurrent[k][j].shallow_clone(),
            None => free_grads.next().unwrap_or_else(|| Tensor::zeros([1], (Kind::Float, Device::Cpu))),
        })
        .collect()
}

/// The LSTM's gates from the pre-activations `z` (input, forget, output, candidate, in chunks of
/// `n` along `dim`) and the previous cell state: the next cell and hidden state.
fn gates(z: &Tensor, c_prev: &Tensor, dim: i64) -> LstmState {
    let g = z.chunk(4, dim);
    let (i, f, o, u) = (g[0].sigmoid(), g[1].sigmoid(), g[2].sigmoid(), g[3].tanh());
    let c = f * c_prev + i * u;
    let h = o * c.tanh();
    LstmState { c, h }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taped_gradients_equal_plain_autograd() {
        // Two agents, T = 5: the gradients of every LSTM parameter through the tape must equal
        // those of an ordinary backward pass.
        let mut p = Params::default();
        let lstm = AgentLstm::new(&mut p, "l", 2, 3, 4, &mut init_rng(4), Device::Cpu);
        tch::manual_seed(0);
        let xs = Tensor::randn([2, 5, 3], (Kind::Float, Device::Cpu));
        let target = Tensor::randn([2, 5, 4], (Kind::Float, Device::Cpu));
        let s0 = LstmState::zeros(2, 4, Device::Cpu);
        let (hs, _) = lstm.unroll(&xs, &s0);
        ((&hs - &target).square().sum(Kind::Float)).backward();
        let plain: Vec<Tensor> = p.tensors.iter().map(|t| t.grad().copy()).collect();
        p.zero_grad();
        // Both learning unrolls: the tensor operations' tape and the CPU kernel's.
        for kernel in [false, true] {
            let (hs, _, tape) = if kernel { lstm.unroll_learn(&xs, &s0, 1) } else { lstm.unroll_taped(&xs, &s0) };
            assert_eq!(matches!(tape, Tape::Kernel { .. }), kernel);
            let loss = (&hs - &target).square().sum(Kind::Float);
            let taped = gradients(&p, &loss, &[(&tape, &["l.wh"])]);
            for ((name, a), b) in p.names.iter().zip(&plain).zip(&taped) {
                let diff = (a - b).abs().max().double_value(&[]);
                assert!(diff < 1e-5, "{name} (kernel {kernel}): max difference {diff}");
            }
        }
    }

    #[test]
    fn the_kernel_unroll_equals_the_tensor_operations() {
        // Two agents, three sequences of four steps side by side, random starting states: the
        // kernel's hidden states, final states and every gradient (input weights, bias,
        // recurrent weights and the layer below, through the input projection) equal those of
        // the tensor operations.
        let mut p = Params::default();
        let below = AgentLinear::new(&mut p, "fc", &[3, 2], 3, 5, &mut init_rng(6), Device::Cpu);
        let lstm = AgentLstm::new(&mut p, "l", 2, 5, 4, &mut init_rng(7), Device::Cpu);
        tch::manual_seed(1);
        let raw = Tensor::randn([2, 12, 3], (Kind::Float, Device::Cpu));
        let target = Tensor::randn([2, 12, 4], (Kind::Float, Device::Cpu));
        let s0 = LstmState {
            c: Tensor::randn([2, 3, 4], (Kind::Float, Device::Cpu)),
            h: Tensor::randn([2, 3, 4], (Kind::Float, Device::Cpu)) * 0.5,
        };
        let run = |kernel: bool| {
            let xs = below.forward(&raw).tanh();
            let (hs, last, tape) =
                if kernel { lstm.unroll_kernel(&xs, &s0, 3) } else { lstm.unroll_batch(&xs, &s0, 3) };
            let loss = (&hs - &target).square().sum(Kind::Float);
            let grads = gradients(&p, &loss, &[(&tape, &["l.wh"])]);
            (hs.detach(), last, grads)
        };
        let (hs_k, last_k, g_k) = run(true);
        let (hs_o, last_o, g_o) = run(false);
        let diff = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
        assert!(diff(&hs_k, &hs_o) < 1e-6);
        assert!(diff(&last_k.c, &last_o.c) < 1e-6 && diff(&last_k.h, &last_o.h) < 1e-6);
        assert_eq!(last_k.h.size(), vec![2, 3, 4]);
        for ((name, a), b) in p.names.iter().zip(&g_k).zip(&g_o) {
            assert!(a.abs().sum(Kind::Float).double_value(&[]) > 0.0, "{name} has no gradient");
            assert!(diff(a, b) < 1e-5, "{name}: max difference {}", diff(a, b));
        }
    }

    #[test]
    fn orthogonal_blocks_are_orthonormal_times_scale() {
        let mut rng = init_rng(3);
        for (r, c) in [(6, 4), (4, 6), (5, 5)] {
            let m = orthogonal(r, c, 2.0, &mut rng);
            let k = r.min(c);
            // Gram matrix of the shorter side = 4 I.
            for i in 0..k {
                for j in 0..k {
                    let dot: f32 = if r >= c {
                        (0..r).map(|x| m[x * c + i] * m[x * c + j]).sum()
                    } else {
                        (0..c).map(|x| m[i * c + x] * m[j * c + x]).sum()
                    };
                    let want = if i == j { 4.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-4, "{r}x{c} ({i},{j}): {dot}");
                }
            }
        }
        assert_eq!(orthogonal(3, 2, 1.0, &mut init_rng(9)), orthogonal(3, 2, 1.0, &mut init_rng(9)));
    }

    #[test]
    fn lstm_cell_matches_the_formula_by_hand() {
        // One agent, one input, n = 1: z = x wx + h wh + b with the gates in order i, f, o, u.
        let mut p = Params::default();
        let mut rng = init_rng(1);
        let lstm = AgentLstm::new(&mut p, "l", 1, 1, 1, &mut rng, Device::Cpu);
        tch::no_grad(|| {
            lstm.wx.shallow_clone().copy_(&Tensor::from_slice(&[0.5f32, -1.0, 2.0, 1.0]).reshape([1, 1, 4]));
            lstm.wh.shallow_clone().copy_(&Tensor::from_slice(&[1.0f32, 0.5, 0.0, -1.0]).reshape([1, 1, 4]));
        });
        let s0 = LstmState {
            c: Tensor::from_slice(&[0.3f32]).reshape([1, 1]),
            h: Tensor::from_slice(&[0.2f32]).reshape([1, 1]),
        };
        let x = Tensor::from_slice(&[1.0f32]).reshape([1, 1, 1]);
        let (hs, s) = lstm.unroll(&x, &s0);
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        // z = [0.5 + 0.2, -1 + 0.1, 2 + 0, 1 - 0.2]
        let (i, f, o, u) = (sig(0.7), sig(-0.9), sig(2.0), (0.8f64).tanh());
        let c = f * 0.3 + i * u;
        let h = o * c.tanh();
        assert!((s.c.double_value(&[0, 0]) - c).abs() < 1e-6);
        assert!((hs.double_value(&[0, 0, 0]) - h).abs() < 1e-6);
    }

    #[test]
    fn agents_do_not_share_weights_and_padding_is_inert() {
        // Two agents, input widths 1 and 2 padded to 2: agent 0's second input must not matter.
        let mut p = Params::default();
        let mut rng = init_rng(5);
        let lin = AgentLinear::new(&mut p, "fc", &[1, 2], 2, 3, &mut rng, Device::Cpu);
        let w0 = lin.w.get(0);
        assert_eq!(w0.get(1).abs().sum(Kind::Float).double_value(&[]), 0.0, "padding row is zero");
        assert_ne!(lin.w.get(0).get(0), lin.w.get(1).get(0));
        let x = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 0.0]).reshape([2, 1, 2]);
        let y = lin.forward(&x).sum(Kind::Float);
        y.backward();
        assert_eq!(lin.w.grad().get(0).get(1).abs().sum(Kind::Float).double_value(&[]), 0.0);
    }

    #[test]
    fn params_round_trip_by_name() {
        let mut a = Params::default();
        let mut b = Params::default();
        AgentLinear::new(&mut a, "fc", &[2], 2, 2, &mut init_rng(1), Device::Cpu);
        AgentLinear::new(&mut b, "fc", &[2], 2, 2, &mut init_rng(2), Device::Cpu);
        assert_ne!(a.tensors[0], b.tensors[0]);
        b.load(&a.named()).unwrap();
        assert_eq!(a.tensors[0], b.tensors[0]);
        let mut c = Params::default();
        AgentLinear::new(&mut c, "fc", &[3], 3, 2, &mut init_rng(2), Device::Cpu);
        assert!(c.load(&a.named()).unwrap_err().contains("shape"));
    }
}
