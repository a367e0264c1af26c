//! Trips between junctions and traffic assignment zones (`fromJunction`/`toJunction`, as
//! `randomTrips.py --junction-taz` writes them, and `fromTaz`/`toTaz`): SUMO routes such a
//! vehicle from whichever of the place's source edges to whichever of its sink edges is fastest
//! on the network. drmarl's demand is a rate per edge pair, so each pair of places becomes the
//! edge pair of the fastest route at free flow (length / speed limit, edge by edge, its first and
//! last edge included), found once on the empty network; ties go to the edges listed first.
//!
//! A junction's sources are the road edges for cars leaving it and its sinks those entering it
//! (SUMO's `--junction-taz`); a `<taz>`'s are its `edges`, or its `<tazSource>` / `<tazSink>`
//! children (weights only matter to od2trips, which picks an edge itself).
//! A position (`fromXY`, `fromLonLat`) is the road edge nearest to it ([`crate::geo`]), or,
//! under a configuration's `--mapmatch.junctions`, a junction at one end of that edge.
use quick_xml::events::Event;
use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::path::{Path, PathBuf};

use crate::geo::{parse_position, LaneMap, MAP_MATCH_M};
use crate::net_file::{attr, NetFile};
use crate::NetworkError;

/// One end of a trip as a route file gives it.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Place {
    Edge(String),
    Junction(String),
    Taz(String),
    /// `x,y` in the network's metres, as the file gives it.
    Position(String),
    /// `lon,lat` in degrees, as the file gives it.
    LonLat(String),
}

impl Place {
    /// The end `side` ("from" or "to") of a `<trip>`, `<vehicle>` or `<flow>`, in SUMO's
    /// precedence (checked with bare `sumo`): a position (x/y, else lon/lat) wins over an edge,
    /// and an edge over a junction or TAZ given beside it (od2trips writes both).
    pub fn of(e: &quick_xml::events::BytesStart, side: &str) -> Option<Place> {
        let get = |suffix: &str| attr(e, format!("{side}{suffix}").as_bytes());
        get("XY")
            .map(Place::Position)
            .or_else(|| get("LonLat").map(Place::LonLat))
            .or_else(|| get("").map(Place::Edge))
            .or_else(|| get("Junction").map(Place::Junction))
            .or_else(|| get("Taz").map(Place::Taz))
    }

    fn describe(&self) -> String {
        match self {
            Place::Edge(id) => format!("edge {id:?}"),
            Place::Junction(id) => format!("junction {id:?}"),
            Place::Taz(id) => format!("TAZ {id:?}"),
            Place::Position(xy) => format!("position {xy:?}"),
            Place::LonLat(ll) => format!("longitude,latitude {ll:?}"),
        }
    }
}

/// A `<taz>`: the edges a trip from it may start on and those a trip to it may end on.
#[derive(Debug, Clone, Default, PartialEq)]
struct Taz {
    sources: Vec<String>,
    sinks: Vec<String>,
}

/// The road graph for cars: per edge its free-flow time and the edges it continues onto.
struct Graph {
    index: HashMap<String, usize>,
    ids: Vec<String>,
    seconds: Vec<f64>,
    /// Per road, the roads it continues onto and the seconds between (through the junction).
    next: Vec<Vec<(usize, f64)>>,
    /// Per junction: road edges for cars leaving it, and entering it, in file order.
    leaving: HashMap<String, Vec<String>>,
    entering: HashMap<String, Vec<String>>,
    /// Per edge, the junctions it leaves and enters; per junction, its position.
    ends: Vec<(String, String)>,
    junction_xy: HashMap<String, [f64; 2]>,
}

/// A connection between two roads: (from, fromLane, to, toLane).
type Turn = (String, usize, String, usize);

/// SUMO's `--weights.minor-penalty` and `--weights.turnaround-penalty` (seconds), the
/// defaults its router adds for a minor link and for a turnaround.
const MINOR_PENALTY_S: f64 = 1.5;
const TURNAROUND_PENALTY_S: f64 = 5.0;

