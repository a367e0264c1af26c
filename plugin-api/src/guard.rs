//! The panic guard the export macros wrap every plugin object in.
use abi_stable::std_types::{RErr, ROk, RResult};
use std::panic::{catch_unwind, AssertUnwindSafe};

use crate::{ErrorKind, PluginError};

/// Turns a caught panic payload into an error.
pub fn panic_error(plugin: &str, payload: Box<dyn std::any::Any + Send>) -> PluginError {
    let text = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "non-string panic payload".into());
    let mut e = PluginError::new(ErrorKind::Panic, text);
    e.plugin = plugin.into();
    e
}

/// A plugin object behind a panic guard. After a panic it refuses every further call: its state
/// may be half-updated.
pub struct Guarded<C> {
    inner: C,
    name: String,
    poisoned: bool,
}

impl<C> Guarded<C> {
    pub fn new(inner: C, name: String) -> Self {
        Guarded { inner, name, poisoned: false }
    }

    fn name_error(&self, mut e: PluginError) -> PluginError {
        e.plugin = self.name.as_str().into();
        e
    }

    fn poisoned_error(&self) -> PluginError {
        self.name_error(PluginError::new(ErrorKind::Panic, "called again after an earlier panic"))
    }

    pub(crate) fn call_mut<R>(&mut self, f: impl FnOnce(&mut C) -> Result<R, PluginError>) -> RResult<R, PluginError> {
        if self.poisoned {
            return RErr(self.poisoned_error());
        }
        match catch_unwind(AssertUnwindSafe(|| f(&mut self.inner))) {
            Ok(Ok(v)) => ROk(v),
            Ok(Err(e)) => RErr(self.name_error(e)),
            Err(payload) => {
                self.poisoned = true;
                RErr(panic_error(&self.name, payload))
            }
        }
    }

    pub(crate) fn call_ref<R>(&self, f: impl FnOnce(&C) -> Result<R, PluginError>) -> RResult<R, PluginError> {
        if self.poisoned {
            return RErr(self.poisoned_error());
        }
        match catch_unwind(AssertUnwindSafe(|| f(&self.inner))) {
            Ok(Ok(v)) => ROk(v),
            Ok(Err(e)) => RErr(self.name_error(e)),
            Err(payload) => RErr(panic_error(&self.name, payload)),
        }
    }
}
