//! Experiment files: a TOML file that stands for one `host run`, `eval` or `compare` command
//! line (docs/experiments.md). `host run --experiment e.toml` expands the file into the options
//! it stands for, in front of those typed after it (which win), so a file and a command line
//! can never mean different things. Every output folder records the command it ran as such a
//! file, `experiment.toml`, with a `[provenance]` table (host version and commit, SUMO's
//! version, each plugin library's hash and plugin-api version), so a result can be traced and
//! rerun: `host run --experiment out/x/experiment.toml` continues or repeats it.
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::plugin::parse_plugin_arg;
use crate::plugin::PluginLibrary;

/// The file name a command writes into its output folder.
pub const RECORD: &str = "experiment.toml";

/// The commands an experiment file can stand for.
pub const COMMANDS: [&str; 3] = ["run", "eval", "compare"];

/// One command line. Field names are the options' names with `_` for `-`; relative paths are
/// relative to the file's folder.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// `run` (the default), `eval` or `compare`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
    /// `run`, `eval`: [LABEL=]NAME_OR_PATH[@CONFIG.toml].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plugin: Option<String>,
    /// `compare`: one entry per controller.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plugins: Vec<String>,
    /// `run`, `eval`: a trained controller's folder.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// `compare`: [LABEL=]DIR per trained controller.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub checkpoints: Vec<String>,
    /// `compare`: BASE,OTHER labels paired beside each controller against the first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pairs: Vec<String>,
    /// `run`: controllers evaluated beside the learner.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub baselines: Vec<String>,
    /// `run`: `random-mixture`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ablation: Option<String>,
    /// `run`: the closing attack on (true) or off (false) [default: on except at smoke].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub attack: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimator: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimator_config: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub envs: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_timeout: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub budget: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rollouts: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub horizon: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub co2: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub workers: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worker_timeout: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub network: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub demand_dir: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub env_config: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out: Option<String>,
    /// Written by the host beside a result; read back, it is not part of the command.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub provenance: Option<Provenance>,
}

/// Where a result came from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub host_version: String,
    /// The commit of the checkout the host was built from ("unknown" outside git).
    pub git_commit: String,
    pub plugin_api_version: String,
    pub sumo_version: String,
    #[serde(default)]
    pub plugins: Vec<PluginProvenance>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PluginProvenance {
    pub name: String,
    pub version: String,
    /// The plugin-api version the library was built against.
    pub abi_version: String,
    pub path: String,
    pub sha256: String,
}

