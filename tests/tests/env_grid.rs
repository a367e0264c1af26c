//! The environment on the real 5x5 grid in SUMO: its spec, the clearance rule as SUMO shows it,
//! observations and rewards recomputed from raw SUMO reads, per-second metrics, determinism.
use host::demand::sample_window;
use host::env::{SignalControl, TrafficEnv, WINDOW_S};
use networks::grid5x5::PHASES;
use plugin_api::features;

fn grid_env() -> TrafficEnv {
    let scenario = host::scenario::load("grid5x5", None).expect("grid builds");
    TrafficEnv::new(scenario).expect("environment")
}

fn agent(env: &TrafficEnv, id: &str) -> usize {
    env.spec().agents.iter().position(|a| a.id.as_str() == id).expect("agent exists")
}

#[test]
fn spec_lists_25_agents_with_the_papers_lanes_phases_and_neighbours() {
    let env = grid_env();
    let spec = env.spec();
    let ids: Vec<&str> = spec.agents.iter().map(|a| a.id.as_str()).collect();
    assert_eq!(ids, (1..=25).map(|i| format!("nt{i}")).collect::<Vec<_>>());
    let nt13 = &spec.agents[agent(&env, "nt13")];
    let lanes: Vec<&str> = nt13.in_lanes.iter().map(|l| l.as_str()).collect();
    assert_eq!(lanes, ["nt18_nt13_0", "nt14_nt13_0", "nt14_nt13_1", "nt8_nt13_0", "nt12_nt13_0", "nt12_nt13_1"]);
    assert_eq!(nt13.phases.iter().map(|p| p.as_str()).collect::<Vec<_>>(), PHASES);
    let names: Vec<&str> = nt13.neighbours.iter().map(|&n| spec.agents[n as usize].id.as_str()).collect();
    assert_eq!(names, ["nt18", "nt14", "nt8", "nt12"]);
    // Link 5 (E1 left) starts on E lane 1 and ends on the south exit.
    let l5 = nt13.links[5];
    assert_eq!(nt13.in_lanes[l5.in_lane as usize].as_str(), "nt14_nt13_1");
    assert_eq!(nt13.out_lanes[l5.out_lane as usize].as_str(), "nt13_nt8_0");
    assert!(spec.agents.iter().all(|a| a.in_lanes.len() == 6 && a.links.len() == 12 && a.phases.len() == 5));
    // A 5x5 lattice has 2 * 5 * 4 = 40 undirected edges.
    assert_eq!(spec.graph.len(), 40);
    assert_eq!(spec.n_groups, 11);
    assert_eq!(
        spec.lane_features.iter().map(|f| f.as_str()).collect::<Vec<_>>(),
        ["wave", "wait", "vehicles", "queue", "lane_queue"]
    );
    assert!(env.unroutable_pairs().is_empty());
}

#[test]
fn sumo_shows_two_seconds_of_clearance_then_the_new_green() {
    let mut env = grid_env();
    let a = agent(&env, "nt13");
    env.trace_signal(Some(a));
    env.reset(1).unwrap();
    let mut actions = vec![0u32; 25];
    env.step(&actions).unwrap();
    actions[a] = 1;
    env.step(&actions).unwrap();
    env.step(&actions).unwrap();
    let trace = env.signal_trace();
    assert_eq!(trace.len(), 15);
    // Unchanged phase 0: green all 5 s.
    assert!(trace[..5].iter().all(|s| s == PHASES[0]), "{trace:?}");
    // 0 -> 1: N/S movements yellow for 2 s, the new greens wait red, then phase 1 for 3 s.
    assert_eq!(&trace[5..7], ["yyyrrryyyrrr", "yyyrrryyyrrr"]);
    assert!(trace[7..15].iter().all(|s| s == PHASES[1]), "{trace:?}");
    env.finish().unwrap();
}

/// Light `id`'s program in the network file, as (state, seconds) in order.
fn net_program(env: &TrafficEnv, id: &str) -> Vec<(String, u32)> {
    let text = std::fs::read_to_string(&env.scenario().net_file).unwrap();
    let from = text.find(&format!("<tlLogic id=\"{id}\"")).expect("the light has a program");
    let logic = &text[from..from + text[from..].find("</tlLogic>").unwrap()];
    let attr = |phase: &str, name: &str| -> String {
        let at = phase.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
        phase[at..at + phase[at..].find('"').unwrap()].to_string()
    };
    assert!(logic.contains("type=\"static\"") && logic.contains("offset=\"0\""), "{logic}");
    logic.split("<phase ").skip(1).map(|p| (attr(p, "state"), attr(p, "duration").parse().unwrap())).collect()
}

