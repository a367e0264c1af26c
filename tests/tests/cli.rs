//! The `host` binary end to end on the real grid: smoke runs of each baseline, the report files,
//! determinism, identical seeds across controllers, and bad input ending in a clear message.
use integration_tests::{build_outside_crate, build_outside_crate_with, run_host, shared_data, workspace_root};
use serde_json::Value;
use std::path::Path;

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report exists")).expect("valid json")
}

/// The report without the fields that record wall time.
fn strip_wall_time(mut v: Value) -> Value {
    if let Some(cs) = v.get_mut("controllers").and_then(Value::as_array_mut) {
        for c in cs {
            if let Some(o) = c.as_object_mut() {
                o.remove("wall_s");
                if let Some(p) = o.get_mut("plugin").and_then(Value::as_object_mut) {
                    p.remove("path");
                }
            }
        }
    }
    v
}

fn smoke(plugin: &str, out: &Path, extra: &[&str]) -> Value {
    let out_s = out.display().to_string();
    let mut args = vec!["run", "--plugin", plugin, "--network", "grid5x5", "--budget", "smoke", "--out", &out_s];
    args.extend_from_slice(extra);
    let (code, stdout, stderr) = run_host(&args);
    assert_eq!(code, 0, "host run --plugin {plugin} failed:\n{stderr}");
    assert!(stdout.contains("| **average** |"), "the table is printed:\n{stdout}");
    read_json(&out.join("report.json"))
}

#[test]
fn each_baseline_runs_the_smoke_evaluation_and_writes_the_report() {
    let dir = tempfile::tempdir().unwrap();
    for plugin in ["fixed-time", "max-pressure", "greedy", "network-program"] {
        let out = dir.path().join(plugin);
        let r = smoke(plugin, &out, &[]);
        assert_eq!(r["schema"], "drmarl.report.v1");
        let c = &r["controllers"][0];
        assert_eq!(c["label"], plugin);
        let groups = c["groups"].as_array().unwrap();
        assert_eq!(groups.len(), 12);
        assert_eq!(groups[0]["name"], "N_to_S");
        assert_eq!(groups[11]["unseen"], true);
        let queues: Vec<f64> = groups.iter().map(|g| g["queue"].as_f64().unwrap()).collect();
        let speeds: Vec<f64> = groups.iter().map(|g| g["speed"].as_f64().unwrap()).collect();
        assert!(queues.iter().all(|q| *q > 0.0) && speeds.iter().all(|s| *s > 0.0 && *s < 20.0));
        // Average and worst case follow from the groups.
        let mean_q = queues.iter().sum::<f64>() / 12.0;
        assert!((c["average"]["queue"].as_f64().unwrap() - mean_q).abs() < 1e-9);
        let max_q = queues.iter().cloned().fold(f64::MIN, f64::max);
        assert_eq!(c["worst"]["queue"].as_f64().unwrap(), max_q);
        let worst_name = &groups[queues.iter().position(|q| *q == max_q).unwrap()]["name"];
        assert_eq!(&c["worst"]["queue_group"], worst_name);
        let min_s = speeds.iter().cloned().fold(f64::MAX, f64::min);
        assert_eq!(c["worst"]["speed"].as_f64().unwrap(), min_s);
        let train_max = queues[..11].iter().cloned().fold(f64::MIN, f64::max);
        assert_eq!(c["worst_training"]["queue"].as_f64().unwrap(), train_max);
        for f in ["report.md", "groups.csv", "timeseries.csv", "events.jsonl"] {
            assert!(out.join(f).exists(), "{f}");
        }
        let series = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
        assert_eq!(series.lines().count(), 1 + 12 * 600);
        let events = std::fs::read_to_string(out.join("events.jsonl")).unwrap();
        assert_eq!(events.lines().filter(|l| l.contains("\"kind\":\"group\"")).count(), 12);
    }
}

