//! `host aggregate`: results over seeds. Each input folder is a finished command (its
//! report.json, and the experiment.toml it recorded) or a sweep (its plan.json and jobs/).
//! Jobs that differ only in their seed form one *arm* per controller; per arm and group the
//! mean over seeds with a 95 % bootstrap interval, the same for the average and the worst
//! group; between arms of one scenario the paired difference on their shared seeds.
//! Output: aggregate.json, aggregate.md, arms.csv, paired.csv and figures — no paths, times or
//! host details, so the same results aggregate to the same bytes wherever they were run.
mod figures;
pub mod stats;
mod write;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::experiment::Experiment;
use crate::sweep::plan::{PlanFile, PLAN};
use crate::sweep::state::JobState;
use stats::{bootstrap, stream, Diff, Stat};

pub const JSON: &str = "aggregate.json";
pub const MARKDOWN: &str = "aggregate.md";
pub const SCHEMA: &str = "drmarl.aggregate.v1";

#[derive(Debug, Clone)]
pub struct Options {
    /// Bootstrap resamples per interval.
    pub resamples: usize,
    /// Seed of the bootstrap streams.
    pub seed: u64,
}

impl Default for Options {
    fn default() -> Self {
        Options { resamples: 10_000, seed: 0 }
    }
}

/// The fields of report.json the aggregate reads.
#[derive(Debug, Deserialize)]
struct ReportIn {
    network: String,
    /// Absent in reports of builds before the fingerprint.
    #[serde(default)]
    environment: String,
    /// Absent in reports of builds before it.
    #[serde(default)]
    environment_settings: Option<serde_json::Value>,
    seed: u64,
    budget_name: String,
    budget: serde_json::Value,
    groups: Vec<GroupInfoIn>,
    controllers: Vec<ControllerIn>,
}

#[derive(Debug, Deserialize)]
struct GroupInfoIn {
    name: String,
    unseen: bool,
}

#[derive(Debug, Deserialize)]
struct ControllerIn {
    label: String,
    groups: Vec<GroupIn>,
    average: Pair,
    worst: Pair,
}

#[derive(Debug, Deserialize)]
struct GroupIn {
    queue: f64,
    speed: f64,
}

#[derive(Debug, Deserialize)]
struct Pair {
    queue: f64,
    speed: f64,
}

/// One finished job read back.
struct JobIn {
    name: String,
    /// What makes its configuration (everything but the seed), as key → value.
    tags: BTreeMap<String, String>,
    report: ReportIn,
}

/// A job that could not be aggregated, and why.
#[derive(Debug, Clone, Serialize)]
pub struct Missing {
    pub job: String,
    pub state: String,
    pub reason: String,
}

/// Fields of a recorded experiment that do not change results.
const NOT_CONFIG: [&str; 7] = ["seed", "out", "provenance", "workers", "worker_timeout", "step_timeout", "attack"];

fn tags_of_experiment(dir: &Path) -> Result<BTreeMap<String, String>> {
    let path = dir.join(crate::experiment::RECORD);
    if !path.is_file() {
        return Ok(BTreeMap::new());
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table = toml::from_str(&text).with_context(|| format!("{}", path.display()))?;
    // Read as an experiment too, so a damaged or foreign file is an error, not odd arms.
    let _: Experiment = table.clone().try_into().with_context(|| format!("{}", path.display()))?;
    Ok(table
        .into_iter()
        .filter(|(k, _)| !NOT_CONFIG.contains(&k.as_str()))
        .map(|(k, v)| (k, v.as_str().map(String::from).unwrap_or_else(|| v.to_string())))
        .collect())
}

fn read_report(dir: &Path) -> Result<ReportIn> {
    let path = dir.join("report.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a drmarl report", path.display()))
}

/// The jobs of the input folders, in the order given (a sweep's in its plan's order).
fn collect(dirs: &[PathBuf]) -> Result<(Vec<JobIn>, Vec<Missing>)> {
    let mut jobs = Vec::new();
    let mut missing = Vec::new();
    let mut names = BTreeSet::new();
    for d in dirs {
        let plan_path = d.join(PLAN);
        if plan_path.is_file() {
            let text =
                std::fs::read_to_string(&plan_path).with_context(|| format!("reading {}", plan_path.display()))?;
            let plan: PlanFile =
                serde_json::from_str(&text).with_context(|| format!("{} is not a sweep plan", plan_path.display()))?;
            for j in plan.jobs {
                let dir = d.join("jobs").join(&j.name);
                match JobState::of(&dir) {
                    JobState::Done => {
                        let mut tags = j.values.clone();
                        tags.remove("seed");
                        let report = read_report(&dir)?;
                        if !names.insert(j.name.clone()) {
                            bail!("two inputs hold a job named {}", j.name);
                        }
                        jobs.push(JobIn { name: j.name, tags, report });
                    }
                    JobState::Failed { status, last_line } => missing.push(Missing {
                        job: j.name,
                        state: "failed".into(),
                        reason: format!("exit status {status}: {last_line}"),
                    }),
                    other => missing.push(Missing {
                        job: j.name,
                        state: other.word().into(),
                        reason: "no result yet".into(),
                    }),
                }
            }
        } else if d.join("report.json").is_file() {
            let name =
                d.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| d.display().to_string());
            if !names.insert(name.clone()) {
                bail!("two inputs are named {name}; aggregate folders with distinct names");
            }
            jobs.push(JobIn { name, tags: tags_of_experiment(d)?, report: read_report(d)? });
        } else if d.is_dir() {
            bail!("{} holds neither a report.json (a finished run) nor a sweep's plan.json", d.display());
        } else {
            bail!("{}: no such folder", d.display());
        }
    }
    Ok((jobs, missing))
}

