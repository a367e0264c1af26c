//! Cost of each per-second read over plain stepping: `overhead NET ROUTES LANES_FILE`.
use libsumo::*;
use std::time::Instant;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let lanes: Vec<String> = std::fs::read_to_string(&a[3]).unwrap().lines().map(String::from).collect();
    for variant in ["step", "+halting", "+speed", "+lanespeed"] {
        let mut best = f64::MAX;
        for _ in 0..3 {
            let t = Instant::now();
            let mut sim = Simulation::load(&["-n", &a[1], "-r", &a[2], "--no-step-log", "true", "--no-warnings", "true", "--seed", "7", "--time-to-teleport", "600"]).unwrap();
            let set = sim.register_lanes(&lanes).unwrap();
            let mut h = vec![0i32; lanes.len()];
            let zone = vec![50.0; lanes.len()];
            let mut z = ZoneReading::with_len(lanes.len());
            let mut acc = 0.0;
            let all: Vec<String> = sim.lane_ids().unwrap();
            let mut maxdiff: f64 = 0.0;
            for s in 0..3600 {
                sim.step().unwrap();
                if variant != "step" { sim.read_halting(&set, &mut h).unwrap(); acc += h[0] as f64; }
                if matches!(variant, "+speed" | "+counts" | "+zone") { acc += sim.mean_vehicle_speed().unwrap().0; }
                if variant == "+lanespeed" {
                    let (mut sum, mut n) = (0.0, 0.0);
                    for l in &all { let c = sim.lane_vehicle_count(l).unwrap() as f64; if c > 0.0 { sum += sim.lane_mean_speed(l).unwrap() * c; n += c; } }
                    let v = if n > 0.0 { sum / n } else { 0.0 };
                    if s % 100 == 0 { let (m, _) = sim.mean_vehicle_speed().unwrap(); maxdiff = maxdiff.max((m - v).abs()); }
                    acc += v;
                }
                if matches!(variant, "+counts" | "+zone") { acc += sim.step_counts().unwrap().arrived as f64; acc += sim.time().unwrap(); }
                if variant == "+zone" && s % 5 == 4 { sim.read_zone(&set, &zone, 0.1, WaitKind::Accumulated, &mut z).unwrap(); }
            }
            if variant == "+lanespeed" { println!("lanes {} max diff {maxdiff}", all.len()); }
            sim.close().unwrap();
            best = best.min(t.elapsed().as_secs_f64());
            std::hint::black_box(acc);
        }
        println!("{variant:10} {best:.3} s");
    }
}
