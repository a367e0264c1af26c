//! The commands of the `host` binary: each resolves its arguments into a request (plugins
//! opened once, budget parsed, defaults applied) and calls the library; main prints the error.
pub mod evaluate;
pub mod networks;
pub mod plugins;
pub mod progress;
pub mod run;
pub mod train;

use anyhow::{bail, Result};

use crate::EvalBudgetArgs;
use host::phases::Budget;

/// The named budget with `--rollouts` and `--horizon` applied.
pub fn budget(o: &EvalBudgetArgs) -> Result<Budget> {
    let mut b = Budget::parse(&o.budget)?;
    if let Some(r) = o.rollouts {
        if r == 0 {
            bail!("--rollouts must be at least 1");
        }
        b.eval.rollouts = r;
    }
    if let Some(h) = o.horizon {
        if h == 0 || h % 600 != 0 {
            bail!("--horizon {h} must be a positive multiple of the 600 s demand window");
        }
        b.eval.horizon_s = h;
    }
    Ok(b)
}