impl Experiment {
    /// Reads an experiment file; relative paths in it are made relative to its folder.
    pub fn read(path: &Path) -> Result<Experiment> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading experiment file {}", path.display()))?;
        let e: Experiment = toml::from_str(&text).with_context(|| format!("experiment file {}", path.display()))?;
        let base = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        Ok(e.relative_to(base))
    }

    /// The command it is for, `run` unless it says.
    pub fn command(&self) -> &str {
        self.command.as_deref().unwrap_or("run")
    }

    /// Every relative path made relative to `base` instead (where the file lies).
    pub fn relative_to(mut self, base: &Path) -> Experiment {
        let join = |s: &str| -> String {
            if Path::new(s).is_absolute() {
                s.to_string()
            } else {
                without_dots(&base.join(s)).display().to_string()
            }
        };
        let plugin = |s: &str| -> String {
            let a = parse_plugin_arg(s);
            let target = if is_path(&a.target) { join(&a.target) } else { a.target };
            let mut out = a.label.map(|l| format!("{l}=")).unwrap_or_default();
            out.push_str(&target);
            if let Some(c) = a.config_path {
                out.push('@');
                out.push_str(&join(&c.display().to_string()));
            }
            out
        };
        let labelled_dir = |s: &str| -> String {
            match s.split_once('=') {
                Some((l, d)) if !l.contains('/') && !l.is_empty() => format!("{l}={}", join(d)),
                _ => join(s),
            }
        };
        self.plugin = self.plugin.as_deref().map(plugin);
        self.plugins = self.plugins.iter().map(|p| plugin(p)).collect();
        self.baselines = self.baselines.iter().map(|p| plugin(p)).collect();
        self.estimator = self.estimator.as_deref().map(plugin);
        self.checkpoint = self.checkpoint.as_deref().map(join);
        self.checkpoints = self.checkpoints.iter().map(|c| labelled_dir(c)).collect();
        self.network = self.network.map(|n| if is_path(&n) { join(&n) } else { n });
        self.estimator_config = self.estimator_config.as_deref().map(join);
        self.demand_dir = self.demand_dir.as_deref().map(join);
        self.env_config = self.env_config.as_deref().map(join);
        self.out = self.out.as_deref().map(join);
        self
    }

    /// The options this experiment stands for, for `command`; a field that command does not
    /// take is an error naming it.
    pub fn to_args(&self, command: &str) -> Result<Vec<String>> {
        if let Some(c) = &self.command {
            if !COMMANDS.contains(&c.as_str()) {
                bail!("command = {c:?}: an experiment is a `run`, `eval` or `compare`");
            }
            if c != command {
                bail!("this is an experiment for `host {c}`, not `host {command}`: run it with `host {c} --experiment FILE`");
            }
        }
        let only = |field: &str, present: bool, commands: &[&str]| -> Result<()> {
            if present && !commands.contains(&command) {
                bail!(
                    "`{field}` is not an option of `host {command}` (it is one of `host {}`)",
                    commands.join("`, `host ")
                );
            }
            Ok(())
        };
        only("plugin", self.plugin.is_some(), &["run", "eval"])?;
        only("checkpoint", self.checkpoint.is_some(), &["run", "eval"])?;
        only("plugins", !self.plugins.is_empty(), &["compare"])?;
        only("checkpoints", !self.checkpoints.is_empty(), &["compare"])?;
        only("pairs", !self.pairs.is_empty(), &["compare"])?;
        let run_only = [
            ("baselines", !self.baselines.is_empty()),
            ("ablation", self.ablation.is_some()),
            ("attack", self.attack.is_some()),
            ("estimator", self.estimator.is_some()),
            ("estimator_config", self.estimator_config.is_some()),
            ("envs", self.envs.is_some()),
            ("step_timeout", self.step_timeout.is_some()),
        ];
        for (field, present) in run_only {
            only(field, present, &["run"])?;
        }
        let mut args = Vec::new();
        let mut opt = |flag: &str, v: Option<String>| {
            if let Some(v) = v {
                args.push(format!("--{flag}"));
                args.push(v);
            }
        };
        opt("plugin", self.plugin.clone());
        opt("checkpoint", self.checkpoint.clone());
        for p in &self.plugins {
            opt("plugin", Some(p.clone()));
        }
        for c in &self.checkpoints {
            opt("checkpoint", Some(c.clone()));
        }
        for p in &self.pairs {
            opt("pair", Some(p.clone()));
        }
        if !self.baselines.is_empty() {
            opt("baselines", Some(self.baselines.join(",")));
        }
        opt("ablation", self.ablation.clone());
        opt("estimator", self.estimator.clone());
        opt("estimator-config", self.estimator_config.clone());
        opt("envs", self.envs.map(|v| v.to_string()));
        opt("step-timeout", self.step_timeout.map(|v| v.to_string()));
        opt("budget", self.budget.clone());
        opt("rollouts", self.rollouts.map(|v| v.to_string()));
        opt("horizon", self.horizon.map(|v| v.to_string()));
        opt("workers", self.workers.map(|v| v.to_string()));
        opt("worker-timeout", self.worker_timeout.map(|v| v.to_string()));
        opt("network", self.network.clone());
        opt("demand-dir", self.demand_dir.clone());
        opt("env-config", self.env_config.clone());
        opt("seed", self.seed.map(|v| v.to_string()));
        opt("out", self.out.clone());
        if self.co2 == Some(true) {
            args.push("--co2".into());
        }
        match self.attack {
            Some(true) => args.push("--attack".into()),
            Some(false) => args.push("--no-attack".into()),
            None => {}
        }
        Ok(args)
    }

    /// The experiment as a TOML file's text.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).context("writing an experiment file")
    }

    /// Writes it as `dir/experiment.toml` (through a temporary file), `out` pointing at `dir`
    /// itself so the record reruns into the same folder from wherever it lies.
    pub fn record(&self, dir: &Path) -> Result<()> {
        let mut e = self.clone();
        e.out = Some(".".into());
        let text = format!(
            "# The command that wrote this folder, as an experiment file: `host {} --experiment {RECORD}` reruns it\n# (into this folder, so a run resumes). [provenance] says what built and ran it; it is not read as an option.\n{}",
            e.command(),
            e.to_toml()?
        );
        crate::checkpoint::write_text(&dir.join(RECORD), &text)
    }
}

/// `p` without its `.` components, so that a job's `out = "."` read from `./job.toml` is `.`
/// rather than `./.` (which every path under it would repeat, as `././ablation.log`).
fn without_dots(p: &Path) -> PathBuf {
    let kept: PathBuf = p.components().filter(|c| !matches!(c, std::path::Component::CurDir)).collect();
    if kept.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        kept
    }
}

