//! The controller protocol of the actor-critic plugins (IA2C, MA2C, PPO), with the update left
//! to each algorithm's [`Learner`].
//!
//! Per decision: build every agent's inputs, step the policy and value LSTMs, sample actions
//! (evaluation may take the argmax), and in training record the transition. Rewards arrive in
//! `observe`, shaped (local, global sum, or MA2C's spatial discount) and then scaled and clipped.
//! At the end of a window the learner gets the rollout and the bootstrap values V(s_T), computed
//! without advancing the LSTM (the authors advanced it twice, bug B4), and the rollout is cleared.
use plugin_api::{ActMode, Controller, EnvSpec, Observation, PluginError, Stat, UpdateReport};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use tch::Tensor;

use crate::actor_critic::{ActOutput, ActorCritic, Rollout, Runtime, StepInputs};
use crate::checkpoint;
use crate::returns::scale_reward;
use crate::sampling;

/// Environments one actor-critic instance drives at once (`--envs`).
pub const MAX_ENVS: u32 = 64;

/// What each agent learns from.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum RewardMode {
    /// Its own local reward (the paper).
    Local,
    /// The sum of all agents' local rewards (the authors' Phase I for IA2C, PPO and IQL-LR).
    Global,
}

/// How the shaped reward is built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shaping {
    Local,
    Global,
    /// r_i + α Σ_{j ∈ N(i)} r_j (MA2C), divided by 1 + |N(i)| when `per_neighbourhood` is set.
    Spatial {
        alpha: f32,
        per_neighbourhood: bool,
    },
}

impl Shaping {
    pub fn apply(self, rewards: &[f32], model: &ActorCritic) -> Vec<f32> {
        match self {
            Shaping::Local => rewards.to_vec(),
            Shaping::Global => vec![rewards.iter().sum(); rewards.len()],
            Shaping::Spatial { alpha, per_neighbourhood: false } => model.layout.spatial_rewards(rewards, alpha),
            Shaping::Spatial { alpha, per_neighbourhood: true } => {
                model.layout.spatial_rewards_per_neighbourhood(rewards, alpha)
            }
        }
    }
}

/// How an evaluation action is chosen.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum EvalPolicy {
    /// Sample from π, as the authors evaluate.
    #[default]
    Sample,
    /// The most probable action.
    Greedy,
}

