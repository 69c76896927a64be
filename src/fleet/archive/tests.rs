use super::*;
use crate::method::geometry::GearboxSpec;
use hdf5::types::{TypeDescriptor, VarLenUnicode};
use hdf5::{Group, H5Type, Location};
use ndarray::Array2;
use std::path::PathBuf;
use std::process::Command;

use crate::fleet::samples::SampleType;

/// What a unit test may lack (h5py, a font) and what then happens: the one file the
/// integration tests use too. `pub(crate)` for the other parts' test modules.
#[path = "../../../tests/common/require.rs"]
pub(crate) mod require;

const PY: &str = "/usr/bin/python3";

/// Runs a Python script with h5py; None (after [`require::missing`]) if unavailable.
fn python(script: &str) -> Option<String> {
    let ok = Path::new(PY).exists()
        && Command::new(PY)
            .args(["-c", "import h5py"])
            .output()
            .is_ok_and(|o| o.status.success());
    if !ok {
        require::missing(
            "h5py",
            "no /usr/bin/python3 that imports h5py (install python3-h5py)",
        );
        return None;
    }
    let out = Command::new(PY).args(["-c", script]).output().unwrap();
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(String::from_utf8(out.stdout).unwrap())
}

#[test]
fn epicycle_require_is_a_strict_list() {
    assert_eq!(require::names("", "gpu"), Ok(false));
    assert_eq!(require::names("gpu,h5py,fonts", "h5py"), Ok(true));
    assert_eq!(require::names(" fonts , gpu", "gpu"), Ok(true));
    assert_eq!(require::names("fonts", "gpu"), Ok(false));
    // A misspelt entry would skip silently: it is refused, naming it.
    let e = require::names("gpu,h5pi", "h5py").unwrap_err();
    assert!(e.contains("`h5pi`"), "{e}");
}

/// Writes `dir/name` with the hdf5 crate: `build` fills the new file.
fn h5_file(dir: &Path, name: &str, build: impl FnOnce(&File) -> hdf5::Result<()>) -> PathBuf {
    let path = dir.join(name);
    build(&File::create(&path).unwrap()).unwrap();
    path
}

fn scalar_attr<T: H5Type>(loc: &Location, name: &str, value: T) -> hdf5::Result<()> {
    loc.new_attr::<T>()
        .shape(())
        .create(name)?
        .write_scalar(&value)
}

fn signals(n: usize, m: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|r| {
            (0..m)
                .map(|i| (r as f64) + (i as f64 * 0.37).sin())
                .collect()
        })
        .collect()
}

fn write_sample(path: &Path, gearbox: &GearboxSpec, n: usize, m: usize) -> Vec<Vec<f64>> {
    let sig = signals(n, m);
    let rpm: Vec<f64> = (0..n).map(|i| 900.0 + i as f64).collect();
    let ids: Vec<String> = (0..n).map(|i| format!("rec-{i}")).collect();
    let labels: Vec<String> = (0..n).map(|i| format!("label é {i}")).collect();
    let attrs = [
        ("seed".to_string(), AttrValue::I64(42)),
        ("snr_db".to_string(), AttrValue::F64(-3.5)),
        ("model".to_string(), AttrValue::Str("paper".into())),
        ("faults".to_string(), AttrValue::F64s(vec![1.0, 2.0])),
    ];
    write_archive(
        path,
        &ArchiveContents {
            gearbox,
            sample_rate_hz: 10_000.0,
            signals: &sig,
            input_rpm: &rpm,
            ids: Some(&ids),
            labels: Some(&labels),
            attributes: &attrs,
        },
    )
    .unwrap();
    sig
}

fn open_err(path: &Path) -> String {
    ArchiveReader::open(path, &Layout::default())
        .unwrap_err()
        .to_string()
}

#[test]
fn round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.h5");
    let mut gb = GearboxSpec::paper_simulation();
    for angles in [None, Some(vec![0.0, 90.5, 180.0, 270.0])] {
        gb.planet_angles_deg = angles;
        let sig = write_sample(&path, &gb, 7, 50);
        let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
        assert_eq!(r.path(), path);
        assert_eq!((r.n_records(), r.n_samples()), (7, 50));
        assert_eq!(r.sample_rate_hz().unwrap(), Some(10_000.0));
        assert_eq!(r.gearbox().unwrap().as_ref(), Some(&gb));
        assert_eq!(
            r.meta(3),
            RecordMeta {
                id: Some("rec-3".into()),
                label: Some("label é 3".into()),
                input_rpm: Some(903.0),
            }
        );
        assert_eq!(r.meta(7), RecordMeta::default());
        let all = r.read_records(0, 7).unwrap();
        assert_eq!(all.len(), 7);
        for (got, want) in all.iter().zip(&sig) {
            assert_eq!(got.len(), 50);
            for (g, w) in got.iter().zip(want) {
                assert_eq!(*g, *w as f32);
            }
        }
        let tail = r.read_records(5, 4).unwrap();
        assert_eq!(tail.len(), 2);
        assert_eq!(tail[1], all[6]);
        assert!(r.read_records(7, 3).unwrap().is_empty());
        assert!(r.read_records(usize::MAX, usize::MAX).unwrap().is_empty());
    }
}

#[test]
fn write_rejects_inconsistent_contents() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.h5");
    let gb = GearboxSpec::paper_simulation();
    let sig = vec![vec![0.0; 10], vec![0.0; 9]];
    let contents = ArchiveContents {
        gearbox: &gb,
        sample_rate_hz: 1000.0,
        signals: &sig,
        input_rpm: &[1.0, 2.0],
        ids: None,
        labels: None,
        attributes: &[],
    };
    let e = write_archive(&path, &contents).unwrap_err().to_string();
    assert!(e.contains("signal 1 has 9 samples"), "{e}");
    let sig = vec![vec![0.0; 10]; 2];
    let e = write_archive(
        &path,
        &ArchiveContents {
            signals: &sig,
            input_rpm: &[1.0],
            ..contents.clone()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("1 input_rpm given for 2 signals"), "{e}");
    assert!(!path.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn writes_atomically() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.h5");
    std::fs::write(&path, b"old contents").unwrap();
    write_sample(&path, &GearboxSpec::paper_simulation(), 3, 8);
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, ["a.h5"]);
    assert_eq!(
        ArchiveReader::open(&path, &Layout::default())
            .unwrap()
            .n_records(),
        3
    );
    write_table(&dir.path().join("r.h5"), "/report", &[], &[]).unwrap();
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

#[test]
fn reads_h5py_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("py.h5");
    let script = format!(
        r#"
import h5py, numpy as np
with h5py.File({path:?}, "w") as f:
    g = f.create_group("gearbox")
    g.attrs["ring_teeth"] = np.int64(100)
    g.attrs["sun_teeth"] = np.uint8(28)
    g.attrs["planet_teeth"] = np.array([36], dtype=np.int16)
    g.attrs["planets"] = np.uint64(4)
    g.attrs["planet_angles_deg"] = np.array([0, 90, 180, 270], dtype=np.float32)
    sig = np.arange(12, dtype=np.float64).reshape(3, 4) / 8
    d = f.create_dataset("records/signal", data=sig)
    d.attrs["sample_rate_hz"] = 2560
    f["records/input_rpm"] = np.array([900.0, 910.0, 920.0])
    f.create_dataset("records/id", data=["a", "bé", "c"], dtype=h5py.string_dtype())
    f.create_dataset("records/label", data=np.array([b"x", b"yy", b"zzz"], dtype="S3"))
"#,
        path = path.to_str().unwrap()
    );
    if python(&script).is_none() {
        return;
    }
    let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
    assert_eq!((r.n_records(), r.n_samples()), (3, 4));
    assert_eq!(r.sample_rate_hz().unwrap(), Some(2560.0));
    let mut want = GearboxSpec::paper_simulation();
    want.planet_angles_deg = Some(vec![0.0, 90.0, 180.0, 270.0]);
    assert_eq!(r.gearbox().unwrap(), Some(want));
    assert_eq!(r.ids().unwrap(), ["a", "bé", "c"]);
    assert_eq!(r.labels().unwrap(), ["x", "yy", "zzz"]);
    assert_eq!(r.meta(1).input_rpm, Some(910.0));
    let rows = r.read_records(1, 10).unwrap();
    assert_eq!(
        rows,
        [vec![0.5, 0.625, 0.75, 0.875], vec![1.0, 1.125, 1.25, 1.375]]
    );
}

