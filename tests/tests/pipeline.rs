//! The paper's pipeline on the real grid: `host run` through Phases I → II → III (and the
//! random-mixture ablation) to the report; Phase III resuming exactly; bad input to the phases.
use integration_tests::{csv_without as rows_without, run_host, TIMINGS};
use serde_json::Value;
use std::path::Path;

fn ok(args: &[&str]) -> String {
    let (code, _, stderr) = run_host(args);
    assert_eq!(code, 0, "host {args:?} failed:\n{stderr}");
    stderr
}

fn fails_with(args: &[&str], needles: &[&str]) {
    let (code, _, stderr) = run_host(args);
    assert_eq!(code, 1, "{args:?} should fail:\n{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: expected {n:?} in:\n{stderr}");
    }
}

fn json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// Each windows.csv row's sampled weights (columns w_*) sum to 1.
fn check_windows(p: &Path, episodes: usize) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let w: Vec<usize> = header.iter().enumerate().filter(|(_, h)| h.starts_with("w_")).map(|(i, _)| i).collect();
    assert_eq!(w.len(), 11, "{header:?}");
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 11 * episodes, "{}", p.display());
    for r in rows {
        let v: Vec<f64> = r.split(',').map(|x| x.parse().unwrap()).collect();
        let sum: f64 = w.iter().map(|&i| v[i]).sum();
        assert!((sum - 1.0).abs() < 1e-9, "weights sum to {sum} in {r}");
        assert!(v[2] > 0.0, "a window of a loaded grid has some waiting: {r}");
    }
}

