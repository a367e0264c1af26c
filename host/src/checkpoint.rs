//! Checkpoint folders: writing them atomically, finding the newest, loading one into a
//! controller.
//!
//! ```text
//! checkpoints/ep000010/      controller.bin (the plugin's bytes) and/or backbone.bin + estimator.json, state.json
//! checkpoints/latest         the name of the newest complete checkpoint
//! ```
//! A checkpoint is written into a temporary folder and renamed, then `latest` is replaced
//! atomically, so an interruption at any moment leaves the previous checkpoint usable.
//! `state.json` records the SHA-256 of every other file of the folder; loading verifies them,
//! so a damaged file is an error, not silently different parameters. (Checkpoints of earlier
//! releases have no checksums and load unverified.)
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::plugin::Controller;

/// A checkpoint's bookkeeping (`state.json`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CheckpointState {
    pub plugin: String,
    pub network: String,
    /// The phase's name (`baseline` for Phase I).
    pub phase: String,
    pub seed: u64,
    /// Episodes completed.
    pub episode: u64,
    /// Decisions completed.
    pub steps: u64,
    /// SHA-256 (hex) of every other file of the checkpoint folder, by file name.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub files: std::collections::BTreeMap<String, String>,
}

pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Checks every file `state.json` lists against its recorded checksum.
pub fn verify(dir: &Path) -> Result<()> {
    let state = read_state(dir)?;
    for (name, want) in &state.files {
        let p = dir.join(name);
        let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
        let got = sha256_hex(&bytes);
        if &got != want {
            bail!("{} is damaged: its SHA-256 is {got}, the checkpoint recorded {want}", p.display());
        }
    }
    Ok(())
}

/// Writes `text` through a temporary file and a rename.
pub fn write_text(path: &Path, text: &str) -> Result<()> {
    networks::write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

/// Writes a checkpoint folder `dir/checkpoints/epNNNNNN`: `write` fills a temporary folder, then
/// `state.json` is added, the folder renamed into place and `latest` pointed at it. Keeps the
/// newest `keep`.
pub fn save(
    dir: &Path,
    state: &CheckpointState,
    keep: usize,
    write: impl FnOnce(&Path) -> Result<()>,
) -> Result<PathBuf> {
    let root = dir.join("checkpoints");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let name = format!("ep{:06}", state.episode);
    // Temporary folders an interrupted run left behind (the folder lock keeps the writer alone).
    for e in std::fs::read_dir(&root)?.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with(".ep") && n.contains(".tmp") {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
    let tmp = root.join(format!(".{name}.tmp{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    write(&tmp)?;
    let mut state = state.clone();
    state.files.clear();
    let mut names: Vec<PathBuf> =
        std::fs::read_dir(&tmp)?.flatten().map(|e| e.path()).filter(|p| p.is_file()).collect();
    names.sort();
    for p in names {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
        state.files.insert(name, sha256_hex(&bytes));
    }
    write_text(&tmp.join("state.json"), &serde_json::to_string_pretty(&state)?)?;
    let final_dir = root.join(&name);
    let _ = std::fs::remove_dir_all(&final_dir);
    std::fs::rename(&tmp, &final_dir).with_context(|| format!("moving the checkpoint into {}", final_dir.display()))?;
    write_text(&root.join("latest"), &name)?;
    let mut all: Vec<PathBuf> = std::fs::read_dir(&root)?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("ep")))
        .collect();
    all.sort();
    while all.len() > keep {
        let old = all.remove(0);
        let _ = std::fs::remove_dir_all(old);
    }
    Ok(final_dir)
}

/// Writes the controller's bytes as `controller.bin` into a checkpoint folder being filled.
pub fn write_controller(tmp: &Path, controller: &Controller) -> Result<()> {
    let bytes = controller.save().with_context(|| format!("saving the state of `{}`", controller.name()))?;
    networks::write_atomic(&tmp.join("controller.bin"), &bytes).context("writing controller.bin")
}

/// Whether `name` is a checkpoint folder's name, `ep` and six digits (so `latest` cannot point
/// outside `checkpoints/`).
fn is_checkpoint_name(name: &str) -> bool {
    name.len() == 8 && name.starts_with("ep") && name[2..].bytes().all(|b| b.is_ascii_digit())
}

/// The newest checkpoint folder of a run folder, if any (`checkpoints/latest`).
pub fn latest(dir: &Path) -> Option<PathBuf> {
    let name = std::fs::read_to_string(dir.join("checkpoints/latest")).ok()?;
    let name = name.trim();
    if !is_checkpoint_name(name) {
        return None;
    }
    let d = dir.join("checkpoints").join(name);
    d.join("state.json").is_file().then_some(d)
}

/// Resolves a controller checkpoint: a run folder (its `checkpoints/latest`) or one checkpoint.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.join("controller.bin").exists() {
        return Ok(path.to_path_buf());
    }
    let latest = path.join("checkpoints/latest");
    let name = std::fs::read_to_string(&latest).with_context(|| {
        format!(
            "{} is neither a checkpoint (no controller.bin) nor a training folder (no checkpoints/latest)",
            path.display()
        )
    })?;
    let name = name.trim();
    if !is_checkpoint_name(name) {
        bail!("{} names {name:?}, which is not a checkpoint (epNNNNNN)", latest.display());
    }
    let dir = path.join("checkpoints").join(name);
    if !dir.join("controller.bin").exists() {
        bail!("{} names {}, which has no controller.bin", latest.display(), dir.display());
    }
    Ok(dir)
}

/// Reads a checkpoint's bookkeeping.
pub fn read_state(dir: &Path) -> Result<CheckpointState> {
    let p = dir.join("state.json");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
}

/// Loads a checkpoint into `controller`, after checking it belongs to this plugin and network
/// and that its files are intact.
pub fn load_into(controller: &mut Controller, dir: &Path, network: &str) -> Result<CheckpointState> {
    verify(dir)?;
    let state = read_state(dir)?;
    if state.plugin != controller.name() {
        bail!("checkpoint {} is of plugin `{}`, not `{}`", dir.display(), state.plugin, controller.name());
    }
    if state.network != network {
        bail!("checkpoint {} was trained on network {}, not {}", dir.display(), state.network, network);
    }
    let bytes = std::fs::read(dir.join("controller.bin"))
        .with_context(|| format!("reading {}/controller.bin", dir.display()))?;
    controller.load(&bytes).with_context(|| format!("loading {} into `{}`", dir.display(), controller.name()))?;
    Ok(state)
}
