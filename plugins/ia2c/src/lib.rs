//! IA2C: independent advantage actor-critic, one per intersection (Chu et al. 2019; the paper's
//! first MARL controller). See README.md for the configuration.
//!
//! Each agent has its own policy and value networks (FC 128 on its and its neighbours' waves,
//! FC 32 on its waits, a 64-unit LSTM, then the head) and learns from its own local reward, scaled
//! by `reward_norm` and clipped. Once per 600 s window (120 decisions) it takes one A2C step on the
//! window's n-step returns: [`rl_common::a2c`].
use plugin_api::{parse_config, EnvSpec, Manifest, PluginError, PluginKind};
use rl_common::a2c::{A2cLearner, A2cParams};
use rl_common::actor_critic::ActorCritic;
use rl_common::agent::{ActorCriticAgent, AgentSettings, EvalPolicy, RewardMode, Shaping};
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
    pub reward: RewardMode,
    pub reward_norm: f32,
    pub reward_clip: f32,
    pub fc_wave: usize,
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
            reward: RewardMode::Local,
            reward_norm: 3000.0,
            reward_clip: 2.0,
            fc_wave: 128,
            fc_wait: 32,
            lstm: 64,
            eval_policy: EvalPolicy::Sample,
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
            layers: &[("fc_wave", self.fc_wave), ("fc_wait", self.fc_wait), ("lstm", self.lstm)],
        })?;
        self.a2c().check()
    }
}

pub type Ia2c = ActorCriticAgent<A2cLearner>;

pub fn manifest() -> Manifest {
    Manifest {
        name: "ia2c".into(),
        kind: PluginKind::Controller,
        version: env!("CARGO_PKG_VERSION").into(),
        description: "independent advantage actor-critic with per-agent LSTM policy and value networks".into(),
        learns: true,
        needs: vec!["lane feature: wave".into(), "lane feature: wait (optional)".into()],
        config_schema: CONFIG_SCHEMA.into(),
        max_envs: rl_common::agent::MAX_ENVS,
    }
}

pub fn create(spec: &EnvSpec, text: &str, seed: u64) -> Result<Ia2c, PluginError> {
    let cfg: Config = parse_config(text)?;
    cfg.check()?;
    let device = device::select(cfg.device, cfg.threads, "ia2c");
    let sizes = NetSizes { fc_wave: cfg.fc_wave, fc_fp: 0, fc_wait: cfg.fc_wait, lstm: cfg.lstm };
    let model = ActorCritic::new(spec, sizes, 1.0, false, seed, device)?;
    let learner = A2cLearner::new(cfg.a2c(), &model);
    let settings = AgentSettings {
        plugin: "ia2c",
        shaping: match cfg.reward {
            RewardMode::Local => Shaping::Local,
            RewardMode::Global => Shaping::Global,
        },
        reward_norm: cfg.reward_norm,
        reward_clip: cfg.reward_clip,
        eval_policy: cfg.eval_policy,
        record_states: false,
    };
    Ok(ActorCriticAgent::new(settings, model, learner, spec, seed ^ 0x1A2C))
}

rl_common::export_actor_critic!(Ia2cPlugin, A2cLearner, manifest, create);
