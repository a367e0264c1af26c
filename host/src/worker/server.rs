//! `host worker`: one simulation in this process, driven by the leader over stdin/stdout.
//!
//! The protocol uses the stdout the process was started with; file descriptor 1 is pointed at
//! stderr before anything runs, so whatever SUMO or a plugin prints cannot corrupt a frame.
//! A request that fails answers `Failed` with the error chain; a broken pipe or a malformed
//! frame ends the worker.
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::io::{BufReader, BufWriter};
use std::os::fd::FromRawFd;

use super::protocol::{read_frame, write_frame, ControllerSource, FrameError, ObsData, Request, Response};
use super::PROTOCOL_VERSION;
use crate::env::TrafficEnv;
use crate::plugin::{make_controller, Controller, PluginLibrary};
use crate::rollout::{run_episode, EpisodePlan};

/// Fault injection for the tests of the leader's recovery (`DRMARL_WORKER_FAULT`, inherited from
/// the leader): `hang` stops answering at the first episode or step; `kill-once:FILE` kills this
/// worker with SIGKILL in the middle of its first episode unless FILE exists (creating it first,
/// so the rerun succeeds); `kill-at-step:N:FILE` does the same at this worker's N-th decision
/// step; `version:N` makes the worker claim protocol version N.
fn inject_fault(steps: u64) {
    let Ok(fault) = std::env::var("DRMARL_WORKER_FAULT") else { return };
    if let Some((n, marker)) = fault.strip_prefix("kill-at-step:").and_then(|r| r.split_once(':')) {
        if n.parse::<u64>().ok() == Some(steps) {
            kill_once(marker);
        }
        return;
    }
    if fault == "hang" {
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
    if let Some(marker) = fault.strip_prefix("kill-once:") {
        kill_once(marker);
    }
}

/// SIGKILL to this process, unless `marker` exists (it is created first).
fn kill_once(marker: &str) {
    if std::fs::OpenOptions::new().write(true).create_new(true).open(marker).is_ok() {
        // SAFETY: sends a signal to this very process.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGKILL);
        }
    }
}

struct Worker {
    env: Option<TrafficEnv>,
    controllers: HashMap<usize, Controller>,
    /// Decision steps served (fault injection counts them).
    steps: u64,
}

impl Worker {
    fn env(&mut self) -> Result<&mut TrafficEnv> {
        self.env.as_mut().context("the environment is not open (the leader sends Open first)")
    }

    fn controller(&mut self, source: &ControllerSource) -> Result<Controller> {
        let env = self.env()?;
        let lib = PluginLibrary::open(&source.library)?;
        let mut c = make_controller(&lib, env.spec(), &source.config, source.master_seed)?;
        if let Some(ck) = &source.checkpoint {
            let network = env.scenario().name.clone();
            crate::checkpoint::load_into(&mut c, ck, &network)?;
        }
        Ok(c)
    }

    fn handle(&mut self, req: Request) -> Result<Response> {
        Ok(match req {
            Request::Hello { .. } => bail!("Hello twice"),
            Request::Open(s) => {
                let scenario = crate::scenario::load_text(&s.network, s.demand_dir.as_deref(), &s.env_text, "")?;
                let mut env = TrafficEnv::new(scenario).context("preparing the environment")?;
                env.set_trip_statistics(s.trip_statistics);
                env.set_co2(s.co2);
                self.env = Some(env);
                Response::Done
            }
            Request::Controller { id, source } => {
                let c = self.controller(&source)?;
                self.controllers.insert(id, c);
                Response::Done
            }
            Request::Episode { controller, plan, horizon_s } => {
                let plan: EpisodePlan = plan.into();
                let env = self.env.as_mut().context("the environment is not open")?;
                let c = self.controllers.get_mut(&controller).with_context(|| format!("no controller {controller}"))?;
                let mut first = true;
                let started = std::time::Instant::now();
                let out = run_episode(env, c, &plan, || {
                    if std::mem::take(&mut first) {
                        inject_fault(0);
                    }
                })?;
                let mut seconds = out.seconds;
                seconds.truncate(horizon_s as usize);
                Response::Episode {
                    seconds,
                    stats: out.stats,
                    controller_s: out.controller_s,
                    wall_s: started.elapsed().as_secs_f64(),
                    rss_mb: crate::memory_mb().map_or(f64::NAN, |m| m.0),
                }
            }
            Request::Reset { sumo_seed, signals } => {
                let env = self.env()?;
                env.set_signal_control(signals);
                Response::Observation(ObsData::from(&env.reset(sumo_seed)?))
            }
            Request::Window { demand, seed } => {
                self.env()?.insert_window(&demand, seed)?;
                Response::Done
            }
            Request::Step { actions } => {
                self.steps += 1;
                inject_fault(self.steps);
                Response::step(self.env()?.step(&actions)?)
            }
            Request::TakeWindow => Response::Window(self.env()?.take_window()?),
            Request::Finish => {
                let env = self.env()?;
                let stats = env.finish()?;
                Response::Finished { stats, seconds: env.seconds().to_vec() }
            }
            Request::Shutdown => Response::Done,
        })
    }
}

/// Runs the worker until the leader says Shutdown or goes away.
pub fn serve() -> Result<()> {
    // The protocol keeps the original stdout; fd 1 becomes stderr for everything else.
    // SAFETY: dup/dup2 on this process's own descriptors, before any other thread exists.
    let proto_fd = unsafe {
        let fd = libc::dup(1);
        if fd < 0 || libc::dup2(2, 1) < 0 {
            bail!("cannot set up the protocol channel: {}", std::io::Error::last_os_error());
        }
        fd
    };
    // SAFETY: `proto_fd` is a fresh descriptor owned by nothing else.
    let mut out = BufWriter::new(unsafe { std::fs::File::from_raw_fd(proto_fd) });
    let mut input = BufReader::new(std::io::stdin().lock());
    let ours = std::env::var("DRMARL_WORKER_FAULT")
        .ok()
        .and_then(|f| f.strip_prefix("version:").and_then(|v| v.parse().ok()))
        .unwrap_or(PROTOCOL_VERSION);
    match read_frame::<Request>(&mut input) {
        Ok(Request::Hello { version }) if version == ours => {}
        Ok(Request::Hello { version }) => {
            let message = format!("the leader speaks worker protocol {version}, this worker {ours}");
            write_frame(&mut out, &Response::Failed { message: message.clone() })?;
            bail!(message);
        }
        Ok(other) => bail!("expected Hello first, got {other:?}"),
        Err(FrameError::Closed) => return Ok(()),
        Err(e) => return Err(e.into()),
    }
    write_frame(&mut out, &Response::Ready { version: PROTOCOL_VERSION, pid: std::process::id() })?;
    let mut worker = Worker { env: None, controllers: HashMap::new(), steps: 0 };
    loop {
        let req = match read_frame::<Request>(&mut input) {
            Ok(r) => r,
            Err(FrameError::Closed) => return Ok(()),
            Err(e) => return Err(e).context("reading a request"),
        };
        let shutdown = req == Request::Shutdown;
        let resp = worker.handle(req).unwrap_or_else(|e| Response::Failed { message: format!("{e:#}") });
        write_frame(&mut out, &resp).context("answering the leader")?;
        if shutdown {
            return Ok(());
        }
    }
}
