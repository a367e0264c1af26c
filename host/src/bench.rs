//! `host bench`: the host's cost over SUMO itself.
//!
//! One episode of one demand group runs through the host (a controller plugin acting and full
//! observation every 5 s, metrics every second). The host writes the vehicles it inserted as a
//! route file, and bare `sumo` then runs that file on the same network with the same seed.
//! So that both simulate the same traffic, the host runs the fixed-time plugin with its default
//! plan (every phase 30 s, the 2 s clearance inside the first interval of a new phase) and bare
//! SUMO runs the same plan as a static `tlLogic` (only the very first cycle differs: SUMO's
//! program starts 2 s into the cycle). A third timing, libsumo stepping the same files with no
//! reads at all, separates the cost of running SUMO in-process from the cost of the host's work.
//! Each side runs `repeat` times, alternating; the ratios of medians are reported with the
//! host's peak resident memory.
use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::demand::sample_window;
use crate::env::{TrafficEnv, WINDOW_S};
use crate::eval::{eval_plan, EvalBudget};
use crate::plugin::PluginLibrary;
use crate::replay::xml;
use crate::rollout::{run_episode, WindowDemand};
use crate::seeds::{derive, Stream};

#[derive(Args, Clone, Debug)]
pub struct BenchArgs {
    /// Network: a built-in name or a .net.xml file (as for `run`).
    #[arg(long, default_value = "grid5x5")]
    pub network: String,
    /// Demand group (1-based).
    #[arg(long, default_value_t = 1)]
    pub group: usize,
    /// Episode length in seconds (multiple of 600).
    #[arg(long, default_value_t = 3600)]
    pub horizon: u32,
    /// Timed repetitions of each side.
    #[arg(long, default_value_t = 5)]
    pub repeat: u32,
    /// Master seed of the episodes' streams.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Further episodes run after the timings, recording resident memory after each (nothing is
    /// kept between them), to show the episode loop does not grow.
    #[arg(long, default_value_t = 20)]
    pub memory_episodes: u32,
    /// Folder for the route file and bench.json.
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// Instead: time one Phase I training episode (every training group once) for each of these
    /// plugins against the same episode with fixed-time, e.g. `--train ia2c,ma2c,ppo,iql-lr`.
    #[arg(long, value_delimiter = ',')]
    pub train: Vec<String>,
    /// Instead: time `repeat` episodes of Phase I, Phase II and Phase III for this learning
    /// plugin in this process (the estimator backbone from `--estimator`), as ratios to Phase I.
    #[arg(long)]
    pub phases: Option<String>,
    /// With --phases: start the controller from this Phase I folder or checkpoint.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// With --phases: the estimator backbone plugin.
    #[arg(long, default_value = "cnn")]
    pub estimator: String,
    /// Run the host's episodes without SUMO's tripinfo device (as training does), to measure
    /// what it costs.
    #[arg(long)]
    pub without_tripinfo: bool,
    /// Measure CO₂ in the host's episodes (as `--co2` does), to measure what it costs.
    #[arg(long)]
    pub co2: bool,
}

/// One phase's episode timing (`host bench --phases`).
#[derive(Debug, Serialize)]
pub struct PhaseBenchRow {
    pub phase: String,
    /// Median wall seconds of an episode, and the ratio to Phase I's.
    pub episode_s: f64,
    pub ratio: f64,
    /// Median seconds per episode inside the controller and inside the estimator.
    pub controller_s: f64,
    pub estimator_s: f64,
    pub mean_queue: f64,
}

fn median_step(walls: &[f64]) -> f64 {
    let steps: Vec<f64> = walls
        .iter()
        .scan(0.0, |prev, w| {
            let d = w - *prev;
            *prev = *w;
            Some(d)
        })
        .collect();
    median(&steps)
}

