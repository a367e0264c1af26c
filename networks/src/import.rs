//! Any SUMO network as a scenario: its traffic-light programs become agents.
//!
//! - Agents: one per traffic light (`tlLogic` id), in lexicographic order of ids.
//! - Actions: the green phases of its programs (a state with a `G`/`g` and no `y`/`Y` or
//!   `u`), duplicates removed, in program order (the file's order of programs, then of phases;
//!   a configuration's added programs after the network's).
//!   Yellow and all-red phases are dropped: the environment applies its own 2 s clearance
//!   between greens. Both tests read only the links cars use (every vehicle
//!   here is one), not pedestrian crossings or bike and bus lanes: a pedestrian clearance phase
//!   duplicates the green before it, and a scramble (only crossings green) is no green. A
//!   light with fewer than two distinct greens has nothing to choose; it keeps running its
//!   own program and is listed in [`Imported::left_alone`].
//! - Incoming lanes: the environment reads them from SUMO in controlled-link order, the links no
//!   car uses left out ([`ImportedSignal::idle_links`]).
//! - Neighbours: signals one road segment apart, i.e. reachable from one of the signal's junctions
//!   over at most `neighbour_hops` road edges (either direction) without crossing another
//!   signal's junction; ordered clockwise by bearing from north, as the grid's N, E, S, W.
//! - Position: the centroid of the signal's junctions (a joined program controls several).
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::path::{Path, PathBuf};

use crate::directional::DirectionalRules;
use crate::net_file::{NetFile, NetFileError};
pub use crate::topology::{bearing, is_green_phase, Imported, ImportedSignal};
use crate::topology::{junction_graph, JunctionGraph};
use crate::{DemandGroup, Layout, ObservationConfig, RewardConfig, Scenario, VehicleTypeSpec};

/// Settings of the import, the `[import]` table of an `--env-config` file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImportConfig {
    /// Longest chain of road edges between two signals that still makes them neighbours.
    pub neighbour_hops: usize,
    /// How the eleven demand groups are generated.
    pub demand: DirectionalRules,
}

impl Default for ImportConfig {
    fn default() -> Self {
        ImportConfig { neighbour_hops: 3, demand: DirectionalRules::default() }
    }
}

/// Why a network cannot become an environment.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error(transparent)]
    File(#[from] NetFileError),
    #[error("{path}: the network has no traffic lights, so there is nothing to control")]
    NoSignals { path: PathBuf },
    #[error(
        "{path}: phase {phase} of traffic light {tls} (program {program:?}) is {state:?} ({len} states) but the light controls {links} links"
    )]
    PhaseLength { path: PathBuf, tls: String, program: String, phase: usize, state: String, len: usize, links: usize },
    #[error("{path}: traffic light {tls} controls no lane (no connection names it)")]
    NoLinks { path: PathBuf, tls: String },
    #[error("{path}: no traffic light has two green phases to choose between ({details})")]
    NothingToChoose { path: PathBuf, details: String },
    #[error("{path}: {msg}")]
    Demand { path: PathBuf, msg: String },
}

/// Reads and imports `path`.
pub fn import(path: &Path, config: &ImportConfig) -> Result<Imported, ImportError> {
    let net = NetFile::read(path)?;
    import_net(net, config)
}

