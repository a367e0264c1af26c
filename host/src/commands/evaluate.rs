//! `host eval`, `host compare`, and `host run` for a controller that does not learn (or one given
//! a `--checkpoint`): every controller on every demand group with identical seeds, one report.
use anyhow::{Context, Result};
use std::path::PathBuf;

use host::compare::{self, Entry, Evaluation};
use host::env::TrafficEnv;
use host::phases::prepare::DEFAULT_SEED;
use host::phases::Budget;
use host::plugin::LoadedPlugin;

use super::progress::{EvalProgress, Stage};
use crate::{EvalBudgetArgs, ParallelArgs, ScenarioArgs};

/// An evaluation, resolved: plugins opened, checkpoints attached, budget parsed.
pub struct EvalRequest {
    pub command: &'static str,
    pub entries: Vec<Entry>,
    pub scenario: ScenarioArgs,
    pub seed: u64,
    pub budget: Budget,
    pub parallel: ParallelArgs,
    pub out: Option<PathBuf>,
    /// `--co2`.
    pub co2: bool,
    /// The command as an experiment, recorded in the output folder.
    pub record: Option<host::experiment::Experiment>,
    /// `compare --pair`: (base, other) labels paired beside each against the first.
    pub pairs: Vec<(String, String)>,
}

impl EvalRequest {
    pub fn resolve(
        command: &'static str,
        plugins: Vec<LoadedPlugin>,
        checkpoints: Vec<String>,
        budget: &EvalBudgetArgs,
        scenario: &ScenarioArgs,
        parallel: &ParallelArgs,
        out: Option<PathBuf>,
    ) -> Result<EvalRequest> {
        let co2 = budget.co2;
        let budget = super::budget(budget)?;
        let entries = compare::entries(&plugins, &checkpoints)?;
        Ok(EvalRequest {
            command,
            entries,
            scenario: scenario.clone(),
            seed: scenario.seed.unwrap_or(DEFAULT_SEED),
            budget,
            parallel: parallel.clone(),
            out,
            co2,
            record: None,
            pairs: Vec::new(),
        })
    }
}

/// `--pair BASE,OTHER` as (base, other) labels of `entries`, refused before any episode when a
/// label is unknown, both are the same, or one rollout leaves nothing to pair over.
pub fn pairs(args: &[String], entries: &[Entry], rollouts: u32) -> Result<Vec<(String, String)>> {
    let labels: Vec<&str> = entries.iter().map(|e| e.label.as_str()).collect();
    let mut out = Vec::new();
    for arg in args {
        let Some((base, other)) = arg.split_once(',') else {
            anyhow::bail!("--pair {arg:?}: expected BASE,OTHER, two controller labels");
        };
        let (base, other) = (base.trim(), other.trim());
        for label in [base, other] {
            if !labels.contains(&label) {
                anyhow::bail!(
                    "--pair {arg:?}: no controller is labelled {label:?} (the labels are {})",
                    labels.join(", ")
                );
            }
        }
        if base == other {
            anyhow::bail!("--pair {arg:?}: a controller paired with itself");
        }
        out.push((base.to_string(), other.to_string()));
    }
    if !out.is_empty() && rollouts < 2 {
        anyhow::bail!("--pair needs 2 rollouts or more to pair over (this budget has {rollouts}): add --rollouts 2");
    }
    Ok(out)
}

pub fn run(r: EvalRequest) -> Result<()> {
    let s = &r.scenario;
    let network = s.network.as_deref().unwrap_or(host::phases::prepare::DEFAULT_NETWORK);
    let scenario = host::scenario::load_with(network, s.demand_dir.as_deref(), s.env_config.as_deref())?;
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    env.set_co2(r.co2);
    let out = r
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/{}-{}-seed{}", r.command, env.scenario().name, r.seed)));
    let _lock = host::folder_lock::FolderLock::acquire(&out)?;
    if let Some(e) = &r.record {
        let libs: Vec<&host::plugin::PluginLibrary> = r.entries.iter().map(|e| &e.lib).collect();
        super::record::write(e, &out, &libs)?;
    }
    let evaluation = Evaluation {
        command: r.command,
        seed: r.seed,
        budget: r.budget.eval,
        budget_name: &r.budget.name,
        out: &out,
        estimator: None,
        learning: None,
        workers: super::workers(&r.parallel, episodes(&env, &r.entries, &r.budget))?,
        source: Some(super::scenario_source(&r.scenario, r.co2)?),
        extra_pairings: r.pairs.clone(),
    };
    let groups = (r.entries.len() * env.scenario().evaluation_groups().count()) as u64;
    let mut progress = EvalProgress::new(Stage::only(format!("evaluation ({})", r.command)), groups);
    let report = compare::run(&mut env, &r.entries, evaluation, &mut progress)?;
    print!("{}", report.markdown());
    eprintln!("report written to {}", out.join("report.md").display());
    Ok(())
}

/// Episodes an evaluation of `entries` runs.
pub fn episodes(env: &TrafficEnv, entries: &[Entry], budget: &Budget) -> usize {
    entries.len() * env.scenario().evaluation_groups().count() * budget.eval.rollouts as usize
}
