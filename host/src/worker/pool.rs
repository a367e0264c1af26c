//! Whole episodes spread over worker processes (evaluation). Each worker builds the environment
//! and, on first use, each controller exactly as the leader would, so an episode's result
//! depends only on its plan, never on which worker ran it or what it ran before. A worker that
//! dies or stops answering is replaced and its episode rerun; an episode that fails the same way
//! twice, or fails inside the worker (a SUMO or plugin error), ends the run with its message.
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

/// Runs `tasks` on `workers` processes; `done(i, result)` is called as each finishes (in any
/// order); the results come back in task order.
pub fn run_episodes(
    options: &WorkerOptions,
    workers: usize,
    scenario: &ScenarioSource,
    controllers: &[ControllerSource],
    tasks: &[EpisodeTask],
    done: &mut dyn FnMut(usize, &EpisodeResult),
) -> Result<Vec<EpisodeResult>> {
    let n = workers.clamp(1, tasks.len().max(1));
    let mut fleet = Fleet::new(n, options.timeout);
    let mut loaded: Vec<HashSet<usize>> = vec![HashSet::new(); n];
    let mut running: Vec<Option<usize>> = vec![None; n];
    let mut queue: VecDeque<usize> = (0..tasks.len()).collect();
    let mut attempts = vec![0u32; tasks.len()];
    let mut results: Vec<Option<EpisodeResult>> = vec![None; tasks.len()];
    let mut finished = 0;
    let start = |fleet: &mut Fleet, slot: usize| -> Result<()> {
        fleet.spawn(slot)?;
        expect_done(fleet.call(slot, &Request::Open(scenario.clone()))?)
    };
    for slot in 0..n {
        start(&mut fleet, slot)?;
    }
    // What to do about a worker that died or hung while running `task`.
    let lost = |fleet: &mut Fleet,
                loaded: &mut Vec<HashSet<usize>>,
                queue: &mut VecDeque<usize>,
                attempts: &mut [u32],
                slot: usize,
                task: usize,
                e: WorkerError|
     -> Result<()> {
        attempts[task] += 1;
        if attempts[task] >= ATTEMPTS {
            bail!("{}: {e} (ran it {} times)", tasks[task].label, attempts[task]);
        }
        eprintln!("{}: {e}; running it again on a new worker", tasks[task].label);
        loaded[slot].clear();
        queue.push_front(task);
        start(fleet, slot)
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
                    Err(WorkerError::Failed { message }) => bail!("{}: {message}", task.label),
                    Err(e) => {
                        lost(&mut fleet, &mut loaded, &mut queue, &mut attempts, slot, t, e)?;
                        continue;
                    }
                }
                loaded[slot].insert(task.controller);
            }
            let req =
                Request::Episode { controller: task.controller, plan: task.plan.clone(), horizon_s: task.horizon_s };
            match fleet.send(slot, &req) {
                Ok(()) => running[slot] = Some(t),
                Err(e) => lost(&mut fleet, &mut loaded, &mut queue, &mut attempts, slot, t, e)?,
            }
        }
        if running.iter().all(Option::is_none) {
            // Every assignment failed over to a new worker: assign again.
            continue;
        }
        let (slot, answer) = fleet.next_answer()?;
        let Some(t) = running[slot].take() else { bail!("worker {slot} answered without a request") };
        match answer {
            Ok(Response::Episode { seconds, stats, controller_s, wall_s, rss_mb }) => {
                let r = EpisodeResult { seconds, stats, controller_s, wall_s, rss_mb };
                done(t, &r);
                results[t] = Some(r);
                finished += 1;
            }
            Ok(other) => bail!("{}: worker {slot} answered {other:?}", tasks[t].label),
            Err(WorkerError::Failed { message }) => bail!("{}: {message}", tasks[t].label),
            Err(e) => lost(&mut fleet, &mut loaded, &mut queue, &mut attempts, slot, t, e)?,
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
