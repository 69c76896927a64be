//! Saved baselines (`epicycle baseline build`) and per-file baselines (`--baseline-map`),
//! through the real binary.

use crate::common;

use common::*;
use epicycle::method::geometry::{Fault, GearboxSpec};
use epicycle::method::indicator::EnvelopeThresholds;
use epicycle::simulate::synth::FleetConfig;
use std::path::{Path, PathBuf};

fn build(input: &Path, output: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "baseline",
        "build",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    epicycle(&args)
}

/// Rows of a JSON-lines run, keyed by (file name, record), without the file's directory.
fn rows(out: &std::process::Output) -> Vec<(String, serde_json::Value)> {
    json_lines(&stdout(out))
        .into_iter()
        .map(|mut v| {
            let file = v["file"].as_str().unwrap_or("").to_string();
            v.as_object_mut().unwrap().remove("file");
            (file, v)
        })
        .collect()
}

/// `epicycle diagnose INPUTS --baseline-map MAP --format json [extra...]`.
fn diagnose_mapped(inputs: &Path, map: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "diagnose",
        inputs.to_str().unwrap(),
        "--baseline-map",
        map.to_str().unwrap(),
        "--format",
        "json",
    ];
    args.extend_from_slice(extra);
    epicycle(&args)
}

/// A small fleet of another gear set (Na=96, Ns=24, Np=36, P=4): healthy and a large ring fault.
fn other_fleet(dir: &Path, n_samples: usize) -> (PathBuf, PathBuf) {
    let mut config = fleet_config(&[0.5], 1, 31);
    config.gearbox = GearboxSpec::new(96, 24, 36, 4);
    config.nominal_rpm = 880.0;
    config.sensor.n_samples = n_samples;
    config.baseline_records = 3;
    config.healthy_records = 1;
    config.cases = vec![(Fault::Ring, 0.5)];
    std::fs::create_dir_all(dir).unwrap();
    let (base, test, _) = write_fleet(dir, &config);
    (base, test)
}

#[test]
fn a_saved_baseline_diagnoses_exactly_as_its_archive() {
    let (fleet, base) = paper_box();
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().join("paper-box.json");
    let out = build(&base, &saved, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("from 4 healthy records"),
        "{}",
        stderr(&out)
    );

    let text = std::fs::read_to_string(&saved).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["format"], "epicycle-baseline");
    assert_eq!(v["gearbox"]["ring_teeth"], 100);
    assert!(v["lines"].as_array().unwrap().len() > 20);

    let from_archive = diagnose_paths(&fleet, &base, &[]);
    let from_saved = diagnose_paths(&fleet, &saved, &[]);
    assert!(from_archive.status.success(), "{}", stderr(&from_archive));
    assert!(from_saved.status.success(), "{}", stderr(&from_saved));
    let (a, s) = (rows(&from_archive), rows(&from_saved));
    assert_eq!(a.len(), 11);
    assert_eq!(a, s, "a saved baseline must give the archive's diagnosis");

    // Thresholds are the user's, not the saved file's: they do not move lines.
    let strict = diagnose_paths(
        &fleet,
        &saved,
        &["--alarm", "100", "--moderate", "101", "--severe", "102"],
    );
    assert!(strict.status.success(), "{}", stderr(&strict));
    let strict = rows(&strict);
    assert_eq!(strict.len(), s.len(), "one row per record");
    // --alarm is the ALR's; the envelope witness keeps its own (learnt) levels and may still
    // decide, but only where the default run found the same fault and its envelope score alarms.
    let envelope = EnvelopeThresholds::default();
    let mut by_envelope = 0;
    for ((_, t), (_, d)) in strict.iter().zip(&s) {
        assert_eq!(t["alr"], d["alr"], "the same lines: {t}");
        assert_eq!(t["envelope"], d["envelope"], "{t}");
        let location = t["location"].as_str().unwrap();
        if location == "healthy" {
            assert_eq!(t["severity"], "none", "{t}");
            continue;
        }
        by_envelope += 1;
        assert_eq!(t["evidence"], "envelope", "no ALR reaches 100: {t}");
        assert_eq!(t["location"], d["location"], "{t}\nvs {d}");
        let score = t["envelope"][location].as_f64().unwrap();
        // The envelope's alarm is learnt from the baseline's spread (`--alarm` fixes the ALR's).
        assert_eq!(t["alarm_from"], "baseline", "{t}");
        assert!(
            score >= t["envelope_alarm"][location].as_f64().unwrap(),
            "{t}"
        );
        assert!(score >= 0.25, "never under the envelope's floor: {t}");
        assert_eq!(t["severity"], envelope.severity(score).name(), "{t}");
    }
    // The paper box's moderate and large faults all have an alarming envelope.
    assert!(
        by_envelope >= 6,
        "{by_envelope} rows decided by the envelope"
    );
}

