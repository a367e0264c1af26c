//! `host`: the drmarl command line. Errors are printed as one paragraph naming what is wrong,
//! with exit code 1 (2 for bad command-line usage, from clap).
use anyhow::{bail, Result};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

use host::eval::EvalBudget;

mod commands;

#[derive(Parser)]
#[command(
    name = "host",
    version,
    about = "drmarl: multi-agent traffic-signal control on SUMO, evaluated on identical seeds"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: a non-learning controller is evaluated on the network's 12 demand groups; a
    /// learning one goes through Phase I (fixed schedule), Phase II (the CB-WCE against the
    /// frozen controller) and Phase III (robust retraining) on the budget, then the Phase I and
    /// the DR controllers are evaluated on identical seeds. Writes the report and figures;
    /// rerunning the same command resumes.
    Run(RunArgs),
    /// Evaluate one controller on every demand group (a learning one from `--checkpoint`).
    Eval(RunArgs),
    /// Train one phase: Phase I (`baseline`, the fixed schedule of demand groups), Phase II
    /// (`estimator`: the CB-WCE against the frozen controller), Phase III (`robust`: both learn),
    /// or the `random-mixture` ablation.
    Train(TrainArgs),
    /// Evaluate several controllers on identical seeds and write one side-by-side report.
    Compare(CompareArgs),
    /// List the plugins found beside the host (or inspect the given files).
    Plugins(PluginsArgs),
    /// List the built-in networks, or describe one network (built-in or a .net.xml file): its
    /// agents, actions, lanes, neighbours and demand groups, as the environment will see them.
    Networks(NetworksArgs),
    /// Measure the host against bare `sumo` running the same vehicles.
    Bench(host::bench::BenchArgs),
}

#[derive(Args, Clone)]
pub struct Common {
    /// Network: a built-in name (`grid5x5`, `monaco`; see `host networks`) or the path of a SUMO
    /// .net.xml file, imported with its traffic lights as agents and generated demand groups.
    #[arg(long, default_value = "grid5x5")]
    pub network: String,
    /// Evaluation per group: smoke (1 rollout x 600 s), quick (2 x 3600 s) or paper (10 x 3600 s).
    /// For a learning controller under `host run` also the episodes of Phases I/II/III: smoke
    /// 2/2/2, quick 60/40/60, paper 758/500/1000.
    #[arg(long, default_value = "quick")]
    pub budget: String,
    /// Override the budget's rollouts per group.
    #[arg(long)]
    pub rollouts: Option<u32>,
    /// Override the budget's horizon in seconds (a multiple of 600).
    #[arg(long)]
    pub horizon: Option<u32>,
    /// Master seed; every random stream derives from it.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Output folder (default: out/<command>-<network>-seed<seed>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Read demand groups from this folder: <group>.csv for each training group, every other
    /// CSV is an unseen group (for example ../shared/data/grid5x5/demand).
    #[arg(long)]
    pub demand_dir: Option<PathBuf>,
    /// Environment overrides: TOML with [observation] and [reward] tables, and [import] for an
    /// imported .net.xml (docs/environment.md).
    #[arg(long)]
    pub env_config: Option<PathBuf>,
}

#[derive(Args)]
struct RunArgs {
    /// [LABEL=]NAME_OR_PATH[@CONFIG.toml]: a plugin name (`fixed-time`), a library path, and an
    /// optional TOML config.
    #[arg(long)]
    plugin: String,
    /// A trained controller: a training folder (its latest checkpoint) or one checkpoint folder.
    /// Its training config is used unless the plugin argument gives one.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[command(flatten)]
    estimator: EstimatorArgs,
    /// Also run an ablation: `random-mixture` retrains for Phase III's episodes on uniformly
    /// random mixtures instead of the estimator's, and is evaluated beside the others.
    #[arg(long)]
    ablation: Option<String>,
    #[command(flatten)]
    common: Common,
}

#[derive(Args, Clone)]
pub struct EstimatorArgs {
    /// The estimator backbone plugin, NAME_OR_PATH[@CONFIG.toml]: cnn (grids) or gcn (any
    /// network). Default: cnn on a grid, gcn elsewhere.
    #[arg(long)]
    pub estimator: Option<String>,
    /// The host-side CB-WCE settings (policy, observation, reward, buffer, baseline): TOML,
    /// fields as in docs/estimator.md.
    #[arg(long)]
    pub estimator_config: Option<PathBuf>,
}

