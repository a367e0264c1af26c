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

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// A command that starts this very binary again (a worker, or a phase in a second process),
/// and the path to name it by. It runs /proc/self/exe, which stays this binary even after a
/// rebuild replaced the file at its path, so a long run keeps starting processes of its own
/// version; ps and top show the host's path (arg0), not /proc/self/exe.
pub fn own_binary() -> (Command, PathBuf) {
    let shown = std::env::current_exe().unwrap_or_else(|_| "host".into());
    let proc_exe = Path::new("/proc/self/exe");
    let mut cmd = Command::new(if proc_exe.exists() { proc_exe } else { shown.as_path() });
    std::os::unix::process::CommandExt::arg0(&mut cmd, &shown);
    (cmd, shown)
}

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
