//! The controller role: one plugin instance drives every agent of the network.
//!
//! Plugin authors implement the plain Rust traits [`Controller`] and [`ControllerPlugin`];
//! [`crate::export_controller!`] wraps them in [`Guarded`], which implements the ABI trait
//! [`ControllerAbi`] and turns every panic into a [`PluginError`] naming the plugin.
use abi_stable::sabi_trait;
use abi_stable::std_types::{RBox, RErr, ROk, RResult, RSlice, RString, RVec};
use abi_stable::StableAbi;
use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::guard::{panic_error, Guarded};
use crate::{EnvSpec, Manifest, ManifestAbi_Ref, Observation, PluginError};

/// Whether an action is for learning (explore, record) or for evaluation.
#[repr(u8)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActMode {
    Train,
    Eval,
}

/// A named number a controller reports after an update, e.g. `loss/policy`.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq)]
pub struct Stat {
    pub name: RString,
    pub value: f64,
}

/// What an update did.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq, Default)]
pub struct UpdateReport {
    /// Whether parameters changed.
    pub updated: bool,
    pub stats: RVec<Stat>,
}

impl UpdateReport {
    /// Each statistic's mean over the reports that updated, in order of first appearance (a
    /// helper compiled into each side, not part of the boundary).
    pub fn mean_stats(reports: &[UpdateReport]) -> Vec<(String, f64)> {
        let mut acc: Vec<(String, f64, u32)> = Vec::new();
        for s in reports.iter().filter(|u| u.updated).flat_map(|u| u.stats.iter()) {
            match acc.iter_mut().find(|(n, _, _)| n == s.name.as_str()) {
                Some(e) => {
                    e.1 += s.value;
                    e.2 += 1;
                }
                None => acc.push((s.name.to_string(), s.value, 1)),
            }
        }
        acc.into_iter().map(|(n, v, c)| (n, v / f64::from(c))).collect()
    }
}

/// What a training phase (Phase I, Phase III, the ablation) will take, told to a learning
/// controller when the phase starts and again when an interrupted phase resumes, after
/// `load`. For schedules the authors define as a fraction of training, such as IQL-LR's
/// ε over `epsilon_ratio` of `total_step`.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrainingPlan {
    /// Training decisions the phase still takes: one per decision per environment, summed over
    /// environments (the counter `act` in `ActMode::Train` advances).
    pub remaining_decisions: u64,
    /// Decisions the whole phase takes, from its first episode to its last.
    pub phase_decisions: u64,
    /// Episodes the whole phase runs.
    pub phase_episodes: u64,
}

/// The controller an author writes. Only `act` is required.
///
/// Call order per episode: `start_episode`, then per decision `act` → `observe`, and
/// `end_window` after the last decision of every demand window.
pub trait Controller: Send + 'static {
    /// A new episode begins; `seed` is this episode's stream for the plugin's own sampling.
    fn start_episode(&mut self, seed: u64) -> Result<(), PluginError> {
        let _ = seed;
        Ok(())
    }
    /// One action per agent, in `EnvSpec::agents` order, each below that agent's action count.
    fn act(&mut self, obs: &Observation, mode: ActMode) -> Result<Vec<u32>, PluginError>;
    /// Local rewards of the step just taken (one per agent), the observation after it, and
    /// whether the episode ended.
    fn observe(&mut self, rewards: &[f32], next: &Observation, done: bool) -> Result<(), PluginError> {
        let _ = (rewards, next, done);
        Ok(())
    }
    /// A demand window ended: a learning controller updates here (unless frozen).
    fn end_window(&mut self) -> Result<UpdateReport, PluginError> {
        Ok(UpdateReport::default())
    }
    /// Everything needed to resume: parameters, optimiser state, counters.
    fn save(&self) -> Result<Vec<u8>, PluginError> {
        Ok(Vec::new())
    }
    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        let _ = bytes;
        Ok(())
    }
    /// A frozen controller acts but never updates (Phase II).
    fn set_frozen(&mut self, frozen: bool) {
        let _ = frozen;
    }
    /// A training phase starts or resumes (after `load` on a resume) and will take
    /// `plan.remaining_decisions` more training decisions. Not called for frozen phases, nor by
    /// hosts before ABI 0.2.2.
    fn start_training(&mut self, plan: &TrainingPlan) -> Result<(), PluginError> {
        let _ = plan;
        Ok(())
    }

    /// `--envs N`: N environments run side by side and every call below covers all of them, in
    /// environment order; `end_window` then follows the window ends of all N and updates on all
    /// N windows' data. Declare how many you drive in `Manifest::max_envs`; the defaults drive
    /// one, through the methods above.
    fn start_episodes(&mut self, seeds: &[u64]) -> Result<(), PluginError> {
        match seeds {
            [seed] => self.start_episode(*seed),
            _ => Err(one_environment(seeds.len())),
        }
    }
    /// One action list per environment.
    fn act_batch(&mut self, obs: &[Observation], mode: ActMode) -> Result<Vec<Vec<u32>>, PluginError> {
        match obs {
            [o] => Ok(vec![self.act(o, mode)?]),
            _ => Err(one_environment(obs.len())),
        }
    }
    /// Per environment: its rewards and next observation; `done` is the same for all.
    fn observe_batch(&mut self, rewards: &[&[f32]], next: &[Observation], done: bool) -> Result<(), PluginError> {
        match (rewards, next) {
            ([r], [n]) => self.observe(r, n, done),
            _ => Err(one_environment(next.len())),
        }
    }
}

