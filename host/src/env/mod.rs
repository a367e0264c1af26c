//! The traffic environment: a scenario's SUMO network driven in-process through libsumo.
//!
//! One decision step lasts `DECISION_S` (5 s) of simulated time in 1 s SUMO steps. An agent
//! whose action changed first shows the clearance state of [`clearance`] for `CLEARANCE_S`
//! (2 s), then its new phase; an unchanged agent keeps its green. After the step every agent
//! observes, per incoming lane in link order, the features named in [`LANE_FEATURES`] and gets
//! the local reward r_i = −Σ_l (min(queue_l, cap) + a · wait_l) (raw counts and seconds).
//! Every simulated second the environment records the evaluation metrics ([`SecondRecord`]).
use libsumo::{LaneSet, Simulation, SumoError, VehicleType, WaitKind, ZoneReading};
use networks::{Scenario, WaitMetric};
use plugin_api::abi_stable::std_types::RVec;
use plugin_api::{features, EnvSpec, Observation};

use crate::demand::{sample_window, DemandTable, MixError, PlannedVehicle, WindowDemand};

mod build;
pub mod fingerprint;
pub use build::EAGER_ROUTING_MAX_PAIRS;
pub mod clearance;

/// Seconds between decisions.
pub const DECISION_S: u32 = 5;
/// Seconds of clearance after a phase change, inside the decision interval.
pub const CLEARANCE_S: u32 = 2;
/// Seconds per demand window.
pub const WINDOW_S: f64 = 600.0;

/// Errors of the environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("SUMO failed while {doing}: {cause}")]
    Sumo { doing: String, cause: SumoError },
    #[error("network {network}: {message}")]
    Network { network: String, message: String },
    #[error("got {got} actions for {expected} agents")]
    ActionCount { expected: usize, got: usize },
    #[error("action {action} for agent {agent} is out of range: it has {n} actions")]
    ActionRange { agent: String, action: u32, n: usize },
    #[error(transparent)]
    Mix(#[from] MixError),
    #[error("no simulation is running (reset the environment first)")]
    NotRunning,
    #[error("window demand: {0}")]
    Demand(String),
}

trait Doing<T> {
    fn doing(self, what: impl FnOnce() -> String) -> Result<T, EnvError>;
}

impl<T> Doing<T> for Result<T, SumoError> {
    fn doing(self, what: impl FnOnce() -> String) -> Result<T, EnvError> {
        self.map_err(|cause| EnvError::Sumo { doing: what(), cause })
    }
}

/// Per-second evaluation metrics.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SecondRecord {
    /// Simulation time at the end of the second.
    pub t: u32,
    /// Halting vehicles on all controlled incoming lanes (the paper's queue).
    pub queue: u32,
    /// Mean speed of the vehicles in the network, m/s (0 when empty).
    pub speed: f32,
    /// Vehicles in the network.
    pub vehicles: u32,
    /// Vehicles in the network that are halted (speed < 0.1 m/s).
    pub halted: u32,
    /// Vehicles due to depart that SUMO could not insert yet.
    pub waiting_to_enter: u32,
    /// Arrivals, departures and teleports since the episode began.
    pub arrived: u32,
    pub departed: u32,
    pub teleports: u32,
}

/// The CB-WCE's view of one demand window (paper §IV-B), accumulated since the last
/// [`TrafficEnv::take_window`].
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct WindowSummary {
    /// Per agent: mean over the window's decisions of the average speed on its incoming lanes
    /// (lanes weighted equally, an empty lane at its speed limit), m/s.
    pub speed: Vec<f32>,
    /// Per agent: mean over the window's decisions of the average density of its incoming lanes,
    /// vehicles per km per lane.
    pub density: Vec<f32>,
    /// Vehicle-seconds spent halted in the network or waiting to enter it.
    pub waiting_vehicle_s: f64,
    /// Vehicle-seconds spent halted in the network only: `waiting_vehicle_s` without SUMO's
    /// insertion queue.
    #[serde(default)]
    pub halted_vehicle_s: f64,
    /// Sum over decisions and agents of minus the local reward (the authors' WCE signal before
    /// scaling, algorithms.md §3.6).
    pub local_cost: f64,
    /// Observations (decisions, and the reset) and simulated seconds accumulated.
    pub decisions: u32,
    pub seconds: u32,
}

