//! What an attack keeps as it goes (`progress.json`), so that an interrupted one resumes.
//!
//! A paper-budget attack is about a thousand hour-long episodes. After each generation of each
//! controller's search, and after each controller's final stage, the costs measured so far are
//! written (atomically). A rerun with the same settings replays the kept generations through
//! the same search (which proposes the same candidates from the same seed, since it only ever
//! saw these costs) and runs only what is missing, so the report is the one an uninterrupted
//! attack writes. Kept costs are never reused under other settings: the file names what they
//! were measured under, and a rerun that differs starts over.
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use super::{AttackRequest, Cost, Mixture};
use crate::checkpoint::write_text;

const FILE: &str = "progress.json";
const SCHEMA: &str = "drmarl.attack-progress.v1";

/// Where an attack writing into `out` keeps its progress.
pub fn path(out: &Path) -> PathBuf {
    out.join(FILE)
}

/// One controller as the attack ran it; the library by plugin name, so a rebuilt binary
/// folder resumes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerKey {
    pub label: String,
    pub plugin: String,
    pub config: String,
    pub checkpoint: Option<PathBuf>,
}

/// Everything the kept costs depend on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub network: String,
    pub seed: u64,
    /// `--final-seed` when it is not `seed`; absent otherwise, as in files of earlier builds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_seed: Option<u64>,
    pub optimiser: String,
    /// The CEM's refit (`Optimiser::refit`); absent in files of builds before the ranked one,
    /// whose CEM searches therefore start over rather than resume on other candidates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refit: Option<String>,
    pub objective: String,
    pub population: usize,
    pub generations: usize,
    pub horizon_s: u32,
    pub final_rollouts: u32,
    pub per_window: bool,
    pub controllers: Vec<ControllerKey>,
    /// Mixtures measured in the final stage beside the search's (name, weights per window).
    #[serde(deserialize_with = "extra_of_any_build")]
    pub extra: Vec<(String, Mixture)>,
    pub scenario: crate::worker::protocol::ScenarioSource,
    /// [`crate::env::TrafficEnv::fingerprint`], so costs measured before a network, program or
    /// demand file changed are not reused; absent in files of earlier builds, which resume
    /// without the check.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<String>,
}

impl Settings {
    pub fn of(network: &str, environment: String, r: &AttackRequest) -> Settings {
        let b = &r.budget;
        Settings {
            environment: Some(environment),
            network: network.to_string(),
            seed: r.seed,
            final_seed: r.distinct_final_seed(),
            optimiser: format!("{:?}", r.optimiser),
            refit: r.optimiser.refit().map(str::to_string),
            objective: r.objective.name().to_string(),
            population: b.population,
            generations: b.generations,
            horizon_s: b.horizon_s,
            final_rollouts: b.final_rollouts,
            per_window: b.per_window,
            controllers: r
                .entries
                .iter()
                .map(|e| ControllerKey {
                    label: e.label.clone(),
                    plugin: e.lib.manifest.name.clone(),
                    config: e.config.clone(),
                    checkpoint: e.checkpoint.clone(),
                })
                .collect(),
            extra: r.extra.iter().map(|g| (g.name.clone(), g.mixture.clone())).collect(),
            scenario: r.source.clone(),
        }
    }
}

/// Builds before `--mixture` kept one weight vector per extra mixture (the CB-WCE's); read as
/// one window, so their kept costs still resume.
fn extra_of_any_build<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<(String, Mixture)>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Kept {
        PerWindow(Mixture),
        One(Vec<f64>),
    }
    let rows: Vec<(String, Kept)> = Deserialize::deserialize(d)?;
    Ok(rows
        .into_iter()
        .map(|(n, k)| match k {
            Kept::PerWindow(m) => (n, m),
            Kept::One(w) => (n, vec![w]),
        })
        .collect())
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub schema: String,
    pub settings: Settings,
    /// Per controller: the costs of each finished generation's candidates, in order.
    pub generations: Vec<Vec<Vec<Cost>>>,
    /// Per controller: its final-stage costs (rows × rollouts), once run.
    pub finals: Vec<Option<Vec<Cost>>>,
}

impl Progress {
    pub fn new(settings: Settings) -> Progress {
        let n = settings.controllers.len();
        Progress { schema: SCHEMA.into(), settings, generations: vec![Vec::new(); n], finals: vec![None; n] }
    }

