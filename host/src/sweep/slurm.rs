//! The Slurm engine: one job array (a task per job, each running the job's own script) and an
//! aggregation job that waits for it (`afterany`), submitted with `sbatch`.
use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;

use super::plan::{shell_quote, Job, Sweep};
use crate::checkpoint::write_text;

/// What was submitted, in `slurm/submitted.json`: `host sweep status` asks Slurm about it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Submitted {
    pub array_job: Option<String>,
    pub aggregate_job: String,
    /// The job of each array task, by task index.
    pub tasks: Vec<String>,
}

pub const SUBMITTED: &str = "submitted.json";

/// The scripts of one submission.
pub struct Scripts {
    pub dir: PathBuf,
    pub array: Option<PathBuf>,
    pub aggregate: PathBuf,
    pub tasks: Vec<String>,
}

/// Writes slurm/array.sh (for `todo`; none when every job is done), slurm/tasks.txt and
/// slurm/aggregate.sh.
pub fn write_scripts(sweep: &Sweep, todo: &[&Job], host: &Path) -> Result<Scripts> {
    let dir = sweep.out.join("slurm");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let q = |p: &Path| shell_quote(&p.display().to_string());
    let header = |name: &str, output: &str, cpus: u32| {
        let s = &sweep.slurm;
        let mut lines = vec![
            "#!/usr/bin/env bash".to_string(),
            format!("#SBATCH --job-name={name}"),
            format!("#SBATCH --cpus-per-task={cpus}"),
            format!("#SBATCH --output={}", dir.join(output).display()),
        ];
        for (opt, v) in [("partition", &s.partition), ("time", &s.time), ("account", &s.account)] {
            if let Some(v) = v {
                lines.push(format!("#SBATCH --{opt}={v}"));
            }
        }
        lines
    };
    let tasks: Vec<String> = todo.iter().map(|j| j.name.clone()).collect();
    let array = if todo.is_empty() {
        None
    } else {
        let list: String = todo.iter().map(|j| format!("{}\n", j.dir.display())).collect();
        write_text(&dir.join("tasks.txt"), &list)?;
        let mut lines = header(&format!("drmarl-{}", sweep.name), "task-%a.out", sweep.resources.cpus_per_task);
        let throttle = sweep.slurm.max_parallel.map(|m| format!("%{m}")).unwrap_or_default();
        lines.insert(2, format!("#SBATCH --array=0-{}{throttle}", todo.len() - 1));
        if let Some(m) = &sweep.slurm.mem {
            lines.push(format!("#SBATCH --mem={m}"));
        }
        for e in &sweep.slurm.extra {
            lines.push(format!("#SBATCH {e}"));
        }
        lines.push(format!("# drmarl sweep {}: task i runs the job on line i+1 of tasks.txt.", sweep.name));
        lines.push(format!("dir=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {})", q(&dir.join("tasks.txt"))));
        lines.push("[ -n \"$dir\" ] || { echo \"no job for array task $SLURM_ARRAY_TASK_ID\" >&2; exit 1; }".into());
        lines.push("exec bash \"$dir/job.sh\"".into());
        let path = dir.join("array.sh");
        write_text(&path, &(lines.join("\n") + "\n"))?;
        Some(path)
    };
    let mut lines = header(&format!("drmarl-{}-aggregate", sweep.name), "aggregate.out", 1);
    lines.push(format!("# drmarl sweep {}: the aggregate over every job that finished.", sweep.name));
    lines.push(format!("exec {} aggregate {} --out {}", q(host), q(&sweep.out), q(&sweep.out.join("aggregate"))));
    let aggregate = dir.join("aggregate.sh");
    write_text(&aggregate, &(lines.join("\n") + "\n"))?;
    Ok(Scripts { dir, array, aggregate, tasks })
}

/// Finds a Slurm client command on PATH, or says which package has it.
pub fn client(name: &str) -> Result<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path).map(|d| d.join(name)).find(|p| p.is_file()).ok_or_else(|| {
        anyhow!(
            "`{name}` is not on PATH: --engine slurm submits through Slurm's client commands (Debian and \
             Ubuntu package `slurm-client`, on a machine that can reach the cluster; scripts/slurm-local.sh starts \
             a one-node cluster here); `--dry-run` writes the batch scripts without submitting"
        )
    })
}