#[derive(Debug, Clone, Default)]
struct WindowAccumulator {
    speed: Vec<f64>,
    density: Vec<f64>,
    waiting: f64,
    halted: f64,
    cost: f64,
    samples: u32,
    seconds: u32,
}

impl WindowAccumulator {
    fn new(agents: usize) -> Self {
        WindowAccumulator { speed: vec![0.0; agents], density: vec![0.0; agents], ..Default::default() }
    }
}

/// What one decision step returns.
#[derive(Debug, Clone)]
pub struct StepOutcome {
    pub rewards: Vec<f32>,
    pub observation: Observation,
}

/// Totals of an episode, from SUMO's trip statistics and the host's counters.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeStats {
    pub inserted: u64,
    pub unroutable_vehicles: u64,
    pub departed: u64,
    pub arrived: u64,
    pub teleports: u64,
    pub waiting_to_enter_at_end: u64,
    /// Means over arrived vehicles (s).
    pub mean_travel_time: f64,
    pub mean_delay: f64,
    pub mean_depart_delay: f64,
    /// Per agent (in agent order): the mean over seconds of the halting vehicles on its incoming
    /// lanes (whole lanes), in evaluation (where trip statistics are read).
    pub agent_queue: Vec<f64>,
    /// CO₂ the vehicles in the network emitted over the episode, kg, when measured
    /// ([`TrafficEnv::set_co2`]).
    pub co2_kg: Option<f64>,
}

#[derive(Debug, Clone)]
struct AgentRuntime {
    id: String,
    phases: Vec<String>,
    /// Ranges into the flat incoming / outgoing lane lists.
    lanes: std::ops::Range<usize>,
    outs: std::ops::Range<usize>,
}

struct Running {
    sim: Simulation,
    in_set: LaneSet,
    out_set: LaneSet,
    routes_added: Vec<bool>,
    zone_read: ZoneReading,
    in_halting: Vec<i32>,
    out_halting: Vec<i32>,
    lane_vehicles: Vec<f32>,
    lane_speed: Vec<f32>,
    /// Every lane of the network, internal ones included: the per-second mean speed is read
    /// from their means and counts.
    all_set: LaneSet,
    prev: Vec<u32>,
    vehicle_counter: u64,
    window: WindowAccumulator,
}

/// What [`TrafficEnv::audit_speeds`] found: the per-second mean speed and halted count from the
/// lanes against the same from every vehicle, over the seconds audited.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SpeedAudit {
    pub seconds: u64,
    /// Seconds whose vehicle or halted counts differ.
    pub count_mismatches: u64,
    /// Largest difference of the mean speeds, m/s.
    pub max_mean_diff: f64,
    /// Seconds with vehicles on internal (junction) lanes, and with vehicles teleporting.
    pub seconds_with_junction_vehicles: u64,
    pub seconds_with_teleports: u64,
    /// Vehicles teleporting now (started minus ended teleports).
    pub teleporting: i64,
}

/// A scenario turned into an environment. Create once; `reset` starts each episode.
pub struct TrafficEnv {
    scenario: Scenario,
    spec: EnvSpec,
    agents: Vec<AgentRuntime>,
    in_lanes: Vec<String>,
    out_lanes: Vec<String>,
    zones: Vec<f64>,
    /// Whole length of each flat incoming lane, km.
    lane_km: Vec<f64>,
    /// Whether each flat incoming lane is its first occurrence (a lane shared by two agents
    /// counts once in the network queue).
    first_occurrence: Vec<bool>,
    demand: DemandTable,
    /// Route edges per demand pair from the empty network; `None` = unroutable, or not routed
    /// yet where `routed` is false.
    routes: Vec<Option<Vec<String>>>,
    /// Whether each pair's route is known: all, or (a large demand table) those vehicles used.
    routed: Vec<bool>,
    wait_feature: bool,
    running: Option<Running>,
    seconds: Vec<SecondRecord>,
    stats: EpisodeStats,
    /// Agent whose signal state is recorded every second (debugging, tests).
    trace_agent: Option<usize>,
    trace: Vec<String>,
    /// Every vehicle inserted and every signal state of the episode, when replays are recorded.
    recording: Option<EpisodeRecording>,
    /// Every lane of the network (internal ones included), and which are internal.
    all_lanes: Vec<String>,
    /// Checks the per-second mean speed against the per-vehicle one (tests).
    audit: Option<SpeedAudit>,
    /// Whether SUMO's tripinfo device records every trip (travel time and delay at `finish`).
    trip_statistics: bool,
    /// Whether every second's CO₂ is read (15–25 % more episode time; `--co2`).
    co2: bool,
    /// Who sets the lights: the controller's actions, or SUMO's own programs.
    signals: SignalControl,
}

