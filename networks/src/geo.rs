//! Positions on the network, for trips that give their ends as coordinates: `fromXY`/`toXY` in
//! the network's own metres, `fromLonLat`/`toLonLat` in degrees through the network's UTM
//! projection (its `<location>`: `projParameter="+proj=utm +zone=…"` and `netOffset`, as
//! netconvert writes an OpenStreetMap import). A point goes on an edge as SUMO's map matching
//! puts it there: among the lanes its vehicle may use whose bounding boxes reach a square of
//! half-width 10 m around the point, the one whose shape passes closest (in the plane); when
//! none does, the square doubles, up to the map-matching distance (`--mapmatch.distance`:
//! 100 m, or what a SUMO configuration sets), beyond which the point has no edge. So a long lane whose box covers the point can win
//! over a nearer short one found only in a wider square, as in SUMO. A lane inside a junction
//! stands for the edge it leads onto, unless cars may not use that edge (SUMO would put the trip
//! there and then refuse its departure). Checked against bare `sumo` (tests/wild_networks.rs).
use quick_xml::events::Event;
use std::collections::HashMap;

use crate::net_file::{admits_passenger, attr};

/// SUMO's default `--mapmatch.distance` (metres).
pub const MAP_MATCH_M: f64 = 100.0;

/// A network's projection from longitude/latitude to its x/y.
#[derive(Debug, Clone, PartialEq)]
enum Projection {
    /// `projParameter="!"`: the network has no geographic reference.
    None,
    /// Universal Transverse Mercator on WGS84 (GRS80 differs from it by far below a millimetre).
    Utm { zone: u32, south: bool },
    /// A PROJ string this reader does not project (kept for the message).
    Other(String),
}

impl Projection {
    fn parse(proj: &str) -> Projection {
        let words: Vec<&str> = proj.split_whitespace().collect();
        if proj.trim() == "!" || words.is_empty() {
            return Projection::None;
        }
        let value = |key: &str| words.iter().find_map(|w| w.strip_prefix(key)?.strip_prefix('='));
        let ellipsoid_ok = value("+ellps").is_none_or(|e| e == "WGS84" || e == "GRS80")
            && value("+datum").is_none_or(|d| d == "WGS84");
        match (value("+proj"), value("+zone").and_then(|z| z.parse::<u32>().ok())) {
            (Some("utm"), Some(zone)) if (1..=60).contains(&zone) && ellipsoid_ok => {
                Projection::Utm { zone, south: words.contains(&"+south") }
            }
            _ => Projection::Other(proj.to_string()),
        }
    }
}

/// Easting and northing (metres) of a point in UTM zone `zone` on WGS84: the transverse Mercator
/// series of Snyder, *Map Projections — A Working Manual* (1987), eqs. 8-9 to 8-10 and 3-21,
/// accurate to millimetres within a zone.
fn utm(lon_deg: f64, lat_deg: f64, zone: u32, south: bool) -> (f64, f64) {
    const A: f64 = 6_378_137.0;
    const F: f64 = 1.0 / 298.257_223_563;
    const K0: f64 = 0.9996;
    let e2 = F * (2.0 - F);
    let ep2 = e2 / (1.0 - e2);
    let (e4, e6) = (e2 * e2, e2 * e2 * e2);
    let phi = lat_deg.to_radians();
    let lon0 = (zone as f64 * 6.0 - 183.0).to_radians();
    let (sin, cos, tan) = (phi.sin(), phi.cos(), phi.tan());
    let n = A / (1.0 - e2 * sin * sin).sqrt();
    let t = tan * tan;
    let c = ep2 * cos * cos;
    let a = cos * (lon_deg.to_radians() - lon0);
    let m = A
        * ((1.0 - e2 / 4.0 - 3.0 * e4 / 64.0 - 5.0 * e6 / 256.0) * phi
            - (3.0 * e2 / 8.0 + 3.0 * e4 / 32.0 + 45.0 * e6 / 1024.0) * (2.0 * phi).sin()
            + (15.0 * e4 / 256.0 + 45.0 * e6 / 1024.0) * (4.0 * phi).sin()
            - (35.0 * e6 / 3072.0) * (6.0 * phi).sin());
    let easting = K0
        * n
        * (a + (1.0 - t + c) * a.powi(3) / 6.0 + (5.0 - 18.0 * t + t * t + 72.0 * c - 58.0 * ep2) * a.powi(5) / 120.0)
        + 500_000.0;
    let northing = K0
        * (m + n
            * tan
            * (a * a / 2.0
                + (5.0 - t + 9.0 * c + 4.0 * c * c) * a.powi(4) / 24.0
                + (61.0 - 58.0 * t + t * t + 600.0 * c - 330.0 * ep2) * a.powi(6) / 720.0));
    (easting, if south { northing + 10_000_000.0 } else { northing })
}

