//! The diagnosis pipeline over records and archives: spectrum and speed per record (CPU, in
//! parallel), then the comb and the ALR on a backend, then location and severity.
//!
//! Every per-record failure becomes an [`Error::Record`] in the output stream; the rest of the
//! batch goes on.

use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::baseline::{Reference, References};

use crate::archive::Layout;
use crate::backend::{Backend, RecordBands};
use crate::comb::{Band, LineMeasure};
use crate::error::{Error, Result};
use crate::geometry::{Gearbox, GearboxSpec};
use crate::indicator::{
    combine_baseline, combine_witnesses, decide, evidence, Alr, Evidence, Location, Severity,
    Witness,
};
use crate::ingest::Reader;
use crate::plan::Plan;
use crate::spectrum::{quantile, refine_carrier_hz, SpectrumAnalyzer};
use crate::track::{track, TrackInfo, TrackingMode};

/// A record's spectrum and bands, with the speed found in it.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub bands: RecordBands,
    pub carrier_hz: f64,
    pub tracking: TrackInfo,
    /// Envelope order lines, in the plan's `bands × orders` layout.
    pub envelope: Vec<LineMeasure>,
}

/// Spectrum, noise floors, refined speed and band limits of one record. The reason on failure.
pub fn prepare(
    plan: &Plan,
    analyzer: &SpectrumAnalyzer,
    signal: &[f64],
    input_rpm: f64,
) -> std::result::Result<Prepared, String> {
    if !(input_rpm.is_finite() && input_rpm > 0.0) {
        return Err(format!(
            "input speed {input_rpm} rpm is not a positive number"
        ));
    }
    // One pass tells whether any sample is NaN or infinite; only then find which.
    if !signal.iter().sum::<f64>().is_finite() {
        if let Some(k) = signal.iter().position(|v| !v.is_finite()) {
            return Err(format!("sample {k} is {} (non-finite samples)", signal[k]));
        }
        return Err("the samples' sum overflows (values near f64::MAX)".into());
    }
    let sample_rate = analyzer.df() * analyzer.n_samples() as f64;
    plan.check_record(signal.len(), sample_rate, input_rpm / 60.0)?;
    let df = analyzer.df();
    // Step 1: order tracking, when the speed moves within the record. The record's own
    // spectrum tells first: a steady record costs nothing more.
    let mode = plan.config.tracking.mode;
    let tol = plan.config.speed.tolerance;
    let fc_in = input_rpm / 60.0;
    let max_bin_at =
        |fc: f64, margin: f64| (plan.max_order * fc * (1.0 + margin) / df).ceil() as usize + 2;
    let first = analyzer.analyze(
        signal,
        max_bin_at(fc_in, tol + plan.config.tracking.max_variation),
    );
    if first.magnitude.iter().all(|&m| m == 0.0) {
        return Err("the record is constant (no vibration)".into());
    }
    let wanted = match mode {
        TrackingMode::Off => false,
        TrackingMode::On => true,
        TrackingMode::Auto => line_is_smeared(plan, &first, fc_in),
    };
    let (spectrum, fc_given, mut tracking, resampled) = if wanted {
        let (tracked, _, info) = track(
            signal,
            sample_rate,
            fc_in,
            &plan.track_target,
            TrackingMode::On,
            plan.max_order / df,
        );
        match tracked {
            // A resampled record reads as if at the tracked mean speed.
            Some(resampled) => {
                let fc = info.rpm_mean / 60.0;
                let spectrum = analyzer.analyze(&resampled, max_bin_at(fc, tol));
                (spectrum, fc, info, Some(resampled))
            }
            None if mode == TrackingMode::On => {
                return Err(info.note.unwrap_or_else(|| "order tracking failed".into()))
            }
            None => (first, fc_in, info, None),
        }
    } else {
        let info = TrackInfo {
            applied: false,
            rpm_min: input_rpm,
            rpm_max: input_rpm,
            rpm_mean: input_rpm,
            confidence: 0.0,
            note: None,
        };
        (first, fc_in, info, None)
    };

    // Noise floor per harmonic region, from the regions placed at the given speed.
    let comb_cfg = &plan.config.comb;
    let floors: Vec<f64> = plan
        .regions
        .iter()
        .map(|r| {
            let lo = ((r.lo_order * fc_given / df) as usize).min(spectrum.magnitude.len() - 1);
            let hi = ((r.hi_order * fc_given / df).ceil() as usize).min(spectrum.magnitude.len());
            // A quantile needs no more than ~16k bins; long records are subsampled.
            let stride = ((hi - lo) / 16_384).max(1);
            let power: Vec<f64> = spectrum.magnitude[lo..hi]
                .iter()
                .step_by(stride)
                .map(|m| m * m)
                .collect();
            comb_cfg.floor_power_from_quantile(quantile(&power, comb_cfg.floor_quantile))
        })
        .collect();
    let floor_amplitude = floors.iter().cloned().fold(f64::INFINITY, f64::min).sqrt();

    let speed = refine_carrier_hz(
        &spectrum,
        &plan.reference_lines,
        fc_given,
        tol,
        floor_amplitude,
    )
    .ok_or_else(|| {
        format!(
            "no mesh line stands out within ±{:.1} % of the given speed {input_rpm} rpm",
            tol * 100.0
        )
    })?;
    let fc = speed.carrier_hz;
    if !tracking.applied {
        // Steady (or untracked) record: its range is the speed found in it.
        tracking.rpm_min = fc * 60.0;
        tracking.rpm_max = fc * 60.0;
        tracking.rpm_mean = fc * 60.0;
    }

    let hmin = comb_cfg.min_half_width_bins as usize;
    let last = spectrum.magnitude.len() - 1;
    let bands = plan
        .lines()
        .map(|l| {
            let centre = ((l.order * fc / df).round() as usize).clamp(hmin, last - hmin);
            let max_half_width = ((l.max_half_width_orders * fc / df).floor() as usize).max(hmin);
            Band {
                centre,
                min_half_width: hmin,
                max_half_width,
                floor_power: floors[l.region],
            }
        })
        .collect();
    // The envelope is demodulated from the record the spectrum came from.
    let envelope = plan.envelope.measure(
        analyzer,
        resampled.as_deref().unwrap_or(signal),
        fc,
        comb_cfg,
    );
    Ok(Prepared {
        bands: RecordBands {
            magnitude: spectrum.magnitude,
            bands,
        },
        carrier_hz: fc,
        tracking,
        envelope,
    })
}

