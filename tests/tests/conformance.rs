//! The ABI conformance suite, run on every plugin library of the workspace through the host's
//! loader (no SUMO: a grid-shaped spec from plugin_api::testing). Each controller must: accept its
//! own documented default config, reject unknown fields naming the plugin and the field, give one
//! in-range action per agent in both modes across window ends, turn malformed input into an error
//! (never an abort), reproduce its actions from a checkpoint and from a seed. Each estimator
//! backbone must do the same for its logits, and descend along the gradient it is given.
use host::plugin::{Backbone, Controller, PluginLibrary};
use integration_tests::plugin_lib;
use plugin_api::{testing, ActMode, BackboneSpec, EnvSpec, ErrorKind, Observation};

const CONTROLLERS: [&str; 8] =
    ["fixed-time", "max-pressure", "greedy", "network-program", "ia2c", "ma2c", "ppo", "iql-lr"];
/// The controllers that read the lanes of an observation (fixed-time runs on the clock alone,
/// network-program leaves the lights to SUMO).
const READ_LANES: [&str; 6] = ["max-pressure", "greedy", "ia2c", "ma2c", "ppo", "iql-lr"];
const BACKBONES: [&str; 2] = ["cnn", "gcn"];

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
/// 2 to 11 lanes each, no wait feature, an irregular neighbour graph. Each controller runs with its
/// defaults and, where the plugin ships one, with its `monaco.toml`.
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn every_controller_acts_in_range_on_monacos_heterogeneous_agents() {
    let net = integration_tests::shared_data("monaco/most.net.xml");
    let scenario = networks::monaco::build_from(net.parent().unwrap()).unwrap();
    let spec = host::env::TrafficEnv::new(scenario).unwrap().spec().clone();
    let mut monaco_configs = 0;
    for name in CONTROLLERS {
        let lib = open(name);
        let mut configs = vec![("defaults".to_string(), lib.manifest.config_schema.to_string())];
        let monaco_toml = integration_tests::workspace_root().join("plugins").join(name).join("monaco.toml");
        if let Ok(text) = std::fs::read_to_string(&monaco_toml) {
            configs.push((monaco_toml.display().to_string(), text));
            monaco_configs += 1;
        }
        for (which, text) in configs {
            let mut c =
                lib.controller(&spec, &text, 1).unwrap_or_else(|e| panic!("{name} on Monaco with {which}: {e}"));
            for mode in [ActMode::Train, ActMode::Eval] {
                for actions in drive(&mut c, &spec, 130, mode, 3) {
                    for (a, &x) in actions.iter().enumerate() {
                        assert!((x as usize) < spec.agents[a].n_actions(), "{name}: action {x} of agent {a}");
                    }
                }
            }
        }
    }
    // The four learners ship one each.
    assert_eq!(monaco_configs, 4);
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
        // Offsets that point past the data: a plugin that reads lanes must come back with an
        // error (a caught panic or its own check), never an abort and never actions made up
        // from out-of-range reads; one that ignores lanes acts as usual.
        let mut c = open(name).controller(&spec, "", 1).unwrap();
        c.start_episode(1).unwrap();
        let mut broken: Observation = testing::observation(&spec);
        broken.lanes.truncate(3);
        match c.act(&broken, ActMode::Eval) {
            Err(e) => {
                assert!(READ_LANES.contains(&name), "{name} ignores lanes yet refused: {e}");
                assert!(matches!(e.kind(), ErrorKind::Panic | ErrorKind::Incompatible), "{name}: {e}");
            }
            Ok(actions) => {
                assert!(!READ_LANES.contains(&name), "{name} acted on an observation with 3 of its lane values");
                assert_eq!(actions.len(), spec.agents.len(), "{name}");
            }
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
            assert_eq!(err.kind(), ErrorKind::Checkpoint, "{name}: {err}");
            // A checkpoint for another network shape is refused.
            let other = lib.controller(&testing::grid_spec(2, 2), "", 1).unwrap();
            let err = b.load(&other.save().unwrap()).unwrap_err();
            assert_eq!(err.kind(), ErrorKind::Checkpoint, "{name}: {err}");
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

fn backbone_input(spec: &EnvSpec) -> BackboneSpec {
    BackboneSpec {
        features_per_node: 2,
        feature_names: vec!["speed".into(), "density".into()].into(),
        outputs: spec.n_groups,
    }
}

fn backbone_spec() -> EnvSpec {
    let mut s = testing::grid_spec(5, 5);
    s.n_groups = 11;
    s
}

/// `batch` states of the spec's size, varied by `salt`.
fn states(spec: &EnvSpec, batch: usize, salt: usize) -> Vec<f32> {
    (0..batch * spec.agents.len() * 2).map(|i| (((i * 7 + salt * 13) % 17) as f32) / 17.0).collect()
}

fn new_backbone(name: &str, config: &str, seed: u64) -> Result<Backbone, String> {
    let spec = backbone_spec();
    open(name).backbone(&spec, &backbone_input(&spec), config, seed).map_err(|e| e.to_string())
}

#[test]
fn every_backbone_accepts_its_defaults_and_rejects_unknown_fields() {
    for name in BACKBONES {
        let lib = open(name);
        assert_eq!(lib.name(), name);
        let schema = lib.manifest.config_schema.to_string();
        assert!(!schema.is_empty(), "{name} documents no config");
        new_backbone(name, &schema, 1).unwrap_or_else(|e| panic!("{name} rejects its own defaults: {e}"));
        let err = new_backbone(name, "no_such_field = 1\n", 1).err().unwrap_or_else(|| panic!("{name} accepted it"));
        assert!(err.contains(name) && err.contains("no_such_field"), "{name}: {err}");
        // A controller library is no backbone, and the other way round.
        assert!(open("ppo").backbone(&backbone_spec(), &backbone_input(&backbone_spec()), "", 1).is_err());
        assert!(lib.controller(&backbone_spec(), "", 1).is_err(), "{name} made a controller");
    }
}

#[test]
fn every_backbone_gives_k_finite_logits_per_state_and_descends_its_gradient() {
    let spec = backbone_spec();
    for name in BACKBONES {
        let mut b = new_backbone(name, "", 3).unwrap();
        let x = states(&spec, 4, 1);
        let logits = b.forward(&x, 4).unwrap();
        assert_eq!(logits.len(), 4 * 11, "{name}");
        assert!(logits.iter().all(|v| v.is_finite()), "{name}");
        // The loss 0.5 * |logits|^2 has gradient = logits: a step must lower it.
        let loss = |l: &[f32]| l.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>() / 2.0;
        let before = loss(&logits);
        b.apply_gradient(&x, 4, &logits).unwrap();
        let after = loss(&b.forward(&x, 4).unwrap());
        assert!(after < before, "{name}: loss {before} -> {after} after a step along its gradient");
        // Malformed input is an error, not an abort.
        assert!(b.forward(&x[..x.len() - 1], 4).is_err(), "{name} took a state too short");
        assert!(b.apply_gradient(&x, 4, &logits[..3]).is_err(), "{name} took a gradient of 3 numbers");
    }
}

#[test]
fn a_backbone_checkpoint_reproduces_its_logits_and_seeds_decide_its_start() {
    let spec = backbone_spec();
    let x = states(&spec, 2, 5);
    for name in BACKBONES {
        let mut a = new_backbone(name, "", 3).unwrap();
        let grad = vec![0.5f32; 2 * 11];
        a.apply_gradient(&x, 2, &grad).unwrap();
        let bytes = a.save().unwrap();
        let mut b = new_backbone(name, "", 99).unwrap();
        assert_ne!(a.forward(&x, 2).unwrap(), b.forward(&x, 2).unwrap(), "{name}: the seed changes nothing");
        b.load(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(a.forward(&x, 2).unwrap(), b.forward(&x, 2).unwrap(), "{name}: logits after save -> load differ");
        // And they keep learning alike (the optimiser state came along).
        a.apply_gradient(&x, 2, &grad).unwrap();
        b.apply_gradient(&x, 2, &grad).unwrap();
        assert_eq!(a.forward(&x, 2).unwrap(), b.forward(&x, 2).unwrap(), "{name}: optimiser state lost");
        assert_eq!(
            new_backbone(name, "", 3).unwrap().forward(&x, 2).unwrap(),
            new_backbone(name, "", 3).unwrap().forward(&x, 2).unwrap()
        );
        let err = b.load(b"not a checkpoint").unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Checkpoint, "{name}: {err}");
        let mut small = testing::grid_spec(4, 4);
        small.n_groups = 11;
        let other = open(name).backbone(&small, &backbone_input(&small), "", 1).unwrap();
        let err = b.load(&other.save().unwrap()).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Checkpoint, "{name}: {err}");
    }
}
