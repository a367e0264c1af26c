//! The model IA2C, MA2C and PPO share: per agent a policy network and a separate value network,
//! each `LstmNet`, plus the rollout of one update period. The algorithms' losses and updates live
//! in their own plugin files.
use plugin_api::{EnvSpec, Observation, PluginError};
use tch::{Device, Kind, Tensor};

use crate::act_kernel;
use crate::inputs::InputLayout;
use crate::nn::{
    action_mask, batch1, gradients, host_values, init_rng, AgentLstm, LstmNet, LstmState, NetInput, NetSizes, Params,
    Tape,
};

/// One decision's network inputs, as flat row-major buffers `[A × width]`.
#[derive(Debug, Clone, Default)]
pub struct StepInputs {
    pub wave: Vec<f32>,
    pub wait: Vec<f32>,
    pub fp: Vec<f32>,
}

/// What acting produced for one decision.
#[derive(Debug, Clone)]
pub struct ActOutput {
    /// Per agent, its action probabilities (length = its action count).
    pub probs: Vec<Vec<f32>>,
    pub values: Vec<f32>,
}

/// The transitions since the last update, and the LSTM states they started from.
#[derive(Debug, Default)]
pub struct Rollout {
    pub inputs: Vec<StepInputs>,
    /// `[T][A]`
    pub actions: Vec<Vec<u32>>,
    pub rewards: Vec<Vec<f32>>,
    pub values: Vec<Vec<f32>>,
    /// log π(a) of the taken action when it was sampled (PPO's old log-probability).
    pub logp: Vec<Vec<f32>>,
    /// Done flag after each step.
    pub dones: Vec<bool>,
    pub start_pi: Option<LstmState>,
    pub start_v: Option<LstmState>,
    /// The (policy, value) LSTM states before each step, when the learner asked for them
    /// (PPO's minibatches start mid-rollout).
    pub step_states: Vec<(LstmState, LstmState)>,
}

impl Rollout {
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
    pub fn clear(&mut self) {
        *self = Rollout::default();
    }
    /// Rewards of agent `a` over the rollout.
    pub fn agent_rewards(&self, a: usize) -> Vec<f32> {
        self.rewards.iter().map(|r| r[a]).collect()
    }
    pub fn agent_values(&self, a: usize) -> Vec<f32> {
        self.values.iter().map(|v| v[a]).collect()
    }
}

/// What an [`ActorCritic`] carries from one decision to the next within an episode.
pub struct Runtime {
    pub state_pi: LstmState,
    pub state_v: LstmState,
    pub policies: Vec<Vec<f32>>,
}

pub struct ActorCritic {
    pub layout: InputLayout,
    pub device: Device,
    pub params: Params,
    pi: LstmNet,
    v: LstmNet,
    mask: Tensor,
    pub state_pi: LstmState,
    pub state_v: LstmState,
    use_fp: bool,
    /// Each agent's latest policy (MA2C's fingerprints read their neighbours').
    pub policies: Vec<Vec<f32>>,
}

impl ActorCritic {
    pub fn new(
        spec: &EnvSpec,
        sizes: NetSizes,
        neighbour_scale: f32,
        use_fp: bool,
        seed: u64,
        device: Device,
    ) -> Result<Self, PluginError> {
        let layout = InputLayout::new(spec, neighbour_scale)?;
        let mut rng = init_rng(seed);
        let mut params = Params::default();
        let pi = LstmNet::new(
            &mut params,
            "pi",
            &layout,
            sizes,
            use_fp,
            &layout.n_actions,
            layout.max_actions,
            &mut rng,
            device,
        );
        let ones = vec![1; layout.n_agents];
        let v = LstmNet::new(&mut params, "v", &layout, sizes, use_fp, &ones, 1, &mut rng, device);
        let mask = action_mask(&layout.n_actions, layout.max_actions, device);
        let n = layout.n_agents;
        let lstm = sizes.lstm as i64;
        Ok(ActorCritic {
            policies: layout.uniform_policies(),
            state_pi: LstmState::zeros(n, lstm, device),
            state_v: LstmState::zeros(n, lstm, device),
            layout,
            device,
            params,
            pi,
            v,
            mask,
            use_fp,
        })
    }

