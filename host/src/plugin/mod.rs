//! Finding, loading and calling plugin libraries.
//!
//! A library is opened with `lib_header_from_path(..)?.init_root_module::<PluginModule_Ref>()`:
//! abi_stable checks the plugin-api version and the layout of the root module before anything
//! from the library runs. `RootModule::load_from_file` is not used because it caches one module
//! per type and would hand back the first plugin for every later path. Libraries are never
//! unloaded.
use abi_stable::library::{lib_header_from_path, LibraryError, RootModuleError};
use abi_stable::std_types::RResult;
use abi_stable::StableAbi;
use plugin_api::{BackboneSpec, EnvSpec, Manifest, PluginError, PluginKind, PluginModule_Ref};
use std::path::{Path, PathBuf};

mod arg;
pub mod elf;
mod handles;

pub use arg::{parse_plugin_arg, LoadedPlugin, PluginArg};
pub use handles::{Backbone, Controller};

/// Why a plugin could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("plugin {name:?} not found; looked for {}", .tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    NotFound { name: String, tried: Vec<PathBuf> },
    #[error("plugin {0}: is a folder, not a plugin library (give the lib….so file, or a plugin name)")]
    Folder(PathBuf),
    #[error("the plugin name is empty (give a name such as `fixed-time`, or a library path)")]
    Empty,
    #[error("{path}: cannot be opened as a shared library: {message}")]
    Open { path: PathBuf, message: String },
    #[error("{path}: not a drmarl plugin (it exports no abi_stable root module)")]
    NotAPlugin { path: PathBuf },
    #[error(
        "{path}: built against plugin-api {plugin}, but this host speaks plugin-api {host}; rebuild the plugin against plugin-api {host}"
    )]
    Version { path: PathBuf, plugin: String, host: String },
    #[error("{path}: its types do not match this host's plugin-api {host} (same version, different layout): {detail}")]
    Layout { path: PathBuf, host: String, detail: String },
    #[error("{path}: the plugin failed while initialising: {message}")]
    Init { path: PathBuf, message: String },
    #[error(
        "{path}: built with panic = \"abort\": a panic in it would end the host at once, without its message or \
         the run's last progress; rebuild it with the default panic = \"unwind\" (remove `panic = \"abort\"` from \
         the [profile] sections of its Cargo.toml and `-C panic=abort` from RUSTFLAGS)"
    )]
    AbortsOnPanic { path: PathBuf },
    #[error("{path}: reading the manifest failed: {cause}")]
    Manifest { path: PathBuf, cause: PluginError },
    #[error("{path}: a plugin of a role this host does not know (built against a newer plugin-api?)")]
    UnknownKind { path: PathBuf },
    #[error("{path}: `{name}` is a {kind} plugin, not a controller")]
    NotAController { path: PathBuf, name: String, kind: String },
    #[error("{path}: `{name}` is a {kind} plugin, not an estimator backbone (try --estimator cnn or gcn)")]
    NotABackbone { path: PathBuf, name: String, kind: String },
}

/// Where `--plugin NAME` is looked for when it is not a path: the host's own folder (cargo puts
/// plugin libraries beside the binary), its `deps/` parent if run from there, and the folders in
/// `DRMARL_PLUGIN_PATH`.
pub fn search_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(paths) = std::env::var_os("DRMARL_PLUGIN_PATH") {
        dirs.extend(std::env::split_paths(&paths));
    }
    if let Some(dir) = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_path_buf)) {
        if dir.ends_with("deps") {
            if let Some(up) = dir.parent() {
                dirs.push(up.to_path_buf());
            }
        }
        dirs.push(dir);
    }
    dirs
}

/// File name of a plugin library: `fixed-time` → `libfixed_time.so`.
pub fn library_file_name(name: &str) -> String {
    format!("{}{}{}", std::env::consts::DLL_PREFIX, name.replace('-', "_"), std::env::consts::DLL_SUFFIX)
}

/// Whether `--plugin X` names a library file rather than a plugin: it has a slash or ends in
/// the library suffix. A bare name is always a plugin name, whatever the current folder holds.
pub fn is_path(name_or_path: &str) -> bool {
    name_or_path.contains(std::path::MAIN_SEPARATOR) || name_or_path.ends_with(std::env::consts::DLL_SUFFIX)
}

/// Resolves `--plugin` to a file: a path as given, else a plugin name in the search folders.
pub fn resolve(name_or_path: &str) -> Result<PathBuf, LoadError> {
    let p = Path::new(name_or_path);
    if name_or_path.trim().is_empty() {
        return Err(LoadError::Empty);
    }
    if is_path(name_or_path) {
        if p.is_file() {
            return Ok(p.to_path_buf());
        }
        if p.is_dir() {
            return Err(LoadError::Folder(p.to_path_buf()));
        }
        return Err(LoadError::NotFound { name: name_or_path.into(), tried: vec![p.to_path_buf()] });
    }
    let file = library_file_name(name_or_path);
    let tried: Vec<PathBuf> = search_dirs().into_iter().map(|d| d.join(&file)).collect();
    tried.iter().find(|p| p.exists()).cloned().ok_or_else(|| LoadError::NotFound { name: name_or_path.into(), tried })
}

