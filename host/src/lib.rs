//! The drmarl host: SUMO in-process, demand, plugin loading, evaluation and reports.
//!
//! `host` (src/main.rs) is a thin command line over this library; the integration tests in
//! `tests/` use it too.
pub mod aggregate;
pub mod attack;
pub mod bench;
pub mod checkpoint;
pub mod compare;
pub mod demand;
pub mod env;
pub mod estimator;
pub mod eval;
pub mod experiment;
pub mod folder_lock;
pub mod paired;
pub mod phases;
pub mod plots;
pub mod plugin;
pub mod records;
pub mod replay;
pub mod report;
pub mod rollout;
pub mod run_status;
pub mod scenario;
pub mod seeds;
pub mod sweep;
pub mod venv;
pub mod worker;

/// Resident memory of this process now and at its peak (VmRSS, VmHWM) in MB, on Linux.
pub fn memory_mb() -> Option<(f64, f64)> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |key: &str| {
        text.lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map(|kb| kb / 1024.0)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}
