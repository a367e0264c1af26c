//! Networks as they come from the wild, one per class that used to stop or mislead the import:
//! a single junction with two entering approaches (one-way roads, so most generated groups have
//! no pair), a gzip-compressed copy, a network without dead ends given its demand with
//! --demand-dir, connections SUMO marks uncontrolled with linkIndex -1, signalised pedestrian
//! crossings, a link index no connection uses, a signal id with XML's special characters, right
//! turns on red, a light with one program per green, a published scenario's demand (clock
//! times, bicycles and pedestrians) and its signal programs in additional files.
//! Each imports and evaluates fixed-time and max-pressure on real SUMO.
use integration_tests::{run_host, sumo_tool};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Junction C with a traffic light; two-lane road W→C→E, one-lane road S→C→N, all one-way.
/// The right turn S→E is uncontrolled; netconvert writes it without a link index, so the test
/// adds `linkIndex="-1"`, which other tools write and SUMO accepts.
fn single_junction(dir: &Path) -> PathBuf {
    std::fs::write(
        dir.join("j.nod.xml"),
        r#"<nodes>
  <node id="C" x="0" y="0" type="traffic_light"/>
  <node id="W" x="-300" y="0"/> <node id="E" x="300" y="0"/>
  <node id="S" x="0" y="-300"/> <node id="N" x="0" y="300"/>
</nodes>"#,
    )
    .unwrap();
    std::fs::write(
        dir.join("j.edg.xml"),
        r#"<edges>
  <edge id="W2C" from="W" to="C" numLanes="2" speed="13.9"/> <edge id="C2E" from="C" to="E" numLanes="2" speed="13.9"/>
  <edge id="S2C" from="S" to="C" numLanes="1" speed="13.9"/> <edge id="C2N" from="C" to="N" numLanes="1" speed="13.9"/>
</edges>"#,
    )
    .unwrap();
    std::fs::write(
        dir.join("j.con.xml"),
        r#"<connections>
  <connection from="S2C" to="C2E" fromLane="0" toLane="0" uncontrolled="true"/>
  <connection from="S2C" to="C2N" fromLane="0" toLane="0"/>
  <connection from="W2C" to="C2E" fromLane="0" toLane="0"/>
  <connection from="W2C" to="C2E" fromLane="1" toLane="1"/>
  <connection from="W2C" to="C2N" fromLane="1" toLane="0"/>
</connections>"#,
    )
    .unwrap();
    sumo_tool(
        "netconvert",
        dir,
        &["-n", "j.nod.xml", "-e", "j.edg.xml", "-x", "j.con.xml", "-o", "plain.net.xml", "--no-warnings", "true"],
    );
    let text = std::fs::read_to_string(dir.join("plain.net.xml")).unwrap();
    assert!(text.contains(r#"uncontrolled="1" via=":C_0_0""#), "netconvert wrote the uncontrolled turn");
    let text = text.replace(r#"uncontrolled="1" via=":C_0_0""#, r#"linkIndex="-1" uncontrolled="1" via=":C_0_0""#);
    let net = dir.join("junction.net.xml");
    std::fs::write(&net, text).unwrap();
    net
}

/// The paper's pipeline for PPO at the smoke budget: Phase I, II, III and the evaluation of both.
fn ppo_pipeline(net: &Path, out: &Path, extra: &[&str]) {
    let (n, o) = (net.display().to_string(), out.display().to_string());
    let mut args = vec!["run", "--plugin", "ppo", "--budget", "smoke", "--network", &n, "--out", &o];
    args.extend(extra);
    let (code, _, stderr) = run_host(&args);
    assert_eq!(code, 0, "ppo pipeline on {n}: {stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let labels: Vec<&str> =
        report["controllers"].as_array().unwrap().iter().map(|c| c["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["ppo (Phase I)", "ppo (DR)"], "{n}");
    assert!(out.join("phase3").is_dir(), "{n}: Phase III ran");
}

/// A ring without dead ends (netgenerate spider, centre omitted, every junction signalised) and
/// its road edges.
fn ring(dir: &Path) -> (PathBuf, Vec<String>) {
    sumo_tool(
        "netgenerate",
        dir,
        &[
            "--spider",
            "--spider.arm-number",
            "4",
            "--spider.circle-number",
            "2",
            "--spider.omit-center",
            "true",
            "--tls.guess",
            "true",
            "--tls.guess.threshold",
            "0",
            "--no-warnings",
            "true",
            "-o",
            "ring.net.xml",
        ],
    );
    let net = dir.join("ring.net.xml");
    let text = std::fs::read_to_string(&net).unwrap();
    let edges = text
        .split("<edge id=\"")
        .skip(1)
        .map(|s| s.split('"').next().unwrap().to_string())
        .filter(|id| !id.starts_with(':'))
        .collect();
    (net, edges)
}

fn eval_both(net: &Path, out: &Path, extra: &[&str]) -> String {
    let mut all = String::new();
    for plugin in ["fixed-time", "max-pressure"] {
        let o = out.join(plugin).display().to_string();
        let n = net.display().to_string();
        let mut args =
            vec!["eval", "--plugin", plugin, "--budget", "smoke", "--workers", "1", "--network", &n, "--out", &o];
        args.extend(extra);
        let (code, stdout, stderr) = run_host(&args);
        assert_eq!(code, 0, "{plugin} on {n}: {stderr}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(plugin).join("report.json")).unwrap()).unwrap();
        let groups = report["controllers"][0]["groups"].as_array().unwrap();
        assert!(groups.iter().all(|g| g["queue"].as_f64().unwrap().is_finite()));
        all.push_str(&stdout);
        all.push_str(&stderr);
    }
    all
}

#[test]
fn a_one_way_junction_keeps_the_groups_it_can_carry() {
    let dir = tempfile::tempdir().unwrap();
    let net = single_junction(dir.path());
    let (code, stdout, stderr) = run_host(&["networks", &net.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    // Vehicles enter only from W and S and leave only to E and N: by hand, the groups from N or
    // E, or into S or W, have no pair.
    for gone in ["N_to_S", "E_to_W", "NE_to_SW"] {
        let line = stdout.lines().find(|l| l.contains(gone)).unwrap_or_else(|| panic!("{gone}: {stdout}"));
        assert!(line.contains("left out") && line.contains("no routable pair"), "{line}");
    }
    for kept in ["S_to_N", "W_to_E", "SW_to_NE", "Uniform"] {
        let line = stdout.lines().find(|l| l.contains(kept)).unwrap_or_else(|| panic!("{kept}: {stdout}"));
        assert!(!line.contains("left out"), "{line}");
    }
    assert!(stderr.contains("warning") && stderr.contains("N_to_S left out"), "{stderr}");
    // Demand scales with the network: 3 entering lanes (W 2, S 1) at 80 veh/h each. Worked by
    // hand from the default rate, the grid's 2400 veh/h over its 30 entering lanes.
    let w_to_e = stdout.lines().find(|l| l.contains("W_to_E")).unwrap();
    assert!(w_to_e.trim_end().ends_with("240.0"), "{w_to_e}");
    let log = eval_both(&net, &dir.path().join("eval"), &[]);
    ppo_pipeline(&net, &dir.path().join("dr"), &[]);
    let rows = |name: &str| log.lines().filter(|l| l.starts_with('|') && l.contains(name)).count();
    assert!(rows("W_to_E") > 0 && rows("N_to_S") == 0, "the report has the kept groups only:\n{log}");
    let md = std::fs::read_to_string(dir.path().join("eval/fixed-time/report.md")).unwrap();
    assert!(md.contains("Demand groups left out") && md.contains("- N_to_S: no routable pair"), "{md}");

    // The same network compressed, as networks are often published: the same environment.
    let gz = dir.path().join("junction.net.xml.gz");
    let status = Command::new("gzip").arg("-k").arg(&net).status().unwrap();
    assert!(status.success());
    let (code, gz_out, stderr) = run_host(&["networks", &gz.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    let body = |s: &str| s.lines().skip(1).collect::<Vec<_>>().join("\n");
    assert_eq!(body(&gz_out), body(&stdout), "same agents and groups from the .gz");
    eval_both(&gz, &dir.path().join("eval-gz"), &[]);
    // A replay of the compressed network writes it plain, and matches.
    let r = dir.path().join("replay").display().to_string();
    let (code, stdout, stderr) = run_host(&[
        "replay",
        "--plugin",
        "max-pressure",
        "--network",
        &gz.display().to_string(),
        "--group",
        "W_to_E",
        "--budget",
        "smoke",
        "--out",
        &r,
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("matches the episode"), "{stdout}");
    assert!(std::fs::read_to_string(dir.path().join("replay/network.net.xml")).unwrap().starts_with("<?xml"));
}

#[test]
fn a_network_without_dead_ends_runs_on_its_boundary_or_on_demand_from_files() {
    let dir = tempfile::tempdir().unwrap();
    let (net, edges) = ring(dir.path());
    // The rules find no fringe (no dead end, every junction a light): the generated groups
    // enter and leave at the outer ring's four junctions, the boundary, and say so.
    let (code, stdout, stderr) = run_host(&["networks", &net.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("at the 4 junctions on the network's boundary"), "{stdout}");
    assert!(stdout.contains("11 Uniform") && !stdout.contains("left out"), "{stdout}");
    // Demand between edges of the ring in three files of the user's own names; a manifest says
    // which two are training groups (in window order), the third is unseen.
    assert!(edges.len() >= 8, "{edges:?}");
    let demand = dir.path().join("demand");
    std::fs::create_dir(&demand).unwrap();
    for (k, name) in ["peak", "offpeak", "night"].iter().enumerate() {
        let (o, d) = (&edges[k % edges.len()], &edges[(k + 3) % edges.len()]);
        std::fs::write(
            demand.join(format!("{name}.csv")),
            format!("origin_edge,dest_edge,veh_per_hour\n{o},{d},300\n"),
        )
        .unwrap();
    }
    std::fs::write(demand.join("groups.toml"), "training = [\"offpeak\", \"peak\"]\n").unwrap();
    let dd = demand.display().to_string();
    let groups = |stdout: &str| -> Vec<String> {
        let table = stdout.split("demand group").nth(1).unwrap_or_default();
        table
            .lines()
            .skip(1)
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split_whitespace().skip(1).collect::<Vec<_>>().join(" "))
            .collect()
    };
    let (code, stdout, stderr) = run_host(&["networks", &net.display().to_string(), "--demand-dir", &dd]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(groups(&stdout), ["offpeak 1 300.0", "peak 1 300.0", "night 1 300.0 (unseen)"], "{stdout}");
    eval_both(&net, &dir.path().join("eval"), &["--demand-dir", &dd]);
    let report = std::fs::read_to_string(dir.path().join("eval/max-pressure/report.json")).unwrap();
    let report: serde_json::Value = serde_json::from_str(&report).unwrap();
    assert_eq!(report["controllers"][0]["groups"].as_array().unwrap().len(), 3);
    ppo_pipeline(&net, &dir.path().join("dr"), &["--demand-dir", &dd]);
    // Without the manifest and with none of the eleven names, every file is a training group.
    std::fs::remove_file(demand.join("groups.toml")).unwrap();
    let (code, stdout, stderr) = run_host(&["networks", &net.display().to_string(), "--demand-dir", &dd]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(groups(&stdout), ["night 1 300.0", "offpeak 1 300.0", "peak 1 300.0"], "{stdout}");
    // A manifest naming a file that is not there says so.
    std::fs::write(demand.join("groups.toml"), "training = [\"peak\", \"rush\"]\n").unwrap();
    let (code, _, stderr) = run_host(&["networks", &net.display().to_string(), "--demand-dir", &dd]);
    assert_eq!(code, 1);
    assert!(stderr.contains("missing rush.csv"), "{stderr}");
    // One training group evaluates, but the estimator has nothing to mix: the DR run says so
    // before Phase I.
    std::fs::write(demand.join("groups.toml"), "training = [\"peak\"]\n").unwrap();
    let n = net.display().to_string();
    let (code, _, stderr) =
        run_host(&["run", "--plugin", "ppo", "--budget", "smoke", "--network", &n, "--demand-dir", &dd]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("has 1: it needs at least 2") && !stderr.contains("episode 1"), "{stderr}");
}

/// A 3x3 grid with every junction signalised (netgenerate, and `extra`), written to `dir/out`.
fn grid3(dir: &Path, out: &str, extra: &[&str]) -> PathBuf {
    let mut args = vec!["--grid", "--grid.number", "3", "--grid.attach-length", "150", "--tls.guess", "true"];
    args.extend(["--tls.guess.threshold", "0", "--no-warnings", "true", "-o", out]);
    args.extend(extra);
    sumo_tool("netgenerate", dir, &args);
    dir.join(out)
}

/// `host networks NET`'s description, and its agents table: one line per agent (id, actions,
/// lanes, neighbours).
fn describe(net: &Path) -> (String, Vec<String>) {
    let (code, stdout, stderr) = run_host(&["networks", &net.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    let rows = stdout
        .lines()
        .skip_while(|l| !l.starts_with("agent "))
        .skip(1)
        .take_while(|l| !l.is_empty())
        .map(String::from)
        .collect();
    (stdout, rows)
}

#[test]
fn pedestrian_crossings_and_bike_lanes_change_no_agent() {
    // The same 3x3 grid plain, with sidewalks and signalised crossings, and with bike lanes.
    // Every vehicle is a car, so a crossing's walking area and a bike lane are no incoming lane,
    // and a pedestrian clearance phase is no action: the agents are the same, and evaluation
    // runs with those links left out of the plugins' view.
    let dir = tempfile::tempdir().unwrap();
    let grid = |out: &str, extra: &[&str]| grid3(dir.path(), out, extra);
    let plain = grid("plain.net.xml", &[]);
    let peds = grid("peds.net.xml", &["--sidewalks.guess", "true", "--crossings.guess", "true"]);
    let text = std::fs::read_to_string(&peds).unwrap();
    let signalised_crossing = |l: &&str| l.contains("<connection from=\":") && l.contains(" tl=\"") && l.contains("_w");
    assert!(text.lines().any(|l| signalised_crossing(&l)), "the lights control the crossings");
    let (said, rows) = describe(&plain);
    assert_eq!(rows.len(), 9, "{rows:?}");
    assert!(!said.contains("no car uses"));
    // 3x3 grid: every agent has 4 approaches with a crossing each.
    let (said, peds_rows) = describe(&peds);
    assert!(said.contains("36 signal links at 9 agents no car uses"), "{said}");
    assert_eq!(peds_rows, rows);
    eval_both(&peds, &dir.path().join("eval"), &[]);
    let bikes = grid("bikes.net.xml", &["--bikelanes.guess", "true", "--bikelanes.guess.min-speed", "0"]);
    let text = std::fs::read_to_string(&bikes).unwrap();
    assert!(text.contains("allow=\"bicycle\""), "bike lanes built");
    assert_eq!(describe(&bikes).1, rows);
    eval_both(&bikes, &dir.path().join("eval-bikes"), &[]);
}

#[test]
fn a_light_with_one_program_per_green_chooses_among_them() {
    // SUMO's own game scenarios give a light one program per green (the player switches
    // programs). Split every program of the 3x3 grid so: each light keeps its two actions.
    let dir = tempfile::tempdir().unwrap();
    let plain = grid3(dir.path(), "plain.net.xml", &[]);
    let text = std::fs::read_to_string(&plain).unwrap();
    let mut split = String::new();
    let mut phases = Vec::new();
    for line in text.lines() {
        if line.contains("<tlLogic ") || line.contains("<phase ") {
            phases.push(line.to_string());
            continue;
        }
        if line.contains("</tlLogic>") {
            // Program 0: the first green and its yellow; program 1: the rest.
            let (head, rest) = phases.split_first().unwrap();
            let (first, second) = rest.split_at(2);
            split += &format!("{head}\n{}\n{line}\n", first.join("\n"));
            split +=
                &format!("{}\n{}\n{line}\n", head.replace("programID=\"0\"", "programID=\"1\""), second.join("\n"));
            phases.clear();
            continue;
        }
        split += line;
        split += "\n";
    }
    assert_eq!(split.matches("<tlLogic ").count(), 18, "two programs per light");
    let net = dir.path().join("split.net.xml");
    std::fs::write(&net, split).unwrap();
    assert_eq!(describe(&net).1, describe(&plain).1);
    eval_both(&net, &dir.path().join("eval"), &[]);
}

/// `text` with link index 2 of signal `tl` left unused: its later links move up one, and each
/// phase gains an `r` there (SUMO accepts such programs; hand-edited ones have them).
fn with_unused_link_index(text: &str, tl: &str) -> String {
    let (mut out, mut in_logic) = (String::new(), false);
    for line in text.lines() {
        let mut line = line.to_string();
        if line.contains("<connection ") && line.contains(&format!(" tl=\"{tl}\"")) {
            let start = line.find("linkIndex=\"").unwrap() + "linkIndex=\"".len();
            let end = start + line[start..].find('"').unwrap();
            let k: usize = line[start..end].parse().unwrap();
            line.replace_range(start..end, &(if k >= 2 { k + 1 } else { k }).to_string());
        }
        in_logic = (in_logic || line.contains(&format!("<tlLogic id=\"{tl}\""))) && !line.contains("</tlLogic>");
        if in_logic && line.contains("<phase ") {
            let at = line.find("state=\"").unwrap() + "state=\"".len() + 2;
            line.insert(at, 'r');
        }
        out.push_str(&line);
        out.push('\n');
    }
    out
}

#[test]
fn an_unused_link_index_changes_nothing() {
    // Max-pressure reads which links each action shows green; were the links after the unused
    // index read against the wrong characters, its decisions at B1, and so the queues, would differ.
    let dir = tempfile::tempdir().unwrap();
    let plain = grid3(dir.path(), "plain.net.xml", &[]);
    let gap = dir.path().join("gap.net.xml");
    let edited = with_unused_link_index(&std::fs::read_to_string(&plain).unwrap(), "B1");
    assert!(edited.contains("linkIndex=\"3\"") && !edited.lines().any(|l| l.contains("tl=\"B1\" linkIndex=\"2\"")));
    std::fs::write(&gap, edited).unwrap();
    let queues = |net: &Path, out: &str| -> Vec<f64> {
        let o = dir.path().join(out);
        let (n, os) = (net.display().to_string(), o.display().to_string());
        let args =
            ["eval", "--plugin", "max-pressure", "--budget", "smoke", "--workers", "1", "--network", &n, "--out", &os];
        let (code, _, stderr) = run_host(&args);
        assert_eq!(code, 0, "{n}: {stderr}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(o.join("report.json")).unwrap()).unwrap();
        report["controllers"][0]["groups"].as_array().unwrap().iter().map(|g| g["queue"].as_f64().unwrap()).collect()
    };
    assert_eq!(queues(&gap, "gap"), queues(&plain, "plain"));
}

#[test]
fn a_signal_id_with_xml_special_characters_is_written_escaped() {
    // OSM imports name signals freely; the files drmarl writes for bare sumo (bench, replay)
    // must escape what XML reserves, or sumo cannot read them.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(grid3(dir.path(), "plain.net.xml", &[])).unwrap();
    let odd = "B1 &amp; &lt;&quot;x&apos;&gt;";
    let text = text
        .replace("tl=\"B1\"", &format!("tl=\"{odd}\""))
        .replace("<tlLogic id=\"B1\"", &format!("<tlLogic id=\"{odd}\""));
    let net = dir.path().join("odd.net.xml");
    std::fs::write(&net, text).unwrap();
    let n = net.display().to_string();
    let (code, stdout, stderr) = run_host(&["networks", &n]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("B1 & <\"x'>"), "{stdout}");
    let out = |name: &str| dir.path().join(name).display().to_string();
    let bench = ["bench", "--network", &n, "--horizon", "600", "--repeat", "1", "--memory-episodes", "0"];
    let (code, _, stderr) = run_host(&[&bench[..], &["--out", &out("bench")]].concat());
    assert_eq!(code, 0, "bench: {stderr}");
    let replay = ["replay", "--plugin", "max-pressure", "--group", "1", "--budget", "smoke", "--network", &n];
    let (code, stdout, stderr) = run_host(&[&replay[..], &["--out", &out("replay")]].concat());
    assert_eq!(code, 0, "replay: {stderr}");
    assert!(stdout.contains("matches the episode in all 600 seconds"), "{stdout}");
}

#[test]
fn a_right_turn_on_red_is_cleared_with_yellow() {
    // netconvert's right on red gives each right turn `s` (stop, then go) where it is not green.
    // A green that turns into `s` needs its yellow as much as one that turns red; the replay's
    // program lists every state the episode showed, in order.
    let dir = tempfile::tempdir().unwrap();
    let net = grid3(dir.path(), "ror.net.xml", &["-j", "traffic_light_right_on_red"]);
    assert!(std::fs::read_to_string(&net).unwrap().contains("GGggsrrr"), "a right-on-red program");
    let (n, out) = (net.display().to_string(), dir.path().join("replay"));
    let replay = ["replay", "--plugin", "max-pressure", "--group", "1", "--budget", "smoke", "--network", &n];
    let (code, stdout, stderr) = run_host(&[&replay[..], &["--out", &out.display().to_string()]].concat());
    assert_eq!(code, 0, "replay: {stderr}");
    assert!(stdout.contains("matches the episode in all 600 seconds"), "{stdout}");
    let program = std::fs::read_to_string(out.join("signals.add.xml")).unwrap();
    let green = |c: u8| c == b'G' || c == b'g';
    let (mut changes, mut cleared_stops) = (0, 0);
    for logic in program.split("<tlLogic ").skip(1) {
        let states: Vec<&str> = logic.split("state=\"").skip(1).map(|s| &s[..s.find('"').unwrap()]).collect();
        for pair in states.windows(2) {
            for (&a, &b) in pair[0].as_bytes().iter().zip(pair[1].as_bytes()) {
                assert!(!green(a) || green(b) || b == b'y', "{} -> {}: a green ends without yellow", pair[0], pair[1]);
                changes += usize::from(a == b'y');
                cleared_stops += usize::from(a == b'y' && b == b's');
            }
        }
    }
    assert!(changes > 0 && cleared_stops > 0, "the episode changed phases and cleared right turns");
}

#[test]
fn a_symmetric_two_by_two_grid_says_which_setting_finds_its_centre() {
    let dir = tempfile::tempdir().unwrap();
    sumo_tool(
        "netgenerate",
        dir.path(),
        &[
            "--grid",
            "--grid.number",
            "2",
            "--grid.attach-length",
            "200",
            "--tls.guess",
            "true",
            "--tls.guess.threshold",
            "0",
            "--no-warnings",
            "true",
            "-o",
            "g2.net.xml",
        ],
    );
    let net = dir.path().join("g2.net.xml").display().to_string();
    let (code, stdout, stderr) = run_host(&["networks", &net]);
    assert_eq!(code, 0, "{stderr}");
    // Four agents at the same distance from the centroid: none lies within half of it.
    let line = stdout.lines().find(|l| l.contains("Periphery_to_Center")).unwrap();
    assert!(line.contains("left out") && line.contains("centre_fraction = 1.0"), "{line}");
    // Without a centre, Uniform holds every pair of the key set and keeps all of its total,
    // 80 veh/h on each of the 8 entering lanes, as every other group does.
    let rate = |name: &str| -> String {
        let line = stdout.lines().find(|l| l.contains(name)).unwrap();
        line.split_whitespace().last().unwrap().to_string()
    };
    assert_eq!((rate("N_to_S"), rate("Uniform")), ("640.0".to_string(), "640.0".to_string()), "{stdout}");
    // With every agent as the centre, the group is there.
    let cfg = dir.path().join("env.toml");
    std::fs::write(&cfg, "[import.demand]\ncentre_fraction = 1.0\n").unwrap();
    let (code, stdout, stderr) = run_host(&["networks", &net, "--env-config", &cfg.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    let line = stdout.lines().find(|l| l.contains("Periphery_to_Center")).unwrap();
    assert!(!line.contains("left out"), "{line}");
}

#[test]
fn a_route_file_keeps_its_time_profile() {
    let dir = tempfile::tempdir().unwrap();
    let net = single_junction(dir.path());
    let demand = dir.path().join("demand");
    std::fs::create_dir(&demand).unwrap();
    // A peak in the second 600 s window on W→E, a steady S→N flow, and a few single vehicles.
    std::fs::write(
        demand.join("peak.rou.xml"),
        r#"<routes>
  <route id="we" edges="W2C C2E"/>
  <flow id="early" begin="0" end="600" vehsPerHour="200" route="we"/>
  <flow id="late" begin="600" end="1200" vehsPerHour="800" from="W2C" to="C2E"/>
  <flow id="sn" begin="0" end="1200" period="36" from="S2C" to="C2N"/>
  <vehicle id="v0" depart="30" route="we"/>
  <trip id="t0" depart="700" from="S2C" to="C2N"/>
</routes>"#,
    )
    .unwrap();
    std::fs::write(demand.join("steady.csv"), "origin_edge,dest_edge,veh_per_hour\nW2C,C2E,300\nS2C,C2N,100\n")
        .unwrap();
    std::fs::write(demand.join("groups.toml"), "training = [\"peak\", \"steady\"]\n").unwrap();
    // A scenario as published: a .sumocfg naming its route files, which form one group.
    std::fs::write(
        demand.join("am.rou.xml"),
        r#"<routes><flow id="a" end="600" vehsPerHour="120" from="W2C" to="C2N"/></routes>"#,
    )
    .unwrap();
    std::fs::write(
        demand.join("pm.rou.xml"),
        r#"<routes><flow id="p" end="600" vehsPerHour="60" from="S2C" to="C2E"/></routes>"#,
    )
    .unwrap();
    std::fs::write(
        demand.join("city.sumocfg"),
        r#"<configuration><input><net-file value="x.net.xml"/><route-files value="am.rou.xml,pm.rou.xml"/></input></configuration>"#,
    )
    .unwrap();
    let (n, dd) = (net.display().to_string(), demand.display().to_string());
    let (code, stdout, stderr) = run_host(&["networks", &n, "--demand-dir", &dd]);
    assert_eq!(code, 0, "{stderr}");
    // By hand: W→E (1 + 200/6 + 800/6 = 173.3 vehicles) and S→N (1200/36 + 1 = 34.3) over two
    // windows = 1200 s: a mean of 520 + 103 = 623 veh/h.
    let peak = stdout.lines().find(|l| l.contains("peak")).unwrap();
    let total: f64 = peak.split_whitespace().last().unwrap().parse().unwrap();
    assert!((total - (1.0 + 200.0 / 6.0 + 800.0 / 6.0 + 1200.0 / 36.0 + 1.0) * 3.0).abs() < 0.1, "{peak}");
    let city = stdout.lines().find(|l| l.contains("city")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(city.contains("180.0 (unseen)"), "the configuration's two files, 120 + 60 veh/h: {city}");
    assert!(
        !stdout.contains(" am ") && !stdout.contains(" pm "),
        "its route files are not groups of their own: {stdout}"
    );

    // The replay of group `peak` over 1200 s lists what the host inserted: the W→E vehicles of
    // the second window are about four times those of the first.
    let r = dir.path().join("replay");
    let (code, stdout, stderr) = run_host(&[
        "replay",
        "--plugin",
        "max-pressure",
        "--network",
        &n,
        "--demand-dir",
        &dd,
        "--group",
        "peak",
        "--budget",
        "smoke",
        "--horizon",
        "1200",
        "--out",
        &r.display().to_string(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("matches the episode in all 1200 seconds"), "{stdout}");
    let routes = std::fs::read_to_string(r.join("vehicles.rou.xml")).unwrap();
    let we_route = routes
        .lines()
        .find(|l| l.contains("<route ") && l.contains(r#"edges="W2C C2E""#))
        .and_then(|l| l.split("id=\"").nth(1))
        .map(|s| s.split('"').next().unwrap().to_string())
        .unwrap();
    let departs: Vec<f64> = routes
        .lines()
        .filter(|l| l.contains(&format!("route=\"{we_route}\"")))
        .map(|l| l.split("depart=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap())
        .collect();
    let (first, second) =
        (departs.iter().filter(|d| **d < 600.0).count(), departs.iter().filter(|d| **d >= 600.0).count());
    // Poisson means 34.3 and 133.3: far apart at any seed.
    assert!((15..=60).contains(&first) && (95..=175).contains(&second), "{first} then {second}");
    // Every group evaluates, and the DR pipeline mixes the profiled groups window by window.
    eval_both(&net, &dir.path().join("eval"), &["--demand-dir", &dd]);
    ppo_pipeline(&net, &dir.path().join("dr"), &["--demand-dir", &dd]);
}

#[test]
fn a_city_of_144_lights_starts_without_routing_its_64656_pairs_first() {
    // netgenerate's 12x12 grid with a light at every junction: 64,656 origin-destination pairs,
    // past host::env::EAGER_ROUTING_MAX_PAIRS, so each is routed when a vehicle first uses it.
    let dir = tempfile::tempdir().unwrap();
    let args = ["--grid", "--grid.number", "12", "--grid.attach-length", "150", "-j", "traffic_light"];
    sumo_tool("netgenerate", dir.path(), &[&args[..], &["--no-warnings", "true", "-o", "city.net.xml"]].concat());
    let net = dir.path().join("city.net.xml");
    let (code, stdout, stderr) = run_host(&["networks", &net.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("144 agents"), "{stdout}");
    assert!(stdout.contains("64656 demand pairs (more than 20000): each is routed when a vehicle first uses it"));
    let out = dir.path().join("eval");
    let (n, o) = (net.display().to_string(), out.display().to_string());
    let args = ["eval", "--plugin", "fixed-time", "--budget", "smoke", "--workers", "1", "--network", &n, "--out", &o];
    let (code, _, stderr) = run_host(&args);
    assert_eq!(code, 0, "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for g in report["controllers"][0]["groups"].as_array().unwrap() {
        assert!(g["arrived"].as_f64().unwrap() > 10.0 && g["queue"].as_f64().unwrap().is_finite(), "{g}");
    }
}

#[test]
fn a_sumo_configuration_is_a_network_with_its_own_demand_as_one_more_group() {
    // A scenario as published: a .sumocfg naming the network, a route file, and vehicles in a
    // file listed among its additional files (SUMO loads those too).
    let dir = tempfile::tempdir().unwrap();
    single_junction(dir.path());
    let write = |name: &str, text: &str| std::fs::write(dir.path().join(name), text).unwrap();
    write(
        "we.rou.xml",
        r#"<routes><flow id="we" begin="0" end="600" vehsPerHour="240" from="W2C" to="C2E"/></routes>"#,
    );
    write("sn.rou.xml", r#"<routes><flow id="sn" begin="0" end="600" vehsPerHour="60" from="S2C" to="C2N"/></routes>"#);
    // A second program for C: the network's own, under another id (SUMO refuses an empty one).
    let net_text = std::fs::read_to_string(dir.path().join("junction.net.xml")).unwrap();
    let (from, to) = (net_text.find("<tlLogic").unwrap(), net_text.find("</tlLogic>").unwrap() + 10);
    let program = net_text[from..to].replacen(r#"programID="0""#, r#"programID="x""#, 1);
    write("tls.add.xml", &format!("<additional>{program}</additional>"));
    write(
        "town.sumocfg",
        r#"<configuration><input><net-file value="junction.net.xml"/><route-files value="we.rou.xml"/>
        <additional-files value="tls.add.xml,sn.rou.xml"/></input></configuration>"#,
    );
    let cfg = dir.path().join("town.sumocfg");
    let (code, stdout, stderr) = run_host(&["networks", &cfg.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("network junction"), "{stdout}");
    assert!(stdout.contains("1 signal program(s) of 1 light(s) added from"), "{stdout}");
    // Beside the generated groups, the configuration's 240 + 60 veh/h as an unseen group.
    let town = stdout.lines().find(|l| l.contains(" town ")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(town.split_whitespace().rev().take(3).eq(["(unseen)", "300.0", "2"]), "{town}");
    assert!(stdout.lines().any(|l| l.contains("W_to_E")), "generated groups stay: {stdout}");
    let all = eval_both(&cfg, &dir.path().join("eval"), &[]);
    assert!(all.contains("town*"), "the evaluation reports the configuration's group: {all}");

    // A configuration without a network, or with one that is not there, says so.
    write("nonet.sumocfg", r#"<configuration><input><route-files value="we.rou.xml"/></input></configuration>"#);
    write("gone.sumocfg", r#"<configuration><input><net-file value="gone.net.xml"/></input></configuration>"#);
    // A program for a light the network lacks, as SUMO refuses it, names the file.
    write("stray.add.xml", &format!("<additional>{}</additional>", program.replacen(r#"id="C""#, r#"id="Q""#, 1)));
    write(
        "stray.sumocfg",
        r#"<configuration><input><net-file value="junction.net.xml"/><additional-files value="stray.add.xml"/></input></configuration>"#,
    );
    for (file, needle) in [
        ("nonet.sumocfg", "names no <net-file>"),
        ("gone.sumocfg", "gone.net.xml does not exist"),
        ("stray.sumocfg", "stray.add.xml: program \"x\" of traffic light Q: the network"),
    ] {
        let (code, _, stderr) = run_host(&["networks", &dir.path().join(file).display().to_string()]);
        assert_ne!(code, 0);
        assert!(stderr.contains(file) && stderr.contains(needle), "{stderr}");
    }
}

#[test]
fn trips_between_junctions_and_zones_drive_between_their_roads() {
    // randomTrips.py --junction-taz writes fromJunction/toJunction; od2trips writes from/to
    // edges beside fromTaz/toTaz, and a TAZ file holds the zones.
    let dir = tempfile::tempdir().unwrap();
    let net = single_junction(dir.path());
    let demand = dir.path().join("demand");
    std::fs::create_dir(&demand).unwrap();
    std::fs::write(
        demand.join("districts.taz.xml"),
        r#"<additional><taz id="south" edges="S2C"/><taz id="north"><tazSink id="C2N" weight="1"/></taz></additional>"#,
    )
    .unwrap();
    std::fs::write(
        demand.join("zones.trips.xml"),
        r#"<routes>
  <flow id="we" begin="0" end="600" vehsPerHour="300" fromJunction="W" toJunction="E"/>
  <flow id="sn" begin="0" end="600" vehsPerHour="120" fromTaz="south" toTaz="north"/>
  <trip id="od" depart="10" from="W2C" to="C2N" fromTaz="west" toTaz="north"/>
  <flow id="xy" begin="0" end="600" vehsPerHour="60" fromXY="150,297" toXY="302,450"/>
</routes>"#,
    )
    .unwrap();
    std::fs::write(
        demand.join("steady.csv"),
        "origin_edge,dest_edge,veh_per_hour
W2C,C2E,100
S2C,C2N,100
",
    )
    .unwrap();
    let (n, dd) = (net.display().to_string(), demand.display().to_string());
    let (code, stdout, stderr) = run_host(&["networks", &n, "--demand-dir", &dd]);
    assert_eq!(code, 0, "{stderr}");
    // 300 + 120 veh/h, one trip in a 600 s window (6 veh/h) and 60 veh/h between two points,
    // on W2C and beside C2N, over three pairs (the points' is the trip's).
    let zones = stdout.lines().find(|l| l.contains(" zones ")).unwrap_or_else(|| panic!("{stdout}"));
    let cols: Vec<&str> = zones.split_whitespace().collect();
    assert_eq!(cols[cols.len() - 2..], ["3", "486.0"], "{zones}");
    // SUMO routes all three, and both controllers run the group.
    let all = eval_both(&net, &dir.path().join("eval"), &["--demand-dir", &dd]);
    assert!(!all.contains("no route"), "{all}");

    // A zone no file defines is named, with where the zones came from, before any episode.
    std::fs::write(
        demand.join("zones.trips.xml"),
        r#"<routes>
  <trip id="x" depart="0" fromTaz="east" toTaz="north"/></routes>"#,
    )
    .unwrap();
    let (code, _, stderr) = run_host(&["networks", &n, "--demand-dir", &dd]);
    assert_ne!(code, 0);
    assert!(
        stderr.contains("zones.trips.xml, line 2")
            && stderr.contains("TAZ \"east\" is not defined")
            && stderr.contains("districts.taz.xml"),
        "{stderr}"
    );
    // So is a point no lane comes near, and a longitude/latitude on a network without a
    // geographic projection (netconvert's from plain nodes).
    for (trip, why) in [
        (
            r#"fromXY="150,297" toXY="450,450""#,
            "no lane for cars within 100 m (--mapmatch.distance) of position \"450,450\"",
        ),
        (r#"fromLonLat="7.42,43.74" to="C2E""#, "no geographic projection"),
    ] {
        std::fs::write(demand.join("zones.trips.xml"), format!(r#"<routes><trip id="x" depart="0" {trip}/></routes>"#))
            .unwrap();
        let (code, _, stderr) = run_host(&["networks", &n, "--demand-dir", &dd]);
        assert_ne!(code, 0);
        assert!(stderr.contains("zones.trips.xml") && stderr.contains(why), "{stderr}");
    }
    // A configuration may reach farther (--mapmatch.distance): the point 150 m from C2N is then
    // SUMO's destination (bare sumo run on the same configuration) and drmarl's.
    let far = dir.path().join("far");
    std::fs::create_dir(&far).unwrap();
    std::fs::write(
        far.join("far.trips.xml"),
        r#"<routes><trip id="t" depart="0" fromXY="150,297" toXY="450,450"/></routes>"#,
    )
    .unwrap();
    std::fs::write(
        far.join("far.sumocfg"),
        format!(
            r#"<configuration><input><net-file value="{n}"/><route-files value="far.trips.xml"/></input>
  <processing><mapmatch.distance value="300"/></processing></configuration>"#
        ),
    )
    .unwrap();
    sumo_tool("sumo", &far, &["-c", "far.sumocfg", "--vehroute-output", "routes.xml", "--no-step-log"]);
    let routes = std::fs::read_to_string(far.join("routes.xml")).unwrap();
    assert!(routes.contains(r#"edges="W2C C2N""#), "{routes}");
    std::fs::remove_file(far.join("routes.xml")).unwrap();
    let (code, stdout, stderr) = run_host(&["networks", &n, "--demand-dir", &far.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    let group =
        stdout.lines().find(|l| l.split_whitespace().nth(1) == Some("far")).unwrap_or_else(|| panic!("{stdout}"));
    assert_eq!(group.split_whitespace().collect::<Vec<_>>()[2..], ["1", "6.0"], "{group}");
}

#[test]
fn a_published_scenario_starts_at_its_clock_time_and_keeps_only_cars() {
    // Published scenarios keep clock times (departures from 07:00) and mix cars with bicycles
    // and pedestrians, their vehicle types in an additional file. An episode starts where the
    // demand does, and only the cars are demand: drmarl inserts cars only.
    let dir = tempfile::tempdir().unwrap();
    let net = single_junction(dir.path());
    let demand = dir.path().join("demand");
    std::fs::create_dir(&demand).unwrap();
    let write = |name: &str, text: &str| std::fs::write(demand.join(name), text).unwrap();
    write(
        "types.add.xml",
        r#"<additional><vType id="car" vClass="passenger"/><vType id="bike" vClass="bicycle"/></additional>"#,
    );
    write(
        "cars.rou.xml",
        r#"<routes><flow id="c" begin="25200" end="25800" vehsPerHour="600" type="car" from="W2C" to="C2E"/></routes>"#,
    );
    write(
        "bikes.rou.xml",
        r#"<routes><flow id="b" begin="25200" end="25800" vehsPerHour="300" type="bike" from="S2C" to="C2N"/></routes>"#,
    );
    write("people.rou.xml", r#"<routes><person id="p" depart="25200"><walk from="W2C" to="C2E"/></person></routes>"#);
    write(
        "city.sumocfg",
        r#"<configuration><input><route-files value="cars.rou.xml,bikes.rou.xml,people.rou.xml"/>
        <additional-files value="types.add.xml"/></input><time><begin value="7:0:0"/></time></configuration>"#,
    );
    write(
        "late.rou.xml",
        r#"<routes><flow id="l" begin="25210" end="25800" number="60" from="S2C" to="C2N"/></routes>"#,
    );
    write("groups.toml", "training = [\"city\", \"late\"]\n");
    let (n, dd) = (net.display().to_string(), demand.display().to_string());
    let (code, stdout, stderr) = run_host(&["networks", &n, "--demand-dir", &dd]);
    assert_eq!(code, 0, "{stderr}");
    let total = |group: &str| -> f64 {
        let line =
            stdout.lines().find(|l| l.split_whitespace().nth(1) == Some(group)).unwrap_or_else(|| panic!("{stdout}"));
        line.split_whitespace().last().unwrap().parse().unwrap()
    };
    // By hand: the cars' 600 veh/h over their one window; the bicycles' 50 are left out. `late`
    // (60 vehicles in 07:00–07:10) starts at its first departure's window, 07:00.
    assert_eq!((total("city"), total("late")), (600.0, 360.0), "{stdout}");
    let note = |group: &str| stdout.lines().find(|l| l.trim_start().starts_with(&format!("{group}:"))).unwrap_or("");
    assert!(
        note("city").contains("starts at 07:00:00") && note("city").contains("50 vehicles of class bicycle left out"),
        "{stdout}"
    );
    assert!(note("late").contains("starts at 07:00:00") && !note("late").contains("left out"), "{stdout}");
    assert!(stderr.contains("warning: demand group city:"), "every command warns: {stderr}");
    // The cars reach the episode: vehicles arrive in both groups within its first 600 s.
    let out = dir.path().join("eval");
    let eval = ["eval", "--plugin", "fixed-time", "--budget", "smoke", "--network", &n, "--demand-dir", &dd];
    let (code, _, stderr) = run_host(&[&eval[..], &["--out", &out.display().to_string()]].concat());
    assert_eq!(code, 0, "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for g in report["controllers"][0]["groups"].as_array().unwrap() {
        assert!(g["arrived"].as_f64().unwrap() > 10.0, "{g}");
    }
    // A file of bicycles only is left out as a group, with the reason; named as a training
    // group, it is refused by name.
    write(
        "bikes-only.rou.xml",
        r#"<routes><flow id="b" end="600" vehsPerHour="300" type="DEFAULT_BIKETYPE" from="S2C" to="C2N"/></routes>"#,
    );
    let (code, stdout, stderr) = run_host(&["networks", &n, "--demand-dir", &dd]);
    assert_eq!(code, 0, "{stderr}");
    let why = "50 vehicles of class bicycle left out (drmarl simulates cars only)";
    assert!(
        stderr.contains(&format!("demand group bikes-only left out: no vehicles, trips or flows of cars: {why}")),
        "{stderr}"
    );
    assert!(stdout.lines().any(|l| l.contains("bikes-only") && l.contains("left out")), "{stdout}");
    write("groups.toml", "training = [\"city\", \"bikes-only\"]\n");
    let (code, _, stderr) = run_host(&["networks", &n, "--demand-dir", &dd]);
    assert_ne!(code, 0);
    assert!(
        stderr.contains("bikes-only.rou.xml: no vehicles, trips or flows of cars") && stderr.contains(why),
        "{stderr}"
    );
}

/// A `--demand-dir` for one of SUMO's own scenarios (`tools/game/NAME.sumocfg`, its files in
/// `tools/game/NAME/`, as the configuration names them).
fn game_demand(dir: &Path, name: &str) -> PathBuf {
    let game = libsumo::sumo_home().join("tools/game");
    let dd = dir.join(format!("demand-{name}"));
    std::fs::create_dir_all(&dd).unwrap();
    std::fs::copy(game.join(format!("{name}.sumocfg")), dd.join(format!("{name}.sumocfg"))).unwrap();
    std::os::unix::fs::symlink(game.join(name), dd.join(name)).unwrap();
    dd
}

#[test]
fn sumo_s_own_scenarios_import_and_run_on_their_own_demand() {
    // The scenarios the SUMO wheel ships (tools/game): OSM imports with crossings and bike
    // lanes, a light with one program per green, rail signals, a 15:00 demand of cars,
    // bicycles and pedestrians. Every network imports or says why, and those with signals to
    // choose run on their own configuration's demand.
    let dir = tempfile::tempdir().unwrap();
    let game = libsumo::sumo_home().join("tools/game");
    let mut nets: Vec<PathBuf> = Vec::new();
    for entry in std::fs::read_dir(&game).unwrap().flatten().filter(|e| e.path().is_dir()) {
        for f in std::fs::read_dir(entry.path()).unwrap().flatten() {
            let name = f.file_name().to_string_lossy().into_owned();
            if name.ends_with(".net.xml") || name.ends_with(".net.xml.gz") {
                nets.push(f.path());
            }
        }
    }
    assert!(nets.len() >= 10, "the SUMO wheel's scenarios: {nets:?}");
    let mut agents = 0;
    for net in &nets {
        let (code, stdout, stderr) = run_host(&["networks", &net.display().to_string()]);
        assert!(code == 0 || stderr.starts_with("error: "), "{}: {stderr}", net.display());
        assert!(!stderr.contains("panicked"), "{stderr}");
        agents += stdout.lines().filter(|l| l.contains(" agents, ")).count();
    }
    assert!(agents >= 10, "most of them have lights to choose");
    // bs3d: one light, four programs of one green each.
    let bs = game.join("bs3d/bs.net.xml");
    let (code, stdout, stderr) = run_host(&["networks", &bs.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("1 agents,"), "{stdout}");
    // fokr_bs_demo: its configuration begins at 15:00; bicycles (typed in an additional file)
    // and pedestrians are no demand; the cars run.
    let net = game.join("fokr_bs_demo/fokr_bs.net.xml.gz").display().to_string();
    let dd = game_demand(dir.path(), "fokr_bs_demo").display().to_string();
    let (code, stdout, stderr) = run_host(&["networks", &net, "--demand-dir", &dd]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("starts at 15:00:00") && stdout.contains("of class bicycle left out"), "{stdout}");
    let out = dir.path().join("eval-fokr").display().to_string();
    let eval = ["eval", "--plugin", "max-pressure", "--budget", "smoke", "--network", &net, "--demand-dir", &dd];
    let (code, _, stderr) = run_host(&[&eval[..], &["--out", &out]].concat());
    assert_eq!(code, 0, "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(Path::new(&out).join("report.json")).unwrap()).unwrap();
    assert!(report["controllers"][0]["groups"][0]["arrived"].as_f64().unwrap() > 100.0, "the 15:00 cars arrive");
}

#[test]
fn generated_demand_takes_a_time_profile_and_chosen_entries() {
    let dir = tempfile::tempdir().unwrap();
    let net = single_junction(dir.path());
    let mut config = networks::import::ImportConfig::default();
    config.demand.profile = vec![0.5, 1.5];
    let sc = networks::import::scenario(&net, &config, true).unwrap();
    let g = sc.training_groups.iter().find(|g| g.name == "W_to_E").unwrap();
    // By hand: 240 veh/h in all (3 entering lanes x 80); the first window carries half of each
    // pair's rate, the second one and a half, and the listed rate is their mean.
    assert_eq!(g.profile.len(), 2);
    for (i, p) in g.pairs.iter().enumerate() {
        assert!(
            (g.profile[0][i] - 0.5 * p.veh_per_hour).abs() < 1e-9
                && (g.profile[1][i] - 1.5 * p.veh_per_hour).abs() < 1e-9
        );
    }
    assert!((g.total() - 240.0).abs() < 1e-9, "{}", g.total());

    // The ring has no dead ends; named entries and exits make the rules work on it.
    let (ring, edges) = ring(dir.path());
    let list = |v: &[String]| v.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(", ");
    let cfg = dir.path().join("ring.toml");
    std::fs::write(
        &cfg,
        format!("[import.demand]\norigins = [{}]\ndestinations = [{}]\n", list(&edges[..4]), list(&edges[4..8])),
    )
    .unwrap();
    let (code, stdout, stderr) =
        run_host(&["networks", &ring.display().to_string(), "--env-config", &cfg.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("Uniform") && !stdout.lines().any(|l| l.contains("Uniform") && l.contains("left out")),
        "{stdout}"
    );
    // A name that is no edge is refused by name.
    std::fs::write(&cfg, "[import.demand]\norigins = [\"nowhere\"]\n").unwrap();
    let (code, _, stderr) =
        run_host(&["networks", &ring.display().to_string(), "--env-config", &cfg.display().to_string()]);
    assert_eq!(code, 1);
    assert!(stderr.contains("\"nowhere\" is not a road edge"), "{stderr}");
}

/// The first and last edge of each vehicle's route in bare `sumo`'s `--vehroute-output`.
fn sumo_route_ends(vehroutes: &Path) -> std::collections::HashMap<String, (String, String)> {
    let text = std::fs::read_to_string(vehroutes).unwrap();
    let mut reader = quick_xml::Reader::from_str(&text);
    let mut ends = std::collections::HashMap::new();
    let mut vehicle = String::new();
    loop {
        match reader.read_event().unwrap() {
            quick_xml::events::Event::Eof => break,
            quick_xml::events::Event::Start(e) | quick_xml::events::Event::Empty(e) => {
                let get = |name: &[u8]| {
                    e.attributes()
                        .flatten()
                        .find(|a| a.key.as_ref() == name)
                        .map(|a| String::from_utf8_lossy(&a.value).into_owned())
                };
                match e.name().as_ref() {
                    b"vehicle" => vehicle = get(b"id").unwrap_or_default(),
                    b"route" => {
                        let edges = get(b"edges").unwrap_or_default();
                        let list: Vec<&str> = edges.split_whitespace().collect();
                        if let (Some(first), Some(last)) = (list.first(), list.last()) {
                            ends.insert(vehicle.clone(), (first.to_string(), last.to_string()));
                        }
                    }
                    _ => {}
                }
            }
            _ => {}
        }
    }
    ends
}

/// Trips from a point to itself on `net`, `count` of them drawn over the network (an LCG), in
/// its metres or, where `geo` gives its bounds as (lon, lat, lon, lat), half of them as lon/lat:
/// the edges bare sumo drives them on (its route of one edge), set beside drmarl's, one line per
/// trip where they differ.
fn points_against_sumo(net: &Path, count: usize, geo: Option<[f64; 4]>) -> Vec<String> {
    let lanes = networks::geo::LaneMap::parse(&networks::net_file::read_text(net).unwrap()).unwrap();
    let mut state: u64 = 12345;
    let mut uniform = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (x0, y0, x1, y1) = {
        let bounds = lanes.bounds();
        (bounds[0], bounds[1], bounds[2], bounds[3])
    };
    let (mut trips, mut ours) = (String::from("<routes>\n"), Vec::new());
    while ours.len() < count {
        let n = ours.len();
        let (attr, text, xy) = match geo {
            Some([lon0, lat0, lon1, lat1]) if n % 2 == 1 => {
                let (lon, lat) = (lon0 + (lon1 - lon0) * uniform(), lat0 + (lat1 - lat0) * uniform());
                ("LonLat", format!("{lon:.7},{lat:.7}"), lanes.to_xy([lon, lat]).unwrap())
            }
            _ => {
                let (x, y) = (x0 + (x1 - x0) * uniform(), y0 + (y1 - y0) * uniform());
                ("XY", format!("{x:.2},{y:.2}"), [x, y])
            }
        };
        // SUMO refuses a file with a point 100 m from every lane.
        let Some((edge, _)) = lanes.nearest_edge(xy, networks::geo::MAP_MATCH_M) else { continue };
        trips += &format!("  <trip id=\"p{n}\" depart=\"{}\" from{attr}=\"{text}\" to{attr}=\"{text}\"/>\n", 2 * n);
        ours.push(edge.to_string());
    }
    trips += "</routes>\n";
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("points.trips.xml"), &trips).unwrap();
    let netarg = net.display().to_string();
    sumo_tool(
        "sumo",
        dir.path(),
        &[
            "-n",
            &netarg,
            "-r",
            "points.trips.xml",
            "--vehroute-output",
            "vr.xml",
            "--ignore-route-errors",
            "--no-step-log",
            "--no-warnings",
        ],
    );
    let sumo = sumo_route_ends(&dir.path().join("vr.xml"));
    // A vehicle SUMO did not insert has no route written: one it could not insert before the
    // end, or one it put inside a junction whose lane leads onto a road cars may not use (it
    // then refuses the departure; drmarl leaves such lanes out). Most are written.
    assert!(sumo.len() * 10 >= count * 9, "{} of {count} trips drove in {}", sumo.len(), net.display());
    let mut differ = Vec::new();
    for (n, edge) in ours.iter().enumerate() {
        if let Some(route) = sumo.get(&format!("p{n}")) {
            if *route != (edge.clone(), edge.clone()) {
                differ.push(format!("{}: p{n}: ours {edge}, sumo {route:?}", net.display()));
            }
        }
    }
    differ
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
fn positions_go_on_the_edges_sumo_maps_them_to() {
    // Trips may give their ends as x/y in the network's metres or as longitude/latitude (tools
    // that turn GPS traces or zone centroids into trips write them). On Monaco (UTM zone 32)
    // and on four of SUMO's own OpenStreetMap scenarios (zones 32 and 33, 43.7° to 53.1° N),
    // points over each network, half of them as lon/lat, must go on the edge bare sumo puts
    // them on, including where a long lane's box beats a nearer lane and where a lane inside a
    // junction ties with the road it ends.
    let mut differ = points_against_sumo(
        &integration_tests::shared_data("monaco/most.net.xml"),
        200,
        Some([7.419972, 43.736993, 7.430138, 43.745152]),
    );
    let game = libsumo::sumo_home().join("tools/game");
    for (net, lon_lat) in [
        ("DRT/osm.net.xml", [13.453860, 52.424406, 13.575739, 52.459757]),
        ("highway/highway.net.xml", [8.973461, 53.037575, 9.019344, 53.059235]),
        ("bs3d/bs.net.xml", [10.525796, 52.269679, 10.549189, 52.288860]),
        ("A10KW/osm.net.xml", [13.576712, 52.291597, 13.630952, 52.319872]),
    ] {
        differ.extend(points_against_sumo(&game.join(net), 150, Some(lon_lat)));
    }
    assert!(differ.is_empty(), "{} differ: {differ:?}", differ.len());
}

/// `count` trips between random points of `net` (each within 100 m of a car lane) with
/// positions standing for junctions (`--mapmatch.junctions`), through bare `sumo` and through
/// drmarl's places: those whose junctions differ (where SUMO's route starts and ends, against
/// where drmarl's pair does); then how many trips both drive and how many of those start or end
/// on another road of the right junctions (the fastest pair at free flow against SUMO's router).
fn junction_points_against_sumo(net: &Path, count: usize) -> (Vec<String>, usize, usize) {
    use networks::places::{Place, Places};
    let text = networks::net_file::read_text(net).unwrap();
    let lanes = networks::geo::LaneMap::parse(&text).unwrap();
    let ends: std::collections::HashMap<String, (String, String)> = networks::net_file::NetFile::parse(&text, net)
        .unwrap()
        .edges
        .into_iter()
        .map(|e| (e.id, (e.from, e.to)))
        .collect();
    let junctions = |(first, last): &(String, String)| (ends[first].0.clone(), ends[last].1.clone());
    let mut state: u64 = 11;
    let mut uniform = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let [x0, y0, x1, y1] = lanes.bounds();
    let mut point = || loop {
        let xy = [x0 + (x1 - x0) * uniform(), y0 + (y1 - y0) * uniform()];
        if lanes.nearest_edge(xy, networks::geo::MAP_MATCH_M).is_some() {
            return format!("{:.2},{:.2}", xy[0], xy[1]);
        }
    };
    let mut places = Places::of_network(net);
    places.set_map_match_junctions(true);
    let (mut trips, mut ours) = (String::from("<routes>\n"), Vec::new());
    for n in 0..count {
        let (a, b) = (point(), point());
        trips += &format!("  <trip id=\"p{n}\" depart=\"{n}\" fromXY=\"{a}\" toXY=\"{b}\"/>\n");
        ours.push(places.resolve(&Place::Position(a), &Place::Position(b)).unwrap());
    }
    trips += "</routes>\n";
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("points.trips.xml"), &trips).unwrap();
    let netarg = net.display().to_string();
    let args = ["-n", &netarg, "-r", "points.trips.xml", "--mapmatch.junctions", "--vehroute-output", "vr.xml"];
    sumo_tool("sumo", dir.path(), &[&args[..], &["--ignore-route-errors", "--no-step-log", "--no-warnings"]].concat());
    let sumo = sumo_route_ends(&dir.path().join("vr.xml"));
    let mut differ = Vec::new();
    let (mut dropped, mut driven, mut other_roads) = (0, 0, 0);
    for (n, pair) in ours.iter().enumerate() {
        if let (Some(p), Some(route)) = (pair, sumo.get(&format!("p{n}"))) {
            driven += 1;
            other_roads += (p != route) as usize;
        }
        match (pair.as_ref().map(junctions), sumo.get(&format!("p{n}")).map(junctions)) {
            (mine, theirs) if mine == theirs => {}
            // As for edges, SUMO drops a trip whose point it puts inside a junction whose lane
            // leads onto a road cars may not use; drmarl leaves such lanes out.
            (Some(_), None) => dropped += 1,
            (mine, theirs) => differ.push(format!("{}: p{n}: ours {mine:?}, sumo {theirs:?}", net.display())),
        }
    }
    assert!(dropped * 10 <= count, "sumo dropped {dropped} of {count} trips drmarl drives in {}", net.display());
    (differ, driven, other_roads)
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data, absent when the tests were built")]
fn positions_mapped_to_junctions_start_and_end_where_sumo_puts_them() {
    // With --mapmatch.junctions a point stands for the nearer end of the edge it maps to, or the
    // other end when no road for cars leaves (for an origin) or enters (a destination) it.
    let game = libsumo::sumo_home().join("tools/game");
    let nets = [
        integration_tests::shared_data("monaco/most.net.xml"),
        game.join("DRT/osm.net.xml"),
        game.join("bs3d/bs.net.xml"),
    ];
    let (mut differ, mut driven, mut other_roads) = (Vec::new(), 0, 0);
    for (net, count) in nets.iter().zip([200, 150, 150]) {
        let (d, n, o) = junction_points_against_sumo(net, count);
        differ.extend(d);
        driven += n;
        other_roads += o;
    }
    assert!(differ.is_empty(), "{} differ: {differ:?}", differ.len());
    // Between the same junctions, the road pair is the fastest at free flow counting the time
    // through each junction and SUMO's router penalties (1.5 s for a minor link, 5 s for a
    // turnaround): 13 of the 397 trips both drive start or end on another road than SUMO's
    // (whose vehicles each route with their own speed factor); 27 without the junctions' time.
    assert!(other_roads * 25 <= driven, "{other_roads} of {driven} trips take other roads than SUMO's");
}

/// Every light's state in each of the first `seconds` seconds of a SUMO given `args` (no
/// vehicles needed: the programs are static).
fn light_states(args: &[String], seconds: usize) -> Vec<Vec<String>> {
    let mut sim = libsumo::Simulation::load(args).unwrap();
    let ids = sim.tls_ids().unwrap();
    let mut out = Vec::new();
    for _ in 0..seconds {
        out.push(ids.iter().map(|i| sim.tls_state(i).unwrap()).collect());
        sim.step().unwrap();
    }
    sim.close().unwrap();
    out
}

#[test]
fn a_configuration_s_signal_programs_run_as_sumo_runs_them() {
    // SUMO's own scenarios whose signal plans live in additional files: a game's manual
    // program, a DLR signal plan with red-yellow, netconvert's plain .tll.xml. SUMO given the
    // configuration's program files runs the program loaded last at every light; so must the
    // environment's SUMO, second by second, and it shows other states without them.
    let game = libsumo::sumo_home().join("tools/game");
    for name in ["cross", "fkk_in", "fokr_bs_demo", "grid6", "square"] {
        let cfg = game.join(format!("{name}.sumocfg"));
        let scenario = host::scenario::load(&cfg.display().to_string(), None).unwrap();
        let programs = scenario.signal_programs.clone().unwrap_or_else(|| panic!("{name}: no programs added"));
        // SUMO's own loading of the files with programs (the others hold outputs, POIs, stops).
        let files: Vec<String> = networks::route_file::sumocfg_additional_files(&cfg)
            .unwrap()
            .into_iter()
            .filter(|f| std::fs::read_to_string(f).unwrap().contains("<tlLogic"))
            .map(|f| f.display().to_string())
            .collect();
        assert_eq!(files.len(), programs.sources.len(), "{name}");
        let mut own = host::env::quiet_args(&scenario.net_file);
        own.extend(["-a".into(), files.join(",")]);
        let expected = light_states(&own, 300);
        let got = light_states(&host::env::scenario_args(&scenario, &[]), 300);
        let first_difference = |a: &[Vec<String>]| (0..300).find(|&t| a[t] != expected[t]);
        if let Some(t) = first_difference(&got) {
            panic!("{name}: at t = {t} s the lights show {:?}, in SUMO {:?}", got[t], expected[t]);
        }
        let without = light_states(&host::env::quiet_args(&scenario.net_file), 300);
        assert!(first_difference(&without).is_some(), "{name}: its added programs change what its lights show");
    }
    // cross: the manual program's protected turns are greens the network's program lacks.
    let cross = host::scenario::load(&game.join("cross.sumocfg").display().to_string(), None).unwrap();
    let phases = &cross.signals[0].phases;
    assert!(phases.contains(&"rrrGGrrrrGGr".to_string()) && phases.contains(&"GGgrrrGGgrrr".to_string()), "{phases:?}");
    // fokr_bs_demo: the plan's red-yellow states announce a green; no action holds one.
    let fokr = host::scenario::load(&game.join("fokr_bs_demo.sumocfg").display().to_string(), None).unwrap();
    let s = &fokr.signals[0];
    let on_car_links = |p: &String| -> String {
        p.char_indices().filter(|(i, _)| !s.idle_links.contains(i)).map(|(_, c)| c).collect()
    };
    assert!(s.phases.iter().map(on_car_links).all(|p| !p.contains('u')), "{:?}", s.phases);
    assert!(s.phases.iter().any(|p| p.contains('u')), "red-yellow on a bike lane changes no car's green");
}

#[test]
fn under_the_network_programs_an_agent_runs_its_configuration_s_program() {
    // The `network-program` baseline: an agent's light left to SUMO runs the program the
    // configuration adds (cross: a manual plan; fokr_bs_demo: a DLR plan with red-yellow), as
    // bare SUMO given the same files runs it, and not what the actions would set.
    let game = libsumo::sumo_home().join("tools/game");
    for name in ["cross", "fokr_bs_demo"] {
        let scenario = host::scenario::load(&game.join(format!("{name}.sumocfg")).display().to_string(), None).unwrap();
        let expected = light_states(&host::env::scenario_args(&scenario, &[]), 301);
        let mut env = host::env::TrafficEnv::new(scenario).unwrap();
        let id = env.spec().agents[0].id.to_string();
        let column = libsumo::Simulation::load(&host::env::scenario_args(env.scenario(), &[]))
            .and_then(|s| {
                let ids = s.tls_ids()?;
                s.close()?;
                Ok(ids.iter().position(|i| *i == id).unwrap())
            })
            .unwrap();
        env.trace_signal(Some(0));
        let last = env.spec().agents[0].phases.len() as u32 - 1;
        let mut trace = |signals| {
            env.set_signal_control(signals);
            env.reset(3).unwrap();
            for _ in 0..60 {
                env.step(&[last]).unwrap();
            }
            env.signal_trace().to_vec()
        };
        let run = trace(host::env::SignalControl::Programs);
        let own: Vec<String> = expected[1..].iter().map(|states| states[column].clone()).collect();
        if let Some(t) = (0..300).find(|&t| run[t] != own[t]) {
            panic!("{name}: at t = {} s {id} shows {}, in SUMO {}", t + 1, run[t], own[t]);
        }
        assert_ne!(trace(host::env::SignalControl::Actions), own, "{name}: the actions set other states");
    }
}

#[test]
fn under_the_network_programs_an_actuated_plan_answers_the_traffic() {
    // netconvert's actuated programs extend a green while their detectors see cars and end it
    // when the gap is long: left to SUMO, a light shows other states with traffic than on an
    // empty network, where a static plan would show the same.
    let dir = tempfile::tempdir().unwrap();
    let net = integration_tests::signalised_grid3(dir.path());
    let actuated = dir.path().join("actuated.net.xml");
    sumo_tool(
        "netconvert",
        dir.path(),
        &[
            "-s",
            &net.display().to_string(),
            "--tls.default-type",
            "actuated",
            "--tls.rebuild",
            "true",
            "-o",
            "actuated.net.xml",
        ],
    );
    assert!(std::fs::read_to_string(&actuated).unwrap().contains(r#"type="actuated""#));
    // The centre light's states in the first 600 s, on an empty network and with group 11.
    let traces = |net: &Path| {
        let scenario = host::scenario::load(&net.display().to_string(), None).unwrap();
        let mut env = host::env::TrafficEnv::new(scenario).unwrap();
        env.set_signal_control(host::env::SignalControl::Programs);
        let centre = (0..env.spec().agents.len()).max_by_key(|&a| env.spec().agents[a].in_lanes.len()).unwrap();
        env.trace_signal(Some(centre));
        let zeros = vec![0u32; env.spec().agents.len()];
        let mut trace = |demand: Option<usize>| {
            env.reset(1).unwrap();
            if let Some(k) = demand {
                env.insert_window(&host::demand::WindowDemand::Group(k), 3).unwrap();
            }
            for _ in 0..120 {
                env.step(&zeros).unwrap();
            }
            env.signal_trace().to_vec()
        };
        (trace(None), trace(Some(10)))
    };
    let (empty, busy) = traces(&actuated);
    assert_ne!(empty, busy, "the actuated plan reacts to the cars");
    let states = |t: &[String]| t.iter().collect::<std::collections::BTreeSet<_>>().len();
    assert!(states(&busy) >= 3, "it runs its phases and yellows: {busy:?}");
    let (empty, busy) = traces(&net);
    assert_eq!(empty, busy, "the static plan runs on the clock alone");
    // `host networks` says which kind of plan the baseline runs.
    for (file, kind) in [(&actuated, "actuated"), (&net, "static")] {
        let (code, stdout, stderr) = run_host(&["networks", &file.display().to_string()]);
        assert_eq!(code, 0, "{stderr}");
        assert!(stdout.contains(&format!("(what `network-program` runs): 9 {kind}\n")), "{stdout}");
    }
}

#[test]
fn a_light_that_is_no_agent_runs_its_configuration_s_program_in_episodes_and_replays() {
    // W -> A -> M -> E with S -> A -> N: light A has two greens (an agent), M on the road east
    // has one (no agent). The configuration holds M at red; the cars east then never arrive
    // and queue back into A, and the replay of an episode (plain SUMO files) shows the same
    // queue, departures and arrivals each second.
    let dir = tempfile::tempdir().unwrap();
    let put = |f: &str, text: &str| std::fs::write(dir.path().join(f), text).unwrap();
    put(
        "l.nod.xml",
        r#"<nodes><node id="A" x="0" y="0" type="traffic_light"/><node id="M" x="200" y="0" type="traffic_light"/>
  <node id="W" x="-400" y="0"/><node id="E" x="400" y="0"/><node id="S" x="0" y="-300"/><node id="N" x="0" y="300"/></nodes>"#,
    );
    put(
        "l.edg.xml",
        r#"<edges><edge id="W2A" from="W" to="A" numLanes="1" speed="13.9"/><edge id="A2M" from="A" to="M" numLanes="1" speed="13.9"/>
  <edge id="M2E" from="M" to="E" numLanes="1" speed="13.9"/><edge id="S2A" from="S" to="A" numLanes="1" speed="13.9"/>
  <edge id="A2N" from="A" to="N" numLanes="1" speed="13.9"/></edges>"#,
    );
    sumo_tool(
        "netconvert",
        dir.path(),
        &[
            "-n",
            "l.nod.xml",
            "-e",
            "l.edg.xml",
            "-o",
            "line.net.xml",
            "--no-turnarounds",
            "true",
            "--no-warnings",
            "true",
        ],
    );
    put(
        "cars.rou.xml",
        r#"<routes><flow id="east" begin="0" end="600" vehsPerHour="600" from="W2A" to="M2E"/>
  <flow id="north" begin="0" end="600" vehsPerHour="300" from="S2A" to="A2N"/></routes>"#,
    );
    put(
        "hold.add.xml",
        r#"<additional><tlLogic id="M" type="static" programID="hold" offset="0"><phase duration="3600" state="r"/></tlLogic></additional>"#,
    );
    let cfg = |name: &str, additional: &str| {
        let text = format!(
            r#"<configuration><input><net-file value="line.net.xml"/><route-files value="cars.rou.xml"/>{additional}</input></configuration>"#
        );
        put(name, &text);
        dir.path().join(name).display().to_string()
    };
    let held = cfg("held.sumocfg", r#"<additional-files value="hold.add.xml"/>"#);
    let open = cfg("open.sumocfg", "");
    let (code, stdout, stderr) = run_host(&["networks", &held]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("1 signal program(s) of 1 light(s) added from") && stdout.contains("hold.add.xml"),
        "{stdout}"
    );
    assert!(stdout.contains("1 agents,") && stdout.contains("M ") && stdout.contains("not an agent"), "{stdout}");
    let mut outcome = Vec::new();
    for (name, net) in [("held", &held), ("open", &open)] {
        let out = dir.path().join(format!("replay-{name}"));
        let o = out.display().to_string();
        let args = ["replay", "--plugin", "fixed-time", "--network", net, "--group", name, "--budget", "smoke"];
        let (code, stdout, stderr) = run_host(&[&args[..], &["--out", &o]].concat());
        assert_eq!(code, 0, "{stderr}");
        assert!(stdout.contains("matches the episode in all 600 seconds"), "{name}: {stdout}");
        assert_eq!(out.join("programs.add.xml").exists(), name == "held", "{name}");
        let arrived: f64 = integration_tests::csv_column(&out.join("episode.csv"), "arrived").iter().sum();
        let queue = integration_tests::csv_column(&out.join("episode.csv"), "queue");
        outcome.push((arrived, queue.iter().sum::<f64>() / queue.len() as f64));
    }
    let ((held_arrived, held_queue), (open_arrived, open_queue)) = (outcome[0], outcome[1]);
    assert!(open_arrived > held_arrived + 30.0, "the cars east arrive only when M is not held: {outcome:?}");
    assert!(held_queue > open_queue + 3.0, "held at M, the cars east queue back into A: {outcome:?}");
}
