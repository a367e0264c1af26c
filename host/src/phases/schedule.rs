//! Who chooses each window's demand: the hook the episode loop calls at every window start.
//!
//! - [`Schedule::Fixed`] (Phase I): the plan's groups, one per window.
//! - [`Schedule::Estimator`] (Phases II, III): the CB-WCE samples a mixture from the window
//!   observation and records the finished window's tuple.
//! - [`Schedule::Uniform`] (the ablation): a mixture drawn uniformly from the simplex.
//!
//! Every schedule logs each finished window (its estimator reward and the weights that ran), so
//! every phase writes the same windows.csv.
use anyhow::{Context, Result};
use plugin_api::{EnvSpec, Observation};
use rand_chacha::ChaCha8Rng;

use crate::demand::DemandTable;
use crate::env::WindowSummary;
use crate::estimator::policy::{self, Sample};
use crate::estimator::{self, Estimator, EstimatorConfig, Transition};
use crate::rollout::{WindowDemand, WindowHook};

pub enum Schedule<'a> {
    Fixed(&'a [usize]),
    Estimator(&'a mut Estimator),
    Uniform,
}

/// One finished window, as the hook saw it.
#[derive(Debug, Clone)]
pub struct WindowLog {
    pub window: usize,
    pub reward: f64,
    pub waiting: f64,
    pub weights: Vec<f64>,
    pub mean_weights: Vec<f64>,
}

/// One environment's part of the hook: its own sampling stream, the window waiting for its
/// reward, and the log of its finished windows.
pub struct EnvSchedule {
    pub rng: ChaCha8Rng,
    pending: Option<(Vec<f32>, Sample, Vec<f64>)>,
    pub log: Vec<WindowLog>,
    /// The finished windows' tuples, when the estimator records by round.
    pub transitions: Vec<Transition>,
    /// The estimator's noise per window, when it is drawn ahead of the round
    /// (`noise = "episode"`, `antithetic`: docs/estimator.md).
    noise: Option<Vec<Vec<f64>>>,
}

impl EnvSchedule {
    pub fn new(rng: ChaCha8Rng) -> Self {
        EnvSchedule { rng, pending: None, log: Vec::new(), transitions: Vec::new(), noise: None }
    }
}

/// The window hook of one round of episodes (one per environment).
pub struct ScheduleHook<'a> {
    pub schedule: Schedule<'a>,
    pub config: &'a EstimatorConfig,
    pub spec: &'a EnvSpec,
    pub table: &'a DemandTable,
    /// Windows in the episode and training groups K (the length of a weight vector).
    pub windows: usize,
    pub k: usize,
    /// Per environment, in order.
    pub envs: Vec<EnvSchedule>,
    /// Time spent in the estimator's calls.
    pub busy: std::time::Duration,
}

impl<'a> ScheduleHook<'a> {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        schedule: Schedule<'a>,
        config: &'a EstimatorConfig,
        spec: &'a EnvSpec,
        table: &'a DemandTable,
        windows: usize,
        k: usize,
        rngs: Vec<ChaCha8Rng>,
    ) -> Self {
        let mut rngs = rngs;
        let noise = match &schedule {
            Schedule::Estimator(est) if config.draws_noise_ahead() => {
                Some(estimator::round_noise(config, windows, est.state.k, &mut rngs))
            }
            _ => None,
        };
        let mut envs: Vec<EnvSchedule> = rngs.into_iter().map(EnvSchedule::new).collect();
        for (env, n) in envs.iter_mut().zip(noise.into_iter().flatten()) {
            env.noise = Some(n);
        }
        ScheduleHook { schedule, config, spec, table, windows, k, envs, busy: std::time::Duration::ZERO }
    }

    fn choose(
        &mut self,
        env: usize,
        w: usize,
        summary: &WindowSummary,
        obs: &Observation,
    ) -> Result<Option<WindowDemand>> {
        let s = self.config.state(self.spec, summary, obs);
        let slot = &mut self.envs[env];
        if let Some((prev, sample, mean_w)) = slot.pending.take() {
            let reward = self.config.reward(summary);
            slot.log.push(WindowLog {
                window: w - 1,
                reward,
                waiting: summary.waiting_vehicle_s,
                weights: sample.weights.clone(),
                mean_weights: mean_w,
            });
            if let Schedule::Estimator(est) = &mut self.schedule {
                let t =
                    Transition { state: prev, sample, reward, window: w - 1, next_state: s.clone(), advantage: None };
                if est.records_by_round() {
                    slot.transitions.push(t);
                } else {
                    est.record(t);
                }
            }
        }
        if w >= self.windows {
            return Ok(None);
        }
        let (sample, mean_w, demand) = match &mut self.schedule {
            Schedule::Fixed(groups) => {
                let mut one_hot = vec![0.0; self.k];
                if let Some(x) = one_hot.get_mut(groups[w]) {
                    *x = 1.0;
                }
                let sample = Sample { action: one_hot.clone(), weights: one_hot.clone() };
                (sample, one_hot, None)
            }
            Schedule::Estimator(est) => {
                let (sample, mean_w) = match slot.noise.as_ref().and_then(|n| n.get(w)) {
                    Some(noise) => est.act_with_noise(&s, noise)?,
                    None => est.act(&s, &mut slot.rng)?,
                };
                let rates = self.table.mix(&sample.weights, w).context("mixing demand")?;
                (sample, mean_w, Some(WindowDemand::Rates(rates)))
            }
            Schedule::Uniform => {
                let u = policy::uniform_simplex(self.k, &mut slot.rng);
                let rates = self.table.mix(&u, w).context("mixing demand")?;
                (Sample { action: u.clone(), weights: u.clone() }, u, Some(WindowDemand::Rates(rates)))
            }
        };
        slot.pending = Some((s, sample, mean_w));
        Ok(demand)
    }
}

impl WindowHook for ScheduleHook<'_> {
    fn window(
        &mut self,
        env: usize,
        w: usize,
        summary: &WindowSummary,
        obs: &Observation,
    ) -> Result<Option<WindowDemand>> {
        let started = std::time::Instant::now();
        let out = self.choose(env, w, summary, obs);
        if !matches!(self.schedule, Schedule::Fixed(_)) {
            self.busy += started.elapsed();
        }
        out
    }
}
