//! `host`: the drmarl command line. Errors are printed as one paragraph naming what is wrong,
//! with exit code 1 (2 for bad command-line usage, from clap).
//!
//! Arguments come in two layers: the clap structs here (what the user typed, shared groups
//! flattened), and the resolved requests of `commands/` (plugins opened once, budget parsed,
//! defaults applied), which call the library.
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

mod commands;

#[derive(Parser)]
#[command(
    name = "host",
    version,
    // An option given twice takes its last value, so what is typed after `--experiment FILE`
    // overrides the file (host/src/experiment.rs puts the file's options first).
    args_override_self = true,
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
    #[command(mut_arg("budget", |a| a.help(RUN_BUDGET)), mut_arg("checkpoint", |a| a.help(RUN_CHECKPOINT)))]
    Run(RunArgs),
    /// Evaluate one controller on every demand group (a learning one from `--checkpoint`).
    Eval(EvalArgs),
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
    /// Create a plugin crate of your own outside this repository: a working controller (or
    /// estimator backbone) to edit, its documented config, a README and unit tests, depending
    /// on this checkout's plugin-api; it builds and loads as created.
    NewPlugin(NewPluginArgs),
    /// Write one evaluation episode of a controller as plain SUMO files (network, vehicles,
    /// its signal states as a program, a .sumocfg) that reproduce it without drmarl, checked
    /// second by second against the episode; optionally open it in sumo-gui or render a video.
    Replay(ReplayArgs),
    /// Run a grid of experiments (plugins × networks × seeds × settings, from a sweep file) as
    /// independent resumable jobs, on this machine or as a Slurm job array, then aggregate
    /// them over seeds; `host sweep status FILE` says where each job stands (docs/experiments.md).
    Sweep(SweepArgs),
    /// Results over seeds: per controller and group the mean with a 95 % bootstrap confidence
    /// interval, the average and worst group likewise, and paired differences on shared seeds,
    /// from finished run/eval/compare folders or a sweep's folder.
    Aggregate(AggregateArgs),
    /// Adversarial evaluation over the whole simplex of demand mixtures: a black-box search
    /// (cross-entropy method, or random search) for the mixture of the training groups that
    /// makes a frozen controller's queue longest, then that mixture beside the uniform one and
    /// every group on held-out seeds (docs/attack.md).
    Attack(AttackArgs),
    /// Where a run folder stands, from its files: each phase's episodes against its target and
    /// its last checkpoint, the recent pace and time left, whether a command is writing it now
    /// and, if none is, the command that resumes it. Reads only.
    Status(StatusArgs),
    /// A worker process, started by the host itself (it speaks the worker protocol on stdin
    /// and stdout).
    #[command(hide = true)]
    Worker,
}

/// The scenario: network, demand and environment settings.
#[derive(Args, Clone, Default)]
pub struct ScenarioArgs {
    /// Network: a built-in name (`grid5x5`, `monaco`; see `host networks`) or the path of a SUMO
    /// .net.xml file, imported with its traffic lights as agents and generated demand groups, or
    /// of a .sumocfg: its network so, and its own demand one more (unseen) group [default:
    /// grid5x5; a resumed run keeps its own].
    #[arg(long)]
    pub network: Option<String>,
    /// Read demand groups from this folder: <group>.csv for each training group, every other
    /// CSV is an unseen group (for example ../shared/data/grid5x5/demand).
    #[arg(long)]
    pub demand_dir: Option<PathBuf>,
    /// Environment overrides: TOML with [observation] and [reward] tables, and [import] for an
    /// imported .net.xml (docs/environment.md).
    #[arg(long)]
    pub env_config: Option<PathBuf>,
    /// Master seed; every random stream derives from it [default: 42; a resumed run keeps its
    /// own].
    #[arg(long)]
    pub seed: Option<u64>,
}

const RUN_BUDGET: &str = "smoke (evaluation 1 rollout x 600 s per group; Phases I/II/III 2/2/2 episodes), quick \
(2 x 3600 s; 60/40/60) or paper (10 x 3600 s; 10^6 decisions = 758 episodes on the grid, 500, 1000)";
const RUN_CHECKPOINT: &str = "Evaluate this trained controller instead of training: a training folder (its latest \
checkpoint) or one checkpoint folder. Its training config is used unless the plugin argument gives one";