/// Whether a plugin built against plugin-api `plugin` may load into a host speaking `host`:
/// same major, and for 0.x also the same minor (cargo's semver rules for breaking changes).
pub fn abi_compatible(host: &str, plugin: &str) -> bool {
    let parse = |v: &str| -> Option<(u64, u64)> {
        let mut it = v.split('.');
        Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
    };
    match (parse(host), parse(plugin)) {
        (Some((hm, hn)), Some((pm, pn))) => hm == pm && (hm != 0 || hn == pn),
        _ => false,
    }
}

/// Whether a library of ABI version `plugin` is an earlier patch of the host's `host` (same
/// major and minor, lower patch).
pub fn earlier_patch(host: &str, plugin: &str) -> bool {
    let parse = |v: &str| -> Option<(u64, u64, u64)> {
        let mut it = v.split('.');
        Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?, it.next()?.parse().ok()?))
    };
    match (parse(host), parse(plugin)) {
        (Some((hm, hn, hp)), Some((pm, pn, pp))) => hm == pm && hn == pn && pp < hp,
        _ => false,
    }
}

/// The first lines of abi_stable's (very long) layout report.
fn first_lines(text: &str, n: usize) -> String {
    text.lines().map(str::trim).filter(|l| !l.is_empty()).take(n).collect::<Vec<_>>().join(" / ")
}

/// A loaded plugin library.
#[derive(Clone)]
pub struct PluginLibrary {
    pub path: PathBuf,
    pub manifest: Manifest,
    /// plugin-api version the library was built against.
    pub abi_version: String,
    module: PluginModule_Ref,
}

impl std::fmt::Debug for PluginLibrary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PluginLibrary").field("path", &self.path).field("name", &self.manifest.name).finish()
    }
}

impl PluginLibrary {
    /// Opens a plugin library and reads its manifest.
    pub fn open(path: &Path) -> Result<PluginLibrary, LoadError> {
        let path = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
        // Before dlopen: a truncated library would be mapped and kill the process with SIGBUS.
        elf::check_file(&path).map_err(|e| LoadError::Open { path: path.clone(), message: e.to_string() })?;
        let header = lib_header_from_path(&path).map_err(|e| match e {
            LibraryError::OpenError { err, .. } => LoadError::Open { path: path.clone(), message: err.to_string() },
            LibraryError::GetSymbolError { .. } => LoadError::NotAPlugin { path: path.clone() },
            other => LoadError::Open { path: path.clone(), message: first_lines(&other.to_string(), 3) },
        })?;
        let abi_version = header.version_strings().version.to_string();
        let host = plugin_api::ABI_VERSION.to_string();
        // Checked here, before abi_stable's own checks, so a version mismatch is reported as one
        // (abi_stable accepts a newer 0.x minor and then fails the layout comparison instead).
        if !abi_compatible(&host, &abi_version) {
            return Err(LoadError::Version { path, plugin: abi_version, host });
        }
        let init_error = |e: LibraryError| match e {
            LibraryError::IncompatibleVersionNumber { actual_version, .. } => {
                LoadError::Version { path: path.clone(), plugin: actual_version.to_string(), host: host.clone() }
            }
            LibraryError::AbiInstability(err) => {
                LoadError::Layout { path: path.clone(), host: host.clone(), detail: first_lines(&err.to_string(), 4) }
            }
            LibraryError::RootModule { err: RootModuleError::Unwound, .. } => {
                LoadError::Init { path: path.clone(), message: "panicked".into() }
            }
            other => LoadError::Init { path: path.clone(), message: first_lines(&other.to_string(), 4) },
        };
        let module = if earlier_patch(&host, &abi_version) {
            // abi_stable's check wants the library at least as new as the host's interface (a
            // prefix type may have more fields in the library, not fewer). A library of an
            // earlier patch of this ABI is the other way round, so the check runs reversed: the
            // host's types must extend the library's (fields and methods only appended).
            let Some(layout) = header.layout() else { return Err(LoadError::NotAPlugin { path }) };
            abi_stable::abi_stability::check_layout_compatibility(layout, <PluginModule_Ref as StableAbi>::LAYOUT)
                .into_result()
                .map_err(|err| LoadError::Layout {
                    path: path.clone(),
                    host: host.clone(),
                    detail: first_lines(&err.to_string(), 4),
                })?;
            // SAFETY: the check above proved that every type the library's root module reaches
            // has, in this host, the same layout or the same one with fields appended; what an
            // earlier library lacks reads as absent through the prefix types' accessors.
            unsafe { header.init_root_module_with_unchecked_layout::<PluginModule_Ref>() }.map_err(init_error)?
        } else {
            header.init_root_module::<PluginModule_Ref>().map_err(init_error)?
        };
        // Before any of its code runs: its panics could not be caught (libraries before ABI
        // 0.2.3 do not say; they are trusted, as before).
        if module.unwinds() == Some(false) {
            return Err(LoadError::AbortsOnPanic { path });
        }
        let manifest = match (module.manifest())() {
            RResult::ROk(m) => Manifest::from_abi(m).map_err(|_| LoadError::UnknownKind { path: path.clone() })?,
            RResult::RErr(e) => return Err(LoadError::Manifest { path, cause: e }),
        };
        Ok(PluginLibrary { path, manifest, abi_version, module })
    }

