//! One record's preparation: its spectrum, noise floors, refined speed (order tracked where
//! needed), band limits and envelope lines, all from one Hann-windowed f32 transform of the
//! record (two when it is tracked: the resampled record has its own).

use std::sync::{Arc, Mutex};

use crate::backend::RecordBands;
use crate::method::comb::{Band, LineMeasure};
use crate::method::plan::Plan;
use crate::method::screen;
use crate::method::spectrum::{
    self, quantile, refine_carrier_hz, Bin, Sample, Spectrum, SpectrumAnalyzer, Transform,
};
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

/// The analyzer for records of `n` samples at `sample_rate_hz`, built once (its window and
/// FFT plan) and shared; the last few lengths are kept.
pub fn analyzer(n: usize, sample_rate_hz: f64) -> Arc<SpectrumAnalyzer> {
    type Cache = Vec<(usize, u64, Arc<SpectrumAnalyzer>)>;
    static CACHE: Mutex<Cache> = Mutex::new(Vec::new());
    let key = (n, sample_rate_hz.to_bits());
    let cached = |cache: &Cache| {
        cache
            .iter()
            .find(|c| (c.0, c.1) == key)
            .map(|c| c.2.clone())
    };
    let lock = || CACHE.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(a) = cached(&lock()) {
        return a;
    }
    // Built with the cache unlocked: the build joins on the pool, and a pool thread waiting
    // there may run another record's job that asks for an analyzer (a lock held across it
    // would be taken twice by that thread). Two first callers may both build; one is kept.
    let built = Arc::new(SpectrumAnalyzer::new(n, sample_rate_hz));
    let mut cache = lock();
    if let Some(a) = cached(&cache) {
        return a;
    }
    if cache.len() == 4 {
        cache.remove(0);
    }
    cache.push((key.0, key.1, built.clone()));
    built
}

/// Spectrum, noise floors, refined speed and band limits of one record. The reason on failure.
pub fn prepare<A: Transform, S: Sample>(
    plan: &Plan,
    analyzer: &A,
    signal: &[S],
    input_rpm: f64,
) -> std::result::Result<Prepared, String> {
    if !(input_rpm.is_finite() && input_rpm > 0.0) {
        return Err(format!(
            "input speed {input_rpm} rpm is not a positive number"
        ));
    }
    // One pass tells whether any sample is NaN or infinite (only then find which), and
    // whether the record is clipped or drops out (the screen).
    let (total, screened) = screen::sum_and_screen(&plan.config.screen, signal);
    if !total.is_finite() {
        if let Some(k) = signal.iter().position(|v| !v.to_f32().is_finite()) {
            return Err(format!(
                "sample {k} is {} (non-finite samples)",
                signal[k].to_f32()
            ));
        }
        return Err("the samples' sum overflows (values near f32::MAX)".into());
    }
    screened?;
    let df = analyzer.df();
    let n = analyzer.n_samples();
    let sample_rate = df * n as f64;
    plan.check_record(signal.len(), sample_rate, input_rpm / 60.0)?;
    let too_large = || spectrum::too_large_for_f32(spectrum::peak(signal), n);
    // Step 1: order tracking, when the speed moves within the record. The record's own
    // spectrum tells first: a steady record costs nothing more.
    let mode = plan.config.tracking.mode;
    let tol = plan.config.speed.tolerance;
    let fc_in = input_rpm / 60.0;
    let max_bin_at =
        |fc: f64, margin: f64| (plan.max_order * fc * (1.0 + margin) / df).ceil() as usize + 2;
    let scale = analyzer.scale();
    analyzer.transform(signal, total / n as f64, |x| {
        let first = Spectrum::from_bins(
            x,
            max_bin_at(fc_in, tol + plan.config.tracking.max_variation),
            scale,
            df,
        );
        if first.magnitude.iter().all(|&m| m == 0.0) {
            return Err("the record is constant (no vibration)".into());
        }
        let wanted = match mode {
            TrackingMode::Off => false,
            TrackingMode::On => true,
            TrackingMode::Auto => line_is_smeared(plan, &first, fc_in),
        };
        if !wanted {
            let info = TrackInfo {
                applied: false,
                rpm_min: input_rpm,
                rpm_max: input_rpm,
                rpm_mean: input_rpm,
                confidence: 0.0,
                note: None,
            };
            return finish(plan, x, first, fc_in, info, input_rpm, &too_large);
        }
        let (tracked, _, info) = track(
            &S::to_f32s(signal),
            x,
            sample_rate,
            fc_in,
            &plan.track_target,
            TrackingMode::On,
            plan.max_order / df,
        );
        match tracked {
            // A resampled record reads as if at the tracked mean speed; its own transform
            // feeds everything from here.
            Some(resampled) => {
                let fc = info.rpm_mean / 60.0;
                let mean = spectrum::sum(&resampled) / n as f64;
                analyzer.transform(&resampled, mean, |y| {
                    let spectrum = Spectrum::from_bins(y, max_bin_at(fc, tol), scale, df);
                    finish(plan, y, spectrum, fc, info, input_rpm, &too_large)
                })
            }
            None if mode == TrackingMode::On => {
                Err(info.note.unwrap_or_else(|| "order tracking failed".into()))
            }
            // `auto` tracks only smeared records: their untracked spectrum would be
            // diagnosed as a steady one (healthy records read as severe ring faults).
            None => {
                let note = info.note.unwrap_or_default();
                let why = note.strip_prefix("no tracking: ").unwrap_or(&note);
                Err(format!(
                    "the speed varies too much within the record to diagnose it (its lines \
                     are smeared, and order tracking failed: {why})"
                ))
            }
        }
    })
}

