//! The networks traffic-RL papers train on, as sumo-rl ships them: the RESCO benchmark's Cologne
//! and Ingolstadt scenarios, grid4x4 and arterial4x4, and sumo-rl's own small grids and single
//! intersections. `scripts/sumo-rl-nets.sh` fetches them into the cache (scripts/test.sh runs
//! it); without them these tests are compiled as ignored, except under CI, where they fail.
use integration_tests::{host_bin, run_host};
use quick_xml::events::Event;
use std::path::{Path, PathBuf};

/// The folder of sumo-rl's networks (`DRMARL_SUMO_RL_NETS`, set by scripts/sumo-rl-nets.sh).
fn nets() -> PathBuf {
    let dir = std::env::var_os("DRMARL_SUMO_RL_NETS").map(PathBuf::from);
    match dir {
        Some(d) if d.join(".ok").exists() => d,
        _ => panic!("DRMARL_SUMO_RL_NETS names no fetched folder: run `eval \"$(scripts/sumo-rl-nets.sh)\"`"),
    }
}

/// RESCO's scenarios and their signals (Ault & Sharon 2021, Table 1).
const RESCO: [(&str, usize); 8] = [
    ("cologne1", 1),
    ("cologne3", 3),
    ("cologne8", 8),
    ("ingolstadt1", 1),
    ("ingolstadt7", 7),
    ("ingolstadt21", 21),
    ("grid4x4", 16),
    ("arterial4x4", 16),
];

fn resco_cfg(name: &str) -> PathBuf {
    nets().join("RESCO").join(name).join(format!("{name}.sumocfg"))
}

/// Element `tag`'s attributes, in document order, for every such element of an XML file.
fn elements(path: &Path, tag: &[u8]) -> Vec<Vec<(String, String)>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = quick_xml::Reader::from_str(&text);
    let mut out = Vec::new();
    loop {
        match reader.read_event().unwrap() {
            Event::Start(e) | Event::Empty(e) if e.name().as_ref() == tag => out.push(
                e.attributes()
                    .flatten()
                    .map(|a| {
                        let v = a.unescape_value().unwrap().into_owned();
                        (String::from_utf8_lossy(a.key.as_ref()).into_owned(), v)
                    })
                    .collect(),
            ),
            Event::Eof => return out,
            _ => {}
        }
    }
}

fn value<'a>(attrs: &'a [(String, String)], key: &str) -> Option<&'a str> {
    attrs.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
}

/// A configuration's route files, begin and end, read here on their own.
fn config(cfg: &Path) -> (Vec<PathBuf>, f64, f64) {
    let dir = cfg.parent().unwrap();
    let option = |tag: &[u8]| elements(cfg, tag).first().and_then(|a| value(a, "value").map(str::to_string));
    let routes = option(b"route-files").expect("route files");
    let files = routes.split(',').map(|f| dir.join(f.trim())).collect();
    let begin = option(b"begin").map_or(0.0, |v| v.parse().unwrap());
    let end = option(b"end").map_or(f64::INFINITY, |v| v.parse().unwrap());
    (files, begin, end)
}

/// The departure times of a configuration's vehicles and trips (these files have no flows).
fn departures(cfg: &Path) -> Vec<f64> {
    let (files, _, _) = config(cfg);
    let mut out = Vec::new();
    for f in &files {
        assert!(elements(f, b"flow").is_empty(), "{}: the counts below assume no flows", f.display());
        for tag in [&b"vehicle"[..], b"trip"] {
            out.extend(elements(f, tag).iter().map(|a| value(a, "depart").unwrap().parse::<f64>().unwrap()));
        }
    }
    out
}

