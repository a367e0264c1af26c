//! The contextual-bandit worst-case estimator (CB-WCE, paper §IV-B and Algorithm 1), host side.
//!
//! At each window start the estimator sees s_τ, its backbone plugin gives K logits, the policy
//! ([`policy`]) samples the mixture w_τ; at the window end the reward r_τ (cumulative waiting
//! time of the window by default) completes the tuple (s_τ, z_τ, r_τ, s_τ+1), which goes into a
//! replay buffer. Once per episode a minibatch REINFORCE step maximises mean(r̂ · log μ(z|s)),
//! with r̂ = (r − b_τ) / σ_τ from running statistics (the paper writes plain r; the baseline and
//! scale only reduce the variance). The host computes the objective's gradient with respect to
//! the logits (handed to the backbone) and to log σ (its own parameter, Adam).
pub mod policy;

use anyhow::{bail, Context, Result};
use plugin_api::{features, BackboneSpec, EnvSpec, Observation};
use rand::seq::index::sample as sample_indices;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::env::WindowSummary;
use crate::plugin::{Backbone, PluginLibrary};
use policy::{PolicyKind, Sample};

/// What the estimator observes at a window start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObservationKind {
    /// Per intersection: average speed and density on its incoming lanes over the last window (paper).
    SpeedDensity,
    /// Per intersection: the controllers' normalised wave and wait per incoming lane at the
    /// window end, zero-padded to the largest intersection (the authors' code, algorithms.md D1).
    ControllerState,
}

/// The estimator's reward for a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardKind {
    /// Vehicle-seconds halted in the network or waiting to enter it (paper).
    WaitingTime,
    /// Vehicle-seconds halted in the network only, without the vehicles waiting to enter it:
    /// the paper's "vehicles present at time t" read literally. Where an origin gets more demand
    /// than SUMO can insert (Monaco's N_to_S), the insertion backlog grows whatever the signals
    /// do; this reward does not pay the estimator for it.
    Halted,
    /// Σ over the window's decisions and agents of −(local reward), / 100 (the authors' code, D4).
    Queue,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaselineKind {
    /// One running mean and std per window position τ (window 1 starts on an empty network,
    /// later ones inherit congestion, so their rewards differ in scale).
    PerWindow,
    /// One running mean and std over all windows.
    Global,
}

/// What the REINFORCE step multiplies a window's score by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AdvantageKind {
    /// (r − b_τ) / σ_τ from the running statistics of `baseline` (one environment's own windows).
    Running,
    /// Common random numbers: the N environments of a round (`--envs N`, N ≥ 2) run the same
    /// episode seeds, so their windows differ by the mixtures alone, and a window's advantage is
    /// its credit minus the mean of the other environments' at the same position (leave-one-out),
    /// over a running scale of those differences.
    Paired,
}

/// Which rewards a window's mixture is credited with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CreditKind {
    /// Its own window's reward (the paper's bandit).
    Window,
    /// Its window's and every later window's of the episode: the congestion a window's demand
    /// leaves behind is paid for in the windows after it.
    ReturnToGo,
}

/// How the logistic-normal's noise ε (z = μ + σ ε) is drawn over an episode's windows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseKind {
    /// A fresh ε for every window (the paper's bandit).
    Window,
    /// One ε for the whole episode, so every window shifts its mean the same way: each
    /// environment tries one direction for the episode, as a search's candidate holds one
    /// mixture (the mean still follows each window's state).
    Episode,
}

/// The host-side estimator settings (`--estimator-config FILE`, TOML). Defaults: the paper's
/// version where it says, documented choices where it is silent (docs/estimator.md).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    pub policy: PolicyKind,
    pub init_log_std: f64,
    pub min_log_std: f64,
    pub max_log_std: f64,
    pub log_std_lr: f64,
    pub observation: ObservationKind,
    pub reward: RewardKind,
    pub speed_norm: f64,
    pub density_norm: f64,
    pub batch_size: usize,
    pub buffer_capacity: usize,
    pub updates_per_episode: usize,
    pub baseline: BaselineKind,
    pub baseline_decay: f64,
    /// Weight of KL(uniform ‖ mean mixture) in the loss (0: the paper's plain REINFORCE).
    pub kl_to_uniform: f64,
    pub advantage: AdvantageKind,
    pub credit: CreditKind,
    /// A trust region per episode's update: its steps stop once the mean weights on the first
    /// step's states have moved more than this KL (mean over the states) from where the update
    /// started (0: no limit, the paper).
    pub max_update_kl: f64,
    pub noise: NoiseKind,
    /// Mirrored noise: in each pair of a round's environments (0 and 1, 2 and 3, …) the second
    /// runs −ε where the first runs ε. With paired rounds the two differ by the direction alone.
    pub antithetic: bool,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            policy: PolicyKind::LogisticNormal,
            init_log_std: -0.5,
            min_log_std: -3.0,
            max_log_std: 1.0,
            log_std_lr: 1e-3,
            observation: ObservationKind::SpeedDensity,
            reward: RewardKind::WaitingTime,
            speed_norm: 20.0,
            density_norm: 100.0,
            batch_size: 44,
            buffer_capacity: 440,
            updates_per_episode: 1,
            baseline: BaselineKind::PerWindow,
            baseline_decay: 0.95,
            kl_to_uniform: 0.0,
            advantage: AdvantageKind::Running,
            credit: CreditKind::Window,
            max_update_kl: 0.0,
            noise: NoiseKind::Window,
            antithetic: false,
        }
    }
}

