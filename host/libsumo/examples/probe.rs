use libsumo::*;
fn main() {
    let net = std::env::args().nth(1).unwrap();
    let mut sim = Simulation::load(&["-n", &net, "--no-step-log", "--device.tripinfo.probability", "1", "--tripinfo-output", "/dev/null"]).unwrap();
    sim.define_vehicle_type(&VehicleType { id: "t".into(), length: 5.0, accel: 5.0, decel: 10.0, speed_dev: None }).unwrap();
    let r = sim.find_route("np1_nt1", "nt25_np11", "t").unwrap();
    println!("route {:?}", r);
    println!("bad route: {:?}", sim.find_route("np1_nt1", "nt1_np1", "t"));
    println!("missing edge: {:?}", sim.find_route("np1_nt1", "zzz", "t"));
    sim.add_route("r", &r).unwrap();
    for i in 0..30 { sim.add_vehicle(&format!("v{i}"), "r", "t", 1.0 + (i as f64) * 0.1, Some(1.0)).unwrap(); }
    sim.add_vehicle("future", "r", "t", 500.0, None).unwrap();
    for _ in 0..5 { sim.step().unwrap(); let c = sim.step_counts().unwrap(); println!("t={} {:?} pend={:?}", sim.time().unwrap(), c, sim.pending_ids().unwrap().len()); }
    sim.step_until(400.0).unwrap();
    for k in ["count","duration","timeLoss","waitingTime","departDelay","totalTravelTime","totalDepartDelay","routeLength","speed"] {
        println!("{k}: {:?}", sim.parameter("", &format!("device.tripinfo.vehicleTripStatistics.{k}")));
    }
    println!("speedfactor default {:?}", sim.vehicle_speed_factor("future"));
}
