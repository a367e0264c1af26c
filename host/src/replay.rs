//! Replays: one evaluation episode written as plain SUMO files that reproduce it without drmarl.
//!
//! The host runs the episode as the evaluation does (same seeds, same controller), recording
//! every vehicle it inserts and every signal state of every agent in every second. The folder
//! then holds the network, the vehicles as a route file, each agent's signal states as a static
//! SUMO program (one phase per run of equal states), and a `replay.sumocfg` with the episode's
//! seed and settings, so `sumo -c replay.sumocfg` or `sumo-gui -c replay.sumocfg` shows what the
//! controller did. [`verify`] loads the folder in SUMO and checks, second by second, that the
//! network queue, departures and arrivals equal the host's.
use anyhow::{bail, Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::env::{EpisodeRecording, SecondRecord, TrafficEnv};
use crate::plugin::Controller;
use crate::rollout::{run_episode, EpisodePlan};

/// File names inside a replay folder.
pub const NETWORK: &str = "network.net.xml";
pub const VEHICLES: &str = "vehicles.rou.xml";
pub const SIGNALS: &str = "signals.add.xml";
/// The signal programs the scenario's configuration adds (run by the lights that are no agents).
pub const PROGRAMS: &str = "programs.add.xml";
pub const CONFIG: &str = "replay.sumocfg";
pub const EPISODE_CSV: &str = "episode.csv";
pub const QUEUE_LANES: &str = "queue-lanes.txt";
pub const METADATA: &str = "replay.json";
/// The programID of the recorded signal programs.
pub const PROGRAM_ID: &str = "drmarl-replay";

/// What the replay is of, for its metadata and README.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ReplayInfo {
    pub controller: String,
    pub checkpoint: Option<PathBuf>,
    pub network: String,
    /// 1-based, as in the reports.
    pub group: usize,
    pub group_name: String,
    /// 0-based rollout of the evaluation.
    pub rollout: u32,
    pub seed: u64,
    pub sumo_seed: u32,
    pub horizon_s: u32,
    pub vehicles: usize,
    /// Mean over seconds of the network queue: the report's group queue when it has one rollout.
    pub mean_queue: f64,
    pub mean_speed: f64,
}

/// A recorded episode.
pub struct Recorded {
    pub recording: EpisodeRecording,
    pub seconds: Vec<SecondRecord>,
}

/// Runs `plan` with `controller`, recording what a replay needs.
pub fn record(env: &mut TrafficEnv, controller: &mut Controller, plan: &EpisodePlan) -> Result<Recorded> {
    env.record_episodes(true);
    let outcome = run_episode(env, controller, plan, || {});
    let recording = env.recording().cloned();
    env.record_episodes(false);
    let outcome = outcome.context("running the episode to replay")?;
    let recording = recording.context("the environment recorded nothing")?;
    Ok(Recorded { recording, seconds: outcome.seconds })
}

/// Writes the replay folder `out` (created; files replaced atomically).
pub fn write(env: &TrafficEnv, rec: &Recorded, info: &ReplayInfo, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let put = |name: &str, text: &str| {
        let p = out.join(name);
        networks::write_atomic(&p, text.as_bytes()).with_context(|| format!("writing {}", p.display()))
    };
    let net = &env.scenario().net_file;
    // Uncompressed, whatever the original was, so the folder's names say what the files are.
    let net_text = networks::net_file::read_text(net)?;
    networks::write_atomic(&out.join(NETWORK), net_text.as_bytes()).with_context(|| format!("writing {NETWORK}"))?;
    put(VEHICLES, &routes_xml(env, &rec.recording)?)?;
    if let Some(p) = &env.scenario().signal_programs {
        let text = std::fs::read_to_string(&p.file).with_context(|| format!("reading {}", p.file.display()))?;
        put(PROGRAMS, &text)?;
    }
    put(SIGNALS, &signals_xml(env, &rec.recording)?)?;
    put(CONFIG, &config_xml(env, info))?;
    put(EPISODE_CSV, &episode_csv(&rec.seconds))?;
    put(QUEUE_LANES, &(env.queue_lanes().join("\n") + "\n"))?;
    put(METADATA, &(serde_json::to_string_pretty(info)? + "\n"))?;
    put("README.md", &readme(info, env.scenario().signal_programs.is_some()))?;
    Ok(())
}

