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
    super::check_output_folder(&args.output, "the baseline")?;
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
    print_alarms(&saved);
    Ok(if skipped.is_empty() {
        Outcome::Clean
    } else {
        Outcome::SomeFailed
    })
}

/// The healthy spread and the alarms learnt from it, or why there are none.
fn print_alarms(saved: &SavedBaseline) {
    use epicycle::method::alarm::AlarmSource;
    let fmt = |v: [f64; 3]| format!("ring {:.3}, sun {:.3}, planet {:.3}", v[0], v[1], v[2]);
    let spread = |scores: &[Vec<Option<f64>>; 3]| {
        ["ring", "sun", "planet"]
            .iter()
            .zip(scores)
            .map(|(h, s)| {
                let v: Vec<String> = s
                    .iter()
                    .map(|x| x.map_or("-".into(), |x| format!("{x:.3}")))
                    .collect();
                format!("{h} [{}]", v.join(" "))
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    match (&saved.spread, &saved.alarms) {
        (Some(s), Some(a))
            if a.alr_source == AlarmSource::Baseline
                || a.envelope_source == AlarmSource::Baseline =>
        {
            eprintln!(
                "epicycle: healthy spread (each record against the median of the others): ALR {}; envelope {}",
                spread(&s.alr),
                spread(&s.envelope)
            );
            eprintln!(
                "epicycle: alarms learnt from {} records: ALR {}; envelope {}",
                a.records,
                fmt(a.alr),
                fmt(a.envelope)
            );
        }
        (_, a) => eprintln!(
            "epicycle: alarms: the fixed levels ({}), not learnt: {}",
            a.map_or("default".into(), |a| format!(
                "ALR {}; envelope {}",
                fmt(a.alr),
                fmt(a.envelope)
            )),
            if saved.records < 3 {
                format!("{} healthy records, fewer than 3", saved.records)
            } else {
                "learning is off, or the alarms are fixed in the settings".into()
            }
        ),
    }
}
