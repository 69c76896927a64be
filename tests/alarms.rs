//! Alarm levels learnt from the baseline's healthy spread (issue #11), through the binary:
//! incipient faults found, no false alarm, the fixed levels where the baseline is too small
//! or the user sets them, and saved baselines that carry the spread.

use crate::common;

use common::{diagnose_paths, epicycle, json_lines, stderr, stdout};
use serde_json::Value;
use std::path::Path;

/// `synth` of the paper's box at 10 dB, 8 s at 20 kHz, as the issue measured it.
fn synth(dir: &Path, seed: u64, baseline: usize, healthy: usize, depths: &str) {
    synth_with(dir, seed, baseline, healthy, depths, &[]);
}

/// [`synth`] with further `synth` options.
fn synth_with(
    dir: &Path,
    seed: u64,
    baseline: usize,
    healthy: usize,
    depths: &str,
    extra: &[&str],
) {
    let (baseline, healthy, seed) = (baseline.to_string(), healthy.to_string(), seed.to_string());
    let mut args = vec![
        "synth",
        "--output-dir",
        dir.to_str().unwrap(),
        "--samples",
        "160000",
        "--sample-rate",
        "20000",
        "--snr-db",
        "10",
        "--baseline-records",
        &baseline,
        "--healthy-records",
        &healthy,
        "--depths",
        depths,
        "--seed",
        &seed,
    ];
    args.extend_from_slice(extra);
    let o = epicycle(&args);
    assert!(o.status.success(), "synth: {}", stderr(&o));
}

/// `diagnose` of `dir`'s fleet against its baseline (or `baseline`), JSON rows.
fn diagnose(dir: &Path, baseline: Option<&Path>, extra: &[&str]) -> (Vec<Value>, String) {
    let base = baseline.map_or(dir.join("baseline.h5"), Path::to_path_buf);
    let o = diagnose_paths(&dir.join("fleet.h5"), &base, extra);
    assert_eq!(o.status.code(), Some(0), "diagnose: {}", stderr(&o));
    let rows = json_lines(&stdout(&o));
    assert!(!rows.is_empty(), "no rows: {}", stderr(&o));
    (rows, stderr(&o))
}

fn truth(row: &Value) -> String {
    let label = row["label"].as_str().unwrap();
    label.split(':').next().unwrap().to_string()
}

/// Incipient faults (depth 0.05) on the paper's box at 10 dB and 8 s over 3 seeds, with 3
/// healthy baseline records: the target is 7 of 9 (fixed levels: 6 of 9 here, the
/// planet's envelope score of 0.33-0.47 being under the fixed 0.5); the learnt alarms find
/// all 9. Healthy records in the same fleets raise no alarm.
#[test]
fn incipient_faults_are_found_against_alarms_learnt_from_three_healthy_records() {
    let dir = tempfile::tempdir().unwrap();
    let (mut found, mut faults, mut found_fixed) = (0, 0, 0);
    for seed in [11, 12, 13] {
        let d = dir.path().join(format!("s{seed}"));
        synth(&d, seed, 3, 2, "0.05");
        let (rows, err) = diagnose(&d, None, &[]);
        assert!(!err.contains("fixed levels serve"), "{err}");
        let (fixed_rows, _) = diagnose(&d, None, &["--gearbox", &write_fixed(&d)]);
        assert_eq!(rows.len(), 5, "2 healthy, 3 faults");
        for (r, f) in rows.iter().zip(&fixed_rows) {
            assert_eq!(r["alarm_from"], "baseline", "{r}");
            assert_eq!(f["alarm_from"], "fixed", "{f}");
            let t = truth(r);
            let location = r["location"].as_str().unwrap();
            if t == "healthy" {
                assert_eq!(location, "healthy", "false alarm: {r}");
                assert!(r["margin"].as_f64().unwrap() < 1.0, "{r}");
            } else {
                faults += 1;
                found += (location == t) as usize;
                found_fixed += (f["location"] == t.as_str()) as usize;
                // Never a wrong name.
                assert!(location == t || location == "healthy", "{r}");
            }
            // Every row says what it was judged against.
            for h in ["ring", "sun", "planet"] {
                assert!(r["alarm"][h].as_f64().unwrap() >= 0.1, "{r}");
                assert!(r["envelope_alarm"][h].as_f64().unwrap() >= 0.25, "{r}");
            }
        }
    }
    assert_eq!(faults, 9);
    assert!(found >= 7, "located {found} of 9 incipient faults");
    assert!(
        found > found_fixed,
        "learnt alarms located {found}, the fixed ones {found_fixed}"
    );
}

fn write_fixed(dir: &Path) -> String {
    let p = dir.join("fixed.toml");
    std::fs::write(&p, "[alarms]\nlearn = false\n").unwrap();
    p.to_str().unwrap().to_string()
}