/// XML attribute text: the five predefined entities escaped.
pub(crate) fn xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;").replace('\'', "&apos;")
}

/// The inserted vehicles, each departing at the step SUMO inserted it at: the host adds them
/// through TraCI, which puts a departure of 19.92 s at the 20 s step and tries the vehicles of a
/// step in the order they were added; a route file keeps 19.92 and orders by it, which inserts
/// vehicles of one step in another order. So departures are whole seconds, ties in the host's
/// order. Lane, position and speed at departure are TraCI's defaults (a route file's default
/// departure speed differs).
fn routes_xml(env: &TrafficEnv, rec: &EpisodeRecording) -> Result<String> {
    let vt = &env.scenario().vehicle_type;
    let mut order: Vec<usize> = (0..rec.vehicles.len()).collect();
    // The key formats the departure as text: once per vehicle, not per comparison.
    order.sort_by_cached_key(|&i| (departure_step(rec.vehicles[i].depart), i));
    let mut s = String::from("<routes>\n");
    let _ = write!(
        s,
        "  <vType id=\"{}\" length=\"{}\" accel=\"{}\" decel=\"{}\"",
        xml(&vt.id),
        vt.length,
        vt.accel,
        vt.decel
    );
    if let Some(d) = vt.speed_dev {
        let _ = write!(s, " speedDev=\"{d}\"");
    }
    s.push_str("/>\n");
    let routes = env.routes();
    let mut defined = vec![false; routes.len()];
    for &i in &order {
        let v = &rec.vehicles[i];
        let Some(edges) = routes.get(v.pair).and_then(|r| r.as_ref()) else {
            bail!("vehicle {} has demand pair {} without a route", v.id, v.pair);
        };
        if !defined[v.pair] {
            let _ = writeln!(s, "  <route id=\"r{}\" edges=\"{}\"/>", v.pair, xml(&edges.join(" ")));
            defined[v.pair] = true;
        }
        let _ = writeln!(
            s,
            "  <vehicle id=\"{}\" type=\"{}\" route=\"r{}\" depart=\"{}\" departLane=\"first\" departPos=\"base\" departSpeed=\"0\" speedFactor=\"{}\"/>",
            xml(&v.id),
            xml(&vt.id),
            v.pair,
            departure_step(v.depart),
            v.speed_factor
        );
    }
    s.push_str("</routes>\n");
    Ok(s)
}

/// The 1 s step at which SUMO inserts a vehicle the host added with departure `depart`: the
/// host hands SUMO the time with two decimals, and SUMO takes the first step at or after it.
fn departure_step(depart: f64) -> i64 {
    // The same text the host passes (libsumo::Simulation::add_vehicle), so ties round alike.
    let given: f64 = format!("{depart:.2}").parse().unwrap_or(depart);
    let centi = (given * 100.0).round() as i64;
    (centi + 99).div_euclid(100)
}

/// Runs of equal consecutive states of agent `a`: (state, seconds).
fn phase_runs(signals: &[Vec<String>], a: usize) -> Option<Vec<(&str, u32)>> {
    let mut runs: Vec<(&str, u32)> = Vec::new();
    for second in signals {
        let state = second.get(a)?.as_str();
        match runs.last_mut() {
            Some((last, n)) if *last == state => *n += 1,
            _ => runs.push((state, 1)),
        }
    }
    Some(runs)
}

