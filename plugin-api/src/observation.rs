//! The observation of all agents after a decision step, as flat arrays with offsets.
use abi_stable::std_types::RVec;
use abi_stable::StableAbi;

/// Per-lane features of every agent, and raw queues on the outgoing lanes.
///
/// Feature `f` of incoming lane `l` of agent `a` is
/// `lanes[(lane_offsets[a] + l) * n_features + f]`; the queue of outgoing lane `o` of agent `a`
/// is `out_queue[out_offsets[a] + o]`. Use the accessors rather than the arithmetic.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq, Default)]
pub struct Observation {
    /// Simulation time of the observation (s).
    pub time_s: f64,
    pub n_features: u32,
    pub lanes: RVec<f32>,
    /// `n_agents + 1` offsets into the lanes, in units of lanes.
    pub lane_offsets: RVec<u32>,
    /// Halting vehicles on each outgoing lane (whole lane).
    pub out_queue: RVec<f32>,
    /// `n_agents + 1` offsets into `out_queue`.
    pub out_offsets: RVec<u32>,
    /// The action each agent ran in the step that led here.
    pub last_action: RVec<u32>,
}

impl Observation {
    pub fn n_agents(&self) -> usize {
        self.lane_offsets.len().saturating_sub(1)
    }

    /// Number of incoming lanes of agent `a`.
    pub fn n_lanes(&self, a: usize) -> usize {
        (self.lane_offsets[a + 1] - self.lane_offsets[a]) as usize
    }

    /// Feature `f` on incoming lane `l` of agent `a`.
    pub fn lane(&self, a: usize, l: usize, f: usize) -> f32 {
        let row = self.lane_offsets[a] as usize + l;
        self.lanes[row * self.n_features as usize + f]
    }

    /// Feature `f` on every incoming lane of agent `a`, in lane order.
    pub fn feature(&self, a: usize, f: usize) -> impl Iterator<Item = f32> + '_ {
        (0..self.n_lanes(a)).map(move |l| self.lane(a, l, f))
    }

    /// Halting vehicles on the outgoing lanes of agent `a`.
    pub fn out_queue(&self, a: usize) -> &[f32] {
        &self.out_queue[self.out_offsets[a] as usize..self.out_offsets[a + 1] as usize]
    }
}
