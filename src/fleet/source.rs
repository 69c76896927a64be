//! An opened archive with its gearbox, sample rate and speeds resolved; the healthy
//! reference built from one; the plan for a baseline and its test archives; and the diagnosis
//! of a source's records, chunk by chunk.

use std::path::{Path, PathBuf};

use crate::backend::cpu::{diagnosed_spectrum, record_alr};
use crate::backend::{Backend, RawRecord, RecordMeasures};
use crate::error::{Error, Result};
use crate::fleet::archive::Layout;
use crate::fleet::ingest::Reader;
use crate::fleet::record::{Baseline, Diagnosis, RecordOutcome};
use crate::fleet::samples::Samples;
use crate::method::alarm::{alarms, Alarms, HealthySpread};
use crate::method::comb::LineMeasure;
use crate::method::geometry::{Gearbox, GearboxSpec};
use crate::method::indicator::{
    alr_term, combine_baseline, combine_witnesses, decide, evidence, Alr, Decision, Evidence,
};
use crate::method::plan::Plan;
use crate::method::track::TrackingMode;

/// How to read an archive, and what the user supplies or overrides.
#[derive(Clone, Debug, Default)]
pub struct SourceOptions {
    pub layout: Layout,
    pub sample_rate_hz: Option<f64>,
    pub input_rpm: Option<f64>,
    pub gearbox: Option<GearboxSpec>,
    /// Records read at a time; 0: as many as make about [`CHUNK_BYTES`] of f32 samples, so
    /// memory follows the record length, not the record count.
    pub chunk_records: usize,
    /// The layout of MATLAB v7.3 files (told apart by their header), e.g. from
    /// [`Layout::mat`]; other files keep `layout`. None: every file uses `layout`.
    pub mat_layout: Option<Layout>,
    /// Read archives in a worker process run from this executable (the `epicycle` binary,
    /// which answers [`crate::fleet::ingest::WORKER_SUBCOMMAND`]), so that a crash of the HDF5
    /// library costs one file, not the run. None: read in this process.
    pub isolation: Option<PathBuf>,
}

/// Bytes of samples read at a time by default, so memory follows the record length: a chunk
/// being computed, the next being read and what the allocator keeps of the last come to about
/// three chunks (64 records of 2^20 samples peak near 290 MB; 64 MiB chunks gave 380 MB).
pub const CHUNK_BYTES: usize = 32 << 20;

/// An opened archive with its gearbox, sample rate and per-record speeds resolved.
pub struct Source {
    pub reader: Reader,
    pub gearbox: GearboxSpec,
    pub sample_rate_hz: f64,
    pub input_rpm: Vec<f64>,
    pub(crate) chunk_records: usize,
}