/// `host bench --phases PLUGIN`: Phase I, II and III episodes of one controller, in this process.
fn run_phase_bench(args: &BenchArgs, plugin: &str) -> Result<()> {
    use crate::phases::{run_phase, Phase, PhaseSpec};
    let scenario = crate::scenario::load(&args.network, None)?;
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let lib = PluginLibrary::find(plugin)?;
    let mut controller = crate::plugin::make_controller(&lib, env.spec(), "", args.seed)?;
    if let Some(ck) = &args.checkpoint {
        let dir = crate::checkpoint::resolve(ck)?;
        crate::checkpoint::load_into(&mut controller, &dir, &env.scenario().name.clone())?;
    }
    let tmp = tempfile::tempdir().context("creating a temporary folder")?;
    let n = u64::from(args.repeat.max(1));
    let blib = PluginLibrary::find(&args.estimator)?;
    let config = crate::estimator::EstimatorConfig::default();
    let backbone = config.create_backbone(&blib, env.spec(), "", derive(args.seed, Stream::PluginInit, &[1]))?;
    let mut est = crate::estimator::Estimator::new(backbone, config, env.spec());
    let mut out: Vec<PhaseBenchRow> = Vec::new();
    let mut base = f64::NAN;
    for phase in [Phase::Baseline, Phase::Estimator, Phase::Robust] {
        let spec = PhaseSpec {
            phase,
            plugin: lib.name().into(),
            plugin_version: String::new(),
            plugin_path: String::new(),
            config: String::new(),
            network: env.scenario().name.clone(),
            network_source: args.network.clone(),
            demand_dir: String::new(),
            seed: args.seed,
            episodes: n,
            checkpoint_every: n,
            envs: 1,
            windows: Vec::new(),
            env_config: String::new(),
            backbone: if phase.uses_estimator() { blib.name().into() } else { String::new() },
            backbone_path: String::new(),
            backbone_config: String::new(),
            estimator_config: String::new(),
            controller_from: String::new(),
            estimator_from: String::new(),
            environment: String::new(),
        };
        let est = if phase.uses_estimator() { Some(&mut est) } else { None };
        let dir = tmp.path().join(phase.name());
        let workers = crate::worker::WorkerOptions::in_process();
        let run = crate::phases::engine::PhaseRun { spec: &spec, dir: &dir, start: 0, workers: &workers };
        let rows = run_phase(&mut env, &mut controller, est, run, &mut crate::phases::engine::Quiet)?;
        let e = median_step(&rows.iter().map(|r| r.wall_s).collect::<Vec<_>>());
        if phase == Phase::Baseline {
            base = e;
        }
        out.push(PhaseBenchRow {
            phase: format!("{} ({})", phase.title(), phase.name()),
            episode_s: e,
            ratio: e / base,
            controller_s: median(&rows.iter().map(|r| r.controller_s).collect::<Vec<_>>()),
            estimator_s: median(&rows.iter().map(|r| r.estimator_s).collect::<Vec<_>>()),
            mean_queue: rows.iter().map(|r| r.mean_queue).sum::<f64>() / rows.len().max(1) as f64,
        });
    }
    let json = serde_json::to_string_pretty(&out)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    networks::write_atomic(&args.out.join("phase-bench.json"), json.as_bytes())?;
    println!("{json}");
    Ok(())
}

#[derive(Debug, Serialize)]
pub struct BenchResult {
    pub network: String,
    pub group: String,
    pub horizon_s: u32,
    pub vehicles: usize,
    pub host_s: Vec<f64>,
    pub sumo_s: Vec<f64>,
    pub libsumo_step_s: Vec<f64>,
    pub host_median_s: f64,
    pub sumo_median_s: f64,
    pub libsumo_step_median_s: f64,
    /// host / bare sumo
    pub ratio: f64,
    /// libsumo stepping alone / bare sumo
    pub stepping_ratio: f64,
    /// CPU seconds (user + system): less sensitive than wall time to other load on the machine.
    pub host_cpu_s: Vec<f64>,
    pub sumo_cpu_s: Vec<f64>,
    pub cpu_ratio: f64,
    pub host_peak_rss_mb: Option<f64>,
    /// Resident memory (MB) after each memory episode.
    pub rss_after_episode_mb: Vec<f64>,
}

/// CPU seconds used so far by this process (`who = RUSAGE_SELF`) or its waited-for children.
fn cpu_seconds(who: libc::c_int) -> f64 {
    // SAFETY: getrusage fills the zeroed struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(who, &mut u) } != 0 {
        return f64::NAN;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        (s[m - 1] + s[m]) / 2.0
    }
}

