//! Progress for people and for logs. On a terminal: one bar per stage, labelled
//! "stage k/n · <what>", with an ETA from the mean episode (or group) time so far rather than the
//! last few decisions, which swings with the traffic. Elsewhere (a log file, `nohup`): one plain
//! line per episode or group, and one every 30 s while a long one runs. The fields are explained
//! in docs/training.md ("Reading the progress").
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use host::eval::{EvalObserver, GroupResult};
use host::phases::{EpisodeRow, PhaseObserver};

/// A plain line at least this often while a long episode runs.
const HEARTBEAT: Duration = Duration::from_secs(30);

/// Which stage of a command this is.
#[derive(Debug, Clone)]
pub struct Stage {
    pub k: usize,
    pub n: usize,
    pub what: String,
}

impl Stage {
    pub fn only(what: impl Into<String>) -> Stage {
        Stage { k: 1, n: 1, what: what.into() }
    }
    pub fn label(&self) -> String {
        format!("stage {}/{} · {}", self.k, self.n, self.what)
    }
}

fn terminal() -> bool {
    std::io::stderr().is_terminal()
}

/// `1h02m`, `3m05s`, `42s`.
pub fn duration(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// Counts units of work (episodes, groups) and decisions, and estimates what is left from the
/// mean time per unit so far.
struct Clock {
    started: Instant,
    units_total: u64,
    units_done: u64,
    decisions_total: u64,
    decisions_done: u64,
    last_line: Instant,
}

impl Clock {
    fn new(units_total: u64, decisions_total: u64) -> Clock {
        let now = Instant::now();
        Clock { started: now, units_total, units_done: 0, decisions_total, decisions_done: 0, last_line: now }
    }

    /// Seconds left: from finished units once there is one, else from the decisions so far.
    fn eta(&self) -> Option<Duration> {
        let spent = self.started.elapsed().as_secs_f64();
        let left = if self.units_done > 0 {
            spent / self.units_done as f64 * self.units_total.saturating_sub(self.units_done) as f64
        } else if self.decisions_done > 0 {
            spent / self.decisions_done as f64 * self.decisions_total.saturating_sub(self.decisions_done) as f64
        } else {
            return None;
        };
        Some(Duration::from_secs_f64(left))
    }

    /// Whether a running line is due off a terminal (every [`HEARTBEAT`]); restarts the wait.
    fn heartbeat_due(&mut self) -> bool {
        let due = self.last_line.elapsed() >= HEARTBEAT;
        if due {
            self.last_line = Instant::now();
        }
        due
    }

    fn times(&self) -> String {
        let eta = self.eta().map_or("?".into(), duration);
        format!("elapsed {}, eta {eta}", duration(self.started.elapsed()))
    }
}

fn bar(total: u64, stage: &Stage) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {percent:>3}% {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(stage.label());
    bar
}

/// A phase's progress.
pub struct PhaseProgress {
    stage: Stage,
    bar: Option<ProgressBar>,
    clock: Clock,
    first_episode: u64,
    target: u64,
}

impl PhaseProgress {
    /// `decisions` left over `episodes` episodes, from episode `first + 1` to `target`.
    pub fn new(stage: Stage, decisions: u64, first: u64, target: u64) -> PhaseProgress {
        let episodes = target.saturating_sub(first);
        PhaseProgress {
            bar: terminal().then(|| bar(decisions, &stage)),
            stage,
            clock: Clock::new(episodes, decisions),
            first_episode: first,
            target,
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// The live fields of an episode: queue, speed, and for estimator phases the estimator reward and
/// the group with the largest mean weight.
fn episode_fields(row: &EpisodeRow) -> String {
    let mut msg = format!("queue {:.1}, speed {:.2}, reward {:.2}", row.mean_queue, row.mean_speed, row.mean_reward);
    if row.objective.is_finite() {
        msg.push_str(&format!(", r_cb {:.3e}", row.estimator_reward));
        if let Some((k, w)) = row.weights.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
            msg.push_str(&format!(", top w{}={:.2}", k + 1, w));
        }
    }
    msg
}

impl PhaseObserver for PhaseProgress {
    fn decision(&mut self) {
        self.clock.decisions_done += 1;
        match &self.bar {
            Some(b) => b.inc(1),
            None => {
                if self.clock.heartbeat_due() {
                    let ep = self.first_episode + self.clock.units_done + 1;
                    eprintln!(
                        "[{}] episode {ep}/{} running, decision {}/{}, {}",
                        self.stage.label(),
                        self.target,
                        self.clock.decisions_done,
                        self.clock.decisions_total,
                        self.clock.times()
                    );
                }
            }
        }
    }

    fn episode(&mut self, row: &EpisodeRow, _stats: &[(String, f64)]) {
        self.clock.units_done += 1;
        let fields = episode_fields(row);
        match &self.bar {
            Some(b) => {
                b.set_message(format!("episode {}/{}: {fields} · {}", row.episode, self.target, self.clock.times()))
            }
            None => {
                self.clock.last_line = Instant::now();
                eprintln!(
                    "[{}] episode {}/{}: {fields}, {}",
                    self.stage.label(),
                    row.episode,
                    self.target,
                    self.clock.times()
                );
            }
        }
    }
}

/// An evaluation's progress.
pub struct EvalProgress {
    stage: Stage,
    bar: Option<ProgressBar>,
    clock: Clock,
    groups: u64,
}

impl EvalProgress {
    /// An evaluation of `groups` (controller, group) results in all.
    pub fn new(stage: Stage, groups: u64) -> EvalProgress {
        EvalProgress { stage, bar: None, clock: Clock::new(groups, 0), groups }
    }
}

impl EvalObserver for EvalProgress {
    fn start(&mut self, label: &str, decisions: u64) {
        self.clock.decisions_total += decisions;
        if terminal() && self.bar.is_none() {
            let b = bar(decisions, &self.stage);
            b.set_message(label.to_string());
            self.bar = Some(b);
        } else if let Some(b) = &self.bar {
            b.inc_length(decisions);
        }
    }
    fn decision(&mut self) {
        self.clock.decisions_done += 1;
        match &self.bar {
            Some(b) => b.inc(1),
            None => {
                if self.clock.heartbeat_due() {
                    eprintln!(
                        "[{}] {}/{} groups done, {}",
                        self.stage.label(),
                        self.clock.units_done,
                        self.groups,
                        self.clock.times()
                    );
                }
            }
        }
    }
    fn group(&mut self, g: &GroupResult) {
        self.clock.units_done += 1;
        let what = format!(
            "group {} {}: queue {:.1}, speed {:.2} ({}/{} done)",
            g.index, g.name, g.queue, g.speed, self.clock.units_done, self.groups
        );
        match &self.bar {
            Some(b) => b.set_message(format!("{what} · {}", self.clock.times())),
            None => {
                self.clock.last_line = Instant::now();
                eprintln!("[{}] {what}, {}", self.stage.label(), self.clock.times());
            }
        }
    }
    fn finish(&mut self) {}
}

impl Drop for EvalProgress {
    fn drop(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}

/// Waiting on work elsewhere (a phase in a second process): its last line, on a spinner on a
/// terminal, else as a plain line every [`HEARTBEAT`].
pub struct WaitProgress {
    label: String,
    bar: Option<ProgressBar>,
    last: Option<Instant>,
}

impl WaitProgress {
    pub fn new(stage: &Stage) -> WaitProgress {
        let bar = terminal().then(|| {
            let b = ProgressBar::new_spinner();
            b.set_style(
                ProgressStyle::with_template("{prefix} {spinner} {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_spinner()),
            );
            b.set_prefix(stage.label());
            b.enable_steady_tick(Duration::from_millis(200));
            b
        });
        WaitProgress { label: stage.label(), bar, last: None }
    }

    /// What the awaited work said last.
    pub fn line(&mut self, what: &str) {
        match &self.bar {
            Some(b) => b.set_message(format!("(beside) {what}")),
            None => {
                if self.last.is_none_or(|t| t.elapsed() >= HEARTBEAT) {
                    self.last = Some(Instant::now());
                    eprintln!("[{}] waiting for it: {what}", self.label);
                }
            }
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_as_people_write_them() {
        assert_eq!(duration(Duration::from_secs(42)), "42s");
        assert_eq!(duration(Duration::from_secs(185)), "3m05s");
        assert_eq!(duration(Duration::from_secs(3720)), "1h02m");
    }

    #[test]
    fn the_eta_comes_from_the_mean_unit_so_far() {
        let mut c = Clock::new(10, 1000);
        assert!(c.eta().is_none());
        c.started = Instant::now() - Duration::from_secs(20);
        c.decisions_done = 100;
        // 20 s for 100 of 1000 decisions: 180 s left.
        assert!((c.eta().unwrap().as_secs_f64() - 180.0).abs() < 1.0);
        c.units_done = 2;
        // 20 s for 2 of 10 units: 80 s left, whatever the decisions say.
        assert!((c.eta().unwrap().as_secs_f64() - 80.0).abs() < 1.0);
    }
}
