//! The evaluation protocol: every controller on every demand group, the same seeds for all.
//!
//! Group g, rollout r runs `horizon / 600` windows of group g. Its SUMO seed, its vehicles and
//! the plugin's episode seed derive from (master seed, g, r) only, so every controller sees the
//! same vehicles. Per group: queue = mean over rollouts and seconds of the network queue, speed
//! = the same of the mean vehicle speed (environment.md §7.1). Worst case = highest queue and
//! lowest speed over all groups (unseen included, as in the paper) and over training groups.
use plugin_api::ActMode;
use serde::Serialize;

use crate::env::{SecondRecord, TrafficEnv, WINDOW_S};
use crate::plugin::Controller;
use crate::rollout::{run_episode, EpisodePlan, RunError, WindowDemand};
use crate::seeds::{derive, sumo_seed, Stream};

/// Tag separating evaluation streams from training streams.
const EVAL: u64 = 0xE7A1;

/// How much evaluation to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct EvalBudget {
    pub rollouts: u32,
    pub horizon_s: u32,
}

impl EvalBudget {
    /// `smoke`: 1 rollout x 600 s (CI); `quick`: 2 x 3600 s; `paper`: 10 x 3600 s.
    pub fn named(name: &str) -> Option<EvalBudget> {
        match name {
            "smoke" => Some(EvalBudget { rollouts: 1, horizon_s: 600 }),
            "quick" => Some(EvalBudget { rollouts: 2, horizon_s: 3600 }),
            "paper" => Some(EvalBudget { rollouts: 10, horizon_s: 3600 }),
            _ => None,
        }
    }

    pub fn windows(&self) -> usize {
        ((f64::from(self.horizon_s) / WINDOW_S).ceil() as usize).max(1)
    }
}

/// The seeds of one evaluation episode.
pub fn eval_plan(master: u64, group: usize, rollout: u32, budget: EvalBudget) -> EpisodePlan {
    let (g, r) = (group as u64, u64::from(rollout));
    EpisodePlan {
        sumo_seed: sumo_seed(derive(master, Stream::Sumo, &[EVAL, g, r])),
        plugin_seed: derive(master, Stream::PluginEpisode, &[EVAL, g, r]),
        windows: (0..budget.windows())
            .map(|w| (WindowDemand::Group(group), derive(master, Stream::Demand, &[EVAL, g, r, w as u64])))
            .collect(),
        mode: ActMode::Eval,
    }
}

/// Mean, min and max over rollouts at one second.
#[derive(Debug, Clone, Copy, Serialize, serde::Deserialize, PartialEq)]
pub struct SeriesPoint {
    pub t: u32,
    pub queue_mean: f64,
    pub queue_min: f64,
    pub queue_max: f64,
    pub speed_mean: f64,
    pub speed_min: f64,
    pub speed_max: f64,
}

#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct GroupResult {
    /// 1-based, the paper's numbering.
    pub index: usize,
    pub name: String,
    pub unseen: bool,
    pub queue: f64,
    pub speed: f64,
    /// Means over rollouts.
    pub arrived: f64,
    pub mean_travel_time: f64,
    pub mean_delay: f64,
    pub teleports: f64,
    pub waiting_to_enter_at_end: f64,
    pub unroutable_vehicles: f64,
    /// Per agent, in agent order: the mean over rollouts and seconds of the halting vehicles on
    /// its incoming lanes.
    #[serde(default)]
    pub agent_queue: Vec<f64>,
    /// CO₂ emitted by the vehicles in the network over the horizon, kg (with `--co2`; always
    /// written, as null without it: results are also stored with bincode, which cannot skip).
    #[serde(default)]
    pub co2_kg: Option<f64>,
    /// Arrivals per hour of the horizon.
    #[serde(default)]
    pub throughput_veh_per_h: f64,
    /// Vehicle-hours spent in the network or waiting to enter: every second of every vehicle
    /// that was due, finished or not (total time spent).
    #[serde(default)]
    pub vehicle_hours: f64,
    /// The same per vehicle that was due by the end (departed or still waiting to enter), in s.
    #[serde(default)]
    pub time_in_system_s: f64,
    /// Per rollout, in rollout order: the mean over its seconds of the network queue and of the
    /// mean speed. Rollout r has the same seeds for every controller, so two controllers'
    /// rollouts pair up (paired.rs).
    #[serde(default)]
    pub rollout_queue: Vec<f64>,
    #[serde(default)]
    pub rollout_speed: Vec<f64>,
    /// Per rollout, the vehicle-hours in the network or waiting to enter (`vehicle_hours` is
    /// their mean): on a network whose entries back up, a controller can shorten the queue on
    /// its lanes by letting fewer vehicles in, which this counts and the queue does not.
    #[serde(default)]
    pub rollout_vehicle_hours: Vec<f64>,
    #[serde(skip)]
    pub series: Vec<SeriesPoint>,
}