#[test]
fn layout_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let zeros = |rows: usize| Array2::<f64>::zeros((rows, 4));
    // A file holding just `/records/NAME`, a vector.
    let vector_at = |name: &'static str| {
        move |f: &File| {
            f.create_group("records")?
                .new_dataset_builder()
                .with_data(&[0.0; 3])
                .create(name)
                .map(drop)
        }
    };
    let cases = [
        (
            h5_file(d, "e0.h5", vector_at("other")),
            "`/records/signal` is missing",
        ),
        (
            h5_file(d, "e1.h5", vector_at("signal")),
            "`/records/signal` has rank 1, expected 2 ([n_records, n_samples])",
        ),
        (
            h5_file(d, "e2.h5", |f| {
                let v: Vec<VarLenUnicode> = ["a", "b", "c", "d"]
                    .iter()
                    .map(|s| s.parse().unwrap())
                    .collect();
                let rec = f.create_group("records")?;
                rec.new_dataset_builder()
                    .with_data(&Array2::from_shape_vec((2, 2), v).unwrap())
                    .create("signal")
                    .map(drop)
            }),
            "`/records/signal` holds strings, expected floats",
        ),
        (
            h5_file(d, "e3.h5", |f| {
                let rec = f.create_group("records")?;
                rec.new_dataset_builder()
                    .with_data(&Array2::<u8>::zeros((6, 4)))
                    .create("signal")?;
                rec.new_dataset_builder()
                    .with_data(&[900.0; 5])
                    .create("input_rpm")
                    .map(drop)
            }),
            "`/records/input_rpm` has 5 entries but `/records/signal` has 6 records",
        ),
        (
            h5_file(d, "e4.h5", |f| {
                let rec = f.create_group("records")?;
                rec.new_dataset_builder()
                    .with_data(&zeros(2))
                    .create("signal")?;
                rec.new_dataset_builder()
                    .with_data(&[0.0; 2])
                    .create("id")
                    .map(drop)
            }),
            "`/records/id` holds floats, expected strings",
        ),
    ];
    for (i, (path, want)) in cases.iter().enumerate() {
        let e = open_err(path);
        assert!(e.contains(want), "{e}");
        assert!(e.starts_with(path.to_str().unwrap()), "e{i}: {e}");
    }
}

/// A gearbox attribute as `gearbox_errors` writes it.
enum Attr {
    I64(i64),
    F64(f64),
    I8(i8),
    I64s(&'static [i64]),
}

#[test]
fn gearbox_errors() {
    use Attr::*;
    let dir = tempfile::tempdir().unwrap();
    // The paper's gear set with one attribute changed (None: left out).
    let paper = [
        ("ring_teeth", 100),
        ("sun_teeth", 28),
        ("planet_teeth", 36),
        ("planets", 4),
    ];
    let cases: [(&str, Option<Attr>, &str); 6] = [
        (
            "sun_teeth",
            None,
            "attribute `sun_teeth` of `/gearbox` is missing",
        ),
        // A whole number stored as a float is read as one (see below); a fraction is not.
        (
            "ring_teeth",
            Some(F64(100.5)),
            "attribute `ring_teeth` of `/gearbox` is 100.5, expected an integer",
        ),
        (
            "planets",
            Some(F64(f64::NAN)),
            "attribute `planets` of `/gearbox` is NaN, expected an integer",
        ),
        (
            "sun_teeth",
            Some(I8(-28)),
            "attribute `sun_teeth` of `/gearbox` is -28, expected a positive integer",
        ),
        (
            "ring_teeth",
            Some(I64(1 << 40)),
            "attribute `ring_teeth` of `/gearbox` is 1099511627776, too large",
        ),
        (
            "planet_teeth",
            Some(I64s(&[36, 37])),
            "attribute `planet_teeth` of `/gearbox` has 2 values, expected one integer",
        ),
    ];
    for (i, (changed, value, want)) in cases.iter().enumerate() {
        let path = h5_file(dir.path(), &format!("g{i}.h5"), |f| {
            f.create_group("records")?
                .new_dataset_builder()
                .with_data(&Array2::<f64>::zeros((2, 4)))
                .create("signal")?;
            let g = f.create_group("gearbox")?;
            for (name, teeth) in paper {
                let value = if name == *changed {
                    value
                } else {
                    &Some(I64(teeth))
                };
                match value {
                    None => {}
                    Some(I64(v)) => scalar_attr(&g, name, *v)?,
                    Some(F64(v)) => scalar_attr(&g, name, *v)?,
                    Some(I8(v)) => scalar_attr(&g, name, *v)?,
                    Some(I64s(v)) => drop(g.new_attr_builder().with_data(*v).create(name)?),
                }
            }
            Ok(())
        });
        let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
        let e = r.gearbox().unwrap_err();
        assert!(matches!(e, Error::Archive { .. }));
        let e = e.to_string();
        assert!(e.contains(want), "{e}");
        assert_eq!(r.sample_rate_hz().unwrap(), None);
    }
    // Tooth counts stored as whole floats (100.0, as MATLAB and numpy write them) are read.
    let path = h5_file(dir.path(), "floats.h5", |f| {
        f.create_group("records")?
            .new_dataset_builder()
            .with_data(&Array2::<f64>::zeros((2, 4)))
            .create("signal")?;
        let g = f.create_group("gearbox")?;
        for (name, teeth) in paper {
            scalar_attr(&g, name, teeth as f64)?;
        }
        Ok(())
    });
    let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
    let g = r.gearbox().unwrap().unwrap();
    assert_eq!(
        (g.ring_teeth, g.sun_teeth, g.planet_teeth, g.planets),
        (100, 28, 36, 4)
    );
    // No gearbox group at all, integer samples, and a bad sample rate.
    let path = h5_file(dir.path(), "nogb.h5", |f| {
        let d = f
            .create_group("records")?
            .new_dataset_builder()
            .with_data(&Array2::<i16>::zeros((2, 4)))
            .create("signal")?;
        d.new_attr::<f64>()
            .shape(())
            .create("sample_rate_hz")?
            .write_scalar(&-1.0)
    });
    let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
    assert_eq!(r.gearbox().unwrap(), None);
    let e = r.sample_rate_hz().unwrap_err().to_string();
    assert!(
        e.contains("attribute `sample_rate_hz` of `/records/signal` is -1"),
        "{e}"
    );
    assert_eq!(r.read_records(0, 2).unwrap(), vec![vec![0.0; 4]; 2]);
}

#[test]
fn missing_gearbox_attribute_in_own_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.h5");
    write_sample(&path, &GearboxSpec::paper_simulation(), 2, 4);
    let layout = Layout {
        gearbox: "/records".into(),
        ..Layout::default()
    };
    let e = ArchiveReader::open(&path, &layout)
        .unwrap()
        .gearbox()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("attribute `ring_teeth` of `/records` is missing"),
        "{e}"
    );
}

#[test]
fn own_files_with_bad_layout() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.h5");
    write_sample(&path, &GearboxSpec::paper_simulation(), 2, 4);
    let e = ArchiveReader::open(
        &path,
        &Layout {
            signal: "/nope/signal".into(),
            ..Layout::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`/nope/signal` is missing"), "{e}");
    // A 1-D dataset used as the signal.
    let e = ArchiveReader::open(
        &path,
        &Layout {
            signal: "/records/input_rpm".into(),
            ..Layout::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("`/records/input_rpm` has rank 1, expected 2"),
        "{e}"
    );
    // A group used as the signal.
    let e = ArchiveReader::open(
        &path,
        &Layout {
            signal: "/records".into(),
            ..Layout::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`/records` is not a dataset"), "{e}");
}

/// A MATLAB-style transposed layout, written with the hdf5 crate (no h5py needed).
#[test]
fn transposed_layout_reads_columns_as_records() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.h5");
    {
        let f = File::create(&path).unwrap();
        // 3 records of 4 samples, stored [n_samples, n_records]: value = 10 * record + k.
        let sig = Array2::from_shape_fn((4, 3), |(k, r)| (10 * r + k) as f64);
        f.new_dataset_builder()
            .with_data(&sig)
            .create("vib")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array2::from_shape_vec((3, 1), vec![900.0, 910.0, 920.0]).unwrap())
            .create("rpm")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array2::from_elem((1, 1), 2560.0))
            .create("fs")
            .unwrap();
    }
    let r = ArchiveReader::open(&path, &Layout::mat("vib", Some("rpm"), Some("fs"))).unwrap();
    assert_eq!((r.n_records(), r.n_samples()), (3, 4));
    assert_eq!(
        r.read_records(1, 5).unwrap(),
        [[10.0, 11.0, 12.0, 13.0], [20.0, 21.0, 22.0, 23.0]]
    );
    assert_eq!(r.input_rpm().unwrap(), [900.0, 910.0, 920.0]);
    assert_eq!(r.sample_rate_hz().unwrap(), Some(2560.0));
    assert!(r.ids().is_none() && r.gearbox().unwrap().is_none());
    // The same file without the transposed layout: the vector is not 1-D.
    let e = open_err_with(&path, &Layout::mat("vib", Some("rpm"), None), false);
    assert!(e.contains("`/rpm` has rank 2, expected 1"), "{e}");
}

fn open_err_with(path: &Path, layout: &Layout, transposed: bool) -> String {
    let layout = Layout {
        transposed,
        ..layout.clone()
    };
    ArchiveReader::open(path, &layout).unwrap_err().to_string()
}

#[test]
fn not_hdf5_and_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage.h5");
    std::fs::write(
        &garbage,
        b"this is not an HDF5 file at all, just bytes".repeat(100),
    )
    .unwrap();
    let e = open_err(&garbage);
    assert!(
        e.contains("garbage.h5") && e.contains("cannot be opened as HDF5"),
        "{e}"
    );

    let good = dir.path().join("good.h5");
    write_sample(&good, &GearboxSpec::paper_simulation(), 40, 300);
    let bytes = std::fs::read(&good).unwrap();
    let cut = dir.path().join("cut.h5");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    // HDF5 compares the superblock's end-of-file address with the file size on open.
    let e = open_err(&cut);
    assert!(
        e.contains("cut.h5") && e.contains("cannot be opened as HDF5") && e.contains("truncated"),
        "{e}"
    );

    let e = ArchiveReader::open(&dir.path().join("absent.h5"), &Layout::default()).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
}

