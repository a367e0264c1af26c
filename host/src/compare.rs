//! Evaluating controllers side by side: every entry on every demand group with identical seeds
//! (the protocol of [`crate::eval`]), then one report. `host eval`, `host compare` and the
//! evaluation that ends `host run` all come here.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::checkpoint;
use crate::env::TrafficEnv;
use crate::env::{EpisodeStats, SecondRecord};
use crate::eval::{aggregate, eval_plan, evaluate, EvalBudget, EvalObserver, GroupResult};
use crate::phases::spec::of_checkpoint;
use crate::plugin::{make_controller, LoadedPlugin, PluginLibrary};
use crate::records::{JsonlSink, Record, RecordSink};
use crate::report::{ControllerReport, EstimatorSection, GroupInfo, PluginInfo, Report, SCHEMA};
use crate::rollout::decisions_per_window;
use crate::worker::pool::{self, EpisodeTask};
use crate::worker::protocol::{ControllerSource, PlanData, ScenarioSource};
use crate::worker::WorkerOptions;

/// One controller to evaluate.
#[derive(Debug, Clone)]
pub struct Entry {
    pub label: String,
    pub lib: PluginLibrary,
    pub config: String,
    /// A checkpoint folder to load (learning controllers).
    pub checkpoint: Option<PathBuf>,
}

/// The entries of `--plugin` arguments, with `--checkpoint [LABEL=]DIR` arguments attached by
/// label (or to the only plugin). A checkpoint brings its run's config unless the plugin
/// argument names one. Labels are made unique.
pub fn entries(plugins: &[LoadedPlugin], checkpoints: &[String]) -> Result<Vec<Entry>> {
    let mut out: Vec<(Entry, bool)> = plugins
        .iter()
        .map(|p| {
            let e = Entry {
                label: p.label(),
                lib: p.lib.clone(),
                config: p.config.clone().unwrap_or_default(),
                checkpoint: None,
            };
            (e, p.config.is_some())
        })
        .collect();
    for c in checkpoints {
        let (label, dir) = match c.split_once('=') {
            Some((l, d)) if !l.contains('/') => (Some(l), d),
            _ => (None, c.as_str()),
        };
        let n = out.len();
        let (target, explicit_config) = match label {
            Some(l) => out
                .iter_mut()
                .find(|(e, _)| e.label == l)
                .map(|(e, x)| (e, *x))
                .with_context(|| format!("--checkpoint {c}: no --plugin labelled {l}"))?,
            None if n == 1 => {
                let explicit = out[0].1;
                (&mut out[0].0, explicit)
            }
            None => bail!("--checkpoint {c}: with several plugins, write --checkpoint LABEL=DIR"),
        };
        let dir = checkpoint::resolve(Path::new(dir))?;
        if !explicit_config {
            if let Some(spec) = of_checkpoint(&dir) {
                target.config = spec.config;
            }
        }
        target.checkpoint = Some(dir);
    }
    let mut out: Vec<Entry> = out.into_iter().map(|(e, _)| e).collect();
    for e in &out {
        if e.lib.manifest.kind != plugin_api::PluginKind::Controller {
            bail!("`{}` is an estimator backbone, not a controller (give it to `host run --estimator`)", e.label);
        }
        if e.lib.manifest.learns && e.checkpoint.is_none() {
            bail!("`{}` is a learning controller: give --checkpoint DIR (a `host train` folder), or let `host run` train it", e.label);
        }
    }
    for i in 0..out.len() {
        let mut n = 1;
        while out[..i].iter().any(|e| e.label == out[i].label) {
            n += 1;
            out[i].label = format!("{}#{n}", out[i].label.trim_end_matches(|c: char| c == '#' || c.is_ascii_digit()));
        }
    }
    Ok(out)
}

/// Passes the loop's callbacks on and logs every finished group to events.jsonl.
struct Logged<'a> {
    inner: &'a mut dyn EvalObserver,
    sink: &'a mut JsonlSink,
    label: &'a str,
    error: Option<std::io::Error>,
}

impl EvalObserver for Logged<'_> {
    fn decision(&mut self) {
        self.inner.decision();
    }
    fn group(&mut self, g: &GroupResult) {
        self.inner.group(g);
        let rec = GroupDone {
            controller: self.label,
            group: g,
            rss_mb: crate::memory_mb().map(|m| m.0),
            worker_rss_mb: None,
        };
        if let Err(err) = self.sink.write(&rec) {
            self.error.get_or_insert(err);
        }
    }
}