/// An arm's per-seed numbers.
struct ArmData {
    controller: String,
    tags: BTreeMap<String, String>,
    /// seed → (job index, controller index in its report)
    seeds: BTreeMap<u64, (usize, usize)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct GroupStat {
    pub name: String,
    pub unseen: bool,
    pub queue: Stat,
    pub speed: Stat,
}

#[derive(Debug, Clone, Serialize)]
pub struct Arm {
    pub name: String,
    pub controller: String,
    /// The settings that tell this arm from the others of its scenario.
    pub differs_by: BTreeMap<String, String>,
    pub seeds: Vec<u64>,
    pub jobs: Vec<String>,
    pub average_queue: Stat,
    pub worst_queue: Stat,
    pub average_speed: Stat,
    pub worst_speed: Stat,
    pub groups: Vec<GroupStat>,
}

#[derive(Debug, Clone, Serialize)]
pub struct GroupDiff {
    pub name: String,
    pub queue: Diff,
}

/// A − B on the seeds both have.
#[derive(Debug, Clone, Serialize)]
pub struct Paired {
    pub a: String,
    pub b: String,
    pub seeds: Vec<u64>,
    pub average_queue: Diff,
    pub worst_queue: Diff,
    pub average_speed: Diff,
    pub worst_speed: Diff,
    pub groups: Vec<GroupDiff>,
}

/// One network and evaluation budget: the arms evaluated on it.
#[derive(Debug, Clone, Serialize)]
pub struct Scenario {
    pub network: String,
    pub budget_name: String,
    pub budget: serde_json::Value,
    pub groups: Vec<String>,
    pub unseen: Vec<bool>,
    pub arms: Vec<Arm>,
    pub paired: Vec<Paired>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Aggregate {
    pub schema: &'static str,
    pub confidence: f64,
    pub method: String,
    pub resamples: usize,
    pub bootstrap_seed: u64,
    pub scenarios: Vec<Scenario>,
    /// Jobs of the inputs without a result (failed, not run yet).
    pub missing: Vec<Missing>,
    pub figures: Vec<crate::report::Figure>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub figures_note: Option<String>,
}

/// Reads `dirs`, computes the aggregate and writes it into `out`; returns aggregate.md's path.
pub fn run(dirs: &[PathBuf], out: &Path, o: &Options) -> Result<PathBuf> {
    if o.resamples > 1_000_000 {
        bail!("--resamples {} is more than 1000000", o.resamples);
    }
    let (jobs, missing) = collect(dirs)?;
    if jobs.is_empty() {
        let why: Vec<String> = missing.iter().map(|m| format!("{}: {} ({})", m.job, m.state, m.reason)).collect();
        bail!(
            "no finished job to aggregate{}",
            if why.is_empty() { String::new() } else { format!(":\n  {}", why.join("\n  ")) }
        );
    }
    let mut agg = compute(&jobs, missing, o)?;
    write::write(&mut agg, out)?;
    Ok(out.join(MARKDOWN))
}

fn compute(jobs: &[JobIn], missing: Vec<Missing>, o: &Options) -> Result<Aggregate> {
    // Scenarios in order of first appearance.
    let mut scenario_keys: Vec<String> = Vec::new();
    let mut by_scenario: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, j) in jobs.iter().enumerate() {
        let r = &j.report;
        let groups: Vec<&str> = r.groups.iter().map(|g| g.name.as_str()).collect();
        let key = format!("{}|{}|{}|{}", r.network, r.budget_name, r.budget, groups.join(","));
        if !by_scenario.contains_key(&key) {
            scenario_keys.push(key.clone());
        }
        by_scenario.entry(key).or_default().push(i);
    }
    let mut scenarios = Vec::new();
    for key in &scenario_keys {
        scenarios.push(scenario(jobs, &by_scenario[key], o)?);
    }
    Ok(Aggregate {
        schema: SCHEMA,
        confidence: 0.95,
        method: "percentile bootstrap over seeds".into(),
        resamples: o.resamples,
        bootstrap_seed: o.seed,
        scenarios,
        missing,
        figures: Vec::new(),
        figures_note: None,
    })
}

/// The first field, by its dotted path, where two JSON values differ, with both values.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, path: &str) -> Option<String> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|k| {
                let inner = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                match (x.get(k), y.get(k)) {
                    (Some(u), Some(v)) => first_difference(u, v, &inner),
                    (u, v) => Some(format!("{inner}: {} against {}", show(u), show(v))),
                }
            })
        }
        _ if a == b => None,
        _ => Some(format!("{path}: {a} against {b}")),
    }
}