/// Who sets the agents' lights in an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum SignalControl {
    /// Every decision's actions, with the host's clearance between phases (the paper's protocol).
    #[default]
    Actions,
    /// The program SUMO loaded for each light (the network file's, or the one a configuration's
    /// additional files load last) runs untouched, yellows and actuation included; actions are
    /// checked but not applied. The baseline "the network's own signal plans"
    /// (`plugin_api::needs::NETWORK_PROGRAMS`).
    Programs,
}

/// What an episode did, for a replay outside drmarl: the vehicles the host inserted and the
/// signal state every agent ran in every second.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeRecording {
    pub vehicles: Vec<InsertedVehicle>,
    /// Per simulated second t (the step from t to t + 1), one state per agent, in agent order.
    pub signals: Vec<Vec<String>>,
}

/// A vehicle as the host added it to SUMO.
#[derive(Debug, Clone, PartialEq)]
pub struct InsertedVehicle {
    pub id: String,
    pub depart: f64,
    pub speed_factor: f64,
    /// Index of its demand pair, whose route is [`TrafficEnv::routes`]`[pair]`.
    pub pair: usize,
}

/// Names of the per-lane features, in storage order, for a scenario.
pub fn lane_features(scenario: &Scenario) -> Vec<&'static str> {
    let mut f = vec![features::WAVE];
    if scenario.observation.wait {
        f.push(features::WAIT);
    }
    f.extend([features::VEHICLES, features::QUEUE, features::LANE_QUEUE]);
    f
}

/// SUMO arguments every run of `net` uses: the network, and no step log, warnings or duration
/// report on the console.
pub fn quiet_args(net: &std::path::Path) -> Vec<String> {
    vec![
        "-n".into(),
        net.display().to_string(),
        "--no-step-log".into(),
        "true".into(),
        "--no-warnings".into(),
        "true".into(),
        "--duration-log.disable".into(),
        "true".into(),
    ]
}

/// SUMO arguments every run of `scenario` uses: [`quiet_args`] of its network, and as additional
/// files the signal programs its configuration adds, then `extra`.
pub fn scenario_args(scenario: &Scenario, extra: &[&std::path::Path]) -> Vec<String> {
    let mut args = quiet_args(&scenario.net_file);
    let programs = scenario.signal_programs.iter().map(|p| p.file.as_path());
    let files: Vec<String> = programs.chain(extra.iter().copied()).map(|p| p.display().to_string()).collect();
    if !files.is_empty() {
        args.extend(["-a".into(), files.join(",")]);
    }
    args
}

impl TrafficEnv {
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Each agent's SUMO id and whole state strings, one per action: the plugins' strings
    /// (`spec().agents`) leave out the links no vehicle uses; these are what SUMO is given.
    pub fn signal_programs(&self) -> impl Iterator<Item = (&str, &[String])> {
        self.agents.iter().map(|a| (a.id.as_str(), a.phases.as_slice()))
    }

    pub fn demand(&self) -> &DemandTable {
        &self.demand
    }

    /// Demand pairs SUMO found no route for, as (origin, destination); of a large demand table
    /// ([`EAGER_ROUTING_MAX_PAIRS`]), those found so far.
    pub fn unroutable_pairs(&self) -> Vec<(String, String)> {
        let pairs = self.demand.pairs.iter().zip(&self.routes).zip(&self.routed);
        pairs
            .filter(|((_, r), known)| **known && r.is_none())
            .map(|(((o, d), _), _)| (o.to_string(), d.to_string()))
            .collect()
    }

    /// Whether every pair was routed up front (false for a large demand table, routed as it
    /// is used).
    pub fn routed_up_front(&self) -> bool {
        self.routed.iter().all(|r| *r)
    }

