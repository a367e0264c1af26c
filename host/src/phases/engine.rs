//! The one episode loop of every phase: plan the episode, let the schedule choose each window's
//! demand, run it, update the estimator, write the curve, windows, events and checkpoints.
use anyhow::{bail, Context, Result};
use plugin_api::{TrainingPlan, UpdateReport};
use std::path::Path;

use super::files::{read_curve, read_windows, write_curve, write_windows, EpisodeRow, WindowRow};
use super::schedule::{Schedule, ScheduleHook, WindowLog};
use super::{round_plans, Phase, PhaseSpec};
use crate::checkpoint::{self, CheckpointState};
use crate::env::TrafficEnv;
use crate::estimator::{self, Estimator, EstimatorConfig};
use crate::plugin::Controller;
use crate::records::{JsonlSink, Record, RecordSink};
use crate::rollout::{decisions_per_window, run_round};
use crate::seeds::{derive, Stream};
use crate::venv::Envs;
use crate::worker::protocol::ScenarioSource;
use crate::worker::WorkerOptions;

/// Checkpoints kept per run folder.
const KEEP_CHECKPOINTS: usize = 3;

/// The loop's callbacks, for progress displays.
pub trait PhaseObserver {
    fn decision(&mut self) {}
    fn episode(&mut self, _row: &EpisodeRow, _stats: &[(String, f64)]) {}
}

/// An observer that shows nothing.
pub struct Quiet;
impl PhaseObserver for Quiet {}

#[derive(serde::Serialize)]
struct EpisodeDone<'a> {
    row: &'a EpisodeRow,
    stats: &'a [(String, f64)],
    rss_mb: Option<f64>,
}
impl Record for EpisodeDone<'_> {
    fn kind(&self) -> &'static str {
        "episode"
    }
}

/// The first number of an episode that is not finite (the rewards, the plugin's update
/// statistics, the estimator's update when there was one), named.
fn check_finite(row: &EpisodeRow, estimator_updated: bool, stats: &[(String, f64)]) -> Result<(), String> {
    let mut named = vec![("the mean reward", row.mean_reward), ("the estimator reward", row.estimator_reward)];
    if estimator_updated {
        named.extend([("the estimator objective", row.objective), ("the estimator gradient norm", row.grad_norm)]);
    }
    if let Some((what, x)) = named.into_iter().find(|(_, x)| x.is_nan() || x.is_infinite()) {
        return Err(format!("{what} became {x}"));
    }
    match stats.iter().find(|(_, x)| !x.is_finite()) {
        Some((name, x)) => Err(format!("the plugin's {name} became {x}")),
        None => Ok(()),
    }
}

#[derive(serde::Serialize)]
struct Resumed {
    /// Episodes completed at the checkpoint the run continues from.
    from_episode: u64,
}
impl Record for Resumed {
    fn kind(&self) -> &'static str {
        "resume"
    }
}

/// Where and from where a phase runs.
pub struct PhaseRun<'a> {
    pub spec: &'a PhaseSpec,
    /// The run folder.
    pub dir: &'a Path,
    /// Episodes already completed.
    pub start: u64,
    /// How environments in workers are run (`spec.envs` > 1).
    pub workers: &'a WorkerOptions,
}

