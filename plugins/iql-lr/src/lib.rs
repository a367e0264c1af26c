//! IQL-LR: independent Q-learning with a linear Q-function per intersection (Chu et al. 2019's
//! IQL-LR; algorithms.md §2.5). See README.md for the configuration.
//!
//! ```text
//! Q_i(s)    = s W_i + b_i                 s = [own and neighbours' waves, own waits]
//! target    = r + γ (1 − done) max_a' Q_i(s', a')      (same network, no gradient)
//! loss_i    = mean over a minibatch of (Q_i(s, a) − target)²
//! ```
//! Each agent has a replay buffer of the last `buffer_size` transitions. Every `update_every`
//! decisions, once the buffer holds a minibatch, `updates_per_call` TF1-Adam steps run, each on
//! `batch_size` transitions drawn without replacement per agent. Exploration is ε-greedy with ε
//! falling linearly from `epsilon_init` to `epsilon_min` over `epsilon_ratio` of all training,
//! as the authors' `Scheduler(1.0, 0.01, total_step · 0.5)`: the host tells each training phase
//! its decisions (`start_training`), and the horizon is the ratio times the decisions taken
//! before the phase plus the phase's own, so Phase III's ε restarts where the longer horizon puts
//! it (algorithms.md B8). `epsilon_decay_steps` fixes the horizon instead. Evaluation is greedy.
//! The replay buffer and ε's clock are part of the checkpoint, so a resumed run continues exactly.
use plugin_api::{
    config, parse_config, ActMode, Controller, ControllerPlugin, EnvSpec, Manifest, Observation, PluginError,
    PluginKind, Stat, TrainingPlan, UpdateReport,
};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rl_common::agent::RewardMode;
use rl_common::checkpoint;
use rl_common::checks::{check_common, CommonSettings};
use rl_common::device::{self, DeviceChoice};
use rl_common::inputs::InputLayout;
use rl_common::nn::{action_mask, agent_weights, init_rng, Params};
use rl_common::optim::{clip_grad_norm_per_agent, AdamTf1};
use rl_common::returns::scale_reward;
use rl_common::sampling::argmax;
use serde::Deserialize;
use tch::{Device, Kind, Tensor};

pub const CONFIG_SCHEMA: &str = include_str!("../config.toml");

/// The largest replay buffer (transitions; each holds every agent's two states).
pub const MAX_BUFFER: usize = 1_000_000;

/// The authors' `total_step` (algorithms.md §2.6): the training length ε's ratio applies to when
/// no host says how long training is (hosts before ABI 0.2.2, or a controller used outside a
/// phase).
pub const DEFAULT_TRAINING_DECISIONS: u64 = 1_000_000;

/// The authors' `epsilon_ratio`.
pub const DEFAULT_EPSILON_RATIO: f64 = 0.5;

/// Environments one instance drives at once (`--envs`).
pub const MAX_ENVS: u32 = 64;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub gamma: f32,
    pub lr: f64,
    pub adam_epsilon: f64,
    pub max_grad_norm: f64,
    pub buffer_size: usize,
    pub batch_size: usize,
    pub update_every: usize,
    pub updates_per_call: usize,
    pub epsilon_init: f64,
    pub epsilon_min: f64,
    /// A fixed horizon in decisions instead of `epsilon_ratio` of the training.
    pub epsilon_decay_steps: Option<u64>,
    /// The fraction of training (decisions) over which ε falls; `None` = the authors' 0.5.
    pub epsilon_ratio: Option<f64>,
    pub reward: RewardMode,
    pub reward_norm: f32,
    pub reward_clip: f32,
    pub device: DeviceChoice,
    pub threads: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            gamma: 0.99,
            lr: 1e-4,
            adam_epsilon: 1e-8,
            max_grad_norm: 40.0,
            buffer_size: 1000,
            batch_size: 20,
            update_every: 20,
            updates_per_call: 10,
            epsilon_init: 1.0,
            epsilon_min: 0.01,
            epsilon_decay_steps: None,
            epsilon_ratio: None,
            reward: RewardMode::Local,
            reward_norm: 3000.0,
            reward_clip: 2.0,
            device: DeviceChoice::Cpu,
            threads: 1,
        }
    }
}

