//! Compiles the C++ shim against SUMO's headers and links `libsumocpp.so`.
//!
//! SUMO_HOME comes from, in order: the `SUMO_HOME` variable, the file `sumo-home` that
//! `scripts/setup.sh` writes into its cache (`$DRMARL_CACHE`, default `~/.cache/drmarl`), or the
//! `sumo` Python package of the `python3` on PATH.
use std::path::{Path, PathBuf};
use std::process::Command;

fn sumo_home() -> Result<PathBuf, String> {
    if let Some(home) = std::env::var_os("SUMO_HOME") {
        return Ok(PathBuf::from(home));
    }
    let cache = std::env::var_os("DRMARL_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/drmarl")));
    if let Some(cache) = cache {
        let file = cache.join("sumo-home");
        println!("cargo:rerun-if-changed={}", file.display());
        if let Ok(text) = std::fs::read_to_string(&file) {
            return Ok(PathBuf::from(text.trim()));
        }
    }
    let out = Command::new("python3")
        .args(["-c", "import sumo; print(sumo.SUMO_HOME)"])
        .output()
        .map_err(|e| format!("could not run python3 to locate SUMO: {e}"))?;
    if out.status.success() {
        return Ok(PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()));
    }
    Err("SUMO not found: set SUMO_HOME or run scripts/setup.sh".into())
}

fn main() {
    println!("cargo:rerun-if-env-changed=SUMO_HOME");
    println!("cargo:rerun-if-env-changed=DRMARL_CACHE");
    println!("cargo:rerun-if-changed=cpp/shim.cpp");
    let home = sumo_home().unwrap_or_else(|e| panic!("{e}"));
    let include = home.join("include");
    let lib = home.join("lib64");
    if !lib.join("libsumocpp.so").exists() {
        panic!("{} has no libsumocpp.so; is SUMO_HOME right? (run scripts/setup.sh)", lib.display());
    }
    cc::Build::new()
        .cpp(true)
        .std("c++17")
        .include(&include)
        .file("cpp/shim.cpp")
        .warnings(false)
        .compile("drmarl_sumo_shim");
    println!("cargo:rustc-link-search=native={}", lib.display());
    println!("cargo:rustc-link-lib=dylib=sumocpp");
    // For this crate's own tests; dependents embed theirs from the metadata below.
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    println!("cargo:lib_dir={}", lib.display());
    println!("cargo:sumo_home={}", home.display());
    println!("cargo:rustc-env=DRMARL_BUILD_SUMO_HOME={}", home.display());
}
