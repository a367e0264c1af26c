//! Turning `--network` into a scenario: a built-in name (`grid5x5`, `monaco`), the path of any
//! SUMO `.net.xml` file, which is imported (networks::import), or of a `.sumocfg`, whose network
//! is imported and whose demand is one more group.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use networks::import::ImportConfig;
use networks::{BuildContext, Scenario};

fn drmarl_home() -> PathBuf {
    std::env::var_os("DRMARL_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/drmarl")))
        .unwrap_or_else(|| std::env::temp_dir().join("drmarl"))
}

/// Cache of generated networks: `$DRMARL_CACHE/networks`, default `~/.cache/drmarl/networks`.
pub fn cache_dir() -> PathBuf {
    drmarl_home().join("networks")
}

/// Downloaded data (Monaco in `monaco/`): `$DRMARL_DATA_DIR`, default `~/.cache/drmarl/data`.
pub fn data_dir() -> PathBuf {
    std::env::var_os("DRMARL_DATA_DIR").map(PathBuf::from).unwrap_or_else(|| drmarl_home().join("data"))
}

pub fn build_context() -> BuildContext {
    BuildContext { cache_dir: cache_dir(), netconvert: libsumo::sumo_binary("netconvert"), data_dir: data_dir() }
}

/// A network by name or file, with its demand groups optionally replaced from `demand_dir`.
pub fn load(network: &str, demand_dir: Option<&Path>) -> Result<Scenario> {
    load_with(network, demand_dir, None)
}

/// Prints a line about a loaded network once per process: `host run` loads its network for
/// every phase and evaluation, and the same notes five times over hide the rest of its output.
fn say_once(line: String) {
    static SAID: std::sync::Mutex<std::collections::BTreeSet<String>> =
        std::sync::Mutex::new(std::collections::BTreeSet::new());
    let mut said = SAID.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if !said.contains(&line) {
        eprintln!("{line}");
        said.insert(line);
    }
}

/// Whether `--network` names a file to import rather than a built-in network.
pub fn is_file(network: &str) -> bool {
    network.ends_with(".xml") || network.ends_with(".xml.gz") || network.ends_with(".sumocfg") || network.contains('/')
}

/// [`load`], then the overrides of an `--env-config` file: `[observation]` and `[reward]` for
/// every network, `[import]` (neighbour rule, demand generation) for imported files.
pub fn load_with(network: &str, demand_dir: Option<&Path>, env_config: Option<&Path>) -> Result<Scenario> {
    let text = read_env_config(env_config)?;
    let origin = env_config.map(|p| format!("--env-config {}", p.display())).unwrap_or_default();
    load_text(network, demand_dir, &text, &origin)
}

/// The text of `--env-config`, empty without one.
pub fn read_env_config(env_config: Option<&Path>) -> Result<String> {
    match env_config {
        Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading --env-config {}", p.display())),
        None => Ok(String::new()),
    }
}

/// [`load_with`] from the config's text (a run's recorded `env_config`, say); `origin` names
/// where the text came from in errors.
pub fn load_text(network: &str, demand_dir: Option<&Path>, env_text: &str, origin: &str) -> Result<Scenario> {
    let origin = if origin.is_empty() { "environment config" } else { origin };
    let mut rest = None;
    let mut import = ImportConfig::default();
    if !env_text.trim().is_empty() {
        let mut table: toml::Table = toml::from_str(env_text).map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
        rest = Some(match table.remove("import") {
            Some(v) => {
                if !is_file(network) {
                    bail!("{origin}: [import] applies to imported .net.xml files, not to the built-in {network}");
                }
                import =
                    v.try_into().map_err(|e: toml::de::Error| anyhow::anyhow!("{origin} [import]: {}", e.message()))?;
                toml::to_string(&table)?
            }
            // Without [import] the text goes on as written, so errors quote the user's own lines.
            None => env_text.to_string(),
        });
    }
    let mut s = load_plain(network, demand_dir, &import)?;
    if let Some(text) = rest {
        s.apply_env_config(&text).map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
    }
    Ok(s)
}

fn load_plain(network: &str, demand_dir: Option<&Path>, import: &ImportConfig) -> Result<Scenario> {
    let mut scenario = if networks::builtin_networks().iter().any(|e| e.name == network) || !is_file(network) {
        networks::build_builtin(network, &build_context()).with_context(|| format!("building network {network}"))?
    } else {
        let path = Path::new(network);
        if !path.exists() {
            bail!("{network} does not exist");
        }
        if network.ends_with(".sumocfg") {
            networks::import::config_scenario(path, import, demand_dir.is_none(), &cache_dir().join("programs"))
                .with_context(|| format!("importing the network and demand of {network}"))?
        } else {
            networks::import::scenario(path, import, demand_dir.is_none())
                .with_context(|| format!("importing {network}"))?
        }
    };
    if let Some(dir) = demand_dir {
        scenario.load_demand_dir(dir)?;
    }
    for f in scenario.signal_programs.iter().flat_map(|p| &p.wauts) {
        say_once(format!(
            "warning: {network}: the <WAUT> program switches of {} are not loaded (the host sets the agents' \
             states; the lights that are no agents run the program loaded last)",
            f.display()
        ));
    }
    for note in &scenario.import_notes {
        say_once(format!("note: {network}: {note}"));
    }
    for (name, why) in &scenario.dropped_groups {
        say_once(format!("warning: {network}: demand group {name} left out: {why}"));
    }
    for (name, what) in &scenario.demand_left_out {
        say_once(format!("warning: demand group {name}: {what}"));
    }
    Ok(scenario)
}
