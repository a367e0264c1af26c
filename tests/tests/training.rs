//! `host train` on the real grid: exact resume, checkpoints that evaluate, and bad input.
use integration_tests::{csv_column, csv_without, run_host, TIMINGS};
use serde_json::Value;
use std::path::Path;

fn curve(dir: &Path) -> Vec<Vec<String>> {
    csv_without(&dir.join("curve.csv"), &TIMINGS)
}

fn train(args: &[&str]) {
    let (code, _, stderr) = run_host(&[&["train"], args].concat());
    assert_eq!(code, 0, "host train {args:?} failed:\n{stderr}");
}

fn eval_report(plugin: &str, checkpoint: &Path, out: &Path) -> Value {
    let (ck, o) = (checkpoint.display().to_string(), out.display().to_string());
    let (code, _, stderr) = run_host(&[
        "eval",
        "--plugin",
        plugin,
        "--checkpoint",
        &ck,
        "--budget",
        "smoke",
        "--horizon",
        "600",
        "--out",
        &o,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let mut r: Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for c in r["controllers"].as_array_mut().unwrap() {
        c.as_object_mut().unwrap().remove("wall_s");
    }
    r
}

#[test]
fn a_resumed_run_continues_exactly() {
    // One 600 s window per episode keeps this short; the state that must survive is the same.
    // The resume extends the target from 2 episodes to 3, which moves a schedule defined as a
    // fraction of the training (IQL-LR's default ε): IQL-LR runs here with a fixed horizon, and
    // the next test resumes it with its default to an unchanged target.
    let fixed = tempfile::tempdir().unwrap();
    let iql = fixed.path().join("iql-lr.toml");
    std::fs::write(&iql, "epsilon_decay_steps = 600\n").unwrap();
    let iql = format!("iql-lr@{}", iql.display());
    for plugin in ["ppo", iql.as_str(), "ma2c"] {
        let dir = tempfile::tempdir().unwrap();
        let (straight, split) = (dir.path().join("straight"), dir.path().join("split"));
        let (s, p) = (straight.display().to_string(), split.display().to_string());
        train(&[
            "--plugin",
            plugin,
            "--windows",
            "3",
            "--episodes",
            "3",
            "--seed",
            "5",
            "--out",
            &s,
            "--checkpoint-every",
            "1",
        ]);
        train(&[
            "--plugin",
            plugin,
            "--windows",
            "3",
            "--episodes",
            "2",
            "--seed",
            "5",
            "--out",
            &p,
            "--checkpoint-every",
            "1",
        ]);
        train(&["--resume", &p, "--episodes", "3", "--seed", "5"]);
        assert_eq!(curve(&straight), curve(&split), "{plugin}: the resumed curve differs");
        assert_eq!(curve(&straight).len(), 4);
        let name = plugin.split('@').next().unwrap();
        let a = eval_report(name, &straight, &dir.path().join("eval-a"));
        let b = eval_report(name, &split, &dir.path().join("eval-b"));
        assert_eq!(
            a["controllers"][0]["groups"], b["controllers"][0]["groups"],
            "{plugin}: the resumed controller acts differently"
        );
    }
}

/// Per episode, the mean over its windows of a statistic the plugin reported (events.jsonl).
fn episode_stat(dir: &Path, name: &str) -> Vec<f64> {
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    events
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|v| v["kind"] == "episode")
        .map(|v| {
            let stats = v["data"]["stats"].as_array().unwrap().clone();
            let hit = stats.iter().find(|s| s[0] == name).unwrap_or_else(|| panic!("no {name} in {v}"));
            hit[1].as_f64().unwrap()
        })
        .collect()
}

/// IQL-LR's ε falls over half of the training decisions the host announces (the authors'
/// `epsilon_ratio = 0.5` of `total_step`), not over a fixed 500 000: by default it is the same
/// controller as one with the horizon fixed at half the phase. And a run killed mid-way and
/// resumed to the same target continues exactly.
#[test]
fn iql_lrs_epsilon_spans_half_of_the_phase_and_a_killed_run_resumes_exactly() {
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 4 episodes of 3 windows of 120 decisions: 1440 decisions, half of them 720.
    let args = |plugin: &str, out: &Path| -> Vec<String> {
        ["--plugin", plugin, "--windows", "1,2,3", "--episodes", "4", "--seed", "3", "--checkpoint-every", "1"]
            .iter()
            .map(|s| s.to_string())
            .chain(["--out".to_string(), out.display().to_string()])
            .collect()
    };
    let with_config = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        format!("iql-lr@{}", p.display())
    };
    let runs = [
        ("default", "iql-lr".to_string()),
        ("half", with_config("half.toml", "epsilon_decay_steps = 720\n")),
        ("paper", with_config("paper.toml", "epsilon_decay_steps = 500000\n")),
    ];
    for (out, plugin) in &runs {
        let a = args(plugin, &d.join(out));
        train(&a.iter().map(String::as_str).collect::<Vec<_>>());
    }
    let (default, half, paper) = (d.join("default"), d.join("half"), d.join("paper"));
    assert_eq!(curve(&default), curve(&half), "the default ε is not half of the announced phase");
    assert_ne!(curve(&default), curve(&paper), "the phase's length did not reach the plugin");
    // By hand: in episode 1 the windows end at 120, 240 and 360 decisions, where
    // ε = 1 - 0.99 * t / 720 = 0.835, 0.67, 0.505 (mean 0.67); episodes 3 and 4 lie past 720 (0.01).
    let eps = episode_stat(&default, "train/epsilon");
    assert_eq!(eps.len(), 4);
    assert!((eps[0] - 0.67).abs() < 1e-9, "{eps:?}");
    assert!(eps[2..].iter().all(|e| (e - 0.01).abs() < 1e-12), "{eps:?}");
    let eps = episode_stat(&paper, "train/epsilon");
    assert!((eps[0] - (1.0 - 0.99 * 240.0 / 500_000.0)).abs() < 1e-9, "{eps:?}");

    // Killed once its first checkpoint is written, then resumed: the same four episodes.
    let killed = d.join("killed");
    let mut first = Command::new(integration_tests::host_bin())
        .arg("train")
        .args(args("iql-lr", &killed))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !killed.join("checkpoints/latest").exists() {
        assert!(start.elapsed() < Duration::from_secs(300), "the run wrote no checkpoint");
        assert!(first.try_wait().unwrap().is_none(), "the run ended early");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(first.try_wait().unwrap().is_none(), "the run finished before it could be killed");
    first.kill().unwrap();
    first.wait().unwrap();
    let before = std::fs::read_to_string(killed.join("checkpoints/latest")).unwrap();
    assert_ne!(before.trim(), "ep000004", "the run finished before it was killed");
    train(&["--resume", &killed.display().to_string()]);
    assert_eq!(curve(&killed), curve(&default), "the resumed run differs from the straight one");
}

#[test]
fn training_writes_checkpoints_curve_and_events() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = out.display().to_string();
    let (code, _, log) = run_host(&[
        "train",
        "--plugin",
        "ia2c",
        "--windows",
        "1,2",
        "--episodes",
        "2",
        "--out",
        &o,
        "--checkpoint-every",
        "1",
    ]);
    assert_eq!(code, 0, "{log}");
    // stderr is a pipe here, as under nohup: one plain line per episode, each with the stage,
    // the episode's queue and reward, elapsed and ETA.
    let lines: Vec<&str> =
        log.lines().filter(|l| l.starts_with("[stage 1/1 · Phase I (baseline) of `ia2c`] episode ")).collect();
    assert_eq!(lines.len(), 2, "{log}");
    for (i, l) in lines.iter().enumerate() {
        assert!(l.contains(&format!("episode {}/2:", i + 1)), "{l}");
        for field in ["queue ", "reward ", "elapsed ", "eta "] {
            assert!(l.contains(field), "{field:?} missing in {l}");
        }
    }
    assert!(lines[1].contains("eta 0s"), "the last episode leaves nothing: {}", lines[1]);
    let latest = std::fs::read_to_string(out.join("checkpoints/latest")).unwrap();
    assert_eq!(latest.trim(), "ep000002");
    let state: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("checkpoints/ep000002/state.json")).unwrap()).unwrap();
    assert_eq!(state["episode"], 2);
    assert_eq!(state["steps"], 2 * 2 * 120);
    assert_eq!(state["plugin"], "ia2c");
    let events = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
    assert_eq!(events.lines().count(), 2);
    assert!(events.contains("loss/policy"), "{events}");
    let spec: Value = serde_json::from_str(&std::fs::read_to_string(out.join("phase.json")).unwrap()).unwrap();
    assert_eq!(spec["windows"], serde_json::json!([1, 2]));
    let (code, status, stderr) = run_host(&["status", &o]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        status.starts_with(&format!("{o}: host train of ia2c on grid5x5 (phase baseline, seed 42)\n  finished\n")),
        "{status}"
    );
    assert!(status.contains("episodes  done (2 episodes)"), "{status}");
    // A finished run asked to continue to the same target does nothing.
    let (code, _, stderr) = run_host(&["train", "--resume", &o]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stderr.contains("already trained for 2 episodes"), "{stderr}");
}

