//! From what a command asked for to a phase ready to run: the run spec resolved once (command
//! line first, then the folder being resumed, then the run the phase starts from, then the
//! defaults), the environment, the controller and estimator built and every checkpoint loaded,
//! all before the first episode.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use super::engine::{run_phase, PhaseObserver, PhaseRun};
use super::files::{read_curve, EpisodeRow};
use super::spec::{of_checkpoint, PhaseSpec};
use super::{Budget, Phase};
use crate::checkpoint;
use crate::env::TrafficEnv;
use crate::estimator::{Estimator, EstimatorConfig};
use crate::folder_lock::FolderLock;
use crate::plugin::{make_controller, Controller, LoadedPlugin};
use crate::rollout::decisions_per_window;
use crate::seeds::{derive, Stream};
use crate::worker::WorkerOptions;

/// The network, seed and checkpoint interval when neither the command nor a run gives one.
pub const DEFAULT_NETWORK: &str = "grid5x5";
pub const DEFAULT_SEED: u64 = 42;
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 10;
/// The most environments one learner drives (each is a worker process).
pub const MAX_ENVS: u32 = 64;

/// How many episodes to run.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    Episodes(u64),
    /// Decisions, rounded up to whole episodes.
    Steps(u64),
    Budget(Budget),
    /// The resumed run's target, else the quick budget.
    Unset,
}

/// What to do with the output folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resume {
    /// A new run: a folder that already holds one is refused.
    Never,
    /// Continue the run in the folder; it must hold one.
    Required,
    /// Continue it when there is one (`host run`'s phases).
    IfPresent,
}

/// What a command asked of one phase. `None` = not given on the command line.
pub struct PhaseRequest<'a> {
    pub phase: Phase,
    pub plugin: Option<&'a LoadedPlugin>,
    /// The estimator backbone (Phases II and III).
    pub backbone: Option<&'a LoadedPlugin>,
    /// Phases II, III and the ablation: the Phase I folder (or checkpoint) to start from.
    pub controller_from: Option<&'a Path>,
    /// Phase III: the Phase II folder the estimator starts from.
    pub estimator_from: Option<&'a Path>,
    pub estimator_config: Option<&'a Path>,
    pub target: Target,
    pub seed: Option<u64>,
    pub network: Option<&'a str>,
    pub demand_dir: Option<&'a Path>,
    pub env_config: Option<&'a Path>,
    pub out: Option<PathBuf>,
    pub resume: Resume,
    pub checkpoint_every: Option<u64>,
    /// Phase I: 1-based groups of an episode's windows; empty = the full cycle.
    pub windows: Vec<usize>,
    /// Environments side by side (`--envs`).
    pub envs: Option<u32>,
    /// How long a worker may take to answer one request (environments in workers).
    pub worker_timeout: std::time::Duration,
}

impl<'a> PhaseRequest<'a> {
    /// A request with nothing given but the phase.
    pub fn new(phase: Phase) -> Self {
        PhaseRequest {
            phase,
            plugin: None,
            backbone: None,
            controller_from: None,
            estimator_from: None,
            estimator_config: None,
            target: Target::Unset,
            seed: None,
            network: None,
            demand_dir: None,
            env_config: None,
            out: None,
            resume: Resume::Never,
            checkpoint_every: None,
            windows: Vec::new(),
            envs: None,
            worker_timeout: std::time::Duration::from_secs(crate::worker::DEFAULT_TIMEOUT_S),
        }
    }
}

/// A phase with everything built and loaded.
pub struct PreparedPhase {
    pub env: TrafficEnv,
    pub controller: Controller,
    pub estimator: Option<Estimator>,
    pub spec: PhaseSpec,
    pub dir: PathBuf,
    /// Episodes already completed (from the folder's checkpoint).
    pub start: u64,
    pub workers: WorkerOptions,
    /// This process's hold on `dir` (crate::folder_lock).
    _lock: FolderLock,
}

