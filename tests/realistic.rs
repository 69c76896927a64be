//! Fault location on realistic synthetic spectra (issue #7), through the real binary as a user
//! would run it: `epicycle synth` with a partly windowed path (window weight 0.2) and
//! resonance-shaped harmonic gains (the 5th harmonic strongest, the fundamental 26 dB under
//! it) on the Na=84, Ns=21, Np=31, P=3 gear set, where Ns is divisible by P and many sun-fault
//! lines coincide with ring-fault lines; then `epicycle diagnose` with its defaults.

use crate::common;

use common::*;
use serde_json::Value;
use std::path::Path;

const GEARS: [&str; 8] = [
    "--ring",
    "84",
    "--sun",
    "21",
    "--planet",
    "31",
    "--planets",
    "3",
];

fn synth(dir: &Path, seed: &str, depths: &str, per_case: &str) {
    let mut args = vec![
        "synth",
        "--rpm",
        "900",
        "--sample-rate",
        "20000",
        "--samples",
        "65536",
        "--snr-db",
        "10",
        "--window-floor",
        "0.8",
        "--harmonic-gains",
        "1:0.05,2:0.1,3:0.2,4:0.4,5:1.0,6:0.5",
        "--baseline-records",
        "6",
        "--healthy-records",
        "4",
        "--depths",
        depths,
        "--records-per-case",
        per_case,
        "--seed",
        seed,
        "--output-dir",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(&GEARS);
    let out = epicycle(&args);
    assert!(out.status.success(), "{}", stderr(&out));
}

fn diagnose_rows(dir: &Path, extra: &[&str]) -> Vec<Value> {
    let out = diagnose_paths(
        &dir.join("fleet.h5"),
        &dir.join("baseline.h5"),
        &[&["--backend", "cpu"], extra].concat(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    json_lines(&stdout(&out))
}

#[test]
fn realistic_spectra_locate_every_fault_and_keep_healthy_records_quiet() {
    for seed in ["11", "12"] {
        let dir = tempfile::tempdir().unwrap();
        synth(dir.path(), seed, "0.2,0.5", "2");
        let rows = diagnose_rows(dir.path(), &[]);
        assert_eq!(rows.len(), 16);
        for r in &rows {
            let label = r["label"].as_str().unwrap();
            let want = label.split(':').next().unwrap();
            assert_eq!(r["location"], want, "seed {seed}: {r}");
            if want == "healthy" {
                assert_eq!(r["severity"], "none", "{r}");
            } else {
                // Moderate (0.2) and large (0.5) modulation are both graded above incipient.
                assert_ne!(r["severity"], "incipient", "{r}");
                let c = r["confidence"].as_f64().unwrap();
                assert!(c > 0.3 && c <= 1.0, "{r}");
                assert!(r["score"][want].as_f64().unwrap() >= 0.34, "{r}");
            }
            // The harmonics come from the data: the resonance, not the weak fundamental.
            let h: Vec<u64> = r["harmonics"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect();
            assert!(h.contains(&5) && !h.contains(&1), "{h:?}");
            for f in ["ring", "sun", "planet"] {
                let l = &r["lines"][f];
                assert!(l["exclusive"].is_u64() && l["shared"].is_u64(), "{r}");
            }
        }
        // Sun faults move lines the ring hypothesis predicts too; those are reported as shared.
        assert!(rows
            .iter()
            .filter(|r| r["label"] == "sun:large")
            .all(|r| r["lines"]["sun"]["shared"].as_u64().unwrap() > 0));
    }
}

#[test]
fn fixed_fundamental_harmonics_cannot_see_the_resonance() {
    // The same archives diagnosed on harmonics 1-3 (the fundamental 26 dB under the 5th):
    // the report says which harmonics were used, and the ring fault's lines around the weak
    // harmonics barely clear the floor, so its score falls well below the automatic choice's.
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path(), "13", "0.2,0.5", "2");
    let auto = diagnose_rows(dir.path(), &["--harmonics", "auto"]);
    let fixed = diagnose_rows(dir.path(), &["--harmonics", "1,2,3"]);
    let ring_score = |rows: &[Value]| -> f64 {
        rows.iter()
            .filter(|r| r["label"] == "ring:moderate")
            .map(|r| r["score"]["ring"].as_f64().unwrap_or(0.0))
            .sum()
    };
    assert!(fixed
        .iter()
        .all(|r| r["harmonics"] == serde_json::json!([1, 2, 3])));
    assert!(
        ring_score(&auto) > 2.0 * ring_score(&fixed),
        "auto {} fixed {}",
        ring_score(&auto),
        ring_score(&fixed)
    );
}

#[test]
fn report_carries_harmonics_lines_and_confidence_in_every_format() {
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path(), "14", "0.5", "1");
    // The JSON rows are the reference the other formats must carry field for field.
    let json = diagnose_rows(dir.path(), &[]);
    assert_eq!(json.len(), 7);
    let harmonics_of = |r: &Value| -> Vec<u64> {
        r["harmonics"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect()
    };
    // Chosen from the data: the resonance, not the weak fundamental.
    let harmonics = harmonics_of(&json[0]);
    assert!(
        harmonics.contains(&5) && !harmonics.contains(&1),
        "{harmonics:?}"
    );
    assert!(json.iter().all(|r| harmonics_of(r) == harmonics));

    let csv_path = dir.path().join("r.csv");
    let out = diagnose_paths(
        &dir.path().join("fleet.h5"),
        &dir.path().join("baseline.h5"),
        &["--backend", "cpu", "--output", csv_path.to_str().unwrap()],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let csv = std::fs::read_to_string(&csv_path).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    // The columns of #2 come first, unchanged; the new ones follow.
    assert_eq!(&header[..3], ["file", "record", "id"]);
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    assert!(col("error") < col("harmonics"));
    for name in [
        "confidence",
        "lines_shared_sun",
        "score_sun",
        "decided_by_sun",
    ] {
        assert!(col(name) > col("error"), "{name}");
    }
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), json.len());
    let number = |text: &str| -> Value {
        if text.is_empty() {
            Value::Null
        } else {
            serde_json::json!(text.parse::<f64>().unwrap())
        }
    };
    for (r, j) in rows.iter().zip(&json) {
        assert_eq!(r.len(), header.len(), "{r:?}");
        assert_eq!(r[col("record")], j["record"].to_string());
        let h: Vec<u64> = r[col("harmonics")]
            .split(' ')
            .map(|h| h.parse().unwrap())
            .collect();
        assert_eq!(h, harmonics, "{r:?}");
        assert_eq!(number(r[col("confidence")]), j["confidence"], "{r:?}");
        for f in ["ring", "sun", "planet"] {
            assert_eq!(
                r[col(&format!("lines_shared_{f}"))],
                j["lines"][f]["shared"].to_string(),
                "{f}: {r:?}"
            );
            assert_eq!(
                number(r[col(&format!("score_{f}"))]),
                j["score"][f],
                "{f}: {r:?}"
            );
            assert_eq!(
                r[col(&format!("decided_by_{f}"))],
                j["decided_by"][f].as_str().unwrap(),
                "{f}: {r:?}"
            );
        }
    }

    // The text table: each record's line ends with its confidence and harmonics.
    let out = epicycle(&[
        "diagnose",
        dir.path().join("fleet.h5").to_str().unwrap(),
        "--baseline",
        dir.path().join("baseline.h5").to_str().unwrap(),
        "--backend",
        "cpu",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let listed: Vec<String> = harmonics.iter().map(|h| h.to_string()).collect();
    for j in &json {
        let record = j["record"].to_string();
        let line = text
            .lines()
            .find(|l| l.split_whitespace().next() == Some(record.as_str()))
            .unwrap_or_else(|| panic!("no line for record {record}:\n{text}"));
        // "..., confidence 0.96, harmonics 3,5,6[, a note]"
        let (_, after) = line
            .split_once(", confidence ")
            .unwrap_or_else(|| panic!("no confidence in {line:?}"));
        let (shown, after) = after.split_once(", margin ").unwrap();
        let (margin, rest) = after.split_once(", harmonics ").unwrap();
        let m = j["margin"].as_f64().unwrap();
        assert!(
            (margin.parse::<f64>().unwrap() - m).abs() <= 0.0055,
            "{line:?}"
        );
        assert_eq!(
            rest.split(", ").next(),
            Some(listed.join(",").as_str()),
            "{line:?}"
        );
        // Two decimals of the value JSON gives to three.
        let c = j["confidence"].as_f64().unwrap();
        assert!(
            (shown.parse::<f64>().unwrap() - c).abs() <= 0.0055,
            "{line:?}"
        );
    }

    // The HDF5 report, read with the hdf5 crate: full-precision columns, rounded in JSON.
    let h5 = dir.path().join("r.h5");
    // r.csv's summary is r.summary.json, which another report's run does not replace.
    let h5_summary = dir.path().join("r-h5.summary.json");
    let out = diagnose_paths(
        &dir.path().join("fleet.h5"),
        &dir.path().join("baseline.h5"),
        &[
            "--backend",
            "cpu",
            "--output",
            h5.to_str().unwrap(),
            "--summary",
            h5_summary.to_str().unwrap(),
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let file = hdf5::File::open(&h5).unwrap();
    let g = file.group("report").unwrap();
    let mesh: Vec<f64> = g.attr("mesh_harmonics").unwrap().read_raw().unwrap();
    let want: Vec<f64> = harmonics.iter().map(|&h| h as f64).collect();
    assert_eq!(mesh, want);
    let choice: hdf5::types::VarLenUnicode =
        g.attr("harmonics_choice").unwrap().read_scalar().unwrap();
    assert_eq!(choice.as_str(), "auto");
    let f64s = |name: &str| -> Vec<f64> { g.dataset(name).unwrap().read_raw().unwrap() };
    let confidence = f64s("confidence");
    let score_sun = f64s("score_sun");
    let shared_ring: Vec<i64> = g.dataset("lines_shared_ring").unwrap().read_raw().unwrap();
    assert_eq!(
        (confidence.len(), score_sun.len(), shared_ring.len()),
        (json.len(), json.len(), json.len())
    );
    for (i, j) in json.iter().enumerate() {
        let c = j["confidence"].as_f64().unwrap();
        assert!(
            (confidence[i] - c).abs() <= 5e-4 + 1e-12,
            "{} vs {c}",
            confidence[i]
        );
        match j["score"]["sun"].as_f64() {
            Some(s) => assert!((score_sun[i] - s).abs() <= 5e-7 + 1e-12, "{}", score_sun[i]),
            None => assert!(score_sun[i].is_nan(), "{}", score_sun[i]),
        }
        assert_eq!(Some(shared_ring[i]), j["lines"]["ring"]["shared"].as_i64());
    }
}
