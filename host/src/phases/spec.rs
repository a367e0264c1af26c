//! What a phase run is: written once as `phase.json`, read back to resume, compared field by
//! field so a resumed run is the run it claims to continue.
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

use super::Phase;

/// A phase run. Fields added after the first release default to empty, so older folders
/// (including Phase I's `train.json`) still read.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PhaseSpec {
    pub phase: Phase,
    pub plugin: String,
    pub plugin_version: String,
    pub plugin_path: String,
    pub config: String,
    /// The scenario's name (`grid5x5`, `monaco`, a file stem).
    pub network: String,
    /// `--network` as given (a name or a file path), to rebuild the scenario on resume.
    #[serde(default)]
    pub network_source: String,
    /// `--demand-dir` as given (empty: the network's own groups).
    #[serde(default)]
    pub demand_dir: String,
    pub seed: u64,
    pub episodes: u64,
    /// Episodes between checkpoints.
    #[serde(default)]
    pub checkpoint_every: u64,
    /// Environments side by side (`--envs`; 1 = the paper's protocol).
    #[serde(default = "one")]
    pub envs: u32,
    /// Phase I: the windows of an episode as 1-based group numbers; empty = every training
    /// group once, in order (the paper's Phase I).
    #[serde(default)]
    pub windows: Vec<usize>,
    /// The `--env-config` text (empty: the network's defaults).
    #[serde(default)]
    pub env_config: String,
    /// The estimator backbone (empty without an estimator), its library and config.
    #[serde(default)]
    pub backbone: String,
    #[serde(default)]
    pub backbone_path: String,
    #[serde(default)]
    pub backbone_config: String,
    /// The host-side estimator config as TOML (empty: defaults).
    #[serde(default)]
    pub estimator_config: String,
    /// The run folders this phase started from (empty for Phase I).
    #[serde(default)]
    pub controller_from: String,
    #[serde(default)]
    pub estimator_from: String,
    /// [`crate::env::TrafficEnv::fingerprint`]: the network, its added signal programs, the
    /// demand and the agents' actions (empty in folders of older builds, which are not checked).
    #[serde(default)]
    pub environment: String,
}

impl PhaseSpec {
    /// 0-based group of every window of an episode, for `n_groups` training groups.
    pub fn schedule(&self, n_groups: usize) -> Result<Vec<usize>> {
        if self.windows.is_empty() || self.phase != Phase::Baseline {
            return Ok((0..n_groups).collect());
        }
        self.windows
            .iter()
            .map(|&g| {
                if (1..=n_groups).contains(&g) {
                    Ok(g - 1)
                } else {
                    bail!("group {g} is not a training group (1..={n_groups})")
                }
            })
            .collect()
    }

    /// Fails unless `now` describes the same run as `self` (the saved one), naming the first
    /// difference.
    pub fn check_resume(&self, now: &PhaseSpec) -> Result<()> {
        if self.phase != now.phase {
            bail!(
                "cannot resume: the run in this folder is phase {}, this command is phase {}",
                self.phase.name(),
                now.phase.name()
            );
        }
        let fields = [
            ("plugin", &self.plugin, &now.plugin),
            ("plugin config", &self.config, &now.config),
            ("network", &self.network, &now.network),
            ("environment config", &self.env_config, &now.env_config),
            ("--demand-dir", &self.demand_dir, &now.demand_dir),
            ("estimator backbone", &self.backbone, &now.backbone),
            ("backbone config", &self.backbone_config, &now.backbone_config),
        ];
        // Phase I does not read the estimator settings, so a finished Phase I serves runs that
        // try other ones (folders of older builds recorded them there too).
        let estimator = self.phase.reads_estimator_config().then_some((
            "estimator config",
            &self.estimator_config,
            &now.estimator_config,
        ));
        for (what, a, b) in fields.into_iter().chain(estimator) {
            if a != b {
                bail!("cannot resume: the run was started with {what} {a:?}, this command has {b:?}");
            }
        }
        if self.windows != now.windows {
            bail!(
                "cannot resume: the run was started with windows {:?}, this command has {:?}",
                self.windows,
                now.windows
            );
        }
        if self.envs != now.envs {
            bail!("cannot resume: the run was started with --envs {}, this command has {}", self.envs, now.envs);
        }
        if !self.environment.is_empty() && !now.environment.is_empty() && self.environment != now.environment {
            bail!(
                "cannot resume: the network, its signal programs or the demand differ from those the run was started \
                 with (a file changed since: environment fingerprint {} then, {} now); start a new --out for the \
                 changed files",
                crate::env::fingerprint::short(&self.environment),
                crate::env::fingerprint::short(&now.environment)
            );
        }
        if self.seed != now.seed {
            bail!("cannot resume: the run was started with --seed {}, this command has {}", self.seed, now.seed);
        }
        Ok(())
    }