    /// Routes every pair not routed yet (a large demand table), on the empty network; with no
    /// episode running (one SUMO per process).
    pub fn route_every_pair(&mut self) -> Result<(), EnvError> {
        if self.routed_up_front() {
            return Ok(());
        }
        let mut sim = Simulation::load(&scenario_args(&self.scenario, &[]))
            .doing(|| format!("loading {}", self.scenario.net_file.display()))?;
        let vt = &self.scenario.vehicle_type;
        sim.define_vehicle_type(&vehicle_type(vt)).doing(|| "defining the vehicle type".into())?;
        for p in 0..self.routes.len() {
            if !self.routed[p] {
                let (o, d) = &self.demand.pairs[p];
                let edges = sim.find_route(o, d, &vt.id).doing(|| format!("routing {o} -> {d}"))?;
                self.routes[p] = (!edges.is_empty()).then_some(edges);
                self.routed[p] = true;
            }
        }
        sim.close().doing(|| "closing the routing run".into())
    }

    /// Records the signal state of agent `agent` after every simulated second (see
    /// [`TrafficEnv::signal_trace`]); `None` stops recording.
    pub fn trace_signal(&mut self, agent: Option<usize>) {
        self.trace_agent = agent;
        self.trace.clear();
    }

    /// Who sets the lights from the next [`TrafficEnv::reset`] on.
    pub fn set_signal_control(&mut self, signals: SignalControl) {
        self.signals = signals;
    }

    pub fn signal_control(&self) -> SignalControl {
        self.signals
    }

    /// Measures the CO₂ of every episode from the next second on (off by default: SUMO's
    /// emission model adds 15–25 % to an episode, docs/benchmarks.md).
    pub fn set_co2(&mut self, on: bool) {
        self.co2 = on;
    }

    /// Whether episodes from the next `reset` record trip statistics (mean travel time and
    /// delay in [`EpisodeStats`]; NaN without). On by default; training, which reports neither,
    /// turns it off.
    pub fn set_trip_statistics(&mut self, on: bool) {
        self.trip_statistics = on;
    }

    /// Starts (or stops) checking, every second, the mean speed and halted count read from the
    /// lanes against the same read from every vehicle (slow: for tests).
    pub fn audit_speeds(&mut self, on: bool) {
        self.audit = on.then(SpeedAudit::default);
    }

    /// What the audit found so far.
    pub fn speed_audit(&self) -> Option<&SpeedAudit> {
        self.audit.as_ref()
    }

    /// Records, from the next `reset`, every inserted vehicle and every agent's signal state in
    /// every second (for `host replay`; one read per agent and second); `false` stops.
    pub fn record_episodes(&mut self, on: bool) {
        self.recording = on.then(EpisodeRecording::default);
    }

    /// What the current (or last) episode recorded, when recording.
    pub fn recording(&self) -> Option<&EpisodeRecording> {
        self.recording.as_ref()
    }

    /// The incoming lanes whose halting vehicles make the network queue, each once.
    pub fn queue_lanes(&self) -> Vec<&str> {
        self.in_lanes.iter().zip(&self.first_occurrence).filter(|(_, f)| **f).map(|(l, _)| l.as_str()).collect()
    }

    /// The recorded signal states, one per simulated second of the current episode.
    pub fn signal_trace(&self) -> &[String] {
        &self.trace
    }

    /// The running simulation, read-only (tests compare the environment with raw SUMO reads).
    pub fn simulation(&self) -> Option<&Simulation> {
        self.running.as_ref().map(|r| &r.sim)
    }

    /// Incoming lanes of agent `a`, in observation order.
    pub fn agent_lanes(&self, a: usize) -> &[String] {
        &self.in_lanes[self.agents[a].lanes.clone()]
    }

    /// Detection-zone length (m) of each incoming lane of agent `a`.
    pub fn agent_zones(&self, a: usize) -> &[f64] {
        &self.zones[self.agents[a].lanes.clone()]
    }

    /// Route edges per demand pair (`None` = unroutable, or, of a large demand table, not used
    /// yet: [`TrafficEnv::route_every_pair`]), computed on the empty network.
    pub fn routes(&self) -> &[Option<Vec<String>>] {
        &self.routes
    }

    /// The per-second records of the current episode.
    pub fn seconds(&self) -> &[SecondRecord] {
        &self.seconds
    }