impl Config {
    fn check(&self) -> Result<(), PluginError> {
        check_common(&CommonSettings {
            gamma: self.gamma,
            lr: self.lr,
            max_grad_norm: self.max_grad_norm,
            reward_norm: self.reward_norm,
            reward_clip: self.reward_clip,
            threads: self.threads,
            layers: &[("update_every", self.update_every), ("updates_per_call", self.updates_per_call)],
        })?;
        rl_common::checks::check_positive("adam_epsilon", self.adam_epsilon)?;
        config::check(self.batch_size >= 1 && self.buffer_size >= self.batch_size, || {
            format!("need 1 <= batch_size ({}) <= buffer_size ({})", self.batch_size, self.buffer_size)
        })?;
        config::check(self.buffer_size <= MAX_BUFFER, || {
            format!("buffer_size = {} must be at most {MAX_BUFFER}", self.buffer_size)
        })?;
        config::check((0.0..=1.0).contains(&self.epsilon_init) && (0.0..=1.0).contains(&self.epsilon_min), || {
            "epsilons must be in [0, 1]".into()
        })?;
        config::check(self.epsilon_decay_steps.is_none_or(|n| n >= 1), || {
            "epsilon_decay_steps must be at least 1".into()
        })?;
        config::check(self.epsilon_ratio.is_none_or(|r| r > 0.0 && r <= 1.0), || {
            format!("epsilon_ratio = {} must be in (0, 1]", self.epsilon_ratio.unwrap_or_default())
        })?;
        config::check(self.epsilon_decay_steps.is_none() || self.epsilon_ratio.is_none(), || {
            "set epsilon_decay_steps (a fixed horizon) or epsilon_ratio (a fraction of the training), not both".into()
        })
    }

    fn ratio(&self) -> f64 {
        self.epsilon_ratio.unwrap_or(DEFAULT_EPSILON_RATIO)
    }

    /// ε's horizon in decisions when training takes `total` decisions in all (those before this
    /// phase and the phase's own).
    pub fn epsilon_horizon(&self, total: u64) -> f64 {
        match self.epsilon_decay_steps {
            Some(n) => n as f64,
            None => (self.ratio() * total as f64).max(1.0),
        }
    }

    /// ε after `steps` training decisions of a schedule over `horizon` decisions.
    pub fn epsilon(&self, steps: u64, horizon: f64) -> f64 {
        let frac = (steps as f64 / horizon).min(1.0);
        self.epsilon_init + (self.epsilon_min - self.epsilon_init) * frac
    }
}

/// The last `cap` transitions of every agent, stored flat: states `[cap][A][D]`.
struct Replay {
    cap: usize,
    agents: usize,
    dim: usize,
    len: usize,
    next: usize,
    s: Vec<f32>,
    a: Vec<i64>,
    r: Vec<f32>,
    s2: Vec<f32>,
    done: Vec<f32>,
}

impl Replay {
    fn new(cap: usize, agents: usize, dim: usize) -> Self {
        Replay {
            cap,
            agents,
            dim,
            len: 0,
            next: 0,
            s: vec![0.0; cap * agents * dim],
            a: vec![0; cap * agents],
            r: vec![0.0; cap * agents],
            s2: vec![0.0; cap * agents * dim],
            done: vec![0.0; cap],
        }
    }

