//! Bad input of every kind the host takes: plugin files and configs, environment and estimator
//! configs, demand CSVs, network files, numbers, output folders, checkpoints and resume folders.
//! Each case must end with exit code 1 (2 for command-line usage, from clap), no signal, no
//! panic of the host, an error naming the input and the cause, and no episode run.
use integration_tests::{host_bin, plugin_lib};
use std::path::Path;

/// One bad command: its arguments (run in a scratch folder holding the test's files), the exit
/// code it must end with, and words its error must contain.
struct Case {
    args: Vec<String>,
    code: i32,
    needles: Vec<String>,
}

fn case(args: &[&str], needles: &[&str]) -> Case {
    Case {
        args: args.iter().map(|s| s.to_string()).collect(),
        code: 1,
        needles: needles.iter().map(|s| s.to_string()).collect(),
    }
}

fn usage(args: &[&str], needles: &[&str]) -> Case {
    Case { code: 2, ..case(args, needles) }
}

/// Runs every case in `dir`; returns one line per case that did not behave.
fn check(dir: &Path, cases: &[Case]) -> Vec<String> {
    let mut failures = Vec::new();
    for c in cases {
        let out = std::process::Command::new(host_bin()).args(&c.args).current_dir(dir).output().expect("host runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        let mut wrong = Vec::new();
        match out.status.code() {
            Some(code) if code == c.code => {}
            Some(code) => wrong.push(format!("exit code {code}, expected {}", c.code)),
            None => wrong.push("killed by a signal".into()),
        }
        if stderr.contains("thread 'main' panicked") || stderr.contains("RUST_BACKTRACE") {
            wrong.push("the host panicked".into());
        }
        for n in &c.needles {
            if !stderr.contains(n.as_str()) {
                wrong.push(format!("no {n:?} in the message"));
            }
        }
        // No episode ran: nothing a finished episode writes exists.
        for f in ["o/curve.csv", "o/report.json", "o/checkpoints", "out"] {
            if dir.join(f).exists() {
                wrong.push(format!("{f} was written"));
            }
        }
        if !wrong.is_empty() {
            failures.push(format!("host {:?}: {}\n{stderr}", c.args, wrong.join("; ")));
        }
        let _ = std::fs::remove_dir_all(dir.join("o"));
    }
    failures
}

fn write(dir: &Path, name: &str, text: &str) {
    let p = dir.join(name);
    if let Some(d) = p.parent() {
        std::fs::create_dir_all(d).unwrap();
    }
    std::fs::write(p, text).unwrap();
}

/// A demand folder with the grid's 11 training groups, `Uniform.csv` replaced by `uniform`.
fn demand_dir(dir: &Path, name: &str, uniform: &str) {
    for g in networks::grid5x5::demand::GROUP_NAMES {
        write(dir, &format!("{name}/{g}.csv"), "origin_edge,dest_edge,veh_per_hour\nnp1_nt1,nt5_np6,10\n");
    }
    write(dir, &format!("{name}/Uniform.csv"), uniform);
}

#[test]
fn bad_plugins_configs_numbers_and_files_are_refused_clearly() {
    let work = tempfile::tempdir().unwrap();
    let d = work.path();
    // Plugin files that are not plugins for this host.
    let ppo = std::fs::read(plugin_lib("ppo")).unwrap();
    std::fs::write(d.join("truncated.so"), &ppo[..200_000]).unwrap();
    let mut foreign = ppo.clone();
    foreign[18..20].copy_from_slice(&(if std::env::consts::ARCH == "aarch64" { 62u16 } else { 183 }).to_le_bytes());
    std::fs::write(d.join("foreign.so"), &foreign).unwrap();
    write(d, "text.so", "this is no library");
    let mut header_only = ppo[..64].to_vec();
    header_only.extend_from_slice(&[0; 16]);
    std::fs::write(d.join("header.so"), &header_only).unwrap();
    std::fs::create_dir_all(d.join("folder.so")).unwrap();
    let sumo = libsumo::sumo_home().join("lib64/libsumocpp.so").display().to_string();
    // Configs.
    write(d, "ft-unknown.toml", "green_seconds = 3\n");
    write(d, "ft-syntax.toml", "green_s = = 3\n");
    write(d, "ppo-lstm.toml", "lstm = 100000000\n");
    write(d, "ppo-nan.toml", "lr = nan\n");
    write(d, "ppo-gamma.toml", "gamma = 2.0\n");
    write(d, "ppo-epochs.toml", "epochs = 0\n");
    write(d, "ppo-threads.toml", "threads = 100000\n");
    write(d, "ppo-entropy.toml", "entropy_coef = inf\n");
    write(d, "iql-buffer.toml", "buffer_size = 100000000\n");
    write(d, "iql-eps.toml", "epsilon_init = 1.5\n");
    write(d, "gcn-pool.toml", "pooling = \"sum\"\n");
    write(d, "cnn-big.toml", "conv1 = 1000000\n");
    write(d, "env-inf.toml", "[reward]\nwait_coef = inf\n");
    write(d, "env-neg.toml", "[observation]\nwave_norm = -1.0\n");
    write(d, "env-nan.toml", "[observation]\nzone_m = nan\n");
    write(d, "env-field.toml", "[reward]\nwait_coefficient = 1.0\n");
    write(d, "env-import.toml", "[import]\nneighbour_hops = 2\n");
    write(d, "env-syntax.toml", "[reward\n");
    write(d, "est-batch.toml", "batch_size = 0\n");
    write(d, "est-buffer.toml", "buffer_capacity = 1000000000\n");
    write(d, "est-inf.toml", "init_log_std = inf\n");
    write(d, "est-field.toml", "temperature = 3.0\n");
    write(d, "est-order.toml", "min_log_std = 1.0\nmax_log_std = 0.0\n");
    // Demand folders.
    let header = "origin_edge,dest_edge,veh_per_hour\n";
    demand_dir(d, "dd-text", &format!("{header}np1_nt1,nt5_np6,ten\n"));
    demand_dir(d, "dd-negative", &format!("{header}np1_nt1,nt5_np6,-4\n"));
    demand_dir(d, "dd-huge", &format!("{header}np1_nt1,nt5_np6,1e12\n"));
    demand_dir(d, "dd-dup", &format!("{header}np1_nt1,nt5_np6,10\nnp1_nt1,nt5_np6,5\n"));
    demand_dir(d, "dd-edge", &format!("{header}np1_nt1,nt5_np66,10\n"));
    demand_dir(d, "dd-empty-id", &format!("{header}np1_nt1,,10\n"));
    demand_dir(d, "dd-header", "from,to,rate\nnp1_nt1,nt5_np6,10\n");
    demand_dir(d, "dd-inf", &format!("{header}np1_nt1,nt5_np6,inf\n"));
    let many: String = (0..80).map(|i| format!("e{i},f{i},19999\n")).collect();
    demand_dir(d, "dd-total", &format!("{header}{many}"));
    demand_dir(d, "dd-missing", header);
    std::fs::remove_file(d.join("dd-missing/Uniform.csv")).unwrap();
    // Network files.
    write(d, "garbage.net.xml", "<net><edge id=\"a\"");
    write(d, "empty.net.xml", "");
    write(
        d,
        "plain.net.xml",
        "<net><edge id=\"a\" from=\"x\" to=\"y\"><lane id=\"a_0\" index=\"0\" speed=\"1\" length=\"5\"/></edge></net>",
    );
    write(d, "file-not-dir", "x");

    let cases = vec![
        // Plugin files and names.
        case(&["run", "--plugin", "no-such-plugin", "--budget", "smoke", "--out", "o"], &["libno_such_plugin.so"]),
        case(&["run", "--plugin", "/no/such/libx.so", "--out", "o"], &["/no/such/libx.so", "not found"]),
        case(&["eval", "--plugin", "./folder.so", "--budget", "smoke", "--out", "o"], &["folder.so", "is a folder"]),
        case(&["eval", "--plugin", "", "--budget", "smoke", "--out", "o"], &["plugin name is empty"]),
        case(&["plugins", "./truncated.so"], &["truncated.so", "truncated"]),
        case(&["run", "--plugin", "./truncated.so", "--budget", "smoke", "--out", "o"], &["truncated"]),
        case(&["plugins", "./foreign.so"], &["foreign.so", "this host runs on"]),
        case(&["plugins", "./text.so"], &["text.so", "not an ELF"]),
        case(&["plugins", "./header.so"], &["header.so", "truncated"]),
        case(&["plugins", "./folder.so"], &["folder.so"]),
        case(&["plugins", &sumo], &["not a drmarl plugin"]),
        case(&["run", "--plugin", "cnn", "--budget", "smoke", "--out", "o"], &["estimator backbone", "--estimator"]),
        case(&["train", "--plugin", "gcn", "--episodes", "1", "--out", "o"], &["estimator backbone"]),
        case(&["eval", "--plugin", "ppo", "--budget", "smoke", "--out", "o"], &["learning controller", "--checkpoint"]),
        case(&["train", "--plugin", "fixed-time", "--episodes", "1", "--out", "o"], &["does not learn"]),
        // Plugin configs.
        case(&["run", "--plugin", "fixed-time@absent.toml", "--out", "o"], &["reading config", "absent.toml"]),
        case(
            &["run", "--plugin", "fixed-time@ft-unknown.toml", "--budget", "smoke", "--out", "o"],
            &["fixed-time", "green_seconds"],
        ),
        case(
            &["run", "--plugin", "fixed-time@ft-syntax.toml", "--budget", "smoke", "--out", "o"],
            &["fixed-time", "config line 1"],
        ),
        case(
            &["train", "--plugin", "ppo@ppo-lstm.toml", "--episodes", "1", "--out", "o"],
            &["lstm = 100000000", "4096"],
        ),
        case(&["train", "--plugin", "ppo@ppo-nan.toml", "--episodes", "1", "--out", "o"], &["lr = NaN"]),
        case(&["train", "--plugin", "ppo@ppo-gamma.toml", "--episodes", "1", "--out", "o"], &["gamma"]),
        case(&["train", "--plugin", "ppo@ppo-epochs.toml", "--episodes", "1", "--out", "o"], &["epochs = 0"]),
        case(&["train", "--plugin", "ppo@ppo-threads.toml", "--episodes", "1", "--out", "o"], &["threads = 100000"]),
        case(&["train", "--plugin", "ppo@ppo-entropy.toml", "--episodes", "1", "--out", "o"], &["entropy_coef"]),
        case(
            &["train", "--plugin", "iql-lr@iql-buffer.toml", "--episodes", "1", "--out", "o"],
            &["buffer_size = 100000000"],
        ),
        case(&["train", "--plugin", "iql-lr@iql-eps.toml", "--episodes", "1", "--out", "o"], &["epsilon"]),
        case(
            &["run", "--plugin", "ppo", "--estimator", "gcn@gcn-pool.toml", "--budget", "smoke", "--out", "o"],
            &["gcn", "pooling"],
        ),
        case(
            &["run", "--plugin", "ppo", "--estimator", "cnn@cnn-big.toml", "--budget", "smoke", "--out", "o"],
            &["conv1 = 1000000"],
        ),
        case(
            &["run", "--plugin", "ppo", "--estimator", "fixed-time", "--budget", "smoke", "--out", "o"],
            &["not an estimator backbone"],
        ),
        // Environment configs.
        case(
            &["run", "--plugin", "fixed-time", "--env-config", "env-inf.toml", "--out", "o"],
            &["env-inf.toml", "wait_coef = inf"],
        ),
        case(
            &["run", "--plugin", "fixed-time", "--env-config", "env-neg.toml", "--out", "o"],
            &["env-neg.toml", "positive"],
        ),
        case(
            &["run", "--plugin", "fixed-time", "--env-config", "env-nan.toml", "--out", "o"],
            &["env-nan.toml", "positive"],
        ),
        case(&["run", "--plugin", "fixed-time", "--env-config", "env-field.toml", "--out", "o"], &["wait_coefficient"]),
        case(
            &["run", "--plugin", "fixed-time", "--env-config", "env-import.toml", "--out", "o"],
            &["[import] applies"],
        ),
        case(&["run", "--plugin", "fixed-time", "--env-config", "env-syntax.toml", "--out", "o"], &["env-syntax.toml"]),
        case(&["run", "--plugin", "fixed-time", "--env-config", "absent-env.toml", "--out", "o"], &["absent-env.toml"]),
        case(
            &["train", "--plugin", "ppo", "--env-config", "env-inf.toml", "--episodes", "1", "--out", "o"],
            &["wait_coef = inf"],
        ),
        // Estimator configs.
        case(&["run", "--plugin", "ppo", "--estimator-config", "est-batch.toml", "--out", "o"], &["batch_size"]),
        case(&["run", "--plugin", "ppo", "--estimator-config", "est-buffer.toml", "--out", "o"], &["buffer_capacity"]),
        case(&["run", "--plugin", "ppo", "--estimator-config", "est-inf.toml", "--out", "o"], &["init_log_std = inf"]),
        case(&["run", "--plugin", "ppo", "--estimator-config", "est-field.toml", "--out", "o"], &["temperature"]),
        case(&["run", "--plugin", "ppo", "--estimator-config", "est-order.toml", "--out", "o"], &["min_log_std"]),
        case(&["run", "--plugin", "ppo", "--estimator-config", "absent-est.toml", "--out", "o"], &["absent-est.toml"]),
        // Demand CSVs.
        case(&["eval", "--plugin", "fixed-time", "--demand-dir", "dd-text", "--out", "o"], &["Uniform.csv", "line 2"]),
        case(
            &["eval", "--plugin", "fixed-time", "--demand-dir", "dd-negative", "--out", "o"],
            &["Uniform.csv", "non-negative"],
        ),
        case(
            &["eval", "--plugin", "fixed-time", "--demand-dir", "dd-huge", "--out", "o"],
            &["Uniform.csv", "above the limit"],
        ),
        case(
            &["eval", "--plugin", "fixed-time", "--demand-dir", "dd-dup", "--out", "o"],
            &["Uniform.csv", "line 3", "already on line 2"],
        ),
        case(
            &["eval", "--plugin", "fixed-time", "--demand-dir", "dd-edge", "--out", "o"],
            &["nt5_np66", "edges the network does not have"],
        ),
        case(
            &["eval", "--plugin", "fixed-time", "--demand-dir", "dd-empty-id", "--out", "o"],
            &["Uniform.csv", "empty edge id"],
        ),
        case(
            &["eval", "--plugin", "fixed-time", "--demand-dir", "dd-header", "--out", "o"],
            &["Uniform.csv", "header"],
        ),
        case(&["eval", "--plugin", "fixed-time", "--demand-dir", "dd-inf", "--out", "o"], &["Uniform.csv"]),
        case(
            &["eval", "--plugin", "fixed-time", "--demand-dir", "dd-total", "--out", "o"],
            &["Uniform.csv", "add up past"],
        ),
        case(&["eval", "--plugin", "fixed-time", "--demand-dir", "dd-missing", "--out", "o"], &["missing Uniform.csv"]),
        case(&["eval", "--plugin", "fixed-time", "--demand-dir", "no-such-dir", "--out", "o"], &["no-such-dir"]),
        // Networks.
        case(
            &["run", "--plugin", "fixed-time", "--network", "atlantis", "--out", "o"],
            &["unknown network \"atlantis\""],
        ),
        case(
            &["run", "--plugin", "fixed-time", "--network", "missing.net.xml", "--out", "o"],
            &["missing.net.xml", "does not exist"],
        ),
        case(&["run", "--plugin", "fixed-time", "--network", "garbage.net.xml", "--out", "o"], &["garbage.net.xml"]),
        case(&["run", "--plugin", "fixed-time", "--network", "empty.net.xml", "--out", "o"], &["empty.net.xml"]),
        case(&["networks", "plain.net.xml"], &["plain.net.xml", "no traffic lights"]),
        // Numbers and names on the command line.
        case(&["run", "--plugin", "fixed-time", "--budget", "huge", "--out", "o"], &["unknown budget \"huge\""]),
        case(&["run", "--plugin", "fixed-time", "--horizon", "700", "--out", "o"], &["multiple of the 600 s"]),
        case(&["run", "--plugin", "fixed-time", "--horizon", "0", "--out", "o"], &["--horizon 0"]),
        case(&["run", "--plugin", "fixed-time", "--rollouts", "0", "--out", "o"], &["--rollouts"]),
        case(&["run", "--plugin", "fixed-time", "--rollouts", "100000", "--out", "o"], &["--rollouts 100000"]),
        case(
            &["run", "--plugin", "fixed-time", "--horizon", "3600000", "--out", "o"],
            &["--horizon 3600000", "a week"],
        ),
        usage(&["run", "--plugin", "fixed-time", "--seed", "-1"], &["-1"]),
        usage(&["run", "--plugin", "fixed-time", "--seed", "forty-two"], &["--seed"]),
        usage(&["run", "--plugin", "fixed-time", "--rollouts", "1e3"], &["--rollouts"]),
        usage(&["run"], &["--plugin"]),
        usage(&["fly"], &["fly"]),
        case(&["train", "--plugin", "ppo", "--episodes", "0", "--out", "o"], &["--episodes"]),
        case(&["train", "--plugin", "ppo", "--steps", "0", "--out", "o"], &["--steps"]),
        case(
            &["train", "--plugin", "ppo", "--episodes", "1", "--checkpoint-every", "0", "--out", "o"],
            &["--checkpoint-every"],
        ),
        case(&["train", "--plugin", "ppo", "--episodes", "1", "--envs", "0", "--out", "o"], &["--envs 0"]),
        case(&["train", "--plugin", "ppo", "--episodes", "1", "--envs", "1000", "--out", "o"], &["--envs 1000"]),
        case(
            &["train", "--plugin", "ppo", "--episodes", "1", "--step-timeout", "0", "--out", "o"],
            &["--step-timeout"],
        ),
        case(&["eval", "--plugin", "fixed-time", "--workers", "0", "--out", "o"], &["--workers"]),
        case(&["eval", "--plugin", "fixed-time", "--worker-timeout", "0", "--out", "o"], &["--worker-timeout"]),
        // A learning run checks them before its phases, not at its evaluation hours later.
        case(&["run", "--plugin", "ppo", "--workers", "0", "--out", "o"], &["--workers"]),
        case(&["run", "--plugin", "ppo", "--worker-timeout", "0", "--out", "o"], &["--worker-timeout"]),
        case(&["train", "--plugin", "ppo", "--windows", "13", "--episodes", "1", "--out", "o"], &["group 13"]),
        case(&["train", "--plugin", "ppo", "--windows", "0", "--episodes", "1", "--out", "o"], &["group 0"]),
        case(&["train", "--plugin", "ppo", "--phase", "adversarial", "--out", "o"], &["unknown --phase"]),
        case(&["run", "--plugin", "ppo", "--ablation", "no-estimator", "--out", "o"], &["unknown --ablation"]),
        case(&["run", "--plugin", "fixed-time", "--ablation", "random-mixture", "--out", "o"], &["--ablation"]),
        case(&["run", "--plugin", "fixed-time", "--envs", "2", "--out", "o"], &["--envs"]),
        // Output folders and checkpoints.
        case(&["run", "--plugin", "fixed-time", "--budget", "smoke", "--out", "file-not-dir"], &["file-not-dir"]),
        case(
            &["eval", "--plugin", "ppo", "--checkpoint", "no-such-run", "--out", "o"],
            &["no-such-run", "neither a checkpoint"],
        ),
        case(&["train", "--resume", "no-such-run"], &["--resume", "no-such-run"]),
        case(
            &["train", "--phase", "robust", "--controller-from", "no-such-run", "--out", "o"],
            &["Phase I checkpoint"],
        ),
    ];
    assert!(cases.len() >= 60, "{} cases", cases.len());
    let failures = check(d, &cases);
    assert!(
        failures.is_empty(),
        "{} of {} cases misbehaved:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n---\n")
    );
}