    pub fn time(&self) -> Result<f64, EnvError> {
        let run = self.running.as_ref().ok_or(EnvError::NotRunning)?;
        run.sim.time().doing(|| "reading the time".into())
    }

    /// Starts an episode on an empty network with SUMO seeded by `sumo_seed`; returns the first
    /// observation. Any running episode is closed first.
    pub fn reset(&mut self, sumo_seed: u32) -> Result<Observation, EnvError> {
        if let Some(run) = self.running.take() {
            run.sim.close().doing(|| "closing the previous episode".into())?;
        }
        let mut args = scenario_args(&self.scenario, &[]);
        args.extend([
            "--seed".into(),
            sumo_seed.to_string(),
            "--time-to-teleport".into(),
            self.scenario.time_to_teleport.to_string(),
            "--waiting-time-memory".into(),
            self.scenario.observation.wait_memory_s.to_string(),
        ]);
        if self.trip_statistics {
            args.extend(["--device.tripinfo.probability".into(), "1".into()]);
        }
        let mut sim = Simulation::load(&args).doing(|| format!("loading {}", self.scenario.net_file.display()))?;
        sim.define_vehicle_type(&vehicle_type(&self.scenario.vehicle_type))
            .doing(|| "defining the vehicle type".into())?;
        let in_set = sim.register_lanes(&self.in_lanes).doing(|| "registering incoming lanes".into())?;
        let out_set = sim.register_lanes(&self.out_lanes).doing(|| "registering outgoing lanes".into())?;
        let all_set = sim.register_lanes(&self.all_lanes).doing(|| "registering the network's lanes".into())?;
        if self.signals == SignalControl::Actions {
            for a in &self.agents {
                sim.set_tls_state(&a.id, &a.phases[0]).doing(|| format!("setting the phase of {}", a.id))?;
            }
        }
        self.running = Some(Running {
            sim,
            in_set,
            out_set,
            routes_added: vec![false; self.routes.len()],
            zone_read: ZoneReading::with_len(self.in_lanes.len()),
            in_halting: vec![0; self.in_lanes.len()],
            out_halting: vec![0; self.out_lanes.len()],
            lane_vehicles: vec![0.0; self.in_lanes.len()],
            lane_speed: vec![0.0; self.in_lanes.len()],
            all_set,
            prev: vec![0; self.agents.len()],
            vehicle_counter: 0,
            window: WindowAccumulator::new(self.agents.len()),
        });
        self.seconds.clear();
        self.trace.clear();
        if let Some(r) = self.recording.as_mut() {
            *r = EpisodeRecording::default();
        }
        self.stats = EpisodeStats::default();
        if let Some(a) = self.audit.as_mut() {
            a.teleporting = 0;
        }
        let (obs, _) = self.observe()?;
        Ok(obs)
    }

    /// Adds planned vehicles (pair indices into [`TrafficEnv::demand`]); vehicles of unroutable
    /// pairs are skipped and counted.
    pub fn insert(&mut self, vehicles: &[PlannedVehicle]) -> Result<(), EnvError> {
        let run = self.running.as_mut().ok_or(EnvError::NotRunning)?;
        let vtype = &self.scenario.vehicle_type.id;
        for v in vehicles {
            if !self.routed.get(v.pair).copied().unwrap_or(true) {
                // Static travel times (no rerouting device, no loaded weights): the route of the
                // empty network, whatever the traffic now.
                let (o, d) = &self.demand.pairs[v.pair];
                let edges = run.sim.find_route(o, d, vtype).doing(|| format!("routing {o} -> {d}"))?;
                self.routes[v.pair] = (!edges.is_empty()).then_some(edges);
                self.routed[v.pair] = true;
            }
            let Some(edges) = self.routes.get(v.pair).and_then(|r| r.as_ref()) else {
                self.stats.unroutable_vehicles += 1;
                continue;
            };
            let route = format!("r{}", v.pair);
            if !run.routes_added[v.pair] {
                run.sim.add_route(&route, edges).doing(|| format!("adding route {route}"))?;
                run.routes_added[v.pair] = true;
            }
            let id = format!("v{}", run.vehicle_counter);
            run.vehicle_counter += 1;
            run.sim
                .add_vehicle(&id, &route, vtype, v.depart, Some(v.speed_factor))
                .doing(|| format!("adding vehicle {id}"))?;
            if let Some(r) = self.recording.as_mut() {
                r.vehicles.push(InsertedVehicle { id, depart: v.depart, speed_factor: v.speed_factor, pair: v.pair });
            }
            self.stats.inserted += 1;
        }
        Ok(())
    }

