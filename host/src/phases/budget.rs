//! The named budgets: how much evaluation and how many episodes of each phase.
//!
//! | budget | evaluation per group | Phase I | Phase II | Phase III / ablation |
//! |---|---|---:|---:|---:|
//! | `smoke` | 1 rollout x 600 s | 2 | 2 | 2 |
//! | `quick` | 2 x 3600 s | 60 | 40 | 60 |
//! | `paper` | 10 x 3600 s | 10^6 decisions (758 episodes on the grid) | 500 | 1000 |
use serde::Serialize;

use super::Phase;
use crate::eval::EvalBudget;

/// Phase I at the paper's budget: 10^6 decision steps.
const PAPER_DECISIONS: u64 = 1_000_000;

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Budget {
    pub name: String,
    pub eval: EvalBudget,
    /// Episodes of Phases II and III (the ablation runs Phase III's).
    pub estimator_episodes: u64,
    pub robust_episodes: u64,
    /// Phase I: a fixed number of episodes, or `None` for the paper's 10^6 decisions.
    baseline_episodes: Option<u64>,
}

impl Budget {
    pub const NAMES: [&'static str; 3] = ["smoke", "quick", "paper"];

    pub fn named(name: &str) -> Option<Budget> {
        let (rollouts, horizon_s, baseline, ii, iii) = match name {
            "smoke" => (1, 600, Some(2), 2, 2),
            "quick" => (2, 3600, Some(60), 40, 60),
            "paper" => (10, 3600, None, 500, 1000),
            _ => return None,
        };
        Some(Budget {
            name: name.to_string(),
            eval: EvalBudget { rollouts, horizon_s },
            estimator_episodes: ii,
            robust_episodes: iii,
            baseline_episodes: baseline,
        })
    }

    /// [`Budget::named`], or an error listing the names.
    pub fn parse(name: &str) -> anyhow::Result<Budget> {
        Budget::named(name).ok_or_else(|| anyhow::anyhow!("unknown budget {name:?}; use {}", Budget::NAMES.join(", ")))
    }

    /// Episodes of `phase` when an episode has `decisions_per_episode` decisions.
    pub fn episodes(&self, phase: Phase, decisions_per_episode: u64) -> u64 {
        match phase {
            Phase::Baseline => {
                self.baseline_episodes.unwrap_or_else(|| PAPER_DECISIONS.div_ceil(decisions_per_episode.max(1)))
            }
            Phase::Estimator => self.estimator_episodes,
            Phase::Robust | Phase::RandomMixture => self.robust_episodes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_budget() {
        let p = Budget::named("paper").unwrap();
        // 11 windows of 120 decisions: ceil(10^6 / 1320) = 758.
        assert_eq!(p.episodes(Phase::Baseline, 1320), 758);
        assert_eq!(p.episodes(Phase::Estimator, 1320), 500);
        assert_eq!(p.episodes(Phase::Robust, 1320), 1000);
        assert_eq!(p.episodes(Phase::RandomMixture, 1320), 1000);
        assert_eq!(p.eval, EvalBudget { rollouts: 10, horizon_s: 3600 });
        let s = Budget::named("smoke").unwrap();
        assert_eq!((s.episodes(Phase::Baseline, 1320), s.eval.horizon_s), (2, 600));
        assert_eq!(Budget::named("quick").unwrap().episodes(Phase::Estimator, 1), 40);
        assert!(Budget::parse("huge").unwrap_err().to_string().contains("smoke, quick, paper"));
    }
}
