//! The Monaco network from ../shared/data/monaco (skipped, with a message, when absent): the 28
//! heterogeneous agents of controllers.csv, whole-lane observations, the capped queue reward, the
//! unroutable pair of group 12, and a smoke evaluation of two baselines over the 12 groups.
use host::demand::sample_window;
use host::env::{TrafficEnv, WINDOW_S};
use networks::monaco;
use plugin_api::features;
use std::collections::BTreeSet;

fn monaco_dir() -> std::path::PathBuf {
    integration_tests::shared_data("monaco")
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn agents_phases_lanes_and_neighbours_follow_controllers_csv() {
    let dir = monaco_dir();
    let controllers = monaco::read_controllers(&dir.join(monaco::CONTROLLERS)).unwrap();
    let env = TrafficEnv::new(monaco::build_from(&dir).unwrap()).unwrap();
    let spec = env.spec();
    assert_eq!(spec.agents.len(), 28);
    assert_eq!(controllers.len(), 28);
    let counts: BTreeSet<usize> = spec.agents.iter().map(|a| a.phases.len()).collect();
    assert_eq!(counts, BTreeSet::from([2, 3, 4, 5, 6]), "heterogeneous action spaces");
    for (a, c) in spec.agents.iter().zip(&controllers) {
        assert_eq!(a.id.as_str(), c.id);
        assert_eq!(a.phases.len(), c.phases.len(), "{}", c.id);
        // The environment reads lanes from SUMO in link order; Appendix A tabulates the same.
        let lanes: Vec<&str> = a.in_lanes.iter().map(|l| l.as_str()).collect();
        assert_eq!(lanes, c.incoming_lanes, "incoming lanes of {}", c.id);
        let names: Vec<&str> = a.neighbours.iter().map(|&n| spec.agents[n as usize].id.as_str()).collect();
        assert_eq!(names, c.neighbours, "neighbours of {} as given (asymmetric)", c.id);
    }
    assert_eq!(spec.agents.iter().map(|a| a.in_lanes.len()).sum::<usize>(), 116, "environment.md §0");
    assert!(spec.lane_features.iter().all(|f| f.as_str() != features::WAIT), "Monaco has no wait feature");
    assert_eq!(spec.n_groups, 11);
    let unroutable: Vec<_> = env.unroutable_pairs();
    assert_eq!(unroutable, [("-10051#2".to_string(), "10043".to_string())], "environment.md §3.4 pitfall");
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn whole_lane_wave_and_capped_queue_reward_match_raw_sumo_reads() {
    let dir = monaco_dir();
    let mut env = TrafficEnv::new(monaco::build_from(&dir).unwrap()).unwrap();
    env.reset(42).unwrap();
    // Group 9 (periphery to centre) at three times its rate, with every light stuck on phase 0,
    // so some lanes queue past the cap of 10.
    let rates: Vec<f64> = env.demand().rates[8].iter().map(|r| 3.0 * r).collect();
    env.insert(&sample_window(&rates, 0.0, WINDOW_S, 5)).unwrap();
    let spec = env.spec().clone();
    let (wave, queue) = (spec.feature(features::WAVE).unwrap(), spec.feature(features::QUEUE).unwrap());
    let mut capped = 0;
    for _ in 0..100 {
        let out = env.step(&[0; 28]).unwrap();
        let sim = env.simulation().unwrap();
        for a in 0..28 {
            let mut expected = 0.0;
            for (l, lane) in env.agent_lanes(a).iter().enumerate() {
                let n = sim.lane_vehicle_count(lane).unwrap();
                let h = sim.lane_halting_count(lane).unwrap();
                assert_eq!(out.observation.lane(a, l, wave), (n as f32 / 5.0).min(2.0), "wave on the whole of {lane}");
                assert_eq!(out.observation.lane(a, l, queue), h as f32);
                if h > 10 {
                    capped += 1;
                }
                expected -= f64::from(h.min(10));
            }
            assert_eq!(f64::from(out.rewards[a]), expected, "reward of {}", spec.agents[a].id);
        }
    }
    assert!(capped > 0, "the check must see a lane queue above the cap");
    env.finish().unwrap();
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn unroutable_vehicles_of_group_12_are_counted() {
    let dir = monaco_dir();
    let mut env = TrafficEnv::new(monaco::build_from(&dir).unwrap()).unwrap();
    let unseen = env.demand().group_names.iter().position(|n| n.contains("Real_Life")).unwrap();
    let bad = env.demand().pairs.iter().position(|p| p.0 == "-10051#2" && p.1 == "10043").unwrap();
    let vehicles = sample_window(&env.demand().rates[unseen], 0.0, WINDOW_S, 3);
    let expected = vehicles.iter().filter(|v| v.pair == bad).count() as u64;
    assert!(expected > 5, "108 veh/h give about 18 vehicles per window");
    env.reset(1).unwrap();
    env.insert(&vehicles).unwrap();
    let stats = env.finish().unwrap();
    assert_eq!(stats.unroutable_vehicles, expected);
    assert_eq!(stats.inserted, vehicles.len() as u64 - expected);
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn topology_neighbours_mostly_agree_with_the_authors_map() {
    let dir = monaco_dir();
    let imp = networks::import::import(&dir.join(monaco::NET_FILE), &Default::default()).unwrap();
    let controllers = monaco::read_controllers(&dir.join(monaco::CONTROLLERS)).unwrap();
    let ours: BTreeSet<(String, String)> =
        imp.signals.iter().flat_map(|s| s.neighbours.iter().map(move |n| (s.id.clone(), n.clone()))).collect();
    let theirs: BTreeSet<(String, String)> =
        controllers.iter().flat_map(|c| c.neighbours.iter().map(move |n| (c.id.clone(), n.clone()))).collect();
    let common = ours.intersection(&theirs).count();
    eprintln!("neighbour links: ours {}, authors {}, common {common}", ours.len(), theirs.len());
    // Every program found, all with at least two greens.
    assert_eq!(imp.signals.len(), 28);
    assert!(imp.left_alone.is_empty());
    assert!(common * 10 >= theirs.len() * 7, "at least 70 % of the authors' links are road neighbours");
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn smoke_evaluation_of_two_baselines_over_the_12_groups() {
    let data = integration_tests::shared_data("monaco");
    let out = tempfile::tempdir().unwrap();
    let status = std::process::Command::new(integration_tests::host_bin())
        .args(["compare", "--plugin", "fixed-time", "--plugin", "max-pressure", "--network", "monaco"])
        .args(["--budget", "smoke", "--out"])
        .arg(out.path())
        .env("DRMARL_DATA_DIR", data.parent().unwrap())
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let csv = std::fs::read_to_string(out.path().join("groups.csv")).unwrap();
    for plugin in ["fixed-time", "max-pressure"] {
        let rows: Vec<&str> = csv.lines().filter(|l| l.starts_with(&format!("{plugin},"))).collect();
        assert_eq!(rows.len(), 12, "{plugin}: 11 training groups and group 12");
        let queues: Vec<f64> = rows.iter().map(|r| r.split(',').nth(4).unwrap().parse().unwrap()).collect();
        assert!(queues.iter().all(|q| *q > 0.0 && q.is_finite()), "{plugin}: {queues:?}");
        // Group 12 loses its unroutable pair's vehicles, and says so.
        let col = csv.lines().next().unwrap().split(',').position(|h| h == "unroutable_vehicles").unwrap();
        let unroutable: f64 = rows[11].split(',').nth(col).unwrap().parse().unwrap();
        assert!(unroutable > 0.0, "{}", rows[11]);
    }
    let report = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    assert!(report.contains("-10051#2 → 10043"), "the report names the skipped pair");
}

/// `networks/monaco/fetch.sh` against a local mirror of the upstream layout (a stand-in `curl`
/// serves files from it; this machine has no route to GitHub): it must rebuild the very folder
/// the tests use, controllers.csv included.
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn fetch_script_rebuilds_the_monaco_folder_from_the_upstream_layout() {
    let dir = monaco_dir();
    let work = tempfile::tempdir().unwrap();
    let mirror = work.path().join("mirror");
    let groups = mirror.join("real_net_subnet/demand_groups");
    std::fs::create_dir_all(&groups).unwrap();
    std::fs::create_dir_all(mirror.join("real_net_subnet/data/in")).unwrap();
    std::fs::create_dir_all(mirror.join("envs")).unwrap();
    std::fs::copy(dir.join("most.net.xml"), mirror.join("real_net_subnet/data/in/most.net.xml")).unwrap();
    for e in std::fs::read_dir(dir.join("demand")).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().replace("unseen_", "");
        std::fs::copy(e.path(), groups.join(name)).unwrap();
    }
    // The environment definition, as Python literals, from the tabulated controllers.
    let controllers = monaco::read_controllers(&dir.join(monaco::CONTROLLERS)).unwrap();
    let list = |v: &[String]| v.iter().map(|s| format!("'{s}'")).collect::<Vec<_>>().join(", ");
    let nodes: Vec<String> =
        controllers.iter().map(|c| format!("'{}': ('{}', [{}])", c.id, c.phase_key, list(&c.neighbours))).collect();
    let phases: BTreeSet<String> =
        controllers.iter().map(|c| format!("'{}': [{}]", c.phase_key, list(&c.phases))).collect();
    let env_py = format!(
        "import os\nSTATE_NAMES = ['wave']\nNODES = {{{}}}\n\nPHASES = {{{}}}\n",
        nodes.join(",\n         "),
        phases.into_iter().collect::<Vec<_>>().join(",\n          ")
    );
    std::fs::write(mirror.join("envs/real_net_env.py"), env_py).unwrap();
    let bin = work.path().join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    // curl -fsSL --retry 3 URL -o OUT: serve URL's path below .../<rev>/ from the mirror.
    let curl = format!(
        "#!/bin/sh\nurl=\"$4\"; out=\"$6\"\nrel=\"${{url#*/updated_worst_case_MARL/*/}}\"\nexec cp \"{}/$rel\" \"$out\"\n",
        mirror.display()
    );
    std::fs::write(bin.join("curl"), curl).unwrap();
    std::process::Command::new("chmod").arg("+x").arg(bin.join("curl")).status().unwrap();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let data = work.path().join("data");
    let out = std::process::Command::new("bash")
        .arg(integration_tests::workspace_root().join("networks/monaco/fetch.sh"))
        .arg(&data)
        .env("PATH", path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("warning"), "{}", String::from_utf8_lossy(&out.stderr));
    let fetched = data.join("monaco");
    let norm = |p: &std::path::Path| std::fs::read_to_string(p).unwrap().replace("\r\n", "\n");
    assert_eq!(norm(&fetched.join("controllers.csv")), norm(&dir.join("controllers.csv")));
    assert!(fetched.join("NOTICE.md").exists());
    let scenario = monaco::build_from(&fetched).unwrap();
    assert_eq!(scenario.signals.len(), 28);
    assert_eq!(scenario.training_groups.len(), 11);
    assert_eq!(scenario.unseen_groups.len(), 1);
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn a_group_with_no_routable_pair_is_an_error_naming_it() {
    let dir = monaco_dir();
    let mut scenario = monaco::build_from(&dir).unwrap();
    scenario.training_groups[3].pairs =
        vec![networks::OdRate { origin: "-10051#2".into(), dest: "10043".into(), veh_per_hour: 500.0 }];
    let err = TrafficEnv::new(scenario).err().expect("refused").to_string();
    assert!(err.contains("demand group E_to_W has no pair SUMO can route"), "{err}");
}

#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn an_estimator_backbone_that_cannot_serve_monaco_is_refused_before_phase_one() {
    let dir = monaco_dir();
    let out = tempfile::tempdir().unwrap();
    let run = std::process::Command::new(integration_tests::host_bin())
        .args(["run", "--plugin", "ppo", "--estimator", "cnn", "--network", "monaco", "--budget", "smoke", "--out"])
        .arg(out.path())
        .env("DRMARL_DATA_DIR", dir.parent().unwrap())
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("not a grid") && err.contains("use gcn"), "{err}");
    assert!(!out.path().join("phase1").exists(), "no Phase I episode ran");
}

/// SUMO_HOME and PROJ_LIB are set for SUMO before the host's main runs (libsumo's
/// `prepare_environment`): without them in the environment, Monaco's projection still finds
/// SUMO's proj.db.
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
#[test]
fn monaco_loads_without_sumo_home_or_proj_lib_in_the_environment() {
    let data = monaco_dir();
    let out = std::process::Command::new(integration_tests::host_bin())
        .args(["networks", "monaco"])
        .env("DRMARL_DATA_DIR", data.parent().unwrap())
        .env_remove("SUMO_HOME")
        .env_remove("PROJ_LIB")
        .env_remove("PROJ_DATA")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("proj.db") && !stderr.contains("SUMO_HOME"), "{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("28 agents"));
}
