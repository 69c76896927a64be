//! Records in any unit: a fleet and its baseline multiplied by one factor (displacement in
//! metres sits near 1e-8, micro-units near 1e6) diagnose as at unit scale, on both backends;
//! the ALRs and envelope scores do not depend on the unit. A record far louder than its
//! baseline is refused as another unit, and a healthy archive in such a unit still makes a
//! saved baseline that loads.

use crate::common;

use common::*;
use epicycle::simulate::synth::{write_records, SynthRecord};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Scores are the same at any unit within this, absolute plus relative: power-of-two scaling
/// is exact, other factors round the f32 samples once.
const SCORE_TOLERANCE: f64 = 1e-3;

/// The factors a user's unit may put on the records, from metres to nano-units.
const SCALES: [f64; 4] = [1e-9, 1e-6, 1e6, 1e12];

struct Fixture {
    _dir: tempfile::TempDir,
    config: epicycle::simulate::synth::FleetConfig,
    baseline: Vec<SynthRecord>,
    test: Vec<SynthRecord>,
    root: PathBuf,
}

fn fixture() -> Fixture {
    let config = fleet_config(&[0.3, 1.0], 1, 21);
    let fleet = config.generate().expect("fleet");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    Fixture {
        _dir: dir,
        config,
        baseline: fleet.baseline,
        test: fleet.test,
        root,
    }
}

fn scaled(records: &[SynthRecord], k: f64) -> Vec<SynthRecord> {
    records
        .iter()
        .map(|r| SynthRecord {
            signal: r.signal.iter().map(|v| v * k).collect(),
            ..r.clone()
        })
        .collect()
}

impl Fixture {
    /// (fleet, baseline) archives with the records × `fleet_k` and the baseline × `base_k`.
    fn write(&self, fleet_k: f64, base_k: f64) -> (PathBuf, PathBuf) {
        let dir = self.root.join(format!("{fleet_k:e}-{base_k:e}"));
        std::fs::create_dir_all(&dir).unwrap();
        let (test, base) = (dir.join("fleet.h5"), dir.join("baseline.h5"));
        write_records(&test, &self.config, &scaled(&self.test, fleet_k)).unwrap();
        write_records(&base, &self.config, &scaled(&self.baseline, base_k)).unwrap();
        (test, base)
    }
}

fn rows(test: &Path, base: &Path, backend: &str) -> Vec<Value> {
    let out = diagnose_paths(test, base, &["--backend", backend]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    json_lines(&stdout(&out))
}

fn close(a: &Value, b: &Value) -> bool {
    match (a.as_f64(), b.as_f64()) {
        (Some(x), Some(y)) => (x - y).abs() <= SCORE_TOLERANCE * (1.0 + x.abs().max(y.abs())),
        _ => a == b,
    }
}

/// Rows `got` read as `want`: the same verdicts, ALRs and envelope scores within tolerance.
fn assert_same_rows(what: &str, want: &[Value], got: &[Value]) {
    assert_eq!(want.len(), got.len(), "{what}");
    for (w, g) in want.iter().zip(got) {
        let id = &w["id"];
        for field in ["location", "severity", "evidence"] {
            assert_eq!(w[field], g[field], "{what}: record {id}: {field}");
        }
        for group in ["alr", "envelope"] {
            for h in ["ring", "sun", "planet"] {
                assert!(
                    g[group][h].is_number(),
                    "{what}: record {id}: {group}.{h} is {}",
                    g[group][h]
                );
                assert!(
                    close(&w[group][h], &g[group][h]),
                    "{what}: record {id}: {group}.{h} {} against {} at unit scale",
                    g[group][h],
                    w[group][h]
                );
            }
        }
    }
}

fn gpu_adapter_present(test: &Path, base: &Path) -> bool {
    let out = diagnose_paths(test, base, &["--backend", "gpu"]);
    if stderr(&out).contains("no GPU adapter") {
        missing(
            "gpu",
            "no GPU adapter (install mesa-vulkan-drivers for lavapipe)",
        );
        return false;
    }
    true
}

#[test]
fn verdicts_and_scores_do_not_depend_on_the_unit_on_either_backend() {
    let f = fixture();
    let (test, base) = f.write(1.0, 1.0);
    let unit = rows(&test, &base, "cpu");
    assert!(
        unit.iter().any(|r| r["location"] != "healthy"),
        "the fixture has faults to find"
    );
    let gpu = gpu_adapter_present(&test, &base);
    for k in SCALES {
        let (test, base) = f.write(k, k);
        assert_same_rows(&format!("cpu ×{k:e}"), &unit, &rows(&test, &base, "cpu"));
        if gpu {
            assert_same_rows(&format!("gpu ×{k:e}"), &unit, &rows(&test, &base, "gpu"));
        }
    }
}

/// A record 1e12 times its baseline: the envelope's |a| squared overflowed f32, its scores
/// were NaN and still counted as evidence (the envelope's own tests keep that mended). Such a
/// healthy record is in another unit than its baseline, and is refused saying so.
#[test]
fn a_record_far_louder_than_its_baseline_is_refused_as_another_unit() {
    let f = fixture();
    let (test, base) = f.write(1e12, 1.0);
    let out = diagnose_paths(&test, &base, &[]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    // The healthy records moved every line alike; a fault's own lines move unevenly, and
    // those records are still scored (finite scores).
    let rows = json_lines(&stdout(&out));
    assert!(rows.iter().any(|r| r["label"] == "healthy"));
    for r in rows {
        let error = r["error"].as_str().unwrap_or("");
        if r["label"] == "healthy" {
            assert!(
                error.contains("+240 dB") && error.contains("differ in unit or sensor gain"),
                "record {}: {r}",
                r["id"]
            );
        } else if error.is_empty() {
            for h in ["ring", "sun", "planet"] {
                assert!(r["envelope"][h].is_number(), "record {}: {r}", r["id"]);
            }
        }
    }
}

/// A healthy archive in a unit of 1e12 made a saved baseline of NaN envelope spreads, which
/// `diagnose` then refused as malformed.
#[test]
fn a_baseline_in_a_large_unit_saves_and_loads() {
    let f = fixture();
    let (test, base) = f.write(1e12, 1e12);
    let saved = f.root.join("base.json");
    let out = epicycle(&[
        "baseline",
        "build",
        base.to_str().unwrap(),
        "--output",
        saved.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let (unit_test, unit_base) = f.write(1.0, 1.0);
    let unit = rows(&unit_test, &unit_base, "cpu");
    assert_same_rows("saved ×1e12", &unit, &rows(&test, &saved, "cpu"));
}

/// Samples too large for an f32 spectrum (a bin's power overflows): the record is refused
/// saying so, on both backends; it read as "no mesh line stands out", or was diagnosed from
/// infinite lines.
#[test]
fn samples_too_large_for_an_f32_spectrum_are_refused_saying_so() {
    let f = fixture();
    let gpu_check = f.write(1.0, 1.0);
    let gpu = gpu_adapter_present(&gpu_check.0, &gpu_check.1);
    for k in [1e16, 1e20] {
        let (test, base) = f.write(k, 1.0);
        for backend in ["cpu", "gpu"].into_iter().filter(|&b| gpu || b == "cpu") {
            let out = diagnose_paths(&test, &base, &["--backend", backend]);
            assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
            for r in json_lines(&stdout(&out)) {
                let error = r["error"].as_str().unwrap_or("");
                assert!(
                    error.contains("too large for an f32 spectrum"),
                    "{backend} ×{k:e}: record {}: {r}",
                    r["id"]
                );
            }
        }
    }
}
