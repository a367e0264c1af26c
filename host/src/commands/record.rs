//! The experiment record of `run`, `eval` and `compare`: the command line as it was resolved
//! (defaults filled in, paths absolute), written as `experiment.toml` into the output folder.
use host::experiment::{absolute, absolute_plugin_arg, Experiment};
use host::phases::prepare::{DEFAULT_NETWORK, DEFAULT_SEED};

use crate::{CompareArgs, EvalArgs, EvalBudgetArgs, ParallelArgs, RunArgs, ScenarioArgs};

fn path(p: &Option<std::path::PathBuf>) -> Option<String> {
    p.as_ref().map(|p| absolute(&p.display().to_string()))
}

/// The shared options: scenario, budget, workers.
fn common(command: &str, s: &ScenarioArgs, b: &EvalBudgetArgs, p: &ParallelArgs) -> Experiment {
    let network = s.network.clone().unwrap_or_else(|| DEFAULT_NETWORK.into());
    let network = if std::path::Path::new(&network).exists() && network.contains(['/', '.']) {
        absolute(&network)
    } else {
        network
    };
    Experiment {
        command: Some(command.into()),
        budget: Some(b.budget.clone()),
        rollouts: b.rollouts,
        horizon: b.horizon,
        co2: b.co2.then_some(true),
        workers: p.workers,
        network: Some(network),
        demand_dir: path(&s.demand_dir),
        env_config: path(&s.env_config),
        seed: Some(s.seed.unwrap_or(DEFAULT_SEED)),
        ..Default::default()
    }
}

pub fn of_run(a: &RunArgs) -> Experiment {
    Experiment {
        plugin: Some(absolute_plugin_arg(&a.controller.plugin)),
        checkpoint: path(&a.controller.checkpoint),
        baselines: a.baselines.iter().map(|b| absolute_plugin_arg(b)).collect(),
        ablation: a.ablation.clone(),
        estimator: a.estimator.estimator.as_deref().map(absolute_plugin_arg),
        estimator_config: path(&a.estimator.estimator_config),
        envs: a.learn.envs,
        attack: if a.no_attack { Some(false) } else { a.attack.then_some(true) },
        ..common("run", &a.scenario, &a.budget, &a.parallel)
    }
}

pub fn of_eval(a: &EvalArgs) -> Experiment {
    Experiment {
        plugin: Some(absolute_plugin_arg(&a.controller.plugin)),
        checkpoint: path(&a.controller.checkpoint),
        ..common("eval", &a.scenario, &a.budget, &a.parallel)
    }
}

pub fn of_compare(a: &CompareArgs) -> Experiment {
    let labelled = |c: &String| match c.split_once('=') {
        Some((l, d)) if !l.contains('/') && !l.is_empty() => format!("{l}={}", absolute(d)),
        _ => absolute(c),
    };
    Experiment {
        plugins: a.plugins.iter().map(|p| absolute_plugin_arg(p)).collect(),
        checkpoints: a.checkpoints.iter().map(labelled).collect(),
        pairs: a.pairs.clone(),
        ..common("compare", &a.scenario, &a.budget, &a.parallel)
    }
}

/// Writes `e` with the provenance of the libraries the command opened into `out`.
pub fn write(e: &Experiment, out: &std::path::Path, libs: &[&host::plugin::PluginLibrary]) -> anyhow::Result<()> {
    let mut e = e.clone();
    e.provenance = Some(host::experiment::provenance(libs));
    e.record(out)
}