#[cfg(test)]
impl GroupResult {
    /// Group `G{index}` with one rollout of this queue and speed and nothing else measured: for
    /// the tests of what reads results (reports, figures).
    pub(crate) fn measured(index: usize, queue: f64, speed: f64) -> GroupResult {
        GroupResult {
            index,
            name: format!("G{index}"),
            unseen: false,
            queue,
            speed,
            arrived: 0.0,
            mean_travel_time: 0.0,
            mean_delay: 0.0,
            teleports: 0.0,
            waiting_to_enter_at_end: 0.0,
            unroutable_vehicles: 0.0,
            agent_queue: Vec::new(),
            co2_kg: None,
            throughput_veh_per_h: 0.0,
            vehicle_hours: 0.0,
            time_in_system_s: 0.0,
            rollout_queue: vec![queue],
            rollout_speed: vec![speed],
            rollout_vehicle_hours: vec![0.0],
            series: Vec::new(),
        }
    }
}

impl GroupResult {
    /// The 95 % t-intervals of the queue and the speed over rollouts (`None` with one rollout).
    pub fn queue_interval(&self) -> Option<crate::paired::Interval> {
        crate::paired::Interval::of(&self.rollout_queue)
    }

    pub fn speed_interval(&self) -> Option<crate::paired::Interval> {
        crate::paired::Interval::of(&self.rollout_speed)
    }
}

#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Average {
    pub queue: f64,
    pub speed: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Worst {
    pub queue: f64,
    pub speed: f64,
    pub queue_group: String,
    pub speed_group: String,
}

/// Average and worst case over a set of groups.
pub fn summarise(groups: &[GroupResult]) -> (Average, Worst) {
    let n = groups.len().max(1) as f64;
    let avg = Average {
        queue: groups.iter().map(|g| g.queue).sum::<f64>() / n,
        speed: groups.iter().map(|g| g.speed).sum::<f64>() / n,
    };
    let wq = groups.iter().max_by(|a, b| a.queue.total_cmp(&b.queue));
    let ws = groups.iter().min_by(|a, b| a.speed.total_cmp(&b.speed));
    let worst = Worst {
        queue: wq.map_or(f64::NAN, |g| g.queue),
        speed: ws.map_or(f64::NAN, |g| g.speed),
        queue_group: wq.map(|g| g.name.clone()).unwrap_or_default(),
        speed_group: ws.map(|g| g.name.clone()).unwrap_or_default(),
    };
    (avg, worst)
}

/// Aggregates the rollouts of one group.
pub fn aggregate(
    index: usize,
    name: &str,
    unseen: bool,
    rollouts: &[(Vec<SecondRecord>, crate::env::EpisodeStats)],
) -> GroupResult {
    let n = rollouts.len().max(1) as f64;
    let len = rollouts.iter().map(|r| r.0.len()).min().unwrap_or(0);
    let mut series = Vec::with_capacity(len);
    for i in 0..len {
        let q: Vec<f64> = rollouts.iter().map(|r| f64::from(r.0[i].queue)).collect();
        let s: Vec<f64> = rollouts.iter().map(|r| f64::from(r.0[i].speed)).collect();
        let mm = |v: &[f64]| {
            (
                v.iter().sum::<f64>() / v.len() as f64,
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            )
        };
        let (qm, qmin, qmax) = mm(&q);
        let (sm, smin, smax) = mm(&s);
        series.push(SeriesPoint {
            t: rollouts[0].0[i].t,
            queue_mean: qm,
            queue_min: qmin,
            queue_max: qmax,
            speed_mean: sm,
            speed_min: smin,
            speed_max: smax,
        });
    }
    let total: f64 = rollouts.iter().map(|r| r.0.len() as f64).sum::<f64>().max(1.0);
    let mean_stat = |f: &dyn Fn(&crate::env::EpisodeStats) -> f64| rollouts.iter().map(|r| f(&r.1)).sum::<f64>() / n;
    let rollout_vehicle_hours: Vec<f64> = rollouts.iter().map(|r| vehicle_seconds(&r.0) / 3600.0).collect();
    GroupResult {
        index,
        name: name.to_string(),
        unseen,
        queue: rollouts.iter().flat_map(|r| r.0.iter().map(|s| f64::from(s.queue))).sum::<f64>() / total,
        speed: rollouts.iter().flat_map(|r| r.0.iter().map(|s| f64::from(s.speed))).sum::<f64>() / total,
        arrived: mean_stat(&|s| s.arrived as f64),
        mean_travel_time: mean_stat(&|s| s.mean_travel_time),
        mean_delay: mean_stat(&|s| s.mean_delay),
        teleports: mean_stat(&|s| s.teleports as f64),
        waiting_to_enter_at_end: mean_stat(&|s| s.waiting_to_enter_at_end as f64),
        unroutable_vehicles: mean_stat(&|s| s.unroutable_vehicles as f64),
        agent_queue: {
            let agents = rollouts.iter().map(|r| r.1.agent_queue.len()).max().unwrap_or(0);
            (0..agents).map(|a| mean_stat(&|s| s.agent_queue.get(a).copied().unwrap_or(0.0))).collect()
        },
        co2_kg: rollouts.iter().map(|r| r.1.co2_kg).sum::<Option<f64>>().map(|s| s / n),
        throughput_veh_per_h: mean_over(rollouts, |sec| {
            let last = sec.last().copied().unwrap_or_default();
            f64::from(last.arrived) * 3600.0 / sec.len().max(1) as f64
        }),
        vehicle_hours: rollout_vehicle_hours.iter().sum::<f64>() / n,
        time_in_system_s: mean_over(rollouts, |sec| {
            let last = sec.last().copied().unwrap_or_default();
            let due = f64::from(last.departed + last.waiting_to_enter);
            if due > 0.0 {
                vehicle_seconds(sec) / due
            } else {
                0.0
            }
        }),
        rollout_queue: rollouts.iter().map(|r| mean_of(&r.0, |s| f64::from(s.queue))).collect(),
        rollout_speed: rollouts.iter().map(|r| mean_of(&r.0, |s| f64::from(s.speed))).collect(),
        rollout_vehicle_hours,
        series,
    }
}

