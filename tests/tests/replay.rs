//! `host replay`: the files it writes reproduce the evaluation episode in bare `sumo`, and its
//! video shows the network.
use integration_tests::{csv_column, random_signalised_net, run_host};
use std::path::Path;

/// Values of attribute `attr` of every `<step>` in a SUMO summary output.
fn summary_column(path: &Path, attr: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut out = Vec::new();
    let mut reader = quick_xml::Reader::from_str(&text);
    loop {
        match reader.read_event().unwrap() {
            quick_xml::events::Event::Empty(e) | quick_xml::events::Event::Start(e) if e.name().as_ref() == b"step" => {
                let v = e.try_get_attribute(attr).unwrap().unwrap_or_else(|| panic!("step without {attr}"));
                out.push(v.unescape_value().unwrap().parse::<f64>().unwrap());
            }
            quick_xml::events::Event::Eof => break,
            _ => {}
        }
    }
    out
}

/// Per timestep of a SUMO raw dump (`--netstate-dump`), the vehicles slower than 0.1 m/s on
/// `lanes`: SUMO's halting count, the host's queue.
fn halting_on(path: &Path, lanes: &[&str]) -> Vec<f64> {
    use quick_xml::events::Event;
    let text = std::fs::read_to_string(path).unwrap();
    let mut reader = quick_xml::Reader::from_str(&text);
    let (mut out, mut lane_counts) = (Vec::new(), false);
    loop {
        match reader.read_event().unwrap() {
            Event::Start(e) if e.name().as_ref() == b"timestep" => out.push(0.0),
            Event::Empty(e) if e.name().as_ref() == b"timestep" => out.push(0.0),
            Event::Start(e) if e.name().as_ref() == b"lane" => {
                let id = e.try_get_attribute("id").unwrap().unwrap().unescape_value().unwrap().into_owned();
                lane_counts = lanes.contains(&id.as_str());
            }
            Event::Empty(e) if e.name().as_ref() == b"vehicle" && lane_counts => {
                let v =
                    e.try_get_attribute("speed").unwrap().unwrap().unescape_value().unwrap().parse::<f64>().unwrap();
                if v < 0.1 {
                    *out.last_mut().unwrap() += 1.0;
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    out
}

#[test]
fn a_replay_reproduces_the_evaluation_episode_in_bare_sumo() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).display().to_string();
    // The evaluation the replay must agree with: group 4 of max-pressure, one 600 s rollout.
    let (code, _, stderr) = run_host(&[
        "eval",
        "--plugin",
        "max-pressure",
        "--budget",
        "smoke",
        "--co2",
        "--workers",
        "1",
        "--out",
        &d("eval"),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("eval/report.json")).unwrap()).unwrap();
    let groups = report["controllers"][0]["groups"].as_array().unwrap();
    let g4 = &groups[3];

    // Per intersection: on the grid every incoming lane belongs to one agent, so the agents'
    // queues add up to the network queue, and intersections.csv has a row per agent and group.
    let per_agent: f64 = g4["agent_queue"].as_array().unwrap().iter().map(|q| q.as_f64().unwrap()).sum();
    assert!((per_agent - g4["queue"].as_f64().unwrap()).abs() < 1e-9, "{per_agent} vs {}", g4["queue"]);
    assert_eq!(report["agents"].as_array().unwrap().len(), 25);
    let rows = std::fs::read_to_string(dir.path().join("eval/intersections.csv")).unwrap().lines().count();
    assert_eq!(rows, 1 + 25 * 12);
    let md = std::fs::read_to_string(dir.path().join("eval/report.md")).unwrap();
    assert!(md.contains("The longest queues at single intersections"), "{md}");

    // By name, as a user copies it from the report.
    let name = g4["name"].as_str().unwrap();
    let (code, stdout, stderr) =
        run_host(&["replay", "--plugin", "max-pressure", "--group", name, "--budget", "smoke", "--out", &d("replay")]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("matches the episode in all 600 seconds"), "{stdout}");
    let r = dir.path().join("replay");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(r.join("replay.json")).unwrap()).unwrap();
    assert_eq!(info["group"], 4);
    let q = info["mean_queue"].as_f64().unwrap();
    let report_q = g4["queue"].as_f64().unwrap();
    assert!((q - report_q).abs() < 1e-9, "replay queue {q} vs report {report_q}");

    // Every agent's program covers the 600 s, and max-pressure changed phases.
    let signals = std::fs::read_to_string(r.join("signals.add.xml")).unwrap();
    let programs: Vec<&str> = signals.split("<tlLogic ").skip(1).collect();
    assert_eq!(programs.len(), 25, "one program per grid agent");
    for p in &programs {
        let total: u32 =
            p.split("duration=\"").skip(1).map(|s| s.split('"').next().unwrap().parse::<u32>().unwrap()).sum();
        assert_eq!(total, 600, "{p}");
    }
    assert!(programs.iter().any(|p| p.matches("<phase ").count() > 3), "max-pressure switches phases");

    // Bare sumo, in the folder, with nothing of drmarl: same vehicles in the network and halted
    // in every second as the host's episode.
    let sumo = libsumo::sumo_binary("sumo");
    let out = std::process::Command::new(&sumo)
        .args(["-c", "replay.sumocfg", "--summary-output", "summary.xml", "--netstate-dump", "raw.xml"])
        .args(["--emission-output", "emissions.xml"])
        // Speeds with six decimals: at the default two, 0.096 m/s reads 0.10 and is not halting.
        .args(["--precision", "6", "--no-warnings", "true"])
        .current_dir(&r)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let running = summary_column(&r.join("summary.xml"), "running");
    let halting = summary_column(&r.join("summary.xml"), "halting");
    let vehicles = csv_column(&r.join("episode.csv"), "vehicles");
    let halted = csv_column(&r.join("episode.csv"), "halted");
    assert_eq!(vehicles.len(), 600);
    assert!(vehicles.iter().sum::<f64>() > 1000.0, "traffic in the episode");
    // The summary's step t is written after the step from t to t + 1; episode.csv's t is the time
    // at the end of the step.
    assert_eq!(&running[..600], &vehicles[..], "vehicles per second");
    assert_eq!(&halting[..600], &halted[..], "halted vehicles per second");
    // The queue itself: halting vehicles on the incoming lanes of the agents.
    let lanes_text = std::fs::read_to_string(r.join("queue-lanes.txt")).unwrap();
    let lanes: Vec<&str> = lanes_text.lines().collect();
    assert!(lanes.len() >= 4 * 25, "every agent's incoming lanes");
    let queue = halting_on(&r.join("raw.xml"), &lanes);
    let host_queue = csv_column(&r.join("episode.csv"), "queue");
    assert_eq!(&queue[..600], &host_queue[..], "network queue per second");
    assert!(host_queue.iter().any(|q| *q > 10.0), "queues form in the episode");
    // The report's time spent (vehicles in the network or waiting to enter, every second) is
    // what SUMO's own summary says of the same episode.
    let waiting = summary_column(&r.join("summary.xml"), "waiting");
    let sumo_hours: f64 = running[..600].iter().zip(&waiting[..600]).map(|(a, b)| a + b).sum::<f64>() / 3600.0;
    let report_hours = g4["vehicle_hours"].as_f64().unwrap();
    assert!(sumo_hours > 1.0 && (sumo_hours - report_hours).abs() < 1e-9, "{sumo_hours} vs {report_hours}");
    // And its CO₂ is the sum of SUMO's per-vehicle emission output (mg per vehicle and second).
    let emissions = std::fs::read_to_string(r.join("emissions.xml")).unwrap();
    let sumo_kg: f64 =
        emissions.split(" CO2=\"").skip(1).map(|s| s.split('"').next().unwrap().parse::<f64>().unwrap()).sum::<f64>()
            * 1e-6;
    let report_kg = g4["co2_kg"].as_f64().unwrap();
    assert!(sumo_kg > 10.0 && (sumo_kg - report_kg).abs() < 1e-6 * sumo_kg, "{sumo_kg} kg vs {report_kg} kg");

    // An imported network (random, every junction signalised by a guess) replays
    // exactly too.
    let net = random_signalised_net(dir.path(), "rand.net.xml");
    let (code, stdout, stderr) = run_host(&[
        "replay",
        "--plugin",
        "max-pressure",
        "--network",
        &net.display().to_string(),
        "--group",
        "2",
        "--budget",
        "smoke",
        "--out",
        &d("imported"),
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("matches the episode in all 600 seconds"), "{stdout}");

    // Bad requests name what is wrong.
    let bad = d("bad");
    for (args, says) in [
        (vec!["--group", "13"], "out of range 1..=12"),
        (vec!["--group", "rush-hour"], "no demand group of that name"),
        (vec!["--group", "1", "--rollout", "2"], "--rollout 2"),
    ] {
        let mut a = vec!["replay", "--plugin", "max-pressure", "--budget", "smoke", "--out", &bad];
        a.extend(args);
        let (code, _, stderr) = run_host(&a);
        assert_eq!(code, 1, "{a:?}: {stderr}");
        assert!(stderr.contains(says), "{a:?}: {stderr}");
    }
    let (code, _, stderr) = run_host(&["replay", "--plugin", "ppo", "--group", "1", "--out", &bad]);
    assert_eq!(code, 1);
    assert!(stderr.contains("--checkpoint"), "{stderr}");
}

#[test]
fn a_replay_of_the_network_programs_holds_their_yellows_and_matches_the_episode() {
    // Under `network-program` SUMO runs the grid's own plan; the replay reads the states back
    // every second, so its programs hold the plan's 3 s yellows (drmarl's clearance is 2 s), and
    // bare SUMO replaying them matches the episode.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("replay").display().to_string();
    let (code, stdout, stderr) =
        run_host(&["replay", "--plugin", "network-program", "--group", "3", "--budget", "smoke", "--out", &out]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("matches the episode in all 600 seconds"), "{stdout}");
    let signals = std::fs::read_to_string(dir.path().join("replay/signals.add.xml")).unwrap();
    let nt13 = signals.split("<tlLogic ").find(|p| p.starts_with("id=\"nt13\"")).expect("nt13's program");
    assert!(nt13.contains(r#"<phase duration="3" state="yyyrrryyyrrr"/>"#), "{nt13}");
    assert!(nt13.contains(r#"<phase duration="30" state="rrrGrGrrrGrG"/>"#), "{nt13}");
}

/// Distinct colours and the share of pixels unlike the corner's (the background) in an RGB(A) PNG.
fn picture_stats(path: &Path) -> (usize, f64) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    assert!(channels >= 3, "colour frame");
    let px: Vec<&[u8]> = buf[..info.buffer_size()].chunks(channels).map(|c| &c[..3]).collect();
    let background = px[0];
    let mut colours: Vec<&[u8]> = px.clone();
    colours.sort();
    colours.dedup();
    let other = px.iter().filter(|p| **p != background).count();
    (colours.len(), other as f64 / px.len() as f64)
}

#[test]
fn a_replay_video_shows_the_network() {
    let have = |tool: &str| {
        std::process::Command::new("sh").args(["-c", &format!("command -v {tool}")]).output().unwrap().status.success()
    };
    if !(have("xvfb-run") && have("ffmpeg")) {
        assert!(std::env::var_os("CI").is_none(), "CI must have xvfb-run and ffmpeg (scripts/setup.sh --video)");
        eprintln!("skipped: no xvfb-run or ffmpeg here (scripts/setup.sh --video installs them)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path().join("replay");
    let video = dir.path().join("fixed.mp4");
    let (code, stdout, stderr) = run_host(&[
        "replay",
        "--plugin",
        "fixed-time",
        "--group",
        "1",
        "--budget",
        "smoke",
        "--out",
        &r.display().to_string(),
        "--video",
        &video.display().to_string(),
        "--video-step",
        "60",
        "--keep-frames",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("video written"), "{stdout}");
    let frames: Vec<_> = std::fs::read_dir(r.join("frames")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(frames.len(), 10, "one frame a minute for 600 s");
    let bytes = std::fs::read(&video).unwrap();
    assert!(bytes.len() > 1000 && &bytes[4..8] == b"ftyp", "an MP4 file");
    // The last frame shows a network with traffic, not an empty or black window.
    let (colours, drawn) = picture_stats(&r.join("frames/000009.png"));
    assert!(colours > 50, "{colours} colours");
    assert!(drawn > 0.02, "{drawn} of the pixels differ from the background");
}
