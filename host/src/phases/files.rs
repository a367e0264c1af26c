//! The per-episode and per-window files of a phase: curve.csv and windows.csv.
//!
//! Both are rewritten whole (temporary file, rename) after every episode, so they always hold
//! complete rows. Columns are read back by name: a column a file lacks (an earlier release's
//! Phase I curve) reads as NaN.
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;

use crate::report::{EstimatorSection, LearnedWeights, Learning, LearningCurve};

/// One episode of a phase, as curve.csv has it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeRow {
    pub episode: u64,
    /// Decisions completed by the end of this episode.
    pub steps: u64,
    /// Means over the episode's seconds of the network queue and mean vehicle speed.
    pub mean_queue: f64,
    pub mean_speed: f64,
    /// Mean local reward per agent and decision (raw, before any plugin scaling).
    pub mean_reward: f64,
    /// Mean over the episode's windows of the estimator reward r_τ.
    pub estimator_reward: f64,
    /// The estimator update's objective, mean log σ and backbone gradient norm (NaN when none).
    pub objective: f64,
    pub mean_log_std: f64,
    pub grad_norm: f64,
    /// Wall seconds since the run began (summed over resumed sessions).
    pub wall_s: f64,
    /// Wall seconds of this episode inside the controller's calls, and inside the estimator
    /// (backbone forward passes, sampling, the update).
    pub controller_s: f64,
    pub estimator_s: f64,
    /// Mean over the episode's windows of the weights that ran, one per training group.
    pub weights: Vec<f64>,
}

/// One window, as windows.csv has it.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowRow {
    pub episode: u64,
    pub window: usize,
    pub reward: f64,
    pub waiting_vehicle_s: f64,
    pub weights: Vec<f64>,
    /// The weights of the mean action (softmax of the logits); the sampled ones otherwise.
    pub mean_weights: Vec<f64>,
}

const CURVE_COLUMNS: [&str; 12] = [
    "episode",
    "steps",
    "mean_queue",
    "mean_speed",
    "mean_reward",
    "estimator_reward",
    "objective",
    "mean_log_std",
    "grad_norm",
    "wall_s",
    "controller_s",
    "estimator_s",
];

fn f(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "NaN".into()
    }
}

fn parse_f(s: &str) -> Result<f64> {
    if s == "NaN" {
        return Ok(f64::NAN);
    }
    s.parse::<f64>().with_context(|| format!("not a number: {s:?}"))
}

fn write_csv(path: &Path, header: Vec<String>, rows: impl Iterator<Item = Vec<String>>) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header)?;
    for r in rows {
        w.write_record(r)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{}", e.error()))?;
    networks::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

/// A numeric CSV: its header and rows; no file, nothing.
fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    if !path.exists() {
        return Ok((Vec::new(), Vec::new()));
    }
    let mut r = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let header: Vec<String> =
        r.headers().with_context(|| format!("parsing {}", path.display()))?.iter().map(String::from).collect();
    let mut rows = Vec::new();
    for rec in r.records() {
        let rec = rec.with_context(|| format!("parsing {}", path.display()))?;
        rows.push(
            rec.iter()
                .map(parse_f)
                .collect::<Result<Vec<f64>>>()
                .with_context(|| format!("parsing {}", path.display()))?,
        );
    }
    Ok((header, rows))
}

pub fn write_curve(path: &Path, rows: &[EpisodeRow], groups: &[&str]) -> Result<()> {
    let mut header: Vec<String> = CURVE_COLUMNS.iter().map(|s| s.to_string()).collect();
    header.extend(groups.iter().map(|g| format!("w_{g}")));
    write_csv(
        path,
        header,
        rows.iter().map(|r| {
            let mut rec = vec![r.episode.to_string(), r.steps.to_string()];
            rec.extend(
                [
                    r.mean_queue,
                    r.mean_speed,
                    r.mean_reward,
                    r.estimator_reward,
                    r.objective,
                    r.mean_log_std,
                    r.grad_norm,
                    r.wall_s,
                    r.controller_s,
                    r.estimator_s,
                ]
                .map(f),
            );
            rec.extend(r.weights.iter().map(|x| f(*x)));
            rec
        }),
    )
}