#[derive(serde::Serialize)]
struct GroupDone<'a> {
    controller: &'a str,
    group: &'a GroupResult,
    /// Resident memory of this process, and (with workers) the largest of the workers that ran
    /// the group's rollouts.
    rss_mb: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    worker_rss_mb: Option<f64>,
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

#[derive(serde::Serialize)]
struct ControllerDone<'a> {
    controller: &'a str,
    wall_s: f64,
}
impl Record for ControllerDone<'_> {
    fn kind(&self) -> &'static str {
        "controller"
    }
}

/// What an evaluation is.
pub struct Evaluation<'a> {
    /// The command, recorded in events.jsonl.
    pub command: &'a str,
    pub seed: u64,
    pub budget: EvalBudget,
    pub budget_name: &'a str,
    pub out: &'a Path,
    /// The estimator's section of a DR run.
    pub estimator: Option<EstimatorSection>,
    /// Worker processes, and the scenario they rebuild (required when there is more than one).
    pub workers: WorkerOptions,
    pub source: Option<ScenarioSource>,
}

/// Per entry: its group results and the wall seconds its episodes took.
type EntryResults = Vec<(Vec<GroupResult>, f64)>;

/// Every entry's episodes one after another in this process.
fn in_process(
    env: &mut TrafficEnv,
    entries: &[Entry],
    live: Vec<crate::plugin::Controller>,
    e: &Evaluation,
    sink: &mut JsonlSink,
    observer: &mut dyn EvalObserver,
) -> Result<EntryResults> {
    let n_groups = env.scenario().evaluation_groups().count() as u64;
    let per_episode = decisions_per_window() * e.budget.windows() as u64;
    let mut out = Vec::new();
    for (entry, mut controller) in entries.iter().zip(live) {
        observer.start(&entry.label, n_groups * u64::from(e.budget.rollouts) * per_episode);
        let started = Instant::now();
        let mut logged = Logged { inner: &mut *observer, sink: &mut *sink, label: &entry.label, error: None };
        let groups = evaluate(env, &mut controller, e.seed, e.budget, &mut logged)
            .with_context(|| format!("evaluating `{}`", entry.label))?;
        let log_error = logged.error.take();
        observer.finish();
        if let Some(err) = log_error {
            return Err(err).context("writing events.jsonl");
        }
        out.push((groups, started.elapsed().as_secs_f64()));
    }
    Ok(out)
}

/// Every (entry, group, rollout) episode spread over worker processes; each group aggregated
/// from its rollouts in rollout order, so the results are those of [`in_process`].
fn in_workers(
    env: &TrafficEnv,
    entries: &[Entry],
    e: &Evaluation,
    source: &ScenarioSource,
    sink: &mut JsonlSink,
    observer: &mut dyn EvalObserver,
) -> Result<EntryResults> {
    let names: Vec<String> = env.scenario().evaluation_groups().map(|g| g.name.clone()).collect();
    let n_train = env.scenario().training_groups.len();
    let rollouts = e.budget.rollouts as usize;
    let sources: Vec<ControllerSource> = entries
        .iter()
        .map(|x| ControllerSource {
            library: x.lib.path.clone(),
            config: x.config.clone(),
            checkpoint: x.checkpoint.clone(),
            master_seed: e.seed,
        })
        .collect();
    let mut tasks = Vec::new();
    for (i, entry) in entries.iter().enumerate() {
        for (g, name) in names.iter().enumerate() {
            for r in 0..e.budget.rollouts {
                tasks.push(EpisodeTask {
                    controller: i,
                    plan: PlanData::from(&eval_plan(e.seed, g, r, e.budget)),
                    horizon_s: e.budget.horizon_s,
                    label: format!("evaluating `{}`, group {} {name}, rollout {}", entry.label, g + 1, r + 1),
                });
            }
        }
    }
    let per_episode = decisions_per_window() * e.budget.windows() as u64;
    observer.start("evaluation", tasks.len() as u64 * per_episode);
    let per_entry = names.len() * rollouts;
    let mut left = vec![rollouts; entries.len() * names.len()];
    let mut finished: Vec<Option<(Vec<SecondRecord>, EpisodeStats)>> = vec![None; tasks.len()];
    let mut worker_rss = vec![0.0f64; tasks.len()];
    let mut log_error = None;
    let results = pool::run_episodes(&e.workers, e.workers.workers, source, &sources, &tasks, &mut |t, r| {
        for _ in 0..per_episode {
            observer.decision();
        }
        finished[t] = Some((r.seconds.clone(), r.stats.clone()));
        worker_rss[t] = r.rss_mb;
        let (i, g) = (t / per_entry, (t % per_entry) / rollouts);
        left[i * names.len() + g] -= 1;
        if left[i * names.len() + g] == 0 {
            let first = i * per_entry + g * rollouts;
            let group: Vec<_> = finished[first..first + rollouts].iter().flatten().cloned().collect();
            let result = aggregate(g + 1, &names[g], g >= n_train, &group);
            observer.group(&result);
            let rss = worker_rss[first..first + rollouts].iter().copied().fold(f64::NAN, f64::max);
            let rec = GroupDone {
                controller: &entries[i].label,
                group: &result,
                rss_mb: crate::memory_mb().map(|m| m.0),
                worker_rss_mb: Some(rss),
            };
            if let Err(err) = sink.write(&rec) {
                log_error.get_or_insert(err);
            }
        }
    })?;
    observer.finish();
    if let Some(err) = log_error {
        return Err(err).context("writing events.jsonl");
    }
    let mut out = Vec::new();
    for (i, chunk) in results.chunks(per_entry).enumerate() {
        let _ = i;
        let groups = (0..names.len())
            .map(|g| {
                let rs: Vec<(Vec<SecondRecord>, EpisodeStats)> = chunk[g * rollouts..(g + 1) * rollouts]
                    .iter()
                    .map(|r| (r.seconds.clone(), r.stats.clone()))
                    .collect();
                aggregate(g + 1, &names[g], g >= n_train, &rs)
            })
            .collect();
        out.push((groups, chunk.iter().map(|r| r.wall_s).sum()));
    }
    Ok(out)
}

