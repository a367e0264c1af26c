//! Building an environment: the scenario's signals checked against SUMO's, lanes and links
//! read once, every demand pair routed on the empty network (or, past
//! [`EAGER_ROUTING_MAX_PAIRS`], as vehicles first use it).
use libsumo::Simulation;
use networks::{Layout as NetLayout, Scenario};
use plugin_api::abi_stable::std_types::{RNone, RSome};
use plugin_api::{AgentSpec, EnvSpec, GraphEdge, GridPos, Layout, LinkSpec};
use std::collections::{BTreeSet, HashMap};

use super::{
    lane_features, scenario_args, vehicle_type, AgentRuntime, Doing, EnvError, EpisodeStats, SignalControl, TrafficEnv,
};
use super::{CLEARANCE_S, DECISION_S, WINDOW_S};
use crate::demand::DemandTable;

const VALID_STATE_CHARS: &str = "rRyYgGsuoO";

/// Up to this many demand pairs, every pair is routed when the environment is built. A city of
/// hundreds of lights has 10^5 pairs or more (a 20x20 grid of lights: 449,136), and SUMO's
/// router took minutes for them, in every process; past the limit each pair is routed when a
/// vehicle first uses it, by the episode's SUMO, whose routing on static travel times gives the
/// route of the empty network.
pub const EAGER_ROUTING_MAX_PAIRS: usize = 20_000;

impl TrafficEnv {
    /// Inspects the network once (signals, links, lanes) and routes every demand pair on the
    /// empty network (past [`EAGER_ROUTING_MAX_PAIRS`], checks that their edges exist and
    /// routes them as vehicles first use them).
    pub fn new(scenario: Scenario) -> Result<TrafficEnv, EnvError> {
        Self::with_routing_limit(scenario, EAGER_ROUTING_MAX_PAIRS)
    }

