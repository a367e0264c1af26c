//! Helpers shared by the integration tests in `tests/`.
use std::path::{Path, PathBuf};

/// A file under `../shared/data`. Tests that call it are marked
/// `#[cfg_attr(not(shared_data), ignore = ...)]` (see tests/build.rs): they run only where the
/// folder was present at build time, or under CI, where its absence fails them here.
pub fn shared_data(rel: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data").join(rel);
    assert!(p.exists(), "{} is missing: these tests need the authors' data in ../shared/data", p.display());
    p
}

/// The cargo target profile folder holding the host binary and the plugin libraries.
pub fn target_dir() -> PathBuf {
    // Test executables live in target/<profile>/deps/.
    let exe = std::env::current_exe().unwrap_or_default();
    exe.parent().and_then(Path::parent).map(Path::to_path_buf).unwrap_or_default()
}

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().unwrap_or_default()
}

/// The `host` binary of the profile the tests were built with.
pub fn host_bin() -> PathBuf {
    let p = target_dir().join("host");
    assert!(p.exists(), "{} is missing: build the workspace first (scripts/test.sh does)", p.display());
    p
}

/// A plugin library of this workspace, e.g. `fixed-time` -> target/<profile>/libfixed_time.so.
pub fn plugin_lib(name: &str) -> PathBuf {
    let p = target_dir().join(format!("lib{}.so", name.replace('-', "_")));
    assert!(p.exists(), "{} is missing: build the workspace first (scripts/test.sh does)", p.display());
    p
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("create dir");
    for e in std::fs::read_dir(from).expect("read dir").flatten() {
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if src.is_dir() {
            if e.file_name() != "target" {
                copy_dir(&src, &dst);
            }
        } else {
            std::fs::copy(&src, &dst).expect("copy file");
        }
    }
}

/// Builds a crate the way an outside user would: copied out of the workspace into `work`, its
/// `path = ".../plugin-api"` dependency pointed at `plugin_api` (default: this workspace's), with
/// this workspace's Cargo.lock so dependency versions match. Returns the cdylib.
pub fn build_outside_crate(src: &Path, work: &Path, plugin_api: Option<&Path>) -> PathBuf {
    build_outside_crate_with(src, work, plugin_api, "")
}

