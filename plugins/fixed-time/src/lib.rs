//! Fixed-time control: every agent cycles through its phases with fixed green times.
//!
//! Greens are whole decision intervals (the host decides every 5 s); a green of 30 s holds a
//! phase for 6 decisions. The host inserts the 2 s clearance whenever the phase changes, inside
//! the first interval of the new phase. All agents start the cycle at t = 0 (no offsets).
use plugin_api::{
    config, export_controller, parse_config, ActMode, Controller, ControllerPlugin, EnvSpec, Manifest, Observation,
    PluginError, PluginKind,
};
use serde::Deserialize;

/// Configuration (TOML). Defaults are the static program shipped in the grid network: 30 s greens.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Green seconds per phase of the cycle; one value applies to every phase. Rounded up to
    /// whole decision intervals.
    pub green_s: Vec<f64>,
    /// Action indices to cycle through, in order; empty = every action of each agent.
    pub cycle: Vec<u32>,
}

impl Default for Config {
    fn default() -> Self {
        Config { green_s: vec![30.0], cycle: Vec::new() }
    }
}

pub const CONFIG_SCHEMA: &str = r#"# fixed-time
# Green seconds per phase of the cycle; one value applies to every phase.
# Rounded up to whole decision intervals (5 s).
green_s = [30.0]
# Action indices to cycle through, in order; [] = every action of each agent.
cycle = []
"#;

struct AgentCycle {
    /// (action, decisions to hold it)
    steps: Vec<(u32, u32)>,
}

pub struct FixedTime {
    agents: Vec<AgentCycle>,
    /// Decisions since the episode started.
    t: u64,
}

impl FixedTime {
    fn action(&self, a: usize) -> u32 {
        let steps = &self.agents[a].steps;
        let period: u64 = steps.iter().map(|s| u64::from(s.1)).sum();
        let mut k = self.t % period;
        for &(action, hold) in steps {
            if k < u64::from(hold) {
                return action;
            }
            k -= u64::from(hold);
        }
        steps[0].0
    }
}

impl Controller for FixedTime {
    fn start_episode(&mut self, _seed: u64) -> Result<(), PluginError> {
        self.t = 0;
        Ok(())
    }

    fn act(&mut self, obs: &Observation, _mode: ActMode) -> Result<Vec<u32>, PluginError> {
        if obs.n_agents() != self.agents.len() {
            return Err(PluginError::incompatible(format!(
                "observation has {} agents, the spec had {}",
                obs.n_agents(),
                self.agents.len()
            )));
        }
        let actions = (0..self.agents.len()).map(|a| self.action(a)).collect();
        self.t += 1;
        Ok(actions)
    }

    fn save(&self) -> Result<Vec<u8>, PluginError> {
        Ok(self.t.to_le_bytes().to_vec())
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        let b: [u8; 8] = bytes.try_into().map_err(|_| PluginError::checkpoint("expected 8 bytes"))?;
        self.t = u64::from_le_bytes(b);
        Ok(())
    }
}

impl ControllerPlugin for FixedTime {
    fn manifest() -> Manifest {
        Manifest {
            name: "fixed-time".into(),
            kind: PluginKind::Controller,
            version: env!("CARGO_PKG_VERSION").into(),
            description: "cycles every agent's phases with fixed green times".into(),
            learns: false,
            needs: Default::default(),
            config_schema: CONFIG_SCHEMA.into(),
            max_envs: 1,
        }
    }

