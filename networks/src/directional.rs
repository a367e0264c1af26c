//! The paper's eleven demand families for any imported network, by directional rules.
//!
//! - Centroid: the mean position of the agents (the controlled area).
//! - Fringe: junctions that belong to no agent and either are dead ends, touch a single other
//!   junction, or are marked `fringe="outer"` by SUMO. Fringe origins are the road edges leaving a fringe junction, fringe destinations the
//!   road edges entering one (passenger cars allowed on some lane).
//! - Directions: a fringe junction belongs to direction N, NE, E, …, NW when its bearing from
//!   the centroid is within 45° (inclusive) of that direction's bearing, so each side overlaps the
//!   neighbouring diagonals, as the grid's boundary sets of environment.md §3.2 do.
//! - Centre: the junctions of agents within `centre_fraction` of the largest agent distance from
//!   the centroid; centre in/out edges are the road edges entering / leaving them (edges between
//!   two junctions of one joined program excepted).
//! - Groups: X_to_Y pairs X's fringe origins with Y's fringe destinations; Periphery_to_Center
//!   all fringe origins with centre in-edges; Center_to_Periphery centre out-edges with all fringe
//!   destinations; Uniform all fringe origins with all fringe destinations.
//! - Key set (shared by the eleven groups): (fringe origins ∪ centre out) × (fringe destinations
//!   ∪ centre in), without pairs that end at the junction they start from and without pairs the
//!   lane connections cannot join (a centre edge may be origin and destination of one pair, as in
//!   the authors' grid key set).
//! - Rates: a group's total is `veh_per_hour_per_entering_lane` times the passenger lanes of the
//!   fringe origin edges (or `total_veh_per_hour` when given); `main_share` of it is split
//!   evenly over a group's own pairs, the rest evenly over every other pair of the key set (the
//!   Monaco files' rule, §3.3).
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet, VecDeque};

use crate::demand::EdgeName;
use crate::topology::{bearing, junction_graph, Imported, ImportedSignal};
use crate::{DemandGroup, OdRate};

/// The paper's group names in its numbering (group 1..11).
pub const GROUP_NAMES: [&str; 11] = [
    "N_to_S",
    "S_to_N",
    "W_to_E",
    "E_to_W",
    "NW_to_SE",
    "SE_to_NW",
    "SW_to_NE",
    "NE_to_SW",
    "Periphery_to_Center",
    "Center_to_Periphery",
    "Uniform",
];

/// Compass directions with their bearings.
pub const DIRECTIONS: [(&str, f64); 8] =
    [("N", 0.0), ("NE", 45.0), ("E", 90.0), ("SE", 135.0), ("S", 180.0), ("SW", 225.0), ("W", 270.0), ("NW", 315.0)];

/// Why the rules give no usable groups on a network.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct DemandRuleError(pub String);

/// Knobs of the generator (the `[import.demand]` table of an `--env-config` file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DirectionalRules {
    /// Rate of each group per entering lane (passenger lanes of the fringe origin edges), veh/h:
    /// demand grows with the network. 80 keeps the 5x5 grid's 30 entering lanes at 2400 veh/h.
    pub veh_per_hour_per_entering_lane: f64,
    /// Total rate of each group, veh/h, instead of the per-lane rate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub total_veh_per_hour: Option<f64>,
    /// Share of it on the group's own pairs; the rest is background on all other pairs.
    pub main_share: f64,
    /// Agents within this fraction of the largest agent distance from the centroid are the centre.
    pub centre_fraction: f64,
    /// A time profile: window w of an episode (600 s each, from t = 0, repeating) carries the
    /// rates times `profile[w]` (e.g. `[0.5, 1.0, 1.5, 1.0, 0.5, 0.5]` for a peak inside the
    /// hour). Empty: constant rates.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profile: Vec<f64>,
    /// Origin edges to use instead of the fringe's (networks without dead ends, or to pick the
    /// entries); each belongs to the directions its start lies in, seen from the centroid.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub origins: Vec<String>,
    /// Destination edges instead of the fringe's; directions by where they end.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub destinations: Vec<String>,
}

/// The longest time profile, in 600 s windows: a week.
pub const MAX_PROFILE_WINDOWS: usize = 7 * 24 * 6;

/// veh/h per entering lane by default: 2400 veh/h over the 5x5 grid's 30 entering lanes.
pub const DEFAULT_VEH_PER_ENTERING_LANE: f64 = 80.0;