#[test]
#[cfg_attr(not(sumo_rl_nets), ignore = "needs sumo-rl's networks (scripts/sumo-rl-nets.sh)")]
fn resco_scenarios_import_their_signals_and_the_demand_sumo_inserts() {
    for (name, signals) in RESCO {
        let cfg = resco_cfg(name);
        let (code, stdout, stderr) = run_host(&["networks", &cfg.display().to_string()]);
        assert_eq!(code, 0, "{name}: {stderr}");
        // Every signal is an agent.
        let agents = stdout.lines().find_map(|l| l.split_once(" agents,").map(|(n, _)| n));
        assert_eq!(agents.and_then(|a| a.parse::<usize>().ok()), Some(signals), "{name}: {stdout}");
        // Its own demand, the unseen group: the vehicles that depart within the configuration's
        // begin..end, as SUMO inserts them, an hour in each of these (veh/h = vehicles).
        let (_, begin, end) = config(&cfg);
        assert_eq!(end - begin, 3600.0, "{name}");
        let inside = departures(&cfg).iter().filter(|&&t| t >= begin && t < end).count() as f64;
        let line = stdout
            .lines()
            .find(|l| l.split_whitespace().nth(1) == Some(name) && l.ends_with("(unseen)"))
            .unwrap_or_else(|| panic!("{name}: no line for its own group in\n{stdout}"));
        let veh_h: f64 = line.split_whitespace().nth(3).unwrap().parse().unwrap();
        assert!((veh_h - inside).abs() < 0.5, "{name}: {veh_h} veh/h, {inside} vehicles depart within its hour");
    }
    // cologne3's three signals are four edges apart along the corridor (side streets between):
    // none is a neighbour at the default, and the note names the setting that links them.
    let cfg = resco_cfg("cologne3").display().to_string();
    let (_, stdout, stderr) = run_host(&["networks", &cfg]);
    assert!(stdout.contains(" 0 neighbour pairs"), "{stdout}");
    assert!(stderr.contains("3 of 3 agents have no neighbour within neighbour_hops = 3 road edges"), "{stderr}");
    assert!(stderr.contains("`[import] neighbour_hops = 4` in --env-config gives 3 of them one"), "{stderr}");
    let dir = tempfile::tempdir().unwrap();
    let env = dir.path().join("hops.toml");
    std::fs::write(&env, "[import]\nneighbour_hops = 4\n").unwrap();
    let (code, stdout, stderr) = run_host(&["networks", &cfg, "--env-config", &env.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains(" 2 neighbour pairs") && !stderr.contains("no neighbour"), "{stdout}{stderr}");
}

#[test]
#[cfg_attr(not(sumo_rl_nets), ignore = "needs sumo-rl's networks (scripts/sumo-rl-nets.sh)")]
fn every_sumo_rl_configuration_imports_or_says_why() {
    // Every configuration sumo-rl ships imports, or is refused naming why: a network without
    // traffic lights (nothing to control), a route file the configuration names and the package
    // lacks (which SUMO refuses too).
    let mut configs = Vec::new();
    let mut dirs = vec![nets()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "sumocfg") {
                configs.push(p);
            }
        }
    }
    configs.sort();
    assert!(configs.len() >= 15, "{configs:?}");
    let mut imported = 0;
    for cfg in &configs {
        let (code, stdout, stderr) = run_host(&["networks", &cfg.display().to_string()]);
        let net = elements(cfg, b"net-file")[0].clone();
        let net = cfg.parent().unwrap().join(value(&net, "value").unwrap());
        let lights = elements(&net, b"tlLogic").len();
        let missing = config(cfg).0.into_iter().find(|f| !f.exists());
        match (lights, missing) {
            (0, _) => assert!(stderr.contains("has no traffic lights"), "{}: {stderr}", cfg.display()),
            (_, Some(f)) => {
                let f = f.display().to_string();
                assert!(code != 0 && stderr.contains(&f) && stderr.contains("No such file"), "{f}: {stderr}");
            }
            _ => {
                assert_eq!(code, 0, "{}: {stderr}", cfg.display());
                assert!(stdout.contains("(unseen)"), "{}: its own demand is a group\n{stdout}", cfg.display());
                imported += 1;
            }
        }
        assert!(code == 0 || stderr.starts_with("error: "), "{}: {stderr}", cfg.display());
    }
    assert!(imported >= 12, "{imported} of {} imported", configs.len());
}

