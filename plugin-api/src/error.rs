//! The error every plugin call can return across the boundary.
use abi_stable::nonexhaustive_enum::{NonExhaustive, NonExhaustiveFor};
use abi_stable::std_types::RString;
use abi_stable::StableAbi;
use std::fmt;

/// What went wrong, coarsely, so the host can word its message.
///
/// Non-exhaustive across the boundary: a plugin built against a later ABI patch may return a
/// kind this host does not know, which reads as [`ErrorKind::Other`].
#[repr(u8)]
#[derive(StableAbi, Debug, Clone, Copy, PartialEq, Eq)]
#[sabi(kind(WithNonExhaustive(size = 8, traits(Debug, Clone, PartialEq, Eq))))]
#[non_exhaustive]
pub enum ErrorKind {
    /// The plugin's configuration is invalid (unknown field, value out of range, bad TOML).
    Config,
    /// The environment does not fit the plugin (wrong feature set, action counts, shapes).
    Incompatible,
    /// A checkpoint could not be written or read.
    Checkpoint,
    /// The plugin panicked; the export macro caught it.
    Panic,
    /// Anything else.
    Other,
}

/// An error raised by a plugin, naming the plugin.
#[repr(C)]
#[derive(StableAbi, Debug, Clone, PartialEq, Eq)]
pub struct PluginError {
    /// Plugin name, filled in by the export macro.
    pub plugin: RString,
    kind: NonExhaustiveFor<ErrorKind>,
    pub message: RString,
}

impl PluginError {
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        PluginError { plugin: RString::new(), kind: NonExhaustive::new(kind), message: RString::from(message.into()) }
    }
    pub fn config(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Config, message)
    }
    pub fn incompatible(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Incompatible, message)
    }
    pub fn checkpoint(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Checkpoint, message)
    }
    pub fn other(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Other, message)
    }

    /// The kind; one this build does not know (from a newer plugin) is `Other`.
    pub fn kind(&self) -> ErrorKind {
        self.kind.as_enum().copied().unwrap_or(ErrorKind::Other)
    }
}

impl fmt::Display for PluginError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = match self.kind() {
            ErrorKind::Config => "invalid configuration: ",
            ErrorKind::Incompatible => "incompatible environment: ",
            ErrorKind::Checkpoint => "checkpoint: ",
            ErrorKind::Panic => "panicked: ",
            _ => "",
        };
        if self.plugin.is_empty() {
            write!(f, "{what}{}", self.message)
        } else {
            write!(f, "plugin `{}` {what}{}", self.plugin, self.message)
        }
    }
}

impl std::error::Error for PluginError {}
