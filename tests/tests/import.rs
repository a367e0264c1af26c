//! Importing SUMO networks: a random network made with `netgenerate` becomes an environment with
//! the right agents and phase counts and runs; the generated grid goes through the same import
//! and its directional rules give the paper's grid sets; networks that cannot be controlled
//! are clear errors.
use host::env::TrafficEnv;
use networks::directional::{self, DirectionalRules, GROUP_NAMES};
use networks::import::{self, is_green_phase, ImportConfig};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Compares two sets by size and a few differing elements (the sets are too large to print).
fn same_set(got: &BTreeSet<(String, String)>, want: &BTreeSet<(String, String)>, what: &str) {
    let extra: Vec<_> = got.difference(want).take(5).collect();
    let missing: Vec<_> = want.difference(got).take(5).collect();
    assert!(
        extra.is_empty() && missing.is_empty(),
        "{what}: {} vs {}; extra {extra:?}, missing {missing:?}",
        got.len(),
        want.len()
    );
}

fn netgenerate(dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let status = Command::new(libsumo::sumo_binary("netgenerate"))
        .args(args)
        .arg("-o")
        .arg(&out)
        .output()
        .expect("netgenerate runs");
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    out
}

fn random_net(dir: &Path) -> PathBuf {
    integration_tests::random_signalised_net(dir, "rand.net.xml")
}

#[test]
fn a_netgenerate_network_becomes_an_environment_and_runs() {
    let dir = tempfile::tempdir().unwrap();
    let net = random_net(dir.path());
    let scenario = import::scenario(&net, &ImportConfig::default(), true).unwrap();
    let env = TrafficEnv::new(scenario).unwrap();
    let spec = env.spec().clone();
    // Count the programs and their distinct greens straight from SUMO.
    let sim = libsumo::Simulation::load(&host::env::quiet_args(&net)).unwrap();
    let mut expected = Vec::new();
    for id in sim.tls_ids().unwrap() {
        let mut greens: Vec<String> = Vec::new();
        for p in sim.tls_phases(&id).unwrap() {
            if is_green_phase(&p.state) && !greens.contains(&p.state) {
                greens.push(p.state.clone());
            }
        }
        assert_eq!(sim.tls_links(&id).unwrap().len(), greens[0].len());
        if greens.len() >= 2 {
            expected.push((id, greens.len()));
        }
    }
    sim.close().unwrap();
    expected.sort();
    let got: Vec<(String, usize)> = spec.agents.iter().map(|a| (a.id.to_string(), a.phases.len())).collect();
    assert!(got.len() > 10, "a network with many signals ({})", got.len());
    assert_eq!(got, expected, "one agent per program, its green phases as actions");
    assert!(spec.agents.iter().all(|a| !a.in_lanes.is_empty()));
    assert!(!spec.graph.is_empty(), "neighbours give the GCN a graph");
    assert_eq!(spec.n_groups, 11);

    // A short episode under max-pressure-like cycling: vehicles enter, travel and leave.
    let mut env = env;
    env.reset(1).unwrap();
    let rates = env.demand().rates[10].clone(); // Uniform
    env.insert(&host::demand::sample_window(&rates, 0.0, 600.0, 2)).unwrap();
    for step in 0..120u32 {
        let actions: Vec<u32> = spec.agents.iter().map(|a| (step / 6) % a.phases.len() as u32).collect();
        env.step(&actions).unwrap();
    }
    let stats = env.finish().unwrap();
    assert!(stats.departed > 100 && stats.arrived > 20, "{stats:?}");

    // `host networks FILE` describes the same environment.
    let out = Command::new(integration_tests::host_bin()).arg("networks").arg(&net).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains(&format!("{} agents, ", spec.agents.len())), "{text}");
    assert!(text.contains("Periphery_to_Center"), "{text}");
    // Demand scales with the network: 80 veh/h per entering lane, so a whole multiple of 80.
    let uniform = text.lines().find(|l| l.contains("Uniform")).unwrap();
    let total: f64 = uniform.split_whitespace().last().unwrap().parse().unwrap();
    assert!(total >= 80.0 && (total / 80.0 - (total / 80.0).round()).abs() < 1e-9, "{uniform}");
}

