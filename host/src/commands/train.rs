//! `host train`, and Phase I inside `host run` for a learning controller.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use host::env::TrafficEnv;
use host::eval::EvalBudget;
use host::plugin::PluginLibrary;
use host::records::{JsonlSink, Record, RecordSink};
use host::rollout::decisions_per_window;
use host::train::{
    budget_episodes, check_resume, load_into, make_controller, resolve_checkpoint, train, CurveRow, TrainObserver,
    TrainSpec,
};

use host::phases::Phase;
use host::report::{EstimatorSection, LearnedWeights};

use super::evaluate::{evaluate_entries_with, Entry};
use super::{parse_plugin_arg, progress};

/// What `host train` was asked for.
pub struct TrainRequest<'a> {
    pub plugin: Option<&'a str>,
    pub network: &'a str,
    pub phase: &'a str,
    pub episodes: Option<u64>,
    pub steps: Option<u64>,
    pub budget: Option<&'a str>,
    pub seed: u64,
    pub out: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    pub checkpoint_every: u64,
    pub demand_dir: Option<&'a Path>,
    pub env_config: Option<&'a Path>,
    /// 1-based groups of an episode's windows; empty = Phase I's full cycle.
    pub windows: Vec<usize>,
}

#[derive(serde::Serialize)]
struct EpisodeDone<'a> {
    row: &'a CurveRow,
    stats: &'a [(String, f64)],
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
    first: Option<CurveRow>,
}

impl TrainObserver for Progress {
    fn decision(&mut self) {
        self.bar.inc(1);
    }
    fn episode(&mut self, row: &CurveRow, stats: &[(String, f64)]) -> Result<()> {
        self.bar
            .set_message(format!("episode {} queue {:.1} speed {:.2}", row.episode, row.mean_queue, row.mean_speed));
        self.first.get_or_insert_with(|| row.clone());
        self.sink.write(&EpisodeDone { row, stats, rss_mb: host::memory_mb().map(|m| m.0) })?;
        Ok(())
    }
}

fn target_episodes(r: &TrainRequest, per_episode: u64, saved: Option<u64>) -> Result<u64> {
    if let Some(e) = r.episodes {
        return Ok(e);
    }
    if let Some(s) = r.steps {
        return Ok(s.div_ceil(per_episode));
    }
    match (r.budget, saved) {
        (Some(b), _) => {
            budget_episodes(b, per_episode).with_context(|| format!("unknown budget {b:?}; use smoke, quick or paper"))
        }
        (None, Some(e)) => Ok(e),
        (None, None) => Ok(budget_episodes("quick", per_episode).unwrap_or(120)),
    }
}

