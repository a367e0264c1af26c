//! `host plugins`: list the libraries beside the host, or inspect the given ones.
use anyhow::{bail, Result};
use std::path::PathBuf;

use host::plugin::{kind_name, PluginLibrary};

pub fn run(paths: &[String]) -> Result<()> {
    let targets: Vec<PathBuf> = if paths.is_empty() {
        host::plugin::discover()
    } else {
        paths.iter().map(|p| host::plugin::resolve(p)).collect::<Result<_, _>>()?
    };
    if targets.is_empty() {
        println!("no plugins found in {:?}", host::plugin::search_dirs());
        return Ok(());
    }
    let mut failed = 0;
    for path in &targets {
        match PluginLibrary::open(path) {
            Ok(lib) => {
                let m = &lib.manifest;
                let learns = if m.learns { ", learns" } else { "" };
                println!("{} {} ({}, plugin-api {}{learns})", m.name, m.version, kind_name(m.kind), lib.abi_version);
                println!("  {}", m.description);
                println!("  file: {}", lib.path.display());
                if !m.needs.is_empty() {
                    println!("  needs: {}", m.needs.iter().map(|s| s.as_str()).collect::<Vec<_>>().join("; "));
                }
                if !paths.is_empty() && !m.config_schema.is_empty() {
                    println!("  default config:");
                    for line in m.config_schema.lines() {
                        println!("    {line}");
                    }
                }
            }
            // Listing keeps going past libraries that are not plugins (rl-common's deps, say).
            Err(e) => {
                if !paths.is_empty() {
                    failed += 1;
                    eprintln!("error: {e}");
                }
            }
        }
    }
    if failed > 0 {
        bail!("{failed} of {} libraries could not be loaded", targets.len());
    }
    Ok(())
}
