//! Finished (controller, group) results of an evaluation, kept in `<out>/results/` as each group
//! completes, so a rerun of the same command only runs what is missing: after an interruption,
//! or after one controller failed. A stored result is used only when everything it depends on
//! is the same (the controller's library, version, config and checkpoint, the seed, the budget,
//! the network and the group); bincode keeps every number exact, so a resumed evaluation writes
//! the same report bytes as one that never stopped.
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use super::{Entry, Evaluation};
use crate::eval::{GroupResult, SeriesPoint};

/// Part of every identity: a result stored by a build whose `GroupResult` had other fields
/// (before the per-rollout values, or before their vehicle-hours) has another identity, so it is
/// measured again, not misread. Bincode checks no field names, so the identity is decoded first
/// and compared.
const RESULT_FORMAT: &str = "result format 3\n";

#[derive(Serialize, Deserialize)]
struct Stored {
    identity: String,
    result: GroupResult,
    series: Vec<SeriesPoint>,
}

pub struct Store {
    dir: PathBuf,
}

impl Store {
    pub fn new(out: &Path) -> Store {
        Store { dir: out.join("results") }
    }

    fn path(&self, entry: usize, group: usize) -> PathBuf {
        self.dir.join(format!("{entry:02}")).join(format!("{:02}.bin", group + 1))
    }

    /// What a result of `entry` on group `group` depends on.
    pub fn identity(entry: &Entry, e: &Evaluation, network: &str, group: &str) -> String {
        let checkpoint = entry
            .checkpoint
            .as_ref()
            .map(|d| format!("{}\n{}", d.display(), std::fs::read_to_string(d.join("state.json")).unwrap_or_default()))
            .unwrap_or_default();
        format!(
            "label {}\nlibrary {}\nversion {}\nconfig {}\ncheckpoint {checkpoint}\nseed {}\nbudget {} x {}\nnetwork {network}\ngroup {group}\n{}",
            entry.label,
            entry.lib.path.display(),
            entry.lib.manifest.version,
            entry.config,
            e.seed,
            e.budget.rollouts,
            e.budget.horizon_s,
            // Only when on, so results stored before --co2 existed still match.
            if e.source.as_ref().is_some_and(|s| s.co2) { "co2\n" } else { "" },
        ) + RESULT_FORMAT
    }

    /// The stored result, if there is one for exactly this identity.
    pub fn load(&self, entry: usize, group: usize, identity: &str) -> Option<GroupResult> {
        let bytes = std::fs::read(self.path(entry, group)).ok()?;
        let s: Stored = bincode::deserialize(&bytes).ok()?;
        (s.identity == identity).then_some(GroupResult { series: s.series, ..s.result })
    }

    pub fn save(&self, entry: usize, group: usize, identity: &str, r: &GroupResult) -> Result<()> {
        let p = self.path(entry, group);
        if let Some(d) = p.parent() {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        let s = Stored { identity: identity.to_string(), result: r.clone(), series: r.series.clone() };
        let bytes = bincode::serialize(&s).context("encoding a group result")?;
        networks::write_atomic(&p, &bytes).with_context(|| format!("writing {}", p.display()))
    }
}
