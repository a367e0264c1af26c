//! The binding against real SUMO. libsumo holds one simulation per process, so these tests must
//! not share a process concurrently: each takes `SERIAL` (and nextest runs each in its own process).
use libsumo::{Simulation, SumoError, VehicleType, WaitKind, ZoneReading};
use std::path::PathBuf;
use std::process::Command;
use std::sync::Mutex;

static SERIAL: Mutex<()> = Mutex::new(());

/// A 3x3 grid with traffic lights, made by netgenerate into a temporary folder.
fn small_net(dir: &tempfile::TempDir) -> PathBuf {
    let net = dir.path().join("grid.net.xml");
    let status = Command::new(libsumo::sumo_binary("netgenerate"))
        .args([
            "--grid",
            "--grid.number=3",
            "--grid.length=200",
            "--grid.attach-length=100",
            "--default.lanenumber=2",
            "--tls.guess",
        ])
        .arg("-o")
        .arg(&net)
        .status()
        .expect("netgenerate runs");
    assert!(status.success());
    net
}

fn args(net: &std::path::Path) -> Vec<String> {
    vec!["-n".into(), net.display().to_string(), "--no-step-log".into(), "--no-warnings".into()]
}

fn lock() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn second_load_while_live_is_refused_and_reload_after_close_works() {
    let _g = lock();
    let dir = tempfile::tempdir().unwrap();
    let net = small_net(&dir);
    let mut sim = Simulation::load(&args(&net)).unwrap();
    sim.step().unwrap();
    assert_eq!(sim.time().unwrap(), 1.0);
    assert_eq!(Simulation::load(&args(&net)).unwrap_err(), SumoError::AlreadyLoaded);
    // The refused load must not have replaced the running simulation.
    assert_eq!(sim.time().unwrap(), 1.0);
    sim.close().unwrap();
    let sim = Simulation::load(&args(&net)).unwrap();
    assert_eq!(sim.time().unwrap(), 0.0);
}

#[test]
fn sumo_exceptions_become_errors_with_sumos_message() {
    let _g = lock();
    let dir = tempfile::tempdir().unwrap();
    let net = small_net(&dir);
    let mut sim = Simulation::load(&args(&net)).unwrap();
    match sim.set_tls_state("nope", "GGGG") {
        Err(SumoError::Sumo(msg)) => assert!(msg.contains("'nope' is not known"), "{msg}"),
        other => panic!("expected a SUMO error, got {other:?}"),
    }
    assert!(!sim.tls_ids().unwrap().is_empty());
    assert!(matches!(sim.lane_length("no_such_lane"), Err(SumoError::Sumo(_))));
    // The simulation survives errors.
    sim.step().unwrap();
}

#[test]
fn failed_load_releases_the_guard() {
    let _g = lock();
    let err = Simulation::load(&["-n", "/definitely/missing.net.xml"]).unwrap_err();
    assert!(matches!(err, SumoError::Sumo(_)), "{err:?}");
    let dir = tempfile::tempdir().unwrap();
    let net = small_net(&dir);
    let sim = Simulation::load(&args(&net)).unwrap();
    assert!(sim.is_loaded().unwrap());
}

#[test]
fn vehicles_routes_and_lane_reads() {
    let _g = lock();
    let dir = tempfile::tempdir().unwrap();
    let net = small_net(&dir);
    let mut sim = Simulation::load(&args(&net)).unwrap();
    sim.define_vehicle_type(&VehicleType {
        id: "t1".into(),
        length: 5.0,
        accel: 5.0,
        decel: 10.0,
        speed_dev: Some(0.0),
    })
    .unwrap();
    // netgenerate names fringe edges like "left0A0"; find one that leaves and one that enters.
    let lanes = sim.lane_ids().unwrap();
    let edges: Vec<String> = lanes.iter().filter(|l| !l.starts_with(':')).map(|l| sim.lane_edge(l).unwrap()).collect();
    let from = edges.iter().find(|e| e.starts_with("left")).unwrap().clone();
    let to = edges.iter().find(|e| e.ends_with("right0") || e.contains("right")).unwrap().clone();
    let route = sim.find_route(&from, &to, "t1").unwrap();
    assert!(route.len() >= 2, "{route:?}");
    sim.add_route("r0", &route).unwrap();
    sim.add_vehicle("v0", "r0", "t1", 2.0, Some(1.0)).unwrap();
    // A duplicate id is a SUMO error, not a crash.
    assert!(matches!(sim.add_vehicle("v0", "r0", "t1", 3.0, None), Err(SumoError::Sumo(_))));
    sim.step_until(3.0).unwrap();
    assert_eq!(sim.vehicle_ids().unwrap(), vec!["v0".to_string()]);
    let lane = format!("{from}_0");
    let set = sim.register_lanes(std::slice::from_ref(&lane)).unwrap();
    let length = sim.lane_length(&lane).unwrap();
    let mut zone = ZoneReading::with_len(1);
    sim.read_zone(&set, &[length], 0.1, WaitKind::SinceLastMove, &mut zone).unwrap();
    assert_eq!(zone.count, vec![1.0]);
    // A zone of 0 m at the stop line holds no vehicle that just departed at its start.
    sim.read_zone(&set, &[0.0], 0.1, WaitKind::SinceLastMove, &mut zone).unwrap();
    assert_eq!(zone.count, vec![0.0]);
    assert!(sim.register_lanes(&["nope_0"]).is_err());
    let (mean, n) = sim.mean_vehicle_speed().unwrap();
    assert_eq!(n, 1);
    assert!((mean - sim.vehicle_speed("v0").unwrap()).abs() < 1e-9);
}

#[test]
fn lane_sets_from_a_closed_simulation_are_rejected() {
    let _g = lock();
    let dir = tempfile::tempdir().unwrap();
    let net = small_net(&dir);
    let mut sim = Simulation::load(&args(&net)).unwrap();
    let lane = sim.lane_ids().unwrap().into_iter().find(|l| !l.starts_with(':')).unwrap();
    let set = sim.register_lanes(&[lane]).unwrap();
    sim.close().unwrap();
    let sim = Simulation::load(&args(&net)).unwrap();
    let mut out = [0i32; 1];
    assert_eq!(sim.read_halting(&set, &mut out).unwrap_err(), SumoError::StaleLaneSet);
}
