//! The paper's simulation study (section 4) and the threshold calibration it recommends: simulate
//! a healthy baseline and local faults of given stiffness loss, diagnose them with the ordinary
//! pipeline, and read the ALR under each hypothesis.

use rayon::prelude::*;
use std::path::{Path, PathBuf};

use super::{simulate_records_for, write_simulated, LocalFault, SimConfig};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::fleet::pipeline::{run_job, Job};
use crate::fleet::source::SourceOptions;
use crate::method::geometry::Fault;
use crate::method::indicator::{Grades, Location, Severity, Thresholds};
use crate::method::plan::DiagnosisConfig;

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

    /// Calibration: 10 % and 40 % at each location, and 3 healthy test records, since the
    /// alarm level follows the largest healthy ALR and one record is a thin sample of it.
    pub fn calibration(base: SimConfig) -> Self {
        StudyConfig {
            healthy_records: 3,
            cases: Fault::ALL
                .iter()
                .flat_map(|&f| [0.10, 0.40].into_iter().map(move |l| (f, l)))
                .collect(),
            ..StudyConfig::paper(base)
        }
    }

    /// Refuses record counts that would leave an archive empty (`diagnose` refuses those),
    /// naming the option, before anything is simulated.
    pub fn check(&self) -> Result<()> {
        if self.baseline_records == 0 {
            return Err(Error::parameter(
                "--baseline-records",
                "must be at least 1: the baseline archive would hold no record",
            ));
        }
        if self.records_per_case == 0 && !self.cases.is_empty() {
            return Err(Error::parameter(
                "--records",
                "must be at least 1: each fault case's archive would hold no record",
            ));
        }
        Ok(())
    }
}

/// One case of the study: its mean ALR under each hypothesis and the diagnosis of its records.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyRow {
    pub fault: Option<Fault>,
    pub loss: f64,
    /// Mean ALR over the case's records, ring, sun, planet: each record's score, the ALR its
    /// location and severity follow (the larger of the exclusive lines' ALR and the attributed
    /// shared lines', [`crate::method::indicator::evidence`]); 0 where a hypothesis is not assessable.
    pub alr: [f64; 3],
    /// Diagnoses of the records (location, severity).
    pub found: Vec<(Location, Severity)>,
    /// Each record's score under each hypothesis (0 where not assessable), as in `found`.
    pub scores: Vec<[f64; 3]>,
    /// The same records diagnosed with other thresholds ([`StudyResult::regrade`]), if done.
    pub regraded: Vec<(Location, Severity)>,
    /// Their scores under those thresholds (the alarm moves the shared lines' attribution).
    pub rescores: Vec<[f64; 3]>,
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

    /// The paper's threshold procedure, per location: each location's moderate grade from
    /// its 10 % runs and severe grade from its 40 % runs, under its own hypothesis. The alarm
    /// level is 1.5× the largest score of any one healthy test record, under any hypothesis
    /// (after [`StudyResult::regrade`], under either thresholds: the alarm moves the shared
    /// lines' attribution). Per location because each hypothesis's ALR averages its own
    /// lines: at the paper's box a 10 % ring fault reads higher than a 40 % planet fault, so
    /// no one pair of grades serves all three.
    ///
    /// With several records per case, moderate is the highest 10 % record and severe the
    /// lowest 40 % record: every run of the calibration then reads as its case should (10 %
    /// at most incipient, 40 % severe), not only the average one. A location whose lowest
    /// 40 % record does not rise above the alarm level, or whose highest 10 % record reads no
    /// lower than it, gets no grades (its entry says why). A 10 % run under the alarm level
    /// (undetectable at these settings) puts the moderate grade at the alarm: any detection
    /// there is then worse than 10 % loss.
    pub fn calibrate(&self, locations: &[Fault]) -> Result<Calibration> {
        let healthy = self
            .rows
            .iter()
            .filter(|r| r.fault.is_none())
            .flat_map(|r| r.scores.iter().chain(&r.rescores))
            .flatten()
            .copied()
            .reduce(f64::max)
            .ok_or_else(|| Error::parameter("calibration", "no healthy test record"))?;
        let alarm = 1.5 * healthy;
        let mut out = Calibration {
            alarm,
            healthy,
            locations: Vec::new(),
        };
        for &f in locations {
            // The [lowest, highest] own-hypothesis score of the case's records.
            let own = |loss: f64| {
                self.row(f, loss)
                    .map(|r| {
                        r.scores
                            .iter()
                            .map(|s| s[f.index()])
                            .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
                                [lo.min(v), hi.max(v)]
                            })
                    })
                    .filter(|r| r[0] <= r[1])
                    .ok_or_else(|| {
                        Error::parameter(
                            "calibration",
                            format!("no {f} run at {:.0} % loss", loss * 100.0),
                        )
                    })
            };
            let (range_10, range_40) = (own(0.10)?, own(0.40)?);
            let (alr_10, alr_40) = (range_10[1], range_40[0]);
            let runs = |loss: u32, which: &str, v: f64| match self.row(f, loss as f64 / 100.0) {
                Some(r) if r.scores.len() > 1 => {
                    format!(
                        "the {which} of the {} {loss} % {f} runs reads ALR {v:.3}",
                        r.scores.len()
                    )
                }
                _ => format!("the {loss} % {f} fault reads ALR {v:.3}"),
            };
            let grades = if !(alr_40 > alarm) {
                Err(format!(
                    "{}, not above the alarm level {alarm:.3} (1.5 × the largest healthy test \
                     record's, {healthy:.3}): the simulated {f} fault does not show at these \
                     settings (try longer records or a higher SNR)",
                    runs(40, "lowest", alr_40)
                ))
            } else if !(alr_10 < alr_40) {
                Err(format!(
                    "{}, no lower than the lowest 40 % score, {alr_40:.3}: the runs do not separate \
                     the severities at these settings",
                    runs(10, "highest", alr_10),
                ))
            } else {
                Ok(Grades {
                    moderate: alr_10.max(alarm),
                    severe: alr_40,
                })
            };
            out.locations.push(LocationCalibration {
                fault: f,
                alr_10,
                alr_40,
                range_10,
                range_40,
                grades,
            });
        }
        Ok(out)
    }
}