impl PreparedPhase {
    /// Whether the target is already reached.
    pub fn finished(&self) -> bool {
        self.start >= self.spec.episodes
    }

    /// Decisions left to run (with N environments, decisions of all N at once count as one).
    pub fn decisions_left(&self) -> u64 {
        let k = self.env.scenario().training_groups.len();
        let windows = self.spec.schedule(k).map(|s| s.len()).unwrap_or(k) as u64;
        let rounds = self.spec.episodes.saturating_sub(self.start) / u64::from(self.spec.envs.max(1));
        rounds * windows * decisions_per_window()
    }

    /// Runs the remaining episodes; returns the rows this session added.
    pub fn run(&mut self, observer: &mut dyn PhaseObserver) -> Result<Vec<EpisodeRow>> {
        let run = PhaseRun { spec: &self.spec, dir: &self.dir, start: self.start, workers: &self.workers };
        let rows = run_phase(&mut self.env, &mut self.controller, self.estimator.as_mut(), run, observer)?;
        Ok(rows.into_iter().filter(|r| r.episode > self.start).collect())
    }
}

fn read_text(p: Option<&Path>, what: &str) -> Result<Option<String>> {
    p.map(|p| std::fs::read_to_string(p).with_context(|| format!("reading {what} {}", p.display()))).transpose()
}

fn nonempty(s: &str) -> Option<&str> {
    (!s.is_empty()).then_some(s)
}

/// The default output folder of a phase run.
pub fn default_dir(phase: Phase, plugin: &str, network: &str, seed: u64) -> PathBuf {
    let prefix = if phase == Phase::Baseline { "train" } else { phase.name() };
    PathBuf::from(format!("out/{prefix}-{plugin}-{network}-seed{seed}"))
}