/// Imports an already parsed network.
pub fn import_net(net: NetFile, config: &ImportConfig) -> Result<Imported, ImportError> {
    let path = net.path.clone();
    if net.tl_logics.is_empty() {
        return Err(ImportError::NoSignals { path });
    }
    // Junctions and link counts of each signal, from the connections it controls.
    let mut junctions: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    let links = net.signal_links();
    // The link indices of each signal that cars use (every vehicle here is one): from a road
    // lane that admits passenger cars. A pedestrian crossing's link starts on a walking area,
    // an internal edge, which is no road; a bike, bus or tram lane admits no cars.
    let car_lane: HashMap<(&str, usize), bool> = net
        .edges
        .iter()
        .flat_map(|e| e.lanes.iter().enumerate().map(move |(i, l)| ((e.id.as_str(), i), l.passenger)))
        .collect();
    let mut car_links: BTreeMap<&str, BTreeSet<usize>> = BTreeMap::new();
    let mut other_links: BTreeMap<&str, BTreeSet<usize>> = BTreeMap::new();
    let edge_to: HashMap<&str, &str> = net.edges.iter().map(|e| (e.id.as_str(), e.to.as_str())).collect();
    for c in &net.connections {
        if let Some((tl, i)) = &c.tl {
            // A lane the file does not list counts as a car's, unless it is internal.
            let car = car_lane.get(&(c.from.as_str(), c.from_lane)).copied().unwrap_or(!c.from.starts_with(':'));
            (if car { &mut car_links } else { &mut other_links }).entry(tl).or_default().insert(*i);
            if let Some(j) = edge_to.get(c.from.as_str()) {
                junctions.entry(tl).or_default().insert(j);
            }
        }
    }
    let mut candidates = Vec::new();
    let mut left_alone = Vec::new();
    // Every program of a signal, in file order: a network may carry several (day and night
    // plans, or one program per green as in SUMO's game scenarios), all over the same links, so
    // the signal's actions are the greens of all of them.
    let mut programs: BTreeMap<&str, Vec<&crate::net_file::TlLogic>> = BTreeMap::new();
    for l in &net.tl_logics {
        programs.entry(l.id.as_str()).or_default().push(l);
    }
    for (id, logics) in programs {
        let n_links = *links.get(id).ok_or_else(|| ImportError::NoLinks { path: path.clone(), tls: id.to_string() })?;
        for logic in &logics {
            for (k, state) in logic.phases.iter().enumerate() {
                if state.len() != n_links {
                    return Err(ImportError::PhaseLength {
                        path: path.clone(),
                        tls: id.to_string(),
                        program: logic.program_id.clone(),
                        phase: k,
                        state: state.clone(),
                        len: state.len(),
                        links: n_links,
                    });
                }
            }
        }
        // Greens and their duplicates are judged on the cars' links: no pedestrian, bike or bus
        // is simulated, so a pedestrian clearance (crossings red, the same greens for cars) or a
        // scramble (only crossings green) would be an action that changes nothing or stops all.
        let cars = car_links.get(id);
        let used = |i: &usize| cars.is_some_and(|v| v.contains(i));
        let for_cars =
            |state: &str| -> String { state.char_indices().filter(|(i, _)| used(i)).map(|(_, c)| c).collect() };
        // Links with a connection, none of it a car's (an index no connection has is no link).
        let idle: Vec<usize> = other_links.get(id).into_iter().flatten().copied().filter(|i| !used(i)).collect();
        let (mut greens, mut seen_greens): (Vec<String>, Vec<String>) = (Vec::new(), Vec::new());
        for s in logics.iter().flat_map(|l| &l.phases) {
            let v = for_cars(s);
            if is_green_phase(&v) && !seen_greens.contains(&v) {
                seen_greens.push(v);
                greens.push(s.clone());
            }
        }
        if greens.len() < 2 {
            let why = if cars.is_none() {
                "controls no link a car uses (a rail, bike or pedestrian signal)".to_string()
            } else if !idle.is_empty() {
                format!(
                    "{} distinct green phase(s) for cars (its other phases differ only on links no car uses: crossings, bike or bus lanes)",
                    greens.len()
                )
            } else {
                format!("{} distinct green phase(s)", greens.len())
            };
            left_alone.push((id.to_string(), why));
            continue;
        }
        let js: Vec<String> = junctions.get(id).into_iter().flatten().map(|s| s.to_string()).collect();
        let pts: Vec<(f64, f64)> = js.iter().filter_map(|j| net.junction(j)).map(|j| (j.x, j.y)).collect();
        let n = pts.len().max(1) as f64;
        let (x, y) = pts.iter().fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
        candidates.push(ImportedSignal {
            id: id.to_string(),
            junctions: js,
            x,
            y,
            links: n_links,
            phases: greens,
            neighbours: vec![],
            idle_links: idle,
        });
    }
    if candidates.is_empty() {
        let details = left_alone.iter().map(|(id, why)| format!("{id}: {why}")).collect::<Vec<_>>().join("; ");
        return Err(ImportError::NothingToChoose { path, details });
    }
    // Built once: the note may search up to MOST_HOPS_TRIED hop counts on it.
    let graph = junction_graph(&net);
    let neighbours = topology_neighbours(&graph, &candidates, config.neighbour_hops);
    let neighbour_note = neighbour_note(&graph, &candidates, &neighbours, config.neighbour_hops);
    for (s, n) in candidates.iter_mut().zip(neighbours) {
        s.neighbours = n;
    }
    Ok(Imported { net, signals: candidates, left_alone, neighbour_note })
}

