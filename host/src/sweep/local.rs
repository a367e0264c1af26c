//! The local engine: the jobs' scripts on this machine, as many at once as its cores allow.
use anyhow::{Context, Result};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::plan::{Job, Sweep};
use super::state::JobState;

/// How the local engine shares the machine.
#[derive(Debug, Clone, Copy)]
pub struct LocalOptions {
    /// Jobs running at once.
    pub at_once: usize,
    /// Cores each job may use (its worker processes), passed as DRMARL_CPUS.
    pub cpus_each: usize,
}

impl LocalOptions {
    /// `cores` shared among jobs of `cpus_per_task` each; one job alone gets them all.
    pub fn for_machine(cores: usize, cpus_per_task: usize, jobs: usize) -> LocalOptions {
        let at_once = (cores / cpus_per_task.max(1)).clamp(1, jobs.max(1));
        let cpus_each = if at_once == 1 { cores.max(1) } else { cpus_per_task.max(1) };
        LocalOptions { at_once, cpus_each }
    }
}

/// What happened to the jobs this engine was given.
#[derive(Debug, Default)]
pub struct Outcome {
    pub done: Vec<String>,
    /// (job, folder, last line of its log)
    pub failed: Vec<(String, String, String)>,
}

/// Runs `todo` (jobs of `sweep`), printing a line as each starts and ends.
pub fn run(sweep: &Sweep, todo: &[&Job], opts: LocalOptions) -> Result<Outcome> {
    let mut out = Outcome::default();
    let mut queue = todo.iter();
    let mut running: Vec<(Child, &Job, Instant)> = Vec::new();
    let total = todo.len();
    let mut ended = 0usize;
    loop {
        while running.len() < opts.at_once {
            let Some(job) = queue.next() else { break };
            let child = Command::new("bash")
                .arg(job.dir.join("job.sh"))
                .env("DRMARL_CPUS", opts.cpus_each.to_string())
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .with_context(|| format!("starting job {} (bash {})", job.name, job.dir.join("job.sh").display()))?;
            eprintln!("sweep {}: started {}", sweep.name, job.name);
            running.push((child, job, Instant::now()));
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        let mut k = 0;
        while k < running.len() {
            let finished = running[k].0.try_wait().with_context(|| format!("waiting for job {}", running[k].1.name))?;
            if finished.is_none() {
                k += 1;
                continue;
            }
            let (_, job, started) = running.swap_remove(k);
            ended += 1;
            let secs = started.elapsed().as_secs_f64();
            match JobState::of(&job.dir) {
                JobState::Done => {
                    eprintln!("sweep {}: [{ended}/{total}] done {} ({secs:.0} s)", sweep.name, job.name);
                    out.done.push(job.name.clone());
                }
                state => {
                    let why = match state {
                        JobState::Failed { status, last_line } => format!("exit status {status}: {last_line}"),
                        other => format!("the job script ended without an exit status ({})", other.word()),
                    };
                    eprintln!(
                        "sweep {}: [{ended}/{total}] FAILED {} ({}): {why}",
                        sweep.name,
                        job.name,
                        job.dir.join("job.log").display()
                    );
                    out.failed.push((job.name.clone(), job.dir.display().to_string(), why));
                }
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cores_are_shared_and_one_job_gets_them_all() {
        let o = LocalOptions::for_machine(16, 2, 100);
        assert_eq!((o.at_once, o.cpus_each), (8, 2));
        let o = LocalOptions::for_machine(16, 2, 3);
        assert_eq!((o.at_once, o.cpus_each), (3, 2));
        let o = LocalOptions::for_machine(16, 1, 1);
        assert_eq!((o.at_once, o.cpus_each), (1, 16));
        let o = LocalOptions::for_machine(2, 4, 10);
        assert_eq!((o.at_once, o.cpus_each), (1, 2));
    }
}
