//! Whole episodes spread over worker processes (evaluation). Each worker builds the environment
//! and, on first use, each controller exactly as the leader would, so an episode's result
//! depends only on its plan, never on which worker ran it or what it ran before. A worker that
//! dies or stops answering is replaced and its episode rerun; an episode that fails inside the
//! worker (a SUMO or plugin error), or loses its worker twice, fails its controller: that
//! controller's other episodes are skipped and the others go on.
use anyhow::{anyhow, bail, Result};
use std::collections::{HashSet, VecDeque};

use super::client::{Fleet, WorkerError};
use super::protocol::{ControllerSource, PlanData, Request, Response, ScenarioSource};
use super::WorkerOptions;
use crate::env::{EpisodeStats, SecondRecord};

/// Runs of one episode before the run gives up on it.
const ATTEMPTS: u32 = 2;

/// One episode to run: controller `controller` of the job on `plan`.
#[derive(Debug, Clone)]
pub struct EpisodeTask {
    pub controller: usize,
    pub plan: PlanData,
    pub horizon_s: u32,
    /// Names the episode in messages, e.g. "`ppo`, group 3 W_to_E, rollout 1".
    pub label: String,
}

/// What an episode gave.
#[derive(Debug, Clone)]
pub struct EpisodeResult {
    pub seconds: Vec<SecondRecord>,
    pub stats: EpisodeStats,
    pub controller_s: f64,
    /// Wall seconds the episode took in its worker, and the worker's resident memory after it.
    pub wall_s: f64,
    pub rss_mb: f64,
}

/// How a task ended.
#[derive(Debug, Clone)]
pub enum TaskOutcome {
    Done(EpisodeResult),
    /// It failed, with the message.
    Failed(String),
    /// An earlier task of the same controller failed.
    Skipped,
}

/// Runs `tasks` on `workers` processes; `done(i, outcome)` is called as each finishes or fails
/// (in any order); the outcomes come back in task order. Errs only when workers cannot be run.
pub fn run_episodes(
    options: &WorkerOptions,
    workers: usize,
    scenario: &ScenarioSource,
    controllers: &[ControllerSource],
    tasks: &[EpisodeTask],
    done: &mut dyn FnMut(usize, &TaskOutcome),
) -> Result<Vec<TaskOutcome>> {
    let n = workers.clamp(1, tasks.len().max(1));
    let mut fleet = Fleet::new(n, options.timeout);
    let mut loaded: Vec<HashSet<usize>> = vec![HashSet::new(); n];
    let mut running: Vec<Option<usize>> = vec![None; n];
    let mut queue: VecDeque<usize> = (0..tasks.len()).collect();
    let mut attempts = vec![0u32; tasks.len()];
    let mut results: Vec<Option<TaskOutcome>> = vec![None; tasks.len()];
    let mut finished = 0;
    let start = |fleet: &mut Fleet, slot: usize| -> Result<()> {
        fleet.spawn(slot)?;
        expect_done(fleet.call(slot, &Request::Open(scenario.clone()))?)
    };
    for slot in 0..n {
        start(&mut fleet, slot)?;
    }
    // A worker died or hung while running `task`: run it again on a new one, unless that was
    // its second try (then `Some(message)`: the task failed).
    let lost = |fleet: &mut Fleet,
                loaded: &mut Vec<HashSet<usize>>,
                queue: &mut VecDeque<usize>,
                attempts: &mut [u32],
                slot: usize,
                task: usize,
                e: WorkerError|
     -> Result<Option<String>> {
        attempts[task] += 1;
        loaded[slot].clear();
        start(fleet, slot)?;
        if attempts[task] >= ATTEMPTS {
            return Ok(Some(format!("{}: {e} (ran it {} times)", tasks[task].label, attempts[task])));
        }
        eprintln!("{}: {e}; running it again on a new worker", tasks[task].label);
        queue.push_front(task);
        Ok(None)
    };
    // Task `t` failed: it, and every queued task of its controller, are finished.
    let fail = |t: usize,
                message: String,
                results: &mut Vec<Option<TaskOutcome>>,
                queue: &mut VecDeque<usize>,
                finished: &mut usize,
                done: &mut dyn FnMut(usize, &TaskOutcome)| {
        let c = tasks[t].controller;
        let outcome = TaskOutcome::Failed(message);
        done(t, &outcome);
        results[t] = Some(outcome);
        *finished += 1;
        queue.retain(|&q| {
            if tasks[q].controller == c {
                results[q] = Some(TaskOutcome::Skipped);
                *finished += 1;
                false
            } else {
                true
            }
        });
    };
    while finished < tasks.len() {
        for slot in 0..n {
            if running[slot].is_some() {
                continue;
            }
            let Some(t) = queue.pop_front() else { break };
            let task = &tasks[t];
            if !loaded[slot].contains(&task.controller) {
                let req = Request::Controller { id: task.controller, source: controllers[task.controller].clone() };
                match fleet.call(slot, &req) {
                    Ok(r) => expect_done(r)?,
                    Err(WorkerError::Failed { message }) => {
                        fail(t, format!("{}: {message}", task.label), &mut results, &mut queue, &mut finished, done);
                        continue;
                    }
                    Err(e) => {
                        if let Some(m) = lost(&mut fleet, &mut loaded, &mut queue, &mut attempts, slot, t, e)? {
                            fail(t, m, &mut results, &mut queue, &mut finished, done);
                        }
                        continue;
                    }
                }
                loaded[slot].insert(task.controller);
            }
            let req =
                Request::Episode { controller: task.controller, plan: task.plan.clone(), horizon_s: task.horizon_s };
            match fleet.send(slot, &req) {
                Ok(()) => running[slot] = Some(t),
                Err(e) => {
                    if let Some(m) = lost(&mut fleet, &mut loaded, &mut queue, &mut attempts, slot, t, e)? {
                        fail(t, m, &mut results, &mut queue, &mut finished, done);
                    }
                }
            }
        }
        if running.iter().all(Option::is_none) {
            // Every assignment failed over to a new worker, or failed: assign again.
            continue;
        }
        let (slot, answer) = fleet.next_answer()?;
        let Some(t) = running[slot].take() else { bail!("worker {slot} answered without a request") };
        match answer {
            Ok(Response::Episode { seconds, stats, controller_s, wall_s, rss_mb }) => {
                let r = TaskOutcome::Done(EpisodeResult { seconds, stats, controller_s, wall_s, rss_mb });
                done(t, &r);
                results[t] = Some(r);
                finished += 1;
            }
            Ok(other) => bail!("{}: worker {slot} answered {other:?}", tasks[t].label),
            Err(WorkerError::Failed { message }) => {
                fail(t, format!("{}: {message}", tasks[t].label), &mut results, &mut queue, &mut finished, done)
            }
            Err(e) => {
                if let Some(m) = lost(&mut fleet, &mut loaded, &mut queue, &mut attempts, slot, t, e)? {
                    fail(t, m, &mut results, &mut queue, &mut finished, done);
                }
            }
        }
    }
    results.into_iter().enumerate().map(|(i, r)| r.ok_or_else(|| anyhow!("{}: no result", tasks[i].label))).collect()
}

fn expect_done(r: Response) -> Result<()> {
    match r {
        Response::Done => Ok(()),
        other => bail!("a worker answered {other:?} where it should have said Done"),
    }
}
