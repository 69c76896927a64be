//! An opened archive with its gearbox, sample rate and speeds resolved; the healthy
//! reference built from one; the plan for a baseline and its test archives; and the diagnosis
//! of a source's records, chunk by chunk.

use std::path::{Path, PathBuf};

use crate::backend::cpu::{diagnosed_spectrum, record_alr};
use crate::backend::{Backend, RawRecord, RecordMeasures, SampleSlice};
use crate::error::{Error, Result};
use crate::fleet::archive::Layout;
use crate::fleet::ingest::{Reader, WorkerPool};
use crate::fleet::record::{Baseline, Diagnosis, RecordOutcome};
use crate::fleet::samples::Samples;
use crate::method::alarm::{alarms, Alarms, HealthySpread};
use crate::method::comb::LineMeasure;
use crate::method::geometry::{Fault, Gearbox, GearboxSpec};
use crate::method::indicator::{
    alr_term, combine_baseline, combine_witnesses, decide, doubt_thin_alarm, evidence, grade,
    magnitude_fit, name_corroborated, name_many_lines_raised, name_strong_silent,
    name_the_reaching_fault, observed_change, pattern_fit, place_among_shared,
    place_beside_unjudged, place_by_magnitude_fit, ruled_out_by_envelope, signed_amplitude, Alr,
    Basis, Decision, Evidence, Fit, PatternLine,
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
    /// With `isolation`: workers done with one file open the next from this pool instead of
    /// ending (see [`crate::fleet::ingest::WorkerPool`]). None: a worker per file.
    pub workers: Option<std::sync::Arc<WorkerPool>>,
}

/// Bytes of samples read at a time by default, so memory follows the record length: the
/// backend's chunks in flight (two on the CPU) and the next being read (64 records of 2^20
/// samples peak near 155 MB).
pub const CHUNK_BYTES: usize = 32 << 20;

/// An opened archive with its gearbox, sample rate and per-record speeds resolved.
pub struct Source {
    pub reader: Reader,
    pub gearbox: GearboxSpec,
    /// The archive's own `/gearbox` where the gear set given (`--gearbox`, the flags) differs
    /// from it and is used instead: see [`Source::gearbox_note`].
    pub overridden_gearbox: Option<GearboxSpec>,
    pub sample_rate_hz: f64,
    pub input_rpm: Vec<f64>,
    pub(crate) chunk_records: usize,
}

impl Source {
    pub fn open(path: &Path, options: &SourceOptions) -> Result<Self> {
        Self::open_with(path, options, false)
    }

    /// [`Source::open`] for an archive whose records are read next: its metadata worker
    /// stays to read them ([`Reader::open_to_read`]); [`Source::release_worker`] lets it go
    /// when nothing is read after all.
    pub fn open_to_read(path: &Path, options: &SourceOptions) -> Result<Self> {
        Self::open_with(path, options, true)
    }

    /// What the user should know when the gear set given replaced the archive's own: a
    /// settings file meant for one box (`calibrate`'s thresholds, with its `[gearbox]`) would
    /// otherwise plan another box's records, and its faults be named at other places.
    pub fn gearbox_note(&self) -> Option<String> {
        let own = self.overridden_gearbox.as_ref()?;
        let set = |g: &GearboxSpec| {
            format!(
                "Na={} Ns={} Np={} P={}",
                g.ring_teeth, g.sun_teeth, g.planet_teeth, g.planets
            )
        };
        let angles = if own.ring_teeth == self.gearbox.ring_teeth
            && own.sun_teeth == self.gearbox.sun_teeth
            && own.planet_teeth == self.gearbox.planet_teeth
            && own.planets == self.gearbox.planets
        {
            " (its planet angles differ)"
        } else {
            ""
        };
        Some(format!(
            "{}: its `/gearbox` is {}{angles}, but the gear set given (--gearbox or \
             --ring/--sun/--planet/--planets), {}, is used for it; leave the gear set out of the \
             settings to use each archive's own",
            self.path().display(),
            set(own),
            set(&self.gearbox)
        ))
    }

    /// Lets the archive's worker go, if one runs.
    pub fn release_worker(&self) {
        self.reader.release();
    }