/// The distance from `p` to the polyline `shape` (a single point when it has one).
fn distance_to_shape(p: [f64; 2], shape: &[[f64; 2]]) -> f64 {
    let segment = |a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let s = if len2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        (p[0] - a[0] - s * dx).hypot(p[1] - a[1] - s * dy)
    };
    match shape {
        [] => f64::INFINITY,
        [only] => segment(*only, *only),
        _ => shape.windows(2).map(|w| segment(w[0], w[1])).fold(f64::INFINITY, f64::min),
    }
}

/// `"x,y x,y …"` (a z after each x,y is allowed and ignored).
fn parse_shape(text: &str) -> Option<Vec<[f64; 2]>> {
    text.split_whitespace()
        .map(|point| {
            let mut coords = point.split(',').map(|c| c.trim().parse::<f64>().ok().filter(|v| v.is_finite()));
            Some([coords.next()??, coords.next()??])
        })
        .collect()
}

/// One position as a trip gives it (`"x,y"`, or `"lon,lat"`); of several (SUMO reads a list),
/// the first for an origin and the last for a destination.
pub fn parse_position(text: &str, origin: bool) -> Option<[f64; 2]> {
    let points = parse_shape(text)?;
    if origin {
        points.first().copied()
    } else {
        points.last().copied()
    }
}

/// The car lanes of a network with their shapes, each standing for the road edge a car on it
/// drives onto next (itself, for a road lane), and the network's projection.
pub struct LaneMap {
    /// (edge, shape, bounding box [xmin, ymin, xmax, ymax] in single precision, as SUMO's
    /// R-tree keeps it).
    lanes: Vec<(String, Vec<[f64; 2]>, [f32; 4])>,
    /// The lanes whose boxes reach each [`CELL_M`] square of the plane, in file order: a
    /// search looks only at the cells its square reaches (a city has many lanes and a route
    /// file many points).
    cells: HashMap<(i64, i64), Vec<usize>>,
    /// Lanes whose boxes span more than [`MAX_CELLS_PER_LANE`] cells (a malformed shape, or a
    /// lane kilometres long on the diagonal): every search looks at them.
    wide: Vec<usize>,
    offset: [f64; 2],
    projection: Projection,
}

/// The side of a cell of [`LaneMap`]'s index (metres).
const CELL_M: f64 = 100.0;

/// The most cells one lane is filed under.
const MAX_CELLS_PER_LANE: u128 = 4096;

/// The cells a box [xmin, ymin, xmax, ymax] reaches, as ranges of column and row.
fn cell_span(b: [f32; 4]) -> (std::ops::RangeInclusive<i64>, std::ops::RangeInclusive<i64>) {
    let cell = |v: f32| (v as f64 / CELL_M).floor() as i64;
    (cell(b[0])..=cell(b[2]), cell(b[1])..=cell(b[3]))
}

