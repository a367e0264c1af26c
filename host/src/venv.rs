//! The environments one episode loop drives: one in this process, or N in worker processes
//! (`--envs N`), stepped together. Every call covers all of them, in environment order; with
//! workers, the requests go out to all before the answers are collected, so the simulations run
//! side by side.
use plugin_api::Observation;

use crate::demand::WindowDemand;
use crate::env::{EnvError, EpisodeStats, SecondRecord, SignalControl, StepOutcome, TrafficEnv, WindowSummary};
use crate::worker::client::{Fleet, WorkerError};
use crate::worker::protocol::{Request, Response, ScenarioSource};
use crate::worker::WorkerOptions;

#[derive(Debug, thiserror::Error)]
pub enum EnvsError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("environment {env}: {cause}")]
    Worker { env: usize, cause: WorkerError },
}

pub enum Envs<'a> {
    Local(&'a mut TrafficEnv),
    /// One worker per environment.
    Remote(Fleet),
}

impl<'a> Envs<'a> {
    /// `n` environments: this process's own for one, `n` workers building `source` otherwise.
    pub fn new(
        local: &'a mut TrafficEnv,
        n: usize,
        source: &ScenarioSource,
        options: &WorkerOptions,
    ) -> Result<Self, EnvsError> {
        if n <= 1 {
            return Ok(Envs::Local(local));
        }
        let mut fleet = Fleet::new(n, options.timeout);
        for slot in 0..n {
            fleet.spawn(slot).map_err(|cause| EnvsError::Worker { env: slot, cause })?;
        }
        for slot in 0..n {
            fleet.send(slot, &Request::Open(source.clone())).map_err(|cause| EnvsError::Worker { env: slot, cause })?;
        }
        let mut envs = Envs::Remote(fleet);
        envs.collect(|r| matches!(r, Response::Done).then_some(()))?;
        Ok(envs)
    }

    pub fn len(&self) -> usize {
        match self {
            Envs::Local(_) => 1,
            Envs::Remote(f) => f.workers.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sends `req(i)` to every worker, then collects every answer through `take`.
    fn broadcast<T>(
        &mut self,
        req: impl Fn(usize) -> Request,
        take: impl Fn(Response) -> Option<T>,
    ) -> Result<Vec<T>, EnvsError> {
        let Envs::Remote(fleet) = self else { unreachable!("broadcast is for workers") };
        for slot in 0..fleet.workers.len() {
            fleet.send(slot, &req(slot)).map_err(|cause| EnvsError::Worker { env: slot, cause })?;
        }
        self.collect(take)
    }

    fn collect<T>(&mut self, take: impl Fn(Response) -> Option<T>) -> Result<Vec<T>, EnvsError> {
        let Envs::Remote(fleet) = self else { unreachable!("collect is for workers") };
        let mut out = Vec::with_capacity(fleet.workers.len());
        for slot in 0..fleet.workers.len() {
            let r = fleet.wait(slot).map_err(|cause| EnvsError::Worker { env: slot, cause })?;
            let what = format!("{r:?}");
            let v = take(r).ok_or_else(|| EnvsError::Worker {
                env: slot,
                cause: WorkerError::Failed { message: format!("unexpected answer {}", &what[..what.len().min(80)]) },
            })?;
            out.push(v);
        }
        Ok(out)
    }

    /// Starts an episode in each environment, environment i with SUMO seed `seeds[i]` and its
    /// lights set by `signals`.
    pub fn reset(&mut self, seeds: &[u32], signals: SignalControl) -> Result<Vec<Observation>, EnvsError> {
        match self {
            Envs::Local(env) => {
                env.set_signal_control(signals);
                Ok(vec![env.reset(seeds[0])?])
            }
            Envs::Remote(_) => self.broadcast(
                |i| Request::Reset { sumo_seed: seeds[i], signals },
                |r| match r {
                    Response::Observation(o) => Some(o.into()),
                    _ => None,
                },
            ),
        }
    }

    pub fn take_windows(&mut self) -> Result<Vec<WindowSummary>, EnvsError> {
        match self {
            Envs::Local(env) => Ok(vec![env.take_window()?]),
            Envs::Remote(_) => self.broadcast(
                |_| Request::TakeWindow,
                |r| match r {
                    Response::Window(w) => Some(w),
                    _ => None,
                },
            ),
        }
    }

    pub fn insert_windows(&mut self, demands: &[(WindowDemand, u64)]) -> Result<(), EnvsError> {
        match self {
            Envs::Local(env) => Ok(env.insert_window(&demands[0].0, demands[0].1)?),
            Envs::Remote(_) => self
                .broadcast(
                    |i| Request::Window { demand: demands[i].0.clone(), seed: demands[i].1 },
                    |r| matches!(r, Response::Done).then_some(()),
                )
                .map(|_| ()),
        }
    }

    pub fn step(&mut self, actions: &[Vec<u32>]) -> Result<Vec<StepOutcome>, EnvsError> {
        match self {
            Envs::Local(env) => Ok(vec![env.step(&actions[0])?]),
            Envs::Remote(_) => self.broadcast(
                |i| Request::Step { actions: actions[i].clone() },
                |r| match r {
                    Response::Step { rewards, observation } => {
                        Some(StepOutcome { rewards, observation: observation.into() })
                    }
                    _ => None,
                },
            ),
        }
    }

    /// Ends every episode: SUMO's trip statistics and the per-second records.
    pub fn finish(&mut self) -> Result<Vec<(EpisodeStats, Vec<SecondRecord>)>, EnvsError> {
        match self {
            Envs::Local(env) => {
                let stats = env.finish()?;
                Ok(vec![(stats, env.seconds().to_vec())])
            }
            Envs::Remote(_) => self.broadcast(
                |_| Request::Finish,
                |r| match r {
                    Response::Finished { stats, seconds } => Some((stats, seconds)),
                    _ => None,
                },
            ),
        }
    }
}
