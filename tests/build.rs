// Test binaries link libsumocpp; embed its folder as rpath so they run without LD_LIBRARY_PATH.
//
// Tests that read the authors' files in ../shared/data are compiled as ignored when that folder
// is absent, so the runner lists them as skipped instead of passing them silently; under CI
// (`CI` set), where ../shared is always there, they are never ignored and a missing folder fails
// them. (Added ../shared later? `touch tests/build.rs`.) The same for sumo-rl's networks,
// which `DRMARL_SUMO_RL_NETS` names.
use std::path::Path;

fn main() {
    if let Ok(dir) = std::env::var("DEP_SUMOCPP_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo::rustc-check-cfg=cfg(shared_data)");
    println!("cargo::rerun-if-env-changed=CI");
    println!("cargo::rerun-if-changed=build.rs");
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    let ci = std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "0" && v != "false");
    if data.is_dir() {
        println!("cargo::rerun-if-changed={}", data.display());
    }
    if data.is_dir() || ci {
        println!("cargo::rustc-cfg=shared_data");
    }
    // sumo-rl's networks (scripts/sumo-rl-nets.sh, which scripts/test.sh runs), likewise.
    println!("cargo::rustc-check-cfg=cfg(sumo_rl_nets)");
    println!("cargo::rerun-if-env-changed=DRMARL_SUMO_RL_NETS");
    let nets = std::env::var_os("DRMARL_SUMO_RL_NETS").map(std::path::PathBuf::from);
    if nets.is_some_and(|d| d.join(".ok").exists()) || ci {
        println!("cargo::rustc-cfg=sumo_rl_nets");
    }
}