    /// Resolves and opens `--plugin NAME|PATH`.
    pub fn find(name_or_path: &str) -> Result<PluginLibrary, LoadError> {
        Self::open(&resolve(name_or_path)?)
    }

    pub fn name(&self) -> &str {
        self.manifest.name.as_str()
    }

    /// Who sets the lights while this library's controller runs (its manifest's needs).
    pub fn signal_control(&self) -> crate::env::SignalControl {
        if self.manifest.needs.iter().any(|n| n == plugin_api::needs::NETWORK_PROGRAMS) {
            crate::env::SignalControl::Programs
        } else {
            crate::env::SignalControl::Actions
        }
    }

    /// Creates a controller, or explains why this library cannot.
    pub fn controller(&self, spec: &EnvSpec, config: &str, seed: u64) -> Result<Controller, ControllerError> {
        if self.manifest.kind != PluginKind::Controller {
            return Err(ControllerError::Load(LoadError::NotAController {
                path: self.path.clone(),
                name: self.name().to_string(),
                kind: kind_name(self.manifest.kind).into(),
            }));
        }
        let Some(ctor) = self.module.new_controller().into_option() else {
            return Err(ControllerError::Load(LoadError::NotAController {
                path: self.path.clone(),
                name: self.name().to_string(),
                kind: "controller without a constructor".into(),
            }));
        };
        match (ctor.0)(spec, config.into(), seed) {
            RResult::ROk(inner) => {
                Ok(Controller { inner, name: self.name().to_string(), signals: self.signal_control() })
            }
            RResult::RErr(e) => Err(ControllerError::Plugin(e)),
        }
    }
}

impl PluginLibrary {
    /// Creates an estimator backbone, or explains why this library cannot.
    pub fn backbone(
        &self,
        spec: &EnvSpec,
        input: &BackboneSpec,
        config: &str,
        seed: u64,
    ) -> Result<Backbone, ControllerError> {
        let not_one = |kind: &str| {
            ControllerError::Load(LoadError::NotABackbone {
                path: self.path.clone(),
                name: self.name().to_string(),
                kind: kind.into(),
            })
        };
        if self.manifest.kind != PluginKind::EstimatorBackbone {
            return Err(not_one(kind_name(self.manifest.kind)));
        }
        let Some(ctor) = self.module.new_backbone().and_then(|c| c.into_option()) else {
            return Err(not_one("estimator backbone without a constructor"));
        };
        match (ctor.0)(spec, input, config.into(), seed) {
            RResult::ROk(inner) => Ok(Backbone { inner, name: self.name().to_string() }),
            RResult::RErr(e) => Err(ControllerError::Plugin(e)),
        }
    }
}

pub fn kind_name(kind: PluginKind) -> &'static str {
    match kind {
        PluginKind::Controller => "controller",
        PluginKind::EstimatorBackbone => "estimator backbone",
        _ => "unknown",
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Plugin(#[from] PluginError),
}

/// Creates `lib`'s controller for an environment, seeded from the run's master seed (every
/// controller of a run starts from the same stream, whatever command creates it).
pub fn make_controller(lib: &PluginLibrary, spec: &EnvSpec, config: &str, master: u64) -> anyhow::Result<Controller> {
    use anyhow::Context;
    lib.controller(spec, config, crate::seeds::derive(master, crate::seeds::Stream::PluginInit, &[0]))
        .with_context(|| format!("creating controller `{}` from {}", lib.name(), lib.path.display()))
}

/// The libraries found in the search folders, for `host plugins`.
pub fn discover() -> Vec<PathBuf> {
    let mut found = Vec::new();
    for dir in search_dirs() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for e in entries.flatten() {
            let p = e.path();
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            if name.starts_with(std::env::consts::DLL_PREFIX) && name.ends_with(std::env::consts::DLL_SUFFIX) {
                found.push(p);
            }
        }
    }
    found.sort();
    found.dedup();
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions_follow_cargos_breaking_change_rules() {
        assert!(abi_compatible("0.1.0", "0.1.7"));
        assert!(!abi_compatible("0.1.0", "0.2.0"));
        assert!(!abi_compatible("0.2.0", "0.1.0"));
        assert!(abi_compatible("1.2.0", "1.0.3"));
        assert!(!abi_compatible("1.0.0", "2.0.0"));
        assert!(!abi_compatible("0.1.0", "garbage"));
        assert!(earlier_patch("0.2.1", "0.2.0"));
        assert!(
            !earlier_patch("0.2.1", "0.2.1") && !earlier_patch("0.2.0", "0.2.1") && !earlier_patch("0.3.1", "0.2.0")
        );
    }

    #[test]
    fn plugin_names_map_to_library_files() {
        assert_eq!(library_file_name("max-pressure"), "libmax_pressure.so");
    }
}