pub fn read_curve(path: &Path) -> Result<Vec<EpisodeRow>> {
    let (header, rows) = read_csv(path)?;
    let at: HashMap<&str, usize> = header.iter().enumerate().map(|(i, h)| (h.as_str(), i)).collect();
    if !rows.is_empty() && !at.contains_key("episode") {
        bail!("{}: no `episode` column", path.display());
    }
    let weights: Vec<usize> = (0..header.len()).filter(|&i| header[i].starts_with("w_")).collect();
    rows.into_iter()
        .map(|v| {
            if v.len() != header.len() {
                bail!("{}: a row has {} columns, the header {}", path.display(), v.len(), header.len());
            }
            let col = |name: &str| at.get(name).map_or(f64::NAN, |&i| v[i]);
            Ok(EpisodeRow {
                episode: col("episode") as u64,
                steps: col("steps") as u64,
                mean_queue: col("mean_queue"),
                mean_speed: col("mean_speed"),
                mean_reward: col("mean_reward"),
                estimator_reward: col("estimator_reward"),
                objective: col("objective"),
                mean_log_std: col("mean_log_std"),
                grad_norm: col("grad_norm"),
                wall_s: col("wall_s"),
                controller_s: col("controller_s"),
                estimator_s: col("estimator_s"),
                weights: weights.iter().map(|&i| v[i]).collect(),
            })
        })
        .collect()
}

pub fn write_windows(path: &Path, rows: &[WindowRow], groups: &[&str]) -> Result<()> {
    let mut header: Vec<String> = ["episode", "window", "reward", "waiting_vehicle_s"].map(String::from).to_vec();
    header.extend(groups.iter().map(|g| format!("w_{g}")));
    header.extend(groups.iter().map(|g| format!("mean_w_{g}")));
    write_csv(
        path,
        header,
        rows.iter().map(|r| {
            let mut rec = vec![r.episode.to_string(), (r.window + 1).to_string(), f(r.reward), f(r.waiting_vehicle_s)];
            rec.extend(r.weights.iter().map(|x| f(*x)));
            rec.extend(r.mean_weights.iter().map(|x| f(*x)));
            rec
        }),
    )
}

pub fn read_windows(path: &Path, k: usize) -> Result<Vec<WindowRow>> {
    let (_, rows) = read_csv(path)?;
    rows.into_iter()
        .map(|v| {
            if v.len() != 4 + 2 * k {
                bail!("{}: a row has {} columns, expected {}", path.display(), v.len(), 4 + 2 * k);
            }
            Ok(WindowRow {
                episode: v[0] as u64,
                window: (v[1] as usize).saturating_sub(1),
                reward: v[2],
                waiting_vehicle_s: v[3],
                weights: v[4..4 + k].to_vec(),
                mean_weights: v[4 + k..].to_vec(),
            })
        })
        .collect()
}

/// Mean over the windows of the last `last` episodes of the sampled and of the mean-action
/// weights: what the estimator has learnt to ask for.
pub fn learned_weights(rows: &[WindowRow], last: u64) -> Option<(Vec<f64>, Vec<f64>)> {
    let max_ep = rows.iter().map(|r| r.episode).max()?;
    let sel: Vec<&WindowRow> = rows.iter().filter(|r| r.episode + last > max_ep).collect();
    let k = sel.first()?.weights.len();
    let mut w = vec![0.0; k];
    let mut m = vec![0.0; k];
    for r in &sel {
        for j in 0..k {
            w[j] += r.weights[j] / sel.len() as f64;
            m[j] += r.mean_weights[j] / sel.len() as f64;
        }
    }
    Some((w, m))
}

/// The round the estimator found costliest: its episodes, their mean score and the mean of its
/// windows' mean-action weights.
#[derive(Debug, Clone, PartialEq)]
pub struct CostliestRound {
    pub first: u64,
    pub last: u64,
    pub score: f64,
    pub mean_action: Vec<f64>,
}

/// Of the rounds of `envs` episodes (1..=envs, envs+1..=2·envs, …), the one whose episodes'
/// `scores` (episode, score) average highest (the first of equals; episodes without a finite
/// score or without windows are left out), with its mean-action weights averaged over its
/// windows: the estimator's counterpart of a search's worst candidate.
pub fn costliest_round(rows: &[WindowRow], scores: &[(u64, f64)], envs: u64) -> Option<CostliestRound> {
    let envs = envs.max(1);
    let round = |e: u64| e.saturating_sub(1) / envs;
    let mut sums: std::collections::BTreeMap<u64, (f64, usize)> = std::collections::BTreeMap::new();
    for &(e, x) in scores {
        if x.is_finite() && rows.iter().any(|r| r.episode == e) {
            let s = sums.entry(round(e)).or_default();
            *s = (s.0 + x, s.1 + 1);
        }
    }
    let (best, score) = sums.iter().map(|(&r, &(sum, n))| (r, sum / n as f64)).fold(None, |acc, (r, m)| match acc {
        Some((_, top)) if top >= m => acc,
        _ => Some((r, m)),
    })?;
    let sel: Vec<&WindowRow> = rows.iter().filter(|r| round(r.episode) == best).collect();
    let k = sel.first()?.mean_weights.len();
    let mut mean_action = vec![0.0; k];
    for r in &sel {
        for (m, x) in mean_action.iter_mut().zip(&r.mean_weights) {
            *m += x / sel.len() as f64;
        }
    }
    Some(CostliestRound { first: best * envs + 1, last: (best + 1) * envs, score, mean_action })
}

