//! `host`: the drmarl command line. Errors are printed as one paragraph naming what is wrong,
//! with exit code 1 (2 for bad command-line usage, from clap).
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

use host::env::TrafficEnv;
use host::eval::{evaluate, EvalBudget};
use host::plugin::{kind_name, PluginLibrary};
use host::records::{JsonlSink, Record, RecordSink};
use host::report::{ControllerReport, GroupInfo, PluginInfo, Report, SCHEMA};
use host::rollout::decisions_per_window;
use host::seeds::{derive, Stream};

#[derive(Parser)]
#[command(name = "host", version, about = "drmarl: multi-agent traffic-signal control on SUMO, evaluated on identical seeds")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: for a non-learning controller, evaluate it on the network's 12 demand groups
    /// and write the report.
    Run(RunArgs),
    /// Evaluate one controller on every demand group.
    Eval(RunArgs),
    /// Evaluate several controllers on identical seeds and write one side-by-side report.
    Compare(CompareArgs),
    /// List the plugins found beside the host (or inspect the given files).
    Plugins(PluginsArgs),
    /// List the built-in networks.
    Networks,
    /// Measure the host against bare `sumo` running the same vehicles.
    Bench(host::bench::BenchArgs),
}

#[derive(Args, Clone)]
struct Common {
    /// Network: a built-in name (see `host networks`).
    #[arg(long, default_value = "grid5x5")]
    network: String,
    /// smoke (1 rollout x 600 s), quick (2 x 3600 s) or paper (10 x 3600 s).
    #[arg(long, default_value = "quick")]
    budget: String,
    /// Override the budget's rollouts per group.
    #[arg(long)]
    rollouts: Option<u32>,
    /// Override the budget's horizon in seconds (a multiple of 600).
    #[arg(long)]
    horizon: Option<u32>,
    /// Master seed; every random stream derives from it.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Output folder (default: out/<command>-<network>-seed<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Read demand groups from this folder: <group>.csv for each training group, every other
    /// CSV is an unseen group (for example ../shared/data/grid5x5/demand).
    #[arg(long)]
    demand_dir: Option<PathBuf>,
}

#[derive(Args)]
struct RunArgs {
    /// [LABEL=]NAME_OR_PATH[@CONFIG.toml]: a plugin name (`fixed-time`), a library path, and an
    /// optional TOML config.
    #[arg(long)]
    plugin: String,
    #[command(flatten)]
    common: Common,
}

#[derive(Args)]
struct CompareArgs {
    /// Repeat for each controller: [LABEL=]NAME_OR_PATH[@CONFIG.toml].
    #[arg(long = "plugin", required = true, num_args = 1)]
    plugins: Vec<String>,
    #[command(flatten)]
    common: Common,
}

#[derive(Args)]
struct PluginsArgs {
    /// Library files or plugin names to inspect; none lists everything found.
    paths: Vec<String>,
}

/// A `--plugin` argument taken apart.
struct PluginArg {
    label: Option<String>,
    target: String,
    config_path: Option<PathBuf>,
}

