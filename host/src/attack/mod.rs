//! `host attack`: adversarial evaluation over the whole simplex of demand mixtures. For each
//! frozen controller, a black-box search (the cross-entropy method, or random search with the
//! same episodes) looks for the mixture of the training groups that makes its queue longest (or,
//! with `--objective waiting`, its waiting time: the CB-WCE's reward).
//! Every candidate of one generation runs on the same seeds (common random numbers), so the
//! search compares mixtures, not demand draws; generations use fresh seeds so it cannot fit
//! one draw. Then the final stage runs, on held-out seeds shared by every controller: each
//! controller's three worst candidates, the uniform mixture, the given mixtures (a CB-WCE's,
//! `--mixture`, an earlier attack's worst finds) and every evaluation group, so the worst
//! mixture found stands beside the 12 groups on equal terms (docs/attack.md). Without
//! generations (`--no-search`) the final stage runs alone.
mod given;
pub mod progress;
pub mod search;
mod write;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::compare::Entry;
use crate::env::{SecondRecord, TrafficEnv};
use crate::rollout::WindowDemand;
use crate::seeds::{derive, sumo_seed, Stream};
use crate::worker::pool::{run_episodes, EpisodeTask, TaskOutcome};
use crate::worker::protocol::{ControllerSource, PlanData, ScenarioSource};
use crate::worker::WorkerOptions;
pub use given::{parse as parse_mixture, worst_found_in, GivenMixture};
pub use search::{Mixture, Optimiser, Search};

/// Candidates of each controller re-run in the final stage.
pub const FINALISTS: usize = 3;

/// How much searching.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AttackBudget {
    pub name: String,
    /// Candidates per generation.
    pub population: usize,
    pub generations: usize,
    /// Seconds per episode (a multiple of the 600 s window).
    pub horizon_s: u32,
    /// Rollouts of each candidate in the final stage.
    pub final_rollouts: u32,
    /// One mixture per window instead of one held over the episode.
    pub per_window: bool,
}

impl AttackBudget {
    /// smoke: 2 × 4 episodes of 600 s; quick: 6 × 8 of 3600 s; paper: 16 × 16 of 3600 s.
    pub fn named(name: &str) -> Result<AttackBudget> {
        let (population, generations, horizon_s, final_rollouts) = match name {
            "smoke" => (4, 2, 600, 1),
            "quick" => (8, 6, 3600, 2),
            "paper" => (16, 16, 3600, 10),
            other => bail!("unknown --budget {other:?}: smoke, quick or paper"),
        };
        Ok(AttackBudget { name: name.into(), population, generations, horizon_s, final_rollouts, per_window: false })
    }

    /// Search episodes per controller.
    pub fn episodes(&self) -> usize {
        self.population * self.generations
    }

    /// The most episodes that can run at once (a cap on worker processes): a generation, or
    /// the final stage's rollouts of its rows of one controller (finalists, uniform, groups).
    pub fn most_at_once(&self, evaluation_groups: usize) -> usize {
        self.population.max(self.final_rollouts as usize * (evaluation_groups + FINALISTS + 1))
    }

    pub fn windows(&self) -> usize {
        (self.horizon_s / 600).max(1) as usize
    }
}

/// One episode's numbers.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct Cost {
    /// Mean over seconds of the halting vehicles on the controlled lanes (the report's queue).
    pub queue: f64,
    pub speed: f64,
    /// Vehicle-hours halted in the network or waiting to enter it (the estimator's reward,
    /// unscaled).
    pub waiting_vh: f64,
}

impl Cost {
    fn of(seconds: &[SecondRecord]) -> Cost {
        let n = seconds.len().max(1) as f64;
        Cost {
            queue: seconds.iter().map(|s| f64::from(s.queue)).sum::<f64>() / n,
            speed: seconds.iter().map(|s| f64::from(s.speed)).sum::<f64>() / n,
            waiting_vh: seconds.iter().map(|s| f64::from(s.halted) + f64::from(s.waiting_to_enter)).sum::<f64>()
                / 3600.0,
        }
    }

    fn mean(costs: &[Cost]) -> Cost {
        let n = costs.len().max(1) as f64;
        Cost {
            queue: costs.iter().map(|c| c.queue).sum::<f64>() / n,
            speed: costs.iter().map(|c| c.speed).sum::<f64>() / n,
            waiting_vh: costs.iter().map(|c| c.waiting_vh).sum::<f64>() / n,
        }
    }
}

