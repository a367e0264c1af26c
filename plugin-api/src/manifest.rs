//! What a plugin says about itself.
//!
//! Authors fill in [`Manifest`], a plain Rust struct (build it with `..Default::default()` so
//! fields added later keep old sources compiling). It crosses the boundary as [`ManifestAbi`], a
//! prefix type: fields are only ever appended after the last prefix field, so a host reads a
//! manifest from a plugin built before a field existed (the field reads as absent) and a
//! plugin built later (the field is ignored).
use abi_stable::nonexhaustive_enum::{NonExhaustive, NonExhaustiveFor};
use abi_stable::prefix_type::PrefixTypeTrait;
use abi_stable::std_types::{RSlice, RStr};
use abi_stable::StableAbi;

/// The role a library plays. Non-exhaustive across the boundary: a library of a role this host
/// does not know is refused with a message, not misread.
#[repr(u8)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq, Default)]
#[sabi(kind(WithNonExhaustive(size = 8, traits(Debug, Clone, PartialEq, Eq))))]
#[non_exhaustive]
pub enum PluginKind {
    /// Controls the signals (one instance, all agents).
    #[default]
    Controller,
    /// Maps the estimator's window observation to K logits.
    EstimatorBackbone,
}

/// A plugin's description of itself, as its author writes it and the host reads it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Manifest {
    pub name: String,
    pub kind: PluginKind,
    /// The plugin's own version.
    pub version: String,
    pub description: String,
    /// Whether the controller learns (then `host run` trains it through the three phases).
    pub learns: bool,
    /// What it needs from the environment, for example `lane feature: wave`.
    pub needs: Vec<String>,
    /// The default configuration as commented TOML; every field documented.
    pub config_schema: String,
    /// Controllers: how many environments it drives at once (`--envs`; its batch methods);
    /// 0 or 1 = one. (ABI 0.2.1; a manifest of an older plugin reads as 1.)
    pub max_envs: u32,
}

/// The manifest as it crosses the boundary (see the module docs).
#[repr(C)]
#[derive(StableAbi)]
#[sabi(kind(Prefix(prefix_ref = ManifestAbi_Ref)))]
pub struct ManifestAbi {
    pub name: RStr<'static>,
    pub kind: &'static NonExhaustiveFor<PluginKind>,
    pub version: RStr<'static>,
    pub description: RStr<'static>,
    pub learns: bool,
    pub needs: RSlice<'static, RStr<'static>>,
    #[sabi(last_prefix_field)]
    pub config_schema: RStr<'static>,
    /// Appended in ABI 0.2.1.
    pub max_envs: u32,
}

/// A manifest whose role the reading side does not know.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownKind;

impl Manifest {
    /// The boundary form. Leaks its few strings (prefix types are `'static`); the host reads a
    /// library's manifest once per command.
    pub fn to_abi(&self) -> ManifestAbi_Ref {
        fn leak(s: &str) -> RStr<'static> {
            RStr::from_str(Box::leak(s.to_owned().into_boxed_str()))
        }
        let needs: Vec<RStr<'static>> = self.needs.iter().map(|s| leak(s)).collect();
        ManifestAbi {
            name: leak(&self.name),
            kind: Box::leak(Box::new(NonExhaustive::new(self.kind))),
            version: leak(&self.version),
            description: leak(&self.description),
            learns: self.learns,
            needs: RSlice::from_slice(Box::leak(needs.into_boxed_slice())),
            config_schema: leak(&self.config_schema),
            max_envs: self.max_envs,
        }
        .leak_into_prefix()
    }

    /// Reads the boundary form; fails when the role is one this build does not know.
    pub fn from_abi(m: ManifestAbi_Ref) -> Result<Manifest, UnknownKind> {
        let kind = *m.kind().as_enum().map_err(|_| UnknownKind)?;
        Ok(Manifest {
            name: m.name().to_string(),
            kind,
            version: m.version().to_string(),
            description: m.description().to_string(),
            learns: m.learns(),
            needs: m.needs().iter().map(|s| s.to_string()).collect(),
            config_schema: m.config_schema().to_string(),
            max_envs: m.max_envs().unwrap_or(1).max(1),
        })
    }
}