fn show(v: Option<&serde_json::Value>) -> String {
    v.map_or_else(|| "absent".into(), |v| v.to_string())
}

fn scenario(jobs: &[JobIn], members: &[usize], o: &Options) -> Result<Scenario> {
    let first = &jobs[members[0]].report;
    // Arms in order of first appearance: (tags, controller label).
    let mut arms: Vec<ArmData> = Vec::new();
    for &i in members {
        let j = &jobs[i];
        for (ci, c) in j.report.controllers.iter().enumerate() {
            let k = match arms.iter().position(|a| a.tags == j.tags && a.controller == c.label) {
                Some(k) => k,
                None => {
                    arms.push(ArmData { controller: c.label.clone(), tags: j.tags.clone(), seeds: BTreeMap::new() });
                    arms.len() - 1
                }
            };
            // Seeds of one arm must have run on one environment: an edited network or demand
            // between them is no second sample of the same thing.
            let env = &j.report.environment;
            let clash = arms[k].seeds.values().map(|&(o, _)| o).find(|&o| {
                let theirs = &jobs[o].report.environment;
                !env.is_empty() && !theirs.is_empty() && theirs != env
            });
            if let Some(o) = clash {
                bail!(
                    "jobs {} and {} of `{}` ran on different environments (fingerprints {} and {}): the network, \
                     its signal programs or the demand changed between them; aggregate runs of one environment",
                    jobs[o].name,
                    j.name,
                    c.label,
                    crate::env::fingerprint::short(&jobs[o].report.environment),
                    crate::env::fingerprint::short(env)
                );
            }
            // And under one observation and reward setting (`--env-config`).
            let settings = arms[k].seeds.values().find_map(|&(o, _)| {
                let (a, b) = (jobs[o].report.environment_settings.as_ref()?, j.report.environment_settings.as_ref()?);
                first_difference(a, b, "").map(|d| (o, d))
            });
            if let Some((o, d)) = settings {
                bail!(
                    "jobs {} and {} of `{}` ran under different environment settings ({d}, --env-config): \
                     aggregate runs of one setting, or tell them apart in a sweep's grid (env_config.X)",
                    jobs[o].name,
                    j.name,
                    c.label
                );
            }
            if let Some((other, _)) = arms[k].seeds.insert(j.report.seed, (i, ci)) {
                let other = &jobs[other].name;
                bail!(
                    "jobs {other} and {} both hold `{}` with the same settings and seed {}: aggregate one of them",
                    j.name,
                    c.label,
                    j.report.seed
                );
            }
        }
    }
    let names = arm_names(&arms);
    let groups: Vec<String> = first.groups.iter().map(|g| g.name.clone()).collect();
    let value = |a: &ArmData, f: &dyn Fn(&ControllerIn) -> f64| -> Vec<f64> {
        a.seeds.values().map(|&(j, c)| f(&jobs[j].report.controllers[c])).collect()
    };
    let group_value = |c: &ControllerIn, g: usize, queue: bool| {
        c.groups.get(g).map(|r| if queue { r.queue } else { r.speed }).unwrap_or(f64::NAN)
    };
    let mut out_arms = Vec::new();
    for (a, name) in arms.iter().zip(&names) {
        let s = |metric: &str, v: Vec<f64>| bootstrap(&v, o.resamples, stream(o.seed, &format!("{name}|{metric}")));
        out_arms.push(Arm {
            name: name.clone(),
            controller: a.controller.clone(),
            differs_by: differing(&arms, a),
            seeds: a.seeds.keys().copied().collect(),
            jobs: a.seeds.values().map(|&(j, _)| jobs[j].name.clone()).collect(),
            average_queue: s("average_queue", value(a, &|c| c.average.queue)),
            worst_queue: s("worst_queue", value(a, &|c| c.worst.queue)),
            average_speed: s("average_speed", value(a, &|c| c.average.speed)),
            worst_speed: s("worst_speed", value(a, &|c| c.worst.speed)),
            groups: first
                .groups
                .iter()
                .enumerate()
                .map(|(g, info)| GroupStat {
                    name: info.name.clone(),
                    unseen: info.unseen,
                    queue: s(&format!("queue|{}", info.name), value(a, &|c| group_value(c, g, true))),
                    speed: s(&format!("speed|{}", info.name), value(a, &|c| group_value(c, g, false))),
                })
                .collect(),
        });
    }
    let mut paired = Vec::new();
    for x in 0..arms.len() {
        for y in x + 1..arms.len() {
            let shared: Vec<u64> = arms[x].seeds.keys().filter(|s| arms[y].seeds.contains_key(s)).copied().collect();
            if shared.is_empty() {
                continue;
            }
            let pick = |a: &ArmData, f: &dyn Fn(&ControllerIn) -> f64| -> Vec<f64> {
                shared
                    .iter()
                    .map(|s| {
                        let (j, c) = &a.seeds[s];
                        f(&jobs[*j].report.controllers[*c])
                    })
                    .collect()
            };
            let key = format!("{} − {}", names[x], names[y]);
            let d = |metric: &str, f: &dyn Fn(&ControllerIn) -> f64| {
                Diff::of(
                    &pick(&arms[x], f),
                    &pick(&arms[y], f),
                    o.resamples,
                    stream(o.seed, &format!("{key}|{metric}")),
                )
            };
            paired.push(Paired {
                a: names[x].clone(),
                b: names[y].clone(),
                seeds: shared.clone(),
                average_queue: d("average_queue", &|c| c.average.queue),
                worst_queue: d("worst_queue", &|c| c.worst.queue),
                average_speed: d("average_speed", &|c| c.average.speed),
                worst_speed: d("worst_speed", &|c| c.worst.speed),
                groups: groups
                    .iter()
                    .enumerate()
                    .map(|(g, name)| GroupDiff {
                        name: name.clone(),
                        queue: d(&format!("queue|{name}"), &|c| group_value(c, g, true)),
                    })
                    .collect(),
            });
        }
    }
    Ok(Scenario {
        network: first.network.clone(),
        budget_name: first.budget_name.clone(),
        budget: first.budget.clone(),
        groups,
        unseen: first.groups.iter().map(|g| g.unseen).collect(),
        arms: out_arms,
        paired,
    })
}

