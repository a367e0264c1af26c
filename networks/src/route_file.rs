//! Demand groups from SUMO route files: `<vehicle>`s (with a route), `<trip>`s (from/to) and
//! `<flow>`s (from/to or a route; vehsPerHour, period, number or probability over begin..end,
//! ended by SUMO's rules), on a route, a route distribution (split by its probabilities) or
//! from/to edges (or junctions, TAZs and positions, [`crate::places`]), read as origin–destination rates
//! per 600 s window, so a file's time profile (a peak inside the hour) survives, from the
//! window of its first departure (or a configuration's `<begin>`).
//! The host routes every vehicle itself between the origin and destination edges; a file's own
//! routes, via points and vehicle types are not kept, except that vehicles of a class that does
//! not drive among cars (bicycles, trams…) are left out, and counted.
use quick_xml::events::Event;
use std::collections::HashMap;
use std::path::Path;

use crate::demand::{EdgeName, MAX_GROUP_VEH_PER_HOUR, MAX_PAIR_VEH_PER_HOUR};
use crate::places::Place;
pub use crate::places::Places;
use crate::{DemandGroup, NetworkError, OdRate};

/// Seconds per demand window (the host's window).
pub const WINDOW_S: f64 = 600.0;

/// The most windows a route file may span (a week).
const MAX_WINDOWS: usize = 7 * 24 * 6;

/// The part of a file's time that SUMO simulates: a configuration's `<begin>` and `<end>`.
/// Vehicles departing before the begin or at the end and after it are never inserted.
#[derive(Debug, Clone, Copy, Default)]
struct SimSpan {
    begin: Option<f64>,
    end: Option<f64>,
}

/// Counts of vehicles per (pair, window); windows count from the span's begin (else 0 s).
#[derive(Default)]
struct Counts {
    index: HashMap<(String, String), usize>,
    pairs: Vec<(String, String)>,
    /// `per_window[w][p]`: vehicles of pair p departing in window w (fractional for flows).
    per_window: Vec<Vec<f64>>,
    span: SimSpan,
    /// Vehicles departing outside the span: before its begin, and at its end or after.
    before_begin: f64,
    after_end: f64,
}

impl Counts {
    fn add(&mut self, origin: &str, dest: &str, from_s: f64, to_s: f64, vehicles: f64) -> Result<(), String> {
        // No cars (a bicycle flow, a vehicle left out): no pair, whose route would be looked for.
        if vehicles <= 0.0 {
            return Ok(());
        }
        let (begin, end) = (self.span.begin.unwrap_or(0.0), self.span.end.unwrap_or(f64::INFINITY));
        let (from_s, to_s, vehicles) = if to_s <= from_s {
            if from_s < begin {
                self.before_begin += vehicles;
                return Ok(());
            }
            if from_s >= end {
                self.after_end += vehicles;
                return Ok(());
            }
            (from_s - begin, from_s - begin, vehicles)
        } else {
            // A flow's vehicles outside the span are cut off, evenly spread as they are.
            let rate = vehicles / (to_s - from_s);
            self.before_begin += rate * (begin - from_s).clamp(0.0, to_s - from_s);
            self.after_end += rate * (to_s - end).clamp(0.0, to_s - from_s);
            let (a, b) = (from_s.max(begin), to_s.min(end));
            if b <= a {
                return Ok(());
            }
            (a - begin, b - begin, rate * (b - a))
        };
        let key = (origin.to_string(), dest.to_string());
        let p = match self.index.get(&key) {
            Some(&p) => p,
            None => {
                self.pairs.push(key.clone());
                self.index.insert(key, self.pairs.len() - 1);
                self.pairs.len() - 1
            }
        };
        if to_s <= from_s {
            // One departure time.
            let w = (from_s / WINDOW_S).floor() as usize;
            self.bump(w, p, vehicles)?;
            return Ok(());
        }
        // Spread evenly over [from, to) by overlap with each window.
        let rate = vehicles / (to_s - from_s);
        let mut w = (from_s / WINDOW_S).floor() as usize;
        while (w as f64) * WINDOW_S < to_s {
            let (a, b) = ((w as f64 * WINDOW_S).max(from_s), ((w + 1) as f64 * WINDOW_S).min(to_s));
            if b > a {
                self.bump(w, p, rate * (b - a))?;
            }
            w += 1;
        }
        Ok(())
    }

    fn bump(&mut self, w: usize, p: usize, v: f64) -> Result<(), String> {
        if w >= MAX_WINDOWS {
            return Err(format!("departures after {} s (a week) are not supported", MAX_WINDOWS as f64 * WINDOW_S));
        }
        if self.per_window.len() <= w {
            self.per_window.resize(w + 1, Vec::new());
        }
        let row = &mut self.per_window[w];
        if row.len() <= p {
            row.resize(p + 1, 0.0);
        }
        row[p] += v;
        Ok(())
    }
}

fn attr(e: &quick_xml::events::BytesStart, name: &str) -> Option<String> {
    crate::net_file::attr(e, name.as_bytes())
}

/// Why a vehicle without a route or from/to edges is refused.
const NO_ROUTE: &str = "has neither a route nor from/to edges, nor stops";

/// A day: SUMO's end for a flow that gives neither `end` nor a `number` to stop at.
const FLOW_DEFAULT_S: f64 = 24.0 * 3600.0;

/// A `<flow>`'s end and its vehicles by SUMO's rules: one of `vehsPerHour` (or `perHour`),
/// `period` (`exp(rate)`: Poisson), `probability` gives its rate; with a rate, `end` or `number`
/// (not both) says when it stops; `number` alone spreads that many vehicles over begin..end; an
/// end given by neither is its `<interval>`'s end (`default_end`), else begin + 24 h, as in
/// SUMO. Means, not draws: the host samples its own arrivals from the rates.
fn flow_span(e: &quick_xml::events::BytesStart, begin: f64, default_end: Option<f64>) -> Result<(f64, f64), String> {
    let parse = |name: &str, v: &str| -> Result<f64, String> {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && *x >= 0.0)
            .ok_or_else(|| format!("<flow> {name} = {v:?} is not a non-negative number"))
    };
    let given: Vec<(&str, String)> =
        ["vehsPerHour", "perHour", "period", "probability"].iter().filter_map(|&a| Some((a, attr(e, a)?))).collect();
    if let [(a, _), (b, _), ..] = given.as_slice() {
        return Err(format!("<flow> gives both {a} and {b}; SUMO takes one of them"));
    }
    // Vehicles per second.
    let rate = match given.first() {
        None => None,
        Some((name @ ("vehsPerHour" | "perHour"), v)) => Some(parse(name, v)? / 3600.0),
        Some(("period", v)) if v.trim_start().starts_with("exp(") => {
            Some(parse("period", v.trim().trim_start_matches("exp(").trim_end_matches(')'))?)
        }
        Some(("period", v)) => match parse("period", v)? {
            p if p > 0.0 => Some(1.0 / p),
            _ => return Err("<flow> period must be positive".into()),
        },
        Some((_, v)) => match parse("probability", v)? {
            p if p <= 1.0 => Some(p),
            p => return Err(format!("<flow> probability = {p} is above 1 (a chance per second)")),
        },
    };
    let number = attr(e, "number").map(|v| parse("number", &v)).transpose()?;
    let end = match attr(e, "end") {
        Some(v) => {
            Some(clock_seconds(&v).ok_or_else(|| format!("<flow> end = {v:?} is not a time in seconds or h:m:s"))?)
        }
        None => None,
    };
    match (rate, number, end) {
        (Some(_), Some(_), Some(_)) => {
            Err("<flow> gives a rate, an end and a number; SUMO takes the rate with one of end and number".into())
        }
        (Some(r), None, end) => {
            let end = end.or(default_end).unwrap_or(begin + FLOW_DEFAULT_S);
            Ok((end, r * (end - begin).max(0.0)))
        }
        (Some(r), Some(k), None) if k > 0.0 && r <= 0.0 && default_end.is_none() => {
            Err(format!("<flow> asks for {k} vehicles at a rate of 0, so it never ends"))
        }
        // Stopped by its number, or by the end of its <interval> if that comes first.
        (Some(r), Some(k), None) => {
            let natural = if k > 0.0 && r > 0.0 { begin + k / r } else { f64::INFINITY };
            match default_end {
                Some(d) if d < natural => Ok((d, r * (d - begin).max(0.0))),
                _ if k == 0.0 => Ok((begin, 0.0)),
                _ => Ok((natural, k)),
            }
        }
        (None, Some(k), end) => Ok((end.or(default_end).unwrap_or(begin + FLOW_DEFAULT_S), k)),
        (None, None, _) => Err("<flow> needs vehsPerHour, period, number or probability".into()),
    }
}

/// A route file's text; its errors name the file.
fn read_route_text(path: &Path) -> Result<String, NetworkError> {
    crate::net_file::read_text(path).map_err(|e| NetworkError::Demand { path: path.to_path_buf(), line: 0, msg: e.msg })
}

/// Reads a route file as a demand group named after the file (`peak.rou.xml` → `peak`), with
/// what it leaves out; `types` are the vehicle types defined outside it (additional files), and
/// `places` the network's junctions and the TAZs defined outside it.
pub fn read(path: &Path, types: &VehicleTypes, places: &mut Places) -> Result<(DemandGroup, LeftOut), NetworkError> {
    let (mut g, mut left) = parse_typed(&read_route_text(path)?, path, types, places)?;
    // Published scenarios keep clock times (a morning peak from 07:00): an episode starts where
    // the file's demand does.
    let start = first_busy_window(&g);
    drop_windows(&mut g, start);
    left.starts_at_s = start as f64 * WINDOW_S;
    Ok((g, left))
}