impl Source {
    pub fn open(path: &Path, options: &SourceOptions) -> Result<Self> {
        let layout = match &options.mat_layout {
            Some(mat) if crate::fleet::archive::is_mat_file(path) => mat,
            _ => &options.layout,
        };
        let reader = Reader::open(path, layout, options.isolation.as_deref())?;
        if reader.n_records() == 0 {
            return Err(Error::archive(
                path,
                format!("`{}` holds no records", layout.signal),
            ));
        }
        // A record is held in memory whole (as f64, with its spectrum): refuse sizes that
        // cannot be real rather than abort on allocation.
        const MAX_SAMPLES: usize = 1 << 27;
        if reader.n_samples() > MAX_SAMPLES {
            return Err(Error::archive(
                path,
                format!(
                    "`{}` claims {} samples per record, more than the {MAX_SAMPLES} one record \
                     may hold",
                    layout.signal,
                    reader.n_samples()
                ),
            ));
        }
        let gearbox = match (&options.gearbox, reader.gearbox()?) {
            (Some(g), _) => g.clone(),
            (None, Some(g)) => g,
            (None, None) => {
                return Err(Error::archive(
                    path,
                    format!(
                        "no gearbox: `{}` is missing and no --ring/--sun/--planet/--planets or \
                         --gearbox was given",
                        layout.gearbox
                    ),
                ))
            }
        };
        let sample_rate_hz = match (options.sample_rate_hz, reader.sample_rate_hz()?) {
            (Some(f), _) | (None, Some(f)) => f,
            (None, None) => {
                return Err(Error::archive(
                    path,
                    format!(
                        "no sample rate: attribute `sample_rate_hz` of `{}` is missing and no \
                         --sample-rate was given",
                        layout.signal
                    ),
                ))
            }
        };
        if !(sample_rate_hz.is_finite() && sample_rate_hz > 0.0) {
            return Err(Error::archive(
                path,
                format!("sample rate {sample_rate_hz} Hz is not positive"),
            ));
        }
        let n = reader.n_records();
        let input_rpm = match (options.input_rpm, reader.input_rpm()) {
            (Some(r), _) => vec![r; n],
            (None, Some(r)) => r.to_vec(),
            (None, None) => {
                return Err(Error::archive(
                    path,
                    format!(
                        "no speed: `{}` is missing and no --input-rpm was given",
                        layout.input_rpm
                    ),
                ))
            }
        };
        Ok(Source {
            gearbox,
            sample_rate_hz,
            input_rpm,
            chunk_records: match options.chunk_records {
                0 => (CHUNK_BYTES / (4 * reader.n_samples()).max(1)).max(1),
                n => n,
            },
            reader,
        })
    }

    pub fn path(&self) -> &Path {
        self.reader.path()
    }

    /// Bin spacing of this archive's records.
    pub fn resolution_hz(&self) -> f64 {
        self.sample_rate_hz / self.reader.n_samples() as f64
    }

    /// Reads the records `todo` of the chunk `start..start + count`, in order. Records the
    /// file never stored are not read. A chunk that fails as a whole (a damaged record, a
    /// worker crash) is read again record by record, so only the records that cannot be read
    /// fail.
    pub(crate) fn read_chunk(&self, start: usize, count: usize, todo: &[usize]) -> Vec<ReadRecord> {
        let cannot_read = |e: &Error| format!("cannot read: {e}");
        let mut slots: Vec<Option<std::result::Result<Samples, String>>> = vec![None; count];
        match self.reader.unwritten(start, count) {
            Ok(unwritten) => {
                for (record, reason) in unwritten {
                    if let Some(s) = slots.get_mut(record.wrapping_sub(start)) {
                        *s = Some(Err(reason));
                    }
                }
            }
            Err(e) => {
                let reason = cannot_read(&e);
                return todo.iter().map(|&r| (r, Err(reason.clone()))).collect();
            }
        }
        let stored: Vec<usize> = todo
            .iter()
            .copied()
            .filter(|&r| matches!(slots.get(r.wrapping_sub(start)), Some(None)))
            .collect();
        if let (Some(&first), Some(&last)) = (stored.first(), stored.last()) {
            match self.reader.read_block(first, last + 1 - first) {
                Ok(rows) => {
                    // Rows between the stored ones read as fill: those keep their reason.
                    for (i, row) in rows.into_iter().enumerate() {
                        if let Some(s @ None) = slots.get_mut(first + i - start) {
                            *s = Some(Ok(row));
                        }
                    }
                }
                Err(_) if stored.len() > 1 && !self.reader.given_up() => {
                    for &r in &stored {
                        slots[r - start] = Some(match self.reader.read_block(r, 1) {
                            Ok(mut rows) => rows.pop().ok_or_else(|| FEWER.to_string()),
                            Err(e) => Err(cannot_read(&e)),
                        });
                    }
                }
                Err(e) => {
                    let reason = cannot_read(&e);
                    for &r in &stored {
                        slots[r - start] = Some(Err(reason.clone()));
                    }
                }
            }
        }
        todo.iter()
            .map(|&r| {
                let got = slots.get_mut(r.wrapping_sub(start)).and_then(Option::take);
                (r, got.unwrap_or_else(|| Err(FEWER.to_string())))
            })
            .collect()
    }