/// What the 10 % and 40 % runs give ([`StudyResult::calibrate`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    pub alarm: f64,
    /// The largest score of any one healthy test record, any hypothesis.
    pub healthy: f64,
    pub locations: Vec<LocationCalibration>,
}

/// One location's runs and its grades, or why it has none.
#[derive(Clone, Debug, PartialEq)]
pub struct LocationCalibration {
    pub fault: Fault,
    /// The highest own-hypothesis score of the 10 % records, and the lowest of the 40 % ones.
    pub alr_10: f64,
    pub alr_40: f64,
    /// [lowest, highest] own-hypothesis score of the 10 % and of the 40 % records.
    pub range_10: [f64; 2],
    pub range_40: [f64; 2],
    pub grades: std::result::Result<Grades, String>,
}

impl LocationCalibration {
    /// The 10 % run reads under the alarm level: its grade is the alarm level itself.
    pub fn undetected_at_10(&self, alarm: f64) -> bool {
        self.alr_10 < alarm
    }
}

impl Calibration {
    /// The thresholds to diagnose with: the alarm level, each calibrated location's own
    /// grades, and as the common grades (for locations without their own) the sun's, the
    /// paper's location, or else the first calibrated location's. An error when no location
    /// could be calibrated.
    pub fn thresholds(&self) -> Result<Thresholds> {
        let calibrated: Vec<(Fault, Grades)> = self
            .locations
            .iter()
            .filter_map(|l| l.grades.as_ref().ok().map(|g| (l.fault, *g)))
            .collect();
        let common = calibrated
            .iter()
            .find(|c| c.0 == Fault::Sun)
            .or(calibrated.first())
            .map(|c| c.1)
            .ok_or_else(|| {
                let why: Vec<String> = self
                    .locations
                    .iter()
                    .filter_map(|l| l.grades.as_ref().err().cloned())
                    .collect();
                Error::parameter(
                    "calibration",
                    format!("no location could be calibrated: {}", why.join("; ")),
                )
            })?;
        let mut t = Thresholds {
            alarm: self.alarm,
            moderate: common.moderate,
            severe: common.severe,
            ..Thresholds::default()
        };
        for (f, g) in calibrated {
            t.set_grades(f, Some(g));
        }
        t.validate()?;
        Ok(t)
    }

