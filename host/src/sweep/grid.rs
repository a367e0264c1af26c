//! The `[grid]` of a sweep file: its axes, and one job's experiment from one value per axis
//! (experiment fields set in the `[experiment]` table, config fields written into a copy of
//! the config file they change).
use anyhow::{anyhow, bail, Context, Result};
use serde::Deserialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::plan::{Job, CONFIG_PREFIXES, MAX_JOBS};
use crate::experiment::Experiment;

pub(super) struct Axis {
    pub key: String,
    pub values: Vec<toml::Value>,
}

pub(super) fn axes(grid: &toml::Table) -> Result<Vec<Axis>> {
    if grid.is_empty() {
        bail!("[grid] is empty: give at least one axis, e.g. seed = [1, 2, 3]");
    }
    let fields = experiment_fields();
    let mut out = Vec::new();
    for (key, v) in grid {
        let is_config = CONFIG_PREFIXES.iter().any(|p| key.starts_with(p) && key.len() > p.len());
        if !is_config && !fields.contains(&key.as_str()) {
            bail!(
                "grid.{key}: not a field of an experiment (one of {}) nor a config field (plugin_config.X, env_config.X, estimator_config.X)",
                fields.join(", ")
            );
        }
        if ["out", "command", "provenance"].contains(&key.as_str()) {
            bail!("grid.{key} cannot vary within a sweep");
        }
        let values = match (key.as_str(), v) {
            ("seed", toml::Value::Table(t)) => seed_range(t)?,
            (_, toml::Value::Array(a)) => a.clone(),
            _ => bail!("grid.{key} must be a list of values"),
        };
        if values.is_empty() {
            bail!("grid.{key} is empty: an axis needs at least one value");
        }
        let mut distinct = BTreeSet::new();
        for v in &values {
            if !distinct.insert(v.to_string()) {
                bail!("grid.{key} lists {v} twice");
            }
        }
        if key == "seed" {
            for v in &values {
                match v.as_integer() {
                    Some(s) if s >= 0 => {}
                    _ => bail!("grid.seed: {v} is not a seed (an integer from 0 to {})", i64::MAX),
                }
            }
        }
        out.push(Axis { key: key.clone(), values });
    }
    Ok(out)
}

/// `seed = { first = 1, count = 5 }`.
fn seed_range(t: &toml::Table) -> Result<Vec<toml::Value>> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Range {
        first: i64,
        count: i64,
    }
    let r: Range =
        t.clone().try_into().map_err(|e| anyhow!("grid.seed: {e} (a list, or {{ first = 1, count = 5 }})"))?;
    if r.first < 0 {
        bail!("grid.seed.first = {} must be at least 0", r.first);
    }
    if r.count < 1 || r.count as usize > MAX_JOBS {
        bail!("grid.seed.count = {} must be in 1..={MAX_JOBS}", r.count);
    }
    let last = r.first.checked_add(r.count - 1).ok_or_else(|| {
        anyhow!("grid.seed: {} seeds from {} overflow (the largest seed is {})", r.count, r.first, i64::MAX)
    })?;
    Ok((r.first..=last).map(toml::Value::Integer).collect())
}

/// The fields of an experiment file (a test checks them against [`Experiment`]'s own).
fn experiment_fields() -> Vec<&'static str> {
    vec![
        "command",
        "plugin",
        "plugins",
        "checkpoint",
        "checkpoints",
        "pairs",
        "baselines",
        "ablation",
        "attack",
        "estimator",
        "estimator_config",
        "envs",
        "step_timeout",
        "budget",
        "rollouts",
        "horizon",
        "co2",
        "workers",
        "worker_timeout",
        "network",
        "demand_dir",
        "env_config",
        "seed",
        "out",
        "provenance",
    ]
}

pub(super) fn expand_job(
    base: &toml::Table,
    axes: &[Axis],
    pick: &[usize],
    base_dir: &Path,
    out: &Path,
    command: &str,
) -> Result<Job> {
    let mut table = base.clone();
    let mut values = Vec::new();
    let mut name_parts = Vec::new();
    // Experiment fields first: a config axis edits the config of the job's plugin.
    for (a, &i) in axes.iter().zip(pick) {
        let v = &a.values[i];
        values.push((a.key.clone(), display_value(v)));
        name_parts.push(name_part(&a.key, v));
        if CONFIG_PREFIXES.iter().any(|p| a.key.starts_with(p)) {
            continue;
        }
        if a.key == "ablation" && v.as_str() == Some("none") {
            table.remove("ablation");
        } else {
            table.insert(a.key.clone(), v.clone());
        }
    }
    let label = values.iter().map(|(k, v)| format!("{k} = {v}")).collect::<Vec<_>>().join(", ");
    let experiment: Experiment = table.try_into().map_err(|e| anyhow!("the job with {label}: {e}"))?;
    let mut experiment = experiment.relative_to(base_dir);
    let mut configs = Vec::new();
    // Config axes, grouped by the file they change.
    for prefix in CONFIG_PREFIXES {
        let edits: Vec<(&str, &toml::Value)> =
            axes.iter().zip(pick).filter_map(|(a, &i)| a.key.strip_prefix(prefix).map(|k| (k, &a.values[i]))).collect();
        if edits.is_empty() {
            continue;
        }
        let kind = prefix.trim_end_matches('.');
        let (path, text) =
            edited_config(&mut experiment, kind, &edits, out).with_context(|| format!("the job with {label}"))?;
        configs.push((path, text));
    }
    experiment.to_args(command).with_context(|| format!("the job with {label}"))?;
    let name = name_parts.join("_");
    Ok(Job { dir: out.join("jobs").join(&name), name, values, experiment, configs })
}

