//! From an observation to each agent's network input, in the authors' order (algorithms.md §1.4):
//! wave part = [own lanes' wave, each neighbour's lanes' wave (in neighbour order) × scale],
//! wait part = [own lanes' wait], fingerprint part = [each neighbour's last policy without its
//! last entry]. Agents differ in width, so every part is zero-padded to the widest agent; zero
//! inputs meet weights that never receive a gradient, so each agent still computes exactly its
//! own function.
use plugin_api::{features, EnvSpec, Observation, PluginError};

#[derive(Debug, Clone)]
pub struct InputLayout {
    pub n_agents: usize,
    wave: usize,
    wait: Option<usize>,
    neighbours: Vec<Vec<usize>>,
    /// Weight of neighbours' waves (1 for IA2C/PPO/IQL-LR, α = 0.9 for MA2C).
    neighbour_scale: f32,
    pub wave_dims: Vec<usize>,
    pub wait_dims: Vec<usize>,
    pub fp_dims: Vec<usize>,
    pub n_actions: Vec<usize>,
    pub max_wave: usize,
    pub max_wait: usize,
    pub max_fp: usize,
    pub max_actions: usize,
}

impl InputLayout {
    /// Needs the `wave` feature; uses `wait` when the environment offers it.
    pub fn new(spec: &EnvSpec, neighbour_scale: f32) -> Result<Self, PluginError> {
        let wave = spec.require_feature(features::WAVE)?;
        let wait = spec.feature(features::WAIT);
        let n = spec.agents.len();
        if n == 0 {
            return Err(PluginError::incompatible("the environment has no agents"));
        }
        let lanes: Vec<usize> = spec.agents.iter().map(|a| a.in_lanes.len()).collect();
        let neighbours: Vec<Vec<usize>> =
            spec.agents.iter().map(|a| a.neighbours.iter().map(|&j| j as usize).collect()).collect();
        if let Some(bad) = neighbours.iter().flatten().find(|&&j| j >= n) {
            return Err(PluginError::incompatible(format!("neighbour index {bad} is not an agent")));
        }
        let n_actions: Vec<usize> = spec.agents.iter().map(|a| a.n_actions()).collect();
        if let Some(i) = n_actions.iter().position(|&k| k == 0) {
            return Err(PluginError::incompatible(format!("agent {} has no actions", spec.agents[i].id)));
        }
        let wave_dims: Vec<usize> =
            (0..n).map(|i| lanes[i] + neighbours[i].iter().map(|&j| lanes[j]).sum::<usize>()).collect();
        let wait_dims: Vec<usize> = (0..n).map(|i| if wait.is_some() { lanes[i] } else { 0 }).collect();
        let fp_dims: Vec<usize> = (0..n).map(|i| neighbours[i].iter().map(|&j| n_actions[j] - 1).sum()).collect();
        let max = |v: &[usize]| v.iter().copied().max().unwrap_or(0);
        Ok(InputLayout {
            n_agents: n,
            wave,
            wait,
            neighbour_scale,
            max_wave: max(&wave_dims),
            max_wait: max(&wait_dims),
            max_fp: max(&fp_dims),
            max_actions: max(&n_actions),
            wave_dims,
            wait_dims,
            fp_dims,
            neighbours,
            n_actions,
        })
    }

    pub fn has_wait(&self) -> bool {
        self.wait.is_some()
    }

    /// `[n_agents × max_wave]`, row-major.
    pub fn wave_input(&self, obs: &Observation) -> Vec<f32> {
        let mut out = vec![0.0; self.n_agents * self.max_wave];
        for i in 0..self.n_agents {
            let row = &mut out[i * self.max_wave..(i + 1) * self.max_wave];
            let mut k = 0;
            for v in obs.feature(i, self.wave) {
                row[k] = v;
                k += 1;
            }
            for &j in &self.neighbours[i] {
                for v in obs.feature(j, self.wave) {
                    row[k] = v * self.neighbour_scale;
                    k += 1;
                }
            }
        }
        out
    }

    /// `[n_agents × max_wait]` (empty when the environment has no wait feature).
    pub fn wait_input(&self, obs: &Observation) -> Vec<f32> {
        let Some(f) = self.wait else { return Vec::new() };
        let mut out = vec![0.0; self.n_agents * self.max_wait];
        for i in 0..self.n_agents {
            for (k, v) in obs.feature(i, f).enumerate() {
                out[i * self.max_wait + k] = v;
            }
        }
        out
    }