    /// The locations that got no grades, with the reason.
    pub fn failures(&self) -> impl Iterator<Item = (Fault, &str)> {
        self.locations
            .iter()
            .filter_map(|l| l.grades.as_ref().err().map(|e| (l.fault, e.as_str())))
    }
}

fn case_name(fault: Option<Fault>, loss: f64) -> String {
    match fault {
        None => "healthy".into(),
        Some(f) => format!("{f}-{:02.0}", loss * 100.0),
    }
}

/// The archives [`run_study`] writes into its folder: the baseline, the healthy case (when
/// there is one) and one per fault case.
pub fn archive_names(study: &StudyConfig) -> Vec<String> {
    let mut names = vec!["baseline.h5".to_string()];
    if study.healthy_records > 0 {
        names.push(format!("{}.h5", case_name(None, 0.0)));
    }
    names.extend(
        study
            .cases
            .iter()
            .map(|&(f, loss)| format!("{}.h5", case_name(Some(f), loss))),
    );
    names
}

/// Those of [`archive_names`] that `dir` already holds (any kind of file, links too).
pub fn archives_present(study: &StudyConfig, dir: &Path) -> Vec<String> {
    archive_names(study)
        .into_iter()
        .filter(|n| std::fs::symlink_metadata(dir.join(n)).is_ok())
        .collect()
}

/// Simulates every case into `dir` (over any archive of the same name: callers check
/// [`archives_present`]), diagnoses them against the simulated baseline on `backend`, and
/// returns one row per case.
pub fn run_study(
    study: &StudyConfig,
    dir: &Path,
    diagnosis: &DiagnosisConfig,
    backend: &dyn Backend,
) -> Result<StudyResult> {
    let t0 = std::time::Instant::now();
    // Check every case before simulating any (or creating the folder): a study that failed
    // after its simulations would leave archives that block its rerun.
    study.check()?;
    study.base.layout()?;
    study.base.check_diagnosable(diagnosis)?;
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
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        error: source,
    })?;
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
            let recs =
                simulate_records_for(&config, count, study.seed + 1000 * k as u64, diagnosis)?;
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
    let diagnosed = diagnose_cases(&baseline, &paths, diagnosis, backend)?;
    let rows = inputs
        .into_iter()
        .zip(diagnosed)
        .map(|((fault, loss, file), (alr, found, scores))| StudyRow {
            fault,
            loss,
            alr,
            found,
            scores,
            regraded: Vec::new(),
            rescores: Vec::new(),
            file,
        })
        .collect();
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

/// Diagnoses every file against `baseline`: per file, the mean ALR under each hypothesis,
/// and the (location, severity) and scores of each record.
fn diagnose_cases(
    baseline: &Path,
    paths: &[PathBuf],
    diagnosis: &DiagnosisConfig,
    backend: &dyn Backend,
) -> Result<Vec<CaseDiagnosis>> {
    let job = Job {
        baseline: Some(baseline),
        baseline_map: None,
        inputs: paths,
        options: SourceOptions {
            chunk_records: 8,
            ..SourceOptions::default()
        },
        config: diagnosis.clone(),
        skip: None,
    };
    let mut outcomes = Vec::new();
    run_job(&job, backend, |o| outcomes.push(o))?;
    paths
        .iter()
        .map(|path| {
            let mut sum = [0.0; 3];
            let mut found = Vec::new();
            let mut scores = Vec::new();
            for o in outcomes.iter().filter(|o| &o.file == path) {
                let d = o.result.as_ref().map_err(|e| Error::Simulation {
                    reason: format!("diagnosing the simulated records failed: {e}"),
                })?;
                let score = d.evidence.each_ref().map(|e| e.score.unwrap_or(0.0));
                for (s, v) in sum.iter_mut().zip(score) {
                    *s += v;
                }
                found.push((d.location, d.severity));
                scores.push(score);
            }
            let n = found.len().max(1) as f64;
            Ok((sum.map(|s| s / n), found, scores))
        })
        .collect()
}

