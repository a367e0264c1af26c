//! The estimator-backbone role: a trainable map from the CB-WCE's window observation to K
//! logits.
//!
//! The host owns everything else of the estimator (the distribution over the simplex, the
//! log-probability, the REINFORCE objective, the baseline, the replay buffer), so every backbone
//! gets the same CB-WCE and only the network differs. A state is `nodes × features_per_node`
//! numbers, node-major, nodes in `EnvSpec::agents` order; a batch is `batch` states back to back.
use abi_stable::sabi_trait;
use abi_stable::std_types::{RBox, RErr, ROk, RResult, RSlice, RString, RVec};
use abi_stable::StableAbi;
use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::guard::{panic_error, Guarded};
use crate::{EnvSpec, Manifest, ManifestAbi_Ref, PluginError, UpdateReport};

/// What the backbone's input and output are, besides the network in [`EnvSpec`].
#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq)]
pub struct BackboneSpec {
    /// Numbers per node (intersection) in a state, e.g. 2 for (speed, density).
    pub features_per_node: u32,
    /// Names of those numbers, in order.
    pub feature_names: RVec<RString>,
    /// Logits per state: the number of demand groups K.
    pub outputs: u32,
}

impl BackboneSpec {
    /// Numbers in one state for `spec`.
    pub fn state_len(&self, spec: &EnvSpec) -> usize {
        spec.agents.len() * self.features_per_node as usize
    }
}

/// The backbone an author writes.
pub trait Backbone: Send + 'static {
    /// Logits of every state of the batch, `batch × outputs`, row-major.
    fn forward(&mut self, states: &[f32], batch: usize) -> Result<Vec<f32>, PluginError>;
    /// One optimiser step on the states of the batch. `grad` (`batch × outputs`) is the
    /// gradient of the loss to *minimise* with respect to the logits `forward` returns for these
    /// states; the backbone back-propagates it into its parameters.
    fn apply_gradient(&mut self, states: &[f32], batch: usize, grad: &[f32]) -> Result<UpdateReport, PluginError>;
    /// Parameters and optimiser state.
    fn save(&self) -> Result<Vec<u8>, PluginError>;
    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError>;
}

/// How the host creates a backbone and learns about it.
pub trait BackbonePlugin: Backbone + Sized {
    fn manifest() -> Manifest;
    /// `config` is TOML (empty for all defaults); `seed` derives from the run's master seed.
    fn create(spec: &EnvSpec, input: &BackboneSpec, config: &str, seed: u64) -> Result<Self, PluginError>;
}

/// The backbone as it crosses the boundary. Methods are only ever appended.
#[sabi_trait]
pub trait BackboneAbi: Send {
    fn forward(&mut self, states: RSlice<'_, f32>, batch: u32) -> RResult<RVec<f32>, PluginError>;
    fn apply_gradient(
        &mut self,
        states: RSlice<'_, f32>,
        batch: u32,
        grad: RSlice<'_, f32>,
    ) -> RResult<UpdateReport, PluginError>;
    fn save(&self) -> RResult<RVec<u8>, PluginError>;
    #[sabi(last_prefix_field)]
    fn load(&mut self, bytes: RSlice<'_, u8>) -> RResult<(), PluginError>;
}

/// A boxed backbone trait object, as the host holds it.
pub type BackboneBox = BackboneAbi_TO<'static, RBox<()>>;

impl<B: Backbone> BackboneAbi for Guarded<B> {
    fn forward(&mut self, states: RSlice<'_, f32>, batch: u32) -> RResult<RVec<f32>, PluginError> {
        self.call_mut(|b| b.forward(states.as_slice(), batch as usize).map(RVec::from))
    }
    fn apply_gradient(
        &mut self,
        states: RSlice<'_, f32>,
        batch: u32,
        grad: RSlice<'_, f32>,
    ) -> RResult<UpdateReport, PluginError> {
        self.call_mut(|b| b.apply_gradient(states.as_slice(), batch as usize, grad.as_slice()))
    }
    fn save(&self) -> RResult<RVec<u8>, PluginError> {
        self.call_ref(|b| b.save().map(RVec::from))
    }
    fn load(&mut self, bytes: RSlice<'_, u8>) -> RResult<(), PluginError> {
        self.call_mut(|b| b.load(bytes.as_slice()))
    }
}

/// Creates a guarded backbone; what `export_backbone!` exports as the constructor.
pub extern "C" fn new_backbone<T: BackbonePlugin>(
    spec: &EnvSpec,
    input: &BackboneSpec,
    config: abi_stable::std_types::RStr<'_>,
    seed: u64,
) -> RResult<BackboneBox, PluginError> {
    let name = match catch_unwind(T::manifest) {
        Ok(m) => m.name,
        Err(p) => return RErr(panic_error("<unknown>", p)),
    };
    match catch_unwind(AssertUnwindSafe(|| T::create(spec, input, config.as_str(), seed))) {
        Ok(Ok(b)) => ROk(BackboneAbi_TO::from_value(Guarded::new(b, name), abi_stable::sabi_trait::TD_Opaque)),
        Ok(Err(mut e)) => {
            e.plugin = name.into();
            RErr(e)
        }
        Err(p) => RErr(panic_error(&name, p)),
    }
}

/// The manifest accessor `export_backbone!` exports.
pub extern "C" fn manifest_of<T: BackbonePlugin>() -> RResult<ManifestAbi_Ref, PluginError> {
    match catch_unwind(T::manifest) {
        Ok(m) => ROk(m.to_abi()),
        Err(p) => RErr(panic_error("<unknown>", p)),
    }
}
