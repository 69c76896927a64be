//! Outputs that must stay stable, compared with golden files in tests/golden/ (numbers within
//! a tolerance, everything else exactly). The golden files were copied from a run: they are a
//! regression guard, not a statement of what is right, so each test also checks what it can
//! against an outside reference (the paper's kinematics, the dataset's labels).
//! `UPDATE_GOLDEN=1 cargo test --test golden` rewrites them after an intended change.

use crate::common;

use common::*;
use serde_json::Value;
use std::path::Path;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Structural equality with numbers compared to `tol` (relative, with an absolute floor).
fn assert_close(got: &Value, want: &Value, tol: f64, path: &str) {
    match (got, want) {
        (Value::Number(a), Value::Number(b)) => {
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            assert!(
                (a - b).abs() <= tol * b.abs().max(1.0),
                "{path}: {a} differs from golden {b}"
            );
        }
        (Value::Array(a), Value::Array(b)) => {
            assert_eq!(a.len(), b.len(), "{path}: length");
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                assert_close(x, y, tol, &format!("{path}[{i}]"));
            }
        }
        (Value::Object(a), Value::Object(b)) => {
            let ka: Vec<_> = a.keys().collect();
            let kb: Vec<_> = b.keys().collect();
            assert_eq!(ka, kb, "{path}: keys");
            for (k, v) in a {
                assert_close(v, &b[k], tol, &format!("{path}.{k}"));
            }
        }
        _ => assert_eq!(got, want, "{path}"),
    }
}

fn check_golden(name: &str, got: &[Value], tol: f64) {
    let file = root().join("tests/golden").join(name);
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        let text: String = got.iter().map(|v| format!("{v}\n")).collect();
        std::fs::write(&file, text).unwrap();
        eprintln!("rewrote {}", file.display());
        return;
    }
    let text = std::fs::read_to_string(&file)
        .unwrap_or_else(|e| panic!("{}: {e} (UPDATE_GOLDEN=1 creates it)", file.display()));
    let want = json_lines(&text);
    assert_eq!(got.len(), want.len(), "{name}: rows");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_close(g, w, tol, &format!("{name}:{}", i + 1));
    }
}

#[test]
fn model_json_of_the_paper_box() {
    let out = epicycle(&[
        "model",
        "--ring",
        "100",
        "--sun",
        "28",
        "--planet",
        "36",
        "--planets",
        "4",
        "--input-rpm",
        "913",
        "--format",
        "json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_str(&stdout(&out)).unwrap();
    // The paper's kinematics, independently of the golden file.
    let k = &v["kinematics"];
    assert!((k["mesh_hz"].as_f64().unwrap() - 1521.67).abs() < 0.01);
    assert!((k["ratio"].as_f64().unwrap() - 4.571).abs() < 1e-3);
    assert!((k["sun_rel_hz"].as_f64().unwrap() - 54.35).abs() < 0.01);
    assert!((k["planet_rel_hz"].as_f64().unwrap() - 42.27).abs() < 0.01);
    for h in ["healthy", "ring", "sun", "planet"] {
        let lines = v["templates"][h].as_array().unwrap();
        assert!(!lines.is_empty(), "{h}");
        assert!(lines
            .iter()
            .all(|l| l["hz"].as_f64().is_some() && l["weight"].as_f64().is_some()));
    }
    check_golden("model_paper_913.json", &[v], 1e-9);
}

/// The bundled dataset's diagnosis as a whole: a regression guard against the golden file,
/// which records what one run gave (regenerated when the alarms began to be learnt from the
/// baseline, which located `sun:small` and `planet:small`).
#[test]
fn diagnosis_of_the_bundled_paper_box_dataset_is_unchanged() {
    let mut rows = paper_box_rows();
    for r in &mut rows {
        // The path depends on the checkout.
        r["file"] = Value::String("datasets/paper-box/fleet.h5".into());
    }
    // Every fault is located, the small ones (depth 0.05) too against the alarms learnt from
    // the baseline's 4 records (issue #11); no false alarm.
    for r in &rows {
        let label = r["label"].as_str().unwrap();
        let truth = label.split(':').next().unwrap();
        assert_eq!(r["location"], truth, "{r}");
        assert_eq!(r["alarm_from"], "baseline", "{r}");
    }
    check_golden("paper_box.jsonl", &rows, 1e-4);
}

/// Independently of the golden file: each small fault raises its own hypothesis's score (the
/// ALR or the envelope witness) above that score in every healthy record, even where it stays
/// under the alarm level.
#[test]
fn small_faults_of_the_paper_box_score_above_every_healthy_record() {
    let rows = paper_box_rows();
    let healthy: Vec<&Value> = rows.iter().filter(|r| r["label"] == "healthy").collect();
    assert!(healthy.len() >= 2, "{} healthy records", healthy.len());
    let highest_healthy = |witness: &str, fault: &str| -> f64 {
        healthy
            .iter()
            .map(|r| r[witness][fault].as_f64().unwrap())
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let mut small = 0;
    for fault in ["ring", "sun", "planet"] {
        for r in rows
            .iter()
            .filter(|r| r["label"] == format!("{fault}:small").as_str())
        {
            small += 1;
            let above: Vec<&str> = ["alr", "envelope"]
                .into_iter()
                .filter(|w| r[w][fault].as_f64().unwrap() > highest_healthy(w, fault))
                .collect();
            assert!(
                !above.is_empty(),
                "{fault}:small scores no higher than a healthy record: alr {} (healthy up to \
                 {}), envelope {} (healthy up to {})",
                r["alr"][fault],
                highest_healthy("alr", fault),
                r["envelope"][fault],
                highest_healthy("envelope", fault)
            );
        }
    }
    assert_eq!(small, 3, "one small fault per location");
}

/// `diagnose` of the bundled dataset, as JSON rows.
fn paper_box_rows() -> Vec<Value> {
    let (fleet, baseline) = paper_box();
    let out = diagnose_paths(&fleet, &baseline, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), 11);
    rows
}