/// Reads the route files a SUMO configuration names (`<route-files value="a.rou.xml,b.rou.xml"/>`,
/// relative to the configuration's folder) as one group named after the configuration; its
/// additional files add vehicle types and TAZs to `places`'.
pub fn read_sumocfg(path: &Path, places: &Places) -> Result<(DemandGroup, LeftOut), NetworkError> {
    let bad = |msg: String| NetworkError::Demand { path: path.to_path_buf(), line: 0, msg };
    let options = sumocfg_options(path)?;
    // SUMO loads the additional files first and the route files in order, each seeing the
    // vehicle types defined before it.
    let mut types = VehicleTypes::builtin();
    let mut places = places.clone();
    if let Some(v) = options.get("mapmatch.distance") {
        match v.trim().parse::<f64>() {
            Ok(m) if m.is_finite() && m >= 0.0 => places.set_map_match_distance(m),
            _ => return Err(bad(format!("<mapmatch.distance value={v:?}> is not a distance in metres"))),
        }
    }
    if let Some(v) = options.get("mapmatch.junctions") {
        match sumo_bool(v) {
            Some(on) => places.set_map_match_junctions(on),
            None => return Err(bad(format!("<mapmatch.junctions value={v:?}> is not true or false"))),
        }
    }
    // Each file is read once, for its types, its TAZs and, below, its vehicles.
    let additional = additional_texts(path, &options)?;
    for (f, text) in &additional {
        types.add_from(text, f)?;
        places.add_tazs(text, f)?;
    }
    // The simulation runs from the configuration's <begin> (else where the demand starts) to its
    // <end> (SUMO's -1, its default: until the demand ends).
    let time = |name: &str| -> Result<Option<f64>, NetworkError> {
        match options.get(name) {
            None => Ok(None),
            Some(v) if name == "end" && v.trim().parse::<f64>().is_ok_and(|t| t < 0.0) => Ok(None),
            Some(v) => clock_seconds(v)
                .map(Some)
                .ok_or_else(|| bad(format!("<{name} value={v:?}> is not a time (seconds, or h:m:s)"))),
        }
    };
    let span = SimSpan { begin: time("begin")?, end: time("end")? };
    if let SimSpan { begin: Some(b), end: Some(e) } = span {
        if e <= b {
            return Err(bad(format!("its <end> ({e} s) is not after its <begin> ({b} s)")));
        }
    }
    let mut named = NamedRoutes::default();
    let read = source_files(path, &options, &additional)?
        .iter()
        .map(|f| {
            // An additional file's text is the one read above; a route file is read here.
            let text = match additional.iter().find(|(a, _)| a == f) {
                Some((_, text)) => std::borrow::Cow::Borrowed(text.as_str()),
                None => std::borrow::Cow::Owned(read_route_text(f)?),
            };
            parse_with(&text, f, &mut types, &mut places, &mut named, span)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let (groups, left): (Vec<DemandGroup>, Vec<LeftOut>) = read.into_iter().unzip();
    let mut g = merge(&groups);
    g.name = group_name(path).unwrap_or_else(|| "routes".into());
    let mut classes: Vec<String> = left.iter().flat_map(|l| l.classes.clone()).collect();
    classes.sort();
    classes.dedup();
    let mut left = LeftOut {
        vehicles: left.iter().map(|l| l.vehicles).sum(),
        classes,
        by_stops: left.iter().map(|l| l.by_stops).sum(),
        unconnected: left.iter().map(|l| l.unconnected).sum(),
        triggered: left.iter().map(|l| l.triggered).sum(),
        before_begin: left.iter().map(|l| l.before_begin).sum(),
        after_end: left.iter().map(|l| l.after_end).sum(),
        starts_at_s: 0.0,
    };
    require_cars(&g, &left, path)?;
    // Windows count from the begin, where t = 0 of an episode is, as SUMO's first second.
    let start = if span.begin.is_some() { 0 } else { first_busy_window(&g) };
    drop_windows(&mut g, start);
    left.starts_at_s = span.begin.unwrap_or(start as f64 * WINDOW_S);
    if let Some(end) = span.end {
        end_at(&mut g, end - left.starts_at_s);
    }
    Ok((g, left))
}

/// A boolean option's value as SUMO reads it.
fn sumo_bool(v: &str) -> Option<bool> {
    match v.trim().to_ascii_lowercase().as_str() {
        "true" | "1" | "yes" | "on" | "x" | "t" => Some(true),
        "false" | "0" | "no" | "off" | "-" | "f" => Some(false),
        _ => None,
    }
}

/// Whether an XML text is a route file (its root is `<routes>`) or holds what one holds:
/// SUMO reads vehicles, flows, trips and routes from an `<additional>` file as from a route file.
fn holds_routes(text: &str) -> bool {
    holds(text, true, &[b"vehicle", b"flow", b"trip", b"route", b"routeDistribution"])
}

/// Whether a file (an additional file) defines vehicles: a `<vehicle>`, `<flow>` or `<trip>`.
pub fn holds_vehicles(path: &Path) -> Result<bool, NetworkError> {
    Ok(holds(&read_route_text(path)?, false, &[b"vehicle", b"flow", b"trip"]))
}

/// Whether the text has an element named one of `names` (or, when `routes_root`, a `<routes>`
/// root). A malformed text answers yes: the route reader reports it, with its line.
fn holds(text: &str, routes_root: bool, names: &[&[u8]]) -> bool {
    let mut reader = quick_xml::Reader::from_str(text);
    let mut root = true;
    loop {
        match reader.read_event() {
            Ok(Event::Start(e) | Event::Empty(e)) => {
                let name = e.name();
                if (root && routes_root && name.as_ref() == b"routes") || names.contains(&name.as_ref()) {
                    return true;
                }
                root = false;
            }
            Err(_) => return true,
            Ok(Event::Eof) => return false,
            Ok(_) => {}
        }
    }
}

/// The files of a SUMO configuration that hold its vehicles, in SUMO's loading order: the
/// additional files that hold vehicles or routes (SUMO loads them from any additional file), then
/// its route files; relative to its folder.
pub fn sumocfg_route_files(path: &Path) -> Result<Vec<std::path::PathBuf>, NetworkError> {
    sumocfg_sources(path, &sumocfg_options(path)?)
}

fn sumocfg_sources(path: &Path, options: &HashMap<String, String>) -> Result<Vec<std::path::PathBuf>, NetworkError> {
    source_files(path, options, &additional_texts(path, options)?)
}

/// [`sumocfg_route_files`] of a configuration whose additional files (`additional`, with their
/// texts) are read already.
fn source_files(
    path: &Path,
    options: &HashMap<String, String>,
    additional: &[(std::path::PathBuf, String)],
) -> Result<Vec<std::path::PathBuf>, NetworkError> {
    let mut files: Vec<std::path::PathBuf> =
        additional.iter().filter(|(_, text)| holds_routes(text)).map(|(f, _)| f.clone()).collect();
    files.extend(sumocfg_files(path, options, "route-files"));
    if files.is_empty() {
        let msg = "names no <route-files> (nor an additional file with vehicles or routes)".into();
        return Err(NetworkError::Demand { path: path.to_path_buf(), line: 0, msg });
    }
    Ok(files)
}

/// A configuration's additional files that exist, each with its text.
fn additional_texts(
    path: &Path,
    options: &HashMap<String, String>,
) -> Result<Vec<(std::path::PathBuf, String)>, NetworkError> {
    let files = sumocfg_files(path, options, "additional-files").into_iter().filter(|f| f.exists());
    files.map(|f| read_route_text(&f).map(|text| (f, text))).collect()
}

/// The additional files a SUMO configuration names, in its order, relative to its folder.
pub fn sumocfg_additional_files(path: &Path) -> Result<Vec<std::path::PathBuf>, NetworkError> {
    Ok(sumocfg_files(path, &sumocfg_options(path)?, "additional-files"))
}

/// The network file a SUMO configuration names (`<net-file value="…"/>`, relative to its folder).
pub fn sumocfg_net_file(path: &Path) -> Result<std::path::PathBuf, NetworkError> {
    let bad = |msg: String| NetworkError::Demand { path: path.to_path_buf(), line: 0, msg };
    let mut files = sumocfg_files(path, &sumocfg_options(path)?, "net-file");
    match files.len() {
        1 => Ok(files.remove(0)),
        0 => Err(bad("names no <net-file>".into())),
        _ => Err(bad("names more than one <net-file>".into())),
    }
}

/// The options a SUMO configuration sets: `<begin value="…"/>` gives `begin` → `…`.
fn sumocfg_options(path: &Path) -> Result<HashMap<String, String>, NetworkError> {
    let bad = |msg: String| NetworkError::Demand { path: path.to_path_buf(), line: 0, msg };
    let text = crate::net_file::read_text(path).map_err(|e| bad(e.msg))?;
    let mut reader = quick_xml::Reader::from_str(&text);
    let mut options = HashMap::new();
    loop {
        match reader.read_event().map_err(|e| bad(format!("malformed XML: {e}")))? {
            Event::Eof => return Ok(options),
            Event::Start(e) | Event::Empty(e) => {
                if let Some(v) = attr(&e, "value") {
                    options.insert(String::from_utf8_lossy(e.name().as_ref()).into_owned(), v);
                }
            }
            _ => {}
        }
    }
}

/// The files of a configuration's list option `option` (`route-files`, `additional-files`),
/// relative to its folder; none when it does not set it.
fn sumocfg_files(path: &Path, options: &HashMap<String, String>, option: &str) -> Vec<std::path::PathBuf> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let list = options.get(option).map(String::as_str).unwrap_or_default();
    list.split(',').map(str::trim).filter(|f| !f.is_empty()).map(|f| dir.join(f)).collect()
}

/// One group with the demand of all `groups`, window by window.
pub fn merge(groups: &[DemandGroup]) -> DemandGroup {
    let mut index: HashMap<(EdgeName, EdgeName), usize> = HashMap::new();
    let mut keys = Vec::new();
    for g in groups {
        for p in &g.pairs {
            let k = (p.origin.clone(), p.dest.clone());
            if !index.contains_key(&k) {
                index.insert(k.clone(), keys.len());
                keys.push(k);
            }
        }
    }
    let windows = groups.iter().map(|g| g.profile.len().max(1)).max().unwrap_or(1);
    let mut profile = vec![vec![0.0; keys.len()]; windows];
    for g in groups {
        for (i, p) in g.pairs.iter().enumerate() {
            let at = index[&(p.origin.clone(), p.dest.clone())];
            for (w, row) in profile.iter_mut().enumerate() {
                // A shorter file has no demand after its last window.
                row[at] += match g.profile.len() {
                    0 => p.veh_per_hour,
                    n if w < n => g.profile[w].get(i).copied().unwrap_or(0.0),
                    _ => 0.0,
                };
            }
        }
    }
    let pairs = keys
        .iter()
        .enumerate()
        .map(|(i, (o, d))| OdRate {
            origin: o.clone(),
            dest: d.clone(),
            veh_per_hour: profile.iter().map(|r| r[i]).sum::<f64>() / windows as f64,
        })
        .collect();
    DemandGroup { name: String::new(), pairs, profile }
}

/// Whether a file is a SUMO additional file (`.add.xml`, or `.taz.xml` for traffic assignment
/// zones; gzip allowed), where vehicle types and TAZs may live apart from the routes.
pub fn is_additional(path: &Path) -> bool {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let name = name.strip_suffix(".gz").unwrap_or(name);
    name.ends_with(".add.xml") || name.ends_with(".taz.xml")
}

/// The group name of a demand file: `.csv`, `.rou.xml`, `.trips.xml` or `.sumocfg` stripped
/// (`None` for other files).
pub fn group_name(path: &Path) -> Option<String> {
    let name = path.file_name()?.to_str()?;
    [".csv", ".rou.xml", ".trips.xml", ".rou.xml.gz", ".trips.xml.gz", ".sumocfg"]
        .iter()
        .find_map(|ext| name.strip_suffix(ext))
        .filter(|s| !s.is_empty())
        .map(str::to_string)
}

/// SUMO's vehicle classes that do not drive on roads among cars; drmarl simulates cars only,
/// so a route file's vehicles of these classes are left out of its demand.
const NOT_ROAD_CLASSES: [&str; 15] = [
    "pedestrian",
    "bicycle",
    "tram",
    "rail_urban",
    "rail",
    "rail_electric",
    "rail_fast",
    "ship",
    "container",
    "cable_car",
    "subway",
    "aircraft",
    "wheelchair",
    "scooter",
    "drone",
];

/// SUMO's built-in vehicle types that are no road vehicle.
const NOT_ROAD_DEFAULT_TYPES: [(&str, &str); 3] =
    [("DEFAULT_BIKETYPE", "bicycle"), ("DEFAULT_PEDTYPE", "pedestrian"), ("DEFAULT_RAILTYPE", "rail")];

/// What a route file holds beyond the demand drmarl keeps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LeftOut {
    /// Vehicles (expected numbers, for flows) whose type is no road vehicle.
    pub vehicles: f64,
    /// Their vehicle classes, sorted.
    pub classes: Vec<String>,
    /// Vehicles given only by their stops (demand-responsive buses, taxis, a bus line without a
    /// route): SUMO routes them between stops of additional files at run time.
    pub by_stops: f64,
    /// Vehicles between junctions or TAZs that no road for cars connects.
    pub unconnected: f64,
    /// Vehicles that depart when a person or container boards them (`depart="triggered"`).
    pub triggered: f64,
    /// Cars departing before a configuration's `<begin>`, and at its `<end>` or after: SUMO
    /// never inserts them.
    pub before_begin: f64,
    pub after_end: f64,
    /// The file's time where an episode's t = 0 falls (s): the start of the window of its first
    /// departure, or a configuration's `<begin>`; the windows before it are left out.
    pub starts_at_s: f64,
}