impl Default for DirectionalRules {
    fn default() -> Self {
        DirectionalRules {
            veh_per_hour_per_entering_lane: DEFAULT_VEH_PER_ENTERING_LANE,
            total_veh_per_hour: None,
            main_share: 0.9,
            centre_fraction: 0.5,
            profile: Vec::new(),
            origins: Vec::new(),
            destinations: Vec::new(),
        }
    }
}

impl DirectionalRules {
    pub fn check(&self) -> Result<(), String> {
        if let Some(t) = self.total_veh_per_hour {
            if !(t.is_finite() && t > 0.0) {
                return Err("import.demand.total_veh_per_hour must be positive".into());
            }
        }
        let l = self.veh_per_hour_per_entering_lane;
        if !(l.is_finite() && l > 0.0) {
            return Err("import.demand.veh_per_hour_per_entering_lane must be positive".into());
        }
        if !(0.0..=1.0).contains(&self.main_share) {
            return Err("import.demand.main_share must lie in [0, 1]".into());
        }
        if !(self.centre_fraction > 0.0 && self.centre_fraction <= 1.0) {
            return Err("import.demand.centre_fraction must lie in (0, 1]".into());
        }
        if self.profile.len() > MAX_PROFILE_WINDOWS {
            return Err(format!("import.demand.profile has more than {MAX_PROFILE_WINDOWS} windows (a week)"));
        }
        if self.profile.iter().any(|m| !(m.is_finite() && *m >= 0.0 && *m <= 100.0)) {
            return Err("import.demand.profile factors must be finite numbers in [0, 100]".into());
        }
        if !self.profile.is_empty() && self.profile.iter().all(|m| *m == 0.0) {
            return Err("import.demand.profile is zero in every window".into());
        }
        Ok(())
    }
}

/// Origin and destination edge sets of each group, before the key-set filter.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupSets {
    pub name: &'static str,
    pub origins: BTreeSet<String>,
    pub dests: BTreeSet<String>,
}

/// The edge sets the rules produce.
#[derive(Debug, Clone)]
pub struct Sets {
    pub groups: Vec<GroupSets>,
    /// Fringe origin / destination edges per direction, in [`DIRECTIONS`] order.
    pub fringe_in: Vec<BTreeSet<String>>,
    pub fringe_out: Vec<BTreeSet<String>>,
    pub centre_in: BTreeSet<String>,
    pub centre_out: BTreeSet<String>,
    /// Junctions that are fringe as their part's boundary (the convex hull of its roads, agents
    /// included), in parts where no junction is fringe by the rules.
    pub boundary: usize,
    /// The agents that form the centre.
    pub centre_agents: usize,
}

fn in_sector(b: f64, centre: f64) -> bool {
    let d = (b - centre).rem_euclid(360.0);
    d.min(360.0 - d) <= 45.0 + 1e-9
}

