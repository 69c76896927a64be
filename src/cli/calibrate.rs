//! `epicycle calibrate`: the paper's threshold procedure for a user's gearbox.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

use super::simulate::SimArgs;
use super::{BackendArgs, Outcome};
use epicycle::geometry::Fault;
use epicycle::plan::DiagnosisConfig;
use epicycle::simulate::study::{markdown_table, run_study, thresholds_toml, StudyConfig};

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub sim: SimArgs,
    /// Write the thresholds here as TOML ([gearbox] copied from the input, [thresholds]
    /// calibrated): `diagnose --gearbox` reads it. Default: print only.
    #[arg(long, value_name = "FILE.toml")]
    pub output: Option<PathBuf>,
    /// Keep the simulated archives in this folder (default: a temporary one).
    #[arg(long, value_name = "DIR")]
    pub keep: Option<PathBuf>,
    /// Fault locations to simulate and take the thresholds over (comma-separated). A location
    /// whose 10 % and 40 % runs the simulation does not separate at these settings makes the
    /// whole calibration refuse, so leave it out to calibrate the others.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "ring,sun,planet"
    )]
    pub locations: Vec<super::simulate::FaultArg>,
    #[command(flatten)]
    pub backend: BackendArgs,
}

pub fn run(args: CalibrateArgs) -> Result<Outcome> {
    let base = args.sim.config()?;
    let locations: Vec<Fault> = args
        .locations
        .iter()
        .filter_map(|&l| super::simulate::fault_of(l))
        .collect();
    anyhow::ensure!(
        !locations.is_empty(),
        "--locations needs ring, sun or planet"
    );
    let mut study = StudyConfig {
        seed: args.sim.seed,
        ..StudyConfig::calibration(base.clone())
    };
    study.cases.retain(|(f, _)| locations.contains(f));
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let dir = args
        .keep
        .clone()
        .unwrap_or_else(|| tmp.path().to_path_buf());
    let backend = args.backend.open()?;
    let result = run_study(&study, &dir, &DiagnosisConfig::default(), backend.as_ref())?;
    eprint!("{}", markdown_table(&result));
    let t = result.thresholds(&locations)?;
    let header = format!(
        "Calibrated by epicycle calibrate: 10 % and 40 % local stiffness loss at {}, {} s records \
         at {} Hz, {} dB SNR, {} rpm.",
        locations
            .iter()
            .map(|f| f.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        base.duration_s,
        base.sample_rate_hz,
        base.snr_db,
        base.input_rpm
    );
    let toml = thresholds_toml(&header, &base.gearbox, &t);
    match &args.output {
        Some(p) => {
            std::fs::write(p, &toml).with_context(|| format!("writing {}", p.display()))?;
            println!(
                "wrote {}: alarm {:.3}, moderate {:.3}, severe {:.3}",
                p.display(),
                t.alarm,
                t.moderate,
                t.severe
            );
        }
        None => print!("{toml}"),
    }
    Ok(Outcome::Clean)
}