    fn push(&mut self, s: &[f32], a: &[u32], r: &[f32], s2: &[f32], done: bool) {
        let (i, ad) = (self.next, self.agents * self.dim);
        self.s[i * ad..(i + 1) * ad].copy_from_slice(s);
        self.s2[i * ad..(i + 1) * ad].copy_from_slice(s2);
        for k in 0..self.agents {
            self.a[i * self.agents + k] = i64::from(a[k]);
            self.r[i * self.agents + k] = r[k];
        }
        self.done[i] = if done { 1.0 } else { 0.0 };
        self.next = (self.next + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
    }

    /// A minibatch with indices drawn per agent: (s, a, r, s', done), each `[A, B, ·]`.
    fn minibatch(&self, batch: usize, rng: &mut ChaCha8Rng, device: Device) -> [Tensor; 5] {
        let (n, d) = (self.agents, self.dim);
        let (mut s, mut a, mut r, mut s2, mut done) = (
            Vec::with_capacity(n * batch * d),
            Vec::with_capacity(n * batch),
            Vec::with_capacity(n * batch),
            Vec::with_capacity(n * batch * d),
            Vec::with_capacity(n * batch),
        );
        for k in 0..n {
            for i in sample(rng, self.len, batch).into_iter() {
                let row = (i * n + k) * d;
                s.extend_from_slice(&self.s[row..row + d]);
                s2.extend_from_slice(&self.s2[row..row + d]);
                a.push(self.a[i * n + k]);
                r.push(self.r[i * n + k]);
                done.push(self.done[i]);
            }
        }
        let (n, b, d) = (n as i64, batch as i64, d as i64);
        [
            Tensor::from_slice(&s).reshape([n, b, d]).to_device(device),
            Tensor::from_slice(&a).reshape([n, b]).to_device(device),
            Tensor::from_slice(&r).reshape([n, b]).to_device(device),
            Tensor::from_slice(&s2).reshape([n, b, d]).to_device(device),
            Tensor::from_slice(&done).reshape([n, b]).to_device(device),
        ]
    }
}

pub struct IqlLr {
    cfg: Config,
    layout: InputLayout,
    device: Device,
    params: Params,
    w: Tensor,
    b: Tensor,
    mask: Tensor,
    opt: AdamTf1,
    replay: Replay,
    /// Environment 0's stream: its exploration and the replay minibatches.
    rng: ChaCha8Rng,
    /// Training decisions taken, over all environments (ε's clock).
    steps: u64,
    /// Decisions over which ε falls (`Config::epsilon_horizon`), set by `start_training`.
    eps_horizon: f64,
    since_update: usize,
    /// Per environment: the state and actions of the decision awaiting its reward.
    pending: Vec<Option<(Vec<f32>, Vec<u32>)>>,
    /// The exploration streams of environments 1.. (`--envs`).
    other_rngs: Vec<ChaCha8Rng>,
    frozen: bool,
    losses: Vec<f64>,
    shape: serde_json::Value,
}

impl IqlLr {
    /// Every agent's state vector, `[A × D]`: waves then waits, each padded to the widest agent.
    fn state(&self, obs: &Observation) -> Vec<f32> {
        let (wave, wait) = (self.layout.wave_input(obs), self.layout.wait_input(obs));
        let (w, t) = (self.layout.max_wave, self.layout.max_wait);
        let mut out = Vec::with_capacity(self.layout.n_agents * (w + t));
        for a in 0..self.layout.n_agents {
            out.extend_from_slice(&wave[a * w..(a + 1) * w]);
            if t > 0 {
                out.extend_from_slice(&wait[a * t..(a + 1) * t]);
            }
        }
        out
    }

    fn dim(&self) -> usize {
        self.layout.max_wave + self.layout.max_wait
    }

    /// Q-values `[A, B, K]` of states `[A, B, D]`, invalid actions masked to −1e9.
    fn q(&self, s: &Tensor) -> Tensor {
        s.matmul(&self.w) + self.b.unsqueeze(1) + &self.mask
    }

