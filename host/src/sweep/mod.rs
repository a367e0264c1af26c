//! `host sweep`: a grid of experiments (plugins × networks × seeds × settings) expanded into
//! independent jobs, each an ordinary resumable `host run`/`eval`/`compare` into its own folder
//! under `<out>/jobs/`, run by an engine (this machine, or a Slurm job array), then aggregated
//! over seeds (`host aggregate`). The engines only schedule: every job runs the same script,
//! `jobs/<name>/job.sh`, so results do not depend on the engine.
pub mod grid;
pub mod local;
pub mod plan;
pub mod slurm;
pub mod state;

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

pub use plan::{Job, Sweep};
use state::JobState;

/// Where the jobs run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    Local,
    Slurm,
}

#[derive(Debug, Clone)]
pub struct SweepOptions {
    pub engine: Engine,
    /// Print the jobs and stop.
    pub plan_only: bool,
    /// Slurm: write the batch scripts, submit nothing.
    pub dry_run: bool,
    /// Local: jobs at once [default: the cores / resources.cpus_per_task].
    pub at_once: Option<usize>,
    /// Bootstrap settings of the aggregate.
    pub aggregate: crate::aggregate::Options,
    /// The sweep's folder instead of the file's `out` (`--out`).
    pub out: Option<PathBuf>,
}

/// The plan, one line per job: its folder, state and command.
pub fn plan_text(sweep: &Sweep) -> String {
    let mut out = format!(
        "sweep {}: {} jobs of `host {}` over {} into {}\n",
        sweep.name,
        sweep.jobs.len(),
        sweep.command,
        sweep.axes.join(" × "),
        sweep.out.display()
    );
    for j in &sweep.jobs {
        let values: Vec<String> = j.values.iter().map(|(k, v)| format!("{k}={v}")).collect();
        out.push_str(&format!("  {:8} jobs/{}  ({})\n", JobState::of(&j.dir).word(), j.name, values.join(", ")));
    }
    out
}

/// `host sweep FILE`: plans, then runs or submits what is not done.
pub fn run(file: &Path, o: &SweepOptions) -> Result<()> {
    let sweep = Sweep::read(file, o.out.as_deref())?;
    sweep.check_plugins().with_context(|| format!("sweep file {}", file.display()))?;
    if o.plan_only {
        sweep.check_folder()?;
        print!("{}", plan_text(&sweep));
        return Ok(());
    }
    let host = std::env::current_exe().context("finding the host binary the jobs run")?;
    // A sweep started twice would run each job twice (and the second copy of each job would
    // fail on its job folder's lock): one sweep command per sweep folder.
    sweep.check_folder()?;
    let _lock = crate::folder_lock::FolderLock::acquire(&sweep.out)?;
    sweep.write(&host)?;
    let todo: Vec<&Job> = sweep.jobs.iter().filter(|j| JobState::of(&j.dir) != JobState::Done).collect();
    let skipped = sweep.jobs.len() - todo.len();
    eprintln!(
        "sweep {}: {} jobs, {skipped} finished before (skipped), {} to run, in {}",
        sweep.name,
        sweep.jobs.len(),
        todo.len(),
        sweep.out.display()
    );
    match o.engine {
        Engine::Local => {
            let cores = crate::worker::default_workers();
            let mut opts = local::LocalOptions::for_machine(cores, sweep.resources.cpus_per_task as usize, todo.len());
            if let Some(n) = o.at_once {
                if n == 0 {
                    bail!("--jobs must be at least 1");
                }
                opts.at_once = n;
                opts.cpus_each = (cores / n).max(1);
            }
            let outcome = local::run(&sweep, &todo, opts)?;
            let agg =
                crate::aggregate::run(std::slice::from_ref(&sweep.out), &sweep.out.join("aggregate"), &o.aggregate);
            match &agg {
                Ok(a) => eprintln!("sweep {}: aggregate written to {}", sweep.name, a.display()),
                Err(e) => eprintln!("sweep {}: no aggregate: {e:#}", sweep.name),
            }
            if !outcome.failed.is_empty() {
                let list: Vec<String> =
                    outcome.failed.iter().map(|(n, dir, why)| format!("  {n} ({dir}/job.log): {why}")).collect();
                bail!(
                    "{} of {} jobs failed (the others are aggregated; rerunning the sweep retries only these):\n{}",
                    outcome.failed.len(),
                    todo.len(),
                    list.join("\n")
                );
            }
            agg.map(|_| ())
        }
        Engine::Slurm => {
            let scripts = slurm::write_scripts(&sweep, &todo, &host)?;
            if o.dry_run {
                if let Some(a) = &scripts.array {
                    println!("sbatch --parsable {}", a.display());
                    println!("sbatch --parsable --dependency=afterany:<array job id> {}", scripts.aggregate.display());
                } else {
                    println!("sbatch --parsable {}", scripts.aggregate.display());
                }
                eprintln!(
                    "sweep {}: --dry-run: batch scripts written to {}; nothing submitted",
                    sweep.name,
                    scripts.dir.display()
                );
                return Ok(());
            }
            let sub = slurm::submit(&scripts)?;
            match &sub.array_job {
                Some(id) => eprintln!(
                    "sweep {}: submitted job array {id} ({} tasks) and aggregation job {} after it; `host sweep status {}{}` follows them",
                    sweep.name,
                    sub.tasks.len(),
                    sub.aggregate_job,
                    file.display(),
                    o.out.as_ref().map(|d| format!(" --out {}", d.display())).unwrap_or_default()
                ),
                None => eprintln!("sweep {}: every job is done; submitted aggregation job {}", sweep.name, sub.aggregate_job),
            }
            Ok(())
        }
    }
}