/// [`build_outside_crate`], with `manifest_tail` (TOML, such as a `[profile.dev]` section)
/// appended to the copy's Cargo.toml.
pub fn build_outside_crate_with(src: &Path, work: &Path, plugin_api: Option<&Path>, manifest_tail: &str) -> PathBuf {
    let name = src.file_name().expect("crate folder").to_string_lossy().into_owned();
    let dst = work.join(&name);
    copy_dir(src, &dst);
    let api = plugin_api.map(Path::to_path_buf).unwrap_or_else(|| workspace_root().join("plugin-api"));
    let manifest = dst.join("Cargo.toml");
    let text = std::fs::read_to_string(&manifest).expect("manifest");
    let text: String = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("plugin-api") && l.contains("path") {
                format!("plugin-api = {{ path = {:?} }}", api.display().to_string())
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let text = if text.lines().any(|l| l.trim() == "[workspace]") { text + "\n" } else { text + "\n[workspace]\n" };
    let text = text + manifest_tail;
    std::fs::write(&manifest, text).expect("write manifest");
    std::fs::copy(workspace_root().join("Cargo.lock"), dst.join("Cargo.lock")).expect("copy Cargo.lock");
    // One target folder for every outside build keeps abi_stable compiled once. A build with its
    // own manifest tail (another profile) gets its own: both would write the same library file.
    let target = match manifest_tail {
        "" => workspace_root().join("target/outside"),
        tail => {
            use std::hash::{Hash, Hasher};
            let mut h = std::collections::hash_map::DefaultHasher::new();
            tail.hash(&mut h);
            workspace_root().join(format!("target/outside-{:016x}", h.finish()))
        }
    };
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["build", "--quiet", "--manifest-path"])
        .arg(&manifest)
        .env("CARGO_TARGET_DIR", &target)
        .output()
        .expect("cargo runs");
    assert!(out.status.success(), "building {name} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let lib = target.join("debug").join(format!("lib{}.so", name.replace('-', "_")));
    assert!(lib.exists(), "{} was not built", lib.display());
    lib
}

/// Runs `cargo test` in a crate that [`build_outside_crate`] copied into `work`.
pub fn test_outside_crate(src: &Path, work: &Path) {
    let name = src.file_name().expect("crate folder").to_string_lossy().into_owned();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["test", "--quiet", "--manifest-path"])
        .arg(work.join(&name).join("Cargo.toml"))
        .env("CARGO_TARGET_DIR", workspace_root().join("target/outside"))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo test in {name} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs SUMO's `tool` (netgenerate, netconvert) with `args` in `dir` and asserts it succeeded.
pub fn sumo_tool(tool: &str, dir: &Path, args: &[&str]) {
    let out = std::process::Command::new(libsumo::sumo_binary(tool))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("{tool} does not run: {e}"));
    assert!(out.status.success(), "{tool} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// `dir/name`: a random netgenerate network (seed 7) with every junction signalised, the tests'
/// stand-in for a network from the wild.
pub fn random_signalised_net(dir: &Path, name: &str) -> PathBuf {
    sumo_tool(
        "netgenerate",
        dir,
        &["--rand", "--rand.iterations", "60", "--seed", "7", "--tls.guess", "true", "--tls.guess.threshold", "0"]
            .iter()
            .copied()
            .chain(["--no-warnings", "true", "-o", name])
            .collect::<Vec<_>>(),
    );
    dir.join(name)
}

/// `dir/g3tl.net.xml`: netgenerate's 3 × 3 grid (200 m blocks, 150 m approaches) with a light
/// at each of its 9 junctions, a small imported network on which a whole pipeline takes seconds.
pub fn signalised_grid3(dir: &Path) -> PathBuf {
    sumo_tool(
        "netgenerate",
        dir,
        &["--grid", "--grid.number", "3", "--grid.length", "200", "--grid.attach-length", "150", "-o", "g3.net.xml"],
    );
    // netgenerate's grid has no lights unless asked; guessing them needs the threshold.
    sumo_tool(
        "netconvert",
        dir,
        &["--tls.guess", "true", "--tls.guess.threshold", "0", "-s", "g3.net.xml", "-o", "g3tl.net.xml"],
    );
    dir.join("g3tl.net.xml")
}

/// Runs the host binary with `args` in a fresh scratch folder (so a command without `--out`
/// writes nothing into the checkout); returns (exit code, stdout, stderr).
pub fn run_host(args: &[&str]) -> (i32, String, String) {
    let cwd = tempfile::tempdir().expect("scratch folder");
    run_host_in(cwd.path(), args)
}

/// [`run_host`] in the folder `cwd`.
pub fn run_host_in(cwd: &Path, args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(host_bin()).args(args).current_dir(cwd).output().expect("host runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The rows of a CSV (header first) without the named columns, which must all exist.
pub fn csv_without(p: &Path, drop: &[&str]) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let header: Vec<&str> = text.lines().next().unwrap_or_default().split(',').collect();
    let skip: Vec<usize> = header.iter().enumerate().filter(|(_, h)| drop.contains(h)).map(|(i, _)| i).collect();
    assert_eq!(skip.len(), drop.len(), "{}: {header:?} lacks some of {drop:?}", p.display());
    text.lines()
        .map(|l| l.split(',').enumerate().filter(|(i, _)| !skip.contains(i)).map(|(_, v)| v.to_string()).collect())
        .collect()
}

/// One numeric column of a CSV by its header name.
pub fn csv_column(p: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let i = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("{}: no column {name}", p.display()));
    lines.map(|l| l.split(',').nth(i).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)).collect()
}

/// Per row, the values of the columns whose names start with `prefix`, in header order (e.g.
/// `mean_w_`: a windows.csv row's mean weights).
pub fn csv_prefixed(p: &Path, prefix: &str) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let cols: Vec<usize> = (0..header.len()).filter(|&i| header[i].starts_with(prefix)).collect();
    assert!(!cols.is_empty(), "{}: no column starts with {prefix}", p.display());
    lines
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            cols.iter().map(|&i| v.get(i).and_then(|x| x.parse().ok()).unwrap_or(f64::NAN)).collect()
        })
        .collect()
}

/// The timing columns of a phase's curve.csv, which differ between identical runs.
pub const TIMINGS: [&str; 3] = ["wall_s", "controller_s", "estimator_s"];
