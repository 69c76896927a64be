//! The paper's simulation study (section 4) and the threshold calibration it recommends: simulate
//! a healthy baseline and local faults of given stiffness loss, diagnose them with the ordinary
//! pipeline, and read the ALR under each hypothesis.

use rayon::prelude::*;
use std::path::{Path, PathBuf};

use super::{simulate_records, write_simulated, LocalFault, SimConfig};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::geometry::Fault;
use crate::indicator::{Location, Severity, Thresholds};
use crate::pipeline::{run_job, Job, SourceOptions};
use crate::plan::DiagnosisConfig;

/// The paper's reported values (section 4.2-4.3).
pub const PAPER_ALR_35: f64 = 0.99;
pub const PAPER_ALR_65: f64 = 1.28;
pub const PAPER_MODERATE: f64 = 0.34;
pub const PAPER_SEVERE: f64 = 1.09;

/// What to simulate.
#[derive(Clone, Debug)]
pub struct StudyConfig {
    pub base: SimConfig,
    pub baseline_records: usize,
    pub healthy_records: usize,
    pub records_per_case: usize,
    /// (location, stiffness loss) of every faulty case.
    pub cases: Vec<(Fault, f64)>,
    pub seed: u64,
}

impl StudyConfig {
    /// Section 4: sun faults at 10, 35, 40 and 65 % (the paper's), ring and planet faults at
    /// the same losses (ours, so each location gets its thresholds too).
    pub fn paper(base: SimConfig) -> Self {
        let losses = [0.10, 0.35, 0.40, 0.65];
        StudyConfig {
            base,
            baseline_records: 2,
            healthy_records: 1,
            records_per_case: 1,
            cases: [Fault::Sun, Fault::Ring, Fault::Planet]
                .iter()
                .flat_map(|&f| losses.iter().map(move |&l| (f, l)))
                .collect(),
            seed: 1,
        }
    }

    /// Calibration: 10 % and 40 % at each location.
    pub fn calibration(base: SimConfig) -> Self {
        StudyConfig {
            cases: Fault::ALL
                .iter()
                .flat_map(|&f| [0.10, 0.40].into_iter().map(move |l| (f, l)))
                .collect(),
            ..StudyConfig::paper(base)
        }
    }
}

/// One case of the study: its mean ALR under each hypothesis and the diagnosis of its records.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyRow {
    pub fault: Option<Fault>,
    pub loss: f64,
    /// Mean ALR over the case's records, ring, sun, planet.
    pub alr: [f64; 3],
    /// Diagnoses of the records (location, severity).
    pub found: Vec<(Location, Severity)>,
    pub file: PathBuf,
}

/// All rows, and the archives they came from.
#[derive(Clone, Debug)]
pub struct StudyResult {
    pub rows: Vec<StudyRow>,
    pub baseline: PathBuf,
    pub n_samples: usize,
    pub simulated_s: f64,
    pub wall_s: f64,
}

impl StudyResult {
    pub fn row(&self, fault: Fault, loss: f64) -> Option<&StudyRow> {
        self.rows
            .iter()
            .find(|r| r.fault == Some(fault) && (r.loss - loss).abs() < 1e-9)
    }

    /// Thresholds as the paper derived them: moderate from the 10 % runs, severe from the 40 %
    /// runs, each under the fault's own hypothesis. With several locations, the moderate
    /// threshold is the largest 10 % ALR (so every 10 % fault reads incipient) and the severe
    /// one the smallest 40 % ALR (so every 40 % fault reads severe); the alarm level is 1.5×
    /// the largest ALR of the healthy test records, kept below the moderate threshold.
    pub fn thresholds(&self, locations: &[Fault]) -> Result<Thresholds> {
        let own = |f: Fault, loss: f64| {
            self.row(f, loss).map(|r| r.alr[f.index()]).ok_or_else(|| {
                Error::parameter(
                    "calibration",
                    format!("no {f} run at {:.0} % loss", loss * 100.0),
                )
            })
        };
        let mut moderate = 0.0f64;
        let mut severe = f64::INFINITY;
        for &f in locations {
            moderate = moderate.max(own(f, 0.10)?);
            severe = severe.min(own(f, 0.40)?);
        }
        let healthy = self
            .rows
            .iter()
            .filter(|r| r.fault.is_none())
            .flat_map(|r| r.alr)
            .fold(0.0f64, f64::max);
        // A 40 % fault that reads no higher than a healthy record gives no threshold at all.
        if !(moderate < severe) || severe <= healthy {
            return Err(Error::parameter(
                "calibration",
                format!(
                    "the 10 % runs reach ALR {moderate:.3}, a 40 % run only {severe:.3} and a \
                     healthy record {healthy:.3}: this gearbox's ALR does not separate the \
                     severities at these settings (try longer records or a higher SNR)"
                ),
            ));
        }
        let alarm = (1.5 * healthy).min(moderate);
        let t = Thresholds {
            alarm,
            moderate,
            severe,
            ..Thresholds::default()
        };
        t.validate()?;
        Ok(t)
    }
}

fn case_name(fault: Option<Fault>, loss: f64) -> String {
    match fault {
        None => "healthy".into(),
        Some(f) => format!("{f}-{:02.0}", loss * 100.0),
    }
}

