//! `epicycle study paper`: the paper's simulation study (section 4) end to end.

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use std::path::PathBuf;

use super::simulate::SimArgs;
use super::{BackendArgs, Outcome};
use epicycle::method::geometry::Fault;
use epicycle::simulate::study::{
    calibration_lines, markdown_table, run_study, StudyConfig, PAPER_MODERATE, PAPER_SEVERE,
};

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum StudyName {
    /// Section 4: healthy baseline, sun (and ring, planet) faults at 10/35/40/65 % loss.
    Paper,
}

#[derive(Args, Debug)]
pub struct StudyArgs {
    #[arg(value_enum)]
    pub study: StudyName,
    /// Folder for the archives, the table (study.md) and the figures.
    #[arg(long, value_name = "DIR", default_value = "study-paper")]
    pub output: PathBuf,
    /// Healthy records in the baseline.
    #[arg(long, default_value_t = 2)]
    pub baseline_records: usize,
    /// Records per faulty case.
    #[arg(long, default_value_t = 1)]
    pub records: usize,
    #[command(flatten)]
    pub sim: SimArgs,
    #[command(flatten)]
    pub backend: BackendArgs,
}

pub fn run(args: StudyArgs) -> Result<Outcome> {
    let StudyName::Paper = args.study;
    let base = args.sim.config()?;
    let study = StudyConfig {
        baseline_records: args.baseline_records,
        records_per_case: args.records,
        seed: args.sim.seed,
        ..StudyConfig::paper(base)
    };
    // Refused before anything is simulated: an empty archive would fail only after all of
    // it, and its leftovers block the rerun.
    study.check()?;
    let diagnosis = args.sim.checked_diagnosis(&study.base)?;
    let backend = args.backend.open()?;
    check_output_folder(&args.output, &study)?;
    let mut result = run_study(&study, &args.output, &diagnosis, backend.as_ref())?;
    let calibration = result.calibrate(&Fault::ALL)?;
    let thresholds = calibration.thresholds();
    if let Ok(t) = &thresholds {
        result.regrade(*t, &diagnosis, backend.as_ref())?;
    }
    let table = markdown_table(&result);
    let mut text = format!(
        "# epicycle study paper\n\n{} records of {} samples ({} s at {} Hz), {} dB SNR, baseline of {} healthy records; {:.0} s of signal simulated and diagnosed in {:.0} s.\n\n`found` uses the default thresholds (alarm 0.2, the paper's moderate {PAPER_MODERATE} and severe {PAPER_SEVERE}); `found, calibrated thresholds` diagnoses the same archives again with the thresholds below.\n\n{table}\n{}",
        result.rows.iter().map(|r| r.found.len()).sum::<usize>() + args.baseline_records,
        result.n_samples,
        study.base.duration_s,
        study.base.sample_rate_hz,
        study.base.snr_db,
        args.baseline_records,
        result.simulated_s,
        result.wall_s,
        calibration_lines(&calibration),
    );
    if let Err(e) = &thresholds {
        text.push_str(&format!("\nNo calibrated thresholds: {e}\n"));
    }
    print!("{text}");
    let md = args.output.join("study.md");
    std::fs::write(&md, &text).with_context(|| format!("writing {}", md.display()))?;
    match epicycle::simulate::figures::study_figures(&result, &diagnosis, &args.output) {
        Ok(files) => {
            for f in files {
                eprintln!("epicycle: wrote {}", f.display());
            }
        }
        Err(e) => eprintln!("epicycle: warning: figures not drawn: {e}"),
    }
    Ok(Outcome::Clean)
}

/// A folder a study wrote before (its study.md) is written again; any other that holds a file
/// of one of the archives' names is the user's, and that file would be lost.
fn check_output_folder(out: &std::path::Path, study: &StudyConfig) -> Result<()> {
    let present = epicycle::simulate::study::archives_present(study, out);
    anyhow::ensure!(
        present.is_empty() || out.join("study.md").is_file(),
        "{} already holds {}, which the study would write over, and no study.md of an earlier \
         study; choose an empty or new folder for --output (or remove those files)",
        out.display(),
        present.join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_earlier_studys_folder_is_written_again_and_a_users_is_not() {
        let study = StudyConfig::paper(epicycle::simulate::SimConfig::paper());
        let dir = tempfile::tempdir().unwrap();
        assert!(check_output_folder(dir.path(), &study).is_ok());
        std::fs::write(dir.path().join("baseline.h5"), "mine").unwrap();
        let e = check_output_folder(dir.path(), &study)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("already holds baseline.h5, which the study"),
            "{e}"
        );
        std::fs::write(dir.path().join("study.md"), "# epicycle study paper").unwrap();
        assert!(check_output_folder(dir.path(), &study).is_ok());
    }
}