    /// Measures records as read by [`Self::read_chunk`] on the backend, with ALRs against
    /// `baseline` when given. Only a backend failure is an `Err`.
    pub(crate) fn measure_chunk(
        &self,
        plan: &Plan,
        backend: &dyn Backend,
        baseline: Option<&[LineMeasure]>,
        records: Vec<ReadRecord>,
    ) -> Result<Vec<(usize, std::result::Result<RecordMeasures, Error>)>> {
        let raw: Vec<RawRecord> = records
            .iter()
            .filter_map(|(record, samples)| {
                samples.as_ref().ok().map(|samples| RawRecord {
                    samples,
                    input_rpm: self.input_rpm[*record],
                })
            })
            .collect();
        let mut measured = backend
            .measure_records(plan, self.sample_rate_hz, &raw, baseline)?
            .into_iter();
        Ok(records
            .iter()
            .map(|(record, samples)| {
                let r = match samples {
                    Ok(_) => measured
                        .next()
                        .unwrap_or_else(|| Err("the backend returned fewer records".into())),
                    Err(reason) => Err(reason.clone()),
                };
                (
                    *record,
                    r.map_err(|reason| Error::record(self.path(), *record, reason)),
                )
            })
            .collect())
    }

    /// Runs `f` over chunks of measured records, in record order. Records that fail to read
    /// or prepare come back as errors.
    fn for_each_measured_chunk(
        &self,
        plan: &Plan,
        backend: &dyn Backend,
        baseline: Option<&[LineMeasure]>,
        mut f: impl FnMut(Vec<(usize, std::result::Result<RecordMeasures, Error>)>) -> Result<()>,
    ) -> Result<()> {
        let n = self.reader.n_records();
        let mut start = 0;
        while start < n {
            let count = self.chunk_records.min(n - start);
            let todo: Vec<usize> = (start..start + count).collect();
            let records = self.read_chunk(start, count, &todo);
            f(self.measure_chunk(plan, backend, baseline, records)?)?;
            start += count;
        }
        Ok(())
    }
}

/// One record as read: its samples, or why it cannot be diagnosed.
pub(crate) type ReadRecord = (usize, std::result::Result<Samples, String>);

const FEWER: &str = "the archive returned fewer records than asked";

/// Checks that a baseline belongs to the gearbox under test.
pub fn check_same_gearbox(baseline: &GearboxSpec, test: &GearboxSpec, file: &Path) -> Result<()> {
    let same = baseline.ring_teeth == test.ring_teeth
        && baseline.sun_teeth == test.sun_teeth
        && baseline.planet_teeth == test.planet_teeth
        && baseline.planets == test.planets;
    if !same {
        return Err(Error::Baseline {
            file: file.to_path_buf(),
            reason: format!(
                "baseline gearbox Na={} Ns={} Np={} P={} differs from the records' Na={} Ns={} \
                 Np={} P={}",
                baseline.ring_teeth,
                baseline.sun_teeth,
                baseline.planet_teeth,
                baseline.planets,
                test.ring_teeth,
                test.sun_teeth,
                test.planet_teeth,
                test.planets
            ),
        });
    }
    Ok(())
}