/// The largest replay buffer (windows) and number of updates per episode a config may ask for.
pub const MAX_BUFFER: usize = 1_000_000;
pub const MAX_UPDATES: usize = 10_000;

/// The commented defaults, for `host run --help` readers and docs.
pub const CONFIG_SCHEMA: &str = include_str!("estimator.toml");

impl EstimatorConfig {
    pub fn parse(text: &str) -> Result<Self> {
        let c: EstimatorConfig = toml::from_str(text).map_err(|e| anyhow::anyhow!("{}", e.message()))?;
        c.check()?;
        Ok(c)
    }

    pub fn check(&self) -> Result<()> {
        for (name, x) in [
            ("init_log_std", self.init_log_std),
            ("min_log_std", self.min_log_std),
            ("max_log_std", self.max_log_std),
            ("speed_norm", self.speed_norm),
            ("density_norm", self.density_norm),
        ] {
            if !x.is_finite() {
                bail!("{name} = {x} must be a finite number");
            }
        }
        if self.buffer_capacity > MAX_BUFFER || self.updates_per_episode > MAX_UPDATES {
            bail!(
                "buffer_capacity ({}) must be at most {MAX_BUFFER} and updates_per_episode ({}) at most {MAX_UPDATES}",
                self.buffer_capacity,
                self.updates_per_episode
            );
        }
        let ordered = self.min_log_std < self.max_log_std;
        if !ordered {
            bail!("min_log_std ({}) must be below max_log_std ({})", self.min_log_std, self.max_log_std);
        }
        if !(self.min_log_std..=self.max_log_std).contains(&self.init_log_std) {
            bail!("init_log_std ({}) must lie in [min_log_std, max_log_std]", self.init_log_std);
        }
        if !(self.log_std_lr >= 0.0 && self.log_std_lr.is_finite()) {
            bail!("log_std_lr must be >= 0, got {}", self.log_std_lr);
        }
        if !(self.speed_norm > 0.0 && self.density_norm > 0.0) {
            bail!("speed_norm and density_norm must be positive");
        }
        if self.batch_size == 0 || self.buffer_capacity < self.batch_size {
            bail!(
                "batch_size ({}) must be at least 1 and at most buffer_capacity ({})",
                self.batch_size,
                self.buffer_capacity
            );
        }
        if self.updates_per_episode == 0 {
            bail!("updates_per_episode must be at least 1");
        }
        if !(self.kl_to_uniform >= 0.0 && self.kl_to_uniform.is_finite()) {
            bail!("kl_to_uniform must be a finite number >= 0, got {}", self.kl_to_uniform);
        }
        if !(0.0..1.0).contains(&self.baseline_decay) {
            bail!("baseline_decay must be in [0, 1), got {}", self.baseline_decay);
        }
        if !(self.max_update_kl >= 0.0 && self.max_update_kl.is_finite()) {
            bail!("max_update_kl must be a finite number >= 0, got {}", self.max_update_kl);
        }
        if self.credit == CreditKind::ReturnToGo && self.advantage != AdvantageKind::Paired {
            bail!("credit = \"return-to-go\" needs advantage = \"paired\" (the running baseline is kept per window reward)");
        }
        if self.draws_noise_ahead() && self.policy != PolicyKind::LogisticNormal {
            bail!(
                "noise = \"episode\" and antithetic = true shape the logistic-normal's noise; policy = \"dirichlet\" has none"
            );
        }
        if self.antithetic && self.advantage != AdvantageKind::Paired {
            bail!(
                "antithetic = true mirrors the noise between environments on common seeds and needs advantage = \"paired\""
            );
        }
        Ok(())
    }

    /// Refuses settings the run's `--envs` cannot serve (paired rounds need two environments,
    /// mirrored noise an even number).
    pub fn check_envs(&self, envs: u32) -> Result<()> {
        if self.advantage == AdvantageKind::Paired && envs < 2 {
            bail!(
                "advantage = \"paired\" compares the environments of a round on common seeds and needs --envs 2 or more (got {envs})"
            );
        }
        if self.antithetic && !envs.is_multiple_of(2) {
            bail!("antithetic = true mirrors the noise of environment pairs and needs an even --envs (got {envs})");
        }
        Ok(())
    }

    /// Whether the estimator's noise is drawn ahead of the round ([`round_noise`]) rather than
    /// window by window as it samples.
    pub fn draws_noise_ahead(&self) -> bool {
        self.noise != NoiseKind::Window || self.antithetic
    }

    /// Whether a round's environments run the same episode seeds.
    pub fn pairs_rounds(&self) -> bool {
        self.advantage == AdvantageKind::Paired
    }