#[test]
fn table_read_by_h5py() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("report.h5");
    let columns = vec![
        ("record".to_string(), Column::I64(vec![0, 1, 2])),
        ("score".to_string(), Column::F64(vec![0.5, 1.5, -2.0])),
        (
            "fault".to_string(),
            Column::Str(vec!["sun".into(), "ring".into(), "planète".into()]),
        ),
    ];
    let attrs = [
        ("version".to_string(), AttrValue::Str("0.1".into())),
        ("threshold".to_string(), AttrValue::F64(3.0)),
        ("n".to_string(), AttrValue::I64(3)),
        ("bands".to_string(), AttrValue::F64s(vec![1.0, 2.5])),
    ];
    write_table(&path, "/report", &columns, &attrs).unwrap();
    let bad = [
        ("a".to_string(), Column::I64(vec![0])),
        ("b".to_string(), Column::F64(vec![])),
    ];
    let e = write_table(&dir.path().join("x.h5"), "/report", &bad, &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("column `b` has 0 rows but column `a` has 1"),
        "{e}"
    );

    let script = format!(
        r#"
import h5py
with h5py.File({:?}, "r") as f:
    g = f["report"]
    print(sorted(g.keys()))
    print(g["record"].dtype, list(g["record"][()]))
    print(g["score"].dtype, list(g["score"][()]))
    print(list(g["fault"].asstr()[()]), type(g["fault"][0]).__name__)
    print(g.attrs["version"], type(g.attrs["version"]).__name__, g.attrs["threshold"], g.attrs["n"], list(g.attrs["bands"]))
"#,
        path.to_str().unwrap()
    );
    let Some(out) = python(&script) else {
        return;
    };
    let want = "['fault', 'record', 'score']\n\
                    int64 [0, 1, 2]\n\
                    float64 [0.5, 1.5, -2.0]\n\
                    ['sun', 'ring', 'planète'] bytes\n\
                    0.1 str 3.0 3 [1.0, 2.5]\n";
    assert_eq!(out, want);
}

#[test]
fn archive_read_by_h5py() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.h5");
    write_sample(&path, &GearboxSpec::paper_simulation(), 3, 5);
    let script = format!(
        r#"
import h5py
with h5py.File({:?}, "r") as f:
    s = f["records/signal"]
    print(s.dtype, s.shape, s.chunks, s.attrs["sample_rate_hz"])
    print(f["records/id"][0], f["records/label"].asstr()[2], f.attrs["model"], f["gearbox"].attrs["sun_teeth"])
"#,
        path.to_str().unwrap()
    );
    let Some(out) = python(&script) else {
        return;
    };
    assert_eq!(
        out,
        "float32 (3, 5) (3, 5) 10000.0\nb'rec-0' label é 2 paper 28\n"
    );
}

#[test]
fn reader_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<ArchiveReader>();
}

/// A chunked signal of `n` × `m` with chunks of `chunk`, of which only `written` rows (whole)
/// are stored; transposed when `transposed`.
fn sparse_file(path: &Path, (n, m): (usize, usize), chunk: (usize, usize), written: &[usize]) {
    let file = File::create(path).unwrap();
    let sig = file
        .new_dataset::<f32>()
        .chunk(chunk)
        .shape((n, m))
        .create("signal")
        .unwrap();
    for &r in written {
        let row = Array2::<f32>::from_elem((1, m), r as f32 + 1.0);
        sig.write_slice(&row, ndarray::s![r..r + 1, ..]).unwrap();
    }
}

fn signal_only() -> Layout {
    Layout {
        signal: "/signal".into(),
        ..Layout::default()
    }
}

#[test]
fn records_whose_chunks_were_never_written_are_listed_without_reading() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sparse.h5");
    // Chunks of 2 records × a quarter record: records 2 and 3 share their chunks.
    sparse_file(&path, (7, 64), (2, 16), &[0, 1, 2, 5]);
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    assert!(!r.fully_stored());
    let never: Vec<usize> = r.unwritten(0, 7).unwrap().iter().map(|u| u.0).collect();
    // Record 3 is in record 2's chunks, and record 4 in record 5's: stored, as fill.
    assert_eq!(never, [6]);
    assert_eq!(r.unwritten(0, 7).unwrap()[0].1, NEVER_WRITTEN);
    assert_eq!(r.unwritten(3, 2).unwrap(), []);
    assert_eq!(r.unwritten(6, 100).unwrap().len(), 1);
    assert_eq!(r.unwritten(7, 1).unwrap(), []);

    let full = dir.path().join("full.h5");
    sparse_file(&full, (3, 64), (1, 16), &[0, 1, 2]);
    let r = ArchiveReader::open(&full, &signal_only()).unwrap();
    assert!(r.fully_stored());
    assert_eq!(r.unwritten(0, 3).unwrap(), []);

    let none = dir.path().join("none.h5");
    sparse_file(&none, (3, 64), (1, 16), &[]);
    let e = open_err_with(&none, &signal_only(), false);
    assert!(
        e.contains("`/signal` was never written: it claims 3 records × 64 samples (768 bytes)"),
        "{e}"
    );
}

#[test]
fn byte_counts_read_in_decimal_units() {
    assert_eq!(read::in_bytes(768), "768 bytes");
    assert_eq!(read::in_bytes(262_144_000), "262 MB");
    assert_eq!(read::in_bytes(40_000_000_000_000), "40 TB");
    assert_eq!(read::in_bytes(1_500_000_000), "1.5 GB");
    assert_eq!(read::in_bytes(MAX_CLAIMED_BYTES), "1 TB");
}

#[test]
fn samples_are_read_as_stored_and_converted_to_f32() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("types.h5");
    let file = File::create(&path).unwrap();
    let counts = ndarray::arr2(&[[-32768i16, -1, 0, 32767], [5, 6, 7, 8]]);
    file.new_dataset_builder()
        .with_data(&counts)
        .create("counts")
        .unwrap();
    let doubles = ndarray::arr2(&[[0.1f64, -2.5e-8], [1e30, 3.0]]);
    // Chunks of two records: read once for both.
    file.new_dataset_builder()
        .with_data(&doubles)
        .chunk((2, 1))
        .create("doubles")
        .unwrap();
    drop(file);
    let layout = |name: &str, transposed: bool| Layout {
        signal: format!("/{name}"),
        transposed,
        ..Layout::default()
    };
    let r = ArchiveReader::open(&path, &layout("counts", false)).unwrap();
    assert_eq!(
        r.read_records(0, 2).unwrap(),
        [[-32768.0f32, -1.0, 0.0, 32767.0], [5.0, 6.0, 7.0, 8.0]]
    );
    let r = ArchiveReader::open(&path, &layout("counts", true)).unwrap();
    assert_eq!(r.read_records(1, 2).unwrap(), [[-1.0f32, 6.0], [0.0, 7.0]]);
    let r = ArchiveReader::open(&path, &layout("doubles", false)).unwrap();
    assert_eq!(
        r.read_records(0, 2).unwrap(),
        [[0.1f64 as f32, -2.5e-8f64 as f32], [1e30, 3.0]]
    );
}