/// Most hops [`neighbour_note`] tries.
const MOST_HOPS_TRIED: usize = 12;

/// Says which agents have no neighbour (MA2C's neighbour terms and the GCN's graph leave them
/// alone), when there are others to be neighbours, and the least `neighbour_hops` that gives
/// some of them one: OSM networks split a road at every side street and shape point, so signals
/// a block apart can be more edges apart than the default.
fn neighbour_note(
    graph: &JunctionGraph,
    signals: &[ImportedSignal],
    found: &[Vec<String>],
    hops: usize,
) -> Option<String> {
    let alone: Vec<&str> =
        signals.iter().zip(found).filter(|(_, n)| n.is_empty()).map(|(s, _)| s.id.as_str()).collect();
    if alone.is_empty() || signals.len() < 2 {
        return None;
    }
    let mut ids = alone.iter().take(3).copied().collect::<Vec<_>>().join(", ");
    if alone.len() > 3 {
        ids.push_str(", …");
    }
    let head = format!(
        "{} of {} agents have no neighbour within neighbour_hops = {hops} road edges ({ids})",
        alone.len(),
        signals.len()
    );
    let more = (hops + 1..=MOST_HOPS_TRIED.max(hops + 1)).find_map(|h| {
        let linked = topology_neighbours(graph, signals, h)
            .iter()
            .zip(found)
            .filter(|(n, old)| old.is_empty() && !n.is_empty())
            .count();
        (linked > 0).then_some((h, linked))
    });
    Some(match more {
        Some((h, linked)) => format!(
            "{head}; `[import] neighbour_hops = {h}` in --env-config gives {linked} of them one (`host networks` lists them)"
        ),
        None => format!("{head}, nor within {} edges", MOST_HOPS_TRIED.max(hops + 1)),
    })
}

/// Neighbours of each signal by the rule in the module comment.
fn topology_neighbours(adj: &JunctionGraph, signals: &[ImportedSignal], hops: usize) -> Vec<Vec<String>> {
    let owner: HashMap<&str, usize> =
        signals.iter().enumerate().flat_map(|(i, s)| s.junctions.iter().map(move |j| (j.as_str(), i))).collect();
    signals
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut depth: HashMap<&str, usize> = s.junctions.iter().map(|j| (j.as_str(), 0)).collect();
            let mut queue: VecDeque<&str> = s.junctions.iter().map(String::as_str).collect();
            let mut found = BTreeSet::new();
            while let Some(j) = queue.pop_front() {
                let d = depth[j];
                if d >= hops {
                    continue;
                }
                for &k in adj.get(j).into_iter().flatten() {
                    if depth.contains_key(k) {
                        continue;
                    }
                    depth.insert(k, d + 1);
                    match owner.get(k) {
                        Some(&o) if o != i => {
                            found.insert(o);
                        }
                        _ => queue.push_back(k),
                    }
                }
            }
            let mut v: Vec<usize> = found.into_iter().collect();
            v.sort_by(|&a, &b| {
                let ba = bearing(signals[a].x - s.x, signals[a].y - s.y);
                let bb = bearing(signals[b].x - s.x, signals[b].y - s.y);
                ba.total_cmp(&bb).then(a.cmp(&b))
            });
            v.into_iter().map(|o| signals[o].id.clone()).collect()
        })
        .collect()
}

