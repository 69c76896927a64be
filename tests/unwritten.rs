//! Datasets that claim more than the file stores: one `diagnose` run over a directory that
//! mixes them with good archives. Records whose chunks were never written are error rows that
//! are not read, a dataset that stores nothing or claims the impossible is one file error, and
//! compressed and contiguous datasets (which legitimately store less, or keep no chunks) are
//! diagnosed like any other. The worker reader answers as the in-process one does.

use crate::common;

use common::*;
use epicycle::fleet::archive::{ArchiveReader, Layout};
use hdf5::File;
use ndarray::{s, ArrayView2};
use serde_json::Value;
use std::path::Path;

const NEVER: &str = "never written (the file stores no data for this record)";

/// How a fixture's signal is stored.
enum Storage {
    /// Chunked by (records, samples) per chunk; the records written, or all.
    Chunked((usize, usize), Option<Vec<usize>>),
    Gzip,
    Contiguous,
}

/// Writes an archive of the paper's gearbox whose signal claims `shape` and stores `signals`
/// as `storage` says (rows beyond `signals` are never written), at sample rate `fs` and the
/// speeds `rpm`.
fn write_fixture(
    path: &Path,
    shape: (usize, usize),
    (fs, rpm): (f64, &[f64]),
    signals: &[Vec<f32>],
    storage: Storage,
) {
    let file = File::create(path).unwrap();
    let gearbox = file.create_group("gearbox").unwrap();
    for (name, v) in [
        ("ring_teeth", 100i64),
        ("sun_teeth", 28),
        ("planet_teeth", 36),
        ("planets", 4),
    ] {
        gearbox
            .new_attr::<i64>()
            .create(name)
            .unwrap()
            .write_scalar(&v)
            .unwrap();
    }
    let records = file.create_group("records").unwrap();
    let builder = records.new_dataset::<f32>();
    let (builder, written) = match storage {
        Storage::Chunked(chunk, written) => (builder.chunk(chunk), written),
        Storage::Gzip => (builder.chunk((1, shape.1)).deflate(6), None),
        Storage::Contiguous => (builder.no_chunk(), None),
    };
    let signal = builder.shape(shape).create("signal").unwrap();
    signal
        .new_attr::<f64>()
        .create("sample_rate_hz")
        .unwrap()
        .write_scalar(&fs)
        .unwrap();
    let rows: Vec<usize> = written.unwrap_or_else(|| (0..signals.len()).collect());
    for r in rows {
        let row = ArrayView2::from_shape((1, shape.1), &signals[r]).unwrap();
        signal.write_slice(row, s![r..r + 1, ..]).unwrap();
    }
    // Speeds beyond those given are the fill value: a few bytes for any number of records.
    let speeds = records
        .new_dataset::<f64>()
        .chunk(shape.0.clamp(1, 1 << 16))
        .fill_value(rpm[0])
        .shape(shape.0)
        .create("input_rpm")
        .unwrap();
    let given = rpm.len().min(shape.0);
    speeds.write_slice(&rpm[..given], s![..given]).unwrap();
}

fn error_of(row: &Value) -> &str {
    row["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no error: {row}"))
}

