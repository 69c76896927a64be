//! Argument definitions and dispatch.

mod baseline;
mod bench;
mod calibrate;
mod demo;
mod diagnose;
mod inspect;
mod merge;
mod model;
mod progress;
mod simulate;
mod study;
mod synth;

use anyhow::Result;
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

use epicycle::method::config::ConfigFile;
use epicycle::method::geometry::GearboxSpec;
use epicycle::method::plan::DiagnosisConfig;

/// Finds and names damaged gear teeth in planetary gearboxes from one ring-mounted
/// accelerometer (Hong, Qu, Dhupia et al., "Vibration based diagnosis for planetary
/// gearboxes using an analytical model").
///
/// The analytical model (eqs 1-5) predicts the sidebands of a ring, sun and planet fault from
/// the tooth counts; a comb filter on those lines, with kurtosis-chosen bandwidths, extracts
/// their magnitudes; the ALR (eq 6) against a healthy baseline locates the fault (largest
/// ALR) and grades it (0.34 / 1.09 by default).
#[derive(Parser, Debug)]
#[command(name = "epicycle", version, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Print the kinematics and the predicted line templates of a gear set.
    Model(model::ModelArgs),
    /// Diagnose every record of HDF5 archives against a healthy baseline archive.
    Diagnose(diagnose::DiagnoseArgs),
    /// Save a healthy archive's line magnitudes as a baseline (`baseline build`).
    Baseline(baseline::BaselineArgs),
    /// Merge shard reports (`diagnose --shard K/N`) into the report of a single run.
    Merge(merge::MergeArgs),
    /// Generate a labelled synthetic fleet, diagnose it, and print truth against diagnosis.
    Demo(demo::DemoArgs),
    /// Write synthetic archives from the analytical model (the bundled datasets come from here).
    Synth(synth::SynthArgs),
    /// Show what an archive holds and what `diagnose` would read from it.
    Inspect(inspect::InspectArgs),
    /// Measure records/s and the time of each stage on synthetic records.
    Bench(bench::BenchArgs),
    /// Write records from the lumped-parameter dynamic model (paper section 4.1).
    Simulate(simulate::SimulateArgs),
    /// Reproduce a study of the paper (section 4: `paper`) and draw its figures.
    Study(study::StudyArgs),
    /// Simulate 10 % and 40 % stiffness loss at each location and write severity thresholds.
    Calibrate(calibrate::CalibrateArgs),
    /// Internal: read one archive for a parent `diagnose` (see `epicycle::fleet::ingest`).
    #[command(name = "__read-worker", hide = true)]
    ReadWorker(ReadWorkerArgs),
}

#[derive(Args, Debug)]
pub struct ReadWorkerArgs {
    pub file: PathBuf,
    pub layout_json: String,
    /// A scratch file (in shared memory) the records are written to instead of the pipe.
    #[arg(long)]
    pub scratch: Option<PathBuf>,
}

/// The command line, parsed with negative numbers as values on every (sub)command
/// (`--snr-db -5`, and `--alarm -1` reaching the option's own check): clap does not pass
/// the setting down to subcommands itself.
pub fn parse() -> Cli {
    use clap::{CommandFactory, FromArgMatches};
    fn negatives(c: clap::Command) -> clap::Command {
        c.allow_negative_numbers(true).mut_subcommands(negatives)
    }
    let matches = negatives(Cli::command()).get_matches();
    Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
}

pub enum Outcome {
    Clean,
    SomeFailed,
}

/// Refuses an output whose folder does not exist, before any work: a run of minutes should
/// not end on it. `what` names the output ("the report", "the baseline").
pub fn check_output_folder(path: &std::path::Path, what: &str) -> Result<()> {
    // `x.json/` reads as `x.json` to Path, and would fail only when written, after the run.
    let names_folder = path.as_os_str().as_encoded_bytes().ends_with(b"/") || path.is_dir();
    if names_folder {
        anyhow::bail!(
            "cannot write {what} {}: that names a folder, not a file",
            path.display()
        );
    }
    // A device, FIFO or socket is refused now; a link is written through, to its target.
    let target = epicycle::fleet::atomic::output_target(path)
        .map_err(|e| anyhow::anyhow!("cannot write {what} to {e}"))?;
    match target.parent() {
        Some(dir) if !dir.as_os_str().is_empty() && !dir.is_dir() => anyhow::bail!(
            "cannot write {what} {}: the folder {} does not exist",
            path.display(),
            dir.display()
        ),
        _ => Ok(()),
    }
}

