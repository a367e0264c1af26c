//! `host replay`: one evaluation episode of one controller as plain SUMO files, checked against
//! the episode, and optionally shown in sumo-gui or rendered to a video.
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::Command;

use host::env::TrafficEnv;
use host::eval::eval_plan;
use host::phases::prepare::{DEFAULT_NETWORK, DEFAULT_SEED};
use host::plugin::{make_controller, LoadedPlugin};
use host::replay::{self, ReplayInfo};

use crate::{EvalBudgetArgs, ScenarioArgs};

/// A replay, resolved.
pub struct ReplayRequest<'a> {
    pub plugin: LoadedPlugin,
    pub checkpoint: Option<&'a Path>,
    pub group: &'a str,
    pub rollout: u32,
    pub budget: &'a EvalBudgetArgs,
    pub scenario: &'a ScenarioArgs,
    pub out: Option<PathBuf>,
    pub gui: bool,
    pub video: Option<Video>,
}

/// `--video` and its settings.
pub struct Video {
    pub path: PathBuf,
    /// Simulated seconds between frames.
    pub step_s: u32,
    pub fps: u32,
    pub keep_frames: bool,
}

pub fn run(r: ReplayRequest) -> Result<()> {
    let budget = super::budget(r.budget)?.eval;
    if r.rollout == 0 || r.rollout > budget.rollouts {
        bail!(
            "--rollout {} is not one of the budget's rollouts 1..={} (raise --rollouts to replay a later one)",
            r.rollout,
            budget.rollouts
        );
    }
    if let Some(v) = &r.video {
        check_video(v)?;
    }
    let s = r.scenario;
    let network = s.network.as_deref().unwrap_or(DEFAULT_NETWORK);
    let scenario = host::scenario::load_with(network, s.demand_dir.as_deref(), s.env_config.as_deref())?;
    let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
    env.set_co2(r.budget.co2);
    let groups: Vec<String> = env.scenario().evaluation_groups().map(|g| g.name.clone()).collect();
    let g = group_index(r.group, &groups)?;
    let seed = s.seed.unwrap_or(DEFAULT_SEED);
    let ck: Vec<String> = r.checkpoint.iter().map(|p| p.display().to_string()).collect();
    let entry = host::compare::entries(std::slice::from_ref(&r.plugin), &ck)?.remove(0);
    let mut controller = make_controller(&entry.lib, env.spec(), &entry.config, seed)?;
    if let Some(dir) = &entry.checkpoint {
        host::checkpoint::load_into(&mut controller, dir, &env.scenario().name.clone())?;
    }
    let net_name = env.scenario().name.clone();
    let out = r.out.clone().unwrap_or_else(|| {
        PathBuf::from(format!("out/replay-{}-{net_name}-group{}-rollout{}-seed{seed}", entry.label, g + 1, r.rollout))
    });
    let plan = eval_plan(seed, g, r.rollout - 1, budget);
    eprintln!(
        "replaying `{}` on {net_name}, group {} ({}), rollout {} of seed {seed}: {} s",
        entry.label,
        g + 1,
        groups[g],
        r.rollout,
        budget.horizon_s
    );
    let mut rec = replay::record(&mut env, &mut controller, &plan)?;
    rec.seconds.truncate(budget.horizon_s as usize);
    let n = rec.seconds.len().max(1) as f64;
    let info = ReplayInfo {
        controller: entry.label.clone(),
        checkpoint: entry.checkpoint.clone(),
        network: net_name,
        group: g + 1,
        group_name: groups[g].clone(),
        rollout: r.rollout,
        seed,
        sumo_seed: plan.sumo_seed,
        horizon_s: budget.horizon_s,
        vehicles: rec.recording.vehicles.len(),
        mean_queue: rec.seconds.iter().map(|x| f64::from(x.queue)).sum::<f64>() / n,
        mean_speed: rec.seconds.iter().map(|x| f64::from(x.speed)).sum::<f64>() / n,
    };
    replay::write(&env, &rec, &info, &out)?;
    let v = replay::verify(&out, &env.queue_lanes(), &rec.seconds)?;
    println!(
        "replay written to {}: {} vehicles, mean queue {:.3}; SUMO running its files matches the episode in all {} seconds",
        out.display(),
        info.vehicles,
        info.mean_queue,
        v.seconds
    );
    println!("watch it: sumo-gui -c {}", out.join(replay::CONFIG).display());
    if let Some(video) = &r.video {
        render_video(&out, video, budget.horizon_s)?;
        println!("video written to {}", video.path.display());
    }
    if r.gui {
        let gui = libsumo::sumo_binary("sumo-gui");
        let status = Command::new(&gui)
            .arg("-c")
            .arg(out.join(replay::CONFIG))
            .args(["--start", "true"])
            .status()
            .with_context(|| format!("starting {}", gui.display()))?;
        if !status.success() {
            bail!("{} ended with {status} (is there a display? try --video instead)", gui.display());
        }
    }
    Ok(())
}

