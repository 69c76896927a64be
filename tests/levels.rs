//! Eq 6 compares a record's lines with the baseline's, which takes for granted that both share
//! the unit and gain, and that the combs sit on the record's lines. A fleet in g against a
//! baseline in m/s², or a speed 2 % off that locks the combs beside the lines, read as faults
//! on every record (healthy ones named ring, severe); such records are now refused, saying
//! why, on both backends, and real faults are not.

use crate::common;

use common::*;
use epicycle::simulate::synth::{write_records, SynthRecord};
use serde_json::Value;
use std::path::PathBuf;

struct Fixture {
    _dir: tempfile::TempDir,
    config: epicycle::simulate::synth::FleetConfig,
    baseline: Vec<SynthRecord>,
    test: Vec<SynthRecord>,
}

fn fixture() -> Fixture {
    let config = fleet_config(&[0.3, 1.0], 1, 33);
    let fleet = config.generate().expect("fleet");
    Fixture {
        _dir: tempfile::tempdir().unwrap(),
        config,
        baseline: fleet.baseline,
        test: fleet.test,
    }
}

impl Fixture {
    /// (fleet, baseline) with each test record changed by `change`.
    fn write(&self, name: &str, change: impl Fn(&mut SynthRecord)) -> (PathBuf, PathBuf) {
        let dir = self._dir.path().join(name);
        std::fs::create_dir_all(&dir).unwrap();
        let (test, base) = (dir.join("fleet.h5"), dir.join("baseline.h5"));
        let mut records = self.test.clone();
        records.iter_mut().for_each(change);
        write_records(&test, &self.config, &records).unwrap();
        write_records(&base, &self.config, &self.baseline).unwrap();
        (test, base)
    }
}

fn backends(test: &std::path::Path, base: &std::path::Path) -> Vec<&'static str> {
    let out = diagnose_paths(test, base, &["--backend", "gpu"]);
    if stderr(&out).contains("no GPU adapter") {
        missing(
            "gpu",
            "no GPU adapter (install mesa-vulkan-drivers for lavapipe)",
        );
        return vec!["cpu"];
    }
    vec!["cpu", "gpu"]
}

fn rows(out: &std::process::Output) -> Vec<Value> {
    json_lines(&stdout(out))
}

#[test]
fn records_at_the_baselines_level_are_diagnosed_faults_and_all() {
    let f = fixture();
    let (test, base) = f.write("same", |_| {});
    let out = diagnose_paths(&test, &base, &[]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let rows = rows(&out);
    assert_eq!(rows.len(), f.test.len());
    assert!(
        rows.iter()
            .filter(|r| r["label"].as_str().is_some_and(|l| l.ends_with(":large")))
            .all(|r| r["location"] != "healthy"),
        "the large faults are found: {rows:?}"
    );
}

#[test]
fn records_in_another_unit_than_the_baseline_are_refused_naming_the_gain() {
    let f = fixture();
    for (k, shown) in [(9.81, "×9."), (1e-3, "×0.00")] {
        let (test, base) = f.write(&format!("gain-{k}"), |r| {
            r.signal.iter_mut().for_each(|v| *v *= k)
        });
        for backend in backends(&test, &base) {
            let out = diagnose_paths(&test, &base, &["--backend", backend]);
            assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
            let rows = rows(&out);
            assert_eq!(rows.len(), f.test.len());
            // Healthy records moved every line alike; a fault moves its own lines unevenly
            // and may still be diagnosed.
            for r in rows.iter().filter(|r| r["label"] == "healthy") {
                let error = r["error"].as_str().unwrap_or("");
                assert!(
                    error.contains("differ in unit or sensor gain")
                        && error.contains(shown)
                        && error.contains("[screen] gain_change_db = 15.0 dB"),
                    "{backend} ×{k}: record {}: {r}",
                    r["id"]
                );
            }
        }
    }
}

#[test]
fn a_speed_two_percent_off_is_refused_where_the_combs_miss_the_lines() {
    let f = fixture();
    let (test, base) = f.write("slow", |r| r.input_rpm *= 0.98);
    let (same, _) = f.write("same", |_| {});
    let at_speed = rows(&diagnose_paths(&same, &base, &[]));
    assert!(
        at_speed.iter().all(|r| r["error"].is_null()),
        "{at_speed:?}"
    );
    for backend in backends(&test, &base) {
        let out = diagnose_paths(&test, &base, &["--backend", backend]);
        let rows = rows(&out);
        let healthy: Vec<&Value> = rows.iter().filter(|r| r["label"] == "healthy").collect();
        assert!(!healthy.is_empty());
        // Combs that miss the lines say so. Some locks still catch half the lines and are
        // diagnosed (docs/diagnose.md): the check lowers the false alarms, it does not end
        // them.
        let refused = rows
            .iter()
            .filter(|r| {
                r["error"]
                    .as_str()
                    .is_some_and(|e| e.contains("strongest lines are missing at the speed found"))
            })
            .count();
        assert!(refused > 0, "{backend}: {rows:?}");
    }
}

/// The limits are settings: `[screen] gain_change_db = inf` lets a fleet in another unit be
/// diagnosed (as it was before the check), and a stricter `missing_lines_db` refuses more of
/// the records at a wrong speed than the default.
#[test]
fn the_level_limits_are_settings() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let settings = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let (test, base) = f.write("gain-9.81", |r| {
        r.signal.iter_mut().for_each(|v| *v *= 9.81)
    });
    let off = settings("off.toml", "[screen]\ngain_change_db = inf\n");
    let out = diagnose_paths(&test, &base, &["--gearbox", &off]);
    let diagnosed = rows(&out);
    assert_eq!(diagnosed.len(), f.test.len());
    assert!(
        diagnosed.iter().all(|r| r["error"].is_null()),
        "{}\n{diagnosed:?}",
        stderr(&out)
    );

    let (slow, base) = f.write("slow", |r| r.input_rpm *= 0.98);
    let missing = |out: &std::process::Output| {
        rows(out)
            .iter()
            .filter(|r| {
                r["error"]
                    .as_str()
                    .is_some_and(|e| e.contains("strongest lines are missing"))
            })
            .count()
    };
    let default = missing(&diagnose_paths(&slow, &base, &[]));
    let strict = settings("strict.toml", "[screen]\nmissing_lines_db = 3\n");
    let strict = missing(&diagnose_paths(&slow, &base, &["--gearbox", &strict]));
    assert!(
        strict > default,
        "{strict} refused at 3 dB, {default} at 10"
    );
    let bad = settings("bad.toml", "[screen]\nmissing_lines_db = 1\n");
    let out = diagnose_paths(&slow, &base, &["--gearbox", &bad]);
    assert_ne!(out.status.code(), Some(0));
    assert!(
        stderr(&out).contains("screen.missing_lines_db"),
        "{}",
        stderr(&out)
    );
}