/// Measures every healthy record of `source` and combines them. Records that fail are
/// returned beside the baseline; a baseline with no usable record is an error.
pub fn build_baseline(
    plan: &Plan,
    backend: &dyn Backend,
    source: &Source,
) -> Result<(Baseline, Vec<Error>)> {
    let mut measures: Vec<Vec<LineMeasure>> = Vec::new();
    let mut envelopes: Vec<Vec<LineMeasure>> = Vec::new();
    let mut failures = Vec::new();
    source.for_each_measured_chunk(plan, backend, None, |chunk| {
        for (_, r) in chunk {
            match r {
                Ok(m) => {
                    measures.push(m.lines);
                    envelopes.push(m.envelope);
                }
                Err(e) => failures.push(e),
            }
        }
        Ok(())
    })?;
    if measures.is_empty() {
        return Err(Error::Baseline {
            file: source.path().to_path_buf(),
            reason: match failures.first() {
                Some(e) => format!("no usable healthy record (first failure: {e})"),
                None => "holds no records".into(),
            },
        });
    }
    let refs: Vec<&[LineMeasure]> = measures.iter().map(|m| m.as_slice()).collect();
    let envelope_refs: Vec<&[LineMeasure]> = envelopes.iter().map(|m| m.as_slice()).collect();
    Ok((
        Baseline {
            lines: combine_baseline(&refs),
            envelope: combine_baseline(&envelope_refs),
            records: measures.len(),
            gearbox: source.gearbox.clone(),
            source: source.path().to_path_buf(),
            spread: healthy_spread(plan, &refs, &envelope_refs),
        },
        failures,
    ))
}

/// Each healthy record scored against the median of the others (leave-one-out), as a record
/// under test is scored against the whole baseline: the healthy spread the alarms are learnt
/// from. `None` for fewer than 3 records, where one left out leaves no median worth the name.
pub fn healthy_spread(
    plan: &Plan,
    measures: &[&[LineMeasure]],
    envelopes: &[&[LineMeasure]],
) -> Option<HealthySpread> {
    let n = measures.len();
    if n < 3 || envelopes.len() != n {
        return None;
    }
    let fixed = plan
        .config
        .thresholds
        .fixed_alarms(&plan.config.envelope.thresholds);
    let env_min = plan.config.envelope.thresholds.min_lines.max(1);
    let mut spread = HealthySpread::default();
    for i in 0..n {
        let others = |all: &[&[LineMeasure]]| {
            let rest: Vec<&[LineMeasure]> = (0..n).filter(|&j| j != i).map(|j| all[j]).collect();
            combine_baseline(&rest)
        };
        let lines = others(measures);
        let envelope = others(envelopes);
        let exclusive = record_alr(plan, measures[i], &lines);
        let v = judge(
            plan,
            measures[i],
            &lines,
            exclusive,
            envelopes[i],
            &envelope,
            &fixed,
        );
        for h in 0..3 {
            spread.alr[h].push(v.evidence[h].score);
            let e = v.envelope[h];
            spread.envelope[h].push((e.lines >= env_min).then_some(e.value));
        }
    }
    Some(spread)
}

/// The alarms a record diagnosed against `baseline` under `plan` is judged against, and why
/// the fixed levels serve when learning was wanted but cannot be done.
pub fn alarms_for(plan: &Plan, baseline: &Baseline) -> (Alarms, Option<String>) {
    let fixed = plan
        .config
        .thresholds
        .fixed_alarms(&plan.config.envelope.thresholds);
    alarms(
        baseline.spread.as_ref(),
        baseline.records,
        &plan.config.alarms,
        fixed,
    )
}

/// What the decision made of one record.
pub(crate) struct Verdict {
    pub evidence: [Evidence; 3],
    pub confidence: f64,
    pub envelope: [Alr; 3],
    pub decision: Decision,
}