/// Whether a plugin or network argument names a file rather than a built-in name.
fn is_path(s: &str) -> bool {
    s.contains('/') || s.ends_with(".so") || s.ends_with(".xml") || s.ends_with(".gz")
}

/// A path made absolute against the working directory (without resolving links), so a
/// recorded experiment reruns from anywhere.
pub fn absolute(p: &str) -> String {
    std::path::absolute(p).map(|a| a.display().to_string()).unwrap_or_else(|_| p.to_string())
}

/// [`absolute`] for a plugin argument's library path and config path.
pub fn absolute_plugin_arg(s: &str) -> String {
    let cwd = std::env::current_dir().unwrap_or_else(|_| PathBuf::from("."));
    Experiment { plugin: Some(s.to_string()), ..Default::default() }.relative_to(&cwd).plugin.unwrap_or_default()
}

/// The provenance of a command that opened `plugins`.
pub fn provenance(plugins: &[&PluginLibrary]) -> Provenance {
    let mut seen = std::collections::BTreeSet::new();
    let plugins = plugins
        .iter()
        .filter(|p| seen.insert(p.path.clone()))
        .map(|p| PluginProvenance {
            name: p.manifest.name.clone(),
            version: p.manifest.version.clone(),
            abi_version: p.abi_version.clone(),
            path: p.path.display().to_string(),
            sha256: std::fs::read(&p.path)
                .map(|b| crate::checkpoint::sha256_hex(&b))
                .unwrap_or_else(|e| format!("unreadable: {e}")),
        })
        .collect();
    Provenance {
        host_version: env!("CARGO_PKG_VERSION").into(),
        git_commit: option_env!("DRMARL_GIT_COMMIT").unwrap_or("unknown").into(),
        plugin_api_version: plugin_api::ABI_VERSION.into(),
        sumo_version: sumo_version(),
        plugins,
    }
}

/// `sumo --version`'s version number (the binary beside the libsumo the host links).
pub fn sumo_version() -> String {
    static V: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    V.get_or_init(|| {
        let out = std::process::Command::new(libsumo::sumo_binary("sumo")).arg("--version").output();
        match out {
            Ok(o) => {
                let text = String::from_utf8_lossy(&o.stdout);
                // "Eclipse SUMO sumo 1.28.0" (older releases: "... Version 1.19.0").
                text.lines()
                    .next()
                    .and_then(|l| {
                        l.split_whitespace().find(|w| w.starts_with(|c: char| c.is_ascii_digit()) && w.contains('.'))
                    })
                    .map(String::from)
                    .unwrap_or_else(|| "unknown".into())
            }
            Err(e) => format!("unknown ({e})"),
        }
    })
    .clone()
}

