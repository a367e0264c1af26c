//! `host attack` on real SUMO: a fixed controller and a trained checkpoint, and the settings
//! it refuses before any episode.
use integration_tests::{host_bin, random_signalised_net, run_host};
use std::path::Path;

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// A smoke attack on fixed-time into `out`, with `args` added.
fn fixed_time_smoke(out: &Path, args: &[&str]) -> (i32, String, String) {
    let mut all = vec!["attack", "--plugin", "fixed-time", "--budget", "smoke", "--out", out.to_str().unwrap()];
    all.extend_from_slice(args);
    run_host(&all)
}

/// `host attack` with `base` and `args` ends in a usage or input error naming `want`, before
/// it writes anything.
fn refused(dir: &Path, base: &[&str], args: &[&str], want: &str) {
    let bad = dir.join("bad");
    let mut all = vec!["attack", "--budget", "smoke", "--out", bad.to_str().unwrap()];
    all.extend_from_slice(base);
    all.extend_from_slice(args);
    let (code, _, err) = run_host(&all);
    assert!(code == 1 || code == 2, "{args:?}: {code} {err}");
    assert!(err.contains(want), "{args:?}: {err}");
    assert!(!bad.exists(), "{args:?}: wrote {}", bad.display());
}

#[test]
fn an_attack_finds_worst_mixtures_and_sets_them_beside_every_group() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("a");
    let (code, stdout, err) =
        run_host(&["attack", "--plugin", "fixed-time", "--budget", "smoke", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("## Worst cases"), "{stdout}");
    let r = json(&out.join("attack.json"));
    assert_eq!(r["schema"], "drmarl.attack.v1");
    assert_eq!(r["objective"], "queue");
    let trials = r["controllers"][0]["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 8, "smoke: 2 generations x 4 candidates");
    let k = r["groups"].as_array().unwrap().len();
    assert_eq!(k, 11);
    for t in trials {
        let w = t["mixture"][0].as_array().unwrap();
        assert_eq!(w.len(), k);
        let sum: f64 = w.iter().map(|x| x.as_f64().unwrap()).sum();
        assert!((sum - 1.0).abs() < 1e-9, "{t}");
    }
    // Finalists (3 at most), the uniform mixture and the 12 groups.
    let rows = r["final_rows"].as_array().unwrap();
    let groups: Vec<&serde_json::Value> = rows.iter().filter(|x| x["kind"] == "group").collect();
    assert_eq!(groups.len(), 12);
    assert_eq!(rows.iter().filter(|x| x["kind"] == "uniform").count(), 1);
    let found = r["controllers"][0]["worst_found"].as_u64().unwrap() as usize;
    assert_eq!(rows[found]["kind"], "found");
    // The worst group is the one with the longest final queue.
    let worst_group = r["controllers"][0]["worst_group"].as_u64().unwrap() as usize;
    let q = |x: &serde_json::Value| x["cost"][0]["queue"].as_f64().unwrap();
    let longest = groups.iter().map(|g| q(g)).fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(q(&rows[worst_group]), longest);
    // Held-out seeds, not those of `eval`, but the same demand: every group row measured.
    assert!(groups.iter().all(|g| q(g).is_finite() && q(g) > 0.0));
    // The final stage says how far it is, up to its last episode.
    let n = rows.len() * r["budget"]["final_rollouts"].as_u64().unwrap() as usize;
    assert!(err.contains(&format!("attack: final stage of `fixed-time` (1 of 1): {n}/{n} episodes, ")), "{err}");
    for f in ["search.csv", "final.csv", "attack.md", "plots/attack_worst_mixture.png", "plots/attack_search.svg"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // Same seed, same bytes.
    let again = dir.path().join("b");
    let (code, _, err) =
        run_host(&["attack", "--plugin", "fixed-time", "--budget", "smoke", "--out", again.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(std::fs::read(out.join("attack.json")).unwrap(), std::fs::read(again.join("attack.json")).unwrap());
    // Killed after its first generation, the attack resumes from what it kept and writes the
    // report an uninterrupted attack writes.
    let third = dir.path().join("c");
    let mut child = std::process::Command::new(host_bin())
        .args(["attack", "--plugin", "fixed-time", "--budget", "smoke", "--out", third.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while !third.join("progress.json").is_file() {
        assert!(started.elapsed().as_secs() < 300, "no progress.json after 5 minutes");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!third.join("attack.json").exists(), "killed too late to test a resume");
    let kept = json(&third.join("progress.json"));
    assert_eq!(kept["generations"][0].as_array().unwrap().len(), 1, "{kept}");
    let (code, _, err) =
        run_host(&["attack", "--plugin", "fixed-time", "--budget", "smoke", "--out", third.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("attack: resuming from") && err.contains("`fixed-time` 1/2 generations"), "{err}");
    assert_eq!(std::fs::read(out.join("attack.json")).unwrap(), std::fs::read(third.join("attack.json")).unwrap());
    // Another seed does not reuse what was measured under seed 1.
    let (code, _, err) = run_host(&[
        "attack",
        "--plugin",
        "fixed-time",
        "--budget",
        "smoke",
        "--seed",
        "2",
        "--out",
        third.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("measured under other settings (seed); this attack starts over"), "{err}");
}

#[test]
fn a_trained_checkpoint_is_attacked_and_bad_settings_are_refused_first() {
    let dir = tempfile::tempdir().unwrap();
    let p1 = dir.path().join("p1");
    // One 600 s Phase I episode of IA2C: a checkpoint to attack.
    let (code, _, err) =
        run_host(&["train", "--plugin", "ia2c", "--episodes", "1", "--windows", "3", "--out", p1.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    // A Phase II against it, whose CB-WCE's mixtures the final stage measures too.
    let p2 = dir.path().join("p2");
    let (code, _, err) = run_host(&[
        "train",
        "--phase",
        "estimator",
        "--controller-from",
        p1.to_str().unwrap(),
        "--episodes",
        "2",
        "--out",
        p2.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let out = dir.path().join("att");
    let (code, _, err) = run_host(&[
        "attack",
        "--plugin",
        "ia2c",
        "--checkpoint",
        p1.to_str().unwrap(),
        "--estimator-from",
        p2.to_str().unwrap(),
        "--budget",
        "smoke",
        "--population",
        "2",
        "--generations",
        "1",
        "--optimiser",
        "random",
        "--objective",
        "waiting",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let r = json(&out.join("attack.json"));
    assert_eq!(r["optimiser"], "random");
    assert_eq!(r["objective"], "waiting");
    assert_eq!(r["controllers"][0]["trials"].as_array().unwrap().len(), 2);
    // Ranked by the estimator's reward: the worst group and the worst found are those of the
    // most waiting, whatever their queues.
    let rows = r["final_rows"].as_array().unwrap();
    let wait = |i: usize| rows[i]["cost"][0]["waiting_vh"].as_f64().unwrap();
    let most =
        |kind: &str| (0..rows.len()).filter(|&i| rows[i]["kind"] == kind).map(wait).fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(wait(r["controllers"][0]["worst_group"].as_u64().unwrap() as usize), most("group"));
    assert_eq!(wait(r["controllers"][0]["worst_found"].as_u64().unwrap() as usize), most("found"));
    // The CB-WCE's rows: its mean mixture, and its costliest episode's by the attack's objective
    // (one environment: a round is an episode), the mean of that episode's mean weights.
    let estimator: Vec<&serde_json::Value> = rows.iter().filter(|r| r["kind"] == "estimator").collect();
    assert_eq!(estimator.len(), 2, "{rows:?}");
    // Its episodes ran 11 windows, this attack's one: its costliest episodes cannot be replayed.
    assert!(err.contains("ran 11 windows, this attack's episodes have 1") && err.contains("left out"), "{err}");
    assert!(estimator[0]["name"].as_str().unwrap().starts_with("CB-WCE mean mixture"));
    let windows_csv = p2.join("windows.csv");
    let episode = integration_tests::csv_column(&windows_csv, "episode");
    let waiting = integration_tests::csv_column(&windows_csv, "waiting_vehicle_s");
    let means = integration_tests::csv_prefixed(&windows_csv, "mean_w_");
    let waited = |e: f64| episode.iter().zip(&waiting).filter(|(x, _)| **x == e).map(|(_, w)| w).sum::<f64>();
    let costliest = if waited(2.0) > waited(1.0) { 2.0 } else { 1.0 };
    let name = estimator[1]["name"].as_str().unwrap();
    assert!(name.starts_with(&format!("CB-WCE costliest round, episodes {costliest}..{costliest} (")), "{name}");
    let mixture = estimator[1]["mixture"][0].as_array().unwrap();
    assert_eq!(mixture.len(), means[0].len());
    let windows: Vec<&Vec<f64>> =
        episode.iter().zip(&means).filter(|(x, _)| **x == costliest).map(|(_, m)| m).collect();
    for (j, got) in mixture.iter().enumerate() {
        let want = windows.iter().map(|m| m[j]).sum::<f64>() / windows.len() as f64;
        assert!((got.as_f64().unwrap() - want).abs() < 1e-9, "group {j}: {got} vs {want}");
    }
    let refused = |args: &[&str], want: &str| refused(dir.path(), &[], args, want);
    refused(&["--plugin", "fixed-time", "--generations", "0"], "--generations 0 must be in 1..=");
    refused(&["--plugin", "fixed-time", "--population", "1"], "--population 1 must be in 2..=");
    refused(&["--plugin", "fixed-time", "--optimiser", "cma"], "invalid value 'cma'");
    refused(&["--plugin", "fixed-time", "--objective", "speed"], "invalid value 'speed'");
    refused(&["--plugin", "fixed-time", "--horizon", "900"], "multiple of the 600 s");
    refused(&["--plugin", "fixed-time", "--estimator-from", p1.to_str().unwrap()], "has no CB-WCE");
    let net = random_signalised_net(dir.path(), "r.net.xml");
    refused(
        &["--plugin", "ia2c", "--checkpoint", p1.to_str().unwrap(), "--network", net.to_str().unwrap()],
        "was trained on network grid5x5",
    );
}

#[test]
fn without_a_search_the_given_mixtures_and_an_earlier_attacks_worst_finds_are_measured_on_its_held_out_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first");
    let (code, _, err) = fixed_time_smoke(&first, &[]);
    assert_eq!(code, 0, "{err}");
    let a = json(&first.join("attack.json"));
    let found = &a["final_rows"][a["controllers"][0]["worst_found"].as_u64().unwrap() as usize];

    let again = dir.path().join("again");
    let from_first = ["--no-search", "--mixture-from", first.to_str().unwrap(), "--seed", "7"];
    let (code, stdout, err) = fixed_time_smoke(
        &again,
        &[&from_first[..], &["--mixture", "ew=E_to_W:1,W_to_E:3", "--final-seed", "42"]].concat(),
    );
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("No search (`--no-search`)") && stdout.contains("| fixed-time | no search |"), "{stdout}");
    assert!(stdout.contains("held-out seeds those of master seed 42"), "{stdout}");
    let b = json(&again.join("attack.json"));
    assert_eq!((b["seed"].as_u64(), b["final_seed"].as_u64()), (Some(7), Some(42)));
    assert_eq!(b["controllers"][0]["trials"].as_array().unwrap().len(), 0);
    assert!(b["controllers"][0]["worst_found"].is_null());
    let rows = b["final_rows"].as_array().unwrap();
    let given: Vec<&serde_json::Value> = rows.iter().filter(|r| r["kind"] == "given").collect();
    assert_eq!(given.len(), 2, "{rows:?}");
    // The --mixture rows first, then those of --mixture-from.
    assert_eq!(given[0]["name"], "ew");
    // The first attack's final seed (42, its master seed), horizon and rollouts: its held-out
    // seeds, so its worst find costs here what it cost there.
    assert_eq!(given[1]["name"], format!("worst found for fixed-time ({})", first.display()));
    assert_eq!(given[1]["mixture"], found["mixture"]);
    assert_eq!(given[1]["cost"], found["cost"]);
    // Weights by name, scaled to sum to 1, the others 0.
    let groups: Vec<&str> = b["groups"].as_array().unwrap().iter().map(|g| g.as_str().unwrap()).collect();
    let w: Vec<f64> = given[0]["mixture"][0].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    for (g, x) in groups.iter().zip(&w) {
        let want = match *g {
            "E_to_W" => 0.25,
            "W_to_E" => 0.75,
            _ => 0.0,
        };
        assert_eq!(*x, want, "{g}");
    }
    // The uniform and group rows are the first attack's too.
    for kind in ["uniform", "group"] {
        let costs = |r: &serde_json::Value| -> Vec<serde_json::Value> {
            r["final_rows"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|x| x["kind"] == kind)
                .map(|x| x["cost"].clone())
                .collect()
        };
        assert_eq!(costs(&a), costs(&b), "{kind}");
    }
    assert!(!again.join("plots").join("attack_search.svg").exists());
    // Without --final-seed, master seed 7's own held-out seeds: other episodes, other costs.
    let own = dir.path().join("own");
    let (code, _, err) = fixed_time_smoke(&own, &from_first);
    assert_eq!(code, 0, "{err}");
    let c = json(&own.join("attack.json"));
    assert!(c.get("final_seed").is_none());
    let uniform = |r: &serde_json::Value| {
        r["final_rows"].as_array().unwrap().iter().find(|x| x["kind"] == "uniform").unwrap()["cost"].clone()
    };
    assert_ne!(uniform(&c), uniform(&a));

    let refused = |args: &[&str], want: &str| refused(dir.path(), &["--plugin", "fixed-time"], args, want);
    refused(&["--no-search"], "add --mixture, --mixture-from or --estimator-from");
    refused(&["--mixture", "1,2"], "2 weights for 11 training groups");
    refused(&["--mixture", "N_to_Q:1"], "\"N_to_Q\" is not a training group of this network");
    refused(&["--mixture-from", dir.path().to_str().unwrap()], "attack.json");
    // The first attack's episodes are 600 s, one window: a mixture of two windows does not fit.
    refused(&["--mixture", &format!("{0}|{0}", ["1"; 11].join(","))], "2 windows of weights");
}

/// A hand-made Phase II folder of the grid (5 episodes of one window, one environment): the
/// attack replays its three costliest episodes by queue (the first of equals first), each with
/// the weights its window ran, and gives each controller the worst of them as the estimator's
/// worst find; episodes of another length are refused when asked for by number.
#[test]
fn an_attack_replays_the_estimators_costliest_episodes_and_reports_the_worst_of_them() {
    let dir = tempfile::tempdir().unwrap();
    // Episode e ran weight 0.5 on group e and 0.05 on each other group, in each of its windows.
    let weights = |e: usize| -> Vec<f64> { (0..11).map(|g| if g + 1 == e { 0.5 } else { 0.05 }).collect() };
    let phase_folder = |name: &str, windows: usize| {
        let p = dir.path().join(name);
        std::fs::create_dir(&p).unwrap();
        std::fs::write(
            p.join("phase.json"),
            r#"{"phase":"estimator","plugin":"ppo","plugin_version":"0","plugin_path":"","config":"",
                "network":"grid5x5","seed":1,"episodes":5,"envs":1}"#,
        )
        .unwrap();
        let mut curve = String::from("episode,steps,mean_queue\n");
        for (e, q) in [10.0, 40.0, 30.0, 40.0, 20.0].iter().enumerate() {
            curve.push_str(&format!("{},100,{q}\n", e + 1));
        }
        std::fs::write(p.join("curve.csv"), curve).unwrap();
        let groups = ["N_to_S", "S_to_N", "W_to_E", "E_to_W", "NW_to_SE", "SE_to_NW", "SW_to_NE", "NE_to_SW"]
            .iter()
            .chain(&["Periphery_to_Center", "Center_to_Periphery", "Uniform"])
            .map(|g| g.to_string())
            .collect::<Vec<_>>();
        let head: Vec<String> =
            groups.iter().map(|g| format!("w_{g}")).chain(groups.iter().map(|g| format!("mean_w_{g}"))).collect();
        let mut csv = format!("episode,window,reward,waiting_vehicle_s,{}\n", head.join(","));
        for e in 1..=5 {
            for w in 1..=windows {
                let text: Vec<String> = weights(e).iter().chain(&weights(e)).map(|x| x.to_string()).collect();
                csv.push_str(&format!("{e},{w},1,1,{}\n", text.join(",")));
            }
        }
        std::fs::write(p.join("windows.csv"), csv).unwrap();
        p
    };
    let p2 = phase_folder("p2", 1);
    let out = dir.path().join("att");
    let (code, stdout, err) = fixed_time_smoke(&out, &["--no-search", "--estimator-from", p2.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let r = json(&out.join("attack.json"));
    let rows = r["final_rows"].as_array().unwrap();
    let mine: Vec<usize> = (0..rows.len()).filter(|&i| rows[i]["finalist_of"] == p2.to_str().unwrap()).collect();
    // Queues 10, 40, 30, 40, 20: episodes 2 and 4 (equal, the first first), then 3.
    assert_eq!(mine.len(), 3, "{rows:?}");
    for (n, (&i, e)) in mine.iter().zip([2, 4, 3]).enumerate() {
        let name = rows[i]["name"].as_str().unwrap();
        assert!(name.starts_with(&format!("CB-WCE costliest episode #{}: episode {e} (", n + 1)), "{name}");
        assert_eq!(rows[i]["kind"], "estimator");
        let got: Vec<f64> = rows[i]["mixture"][0].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert_eq!(rows[i]["mixture"].as_array().unwrap().len(), 1, "one window");
        assert_eq!(got, weights(e), "episode {e}");
    }
    // The worst of the three on the held-out seeds, like a search's worst find.
    let queue = |i: usize| rows[i]["cost"][0]["queue"].as_f64().unwrap();
    let worst = r["controllers"][0]["estimator_worst"][0].clone();
    let row = worst["row"].as_u64().unwrap() as usize;
    assert_eq!((worst["of"].as_str(), worst["rows"].as_u64()), (p2.to_str(), Some(3)));
    assert_eq!(queue(row), mine.iter().map(|&i| queue(i)).fold(f64::NEG_INFINITY, f64::max));
    let pick = mine.iter().position(|&i| i == row).unwrap() + 1;
    assert_eq!(worst["pick"].as_u64(), Some(pick as u64));
    // The report's tables name the folder by its last component, the legend and attack.json
    // in full.
    assert!(stdout.contains("worst of CB-WCE's 3 costliest episodes (p2): queue |"), "{stdout}");
    assert!(stdout.contains("| CB-WCE mean mixture (p2): queue |"), "{stdout}");
    assert!(stdout.contains(&format!("`p2` is `{}`", p2.display())), "{stdout}");
    assert!(rows[mine[0]]["source"] == p2.to_str().unwrap());
    assert!(stdout.contains(&format!(" {:.2} (#{pick}) |", queue(row))), "{stdout}");

    let refused = |args: &[&str], want: &str| refused(dir.path(), &["--plugin", "fixed-time"], args, want);
    refused(&["--estimator-finalists", "2"], "--estimator-from");
    let long = phase_folder("p2-long", 2);
    refused(
        &["--estimator-from", long.to_str().unwrap(), "--estimator-finalists", "1"],
        "its episode 2 ran 2 windows, this attack's episodes have 1 (give --horizon 1200",
    );
}
