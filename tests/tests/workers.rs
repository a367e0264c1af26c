//! Worker processes on the real grid: evaluation gives the same bytes for any number of workers;
//! a worker killed mid-episode is replaced and its episode rerun, with the same result; a hung
//! worker is stopped within the timeout; a worker of another protocol version is refused.
use integration_tests::{host_bin, run_host};
use std::path::Path;
use std::time::{Duration, Instant};

const FILES: [&str; 3] = ["report.json", "groups.csv", "timeseries.csv"];

/// The evaluation's progress lines count each (controller, group) once, up to `n` in all.
fn counts_each_group_once(stderr: &str, n: usize, what: &str) {
    let done: Vec<usize> = stderr
        .match_indices(&format!("/{n} done)"))
        .filter_map(|(at, _)| stderr[..at].rsplit('(').next()?.parse().ok())
        .collect();
    assert_eq!(done, (1..=n).collect::<Vec<_>>(), "{what}: the groups counted in the progress lines\n{stderr}");
    assert!(!stderr.contains(&format!("{}/{n} done", n + 1)), "{what}: counted past the end\n{stderr}");
}

fn ok(args: &[&str]) -> String {
    let (code, _, stderr) = run_host(args);
    assert_eq!(code, 0, "host {args:?} failed:\n{stderr}");
    stderr
}

fn same_files(a: &Path, b: &Path, what: &str) {
    for f in FILES {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{what}: {f} differs between {} and {}", a.display(), b.display());
    }
}

/// The host with extra environment variables; (exit code, stderr, seconds).
fn host_with(env: &[(&str, &str)], args: &[&str]) -> (i32, String, f64) {
    let cwd = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let out = std::process::Command::new(host_bin())
        .args(args)
        .envs(env.iter().copied())
        .current_dir(cwd.path())
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        started.elapsed().as_secs_f64(),
    )
}

#[test]
fn evaluation_gives_the_same_bytes_for_one_two_or_three_workers() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let compare = |workers: &str| {
        let out = d.join(format!("compare-w{workers}"));
        let stderr = ok(&[
            "compare",
            "--plugin",
            "fixed-time",
            "--plugin",
            "max-pressure",
            "--plugin",
            "greedy",
            "--budget",
            "smoke",
            "--workers",
            workers,
            "--out",
            &out.display().to_string(),
        ]);
        counts_each_group_once(&stderr, 3 * 12, &format!("{workers} workers"));
        out
    };
    let one = compare("1");
    for w in ["2", "3"] {
        same_files(&one, &compare(w), &format!("baselines, {w} workers"));
    }
    // A learning controller from a checkpoint: its episodes too depend only on their seeds.
    let p1 = d.join("ppo");
    ok(&["train", "--plugin", "ppo", "--windows", "1", "--episodes", "1", "--out", &p1.display().to_string()]);
    let eval = |workers: &str| {
        let out = d.join(format!("ppo-w{workers}"));
        let (ck, o) = (p1.display().to_string(), out.display().to_string());
        ok(&["eval", "--plugin", "ppo", "--checkpoint", &ck, "--budget", "smoke", "--workers", workers, "--out", &o]);
        out
    };
    same_files(&eval("1"), &eval("3"), "ppo, 3 workers");
}

#[test]
fn a_worker_killed_mid_episode_is_replaced_and_its_episode_rerun_identically() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (a, b) = (d.join("straight"), d.join("killed"));
    ok(&["eval", "--plugin", "max-pressure", "--budget", "smoke", "--workers", "1", "--out", &a.display().to_string()]);
    let marker = d.join("killed-once");
    let fault = format!("kill-once:{}", marker.display());
    let (code, stderr, _) = host_with(
        &[("DRMARL_WORKER_FAULT", &fault)],
        &["eval", "--plugin", "max-pressure", "--budget", "smoke", "--workers", "2", "--out", &b.display().to_string()],
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(marker.exists(), "the fault fired");
    assert!(stderr.contains("died") && stderr.contains("running it again on a new worker"), "{stderr}");
    same_files(&a, &b, "after a worker was killed");
}

