//! The model IA2C, MA2C and PPO share: per agent a policy network and a separate value network,
//! each `LstmNet`, plus the rollout of one update period. The algorithms' losses and updates live
//! in their own plugin files.
use plugin_api::{EnvSpec, Observation, PluginError};
use tch::{Device, Kind, Tensor};

use crate::inputs::InputLayout;
use crate::nn::{action_mask, batch1, gradients, init_rng, LstmNet, LstmState, NetInput, NetSizes, Params, Tape};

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
    /// given states, with autograd (for updates).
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

    /// [`ActorCritic::unroll`] for learning: logits, values and the two LSTM tapes, whose
    /// recurrent-weight gradients [`ActorCritic::gradients`] forms in one product each.
    pub fn unroll_taped(&self, xs: &[&StepInputs], s_pi: &LstmState, s_v: &LstmState) -> (Tensor, Tensor, Tape, Tape) {
        let (wave, fp, wait) = self.tensors(xs);
        let x = NetInput { wave: &wave, fp: fp.as_ref(), wait: wait.as_ref() };
        let (logits, tape_pi) = self.pi.unroll_taped(&x, s_pi);
        let (values, tape_v) = self.v.unroll_taped(&x, s_v);
        (logits + &self.mask, values.squeeze_dim(2), tape_pi, tape_v)
    }

    /// Gradients of `loss` for every parameter, in `params` order.
    pub fn gradients(&self, loss: &Tensor, tape_pi: &Tape, tape_v: &Tape) -> Vec<Tensor> {
        gradients(&self.params, loss, &[("pi.lstm.wh", tape_pi), ("v.lstm.wh", tape_v)])
    }

    /// One decision: advances both LSTM states, records the policies (fingerprints).
    pub fn act(&mut self, x: &StepInputs) -> ActOutput {
        let (probs, values, s_pi, s_v) = tch::no_grad(|| {
            let (logits, values, s_pi, s_v) = self.unroll(&[x], &self.state_pi, &self.state_v);
            (logits.softmax(2, Kind::Float).squeeze_dim(1), values.squeeze_dim(1), s_pi, s_v)
        });
        self.state_pi = s_pi.detached();
        self.state_v = s_v.detached();
        let probs = self.rows(&probs);
        self.policies = probs.clone();
        ActOutput { probs, values: Vec::<f32>::try_from(values.to_device(Device::Cpu)).unwrap_or_default() }
    }

    /// V(s) from the current value state without advancing it (the bootstrap value).
    pub fn peek_value(&self, x: &StepInputs) -> Vec<f32> {
        tch::no_grad(|| {
            let (_, values, _, _) = self.unroll(&[x], &self.state_pi, &self.state_v);
            Vec::<f32>::try_from(values.squeeze_dim(1).to_device(Device::Cpu)).unwrap_or_default()
        })
    }

    /// Per-agent rows of a `[A, max_actions]` tensor, cut to each agent's action count.
    fn rows(&self, t: &Tensor) -> Vec<Vec<f32>> {
        let flat: Vec<f32> = Vec::try_from(t.to_device(Device::Cpu).flatten(0, -1)).unwrap_or_default();
        let m = self.layout.max_actions;
        (0..self.layout.n_agents).map(|a| flat[a * m..a * m + self.layout.n_actions[a]].to_vec()).collect()
    }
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
