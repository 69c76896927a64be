//! MATLAB v7.3 `.mat` inputs: HDF5 with a 512-byte user block, variables at the root, a
//! MATLAB n_records × n_samples matrix stored as HDF5 [n_samples, n_records].

use crate::common;

use common::*;
use hdf5::types::FixedAscii;
use hdf5::File;
use ndarray::Array2;
use std::path::Path;

/// A MATLAB variable: a dataset at the root, tagged with its MATLAB class.
fn mat_variable<T: hdf5::H5Type>(f: &File, name: &str, data: &Array2<T>, class: &str) {
    let d = f
        .new_dataset_builder()
        .with_data(data)
        .create(name)
        .unwrap();
    let class = FixedAscii::<16>::from_ascii(class).unwrap();
    let a = d
        .new_attr::<FixedAscii<16>>()
        .shape(())
        .create("MATLAB_class");
    a.unwrap().write_scalar(&class).unwrap();
}

/// Writes `mat` from the archive `h5` as MATLAB v7.3 would (it writes with the HDF5 library,
/// as this does): `vib` (records × samples, double), `rpm` (records × 1), `fs` (1 × 1), `name`
/// (a char array), each HDF5 dataset with its dimensions reversed, MATLAB being column-major;
/// MATLAB's text header in a 512-byte user block.
fn write_mat(h5: &Path, mat: &Path) {
    let (sig, fs, rpm) = {
        let f = File::open(h5).unwrap();
        let s = f.dataset("records/signal").unwrap();
        let sig: Array2<f32> = s.read_2d().unwrap();
        let fs: f64 = s.attr("sample_rate_hz").unwrap().read_scalar().unwrap();
        let rpm: Vec<f64> = f.dataset("records/input_rpm").unwrap().read_raw().unwrap();
        (sig, fs, rpm)
    };
    {
        let f = File::with_options()
            .with_fcpl(|p| p.userblock(512))
            .create(mat)
            .unwrap();
        let vib = Array2::from_shape_fn((sig.ncols(), sig.nrows()), |(k, r)| sig[[r, k]] as f64);
        mat_variable(&f, "vib", &vib, "double");
        let rpm = Array2::from_shape_vec((rpm.len(), 1), rpm).unwrap();
        mat_variable(&f, "rpm", &rpm, "double");
        mat_variable(&f, "fs", &Array2::from_elem((1, 1), fs), "double");
        let chars: Vec<u16> = "turbine 7".encode_utf16().collect();
        let chars = Array2::from_shape_vec((chars.len(), 1), chars).unwrap();
        mat_variable(&f, "name", &chars, "char");
    }
    let header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Sat Dec 12 12:00:00 2026 \
                   HDF5 schema 1.00 .";
    let mut block = header.to_vec();
    block.resize(116, b' ');
    block.extend_from_slice(&[0; 8]);
    block.extend_from_slice(b"\x00\x02IM");
    let mut bytes = std::fs::read(mat).unwrap();
    bytes[..block.len()].copy_from_slice(&block);
    std::fs::write(mat, bytes).unwrap();
}

#[test]
fn mat_files_are_read_by_variable_name() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.6], 1, 3);
    let (base, test, truth) = write_fleet(dir.path(), &config);
    let mat = dir.path().join("fleet.mat");
    write_mat(&test, &mat);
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
    // A sample-rate variable that is not there is named, not "no sample rate".
    let mut extra = vec!["--mat-variable", "vib", "--mat-rpm-variable", "rpm"];
    extra.extend(["--mat-fs-variable", "Fs"]);
    extra.extend(gear);
    let out = diagnose_paths(&mat, &base, &extra);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("`/Fs`, named to hold the sample rate, is missing"),
        "{err}"
    );
}

#[test]
fn inspect_shows_what_it_would_read_from_a_mat_file() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[], 1, 4);
    let (_, test, truth) = write_fleet(dir.path(), &config);
    let mat = dir.path().join("fleet.mat");
    write_mat(&test, &mat);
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
