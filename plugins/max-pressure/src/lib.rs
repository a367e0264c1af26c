//! Max-pressure control (Varaiya 2013): each agent runs the phase whose served movements have the
//! largest total pressure.
//!
//! The pressure of a controlled link is the number of halting vehicles on its incoming lane
//! minus the number halting on its outgoing lane (whole lanes). A phase's pressure is the sum
//! over the links it shows green (`G` or `g`); a lane with two green links counts twice, as it
//! feeds two movements. Ties keep the running phase when it is among the best, otherwise take
//! the lowest action index. A phase is held at least `min_green_s`.
use plugin_api::hold::{best_action, PhaseHold};
use plugin_api::{
    config, export_controller, features, parse_config, ActMode, AgentSpec, Controller, ControllerPlugin, EnvSpec,
    Manifest, Observation, PluginError, PluginKind,
};
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Shortest time (s) a phase runs before the controller may switch; rounded up to whole
    /// decision intervals. 5 s = may switch at every decision.
    pub min_green_s: f64,
    /// Which incoming queue to use: `lane` (whole lane) or `zone` (the detection zone only).
    pub queue: QueueSource,
    /// `links`: every green link adds its pressure; `lanes`: only lanes whose links are all green
    /// count, each with its queue minus the mean queue of its exits.
    pub count: Count,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Count {
    Links,
    Lanes,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum QueueSource {
    Lane,
    Zone,
}

impl Default for Config {
    fn default() -> Self {
        Config { min_green_s: 5.0, queue: QueueSource::Lane, count: Count::Links }
    }
}

pub const CONFIG_SCHEMA: &str = r#"# max-pressure
# Shortest time (s) a phase runs before switching; whole decision intervals (5 s).
min_green_s = 5.0
# Incoming queue used for pressure: "lane" (whole lane) or "zone" (detection zone).
queue = "lane"
# "links": every green link adds (incoming - outgoing queue); "lanes": only lanes whose links
# are all green count, each with its queue minus the mean queue of its exits.
count = "links"
"#;

pub struct MaxPressure {
    agents: Vec<AgentSpec>,
    feature: usize,
    hold: PhaseHold,
    count: Count,
}

/// Pressure of every action, counting only fully served lanes: queue minus the mean queue of the
/// lane's exits.
pub fn lane_pressures(agent: &AgentSpec, in_queue: &[f32], out_queue: &[f32]) -> Vec<f32> {
    (0..agent.n_actions())
        .map(|action| {
            agent
                .served_in_lanes(action)
                .into_iter()
                .map(|lane| {
                    let outs: Vec<f32> = agent
                        .links
                        .iter()
                        .filter(|l| l.in_lane as usize == lane)
                        .map(|l| out_queue[l.out_lane as usize])
                        .collect();
                    in_queue[lane] - outs.iter().sum::<f32>() / outs.len().max(1) as f32
                })
                .sum()
        })
        .collect()
}

/// Pressure of every action of one agent.
pub fn phase_pressures(agent: &AgentSpec, in_queue: &[f32], out_queue: &[f32]) -> Vec<f32> {
    (0..agent.n_actions())
        .map(|action| {
            agent
                .links
                .iter()
                .enumerate()
                .filter(|(k, _)| agent.link_is_green(action, *k))
                .map(|(_, l)| in_queue[l.in_lane as usize] - out_queue[l.out_lane as usize])
                .sum()
        })
        .collect()
}

impl Controller for MaxPressure {
    fn start_episode(&mut self, _seed: u64) -> Result<(), PluginError> {
        self.hold.reset();
        Ok(())
    }

    fn act(&mut self, obs: &Observation, _mode: ActMode) -> Result<Vec<u32>, PluginError> {
        let actions = self
            .agents
            .iter()
            .enumerate()
            .map(|(a, agent)| {
                self.hold.next(a, |current| {
                    let queue: Vec<f32> = obs.feature(a, self.feature).collect();
                    let p = match self.count {
                        Count::Links => phase_pressures(agent, &queue, obs.out_queue(a)),
                        Count::Lanes => lane_pressures(agent, &queue, obs.out_queue(a)),
                    };
                    best_action(&p, current)
                })
            })
            .collect();
        Ok(actions)
    }
}

impl ControllerPlugin for MaxPressure {
    fn manifest() -> Manifest {
        Manifest {
            name: "max-pressure".into(),
            kind: PluginKind::Controller,
            version: env!("CARGO_PKG_VERSION").into(),
            description: "runs the phase with the largest sum of upstream minus downstream halting vehicles".into(),
            learns: false,
            needs: vec!["lane feature: lane_queue or queue".into(), "outgoing lane queues".into()],
            config_schema: CONFIG_SCHEMA.into(),
            max_envs: 1,
        }
    }

    fn create(spec: &EnvSpec, config_text: &str, _seed: u64) -> Result<Self, PluginError> {
        let cfg: Config = parse_config(config_text)?;
        config::check(cfg.min_green_s.is_finite() && cfg.min_green_s > 0.0, || {
            format!("min_green_s = {} must be positive", cfg.min_green_s)
        })?;
        let feature = spec.require_feature(match cfg.queue {
            QueueSource::Lane => features::LANE_QUEUE,
            QueueSource::Zone => features::QUEUE,
        })?;
        Ok(MaxPressure {
            agents: spec.agents.to_vec(),
            feature,
            hold: PhaseHold::new(spec.agents.len(), cfg.min_green_s, spec.decision_interval_s),
            count: cfg.count,
        })
    }
}

export_controller!(MaxPressure);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing;

    /// One junction with two approaches: links 0,1 from in-lane 0 (to out 0 and 1), link 2 from
    /// in-lane 1 to out 1. Phase 0 serves links 0 and 1, phase 1 serves link 2.
    fn setup(config: &str) -> (EnvSpec, MaxPressure) {
        let a = testing::agent("j", &["GGr", "rrG"], &[(0, 0), (0, 1), (1, 1)]);
        let spec = testing::spec(vec![a], &[features::WAVE, features::LANE_QUEUE]);
        let mp = MaxPressure::create(&spec, config, 0).unwrap();
        (spec, mp)
    }

    #[test]
    fn pressures_by_hand() {
        let (spec, _) = setup("");
        // in queues 4, 3; out queues 1, 2.
        // phase 0: (4-1) + (4-2) = 5; phase 1: 3-2 = 1.
        assert_eq!(phase_pressures(&spec.agents[0], &[4.0, 3.0], &[1.0, 2.0]), [5.0, 1.0]);
        // a long downstream queue turns pressure negative: (4-9) + (4-2) = -3.
        assert_eq!(phase_pressures(&spec.agents[0], &[4.0, 3.0], &[9.0, 2.0]), [-3.0, 1.0]);
    }

    #[test]
    fn lane_pressures_by_hand() {
        let (spec, _) = setup("");
        // Phase 0 greens both links of lane 0: 4 - (1 + 2) / 2 = 2.5; lane 1 (link 2) is red.
        // Phase 1 greens lane 1's only link: 3 - 2 = 1.
        assert_eq!(lane_pressures(&spec.agents[0], &[4.0, 3.0], &[1.0, 2.0]), [2.5, 1.0]);
        // A phase that greens only one of lane 0's two links serves no lane.
        let a = testing::agent("j", &["Grr", "GrG"], &[(0, 0), (0, 1), (1, 1)]);
        assert_eq!(lane_pressures(&a, &[4.0, 3.0], &[1.0, 2.0]), [0.0, 1.0]);
        let (spec, _) = setup("count = \"lanes\"");
        assert!(MaxPressure::create(&spec, "count = \"lanes\"", 0).is_ok());
        assert!(MaxPressure::create(&spec, "count = \"movements\"", 0).is_err());
    }

    #[test]
    fn picks_the_largest_pressure_and_keeps_the_phase_on_ties() {
        let (spec, mut mp) = setup("");
        let mut obs = testing::observation(&spec);
        testing::set_lane(&mut obs, 0, 0, 1, 1.0);
        testing::set_lane(&mut obs, 0, 1, 1, 6.0);
        assert_eq!(mp.act(&obs, ActMode::Eval).unwrap(), [1]);
        // Now phase 0: 2*2 = 4, phase 1: 4 -> tie, keep phase 1.
        testing::set_lane(&mut obs, 0, 0, 1, 2.0);
        testing::set_lane(&mut obs, 0, 1, 1, 4.0);
        assert_eq!(mp.act(&obs, ActMode::Eval).unwrap(), [1]);
        testing::set_lane(&mut obs, 0, 1, 1, 0.0);
        assert_eq!(mp.act(&obs, ActMode::Eval).unwrap(), [0]);
    }

    #[test]
    fn min_green_holds_the_phase() {
        let (spec, mut mp) = setup("min_green_s = 15.0");
        let mut obs = testing::observation(&spec);
        testing::set_lane(&mut obs, 0, 1, 1, 6.0);
        let seq: Vec<u32> = (0..4).map(|_| mp.act(&obs, ActMode::Eval).unwrap()[0]).collect();
        assert_eq!(seq, [1, 1, 1, 1]);
        testing::set_lane(&mut obs, 0, 1, 1, 0.0);
        testing::set_lane(&mut obs, 0, 0, 1, 5.0);
        // Held 4 decisions already (>= 3), so it may switch at once.
        assert_eq!(mp.act(&obs, ActMode::Eval).unwrap(), [0]);
        // Then it holds phase 0 for 3 decisions even if phase 1 becomes better.
        testing::set_lane(&mut obs, 0, 0, 1, 0.0);
        testing::set_lane(&mut obs, 0, 1, 1, 9.0);
        assert_eq!(mp.act(&obs, ActMode::Eval).unwrap(), [0]);
        assert_eq!(mp.act(&obs, ActMode::Eval).unwrap(), [0]);
        assert_eq!(mp.act(&obs, ActMode::Eval).unwrap(), [1]);
    }

    #[test]
    fn missing_feature_and_bad_config_are_errors() {
        let a = testing::agent("j", &["G"], &[(0, 0)]);
        let spec = testing::spec(vec![a], &[features::WAVE]);
        let e = MaxPressure::create(&spec, "", 0).err().unwrap();
        assert!(e.message.contains("lane_queue"), "{e}");
        let (spec, _) = setup("");
        assert!(MaxPressure::create(&spec, "queue = \"nope\"", 0).is_err());
        assert!(MaxPressure::create(&spec, "min_green_s = 0.0", 0).is_err());
    }
}