#[derive(Args)]
struct TrainArgs {
    /// [LABEL=]NAME_OR_PATH[@CONFIG.toml]; with --resume, taken from the run when omitted.
    #[arg(long)]
    plugin: Option<String>,
    #[arg(long, default_value = "grid5x5")]
    network: String,
    /// `baseline` (Phase I, the fixed schedule of the 11 groups), `estimator` (Phase II),
    /// `robust` (Phase III) or `random-mixture` (the ablation of Phase III). Default: baseline,
    /// or with --resume the phase of that run.
    #[arg(long)]
    phase: Option<String>,
    /// Phases II, III and the ablation: the Phase I folder the controller starts from.
    #[arg(long)]
    controller_from: Option<PathBuf>,
    /// Phase III: the Phase II folder the estimator starts from.
    #[arg(long)]
    estimator_from: Option<PathBuf>,
    #[command(flatten)]
    estimator: EstimatorArgs,
    /// Episodes to train (total, counting those of a resumed run).
    #[arg(long, conflicts_with_all = ["steps", "budget"])]
    episodes: Option<u64>,
    /// Decision steps to train, rounded up to whole episodes.
    #[arg(long, conflicts_with = "budget")]
    steps: Option<u64>,
    /// smoke (2 episodes), quick (Phase I 60, II 40, III 60), paper (Phase I 10^6 decisions =
    /// 758 episodes on the grid, II 500, III 1000).
    #[arg(long)]
    budget: Option<String>,
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Output folder (default: out/train-<plugin>-<network>-seed<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its latest checkpoint.
    #[arg(long, conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Episodes between checkpoints (one is always written at the end).
    #[arg(long, default_value_t = 10)]
    checkpoint_every: u64,
    #[arg(long)]
    demand_dir: Option<PathBuf>,
    /// Environment overrides: TOML with [observation] and [reward] tables, and [import] for an
    /// imported .net.xml (docs/environment.md).
    #[arg(long)]
    env_config: Option<PathBuf>,
    /// The windows of an episode as group numbers, e.g. `3` or `3,3,4` (default: every training
    /// group once, in order: the paper's Phase I).
    #[arg(long, value_delimiter = ',')]
    windows: Vec<usize>,
}

#[derive(Args)]
struct CompareArgs {
    /// Repeat for each controller: [LABEL=]NAME_OR_PATH[@CONFIG.toml].
    #[arg(long = "plugin", required = true, num_args = 1)]
    plugins: Vec<String>,
    /// A trained controller for the plugin with that label: [LABEL=]DIR (repeatable).
    #[arg(long = "checkpoint", num_args = 1)]
    checkpoints: Vec<String>,
    #[command(flatten)]
    common: Common,
}

#[derive(Args)]
struct NetworksArgs {
    /// A built-in name or a .net.xml file to describe.
    network: Option<String>,
    /// Read demand groups from this folder (as for `run`).
    #[arg(long)]
    demand_dir: Option<PathBuf>,
    /// Environment overrides, including [import] (as for `run`).
    #[arg(long)]
    env_config: Option<PathBuf>,
}

#[derive(Args)]
struct PluginsArgs {
    /// Library files or plugin names to inspect; none lists everything found.
    paths: Vec<String>,
}

fn budget(c: &Common) -> Result<EvalBudget> {
    let Some(mut b) = EvalBudget::named(&c.budget) else {
        bail!("unknown budget {:?}; use smoke, quick or paper", c.budget);
    };
    if let Some(r) = c.rollouts {
        if r == 0 {
            bail!("--rollouts must be at least 1");
        }
        b.rollouts = r;
    }
    if let Some(h) = c.horizon {
        if h == 0 || h % 600 != 0 {
            bail!("--horizon {h} must be a positive multiple of the 600 s demand window");
        }
        b.horizon_s = h;
    }
    Ok(b)
}

fn evaluate(command: &str, plugins: &[String], checkpoints: &[String], c: &Common) -> Result<()> {
    let budget = budget(c)?;
    let entries = commands::evaluate::entries(plugins, checkpoints)?;
    let scenario = host::scenario::load_with(&c.network, c.demand_dir.as_deref(), c.env_config.as_deref())?;
    let mut env = host::env::TrafficEnv::new(scenario)
        .map_err(anyhow::Error::from)
        .map_err(|e| e.context("preparing the environment"))?;
    let out =
        c.out.clone().unwrap_or_else(|| PathBuf::from(format!("out/{command}-{}-seed{}", env.scenario().name, c.seed)));
    let report = commands::evaluate::evaluate_entries(command, &mut env, &entries, c.seed, budget, &c.budget, &out)?;
    print!("{}", report.markdown());
    eprintln!("report written to {}", out.join("report.md").display());
    Ok(())
}

/// The phase `host train` runs: `--phase`, else the phase of the `--resume` folder, else baseline.
fn train_phase(a: &TrainArgs) -> Result<String> {
    if let Some(p) = &a.phase {
        return Ok(p.clone());
    }
    match &a.resume {
        Some(d) if d.join("phase.json").exists() => Ok(host::phases::read_spec(d)?.phase.name().to_string()),
        _ => Ok("baseline".into()),
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run(a) => {
            let arg = commands::parse_plugin_arg(&a.plugin);
            let (lib, _) = arg.open()?;
            if lib.manifest.learns && a.checkpoint.is_none() {
                let eval = budget(&a.common)?;
                let c = &a.common;
                let ablation = match a.ablation.as_deref() {
                    None => false,
                    Some("random-mixture") => true,
                    Some(other) => bail!("unknown --ablation {other:?}; `random-mixture` is available"),
                };
                let out = c
                    .out
                    .clone()
                    .unwrap_or_else(|| PathBuf::from(format!("out/run-{}-{}-seed{}", lib.name(), c.network, c.seed)));
                return commands::train::run_learning(&a.plugin, &lib, &out, c, &a.estimator, ablation, eval);
            }
            if a.ablation.is_some() {
                bail!("--ablation needs a learning controller trained by `host run` (not --checkpoint or a fixed controller)");
            }
            let ck: Vec<String> = a.checkpoint.iter().map(|p| p.display().to_string()).collect();
            evaluate("run", std::slice::from_ref(&a.plugin), &ck, &a.common)
        }
        Command::Eval(a) => {
            if a.ablation.is_some() || a.estimator.estimator.is_some() || a.estimator.estimator_config.is_some() {
                bail!(
                    "--estimator, --estimator-config and --ablation belong to `host run` (training), not `host eval`"
                );
            }
            let ck: Vec<String> = a.checkpoint.iter().map(|p| p.display().to_string()).collect();
            evaluate("eval", std::slice::from_ref(&a.plugin), &ck, &a.common)
        }
        Command::Compare(a) => evaluate("compare", &a.plugins, &a.checkpoints, &a.common),
        Command::Train(mut a) if train_phase(&a)? != "baseline" => {
            let name = train_phase(&a)?;
            a.phase = Some(name.clone());
            let Some(phase) = host::phases::Phase::parse(&name) else {
                bail!("unknown --phase {name:?}; use baseline, estimator, robust or random-mixture");
            };
            if !a.windows.is_empty() || a.steps.is_some() {
                bail!("--windows and --steps are for Phase I (baseline); phase {name} mixes all groups by episode");
            }
            commands::phases::run(&commands::phases::PhaseRequest {
                phase,
                plugin: a.plugin.as_deref(),
                controller_from: a.controller_from.as_deref(),
                estimator_from: a.estimator_from.as_deref(),
                backbone: a.estimator.estimator.as_deref(),
                estimator_config: a.estimator.estimator_config.as_deref(),
                episodes: a.episodes,
                budget: a.budget.as_deref(),
                seed: a.seed,
                out: a.out.clone(),
                resume: a.resume.clone(),
                checkpoint_every: a.checkpoint_every,
                network: &a.network,
                demand_dir: a.demand_dir.as_deref(),
                env_config: a.env_config.as_deref(),
            })
            .map(|_| ())
        }
        Command::Train(a) => {
            if a.controller_from.is_some()
                || a.estimator_from.is_some()
                || a.estimator.estimator.is_some()
                || a.estimator.estimator_config.is_some()
            {
                bail!("--controller-from, --estimator-from, --estimator and --estimator-config are for phases estimator, robust and random-mixture, not baseline");
            }
            commands::train::run(&commands::train::TrainRequest {
                plugin: a.plugin.as_deref(),
                network: &a.network,
                phase: "baseline",
                episodes: a.episodes,
                steps: a.steps,
                budget: a.budget.as_deref(),
                seed: a.seed,
                out: a.out.clone(),
                resume: a.resume.clone(),
                checkpoint_every: a.checkpoint_every,
                demand_dir: a.demand_dir.as_deref(),
                env_config: a.env_config.as_deref(),
                windows: a.windows.clone(),
            })
            .map(|_| ())
        }
        Command::Plugins(a) => commands::plugins::run(&a.paths),
        Command::Networks(a) => match &a.network {
            None => {
                for e in networks::builtin_networks() {
                    println!("{:10} {}", e.name, e.description);
                }
                println!("{:10} any SUMO network with traffic lights, imported (docs/environment.md)", "FILE.net.xml");
                Ok(())
            }
            Some(n) => commands::networks::describe(n, a.demand_dir.as_deref(), a.env_config.as_deref()),
        },
        Command::Bench(a) => host::bench::run(&a),
    }
}

fn main() {
    // Output piped into `head` and the like: end quietly when the reader goes away, as Unix
    // tools do, instead of panicking in println!.
    // SAFETY: restoring the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