/// Per agent, a static program whose phases are the runs of equal recorded states.
fn signals_xml(env: &TrafficEnv, rec: &EpisodeRecording) -> Result<String> {
    let mut s = String::from("<additional>\n");
    for (a, agent) in env.spec().agents.iter().enumerate() {
        let _ = writeln!(
            s,
            "  <tlLogic id=\"{}\" type=\"static\" programID=\"{PROGRAM_ID}\" offset=\"0\">",
            xml(&agent.id)
        );
        let runs =
            phase_runs(&rec.signals, a).with_context(|| format!("a second without a state for agent {}", agent.id))?;
        if runs.is_empty() {
            bail!("the episode recorded no signal states");
        }
        for (state, n) in runs {
            let _ = writeln!(s, "    <phase duration=\"{n}\" state=\"{}\"/>", xml(state));
        }
        s.push_str("  </tlLogic>\n");
    }
    s.push_str("</additional>\n");
    Ok(s)
}

fn config_xml(env: &TrafficEnv, info: &ReplayInfo) -> String {
    let sc = env.scenario();
    format!(
        "<configuration>\n\
         \x20 <!-- {controller} on {network}, demand group {group} ({name}), evaluation rollout {rollout}, master seed {seed} -->\n\
         \x20 <input>\n\
         \x20   <net-file value=\"{NETWORK}\"/>\n\
         \x20   <route-files value=\"{VEHICLES}\"/>\n\
         \x20   <additional-files value=\"{additional}\"/>\n\
         \x20 </input>\n\
         \x20 <time>\n\
         \x20   <begin value=\"0\"/>\n\
         \x20   <end value=\"{end}\"/>\n\
         \x20 </time>\n\
         \x20 <processing>\n\
         \x20   <time-to-teleport value=\"{ttt}\"/>\n\
         \x20   <waiting-time-memory value=\"{wm}\"/>\n\
         \x20 </processing>\n\
         \x20 <random_number>\n\
         \x20   <seed value=\"{sumo_seed}\"/>\n\
         \x20 </random_number>\n\
         \x20 <report>\n\
         \x20   <no-step-log value=\"true\"/>\n\
         \x20 </report>\n\
         </configuration>\n",
        // The agents' recorded programs load last, so they are the ones the agents run.
        additional = if sc.signal_programs.is_some() { format!("{PROGRAMS},{SIGNALS}") } else { SIGNALS.into() },
        controller = xml(&info.controller).replace("--", "- -"),
        network = xml(&info.network).replace("--", "- -"),
        group = info.group,
        name = xml(&info.group_name).replace("--", "- -"),
        rollout = info.rollout,
        seed = info.seed,
        end = info.horizon_s,
        ttt = sc.time_to_teleport,
        wm = sc.observation.wait_memory_s,
        sumo_seed = info.sumo_seed,
    )
}

fn episode_csv(seconds: &[SecondRecord]) -> String {
    let mut s = String::from("t,queue,mean_speed,vehicles,halted,waiting_to_enter,departed,arrived,teleports\n");
    for r in seconds {
        let _ = writeln!(
            s,
            "{},{},{:.4},{},{},{},{},{},{}",
            r.t, r.queue, r.speed, r.vehicles, r.halted, r.waiting_to_enter, r.departed, r.arrived, r.teleports
        );
    }
    s
}

fn readme(i: &ReplayInfo, programs: bool) -> String {
    let programs = if programs {
        format!("| `{PROGRAMS}` | the signal programs the configuration's additional files add (the lights that are no agents run them) |\n")
    } else {
        String::new()
    };
    format!(
        "# Replay: {controller} on {network}, group {group} ({name})\n\n\
         Evaluation rollout {rollout} of master seed {seed}: {vehicles} vehicles over {h} s, mean \
         network queue {q:.3} vehicles, mean speed {v:.3} m/s.\n\n\
         Plain SUMO files; drmarl is not needed to watch it:\n\n\
         ```sh\n\
         sumo-gui -c {CONFIG}        # watch it (press play)\n\
         sumo -c {CONFIG} --summary-output summary.xml   # rerun it headless\n\
         ```\n\n\
         | file | what |\n|---|---|\n\
         | `{NETWORK}` | the network, as the host loaded it |\n\
         | `{VEHICLES}` | every vehicle the host inserted: id, departure, speed factor, route |\n\
         | `{SIGNALS}` | each agent's signal state in every second, as a static program `{PROGRAM_ID}` |\n\
         {programs}\
         | `{CONFIG}` | the episode's SUMO seed, horizon and settings |\n\
         | `{EPISODE_CSV}` | the host's per-second metrics (queue = halting vehicles on the lanes of `{QUEUE_LANES}`) |\n\
         | `{METADATA}` | what this is a replay of |\n\n\
         `host replay` checked that SUMO running these files gives the same queue, departures and \
         arrivals in every second as the episode did.\n",
        controller = i.controller,
        network = i.network,
        group = i.group,
        name = i.group_name,
        rollout = i.rollout,
        seed = i.seed,
        vehicles = i.vehicles,
        h = i.horizon_s,
        q = i.mean_queue,
        v = i.mean_speed,
    )
}

