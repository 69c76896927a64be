//! The GPU backend against the CPU oracle, on random spectra and on synthetic records. These
//! run wherever wgpu finds an adapter (in CI: Mesa's lavapipe, required there through
//! `EPICYCLE_REQUIRE=gpu`); elsewhere they say they skipped.

use crate::common;

use common::*;
use rand::{Rng, SeedableRng};
use std::sync::{Arc, Mutex};

use epicycle::backend::gpu::{AdapterChoice, GpuBackend, GpuContext, Submission, ALR_TOLERANCE};
use epicycle::backend::{
    cpu::{line_is_smeared, CpuBackend},
    Backend, Measured, RawRecord, RecordBands, WithCpuFallback,
};
use epicycle::error::{Error, Result};
use epicycle::method::comb::{Band, LineMeasure};
use epicycle::method::geometry::{Gearbox, GearboxSpec};
use epicycle::method::indicator::{combine_baseline, locate, Alr};
use epicycle::method::plan::{DiagnosisConfig, Plan};
use epicycle::method::spectrum::{refine_carrier_hz, Spectrum, SpectrumAnalyzer};
use epicycle::simulate::synth::Fleet;

fn gpu() -> Option<GpuBackend> {
    match GpuContext::new(AdapterChoice::Any) {
        Ok(Some(ctx)) => {
            eprintln!("GPU adapter: {}", ctx.describe());
            Some(GpuBackend::new(ctx).expect("shaders compile"))
        }
        Ok(None) => {
            missing(
                "gpu",
                "no GPU adapter (install mesa-vulkan-drivers for lavapipe)",
            );
            None
        }
        Err(e) => {
            missing("gpu", &format!("GPU adapter unusable: {e}"));
            None
        }
    }
}

fn paper_plan(df: f64) -> Plan {
    let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
    Plan::new(g, DiagnosisConfig::default(), 913.0, df).unwrap()
}

/// Rayleigh noise with peaks at random band centres, bands laid out as `prepare` would.
fn random_batch(plan: &Plan, records: usize, seed: u64) -> Vec<RecordBands> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let df = plan.resolution_hz;
    (0..records)
        .map(|_| {
            let fc = plan.nominal.carrier_hz * (1.0 + rng.gen_range(-0.01..0.01));
            let len = (plan.max_order * fc * 1.02 / df) as usize + 8;
            let sigma: f64 = rng.gen_range(1e-3..1e-2);
            let mut magnitude: Vec<f64> = (0..len)
                .map(|_| {
                    let (a, b): (f64, f64) = (rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
                    sigma * (a * a + b * b).sqrt()
                })
                .collect();
            let bands: Vec<Band> = plan
                .lines()
                .map(|l| {
                    let centre = ((l.order * fc / df).round() as usize).clamp(2, len - 3);
                    if rng.gen_bool(0.4) {
                        // A Hann main lobe, possibly smeared over a few bins.
                        let amp = rng.gen_range(0.5..50.0) * sigma;
                        let spread = rng.gen_range(1..4usize);
                        let lo = centre.saturating_sub(2 * spread);
                        let hi = (centre + 2 * spread).min(len);
                        for (k, m) in magnitude.iter_mut().enumerate().take(hi).skip(lo) {
                            let x = (k as f64 - centre as f64) / spread as f64;
                            *m += amp * (-x * x).exp();
                        }
                    }
                    Band {
                        centre,
                        min_half_width: 2,
                        max_half_width: ((l.max_half_width_orders * fc / df) as usize).max(2),
                        floor_power: sigma * sigma * 1.3,
                    }
                })
                .collect();
            RecordBands { magnitude, bands }
        })
        .collect()
}

/// Bands where the two backends took different decisions (half-width or floor gate).
fn decision_mismatches(cpu: &[LineMeasure], gpu: &[LineMeasure]) -> usize {
    assert_eq!(cpu.len(), gpu.len(), "both backends measure every band");
    cpu.iter()
        .zip(gpu)
        .filter(|(c, g)| c.half_width != g.half_width || c.present() != g.present())
        .count()
}

