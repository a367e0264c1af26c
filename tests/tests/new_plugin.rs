//! `host new-plugin` makes crates that build, pass their own tests and load as created, outside
//! the repository, sharing one target folder.
use host::plugin::PluginLibrary;
use integration_tests::{run_host, run_host_in, workspace_root};
use plugin_api::{testing, BackboneSpec};
use std::path::Path;

/// `cargo ARGS` in `dir`, as a user in the crate's folder runs it (cargo reads
/// `.cargo/config.toml` from the current folder, so no target folder is given here).
fn cargo_in(dir: &Path, args: &[&str]) -> String {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(args)
        .current_dir(dir)
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .expect("cargo runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "cargo {args:?} in {} failed:\n{}{stderr}",
        dir.display(),
        String::from_utf8_lossy(&out.stdout)
    );
    stderr
}

#[test]
fn new_plugins_build_pass_their_tests_and_load_as_created() {
    let work = tempfile::tempdir().unwrap();
    // The folder the tests' other outside builds use: abi_stable is compiled there already.
    let target = workspace_root().join("target/outside");
    let t = target.display().to_string();

    let ctrl = work.path().join("plugins/queue-first");
    let (code, stdout, stderr) = run_host(&["new-plugin", &ctrl.display().to_string(), "--target-dir", &t]);
    assert_eq!(code, 0, "{stderr}");
    let lib = target.join("debug/libqueue_first.so");
    assert!(stdout.contains(&lib.display().to_string()), "the printed commands name the library: {stdout}");
    for f in [
        "Cargo.toml",
        "Cargo.lock",
        ".cargo/config.toml",
        "src/lib.rs",
        "config.toml",
        "README.md",
        "tests/controller.rs",
    ] {
        assert!(ctrl.join(f).exists(), "{f} missing");
    }
    let manifest = std::fs::read_to_string(ctrl.join("Cargo.toml")).unwrap();
    let api = workspace_root().join("plugin-api").canonicalize().unwrap();
    assert!(manifest.contains(&format!("plugin-api = {{ path = \"{}\" }}", api.display())), "{manifest}");
    cargo_in(&ctrl, &["build"]);
    cargo_in(&ctrl, &["test"]);
    let (code, stdout, stderr) = run_host(&["plugins", &lib.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains(&format!("queue-first 0.1.0 (controller, plugin-api {})", plugin_api::ABI_VERSION)),
        "{stdout}"
    );
    assert!(stdout.contains("min_green_s = 5.0"), "the documented defaults: {stdout}");
    let out = work.path().join("eval").display().to_string();
    let (code, _, stderr) = run_host(&[
        "eval",
        "--plugin",
        &format!("{}@{}", lib.display(), ctrl.join("config.toml").display()),
        "--budget",
        "smoke",
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(work.path().join("eval/report.json")).unwrap()).unwrap();
    assert_eq!(report["controllers"][0]["groups"].as_array().map(Vec::len), Some(12));

    // A backbone, in the same target folder: abi_stable is not compiled again.
    let bb = work.path().join("plugins/flat-bb");
    let (code, _, stderr) =
        run_host(&["new-plugin", &bb.display().to_string(), "--role", "backbone", "--target-dir", &t]);
    assert_eq!(code, 0, "{stderr}");
    let log = cargo_in(&bb, &["build"]);
    assert!(!log.contains("Compiling abi_stable"), "the second plugin rebuilt abi_stable:\n{log}");
    cargo_in(&bb, &["test"]);
    let lib = PluginLibrary::open(&target.join("debug/libflat_bb.so")).unwrap_or_else(|e| panic!("{e}"));
    let mut spec = testing::grid_spec(5, 5);
    spec.n_groups = 11;
    let input = BackboneSpec {
        features_per_node: 2,
        feature_names: vec!["speed".into(), "density".into()].into(),
        outputs: 11,
    };
    let mut b = lib.backbone(&spec, &input, "", 1).unwrap_or_else(|e| panic!("{e}"));
    let x: Vec<f32> = (0..2 * 50).map(|i| (i % 7) as f32 / 7.0).collect();
    let logits = b.forward(&x, 2).unwrap();
    assert_eq!(logits.len(), 22);
    // The loss 0.5 |logits|^2 has gradient = logits: one step lowers it.
    let loss = |l: &[f32]| l.iter().map(|v| v * v).sum::<f32>();
    b.apply_gradient(&x, 2, &logits).unwrap();
    assert!(loss(&b.forward(&x, 2).unwrap()) < loss(&logits));
}

#[test]
fn new_plugin_refuses_what_it_cannot_create() {
    let work = tempfile::tempdir().unwrap();
    let taken = work.path().join("taken");
    std::fs::create_dir(&taken).unwrap();
    std::fs::write(taken.join("keep.txt"), "mine").unwrap();
    let cases: Vec<(String, &str)> = vec![
        (taken.display().to_string(), "already exists"),
        (work.path().join("Bad_Name").display().to_string(), "lower-case letters"),
        (work.path().join("ppo").display().to_string(), "bundled plugin"),
        (workspace_root().join("plugins/mine").display().to_string(), "inside the drmarl checkout"),
    ];
    for (path, needle) in cases {
        let (code, _, stderr) = run_host_in(work.path(), &["new-plugin", &path]);
        assert_eq!(code, 1, "{path}: {stderr}");
        assert!(stderr.contains(needle), "{path}: expected {needle:?} in {stderr}");
    }
    assert_eq!(std::fs::read_to_string(taken.join("keep.txt")).unwrap(), "mine", "nothing is overwritten");
    assert!(!workspace_root().join("plugins/mine").exists());
    let (code, _, stderr) = run_host_in(work.path(), &["new-plugin", "x", "--plugin-api", "/nonexistent"]);
    assert_eq!(code, 1);
    assert!(stderr.contains("no plugin-api crate at /nonexistent"), "{stderr}");
    assert!(!work.path().join("x").exists());
}