    fn sgd_step(&mut self) {
        let [s, a, r, s2, done] = self.replay.minibatch(self.cfg.batch_size, &mut self.rng, self.device);
        let target = tch::no_grad(|| {
            let best = self.q(&s2).amax(2, false);
            &r + (1.0 - &done) * best * f64::from(self.cfg.gamma)
        });
        let q_a = self.q(&s).gather(2, &a.unsqueeze(2), false).squeeze_dim(2);
        let per_agent = (&q_a - &target).square().mean_dim(1, false, Kind::Float);
        let loss = per_agent.sum(Kind::Float);
        self.params.zero_grad();
        loss.backward();
        let mut grads: Vec<Tensor> = self.params.tensors.iter().map(|t| t.grad().copy()).collect();
        let _ = clip_grad_norm_per_agent(&mut grads, self.cfg.max_grad_norm);
        self.opt.step(&self.params.tensors, &grads);
        self.losses.push(per_agent.mean(Kind::Float).double_value(&[]));
    }
}

/// With N environments every environment's decisions are transitions of their own: ε's clock and
/// the update schedule (`update_every`) count them all, environment by environment.
impl IqlLr {
    fn act_env(&mut self, env: usize, obs: &Observation, mode: ActMode) -> Result<Vec<u32>, PluginError> {
        if obs.n_agents() != self.layout.n_agents {
            return Err(PluginError::incompatible(format!(
                "observation has {} agents, the controller {}",
                obs.n_agents(),
                self.layout.n_agents
            )));
        }
        let s = self.state(obs);
        let (n, d) = (self.layout.n_agents, self.dim());
        let q =
            tch::no_grad(|| self.q(&Tensor::from_slice(&s).reshape([n as i64, 1, d as i64]).to_device(self.device)));
        let q: Vec<f32> = Vec::try_from(q.to_device(Device::Cpu).flatten(0, -1)).unwrap_or_default();
        let k = self.layout.max_actions;
        let training = mode == ActMode::Train && !self.frozen;
        let eps = if training { self.epsilon() } else { 0.0 };
        let rng = if env == 0 { &mut self.rng } else { &mut self.other_rngs[env - 1] };
        let actions: Vec<u32> = (0..n)
            .map(|a| {
                let na = self.layout.n_actions[a];
                if training && rng.random::<f64>() < eps {
                    rng.random_range(0..na) as u32
                } else {
                    argmax(&q[a * k..a * k + na])
                }
            })
            .collect();
        if training {
            self.steps += 1;
            self.pending[env] = Some((s, actions.clone()));
        } else {
            self.pending[env] = None;
        }
        Ok(actions)
    }

    fn observe_env(&mut self, env: usize, rewards: &[f32], next: &Observation, done: bool) -> Result<(), PluginError> {
        let Some((s, a)) = self.pending[env].take() else { return Ok(()) };
        let shaped: Vec<f32> = match self.cfg.reward {
            RewardMode::Local => rewards.to_vec(),
            RewardMode::Global => vec![rewards.iter().sum(); rewards.len()],
        };
        let r: Vec<f32> = shaped.iter().map(|x| scale_reward(*x, self.cfg.reward_norm, self.cfg.reward_clip)).collect();
        let s2 = self.state(next);
        self.replay.push(&s, &a, &r, &s2, done);
        self.since_update += 1;
        if self.since_update >= self.cfg.update_every {
            self.since_update = 0;
            if self.replay.len >= self.cfg.batch_size {
                for _ in 0..self.cfg.updates_per_call {
                    self.sgd_step();
                }
            }
        }
        Ok(())
    }

    fn envs(&self) -> usize {
        self.pending.len()
    }

    fn epsilon(&self) -> f64 {
        self.cfg.epsilon(self.steps, self.eps_horizon)
    }
}

impl Controller for IqlLr {
    fn start_episode(&mut self, seed: u64) -> Result<(), PluginError> {
        self.start_episodes(&[seed])
    }

    fn start_episodes(&mut self, seeds: &[u64]) -> Result<(), PluginError> {
        let Some((first, rest)) = seeds.split_first() else {
            return Err(PluginError::incompatible("no environment to start"));
        };
        self.rng = ChaCha8Rng::seed_from_u64(*first);
        self.other_rngs = rest.iter().map(|&s| ChaCha8Rng::seed_from_u64(s)).collect();
        self.pending = vec![None; seeds.len()];
        Ok(())
    }

    fn act(&mut self, obs: &Observation, mode: ActMode) -> Result<Vec<u32>, PluginError> {
        self.act_env(0, obs, mode)
    }

    fn act_batch(&mut self, obs: &[Observation], mode: ActMode) -> Result<Vec<Vec<u32>>, PluginError> {
        if obs.len() != self.envs() {
            return Err(PluginError::incompatible(format!(
                "{} observations for {} environments",
                obs.len(),
                self.envs()
            )));
        }
        (0..obs.len()).map(|i| self.act_env(i, &obs[i], mode)).collect()
    }

