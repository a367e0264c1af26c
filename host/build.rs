// The host links libsumocpp; embed its folder as rpath so `host` runs without LD_LIBRARY_PATH
// (link args printed by the libsumo crate itself do not reach dependents).
// It also records the checkout's commit, which experiment records carry (host/src/experiment.rs).
fn main() {
    if let Ok(dir) = std::env::var("DEP_SUMOCPP_LIB_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    if let Some(commit) = git(&["rev-parse", "HEAD"]) {
        println!("cargo:rustc-env=DRMARL_GIT_COMMIT={commit}");
    }
    // A new commit (HEAD moving, or the branch it names) builds the host again.
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        // Only files that exist: cargo runs a script again every build for a missing one.
        let head_ref = git(&["symbolic-ref", "-q", "HEAD"]);
        let watched = ["HEAD".to_string(), head_ref.unwrap_or_default(), "packed-refs".to_string()];
        for f in watched.iter().filter(|f| !f.is_empty()) {
            let path = format!("{dir}/{f}");
            if std::path::Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
    println!("cargo:rerun-if-env-changed=DEP_SUMOCPP_LIB_DIR");
    println!("cargo:rerun-if-changed=build.rs");
}