/// Refuses an output that is one of the files the run reads: it is replaced when the run ends,
/// so `--output fleet.h5` would put the report where the archive was.
pub fn check_not_an_input<'a>(
    path: &std::path::Path,
    what: &str,
    inputs: impl IntoIterator<Item = &'a std::path::Path>,
) -> Result<()> {
    let Some(out) = resolved(path) else {
        return Ok(());
    };
    for input in inputs {
        if resolved(input).is_some_and(|i| i == out) {
            anyhow::bail!(
                "cannot write {what} to {}: it is {}, which this run reads",
                path.display(),
                input.display()
            );
        }
    }
    Ok(())
}

/// Refuses two outputs of one run that name the same file: the second would replace the first.
pub fn check_distinct_outputs(
    (a, what_a): (&std::path::Path, &str),
    (b, what_b): (&std::path::Path, &str),
) -> Result<()> {
    if resolved(a).is_some_and(|x| Some(x) == resolved(b)) {
        anyhow::bail!(
            "{what_a} {} and {what_b} {} are the same file: the second would replace the first",
            a.display(),
            b.display()
        );
    }
    Ok(())
}

/// The file a path names, links and `.`/`..` resolved, for a file that may not exist yet (its
/// folder does: see [`check_output_folder`]).
fn resolved(path: &std::path::Path) -> Option<std::path::PathBuf> {
    if let Ok(p) = std::fs::canonicalize(path) {
        return Some(p);
    }
    let name = path.file_name()?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    Some(std::fs::canonicalize(dir).ok()?.join(name))
}

pub fn run(cli: Cli) -> Result<Outcome> {
    match cli.command {
        Command::Model(a) => model::run(a),
        Command::Diagnose(a) => diagnose::run(a),
        Command::Baseline(a) => baseline::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Merge(a) => merge::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Study(a) => study::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::ReadWorker(a) => {
            let (stdin, stdout) = (std::io::stdin(), std::io::stdout());
            // A parent that went away is no failure of ours.
            let _ = epicycle::fleet::ingest::serve(
                &a.file,
                &a.layout_json,
                a.scratch.as_deref(),
                &mut stdin.lock(),
                &mut std::io::BufWriter::with_capacity(1 << 20, stdout.lock()),
            );
            Ok(Outcome::Clean)
        }
    }
}

/// Gear set given on the command line, or by a TOML file.
#[derive(Args, Debug, Clone, Default)]
pub struct GearboxArgs {
    /// Ring (annulus) teeth Na.
    #[arg(long, requires_all = ["sun", "planet", "planets"])]
    pub ring: Option<u32>,
    /// Sun teeth Ns.
    #[arg(long, requires_all = ["ring", "planet", "planets"])]
    pub sun: Option<u32>,
    /// Planet teeth Np.
    #[arg(long, requires_all = ["ring", "sun", "planets"])]
    pub planet: Option<u32>,
    /// Number of planets P.
    #[arg(long, requires_all = ["ring", "sun", "planet"])]
    pub planets: Option<u32>,
    /// Planet angles in degrees, comma-separated (default: equally spaced).
    #[arg(long, value_delimiter = ',', requires = "ring")]
    pub planet_angles: Option<Vec<f64>>,
    /// TOML file with a [gearbox] section and optional [thresholds], [model], [comb], [speed].
    #[arg(long, value_name = "FILE.toml")]
    pub gearbox: Option<PathBuf>,
}

impl GearboxArgs {
    /// The gear set from the flags (which win) or the file, and the file's configuration.
    pub fn resolve(&self) -> Result<(Option<GearboxSpec>, DiagnosisConfig)> {
        let file = match &self.gearbox {
            // Both name the file: unknown keys of `[simulation]` too, which `simulate` reads.
            Some(p) => {
                let file = ConfigFile::load(p)?;
                epicycle::simulate::parameters::load_simulation_file(p)?;
                file
            }
            None => ConfigFile::default(),
        };
        let from_flags = match (self.ring, self.sun, self.planet, self.planets) {
            (Some(r), Some(s), Some(p), Some(n)) => Some(GearboxSpec {
                ring_teeth: r,
                sun_teeth: s,
                planet_teeth: p,
                planets: n,
                planet_angles_deg: self.planet_angles.clone(),
            }),
            _ => None,
        };
        // A gear set of the flags that is not one is said here (the settings file's is, as
        // it is read): later it would read as the fault of whichever archive or baseline met
        // it first.
        if let Some(g) = &from_flags {
            if let Err(e) = epicycle::method::geometry::Gearbox::new(g.clone()) {
                anyhow::bail!("--ring/--sun/--planet/--planets: {e}");
            }
        }
        Ok((from_flags.or(file.gearbox), file.diagnosis))
    }
}

