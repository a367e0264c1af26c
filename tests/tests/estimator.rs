//! The CB-WCE with real backbone plugins (cnn, gcn) on problems whose answer is known, no SUMO:
//! a synthetic reward in which one demand group is hard must pull the estimator's weight onto
//! that group; the backbones' shapes, errors and checkpoints through the plugin boundary.
use host::env::WindowSummary;
use host::estimator::{Estimator, EstimatorConfig, Transition};
use host::plugin::PluginLibrary;
use integration_tests::plugin_lib;
use plugin_api::testing;

fn grid() -> plugin_api::EnvSpec {
    let mut s = testing::grid_spec(5, 5);
    s.n_groups = 11;
    s
}

fn estimator(backbone: &str, backbone_config: &str, config: &str, spec: &plugin_api::EnvSpec) -> Estimator {
    let lib = PluginLibrary::open(&plugin_lib(backbone)).unwrap();
    let cfg = EstimatorConfig::parse(config).unwrap();
    let input = cfg.backbone_input(spec).unwrap();
    let b = lib.backbone(spec, &input, backbone_config, 7).unwrap();
    Estimator::new(b, cfg, spec)
}

/// A window summary that differs by window position, as in a real episode.
fn summary(spec: &plugin_api::EnvSpec, w: usize) -> WindowSummary {
    let n = spec.agents.len();
    WindowSummary {
        speed: (0..n).map(|i| 5.0 + ((i * 7 + w * 3) % 11) as f32).collect(),
        density: (0..n).map(|i| ((i * 5 + w * 13) % 40) as f32).collect(),
        ..Default::default()
    }
}

/// The estimator's state at each of the 11 windows, from [`summary`].
fn window_states(est: &Estimator, spec: &plugin_api::EnvSpec) -> Vec<Vec<f32>> {
    let obs = testing::observation(spec);
    (0..11).map(|w| est.config().state(spec, &summary(spec, w), &obs)).collect()
}

/// The mean-action weight on group `k`, averaged over `states`.
fn mean_weight(est: &mut Estimator, states: &[Vec<f32>], k: usize) -> f64 {
    let w = est.mean_weights(&states.concat(), states.len()).unwrap();
    w.iter().map(|x| x[k]).sum::<f64>() / w.len() as f64
}

/// Window `w`'s tuple of an episode through `states`.
fn tuple(states: &[Vec<f32>], w: usize, sample: host::estimator::policy::Sample, reward: f64) -> Transition {
    let next_state = states[(w + 1) % states.len()].clone();
    Transition { state: states[w].clone(), sample, reward, window: w, next_state, advantage: None }
}

/// Trains on a bandit where the reward is 1000 · w_hard + noise; returns the mean-action weight
/// on `hard` over the window states, before and after.
fn train_bandit(est: &mut Estimator, spec: &plugin_api::EnvSpec, hard: usize, episodes: u64) -> (f64, f64) {
    let states = window_states(est, spec);
    let mean_on_hard = |est: &mut Estimator| mean_weight(est, &states, hard);
    let before = mean_on_hard(est);
    for ep in 0..episodes {
        let mut rng = host::estimator::rng(ep);
        for w in 0..11 {
            let (sample, _) = est.act(&states[w], &mut rng).unwrap();
            let noise = ((ep * 31 + w as u64 * 17) % 7) as f64 - 3.0;
            let reward = 1000.0 * sample.weights[hard] + 20.0 * noise;
            est.record(tuple(&states, w, sample, reward));
        }
        est.update(&mut host::estimator::rng(1000 + ep)).unwrap();
    }
    (before, mean_on_hard(est))
}

/// A bandit of rounds of `n` environments: the reward is 1000 · w_hard, plus a term common to
/// the round's environments at each window that is ten times larger (what common random numbers
/// leave shared: the seed's traffic), plus a little of each environment's own. Records through
/// the estimator's own path (paired rounds by round, otherwise window by window), one update per
/// episode; returns the mean-action weight on `hard`, before and after.
fn train_rounds(est: &mut Estimator, spec: &plugin_api::EnvSpec, hard: usize, rounds: u64, n: u64) -> (f64, f64) {
    let states = window_states(est, spec);
    let mean_on_hard = |est: &mut Estimator| mean_weight(est, &states, hard);
    let before = mean_on_hard(est);
    for r in 0..rounds {
        let mut round = Vec::new();
        for i in 0..n {
            let mut rng = host::estimator::rng(r * n + i);
            let mut ts = Vec::new();
            for w in 0..11 {
                let (sample, _) = est.act(&states[w], &mut rng).unwrap();
                let common = 10_000.0 * ((((r * 37 + w as u64 * 11) % 13) as f64) / 6.0 - 1.0);
                let own = 20.0 * (((r * 31 + i * 7 + w as u64 * 17) % 7) as f64 - 3.0);
                let reward = 1000.0 * sample.weights[hard] + common + own;
                let t = tuple(&states, w, sample, reward);
                if est.records_by_round() {
                    ts.push(t);
                } else {
                    est.record(t);
                }
            }
            round.push(ts);
        }
        if est.records_by_round() {
            est.record_round(round);
        }
        for i in 0..n {
            est.update(&mut host::estimator::rng(1000 + r * n + i)).unwrap();
        }
    }
    (before, mean_on_hard(est))
}