/// Runs (or resumes) a Phase I training; returns the output folder.
pub fn run(r: &TrainRequest) -> Result<PathBuf> {
    if r.phase != "baseline" {
        bail!("phase {:?} is not available; `baseline` (Phase I) is", r.phase);
    }
    let saved: Option<TrainSpec> = match &r.resume {
        Some(dir) => {
            let p = dir.join("train.json");
            let text = std::fs::read_to_string(&p)
                .with_context(|| format!("--resume {}: reading {}", dir.display(), p.display()))?;
            Some(serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?)
        }
        None => None,
    };
    let plugin_arg = match (r.plugin, &saved) {
        (Some(p), _) => parse_plugin_arg(p),
        (None, Some(s)) => parse_plugin_arg(&s.plugin_path),
        (None, None) => bail!("--plugin is required (or --resume DIR)"),
    };
    let (lib, config) = plugin_arg.open()?;
    if !lib.manifest.learns {
        bail!("`{}` does not learn; there is nothing to train (evaluate it with `host run`)", lib.name());
    }
    let config = config.or_else(|| saved.as_ref().map(|s| s.config.clone())).unwrap_or_default();
    let env_text = match r.env_config {
        Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading --env-config {}", p.display()))?,
        None => saved.as_ref().map(|s| s.env_config.clone()).unwrap_or_default(),
    };
    let mut scenario = host::scenario::load(r.network, r.demand_dir)?;
    if !env_text.is_empty() {
        scenario.apply_env_config(&env_text).map_err(|e| anyhow::anyhow!("environment config: {e}"))?;
    }
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let windows = if r.windows.is_empty() {
        saved.as_ref().map(|s| s.windows.clone()).unwrap_or_default()
    } else {
        r.windows.clone()
    };
    let n_windows = if windows.is_empty() { env.scenario().training_groups.len() } else { windows.len() };
    let per_episode = decisions_per_window() * n_windows as u64;
    let episodes = target_episodes(r, per_episode, saved.as_ref().map(|s| s.episodes))?;
    let spec = TrainSpec {
        phase: r.phase.to_string(),
        plugin: lib.name().to_string(),
        plugin_version: lib.manifest.version.to_string(),
        plugin_path: lib.path.display().to_string(),
        config: config.clone(),
        network: env.scenario().name.clone(),
        seed: r.seed,
        episodes,
        windows,
        env_config: env_text,
    };
    spec.schedule(env.scenario().training_groups.len())?;
    let dir = match (&r.resume, &r.out) {
        (Some(d), _) => d.clone(),
        (None, Some(o)) => o.clone(),
        (None, None) => PathBuf::from(format!("out/train-{}-{}-seed{}", spec.plugin, spec.network, spec.seed)),
    };
    let mut controller = make_controller(&lib, &env, &config, r.seed)?;
    let start = match &saved {
        Some(s) => {
            check_resume(s, &spec)?;
            match resolve_checkpoint(&dir) {
                Ok(ck) => load_into(&mut controller, &ck, &spec.network)?.episode,
                // Interrupted before the first checkpoint: start over.
                Err(_) => 0,
            }
        }
        None => {
            if dir.join("train.json").exists() {
                bail!(
                    "{} already holds a training run; continue it with --resume {} or choose another --out",
                    dir.display(),
                    dir.display()
                );
            }
            0
        }
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    networks::write_atomic(&dir.join("train.json"), serde_json::to_string_pretty(&spec)?.as_bytes())
        .with_context(|| format!("writing {}/train.json", dir.display()))?;
    if start >= episodes {
        eprintln!("{}: already trained for {start} episodes (target {episodes})", dir.display());
        return Ok(dir);
    }
    let events = dir.join("events.jsonl");
    let sink = JsonlSink::append(&events).with_context(|| format!("writing {}", events.display()))?;
    let bar = progress((episodes - start) * per_episode, &spec.plugin);
    let mut obs = Progress { bar, sink, first: None };
    let rows = train(&mut env, &mut controller, &spec, &dir, start, r.checkpoint_every, &mut obs)?;
    obs.bar.finish_and_clear();
    if let (Some(first), Some(last)) = (obs.first.as_ref(), rows.last()) {
        eprintln!(
            "trained `{}` episodes {}..{}: mean queue {:.1} -> {:.1}, mean speed {:.2} -> {:.2} m/s; checkpoints in {}",
            spec.plugin,
            first.episode,
            last.episode,
            first.mean_queue,
            last.mean_queue,
            first.mean_speed,
            last.mean_speed,
            dir.join("checkpoints").display()
        );
    }
    Ok(dir)
}

/// `host run` for a learning plugin: Phase I → Phase II → Phase III (→ the random-mixture
/// ablation) on the budget, then the Phase I and the DR controllers evaluated on every group with
/// identical seeds. Every phase resumes from its checkpoints and a finished phase is skipped, so
/// rerunning the same command continues an interrupted run.
pub fn run_learning(
    plugin: &str,
    lib: &PluginLibrary,
    common_out: &Path,
    c: &crate::Common,
    est: &crate::EstimatorArgs,
    ablation: bool,
    eval: EvalBudget,
) -> Result<()> {
    let (network, demand_dir, seed, budget_name) =
        (c.network.as_str(), c.demand_dir.as_deref(), c.seed, c.budget.as_str());
    // Fail on a bad estimator config or backbone before hours of Phase I.
    let mut est_config = host::estimator::EstimatorConfig::parse("")?;
    if let Some(p) = &est.estimator_config {
        let text = std::fs::read_to_string(p).with_context(|| format!("reading --estimator-config {}", p.display()))?;
        est_config = host::estimator::EstimatorConfig::parse(&text)
            .with_context(|| format!("--estimator-config {}", p.display()))?;
    }
    if let Some(b) = &est.estimator {
        // Build it once on this network: a library that is no backbone, one that cannot serve
        // this network (cnn off a grid) or a bad backbone config is reported now.
        let (blib, bconfig) = parse_plugin_arg(b).open().with_context(|| format!("--estimator {b}"))?;
        let scenario = host::scenario::load_with(network, demand_dir, c.env_config.as_deref())?;
        let env = TrafficEnv::new(scenario).context("preparing the environment")?;
        est_config.create_backbone(&blib, env.spec(), &bconfig.unwrap_or_default(), 0)?;
    }
    let phase1 = common_out.join("phase1");
    let resume = phase1.join("train.json").exists().then(|| phase1.clone());
    let dir1 = run(&TrainRequest {
        plugin: Some(plugin),
        network,
        phase: "baseline",
        episodes: None,
        steps: None,
        budget: Some(budget_name),
        seed,
        out: if resume.is_some() { None } else { Some(phase1.clone()) },
        resume,
        checkpoint_every: 10,
        demand_dir,
        env_config: c.env_config.as_deref(),
        windows: Vec::new(),
    })?;
    let phase = |phase: Phase, out: PathBuf, estimator_from: Option<&Path>| -> Result<PathBuf> {
        super::phases::run(&super::phases::PhaseRequest {
            phase,
            plugin: Some(plugin),
            controller_from: Some(&dir1),
            estimator_from,
            backbone: est.estimator.as_deref(),
            estimator_config: est.estimator_config.as_deref(),
            episodes: None,
            budget: Some(budget_name),
            seed,
            out: Some(out),
            resume: None,
            checkpoint_every: 10,
            network,
            demand_dir,
            env_config: c.env_config.as_deref(),
        })
    };
    let dir2 = phase(Phase::Estimator, common_out.join("phase2"), None)?;
    let dir3 = phase(Phase::Robust, common_out.join("phase3"), Some(&dir2))?;
    let dir_ab = if ablation {
        Some(phase(Phase::RandomMixture, common_out.join("ablation-random-mixture"), None)?)
    } else {
        None
    };

    let scenario = host::scenario::load_with(network, demand_dir, c.env_config.as_deref())?;
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let spec: TrainSpec = serde_json::from_str(&std::fs::read_to_string(dir1.join("train.json"))?)?;
    let mut entries = vec![
        Entry::new(
            format!("{} (Phase I)", lib.name()),
            lib.clone(),
            spec.config.clone(),
            Some(resolve_checkpoint(&dir1)?),
        ),
        Entry::new(format!("{} (DR)", lib.name()), lib.clone(), spec.config.clone(), Some(resolve_checkpoint(&dir3)?)),
    ];
    if let Some(d) = &dir_ab {
        entries.push(Entry::new(
            format!("{} (random mixture)", lib.name()),
            lib.clone(),
            spec.config.clone(),
            Some(resolve_checkpoint(d)?),
        ));
    }
    let section = estimator_section(&env, &[("II (estimator)", &dir2), ("III (robust)", &dir3)])?;
    let report = evaluate_entries_with("run", &mut env, &entries, seed, eval, budget_name, common_out, section)?;
    print!("{}", report.markdown());
    eprintln!("report written to {}", common_out.join("report.md").display());
    Ok(())
}

/// The estimator's learned weights at the end of each phase, from the phases' windows.csv.
fn estimator_section(env: &TrafficEnv, phases: &[(&str, &Path)]) -> Result<Option<EstimatorSection>> {
    let groups: Vec<String> = env.scenario().training_groups.iter().map(|g| g.name.clone()).collect();
    let mut out = Vec::new();
    let mut backbone = String::new();
    for (name, dir) in phases {
        let spec = host::phases::read_spec(dir)?;
        backbone = spec.backbone.clone();
        let rows = host::phases::read_windows(&dir.join("windows.csv"), groups.len())?;
        // The last tenth of the phase, at least one and at most 20 episodes.
        let last = (spec.episodes / 10).clamp(1, 20);
        if let Some((sampled, mean_action)) = host::phases::learned_weights(&rows, last) {
            out.push(LearnedWeights {
                phase: name.to_string(),
                episodes: spec.episodes,
                last_episodes: last,
                sampled,
                mean_action,
            });
        }
    }
    Ok((!out.is_empty()).then_some(EstimatorSection { backbone, groups, phases: out }))
}
