//! `host new-plugin PATH`: a plugin crate that builds and loads as created, outside the
//! repository, depending on this checkout's plugin-api by absolute path, its build in a target
//! folder shared by every crate made this way.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// The abi_stable requirement of plugin-api (a test keeps it equal to the workspace's).
pub const ABI_STABLE_REQ: &str = "0.11.3";

/// The checkout this host was built from (its plugin-api is the one the host speaks).
const CHECKOUT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// A traffic-signal controller (`--plugin`).
    Controller,
    /// A CB-WCE estimator backbone (`--estimator`).
    Backbone,
}

pub struct NewPlugin {
    pub path: PathBuf,
    pub role: Role,
    pub plugin_api: Option<PathBuf>,
    pub target_dir: Option<PathBuf>,
}

/// The names a plugin of one's own may not take: the bundled ones, found by name before it.
const BUNDLED: &[&str] = &[
    "fixed-time",
    "max-pressure",
    "greedy",
    "network-program",
    "ia2c",
    "ma2c",
    "ppo",
    "iql-lr",
    "cnn",
    "gcn",
    "rl-common",
    "plugin-api",
];

/// A plugin name: lower-case ASCII letters, digits and `-`, starting with a letter, neither a
/// bundled plugin nor a Rust keyword once `-` becomes `_`.
pub fn check_name(name: &str) -> Result<()> {
    let ok_chars = name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-');
    if name.is_empty() || !ok_chars || !name.starts_with(|c: char| c.is_ascii_lowercase()) || name.ends_with('-') {
        bail!(
            "plugin name {name:?}: use lower-case letters, digits and '-', starting with a letter (e.g. my-controller)"
        );
    }
    if name.contains("--") {
        bail!("plugin name {name:?}: no doubled '-'");
    }
    if BUNDLED.contains(&name) {
        bail!("plugin name {name:?} is taken by a bundled plugin; choose another");
    }
    const KEYWORDS: &[&str] = &[
        "as", "async", "await", "break", "const", "continue", "crate", "dyn", "else", "enum", "extern", "false", "fn",
        "for", "if", "impl", "in", "let", "loop", "match", "mod", "move", "mut", "pub", "ref", "return", "self",
        "static", "struct", "super", "trait", "true", "type", "unsafe", "use", "where", "while", "test", "core", "std",
    ];
    if KEYWORDS.contains(&name.replace('-', "_").as_str()) {
        bail!("plugin name {name:?} is a Rust keyword or a reserved crate name; choose another");
    }
    Ok(())
}

/// `my-ctrl2` → `MyCtrl2`.
pub fn type_name(name: &str) -> String {
    name.split('-')
        .map(|part| {
            let mut c = part.chars();
            c.next().map(|f| f.to_ascii_uppercase().to_string() + c.as_str()).unwrap_or_default()
        })
        .collect()
}

/// Where plugin builds go unless `--target-dir` says: `$XDG_CACHE_HOME/drmarl/plugin-target`,
/// else `~/.cache/drmarl/plugin-target`.
pub fn default_target_dir() -> Result<PathBuf> {
    let cache = match std::env::var_os("XDG_CACHE_HOME").filter(|v| !v.is_empty()) {
        Some(c) => PathBuf::from(c),
        None => match std::env::var_os("HOME").filter(|v| !v.is_empty()) {
            Some(h) => PathBuf::from(h).join(".cache"),
            None => bail!("neither XDG_CACHE_HOME nor HOME is set: give --target-dir"),
        },
    };
    Ok(cache.join("drmarl").join("plugin-target"))
}

fn absolute(p: &Path) -> Result<PathBuf> {
    std::path::absolute(p).with_context(|| format!("resolving {}", p.display()))
}