fn fails_with(args: &[&str], needles: &[&str]) {
    let (code, _, stderr) = run_host(args);
    assert_eq!(code, 1, "{args:?} should fail:\n{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: expected {n:?} in:\n{stderr}");
    }
}

#[test]
fn bad_training_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = d.join("ppo-run");
    let r = run.display().to_string();
    fails_with(&["train", "--plugin", "fixed-time", "--episodes", "1"], &["does not learn"]);
    fails_with(
        &["train", "--plugin", "ppo", "--phase", "robust", "--episodes", "1"],
        &["starts from a trained controller", "--controller-from"],
    );
    fails_with(&["train", "--plugin", "ppo", "--phase", "adversarial", "--episodes", "1"], &["unknown --phase"]);
    fails_with(
        &["train", "--plugin", "ppo", "--windows", "13", "--episodes", "1", "--out", &r],
        &["group 13 is not a training group"],
    );
    fails_with(&["train", "--resume", &d.join("nothing").display().to_string()], &["--resume", "train.json"]);
    train(&["--plugin", "ppo", "--windows", "1", "--episodes", "1", "--out", &r]);
    fails_with(
        &["train", "--plugin", "ppo", "--windows", "1", "--episodes", "2", "--out", &r],
        &["already holds a training run", "--resume"],
    );
    let cfg = d.join("lr.toml");
    std::fs::write(&cfg, "lr = 0.1\n").unwrap();
    let other = format!("ppo@{}", cfg.display());
    fails_with(&["train", "--resume", &r, "--plugin", &other, "--episodes", "2"], &["cannot resume", "config"]);
    fails_with(&["train", "--resume", &r, "--seed", "9", "--episodes", "2"], &["cannot resume", "--seed 42"]);
    fails_with(&["eval", "--plugin", "ppo", "--budget", "smoke"], &["learning controller", "--checkpoint"]);
    fails_with(
        &["eval", "--plugin", "ia2c", "--checkpoint", &r, "--budget", "smoke"],
        &["of plugin `ppo`, not `ia2c`"],
    );
    let small = d.join("small.toml");
    std::fs::write(&small, "lstm = 16\n").unwrap();
    let resized = format!("ppo@{}", small.display());
    fails_with(&["eval", "--plugin", &resized, "--checkpoint", &r, "--budget", "smoke"], &["checkpoint", "shape"]);
    fails_with(
        &["eval", "--plugin", "ppo", "--checkpoint", &d.display().to_string()],
        &["neither a checkpoint", "nor a training folder"],
    );
}

