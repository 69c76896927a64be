//! Diagnosis through speed fluctuation (order tracking), end to end through the binary.

use crate::common;

use common::*;
use epicycle::simulate::synth::{FleetConfig, SpeedProfile};

fn drifting(config: FleetConfig, depth: f64) -> FleetConfig {
    FleetConfig {
        speed: SpeedProfile::Drift { depth, phase: 0.0 },
        ..config
    }
}

fn diagnose(
    dir: &std::path::Path,
    config: &FleetConfig,
    extra: &[&str],
) -> (
    Vec<serde_json::Value>,
    Vec<epicycle::simulate::synth::SynthRecord>,
) {
    let (base, test, truth) = write_fleet(dir, config);
    let out = diagnose_paths(&test, &base, extra);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    // The tests zip rows with the truth: one row per record, or zip would hide the rest.
    assert_eq!(rows.len(), truth.len(), "one row per record");
    assert!(!rows.is_empty());
    (rows, truth)
}

#[test]
fn faults_are_located_through_a_three_percent_drift() {
    let dir = tempfile::tempdir().unwrap();
    // Speed known to ±1 % and drifting by ±3 % within every record, baseline included.
    let config = drifting(fleet_config(&[0.2, 0.5], 1, 21), 0.03);
    let (rows, truth) = diagnose(dir.path(), &config, &[]);
    for (row, t) in rows.iter().zip(&truth) {
        let want = t.fault.map_or("healthy", |f| f.name());
        assert_eq!(row["location"], want, "{}: {row}", t.id);
        let tr = &row["tracking"];
        assert_eq!(tr["applied"], true, "{row}");
        let (lo, hi) = (
            tr["rpm_min"].as_f64().unwrap(),
            tr["rpm_max"].as_f64().unwrap(),
        );
        // A ±3 % wander spans several percent of the speed within the record.
        assert!(hi / lo - 1.0 > 0.02 && hi / lo - 1.0 < 0.08, "{row}");
        assert!(tr["confidence"].as_f64().unwrap() > 0.9, "{row}");
    }
}

#[test]
fn drifting_faulty_records_diagnose_as_at_constant_speed() {
    let dir = tempfile::tempdir().unwrap();
    let steady_cfg = fleet_config(&[0.2, 0.5], 1, 33);
    let (steady, _) = diagnose(&dir.path().join("steady").tap_mkdir(), &steady_cfg, &[]);
    let (drift, truth) = diagnose(
        &dir.path().join("drift").tap_mkdir(),
        &drifting(steady_cfg, 0.03),
        &[],
    );
    assert_eq!(steady.len(), drift.len());
    for ((s, d), t) in steady.iter().zip(&drift).zip(&truth) {
        assert_eq!(
            s["tracking"]["applied"], false,
            "constant speed is left alone: {s}"
        );
        if t.fault.is_some() {
            assert_eq!(s["location"], d["location"], "{}: {s} vs {d}", t.id);
        }
    }
}

#[test]
fn tracking_can_be_forced_on_or_off() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 8);
    let (rows, truth) = diagnose(dir.path(), &config, &["--order-tracking", "on"]);
    for (row, t) in rows.iter().zip(&truth) {
        assert_eq!(row["tracking"]["applied"], true);
        assert_eq!(
            row["location"],
            t.fault.map_or("healthy", |f| f.name()),
            "{row}"
        );
    }
    // Untracked, a drifting record's lines smear: each is diagnosed untracked, or refused
    // because the baseline's strongest lines are missing where the combs read.
    let dir = tempfile::tempdir().unwrap();
    let (base, test, truth) = write_fleet(dir.path(), &drifting(config, 0.03));
    let out = diagnose_paths(&test, &base, &["--order-tracking", "off"]);
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), truth.len(), "{}", stderr(&out));
    for r in &rows {
        match r["error"].as_str() {
            None => assert_eq!(r["tracking"]["applied"], false, "{r}"),
            Some(e) => assert!(e.contains("strongest lines are missing"), "{r}"),
        }
    }
}

trait TapMkdir {
    fn tap_mkdir(self) -> Self;
}

impl TapMkdir for std::path::PathBuf {
    fn tap_mkdir(self) -> Self {
        std::fs::create_dir_all(&self).unwrap();
        self
    }
}