/// What the search maximises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// The mean queue (the report's metric).
    Queue,
    /// Vehicle-hours halted or waiting to enter: the CB-WCE's reward, so the search and the
    /// estimator can be compared on what the estimator maximises.
    Waiting,
}

impl Objective {
    pub fn of(self, c: &Cost) -> f64 {
        match self {
            Objective::Queue => c.queue,
            Objective::Waiting => c.waiting_vh,
        }
    }

    /// The quantity and its unit, for tables and axes.
    pub fn label(self) -> &'static str {
        match self {
            Objective::Queue => "queue (vehicles)",
            Objective::Waiting => "waiting (vehicle-hours)",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Objective::Queue => "queue",
            Objective::Waiting => "waiting",
        }
    }
}

/// One evaluated candidate of the search.
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    pub generation: usize,
    pub candidate: usize,
    pub mixture: Mixture,
    pub cost: Cost,
}

/// A row of the final stage: one demand, its cost for each controller.
#[derive(Debug, Clone, Serialize)]
pub struct FinalRow {
    /// "worst found for X (#n)", "uniform mixture", a CB-WCE's mean mixture, a given
    /// mixture's name, or a group's name.
    pub name: String,
    /// found | uniform | estimator | given | group
    pub kind: &'static str,
    /// Training-group weights per window (groups: one-hot, or empty for an unseen group).
    pub mixture: Mixture,
    /// Per controller, in order.
    pub cost: Vec<Cost>,
    /// The set of finalists the row belongs to, for a CB-WCE's costliest episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finalist_of: Option<String>,
    /// The folder a given or estimator row was read from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// The row of a set of finalists (a CB-WCE's costliest episodes) that hurt a controller most.
#[derive(Debug, Clone, Serialize)]
pub struct SetWorst {
    /// The set's name (the phase folder it was read from).
    pub of: String,
    /// Its finalists.
    pub rows: usize,
    /// The final row of the largest cost among them, and its rank in the set (1 = the
    /// costliest during the estimator's run).
    pub row: usize,
    pub pick: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct ControllerAttack {
    pub label: String,
    pub trials: Vec<Trial>,
    /// The final row that hurt this controller most among its own finalists (none without a
    /// search).
    pub worst_found: Option<usize>,
    /// The single group that hurt it most in the final stage.
    pub worst_group: usize,
    /// For each set of a CB-WCE's finalists, the one that hurt it most: the estimator's worst
    /// find, picked on the held-out seeds as the search's is.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub estimator_worst: Vec<SetWorst>,
}

#[derive(Debug, Clone, Serialize)]
pub struct AttackReport {
    pub schema: &'static str,
    pub network: String,
    pub seed: u64,
    /// The master seed of the final stage's held-out seeds, when not `seed`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_seed: Option<u64>,
    pub optimiser: Optimiser,
    pub objective: Objective,
    pub budget: AttackBudget,
    /// The training groups, the simplex's vertices.
    pub groups: Vec<String>,
    pub controllers: Vec<ControllerAttack>,
    pub final_rows: Vec<FinalRow>,
    pub figures: Vec<crate::report::Figure>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub figures_note: Option<String>,
}

pub const SCHEMA: &str = "drmarl.attack.v1";
/// Index spaces of the attack's seeds: search generations and the final stage.
const SEARCH: u64 = 0xA77A;
const FINAL: u64 = 0xF1A1;

/// What an attack is.
pub struct AttackRequest<'a> {
    pub entries: &'a [Entry],
    pub seed: u64,
    /// The final stage's held-out seeds from this master seed instead of `seed`, so that
    /// searches run on different seeds are measured on the same held-out episodes.
    pub final_seed: Option<u64>,
    pub optimiser: Optimiser,
    pub objective: Objective,
    pub budget: AttackBudget,
    pub workers: WorkerOptions,
    pub source: &'a ScenarioSource,
    pub out: &'a Path,
    /// Mixtures to measure beside the search's: the CB-WCE's mean mixture after Phase II, say,
    /// or one written on the command line.
    pub extra: Vec<GivenMixture>,
}

impl AttackRequest<'_> {
    /// `final_seed` when it differs from `seed`: what the report and the progress file record,
    /// so that `--final-seed` equal to `--seed` reads as no `--final-seed`.
    pub fn distinct_final_seed(&self) -> Option<u64> {
        self.final_seed.filter(|s| *s != self.seed)
    }
}

