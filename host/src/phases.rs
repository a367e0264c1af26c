//! Phases II and III of the paper, and the random-mixture ablation.
//!
//! - Phase II (`estimator`): the Phase I controller is frozen (it acts in evaluation mode and
//!   never updates) and the CB-WCE learns which mixtures hurt it most.
//! - Phase III (`robust`): the controller starts from Phase I, the estimator from Phase II; both
//!   keep learning. The controller updates at window ends as in Phase I.
//! - `random-mixture`: Phase III with every window's mixture drawn uniformly from the simplex
//!   instead of by the estimator, for the same number of episodes and with the same seeds, so
//!   the estimator's own effect can be told apart from extra training.
//!
//! An episode has as many 600 s windows as there are training groups (grid: 11, 6600 s). Episode
//! e's SUMO seed, vehicle streams and plugin seed derive from (master seed, phase, e); the
//! estimator's sampling from (master seed, phase, e) too, so a resumed run continues exactly.
//!
//! Output folder:
//! ```text
//! phase.json                 what was run; checked on resume
//! curve.csv                  per episode: queue, speed, controller reward, estimator reward, mean weights
//! windows.csv                per window: the weights sampled, the mean action's weights, the reward
//! checkpoints/ep000010/      controller.bin (III, ablation), backbone.bin + estimator.json (II, III), state.json
//! ```
use anyhow::{bail, Context, Result};
use plugin_api::{ActMode, EnvSpec, Observation};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::demand::DemandTable;
use crate::env::{TrafficEnv, WindowSummary};
use crate::estimator::policy::{self, Sample};
use crate::estimator::{self, Estimator, EstimatorConfig, Transition};
use crate::plugin::Controller;
use crate::rollout::{decisions_per_window, run_episode_with, EpisodePlan, WindowDemand, WindowHook};
use crate::seeds::{derive, sumo_seed, Stream};
use crate::train::{save_checkpoint_with, write_text, CheckpointState};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    Estimator,
    Robust,
    RandomMixture,
}

impl Phase {
    pub fn parse(s: &str) -> Option<Phase> {
        match s {
            "estimator" => Some(Phase::Estimator),
            "robust" => Some(Phase::Robust),
            "random-mixture" => Some(Phase::RandomMixture),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Phase::Estimator => "estimator",
            Phase::Robust => "robust",
            Phase::RandomMixture => "random-mixture",
        }
    }

    /// Seed tag. The ablation shares Phase III's, so both see the same vehicle streams.
    fn tag(self) -> u64 {
        match self {
            Phase::Estimator => 0x7A12,
            Phase::Robust | Phase::RandomMixture => 0x7A13,
        }
    }

    pub fn controller_learns(self) -> bool {
        self != Phase::Estimator
    }

    pub fn uses_estimator(self) -> bool {
        self != Phase::RandomMixture
    }
}

/// Episodes of a phase under a named budget: `smoke` (2), `quick` (II 40, III 60: the Phase I
/// quick budget), `paper` (II 500, III 1000).
pub fn budget_episodes(phase: Phase, name: &str) -> Option<u64> {
    let (ii, iii) = match name {
        "smoke" => (2, 2),
        "quick" => (40, 60),
        "paper" => (500, 1000),
        _ => return None,
    };
    Some(if phase == Phase::Estimator { ii } else { iii })
}

/// Seeds of one episode of a phase; the window demands are chosen by the hook.
pub fn phase_plan(master: u64, phase: Phase, episode: u64, n_windows: usize) -> EpisodePlan {
    let tag = phase.tag();
    EpisodePlan {
        sumo_seed: sumo_seed(derive(master, Stream::Sumo, &[tag, episode])),
        plugin_seed: derive(master, Stream::PluginEpisode, &[tag, episode]),
        windows: (0..n_windows)
            .map(|w| (WindowDemand::Group(w), derive(master, Stream::Demand, &[tag, episode, w as u64])))
            .collect(),
        mode: if phase.controller_learns() { ActMode::Train } else { ActMode::Eval },
    }
}

/// What a phase run is; written once as phase.json, checked on resume.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PhaseSpec {
    pub phase: Phase,
    pub plugin: String,
    pub plugin_version: String,
    pub plugin_path: String,
    pub config: String,
    pub network: String,
    pub seed: u64,
    pub episodes: u64,
    pub env_config: String,
    /// The estimator backbone (empty for the ablation), its library and config.
    pub backbone: String,
    pub backbone_path: String,
    pub backbone_config: String,
    /// The host-side estimator config as TOML (empty: defaults).
    pub estimator_config: String,
    /// The checkpoints this phase started from.
    pub controller_from: String,
    pub estimator_from: String,
}