/// `sbatch --parsable ARGS SCRIPT` → the job id.
fn sbatch(args: &[String], script: &Path) -> Result<String> {
    let exe = client("sbatch")?;
    let out = Command::new(&exe)
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .with_context(|| format!("running {}", exe.display()))?;
    if !out.status.success() {
        bail!("sbatch {} failed ({}): {}", script.display(), out.status, String::from_utf8_lossy(&out.stderr).trim());
    }
    // `--parsable` prints "id" or "id;cluster".
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch {} printed {:?}, not a job id", script.display(), text.trim());
    }
    Ok(id)
}

/// Submits the array, then the aggregation after it; records both in slurm/submitted.json.
pub fn submit(s: &Scripts) -> Result<Submitted> {
    let array_job = match &s.array {
        Some(a) => Some(sbatch(&[], a)?),
        None => None,
    };
    let deps: Vec<String> = array_job.iter().map(|id| format!("--dependency=afterany:{id}")).collect();
    let aggregate_job = sbatch(&deps, &s.aggregate)?;
    let sub = Submitted { array_job, aggregate_job, tasks: s.tasks.clone() };
    write_text(&s.dir.join(SUBMITTED), &(serde_json::to_string_pretty(&sub)? + "\n"))?;
    Ok(sub)
}

/// Slurm's word for each array task still known to it (`squeue`, then `sacct` for those that
/// left the queue), by task index; empty where neither command answers.
pub fn task_states(sub: &Submitted) -> std::collections::BTreeMap<usize, String> {
    let mut out = std::collections::BTreeMap::new();
    let Some(array) = &sub.array_job else { return out };
    let run = |cmd: &str, args: &[&str]| -> Option<String> {
        let exe = client(cmd).ok()?;
        let o = Command::new(exe).args(args).output().ok()?;
        o.status.success().then(|| String::from_utf8_lossy(&o.stdout).into_owned())
    };
    // sacct first (finished tasks), squeue after (what is queued or running now wins).
    if let Some(text) = run("sacct", &["-n", "-P", "-X", "-j", array, "-o", "JobID,State"]) {
        for line in text.lines() {
            if let Some((id, state)) = line.split_once('|') {
                if let Some(k) = id.split_once('_').and_then(|(_, t)| t.parse::<usize>().ok()) {
                    out.insert(k, state.split_whitespace().next().unwrap_or(state).to_string());
                }
            }
        }
    }
    if let Some(text) = run("squeue", &["-h", "-r", "-j", array, "-o", "%K %T"]) {
        for line in text.lines() {
            let mut f = line.split_whitespace();
            if let (Some(k), Some(state)) = (f.next().and_then(|k| k.parse::<usize>().ok()), f.next()) {
                out.insert(k, state.to_string());
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripts_carry_the_settings_and_run_the_job_scripts() {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("s.toml");
        let text = "out = \"o\"\n[experiment]\ncommand = \"eval\"\nplugin = \"greedy\"\n[grid]\nseed = [1, 2, 3]\n\
                    [resources]\ncpus_per_task = 2\n[slurm]\npartition = \"main\"\ntime = \"01:00:00\"\n\
                    max_parallel = 2\nextra = [\"--qos=short\"]\n";
        let sweep = Sweep::parse(text, &file, None).unwrap();
        let todo: Vec<&Job> = sweep.jobs.iter().skip(1).collect();
        let s = write_scripts(&sweep, &todo, Path::new("/bin/host")).unwrap();
        let array = std::fs::read_to_string(s.array.unwrap()).unwrap();
        for want in [
            "#SBATCH --array=0-1%2",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --partition=main",
            "#SBATCH --time=01:00:00",
            "#SBATCH --qos=short",
            "exec bash \"$dir/job.sh\"",
        ] {
            assert!(array.contains(want), "{want} missing from\n{array}");
        }
        assert!(!array.contains("--account"));
        let tasks = std::fs::read_to_string(s.dir.join("tasks.txt")).unwrap();
        assert_eq!(tasks.lines().count(), 2);
        assert!(tasks.lines().next().unwrap().ends_with("jobs/seed2"));
        let agg = std::fs::read_to_string(&s.aggregate).unwrap();
        assert!(agg.contains("'/bin/host' aggregate"), "{agg}");
        assert!(agg.contains("#SBATCH --cpus-per-task=1"));
    }

    #[test]
    fn a_missing_client_names_the_package() {
        let e = format!("{:#}", client("sbatch-that-does-not-exist").unwrap_err());
        assert!(e.contains("slurm-client") && e.contains("--dry-run"), "{e}");
    }
}
