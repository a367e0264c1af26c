//! The evaluation in this process: every missing (entry, group), one after another.
use anyhow::Result;
use std::time::Instant;

use super::{Evaluation, Progress};
use crate::env::TrafficEnv;
use crate::eval::{evaluate_group, EvalObserver};
use crate::plugin::Controller;
use crate::rollout::decisions_per_window;

pub(super) fn run(
    env: &mut TrafficEnv,
    mut live: Vec<Controller>,
    e: &Evaluation,
    progress: &mut Progress,
    observer: &mut dyn EvalObserver,
) -> Result<()> {
    let per_episode = decisions_per_window() * e.budget.windows() as u64;
    let missing = progress.missing();
    for (i, controller) in live.iter_mut().enumerate() {
        let groups: Vec<usize> = missing.iter().filter(|(x, _)| *x == i).map(|(_, g)| *g).collect();
        if groups.is_empty() {
            continue;
        }
        let label = progress.entries[i].label.clone();
        observer.start(&label, groups.len() as u64 * u64::from(e.budget.rollouts) * per_episode);
        let started = Instant::now();
        for g in groups {
            match evaluate_group(env, controller, e.seed, e.budget, g, observer) {
                Ok(result) => progress.finished(i, g, result, None, observer)?,
                Err(err) => {
                    progress.fail(i, format!("evaluating `{label}`, group {}: {err:#}", g + 1))?;
                    break;
                }
            }
        }
        observer.finish();
        progress.wall_s[i] += started.elapsed().as_secs_f64();
    }
    Ok(())
}
