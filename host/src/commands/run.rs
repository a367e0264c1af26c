//! `host run`: the main job. A learning controller goes through Phase I → Phase II → Phase III
//! (→ the random-mixture ablation) on the budget, then the Phase I and the DR controllers (and
//! the ablation's) are evaluated on identical seeds and attacked over the demand simplex; any
//! other controller is evaluated. Every phase resumes from its
//! checkpoints and a finished phase is skipped, so rerunning the same command continues.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use host::checkpoint;
use host::compare::{self, Entry, Evaluation};
use host::env::TrafficEnv;
use host::estimator::EstimatorConfig;
use host::folder_lock::FolderLock;
use host::phases::files::{learned_section, learning_curves};
use host::phases::prepare::{default_backbone, Resume, Target, DEFAULT_NETWORK, DEFAULT_SEED};
use host::phases::{prepare, Budget, Phase, PhaseRequest};
use host::plugin::LoadedPlugin;

use super::evaluate::EvalRequest;
use super::progress::{EvalProgress, Stage};
use crate::{LearnArgs, ParallelArgs, RunArgs, ScenarioArgs};

/// `host run`, resolved.
pub enum RunRequest {
    /// Evaluate (a controller that does not learn, or a given checkpoint).
    Evaluate(Box<EvalRequest>),
    /// The DR pipeline of a learning controller.
    Learn(Box<Pipeline>),
}

pub struct Pipeline {
    pub plugin: LoadedPlugin,
    /// The estimator backbone, opened and checked against the network.
    pub backbone: LoadedPlugin,
    pub estimator_config: Option<PathBuf>,
    pub ablation: bool,
    /// Controllers evaluated beside Phase I and DR, as they are (`--baselines`).
    pub baselines: Vec<LoadedPlugin>,
    pub budget: Budget,
    pub scenario: ScenarioArgs,
    pub parallel: ParallelArgs,
    pub learn: LearnArgs,
    pub seed: u64,
    pub out: PathBuf,
    /// `--co2` in the final evaluation.
    pub co2: bool,
    /// The command as an experiment, recorded in the output folder.
    pub record: Option<host::experiment::Experiment>,
    /// End with an attack on Phase I, DR and (when trained) the ablation.
    pub attack: bool,
}

impl RunRequest {
    pub fn resolve(a: &RunArgs) -> Result<RunRequest> {
        let (controller, est, budget, scenario, parallel, learn) =
            (&a.controller, &a.estimator, &a.budget, &a.scenario, &a.parallel, &a.learn);
        let (ablation, out) = (a.ablation.as_deref(), a.out.clone());
        let plugin = LoadedPlugin::open(&controller.plugin)?;
        if plugin.lib.manifest.kind != plugin_api::PluginKind::Controller {
            bail!(
                "`{}` is an estimator backbone, not a controller: `host run --plugin CONTROLLER --estimator {}` uses it",
                plugin.name(),
                plugin.arg
            );
        }
        let checkpoint = controller.checkpoint.as_deref();
        let baselines = open_baselines(&a.baselines)?;
        let ablation = match ablation {
            None => false,
            Some("random-mixture") => true,
            Some(other) => bail!("unknown --ablation {other:?}; `random-mixture` is available"),
        };
        if !plugin.lib.manifest.learns || checkpoint.is_some() {
            if a.attack {
                bail!(
                    "--attack closes a learning controller's DR run; `host attack --plugin {}` attacks any controller",
                    plugin.arg
                );
            }
            if ablation {
                bail!("--ablation needs a learning controller trained by `host run` (not --checkpoint or a fixed controller)");
            }
            if est.estimator.is_some() || est.estimator_config.is_some() || learn.envs.is_some() {
                bail!("--estimator, --estimator-config and --envs need a learning controller trained by `host run`");
            }
            let ck: Vec<String> = checkpoint.iter().map(|p| p.display().to_string()).collect();
            return Ok(RunRequest::Evaluate(Box::new(EvalRequest::resolve(
                "run",
                std::iter::once(plugin).chain(baselines).collect(),
                ck,
                budget,
                scenario,
                parallel,
                out,
            )?)));
        }
        let co2 = budget.co2;
        let budget = super::budget(budget)?;
        // `--workers 0` and the like are refused now, not at the evaluation after the phases.
        super::workers(parallel, 1)?;
        let attack = !a.no_attack && (a.attack || budget.name != "smoke");
        if attack {
            // A budget without a search of its own (none today) is refused now, not after Phase III.
            host::attack::AttackBudget::named(&budget.name)?;
        }
        let seed = scenario.seed.unwrap_or(DEFAULT_SEED);
        let network = scenario.network.as_deref().unwrap_or(DEFAULT_NETWORK);
        // Fail on a bad estimator config or backbone before hours of Phase I: build the backbone
        // once on this network (a library that is no backbone, one that cannot serve this
        // network, such as cnn off a grid, or a bad backbone config is reported now).
        let est_config = match &est.estimator_config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading --estimator-config {}", p.display()))?;
                EstimatorConfig::parse(&text).with_context(|| format!("--estimator-config {}", p.display()))?
            }
            None => EstimatorConfig::default(),
        };
        if let Some(p) = &est.estimator_config {
            est_config
                .check_envs(learn.envs.unwrap_or(1))
                .with_context(|| format!("--estimator-config {}", p.display()))?;
        }
        let loaded =
            host::scenario::load_with(network, scenario.demand_dir.as_deref(), scenario.env_config.as_deref())?;
        let env = TrafficEnv::new(loaded).context("preparing the environment")?;
        let arg = est.estimator.clone().unwrap_or_else(|| default_backbone(&env).to_string());
        let backbone = LoadedPlugin::open(&arg).with_context(|| format!("--estimator {arg}"))?;
        est_config.create_backbone(&backbone.lib, env.spec(), backbone.config.as_deref().unwrap_or(""), 0)?;
        let out = out.unwrap_or_else(|| PathBuf::from(format!("out/run-{}-{network}-seed{seed}", plugin.name())));
        Ok(RunRequest::Learn(Box::new(Pipeline {
            plugin,
            backbone,
            estimator_config: est.estimator_config.clone(),
            ablation,
            baselines,
            budget,
            scenario: scenario.clone(),
            parallel: parallel.clone(),
            learn: learn.clone(),
            seed,
            out,
            co2,
            record: None,
            attack,
        })))
    }
}

