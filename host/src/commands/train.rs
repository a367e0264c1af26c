//! `host train`: one phase, new or resumed, through the phase engine.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use host::phases::prepare::{PreparedPhase, Resume, Target};
use host::phases::{prepare, Budget, Phase, PhaseRequest, PhaseSpec};
use host::plugin::LoadedPlugin;

use super::progress::{PhaseProgress, Stage};
use crate::{EstimatorArgs, LearnArgs, ScenarioArgs};

/// What `host train` was asked for.
pub struct TrainRequest<'a> {
    pub plugin: Option<&'a str>,
    pub phase: Option<&'a str>,
    pub controller_from: Option<&'a Path>,
    pub estimator_from: Option<&'a Path>,
    pub estimator: &'a EstimatorArgs,
    pub episodes: Option<u64>,
    pub steps: Option<u64>,
    pub budget: Option<&'a str>,
    pub resume: Option<&'a Path>,
    pub checkpoint_every: Option<u64>,
    pub windows: &'a [usize],
    pub learn: &'a LearnArgs,
    pub scenario: &'a ScenarioArgs,
    pub out: Option<&'a Path>,
}

/// The phase `host train` runs: `--phase`, else the phase of the `--resume` folder, else Phase I.
fn phase_of(r: &TrainRequest) -> Result<Phase> {
    if let Some(p) = r.phase {
        return Phase::parse(p)
            .with_context(|| format!("unknown --phase {p:?}; use baseline, estimator, robust or random-mixture"));
    }
    match r.resume {
        Some(d) if PhaseSpec::exists(d) => Ok(PhaseSpec::read(d)?.phase),
        _ => Ok(Phase::Baseline),
    }
}

pub fn run(r: &TrainRequest) -> Result<PathBuf> {
    let phase = phase_of(r)?;
    if phase == Phase::Baseline {
        if r.controller_from.is_some()
            || r.estimator_from.is_some()
            || r.estimator.estimator.is_some()
            || r.estimator.estimator_config.is_some()
        {
            bail!("--controller-from, --estimator-from, --estimator and --estimator-config are for phases estimator, robust and random-mixture, not baseline");
        }
    } else if !r.windows.is_empty() || r.steps.is_some() {
        bail!("--windows and --steps are for Phase I (baseline); phase {} mixes all groups by episode", phase.name());
    }
    if r.episodes == Some(0) || r.steps == Some(0) {
        bail!("--episodes and --steps must be at least 1");
    }
    let target = match (r.episodes, r.steps, r.budget) {
        (Some(e), _, _) => Target::Episodes(e),
        (_, Some(s), _) => Target::Steps(s),
        (_, _, Some(b)) => Target::Budget(Budget::parse(b)?),
        _ => Target::Unset,
    };
    let plugin = r.plugin.map(LoadedPlugin::open).transpose()?;
    let backbone = r
        .estimator
        .estimator
        .as_deref()
        .map(|b| LoadedPlugin::open(b).with_context(|| format!("--estimator {b}")))
        .transpose()?;
    let s = r.scenario;
    let request = PhaseRequest {
        plugin: plugin.as_ref(),
        backbone: backbone.as_ref(),
        controller_from: r.controller_from,
        estimator_from: r.estimator_from,
        estimator_config: r.estimator.estimator_config.as_deref(),
        target,
        seed: s.seed,
        network: s.network.as_deref(),
        demand_dir: s.demand_dir.as_deref(),
        env_config: s.env_config.as_deref(),
        out: r.resume.or(r.out).map(Path::to_path_buf),
        resume: if r.resume.is_some() { Resume::Required } else { Resume::Never },
        checkpoint_every: r.checkpoint_every,
        windows: r.windows.to_vec(),
        envs: r.learn.envs,
        worker_timeout: super::step_timeout(r.learn)?,
        ..PhaseRequest::new(phase)
    };
    let mut p = prepare(&request)?;
    let stage = Stage::only(what(&p));
    run_prepared(&mut p, stage)?;
    Ok(p.dir)
}

/// "Phase II (estimator) of `ppo`".
pub fn what(p: &PreparedPhase) -> String {
    format!("{} ({}) of `{}`", p.spec.phase.title(), p.spec.phase.name(), p.spec.plugin)
}

/// Runs a prepared phase with its progress, then says what it did.
pub fn run_prepared(p: &mut PreparedPhase, stage: Stage) -> Result<()> {
    let (phase, start, target) = (p.spec.phase, p.start, p.spec.episodes);
    if p.finished() {
        if phase == Phase::Baseline {
            eprintln!("{}: already trained for {start} episodes (target {target})", p.dir.display());
        } else {
            eprintln!("{}: phase {} already ran {start} episodes (target {target})", p.dir.display(), phase.name());
        }
        return Ok(());
    }
    let mut progress = PhaseProgress::new(stage, p.decisions_left(), start, target);
    let rows = p.run(&mut progress);
    progress.finish();
    let rows = rows?;
    if let (Some(first), Some(last)) = (rows.first(), rows.last()) {
        let estimator = if phase.uses_estimator() {
            format!(", estimator reward {:.4e} -> {:.4e}", first.estimator_reward, last.estimator_reward)
        } else {
            String::new()
        };
        eprintln!(
            "{} ({}) of `{}`, episodes {}..{}: mean queue {:.1} -> {:.1}, mean speed {:.2} -> {:.2} m/s{estimator}; output in {}",
            phase.title(),
            phase.name(),
            p.spec.plugin,
            first.episode,
            last.episode,
            first.mean_queue,
            last.mean_queue,
            first.mean_speed,
            last.mean_speed,
            p.dir.display()
        );
    }
    Ok(())
}
