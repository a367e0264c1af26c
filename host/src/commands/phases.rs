//! `host train --phase estimator|robust|random-mixture`, and Phases II–III inside `host run`.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use host::env::TrafficEnv;
use host::estimator::{Estimator, EstimatorConfig};
use host::phases::{self, read_spec, run_phase, write_spec, Phase, PhaseObserver, PhaseRow, PhaseSpec};
use host::plugin::PluginLibrary;
use host::records::{JsonlSink, Record, RecordSink};
use host::rollout::decisions_per_window;
use host::seeds::{derive, Stream};
use host::train::{latest_checkpoint, load_into, make_controller, resolve_checkpoint};

use super::evaluate::checkpoint_spec;
use super::{parse_plugin_arg, progress};

/// What a phase run was asked for.
pub struct PhaseRequest<'a> {
    pub phase: Phase,
    /// `--plugin`; taken from the Phase I run when omitted.
    pub plugin: Option<&'a str>,
    /// The Phase I output (or one checkpoint) the controller starts from.
    pub controller_from: Option<&'a Path>,
    /// Phase III: the Phase II output the estimator starts from.
    pub estimator_from: Option<&'a Path>,
    /// `--estimator NAME_OR_PATH[@CONFIG.toml]`; default: cnn on a grid, gcn elsewhere.
    pub backbone: Option<&'a str>,
    pub estimator_config: Option<&'a Path>,
    pub episodes: Option<u64>,
    pub budget: Option<&'a str>,
    pub seed: u64,
    pub out: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    pub checkpoint_every: u64,
    pub network: &'a str,
    pub demand_dir: Option<&'a Path>,
    pub env_config: Option<&'a Path>,
}

#[derive(serde::Serialize)]
struct EpisodeDone<'a> {
    row: &'a PhaseRow,
    rss_mb: Option<f64>,
}
impl Record for EpisodeDone<'_> {
    fn kind(&self) -> &'static str {
        "episode"
    }
}

struct Progress {
    bar: indicatif::ProgressBar,
    sink: JsonlSink,
}

impl PhaseObserver for Progress {
    fn decision(&mut self) {
        self.bar.inc(1);
    }
    fn episode(&mut self, row: &PhaseRow) -> Result<()> {
        let top = row
            .weights
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, w)| format!("w{}={:.2}", k + 1, w));
        self.bar.set_message(format!(
            "episode {} queue {:.1} r_cb {:.3e} {}",
            row.episode,
            row.mean_queue,
            row.estimator_reward,
            top.unwrap_or_default()
        ));
        self.sink.write(&EpisodeDone { row, rss_mb: host::memory_mb().map(|m| m.0) })?;
        Ok(())
    }
}

fn read_text(p: Option<&Path>, what: &str) -> Result<Option<String>> {
    p.map(|p| std::fs::read_to_string(p).with_context(|| format!("reading {what} {}", p.display()))).transpose()
}

