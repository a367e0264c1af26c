//! The report of an evaluation: report.json (machine), report.md (people), groups.csv and
//! timeseries.csv. Every file is written through a temporary file and a rename.
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

use crate::eval::{summarise, Average, EvalBudget, GroupResult, Worst};
use crate::paired::Interval;

pub const SCHEMA: &str = "drmarl.report.v1";

/// A written figure, paths relative to the report folder.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Figure {
    pub title: String,
    pub svg: String,
    pub png: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct PluginInfo {
    pub name: String,
    pub version: String,
    pub abi_version: String,
    pub path: String,
    pub config: String,
}

#[cfg(test)]
impl PluginInfo {
    /// A plugin of no consequence, for the tests of what reads reports.
    pub(crate) fn blank() -> PluginInfo {
        PluginInfo {
            name: "x".into(),
            version: "0".into(),
            abi_version: "0".into(),
            path: "p".into(),
            config: String::new(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ControllerReport {
    pub label: String,
    pub plugin: PluginInfo,
    pub groups: Vec<GroupResult>,
    /// Over all evaluation groups (unseen included, as in the paper).
    pub average: Average,
    pub worst: Worst,
    /// Over the training groups only.
    pub average_training: Average,
    pub worst_training: Worst,
    /// Wall-clock seconds of this controller's episodes: in report.md and events.jsonl, not in
    /// report.json, whose bytes depend only on the seeds and the controllers.
    #[serde(skip)]
    pub wall_s: f64,
    /// Groups whose results an earlier, interrupted run of the same evaluation left (their
    /// episodes' time is not in `wall_s`).
    #[serde(skip)]
    pub kept_groups: usize,
}

impl ControllerReport {
    pub fn new(label: String, plugin: PluginInfo, groups: Vec<GroupResult>, wall_s: f64) -> Self {
        let (average, worst) = summarise(&groups);
        let training: Vec<GroupResult> = groups.iter().filter(|g| !g.unseen).cloned().collect();
        let (average_training, worst_training) = summarise(&training);
        ControllerReport {
            label,
            plugin,
            groups,
            average,
            worst,
            average_training,
            worst_training,
            wall_s,
            kept_groups: 0,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct GroupInfo {
    pub index: usize,
    pub name: String,
    pub unseen: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub schema: &'static str,
    pub network: String,
    pub seed: u64,
    pub budget_name: String,
    pub budget: EvalBudget,
    pub host_version: &'static str,
    /// [`crate::env::TrafficEnv::fingerprint`]: which network, signal programs and demand the
    /// controllers ran on, so `host aggregate` pools seeds of one environment only.
    pub environment: String,
    /// The observation and reward settings the controllers ran under (the network's, with any
    /// `--env-config` applied), so `host aggregate` pools seeds of one setting only; the
    /// fingerprint above covers the files, not these.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub environment_settings: Option<networks::EnvConfig>,
    pub groups: Vec<GroupInfo>,
    /// Demand pairs SUMO could not route, skipped at insertion (origin, destination).
    pub unroutable_pairs: Vec<(String, String)>,
    /// The agents (traffic lights), in the order of each group's `agent_queue`.
    #[serde(default)]
    pub agents: Vec<String>,
    /// Generated demand groups the network cannot carry, left out (name, reason).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub dropped_groups: Vec<(String, String)>,
    pub controllers: Vec<ControllerReport>,
    /// Pairings beyond "each controller against the first" for report.md's paired section, as
    /// (base label, other label): `host run` adds DR against the random-mixture ablation.
    /// report.json holds the per-rollout values any pairing needs, so this is not in it.
    #[serde(skip)]
    pub extra_pairings: Vec<(String, String)>,
    /// Controllers whose evaluation failed (not in the tables).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub failed: Vec<FailedController>,
    /// What the CB-WCE learnt (runs with Phases II and III).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimator: Option<EstimatorSection>,
    /// Learning curves of the phases a DR run trained (figures only; curve.csv has the numbers).
    #[serde(skip)]
    pub learning: Option<Learning>,
    /// Figures written beside the report, or why there are none.
    pub figures: Vec<Figure>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub figures_note: Option<String>,
}

/// The learning curves of a DR run's phases, from their curve.csv.
#[derive(Debug, Clone, Default)]
pub struct Learning {
    /// Training groups, in weight order.
    pub groups: Vec<String>,
    pub phases: Vec<LearningCurve>,
}

/// One phase's curve: per episode, the mean queue and reward, and the mean weight per group.
#[derive(Debug, Clone, Default)]
pub struct LearningCurve {
    /// "Phase I (baseline)", …
    pub phase: String,
    /// Whether the weights come from an estimator (Phase I's are the fixed schedule's shares).
    pub mixes: bool,
    pub episode: Vec<u64>,
    pub queue: Vec<f64>,
    pub reward: Vec<f64>,
    /// Per episode, one weight per group.
    pub weights: Vec<Vec<f64>>,
}

/// Whether a budget only checks that the pipeline runs.
pub fn is_smoke(budget_name: &str) -> bool {
    budget_name == "smoke"
}

/// A controller whose evaluation did not finish, and why.
#[derive(Debug, Clone, Serialize)]
pub struct FailedController {
    pub label: String,
    pub plugin: PluginInfo,
    pub error: String,
}

/// The estimator's learned weights per group at the end of a phase.
#[derive(Debug, Clone, Serialize)]
pub struct LearnedWeights {
    pub phase: String,
    /// Episodes the phase ran and how many of the last ones the means cover.
    pub episodes: u64,
    pub last_episodes: u64,
    /// Mean of the sampled weights, and of the noise-free (mean action) weights, per training group.
    pub sampled: Vec<f64>,
    pub mean_action: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct EstimatorSection {
    pub backbone: String,
    /// Training groups, in weight order.
    pub groups: Vec<String>,
    pub phases: Vec<LearnedWeights>,
}

fn pct(new: f64, base: f64) -> String {
    if base.abs() < 1e-12 {
        "–".into()
    } else {
        format!("{:+.1} %", 100.0 * (new - base) / base)
    }
}

impl Report {
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        if is_smoke(&self.budget_name) {
            let _ = writeln!(
                s,
                "**Smoke budget: these numbers only show that the pipeline runs; they are not results** (use `--budget quick` or `paper`).\n"
            );
        }
        let _ = writeln!(s, "# Evaluation on {}\n", self.network);
        let _ = writeln!(
            s,
            "Master seed {}, budget `{}`: {} rollout(s) x {} s per group; identical seeds for every controller.\n",
            self.seed, self.budget_name, self.budget.rollouts, self.budget.horizon_s
        );
        if !self.dropped_groups.is_empty() {
            let _ = writeln!(s, "Demand groups left out, because this network cannot carry them:\n");
            for (name, why) in &self.dropped_groups {
                let _ = writeln!(s, "- {name}: {why}");
            }
            s.push('\n');
        }
        for f in &self.failed {
            let _ = writeln!(s, "**`{}` failed and is not in the tables:** {}\n", f.label, f.error);
        }
        let _ = writeln!(s, "Queue = halting vehicles on all controlled incoming lanes (mean over seconds and rollouts); speed = mean speed of vehicles in the network (m/s). * = unseen group.\n");
        let mut header = String::from("| group |");
        let mut rule = String::from("|---|");
        for c in &self.controllers {
            let _ = write!(header, " {} queue | {} speed |", c.label, c.label);
            rule.push_str("---:|---:|");
        }
        let base = self.controllers.first();
        if self.controllers.len() > 1 {
            for c in &self.controllers[1..] {
                let _ = write!(header, " {} Δqueue | {} Δspeed |", c.label, c.label);
                rule.push_str("---:|---:|");
            }
        }
        let _ = writeln!(s, "{header}\n{rule}");
        for (i, g) in self.groups.iter().enumerate() {
            let mark = if g.unseen { "*" } else { "" };
            let _ = write!(s, "| {} {}{} |", g.index, g.name, mark);
            for c in &self.controllers {
                let _ = write!(s, " {:.2} | {:.2} |", c.groups[i].queue, c.groups[i].speed);
            }
            if let (Some(b), true) = (base, self.controllers.len() > 1) {
                for c in &self.controllers[1..] {
                    let _ = write!(
                        s,
                        " {} | {} |",
                        pct(c.groups[i].queue, b.groups[i].queue),
                        pct(c.groups[i].speed, b.groups[i].speed)
                    );
                }
            }
            s.push('\n');
        }
        let _ = write!(s, "| **average** |");
        for c in &self.controllers {
            let _ = write!(s, " **{:.2}** | **{:.2}** |", c.average.queue, c.average.speed);
        }
        if let (Some(b), true) = (base, self.controllers.len() > 1) {
            for c in &self.controllers[1..] {
                let _ = write!(
                    s,
                    " {} | {} |",
                    pct(c.average.queue, b.average.queue),
                    pct(c.average.speed, b.average.speed)
                );
            }
        }
        s.push('\n');
        let _ = write!(s, "| **worst** |");
        for c in &self.controllers {
            let _ = write!(
                s,
                " **{:.2}** ({}) | **{:.2}** ({}) |",
                c.worst.queue, c.worst.queue_group, c.worst.speed, c.worst.speed_group
            );
        }
        if let (Some(b), true) = (base, self.controllers.len() > 1) {
            for c in &self.controllers[1..] {
                let _ = write!(s, " {} | {} |", pct(c.worst.queue, b.worst.queue), pct(c.worst.speed, b.worst.speed));
            }
        }
        s.push_str("\n\n");
        self.paired_section(&mut s);
        let _ = writeln!(s, "Over the training groups only:\n");
        let _ = writeln!(s, "| controller | average queue | average speed | worst queue (group) | worst speed (group) |\n|---|---:|---:|---|---|");
        for c in &self.controllers {
            let _ = writeln!(
                s,
                "| {} | {:.2} | {:.2} | {:.2} ({}) | {:.2} ({}) |",
                c.label,
                c.average_training.queue,
                c.average_training.speed,
                c.worst_training.queue,
                c.worst_training.queue_group,
                c.worst_training.speed,
                c.worst_training.speed_group
            );
        }
        let _ = writeln!(s, "\nPer group, mean over rollouts: arrived vehicles and throughput (veh/h), mean travel time and delay (s) of arrived vehicles, time in the system per due vehicle (s; finished or not, waiting to enter included), CO₂ emitted (kg, with `--co2`), teleports, vehicles still waiting to enter at the end.\n");
        let _ = writeln!(s, "| controller | group | arrived | throughput | travel time | delay | time in system | CO₂ | teleports | waiting to enter |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
        for c in &self.controllers {
            for g in &c.groups {
                let _ = writeln!(
                    s,
                    "| {} | {} {} | {:.0} | {:.0} | {:.1} | {:.1} | {:.1} | {} | {:.1} | {:.0} |",
                    c.label,
                    g.index,
                    g.name,
                    g.arrived,
                    g.throughput_veh_per_h,
                    g.mean_travel_time,
                    g.mean_delay,
                    g.time_in_system_s,
                    g.co2_kg.map_or("–".to_string(), |c| format!("{c:.1}")),
                    g.teleports,
                    g.waiting_to_enter_at_end
                );
            }
        }
        if !self.agents.is_empty() {
            let _ = writeln!(s, "\nThe longest queues at single intersections (mean halting vehicles on its incoming lanes; every intersection and group in intersections.csv):\n");
            for c in &self.controllers {
                let worst: Vec<String> =
                    self.worst_intersections(c, 3).iter().map(|(a, g, q)| format!("{a} in {g} ({q:.1})")).collect();
                let _ = writeln!(s, "- {}: {}", c.label, worst.join(", "));
            }
        }
        if self.controllers.len() > 1 {
            let first = &self.controllers[0];
            for (b, c) in self.controllers[1..].iter().map(|c| (first, c)).chain(self.extra_pairs()) {
                let _ = writeln!(
                    s,
                    "\n**{}** against **{}**: average queue {:.2} → {:.2} ({}), worst-case queue {:.2} ({}) → {:.2} ({}) ({}); average speed {:.2} → {:.2} ({}), worst-case speed {:.2} ({}) → {:.2} ({}) ({}).",
                    c.label, b.label, b.average.queue, c.average.queue, pct(c.average.queue, b.average.queue),
                    b.worst.queue, b.worst.queue_group, c.worst.queue, c.worst.queue_group, pct(c.worst.queue, b.worst.queue),
                    b.average.speed, c.average.speed, pct(c.average.speed, b.average.speed),
                    b.worst.speed, b.worst.speed_group, c.worst.speed, c.worst.speed_group, pct(c.worst.speed, b.worst.speed),
                );
            }
        }
        if let Some(e) = &self.estimator {
            let _ = writeln!(s, "\n## What the estimator learnt ({})\n", e.backbone);
            let _ = writeln!(s, "Mean mixture weight per training group over the last episodes of each phase: sampled (with the policy's noise) / mean action (softmax of the logits). Uniform is {:.3}.\n", 1.0 / e.groups.len().max(1) as f64);
            let mut header = String::from("| group |");
            let mut rule = String::from("|---|");
            for p in &e.phases {
                let _ = write!(header, " {} (last {} of {} episodes) |", p.phase, p.last_episodes, p.episodes);
                rule.push_str("---:|");
            }
            let _ = writeln!(s, "{header}\n{rule}");
            for (k, g) in e.groups.iter().enumerate() {
                let _ = write!(s, "| {} {} |", k + 1, g);
                for p in &e.phases {
                    let _ = write!(
                        s,
                        " {:.3} / {:.3} |",
                        p.sampled.get(k).copied().unwrap_or(f64::NAN),
                        p.mean_action.get(k).copied().unwrap_or(f64::NAN)
                    );
                }
                s.push('\n');
            }
        }
        if !self.figures.is_empty() {
            let _ = writeln!(s, "\n## Figures\n");
            for f in &self.figures {
                let _ = writeln!(s, "![{}]({})\n\n({}; [PNG]({}))\n", f.title, f.svg, f.title, f.png);
            }
        }
        if let Some(note) = &self.figures_note {
            let _ = writeln!(s, "\nNo figures: {note}");
        }
        if !self.unroutable_pairs.is_empty() {
            let _ = writeln!(
                s,
                "\n{} demand pair(s) have no route in this network and were skipped:",
                self.unroutable_pairs.len()
            );
            for (o, d) in self.unroutable_pairs.iter().take(20) {
                let _ = writeln!(s, "- {o} → {d}");
            }
        }
        let _ = writeln!(s, "\nPlugins:\n");
        for c in &self.controllers {
            let kept = match c.kept_groups {
                0 => String::new(),
                k if k == c.groups.len() => " (every group's result kept from an earlier run)".to_string(),
                k => format!(" (and {k} of {} groups kept from an earlier run)", c.groups.len()),
            };
            let _ = writeln!(
                s,
                "- **{}**: `{}` {} (plugin-api {}), {}, evaluated in {:.1} s{kept}",
                c.label, c.plugin.name, c.plugin.version, c.plugin.abi_version, c.plugin.path, c.wall_s
            );
        }
        s
    }

    /// Each controller against the first, then each extra pairing, group by group, paired over
    /// rollouts (the same seeds for every controller): the change in queue with its 95 %
    /// t-interval, and which groups got worse beyond the rollouts' noise or by more than 10 %.
    /// Nothing with one rollout.
    fn paired_section(&self, s: &mut String) {
        if self.budget.rollouts < 2 {
            return;
        }
        if let Some((base, others)) = self.controllers.split_first() {
            let others: Vec<&ControllerReport> = others.iter().collect();
            self.paired_table(s, base, &others);
        }
        for (base, other) in self.extra_pairs() {
            self.paired_table(s, base, &[other]);
        }
    }

    /// The extra pairings as (base, other) controllers. A controller whose evaluation failed is
    /// not in the tables, and neither is its pairing.
    fn extra_pairs(&self) -> impl Iterator<Item = (&ControllerReport, &ControllerReport)> + '_ {
        let find = |label: &str| self.controllers.iter().find(|c| c.label == label);
        self.extra_pairings.iter().filter_map(move |(b, o)| Some((find(b)?, find(o)?)))
    }

    /// One paired table: each of `others` against `base`, and the groups each made worse. Beside
    /// the queue, the vehicle-hours (in the network or waiting to enter) where every result has
    /// them per rollout: where entries back up, a controller can shorten its lanes' queue by
    /// letting fewer vehicles in, and only the vehicle-hours see that.
    fn paired_table(&self, s: &mut String, base: &ControllerReport, others: &[&ControllerReport]) {
        if others.is_empty() {
            return;
        }
        let with_hours = std::iter::once(base)
            .chain(others.iter().copied())
            .all(|c| c.groups.iter().all(|g| g.rollout_vehicle_hours.len() == g.rollout_queue.len()));
        let _ = writeln!(
            s,
            "Against **{}**, paired over the {} rollouts of each group (identical seeds): change in queue{}, mean [95 % t-interval]; **bold** where the interval excludes 0.\n",
            base.label,
            self.budget.rollouts,
            if with_hours { " and in vehicle-hours (Δveh·h: in the network or waiting to enter)" } else { "" }
        );
        // Per controller and group, other − base over the paired rollouts.
        let paired = |c: &ControllerReport, of: fn(&GroupResult) -> &[f64]| -> Vec<Option<Interval>> {
            base.groups.iter().zip(&c.groups).map(|(b, g)| Interval::paired(of(b), of(g))).collect()
        };
        let diffs: Vec<Vec<Option<Interval>>> = others.iter().map(|c| paired(c, |g| &g.rollout_queue)).collect();
        let hours: Vec<Vec<Option<Interval>>> = if with_hours {
            others.iter().map(|c| paired(c, |g| &g.rollout_vehicle_hours)).collect()
        } else {
            Vec::new()
        };
        let mut header = String::from("| group |");
        for c in others {
            let _ = write!(header, " {} Δqueue |", c.label);
            if with_hours {
                let _ = write!(header, " {} Δveh·h |", c.label);
            }
        }
        let columns = others.len() * if with_hours { 2 } else { 1 };
        let _ = writeln!(s, "{header}\n|---|{}", "---:|".repeat(columns));
        let cell = |d: Option<Interval>, digits: usize| match d {
            Some(d) if d.excludes_zero() => {
                format!("**{:+.digits$}** [{:+.digits$}, {:+.digits$}]", d.mean, d.low(), d.high())
            }
            Some(d) => format!("{:+.digits$} [{:+.digits$}, {:+.digits$}]", d.mean, d.low(), d.high()),
            None => "–".into(),
        };
        for (i, g) in self.groups.iter().enumerate() {
            let _ = write!(s, "| {} {}{} |", g.index, g.name, if g.unseen { "*" } else { "" });
            for (k, d) in diffs.iter().enumerate() {
                let _ = write!(s, " {} |", cell(d.get(i).copied().flatten(), 2));
                if let Some(h) = hours.get(k) {
                    let _ = write!(s, " {} |", cell(h.get(i).copied().flatten(), 1));
                }
            }
            s.push('\n');
        }
        s.push('\n');
        let list = |v: Vec<String>| if v.is_empty() { "none".to_string() } else { v.join(", ") };
        let worse_beyond_noise = |c: &ControllerReport, d: &[Option<Interval>]| -> Vec<String> {
            c.groups
                .iter()
                .zip(d)
                .filter(|(_, d)| d.is_some_and(|d| d.low() > 0.0))
                .map(|(g, _)| g.name.clone())
                .collect()
        };
        for (k, (c, d)) in others.iter().zip(&diffs).enumerate() {
            let much_worse = base
                .groups
                .iter()
                .zip(&c.groups)
                .filter(|(b, g)| g.queue > 1.1 * b.queue)
                .map(|(b, g)| format!("{} ({})", g.name, pct(g.queue, b.queue)))
                .collect();
            let _ = writeln!(
                s,
                "- {}: groups with a longer queue than {} beyond the noise: {}; by more than 10 %: {}.",
                c.label,
                base.label,
                list(worse_beyond_noise(c, d)),
                list(much_worse)
            );
            if let Some(h) = hours.get(k) {
                let _ = writeln!(
                    s,
                    "- {}: groups with more vehicle-hours than {} beyond the noise: {}.",
                    c.label,
                    base.label,
                    list(worse_beyond_noise(c, h))
                );
            }
        }
        s.push('\n');
    }

    fn groups_csv(&self) -> Result<Vec<u8>, csv::Error> {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record([
            "controller",
            "group_index",
            "group_name",
            "unseen",
            "queue",
            "speed",
            "arrived",
            "mean_travel_time",
            "mean_delay",
            "teleports",
            "waiting_to_enter_at_end",
            "unroutable_vehicles",
            "throughput_veh_per_h",
            "vehicle_hours",
            "time_in_system_s",
            "co2_kg",
            "queue_ci95",
            "speed_ci95",
        ])?;
        for c in &self.controllers {
            for g in &c.groups {
                w.write_record([
                    c.label.clone(),
                    g.index.to_string(),
                    g.name.clone(),
                    g.unseen.to_string(),
                    format!("{:.6}", g.queue),
                    format!("{:.6}", g.speed),
                    format!("{:.3}", g.arrived),
                    format!("{:.3}", g.mean_travel_time),
                    format!("{:.3}", g.mean_delay),
                    format!("{:.3}", g.teleports),
                    format!("{:.3}", g.waiting_to_enter_at_end),
                    format!("{:.3}", g.unroutable_vehicles),
                    format!("{:.3}", g.throughput_veh_per_h),
                    format!("{:.4}", g.vehicle_hours),
                    format!("{:.3}", g.time_in_system_s),
                    g.co2_kg.map(|c| format!("{c:.4}")).unwrap_or_default(),
                    g.queue_interval().map(|i| format!("{:.6}", i.half_width)).unwrap_or_default(),
                    g.speed_interval().map(|i| format!("{:.6}", i.half_width)).unwrap_or_default(),
                ])?;
            }
        }
        w.into_inner().map_err(|e| csv::Error::from(e.into_error()))
    }

    fn timeseries_csv(&self) -> Result<Vec<u8>, csv::Error> {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record([
            "controller",
            "group_index",
            "t",
            "queue_mean",
            "queue_min",
            "queue_max",
            "speed_mean",
            "speed_min",
            "speed_max",
        ])?;
        for c in &self.controllers {
            for g in &c.groups {
                for p in &g.series {
                    w.write_record([
                        c.label.clone(),
                        g.index.to_string(),
                        p.t.to_string(),
                        format!("{:.3}", p.queue_mean),
                        format!("{:.0}", p.queue_min),
                        format!("{:.0}", p.queue_max),
                        format!("{:.4}", p.speed_mean),
                        format!("{:.4}", p.speed_min),
                        format!("{:.4}", p.speed_max),
                    ])?;
                }
            }
        }
        w.into_inner().map_err(|e| csv::Error::from(e.into_error()))
    }

    /// Per controller, group and intersection: the mean queue on the intersection's incoming lanes.
    fn intersections_csv(&self) -> Result<Vec<u8>, csv::Error> {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record(["controller", "group_index", "group_name", "agent", "queue"])?;
        for c in &self.controllers {
            for g in &c.groups {
                for (agent, q) in self.agents.iter().zip(&g.agent_queue) {
                    w.write_record([
                        c.label.clone(),
                        g.index.to_string(),
                        g.name.clone(),
                        agent.clone(),
                        format!("{q:.6}"),
                    ])?;
                }
            }
        }
        w.into_inner().map_err(|e| csv::Error::from(e.into_error()))
    }

    /// The `n` (intersection, group) pairs of `c` with the longest mean queue.
    pub fn worst_intersections(&self, c: &ControllerReport, n: usize) -> Vec<(String, String, f64)> {
        let mut all: Vec<(String, String, f64)> = c
            .groups
            .iter()
            .flat_map(|g| self.agents.iter().zip(&g.agent_queue).map(|(a, q)| (a.clone(), g.name.clone(), *q)))
            .collect();
        all.sort_by(|a, b| b.2.total_cmp(&a.2).then_with(|| a.0.cmp(&b.0)).then_with(|| a.1.cmp(&b.1)));
        all.truncate(n);
        all
    }

    /// Writes report.json, report.md, groups.csv, timeseries.csv and intersections.csv into `dir` (the figures
    /// listed in `figures` are drawn beforehand: [`crate::plots::write_report`]).
    pub fn write(&self, dir: &Path) -> anyhow::Result<()> {
        use anyhow::Context;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let put = |name: &str, bytes: &[u8]| {
            let p = dir.join(name);
            networks::write_atomic(&p, bytes).with_context(|| format!("writing {}", p.display()))
        };
        put("report.json", serde_json::to_string_pretty(self)?.as_bytes())?;
        put("report.md", self.markdown().as_bytes())?;
        put("groups.csv", &self.groups_csv()?)?;
        put("timeseries.csv", &self.timeseries_csv()?)?;
        put("intersections.csv", &self.intersections_csv()?)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(index: usize, rollout_queue: Vec<f64>) -> GroupResult {
        let queue = rollout_queue.iter().sum::<f64>() / rollout_queue.len() as f64;
        GroupResult {
            rollout_speed: vec![5.0; rollout_queue.len()],
            rollout_queue,
            ..GroupResult::measured(index, queue, 5.0)
        }
    }

    fn report(base: Vec<GroupResult>, other: Vec<GroupResult>) -> Report {
        let info = PluginInfo::blank();
        let rollouts = base[0].rollout_queue.len() as u32;
        Report {
            schema: SCHEMA,
            network: "net".into(),
            seed: 1,
            budget_name: "quick".into(),
            budget: EvalBudget { rollouts, horizon_s: 600 },
            host_version: "0",
            environment: String::new(),
            environment_settings: None,
            groups: base.iter().map(|g| GroupInfo { index: g.index, name: g.name.clone(), unseen: false }).collect(),
            unroutable_pairs: Vec::new(),
            dropped_groups: Vec::new(),
            agents: Vec::new(),
            controllers: vec![
                ControllerReport::new("base".into(), info.clone(), base, 1.0),
                ControllerReport::new("dr".into(), info, other, 1.0),
            ],
            extra_pairings: Vec::new(),
            failed: Vec::new(),
            estimator: None,
            learning: None,
            figures: Vec::new(),
            figures_note: None,
        }
    }

    /// Two groups of three rollouts, base and dr, for the paired tables.
    fn three_rollouts() -> Report {
        report(
            vec![group(1, vec![9.0, 10.0, 11.0]), group(2, vec![40.0, 60.0, 50.0])],
            vec![group(1, vec![11.0, 12.0, 13.0]), group(2, vec![46.0, 54.0, 53.0])],
        )
    }

    #[test]
    fn paired_rollouts_tell_a_real_regression_from_noise() {
        // G1: dr is 2 longer on each of 3 rollouts, so the differences have no spread: a
        // regression beyond the noise (+2.00 [+2.00, +2.00]), and +20 % of a queue of 10.
        // G2: differences +6, −6, +3: mean +1, sd √39 = 6.245, half width 4.303 · 6.245 / √3 =
        // 15.51, so [−14.51, +16.51] holds 0; +1 on 50 is +2 %.
        let r = three_rollouts();
        let md = r.markdown();
        assert!(md.contains("paired over the 3 rollouts"), "{md}");
        assert!(md.contains("| 1 G1 | **+2.00** [+2.00, +2.00] |"), "{md}");
        assert!(md.contains("| 2 G2 | +1.00 [-14.51, +16.51] |"), "{md}");
        assert!(
            md.contains(
                "- dr: groups with a longer queue than base beyond the noise: G1; by more than 10 %: G1 (+20.0 %)."
            ),
            "{md}"
        );
        // groups.csv: each group's own interval over its rollouts (G1 base: sd 1, 4.303 / √3).
        let csv = String::from_utf8(r.groups_csv().unwrap()).unwrap();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let col = header.iter().position(|h| *h == "queue_ci95").unwrap();
        let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(row[col], format!("{:.6}", 4.303 / 3f64.sqrt()), "{csv}");
    }

    #[test]
    fn an_extra_pairing_compares_dr_with_the_ablation_and_skips_a_missing_label() {
        // dr − ablation on G1: rollouts (11 − 12, 12 − 12, 13 − 12) = −1, 0, +1: mean 0, sd 1,
        // half width 4.303 / √3 = 2.48. On G2: 46 − 40, 54 − 50, 53 − 50 = +6, +4, +3: mean
        // +4.33, sd 1.528, half width 4.303 · 1.528 / √3 = 3.80, so [+0.54, +8.13] excludes 0;
        // +4.33 on an ablation queue of 46.67 is +9.3 %, under 10 %.
        let mut r = three_rollouts();
        let ablation = vec![group(1, vec![12.0, 12.0, 12.0]), group(2, vec![40.0, 50.0, 50.0])];
        r.controllers.push(ControllerReport::new("ablation".into(), PluginInfo::blank(), ablation, 1.0));
        r.extra_pairings = vec![("ablation".into(), "dr".into()), ("gone".into(), "dr".into())];
        let md = r.markdown();
        let table = md.split("Against **ablation**").nth(1).expect("a table against the ablation");
        assert!(table.starts_with(", paired over the 3 rollouts"), "{md}");
        assert!(table.contains("| group | dr Δqueue |"), "{md}");
        assert!(table.contains("| 1 G1 | +0.00 [-2.48, +2.48] |"), "{md}");
        assert!(table.contains("| 2 G2 | **+4.33** [+0.54, +8.13] |"), "{md}");
        assert!(
            table.contains(
                "- dr: groups with a longer queue than ablation beyond the noise: G2; by more than 10 %: none."
            ),
            "{md}"
        );
        // The closing lines compare the averages too: dr (12 + 51) / 2 = 31.50 against the
        // ablation's (12 + 46.67) / 2 = 29.33, +7.4 %.
        assert!(md.contains("**dr** against **ablation**: average queue 29.33 → 31.50 (+7.4 %)"), "{md}");
        // The pairing with a controller that is not in the report is left out, not an error.
        assert!(!md.contains("Against **gone**") && !md.contains("against **gone**"), "{md}");
        assert_eq!(md.matches("Against **").count(), 2, "{md}");
    }

    #[test]
    fn vehicle_hours_pair_up_beside_the_queue_and_can_disagree_with_it() {
        // G1, as on Monaco's backed-up entries: dr's queue is 2 longer on every rollout, but it
        // lets more vehicles in, so its vehicle-hours are 10 lower on every rollout: −10.0
        // [−10.0, −10.0], and G1 is not among the groups with more vehicle-hours.
        // G2: vehicle-hours +10, +5, +8: mean 7.67, sd 2.517, half width 4.303 · 2.517 / √3 =
        // 6.25, so [+1.4, +13.9] excludes 0, while G2's queue change is within the noise.
        let mut r = three_rollouts();
        let hours = [[[300.0, 310.0, 320.0], [100.0, 120.0, 110.0]], [[290.0, 300.0, 310.0], [110.0, 125.0, 118.0]]];
        for (c, h) in r.controllers.iter_mut().zip(hours) {
            for (g, h) in c.groups.iter_mut().zip(h) {
                g.rollout_vehicle_hours = h.to_vec();
            }
        }
        let md = r.markdown();
        assert!(md.contains("change in queue and in vehicle-hours"), "{md}");
        assert!(md.contains("| group | dr Δqueue | dr Δveh·h |\n|---|---:|---:|"), "{md}");
        assert!(md.contains("| 1 G1 | **+2.00** [+2.00, +2.00] | **-10.0** [-10.0, -10.0] |"), "{md}");
        assert!(md.contains("| 2 G2 | +1.00 [-14.51, +16.51] | **+7.7** [+1.4, +13.9] |"), "{md}");
        assert!(
            md.contains("- dr: groups with a longer queue than base beyond the noise: G1; by more than 10 %: G1 (+20.0 %).\n- dr: groups with more vehicle-hours than base beyond the noise: G2.\n"),
            "{md}"
        );
        // A result without them (one stored before they were kept): the queue alone, as before.
        r.controllers[1].groups[0].rollout_vehicle_hours.clear();
        let md = r.markdown();
        assert!(md.contains("| group | dr Δqueue |\n"), "{md}");
        assert!(!md.contains("vehicle-hours than"), "{md}");
    }

    #[test]
    fn one_rollout_gives_no_paired_section_and_no_interval() {
        let r = report(vec![group(1, vec![9.0])], vec![group(1, vec![12.0])]);
        assert!(!r.markdown().contains("paired over"), "{}", r.markdown());
        let csv = String::from_utf8(r.groups_csv().unwrap()).unwrap();
        assert!(csv.lines().nth(1).unwrap().ends_with(",,"), "empty interval columns: {csv}");
    }
}