impl PhaseSpec {
    /// Fails unless `now` describes the same run.
    pub fn check_resume(&self, now: &PhaseSpec) -> Result<()> {
        let fields = [
            ("plugin", &self.plugin, &now.plugin),
            ("plugin config", &self.config, &now.config),
            ("network", &self.network, &now.network),
            ("environment config", &self.env_config, &now.env_config),
            ("estimator backbone", &self.backbone, &now.backbone),
            ("backbone config", &self.backbone_config, &now.backbone_config),
            ("estimator config", &self.estimator_config, &now.estimator_config),
        ];
        if self.phase != now.phase {
            bail!(
                "cannot resume: the run in this folder is phase {}, this command is phase {}",
                self.phase.name(),
                now.phase.name()
            );
        }
        crate::train::same_run(&fields, self.seed, now.seed)
    }
}

/// One episode of a phase, as curve.csv has it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseRow {
    pub episode: u64,
    pub mean_queue: f64,
    pub mean_speed: f64,
    /// Mean local reward per agent and decision.
    pub mean_reward: f64,
    /// Mean over the episode's windows of the estimator reward r_τ.
    pub estimator_reward: f64,
    /// The estimator update's objective, mean log σ and backbone gradient norm (NaN when none).
    pub objective: f64,
    pub mean_log_std: f64,
    pub grad_norm: f64,
    pub wall_s: f64,
    /// Wall seconds of this episode inside the controller's calls, and inside the estimator
    /// (backbone forward passes, sampling, the update).
    pub controller_s: f64,
    pub estimator_s: f64,
    /// Mean over the episode's windows of the sampled weights, one per group.
    pub weights: Vec<f64>,
}

/// One window, as windows.csv has it.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowRow {
    pub episode: u64,
    pub window: usize,
    pub reward: f64,
    pub waiting_vehicle_s: f64,
    pub weights: Vec<f64>,
    /// The weights of the mean action (softmax of the logits); the sampled ones for the ablation.
    pub mean_weights: Vec<f64>,
}

fn header(prefix: &[&str], k: usize, groups: &[&str]) -> Vec<String> {
    let mut h: Vec<String> = prefix.iter().map(|s| s.to_string()).collect();
    for g in groups.iter().take(k) {
        h.push(format!("w_{g}"));
    }
    h
}

fn f(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "NaN".into()
    }
}

const CURVE_COLUMNS: [&str; 11] = [
    "episode",
    "mean_queue",
    "mean_speed",
    "mean_reward",
    "estimator_reward",
    "objective",
    "mean_log_std",
    "grad_norm",
    "wall_s",
    "controller_s",
    "estimator_s",
];

pub fn write_curve(path: &Path, rows: &[PhaseRow], groups: &[&str]) -> Result<()> {
    let k = groups.len();
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header(&CURVE_COLUMNS, k, groups))?;
    for r in rows {
        let mut rec = vec![r.episode.to_string()];
        rec.extend(
            [
                r.mean_queue,
                r.mean_speed,
                r.mean_reward,
                r.estimator_reward,
                r.objective,
                r.mean_log_std,
                r.grad_norm,
                r.wall_s,
                r.controller_s,
                r.estimator_s,
            ]
            .map(f),
        );
        rec.extend(r.weights.iter().map(|x| f(*x)));
        w.write_record(rec)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{}", e.error()))?;
    networks::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

fn parse_f(s: &str) -> Result<f64> {
    if s == "NaN" {
        return Ok(f64::NAN);
    }
    s.parse::<f64>().with_context(|| format!("not a number: {s:?}"))
}

/// Every row of a numeric CSV (header skipped); no file, no rows.
fn numeric_rows(path: &Path) -> Result<Vec<Vec<f64>>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut r = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows = Vec::new();
    for rec in r.records() {
        let rec = rec.with_context(|| format!("parsing {}", path.display()))?;
        rows.push(
            rec.iter()
                .map(parse_f)
                .collect::<Result<Vec<f64>>>()
                .with_context(|| format!("parsing {}", path.display()))?,
        );
    }
    Ok(rows)
}

