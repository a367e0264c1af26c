//! The leader–worker protocol: versioned messages, bincode-encoded, each frame a little-endian
//! `u32` length followed by the payload. The leader writes requests to the worker's stdin and
//! reads responses from its stdout; every request gets exactly one response.
use plugin_api::abi_stable::std_types::RVec;
use plugin_api::{ActMode, Observation};
use serde::{Deserialize, Serialize};
use std::io::{Read, Write};
use std::path::PathBuf;

use crate::env::{EpisodeStats, SecondRecord, SignalControl, StepOutcome, WindowSummary};
use crate::rollout::{EpisodePlan, WindowDemand};

/// Changes with every change of a message below; a worker of another version is refused.
pub const PROTOCOL_VERSION: u32 = 3;

/// Largest frame accepted (a step of a city-sized network is kilobytes; an episode's per-second
/// records of a 3600 s horizon about 150 kB).
const MAX_FRAME: u32 = 256 << 20;

/// What the worker should simulate: the scenario exactly as the leader built it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioSource {
    /// `--network` as given.
    pub network: String,
    pub demand_dir: Option<PathBuf>,
    /// The environment config's text (empty: none).
    pub env_text: String,
    /// Whether episodes record trip statistics (evaluation does; training need not).
    pub trip_statistics: bool,
    /// Whether episodes measure CO₂ (`--co2`).
    #[serde(default)]
    pub co2: bool,
}

/// A controller for evaluation episodes, built in the worker as the leader would build it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerSource {
    pub library: PathBuf,
    pub config: String,
    pub checkpoint: Option<PathBuf>,
    /// The run's master seed (the controller's creation seed derives from it).
    pub master_seed: u64,
}

/// An [`EpisodePlan`] on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanData {
    pub sumo_seed: u32,
    pub plugin_seed: u64,
    pub windows: Vec<(WindowDemand, u64)>,
    pub train: bool,
}

impl From<&EpisodePlan> for PlanData {
    fn from(p: &EpisodePlan) -> Self {
        PlanData {
            sumo_seed: p.sumo_seed,
            plugin_seed: p.plugin_seed,
            windows: p.windows.clone(),
            train: p.mode == ActMode::Train,
        }
    }
}

impl From<PlanData> for EpisodePlan {
    fn from(p: PlanData) -> Self {
        EpisodePlan {
            sumo_seed: p.sumo_seed,
            plugin_seed: p.plugin_seed,
            windows: p.windows,
            mode: if p.train { ActMode::Train } else { ActMode::Eval },
        }
    }
}

/// An [`Observation`] on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsData {
    pub time_s: f64,
    pub n_features: u32,
    pub lanes: Vec<f32>,
    pub lane_offsets: Vec<u32>,
    pub out_queue: Vec<f32>,
    pub out_offsets: Vec<u32>,
    pub last_action: Vec<u32>,
}

impl From<&Observation> for ObsData {
    fn from(o: &Observation) -> Self {
        ObsData {
            time_s: o.time_s,
            n_features: o.n_features,
            lanes: o.lanes.to_vec(),
            lane_offsets: o.lane_offsets.to_vec(),
            out_queue: o.out_queue.to_vec(),
            out_offsets: o.out_offsets.to_vec(),
            last_action: o.last_action.to_vec(),
        }
    }
}

