//! Worker processes: libsumo runs one simulation per process, so more simulations at once
//! means more processes. A worker is this same binary started as `host worker`; it owns one
//! simulation (and, for evaluation, the controllers it runs), and the leader owns everything
//! else: plugins that learn, the estimator, seeds and files. They speak the versioned protocol of
//! [`protocol`] over the worker's stdin and stdout.
pub mod client;
pub mod pool;
pub mod protocol;
pub mod server;

pub use protocol::PROTOCOL_VERSION;

use std::time::Duration;

/// How the leader runs its workers.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// Processes to use; 1 runs everything in the leader's own process.
    pub workers: usize,
    /// How long a worker may take to answer one request (a whole evaluation episode, or one
    /// decision step in training) before it is taken for hung and stopped.
    pub timeout: Duration,
}

impl WorkerOptions {
    /// One process: no workers.
    pub fn in_process() -> Self {
        WorkerOptions { workers: 1, timeout: Duration::from_secs(DEFAULT_TIMEOUT_S) }
    }
}

/// The default answer deadline: far above the slowest episode measured (a gridlocked 6600 s
/// episode takes SUMO under a minute on this machine's cores).
pub const DEFAULT_TIMEOUT_S: u64 = 1800;

/// Worker processes by default: the cores this process was given (`DRMARL_CPUS`, set by the
/// local sweep engine for each job; Slurm's `SLURM_CPUS_PER_TASK`), else the machine's.
pub fn default_workers() -> usize {
    ["DRMARL_CPUS", "SLURM_CPUS_PER_TASK"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.trim().parse::<usize>().ok().filter(|n| *n > 0))
        .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}