    /// Samples the vehicles of a 600 s window starting now (seeded by `seed`) and inserts them;
    /// a group with a time profile gives the rates of the window that starts now.
    pub fn insert_window(&mut self, demand: &WindowDemand, seed: u64) -> Result<(), EnvError> {
        let t0 = self.time()?;
        let window = (t0 / WINDOW_S).round().max(0.0) as usize;
        let rates = match demand {
            WindowDemand::Group(k) => self.demand.rates_at(*k, window).ok_or(EnvError::Demand(format!(
                "group {} does not exist (there are {})",
                k + 1,
                self.demand.rates.len()
            )))?,
            WindowDemand::Rates(r) if r.len() == self.demand.pairs.len() => r,
            WindowDemand::Rates(r) => {
                return Err(EnvError::Demand(format!("{} rates for {} demand pairs", r.len(), self.demand.pairs.len())))
            }
        };
        let vehicles = sample_window(rates, t0, WINDOW_S, seed);
        self.insert(&vehicles)
    }

    /// Runs one decision step with one action per agent (checked, and under
    /// [`SignalControl::Programs`] not applied).
    pub fn step(&mut self, actions: &[u32]) -> Result<StepOutcome, EnvError> {
        if actions.len() != self.agents.len() {
            return Err(EnvError::ActionCount { expected: self.agents.len(), got: actions.len() });
        }
        for (a, &act) in self.agents.iter().zip(actions) {
            if act as usize >= a.phases.len() {
                return Err(EnvError::ActionRange { agent: a.id.clone(), action: act, n: a.phases.len() });
            }
        }
        let run = self.running.as_mut().ok_or(EnvError::NotRunning)?;
        let mut clearing = Vec::new();
        // Under the lights' own programs no state is set: a state set once would switch the
        // light to SUMO's "online" program for the rest of the episode.
        let apply = self.signals == SignalControl::Actions;
        for (i, a) in self.agents.iter().enumerate().filter(|_| apply) {
            let (old, new) = (run.prev[i] as usize, actions[i] as usize);
            if old == new {
                continue;
            }
            let state = match clearance::clearance_state(&a.phases[old], &a.phases[new]) {
                Some(s) => {
                    clearing.push(i);
                    s
                }
                None => a.phases[new].clone(),
            };
            run.sim.set_tls_state(&a.id, &state).doing(|| format!("setting the phase of {}", a.id))?;
            run.prev[i] = actions[i];
        }
        for sec in 0..DECISION_S {
            if sec == CLEARANCE_S {
                let run = self.running.as_mut().ok_or(EnvError::NotRunning)?;
                for &i in &clearing {
                    let a = &self.agents[i];
                    run.sim
                        .set_tls_state(&a.id, &a.phases[actions[i] as usize])
                        .doing(|| format!("setting the phase of {}", a.id))?;
                }
            }
            self.advance_second()?;
        }
        let (observation, rewards) = self.observe()?;
        Ok(StepOutcome { rewards, observation })
    }