/// Resolves, builds and loads everything `r` needs, before any episode runs.
pub fn prepare(r: &PhaseRequest) -> Result<PreparedPhase> {
    let phase = r.phase;
    // The folder being resumed, and its spec.
    let saved = match (&r.out, r.resume) {
        (Some(d), Resume::Required) => {
            if !PhaseSpec::exists(d) {
                bail!("--resume {}: no run there (no {} or train.json)", d.display(), super::spec::SPEC_FILE);
            }
            Some(PhaseSpec::read(d).with_context(|| format!("--resume {}", d.display()))?)
        }
        (Some(d), Resume::IfPresent) if PhaseSpec::exists(d) => Some(PhaseSpec::read(d)?),
        (Some(d), Resume::Never) if PhaseSpec::exists(d) => bail!(
            "{} already holds a training run; continue it with --resume {} or choose another --out",
            d.display(),
            d.display()
        ),
        (None, Resume::Required) => bail!("nothing to resume: no folder given"),
        _ => None,
    };
    if let Some(s) = &saved {
        if s.phase != phase {
            bail!("cannot resume: that folder holds phase {}, this command is phase {}", s.phase.name(), phase.name());
        }
    }

    // The controller: where it starts from, the plugin, its config.
    let controller_from = if phase.starts_from_controller() {
        Some(match (r.controller_from, &saved) {
            (Some(p), _) => {
                checkpoint::resolve(p).with_context(|| format!("phase {} needs a Phase I checkpoint", phase.name()))?
            }
            (None, Some(s)) => PathBuf::from(&s.controller_from),
            (None, None) => bail!(
                "phase {} starts from a trained controller: give --controller-from DIR (a Phase I `host train` folder)",
                phase.name()
            ),
        })
    } else {
        None
    };
    let origin = controller_from.as_deref().and_then(of_checkpoint);
    let opened;
    let plugin = match (r.plugin, &saved, &origin) {
        (Some(p), _, _) => p,
        (None, Some(s), _) => {
            opened = LoadedPlugin::open(&s.plugin_path)?;
            &opened
        }
        (None, None, Some(o)) => {
            opened = LoadedPlugin::open(&o.plugin_path)?;
            &opened
        }
        (None, None, None) => match &controller_from {
            Some(c) => bail!("--plugin is required ({} has no phase.json to take it from)", c.display()),
            None => bail!("--plugin is required (or --resume DIR)"),
        },
    };
    let lib = &plugin.lib;
    if lib.manifest.kind != plugin_api::PluginKind::Controller {
        bail!("`{}` is an estimator backbone, not a controller (give it with --estimator)", lib.name());
    }
    if !lib.manifest.learns {
        bail!("`{}` does not learn; there is nothing to train (evaluate it with `host run`)", lib.name());
    }
    // Before the run's config text reaches another plugin (which would refuse its fields).
    if let (Some(o), Some(from)) = (&origin, &controller_from) {
        if o.plugin != lib.name() {
            bail!("{} is of plugin `{}`, not `{}`", from.display(), o.plugin, lib.name());
        }
    }
    let config = plugin
        .config
        .clone()
        .or_else(|| saved.as_ref().map(|s| s.config.clone()))
        .or_else(|| origin.as_ref().map(|o| o.config.clone()))
        .unwrap_or_default();

    // The scenario: from the command line, else the run's, else the run it starts from.
    let from_run = |f: fn(&PhaseSpec) -> &str| -> Option<String> {
        saved.as_ref().map(f).or_else(|| origin.as_ref().map(f)).and_then(nonempty).map(String::from)
    };
    let network = r
        .network
        .map(String::from)
        .or_else(|| from_run(|s| if s.network_source.is_empty() { &s.network } else { &s.network_source }))
        .unwrap_or_else(|| DEFAULT_NETWORK.into());
    let demand_dir: Option<PathBuf> =
        r.demand_dir.map(Path::to_path_buf).or_else(|| from_run(|s| &s.demand_dir).map(PathBuf::from));
    let (env_text, env_origin) = match read_text(r.env_config, "--env-config")? {
        Some(t) => (t, format!("--env-config {}", r.env_config.map(|p| p.display().to_string()).unwrap_or_default())),
        None => (
            saved.as_ref().or(origin.as_ref()).map(|s| s.env_config.clone()).unwrap_or_default(),
            "the run's environment config".to_string(),
        ),
    };
    if let (Some(o), Some(from)) = (&origin, &controller_from) {
        if o.env_config != env_text {
            bail!("the environment config differs from the one {} was trained with", from.display());
        }
    }
    let scenario = crate::scenario::load_text(&network, demand_dir.as_deref(), &env_text, &env_origin)?;
    let env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let fingerprint = env.fingerprint().context("fingerprinting the environment")?;
    if let (Some(o), Some(from)) = (&origin, &controller_from) {
        // Not refused: starting from a controller trained on other demand can be the point.
        if !o.environment.is_empty() && o.environment != fingerprint {
            eprintln!(
                "warning: {} was trained on another network, signal programs or demand than this phase runs on \
                 (a file changed since, or another --demand-dir)",
                from.display()
            );
        }
    }
    let network_name = env.scenario().name.clone();
    let seed = r.seed.or(saved.as_ref().map(|s| s.seed)).or(origin.as_ref().map(|o| o.seed)).unwrap_or(DEFAULT_SEED);

    // The estimator: backbone plugin, its config, the host-side config, where it starts from.
    let estimator_from = match (r.estimator_from, &saved) {
        (Some(p), _) => Some(p.to_path_buf()),
        (None, Some(s)) => nonempty(&s.estimator_from).map(PathBuf::from),
        _ => None,
    };
    let phase2 = estimator_from.as_deref().and_then(|d| PhaseSpec::read(d).ok());
    let est_text = match read_text(r.estimator_config, "--estimator-config")? {
        Some(t) => t,
        None => saved.as_ref().or(phase2.as_ref()).map(|s| s.estimator_config.clone()).unwrap_or_default(),
    };
    let est_config = EstimatorConfig::parse(&est_text).context("estimator config")?;
    let opened_backbone;
    let backbone = if phase.uses_estimator() {
        let b = match r.backbone {
            Some(b) => b,
            None => {
                let inherited = saved.as_ref().or(phase2.as_ref()).and_then(|s| nonempty(&s.backbone_path));
                let arg = inherited.map(String::from).unwrap_or_else(|| default_backbone(&env).to_string());
                opened_backbone = LoadedPlugin::open(&arg).with_context(|| format!("--estimator {arg}"))?;
                &opened_backbone
            }
        };
        let bconfig = b
            .config
            .clone()
            .or_else(|| saved.as_ref().or(phase2.as_ref()).map(|s| s.backbone_config.clone()))
            .unwrap_or_default();
        Some((b, bconfig))
    } else {
        None
    };

    // The target and the spec.
    let windows = if !r.windows.is_empty() {
        r.windows.clone()
    } else {
        saved.as_ref().map(|s| s.windows.clone()).unwrap_or_default()
    };
    if phase != Phase::Baseline && !windows.is_empty() {
        bail!("--windows is for Phase I (baseline); phase {} mixes all groups by episode", phase.name());
    }
    let k = env.scenario().training_groups.len();
    let mut spec = PhaseSpec {
        phase,
        plugin: lib.name().to_string(),
        plugin_version: lib.manifest.version.clone(),
        plugin_path: lib.path.display().to_string(),
        config: config.clone(),
        network: network_name.clone(),
        network_source: network.clone(),
        demand_dir: demand_dir.as_ref().map(|d| d.display().to_string()).unwrap_or_default(),
        seed,
        episodes: 0,
        checkpoint_every: r
            .checkpoint_every
            .or(saved.as_ref().map(|s| s.checkpoint_every).filter(|&e| e > 0))
            .unwrap_or(DEFAULT_CHECKPOINT_EVERY),
        envs: r.envs.or(saved.as_ref().map(|s| s.envs)).unwrap_or(1),
        windows,
        env_config: env_text,
        backbone: backbone.as_ref().map(|(b, _)| b.name().to_string()).unwrap_or_default(),
        backbone_path: backbone.as_ref().map(|(b, _)| b.lib.path.display().to_string()).unwrap_or_default(),
        backbone_config: backbone.as_ref().map(|(_, c)| c.clone()).unwrap_or_default(),
        // Not for Phase I, which does not read it (resuming checks what is recorded).
        estimator_config: if phase.reads_estimator_config() { est_text } else { String::new() },
        controller_from: controller_from.as_ref().map(|p| p.display().to_string()).unwrap_or_default(),
        estimator_from: estimator_from.as_ref().map(|p| p.display().to_string()).unwrap_or_default(),
        environment: fingerprint,
    };
    let per_episode = decisions_per_window() * spec.schedule(k)?.len() as u64;
    spec.episodes = match &r.target {
        Target::Episodes(e) => *e,
        Target::Steps(s) => s.div_ceil(per_episode),
        Target::Budget(b) => b.episodes(phase, per_episode),
        Target::Unset => match &saved {
            Some(s) => s.episodes,
            None => Budget::parse("quick")?.episodes(phase, per_episode),
        },
    };
    if spec.episodes == 0 {
        bail!("a phase needs at least one episode");
    }
    if spec.envs == 0 || spec.envs > MAX_ENVS {
        bail!("--envs {} must be between 1 and {MAX_ENVS}", spec.envs);
    }
    if spec.envs > lib.manifest.max_envs {
        bail!(
            "`{}` drives at most {} environment(s) at once (its manifest's max_envs); --envs {} needs a plugin with batch support",
            lib.name(),
            lib.manifest.max_envs,
            spec.envs
        );
    }
    if phase.uses_estimator() {
        est_config.check_envs(spec.envs).context("estimator config")?;
    }
    // Rounds of N episodes: the target rounds up to whole rounds.
    spec.episodes = spec.episodes.div_ceil(u64::from(spec.envs)) * u64::from(spec.envs);
    if spec.checkpoint_every == 0 {
        bail!("--checkpoint-every must be at least 1");
    }
    if let Some(s) = &saved {
        s.check_resume(&spec)?;
    }
    let dir = r.out.clone().unwrap_or_else(|| default_dir(phase, &spec.plugin, &network_name, seed));

    // Build everything, and load every checkpoint, before the first episode.
    let mut controller = make_controller(lib, env.spec(), &config, seed)?;
    let mut estimator = match &backbone {
        Some((b, bconfig)) => {
            let net =
                est_config.create_backbone(&b.lib, env.spec(), bconfig, derive(seed, Stream::PluginInit, &[1]))?;
            Some(Estimator::new(net, est_config.clone(), env.spec()))
        }
        None => None,
    };
    let own = match &saved {
        Some(_) => resumable_checkpoint(&dir, spec.checkpoint_every)?,
        None => None,
    };
    let start = match &own {
        Some(ck) => {
            let state = if phase.controller_learns() {
                checkpoint::load_into(&mut controller, ck, &network_name)?
            } else {
                if let Some(from) = &controller_from {
                    checkpoint::load_into(&mut controller, from, &network_name)?;
                }
                checkpoint::read_state(ck)?
            };
            if let Some(e) = estimator.as_mut() {
                checkpoint::verify(ck)?;
                e.load(ck)?;
            }
            state.episode
        }
        None => {
            if let Some(from) = &controller_from {
                checkpoint::load_into(&mut controller, from, &network_name)
                    .with_context(|| format!("starting phase {} from {}", phase.name(), from.display()))?;
            }
            if let (Some(e), Some(from)) = (estimator.as_mut(), &estimator_from) {
                let ck = checkpoint::latest(from)
                    .filter(|c| c.join("estimator.json").exists())
                    .with_context(|| format!("{} has no estimator checkpoint (run Phase II first)", from.display()))?;
                checkpoint::verify(&ck)?;
                e.load(&ck).with_context(|| format!("starting phase {} from {}", phase.name(), ck.display()))?;
            } else if phase == Phase::Robust {
                bail!("phase robust (III) starts from a Phase II estimator: give --estimator-from DIR");
            }
            0
        }
    };
    // Held until the phase is dropped. Taken after every check, so a refused command writes
    // nothing; what it read meanwhile (checkpoints are renamed into place whole) it drops.
    let lock = FolderLock::acquire(&dir)?;
    spec.write(&dir)?;
    let workers = WorkerOptions { workers: spec.envs as usize, timeout: r.worker_timeout };
    Ok(PreparedPhase { env, controller, estimator, spec, dir, start, workers, _lock: lock })
}