#[test]
fn under_the_network_programs_each_light_runs_its_own_plan_whatever_the_actions() {
    // The static plan netconvert wrote into the grid (30 s greens, 3 s yellows): under
    // SignalControl::Programs the host sets no state, so SUMO shows that plan second by second
    // while every action asks for phase 1 (which the host would otherwise hold from 2 s on).
    let mut env = grid_env();
    let a = agent(&env, "nt13");
    let program = net_program(&env, "nt13");
    let cycle: u32 = program.iter().map(|p| p.1).sum();
    let state_at = |t: u32| -> &str {
        let mut k = t % cycle;
        for (state, d) in &program {
            if k < *d {
                return state;
            }
            k -= d;
        }
        unreachable!()
    };
    env.trace_signal(Some(a));
    env.set_signal_control(SignalControl::Programs);
    env.reset(1).unwrap();
    env.insert_window(&host::demand::WindowDemand::Group(2), 5).unwrap();
    let ones = vec![1u32; 25];
    for _ in 0..48 {
        env.step(&ones).unwrap();
    }
    // Trace entry t is the state of second t (from t to t + 1): SUMO switches a program's
    // light at the start of a step.
    let expected: Vec<&str> = (0..240).map(state_at).collect();
    assert_eq!(env.signal_trace(), expected.as_slice());
    assert!(expected.contains(&"yyyrrryyyrrr") && expected.iter().any(|s| *s == PHASES[1]), "two cycles and more");
    assert!(env.seconds().last().unwrap().vehicles > 0, "the traffic runs as in any episode");
    assert!(env.step(&[9; 25]).is_err(), "actions are still checked");
    env.finish().unwrap();
    // Back under the actions, the same steps hold phase 1.
    env.set_signal_control(SignalControl::Actions);
    env.reset(1).unwrap();
    for _ in 0..4 {
        env.step(&ones).unwrap();
    }
    assert!(env.signal_trace()[2..].iter().all(|s| s == PHASES[1]), "{:?}", env.signal_trace());
}

#[test]
fn observations_and_rewards_match_raw_sumo_reads() {
    let mut env = grid_env();
    let obs0 = env.reset(3).unwrap();
    assert!(obs0.lanes.iter().all(|&x| x == 0.0), "the network starts empty");
    let rates = env.demand().rates[2].clone(); // W_to_E: busy streets
    let vehicles = sample_window(&rates, 0.0, WINDOW_S, 11);
    env.insert(&vehicles).unwrap();
    let spec = env.spec().clone();
    let f = |name| spec.feature(name).unwrap();
    let (wave, wait, veh, queue, lane_queue) =
        (f(features::WAVE), f(features::WAIT), f(features::VEHICLES), f(features::QUEUE), f(features::LANE_QUEUE));
    let mut checked_wait = 0;
    for step in 0..60 {
        // A fixed cycle so queues build up and clear.
        let actions: Vec<u32> = (0..25).map(|a| ((step / 6 + a) % 5) as u32).collect();
        let out = env.step(&actions).unwrap();
        let obs = &out.observation;
        let sim = env.simulation().unwrap();
        let mut network_queue = 0;
        for a in 0..25 {
            let mut expected_reward = 0.0f64;
            for (l, (lane, zone)) in env.agent_lanes(a).iter().zip(env.agent_zones(a)).enumerate() {
                let length = sim.lane_length(lane).unwrap();
                let (mut n, mut h, mut lead, mut w) = (0, 0, -1.0, 0.0);
                for v in sim.lane_vehicle_ids(lane).unwrap() {
                    let pos = sim.vehicle_lane_position(&v).unwrap();
                    if pos < length - zone {
                        continue;
                    }
                    n += 1;
                    if sim.vehicle_speed(&v).unwrap() < 0.1 {
                        h += 1;
                    }
                    if pos > lead {
                        lead = pos;
                        w = sim.vehicle_accumulated_waiting_time(&v).unwrap();
                    }
                }
                assert_eq!(obs.lane(a, l, veh), n as f32, "vehicles on {lane}");
                assert_eq!(obs.lane(a, l, queue), h as f32, "queue on {lane}");
                assert_eq!(obs.lane(a, l, wave), (n as f32 / 5.0).min(2.0), "wave on {lane}");
                let expected_wait = (w / 100.0).clamp(0.0, 2.0) as f32;
                assert!((obs.lane(a, l, wait) - expected_wait).abs() < 1e-6, "wait on {lane}");
                if w > 0.0 {
                    checked_wait += 1;
                }
                let whole = sim.lane_halting_count(lane).unwrap();
                assert_eq!(obs.lane(a, l, lane_queue), whole as f32, "lane queue on {lane}");
                network_queue += whole;
                expected_reward -= f64::from(h) + 0.2 * w;
            }
            assert!(
                (f64::from(out.rewards[a]) - expected_reward).abs() < 1e-3 * expected_reward.abs().max(1.0),
                "reward of agent {a}"
            );
            for (o, lane) in spec.agents[a].out_lanes.iter().enumerate() {
                assert_eq!(obs.out_queue(a)[o], sim.lane_halting_count(lane).unwrap() as f32);
            }
        }
        let last = env.seconds().last().unwrap();
        assert_eq!(last.queue, network_queue, "network queue at step {step}");
        let (speed, n) = sim.mean_vehicle_speed().unwrap();
        assert_eq!(last.vehicles as usize, n);
        assert!((f64::from(last.speed) - speed).abs() < 1e-4);
    }
    assert!(checked_wait > 20, "the check must see waiting vehicles ({checked_wait})");
    let stats = env.finish().unwrap();
    assert_eq!(stats.inserted, vehicles.len() as u64);
    assert!(stats.departed > 0 && stats.arrived > 0);
    assert_eq!(env.seconds().len(), 300);
    assert!(env.seconds().windows(2).all(|w| w[1].t == w[0].t + 1 && w[1].arrived >= w[0].arrived));
}