/// Per connection between two roads, the seconds SUMO's router adds between them: the time
/// through the junction's internal lanes (length over speed, along a split lane's parts too),
/// plus its penalties for a link without priority that no signal controls and for a
/// turnaround. Malformed entries count nothing (the network reader reports the file).
fn turn_seconds(net: &NetFile) -> HashMap<Turn, f64> {
    let internal: HashMap<&str, f64> =
        net.internal_lanes.iter().filter(|l| l.speed > 0.0).map(|l| (l.id.as_str(), l.length / l.speed)).collect();
    let mut onward: HashMap<String, &str> = HashMap::new();
    let mut roads: Vec<(Turn, Option<&str>, f64)> = Vec::new();
    for c in &net.connections {
        let via = c.via.as_deref();
        if c.from.starts_with(':') {
            if let Some(via) = via {
                onward.insert(format!("{}_{}", c.from, c.from_lane), via);
            }
            continue;
        }
        let priority = c.state.as_deref().is_some_and(|s| s.chars().next().is_some_and(|c| c.is_ascii_uppercase()));
        // linkIndex -1 is a link its signal does not control, as in SUMO.
        let mut penalty = 0.0;
        if c.tl.is_none() && !priority {
            penalty += MINOR_PENALTY_S;
        }
        if c.dir.as_deref() == Some("t") {
            penalty += TURNAROUND_PENALTY_S;
        }
        roads.push(((c.from.clone(), c.from_lane, c.to.clone(), c.to_lane), via, penalty));
    }
    roads
        .into_iter()
        .map(|(turn, via, penalty)| {
            let mut seconds = penalty;
            let mut lane = via;
            // A split internal lane has a few parts; the bound guards against a cycle.
            for _ in 0..8 {
                let Some(l) = lane else { break };
                seconds += internal.get(l).copied().unwrap_or(0.0);
                lane = onward.get(l).copied();
            }
            (turn, seconds)
        })
        .collect()
}

