//! One record's preparation: its spectrum, noise floors, refined speed (order tracked where
//! needed), band limits and envelope lines; and the rows a run produces for it.

use serde::Serialize;
use std::path::PathBuf;

use crate::backend::RecordBands;
use crate::error::Error;
use crate::method::alarm::{Alarms, HealthySpread};
use crate::method::comb::{Band, LineMeasure};
use crate::method::geometry::GearboxSpec;
use crate::method::indicator::{Alr, Evidence, Location, Severity, Witness};
use crate::method::plan::Plan;
use crate::method::spectrum::{quantile, refine_carrier_hz, SpectrumAnalyzer};
use crate::method::track::{track, TrackInfo, TrackingMode};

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
fn line_is_smeared(plan: &Plan, spectrum: &crate::method::spectrum::Spectrum, fc: f64) -> bool {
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
    /// Each record against the median of the others, when there were at least 3: what the
    /// alarms are learnt from (`method::alarm`).
    pub spread: Option<HealthySpread>,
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
    /// The alarm levels the record was judged against (`method::alarm`).
    #[serde(default)]
    pub alarms: Alarms,
    /// The deciding score over its alarm (≥ 1 for a fault); for a healthy record the largest
    /// score over its alarm (< 1).
    #[serde(default)]
    pub margin: f64,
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