#[test]
fn paired_rounds_learn_through_noise_the_round_shares() {
    let spec = grid();
    let mut running = estimator("cnn", "", "", &spec);
    let (before, unpaired) = train_rounds(&mut running, &spec, 6, 75, 4);
    let mut paired = estimator("cnn", "", "advantage = \"paired\"", &spec);
    let (_, learnt) = train_rounds(&mut paired, &spec, 6, 75, 4);
    let mut rtg = estimator("cnn", "", "advantage = \"paired\"\ncredit = \"return-to-go\"", &spec);
    let (_, learnt_rtg) = train_rounds(&mut rtg, &spec, 6, 75, 4);
    eprintln!(
        "hard group: {before:.3} -> running {unpaired:.3}, paired {learnt:.3}, paired return-to-go {learnt_rtg:.3}"
    );
    assert!(learnt > 2.5 * before, "paired: the weight on the hard group only went {before:.3} -> {learnt:.3}");
    assert!(learnt > 2.0 * unpaired, "paired {learnt:.3} is not clearly above running {unpaired:.3}");
    // Return-to-go credits a window with later windows' rewards too (noise here, since the
    // reward has no carry-over), and still learns the hard group.
    assert!(learnt_rtg > 1.5 * before, "paired return-to-go: {before:.3} -> {learnt_rtg:.3}");
}

#[test]
fn cnn_estimator_learns_which_group_is_hard_with_its_defaults() {
    let spec = grid();
    let mut est = estimator("cnn", "", "", &spec);
    let (before, after) = train_bandit(&mut est, &spec, 6, 300);
    eprintln!("cnn: {before:.3} -> {after:.3}");
    assert!((before - 1.0 / 11.0).abs() < 0.05, "starts near uniform: {before}");
    assert!(after > 2.5 * before, "weight on the hard group only went {before:.3} -> {after:.3}");
}

#[test]
fn gcn_and_the_dirichlet_policy_learn_it_too() {
    let spec = grid();
    let mut est = estimator("gcn", "", "", &spec);
    let (before, after) = train_bandit(&mut est, &spec, 2, 600);
    eprintln!("gcn: {before:.3} -> {after:.3}");
    assert!(after > 2.5 * before, "gcn: {before:.3} -> {after:.3}");
    let mut est = estimator("cnn", "", "policy = \"dirichlet\"", &spec);
    let (before, after) = train_bandit(&mut est, &spec, 9, 300);
    eprintln!("dirichlet: {before:.3} -> {after:.3}");
    assert!(after > 2.0 * before, "dirichlet: {before:.3} -> {after:.3}");
}

#[test]
fn checkpoints_round_trip_and_are_checked() {
    let spec = grid();
    let mut a = estimator("cnn", "", "", &spec);
    train_bandit(&mut a, &spec, 0, 3);
    let dir = tempfile::tempdir().unwrap();
    a.save(dir.path()).unwrap();
    let mut b = estimator("cnn", "", "", &spec);
    b.load(dir.path()).unwrap();
    assert!(a.state == b.state, "the estimator state changed in a save/load round trip");
    let s = vec![0.3f32; 50];
    assert_eq!(a.mean_weights(&s, 1).unwrap(), b.mean_weights(&s, 1).unwrap());
    // Resumed updates are identical.
    let ua = a.update(&mut host::estimator::rng(5)).unwrap();
    let ub = b.update(&mut host::estimator::rng(5)).unwrap();
    assert_eq!(ua.objective, ub.objective);
    assert_eq!(a.mean_weights(&s, 1).unwrap(), b.mean_weights(&s, 1).unwrap());
    // Another backbone refuses the checkpoint, naming both.
    let mut g = estimator("gcn", "", "", &spec);
    let err = format!("{:#}", g.load(dir.path()).unwrap_err());
    assert!(err.contains("`cnn`") && err.contains("`gcn`"), "{err}");
}