#[test]
fn the_grid_goes_through_the_import_and_its_directional_sets_are_the_papers() {
    let scenario = host::scenario::load("grid5x5", None).unwrap();
    let imp = import::import(&scenario.net_file, &ImportConfig::default()).unwrap();
    assert_eq!(imp.signals.len(), 25);
    let generated = directional::groups(&imp, &DirectionalRules::default()).unwrap();
    assert!(generated.dropped.is_empty(), "the grid carries all eleven: {:?}", generated.dropped);
    let groups = generated.groups;
    assert_eq!(groups.len(), 11);
    let keys: BTreeSet<(String, String)> = networks::grid5x5::demand::universal_pairs().into_iter().collect();
    for (g, name) in groups.iter().zip(GROUP_NAMES) {
        assert_eq!(g.name, name);
        let got: BTreeSet<(String, String)> =
            g.pairs.iter().map(|p| (p.origin.to_string(), p.dest.to_string())).collect();
        same_set(&got, &keys, &format!("{name}: the key set of §3.2"));
        let top = g.pairs.iter().map(|p| p.veh_per_hour).fold(0.0, f64::max);
        let main: BTreeSet<(String, String)> = g
            .pairs
            .iter()
            .filter(|p| p.veh_per_hour == top)
            .map(|p| (p.origin.to_string(), p.dest.to_string()))
            .collect();
        let paper: BTreeSet<(String, String)> = networks::grid5x5::demand::active_pairs(name).into_iter().collect();
        same_set(&main, &paper, &format!("{name}: the active pairs of §3.2"));
        assert!((g.total() - 2400.0).abs() < 1e-6, "{name}: {}", g.total());
    }
}

#[test]
fn a_closed_network_enters_and_leaves_at_its_boundary() {
    // netgenerate's 4x4 grid with a light at every junction has no dead end and no junction
    // outside the signals: the rules' fringe is empty, so the twelve border junctions (corners
    // and sides, on the convex hull) are the entries and exits, and the four inner ones are not.
    let dir = tempfile::tempdir().unwrap();
    let net = netgenerate(
        dir.path(),
        "closed.net.xml",
        &["--grid", "--grid.number", "4", "--grid.length", "150", "-j", "traffic_light"],
    );
    let config = ImportConfig::default();
    let imp = import::import(&net, &config).unwrap();
    let sets = directional::sets(&imp, &config.demand);
    assert_eq!(sets.boundary, 12);
    let border = |id: &str| {
        let (col, row) = (id.as_bytes()[0], id[1..].parse::<u32>().unwrap());
        col == b'A' || col == b'D' || row == 0 || row == 3
    };
    let road_edges: Vec<_> = imp.net.edges.iter().filter(|e| e.passenger()).collect();
    let want_in: BTreeSet<&str> = road_edges.iter().filter(|e| border(&e.from)).map(|e| e.id.as_str()).collect();
    let want_out: BTreeSet<&str> = road_edges.iter().filter(|e| border(&e.to)).map(|e| e.id.as_str()).collect();
    let got_in: BTreeSet<&str> = sets.fringe_in.iter().flatten().map(String::as_str).collect();
    let got_out: BTreeSet<&str> = sets.fringe_out.iter().flatten().map(String::as_str).collect();
    // 4 corners with 2 edges out, 8 sides with 3: 32 entering and 32 leaving edges.
    assert_eq!((got_in.len(), got_out.len()), (32, 32));
    assert_eq!((got_in, got_out), (want_in, want_out));
    // North of the centroid: the top row B3, C3 (and the corners A3, D3 on the diagonals).
    let north: BTreeSet<&str> = sets.fringe_in[0].iter().map(String::as_str).collect();
    let top_row: BTreeSet<&str> = road_edges.iter().filter(|e| e.from.ends_with('3')).map(|e| e.id.as_str()).collect();
    assert_eq!(north, top_row);
    let generated = directional::groups(&imp, &config.demand).unwrap();
    assert_eq!(generated.groups.len(), 11, "{:?}", generated.dropped);
    assert!(
        generated.notes.iter().any(|n| n.contains("12 junctions on the network's boundary")),
        "{:?}",
        generated.notes
    );
    // Named entries replace the boundary, as they replace the fringe.
    let rules = DirectionalRules {
        origins: vec!["A0B0".into(), "D3C3".into()],
        destinations: vec!["B0A0".into(), "C3D3".into()],
        ..Default::default()
    };
    let named = directional::sets(&imp, &rules);
    assert_eq!(named.boundary, 0);
    let named_in: BTreeSet<&str> = named.fringe_in.iter().flatten().map(String::as_str).collect();
    assert_eq!(named_in, BTreeSet::from(["A0B0", "D3C3"]));
}