/// A 1-based group number or a group's name.
fn group_index(arg: &str, groups: &[String]) -> Result<usize> {
    if let Ok(k) = arg.parse::<usize>() {
        if k == 0 || k > groups.len() {
            bail!("--group {k} is out of range 1..={}", groups.len());
        }
        return Ok(k - 1);
    }
    groups.iter().position(|g| g == arg).with_context(|| {
        format!("--group {arg}: the network has no demand group of that name (it has {})", groups.join(", "))
    })
}

fn check_video(v: &Video) -> Result<()> {
    if v.step_s == 0 {
        bail!("--video-step must be at least 1 s");
    }
    if v.fps == 0 || v.fps > 120 {
        bail!("--video-fps must be in 1..=120");
    }
    for tool in ["xvfb-run", "ffmpeg"] {
        if which(tool).is_none() {
            bail!("--video needs `{tool}` on the PATH: run scripts/setup.sh --video (it installs xvfb and ffmpeg)");
        }
    }
    Ok(())
}

fn which(tool: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?.to_str()?.split(':').map(|d| Path::new(d).join(tool)).find(|p| p.is_file())
}

/// sumo-gui on a virtual display takes a screenshot every `step_s` simulated seconds; ffmpeg
/// encodes them as H.264.
fn render_video(dir: &Path, v: &Video, horizon_s: u32) -> Result<()> {
    let frames = dir.join("frames");
    if frames.exists() {
        std::fs::remove_dir_all(&frames).with_context(|| format!("removing old frames in {}", frames.display()))?;
    }
    std::fs::create_dir_all(&frames).with_context(|| format!("creating {}", frames.display()))?;
    // White background, vehicles drawn four times their size so queues read at network scale.
    let mut settings = String::from(
        "<viewsettings>\n  <scheme name=\"drmarl\">\n    <background backgroundColor=\"white\" showGrid=\"0\"/>\n    \
         <vehicles vehicleMode=\"7\" vehicleQuality=\"2\" vehicle_exaggeration=\"4\" vehicle_minSize=\"1\"/>\n  \
         </scheme>\n  <delay value=\"0\"/>\n",
    );
    // Step t of the simulation runs from t to t + 1; the last is horizon - 1.
    let times: Vec<u32> = (0..horizon_s).step_by(v.step_s as usize).collect();
    for (k, t) in times.iter().enumerate() {
        settings.push_str(&format!(
            "  <snapshot file=\"{}\" time=\"{t}\"/>\n",
            frames.join(format!("{k:06}.png")).display()
        ));
    }
    settings.push_str("</viewsettings>\n");
    let settings_file = dir.join("video.gui.xml");
    networks::write_atomic(&settings_file, settings.as_bytes())
        .with_context(|| format!("writing {}", settings_file.display()))?;
    let gui = libsumo::sumo_binary("sumo-gui");
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x960x24"])
        .arg(&gui)
        .arg("-c")
        .arg(dir.join(replay::CONFIG))
        .arg("-g")
        .arg(&settings_file)
        .args(["--start", "true", "--quit-on-end", "true", "--window-size", "1280,960", "--window-pos", "0,0"])
        .output()
        .context("running sumo-gui under xvfb-run")?;
    let written = (0..times.len()).filter(|k| frames.join(format!("{k:06}.png")).is_file()).count();
    if !out.status.success() || written == 0 {
        bail!(
            "sumo-gui under xvfb-run ended with {} after {written} of {} frames: {}",
            out.status,
            times.len(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    if let Some(parent) = v.path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let tmp = v.path.with_extension("partial.mp4");
    let enc = Command::new("ffmpeg")
        .args(["-y", "-loglevel", "error", "-framerate", &v.fps.to_string(), "-i"])
        .arg(frames.join("%06d.png"))
        .args(["-frames:v", &written.to_string(), "-c:v", "libx264", "-pix_fmt", "yuv420p"])
        .args(["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"])
        .arg(&tmp)
        .output()
        .context("running ffmpeg")?;
    if !enc.status.success() {
        bail!("ffmpeg failed: {}", String::from_utf8_lossy(&enc.stderr).trim());
    }
    std::fs::rename(&tmp, &v.path).with_context(|| format!("writing {}", v.path.display()))?;
    if !v.keep_frames {
        std::fs::remove_dir_all(&frames).with_context(|| format!("removing {}", frames.display()))?;
    }
    Ok(())
}
