//! `epicycle baseline build`: measure a healthy archive once and save its line magnitudes.

use anyhow::Result;
use clap::{Args, Subcommand};
use std::path::PathBuf;

use super::diagnose::SourceArgs;
use super::{BackendArgs, GearboxArgs, Outcome};
use epicycle::fleet::baseline::{measure, SavedBaseline};

#[derive(Args, Debug)]
pub struct BaselineArgs {
    #[command(subcommand)]
    pub command: BaselineCommand,
}

#[derive(Subcommand, Debug)]
pub enum BaselineCommand {
    /// Measure a healthy archive and write a saved baseline (JSON) that `diagnose --baseline`
    /// takes in place of the archive.
    Build(BuildArgs),
}

#[derive(Args, Debug)]
pub struct BuildArgs {
    /// Archive of healthy records of one gearbox.
    #[arg(value_name = "HEALTHY.h5")]
    pub input: PathBuf,
    /// Where to write the saved baseline (.json).
    #[arg(long, short, value_name = "BASELINE.json")]
    pub output: PathBuf,
    /// Serve records as coarse as this bin spacing (Hz), e.g. shorter records than the
    /// baseline's; the default is the baseline records' own spacing.
    #[arg(long, value_name = "HZ")]
    pub resolution: Option<f64>,
    #[command(flatten)]
    pub gearbox: GearboxArgs,
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub backend: BackendArgs,
}

pub fn run(args: BaselineArgs) -> Result<Outcome> {
    match args.command {
        BaselineCommand::Build(a) => build(a),
    }
}

fn build(args: BuildArgs) -> Result<Outcome> {
    anyhow::ensure!(
        epicycle::fleet::baseline::is_saved(&args.output),
        "the saved baseline is JSON: name the output *.json, not {}",
        args.output.display()
    );
    let (gearbox, config) = args.gearbox.resolve()?;
    let backend = args.backend.open()?;
    let options = args.source.options(gearbox);
    let (reference, source, skipped) = measure(
        &args.input,
        &options,
        &config,
        backend.as_ref(),
        args.resolution,
    )?;
    for e in &skipped {
        eprintln!("epicycle: warning: baseline record skipped: {e}");
    }
    for w in reference.plan.warnings() {
        eprintln!("epicycle: warning: {w}");
    }
    let saved = SavedBaseline::new(&reference, source.sample_rate_hz, source.reader.n_samples());
    saved.save(&args.output)?;
    eprintln!(
        "epicycle: wrote {} ({} lines from {} healthy records; serves records resolving {:.5} Hz or finer)",
        args.output.display(),
        saved.lines.len(),
        saved.records,
        saved.resolution_hz
    );
    Ok(if skipped.is_empty() {
        Outcome::Clean
    } else {
        Outcome::SomeFailed
    })
}