#[test]
fn a_hung_worker_is_stopped_within_the_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("hung").display().to_string();
    let args = [
        "eval",
        "--plugin",
        "fixed-time",
        "--budget",
        "smoke",
        "--workers",
        "2",
        "--worker-timeout",
        "2",
        "--out",
        &out,
    ];
    let (code, stderr, seconds) = host_with(&[("DRMARL_WORKER_FAULT", "hang")], &args);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("did not answer within 2 s") && stderr.contains("group"), "{stderr}");
    // Two attempts of 2 s each, plus starting workers: far below a hang.
    assert!(seconds < 30.0, "took {seconds:.1} s");
    assert!(Duration::from_secs_f64(seconds) >= Duration::from_secs(4), "gave up before two timeouts: {seconds:.1} s");
}

#[test]
fn a_worker_of_another_protocol_version_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v").display().to_string();
    let (code, stderr, _) = host_with(
        &[("DRMARL_WORKER_FAULT", "version:999")],
        &["eval", "--plugin", "fixed-time", "--budget", "smoke", "--workers", "2", "--out", &out],
    );
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("protocol") && stderr.contains("999"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_worker_settings_are_refused() {
    for (flag, value) in [("--workers", "0"), ("--worker-timeout", "0")] {
        let (code, _, stderr) = run_host(&["eval", "--plugin", "fixed-time", "--budget", "smoke", flag, value]);
        assert_eq!(code, 1, "{flag} {value}: {stderr}");
        assert!(stderr.contains(flag), "{stderr}");
    }
}

fn curve_without_timings(dir: &Path) -> Vec<Vec<String>> {
    integration_tests::csv_without(&dir.join("curve.csv"), &integration_tests::TIMINGS)
}

/// `--envs 2` for every learner: rounds of two episodes in two workers, the first episode the
/// very episode of `--envs 1` (same seeds, same starting parameters), and the same bytes again
/// for the same seed.
#[test]
fn every_learner_trains_on_two_environments_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for plugin in ["ppo", "ia2c", "ma2c", "iql-lr"] {
        let train = |name: &str, envs: &str, episodes: &str| {
            let out = d.join(format!("{plugin}-{name}"));
            ok(&[
                "train",
                "--plugin",
                plugin,
                "--windows",
                "1",
                "--episodes",
                episodes,
                "--envs",
                envs,
                "--out",
                &out.display().to_string(),
            ]);
            out
        };
        let (a, b, single) = (train("a", "2", "2"), train("b", "2", "2"), train("one", "1", "1"));
        let rows = curve_without_timings(&a);
        assert_eq!(rows.len(), 3, "{plugin}: header and two episodes");
        assert_eq!(rows, curve_without_timings(&b), "{plugin}: same seed, same curve");
        let ck = "checkpoints/ep000002/controller.bin";
        assert!(
            std::fs::read(a.join(ck)).unwrap() == std::fs::read(b.join(ck)).unwrap(),
            "{plugin}: checkpoints differ"
        );
        if plugin != "iql-lr" {
            // (IQL-LR updates inside the window, from both environments' transitions, so its
            // first episode already differs.)
            assert_eq!(rows[1], curve_without_timings(&single)[1], "{plugin}: episode 1 is the episode 1 of --envs 1");
        }
        let spec: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(a.join("phase.json")).unwrap()).unwrap();
        assert_eq!(spec["envs"], 2);
    }
}