    /// [`TrafficEnv::new`] with every pair routed up front when there are at most `eager_max`.
    pub fn with_routing_limit(scenario: Scenario, eager_max: usize) -> Result<TrafficEnv, EnvError> {
        let net_err = |message: String| EnvError::Network { network: scenario.name.clone(), message };
        if !scenario.net_file.exists() {
            return Err(net_err(format!("network file {} does not exist", scenario.net_file.display())));
        }
        let mut sim = Simulation::load(&scenario_args(&scenario, &[]))
            .doing(|| format!("loading {}", scenario.net_file.display()))?;
        let known: BTreeSet<String> = sim.tls_ids().doing(|| "listing traffic lights".into())?.into_iter().collect();
        if scenario.signals.is_empty() {
            return Err(net_err("it has no controllable traffic lights".into()));
        }
        let index: HashMap<&str, usize> =
            scenario.signals.iter().enumerate().map(|(i, s)| (s.id.as_str(), i)).collect();
        let mut agents = Vec::new();
        let mut specs = Vec::new();
        let (mut in_lanes, mut out_lanes) = (Vec::new(), Vec::new());
        for sig in &scenario.signals {
            if !known.contains(&sig.id) {
                return Err(net_err(format!("traffic light {:?} is not in the network", sig.id)));
            }
            let links = sim.tls_links(&sig.id).doing(|| format!("reading links of {}", sig.id))?;
            if sig.phases.is_empty() {
                return Err(net_err(format!("traffic light {} has no phases to choose from", sig.id)));
            }
            for (k, p) in sig.phases.iter().enumerate() {
                if p.len() != links.len() {
                    return Err(net_err(format!(
                        "phase {k} of {} is {:?} ({} states) but the light controls {} links",
                        sig.id,
                        p,
                        p.len(),
                        links.len()
                    )));
                }
                if let Some(c) = p.chars().find(|c| !VALID_STATE_CHARS.contains(*c)) {
                    return Err(net_err(format!("phase {k} of {} has invalid state character {c:?}", sig.id)));
                }
            }
            let (mut ins, mut outs): (Vec<String>, Vec<String>) = (Vec::new(), Vec::new());
            let mut link_specs = Vec::new();
            // The link indices the agent sees. Left out: an index no connection uses, and the
            // links no car uses (the scenario's `idle_links`: crossings, bike and bus lanes),
            // where no vehicle ever waits. The plugin's state strings lose those characters too,
            // so that character k of an action is still link k.
            let mut seen = Vec::new();
            for (k, l) in links.iter().enumerate() {
                if l.from.is_empty() || sig.idle_links.contains(&k) {
                    continue;
                }
                seen.push(k);
                let i = ins.iter().position(|x| *x == l.from).unwrap_or_else(|| {
                    ins.push(l.from.clone());
                    ins.len() - 1
                });
                let o = outs.iter().position(|x| *x == l.to).unwrap_or_else(|| {
                    outs.push(l.to.clone());
                    outs.len() - 1
                });
                link_specs.push(LinkSpec { in_lane: i as u32, out_lane: o as u32 });
            }
            let neighbours = sig
                .neighbours
                .iter()
                .map(|n| {
                    index
                        .get(n.as_str())
                        .map(|&i| i as u32)
                        .ok_or_else(|| net_err(format!("neighbour {n:?} of {} is not an agent", sig.id)))
                })
                .collect::<Result<Vec<u32>, _>>()?;
            agents.push(AgentRuntime {
                id: sig.id.clone(),
                phases: sig.phases.clone(),
                lanes: in_lanes.len()..in_lanes.len() + ins.len(),
                outs: out_lanes.len()..out_lanes.len() + outs.len(),
            });
            specs.push(AgentSpec {
                id: sig.id.as_str().into(),
                phases: sig
                    .phases
                    .iter()
                    .map(|p| seen.iter().map(|&k| char::from(p.as_bytes()[k])).collect::<String>().into())
                    .collect(),
                in_lanes: ins.iter().map(|s| s.as_str().into()).collect(),
                out_lanes: outs.iter().map(|s| s.as_str().into()).collect(),
                links: link_specs.into(),
                neighbours: neighbours.into(),
                grid_pos: match sig.grid_pos {
                    Some((row, col)) => RSome(GridPos { row, col }),
                    None => RNone,
                },
            });
            in_lanes.extend(ins);
            out_lanes.extend(outs);
        }
        let all_lanes = sim.lane_ids().doing(|| "listing the network's lanes".into())?;
        let mut zones = Vec::with_capacity(in_lanes.len());
        let mut lane_km = Vec::with_capacity(in_lanes.len());
        for lane in &in_lanes {
            let length = sim.lane_length(lane).doing(|| format!("reading the length of lane {lane}"))?;
            zones.push(scenario.observation.zone_m.map_or(length, |z| z.min(length)));
            lane_km.push((length / 1000.0).max(1e-3));
        }
        let mut seen = BTreeSet::new();
        let first_occurrence = in_lanes.iter().map(|l| seen.insert(l.clone())).collect();

        let demand = DemandTable::new(scenario.evaluation_groups());
        let vt = &scenario.vehicle_type;
        sim.define_vehicle_type(&vehicle_type(vt)).doing(|| "defining the vehicle type".into())?;
        // SUMO raises an error for an edge it does not know (a typo in a demand file: fatal) and
        // returns an empty route when the edges exist but do not connect (skipped and reported).
        let mut routes = Vec::with_capacity(demand.pairs.len());
        let mut unknown = Vec::new();
        let eager = demand.pairs.len() <= eager_max;
        // Lane ids are `<edge>_<index>`: the network's edges, for the check of a lazy table.
        let edges: BTreeSet<&str> = if eager {
            BTreeSet::new()
        } else {
            all_lanes.iter().filter_map(|l| l.rsplit_once('_')).map(|e| e.0).collect()
        };
        for (p, (o, d)) in demand.pairs.iter().enumerate() {
            if !eager {
                if let Some(e) = [o, d].into_iter().find(|e| !edges.contains(e.as_str())) {
                    unknown.push(format!("{o} -> {d}: edge {e} is not in the network"));
                }
                routes.push(None);
                continue;
            }
            routes.push(match sim.find_route(o, d, &vt.id) {
                Ok(edges) if !edges.is_empty() => Some(edges),
                Ok(_) => None,
                Err(e) => {
                    let groups: Vec<&str> = demand
                        .rates
                        .iter()
                        .zip(&demand.group_names)
                        .filter(|(r, _)| r[p] > 0.0)
                        .map(|(_, n)| n.as_str())
                        .collect();
                    unknown.push(format!("{o} -> {d} (groups {}): {e}", groups.join(", ")));
                    None
                }
            });
        }
        if !unknown.is_empty() {
            let n = unknown.len();
            unknown.truncate(5);
            return Err(net_err(format!(
                "{n} demand pair(s) name edges the network does not have: {}",
                unknown.join("; ")
            )));
        }
        sim.close().doing(|| "closing the inspection run".into())?;
        // A group none of whose demand can be routed would run empty windows: say so instead
        // (a lazy table finds out as it runs).
        for (g, name) in demand.group_names.iter().enumerate().filter(|_| eager) {
            let routable: f64 = demand.rates[g].iter().zip(&routes).filter(|(_, r)| r.is_some()).map(|(x, _)| x).sum();
            if routable <= 0.0 {
                return Err(net_err(format!("demand group {name} has no pair SUMO can route (nothing would drive)")));
            }
        }

        let mut graph = BTreeSet::new();
        for (a, s) in specs.iter().enumerate() {
            for &b in s.neighbours.iter() {
                let (x, y) = ((a as u32).min(b), (a as u32).max(b));
                if x != y {
                    graph.insert((x, y));
                }
            }
        }
        let spec = EnvSpec {
            network: scenario.name.as_str().into(),
            layout: match scenario.layout {
                NetLayout::Grid { rows, cols } => Layout::Grid { rows, cols },
                NetLayout::General => Layout::General,
            },
            agents: specs.into(),
            lane_features: lane_features(&scenario).into_iter().map(Into::into).collect(),
            graph: graph.into_iter().map(|(a, b)| GraphEdge { a, b }).collect::<Vec<_>>().into(),
            decision_interval_s: f64::from(DECISION_S),
            clearance_s: f64::from(CLEARANCE_S),
            window_s: WINDOW_S,
            n_groups: scenario.training_groups.len() as u32,
        };
        let wait_feature = scenario.observation.wait;
        Ok(TrafficEnv {
            scenario,
            spec,
            agents,
            in_lanes,
            out_lanes,
            zones,
            lane_km,
            first_occurrence,
            routed: vec![eager; routes.len()],
            demand,
            routes,
            wait_feature,
            running: None,
            seconds: Vec::new(),
            stats: EpisodeStats::default(),
            trace_agent: None,
            trace: Vec::new(),
            recording: None,
            all_lanes,
            audit: None,
            trip_statistics: true,
            co2: false,
            signals: SignalControl::Actions,
        })
    }
}