    /// The progress kept in `out` for these settings, or a fresh one; `note` says why a kept
    /// file is not used.
    pub fn resume(out: &Path, settings: Settings) -> (Progress, Option<String>) {
        let kept = match read(out) {
            Ok(Some(p)) => p,
            Ok(None) => return (Progress::new(settings), None),
            Err(e) => return (Progress::new(settings), Some(format!("{e:#}; starting over"))),
        };
        // A file of a build before the fingerprint says nothing of the environment: compared
        // without it, and saved again with this one.
        let mut compared = settings.clone();
        if kept.settings.environment.is_none() {
            compared.environment = None;
        }
        if kept.settings != compared {
            let why = format!(
                "{} was measured under other settings ({}); this attack starts over",
                path(out).display(),
                first_difference(&kept.settings, &compared)
            );
            return (Progress::new(settings), Some(why));
        }
        let mut kept = kept;
        kept.settings.environment = settings.environment;
        (kept, None)
    }

    pub fn save(&self, out: &Path) -> Result<()> {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        write_text(&path(out), &(serde_json::to_string(self)? + "\n"))
    }

    /// Episodes kept: what a resume does not run again.
    pub fn episodes(&self) -> usize {
        let search: usize = self.generations.iter().flatten().map(Vec::len).sum();
        search + self.finals.iter().flatten().map(Vec::len).sum::<usize>()
    }

    /// Where the attack stands, for `host status`: "`ppo` generation 5/16 of its search".
    pub fn describe(&self) -> String {
        let s = &self.settings;
        let searched: Vec<String> = s
            .controllers
            .iter()
            .zip(&self.generations)
            .map(|(c, g)| format!("`{}` {}/{} generations", c.label, g.len(), s.generations))
            .collect();
        let finals = self.finals.iter().filter(|f| f.is_some()).count();
        format!(
            "search: {}; final stage: {finals}/{} controllers ({} episodes kept)",
            searched.join(", "),
            s.controllers.len(),
            self.episodes()
        )
    }
}

/// The progress kept in `out`, if any.
pub fn read(out: &Path) -> Result<Option<Progress>> {
    let path = path(out);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let p: Progress =
        serde_json::from_str(&text).with_context(|| format!("{}: not an attack's progress", path.display()))?;
    if p.schema != SCHEMA {
        anyhow::bail!("{}: schema {:?}, this build reads {SCHEMA:?}", path.display(), p.schema);
    }
    Ok(Some(p))
}

/// The first setting that differs, by name, for the message that discards kept costs.
fn first_difference(a: &Settings, b: &Settings) -> String {
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) =
        (serde_json::to_value(a), serde_json::to_value(b))
    else {
        return "settings".into();
    };
    // Both ways: a setting one build writes and another leaves out is a difference too.
    let missing_from_a = b.keys().find(|k| !a.contains_key(*k));
    a.iter()
        .find(|(k, v)| b.get(*k) != Some(*v))
        .map(|(k, _)| k)
        .or(missing_from_a)
        .map(|k| k.replace('_', " "))
        .unwrap_or_else(|| "settings".into())
}