/// An algorithm's update step.
pub trait Learner: Send + 'static {
    /// One update from a full rollout; `bootstrap[a]` is V(s_T), or 0 when the episode ended.
    fn update(
        &mut self,
        model: &mut ActorCritic,
        rollout: &Rollout,
        bootstrap: &[f32],
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport, PluginError>;
    /// One update from the rollouts of N environments of the same window (`--envs`), each with
    /// its bootstrap values: the gradient of the mean of their losses. Learners without it
    /// drive one environment.
    fn update_batch(
        &mut self,
        model: &mut ActorCritic,
        rollouts: &[Rollout],
        bootstraps: &[Vec<f32>],
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport, PluginError> {
        match (rollouts, bootstraps) {
            ([r], [b]) => self.update(model, r, b, rng),
            _ => Err(PluginError::incompatible("this learner updates on one environment's rollout")),
        }
    }
    /// Optimiser state for checkpoints.
    fn state(&self) -> Vec<(String, Tensor)>;
    fn load_state(&mut self, named: &[(String, Tensor)]) -> Result<(), PluginError>;
}

/// The fixed settings of an agent.
#[derive(Debug, Clone)]
pub struct AgentSettings {
    pub plugin: &'static str,
    pub shaping: Shaping,
    pub reward_norm: f32,
    pub reward_clip: f32,
    pub eval_policy: EvalPolicy,
    /// Keep the LSTM states before every step of a rollout (for learners that start mid-rollout).
    pub record_states: bool,
    /// Decisions per update inside a window (the authors' n-step `batch_size`: 40 for their
    /// Monaco A2C); a window's end updates on what is left. `None`: once per window.
    pub n_step: Option<usize>,
}

/// One environment's part of the running episodes: its recurrent state, its rollout since the
/// last update, the inputs of its latest state and its sampling stream.
struct EnvSlot {
    runtime: Runtime,
    rollout: Rollout,
    /// Inputs of the latest observed state (the bootstrap state at a window end).
    next_inputs: Option<StepInputs>,
    rng: ChaCha8Rng,
}

pub struct ActorCriticAgent<L: Learner> {
    settings: AgentSettings,
    pub model: ActorCritic,
    learner: L,
    /// One slot per environment (one unless `--envs`). Acting for environment i swaps its
    /// recurrent state into the model and back.
    envs: Vec<EnvSlot>,
    frozen: bool,
    /// Whether the last `act` was recorded (training and not frozen).
    recording: bool,
    updates: u64,
    /// Reports of this window's updates before its end (`n_step`).
    window_reports: Vec<UpdateReport>,
    shape: serde_json::Value,
}

impl<L: Learner> ActorCriticAgent<L> {
    pub fn new(settings: AgentSettings, model: ActorCritic, learner: L, spec: &EnvSpec, seed: u64) -> Self {
        let shape = serde_json::json!({
            "agents": model.layout.n_agents,
            "actions": model.layout.n_actions,
            "wave": model.layout.wave_dims,
            "wait": model.layout.wait_dims,
            "network": spec.network.as_str(),
        });
        let slot = EnvSlot {
            runtime: model.fresh_runtime(),
            rollout: Rollout::default(),
            next_inputs: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        ActorCriticAgent {
            settings,
            model,
            learner,
            envs: vec![slot],
            frozen: false,
            recording: false,
            updates: 0,
            window_reports: Vec::new(),
            shape,
        }
    }

    pub fn updates(&self) -> u64 {
        self.updates
    }
}

impl<L: Learner> ActorCriticAgent<L> {
    fn act_env(&mut self, i: usize, obs: &Observation, mode: ActMode) -> Result<Vec<u32>, PluginError> {
        let x = self.before_act(i, obs, mode)?;
        let slot = &mut self.envs[i];
        self.model.swap_runtime(&mut slot.runtime);
        let out = self.model.act(&x);
        self.model.swap_runtime(&mut slot.runtime);
        Ok(self.after_act(i, x, out, mode))
    }

    /// Every environment's decision in one forward pass (`--envs` > 1).
    fn act_all(&mut self, obs: &[Observation], mode: ActMode) -> Result<Vec<Vec<u32>>, PluginError> {
        let xs = (0..obs.len()).map(|i| self.before_act(i, &obs[i], mode)).collect::<Result<Vec<_>, _>>()?;
        let mut runtimes: Vec<&mut Runtime> = self.envs.iter_mut().map(|s| &mut s.runtime).collect();
        let outs = self.model.act_batch(&xs, &mut runtimes);
        Ok(xs.into_iter().zip(outs).enumerate().map(|(i, (x, out))| self.after_act(i, x, out, mode)).collect())
    }

    /// Checks the observation, builds environment i's inputs and records where its rollout starts.
    fn before_act(&mut self, i: usize, obs: &Observation, mode: ActMode) -> Result<StepInputs, PluginError> {
        if obs.n_agents() != self.model.layout.n_agents {
            return Err(PluginError::incompatible(format!(
                "observation has {} agents, the controller was built for {}",
                obs.n_agents(),
                self.model.layout.n_agents
            )));
        }
        let slot = &mut self.envs[i];
        self.model.swap_runtime(&mut slot.runtime);
        let x = self.model.inputs(obs);
        self.recording = mode == ActMode::Train && !self.frozen;
        if self.recording && slot.rollout.is_empty() {
            slot.rollout.start_pi = Some(self.model.state_pi.detached());
            slot.rollout.start_v = Some(self.model.state_v.detached());
        }
        if self.recording && self.settings.record_states {
            slot.rollout.step_states.push((self.model.state_pi.detached(), self.model.state_v.detached()));
        }
        self.model.swap_runtime(&mut slot.runtime);
        Ok(x)
    }

    /// Samples environment i's actions from what acting produced, and records the transition.
    fn after_act(&mut self, i: usize, x: StepInputs, out: ActOutput, mode: ActMode) -> Vec<u32> {
        let slot = &mut self.envs[i];
        let greedy = mode == ActMode::Eval && self.settings.eval_policy == EvalPolicy::Greedy;
        let actions: Vec<u32> = out
            .probs
            .iter()
            .map(|p| if greedy { sampling::argmax(p) } else { sampling::sample(p, &mut slot.rng) })
            .collect();
        if self.recording {
            let logp = actions.iter().zip(&out.probs).map(|(&a, p)| p[a as usize].clamp(1e-8, 1.0).ln()).collect();
            slot.rollout.inputs.push(x);
            slot.rollout.actions.push(actions.clone());
            slot.rollout.values.push(out.values);
            slot.rollout.logp.push(logp);
        }
        actions
    }

    fn observe_env(&mut self, i: usize, rewards: &[f32], next: &Observation, done: bool) -> Result<(), PluginError> {
        if rewards.len() != self.model.layout.n_agents {
            return Err(PluginError::incompatible(format!(
                "{} rewards for {} agents",
                rewards.len(),
                self.model.layout.n_agents
            )));
        }
        let slot = &mut self.envs[i];
        // The next decision's inputs (fingerprints now carry this step's policies).
        self.model.swap_runtime(&mut slot.runtime);
        slot.next_inputs = Some(self.model.inputs(next));
        self.model.swap_runtime(&mut slot.runtime);
        if self.recording && slot.rollout.rewards.len() < slot.rollout.actions.len() {
            let shaped = self.settings.shaping.apply(rewards, &self.model);
            let s = &self.settings;
            slot.rollout.rewards.push(shaped.iter().map(|r| scale_reward(*r, s.reward_norm, s.reward_clip)).collect());
            slot.rollout.dones.push(done);
        }
        Ok(())
    }

    fn clear_rollouts(&mut self) {
        for slot in &mut self.envs {
            slot.rollout.clear();
        }
    }

    /// One update on every environment's rollout since the last, bootstrapped from the value of
    /// the state each is in now; `None` when frozen or nothing complete was recorded.
    fn update_rollouts(&mut self) -> Result<Option<UpdateReport>, PluginError> {
        let complete =
            self.envs.iter().all(|s| !s.rollout.is_empty() && s.rollout.rewards.len() == s.rollout.actions.len());
        if self.frozen || !complete {
            self.clear_rollouts();
            return Ok(None);
        }
        let n = self.model.layout.n_agents;
        let mut bootstraps = Vec::with_capacity(self.envs.len());
        for slot in &mut self.envs {
            let ended = slot.rollout.dones.last().copied().unwrap_or(false);
            self.model.swap_runtime(&mut slot.runtime);
            bootstraps.push(match (&slot.next_inputs, ended) {
                (Some(x), false) => self.model.peek_value(x),
                _ => vec![0.0; n],
            });
            self.model.swap_runtime(&mut slot.runtime);
        }
        let rollouts: Vec<Rollout> = self.envs.iter_mut().map(|s| std::mem::take(&mut s.rollout)).collect();
        let rng = &mut self.envs[0].rng;
        let mut report = if rollouts.len() == 1 {
            self.learner.update(&mut self.model, &rollouts[0], &bootstraps[0], rng)?
        } else {
            self.learner.update_batch(&mut self.model, &rollouts, &bootstraps, rng)?
        };
        self.updates += 1;
        let steps: usize = rollouts.iter().map(Rollout::len).sum();
        let total: f32 = rollouts.iter().flat_map(|r| r.rewards.iter().flatten()).sum();
        let mean_reward = total / (steps * n).max(1) as f32;
        report.stats.push(Stat { name: "train/scaled_reward".into(), value: f64::from(mean_reward) });
        Ok(Some(report))
    }

    /// After a step of every environment: with `n_step`, update once each rollout holds n_step
    /// complete transitions.
    fn after_observe(&mut self) -> Result<(), PluginError> {
        let Some(k) = self.settings.n_step else { return Ok(()) };
        let full = self.envs.iter().all(|s| s.rollout.len() >= k && s.rollout.rewards.len() == s.rollout.actions.len());
        if self.recording && full {
            if let Some(report) = self.update_rollouts()? {
                self.window_reports.push(report);
            }
        }
        Ok(())
    }
}

/// The window's updates as one report: each statistic's mean over them (every learner's report
/// is an update).
fn merge_reports(reports: Vec<UpdateReport>) -> UpdateReport {
    if reports.len() <= 1 {
        return reports.into_iter().next().unwrap_or_default();
    }
    let stats = UpdateReport::mean_stats(&reports);
    UpdateReport {
        updated: reports.iter().any(|r| r.updated),
        stats: stats.into_iter().map(|(name, value)| Stat { name: name.into(), value }).collect(),
    }
}

impl<L: Learner> Controller for ActorCriticAgent<L> {
    fn start_episode(&mut self, seed: u64) -> Result<(), PluginError> {
        self.start_episodes(&[seed])
    }

    fn start_episodes(&mut self, seeds: &[u64]) -> Result<(), PluginError> {
        self.model.reset_state();
        self.envs = seeds
            .iter()
            .map(|&s| EnvSlot {
                runtime: self.model.fresh_runtime(),
                rollout: Rollout::default(),
                next_inputs: None,
                rng: ChaCha8Rng::seed_from_u64(s),
            })
            .collect();
        Ok(())
    }

    fn act(&mut self, obs: &Observation, mode: ActMode) -> Result<Vec<u32>, PluginError> {
        self.act_env(0, obs, mode)
    }

    fn act_batch(&mut self, obs: &[Observation], mode: ActMode) -> Result<Vec<Vec<u32>>, PluginError> {
        if obs.len() != self.envs.len() {
            return Err(PluginError::incompatible(format!(
                "{} observations for {} environments",
                obs.len(),
                self.envs.len()
            )));
        }
        match obs {
            [o] => Ok(vec![self.act_env(0, o, mode)?]),
            _ => self.act_all(obs, mode),
        }
    }

    fn observe(&mut self, rewards: &[f32], next: &Observation, done: bool) -> Result<(), PluginError> {
        self.observe_env(0, rewards, next, done)?;
        self.after_observe()
    }

    fn observe_batch(&mut self, rewards: &[&[f32]], next: &[Observation], done: bool) -> Result<(), PluginError> {
        if next.len() != self.envs.len() || rewards.len() != next.len() {
            return Err(PluginError::incompatible(format!(
                "{} observations for {} environments",
                next.len(),
                self.envs.len()
            )));
        }
        (0..next.len()).try_for_each(|i| self.observe_env(i, rewards[i], &next[i], done))?;
        self.after_observe()
    }

    fn end_window(&mut self) -> Result<UpdateReport, PluginError> {
        let last = self.update_rollouts()?;
        let mut reports = std::mem::take(&mut self.window_reports);
        reports.extend(last);
        Ok(merge_reports(reports))
    }

    fn save(&self) -> Result<Vec<u8>, PluginError> {
        let meta = serde_json::json!({
            "plugin": self.settings.plugin,
            "version": 1,
            "shape": self.shape,
            "updates": self.updates,
        });
        let mut tensors = self.model.params.named();
        tensors.extend(self.learner.state());
        checkpoint::to_bytes(&meta, &tensors)
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        let (meta, named) = checkpoint::from_bytes(bytes)?;
        checkpoint::expect_meta(&meta, "plugin", &serde_json::json!(self.settings.plugin))?;
        checkpoint::expect_meta(&meta, "shape", &self.shape)?;
        self.model.params.load(&named).map_err(PluginError::checkpoint)?;
        self.learner.load_state(&named)?;
        self.updates = meta.get("updates").and_then(|u| u.as_u64()).unwrap_or(0);
        Ok(())
    }

    fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
        self.clear_rollouts();
        self.window_reports.clear();
    }
}

/// Exports an [`ActorCriticAgent`] as a plugin: defines the newtype `$name` (the orphan rule
/// wants a local type), forwards the [`Controller`] calls to the agent, and exports it with
/// `plugin_api::export_controller!`. `$manifest` is `fn() -> Manifest`, `$create` is
/// `fn(&EnvSpec, &str, u64) -> Result<ActorCriticAgent<_>, PluginError>`.
#[macro_export]
macro_rules! export_actor_critic {
    ($name:ident, $learner:ty, $manifest:path, $create:path) => {
        pub struct $name(pub $crate::agent::ActorCriticAgent<$learner>);

        impl plugin_api::Controller for $name {
            fn start_episode(&mut self, seed: u64) -> Result<(), plugin_api::PluginError> {
                self.0.start_episode(seed)
            }
            fn act(
                &mut self,
                obs: &plugin_api::Observation,
                mode: plugin_api::ActMode,
            ) -> Result<Vec<u32>, plugin_api::PluginError> {
                self.0.act(obs, mode)
            }
            fn observe(
                &mut self,
                r: &[f32],
                next: &plugin_api::Observation,
                done: bool,
            ) -> Result<(), plugin_api::PluginError> {
                self.0.observe(r, next, done)
            }
            fn end_window(&mut self) -> Result<plugin_api::UpdateReport, plugin_api::PluginError> {
                self.0.end_window()
            }
            fn save(&self) -> Result<Vec<u8>, plugin_api::PluginError> {
                self.0.save()
            }
            fn load(&mut self, bytes: &[u8]) -> Result<(), plugin_api::PluginError> {
                self.0.load(bytes)
            }
            fn set_frozen(&mut self, frozen: bool) {
                self.0.set_frozen(frozen)
            }
            fn start_episodes(&mut self, seeds: &[u64]) -> Result<(), plugin_api::PluginError> {
                self.0.start_episodes(seeds)
            }
            fn act_batch(
                &mut self,
                obs: &[plugin_api::Observation],
                mode: plugin_api::ActMode,
            ) -> Result<Vec<Vec<u32>>, plugin_api::PluginError> {
                self.0.act_batch(obs, mode)
            }
            fn observe_batch(
                &mut self,
                r: &[&[f32]],
                next: &[plugin_api::Observation],
                done: bool,
            ) -> Result<(), plugin_api::PluginError> {
                self.0.observe_batch(r, next, done)
            }
        }

        impl plugin_api::ControllerPlugin for $name {
            fn manifest() -> plugin_api::Manifest {
                $manifest()
            }
            fn create(spec: &plugin_api::EnvSpec, config: &str, seed: u64) -> Result<Self, plugin_api::PluginError> {
                $create(spec, config, seed).map($name)
            }
        }

        plugin_api::export_controller!($name);
    };
}