pub fn read_curve(path: &Path) -> Result<Vec<PhaseRow>> {
    numeric_rows(path)?
        .into_iter()
        .map(|v| {
            if v.len() < CURVE_COLUMNS.len() {
                bail!("{}: a row has {} columns", path.display(), v.len());
            }
            Ok(PhaseRow {
                episode: v[0] as u64,
                mean_queue: v[1],
                mean_speed: v[2],
                mean_reward: v[3],
                estimator_reward: v[4],
                objective: v[5],
                mean_log_std: v[6],
                grad_norm: v[7],
                wall_s: v[8],
                controller_s: v[9],
                estimator_s: v[10],
                weights: v[11..].to_vec(),
            })
        })
        .collect()
}

pub fn write_windows(path: &Path, rows: &[WindowRow], groups: &[&str]) -> Result<()> {
    let k = groups.len();
    let mut h = header(&["episode", "window", "reward", "waiting_vehicle_s"], k, groups);
    h.extend(groups.iter().map(|g| format!("mean_w_{g}")));
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(h)?;
    for r in rows {
        let mut rec = vec![r.episode.to_string(), (r.window + 1).to_string(), f(r.reward), f(r.waiting_vehicle_s)];
        rec.extend(r.weights.iter().map(|x| f(*x)));
        rec.extend(r.mean_weights.iter().map(|x| f(*x)));
        w.write_record(rec)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{}", e.error()))?;
    networks::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

pub fn read_windows(path: &Path, k: usize) -> Result<Vec<WindowRow>> {
    numeric_rows(path)?
        .into_iter()
        .map(|v| {
            if v.len() != 4 + 2 * k {
                bail!("{}: a row has {} columns, expected {}", path.display(), v.len(), 4 + 2 * k);
            }
            Ok(WindowRow {
                episode: v[0] as u64,
                window: (v[1] as usize).saturating_sub(1),
                reward: v[2],
                waiting_vehicle_s: v[3],
                weights: v[4..4 + k].to_vec(),
                mean_weights: v[4 + k..].to_vec(),
            })
        })
        .collect()
}

/// Mean over the windows of the last `last` episodes of the sampled and of the mean-action
/// weights: what the estimator has learnt to ask for.
pub fn learned_weights(rows: &[WindowRow], last: u64) -> Option<(Vec<f64>, Vec<f64>)> {
    let max_ep = rows.iter().map(|r| r.episode).max()?;
    let sel: Vec<&WindowRow> = rows.iter().filter(|r| r.episode + last > max_ep).collect();
    let k = sel.first()?.weights.len();
    let mut w = vec![0.0; k];
    let mut m = vec![0.0; k];
    for r in &sel {
        for j in 0..k {
            w[j] += r.weights[j] / sel.len() as f64;
            m[j] += r.mean_weights[j] / sel.len() as f64;
        }
    }
    Some((w, m))
}

/// One finished window, as the hook saw it.
struct WindowLog {
    window: usize,
    reward: f64,
    waiting: f64,
    weights: Vec<f64>,
    mean_weights: Vec<f64>,
}

/// The window hook of Phases II and III (the estimator chooses) and of the ablation (uniform).
struct MixHook<'a> {
    estimator: Option<&'a mut Estimator>,
    config: &'a EstimatorConfig,
    spec: &'a EnvSpec,
    table: &'a DemandTable,
    k: usize,
    rng: ChaCha8Rng,
    pending: Option<(Vec<f32>, Sample, Vec<f64>)>,
    log: Vec<WindowLog>,
    /// Time spent in the estimator's calls.
    busy: std::time::Duration,
}

impl WindowHook for MixHook<'_> {
    fn window(&mut self, w: usize, summary: &WindowSummary, obs: &Observation) -> Result<Option<WindowDemand>> {
        let started = std::time::Instant::now();
        let out = self.choose(w, summary, obs);
        self.busy += started.elapsed();
        out
    }
}

impl MixHook<'_> {
    fn choose(&mut self, w: usize, summary: &WindowSummary, obs: &Observation) -> Result<Option<WindowDemand>> {
        let s = self.config.state(self.spec, summary, obs);
        if let Some((prev, sample, mean_w)) = self.pending.take() {
            let reward = self.config.reward(summary);
            self.log.push(WindowLog {
                window: w - 1,
                reward,
                waiting: summary.waiting_vehicle_s,
                weights: sample.weights.clone(),
                mean_weights: mean_w,
            });
            if let Some(est) = self.estimator.as_deref_mut() {
                est.record(Transition { state: prev, sample, reward, window: w - 1, next_state: s.clone() });
            }
        }
        if w >= self.k {
            return Ok(None);
        }
        let (sample, mean_w) = match self.estimator.as_deref_mut() {
            Some(est) => est.act(&s, &mut self.rng)?,
            None => {
                let u = policy::uniform_simplex(self.k, &mut self.rng);
                (Sample { action: u.clone(), weights: u.clone() }, u)
            }
        };
        let rates = self.table.mix(&sample.weights).context("mixing demand")?;
        self.pending = Some((s, sample, mean_w));
        Ok(Some(WindowDemand::Rates(rates)))
    }
}

