//! `host attack`: resolved (controllers opened and built, checkpoints loaded, settings
//! checked) before any episode runs.
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

use host::attack::{AttackBudget, AttackRequest, GivenMixture, Objective, Optimiser};
use host::env::TrafficEnv;
use host::phases::prepare::{DEFAULT_NETWORK, DEFAULT_SEED};
use host::plugin::LoadedPlugin;

use crate::{AttackArgs, ObjectiveArg, OptimiserArg};

/// The most candidates or generations an attack may ask for.
const MAX_SEARCH: usize = 10_000;

pub fn run(a: AttackArgs) -> Result<()> {
    let mut budget = AttackBudget::named(&a.budget)?;
    if let Some(p) = a.population {
        if !(2..=MAX_SEARCH).contains(&p) {
            bail!("--population {p} must be in 2..={MAX_SEARCH} (the method compares candidates)");
        }
        budget.population = p;
    }
    if let Some(g) = a.generations {
        if !(1..=MAX_SEARCH).contains(&g) {
            bail!("--generations {g} must be in 1..={MAX_SEARCH} (--no-search measures the given mixtures only)");
        }
        budget.generations = g;
    }
    if a.no_search {
        if a.mixtures.is_empty() && a.mixture_from.is_empty() && a.estimator_from.is_empty() {
            bail!("--no-search measures only given mixtures: add --mixture, --mixture-from or --estimator-from");
        }
        budget.generations = 0;
    }
    if let Some(h) = a.horizon {
        budget.horizon_s = super::check_horizon(h)?;
    }
    if let Some(r) = a.rollouts {
        budget.final_rollouts = super::check_rollouts(r)?;
    }
    budget.per_window = a.per_window;
    let objective = match a.objective {
        ObjectiveArg::Queue => Objective::Queue,
        ObjectiveArg::Waiting => Objective::Waiting,
    };
    let optimiser = match a.optimiser {
        OptimiserArg::Cem => Optimiser::Cem,
        OptimiserArg::Random => Optimiser::Random,
    };
    let plugins = a.plugins.iter().map(|p| LoadedPlugin::open(p)).collect::<Result<Vec<_>>>()?;
    let entries = host::compare::entries(&plugins, &a.checkpoints)?;
    let s = &a.scenario;
    let seed = s.seed.unwrap_or(DEFAULT_SEED);
    let network = s.network.as_deref().unwrap_or(DEFAULT_NETWORK);
    let scenario = host::scenario::load_with(network, s.demand_dir.as_deref(), s.env_config.as_deref())?;
    let env = TrafficEnv::new(scenario).context("preparing the environment")?;
    if env.scenario().training_groups.len() < 2 {
        bail!("an attack searches mixtures of the training groups; this scenario has fewer than 2");
    }
    // Build every controller here first: a bad config, or a checkpoint of another plugin or
    // network, is refused before any episode.
    for e in &entries {
        let mut c = host::plugin::make_controller(&e.lib, env.spec(), &e.config, seed)
            .with_context(|| format!("controller `{}`", e.label))?;
        if let Some(dir) = &e.checkpoint {
            host::checkpoint::load_into(&mut c, dir, &env.scenario().name)?;
        } else if e.lib.manifest.learns {
            eprintln!("warning: `{}` learns but has no --checkpoint: its untrained policy is attacked", e.label);
        }
    }
    let groups: Vec<String> = env.scenario().training_groups.iter().map(|g| g.name.clone()).collect();
    let mut extra = Vec::new();
    for spec in &a.mixtures {
        extra.push(host::attack::parse_mixture(spec, &groups)?);
    }
    for dir in &a.mixture_from {
        extra.extend(host::attack::worst_found_in(dir, &groups)?);
    }
    for dir in &a.estimator_from {
        extra.push(estimator_mixture(&groups, dir, &format!("CB-WCE mean mixture ({})", dir.display()))?);
        let run = EstimatorRun::read(&groups, dir, objective)?;
        extra.push(run.costliest_round()?);
        extra.extend(run.finalists(a.estimator_finalists, budget.windows())?);
    }
    // attack::run checks these too, but only after the folder lock below has created --out.
    for g in &extra {
        g.check(groups.len(), budget.windows())?;
    }
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from(format!("out/attack-{}-seed{seed}", env.scenario().name)));
    let workers = super::workers(&a.parallel, budget.most_at_once(env.scenario().evaluation_groups().count()))?;
    let source = super::scenario_source(s, false)?;
    let _lock = host::folder_lock::FolderLock::acquire(&out)?;
    host::attack::run(
        &env,
        &AttackRequest {
            entries: &entries,
            seed,
            final_seed: a.final_seed,
            optimiser,
            objective,
            budget,
            workers,
            source: &source,
            out: &out,
            extra,
        },
    )?;
    print!("{}", std::fs::read_to_string(out.join("attack.md"))?);
    eprintln!("attack written to {}", out.join("attack.md").display());
    Ok(())
}

