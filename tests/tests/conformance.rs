//! The ABI conformance suite, run on every controller library of the workspace through the host's
//! loader (no SUMO: a grid-shaped spec from plugin_api::testing). Each plugin must: accept its own
//! documented default config, reject unknown fields naming the plugin and the field, give one
//! in-range action per agent in both modes across window ends, turn malformed input into an error
//! (never an abort), reproduce its actions from a checkpoint and from a seed.
use host::plugin::{Controller, PluginLibrary};
use integration_tests::plugin_lib;
use plugin_api::{testing, ActMode, EnvSpec, ErrorKind, Observation};

const CONTROLLERS: [&str; 7] = ["fixed-time", "max-pressure", "greedy", "ia2c", "ma2c", "ppo", "iql-lr"];

fn spec() -> EnvSpec {
    testing::grid_spec(3, 3)
}

fn open(name: &str) -> PluginLibrary {
    PluginLibrary::open(&plugin_lib(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Runs `steps` decisions (an end of window every 120), returning the actions.
fn drive(c: &mut Controller, spec: &EnvSpec, steps: usize, mode: ActMode, seed: u64) -> Vec<Vec<u32>> {
    c.start_episode(seed).unwrap();
    let mut all = Vec::new();
    for t in 0..steps {
        let obs = testing::varied_observation(spec, t as u64 + 1);
        let actions = c.act(&obs, mode).unwrap();
        let rewards: Vec<f32> = (0..spec.agents.len()).map(|a| -(((t + a) % 7) as f32)).collect();
        let next = testing::varied_observation(spec, t as u64 + 2);
        c.observe(&rewards, &next, t + 1 == steps).unwrap();
        if (t + 1) % 120 == 0 {
            c.end_window().unwrap();
        }
        all.push(actions);
    }
    all
}

#[test]
fn every_controller_accepts_its_documented_defaults_and_acts_in_range() {
    let spec = spec();
    for name in CONTROLLERS {
        let lib = open(name);
        assert_eq!(lib.name(), name);
        let schema = lib.manifest.config_schema.to_string();
        assert!(!schema.is_empty(), "{name} documents no config");
        let mut c =
            lib.controller(&spec, &schema, 1).unwrap_or_else(|e| panic!("{name} rejects its own defaults: {e}"));
        for mode in [ActMode::Train, ActMode::Eval] {
            for actions in drive(&mut c, &spec, 130, mode, 3) {
                assert_eq!(actions.len(), spec.agents.len(), "{name}");
                for (a, &x) in actions.iter().enumerate() {
                    assert!((x as usize) < spec.agents[a].n_actions(), "{name}: action {x} of agent {a}");
                }
            }
        }
    }
}

/// The real Monaco spec (from ../shared; skipped without it): 28 agents with 2 to 6 actions,
/// 2 to 11 lanes each, no wait feature, an irregular neighbour graph.
#[test]
fn every_controller_acts_in_range_on_monacos_heterogeneous_agents() {
    let Some(net) = integration_tests::shared_data("monaco/most.net.xml") else { return };
    let scenario = networks::monaco::build_from(net.parent().unwrap()).unwrap();
    let spec = host::env::TrafficEnv::new(scenario).unwrap().spec().clone();
    for name in CONTROLLERS {
        let lib = open(name);
        let schema = lib.manifest.config_schema.to_string();
        let mut c = lib.controller(&spec, &schema, 1).unwrap_or_else(|e| panic!("{name} on Monaco: {e}"));
        for mode in [ActMode::Train, ActMode::Eval] {
            for actions in drive(&mut c, &spec, 130, mode, 3) {
                for (a, &x) in actions.iter().enumerate() {
                    assert!((x as usize) < spec.agents[a].n_actions(), "{name}: action {x} of agent {a}");
                }
            }
        }
    }
}

#[test]
fn unknown_config_fields_are_rejected_naming_plugin_and_field() {
    for name in CONTROLLERS {
        let err = open(name)
            .controller(&spec(), "no_such_field = 1\n", 1)
            .err()
            .unwrap_or_else(|| panic!("{name} accepted it"));
        let text = err.to_string();
        assert!(text.contains(name) && text.contains("no_such_field"), "{name}: {text}");
    }
}

#[test]
fn malformed_observations_are_errors_not_aborts() {
    let spec = spec();
    for name in CONTROLLERS {
        let mut c = open(name).controller(&spec, "", 1).unwrap();
        c.start_episode(1).unwrap();
        // Fewer agents than the spec.
        let small = testing::observation(&testing::grid_spec(2, 2));
        assert!(c.act(&small, ActMode::Eval).is_err(), "{name} accepted an observation of 4 agents");
        // Offsets that point past the data: reading it panics inside the plugin, which must come
        // back as an error. (Plugins that ignore observations may return actions; no abort either way.)
        let mut c = open(name).controller(&spec, "", 1).unwrap();
        c.start_episode(1).unwrap();
        let mut broken: Observation = testing::observation(&spec);
        broken.lanes.truncate(3);
        if let Err(e) = c.act(&broken, ActMode::Eval) {
            assert!(matches!(e.kind, ErrorKind::Panic | ErrorKind::Incompatible), "{name}: {e}");
        }
    }
}

#[test]
fn a_checkpoint_reproduces_the_actions() {
    let spec = spec();
    for name in CONTROLLERS {
        let lib = open(name);
        let mut a = lib.controller(&spec, "", 5).unwrap();
        // Train past a window end so learners have changed their parameters.
        drive(&mut a, &spec, 130, ActMode::Train, 7);
        let bytes = a.save().unwrap();
        let mut b = lib.controller(&spec, "", 99).unwrap();
        b.load(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (xa, xb) = (drive(&mut a, &spec, 30, ActMode::Eval, 11), drive(&mut b, &spec, 30, ActMode::Eval, 11));
        assert_eq!(xa, xb, "{name}: actions after save -> load differ");
        if lib.manifest.learns {
            let err = b.load(b"not a checkpoint").unwrap_err();
            assert_eq!(err.kind, ErrorKind::Checkpoint, "{name}: {err}");
            // A checkpoint for another network shape is refused.
            let other = lib.controller(&testing::grid_spec(2, 2), "", 1).unwrap();
            let err = b.load(&other.save().unwrap()).unwrap_err();
            assert_eq!(err.kind, ErrorKind::Checkpoint, "{name}: {err}");
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_actions_and_learning() {
    let spec = spec();
    for name in CONTROLLERS {
        let lib = open(name);
        let run = |seed: u64| {
            let mut c = lib.controller(&spec, "", seed).unwrap();
            let mut actions = drive(&mut c, &spec, 250, ActMode::Train, 3);
            actions.extend(drive(&mut c, &spec, 20, ActMode::Eval, 4));
            actions
        };
        let a = run(1);
        assert_eq!(a, run(1), "{name}: same seed, different actions");
        if lib.manifest.learns {
            assert_ne!(a, run(2), "{name}: the creation seed changes nothing");
        }
    }
}
