//! The bad-file corpus: one `diagnose` run over a directory that mixes good archives with every
//! kind of bad one. Each bad file (or record) gets a clear error row and a line on stderr, the
//! good records are all diagnosed, nothing crashes, and the exit code is 2.

use crate::common;

use common::*;
use hdf5::types::VarLenUnicode;
use hdf5::{Dataset, File, Group};
use ndarray::{s, Array2, Axis};
use serde_json::Value;
use std::path::Path;

/// Name, what the file's error must say.
const BAD: &[(&str, &str)] = &[
    ("truncated.h5", "truncated"),
    ("zero_header.h5", "cannot be opened as HDF5"),
    ("not_hdf5.h5", "cannot be opened as HDF5"),
    (
        "strings.h5",
        "`/records/signal` holds strings, expected floats",
    ),
    ("rank3.h5", "`/records/signal` has rank 3, expected 2"),
    ("rank1.h5", "`/records/signal` has rank 1, expected 2"),
    ("zero_records.h5", "`/records/signal` holds no records"),
    (
        "zero_samples.h5",
        "`/records/signal` has no samples per record",
    ),
    ("huge_samples.h5", "claims 1000000000000 samples"),
    ("huge_records.h5", "claims 1000000000000 records"),
    (
        "no_rate.h5",
        "attribute `sample_rate_hz` of `/records/signal` is missing",
    ),
    ("no_speed.h5", "no speed: `/records/input_rpm` is missing"),
    (
        "no_sun.h5",
        "attribute `sun_teeth` of `/gearbox` is missing",
    ),
    (
        "counts.h5",
        "`/records/input_rpm` has 7 entries but `/records/signal` has 8 records",
    ),
    ("other_gearbox.h5", "baseline gearbox Na=100"),
    (
        "rpm_strings.h5",
        "`/records/input_rpm` holds strings, expected floats",
    ),
    (
        "nan_angle.h5",
        "attribute `planet_angles_deg` of `/gearbox` holds NaN at index 1, expected finite",
    ),
];

/// The paper's gear set as `/gearbox` attributes (None: left out).
const PAPER_TEETH: [Option<i64>; 4] = [Some(100), Some(28), Some(36), Some(4)];

/// What a corpus file has besides its signal.
struct Extras {
    /// `ring_teeth`, `sun_teeth`, `planet_teeth`, `planets`; None leaves the group out.
    gearbox: Option<[Option<i64>; 4]>,
    rate: Option<f64>,
    /// `/records/input_rpm` at this speed, one per record (or this many).
    speed: Option<(f64, Option<usize>)>,
}

/// Writes `dir/name` with the hdf5 crate: `signal` makes `/records/signal`, `extras` the rest.
fn new_file(
    dir: &Path,
    name: &str,
    extras: &Extras,
    signal: impl FnOnce(&Group) -> hdf5::Result<Dataset>,
) {
    let f = File::create(dir.join(name)).unwrap();
    if let Some(teeth) = extras.gearbox {
        let g = f.create_group("gearbox").unwrap();
        let names = ["ring_teeth", "sun_teeth", "planet_teeth", "planets"];
        for (attr, value) in names.iter().zip(teeth) {
            if let Some(v) = value {
                let a = g.new_attr::<i64>().shape(()).create(*attr).unwrap();
                a.write_scalar(&v).unwrap();
            }
        }
    }
    let rec = f.create_group("records").unwrap();
    let s = signal(&rec).unwrap();
    if let Some(rate) = extras.rate {
        let a = s
            .new_attr::<f64>()
            .shape(())
            .create("sample_rate_hz")
            .unwrap();
        a.write_scalar(&rate).unwrap();
    }
    if let Some((rpm, n_rpm)) = extras.speed {
        let n = n_rpm.unwrap_or(s.shape().first().copied().unwrap_or(0));
        rec.new_dataset_builder()
            .with_data(&vec![rpm; n])
            .create("input_rpm")
            .unwrap();
    }
}