/// Worker processes.
#[derive(Args, Clone)]
pub struct ParallelArgs {
    /// Worker processes running episodes at once, one simulation each [default: the machine's
    /// cores, at most one per episode]; 1 runs everything in this process. Results do not
    /// depend on it.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Seconds a worker may take to answer (a whole evaluation episode) before it is taken for
    /// hung, stopped and its episode run again on a new one.
    #[arg(long, default_value_t = host::worker::DEFAULT_TIMEOUT_S)]
    pub worker_timeout: u64,
}

/// How a learner trains.
#[derive(Args, Clone)]
pub struct LearnArgs {
    /// Environments per learner, run side by side in worker processes: at every decision the
    /// controller acts for all of them, and at every window end it updates on all N windows
    /// (vectorised training; docs/training.md). 1 is the paper's protocol. Episodes still count
    /// one per environment, in rounds of N [default: 1; a resumed run keeps its own].
    #[arg(long)]
    pub envs: Option<u32>,
    /// Seconds a worker may take to answer one decision step before it is taken for hung.
    #[arg(long, default_value_t = host::worker::DEFAULT_TIMEOUT_S)]
    pub step_timeout: u64,
}

/// The controller of `run` and `eval`.
#[derive(Args, Clone)]
pub struct ControllerArgs {
    /// [LABEL=]NAME_OR_PATH[@CONFIG.toml]: a plugin name (`fixed-time`), a library path, and an
    /// optional TOML config.
    #[arg(long)]
    pub plugin: String,
    /// A trained controller: a training folder (its latest checkpoint) or one checkpoint folder.
    /// Its training config is used unless the plugin argument gives one.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
}

/// How much evaluation: a named budget, optionally overridden.
#[derive(Args, Clone)]
pub struct EvalBudgetArgs {
    /// Evaluation per group: smoke (1 rollout x 600 s), quick (2 x 3600 s) or paper (10 x 3600 s).
    #[arg(long, default_value = "quick")]
    pub budget: String,
    /// Override the budget's rollouts per group.
    #[arg(long)]
    pub rollouts: Option<u32>,
    /// Override the budget's horizon in seconds (a multiple of 600).
    #[arg(long)]
    pub horizon: Option<u32>,
    /// Also measure the CO₂ the vehicles emit (SUMO's emission model, kg per group in the
    /// report); adds 15-25 % to an evaluation episode (docs/benchmarks.md).
    #[arg(long)]
    pub co2: bool,
}

