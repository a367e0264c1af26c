//! `host status DIR`: where a run folder stands, read from its files alone.
//!
//! A `host run` at the paper's budget takes hours and resumes after an interruption; this says,
//! without touching the run, which phases are done, how far the current one is (episodes since
//! its last checkpoint are lost on a stop), how fast it has lately gone, whether a command is
//! writing it now (its folders' locks) and, when none is, the command that resumes it.
use anyhow::{bail, Result};
use std::path::Path;

use crate::attack;
use crate::checkpoint;
use crate::folder_lock::{holder, process_of};
use crate::phases::files::read_curve;
use crate::phases::{Phase, PhaseSpec};

/// Episodes the rate is taken over: recent ones, since a phase's first episodes (gridlocked,
/// untrained) cost several times its later ones.
const RATE_WINDOW: usize = 20;

/// How far one phase folder is.
#[derive(Debug, PartialEq)]
pub struct PhaseProgress {
    /// Episodes of the newest complete checkpoint: what a resume starts from.
    pub checkpointed: u64,
    /// Episodes in curve.csv (those after the checkpoint are redone on a resume).
    pub ran: u64,
    pub target: u64,
    /// Wall seconds per episode over the last episodes, when there are two or more.
    pub secs_per_episode: Option<f64>,
    pub last_queue: Option<f64>,
}

impl PhaseProgress {
    /// `dir` is the phase's folder, `spec` its phase.json.
    pub fn read(dir: &Path, spec: &PhaseSpec) -> Result<PhaseProgress> {
        let checkpointed = match checkpoint::latest(dir) {
            Some(ck) => checkpoint::read_state(&ck)?.episode,
            None => 0,
        };
        let rows = read_curve(&dir.join("curve.csv"))?;
        let tail = &rows[rows.len().saturating_sub(RATE_WINDOW + 1)..];
        let secs_per_episode = match (tail.first(), tail.last()) {
            (Some(a), Some(b)) if b.episode > a.episode && b.wall_s > a.wall_s => {
                Some((b.wall_s - a.wall_s) / (b.episode - a.episode) as f64)
            }
            _ => None,
        };
        Ok(PhaseProgress {
            checkpointed,
            ran: rows.last().map(|r| r.episode).unwrap_or(0),
            target: spec.episodes,
            secs_per_episode,
            last_queue: rows.last().map(|r| r.mean_queue),
        })
    }

    pub fn done(&self) -> bool {
        self.checkpointed >= self.target
    }

    fn line(&self) -> String {
        if self.done() {
            return format!("done ({} episodes)", self.target);
        }
        let mut s = format!("{}/{} episodes (checkpoint at {})", self.ran, self.target, self.checkpointed);
        if let Some(r) = self.secs_per_episode {
            let left = self.target.saturating_sub(self.ran) as f64 * r;
            s.push_str(&format!(", lately {r:.0} s an episode, about {} left", duration(left)));
        }
        if let Some(q) = self.last_queue {
            s.push_str(&format!("; last episode's queue {q:.1}"));
        }
        s
    }
}

/// `2 h 05 min`, `14 min`, `40 s`.
fn duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min", s / 60),
        _ => format!("{} h {:02} min", s / 3600, s % 3600 / 60),
    }
}