/// Runs `spec.phase` in `dir` from `start` completed episodes to `spec.episodes`, checkpointing
/// every `spec.checkpoint_every` episodes and at the end. `estimator` is required exactly when
/// the phase uses one. With `spec.envs` = N > 1 the episodes run N at a time in worker
/// processes (a round), episode e in environment e mod N with the seeds it has with one
/// environment; the controller updates once per window on all N windows and the estimator
/// updates once per episode, in episode order.
pub fn run_phase(
    env: &mut TrafficEnv,
    controller: &mut Controller,
    mut estimator: Option<&mut Estimator>,
    run: PhaseRun,
    observer: &mut dyn PhaseObserver,
) -> Result<Vec<EpisodeRow>> {
    let PhaseRun { spec, dir, start, workers } = run;
    let phase = spec.phase;
    if phase.uses_estimator() != estimator.is_some() {
        bail!("phase {} {} an estimator", phase.name(), if phase.uses_estimator() { "needs" } else { "takes no" });
    }
    let n = u64::from(spec.envs.max(1));
    if !start.is_multiple_of(n) || !spec.episodes.is_multiple_of(n) {
        bail!("with {n} environments a run goes in rounds of {n} episodes (start {start}, target {})", spec.episodes);
    }
    let k = env.scenario().training_groups.len();
    let groups: Vec<String> = env.scenario().training_groups.iter().map(|g| g.name.clone()).collect();
    let group_refs: Vec<&str> = groups.iter().map(String::as_str).collect();
    let schedule = spec.schedule(k)?;
    let config = match estimator.as_deref() {
        Some(e) => e.config().clone(),
        None => EstimatorConfig::parse(&spec.estimator_config).context("estimator config")?,
    };
    // The environment's own table (training groups first), so pair indices are the ones
    // `insert` knows; a mixture of K weights uses the first K groups.
    let table = env.demand().clone();
    let env_spec = env.spec().clone();
    let per_episode = decisions_per_window() * schedule.len() as u64;
    let every = spec.checkpoint_every.max(1);

    let (curve_path, windows_path) = (dir.join("curve.csv"), dir.join("windows.csv"));
    let mut rows: Vec<EpisodeRow> = read_curve(&curve_path)?.into_iter().filter(|r| r.episode <= start).collect();
    let mut wrows: Vec<WindowRow> =
        read_windows(&windows_path, k)?.into_iter().filter(|r| r.episode <= start).collect();
    let events_path = dir.join("events.jsonl");
    let resumed = std::fs::metadata(&events_path).is_ok_and(|m| m.len() > 0);
    let mut events = JsonlSink::append(&events_path).with_context(|| format!("writing {}", events_path.display()))?;
    if resumed {
        // Episodes after `start` that an interrupted session logged run again: readers take the
        // records after this one.
        events.write(&Resumed { from_episode: start })?;
    }
    let wall0 = rows.last().map_or(0.0, |r| r.wall_s);
    let started = std::time::Instant::now();
    controller.set_frozen(!phase.controller_learns()).context("freezing the controller")?;
    if phase.controller_learns() {
        let plan = TrainingPlan {
            remaining_decisions: (spec.episodes - start) * per_episode,
            phase_decisions: spec.episodes * per_episode,
            phase_episodes: spec.episodes,
        };
        controller
            .start_training(&plan)
            .with_context(|| format!("telling `{}` the plan of {}", controller.name(), phase.title()))?;
    }
    let source = ScenarioSource {
        network: if spec.network_source.is_empty() { spec.network.clone() } else { spec.network_source.clone() },
        demand_dir: (!spec.demand_dir.is_empty()).then(|| spec.demand_dir.clone().into()),
        env_text: spec.env_config.clone(),
        trip_statistics: false,
        co2: false,
    };
    // Training reports no travel times: SUMO's tripinfo device stays off.
    env.set_trip_statistics(false);
    let mut envs = Envs::new(env, n as usize, &source, workers).context("starting the environments' workers")?;

    let mut first = start;
    while first < spec.episodes {
        let round: Vec<u64> = (first..first + n).collect();
        // Paired rounds (docs/estimator.md, `advantage`): every environment runs the round's
        // first episode's seeds, so their windows differ by the mixtures alone.
        let pair = config.pairs_rounds() && phase != Phase::Baseline;
        let plans = round_plans(spec.seed, phase, first, n, pair, &schedule);
        let rngs =
            round.iter().map(|&e| estimator::rng(derive(spec.seed, Stream::Estimator, &[phase.tag(), e, 0]))).collect();
        let chooser = match (phase, estimator.as_deref_mut()) {
            (Phase::Baseline, _) => Schedule::Fixed(&schedule),
            (_, Some(e)) => Schedule::Estimator(e),
            (_, None) => Schedule::Uniform,
        };
        let mut hook = ScheduleHook::new(chooser, &config, &env_spec, &table, schedule.len(), k, rngs);
        let what =
            if n == 1 { format!("episode {}", first + 1) } else { format!("episodes {}..{}", first + 1, first + n) };
        let outs = run_round(&mut envs, controller, &plans, Some(&mut hook), || observer.decision())
            .with_context(|| format!("{} of `{}`, {what}", phase.title(), controller.name()))?;
        let logs: Vec<Vec<WindowLog>> = hook.envs.iter_mut().map(|e| std::mem::take(&mut e.log)).collect();
        let transitions: Vec<_> = hook.envs.iter_mut().map(|e| std::mem::take(&mut e.transitions)).collect();
        let mut estimator_s = hook.busy.as_secs_f64();
        drop(hook);
        if let Some(est) = estimator.as_deref_mut() {
            if est.records_by_round() {
                est.record_round(transitions);
            }
        }
        let t_update = std::time::Instant::now();
        let mut updates = Vec::with_capacity(round.len());
        for &e in &round {
            updates.push(match estimator.as_deref_mut() {
                Some(est) => {
                    Some(est.update(&mut estimator::rng(derive(spec.seed, Stream::Estimator, &[phase.tag(), e, 1])))?)
                }
                None => None,
            });
        }
        estimator_s += t_update.elapsed().as_secs_f64();
        let wall_s = wall0 + started.elapsed().as_secs_f64();

        for (((&e, out), log), update) in round.iter().zip(&outs).zip(logs).zip(&updates) {
            let secs = out.seconds.len().max(1) as f64;
            let n_log = log.len().max(1) as f64;
            let mut weights = vec![0.0; k];
            for l in &log {
                for (acc, w) in weights.iter_mut().zip(&l.weights) {
                    *acc += w / n_log;
                }
            }
            let row = EpisodeRow {
                episode: e + 1,
                steps: (e + 1) * per_episode,
                mean_queue: out.seconds.iter().map(|s| f64::from(s.queue)).sum::<f64>() / secs,
                mean_speed: out.seconds.iter().map(|s| f64::from(s.speed)).sum::<f64>() / secs,
                mean_reward: out.mean_reward,
                estimator_reward: log.iter().map(|l| l.reward).sum::<f64>() / n_log,
                objective: update.as_ref().map_or(f64::NAN, |u| u.objective),
                mean_log_std: update.as_ref().map_or(f64::NAN, |u| u.mean_log_std),
                grad_norm: update.as_ref().map_or(f64::NAN, |u| u.grad_norm),
                wall_s,
                controller_s: out.controller_s,
                estimator_s: estimator_s / n as f64,
                weights,
            };
            wrows.extend(log.into_iter().map(|l| WindowRow {
                episode: e + 1,
                window: l.window,
                reward: l.reward,
                waiting_vehicle_s: l.waiting,
                weights: l.weights,
                mean_weights: l.mean_weights,
            }));
            // Per-episode means of the plugin's update statistics.
            let stats = UpdateReport::mean_stats(&out.updates);
            check_finite(&row, update.is_some(), &stats).map_err(|what| {
                let last = checkpoint::latest(dir).map_or("none yet".into(), |c| c.display().to_string());
                anyhow::anyhow!(
                    "{} of `{}`, episode {}: {what}; the run stopped without writing this episode (last good checkpoint: {last})",
                    phase.title(),
                    spec.plugin,
                    e + 1
                )
            })?;
            events.write(&EpisodeDone { row: &row, stats: &stats, rss_mb: crate::memory_mb().map(|m| m.0) })?;
            observer.episode(&row, &stats);
            rows.push(row);
        }
        write_curve(&curve_path, &rows, &group_refs)?;
        write_windows(&windows_path, &wrows, &group_refs)?;

        let done = first + n;
        if done / every > first / every || done == spec.episodes {
            let state = CheckpointState {
                plugin: spec.plugin.clone(),
                network: spec.network.clone(),
                phase: phase.name().to_string(),
                seed: spec.seed,
                episode: done,
                steps: done * per_episode,
                files: Default::default(),
            };
            let est = estimator.as_deref();
            let ctl = &*controller;
            checkpoint::save(dir, &state, KEEP_CHECKPOINTS, |tmp| {
                if phase.controller_learns() {
                    checkpoint::write_controller(tmp, ctl)?;
                }
                if let Some(e) = est {
                    e.save(tmp)?;
                }
                Ok(())
            })?;
        }
        first = done;
    }
    Ok(rows)
}
