//! The evaluation in worker processes: every missing (entry, group, rollout) episode spread
//! over them; each group aggregated from its rollouts in rollout order as soon as the last one
//! arrives, so the results are those of the local evaluation.
use anyhow::Result;

use super::{Evaluation, Progress};
use crate::env::{EpisodeStats, SecondRecord, TrafficEnv};
use crate::eval::{aggregate, eval_plan, EvalObserver};
use crate::rollout::decisions_per_window;
use crate::worker::pool::{self, EpisodeTask, TaskOutcome};
use crate::worker::protocol::{ControllerSource, PlanData, ScenarioSource};

pub(super) fn run(
    env: &TrafficEnv,
    e: &Evaluation,
    source: &ScenarioSource,
    progress: &mut Progress,
    observer: &mut dyn EvalObserver,
) -> Result<()> {
    let names: Vec<String> = env.scenario().evaluation_groups().map(|g| g.name.clone()).collect();
    let n_train = env.scenario().training_groups.len();
    let rollouts = e.budget.rollouts as usize;
    let sources: Vec<ControllerSource> = progress.entries.iter().map(|x| x.source(e.seed)).collect();
    let missing = progress.missing();
    let mut tasks = Vec::new();
    for &(i, g) in &missing {
        for r in 0..e.budget.rollouts {
            tasks.push(EpisodeTask {
                controller: i,
                plan: PlanData::from(&eval_plan(e.seed, g, r, e.budget)),
                horizon_s: e.budget.horizon_s,
                label: format!(
                    "evaluating `{}`, group {} {}, rollout {}",
                    progress.entries[i].label,
                    g + 1,
                    names[g],
                    r + 1
                ),
            });
        }
    }
    if tasks.is_empty() {
        return Ok(());
    }
    let per_episode = decisions_per_window() * e.budget.windows() as u64;
    observer.start("evaluation", tasks.len() as u64 * per_episode);
    let mut left = vec![rollouts; missing.len()];
    let mut finished: Vec<Option<(Vec<SecondRecord>, EpisodeStats)>> = vec![None; tasks.len()];
    let mut worker_rss = vec![f64::NAN; tasks.len()];
    let mut error: Option<anyhow::Error> = None;
    pool::run_episodes(&e.workers, e.workers.workers, source, &sources, &tasks, &mut |t, outcome| {
        let k = t / rollouts;
        let (i, g) = missing[k];
        match outcome {
            TaskOutcome::Done(r) => {
                for _ in 0..per_episode {
                    observer.decision();
                }
                progress.wall_s[i] += r.wall_s;
                finished[t] = Some((r.seconds.clone(), r.stats.clone()));
                worker_rss[t] = r.rss_mb;
                left[k] -= 1;
                if left[k] == 0 && progress.failed[i].is_none() {
                    let first = k * rollouts;
                    let group: Vec<_> = finished[first..first + rollouts].iter().flatten().cloned().collect();
                    let result = aggregate(g + 1, &names[g], g >= n_train, &group);
                    let rss = worker_rss[first..first + rollouts].iter().copied().fold(f64::NAN, f64::max);
                    if let Err(err) = progress.finished(i, g, result, Some(rss), observer) {
                        error.get_or_insert(err);
                    }
                }
            }
            TaskOutcome::Failed(message) => {
                if let Err(err) = progress.fail(i, message.clone()) {
                    error.get_or_insert(err);
                }
            }
            TaskOutcome::Skipped => {}
        }
    })?;
    observer.finish();
    match error {
        Some(err) => Err(err),
        None => Ok(()),
    }
}