/// The directional sets of an imported network.
pub fn sets(imp: &Imported, rules: &DirectionalRules) -> Sets {
    let net = &imp.net;
    let n = imp.signals.len() as f64;
    let (cx, cy) = imp.signals.iter().fold((0.0, 0.0), |(a, b), s| (a + s.x / n, b + s.y / n));
    let owned: HashSet<&str> = imp.signals.iter().flat_map(|s| s.junctions.iter().map(String::as_str)).collect();
    let adj = junction_graph(net);
    let roads: Vec<_> = net.edges.iter().filter(|e| e.passenger()).collect();
    // Each part of the network (junctions joined by roads) is seen from the centroid of its own
    // agents: a file of two unconnected areas gives each its own directions and centre. Traffic
    // entering a part without agents (a car park, an island) never meets a signal: no fringe.
    let part = parts(&adj);
    let signal_part = |s: &ImportedSignal| s.junctions.iter().find_map(|j| part.get(j.as_str()).copied());
    let mut sums: HashMap<usize, (f64, f64, f64)> = HashMap::new();
    for s in &imp.signals {
        if let Some(p) = signal_part(s) {
            let e = sums.entry(p).or_default();
            *e = (e.0 + s.x, e.1 + s.y, e.2 + 1.0);
        }
    }
    let centroid = |p: Option<usize>| p.and_then(|p| sums.get(&p)).map_or((cx, cy), |(x, y, n)| (x / n, y / n));
    let seen = |j: &crate::net_file::Junction| {
        let (x, y) = centroid(part.get(j.id.as_str()).copied());
        bearing(j.x - x, j.y - y)
    };
    let mut by_part: BTreeMap<usize, Vec<&crate::net_file::Junction>> = BTreeMap::new();
    for j in &net.junctions {
        if let Some(p) = part.get(j.id.as_str()).filter(|p| sums.contains_key(p)) {
            by_part.entry(*p).or_default().push(j);
        }
    }
    let is_fringe = |j: &crate::net_file::Junction| {
        !owned.contains(j.id.as_str())
            && (j.outer_fringe || j.kind == "dead_end" || adj.get(j.id.as_str()).is_some_and(|a| a.len() == 1))
    };
    // A closed part (every border junction a light, a ring) has no such junction: its boundary,
    // the junctions on the convex hull of its roads, is where traffic enters and leaves.
    let serves = |f: &[&crate::net_file::Junction]| {
        let ids: HashSet<&str> = f.iter().map(|j| j.id.as_str()).collect();
        roads.iter().any(|e| ids.contains(e.from.as_str())) && roads.iter().any(|e| ids.contains(e.to.as_str()))
    };
    let mut fringe: HashMap<&str, f64> = HashMap::new();
    let mut boundary = 0;
    for junctions in by_part.values() {
        let mut entries: Vec<&crate::net_file::Junction> = junctions.iter().copied().filter(|j| is_fringe(j)).collect();
        if !serves(&entries) && (rules.origins.is_empty() || rules.destinations.is_empty()) {
            let hull = on_hull(&junctions.iter().map(|j| (j.x, j.y)).collect::<Vec<_>>());
            entries = junctions.iter().zip(hull).filter(|(_, h)| *h).map(|(j, _)| *j).collect();
            if serves(&entries) {
                boundary += entries.len();
            }
        }
        fringe.extend(entries.iter().map(|j| (j.id.as_str(), seen(j))));
    }
    // Given origin or destination edges replace the fringe's: their start (end) junction's
    // bearing places them in directions.
    let at: HashMap<&str, f64> = net.junctions.iter().map(|j| (j.id.as_str(), seen(j))).collect();
    let given_from = |ids: &[String], end: fn(&crate::net_file::Edge) -> &str| -> HashMap<String, f64> {
        roads
            .iter()
            .filter(|e| ids.contains(&e.id))
            .filter_map(|e| at.get(end(e)).map(|b| (e.id.clone(), *b)))
            .collect()
    };
    let origin_bearing: HashMap<String, f64> = if rules.origins.is_empty() {
        roads.iter().filter_map(|e| fringe.get(e.from.as_str()).map(|b| (e.id.clone(), *b))).collect()
    } else {
        given_from(&rules.origins, |e| e.from.as_str())
    };
    let dest_bearing: HashMap<String, f64> = if rules.destinations.is_empty() {
        roads.iter().filter_map(|e| fringe.get(e.to.as_str()).map(|b| (e.id.clone(), *b))).collect()
    } else {
        given_from(&rules.destinations, |e| e.to.as_str())
    };
    let mut fringe_in = vec![BTreeSet::new(); DIRECTIONS.len()];
    let mut fringe_out = vec![BTreeSet::new(); DIRECTIONS.len()];
    for (k, (_, dir)) in DIRECTIONS.iter().enumerate() {
        for (e, b) in &origin_bearing {
            if in_sector(*b, *dir) {
                fringe_in[k].insert(e.clone());
            }
        }
        for (e, b) in &dest_bearing {
            if in_sector(*b, *dir) {
                fringe_out[k].insert(e.clone());
            }
        }
    }
    let dist = |s: &ImportedSignal| {
        let (x, y) = centroid(signal_part(s));
        (s.x - x).hypot(s.y - y)
    };
    let mut far: HashMap<Option<usize>, f64> = HashMap::new();
    for s in &imp.signals {
        let f = far.entry(signal_part(s)).or_default();
        *f = f.max(dist(s));
    }
    let centre: Vec<_> = imp
        .signals
        .iter()
        .filter(|s| dist(s) <= rules.centre_fraction * far.get(&signal_part(s)).copied().unwrap_or(0.0) + 1e-6)
        .collect();
    let junction_of: HashMap<&str, usize> =
        centre.iter().enumerate().flat_map(|(i, s)| s.junctions.iter().map(move |j| (j.as_str(), i))).collect();
    let (mut centre_in, mut centre_out) = (BTreeSet::new(), BTreeSet::new());
    for e in &roads {
        let (f, t) = (junction_of.get(e.from.as_str()), junction_of.get(e.to.as_str()));
        if let Some(t) = t {
            if f != Some(t) {
                centre_in.insert(e.id.clone());
            }
        }
        if let Some(f) = f {
            if t != Some(f) {
                centre_out.insert(e.id.clone());
            }
        }
    }
    let all = |v: &[BTreeSet<String>]| v.iter().flatten().cloned().collect::<BTreeSet<_>>();
    let dir = |name: &str| DIRECTIONS.iter().position(|(d, _)| *d == name).unwrap_or(0);
    let groups = GROUP_NAMES
        .iter()
        .map(|&name| {
            let (origins, dests) = match name {
                "Periphery_to_Center" => (all(&fringe_in), centre_in.clone()),
                "Center_to_Periphery" => (centre_out.clone(), all(&fringe_out)),
                "Uniform" => (all(&fringe_in), all(&fringe_out)),
                _ => {
                    let (a, b) = name.split_once("_to_").unwrap_or((name, name));
                    (fringe_in[dir(a)].clone(), fringe_out[dir(b)].clone())
                }
            };
            GroupSets { name, origins, dests }
        })
        .collect();
    let centre_agents = centre.len();
    Sets { groups, fringe_in, fringe_out, centre_in, centre_out, boundary, centre_agents }
}