    /// Reads a run folder's spec: `phase.json`, or a Phase I folder of an earlier release's
    /// `train.json`.
    pub fn read(dir: &Path) -> Result<PhaseSpec> {
        let p = dir.join(SPEC_FILE);
        let p = if !p.exists() && dir.join(LEGACY_FILE).exists() { dir.join(LEGACY_FILE) } else { p };
        let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
    }

    /// Whether `dir` holds a run (a spec file).
    pub fn exists(dir: &Path) -> bool {
        dir.join(SPEC_FILE).exists() || dir.join(LEGACY_FILE).exists()
    }

    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        crate::checkpoint::write_text(&dir.join(SPEC_FILE), &serde_json::to_string_pretty(self)?)
    }
}

fn one() -> u32 {
    1
}

pub const SPEC_FILE: &str = "phase.json";
const LEGACY_FILE: &str = "train.json";

/// The spec of the run a checkpoint belongs to: beside `checkpoints/` or in the folder itself.
pub fn of_checkpoint(checkpoint: &Path) -> Option<PhaseSpec> {
    [checkpoint.to_path_buf(), checkpoint.join("../..")].iter().find_map(|d| PhaseSpec::read(d).ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> PhaseSpec {
        PhaseSpec {
            phase: Phase::Robust,
            plugin: "ppo".into(),
            plugin_version: "0.1.0".into(),
            plugin_path: "/x/libppo.so".into(),
            config: String::new(),
            network: "grid5x5".into(),
            network_source: "grid5x5".into(),
            demand_dir: String::new(),
            seed: 42,
            episodes: 10,
            checkpoint_every: 10,
            envs: 1,
            windows: Vec::new(),
            env_config: String::new(),
            backbone: "cnn".into(),
            backbone_path: String::new(),
            backbone_config: String::new(),
            estimator_config: String::new(),
            controller_from: String::new(),
            estimator_from: String::new(),
            environment: String::new(),
        }
    }

    #[test]
    fn resume_names_the_first_difference() {
        let a = spec();
        let mut b = spec();
        b.episodes = 20; // a longer target is a continuation
        a.check_resume(&b).unwrap();
        b.backbone = "gcn".into();
        let e = a.check_resume(&b).unwrap_err().to_string();
        assert!(e.contains("estimator backbone \"cnn\"") && e.contains("\"gcn\""), "{e}");
        let mut c = spec();
        c.seed = 7;
        assert!(a.check_resume(&c).unwrap_err().to_string().contains("--seed 42, this command has 7"));
        let mut d = spec();
        d.phase = Phase::Estimator;
        assert!(a.check_resume(&d).unwrap_err().to_string().contains("phase robust"));
    }

    #[test]
    fn resume_refuses_an_environment_whose_files_changed() {
        let mut a = spec();
        a.environment = "ab".repeat(32);
        let mut b = a.clone();
        a.check_resume(&b).unwrap();
        b.environment = "cd".repeat(32);
        let e = a.check_resume(&b).unwrap_err().to_string();
        assert!(e.contains("differ from those the run was started with") && e.contains("abababababab then"), "{e}");
        // A folder of an older build recorded none: nothing to compare.
        a.environment.clear();
        a.check_resume(&b).unwrap();
    }

    #[test]
    fn every_phase_but_phase_i_resumes_only_with_the_same_estimator_settings() {
        let halted = "reward = \"halted\"\n".to_string();
        for (phase, checked) in
            [(Phase::Baseline, false), (Phase::RandomMixture, true), (Phase::Estimator, true), (Phase::Robust, true)]
        {
            let a = PhaseSpec { phase, ..spec() };
            let b = PhaseSpec { estimator_config: halted.clone(), ..a.clone() };
            let result = a.check_resume(&b);
            assert_eq!(result.is_err(), checked, "{phase:?}: {result:?}");
            if let Err(e) = result {
                assert!(e.to_string().contains("estimator config \"\", this command has \"reward"), "{e}");
            }
        }
    }

    #[test]
    fn an_earlier_releases_phase_i_folder_reads() {
        let dir = tempfile::tempdir().unwrap();
        let legacy = r#"{"phase": "baseline", "plugin": "ppo", "plugin_version": "0.1.0", "plugin_path": "/p",
            "config": "", "network": "grid5x5", "seed": 42, "episodes": 2, "windows": [3], "env_config": ""}"#;
        std::fs::write(dir.path().join("train.json"), legacy).unwrap();
        assert!(PhaseSpec::exists(dir.path()));
        let s = PhaseSpec::read(dir.path()).unwrap();
        assert_eq!((s.phase, s.windows.clone(), s.backbone.as_str()), (Phase::Baseline, vec![3], ""));
        assert_eq!(s.schedule(11).unwrap(), [2]);
        let mut bad = s.clone();
        bad.windows = vec![12];
        assert!(bad.schedule(11).unwrap_err().to_string().contains("group 12 is not a training group"));
    }
}
