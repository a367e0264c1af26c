//! Turning `--network` into a scenario.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use networks::{BuildContext, Scenario};

/// Cache of generated networks: `$DRMARL_CACHE/networks`, default `~/.cache/drmarl/networks`.
pub fn cache_dir() -> PathBuf {
    let base = std::env::var_os("DRMARL_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/drmarl")))
        .unwrap_or_else(|| std::env::temp_dir().join("drmarl"));
    base.join("networks")
}

pub fn build_context() -> BuildContext {
    BuildContext { cache_dir: cache_dir(), netconvert: libsumo::sumo_binary("netconvert") }
}

/// A built-in network by name, with its demand groups optionally replaced from `demand_dir`.
pub fn load(network: &str, demand_dir: Option<&Path>) -> Result<Scenario> {
    load_with(network, demand_dir, None)
}

/// [`load`], then the environment overrides of an `--env-config` file.
pub fn load_with(network: &str, demand_dir: Option<&Path>, env_config: Option<&Path>) -> Result<Scenario> {
    let mut s = load_plain(network, demand_dir)?;
    if let Some(p) = env_config {
        let text = std::fs::read_to_string(p).with_context(|| format!("reading --env-config {}", p.display()))?;
        s.apply_env_config(&text).map_err(|e| anyhow::anyhow!("--env-config {}: {e}", p.display()))?;
    }
    Ok(s)
}

fn load_plain(network: &str, demand_dir: Option<&Path>) -> Result<Scenario> {
    let ctx = build_context();
    if networks::builtin_networks().iter().all(|e| e.name != network) && network.ends_with(".xml") {
        bail!(
            "{network}: importing SUMO network files is not supported yet; built-in networks: {}",
            networks::builtin_networks().iter().map(|e| e.name).collect::<Vec<_>>().join(", ")
        );
    }
    let mut scenario = networks::build_builtin(network, &ctx).with_context(|| format!("building network {network}"))?;
    if let Some(dir) = demand_dir {
        scenario.load_demand_dir(dir)?;
    }
    Ok(scenario)
}