/// Phases II and III with two environments: the estimator samples a mixture per environment
/// and window, and updates once per episode.
#[test]
fn the_estimator_phases_run_on_two_environments() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.display().to_string();
    let (p1, p2, p3) = (d.join("p1"), d.join("p2"), d.join("p3"));
    ok(&["train", "--plugin", "ppo", "--windows", "1", "--episodes", "1", "--out", &s(&p1)]);
    ok(&[
        "train",
        "--phase",
        "estimator",
        "--controller-from",
        &s(&p1),
        "--episodes",
        "2",
        "--envs",
        "2",
        "--out",
        &s(&p2),
    ]);
    let windows = std::fs::read_to_string(p2.join("windows.csv")).unwrap();
    assert_eq!(windows.lines().count(), 1 + 2 * 11, "two episodes of 11 windows");
    let curve = std::fs::read_to_string(p2.join("curve.csv")).unwrap();
    let objective = integration_tests::csv_column(&p2.join("curve.csv"), "objective");
    assert!(objective.iter().all(|x| x.is_finite()), "an estimator update after each episode: {curve}");
    ok(&[
        "train",
        "--phase",
        "robust",
        "--controller-from",
        &s(&p1),
        "--estimator-from",
        &s(&p2),
        "--episodes",
        "2",
        "--envs",
        "2",
        "--out",
        &s(&p3),
    ]);
    assert!(p3.join("checkpoints/ep000002/estimator.json").exists());
}

/// Paired rounds (`advantage = "paired"`): refused with one environment before any episode; with
/// two, each window's advantage is the leave-one-out difference over its scale, so the two
/// environments' advantages at a position are opposite. With `noise = "episode"` and
/// `antithetic`, each environment shifts every window's mean by one σε, and the second by −σε.
#[test]
fn paired_estimator_rounds_need_two_environments_score_opposite_advantages_and_mirror_the_noise() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.display().to_string();
    let (p1, p2) = (d.join("p1"), d.join("p2"));
    let cfg = d.join("paired.toml");
    let text = "advantage = \"paired\"\ncredit = \"return-to-go\"\nreward = \"queue\"\nnoise = \"episode\"\nantithetic = true\n";
    std::fs::write(&cfg, text).unwrap();
    ok(&["train", "--plugin", "ppo", "--windows", "1", "--episodes", "1", "--out", &s(&p1)]);
    let args = |envs: &str| {
        let v = ["train", "--phase", "estimator", "--controller-from", &s(&p1), "--estimator-config", &s(&cfg)];
        let mut v: Vec<String> = v.iter().map(|x| x.to_string()).collect();
        v.extend(["--episodes", "2", "--envs", envs, "--out", &s(&p2)].map(String::from));
        v
    };
    let one = args("1");
    let (code, _, stderr) = run_host(&one.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("paired") && stderr.contains("--envs 2 or more"), "{stderr}");
    assert!(!p2.join("curve.csv").exists(), "refused after an episode ran");
    // `host run` refuses it before Phase I.
    let out = s(&d.join("run"));
    let (code, _, stderr) =
        run_host(&["run", "--plugin", "ppo", "--budget", "smoke", "--estimator-config", &s(&cfg), "--out", &out]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("--envs 2 or more") && stderr.contains("paired.toml"), "{stderr}");
    assert!(!d.join("run/phase1/curve.csv").exists(), "Phase I ran before the refusal");
    let three = args("3");
    let (code, _, stderr) = run_host(&three.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("antithetic") && stderr.contains("even --envs (got 3)"), "{stderr}");
    assert!(!p2.join("curve.csv").exists(), "refused after an episode ran");
    let two = args("2");
    ok(&two.iter().map(String::as_str).collect::<Vec<_>>());
    // log w − log softmax(μ) = σε up to a constant: centred, it is the noise each window ran.
    let noise = noise_per_window(&p2.join("windows.csv"));
    assert_eq!(noise.len(), 2 * 11);
    for (w, (first, second)) in noise[..11].iter().zip(&noise[11..]).enumerate() {
        for j in 0..first.len() {
            assert!((first[j] - noise[0][j]).abs() < 1e-6, "window {w}: not the episode's one draw");
            assert!((first[j] + second[j]).abs() < 1e-6, "window {w}, group {j}: {} and {}", first[j], second[j]);
        }
    }
    assert!(noise[0].iter().any(|x| x.abs() > 1e-3), "no noise at all: {:?}", noise[0]);
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p2.join("checkpoints/ep000002/estimator.json")).unwrap())
            .unwrap();
    let buffer = state["buffer"].as_array().unwrap();
    assert_eq!(buffer.len(), 2 * 11, "one round of two environments, 11 windows each");
    let adv = |i: usize| buffer[i]["advantage"].as_f64().unwrap();
    let mut nonzero = 0;
    for (w, t) in buffer.iter().take(11).enumerate() {
        // Recorded environment by environment, in window order.
        assert_eq!(t["window"], w);
        assert!((adv(w) + adv(11 + w)).abs() < 1e-9, "window {w}: {} and {}", adv(w), adv(11 + w));
        nonzero += usize::from(adv(w).abs() > 1e-6);
    }
    assert!(nonzero > 0, "every advantage is 0: the two environments ran identical windows");
}