/// Records the file stores as plain bytes (contiguous, or unfiltered chunks of whole records,
/// f32 or int16 in this machine's order) are placed and read without the library, with the
/// library's values; any other storage is read by the library as before.
#[test]
fn records_stored_as_plain_bytes_are_read_as_the_library_reads_them() {
    let dir = tempfile::tempdir().unwrap();
    let (n, m) = (5, 300);
    let values = Array2::from_shape_fn((n, m), |(r, i)| r as f32 * 10.0 + (i as f32 * 0.37).sin());
    let counts = values.mapv(|v| (v * 1000.0) as i16);
    let build = |file: &File| -> hdf5::Result<()> {
        file.new_dataset_builder()
            .with_data(&values)
            .create("contiguous")?;
        file.new_dataset_builder()
            .with_data(&values)
            .chunk((1, m))
            .create("rows")?;
        // Chunks of two records, the last one half outside the signal.
        file.new_dataset_builder()
            .with_data(&values)
            .chunk((2, m))
            .create("pairs")?;
        file.new_dataset_builder()
            .with_data(&values)
            .chunk((1, 100))
            .create("split_rows")?;
        file.new_dataset_builder()
            .with_data(&values)
            .chunk((2, m))
            .deflate(4)
            .create("compressed")?;
        file.new_dataset_builder()
            .with_data(&values.mapv(f64::from))
            .create("doubles")?;
        file.new_dataset_builder()
            .with_data(&counts)
            .chunk((2, m))
            .create("counts")?;
        Ok(())
    };
    let plain = h5_file(dir.path(), "plain.h5", build);
    // A user block of 512 bytes before the HDF5 data, as MATLAB writes.
    let with_block = dir.path().join("userblock.h5");
    build(
        &File::with_options()
            .with_fcpl(|p| p.userblock(512))
            .create(&with_block)
            .unwrap(),
    )
    .unwrap();
    for path in [&plain, &with_block] {
        for (name, raw) in [
            ("contiguous", true),
            ("rows", true),
            ("pairs", true),
            ("split_rows", false),
            ("compressed", false),
            ("doubles", false),
            ("counts", true),
        ] {
            let layout = Layout {
                signal: format!("/{name}"),
                ..Layout::default()
            };
            let r = ArchiveReader::open(path, &layout).unwrap();
            let at = r.raw_offsets(1, 3);
            assert_eq!(at.is_some(), raw, "{name} in {}", path.display());
            if let Some(at) = at {
                assert_eq!(at.len(), 3);
                assert!(at.windows(2).all(|w| w[1] > w[0]), "{name}: {at:?}");
            }
            // The library's own read (one Vec per record) is the oracle.
            let library = r.read_records(0, n).unwrap();
            for (start, count) in [(0, n), (1, 3), (4, 1)] {
                let block = r.read_block(start, count).unwrap();
                assert_eq!(block.len(), count);
                for (k, rec) in block.iter().enumerate() {
                    assert_eq!(
                        rec.to_f32().as_ref(),
                        library[start + k].as_slice(),
                        "{name}, record {}",
                        start + k
                    );
                }
            }
            let mut into = vec![0.0f32; 2 * m];
            if r.sample_type() == SampleType::F32 {
                r.read_into(3, 2, &mut into).unwrap();
                assert_eq!(&into[..m], library[3].as_slice(), "{name}");
                assert_eq!(&into[m..], library[4].as_slice(), "{name}");
            }
        }
    }
    // Switched off, the same records come through the library.
    std::env::set_var(RAW_READS_ENV, "0");
    let layout = Layout {
        signal: "/rows".into(),
        ..Layout::default()
    };
    let off = ArchiveReader::open(&plain, &layout);
    std::env::remove_var(RAW_READS_ENV);
    let off = off.unwrap();
    assert!(off.raw_offsets(0, 1).is_none());
    assert_eq!(
        off.read_block(2, 1).unwrap()[0].to_f32().as_ref(),
        values.row(2).to_vec()
    );
}

/// Pieces cover the rows × columns once, lie on the chunk grid, and cross at most
/// `MAX_CHUNKS_PER_READ` chunks each; few chunks make one piece.
#[test]
fn read_pieces_tile_the_rows_within_the_chunk_bound() {
    use super::read::{read_pieces as pieces, MAX_CHUNKS_PER_READ as MAX};
    for (rows, cols, chunk) in [
        (0..8, 0..1 << 16, [1, 64]),
        (3..11, 0..5000, [1, 1]),
        (1..10, 0..300, [4, 2]),
        (0..5, 0..1000, [5, 1000]),
        (2..3, 0..10, [1, 1]),
        // A transposed read: every sample row, a few record columns.
        (0..9000, 3..7, [1, 2]),
        (0..100, 0..100, [usize::MAX, usize::MAX]),
    ] {
        let got = pieces(rows.clone(), cols.clone(), chunk);
        let mut covered = vec![0u8; rows.len() * cols.len()];
        for (r, c) in &got {
            let crossed = (r.end.div_ceil(chunk[0]) - r.start / chunk[0])
                * (c.end.div_ceil(chunk[1]) - c.start / chunk[1]);
            assert!(crossed <= MAX, "{r:?} {c:?} crosses {crossed}");
            assert!(c.start == cols.start || c.start % chunk[1] == 0, "{c:?}");
            for i in r.clone() {
                for j in c.clone() {
                    covered[(i - rows.start) * cols.len() + j - cols.start] += 1;
                }
            }
        }
        assert!(
            covered.iter().all(|&k| k == 1),
            "{rows:?} {cols:?} {chunk:?}"
        );
        let total = rows.len().div_ceil(chunk[0]) * cols.len().div_ceil(chunk[1]);
        if total <= MAX / 2 {
            assert_eq!(got.len(), 1, "{rows:?} {cols:?} {chunk:?}");
        }
    }
}

/// Records stored in chunks of a few samples read as the same values as a contiguous copy,
/// through every path (f32 straight in, f64 converted, chunks shared by records), when the
/// reads are split into pieces.
#[test]
fn tiny_chunks_read_as_a_contiguous_copy() {
    let dir = tempfile::tempdir().unwrap();
    let (n_rec, n) = (5, 5000);
    let values = Array2::from_shape_fn((n_rec, n), |(r, k)| {
        ((r * 7919 + k * 104_729) % 1000) as f32
    });
    let write = |name: &str, chunk: Option<(usize, usize)>, f64s: bool| {
        h5_file(dir.path(), name, |f| {
            let g = f.create_group("records")?;
            let b = g.new_dataset_builder();
            let b = match chunk {
                Some(c) => b.chunk(c),
                None => b,
            };
            if f64s {
                b.with_data(&values.mapv(f64::from)).create("signal")?;
            } else {
                b.with_data(&values).create("signal")?;
            }
            Ok(())
        })
    };
    let want = ArchiveReader::open(&write("plain.h5", None, false), &Layout::default())
        .unwrap()
        .read_records(0, n_rec)
        .unwrap();
    for (name, chunk, f64s) in [
        ("ones.h5", (1, 1), false),
        ("ones64.h5", (1, 1), true),
        ("shared.h5", (3, 2), true),
        ("shared32.h5", (2, 3), false),
    ] {
        let r = ArchiveReader::open(&write(name, Some(chunk), f64s), &Layout::default()).unwrap();
        assert_eq!(r.read_records(0, n_rec).unwrap(), want, "{name}");
        assert_eq!(r.read_records(1, 3).unwrap(), want[1..4], "{name}");
        let mut out = vec![0.0f32; 3 * n];
        r.read_into(2, 3, &mut out).unwrap();
        assert_eq!(out, want[2..5].concat(), "{name}");
    }
    // Stored transposed, as MATLAB writes an n_records × n_samples matrix.
    for (name, chunk) in [("t-ones.h5", (1, 1)), ("t-shared.h5", (7, 2))] {
        let path = h5_file(dir.path(), name, |f| {
            f.new_dataset_builder()
                .chunk(chunk)
                .with_data(&values.t().as_standard_layout())
                .create("vib")?;
            Ok(())
        });
        let r = ArchiveReader::open(&path, &Layout::mat("vib", None, None)).unwrap();
        assert_eq!((r.n_records(), r.n_samples()), (n_rec, n), "{name}");
        assert_eq!(r.read_records(0, n_rec).unwrap(), want, "{name}");
        assert_eq!(r.read_records(3, 2).unwrap(), want[3..5], "{name}");
    }
}