    /// Creates the backbone from `lib` for `spec` with this config's input, naming the library
    /// when it cannot (not a backbone, a network it cannot serve, a bad backbone config).
    pub fn create_backbone(
        &self,
        lib: &PluginLibrary,
        spec: &EnvSpec,
        backbone_config: &str,
        seed: u64,
    ) -> Result<Backbone> {
        let input = self.backbone_input(spec)?;
        lib.backbone(spec, &input, backbone_config, seed)
            .with_context(|| format!("creating estimator backbone `{}` from {}", lib.name(), lib.path.display()))
    }

    /// The backbone's input for this network.
    pub fn backbone_input(&self, spec: &EnvSpec) -> Result<BackboneSpec> {
        let outputs = spec.n_groups;
        if outputs < 2 {
            bail!(
                "the estimator mixes training demand groups, and this scenario has {outputs}: it needs at least 2 \
                 (with --demand-dir, more CSV files or a groups.toml naming two training groups)"
            );
        }
        match self.observation {
            ObservationKind::SpeedDensity => Ok(BackboneSpec {
                features_per_node: 2,
                feature_names: vec!["speed".into(), "density".into()].into(),
                outputs,
            }),
            ObservationKind::ControllerState => {
                if spec.feature(features::WAVE).is_none() {
                    bail!("observation = \"controller-state\" needs the lane feature `wave`");
                }
                let lanes = spec.agents.iter().map(|a| a.in_lanes.len()).max().unwrap_or(0) as u32;
                Ok(BackboneSpec {
                    features_per_node: 2 * lanes,
                    feature_names: vec!["wave per lane".into(), "wait per lane".into()].into(),
                    outputs,
                })
            }
        }
    }

    /// s_τ from the last window's statistics and the current observation, node-major.
    pub fn state(&self, spec: &EnvSpec, summary: &WindowSummary, obs: &Observation) -> Vec<f32> {
        match self.observation {
            ObservationKind::SpeedDensity => summary
                .speed
                .iter()
                .zip(&summary.density)
                .flat_map(|(v, d)| {
                    [(f64::from(*v) / self.speed_norm) as f32, (f64::from(*d) / self.density_norm) as f32]
                })
                .collect(),
            ObservationKind::ControllerState => {
                let lanes = spec.agents.iter().map(|a| a.in_lanes.len()).max().unwrap_or(0);
                let (wave, wait) = (spec.feature(features::WAVE), spec.feature(features::WAIT));
                let mut out = vec![0.0f32; spec.agents.len() * 2 * lanes];
                for a in 0..spec.agents.len() {
                    let base = a * 2 * lanes;
                    for l in 0..obs.n_lanes(a).min(lanes) {
                        if let Some(f) = wave {
                            out[base + l] = obs.lane(a, l, f);
                        }
                        if let Some(f) = wait {
                            out[base + lanes + l] = obs.lane(a, l, f);
                        }
                    }
                }
                out
            }
        }
    }

    /// r_τ from a window's statistics.
    pub fn reward(&self, summary: &WindowSummary) -> f64 {
        match self.reward {
            RewardKind::WaitingTime => summary.waiting_vehicle_s,
            RewardKind::Halted => summary.halted_vehicle_s,
            RewardKind::Queue => summary.local_cost / 100.0,
        }
    }
}

/// A running mean and variance: the exact average for the first 1/(1 − decay) samples, then an
/// exponential moving average.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunningStat {
    pub n: u64,
    pub mean: f64,
    pub var: f64,
}

impl RunningStat {
    pub fn push(&mut self, x: f64, decay: f64) {
        self.n += 1;
        let a = (1.0 - decay).max(1.0 / self.n as f64);
        let d = x - self.mean;
        self.mean += a * d;
        self.var = (1.0 - a) * (self.var + a * d * d);
    }

    /// (x − mean) / std; 0 until two samples were seen.
    pub fn normalise(&self, x: f64) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let std = self.var.sqrt().max(1e-6 * self.mean.abs().max(1.0));
        (x - self.mean) / std
    }
}

/// One window's experience.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    pub state: Vec<f32>,
    pub sample: Sample,
    pub reward: f64,
    /// Window position τ (0-based) within its episode.
    pub window: usize,
    pub next_state: Vec<f32>,
    /// The advantage fixed when the tuple was recorded (paired rounds); `None`: the running
    /// baseline's, computed at each update.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub advantage: Option<f64>,
}

/// Adam on a plain vector (the host's own parameter, log σ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct VecAdam {
    m: Vec<f64>,
    v: Vec<f64>,
    t: u64,
}