/// Writes the bad files (and the good variants) from `good.h5` in `dir`, as a user's
/// script might: with the HDF5 library, no h5py needed.
fn write_corpus(dir: &Path) {
    let good = dir.join("good.h5");
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(dir.join("truncated.h5"), &bytes[..bytes.len() * 2 / 3]).unwrap();
    let mut zeroed = bytes.clone();
    zeroed[..512].fill(0);
    std::fs::write(dir.join("zero_header.h5"), zeroed).unwrap();
    std::fs::write(
        dir.join("not_hdf5.h5"),
        b"record,sample\n0,0.25\n1,0.5\n".repeat(50),
    )
    .unwrap();

    let (sig, fs, rpm) = {
        let f = File::open(&good).unwrap();
        let s = f.dataset("records/signal").unwrap();
        let sig: Array2<f32> = s.read_2d().unwrap();
        let fs: f64 = s.attr("sample_rate_hz").unwrap().read_scalar().unwrap();
        let rpm: Vec<f64> = f.dataset("records/input_rpm").unwrap().read_raw().unwrap();
        (sig, fs, rpm[0])
    };
    let m = sig.ncols();
    let full = Extras {
        gearbox: Some(PAPER_TEETH),
        rate: Some(fs),
        speed: Some((rpm, None)),
    };
    let two = sig.slice(s![..2, ..]).to_owned();
    let of = |arr: Array2<f32>| {
        move |g: &Group| g.new_dataset_builder().with_data(&arr).create("signal")
    };

    // Good variants: NaN and Inf records inside a good file; integer ADC counts.
    std::fs::copy(&good, dir.join("nan_inside.h5")).unwrap();
    {
        let f = File::open_rw(dir.join("nan_inside.h5")).unwrap();
        let s = f.dataset("records/signal").unwrap();
        let mut v = sig.clone();
        v[[2, 100]] = f32::NAN;
        v[[4, 5000]] = f32::INFINITY;
        s.write(&v).unwrap();
    }
    let scale = 20_000.0 / sig.iter().fold(0.0f32, |a, x| a.max(x.abs()));
    let counts = sig.mapv(|x| (x * scale).round() as i16);
    new_file(dir, "adc_counts.h5", &full, |g| {
        g.new_dataset_builder().with_data(&counts).create("signal")
    });

    // Bad files.
    new_file(dir, "strings.h5", &full, |g| {
        let v: Vec<VarLenUnicode> = ["a", "b", "c", "d"]
            .iter()
            .map(|s| s.parse().unwrap())
            .collect();
        let arr = Array2::from_shape_vec((2, 2), v).unwrap();
        g.new_dataset_builder().with_data(&arr).create("signal")
    });
    let rank3 = two.clone().into_shape_with_order((2, 2, m / 2)).unwrap();
    new_file(dir, "rank3.h5", &full, |g| {
        g.new_dataset_builder().with_data(&rank3).create("signal")
    });
    let rank1 = sig.row(0).to_owned();
    new_file(dir, "rank1.h5", &full, |g| {
        g.new_dataset_builder().with_data(&rank1).create("signal")
    });
    new_file(dir, "zero_records.h5", &full, of(Array2::zeros((0, m))));
    new_file(dir, "zero_samples.h5", &full, of(Array2::zeros((4, 0))));
    // Chunked datasets claiming absurd sizes, never written (no disk used).
    let claimed = |shape: (usize, usize)| {
        move |g: &Group| {
            g.new_dataset::<f32>()
                .chunk((1, shape.1.min(1 << 16)))
                .shape(shape)
                .create("signal")
        }
    };
    new_file(
        dir,
        "huge_samples.h5",
        &full,
        claimed((2, 1_000_000_000_000)),
    );
    let no_speed = Extras {
        speed: None,
        ..full
    };
    new_file(
        dir,
        "huge_records.h5",
        &no_speed,
        claimed((1_000_000_000_000, 1024)),
    );
    let no_rate = Extras { rate: None, ..full };
    new_file(dir, "no_rate.h5", &no_rate, of(two.clone()));
    new_file(dir, "no_speed.h5", &no_speed, of(two.clone()));
    let mut teeth = PAPER_TEETH;
    teeth[1] = None;
    let no_sun = Extras {
        gearbox: Some(teeth),
        ..full
    };
    new_file(dir, "no_sun.h5", &no_sun, of(two.clone()));
    let eight = ndarray::concatenate![Axis(0), sig.view(), sig.slice(s![..1, ..])]
        .slice(s![..8, ..])
        .to_owned();
    let seven_speeds = Extras {
        speed: Some((rpm, Some(7))),
        ..full
    };
    new_file(dir, "counts.h5", &seven_speeds, of(eight));
    let other = Extras {
        gearbox: Some([Some(101), Some(29), Some(36), Some(5)]),
        ..full
    };
    new_file(dir, "other_gearbox.h5", &other, of(two.clone()));
    new_file(dir, "rpm_strings.h5", &no_speed, |g| {
        let speeds: Vec<VarLenUnicode> =
            ["913", "913"].iter().map(|s| s.parse().unwrap()).collect();
        g.new_dataset_builder()
            .with_data(&speeds)
            .create("input_rpm")?;
        of(two.clone())(g)
    });
    // A planet angle of NaN: the reading worker once failed on it with "bad metadata".
    new_file(dir, "nan_angle.h5", &full, of(two.clone()));
    {
        let f = File::open_rw(dir.join("nan_angle.h5")).unwrap();
        let angles = [0.0, f64::NAN, 180.0, 270.0];
        let g = f.group("gearbox").unwrap();
        let a = g
            .new_attr::<f64>()
            .shape(4)
            .create("planet_angles_deg")
            .unwrap();
        a.write(&angles).unwrap();
    }
}