impl LeftOut {
    /// One line for the user, or `None` when nothing was left out.
    pub fn describe(&self) -> Option<String> {
        let mut parts = Vec::new();
        if self.starts_at_s > 0.0 {
            let t = self.starts_at_s as u64;
            parts.push(format!(
                "its demand starts at {:02}:{:02}:{:02}, which is t = 0 of every episode",
                t / 3600,
                t / 60 % 60,
                t % 60
            ));
        }
        parts.extend(self.vehicles_left_out());
        (!parts.is_empty()).then(|| parts.join("; "))
    }

    /// The vehicles left out, one phrase per reason.
    fn vehicles_left_out(&self) -> Vec<String> {
        let class = format!("of class {} left out (drmarl simulates cars only)", self.classes.join(", "));
        [
            (self.vehicles, class.as_str()),
            (self.by_stops, "given only by their stops (demand-responsive buses, taxis) left out"),
            (self.unconnected, "between junctions or TAZs that no road for cars connects left out"),
            (self.before_begin, "that depart before the configuration's <begin> left out (as by SUMO)"),
            (self.after_end, "that depart at or after the configuration's <end> left out (as by SUMO)"),
            (self.triggered, "that depart when a person or container boards them (depart=\"triggered\") left out"),
        ]
        .into_iter()
        .filter(|(n, _)| *n > 0.0)
        .map(|(n, why)| format!("{n:.0} vehicles {why}"))
        .collect()
    }
}

/// Drops the first `windows` windows of a route file's profile (the time before its demand
/// starts), so that window 0 of an episode is the file's window `windows`.
fn drop_windows(g: &mut DemandGroup, windows: usize) {
    let windows = windows.min(g.profile.len());
    if windows == 0 {
        return;
    }
    g.profile.drain(..windows);
    mean_rates(g);
}

/// Windows at most padded to: a day.
const MAX_PADDED_WINDOWS: usize = 24 * 6;

/// Ends a configuration's group `span_s` after its first window, as SUMO ends it: the windows
/// after its last departure up to the end are empty (an episode that runs on does not repeat the
/// demand, where it cycles a profile; up to a day), and an end inside the last window leaves its
/// rates those of the seconds SUMO runs (a game's 180 s), not diluted over the whole window.
fn end_at(g: &mut DemandGroup, span_s: f64) {
    let windows = (span_s / WINDOW_S).ceil() as usize;
    let pairs = g.pairs.len();
    if g.profile.len() < windows.min(MAX_PADDED_WINDOWS) {
        g.profile.resize(windows.min(MAX_PADDED_WINDOWS), vec![0.0; pairs]);
    }
    let covered = span_s - (windows as f64 - 1.0) * WINDOW_S;
    if g.profile.len() == windows && covered < WINDOW_S {
        if let Some(last) = g.profile.last_mut() {
            last.iter_mut().for_each(|v| *v *= WINDOW_S / covered);
        }
    }
    mean_rates(g);
}

/// Each pair's rate: its mean over the group's windows.
fn mean_rates(g: &mut DemandGroup) {
    let n = g.profile.len().max(1) as f64;
    for (i, p) in g.pairs.iter_mut().enumerate() {
        p.veh_per_hour = g.profile.iter().map(|w| w.get(i).copied().unwrap_or(0.0)).sum::<f64>() / n;
    }
}

/// The index of the first window holding a departure.
fn first_busy_window(g: &DemandGroup) -> usize {
    g.profile.iter().position(|w| w.iter().any(|v| *v > 0.0)).unwrap_or(0)
}

/// A SUMO time: seconds, or `h:m:s` / `d:h:m:s`.
fn clock_seconds(v: &str) -> Option<f64> {
    let parts: Vec<f64> = v.trim().split(':').map(|x| x.trim().parse::<f64>().ok()).collect::<Option<_>>()?;
    let factors: &[f64] = match parts.len() {
        1 => &[1.0],
        3 => &[3600.0, 60.0, 1.0],
        4 => &[86400.0, 3600.0, 60.0, 1.0],
        _ => return None,
    };
    let t: f64 = parts.iter().zip(factors).map(|(x, f)| x * f).sum();
    (t.is_finite() && t >= 0.0).then_some(t)
}

/// The ids an element lists in `list_attr` (`routes="r1 r2"`, `vTypes="a b"`), each with its
/// entry of `probabilities` (1 where it has none).
fn listed(tag: &str, e: &quick_xml::events::BytesStart, list_attr: &str) -> Result<Vec<(String, f64)>, String> {
    let (names, probs) = (attr(e, list_attr).unwrap_or_default(), attr(e, "probabilities").unwrap_or_default());
    let mut probs = probs.split_whitespace();
    names.split_whitespace().map(|n| Ok((n.to_string(), probability(tag, probs.next().map(str::to_string))?))).collect()
}