/// The report of `host status DIR`.
pub fn status(dir: &Path) -> Result<String> {
    if !dir.is_dir() {
        bail!("{}: no such folder", dir.display());
    }
    if PhaseSpec::exists(dir) {
        return phase_folder(dir);
    }
    if dir.join("plan.json").is_file() {
        bail!(
            "{} is a sweep's folder: `host sweep status SWEEP.toml --out {}` follows its jobs",
            dir.display(),
            dir.display()
        );
    }
    let record = dir.join("experiment.toml");
    let experiment = record.is_file().then(|| crate::experiment::Experiment::read(&record)).transpose()?;
    if experiment.is_none() && (dir.join("attack.md").is_file() || attack::progress::path(dir).is_file()) {
        // `host attack` records no experiment: its progress file, then its report, say where
        // it stands.
        let done = dir.join("attack.md").is_file();
        let state = match holder(dir) {
            Some(h) => format!("running: {h}"),
            None if done => "finished".into(),
            None => "stopped; the same `host attack` command resumes it from what it kept".into(),
        };
        let text = if done { format!("done ({})", dir.join("attack.md").display()) } else { attack_line(dir)? };
        return Ok(render(dir, "host attack", &state, &[("attack".into(), text)]));
    }
    if experiment.is_none() && !dir.join("phase1").is_dir() && !dir.join("report.json").is_file() {
        bail!(
            "{}: not a drmarl run folder (no phase.json of `host train`, no experiment.toml or phase1/ of `host run`)",
            dir.display()
        );
    }
    let mut lines = Vec::new();
    let mut writers: Vec<String> = holder(dir).into_iter().collect();
    let mut resume_at = None;
    // A learning controller's run writes phase1/ before its first episode; an evaluation has none.
    let learning = dir.join("phase1").is_dir();
    if learning {
        let ablation = experiment.as_ref().map(|e| e.ablation.is_some()).unwrap_or(false);
        // Phase::ALL is the order `host run` runs them in.
        for phase in Phase::ALL {
            let (label, d) = (phase.label(), dir.join(phase.run_folder()));
            if phase == Phase::RandomMixture && !ablation && !d.is_dir() {
                continue;
            }
            let text = if PhaseSpec::exists(&d) {
                let p = PhaseProgress::read(&d, &PhaseSpec::read(&d)?)?;
                if !p.done() && resume_at.is_none() {
                    resume_at = Some(format!("{label} at episode {}", p.checkpointed));
                }
                // A phase written by another process (the ablation beside) joins the
                // "running:" line, whose command names the folder it writes.
                if let Some(h) = holder(&d) {
                    if !writers.iter().any(|w| process_of(w) == process_of(&h)) {
                        writers.push(h);
                    }
                }
                p.line()
            } else {
                resume_at.get_or_insert_with(|| label.to_string());
                "not started".to_string()
            };
            lines.push((label.to_string(), text));
        }
    }
    let report = dir.join("report.json");
    let results = count_files(&dir.join("results"));
    if !report.is_file() {
        resume_at.get_or_insert_with(|| "the evaluation".to_string());
    }
    lines.push((
        "evaluation".into(),
        match (report.is_file(), results) {
            (true, _) => format!("done ({})", dir.join("report.md").display()),
            (false, 0) => "not started".into(),
            (false, n) => format!("{n} (controller, group) results kept; the rest run on a rerun"),
        },
    ));
    // `host run` ends a learning pipeline with the attack unless told not to, or at smoke.
    let smoke = experiment.as_ref().and_then(|e| e.budget.as_deref()) == Some("smoke");
    let attack = learning && experiment.as_ref().and_then(|e| e.attack).unwrap_or(!smoke);
    if attack || dir.join("attack").is_dir() {
        let a = dir.join("attack");
        if !a.join("attack.md").is_file() {
            resume_at.get_or_insert_with(|| "the attack".to_string());
        }
        lines.push((
            "attack".into(),
            if a.join("attack.md").is_file() {
                format!("done ({})", a.join("attack.md").display())
            } else if a.is_dir() {
                attack_line(&a)?
            } else {
                "not started".into()
            },
        ));
    }
    let what = describe(experiment.as_ref());
    let finished = report.is_file() && lines.iter().all(|(_, t)| t.starts_with("done"));
    let state = if !writers.is_empty() {
        format!("running: {}", writers.join("; "))
    } else if finished {
        "finished".into()
    } else {
        let how = match &experiment {
            Some(e) => format!("`host {} --experiment {}`", e.command(), record.display()),
            None => "rerunning its command".into(),
        };
        match resume_at {
            Some(at) => format!("stopped; {how} resumes it from {at}"),
            None => format!("stopped; {how} resumes it"),
        }
    };
    Ok(render(dir, &what, &state, &lines))
}

/// An unfinished attack's line: how far its search and final stage are.
fn attack_line(dir: &Path) -> Result<String> {
    Ok(match attack::progress::read(dir)? {
        Some(p) => p.describe(),
        None => "begun (no generation finished yet)".into(),
    })
}

/// `host run of ppo on grid5x5 (seed 1, budget paper)`, from the folder's experiment record.
fn describe(experiment: Option<&crate::experiment::Experiment>) -> String {
    match experiment {
        Some(e) => format!(
            "host {} of {} on {} (seed {}, budget {})",
            e.command(),
            e.plugin.as_deref().or(e.plugins.first().map(|s| s.as_str())).unwrap_or("?"),
            e.network.as_deref().unwrap_or(crate::phases::prepare::DEFAULT_NETWORK),
            e.seed.unwrap_or(crate::phases::prepare::DEFAULT_SEED),
            e.budget.as_deref().unwrap_or("quick")
        ),
        None => "a run".into(),
    }
}

