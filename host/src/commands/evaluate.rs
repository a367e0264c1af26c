//! `host eval`, `host compare`, and the evaluation half of `host run`: every controller on every
//! demand group with identical seeds, then one report.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

use host::env::TrafficEnv;
use host::eval::{evaluate, EvalBudget};
use host::plugin::PluginLibrary;
use host::records::{JsonlSink, Record, RecordSink};
use host::report::{ControllerReport, EstimatorSection, GroupInfo, PluginInfo, Report, SCHEMA};
use host::rollout::decisions_per_window;
use host::train::{load_into, make_controller, resolve_checkpoint, TrainSpec};

use super::{parse_plugin_arg, progress};

/// One controller to evaluate.
pub struct Entry {
    pub label: String,
    pub lib: PluginLibrary,
    pub config: String,
    /// A checkpoint folder to load (learning controllers).
    pub checkpoint: Option<PathBuf>,
    /// Whether the config came from the command line (else a checkpoint's training config is used).
    explicit_config: bool,
}

impl Entry {
    pub fn new(label: String, lib: PluginLibrary, config: String, checkpoint: Option<PathBuf>) -> Self {
        Entry { label, lib, config, checkpoint, explicit_config: true }
    }
}

/// The training spec of a checkpoint's run, when it has one (`train.json` beside `checkpoints/`).
pub fn checkpoint_spec(dir: &Path) -> Option<TrainSpec> {
    let candidates = [dir.join("train.json"), dir.join("../../train.json")];
    candidates.iter().find_map(|p| std::fs::read_to_string(p).ok()).and_then(|t| serde_json::from_str(&t).ok())
}

/// Builds the entries of `--plugin` arguments, with `--checkpoint [LABEL=]DIR` arguments attached
/// by label (or to the only plugin). Loads every library before anything runs.
pub fn entries(plugins: &[String], checkpoints: &[String]) -> Result<Vec<Entry>> {
    let mut out = Vec::new();
    for a in plugins {
        let arg = parse_plugin_arg(a);
        let (lib, config) = arg.open()?;
        let label = arg.label.clone().unwrap_or_else(|| lib.name().to_string());
        let explicit_config = config.is_some();
        out.push(Entry { label, lib, config: config.unwrap_or_default(), checkpoint: None, explicit_config });
    }
    for c in checkpoints {
        let (label, dir) = match c.split_once('=') {
            Some((l, d)) if !l.contains('/') => (Some(l), d),
            _ => (None, c.as_str()),
        };
        let target = match label {
            Some(l) => out
                .iter_mut()
                .find(|e| e.label == l)
                .with_context(|| format!("--checkpoint {c}: no --plugin labelled {l}"))?,
            None if out.len() == 1 => &mut out[0],
            None => bail!("--checkpoint {c}: with several plugins, write --checkpoint LABEL=DIR"),
        };
        let dir = resolve_checkpoint(Path::new(dir))?;
        if !target.explicit_config {
            if let Some(spec) = checkpoint_spec(&dir) {
                target.config = spec.config;
            }
        }
        target.checkpoint = Some(dir);
    }
    for e in &out {
        if e.lib.manifest.learns && e.checkpoint.is_none() {
            bail!("`{}` is a learning controller: give --checkpoint DIR (a `host train` folder), or let `host run` train it", e.label);
        }
    }
    // Unique labels.
    for i in 0..out.len() {
        let mut n = 1;
        while out[..i].iter().any(|e| e.label == out[i].label) {
            n += 1;
            out[i].label = format!("{}#{n}", out[i].label.trim_end_matches(|c: char| c == '#' || c.is_ascii_digit()));
        }
    }
    Ok(out)
}

#[derive(serde::Serialize)]
struct GroupDone<'a> {
    controller: &'a str,
    group: &'a host::eval::GroupResult,
    rss_mb: Option<f64>,
}
impl Record for GroupDone<'_> {
    fn kind(&self) -> &'static str {
        "group"
    }
}

#[derive(serde::Serialize)]
struct RunStart<'a> {
    command: &'a str,
    network: &'a str,
    seed: u64,
    budget: EvalBudget,
    controllers: Vec<String>,
}
impl Record for RunStart<'_> {
    fn kind(&self) -> &'static str {
        "start"
    }
}

/// Evaluates `entries` on `env` and writes the report into `out`.
pub fn evaluate_entries(
    command: &str,
    env: &mut TrafficEnv,
    entries: &[Entry],
    seed: u64,
    budget: EvalBudget,
    budget_name: &str,
    out: &Path,
) -> Result<Report> {
    evaluate_entries_with(command, env, entries, seed, budget, budget_name, out, None)
}

/// [`evaluate_entries`] with the estimator's section of a DR run.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_entries_with(
    command: &str,
    env: &mut TrafficEnv,
    entries: &[Entry],
    seed: u64,
    budget: EvalBudget,
    budget_name: &str,
    out: &Path,
    estimator: Option<EstimatorSection>,
) -> Result<Report> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut sink =
        JsonlSink::create(&out.join("events.jsonl")).with_context(|| format!("writing to {}", out.display()))?;
    sink.write(&RunStart {
        command,
        network: &env.scenario().name,
        seed,
        budget,
        controllers: entries.iter().map(|e| e.label.clone()).collect(),
    })?;
    let n_groups = env.scenario().evaluation_groups().count() as u64;
    let per_episode = decisions_per_window() * budget.windows() as u64;
    let network = env.scenario().name.clone();
    let mut controllers = Vec::new();
    for e in entries {
        let mut controller = make_controller(&e.lib, env, &e.config, seed)?;
        if let Some(dir) = &e.checkpoint {
            load_into(&mut controller, dir, &network)?;
        }
        let bar = progress(n_groups * u64::from(budget.rollouts) * per_episode, &e.label);
        let started = Instant::now();
        let mut log_error = None;
        let groups = evaluate(
            env,
            &mut controller,
            seed,
            budget,
            || bar.inc(1),
            |g| {
                bar.set_message(format!("group {} {}", g.index, g.name));
                let rec = GroupDone { controller: &e.label, group: g, rss_mb: host::memory_mb().map(|m| m.0) };
                if let Err(err) = sink.write(&rec) {
                    log_error.get_or_insert(err);
                }
            },
        )
        .with_context(|| format!("evaluating `{}`", e.label))?;
        bar.finish_and_clear();
        if let Some(err) = log_error {
            return Err(err).context("writing events.jsonl");
        }
        let info = PluginInfo {
            name: e.lib.name().to_string(),
            version: e.lib.manifest.version.to_string(),
            abi_version: e.lib.abi_version.clone(),
            path: e.lib.path.display().to_string(),
            config: e.config.clone(),
        };
        controllers.push(ControllerReport::new(e.label.clone(), info, groups, started.elapsed().as_secs_f64()));
    }
    let n_train = env.scenario().training_groups.len();
    let mut report = Report {
        schema: SCHEMA,
        network,
        seed,
        budget_name: budget_name.to_string(),
        budget,
        host_version: env!("CARGO_PKG_VERSION"),
        groups: env
            .scenario()
            .evaluation_groups()
            .enumerate()
            .map(|(i, g)| GroupInfo { index: i + 1, name: g.name.clone(), unseen: i >= n_train })
            .collect(),
        unroutable_pairs: env.unroutable_pairs().into_iter().cloned().collect(),
        controllers,
        estimator,
        figures: Vec::new(),
        figures_note: None,
    };
    report.write(out)?;
    Ok(report)
}
