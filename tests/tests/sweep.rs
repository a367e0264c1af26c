//! Experiment files, `host sweep` on both engines (a real Slurm cluster, started by
//! scripts/test.sh through scripts/slurm-local.sh) and `host aggregate`, on real SUMO.
use integration_tests::{host_bin, plugin_lib, run_host, run_host_in};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&read(p)).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// A sweep of the two fixed controllers over two seeds at the smoke budget, into `out`.
fn smoke_sweep(dir: &Path, out: &str, extra_grid: &str) -> PathBuf {
    let file = dir.join(format!("{out}.toml"));
    std::fs::write(
        &file,
        format!(
            "name = \"smoke\"\nout = \"{out}\"\n[experiment]\ncommand = \"eval\"\nbudget = \"smoke\"\n\
             [grid]\nplugin = [\"fixed-time\", \"max-pressure\"]\n{extra_grid}seed = [1, 2]\n"
        ),
    )
    .unwrap();
    file
}

/// Whether a Slurm cluster answers here (`SLURM_CONF` and `sinfo`).
fn slurm_up() -> bool {
    std::env::var_os("SLURM_CONF").is_some()
        && std::process::Command::new("sinfo").arg("-h").output().is_ok_and(|o| o.status.success())
}

#[test]
fn a_slurm_sweep_aggregates_to_the_bytes_of_a_local_one() {
    if !slurm_up() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must run a Slurm cluster (scripts/test.sh starts one with scripts/slurm-local.sh)"
        );
        eprintln!("skipped: no Slurm cluster here (eval \"$(scripts/slurm-local.sh start)\" starts one)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let local = smoke_sweep(dir.path(), "local", "");
    let slurm = smoke_sweep(dir.path(), "slurm", "");
    let (code, _, err) = run_host(&["sweep", &local.display().to_string()]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("4 jobs, 0 finished before (skipped), 4 to run"), "{err}");
    let (code, _, err) = run_host(&["sweep", &slurm.display().to_string(), "--engine", "slurm"]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("submitted job array"), "{err}");
    let agg = dir.path().join("slurm/aggregate/aggregate.json");
    let start = Instant::now();
    while !agg.is_file() {
        assert!(start.elapsed() < Duration::from_secs(600), "the Slurm aggregation job did not finish in 10 minutes");
        std::thread::sleep(Duration::from_millis(500));
    }
    // The aggregate is renamed into place last; give the job a moment to write its siblings.
    std::thread::sleep(Duration::from_secs(1));
    for f in ["aggregate.json", "aggregate.md", "arms.csv", "paired.csv"] {
        let (a, b) = (dir.path().join("local/aggregate").join(f), dir.path().join("slurm/aggregate").join(f));
        assert_eq!(read(&a), read(&b), "{f} differs between the engines");
    }
    for job in ["fixed-time_seed1", "fixed-time_seed2", "max-pressure_seed1", "max-pressure_seed2"] {
        let (a, b) = (dir.path().join("local/jobs").join(job), dir.path().join("slurm/jobs").join(job));
        assert_eq!(read(&a.join("report.json")), read(&b.join("report.json")), "{job}");
        assert_eq!(read(&b.join("exit-status")).trim(), "0");
    }
    let (code, status, err) = run_host(&["sweep", "status", &slurm.display().to_string()]);
    assert_eq!(code, 0, "{err}");
    assert!(status.contains("4 jobs") && status.contains("4 done"), "{status}");
    assert!(status.contains("slurm: array job"), "{status}");
    assert!(read(&dir.path().join("slurm/slurm/array.sh")).contains("#SBATCH --array=0-3"));
}

