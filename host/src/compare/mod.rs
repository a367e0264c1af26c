//! Evaluating controllers side by side: every entry on every demand group with identical seeds
//! (the protocol of [`crate::eval`]), then one report. `host eval`, `host compare` and the
//! evaluation that ends `host run` all come here.
//!
//! Each finished (controller, group) result is stored as it completes ([`store`]); a controller
//! that fails does not stop the others: the report covers the controllers that finished, names
//! the one that failed, and the command ends with an error. Rerunning it runs only what is
//! missing.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use crate::checkpoint;
use crate::env::TrafficEnv;
use crate::eval::{EvalBudget, EvalObserver, GroupResult};
use crate::phases::spec::of_checkpoint;
use crate::plugin::{make_controller, LoadedPlugin, PluginLibrary};
use crate::records::{JsonlSink, Record, RecordSink};
use crate::report::{
    ControllerReport, EstimatorSection, FailedController, GroupInfo, Learning, PluginInfo, Report, SCHEMA,
};
use crate::worker::protocol::ScenarioSource;
use crate::worker::WorkerOptions;

mod local;
mod parallel;
mod store;

use store::Store;

/// One controller to evaluate.
#[derive(Debug, Clone)]
pub struct Entry {
    pub label: String,
    pub lib: PluginLibrary,
    pub config: String,
    /// A checkpoint folder to load (learning controllers).
    pub checkpoint: Option<PathBuf>,
}

impl Entry {
    /// What a worker needs to build this controller as the leader would.
    pub fn source(&self, master_seed: u64) -> crate::worker::protocol::ControllerSource {
        crate::worker::protocol::ControllerSource {
            library: self.lib.path.clone(),
            config: self.config.clone(),
            checkpoint: self.checkpoint.clone(),
            master_seed,
        }
    }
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
    /// The learning curves of a DR run's phases, for the figures.
    pub learning: Option<Learning>,
    /// Worker processes, and the scenario they rebuild (required when there is more than one).
    pub workers: WorkerOptions,
    pub source: Option<ScenarioSource>,
    /// Paired comparisons in report.md beyond each controller against the first, as (base
    /// label, other label).
    pub extra_pairings: Vec<(String, String)>,
}

/// Where an evaluation stands: per entry, each group's result once finished, the failure that
/// stopped it, and the wall seconds of its episodes.
pub(crate) struct Progress<'a> {
    pub entries: &'a [Entry],
    pub groups: Vec<Vec<Option<GroupResult>>>,
    pub failed: Vec<Option<String>>,
    pub wall_s: Vec<f64>,
    identities: Vec<Vec<String>>,
    store: Store,
    sink: JsonlSink,
}

impl Progress<'_> {
    /// Group `g` of entry `i` finished: stored, logged, shown.
    pub fn finished(
        &mut self,
        i: usize,
        g: usize,
        result: GroupResult,
        worker_rss_mb: Option<f64>,
        observer: &mut dyn EvalObserver,
    ) -> Result<()> {
        self.store.save(i, g, &self.identities[i][g], &result)?;
        observer.group(&result);
        let rec = GroupDone {
            controller: &self.entries[i].label,
            group: &result,
            rss_mb: crate::memory_mb().map(|m| m.0),
            worker_rss_mb,
        };
        self.sink.write(&rec).context("writing events.jsonl")?;
        self.groups[i][g] = Some(result);
        Ok(())
    }

    pub fn fail(&mut self, i: usize, message: String) -> Result<()> {
        self.sink
            .write(&Failed { controller: &self.entries[i].label, error: &message })
            .context("writing events.jsonl")?;
        self.failed[i].get_or_insert(message);
        Ok(())
    }

    /// (entry, group) pairs still to run, for entries that have not failed.
    pub fn missing(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for (i, gs) in self.groups.iter().enumerate() {
            if self.failed[i].is_some() {
                continue;
            }
            out.extend(gs.iter().enumerate().filter(|(_, r)| r.is_none()).map(|(g, _)| (i, g)));
        }
        out
    }
}