fn one_environment(n: usize) -> PluginError {
    PluginError::incompatible(format!("this controller drives one environment at a time, not {n} (--envs)"))
}

/// How the host creates a controller and learns about it.
pub trait ControllerPlugin: Controller + Sized {
    fn manifest() -> Manifest;
    /// `config` is TOML (empty for all defaults); `seed` derives from the run's master seed.
    fn create(spec: &EnvSpec, config: &str, seed: u64) -> Result<Self, PluginError>;
}

/// The controller as it crosses the boundary. Methods are only ever appended, after the
/// `last_prefix_field`, so plugins built against an older 0.1.x keep loading.
#[sabi_trait]
pub trait ControllerAbi: Send {
    fn start_episode(&mut self, seed: u64) -> RResult<(), PluginError>;
    fn act(&mut self, obs: &Observation, mode: ActMode) -> RResult<RVec<u32>, PluginError>;
    fn observe(&mut self, rewards: RSlice<'_, f32>, next: &Observation, done: bool) -> RResult<(), PluginError>;
    fn end_window(&mut self) -> RResult<UpdateReport, PluginError>;
    fn save(&self) -> RResult<RVec<u8>, PluginError>;
    fn load(&mut self, bytes: RSlice<'_, u8>) -> RResult<(), PluginError>;
    #[sabi(last_prefix_field)]
    fn set_frozen(&mut self, frozen: bool) -> RResult<(), PluginError>;

    // Appended in ABI 0.2.1 (`--envs`). The default bodies answer for plugins built before:
    // they drive one environment.
    fn start_episodes(&mut self, seeds: RSlice<'_, u64>) -> RResult<(), PluginError> {
        RErr(one_environment(seeds.len()))
    }
    /// Actions of every environment, back to back.
    fn act_batch(&mut self, obs: RSlice<'_, Observation>, mode: ActMode) -> RResult<RVec<u32>, PluginError> {
        let _ = mode;
        RErr(one_environment(obs.len()))
    }
    /// `rewards`: every environment's, back to back, in the order of `next`.
    fn observe_batch(
        &mut self,
        rewards: RSlice<'_, f32>,
        next: RSlice<'_, Observation>,
        done: bool,
    ) -> RResult<(), PluginError> {
        let _ = (rewards, done);
        RErr(one_environment(next.len()))
    }

    // Appended in ABI 0.2.2. Plugins built before ignore the plan.
    fn start_training(&mut self, plan: &TrainingPlan) -> RResult<(), PluginError> {
        let _ = plan;
        ROk(())
    }
}

/// A boxed controller trait object, as the host holds it.
pub type ControllerBox = ControllerAbi_TO<'static, RBox<()>>;

impl<C: Controller> ControllerAbi for Guarded<C> {
    fn start_episode(&mut self, seed: u64) -> RResult<(), PluginError> {
        self.call_mut(|c| c.start_episode(seed))
    }
    fn act(&mut self, obs: &Observation, mode: ActMode) -> RResult<RVec<u32>, PluginError> {
        self.call_mut(|c| c.act(obs, mode).map(RVec::from))
    }
    fn observe(&mut self, rewards: RSlice<'_, f32>, next: &Observation, done: bool) -> RResult<(), PluginError> {
        self.call_mut(|c| c.observe(rewards.as_slice(), next, done))
    }
    fn end_window(&mut self) -> RResult<UpdateReport, PluginError> {
        self.call_mut(|c| c.end_window())
    }
    fn save(&self) -> RResult<RVec<u8>, PluginError> {
        self.call_ref(|c| c.save().map(RVec::from))
    }
    fn load(&mut self, bytes: RSlice<'_, u8>) -> RResult<(), PluginError> {
        self.call_mut(|c| c.load(bytes.as_slice()))
    }
    fn set_frozen(&mut self, frozen: bool) -> RResult<(), PluginError> {
        self.call_mut(|c| {
            c.set_frozen(frozen);
            Ok(())
        })
    }
    fn start_episodes(&mut self, seeds: RSlice<'_, u64>) -> RResult<(), PluginError> {
        self.call_mut(|c| c.start_episodes(seeds.as_slice()))
    }
    fn act_batch(&mut self, obs: RSlice<'_, Observation>, mode: ActMode) -> RResult<RVec<u32>, PluginError> {
        self.call_mut(|c| {
            let all = c.act_batch(obs.as_slice(), mode)?;
            if all.len() != obs.len() {
                return Err(PluginError::other(format!("{} action lists for {} environments", all.len(), obs.len())));
            }
            Ok(all.into_iter().flatten().collect())
        })
    }
    fn observe_batch(
        &mut self,
        rewards: RSlice<'_, f32>,
        next: RSlice<'_, Observation>,
        done: bool,
    ) -> RResult<(), PluginError> {
        self.call_mut(|c| {
            let mut split = Vec::with_capacity(next.len());
            let mut at = 0;
            for o in next.iter() {
                let n = o.n_agents();
                let r = rewards.as_slice().get(at..at + n).ok_or_else(|| {
                    PluginError::other(format!("{} rewards for {} environments", rewards.len(), next.len()))
                })?;
                split.push(r);
                at += n;
            }
            c.observe_batch(&split, next.as_slice(), done)
        })
    }
    fn start_training(&mut self, plan: &TrainingPlan) -> RResult<(), PluginError> {
        self.call_mut(|c| c.start_training(plan))
    }
}

/// Creates a guarded controller; what `export_controller!` exports as the constructor.
pub extern "C" fn new_controller<T: ControllerPlugin>(
    spec: &EnvSpec,
    config: abi_stable::std_types::RStr<'_>,
    seed: u64,
) -> RResult<ControllerBox, PluginError> {
    let name = match catch_unwind(T::manifest) {
        Ok(m) => m.name,
        Err(p) => return RErr(panic_error("<unknown>", p)),
    };
    match catch_unwind(AssertUnwindSafe(|| T::create(spec, config.as_str(), seed))) {
        Ok(Ok(c)) => ROk(ControllerAbi_TO::from_value(Guarded::new(c, name), abi_stable::sabi_trait::TD_Opaque)),
        Ok(Err(mut e)) => {
            e.plugin = name.into();
            RErr(e)
        }
        Err(p) => RErr(panic_error(&name, p)),
    }
}

/// The manifest accessor `export_controller!` exports.
pub extern "C" fn manifest_of<T: ControllerPlugin>() -> RResult<ManifestAbi_Ref, PluginError> {
    match catch_unwind(T::manifest) {
        Ok(m) => ROk(m.to_abi()),
        Err(p) => RErr(panic_error("<unknown>", p)),
    }
}