#[test]
fn a_saved_baseline_refuses_what_it_cannot_serve() {
    let (_, base) = paper_box();
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().join("b.json");
    assert!(build(&base, &saved, &[]).status.success());

    // Records shorter than the baseline's resolve coarser bins than its plan serves.
    let mut config = fleet_config(&[], 1, 5);
    config.sensor.n_samples = 1 << 15;
    config.cases.clear();
    let (_, short, _) = write_fleet(dir.path(), &config);
    let out = diagnose_paths(&short, &saved, &[]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("--resolution"), "{err}");
    assert!(json_lines(&stdout(&out))[0]["error"]
        .as_str()
        .unwrap()
        .contains("built for records resolving"));

    // Built for that coarser resolution, it serves them.
    let coarse = dir.path().join("coarse.json");
    let out = build(&base, &coarse, &["--resolution", "0.3662109375"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = diagnose_paths(&short, &coarse, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let served = json_lines(&stdout(&out));
    assert!(!served.is_empty() && served.iter().all(|r| r.get("error").is_none()));
    // ... and says that lines measured at two resolutions compare less well.
    assert!(stderr(&out).contains("same length"), "{}", stderr(&out));

    // A resolution finer than the records hold is refused.
    let out = build(
        &base,
        &dir.path().join("fine.json"),
        &["--resolution", "0.01"],
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("finer than its records resolve"),
        "{}",
        stderr(&out)
    );
    // So is one that is no spacing at all.
    for r in ["-1", "0", "nan", "inf"] {
        let out = build(&base, &dir.path().join("neg.json"), &["--resolution", r]);
        assert!(!out.status.success());
        assert!(
            stderr(&out).contains("is not a positive, finite bin spacing"),
            "{r}: {}",
            stderr(&out)
        );
    }

    // Damaged or foreign files are named.
    let bad = dir.path().join("bad.json");
    for (text, expect) in [
        (
            "{\"format\": \"epicycle-baseline\", \"version\": 7}",
            "version 7",
        ),
        ("[1, 2", "invalid JSON"),
    ] {
        std::fs::write(&bad, text).unwrap();
        let out = diagnose_paths(&short, &bad, &[]);
        assert_eq!(out.status.code(), Some(2));
        assert!(stderr(&out).contains(expect), "{}", stderr(&out));
    }
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&saved).unwrap()).unwrap();
    v["lines"].as_array_mut().unwrap().pop();
    std::fs::write(&bad, v.to_string()).unwrap();
    let out = diagnose_paths(&short, &bad, &[]);
    assert!(stderr(&out).contains("do not match"), "{}", stderr(&out));

    // Only JSON is written.
    let out = build(&base, &dir.path().join("b.h5"), &[]);
    assert!(!out.status.success());
}

#[test]
fn a_baseline_map_serves_each_file_its_own_baseline() {
    let (paper_fleet, paper_base) = paper_box();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let site_a = root.join("fleet/site-a");
    std::fs::create_dir_all(&site_a).unwrap();
    std::fs::copy(&paper_fleet, site_a.join("t01.h5")).unwrap();
    let (other_base, other_test) = other_fleet(&root.join("other"), 1 << 16);
    let site_b = root.join("fleet/site-b");
    std::fs::create_dir_all(&site_b).unwrap();
    std::fs::copy(&other_test, site_b.join("t02.h5")).unwrap();
    let site_c = root.join("fleet/site-c");
    std::fs::create_dir_all(&site_c).unwrap();
    std::fs::copy(&other_test, site_c.join("t03.h5")).unwrap();
    let saved_b = root.join("baselines/site-b.json");
    std::fs::create_dir_all(saved_b.parent().unwrap()).unwrap();
    assert!(build(&other_base, &saved_b, &[]).status.success());

    // Relative baseline paths are relative to the map; site-c is in no entry.
    let map = root.join("baselines/map.toml");
    std::fs::write(
        &map,
        format!(
            "[[baseline]]\ninputs = \"*/site-a/*\"\nbaseline = \"{}\"\n\n\
             [[baseline]]\ninputs = \"*/site-b/*\"\nbaseline = \"site-b.json\"\n",
            paper_base.display()
        ),
    )
    .unwrap();
    let out = diagnose_mapped(&root.join("fleet"), &map, &[]);
    assert_eq!(out.status.code(), Some(2), "site-c has no baseline");
    let mapped = rows(&out);
    let err_c: Vec<_> = mapped
        .iter()
        .filter(|(f, _)| f.contains("site-c"))
        .collect();
    assert_eq!(err_c.len(), 1);
    assert!(err_c[0].1["error"]
        .as_str()
        .unwrap()
        .contains("no baseline"));

    let direct_a = rows(&diagnose_paths(&site_a.join("t01.h5"), &paper_base, &[]));
    let direct_b = rows(&diagnose_paths(&site_b.join("t02.h5"), &other_base, &[]));
    let of = |site: &str| -> Vec<serde_json::Value> {
        mapped
            .iter()
            .filter(|(f, _)| f.contains(site))
            .map(|(_, v)| v.clone())
            .collect()
    };
    let values = |r: Vec<(String, serde_json::Value)>| -> Vec<serde_json::Value> {
        r.into_iter().map(|(_, v)| v).collect()
    };
    assert_eq!(of("site-a"), values(direct_a));
    assert_eq!(of("site-b"), values(direct_b));
    assert!(
        of("site-b").iter().any(|r| r["location"] == "ring"),
        "{:?}",
        of("site-b")
    );

    // The same map as CSV, with --baseline for what it misses; a broken baseline fails only
    // the files mapped to it.
    let csv = root.join("baselines/map.csv");
    std::fs::write(
        &csv,
        format!(
            "inputs,baseline\n*/site-a/*,{}\n*/site-b/*,missing.h5\n",
            paper_base.display()
        ),
    )
    .unwrap();
    let out = diagnose_mapped(
        &root.join("fleet"),
        &csv,
        &["--baseline", saved_b.to_str().unwrap()],
    );
    assert_eq!(out.status.code(), Some(2));
    let csv_rows = rows(&out);
    let b: Vec<_> = csv_rows
        .iter()
        .filter(|(f, _)| f.contains("site-b"))
        .collect();
    assert_eq!(b.len(), 1);
    assert!(
        b[0].1["error"].as_str().unwrap().contains("missing.h5"),
        "{:?}",
        b[0]
    );
    let c: Vec<_> = csv_rows
        .iter()
        .filter(|(f, _)| f.contains("site-c"))
        .collect();
    assert!(
        c.len() > 1 && c.iter().all(|(_, v)| v.get("error").is_none()),
        "{c:?}"
    );
    assert_eq!(
        csv_rows
            .iter()
            .filter(|(f, _)| f.contains("site-a"))
            .count(),
        11
    );

    // A map that cannot be read stops the run before anything is diagnosed.
    let broken = root.join("baselines/broken.toml");
    std::fs::write(&broken, "[[baseline]]\ninputs = 3\n").unwrap();
    let out = diagnose_mapped(&root.join("fleet"), &broken, &[]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("broken.toml"), "{}", stderr(&out));
}

#[test]
fn a_file_is_diagnosed_the_same_whatever_else_is_in_the_run() {
    // Plans depend on the baseline and the file alone, so shards of a fleet agree with the
    // whole run: a coarser file beside this one must not change its rows.
    let (fleet, base) = paper_box();
    let dir = tempfile::tempdir().unwrap();
    let mut config: FleetConfig = fleet_config(&[0.5], 1, 9);
    config.sensor.n_samples = 1 << 15;
    let (_, coarse, _) = write_fleet(dir.path(), &config);
    let alone = rows(&diagnose_paths(&fleet, &base, &[]));
    let out = epicycle(&[
        "diagnose",
        fleet.to_str().unwrap(),
        coarse.to_str().unwrap(),
        "--baseline",
        base.to_str().unwrap(),
        "--format",
        "json",
    ]);
    let together: Vec<_> = rows(&out)
        .into_iter()
        .filter(|(f, _)| f.ends_with("paper-box/fleet.h5"))
        .collect();
    assert_eq!(together, alone);
}

/// A baseline record that cannot be used is skipped with a warning, and the run's exit code
/// says something failed: the closing line says what, since the report has no failed row.
#[test]
fn a_skipped_baseline_record_is_counted_where_the_exit_code_is_explained() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 33);
    let fleet = config.generate().unwrap();
    let mut healthy = fleet.baseline.clone();
    healthy[0].input_rpm = f64::NAN;
    let (base, test) = (dir.path().join("baseline.h5"), dir.path().join("fleet.h5"));
    epicycle::simulate::synth::write_records(&base, &config, &healthy).unwrap();
    epicycle::simulate::synth::write_records(&test, &config, &fleet.test).unwrap();
    let out = diagnose_paths(&test, &base, &[]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("warning: baseline record skipped"), "{err}");
    let last = err.lines().last().unwrap_or("");
    assert!(
        last.contains("0 failed") && last.contains("1 baseline record skipped"),
        "{last}"
    );
    assert!(rows(&out).iter().all(|(_, r)| r.get("error").is_none()));
}
