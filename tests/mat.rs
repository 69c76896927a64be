//! MATLAB v7.3 `.mat` inputs: HDF5 with a 512-byte user block, variables at the root, a
//! MATLAB n_records × n_samples matrix stored as HDF5 [n_samples, n_records].

mod common;

use common::*;
use std::path::Path;

/// Writes `dir/fleet.mat` from `fleet.h5` as MATLAB v7.3 would: `vib` (records × samples,
/// double), `rpm` (1 × records), `fs` (1 × 1), `name` (a char array).
fn write_mat(py: &str, h5: &Path, mat: &Path) {
    let script = format!(
        r#"
import h5py, numpy as np
with h5py.File({h5:?}, "r") as f:
    sig = f["records/signal"][()].astype(np.float64)
    fs = float(f["records/signal"].attrs["sample_rate_hz"])
    rpm = f["records/input_rpm"][()]
def var(f, name, data, cls):
    d = f.create_dataset(name, data=data)
    d.attrs["MATLAB_class"] = np.bytes_(cls)
with h5py.File({mat:?}, "w", userblock_size=512) as f:
    var(f, "vib", sig.T, "double")          # MATLAB stores column-major: dims reversed
    var(f, "rpm", rpm.reshape(-1, 1), "double")
    var(f, "fs", np.array([[fs]]), "double")
    var(f, "name", np.frombuffer("turbine 7".encode("utf-16-le"), dtype=np.uint16).reshape(-1, 1), "char")
header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Sat Dec 12 12:00:00 2026 HDF5 schema 1.00 ."
with open({mat:?}, "r+b") as f:
    f.write(header.ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM")
"#
    );
    run_python(py, &script);
}

#[test]
fn mat_files_are_read_by_variable_name() {
    let Some(py) = h5py() else { return };
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.6], 1, 3);
    let (base, test, truth) = write_fleet(dir.path(), &config);
    let mat = dir.path().join("fleet.mat");
    write_mat(py, &test, &mat);
    let gear = PAPER_GEAR;

    let h5_rows = json_lines(&stdout(&diagnose_paths(&test, &base, &[])));
    assert_eq!(h5_rows.len(), truth.len());
    let mut extra = vec!["--mat-variable", "vib", "--mat-rpm-variable", "rpm"];
    extra.extend(["--mat-fs-variable", "fs"]);
    extra.extend(gear);
    let out = diagnose_paths(&mat, &base, &extra);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), truth.len());
    for (m, h) in rows.iter().zip(&h5_rows) {
        assert_eq!(m["alr"], h["alr"]);
        assert_eq!(m["input_rpm"], h["input_rpm"]);
    }

    // The brief's form: speed and rate on the command line.
    let mut extra = vec!["--mat-variable", "vib", "--sample-rate", "12000"];
    extra.extend(["--input-rpm", "913"]);
    extra.extend(gear);
    let out = diagnose_paths(&mat, &base, &extra);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), truth.len());
    assert_eq!(
        rows.last().unwrap()["location"],
        h5_rows.last().unwrap()["location"]
    );

    // A char variable, and no variable named at all.
    let mut extra = vec!["--mat-variable", "name", "--input-rpm", "913"];
    extra.extend(gear);
    let out = diagnose_paths(&mat, &base, &extra);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("MATLAB variable `name` is of class char"),
        "{err}"
    );
    let out = diagnose_paths(&mat, &base, &gear);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("a MATLAB v7.3 file: name the records' variable with --mat-variable")
            && err.contains(&format!("vib ({}×65536)", truth.len())),
        "{err}"
    );
}

#[test]
fn inspect_shows_what_it_would_read_from_a_mat_file() {
    let Some(py) = h5py() else { return };
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[], 1, 4);
    let (_, test, truth) = write_fleet(dir.path(), &config);
    let mat = dir.path().join("fleet.mat");
    write_mat(py, &test, &mat);
    let n = truth.len();
    let m = mat.to_str().unwrap();
    let out = epicycle(&["inspect", m]);
    let text = stdout(&out);
    assert!(text.contains("a MATLAB v7.3 file"), "{text}");
    assert!(
        text.contains(&format!("vib                          double {n}×65536")),
        "{text}"
    );
    assert!(
        text.contains("name the records' variable with --mat-variable"),
        "{text}"
    );
    let mut args = vec![
        "inspect",
        m,
        "--mat-variable",
        "vib",
        "--mat-fs-variable",
        "fs",
    ];
    args.extend(["--mat-rpm-variable", "rpm", "--ring", "100", "--sun", "28"]);
    args.extend(["--planet", "36", "--planets", "4"]);
    let out = epicycle(&args);
    let text = stdout(&out);
    assert!(out.status.success(), "{text}{}", stderr(&out));
    assert!(text.contains("records read from variable `vib`"), "{text}");
    assert!(
        text.contains(&format!("{n} records × 65536 samples at 12000 Hz")),
        "{text}"
    );
}
