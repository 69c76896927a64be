//! The record screen end to end: clipped and dropped-out records, and records whose speed
//! swings past what order tracking follows, are error rows naming the reason, through the
//! real binary, in the baseline as in the fleet, and alike on both backends.

use crate::common;

use common::*;
use epicycle::backend::gpu::{AdapterChoice, GpuBackend, GpuContext};
use epicycle::backend::{cpu::CpuBackend, Backend, RawRecord};
use epicycle::method::geometry::{Gearbox, GearboxSpec};
use epicycle::method::plan::{DiagnosisConfig, Plan};
use epicycle::simulate::synth::{write_records, FleetConfig, SpeedProfile, SynthRecord};

/// Clipped at `fraction` of the record's peak.
fn clip(signal: &mut [f64], fraction: f64) {
    let c = fraction * signal.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    for v in signal {
        *v = v.clamp(-c, c);
    }
}

/// 10 runs of 500 zeros, 7.6 % of a 2^16-sample record (sweep 22, finding 3).
fn drop_out(signal: &mut [f64]) {
    for k in 0..10 {
        let s = 1000 + k * 6000;
        signal[s..s + 500].fill(0.0);
    }
}

fn truth(r: &SynthRecord) -> &'static str {
    r.fault.map_or("healthy", |f| f.name())
}

fn error_of(row: &serde_json::Value) -> &str {
    row["error"].as_str().unwrap_or("")
}

#[test]
fn clipped_and_dropped_out_records_are_error_rows_and_the_rest_are_diagnosed() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 31);
    let fleet = config.generate().unwrap();
    let base = dir.path().join("baseline.h5");
    write_records(&base, &config, &fleet.baseline).unwrap();
    let mut test = fleet.test.clone();
    assert_eq!((truth(&test[0]), truth(&test[1])), ("healthy", "healthy"));
    clip(&mut test[0].signal, 0.5);
    drop_out(&mut test[1].signal);
    let path = dir.path().join("fleet.h5");
    write_records(&path, &config, &test).unwrap();

    let out = diagnose_paths(&path, &base, &[]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), test.len());
    let clipped = error_of(&rows[0]);
    assert!(
        clipped.contains(": record 0: clipped: ")
            && clipped.contains("% of the samples sit flat at the record's extremes")
            && clipped.contains("saturated"),
        "{}",
        rows[0]
    );
    let dropped = error_of(&rows[1]);
    assert!(
        dropped.contains(": record 1: drops out: 7.6 % of the samples lie in 10 runs of identical")
            && dropped.contains("the longest 500 samples at 0, from sample 1000"),
        "{}",
        rows[1]
    );
    for (row, t) in rows.iter().zip(&test).skip(2) {
        assert!(row["error"].is_null(), "{row}");
        assert_eq!(row["location"], truth(t), "{}: {row}", t.id);
    }

    // Screen off: nothing is checked, every record is diagnosed.
    let settings = dir.path().join("off.toml");
    std::fs::write(&settings, "[screen]\nenabled = false\n").unwrap();
    let out = diagnose_paths(&path, &base, &["--gearbox", settings.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert!(rows.iter().all(|r| r["error"].is_null()), "{rows:?}");
}

/// A clipped healthy record of the baseline is skipped with a warning naming it and the
/// reason, by `baseline build` and by `diagnose --baseline`, and the rest still serve.
#[test]
fn a_clipped_baseline_record_is_skipped_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let config = FleetConfig {
        baseline_records: 5,
        ..fleet_config(&[0.5], 1, 32)
    };
    let fleet = config.generate().unwrap();
    let mut baseline = fleet.baseline.clone();
    clip(&mut baseline[1].signal, 0.5);
    let base = dir.path().join("baseline.h5");
    write_records(&base, &config, &baseline).unwrap();
    let test = dir.path().join("fleet.h5");
    write_records(&test, &config, &fleet.test).unwrap();
    let said = |err: &str| {
        err.lines().any(|l| {
            l.contains("warning: baseline record skipped")
                && l.contains("record 1")
                && l.contains("clipped: ")
        })
    };

    let saved = dir.path().join("baseline.json");
    let out = epicycle(&[
        "baseline",
        "build",
        base.to_str().unwrap(),
        "--output",
        saved.to_str().unwrap(),
    ]);
    let err = stderr(&out);
    assert!(said(&err), "{err}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&saved).unwrap()).unwrap();
    assert_eq!(json["records"], 4, "{err}");

    let out = diagnose_paths(&test, &base, &[]);
    let err = stderr(&out);
    assert!(said(&err), "{err}");
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), fleet.test.len());
    for (row, t) in rows.iter().zip(&fleet.test) {
        assert!(row["error"].is_null(), "{row}");
        assert_eq!(row["location"], truth(t), "{}: {row}", t.id);
    }
}

/// A ±20 % run-up within each record (`synth --speed runup --speed-depth 0.4`): a record
/// whose lines are smeared and whose tracking fails under `auto` is refused with the
/// tracking's reason, never diagnosed from its smeared spectrum.
#[test]
fn a_smeared_record_whose_tracking_fails_is_refused_under_auto() {
    let dir = tempfile::tempdir().unwrap();
    let steady = fleet_config(&[0.5], 1, 7);
    let fleet = steady.generate().unwrap();
    let base = dir.path().join("baseline.h5");
    write_records(&base, &steady, &fleet.baseline).unwrap();
    let ramp = FleetConfig {
        speed: SpeedProfile::RunUp { fraction: 0.4 },
        healthy_records: 6,
        seed: 8,
        ..steady
    };
    let records = ramp.generate().unwrap().test;
    let path = dir.path().join("ramp.h5");
    write_records(&path, &ramp, &records).unwrap();
    let out = diagnose_paths(&path, &base, &[]);
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), records.len());
    let refused = rows
        .iter()
        .filter(|r| {
            let e = error_of(r);
            e.contains(": the speed varies too much within the record to diagnose it")
                && e.contains("order tracking failed: ")
        })
        .count();
    assert!(refused > 0, "{rows:#?}");
    // No record is diagnosed after its tracking failed.
    for row in &rows {
        if row["error"].is_null() {
            let t = &row["tracking"];
            assert!(
                t["applied"] == true || t["note"].is_null(),
                "diagnosed untracked: {row}"
            );
        }
    }
    assert_eq!(out.status.code(), Some(2));
}

