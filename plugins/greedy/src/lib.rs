//! Greedy control: each agent runs the phase that serves the most approaching vehicles.
//!
//! A phase serves an incoming lane when at least one of the lane's links is green (`G` or `g`)
//! in it; its score is the sum, over the distinct lanes it serves, of the vehicles within the
//! detection zone (the grid's 50 m; Monaco's whole lane). This is the "greedy" baseline of Chu et
//! al. generalised to any phase set. Ties keep the running phase, else the lowest index.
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
    min_hold: u32,
    held: Vec<u32>,
    current: Vec<u32>,
}

fn served_lanes(agent: &AgentSpec) -> Vec<Vec<usize>> {
    (0..agent.n_actions()).map(|a| agent.green_in_lanes(a)).collect()
}

/// Vehicles served by every action, given the per-lane approaching counts.
pub fn scores(served: &[Vec<usize>], vehicles: &[f32]) -> Vec<f32> {
    served.iter().map(|lanes| lanes.iter().map(|&l| vehicles[l]).sum()).collect()
}

impl Controller for Greedy {
    fn start_episode(&mut self, _seed: u64) -> Result<(), PluginError> {
        self.held.iter_mut().for_each(|h| *h = 0);
        self.current.iter_mut().for_each(|c| *c = 0);
        Ok(())
    }

    fn act(&mut self, obs: &Observation, _mode: ActMode) -> Result<Vec<u32>, PluginError> {
        let mut actions = Vec::with_capacity(self.served.len());
        for (a, served) in self.served.iter().enumerate() {
            let choice = if self.held[a] > 0 && self.held[a] < self.min_hold {
                self.current[a]
            } else {
                let v: Vec<f32> = obs.feature(a, self.feature).collect();
                let s = scores(served, &v);
                let best = s.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                if s[self.current[a] as usize] >= best {
                    self.current[a]
                } else {
                    s.iter().position(|x| *x >= best).unwrap_or(0) as u32
                }
            };
            if choice == self.current[a] {
                self.held[a] += 1;
            } else {
                self.current[a] = choice;
                self.held[a] = 1;
            }
            actions.push(choice);
        }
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
            needs: vec!["lane feature: vehicles".into()].into(),
            config_schema: CONFIG_SCHEMA.into(),
        }
    }

    fn create(spec: &EnvSpec, config_text: &str, _seed: u64) -> Result<Self, PluginError> {
        let cfg: Config = parse_config(config_text)?;
        config::check(cfg.min_green_s.is_finite() && cfg.min_green_s > 0.0, || {
            format!("min_green_s = {} must be positive", cfg.min_green_s)
        })?;
        let feature = spec.require_feature(features::VEHICLES)?;
        let n = spec.agents.len();
        Ok(Greedy {
            served: spec.agents.iter().map(served_lanes).collect(),
            feature,
            min_hold: ((cfg.min_green_s / spec.decision_interval_s).ceil() as u32).max(1),
            held: vec![0; n],
            current: vec![0; n],
        })
    }
}

export_controller!(Greedy);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing;

    #[test]
    fn a_lane_with_two_green_links_counts_once() {
        // Lane 0 has links 0 and 1, lane 1 has link 2. Phase 0 greens links 0, 1; phase 1 link 2;
        // phase 2 links 1 and 2 (permissive g on link 1).
        let a = testing::agent("j", &["GGr", "rrG", "rgG"], &[(0, 0), (0, 1), (1, 1)]);
        let served = served_lanes(&a);
        assert_eq!(served, [vec![0], vec![1], vec![0, 1]]);
        assert_eq!(scores(&served, &[3.0, 2.0]), [3.0, 2.0, 5.0]);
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
