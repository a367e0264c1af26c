//! Progress bars for people: one bar per phase or evaluated controller, over its decisions.
use indicatif::{ProgressBar, ProgressStyle};

use host::eval::{EvalObserver, GroupResult};
use host::phases::{EpisodeRow, PhaseObserver};

/// A progress bar over `total` decisions, labelled `prefix`.
pub fn bar(total: u64, prefix: &str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>14} [{bar:30}] {percent:>3}% {msg} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(prefix.to_string());
    bar
}

/// A phase's bar: queue, and for estimator phases the estimator reward and the heaviest group.
pub struct PhaseProgress {
    pub bar: ProgressBar,
}

impl PhaseObserver for PhaseProgress {
    fn decision(&mut self) {
        self.bar.inc(1);
    }
    fn episode(&mut self, row: &EpisodeRow, _stats: &[(String, f64)]) {
        let mut msg = format!("episode {} queue {:.1} speed {:.2}", row.episode, row.mean_queue, row.mean_speed);
        if row.estimator_reward.is_finite() && row.objective.is_finite() {
            let top = row.weights.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1));
            msg.push_str(&format!(" r_cb {:.3e}", row.estimator_reward));
            if let Some((k, w)) = top {
                msg.push_str(&format!(" w{}={:.2}", k + 1, w));
            }
        }
        self.bar.set_message(msg);
    }
}

/// The evaluation's bar, one per controller.
#[derive(Default)]
pub struct EvalProgress {
    bar: Option<ProgressBar>,
}

impl EvalObserver for EvalProgress {
    fn start(&mut self, label: &str, decisions: u64) {
        self.bar = Some(bar(decisions, label));
    }
    fn decision(&mut self) {
        if let Some(b) = &self.bar {
            b.inc(1);
        }
    }
    fn group(&mut self, g: &GroupResult) {
        if let Some(b) = &self.bar {
            b.set_message(format!("group {} {}", g.index, g.name));
        }
    }
    fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}