    /// Swaps this model's recurrent state (LSTM states and fingerprints) with `other`: how one
    /// model acts for several environments, each keeping its own state between decisions.
    pub fn swap_runtime(&mut self, other: &mut Runtime) {
        std::mem::swap(&mut self.state_pi, &mut other.state_pi);
        std::mem::swap(&mut self.state_v, &mut other.state_v);
        std::mem::swap(&mut self.policies, &mut other.policies);
    }

    /// The state of a fresh episode, for an environment's slot.
    pub fn fresh_runtime(&self) -> Runtime {
        let (n, lstm) = (self.layout.n_agents, self.pi.lstm.n);
        Runtime {
            state_pi: LstmState::zeros(n, lstm, self.device),
            state_v: LstmState::zeros(n, lstm, self.device),
            policies: self.layout.uniform_policies(),
        }
    }

    /// Zero LSTM states and uniform fingerprints: the start of an episode.
    pub fn reset_state(&mut self) {
        let (n, lstm) = (self.layout.n_agents, self.pi.lstm.n);
        self.state_pi = LstmState::zeros(n, lstm, self.device);
        self.state_v = LstmState::zeros(n, lstm, self.device);
        self.policies = self.layout.uniform_policies();
    }

    pub fn inputs(&self, obs: &Observation) -> StepInputs {
        StepInputs {
            wave: self.layout.wave_input(obs),
            wait: self.layout.wait_input(obs),
            fp: if self.use_fp { self.layout.fingerprint_input(&self.policies) } else { Vec::new() },
        }
    }

    fn tensors(&self, xs: &[&StepInputs]) -> (Tensor, Option<Tensor>, Option<Tensor>) {
        let l = &self.layout;
        let stack = |get: &dyn Fn(&StepInputs) -> &[f32], width: usize| -> Tensor {
            let parts: Vec<Tensor> = xs.iter().map(|x| batch1(get(x), l.n_agents, width, self.device)).collect();
            Tensor::cat(&parts, 1)
        };
        let wave = stack(&|x| &x.wave, l.max_wave);
        let wait = (l.max_wait > 0).then(|| stack(&|x| &x.wait, l.max_wait));
        let fp = (self.use_fp && l.max_fp > 0).then(|| stack(&|x| &x.fp, l.max_fp));
        (wave, fp, wait)
    }

    /// Policy logits (masked) `[A, T, max_actions]` and values `[A, T]` over a sequence from the
    /// given states, with plain autograd: the reference the taped unrolls are tested against.
    pub fn unroll(
        &self,
        xs: &[&StepInputs],
        s_pi: &LstmState,
        s_v: &LstmState,
    ) -> (Tensor, Tensor, LstmState, LstmState) {
        let (wave, fp, wait) = self.tensors(xs);
        let x = NetInput { wave: &wave, fp: fp.as_ref(), wait: wait.as_ref() };
        let (logits, s_pi) = self.pi.unroll(&x, s_pi);
        let (values, s_v) = self.v.unroll(&x, s_v);
        (logits + &self.mask, values.squeeze_dim(2), s_pi, s_v)
    }

    /// [`ActorCritic::unroll`] for learning: logits, values and the LSTMs' tape, from which
    /// [`ActorCritic::gradients`] forms the recurrent weights' gradients in one product. The
    /// policy's and the value's LSTMs run as one ([`AgentLstm::stacked`]): half the per-step
    /// operations of two, forward and backward.
    pub fn unroll_taped(&self, xs: &[&StepInputs], s_pi: &LstmState, s_v: &LstmState) -> (Tensor, Tensor, Tape) {
        self.unroll_taped_batch(&[xs], &[s_pi], &[s_v])
    }