fn episode(env: &mut TrafficEnv, sumo_seed: u32, demand_seed: u64) -> Vec<host::env::SecondRecord> {
    env.reset(sumo_seed).unwrap();
    let rates = env.demand().rates[0].clone();
    env.insert(&sample_window(&rates, 0.0, WINDOW_S, demand_seed)).unwrap();
    for step in 0..120u32 {
        env.step(&[(step / 4) % 5; 25]).unwrap();
    }
    env.finish().unwrap();
    env.seconds().to_vec()
}

#[test]
fn same_seeds_give_identical_episodes() {
    let mut env = grid_env();
    let a = episode(&mut env, 5, 99);
    let b = episode(&mut env, 5, 99);
    assert_eq!(a, b);
    let c = episode(&mut env, 6, 99);
    assert_ne!(a, c, "SUMO's seed changes the run");
    let d = episode(&mut env, 5, 100);
    assert_ne!(a, d, "the demand seed changes the vehicles");
}

#[test]
fn bad_actions_are_errors_and_the_episode_goes_on() {
    let mut env = grid_env();
    env.reset(1).unwrap();
    let err = env.step(&[0; 3]).unwrap_err();
    assert!(err.to_string().contains("3 actions for 25 agents"), "{err}");
    let mut actions = vec![0; 25];
    actions[7] = 5;
    let err = env.step(&actions).unwrap_err();
    assert!(err.to_string().contains("nt8") && err.to_string().contains("5 actions"), "{err}");
    env.step(&[0; 25]).unwrap();
    env.finish().unwrap();
    assert!(matches!(env.step(&[0; 25]), Err(host::env::EnvError::NotRunning)));
}

/// The per-second mean speed comes from the lanes: Σ (lane mean speed × lane vehicles) / Σ lane
/// vehicles over every lane of the network, junction lanes included, and the halted count from
/// the lanes' halting numbers. On a real episode that gridlocks (one phase held for an hour, so
/// vehicles queue, wait on junctions and teleport), it equals the mean and the halted count over
/// every vehicle, second by second.
#[test]
fn the_mean_speed_read_from_the_lanes_equals_the_mean_over_vehicles() {
    let mut scenario = host::scenario::load("grid5x5", None).expect("grid builds");
    scenario.time_to_teleport = 60.0;
    let mut env = TrafficEnv::new(scenario).expect("environment");
    env.audit_speeds(true);
    env.reset(11).unwrap();
    env.take_window().unwrap();
    let actions = vec![0u32; 25];
    let mut backlog = 0.0;
    for w in 0..6 {
        let t0 = env.time().unwrap();
        let uniform = env.demand().n_groups() - 2;
        env.insert(&sample_window(&env.demand().rates[uniform], t0, WINDOW_S, 100 + w)).unwrap();
        for _ in 0..120 {
            env.step(&actions).unwrap();
        }
        // The estimator's window rewards, from the same seconds: halted in the network, and
        // halted or waiting to enter it.
        let s = env.take_window().unwrap();
        let secs = &env.seconds()[env.seconds().len() - WINDOW_S as usize..];
        let halted: f64 = secs.iter().map(|x| f64::from(x.halted)).sum();
        let entering: f64 = secs.iter().map(|x| f64::from(x.waiting_to_enter)).sum();
        assert_eq!((s.seconds, s.halted_vehicle_s, s.waiting_vehicle_s), (WINDOW_S as u32, halted, halted + entering));
        backlog += entering;
    }
    assert!(backlog > 0.0, "the check covered vehicles waiting to enter");
    let a = env.speed_audit().unwrap().clone();
    assert_eq!(a.seconds, 3600);
    assert_eq!(a.count_mismatches, 0, "{a:?}");
    assert!(a.max_mean_diff < 1e-6, "{a:?}");
    assert!(a.seconds_with_junction_vehicles > 1000, "the check covered vehicles on junctions: {a:?}");
    assert!(a.seconds_with_teleports > 0, "the check covered teleporting vehicles: {a:?}");
    let last = env.seconds().last().copied().unwrap();
    assert!(last.teleports > 0 && last.halted > 100, "a gridlocked hour: {last:?}");
}

