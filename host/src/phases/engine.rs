//! The one episode loop of every phase: plan the episode, let the schedule choose each window's
//! demand, run it, update the estimator, write the curve, windows, events and checkpoints.
use anyhow::{bail, Context, Result};
use plugin_api::UpdateReport;
use std::path::Path;

use super::files::{read_curve, read_windows, write_curve, write_windows, EpisodeRow, WindowRow};
use super::schedule::{Schedule, ScheduleHook};
use super::{plan, Phase, PhaseSpec};
use crate::checkpoint::{self, CheckpointState};
use crate::env::TrafficEnv;
use crate::estimator::{self, Estimator, EstimatorConfig};
use crate::plugin::Controller;
use crate::records::{JsonlSink, Record, RecordSink};
use crate::rollout::{decisions_per_window, run_episode_with};
use crate::seeds::{derive, Stream};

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

/// Per-episode means of the plugin's update statistics.
pub fn mean_stats(updates: &[UpdateReport]) -> Vec<(String, f64)> {
    let mut acc: Vec<(String, f64, u32)> = Vec::new();
    for u in updates.iter().filter(|u| u.updated) {
        for s in u.stats.iter() {
            match acc.iter_mut().find(|(n, _, _)| n == s.name.as_str()) {
                Some(e) => {
                    e.1 += s.value;
                    e.2 += 1;
                }
                None => acc.push((s.name.to_string(), s.value, 1)),
            }
        }
    }
    acc.into_iter().map(|(n, v, c)| (n, v / f64::from(c))).collect()
}

/// Runs `spec.phase` in `dir` from `start` completed episodes to `spec.episodes`, checkpointing
/// every `spec.checkpoint_every` episodes and at the end. `estimator` is required exactly when
/// the phase uses one.
pub fn run_phase(
    env: &mut TrafficEnv,
    controller: &mut Controller,
    mut estimator: Option<&mut Estimator>,
    spec: &PhaseSpec,
    dir: &Path,
    start: u64,
    observer: &mut dyn PhaseObserver,
) -> Result<Vec<EpisodeRow>> {
    let phase = spec.phase;
    if phase.uses_estimator() != estimator.is_some() {
        bail!("phase {} {} an estimator", phase.name(), if phase.uses_estimator() { "needs" } else { "takes no" });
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
    let mut events = JsonlSink::append(&events_path).with_context(|| format!("writing {}", events_path.display()))?;
    let wall0 = rows.last().map_or(0.0, |r| r.wall_s);
    let started = std::time::Instant::now();
    controller.set_frozen(!phase.controller_learns()).context("freezing the controller")?;

    for ep in start..spec.episodes {
        let plan = plan(spec.seed, phase, ep, &schedule);
        let rng = estimator::rng(derive(spec.seed, Stream::Estimator, &[phase.tag(), ep, 0]));
        let chooser = match (phase, estimator.as_deref_mut()) {
            (Phase::Baseline, _) => Schedule::Fixed(&schedule),
            (_, Some(e)) => Schedule::Estimator(e),
            (_, None) => Schedule::Uniform,
        };
        let mut hook = ScheduleHook::new(chooser, &config, &env_spec, &table, schedule.len(), k, rng);
        let out = run_episode_with(env, controller, &plan, Some(&mut hook), || observer.decision())
            .with_context(|| format!("{} of `{}`, episode {}", phase.title(), controller.name(), ep + 1))?;
        let log = std::mem::take(&mut hook.log);
        let mut estimator_s = hook.busy.as_secs_f64();
        drop(hook);
        let t_update = std::time::Instant::now();
        let update = match estimator.as_deref_mut() {
            Some(e) => {
                Some(e.update(&mut estimator::rng(derive(spec.seed, Stream::Estimator, &[phase.tag(), ep, 1])))?)
            }
            None => None,
        };
        estimator_s += t_update.elapsed().as_secs_f64();

        let n = out.seconds.len().max(1) as f64;
        let n_log = log.len().max(1) as f64;
        let mut weights = vec![0.0; k];
        for l in &log {
            for (acc, w) in weights.iter_mut().zip(&l.weights) {
                *acc += w / n_log;
            }
        }
        let row = EpisodeRow {
            episode: ep + 1,
            steps: (ep + 1) * per_episode,
            mean_queue: out.seconds.iter().map(|s| f64::from(s.queue)).sum::<f64>() / n,
            mean_speed: out.seconds.iter().map(|s| f64::from(s.speed)).sum::<f64>() / n,
            mean_reward: out.mean_reward,
            estimator_reward: log.iter().map(|l| l.reward).sum::<f64>() / n_log,
            objective: update.as_ref().map_or(f64::NAN, |u| u.objective),
            mean_log_std: update.as_ref().map_or(f64::NAN, |u| u.mean_log_std),
            grad_norm: update.as_ref().map_or(f64::NAN, |u| u.grad_norm),
            wall_s: wall0 + started.elapsed().as_secs_f64(),
            controller_s: out.controller_s,
            estimator_s,
            weights,
        };
        wrows.extend(log.into_iter().map(|l| WindowRow {
            episode: ep + 1,
            window: l.window,
            reward: l.reward,
            waiting_vehicle_s: l.waiting,
            weights: l.weights,
            mean_weights: l.mean_weights,
        }));
        let stats = mean_stats(&out.updates);
        events.write(&EpisodeDone { row: &row, stats: &stats, rss_mb: crate::memory_mb().map(|m| m.0) })?;
        observer.episode(&row, &stats);
        rows.push(row);
        write_curve(&curve_path, &rows, &group_refs)?;
        write_windows(&windows_path, &wrows, &group_refs)?;

        if (ep + 1) % every == 0 || ep + 1 == spec.episodes {
            let state = CheckpointState {
                plugin: spec.plugin.clone(),
                network: spec.network.clone(),
                phase: phase.name().to_string(),
                seed: spec.seed,
                episode: ep + 1,
                steps: (ep + 1) * per_episode,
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
    }
    Ok(rows)
}