    fn open_with(path: &Path, options: &SourceOptions, to_read: bool) -> Result<Self> {
        // MATLAB files are told by their header: one without it is read as an archive.
        let not_mat = options.mat_layout.is_some() && !crate::fleet::archive::is_mat_file(path);
        let layout = match &options.mat_layout {
            Some(mat) if !not_mat => mat,
            _ => &options.layout,
        };
        let reader = Reader::open_with(
            path,
            layout,
            options.isolation.as_deref(),
            to_read,
            options.workers.as_ref(),
        )
        .map_err(|e| match e {
            // Said, or "the signal is missing" would hide that the MATLAB layout was not used.
            Error::Archive { file, reason }
                if not_mat && reason.starts_with(&format!("`{}` is missing", layout.signal)) =>
            {
                Error::Archive {
                    file,
                    reason: format!(
                        "{reason}: the MATLAB v7.3 layout was not recognised (the file lacks \
                         MATLAB's 512-byte header), so the file was read as an epicycle archive"
                    ),
                }
            }
            e => e,
        })?;
        if reader.n_records() == 0 {
            return Err(Error::archive(
                path,
                format!("`{}` holds no records", layout.signal),
            ));
        }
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
        let own = reader.gearbox()?;
        let overridden_gearbox = match (&options.gearbox, &own) {
            (Some(given), Some(own)) if given != own => Some(own.clone()),
            _ => None,
        };
        let gearbox = match (&options.gearbox, own) {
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
            overridden_gearbox,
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
    /// worker crash) is read again record by record (a chunk of one record too, when a worker
    /// reads it), so only the records that cannot be read fail.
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
                // A worker's death may not be the record's (it was killed from outside, or
                // the run was suspended past the read timeout): one record is tried once
                // more by a fresh worker too, and blamed if it fails again.
                Err(_)
                    if (stored.len() > 1 || self.reader.is_isolated())
                        && !self.reader.given_up() =>
                {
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
                    samples: samples.slice(),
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
                    Ok(samples) => {
                        let m = measured
                            .next()
                            .unwrap_or_else(|| Err("the backend returned fewer records".into()));
                        // Checked after the measuring, which is when the fault comes; whatever
                        // the zeros it read gave is not the record's.
                        if samples.intact() {
                            m
                        } else {
                            Err(CHANGED_WHILE_READ.into())
                        }
                    }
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
    /// `first`, when given, is the first chunk already read.
    fn for_each_measured_chunk(
        &self,
        plan: &Plan,
        backend: &dyn Backend,
        baseline: Option<&[LineMeasure]>,
        mut first: Option<FirstChunk>,
        mut f: impl FnMut(Vec<(usize, std::result::Result<RecordMeasures, Error>)>) -> Result<()>,
    ) -> Result<()> {
        let n = self.reader.n_records();
        let mut start = 0;
        while start < n {
            let count = self.chunk_records.min(n - start);
            let todo: Vec<usize> = (start..start + count).collect();
            let kept = first
                .take()
                .map(|c| c.0)
                .filter(|c| c.iter().map(|r| r.0).eq(todo.iter().copied()));
            let records = kept.unwrap_or_else(|| self.read_chunk(start, count, &todo));
            f(self.measure_chunk(plan, backend, baseline, records)?)?;
            start += count;
        }
        Ok(())
    }
}

/// One record as read: its samples, or why it cannot be diagnosed.
pub(crate) type ReadRecord = (usize, std::result::Result<Samples, String>);

/// The first chunk of a baseline, read for its plan's harmonic choice and kept for its
/// measurement, so that a small baseline is read once (one worker start, not two).
pub struct FirstChunk(Vec<ReadRecord>);

const FEWER: &str = "the archive returned fewer records than asked";

/// Most samples in one record (2^27). A record is held in memory whole (as f64, with its
/// spectrum): sizes beyond are refused rather than aborted on allocation, by `diagnose` and by
/// the generators alike.
pub const MAX_SAMPLES: usize = 1 << 27;

/// Why a record read from a mapping whose file shrank or failed to read is not diagnosed.
pub const CHANGED_WHILE_READ: &str =
    "the file changed while it was read (it shrank, or the disk failed to return its pages)";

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
    // The plan's sidebands come from the baseline's planet angles: records whose planets stand
    // elsewhere, or whose own angles do not fit their planets, are not that gearbox.
    let angles =
        |spec: &GearboxSpec| Gearbox::new(spec.clone()).map(|g| g.planet_angles().to_vec());
    let base = angles(baseline);
    let own = angles(test).map_err(|e| Error::Baseline {
        file: file.to_path_buf(),
        reason: format!("the records' gearbox is not valid: {e}"),
    })?;
    if let Ok(base) = base {
        let degrees = |a: &[f64]| -> Vec<String> {
            a.iter().map(|r| format!("{:.3}", r.to_degrees())).collect()
        };
        if base.len() != own.len() || base.iter().zip(&own).any(|(a, b)| (a - b).abs() > 1e-6) {
            return Err(Error::Baseline {
                file: file.to_path_buf(),
                reason: format!(
                    "baseline planet angles [{}]° differ from the records' [{}]°",
                    degrees(&base).join(", "),
                    degrees(&own).join(", ")
                ),
            });
        }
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
    build_baseline_from(plan, backend, source, None)
}

/// [`build_baseline`], with the first chunk [`plan_for_reading`] kept, if any.
pub fn build_baseline_from(
    plan: &Plan,
    backend: &dyn Backend,
    source: &Source,
    first: Option<FirstChunk>,
) -> Result<(Baseline, Vec<Error>)> {
    let mut measures: Vec<Vec<LineMeasure>> = Vec::new();
    let mut envelopes: Vec<Vec<LineMeasure>> = Vec::new();
    let mut failures = Vec::new();
    source.for_each_measured_chunk(plan, backend, None, first, |chunk| {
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
    let baseline = combined(
        plan,
        &measures,
        &envelopes,
        &source.gearbox,
        source.path(),
        failures.first(),
    )?;
    Ok((baseline, failures))
}

/// [`build_baseline`] over records held in memory (of `sample_rate_hz`, `gearbox`), named
/// `name` in errors and in the baseline; the records that fail come back as (index, reason).
pub fn build_baseline_from_records(
    plan: &Plan,
    backend: &dyn Backend,
    gearbox: &GearboxSpec,
    name: &Path,
    sample_rate_hz: f64,
    records: &[RawRecord],
) -> Result<(Baseline, Vec<(usize, String)>)> {
    let mut measures: Vec<Vec<LineMeasure>> = Vec::new();
    let mut envelopes: Vec<Vec<LineMeasure>> = Vec::new();
    let mut failures = Vec::new();
    measure_in_chunks(
        plan,
        backend,
        sample_rate_hz,
        records,
        None,
        |i, r| match r {
            Ok(m) => {
                measures.push(m.lines);
                envelopes.push(m.envelope);
            }
            Err(reason) => failures.push((i, reason)),
        },
    )?;
    let first = failures
        .first()
        .map(|(i, reason)| Error::record(name, *i, reason.clone()));
    let baseline = combined(plan, &measures, &envelopes, gearbox, name, first.as_ref())?;
    Ok((baseline, failures))
}

/// Diagnoses records held in memory (of `sample_rate_hz`) against `baseline`: one diagnosis,
/// or the reason the record cannot be diagnosed, per record in order. Only a backend failure
/// is an `Err`.
pub fn diagnose_records(
    plan: &Plan,
    backend: &dyn Backend,
    baseline: &Baseline,
    sample_rate_hz: f64,
    records: &[RawRecord],
) -> Result<Vec<std::result::Result<Diagnosis, String>>> {
    let (alarms, _) = alarms_for(plan, baseline);
    let distinct: Vec<usize> = plan.distinct_lines().into_iter().map(|d| d.0).collect();
    let mut out = Vec::with_capacity(records.len());
    measure_in_chunks(
        plan,
        backend,
        sample_rate_hz,
        records,
        Some(&baseline.lines),
        |_, r| out.push(r.and_then(|m| checked(plan, baseline, m, &alarms, &distinct))),
    )?;
    Ok(out)
}

/// Runs records held in memory through the backend in chunks of about [`CHUNK_BYTES`], as a
/// [`Source`] reads them, so the backend's working memory stays bounded; `f` gets each
/// record's index and measures in order.
fn measure_in_chunks(
    plan: &Plan,
    backend: &dyn Backend,
    sample_rate_hz: f64,
    records: &[RawRecord],
    baseline: Option<&[LineMeasure]>,
    mut f: impl FnMut(usize, crate::backend::Measured),
) -> Result<()> {
    let n_samples = records.first().map_or(1, |r| r.samples.len().max(1));
    let chunk = (CHUNK_BYTES / (4 * n_samples)).max(1);
    for (c, batch) in records.chunks(chunk).enumerate() {
        let measured = backend.measure_records(plan, sample_rate_hz, batch, baseline)?;
        if measured.len() != batch.len() {
            return Err(Error::Backend {
                backend: backend.name(),
                reason: "the backend returned fewer records".into(),
            });
        }
        for (i, m) in measured.into_iter().enumerate() {
            f(c * chunk + i, m);
        }
    }
    Ok(())
}

/// The healthy records' measures combined into a baseline; none usable is an error naming
/// the first failure.
fn combined(
    plan: &Plan,
    measures: &[Vec<LineMeasure>],
    envelopes: &[Vec<LineMeasure>],
    gearbox: &GearboxSpec,
    source: &Path,
    first_failure: Option<&Error>,
) -> Result<Baseline> {
    if measures.is_empty() {
        return Err(Error::Baseline {
            file: source.to_path_buf(),
            reason: match first_failure {
                Some(e) => format!("no usable healthy record (first failure: {e})"),
                None => "holds no records".into(),
            },
        });
    }
    let refs: Vec<&[LineMeasure]> = measures.iter().map(|m| m.as_slice()).collect();
    let envelope_refs: Vec<&[LineMeasure]> = envelopes.iter().map(|m| m.as_slice()).collect();
    Ok(Baseline {
        lines: combine_baseline(&refs),
        envelope: combine_baseline(&envelope_refs),
        records: measures.len(),
        gearbox: gearbox.clone(),
        source: source.to_path_buf(),
        spread: healthy_spread(plan, &refs, &envelope_refs),
    })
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
            spread.alr_lines[h].push(v.evidence[h].exclusive.lines);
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
    pub fit: [Fit; 3],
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
    let distinct: Vec<(Option<f64>, u8)> = plan
        .distinct_lines()
        .into_iter()
        .map(|(i, mask)| (alr_term(&measures[i], &baseline_lines[i]), mask))
        .collect();
    let mut fit = pattern_fit(&distinct);
    let pattern: Vec<PatternLine> = plan
        .distinct_lines()
        .into_iter()
        .zip(plan.predicted_changes())
        .map(|((i, _), &(harmonic, predicted))| PatternLine {
            change: observed_change(&measures[i], &baseline_lines[i]),
            harmonic,
            predicted: predicted.map(signed_amplitude),
        })
        .collect();
    for (f, r) in fit.iter_mut().zip(magnitude_fit(&pattern)) {
        f.residual = r;
    }
    let (location, severity, confidence) = decide(&evidence, &shared_with, thresholds, alarms);
    let envelope = plan.envelope.witness(envelope_lines, baseline_envelope);
    // A verdict on exclusive comb lines accounts for the envelope orders its cross-terms reach.
    let explained_by_alr = match location.fault() {
        Some(a) if evidence[a.index()].basis == Basis::Exclusive => Fault::ALL
            .iter()
            .filter(|f| plan.envelope.reached_by[f.index()] & (1 << a.index()) != 0)
            .fold(0u8, |m, f| m | (1 << f.index())),
        _ => 0,
    };
    let corroborated = name_corroborated(
        &combine_witnesses(
            (location, severity),
            &evidence.map(|e| e.score),
            &evidence.map(|e| e.score_lines()),
            &envelope,
            &plan.config.envelope.thresholds,
            alarms,
            explained_by_alr,
        ),
        &evidence,
        &envelope,
        alarms,
        thresholds,
    );
    // The witnesses' verdict, then each rule's word on it, in turn.
    let decision = name_strong_silent(
        &corroborated,
        &envelope,
        &plan.config.envelope.thresholds,
        alarms,
    );
    let decision = doubt_thin_alarm(
        &decision,
        &evidence,
        &envelope,
        &fit.map(|f| f.residual),
        alarms,
    );
    let decision = name_many_lines_raised(&decision, &evidence, alarms, thresholds);
    let decision = name_the_reaching_fault(
        &decision,
        &evidence,
        &plan.envelope.reached_by,
        thresholds,
        alarms,
    );
    let no_exclusive = Fault::ALL
        .iter()
        .filter(|f| plan.combs[f.index()].lines.is_empty())
        .fold(0u8, |m, f| m | (1 << f.index()));
    let net_of_partners = Fault::ALL
        .iter()
        .filter(|f| plan.envelope.scored_net(**f))
        .fold(0u8, |m, f| m | (1 << f.index()));
    let ruled_out = ruled_out_by_envelope(
        &decision,
        &envelope,
        net_of_partners,
        alarms,
        plan.config.envelope.thresholds.min_lines,
    );
    let among_shared =
        place_among_shared(&decision, &fit, no_exclusive, thresholds, alarms, ruled_out);
    let residuals = fit.map(|f| f.residual);
    let by_fit = place_by_magnitude_fit(among_shared, &residuals, no_exclusive);
    let location = place_beside_unjudged(
        &Decision {
            location: by_fit,
            ..decision
        },
        &evidence,
        &envelope,
        plan.config.envelope.thresholds.min_lines,
        &residuals,
        alarms,
    );
    // A hypothesis the fit names in place of another is graded by its own ALR score.
    let severity = match location.fault() {
        Some(f) if location != decision.location => evidence[f.index()]
            .score
            .map_or(decision.severity, |s| grade(s, thresholds.grades(f))),
        _ => decision.severity,
    };
    let decision = Decision {
        location,
        severity,
        ..decision
    };
    Verdict {
        evidence,
        fit,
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
    source.for_each_measured_chunk(plan, backend, Some(&baseline.lines), None, |chunk| {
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
    let distinct: Vec<usize> = plan.distinct_lines().into_iter().map(|d| d.0).collect();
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
                result: r.and_then(|m| {
                    checked(plan, baseline, m, &alarms, &distinct)
                        .map_err(|reason| Error::record(source.path(), record, reason))
                }),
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

/// [`judged`], for a record whose levels allow comparing it with the baseline
/// ([`crate::method::level`]); the reason otherwise.
fn checked(
    plan: &Plan,
    baseline: &Baseline,
    m: RecordMeasures,
    alarms: &Alarms,
    distinct: &[usize],
) -> std::result::Result<Diagnosis, String> {
    if let Some(limits) = plan.config.screen.level_limits() {
        if let Some(l) = crate::method::level::level_change(distinct, &m.lines, &baseline.lines) {
            crate::method::level::check(&l, m.carrier_hz * 60.0, &limits)?;
        }
    }
    Ok(judged(plan, baseline, m, alarms))
}

/// [`diagnosis`] with the baseline's alarms already learnt (once per chunk, not per record).
fn judged(plan: &Plan, baseline: &Baseline, m: RecordMeasures, alarms: &Alarms) -> Diagnosis {
    // The backend was given the baseline; the CPU's ALR stands in otherwise.
    let alr = m
        .alr
        .unwrap_or_else(|| record_alr(plan, &m.lines, &baseline.lines));
    // Judged, and reported, against alarms for the lines its scores rest on.
    let alarms = &alarms.for_lines(alr.map(|a| a.lines));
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
        fit: v.fit,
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
    plan_for_reading(config, baseline, tests).map(|(plan, _)| plan)
}

/// [`plan_for`], with the records read for the harmonic choice when they are the baseline's
/// whole first chunk (a baseline of up to `harmonics.records` records), for
/// [`build_baseline_from`].
pub fn plan_for_reading(
    config: crate::method::plan::DiagnosisConfig,
    baseline: &Source,
    tests: &[&Source],
) -> Result<(Plan, Option<FirstChunk>)> {
    let mut kept = None;
    let healthy = HealthyRecords {
        name: baseline.path(),
        gearbox: &baseline.gearbox,
        sample_rate_hz: baseline.sample_rate_hz,
        n_samples: baseline.reader.n_samples(),
        input_rpm: &baseline.input_rpm,
    };
    let tests: Vec<f64> = tests.iter().map(|s| s.resolution_hz()).collect();
    let plan = plan_from(config, &healthy, &tests, |count, tracking| {
        let n = baseline.reader.n_records();
        let take = count.max(1).min(n);
        let todo: Vec<usize> = (0..take).collect();
        let read = baseline.read_chunk(0, take, &todo);
        let spectra = choice_spectra(
            &healthy,
            read.iter()
                .filter_map(|(r, s)| s.as_ref().ok().map(|s| (s.slice(), baseline.input_rpm[*r]))),
            tracking,
        );
        if take == baseline.chunk_records.min(n) {
            kept = Some(FirstChunk(read));
        }
        spectra
    })?;
    Ok((plan, kept))
}

/// [`plan_for`] for healthy records held in memory, named `name` in errors.
pub fn plan_for_records(
    config: crate::method::plan::DiagnosisConfig,
    name: &Path,
    gearbox: &GearboxSpec,
    sample_rate_hz: f64,
    records: &[RawRecord],
) -> Result<Plan> {
    let input_rpm: Vec<f64> = records.iter().map(|r| r.input_rpm).collect();
    let healthy = HealthyRecords {
        name,
        gearbox,
        sample_rate_hz,
        n_samples: records.first().map_or(0, |r| r.samples.len()),
        input_rpm: &input_rpm,
    };
    plan_from(config, &healthy, &[], |count, tracking| {
        let take = count.max(1).min(records.len());
        choice_spectra(
            &healthy,
            records[..take].iter().map(|r| (r.samples, r.input_rpm)),
            tracking,
        )
    })
}

/// What the plan of a baseline depends on: its records' gear set, sample rate, length and
/// speeds.
struct HealthyRecords<'a> {
    name: &'a Path,
    gearbox: &'a GearboxSpec,
    sample_rate_hz: f64,
    n_samples: usize,
    input_rpm: &'a [f64],
}

/// The plan of [`plan_for`]; `spectra(count, tracking)` gives the full spectra of the first
/// `count` healthy records with finite samples, for the harmonic choice.
fn plan_from(
    config: crate::method::plan::DiagnosisConfig,
    baseline: &HealthyRecords,
    test_resolutions: &[f64],
    spectra: impl FnOnce(usize, Option<&Plan>) -> Vec<crate::method::spectrum::Spectrum>,
) -> Result<Plan> {
    let gearbox = Gearbox::new(baseline.gearbox.clone())?;
    let mut rpm = baseline.input_rpm.to_vec();
    rpm.retain(|r| r.is_finite() && *r > 0.0);
    if rpm.is_empty() {
        return Err(Error::Baseline {
            file: baseline.name.to_path_buf(),
            reason: "no record has a positive input speed".into(),
        });
    }
    let nominal_rpm = crate::method::spectrum::median(&rpm);
    let fc = nominal_rpm / 60.0;
    let limit = fc / config.speed.min_bins_per_order;
    let resolution = test_resolutions
        .iter()
        .copied()
        .filter(|&r| r <= limit)
        .fold(
            baseline.sample_rate_hz / baseline.n_samples.max(1) as f64,
            f64::max,
        );
    let as_baseline_error = |e: Error| Error::Baseline {
        file: baseline.name.to_path_buf(),
        reason: e.to_string(),
    };
    let mut config = config;
    let choice = match config.harmonics.choose {
        crate::method::plan::HarmonicsMode::Fixed => None,
        crate::method::plan::HarmonicsMode::Auto => {
            // The records are tracked as the diagnosis would track them, by a plan on the
            // configured harmonics; one that cannot be built leaves them untracked.
            // The analyzer the spectra need is built beside this plan's templates: each takes
            // milliseconds, mostly on one core.
            let (tracking, ()) = rayon::join(
                || match config.tracking.mode {
                    TrackingMode::Off => None,
                    _ => Plan::new(gearbox.clone(), config.clone(), nominal_rpm, resolution).ok(),
                },
                || {
                    if baseline.n_samples >= 2 && baseline.sample_rate_hz > 0.0 {
                        crate::backend::cpu::analyzer(baseline.n_samples, baseline.sample_rate_hz);
                    }
                },
            );
            let spectra = spectra(config.harmonics.records, tracking.as_ref());
            if spectra.is_empty() {
                return Err(Error::Baseline {
                    file: baseline.name.to_path_buf(),
                    reason: "no record with finite samples that vibrate (not constant) to \
                             choose the mesh harmonics from (or give them with --harmonics 1,2,3)"
                        .into(),
                });
            }
            // Beside the choice (its floors on the pool), the envelope's transforms are
            // planned, which the baseline's first record would otherwise wait for.
            let (c, ()) = rayon::join(
                || {
                    crate::method::plan::choose_harmonics(
                        &gearbox,
                        &config,
                        &spectra,
                        fc,
                        baseline.sample_rate_hz,
                    )
                },
                || {
                    if let (Some(plan), Some(s)) = (&tracking, spectra.first()) {
                        plan.envelope
                            .plan_transforms(fc, s.df, baseline.n_samples / 2 + 1);
                    }
                },
            );
            let c = c.map_err(as_baseline_error)?;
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

/// Full spectra of healthy records (samples, input rpm) with finite samples, for the harmonic
/// choice: order tracked as `tracking`'s plan would track them, when there is one.
fn choice_spectra<'s>(
    healthy: &HealthyRecords,
    records: impl Iterator<Item = (SampleSlice<'s>, f64)>,
    tracking: Option<&Plan>,
) -> Vec<crate::method::spectrum::Spectrum> {
    use crate::method::spectrum::{Sample, Spectrum, SpectrumAnalyzer};
    fn spectrum_of<S: Sample>(
        a: &SpectrumAnalyzer,
        s: &[S],
        rpm: f64,
        tracking: Option<&Plan>,
    ) -> Option<Spectrum> {
        match tracking {
            Some(plan) => diagnosed_spectrum(plan, a, s, rpm),
            None => Some(a.analyze(s, a.n_samples() / 2)),
        }
    }
    use rayon::prelude::*;
    let n = healthy.n_samples;
    let analyzer = crate::backend::cpu::analyzer(n, healthy.sample_rate_hz);
    let records: Vec<(SampleSlice, f64)> = records
        .filter(|(s, _)| s.len() == n && s.sum().is_finite())
        .collect();
    // On the pool: the plan waits for these spectra, and nothing else runs meanwhile. A
    // constant record (no vibration) has no harmonic to show; it is skipped, as the
    // diagnosis skips it.
    records
        .par_iter()
        .filter_map(|&(s, rpm)| match s {
            SampleSlice::F32(s) => spectrum_of(&analyzer, s, rpm, tracking),
            SampleSlice::I16(s) => spectrum_of(&analyzer, s, rpm, tracking),
        })
        .filter(|s| s.magnitude.iter().any(|&m| m != 0.0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_whose_planets_stand_elsewhere_are_not_the_baselines_gearbox() {
        let file = Path::new("fleet.h5");
        let base = GearboxSpec::paper_simulation();
        let with = |angles: Option<Vec<f64>>| GearboxSpec {
            planet_angles_deg: angles,
            ..GearboxSpec::paper_simulation()
        };
        check_same_gearbox(&base, &with(None), file).unwrap();
        // Equal spacing written out is the same gearbox.
        check_same_gearbox(&base, &with(Some(vec![0.0, 90.0, 180.0, 270.0])), file).unwrap();
        let e = check_same_gearbox(&base, &with(Some(vec![0.0, 85.0, 180.0, 265.0])), file)
            .unwrap_err()
            .to_string();
        assert!(e.contains("planet angles") && e.contains("85.000"), "{e}");
        // Angles that do not fit the planets are refused, not replaced by the baseline's.
        let e = check_same_gearbox(&base, &with(Some(vec![0.0, 90.0])), file)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not valid") && e.contains("2 planet angles"),
            "{e}"
        );
    }
    use crate::backend::cpu::CpuBackend;
    use crate::method::plan::DiagnosisConfig;

    fn open(name: &str) -> Source {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("datasets/paper-box")
            .join(name);
        Source::open(&path, &SourceOptions::default()).unwrap()
    }

    fn records(source: &Source) -> Vec<Vec<f32>> {
        let n = source.reader.n_records();
        let todo: Vec<usize> = (0..n).collect();
        source
            .read_chunk(0, n, &todo)
            .into_iter()
            .map(|(_, s)| s.unwrap().to_f32().into_owned())
            .collect()
    }

    /// Constant records give the harmonic choice nothing; the others choose (a baseline of one
    /// real record and three constant ones read "harmonic 3 stands -inf dB above its floor").
    #[test]
    fn constant_records_are_left_out_of_the_harmonic_choice() {
        let source = open("baseline.h5");
        let samples = records(&source);
        let silent = vec![0.0f32; samples[0].len()];
        let healthy = HealthyRecords {
            name: Path::new("baseline.h5"),
            gearbox: &source.gearbox,
            sample_rate_hz: source.reader.sample_rate_hz().unwrap().unwrap(),
            n_samples: samples[0].len(),
            input_rpm: &[913.0; 3],
        };
        let rpm = source.reader.input_rpm().map_or(913.0, |r| r[0]);
        let input = [
            (SampleSlice::F32(&samples[0]), rpm),
            (SampleSlice::F32(&silent), rpm),
            (SampleSlice::F32(&silent), rpm),
        ];
        let spectra = choice_spectra(&healthy, input.into_iter(), None);
        assert_eq!(spectra.len(), 1);
        assert!(spectra[0].magnitude.iter().any(|&m| m > 0.0));
    }

    fn raw<'a>(samples: &'a [Vec<f32>], rpm: &[f64]) -> Vec<RawRecord<'a>> {
        samples
            .iter()
            .zip(rpm)
            .map(|(s, &input_rpm)| RawRecord {
                samples: s.into(),
                input_rpm,
            })
            .collect()
    }

    /// A file that shrinks while its records are mapped costs the records of that chunk, each
    /// with the reason, and not the process: the reads that fault find zeros.
    #[test]
    #[cfg(target_os = "linux")]
    fn records_of_a_file_that_shrinks_while_they_are_read_fail_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fleet.h5");
        let bundled = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-box/fleet.h5");
        std::fs::copy(bundled, &path).unwrap();
        let healthy = open("baseline.h5");
        let (plan, _) = plan_for_reading(DiagnosisConfig::default(), &healthy, &[]).unwrap();
        let source = Source::open(&path, &SourceOptions::default()).unwrap();
        let n = source.reader.n_records();
        let todo: Vec<usize> = (0..n).collect();
        let whole = source.measure_chunk(&plan, &CpuBackend, None, source.read_chunk(0, n, &todo));
        assert!(whole.unwrap().iter().all(|(_, r)| r.is_ok()));
        let read = source.read_chunk(0, n, &todo);
        assert!(read
            .iter()
            .all(|(_, s)| s.as_ref().is_ok_and(|s| s.intact())));
        let len = std::fs::metadata(&path).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(len / 2)
            .unwrap();
        let measured = source
            .measure_chunk(&plan, &CpuBackend, None, read)
            .unwrap();
        assert_eq!(measured.len(), n);
        for (record, r) in measured {
            let e = r.expect_err("a record of the shrunk file");
            assert!(
                e.to_string().contains(CHANGED_WHILE_READ),
                "record {record}: {e}"
            );
        }
    }

    /// A baseline no longer than the harmonic choice's records is read once: the chunk the
    /// plan read is kept and gives the same baseline as reading it again. A kept chunk that
    /// is not the first chunk's records is not used.
    #[test]
    fn a_small_baseline_is_read_once_for_its_plan_and_its_lines() {
        let healthy = open("baseline.h5");
        let n = healthy.reader.n_records();
        let config = DiagnosisConfig::default();
        assert!(n <= config.harmonics.records && n <= healthy.chunk_records);
        let (plan, first) = plan_for_reading(config.clone(), &healthy, &[]).unwrap();
        let first = first.expect("the whole first chunk was read for the plan");
        assert_eq!(first.0.len(), n);
        assert_eq!(
            plan.combs,
            plan_for(config.clone(), &healthy, &[]).unwrap().combs
        );
        let reread = build_baseline(&plan, &CpuBackend, &healthy).unwrap().0;
        let shifted = FirstChunk(healthy.read_chunk(1, n - 1, &(1..n).collect::<Vec<_>>()));
        assert_eq!(
            build_baseline_from(&plan, &CpuBackend, &healthy, Some(first))
                .unwrap()
                .0,
            reread
        );
        assert_eq!(
            build_baseline_from(&plan, &CpuBackend, &healthy, Some(shifted))
                .unwrap()
                .0,
            reread
        );
        // Fixed harmonics read nothing for the plan, so nothing is kept.
        let mut fixed = config;
        fixed.harmonics.choose = crate::method::plan::HarmonicsMode::Fixed;
        assert!(plan_for_reading(fixed, &healthy, &[]).unwrap().1.is_none());
    }

    /// Records held in memory (the Python package's path) are planned, combined and
    /// diagnosed exactly as the archive they were read from.
    #[test]
    fn records_in_memory_are_planned_and_diagnosed_as_their_archive() {
        let healthy = open("baseline.h5");
        let config = DiagnosisConfig::default();
        let plan = plan_for(config.clone(), &healthy, &[]).unwrap();
        let samples = records(&healthy);
        let held = raw(&samples, &healthy.input_rpm);
        let (fs, name) = (healthy.sample_rate_hz, healthy.path());
        let in_memory = plan_for_records(config, name, &healthy.gearbox, fs, &held).unwrap();
        assert_eq!(in_memory.combs, plan.combs);
        assert_eq!(in_memory.resolution_hz, plan.resolution_hz);
        assert_eq!(
            in_memory.config.model.mesh_harmonics,
            plan.config.model.mesh_harmonics
        );

        let (baseline, failed) = build_baseline(&plan, &CpuBackend, &healthy).unwrap();
        let (from_records, none) =
            build_baseline_from_records(&plan, &CpuBackend, &healthy.gearbox, name, fs, &held)
                .unwrap();
        assert!(failed.is_empty() && none.is_empty());
        assert_eq!(from_records, baseline);

        let fleet = open("fleet.h5");
        let mut rows = Vec::new();
        diagnose_source(&plan, &CpuBackend, &baseline, &fleet, |o| rows.push(o)).unwrap();
        let mut samples = records(&fleet);
        samples[4].iter_mut().for_each(|x| *x = 1.0);
        let tested = raw(&samples, &fleet.input_rpm);
        let got = diagnose_records(&plan, &CpuBackend, &baseline, fs, &tested).unwrap();
        assert_eq!(got.len(), rows.len());
        for (i, (g, row)) in got.iter().zip(&rows).enumerate() {
            match (g, &row.result) {
                (Ok(a), Ok(b)) if i != 4 => assert_eq!(a, b, "record {i}"),
                (Err(reason), _) if i == 4 => assert!(reason.contains("constant"), "{reason}"),
                _ => panic!("record {i}: {g:?}"),
            }
        }
    }
}