/// The mean over one rollout's seconds of `f`.
fn mean_of(seconds: &[SecondRecord], f: impl Fn(&SecondRecord) -> f64) -> f64 {
    seconds.iter().map(f).sum::<f64>() / seconds.len().max(1) as f64
}

/// Σ over seconds of the vehicles in the network and those waiting to enter.
fn vehicle_seconds(seconds: &[SecondRecord]) -> f64 {
    seconds.iter().map(|s| f64::from(s.vehicles) + f64::from(s.waiting_to_enter)).sum()
}

/// The mean over rollouts of `f` of each rollout's seconds.
fn mean_over(rollouts: &[(Vec<SecondRecord>, crate::env::EpisodeStats)], f: impl Fn(&[SecondRecord]) -> f64) -> f64 {
    rollouts.iter().map(|r| f(&r.0)).sum::<f64>() / rollouts.len().max(1) as f64
}

/// The evaluation's callbacks, for progress displays and logs.
pub trait EvalObserver {
    /// Entry `label` starts: `decisions` in all.
    fn start(&mut self, _label: &str, _decisions: u64) {}
    fn decision(&mut self) {}
    /// A group finished (all its rollouts).
    fn group(&mut self, _result: &GroupResult) {}
    fn finish(&mut self) {}
}

/// Evaluates `controller` on evaluation group `g` (0-based) of `env`: its rollouts, aggregated.
pub fn evaluate_group(
    env: &mut TrafficEnv,
    controller: &mut Controller,
    master: u64,
    budget: EvalBudget,
    g: usize,
    observer: &mut dyn EvalObserver,
) -> Result<GroupResult, RunError> {
    let n_train = env.scenario().training_groups.len();
    let name = env.scenario().evaluation_groups().nth(g).map(|x| x.name.clone()).unwrap_or_default();
    let mut rollouts = Vec::new();
    for r in 0..budget.rollouts {
        let out = run_episode(env, controller, &eval_plan(master, g, r, budget), || observer.decision())?;
        let mut seconds = out.seconds;
        seconds.truncate(budget.horizon_s as usize);
        rollouts.push((seconds, out.stats));
    }
    // The caller tells the observer the group finished (once: an evaluation that stores its
    // results does so after storing them).
    Ok(aggregate(g + 1, &name, g >= n_train, &rollouts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::EpisodeStats;

    fn second(t: u32, vehicles: u32, waiting: u32, departed: u32, arrived: u32) -> SecondRecord {
        SecondRecord { t, vehicles, waiting_to_enter: waiting, departed, arrived, ..Default::default() }
    }

    #[test]
    fn trip_metrics_count_unfinished_and_waiting_vehicles() {
        // By hand. Rollout 1, 3 s: vehicles 1, 2, 1; one waits to enter in second 1; 2 departed,
        // 1 arrived by the end. Vehicle-seconds 2 + 2 + 1 = 5, due vehicles 2: 2.5 s each;
        // throughput 1 per 3 s = 1200 veh/h. Rollout 2: nobody due, 0 everywhere.
        let r1 = vec![second(1, 1, 1, 1, 0), second(2, 2, 0, 2, 0), second(3, 1, 0, 2, 1)];
        let r2 = vec![second(1, 0, 0, 0, 0), second(2, 0, 0, 0, 0), second(3, 0, 0, 0, 0)];
        let g = aggregate(1, "g", false, &[(r1, EpisodeStats::default()), (r2, EpisodeStats::default())]);
        assert_eq!(g.throughput_veh_per_h, 600.0, "mean of 1200 and 0");
        assert_eq!(g.vehicle_hours, 2.5 / 3600.0, "mean of 5/3600 and 0");
        assert_eq!(g.rollout_vehicle_hours, vec![5.0 / 3600.0, 0.0], "each rollout's, in order, for pairing");
        assert_eq!(g.time_in_system_s, 1.25, "mean of 2.5 and 0");
    }
}
