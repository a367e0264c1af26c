//! The generated 5x5 grid and demand groups against the authors' files in ../shared (skipped,
//! with a message, when absent).
use networks::grid5x5;
use quick_xml::events::Event;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

#[derive(Default, Debug)]
struct Net {
    /// Non-internal edge id -> number of lanes.
    edges: BTreeMap<String, usize>,
    /// Lane id -> length, internal lanes only.
    internal_lengths: BTreeMap<String, f64>,
    /// Signal -> controlled incoming lanes in link order, deduplicated.
    controlled: BTreeMap<String, Vec<String>>,
}

fn attr(e: &quick_xml::events::BytesStart, name: &[u8]) -> Option<String> {
    e.attributes().flatten().find(|a| a.key.as_ref() == name).map(|a| String::from_utf8_lossy(&a.value).into_owned())
}

fn parse(path: &Path) -> Net {
    let mut reader = quick_xml::Reader::from_file(path).expect("readable net");
    let mut buf = Vec::new();
    let mut net = Net::default();
    let mut current_edge: Option<(String, bool)> = None;
    let mut links: HashMap<String, Vec<(usize, String)>> = HashMap::new();
    loop {
        match reader.read_event_into(&mut buf).expect("valid xml") {
            Event::Eof => break,
            Event::Start(e) | Event::Empty(e) => match e.name().as_ref() {
                b"edge" => {
                    let id = attr(&e, b"id").unwrap_or_default();
                    let internal = attr(&e, b"function").as_deref() == Some("internal");
                    if !internal {
                        net.edges.insert(id.clone(), 0);
                    }
                    current_edge = Some((id, internal));
                }
                b"lane" => {
                    if let Some((edge, internal)) = &current_edge {
                        if *internal {
                            let len = attr(&e, b"length").and_then(|l| l.parse().ok()).unwrap_or(f64::NAN);
                            net.internal_lengths.insert(attr(&e, b"id").unwrap_or_default(), len);
                        } else if let Some(n) = net.edges.get_mut(edge) {
                            *n += 1;
                        }
                    }
                }
                b"connection" => {
                    if let (Some(tl), Some(idx)) = (attr(&e, b"tl"), attr(&e, b"linkIndex")) {
                        let lane = format!(
                            "{}_{}",
                            attr(&e, b"from").unwrap_or_default(),
                            attr(&e, b"fromLane").unwrap_or_default()
                        );
                        links.entry(tl).or_default().push((idx.parse().unwrap_or(usize::MAX), lane));
                    }
                }
                _ => {}
            },
            _ => {}
        }
        buf.clear();
    }
    for (tl, mut v) in links {
        v.sort();
        let mut lanes: Vec<String> = Vec::new();
        for (_, l) in v {
            if !lanes.contains(&l) {
                lanes.push(l);
            }
        }
        net.controlled.insert(tl, lanes);
    }
    net
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn generated_grid_matches_the_authors_network() {
    let reference = integration_tests::shared_data("grid5x5/reference/authors_exp.net.xml");
    let dir = tempfile::tempdir().unwrap();
    let ours = grid5x5::generate_into(dir.path(), &libsumo::sumo_binary("netconvert")).expect("netconvert succeeds");
    let (a, b) = (parse(&ours), parse(&reference));
    assert_eq!(a.edges, b.edges, "edge ids and lane counts");
    assert_eq!(a.edges.len(), 120);
    assert_eq!(
        a.internal_lengths.keys().collect::<Vec<_>>(),
        b.internal_lengths.keys().collect::<Vec<_>>(),
        "internal lane ids"
    );
    for (lane, len) in &a.internal_lengths {
        let other = b.internal_lengths[lane];
        assert!((len - other).abs() <= 0.5, "internal lane {lane}: {len} vs {other}");
    }
    assert_eq!(a.controlled.len(), 25);
    assert_eq!(a.controlled, b.controlled, "controlled lanes per signal in link order");
    assert_eq!(
        a.controlled["nt13"],
        ["nt18_nt13_0", "nt14_nt13_0", "nt14_nt13_1", "nt8_nt13_0", "nt12_nt13_0", "nt12_nt13_1"]
    );
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn generated_demand_groups_match_the_authors_groups() {
    let dir = integration_tests::shared_data("grid5x5/demand");
    for (k, name) in grid5x5::demand::GROUP_NAMES.iter().enumerate() {
        let ours = grid5x5::demand::training_group(k + 1);
        let theirs = networks::DemandGroup::read_csv(&dir.join(format!("{name}.csv"))).unwrap();
        // Same key set (all 2972 pairs of the universal set).
        let mut ka: Vec<_> = ours.pairs.iter().map(|p| (&p.origin, &p.dest)).collect();
        let mut kb: Vec<_> = theirs.pairs.iter().map(|p| (&p.origin, &p.dest)).collect();
        ka.sort();
        kb.sort();
        assert_eq!(ka, kb, "{name}: OD key set");
        // Active pairs: ours by rule; theirs are the pairs near the base rate. Background rates
        // (max(0, N(0.5, 1))) rarely pass 0.75 x base, so allow a few strays on the two groups
        // whose base rate (3.47) is within background range.
        let active = grid5x5::demand::active_pairs(name);
        let base = grid5x5::demand::ACTIVE_FLOW / active.len() as f64;
        let high: std::collections::HashSet<(String, String)> = theirs
            .pairs
            .iter()
            .filter(|p| p.veh_per_hour >= 0.75 * base)
            .map(|p| (p.origin.to_string(), p.dest.to_string()))
            .collect();
        for pair in &active {
            assert!(high.contains(pair), "{name}: our active pair {pair:?} is not active in the authors' file");
        }
        let strays = high.len() - active.len();
        assert!(strays <= active.len() / 50 + 1, "{name}: {strays} high-rate pairs outside our active set");
        let (ta, tb) = (ours.total(), theirs.total());
        assert!((ta - tb).abs() <= 0.05 * tb, "{name}: total {ta:.1} vs {tb:.1} veh/h");
    }
}