/// The whole spectrum (to the Nyquist bin) of a record as the diagnosis will see it: order
/// tracked first when `plan` would track it (a smeared line under `auto`, always under `on`),
/// so that the mesh harmonics are chosen from the spectra the combs will read (issue #11). A
/// tracked record reads as if at its tracked mean speed. `None` for non-finite samples.
pub fn diagnosed_spectrum<A: Transform, S: Sample>(
    plan: &Plan,
    analyzer: &A,
    signal: &[S],
    input_rpm: f64,
) -> Option<Spectrum> {
    let total = spectrum::sum(signal);
    if !total.is_finite() || signal.len() != analyzer.n_samples() {
        return None;
    }
    let (n, df, scale) = (analyzer.n_samples(), analyzer.df(), analyzer.scale());
    let fc = input_rpm / 60.0;
    analyzer.transform(signal, total / n as f64, |x| {
        let first = Spectrum::from_bins(x, n / 2, scale, df);
        let wanted = fc.is_finite()
            && fc > 0.0
            && match plan.config.tracking.mode {
                TrackingMode::Off => false,
                TrackingMode::On => true,
                TrackingMode::Auto => line_is_smeared(plan, &first, fc),
            };
        if !wanted {
            return Some(first);
        }
        let (tracked, _, _) = track(
            &S::to_f32s(signal),
            x,
            df * n as f64,
            fc,
            &plan.track_target,
            TrackingMode::On,
            plan.max_order / df,
        );
        match tracked {
            Some(resampled) => {
                let mean = spectrum::sum(&resampled) / n as f64;
                analyzer.transform(&resampled, mean, |y| {
                    Some(Spectrum::from_bins(y, n / 2, scale, df))
                })
            }
            None => Some(first),
        }
    })
}