impl VecAdam {
    fn new(n: usize) -> Self {
        VecAdam { m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }
    fn step(&mut self, x: &mut [f64], g: &[f64], lr: f64) {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        self.t += 1;
        let lr_t = lr * (1.0 - b2.powi(self.t as i32)).sqrt() / (1.0 - b1.powi(self.t as i32));
        for i in 0..x.len() {
            self.m[i] = b1 * self.m[i] + (1.0 - b1) * g[i];
            self.v[i] = b2 * self.v[i] + (1.0 - b2) * g[i] * g[i];
            x[i] -= lr_t * self.m[i] / (self.v[i].sqrt() + eps);
        }
    }
}

/// Everything of the estimator except the backbone's own parameters; saved beside them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimatorState {
    pub backbone: String,
    pub network: String,
    pub k: usize,
    pub config: EstimatorConfig,
    pub log_std: Vec<f64>,
    adam: VecAdam,
    pub baselines: Vec<RunningStat>,
    /// Paired rounds: per window position, the running statistics of the leave-one-out
    /// differences, whose root mean square scales the advantage.
    #[serde(default)]
    pub paired_scale: Vec<RunningStat>,
    pub buffer: Vec<Transition>,
    /// Where the next transition goes once the buffer is full (FIFO).
    pub next_slot: usize,
    pub updates: u64,
}

/// What one update did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EstimatorUpdate {
    pub steps: usize,
    pub batch: usize,
    /// mean(r̂ · log μ) over the last step's batch, before the step.
    pub objective: f64,
    pub mean_log_std: f64,
    pub grad_norm: f64,
    /// KL(mean weights before ‖ after) on the first step's states, when `max_update_kl` is set.
    pub kl: f64,
}

/// The CB-WCE: a backbone plugin plus the host's policy, buffer and baselines.
pub struct Estimator {
    pub backbone: Backbone,
    pub state: EstimatorState,
}

impl Estimator {
    pub fn new(backbone: Backbone, config: EstimatorConfig, spec: &EnvSpec) -> Estimator {
        let k = spec.n_groups as usize;
        let windows = match config.baseline {
            BaselineKind::PerWindow => k.max(1),
            BaselineKind::Global => 1,
        };
        let state = EstimatorState {
            backbone: backbone.name().to_string(),
            network: spec.network.to_string(),
            k,
            log_std: vec![config.init_log_std; k],
            adam: VecAdam::new(k),
            baselines: vec![RunningStat::default(); windows],
            paired_scale: Vec::new(),
            buffer: Vec::new(),
            next_slot: 0,
            updates: 0,
            config,
        };
        Estimator { backbone, state }
    }

    pub fn config(&self) -> &EstimatorConfig {
        &self.state.config
    }

    fn logits(&mut self, states: &[f32], batch: usize) -> Result<Vec<f64>> {
        let out = self.backbone.forward(states, batch).context("estimator backbone forward")?;
        if out.len() != batch * self.state.k {
            bail!(
                "estimator backbone `{}` returned {} logits for a batch of {batch}; the estimator needs {batch} x K = {} (K = {} demand groups)",
                self.backbone.name(),
                out.len(),
                batch * self.state.k,
                self.state.k
            );
        }
        if out.iter().any(|x| !x.is_finite()) {
            bail!("estimator backbone `{}` returned non-finite logits", self.backbone.name());
        }
        Ok(out.into_iter().map(f64::from).collect())
    }

    /// Samples w for state `s`; also returns the noise-free weights of the mean action.
    pub fn act(&mut self, s: &[f32], rng: &mut ChaCha8Rng) -> Result<(Sample, Vec<f64>)> {
        let logits = self.logits(s, 1)?;
        let kind = self.state.config.policy;
        Ok((policy::sample(kind, &logits, &self.state.log_std, rng), policy::mean_weights(kind, &logits)))
    }

    /// The sample for state `s` with noise ε drawn ahead ([`round_noise`]); also the mean's weights.
    pub fn act_with_noise(&mut self, s: &[f32], noise: &[f64]) -> Result<(Sample, Vec<f64>)> {
        let logits = self.logits(s, 1)?;
        let kind = self.state.config.policy;
        Ok((policy::shifted(&logits, &self.state.log_std, noise), policy::mean_weights(kind, &logits)))
    }

    /// The noise-free weights for a batch of states (reports).
    pub fn mean_weights(&mut self, states: &[f32], batch: usize) -> Result<Vec<Vec<f64>>> {
        let logits = self.logits(states, batch)?;
        let k = self.state.k;
        Ok(logits.chunks(k).map(|l| policy::mean_weights(self.state.config.policy, l)).collect())
    }

    fn baseline_slot(&self, window: usize) -> usize {
        window.min(self.state.baselines.len() - 1)
    }

    /// Stores one window's tuple and updates the running reward statistics.
    pub fn record(&mut self, t: Transition) {
        let slot = self.baseline_slot(t.window);
        let decay = self.state.config.baseline_decay;
        self.state.baselines[slot].push(t.reward, decay);
        let cap = self.state.config.buffer_capacity;
        if self.state.buffer.len() < cap {
            self.state.buffer.push(t);
        } else {
            let i = self.state.next_slot % cap;
            self.state.buffer[i] = t;
            self.state.next_slot = (i + 1) % cap;
        }
    }