/// Runs (or resumes, or skips when finished) one phase; returns its output folder.
pub fn run(r: &PhaseRequest) -> Result<PathBuf> {
    let saved = match &r.resume {
        Some(d) => Some(read_spec(d).with_context(|| format!("--resume {}", d.display()))?),
        None => r.out.as_ref().filter(|o| o.join("phase.json").exists()).map(|o| read_spec(o)).transpose()?,
    };
    if let Some(s) = &saved {
        if s.phase != r.phase {
            bail!(
                "cannot resume: that folder holds phase {}, this command is phase {}",
                s.phase.name(),
                r.phase.name()
            );
        }
    }
    // The controller: the plugin and the checkpoint it starts from.
    let controller_from = match (r.controller_from, &saved) {
        (Some(p), _) => {
            resolve_checkpoint(p).with_context(|| format!("phase {} needs a Phase I checkpoint", r.phase.name()))?
        }
        (None, Some(s)) => PathBuf::from(&s.controller_from),
        (None, None) => bail!(
            "phase {} starts from a trained controller: give --controller-from DIR (a Phase I `host train` folder)",
            r.phase.name()
        ),
    };
    let phase1 = checkpoint_spec(&controller_from);
    let plugin_arg = match (r.plugin, &saved, &phase1) {
        (Some(p), _, _) => p.to_string(),
        (None, Some(s), _) => s.plugin_path.clone(),
        (None, None, Some(t)) => t.plugin_path.clone(),
        (None, None, None) => {
            bail!("--plugin is required ({} has no train.json to take it from)", controller_from.display())
        }
    };
    let (lib, config) = parse_plugin_arg(&plugin_arg).open()?;
    if !lib.manifest.learns {
        bail!("`{}` does not learn; Phases II and III are for learning controllers", lib.name());
    }
    let config = config
        .or_else(|| saved.as_ref().map(|s| s.config.clone()))
        .or_else(|| phase1.as_ref().map(|t| t.config.clone()))
        .unwrap_or_default();
    let env_text = match read_text(r.env_config, "--env-config")? {
        Some(t) => t,
        None => saved
            .as_ref()
            .map(|s| s.env_config.clone())
            .or_else(|| phase1.as_ref().map(|t| t.env_config.clone()))
            .unwrap_or_default(),
    };
    let mut scenario = host::scenario::load(r.network, r.demand_dir)?;
    if !env_text.is_empty() {
        scenario.apply_env_config(&env_text).map_err(|e| anyhow::anyhow!("environment config: {e}"))?;
    }
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let network = env.scenario().name.clone();
    if let Some(t) = &phase1 {
        if t.env_config != env_text {
            bail!("the environment config differs from the one {} was trained with", controller_from.display());
        }
    }

    // The estimator: backbone plugin and host-side config.
    let est_text = match read_text(r.estimator_config, "--estimator-config")? {
        Some(t) => t,
        None => saved.as_ref().map(|s| s.estimator_config.clone()).unwrap_or_default(),
    };
    let est_config = EstimatorConfig::parse(&est_text).context("estimator config")?;
    let estimator_from = match (r.estimator_from, &saved) {
        (Some(p), _) => Some(p.to_path_buf()),
        (None, Some(s)) if !s.estimator_from.is_empty() => Some(PathBuf::from(&s.estimator_from)),
        _ => None,
    };
    let backbone_arg = match (r.backbone, &saved) {
        (Some(b), _) => b.to_string(),
        (None, Some(s)) if !s.backbone_path.is_empty() => s.backbone_path.clone(),
        _ => {
            let from_ii = estimator_from
                .as_ref()
                .and_then(|d| read_spec(d).ok())
                .map(|s| s.backbone_path)
                .filter(|p| !p.is_empty());
            from_ii.unwrap_or_else(|| {
                if matches!(env.spec().layout, plugin_api::Layout::Grid { .. }) {
                    "cnn".into()
                } else {
                    "gcn".into()
                }
            })
        }
    };
    let mut backbone_lib: Option<(PluginLibrary, String)> = None;
    if r.phase.uses_estimator() {
        let arg = parse_plugin_arg(&backbone_arg);
        let (blib, bconfig) = arg.open().with_context(|| format!("--estimator {backbone_arg}"))?;
        let bconfig = bconfig.or_else(|| saved.as_ref().map(|s| s.backbone_config.clone())).unwrap_or_default();
        backbone_lib = Some((blib, bconfig));
    }
    let episodes = match (r.episodes, r.budget, &saved) {
        (Some(e), _, _) => e,
        (None, Some(b), _) => phases::budget_episodes(r.phase, b)
            .with_context(|| format!("unknown budget {b:?}; use smoke, quick or paper"))?,
        (None, None, Some(s)) => s.episodes,
        (None, None, None) => phases::budget_episodes(r.phase, "quick").unwrap_or(40),
    };
    let spec = PhaseSpec {
        phase: r.phase,
        plugin: lib.name().to_string(),
        plugin_version: lib.manifest.version.to_string(),
        plugin_path: lib.path.display().to_string(),
        config: config.clone(),
        network: network.clone(),
        seed: r.seed,
        episodes,
        env_config: env_text,
        backbone: backbone_lib.as_ref().map(|(l, _)| l.name().to_string()).unwrap_or_default(),
        backbone_path: backbone_lib.as_ref().map(|(l, _)| l.path.display().to_string()).unwrap_or_default(),
        backbone_config: backbone_lib.as_ref().map(|(_, c)| c.clone()).unwrap_or_default(),
        estimator_config: est_text,
        controller_from: controller_from.display().to_string(),
        estimator_from: estimator_from.as_ref().map(|p| p.display().to_string()).unwrap_or_default(),
    };
    let dir = match (&r.resume, &r.out) {
        (Some(d), _) => d.clone(),
        (None, Some(o)) => o.clone(),
        (None, None) => PathBuf::from(format!("out/{}-{}-{}-seed{}", r.phase.name(), spec.plugin, network, r.seed)),
    };
    if let Some(s) = &saved {
        s.check_resume(&spec)?;
    }

    // Build everything, and check every checkpoint, before the first episode.
    let mut controller = make_controller(&lib, &env, &config, r.seed)?;
    let mut estimator = match &backbone_lib {
        Some((blib, bconfig)) => {
            let backbone =
                est_config.create_backbone(blib, env.spec(), bconfig, derive(r.seed, Stream::PluginInit, &[1]))?;
            Some(Estimator::new(backbone, est_config.clone(), env.spec()))
        }
        None => None,
    };
    let own = if saved.is_some() { latest_checkpoint(&dir) } else { None };
    let start = match &own {
        Some(ck) => {
            let state = if r.phase.controller_learns() {
                load_into(&mut controller, ck, &network)?
            } else {
                load_into(&mut controller, &controller_from, &network)?;
                serde_json::from_str(&std::fs::read_to_string(ck.join("state.json"))?)?
            };
            if let Some(e) = estimator.as_mut() {
                e.load(ck)?;
            }
            state.episode
        }
        None => {
            if saved.is_none() && dir.join("phase.json").exists() {
                bail!("{} already holds a run; continue it with --resume {}", dir.display(), dir.display());
            }
            load_into(&mut controller, &controller_from, &network)
                .with_context(|| format!("starting phase {} from {}", r.phase.name(), controller_from.display()))?;
            if let (Some(e), Some(from)) = (estimator.as_mut(), &estimator_from) {
                let ck = latest_checkpoint(from)
                    .filter(|c| c.join("estimator.json").exists())
                    .with_context(|| format!("{} has no estimator checkpoint (run Phase II first)", from.display()))?;
                e.load(&ck).with_context(|| format!("starting phase {} from {}", r.phase.name(), ck.display()))?;
            } else if r.phase == Phase::Robust {
                bail!("phase robust (III) starts from a Phase II estimator: give --estimator-from DIR");
            }
            0
        }
    };
    write_spec(&dir, &spec)?;
    if start >= episodes {
        eprintln!("{}: phase {} already ran {start} episodes (target {episodes})", dir.display(), r.phase.name());
        return Ok(dir);
    }
    let events = dir.join("events.jsonl");
    let sink = JsonlSink::append(&events).with_context(|| format!("writing {}", events.display()))?;
    let k = env.scenario().training_groups.len() as u64;
    let bar = progress((episodes - start) * decisions_per_window() * k, &format!("{} {}", spec.plugin, r.phase.name()));
    let mut obs = Progress { bar, sink };
    let rows =
        run_phase(&mut env, &mut controller, estimator.as_mut(), &spec, &dir, start, r.checkpoint_every, &mut obs)?;
    obs.bar.finish_and_clear();
    if let (Some(first), Some(last)) = (rows.iter().find(|x| x.episode == start + 1), rows.last()) {
        eprintln!(
            "phase {} of `{}`, episodes {}..{}: queue {:.1} -> {:.1}, estimator reward {:.4e} -> {:.4e}; output in {}",
            r.phase.name(),
            spec.plugin,
            first.episode,
            last.episode,
            first.mean_queue,
            last.mean_queue,
            first.estimator_reward,
            last.estimator_reward,
            dir.display()
        );
    }
    Ok(dir)
}