/// The connected parts of a junction graph: a part number per junction.
fn parts<'a>(adj: &HashMap<&'a str, BTreeSet<&'a str>>) -> HashMap<&'a str, usize> {
    let mut part: HashMap<&str, usize> = HashMap::new();
    let mut starts: Vec<&str> = adj.keys().copied().collect();
    starts.sort_unstable();
    let mut next = 0;
    for start in starts {
        if part.contains_key(start) {
            continue;
        }
        let p = next;
        next += 1;
        let mut queue = VecDeque::from([start]);
        part.insert(start, p);
        while let Some(j) = queue.pop_front() {
            for &k in adj.get(j).into_iter().flatten() {
                if part.insert(k, p).is_none() {
                    queue.push_back(k);
                }
            }
        }
    }
    part
}

/// Which of `points` lie on the boundary of their convex hull (vertices, and points within 1 m
/// of an edge: a grid's border junctions between its corners).
fn on_hull(points: &[(f64, f64)]) -> Vec<bool> {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| points[a].0.total_cmp(&points[b].0).then(points[a].1.total_cmp(&points[b].1)));
    let cross = |o: usize, a: usize, b: usize| {
        let (o, a, b) = (points[o], points[a], points[b]);
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    // Andrew's monotone chain, strict: collinear points are dropped here and found by distance.
    let mut hull: Vec<usize> = Vec::new();
    for pass in [order.clone(), order.iter().rev().copied().collect()] {
        let start = hull.len();
        for i in pass {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], i) <= 0.0 {
                hull.pop();
            }
            hull.push(i);
        }
        hull.pop();
    }
    if hull.len() < 3 {
        return vec![true; points.len()];
    }
    let near_edge = |p: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let t = (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
        (p.0 - a.0 - t * dx).hypot(p.1 - a.1 - t * dy) <= 1.0
    };
    points
        .iter()
        .map(|&p| (0..hull.len()).any(|k| near_edge(p, points[hull[k]], points[hull[(k + 1) % hull.len()]])))
        .collect()
}

/// Road edges each edge can continue onto over passenger lanes.
fn successors(imp: &Imported) -> HashMap<&str, Vec<&str>> {
    let lanes: HashMap<&str, &Vec<crate::net_file::Lane>> =
        imp.net.edges.iter().map(|e| (e.id.as_str(), &e.lanes)).collect();
    let ok = |edge: &str, i: usize| lanes.get(edge).and_then(|l| l.get(i)).is_some_and(|l| l.passenger);
    let mut next: HashMap<&str, Vec<&str>> = HashMap::new();
    for c in &imp.net.connections {
        if ok(&c.from, c.from_lane) && ok(&c.to, c.to_lane) {
            let v = next.entry(c.from.as_str()).or_default();
            if !v.contains(&c.to.as_str()) {
                v.push(c.to.as_str());
            }
        }
    }
    next
}

