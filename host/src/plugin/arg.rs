//! `--plugin [LABEL=]NAME_OR_PATH[@CONFIG.toml]`: taken apart, then opened once per command.
use anyhow::{Context, Result};
use std::path::PathBuf;

use super::PluginLibrary;

/// A `--plugin` argument taken apart.
#[derive(Debug, Clone, PartialEq)]
pub struct PluginArg {
    pub label: Option<String>,
    pub target: String,
    pub config_path: Option<PathBuf>,
}

pub fn parse_plugin_arg(s: &str) -> PluginArg {
    let (label, rest) = match s.split_once('=') {
        Some((l, r)) if !l.contains('/') && !l.is_empty() => (Some(l.to_string()), r),
        _ => (None, s),
    };
    let (target, config_path) = match rest.rsplit_once('@') {
        Some((t, c)) if !t.is_empty() && !c.is_empty() => (t.to_string(), Some(PathBuf::from(c))),
        _ => (rest.to_string(), None),
    };
    PluginArg { label, target, config_path }
}

/// A plugin library opened for a command, with the config text its argument named.
#[derive(Debug, Clone)]
pub struct LoadedPlugin {
    /// The argument as given.
    pub arg: String,
    pub label: Option<String>,
    pub lib: PluginLibrary,
    /// The text of `@CONFIG.toml`, when given.
    pub config: Option<String>,
}

impl LoadedPlugin {
    /// Parses, resolves and opens `--plugin ARG`, and reads its config file.
    pub fn open(arg: &str) -> Result<LoadedPlugin> {
        let a = parse_plugin_arg(arg);
        let lib = PluginLibrary::find(&a.target)?;
        let config = match &a.config_path {
            Some(p) => Some(
                std::fs::read_to_string(p)
                    .with_context(|| format!("reading config {} (of --plugin {arg})", p.display()))?,
            ),
            None => None,
        };
        Ok(LoadedPlugin { arg: arg.to_string(), label: a.label, lib, config })
    }

    /// The plugin's name from its manifest.
    pub fn name(&self) -> &str {
        self.lib.name()
    }

    /// The label given before `=`, else the plugin's name.
    pub fn label(&self) -> String {
        self.label.clone().unwrap_or_else(|| self.name().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_come_apart_into_label_target_and_config() {
        let a = parse_plugin_arg("mp10=max-pressure@cfg/mp.toml");
        assert_eq!(a.label.as_deref(), Some("mp10"));
        assert_eq!(a.target, "max-pressure");
        assert_eq!(a.config_path, Some(PathBuf::from("cfg/mp.toml")));
        let b = parse_plugin_arg("./dir=x/libmine.so");
        assert_eq!((b.label, b.target.as_str()), (None, "./dir=x/libmine.so"));
        assert_eq!(parse_plugin_arg("ppo@").target, "ppo@");
    }
}