    /// [`ActorCritic::unroll_taped`] for N sequences of equal length side by side (the N
    /// environments' rollouts of one window): logits `[A, N·T, K]` and values `[A, N·T]`,
    /// sequence by sequence, from each sequence's own starting states. A loss that averages over
    /// axis 1 is then the mean of the N sequences' losses, in one pass.
    pub fn unroll_taped_batch<S: AsRef<[X]>, X: std::borrow::Borrow<StepInputs>>(
        &self,
        seqs: &[S],
        s_pi: &[&LstmState],
        s_v: &[&LstmState],
    ) -> (Tensor, Tensor, Tape) {
        let flat: Vec<&StepInputs> = seqs.iter().flat_map(|s| s.as_ref().iter().map(|x| x.borrow())).collect();
        let (wave, fp, wait) = self.tensors(&flat);
        let x = NetInput { wave: &wave, fp: fp.as_ref(), wait: wait.as_ref() };
        let a = self.layout.n_agents as i64;
        // Policy agents first, then value agents, along the agent axis.
        let features = Tensor::cat(&[self.pi.features(&x), self.v.features(&x)], 0);
        let (pi, v) = (stack_states(s_pi), stack_states(s_v));
        let s0 = LstmState { c: Tensor::cat(&[&pi.c, &v.c], 0), h: Tensor::cat(&[&pi.h, &v.h], 0) };
        let s0 = if seqs.len() == 1 { LstmState { c: s0.c.squeeze_dim(1), h: s0.h.squeeze_dim(1) } } else { s0 };
        let lstm = AgentLstm::stacked(&self.pi.lstm, &self.v.lstm);
        let (hs, _, tape) = lstm.unroll_learn(&features, &s0, seqs.len() as i64);
        let logits = self.pi.head(&hs.narrow(0, 0, a)) + &self.mask;
        let values = self.v.head(&hs.narrow(0, a, a)).squeeze_dim(2);
        (logits, values, tape)
    }

    /// Gradients of `loss` for every parameter, in `params` order.
    pub fn gradients(&self, loss: &Tensor, tape: &Tape) -> Vec<Tensor> {
        gradients(&self.params, loss, &[(tape, &["pi.lstm.wh", "v.lstm.wh"])])
    }

    /// One decision for N environments in one pass (`--envs`): `runtimes[e]` is environment
    /// e's recurrent state, advanced here; `xs[e]` its inputs.
    pub fn act_batch(&self, xs: &[StepInputs], runtimes: &mut [&mut Runtime]) -> Vec<ActOutput> {
        let refs: Vec<&StepInputs> = xs.iter().collect();
        let states: Vec<(&LstmState, &LstmState)> = runtimes.iter().map(|r| (&r.state_pi, &r.state_v)).collect();
        let outs = self.decide(&refs, &states);
        runtimes
            .iter_mut()
            .zip(outs)
            .map(|(rt, (out, s_pi, s_v))| {
                rt.state_pi = s_pi;
                rt.state_v = s_v;
                rt.policies = out.probs.clone();
                out
            })
            .collect()
    }

    /// One decision: advances both LSTM states, records the policies (fingerprints).
    pub fn act(&mut self, x: &StepInputs) -> ActOutput {
        let mut outs = self.decide(&[x], &[(&self.state_pi, &self.state_v)]);
        let (out, s_pi, s_v) = outs.remove(0);
        self.state_pi = s_pi;
        self.state_v = s_v;
        self.policies = out.probs.clone();
        out
    }

    /// V(s) from the current value state without advancing it (the bootstrap value).
    pub fn peek_value(&self, x: &StepInputs) -> Vec<f32> {
        self.decide(&[x], &[(&self.state_pi, &self.state_v)]).remove(0).0.values
    }

    /// One decision for each environment (`xs[e]` its inputs, `states[e]` its policy and value
    /// LSTM states, `[A, n]` each): its outputs and advanced states, without autograd. One
    /// environment on the CPU (the paper's protocol) runs by hand ([`act_kernel`]): a
    /// matrix-vector product per layer and agent, bound by reading the weights, without the
    /// tensor operations' per-call costs. Several environments, or another device, run through
    /// tensor operations, whose batched products read each weight once for all environments
    /// and are then faster (docs/benchmarks.md, "Acting by hand").
    fn decide(
        &self,
        xs: &[&StepInputs],
        states: &[(&LstmState, &LstmState)],
    ) -> Vec<(ActOutput, LstmState, LstmState)> {
        let by_hand = if xs.len() == 1 { self.decide_by_hand(xs, states) } else { None };
        by_hand.unwrap_or_else(|| self.decide_by_tensors(xs, states))
    }