fn queue_column(dir: &Path) -> Vec<f64> {
    csv_column(&dir.join("curve.csv"), "mean_queue")
}

/// The learning check on the real grid: a short Phase I on group 3 (W_to_E, two windows per
/// episode) must cut PPO's network queue clearly, for more than one seed.
///
/// It uses the setting docs/results.md found to learn robustly in a dozen updates: the reward
/// counts halting vehicles on whole lanes (so the agents' rewards sum to minus the network queue),
/// returns of order one (`reward_norm = 100`), and GAE(0.95). With the paper's defaults (a 50 m
/// zone, rewards / 3000, n-step returns to the window end) short runs drift up or down by seed:
/// the rewards then carry little of the network queue, and the critic's random initial values
/// outweigh the returns.
#[test]
fn ppo_learns_on_one_group_of_the_real_grid() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("ppo.toml");
    std::fs::write(&cfg, "reward_norm = 100.0\ngae_lambda = 0.95\n").unwrap();
    let env = dir.path().join("env.toml");
    std::fs::write(&env, "[observation]\nzone_m = 1000.0\n[reward]\nwait_coef = 0.0\n").unwrap();
    let plugin = format!("ppo@{}", cfg.display());
    let env_s = env.display().to_string();
    for seed in ["1", "2"] {
        let out = dir.path().join(format!("seed{seed}"));
        let o = out.display().to_string();
        train(&[
            "--plugin",
            &plugin,
            "--env-config",
            &env_s,
            "--windows",
            "3,3",
            "--episodes",
            "12",
            "--seed",
            seed,
            "--out",
            &o,
            "--checkpoint-every",
            "100",
        ]);
        let q = queue_column(&out);
        let first = (q[0] + q[1]) / 2.0;
        let last = (q[9] + q[10] + q[11]) / 3.0;
        assert!(
            last < 0.75 * first,
            "seed {seed}: mean queue {first:.1} in episodes 1-2, {last:.1} in 10-12 (curve {q:?})"
        );
    }
}