/// `--baselines a,b`: controllers that do not learn, evaluated as they are on the same seeds.
fn open_baselines(args: &[String]) -> Result<Vec<LoadedPlugin>> {
    let mut out: Vec<LoadedPlugin> = Vec::new();
    for arg in args {
        let b = LoadedPlugin::open(arg).with_context(|| format!("--baselines {arg}"))?;
        if b.lib.manifest.kind != plugin_api::PluginKind::Controller {
            bail!("--baselines {arg}: `{}` is an estimator backbone, not a controller", b.name());
        }
        if b.lib.manifest.learns {
            bail!(
                "--baselines {arg}: `{}` learns, and a baseline is evaluated as it is; compare trained controllers with `host compare --plugin ... --checkpoint ...`",
                b.name()
            );
        }
        if out.iter().any(|o| o.label() == b.label()) {
            bail!("--baselines names `{}` twice; give one a label (LABEL=NAME)", b.label());
        }
        out.push(b);
    }
    Ok(out)
}

impl RunRequest {
    /// The experiment recorded in the output folder before anything runs.
    pub fn set_record(&mut self, e: host::experiment::Experiment) {
        match self {
            RunRequest::Evaluate(r) => r.record = Some(e),
            RunRequest::Learn(p) => p.record = Some(e),
        }
    }
}

pub fn run(r: RunRequest) -> Result<()> {
    match r {
        RunRequest::Evaluate(e) => super::evaluate::run(*e),
        RunRequest::Learn(p) => run_pipeline(&p),
    }
}