/// The groups generated for a network, and those left out with the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct Generated {
    pub groups: Vec<DemandGroup>,
    pub dropped: Vec<(String, String)>,
    /// How the entries and exits were found, where not by the fringe rules.
    pub notes: Vec<String>,
}

/// The fewest groups a network must keep: the estimator mixes groups, and one is no mixture.
pub const MIN_GROUPS: usize = 2;

/// `g` with its rates varying by `factors` per window: the windows' rates are the rates times
/// the factor, and the pairs' own rates become their mean.
fn with_profile(mut g: DemandGroup, factors: &[f64]) -> DemandGroup {
    if factors.is_empty() {
        return g;
    }
    g.profile = factors.iter().map(|m| g.pairs.iter().map(|p| p.veh_per_hour * m).collect()).collect();
    let mean = factors.iter().sum::<f64>() / factors.len() as f64;
    for p in &mut g.pairs {
        p.veh_per_hour *= mean;
    }
    g
}

/// The eleven groups of an imported network, less those with no routable pair (a one-way
/// network has no S_to_N, say), which are left out with the reason while [`MIN_GROUPS`] remain.
pub fn groups(imp: &Imported, rules: &DirectionalRules) -> Result<Generated, DemandRuleError> {
    let bad = DemandRuleError;
    rules.check().map_err(bad)?;
    for (what, ids) in [("origins", &rules.origins), ("destinations", &rules.destinations)] {
        for id in ids {
            if !imp.net.edges.iter().any(|e| &e.id == id && e.passenger()) {
                return Err(bad(format!(
                    "import.demand.{what}: {id:?} is not a road edge of the network that cars may use"
                )));
            }
        }
    }
    let sets = sets(imp, rules);
    if sets.fringe_in.iter().all(BTreeSet::is_empty) || sets.fringe_out.iter().all(BTreeSet::is_empty) {
        return Err(bad(
            "no road edges for cars at the fringe (dead ends) or the boundary where vehicles could enter and leave, \
             so no demand can be generated; name \
             them in [import.demand] origins and destinations, or give the demand with --demand-dir"
                .into(),
        ));
    }
    let ends: HashMap<&str, (&str, &str)> =
        imp.net.edges.iter().map(|e| (e.id.as_str(), (e.from.as_str(), e.to.as_str()))).collect();
    let next = successors(imp);
    let origins: BTreeSet<&String> = sets.fringe_in.iter().flatten().chain(&sets.centre_out).collect();
    let dests: BTreeSet<&String> = sets.fringe_out.iter().flatten().chain(&sets.centre_in).collect();
    // One shared name per edge: every group holds every pair (`EdgeName`).
    let names: HashMap<&str, EdgeName> =
        origins.iter().chain(&dests).map(|e| (e.as_str(), EdgeName::from(e.as_str()))).collect();
    let mut keys: Vec<(EdgeName, EdgeName)> = Vec::new();
    for o in &origins {
        // Breadth-first over edges from o.
        let mut reach: HashSet<&str> = HashSet::from([o.as_str()]);
        let mut queue = VecDeque::from([o.as_str()]);
        while let Some(e) = queue.pop_front() {
            for &n in next.get(e).into_iter().flatten() {
                if reach.insert(n) {
                    queue.push_back(n);
                }
            }
        }
        for d in &dests {
            let u_turn = ends.get(o.as_str()).map(|x| x.0) == ends.get(d.as_str()).map(|x| x.1);
            if !u_turn && reach.contains(d.as_str()) {
                keys.push((names[o.as_str()].clone(), names[d.as_str()].clone()));
            }
        }
    }
    let entering_lanes: usize = imp
        .net
        .edges
        .iter()
        .filter(|e| sets.fringe_in.iter().any(|s| s.contains(&e.id)))
        .map(|e| e.lanes.iter().filter(|l| l.passenger).count())
        .sum();
    let total = rules.total_veh_per_hour.unwrap_or(rules.veh_per_hour_per_entering_lane * entering_lanes as f64);
    let mut out = Vec::new();
    let mut dropped = Vec::new();
    let no_centre = sets.centre_in.is_empty() && sets.centre_out.is_empty();
    for g in &sets.groups {
        let main: HashSet<usize> = keys
            .iter()
            .enumerate()
            .filter(|(_, (o, d))| g.origins.contains(o.as_str()) && g.dests.contains(d.as_str()))
            .map(|(i, _)| i)
            .collect();
        if main.is_empty() {
            let centre_group = g.name.contains("Center");
            let why = if centre_group && no_centre && sets.centre_agents > 0 {
                format!(
                    "no centre: no road edge enters or leaves the junctions of the {} centre agent(s) from another \
                     junction (one program controls them and all their neighbours)",
                    sets.centre_agents
                )
            } else if centre_group && no_centre {
                format!(
                    "no centre: no agent lies within [import.demand] centre_fraction = {} of the farthest agent's \
                     distance from the centroid (agents equally far out, as in a 2x2 layout); centre_fraction = 1.0 \
                     takes every agent",
                    rules.centre_fraction
                )
            } else {
                format!(
                    "no routable pair ({} origin and {} destination edges, none joined by the lane connections)",
                    g.origins.len(),
                    g.dests.len()
                )
            };
            dropped.push((g.name.to_string(), why));
            continue;
        }
        let rest = keys.len() - main.len();
        // A group holding every pair of the key set (Uniform without a centre) has no
        // background to give the rest to: all of its total is its own.
        let (main_rate, background) = if rest == 0 {
            (total / main.len() as f64, 0.0)
        } else {
            (total * rules.main_share / main.len() as f64, total * (1.0 - rules.main_share) / rest as f64)
        };
        let pairs = keys
            .iter()
            .enumerate()
            .map(|(i, (o, d))| OdRate {
                origin: o.clone(),
                dest: d.clone(),
                veh_per_hour: if main.contains(&i) { main_rate } else { background },
            })
            .collect();
        out.push(with_profile(DemandGroup { name: g.name.to_string(), pairs, profile: Vec::new() }, &rules.profile));
    }
    if out.len() < MIN_GROUPS {
        let list: Vec<String> = dropped.iter().map(|(n, why)| format!("{n}: {why}")).collect();
        return Err(bad(format!(
            "only {} of the {} demand groups can be generated (at least {MIN_GROUPS} are needed); left out: {}. \
             Give the demand yourself with --demand-dir",
            out.len(),
            sets.groups.len(),
            list.join("; ")
        )));
    }
    let notes = if sets.boundary > 0 {
        vec![format!(
            "no dead ends or unsignalised border junctions: traffic enters and leaves at the {} junctions on the \
             network's boundary (its convex hull), signals included; [import.demand] origins and destinations \
             choose others",
            sets.boundary
        )]
    } else {
        Vec::new()
    };
    Ok(Generated { groups: out, dropped, notes })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hull_keeps_vertices_and_points_on_its_edges() {
        // A 3x3 lattice: the centre is inside, the eight others on the square's boundary.
        let lattice: Vec<(f64, f64)> = (0..9).map(|k| ((k % 3) as f64 * 100.0, (k / 3) as f64 * 100.0)).collect();
        let on = on_hull(&lattice);
        assert_eq!(on.iter().filter(|b| **b).count(), 8);
        assert!(!on[4]);
        // A triangle with a point 0.5 m inside its bottom side (kept) and one 5 m inside (not).
        let tri = [(0.0, 0.0), (100.0, 0.0), (0.0, 100.0), (50.0, 0.5), (50.0, 5.0)];
        assert_eq!(on_hull(&tri), [true, true, true, true, false]);
        // Fewer than three distinct points: all of them.
        assert_eq!(on_hull(&[(1.0, 1.0), (1.0, 1.0), (3.0, 3.0)]), [true, true, true]);
    }

    #[test]
    fn sectors_are_ninety_degrees_wide_and_inclusive() {
        assert!(in_sector(45.0, 0.0) && in_sector(45.0, 90.0));
        assert!(in_sector(350.0, 0.0) && in_sector(320.0, 0.0) && !in_sector(310.0, 0.0));
        assert!(in_sector(180.0, 135.0) && !in_sector(181.0, 135.0));
    }

    #[test]
    fn rules_are_checked() {
        assert!(DirectionalRules { main_share: 1.5, ..Default::default() }.check().is_err());
        assert!(DirectionalRules { total_veh_per_hour: Some(0.0), ..Default::default() }.check().is_err());
        assert!(DirectionalRules { veh_per_hour_per_entering_lane: f64::NAN, ..Default::default() }.check().is_err());
        assert!(DirectionalRules { centre_fraction: 0.0, ..Default::default() }.check().is_err());
        assert!(DirectionalRules::default().check().is_ok());
    }
}