impl LaneMap {
    /// Reads the lanes, junction-internal lanes, the connections out of internal lanes and the
    /// `<location>` of a network file's text.
    pub fn parse(text: &str) -> Result<LaneMap, String> {
        let mut reader = quick_xml::Reader::from_str(text);
        // In file order (SUMO's own order, in which it meets ties): a road lane by its edge, an
        // internal lane by its own id (whether it is a road's), with its shape.
        let mut lanes: Vec<(String, bool, Vec<[f64; 2]>)> = Vec::new();
        // Out of internal edge e's lane k: the edge and lane it continues on.
        let mut next: HashMap<(String, String), (String, String)> = HashMap::new();
        let (mut offset, mut projection) = ([0.0, 0.0], Projection::None);
        // The edge whose lanes follow and whether it is a road (else internal); None elsewhere.
        let mut inside: Option<(String, bool)> = None;
        loop {
            let e = match reader.read_event().map_err(|e| format!("malformed XML: {e}"))? {
                Event::Eof => break,
                Event::Start(e) | Event::Empty(e) => e,
                Event::End(end) if end.name().as_ref() == b"edge" => {
                    inside = None;
                    continue;
                }
                _ => continue,
            };
            match e.name().as_ref() {
                b"location" => {
                    if let Some(o) =
                        attr(&e, b"netOffset").and_then(|o| parse_shape(&o)).and_then(|o| o.first().copied())
                    {
                        offset = o;
                    }
                    projection = Projection::parse(&attr(&e, b"projParameter").unwrap_or_default());
                }
                b"edge" => {
                    let id = attr(&e, b"id").unwrap_or_default();
                    inside = match attr(&e, b"function").as_deref() {
                        None | Some("normal") => Some((id, true)),
                        Some("internal") => Some((id, false)),
                        Some(_) => None,
                    };
                }
                b"lane" => {
                    let Some((edge, is_road)) = &inside else { continue };
                    if !admits_passenger(attr(&e, b"allow").as_deref(), attr(&e, b"disallow").as_deref()) {
                        continue;
                    }
                    let shape = attr(&e, b"shape").and_then(|s| parse_shape(&s)).filter(|s| !s.is_empty());
                    let Some(shape) = shape else { continue };
                    if *is_road {
                        lanes.push((edge.clone(), true, shape));
                    } else if let Some(id) = attr(&e, b"id") {
                        lanes.push((id, false, shape));
                    }
                }
                b"connection" => {
                    let (Some(from), Some(to)) = (attr(&e, b"from"), attr(&e, b"to")) else { continue };
                    if from.starts_with(':') {
                        let lane = |name: &[u8]| attr(&e, name).unwrap_or_default();
                        next.entry((from, lane(b"fromLane"))).or_insert((to, lane(b"toLane")));
                    }
                }
                _ => {}
            }
        }
        // An internal lane's id is `<edge>_<index>`; follow it through the junction (internal
        // junctions chain a few) to the road edge it joins.
        let road_edges: std::collections::HashSet<String> = lanes.iter().filter(|l| l.1).map(|l| l.0.clone()).collect();
        let lead_to = |lane_id: &str| {
            let (mut edge, mut lane) = lane_id.rsplit_once('_').map(|(e, k)| (e.to_string(), k.to_string()))?;
            for _ in 0..16 {
                let (to, to_lane) = next.get(&(edge, lane))?;
                if road_edges.contains(to.as_str()) {
                    return Some(to.clone());
                }
                (edge, lane) = (to.clone(), to_lane.clone());
            }
            None
        };
        let lanes = lanes.into_iter().filter_map(|(id, is_road, shape)| {
            let edge = if is_road { id } else { lead_to(&id)? };
            Some((edge, shape))
        });
        let boxed = |(edge, shape): (String, Vec<[f64; 2]>)| {
            let (xs, ys) = (shape.iter().map(|p| p[0]), shape.iter().map(|p| p[1]));
            let bounds = [
                xs.clone().fold(f64::INFINITY, f64::min) as f32,
                ys.clone().fold(f64::INFINITY, f64::min) as f32,
                xs.fold(f64::NEG_INFINITY, f64::max) as f32,
                ys.fold(f64::NEG_INFINITY, f64::max) as f32,
            ];
            (edge, shape, bounds)
        };
        let lanes: Vec<_> = lanes.map(boxed).collect();
        let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        let mut wide = Vec::new();
        for (i, (_, _, b)) in lanes.iter().enumerate() {
            let (columns, rows) = cell_span(*b);
            let count = |r: &std::ops::RangeInclusive<i64>| (*r.end() as i128 - *r.start() as i128 + 1) as u128;
            if count(&columns) * count(&rows) > MAX_CELLS_PER_LANE {
                wide.push(i);
                continue;
            }
            for c in columns {
                for r in rows.clone() {
                    cells.entry((c, r)).or_default().push(i);
                }
            }
        }
        Ok(LaneMap { lanes, cells, wide, offset, projection })
    }