/// The estimator backbone of a network when none is given: the CNN on a grid, the GCN elsewhere.
pub fn default_backbone(env: &TrafficEnv) -> &'static str {
    if matches!(env.spec().layout, plugin_api::Layout::Grid { .. }) {
        "cnn"
    } else {
        "gcn"
    }
}

/// The checkpoint a resumed run continues from, `None` when it stopped before its first one; an
/// error when the folder shows a checkpoint should be there and none is usable.
fn resumable_checkpoint(dir: &Path, every: u64) -> Result<Option<PathBuf>> {
    if let Some(ck) = checkpoint::latest(dir) {
        return Ok(Some(ck));
    }
    let latest = dir.join("checkpoints/latest");
    if latest.exists() || latest.is_symlink() {
        let name = std::fs::read_to_string(&latest).unwrap_or_default();
        bail!(
            "cannot resume {}: {} names {:?}, which is not a complete checkpoint",
            dir.display(),
            latest.display(),
            name.trim()
        );
    }
    let done = read_curve(&dir.join("curve.csv"))?.iter().map(|r| r.episode).max().unwrap_or(0);
    if done >= every {
        bail!(
            "cannot resume {}: {done} episodes ran, so a checkpoint should exist, but {} is missing",
            dir.display(),
            latest.display()
        );
    }
    Ok(None)
}