    fn observe(&mut self, rewards: &[f32], next: &Observation, done: bool) -> Result<(), PluginError> {
        self.observe_env(0, rewards, next, done)
    }

    fn observe_batch(&mut self, rewards: &[&[f32]], next: &[Observation], done: bool) -> Result<(), PluginError> {
        if next.len() != self.envs() || rewards.len() != next.len() {
            return Err(PluginError::incompatible(format!(
                "{} observations for {} environments",
                next.len(),
                self.envs()
            )));
        }
        (0..next.len()).try_for_each(|i| self.observe_env(i, rewards[i], &next[i], done))
    }

    fn end_window(&mut self) -> Result<UpdateReport, PluginError> {
        // Updates run on IQL-LR's own schedule in `observe`; report what happened in the window.
        let losses = std::mem::take(&mut self.losses);
        if losses.is_empty() {
            return Ok(UpdateReport::default());
        }
        Ok(UpdateReport {
            updated: true,
            stats: vec![
                Stat { name: "loss/td".into(), value: losses.iter().sum::<f64>() / losses.len() as f64 },
                Stat { name: "train/epsilon".into(), value: self.epsilon() },
                Stat { name: "train/sgd_steps".into(), value: losses.len() as f64 },
            ]
            .into(),
        })
    }

    fn save(&self) -> Result<Vec<u8>, PluginError> {
        let r = &self.replay;
        let meta = serde_json::json!({
            "plugin": "iql-lr", "version": 1, "shape": self.shape, "steps": self.steps,
            "since_update": self.since_update, "replay_len": r.len, "replay_next": r.next,
        });
        let mut t = self.params.named();
        t.extend(self.opt.state("adam"));
        t.push(("replay.s".into(), Tensor::from_slice(&r.s)));
        t.push(("replay.a".into(), Tensor::from_slice(&r.a)));
        t.push(("replay.r".into(), Tensor::from_slice(&r.r)));
        t.push(("replay.s2".into(), Tensor::from_slice(&r.s2)));
        t.push(("replay.done".into(), Tensor::from_slice(&r.done)));
        checkpoint::to_bytes(&meta, &t)
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        let (meta, named) = checkpoint::from_bytes(bytes)?;
        checkpoint::expect_meta(&meta, "plugin", &serde_json::json!("iql-lr"))?;
        checkpoint::expect_meta(&meta, "shape", &self.shape)?;
        self.params.load(&named).map_err(PluginError::checkpoint)?;
        self.opt.load_state("adam", &named).map_err(PluginError::checkpoint)?;
        let get_f = |k: &str| -> Result<Vec<f32>, PluginError> {
            Vec::<f32>::try_from(checkpoint::tensor(&named, k)?).map_err(|e| PluginError::checkpoint(e.to_string()))
        };
        let num = |k: &str| {
            meta.get(k).and_then(|v| v.as_u64()).ok_or_else(|| PluginError::checkpoint(format!("checkpoint lacks {k}")))
        };
        let r = &mut self.replay;
        let (s, s2, rr, done) = (get_f("replay.s")?, get_f("replay.s2")?, get_f("replay.r")?, get_f("replay.done")?);
        let a = Vec::<i64>::try_from(checkpoint::tensor(&named, "replay.a")?)
            .map_err(|e| PluginError::checkpoint(e.to_string()))?;
        if s.len() != r.s.len() || a.len() != r.a.len() || done.len() != r.done.len() {
            return Err(PluginError::checkpoint("replay buffer of another size (buffer_size differs)"));
        }
        (r.s, r.s2, r.r, r.a, r.done) = (s, s2, rr, a, done);
        r.len = num("replay_len")? as usize;
        r.next = num("replay_next")? as usize;
        self.steps = num("steps")?;
        self.since_update = num("since_update")? as usize;
        Ok(())
    }

    fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
        self.pending.iter_mut().for_each(|p| *p = None);
    }

    /// Called after `load` on a resume: `steps + remaining` is the same at every resume of a
    /// phase, so the horizon is too.
    fn start_training(&mut self, plan: &TrainingPlan) -> Result<(), PluginError> {
        self.eps_horizon = self.cfg.epsilon_horizon(self.steps.saturating_add(plan.remaining_decisions));
        Ok(())
    }
}