    fn advance_second(&mut self) -> Result<(), EnvError> {
        let run = self.running.as_mut().ok_or(EnvError::NotRunning)?;
        run.sim.step().doing(|| "advancing the simulation".into())?;
        if let Some(r) = self.recording.as_mut() {
            // Read after the step: a program switches its light at the start of a step, so only
            // then does the light show the state its vehicles saw in this second (under the
            // host's actions the state set before the step holds all second, either way).
            let states = self
                .agents
                .iter()
                .map(|a| run.sim.tls_state(&a.id).doing(|| format!("reading the state of {}", a.id)))
                .collect::<Result<Vec<_>, _>>()?;
            r.signals.push(states);
        }
        run.sim.read_halting(&run.in_set, &mut run.in_halting).doing(|| "reading lane queues".into())?;
        let queue: i32 = run.in_halting.iter().zip(&self.first_occurrence).filter(|(_, f)| **f).map(|(h, _)| *h).sum();
        if self.trip_statistics {
            // Summed here, divided by the seconds in `finish`.
            self.stats.agent_queue.resize(self.agents.len(), 0.0);
            for (sum, a) in self.stats.agent_queue.iter_mut().zip(&self.agents) {
                *sum += run.in_halting[a.lanes.clone()].iter().map(|h| f64::from((*h).max(0))).sum::<f64>();
            }
        }
        let v = run.sim.lane_speeds(&run.all_set).doing(|| "reading lane speeds".into())?;
        let c = run.sim.step_counts().doing(|| "reading step counters".into())?;
        if self.co2 {
            let mg = run.sim.lane_co2_mg(&run.all_set).doing(|| "reading CO2 emissions".into())?;
            *self.stats.co2_kg.get_or_insert(0.0) += mg * 1e-6;
        }
        if let Some(a) = self.audit.as_mut() {
            let w = run.sim.vehicle_speeds().doing(|| "reading vehicle speeds".into())?;
            a.seconds += 1;
            if w.count != v.count || w.halted != v.halted {
                a.count_mismatches += 1;
            }
            a.max_mean_diff = a.max_mean_diff.max((w.mean - v.mean).abs());
            let on_junctions: u32 = self
                .all_lanes
                .iter()
                .filter(|l| l.starts_with(':'))
                .map(|l| run.sim.lane_vehicle_count(l).unwrap_or(0))
                .sum();
            if on_junctions > 0 {
                a.seconds_with_junction_vehicles += 1;
            }
            a.teleporting = (a.teleporting + i64::from(c.teleports_started)) - i64::from(c.teleports_ended);
            if a.teleporting > 0 || c.teleports_started > 0 {
                a.seconds_with_teleports += 1;
            }
        }
        run.window.waiting += (v.halted + c.pending as usize) as f64;
        run.window.halted += v.halted as f64;
        run.window.seconds += 1;
        let last = self.seconds.last().copied().unwrap_or_default();
        // Episodes start at 0 with 1 s steps, so the n-th record is at t = n.
        self.seconds.push(SecondRecord {
            t: self.seconds.len() as u32 + 1,
            queue: queue.max(0) as u32,
            speed: v.mean as f32,
            vehicles: v.count as u32,
            halted: v.halted as u32,
            waiting_to_enter: c.pending,
            arrived: last.arrived + c.arrived,
            departed: last.departed + c.departed,
            teleports: last.teleports + c.teleports_started,
        });
        if let Some(a) = self.trace_agent {
            let id = &self.agents[a].id;
            self.trace.push(run.sim.tls_state(id).doing(|| format!("reading the state of {id}"))?);
        }
        Ok(())
    }

