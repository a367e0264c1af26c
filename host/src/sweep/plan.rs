//! A sweep file, read and expanded into jobs. Everything that can be wrong with a sweep is
//! found here, before any job starts: unknown fields, empty axes, seeds that overflow, a
//! field the command does not take, a plugin that does not exist.
use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

pub use super::grid::fnv1a;
use super::grid::{axes, expand_job};
use crate::checkpoint::write_text;
use crate::experiment::Experiment;

/// More jobs than this in one sweep is a mistake in the grid, not an experiment.
pub const MAX_JOBS: usize = 10_000;

/// The files a config-field axis may change, by prefix.
pub const CONFIG_PREFIXES: [&str; 3] = ["plugin_config.", "env_config.", "estimator_config."];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSweep {
    name: Option<String>,
    out: Option<String>,
    #[serde(default)]
    experiment: toml::Table,
    #[serde(default)]
    grid: toml::Table,
    #[serde(default)]
    resources: Resources,
    #[serde(default)]
    slurm: SlurmSettings,
}

/// What one job needs.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Resources {
    /// Cores per job: Slurm's `--cpus-per-task`, and the worker processes a job starts; the
    /// local engine runs cores / cpus_per_task jobs at once.
    #[serde(default = "one")]
    pub cpus_per_task: u32,
}

fn one() -> u32 {
    1
}

impl Default for Resources {
    fn default() -> Self {
        Resources { cpus_per_task: 1 }
    }
}

/// `[slurm]`: how the job array is submitted. Fields left out are left to the cluster's
/// defaults.
#[derive(Debug, Clone, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SlurmSettings {
    pub partition: Option<String>,
    /// `--time`, e.g. "02:00:00" (per job).
    pub time: Option<String>,
    pub account: Option<String>,
    /// `--mem`, e.g. "4G" (per job).
    pub mem: Option<String>,
    /// Most array tasks running at once (`--array=...%N`).
    pub max_parallel: Option<u32>,
    /// Further `#SBATCH` lines, each an option such as "--qos=short".
    #[serde(default)]
    pub extra: Vec<String>,
}

/// A sweep, expanded.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub name: String,
    /// Where the sweep file lies (absolute).
    pub file: PathBuf,
    /// The sweep's folder: plan.json, jobs/, configs/, slurm/, aggregate/ (absolute).
    pub out: PathBuf,
    pub command: String,
    pub axes: Vec<String>,
    pub jobs: Vec<Job>,
    pub resources: Resources,
    pub slurm: SlurmSettings,
}

/// One job: an ordinary command into its own folder.
#[derive(Debug, Clone)]
pub struct Job {
    /// The folder's name under jobs/, from the axis values.
    pub name: String,
    pub dir: PathBuf,
    /// The axis values that make it, as written in the plan.
    pub values: Vec<(String, String)>,
    pub experiment: Experiment,
    /// Config files an axis changed, written before the job runs (path, text).
    pub configs: Vec<(PathBuf, String)>,
}

/// The plan as written to `plan.json`: what `host aggregate` and `host sweep status` read.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlanFile {
    pub schema: String,
    pub name: String,
    pub command: String,
    pub axes: Vec<String>,
    pub jobs: Vec<PlanJob>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlanJob {
    pub name: String,
    pub values: BTreeMap<String, String>,
}

pub const PLAN: &str = "plan.json";
pub const PLAN_SCHEMA: &str = "drmarl.sweep-plan.v1";

