//! Loading the real plugin libraries, and every way loading or calling one can fail.
use host::plugin::{LoadError, PluginLibrary};
use integration_tests::{build_outside_crate, plugin_lib, workspace_root};
use plugin_api::{testing, ActMode, ErrorKind, PluginKind};

fn grid_spec() -> plugin_api::EnvSpec {
    // The real spec needs SUMO; the fixture only needs agent counts.
    let a = testing::agent("j", &["GG", "rr"], &[(0, 0), (1, 0)]);
    testing::spec(
        vec![a.clone(), a],
        &[
            plugin_api::features::WAVE,
            plugin_api::features::VEHICLES,
            plugin_api::features::QUEUE,
            plugin_api::features::LANE_QUEUE,
        ],
    )
}

#[test]
fn the_baseline_libraries_load_with_their_manifests() {
    for (name, needs_config) in
        [("fixed-time", true), ("max-pressure", true), ("greedy", true), ("network-program", true)]
    {
        let lib = PluginLibrary::open(&plugin_lib(name)).unwrap();
        assert_eq!(lib.name(), name);
        assert_eq!(lib.manifest.kind, PluginKind::Controller);
        assert!(!lib.manifest.learns);
        assert_eq!(lib.abi_version, plugin_api::ABI_VERSION);
        assert_eq!(!lib.manifest.config_schema.is_empty(), needs_config);
        // Several plugins of one type load side by side (no per-type module cache).
        let mut c = lib.controller(&grid_spec(), "", 1).unwrap();
        let obs = testing::observation(&grid_spec());
        assert_eq!(c.act(&obs, ActMode::Eval).unwrap().len(), 2);
    }
}

#[test]
fn a_bad_config_names_the_plugin_and_the_field() {
    let lib = PluginLibrary::open(&plugin_lib("max-pressure")).unwrap();
    let err = lib.controller(&grid_spec(), "min_grene_s = 10", 1).err().unwrap().to_string();
    assert!(err.contains("max-pressure") && err.contains("min_grene_s"), "{err}");
}

#[test]
fn missing_files_and_non_plugins_are_clear_errors() {
    let err = PluginLibrary::open(std::path::Path::new("/no/such/libx.so")).unwrap_err();
    assert!(matches!(err, LoadError::Open { .. }), "{err}");
    let err = host::plugin::resolve("no-such-plugin").unwrap_err();
    assert!(err.to_string().contains("libno_such_plugin.so"), "{err}");
    // A real shared library that is not a plugin: SUMO's own.
    let sumo = libsumo::sumo_home().join("lib64/libsumocpp.so");
    let err = PluginLibrary::open(&sumo).unwrap_err();
    assert!(matches!(err, LoadError::NotAPlugin { .. }), "{err}");
    // A file that is not a library at all.
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("libfake.so");
    std::fs::write(&fake, "not an ELF file").unwrap();
    let err = PluginLibrary::open(&fake).unwrap_err();
    assert!(matches!(err, LoadError::Open { .. }), "{err}");
}

#[test]
fn panics_and_errors_inside_a_plugin_come_back_as_errors_naming_it() {
    let work = tempfile::tempdir().unwrap();
    let lib = build_outside_crate(&workspace_root().join("tests/fixtures/misbehaving-plugin"), work.path(), None);
    let lib = PluginLibrary::open(&lib).unwrap();
    let spec = grid_spec();
    let obs = testing::observation(&spec);

    let err = lib.controller(&spec, "panic-create", 0).err().unwrap().to_string();
    assert!(err.contains("misbehaving") && err.contains("deliberate panic in create"), "{err}");

    let mut c = lib.controller(&spec, "panic-act", 0).unwrap();
    let err = c.act(&obs, ActMode::Eval).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Panic);
    assert!(err.to_string().contains("misbehaving") && err.to_string().contains("deliberate panic in act"), "{err}");
    // A controller that panicked refuses further calls: its state may be broken.
    let again = c.act(&obs, ActMode::Eval).unwrap_err();
    assert!(again.to_string().contains("after an earlier panic"), "{again}");

    let mut c = lib.controller(&spec, "error-act", 0).unwrap();
    let err = c.act(&obs, ActMode::Eval).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Other);
    assert!(err.to_string().contains("plugin `misbehaving`"), "{err}");

    let mut c = lib.controller(&spec, "panic-window", 0).unwrap();
    assert_eq!(c.end_window().unwrap_err().kind(), ErrorKind::Panic);
}

/// A standalone copy of this workspace's plugin-api in `work`, with `edit` applied to one
/// source file: the same boundary with one thing changed.
fn plugin_api_copy(
    work: &std::path::Path,
    name: &str,
    file: &str,
    edit: impl Fn(String) -> String,
) -> std::path::PathBuf {
    copy_of(&workspace_root().join("plugin-api"), work, name, file, edit)
}