    /// Reads the observation and the local rewards at the current time. The whole-lane halting
    /// counts of the incoming lanes come from the last second's metric read.
    fn observe(&mut self) -> Result<(Observation, Vec<f32>), EnvError> {
        let run = self.running.as_mut().ok_or(EnvError::NotRunning)?;
        let o = &self.scenario.observation;
        let kind = match o.wait_kind {
            WaitMetric::Cumulative => WaitKind::Accumulated,
            WaitMetric::Current => WaitKind::SinceLastMove,
        };
        run.sim
            .read_zone(&run.in_set, &self.zones, o.halt_speed, kind, &mut run.zone_read)
            .doing(|| "reading incoming lanes".into())?;
        if self.seconds.is_empty() {
            run.sim.read_halting(&run.in_set, &mut run.in_halting).doing(|| "reading lane queues".into())?;
        }
        run.sim.read_halting(&run.out_set, &mut run.out_halting).doing(|| "reading outgoing lanes".into())?;
        let time_s = run.sim.time().doing(|| "reading the time".into())?;
        let nf = if self.wait_feature { 5 } else { 4 };
        let z = &run.zone_read;
        let mut lanes = Vec::with_capacity(self.in_lanes.len() * nf);
        for l in 0..self.in_lanes.len() {
            lanes.push(((f64::from(z.count[l]) / o.wave_norm).clamp(0.0, o.wave_clip)) as f32);
            if self.wait_feature {
                lanes.push(((f64::from(z.lead_wait[l]) / o.wait_norm).clamp(0.0, o.wait_clip)) as f32);
            }
            lanes.push(z.count[l]);
            lanes.push(z.halting[l]);
            lanes.push(run.in_halting[l] as f32);
        }
        let r = &self.scenario.reward;
        let rewards: Vec<f32> = self
            .agents
            .iter()
            .map(|a| {
                let total: f64 = a
                    .lanes
                    .clone()
                    .map(|l| {
                        let q = f64::from(z.halting[l]);
                        r.queue_cap.map_or(q, |cap| q.min(cap)) + r.wait_coef * f64::from(z.lead_wait[l])
                    })
                    .sum();
                -total as f32
            })
            .collect();
        run.sim
            .read_traffic(&run.in_set, &mut run.lane_vehicles, &mut run.lane_speed)
            .doing(|| "reading lane speeds".into())?;
        let win = &mut run.window;
        for (i, a) in self.agents.iter().enumerate() {
            let n = a.lanes.len().max(1) as f64;
            win.speed[i] += a.lanes.clone().map(|l| f64::from(run.lane_speed[l])).sum::<f64>() / n;
            win.density[i] +=
                a.lanes.clone().map(|l| f64::from(run.lane_vehicles[l]) / self.lane_km[l]).sum::<f64>() / n;
        }
        win.samples += 1;
        win.cost -= rewards.iter().map(|r: &f32| f64::from(*r)).sum::<f64>();
        let mut lane_offsets = vec![0u32];
        let mut out_offsets = vec![0u32];
        for a in &self.agents {
            lane_offsets.push(a.lanes.end as u32);
            out_offsets.push(a.outs.end as u32);
        }
        let obs = Observation {
            time_s,
            n_features: nf as u32,
            lanes: lanes.into(),
            lane_offsets: lane_offsets.into(),
            out_queue: run.out_halting.iter().map(|&h| h as f32).collect::<Vec<_>>().into(),
            out_offsets: out_offsets.into(),
            last_action: RVec::from(run.prev.clone()),
        };
        Ok((obs, rewards))
    }

    /// The window statistics since the last call (or the episode start), and a fresh start.
    /// Called right after `reset`, it describes the empty network at t = 0.
    pub fn take_window(&mut self) -> Result<WindowSummary, EnvError> {
        let run = self.running.as_mut().ok_or(EnvError::NotRunning)?;
        let w = std::mem::replace(&mut run.window, WindowAccumulator::new(self.agents.len()));
        let n = f64::from(w.samples.max(1));
        let per_agent = |v: &[f64]| -> Vec<f32> { v.iter().map(|x| (x / n) as f32).collect() };
        Ok(WindowSummary {
            speed: per_agent(&w.speed),
            density: per_agent(&w.density),
            waiting_vehicle_s: w.waiting,
            halted_vehicle_s: w.halted,
            local_cost: w.cost,
            decisions: w.samples,
            seconds: w.seconds,
        })
    }

    /// Ends the episode: reads SUMO's trip statistics and closes the simulation.
    pub fn finish(&mut self) -> Result<EpisodeStats, EnvError> {
        let run = self.running.take().ok_or(EnvError::NotRunning)?;
        let stat = |key: &str| -> f64 {
            run.sim
                .parameter("", &format!("device.tripinfo.vehicleTripStatistics.{key}"))
                .ok()
                .and_then(|s| s.trim().parse().ok())
                .unwrap_or(f64::NAN)
        };
        let last = self.seconds.last().copied().unwrap_or_default();
        let mut stats = self.stats.clone();
        stats.departed = u64::from(last.departed);
        stats.arrived = u64::from(last.arrived);
        stats.teleports = u64::from(last.teleports);
        stats.waiting_to_enter_at_end = u64::from(last.waiting_to_enter);
        stats.mean_travel_time = stat("duration");
        stats.mean_delay = stat("timeLoss");
        stats.mean_depart_delay = stat("departDelay");
        let n = self.seconds.len().max(1) as f64;
        stats.agent_queue.iter_mut().for_each(|q| *q /= n);
        run.sim.close().doing(|| "closing the episode".into())?;
        self.stats = stats.clone();
        Ok(stats)
    }
}

fn vehicle_type(v: &networks::VehicleTypeSpec) -> VehicleType {
    VehicleType { id: v.id.clone(), length: v.length, accel: v.accel, decel: v.decel, speed_dev: v.speed_dev }
}