/// The settings of `a` whose values are not shared by every arm of its scenario.
fn differing(arms: &[ArmData], a: &ArmData) -> BTreeMap<String, String> {
    let keys: BTreeSet<&String> = arms.iter().flat_map(|x| x.tags.keys()).collect();
    keys.into_iter()
        .filter(|k| {
            let first = arms[0].tags.get(*k);
            arms.iter().any(|x| x.tags.get(*k) != first)
        })
        .filter_map(|k| a.tags.get(k).map(|v| (k.clone(), v.clone())))
        .collect()
}

/// Each arm's name: its controller's label, with the settings that tell it from the others
/// (the plugin only where the label does not already tell them apart).
fn arm_names(arms: &[ArmData]) -> Vec<String> {
    let short = |v: &str| -> String {
        Path::new(v)
            .file_name()
            .filter(|_| v.contains('/'))
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_else(|| v.to_string())
    };
    let name = |a: &ArmData, with_plugin: bool| -> String {
        let d: Vec<String> = differing(arms, a)
            .into_iter()
            .filter(|(k, _)| with_plugin || !["plugin", "plugins"].contains(&k.as_str()))
            .map(|(k, v)| format!("{k}={}", short(&v)))
            .collect();
        if d.is_empty() {
            a.controller.clone()
        } else {
            format!("{} [{}]", a.controller, d.join(", "))
        }
    };
    let plain: Vec<String> = arms.iter().map(|a| name(a, false)).collect();
    let unique = plain.iter().collect::<BTreeSet<_>>().len() == plain.len();
    if unique {
        plain
    } else {
        arms.iter().map(|a| name(a, true)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::first_difference;
    use serde_json::json;

    #[test]
    fn the_first_differing_setting_is_named_by_its_path() {
        let a = json!({"observation": {"wait": true, "zone_m": 50.0}, "reward": {"wait_coef": 0.2, "queue_cap": null}});
        assert_eq!(first_difference(&a, &a.clone(), ""), None);
        let mut b = a.clone();
        b["reward"]["wait_coef"] = json!(0.5);
        assert_eq!(first_difference(&a, &b, "").as_deref(), Some("reward.wait_coef: 0.2 against 0.5"));
        b["observation"]["zone_m"] = json!(null);
        assert_eq!(first_difference(&a, &b, "").as_deref(), Some("observation.zone_m: 50.0 against null"));
        let c = json!({"observation": {"wait": true}, "reward": a["reward"].clone()});
        assert_eq!(first_difference(&a, &c, "").as_deref(), Some("observation.zone_m: 50.0 against absent"));
    }
}