/// Severity thresholds and alarm level; override the defaults or the TOML file.
#[derive(Args, Debug, Clone, Default)]
pub struct ThresholdArgs {
    /// Largest ALR below which a record is healthy, for every hypothesis. Without it the alarms
    /// are learnt from the baseline's healthy spread when it has at least 3 records, and are
    /// 0.2 otherwise.
    #[arg(long)]
    pub alarm: Option<f64>,
    /// ALR above which a fault is moderate rather than incipient [default: 0.34, the paper's];
    /// for locations without their own `[thresholds.LOCATION]` grades.
    #[arg(long)]
    pub moderate: Option<f64>,
    /// ALR from which a fault is severe [default: 1.09, the paper's]; for locations without
    /// their own grades.
    #[arg(long)]
    pub severe: Option<f64>,
}

impl ThresholdArgs {
    pub fn apply(&self, config: &mut DiagnosisConfig) {
        let t = &mut config.thresholds;
        if let Some(v) = self.alarm {
            t.alarm = v;
            config.alarms.fixed_alr = true;
        }
        if let Some(v) = self.moderate {
            t.moderate = v;
        }
        if let Some(v) = self.severe {
            t.severe = v;
        }
    }
}

/// Where the comb band search and the ALR run.
#[derive(Args, Debug, Clone)]
pub struct BackendArgs {
    /// `auto`: a hardware GPU if there is one, else the CPU (rayon); `gpu`: any GPU adapter,
    /// a CPU one such as Mesa's lavapipe included, and an error if there is none; `cpu`: rayon.
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendKind,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendKind {
    Auto,
    Cpu,
    Gpu,
}

impl BackendArgs {
    /// Opens the backend and says which one runs, on stderr.
    pub fn open(&self) -> Result<Box<dyn epicycle::backend::Backend>> {
        use epicycle::backend::{select, BackendChoice};
        let choice = match self.backend {
            BackendKind::Auto => BackendChoice::Auto,
            BackendKind::Cpu => BackendChoice::Cpu,
            BackendKind::Gpu => BackendChoice::Gpu,
        };
        let warn: epicycle::backend::Warn =
            std::sync::Arc::new(|m: &str| eprintln!("epicycle: warning: {m}"));
        let backend = select(choice, warn)?;
        eprintln!("epicycle: backend: {}", backend.name());
        Ok(backend)
    }
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputFormat {
    Table,
    Json,
    Csv,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_that_names_a_folder_is_refused_before_the_run() {
        let dir = tempfile::tempdir().unwrap();
        let slash = dir.path().join("x.json/");
        let e = check_output_folder(&slash, "the report").unwrap_err();
        assert!(e.to_string().contains("names a folder"), "{e}");
        let e = check_output_folder(dir.path(), "the report").unwrap_err();
        assert!(e.to_string().contains("names a folder"), "{e}");
        check_output_folder(&dir.path().join("x.json"), "the report").unwrap();
        let e = check_output_folder(&dir.path().join("no/x.json"), "the report").unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
    }

    #[test]
    fn an_output_that_is_an_input_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("fleet.h5");
        std::fs::write(&input, b"archive").unwrap();
        // The same file by another spelling, and through a link.
        let other = dir.path().join(".").join("fleet.h5");
        let link = dir.path().join("link.h5");
        std::os::unix::fs::symlink(&input, &link).unwrap();
        for out in [&input, &other, &link] {
            let e = check_not_an_input(out, "the report", [input.as_path()]).unwrap_err();
            assert!(e.to_string().contains("which this run reads"), "{e}");
        }
        let fresh = dir.path().join("report.h5");
        check_not_an_input(&fresh, "the report", [input.as_path()]).unwrap();
        std::fs::write(&fresh, b"old report").unwrap();
        check_not_an_input(&fresh, "the report", [input.as_path()]).unwrap();
        assert_eq!(std::fs::read(&input).unwrap(), b"archive");
    }

    #[test]
    fn two_outputs_naming_one_file_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let report = dir.path().join("r.json");
        let same = dir.path().join(".").join("r.json");
        // Neither exists yet.
        let e = check_distinct_outputs((&report, "the report"), (&same, "the summary"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("are the same file"), "{e}");
        let summary = dir.path().join("r.summary.json");
        check_distinct_outputs((&report, "the report"), (&summary, "the summary")).unwrap();
        // An output not written yet that will be an input's file.
        let e = check_not_an_input(&same, "the report", [report.as_path()]).unwrap_err();
        assert!(e.to_string().contains("which this run reads"), "{e}");
    }
}