#[test]
fn two_unconnected_areas_each_get_their_directions_and_centre() {
    // Two signalised 3x3 grids with 100 m arms, 1 km apart in one file: seen from the centroid
    // of all 18 lights both lie W and E of it, so N_to_S had no pair and W_to_E no route. Each
    // is now seen from its own lights' centroid: N_to_S runs from each grid's top arms to the
    // bottom arms of the same grid, and all eleven groups carry 80 veh/h per entering lane (24).
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let grid =
        ["--grid", "--grid.number", "3", "--grid.length", "100", "--grid.attach-length", "100", "-j", "traffic_light"];
    integration_tests::sumo_tool("netgenerate", d, &[&grid[..], &["-o", "a.net.xml"]].concat());
    integration_tests::sumo_tool(
        "netconvert",
        d,
        &["-s", "a.net.xml", "--offset.x", "1000", "--prefix", "B_", "-o", "b.net.xml"],
    );
    integration_tests::sumo_tool("netconvert", d, &["-s", "a.net.xml,b.net.xml", "-o", "two.net.xml"]);
    let config = ImportConfig::default();
    let imp = import::import(&d.join("two.net.xml"), &config).unwrap();
    assert_eq!(imp.signals.len(), 18);
    let generated = directional::groups(&imp, &config.demand).unwrap();
    assert!(generated.dropped.is_empty(), "{:?}", generated.dropped);
    let ends: std::collections::HashMap<&str, (&str, &str)> =
        imp.net.edges.iter().map(|e| (e.id.as_str(), (e.from.as_str(), e.to.as_str()))).collect();
    for g in &generated.groups {
        assert!((g.total() - 80.0 * 24.0).abs() < 1e-6, "{}: {}", g.name, g.total());
    }
    let n_to_s = &generated.groups[0];
    let top = n_to_s.pairs.iter().map(|p| p.veh_per_hour).fold(0.0, f64::max);
    let own: BTreeSet<(&str, &str)> = n_to_s
        .pairs
        .iter()
        .filter(|p| p.veh_per_hour == top)
        .map(|p| (ends[p.origin.as_str()].0, ends[p.dest.as_str()].1))
        .collect();
    // From each of a grid's three top arm ends to each of its three bottom ones.
    let mut want = BTreeSet::new();
    for prefix in ["", "B_"] {
        for i in 0..3 {
            for j in 0..3 {
                want.insert((format!("{prefix}top{i}"), format!("{prefix}bottom{j}")));
            }
        }
    }
    let want: BTreeSet<(&str, &str)> = want.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
    assert_eq!(own, want);
}