    /// Whether the round's tuples go through [`Estimator::record_round`] (their advantages need
    /// the whole round) instead of [`Estimator::record`] as each window ends.
    pub fn records_by_round(&self) -> bool {
        self.state.config.pairs_rounds()
    }

    /// Stores a paired round's tuples, one list per environment in window order, each with its
    /// advantage: the credit minus the other environments' mean credit at the same position,
    /// over the root mean square of those differences so far (this round's included).
    pub fn record_round(&mut self, envs: Vec<Vec<Transition>>) {
        let credit = self.state.config.credit;
        let credits: Vec<Vec<f64>> =
            envs.iter().map(|ts| credited(credit, &ts.iter().map(|t| t.reward).collect::<Vec<_>>())).collect();
        let decay = self.state.config.baseline_decay;
        let advantages = paired_advantages(&credits, &mut self.state.paired_scale, decay);
        for (ts, adv) in envs.into_iter().zip(advantages) {
            for (mut t, a) in ts.into_iter().zip(adv) {
                t.advantage = Some(a);
                self.record(t);
            }
        }
    }

    /// The episode's update: `updates_per_episode` minibatch REINFORCE steps from the buffer.
    pub fn update(&mut self, rng: &mut ChaCha8Rng) -> Result<EstimatorUpdate> {
        let mut report = EstimatorUpdate::default();
        let n = self.state.buffer.len();
        if n == 0 {
            return Ok(report);
        }
        let batch = self.state.config.batch_size.min(n);
        let k = self.state.k;
        let limit = self.state.config.max_update_kl;
        // The trust region's reference: the first step's states and their mean weights then.
        let mut reference: Option<(Vec<f32>, Vec<Vec<f64>>)> = None;
        for _ in 0..self.state.config.updates_per_episode {
            let idx = sample_indices(rng, n, batch).into_vec();
            let mut states = Vec::with_capacity(batch * self.state.buffer[0].state.len());
            for &i in &idx {
                states.extend_from_slice(&self.state.buffer[i].state);
            }
            let logits = self.logits(&states, batch)?;
            let kind = self.state.config.policy;
            if limit > 0.0 && reference.is_none() {
                reference = Some((states.clone(), logits.chunks(k).map(|l| policy::mean_weights(kind, l)).collect()));
            }
            let mut grad_logits = vec![0.0f32; batch * k];
            let mut grad_ls = vec![0.0f64; k];
            let mut objective = 0.0;
            for (b, &i) in idx.iter().enumerate() {
                let t = &self.state.buffer[i];
                let adv = t
                    .advantage
                    .unwrap_or_else(|| self.state.baselines[self.baseline_slot(t.window)].normalise(t.reward));
                let l = &logits[b * k..(b + 1) * k];
                objective += adv * policy::log_prob(kind, l, &self.state.log_std, &t.sample.action) / batch as f64;
                let (g_mu, g_ls) = policy::grad_log_prob(kind, l, &self.state.log_std, &t.sample.action);
                // Loss = −J + β KL(u ‖ p̄): its gradient is (−r̂ ∇ log μ + β ∇KL) / B.
                let beta = self.state.config.kl_to_uniform;
                let g_kl = if beta > 0.0 { policy::kl_to_uniform_grad(kind, l).1 } else { vec![0.0; k] };
                for j in 0..k {
                    grad_logits[b * k + j] = ((-adv * g_mu[j] + beta * g_kl[j]) / batch as f64) as f32;
                    grad_ls[j] -= adv * g_ls[j] / batch as f64;
                }
            }
            let step =
                self.backbone.apply_gradient(&states, batch, &grad_logits).context("estimator backbone update")?;
            if kind == PolicyKind::LogisticNormal && self.state.config.log_std_lr > 0.0 {
                let lr = self.state.config.log_std_lr;
                self.state.adam.step(&mut self.state.log_std, &grad_ls, lr);
                let (lo, hi) = (self.state.config.min_log_std, self.state.config.max_log_std);
                self.state.log_std.iter_mut().for_each(|x| *x = x.clamp(lo, hi));
            }
            self.state.updates += 1;
            report.steps += 1;
            report.batch = batch;
            report.objective = objective;
            report.grad_norm = step.stats.iter().find(|s| s.name.as_str() == "grad_norm").map_or(f64::NAN, |s| s.value);
            if let Some((states, before)) = &reference {
                let after = self.mean_weights(states, before.len())?;
                report.kl = mean_kl(before, &after);
                if report.kl > limit {
                    break;
                }
            }
        }
        report.mean_log_std = self.state.log_std.iter().sum::<f64>() / k.max(1) as f64;
        Ok(report)
    }