fn assert_close(what: &str, a: f64, b: f64, tol: f64) {
    assert!(
        (a - b).abs() <= tol * a.abs().max(1e-3),
        "{what}: cpu {a} gpu {b}"
    );
}

#[test]
fn band_search_matches_the_cpu_on_random_spectra() {
    let Some(gpu) = gpu() else { return };
    let plan = paper_plan(12_000.0 / 65_536.0);
    let batch = random_batch(&plan, 96, 1);
    let config = &plan.config.comb;
    let cpu = CpuBackend.measure(config, &batch).unwrap();
    let dev = gpu.measure(config, &batch).unwrap();
    assert_eq!(cpu.len(), dev.len());
    let (mut bands, mut mismatched) = (0, 0);
    for (c, g) in cpu.iter().zip(&dev) {
        bands += c.len();
        mismatched += decision_mismatches(c, g);
        for (lc, lg) in c.iter().zip(g) {
            if lc.half_width == lg.half_width && lc.present() == lg.present() {
                assert_close("magnitude", lc.magnitude, lg.magnitude, 1e-4);
                assert_close("limit", lc.limit, lg.limit, 1e-4);
            }
        }
    }
    eprintln!("{mismatched} of {bands} bands decided differently (ties at f32 precision)");
    assert!(bands > 10_000);
    assert!(
        mismatched * 1000 <= bands,
        "{mismatched} of {bands} bands differ"
    );
}

#[test]
fn alr_matches_the_cpu_and_gives_the_same_diagnosis() {
    let Some(gpu) = gpu() else { return };
    let plan = paper_plan(12_000.0 / 65_536.0);
    let config = &plan.config.comb;
    let base_batch = random_batch(&plan, 8, 2);
    let base_measures = CpuBackend.measure(config, &base_batch).unwrap();
    let refs: Vec<&[LineMeasure]> = base_measures.iter().map(|m| m.as_slice()).collect();
    let baseline = combine_baseline(&refs);
    let batch = random_batch(&plan, 200, 3);
    let cpu_measures = CpuBackend.measure(config, &batch).unwrap();
    let cpu = CpuBackend.alr(&plan, &cpu_measures, &baseline).unwrap();
    let dev = gpu.measure_and_alr(&plan, &batch, &baseline).unwrap();
    let dev_measures = gpu.measure(config, &batch).unwrap();
    assert_eq!((cpu.len(), dev.len(), dev_measures.len()), (200, 200, 200));
    let mut tied = 0;
    for (i, (c, g)) in cpu.iter().zip(&dev).enumerate() {
        if decision_mismatches(&cpu_measures[i], &dev_measures[i]) > 0 {
            tied += 1;
            continue;
        }
        for h in 0..3 {
            assert_eq!(c[h].lines, g[h].lines, "record {i} hypothesis {h}");
            assert_close("ALR", c[h].value, g[h].value, ALR_TOLERANCE);
        }
        let t = &plan.config.thresholds;
        assert_eq!(locate(c, t), locate(g, t), "record {i}");
    }
    eprintln!("{tied} of {} records had a tied band decision", cpu.len());
    assert!(tied * 50 <= cpu.len(), "{tied} records tied");
}

#[test]
fn large_batches_are_split_and_nothing_is_lost() {
    let Some(gpu) = gpu() else { return };
    // 2^20-sample resolution: long spectra, many records, several chunks on small adapters.
    let plan = paper_plan(20_000.0 / (1u64 << 20) as f64);
    let batch = random_batch(&plan, 24, 4);
    let cpu = CpuBackend.measure(&plan.config.comb, &batch).unwrap();
    let dev = gpu.measure(&plan.config.comb, &batch).unwrap();
    assert_eq!(dev.len(), 24);
    let total: usize = cpu.iter().map(|m| m.len()).sum();
    let diff: usize = cpu
        .iter()
        .zip(&dev)
        .map(|(c, g)| decision_mismatches(c, g))
        .sum();
    assert!(diff * 1000 <= total, "{diff} of {total}");
}

/// A backend whose device is lost on the first batch.
struct LostDevice;