/// Applies `edits` (dotted key, value) to the config file of `kind` the experiment names (or an
/// empty one), points the experiment at the edited copy, and returns it. The copy's name is its
/// content's hash, so jobs with the same config share one file (and one configuration in the
/// aggregate).
fn edited_config(
    e: &mut Experiment,
    kind: &str,
    edits: &[(&str, &toml::Value)],
    out: &Path,
) -> Result<(PathBuf, String)> {
    let source: Option<String> = match kind {
        "plugin_config" => {
            let arg =
                e.plugin.as_deref().ok_or_else(|| anyhow!("plugin_config.* needs `plugin` (a `run` or `eval`)"))?;
            crate::plugin::parse_plugin_arg(arg).config_path.map(|p| p.display().to_string())
        }
        "env_config" => e.env_config.clone(),
        _ => e.estimator_config.clone(),
    };
    let mut table: toml::Table = match &source {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {p} ({kind})"))?;
            toml::from_str(&text).with_context(|| format!("{p} ({kind})"))?
        }
        None => toml::Table::new(),
    };
    for (key, v) in edits {
        set_dotted(&mut table, key, (*v).clone()).with_context(|| format!("{kind}.{key}"))?;
    }
    let text = toml::to_string(&table)?;
    let path = out.join("configs").join(format!("{kind}-{:016x}.toml", fnv1a(text.as_bytes())));
    let p = path.display().to_string();
    match kind {
        "plugin_config" => {
            let a = crate::plugin::parse_plugin_arg(e.plugin.as_deref().unwrap_or_default());
            let label = a.label.map(|l| format!("{l}=")).unwrap_or_default();
            e.plugin = Some(format!("{label}{}@{p}", a.target));
        }
        "env_config" => e.env_config = Some(p),
        _ => e.estimator_config = Some(p),
    }
    Ok((path, text))
}

fn set_dotted(table: &mut toml::Table, key: &str, v: toml::Value) -> Result<()> {
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().filter(|l| !l.is_empty()).ok_or_else(|| anyhow!("an empty field name"))?;
    let mut t = table;
    for p in parts {
        let entry = t.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry.as_table_mut().ok_or_else(|| anyhow!("`{p}` is a value, not a table"))?;
    }
    t.insert(last.to_string(), v);
    Ok(())
}

/// A stable 64-bit hash (FNV-1a) for file names.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3))
}

fn display_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A piece of a job's folder name: a plugin or network by its name or file stem, a seed as
/// `seed3`, anything else as `field-value`.
fn name_part(key: &str, v: &toml::Value) -> String {
    let text = display_value(v);
    let stem = |s: &str| -> String {
        let a = crate::plugin::parse_plugin_arg(s);
        let target = a.label.unwrap_or(a.target);
        let file = Path::new(&target).file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or(target);
        let file =
            file.trim_end_matches(".gz").trim_end_matches(".xml").trim_end_matches(".net").trim_end_matches(".so");
        file.strip_prefix("lib").unwrap_or(file).to_string()
    };
    let raw = match key {
        "plugin" | "network" | "estimator" => stem(&text),
        "seed" => format!("seed{text}"),
        "ablation" if text == "none" => "no-ablation".into(),
        "ablation" => text.clone(),
        _ => {
            let field = key.rsplit('.').next().unwrap_or(key);
            format!("{field}-{text}")
        }
    };
    let clean: String =
        raw.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.+".contains(c) { c } else { '-' }).collect();
    let clean = clean.trim_matches('-').to_string();
    if clean.is_empty() {
        format!("{key}-{:08x}", fnv1a(text.as_bytes()) as u32)
    } else {
        clean
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_field_list_is_the_experiments() {
        let full = Experiment {
            command: Some("run".into()),
            plugin: Some("p".into()),
            plugins: vec!["p".into()],
            checkpoint: Some("c".into()),
            checkpoints: vec!["c".into()],
            pairs: vec!["a,b".into()],
            baselines: vec!["b".into()],
            ablation: Some("a".into()),
            attack: Some(true),
            estimator: Some("e".into()),
            estimator_config: Some("e".into()),
            envs: Some(1),
            step_timeout: Some(1),
            budget: Some("b".into()),
            rollouts: Some(1),
            horizon: Some(600),
            co2: Some(true),
            workers: Some(1),
            worker_timeout: Some(1),
            network: Some("n".into()),
            demand_dir: Some("d".into()),
            env_config: Some("e".into()),
            seed: Some(1),
            out: Some("o".into()),
            provenance: Some(Default::default()),
        };
        let table: toml::Table = toml::from_str(&full.to_toml().unwrap()).unwrap();
        let keys: BTreeSet<&str> = table.keys().map(|k| k.as_str()).collect();
        assert_eq!(keys, experiment_fields().into_iter().collect::<BTreeSet<_>>());
    }

    #[test]
    fn names_are_file_stems_and_safe() {
        assert_eq!(name_part("plugin", &toml::Value::String("mp=../x/libmax_pressure.so@c.toml".into())), "mp");
        assert_eq!(name_part("plugin", &toml::Value::String("../x/libmax_pressure.so".into())), "max_pressure");
        assert_eq!(name_part("network", &toml::Value::String("nets/city.net.xml.gz".into())), "city");
        assert_eq!(name_part("budget", &toml::Value::String("a b/c".into())), "budget-a-b-c");
    }
}