/// Settings of a smoke attack on one controller, for tests here and in `host status`.
#[cfg(test)]
pub fn example_settings() -> Settings {
    Settings {
        network: "grid5x5".into(),
        seed: 3,
        final_seed: None,
        optimiser: "Cem".into(),
        refit: Some("ranked-half".into()),
        objective: "queue".into(),
        population: 4,
        generations: 2,
        horizon_s: 600,
        final_rollouts: 1,
        per_window: false,
        controllers: vec![ControllerKey {
            label: "ppo".into(),
            plugin: "ppo".into(),
            config: String::new(),
            checkpoint: Some("/r/phase1".into()),
        }],
        extra: vec![("CB-WCE".into(), vec![vec![0.25, 0.75]])],
        scenario: crate::worker::protocol::ScenarioSource {
            network: "grid5x5".into(),
            demand_dir: None,
            env_text: String::new(),
            trip_statistics: true,
            co2: false,
        },
        environment: Some("e".repeat(64)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        example_settings()
    }

    fn cost(q: f64) -> Cost {
        Cost { queue: q, speed: 1.0 / 3.0, waiting_vh: q * 0.1 }
    }

    #[test]
    fn kept_costs_come_back_exactly_under_the_same_settings_only() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = Progress::new(settings());
        p.generations[0].push(vec![cost(1.0 / 7.0), cost(2.5), cost(3.0), cost(0.1)]);
        p.save(dir.path()).unwrap();
        let (back, note) = Progress::resume(dir.path(), settings());
        assert_eq!(note, None);
        // Bit for bit: the replayed search must be told exactly what it was told before.
        assert_eq!(back, p);
        assert_eq!(back.episodes(), 4);
        assert_eq!(back.describe(), "search: `ppo` 1/2 generations; final stage: 0/1 controllers (4 episodes kept)");

        let mut other = settings();
        other.controllers[0].checkpoint = Some("/r/phase3".into());
        let (fresh, note) = Progress::resume(dir.path(), other);
        assert_eq!(fresh.episodes(), 0);
        let note = note.unwrap();
        assert!(note.contains("measured under other settings (controllers)") && note.contains("starts over"), "{note}");
        let mut other = settings();
        other.horizon_s = 1200;
        assert!(Progress::resume(dir.path(), other).1.unwrap().contains("(horizon s)"));
        let mut other = settings();
        other.environment = Some("f".repeat(64));
        assert!(Progress::resume(dir.path(), other).1.unwrap().contains("(environment)"));
    }

    #[test]
    fn costs_kept_by_a_build_before_the_fingerprint_resume_and_then_carry_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut old = Progress::new(settings());
        old.settings.environment = None;
        old.generations[0].push(vec![cost(1.0), cost(2.0), cost(3.0), cost(4.0)]);
        old.save(dir.path()).unwrap();
        assert!(!std::fs::read_to_string(dir.path().join(FILE)).unwrap().contains("environment"));
        let (back, note) = Progress::resume(dir.path(), settings());
        assert_eq!((back.episodes(), note), (4, None));
        assert_eq!(back.settings, settings(), "saved again, the file records this environment");
    }

    #[test]
    fn a_cem_search_kept_by_a_build_with_the_older_refit_starts_over() {
        // The file of a build before the ranked refit has no "refit": its later generations'
        // costs belong to candidates this build would not propose.
        let dir = tempfile::tempdir().unwrap();
        let mut old = Progress::new(settings());
        old.generations[0].push(vec![cost(1.0), cost(2.0), cost(3.0), cost(4.0)]);
        let mut value = serde_json::to_value(&old).unwrap();
        value["settings"].as_object_mut().unwrap().remove("refit").unwrap();
        std::fs::write(dir.path().join(FILE), value.to_string()).unwrap();
        let (p, note) = Progress::resume(dir.path(), settings());
        assert_eq!(p.episodes(), 0);
        assert!(note.unwrap().contains("measured under other settings (refit)"));
        // Random search's file is written as before (no refit), so its kept costs still resume.
        let mut random = settings();
        (random.optimiser, random.refit) = ("Random".into(), None);
        let mut kept = Progress::new(random.clone());
        kept.generations[0].push(vec![cost(1.0), cost(2.0), cost(3.0), cost(4.0)]);
        kept.save(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join(FILE)).unwrap();
        assert!(!text.contains("refit"), "{text}");
        let (back, note) = Progress::resume(dir.path(), random);
        assert_eq!((back.episodes(), note), (4, None));
    }

    #[test]
    fn a_file_of_a_build_with_one_weight_vector_per_extra_mixture_resumes() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = Progress::new(settings());
        p.generations[0].push(vec![cost(1.0), cost(2.0), cost(3.0), cost(4.0)]);
        let mut value = serde_json::to_value(&p).unwrap();
        assert_eq!(value["settings"]["extra"], serde_json::json!([["CB-WCE", [[0.25, 0.75]]]]));
        value["settings"]["extra"] = serde_json::json!([["CB-WCE", [0.25, 0.75]]]);
        std::fs::write(dir.path().join(FILE), value.to_string()).unwrap();
        let (back, note) = Progress::resume(dir.path(), settings());
        assert_eq!((back.episodes(), note), (4, None));
    }

    #[test]
    fn an_unreadable_progress_file_is_named_and_set_aside() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(Progress::resume(dir.path(), settings()).1, None);
        std::fs::write(dir.path().join(FILE), "{\"schema\": 1").unwrap();
        let (p, note) = Progress::resume(dir.path(), settings());
        assert_eq!(p.episodes(), 0);
        let note = note.unwrap();
        assert!(note.contains("progress.json: not an attack's progress") && note.contains("starting over"), "{note}");
    }
}