impl Backend for LostDevice {
    fn name(&self) -> String {
        "lost".into()
    }
    fn measure_records(
        &self,
        _: &Plan,
        _: f64,
        _: &[RawRecord],
        _: Option<&[LineMeasure]>,
    ) -> Result<Vec<Measured>> {
        Err(Error::Backend {
            backend: "lost".into(),
            reason: "device lost".into(),
        })
    }
    fn measure(
        &self,
        _: &epicycle::method::comb::CombConfig,
        _: &[RecordBands],
    ) -> Result<Vec<Vec<LineMeasure>>> {
        Err(Error::Backend {
            backend: "lost".into(),
            reason: "device lost".into(),
        })
    }
    fn alr(&self, _: &Plan, _: &[Vec<LineMeasure>], _: &[LineMeasure]) -> Result<Vec<[Alr; 3]>> {
        unreachable!("measure fails first")
    }
}

#[test]
fn a_failing_device_finishes_the_batch_on_the_cpu_with_a_warning() {
    let plan = paper_plan(12_000.0 / 65_536.0);
    let batch = random_batch(&plan, 10, 5);
    let warnings = Arc::new(Mutex::new(Vec::<String>::new()));
    let sink = warnings.clone();
    let backend = WithCpuFallback::new(
        LostDevice,
        Arc::new(move |m: &str| sink.lock().unwrap().push(m.to_string())),
    );
    let base = CpuBackend.measure(&plan.config.comb, &batch[..3]).unwrap();
    let refs: Vec<&[LineMeasure]> = base.iter().map(|m| m.as_slice()).collect();
    let baseline = combine_baseline(&refs);
    let got = backend.measure_and_alr(&plan, &batch, &baseline).unwrap();
    let want = CpuBackend
        .measure_and_alr(&plan, &batch, &baseline)
        .unwrap();
    assert_eq!(got, want, "every record is still diagnosed, by the CPU");
    let w = warnings.lock().unwrap();
    assert_eq!(w.len(), 1);
    assert!(
        w[0].contains("device lost") && w[0].contains("CPU"),
        "{w:?}"
    );
    assert!(backend.name().contains("cpu fallback"));
}

/// The device's windowed real FFT against realfft's (the CPU analyzer) on random records
/// with an offset and a few tones: every bin within 1e-5 of the record's peak bin (measured
/// ~1e-7).
#[test]
fn device_fft_matches_realfft_within_1e_5_of_the_peak() {
    let Some(gpu) = gpu() else { return };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for (log2, count) in [(10, 3), (12, 2), (14, 2), (16, 2), (20, 1)] {
        let n = 1usize << log2;
        let records: Vec<Vec<f32>> = (0..count)
            .map(|_| {
                let offset: f32 = rng.gen_range(-3.0..3.0);
                let tones: Vec<(f32, f32)> = (0..4)
                    .map(|_| (rng.gen_range(0.0..n as f32 / 2.0), rng.gen_range(0.1..5.0)))
                    .collect();
                (0..n)
                    .map(|k| {
                        let x = k as f32 / n as f32 * std::f32::consts::TAU;
                        let lines: f32 = tones.iter().map(|&(f, a)| a * (f * x).sin()).sum();
                        offset + lines + rng.gen_range(-1.0..1.0)
                    })
                    .collect()
            })
            .collect();
        let slices: Vec<&[f32]> = records.iter().map(|r| r.as_slice()).collect();
        let dev = gpu.transform(&slices).unwrap();
        let analyzer = SpectrumAnalyzer::new(n, 1000.0);
        for (r, d) in records.iter().zip(&dev) {
            assert_eq!(d.len(), n / 2 + 1);
            analyzer.with_transform(r, |c| {
                let peak = c.iter().map(|b| b.norm()).fold(0.0, f32::max);
                let worst = c
                    .iter()
                    .zip(d)
                    .map(|(a, b)| (a - b).norm())
                    .fold(0.0, f32::max);
                eprintln!(
                    "n = 2^{log2}: worst bin error {:.2e} of the peak",
                    worst / peak
                );
                assert!(worst <= 1e-5 * peak, "n = 2^{log2}: {worst} vs peak {peak}");
            });
        }
    }
}

