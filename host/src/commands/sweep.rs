//! `host sweep` and `host aggregate`.
use anyhow::{bail, Result};
use std::path::PathBuf;

use host::aggregate::Options;
use host::sweep::{Engine, SweepOptions};

use crate::{AggregateArgs, BootstrapArgs, EngineArg, SweepAction, SweepArgs};

fn options(b: &BootstrapArgs) -> Result<Options> {
    if b.resamples == 0 {
        bail!("--resamples must be at least 1");
    }
    Ok(Options { resamples: b.resamples, seed: b.bootstrap_seed })
}

pub fn run(a: SweepArgs) -> Result<()> {
    if let Some(SweepAction::Status { file, out }) = &a.action {
        print!("{}", host::sweep::status(file, out.as_deref())?);
        return Ok(());
    }
    let Some(file) = &a.file else { bail!("give the sweep file: host sweep SWEEP.toml") };
    let engine = match a.engine {
        EngineArg::Local => Engine::Local,
        EngineArg::Slurm => Engine::Slurm,
    };
    if a.dry_run && engine != Engine::Slurm {
        bail!("--dry-run writes Slurm batch scripts: use it with --engine slurm (--plan prints the jobs)");
    }
    if a.jobs.is_some() && engine != Engine::Local {
        bail!("--jobs is for --engine local; Slurm's [slurm] max_parallel limits the array");
    }
    host::sweep::run(
        file,
        &SweepOptions {
            engine,
            plan_only: a.plan,
            dry_run: a.dry_run,
            at_once: a.jobs,
            aggregate: options(&a.bootstrap)?,
            out: a.out.clone(),
        },
    )
}

pub fn aggregate(a: AggregateArgs) -> Result<()> {
    let out = match (&a.out, a.dirs.as_slice()) {
        (Some(o), _) => o.clone(),
        (None, [one]) if one.join(host::sweep::plan::PLAN).is_file() => one.join("aggregate"),
        _ => PathBuf::from("out/aggregate"),
    };
    let md = host::aggregate::run(&a.dirs, &out, &options(&a.bootstrap)?)?;
    print!("{}", std::fs::read_to_string(&md)?);
    eprintln!("aggregate written to {}", md.display());
    Ok(())
}
