//! What the host tells a plugin once, at creation: the agents and the shape of the data.
use abi_stable::std_types::{ROption, RString, RVec};
use abi_stable::StableAbi;

/// One signal-controlled intersection.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq)]
pub struct AgentSpec {
    /// The SUMO traffic-light id.
    pub id: RString,
    /// The actions: one SUMO state string per action, one character per entry of `links`
    /// (character k is link k's state). Links no car uses (pedestrian crossings, bike and bus
    /// lanes) and link indices no connection has are left out, so on such lights these are
    /// shorter than the states SUMO is given.
    pub phases: RVec<RString>,
    /// Incoming controlled lanes in link order, each once. Observations follow this order.
    pub in_lanes: RVec<RString>,
    /// Outgoing lanes of the controlled links, each once, in link order.
    pub out_lanes: RVec<RString>,
    /// Controlled links cars use, in link-index order: indices into `in_lanes` and
    /// `out_lanes`.
    pub links: RVec<LinkSpec>,
    /// Neighbour agents (indices into `EnvSpec::agents`), in the order the network defines.
    pub neighbours: RVec<u32>,
    /// Position when the network is a grid.
    pub grid_pos: ROption<GridPos>,
}

impl AgentSpec {
    pub fn n_actions(&self) -> usize {
        self.phases.len()
    }

    /// Whether link `link` is green (`G` or `g`) in action `action`.
    pub fn link_is_green(&self, action: usize, link: usize) -> bool {
        self.phases.get(action).and_then(|s| s.as_bytes().get(link)).is_some_and(|c| *c == b'G' || *c == b'g')
    }

    /// Incoming lanes (indices into `in_lanes`) every link of which is green in `action`: the
    /// lanes whose vehicles may all go.
    pub fn served_in_lanes(&self, action: usize) -> Vec<usize> {
        (0..self.in_lanes.len())
            .filter(|&lane| {
                let mut links = (0..self.links.len()).filter(|&k| self.links[k].in_lane as usize == lane).peekable();
                links.peek().is_some() && links.all(|k| self.link_is_green(action, k))
            })
            .collect()
    }

    /// Incoming lanes (indices into `in_lanes`) with at least one green link in `action`.
    pub fn green_in_lanes(&self, action: usize) -> Vec<usize> {
        let mut v: Vec<usize> = (0..self.links.len())
            .filter(|&k| self.link_is_green(action, k))
            .map(|k| self.links[k].in_lane as usize)
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }
}

/// A controlled link: from an incoming lane to an outgoing lane.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkSpec {
    pub in_lane: u32,
    pub out_lane: u32,
}

/// Row (0 = south) and column (0 = west) of a grid intersection.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridPos {
    pub row: u32,
    pub col: u32,
}

/// Shape of the network.
#[repr(u8)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    Grid { rows: u32, cols: u32 },
    General,
}

/// An undirected edge of the intersection graph (agent indices, `a < b`).
#[repr(C)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
pub struct GraphEdge {
    pub a: u32,
    pub b: u32,
}

/// The environment as the plugin sees it.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Network name (`grid5x5`, `monaco`, or a file stem).
    pub network: RString,
    pub layout: Layout,
    /// Agents in a fixed, documented order; actions and rewards use the same order.
    pub agents: RVec<AgentSpec>,
    /// Names of the per-lane features of an observation, in storage order (see
    /// [`crate::features`]).
    pub lane_features: RVec<RString>,
    /// The intersection graph for graph backbones: neighbour relations, symmetrised.
    pub graph: RVec<GraphEdge>,
    /// Seconds between decisions (5).
    pub decision_interval_s: f64,
    /// Seconds of clearance when an agent changes phase (2).
    pub clearance_s: f64,
    /// Seconds per demand window (600).
    pub window_s: f64,
    /// Number of training demand groups K.
    pub n_groups: u32,
}

impl EnvSpec {
    /// Index of a lane feature by name.
    pub fn feature(&self, name: &str) -> Option<usize> {
        self.lane_features.iter().position(|f| f.as_str() == name)
    }

    /// Like [`EnvSpec::feature`], but an error a plugin can return as is.
    pub fn require_feature(&self, name: &str) -> Result<usize, crate::PluginError> {
        self.feature(name).ok_or_else(|| {
            let have: Vec<&str> = self.lane_features.iter().map(|f| f.as_str()).collect();
            crate::PluginError::incompatible(format!("needs lane feature `{name}`; the environment offers {have:?}"))
        })
    }

    pub fn n_agents(&self) -> usize {
        self.agents.len()
    }
}