impl ControllerPlugin for IqlLr {
    fn manifest() -> Manifest {
        Manifest {
            name: "iql-lr".into(),
            kind: PluginKind::Controller,
            version: env!("CARGO_PKG_VERSION").into(),
            description: "independent Q-learning with a linear Q-function per agent, replay and epsilon-greedy".into(),
            learns: true,
            needs: vec!["lane feature: wave".into(), "lane feature: wait (optional)".into()],
            config_schema: CONFIG_SCHEMA.into(),
            max_envs: MAX_ENVS,
        }
    }

    fn create(spec: &EnvSpec, text: &str, seed: u64) -> Result<Self, PluginError> {
        let cfg: Config = parse_config(text)?;
        cfg.check()?;
        let device = device::select(cfg.device, cfg.threads, "iql-lr");
        let layout = InputLayout::new(spec, 1.0)?;
        let d = layout.max_wave + layout.max_wait;
        let mut rng = init_rng(seed);
        let mut params = Params::default();
        // Waves and waits are laid out [wave (max_wave) | wait (max_wait)]; an agent's real rows are
        // its wave rows and its wait rows, so build the weights in two blocks.
        let wave = agent_weights(&layout.wave_dims, layout.max_wave, layout.max_actions, &mut rng, device);
        let w0 = if layout.max_wait > 0 {
            let wait = agent_weights(&layout.wait_dims, layout.max_wait, layout.max_actions, &mut rng, device);
            Tensor::cat(&[wave, wait], 1)
        } else {
            wave
        };
        let w = params.add("q.w", w0);
        let b = params
            .add("q.b", Tensor::zeros([layout.n_agents as i64, layout.max_actions as i64], (Kind::Float, device)));
        let mask = action_mask(&layout.n_actions, layout.max_actions, device);
        let opt = AdamTf1::new(&params.tensors, cfg.lr, cfg.adam_epsilon);
        let replay = Replay::new(cfg.buffer_size, layout.n_agents, d);
        let eps_horizon = cfg.epsilon_horizon(DEFAULT_TRAINING_DECISIONS);
        let shape = serde_json::json!({
            "agents": layout.n_agents, "actions": layout.n_actions, "wave": layout.wave_dims, "wait": layout.wait_dims,
            "network": spec.network.as_str(), "buffer_size": cfg.buffer_size,
        });
        Ok(IqlLr {
            cfg,
            layout,
            device,
            params,
            w,
            b,
            mask,
            opt,
            replay,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x1011),
            steps: 0,
            eps_horizon,
            since_update: 0,
            pending: vec![None],
            other_rngs: Vec::new(),
            frozen: false,
            losses: Vec::new(),
            shape,
        })
    }
}