fn run_pipeline(p: &Pipeline) -> Result<()> {
    let s = &p.scenario;
    // The run's own files (report, record, attack); each phase folder is locked by its phase.
    let _lock = FolderLock::acquire(&p.out)?;
    if let Some(e) = &p.record {
        let mut libs = vec![&p.plugin.lib, &p.backbone.lib];
        libs.extend(p.baselines.iter().map(|b| &b.lib));
        super::record::write(e, &p.out, &libs)?;
    }
    let stages = if p.ablation { 5 } else { 4 };
    let run_phase = |k: usize, request: PhaseRequest| {
        let mut prepared = prepare(&request)?;
        let stage = Stage { k, n: stages, what: super::train::what(&prepared) };
        super::train::run_prepared(&mut prepared, stage)?;
        Ok::<PathBuf, anyhow::Error>(prepared.dir)
    };
    let dir1 = run_phase(1, phase_request(p, Phase::Baseline, None, None)?)?;
    // The ablation needs Phase I only: with the cores for two branches it trains in a second
    // process beside Phases II and III (dropping `beside` on an error below stops it).
    let ablation = p.ablation.then(|| phase_request(p, Phase::RandomMixture, Some(&dir1), None));
    let beside = match ablation {
        Some(request) => start_beside(p, &request?, stages)?,
        None => None,
    };
    let dir2 = run_phase(2, phase_request(p, Phase::Estimator, Some(&dir1), None)?)?;
    let dir3 = run_phase(3, phase_request(p, Phase::Robust, Some(&dir1), Some(&dir2))?)?;
    let dir_ab = match beside {
        Some(b) => Some(b.wait()?),
        None if p.ablation => Some(run_phase(4, phase_request(p, Phase::RandomMixture, Some(&dir1), None)?)?),
        None => None,
    };

    let network = s.network.as_deref().unwrap_or(DEFAULT_NETWORK);
    let scenario = host::scenario::load_with(network, s.demand_dir.as_deref(), s.env_config.as_deref())?;
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    env.set_co2(p.co2);
    let config = host::phases::PhaseSpec::read(&dir1)?.config;
    let name = p.plugin.name();
    let entry = |label: String, dir: &Path| -> Result<Entry> {
        Ok(Entry {
            label,
            lib: p.plugin.lib.clone(),
            config: config.clone(),
            checkpoint: Some(checkpoint::resolve(dir)?),
        })
    };
    let dr = format!("{name} (DR)");
    let mut entries = vec![entry(format!("{name} (Phase I)"), &dir1)?, entry(dr.clone(), &dir3)?];
    // DR against the ablation, paired as Phase I is against both: the paper's question whether
    // the estimator's mixtures, or the retraining alone, make the difference.
    let mut extra_pairings = Vec::new();
    if let Some(d) = &dir_ab {
        let ablation = format!("{name} (random mixture)");
        extra_pairings.push((ablation.clone(), dr));
        entries.push(entry(ablation, d)?);
    }
    // The learned controllers come first; the baselines after them are not attacked.
    let learned = entries.len();
    for b in &p.baselines {
        entries.push(Entry {
            label: b.label(),
            lib: b.lib.clone(),
            config: b.config.clone().unwrap_or_default(),
            checkpoint: None,
        });
    }
    let groups: Vec<String> = env.scenario().training_groups.iter().map(|g| g.name.clone()).collect();
    let section = learned_section(&groups, &[("II (estimator)", &dir2), ("III (robust)", &dir3)])?;
    let mut trained = vec![
        (Phase::Baseline.label(), dir1.as_path(), false),
        (Phase::Estimator.label(), dir2.as_path(), true),
        (Phase::Robust.label(), dir3.as_path(), true),
    ];
    if let Some(d) = &dir_ab {
        trained.push((Phase::RandomMixture.label(), d.as_path(), true));
    }
    let learning = learning_curves(&groups, &trained)?;
    let evaluation = Evaluation {
        command: "run",
        seed: p.seed,
        budget: p.budget.eval,
        budget_name: &p.budget.name,
        out: &p.out,
        estimator: section,
        learning: Some(learning),
        workers: super::workers(&p.parallel, super::evaluate::episodes(&env, &entries, &p.budget))?,
        source: Some(super::scenario_source(s, p.co2)?),
        extra_pairings,
    };
    let groups = (entries.len() * env.scenario().evaluation_groups().count()) as u64;
    let mut what = vec!["Phase I", "DR"];
    if dir_ab.is_some() {
        what.push("the random mixture");
    }
    if !p.baselines.is_empty() {
        what.push("the baselines");
    }
    let last = what.pop().unwrap_or_default();
    let what = format!("evaluation of {} and {last}", what.join(", "));
    let stage = Stage { k: stages, n: stages, what };
    let report = compare::run(&mut env, &entries, evaluation, &mut EvalProgress::new(stage, groups))?;
    if p.attack {
        let names: Vec<String> = env.scenario().training_groups.iter().map(|g| g.name.clone()).collect();
        let extra = vec![
            super::attack::estimator_mixture(&names, &dir2, "CB-WCE mean mixture, Phase II")?,
            super::attack::estimator_mixture(&names, &dir3, "CB-WCE mean mixture, Phase III")?,
        ];
        attack(p, &env, &entries[..learned], extra)?;
    }
    print!("{}", std::fs::read_to_string(p.out.join("report.md")).unwrap_or_else(|_| report.markdown()));
    eprintln!("report written to {}", p.out.join("report.md").display());
    Ok(())
}

