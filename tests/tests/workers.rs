//! Worker processes on the real grid: evaluation gives the same bytes for any number of workers;
//! a worker killed mid-episode is replaced and its episode rerun, with the same result; a hung
//! worker is stopped within the timeout; a worker of another protocol version is refused.
use integration_tests::{host_bin, run_host};
use std::path::Path;
use std::time::{Duration, Instant};

const FILES: [&str; 3] = ["report.json", "groups.csv", "timeseries.csv"];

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
        ok(&[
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
