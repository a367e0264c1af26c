//! Plugin configuration: TOML text from the host, parsed into the plugin's own struct.
use crate::PluginError;
use serde::de::DeserializeOwned;

/// Parses `text` (TOML; empty means all defaults) into `T`. Declare `T` with
/// `#[serde(deny_unknown_fields, default)]` so typos are errors and omitted fields take the
/// paper's defaults.
pub fn parse_config<T: DeserializeOwned>(text: &str) -> Result<T, PluginError> {
    toml::from_str(text).map_err(|e| PluginError::config(e.message().to_string() + &span_note(text, e.span())))
}

fn span_note(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    match span {
        Some(r) if r.start < text.len() => {
            let line = text[..r.start].matches('\n').count() + 1;
            // The line itself names the field, which serde's message may not (unknown variants).
            let content = text.lines().nth(line - 1).unwrap_or("").trim();
            format!(" (config line {line}: {content})")
        }
        _ => String::new(),
    }
}

/// Fails with a config error unless `ok`.
pub fn check(ok: bool, message: impl FnOnce() -> String) -> Result<(), PluginError> {
    if ok {
        Ok(())
    } else {
        Err(PluginError::config(message()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct C {
        mode: Mode,
    }
    #[derive(serde::Deserialize, Debug)]
    #[serde(rename_all = "lowercase")]
    enum Mode {
        Max,
    }

    #[test]
    fn errors_quote_the_offending_line() {
        let e = parse_config::<C>("\nmode = \"sum\"\n").unwrap_err();
        assert!(e.message.contains("config line 2: mode = \"sum\""), "{e}");
    }
}