/// A 1-D string dataset of type `kind` storing exactly `values`, valid UTF-8 or not: written
/// through the C library, as the crate's string types hold only valid text.
fn raw_strings(loc: &Group, name: &str, kind: &TypeDescriptor, values: &[&[u8]]) {
    let ds = loc
        .new_dataset_builder()
        .empty_as(kind)
        .shape(values.len())
        .create(name)
        .unwrap();
    let memory = hdf5::Datatype::from_descriptor(kind).unwrap();
    let c: Vec<std::ffi::CString> = values
        .iter()
        .map(|v| std::ffi::CString::new(*v).unwrap())
        .collect();
    let pointers: Vec<*const std::ffi::c_char> = c.iter().map(|s| s.as_ptr()).collect();
    let mut fixed = Vec::new();
    let buffer: *const std::ffi::c_void = match kind {
        TypeDescriptor::FixedAscii(n) | TypeDescriptor::FixedUnicode(n) => {
            for v in values {
                fixed.extend_from_slice(v);
                fixed.resize(fixed.len() + n - v.len(), 0);
            }
            fixed.as_ptr().cast()
        }
        _ => pointers.as_ptr().cast(),
    };
    use hdf5_sys::{h5d::H5Dwrite, h5p::H5P_DEFAULT, h5s::H5S_ALL};
    // SAFETY: `buffer` holds one element of `memory` per value (pointers to NUL-terminated
    // strings, or `n` bytes each) and lives until the call returns.
    let status = hdf5::sync::sync(|| unsafe {
        H5Dwrite(ds.id(), memory.id(), H5S_ALL, H5S_ALL, H5P_DEFAULT, buffer)
    });
    hdf5::h5check(status).unwrap();
}

/// A scalar string attribute `name` of type `kind` storing exactly `value` (see
/// [`raw_strings`]).
fn raw_string_attr(loc: &Location, name: &str, kind: &TypeDescriptor, value: &[u8]) {
    let attr = loc
        .new_attr_builder()
        .empty_as(kind)
        .shape(())
        .create(name)
        .unwrap();
    let memory = hdf5::Datatype::from_descriptor(kind).unwrap();
    let c = std::ffi::CString::new(value).unwrap();
    let pointer = c.as_ptr();
    let mut fixed = value.to_vec();
    let buffer: *const std::ffi::c_void = match kind {
        TypeDescriptor::FixedAscii(n) | TypeDescriptor::FixedUnicode(n) => {
            fixed.resize(*n, 0);
            fixed.as_ptr().cast()
        }
        _ => (&pointer as *const *const std::ffi::c_char).cast(),
    };
    // SAFETY: as in `raw_strings`, for one element.
    let status =
        hdf5::sync::sync(|| unsafe { hdf5_sys::h5a::H5Awrite(attr.id(), memory.id(), buffer) });
    hdf5::h5check(status).unwrap();
}

/// Ids and labels that are not valid UTF-8 (h5py writes whatever bytes it is given) are read
/// with U+FFFD in place of the bad bytes: the records are kept, and the text is valid.
#[test]
fn strings_that_are_not_utf8_are_read_with_replacement_characters() {
    let dir = tempfile::tempdir().unwrap();
    let kinds = [
        TypeDescriptor::VarLenAscii,
        TypeDescriptor::VarLenUnicode,
        TypeDescriptor::FixedAscii(8),
        TypeDescriptor::FixedUnicode(8),
    ];
    for (i, kind) in kinds.iter().enumerate() {
        let path = h5_file(dir.path(), &format!("s{i}.h5"), |f| {
            let rec = f.create_group("records")?;
            rec.new_dataset_builder()
                .with_data(&Array2::<f64>::zeros((4, 4)))
                .create("signal")?;
            raw_strings(&rec, "id", kind, &[b"a", b"b\xe9", b"c", b"d"]);
            raw_strings(&rec, "label", kind, &[b"\xff\xfex", b"ok", b"", b"\xc3"]);
            Ok(())
        });
        let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
        assert_eq!(r.ids().unwrap(), ["a", "b\u{fffd}", "c", "d"], "{kind:?}");
        assert_eq!(
            r.labels().unwrap(),
            ["\u{fffd}\u{fffd}x", "ok", "", "\u{fffd}"],
            "{kind:?}"
        );
        assert_eq!(r.meta(1).id.as_deref(), Some("b\u{fffd}"));
    }
    // A MATLAB class that is not UTF-8 is read the same way, and is no numeric class.
    for (i, kind) in [TypeDescriptor::VarLenAscii, TypeDescriptor::FixedAscii(16)]
        .iter()
        .enumerate()
    {
        let path = h5_file(dir.path(), &format!("c{i}.h5"), |f| {
            let vib = f
                .new_dataset_builder()
                .with_data(&Array2::<f64>::zeros((4, 2)))
                .create("vib")?;
            raw_string_attr(&vib, "MATLAB_class", kind, b"doub\xe9le");
            Ok(())
        });
        let e = open_err_with(&path, &Layout::mat("vib", None, None), true);
        assert!(
            e.contains("MATLAB variable `vib` is of class doub\u{fffd}le, expected a numeric"),
            "{e}"
        );
    }
}

/// Attributes and datasets of a null dataspace (h5py's `Empty`) hold no value: each is said to
/// be empty, naming it, where one value or more was expected.
#[test]
fn empty_attributes_and_datasets_are_refused_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let null_attr = |loc: &Location, name: &str| -> hdf5::Result<()> {
        loc.new_attr::<i32>()
            .shape(hdf5::Extents::Null)
            .create(name)
            .map(drop)
    };
    let teeth = [
        ("ring_teeth", 100),
        ("sun_teeth", 28),
        ("planet_teeth", 36),
        ("planets", 4),
    ];
    for (empty, _) in teeth {
        let path = h5_file(dir.path(), &format!("{empty}.h5"), |f| {
            f.create_group("records")?
                .new_dataset_builder()
                .with_data(&Array2::<f64>::zeros((2, 4)))
                .create("signal")?;
            let g = f.create_group("gearbox")?;
            for (name, v) in teeth {
                match name == empty {
                    true => null_attr(&g, name)?,
                    false => scalar_attr(&g, name, v as i64)?,
                }
            }
            Ok(())
        });
        let e = ArchiveReader::open(&path, &Layout::default())
            .unwrap()
            .gearbox()
            .unwrap_err()
            .to_string();
        let want = format!("attribute `{empty}` of `/gearbox` is empty, expected one integer");
        assert!(
            e.contains(&want) && e.starts_with(path.to_str().unwrap()),
            "{e}"
        );
    }
    // Planet angles, the sample rate (an attribute, or a dataset named for it) and a MATLAB
    // class, each empty.
    let path = h5_file(dir.path(), "others.h5", |f| {
        let s = f
            .create_group("records")?
            .new_dataset_builder()
            .with_data(&Array2::<f64>::zeros((2, 4)))
            .create("signal")?;
        null_attr(&s, "sample_rate_hz")?;
        null_attr(&s, "MATLAB_class")?;
        let g = f.create_group("gearbox")?;
        for (name, v) in teeth {
            scalar_attr(&g, name, v as i64)?;
        }
        null_attr(&g, "planet_angles_deg")
    });
    let r = ArchiveReader::open(&path, &Layout::default()).unwrap();
    let e = r.gearbox().unwrap_err().to_string();
    assert!(
        e.contains("attribute `planet_angles_deg` of `/gearbox` is empty, expected"),
        "{e}"
    );
    let e = r.sample_rate_hz().unwrap_err().to_string();
    assert!(
        e.contains("attribute `sample_rate_hz` of `/records/signal` is empty, expected one"),
        "{e}"
    );
    let layout = Layout {
        sample_rate: "/fs".into(),
        ..Layout::default()
    };
    let path = h5_file(dir.path(), "fs.h5", |f| {
        f.create_group("records")?
            .new_dataset_builder()
            .with_data(&Array2::<f64>::zeros((2, 4)))
            .create("signal")?;
        f.new_dataset::<f64>()
            .shape(hdf5::Extents::Null)
            .create("fs")
            .map(drop)
    });
    let r = ArchiveReader::open(&path, &layout).unwrap();
    let e = r.sample_rate_hz().unwrap_err().to_string();
    assert!(e.contains("`/fs` is empty, expected one number"), "{e}");
}