#[test]
fn a_demand_table_routed_as_vehicles_come_runs_the_episode_of_one_routed_up_front() {
    // Past host::env::EAGER_ROUTING_MAX_PAIRS each pair is routed when a vehicle first uses
    // it; forced here on the grid (limit 0), the episode is that of the table routed on the
    // empty network, second by second, and the routes are the same.
    let scenario = host::scenario::load("grid5x5", None).expect("grid builds");
    let mut eager = TrafficEnv::new(scenario.clone()).unwrap();
    let mut lazy = TrafficEnv::with_routing_limit(scenario, 0).unwrap();
    assert!(eager.routed_up_front() && !lazy.routed_up_front());
    let run = |env: &mut TrafficEnv| {
        env.reset(3).unwrap();
        let rates = env.demand().rates[2].clone();
        env.insert(&sample_window(&rates, 0.0, WINDOW_S, 5)).unwrap();
        for step in 0..60u32 {
            env.step(&[step / 6 % 5; 25]).unwrap();
        }
        let seconds = env.seconds().to_vec();
        // One SUMO per process: the episode ends before the other starts.
        env.finish().unwrap();
        seconds
    };
    assert_eq!(run(&mut eager), run(&mut lazy));
    let n = eager.routes().len();
    let used: Vec<usize> = (0..n).filter(|&p| lazy.routes()[p].is_some()).collect();
    assert!(!used.is_empty() && used.len() < n, "{} of {n} pairs used", used.len());
    assert!(used.iter().all(|&p| lazy.routes()[p] == eager.routes()[p]));
    lazy.route_every_pair().unwrap();
    assert!(lazy.routed_up_front());
    assert_eq!(lazy.routes(), eager.routes());
}

#[test]
fn the_fingerprint_follows_the_network_and_the_demand_not_its_comments() {
    let grid = || host::scenario::load("grid5x5", None).unwrap();
    let print = |s: networks::Scenario| TrafficEnv::new(s).unwrap().fingerprint().unwrap();
    let base = print(grid());
    assert_eq!(print(grid()), base, "the same scenario, the same print");
    assert_eq!(base.len(), 64);

    // The same network with a comment and other layout (netconvert dates its files): the same.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(&grid().net_file).unwrap();
    let copy = dir.path().join("copy.net.xml");
    std::fs::write(&copy, text.replacen("<net ", "<!-- generated on another day -->\n\n  <net ", 1)).unwrap();
    let mut s = grid();
    s.net_file = copy.clone();
    assert_eq!(print(s), base);

    // A lane's length changed, or one vehicle an hour more on one pair of one group: another.
    let at = text.match_indices(r#"<lane id=""#).map(|(i, _)| i).find(|&i| text[i + 10..].starts_with(|c| c != ':'));
    let at = at.expect("a road lane");
    let end = at + text[at..].find("/>").unwrap();
    let lane = &text[at..end];
    let length = lane.split("length=\"").nth(1).unwrap().split('"').next().unwrap();
    let longer = lane
        .replace(&format!("length=\"{length}\""), &format!("length=\"{:.2}\"", length.parse::<f64>().unwrap() + 1.0));
    std::fs::write(&copy, text.replacen(lane, &longer, 1)).unwrap();
    let mut s = grid();
    s.net_file = copy;
    assert_ne!(print(s), base);
    let mut s = grid();
    s.training_groups[3].pairs[0].veh_per_hour += 1.0;
    assert_ne!(print(s), base);
}
