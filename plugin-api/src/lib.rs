//! The stable boundary between the drmarl host and its plugins.
//!
//! Only plain data crosses it: [`EnvSpec`] once at creation, then [`Observation`]s, rewards as
//! `f32` slices, actions as `u32`s, checkpoints as bytes, configuration as TOML text. No tensors,
//! no SUMO handles, no Rust std collections. Layout and version are checked by abi_stable when
//! the host loads a library; a panic inside a plugin is caught and returned as a
//! [`PluginError`] naming the plugin.
//!
//! A controller plugin in full:
//! ```ignore
//! use plugin_api::*;
//! struct AlwaysZero;
//! impl Controller for AlwaysZero {
//!     fn act(&mut self, obs: &Observation, _: ActMode) -> Result<Vec<u32>, PluginError> {
//!         Ok(vec![0; obs.n_agents()])
//!     }
//! }
//! impl ControllerPlugin for AlwaysZero {
//!     fn manifest() -> Manifest { manifest("always-zero", env!("CARGO_PKG_VERSION"), "phase 0 forever") }
//!     fn create(_: &EnvSpec, _: &str, _: u64) -> Result<Self, PluginError> { Ok(AlwaysZero) }
//! }
//! export_controller!(AlwaysZero);
//! ```
// abi_stable's derive macros trip these lints on recent Rust (toolchain.md §D).
#![allow(non_local_definitions, non_camel_case_types)]

pub use abi_stable;

pub mod backbone;
pub mod config;
pub mod controller;
mod error;
mod guard;
pub mod hold;
mod manifest;
mod module;
mod observation;
mod spec;
pub mod testing;

pub use backbone::{Backbone, BackboneAbi, BackboneAbi_TO, BackboneBox, BackbonePlugin, BackboneSpec};
pub use config::parse_config;
pub use controller::{
    ActMode, Controller, ControllerAbi, ControllerAbi_TO, ControllerBox, ControllerPlugin, Stat, TrainingPlan,
    UpdateReport,
};
pub use error::{ErrorKind, PluginError};
pub use guard::{panic_error, Guarded};
pub use manifest::{Manifest, ManifestAbi, ManifestAbi_Ref, PluginKind, UnknownKind};
pub use module::{NewBackboneFn, NewControllerFn, PluginModule, PluginModule_Ref};
pub use observation::Observation;
pub use spec::{AgentSpec, EnvSpec, GraphEdge, GridPos, Layout, LinkSpec};

/// The version of the boundary itself, separate from this crate's version: what the host
/// compares when it loads a library. Same major and (for 0.x) minor = compatible. An additive
/// change (a trait method appended after the last prefix field, a field appended to a prefix
/// type, an enum variant of a non-exhaustive enum) bumps the patch; anything else the minor.
/// The helpers outside the boundary ([`hold`], [`testing`], [`parse_config`],
/// [`UpdateReport::mean_stats`]) are not covered:
/// they are compiled into each plugin, so changing them never breaks a built library.
pub const ABI_VERSION: &str = "0.2.3";

/// Names of the per-lane observation features the host offers (see `EnvSpec::lane_features`).
pub mod features {
    /// Vehicles within the detection zone, divided by `wave_norm` and clipped.
    pub const WAVE: &str = "wave";
    /// Waiting time of the lead vehicle in the zone, divided by `wait_norm` and clipped
    /// (only on networks that observe waiting, such as the grid).
    pub const WAIT: &str = "wait";
    /// Vehicles within the detection zone, raw count.
    pub const VEHICLES: &str = "vehicles";
    /// Halting vehicles within the detection zone, raw count.
    pub const QUEUE: &str = "queue";
    /// Halting vehicles on the whole lane, raw count.
    pub const LANE_QUEUE: &str = "lane_queue";
}

/// What a controller's manifest may say it needs (`Manifest::needs`) that the host acts on;
/// the other entries are read by people (`host plugins`).
pub mod needs {
    /// The host leaves every light to the program SUMO loaded for it (the network file's, or
    /// the last one a configuration's additional files add): no state is set, the controller's
    /// actions are checked and ignored. For the baseline "the network's own signal plans"
    /// (plugins/network-program). An older host, which does not know this need, would drive the
    /// lights with the actions instead.
    pub const NETWORK_PROGRAMS: &str = "signals: the network's own programs";
}

/// A manifest for an estimator backbone with the given config schema.
pub fn backbone_manifest(name: &str, version: &str, description: &str, config_schema: &str) -> Manifest {
    Manifest {
        name: name.into(),
        kind: PluginKind::EstimatorBackbone,
        version: version.into(),
        description: description.into(),
        learns: true,
        config_schema: config_schema.into(),
        ..Default::default()
    }
}

/// A manifest for a non-learning controller with an empty config.
pub fn manifest(name: &str, version: &str, description: &str) -> Manifest {
    Manifest {
        name: name.into(),
        kind: PluginKind::Controller,
        version: version.into(),
        description: description.into(),
        ..Default::default()
    }
}
