//! One episode: windows of demand, a decision every 5 s, the controller in the loop.
use plugin_api::{ActMode, Observation, PluginError, UpdateReport};

pub use crate::demand::WindowDemand;
use crate::env::{EnvError, EpisodeStats, SecondRecord, TrafficEnv, WindowSummary, DECISION_S, WINDOW_S};
use crate::plugin::Controller;

/// Everything that makes an episode reproducible.
#[derive(Debug, Clone)]
pub struct EpisodePlan {
    pub sumo_seed: u32,
    pub plugin_seed: u64,
    /// Demand of each window and the seed of its vehicle sampling.
    pub windows: Vec<(WindowDemand, u64)>,
    pub mode: ActMode,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Plugin(#[from] PluginError),
    /// The window hook (the estimator) failed.
    #[error("{0:#}")]
    Hook(anyhow::Error),
}

/// Chooses the demand of each window from how the windows before it went: the CB-WCE's place in
/// the episode loop.
pub trait WindowHook {
    /// Called before window `w`, and once more with `w` = number of windows after the last one.
    /// `summary` covers window w − 1 (for w = 0: the empty network at t = 0) and `obs` is the
    /// controllers' current observation. Returns window w's demand (`None`: the plan's).
    fn window(&mut self, w: usize, summary: &WindowSummary, obs: &Observation) -> anyhow::Result<Option<WindowDemand>>;
}

#[derive(Debug, Clone)]
pub struct EpisodeOutcome {
    pub seconds: Vec<SecondRecord>,
    pub stats: EpisodeStats,
    /// Mean over decisions and agents of the local reward.
    pub mean_reward: f64,
    pub decisions: u64,
    pub updates: Vec<UpdateReport>,
    /// Wall seconds spent inside the controller's calls (act, observe, end_window).
    pub controller_s: f64,
    /// The statistics of each window.
    pub windows: Vec<WindowSummary>,
}

/// Decisions per window.
pub fn decisions_per_window() -> u64 {
    (WINDOW_S as u64) / u64::from(DECISION_S)
}

/// Runs one episode; `on_decision` is called after every decision (progress bars).
pub fn run_episode(
    env: &mut TrafficEnv,
    controller: &mut Controller,
    plan: &EpisodePlan,
    on_decision: impl FnMut(),
) -> Result<EpisodeOutcome, RunError> {
    run_episode_with(env, controller, plan, None, on_decision)
}

/// Runs one episode whose window demands `hook` may choose.
pub fn run_episode_with(
    env: &mut TrafficEnv,
    controller: &mut Controller,
    plan: &EpisodePlan,
    mut hook: Option<&mut dyn WindowHook>,
    mut on_decision: impl FnMut(),
) -> Result<EpisodeOutcome, RunError> {
    let mut obs = env.reset(plan.sumo_seed)?;
    let mut summary = env.take_window()?;
    let mut summaries = Vec::with_capacity(plan.windows.len());
    controller.start_episode(plan.plugin_seed)?;
    let mut in_controller = std::time::Duration::ZERO;
    let per_window = decisions_per_window();
    let (mut reward_sum, mut reward_n, mut decisions) = (0.0f64, 0u64, 0u64);
    let mut updates = Vec::new();
    for (w, (demand, seed)) in plan.windows.iter().enumerate() {
        let chosen = match hook.as_deref_mut() {
            Some(h) => h.window(w, &summary, &obs).map_err(RunError::Hook)?,
            None => None,
        };
        env.insert_window(chosen.as_ref().unwrap_or(demand), *seed)?;
        for d in 0..per_window {
            let t = std::time::Instant::now();
            let actions = controller.act(&obs, plan.mode)?;
            in_controller += t.elapsed();
            let out = env.step(&actions)?;
            let done = w + 1 == plan.windows.len() && d + 1 == per_window;
            let t = std::time::Instant::now();
            controller.observe(&out.rewards, &out.observation, done)?;
            in_controller += t.elapsed();
            reward_sum += out.rewards.iter().map(|r| f64::from(*r)).sum::<f64>();
            reward_n += out.rewards.len() as u64;
            decisions += 1;
            obs = out.observation;
            on_decision();
        }
        let t = std::time::Instant::now();
        updates.push(controller.end_window()?);
        in_controller += t.elapsed();
        summary = env.take_window()?;
        summaries.push(summary.clone());
    }
    if let Some(h) = hook {
        h.window(plan.windows.len(), &summary, &obs).map_err(RunError::Hook)?;
    }
    let stats = env.finish()?;
    Ok(EpisodeOutcome {
        seconds: env.seconds().to_vec(),
        stats,
        mean_reward: if reward_n > 0 { reward_sum / reward_n as f64 } else { 0.0 },
        decisions,
        updates,
        controller_s: in_controller.as_secs_f64(),
        windows: summaries,
    })
}