/// The phase loop's callbacks.
pub trait PhaseObserver {
    fn decision(&mut self) {}
    fn episode(&mut self, _row: &PhaseRow) -> Result<()> {
        Ok(())
    }
}

/// Runs `spec.phase` from `start` completed episodes to `spec.episodes`, checkpointing every
/// `every` episodes and at the end. `estimator` is required unless the phase is the ablation.
#[allow(clippy::too_many_arguments)]
pub fn run_phase(
    env: &mut TrafficEnv,
    controller: &mut Controller,
    mut estimator: Option<&mut Estimator>,
    spec: &PhaseSpec,
    dir: &Path,
    start: u64,
    every: u64,
    observer: &mut dyn PhaseObserver,
) -> Result<Vec<PhaseRow>> {
    let phase = spec.phase;
    if phase.uses_estimator() && estimator.is_none() {
        bail!("phase {} needs an estimator", phase.name());
    }
    let k = env.scenario().training_groups.len();
    let groups: Vec<String> = env.scenario().training_groups.iter().map(|g| g.name.clone()).collect();
    let group_refs: Vec<&str> = groups.iter().map(String::as_str).collect();
    let config = match estimator.as_deref() {
        Some(e) => e.config().clone(),
        None => EstimatorConfig::parse(&spec.estimator_config)?,
    };
    // The environment's own table (training groups first), so pair indices are the ones
    // `insert` knows; a mixture of K weights uses the first K groups.
    let table: DemandTable = env.demand().clone();
    let env_spec = env.spec().clone();
    let curve_path = dir.join("curve.csv");
    let windows_path = dir.join("windows.csv");
    let mut rows: Vec<PhaseRow> = read_curve(&curve_path)?.into_iter().filter(|r| r.episode <= start).collect();
    let mut wrows: Vec<WindowRow> =
        read_windows(&windows_path, k)?.into_iter().filter(|r| r.episode <= start).collect();
    let wall0 = rows.last().map_or(0.0, |r| r.wall_s);
    let started = std::time::Instant::now();
    controller.set_frozen(!phase.controller_learns()).context("freezing the controller")?;
    let per_episode = decisions_per_window() * k as u64;
    for ep in start..spec.episodes {
        let plan = phase_plan(spec.seed, phase, ep, k);
        let mut hook = MixHook {
            estimator: estimator.as_deref_mut(),
            config: &config,
            spec: &env_spec,
            table: &table,
            k,
            rng: estimator::rng(derive(spec.seed, Stream::Estimator, &[phase.tag(), ep, 0])),
            pending: None,
            log: Vec::new(),
            busy: std::time::Duration::ZERO,
        };
        let out = run_episode_with(env, controller, &plan, Some(&mut hook), || observer.decision())
            .with_context(|| format!("phase {} of `{}`, episode {}", phase.name(), controller.name(), ep + 1))?;
        let log = std::mem::take(&mut hook.log);
        let mut estimator_s = hook.busy.as_secs_f64();
        drop(hook);
        let t_update = std::time::Instant::now();
        let update = match estimator.as_deref_mut() {
            Some(e) if phase.uses_estimator() => {
                Some(e.update(&mut estimator::rng(derive(spec.seed, Stream::Estimator, &[phase.tag(), ep, 1])))?)
            }
            _ => None,
        };
        estimator_s += t_update.elapsed().as_secs_f64();
        let n = out.seconds.len().max(1) as f64;
        let mut weights = vec![0.0; k];
        for l in &log {
            for (acc, w) in weights.iter_mut().zip(&l.weights) {
                *acc += w / log.len().max(1) as f64;
            }
        }
        let row = PhaseRow {
            episode: ep + 1,
            mean_queue: out.seconds.iter().map(|s| f64::from(s.queue)).sum::<f64>() / n,
            mean_speed: out.seconds.iter().map(|s| f64::from(s.speed)).sum::<f64>() / n,
            mean_reward: out.mean_reward,
            estimator_reward: log.iter().map(|l| l.reward).sum::<f64>() / log.len().max(1) as f64,
            objective: update.as_ref().map_or(f64::NAN, |u| u.objective),
            mean_log_std: update.as_ref().map_or(f64::NAN, |u| u.mean_log_std),
            grad_norm: update.as_ref().map_or(f64::NAN, |u| u.grad_norm),
            wall_s: wall0 + started.elapsed().as_secs_f64(),
            controller_s: out.controller_s,
            estimator_s,
            weights,
        };
        for l in log {
            wrows.push(WindowRow {
                episode: ep + 1,
                window: l.window,
                reward: l.reward,
                waiting_vehicle_s: l.waiting,
                weights: l.weights,
                mean_weights: l.mean_weights,
            });
        }
        observer.episode(&row)?;
        rows.push(row);
        write_curve(&curve_path, &rows, &group_refs)?;
        write_windows(&windows_path, &wrows, &group_refs)?;
        if (ep + 1) % every.max(1) == 0 || ep + 1 == spec.episodes {
            let state = CheckpointState {
                plugin: spec.plugin.clone(),
                network: spec.network.clone(),
                phase: phase.name().to_string(),
                seed: spec.seed,
                episode: ep + 1,
                steps: (ep + 1) * per_episode,
            };
            let est = estimator.as_deref();
            save_checkpoint_with(dir, &state, 3, |tmp| {
                if phase.controller_learns() {
                    let bytes =
                        controller.save().with_context(|| format!("saving the state of `{}`", controller.name()))?;
                    networks::write_atomic(&tmp.join("controller.bin"), &bytes).context("writing controller.bin")?;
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

/// Reads a phase folder's phase.json.
pub fn read_spec(dir: &Path) -> Result<PhaseSpec> {
    let p = dir.join("phase.json");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
}

pub fn write_spec(dir: &Path, spec: &PhaseSpec) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    write_text(&dir.join("phase.json"), &serde_json::to_string_pretty(spec)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_share_vehicle_seeds_between_phase_iii_and_the_ablation() {
        let a = phase_plan(7, Phase::Robust, 3, 11);
        let b = phase_plan(7, Phase::RandomMixture, 3, 11);
        let c = phase_plan(7, Phase::Estimator, 3, 11);
        assert_eq!(a.windows, b.windows);
        assert_eq!(a.sumo_seed, b.sumo_seed);
        assert_ne!(a.windows, c.windows);
        assert_eq!(c.mode, ActMode::Eval);
        assert_eq!(a.mode, ActMode::Train);
        assert_ne!(phase_plan(7, Phase::Robust, 4, 11).windows, a.windows);
    }

    #[test]
    fn curve_and_windows_round_trip_and_learned_weights_average_the_last_episodes() {
        let dir = tempfile::tempdir().unwrap();
        let groups = ["a", "b"];
        let rows = vec![PhaseRow {
            episode: 1,
            mean_queue: 3.5,
            mean_speed: 7.25,
            mean_reward: -1.0,
            estimator_reward: 1e4,
            objective: f64::NAN,
            mean_log_std: -0.5,
            grad_norm: 2.0,
            wall_s: 1.5,
            controller_s: 0.5,
            estimator_s: 0.25,
            weights: vec![0.25, 0.75],
        }];
        write_curve(&dir.path().join("c.csv"), &rows, &groups).unwrap();
        let back = read_curve(&dir.path().join("c.csv")).unwrap();
        assert_eq!(back[0].weights, rows[0].weights);
        assert_eq!(back[0].estimator_s, 0.25);
        assert!(back[0].objective.is_nan());
        let w = |episode, weights: [f64; 2]| WindowRow {
            episode,
            window: 0,
            reward: 1.0,
            waiting_vehicle_s: 1.0,
            weights: weights.to_vec(),
            mean_weights: weights.to_vec(),
        };
        let wrows = vec![w(1, [1.0, 0.0]), w(2, [0.5, 0.5]), w(3, [0.0, 1.0])];
        write_windows(&dir.path().join("w.csv"), &wrows, &groups).unwrap();
        assert_eq!(read_windows(&dir.path().join("w.csv"), 2).unwrap(), wrows);
        assert!(read_windows(&dir.path().join("w.csv"), 3).is_err());
        // The last two episodes: (0.5 + 0) / 2 and (0.5 + 1) / 2.
        let (sampled, _) = learned_weights(&wrows, 2).unwrap();
        assert_eq!(sampled, [0.25, 0.75]);
    }

    #[test]
    fn budgets() {
        assert_eq!(budget_episodes(Phase::Estimator, "paper"), Some(500));
        assert_eq!(budget_episodes(Phase::Robust, "paper"), Some(1000));
        assert_eq!(budget_episodes(Phase::RandomMixture, "smoke"), Some(2));
        assert_eq!(budget_episodes(Phase::Robust, "huge"), None);
    }
}