/// Writes the vehicles an evaluation episode inserts as a SUMO route file, sorted by departure.
fn write_routes(env: &TrafficEnv, plan: &crate::rollout::EpisodePlan, path: &Path) -> Result<usize> {
    let vt = &env.scenario().vehicle_type;
    let mut vehicles = Vec::new();
    for (w, (demand, seed)) in plan.windows.iter().enumerate() {
        let WindowDemand::Group(k) = demand else { continue };
        let rates = env.demand().rates_at(*k, w).unwrap_or_default();
        vehicles.extend(sample_window(rates, w as f64 * WINDOW_S, WINDOW_S, *seed));
    }
    let routes = env.routes();
    let mut order: Vec<usize> = (0..vehicles.len()).filter(|&i| routes[vehicles[i].pair].is_some()).collect();
    order.sort_by(|&a, &b| vehicles[a].depart.total_cmp(&vehicles[b].depart).then(a.cmp(&b)));
    let mut s = String::from("<routes>\n");
    let _ = writeln!(
        s,
        "  <vType id=\"{}\" length=\"{}\" accel=\"{}\" decel=\"{}\"/>",
        xml(&vt.id),
        vt.length,
        vt.accel,
        vt.decel
    );
    for (n, &i) in order.iter().enumerate() {
        let v = &vehicles[i];
        let edges = routes[v.pair].as_ref().map(|e| xml(&e.join(" "))).unwrap_or_default();
        let _ = writeln!(
            s,
            "  <vehicle id=\"v{n}\" type=\"{}\" depart=\"{:.2}\" speedFactor=\"{:.4}\"><route edges=\"{edges}\"/></vehicle>",
            xml(&vt.id),
            v.depart,
            v.speed_factor
        );
    }
    s.push_str("</routes>\n");
    networks::write_atomic(path, s.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    Ok(order.len())
}

/// Green seconds per phase of the fixed-time plugin's default plan.
const FIXED_GREEN_S: f64 = 30.0;

/// The fixed-time default plan as SUMO programs: per agent, for each action, the clearance from
/// the previous action (2 s, when one is needed) and then its green for the rest of the 30 s.
fn write_fixed_time_program(env: &TrafficEnv, path: &Path) -> Result<()> {
    let clear = env.spec().clearance_s;
    let mut s = String::from("<additional>\n");
    for (id, phases) in env.signal_programs() {
        let _ = writeln!(s, "  <tlLogic id=\"{}\" type=\"static\" programID=\"bench\" offset=\"{clear}\">", xml(id));
        for k in 0..phases.len() {
            let prev = &phases[(k + phases.len() - 1) % phases.len()];
            match crate::env::clearance::clearance_state(prev, &phases[k]) {
                Some(c) if phases.len() > 1 => {
                    let _ = writeln!(s, "    <phase duration=\"{clear}\" state=\"{c}\"/>");
                    let _ = writeln!(s, "    <phase duration=\"{}\" state=\"{}\"/>", FIXED_GREEN_S - clear, phases[k]);
                }
                _ => {
                    let _ = writeln!(s, "    <phase duration=\"{FIXED_GREEN_S}\" state=\"{}\"/>", phases[k]);
                }
            }
        }
        s.push_str("  </tlLogic>\n");
    }
    s.push_str("</additional>\n");
    networks::write_atomic(path, s.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

/// libsumo stepping the bench files, reading nothing.
fn libsumo_step_only(args: &[String], horizon: u32) -> Result<f64> {
    let t = Instant::now();
    let mut sim = libsumo::Simulation::load(args).context("loading the bench files in libsumo")?;
    for _ in 0..horizon {
        sim.step()?;
    }
    sim.close()?;
    Ok(t.elapsed().as_secs_f64())
}

/// One plugin's Phase I episode timing.
#[derive(Debug, Serialize)]
pub struct TrainBenchRow {
    pub plugin: String,
    /// Wall seconds of the whole episode (median of `repeat`).
    pub episode_s: f64,
    /// Of which inside the plugin's calls.
    pub controller_s: f64,
    /// episode / fixed-time episode: includes SUMO's cost of the traffic this controller makes.
    pub ratio: f64,
    /// (fixed-time episode + this plugin's own time) / fixed-time episode: the plugin's cost.
    pub compute_ratio: f64,
    pub mean_queue: f64,
}

/// `host bench --train ...`: a Phase I episode per plugin against fixed-time, all in this process.
fn run_train_bench(args: &BenchArgs) -> Result<()> {
    let scenario = crate::scenario::load(&args.network, None)?;
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let groups: Vec<usize> = (0..env.scenario().training_groups.len()).collect();
    let plan = crate::phases::plan(args.seed, crate::phases::Phase::Baseline, 0, &groups);
    let mut names = vec!["fixed-time".to_string()];
    names.extend(args.train.iter().filter(|n| n.as_str() != "fixed-time").cloned());
    let mut rows: Vec<TrainBenchRow> = Vec::new();
    let mut base = f64::NAN;
    for name in &names {
        let lib = PluginLibrary::find(name)?;
        let mut controller = lib.controller(env.spec(), "", derive(args.seed, Stream::PluginInit, &[0]))?;
        let (mut times, mut inside, mut queue) = (Vec::new(), Vec::new(), 0.0);
        for _ in 0..args.repeat.max(1) {
            let t = Instant::now();
            let out = run_episode(&mut env, &mut controller, &plan, || {})?;
            times.push(t.elapsed().as_secs_f64());
            inside.push(out.controller_s);
            queue = out.seconds.iter().map(|s| f64::from(s.queue)).sum::<f64>() / out.seconds.len().max(1) as f64;
        }
        let (e, c) = (median(&times), median(&inside));
        if rows.is_empty() {
            base = e - c;
        }
        rows.push(TrainBenchRow {
            plugin: name.clone(),
            episode_s: e,
            controller_s: c,
            ratio: e / base,
            compute_ratio: (base + c) / base,
            mean_queue: queue,
        });
    }
    let json = serde_json::to_string_pretty(&rows)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    networks::write_atomic(&args.out.join("train-bench.json"), json.as_bytes())?;
    println!("{json}");
    Ok(())
}

pub fn run(args: &BenchArgs) -> Result<()> {
    if let Some(p) = &args.phases {
        return run_phase_bench(args, p);
    }
    if !args.train.is_empty() {
        return run_train_bench(args);
    }
    let scenario = crate::scenario::load(&args.network, None)?;
    let tt = scenario.time_to_teleport;
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    env.set_trip_statistics(!args.without_tripinfo);
    env.set_co2(args.co2);
    let n_groups = env.demand().n_groups();
    if args.group == 0 || args.group > n_groups {
        anyhow::bail!("--group {} is out of range 1..={n_groups}", args.group);
    }
    let group = args.group - 1;
    let budget = EvalBudget { rollouts: 1, horizon_s: args.horizon };
    let plan = eval_plan(args.seed, group, 0, budget);
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let routes = args.out.join("bench.rou.xml");
    // Bare sumo gets every route written out, so a lazily routed table is routed now.
    env.route_every_pair().context("routing the demand pairs")?;
    let vehicles = write_routes(&env, &plan, &routes)?;
    let program = args.out.join("bench.tls.add.xml");
    write_fixed_time_program(&env, &program)?;
    let lib = PluginLibrary::find("fixed-time")?;
    let config = format!("green_s = [{FIXED_GREEN_S:.1}]");
    let mut controller = lib.controller(env.spec(), &config, derive(args.seed, Stream::PluginInit, &[0]))?;
    let sumo = libsumo::sumo_binary("sumo");
    // The configuration's own programs too, for the lights that are no agents.
    let mut sumo_args = crate::env::scenario_args(env.scenario(), &[&program]);
    sumo_args.extend([
        "-r".into(),
        routes.display().to_string(),
        "--end".into(),
        args.horizon.to_string(),
        "--seed".into(),
        plan.sumo_seed.to_string(),
        "--time-to-teleport".into(),
        tt.to_string(),
    ]);
    let (mut host_s, mut sumo_s, mut step_s) = (Vec::new(), Vec::new(), Vec::new());
    let (mut host_cpu, mut sumo_cpu) = (Vec::new(), Vec::new());
    for _ in 0..args.repeat.max(1) {
        let (t, c) = (Instant::now(), cpu_seconds(libc::RUSAGE_SELF));
        run_episode(&mut env, &mut controller, &plan, || {})?;
        host_s.push(t.elapsed().as_secs_f64());
        host_cpu.push(cpu_seconds(libc::RUSAGE_SELF) - c);
        let (t, c) = (Instant::now(), cpu_seconds(libc::RUSAGE_CHILDREN));
        let status = Command::new(&sumo)
            .args(&sumo_args)
            .stdout(std::process::Stdio::null())
            .status()
            .with_context(|| format!("running {}", sumo.display()))?;
        sumo_s.push(t.elapsed().as_secs_f64());
        sumo_cpu.push(cpu_seconds(libc::RUSAGE_CHILDREN) - c);
        if !status.success() {
            anyhow::bail!("bare sumo failed on {}", routes.display());
        }
        step_s.push(libsumo_step_only(&sumo_args, args.horizon)?);
    }
    let mut rss = Vec::new();
    for _ in 0..args.memory_episodes {
        run_episode(&mut env, &mut controller, &plan, || {})?;
        rss.extend(crate::memory_mb().map(|m| m.0));
    }
    let (hm, sm, lm) = (median(&host_s), median(&sumo_s), median(&step_s));
    let result = BenchResult {
        network: env.scenario().name.clone(),
        group: env.demand().group_names[group].clone(),
        horizon_s: args.horizon,
        vehicles,
        host_s,
        sumo_s,
        libsumo_step_s: step_s,
        host_median_s: hm,
        sumo_median_s: sm,
        libsumo_step_median_s: lm,
        ratio: hm / sm,
        stepping_ratio: lm / sm,
        cpu_ratio: median(&host_cpu) / median(&sumo_cpu),
        host_cpu_s: host_cpu,
        sumo_cpu_s: sumo_cpu,
        host_peak_rss_mb: crate::memory_mb().map(|m| m.1),
        rss_after_episode_mb: rss,
    };
    let json = serde_json::to_string_pretty(&result)?;
    networks::write_atomic(&args.out.join("bench.json"), json.as_bytes())?;
    println!("{json}");
    Ok(())
}