    /// [`ActorCritic::decide`] through tensor operations, all environments in one batch (any
    /// device; `examples/act_speed.rs` times it against the hand-written pass).
    pub fn decide_by_tensors(
        &self,
        xs: &[&StepInputs],
        states: &[(&LstmState, &LstmState)],
    ) -> Vec<(ActOutput, LstmState, LstmState)> {
        let n = xs.len() as i64;
        let (probs, values, s_pi, s_v) = tch::no_grad(|| {
            let (wave, fp, wait) = self.tensors(xs);
            let x = NetInput { wave: &wave, fp: fp.as_ref(), wait: wait.as_ref() };
            let pi: Vec<&LstmState> = states.iter().map(|s| s.0).collect();
            let v: Vec<&LstmState> = states.iter().map(|s| s.1).collect();
            let (logits, s_pi, _) = self.pi.unroll_batch(&x, &stack_states(&pi), n);
            let (values, s_v, _) = self.v.unroll_batch(&x, &stack_states(&v), n);
            ((logits + &self.mask).softmax(2, Kind::Float), values.squeeze_dim(2), s_pi, s_v)
        });
        let column = |s: &LstmState, e: i64| LstmState { c: s.c.select(1, e).copy(), h: s.h.select(1, e).copy() };
        (0..n)
            .map(|e| {
                let probs = self.rows(&probs.select(1, e));
                let values = host_values(&values.select(1, e));
                (ActOutput { probs, values }, column(&s_pi, e), column(&s_v, e))
            })
            .collect()
    }

    /// [`ActorCritic::decide`] through [`act_kernel`], or `None` when the weights are not plain
    /// CPU tensors (another device). The same arithmetic as the tensor operations up to float
    /// rounding (tested).
    pub fn decide_by_hand(
        &self,
        xs: &[&StepInputs],
        states: &[(&LstmState, &LstmState)],
    ) -> Option<Vec<(ActOutput, LstmState, LstmState)>> {
        let (pi, v) = (self.pi.act_net()?, self.v.act_net()?);
        let l = &self.layout;
        let (a, m) = (l.n_agents, l.max_actions);
        let (fp, wait) = (self.use_fp && l.max_fp > 0, l.max_wait > 0);
        fn inputs(x: &StepInputs, fp: bool, wait: bool) -> Vec<&[f32]> {
            let mut parts = vec![x.wave.as_slice()];
            if fp {
                parts.push(&x.fp);
            }
            if wait {
                parts.push(&x.wait);
            }
            parts
        }
        let mut pi_state: Vec<(Vec<f32>, Vec<f32>)> =
            states.iter().map(|(s, _)| (host_values(&s.h), host_values(&s.c))).collect();
        let mut v_state: Vec<(Vec<f32>, Vec<f32>)> =
            states.iter().map(|(_, s)| (host_values(&s.h), host_values(&s.c))).collect();
        let mut logits = vec![vec![0.0f32; a * m]; xs.len()];
        let mut values = vec![vec![0.0f32; a]; xs.len()];
        for (net, state, out) in [(&pi, &mut pi_state, &mut logits), (&v, &mut v_state, &mut values)] {
            let mut envs: Vec<act_kernel::EnvStep> = xs
                .iter()
                .zip(state.iter_mut())
                .zip(out.iter_mut())
                .map(|((x, (h, c)), out)| act_kernel::EnvStep { inputs: inputs(x, fp, wait), h, c, out })
                .collect();
            act_kernel::step(net, &mut envs).ok()?;
        }
        let n = self.pi.lstm.n;
        let state = |(h, c): (Vec<f32>, Vec<f32>)| LstmState {
            c: Tensor::from_slice(&c).reshape([a as i64, n]).to_device(self.device),
            h: Tensor::from_slice(&h).reshape([a as i64, n]).to_device(self.device),
        };
        Some(
            logits
                .into_iter()
                .zip(values)
                .zip(pi_state.into_iter().zip(v_state))
                .map(|((logits, values), (s_pi, s_v))| {
                    let probs = (0..a).map(|i| softmax(&logits[i * m..i * m + l.n_actions[i]])).collect();
                    (ActOutput { probs, values }, state(s_pi), state(s_v))
                })
                .collect(),
        )
    }

    /// Per-agent rows of a `[A, max_actions]` tensor, cut to each agent's action count.
    fn rows(&self, t: &Tensor) -> Vec<Vec<f32>> {
        let flat = host_values(t);
        let m = self.layout.max_actions;
        (0..self.layout.n_agents).map(|a| flat[a * m..a * m + self.layout.n_actions[a]].to_vec()).collect()
    }
}