/// Expands `--experiment FILE` in a `host` command line: the file's options are put right after
/// the subcommand, before everything typed (so what is typed wins, options given once take the
/// last value). Other command lines come back as they are.
pub fn expand_args(args: Vec<String>) -> Result<Vec<String>> {
    let Some(command) = args.get(1).filter(|c| COMMANDS.contains(&c.as_str())).cloned() else {
        return Ok(args);
    };
    let mut files = Vec::new();
    let mut i = 2;
    while i < args.len() {
        if args[i] == "--" {
            break;
        }
        if args[i] == "--experiment" {
            match args.get(i + 1) {
                Some(f) => files.push(f.clone()),
                None => return Ok(args), // clap says the value is missing
            }
            i += 1;
        } else if let Some(f) = args[i].strip_prefix("--experiment=") {
            files.push(f.to_string());
        }
        i += 1;
    }
    match files.as_slice() {
        [] => Ok(args),
        [file] => {
            let e = Experiment::read(Path::new(file))?;
            let expanded = e.to_args(&command).with_context(|| format!("experiment file {file}"))?;
            Ok(args[..2].iter().cloned().chain(expanded).chain(args[2..].iter().cloned()).collect())
        }
        _ => bail!("--experiment is given {} times; one command line takes one experiment file", files.len()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn paths_are_relative_to_the_file_and_names_stay_names() {
        let e: Experiment = toml::from_str(
            r#"
            plugin = "ppo@configs/ppo.toml"
            baselines = ["fixed-time", "mp=../libs/libmax_pressure.so"]
            network = "nets/city.net.xml"
            env_config = "/abs/env.toml"
            out = "out/x"
            "#,
        )
        .unwrap();
        let e = e.relative_to(Path::new("/exp"));
        assert_eq!(e.plugin.as_deref(), Some("ppo@/exp/configs/ppo.toml"));
        assert_eq!(e.baselines, s(&["fixed-time", "mp=/exp/../libs/libmax_pressure.so"]));
        assert_eq!(e.network.as_deref(), Some("/exp/nets/city.net.xml"));
        assert_eq!(e.env_config.as_deref(), Some("/abs/env.toml"));
        assert_eq!(e.out.as_deref(), Some("/exp/out/x"));
        let monaco = Experiment { network: Some("monaco".into()), ..Default::default() }.relative_to(Path::new("/exp"));
        assert_eq!(monaco.network.as_deref(), Some("monaco"));
    }

    #[test]
    fn a_job_file_in_the_current_folder_names_its_out_as_dot() {
        let e = Experiment { out: Some(".".into()), network: Some("./nets/../a.net.xml".into()), ..Default::default() };
        let e = e.relative_to(Path::new("."));
        assert_eq!(e.out.as_deref(), Some("."));
        assert_eq!(e.network.as_deref(), Some("nets/../a.net.xml"));
        let e = Experiment { out: Some("./x/.".into()), ..Default::default() }.relative_to(Path::new("/exp/."));
        assert_eq!(e.out.as_deref(), Some("/exp/x"));
    }

    #[test]
    fn options_of_another_command_are_refused_by_name() {
        let e =
            Experiment { plugin: Some("greedy".into()), ablation: Some("random-mixture".into()), ..Default::default() };
        let err = format!("{:#}", e.to_args("eval").unwrap_err());
        assert!(err.contains("`ablation` is not an option of `host eval`"), "{err}");
        let e = Experiment { command: Some("compare".into()), ..Default::default() };
        let err = format!("{:#}", e.to_args("run").unwrap_err());
        assert!(err.contains("experiment for `host compare`"), "{err}");
        let e = Experiment { plugins: s(&["a", "b"]), ..Default::default() };
        assert!(e.to_args("run").is_err());
        assert_eq!(e.to_args("compare").unwrap(), s(&["--plugin", "a", "--plugin", "b"]));
        let e = Experiment { plugins: s(&["a", "b", "c"]), pairs: s(&["b,c"]), ..Default::default() };
        assert_eq!(
            e.to_args("compare").unwrap(),
            s(&["--plugin", "a", "--plugin", "b", "--plugin", "c", "--pair", "b,c"])
        );
        let e = Experiment { plugin: Some("a".into()), pairs: s(&["a,b"]), ..Default::default() };
        let err = format!("{:#}", e.to_args("run").unwrap_err());
        assert!(err.contains("`pairs` is not an option of `host run`"), "{err}");
    }

    #[test]
    fn unknown_fields_are_refused() {
        let err = toml::from_str::<Experiment>("plugn = \"ppo\"").unwrap_err().to_string();
        assert!(err.contains("unknown field `plugn`"), "{err}");
    }

    #[test]
    fn the_file_goes_before_what_is_typed() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("e.toml");
        std::fs::write(&f, "plugin = \"greedy\"\nseed = 3\nbudget = \"smoke\"\nco2 = true\n").unwrap();
        let f = f.display().to_string();
        let args = expand_args(s(&["host", "eval", "--experiment", &f, "--seed", "9"])).unwrap();
        assert_eq!(
            args,
            s(&[
                "host",
                "eval",
                "--plugin",
                "greedy",
                "--budget",
                "smoke",
                "--seed",
                "3",
                "--co2",
                "--experiment",
                &f,
                "--seed",
                "9"
            ])
        );
        // Other commands and lines without the option are left alone.
        let plain = s(&["host", "plugins", "--experiment", "x"]);
        assert_eq!(expand_args(plain.clone()).unwrap(), plain);
        let twice = s(&["host", "run", "--experiment", &f, &format!("--experiment={f}")]);
        assert!(format!("{:#}", expand_args(twice).unwrap_err()).contains("given 2 times"));
    }

    #[test]
    fn a_record_reads_back_as_the_same_command() {
        let dir = tempfile::tempdir().unwrap();
        let e = Experiment {
            command: Some("run".into()),
            plugin: Some("/lib/libppo.so@/c/ppo.toml".into()),
            seed: Some(7),
            network: Some("grid5x5".into()),
            provenance: Some(Provenance { git_commit: "abc".into(), ..Default::default() }),
            ..Default::default()
        };
        e.record(dir.path()).unwrap();
        let back = Experiment::read(&dir.path().join(RECORD)).unwrap();
        // The record's `out = "."` is its own folder, without a trailing `/.`.
        assert_eq!(back.out.as_deref(), Some(dir.path().display().to_string().as_str()));
        assert_eq!(back.plugin, e.plugin);
        assert_eq!(back.provenance, e.provenance);
        assert_eq!(back.to_args("run").unwrap()[..2], s(&["--plugin", "/lib/libppo.so@/c/ppo.toml"]));
    }
}