/// One phase of the pipeline, resumed where its folder exists.
fn phase_request<'a>(
    p: &'a Pipeline,
    phase: Phase,
    controller_from: Option<&'a Path>,
    estimator_from: Option<&'a Path>,
) -> Result<PhaseRequest<'a>> {
    let s = &p.scenario;
    Ok(PhaseRequest {
        plugin: Some(&p.plugin),
        backbone: phase.uses_estimator().then_some(&p.backbone),
        controller_from,
        estimator_from,
        estimator_config: p.estimator_config.as_deref(),
        target: Target::Budget(p.budget.clone()),
        seed: Some(p.seed),
        network: Some(s.network.as_deref().unwrap_or(DEFAULT_NETWORK)),
        demand_dir: s.demand_dir.as_deref(),
        env_config: s.env_config.as_deref(),
        out: Some(p.out.join(phase.run_folder())),
        resume: Resume::IfPresent,
        envs: p.learn.envs,
        worker_timeout: super::step_timeout(&p.learn)?,
        ..PhaseRequest::new(phase)
    })
}

/// Prepares the ablation (a bad setting fails now) and, when it has episodes left and this
/// command may use two cores or more, starts it in a second process. `None`: it runs after
/// Phase III in this process, or is already finished.
fn start_beside(p: &Pipeline, request: &PhaseRequest, stages: usize) -> Result<Option<super::beside::Beside>> {
    let prepared = prepare(request)?;
    let envs = prepared.spec.envs as usize;
    // `--workers` is the cores this command may use. Two branches beside each other need not
    // have `envs` cores each: a branch's leader and its workers take turns (the workers wait
    // while it acts and updates, it waits while they step), so one branch leaves a quarter to a
    // third of two cores idle, which the other fills (docs/benchmarks.md).
    let cores = super::workers(&p.parallel, 2 * envs)?.workers;
    if prepared.finished() || cores < 2 {
        return Ok(None);
    }
    let stage = Stage { k: stages - 1, n: stages, what: super::train::what(&prepared) };
    let dir = prepared.dir.clone();
    drop(prepared);
    Ok(Some(super::beside::Beside::start(&dir, super::step_timeout(&p.learn)?, stage)?))
}

/// The closing attack on Phase I, DR and the ablation if there is one (same search, same
/// seeds), its worst cases added to report.md: the ablation beside DR says whether the
/// estimator's mixtures, not just more training on mixed demand, make DR's worst case better.
/// A finished attack (attack/attack.json) is kept when the run is repeated.
fn attack(p: &Pipeline, env: &TrafficEnv, entries: &[Entry], extra: Vec<host::attack::GivenMixture>) -> Result<()> {
    let dir = p.out.join("attack");
    if !dir.join("attack.json").is_file() {
        let budget = host::attack::AttackBudget::named(&p.budget.name)?;
        let tasks = budget.most_at_once(env.scenario().evaluation_groups().count());
        let source = super::scenario_source(&p.scenario, false)?;
        let who = if entries.len() > 2 { "Phase I, DR and the random mixture" } else { "Phase I and DR" };
        eprintln!("attack on {who} over the demand simplex ({} search episodes each)", budget.episodes());
        host::attack::run(
            env,
            &host::attack::AttackRequest {
                entries,
                seed: p.seed,
                final_seed: None,
                optimiser: host::attack::Optimiser::Cem,
                objective: host::attack::Objective::Queue,
                budget,
                workers: super::workers(&p.parallel, tasks)?,
                source: &source,
                out: &dir,
                extra,
            },
        )?;
    }
    let text = std::fs::read_to_string(dir.join("attack.md")).context("reading attack/attack.md")?;
    // The "Worst cases" table, under a heading of report.md's own.
    let table: String = text
        .split("## Worst cases")
        .nth(1)
        .and_then(|rest| rest.split("\n## ").next())
        .unwrap_or("")
        .trim()
        .to_string();
    let report = p.out.join("report.md");
    let mut md = std::fs::read_to_string(&report).with_context(|| format!("reading {}", report.display()))?;
    if !md.contains("## Beyond the 12 groups: the attack") {
        md.push_str(&format!(
            "\n## Beyond the 12 groups: the attack\n\nThe worst demand mixture a cross-entropy search found for each controller, on held-out seeds beside its worst single group (attack/attack.md, docs/attack.md).\n\n{table}\n"
        ));
        host::checkpoint::write_text(&report, &md)?;
    }
    Ok(())
}
