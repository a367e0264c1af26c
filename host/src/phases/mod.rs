//! The phase engine: Phase I, II, III and the random-mixture ablation through one spec, one
//! episode loop, one resume check and one set of output files.
//!
//! - Phase I (`baseline`): the controller learns on the fixed demand schedule (every training
//!   group once, in order, one 600 s window each; `--windows` replaces the schedule).
//! - Phase II (`estimator`): the Phase I controller is frozen (it acts in evaluation mode and
//!   never updates) and the CB-WCE learns which mixtures hurt it most.
//! - Phase III (`robust`): the controller starts from Phase I, the estimator from Phase II; both
//!   keep learning.
//! - `random-mixture`: Phase III with every window's mixture drawn uniformly from the simplex
//!   instead of by the estimator, with the same seeds, so the estimator's own effect can be told
//!   apart from extra training.
//!
//! The phases differ only in their [`schedule::Schedule`] (who chooses each window's demand),
//! whether the controller learns, and whether an estimator takes part. Episode e's SUMO seed,
//! vehicle streams, plugin seed and estimator sampling derive from (master seed, phase, e) only,
//! so a resumed run continues exactly.
//!
//! Output folder of every phase:
//! ```text
//! phase.json                 what was run ([`spec::PhaseSpec`]); checked on resume
//! curve.csv                  per episode: queue, speed, rewards, estimator update, timings, mean weights
//! windows.csv                per window: the weights, the mean action's weights, the estimator reward
//! events.jsonl               per episode: the curve row, the plugin's update statistics, memory
//! checkpoints/ep000010/      controller.bin (when the controller learns), backbone.bin + estimator.json, state.json
//! ```
pub mod budget;
pub mod engine;
pub mod files;
pub mod prepare;
pub mod schedule;
pub mod spec;

use plugin_api::ActMode;
use serde::{Deserialize, Serialize};

use crate::rollout::{EpisodePlan, WindowDemand};
use crate::seeds::{derive, sumo_seed, Stream};

pub use budget::Budget;
pub use engine::{run_phase, PhaseObserver};
pub use files::EpisodeRow;
pub use prepare::{prepare, PhaseRequest, PreparedPhase};
pub use spec::PhaseSpec;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    /// Phase I: the fixed schedule of demand groups.
    Baseline,
    /// Phase II: the CB-WCE against the frozen controller.
    Estimator,
    /// Phase III: both learn.
    Robust,
    /// The ablation of Phase III: uniformly random mixtures.
    RandomMixture,
}

impl Phase {
    pub const ALL: [Phase; 4] = [Phase::Baseline, Phase::Estimator, Phase::Robust, Phase::RandomMixture];

    pub fn parse(s: &str) -> Option<Phase> {
        Phase::ALL.into_iter().find(|p| p.name() == s)
    }

    /// The name on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Baseline => "baseline",
            Phase::Estimator => "estimator",
            Phase::Robust => "robust",
            Phase::RandomMixture => "random-mixture",
        }
    }

    /// The paper's name, for people.
    pub fn title(self) -> &'static str {
        match self {
            Phase::Baseline => "Phase I",
            Phase::Estimator => "Phase II",
            Phase::Robust => "Phase III",
            Phase::RandomMixture => "ablation",
        }
    }

    /// The phase's subfolder in a `host run` folder.
    pub fn run_folder(self) -> &'static str {
        match self {
            Phase::Baseline => "phase1",
            Phase::Estimator => "phase2",
            Phase::Robust => "phase3",
            Phase::RandomMixture => "ablation-random-mixture",
        }
    }

    /// Its title with what it does, as reports and `host status` name it.
    pub fn label(self) -> &'static str {
        match self {
            Phase::Baseline => "Phase I (baseline)",
            Phase::Estimator => "Phase II (estimator)",
            Phase::Robust => "Phase III (robust)",
            Phase::RandomMixture => "ablation (random mixture)",
        }
    }

    /// Seed tag. The ablation shares Phase III's, so both see the same vehicle streams.
    pub fn tag(self) -> u64 {
        match self {
            Phase::Baseline => 0x7A11,
            Phase::Estimator => 0x7A12,
            Phase::Robust | Phase::RandomMixture => 0x7A13,
        }
    }

    pub fn controller_learns(self) -> bool {
        self != Phase::Estimator
    }

    /// Whether the CB-WCE chooses the windows (and learns).
    pub fn uses_estimator(self) -> bool {
        matches!(self, Phase::Estimator | Phase::Robust)
    }

    /// Whether the host-side estimator settings change the phase: every phase but Phase I (the
    /// ablation runs no estimator, but paired rounds, `advantage = "paired"`, set its seeds).
    pub fn reads_estimator_config(self) -> bool {
        self != Phase::Baseline
    }

    /// Whether the phase starts from a trained controller.
    pub fn starts_from_controller(self) -> bool {
        self != Phase::Baseline
    }
}

