//! What each per-second read costs over stepping alone, on a network and route file:
//!
//!     cargo run --release -p libsumo --example read_costs -- NET.net.xml ROUTES.rou.xml [TLS.add.xml]
//!
//! Every variant loads the same files, steps 3600 s and adds one kind of read per second (the
//! controlled incoming lanes of every traffic light); the best of three runs is printed.
use libsumo::{Simulation, SumoError, WaitKind, ZoneReading};
use std::time::Instant;

const VARIANTS: [&str; 6] = [
    "step only",
    "+ lane halting",
    "+ mean speed, per vehicle",
    "+ mean speed, from lanes",
    "+ step counters",
    "+ zone read every 5 s",
];

fn run(args: &[String], level: usize) -> Result<f64, SumoError> {
    let t = Instant::now();
    let mut sim = Simulation::load(args)?;
    let mut lanes = Vec::new();
    for tls in sim.tls_ids()? {
        for link in sim.tls_links(&tls)? {
            if !link.from.is_empty() && !lanes.contains(&link.from) {
                lanes.push(link.from);
            }
        }
    }
    let set = sim.register_lanes(&lanes)?;
    let all = sim.lane_ids()?;
    let all_set = sim.register_lanes(&all)?;
    let mut halting = vec![0i32; lanes.len()];
    let zone = vec![50.0; lanes.len()];
    let mut reading = ZoneReading::with_len(lanes.len());
    let mut sink = 0.0;
    for second in 0..3600 {
        sim.step()?;
        if level >= 1 {
            sim.read_halting(&set, &mut halting)?;
            sink += f64::from(halting[0]);
        }
        // Level 2 reads the mean speed per vehicle; from level 3 on, from the lanes instead
        // (what the host does).
        if level == 2 {
            sink += sim.mean_vehicle_speed()?.0;
        }
        if level >= 3 {
            sink += sim.lane_speeds(&all_set)?.mean;
        }
        if level >= 4 {
            sink += f64::from(sim.step_counts()?.arrived);
        }
        if level >= 5 && second % 5 == 4 {
            sim.read_zone(&set, &zone, 0.1, WaitKind::Accumulated, &mut reading)?;
        }
    }
    sim.close()?;
    std::hint::black_box(sink);
    Ok(t.elapsed().as_secs_f64())
}

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    if argv.len() < 2 {
        eprintln!("usage: read_costs NET.net.xml ROUTES.rou.xml [TLS.add.xml]");
        std::process::exit(2);
    }
    let mut args: Vec<String> = vec!["-n".into(), argv[0].clone(), "-r".into(), argv[1].clone()];
    if let Some(a) = argv.get(2) {
        args.extend(["-a".into(), a.clone()]);
    }
    args.extend(
        ["--no-step-log", "true", "--no-warnings", "true", "--seed", "7", "--time-to-teleport", "600"]
            .map(String::from),
    );
    for (level, name) in VARIANTS.iter().enumerate() {
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            match run(&args, level) {
                Ok(t) => best = best.min(t),
                Err(e) => {
                    eprintln!("error: {e}");
                    std::process::exit(1);
                }
            }
        }
        println!("{name:24} {best:.3} s");
    }
}