    /// The road edge SUMO maps `point` to (the module's rule), with its lane's distance from the
    /// point; `None` when no car lane comes within `reach_m` (`--mapmatch.distance`,
    /// [`MAP_MATCH_M`] unless a configuration sets it). Ties go to the lane listed
    /// first in the file (SUMO breaks them by where it keeps the lanes in memory, which mostly
    /// follows the file: an internal lane, listed before the roads, then wins over the road
    /// whose end it touches).
    pub fn nearest_edge(&self, point: [f64; 2], reach_m: f64) -> Option<(&str, f64)> {
        let mut half = reach_m.min(10.0);
        loop {
            let square = [
                (point[0] - half) as f32,
                (point[1] - half) as f32,
                (point[0] + half) as f32,
                (point[1] + half) as f32,
            ];
            // (distance, lane index): the nearest, the first listed among equals.
            let mut best: Option<(f64, usize)> = None;
            let (columns, rows) = cell_span(square);
            let near = columns.flat_map(|c| rows.clone().map(move |r| (c, r)));
            let filed = near.flat_map(|cell| self.cells.get(&cell).map(Vec::as_slice).unwrap_or_default());
            for &i in filed.chain(&self.wide) {
                let (_, shape, b) = &self.lanes[i];
                let overlaps = b[0] <= square[2] && square[0] <= b[2] && b[1] <= square[3] && square[1] <= b[3];
                if overlaps {
                    let d = distance_to_shape(point, shape);
                    if best.is_none_or(|(bd, bi)| d < bd || (d == bd && i < bi)) {
                        best = Some((d, i));
                    }
                }
            }
            if let Some((d, i)) = best {
                return Some((self.lanes[i].0.as_str(), d));
            }
            if half >= reach_m {
                return None;
            }
            half = (half * 2.0).min(reach_m);
        }
    }

    /// The box [xmin, ymin, xmax, ymax] around every car lane (zeros when there is none).
    pub fn bounds(&self) -> [f64; 4] {
        if self.lanes.is_empty() {
            return [0.0; 4];
        }
        let fold =
            |k: usize, f: fn(f64, f64) -> f64, start: f64| self.lanes.iter().map(|l| l.2[k] as f64).fold(start, f);
        [
            fold(0, f64::min, f64::INFINITY),
            fold(1, f64::min, f64::INFINITY),
            fold(2, f64::max, f64::NEG_INFINITY),
            fold(3, f64::max, f64::NEG_INFINITY),
        ]
    }

