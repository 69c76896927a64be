//! Storage layouts the HDF5 library reads without an error but not as stored (sweep 21,
//! ingest findings 1 and 2), end to end through `diagnose`, in the reader worker and
//! in-process: an unfiltered chunk stored short, and a virtual dataset whose source file is
//! missing. Only the records they hold fail, naming why; the others are diagnosed as before.

use crate::common;

use common::*;
use hdf5::File;
use ndarray::{s, Array2};
use std::path::Path;

/// The two tests one at a time. Side by side, a `diagnose` one of them starts inherits the
/// file descriptors the other's thread holds open through HDF5 (the C library opens files
/// without O_CLOEXEC), and with them their locks: in about one run in six a source file of
/// the virtual dataset stayed locked, and the worker read its half of a record as fill values
/// (now refused: a source that cannot be opened fails its records), or the fleet could not be
/// opened for writing. 24 runs from the command line, under load, never showed it.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Opens `path` for writing once the reader workers of a `diagnose` just run have let it go:
/// a worker notices its parent's end a moment later, and HDF5's file lock refuses the file
/// until then.
fn open_rw(path: &Path) -> File {
    let mut tries = 0;
    loop {
        match File::open_rw(path) {
            Ok(f) => return f,
            Err(e) if tries < 50 && e.to_string().contains("unable to lock file") => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            Err(e) => panic!("{}: {e}", path.display()),
        }
    }
}

/// Rewrites `/records/signal` of `path` in chunks of one record, each stored as the bytes
/// `stored` gives for record r and its whole bytes.
fn rewrite_in_chunks(path: &Path, stored: impl Fn(usize, &[u8]) -> Vec<u8>) {
    let f = open_rw(path);
    let g = f.group("records").unwrap();
    let old = g.dataset("signal").unwrap();
    let values: Array2<f32> = old.read_2d().unwrap();
    let rate: f64 = old.attr("sample_rate_hz").unwrap().read_scalar().unwrap();
    drop(old);
    g.unlink("signal").unwrap();
    let (n, m) = values.dim();
    let sig = g
        .new_dataset::<f32>()
        .chunk((1, m))
        .shape((n, m))
        .create("signal")
        .unwrap();
    sig.new_attr::<f64>()
        .shape(())
        .create("sample_rate_hz")
        .unwrap()
        .write_scalar(&rate)
        .unwrap();
    for r in 0..n {
        let row = values.slice(s![r, ..]).to_vec();
        let bytes = stored(r, bytemuck::cast_slice(&row));
        let offset = [r as u64, 0];
        // SAFETY: a live dataset id, a 2-D chunk origin, `bytes` as the chunk's stored bytes.
        let rc = hdf5::sync::sync(|| unsafe {
            hdf5_sys::h5d::H5Dwrite_chunk(
                sig.id(),
                hdf5_sys::h5p::H5P_DEFAULT,
                0,
                offset.as_ptr(),
                bytes.len(),
                bytes.as_ptr().cast(),
            )
        });
        assert!(rc >= 0);
    }
}

/// The rows of `diagnose` on `test` against `base`, with each reader; they must agree.
fn rows_with_both_readers(test: &Path, base: &Path) -> Vec<serde_json::Value> {
    let mut runs = Vec::new();
    for extra in [&[][..], &["--in-process"][..]] {
        let out = diagnose_paths(test, base, extra);
        let err = stderr(&out);
        assert!(
            !err.contains("HDF5-DIAG") && !err.contains("crashed"),
            "{err}"
        );
        runs.push(json_lines(&stdout(&out)));
    }
    assert_eq!(
        runs[0], runs[1],
        "the worker and the in-process reader differ"
    );
    runs.pop().unwrap()
}