/// The settings imported networks get, the paper's Monaco ones (a real city network): wave over
/// the whole incoming lane, no wait feature, local reward −Σ min(queue, 10), vehicles of type
/// `type1` with speed deviation 0.1, teleport after 300 s.
pub fn real_network_settings() -> (ObservationConfig, RewardConfig, VehicleTypeSpec, f64) {
    (
        ObservationConfig { zone_m: None, wait: false, ..ObservationConfig::default() },
        RewardConfig { wait_coef: 0.0, queue_cap: Some(10.0) },
        VehicleTypeSpec { id: "type1".into(), length: 5.0, accel: 5.0, decel: 10.0, speed_dev: Some(0.1) },
        300.0,
    )
}

/// `path` as a scenario named after the file: imported agents, [`real_network_settings`] and
/// the eleven directional demand groups (no unseen group; supply one with `--demand-dir`).
/// With `generate_demand` false the groups are only named, for demand read from elsewhere
/// (`--demand-dir`), so a network the rules cannot serve (no dead ends, one-way) still imports.
pub fn scenario(path: &Path, config: &ImportConfig, generate_demand: bool) -> Result<Scenario, ImportError> {
    scenario_of(NetFile::read(path)?, config, generate_demand)
}

/// [`scenario`] of an already parsed network (a configuration's, with the programs of its
/// additional files added).
fn scenario_of(net: NetFile, config: &ImportConfig, generate_demand: bool) -> Result<Scenario, ImportError> {
    let path = net.path.clone();
    let path = path.as_path();
    let mut imp = import_net(net, config)?;
    let neighbour_note = imp.neighbour_note.take();
    let generated = if generate_demand {
        crate::directional::groups(&imp, &config.demand)
            .map_err(|e| ImportError::Demand { path: path.to_path_buf(), msg: e.to_string() })?
    } else {
        let named =
            crate::directional::GROUP_NAMES.iter().map(|n| DemandGroup { name: n.to_string(), ..Default::default() });
        crate::directional::Generated { groups: named.collect(), dropped: Vec::new(), notes: Vec::new() }
    };
    let (observation, reward, vehicle_type, time_to_teleport) = real_network_settings();
    let name = path.file_name().map(|n| {
        n.to_string_lossy().trim_end_matches(".gz").trim_end_matches(".xml").trim_end_matches(".net").to_string()
    });
    Ok(Scenario {
        name: name.unwrap_or_else(|| "imported".into()),
        net_file: path.to_path_buf(),
        layout: Layout::General,
        signals: imp.signal_specs(),
        left_alone: imp.left_alone,
        signal_programs: None,
        observation,
        reward,
        vehicle_type,
        time_to_teleport,
        training_groups: generated.groups,
        unseen_groups: Vec::new(),
        dropped_groups: generated.dropped,
        import_notes: generated.notes.into_iter().chain(neighbour_note).collect(),
        demand_left_out: Vec::new(),
    })
}