impl From<ObsData> for Observation {
    fn from(o: ObsData) -> Self {
        Observation {
            time_s: o.time_s,
            n_features: o.n_features,
            lanes: RVec::from(o.lanes),
            lane_offsets: RVec::from(o.lane_offsets),
            out_queue: RVec::from(o.out_queue),
            out_offsets: RVec::from(o.out_offsets),
            last_action: RVec::from(o.last_action),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Request {
    /// First message: the leader's protocol version.
    Hello {
        version: u32,
    },
    /// Build the environment.
    Open(ScenarioSource),
    /// Evaluation: build controller `id` (once per worker).
    Controller {
        id: usize,
        source: ControllerSource,
    },
    /// Evaluation: one whole episode with controller `id`; the per-second records are cut to
    /// `horizon_s`.
    Episode {
        controller: usize,
        plan: PlanData,
        horizon_s: u32,
    },
    /// Training: the environment step by step.
    Reset {
        sumo_seed: u32,
        signals: SignalControl,
    },
    Window {
        demand: WindowDemand,
        seed: u64,
    },
    Step {
        actions: Vec<u32>,
    },
    TakeWindow,
    Finish,
    Shutdown,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Response {
    Ready {
        version: u32,
        pid: u32,
    },
    Done,
    Observation(ObsData),
    Step {
        rewards: Vec<f32>,
        observation: ObsData,
    },
    Window(WindowSummary),
    Finished {
        stats: EpisodeStats,
        seconds: Vec<SecondRecord>,
    },
    /// `rss_mb`: the worker's resident memory after the episode.
    Episode {
        seconds: Vec<SecondRecord>,
        stats: EpisodeStats,
        controller_s: f64,
        wall_s: f64,
        rss_mb: f64,
    },
    /// The request failed in a way a rerun would repeat (a SUMO error, a plugin error).
    Failed {
        message: String,
    },
}

impl Response {
    pub fn step(out: StepOutcome) -> Response {
        Response::Step { rewards: out.rewards, observation: ObsData::from(&out.observation) }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("the other side closed the connection")]
    Closed,
    #[error("reading or writing a frame: {0}")]
    Io(#[from] std::io::Error),
    #[error("a frame of {0} bytes is larger than the protocol allows")]
    TooLarge(u32),
    #[error("a frame could not be decoded: {0}")]
    Decode(String),
}

/// Writes one frame and flushes.
pub fn write_frame<T: Serialize>(w: &mut impl Write, msg: &T) -> Result<(), FrameError> {
    let bytes = bincode::serialize(msg).map_err(|e| FrameError::Decode(e.to_string()))?;
    let len = u32::try_from(bytes.len()).map_err(|_| FrameError::TooLarge(u32::MAX))?;
    if len > MAX_FRAME {
        return Err(FrameError::TooLarge(len));
    }
    w.write_all(&len.to_le_bytes())?;
    w.write_all(&bytes)?;
    w.flush()?;
    Ok(())
}

/// Reads one frame; `Closed` at a clean end of stream.
pub fn read_frame<T: for<'de> Deserialize<'de>>(r: &mut impl Read) -> Result<T, FrameError> {
    let mut len = [0u8; 4];
    match r.read_exact(&mut len) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Err(FrameError::Closed),
        Err(e) => return Err(e.into()),
    }
    let len = u32::from_le_bytes(len);
    if len > MAX_FRAME {
        return Err(FrameError::TooLarge(len));
    }
    let mut buf = vec![0u8; len as usize];
    r.read_exact(&mut buf).map_err(|e| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => FrameError::Closed,
        _ => e.into(),
    })?;
    bincode::deserialize(&buf).map_err(|e| FrameError::Decode(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_bad_frames_are_errors() {
        let msgs = vec![
            Request::Hello { version: PROTOCOL_VERSION },
            Request::Window { demand: WindowDemand::Rates(vec![0.5, f64::NAN]), seed: 7 },
            Request::Step { actions: vec![1, 2, 3] },
        ];
        let mut buf = Vec::new();
        for m in &msgs {
            write_frame(&mut buf, m).unwrap();
        }
        let mut r = std::io::Cursor::new(buf.clone());
        let a: Request = read_frame(&mut r).unwrap();
        assert_eq!(a, msgs[0]);
        match read_frame::<Request>(&mut r).unwrap() {
            Request::Window { demand: WindowDemand::Rates(v), seed: 7 } => assert!(v[0] == 0.5 && v[1].is_nan()),
            other => panic!("{other:?}"),
        }
        assert_eq!(read_frame::<Request>(&mut r).unwrap(), msgs[2]);
        assert!(matches!(read_frame::<Request>(&mut r), Err(FrameError::Closed)));
        // A frame cut short, a length past the limit, bytes that are no message.
        let mut short = std::io::Cursor::new(buf[..buf.len() - 2].to_vec());
        let _: Request = read_frame(&mut short).unwrap();
        let _: Request = read_frame(&mut short).unwrap();
        assert!(matches!(read_frame::<Request>(&mut short), Err(FrameError::Closed)));
        let mut huge = std::io::Cursor::new(u32::MAX.to_le_bytes().to_vec());
        assert!(matches!(read_frame::<Request>(&mut huge), Err(FrameError::TooLarge(_))));
        let mut junk = Vec::new();
        junk.extend_from_slice(&4u32.to_le_bytes());
        junk.extend_from_slice(&[0xff; 4]);
        assert!(matches!(read_frame::<Request>(&mut std::io::Cursor::new(junk)), Err(FrameError::Decode(_))));
    }

    #[test]
    fn observations_and_plans_cross_unchanged() {
        let o = Observation {
            time_s: 5.0,
            n_features: 2,
            lanes: vec![1.0, 2.0, 3.0, 4.0].into(),
            lane_offsets: vec![0, 1, 2].into(),
            out_queue: vec![0.0, 1.0].into(),
            out_offsets: vec![0, 1, 2].into(),
            last_action: vec![0, 1].into(),
        };
        let back: Observation = ObsData::from(&o).into();
        assert_eq!(back, o);
        let plan = EpisodePlan {
            sumo_seed: 3,
            plugin_seed: 9,
            windows: vec![(WindowDemand::Group(2), 11)],
            mode: ActMode::Eval,
        };
        let back: EpisodePlan = PlanData::from(&plan).into();
        assert_eq!((back.sumo_seed, back.plugin_seed, back.windows, back.mode), (3, 9, plan.windows, ActMode::Eval));
    }
}