/// Steps 2 on, from the transform the spectrum came from: noise floors, refined speed, bands
/// and envelope lines.
fn finish<B: Bin>(
    plan: &Plan,
    transform: &[B],
    spectrum: Spectrum,
    fc_given: f64,
    mut tracking: TrackInfo,
    input_rpm: f64,
    too_large: &dyn Fn() -> Option<String>,
) -> std::result::Result<Prepared, String> {
    let df = spectrum.df;
    let tol = plan.config.speed.tolerance;
    // Noise floor per harmonic region, from the regions placed at the given speed.
    let comb_cfg = &plan.config.comb;
    let floors: Vec<f64> = plan
        .regions
        .iter()
        .map(|r| {
            let (bins, stride) = r.floor_bins(fc_given, df, spectrum.magnitude.len());
            let power: Vec<f64> = spectrum.magnitude[bins]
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
        &plan.speed_fault_lines,
    )
    .filter(|s| s.carrier_hz.is_finite())
    .ok_or_else(|| speed_not_found(plan, input_rpm, too_large()))?;
    let fc = speed.carrier_hz;
    if !tracking.applied {
        // Steady (or untracked) record: its range is the speed found in it.
        tracking.rpm_min = fc * 60.0;
        tracking.rpm_max = fc * 60.0;
        tracking.rpm_mean = fc * 60.0;
    }

    let bands = line_bands(plan, fc, df, spectrum.magnitude.len() - 1, &floors);
    let envelope = plan.envelope.measure(transform, df, fc, comb_cfg);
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

/// The reason a record's speed was not found: its samples too large for an f32 spectrum
/// (`too_large`, from [`spectrum::too_large_for_f32`]), or no mesh line standing out where the
/// given speed puts it. Both backends give it.
pub fn speed_not_found(plan: &Plan, input_rpm: f64, too_large: Option<String>) -> String {
    too_large.unwrap_or_else(|| {
        format!(
            "no mesh line stands out within ±{:.1} % of the given speed {input_rpm} rpm",
            plan.config.speed.tolerance * 100.0
        )
    })
}

/// One band per plan line at carrier speed `fc`, in a spectrum whose last bin is `last`,
/// with its region's noise floor (flat line order).
pub fn line_bands(plan: &Plan, fc: f64, df: f64, last: usize, floors: &[f64]) -> Vec<Band> {
    let hmin = plan.config.comb.min_half_width_bins as usize;
    // A record too short for the minimum width still gets centres inside its spectrum.
    let edge = hmin.min(last / 2);
    plan.lines()
        .map(|l| {
            let centre = ((l.order * fc / df).round() as usize).clamp(edge, last - edge);
            let max_half_width = ((l.max_half_width_orders * fc / df).floor() as usize).max(hmin);
            Band {
                centre,
                min_half_width: hmin,
                max_half_width,
                floor_power: floors[l.region],
            }
        })
        .collect()
}

/// Whether the record's lines are smeared by a speed change: over the plan's reference lines
/// (the strongest healthy lines), the Hann main lobes (±2 bins around each peak) hold under
/// 70 % of the energy within ±8 bins. A steady line keeps nearly all of it in its lobe;
/// weighting by energy lets the strong lines decide.
pub fn line_is_smeared(plan: &Plan, spectrum: &Spectrum, fc: f64) -> bool {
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

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    /// First calls for a new length from many pool threads at once all get one analyzer, and
    /// none waits on a lock it holds itself (the build joins on the pool while others ask).
    #[test]
    fn first_calls_from_the_pool_share_one_analyzer() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        let got: Vec<Arc<SpectrumAnalyzer>> = pool.install(|| {
            (0..64)
                .into_par_iter()
                .map(|_| analyzer(3 << 14, 12_345.0))
                .collect()
        });
        assert!(got.iter().all(|a| Arc::ptr_eq(a, &got[0])));
        assert_eq!(got[0].n_samples(), 3 << 14);
        assert!(Arc::ptr_eq(&analyzer(3 << 14, 12_345.0), &got[0]));
    }

    /// A minimum width wider than half a short record's spectrum keeps every band inside it
    /// (the clamp's bounds crossed, a panic).
    #[test]
    fn bands_of_a_record_shorter_than_the_minimum_width_stay_in_its_spectrum() {
        use crate::method::geometry::{Gearbox, GearboxSpec};
        use crate::method::plan::DiagnosisConfig;
        let mut config = DiagnosisConfig::default();
        config.comb.min_half_width_bins = 600;
        let gearbox = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let plan = Plan::new(gearbox, config, 913.0, 1.0).unwrap();
        let (fc, df, last) = (913.0 / 60.0, 1.0, 1000);
        let floors = vec![1.0; plan.regions.len()];
        let bands = line_bands(&plan, fc, df, last, &floors);
        assert!(!bands.is_empty());
        assert!(bands.iter().all(|b| b.centre <= last), "{bands:?}");
    }
}
