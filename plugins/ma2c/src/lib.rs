//! MA2C: multi-agent advantage actor-critic (Chu et al. 2019), IA2C plus two ways of seeing the
//! neighbours (algorithms.md §2.3). See README.md for the configuration.
//!
//! - Fingerprints: each agent's input includes its neighbours' latest policies (each without its
//!   last entry), through an FC 64 branch beside FC 128 (waves) and FC 32 (waits). At an episode
//!   start they are uniform; they are updated after every decision, in training and evaluation.
//! - Spatial discount α (`coop_gamma`, 0.9): neighbours' waves enter scaled by α, and each agent
//!   learns from r_i + α Σ_{j ∈ N(i)} r_j (one hop), divided by 1 + |N(i)| with
//!   `neighbourhood_norm` (the authors' Monaco scale).
//!
//! The update is IA2C's ([`rl_common::a2c`]), once per 600 s window.
use plugin_api::{config, parse_config, EnvSpec, Manifest, PluginError, PluginKind};
use rl_common::a2c::{A2cLearner, A2cParams};
use rl_common::actor_critic::ActorCritic;
use rl_common::agent::{ActorCriticAgent, AgentSettings, EvalPolicy, Shaping};
use rl_common::checks::{check_common, CommonSettings};
use rl_common::device::{self, DeviceChoice};
use rl_common::nn::NetSizes;
use serde::Deserialize;

pub const CONFIG_SCHEMA: &str = include_str!("../config.toml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub gamma: f32,
    pub lr: f64,
    pub rmsp_alpha: f64,
    pub rmsp_epsilon: f64,
    pub value_coef: f64,
    pub entropy_coef: f64,
    pub max_grad_norm: f64,
    pub coop_gamma: f32,
    pub neighbourhood_norm: bool,
    pub reward_norm: f32,
    pub reward_clip: f32,
    pub fc_wave: usize,
    pub fc_fp: usize,
    pub fc_wait: usize,
    pub lstm: usize,
    pub eval_policy: EvalPolicy,
    /// Decisions per update within a window (the authors' Monaco 40); unset: one per window.
    pub n_step: Option<usize>,
    pub device: DeviceChoice,
    pub threads: usize,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            gamma: 0.99,
            lr: 5e-4,
            rmsp_alpha: 0.99,
            rmsp_epsilon: 1e-5,
            value_coef: 0.5,
            entropy_coef: 0.01,
            max_grad_norm: 40.0,
            coop_gamma: 0.9,
            neighbourhood_norm: false,
            reward_norm: 2000.0,
            reward_clip: 2.0,
            fc_wave: 128,
            fc_fp: 64,
            fc_wait: 32,
            lstm: 64,
            eval_policy: EvalPolicy::Sample,
            n_step: None,
            device: DeviceChoice::Cpu,
            threads: 1,
        }
    }
}

impl Config {
    fn a2c(&self) -> A2cParams {
        A2cParams {
            gamma: self.gamma,
            lr: self.lr,
            rmsp_alpha: self.rmsp_alpha,
            rmsp_epsilon: self.rmsp_epsilon,
            value_coef: self.value_coef,
            entropy_coef: self.entropy_coef,
            max_grad_norm: self.max_grad_norm,
        }
    }

    pub fn check(&self) -> Result<(), PluginError> {
        check_common(&CommonSettings {
            gamma: self.gamma,
            lr: self.lr,
            max_grad_norm: self.max_grad_norm,
            reward_norm: self.reward_norm,
            reward_clip: self.reward_clip,
            threads: self.threads,
            layers: &[("fc_wave", self.fc_wave), ("fc_fp", self.fc_fp), ("fc_wait", self.fc_wait), ("lstm", self.lstm)],
        })?;
        config::check((0.0..=1.0).contains(&self.coop_gamma), || {
            format!("coop_gamma = {} must be in [0, 1]", self.coop_gamma)
        })?;
        rl_common::checks::check_n_step(self.n_step)?;
        self.a2c().check()
    }
}

pub fn manifest() -> Manifest {
    Manifest {
        name: "ma2c".into(),
        kind: PluginKind::Controller,
        version: env!("CARGO_PKG_VERSION").into(),
        description: "multi-agent A2C: neighbour policy fingerprints and spatially discounted waves and rewards".into(),
        learns: true,
        needs: vec!["lane feature: wave".into(), "neighbour lists".into(), "lane feature: wait (optional)".into()],
        config_schema: CONFIG_SCHEMA.into(),
        max_envs: rl_common::agent::MAX_ENVS,
    }
}

pub fn create(spec: &EnvSpec, text: &str, seed: u64) -> Result<ActorCriticAgent<A2cLearner>, PluginError> {
    let cfg: Config = parse_config(text)?;
    cfg.check()?;
    let device = device::select(cfg.device, cfg.threads, "ma2c");
    let sizes = NetSizes { fc_wave: cfg.fc_wave, fc_fp: cfg.fc_fp, fc_wait: cfg.fc_wait, lstm: cfg.lstm };
    let model = ActorCritic::new(spec, sizes, cfg.coop_gamma, true, seed, device)?;
    let learner = A2cLearner::new(cfg.a2c(), &model);
    let settings = AgentSettings {
        plugin: "ma2c",
        shaping: Shaping::Spatial { alpha: cfg.coop_gamma, per_neighbourhood: cfg.neighbourhood_norm },
        reward_norm: cfg.reward_norm,
        reward_clip: cfg.reward_clip,
        eval_policy: cfg.eval_policy,
        record_states: false,
        n_step: cfg.n_step,
    };
    Ok(ActorCriticAgent::new(settings, model, learner, spec, seed ^ 0x3A2C))
}

rl_common::export_actor_critic!(Ma2cPlugin, A2cLearner, manifest, create);