    /// The network's x/y of a longitude and latitude (degrees), or why it has none.
    pub fn to_xy(&self, lon_lat: [f64; 2]) -> Result<[f64; 2], String> {
        let [lon, lat] = lon_lat;
        if !(-180.0..=180.0).contains(&lon) || !(-90.0..=90.0).contains(&lat) {
            return Err(format!("{lon},{lat} is not a longitude,latitude in degrees"));
        }
        match &self.projection {
            Projection::Utm { .. } if !(-80.0..=84.0).contains(&lat) => {
                Err(format!("latitude {lat} is outside UTM's range (80° S to 84° N)"))
            }
            Projection::Utm { zone, south } => {
                let (e, n) = utm(lon, lat, *zone, *south);
                Ok([e + self.offset[0], n + self.offset[1]])
            }
            Projection::None => Err("the network has no geographic projection (its <location> has \
                                     projParameter=\"!\"), so a longitude/latitude has no place on it; \
                                     give the position as fromXY/toXY"
                .into()),
            Projection::Other(p) => Err(format!(
                "the network's projection {p:?} is not one drmarl reads (UTM on WGS84, as netconvert writes \
                 for OpenStreetMap, is); give the position as fromXY/toXY"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utm_matches_sumo_on_monaco() {
        // Monaco's <location> (../shared/data/monaco/most.net.xml), and the x/y SUMO 1.28 gives
        // these points (TraCI simulation.convertGeo(lon, lat, fromGeo=True) on that network).
        let map = LaneMap::parse(
            r#"<net><location netOffset="-372770.12,-4843872.33" projParameter="+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs"/></net>"#,
        )
        .unwrap();
        let sumo = [
            ([7.42, 43.74], [2.181662906310521, 336.55182410031557]),
            ([7.4255, 43.7401], [445.27905211097095, 339.22684918157756]),
            ([7.4299, 43.7451], [810.1119852743577, 887.8262434732169]),
            ([7.4201, 43.7371], [4.092264851089567, 14.310853431001306]),
        ];
        for (lon_lat, want) in sumo {
            let got = map.to_xy(lon_lat).unwrap();
            assert!(
                (got[0] - want[0]).abs() < 0.01 && (got[1] - want[1]).abs() < 0.01,
                "{lon_lat:?}: {got:?} vs {want:?}"
            );
        }
    }

    #[test]
    fn utm_is_symmetric_about_the_central_meridian_and_the_equator() {
        // Zone 32's central meridian is 9° E: 1° either side is equally far east and west of
        // 500 km; the southern hemisphere counts north from 10 000 km below the equator.
        let (e1, n1) = utm(10.0, 45.0, 32, false);
        let (e2, n2) = utm(8.0, 45.0, 32, false);
        assert!(((e1 - 500_000.0) + (e2 - 500_000.0)).abs() < 1e-6 && (n1 - n2).abs() < 1e-6);
        let (es, ns) = utm(10.0, -45.0, 32, true);
        assert!((es - e1).abs() < 1e-6 && (ns - (10_000_000.0 - n1)).abs() < 1e-6);
        // 1° of longitude at 45° is about 78.8 km on the sphere; UTM scales by 0.9996.
        assert!((e1 - 500_000.0 - 78_870.0).abs() < 200.0, "{e1}");
    }

    #[test]
    fn projections_other_than_utm_on_wgs84_are_named() {
        assert_eq!(Projection::parse("!"), Projection::None);
        assert_eq!(
            Projection::parse("+proj=utm +zone=33 +south +ellps=WGS84"),
            Projection::Utm { zone: 33, south: true }
        );
        assert!(matches!(Projection::parse("+proj=utm +zone=33 +ellps=bessel"), Projection::Other(_)));
        assert!(matches!(Projection::parse("+proj=tmerc +lat_0=0"), Projection::Other(_)));
        let map = LaneMap::parse(r#"<net><location netOffset="0,0" projParameter="!"/></net>"#).unwrap();
        assert!(map.to_xy([7.0, 43.0]).unwrap_err().contains("no geographic projection"));
        assert!(map.to_xy([700.0, 43.0]).unwrap_err().contains("not a longitude,latitude"));
    }

    #[test]
    fn the_nearest_car_lane_wins_and_an_internal_lane_stands_for_the_edge_it_leads_onto() {
        // Road a runs east along y = 0 to junction c at x = 100, road b on from x = 110; road bus
        // parallels a at y = 5 but admits buses only; the internal lane :c_0_0 crosses c.
        let map = LaneMap::parse(
            r#"<net>
  <edge id=":c_0" function="internal"><lane id=":c_0_0" index="0" length="10" shape="100,0 110,0"/></edge>
  <edge id="a" from="w" to="c"><lane id="a_0" index="0" length="100" shape="0,0 100,0"/></edge>
  <edge id="b" from="c" to="e"><lane id="b_0" index="0" length="100" shape="110,0 210,0"/></edge>
  <edge id="bus" from="w" to="c"><lane id="bus_0" index="0" allow="bus" length="100" shape="0,5 100,5"/></edge>
  <connection from="a" to="b" fromLane="0" toLane="0" via=":c_0_0"/>
  <connection from=":c_0" to="b" fromLane="0" toLane="0"/>
</net>"#,
        )
        .unwrap();
        assert_eq!(
            map.nearest_edge([50.0, 4.0], MAP_MATCH_M),
            Some(("a", 4.0)),
            "the bus lane is nearer but not for cars"
        );
        assert_eq!(
            map.nearest_edge([105.0, -1.0], MAP_MATCH_M).map(|e| e.0),
            Some("b"),
            "inside the junction: where it leads"
        );
        assert_eq!(map.nearest_edge([150.0, 99.0], MAP_MATCH_M).map(|e| e.0), Some("b"));
        assert_eq!(map.nearest_edge([150.0, 101.0], MAP_MATCH_M), None, "beyond 100 m");
        // A configuration's --mapmatch.distance moves the limit both ways.
        assert_eq!(map.nearest_edge([150.0, 101.0], 200.0), Some(("b", 101.0)));
        assert_eq!(map.nearest_edge([150.0, 99.0], 50.0), None);
        assert_eq!(map.nearest_edge([150.0, 45.0], 50.0).map(|e| e.0), Some("b"));
        // 9 m below a's middle, a's box is within 10 m; the bus lane's would be too, but not for
        // cars. At x = -15 the 10 m square misses every box; at 20 m it reaches a's start, 15 m
        // away, though a lane farther along (b, c…) would still lose to it.
        assert_eq!(map.nearest_edge([50.0, -9.0], MAP_MATCH_M), Some(("a", 9.0)));
        assert_eq!(map.nearest_edge([-15.0, 0.0], MAP_MATCH_M), Some(("a", 15.0)));
    }

    #[test]
    fn a_lane_whose_box_covers_the_point_wins_over_a_nearer_one_found_farther_out() {
        // SUMO's map matching, which this follows: the diagonal's box covers (90, 10), so the 10 m
        // square finds it (56.6 m away) and stops, before the 20 m square would reach the short
        // lane 25 m below the point.
        let map = LaneMap::parse(
            r#"<net>
  <edge id="diagonal" from="a" to="b"><lane id="diagonal_0" index="0" length="141" shape="0,0 100,100"/></edge>
  <edge id="short" from="c" to="d"><lane id="short_0" index="0" length="1" shape="90,-15 91,-15"/></edge>
</net>"#,
        )
        .unwrap();
        let (edge, d) = map.nearest_edge([90.0, 10.0], MAP_MATCH_M).unwrap();
        assert_eq!(edge, "diagonal");
        assert!((d - 80.0 / 2f64.sqrt()).abs() < 1e-9, "{d}");
        assert_eq!(
            map.nearest_edge([90.0, -5.0], MAP_MATCH_M).map(|e| e.0),
            Some("short"),
            "both boxes in reach: the nearer"
        );
    }

    #[test]
    fn the_cell_index_finds_what_a_scan_of_every_lane_finds() {
        // 300 random lanes (short and long, across negative and positive coordinates and cell
        // borders) and 3000 random points: the indexed search against the same rule over all.
        let mut state: u64 = 3;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut net = String::from("<net>\n");
        for k in 0..300 {
            let (x, y) = (-1000.0 + 2000.0 * uniform(), -1000.0 + 2000.0 * uniform());
            let len = if k % 10 == 0 { 900.0 } else { 60.0 };
            let (dx, dy) = (len * (uniform() - 0.5), len * (uniform() - 0.5));
            net += &format!(
                "<edge id=\"e{k}\" from=\"a\" to=\"b\"><lane id=\"e{k}_0\" index=\"0\" length=\"1\" \
                 shape=\"{x},{y} {},{} {},{}\"/></edge>\n",
                x + dx,
                y + dy,
                x + dx + 10.0,
                y
            );
        }
        let map = LaneMap::parse(&(net + "</net>")).unwrap();
        let scan = |point: [f64; 2]| {
            let mut half = 10.0;
            loop {
                let sq = [point[0] - half, point[1] - half, point[0] + half, point[1] + half].map(|v| v as f32);
                let mut best: Option<(&str, f64)> = None;
                for (edge, shape, b) in &map.lanes {
                    if b[0] <= sq[2] && sq[0] <= b[2] && b[1] <= sq[3] && sq[1] <= b[3] {
                        let d = distance_to_shape(point, shape);
                        if best.is_none_or(|b| d < b.1) {
                            best = Some((edge.as_str(), d));
                        }
                    }
                }
                if best.is_some() || half >= MAP_MATCH_M {
                    return best;
                }
                half = (half * 2.0).min(MAP_MATCH_M);
            }
        };
        let mut found = 0;
        for _ in 0..3000 {
            let p = [-1100.0 + 2200.0 * uniform(), -1100.0 + 2200.0 * uniform()];
            assert_eq!(map.nearest_edge(p, MAP_MATCH_M), scan(p), "{p:?}");
            found += map.nearest_edge(p, MAP_MATCH_M).is_some() as usize;
        }
        assert!(found > 1000 && found < 3000, "both kinds of point: {found} found");
    }

    #[test]
    fn a_lane_too_wide_to_file_is_still_found_and_costs_no_memory() {
        // A shape a billion metres across (a malformed file) would span 10^14 cells.
        let map = LaneMap::parse(
            r#"<net><edge id="far" from="a" to="b"><lane id="far_0" index="0" length="1" shape="0,0 1e9,1e9"/></edge>
  <edge id="near" from="a" to="b"><lane id="near_0" index="0" length="1" shape="500,400 600,400"/></edge></net>"#,
        )
        .unwrap();
        assert_eq!(map.wide, [0]);
        assert_eq!(map.nearest_edge([550.0, 550.0], MAP_MATCH_M).map(|e| e.0), Some("far"), "0 m from the diagonal");
        assert_eq!(map.nearest_edge([550.0, 405.0], MAP_MATCH_M).map(|e| e.0), Some("near"));
    }

    #[test]
    fn utm_is_refused_outside_its_latitudes() {
        let map =
            LaneMap::parse(r#"<net><location netOffset="0,0" projParameter="+proj=utm +zone=32"/></net>"#).unwrap();
        assert!(map.to_xy([9.0, 84.0]).is_ok());
        assert!(map.to_xy([9.0, 85.0]).unwrap_err().contains("outside UTM's range"));
    }

    #[test]
    fn positions_parse_as_sumo_lists_them() {
        assert_eq!(parse_position("1,2 3,4,5", true), Some([1.0, 2.0]));
        assert_eq!(parse_position("1,2 3,4,5", false), Some([3.0, 4.0]));
        assert_eq!(parse_position("1;2", true), None);
    }
}