fn plan(master: u64, stage: u64, index: u64, windows: &[WindowDemand]) -> PlanData {
    PlanData {
        sumo_seed: sumo_seed(derive(master, Stream::Sumo, &[stage, index])),
        plugin_seed: derive(master, Stream::PluginEpisode, &[stage, index]),
        windows: windows
            .iter()
            .enumerate()
            .map(|(w, d)| (d.clone(), derive(master, Stream::Demand, &[stage, index, w as u64])))
            .collect(),
        train: false,
    }
}

/// The demand of each window of a candidate (one mixture repeated when it does not vary).
fn demands(env: &TrafficEnv, m: &Mixture, windows: usize) -> Result<Vec<WindowDemand>> {
    (0..windows)
        .map(|w| {
            let weights = &m[w.min(m.len() - 1)];
            Ok(WindowDemand::Rates(env.demand().mix(weights, w).context("mixing demand")?))
        })
        .collect()
}

/// A demand of the final stage before it is measured.
struct StageRow {
    name: String,
    kind: &'static str,
    mixture: Mixture,
    demand: Vec<WindowDemand>,
    finalist_of: Option<String>,
    source: Option<String>,
}

impl StageRow {
    fn new(env: &TrafficEnv, name: String, kind: &'static str, mixture: Mixture, windows: usize) -> Result<StageRow> {
        let demand = demands(env, &mixture, windows)?;
        Ok(StageRow { name, kind, mixture, demand, finalist_of: None, source: None })
    }

    fn given(env: &TrafficEnv, g: &GivenMixture, windows: usize) -> Result<StageRow> {
        let row = StageRow::new(env, g.name.clone(), g.kind, g.mixture.clone(), windows)?;
        Ok(StageRow { finalist_of: g.finalist_of.clone(), source: g.source.clone(), ..row })
    }
}

/// Runs the episodes of `tasks`, failing with the first failure's message; given `what`, says
/// how far it is every tenth of them (a controller's final stage is 240 episodes at the paper's
/// budget, most of an hour on Monaco, and is kept only whole).
fn costs(
    r: &AttackRequest,
    sources: &[ControllerSource],
    tasks: &[EpisodeTask],
    what: Option<&str>,
) -> Result<Vec<Cost>> {
    let started = std::time::Instant::now();
    let (n, mut finished) = (tasks.len(), 0);
    let step = n.div_ceil(10).max(1);
    let mut done = |_: usize, _: &TaskOutcome| {
        finished += 1;
        if let Some(what) = what.filter(|_| finished % step == 0 || finished == n) {
            eprintln!("attack: {what}: {finished}/{n} episodes, {:.1} min", started.elapsed().as_secs_f64() / 60.0);
        }
    };
    let outcomes = run_episodes(&r.workers, r.workers.workers, r.source, sources, tasks, &mut done)?;
    outcomes
        .into_iter()
        .zip(tasks)
        .map(|(o, t)| match o {
            TaskOutcome::Done(res) => Ok(Cost::of(&res.seconds)),
            TaskOutcome::Failed(m) => bail!("{m}"),
            TaskOutcome::Skipped => bail!("{}: skipped after an earlier failure", t.label),
        })
        .collect()
}

