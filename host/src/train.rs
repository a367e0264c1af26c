//! Phase I training: the controller learns on the fixed demand schedule.
//!
//! An episode runs the K training groups in order, one 600 s window each (grid: 6600 s, 1320
//! decisions); the controller updates at window ends (or on its own schedule, per plugin). Episode
//! e's SUMO seed, vehicles and plugin seed derive from (master seed, e) only, so a run resumed from
//! a checkpoint continues exactly as if it had not stopped.
//!
//! Output folder:
//! ```text
//! train.json                   what was trained: plugin, config, network, seed, phase, target
//! curve.csv                    episode, steps, mean_reward, mean_queue, mean_speed, wall_s
//! events.jsonl                 one record per episode with the plugin's update statistics
//! checkpoints/ep000010/        controller.bin (plugin state, optimiser included) + state.json
//! checkpoints/latest           name of the newest complete checkpoint
//! ```
//! A checkpoint is written into a temporary folder and renamed, then `latest` is replaced
//! atomically, so an interruption at any moment leaves the previous checkpoint usable.
use anyhow::{bail, Context, Result};
use plugin_api::{ActMode, UpdateReport};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::env::TrafficEnv;
use crate::plugin::{Controller, PluginLibrary};
use crate::rollout::{decisions_per_window, run_episode, EpisodeOutcome, EpisodePlan, WindowDemand};
use crate::seeds::{derive, sumo_seed, Stream};

/// Tag separating training streams from evaluation streams.
const TRAIN: u64 = 0x7A11;

/// Phase I episodes of a named budget: `smoke` (CI, 2), `quick` (60: tens of minutes per plugin),
/// `paper` (10^6 decision steps: ceil(10^6 / 1320) = 758 episodes on the grid).
pub fn budget_episodes(name: &str, decisions_per_episode: u64) -> Option<u64> {
    match name {
        "smoke" => Some(2),
        "quick" => Some(60),
        "paper" => Some(1_000_000u64.div_ceil(decisions_per_episode.max(1))),
        _ => None,
    }
}

/// The schedule of training episode `episode`: window w runs `groups[w]` (0-based group indices;
/// Phase I: every training group once, in order).
pub fn train_plan(master: u64, episode: u64, groups: &[usize]) -> EpisodePlan {
    EpisodePlan {
        sumo_seed: sumo_seed(derive(master, Stream::Sumo, &[TRAIN, episode])),
        plugin_seed: derive(master, Stream::PluginEpisode, &[TRAIN, episode]),
        windows: groups
            .iter()
            .enumerate()
            .map(|(w, &k)| (WindowDemand::Group(k), derive(master, Stream::Demand, &[TRAIN, episode, w as u64])))
            .collect(),
        mode: ActMode::Train,
    }
}

/// What a training run is; written once, checked on resume.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainSpec {
    pub phase: String,
    pub plugin: String,
    pub plugin_version: String,
    pub plugin_path: String,
    pub config: String,
    pub network: String,
    pub seed: u64,
    pub episodes: u64,
    /// The windows of an episode as 1-based group numbers; empty = every training group once, in
    /// order (the paper's Phase I).
    #[serde(default)]
    pub windows: Vec<usize>,
    /// The `--env-config` text the run was trained with (empty: the network's defaults).
    #[serde(default)]
    pub env_config: String,
}

impl TrainSpec {
    /// 0-based group of every window of an episode.
    pub fn schedule(&self, n_groups: usize) -> Result<Vec<usize>> {
        if self.windows.is_empty() {
            return Ok((0..n_groups).collect());
        }
        self.windows
            .iter()
            .map(|&g| {
                if (1..=n_groups).contains(&g) {
                    Ok(g - 1)
                } else {
                    bail!("group {g} is not a training group (1..={n_groups})")
                }
            })
            .collect()
    }
}

/// A checkpoint's bookkeeping.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CheckpointState {
    pub plugin: String,
    pub network: String,
    pub phase: String,
    pub seed: u64,
    /// Episodes completed.
    pub episode: u64,
    /// Decisions completed.
    pub steps: u64,
}

/// One row of curve.csv.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CurveRow {
    pub episode: u64,
    pub steps: u64,
    /// Mean local reward per agent and decision (raw, before any plugin scaling).
    pub mean_reward: f64,
    /// Mean over the episode's seconds of the network queue and mean vehicle speed.
    pub mean_queue: f64,
    pub mean_speed: f64,
    pub wall_s: f64,
}

