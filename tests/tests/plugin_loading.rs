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
    for (name, needs_config) in [("fixed-time", true), ("max-pressure", true), ("greedy", true)] {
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

#[test]
fn a_plugin_built_against_another_plugin_api_version_is_refused() {
    let work = tempfile::tempdir().unwrap();
    // A copy of plugin-api that claims version 0.2.0, standalone (no workspace inheritance).
    let api = work.path().join("plugin-api-0.2");
    std::fs::create_dir_all(&api).unwrap();
    let src = workspace_root().join("plugin-api/src");
    let dst = api.join("src");
    std::fs::create_dir_all(&dst).unwrap();
    for e in std::fs::read_dir(&src).unwrap().flatten() {
        std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
    }
    std::fs::write(
        api.join("Cargo.toml"),
        "[package]\nname = \"plugin-api\"\nversion = \"0.2.0\"\nedition = \"2021\"\n[lib]\nname = \"plugin_api\"\n\
         [dependencies]\nabi_stable = { version = \"0.11.3\", default-features = false }\n\
         serde = { version = \"1\", features = [\"derive\"] }\ntoml = \"0.8\"\n",
    )
    .unwrap();
    let lib = build_outside_crate(&workspace_root().join("tests/fixtures/misbehaving-plugin"), work.path(), Some(&api));
    let err = PluginLibrary::open(&lib).unwrap_err();
    match &err {
        LoadError::Version { plugin, host, .. } => {
            assert_eq!(plugin, "0.2.0");
            assert_eq!(host, plugin_api::ABI_VERSION);
        }
        other => panic!("expected a version error, got {other}"),
    }
    assert!(
        err.to_string().contains(&format!("rebuild the plugin against plugin-api {}", plugin_api::ABI_VERSION)),
        "{err}"
    );
}