/// A FIFO (or any file that is not a regular file) is refused before it is opened: opening
/// one waits for a writer that never comes.
#[cfg(unix)]
#[test]
fn a_fifo_is_refused_without_being_opened() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("fifo.h5");
    let name = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: `name` is a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0);
    let e = open_err(&fifo);
    assert!(
        e.starts_with(fifo.to_str().unwrap()) && e.contains("is not a regular file (a FIFO)"),
        "{e}"
    );
    assert!(!is_mat_file(&fifo));
    let e = contents(&fifo, 10).unwrap_err().to_string();
    assert!(e.contains("is not a regular file"), "{e}");
    let e = mat_variables(&fifo).unwrap_err().to_string();
    assert!(e.contains("is not a regular file"), "{e}");
    let e = crate::fleet::ingest::Reader::open(&fifo, &Layout::default(), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("is not a regular file"), "{e}");
}

/// Writes `vib` (2 records of 4 samples, as MATLAB stores them) and the MATLAB variables
/// `vars` (name, class, data) at the root of `path`, with MATLAB's header when `header`.
fn mat_like(path: &Path, header: bool, vars: &[(&str, &str, Array2<f64>)]) {
    {
        let mut b = File::with_options();
        if header {
            b.with_fcpl(|p| p.userblock(512));
        }
        let f = b.create(path).unwrap();
        let all = [("vib", "double", Array2::<f64>::zeros((4, 2)))];
        for (name, class, data) in all.iter().chain(vars) {
            let d = f
                .new_dataset_builder()
                .with_data(data)
                .create(*name)
                .unwrap();
            let class = hdf5::types::FixedAscii::<16>::from_ascii(class).unwrap();
            scalar_attr(&d, "MATLAB_class", class).unwrap();
        }
    }
    if header {
        let mut bytes = std::fs::read(path).unwrap();
        bytes[..19].copy_from_slice(b"MATLAB 7.3 MAT-file");
        std::fs::write(path, bytes).unwrap();
    }
}

/// A `.mat` file without MATLAB's header is not read with the MATLAB layout: the error says so
/// rather than only that the archive's signal is missing.
#[test]
fn a_mat_file_without_its_header_is_said_to_lack_it() {
    use crate::fleet::source::{Source, SourceOptions};
    let dir = tempfile::tempdir().unwrap();
    let options = SourceOptions {
        mat_layout: Some(Layout::mat("vib", None, None)),
        ..SourceOptions::default()
    };
    let bare = dir.path().join("bare.mat");
    mat_like(&bare, false, &[]);
    let e = Source::open(&bare, &options).err().unwrap().to_string();
    assert!(
        e.starts_with(bare.to_str().unwrap())
            && e.contains("`/records/signal` is missing")
            && e.contains("the MATLAB v7.3 layout was not recognised")
            && e.contains("512-byte header"),
        "{e}"
    );
    // With its header, the MATLAB layout is used (and fails later, for want of a gearbox).
    let mat = dir.path().join("with_header.mat");
    mat_like(&mat, true, &[]);
    assert!(is_mat_file(&mat));
    let e = Source::open(&mat, &options).err().unwrap().to_string();
    assert!(e.contains("no gearbox"), "{e}");
}

/// A sample-rate or speed variable of a non-numeric MATLAB class (char: text, read as its
/// character codes) is refused, as the records' variable is.
#[test]
fn non_numeric_matlab_classes_are_refused_for_the_rate_and_speeds() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mat");
    // '1' is 49: the rate once read as 49 Hz.
    let fs = Array2::from_elem((1, 1), 49.0);
    let rpm = Array2::from_elem((2, 1), 900.0);
    mat_like(
        &path,
        true,
        &[
            ("fs", "char", fs.clone()),
            ("fs_ok", "double", fs),
            ("rpm", "char", rpm.clone()),
            ("rpm_ok", "double", rpm.clone()),
            ("rpm_cell", "cell", rpm),
        ],
    );
    let r = ArchiveReader::open(&path, &Layout::mat("vib", Some("rpm_ok"), Some("fs"))).unwrap();
    let e = r.sample_rate_hz().unwrap_err().to_string();
    assert!(
        e.contains("MATLAB variable `fs` is of class char, expected a numeric scalar"),
        "{e}"
    );
    let r = ArchiveReader::open(&path, &Layout::mat("vib", Some("rpm_ok"), Some("fs_ok")));
    assert_eq!(r.unwrap().sample_rate_hz().unwrap(), Some(49.0));
    for var in ["rpm", "rpm_cell"] {
        let e = open_err_with(&path, &Layout::mat("vib", Some(var), None), true);
        assert!(
            e.contains(&format!("MATLAB variable `{var}` is of class"))
                && e.contains("expected a numeric vector"),
            "{e}"
        );
    }
}

/// Writes `/signal` [n, m] f32 in chunks of `rows` records, every chunk whole except the one
/// at row `short`, which is stored (unfiltered, as a foreign writer might) with half its bytes.
fn short_chunk_file(path: &Path, (n, m): (usize, usize), rows: usize, short: usize) {
    let file = File::create(path).unwrap();
    let sig = file
        .new_dataset::<f32>()
        .chunk((rows, m))
        .shape((n, m))
        .create("signal")
        .unwrap();
    for first in (0..n).step_by(rows) {
        let values: Vec<f32> = (0..rows * m).map(|i| (first * m + i) as f32).collect();
        let bytes: &[u8] = bytemuck::cast_slice(&values);
        let len = if first == short {
            bytes.len() / 2
        } else {
            bytes.len()
        };
        let offset = [first as u64, 0];
        // SAFETY: a live dataset id, a 2-D chunk origin and `len` bytes of `bytes`.
        let rc = hdf5::sync::sync(|| unsafe {
            hdf5_sys::h5d::H5Dwrite_chunk(
                sig.id(),
                hdf5_sys::h5p::H5P_DEFAULT,
                0,
                offset.as_ptr(),
                len,
                bytes.as_ptr().cast(),
            )
        });
        assert!(rc >= 0);
    }
}

#[test]
fn a_record_in_an_unfiltered_chunk_stored_short_is_refused_before_any_read() {
    let dir = tempfile::tempdir().unwrap();
    let m = 256;
    for (rows, short, bad) in [(1, 1, vec![1]), (1, 2, vec![2]), (2, 2, vec![2, 3])] {
        let path = dir.path().join(format!("short_{rows}_{short}.h5"));
        short_chunk_file(&path, (4, m), rows, short);
        let r = ArchiveReader::open(&path, &signal_only()).unwrap();
        assert!(!r.fully_stored(), "{rows} {short}");
        let listed = r.unwritten(0, 4).unwrap();
        let records: Vec<usize> = listed.iter().map(|u| u.0).collect();
        assert_eq!(records, bad);
        let want = format!(
            "chunk at row {short} stores {} of {} bytes",
            rows * m * 2,
            rows * m * 4
        );
        assert!(listed.iter().all(|u| u.1.contains(&want)), "{listed:?}");
        // Every read that would touch it is refused, naming the record, on every path.
        let e = r.read_block(0, 4).unwrap_err().to_string();
        assert!(
            e.contains(&format!("record {}", bad[0])) && e.contains(&want),
            "{e}"
        );
        assert!(r.read_records(bad[0], 1).is_err());
        let mut room = vec![0f32; m];
        assert!(r.read_into(bad[0], 1, &mut room).is_err());
        // The records stored whole read as written.
        let good = r.read_records(0, 1).unwrap();
        assert_eq!(good[0], (0..m).map(|i| i as f32).collect::<Vec<_>>());
    }
    // A whole file is still read without lookups.
    let path = dir.path().join("whole.h5");
    short_chunk_file(&path, (4, m), 1, usize::MAX);
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    assert!(r.fully_stored());
    assert_eq!(r.read_records(0, 4).unwrap().len(), 4);
}

/// `dir/vds.h5`: `/signal` [4, m], virtual: rows 0..2 from `a.h5:/data`, rows 2..4 from
/// `b.h5:/data` (both relative to `dir`), each source written [2, m] with its row numbers.
fn vds_file(dir: &Path, m: usize) -> PathBuf {
    for (name, first) in [("a.h5", 0), ("b.h5", 2)] {
        let data = Array2::from_shape_fn((2, m), |(r, i)| ((first + r) * m + i) as f32);
        let f = File::create(dir.join(name)).unwrap();
        f.new_dataset_builder()
            .with_data(&data)
            .create("data")
            .unwrap();
    }
    let path = dir.join("vds.h5");
    let f = File::create(&path).unwrap();
    let mut b = f.new_dataset::<f32>().shape((4, m));
    for (name, first) in [("a.h5", 0usize), ("b.h5", 2)] {
        b = b.virtual_map(
            name,
            "data",
            (2, m),
            (.., ..),
            (4, m),
            (first..first + 2, ..),
        );
    }
    b.create("signal").unwrap();
    path
}