/// A run whose loss becomes non-finite stops at that episode, names it, and writes no
/// checkpoint of it; `--resume` takes the seed, network and interval from the run; a resumed
/// run marks the resume in events.jsonl and leaves no temporary checkpoint folders.
#[test]
fn non_finite_losses_stop_the_run_and_resume_takes_the_runs_settings() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = d.join("lr.toml");
    std::fs::write(&cfg, "lr = 1e30\n").unwrap();
    let nan = d.join("nan").display().to_string();
    let plugin = format!("ppo@{}", cfg.display());
    let (code, _, stderr) = run_host(&[
        "train",
        "--plugin",
        &plugin,
        "--windows",
        "1,2",
        "--episodes",
        "3",
        "--checkpoint-every",
        "1",
        "--out",
        &nan,
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("episode 1") && stderr.contains("NaN") && stderr.contains("stopped"), "{stderr}");
    assert!(!d.join("nan/checkpoints").exists(), "no checkpoint of a NaN episode");

    let run = d.join("seven");
    let r = run.display().to_string();
    train(&[
        "--plugin",
        "ppo",
        "--windows",
        "1",
        "--episodes",
        "1",
        "--seed",
        "7",
        "--checkpoint-every",
        "1",
        "--out",
        &r,
    ]);
    std::fs::create_dir_all(run.join("checkpoints/.ep000002.tmp999")).unwrap();
    // docs/training.md: `host train --resume DIR --episodes N`, nothing else repeated.
    train(&["--resume", &r, "--episodes", "2"]);
    let spec: Value = serde_json::from_str(&std::fs::read_to_string(run.join("phase.json")).unwrap()).unwrap();
    assert_eq!((spec["seed"].as_u64(), spec["checkpoint_every"].as_u64()), (Some(7), Some(1)));
    assert!(!run.join("checkpoints/.ep000002.tmp999").exists(), "stale temporary folder removed");
    let events = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert_eq!(events.lines().filter(|l| l.contains("\"kind\":\"resume\"")).count(), 1, "{events}");
    assert_eq!(curve(&run).len(), 3);
}