/// One of the episodes the estimator found costliest: its score and the weights each of its
/// windows ran (the sampled ones, in window order): the demand schedule it asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct CostlyEpisode {
    pub episode: u64,
    pub score: f64,
    pub schedule: Vec<Vec<f64>>,
}

/// The `n` episodes whose `scores` (episode, score) are highest, costliest first (the first of
/// equals first; episodes without a finite score or without windows are left out), each with
/// its windows' sampled weights: the estimator's finalists, picked as a search picks its own.
pub fn costliest_episodes(rows: &[WindowRow], scores: &[(u64, f64)], n: usize) -> Vec<CostlyEpisode> {
    let mut ranked: Vec<(u64, f64)> =
        scores.iter().copied().filter(|&(e, x)| x.is_finite() && rows.iter().any(|r| r.episode == e)).collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    // An episode scored twice is one finalist, at its higher score.
    let mut seen = std::collections::HashSet::new();
    ranked.retain(|r| seen.insert(r.0));
    ranked
        .into_iter()
        .take(n)
        .map(|(episode, score)| {
            let mut mine: Vec<&WindowRow> = rows.iter().filter(|r| r.episode == episode).collect();
            mine.sort_by_key(|r| r.window);
            CostlyEpisode { episode, score, schedule: mine.into_iter().map(|r| r.weights.clone()).collect() }
        })
        .collect()
}

/// What the estimator learnt in each phase folder (label, folder), for the report: the mean
/// weights over the last tenth of each phase (at least one, at most 20 episodes).
pub fn learned_section(groups: &[String], phases: &[(&str, &Path)]) -> Result<Option<EstimatorSection>> {
    let mut out = Vec::new();
    let mut backbone = String::new();
    for (name, dir) in phases {
        let spec = super::PhaseSpec::read(dir)?;
        backbone = spec.backbone.clone();
        let rows = read_windows(&dir.join("windows.csv"), groups.len())?;
        let last = (spec.episodes / 10).clamp(1, 20);
        if let Some((sampled, mean_action)) = learned_weights(&rows, last) {
            out.push(LearnedWeights {
                phase: name.to_string(),
                episodes: spec.episodes,
                last_episodes: last,
                sampled,
                mean_action,
            });
        }
    }
    Ok((!out.is_empty()).then_some(EstimatorSection { backbone, groups: groups.to_vec(), phases: out }))
}