#[test]
fn datasets_that_claim_more_than_they_store_cost_one_error_each_and_stall_nothing() {
    let root = tempfile::tempdir().unwrap();
    let inputs = root.path().join("inputs");
    std::fs::create_dir(&inputs).unwrap();
    let (base, good, truth) = write_fleet(root.path(), &fleet_config(&[0.6], 1, 17));
    std::fs::copy(&good, inputs.join("z_good.h5")).unwrap();
    let reader = ArchiveReader::open(&good, &Layout::default()).unwrap();
    let fs = reader.sample_rate_hz().unwrap().unwrap();
    let rpm = reader.input_rpm().unwrap().to_vec();
    let rate = (fs, &rpm[..]);
    let m = reader.n_samples();
    let n = truth.len();
    assert!(n >= 6, "{n}");
    let signals = reader.read_records(0, n).unwrap();

    // 10^6 records × 10^7 samples (40 TB) of which no chunk was written: a few kB on disk.
    write_fixture(
        &inputs.join("huge_unwritten.h5"),
        (1_000_000, 10_000_000),
        rate,
        &[],
        Storage::Chunked((1, 1 << 16), Some(vec![])),
    );
    assert!(
        std::fs::metadata(inputs.join("huge_unwritten.h5"))
            .unwrap()
            .len()
            < 1 << 20
    );
    // Within every limit, but nothing stored.
    write_fixture(
        &inputs.join("never_written.h5"),
        (1000, m),
        rate,
        &[],
        Storage::Chunked((1, m), Some(vec![])),
    );
    // Every other record written; record 1 has one of its 4 chunks written.
    let even: Vec<usize> = (0..n).step_by(2).collect();
    write_fixture(
        &inputs.join("half_written.h5"),
        (n, m),
        rate,
        &signals,
        Storage::Chunked((1, m), Some(even.clone())),
    );
    write_fixture(
        &inputs.join("part_written.h5"),
        (n, m),
        rate,
        &signals,
        Storage::Chunked((1, m / 4), Some(vec![0])),
    );
    {
        let f = File::open_rw(inputs.join("part_written.h5")).unwrap();
        let sig = f.dataset("records/signal").unwrap();
        let part = ArrayView2::from_shape((1, m / 4), &signals[1][..m / 4]).unwrap();
        sig.write_slice(part, s![1..2, ..m / 4]).unwrap();
    }
    // 40 records of which only the first is stored: the stderr lines collapse.
    write_fixture(
        &inputs.join("sparse.h5"),
        (40, m),
        rate,
        &signals,
        Storage::Chunked((1, m), Some(vec![0])),
    );
    write_fixture(
        &inputs.join("gzip.h5"),
        (n, m),
        rate,
        &signals,
        Storage::Gzip,
    );
    write_fixture(
        &inputs.join("contiguous.h5"),
        (n, m),
        rate,
        &signals,
        Storage::Contiguous,
    );
    let gz = std::fs::metadata(inputs.join("gzip.h5")).unwrap().len();
    assert!(
        gz < (n * m * 4) as u64,
        "gzip stores less than it holds: {gz}"
    );

    let half = ArchiveReader::open(&inputs.join("half_written.h5"), &Layout::default()).unwrap();
    assert!(!half.fully_stored());
    assert_eq!(half.unwritten(0, 3).unwrap(), [(1, NEVER.to_string())]);

    let runs = failing_runs_with_both_readers(&inputs, &base);
    for (err, rows) in &runs {
        let good = rows_of_file(rows, "z_good.h5");
        assert_eq!(good.len(), n, "the archive after the bad ones is diagnosed");
        assert!(good.iter().all(|r| r["error"].is_null()), "{good:?}");

        // One file error each, naming both sizes.
        let huge = rows_of_file(rows, "huge_unwritten.h5");
        assert_eq!(huge.len(), 1, "{huge:?}");
        assert!(huge[0]["record"].is_null());
        let e = error_of(huge[0]);
        assert!(
            e.contains("claims 10000000 samples per record × 1000000 records of 4 bytes (40 TB)")
                && e.contains("more than the 1 TB"),
            "{e}"
        );
        let never = rows_of_file(rows, "never_written.h5");
        assert_eq!(never.len(), 1, "{never:?}");
        let e = error_of(never[0]);
        assert!(
            e.contains("was never written")
                && e.contains(&format!("1000 records × {m} samples"))
                && e.contains("the file stores 0 bytes"),
            "{e}"
        );

        // Unwritten records are error rows; the written ones are diagnosed as the good file's.
        for (name, stored) in [("gzip.h5", n), ("contiguous.h5", n), ("half_written.h5", 0)] {
            let got = rows_of_file(rows, name);
            assert_eq!(got.len(), n, "{name}");
            for (k, r) in got.iter().enumerate() {
                assert_eq!(r["record"], k);
                if stored == n || k % 2 == 0 {
                    assert!(r["error"].is_null(), "{name} {k}: {r}");
                    assert_eq!(r["alr"], good[k]["alr"], "{name} record {k}");
                } else {
                    assert!(
                        error_of(r).ends_with(&format!("record {k}: {NEVER}")),
                        "{r}"
                    );
                }
            }
        }
        let part = rows_of_file(rows, "part_written.h5");
        assert_eq!(part.len(), n);
        assert_eq!(part[0]["alr"], good[0]["alr"]);
        assert!(
            error_of(part[1]).contains(
                "record 1: partly never written (the file stores 1 of the 4 chunks that hold \
                 this record)"
            ),
            "{}",
            part[1]
        );
        assert!(part[2..].iter().all(|r| error_of(r).ends_with(NEVER)));

        // The report keeps every row; stderr shows five and counts the rest.
        let sparse = rows_of_file(rows, "sparse.h5");
        assert_eq!(sparse.len(), 40);
        assert_eq!(sparse[0]["alr"], good[0]["alr"]);
        assert!(sparse[1..].iter().all(|r| error_of(r).ends_with(NEVER)));
        let lines: Vec<&str> = err
            .lines()
            .filter(|l| l.starts_with("epicycle: error:") && l.contains("/sparse.h5"))
            .collect();
        assert_eq!(lines.len(), 6, "{lines:#?}");
        assert!(lines[..5].iter().all(|l| l.ends_with(NEVER)), "{lines:#?}");
        assert!(
            lines[5].ends_with(&format!("sparse.h5: … and 34 more records: {NEVER}")),
            "{}",
            lines[5]
        );
    }
    assert_eq!(
        runs[0].1, runs[1].1,
        "the worker answers as the in-process reader"
    );
}