/// A `probability` attribute (1 when absent): a finite number >= 0.
fn probability(tag: &str, v: Option<String>) -> Result<f64, String> {
    let Some(v) = v else { return Ok(1.0) };
    v.trim()
        .parse::<f64>()
        .ok()
        .filter(|p| p.is_finite() && *p >= 0.0)
        .ok_or_else(|| format!("<{tag}> probability {v:?} is not a non-negative number"))
}

/// The vehicle types a scenario's files define: for each, the share of its vehicles that are
/// road vehicles (1 or 0 for a type, the members' probability-weighted share for a
/// `<vTypeDistribution>`), and the class of those that are none. A type no file defines counts
/// as a car.
#[derive(Debug, Clone, Default)]
pub struct VehicleTypes {
    road_share: HashMap<String, f64>,
    not_road_class: HashMap<String, String>,
    /// The `<vTypeDistribution>` being read: its id and (road share, probability) per member.
    open: Option<(String, Vec<(f64, f64)>)>,
}

impl VehicleTypes {
    /// SUMO's built-in types.
    pub fn builtin() -> Self {
        let mut t = VehicleTypes::default();
        for (id, class) in NOT_ROAD_DEFAULT_TYPES {
            t.road_share.insert(id.into(), 0.0);
            t.not_road_class.insert(id.into(), class.into());
        }
        t
    }

    fn road_share(&self, id: &str) -> f64 {
        self.road_share.get(id).copied().unwrap_or(1.0)
    }

    fn class(&self, id: &str) -> String {
        self.not_road_class.get(id).cloned().unwrap_or_else(|| format!("mixed ({id})"))
    }

    /// A `<vType>` or `<vTypeDistribution>` start tag.
    fn start(&mut self, tag: &str, e: &quick_xml::events::BytesStart, empty: bool) -> Result<(), String> {
        let probability = |v: Option<String>| probability(tag, v);
        if tag == "vType" {
            let class = attr(e, "vClass").unwrap_or_default();
            let share = if NOT_ROAD_CLASSES.contains(&class.as_str()) { 0.0 } else { 1.0 };
            if let Some(id) = attr(e, "id") {
                if share == 0.0 {
                    self.not_road_class.insert(id.clone(), class);
                }
                self.road_share.insert(id, share);
            }
            if let Some((_, members)) = self.open.as_mut() {
                members.push((share, probability(attr(e, "probability"))?));
            }
            return Ok(());
        }
        let id = attr(e, "id").ok_or_else(|| "<vTypeDistribution> without an id attribute".to_string())?;
        // Its members may be listed as attributes: vTypes="a b" probabilities="0.3 0.7".
        let members = listed(tag, e, "vTypes")?.into_iter().map(|(t, p)| (self.road_share(&t), p)).collect();
        self.open = Some((id, members));
        if empty {
            self.end_distribution();
        }
        Ok(())
    }

    /// The end of a `<vTypeDistribution>`.
    fn end_distribution(&mut self) {
        if let Some((id, members)) = self.open.take() {
            let total: f64 = members.iter().map(|m| m.1).sum();
            let share = if total > 0.0 { members.iter().map(|m| m.0 * m.1).sum::<f64>() / total } else { 1.0 };
            self.road_share.insert(id, share);
        }
    }

    /// Adds the types an additional file (or any SUMO XML) defines.
    pub fn read_file(&mut self, path: &Path) -> Result<(), NetworkError> {
        self.add_from(&read_route_text(path)?, path)
    }

    /// [`VehicleTypes::read_file`] of a file's text; `path` names it in errors.
    fn add_from(&mut self, text: &str, path: &Path) -> Result<(), NetworkError> {
        let bad = |msg: String| NetworkError::Demand { path: path.to_path_buf(), line: 0, msg };
        let mut reader = quick_xml::Reader::from_str(text);
        loop {
            let (e, empty) = match reader.read_event().map_err(|e| bad(format!("malformed XML: {e}")))? {
                Event::Eof => return Ok(()),
                Event::Start(e) => (e, false),
                Event::Empty(e) => (e, true),
                Event::End(end) if end.name().as_ref() == b"vTypeDistribution" => {
                    self.end_distribution();
                    continue;
                }
                _ => continue,
            };
            let tag = String::from_utf8_lossy(e.name().as_ref()).into_owned();
            if tag == "vType" || tag == "vTypeDistribution" {
                self.start(&tag, &e, empty).map_err(bad)?;
            }
        }
    }
}

/// Where a vehicle goes: (origin, destination, share) per route it may take; the shares sum to 1
/// (several for a route distribution).
type Destinations = Vec<(String, String, f64)>;

/// Named routes and route distributions, by id (only where they start and end matters): a
/// file sees those of the files SUMO loaded before it.
#[derive(Default)]
struct NamedRoutes {
    routes: HashMap<String, (String, String)>,
    distributions: HashMap<String, Destinations>,
}

/// What a vehicle, trip or flow drives.
enum Drives {
    Routes(Destinations),
    /// Between places (junctions, TAZs) that no road for cars joins: SUMO would not insert it.
    Unconnected,
}

impl Drives {
    /// Counts `n` vehicles departing over `from_s..to_s`.
    fn count(self, counts: &mut Counts, left_out: &mut LeftOut, from_s: f64, to_s: f64, n: f64) -> Result<(), String> {
        match self {
            Drives::Routes(od) => {
                for (o, d, share) in od {
                    counts.add(&o, &d, from_s, to_s, n * share)?;
                }
            }
            Drives::Unconnected => left_out.unconnected += n,
        }
        Ok(())
    }
}

/// A `<routeDistribution>`'s routes, each with its share (probabilities normalised).
fn normalised(id: &str, routes: Destinations) -> Result<Destinations, String> {
    let total: f64 = routes.iter().map(|r| r.2).sum();
    if !(total > 0.0 && total.is_finite()) {
        return Err(format!("<routeDistribution> {id:?} has no route with a positive probability"));
    }
    Ok(routes.into_iter().map(|(o, d, p)| (o, d, p / total)).collect())
}

/// Parses route-file text; `path` names it in errors. Without a network, trips between junctions
/// or TAZs are refused.
pub fn parse(text: &str, path: &Path) -> Result<(DemandGroup, LeftOut), NetworkError> {
    parse_typed(text, path, &VehicleTypes::builtin(), &mut Places::without_network())
}

/// Parses route-file text that sees `types` besides its own, and must hold a car.
fn parse_typed(
    text: &str,
    path: &Path,
    types: &VehicleTypes,
    places: &mut Places,
) -> Result<(DemandGroup, LeftOut), NetworkError> {
    let (g, left) =
        parse_with(text, path, &mut types.clone(), places, &mut NamedRoutes::default(), SimSpan::default())?;
    require_cars(&g, &left, path)?;
    Ok((g, left))
}

/// An error unless the group holds a car.
fn require_cars(g: &DemandGroup, left: &LeftOut, path: &Path) -> Result<(), NetworkError> {
    if g.profile.iter().flatten().any(|v| *v > 0.0) || (g.profile.is_empty() && g.total() > 0.0) {
        return Ok(());
    }
    Err(NetworkError::NoCars { path: path.to_path_buf(), why: left.vehicles_left_out().join("; ") })
}