#[derive(serde::Serialize)]
struct Failed<'a> {
    controller: &'a str,
    error: &'a str,
}
impl Record for Failed<'_> {
    fn kind(&self) -> &'static str {
        "failed"
    }
}

/// Evaluates `entries` on `env` and writes the report into `e.out`. When a controller fails,
/// the report of the others is written and the error names it.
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
    let names: Vec<String> = env.scenario().evaluation_groups().map(|g| g.name.clone()).collect();
    let store = Store::new(out);
    let identities: Vec<Vec<String>> =
        entries.iter().map(|x| names.iter().map(|g| Store::identity(x, &e, &network, g)).collect()).collect();
    let groups =
        (0..entries.len()).map(|i| (0..names.len()).map(|g| store.load(i, g, &identities[i][g])).collect()).collect();
    let mut progress = Progress {
        entries,
        groups,
        failed: vec![None; entries.len()],
        wall_s: vec![0.0; entries.len()],
        identities,
        store,
        sink,
    };
    let kept: Vec<usize> = progress.groups.iter().map(|g| g.iter().filter(|r| r.is_some()).count()).collect();
    let reused: usize = kept.iter().sum();
    if reused > 0 {
        eprintln!("{}: {reused} finished group result(s) kept from an earlier run of this evaluation", out.display());
    }
    if e.workers.workers > 1 {
        let source = e.source.as_ref().context("evaluating in worker processes needs the scenario's source")?;
        parallel::run(env, &e, source, &mut progress, observer)?;
    } else {
        local::run(env, live, &e, &mut progress, observer)?;
    }

    let mut controllers = Vec::new();
    let mut failed = Vec::new();
    for (i, entry) in entries.iter().enumerate() {
        let info = PluginInfo {
            name: entry.lib.name().to_string(),
            version: entry.lib.manifest.version.clone(),
            abi_version: entry.lib.abi_version.clone(),
            path: entry.lib.path.display().to_string(),
            config: entry.config.clone(),
        };
        match &progress.failed[i] {
            Some(error) => {
                failed.push(FailedController { label: entry.label.clone(), plugin: info, error: error.clone() })
            }
            None => {
                let groups: Vec<GroupResult> = progress.groups[i].iter().flatten().cloned().collect();
                let mut c = ControllerReport::new(entry.label.clone(), info, groups, progress.wall_s[i]);
                c.kept_groups = kept[i];
                progress
                    .sink
                    .write(&ControllerDone { controller: &c.label, wall_s: c.wall_s })
                    .context("writing events.jsonl")?;
                controllers.push(c);
            }
        }
    }
    let n_train = env.scenario().training_groups.len();
    let mut report = Report {
        schema: SCHEMA,
        network,
        seed: e.seed,
        budget_name: e.budget_name.to_string(),
        budget: e.budget,
        host_version: env!("CARGO_PKG_VERSION"),
        environment: env.fingerprint().context("fingerprinting the environment")?,
        environment_settings: Some(env.scenario().env_config()),
        groups: names
            .iter()
            .enumerate()
            .map(|(i, g)| GroupInfo { index: i + 1, name: g.clone(), unseen: i >= n_train })
            .collect(),
        unroutable_pairs: env.unroutable_pairs(),
        agents: env.spec().agents.iter().map(|a| a.id.to_string()).collect(),
        dropped_groups: env.scenario().dropped_groups.clone(),
        controllers,
        extra_pairings: e.extra_pairings,
        failed,
        estimator: e.estimator,
        learning: e.learning,
        figures: Vec::new(),
        figures_note: None,
    };
    crate::plots::write_report(&mut report, out)?;
    if !report.failed.is_empty() {
        let why: Vec<String> = report.failed.iter().map(|f| format!("`{}`: {}", f.label, f.error)).collect();
        bail!(
            "{} of {} controller(s) failed ({}); the report of the others is in {}, and running the same command again keeps every finished group and retries the rest",
            report.failed.len(),
            entries.len(),
            why.join("; "),
            out.join("report.md").display()
        );
    }
    Ok(report)
}