    /// Writes `backbone.bin` and `estimator.json` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let bytes =
            self.backbone.save().with_context(|| format!("saving estimator backbone `{}`", self.backbone.name()))?;
        networks::write_atomic(&dir.join("backbone.bin"), &bytes)?;
        networks::write_atomic(&dir.join("estimator.json"), serde_json::to_string(&self.state)?.as_bytes())?;
        Ok(())
    }

    /// Loads a checkpoint written by [`Estimator::save`], after checking it fits.
    pub fn load(&mut self, dir: &Path) -> Result<()> {
        let p = dir.join("estimator.json");
        let state: EstimatorState =
            serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("parsing {}", p.display()))?;
        if state.backbone != self.backbone.name() {
            bail!(
                "estimator checkpoint {} is of backbone `{}`, not `{}`",
                dir.display(),
                state.backbone,
                self.backbone.name()
            );
        }
        if state.network != self.state.network || state.k != self.state.k {
            bail!(
                "estimator checkpoint {} was trained on {} with {} groups, not {} with {}",
                dir.display(),
                state.network,
                state.k,
                self.state.network,
                self.state.k
            );
        }
        if state.config.observation != self.state.config.observation || state.config.policy != self.state.config.policy
        {
            bail!(
                "estimator checkpoint {} uses another observation or policy than this estimator config",
                dir.display()
            );
        }
        let bytes = std::fs::read(dir.join("backbone.bin"))
            .with_context(|| format!("reading {}/backbone.bin", dir.display()))?;
        self.backbone
            .load(&bytes)
            .with_context(|| format!("loading {} into `{}`", dir.display(), self.backbone.name()))?;
        // The run's current settings win (a Phase III may use another batch size than Phase II).
        let config = self.state.config.clone();
        self.state = EstimatorState { config, ..state };
        Ok(())
    }
}

/// The mean over states of KL(p ‖ q) between two lists of weight vectors.
pub fn mean_kl(p: &[Vec<f64>], q: &[Vec<f64>]) -> f64 {
    let one = |p: &[f64], q: &[f64]| -> f64 {
        p.iter().zip(q).filter(|(a, _)| **a > 0.0).map(|(a, b)| a * (a / b.max(1e-300)).ln()).sum()
    };
    p.iter().zip(q).map(|(a, b)| one(a, b)).sum::<f64>() / p.len().max(1) as f64
}

/// The credit of each window of one episode, given its windows' rewards in order.
pub fn credited(credit: CreditKind, rewards: &[f64]) -> Vec<f64> {
    let mut g = rewards.to_vec();
    if credit == CreditKind::ReturnToGo {
        for i in (0..g.len().saturating_sub(1)).rev() {
            g[i] += g[i + 1];
        }
    }
    g
}

/// Leave-one-out advantages of a paired round: `credits[i][p]` is environment i's credit at
/// window position p. Each difference d = credit − mean of the other environments' credits at
/// p goes into `scales[p]` (grown as needed); the advantage is d over the root mean square of
/// the differences seen at p, this round's included (0 while that is 0, or alone at p).
pub fn paired_advantages(credits: &[Vec<f64>], scales: &mut Vec<RunningStat>, decay: f64) -> Vec<Vec<f64>> {
    let positions = credits.iter().map(Vec::len).max().unwrap_or(0);
    if scales.len() < positions {
        scales.resize(positions, RunningStat::default());
    }
    let mut diffs: Vec<Vec<f64>> = credits.iter().map(|c| vec![0.0; c.len()]).collect();
    for p in 0..positions {
        // The environments that reached position p (all, unless an episode ended early).
        let there: Vec<usize> = (0..credits.len()).filter(|&i| p < credits[i].len()).collect();
        if there.len() < 2 {
            continue;
        }
        let total: f64 = there.iter().map(|&i| credits[i][p]).sum();
        let others = (there.len() - 1) as f64;
        for &i in &there {
            let d = credits[i][p] - (total - credits[i][p]) / others;
            diffs[i][p] = d;
            scales[p].push(d, decay);
        }
    }
    for row in &mut diffs {
        for (p, d) in row.iter_mut().enumerate() {
            let rms = (scales[p].var + scales[p].mean * scales[p].mean).sqrt();
            *d = if rms > 1e-12 { *d / rms } else { 0.0 };
        }
    }
    diffs
}

/// The noise of a round drawn ahead, per environment and window (K values each), from each
/// environment's own stream: one draw per window, or with `noise = "episode"` one for all of
/// them; with `antithetic` the odd environments take the negated noise of the one before.
pub fn round_noise(config: &EstimatorConfig, windows: usize, k: usize, rngs: &mut [ChaCha8Rng]) -> Vec<Vec<Vec<f64>>> {
    let mut out: Vec<Vec<Vec<f64>>> = Vec::with_capacity(rngs.len());
    for (i, rng) in rngs.iter_mut().enumerate() {
        if config.antithetic && i % 2 == 1 {
            let mirrored = out[i - 1].iter().map(|e| e.iter().map(|x| -x).collect()).collect();
            out.push(mirrored);
            continue;
        }
        let noise = match config.noise {
            NoiseKind::Window => (0..windows).map(|_| policy::standard_normal(k, rng)).collect(),
            NoiseKind::Episode => vec![policy::standard_normal(k, rng); windows],
        };
        out.push(noise);
    }
    out
}