/// The centred log-ratio of each window's sampled weights to its mean weights, in windows.csv's
/// row order (episode by episode).
fn noise_per_window(windows_csv: &Path) -> Vec<Vec<f64>> {
    let sampled = integration_tests::csv_prefixed(windows_csv, "w_");
    let mean = integration_tests::csv_prefixed(windows_csv, "mean_w_");
    sampled
        .iter()
        .zip(&mean)
        .map(|(w, m)| {
            assert_eq!(w.len(), m.len());
            let d: Vec<f64> = w.iter().zip(m).map(|(a, b)| a.ln() - b.ln()).collect();
            let c = d.iter().sum::<f64>() / d.len() as f64;
            d.iter().map(|v| v - c).collect()
        })
        .collect()
}

/// A worker killed in the middle of training ends the command with a clear error; resuming
/// continues from the last checkpoint and ends where a run that was never killed ends.
#[test]
fn a_worker_killed_in_training_is_an_error_and_the_resumed_run_ends_alike() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (a, b) = (d.join("straight"), d.join("killed"));
    let args = |out: &Path| {
        vec![
            "train".to_string(),
            "--plugin".into(),
            "ppo".into(),
            "--windows".into(),
            "1".into(),
            "--episodes".into(),
            "4".into(),
            "--envs".into(),
            "2".into(),
            "--checkpoint-every".into(),
            "2".into(),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    let straight: Vec<String> = args(&a);
    ok(&straight.iter().map(String::as_str).collect::<Vec<_>>());
    // Step 150 of a worker falls in the second round (120 steps per episode).
    let fault = format!("kill-at-step:150:{}", d.join("marker").display());
    let killed: Vec<String> = args(&b);
    let (code, stderr, _) =
        host_with(&[("DRMARL_WORKER_FAULT", &fault)], &killed.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("environment") && stderr.contains("died") && stderr.contains("episodes 3..4"), "{stderr}");
    assert_eq!(std::fs::read_to_string(b.join("checkpoints/latest")).unwrap().trim(), "ep000002");
    ok(&["train", "--resume", &b.display().to_string()]);
    assert_eq!(curve_without_timings(&a), curve_without_timings(&b));
    let ck = "checkpoints/ep000004/controller.bin";
    assert!(std::fs::read(a.join(ck)).unwrap() == std::fs::read(b.join(ck)).unwrap(), "the resumed run ends elsewhere");
}

#[test]
fn bad_environment_counts_are_refused_before_any_episode() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x").display().to_string();
    let (code, _, stderr) = run_host(&["train", "--plugin", "ppo", "--episodes", "1", "--envs", "0", "--out", &out]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("--envs 0"), "{stderr}");
    let (code, _, stderr) = run_host(&["run", "--plugin", "max-pressure", "--envs", "2", "--budget", "smoke"]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("--envs") && stderr.contains("learning controller"), "{stderr}");
}