/// What an attack reads of a Phase II or III folder's search: its windows and each episode's
/// cost by the attack's objective (curve.csv's mean queue, or the waiting time summed over the
/// episode's windows).
struct EstimatorRun<'a> {
    dir: &'a std::path::Path,
    envs: u64,
    windows: Vec<host::phases::files::WindowRow>,
    scores: Vec<(u64, f64)>,
}

impl<'a> EstimatorRun<'a> {
    fn read(groups: &[String], dir: &'a std::path::Path, objective: Objective) -> Result<EstimatorRun<'a>> {
        use host::phases::files;
        let ctx = || format!("--estimator-from {}", dir.display());
        let spec = host::phases::PhaseSpec::read(dir).with_context(ctx)?;
        let windows = files::read_windows(&dir.join("windows.csv"), groups.len()).with_context(ctx)?;
        let scores: Vec<(u64, f64)> = match objective {
            Objective::Queue => files::read_curve(&dir.join("curve.csv"))
                .with_context(ctx)?
                .iter()
                .map(|r| (r.episode, r.mean_queue))
                .collect(),
            Objective::Waiting => {
                let mut per: std::collections::BTreeMap<u64, f64> = std::collections::BTreeMap::new();
                for r in &windows {
                    *per.entry(r.episode).or_default() += r.waiting_vehicle_s;
                }
                per.into_iter().collect()
            }
        };
        Ok(EstimatorRun { dir, envs: u64::from(spec.envs), windows, scores })
    }

    /// The mean mixture of the round the CB-WCE found costliest, named with the round's
    /// episodes: its counterpart of a search's worst candidate.
    fn costliest_round(&self) -> Result<GivenMixture> {
        match host::phases::files::costliest_round(&self.windows, &self.scores, self.envs) {
            Some(c) => Ok(GivenMixture::estimator(
                format!("CB-WCE costliest round, episodes {}..{} ({})", c.first, c.last, self.dir.display()),
                c.mean_action,
                self.dir,
            )),
            None => bail!("--estimator-from {}: no scored episodes with estimator windows there", self.dir.display()),
        }
    }

    /// The `wanted` (default: a search's finalists) costliest episodes, each with the weights
    /// its windows ran, for an attack of `windows` windows per episode. Episodes of another
    /// length cannot be replayed: refused when asked for by number, left out with a warning
    /// otherwise, so `--estimator-from` still measures the mean mixtures at any horizon.
    fn finalists(&self, wanted: Option<usize>, windows: usize) -> Result<Vec<GivenMixture>> {
        let n = wanted.unwrap_or(host::attack::FINALISTS);
        let top = host::phases::files::costliest_episodes(&self.windows, &self.scores, n);
        let dir = self.dir.display();
        if let Some(off) = top.iter().find(|c| c.schedule.len() != windows) {
            let why = format!(
                "--estimator-from {dir}: its episode {} ran {} windows, this attack's episodes have {windows} \
                 (give --horizon {} to replay its costliest episodes)",
                off.episode,
                off.schedule.len(),
                off.schedule.len() * 600
            );
            if wanted.is_some() {
                bail!("{why}, or --estimator-finalists 0");
            }
            eprintln!("warning: {why}; its costliest episodes are left out");
            return Ok(Vec::new());
        }
        Ok(top
            .into_iter()
            .enumerate()
            .map(|(i, c)| {
                GivenMixture::estimator_finalist(
                    format!("CB-WCE costliest episode #{}: episode {} ({dir})", i + 1, c.episode),
                    dir.to_string(),
                    c.schedule,
                )
            })
            .collect())
    }
}

/// The mean mixture a phase's CB-WCE chose over its last episodes (its windows.csv), named.
pub fn estimator_mixture(groups: &[String], dir: &std::path::Path, name: &str) -> Result<GivenMixture> {
    let ctx = || format!("--estimator-from {}", dir.display());
    let spec = host::phases::PhaseSpec::read(dir).with_context(ctx)?;
    if !spec.phase.uses_estimator() {
        bail!(
            "--estimator-from {}: a {:?} phase has no CB-WCE; give a Phase II or III folder",
            dir.display(),
            spec.phase
        );
    }
    let section = host::phases::files::learned_section(groups, &[(name, dir)]).with_context(ctx)?;
    match section.and_then(|s| s.phases.into_iter().next()) {
        Some(w) if w.mean_action.len() == groups.len() => {
            Ok(GivenMixture::estimator(name.to_string(), w.mean_action, dir))
        }
        _ => bail!(
            "--estimator-from {}: no estimator windows of these {} groups there (a Phase II or III folder of this network)",
            dir.display(),
            groups.len()
        ),
    }
}