#[test]
fn each_area_finds_its_own_entries_and_an_island_without_signals_has_none() {
    // One file, three unconnected areas: a 3x3 grid with arms (dead ends: 12 entering edges),
    // a closed 3x3 grid lit at every junction 1 km north (no dead end: its 8 border junctions,
    // with 20 edges leaving them, are its entries), and an unsignalised 2x2 grid with arms 1 km
    // south, whose traffic would meet no signal. By hand: 80 veh/h × (12 + 20) per group.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let tool = |t: &str, args: &[&str]| integration_tests::sumo_tool(t, d, args);
    let g = ["--grid", "--grid.length", "100", "--grid.number"];
    tool(
        "netgenerate",
        &[&g[..], &["3", "--grid.attach-length", "100", "-j", "traffic_light", "-o", "a.net.xml"]].concat(),
    );
    tool("netgenerate", &[&g[..], &["3", "-j", "traffic_light", "-o", "c0.net.xml"]].concat());
    tool("netconvert", &["-s", "c0.net.xml", "--offset.y", "1000", "--prefix", "C_", "-o", "c.net.xml"]);
    tool("netgenerate", &[&g[..], &["2", "--grid.attach-length", "100", "-o", "i0.net.xml"]].concat());
    tool("netconvert", &["-s", "i0.net.xml", "--offset.y", "-1000", "--prefix", "I_", "-o", "i.net.xml"]);
    tool("netconvert", &["-s", "a.net.xml,c.net.xml,i.net.xml", "-o", "three.net.xml"]);
    let config = ImportConfig::default();
    let imp = import::import(&d.join("three.net.xml"), &config).unwrap();
    let sets = directional::sets(&imp, &config.demand);
    assert_eq!(sets.boundary, 8, "the closed grid's border");
    let entries: BTreeSet<&str> = sets.fringe_in.iter().flatten().map(String::as_str).collect();
    assert_eq!(entries.len(), 32, "{entries:?}");
    assert!(!entries.iter().any(|e| e.starts_with("I_")), "the island has no signal: {entries:?}");
    assert!(entries.iter().any(|e| e.starts_with("C_")) && entries.iter().any(|e| !e.starts_with("C_")));
    let generated = directional::groups(&imp, &config.demand).unwrap();
    assert!(generated.dropped.is_empty(), "{:?}", generated.dropped);
    for g in &generated.groups {
        assert!((g.total() - 80.0 * 32.0).abs() < 1e-6, "{}: {}", g.name, g.total());
    }
}

#[test]
fn uncontrollable_networks_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let plain = netgenerate(dir.path(), "plain.net.xml", &["--grid", "--grid.number", "3"]);
    let host = integration_tests::host_bin();
    let run = |net: &Path| {
        let out = Command::new(&host)
            .args(["eval", "--plugin", "fixed-time", "--budget", "smoke", "--network"])
            .arg(net)
            .arg("--out")
            .arg(dir.path().join("out"))
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = run(&plain);
    assert!(err.contains("plain.net.xml") && err.contains("no traffic lights"), "{err}");
    // A signal program whose state strings are shorter than the links it controls.
    let text = std::fs::read_to_string(random_net(dir.path())).unwrap();
    let at = text.find("<phase ").unwrap();
    let s = at + text[at..].find("state=\"").unwrap() + 7;
    let broken = format!("{}{}", &text[..s], &text[s + 1..]);
    let bad = dir.path().join("short.net.xml");
    std::fs::write(&bad, broken).unwrap();
    let err = run(&bad);
    assert!(err.contains("short.net.xml") && err.contains("but the light controls"), "{err}");
    let err = run(&dir.path().join("missing.net.xml"));
    assert!(err.contains("missing.net.xml") && err.contains("does not exist"), "{err}");
    let garbage = dir.path().join("garbage.net.xml");
    std::fs::write(&garbage, "<net><edge id=").unwrap();
    let err = run(&garbage);
    assert!(err.contains("garbage.net.xml"), "{err}");
}

