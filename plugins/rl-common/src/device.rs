//! Where a plugin's tensors live and how many threads libtorch uses.
use serde::Deserialize;
use tch::Device;

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    #[default]
    Cpu,
    Cuda,
}

/// Sets libtorch's intra-op threads and returns the device: CUDA when asked for and available,
/// otherwise the CPU (with a note on stderr when CUDA was asked for but is absent).
pub fn select(choice: DeviceChoice, threads: usize, plugin: &str) -> Device {
    tch::set_num_threads(threads.max(1) as i32);
    match choice {
        DeviceChoice::Cpu => Device::Cpu,
        DeviceChoice::Cuda if tch::Cuda::is_available() => Device::Cuda(0),
        DeviceChoice::Cuda => {
            eprintln!("{plugin}: device = \"cuda\" asked for, but no CUDA device is available; using the CPU");
            Device::Cpu
        }
    }
}