#[derive(Args)]
pub struct RunArgs {
    /// An experiment file standing for this command's options (docs/experiments.md); options
    /// typed as well override it. Relative paths in it are relative to its folder.
    #[arg(long, value_name = "FILE.toml")]
    pub experiment: Option<PathBuf>,
    #[command(flatten)]
    pub controller: ControllerArgs,
    #[command(flatten)]
    pub estimator: EstimatorArgs,
    /// Controllers that do not learn, evaluated beside the others on the same seeds, separated
    /// by commas: each [LABEL=]NAME_OR_PATH[@CONFIG.toml], e.g. fixed-time,max-pressure.
    #[arg(long, value_delimiter = ',')]
    pub baselines: Vec<String>,
    /// Also run an ablation: `random-mixture` retrains for Phase III's episodes on uniformly
    /// random mixtures instead of the estimator's, and is evaluated beside the others.
    #[arg(long)]
    pub ablation: Option<String>,
    /// End with `host attack` on the Phase I, the DR and the ablation's controllers, with the budget's search
    /// and the run's seed, into <out>/attack (docs/attack.md) [default: on, except at the smoke
    /// budget].
    #[arg(long, overrides_with = "no_attack")]
    pub attack: bool,
    /// Skip the closing attack.
    #[arg(long)]
    pub no_attack: bool,
    #[command(flatten)]
    pub learn: LearnArgs,
    #[command(flatten)]
    pub budget: EvalBudgetArgs,
    #[command(flatten)]
    pub parallel: ParallelArgs,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Output folder [default: out/run-<plugin>-<network>-seed<seed>].
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Args)]
struct EvalArgs {
    /// An experiment file standing for this command's options (docs/experiments.md); options
    /// typed as well override it. Relative paths in it are relative to its folder.
    #[arg(long, value_name = "FILE.toml")]
    pub experiment: Option<PathBuf>,
    #[command(flatten)]
    controller: ControllerArgs,
    #[command(flatten)]
    budget: EvalBudgetArgs,
    #[command(flatten)]
    parallel: ParallelArgs,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output folder [default: out/eval-<network>-seed<seed>].
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct CompareArgs {
    /// An experiment file standing for this command's options (docs/experiments.md); options
    /// typed as well override it. Relative paths in it are relative to its folder.
    #[arg(long, value_name = "FILE.toml")]
    pub experiment: Option<PathBuf>,
    /// Repeat for each controller: [LABEL=]NAME_OR_PATH[@CONFIG.toml].
    #[arg(long = "plugin", required = true, num_args = 1)]
    plugins: Vec<String>,
    /// A trained controller for the plugin with that label: [LABEL=]DIR (repeatable).
    #[arg(long = "checkpoint", num_args = 1)]
    checkpoints: Vec<String>,
    /// Also pair OTHER against BASE, by their labels (repeatable). Every controller is always
    /// paired against the first; needs 2 rollouts or more.
    #[arg(long = "pair", value_name = "BASE,OTHER", num_args = 1)]
    pairs: Vec<String>,
    #[command(flatten)]
    budget: EvalBudgetArgs,
    #[command(flatten)]
    parallel: ParallelArgs,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output folder [default: out/compare-<network>-seed<seed>].
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args, Clone, Default)]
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
    /// [LABEL=]NAME_OR_PATH[@CONFIG.toml]; with --resume or --controller-from, taken from that
    /// run when omitted.
    #[arg(long)]
    plugin: Option<String>,
    /// `baseline` (Phase I, the fixed schedule of the 11 groups), `estimator` (Phase II),
    /// `robust` (Phase III) or `random-mixture` (the ablation of Phase III) [default: baseline,
    /// or with --resume the phase of that run].
    #[arg(long)]
    phase: Option<String>,
    /// Phases estimator, robust and random-mixture: the Phase I folder the controller starts from.
    #[arg(long)]
    controller_from: Option<PathBuf>,
    /// Phase robust: the Phase II folder the estimator starts from.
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
    /// The phase's episodes by name: smoke (2), quick (Phase I 60, II 40, III 60), paper (Phase I
    /// 10^6 decisions = 758 episodes on the grid, II 500, III 1000) [default: quick, or with
    /// --resume the run's target].
    #[arg(long)]
    budget: Option<String>,
    /// Continue the run in this folder from its latest checkpoint (its plugin, network, seed and
    /// settings unless given again).
    #[arg(long, conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Episodes between checkpoints; one is always written at the end [default: 10, or the
    /// resumed run's].
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Phase I: the windows of an episode as group numbers, e.g. `3` or `3,3,4` (default: every
    /// training group once, in order: the paper's Phase I).
    #[arg(long, value_delimiter = ',')]
    windows: Vec<usize>,
    #[command(flatten)]
    learn: LearnArgs,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output folder [default: out/train-<plugin>-<network>-seed<seed> for Phase I,
    /// out/<phase>-<plugin>-<network>-seed<seed> otherwise].
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct ReplayArgs {
    #[command(flatten)]
    controller: ControllerArgs,
    /// The demand group: its number in the report (1-based) or its name.
    #[arg(long)]
    group: String,
    /// Which of the evaluation's rollouts of that group (1-based), with the same seeds as in
    /// the report.
    #[arg(long, default_value_t = 1)]
    rollout: u32,
    #[command(flatten)]
    budget: EvalBudgetArgs,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output folder [default: out/replay-<label>-<network>-group<G>-rollout<R>-seed<seed>].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Then open the replay in sumo-gui (needs a display).
    #[arg(long)]
    gui: bool,
    /// Also render it to this MP4 file: sumo-gui on a virtual display (xvfb-run) and ffmpeg,
    /// both installed by `scripts/setup.sh --video`.
    #[arg(long)]
    video: Option<PathBuf>,
    /// Simulated seconds between video frames.
    #[arg(long, default_value_t = 2, requires = "video")]
    video_step: u32,
    /// Frames per second of the video (with --video-step 2, 30 fps plays 60x real time).
    #[arg(long, default_value_t = 30, requires = "video")]
    video_fps: u32,
    /// Keep the PNG frames (in the replay folder's frames/) after encoding.
    #[arg(long, requires = "video")]
    keep_frames: bool,
}

#[derive(Args)]
struct NetworksArgs {
    /// A built-in name, a .net.xml file or a .sumocfg to describe.
    network: Option<String>,
    /// Read demand groups from this folder (as for `run`).
    #[arg(long)]
    demand_dir: Option<PathBuf>,
    /// Environment overrides, including [import] (as for `run`).
    #[arg(long)]
    env_config: Option<PathBuf>,
}

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct SweepArgs {
    #[command(subcommand)]
    action: Option<SweepAction>,
    /// The sweep file: an [experiment] table, a [grid] of values to combine, [resources] and
    /// [slurm] settings (docs/experiments.md).
    #[arg(required = true, value_name = "SWEEP.toml")]
    file: Option<PathBuf>,
    /// Print the jobs (and whether each is done) and stop.
    #[arg(long)]
    plan: bool,
    /// Where the jobs run: `local` (this machine, as many at once as its cores allow) or
    /// `slurm` (a job array and an aggregation job after it, through sbatch).
    #[arg(long, value_enum, default_value = "local")]
    engine: EngineArg,
    /// With --engine slurm: write the batch scripts into <out>/slurm and print the sbatch
    /// commands, without submitting.
    #[arg(long)]
    dry_run: bool,
    /// Local engine: jobs at once [default: the cores / resources.cpus_per_task].
    #[arg(long)]
    jobs: Option<usize>,
    /// The sweep's folder, instead of the file's `out` (for example a run folder outside the
    /// work tree); `host sweep status` needs the same --out.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    bootstrap: BootstrapArgs,
}

#[derive(Subcommand)]
enum SweepAction {
    /// Each job's state (done, failed with its error, running or queued in Slurm, pending)
    /// from its folder and, where Slurm is reachable, squeue and sacct.
    Status {
        /// The sweep file.
        #[arg(value_name = "SWEEP.toml")]
        file: PathBuf,
        /// The sweep's folder, if it was run with --out.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum EngineArg {
    Local,
    Slurm,
}

/// The bootstrap of the confidence intervals.
#[derive(Args)]
struct BootstrapArgs {
    /// Bootstrap resamples per interval.
    #[arg(long, default_value_t = 10_000)]
    resamples: usize,
    /// Seed of the bootstrap (the same seed gives the same intervals).
    #[arg(long, default_value_t = 0)]
    bootstrap_seed: u64,
}

#[derive(Args)]
struct StatusArgs {
    /// A folder of `host run` (its --out) or of `host train`.
    #[arg(value_name = "DIR")]
    dir: PathBuf,
}

#[derive(Args)]
struct AggregateArgs {
    /// Finished `host run`/`eval`/`compare` folders (one per seed) or sweep folders.
    #[arg(required = true, value_name = "DIR")]
    dirs: Vec<PathBuf>,
    /// Output folder [default: <DIR>/aggregate for one sweep folder, else out/aggregate].
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    bootstrap: BootstrapArgs,
}

#[derive(Args)]
struct AttackArgs {
    /// [LABEL=]NAME_OR_PATH[@CONFIG.toml], repeatable: each controller is attacked on the same
    /// seeds, and the final stage runs every controller on every worst case found.
    #[arg(long = "plugin", required = true, num_args = 1)]
    plugins: Vec<String>,
    /// A trained controller for the plugin with that label: [LABEL=]DIR (repeatable).
    #[arg(long = "checkpoint", num_args = 1)]
    checkpoints: Vec<String>,
    /// smoke (2 generations × 4 candidates of 600 s, 1 final rollout), quick (6 × 8 of 3600 s,
    /// 2) or paper (16 × 16 of 3600 s, 10).
    #[arg(long, default_value = "quick")]
    budget: String,
    /// `cem`: the cross-entropy method; `random`: uniform random mixtures, the same episodes.
    #[arg(long, value_enum, default_value = "cem")]
    optimiser: OptimiserArg,
    /// What the search maximises: `queue` (the report's metric) or `waiting` (vehicle-hours
    /// halted or waiting to enter: the CB-WCE's reward).
    #[arg(long, value_enum, default_value = "queue")]
    objective: ObjectiveArg,
    /// Override the candidates per generation.
    #[arg(long)]
    population: Option<usize>,
    /// Override the generations.
    #[arg(long)]
    generations: Option<usize>,
    /// Override the seconds per episode (a multiple of 600).
    #[arg(long)]
    horizon: Option<u32>,
    /// Override the final stage's rollouts per demand.
    #[arg(long)]
    rollouts: Option<u32>,
    /// Search one mixture per window instead of one held over the episode.
    #[arg(long)]
    per_window: bool,
    /// A Phase II or III folder: its CB-WCE's mean mixture (over its last episodes), that of
    /// its costliest round and its costliest episodes (by the objective; see
    /// --estimator-finalists) are measured in the final stage beside the search's (repeatable).
    #[arg(long, num_args = 1)]
    estimator_from: Vec<PathBuf>,
    /// How many of each --estimator-from folder's costliest episodes to replay, each with the
    /// weights its windows ran, as the estimator's finalists [default: 3, as a search's; left
    /// out with a warning when those episodes have another number of windows than --horizon's].
    #[arg(long, value_name = "N", requires = "estimator_from")]
    estimator_finalists: Option<usize>,
    /// A mixture to measure in the final stage (repeatable): [NAME=]W1,…,Wk in the training
    /// groups' order, or [NAME=]GROUP:W,… (the others 0); `|` between windows; each window's
    /// weights are scaled to sum to 1.
    #[arg(long = "mixture", num_args = 1, value_name = "[NAME=]WEIGHTS")]
    mixtures: Vec<String>,
    /// An earlier attack's folder: the worst mixture it found for each controller is measured
    /// here too, on this attack's seeds and controllers (repeatable).
    #[arg(long, num_args = 1, value_name = "DIR")]
    mixture_from: Vec<PathBuf>,
    /// Skip the search: the final stage alone, on the given mixtures (--mixture,
    /// --mixture-from, --estimator-from), the uniform mixture and every group.
    #[arg(long)]
    no_search: bool,
    /// The final stage's held-out seeds from this master seed instead of --seed: searches run
    /// on different seeds measured on the same held-out episodes.
    #[arg(long, value_name = "SEED")]
    final_seed: Option<u64>,
    #[command(flatten)]
    parallel: ParallelArgs,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output folder [default: out/attack-<network>-seed<seed>].
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum OptimiserArg {
    Cem,
    Random,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ObjectiveArg {
    Queue,
    Waiting,
}

#[derive(Args)]
struct PluginsArgs {
    /// Library files or plugin names to inspect; none lists everything found.
    paths: Vec<String>,
}

#[derive(Args)]
struct NewPluginArgs {
    /// Folder of the new crate; its last component is the plugin's name (lower case, digits,
    /// '-'), e.g. ../my-controller. It must not exist yet (or be empty).
    path: PathBuf,
    /// What the plugin is.
    #[arg(long, value_enum, default_value = "controller")]
    role: commands::new_plugin::Role,
    /// The plugin-api crate to depend on [default: the one of the checkout this host was built
    /// from].
    #[arg(long)]
    plugin_api: Option<PathBuf>,
    /// Cargo target folder of the crate, shared with the other plugins so abi_stable compiles
    /// once [default: ~/.cache/drmarl/plugin-target, or under $XDG_CACHE_HOME].
    #[arg(long)]
    target_dir: Option<PathBuf>,
}

fn run(cli: Cli) -> anyhow::Result<()> {
    use commands::{evaluate, record, run, train};
    match cli.command {
        Command::Run(a) => {
            let mut r = run::RunRequest::resolve(&a)?;
            r.set_record(record::of_run(&a));
            run::run(r)
        }
        Command::Eval(a) => {
            let ck: Vec<String> = a.controller.checkpoint.iter().map(|p| p.display().to_string()).collect();
            let plugins = vec![host::plugin::LoadedPlugin::open(&a.controller.plugin)?];
            let mut r = evaluate::EvalRequest::resolve(
                "eval",
                plugins,
                ck,
                &a.budget,
                &a.scenario,
                &a.parallel,
                a.out.clone(),
            )?;
            r.record = Some(record::of_eval(&a));
            evaluate::run(r)
        }
        Command::Compare(a) => {
            let plugins =
                a.plugins.iter().map(|p| host::plugin::LoadedPlugin::open(p)).collect::<anyhow::Result<Vec<_>>>()?;
            let mut r = evaluate::EvalRequest::resolve(
                "compare",
                plugins,
                a.checkpoints.clone(),
                &a.budget,
                &a.scenario,
                &a.parallel,
                a.out.clone(),
            )?;
            r.pairs = evaluate::pairs(&a.pairs, &r.entries, r.budget.eval.rollouts)?;
            r.record = Some(record::of_compare(&a));
            evaluate::run(r)
        }
        Command::Train(a) => train::run(&train::TrainRequest {
            plugin: a.plugin.as_deref(),
            phase: a.phase.as_deref(),
            controller_from: a.controller_from.as_deref(),
            estimator_from: a.estimator_from.as_deref(),
            estimator: &a.estimator,
            episodes: a.episodes,
            steps: a.steps,
            budget: a.budget.as_deref(),
            resume: a.resume.as_deref(),
            checkpoint_every: a.checkpoint_every,
            windows: &a.windows,
            learn: &a.learn,
            scenario: &a.scenario,
            out: a.out.as_deref(),
        })
        .map(|_| ()),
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
        Command::NewPlugin(a) => commands::new_plugin::run(&commands::new_plugin::NewPlugin {
            path: a.path,
            role: a.role,
            plugin_api: a.plugin_api,
            target_dir: a.target_dir,
        })
        .map(|_| ()),
        Command::Replay(a) => commands::replay::run(commands::replay::ReplayRequest {
            plugin: host::plugin::LoadedPlugin::open(&a.controller.plugin)?,
            checkpoint: a.controller.checkpoint.as_deref(),
            group: &a.group,
            rollout: a.rollout,
            budget: &a.budget,
            scenario: &a.scenario,
            out: a.out,
            gui: a.gui,
            video: a.video.map(|path| commands::replay::Video {
                path,
                step_s: a.video_step,
                fps: a.video_fps,
                keep_frames: a.keep_frames,
            }),
        }),
        Command::Sweep(a) => commands::sweep::run(a),
        Command::Attack(a) => commands::attack::run(a),
        Command::Aggregate(a) => commands::sweep::aggregate(a),
        Command::Status(a) => {
            print!("{}", host::run_status::status(&a.dir)?);
            Ok(())
        }
        Command::Worker => host::worker::server::serve(),
    }
}

fn main() {
    // Output piped into `head` and the like: end quietly when the reader goes away, as Unix
    // tools do, instead of panicking in println!.
    // SAFETY: restoring the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let raw: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let args = match raw.iter().map(|a| a.to_str().map(String::from)).collect::<Option<Vec<String>>>() {
        Some(text) => match host::experiment::expand_args(text) {
            Ok(a) => a.into_iter().map(Into::into).collect(),
            Err(e) => {
                eprintln!("error: {e:#}");
                std::process::exit(1);
            }
        },
        // clap reports an argument that is not UTF-8 itself.
        None => raw,
    };
    let cli = Cli::parse_from(args);
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