pub fn run(env: &TrafficEnv, r: &AttackRequest) -> Result<AttackReport> {
    let b = &r.budget;
    // No generations is `--no-search`: the final stage alone.
    if b.generations > 0 && b.population < 2 {
        bail!("an attack's search needs at least 2 candidates per generation (got {})", b.population);
    }
    if b.horizon_s == 0 || !b.horizon_s.is_multiple_of(600) {
        bail!("--horizon {} must be a positive multiple of the 600 s demand window", b.horizon_s);
    }
    if b.final_rollouts == 0 {
        bail!("--rollouts must be at least 1");
    }
    let k = env.scenario().training_groups.len();
    let groups: Vec<String> = env.scenario().training_groups.iter().map(|g| g.name.clone()).collect();
    let windows = b.windows();
    for g in &r.extra {
        g.check(k, windows)?;
    }
    let varying = if b.per_window { windows } else { 1 };
    let sources: Vec<ControllerSource> = r.entries.iter().map(|x| x.source(r.seed)).collect();
    let (mut kept, note) =
        progress::Progress::resume(r.out, progress::Settings::of(&env.scenario().name, env.fingerprint()?, r));
    if let Some(note) = note {
        eprintln!("warning: {note}");
    }
    if kept.episodes() > 0 {
        eprintln!("attack: resuming from {} ({})", progress::path(r.out).display(), kept.describe());
    }
    let mut attacks = Vec::new();
    for (ci, entry) in r.entries.iter().enumerate() {
        // Every controller searches from the same start on the same seeds.
        let mut search = Search::new(r.optimiser, k, varying, r.seed);
        let mut trials = Vec::new();
        let mut best = f64::NEG_INFINITY;
        for g in 0..b.generations {
            let cands = search.propose(b.population);
            let tasks = cands
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    Ok(EpisodeTask {
                        controller: ci,
                        // Common random numbers: one plan's seeds for the whole generation.
                        plan: plan(r.seed, SEARCH, g as u64, &demands(env, m, windows)?),
                        horizon_s: b.horizon_s,
                        label: format!("attacking `{}`, generation {}, candidate {}", entry.label, g + 1, i + 1),
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            // A generation measured before an interruption is told to the search again as it
            // was; the search then proposes what it proposed then.
            let c = match kept.generations[ci].get(g) {
                Some(c) if c.len() == tasks.len() => c.clone(),
                Some(c) => bail!(
                    "{}: generation {} of `{}` holds {} costs for {} candidates",
                    progress::path(r.out).display(),
                    g + 1,
                    entry.label,
                    c.len(),
                    tasks.len()
                ),
                None => {
                    let c = costs(r, &sources, &tasks, None)?;
                    kept.generations[ci].push(c.clone());
                    kept.save(r.out)?;
                    c
                }
            };
            let scores: Vec<f64> = c.iter().map(|x| r.objective.of(x)).collect();
            search.tell(&scores);
            let gen_best = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            best = best.max(gen_best);
            eprintln!(
                "attack on `{}`: generation {}/{}: {} mean {:.1}, max {:.1} (best so far {best:.1})",
                entry.label,
                g + 1,
                b.generations,
                r.objective.name(),
                scores.iter().sum::<f64>() / scores.len() as f64,
                gen_best
            );
            for (i, (m, cost)) in cands.into_iter().zip(c).enumerate() {
                trials.push(Trial { generation: g + 1, candidate: i + 1, mixture: m, cost });
            }
        }
        attacks.push((entry.label.clone(), trials));
    }
    // The final stage: every controller's finalists, the uniform mixture and every group, on
    // the same held-out seeds for every controller.
    let mut rows: Vec<StageRow> = Vec::new();
    let mut finalists: Vec<Vec<usize>> = Vec::new();
    for (label, trials) in &attacks {
        let mut order: Vec<usize> = (0..trials.len()).collect();
        let score = |t: usize| r.objective.of(&trials[t].cost);
        order.sort_by(|a, b| score(*b).total_cmp(&score(*a)).then(a.cmp(b)));
        let mut mine = Vec::new();
        for (n, &t) in order.iter().take(FINALISTS).enumerate() {
            let m = trials[t].mixture.clone();
            let name = format!("worst found for {label} (#{})", n + 1);
            // Controllers searched from the same start can find the same candidate: one row.
            if let Some(i) = rows.iter().position(|r| r.mixture == m) {
                rows[i].name.push_str(&format!(", {name}"));
                mine.push(i);
                continue;
            }
            mine.push(rows.len());
            rows.push(StageRow::new(env, name, "found", m, windows)?);
        }
        finalists.push(mine);
    }
    let uniform = vec![vec![1.0 / k as f64; k]; varying];
    rows.push(StageRow::new(env, "uniform mixture".into(), "uniform", uniform, windows)?);
    for g in &r.extra {
        rows.push(StageRow::given(env, g, windows)?);
    }
    let first_group = rows.len();
    for (gi, g) in env.scenario().evaluation_groups().enumerate() {
        let one_hot = if gi < k {
            let mut v = vec![0.0; k];
            v[gi] = 1.0;
            vec![v]
        } else {
            Vec::new()
        };
        rows.push(StageRow {
            name: format!("{} {}", gi + 1, g.name),
            kind: "group",
            mixture: one_hot,
            demand: vec![WindowDemand::Group(gi); windows],
            finalist_of: None,
            source: None,
        });
    }
    let per = b.final_rollouts as usize;
    let n_rows = rows.len();
    // The whole final stage, controllers included, is that of an attack on the final seed.
    let final_seed = r.final_seed.unwrap_or(r.seed);
    let final_sources: Vec<ControllerSource> = r.entries.iter().map(|x| x.source(final_seed)).collect();
    eprintln!("attack: final stage, {} episodes on held-out seeds", r.entries.len() * n_rows * per);
    let mut c = Vec::new();
    for ci in 0..r.entries.len() {
        if let Some(k) = &kept.finals[ci] {
            if k.len() != n_rows * per {
                bail!(
                    "{}: the final stage of `{}` holds {} costs for {} episodes",
                    progress::path(r.out).display(),
                    r.entries[ci].label,
                    k.len(),
                    n_rows * per
                );
            }
            c.extend_from_slice(k);
            continue;
        }
        let mut tasks = Vec::new();
        for row in &rows {
            for rollout in 0..b.final_rollouts {
                tasks.push(EpisodeTask {
                    controller: ci,
                    plan: plan(final_seed, FINAL, u64::from(rollout), &row.demand),
                    horizon_s: b.horizon_s,
                    label: format!(
                        "final stage of the attack: `{}` on {}, rollout {}",
                        r.entries[ci].label,
                        row.name,
                        rollout + 1
                    ),
                });
            }
        }
        let what = format!("final stage of `{}` ({} of {})", r.entries[ci].label, ci + 1, r.entries.len());
        let mine = costs(r, &final_sources, &tasks, Some(&what))?;
        kept.finals[ci] = Some(mine.clone());
        kept.save(r.out)?;
        c.extend(mine);
    }
    let cost_of = |ci: usize, ri: usize| Cost::mean(&c[(ci * n_rows + ri) * per..(ci * n_rows + ri + 1) * per]);
    let final_rows: Vec<FinalRow> = rows
        .into_iter()
        .enumerate()
        .map(|(ri, row)| FinalRow {
            name: row.name,
            kind: row.kind,
            mixture: row.mixture,
            cost: (0..r.entries.len()).map(|ci| cost_of(ci, ri)).collect(),
            finalist_of: row.finalist_of,
            source: row.source,
        })
        .collect();
    // The sets of a CB-WCE's finalists, in the order they first appear.
    let mut sets: Vec<(String, Vec<usize>)> = Vec::new();
    for (ri, row) in final_rows.iter().enumerate() {
        let Some(of) = &row.finalist_of else { continue };
        match sets.iter_mut().find(|(s, _)| s == of) {
            Some((_, members)) => members.push(ri),
            None => sets.push((of.clone(), vec![ri])),
        }
    }
    let controllers = attacks
        .into_iter()
        .enumerate()
        .map(|(ci, (label, trials))| {
            let score = |row: usize| r.objective.of(&final_rows[row].cost[ci]);
            let argmax = |range: &mut dyn Iterator<Item = usize>| range.max_by(|a, b| score(*a).total_cmp(&score(*b)));
            ControllerAttack {
                label,
                trials,
                worst_found: argmax(&mut finalists[ci].iter().copied()),
                worst_group: argmax(&mut (first_group..n_rows)).unwrap_or(0),
                estimator_worst: sets
                    .iter()
                    .filter_map(|(of, members)| {
                        let row = argmax(&mut members.iter().copied())?;
                        let pick = members.iter().position(|&m| m == row)? + 1;
                        Some(SetWorst { of: of.clone(), rows: members.len(), row, pick })
                    })
                    .collect(),
            }
        })
        .collect();
    let mut report = AttackReport {
        schema: SCHEMA,
        network: env.scenario().name.clone(),
        seed: r.seed,
        final_seed: r.distinct_final_seed(),
        optimiser: r.optimiser,
        objective: r.objective,
        budget: r.budget.clone(),
        groups,
        controllers,
        final_rows,
        figures: Vec::new(),
        figures_note: None,
    };
    write::write(&mut report, r.out)?;
    Ok(report)
}
