//! Greedy control: each agent runs the phase that serves the most approaching vehicles.
//!
//! A phase serves an incoming lane when every link of the lane is green (`G` or `g`) in it, so
//! all its vehicles may go; its score is the sum, over the lanes it serves, of the vehicles
//! within the detection zone (the grid's 50 m; Monaco's whole lane). On the grid this is exactly
//! the "greedy" baseline of Chu et al. (phase 1, E/W right + left, counts only the left-turn
//! lanes), generalised to any phase set. Ties keep the running phase, else the lowest index.
use plugin_api::hold::{best_action, PhaseHold};
use plugin_api::{
    config, export_controller, features, parse_config, ActMode, AgentSpec, Controller, ControllerPlugin, EnvSpec,
    Manifest, Observation, PluginError, PluginKind,
};
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Shortest time (s) a phase runs before the controller may switch; whole decision intervals.
    pub min_green_s: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config { min_green_s: 5.0 }
    }
}

pub const CONFIG_SCHEMA: &str = r#"# greedy
# Shortest time (s) a phase runs before switching; whole decision intervals (5 s).
min_green_s = 5.0
"#;

pub struct Greedy {
    /// Per agent and action: the incoming lanes it serves.
    served: Vec<Vec<Vec<usize>>>,
    feature: usize,
    hold: PhaseHold,
}

fn served_lanes(agent: &AgentSpec) -> Vec<Vec<usize>> {
    (0..agent.n_actions()).map(|a| agent.served_in_lanes(a)).collect()
}

/// Vehicles served by every action, given the per-lane approaching counts.
pub fn scores(served: &[Vec<usize>], vehicles: &[f32]) -> Vec<f32> {
    served.iter().map(|lanes| lanes.iter().map(|&l| vehicles[l]).sum()).collect()
}

impl Controller for Greedy {
    fn start_episode(&mut self, _seed: u64) -> Result<(), PluginError> {
        self.hold.reset();
        Ok(())
    }

    fn act(&mut self, obs: &Observation, _mode: ActMode) -> Result<Vec<u32>, PluginError> {
        let actions = self
            .served
            .iter()
            .enumerate()
            .map(|(a, served)| {
                self.hold.next(a, |current| {
                    let vehicles: Vec<f32> = obs.feature(a, self.feature).collect();
                    best_action(&scores(served, &vehicles), current)
                })
            })
            .collect();
        Ok(actions)
    }
}

impl ControllerPlugin for Greedy {
    fn manifest() -> Manifest {
        Manifest {
            name: "greedy".into(),
            kind: PluginKind::Controller,
            version: env!("CARGO_PKG_VERSION").into(),
            description: "runs the phase serving the most approaching vehicles".into(),
            learns: false,
            needs: vec!["lane feature: vehicles".into()],
            config_schema: CONFIG_SCHEMA.into(),
            max_envs: 1,
        }
    }

    fn create(spec: &EnvSpec, config_text: &str, _seed: u64) -> Result<Self, PluginError> {
        let cfg: Config = parse_config(config_text)?;
        config::check(cfg.min_green_s.is_finite() && cfg.min_green_s > 0.0, || {
            format!("min_green_s = {} must be positive", cfg.min_green_s)
        })?;
        let feature = spec.require_feature(features::VEHICLES)?;
        Ok(Greedy {
            served: spec.agents.iter().map(served_lanes).collect(),
            feature,
            hold: PhaseHold::new(spec.agents.len(), cfg.min_green_s, spec.decision_interval_s),
        })
    }
}

export_controller!(Greedy);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing;

    #[test]
    fn a_lane_counts_once_and_only_when_all_its_links_are_green() {
        // Lane 0 has links 0 and 1, lane 1 has link 2. Phase 0 greens links 0, 1; phase 1 link 2;
        // phase 2 links 1 and 2 (lane 0 only half served); phase 3 everything (g is green).
        let a = testing::agent("j", &["GGr", "rrG", "rgG", "gGG"], &[(0, 0), (0, 1), (1, 1)]);
        let served = served_lanes(&a);
        assert_eq!(served, [vec![0], vec![1], vec![1], vec![0, 1]]);
        assert_eq!(scores(&served, &[3.0, 2.0]), [3.0, 2.0, 2.0, 5.0]);
    }

    #[test]
    fn on_a_grid_node_it_scores_like_chu_et_als_greedy() {
        // Links in the grid's order (N r s l, E r s l, S r s l, W r s l) over lanes
        // [N0, E0, E1, S0, W0, W1]; the authors' flows per phase are
        // [N0+S0, E1+W1, E0+W0, E0+E1, W0+W1].
        let links = [(0, 0), (0, 1), (0, 2), (1, 3), (1, 0), (2, 1), (3, 2), (3, 3), (3, 0), (4, 1), (4, 2), (5, 3)];
        let phases = ["GGgrrrGGgrrr", "rrrGrGrrrGrG", "rrrGGrrrrGGr", "rrrGGGrrrrrr", "rrrrrrrrrGGG"];
        let a = testing::agent("nt13", &phases, &links);
        assert_eq!(served_lanes(&a), [vec![0, 3], vec![2, 5], vec![1, 4], vec![1, 2], vec![4, 5]]);
    }

    #[test]
    fn acts_on_the_vehicles_feature() {
        let a = testing::agent("j", &["Gr", "rG"], &[(0, 0), (1, 0)]);
        let spec = testing::spec(vec![a], &[features::WAVE, features::VEHICLES]);
        let mut g = Greedy::create(&spec, "", 0).unwrap();
        let mut obs = testing::observation(&spec);
        // Normalised wave says lane 0, raw vehicles say lane 1: greedy must use raw vehicles.
        testing::set_lane(&mut obs, 0, 0, 0, 2.0);
        testing::set_lane(&mut obs, 0, 1, 1, 4.0);
        assert_eq!(g.act(&obs, ActMode::Eval).unwrap(), [1]);
        testing::set_lane(&mut obs, 0, 0, 1, 4.0);
        assert_eq!(g.act(&obs, ActMode::Eval).unwrap(), [1], "a tie keeps the phase");
        testing::set_lane(&mut obs, 0, 0, 1, 5.0);
        assert_eq!(g.act(&obs, ActMode::Eval).unwrap(), [0]);
    }

    #[test]
    fn rejects_unknown_fields() {
        let a = testing::agent("j", &["G"], &[(0, 0)]);
        let spec = testing::spec(vec![a], &[features::VEHICLES]);
        let e = Greedy::create(&spec, "min_green = 5", 0).err().unwrap();
        assert!(e.to_string().contains("unknown field `min_green`"), "{e}");
    }
}