fn rows_of<'a>(rows: &'a [Value], name: &str) -> Vec<&'a Value> {
    rows.iter()
        .filter(|r| r["file"].as_str().unwrap().ends_with(&format!("/{name}")))
        .collect()
}

#[test]
fn a_directory_of_good_and_bad_files_gives_complete_rows_and_one_error_per_bad_file() {
    let root = tempfile::tempdir().unwrap();
    let inputs = root.path().join("inputs");
    std::fs::create_dir(&inputs).unwrap();
    let config = fleet_config(&[0.6], 1, 11);
    let fleet = config.generate().unwrap();
    let base = root.path().join("baseline.h5");
    epicycle::simulate::synth::write_records(&base, &config, &fleet.baseline).unwrap();
    epicycle::simulate::synth::write_records(&inputs.join("good.h5"), &config, &fleet.test)
        .unwrap();
    let n = fleet.test.len();
    assert!(n >= 7, "{n}");
    write_corpus(&inputs);

    let mut reports = Vec::new();
    for extra in [&[][..], &["--in-process"][..]] {
        let out = diagnose_paths(&inputs, &base, extra);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{extra:?}\n{err}");
        let rows = json_lines(&stdout(&out));

        // Good files: every record diagnosed; the NaN/Inf records alone fail.
        let good = rows_of(&rows, "good.h5");
        assert_eq!(good.len(), n);
        assert!(good.iter().all(|r| r["error"].is_null()), "{good:?}");
        let adc = rows_of(&rows, "adc_counts.h5");
        assert_eq!(adc.len(), n);
        // Counts are a scaled copy, read whole, but in another unit than the baseline: its
        // healthy records (every line moved alike) are refused saying so (`method::level`);
        // a fault's own lines move unevenly and are still diagnosed.
        for (a, g) in adc.iter().zip(&good) {
            match a["error"].as_str() {
                Some(e) => assert!(e.contains("differ in unit or sensor gain"), "{a}"),
                None => assert!(g["location"] != "healthy", "{a}\n{g}"),
            }
        }
        assert!(adc.iter().any(|a| !a["error"].is_null()), "{adc:?}");
        let nan = rows_of(&rows, "nan_inside.h5");
        assert_eq!(nan.len(), n);
        for (k, (r, g)) in nan.iter().zip(&good).enumerate() {
            assert_eq!(r["record"], k);
            match k {
                2 => assert!(
                    r["error"]
                        .as_str()
                        .unwrap()
                        .contains("record 2: sample 100 is NaN"),
                    "{r}"
                ),
                4 => assert!(
                    r["error"]
                        .as_str()
                        .unwrap()
                        .contains("record 4: sample 5000 is inf"),
                    "{r}"
                ),
                _ => assert_eq!(r["alr"], g["alr"], "record {k}"),
            }
        }
        assert!(
            err.contains("nan_inside.h5: record 2: sample 100 is NaN"),
            "{err}"
        );

        // Bad files: exactly one error row each, naming the file and the reason, also on stderr.
        for (name, want) in BAD {
            let bad = rows_of(&rows, name);
            assert_eq!(bad.len(), 1, "{name}: {bad:?}");
            let e = bad[0]["error"]
                .as_str()
                .unwrap_or_else(|| panic!("{name}: {}", bad[0]));
            assert!(e.contains(name) && e.contains(want), "{name}: {e}");
            assert!(bad[0]["record"].is_null(), "{name}");
            let line = err
                .lines()
                .find(|l| l.contains(&format!("/{name}")))
                .unwrap_or_else(|| panic!("{name} not on stderr:\n{err}"));
            assert!(
                line.starts_with("epicycle: error:") && line.contains(want),
                "{line}"
            );
        }
        assert_eq!(rows.len(), 3 * n + BAD.len(), "no other rows");
        // No HDF5 error stacks on stderr: one line per failure, plus the summary.
        assert!(!err.contains("HDF5-DIAG"), "{err}");
        reports.push(rows);
    }
    // The worker hands over exactly what an in-process read gives.
    assert_eq!(reports[0], reports[1]);
}