impl CurveRow {
    pub fn from_outcome(episode: u64, steps: u64, o: &EpisodeOutcome, wall_s: f64) -> Self {
        let n = o.seconds.len().max(1) as f64;
        CurveRow {
            episode,
            steps,
            mean_reward: o.mean_reward,
            mean_queue: o.seconds.iter().map(|s| f64::from(s.queue)).sum::<f64>() / n,
            mean_speed: o.seconds.iter().map(|s| f64::from(s.speed)).sum::<f64>() / n,
            wall_s,
        }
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

pub fn write_text(path: &Path, text: &str) -> Result<()> {
    networks::write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

pub fn write_curve(path: &Path, rows: &[CurveRow]) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{}", e.error()))?;
    networks::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

pub fn read_curve(path: &Path) -> Result<Vec<CurveRow>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let mut r = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    r.deserialize().collect::<Result<Vec<CurveRow>, _>>().with_context(|| format!("parsing {}", path.display()))
}

/// Writes a checkpoint of `controller` after `state.episode` episodes into `dir/checkpoints`.
pub fn save_checkpoint(dir: &Path, controller: &Controller, state: &CheckpointState, keep: usize) -> Result<PathBuf> {
    save_checkpoint_with(dir, state, keep, |tmp| {
        let bytes = controller.save().with_context(|| format!("saving the state of `{}`", controller.name()))?;
        networks::write_atomic(&tmp.join("controller.bin"), &bytes).context("writing controller.bin")
    })
}

/// Writes a checkpoint folder `dir/checkpoints/epNNNNNN`: `write` fills a temporary folder, then
/// `state.json` is added, the folder renamed into place and `latest` pointed at it. Keeps the
/// newest `keep`.
pub fn save_checkpoint_with(
    dir: &Path,
    state: &CheckpointState,
    keep: usize,
    write: impl FnOnce(&Path) -> Result<()>,
) -> Result<PathBuf> {
    let root = dir.join("checkpoints");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("ep{:06}", state.episode);
    let tmp = root.join(format!(".{name}.tmp{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    write(&tmp)?;
    write_text(&tmp.join("state.json"), &serde_json::to_string_pretty(state)?)?;
    let final_dir = root.join(&name);
    let _ = std::fs::remove_dir_all(&final_dir);
    std::fs::rename(&tmp, &final_dir).with_context(|| format!("moving the checkpoint into {}", final_dir.display()))?;
    write_text(&root.join("latest"), &name)?;
    let mut all: Vec<PathBuf> = std::fs::read_dir(&root)?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("ep")))
        .collect();
    all.sort();
    while all.len() > keep {
        let old = all.remove(0);
        let _ = std::fs::remove_dir_all(old);
    }
    Ok(final_dir)
}

/// The newest checkpoint folder of a phase output, if any (`checkpoints/latest`).
pub fn latest_checkpoint(dir: &Path) -> Option<PathBuf> {
    let name = std::fs::read_to_string(dir.join("checkpoints/latest")).ok()?;
    let d = dir.join("checkpoints").join(name.trim());
    d.join("state.json").exists().then_some(d)
}

/// Resolves a checkpoint folder: a training output (its `checkpoints/latest`) or one checkpoint.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.join("controller.bin").exists() {
        return Ok(path.to_path_buf());
    }
    let latest = path.join("checkpoints/latest");
    let name = std::fs::read_to_string(&latest).with_context(|| {
        format!(
            "{} is neither a checkpoint (no controller.bin) nor a training folder (no checkpoints/latest)",
            path.display()
        )
    })?;
    let dir = path.join("checkpoints").join(name.trim());
    if !dir.join("controller.bin").exists() {
        bail!("{} names {}, which has no controller.bin", latest.display(), dir.display());
    }
    Ok(dir)
}

/// Reads a checkpoint: its bookkeeping and the plugin's bytes.
pub fn read_checkpoint(dir: &Path) -> Result<(CheckpointState, Vec<u8>)> {
    let state: CheckpointState = serde_json::from_str(
        &std::fs::read_to_string(dir.join("state.json"))
            .with_context(|| format!("reading {}/state.json", dir.display()))?,
    )
    .with_context(|| format!("parsing {}/state.json", dir.display()))?;
    let bytes = std::fs::read(dir.join("controller.bin"))
        .with_context(|| format!("reading {}/controller.bin", dir.display()))?;
    Ok((state, bytes))
}

