//! The one episode loop: windows of demand, a decision every 5 s, the controller in the loop,
//! for one environment or N side by side (`--envs`).
use plugin_api::{ActMode, Observation, PluginError, UpdateReport};

pub use crate::demand::WindowDemand;
use crate::env::{EnvError, EpisodeStats, SecondRecord, TrafficEnv, WindowSummary, DECISION_S, WINDOW_S};
use crate::plugin::Controller;
use crate::venv::{Envs, EnvsError};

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
    #[error(transparent)]
    Envs(#[from] EnvsError),
}

/// Chooses the demand of each window from how the windows before it went: the CB-WCE's place in
/// the episode loop.
pub trait WindowHook {
    /// Called for environment `env` before window `w`, and once more with `w` = number of
    /// windows after the last one. `summary` covers window w − 1 (for w = 0: the empty network
    /// at t = 0) and `obs` is the controller's current observation of that environment. Returns
    /// window w's demand (`None`: the plan's).
    fn window(
        &mut self,
        env: usize,
        w: usize,
        summary: &WindowSummary,
        obs: &Observation,
    ) -> anyhow::Result<Option<WindowDemand>>;
}

#[derive(Debug, Clone)]
pub struct EpisodeOutcome {
    pub seconds: Vec<SecondRecord>,
    pub stats: EpisodeStats,
    /// Mean over decisions and agents of the local reward.
    pub mean_reward: f64,
    pub decisions: u64,
    pub updates: Vec<UpdateReport>,
    /// Wall seconds spent inside the controller's calls (act, observe, end_window); with N
    /// environments, the round's total divided by N.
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
    hook: Option<&mut dyn WindowHook>,
    on_decision: impl FnMut(),
) -> Result<EpisodeOutcome, RunError> {
    let mut envs = Envs::Local(env);
    let mut out = run_round(&mut envs, controller, std::slice::from_ref(plan), hook, on_decision)?;
    Ok(out.remove(0))
}

/// Runs one episode in each environment of `envs` (plan i in environment i), all in step: the
/// controller acts for all of them at every decision (batch calls when there are several) and
/// ends each window once, after all of them.
pub fn run_round(
    envs: &mut Envs,
    controller: &mut Controller,
    plans: &[EpisodePlan],
    mut hook: Option<&mut dyn WindowHook>,
    mut on_decision: impl FnMut(),
) -> Result<Vec<EpisodeOutcome>, RunError> {
    let n = envs.len();
    assert_eq!(plans.len(), n, "one plan per environment");
    let one = n == 1;
    let mode = plans[0].mode;
    let windows = plans[0].windows.len();
    let mut obs = envs.reset(&plans.iter().map(|p| p.sumo_seed).collect::<Vec<_>>(), controller.signal_control())?;
    let mut summaries = envs.take_windows()?;
    let mut in_controller = std::time::Duration::ZERO;
    let t = std::time::Instant::now();
    if one {
        controller.start_episode(plans[0].plugin_seed)?;
    } else {
        controller.start_episodes(&plans.iter().map(|p| p.plugin_seed).collect::<Vec<_>>())?;
    }
    in_controller += t.elapsed();
    let per_window = decisions_per_window();
    let mut reward_sum = vec![0.0f64; n];
    let (mut reward_n, mut decisions) = (vec![0u64; n], 0u64);
    let mut updates = Vec::new();
    let mut window_log: Vec<Vec<WindowSummary>> = vec![Vec::with_capacity(windows); n];
    for w in 0..windows {
        let mut demands = Vec::with_capacity(n);
        for (i, plan) in plans.iter().enumerate() {
            let (planned, seed) = &plan.windows[w];
            let chosen = match hook.as_deref_mut() {
                Some(h) => h.window(i, w, &summaries[i], &obs[i]).map_err(RunError::Hook)?,
                None => None,
            };
            demands.push((chosen.unwrap_or_else(|| planned.clone()), *seed));
        }
        envs.insert_windows(&demands)?;
        for d in 0..per_window {
            let t = std::time::Instant::now();
            let actions = if one { vec![controller.act(&obs[0], mode)?] } else { controller.act_batch(&obs, mode)? };
            in_controller += t.elapsed();
            let outs = envs.step(&actions)?;
            let done = w + 1 == windows && d + 1 == per_window;
            for (i, o) in outs.iter().enumerate() {
                reward_sum[i] += o.rewards.iter().map(|r| f64::from(*r)).sum::<f64>();
                reward_n[i] += o.rewards.len() as u64;
            }
            let (rewards, next): (Vec<Vec<f32>>, Vec<Observation>) =
                outs.into_iter().map(|o| (o.rewards, o.observation)).unzip();
            let t = std::time::Instant::now();
            if one {
                controller.observe(&rewards[0], &next[0], done)?;
            } else {
                controller.observe_batch(&rewards, &next, done)?;
            }
            in_controller += t.elapsed();
            decisions += 1;
            obs = next;
            on_decision();
        }
        let t = std::time::Instant::now();
        updates.push(controller.end_window()?);
        in_controller += t.elapsed();
        summaries = envs.take_windows()?;
        for (log, s) in window_log.iter_mut().zip(&summaries) {
            log.push(s.clone());
        }
    }
    if let Some(h) = hook {
        for i in 0..n {
            h.window(i, windows, &summaries[i], &obs[i]).map_err(RunError::Hook)?;
        }
    }
    let finished = envs.finish()?;
    let controller_s = in_controller.as_secs_f64() / n as f64;
    Ok(finished
        .into_iter()
        .zip(window_log)
        .enumerate()
        .map(|(i, ((stats, seconds), windows))| EpisodeOutcome {
            seconds,
            stats,
            mean_reward: if reward_n[i] > 0 { reward_sum[i] / reward_n[i] as f64 } else { 0.0 },
            decisions,
            updates: updates.clone(),
            controller_s,
            windows,
        })
        .collect())
}