/// The seeds of episode `episode` of `phase`; window w runs `groups[w]` unless the schedule
/// chooses otherwise (0-based group indices).
pub fn plan(master: u64, phase: Phase, episode: u64, groups: &[usize]) -> EpisodePlan {
    let tag = phase.tag();
    EpisodePlan {
        sumo_seed: sumo_seed(derive(master, Stream::Sumo, &[tag, episode])),
        plugin_seed: derive(master, Stream::PluginEpisode, &[tag, episode]),
        windows: groups
            .iter()
            .enumerate()
            .map(|(w, &k)| (WindowDemand::Group(k), derive(master, Stream::Demand, &[tag, episode, w as u64])))
            .collect(),
        mode: if phase.controller_learns() { ActMode::Train } else { ActMode::Eval },
    }
}

/// The plans of a round of `n` episodes from `first`: each episode its own, or with `paired`
/// (common random numbers for the estimator) every environment the round's first episode's.
pub fn round_plans(master: u64, phase: Phase, first: u64, n: u64, paired: bool, groups: &[usize]) -> Vec<EpisodePlan> {
    (first..first + n).map(|e| plan(master, phase, if paired { first } else { e }, groups)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paired_rounds_share_the_first_episodes_plan() {
        let all: Vec<usize> = (0..11).collect();
        let paired = round_plans(7, Phase::Estimator, 4, 3, true, &all);
        let own = round_plans(7, Phase::Estimator, 4, 3, false, &all);
        assert_eq!(paired.len(), 3);
        let key = |p: &EpisodePlan| (p.sumo_seed, p.plugin_seed, p.windows.clone());
        for (i, p) in paired.iter().enumerate() {
            assert_eq!(key(p), key(&plan(7, Phase::Estimator, 4, &all)));
            assert_eq!(key(&own[i]), key(&plan(7, Phase::Estimator, 4 + i as u64, &all)));
        }
        assert_ne!(key(&own[0]), key(&own[1]));
    }

    #[test]
    fn plans_share_vehicle_seeds_between_phase_iii_and_the_ablation() {
        let all: Vec<usize> = (0..11).collect();
        let a = plan(7, Phase::Robust, 3, &all);
        let b = plan(7, Phase::RandomMixture, 3, &all);
        let c = plan(7, Phase::Estimator, 3, &all);
        let d = plan(7, Phase::Baseline, 3, &all);
        assert_eq!(a.windows, b.windows);
        assert_eq!(a.sumo_seed, b.sumo_seed);
        assert_ne!(a.windows, c.windows);
        assert_ne!(a.windows, d.windows);
        assert_eq!(c.mode, ActMode::Eval);
        assert_eq!(a.mode, ActMode::Train);
        assert_eq!(d.mode, ActMode::Train);
        assert_ne!(plan(7, Phase::Robust, 4, &all).windows, a.windows);
    }

    #[test]
    fn names_round_trip() {
        for p in Phase::ALL {
            assert_eq!(Phase::parse(p.name()), Some(p));
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{}\"", p.name()));
        }
        assert_eq!(Phase::parse("phase1"), None);
    }
}