impl Sweep {
    /// Reads and expands a sweep file (relative paths in it are relative to its folder). `out`,
    /// where given (`--out`, relative to the current folder), replaces the file's `out`.
    pub fn read(path: &Path, out: Option<&Path>) -> Result<Sweep> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading sweep file {}", path.display()))?;
        let file = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        let out = match out {
            Some(o) => Some(std::path::absolute(o).with_context(|| format!("--out {}", o.display()))?),
            None => None,
        };
        Sweep::parse(&text, &file, out.as_deref()).with_context(|| format!("sweep file {}", path.display()))
    }

    /// Expands a sweep file's text; `out` (absolute) replaces the file's own `out`.
    pub fn parse(text: &str, file: &Path, out: Option<&Path>) -> Result<Sweep> {
        let raw: RawSweep = toml::from_str(text)?;
        let base_dir = file.parent().unwrap_or(Path::new("/")).to_path_buf();
        let name = match raw.name {
            Some(n) => n,
            None => file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "sweep".into()),
        };
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            bail!("name = {name:?}: a sweep's name is letters, digits, '-', '_' and '.'");
        }
        let out = match (out, raw.out) {
            (Some(o), _) => o.to_path_buf(),
            (None, Some(o)) => base_dir.join(o),
            (None, None) => base_dir.join("out").join(format!("sweep-{name}")),
        };
        if raw.resources.cpus_per_task == 0 || raw.resources.cpus_per_task > 1024 {
            bail!("resources.cpus_per_task = {} must be in 1..=1024", raw.resources.cpus_per_task);
        }
        if raw.slurm.max_parallel == Some(0) {
            bail!("slurm.max_parallel must be at least 1");
        }
        for (field, v) in [
            ("partition", &raw.slurm.partition),
            ("time", &raw.slurm.time),
            ("account", &raw.slurm.account),
            ("mem", &raw.slurm.mem),
        ] {
            if let Some(v) = v {
                if v.is_empty() || v.contains(char::is_whitespace) {
                    bail!("slurm.{field} = {v:?} must be one word");
                }
            }
        }
        for e in &raw.slurm.extra {
            if !e.starts_with("--") || e.contains('\n') {
                bail!("slurm.extra entry {e:?} must be one sbatch option starting with `--`");
            }
        }
        // The base experiment: checked on its own first, so its errors name `[experiment]`.
        let base: Experiment = raw.experiment.clone().try_into().map_err(|e| anyhow!("[experiment]: {e}"))?;
        let command = base.command().to_string();
        if !crate::experiment::COMMANDS.contains(&command.as_str()) {
            bail!("[experiment] command = {command:?}: a sweep runs `run`, `eval` or `compare` jobs");
        }
        if base.out.is_some() {
            bail!("[experiment] out: each job writes into its own folder under the sweep's `out`");
        }
        let axes = axes(&raw.grid)?;
        let count = axes.iter().try_fold(1usize, |n, a| n.checked_mul(a.values.len())).filter(|n| *n <= MAX_JOBS);
        let Some(count) = count else {
            bail!("the grid expands to more than {MAX_JOBS} jobs");
        };
        let mut jobs = Vec::with_capacity(count);
        let mut names = BTreeSet::new();
        for k in 0..count {
            // The last axis varies fastest.
            let mut rest = k;
            let mut pick = vec![0; axes.len()];
            for (i, a) in axes.iter().enumerate().rev() {
                pick[i] = rest % a.values.len();
                rest /= a.values.len();
            }
            let job = expand_job(&raw.experiment, &axes, &pick, &base_dir, &out, &command)?;
            if !names.insert(job.name.clone()) {
                bail!(
                    "two jobs would share the folder jobs/{}: give the axes values that differ in their names",
                    job.name
                );
            }
            jobs.push(job);
        }
        Ok(Sweep {
            name,
            file: file.to_path_buf(),
            out,
            command,
            axes: axes.iter().map(|a| a.key.clone()).collect(),
            jobs,
            resources: raw.resources,
            slurm: raw.slurm,
        })
    }

    /// Opens every plugin the jobs name, so one that does not exist (or cannot load) is
    /// reported before any job starts.
    pub fn check_plugins(&self) -> Result<()> {
        let mut seen = BTreeSet::new();
        for job in &self.jobs {
            let e = &job.experiment;
            let args = e.plugin.iter().chain(&e.plugins).chain(&e.baselines).chain(&e.estimator);
            for arg in args {
                let target = crate::plugin::parse_plugin_arg(arg).target;
                if seen.insert(target.clone()) {
                    crate::plugin::PluginLibrary::find(&target)
                        .with_context(|| format!("job {}: plugin {arg}", job.name))?;
                }
            }
        }
        Ok(())
    }

    /// Refuses a folder that holds another sweep's plan, so that `--out` (or an edited `out`)
    /// never mixes two sweeps' jobs and aggregates. The same name with a changed grid is the
    /// same sweep grown or edited, and is allowed.
    pub fn check_folder(&self) -> Result<()> {
        if self.out.exists() && !self.out.is_dir() {
            bail!("{} is not a folder: a sweep's `out` (or --out) names the folder of its jobs", self.out.display());
        }
        let path = self.out.join(PLAN);
        let Ok(text) = std::fs::read_to_string(&path) else { return Ok(()) };
        let plan: PlanFile =
            serde_json::from_str(&text).with_context(|| format!("{}: not a sweep plan", path.display()))?;
        if plan.name != self.name {
            bail!(
                "{} holds sweep `{}`, not `{}`: give this sweep its own folder (`out` in the file, or --out)",
                self.out.display(),
                plan.name,
                self.name
            );
        }
        Ok(())
    }

    /// The plan as written to plan.json.
    pub fn plan_file(&self) -> PlanFile {
        PlanFile {
            schema: PLAN_SCHEMA.into(),
            name: self.name.clone(),
            command: self.command.clone(),
            axes: self.axes.clone(),
            jobs: self
                .jobs
                .iter()
                .map(|j| PlanJob { name: j.name.clone(), values: j.values.iter().cloned().collect() })
                .collect(),
        }
    }

    /// Writes plan.json, each job's job.toml and job.sh, and the configs the axes changed.
    pub fn write(&self, host: &Path) -> Result<()> {
        self.check_folder()?;
        std::fs::create_dir_all(self.out.join("jobs")).with_context(|| format!("creating {}", self.out.display()))?;
        let plan = serde_json::to_string_pretty(&self.plan_file())? + "\n";
        write_text(&self.out.join(PLAN), &plan)?;
        for job in &self.jobs {
            for (path, text) in &job.configs {
                if let Some(dir) = path.parent() {
                    std::fs::create_dir_all(dir)?;
                }
                write_text(path, text)?;
            }
            std::fs::create_dir_all(&job.dir).with_context(|| format!("creating {}", job.dir.display()))?;
            let mut e = job.experiment.clone();
            e.out = Some(".".into());
            let toml = format!(
                "# Job {} of sweep {} ({}). `host {} --experiment job.toml` in this folder runs it.\n{}",
                job.name,
                self.name,
                self.file.display(),
                self.command,
                e.to_toml()?
            );
            write_text(&job.dir.join("job.toml"), &toml)?;
            write_text(&job.dir.join("job.sh"), &job_script(job, &self.command, host))?;
        }
        Ok(())
    }
}