/// The plugin-api crate to depend on: `--plugin-api`, else this host's checkout's.
fn plugin_api_dir(given: Option<&Path>) -> Result<PathBuf> {
    let dir = match given {
        Some(d) => absolute(d)?,
        None => Path::new(CHECKOUT).join("plugin-api"),
    };
    let manifest = std::fs::read_to_string(dir.join("Cargo.toml")).with_context(|| {
        format!(
            "no plugin-api crate at {} (this host was built from {CHECKOUT}; if that checkout moved, give --plugin-api PATH/plugin-api)",
            dir.display()
        )
    })?;
    if !manifest.lines().any(|l| l.replace(' ', "") == "name=\"plugin-api\"") {
        bail!("{}: its Cargo.toml is not the plugin-api crate's", dir.display());
    }
    // `..` components would make the crate's dependency path depend on symlinks.
    dir.canonicalize().with_context(|| format!("resolving {}", dir.display()))
}

struct Vars {
    name: String,
    krate: String,
    ty: String,
    plugin_api: PathBuf,
    checkout: PathBuf,
    target: PathBuf,
    host: PathBuf,
}

impl Vars {
    fn fill(&self, template: &str) -> String {
        let library = self.target.join("debug").join(host::plugin::library_file_name(&self.name));
        template
            .replace("__NAME__", &self.name)
            .replace("__CRATE__", &self.krate)
            .replace("__TYPE__", &self.ty)
            .replace("__PLUGIN_API__", &self.plugin_api.display().to_string())
            .replace("__ABI_STABLE__", ABI_STABLE_REQ)
            .replace("__TARGET__", &self.target.display().to_string())
            .replace("__LIBRARY__", &library.display().to_string())
            .replace("__HOST__", &self.host.display().to_string())
            .replace("__CHECKOUT__", &self.checkout.display().to_string())
    }
}

/// The crate's files, relative path → template.
fn files(role: Role) -> Vec<(&'static str, &'static str)> {
    let common = [
        ("Cargo.toml", include_str!("../../templates/new-plugin/Cargo.toml.in")),
        (".cargo/config.toml", include_str!("../../templates/new-plugin/cargo-config.toml.in")),
        (".gitignore", include_str!("../../templates/new-plugin/gitignore.in")),
    ];
    let own: [(&str, &str); 4] = match role {
        Role::Controller => [
            ("src/lib.rs", include_str!("../../templates/new-plugin/controller-lib.rs.in")),
            ("tests/controller.rs", include_str!("../../templates/new-plugin/controller-test.rs.in")),
            ("config.toml", include_str!("../../templates/new-plugin/controller-config.toml.in")),
            ("README.md", include_str!("../../templates/new-plugin/controller-README.md.in")),
        ],
        Role::Backbone => [
            ("src/lib.rs", include_str!("../../templates/new-plugin/backbone-lib.rs.in")),
            ("tests/backbone.rs", include_str!("../../templates/new-plugin/backbone-test.rs.in")),
            ("config.toml", include_str!("../../templates/new-plugin/backbone-config.toml.in")),
            ("README.md", include_str!("../../templates/new-plugin/backbone-README.md.in")),
        ],
    };
    common.into_iter().chain(own).collect()
}