fn parse_plugin_arg(s: &str) -> PluginArg {
    let (label, rest) = match s.split_once('=') {
        Some((l, r)) if !l.contains('/') && !l.is_empty() => (Some(l.to_string()), r),
        _ => (None, s),
    };
    let (target, config_path) = match rest.rsplit_once('@') {
        Some((t, c)) if !t.is_empty() && !c.is_empty() => (t.to_string(), Some(PathBuf::from(c))),
        _ => (rest.to_string(), None),
    };
    PluginArg { label, target, config_path }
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

fn evaluate_all(command: &str, plugin_args: &[String], common: &Common) -> Result<()> {
    let budget = budget(common)?;
    let scenario = host::scenario::load(&common.network, common.demand_dir.as_deref())?;
    // Load and check every plugin before any simulation runs.
    let mut entries = Vec::new();
    for a in plugin_args {
        let arg = parse_plugin_arg(a);
        let lib = PluginLibrary::find(&arg.target)?;
        if lib.manifest.learns {
            bail!(
                "plugin `{}` learns; training through the three phases is not available yet, only evaluation of non-learning controllers",
                lib.name()
            );
        }
        let config = match &arg.config_path {
            Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?,
            None => String::new(),
        };
        let label = arg.label.clone().unwrap_or_else(|| lib.name().to_string());
        entries.push((label, lib, config));
    }
    for i in 0..entries.len() {
        let mut n = 1;
        while entries[..i].iter().any(|e| e.0 == entries[i].0) {
            n += 1;
            entries[i].0 = format!("{}#{n}", entries[i].0.trim_end_matches(|c: char| c == '#' || c.is_ascii_digit()));
        }
    }
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let out = common.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!("out/{command}-{}-seed{}", env.scenario().name, common.seed))
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut sink = JsonlSink::create(&out.join("events.jsonl")).with_context(|| format!("writing to {}", out.display()))?;
    sink.write(&RunStart {
        command,
        network: &env.scenario().name,
        seed: common.seed,
        budget,
        controllers: entries.iter().map(|e| e.0.clone()).collect(),
    })?;
    let n_groups = env.scenario().evaluation_groups().count() as u64;
    let per_episode = decisions_per_window() * budget.windows() as u64;
    let mut controllers = Vec::new();
    for (label, lib, config) in &entries {
        let seed = derive(common.seed, Stream::PluginInit, &[0]);
        let mut controller = lib
            .controller(env.spec(), config, seed)
            .with_context(|| format!("creating controller `{label}` from {}", lib.path.display()))?;
        let bar = ProgressBar::new(n_groups * u64::from(budget.rollouts) * per_episode);
        bar.set_style(
            ProgressStyle::with_template("{prefix:>14} [{bar:30}] {percent:>3}% {msg} eta {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_prefix(label.clone());
        let started = Instant::now();
        let mut log_error = None;
        let groups = evaluate(
            &mut env,
            &mut controller,
            common.seed,
            budget,
            || bar.inc(1),
            |g| {
                bar.set_message(format!("group {} {}", g.index, g.name));
                let rec = GroupDone { controller: label, group: g, rss_mb: host::memory_mb().map(|m| m.0) };
                if let Err(e) = sink.write(&rec) {
                    log_error.get_or_insert(e);
                }
            },
        )
        .with_context(|| format!("evaluating `{label}`"))?;
        bar.finish_and_clear();
        if let Some(e) = log_error {
            return Err(e).context("writing events.jsonl");
        }
        let info = PluginInfo {
            name: lib.name().to_string(),
            version: lib.manifest.version.to_string(),
            abi_version: lib.abi_version.clone(),
            path: lib.path.display().to_string(),
            config: config.clone(),
        };
        controllers.push(ControllerReport::new(label.clone(), info, groups, started.elapsed().as_secs_f64()));
    }
    let n_train = env.scenario().training_groups.len();
    let report = Report {
        schema: SCHEMA,
        network: env.scenario().name.clone(),
        seed: common.seed,
        budget_name: common.budget.clone(),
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
    };
    report.write(&out)?;
    print!("{}", report.markdown());
    eprintln!("report written to {}", out.join("report.md").display());
    Ok(())
}

fn plugins(args: &PluginsArgs) -> Result<()> {
    let targets: Vec<PathBuf> = if args.paths.is_empty() {
        host::plugin::discover()
    } else {
        args.paths.iter().map(|p| host::plugin::resolve(p)).collect::<Result<_, _>>()?
    };
    if targets.is_empty() {
        println!("no plugins found in {:?}", host::plugin::search_dirs());
        return Ok(());
    }
    let mut failed = 0;
    for path in &targets {
        match PluginLibrary::open(path) {
            Ok(lib) => {
                let m = &lib.manifest;
                println!("{} {} ({}, plugin-api {})", m.name, m.version, kind_name(m.kind), lib.abi_version);
                println!("  {}", m.description);
                println!("  file: {}", lib.path.display());
                if !m.needs.is_empty() {
                    println!("  needs: {}", m.needs.iter().map(|s| s.as_str()).collect::<Vec<_>>().join("; "));
                }
                if !args.paths.is_empty() && !m.config_schema.is_empty() {
                    println!("  default config:");
                    for line in m.config_schema.lines() {
                        println!("    {line}");
                    }
                }
            }
            Err(e) => {
                // Listing keeps going past libraries that are not plugins.
                if !args.paths.is_empty() {
                    failed += 1;
                    eprintln!("error: {e}");
                }
            }
        }
    }
    if failed > 0 {
        bail!("{failed} of {} libraries could not be loaded", targets.len());
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run(a) => evaluate_all("run", std::slice::from_ref(&a.plugin), &a.common),
        Command::Eval(a) => evaluate_all("eval", std::slice::from_ref(&a.plugin), &a.common),
        Command::Compare(a) => evaluate_all("compare", &a.plugins, &a.common),
        Command::Plugins(a) => plugins(&a),
        Command::Networks => {
            for e in networks::builtin_networks() {
                println!("{:10} {}", e.name, e.description);
            }
            Ok(())
        }
        Command::Bench(a) => host::bench::run(&a),
    }
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

