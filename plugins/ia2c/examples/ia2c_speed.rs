//! Time of the plugin alone on the 5x5 grid's spec (no SUMO), per decision, per window update and
//! per 6600 s episode: `cargo run --release -p ia2c --example ia2c_speed [ENVS] [CONFIG_TOML]`.
use plugin_api::testing::{grid_spec, time_controller};

fn main() -> Result<(), plugin_api::PluginError> {
    let envs: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(1);
    let config = std::env::args().nth(2).unwrap_or_default();
    let spec = grid_spec(5, 5);
    let mut c = ia2c::create(&spec, &config, 1)?;
    let t = time_controller(&mut c, &spec, envs, 3)?;
    println!(
        "ia2c, {envs} env(s): per decision {:.0} us; per window update {:.1} ms; per 6600 s episode and env {:.2} s",
        t.decision_us, t.update_ms, t.episode_s
    );
    Ok(())
}