/// The one script both engines run for a job: the host command into the job's folder, its
/// output in job.log, its exit status in exit-status once it ends.
fn job_script(job: &Job, command: &str, host: &Path) -> String {
    format!(
        "#!/usr/bin/env bash\n\
         # drmarl sweep job {name}: the same command under every engine.\n\
         cd \"$(dirname \"$0\")\" || exit 1\n\
         rm -f exit-status\n\
         {host} {command} --experiment job.toml >job.log 2>&1\n\
         status=$?\n\
         echo \"$status\" >.exit-status.tmp && mv .exit-status.tmp exit-status\n\
         exit \"$status\"\n",
        name = job.name,
        host = shell_quote(&host.display().to_string()),
    )
}

/// `s` as one word for bash.
pub fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Sweep> {
        Sweep::parse(text, Path::new("/sweeps/s.toml"), None)
    }

    fn err(text: &str) -> String {
        format!("{:#}", parse(text).unwrap_err())
    }

    #[test]
    fn the_grid_is_the_product_with_the_last_axis_fastest() {
        let s = parse(
            r#"
            [experiment]
            command = "eval"
            budget = "smoke"
            [grid]
            plugin = ["greedy", "max-pressure"]
            seed = { first = 1, count = 3 }
            "#,
        )
        .unwrap();
        assert_eq!(s.name, "s");
        assert_eq!(s.out, Path::new("/sweeps/out/sweep-s"));
        let names: Vec<&str> = s.jobs.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "greedy_seed1",
                "greedy_seed2",
                "greedy_seed3",
                "max-pressure_seed1",
                "max-pressure_seed2",
                "max-pressure_seed3"
            ]
        );
        let j = &s.jobs[4];
        assert_eq!(j.experiment.plugin.as_deref(), Some("max-pressure"));
        assert_eq!(j.experiment.seed, Some(2));
        assert_eq!(j.experiment.budget.as_deref(), Some("smoke"));
        assert_eq!(j.dir, Path::new("/sweeps/out/sweep-s/jobs/max-pressure_seed2"));
    }

    #[test]
    fn ablation_none_leaves_it_out_and_config_axes_write_shared_files() {
        let s = parse(
            r#"
            out = "runs/x"
            [experiment]
            plugin = "ppo"
            [grid]
            ablation = ["none", "random-mixture"]
            "env_config.reward.wait_coef" = [0.0, 0.5]
            seed = [1, 2]
            "#,
        )
        .unwrap();
        assert_eq!(s.jobs.len(), 8);
        assert_eq!(s.jobs[0].name, "no-ablation_wait_coef-0.0_seed1");
        assert_eq!(s.jobs[0].experiment.ablation, None);
        assert_eq!(s.jobs[4].experiment.ablation.as_deref(), Some("random-mixture"));
        let (p0, t0) = &s.jobs[0].configs[0];
        assert_eq!(t0.trim(), "[reward]\nwait_coef = 0.0");
        // Same config, same file: seeds 1 and 2 share it; another value has another.
        assert_eq!(&s.jobs[1].configs[0].0, p0);
        assert_ne!(&s.jobs[2].configs[0].0, p0);
        assert_eq!(s.jobs[0].experiment.env_config.as_deref(), Some(p0.display().to_string().as_str()));
        assert!(p0.starts_with("/sweeps/runs/x/configs"));
    }

    #[test]
    fn out_replaces_the_files_folder_and_a_folder_of_another_sweep_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let text = "name = \"a\"\nout = \"in-the-tree\"\n[experiment]\nplugin = \"ppo\"\n\
                    [grid]\n\"env_config.reward.wait_coef\" = [0.5]\nseed = [1]\n";
        let elsewhere = d.path().join("runs/a");
        let s = Sweep::parse(text, Path::new("/sweeps/s.toml"), Some(&elsewhere)).unwrap();
        assert_eq!(s.out, elsewhere);
        assert_eq!(s.jobs[0].dir, elsewhere.join("jobs/wait_coef-0.5_seed1"));
        // Config files edited by an axis move with the folder too.
        assert!(s.jobs[0].configs[0].0.starts_with(elsewhere.join("configs")));
        s.write(Path::new("/bin/host")).unwrap();
        // The same name again (a grown grid, say) is the same sweep.
        let grown = text.replace("seed = [1]", "seed = [1, 2]");
        let s2 = Sweep::parse(&grown, Path::new("/sweeps/s.toml"), Some(&elsewhere)).unwrap();
        s2.write(Path::new("/bin/host")).unwrap();
        let other = text.replace("name = \"a\"", "name = \"b\"");
        let s3 = Sweep::parse(&other, Path::new("/sweeps/s.toml"), Some(&elsewhere)).unwrap();
        let e = format!("{:#}", s3.write(Path::new("/bin/host")).unwrap_err());
        assert!(e.contains("holds sweep `a`, not `b`"), "{e}");
        let job = std::fs::read_to_string(elsewhere.join("jobs/wait_coef-0.5_seed1/job.toml")).unwrap();
        assert!(job.contains("of sweep a "), "b overwrote a's job: {job}");
        // An `out` that is a file is no folder for jobs.
        let file = d.path().join("a-file");
        std::fs::write(&file, "").unwrap();
        let s4 = Sweep::parse(text, Path::new("/sweeps/s.toml"), Some(&file)).unwrap();
        assert!(format!("{:#}", s4.check_folder().unwrap_err()).contains("is not a folder"));
    }

    #[test]
    fn bad_sweeps_are_refused_naming_what_is_wrong() {
        assert!(err("[grid]\nseed = [1]\n[slurmm]\n").contains("unknown field `slurmm`"));
        assert!(err("[experiment]\nplugin = \"greedy\"\n").contains("[grid] is empty"));
        assert!(err("[grid]\nseed = []\n").contains("grid.seed is empty"));
        assert!(err("[grid]\nseeds = [1]\n").contains("grid.seeds: not a field"));
        assert!(err("[experiment]\nplugn = \"x\"\n[grid]\nseed = [1]\n").contains("unknown field `plugn`"));
        let overflow = err("[grid]\nseed = { first = 9223372036854775807, count = 2 }\n");
        assert!(overflow.contains("overflow"), "{overflow}");
        assert!(err("[grid]\nseed = [-1]\n").contains("not a seed"));
        assert!(err("[grid]\nseed = [1, 1]\n").contains("lists 1 twice"));
        assert!(err("[grid]\nseed = { first = 0, count = 0 }\n").contains("count = 0"));
        let wrong_command =
            err("[experiment]\ncommand = \"eval\"\nplugin = \"greedy\"\n[grid]\nablation = [\"random-mixture\"]\n");
        assert!(wrong_command.contains("`ablation` is not an option of `host eval`"), "{wrong_command}");
        assert!(err("[grid]\nseed = { first = 0, count = 10001 }\n").contains("count = 10001"));
        assert!(err("[grid]\nenvs = [1,2,3,4,5,6,7,8,9,10]\nseed = { first = 0, count = 2000 }\n")
            .contains("more than 10000"));
        assert!(err("[resources]\ncpus_per_task = 0\n[grid]\nseed = [1]\n").contains("cpus_per_task"));
        assert!(err("[grid]\nenvs = [\"two\"]\n").contains("the job with envs = two"));
    }

    #[test]
    fn the_job_script_quotes_the_host_path() {
        let s = parse("[experiment]\nplugin = \"greedy\"\ncommand = \"eval\"\n[grid]\nseed = [1]\n").unwrap();
        let script = job_script(&s.jobs[0], "eval", Path::new("/opt/it's/host"));
        assert!(script.contains("'/opt/it'\\''s/host' eval --experiment job.toml >job.log 2>&1"), "{script}");
    }
}