/// Damaged checkpoints and resume folders, from one real run.
#[test]
fn damaged_checkpoints_and_resume_folders_are_refused() {
    let work = tempfile::tempdir().unwrap();
    let d = work.path();
    let train = |args: &[&str]| {
        let out = std::process::Command::new(host_bin()).args(args).current_dir(d).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    train(&[
        "train",
        "--plugin",
        "ppo",
        "--windows",
        "1",
        "--episodes",
        "2",
        "--checkpoint-every",
        "1",
        "--out",
        "run",
    ]);
    let copy = |name: &str| {
        let dst = d.join(name);
        std::process::Command::new("cp").arg("-r").arg(d.join("run")).arg(&dst).status().unwrap();
        dst
    };
    let flipped = copy("flipped");
    let bin = flipped.join("checkpoints/ep000002/controller.bin");
    let mut b = std::fs::read(&bin).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0xff;
    std::fs::write(&bin, b).unwrap();
    std::fs::write(copy("empty-latest").join("checkpoints/latest"), "").unwrap();
    std::fs::write(copy("dangling").join("checkpoints/latest"), "ep000009").unwrap();
    std::fs::write(copy("outside").join("checkpoints/latest"), "../../run/checkpoints/ep000002").unwrap();
    std::fs::remove_file(copy("no-latest").join("checkpoints/latest")).unwrap();
    std::fs::remove_file(copy("no-controller").join("checkpoints/ep000002/controller.bin")).unwrap();
    std::fs::remove_dir_all(copy("no-checkpoints").join("checkpoints")).unwrap();
    std::fs::remove_file(copy("no-spec").join("phase.json")).unwrap();
    let cases = vec![
        case(
            &["eval", "--plugin", "ppo", "--checkpoint", "flipped", "--budget", "smoke", "--out", "o"],
            &["controller.bin is damaged", "SHA-256"],
        ),
        case(&["train", "--resume", "flipped", "--episodes", "3"], &["damaged"]),
        case(
            &["train", "--resume", "empty-latest", "--episodes", "3"],
            &["cannot resume", "not a complete checkpoint"],
        ),
        case(&["train", "--resume", "dangling", "--episodes", "3"], &["cannot resume", "ep000009"]),
        case(&["train", "--resume", "outside", "--episodes", "3"], &["cannot resume", "not a complete checkpoint"]),
        case(&["train", "--resume", "no-latest", "--episodes", "3"], &["cannot resume", "should exist"]),
        case(&["train", "--resume", "no-controller", "--episodes", "3"], &["controller.bin"]),
        case(&["train", "--resume", "no-checkpoints", "--episodes", "3"], &["cannot resume", "should exist"]),
        case(&["train", "--resume", "no-spec", "--episodes", "3"], &["no run there"]),
        case(&["train", "--resume", "run", "--seed", "9", "--episodes", "3"], &["cannot resume", "--seed 42"]),
        case(&["train", "--resume", "run", "--windows", "2", "--episodes", "3"], &["cannot resume", "windows"]),
        case(&["train", "--resume", "run", "--envs", "2", "--episodes", "3"], &["cannot resume", "--envs"]),
        case(
            &["train", "--plugin", "ppo", "--windows", "1", "--episodes", "2", "--out", "run"],
            &["already holds", "--resume"],
        ),
        case(
            &["eval", "--plugin", "ia2c", "--checkpoint", "run", "--budget", "smoke", "--out", "o"],
            &["of plugin `ppo`, not `ia2c`"],
        ),
        case(
            &["eval", "--plugin", "ppo", "--checkpoint", "empty-latest", "--budget", "smoke", "--out", "o"],
            &["empty-latest", "not a checkpoint"],
        ),
    ];
    let failures = check(d, &cases);
    assert!(
        failures.is_empty(),
        "{} of {} cases misbehaved:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n---\n")
    );
    // The run folder itself is untouched by all of it and still resumes.
    train(&["train", "--resume", "run", "--episodes", "3"]);
}