    fn create(spec: &EnvSpec, config_text: &str, _seed: u64) -> Result<Self, PluginError> {
        let cfg: Config = parse_config(config_text)?;
        config::check(!cfg.green_s.is_empty(), || "green_s must hold at least one value".into())?;
        for g in &cfg.green_s {
            config::check(g.is_finite() && *g > 0.0, || format!("green_s value {g} must be positive"))?;
        }
        let dt = spec.decision_interval_s;
        let mut agents = Vec::new();
        for agent in spec.agents.iter() {
            let n = agent.n_actions() as u32;
            let cycle: Vec<u32> = if cfg.cycle.is_empty() { (0..n).collect() } else { cfg.cycle.clone() };
            if let Some(bad) = cycle.iter().find(|&&a| a >= n) {
                return Err(PluginError::config(format!(
                    "cycle action {bad} does not exist at {} ({n} actions)",
                    agent.id
                )));
            }
            if cfg.green_s.len() != 1 && cfg.green_s.len() != cycle.len() {
                return Err(PluginError::config(format!(
                    "green_s has {} values; give one or one per cycle entry ({})",
                    cfg.green_s.len(),
                    cycle.len()
                )));
            }
            let steps = cycle
                .iter()
                .enumerate()
                .map(|(i, &a)| {
                    let g = cfg.green_s[if cfg.green_s.len() == 1 { 0 } else { i }];
                    (a, ((g / dt).ceil() as u32).max(1))
                })
                .collect();
            agents.push(AgentCycle { steps });
        }
        Ok(FixedTime { agents, t: 0 })
    }
}

export_controller!(FixedTime);

#[cfg(test)]
mod tests {
    use super::*;
    use plugin_api::testing;

    fn spec(actions: &[usize]) -> EnvSpec {
        let agents = actions
            .iter()
            .enumerate()
            .map(|(i, &n)| testing::agent(&format!("a{i}"), &vec!["G"; n], &[(0, 0)]))
            .collect();
        testing::spec(agents, &[])
    }

    fn obs(n: usize) -> Observation {
        testing::observation(&spec(&vec![1; n]))
    }

    fn run(c: &mut FixedTime, steps: usize, agents: usize) -> Vec<Vec<u32>> {
        (0..steps).map(|_| c.act(&obs(agents), ActMode::Eval).unwrap()).collect()
    }

    #[test]
    fn cycles_each_phase_for_its_green_in_whole_intervals() {
        // 12 s rounds up to 3 intervals, 5 s is one.
        let mut c = FixedTime::create(&spec(&[2]), "green_s = [12.0, 5.0]", 0).unwrap();
        let got: Vec<u32> = run(&mut c, 8, 1).into_iter().map(|a| a[0]).collect();
        assert_eq!(got, [0, 0, 0, 1, 0, 0, 0, 1]);
    }

    #[test]
    fn default_is_30_s_per_phase_over_every_action() {
        let mut c = FixedTime::create(&spec(&[3, 2]), "", 0).unwrap();
        let got = run(&mut c, 19, 2);
        assert_eq!(got[0], [0, 0]);
        assert_eq!(got[6], [1, 1]);
        assert_eq!(got[12], [2, 0]);
        assert_eq!(got[18], [0, 1]);
    }

    #[test]
    fn explicit_cycle_and_restart() {
        let mut c = FixedTime::create(&spec(&[5]), "cycle = [2, 0]\ngreen_s = [5.0]", 0).unwrap();
        assert_eq!(run(&mut c, 3, 1), [[2], [0], [2]]);
        c.start_episode(1).unwrap();
        assert_eq!(run(&mut c, 1, 1), [[2]]);
    }

    #[test]
    fn bad_configs_are_rejected_with_the_field() {
        let e = FixedTime::create(&spec(&[2]), "green = [3.0]", 0).err().unwrap();
        assert!(e.message.contains("unknown field `green`"), "{e}");
        let e = FixedTime::create(&spec(&[2]), "cycle = [4]", 0).err().unwrap();
        assert!(e.message.contains("cycle action 4"), "{e}");
        let e = FixedTime::create(&spec(&[2]), "green_s = [-1.0]", 0).err().unwrap();
        assert!(e.message.contains("positive"), "{e}");
        let e = FixedTime::create(&spec(&[3]), "green_s = [5.0, 10.0]", 0).err().unwrap();
        assert!(e.message.contains("one per cycle entry"), "{e}");
    }

    #[test]
    fn save_and_load_resume_the_cycle() {
        let mut a = FixedTime::create(&spec(&[4]), "green_s = [5.0]", 0).unwrap();
        run(&mut a, 3, 1);
        let mut b = FixedTime::create(&spec(&[4]), "green_s = [5.0]", 0).unwrap();
        b.load(&a.save().unwrap()).unwrap();
        assert_eq!(run(&mut a, 4, 1), run(&mut b, 4, 1));
        assert!(b.load(&[1, 2]).is_err());
    }
}
