//! `epicycle calibrate`: the paper's threshold procedure for a user's gearbox.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

use super::simulate::SimArgs;
use super::{BackendArgs, Outcome};
use epicycle::method::geometry::Fault;
use epicycle::method::indicator::{Location, Severity};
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
    /// Records per fault case (and at least 3 healthy test records). The grades are read
    /// over them: moderate is the highest 10 % record, severe the lowest 40 % record, so one
    /// noise draw does not set them. Each record costs one more simulation.
    #[arg(long, default_value_t = DEFAULT_RECORDS)]
    pub records: usize,
    #[command(flatten)]
    pub backend: BackendArgs,
}

/// Records per case by default: 3 gives a spread to read the grades over, at about twice
/// the time of 1 (23 records simulated instead of 11 for three locations).
pub const DEFAULT_RECORDS: usize = 3;

/// Rounds of calibrating and re-diagnosing: the alarm moves the shared lines' attribution,
/// so a healthy record's score under the calibrated alarm can differ from its first one.
const ROUNDS: usize = 3;

pub fn run(args: CalibrateArgs) -> Result<Outcome> {
    if let Some(out) = &args.output {
        super::check_output_folder(out, "the thresholds")?;
        super::check_not_an_input(out, "the thresholds", args.sim.gearbox.as_deref())?;
    }
    anyhow::ensure!(
        args.records >= 1,
        "--records must be at least 1: each fault case needs a record to calibrate from"
    );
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
    let default = StudyConfig::calibration(base.clone());
    let mut study = StudyConfig {
        seed: args.sim.seed,
        records_per_case: args.records,
        healthy_records: default.healthy_records.max(args.records),
        ..default
    };
    study.cases.retain(|(f, _)| locations.contains(f));
    if let Some(keep) = &args.keep {
        check_keep_folder(keep, &study)?;
    }
    let diagnosis = args.sim.checked_diagnosis(&base)?;
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let dir = args
        .keep
        .clone()
        .unwrap_or_else(|| tmp.path().to_path_buf());
    let backend = args.backend.open()?;
    let mut result = run_study(&study, &dir, &diagnosis, backend.as_ref())?;
    // Calibrate, then check: the same archives diagnosed with the thresholds (healthy records
    // read healthy, 10 % runs incipient or healthy, 40 % runs severe). The alarm follows the
    // healthy scores under both thresholds, so a round can raise it; stop when it holds.
    let mut calibration = result.calibrate(&locations)?;
    let mut thresholds = calibration.thresholds();
    for round in 0..=ROUNDS {
        let Ok(t) = &thresholds else { break };
        result.regrade(*t, &diagnosis, backend.as_ref())?;
        let next = result.calibrate(&locations)?;
        if round == ROUNDS || next.alarm <= calibration.alarm {
            break;
        }
        calibration = next;
        thresholds = calibration.thresholds();
    }
    eprint!(
        "{}\n{}",
        markdown_table(&result),
        calibration_lines(&calibration)
    );
    let t = thresholds?;
    let mut outcome = Outcome::Clean;
    let flagged: usize = result
        .rows
        .iter()
        .filter(|r| r.fault.is_none())
        .flat_map(|r| &r.regraded)
        .filter(|(l, _)| *l != Location::Healthy)
        .count();
    if flagged > 0 {
        eprintln!(
            "epicycle: error: {flagged} of the healthy test records read faulty with the \
             calibrated thresholds (alarm {:.3}): the healthy records do not settle at these \
             settings (try longer records, a higher SNR or more --records)",
            t.alarm
        );
        outcome = Outcome::SomeFailed;
    }
    for r in result
        .rows
        .iter()
        .filter(|r| r.fault.is_some() && (r.loss - 0.40).abs() < 1e-9)
    {
        let f = r.fault.map(Location::from);
        let missed = r
            .regraded
            .iter()
            .filter(|(l, s)| Some(*l) != f || *s != Severity::Severe)
            .count();
        if missed > 0 {
            eprintln!(
                "epicycle: warning: {missed} of the {} 40 % {} records read other than {} \
                 severe with the calibrated thresholds",
                r.regraded.len(),
                r.fault.map_or("healthy", |f| f.name()),
                r.fault.map_or("healthy", |f| f.name()),
            );
        }
    }
    let header = format!(
        "Calibrated by epicycle calibrate: 10 % and 40 % local stiffness loss at {}, {} record(s) \
         per case of {} s at {} Hz, {} dB SNR, {} rpm, {}.",
        locations
            .iter()
            .map(|f| f.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        study.records_per_case,
        base.duration_s,
        base.sample_rate_hz,
        base.snr_db,
        base.input_rpm,
        base.fixed_stage
            .as_ref()
            .map_or("no fixed-axis stage".to_string(), |f| format!(
                "fixed-axis {}/{}",
                f.wheel_teeth, f.pinion_teeth
            ))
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