#[test]
fn the_import_table_of_env_config_reaches_the_import() {
    let dir = tempfile::tempdir().unwrap();
    let net = random_net(dir.path());
    let net_arg = net.to_str().unwrap();
    let cfg = dir.path().join("env.toml");
    std::fs::write(
        &cfg,
        "[import]\nneighbour_hops = 1\n[import.demand]\ntotal_veh_per_hour = 1000.0\n[reward]\nqueue_cap = 5.0\n",
    )
    .unwrap();
    let near = host::scenario::load_with(net_arg, None, Some(&cfg)).unwrap();
    let default = host::scenario::load(net_arg, None).unwrap();
    assert!((near.training_groups[0].total() - 1000.0).abs() < 1e-6);
    assert_eq!(near.reward.queue_cap, Some(5.0), "the other tables still apply");
    let links = |s: &networks::Scenario| s.signals.iter().map(|x| x.neighbours.len()).sum::<usize>();
    assert!(links(&near) < links(&default), "one hop finds fewer neighbours ({} vs {})", links(&near), links(&default));
    std::fs::write(&cfg, "[import]\nneighbour_hop = 1\n").unwrap();
    let err = format!("{:#}", host::scenario::load_with(net_arg, None, Some(&cfg)).unwrap_err());
    assert!(err.contains("neighbour_hop"), "{err}");
    std::fs::write(&cfg, "[import]\nneighbour_hops = 1\n").unwrap();
    let err = format!("{:#}", host::scenario::load_with("grid5x5", None, Some(&cfg)).unwrap_err());
    assert!(err.contains("[import] applies to imported"), "{err}");
}

/// A learner on an imported network with an `[import]` table: `host run` takes it through every
/// phase (the phases used to refuse `[import]`), records it, and a resumed phase rebuilds the
/// same scenario from the recorded text.
#[test]
fn a_learner_runs_the_pipeline_on_an_imported_network_with_an_import_table() {
    let dir = tempfile::tempdir().unwrap();
    let net = integration_tests::signalised_grid3(dir.path());
    let cfg = dir.path().join("env.toml");
    std::fs::write(&cfg, "[import]\nneighbour_hops = 2\n[import.demand]\ntotal_veh_per_hour = 1200.0\n").unwrap();
    let out = dir.path().join("run");
    let (n, c, o) = (net.display().to_string(), cfg.display().to_string(), out.display().to_string());
    let args = ["run", "--plugin", "ppo", "--network", &n, "--env-config", &c, "--budget", "smoke", "--out", &o];
    let (code, stdout, stderr) = integration_tests::run_host(&args);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("ppo (DR) Δqueue"), "{stdout}");
    for phase in ["phase1", "phase2", "phase3"] {
        let spec: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(phase).join("phase.json")).unwrap()).unwrap();
        assert!(spec["env_config"].as_str().unwrap().contains("total_veh_per_hour = 1200.0"), "{phase}: {spec}");
        assert_eq!(spec["network"], "g3tl");
    }
    // Phase I resumed on its own: the recorded [import] text builds the same scenario again.
    let p1 = out.join("phase1").display().to_string();
    let (code, _, stderr) = integration_tests::run_host(&["train", "--resume", &p1, "--episodes", "3"]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(integration_tests::csv_column(&out.join("phase1/curve.csv"), "episode"), [1.0, 2.0, 3.0]);
}

/// A traffic-light program SUMO refuses (a phase of zero seconds) ends in an error that carries
/// SUMO's own words, not only libsumo's "Process Error".
#[test]
fn sumos_own_message_reaches_the_error_when_it_refuses_a_network() {
    let dir = tempfile::tempdir().unwrap();
    let net = netgenerate(
        dir.path(),
        "g.net.xml",
        &[
            "--grid",
            "--grid.number",
            "3",
            "--grid.length",
            "200",
            "--grid.attach-length",
            "150",
            "--tls.guess",
            "true",
            "--tls.guess.threshold",
            "0",
        ],
    );
    let text = std::fs::read_to_string(&net).unwrap();
    let at = text.find("<phase duration=\"").expect("a program");
    let start = at + "<phase duration=\"".len();
    let end = start + text[start..].find('"').unwrap();
    let bad = dir.path().join("zero.net.xml");
    std::fs::write(&bad, format!("{}0{}", &text[..start], &text[end..])).unwrap();
    let (code, _, stderr) = integration_tests::run_host(&["networks", &bad.display().to_string()]);
    assert_eq!(code, 1, "{stderr}");
    let error = stderr.lines().find(|l| l.starts_with("error:")).unwrap_or_default();
    assert!(error.contains("zero.net.xml") && error.contains("is zero"), "{stderr}");
}