/// The decision for one record from its line measures and envelope lines against a
/// baseline's: the shared-line evidence, the ALR side's location, the envelope witness, and the
/// two combined. `exclusive` is the ALR of each hypothesis's exclusive comb (from a backend).
pub(crate) fn judge(
    plan: &Plan,
    measures: &[LineMeasure],
    baseline_lines: &[LineMeasure],
    exclusive: [Alr; 3],
    envelope_lines: &[LineMeasure],
    baseline_envelope: &[LineMeasure],
    alarms: &Alarms,
) -> Verdict {
    let thresholds = &plan.config.thresholds;
    let shared_ranges = plan.shared_ranges();
    let comb_lines = plan.combs.each_ref().map(|c| c.lines.len());
    let shared_with = plan
        .combs
        .each_ref()
        .map(|c| c.shared.iter().fold(0u8, |m, l| m | l.shared_with));
    let shared = std::array::from_fn(|h| {
        let r = shared_ranges[h].clone();
        plan.combs[h]
            .shared
            .iter()
            .zip(measures[r.clone()].iter().zip(&baseline_lines[r]))
            .map(|(l, (a, b))| (alr_term(a, b), l.shared_with))
            .collect()
    });
    let evidence = evidence(&exclusive, &comb_lines, &shared, thresholds, alarms);
    let (location, severity, confidence) = decide(&evidence, &shared_with, thresholds, alarms);
    let envelope = plan.envelope.witness(envelope_lines, baseline_envelope);
    let decision = combine_witnesses(
        (location, severity),
        &evidence.map(|e| e.score),
        &evidence.map(|e| e.score_lines()),
        &envelope,
        &plan.config.envelope.thresholds,
        alarms,
    );
    Verdict {
        evidence,
        confidence,
        envelope,
        decision,
    }
}

/// Diagnoses every record of `source` against `baseline`, calling `emit` once per record in
/// record order.
pub fn diagnose_source(
    plan: &Plan,
    backend: &dyn Backend,
    baseline: &Baseline,
    source: &Source,
    mut emit: impl FnMut(RecordOutcome),
) -> Result<()> {
    check_same_gearbox(&baseline.gearbox, &source.gearbox, &baseline.source)?;
    source.for_each_measured_chunk(plan, backend, Some(&baseline.lines), |chunk| {
        diagnose_measured(plan, baseline, source, chunk)
            .into_iter()
            .for_each(&mut emit);
        Ok(())
    })
}

/// Location and severity of a chunk of measured records (with their ALRs): one outcome
/// each.
pub(crate) fn diagnose_measured(
    plan: &Plan,
    baseline: &Baseline,
    source: &Source,
    chunk: Vec<(usize, std::result::Result<RecordMeasures, Error>)>,
) -> Vec<RecordOutcome> {
    let (alarms, _) = alarms_for(plan, baseline);
    chunk
        .into_iter()
        .map(|(record, r)| {
            let meta = source.reader.meta(record);
            RecordOutcome {
                file: source.path().to_path_buf(),
                record: Some(record),
                id: meta.id,
                label: meta.label,
                input_rpm: source.input_rpm.get(record).copied(),
                result: r.map(|m| judged(plan, baseline, m, &alarms)),
            }
        })
        .collect()
}

/// The diagnosis of one measured record against the baseline: the evidence of the combs'
/// exclusive and shared lines, the envelope witness, location and severity, judged against
/// the baseline's alarms.
pub fn diagnosis(plan: &Plan, baseline: &Baseline, m: RecordMeasures) -> Diagnosis {
    judged(plan, baseline, m, &alarms_for(plan, baseline).0)
}

/// [`diagnosis`] with the baseline's alarms already learnt (once per chunk, not per record).
fn judged(plan: &Plan, baseline: &Baseline, m: RecordMeasures, alarms: &Alarms) -> Diagnosis {
    // The backend was given the baseline; the CPU's ALR stands in otherwise.
    let alr = m
        .alr
        .unwrap_or_else(|| record_alr(plan, &m.lines, &baseline.lines));
    let v = judge(
        plan,
        &m.lines,
        &baseline.lines,
        alr,
        &m.envelope,
        &baseline.envelope,
        alarms,
    );
    Diagnosis {
        carrier_hz: m.carrier_hz,
        refined_rpm: m.carrier_hz * 60.0,
        alr,
        envelope: v.envelope,
        location: v.decision.location,
        severity: v.decision.severity,
        witness: v.decision.evidence,
        agree: v.decision.agree,
        tracking: m.tracking,
        evidence: v.evidence,
        confidence: v.confidence,
        harmonics: plan.harmonics().to_vec(),
        alarms: *alarms,
        margin: v.decision.margin,
    }
}

