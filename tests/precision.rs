//! The f32 pass against an f64 reference: the same records diagnosed through the production
//! f32 transform and through an independent f64 realfft of the same samples give the same
//! location and severity on the bundled dataset and on synthetic fleets (steady and
//! drifting), with ALRs and envelope scores within [`SCORE_TOLERANCE`]. Only the record-length
//! transform differs between the two; everything after it runs in f64 in both.

use crate::common;

use common::*;
use realfft::{RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex64;
use std::path::PathBuf;
use std::sync::Arc;

use epicycle::backend::cpu::{analyzer, prepare, record_alr};
use epicycle::backend::RecordMeasures;
use epicycle::fleet::record::{Baseline, Diagnosis};
use epicycle::fleet::source::{diagnosis, healthy_spread, plan_for, Source, SourceOptions};
use epicycle::method::comb::{measure_line, LineMeasure};
use epicycle::method::indicator::combine_baseline;
use epicycle::method::plan::{DiagnosisConfig, Plan};
use epicycle::method::spectrum::{Sample, Transform};
use epicycle::simulate::synth::{FleetConfig, SpeedProfile};

/// ALR and envelope scores of the f32 path stay within this of the f64 reference, absolute
/// plus relative (eq 6's mean log ratios are O(0.1..3)): the f32 transform's rounding is
/// ~1e-6 of a record's peak line, far under the noise the scores are made of.
const SCORE_TOLERANCE: f64 = 2e-3;

/// An independent f64 transform: realfft in f64, window and mean in f64.
struct F64Reference {
    window: Vec<f64>,
    scale: f64,
    df: f64,
    fft: Arc<dyn RealToComplex<f64>>,
}

impl F64Reference {
    fn new(n: usize, sample_rate_hz: f64) -> Self {
        let window: Vec<f64> = (0..n)
            .map(|k| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos())
            .collect();
        F64Reference {
            scale: 2.0 / window.iter().sum::<f64>(),
            window,
            df: sample_rate_hz / n as f64,
            fft: RealFftPlanner::<f64>::new().plan_fft_forward(n),
        }
    }
}

impl Transform for F64Reference {
    type Bin = Complex64;
    fn n_samples(&self) -> usize {
        self.window.len()
    }
    fn df(&self) -> f64 {
        self.df
    }
    fn scale(&self) -> f64 {
        self.scale
    }
    fn transform<S: Sample, R>(
        &self,
        signal: &[S],
        _: f64,
        f: impl FnOnce(&[Complex64]) -> R,
    ) -> R {
        let mean = signal.iter().map(|&v| v.to_f32() as f64).sum::<f64>() / signal.len() as f64;
        let mut input: Vec<f64> = signal
            .iter()
            .zip(&self.window)
            .map(|(&x, w)| (x.to_f32() as f64 - mean) * w)
            .collect();
        let mut out = self.fft.make_output_vec();
        self.fft.process(&mut input, &mut out).unwrap();
        f(&out)
    }
}

/// A record's measures through one transform.
fn measure<A: Transform>(plan: &Plan, a: &A, samples: &[f32], rpm: f64) -> RecordMeasures {
    let p = prepare(plan, a, samples, rpm).unwrap();
    let lines: Vec<LineMeasure> = p
        .bands
        .bands
        .iter()
        .map(|&b| measure_line(&p.bands.magnitude, b, &plan.config.comb))
        .collect();
    RecordMeasures {
        lines,
        alr: None,
        envelope: p.envelope,
        carrier_hz: p.carrier_hz,
        tracking: p.tracking,
    }
}

/// Diagnoses of the test records through the f32 path and the f64 reference, each against
/// its own baseline.
fn both(
    plan: &Plan,
    fs: f64,
    baseline: &[(Vec<f32>, f64)],
    test: &[(Vec<f32>, f64)],
) -> Vec<(Diagnosis, Diagnosis)> {
    let n = test[0].0.len();
    let f32_path = analyzer(n, fs);
    let f64_path = F64Reference::new(n, fs);
    let run = |a: &dyn Fn(&[f32], f64) -> RecordMeasures| -> Vec<Diagnosis> {
        let base: Vec<RecordMeasures> = baseline.iter().map(|(s, r)| a(s, *r)).collect();
        let lines: Vec<&[LineMeasure]> = base.iter().map(|m| m.lines.as_slice()).collect();
        let env: Vec<&[LineMeasure]> = base.iter().map(|m| m.envelope.as_slice()).collect();
        let b = Baseline {
            lines: combine_baseline(&lines),
            envelope: combine_baseline(&env),
            records: base.len(),
            gearbox: plan.gearbox.spec().clone(),
            source: PathBuf::new(),
            spread: healthy_spread(plan, &lines, &env),
        };
        test.iter()
            .map(|(s, r)| {
                let mut m = a(s, *r);
                m.alr = Some(record_alr(plan, &m.lines, &b.lines));
                diagnosis(plan, &b, m)
            })
            .collect()
    };
    let got = run(&|s, r| measure(plan, f32_path.as_ref(), s, r));
    let want = run(&|s, r| measure(plan, &f64_path, s, r));
    got.into_iter().zip(want).collect()
}

fn assert_same(what: &str, pairs: &[(Diagnosis, Diagnosis)]) {
    let mut worst = 0.0f64;
    for (i, (g, w)) in pairs.iter().enumerate() {
        assert_eq!(
            g.location, w.location,
            "{what} record {i}: {g:?}\nvs f64 {w:?}"
        );
        assert_eq!(g.severity, w.severity, "{what} record {i}");
        assert_eq!(g.tracking.applied, w.tracking.applied, "{what} record {i}");
        assert!(
            (g.carrier_hz / w.carrier_hz - 1.0).abs() < 1e-6,
            "{what} record {i}: carrier {} vs {}",
            g.carrier_hz,
            w.carrier_hz
        );
        for h in 0..3 {
            for (a, b) in [(g.alr[h], w.alr[h]), (g.envelope[h], w.envelope[h])] {
                let d = (a.value - b.value).abs();
                worst = worst.max(d / (1.0 + b.value.abs()));
                assert!(
                    d <= SCORE_TOLERANCE * (1.0 + b.value.abs()),
                    "{what} record {i} hypothesis {h}: {} vs f64 {}",
                    a.value,
                    b.value
                );
            }
        }
    }
    eprintln!(
        "{what}: {} records, largest score difference {worst:.2e}",
        pairs.len()
    );
}

fn synthetic(config: &FleetConfig) -> Vec<(Diagnosis, Diagnosis)> {
    let fleet = config.generate().unwrap();
    let fs = config.sensor.sample_rate_hz;
    let n = config.sensor.n_samples;
    let plan = Plan::new(
        fleet.gearbox.clone(),
        DiagnosisConfig::default(),
        config.nominal_rpm,
        fs / n as f64,
    )
    .unwrap();
    // Stored as an archive would store them.
    let records = |rs: &[epicycle::simulate::synth::SynthRecord]| -> Vec<(Vec<f32>, f64)> {
        rs.iter()
            .map(|r| (r.signal.iter().map(|&v| v as f32).collect(), r.input_rpm))
            .collect()
    };
    both(&plan, fs, &records(&fleet.baseline), &records(&fleet.test))
}

#[test]
fn f32_diagnoses_match_f64_on_a_synthetic_fleet() {
    let pairs = synthetic(&fleet_config(&[0.1, 0.3, 0.6], 1, 41));
    assert_same("steady fleet", &pairs);
}

#[test]
fn f32_diagnoses_match_f64_through_order_tracking() {
    let config = FleetConfig {
        speed: SpeedProfile::Drift {
            depth: 0.03,
            phase: 0.0,
        },
        ..fleet_config(&[0.2, 0.5], 1, 42)
    };
    let pairs = synthetic(&config);
    assert!(pairs.iter().all(|(g, _)| g.tracking.applied));
    assert_same("drifting fleet", &pairs);
}

#[test]
fn f32_diagnoses_match_f64_on_the_bundled_dataset() {
    let (fleet, baseline) = paper_box();
    let options = SourceOptions::default();
    let (base, test) = (
        Source::open(&baseline, &options).unwrap(),
        Source::open(&fleet, &options).unwrap(),
    );
    let plan = plan_for(DiagnosisConfig::default(), &base, &[&test]).unwrap();
    let records = |s: &Source| -> Vec<(Vec<f32>, f64)> {
        let n = s.reader.n_records();
        s.reader
            .read_records(0, n)
            .unwrap()
            .into_iter()
            .zip(&s.input_rpm)
            .map(|(r, &rpm)| (r, rpm))
            .collect()
    };
    let pairs = both(&plan, test.sample_rate_hz, &records(&base), &records(&test));
    assert_same("paper-box dataset", &pairs);
}