/// The learning curves of the phases in `dirs` (title, folder, whether an estimator mixes its
/// groups), read from their curve.csv.
pub fn learning_curves(groups: &[String], phases: &[(&str, &Path, bool)]) -> Result<Learning> {
    let mut out = Vec::new();
    for (phase, dir, mixes) in phases {
        let rows = read_curve(&dir.join("curve.csv"))?;
        out.push(LearningCurve {
            phase: phase.to_string(),
            mixes: *mixes,
            episode: rows.iter().map(|r| r.episode).collect(),
            queue: rows.iter().map(|r| r.mean_queue).collect(),
            reward: rows.iter().map(|r| r.mean_reward).collect(),
            weights: rows.into_iter().map(|r| r.weights).collect(),
        });
    }
    Ok(Learning { groups: groups.to_vec(), phases: out })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(episode: u64, weights: Vec<f64>) -> EpisodeRow {
        EpisodeRow {
            episode,
            steps: 120 * episode,
            mean_queue: 3.5,
            mean_speed: 7.25,
            mean_reward: -1.0,
            estimator_reward: 1e4,
            objective: f64::NAN,
            mean_log_std: -0.5,
            grad_norm: 2.0,
            wall_s: 1.5,
            controller_s: 0.5,
            estimator_s: 0.25,
            weights,
        }
    }

    #[test]
    fn curve_and_windows_round_trip_and_learned_weights_average_the_last_episodes() {
        let dir = tempfile::tempdir().unwrap();
        let groups = ["a", "b"];
        let rows = vec![row(1, vec![0.25, 0.75])];
        write_curve(&dir.path().join("c.csv"), &rows, &groups).unwrap();
        let back = read_curve(&dir.path().join("c.csv")).unwrap();
        assert_eq!(back[0].weights, rows[0].weights);
        assert_eq!((back[0].steps, back[0].estimator_s), (120, 0.25));
        assert!(back[0].objective.is_nan());
        let w = |episode, weights: [f64; 2]| WindowRow {
            episode,
            window: 0,
            reward: 1.0,
            waiting_vehicle_s: 1.0,
            weights: weights.to_vec(),
            mean_weights: weights.to_vec(),
        };
        let wrows = vec![w(1, [1.0, 0.0]), w(2, [0.5, 0.5]), w(3, [0.0, 1.0])];
        write_windows(&dir.path().join("w.csv"), &wrows, &groups).unwrap();
        assert_eq!(read_windows(&dir.path().join("w.csv"), 2).unwrap(), wrows);
        assert!(read_windows(&dir.path().join("w.csv"), 3).is_err());
        // The last two episodes: (0.5 + 0) / 2 and (0.5 + 1) / 2.
        let (sampled, _) = learned_weights(&wrows, 2).unwrap();
        assert_eq!(sampled, [0.25, 0.75]);
    }

    #[test]
    fn the_costliest_round_averages_its_episodes_scores_and_its_windows_weights() {
        let w = |episode, mean: [f64; 2]| WindowRow {
            episode,
            window: 0,
            reward: 0.0,
            waiting_vehicle_s: 0.0,
            weights: vec![0.5, 0.5],
            mean_weights: mean.to_vec(),
        };
        let rows = vec![w(1, [0.9, 0.1]), w(2, [0.7, 0.3]), w(3, [0.2, 0.8]), w(3, [0.4, 0.6]), w(4, [0.0, 1.0])];
        // Rounds of two: (10 + 30) / 2 = 20 against (25 + 5) / 2 = 15; a NaN score is left out.
        let scores = [(1, 10.0), (2, 30.0), (3, 25.0), (4, 5.0), (5, f64::NAN)];
        let c = costliest_round(&rows, &scores, 2).unwrap();
        assert_eq!((c.first, c.last, c.score), (1, 2, 20.0));
        assert!((c.mean_action[0] - 0.8).abs() < 1e-12 && (c.mean_action[1] - 0.2).abs() < 1e-12);
        // One environment: episode 2 alone.
        let c = costliest_round(&rows, &scores, 1).unwrap();
        assert_eq!((c.first, c.last, c.score), (2, 2, 30.0));
        let c = costliest_round(&rows, &[(1, 1.0), (3, 9.0), (4, 9.0)], 1).unwrap();
        assert_eq!((c.first, c.score), (3, 9.0), "the first of equal rounds");
        // Episode 3's two windows: (0.2 + 0.4) / 2.
        assert!((c.mean_action[0] - 0.3).abs() < 1e-12);
        assert_eq!(costliest_round(&rows, &[(9, 1.0)], 2), None);
    }

    #[test]
    fn the_costliest_episodes_come_costliest_first_with_the_weights_their_windows_ran() {
        let w = |episode, window, a: f64| WindowRow {
            episode,
            window,
            reward: 0.0,
            waiting_vehicle_s: 0.0,
            weights: vec![a, 1.0 - a],
            mean_weights: vec![0.5, 0.5],
        };
        // Windows out of order in the file: the schedule is in window order.
        let rows = vec![w(1, 1, 0.2), w(1, 0, 0.1), w(2, 0, 0.3), w(2, 1, 0.4), w(3, 0, 0.5), w(3, 1, 0.6)];
        // Episode 4 has no windows and 5 no finite score: neither is a finalist.
        let scores = [(1, 20.0), (2, 30.0), (3, 20.0), (4, 99.0), (5, f64::NAN)];
        let top = costliest_episodes(&rows, &scores, 2);
        assert_eq!(top.iter().map(|c| (c.episode, c.score)).collect::<Vec<_>>(), [(2, 30.0), (1, 20.0)]);
        assert_eq!(top[0].schedule, [vec![0.3, 0.7], vec![0.4, 0.6]]);
        assert_eq!(top[1].schedule, [vec![0.1, 0.9], vec![0.2, 0.8]]);
        // Asking for more than there are gives what there is.
        assert_eq!(costliest_episodes(&rows, &scores, 10).len(), 3);
        // An episode scored twice (apart in the ranking) is one finalist, at its higher score.
        let twice = costliest_episodes(&rows, &[(1, 50.0), (2, 30.0), (1, 10.0)], 3);
        assert_eq!(twice.iter().map(|c| (c.episode, c.score)).collect::<Vec<_>>(), [(1, 50.0), (2, 30.0)]);
        assert!(costliest_episodes(&rows, &[(9, 1.0)], 3).is_empty());
    }

    #[test]
    fn an_earlier_releases_phase_i_curve_reads_by_column_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("curve.csv");
        std::fs::write(&p, "episode,steps,mean_reward,mean_queue,mean_speed,wall_s\n1,1320,-2.5,40.5,3.25,9.0\n")
            .unwrap();
        let r = &read_curve(&p).unwrap()[0];
        assert_eq!((r.episode, r.steps, r.mean_queue, r.mean_reward, r.wall_s), (1, 1320, 40.5, -2.5, 9.0));
        assert!(r.controller_s.is_nan() && r.weights.is_empty());
        std::fs::write(&p, "episode,steps\n1\n").unwrap();
        assert!(read_curve(&p).is_err());
    }
}