#[test]
fn same_seed_same_report_and_another_seed_another() {
    let dir = tempfile::tempdir().unwrap();
    let a = strip_wall_time(smoke("max-pressure", &dir.path().join("a"), &["--seed", "7"]));
    let b = strip_wall_time(smoke("max-pressure", &dir.path().join("b"), &["--seed", "7"]));
    assert_eq!(a, b, "same seed, same report.json apart from wall time");
    let c = strip_wall_time(smoke("max-pressure", &dir.path().join("c"), &["--seed", "8"]));
    assert_ne!(a["controllers"][0]["groups"], c["controllers"][0]["groups"]);
    for f in ["groups.csv", "timeseries.csv"] {
        let x = std::fs::read(dir.path().join("a").join(f)).unwrap();
        let y = std::fs::read(dir.path().join("b").join(f)).unwrap();
        assert!(x == y, "{f} differs between identical runs");
    }
}

#[test]
fn compare_evaluates_every_controller_on_identical_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().display().to_string();
    let (code, stdout, stderr) = run_host(&[
        "compare",
        "--plugin",
        "fixed-time",
        "--plugin",
        "fixed-time",
        "--plugin",
        "mp=max-pressure",
        "--pair",
        "fixed-time#2,mp",
        "--budget",
        "smoke",
        "--rollouts",
        "2",
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let r = read_json(&dir.path().join("report.json"));
    let labels: Vec<&str> = r["controllers"].as_array().unwrap().iter().map(|c| c["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["fixed-time", "fixed-time#2", "mp"]);
    // The same deterministic controller twice sees the same vehicles: identical results.
    assert_eq!(r["controllers"][0]["groups"], r["controllers"][1]["groups"]);
    assert_ne!(r["controllers"][0]["groups"], r["controllers"][2]["groups"]);
    assert!(stdout.contains("mp Δqueue"), "{stdout}");
    // --pair adds mp against the second fixed-time, whose queues equal the first's: the same
    // intervals as mp against the first, in a table of its own.
    let table = |base: &str| {
        let start =
            stdout.find(&format!("Against **{base}**")).unwrap_or_else(|| panic!("no table for {base}:\n{stdout}"));
        let rest = &stdout[start..];
        let mp_rows: Vec<&str> =
            rest.lines().skip_while(|l| !l.starts_with("| 1 ")).take_while(|l| l.starts_with('|')).collect();
        mp_rows.iter().map(|row| row.rsplit('|').nth(1).unwrap().trim().to_string()).collect::<Vec<_>>()
    };
    let (first, second) = (table("fixed-time"), table("fixed-time#2"));
    assert_eq!(first.len(), 12, "{stdout}");
    assert_eq!(first, second);
    assert!(stdout.contains("- mp: groups with a longer queue than fixed-time#2"), "{stdout}");
    let record = std::fs::read_to_string(dir.path().join("experiment.toml")).unwrap();
    assert!(record.contains("pairs = [\"fixed-time#2,mp\"]"), "{record}");
}

#[test]
fn a_plugin_config_file_reaches_the_plugin() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("ft.toml");
    std::fs::write(&cfg, "green_s = [10.0]\ncycle = [0, 2]\n").unwrap();
    let default = smoke("fixed-time", &dir.path().join("d"), &[]);
    let spec = format!("fixed-time@{}", cfg.display());
    let custom = smoke(&spec, &dir.path().join("c"), &[]);
    assert_eq!(custom["controllers"][0]["plugin"]["config"], "green_s = [10.0]\ncycle = [0, 2]\n");
    assert_ne!(default["controllers"][0]["groups"], custom["controllers"][0]["groups"]);
}

fn fails_with(args: &[&str], needles: &[&str]) {
    let (code, _, stderr) = run_host(args);
    // 1 is the host's error exit; a panic would give 101, an abort a signal.
    assert_eq!(code, 1, "{args:?} should fail with exit code 1:\n{stderr}");
    assert!(!stderr.contains("thread 'main' panicked"), "{args:?}: the host panicked:\n{stderr}");
    assert!(stderr.contains("error: "), "{args:?}: no error line:\n{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: expected {n:?} in:\n{stderr}");
    }
}

#[test]
fn bad_input_ends_in_a_clear_message_and_a_nonzero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    fails_with(&["run", "--plugin", "no-such-plugin", "--budget", "smoke"], &["error:", "libno_such_plugin.so"]);
    fails_with(&["run", "--plugin", "/tmp/definitely/missing.so"], &["not found", "missing.so"]);
    fails_with(&["run", "--plugin", "fixed-time", "--budget", "huge"], &["unknown budget \"huge\""]);
    fails_with(&["run", "--plugin", "fixed-time", "--horizon", "700"], &["multiple of the 600 s"]);
    fn compare(pair: &str) -> Vec<&str> {
        vec!["compare", "--plugin", "fixed-time", "--plugin", "greedy", "--pair", pair]
    }
    fails_with(&compare("fixed-time,nope"), &["--pair", "no controller is labelled \"nope\"", "fixed-time, greedy"]);
    fails_with(&compare("greedy"), &["--pair \"greedy\": expected BASE,OTHER"]);
    fails_with(&compare("greedy,greedy"), &["paired with itself"]);
    fails_with(&[compare("fixed-time,greedy"), vec!["--rollouts", "1"]].concat(), &["--pair needs 2 rollouts"]);
    fails_with(
        &["run", "--plugin", "fixed-time", "--network", "atlantis"],
        &["unknown network \"atlantis\"", "grid5x5"],
    );
    let cfg = d.join("bad.toml");
    std::fs::write(&cfg, "green_seconds = 3\n").unwrap();
    let spec = format!("fixed-time@{}", cfg.display());
    fails_with(&["run", "--plugin", &spec, "--budget", "smoke"], &["fixed-time", "unknown field `green_seconds`"]);
    let spec = format!("fixed-time@{}", d.join("absent.toml").display());
    fails_with(&["run", "--plugin", &spec], &["reading config", "absent.toml"]);
    // A demand folder with a broken CSV: the file and line are named.
    let demand = d.join("demand");
    std::fs::create_dir_all(&demand).unwrap();
    for g in networks::grid5x5::demand::GROUP_NAMES {
        std::fs::write(demand.join(format!("{g}.csv")), "origin_edge,dest_edge,veh_per_hour\nnp1_nt1,nt5_np6,10\n")
            .unwrap();
    }
    std::fs::write(demand.join("Uniform.csv"), "origin_edge,dest_edge,veh_per_hour\nnp1_nt1,nt5_np6,ten\n").unwrap();
    let dd = demand.display().to_string();
    fails_with(&["run", "--plugin", "fixed-time", "--demand-dir", &dd], &["Uniform.csv", "line 2"]);
    std::fs::remove_file(demand.join("Uniform.csv")).unwrap();
    fails_with(&["run", "--plugin", "fixed-time", "--demand-dir", &dd], &["missing Uniform.csv"]);
    // An edge the network lacks is a typo, not an unroutable pair: fatal, with the group named.
    std::fs::write(demand.join("Uniform.csv"), "origin_edge,dest_edge,veh_per_hour\nnp1_nt1,nt5_np66,10\n").unwrap();
    fails_with(
        &["run", "--plugin", "fixed-time", "--demand-dir", &dd],
        &["nt5_np66", "groups Uniform", "edges the network does not have"],
    );
    // A library that is not a plugin.
    let sumo_lib = libsumo::sumo_home().join("lib64/libsumocpp.so").display().to_string();
    fails_with(&["run", "--plugin", &sumo_lib], &["not a drmarl plugin"]);
}

