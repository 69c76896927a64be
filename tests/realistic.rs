//! Fault location on realistic synthetic spectra (issue #7), through the real binary as a user
//! would run it: `epicycle synth` with a partly windowed path (window weight 0.2) and
//! resonance-shaped harmonic gains (the 5th harmonic strongest, the fundamental 26 dB under
//! it) on the Na=84, Ns=21, Np=31, P=3 gear set, where Ns is divisible by P and many sun-fault
//! lines coincide with ring-fault lines; then `epicycle diagnose` with its defaults.

mod common;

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
    assert!(rows.iter().all(|r| r.len() == header.len()));
    assert!(rows.iter().all(|r| r[col("harmonics")].contains('5')));

    let out = epicycle(&[
        "diagnose",
        dir.path().join("fleet.h5").to_str().unwrap(),
        "--baseline",
        dir.path().join("baseline.h5").to_str().unwrap(),
        "--backend",
        "cpu",
    ]);
    assert!(stdout(&out).contains("confidence"), "{}", stdout(&out));

    let Some(py) = h5py() else {
        eprintln!("h5py missing: .h5 report not checked");
        return;
    };
    let h5 = dir.path().join("r.h5");
    let out = diagnose_paths(
        &dir.path().join("fleet.h5"),
        &dir.path().join("baseline.h5"),
        &["--backend", "cpu", "--output", h5.to_str().unwrap()],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let text = run_python(
        py,
        &format!(
            "import h5py\nf = h5py.File({:?})\ng = f['report']\n\
             print(list(g.attrs['mesh_harmonics']), g.attrs['harmonics_choice'])\n\
             print(g['confidence'].shape[0], g['score_sun'].shape[0], g['lines_shared_ring'].shape[0])",
            h5.to_str().unwrap()
        ),
    );
    assert!(text.contains("5.0") && text.contains("auto"), "{text}");
    assert!(text.contains("7 7 7"), "{text}");
}