/// The device's smear test and speed refinement against the CPU's `line_is_smeared` and
/// `refine_carrier_hz` on the same (f32) amplitude spectra: Hann main lobes at the reference
/// lines off the given speed by up to 80 % of the tolerance, some smeared, some buried in
/// the noise. The device picks the scale and the peak bins, the host interpolates in f64,
/// so the speed is the CPU's to the last bit and every verdict is the same.
#[test]
fn device_speed_refinement_is_the_cpus() {
    let Some(gpu) = gpu() else { return };
    let df = 0.3;
    let plan = paper_plan(df);
    let tol = plan.config.speed.tolerance;
    let fc_nominal = plan.nominal.carrier_hz;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let lobe = |x: f64| {
        // |W(x)| of the Hann window, normalised to 1 at x = 0.
        if x.abs() < 1e-9 {
            1.0
        } else if (x.abs() - 1.0).abs() < 1e-9 {
            0.5
        } else {
            let px = std::f64::consts::PI * x;
            (px.sin() / (px * (1.0 - x * x))).abs()
        }
    };
    let mut cases = Vec::new();
    for i in 0..48 {
        let fc_given = fc_nominal * (1.0 + rng.gen_range(-0.01..0.01));
        let fc_true = fc_given * (1.0 + rng.gen_range(-0.8..0.8) * tol);
        let len = (plan.max_order * fc_given * 1.05 / df) as usize;
        let sigma: f64 = rng.gen_range(1e-3..1e-2);
        let mut m: Vec<f64> = (0..len)
            .map(|_| {
                let (a, b): (f64, f64) = (rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
                sigma * (a * a + b * b).sqrt()
            })
            .collect();
        // Every fourth record smeared, every seventh without lines.
        let spread = if i % 4 == 1 { 6.0 } else { 0.0 };
        let amp = if i % 7 == 3 {
            0.0
        } else {
            rng.gen_range(30.0..300.0) * sigma
        };
        for &(order, weight) in &plan.reference_lines {
            let centre = order * fc_true / df;
            let lo = (centre - 12.0).max(0.0) as usize;
            for (k, v) in m.iter_mut().enumerate().take(len).skip(lo).take(25) {
                let x = k as f64 - centre;
                *v += amp
                    * weight
                    * if spread > 0.0 {
                        (-(x / spread).powi(2)).exp() / spread.sqrt()
                    } else {
                        lobe(x)
                    };
            }
        }
        let magnitude = m.iter().map(|&v| v as f32 as f64).collect();
        let floors = vec![sigma * sigma * 1.3; plan.regions.len()];
        cases.push((Spectrum { magnitude, df }, fc_given, floors));
    }
    let inputs: Vec<(&Spectrum, f64, &[f64])> = cases
        .iter()
        .map(|(s, fc, f)| (s, *fc, f.as_slice()))
        .collect();
    let dev = gpu.device_speeds(&plan, &inputs).unwrap();
    let (mut smeared, mut found) = (0, 0);
    for (i, ((spectrum, fc_given, floors), d)) in cases.iter().zip(&dev).enumerate() {
        let floor = floors.iter().cloned().fold(f64::INFINITY, f64::min).sqrt();
        let cpu = refine_carrier_hz(
            spectrum,
            &plan.reference_lines,
            *fc_given,
            tol,
            floor,
            &plan.speed_fault_lines,
        );
        let cpu_smeared = line_is_smeared(&plan, spectrum, *fc_given);
        assert_eq!(d.speed, cpu, "record {i}: speed");
        assert_eq!(d.smeared, cpu_smeared, "record {i}: smear test");
        smeared += cpu_smeared as usize;
        found += cpu.is_some() as usize;
    }
    // Not vacuous: smeared and steady records, found and missing speeds.
    assert!(smeared >= 6 && smeared < cases.len(), "{smeared} smeared");
    assert!(found >= 30 && found < cases.len(), "{found} speeds found");
}

/// Relative agreement of line measures whose band decisions agree; the count of those
/// that do not (ties at f32 precision).
fn compare_lines(what: &str, cpu: &[LineMeasure], gpu: &[LineMeasure], tol: f64) -> usize {
    let scale = cpu
        .iter()
        .map(|l| l.magnitude.max(l.limit))
        .fold(0.0, f64::max);
    let mut tied = 0;
    for (c, g) in cpu.iter().zip(gpu) {
        if c.half_width != g.half_width || c.present() != g.present() {
            tied += 1;
            continue;
        }
        for (x, y) in [(c.magnitude, g.magnitude), (c.limit, g.limit)] {
            assert!(
                (x - y).abs() <= tol * x.abs().max(1e-3 * scale),
                "{what}: cpu {c:?} gpu {g:?}"
            );
        }
    }
    tied
}

/// A small synthetic fleet of 2^16-sample records (baseline, then test), its sample rate,
/// the paper's plan at its resolution, and its records' samples as f32.
fn small_fleet(seed: u64) -> (Fleet, f64, Plan, Vec<Vec<f32>>) {
    let config = fleet_config(&[0.3], 1, seed);
    let fleet = config.generate().unwrap();
    let fs = config.sensor.sample_rate_hz;
    let plan = paper_plan(fs / config.sensor.n_samples as f64);
    let samples = fleet
        .baseline
        .iter()
        .chain(&fleet.test)
        .map(|r| r.signal.iter().map(|&v| v as f32).collect())
        .collect();
    (fleet, fs, plan, samples)
}

/// The combined baseline of `raw`'s lines, measured on the CPU.
fn cpu_baseline(plan: &Plan, fs: f64, raw: &[RawRecord]) -> Vec<LineMeasure> {
    let base = CpuBackend.measure_records(plan, fs, raw, None).unwrap();
    let lines: Vec<Vec<LineMeasure>> = base.into_iter().map(|m| m.unwrap().lines).collect();
    let refs: Vec<&[LineMeasure]> = lines.iter().map(|m| m.as_slice()).collect();
    combine_baseline(&refs)
}

/// Raw records through the whole seam on both backends: a small synthetic fleet (FFT,
/// spectrum, floors, band search and ALR on the device), plus records the device hands to
/// the CPU or refuses: a length that is not a power of two, NaN samples, a constant record,
/// pure noise. Same speeds (to f32 rounding), same locations and severities, ALR within
/// 1e-3, the same reasons for the records that fail.
#[test]
fn raw_records_give_the_same_measures_on_both_backends() {
    let Some(gpu) = gpu() else { return };
    let (fleet, fs, plan, mut samples) = small_fleet(8);
    let mut rpms: Vec<f64> = fleet
        .baseline
        .iter()
        .chain(&fleet.test)
        .map(|r| r.input_rpm)
        .collect();
    let n = samples[0].len();
    let fleet_records = samples.len();
    // Not a power of two: the CPU measures it.
    let mut longer = samples[5].clone();
    longer.extend_from_within(..4000);
    samples.push(longer);
    rpms.push(rpms[5]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    samples.push(vec![f32::NAN; n]);
    samples.push(vec![0.25; n]);
    samples.push((0..n).map(|_| rng.gen_range(-1.0..1.0)).collect());
    rpms.extend([913.0, 913.0, 913.0]);
    let raw: Vec<RawRecord> = samples
        .iter()
        .zip(&rpms)
        .map(|(s, &input_rpm)| RawRecord {
            samples: s.into(),
            input_rpm,
        })
        .collect();
    let baseline = cpu_baseline(&plan, fs, &raw[..4]);
    let cpu = CpuBackend
        .measure_records(&plan, fs, &raw, Some(&baseline))
        .unwrap();
    let (dev, timings) = gpu
        .measure_records_timed(&plan, fs, &raw, Some(&baseline))
        .unwrap();
    assert_eq!(cpu.len(), raw.len());
    assert_eq!(dev.len(), raw.len());
    eprintln!("{timings:?}");
    // The odd length and the NaN record go to the CPU, and the noise record too: its
    // "lines" read as smeared, so `auto` tracks it there.
    assert_eq!(timings.cpu_records, 3);
    assert_eq!(timings.device_records, raw.len() - 3);
    let (mut tied, mut compared, mut envelope_present) = (0, 0, 0);
    for (i, (c, g)) in cpu.iter().zip(&dev).enumerate() {
        let (c, g) = match (c, g) {
            (Err(a), Err(b)) => {
                assert_eq!(a, b, "record {i}");
                continue;
            }
            (Ok(c), Ok(g)) => (c, g),
            _ => panic!("record {i}: cpu {c:?} gpu {g:?}"),
        };
        compared += 1;
        assert_close("carrier", c.carrier_hz, g.carrier_hz, 1e-6);
        assert_eq!(c.tracking.applied, g.tracking.applied, "record {i}");
        assert_close("rpm", c.tracking.rpm_mean, g.tracking.rpm_mean, 1e-6);
        assert_eq!(c.envelope.len(), g.envelope.len());
        tied += compare_lines("envelope", &c.envelope, &g.envelope, 1e-3);
        envelope_present += c.envelope.iter().filter(|l| l.present()).count();
        if compare_lines("lines", &c.lines, &g.lines, 1e-3) > 0 {
            tied += 1;
            continue;
        }
        let (ca, ga) = (c.alr.unwrap(), g.alr.unwrap());
        for h in 0..3 {
            assert_eq!(ca[h].lines, ga[h].lines, "record {i} hypothesis {h}");
            assert_close("ALR", ca[h].value, ga[h].value, 1e-3);
        }
        let t = &plan.config.thresholds;
        assert_eq!(locate(&ca, t), locate(&ga, t), "record {i}");
    }
    assert_eq!(compared, fleet_records + 1);
    // The envelope comparison is not vacuous: the faulty records modulate.
    assert!(
        envelope_present >= compared,
        "{envelope_present} envelope lines present"
    );
    assert!(tied <= 1, "{tied} records had a tied decision");
    for (i, what) in [
        (fleet_records + 1, "NaN"),
        (fleet_records + 2, "constant"),
        (fleet_records + 3, "noise"),
    ] {
        assert!(dev[i].is_err(), "the {what} record fails");
    }
}

/// Double-buffered chunks (chunk k + 1 uploaded and transformed while the host finishes
/// chunk k) give exactly what one timed chunk gives, over a batch of many chunks with
/// records the device refuses or hands to the CPU among them.
#[test]
fn overlapped_chunks_give_what_one_timed_chunk_gives() {
    let Some(gpu) = gpu() else { return };
    let (_, fs, plan, mut samples) = small_fleet(5);
    let n = samples[0].len();
    samples.insert(3, vec![0.25; n]);
    samples.insert(7, vec![f32::NAN; n]);
    let raw: Vec<RawRecord> = samples
        .iter()
        .map(|s| RawRecord {
            samples: s.into(),
            input_rpm: 913.0,
        })
        .collect();
    let baseline = cpu_baseline(&plan, fs, &raw[..3]);
    let (timed, t) = gpu
        .measure_records_timed(&plan, fs, &raw, Some(&baseline))
        .unwrap();
    for chunk in [1, 3, 4] {
        let (overlapped, o) = gpu
            .measure_records_with(
                &plan,
                fs,
                &raw,
                Some(&baseline),
                Submission::Overlapped,
                Some(chunk),
            )
            .unwrap();
        assert_eq!(overlapped, timed, "chunks of {chunk}");
        assert_eq!(
            (o.device_records, o.cpu_records),
            (t.device_records, t.cpu_records)
        );
    }
    assert!(timed.iter().filter(|m| m.is_ok()).count() >= raw.len() - 3);
    assert!(t.device_records >= 8, "{t:?}");
}

/// int16 ADC counts as stored: each backend gives exactly what it gives for the counts'
/// f32 values, the device having received half the sample bytes; CPU and GPU give the same
/// locations, ALR within 1e-3.
#[test]
fn int16_records_measure_as_their_f32_values_on_both_backends() {
    let Some(gpu) = gpu() else { return };
    let (_, fs, plan, samples) = small_fleet(6);
    let peak = samples[0].iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let counts: Vec<Vec<i16>> = samples
        .iter()
        .map(|s| {
            s.iter()
                .map(|&v| (v / peak * 8000.0).round() as i16)
                .collect()
        })
        .collect();
    let floats: Vec<Vec<f32>> = counts
        .iter()
        .map(|s| s.iter().map(|&v| f32::from(v)).collect())
        .collect();
    let as_i16: Vec<RawRecord> = counts
        .iter()
        .map(|s| RawRecord {
            samples: s.as_slice().into(),
            input_rpm: 913.0,
        })
        .collect();
    let as_f32: Vec<RawRecord> = floats
        .iter()
        .map(|s| RawRecord {
            samples: s.into(),
            input_rpm: 913.0,
        })
        .collect();
    let baseline = cpu_baseline(&plan, fs, &as_f32[..3]);
    let cpu = |raw| {
        CpuBackend
            .measure_records(&plan, fs, raw, Some(&baseline))
            .unwrap()
    };
    let cpu_i16 = cpu(&as_i16);
    assert_eq!(cpu_i16, cpu(&as_f32));
    let (gpu_i16, t16) = gpu
        .measure_records_timed(&plan, fs, &as_i16, Some(&baseline))
        .unwrap();
    let (gpu_f32, t32) = gpu
        .measure_records_timed(&plan, fs, &as_f32, Some(&baseline))
        .unwrap();
    assert_eq!(gpu_i16, gpu_f32);
    assert_eq!(t16.device_records, samples.len(), "{t16:?}");
    let n = samples[0].len() as u64;
    assert_eq!(
        t32.bytes_up - t16.bytes_up,
        t16.device_records as u64 * n * 2
    );
    let t = &plan.config.thresholds;
    for (i, (c, g)) in cpu_i16.iter().zip(&gpu_i16).enumerate() {
        let (c, g) = (c.as_ref().unwrap(), g.as_ref().unwrap());
        let (ca, ga) = (c.alr.unwrap(), g.alr.unwrap());
        for h in 0..3 {
            assert_close("ALR", ca[h].value, ga[h].value, 1e-3);
        }
        assert_eq!(locate(&ca, t), locate(&ga, t), "record {i}");
    }
}

#[test]
fn diagnose_gives_the_same_diagnosis_on_both_backends() {
    if gpu().is_none() {
        return;
    }
    let (fleet, baseline) = paper_box();
    let run = |backend: &str| {
        let out = diagnose_paths(&fleet, &baseline, &["--backend", backend]);
        assert!(out.status.success(), "{backend}: {}", stderr(&out));
        assert!(
            stderr(&out).contains(&format!("backend: {backend}")),
            "{}",
            stderr(&out)
        );
        json_lines(&stdout(&out))
    };
    let (cpu, dev) = (run("cpu"), run("gpu"));
    assert_eq!(cpu.len(), dev.len());
    for (c, g) in cpu.iter().zip(&dev) {
        assert_eq!(c["location"], g["location"]);
        assert_eq!(c["severity"], g["severity"]);
        for h in ["ring", "sun", "planet"] {
            let (a, b) = (c["alr"][h].as_f64().unwrap(), g["alr"][h].as_f64().unwrap());
            assert_close(h, a, b, 1e-3);
        }
    }
}

#[test]
fn auto_uses_the_cpu_without_a_hardware_gpu_and_gpu_fails_clearly_without_any() {
    let (fleet, baseline) = paper_box();
    let hardware = matches!(GpuContext::new(AdapterChoice::Hardware), Ok(Some(_)));
    let out = epicycle(&[
        "diagnose",
        fleet.to_str().unwrap(),
        "--baseline",
        baseline.to_str().unwrap(),
        "--backend",
        "auto",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    if hardware {
        assert!(err.contains("backend: gpu"), "{err}");
    } else {
        assert!(err.contains("backend: cpu"), "{err}");
        assert!(!err.contains("warning"), "auto must not complain: {err}");
    }
    // With no adapter at all (none of wgpu's backends enabled), --backend gpu is an error.
    let out = epicycle_command()
        .args([
            "diagnose",
            fleet.to_str().unwrap(),
            "--baseline",
            baseline.to_str().unwrap(),
            "--backend",
            "gpu",
        ])
        .env("WGPU_BACKEND", "nonexistent-backend")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("no GPU adapter found"),
        "{}",
        stderr(&out)
    );
}