#[test]
fn the_aggregate_is_the_mean_over_seeds_and_the_paired_difference() {
    let dir = tempfile::tempdir().unwrap();
    let file = smoke_sweep(dir.path(), "s", "");
    let (code, out, err) = run_host(&["sweep", &file.display().to_string(), "--plan"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("4 jobs of `host eval` over plugin × seed"), "{out}");
    assert!(out.contains("pending  jobs/max-pressure_seed2  (plugin=max-pressure, seed=2)"), "{out}");
    assert!(!dir.path().join("s").exists(), "--plan writes nothing");
    let (code, _, err) = run_host(&["sweep", &file.display().to_string()]);
    assert_eq!(code, 0, "{err}");
    let s = dir.path().join("s");
    let report = |job: &str| json(&s.join("jobs").join(job).join("report.json"));
    let avg = |job: &str| report(job)["controllers"][0]["average"]["queue"].as_f64().unwrap();
    let worst = |job: &str| report(job)["controllers"][0]["worst"]["queue"].as_f64().unwrap();
    let g3 = |job: &str| report(job)["controllers"][0]["groups"][2]["queue"].as_f64().unwrap();
    assert_eq!(report("fixed-time_seed2")["seed"], 2);
    let agg = json(&s.join("aggregate/aggregate.json"));
    let sc = &agg["scenarios"][0];
    assert_eq!(sc["network"], "grid5x5");
    let arms = sc["arms"].as_array().unwrap();
    assert_eq!(arms.len(), 2, "{sc}");
    assert_eq!(arms[0]["name"], "fixed-time");
    assert_eq!(arms[0]["seeds"], serde_json::json!([1, 2]));
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9 * (1.0 + b.abs());
    let m = |v: &serde_json::Value| v["mean"].as_f64().unwrap();
    assert!(close(m(&arms[0]["average_queue"]), (avg("fixed-time_seed1") + avg("fixed-time_seed2")) / 2.0));
    assert!(close(m(&arms[1]["worst_queue"]), (worst("max-pressure_seed1") + worst("max-pressure_seed2")) / 2.0));
    assert!(close(m(&arms[1]["groups"][2]["queue"]), (g3("max-pressure_seed1") + g3("max-pressure_seed2")) / 2.0));
    // Two seeds: the bootstrap means are x1, (x1 + x2)/2 and x2, so the interval is [min, max].
    let (a1, a2) = (avg("fixed-time_seed1"), avg("fixed-time_seed2"));
    assert!(close(arms[0]["average_queue"]["ci_lo"].as_f64().unwrap(), a1.min(a2)));
    assert!(close(arms[0]["average_queue"]["ci_hi"].as_f64().unwrap(), a1.max(a2)));
    let p = &sc["paired"][0];
    assert_eq!((p["a"].as_str(), p["b"].as_str()), (Some("fixed-time"), Some("max-pressure")));
    let d1 = avg("fixed-time_seed1") - avg("max-pressure_seed1");
    let d2 = avg("fixed-time_seed2") - avg("max-pressure_seed2");
    assert!(close(m(&p["average_queue"]), (d1 + d2) / 2.0));
    assert_eq!(p["average_queue"]["a_lower"], [d1, d2].iter().filter(|d| **d < 0.0).count());
    let md = read(&s.join("aggregate/aggregate.md"));
    assert!(md.contains("| fixed-time − max-pressure | 2 |"), "{md}");
    assert!(s.join("aggregate/plots/s1_queue_bars.png").is_file());
    assert!(s.join("aggregate/plots/s1_heatmap_queue.svg").is_file());
    // `host aggregate` over the job folders themselves gives the same statistics.
    let jobs: Vec<String> = ["fixed-time_seed1", "fixed-time_seed2", "max-pressure_seed1", "max-pressure_seed2"]
        .iter()
        .map(|j| s.join("jobs").join(j).display().to_string())
        .collect();
    let again = dir.path().join("again");
    let mut args = vec!["aggregate", "--out", again.to_str().unwrap()];
    args.extend(jobs.iter().map(String::as_str));
    let (code, _, err) = run_host(&args);
    assert_eq!(code, 0, "{err}");
    assert_eq!(read(&again.join("arms.csv")), read(&s.join("aggregate/arms.csv")));
    assert_eq!(read(&again.join("paired.csv")), read(&s.join("aggregate/paired.csv")));
    // Every report names the environment it ran on; seeds of one arm on two environments (the
    // network edited between them, say) do not pool.
    let print = report("fixed-time_seed1")["environment"].as_str().unwrap().to_string();
    assert_eq!(print.len(), 64);
    assert_eq!(report("fixed-time_seed2")["environment"], print.as_str(), "the seed changes no file");
    let edited = s.join("jobs/fixed-time_seed2/report.json");
    std::fs::write(&edited, read(&edited).replace(&print, &"0".repeat(64))).unwrap();
    let (code, _, err) = run_host(&args);
    assert_ne!(code, 0);
    assert!(err.contains("ran on different environments") && err.contains("fixed-time_seed1"), "{err}");
    // Nor do seeds run under two reward settings (one of them with --env-config).
    std::fs::write(&edited, read(&edited).replace(&"0".repeat(64), &print)).unwrap();
    let mut r2 = report("fixed-time_seed2");
    assert_eq!(r2["environment_settings"], report("fixed-time_seed1")["environment_settings"]);
    assert_eq!(r2["environment_settings"]["reward"]["wait_coef"], 0.2, "the grid's reward: {r2}");
    r2["environment_settings"]["reward"]["wait_coef"] = serde_json::json!(0.5);
    std::fs::write(&edited, r2.to_string()).unwrap();
    let (code, _, err) = run_host(&args);
    assert_ne!(code, 0);
    assert!(err.contains("different environment settings (reward.wait_coef: 0.2 against 0.5"), "{err}");
}

#[test]
fn a_failed_job_is_reported_the_others_aggregate_and_a_rerun_skips_the_finished() {
    let dir = tempfile::tempdir().unwrap();
    // A 900 s horizon is not a multiple of the 600 s window: those jobs fail when they start.
    let file = dir.path().join("f.toml");
    std::fs::write(
        &file,
        "out = \"f\"\n[experiment]\ncommand = \"eval\"\nplugin = \"fixed-time\"\nbudget = \"smoke\"\n\
         [grid]\nhorizon = [600, 900]\nseed = [1, 2]\n",
    )
    .unwrap();
    let (code, _, err) = run_host(&["sweep", &file.display().to_string()]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("2 of 4 jobs failed"), "{err}");
    assert!(err.contains("horizon-900_seed1") && err.contains("multiple of the 600 s"), "{err}");
    let f = dir.path().join("f");
    let agg = json(&f.join("aggregate/aggregate.json"));
    assert_eq!(agg["scenarios"][0]["arms"][0]["seeds"], serde_json::json!([1, 2]));
    assert_eq!(agg["missing"].as_array().unwrap().len(), 2, "{agg}");
    let before = std::fs::metadata(f.join("jobs/horizon-600_seed1/report.json")).unwrap().modified().unwrap();
    let (code, _, err) = run_host(&["sweep", &file.display().to_string()]);
    assert_eq!(code, 1);
    assert!(err.contains("4 jobs, 2 finished before (skipped), 2 to run"), "{err}");
    let after = std::fs::metadata(f.join("jobs/horizon-600_seed1/report.json")).unwrap().modified().unwrap();
    assert_eq!(before, after, "a finished job ran again");
    let (_, status, _) = run_host(&["sweep", "status", &file.display().to_string()]);
    assert!(status.contains("2 done, 2 failed"), "{status}");
    assert!(status.contains("failed   jobs/horizon-900_seed2  exit 1: error:"), "{status}");
    // A job stopped without a word (no exit status) says what its log said last, and when.
    std::fs::remove_file(f.join("jobs/horizon-600_seed2/exit-status")).unwrap();
    let last = read(&f.join("jobs/horizon-600_seed2/job.log"))
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap()
        .trim()
        .to_string();
    let (_, status, _) = run_host(&["sweep", "status", &file.display().to_string()]);
    assert!(status.contains("1 done, 2 failed, 1 stopped"), "{status}");
    assert!(status.contains(&format!("stopped  jobs/horizon-600_seed2  {last} (log written ")), "{status}");
    assert!(status.contains("ago); rerunning the sweep resumes it"), "{status}");
    // While a command holds the job's folder, the job is running, and status names who runs it.
    let held = host::folder_lock::FolderLock::acquire_as(&f.join("jobs/horizon-600_seed2"), "host run").unwrap();
    let (_, status, _) = run_host(&["sweep", "status", &file.display().to_string()]);
    assert!(status.contains("1 done, 2 failed, 1 running"), "{status}");
    let who = format!("running  jobs/horizon-600_seed2  pid {} on ", std::process::id());
    assert!(status.contains(&who) && status.contains(&format!(" · {last} (log written ")), "{status}");
    drop(held);
    // The same sweep into another folder (--out) runs there and is followed there.
    let elsewhere = dir.path().join("elsewhere");
    let (code, _, err) = run_host(&["sweep", &file.display().to_string(), "--out", &elsewhere.display().to_string()]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("4 jobs, 0 finished before (skipped), 4 to run"), "{err}");
    assert!(elsewhere.join("jobs/horizon-600_seed1/report.json").is_file());
    let (_, status, _) =
        run_host(&["sweep", "status", &file.display().to_string(), "--out", &elsewhere.display().to_string()]);
    assert!(status.contains("2 done, 2 failed"), "{status}");
    assert!(!status.contains("no sweep has run"), "{status}");
    // A folder no sweep ran in (a forgotten --out) says so instead of listing a queue.
    let nowhere = dir.path().join("nowhere");
    let (code, status, err) =
        run_host(&["sweep", "status", &file.display().to_string(), "--out", &nowhere.display().to_string()]);
    assert_eq!(code, 0, "{err}");
    assert!(status.contains("4 pending"), "{status}");
    assert!(status.contains(&format!("no sweep has run in {} yet", nowhere.display())), "{status}");
}

#[test]
fn bad_sweeps_are_refused_before_any_job_and_slurm_needs_sbatch() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let cases = [
        (
            "unknown.toml",
            "[experiment]\nplugin = \"greedy\"\n[grid]\nseed = [1]\nsede = [2]\n",
            "grid.sede: not a field",
        ),
        ("empty.toml", "[experiment]\nplugin = \"greedy\"\n[grid]\nplugin = []\n", "grid.plugin is empty"),
        ("none.toml", "[experiment]\nplugin = \"greedy\"\n[grid]\nseed = [1]\n[grid2]\n", "unknown field `grid2`"),
        (
            "missing.toml",
            "[experiment]\ncommand = \"eval\"\n[grid]\nplugin = [\"greedy\", \"no-such-plugin\"]\nseed = [1]\n",
            "no-such-plugin",
        ),
        ("overflow.toml", "[grid]\nseed = { first = 9223372036854775800, count = 10 }\n", "overflow"),
    ];
    for (name, text, want) in cases {
        let (code, _, err) = run_host(&["sweep", &write(name, text)]);
        assert_eq!(code, 1, "{name}: {err}");
        assert!(err.contains(want), "{name}: {err}");
        assert!(!dir.path().join("out").exists(), "{name}: a job folder was written");
    }
    let ok = smoke_sweep(dir.path(), "d", "");
    // --dry-run writes the scripts without Slurm.
    let (code, out, err) = run_host(&["sweep", &ok.display().to_string(), "--engine", "slurm", "--dry-run"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("sbatch --parsable") && out.contains("--dependency=afterany:"), "{out}");
    let array = read(&dir.path().join("d/slurm/array.sh"));
    assert!(array.contains("#SBATCH --array=0-3") && array.contains("#SBATCH --cpus-per-task=1"), "{array}");
    assert!(!dir.path().join("d/jobs/fixed-time_seed1/job.log").exists());
    // Without sbatch on PATH the error names the package.
    let out = std::process::Command::new(host_bin())
        .args(["sweep", &ok.display().to_string(), "--engine", "slurm"])
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("`sbatch` is not on PATH") && err.contains("slurm-client"), "{err}");
    let (code, _, err) = run_host(&["sweep", &ok.display().to_string(), "--dry-run"]);
    assert_eq!(code, 1);
    assert!(err.contains("--dry-run writes Slurm batch scripts"), "{err}");
    // --out is relative to the current folder, and a folder of another sweep is refused, by the
    // run and by status, before anything is written.
    let other = dir.path().join("other.toml");
    std::fs::write(&other, read(&ok).replace("name = \"smoke\"", "name = \"other\"")).unwrap();
    for args in [vec!["sweep", "other.toml", "--out", "d"], vec!["sweep", "status", "other.toml", "--out", "d"]] {
        let (code, _, err) = run_host_in(dir.path(), &args);
        assert_eq!(code, 1, "{args:?}: {err}");
        assert!(err.contains("holds sweep `smoke`, not `other`"), "{args:?}: {err}");
    }
    let (code, out, err) = run_host_in(dir.path(), &["sweep", "other.toml", "--out", "elsewhere/o", "--plan"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains(&format!("into {}", dir.path().join("elsewhere/o").display())), "{out}");
}

#[test]
fn an_experiment_file_is_the_command_and_every_output_records_one() {
    let dir = tempfile::tempdir().unwrap();
    let e = dir.path().join("e.toml");
    std::fs::write(
        &e,
        "command = \"eval\"\nplugin = \"max-pressure\"\nbudget = \"smoke\"\nseed = 5\nout = \"first\"\n",
    )
    .unwrap();
    let (code, _, err) = run_host(&["eval", "--experiment", &e.display().to_string()]);
    assert_eq!(code, 0, "{err}");
    let first = dir.path().join("first");
    assert_eq!(json(&first.join("report.json"))["seed"], 5);
    let record = read(&first.join("experiment.toml"));
    for want in [
        "command = \"eval\"",
        "seed = 5",
        "network = \"grid5x5\"",
        "budget = \"smoke\"",
        "out = \".\"",
        "[provenance]",
        "sumo_version = \"1.28.0\"",
    ] {
        assert!(record.contains(want), "{want} missing from\n{record}");
    }
    // The plugin's hash is the library's.
    let lib = std::fs::read(plugin_lib("max-pressure")).unwrap();
    let sha = {
        use sha2::Digest;
        sha2::Sha256::digest(&lib).iter().map(|b| format!("{b:02x}")).collect::<String>()
    };
    assert!(record.contains(&format!("sha256 = \"{sha}\"")), "{record}");
    let commit = record.lines().find(|l| l.starts_with("git_commit")).unwrap();
    assert!(commit.len() == "git_commit = \"\"".len() + 40 || commit.contains("unknown"), "{commit}");
    // Rerun from the record elsewhere: the same report; an option typed after it wins.
    let (code, _, err) = run_host_in(
        dir.path(),
        &["eval", "--experiment", &first.join("experiment.toml").display().to_string(), "--out", "second"],
    );
    assert_eq!(code, 0, "{err}");
    assert_eq!(read(&first.join("report.json")), read(&dir.path().join("second/report.json")));
    let (code, _, err) =
        run_host_in(dir.path(), &["eval", "--experiment", &e.display().to_string(), "--seed", "6", "--out", "third"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(json(&dir.path().join("third/report.json"))["seed"], 6);
    // A field of another command, and an experiment of another command, are refused.
    std::fs::write(&e, "plugin = \"max-pressure\"\nablation = \"random-mixture\"\n").unwrap();
    let (code, _, err) = run_host(&["eval", "--experiment", &e.display().to_string()]);
    assert_eq!(code, 1);
    assert!(err.contains("`ablation` is not an option of `host eval`"), "{err}");
    std::fs::write(&e, "command = \"compare\"\nplugins = [\"greedy\"]\n").unwrap();
    let (code, _, err) = run_host(&["run", "--experiment", &e.display().to_string()]);
    assert_eq!(code, 1);
    assert!(err.contains("an experiment for `host compare`"), "{err}");
}

#[test]
fn the_example_sweep_files_expand_and_their_plugins_load() {
    let dir = tempfile::tempdir().unwrap();
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let mut seen = 0;
    for entry in std::fs::read_dir(&examples).unwrap() {
        let file = entry.unwrap().path();
        if file.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        seen += 1;
        let out = dir.path().join(file.file_stem().unwrap());
        let (code, plan, err) =
            run_host(&["sweep", &file.display().to_string(), "--plan", "--out", &out.display().to_string()]);
        assert_eq!(code, 0, "{}: {err}", file.display());
        assert!(plan.contains(" jobs of `host ") && plan.contains("pending"), "{}: {plan}", file.display());
    }
    assert!(seen >= 4, "only {seen} example sweep files in {}", examples.display());
}
