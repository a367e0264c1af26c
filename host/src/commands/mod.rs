//! The commands of the `host` binary: each resolves its arguments into a request (plugins
//! opened once, budget parsed, defaults applied) and calls the library; main prints the error.
pub mod attack;
pub mod beside;
pub mod evaluate;
pub mod networks;
pub mod new_plugin;
pub mod plugins;
pub mod progress;
pub mod record;
pub mod replay;
pub mod run;
pub mod sweep;
pub mod train;

use anyhow::{bail, Result};

use crate::{EvalBudgetArgs, LearnArgs, ParallelArgs, ScenarioArgs};
use host::phases::prepare::DEFAULT_NETWORK;
use host::phases::Budget;
use host::worker::protocol::ScenarioSource;
use host::worker::WorkerOptions;

/// The most rollouts per group and the longest horizon an evaluation may ask for.
pub const MAX_ROLLOUTS: u32 = 1000;
pub const MAX_HORIZON_S: u32 = 7 * 24 * 3600;

/// The named budget with `--rollouts` and `--horizon` applied.
pub fn budget(o: &EvalBudgetArgs) -> Result<Budget> {
    let mut b = Budget::parse(&o.budget)?;
    if let Some(r) = o.rollouts {
        b.eval.rollouts = check_rollouts(r)?;
    }
    if let Some(h) = o.horizon {
        b.eval.horizon_s = check_horizon(h)?;
    }
    Ok(b)
}

/// `--rollouts`, within its bounds.
pub fn check_rollouts(r: u32) -> Result<u32> {
    if r == 0 || r > MAX_ROLLOUTS {
        bail!("--rollouts {r} must be in 1..={MAX_ROLLOUTS}");
    }
    Ok(r)
}

/// `--horizon`: whole demand windows, at most a week.
pub fn check_horizon(h: u32) -> Result<u32> {
    if h == 0 || !h.is_multiple_of(600) || h > MAX_HORIZON_S {
        bail!("--horizon {h} must be a positive multiple of the 600 s demand window, at most {MAX_HORIZON_S} (a week)");
    }
    Ok(h)
}

/// `--workers` and `--worker-timeout`, for `tasks` episodes at most at once.
pub fn workers(p: &ParallelArgs, tasks: usize) -> Result<WorkerOptions> {
    if p.workers == Some(0) {
        bail!("--workers must be at least 1");
    }
    if p.worker_timeout == 0 {
        bail!("--worker-timeout must be at least 1 s");
    }
    let n = p.workers.unwrap_or_else(|| host::worker::default_workers().min(tasks.max(1)));
    Ok(WorkerOptions { workers: n, timeout: std::time::Duration::from_secs(p.worker_timeout) })
}

/// What a worker needs to build the same scenario as this command.
pub fn scenario_source(s: &ScenarioArgs, co2: bool) -> Result<ScenarioSource> {
    Ok(ScenarioSource {
        network: s.network.clone().unwrap_or_else(|| DEFAULT_NETWORK.into()),
        demand_dir: s.demand_dir.clone(),
        env_text: host::scenario::read_env_config(s.env_config.as_deref())?,
        trip_statistics: true,
        co2,
    })
}

/// `--step-timeout` as a duration.
pub fn step_timeout(l: &LearnArgs) -> Result<std::time::Duration> {
    if l.step_timeout == 0 {
        bail!("--step-timeout must be at least 1 s");
    }
    Ok(std::time::Duration::from_secs(l.step_timeout))
}