/// Whether the record's lines are smeared by a speed change: over the plan's reference lines
/// (the strongest healthy lines), the Hann main lobes (±2 bins around each peak) hold under
/// 70 % of the energy within ±8 bins. A steady line keeps nearly all of it in its lobe;
/// weighting by energy lets the strong lines decide.
fn line_is_smeared(plan: &Plan, spectrum: &crate::spectrum::Spectrum, fc: f64) -> bool {
    let df = spectrum.df;
    let m = &spectrum.magnitude;
    let at = |k: isize| -> f64 {
        if k >= 0 && (k as usize) < m.len() {
            m[k as usize] * m[k as usize]
        } else {
            0.0
        }
    };
    let (mut lobes, mut windows) = (0.0, 0.0);
    for &(order, _) in &plan.reference_lines {
        let centre = (order * fc / df).round() as isize;
        let reach = (plan.config.speed.tolerance * order * fc / df).ceil() as isize + 2;
        let Some(k) = (centre - reach..=centre + reach).max_by(|&a, &b| at(a).total_cmp(&at(b)))
        else {
            continue;
        };
        lobes += (k - 2..=k + 2).map(at).sum::<f64>();
        windows += (k - 8..=k + 8).map(at).sum::<f64>();
    }
    windows > 0.0 && lobes < 0.7 * windows
}

