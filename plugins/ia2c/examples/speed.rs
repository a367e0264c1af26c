//! Time of the plugin alone on a grid-shaped spec (no SUMO): `cargo run --release -p ia2c --example speed`.
use plugin_api::{features, testing, ActMode, Controller};
use std::time::Instant;

fn main() {
    // 25 agents, 6 lanes, 12 links, 5 actions; neighbours as on the 5x5 grid.
    let phases = ["GGgrrrGGgrrr", "rrrGrGrrrGrG", "rrrGGrrrrGGr", "rrrGGGrrrrrr", "rrrrrrrrrGGG"];
    let links = [(0, 0), (0, 1), (0, 2), (1, 3), (1, 0), (2, 1), (3, 2), (3, 3), (3, 0), (4, 1), (4, 2), (5, 3)];
    let mut agents = Vec::new();
    for r in 0..5i32 {
        for c in 0..5i32 {
            let mut a = testing::agent(&format!("nt{}", 5 * r + c + 1), &phases, &links);
            let mut n = Vec::new();
            for (dr, dc) in [(1, 0), (0, 1), (-1, 0), (0, -1)] {
                let (rr, cc) = (r + dr, c + dc);
                if (0..5).contains(&rr) && (0..5).contains(&cc) {
                    n.push((5 * rr + cc) as u32);
                }
            }
            a.neighbours = n.into();
            agents.push(a);
        }
    }
    let spec = testing::spec(
        agents,
        &[features::WAVE, features::WAIT, features::VEHICLES, features::QUEUE, features::LANE_QUEUE],
    );
    let mut obs = testing::observation(&spec);
    for (i, x) in obs.lanes.iter_mut().enumerate() {
        *x = (i % 7) as f32 * 0.1;
    }
    let config = std::env::args().nth(1).unwrap_or_default();
    let mut c = ia2c::create(&spec, &config, 1).expect("create");
    c.start_episode(1).expect("start");
    let rewards = vec![-1.0f32; 25];
    let (mut act, mut upd) = (0.0, 0.0);
    for _ in 0..3 {
        let t = Instant::now();
        for _ in 0..120 {
            c.act(&obs, ActMode::Train).expect("act");
            c.observe(&rewards, &obs, false).expect("observe");
        }
        act += t.elapsed().as_secs_f64();
        let t = Instant::now();
        c.end_window().expect("update");
        upd += t.elapsed().as_secs_f64();
    }
    println!(
        "per decision: {:.0} us; per window update: {:.1} ms; per 6600 s episode: {:.2} s",
        act / 360.0 * 1e6,
        upd / 3.0 * 1e3,
        (act / 3.0 + upd / 3.0) * 11.0
    );
}
