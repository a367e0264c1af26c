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
            reward: RewardMode::Local,
            reward_norm: 3000.0,
            reward_clip: 2.0,
            fc_wave: 128,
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
            layers: &[("fc_wave", self.fc_wave), ("fc_wait", self.fc_wait), ("lstm", self.lstm)],
        })?;
        rl_common::checks::check_n_step(self.n_step)?;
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
        n_step: cfg.n_step,
    };
    Ok(ActorCriticAgent::new(settings, model, learner, spec, seed ^ 0x1A2C))
}

rl_common::export_actor_critic!(Ia2cPlugin, A2cLearner, manifest, create);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::{testing, ActMode, Controller};

    /// Two 120-decision windows of training on varied observations; returns the agent and the
    /// windows' reports.
    fn train_two_windows(config: &str) -> (Ia2c, Vec<plugin_api::UpdateReport>) {
        let spec = testing::grid_spec(2, 2);
        let mut c = create(&spec, config, 7).unwrap();
        c.start_episode(11).unwrap();
        let mut reports = Vec::new();
        for t in 0..240u64 {
            c.act(&testing::varied_observation(&spec, t + 1), ActMode::Train).unwrap();
            let rewards: Vec<f32> = (0..4).map(|a| -(((t as usize + a) % 5) as f32)).collect();
            c.observe(&rewards, &testing::varied_observation(&spec, t + 2), t == 239).unwrap();
            if (t + 1) % 120 == 0 {
                reports.push(c.end_window().unwrap());
            }
        }
        (c, reports)
    }

    #[test]
    fn n_step_updates_inside_the_window_and_the_window_end_takes_the_rest() {
        // Unset: one update per window. 40: three per window. 50: at 50 and 100, then the window's
        // end on the last 20; the count restarts with the next window.
        for (config, updates) in [("", 2), ("n_step = 40", 6), ("n_step = 50", 6), ("n_step = 120", 2)] {
            let (c, reports) = train_two_windows(config);
            assert_eq!(c.updates(), updates, "{config:?}");
            assert!(reports.iter().all(|r| r.updated), "{config:?}: {reports:?}");
            // One report per window, each statistic once.
            let names: Vec<&str> = reports[0].stats.iter().map(|s| s.name.as_str()).collect();
            let mut unique = names.clone();
            unique.sort_unstable();
            unique.dedup();
            assert_eq!(names.len(), unique.len(), "{config:?}: {names:?}");
        }
        // A window's worth of n_step is the per-window update itself; a shorter one is not.
        let params = |config: &str| train_two_windows(config).0.save().unwrap();
        assert_eq!(params(""), params("n_step = 120"));
        assert_ne!(params(""), params("n_step = 40"));
        assert!(create(&testing::grid_spec(2, 2), "n_step = 0", 1).is_err());
    }

    #[test]
    fn n_step_counts_the_decisions_of_every_environment_together() {
        // Two environments in step: n_step = 40 updates on both rollouts every 40 decisions.
        let spec = testing::grid_spec(2, 2);
        let mut c = create(&spec, "n_step = 40", 7).unwrap();
        c.start_episodes(&[1, 2]).unwrap();
        for t in 0..120u64 {
            let obs = [testing::varied_observation(&spec, t + 1), testing::varied_observation(&spec, t + 5)];
            c.act_batch(&obs, ActMode::Train).unwrap();
            let r: Vec<f32> = vec![-1.0, -2.0, 0.0, -3.0];
            let next = [testing::varied_observation(&spec, t + 2), testing::varied_observation(&spec, t + 6)];
            c.observe_batch(&[&r, &r], &next, t == 119).unwrap();
            assert_eq!(c.updates(), (t + 1) / 40, "after decision {}", t + 1);
        }
        assert!(c.end_window().unwrap().updated);
        assert_eq!(c.updates(), 3);
    }
}
