//! Live plugin objects: every call returns the plugin's error as a Rust `Result`.
use crate::env::SignalControl;
use abi_stable::std_types::{RResult, RSlice};
use plugin_api::{ActMode, BackboneBox, ControllerBox, Observation, PluginError, TrainingPlan, UpdateReport};

/// A live estimator backbone.
pub struct Backbone {
    pub(super) inner: BackboneBox,
    pub(super) name: String,
}

impl Backbone {
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The logits of a batch of states, as the plugin returns them (the estimator checks their
    /// number).
    pub fn forward(&mut self, states: &[f32], batch: usize) -> Result<Vec<f32>, PluginError> {
        lift(self.inner.forward(RSlice::from_slice(states), batch as u32)).map(|v| v.into_vec())
    }
    pub fn apply_gradient(&mut self, states: &[f32], batch: usize, grad: &[f32]) -> Result<UpdateReport, PluginError> {
        lift(self.inner.apply_gradient(RSlice::from_slice(states), batch as u32, RSlice::from_slice(grad)))
    }
    pub fn save(&self) -> Result<Vec<u8>, PluginError> {
        lift(self.inner.save()).map(|v| v.into_vec())
    }
    pub fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        lift(self.inner.load(RSlice::from_slice(bytes)))
    }
}

/// A live controller instance; every call returns the plugin's error as a Rust `Result`.
pub struct Controller {
    pub(super) inner: ControllerBox,
    pub(super) name: String,
    /// Who sets the lights while it runs: its actions, or (its manifest needs
    /// [`plugin_api::needs::NETWORK_PROGRAMS`]) the network's own programs.
    pub(super) signals: SignalControl,
}

fn lift<T>(r: RResult<T, PluginError>) -> Result<T, PluginError> {
    r.into_result()
}

impl Controller {
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn signal_control(&self) -> SignalControl {
        self.signals
    }
    pub fn start_episode(&mut self, seed: u64) -> Result<(), PluginError> {
        lift(self.inner.start_episode(seed))
    }
    pub fn act(&mut self, obs: &Observation, mode: ActMode) -> Result<Vec<u32>, PluginError> {
        lift(self.inner.act(obs, mode)).map(|v| v.into_vec())
    }
    pub fn observe(&mut self, rewards: &[f32], next: &Observation, done: bool) -> Result<(), PluginError> {
        lift(self.inner.observe(RSlice::from_slice(rewards), next, done))
    }
    pub fn end_window(&mut self) -> Result<UpdateReport, PluginError> {
        lift(self.inner.end_window())
    }
    pub fn save(&self) -> Result<Vec<u8>, PluginError> {
        lift(self.inner.save()).map(|v| v.into_vec())
    }
    pub fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        lift(self.inner.load(RSlice::from_slice(bytes)))
    }
    pub fn set_frozen(&mut self, frozen: bool) -> Result<(), PluginError> {
        lift(self.inner.set_frozen(frozen))
    }
    /// A training phase starts or resumes; plugins built before ABI 0.2.2 ignore it.
    pub fn start_training(&mut self, plan: &TrainingPlan) -> Result<(), PluginError> {
        lift(self.inner.start_training(plan))
    }
    /// `--envs N`: one episode seed per environment.
    pub fn start_episodes(&mut self, seeds: &[u64]) -> Result<(), PluginError> {
        lift(self.inner.start_episodes(RSlice::from_slice(seeds)))
    }
    /// One action list per environment, cut by each observation's agent count.
    pub fn act_batch(&mut self, obs: &[Observation], mode: ActMode) -> Result<Vec<Vec<u32>>, PluginError> {
        let flat = lift(self.inner.act_batch(RSlice::from_slice(obs), mode))?.into_vec();
        let want: usize = obs.iter().map(Observation::n_agents).sum();
        if flat.len() != want {
            return Err(PluginError::other(format!(
                "{} actions for {want} agents in {} environments",
                flat.len(),
                obs.len()
            )));
        }
        let mut out = Vec::with_capacity(obs.len());
        let mut at = 0;
        for o in obs {
            out.push(flat[at..at + o.n_agents()].to_vec());
            at += o.n_agents();
        }
        Ok(out)
    }
    pub fn observe_batch(&mut self, rewards: &[Vec<f32>], next: &[Observation], done: bool) -> Result<(), PluginError> {
        let flat: Vec<f32> = rewards.iter().flatten().copied().collect();
        lift(self.inner.observe_batch(RSlice::from_slice(&flat), RSlice::from_slice(next), done))
    }
}
