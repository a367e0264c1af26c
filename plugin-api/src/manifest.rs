//! What a plugin says about itself.
use abi_stable::std_types::{RString, RVec};
use abi_stable::StableAbi;

#[repr(u8)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
pub enum PluginKind {
    /// Controls the signals (one instance, all agents).
    Controller,
    /// Maps the estimator's window observation to K logits.
    EstimatorBackbone,
}

#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq)]
pub struct Manifest {
    pub name: RString,
    pub kind: PluginKind,
    /// The plugin's own version.
    pub version: RString,
    pub description: RString,
    /// Whether the controller learns (then `host run` trains it through the three phases).
    pub learns: bool,
    /// What it needs from the environment, for example `lane feature: wave`.
    pub needs: RVec<RString>,
    /// The default configuration as commented TOML; every field documented.
    pub config_schema: RString,
}