/// Both backends refuse the same records with the same reasons: clipped, dropped out, and
/// smeared with tracking failed (the GPU hands all three to the CPU).
#[test]
fn both_backends_refuse_the_same_records_alike() {
    let gpu = match GpuContext::new(AdapterChoice::Any) {
        Ok(Some(ctx)) => GpuBackend::new(ctx).expect("shaders compile"),
        Ok(None) => return missing("gpu", "no GPU adapter (install mesa-vulkan-drivers)"),
        Err(e) => return missing("gpu", &format!("GPU adapter unusable: {e}")),
    };
    let config = fleet_config(&[0.5], 1, 33);
    let fleet = config.generate().unwrap();
    let ramp = FleetConfig {
        speed: SpeedProfile::RunUp { fraction: 0.4 },
        healthy_records: 6,
        seed: 8,
        ..config.clone()
    };
    let mut records: Vec<SynthRecord> = fleet.test.clone();
    clip(&mut records[0].signal, 0.5);
    drop_out(&mut records[1].signal);
    records.extend(ramp.generate().unwrap().test);
    let fs = config.sensor.sample_rate_hz;
    let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
    let plan = Plan::new(
        g,
        DiagnosisConfig::default(),
        913.0,
        fs / config.sensor.n_samples as f64,
    )
    .unwrap();
    let samples: Vec<Vec<f32>> = records
        .iter()
        .map(|r| r.signal.iter().map(|&v| v as f32).collect())
        .collect();
    let raw: Vec<RawRecord> = samples
        .iter()
        .zip(&records)
        .map(|(s, r)| RawRecord {
            samples: s.into(),
            input_rpm: r.input_rpm,
        })
        .collect();
    let cpu = CpuBackend.measure_records(&plan, fs, &raw, None).unwrap();
    let dev = gpu.measure_records(&plan, fs, &raw, None).unwrap();
    let reasons = |m: &[epicycle::backend::Measured]| -> Vec<Option<String>> {
        m.iter().map(|r| r.as_ref().err().cloned()).collect()
    };
    let (c, d) = (reasons(&cpu), reasons(&dev));
    assert_eq!(c, d);
    let starts = |p: &str| c.iter().flatten().filter(|e| e.starts_with(p)).count();
    assert_eq!(starts("clipped: "), 1, "{c:?}");
    assert_eq!(starts("drops out: "), 1, "{c:?}");
    assert!(starts("the speed varies too much") > 0, "{c:?}");
    // The others are measured alike.
    for (i, (a, b)) in cpu.iter().zip(&dev).enumerate() {
        if let (Ok(a), Ok(b)) = (a, b) {
            let rel = (a.carrier_hz - b.carrier_hz).abs() / a.carrier_hz;
            assert!(
                rel < 1e-6,
                "record {i}: {} vs {}",
                a.carrier_hz,
                b.carrier_hz
            );
        }
    }
}

// TEMPORARY timing (removed after measuring).
#[test]
#[ignore]
fn zz_cost() {
    use epicycle::method::screen::{screen, survey, ScreenConfig};
    use epicycle::method::spectrum::sum;
    use std::time::Instant;
    let n = 1 << 20;
    let mut s: u64 = 1;
    let x: Vec<f32> = (0..n)
        .map(|k| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (k as f32 * 0.79).sin() + ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5)
        })
        .collect();
    let xi: Vec<i16> = x.iter().map(|&v| (v * 3000.0) as i16).collect();
    let reps = 200;
    let time = |name: &str, f: &dyn Fn() -> f64| {
        let mut best = f64::INFINITY;
        let mut acc = 0.0;
        for _ in 0..5 {
            let t = Instant::now();
            for _ in 0..reps {
                acc += f();
            }
            best = best.min(t.elapsed().as_secs_f64() / reps as f64);
        }
        eprintln!("{name}: {:.3} ms per 2^20 record ({acc:e})", best * 1e3);
    };
    let c = ScreenConfig::default();
    time("spectrum::sum f32", &|| sum(std::hint::black_box(&x)));
    time("survey f32", &|| survey(std::hint::black_box(&x)).sum);
    time("survey+screen f32", &|| {
        let v = std::hint::black_box(&x);
        let s = survey(v);
        screen(&c, v, &s).is_ok() as u8 as f64 + s.sum
    });
    time("spectrum::sum i16", &|| sum(std::hint::black_box(&xi)));
    time("survey i16", &|| survey(std::hint::black_box(&xi)).sum);
    let mut clipped = x.clone();
    for v in clipped.iter_mut() {
        *v = v.clamp(-0.8, 0.8);
    }
    time("survey+screen f32 clipped (slow pass)", &|| {
        let v = std::hint::black_box(&clipped);
        let s = survey(v);
        screen(&c, v, &s).is_ok() as u8 as f64 + s.sum
    });
    let s = survey(&x);
    eprintln!("{s:?} {:?}", screen(&c, &x, &s));
}