/// Loads a checkpoint into `controller`, after checking it belongs to this plugin and network.
pub fn load_into(controller: &mut Controller, dir: &Path, network: &str) -> Result<CheckpointState> {
    let (state, bytes) = read_checkpoint(dir)?;
    if state.plugin != controller.name() {
        bail!("checkpoint {} is of plugin `{}`, not `{}`", dir.display(), state.plugin, controller.name());
    }
    if state.network != network {
        bail!("checkpoint {} was trained on network {}, not {}", dir.display(), state.network, network);
    }
    controller.load(&bytes).with_context(|| format!("loading {} into `{}`", dir.display(), controller.name()))?;
    Ok(state)
}

/// The training loop's callbacks.
pub trait TrainObserver {
    fn decision(&mut self) {}
    fn episode(&mut self, _row: &CurveRow, _stats: &[(String, f64)]) -> Result<()> {
        Ok(())
    }
}

/// Trains `controller` from `start` completed episodes to `spec.episodes`, checkpointing every
/// `every` episodes and at the end.
pub fn train(
    env: &mut TrafficEnv,
    controller: &mut Controller,
    spec: &TrainSpec,
    dir: &Path,
    start: u64,
    every: u64,
    observer: &mut dyn TrainObserver,
) -> Result<Vec<CurveRow>> {
    let schedule = spec.schedule(env.scenario().training_groups.len())?;
    let per_episode = decisions_per_window() * schedule.len() as u64;
    let curve_path = dir.join("curve.csv");
    let mut rows: Vec<CurveRow> = read_curve(&curve_path)?.into_iter().filter(|r| r.episode <= start).collect();
    let started = std::time::Instant::now();
    let wall0 = rows.last().map_or(0.0, |r| r.wall_s);
    for ep in start..spec.episodes {
        let plan = train_plan(spec.seed, ep, &schedule);
        let out = run_episode(env, controller, &plan, || observer.decision())
            .with_context(|| format!("training `{}`, episode {}", controller.name(), ep + 1))?;
        let row = CurveRow::from_outcome(ep + 1, (ep + 1) * per_episode, &out, wall0 + started.elapsed().as_secs_f64());
        let stats = mean_stats(&out.updates);
        observer.episode(&row, &stats)?;
        rows.push(row);
        write_curve(&curve_path, &rows)?;
        if (ep + 1) % every.max(1) == 0 || ep + 1 == spec.episodes {
            let state = CheckpointState {
                plugin: spec.plugin.clone(),
                network: spec.network.clone(),
                phase: spec.phase.clone(),
                seed: spec.seed,
                episode: ep + 1,
                steps: (ep + 1) * per_episode,
            };
            save_checkpoint(dir, controller, &state, 3)?;
        }
    }
    Ok(rows)
}

/// Checks that a resumed run is the run it claims to continue.
pub fn check_resume(saved: &TrainSpec, now: &TrainSpec) -> Result<()> {
    let fields = [
        ("plugin", &saved.plugin, &now.plugin),
        ("network", &saved.network, &now.network),
        ("phase", &saved.phase, &now.phase),
        ("config", &saved.config, &now.config),
        ("environment config", &saved.env_config, &now.env_config),
    ];
    if saved.windows != now.windows {
        bail!(
            "cannot resume: the run was started with windows {:?}, this command has {:?}",
            saved.windows,
            now.windows
        );
    }
    same_run(&fields, saved.seed, now.seed)
}

/// Fails naming the first of `fields` (what, saved, now) that differs, or the seed.
pub fn same_run(fields: &[(&str, &String, &String)], saved_seed: u64, now_seed: u64) -> Result<()> {
    for (what, a, b) in fields {
        if a != b {
            bail!("cannot resume: the run was started with {what} {a:?}, this command has {b:?}");
        }
    }
    if saved_seed != now_seed {
        bail!("cannot resume: the run was started with --seed {saved_seed}, this command has {now_seed}");
    }
    Ok(())
}

/// Opens `--plugin` and makes a controller, for training or evaluation.
pub fn make_controller(lib: &PluginLibrary, env: &TrafficEnv, config: &str, master: u64) -> Result<Controller> {
    lib.controller(env.spec(), config, derive(master, Stream::PluginInit, &[0]))
        .with_context(|| format!("creating controller `{}` from {}", lib.name(), lib.path.display()))
}