/// Parses route-file text with the vehicle types known so far (SUMO's built-in ones, and those
/// of the files loaded before it), adding its own; `places` turns trips between junctions or
/// TAZs into edge pairs; `begin_s` is the simulation's begin, when `depart="begin"`.
fn parse_with(
    text: &str,
    path: &Path,
    types: &mut VehicleTypes,
    places: &mut Places,
    named: &mut NamedRoutes,
    span: SimSpan,
) -> Result<(DemandGroup, LeftOut), NetworkError> {
    let begin_s = span.begin.unwrap_or(0.0);
    let NamedRoutes { routes, distributions } = named;
    let line_of = |pos: usize| text[..pos.min(text.len())].bytes().filter(|&b| b == b'\n').count() as u64 + 1;
    let bad = |pos: usize, msg: String| NetworkError::Demand { path: path.to_path_buf(), line: line_of(pos), msg };
    let mut reader = quick_xml::Reader::from_str(text);
    let mut counts = Counts { span, ..Counts::default() };
    // A <vehicle> or <flow> with elements inside: its destinations filled by the route (or route
    // distribution) inside, else those of its attributes.
    let mut open: Option<(String, f64, f64, f64)> = None; // (tag, from_s, to_s, vehicles)
    let mut open_od: Option<Destinations> = None;
    let mut open_attrs: Option<Drives> = None;
    // Whether the open vehicle or flow has a <stop> inside (its route may be its stops).
    let mut open_stops = false;
    // The <routeDistribution> being read: its id and routes so far.
    let mut distribution: Option<(String, Destinations)> = None;
    // An <interval>'s begin and end: the defaults of the flows inside it, as in SUMO.
    let mut interval: Option<(f64, Option<f64>)> = None;
    let mut left_out = LeftOut::default();
    let mut saw_routes = false;
    loop {
        let pos = reader.buffer_position() as usize;
        let event = reader.read_event().map_err(|e| bad(pos, format!("malformed XML: {e}")))?;
        let (e, empty) = match event {
            Event::Eof => break,
            Event::Start(e) => (e, false),
            Event::Empty(e) => (e, true),
            Event::End(end) => {
                let tag = String::from_utf8_lossy(end.name().as_ref()).into_owned();
                match tag.as_str() {
                    "interval" => interval = None,
                    "vTypeDistribution" => types.end_distribution(),
                    "routeDistribution" => {
                        if let Some((id, list)) = distribution.take() {
                            let list = normalised(&id, list).map_err(|m| bad(pos, m))?;
                            if open.is_some() {
                                open_od = Some(list);
                            } else {
                                distributions.insert(id, list);
                            }
                        }
                    }
                    _ => {}
                }
                if let Some((open_tag, from, to, n)) = open.take() {
                    if open_tag == tag {
                        match open_od.take().map(Drives::Routes).or(open_attrs.take()) {
                            Some(drives) => {
                                drives.count(&mut counts, &mut left_out, from, to, n).map_err(|m| bad(pos, m))?
                            }
                            // Its route comes from stops SUMO resolves at run time: not an
                            // origin-destination demand.
                            None if open_stops => left_out.by_stops += n,
                            None => return Err(bad(pos, format!("<{tag}> {NO_ROUTE}"))),
                        }
                    } else {
                        open = Some((open_tag, from, to, n));
                    }
                }
                continue;
            }
            _ => continue,
        };
        let tag = String::from_utf8_lossy(e.name().as_ref()).into_owned();
        let need = |name: &str| attr(&e, name).ok_or_else(|| bad(pos, format!("<{tag}> without a {name} attribute")));
        let time = |name: &str, v: String| -> Result<f64, NetworkError> {
            // Seconds, or SUMO's clock form (h:m:s, d:h:m:s).
            clock_seconds(&v)
                .ok_or_else(|| bad(pos, format!("<{tag}> {name} = {v:?} is not a time in seconds or h:m:s")))
        };
        let edges_od = |edges: &str| -> Option<(String, String)> {
            let mut it = edges.split_whitespace();
            let first = it.next()?;
            Some((first.to_string(), it.last().unwrap_or(first).to_string()))
        };
        let named_route = |r: &str| -> Result<(String, String), NetworkError> {
            routes
                .get(r)
                .cloned()
                .ok_or_else(|| bad(pos, format!("<{tag}> refers to route {r:?}, which is not defined before it")))
        };
        let probability = |v: Option<String>| probability(&tag, v).map_err(|m| bad(pos, m));
        match tag.as_str() {
            "routes" | "additional" => saw_routes = true,
            "stop" => open_stops |= open.is_some(),
            "vType" | "vTypeDistribution" => types.start(&tag, &e, empty).map_err(|m| bad(pos, m))?,
            "interval" => {
                let begin = time("begin", attr(&e, "begin").unwrap_or_else(|| "0".into()))?;
                let end = attr(&e, "end").map(|v| time("end", v)).transpose()?;
                interval = (!empty).then_some((begin, end));
            }
            "route" => {
                let od = match attr(&e, "refId") {
                    Some(r) => named_route(&r)?,
                    None => edges_od(&need("edges")?).ok_or_else(|| bad(pos, "<route> with no edges".into()))?,
                };
                let id = attr(&e, "id");
                if let Some((_, list)) = distribution.as_mut() {
                    list.push((od.0.clone(), od.1.clone(), probability(attr(&e, "probability"))?));
                    if let Some(id) = id {
                        routes.insert(id, od);
                    }
                } else if open.is_some() {
                    open_od = Some(vec![(od.0, od.1, 1.0)]);
                } else {
                    routes.insert(id.ok_or_else(|| bad(pos, "<route> without an id attribute".into()))?, od);
                }
            }
            "routeDistribution" => {
                let id = attr(&e, "id").unwrap_or_default();
                if id.is_empty() && open.is_none() {
                    return Err(bad(pos, "<routeDistribution> without an id attribute".into()));
                }
                // Its routes may be listed as attributes: routes="r1 r2" probabilities="0.3 0.7".
                let mut list = Destinations::new();
                for (r, p) in listed(&tag, &e, "routes").map_err(|m| bad(pos, m))? {
                    let (o, d) = named_route(&r)?;
                    list.push((o, d, p));
                }
                if empty {
                    let list = normalised(&id, list).map_err(|m| bad(pos, m))?;
                    distributions.insert(id, list);
                } else {
                    distribution = Some((id, list));
                }
            }
            "vehicle" | "trip" | "flow" => {
                // It departs when a person or container it is to carry boards (SUMO's rides): at
                // no time a file says, and drmarl inserts no persons; left out and counted.
                let triggered = tag != "flow"
                    && matches!(attr(&e, "depart").as_deref(), Some("triggered" | "containerTriggered" | "split"));
                let (from, to, n) = if tag == "flow" {
                    let begin = match attr(&e, "begin") {
                        Some(v) => time("begin", v)?,
                        None => interval.map_or(0.0, |i| i.0),
                    };
                    let (end, n) = flow_span(&e, begin, interval.and_then(|i| i.1)).map_err(|m| bad(pos, m))?;
                    // As SUMO: an end before the begin is an error; an end at the begin inserts a
                    // `number` of vehicles all at once (a rate over no time inserts none).
                    if end < begin {
                        return Err(bad(pos, format!("<flow> ends at {end} s, before its begin at {begin} s")));
                    }
                    (begin, end, n)
                } else if triggered {
                    (0.0, 0.0, 1.0)
                } else {
                    let v = need("depart")?;
                    // "begin": the simulation's begin (a configuration's, else 0, as for
                    // `sumo -r` without --begin).
                    let t = if v == "begin" { Some(begin_s) } else { clock_seconds(&v) };
                    let t = t.ok_or_else(|| {
                        bad(
                            pos,
                            format!(
                                "<{tag}> depart = {v:?} is not read: a departure is a time in seconds or h:m:s, \
                                 \"begin\", and vehicles that depart \"triggered\", \"containerTriggered\" or \
                                 \"split\" are left out"
                            ),
                        )
                    })?;
                    (t, t, 1.0)
                };
                // Only road vehicles are demand: a bicycle flow is no car flow.
                let vtype = attr(&e, "type").unwrap_or_default();
                let share = types.road_share(&vtype);
                if share < 1.0 {
                    left_out.vehicles += n * (1.0 - share);
                    let class = types.class(&vtype);
                    if !left_out.classes.contains(&class) {
                        left_out.classes.push(class);
                    }
                }
                let n = n * share;
                let n = if triggered {
                    left_out.triggered += n;
                    0.0
                } else {
                    n
                };
                // Edges from/to, else a named route (or distribution), else the places its ends
                // name (junctions, TAZs) joined by the fastest road.
                let drives = match (Place::of(&e, "from"), Place::of(&e, "to"), attr(&e, "route")) {
                    (Some(Place::Edge(f)), Some(Place::Edge(t)), _) => Some(Drives::Routes(vec![(f, t, 1.0)])),
                    (_, _, Some(r)) => Some(Drives::Routes(match distributions.get(&r) {
                        Some(list) => list.clone(),
                        None => {
                            let (o, d) = named_route(&r)?;
                            vec![(o, d, 1.0)]
                        }
                    })),
                    (Some(f), Some(t), None) => Some(match places.resolve(&f, &t).map_err(|m| bad(pos, m))? {
                        Some((o, d)) => Drives::Routes(vec![(o, d, 1.0)]),
                        None => Drives::Unconnected,
                    }),
                    _ => None,
                };
                match (drives, empty) {
                    (Some(drives), true) => {
                        drives.count(&mut counts, &mut left_out, from, to, n).map_err(|m| bad(pos, m))?
                    }
                    // A route inside it overrides its attributes.
                    (drives, false) => {
                        open = Some((tag.clone(), from, to, n));
                        open_od = None;
                        open_attrs = drives;
                        open_stops = false;
                    }
                    (None, true) if triggered => {}
                    (None, true) => return Err(bad(pos, format!("<{tag}> {NO_ROUTE}"))),
                }
            }
            _ => {}
        }
    }
    if !saw_routes {
        return Err(bad(0, "no <routes> (nor <additional>) element: not a SUMO route file".into()));
    }
    left_out.classes.sort();
    (left_out.before_begin, left_out.after_end) = (counts.before_begin, counts.after_end);
    if counts.pairs.is_empty() {
        // Persons only, say: a configuration may list such a file beside its vehicles.
        let name = group_name(path).unwrap_or_else(|| "routes".into());
        return Ok((DemandGroup { name, pairs: Vec::new(), profile: Vec::new() }, left_out));
    }
    // veh/h per window and pair; pairs' own rates are the means over the file's windows.
    let windows = counts.per_window.len();
    let per_hour = 3600.0 / WINDOW_S;
    let profile: Vec<Vec<f64>> = counts
        .per_window
        .iter()
        .map(|row| (0..counts.pairs.len()).map(|p| row.get(p).copied().unwrap_or(0.0) * per_hour).collect())
        .collect();
    let mut pairs = Vec::with_capacity(counts.pairs.len());
    for (p, (o, d)) in counts.pairs.iter().enumerate() {
        let mean = profile.iter().map(|r| r[p]).sum::<f64>() / windows as f64;
        let peak = profile.iter().map(|r| r[p]).fold(0.0, f64::max);
        if peak > MAX_PAIR_VEH_PER_HOUR {
            return Err(bad(
                0,
                format!("{o} -> {d} reaches {peak:.0} veh/h, above the limit of {MAX_PAIR_VEH_PER_HOUR}"),
            ));
        }
        pairs.push(OdRate { origin: o.as_str().into(), dest: d.as_str().into(), veh_per_hour: mean });
    }
    if profile.iter().any(|r| r.iter().sum::<f64>() > MAX_GROUP_VEH_PER_HOUR) {
        return Err(bad(0, format!("a window's rates add up past {MAX_GROUP_VEH_PER_HOUR} veh/h")));
    }
    let name = group_name(path).unwrap_or_else(|| "routes".into());
    Ok((DemandGroup { name, pairs, profile }, left_out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(text: &str) -> Result<DemandGroup, String> {
        parse(text, Path::new("peak.rou.xml")).map(|(g, _)| g).map_err(|e| e.to_string())
    }

    #[test]
    fn vehicles_trips_and_flows_become_rates_per_window() {
        let g = group(
            r#"<routes>
  <vType id="car"/>
  <route id="r1" edges="a b c"/>
  <vehicle id="v1" depart="10" route="r1"/>
  <vehicle id="v2" depart="650"><route edges="a x"/></vehicle>
  <trip id="t1" depart="1190.5" from="a" to="c"/>
  <flow id="f1" begin="300" end="900" vehsPerHour="360" from="d" to="c"/>
  <flow id="f2" begin="0" end="1200" number="4" route="r1"/>
</routes>"#,
        )
        .unwrap();
        assert_eq!(g.name, "peak");
        // By hand, per 600 s window (veh/h = vehicles x 6):
        //   a->c: v1 (w0) + t1 (w1) + f2 (2 in w0, 2 in w1) = 3, 3  -> 18, 18 veh/h
        //   a->x: v2 (w1)                                    = 0, 1  -> 0, 6
        //   d->c: 360 veh/h over 300..900 = 30 in w0, 30 in w1  -> 180, 180
        let rates = |o: &str, d: &str| -> Vec<f64> {
            let p = g.pairs.iter().position(|x| x.origin == o && x.dest == d).unwrap();
            g.profile.iter().map(|w| w[p]).collect()
        };
        assert_eq!(g.profile.len(), 2);
        assert_eq!(rates("a", "c"), [18.0, 18.0]);
        assert_eq!(rates("a", "x"), [0.0, 6.0]);
        let dc = rates("d", "c");
        assert!((dc[0] - 180.0).abs() < 1e-9 && (dc[1] - 180.0).abs() < 1e-9, "{dc:?}");
        let mean_ax = g.pairs.iter().find(|x| x.dest == "x").unwrap().veh_per_hour;
        assert_eq!(mean_ax, 3.0, "the mean over the two windows");
    }

    #[test]
    fn periods_and_probabilities_are_rates() {
        let g = group(r#"<routes><flow id="f" begin="0" end="600" period="10" from="a" to="b"/><flow id="g" begin="0" end="600" probability="0.01" from="b" to="a"/></routes>"#).unwrap();
        assert_eq!(g.profile[0], [360.0, 36.0]);
    }

    #[test]
    fn a_flow_ends_where_sumo_ends_it() {
        let rates = |t: &str| group(&format!("<routes>{t}</routes>")).unwrap().profile;
        // With a rate, `number` stops the flow: 10 vehicles 60 s apart fill 0..600, so window 0
        // carries 10 vehicles = 60 veh/h, and there is no window 1.
        assert_eq!(rates(r#"<flow id="f" number="10" period="60" from="a" to="b"/>"#), [vec![60.0]]);
        // 30 vehicles at 180 veh/h: 600 s again.
        assert_eq!(rates(r#"<flow id="f" begin="0" number="30" vehsPerHour="180" from="a" to="b"/>"#), [vec![180.0]]);
        // SUMO's `perHour` is vehsPerHour under its generic name; 30 vehicles over 1200 s.
        assert_eq!(rates(r#"<flow id="f" number="30" perHour="90" from="a" to="b"/>"#), [vec![90.0], vec![90.0]]);
        // Neither end nor number: a day, 144 windows of 600 s.
        let day = rates(r#"<flow id="f" begin="0" vehsPerHour="60" from="a" to="b"/>"#);
        assert_eq!(day.len(), 144);
        assert!(day.iter().all(|w| (w[0] - 60.0).abs() < 1e-9), "{:?}", &day[..3]);
        // `number` alone spreads its vehicles over the day: 12 / 144 per window = 0.5 veh/h.
        let spread = rates(r#"<flow id="f" number="12" from="a" to="b"/>"#);
        assert_eq!(spread.len(), 144);
        assert!(spread.iter().all(|w| (w[0] - 0.5).abs() < 1e-9));
        // A Poisson flow stopped by its number: 6 vehicles at 0.01 per second take 600 s on average.
        assert_eq!(rates(r#"<flow id="f" number="6" period="exp(0.01)" from="a" to="b"/>"#), [vec![36.0]]);
        // Ending at its begin, a number departs at once (sumo-rl's 4x4loop: 200 vehicles at 0 s):
        // 12 vehicles in window 1 are 72 veh/h there; a rate over no time departs none.
        assert_eq!(
            rates(r#"<flow id="f" begin="700" end="700" number="12" from="a" to="b"/>"#),
            [vec![0.0], vec![72.0]]
        );
        let none = group(r#"<routes><flow id="f" begin="60" end="60" period="2" from="a" to="b"/></routes>"#);
        assert!(none.unwrap_err().to_string().contains("no vehicles"), "a rate over no time");
    }

    #[test]
    fn route_distributions_split_their_vehicles_and_intervals_bound_their_flows() {
        let g = group(
            r#"<routes>
  <route id="ab" edges="a m b"/>
  <routeDistribution id="d">
    <route id="ac" edges="a c" probability="3"/>
    <route refId="ab" probability="1"/>
  </routeDistribution>
  <routeDistribution id="e" routes="ab ac" probabilities="1 1"/>
  <vehicle id="v1" depart="0" route="d"/>
  <flow id="f" begin="0" end="600" number="40" route="e"/>
  <vehicle id="v2" depart="10"><routeDistribution><route edges="x y" probability="1"/><route edges="x z" probability="1"/></routeDistribution></vehicle>
  <interval begin="600" end="1200">
    <flow id="g" number="12" from="p" to="q"/>
    <flow id="h" vehsPerHour="3600" number="10000" from="q" to="p"/>
  </interval>
</routes>"#,
        )
        .unwrap();
        // By hand, vehicles per window (veh/h = vehicles x 6):
        //   a->c: v1 3/4 + f 20 = 20.75 in w0;  a->b: v1 1/4 + f 20 = 20.25 in w0
        //   x->y, x->z: 1/2 each in w0
        //   p->q: 12 over the interval 600..1200, all in w1
        //   q->p: 3600 veh/h until 10 000 vehicles or the interval's end: 600 in w1
        let rates = |o: &str, d: &str| -> Vec<f64> {
            let p = g.pairs.iter().position(|x| x.origin == o && x.dest == d).unwrap();
            g.profile.iter().map(|w| w[p]).collect()
        };
        let close = |a: Vec<f64>, b: [f64; 2]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9);
        assert!(close(rates("a", "c"), [124.5, 0.0]), "{:?}", rates("a", "c"));
        assert!(close(rates("a", "b"), [121.5, 0.0]), "{:?}", rates("a", "b"));
        assert!(close(rates("x", "z"), [3.0, 0.0]));
        assert!(close(rates("p", "q"), [0.0, 72.0]));
        assert!(close(rates("q", "p"), [0.0, 3600.0]), "{:?}", rates("q", "p"));
        let err = |t: &str| group(&format!("<routes>{t}</routes>")).unwrap_err();
        assert!(err(r#"<routeDistribution id="d"><route edges="a" probability="0"/></routeDistribution>"#)
            .contains("no route with a positive probability"));
        assert!(err(r#"<routeDistribution id="d" routes="nope"/>"#).contains("\"nope\", which is not defined"));
    }

    #[test]
    fn vehicles_that_are_no_car_are_left_out() {
        let text = r#"<routes>
  <vTypeDistribution id="mix"><vType id="car" probability="3"/><vType id="bike" vClass="bicycle" probability="1"/></vTypeDistribution>
  <vType id="bus" vClass="bus"/>
  <flow id="m" end="600" number="40" type="mix" from="a" to="b"/>
  <flow id="u" end="600" number="10" type="bus" from="a" to="b"/>
  <flow id="t" end="600" number="8" type="DEFAULT_BIKETYPE" from="a" to="b"/>
</routes>"#;
        let (g, left) = parse(text, Path::new("x.rou.xml")).unwrap();
        // By hand: 3/4 of the mix's 40 are cars (30), the bus's 10 are road vehicles, the 8
        // bicycles and the mix's 10 are not: 40 vehicles in the window = 240 veh/h.
        assert_eq!(g.profile, [vec![240.0]]);
        assert_eq!(left.vehicles, 18.0);
        assert_eq!(left.classes, ["bicycle", "mixed (mix)"]);
        assert_eq!(
            left.describe().as_deref(),
            Some("18 vehicles of class bicycle, mixed (mix) left out (drmarl simulates cars only)")
        );
    }

    #[test]
    fn vehicles_that_wait_for_their_passengers_are_left_out() {
        // A shuttle that departs when its person boards (SUMO's rides), one with its route
        // inside, and a split-off car, beside 6 cars from 0 to 600 s (36 veh/h): the three are
        // counted, the cars stay, and none of the three adds a pair.
        let text = r#"<routes>
  <route id="r" edges="a b"/>
  <vehicle id="shuttle" depart="triggered" route="r"/>
  <vehicle id="van" depart="containerTriggered"><route edges="c d"/></vehicle>
  <trip id="part" depart="split" from="e" to="f"/>
  <flow id="cars" begin="0" end="600" number="6" route="r"/>
  <person id="p" depart="0"><ride from="a" to="b" lines="shuttle"/></person>
</routes>"#;
        let (g, left) = parse(text, Path::new("x.rou.xml")).unwrap();
        assert_eq!(g.profile, [vec![36.0]], "one window, one pair");
        assert_eq!(left.triggered, 3.0);
        assert_eq!(
            left.describe().as_deref(),
            Some("3 vehicles that depart when a person or container boards them (depart=\"triggered\") left out")
        );
        let only = r#"<routes><vehicle id="s" depart="triggered"><route edges="a b"/></vehicle></routes>"#;
        let err = parse(only, Path::new("rides.rou.xml")).unwrap_err().to_string();
        assert!(err.contains("1 vehicles that depart when a person"), "{err}");
    }

    #[test]
    fn vehicles_given_only_by_their_stops_are_left_out() {
        // A DRT bus and a line of 6 buses routed by their stops, beside 12 cars: the cars stay
        // (12 in the window = 72 veh/h), the 7 others are counted; a person's stops are no vehicle.
        let text = r#"<routes>
  <trip id="drt" depart="0" type="bus"><stop busStop="bs1" duration="60"/><stop busStop="bs2"/></trip>
  <flow id="line" begin="0" end="600" number="6"><stop busStop="bs1"/></flow>
  <flow id="cars" begin="0" end="600" number="12" from="a" to="b"/>
  <flow id="bus2" begin="0" end="600" number="3" from="a" to="b"><stop busStop="bs1"/></flow>
  <person id="p" depart="5"><stop busStop="bs1" duration="5"/><ride lines="drt"/></person>
</routes>"#;
        let (g, left) = parse(text, Path::new("x.rou.xml")).unwrap();
        assert_eq!(g.profile, [vec![90.0]], "12 cars and the 3 buses with from/to");
        assert_eq!(left.by_stops, 7.0);
        assert_eq!(
            left.describe().as_deref(),
            Some("7 vehicles given only by their stops (demand-responsive buses, taxis) left out")
        );
        // With nothing else, there is no demand, and the message says why.
        let only = r#"<routes><trip id="drt" depart="0"><stop busStop="bs1"/></trip></routes>"#;
        let err = parse(only, Path::new("drt.rou.xml")).unwrap_err().to_string();
        assert!(err.contains("cars: 1 vehicles given only by their stops"), "{err}");
        // Without stops either, the vehicle has nowhere to go.
        let err = group(r#"<routes><trip id="t" depart="0"><param key="k" value="v"/></trip></routes>"#).unwrap_err();
        assert!(err.contains("neither a route nor from/to edges, nor stops"), "{err}");
    }

    #[test]
    fn times_may_be_written_as_clock_times() {
        // As SUMO reads them: a trip at 0:10:30 is in window 1 (630 s), a flow from 0:20:00 to
        // 0:30:00 fills window 2. By hand: 1 vehicle in window 1 = 6 veh/h, 5 in window 2 = 30.
        let text = r#"<routes><trip id="t" depart="0:10:30" from="a" to="b"/>
<flow id="f" begin="0:20:00" end="0:30:00" number="5" from="a" to="b"/></routes>"#;
        let g = group(text).unwrap();
        assert_eq!(g.profile, [vec![0.0], vec![6.0], vec![30.0]]);
    }

    #[test]
    fn sumo_clock_times() {
        assert_eq!(clock_seconds("7:0:0"), Some(25200.0));
        assert_eq!(clock_seconds("1:00:00:30"), Some(86430.0));
        assert_eq!(clock_seconds(" 90.5 "), Some(90.5));
        assert_eq!(clock_seconds("7:00"), None);
        assert_eq!(clock_seconds("soon"), None);
    }

    #[test]
    fn trips_between_junctions_and_tazs_drive_the_fastest_edge_pair() {
        // crate::places::TEST_NET: from w to e over a takes 10 + 10 s, over b 5 + 30 s.
        let dir = tempfile::tempdir().unwrap();
        let net = dir.path().join("n.net.xml");
        std::fs::write(&net, crate::places::TEST_NET).unwrap();
        let zones = dir.path().join("zones.taz.xml");
        std::fs::write(
            &zones,
            r#"<additional><taz id="west" edges="w_a w_b"/><taz id="east" edges="a_e b_e"/></additional>"#,
        )
        .unwrap();
        let mut places = Places::of_network(&net);
        places.read_tazs(&zones).unwrap();
        let text = r#"<routes>
  <trip id="j" depart="0" fromJunction="w" toJunction="e"/>
  <trip id="z" depart="10" fromTaz="west" toTaz="east"/>
  <trip id="od2trips" depart="20" from="w_b" to="b_e" fromTaz="west" toTaz="east" departLane="free"/>
  <vehicle id="duarouter" depart="30" fromTaz="west" toTaz="east"><route edges="w_b b_e"/></vehicle>
  <flow id="back" begin="0" end="600" number="6" from="b_e" toJunction="w"/>
</routes>"#;
        let path = Path::new("peak.trips.xml");
        let (g, left) = parse_typed(text, path, &VehicleTypes::builtin(), &mut places).unwrap();
        let rate = |o: &str, d: &str| g.pairs.iter().find(|p| p.origin == o && p.dest == d).map(|p| p.veh_per_hour);
        // Two vehicles in one 600 s window each: 12 veh/h. Edges beside a TAZ win (od2trips
        // writes both), and so does a route inside the vehicle.
        assert_eq!((rate("w_a", "a_e"), rate("w_b", "b_e"), g.pairs.len()), (Some(12.0), Some(12.0), 2));
        // Nothing leads from b_e back to w: the flow's 6 vehicles are left out, and said so.
        assert_eq!(left.unconnected, 6.0);
        assert!(left.describe().unwrap().contains("6 vehicles between junctions or TAZs"));
        let bad = r#"<routes>
  <trip id="z" depart="10" fromTaz="north" toTaz="east"/></routes>"#;
        let err = parse_typed(bad, path, &VehicleTypes::builtin(), &mut places).unwrap_err().to_string();
        assert!(err.contains("line 2") && err.contains("TAZ \"north\" is not defined"), "{err}");
    }

    #[test]
    fn what_it_cannot_read_is_named() {
        let err = |t: &str| group(t).unwrap_err();
        assert!(err("<net/>").contains("not a SUMO route file"));
        // SUMO reads vehicles from an additional file's root as from <routes>.
        assert!(err("<additional/>").contains("no vehicles"));
        assert!(err("<routes/>").contains("no vehicles"));
        assert!(err(r#"<routes><vehicle id="v" depart="now" route="r"/></routes>"#).contains("\"now\" is not read"));
        assert!(err(r#"<routes><vehicle id="v" depart="1" route="r"/></routes>"#).contains("not defined before it"));
        assert!(err(r#"<routes><trip id="t" depart="7:00" from="a" to="b"/></routes>"#).contains("or h:m:s"));
        assert!(
            err(r#"<routes><trip id="t" depart="1" fromTaz="z" toTaz="y"/></routes>"#).contains("needs the network")
        );
        assert!(err(r#"<routes><flow id="f" begin="10" end="5" number="3" from="a" to="b"/></routes>"#)
            .contains("<flow> ends at 5 s, before its begin at 10 s"));
        assert!(err(r#"<routes><flow id="f" end="60" from="a" to="b"/></routes>"#).contains("vehsPerHour, period"));
        let flow = |attrs: &str| err(&format!(r#"<routes><flow id="f" {attrs} from="a" to="b"/></routes>"#));
        assert!(flow(r#"end="60" period="5" vehsPerHour="60""#).contains("both vehsPerHour and period"));
        assert!(flow(r#"end="60" number="3" period="5""#).contains("one of end and number"));
        assert!(flow(r#"end="60" probability="2""#).contains("above 1"));
        assert!(flow(r#"number="3" vehsPerHour="0""#).contains("never ends"));
        assert!(flow(r#"end="soon" number="3""#).contains("not a time"));
        assert!(err(r#"<routes><flow id="f" end="3600" vehsPerHour="1e9" from="a" to="b"/></routes>"#)
            .contains("above the limit"));
        assert!(err("<routes><vehicle id=").contains("malformed XML"));
    }

    #[test]
    fn a_sumocfg_merges_its_route_files_window_by_window() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(
            d.join("a.rou.xml"),
            r#"<routes><route id="r" edges="x m y"/><flow id="f" begin="0" end="1200" vehsPerHour="60" from="x" to="y"/></routes>"#,
        )
        .unwrap();
        std::fs::write(
            d.join("b.rou.xml"),
            r#"<routes><trip id="t" depart="5" from="x" to="y"/><trip id="u" depart="9" from="y" to="x"/>
<vehicle id="v" depart="7" route="r"/></routes>"#,
        )
        .unwrap();
        std::fs::write(d.join("city.sumocfg"), r#"<configuration><input><net-file value="n.net.xml"/><route-files value="a.rou.xml, b.rou.xml"/></input></configuration>"#).unwrap();
        let (g, _) = read_sumocfg(&d.join("city.sumocfg"), &Places::without_network()).unwrap();
        assert_eq!(g.name, "city");
        // By hand: x->y 60 veh/h in both windows plus one trip and one vehicle on a.rou.xml's
        // route r (6 veh/h each) in window 0; y->x one trip in window 0 only (b.rou.xml spans
        // one window).
        assert_eq!(g.profile, [vec![72.0, 6.0], vec![60.0, 0.0]]);
        assert_eq!(g.pairs[0].veh_per_hour, 66.0);
        std::fs::write(d.join("bad.sumocfg"), "<configuration/>").unwrap();
        assert!(read_sumocfg(&d.join("bad.sumocfg"), &Places::without_network())
            .unwrap_err()
            .to_string()
            .contains("no <route-files>"));
    }

    #[test]
    fn a_departure_at_begin_is_the_simulation_s_begin() {
        // Alone, a file's simulation begins at 0; in a configuration that begins at 07:00, at
        // 07:00, where its cars' first window (07:00-07:10) is t = 0: the vehicle departing at
        // "begin" is one more in that window (6 veh/h on its own pair).
        let text = r#"<routes><vehicle id="v" depart="begin"><route edges="y x"/></vehicle>
<flow id="f" begin="7:00:00" end="7:20:00" vehsPerHour="60" from="x" to="y"/></routes>"#;
        let (g, _) = parse(text, Path::new("x.rou.xml")).unwrap();
        assert_eq!(g.profile[0], [6.0, 0.0], "t = 0 is the window of 0 s, the vehicle's");
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.rou.xml"), text).unwrap();
        let cfg = dir.path().join("am.sumocfg");
        std::fs::write(&cfg, r#"<configuration><input><net-file value="n.net.xml"/><route-files value="a.rou.xml"/></input><time><begin value="25200"/></time></configuration>"#).unwrap();
        let (g, left) = read_sumocfg(&cfg, &Places::without_network()).unwrap();
        assert_eq!(left.starts_at_s, 25200.0);
        assert_eq!(g.profile, [vec![6.0, 60.0], vec![0.0, 60.0]]);
    }

    #[test]
    fn a_configuration_s_begin_and_end_bound_its_demand_as_sumo_inserts_it() {
        // sumo-rl's ingolstadt21 ends at 16:00 + 1 h with trips departing at its end and after:
        // SUMO never inserts them, nor those before its begin. Begin 25500 (07:05): windows
        // count from there. The flow's 0.2 veh/s over 25200..26700 puts 300 s (60 vehicles)
        // before the begin and 300 s after the end; 600 s in window 0 (720 veh/h) and 300 s in
        // window 1, which the end cuts to those 300 s: 60 vehicles, still 720 veh/h. Vehicles at
        // 25400 and 26400 are out, at 25500 and 26399 in, one per window (6 veh/h, 12 in the
        // half window).
        let text = r#"<routes><route id="r" edges="y x"/>
<vehicle id="a" depart="25400" route="r"/><vehicle id="b" depart="25500" route="r"/>
<vehicle id="c" depart="26399" route="r"/><vehicle id="d" depart="26400" route="r"/>
<flow id="f" begin="25200" end="26700" vehsPerHour="720" from="x" to="y"/></routes>"#;
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.rou.xml"), text).unwrap();
        let cfg = |name: &str, time: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, format!(r#"<configuration><input><net-file value="n.net.xml"/><route-files value="a.rou.xml"/></input><time>{time}</time></configuration>"#)).unwrap();
            read_sumocfg(&p, &Places::without_network())
        };
        let (g, left) = cfg("span.sumocfg", r#"<begin value="25500"/><end value="26400"/>"#).unwrap();
        assert_eq!(g.profile, [vec![6.0, 720.0], vec![12.0, 720.0]]);
        assert_eq!((g.pairs[0].veh_per_hour, g.pairs[1].veh_per_hour), (9.0, 720.0));
        assert_eq!((left.before_begin, left.after_end, left.starts_at_s), (61.0, 61.0, 25500.0));
        let said = left.describe().unwrap();
        assert!(said.contains("starts at 07:05:00") && said.contains("61 vehicles that depart before"), "{said}");
        assert!(said.contains("61 vehicles that depart at or after the configuration's <end>"), "{said}");
        // SUMO's default end, -1: until the demand ends, two windows from 25500 with the flow's
        // 120 vehicles each, and c and d in the second.
        let (g, left) = cfg("open.sumocfg", r#"<begin value="25500"/><end value="-1"/>"#).unwrap();
        assert_eq!(g.profile, [vec![6.0, 720.0], vec![12.0, 720.0]]);
        assert_eq!(left.after_end, 0.0);
        // An end 40 min after the begin, after the demand: the windows up to it are empty, so
        // an episode that runs on sees no more cars, as in SUMO (sumo-rl's arterial4x4 ends its
        // demand at 50 min of 60; its 4x4loop inserts 200 vehicles at 0 s of 100000).
        let (g, _) = cfg("long.sumocfg", r#"<begin value="25500"/><end value="27900"/>"#).unwrap();
        assert_eq!(g.profile, [vec![6.0, 720.0], vec![12.0, 720.0], vec![0.0, 0.0], vec![0.0, 0.0]]);
        assert_eq!((g.pairs[0].veh_per_hour, g.pairs[1].veh_per_hour), (4.5, 360.0));
        // Padded up to a day at most.
        let (g, _) = cfg("week.sumocfg", r#"<begin value="25500"/><end value="1000000"/>"#).unwrap();
        assert_eq!(g.profile.len(), 144);
        let err = cfg("back.sumocfg", r#"<begin value="25500"/><end value="25500"/>"#).unwrap_err().to_string();
        assert!(err.contains("its <end> (25500 s) is not after its <begin> (25500 s)"), "{err}");
        // Nothing inside the span: no car, and why (the 4 vehicles and the flow's 300).
        let err = cfg("late.sumocfg", r#"<begin value="30000"/>"#).unwrap_err().to_string();
        assert!(
            err.contains("no vehicles, trips or flows of cars") && err.contains("304 vehicles that depart before"),
            "{err}"
        );
    }

    #[test]
    fn a_configuration_s_map_matching_distance_reaches_positions_farther_away() {
        // x runs east from (0,0) to (100,0), y on to (200,0). (180,150) is 150 m from y: beyond
        // SUMO's default 100 m, within the 200 m the configuration sets.
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(
            d.join("n.net.xml"),
            r#"<net><junction id="a" type="priority" x="0" y="0"/><junction id="b" type="priority" x="100" y="0"/>
  <junction id="c" type="dead_end" x="200" y="0"/>
  <edge id="x" from="a" to="b"><lane id="x_0" index="0" speed="10" length="100" shape="0,0 100,0"/></edge>
  <edge id="y" from="b" to="c"><lane id="y_0" index="0" speed="10" length="100" shape="100,0 200,0"/></edge>
  <connection from="x" to="y" fromLane="0" toLane="0"/></net>"#,
        )
        .unwrap();
        let trips = d.join("far.trips.xml");
        std::fs::write(&trips, r#"<routes><trip id="t" depart="0" fromXY="50,-5" toXY="180,150"/></routes>"#).unwrap();
        let places = Places::of_network(&d.join("n.net.xml"));
        let alone = read(&trips, &VehicleTypes::builtin(), &mut places.clone()).unwrap_err().to_string();
        assert!(alone.contains("no lane for cars within 100 m"), "{alone}");
        // A configuration of the trips with `processing` as its <processing> options.
        let config = |processing: &str| {
            let path = d.join("far.sumocfg");
            std::fs::write(
                &path,
                format!(
                    r#"<configuration><input><route-files value="far.trips.xml"/></input>
  <processing>{processing}</processing></configuration>"#
                ),
            )
            .unwrap();
            read_sumocfg(&path, &places)
        };
        let cfg = |value: &str| config(&format!(r#"<mapmatch.distance value="{value}"/>"#));
        let (g, _) = cfg("200").unwrap();
        assert_eq!((g.pairs[0].origin.as_str(), g.pairs[0].dest.as_str()), ("x", "y"));
        let near = cfg("120").unwrap_err().to_string();
        assert!(near.contains("within 120 m"), "{near}");
        let bad = cfg("far").unwrap_err().to_string();
        assert!(bad.contains("far.sumocfg") && bad.contains("mapmatch.distance"), "{bad}");
        // With --mapmatch.junctions a point stands for the nearer end of its edge: (50,-5) is as
        // near a as b, so b (the end x enters), whose road out is y; (180,150) is nearer c, the
        // end of y. So y to y.
        let junctions =
            |value: &str| config(&format!(r#"<mapmatch.distance value="200"/><mapmatch.junctions value="{value}"/>"#));
        let (g, _) = junctions("true").unwrap();
        assert_eq!((g.pairs[0].origin.as_str(), g.pairs[0].dest.as_str()), ("y", "y"));
        let (g, _) = junctions("false").unwrap();
        assert_eq!((g.pairs[0].origin.as_str(), g.pairs[0].dest.as_str()), ("x", "y"));
        let bad = junctions("maybe").unwrap_err().to_string();
        assert!(bad.contains("mapmatch.junctions") && bad.contains("not true or false"), "{bad}");
    }

    #[test]
    fn demand_file_names() {
        assert_eq!(group_name(Path::new("d/peak.rou.xml")).as_deref(), Some("peak"));
        assert_eq!(group_name(Path::new("d/am.trips.xml")).as_deref(), Some("am"));
        assert_eq!(group_name(Path::new("d/N_to_S.csv")).as_deref(), Some("N_to_S"));
        assert_eq!(group_name(Path::new("d/city.sumocfg")).as_deref(), Some("city"));
        assert_eq!(group_name(Path::new("d/groups.toml")), None);
        assert_eq!(group_name(Path::new("d/.csv")), None);
    }
}
