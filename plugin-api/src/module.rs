//! The root module every plugin library exports, and the macro that exports it.
use abi_stable::library::RootModule;
use abi_stable::sabi_types::VersionStrings;
use abi_stable::std_types::{ROption, RResult, RStr};
use abi_stable::{declare_root_module_statics, StableAbi};

use crate::{BackboneBox, BackboneSpec, ControllerBox, EnvSpec, ManifestAbi_Ref, PluginError};

/// Creates a controller for an environment from TOML config text and a seed. (A struct so that
/// it can sit inside `ROption`: abi_stable derives layouts for function pointers in fields only.)
#[repr(transparent)]
#[derive(StableAbi, Clone, Copy)]
pub struct NewControllerFn(pub extern "C" fn(&EnvSpec, RStr<'_>, u64) -> RResult<ControllerBox, PluginError>);

/// Creates an estimator backbone for an environment and input shape from TOML config text and
/// a seed.
#[repr(transparent)]
#[derive(StableAbi, Clone, Copy)]
pub struct NewBackboneFn(
    pub extern "C" fn(&EnvSpec, &BackboneSpec, RStr<'_>, u64) -> RResult<BackboneBox, PluginError>,
);

/// What a plugin library exports. Later versions append fields after `new_controller` (for
/// example the estimator-backbone constructor); the host reads those as optional, so libraries
/// built before they existed still load.
#[repr(C)]
#[derive(StableAbi)]
#[sabi(kind(Prefix(prefix_ref = PluginModule_Ref)))]
pub struct PluginModule {
    pub manifest: extern "C" fn() -> RResult<ManifestAbi_Ref, PluginError>,
    /// Present for controller plugins.
    #[sabi(last_prefix_field)]
    pub new_controller: ROption<NewControllerFn>,
    /// Present for estimator-backbone plugins.
    pub new_backbone: ROption<NewBackboneFn>,
    /// Whether the library was built to unwind on panic (ABI 0.2.3; the export macros set it
    /// from `cfg!(panic = "unwind")`). Built with `panic = "abort"`, a panic ends the whole
    /// process before the guard can turn it into an error, so the host refuses such a library.
    pub unwinds: bool,
}

impl RootModule for PluginModule_Ref {
    declare_root_module_statics! {PluginModule_Ref}
    const BASE_NAME: &'static str = "drmarl_plugin";
    const NAME: &'static str = "drmarl_plugin";
    // The ABI version, not the crate's: helpers outside the boundary change without a bump.
    const VERSION_STRINGS: VersionStrings = VersionStrings::new(crate::ABI_VERSION);
}

/// Exports a type implementing [`crate::ControllerPlugin`] as this library's plugin.
///
/// The plugin crate must be a `cdylib` and depend on `abi_stable` directly (the export
/// attribute refers to it by its crate name).
#[macro_export]
macro_rules! export_controller {
    ($ty:ty) => {
        #[::abi_stable::export_root_module]
        pub fn drmarl_plugin_root_module() -> $crate::PluginModule_Ref {
            use ::abi_stable::prefix_type::PrefixTypeTrait;
            $crate::PluginModule {
                manifest: $crate::controller::manifest_of::<$ty>,
                new_controller: ::abi_stable::std_types::RSome($crate::NewControllerFn(
                    $crate::controller::new_controller::<$ty>,
                )),
                new_backbone: ::abi_stable::std_types::RNone,
                unwinds: cfg!(panic = "unwind"),
            }
            .leak_into_prefix()
        }
    };
}

/// Exports a type implementing [`crate::BackbonePlugin`] as this library's plugin.
#[macro_export]
macro_rules! export_backbone {
    ($ty:ty) => {
        #[::abi_stable::export_root_module]
        pub fn drmarl_plugin_root_module() -> $crate::PluginModule_Ref {
            use ::abi_stable::prefix_type::PrefixTypeTrait;
            $crate::PluginModule {
                manifest: $crate::backbone::manifest_of::<$ty>,
                new_controller: ::abi_stable::std_types::RNone,
                new_backbone: ::abi_stable::std_types::RSome($crate::NewBackboneFn(
                    $crate::backbone::new_backbone::<$ty>,
                )),
                unwinds: cfg!(panic = "unwind"),
            }
            .leak_into_prefix()
        }
    };
}