#[test]
fn records_of_a_virtual_dataset_whose_source_file_is_missing_are_not_read() {
    let dir = tempfile::tempdir().unwrap();
    let m = 64;
    let path = vds_file(dir.path(), m);
    // All sources present: read as the sources hold them, with no lookups.
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    assert!(r.fully_stored());
    let rows = r.read_records(0, 4).unwrap();
    assert_eq!(rows[3][5], (3 * m + 5) as f32);
    drop(r);

    std::fs::remove_file(dir.path().join("b.h5")).unwrap();
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    assert!(!r.fully_stored());
    let listed = r.unwritten(0, 4).unwrap();
    assert_eq!(listed.iter().map(|u| u.0).collect::<Vec<_>>(), [2, 3]);
    assert!(
        listed[0].1.contains("source file `b.h5`") && listed[0].1.contains("missing"),
        "{listed:?}"
    );
    assert_eq!(r.unwritten(0, 2).unwrap(), []);
    let e = r.read_block(1, 2).unwrap_err().to_string();
    assert!(e.contains("record 2") && e.contains("`b.h5`"), "{e}");
    assert_eq!(r.read_records(0, 2).unwrap()[1][0], m as f32);

    // `inspect`'s listing says so.
    let entries = contents(&path, 10).unwrap();
    let signal = entries.iter().find(|e| e.path == "/signal").unwrap();
    assert!(
        signal.kind.contains("virtual") && signal.kind.contains("`b.h5` (rows 2..=3) is missing"),
        "{signal:?}"
    );

    // A source that is there but cannot be read (not HDF5; or, as a test run showed, locked by
    // another process) is read as fill values by the library all the same.
    std::fs::write(dir.path().join("b.h5"), b"not an HDF5 file").unwrap();
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    let listed = r.unwritten(0, 4).unwrap();
    assert_eq!(listed.iter().map(|u| u.0).collect::<Vec<_>>(), [2, 3]);
    assert!(listed[0].1.contains("cannot be opened"), "{listed:?}");
}

#[test]
fn integer_signals_with_cf_packing_attributes_are_unpacked_on_read() {
    let dir = tempfile::tempdir().unwrap();
    let counts = ndarray::arr2(&[[-32768i16, -1, 0, 32767], [5, 6, 7, 8]]);
    let write = |name: &str, attrs: &[(&str, f64)], transposed: bool| {
        h5_file(dir.path(), name, |f| {
            let data = if transposed {
                counts.t().as_standard_layout().to_owned()
            } else {
                counts.clone()
            };
            let ds = f.new_dataset_builder().with_data(&data).create("signal")?;
            for (attr, v) in attrs {
                scalar_attr(&ds, attr, *v)?;
            }
            Ok(())
        })
    };
    let layout = |transposed| Layout {
        transposed,
        ..signal_only()
    };
    let unpacked =
        |scale: f64, offset: f64| counts.mapv(|c| (f64::from(c) * scale + offset) as f32);
    for transposed in [false, true] {
        for (attrs, scale, offset) in [
            (
                &[("scale_factor", 2.2e-4), ("add_offset", 0.5)][..],
                2.2e-4,
                0.5,
            ),
            (&[("scale_factor", 0.25)][..], 0.25, 0.0),
            (&[("add_offset", -3.0)][..], 1.0, -3.0),
        ] {
            let path = write("packed.h5", attrs, transposed);
            let r = ArchiveReader::open(&path, &layout(transposed)).unwrap();
            assert_eq!(r.sample_type(), SampleType::F32, "{attrs:?}");
            let want = unpacked(scale, offset);
            let rows = r.read_records(0, 2).unwrap();
            for (row, want) in rows.iter().zip(want.rows()) {
                assert_eq!(row, &want.to_vec(), "{attrs:?} {transposed}");
            }
            let block = r.read_block(0, 2).unwrap();
            assert_eq!(block[1].to_f32().as_ref(), want.row(1).to_vec().as_slice());
        }
    }
    // Without them, int16 stays counts, read as stored.
    let path = write("plain.h5", &[], false);
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    assert_eq!(r.sample_type(), SampleType::I16);
    assert_eq!(
        r.read_records(0, 1).unwrap()[0],
        [-32768.0, -1.0, 0.0, 32767.0]
    );

    // Packing that cannot be applied is refused, naming the attribute.
    for (value, want) in [
        (f64::NAN, "is NaN"),
        (f64::INFINITY, "is inf"),
        (0.0, "is 0"),
    ] {
        let path = write("bad.h5", &[("scale_factor", value)], false);
        let e = open_err_with(&path, &signal_only(), false);
        assert!(
            e.contains("attribute `scale_factor` of `/signal`") && e.contains(want),
            "{e}"
        );
    }
    let path = h5_file(dir.path(), "text.h5", |f| {
        let ds = f
            .new_dataset_builder()
            .with_data(&counts)
            .create("signal")?;
        let v: VarLenUnicode = "0.1".parse().unwrap();
        scalar_attr(&ds, "add_offset", v)
    });
    let e = open_err_with(&path, &signal_only(), false);
    assert!(
        e.contains("attribute `add_offset` of `/signal` holds strings"),
        "{e}"
    );
}

#[derive(hdf5::H5Type, Clone, Copy, Debug)]
#[repr(i8)]
enum Condition {
    Healthy = 0,
    Ring = -3,
}

#[test]
fn integer_ids_and_enum_labels_are_read_as_text() {
    let dir = tempfile::tempdir().unwrap();
    let path = h5_file(dir.path(), "meta.h5", |f| {
        f.new_dataset_builder()
            .with_data(&Array2::<f32>::zeros((3, 8)))
            .create("signal")?;
        f.new_dataset_builder()
            .with_data(&[1000i64, -1, 1002])
            .create("ids")?;
        f.new_dataset_builder()
            .with_data(&[Condition::Healthy, Condition::Ring, Condition::Healthy])
            .create("labels")?;
        f.new_dataset_builder()
            .with_data(&[7u16, 8, 9])
            .create("unsigned")?;
        Ok(())
    });
    let layout = |id: &str, label: &str| Layout {
        id: id.into(),
        label: label.into(),
        ..signal_only()
    };
    let r = ArchiveReader::open(&path, &layout("/ids", "/labels")).unwrap();
    assert_eq!(r.ids().unwrap(), ["1000", "-1", "1002"]);
    assert_eq!(r.labels().unwrap(), ["Healthy", "Ring", "Healthy"]);
    assert_eq!(r.meta(1).label.as_deref(), Some("Ring"));
    let r = ArchiveReader::open(&path, &layout("/unsigned", "/ids")).unwrap();
    assert_eq!(r.ids().unwrap(), ["7", "8", "9"]);
    assert_eq!(r.labels().unwrap(), ["1000", "-1", "1002"]);
}

#[test]
fn a_filter_that_is_not_available_is_named_once_at_open() {
    let dir = tempfile::tempdir().unwrap();
    let m = 16;
    // Filter 32752 is no plugin's: the library skips it on write (the crate adds filters as
    // optional), and the file reads as stored.
    let write = |name: &str, direct: bool| {
        h5_file(dir.path(), name, |f| {
            // Through the C library: the crate refuses a filter it cannot find.
            hdf5::sync::sync(|| unsafe {
                use hdf5_sys::{h5d, h5p, h5s, h5z};
                let dcpl = h5p::H5Pcreate(*h5p::H5P_CLS_DATASET_CREATE);
                let chunk = [1u64, m as u64];
                h5p::H5Pset_chunk(dcpl, 2, chunk.as_ptr());
                h5p::H5Pset_filter(dcpl, 32752, h5z::H5Z_FLAG_OPTIONAL, 0, std::ptr::null());
                let dims = [2u64, m as u64];
                let space = h5s::H5Screate_simple(2, dims.as_ptr(), std::ptr::null());
                let name = std::ffi::CString::new("signal").unwrap();
                let id = h5d::H5Dcreate2(
                    f.id(),
                    name.as_ptr(),
                    *hdf5_sys::h5t::H5T_NATIVE_FLOAT,
                    space,
                    h5p::H5P_DEFAULT,
                    dcpl,
                    h5p::H5P_DEFAULT,
                );
                h5s::H5Sclose(space);
                h5p::H5Pclose(dcpl);
                assert!(id >= 0);
                h5d::H5Dclose(id);
            });
            let ds = f.dataset("signal")?;
            let values: Vec<f32> = (0..2 * m).map(|v| v as f32).collect();
            if !direct {
                return ds.write_raw(&values);
            }
            // As a writer that had the plugin stores it: chunks marked as filtered.
            for r in 0..2u64 {
                let bytes: &[u8] = bytemuck::cast_slice(&values[..m]);
                let offset = [r, 0];
                // SAFETY: a live dataset id, a 2-D chunk origin, `bytes` as the chunk.
                let rc = hdf5::sync::sync(|| unsafe {
                    hdf5_sys::h5d::H5Dwrite_chunk(
                        ds.id(),
                        hdf5_sys::h5p::H5P_DEFAULT,
                        0,
                        offset.as_ptr(),
                        bytes.len(),
                        bytes.as_ptr().cast(),
                    )
                });
                assert!(rc >= 0);
            }
            Ok(())
        })
    };
    let skipped = write("skipped.h5", false);
    let r = ArchiveReader::open(&skipped, &signal_only()).unwrap();
    assert_eq!(r.read_records(1, 1).unwrap()[0][0], m as f32);
    let needed = write("needed.h5", true);
    let e = open_err_with(&needed, &signal_only(), false);
    assert!(
        e.contains("`/signal` is compressed with HDF5 filter 32752")
            && e.contains("not available")
            && e.contains("HDF5_PLUGIN_PATH"),
        "{e}"
    );
}

