//! The commands of the `host` binary; each returns `anyhow::Result` and main prints the error.
pub mod evaluate;
pub mod networks;
pub mod phases;
pub mod plugins;
pub mod train;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

use host::plugin::PluginLibrary;

/// A `--plugin [LABEL=]NAME_OR_PATH[@CONFIG.toml]` argument taken apart.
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

impl PluginArg {
    /// Opens the library and reads the config file, if any.
    pub fn open(&self) -> Result<(PluginLibrary, Option<String>)> {
        let lib = PluginLibrary::find(&self.target)?;
        let config = match &self.config_path {
            Some(p) => Some(std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?),
            None => None,
        };
        Ok((lib, config))
    }
}

/// A progress bar over `total` decisions, labelled `prefix`.
pub fn progress(total: u64, prefix: &str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>14} [{bar:30}] {percent:>3}% {msg} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(prefix.to_string());
    bar
}