#[test]
#[cfg_attr(not(sumo_rl_nets), ignore = "needs sumo-rl's networks (scripts/sumo-rl-nets.sh)")]
fn resco_scenarios_run_their_own_first_ten_minutes() {
    // An evaluation episode of 600 s on each scenario's own demand: the vehicles due (inserted or
    // waiting to enter) are those the file departs in its first 600 s, within Poisson noise
    // (drmarl samples each window's vehicles from its rates: 4 standard deviations over the
    // rollouts' mean), and most of them arrive.
    let out = tempfile::tempdir().unwrap();
    let rollouts = 2.0;
    for (name, _) in RESCO {
        let cfg = resco_cfg(name);
        let folder = out.path().join(name);
        let args = ["eval", "--plugin", "max-pressure", "--network", &cfg.display().to_string()];
        let more = ["--budget", "smoke", "--rollouts", "2", "--out", &folder.display().to_string()];
        let status = std::process::Command::new(host_bin()).args(args).args(more).output().unwrap();
        assert!(status.status.success(), "{name}: {}", String::from_utf8_lossy(&status.stderr));
        let (_, begin, _) = config(&cfg);
        let first = departures(&cfg).iter().filter(|&&t| t >= begin && t < begin + 600.0).count() as f64;
        let rows = integration_tests::csv_without(&folder.join("groups.csv"), &[]);
        let header = &rows[0];
        let text = |row: &[String], c: &str| -> String {
            row[header.iter().position(|h| h == c).unwrap_or_else(|| panic!("no column {c}"))].clone()
        };
        let col = |row: &[String], c: &str| -> f64 { text(row, c).parse().unwrap() };
        let own = rows.iter().find(|r| r.iter().any(|c| c == name)).unwrap_or_else(|| panic!("{name}: {rows:?}"));
        assert_eq!(text(own, "unseen"), "true", "{name}: its own demand is the unseen group");
        let due = col(own, "vehicle_hours") * 3600.0 / col(own, "time_in_system_s");
        let bound = 4.0 * (first / rollouts).sqrt();
        assert!((due - first).abs() <= bound, "{name}: {due:.1} vehicles due, the file departs {first} (± {bound:.0})");
        let arrived = col(own, "arrived");
        assert!(arrived > 0.5 * first, "{name}: {arrived} of {first} arrived within 600 s");
    }
}

#[test]
#[cfg_attr(not(sumo_rl_nets), ignore = "needs sumo-rl's networks (scripts/sumo-rl-nets.sh)")]
fn the_pipeline_runs_on_a_resco_scenario_and_says_each_note_once() {
    // cologne3 at the smoke budget: a learner through the three phases and the evaluation, with
    // the scenario's own demand as group 12. Its notes (where its demand starts, how many cars
    // depart before its begin, its agents without neighbours) were printed at every load, once
    // per phase and evaluation; each is said once.
    let out = tempfile::tempdir().unwrap();
    let folder = out.path().join("run");
    let cfg = resco_cfg("cologne3").display().to_string();
    let args =
        ["run", "--plugin", "ppo", "--budget", "smoke", "--network", &cfg, "--out", &folder.display().to_string()];
    let (code, stdout, stderr) = run_host(&args);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("cologne3*"), "its own demand is evaluated as the unseen group\n{stdout}");
    for note in ["its demand starts at 07:00:00", "1638 vehicles that depart before", "have no neighbour within"] {
        assert_eq!(stderr.matches(note).count(), 1, "{note:?} once in\n{stderr}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(folder.join("report.json")).unwrap()).unwrap();
    let labels: Vec<&str> =
        report["controllers"].as_array().unwrap().iter().map(|c| c["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["ppo (Phase I)", "ppo (DR)"]);
}
