//! Builders for plugin unit tests: an [`EnvSpec`] and [`Observation`]s without a simulator.
use abi_stable::std_types::{RNone, RVec};

use crate::{AgentSpec, EnvSpec, Layout, LinkSpec, Observation};

/// An agent with the given phases and links `(in_lane, out_lane)`; lanes are named
/// `<id>_in<k>` / `<id>_out<k>`.
pub fn agent(id: &str, phases: &[&str], links: &[(u32, u32)]) -> AgentSpec {
    let n_in = links.iter().map(|l| l.0 + 1).max().unwrap_or(0);
    let n_out = links.iter().map(|l| l.1 + 1).max().unwrap_or(0);
    AgentSpec {
        id: id.into(),
        phases: phases.iter().map(|p| (*p).into()).collect(),
        in_lanes: (0..n_in).map(|k| format!("{id}_in{k}").into()).collect(),
        out_lanes: (0..n_out).map(|k| format!("{id}_out{k}").into()).collect(),
        links: links.iter().map(|&(i, o)| LinkSpec { in_lane: i, out_lane: o }).collect(),
        neighbours: RVec::new(),
        grid_pos: RNone,
    }
}

/// A spec over `agents` offering `features`, with the paper's timing (5 s, 2 s, 600 s, K = 11).
pub fn spec(agents: Vec<AgentSpec>, features: &[&str]) -> EnvSpec {
    EnvSpec {
        network: "test".into(),
        layout: Layout::General,
        agents: agents.into(),
        lane_features: features.iter().map(|f| (*f).into()).collect(),
        graph: RVec::new(),
        decision_interval_s: 5.0,
        clearance_s: 2.0,
        window_s: 600.0,
        n_groups: 11,
    }
}

/// An all-zero observation shaped for `spec`; fill it with [`set_lane`] and [`set_out`].
pub fn observation(spec: &EnvSpec) -> Observation {
    let nf = spec.lane_features.len();
    let mut lane_offsets = vec![0u32];
    let mut out_offsets = vec![0u32];
    for a in spec.agents.iter() {
        lane_offsets.push(lane_offsets.last().copied().unwrap_or(0) + a.in_lanes.len() as u32);
        out_offsets.push(out_offsets.last().copied().unwrap_or(0) + a.out_lanes.len() as u32);
    }
    let lanes = *lane_offsets.last().unwrap_or(&0) as usize;
    let outs = *out_offsets.last().unwrap_or(&0) as usize;
    Observation {
        time_s: 0.0,
        n_features: nf as u32,
        lanes: vec![0.0; lanes * nf].into(),
        lane_offsets: lane_offsets.into(),
        out_queue: vec![0.0; outs].into(),
        out_offsets: out_offsets.into(),
        last_action: vec![0; spec.agents.len()].into(),
    }
}

/// Sets feature `f` of incoming lane `l` of agent `a`.
pub fn set_lane(obs: &mut Observation, a: usize, l: usize, f: usize, value: f32) {
    let row = obs.lane_offsets[a] as usize + l;
    let nf = obs.n_features as usize;
    obs.lanes[row * nf + f] = value;
}

/// Sets the queue of outgoing lane `o` of agent `a`.
pub fn set_out(obs: &mut Observation, a: usize, o: usize, value: f32) {
    let i = obs.out_offsets[a] as usize + o;
    obs.out_queue[i] = value;
}