/// The healthy reference: combined line magnitudes of a set of healthy records.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Baseline {
    /// One measure per plan line (flat order).
    pub lines: Vec<LineMeasure>,
    /// Median envelope order lines (plan's `bands × orders` layout).
    pub envelope: Vec<LineMeasure>,
    pub records: usize,
    pub gearbox: GearboxSpec,
    pub source: PathBuf,
}

/// The diagnosis of one record.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Diagnosis {
    pub carrier_hz: f64,
    pub refined_rpm: f64,
    /// Ring, sun, planet.
    pub alr: [Alr; 3],
    /// The envelope-order witness of each hypothesis (ring, sun, planet), in eq 6's units.
    pub envelope: [Alr; 3],
    pub location: Location,
    pub severity: Severity,
    /// Which witness decided the location, and whether the two agree
    /// (`indicator::combine_witnesses`).
    pub witness: Witness,
    pub agree: bool,
    /// What order tracking did.
    pub tracking: TrackInfo,
    /// Ring, sun, planet: exclusive and shared evidence, score (see `indicator::evidence`).
    pub evidence: [Evidence; 3],
    /// How clearly the evidence decided, 0..1 (`indicator::decide`).
    pub confidence: f64,
    /// Mesh harmonics the combs were built on.
    pub harmonics: Vec<u32>,
}

/// One row of output: a record and what became of it.
#[derive(Debug)]
pub struct RecordOutcome {
    pub file: PathBuf,
    /// None when the whole file failed.
    pub record: Option<usize>,
    pub id: Option<String>,
    pub label: Option<String>,
    pub input_rpm: Option<f64>,
    pub result: std::result::Result<Diagnosis, Error>,
}

/// How to read an archive, and what the user supplies or overrides.
#[derive(Clone, Debug, Default)]
pub struct SourceOptions {
    pub layout: Layout,
    pub sample_rate_hz: Option<f64>,
    pub input_rpm: Option<f64>,
    pub gearbox: Option<GearboxSpec>,
    /// Records read at a time.
    pub chunk_records: usize,
    /// The layout of MATLAB v7.3 files (told apart by their header), e.g. from
    /// [`Layout::mat`]; other files keep `layout`. None: every file uses `layout`.
    pub mat_layout: Option<Layout>,
    /// Read archives in a worker process run from this executable (the `epicycle` binary,
    /// which answers [`crate::ingest::WORKER_SUBCOMMAND`]), so that a crash of the HDF5
    /// library costs one file, not the run. None: read in this process.
    pub isolation: Option<PathBuf>,
}

/// An opened archive with its gearbox, sample rate and per-record speeds resolved.
pub struct Source {
    pub reader: Reader,
    pub gearbox: GearboxSpec,
    pub sample_rate_hz: f64,
    pub input_rpm: Vec<f64>,
    chunk_records: usize,
}