#[test]
fn a_plugin_that_panics_or_misbehaves_mid_run_is_reported_by_name() {
    let work = tempfile::tempdir().unwrap();
    let lib = build_outside_crate(&workspace_root().join("tests/fixtures/misbehaving-plugin"), work.path(), None);
    for (mode, needles) in [
        ("panic-act", vec!["misbehaving", "panicked", "deliberate panic in act"]),
        ("bad-actions", vec!["action 99", "out of range"]),
        ("panic-create", vec!["misbehaving", "deliberate panic in create"]),
    ] {
        let cfg = work.path().join(format!("{mode}.toml"));
        std::fs::write(&cfg, mode).unwrap();
        let spec = format!("{}@{}", lib.display(), cfg.display());
        let out = work.path().join(mode).display().to_string();
        fails_with(&["run", "--plugin", &spec, "--budget", "smoke", "--out", &out], &needles);
    }
}

/// Built with panic = "abort", the same plugin's panic would kill the host by SIGABRT before the
/// guard could turn it into an error, so the library is refused at load, before any episode.
#[test]
fn a_plugin_built_to_abort_on_panic_is_refused_before_it_runs() {
    let work = tempfile::tempdir().unwrap();
    let fixture = workspace_root().join("tests/fixtures/misbehaving-plugin");
    let lib = build_outside_crate_with(&fixture, work.path(), None, "[profile.dev]\npanic = \"abort\"\n");
    let cfg = work.path().join("panic-act.toml");
    std::fs::write(&cfg, "panic-act").unwrap();
    let spec = format!("{}@{}", lib.display(), cfg.display());
    let out = work.path().join("run");
    let lib_name = lib.file_name().unwrap().to_string_lossy().into_owned();
    fails_with(
        &["run", "--plugin", &spec, "--budget", "smoke", "--out", &out.display().to_string()],
        &[&lib_name, "built with panic = \"abort\"", "panic = \"unwind\""],
    );
    assert!(!out.join("phase1").exists(), "refused before any training");
    fails_with(&["plugins", &lib.display().to_string()], &["built with panic = \"abort\""]);
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn the_authors_demand_files_can_drive_the_evaluation() {
    let demand = shared_data("grid5x5/demand");
    let dir = tempfile::tempdir().unwrap();
    let dd = demand.display().to_string();
    let r = smoke("max-pressure", dir.path(), &["--demand-dir", &dd]);
    let groups = r["controllers"][0]["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 12);
    assert_eq!(groups[11]["name"], "unseen_5x5_sparse");
    assert_eq!(groups[11]["unseen"], true);
}

#[test]
fn plugins_lists_and_inspects_the_libraries() {
    let (code, stdout, stderr) = run_host(&["plugins"]);
    assert_eq!(code, 0, "{stderr}");
    for name in ["fixed-time", "max-pressure", "greedy", "network-program"] {
        assert!(
            stdout.contains(&format!("{name} 0.1.0 (controller, plugin-api {})", plugin_api::ABI_VERSION)),
            "{stdout}"
        );
    }
    for name in ["cnn", "gcn"] {
        assert!(
            stdout.contains(&format!(
                "{name} 0.1.0 (estimator backbone, plugin-api {}, learns)",
                plugin_api::ABI_VERSION
            )),
            "{stdout}"
        );
    }
    let (code, stdout, _) = run_host(&["plugins", "max-pressure"]);
    assert_eq!(code, 0);
    assert!(stdout.contains("min_green_s = 5.0"), "{stdout}");
    let (code, stdout, _) = run_host(&["plugins", "gcn"]);
    assert_eq!(code, 0);
    assert!(stdout.contains("pooling = \"max\""), "{stdout}");
    let (code, _, stderr) = run_host(&["plugins", "nonexistent"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("not found"), "{stderr}");
}

/// `--plugin NAME` is a plugin name even when the current folder holds something of that name.
#[test]
fn a_plugin_name_is_never_taken_for_a_folder_of_the_same_name() {
    let cwd = tempfile::tempdir().unwrap();
    for name in ["ppo", "max-pressure"] {
        std::fs::create_dir_all(cwd.path().join(name)).unwrap();
    }
    let (code, stdout, stderr) = integration_tests::run_host_in(cwd.path(), &["plugins", "ppo"]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.starts_with("ppo "), "{stdout}");
    let (code, _, stderr) = integration_tests::run_host_in(
        cwd.path(),
        &["run", "--plugin", "max-pressure", "--budget", "smoke", "--out", "o"],
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(cwd.path().join("o/report.json").exists());
    // A path is a path: ./ppo is the folder, and not a library.
    let (code, _, stderr) = integration_tests::run_host_in(cwd.path(), &["plugins", "./ppo"]);
    assert_eq!(code, 1);
    assert!(stderr.contains("./ppo"), "{stderr}");
}

/// One failing controller does not take the others with it: `host compare` writes the report of
/// those that finished, names the failure, ends with exit code 1; rerunning after the fix keeps
/// every finished group and gives the bytes of a run that never failed, in this process and in
/// workers.
#[test]
fn a_failing_controller_leaves_the_others_report_and_a_rerun_resumes() {
    let work = tempfile::tempdir().unwrap();
    let w = work.path();
    let lib = build_outside_crate(&workspace_root().join("tests/fixtures/misbehaving-plugin"), w, None);
    let cfg = w.join("mode.toml");
    let spec = format!("bad={}@{}", lib.display(), cfg.display());
    for workers in ["1", "2"] {
        let (out, fresh) = (w.join(format!("resumed-{workers}")), w.join(format!("fresh-{workers}")));
        let args = |o: &Path| {
            vec![
                "compare".to_string(),
                "--plugin".into(),
                "fixed-time".into(),
                "--plugin".into(),
                spec.clone(),
                "--plugin".into(),
                "max-pressure".into(),
                "--budget".into(),
                "smoke".into(),
                "--workers".into(),
                workers.into(),
                "--out".into(),
                o.display().to_string(),
            ]
        };
        let run = |o: &Path| {
            let a = args(o);
            run_host(&a.iter().map(String::as_str).collect::<Vec<_>>())
        };
        std::fs::write(&cfg, "panic-act").unwrap();
        let (code, _, stderr) = run(&out);
        assert_eq!(code, 1, "{stderr}");
        assert!(
            stderr.contains("1 of 3 controller(s) failed") && stderr.contains("deliberate panic in act"),
            "{stderr}"
        );
        let r = read_json(&out.join("report.json"));
        let labels: Vec<&str> =
            r["controllers"].as_array().unwrap().iter().map(|c| c["label"].as_str().unwrap()).collect();
        assert_eq!(labels, ["fixed-time", "max-pressure"]);
        assert_eq!(r["failed"][0]["label"], "bad");
        assert!(std::fs::read_to_string(out.join("report.md")).unwrap().contains("`bad` failed"));
        // Fixed: only the failed controller runs again, and the bytes are a clean run's.
        std::fs::write(&cfg, "").unwrap();
        let (code, _, stderr) = run(&out);
        assert_eq!(code, 0, "{stderr}");
        assert!(stderr.contains("24 finished group result(s) kept"), "{stderr}");
        // report.md says whose time it counts: the two that finished before ran no episode now.
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        let kept = md.lines().filter(|l| l.contains("(every group's result kept from an earlier run)")).count();
        assert_eq!(kept, 2, "{md}");
        let (code, _, stderr) = run(&fresh);
        assert_eq!(code, 0, "{stderr}");
        for f in ["report.json", "groups.csv", "timeseries.csv"] {
            assert!(std::fs::read(out.join(f)).unwrap() == std::fs::read(fresh.join(f)).unwrap(), "{f} differs");
        }
    }
}

/// Every option of every command is described in its `--help` (a line that is only a default
/// does not count), and `eval --help` lists only what `eval` accepts.
#[test]
fn every_option_of_every_command_has_a_description() {
    for cmd in ["run", "eval", "train", "compare", "plugins", "networks", "bench"] {
        let (code, stdout, stderr) = run_host(&[cmd, "--help"]);
        assert_eq!(code, 0, "{cmd}: {stderr}");
        let lines: Vec<&str> = stdout.lines().collect();
        let mut options = 0;
        for (i, l) in lines.iter().enumerate() {
            let t = l.trim_start();
            let indent = l.len() - t.len();
            let is_option = (t.starts_with("--") || t.starts_with("-h") || t.starts_with('<') || t.starts_with('['))
                && indent > 0
                && indent < 8;
            if !is_option {
                continue;
            }
            options += 1;
            // clap puts the description on the same line (short help) or on the next, indented.
            let same_line = t.split_once("  ").map(|(_, d)| d.trim()).unwrap_or_default();
            let next = lines.get(i + 1).copied().unwrap_or_default();
            let below = if next.len() - next.trim_start().len() >= 8 { next.trim() } else { "" };
            let text = if same_line.is_empty() { below } else { same_line };
            let described = !text.is_empty() && !text.starts_with("[default");
            assert!(described, "{cmd}: {t:?} has no description:\n{stdout}");
        }
        assert!(options >= 2, "{cmd}: no options found in:\n{stdout}");
    }
    let (_, eval, _) = run_host(&["eval", "--help"]);
    for run_only in ["--estimator", "--ablation", "--envs"] {
        assert!(!eval.contains(run_only), "eval --help lists {run_only}");
    }
}