/// Evaluates `entries` on `env` and writes the report into `e.out`.
pub fn run(env: &mut TrafficEnv, entries: &[Entry], e: Evaluation, observer: &mut dyn EvalObserver) -> Result<Report> {
    // Every controller is created and its checkpoint loaded before anything is written.
    let network = env.scenario().name.clone();
    let mut live = Vec::with_capacity(entries.len());
    for entry in entries {
        let mut controller = make_controller(&entry.lib, env.spec(), &entry.config, e.seed)?;
        if let Some(dir) = &entry.checkpoint {
            checkpoint::load_into(&mut controller, dir, &network)?;
        }
        live.push(controller);
    }
    let out = e.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut sink =
        JsonlSink::create(&out.join("events.jsonl")).with_context(|| format!("writing to {}", out.display()))?;
    sink.write(&RunStart {
        command: e.command,
        network: &env.scenario().name,
        seed: e.seed,
        budget: e.budget,
        controllers: entries.iter().map(|x| x.label.clone()).collect(),
    })?;
    let results = if e.workers.workers > 1 {
        let source = e.source.as_ref().context("evaluating in worker processes needs the scenario's source")?;
        in_workers(env, entries, &e, source, &mut sink, observer)?
    } else {
        in_process(env, entries, live, &e, &mut sink, observer)?
    };
    let controllers = entries
        .iter()
        .zip(results)
        .map(|(entry, (groups, wall_s))| {
            let info = PluginInfo {
                name: entry.lib.name().to_string(),
                version: entry.lib.manifest.version.clone(),
                abi_version: entry.lib.abi_version.clone(),
                path: entry.lib.path.display().to_string(),
                config: entry.config.clone(),
            };
            ControllerReport::new(entry.label.clone(), info, groups, wall_s)
        })
        .collect::<Vec<_>>();
    for c in &controllers {
        sink.write(&ControllerDone { controller: &c.label, wall_s: c.wall_s }).context("writing events.jsonl")?;
    }
    let n_train = env.scenario().training_groups.len();
    let mut report = Report {
        schema: SCHEMA,
        network,
        seed: e.seed,
        budget_name: e.budget_name.to_string(),
        budget: e.budget,
        host_version: env!("CARGO_PKG_VERSION"),
        groups: env
            .scenario()
            .evaluation_groups()
            .enumerate()
            .map(|(i, g)| GroupInfo { index: i + 1, name: g.name.clone(), unseen: i >= n_train })
            .collect(),
        unroutable_pairs: env.unroutable_pairs().into_iter().cloned().collect(),
        controllers,
        estimator: e.estimator,
        figures: Vec::new(),
        figures_note: None,
    };
    crate::plots::write_report(&mut report, out)?;
    Ok(report)
}