/// Builds the plan for a baseline and the archives to diagnose: the gearbox from the
/// baseline, the nominal speed its median, and the combs designed for the coarsest
/// resolution among the archives that can be served at all.
pub fn plan_for(
    config: crate::method::plan::DiagnosisConfig,
    baseline: &Source,
    tests: &[&Source],
) -> Result<Plan> {
    let gearbox = Gearbox::new(baseline.gearbox.clone())?;
    let mut rpm = baseline.input_rpm.clone();
    rpm.retain(|r| r.is_finite() && *r > 0.0);
    if rpm.is_empty() {
        return Err(Error::Baseline {
            file: baseline.path().to_path_buf(),
            reason: "no record has a positive input speed".into(),
        });
    }
    let nominal_rpm = crate::method::spectrum::median(&rpm);
    let fc = nominal_rpm / 60.0;
    let limit = fc / config.speed.min_bins_per_order;
    let resolution = tests
        .iter()
        .map(|s| s.resolution_hz())
        .filter(|&r| r <= limit)
        .fold(baseline.resolution_hz(), f64::max);
    let as_baseline_error = |e: Error| Error::Baseline {
        file: baseline.path().to_path_buf(),
        reason: e.to_string(),
    };
    let mut config = config;
    let choice = match config.harmonics.choose {
        crate::method::plan::HarmonicsMode::Fixed => None,
        crate::method::plan::HarmonicsMode::Auto => {
            // The records are tracked as the diagnosis would track them, by a plan on the
            // configured harmonics; one that cannot be built leaves them untracked.
            let tracking = match config.tracking.mode {
                TrackingMode::Off => None,
                _ => Plan::new(gearbox.clone(), config.clone(), nominal_rpm, resolution).ok(),
            };
            let spectra = baseline_spectra(baseline, config.harmonics.records, tracking.as_ref())?;
            if spectra.is_empty() {
                return Err(Error::Baseline {
                    file: baseline.path().to_path_buf(),
                    reason: "no record with finite samples to choose the mesh harmonics from \
                             (or give them with --harmonics 1,2,3)"
                        .into(),
                });
            }
            let c = crate::method::plan::choose_harmonics(
                &gearbox,
                &config,
                &spectra,
                fc,
                baseline.sample_rate_hz,
            )
            .map_err(as_baseline_error)?;
            config.model.mesh_harmonics = c.harmonics.clone();
            if let Some(f) = c.window_floor {
                config.model.window.floor = f;
            }
            Some(c)
        }
    };
    let mut plan =
        Plan::new(gearbox, config, nominal_rpm, resolution).map_err(as_baseline_error)?;
    if let Some(c) = choice {
        plan.set_harmonic_choice(c);
    }
    Ok(plan)
}

/// Full spectra of the first `count` baseline records with finite samples, for the harmonic
/// choice: order tracked as `tracking`'s plan would track them, when there is one.
fn baseline_spectra(
    source: &Source,
    count: usize,
    tracking: Option<&Plan>,
) -> Result<Vec<crate::method::spectrum::Spectrum>> {
    let n = source.reader.n_samples();
    let analyzer = crate::backend::cpu::analyzer(n, source.sample_rate_hz);
    let take = count.max(1).min(source.reader.n_records());
    let todo: Vec<usize> = (0..take).collect();
    Ok(source
        .read_chunk(0, take, &todo)
        .into_iter()
        .filter_map(|(r, s)| s.ok().map(|s| (r, s)))
        .filter(|(_, s)| crate::method::spectrum::sum(s).is_finite())
        .filter_map(|(r, s)| match tracking {
            Some(plan) => diagnosed_spectrum(plan, &*analyzer, &s, source.input_rpm[r]),
            None => Some(analyzer.analyze(&s, n / 2)),
        })
        .collect())
}
