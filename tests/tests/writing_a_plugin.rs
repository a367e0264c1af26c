//! docs/writing-a-plugin.md stays true: its example crate, built outside this workspace as a user
//! would build it, loads into `host` and is evaluated.
use integration_tests::{build_outside_crate, run_host, test_outside_crate, workspace_root};

#[test]
fn the_documented_example_plugin_builds_loads_and_runs() {
    let doc = std::fs::read_to_string(workspace_root().join("docs/writing-a-plugin.md")).expect("the guide exists");
    let src = workspace_root().join("docs/examples/longest-queue");
    // The guide shows the example's files verbatim.
    let lib_rs = std::fs::read_to_string(src.join("src/lib.rs")).unwrap();
    for line in lib_rs.lines().filter(|l| l.contains("fn ") || l.contains("export_controller!")) {
        assert!(doc.contains(line.trim()), "docs/writing-a-plugin.md lacks the line {line:?} of src/lib.rs");
    }
    let cargo_toml = std::fs::read_to_string(src.join("Cargo.toml")).unwrap();
    assert!(doc.contains(cargo_toml.trim()), "the guide shows the example's Cargo.toml verbatim");
    let work = tempfile::tempdir().unwrap();
    let lib = build_outside_crate(&src, work.path(), None);
    test_outside_crate(&src, work.path());
    let tests = std::fs::read_to_string(src.join("tests/serves.rs")).unwrap();
    assert!(doc.contains(tests.trim()), "the guide shows tests/serves.rs verbatim");
    let lib_s = lib.display().to_string();
    let (code, stdout, stderr) = run_host(&["plugins", &lib_s]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains(&format!("longest-queue 0.1.0 (controller, plugin-api {})", plugin_api::ABI_VERSION)),
        "{stdout}"
    );
    let out = work.path().join("out").display().to_string();
    let (code, stdout, stderr) = run_host(&["run", "--plugin", &lib_s, "--budget", "smoke", "--out", &out]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("longest-queue queue"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(work.path().join("out/report.json")).unwrap()).unwrap();
    assert_eq!(report["controllers"][0]["groups"].as_array().map(Vec::len), Some(12));
}