/// exp(x − max) / Σ exp(x − max) in f32, as `Tensor::softmax` computes it.
fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = logits.iter().map(|&x| (x - max).exp()).collect();
    let sum: f32 = e.iter().sum();
    e.into_iter().map(|x| x / sum).collect()
}

/// N states `[A, n]` as one `[A, N, n]`.
fn stack_states(states: &[&LstmState]) -> LstmState {
    let c: Vec<&Tensor> = states.iter().map(|s| &s.c).collect();
    let h: Vec<&Tensor> = states.iter().map(|s| &s.h).collect();
    LstmState { c: Tensor::stack(&c, 1), h: Tensor::stack(&h, 1) }
}

/// `[A, T]` tensor from `[T][A]` rows.
pub fn agent_time(rows: &[Vec<f32>], device: Device) -> Tensor {
    let t = rows.len() as i64;
    let a = rows.first().map_or(0, Vec::len) as i64;
    let flat: Vec<f32> = rows.iter().flatten().copied().collect();
    Tensor::from_slice(&flat).reshape([t, a]).transpose(0, 1).contiguous().to_device(device)
}

/// `[A, T]` i64 tensor of actions from `[T][A]`.
pub fn agent_time_actions(rows: &[Vec<u32>], device: Device) -> Tensor {
    let t = rows.len() as i64;
    let a = rows.first().map_or(0, Vec::len) as i64;
    let flat: Vec<i64> = rows.iter().flatten().map(|&x| i64::from(x)).collect();
    Tensor::from_slice(&flat).reshape([t, a]).transpose(0, 1).contiguous().to_device(device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing::{grid_spec, varied_observation};

    fn model(use_fp: bool) -> ActorCritic {
        let sizes = NetSizes { fc_wave: 8, fc_fp: if use_fp { 4 } else { 0 }, fc_wait: 4, lstm: 6 };
        ActorCritic::new(&grid_spec(2, 3), sizes, 1.0, use_fp, 7, Device::Cpu).unwrap()
    }

    /// A state with every entry drawn from `seed`, so the sequences start apart.
    fn state(m: &ActorCritic, seed: i64) -> LstmState {
        tch::manual_seed(seed);
        let shape = [m.layout.n_agents as i64, m.pi.lstm.n];
        LstmState {
            c: Tensor::randn(shape, (Kind::Float, Device::Cpu)),
            h: Tensor::randn(shape, (Kind::Float, Device::Cpu)) * 0.5,
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn batched_rollouts_give_each_sequence_its_outputs_and_the_mean_gradient() {
        for use_fp in [false, true] {
            let m = model(use_fp);
            let seqs: Vec<Vec<StepInputs>> = (0..3u64)
                .map(|e| (0..4).map(|t| m.inputs(&varied_observation(&grid_spec(2, 3), 10 * e + t))).collect())
                .collect();
            let starts: Vec<(LstmState, LstmState)> =
                (0..3).map(|e| (state(&m, 2 * e), state(&m, 2 * e + 1))).collect();
            // Per sequence: mean over its steps of Σ_agents (log π(a=0) + V²).
            let loss = |logits: &Tensor, values: &Tensor| {
                let lp = logits.log_softmax(2, Kind::Float).select(2, 0);
                (lp + values.square()).mean_dim(1, false, Kind::Float).sum(Kind::Float)
            };
            let mut each_grads = Vec::new();
            let mut each_logits = Vec::new();
            for (seq, (sp, sv)) in seqs.iter().zip(&starts) {
                let xs: Vec<&StepInputs> = seq.iter().collect();
                let (logits, values, tape) = m.unroll_taped(&xs, sp, sv);
                each_grads.push(m.gradients(&loss(&logits, &values), &tape));
                each_logits.push(logits.detach());
            }
            let refs: Vec<&[StepInputs]> = seqs.iter().map(Vec::as_slice).collect();
            let sp: Vec<&LstmState> = starts.iter().map(|s| &s.0).collect();
            let sv: Vec<&LstmState> = starts.iter().map(|s| &s.1).collect();
            let (logits, values, tape) = m.unroll_taped_batch(&refs, &sp, &sv);
            assert_eq!(logits.size()[1], 12, "3 sequences × 4 steps");
            for (e, l) in each_logits.iter().enumerate() {
                assert!(max_diff(&logits.narrow(1, 4 * e as i64, 4), l) < 1e-5, "sequence {e}'s logits (fp {use_fp})");
            }
            let batched = m.gradients(&loss(&logits, &values), &tape);
            for (i, name) in m.params.names.iter().enumerate() {
                let mean = tch::no_grad(|| {
                    each_grads.iter().map(|g| g[i].shallow_clone()).reduce(|a, b| a + b).unwrap() / 3.0
                });
                let scale = mean.abs().max().double_value(&[]).max(1e-3);
                let d = max_diff(&batched[i], &mean) / scale;
                assert!(d < 1e-4, "{name} (fp {use_fp}): relative difference {d}");
            }
        }
    }

    #[test]
    fn fused_taped_gradients_equal_plain_autograd_through_both_networks() {
        // The policy's and value's LSTMs stacked into one, with the recurrent gradients from the
        // tape, against autograd through two separate, untaped unrolls.
        for use_fp in [false, true] {
            let mut m = model(use_fp);
            let seq: Vec<StepInputs> = (0..5).map(|t| m.inputs(&varied_observation(&grid_spec(2, 3), t))).collect();
            let xs: Vec<&StepInputs> = seq.iter().collect();
            let (sp, sv) = (state(&m, 1), state(&m, 2));
            let loss = |logits: &Tensor, values: &Tensor| {
                (logits.log_softmax(2, Kind::Float).select(2, 1) * 0.7 + values.square()).sum(Kind::Float)
            };
            let (logits, values, _, _) = m.unroll(&xs, &sp, &sv);
            loss(&logits, &values).backward();
            let plain: Vec<Tensor> = m.params.tensors.iter().map(|t| t.grad().copy()).collect();
            m.params.zero_grad();
            let (logits2, values2, tape) = m.unroll_taped(&xs, &sp, &sv);
            assert!(max_diff(&logits.detach(), &logits2.detach()) < 1e-5);
            let taped = m.gradients(&loss(&logits2, &values2), &tape);
            for ((name, a), b) in m.params.names.iter().zip(&plain).zip(&taped) {
                assert_eq!(a.size(), b.size(), "{name}");
                let scale = a.abs().max().double_value(&[]).max(1e-3);
                let d = max_diff(a, b) / scale;
                assert!(d < 1e-4, "{name} (fp {use_fp}): relative difference {d}");
            }
        }
    }

    #[test]
    fn deciding_by_hand_equals_the_tensor_operations() {
        // Agents of unequal sizes (2 lanes and 2 actions beside 1 lane and 3 actions, so inputs,
        // fingerprints and logits are padded), with and without fingerprints, two environments,
        // three decisions in a row from random states: the hand-written pass and the tensor one
        // must give the same probabilities, values and states up to float rounding.
        use plugin_api::testing::{agent, set_lane, spec};
        let mut a0 = agent("a", &["Gr", "rG"], &[(0, 0), (1, 0)]);
        let mut a1 = agent("b", &["G", "G", "G"], &[(0, 0)]);
        a0.neighbours = vec![1].into();
        a1.neighbours = vec![0].into();
        let spec = spec(vec![a0, a1], &[plugin_api::features::WAVE, plugin_api::features::WAIT]);
        for use_fp in [false, true] {
            let sizes = NetSizes { fc_wave: 8, fc_fp: if use_fp { 4 } else { 0 }, fc_wait: 4, lstm: 6 };
            let m = ActorCritic::new(&spec, sizes, 0.9, use_fp, 11, Device::Cpu).unwrap();
            let mut states: Vec<(LstmState, LstmState)> = (0..2).map(|e| (state(&m, e), state(&m, 5 + e))).collect();
            for step in 0..3u64 {
                let xs: Vec<StepInputs> = (0..2u64)
                    .map(|e| {
                        let mut obs = plugin_api::testing::observation(&spec);
                        for (a, l, f) in [(0, 0, 0), (0, 1, 0), (1, 0, 0), (0, 0, 1), (1, 0, 1)] {
                            set_lane(&mut obs, a, l, f, 0.3 * (step + 2 * e + l as u64) as f32 - 0.4 * f as f32);
                        }
                        let mut x = m.inputs(&obs);
                        if use_fp {
                            x.fp = m.layout.fingerprint_input(&[vec![0.6, 0.4], vec![0.1, 0.2 + 0.1 * e as f32, 0.7]]);
                        }
                        x
                    })
                    .collect();
                let refs: Vec<&StepInputs> = xs.iter().collect();
                let st: Vec<(&LstmState, &LstmState)> = states.iter().map(|(p, v)| (p, v)).collect();
                let by_hand = m.decide_by_hand(&refs, &st).expect("CPU weights are read by hand");
                let by_tensors = m.decide_by_tensors(&refs, &st);
                for (e, ((h, hp, hv), (t, tp, tv))) in by_hand.iter().zip(&by_tensors).enumerate() {
                    let what = format!("fp {use_fp}, step {step}, env {e}");
                    assert_eq!(h.probs.iter().map(Vec::len).collect::<Vec<_>>(), [2, 3], "{what}");
                    for (p, q) in h.probs.iter().flatten().zip(t.probs.iter().flatten()) {
                        assert!((p - q).abs() < 1e-6, "{what}: probability {p} vs {q}");
                    }
                    for (p, q) in h.values.iter().zip(&t.values) {
                        assert!((p - q).abs() < 1e-5, "{what}: value {p} vs {q}");
                    }
                    assert_eq!(h.values.len(), 2);
                    for (x, y) in [(&hp.h, &tp.h), (&hp.c, &tp.c), (&hv.h, &tv.h), (&hv.c, &tv.c)] {
                        assert_eq!(x.size(), y.size(), "{what}");
                        assert!(max_diff(x, y) < 1e-5, "{what}: state differs by {}", max_diff(x, y));
                    }
                    // A state that moved: the comparison is not between two unchanged inputs.
                    assert!(max_diff(&hp.c, &states[e].0.c) > 1e-3, "{what}");
                }
                states = by_hand.into_iter().map(|(_, p, v)| (p, v)).collect();
            }
        }
    }

    #[test]
    fn one_batched_decision_equals_each_environment_acting_alone() {
        let mut m = model(true);
        let obs: Vec<_> = (0..3u64).map(|e| varied_observation(&grid_spec(2, 3), e)).collect();
        // The same recurrent states twice: one set acts environment by environment, one batched.
        let runtimes = |m: &ActorCritic| -> Vec<Runtime> {
            (0..3)
                .map(|e| Runtime {
                    state_pi: state(m, e),
                    state_v: state(m, 9 + e),
                    policies: m.layout.uniform_policies(),
                })
                .collect()
        };
        let mut alone = runtimes(&m);
        let mut together = runtimes(&m);
        for step in 0..2 {
            let mut expected = Vec::new();
            let mut xs = Vec::new();
            for (rt, o) in alone.iter_mut().zip(&obs) {
                m.swap_runtime(rt);
                let x = m.inputs(o);
                expected.push(m.act(&x));
                xs.push(x);
                m.swap_runtime(rt);
            }
            let xs_together: Vec<StepInputs> = together
                .iter_mut()
                .zip(&obs)
                .map(|(rt, o)| {
                    m.swap_runtime(rt);
                    let x = m.inputs(o);
                    m.swap_runtime(rt);
                    x
                })
                .collect();
            for (a, b) in xs_together.iter().zip(&xs) {
                assert_eq!(a.fp.len(), b.fp.len());
                for (p, q) in a.fp.iter().zip(&b.fp) {
                    assert!((p - q).abs() < 1e-6, "fingerprints follow each environment's policies: {p} vs {q}");
                }
            }
            let mut refs: Vec<&mut Runtime> = together.iter_mut().collect();
            let got = m.act_batch(&xs_together, &mut refs);
            for e in 0..3 {
                for (p, q) in got[e].probs.iter().flatten().zip(expected[e].probs.iter().flatten()) {
                    assert!((p - q).abs() < 1e-6, "step {step} env {e}: {p} vs {q}");
                }
                for (p, q) in got[e].values.iter().zip(&expected[e].values) {
                    assert!((p - q).abs() < 1e-5, "step {step} env {e}: value {p} vs {q}");
                }
                assert!(max_diff(&together[e].state_pi.h, &alone[e].state_pi.h) < 1e-6);
                assert!(max_diff(&together[e].state_v.c, &alone[e].state_v.c) < 1e-6);
                assert_eq!(together[e].policies.len(), alone[e].policies.len());
            }
        }
    }
}
