//! MA2C: multi-agent advantage actor-critic (Chu et al. 2019), IA2C plus two ways of seeing the
//! neighbours (algorithms.md §2.3). See README.md for the configuration.
//!
//! - Fingerprints: each agent's input includes its neighbours' latest policies (each without its
//!   last entry), through an FC 64 branch beside FC 128 (waves) and FC 32 (waits). At an episode
//!   start they are uniform; they are updated after every decision, in training and evaluation.
//! - Spatial discount α (`coop_gamma`, 0.9): neighbours' waves enter scaled by α, and each agent
//!   learns from r_i + α Σ_{j ∈ N(i)} r_j (one hop).
//!
//! The update is IA2C's ([`rl_common::a2c`]), once per 600 s window.
use plugin_api::{config, parse_config, EnvSpec, Manifest, PluginError, PluginKind};
use rl_common::a2c::{A2cLearner, A2cParams};
use rl_common::actor_critic::ActorCritic;
use rl_common::agent::{ActorCriticAgent, AgentSettings, EvalPolicy, Shaping};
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
    pub reward_norm: f32,
    pub reward_clip: f32,
    pub fc_wave: usize,
    pub fc_fp: usize,
    pub fc_wait: usize,
    pub lstm: usize,
    pub eval_policy: EvalPolicy,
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
            reward_norm: 2000.0,
            reward_clip: 2.0,
            fc_wave: 128,
            fc_fp: 64,
            fc_wait: 32,
            lstm: 64,
            eval_policy: EvalPolicy::Sample,
            device: DeviceChoice::Cpu,
            threads: 1,
        }
    }
}

impl Config {
    pub fn check(&self) -> Result<(), PluginError> {
        config::check(self.gamma > 0.0 && self.gamma <= 1.0, || format!("gamma = {} must be in (0, 1]", self.gamma))?;
        config::check(self.lr > 0.0 && self.lr.is_finite(), || format!("lr = {} must be positive", self.lr))?;
        config::check(self.rmsp_alpha > 0.0 && self.rmsp_alpha < 1.0, || format!("rmsp_alpha = {} must be in (0, 1)", self.rmsp_alpha))?;
        config::check(self.rmsp_epsilon > 0.0, || "rmsp_epsilon must be positive".into())?;
        config::check(self.value_coef >= 0.0 && self.entropy_coef >= 0.0, || "value_coef and entropy_coef must be >= 0".into())?;
        config::check(self.max_grad_norm > 0.0, || "max_grad_norm must be positive".into())?;
        config::check((0.0..=1.0).contains(&self.coop_gamma), || format!("coop_gamma = {} must be in [0, 1]", self.coop_gamma))?;
        config::check(self.reward_norm > 0.0 && self.reward_clip > 0.0, || "reward_norm and reward_clip must be positive".into())?;
        config::check(self.fc_wave > 0 && self.fc_fp > 0 && self.fc_wait > 0 && self.lstm > 0, || "layer sizes must be positive".into())?;
        config::check(self.threads > 0, || "threads must be at least 1".into())
    }
}

pub fn manifest() -> Manifest {
    Manifest {
        name: "ma2c".into(),
        kind: PluginKind::Controller,
        version: env!("CARGO_PKG_VERSION").into(),
        description: "multi-agent A2C: neighbour policy fingerprints and spatially discounted waves and rewards".into(),
        learns: true,
        needs: vec!["lane feature: wave".into(), "neighbour lists".into(), "lane feature: wait (optional)".into()].into(),
        config_schema: CONFIG_SCHEMA.into(),
    }
}

pub fn create(spec: &EnvSpec, text: &str, seed: u64) -> Result<ActorCriticAgent<A2cLearner>, PluginError> {
    let cfg: Config = parse_config(text)?;
    cfg.check()?;
    let device = device::select(cfg.device, cfg.threads, "ma2c");
    let sizes = NetSizes { fc_wave: cfg.fc_wave, fc_fp: cfg.fc_fp, fc_wait: cfg.fc_wait, lstm: cfg.lstm };
    let model = ActorCritic::new(spec, sizes, cfg.coop_gamma, true, seed, device)?;
    let learner = A2cLearner::new(
        A2cParams {
            gamma: cfg.gamma,
            lr: cfg.lr,
            rmsp_alpha: cfg.rmsp_alpha,
            rmsp_epsilon: cfg.rmsp_epsilon,
            value_coef: cfg.value_coef,
            entropy_coef: cfg.entropy_coef,
            max_grad_norm: cfg.max_grad_norm,
        },
        &model,
    );
    let settings = AgentSettings {
        plugin: "ma2c",
        shaping: Shaping::Spatial(cfg.coop_gamma),
        reward_norm: cfg.reward_norm,
        reward_clip: cfg.reward_clip,
        eval_policy: cfg.eval_policy,
        record_states: false,
    };
    Ok(ActorCriticAgent::new(settings, model, learner, spec, seed ^ 0x3A2C))
}

rl_common::export_actor_critic!(Ma2cPlugin, A2cLearner, manifest, create);