/// A seeded stream for the estimator.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_stat_matches_the_exact_mean_and_variance_early() {
        let mut s = RunningStat::default();
        for x in [2.0, 4.0, 9.0] {
            s.push(x, 0.95);
        }
        // Mean 5, population variance (9 + 1 + 16) / 3.
        assert!((s.mean - 5.0).abs() < 1e-12);
        assert!((s.var - 26.0 / 3.0).abs() < 1e-12);
        assert!((s.normalise(5.0 + (26.0f64 / 3.0).sqrt()) - 1.0).abs() < 1e-12);
        assert_eq!(RunningStat::default().normalise(3.0), 0.0);
    }

    #[test]
    fn config_rejects_bad_values_and_unknown_fields() {
        assert!(EstimatorConfig::parse("").is_ok());
        assert!(EstimatorConfig::parse("batch_size = 0").is_err());
        assert!(EstimatorConfig::parse("batch_size = 500").unwrap_err().to_string().contains("buffer_capacity"));
        assert!(EstimatorConfig::parse("baseline_decay = 1.0").is_err());
        assert!(EstimatorConfig::parse("init_log_std = 2.0").is_err());
        assert!(EstimatorConfig::parse("temperature = 2.0").unwrap_err().to_string().contains("temperature"));
        assert!(EstimatorConfig::parse("policy = \"softmax\"").is_err());
        let c =
            EstimatorConfig::parse("policy = \"dirichlet\"\nobservation = \"controller-state\"\nreward = \"queue\"")
                .unwrap();
        assert_eq!(c.policy, PolicyKind::Dirichlet);
        for bad in ["kl_to_uniform = -1.0", "kl_to_uniform = nan", "kl_to_uniform = inf"] {
            let e = EstimatorConfig::parse(bad).unwrap_err().to_string();
            assert!(e.contains("kl_to_uniform must be a finite number >= 0"), "{bad}: {e}");
        }
        assert_eq!(EstimatorConfig::parse("kl_to_uniform = 40.0").unwrap().kl_to_uniform, 40.0);
        // The shipped schema parses to the defaults.
        assert_eq!(EstimatorConfig::parse(CONFIG_SCHEMA).unwrap(), EstimatorConfig::default());
    }

    #[test]
    fn paired_advantages_are_leave_one_out_differences_over_their_rms() {
        // Three environments, two positions. Position 0: credits 1, 2, 6 → the others' means
        // 4, 3.5, 1.5 → d = −3, −1.5, 4.5; their mean 0, variance (9 + 2.25 + 20.25) / 3 = 10.5.
        let credits = vec![vec![1.0, 5.0], vec![2.0, 5.0], vec![6.0, 5.0]];
        let mut scales = Vec::new();
        let a = paired_advantages(&credits, &mut scales, 0.95);
        let rms = 10.5f64.sqrt();
        for (i, d) in [-3.0, -1.5, 4.5].into_iter().enumerate() {
            assert!((a[i][0] - d / rms).abs() < 1e-12, "{a:?}");
            // Position 1: equal credits, no difference, advantage 0 (not NaN).
            assert_eq!(a[i][1], 0.0);
        }
        assert_eq!(scales.len(), 2);
        // An environment alone at a position gets no advantage.
        let a = paired_advantages(&[vec![1.0, 2.0], vec![3.0]], &mut Vec::new(), 0.95);
        assert_eq!(a[0][1], 0.0);
        assert!((a[0][0] + 1.0).abs() < 1e-12 && (a[1][0] - 1.0).abs() < 1e-12, "{a:?}");
    }

    #[test]
    fn mean_kl_matches_a_hand_computed_value() {
        // KL((½, ½) ‖ (¼, ¾)) = ½ ln 2 + ½ ln ⅔; KL(p ‖ p) = 0; zero weights in p add nothing.
        let want = 0.5 * 2f64.ln() + 0.5 * (2.0f64 / 3.0).ln();
        let kl = mean_kl(&[vec![0.5, 0.5], vec![1.0, 0.0]], &[vec![0.25, 0.75], vec![1.0, 0.0]]);
        assert!((kl - want / 2.0).abs() < 1e-12, "{kl}");
        assert!(EstimatorConfig::parse("max_update_kl = -0.1").is_err());
        assert_eq!(EstimatorConfig::parse("max_update_kl = 0.01").unwrap().max_update_kl, 0.01);
    }

    #[test]
    fn return_to_go_sums_the_windows_from_each_one_on() {
        assert_eq!(credited(CreditKind::ReturnToGo, &[1.0, 2.0, 4.0]), vec![7.0, 6.0, 4.0]);
        assert_eq!(credited(CreditKind::Window, &[1.0, 2.0, 4.0]), vec![1.0, 2.0, 4.0]);
        assert!(credited(CreditKind::ReturnToGo, &[]).is_empty());
    }

    #[test]
    fn paired_settings_are_checked() {
        let e = EstimatorConfig::parse("credit = \"return-to-go\"").unwrap_err().to_string();
        assert!(e.contains("needs advantage = \"paired\""), "{e}");
        let c = EstimatorConfig::parse("advantage = \"paired\"\ncredit = \"return-to-go\"").unwrap();
        assert!(c.pairs_rounds());
        let e = c.check_envs(1).unwrap_err().to_string();
        assert!(e.contains("--envs 2 or more"), "{e}");
        assert!(c.check_envs(2).is_ok());
        assert!(EstimatorConfig::default().check_envs(1).is_ok());
        assert!(EstimatorConfig::parse("advantage = \"pairs\"").is_err());
    }

    #[test]
    fn noise_settings_are_checked() {
        let e = EstimatorConfig::parse("antithetic = true").unwrap_err().to_string();
        assert!(e.contains("needs advantage = \"paired\""), "{e}");
        let e = EstimatorConfig::parse("policy = \"dirichlet\"\nnoise = \"episode\"").unwrap_err().to_string();
        assert!(e.contains("dirichlet") && e.contains("noise"), "{e}");
        assert!(EstimatorConfig::parse("noise = \"run\"").is_err());
        let c = EstimatorConfig::parse("advantage = \"paired\"\nantithetic = true\nnoise = \"episode\"").unwrap();
        assert!(c.draws_noise_ahead());
        let e = c.check_envs(3).unwrap_err().to_string();
        assert!(e.contains("even --envs (got 3)"), "{e}");
        assert!(c.check_envs(4).is_ok());
        assert!(!EstimatorConfig::default().draws_noise_ahead());
        assert!(EstimatorConfig::parse("noise = \"episode\"").unwrap().draws_noise_ahead());
    }

    #[test]
    fn each_reward_kind_reads_its_own_part_of_the_window() {
        let w = WindowSummary {
            waiting_vehicle_s: 900.0,
            halted_vehicle_s: 600.0,
            local_cost: 250.0,
            ..Default::default()
        };
        let reward = |text: &str| EstimatorConfig::parse(text).unwrap().reward(&w);
        assert_eq!(reward(""), 900.0, "the default counts the vehicles waiting to enter");
        assert_eq!(reward("reward = \"halted\""), 600.0);
        assert_eq!(reward("reward = \"queue\""), 2.5);
        assert!(EstimatorConfig::parse("reward = \"waiting\"").is_err());
    }

    #[test]
    fn the_shipped_adversary_settings_parse_and_need_an_even_number_of_environments() {
        let c = EstimatorConfig::parse(include_str!("../../../experiments/estimator/adversary.toml")).unwrap();
        assert!(c.pairs_rounds() && c.draws_noise_ahead());
        assert_eq!((c.noise, c.antithetic, c.reward), (NoiseKind::Episode, true, RewardKind::Queue));
        assert!(c.check_envs(4).is_ok());
        assert!(c.check_envs(1).is_err() && c.check_envs(3).is_err());
    }

    #[test]
    fn the_shipped_halted_settings_are_the_papers_but_for_the_reward() {
        let c = EstimatorConfig::parse(include_str!("../../../experiments/estimator/halted.toml")).unwrap();
        assert_eq!(c.reward, RewardKind::Halted);
        let paper = EstimatorConfig::default();
        assert_ne!(paper.reward, RewardKind::Halted);
        assert_eq!(EstimatorConfig { reward: paper.reward, ..c }, paper, "no other field set");
    }

    #[test]
    fn round_noise_is_shared_over_an_episode_and_mirrored_in_pairs() {
        let streams = |n: u64| (0..n).map(|i| rng(100 + i)).collect::<Vec<_>>();
        let per_window = EstimatorConfig::default();
        // Window noise drawn ahead is the stream sample() would have drawn window by window.
        let noise = round_noise(&per_window, 3, 4, &mut streams(2));
        let mut own = rng(101);
        assert_eq!(noise[1].len(), 3);
        for drawn in &noise[1] {
            assert_eq!(*drawn, policy::standard_normal(4, &mut own));
        }
        assert_ne!(noise[0][0], noise[0][1]);
        let episode = EstimatorConfig { noise: NoiseKind::Episode, ..EstimatorConfig::default() };
        let noise = round_noise(&episode, 3, 4, &mut streams(2));
        assert!(noise.iter().all(|env| env.iter().all(|e| *e == env[0])), "one draw per episode");
        assert_ne!(noise[0][0], noise[1][0], "each environment its own direction");
        let mirrored = EstimatorConfig { antithetic: true, advantage: AdvantageKind::Paired, ..episode };
        let noise = round_noise(&mirrored, 3, 4, &mut streams(4));
        for (a, b) in [(0, 1), (2, 3)] {
            for (first, second) in noise[a].iter().zip(&noise[b]) {
                let neg: Vec<f64> = first.iter().map(|x| -x).collect();
                assert_eq!(*second, neg);
            }
        }
        assert_ne!(noise[0][0], noise[2][0]);
    }

    #[test]
    fn vec_adam_first_step_is_lr_times_sign() {
        let mut a = VecAdam::new(2);
        let mut x = vec![1.0, 1.0];
        a.step(&mut x, &[0.5, -3.0], 0.1);
        assert!((x[0] - 0.9).abs() < 1e-6 && (x[1] - 1.1).abs() < 1e-6, "{x:?}");
    }
}