/// A standalone copy of the plugin-api crate in `from` (this workspace's, or a frozen release),
/// with `edit` applied to one source file.
fn copy_of(
    from: &std::path::Path,
    work: &std::path::Path,
    name: &str,
    file: &str,
    edit: impl Fn(String) -> String,
) -> std::path::PathBuf {
    let api = work.join(name);
    let (src, dst) = (from.join("src"), api.join("src"));
    std::fs::create_dir_all(&dst).unwrap();
    for e in std::fs::read_dir(&src).unwrap().flatten() {
        std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
    }
    let path = dst.join(file);
    let before = std::fs::read_to_string(&path).unwrap();
    let after = edit(before.clone());
    assert_ne!(before, after, "the edit of {file} changed nothing");
    std::fs::write(&path, after).unwrap();
    std::fs::write(
        api.join("Cargo.toml"),
        "[package]\nname = \"plugin-api\"\nversion = \"0.2.0\"\nedition = \"2021\"\n[lib]\nname = \"plugin_api\"\n\
         [dependencies]\nabi_stable = { version = \"0.11.3\", default-features = false }\n\
         serde = { version = \"1\", features = [\"derive\"] }\ntoml = \"0.8\"\n",
    )
    .unwrap();
    api
}

fn misbehaving(work: &std::path::Path, api: &std::path::Path) -> std::path::PathBuf {
    build_outside_crate(&workspace_root().join("tests/fixtures/misbehaving-plugin"), work, Some(api))
}

#[test]
fn a_plugin_built_against_another_abi_minor_is_refused() {
    let work = tempfile::tempdir().unwrap();
    let api = plugin_api_copy(work.path(), "plugin-api-0.3", "lib.rs", |s| {
        s.replace(&format!("ABI_VERSION: &str = \"{}\"", plugin_api::ABI_VERSION), "ABI_VERSION: &str = \"0.3.0\"")
    });
    let err = PluginLibrary::open(&misbehaving(work.path(), &api)).unwrap_err();
    match &err {
        LoadError::Version { plugin, host, .. } => {
            assert_eq!(plugin, "0.3.0");
            assert_eq!(host, plugin_api::ABI_VERSION);
        }
        other => panic!("expected a version error, got {other}"),
    }
    assert!(
        err.to_string().contains(&format!("rebuild the plugin against plugin-api {}", plugin_api::ABI_VERSION)),
        "{err}"
    );
}

#[test]
fn a_layout_that_differs_under_the_same_version_is_refused_as_a_layout_mismatch() {
    let work = tempfile::tempdir().unwrap();
    // EnvSpec::window_s as f32: the same names and version, another layout.
    let api = plugin_api_copy(work.path(), "plugin-api-narrower", "spec.rs", |s| {
        s.replace("pub window_s: f64,", "pub window_s: f32,")
    });
    let err = PluginLibrary::open(&misbehaving(work.path(), &api)).unwrap_err();
    assert!(matches!(err, LoadError::Layout { .. }), "expected a layout error, got {err}");
    assert!(err.to_string().contains("different layout"), "{err}");
    // The same change to the earlier release is caught too (its libraries are checked the
    // other way round: the host's types must extend theirs).
    let old = workspace_root().join("tests/fixtures/plugin-api-0.2.0");
    let api = copy_of(&old, work.path(), "plugin-api-0.2.0-narrower", "spec.rs", |s| {
        s.replace("pub window_s: f64,", "pub window_s: f32,")
    });
    let work2 = tempfile::tempdir().unwrap();
    let err = PluginLibrary::open(&misbehaving(work2.path(), &api)).unwrap_err();
    assert!(matches!(err, LoadError::Layout { .. }), "expected a layout error, got {err}");
}

/// The ABI grows without breaking built plugins: a plugin built against the frozen copy of the
/// 0.2.0 release in tests/fixtures loads into this host, acts, and its errors and panics still
/// come back with their kinds.
#[test]
fn a_plugin_built_against_the_previous_release_still_loads() {
    let work = tempfile::tempdir().unwrap();
    let old = workspace_root().join("tests/fixtures/plugin-api-0.2.0");
    let lib = PluginLibrary::open(&misbehaving(work.path(), &old)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(lib.abi_version, "0.2.0");
    assert_eq!((lib.name(), lib.manifest.kind, lib.manifest.learns), ("misbehaving", PluginKind::Controller, false));
    // Its manifest has no max_envs (added in 0.2.1): one environment.
    assert_eq!(lib.manifest.max_envs, 1);
    let spec = grid_spec();
    let obs = testing::observation(&spec);
    let mut c = lib.controller(&spec, "", 1).unwrap();
    assert_eq!(c.act(&obs, ActMode::Eval).unwrap(), [0, 0]);
    let mut c = lib.controller(&spec, "error-act", 1).unwrap();
    assert_eq!(c.act(&obs, ActMode::Eval).unwrap_err().kind(), ErrorKind::Other);
    let mut c = lib.controller(&spec, "panic-act", 1).unwrap();
    assert_eq!(c.act(&obs, ActMode::Eval).unwrap_err().kind(), ErrorKind::Panic);
    // The batch calls of 0.2.1 do not exist in its vtable: the defaults refuse them.
    let mut c = lib.controller(&spec, "", 1).unwrap();
    let err = c.act_batch(&[obs.clone(), obs.clone()], ActMode::Eval).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Incompatible, "{err}");
    assert!(err.to_string().contains("one environment"), "{err}");
    // Nor does 0.2.2's training plan: the default ignores it.
    let plan = plugin_api::TrainingPlan { remaining_decisions: 1320, phase_decisions: 1320, phase_episodes: 1 };
    c.start_training(&plan).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(c.act(&obs, ActMode::Eval).unwrap(), [0, 0]);
}