impl Source {
    pub fn open(path: &Path, options: &SourceOptions) -> Result<Self> {
        let layout = match &options.mat_layout {
            Some(mat) if crate::archive::is_mat_file(path) => mat,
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
            reader,
            gearbox,
            sample_rate_hz,
            input_rpm,
            chunk_records: options.chunk_records.max(1),
        })
    }

    pub fn path(&self) -> &Path {
        self.reader.path()
    }

    /// Bin spacing of this archive's records.
    pub fn resolution_hz(&self) -> f64 {
        self.sample_rate_hz / self.reader.n_samples() as f64
    }

    /// Prepares the records `todo` of a chunk read from `start` (or failed to read).
    fn prepare_chunk(
        &self,
        plan: &Plan,
        analyzer: &SpectrumAnalyzer,
        start: usize,
        signals: Result<Vec<Vec<f64>>>,
        todo: &[usize],
    ) -> Vec<(usize, std::result::Result<Prepared, Error>)> {
        match signals {
            Ok(signals) => todo
                .par_iter()
                .map(|&record| {
                    let r = match signals.get(record - start) {
                        Some(s) => prepare(plan, analyzer, s, self.input_rpm[record]),
                        None => Err("the archive returned fewer records than asked".into()),
                    };
                    (
                        record,
                        r.map_err(|reason| Error::record(self.path(), record, reason)),
                    )
                })
                .collect(),
            Err(e) => todo
                .iter()
                .map(|&record| {
                    let reason = format!("cannot read: {e}");
                    (record, Err(Error::record(self.path(), record, reason)))
                })
                .collect(),
        }
    }

    /// Runs `f` over chunks of prepared records, in record order. Records that fail to read
    /// or prepare come back as errors.
    fn for_each_prepared_chunk(
        &self,
        plan: &Plan,
        mut f: impl FnMut(Vec<(usize, std::result::Result<Prepared, Error>)>) -> Result<()>,
    ) -> Result<()> {
        let analyzer = SpectrumAnalyzer::new(self.reader.n_samples(), self.sample_rate_hz);
        let n = self.reader.n_records();
        let mut start = 0;
        while start < n {
            let count = self.chunk_records.min(n - start);
            let todo: Vec<usize> = (start..start + count).collect();
            let signals = self.reader.read_records(start, count);
            f(self.prepare_chunk(plan, &analyzer, start, signals, &todo))?;
            start += count;
        }
        Ok(())
    }
}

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
    source.for_each_prepared_chunk(plan, |chunk| {
        let mut ok = Vec::new();
        for (_, r) in chunk {
            match r {
                Ok(p) => {
                    ok.push(p.bands);
                    envelopes.push(p.envelope);
                }
                Err(e) => failures.push(e),
            }
        }
        measures.extend(backend.measure(&plan.config.comb, &ok)?);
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
        },
        failures,
    ))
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
    source.for_each_prepared_chunk(plan, |chunk| {
        diagnose_prepared(plan, backend, baseline, source, chunk)?
            .into_iter()
            .for_each(&mut emit);
        Ok(())
    })
}

/// The comb, ALR, location and severity of a chunk of prepared records: one outcome each.
fn diagnose_prepared(
    plan: &Plan,
    backend: &dyn Backend,
    baseline: &Baseline,
    source: &Source,
    chunk: Vec<(usize, std::result::Result<Prepared, Error>)>,
) -> Result<Vec<RecordOutcome>> {
    let thresholds = plan.config.thresholds;
    let mut batch = Vec::new();
    let mut found = Vec::new();
    let mut slots = Vec::with_capacity(chunk.len());
    for (record, r) in chunk {
        slots.push((
            record,
            r.map(|p| {
                found.push((p.carrier_hz, p.tracking, p.envelope));
                batch.push(p.bands);
                batch.len() - 1
            }),
        ));
    }
    // The measures come back to the CPU: the shared-line evidence is computed here.
    let measures = backend.measure(&plan.config.comb, &batch)?;
    drop(batch);
    let alrs = backend.alr(plan, &measures, &baseline.lines)?;
    let shared_ranges = plan.shared_ranges();
    let comb_lines = plan.combs.each_ref().map(|c| c.lines.len());
    let shared_with = plan
        .combs
        .each_ref()
        .map(|c| c.shared.iter().fold(0u8, |m, l| m | l.shared_with));
    Ok(slots
        .into_iter()
        .map(|(record, r)| {
            let meta = source.reader.meta(record);
            let result = r.map(|i| {
                let alr = alrs[i];
                let shared = std::array::from_fn(|h| {
                    let r = shared_ranges[h].clone();
                    plan.combs[h]
                        .shared
                        .iter()
                        .zip(measures[i][r.clone()].iter().zip(&baseline.lines[r]))
                        .map(|(l, (a, b))| (crate::indicator::alr_term(a, b), l.shared_with))
                        .collect()
                });
                let evidence = evidence(&alr, &comb_lines, &shared, &thresholds);
                let (location, severity, confidence) = decide(&evidence, &shared_with, &thresholds);
                let (carrier_hz, tracking, lines) = found[i].clone();
                let envelope = plan.envelope.witness(&lines, &baseline.envelope);
                let d = combine_witnesses(
                    (location, severity),
                    &evidence.map(|e| e.score),
                    &envelope,
                    &thresholds,
                    &plan.config.envelope.thresholds,
                );
                Diagnosis {
                    carrier_hz,
                    refined_rpm: carrier_hz * 60.0,
                    alr,
                    envelope,
                    location: d.location,
                    severity: d.severity,
                    witness: d.evidence,
                    agree: d.agree,
                    tracking,
                    evidence,
                    confidence,
                    harmonics: plan.harmonics().to_vec(),
                }
            });
            RecordOutcome {
                file: source.path().to_path_buf(),
                record: Some(record),
                id: meta.id,
                label: meta.label,
                input_rpm: source.input_rpm.get(record).copied(),
                result,
            }
        })
        .collect())
}