#[test]
fn missing_external_files_and_links_that_do_not_resolve_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let m = 16;
    let raw = dir.path().join("signal.raw");
    let path = h5_file(dir.path(), "external.h5", |f| {
        f.new_dataset::<f32>()
            .shape((2, m))
            .external(raw.to_str().unwrap(), 0, 2 * m * 4)
            .create("signal")?
            .write_raw(&vec![1.5f32; 2 * m])
    });
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    assert_eq!(r.read_records(1, 1).unwrap()[0][3], 1.5);
    drop(r);
    std::fs::remove_file(&raw).unwrap();
    let e = open_err_with(&path, &signal_only(), false);
    assert!(
        e.contains("external raw-data file `") && e.contains("signal.raw`, which does not exist"),
        "{e}"
    );

    let path = h5_file(dir.path(), "links.h5", |f| {
        let g = f.create_group("records")?;
        g.link_soft("/raw/signal", "soft")?;
        g.link_soft("/records/loop_b", "loop_a")?;
        g.link_soft("/records/loop_a", "loop_b")?;
        g.link_external("archive-2025.h5", "/records/signal", "external")?;
        f.link_external("gone.h5", "/records", "elsewhere")?;
        Ok(())
    });
    let layout = |signal: &str| Layout {
        signal: signal.into(),
        ..Layout::default()
    };
    for (signal, want) in [
        (
            "/records/soft",
            "`/records/soft` is a soft link to `/raw/signal`, which does not resolve",
        ),
        (
            "/records/loop_a",
            "`/records/loop_a` is a soft link to `/records/loop_b`, which does",
        ),
        (
            "/records/external",
            "`/records/external` is an external link to `archive-2025.h5:/records/signal`, \
             which does not resolve",
        ),
        (
            "/elsewhere/signal",
            "`/elsewhere/signal` cannot be reached: `/elsewhere` is an external link to \
             `gone.h5:/records`",
        ),
    ] {
        let e = open_err_with(&path, &layout(signal), false);
        assert!(e.contains(want), "{e}");
    }
    // `inspect`'s listing shows them.
    let entries = contents(&path, 20).unwrap();
    let soft = entries.iter().find(|e| e.path == "/records/soft").unwrap();
    assert!(
        soft.kind.starts_with("a soft link to `/raw/signal`"),
        "{soft:?}"
    );
}

/// An IEEE half-precision type (the library has no predefined one).
fn float16() -> hdf5_sys::h5i::hid_t {
    // SAFETY: plain type calls on a copy of a predefined type.
    unsafe {
        use hdf5_sys::h5t::*;
        let t = H5Tcopy(*H5T_IEEE_F32LE);
        H5Tset_fields(t, 15, 10, 5, 0, 10);
        H5Tset_size(t, 2);
        H5Tset_ebias(t, 15);
        t
    }
}

#[test]
fn float16_signals_are_read_through_the_library_and_attribute_errors_quote_once() {
    let dir = tempfile::tempdir().unwrap();
    let values: Vec<f32> = vec![0.5, -2.0, 1.0, 3.25, 0.0, -0.125, 8.0, 1.5];
    let path = dir.path().join("half.h5");
    let file = File::create(&path).unwrap();
    hdf5::sync::sync(|| unsafe {
        use hdf5_sys::{h5a, h5d, h5p, h5s, h5t};
        let half = float16();
        let dims = [2u64, 4];
        let space = h5s::H5Screate_simple(2, dims.as_ptr(), std::ptr::null());
        let name = std::ffi::CString::new("signal").unwrap();
        let ds = h5d::H5Dcreate2(
            file.id(),
            name.as_ptr(),
            half,
            space,
            h5p::H5P_DEFAULT,
            h5p::H5P_DEFAULT,
            h5p::H5P_DEFAULT,
        );
        assert!(ds >= 0);
        let rc = h5d::H5Dwrite(
            ds,
            *h5t::H5T_NATIVE_FLOAT,
            h5s::H5S_ALL,
            h5s::H5S_ALL,
            h5p::H5P_DEFAULT,
            values.as_ptr().cast(),
        );
        assert!(rc >= 0);
        // The sample rate as a float16 attribute: not read, and said so once quoted.
        let scalar = h5s::H5Screate(h5s::H5S_class_t::H5S_SCALAR);
        let attr_name = std::ffi::CString::new("sample_rate_hz").unwrap();
        let a = h5a::H5Acreate2(
            ds,
            attr_name.as_ptr(),
            half,
            scalar,
            h5p::H5P_DEFAULT,
            h5p::H5P_DEFAULT,
        );
        let rate = 2048.0f32;
        h5a::H5Awrite(a, *h5t::H5T_NATIVE_FLOAT, (&rate as *const f32).cast());
        h5a::H5Aclose(a);
        h5s::H5Sclose(scalar);
        h5s::H5Sclose(space);
        h5d::H5Dclose(ds);
        h5t::H5Tclose(half);
    });
    drop(file);
    let r = ArchiveReader::open(&path, &signal_only()).unwrap();
    assert_eq!(r.sample_type(), SampleType::F32);
    let rows = r.read_records(0, 2).unwrap();
    assert_eq!(rows.concat(), values);
    let block = r.read_block(1, 1).unwrap();
    assert_eq!(block[0].to_f32().as_ref(), &values[4..]);
    let e = r.sample_rate_hz().unwrap_err().to_string();
    assert!(
        e.contains("attribute `sample_rate_hz` of `/signal` holds float16") && !e.contains("``"),
        "{e}"
    );
}

#[test]
fn records_lost_to_a_file_that_shrinks_while_it_is_read_are_said_to_be() {
    let dir = tempfile::tempdir().unwrap();
    let m = 4096;
    let path = h5_file(dir.path(), "shrinks.h5", |f| {
        let values = Array2::from_shape_fn((4, m), |(r, i)| (r * m + i) as f32 + 1.0);
        f.new_dataset_builder()
            .with_data(&values)
            .create("signal")
            .map(drop)
    });
    let len = std::fs::metadata(&path).unwrap().len();
    for reads in ["raw", "library"] {
        let copy = dir.path().join(format!("{reads}.h5"));
        std::fs::copy(&path, &copy).unwrap();
        let layout = signal_only();
        let r = if reads == "raw" {
            ArchiveReader::open(&copy, &layout).unwrap()
        } else {
            // Chunks of half a record: no plain-bytes placement, the library reads.
            drop(std::fs::remove_file(&copy));
            let values: Vec<f32> = (0..4 * m).map(|v| v as f32 + 1.0).collect();
            h5_file(dir.path(), &format!("{reads}.h5"), |f| {
                f.new_dataset_builder()
                    .with_data(&Array2::from_shape_vec((4, m), values).unwrap())
                    .chunk((1, m / 2))
                    .create("signal")
                    .map(drop)
            });
            ArchiveReader::open(&copy, &layout).unwrap()
        };
        assert_eq!(r.read_records(3, 1).unwrap()[0][0], (3 * m) as f32 + 1.0);
        // Cut inside the records: what is gone would read as zeros.
        let now = std::fs::metadata(&copy).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(&copy)
            .unwrap()
            .set_len(now.min(len) - (m as u64 * 4 * 3 / 2))
            .unwrap();
        let mut room = vec![0f32; 2 * m];
        for e in [
            r.read_records(2, 2).map(drop).unwrap_err(),
            r.read_block(2, 2).map(drop).unwrap_err(),
            r.read_into(2, 2, &mut room).unwrap_err(),
        ] {
            let e = e.to_string();
            assert!(
                e.contains("the file changed while it was read"),
                "{reads}: {e}"
            );
        }
    }
}
