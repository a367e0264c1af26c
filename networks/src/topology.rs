//! What the import found in a network file: the signals that become agents, and the geometry
//! (bearings, junction adjacency) both the import and the demand generator work from.
use std::collections::{BTreeSet, HashMap};

use crate::net_file::NetFile;
use crate::SignalSpec;

/// A signal that becomes an agent.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedSignal {
    pub id: String,
    pub junctions: Vec<String>,
    pub x: f64,
    pub y: f64,
    pub links: usize,
    pub phases: Vec<String>,
    pub neighbours: Vec<String>,
    /// Link indices no car uses (see [`SignalSpec::idle_links`]).
    pub idle_links: Vec<usize>,
}

/// The result of importing a network file.
#[derive(Debug, Clone)]
pub struct Imported {
    pub net: NetFile,
    pub signals: Vec<ImportedSignal>,
    /// Programs that are not agents, with the reason.
    pub left_alone: Vec<(String, String)>,
    /// Agents the neighbour rule leaves without neighbours, and the `neighbour_hops` that would
    /// give some of them one, for the user.
    pub neighbour_note: Option<String>,
}

/// A state string that gives some movement right of way and is not a transition: no yellow, and
/// no red-yellow (`u`, the announcement of green that German plans show before it).
pub fn is_green_phase(state: &str) -> bool {
    state.contains(['G', 'g']) && !state.contains(['y', 'Y', 'u'])
}

/// Bearing of (dx, dy) in degrees clockwise from north, in [0, 360).
pub fn bearing(dx: f64, dy: f64) -> f64 {
    dx.atan2(dy).to_degrees().rem_euclid(360.0)
}

/// Junction adjacency: each junction's neighbours over road edges.
pub(crate) type JunctionGraph<'a> = HashMap<&'a str, BTreeSet<&'a str>>;

/// Junction adjacency over road edges passenger cars may use, both directions.
pub(crate) fn junction_graph(net: &NetFile) -> JunctionGraph<'_> {
    let mut adj: HashMap<&str, BTreeSet<&str>> = HashMap::new();
    for e in net.edges.iter().filter(|e| e.passenger() && e.from != e.to) {
        adj.entry(&e.from).or_default().insert(&e.to);
        adj.entry(&e.to).or_default().insert(&e.from);
    }
    adj
}

impl Imported {
    /// The agents as scenario signals, with the imported phases and neighbours.
    pub fn signal_specs(&self) -> Vec<SignalSpec> {
        self.signals
            .iter()
            .map(|s| SignalSpec {
                id: s.id.clone(),
                phases: s.phases.clone(),
                neighbours: s.neighbours.clone(),
                grid_pos: None,
                idle_links: s.idle_links.clone(),
            })
            .collect()
    }
}