/// A SUMO configuration (`.sumocfg`) as a scenario: its `<net-file>` imported as [`scenario`]
/// imports a network file, with the signal programs of its additional files added
/// ([`crate::signal_programs`]; their file for SUMO is written into `programs_dir`), and, when
/// demand is generated, the configuration's own demand (its `<route-files>`, read as
/// `--demand-dir` reads a configuration) as one more group, unseen in training and evaluated
/// beside the generated ones. A configuration whose files hold no cars keeps the generated
/// groups, its own listed as left out.
pub fn config_scenario(
    cfg: &Path,
    config: &ImportConfig,
    generate_demand: bool,
    programs_dir: &Path,
) -> Result<Scenario, crate::NetworkError> {
    let net = crate::route_file::sumocfg_net_file(cfg)?;
    if !net.exists() {
        return Err(crate::NetworkError::Demand {
            path: cfg.to_path_buf(),
            line: 0,
            msg: format!("its <net-file> {} does not exist", net.display()),
        });
    }
    let added =
        crate::signal_programs::read(&crate::route_file::sumocfg_additional_files(cfg)?).map_err(ImportError::File)?;
    let mut net_file = NetFile::read(&net).map_err(ImportError::File)?;
    added.add_to(&mut net_file).map_err(ImportError::File)?;
    let mut s = scenario_of(net_file, config, generate_demand)?;
    s.signal_programs = added
        .write_to(programs_dir, &s.name)
        .map_err(|cause| crate::NetworkError::Io { path: programs_dir.to_path_buf(), cause })?;
    if !generate_demand {
        return Ok(s);
    }
    match crate::route_file::read_sumocfg(cfg, &crate::places::Places::of_network(&net)) {
        Ok((mut g, left)) => {
            if s.training_groups.iter().any(|t| t.name == g.name) {
                g.name = format!("{}.sumocfg", g.name);
            }
            if let Some(d) = left.describe() {
                s.demand_left_out.push((g.name.clone(), d));
            }
            s.unseen_groups.push(g);
        }
        Err(crate::NetworkError::NoCars { why, .. }) => {
            let name = crate::route_file::group_name(cfg).unwrap_or_else(|| "sumocfg".into());
            s.dropped_groups.push((name, crate::no_cars(&why)));
        }
        Err(e) => return Err(e),
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn green_phases_exclude_yellow_and_all_red() {
        assert!(is_green_phase("GGgrrr"));
        assert!(is_green_phase("rrrrrG"));
        assert!(!is_green_phase("yyygrrr"), "a transition with a lingering g is still a transition");
        assert!(!is_green_phase("rrrrrr"));
        assert!(!is_green_phase("GGuurr"), "red-yellow announces the next green");
    }

    #[test]
    fn bearings_run_clockwise_from_north() {
        assert_eq!(bearing(0.0, 1.0), 0.0);
        assert_eq!(bearing(1.0, 0.0), 90.0);
        assert_eq!(bearing(0.0, -1.0), 180.0);
        assert_eq!(bearing(-1.0, 0.0), 270.0);
    }

    /// A plus-shaped network: signal c in the middle, signal n two edges north (through an
    /// unsignalised junction m), signal e one edge east, dead ends elsewhere.
    fn plus_net(n_states: [&str; 3]) -> NetFile {
        use crate::net_file::{Connection, Edge, Junction, Lane, TlLogic};
        let j = |id: &str, kind: &str, x: f64, y: f64| Junction {
            id: id.into(),
            kind: kind.into(),
            x,
            y,
            outer_fringe: false,
        };
        let edge = |from: &str, to: &str| Edge {
            id: format!("{from}{to}"),
            from: from.into(),
            to: to.into(),
            lanes: vec![Lane { id: format!("{from}{to}_0"), length: 100.0, speed: 13.89, passenger: true }],
        };
        let pairs = [("c", "m"), ("m", "n"), ("c", "e"), ("c", "s"), ("c", "w"), ("n", "nn"), ("e", "ee")];
        let mut edges = Vec::new();
        for (a, b) in pairs {
            edges.push(edge(a, b));
            edges.push(edge(b, a));
        }
        let con = |from: &str, to: &str, tl: &str, i: usize| Connection {
            from: from.into(),
            to: to.into(),
            from_lane: 0,
            to_lane: 0,
            tl: Some((tl.into(), i)),
            via: None,
            dir: None,
            state: None,
        };
        NetFile {
            path: "plus.net.xml".into(),
            junctions: vec![
                j("c", "traffic_light", 0.0, 0.0),
                j("m", "priority", 0.0, 100.0),
                j("n", "traffic_light", 0.0, 200.0),
                j("e", "traffic_light", 100.0, 0.0),
                j("s", "dead_end", 0.0, -100.0),
                j("w", "dead_end", -100.0, 0.0),
                j("nn", "dead_end", 0.0, 300.0),
                j("ee", "dead_end", 200.0, 0.0),
            ],
            connections: vec![
                con("sc", "cm", "c", 0),
                con("wc", "ce", "c", 1),
                con("mn", "nnn", "n", 0),
                con("nnnn", "nm", "n", 1),
                con("ce", "eee", "e", 0),
                con("eeee", "ec", "e", 1),
                con("eeee", "ec", "e", 2),
            ],
            tl_logics: vec![
                TlLogic {
                    id: "n".into(),
                    program_id: "0".into(),
                    kind: "static".into(),
                    phases: vec!["Gr".into(), "yr".into(), "rG".into()],
                },
                TlLogic {
                    id: "c".into(),
                    program_id: "0".into(),
                    kind: "static".into(),
                    phases: vec!["Gr".into(), "rr".into(), "rG".into()],
                },
                TlLogic {
                    id: "e".into(),
                    program_id: "0".into(),
                    kind: "static".into(),
                    phases: n_states.iter().map(|s| s.to_string()).collect(),
                },
            ],
            edges,
            internal_lanes: Vec::new(),
        }
    }

    #[test]
    fn agents_phases_and_neighbours_follow_the_rules() {
        let imp = import_net(plus_net(["GGr", "yyr", "GGr"]), &ImportConfig::default()).unwrap();
        let ids: Vec<&str> = imp.signals.iter().map(|s| s.id.as_str()).collect();
        assert_eq!(ids, ["c", "n"], "sorted; e has a single distinct green");
        assert_eq!(imp.left_alone, [("e".to_string(), "1 distinct green phase(s)".to_string())]);
        assert_eq!(imp.signals[0].phases, ["Gr", "rG"], "all-red dropped");
        assert_eq!(imp.signals[1].phases, ["Gr", "rG"], "yellow dropped");
        assert_eq!(imp.signals[0].neighbours, ["n"], "two edges through an unsignalised junction");
        let one_hop = ImportConfig { neighbour_hops: 1, ..Default::default() };
        let imp = import_net(plus_net(["GGr", "yyr", "rrG"]), &one_hop).unwrap();
        let c = &imp.signals[0];
        assert_eq!(c.neighbours, ["e"], "n is two edges away");
        // So n has none, and is named, with the hops that would give it one.
        assert_eq!(
            imp.neighbour_note.as_deref(),
            Some(
                "1 of 3 agents have no neighbour within neighbour_hops = 1 road edges (n); `[import] \
                 neighbour_hops = 2` in --env-config gives 1 of them one (`host networks` lists them)"
            )
        );
        let imp = import_net(plus_net(["GGr", "yyr", "rrG"]), &ImportConfig::default()).unwrap();
        assert_eq!(imp.signals[0].neighbours, ["n", "e"], "clockwise from north");
        assert_eq!(imp.neighbour_note, None, "every agent has one");
        assert_eq!(imp.signals[1].neighbours, ["c"], "n is three edges from e, but only through signal c");
        assert_eq!(imp.signals[2].neighbours, ["c"]);
    }

    #[test]
    fn links_no_car_uses_add_no_actions() {
        use crate::net_file::{Connection, TlLogic};
        let mut net = plus_net(["GGr", "yyr", "rrG"]);
        // Crossings: a link from a walking area (an internal lane) onto the crossing.
        let crossing = |tl: &str, k: usize| Connection {
            from: format!(":{tl}_w{k}"),
            to: format!(":{tl}_c{k}"),
            from_lane: 0,
            to_lane: 0,
            tl: Some((tl.into(), 2 + k)),
            via: None,
            dir: None,
            state: None,
        };
        net.connections.extend([crossing("c", 0), crossing("c", 1)]);
        net.connections.push(Connection { tl: Some(("e".into(), 3)), ..crossing("e", 1) });
        let states = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        // c: two greens, each with a pedestrian clearance, and a scramble; e: a signal that stops
        // its cars only to let pedestrians cross.
        net.tl_logics[1] = TlLogic {
            id: "c".into(),
            program_id: "0".into(),
            kind: "static".into(),
            phases: states(&["GrGr", "Grrr", "yrrr", "rGrG", "rGrr", "rrGG"]),
        };
        net.tl_logics[2] = TlLogic {
            id: "e".into(),
            program_id: "0".into(),
            kind: "static".into(),
            phases: states(&["GGGr", "yyyr", "rrrG"]),
        };
        let why = "1 distinct green phase(s) for cars (its other phases differ only on links no car uses: crossings, bike or bus lanes)";
        let imp = import_net(net.clone(), &ImportConfig::default()).unwrap();
        let c = imp.signals.iter().find(|s| s.id == "c").unwrap();
        assert_eq!(c.phases, ["GrGr", "rGrG"], "the clearances duplicate a green, the scramble serves no vehicle");
        assert_eq!(c.links, 4, "state strings keep the crossings' links");
        assert_eq!(c.idle_links, [2, 3]);
        assert_eq!(imp.left_alone, [("e".to_string(), why.to_string())]);
        // A bike lane is no car's either: with w's approach to c one, c's greens differ only there.
        net.edges.iter_mut().find(|e| e.id == "wc").unwrap().lanes[0].passenger = false;
        let imp = import_net(net, &ImportConfig::default()).unwrap();
        assert!(imp.left_alone.contains(&("c".to_string(), why.to_string())), "{:?}", imp.left_alone);
    }

    #[test]
    fn a_light_with_several_programs_chooses_among_all_their_greens() {
        use crate::net_file::TlLogic;
        let states = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        // e's first program has one green; a second program (SUMO's game scenarios carry one per
        // green) adds the other, and a third repeats the first with other durations.
        let mut net = plus_net(["GGr", "yyr", "GGr"]);
        let program = |id: &str, phases: &[&str]| TlLogic {
            id: "e".into(),
            program_id: id.into(),
            kind: "static".into(),
            phases: states(phases),
        };
        net.tl_logics.push(program("1", &["yyr", "rrG"]));
        net.tl_logics.push(program("2", &["GGr", "yyr"]));
        let imp = import_net(net.clone(), &ImportConfig::default()).unwrap();
        let e = imp.signals.iter().find(|s| s.id == "e").expect("e is an agent");
        assert_eq!(e.phases, ["GGr", "rrG"], "first program's green, then the second's");
        assert!(imp.left_alone.is_empty());
        // A program of another length is named with its program id.
        net.tl_logics.push(program("night", &["GG"]));
        let err = import_net(net, &ImportConfig::default()).unwrap_err().to_string();
        assert!(err.contains("traffic light e (program \"night\") is \"GG\""), "{err}");
    }

    #[test]
    fn a_light_no_car_passes_says_so() {
        // A rail signal: its only link starts on a lane no car may use.
        let mut net = plus_net(["GGr", "yyr", "rrG"]);
        for e in net.edges.iter_mut().filter(|e| e.id == "mn" || e.id == "nnn") {
            e.lanes[0].passenger = false;
        }
        for c in net.connections.iter_mut().filter(|c| c.from == "nnnn") {
            c.from = "nnn".into();
        }
        let imp = import_net(net, &ImportConfig::default()).unwrap();
        let why = "controls no link a car uses (a rail, bike or pedestrian signal)";
        assert_eq!(imp.left_alone, [("n".to_string(), why.to_string())]);
    }

    #[test]
    fn junctions_sumo_marks_as_outer_fringe_are_fringe() {
        let rules = crate::directional::DirectionalRules::default();
        let origins = |net: NetFile| -> BTreeSet<String> {
            let imp = import_net(net, &ImportConfig::default()).unwrap();
            crate::directional::sets(&imp, &rules).fringe_in.into_iter().flatten().collect()
        };
        let net = plus_net(["GGr", "yyr", "rrG"]);
        let plain = origins(net.clone());
        assert!(!plain.contains("mc") && plain.contains("sc"), "m joins two junctions: {plain:?}");
        let mut marked = net;
        marked.junctions.iter_mut().filter(|j| j.id == "m").for_each(|j| j.outer_fringe = true);
        let marked = origins(marked);
        assert!(marked.contains("mc") && marked.contains("mn"), "fringe=\"outer\" makes m an entry: {marked:?}");
    }

    #[test]
    fn uncontrollable_networks_are_errors_naming_the_problem() {
        let err = import_net(plus_net(["GG", "yy", "rG"]), &ImportConfig::default()).unwrap_err().to_string();
        assert!(
            err.contains(
                "phase 0 of traffic light e (program \"0\") is \"GG\" (2 states) but the light controls 3 links"
            ),
            "{err}"
        );
        let mut net = plus_net(["GGr", "yyr", "rrG"]);
        net.tl_logics.clear();
        assert!(import_net(net, &ImportConfig::default()).unwrap_err().to_string().contains("no traffic lights"));
        let mut net = plus_net(["GGr", "yyr", "GGr"]);
        for l in &mut net.tl_logics {
            l.phases.truncate(1);
        }
        let err = import_net(net, &ImportConfig::default()).unwrap_err().to_string();
        assert!(err.contains("no traffic light has two green phases") && err.contains("c: 1 distinct"), "{err}");
    }
}