/// Simulates every case into `dir`, diagnoses them against the simulated baseline on
/// `backend`, and returns one row per case.
pub fn run_study(
    study: &StudyConfig,
    dir: &Path,
    diagnosis: &DiagnosisConfig,
    backend: &dyn Backend,
) -> Result<StudyResult> {
    let t0 = std::time::Instant::now();
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    // Check every case before simulating any.
    study.base.layout()?;
    for &(f, loss) in &study.cases {
        SimConfig {
            fault: Some(LocalFault {
                location: f,
                stiffness_loss: loss,
                planet: 0,
            }),
            ..study.base.clone()
        }
        .layout()?;
    }
    let baseline = dir.join("baseline.h5");
    let mut all_cases: Vec<(Option<Fault>, f64)> = Vec::new();
    if study.healthy_records > 0 {
        all_cases.push((None, 0.0));
    }
    all_cases.extend(study.cases.iter().map(|&(f, l)| (Some(f), l)));
    // Every case in parallel (each also parallel over its records): 2 cores stay busy.
    let simulated: Vec<Result<(SimConfig, Vec<super::SimRecord>)>> = std::iter::once(None)
        .chain(all_cases.iter().map(Some))
        .enumerate()
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(k, case)| {
            let config = SimConfig {
                fault: case.and_then(|&(fault, loss)| {
                    fault.map(|f| LocalFault {
                        location: f,
                        stiffness_loss: loss,
                        planet: 0,
                    })
                }),
                ..study.base.clone()
            };
            let count = match case {
                None => study.baseline_records,
                Some((None, _)) => study.healthy_records,
                Some(_) => study.records_per_case,
            };
            let recs = simulate_records(&config, count, study.seed + 1000 * k as u64)?;
            Ok((config, recs))
        })
        .collect();
    let mut simulated = simulated.into_iter();
    let (config, records) = simulated.next().expect("baseline")?;
    write_simulated(&baseline, &config, &records)?;
    let mut inputs: Vec<(Option<Fault>, f64, PathBuf)> = Vec::new();
    for (&(fault, loss), sim) in all_cases.iter().zip(simulated) {
        let (config, recs) = sim?;
        let path = dir.join(format!("{}.h5", case_name(fault, loss)));
        write_simulated(&path, &config, &recs)?;
        inputs.push((fault, loss, path));
    }
    let paths: Vec<PathBuf> = inputs.iter().map(|i| i.2.clone()).collect();
    let job = Job {
        baseline: Some(&baseline),
        baseline_map: None,
        inputs: &paths,
        options: SourceOptions {
            chunk_records: 8,
            ..SourceOptions::default()
        },
        config: diagnosis.clone(),
        skip: None,
    };
    let mut outcomes = Vec::new();
    run_job(&job, backend, |o| outcomes.push(o))?;
    let mut rows = Vec::new();
    for (fault, loss, path) in inputs {
        let mut sum = [0.0; 3];
        let mut found = Vec::new();
        for o in outcomes.iter().filter(|o| o.file == path) {
            let d = o.result.as_ref().map_err(|e| Error::Simulation {
                reason: format!("diagnosing the simulated records failed: {e}"),
            })?;
            for (s, a) in sum.iter_mut().zip(&d.alr) {
                *s += a.value;
            }
            found.push((d.location, d.severity));
        }
        let n = found.len().max(1) as f64;
        rows.push(StudyRow {
            fault,
            loss,
            alr: sum.map(|s| s / n),
            found,
            file: path,
        });
    }
    Ok(StudyResult {
        rows,
        baseline,
        n_samples: study.base.n_samples(),
        simulated_s: study.base.duration_s
            * (study.baseline_records
                + study.healthy_records
                + study.cases.len() * study.records_per_case) as f64,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The study as a Markdown table beside the paper's values.
pub fn markdown_table(result: &StudyResult) -> String {
    let mut s = String::from(
        "| case | stiffness loss | ALR ring | ALR sun | ALR planet | found | paper (own hypothesis) |\n\
         | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in &result.rows {
        let paper = match (r.fault, (r.loss * 100.0).round() as i64) {
            (Some(Fault::Sun), 35) => format!("{PAPER_ALR_35} (others ≈ 0)"),
            (Some(Fault::Sun), 65) => format!("{PAPER_ALR_65} (others ≈ 0)"),
            (Some(Fault::Sun), 10) => format!("{PAPER_MODERATE} (threshold)"),
            (Some(Fault::Sun), 40) => format!("{PAPER_SEVERE} (threshold)"),
            (None, _) => "0".into(),
            _ => "—".into(),
        };
        let found: Vec<String> = r
            .found
            .iter()
            .map(|(l, s)| format!("{} {}", l.name(), s.name()))
            .collect();
        s.push_str(&format!(
            "| {} | {:.0} % | {:.3} | {:.3} | {:.3} | {} | {} |\n",
            r.fault.map_or("healthy", |f| f.name()),
            r.loss * 100.0,
            r.alr[0],
            r.alr[1],
            r.alr[2],
            found.join(", "),
            paper
        ));
    }
    s
}