/// 30 healthy records of a seed nothing was tuned on, against a 3-record baseline: no alarm.
#[test]
fn thirty_healthy_records_of_a_new_seed_raise_no_alarm() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("healthy");
    // depths are required by synth; only the healthy records are judged here.
    synth(&d, 57, 3, 30, "0.5");
    let (rows, _) = diagnose(&d, None, &[]);
    let healthy: Vec<&Value> = rows.iter().filter(|r| truth(r) == "healthy").collect();
    assert_eq!(healthy.len(), 30);
    for r in &healthy {
        assert_eq!(r["location"], "healthy", "false alarm: {r}");
    }
    // The large faults beside them are all named.
    for r in rows.iter().filter(|r| truth(r) != "healthy") {
        assert_eq!(r["location"].as_str().unwrap(), truth(r), "{r}");
    }
}

/// With 2 baseline records there is no spread to learn from: the fixed levels serve and the
/// run says so; `--alarm` fixes the ALR level even where the spread is there.
#[test]
fn too_small_a_baseline_or_an_explicit_alarm_keeps_the_fixed_levels() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("small");
    synth(&d, 5, 2, 1, "0.5");
    let (rows, err) = diagnose(&d, None, &[]);
    assert!(
        err.contains("2 healthy records, fewer than the 3 needed"),
        "{err}"
    );
    for r in &rows {
        assert_eq!(r["alarm_from"], "fixed", "{r}");
        assert_eq!(r["alarm"]["sun"], 0.2);
        assert_eq!(r["envelope_alarm"]["planet"], 0.5);
    }
    let d = dir.path().join("override");
    synth(&d, 5, 3, 1, "0.5");
    let (rows, _) = diagnose(&d, None, &["--alarm", "0.3"]);
    for r in &rows {
        for h in ["ring", "sun", "planet"] {
            assert_eq!(r["alarm"][h], 0.3, "{r}");
        }
        // The envelope's alarm is still learnt.
        assert_eq!(r["alarm_from"], "baseline", "{r}");
    }
}

/// `baseline build` prints the spread and the alarms, stores both, and a saved baseline
/// judges every record against the same alarms as its archive.
#[test]
fn a_saved_baseline_keeps_the_spread_and_its_alarms() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("saved");
    synth(&d, 8, 3, 1, "0.05");
    let saved = d.join("baseline.json");
    let o = epicycle(&[
        "baseline",
        "build",
        d.join("baseline.h5").to_str().unwrap(),
        "--output",
        saved.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("healthy spread"), "{err}");
    assert!(err.contains("alarms learnt from 3 records"), "{err}");
    let json: Value = serde_json::from_str(&std::fs::read_to_string(&saved).unwrap()).unwrap();
    assert_eq!(json["spread"]["alr"][0].as_array().unwrap().len(), 3);
    assert_eq!(json["alarms"]["records"], 3);
    let (from_archive, _) = diagnose(&d, None, &[]);
    let (from_saved, _) = diagnose(&d, Some(&saved), &[]);
    assert_eq!(from_archive.len(), from_saved.len());
    for (a, s) in from_archive.iter().zip(&from_saved) {
        assert_eq!(a["alarm"], s["alarm"], "{a}\n{s}");
        assert_eq!(a["envelope_alarm"], s["envelope_alarm"]);
        assert_eq!(a["location"], s["location"]);
    }
}

/// Under ±3 % speed drift the harmonics are chosen from the tracked baseline spectra, the
/// spectra the diagnosis uses: the same as at constant speed. Untracked, the drift smears
/// harmonic 2 under the prominence gate (1, 3 were chosen).
#[test]
fn drift_leaves_the_harmonic_choice_as_at_constant_speed() {
    let dir = tempfile::tempdir().unwrap();
    let mut chosen = Vec::new();
    for speed in ["constant", "drift"] {
        let d = dir.path().join(speed);
        synth_with(
            &d,
            5,
            3,
            1,
            "0.2",
            &[
                "--speed",
                speed,
                "--speed-depth",
                "0.03",
                "--harmonic-gains",
                "1:1,2:0.3,3:0.3",
            ],
        );
        let (rows, _) = diagnose(&d, None, &[]);
        let harmonics: Vec<Value> = rows.iter().map(|r| r["harmonics"].clone()).collect();
        assert!(harmonics.windows(2).all(|w| w[0] == w[1]), "{harmonics:?}");
        // The ring fault of depth 0.2 is found under the drift too.
        for r in &rows {
            assert_eq!(r["location"].as_str().unwrap(), truth(r), "{speed}: {r}");
        }
        chosen.push(harmonics[0].clone());
    }
    assert_eq!(chosen[0], serde_json::json!([1, 2, 3]));
    assert_eq!(chosen[1], chosen[0], "drift changed the harmonic choice");
}
