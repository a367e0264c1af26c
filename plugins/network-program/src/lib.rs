//! The network's own signal plans: every light runs the program SUMO loaded for it.
//!
//! This controller decides nothing. Its manifest needs
//! [`plugin_api::needs::NETWORK_PROGRAMS`], so the host sets no light while it runs: each light
//! runs its program from the network file, or the last one a configuration's additional files
//! add, with that program's own yellows, offsets and (for `actuated` or `delay_based` programs)
//! detectors. The actions it returns (0 for every agent) are checked by the host and not applied.
//! It is the baseline a study of a real network starts from: the plan the city runs (RESCO's
//! "fixed time" on its scenarios), measured on the same vehicles as every other controller.
use plugin_api::{
    needs, parse_config, ActMode, Controller, ControllerPlugin, EnvSpec, Manifest, Observation, PluginError, PluginKind,
};
use serde::Deserialize;

/// Configuration (TOML): none. The plan is the network's; a field is refused by name.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {}

pub const CONFIG_SCHEMA: &str = "# network-program takes no settings: the plans are the network's own.\n";

/// Most environments it drives at once (`--envs`); it keeps no state per environment.
pub const MAX_ENVS: u32 = 1024;

pub struct NetworkProgram {
    agents: usize,
}

impl NetworkProgram {
    fn placeholders(&self, obs: &Observation) -> Result<Vec<u32>, PluginError> {
        if obs.n_agents() != self.agents {
            return Err(PluginError::incompatible(format!(
                "observation has {} agents, the spec had {}",
                obs.n_agents(),
                self.agents
            )));
        }
        Ok(vec![0; self.agents])
    }
}

impl Controller for NetworkProgram {
    fn act(&mut self, obs: &Observation, _mode: ActMode) -> Result<Vec<u32>, PluginError> {
        self.placeholders(obs)
    }

    fn start_episodes(&mut self, _seeds: &[u64]) -> Result<(), PluginError> {
        Ok(())
    }

    fn act_batch(&mut self, obs: &[Observation], _mode: ActMode) -> Result<Vec<Vec<u32>>, PluginError> {
        obs.iter().map(|o| self.placeholders(o)).collect()
    }

    fn observe_batch(&mut self, _rewards: &[&[f32]], _next: &[Observation], _done: bool) -> Result<(), PluginError> {
        Ok(())
    }
}

impl ControllerPlugin for NetworkProgram {
    fn manifest() -> Manifest {
        Manifest {
            name: "network-program".into(),
            kind: PluginKind::Controller,
            version: env!("CARGO_PKG_VERSION").into(),
            description: "leaves every light to the network's own signal program (SUMO runs it)".into(),
            learns: false,
            needs: vec![needs::NETWORK_PROGRAMS.into()],
            config_schema: CONFIG_SCHEMA.into(),
            max_envs: MAX_ENVS,
        }
    }

    fn create(spec: &EnvSpec, config_text: &str, _seed: u64) -> Result<Self, PluginError> {
        let _: Config = parse_config(config_text)?;
        Ok(NetworkProgram { agents: spec.agents.len() })
    }
}

plugin_api::export_controller!(NetworkProgram);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing;

    fn spec(agents: usize) -> EnvSpec {
        let agents = (0..agents).map(|i| testing::agent(&format!("a{i}"), &["G", "r"], &[(0, 0)])).collect();
        testing::spec(agents, &[])
    }

    #[test]
    fn the_manifest_asks_the_host_for_the_network_programs() {
        let m = NetworkProgram::manifest();
        assert_eq!(m.needs, [needs::NETWORK_PROGRAMS]);
        assert!(!m.learns && m.max_envs > 1);
    }

    #[test]
    fn it_answers_every_agent_of_every_environment_and_checks_the_count() {
        let mut c = NetworkProgram::create(&spec(3), "", 0).unwrap();
        let three = testing::observation(&spec(3));
        assert_eq!(c.act(&three, ActMode::Eval).unwrap(), [0, 0, 0]);
        c.start_episodes(&[1, 2]).unwrap();
        assert_eq!(c.act_batch(&[three.clone(), three], ActMode::Train).unwrap().len(), 2);
        let e = c.act(&testing::observation(&spec(2)), ActMode::Eval).unwrap_err();
        assert!(e.message.contains("2 agents, the spec had 3"), "{e}");
    }

    #[test]
    fn a_setting_is_refused_by_name() {
        let e = NetworkProgram::create(&spec(1), "green_s = [30.0]", 0).err().unwrap();
        assert!(e.message.contains("unknown field `green_s`"), "{e}");
    }
}
