//! Every learning controller, loaded as a plugin, on a problem whose answer is known: one agent,
//! two actions, reward 1 for action 0 and 0 for action 1 (scaled into the plugin's reward range).
//! After a few hundred decisions each must choose action 0 most of the time. This catches sign
//! errors, rewards credited to the wrong step and updates that never reach the parameters.
use integration_tests::plugin_lib;
use plugin_api::{features, testing, ActMode};

fn share_of_action_0(name: &str, config: &str, windows: usize) -> f64 {
    let lib = host::plugin::PluginLibrary::open(&plugin_lib(name)).unwrap();
    let a = testing::agent("j", &["Gr", "rG"], &[(0, 0), (1, 0)]);
    let spec = testing::spec(vec![a], &[features::WAVE, features::WAIT]);
    let obs = testing::varied_observation(&spec, 1);
    let mut c = lib.controller(&spec, config, 1).unwrap();
    c.start_episode(1).unwrap();
    let mut last = Vec::new();
    for w in 0..windows {
        for _ in 0..120 {
            let act = c.act(&obs, ActMode::Train).unwrap()[0];
            // The host's rewards are negative costs: action 1 costs 300 per step, action 0 nothing.
            let r = if act == 0 { 0.0 } else { -300.0 };
            c.observe(&[r], &obs, false).unwrap();
            if w + 1 == windows {
                last.push(act);
            }
        }
        c.end_window().unwrap();
    }
    last.iter().filter(|&&a| a == 0).count() as f64 / last.len() as f64
}

#[test]
fn ppo_learns_the_better_action_with_its_defaults() {
    let share = share_of_action_0("ppo", "", 60);
    assert!(share > 0.8, "ppo: action 0 in only {:.0} % of the last window", share * 100.0);
}

#[test]
fn a2c_learns_the_better_action() {
    // With the defaults (TF1 RMSProp, whose second-moment slots start at 1, and rewards / 3000)
    // A2C's first hundreds of updates are tiny steps; a larger learning rate and reward scale make
    // the same algorithm visibly learn within 100 updates.
    for name in ["ia2c", "ma2c"] {
        let share = share_of_action_0(name, "reward_norm = 150.0\nlr = 0.01", 100);
        assert!(share > 0.8, "{name}: action 0 in only {:.0} % of the last window", share * 100.0);
    }
}

#[test]
fn iql_lr_learns_the_better_action() {
    // Exploration decays over 2000 decisions instead of 5e5 so the test is short.
    let share = share_of_action_0("iql-lr", "epsilon_decay_steps = 2000\nlr = 0.01", 30);
    assert!(share > 0.8, "iql-lr: action 0 in only {:.0} % of the last window", share * 100.0);
}

/// Nine agents on a 3x3 grid spec, agent a rewarded for action a mod 5: each must learn its own
/// best action, which fails if agents' data, parameters or rewards get mixed up.
fn multi_agent_share(name: &str, config: &str, windows: usize) -> f64 {
    let lib = host::plugin::PluginLibrary::open(&plugin_lib(name)).unwrap();
    let spec = testing::grid_spec(3, 3);
    let n = spec.agents.len();
    let mut c = lib.controller(&spec, config, 1).unwrap();
    c.start_episode(1).unwrap();
    let (mut hits, mut total) = (0, 0);
    for w in 0..windows {
        for t in 0..120u64 {
            let obs = testing::varied_observation(&spec, t % 7);
            let acts = c.act(&obs, ActMode::Train).unwrap();
            let r: Vec<f32> = (0..n).map(|a| if acts[a] as usize == a % 5 { 0.0 } else { -300.0 }).collect();
            c.observe(&r, &testing::varied_observation(&spec, (t + 1) % 7), false).unwrap();
            if w + 1 == windows {
                hits += (0..n).filter(|&a| acts[a] as usize == a % 5).count();
                total += n;
            }
        }
        c.end_window().unwrap();
    }
    hits as f64 / total as f64
}

#[test]
fn each_agent_learns_its_own_best_action() {
    // Random choice would hit 20 %.
    let share = multi_agent_share("ppo", "", 60);
    assert!(share > 0.7, "ppo: agents chose their own best action in only {:.0} % of the last window", share * 100.0);
    // A linear Q that bootstraps from itself (no target network, as the authors) at γ = 0.99 and a
    // large step size drifts on varied inputs; γ = 0.5 keeps this plumbing check about plumbing.
    let share = multi_agent_share("iql-lr", "epsilon_decay_steps = 2000\nlr = 0.003\ngamma = 0.5", 60);
    assert!(share > 0.7, "iql-lr: {:.0} %", share * 100.0);
}
