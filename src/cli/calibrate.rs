//! `epicycle calibrate`: the paper's threshold procedure for a user's gearbox.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

use super::simulate::SimArgs;
use super::{BackendArgs, Outcome};
use epicycle::method::geometry::Fault;
use epicycle::simulate::study::{
    calibration_lines, markdown_table, run_study, thresholds_toml, StudyConfig,
};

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
    /// Fault locations to simulate and calibrate (comma-separated). Each gets its own grades
    /// (`[thresholds.LOCATION]`). A location whose 10 % and 40 % runs do not separate at these
    /// settings gets none, is reported, and makes the exit status 2; the others are written.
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
    if let Some(out) = &args.output {
        super::check_output_folder(out, "the thresholds")?;
    }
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
    if let Some(keep) = &args.keep {
        check_keep_folder(keep, &study)?;
    }
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let dir = args
        .keep
        .clone()
        .unwrap_or_else(|| tmp.path().to_path_buf());
    let backend = args.backend.open()?;
    let diagnosis = args.sim.diagnosis()?;
    let mut result = run_study(&study, &dir, &diagnosis, backend.as_ref())?;
    let calibration = result.calibrate(&locations)?;
    let thresholds = calibration.thresholds();
    // The check of the thresholds: the same archives diagnosed with them (10 % runs read
    // incipient or healthy, 40 % runs severe).
    if let Ok(t) = &thresholds {
        result.regrade(*t, &diagnosis, backend.as_ref())?;
    }
    eprint!(
        "{}\n{}",
        markdown_table(&result),
        calibration_lines(&calibration)
    );
    let t = thresholds?;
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
    let mut toml = thresholds_toml(&header, &base.gearbox, &calibration, &t);
    if let Some(path) = &args.sim.gearbox {
        toml = with_settings_of(path, toml)?;
    }
    match &args.output {
        Some(p) => {
            write_whole(p, &toml)?;
            println!("wrote {}: alarm {:.3}", p.display(), t.alarm);
            for f in Fault::ALL {
                if let Some(g) = t.own_grades(f) {
                    println!("  {f}: moderate {:.3}, severe {:.3}", g.moderate, g.severe);
                }
            }
        }
        None => print!("{toml}"),
    }
    let mut outcome = Outcome::Clean;
    for (f, why) in calibration.failures() {
        eprintln!("epicycle: error: {f} not calibrated (the common grades apply to it): {why}");
        outcome = Outcome::SomeFailed;
    }
    Ok(outcome)
}

/// Refuses a `--keep` folder that holds a file the run would write: the archives are written
/// over whatever has their name, and the user's own `baseline.h5` would be lost.
fn check_keep_folder(keep: &std::path::Path, study: &StudyConfig) -> Result<()> {
    if keep.exists() && !keep.is_dir() {
        anyhow::bail!(
            "cannot keep the simulated archives in {}: it is a file, not a folder",
            keep.display()
        );
    }
    let taken = epicycle::simulate::study::archives_present(study, keep);
    anyhow::ensure!(
        taken.is_empty(),
        "cannot keep the simulated archives in {}: it already holds {}, which calibrate would \
         overwrite; choose an empty or new folder for --keep",
        keep.display(),
        taken.join(", ")
    );
    Ok(())
}

/// `toml` with the other sections of the user's gearbox file (`[comb]`, `[model]`,
/// `[simulation]`, ...) put in after its header comment: the thresholds hold only for the
/// settings they were calibrated with, so `diagnose --gearbox` on the written file must use
/// them too. First, so that no copied key falls into one of our tables.
fn with_settings_of(path: &std::path::Path, toml: String) -> Result<String> {
    let text = epicycle::error::read_text_file(path)?;
    let mut table: toml::Table = text
        .parse()
        .with_context(|| format!("reading {}", path.display()))?;
    table.remove("gearbox");
    table.remove("thresholds");
    if table.is_empty() {
        return Ok(toml);
    }
    let copied = toml::to_string(&table).context("writing the copied settings")?;
    let (header, rest) = toml.split_once('\n').unwrap_or((&toml, ""));
    Ok(format!(
        "{header}\n# Settings copied from {}: the thresholds were calibrated with them.\n{copied}\n{rest}",
        path.display()
    ))
}

/// Writes `text` to a temporary file beside `path` and renames it over `path`, so an
/// interrupted run leaves no half-written thresholds file.
fn write_whole(path: &std::path::Path, text: &str) -> Result<()> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
    tmp.write_all(text.as_bytes())
        .and_then(|_| tmp.as_file().sync_all())
        .with_context(|| format!("writing {}", path.display()))?;
    tmp.persist(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