/// Replaces `/records/NAME` of `path` with variable-length ASCII strings storing exactly
/// `values`, as h5py writes `string_dtype('ascii')` whatever the bytes: through the C library,
/// the crate's string types holding only valid text.
fn rewrite_strings(path: &Path, name: &str, values: &[Vec<u8>]) {
    use hdf5::types::TypeDescriptor;
    let f = File::open_rw(path).unwrap();
    let rec = f.group("records").unwrap();
    rec.unlink(name).unwrap();
    let kind = TypeDescriptor::VarLenAscii;
    let ds = rec
        .new_dataset_builder()
        .empty_as(&kind)
        .shape(values.len())
        .create(name)
        .unwrap();
    let memory = hdf5::Datatype::from_descriptor(&kind).unwrap();
    let c: Vec<std::ffi::CString> = values
        .iter()
        .map(|v| std::ffi::CString::new(v.clone()).unwrap())
        .collect();
    let pointers: Vec<*const std::ffi::c_char> = c.iter().map(|s| s.as_ptr()).collect();
    use hdf5_sys::{h5d::H5Dwrite, h5p::H5P_DEFAULT, h5s::H5S_ALL};
    // SAFETY: one pointer to a NUL-terminated string per element, alive until the call returns.
    let status = hdf5::sync::sync(|| unsafe {
        H5Dwrite(
            ds.id(),
            memory.id(),
            H5S_ALL,
            H5S_ALL,
            H5P_DEFAULT,
            pointers.as_ptr().cast(),
        )
    });
    hdf5::h5check(status).unwrap();
}