/// `host sweep status FILE`: each job's state from its folder, and Slurm's word for those it
/// still knows.
/// Who is running the job in `dir` now (its folder's lock), as `pid N on HOST`.
fn running(dir: &Path) -> Option<String> {
    crate::folder_lock::holder(dir).map(|h| crate::folder_lock::process_of(&h).to_string())
}

pub fn status(file: &Path, out: Option<&Path>) -> Result<String> {
    let sweep = Sweep::read(file, out)?;
    sweep.check_folder()?;
    let submitted: Option<slurm::Submitted> = std::fs::read_to_string(sweep.out.join("slurm").join(slurm::SUBMITTED))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let slurm_states = submitted.as_ref().map(slurm::task_states).unwrap_or_default();
    let task_of = |name: &str| submitted.as_ref().and_then(|s| s.tasks.iter().position(|t| t == name));
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    let mut lines = Vec::new();
    let now = std::time::SystemTime::now();
    for j in &sweep.jobs {
        let state = JobState::of(&j.dir);
        let slurm = task_of(&j.name).and_then(|k| slurm_states.get(&k).map(|s| (k, s)));
        // Without Slurm the job folder's lock tells a job at work (who runs it) from one that
        // stopped; one probe serves the state and its detail.
        let runner = (state == JobState::Started && slurm.is_none()).then(|| running(&j.dir)).flatten();
        let word = match (&state, slurm) {
            (JobState::Done, _) => "done",
            (JobState::Failed { .. }, _) => "failed",
            (_, Some((_, s))) if s == "RUNNING" || s == "COMPLETING" => "running",
            (_, Some((_, s))) if s == "PENDING" || s == "CONFIGURING" => "queued",
            // Slurm ended the task without the job script writing its status (time limit,
            // cancelled, node lost).
            (_, Some((_, _))) => "lost",
            (JobState::Started, None) if runner.is_some() => "running",
            (JobState::Started, None) => "stopped",
            (JobState::NotStarted, None) => "pending",
        };
        *counts.entry(word).or_default() += 1;
        // A job that has not ended says where it is (its progress line) and since when.
        let progress = || state::progress(&j.dir, now);
        let detail = match (&state, slurm) {
            (JobState::Failed { status, last_line }, _) => format!("exit {status}: {last_line}"),
            (JobState::Done, Some((k, s))) => format!("slurm task {k}: {s}"),
            (_, Some((k, s))) => match progress() {
                Some(p) => format!("slurm task {k}: {s} · {p}"),
                None => format!("slurm task {k}: {s}"),
            },
            (JobState::Started, None) => match runner {
                Some(who) => [Some(who), progress()].into_iter().flatten().collect::<Vec<_>>().join(" · "),
                None => match progress() {
                    Some(p) => format!("{p}; rerunning the sweep resumes it"),
                    None => "rerunning the sweep resumes it".into(),
                },
            },
            _ => String::new(),
        };
        lines.push(format!("  {word:8} jobs/{}  {detail}", j.name).trim_end().to_string());
    }
    let summary: Vec<String> = counts.iter().map(|(w, n)| format!("{n} {w}")).collect();
    let mut out =
        format!("sweep {}: {} jobs in {}: {}\n", sweep.name, sweep.jobs.len(), sweep.out.display(), summary.join(", "));
    if let Some(s) = &submitted {
        out.push_str(&format!(
            "  slurm: array job {}, aggregation job {}{}\n",
            s.array_job.as_deref().unwrap_or("(none)"),
            s.aggregate_job,
            if slurm::client("squeue").is_err() { " (squeue not on PATH: states from the folders only)" } else { "" }
        ));
    }
    if !sweep.out.join(plan::PLAN).is_file() {
        // Nothing was ever run here: say so rather than let "pending" suggest a queue.
        out.push_str(&format!(
            "  no sweep has run in {} yet (a sweep run with --out needs the same --out here)\n",
            sweep.out.display()
        ));
    }
    for l in lines {
        out.push_str(&l);
        out.push('\n');
    }
    let agg = sweep.out.join("aggregate").join(crate::aggregate::JSON);
    if agg.is_file() {
        out.push_str(&format!("  aggregate: {}\n", agg.with_file_name(crate::aggregate::MARKDOWN).display()));
    }
    Ok(out)
}