    /// `[n_agents × max_fp]` from each agent's latest policy (`policies[j]` has `n_actions[j]`
    /// entries): neighbour j contributes `policies[j][..n_actions[j] - 1]`.
    pub fn fingerprint_input(&self, policies: &[Vec<f32>]) -> Vec<f32> {
        let mut out = vec![0.0; self.n_agents * self.max_fp];
        for i in 0..self.n_agents {
            let mut k = 0;
            for &j in &self.neighbours[i] {
                for &p in &policies[j][..self.n_actions[j] - 1] {
                    out[i * self.max_fp + k] = p;
                    k += 1;
                }
            }
        }
        out
    }

    /// The uniform policy of every agent (MA2C's fingerprints at an episode start).
    pub fn uniform_policies(&self) -> Vec<Vec<f32>> {
        self.n_actions.iter().map(|&k| vec![1.0 / k as f32; k]).collect()
    }

    pub fn neighbours(&self, i: usize) -> &[usize] {
        &self.neighbours[i]
    }

    /// The local reward plus `alpha` times the neighbours' (MA2C's spatial discount, 1 hop).
    pub fn spatial_rewards(&self, rewards: &[f32], alpha: f32) -> Vec<f32> {
        (0..self.n_agents)
            .map(|i| rewards[i] + alpha * self.neighbours[i].iter().map(|&j| rewards[j]).sum::<f32>())
            .collect()
    }

    /// [`Self::spatial_rewards`] divided per agent by 1 + |N(i)|, the size of its neighbourhood
    /// (the authors' MA2C on Monaco, whose agents have 1 to 5 neighbours).
    pub fn spatial_rewards_per_neighbourhood(&self, rewards: &[f32], alpha: f32) -> Vec<f32> {
        let mut out = self.spatial_rewards(rewards, alpha);
        for (r, nb) in out.iter_mut().zip(&self.neighbours) {
            *r /= (1 + nb.len()) as f32;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing;

    /// Agent 0 (2 lanes, 2 actions) with neighbour 1; agent 1 (1 lane, 3 actions) with neighbour 0.
    fn setup() -> (EnvSpec, Observation) {
        let mut a0 = testing::agent("a", &["Gr", "rG"], &[(0, 0), (1, 0)]);
        let mut a1 = testing::agent("b", &["G", "G", "G"], &[(0, 0)]);
        a0.neighbours = vec![1].into();
        a1.neighbours = vec![0].into();
        let spec = testing::spec(vec![a0, a1], &[features::WAVE, features::WAIT]);
        let mut obs = testing::observation(&spec);
        testing::set_lane(&mut obs, 0, 0, 0, 0.1);
        testing::set_lane(&mut obs, 0, 1, 0, 0.2);
        testing::set_lane(&mut obs, 1, 0, 0, 0.3);
        testing::set_lane(&mut obs, 0, 0, 1, 1.1);
        testing::set_lane(&mut obs, 0, 1, 1, 1.2);
        testing::set_lane(&mut obs, 1, 0, 1, 1.3);
        (spec, obs)
    }

    #[test]
    fn inputs_follow_the_authors_order_padded_to_the_widest_agent() {
        let (spec, obs) = setup();
        let l = InputLayout::new(&spec, 0.9).unwrap();
        assert_eq!((l.wave_dims.clone(), l.max_wave), (vec![3, 3], 3));
        let w = l.wave_input(&obs);
        // agent 0: own [0.1, 0.2], neighbour 1 [0.3 * 0.9]; agent 1: own [0.3], neighbour 0 [0.1, 0.2] * 0.9.
        let expect = [0.1, 0.2, 0.27, 0.3, 0.09, 0.18];
        assert!(w.iter().zip(expect).all(|(a, b)| (a - b).abs() < 1e-6), "{w:?}");
        // wait: agent 0 [1.1, 1.2], agent 1 [1.3, 0 (padding)].
        assert_eq!(l.wait_input(&obs), [1.1, 1.2, 1.3, 0.0]);
        // fingerprints: agent 0 sees agent 1's policy minus its last entry (2 values), agent 1 sees 1 of agent 0's.
        assert_eq!(l.fp_dims, [2, 1]);
        let fp = l.fingerprint_input(&[vec![0.7, 0.3], vec![0.2, 0.5, 0.3]]);
        assert_eq!(fp, [0.2, 0.5, 0.7, 0.0]);
        assert_eq!(l.spatial_rewards(&[-1.0, -2.0], 0.9), [-2.8, -2.9]);
        // Each agent has one neighbour, so each shaped reward is halved.
        assert_eq!(l.spatial_rewards_per_neighbourhood(&[-1.0, -2.0], 0.9), [-1.4, -1.45]);
    }
}
