//! Longest queue first: every agent serves the phase containing its single longest queue.
use plugin_api::{
    export_controller, features, manifest, parse_config, ActMode, Controller, ControllerPlugin, EnvSpec, Manifest,
    Observation, PluginError,
};
use serde::Deserialize;

/// The configuration: every field has a default, unknown fields are errors.
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Config {
    /// Queues shorter than this (vehicles) never trigger a switch.
    min_queue: f32,
}

impl Default for Config {
    fn default() -> Self {
        Config { min_queue: 1.0 }
    }
}

pub struct LongestQueue {
    /// For each agent and incoming lane: the first action that gives it green.
    serving: Vec<Vec<Option<u32>>>,
    queue: usize,
    min_queue: f32,
    current: Vec<u32>,
}

impl Controller for LongestQueue {
    fn start_episode(&mut self, _seed: u64) -> Result<(), PluginError> {
        self.current.iter_mut().for_each(|c| *c = 0);
        Ok(())
    }

    fn act(&mut self, obs: &Observation, _mode: ActMode) -> Result<Vec<u32>, PluginError> {
        for (a, serving) in self.serving.iter().enumerate() {
            let queues: Vec<f32> = obs.feature(a, self.queue).collect();
            let (lane, longest) = queues
                .iter()
                .enumerate()
                .fold((0, f32::MIN), |best, (l, &q)| if q > best.1 { (l, q) } else { best });
            if longest >= self.min_queue {
                if let Some(action) = serving[lane] {
                    self.current[a] = action;
                }
            }
        }
        Ok(self.current.clone())
    }
}

impl ControllerPlugin for LongestQueue {
    fn manifest() -> Manifest {
        // The fields this plugin sets, the rest from `manifest(..)`: a field added to the
        // manifest by a later plugin-api keeps this compiling.
        Manifest {
            needs: vec!["lane feature: queue".into()],
            config_schema: "# Queues shorter than this never trigger a switch.\nmin_queue = 1.0\n".into(),
            ..manifest("longest-queue", env!("CARGO_PKG_VERSION"), "serves the phase holding each agent's longest queue")
        }
    }

    fn create(spec: &EnvSpec, config: &str, _seed: u64) -> Result<Self, PluginError> {
        let cfg: Config = parse_config(config)?;
        let queue = spec.require_feature(features::QUEUE)?;
        let serving = spec
            .agents
            .iter()
            .map(|agent| {
                (0..agent.in_lanes.len())
                    .map(|lane| (0..agent.n_actions()).find(|&p| agent.green_in_lanes(p).contains(&lane)).map(|p| p as u32))
                    .collect()
            })
            .collect();
        Ok(LongestQueue { serving, queue, min_queue: cfg.min_queue, current: vec![0; spec.agents.len()] })
    }
}

export_controller!(LongestQueue);
