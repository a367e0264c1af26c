//! `host networks NETWORK`: what the environment makes of a network, before any episode runs.
use anyhow::{Context, Result};
use std::path::Path;

use host::env::TrafficEnv;

pub fn describe(network: &str, demand_dir: Option<&Path>, env_config: Option<&Path>) -> Result<()> {
    let scenario = host::scenario::load_with(network, demand_dir, env_config)?;
    let env = TrafficEnv::new(scenario).context("preparing the environment")?;
    let (spec, sc) = (env.spec(), env.scenario());
    let lanes: usize = spec.agents.iter().map(|a| a.in_lanes.len()).sum();
    println!("network {} ({})", sc.name, sc.net_file.display());
    println!(
        "{} agents, {lanes} incoming lanes, {} neighbour pairs; lane features: {}",
        spec.agents.len(),
        spec.graph.len(),
        spec.lane_features.iter().map(|f| f.as_str()).collect::<Vec<_>>().join(", ")
    );
    let idle: usize = sc.signals.iter().map(|s| s.idle_links.len()).sum();
    if idle > 0 {
        let at = sc.signals.iter().filter(|s| !s.idle_links.is_empty()).count();
        println!(
            "{idle} signal links at {at} agents no car uses (pedestrian crossings; bike, bus or tram lanes) are \
             left out of their lanes and actions"
        );
    }
    if let Some(p) = &sc.signal_programs {
        let files: Vec<String> = p.sources.iter().map(|f| f.display().to_string()).collect();
        println!(
            "{} signal program(s) of {} light(s) added from {}: their greens are actions too, and a light that is \
             no agent runs the program loaded last, as in SUMO",
            p.programs,
            p.lights,
            files.join(", ")
        );
    }
    {
        // What the `network-program` baseline runs: each light's program loaded last.
        let net = networks::net_file::NetFile::read(&sc.net_file).context("reading the network's programs")?;
        let added = match &sc.signal_programs {
            Some(p) => networks::signal_programs::read(std::slice::from_ref(&p.file))
                .context("reading the added programs")?
                .programs
                .into_iter()
                .map(|(logic, _)| logic)
                .collect(),
            None => Vec::new(),
        };
        let kinds = networks::signal_programs::running_kinds(&net.tl_logics, &added);
        let kinds: Vec<String> = kinds.iter().map(|(kind, n)| format!("{n} {kind}")).collect();
        println!("the lights' own programs (what `network-program` runs): {}", kinds.join(", "));
    }
    // OSM ids (`cluster_104171179_…`) run long: the id column fits the longest.
    let w = spec
        .agents
        .iter()
        .map(|a| a.id.as_str().len())
        .chain(sc.left_alone.iter().map(|l| l.0.len()))
        .fold(24, usize::max);
    println!("\n{:w$} {:>7} {:>5}  neighbours", "agent", "actions", "lanes");
    for a in spec.agents.iter() {
        let names: Vec<&str> = a.neighbours.iter().map(|&n| spec.agents[n as usize].id.as_str()).collect();
        println!("{:w$} {:>7} {:>5}  {}", a.id.as_str(), a.phases.len(), a.in_lanes.len(), names.join(" "));
    }
    for (id, why) in &sc.left_alone {
        println!("{id:w$} not an agent: {why} (runs its own program)");
    }
    println!("\n{:4} {:24} {:>6} {:>10}", "", "demand group", "pairs", "veh/h");
    for (k, g) in sc.evaluation_groups().enumerate() {
        let unseen = if k >= sc.training_groups.len() { " (unseen)" } else { "" };
        let active = g.pairs.iter().filter(|p| p.veh_per_hour > 0.0).count();
        println!("{:4} {:24} {active:>6} {:>10.1}{unseen}", k + 1, g.name, g.total());
    }
    for note in &sc.import_notes {
        println!("     {note}");
    }
    for (name, why) in &sc.dropped_groups {
        println!("{:4} {name:24} left out: {why}", "-");
    }
    for (name, what) in &sc.demand_left_out {
        println!("     {name}: {what}");
    }
    if !env.routed_up_front() {
        println!(
            "\n{} demand pairs (more than {}): each is routed when a vehicle first uses it, and a pair without a \
             route is found then",
            env.demand().pairs.len(),
            host::env::EAGER_ROUTING_MAX_PAIRS
        );
    }
    let unroutable = env.unroutable_pairs();
    if !unroutable.is_empty() {
        println!("\n{} demand pair(s) have no route and will be skipped:", unroutable.len());
        for (o, d) in unroutable.iter().take(20) {
            println!("  {o} -> {d}");
        }
    }
    Ok(())
}