/// How the files compared with the episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    pub seconds: usize,
}

/// Loads the folder's `replay.sumocfg` in SUMO (in this process, so no other simulation may be
/// running) and compares every second's queue, departures and arrivals with `seconds`.
pub fn verify(dir: &Path, queue_lanes: &[&str], seconds: &[SecondRecord]) -> Result<Verification> {
    let cfg = dir.join(CONFIG);
    let args = [
        "-c".to_string(),
        cfg.display().to_string(),
        "--no-warnings".into(),
        "true".into(),
        "--duration-log.disable".into(),
        "true".into(),
    ];
    let mut sim = libsumo::Simulation::load(&args).with_context(|| format!("loading {} in SUMO", cfg.display()))?;
    let lanes = sim.register_lanes(queue_lanes).context("registering the queue lanes")?;
    let mut halting = vec![0i32; queue_lanes.len()];
    let (mut departed, mut arrived) = (0u32, 0u32);
    let mut diverged = None;
    for r in seconds {
        sim.step().context("stepping the replay")?;
        sim.read_halting(&lanes, &mut halting).context("reading the replay's queues")?;
        let c = sim.step_counts().context("reading the replay's counters")?;
        departed += c.departed;
        arrived += c.arrived;
        let queue = halting.iter().sum::<i32>().max(0) as u32;
        if (queue, departed, arrived) != (r.queue, r.departed, r.arrived) {
            diverged = Some(format!(
                "at t = {} s the replay has queue {queue}, {departed} departed, {arrived} arrived; the episode had {}, {}, {}",
                r.t, r.queue, r.departed, r.arrived
            ));
            break;
        }
    }
    sim.close().context("closing the replay")?;
    if let Some(d) = diverged {
        bail!("the replay files do not reproduce the episode: {d}");
    }
    Ok(Verification { seconds: seconds.len() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn departures_go_to_the_first_step_at_or_after_them() {
        // Worked by hand: SUMO steps at whole seconds and inserts at the first step >= depart.
        assert_eq!(departure_step(0.0), 0);
        assert_eq!(departure_step(0.84), 1);
        assert_eq!(departure_step(19.92), 20);
        assert_eq!(departure_step(20.0), 20);
        assert_eq!(departure_step(20.001), 20, "the host passes two decimals: 20.00");
        assert_eq!(departure_step(20.006), 21, "20.01 after rounding");
    }

    #[test]
    fn signal_states_become_phases_of_equal_runs() {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let signals =
            vec![s(&["GGrr", "G"]), s(&["GGrr", "G"]), s(&["yyrr", "G"]), s(&["rrGG", "G"]), s(&["rrGG", "G"])];
        assert_eq!(phase_runs(&signals, 0).unwrap(), vec![("GGrr", 2), ("yyrr", 1), ("rrGG", 2)]);
        assert_eq!(phase_runs(&signals, 1).unwrap(), vec![("G", 5)]);
        assert_eq!(phase_runs(&signals, 2), None, "no third agent");
        assert!(phase_runs(&[], 0).unwrap().is_empty());
    }

    #[test]
    fn attribute_text_is_escaped() {
        assert_eq!(xml(r#"a<b>&"c'"#), "a&lt;b&gt;&amp;&quot;c&apos;");
    }
}