/// Ids and labels that are not UTF-8 cost nothing: every record is diagnosed, by the worker as
/// in-process, its id and label read with U+FFFD for the bad bytes, and the report is valid
/// JSON. The worker once sent such text as metadata its parent could not read, and an
/// in-process read printed heap garbage or crashed.
#[test]
fn ids_and_labels_that_are_not_utf8_are_kept_with_replacement_characters() {
    let dir = tempfile::tempdir().unwrap();
    let (fleet, base) = paper_box();
    let path = dir.path().join("bad_text.h5");
    std::fs::copy(&fleet, &path).unwrap();
    let n = File::open(&path)
        .unwrap()
        .dataset("records/signal")
        .unwrap()
        .shape()[0];
    // "é" in Latin-1: a byte that is not UTF-8.
    let ids: Vec<Vec<u8>> = (0..n)
        .map(|i| [format!("r{i}").as_bytes(), b"\xe9"].concat())
        .collect();
    rewrite_strings(&path, "id", &ids);
    rewrite_strings(&path, "label", &vec![b"\xff\xfeok".to_vec(); n]);
    let mut reports = Vec::new();
    for extra in [&[][..], &["--in-process"][..]] {
        let out = diagnose_paths(&path, &base, extra);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(0), "{extra:?}\n{err}");
        let rows = json_lines(&stdout(&out));
        assert_eq!(rows.len(), n, "{extra:?}");
        for (i, r) in rows.iter().enumerate() {
            assert!(r["error"].is_null(), "{r}");
            assert_eq!(r["id"], format!("r{i}\u{fffd}"), "{extra:?}");
            assert_eq!(r["label"], "\u{fffd}\u{fffd}ok", "{extra:?}");
        }
        reports.push(rows);
    }
    assert_eq!(reports[0], reports[1]);
}

/// `epicycle ARGS` stopped after `secs`: a run that hangs fails the test instead.
fn epicycle_within(args: &[&str], secs: u64) -> std::process::Output {
    let mut child = epicycle_command()
        .args(args)
        .env("EPICYCLE_READ_TIMEOUT_S", "60")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed().as_secs() >= secs {
            child.kill().unwrap();
            let out = child.wait_with_output().unwrap();
            panic!("{args:?} hung:\n{}", stderr(&out));
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

/// A FIFO in a folder of archives is skipped and named, with an error row; one named on the
/// command line gets its error row too. Neither is opened: opening a FIFO waits for a writer, for good.
#[cfg(unix)]
#[test]
fn fifos_are_refused_without_being_opened() {
    let dir = tempfile::tempdir().unwrap();
    let (fleet, base) = paper_box();
    let inputs = dir.path().join("inputs");
    std::fs::create_dir(&inputs).unwrap();
    std::fs::copy(&fleet, inputs.join("good.h5")).unwrap();
    let fifo = inputs.join("fifo.h5");
    let name = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: `name` is a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0);
    let (dir_arg, fifo_arg, base_arg) = (
        inputs.to_str().unwrap(),
        fifo.to_str().unwrap(),
        base.to_str().unwrap(),
    );
    for extra in [&[][..], &["--in-process"][..]] {
        let mut args = vec![
            "diagnose",
            dir_arg,
            "--baseline",
            base_arg,
            "--format",
            "json",
        ];
        args.extend_from_slice(extra);
        let out = epicycle_within(&args, 120);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{extra:?}\n{err}");
        let rows = json_lines(&stdout(&out));
        let good = rows_of_file(&rows, "good.h5");
        assert!(!good.is_empty() && good.iter().all(|r| r["error"].is_null()));
        // The skipped FIFO is one error row of its own, so the report accounts for every input.
        let fifo_rows = rows_of_file(&rows, "fifo.h5");
        assert_eq!(fifo_rows.len(), 1, "{fifo_rows:?}");
        let e = fifo_rows[0]["error"].as_str().unwrap();
        assert!(e.contains("is not a regular file (a FIFO)"), "{e}");
        assert_eq!(rows.len(), good.len() + 1);
        assert!(
            err.contains(&format!("{fifo_arg}: is not a regular file (a FIFO)")),
            "{err}"
        );

        let mut args = vec![
            "diagnose",
            fifo_arg,
            "--baseline",
            base_arg,
            "--format",
            "json",
        ];
        args.extend_from_slice(extra);
        let out = epicycle_within(&args, 120);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{extra:?}\n{err}");
        let rows = json_lines(&stdout(&out));
        assert_eq!(rows.len(), 1, "{rows:?}");
        let e = rows[0]["error"].as_str().unwrap();
        assert!(
            e.contains(fifo_arg) && e.contains("is not a regular file (a FIFO)"),
            "{e}"
        );
    }
}