type CaseDiagnosis = ([f64; 3], Vec<(Location, Severity)>, Vec<[f64; 3]>);

impl StudyResult {
    /// Diagnoses the study's archives again with `thresholds` (calibrated ones, say) and
    /// records what each case's records are then found to be (`StudyRow::regraded`). A real
    /// diagnosis, not a relabelling: the alarm level also decides which hypotheses count as
    /// unchanged for the shared lines.
    pub fn regrade(
        &mut self,
        thresholds: Thresholds,
        diagnosis: &DiagnosisConfig,
        backend: &dyn Backend,
    ) -> Result<()> {
        let t0 = std::time::Instant::now();
        let config = DiagnosisConfig {
            thresholds,
            ..diagnosis.clone()
        };
        let paths: Vec<PathBuf> = self.rows.iter().map(|r| r.file.clone()).collect();
        let diagnosed = diagnose_cases(&self.baseline, &paths, &config, backend)?;
        for (row, (_, found, scores)) in self.rows.iter_mut().zip(diagnosed) {
            row.regraded = found;
            row.rescores = scores;
        }
        self.wall_s += t0.elapsed().as_secs_f64();
        Ok(())
    }
}

/// The study as a Markdown table beside the paper's values, with a column of the regraded
/// diagnoses when [`StudyResult::regrade`] was run.
pub fn markdown_table(result: &StudyResult) -> String {
    let regraded = result.rows.iter().any(|r| !r.regraded.is_empty());
    let mut s = String::from("| case | stiffness loss | ALR ring | ALR sun | ALR planet | found |");
    if regraded {
        s.push_str(" found, calibrated thresholds |");
    }
    s.push_str(" paper (own hypothesis) |\n| --- | --- | --- | --- | --- | --- |");
    if regraded {
        s.push_str(" --- |");
    }
    s.push_str(" --- |\n");
    let names = |found: &[(Location, Severity)]| {
        found
            .iter()
            .map(|(l, s)| match l {
                Location::Healthy => "healthy".to_string(),
                _ => format!("{} {}", l.name(), s.name()),
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    for r in &result.rows {
        let paper = match (r.fault, (r.loss * 100.0).round() as i64) {
            (Some(Fault::Sun), 35) => format!("{PAPER_ALR_35} (others ≈ 0)"),
            (Some(Fault::Sun), 65) => format!("{PAPER_ALR_65} (others ≈ 0)"),
            (Some(Fault::Sun), 10) => format!("{PAPER_MODERATE} (threshold)"),
            (Some(Fault::Sun), 40) => format!("{PAPER_SEVERE} (threshold)"),
            (None, _) => "0".into(),
            _ => "—".into(),
        };
        s.push_str(&format!(
            "| {} | {:.0} % | {:.3} | {:.3} | {:.3} | {} |",
            r.fault.map_or("healthy", |f| f.name()),
            r.loss * 100.0,
            r.alr[0],
            r.alr[1],
            r.alr[2],
            names(&r.found),
        ));
        if regraded {
            s.push_str(&format!(" {} |", names(&r.regraded)));
        }
        s.push_str(&format!(" {paper} |\n"));
    }
    s
}

/// The calibration as Markdown lines: the alarm level and each location's grades (or why it
/// has none), the sun's beside the paper's.
pub fn calibration_lines(c: &Calibration) -> String {
    let mut s = format!(
        "Thresholds from the 10 % and 40 % runs, per location (alarm {:.3} = 1.5 × the largest \
         score of any one healthy test record, {:.3}; moderate is the highest 10 % record, \
         severe the lowest 40 % record):\n\n",
        c.alarm, c.healthy
    );
    for l in &c.locations {
        let paper = if l.fault == Fault::Sun {
            format!(" (paper: moderate {PAPER_MODERATE}, severe {PAPER_SEVERE})")
        } else {
            String::new()
        };
        match &l.grades {
            Ok(g) => {
                s.push_str(&format!(
                    "- {}: moderate {:.3}, severe {:.3}{paper}",
                    l.fault, g.moderate, g.severe
                ));
                if l.range_10[0] < l.range_10[1] || l.range_40[0] < l.range_40[1] {
                    s.push_str(&format!(
                        " (10 % records {:.3}-{:.3}, 40 % records {:.3}-{:.3})",
                        l.range_10[0], l.range_10[1], l.range_40[0], l.range_40[1]
                    ));
                }
                if l.undetected_at_10(c.alarm) {
                    s.push_str(&format!(
                        "; the 10 % run reads {:.3}, under the alarm, so moderate is the alarm \
                         level: a {} fault that is detected at all is past 10 % loss",
                        l.alr_10, l.fault
                    ));
                }
                s.push('\n');
            }
            Err(e) => s.push_str(&format!("- {}: not calibrated: {e}{paper}\n", l.fault)),
        }
    }
    s
}

/// The file `calibrate` writes: `[gearbox]` and the calibrated `[thresholds]` with one
/// `[thresholds.LOCATION]` per calibrated location, which `diagnose --gearbox` reads
/// ([`crate::method::config::ConfigFile`]). Full precision: a 40 % run sits exactly on its severe
/// grade and must read severe.
pub fn thresholds_toml(
    header: &str,
    g: &crate::method::geometry::GearboxSpec,
    c: &Calibration,
    t: &Thresholds,
) -> String {
    let mut toml = format!(
        "# {header}\n[gearbox]\nring_teeth = {}\nsun_teeth = {}\nplanet_teeth = {}\nplanets = {}\n",
        g.ring_teeth, g.sun_teeth, g.planet_teeth, g.planets
    );
    if let Some(a) = &g.planet_angles_deg {
        toml.push_str(&format!("planet_angles_deg = {a:?}\n"));
    }
    toml.push_str(&format!(
        "\n# Common grades, for locations without their own: the sun's when calibrated.\n\
         [thresholds]\nalarm = {:?}\nmoderate = {:?}\nsevere = {:?}\n",
        t.alarm, t.moderate, t.severe
    ));
    for l in &c.locations {
        match &l.grades {
            Ok(g) => toml.push_str(&format!(
                "\n# {}: ALR {:?} at 10 % loss (highest record){}, {:?} at 40 % (lowest).\n[thresholds.{}]\nmoderate = {:?}\nsevere = {:?}\n",
                l.fault,
                l.alr_10,
                if l.undetected_at_10(c.alarm) {
                    " (under the alarm: moderate is the alarm level)"
                } else {
                    ""
                },
                l.alr_40,
                l.fault,
                g.moderate,
                g.severe
            )),
            Err(e) => toml.push_str(&format!(
                "\n# {}: not calibrated, the common grades apply: {e}\n",
                l.fault
            )),
        }
    }
    toml
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The archives a study writes are those a folder is checked for, links and all.
    #[test]
    fn archives_present_are_the_studys_own_names() {
        let study = StudyConfig::calibration(SimConfig::paper());
        let names = archive_names(&study);
        assert_eq!(names.len(), 2 + 6, "{names:?}");
        assert!(names.contains(&"baseline.h5".into()) && names.contains(&"sun-40.h5".into()));
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("sun-40.h5"), "mine").unwrap();
        std::fs::write(dir.path().join("notes.txt"), "mine").unwrap();
        std::os::unix::fs::symlink("/nowhere", dir.path().join("healthy.h5")).unwrap();
        assert_eq!(
            archives_present(&study, dir.path()),
            ["healthy.h5", "sun-40.h5"]
        );
    }

    fn result(cases: &[(Fault, f64, f64)], healthy: f64) -> StudyResult {
        let row = |fault, loss, alr| StudyRow {
            fault,
            loss,
            alr,
            found: Vec::new(),
            scores: vec![alr],
            regraded: Vec::new(),
            rescores: Vec::new(),
            file: PathBuf::new(),
        };
        let mut rows = vec![row(None, 0.0, [healthy, 0.0, 0.0])];
        for &(f, a10, a40) in cases {
            let own = |a: f64| {
                let mut v = [0.01; 3];
                v[f.index()] = a;
                v
            };
            rows.push(row(Some(f), 0.10, own(a10)));
            rows.push(row(Some(f), 0.40, own(a40)));
        }
        StudyResult {
            rows,
            baseline: PathBuf::new(),
            n_samples: 0,
            simulated_s: 0.0,
            wall_s: 0.0,
        }
    }

    /// What `calibrate` writes, `diagnose --gearbox` reads back unchanged, per location.
    #[test]
    fn calibrated_thresholds_round_trip_through_the_gearbox_file() {
        let c = result(
            &[
                (Fault::Ring, 0.2021, 0.5473),
                (Fault::Sun, 0.0, 0.6170000000000001),
                (Fault::Planet, 0.0, 0.02),
            ],
            0.0621,
        )
        .calibrate(&Fault::ALL)
        .unwrap();
        let t = c.thresholds().unwrap();
        let mut g = crate::method::geometry::GearboxSpec::paper_simulation();
        g.planet_angles_deg = Some(vec![0.0, 91.5, 180.0, 271.5]);
        let text = thresholds_toml("calibrated", &g, &c, &t);
        let file = crate::method::config::ConfigFile::parse(&text).unwrap();
        assert_eq!(file.gearbox.as_ref(), Some(&g), "{text}");
        assert_eq!(file.diagnosis.thresholds, t, "{text}");
        assert!(text.contains("# planet: not calibrated"), "{text}");
    }

    #[test]
    fn each_location_is_graded_by_its_own_10_and_40_percent_runs() {
        let c = result(
            &[(Fault::Ring, 0.2, 0.55), (Fault::Planet, 0.11, 0.13)],
            0.06,
        )
        .calibrate(&[Fault::Ring, Fault::Planet])
        .unwrap();
        assert!((c.alarm - 0.09).abs() < 1e-12, "{c:?}");
        let t = c.thresholds().unwrap();
        let ring = t.own_grades(Fault::Ring).unwrap();
        let planet = t.own_grades(Fault::Planet).unwrap();
        assert_eq!((ring.moderate, ring.severe), (0.2, 0.55));
        assert_eq!((planet.moderate, planet.severe), (0.11, 0.13));
        // No sun run: the sun has no grades of its own, and the common ones are the first
        // calibrated location's.
        assert_eq!(t.own_grades(Fault::Sun), None);
        assert_eq!(t.grades(Fault::Sun), ring);
        // A location without runs is an error, not a default.
        assert!(result(&[(Fault::Ring, 0.2, 0.55)], 0.06)
            .calibrate(&[Fault::Sun])
            .is_err());
    }

    /// Finding 1 of sweep 22: the alarm followed the healthy case's mean over its records, so
    /// one healthy record (0.127 of a mean 0.042) sat over it and read faulty.
    #[test]
    fn the_alarm_follows_the_highest_healthy_record_not_their_mean() {
        let mut r = result(&[(Fault::Ring, 0.2, 0.55)], 0.0);
        r.rows[0].scores = vec![[0.0, 0.0, 0.075], [0.0; 3], [0.0, 0.0, 0.127]];
        r.rows[0].alr = [0.0, 0.0, 0.202 / 3.0];
        let c = r.calibrate(&[Fault::Ring]).unwrap();
        assert_eq!(c.healthy, 0.127);
        assert!((c.alarm - 1.5 * 0.127).abs() < 1e-12, "{c:?}");
        for rec in &r.rows[0].scores {
            assert!(
                rec.iter().all(|&v| v < c.alarm),
                "{rec:?} under {}",
                c.alarm
            );
        }
        // A higher score of the same records under the calibrated thresholds raises it.
        r.rows[0].rescores = vec![[0.0, 0.0, 0.15]];
        let c = r.calibrate(&[Fault::Ring]).unwrap();
        assert!((c.alarm - 1.5 * 0.15).abs() < 1e-12, "{c:?}");
        assert!(calibration_lines(&c).contains("largest score of any one healthy test record"));
    }

    /// Finding 2: with several records per case, moderate is the highest 10 % record and
    /// severe the lowest 40 % one, so every record of the calibration reads as its case.
    #[test]
    fn grades_are_read_over_every_record_of_a_case() {
        let mut r = result(&[(Fault::Sun, 0.2, 0.6)], 0.05);
        let sun = |r: &mut StudyResult, loss: f64, v: &[f64]| {
            let row = r
                .rows
                .iter_mut()
                .find(|x| x.fault == Some(Fault::Sun) && (x.loss - loss).abs() < 1e-9)
                .unwrap();
            row.scores = v.iter().map(|&s| [0.01, s, 0.01]).collect();
        };
        sun(&mut r, 0.10, &[0.18, 0.25, 0.21]);
        sun(&mut r, 0.40, &[0.7, 0.52, 0.9]);
        let c = r.calibrate(&[Fault::Sun]).unwrap();
        let l = &c.locations[0];
        assert_eq!((l.range_10, l.range_40), ([0.18, 0.25], [0.52, 0.9]));
        let g = l.grades.clone().unwrap();
        assert_eq!((g.moderate, g.severe), (0.25, 0.52));
        let lines = calibration_lines(&c);
        assert!(lines.contains("10 % records 0.180-0.250"), "{lines}");
        // Spreads that overlap do not separate the severities.
        sun(&mut r, 0.10, &[0.18, 0.55]);
        let c = r.calibrate(&[Fault::Sun]).unwrap();
        let e = c.locations[0].grades.clone().unwrap_err();
        assert!(
            e.contains("the highest of the 2 10 % sun runs reads ALR 0.550"),
            "{e}"
        );
        assert!(e.contains("do not separate"), "{e}");
    }

    /// Finding 7: an empty baseline or case is refused before anything is simulated or any
    /// folder made.
    #[test]
    fn empty_archives_are_refused_before_simulating() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("st");
        let diagnosis = DiagnosisConfig::default();
        let backend = crate::backend::cpu::CpuBackend;
        for (baseline_records, records_per_case, flag) in
            [(0, 1, "`--baseline-records`"), (2, 0, "`--records`")]
        {
            let study = StudyConfig {
                baseline_records,
                records_per_case,
                ..StudyConfig::paper(SimConfig::paper())
            };
            let e = run_study(&study, &out, &diagnosis, &backend)
                .unwrap_err()
                .to_string();
            assert!(e.contains(flag) && e.contains("at least 1"), "{e}");
            assert!(!out.exists(), "{e}");
        }
    }

    #[test]
    fn a_10_percent_run_under_the_alarm_puts_moderate_at_the_alarm() {
        let c = result(&[(Fault::Sun, 0.0, 0.62)], 0.06)
            .calibrate(&[Fault::Sun])
            .unwrap();
        let sun = &c.locations[0];
        assert!(sun.undetected_at_10(c.alarm));
        let g = sun.grades.clone().unwrap();
        assert_eq!((g.moderate, g.severe), (c.alarm, 0.62));
        let t = c.thresholds().unwrap();
        assert_eq!(
            (t.moderate, t.severe),
            (c.alarm, 0.62),
            "the sun's are common"
        );
        assert!(calibration_lines(&c).contains("past 10 % loss"));
    }

    #[test]
    fn a_location_whose_runs_do_not_separate_gets_no_grades() {
        // The 40 % run no higher than the alarm, and a 10 % run above its 40 % run.
        let c = result(&[(Fault::Sun, 0.01, 0.08), (Fault::Ring, 0.5, 0.4)], 0.06)
            .calibrate(&[Fault::Sun, Fault::Ring])
            .unwrap();
        let why: Vec<(Fault, &str)> = c.failures().collect();
        assert_eq!(why.len(), 2, "{why:?}");
        assert!(why[0].1.contains("not above the alarm level"), "{why:?}");
        assert!(why[1].1.contains("do not separate"), "{why:?}");
        let e = c.thresholds().unwrap_err().to_string();
        assert!(e.contains("no location could be calibrated"), "{e}");
        // With one good location the others are left to the common grades.
        let c = result(&[(Fault::Sun, 0.01, 0.08), (Fault::Ring, 0.2, 0.4)], 0.06)
            .calibrate(&[Fault::Sun, Fault::Ring])
            .unwrap();
        let t = c.thresholds().unwrap();
        assert_eq!(t.own_grades(Fault::Sun), None);
        assert_eq!(t.grades(Fault::Sun).severe, 0.4);
    }
}