/// Builds the plan for a baseline and the archives to diagnose: the gearbox from the
/// baseline, the nominal speed its median, and the combs designed for the coarsest
/// resolution among the archives that can be served at all.
pub fn plan_for(
    config: crate::plan::DiagnosisConfig,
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
    let nominal_rpm = crate::spectrum::median(&rpm);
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
        crate::plan::HarmonicsMode::Fixed => None,
        crate::plan::HarmonicsMode::Auto => {
            let spectra = baseline_spectra(baseline, config.harmonics.records)?;
            if spectra.is_empty() {
                return Err(Error::Baseline {
                    file: baseline.path().to_path_buf(),
                    reason: "no record with finite samples to choose the mesh harmonics from \
                             (or give them with --harmonics 1,2,3)"
                        .into(),
                });
            }
            let c = crate::plan::choose_harmonics(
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
/// choice.
fn baseline_spectra(source: &Source, count: usize) -> Result<Vec<crate::spectrum::Spectrum>> {
    let n = source.reader.n_samples();
    let analyzer = SpectrumAnalyzer::new(n, source.sample_rate_hz);
    let take = count.max(1).min(source.reader.n_records());
    let signals = source.reader.read_records(0, take)?;
    Ok(signals
        .iter()
        .filter(|s| s.iter().sum::<f64>().is_finite())
        .map(|s| analyzer.analyze(s, n / 2))
        .collect())
}

/// Whether a (file, record) row is already done; `None` stands for the whole file.
pub type Skip<'a> = &'a (dyn Fn(&Path, Option<usize>) -> bool + Sync);

/// A whole `diagnose` run: a baseline (or a map from input files to baselines), any number of
/// archives to diagnose.
pub struct Job<'a> {
    /// The baseline for files the map does not name: a healthy archive or a saved baseline.
    pub baseline: Option<&'a Path>,
    pub baseline_map: Option<crate::baseline::BaselineMap>,
    pub inputs: &'a [PathBuf],
    pub options: SourceOptions,
    pub config: crate::plan::DiagnosisConfig,
    /// Rows already done (a resumed run): `(file, None)` for a whole file, `(file, Some(r))`
    /// for a record. Those are neither read nor emitted.
    pub skip: Option<Skip<'a>>,
}

/// What a run did besides the per-record rows.
pub struct JobSummary {
    /// The default baseline's plan at its own resolution, when there is a default baseline:
    /// the same in every shard of a run, so its parameters go into reports.
    pub reference: Option<Arc<Reference>>,
    /// The plans and baselines used, in the order first used.
    pub references: Vec<Arc<Reference>>,
    /// Baseline records that could not be used.
    pub baseline_failures: Vec<Error>,
    /// What the user should know about how files and baselines were paired.
    pub notes: Vec<String>,
    pub records_ok: usize,
    pub records_failed: usize,
    pub files_failed: usize,
}

impl JobSummary {
    pub fn any_failed(&self) -> bool {
        self.records_failed > 0 || self.files_failed > 0 || !self.baseline_failures.is_empty()
    }

    /// The default baseline's reference, or else the first used.
    pub fn primary(&self) -> Option<&Reference> {
        self.reference
            .as_deref()
            .or_else(|| self.references.first().map(|r| r.as_ref()))
    }

    /// Warnings of every plan used (and of the default's), each once.
    pub fn warnings(&self) -> Vec<String> {
        let mut all: Vec<String> = Vec::new();
        for r in self.reference.iter().chain(&self.references) {
            for w in r.plan.warnings() {
                if !all.contains(&w) {
                    all.push(w);
                }
            }
        }
        all
    }
}

/// Where `run_job` sends its rows, in input order then record order. `chunk_done` follows the
/// rows of each chunk: a point to flush at.
pub trait Sink: Send {
    fn row(&mut self, outcome: RecordOutcome) -> Result<()>;
    fn chunk_done(&mut self) -> Result<()> {
        Ok(())
    }
    /// An input was opened and will be diagnosed: it holds `records` records (some perhaps
    /// skipped as done). Called before its rows; for progress.
    fn file_opened(&mut self, _path: &Path, _records: usize) -> Result<()> {
        Ok(())
    }
}

/// What the compute stage hands the writer.
enum ToSink {
    Opened(PathBuf, usize),
    Rows(Vec<RecordOutcome>),
}

impl<F: FnMut(RecordOutcome) + Send> Sink for F {
    fn row(&mut self, outcome: RecordOutcome) -> Result<()> {
        self(outcome);
        Ok(())
    }
}

/// What the reader thread hands the compute stage.
enum Read {
    Failed(PathBuf, Error),
    Opened(std::sync::Arc<Source>),
    Chunk {
        source: std::sync::Arc<Source>,
        start: usize,
        todo: Vec<usize>,
        signals: Result<Vec<Vec<f64>>>,
    },
}

fn file_failed(file: PathBuf, e: Error) -> RecordOutcome {
    RecordOutcome {
        file,
        record: None,
        id: None,
        label: None,
        input_rpm: None,
        result: Err(e),
    }
}

/// Opens the inputs one at a time and reads their chunks (the records not skipped), so at
/// most a few archives are open at once and memory is bounded by the chunk size.
fn read_inputs(job: &Job, tx: std::sync::mpsc::SyncSender<Read>) {
    let skip = |p: &Path, r: Option<usize>| job.skip.is_some_and(|f| f(p, r));
    for path in job.inputs {
        if skip(path, None) {
            continue;
        }
        let source = match Source::open(path, &job.options) {
            Ok(s) => std::sync::Arc::new(s),
            Err(e) => {
                if tx.send(Read::Failed(path.clone(), e)).is_err() {
                    return;
                }
                continue;
            }
        };
        if tx.send(Read::Opened(source.clone())).is_err() {
            return;
        }
        let n = source.reader.n_records();
        let mut start = 0;
        while start < n {
            let count = source.chunk_records.min(n - start);
            let todo: Vec<usize> = (start..start + count)
                .filter(|&r| !skip(path, Some(r)))
                .collect();
            if !todo.is_empty() {
                let signals = source.reader.read_records(start, count);
                // A chunk that failed as a whole (a damaged record, a worker crash) is read
                // again record by record, so only the records that cannot be read fail.
                let chunks = match signals {
                    Err(_) if count > 1 && !source.reader.given_up() => todo
                        .iter()
                        .map(|&r| (r, vec![r], source.reader.read_records(r, 1)))
                        .collect(),
                    signals => vec![(start, todo, signals)],
                };
                for (start, todo, signals) in chunks {
                    let chunk = Read::Chunk {
                        source: source.clone(),
                        start,
                        todo,
                        signals,
                    };
                    if tx.send(chunk).is_err() {
                        return;
                    }
                }
            }
            start += count;
        }
    }
}

/// Runs a job as a pipeline: a reader thread opens the archives one at a time and reads
/// chunks of records, the calling thread computes each chunk (spectra on rayon, comb and ALR
/// on the backend), and a writer thread hands the rows to `sink`, so reading, computing and
/// writing overlap and memory is bounded by a few chunks. One outcome per record, and one per
/// archive that cannot be read at all. Only a baseline that cannot be used, or a sink that
/// fails, stops the run.
pub fn run_job(job: &Job, backend: &dyn Backend, mut sink: impl Sink) -> Result<JobSummary> {
    use std::sync::mpsc::sync_channel;
    let mut references = References::new(
        job.options.clone(),
        job.config.clone(),
        backend,
        job.baseline_map.clone(),
        job.baseline.map(Path::to_path_buf),
    );
    let default_reference = match job.baseline {
        Some(_) => Some(references.check_default()?),
        None => None,
    };
    let mut used: Vec<Arc<Reference>> = Vec::new();
    let (mut records_ok, mut records_failed, mut files_failed) = (0, 0, 0);
    std::thread::scope(|scope| -> Result<()> {
        // A rendezvous: the reader reads the next chunk while this one computes, no more, so
        // two chunks are in memory at most.
        let (read_tx, read_rx) = sync_channel::<Read>(0);
        let (row_tx, row_rx) = sync_channel::<ToSink>(4);
        scope.spawn(move || read_inputs(job, read_tx));
        let writer = scope.spawn(move || -> Result<()> {
            for msg in row_rx {
                match msg {
                    ToSink::Opened(path, records) => sink.file_opened(&path, records)?,
                    ToSink::Rows(rows) => {
                        for o in rows {
                            sink.row(o)?;
                        }
                        sink.chunk_done()?;
                    }
                }
            }
            Ok(())
        });
        // The archive being diagnosed: its analyzer and reference, or None when it has none.
        let mut current: Option<(SpectrumAnalyzer, Arc<Reference>)> = None;
        let mut compute = || -> Result<()> {
            for msg in read_rx.iter() {
                let rows = match msg {
                    Read::Failed(path, e) => vec![file_failed(path, e)],
                    Read::Opened(source) => match references.for_source(&source) {
                        Ok(reference) => {
                            if !used.iter().any(|r| Arc::ptr_eq(r, &reference)) {
                                used.push(reference.clone());
                            }
                            let analyzer = SpectrumAnalyzer::new(
                                source.reader.n_samples(),
                                source.sample_rate_hz,
                            );
                            current = Some((analyzer, reference));
                            let opened = ToSink::Opened(
                                source.path().to_path_buf(),
                                source.reader.n_records(),
                            );
                            if row_tx.send(opened).is_err() {
                                break;
                            }
                            continue;
                        }
                        Err(e) => {
                            current = None;
                            vec![file_failed(source.path().to_path_buf(), e)]
                        }
                    },
                    Read::Chunk {
                        source,
                        start,
                        todo,
                        signals,
                    } => {
                        let Some((analyzer, pb)) = &current else {
                            continue;
                        };
                        let prepared =
                            source.prepare_chunk(&pb.plan, analyzer, start, signals, &todo);
                        diagnose_prepared(&pb.plan, backend, &pb.baseline, &source, prepared)?
                    }
                };
                for o in &rows {
                    match (&o.result, o.record) {
                        (Ok(_), _) => records_ok += 1,
                        (Err(_), Some(_)) => records_failed += 1,
                        (Err(_), None) => files_failed += 1,
                    }
                }
                if row_tx.send(ToSink::Rows(rows)).is_err() {
                    break; // the writer failed; its error is returned below
                }
            }
            Ok(())
        };
        let computed = compute();
        drop(row_tx);
        // Unblock the reader if compute stopped early.
        drop(read_rx);
        let written = writer.join().expect("writer thread panicked");
        computed.and(written)
    })?;
    Ok(JobSummary {
        reference: default_reference,
        references: used,
        baseline_failures: std::mem::take(&mut references.skipped),
        notes: std::mem::take(&mut references.notes),
        records_ok,
        records_failed,
        files_failed,
    })
}

/// Sorts inputs into the canonical order of reports: by path, as text (byte order). Shards
/// and merges rely on it.
pub fn canonical_order(inputs: &mut [PathBuf]) {
    inputs.sort_by(|a, b| a.to_string_lossy().cmp(&b.to_string_lossy()));
}

/// The inputs of shard `k` of `n` (1-based): those whose index in the canonical order is
/// `k - 1` modulo `n`. Every shard of a run must be given the same inputs.
pub fn shard(inputs: &[PathBuf], k: usize, n: usize) -> Vec<PathBuf> {
    inputs
        .iter()
        .enumerate()
        .filter(|(i, _)| n > 0 && i % n == k.wrapping_sub(1))
        .map(|(_, p)| p.clone())
        .collect()
}

/// Expands `diagnose`'s inputs: files as given, directories recursively (files ending in
/// `.h5`, `.hdf5`, `.he5` or `.mat`), and glob patterns. Sorted within each argument and
/// without duplicates, so runs are reproducible. An argument that matches nothing is an error
/// for that argument only.
pub fn expand_inputs(args: &[PathBuf]) -> (Vec<PathBuf>, Vec<Error>) {
    fn is_archive(p: &Path) -> bool {
        matches!(
            p.extension()
                .and_then(|e| e.to_str())
                .map(|e| e.to_ascii_lowercase())
                .as_deref(),
            Some("h5" | "hdf5" | "he5" | "mat")
        )
    }
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out)?;
            } else if is_archive(&p) {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut files = Vec::new();
    let mut errors = Vec::new();
    for arg in args {
        let text = arg.to_string_lossy();
        if arg.is_dir() {
            let before = files.len();
            if let Err(source) = walk(arg, &mut files) {
                errors.push(Error::Io {
                    path: arg.clone(),
                    source,
                });
            } else if files.len() == before {
                errors.push(Error::archive(
                    arg,
                    "directory holds no .h5/.hdf5/.mat file",
                ));
            }
        } else if !arg.exists() && text.contains(['*', '?', '[']) {
            match glob::glob(&text) {
                Ok(paths) => {
                    let mut found: Vec<PathBuf> = paths.filter_map(|p| p.ok()).collect();
                    found.sort();
                    if found.is_empty() {
                        errors.push(Error::archive(arg, "pattern matches no file"));
                    }
                    files.extend(found);
                }
                Err(e) => errors.push(Error::archive(arg, format!("bad pattern: {e}"))),
            }
        } else {
            files.push(arg.clone());
        }
    }
    let mut seen = std::collections::HashSet::new();
    files.retain(|p| seen.insert(p.clone()));
    (files, errors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_expand_from_directories_and_globs() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("turbine-7");
        std::fs::create_dir(&sub).unwrap();
        for p in ["a.h5", "b.txt", "turbine-7/c.hdf5", "turbine-7/d.mat"] {
            std::fs::write(dir.path().join(p), b"x").unwrap();
        }
        let (files, errors) = expand_inputs(&[dir.path().to_path_buf()]);
        assert!(errors.is_empty());
        let names: Vec<String> = files
            .iter()
            .map(|p| p.strip_prefix(dir.path()).unwrap().display().to_string())
            .collect();
        assert_eq!(names, ["a.h5", "turbine-7/c.hdf5", "turbine-7/d.mat"]);
        let pattern = dir.path().join("turbine-*/*.hdf5");
        let (files, errors) =
            expand_inputs(&[pattern, dir.path().join("a.h5"), dir.path().join("a.h5")]);
        assert!(errors.is_empty());
        assert_eq!(files.len(), 2, "{files:?}");
        let (_, errors) = expand_inputs(&[dir.path().join("none-*.h5")]);
        assert_eq!(errors.len(), 1);
    }
}