#[test]
fn a_second_command_on_a_folder_in_use_is_refused_and_the_lock_ends_with_its_holder() {
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = out.display().to_string();
    // A run far longer than this test: 600 s episodes on the real grid.
    let mut first = Command::new(integration_tests::host_bin())
        .args(["train", "--plugin", "ppo", "--windows", "1", "--episodes", "1000", "--out", &o])
        .args(["--checkpoint-every", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let holder = format!("pid {}", first.id());
    // Once its first checkpoint is written it holds the folder and a resume has something to resume.
    let start = Instant::now();
    while !out.join("checkpoints/latest").exists() {
        assert!(start.elapsed() < Duration::from_secs(300), "the first run wrote no checkpoint");
        assert!(first.try_wait().unwrap().is_none(), "the first run ended early");
        std::thread::sleep(Duration::from_millis(200));
    }
    let lock = std::fs::read_to_string(out.join(".drmarl.lock")).unwrap();
    assert!(lock.starts_with(&holder) && lock.contains("host train --plugin ppo"), "{lock}");

    let (code, status, stderr) = run_host(&["status", &o]);
    assert_eq!(code, 0, "{stderr}");
    assert!(status.contains(&format!("\n  running: {holder} on ")), "{status}");
    assert!(status.contains("/1000 episodes (checkpoint at "), "{status}");
    let (code, _, stderr) = run_host(&["train", "--resume", &o, "--episodes", "2"]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains(&format!("{o} is in use by another drmarl command ({holder}")), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let (code, _, stderr) =
        run_host(&["eval", "--plugin", "fixed-time", "--budget", "smoke", "--horizon", "600", "--out", &o]);
    assert_eq!(code, 1, "an evaluation into the folder is refused too:\n{stderr}");
    assert!(stderr.contains("is in use by another drmarl command"), "{stderr}");
    assert!(!out.join("report.json").exists());

    // Killed the hard way, the holder leaves no stale lock: the resume goes on.
    first.kill().unwrap();
    first.wait().unwrap();
    let latest = || std::fs::read_to_string(out.join("checkpoints/latest")).unwrap().trim().to_string();
    let done: usize = latest().trim_start_matches("ep").parse().unwrap();
    let (_, status, _) = run_host(&["status", &o]);
    let resume = format!("\n  stopped; `host train --resume {o}` resumes it from episode {done}\n");
    assert!(status.contains(&resume), "{status}");
    let target = (done + 1).to_string();
    let (code, _, stderr) = run_host(&["train", "--resume", &o, "--episodes", &target]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(latest(), format!("ep{:06}", done + 1));
    assert_eq!(curve(&out).len(), done + 2, "the header and every episode once");
}

#[test]
fn a_run_does_not_resume_on_a_network_that_changed_since() {
    // A Phase I on an imported network; the file is edited (one lane 1 m longer); resuming is
    // refused naming why, and with the file as it was the run resumes.
    let dir = tempfile::tempdir().unwrap();
    let net = integration_tests::signalised_grid3(dir.path());
    let original = std::fs::read_to_string(&net).unwrap();
    let out = dir.path().join("p1").display().to_string();
    let n = net.display().to_string();
    train(&["--plugin", "ppo", "--network", &n, "--windows", "1", "--episodes", "1", "--out", &out]);
    let at = original.match_indices(r#"<lane id=""#).map(|(i, _)| i).find(|&i| !original[i + 10..].starts_with(':'));
    let lane = &original[at.unwrap()..];
    let lane = &lane[..lane.find("/>").unwrap()];
    let length = lane.split("length=\"").nth(1).unwrap().split('"').next().unwrap();
    let longer = format!("length=\"{:.2}\"", length.parse::<f64>().unwrap() + 1.0);
    std::fs::write(&net, original.replacen(lane, &lane.replace(&format!("length=\"{length}\""), &longer), 1)).unwrap();
    let (code, _, stderr) = run_host(&["train", "--resume", &out, "--episodes", "2"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("cannot resume: the network, its signal programs or the demand differ"), "{stderr}");
    std::fs::write(&net, &original).unwrap();
    train(&["--resume", &out, "--episodes", "2"]);
    assert_eq!(curve(Path::new(&out)).len(), 3, "the header and two episodes");
}
