//! Helpers shared by the integration tests in `tests/`.
use std::path::{Path, PathBuf};

/// `../shared` beside the checkout, where the authors' reference data lives, if present.
pub fn shared_dir() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared");
    p.canonicalize().ok().filter(|p| p.join("data").is_dir())
}

/// A file under `../shared/data`, or `None` (and a visible note) when it is absent.
pub fn shared_data(rel: &str) -> Option<PathBuf> {
    let p = shared_dir().map(|d| d.join("data").join(rel)).filter(|p| p.exists());
    if p.is_none() {
        eprintln!("SKIPPED: ../shared/data/{rel} is not present");
    }
    p
}

/// The cargo target profile folder holding the host binary and the plugin libraries.
pub fn target_dir() -> PathBuf {
    // Test executables live in target/<profile>/deps/.
    let exe = std::env::current_exe().unwrap_or_default();
    exe.parent().and_then(Path::parent).map(Path::to_path_buf).unwrap_or_default()
}