fn phase_folder(dir: &Path) -> Result<String> {
    let spec = PhaseSpec::read(dir)?;
    let p = PhaseProgress::read(dir, &spec)?;
    let state = match holder(dir) {
        Some(h) => format!("running: {h}"),
        None if p.done() => "finished".into(),
        None => format!("stopped; `host train --resume {}` resumes it from episode {}", dir.display(), p.checkpointed),
    };
    let what =
        format!("host train of {} on {} (phase {}, seed {})", spec.plugin, spec.network, spec.phase.name(), spec.seed);
    Ok(render(dir, &what, &state, &[("episodes".into(), p.line())]))
}

fn render(dir: &Path, what: &str, state: &str, lines: &[(String, String)]) -> String {
    let width = lines.iter().map(|(l, _)| l.chars().count()).max().unwrap_or(0);
    let mut out = format!("{}: {what}\n  {state}\n", dir.display());
    for (label, text) in lines {
        out.push_str(&format!("  {label:width$}  {text}\n"));
    }
    out
}

/// Files in `dir` and its subfolders (results/ keeps one folder per controller).
fn count_files(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries.flatten().map(|e| e.path()).map(|p| if p.is_dir() { count_files(&p) } else { 1 }).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_as_a_person_would_say_them() {
        assert_eq!(duration(40.4), "40 s");
        assert_eq!(duration(14.0 * 60.0 + 59.0), "14 min");
        assert_eq!(duration(2.0 * 3600.0 + 5.0 * 60.0 + 10.0), "2 h 05 min");
        assert_eq!(duration(-3.0), "0 s");
    }

    #[test]
    fn a_phase_line_counts_from_the_checkpoint_and_projects_from_the_recent_rate() {
        let p = PhaseProgress {
            checkpointed: 100,
            ran: 108,
            target: 760,
            secs_per_episode: Some(30.0),
            last_queue: Some(111.29),
        };
        // (760 - 108) × 30 s = 19 560 s = 5 h 26 min.
        assert_eq!(
            p.line(),
            "108/760 episodes (checkpoint at 100), lately 30 s an episode, about 5 h 26 min left; last episode's queue 111.3"
        );
        let done = PhaseProgress { checkpointed: 760, ran: 760, ..p };
        assert_eq!(done.line(), "done (760 episodes)");
    }

    #[test]
    fn an_interrupted_evaluation_is_resumed_by_its_own_command() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("experiment.toml"), "command = \"eval\"\nplugin = \"max-pressure\"\nseed = 7\n").unwrap();
        std::fs::create_dir_all(d.join("results/00")).unwrap();
        for g in ["01.bin", "02.bin"] {
            std::fs::write(d.join("results/00").join(g), b"x").unwrap();
        }
        let text = status(d).unwrap();
        let record = d.join("experiment.toml");
        assert!(text.contains("host eval of max-pressure on grid5x5 (seed 7, budget quick)"), "{text}");
        let resume = format!("stopped; `host eval --experiment {}` resumes it from the evaluation", record.display());
        assert!(text.contains(&resume), "{text}");
        assert!(text.contains("evaluation  2 (controller, group) results kept"), "{text}");
        assert!(!text.contains("attack") && !text.contains("Phase I"), "an evaluation has no phases: {text}");
        std::fs::write(d.join("report.json"), "{}").unwrap();
        assert!(status(d).unwrap().contains("\n  finished\n"));
    }

    #[test]
    fn an_interrupted_attack_says_how_far_it_searched() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let mut p = attack::progress::Progress::new(attack::progress::example_settings());
        let cost = attack::Cost { queue: 3.0, speed: 5.0, waiting_vh: 1.0 };
        p.generations[0].push(vec![cost; 4]);
        p.save(d).unwrap();
        let text = status(d).unwrap();
        assert!(text.contains("host attack\n  stopped; the same `host attack` command resumes it"), "{text}");
        assert!(
            text.contains("search: `ppo` 1/2 generations; final stage: 0/1 controllers (4 episodes kept)"),
            "{text}"
        );
        std::fs::write(d.join("attack.md"), "# Attack\n").unwrap();
        let text = status(d).unwrap();
        assert!(text.contains("\n  finished\n") && text.contains("attack  done ("), "{text}");
    }

    #[test]
    fn folders_that_are_not_runs_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let e = status(dir.path()).unwrap_err().to_string();
        assert!(e.contains("not a drmarl run folder"), "{e}");
        let e = status(&dir.path().join("absent")).unwrap_err().to_string();
        assert!(e.contains("no such folder"), "{e}");
        std::fs::write(dir.path().join("plan.json"), "{}").unwrap();
        let e = status(dir.path()).unwrap_err().to_string();
        assert!(e.contains("a sweep's folder") && e.contains("host sweep status"), "{e}");
    }
}