#[test]
fn backbone_errors_are_clear() {
    let spec = grid();
    let cnn = PluginLibrary::open(&plugin_lib("cnn")).unwrap();
    let cfg = EstimatorConfig::default();
    let input = cfg.backbone_input(&spec).unwrap();
    // Unknown and out-of-range fields.
    let e = cnn.backbone(&spec, &input, "kernel = 5", 1).err().unwrap().to_string();
    assert!(e.contains("cnn") && e.contains("kernel"), "{e}");
    let e = cnn.backbone(&spec, &input, "lr = -1.0", 1).err().unwrap().to_string();
    assert!(e.contains("lr"), "{e}");
    // cnn needs a grid.
    let mut general = spec.clone();
    general.layout = plugin_api::Layout::General;
    let e = cnn.backbone(&general, &input, "", 1).err().unwrap().to_string();
    assert!(e.contains("not a grid") && e.contains("gcn"), "{e}");
    // A controller library is not a backbone, and a backbone is not a controller.
    let ft = PluginLibrary::open(&plugin_lib("fixed-time")).unwrap();
    let e = ft.backbone(&spec, &input, "", 1).err().unwrap().to_string();
    assert!(e.contains("not an estimator backbone"), "{e}");
    let e = cnn.controller(&spec, "", 1).err().unwrap().to_string();
    assert!(e.contains("not a controller"), "{e}");
    // The host checks the output size K.
    let mut wrong = input.clone();
    wrong.outputs = 5;
    let mut b = cnn.backbone(&spec, &wrong, "", 1).unwrap();
    let out = b.forward(&[0.0; 50], 1).unwrap();
    assert_eq!(out.len(), 5);
    let mut est = Estimator::new(b, cfg, &spec);
    let e = format!("{:#}", est.act(&[0.0; 50], &mut host::estimator::rng(1)).unwrap_err());
    assert!(e.contains("5 logits") && e.contains("K = 11"), "{e}");
}

#[test]
fn the_trust_region_bounds_each_update_and_slows_the_collapse() {
    let spec = grid();
    let adam = "optimizer = \"adam\"\nlr = 1e-3\n";
    let mut est = estimator("cnn", adam, "updates_per_episode = 8\nmax_update_kl = 0.001", &spec);
    let states = window_states(&est, &spec);
    let flat: Vec<f32> = states.concat();
    let mut stopped = 0;
    for ep in 0..10u64 {
        let mut rng = host::estimator::rng(ep);
        for w in 0..11 {
            let (sample, _) = est.act(&states[w], &mut rng).unwrap();
            let reward = 1000.0 * sample.weights[4];
            est.record(tuple(&states, w, sample, reward));
        }
        let before = est.mean_weights(&flat, 11).unwrap();
        let u = est.update(&mut host::estimator::rng(1000 + ep)).unwrap();
        let after = est.mean_weights(&flat, 11).unwrap();
        // The report's KL is the one measured on the first minibatch: while the buffer holds at
        // most one batch (44 windows, 4 episodes), every buffered state, so the KL between these two.
        if (1..=3).contains(&ep) {
            assert!((u.kl - host::estimator::mean_kl(&before, &after)).abs() < 1e-9, "episode {ep}: {u:?}");
        }
        // Steps stop at the first that leaves the region; all 8 run only inside it.
        assert!(u.steps == 8 || u.kl > 0.001, "episode {ep}: {} steps with KL {}", u.steps, u.kl);
        stopped += usize::from(u.steps < 8);
    }
    assert!(stopped > 0, "the trust region never stopped an update");
    // The hard group is the right vertex here: both get there, the region more slowly.
    let mut fast = estimator("cnn", adam, "updates_per_episode = 8", &spec);
    let (before, fast_after) = train_bandit(&mut fast, &spec, 4, 8);
    let mut slow = estimator("cnn", adam, "updates_per_episode = 8\nmax_update_kl = 0.001", &spec);
    let (_, slow_after) = train_bandit(&mut slow, &spec, 4, 8);
    eprintln!("after 8 episodes: {before:.3} -> {fast_after:.3} without the region, {slow_after:.3} with 0.001");
    assert!(slow_after > before, "with the region it still learns: {before:.3} -> {slow_after:.3}");
    assert!(slow_after < fast_after - 0.1, "the region did not slow it: {slow_after:.3} vs {fast_after:.3}");
}

#[test]
fn the_pull_to_uniform_keeps_a_fast_estimator_off_the_vertex() {
    // The fast setting of docs/results.md (Adam 1e-3, 8 steps an episode) collapses onto the hard
    // group; with kl_to_uniform it still leans towards that group but keeps weight elsewhere.
    let spec = grid();
    let adam = "optimizer = \"adam\"\nlr = 1e-3\n";
    let mut plain = estimator("cnn", adam, "updates_per_episode = 8", &spec);
    let (before, collapsed) = train_bandit(&mut plain, &spec, 4, 40);
    let mut held = estimator("cnn", adam, "updates_per_episode = 8\nkl_to_uniform = 40.0", &spec);
    let (_, kept) = train_bandit(&mut held, &spec, 4, 40);
    eprintln!("fast: {before:.3} -> {collapsed:.3} without the pull to uniform, {kept:.3} with kl_to_uniform = 40");
    assert!(collapsed > 0.9, "without the term the fast estimator collapses: {collapsed}");
    // β = 40 sits just past the threshold of docs/estimator.md, where the CPU's float kernels move
    // the end weight (0.206, 0.128 and 0.097 on three machines, from 0.086): a step towards the
    // hard group, of a size no test can fix, is what holds on all of them (β = 100 ends at about
    // 0.10, no pull at all at 1.0).
    assert!(kept > before, "with it, it still leans towards the hard group: {before:.3} -> {kept:.3}");
    assert!(kept < 0.5, "with it, it stays off the vertex: {kept:.3} vs {collapsed:.3}");
}