plugin_api::export_controller!(IqlLr);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::{features, testing};

    fn one_agent() -> (EnvSpec, Observation) {
        let a = testing::agent("j", &["Gr", "rG"], &[(0, 0), (1, 0)]);
        let spec = testing::spec(vec![a], &[features::WAVE, features::WAIT]);
        let obs = testing::observation(&spec);
        (spec, obs)
    }

    #[test]
    fn epsilon_falls_linearly_then_holds() {
        // Without a plan: half of the authors' 10^6 decisions.
        let c = Config::default();
        let h = c.epsilon_horizon(DEFAULT_TRAINING_DECISIONS);
        assert_eq!(h, 500_000.0);
        assert_eq!(c.epsilon(0, h), 1.0);
        assert!((c.epsilon(250_000, h) - 0.505).abs() < 1e-9);
        assert!((c.epsilon(500_000, h) - 0.01).abs() < 1e-12);
        assert!((c.epsilon(2_000_000, h) - 0.01).abs() < 1e-12);
    }

    fn plan(remaining: u64) -> TrainingPlan {
        TrainingPlan { remaining_decisions: remaining, phase_decisions: remaining, phase_episodes: remaining / 1320 }
    }

    #[test]
    fn epsilon_spans_half_of_the_training_the_host_announces() {
        let (spec, _) = one_agent();
        let mut c = IqlLr::create(&spec, "", 0).unwrap();
        // The quick Phase I: 60 episodes of 1320 decisions; ε reaches 0.01 at half of them.
        c.start_training(&plan(79_200)).unwrap();
        assert_eq!(c.eps_horizon, 39_600.0);
        c.steps = 19_800;
        assert!((c.epsilon() - 0.505).abs() < 1e-12, "{}", c.epsilon());
        // The paper's Phase III after its Phase I (758 episodes = 1 000 560 decisions, then 1000 of
        // 1320): the horizon is 0.5 * 2 320 560 = 1 160 280, so ε restarts at
        // 1 - 0.99 * 1 000 560 / 1 160 280 = 0.146 28 (algorithms.md B8) ...
        c.steps = 1_000_560;
        c.start_training(&plan(1_320_000)).unwrap();
        assert_eq!(c.eps_horizon, 1_160_280.0);
        assert!((c.epsilon() - 0.146_28).abs() < 1e-5, "{}", c.epsilon());
        // ... and a resume half-way through that phase keeps the horizon.
        c.steps = 1_000_560 + 660_000;
        c.start_training(&plan(660_000)).unwrap();
        assert_eq!(c.eps_horizon, 1_160_280.0);
        // A fixed horizon ignores the plan.
        let mut f = IqlLr::create(&spec, "epsilon_decay_steps = 1000", 0).unwrap();
        f.start_training(&plan(79_200)).unwrap();
        assert_eq!(f.eps_horizon, 1000.0);
        // The ratio is a setting.
        let mut r = IqlLr::create(&spec, "epsilon_ratio = 0.25", 0).unwrap();
        r.start_training(&plan(79_200)).unwrap();
        assert_eq!(r.eps_horizon, 19_800.0);
    }

    #[test]
    fn epsilon_settings_are_checked() {
        let (spec, _) = one_agent();
        for (text, needle) in [
            ("epsilon_ratio = 0.0", "epsilon_ratio"),
            ("epsilon_ratio = 1.5", "epsilon_ratio"),
            ("epsilon_decay_steps = 0", "epsilon_decay_steps"),
            ("epsilon_decay_steps = 100\nepsilon_ratio = 0.5", "not both"),
        ] {
            let err = IqlLr::create(&spec, text, 0).err().unwrap_or_else(|| panic!("{text} accepted"));
            assert!(err.to_string().contains(needle), "{text}: {err}");
        }
    }

    #[test]
    fn td_loss_and_target_by_hand() {
        // One agent, 4 inputs (2 lanes: wave, wait), 2 actions; W = 0, b = (1, 3): Q(s) = (1, 3) for
        // every s. Transition r = 0.5, not done: target = 0.5 + 0.9 * max(1, 3) = 3.2; taking
        // action 0, Q = 1, so the loss is (1 - 3.2)^2 = 4.84.
        let (spec, obs) = one_agent();
        let mut c =
            IqlLr::create(&spec, "gamma = 0.9\nbatch_size = 1\nbuffer_size = 1\nupdate_every = 1000", 0).unwrap();
        tch::no_grad(|| {
            let _ = c.w.shallow_clone().zero_();
            c.b.shallow_clone().copy_(&Tensor::from_slice(&[1.0f32, 3.0]).reshape([1, 2]));
        });
        let s = c.state(&obs);
        c.replay.push(&s, &[0], &[0.5], &s, false);
        c.sgd_step();
        assert!((c.losses[0] - 4.84).abs() < 1e-5, "{}", c.losses[0]);
        // With done, the target is the reward alone: (1 - 0.5)^2 = 0.25.
        c.replay.push(&s, &[0], &[0.5], &s, true);
        tch::no_grad(|| {
            let _ = c.w.shallow_clone().zero_();
            c.b.shallow_clone().copy_(&Tensor::from_slice(&[1.0f32, 3.0]).reshape([1, 2]));
        });
        c.sgd_step();
        assert!((c.losses[1] - 0.25).abs() < 1e-5, "{}", c.losses[1]);
    }
}