/// A `rows × cols` grid shaped like the paper's: per node 6 incoming lanes
/// `[N0, E0, E1, S0, W0, W1]`, 12 links and the 5 phases of the 5x5 grid, neighbours in the order
/// N, E, S, W; every lane feature of the host (`wave`, `wait`, `vehicles`, `queue`, `lane_queue`).
pub fn grid_spec(rows: u32, cols: u32) -> EnvSpec {
    const PHASES: [&str; 5] = ["GGgrrrGGgrrr", "rrrGrGrrrGrG", "rrrGGrrrrGGr", "rrrGGGrrrrrr", "rrrrrrrrrGGG"];
    const LINKS: [(u32, u32); 12] =
        [(0, 0), (0, 1), (0, 2), (1, 3), (1, 0), (2, 1), (3, 2), (3, 3), (3, 0), (4, 1), (4, 2), (5, 3)];
    let mut agents = Vec::new();
    for r in 0..rows as i64 {
        for c in 0..cols as i64 {
            let mut a = agent(&format!("nt{}", r * cols as i64 + c + 1), &PHASES, &LINKS);
            let mut n = Vec::new();
            for (dr, dc) in [(1, 0), (0, 1), (-1, 0), (0, -1)] {
                let (rr, cc) = (r + dr, c + dc);
                if (0..rows as i64).contains(&rr) && (0..cols as i64).contains(&cc) {
                    n.push((rr * cols as i64 + cc) as u32);
                }
            }
            a.neighbours = n.into();
            a.grid_pos = abi_stable::std_types::RSome(crate::GridPos { row: r as u32, col: c as u32 });
            agents.push(a);
        }
    }
    let mut s = spec(
        agents,
        &[
            crate::features::WAVE,
            crate::features::WAIT,
            crate::features::VEHICLES,
            crate::features::QUEUE,
            crate::features::LANE_QUEUE,
        ],
    );
    s.layout = crate::Layout::Grid { rows, cols };
    s
}

/// An observation of `spec` with every value drawn from `seed` (features in [0, 2), queues in
/// [0, 8)), for tests that need varied inputs.
pub fn varied_observation(spec: &EnvSpec, seed: u64) -> Observation {
    let mut obs = observation(spec);
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f32 / (1u64 << 53) as f32
    };
    for v in obs.lanes.iter_mut() {
        *v = 2.0 * next();
    }
    for v in obs.out_queue.iter_mut() {
        *v = (8.0 * next()).floor();
    }
    obs
}

/// What [`time_controller`] measured: mean wall time of one decision (act + observe, all
/// environments) and of one window's update, and their sum over a 6600 s grid episode
/// (11 windows of 120 decisions), per environment.
#[derive(Debug, Clone, Copy)]
pub struct ControllerTiming {
    pub decision_us: f64,
    pub update_ms: f64,
    pub episode_s: f64,
}

/// Times `c` alone (no simulator) on `spec` with `envs` environments in training mode: `windows`
/// windows of 120 decisions on varied observations, then an update each. For the plugins'
/// `examples/<plugin>_speed.rs`; the first window is a warm-up and is not counted.
pub fn time_controller(
    c: &mut dyn crate::Controller,
    spec: &EnvSpec,
    envs: usize,
    windows: usize,
) -> Result<ControllerTiming, crate::PluginError> {
    use std::time::Instant;
    let seeds: Vec<u64> = (1..=envs as u64).collect();
    c.start_episodes(&seeds)?;
    let obs: Vec<Observation> = (0..envs as u64).map(|e| varied_observation(spec, e + 1)).collect();
    let rewards = vec![-1.0f32; spec.agents.len()];
    let rewards: Vec<&[f32]> = (0..envs).map(|_| rewards.as_slice()).collect();
    let (mut act, mut update) = (0.0, 0.0);
    for w in 0..=windows {
        let t = Instant::now();
        for _ in 0..120 {
            c.act_batch(&obs, crate::ActMode::Train)?;
            c.observe_batch(&rewards, &obs, false)?;
        }
        let a = t.elapsed().as_secs_f64();
        let t = Instant::now();
        c.end_window()?;
        let u = t.elapsed().as_secs_f64();
        if w > 0 {
            act += a;
            update += u;
        }
    }
    let n = windows.max(1) as f64;
    Ok(ControllerTiming {
        decision_us: act / (120.0 * n) * 1e6,
        update_ms: update / n * 1e3,
        episode_s: (act + update) / n * 11.0 / envs as f64,
    })
}