/// Writes the crate; returns its folder.
pub fn run(req: &NewPlugin) -> Result<PathBuf> {
    let dir = absolute(&req.path)?;
    let name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .with_context(|| format!("{}: give the new crate's folder, e.g. ../my-controller", req.path.display()))?
        .to_string();
    check_name(&name)?;
    if dir.exists() {
        let empty = dir.read_dir().map(|mut d| d.next().is_none()).unwrap_or(false);
        if !dir.is_dir() || !empty {
            bail!("{} already exists; give a new folder (nothing is overwritten)", dir.display());
        }
    }
    let checkout = Path::new(CHECKOUT).canonicalize().unwrap_or_else(|_| PathBuf::from(CHECKOUT));
    let parent = dir.parent().map(Path::to_path_buf).unwrap_or_default();
    // The nearest folder that exists, resolved, says where the crate would land.
    let existing = dir.ancestors().find_map(|a| a.canonicalize().ok()).unwrap_or_default();
    if existing.starts_with(&checkout) {
        bail!(
            "{} is inside the drmarl checkout {}; a plugin is a crate of its own: create it elsewhere (e.g. {})",
            dir.display(),
            checkout.display(),
            checkout.parent().unwrap_or(&checkout).join(&name).display()
        );
    }
    let plugin_api = plugin_api_dir(req.plugin_api.as_deref())?;
    let target = match &req.target_dir {
        Some(t) => absolute(t)?,
        None => default_target_dir()?,
    };
    let host = std::env::current_exe().context("locating the host binary")?;
    let vars = Vars { krate: name.replace('-', "_"), ty: type_name(&name), name, plugin_api, checkout, target, host };

    // Written into a temporary sibling, then renamed: an error leaves no half crate behind.
    std::fs::create_dir_all(&parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.", vars.name))
        .tempdir_in(&parent)
        .with_context(|| format!("writing into {}", parent.display()))?;
    for (rel, template) in files(req.role) {
        let path = tmp.path().join(rel);
        if let Some(p) = path.parent() {
            std::fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))?;
        }
        std::fs::write(&path, vars.fill(template)).with_context(|| format!("writing {}", path.display()))?;
    }
    // The versions drmarl is built and tested with, so the first build resolves nothing new.
    let lock = vars.checkout.join("Cargo.lock");
    if lock.exists() {
        std::fs::copy(&lock, tmp.path().join("Cargo.lock")).with_context(|| format!("copying {}", lock.display()))?;
    }
    if dir.exists() {
        std::fs::remove_dir(&dir).with_context(|| format!("replacing the empty folder {}", dir.display()))?;
    }
    let tmp = tmp.keep();
    std::fs::rename(&tmp, &dir).with_context(|| format!("moving the new crate to {}", dir.display()))?;
    let library = vars.target.join("debug").join(host::plugin::library_file_name(&vars.name));
    let role = match req.role {
        Role::Controller => "controller",
        Role::Backbone => "estimator backbone",
    };
    eprintln!("created the {role} plugin `{}` in {}", vars.name, dir.display());
    let run = match req.role {
        Role::Controller => format!("{} run --plugin {} --budget smoke", vars.host.display(), library.display()),
        Role::Backbone => {
            format!("{} run --plugin ppo --estimator {} --budget smoke", vars.host.display(), library.display())
        }
    };
    println!("cd {} && cargo build && cargo test\n{run}", dir.display());
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_checked() {
        for good in ["my-ctrl", "lq2", "a"] {
            assert!(check_name(good).is_ok(), "{good}");
        }
        for bad in ["", "My", "2x", "a_b", "a-", "a--b", "ppo", "max-pressure", "fn", "self", "test", "a b", "é"] {
            assert!(check_name(bad).is_err(), "{bad:?} was accepted");
        }
        assert_eq!(type_name("my-ctrl2"), "MyCtrl2");
    }

    #[test]
    fn the_abi_stable_requirement_is_the_workspaces() {
        let ws = std::fs::read_to_string(Path::new(CHECKOUT).join("Cargo.toml")).unwrap();
        let line = ws.lines().find(|l| l.starts_with("abi_stable")).unwrap();
        assert!(line.contains(&format!("version = \"{ABI_STABLE_REQ}\"")), "{line}");
    }

    #[test]
    fn every_placeholder_is_filled() {
        let vars = Vars {
            name: "x-y".into(),
            krate: "x_y".into(),
            ty: "XY".into(),
            plugin_api: "/a/plugin-api".into(),
            checkout: "/a".into(),
            target: "/t".into(),
            host: "/a/host".into(),
        };
        for role in [Role::Controller, Role::Backbone] {
            for (rel, t) in files(role) {
                let text = vars.fill(t);
                assert!(
                    !text.contains("__"),
                    "{rel}: a placeholder is left: {}",
                    text.lines().find(|l| l.contains("__")).unwrap()
                );
            }
        }
    }
}