#[test]
fn host_run_smoke_goes_through_every_phase_to_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = out.display().to_string();
    let args = [
        "run",
        "--plugin",
        "ppo",
        "--budget",
        "smoke",
        "--ablation",
        "random-mixture",
        "--baselines",
        "fixed-time,mp=max-pressure",
        "--attack",
        "--out",
        &o,
    ];
    let (code, stdout, stderr) = run_host(&args);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("ppo (DR) Δqueue"), "{stdout}");
    assert!(stdout.contains("What the estimator learnt (cnn)"), "{stdout}");

    // `host status` reads the finished run back: every stage done, no command writing it.
    let status = |want_code: i32| {
        let (code, text, err) = run_host(&["status", &o]);
        assert_eq!(code, want_code, "{err}");
        text
    };
    let text = status(0);
    assert!(text.contains(&format!("{o}: host run of ppo on grid5x5 (seed 42, budget smoke)\n  finished\n")), "{text}");
    let stages = ["Phase I (baseline)", "Phase II (estimator)", "Phase III (robust)", "ablation (random mixture)"];
    for stage in stages.iter().chain(&["evaluation", "attack"]) {
        let line =
            text.lines().find(|l| l.trim_start().starts_with(stage)).unwrap_or_else(|| panic!("{stage}: {text}"));
        assert!(line.contains("  done ("), "{line}");
    }
    // Without its report the run is stopped in its evaluation, and status says how to go on.
    let report = std::fs::read(out.join("report.json")).unwrap();
    std::fs::remove_file(out.join("report.json")).unwrap();
    let text = status(0);
    assert!(
        text.contains(&format!(
            "  stopped; `host run --experiment {o}/experiment.toml` resumes it from the evaluation\n"
        )),
        "{text}"
    );
    assert!(text.contains("(controller, group) results kept"), "{text}");
    std::fs::write(out.join("report.json"), report).unwrap();

    // Phase folders and their checkpoints.
    for (phase, files, absent) in [
        ("phase2", vec!["backbone.bin", "estimator.json", "state.json"], Some("controller.bin")),
        ("phase3", vec!["backbone.bin", "estimator.json", "controller.bin", "state.json"], None),
        ("ablation-random-mixture", vec!["controller.bin", "state.json"], Some("estimator.json")),
    ] {
        let ck = out.join(phase).join("checkpoints/ep000002");
        for f in files {
            assert!(ck.join(f).exists(), "{} lacks {f}", ck.display());
        }
        if let Some(f) = absent {
            assert!(!ck.join(f).exists(), "{} should not have {f}", ck.display());
        }
        check_windows(&out.join(phase).join("windows.csv"), 2);
    }
    let p3 = json(&out.join("phase3/phase.json"));
    assert_eq!(p3["phase"], "robust");
    assert_eq!(p3["backbone"], "cnn");
    assert!(p3["estimator_from"].as_str().unwrap().ends_with("phase2"));

    // The report: three controllers on 12 groups, the estimator's weights, the figures.
    let r = json(&out.join("report.json"));
    let labels: Vec<&str> = r["controllers"].as_array().unwrap().iter().map(|c| c["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["ppo (Phase I)", "ppo (DR)", "ppo (random mixture)", "fixed-time", "mp"]);
    for c in r["controllers"].as_array().unwrap() {
        assert_eq!(c["groups"].as_array().unwrap().len(), 12);
    }
    let phases = r["estimator"]["phases"].as_array().unwrap();
    assert_eq!(phases.len(), 2);
    for p in phases {
        let w: Vec<f64> = p["sampled"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert_eq!(w.len(), 11);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    }
    // The baselines ran on the same seeds as a compare of them alone.
    let alone = dir.path().join("alone");
    ok(&[
        "compare",
        "--plugin",
        "fixed-time",
        "--plugin",
        "mp=max-pressure",
        "--budget",
        "smoke",
        "--out",
        &alone.display().to_string(),
    ]);
    let alone = json(&alone.join("report.json"));
    assert_eq!(alone["controllers"][0]["groups"], r["controllers"][3]["groups"]);
    assert_eq!(alone["controllers"][1]["groups"], r["controllers"][4]["groups"]);
    let figures = r["figures"].as_array().unwrap();
    let names: Vec<&str> = figures.iter().map(|f| f["svg"].as_str().unwrap()).collect();
    assert_eq!(names.len(), 8, "{names:?}");
    assert!(names.contains(&"plots/learning.svg") && names.contains(&"plots/estimator_weights.svg"), "{names:?}");
    let learning = std::fs::read_to_string(out.join("plots/learning.svg")).unwrap();
    for phase in ["Phase I (baseline)", "Phase II (estimator)", "Phase III (robust)", "ablation (random mixture)"] {
        assert!(learning.contains(&format!("{phase}: mean queue per episode")), "{phase}");
    }
    for f in figures {
        for key in ["svg", "png"] {
            let p = out.join(f[key].as_str().unwrap());
            assert!(std::fs::metadata(&p).map(|m| m.len() > 1000).unwrap_or(false), "{}", p.display());
        }
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("](plots/heatmap_queue.svg)") && md.contains("unseen_sparse_hotspots*"), "{md}");
    assert!(md.lines().next().unwrap().starts_with("**Smoke budget"), "the first line warns: {md}");

    // The closing attack: Phase I, DR and the ablation searched on the same seeds (the baselines
    // do not learn, so they are not attacked), its worst cases in report.md.
    let attack = json(&out.join("attack/attack.json"));
    let attacked: Vec<&str> =
        attack["controllers"].as_array().unwrap().iter().map(|c| c["label"].as_str().unwrap()).collect();
    assert_eq!(attacked, ["ppo (Phase I)", "ppo (DR)", "ppo (random mixture)"]);
    for c in attack["controllers"].as_array().unwrap() {
        assert_eq!(c["trials"].as_array().unwrap().len(), 8, "{}", c["label"]);
    }
    let estimator_rows: Vec<&str> = attack["final_rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["kind"] == "estimator")
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(estimator_rows, ["CB-WCE mean mixture, Phase II", "CB-WCE mean mixture, Phase III"]);
    assert!(md.contains("## Beyond the 12 groups: the attack") && md.contains("| ppo (DR) |"), "{md}");
    assert!(md.contains("| ppo (random mixture) |"), "the ablation's worst case is in the report: {md}");
    let attacked_at = std::fs::metadata(out.join("attack/attack.json")).unwrap().modified().unwrap();

    // The same command again: every phase is finished, only the evaluation reruns, identically.
    let again = ok(&args);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert_eq!(md.matches("## Beyond the 12 groups").count(), 1, "{md}");
    assert_eq!(std::fs::metadata(out.join("attack/attack.json")).unwrap().modified().unwrap(), attacked_at);
    assert!(again.contains("already trained for 2 episodes"), "{again}");
    assert_eq!(again.matches("already ran 2 episodes").count(), 3, "{again}");
    let r2 = json(&out.join("report.json"));
    for (a, b) in r["controllers"].as_array().unwrap().iter().zip(r2["controllers"].as_array().unwrap()) {
        assert_eq!(a["groups"], b["groups"], "the same seeds give the same evaluation");
    }
}

/// With two cores (`--workers 2`), the ablation trains in a second process beside Phases II and
/// III, even with more environments per branch than cores (`--envs 2`): every phase and the
/// report come out as one after the other in one process (`--workers 1`); the second process
/// killed is a clear error, and the rerun finishes it with the same bytes.
#[test]
fn the_ablation_trained_beside_phases_two_and_three_is_the_one_trained_after_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let net = integration_tests::signalised_grid3(d).display().to_string();
    let cfg = d.join("env.toml");
    std::fs::write(&cfg, "[import.demand]\ntotal_veh_per_hour = 1200.0\n").unwrap();
    let cfg = cfg.display().to_string();
    let (after, beside) = (d.join("after"), d.join("beside"));
    let args = |out: &Path, workers: &'static str| -> Vec<String> {
        [
            "run",
            "--plugin",
            "ppo",
            "--network",
            &net,
            "--env-config",
            &cfg,
            "--budget",
            "smoke",
            "--ablation",
            "random-mixture",
            "--envs",
            "2",
            "--workers",
            workers,
            "--out",
        ]
        .iter()
        .map(|a| a.to_string())
        .chain([out.display().to_string()])
        .collect()
    };
    let strs = |v: &[String]| v.iter().map(String::as_str).collect::<Vec<_>>().join(" ");
    let log = ok(&args(&after, "1").iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!log.contains("trains beside"), "--workers 1 keeps one process: {log}");

    // Beside: kill the second process as soon as it has started.
    let leader = std::process::Command::new(integration_tests::host_bin())
        .args(args(&beside, "2"))
        .current_dir(d)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let ablation_log = beside.join("ablation-random-mixture.log");
    let started = std::time::Instant::now();
    let pid = loop {
        let text = std::fs::read_to_string(&ablation_log).unwrap_or_default();
        if let Some(rest) = text.split("(process ").nth(1) {
            break rest.split(')').next().unwrap().parse::<i32>().unwrap();
        }
        assert!(started.elapsed().as_secs() < 300, "no second process started: {}", strs(&args(&beside, "2")));
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert!(std::process::Command::new("kill").args(["-9", &pid.to_string()]).status().unwrap().success());
    let out = leader.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(&format!("in process {pid}")), "the leader named it: {stderr}");
    for needle in
        ["random-mixture", "trained in a second process, ended with signal: 9", "rerunning the command resumes it"]
    {
        assert!(stderr.contains(needle), "{needle:?} in: {stderr}");
    }
    assert!(beside.join("phase3/checkpoints/ep000002").is_dir(), "Phase III finished before the leader reported");
    let again = ok(&args(&beside, "2").iter().map(String::as_str).collect::<Vec<_>>());
    assert!(again.contains("trains beside") && again.contains("already ran 2 episodes"), "{again}");

    for phase in ["phase1", "phase2", "phase3", "ablation-random-mixture"] {
        let (a, b) = (after.join(phase), beside.join(phase));
        assert_eq!(
            rows_without(&a.join("curve.csv"), &TIMINGS),
            rows_without(&b.join("curve.csv"), &TIMINGS),
            "{phase}"
        );
        if phase != "phase1" {
            assert_eq!(
                std::fs::read(a.join("windows.csv")).unwrap(),
                std::fs::read(b.join("windows.csv")).unwrap(),
                "{phase}"
            );
        }
        let ck = a.join("checkpoints/ep000002");
        let files: Vec<_> = std::fs::read_dir(&ck).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(files.len() >= 2, "{files:?}");
        for f in files {
            let same =
                std::fs::read(ck.join(&f)).unwrap() == std::fs::read(b.join("checkpoints/ep000002").join(&f)).unwrap();
            assert!(same, "{phase}: {f:?} differs between one process and two");
        }
    }
    assert_eq!(std::fs::read(after.join("groups.csv")).unwrap(), std::fs::read(beside.join("groups.csv")).unwrap());
    let (ra, rb) = (json(&after.join("report.json")), json(&beside.join("report.json")));
    for (x, y) in ra["controllers"].as_array().unwrap().iter().zip(rb["controllers"].as_array().unwrap()) {
        assert_eq!((&x["label"], &x["groups"]), (&y["label"], &y["groups"]));
    }
    assert_eq!(ra["controllers"].as_array().unwrap().len(), 3);
}

#[test]
fn phase_three_resumes_exactly_and_bad_phase_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.display().to_string();
    let (p1, p2) = (d.join("p1"), d.join("p2"));
    // The split run below raises its target from 1 episode to 2, which moves IQL-LR's default ε
    // (a fraction of the phase): a fixed horizon keeps the two runs comparable.
    let fixed = d.join("iql-lr.toml");
    std::fs::write(&fixed, "epsilon_decay_steps = 5000\n").unwrap();
    ok(&["train", "--plugin", &format!("iql-lr@{}", s(&fixed)), "--episodes", "1", "--out", &s(&p1)]);
    ok(&[
        "train",
        "--phase",
        "estimator",
        "--controller-from",
        &s(&p1),
        "--estimator",
        "gcn",
        "--episodes",
        "1",
        "--out",
        &s(&p2),
    ]);
    // The Phase II controller was frozen: it wrote no controller state of its own.
    assert!(!p2.join("checkpoints/ep000001/controller.bin").exists());
    let (straight, split) = (d.join("straight"), d.join("split"));
    let robust = |out: &Path, episodes: &str| {
        ok(&[
            "train",
            "--phase",
            "robust",
            "--controller-from",
            &s(&p1),
            "--estimator-from",
            &s(&p2),
            "--episodes",
            episodes,
            "--checkpoint-every",
            "1",
            "--out",
            &s(out),
        ]);
    };
    robust(&straight, "2");
    robust(&split, "1");
    ok(&["train", "--resume", &s(&split), "--episodes", "2"]);
    // Everything but the timings.
    assert_eq!(rows_without(&straight.join("curve.csv"), &TIMINGS), rows_without(&split.join("curve.csv"), &TIMINGS));
    assert_eq!(std::fs::read(straight.join("windows.csv")).unwrap(), std::fs::read(split.join("windows.csv")).unwrap());
    let ck = "checkpoints/ep000002";
    for f in ["estimator.json", "backbone.bin", "controller.bin"] {
        assert!(
            std::fs::read(straight.join(ck).join(f)).unwrap() == std::fs::read(split.join(ck).join(f)).unwrap(),
            "{f} differs after a resume"
        );
    }
    // Phase III inherited the backbone from Phase II.
    assert_eq!(json(&straight.join("phase.json"))["backbone"], "gcn");

    // Bad input, each refused before an episode runs.
    let missing = d.join("missing");
    fails_with(
        &[
            "train",
            "--phase",
            "robust",
            "--controller-from",
            &s(&missing),
            "--estimator-from",
            &s(&p2),
            "--out",
            &s(&d.join("x")),
        ],
        &["Phase I checkpoint", "missing"],
    );
    fails_with(
        &["train", "--phase", "robust", "--controller-from", &s(&p1), "--out", &s(&d.join("x"))],
        &["Phase II estimator", "--estimator-from"],
    );
    fails_with(
        &["train", "--phase", "estimator", "--plugin", "ppo", "--controller-from", &s(&p1), "--out", &s(&d.join("x"))],
        &["of plugin `iql-lr`, not `ppo`"],
    );
    fails_with(
        &[
            "train",
            "--phase",
            "estimator",
            "--controller-from",
            &s(&p1),
            "--estimator",
            "fixed-time",
            "--out",
            &s(&d.join("x")),
        ],
        &["not an estimator backbone"],
    );
    fails_with(
        &[
            "train",
            "--phase",
            "robust",
            "--controller-from",
            &s(&p1),
            "--estimator-from",
            &s(&p2),
            "--estimator",
            "cnn",
            "--out",
            &s(&d.join("x")),
        ],
        &["of backbone `gcn`, not `cnn`"],
    );
    let bad = d.join("bad.toml");
    std::fs::write(&bad, "temperature = 3.0\n").unwrap();
    fails_with(
        &[
            "train",
            "--phase",
            "estimator",
            "--controller-from",
            &s(&p1),
            "--estimator-config",
            &s(&bad),
            "--out",
            &s(&d.join("x")),
        ],
        &["estimator config", "temperature"],
    );
    let range = d.join("range.toml");
    std::fs::write(&range, "batch_size = 0\n").unwrap();
    fails_with(
        &["run", "--plugin", "ppo", "--estimator-config", &s(&range), "--out", &s(&d.join("y"))],
        &["batch_size"],
    );
    assert!(!d.join("y/phase1").exists(), "the bad estimator config was caught before Phase I");
    let gcn_bad = d.join("gcn.toml");
    std::fs::write(&gcn_bad, "pooling = \"sum\"\n").unwrap();
    fails_with(
        &[
            "train",
            "--phase",
            "estimator",
            "--controller-from",
            &s(&p1),
            "--estimator",
            &format!("gcn@{}", gcn_bad.display()),
            "--out",
            &s(&d.join("x")),
        ],
        &["gcn", "pooling"],
    );
    fails_with(
        &["train", "--resume", &s(&split), "--phase", "estimator", "--episodes", "3"],
        &["cannot resume", "robust"],
    );
    fails_with(&["run", "--plugin", "fixed-time", "--ablation", "random-mixture"], &["--ablation"]);
    fails_with(&["run", "--plugin", "fixed-time", "--baselines", "ppo"], &["--baselines ppo", "learns"]);
    fails_with(&["run", "--plugin", "fixed-time", "--baselines", "cnn"], &["--baselines cnn", "estimator backbone"]);
    fails_with(&["run", "--plugin", "ppo", "--baselines", "max-pressure,max-pressure"], &["twice"]);
    fails_with(&["run", "--plugin", "fixed-time", "--baselines", "no-such-plugin"], &["--baselines no-such-plugin"]);
    fails_with(
        &["run", "--plugin", "ppo", "--ablation", "no-estimator", "--out", &s(&d.join("z"))],
        &["unknown --ablation"],
    );
}