#[test]
fn a_record_in_a_chunk_stored_short_fails_alone_and_says_why() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.6], 1, 31);
    let (base, test, _) = write_fleet(root.path(), &config);
    let whole = rows_with_both_readers(&test, &base);
    let n = whole.len();
    assert!(n >= 4, "{n}");
    // Record 1, and the last record (where the library crashed), stored with half their bytes.
    let short = [1, n - 1];
    rewrite_in_chunks(&test, |r, bytes| match short.contains(&r) {
        true => bytes[..bytes.len() / 2].to_vec(),
        false => bytes.to_vec(),
    });
    let rows = rows_with_both_readers(&test, &base);
    assert_eq!(rows.len(), n);
    let record_bytes = (1 << 16) * 4;
    for (k, (row, before)) in rows.iter().zip(&whole).enumerate() {
        if short.contains(&k) {
            let e = row["error"].as_str().unwrap_or_else(|| panic!("{row}"));
            let want = format!(
                "record {k}: chunk at row {k} stores {} of {record_bytes} bytes",
                record_bytes / 2
            );
            assert!(e.contains(&want), "{e}");
        } else {
            assert_eq!(row, before, "record {k}");
        }
    }
}

#[test]
fn records_whose_virtual_source_file_is_missing_fail_naming_the_file() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.6], 1, 32);
    let (base, test, _) = write_fleet(root.path(), &config);
    let whole = rows_with_both_readers(&test, &base);
    let n = whole.len();
    // Each record's halves from two source files, as the sweep's VDS had them.
    let (values, rate, rpm) = {
        let f = File::open(&test).unwrap();
        let s = f.dataset("records/signal").unwrap();
        let values: Array2<f32> = s.read_2d().unwrap();
        let rate: f64 = s.attr("sample_rate_hz").unwrap().read_scalar().unwrap();
        let rpm: Vec<f64> = f.dataset("records/input_rpm").unwrap().read_raw().unwrap();
        (values, rate, rpm)
    };
    let (_, m) = values.dim();
    let half = m / 2;
    for r in 0..n {
        for (h, cols) in [(0, 0..half), (1, half..m)] {
            let f = File::create(root.path().join(format!("src-{r}-{h}.h5"))).unwrap();
            f.new_dataset_builder()
                .with_data(&values.slice(s![r..r + 1, cols]).to_owned())
                .create("part")
                .unwrap();
        }
    }
    let vds = root.path().join("vds.h5");
    {
        let f = open_rw(&test);
        let g = f.group("records").unwrap();
        g.unlink("signal").unwrap();
        let mut b = g.new_dataset::<f32>().shape((n, m));
        for r in 0..n {
            for (h, cols) in [(0, 0..half), (1, half..m)] {
                b = b.virtual_map(
                    format!("src-{r}-{h}.h5"),
                    "part",
                    (1, half),
                    (.., ..),
                    (n, m),
                    (r..r + 1, cols),
                );
            }
        }
        let sig = b.create("signal").unwrap();
        sig.new_attr::<f64>()
            .shape(())
            .create("sample_rate_hz")
            .unwrap()
            .write_scalar(&rate)
            .unwrap();
        assert_eq!(rpm.len(), n);
    }
    std::fs::rename(&test, &vds).unwrap();
    assert_eq!(rows_with_both_readers(&vds, &base).len(), n);
    std::fs::remove_file(root.path().join("src-1-1.h5")).unwrap();
    let rows = rows_with_both_readers(&vds, &base);
    for (k, row) in rows.iter().enumerate() {
        if k == 1 {
            let e = row["error"].as_str().unwrap_or_else(|| panic!("{row}"));
            assert!(
                e.contains("record 1") && e.contains("source file `src-1-1.h5`"),
                "{e}"
            );
        } else {
            assert!(row["error"].is_null(), "{row}");
            assert_eq!(row["alr"], whole[k]["alr"], "record {k}");
        }
    }
    // `inspect` names the missing source too.
    let out = epicycle(&["inspect", vds.to_str().unwrap()]);
    let text = stdout(&out);
    assert!(
        text.contains("source file `src-1-1.h5` (row 1) is missing"),
        "{text}"
    );
}