impl Graph {
    /// `turns`: the seconds SUMO's router adds between two roads ([`turn_seconds`]).
    fn new(net: &NetFile, turns: &HashMap<Turn, f64>) -> Graph {
        let roads: Vec<_> = net.edges.iter().filter(|e| e.passenger()).collect();
        let index: HashMap<String, usize> = roads.iter().enumerate().map(|(i, e)| (e.id.clone(), i)).collect();
        let seconds = roads
            .iter()
            .map(|e| {
                let cars = e.lanes.iter().filter(|l| l.passenger);
                let length = cars.clone().map(|l| l.length).fold(0.0, f64::max);
                let speed = cars.map(|l| l.speed).fold(0.0, f64::max);
                if speed > 0.0 {
                    length / speed
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let lane_ok = |edge: &str, lane: usize| {
            index.get(edge).is_some_and(|&i| roads[i].lanes.get(lane).is_some_and(|l| l.passenger))
        };
        // Per road its successors, each with the cheapest of the connections between them.
        let mut next: Vec<Vec<(usize, f64)>> = vec![Vec::new(); roads.len()];
        for c in &net.connections {
            if lane_ok(&c.from, c.from_lane) && lane_ok(&c.to, c.to_lane) {
                let (a, b) = (index[&c.from], index[&c.to]);
                let key = (c.from.clone(), c.from_lane, c.to.clone(), c.to_lane);
                let turn = turns.get(&key).copied().unwrap_or(0.0);
                match next[a].iter_mut().find(|(n, _)| *n == b) {
                    Some((_, t)) => *t = t.min(turn),
                    None => next[a].push((b, turn)),
                }
            }
        }
        let mut leaving: HashMap<String, Vec<String>> = HashMap::new();
        let mut entering: HashMap<String, Vec<String>> = HashMap::new();
        for e in &roads {
            leaving.entry(e.from.clone()).or_default().push(e.id.clone());
            entering.entry(e.to.clone()).or_default().push(e.id.clone());
        }
        let ends = roads.iter().map(|e| (e.from.clone(), e.to.clone())).collect();
        let junction_xy = net.junctions.iter().map(|j| (j.id.clone(), [j.x, j.y])).collect();
        Graph {
            ids: roads.iter().map(|e| e.id.clone()).collect(),
            index,
            seconds,
            next,
            leaving,
            entering,
            ends,
            junction_xy,
        }
    }

    /// The fastest (origin, destination) among `origins` × `destinations`, or `None` when no
    /// origin leads to any destination. Multi-source Dijkstra; ties keep the earlier-listed edge.
    fn fastest(&self, origins: &[usize], destinations: &[usize]) -> Option<(usize, usize)> {
        #[derive(PartialEq)]
        struct Item(f64, usize, usize); // (time so far, origin rank, edge)
        impl Eq for Item {}
        impl Ord for Item {
            fn cmp(&self, o: &Self) -> Ordering {
                // A min-heap on time, then on the origin's rank.
                o.0.total_cmp(&self.0).then(o.1.cmp(&self.1)).then(o.2.cmp(&self.2))
            }
        }
        impl PartialOrd for Item {
            fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
                Some(self.cmp(o))
            }
        }
        let mut best: Vec<Option<(f64, usize)>> = vec![None; self.ids.len()];
        let mut heap = BinaryHeap::new();
        for (rank, &o) in origins.iter().enumerate() {
            heap.push(Item(self.seconds[o], rank, o));
        }
        while let Some(Item(t, rank, e)) = heap.pop() {
            if best[e].is_some() {
                continue;
            }
            best[e] = Some((t, rank));
            for &(n, turn) in &self.next[e] {
                if best[n].is_none() {
                    heap.push(Item(t + turn + self.seconds[n], rank, n));
                }
            }
        }
        let mut found: Option<(f64, usize, usize)> = None;
        for &d in destinations {
            if let Some((t, rank)) = best[d] {
                if found.is_none_or(|f| t < f.0) {
                    found = Some((t, rank, d));
                }
            }
        }
        found.map(|(_, rank, d)| (origins[rank], d))
    }
}

/// The places trips may name: the network's junctions and road edges, and the TAZs of the
/// additional files read (and of the network file). The network is read when a trip first names
/// a junction or a TAZ.
pub struct Places {
    net_path: Option<PathBuf>,
    graph: Option<Graph>,
    /// The lanes' shapes, read when a trip first gives a position.
    lanes: Option<LaneMap>,
    tazs: HashMap<String, Taz>,
    /// Where each TAZ was defined, for messages.
    taz_files: Vec<PathBuf>,
    resolved: HashMap<(Place, Place), Option<(String, String)>>,
    /// How far from a lane a position may be (`--mapmatch.distance`).
    reach_m: f64,
    /// Whether a position stands for a junction (`--mapmatch.junctions`).
    match_junctions: bool,
}

impl Clone for Places {
    // The graph is rebuilt on demand rather than cloned: a clone reads more TAZs, then resolves.
    fn clone(&self) -> Self {
        Places {
            net_path: self.net_path.clone(),
            graph: None,
            lanes: None,
            tazs: self.tazs.clone(),
            taz_files: self.taz_files.clone(),
            resolved: HashMap::new(),
            reach_m: self.reach_m,
            match_junctions: self.match_junctions,
        }
    }
}

impl Places {
    /// The places of the network at `net_path`.
    pub fn of_network(net_path: &Path) -> Places {
        Places { net_path: Some(net_path.to_path_buf()), ..Places::without_network() }
    }

    /// No network: trips between junctions or TAZs are refused (parsing a route file alone).
    pub fn without_network() -> Places {
        Places {
            net_path: None,
            graph: None,
            lanes: None,
            tazs: HashMap::new(),
            taz_files: Vec::new(),
            resolved: HashMap::new(),
            reach_m: MAP_MATCH_M,
            match_junctions: false,
        }
    }

    /// How far from every car lane a position may lie before it has no edge (SUMO's
    /// `--mapmatch.distance`, which a configuration may set; [`MAP_MATCH_M`] otherwise).
    pub fn set_map_match_distance(&mut self, metres: f64) {
        self.reach_m = metres;
        self.resolved.clear();
    }

    /// Whether a position stands for a junction rather than an edge (SUMO's
    /// `--mapmatch.junctions`): of the two ends of the edge it maps to, the nearer one (the edge's
    /// end on a tie), then a trip from or to that junction.
    pub fn set_map_match_junctions(&mut self, on: bool) {
        self.match_junctions = on;
        self.resolved.clear();
    }

    /// Adds the `<taz>` elements of a SUMO XML file (an additional file, a network).
    pub fn read_tazs(&mut self, path: &Path) -> Result<(), NetworkError> {
        let text = crate::net_file::read_text(path).map_err(|e| NetworkError::Demand {
            path: path.to_path_buf(),
            line: 0,
            msg: e.msg,
        })?;
        self.add_tazs(&text, path)
    }

    pub(crate) fn add_tazs(&mut self, text: &str, path: &Path) -> Result<(), NetworkError> {
        let bad = |msg: String| NetworkError::Demand { path: path.to_path_buf(), line: 0, msg };
        let mut reader = quick_xml::Reader::from_str(text);
        let mut open: Option<(String, Taz)> = None;
        let mut found = false;
        loop {
            let (e, empty) = match reader.read_event().map_err(|e| bad(format!("malformed XML: {e}")))? {
                Event::Eof => break,
                Event::Start(e) => (e, false),
                Event::Empty(e) => (e, true),
                Event::End(end) if end.name().as_ref() == b"taz" => {
                    if let Some((id, taz)) = open.take() {
                        self.tazs.insert(id, taz);
                    }
                    continue;
                }
                _ => continue,
            };
            match e.name().as_ref() {
                b"taz" => {
                    let id = attr(&e, b"id").ok_or_else(|| bad("<taz> without an id attribute".into()))?;
                    let edges: Vec<String> =
                        attr(&e, b"edges").unwrap_or_default().split_whitespace().map(str::to_string).collect();
                    let taz = Taz { sources: edges.clone(), sinks: edges };
                    found = true;
                    if empty {
                        self.tazs.insert(id, taz);
                    } else {
                        open = Some((id, taz));
                    }
                }
                tag @ (b"tazSource" | b"tazSink") => {
                    let Some((id, taz)) = open.as_mut() else { continue };
                    let edge = attr(&e, b"id").ok_or_else(|| bad(format!("<taz> {id:?}: an edge without an id")))?;
                    let list = if tag == b"tazSource" { &mut taz.sources } else { &mut taz.sinks };
                    if !list.contains(&edge) {
                        list.push(edge);
                    }
                }
                _ => {}
            }
        }
        if found {
            self.taz_files.push(path.to_path_buf());
        }
        Ok(())
    }

    /// Reads the network file once for what is asked and not built yet: the graph (with the
    /// TAZs the network file holds) and, when `lanes`, the lanes for placing positions (a trip
    /// between positions needs both, so they come from one read).
    fn load(&mut self, lanes: bool) -> Result<(), String> {
        let want_lanes = lanes && self.lanes.is_none();
        if self.graph.is_some() && !want_lanes {
            return Ok(());
        }
        let Some(path) = self.net_path.clone() else {
            return Err("a trip between junctions, TAZs or positions needs the network; give the route file \
                        with --demand-dir beside a network"
                .into());
        };
        let text = crate::net_file::read_text(&path).map_err(|e| e.to_string())?;
        if self.graph.is_none() {
            let net = NetFile::parse(&text, &path).map_err(|e| e.to_string())?;
            // A TAZ an additional file defines wins over the network's of the same id (read later
            // by SUMO).
            let mut own = Places::without_network();
            own.add_tazs(&text, &path).map_err(|e| e.to_string())?;
            for (id, taz) in own.tazs {
                self.tazs.entry(id).or_insert(taz);
            }
            self.taz_files.extend(own.taz_files);
            self.graph = Some(Graph::new(&net, &turn_seconds(&net)));
        }
        if want_lanes {
            self.lanes = Some(LaneMap::parse(&text).map_err(|e| format!("{}: {e}", path.display()))?);
        }
        Ok(())
    }

    /// The network's graph, read on first use.
    fn graph(&mut self) -> Result<&Graph, String> {
        self.load(false)?;
        Ok(self.graph.as_ref().expect("just built"))
    }

    /// The network's lanes for placing positions, read on first use.
    fn lanes(&mut self) -> Result<&LaneMap, String> {
        self.load(true)?;
        Ok(self.lanes.as_ref().expect("just read"))
    }

    /// The road edge nearest to a position, as SUMO maps it ([`crate::geo`]), and the position
    /// in the network's metres. `text` is the position `place` gives, in degrees when `geo`.
    fn edge_at(&mut self, place: &Place, text: &str, geo: bool, origin: bool) -> Result<(String, [f64; 2]), String> {
        let what = if geo { "longitude,latitude" } else { "x,y" };
        let point = parse_position(text, origin).ok_or_else(|| format!("{text:?} is not a position {what}"))?;
        let reach = self.reach_m;
        let lanes = self.lanes()?;
        let xy = if geo { lanes.to_xy(point)? } else { point };
        match lanes.nearest_edge(xy, reach) {
            Some((edge, _)) => Ok((edge.to_string(), xy)),
            None => Err(format!(
                "no lane for cars within {reach} m (--mapmatch.distance) of {} (x,y {:.2},{:.2}), as SUMO would \
                 refuse it",
                place.describe(),
                xy[0],
                xy[1]
            )),
        }
    }

    /// Of the junctions road `edge` leaves and enters, the one nearer to `xy` (the one it
    /// enters on a tie), as SUMO maps a position to a junction; the other one when no road for
    /// cars leaves the nearer (for an `origin`) or enters it (checked with bare `sumo`).
    fn nearer_end(&mut self, edge: &str, xy: [f64; 2], origin: bool) -> Result<String, String> {
        let g = self.graph()?;
        let i = *g.index.get(edge).ok_or_else(|| format!("edge {edge:?} is no road for cars in the network"))?;
        let (from, to) = &g.ends[i];
        let squared =
            |j: &str| g.junction_xy.get(j).map_or(f64::INFINITY, |p| (p[0] - xy[0]).powi(2) + (p[1] - xy[1]).powi(2));
        let (near, far) = if squared(from) < squared(to) { (from, to) } else { (to, from) };
        let roads = if origin { &g.leaving } else { &g.entering };
        Ok(if roads.contains_key(near) { near.clone() } else { far.clone() })
    }

    /// The edges a trip may start on (`origin`) or end on at `place`, as graph indices.
    fn edges(&mut self, place: &Place, origin: bool) -> Result<Vec<usize>, String> {
        let list = match place {
            Place::Edge(id) => vec![id.clone()],
            Place::Position(t) | Place::LonLat(t) => {
                let (edge, xy) = self.edge_at(place, t, matches!(place, Place::LonLat(_)), origin)?;
                if !self.match_junctions {
                    vec![edge]
                } else {
                    let junction = self.nearer_end(&edge, xy, origin)?;
                    return self.edges(&Place::Junction(junction), origin);
                }
            }
            Place::Junction(id) => {
                let g = self.graph()?;
                let (map, way) = if origin { (&g.leaving, "leaving") } else { (&g.entering, "entering") };
                match map.get(id) {
                    Some(list) => list.clone(),
                    None if g.leaving.contains_key(id) || g.entering.contains_key(id) => {
                        return Err(format!("junction {id:?} has no road for cars {way} it"))
                    }
                    None => return Err(format!("{id:?} is no junction with roads for cars in the network")),
                }
            }
            Place::Taz(id) => {
                self.graph()?;
                let Some(taz) = self.tazs.get(id) else {
                    let files: Vec<String> = self.taz_files.iter().map(|p| p.display().to_string()).collect();
                    let looked = if files.is_empty() {
                        "no file read defines a TAZ (put the TAZ file, named *.taz.xml or *.add.xml, beside the route files)".to_string()
                    } else {
                        format!("the TAZs come from {}", files.join(", "))
                    };
                    return Err(format!("TAZ {id:?} is not defined: {looked}"));
                };
                let list = if origin { taz.sources.clone() } else { taz.sinks.clone() };
                if list.is_empty() {
                    let what = if origin { "source" } else { "sink" };
                    return Err(format!("TAZ {id:?} has no {what} edge"));
                }
                list
            }
        };
        let g = self.graph()?;
        list.iter()
            .map(|e| {
                g.index.get(e).copied().ok_or_else(|| {
                    format!("{} names edge {e:?}, which is no road for cars in the network", place.describe())
                })
            })
            .collect()
    }

    /// The edge pair a trip from `from` to `to` drives, or `None` when no road for cars connects
    /// them (SUMO would not insert it).
    pub fn resolve(&mut self, from: &Place, to: &Place) -> Result<Option<(String, String)>, String> {
        if let (Place::Edge(o), Place::Edge(d)) = (from, to) {
            return Ok(Some((o.clone(), d.clone())));
        }
        let key = (from.clone(), to.clone());
        if let Some(found) = self.resolved.get(&key) {
            return Ok(found.clone());
        }
        let origins = self.edges(from, true)?;
        let destinations = self.edges(to, false)?;
        let g = self.graph()?;
        let found = g.fastest(&origins, &destinations).map(|(o, d)| (g.ids[o].clone(), g.ids[d].clone()));
        self.resolved.insert(key, found.clone());
        Ok(found)
    }
}

/// Junction w has two roads out: `w_a` (100 m at 10 m/s, 10 s) and `w_b` (100 m at 20 m/s,
/// 5 s); both lead to e, over `a_e` (100 m at 10 m/s, 10 s) and `b_e` (300 m at 10 m/s, 30 s).
/// From w to e: via a 10 + 10 = 20 s, via b 5 + 30 = 35 s, so w_a then a_e, though w_b is
/// the faster first edge. `x_w` leaves dead end x; `e_w` is a bus lane.
#[cfg(test)]
pub(crate) const TEST_NET: &str = r#"<net>
  <junction id="w" type="priority" x="0" y="0"/><junction id="a" type="priority" x="1" y="1"/>
  <junction id="b" type="priority" x="1" y="-1"/><junction id="e" type="priority" x="2" y="0"/>
  <junction id="x" type="dead_end" x="-1" y="0"/>
  <edge id="x_w" from="x" to="w"><lane id="x_w_0" index="0" speed="10" length="50"/></edge>
  <edge id="w_a" from="w" to="a"><lane id="w_a_0" index="0" speed="10" length="100"/></edge>
  <edge id="w_b" from="w" to="b"><lane id="w_b_0" index="0" speed="20" length="100"/></edge>
  <edge id="a_e" from="a" to="e"><lane id="a_e_0" index="0" speed="10" length="100"/></edge>
  <edge id="b_e" from="b" to="e"><lane id="b_e_0" index="0" speed="10" length="300"/></edge>
  <edge id="e_w" from="e" to="w"><lane id="e_w_0" index="0" allow="bus" speed="10" length="200"/></edge>
  <connection from="x_w" to="w_a" fromLane="0" toLane="0"/><connection from="x_w" to="w_b" fromLane="0" toLane="0"/>
  <connection from="w_a" to="a_e" fromLane="0" toLane="0"/><connection from="w_b" to="b_e" fromLane="0" toLane="0"/>
  <connection from="a_e" to="e_w" fromLane="0" toLane="0"/>
  <taz id="net_taz" edges="b_e"/>
</net>"#;

#[cfg(test)]
mod tests {
    use super::*;

    fn places(dir: &tempfile::TempDir, tazs: &str) -> Places {
        let net = dir.path().join("n.net.xml");
        std::fs::write(&net, TEST_NET).unwrap();
        let mut p = Places::of_network(&net);
        let add = dir.path().join("zones.taz.xml");
        std::fs::write(&add, tazs).unwrap();
        p.read_tazs(&add).unwrap();
        p
    }

    fn pair(o: &str, d: &str) -> Option<(String, String)> {
        Some((o.into(), d.into()))
    }

    #[test]
    fn a_junction_trip_takes_the_fastest_route_not_the_fastest_first_edge() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = places(&dir, "<additional/>");
        let (w, e) = (Place::Junction("w".into()), Place::Junction("e".into()));
        assert_eq!(p.resolve(&w, &e).unwrap(), pair("w_a", "a_e"));
        // From x the origin is its one road, x_w, then the same choice.
        assert_eq!(p.resolve(&Place::Junction("x".into()), &e).unwrap(), pair("x_w", "a_e"));
        // Mixed ends: an edge to a junction.
        assert_eq!(p.resolve(&Place::Edge("w_b".into()), &e).unwrap(), pair("w_b", "b_e"));
        // Nothing leads on from b_e for cars (e_w is a bus lane): no pair back to w.
        assert_eq!(p.resolve(&Place::Edge("b_e".into()), &w).unwrap(), None);
    }

    #[test]
    fn the_time_through_a_junction_and_the_router_s_penalties_count() {
        // Through a, 20 s of roads; through b, 35 s. A 200 m internal lane at 10 m/s at a (20 s)
        // makes a's way 40 s: b's wins. A minor link at b (1.5 s) and b's own 100 m inside
        // (10 s) make b's 46.5 s: a's wins again.
        let with = |connections: &str, internal: &str| {
            let net = TEST_NET
                .replace(
                    r#"<connection from="w_a" to="a_e" fromLane="0" toLane="0"/><connection from="w_b" to="b_e" fromLane="0" toLane="0"/>"#,
                    connections,
                )
                .replace("</net>", &format!("{internal}</net>"));
            assert_ne!(net, TEST_NET.replace("</net>", &format!("{internal}</net>")), "the connections were replaced");
            let dir = tempfile::tempdir().unwrap();
            std::fs::write(dir.path().join("n.net.xml"), net).unwrap();
            let mut p = Places::of_network(&dir.path().join("n.net.xml"));
            p.resolve(&Place::Junction("w".into()), &Place::Junction("e".into())).unwrap()
        };
        let turns = |text: &str| -> Vec<f64> {
            turn_seconds(&NetFile::parse(text, Path::new("t.net.xml")).unwrap()).values().copied().collect()
        };
        let slow_a =
            r#"<edge id=":a_0" function="internal"><lane id=":a_0_0" index="0" speed="10" length="200"/></edge>"#;
        let slow_b =
            r#"<edge id=":b_0" function="internal"><lane id=":b_0_0" index="0" speed="10" length="100"/></edge>"#;
        let major_a = r#"<connection from="w_a" to="a_e" fromLane="0" toLane="0" via=":a_0_0" state="M"/>"#;
        assert_eq!(
            with(&format!(r#"{major_a}<connection from="w_b" to="b_e" fromLane="0" toLane="0" state="M"/>"#), slow_a),
            pair("w_b", "b_e")
        );
        let minor_b = r#"<connection from="w_b" to="b_e" fromLane="0" toLane="0" via=":b_0_0" state="m"/>"#;
        assert_eq!(with(&format!("{major_a}{minor_b}"), &format!("{slow_a}{slow_b}")), pair("w_a", "a_e"));
        // The same minor link under a signal pays no penalty: 45 s, under a's 40 s still.
        let signal_b = minor_b.replace("state=\"m\"", "state=\"o\" tl=\"b\" linkIndex=\"0\"");
        assert_eq!(with(&format!("{major_a}{signal_b}"), &format!("{slow_a}{slow_b}")), pair("w_a", "a_e"));
        assert_eq!(turns(&format!("<net>{slow_b}{signal_b}</net>")), [10.0]);
        assert_eq!(turns(&format!("<net>{slow_b}{minor_b}</net>")), [11.5]);
        let turnaround = minor_b.replace("state=\"m\"", "state=\"M\" dir=\"t\"");
        assert_eq!(turns(&format!("<net>{slow_b}{turnaround}</net>")), [15.0]);
    }

    #[test]
    fn a_taz_trip_starts_on_its_sources_and_ends_on_its_sinks() {
        let dir = tempfile::tempdir().unwrap();
        let tazs = r#"<additional>
  <taz id="west"><tazSource id="w_b" weight="0.9"/><tazSource id="w_a" weight="0.1"/><tazSink id="x_w" weight="1"/></taz>
  <taz id="east" edges="b_e a_e"/>
</additional>"#;
        let mut p = places(&dir, tazs);
        let (west, east) = (Place::Taz("west".into()), Place::Taz("east".into()));
        assert_eq!(p.resolve(&west, &east).unwrap(), pair("w_a", "a_e"));
        // The network file's own TAZ: its one edge both starts and ends trips.
        assert_eq!(p.resolve(&Place::Taz("net_taz".into()), &east).unwrap(), pair("b_e", "b_e"));
    }

    #[test]
    fn unknown_places_and_edges_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = places(&dir, r#"<additional><taz id="bad" edges="nowhere"/><taz id="empty"/></additional>"#);
        let e = Place::Junction("e".into());
        let err = |p: &mut Places, from: &str| p.resolve(&Place::Taz(from.into()), &e).unwrap_err();
        assert!(err(&mut p, "bad").contains("TAZ \"bad\" names edge \"nowhere\""), "{}", err(&mut p, "bad"));
        assert!(err(&mut p, "empty").contains("TAZ \"empty\" has no source edge"));
        let unknown = err(&mut p, "mars");
        assert!(unknown.contains("TAZ \"mars\" is not defined") && unknown.contains("zones.taz.xml"), "{unknown}");
        let j = p.resolve(&Place::Junction("q".into()), &e).unwrap_err();
        assert!(j.contains("\"q\" is no junction"), "{j}");
        // x is a dead end that roads leave and none enter; no road for cars leaves e.
        let sink = p.resolve(&Place::Junction("w".into()), &Place::Junction("x".into())).unwrap_err();
        assert!(sink.contains("junction \"x\" has no road for cars entering it"), "{sink}");
        let source = p.resolve(&e, &Place::Junction("w".into())).unwrap_err();
        assert!(source.contains("junction \"e\" has no road for cars leaving it"), "{source}");
        let none = Places::without_network().resolve(&e, &e).unwrap_err();
        assert!(none.contains("needs the network"), "{none}");
    }
}
