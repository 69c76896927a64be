//! int16 ADC counts as stored, end to end (issue #14): an int16 archive is read as counts
//! (one read of i16, in-process and through the worker) and diagnosed, on both backends,
//! with rows bit-identical to those of the same counts stored as float32 (what reading
//! int16 gave before: each count converted to f32 on read).

use crate::common;

use common::*;
use hdf5::File;
use ndarray::Array2;
use std::path::Path;

use epicycle::fleet::archive::{ArchiveReader, Layout};
use epicycle::fleet::samples::SampleType;

/// Replaces the archive's signal with `counts`, stored as int16 or as their f32 values,
/// in chunks of several records as `write_archive` stores it, its sample rate kept.
fn store(path: &Path, counts: &Array2<i16>, as_int16: bool) {
    let f = File::open_rw(path).unwrap();
    let g = f.group("records").unwrap();
    let rate: f64 = g
        .dataset("signal")
        .unwrap()
        .attr("sample_rate_hz")
        .unwrap()
        .read_scalar()
        .unwrap();
    g.unlink("signal").unwrap();
    let builder = g
        .new_dataset_builder()
        .chunk((counts.nrows().min(3), counts.ncols()));
    let signal = if as_int16 {
        builder.with_data(counts).create("signal").unwrap()
    } else {
        builder
            .with_data(&counts.mapv(f32::from))
            .create("signal")
            .unwrap()
    };
    signal
        .new_attr::<f64>()
        .shape(())
        .create("sample_rate_hz")
        .unwrap()
        .write_scalar(&rate)
        .unwrap();
}

/// The archive's samples as int16 counts at 8000 counts per peak of its first record.
fn counts_of(path: &Path) -> Array2<i16> {
    let f = File::open(path).unwrap();
    let signal: Array2<f32> = f.dataset("records/signal").unwrap().read_2d().unwrap();
    let peak = signal.row(0).iter().fold(0.0f32, |m, v| m.max(v.abs()));
    signal.mapv(|v| (v / peak * 8000.0).round() as i16)
}

#[test]
fn int16_archives_diagnose_as_their_f32_counts_with_both_readers_and_backends() {
    let root = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.3], 1, 21);
    let (int16_dir, f32_dir) = (root.path().join("int16"), root.path().join("f32"));
    std::fs::create_dir(&int16_dir).unwrap();
    std::fs::create_dir(&f32_dir).unwrap();
    let (base, test, _) = write_fleet(&int16_dir, &config);
    for path in [&base, &test] {
        let counts = counts_of(path);
        let twin = f32_dir.join(path.file_name().unwrap());
        std::fs::copy(path, &twin).unwrap();
        store(path, &counts, true);
        store(&twin, &counts, false);
    }
    // The int16 archive is read as counts, its twin as f32.
    let reader = |p: &Path| ArchiveReader::open(p, &Layout::default()).unwrap();
    assert_eq!(reader(&test).sample_type(), SampleType::I16);
    assert_eq!(
        reader(&f32_dir.join("fleet.h5")).sample_type(),
        SampleType::F32
    );
    let counts = reader(&test).read_block(0, 3).unwrap();
    assert!(matches!(
        counts[0].slice(),
        epicycle::backend::SampleSlice::I16(_)
    ));

    let gpu = matches!(
        epicycle::backend::gpu::GpuContext::new(epicycle::backend::gpu::AdapterChoice::Any),
        Ok(Some(_))
    );
    let backends: &[&str] = if gpu { &["cpu", "gpu"] } else { &["cpu"] };
    let rows = |dir: &Path, extra: &[&str]| {
        let out = diagnose_paths(&dir.join("fleet.h5"), &dir.join("baseline.h5"), extra);
        assert!(out.status.success(), "{extra:?}: {}", stderr(&out));
        stdout(&out).replace(dir.to_str().unwrap(), "DIR")
    };
    for &backend in backends {
        for reader in [&[][..], &["--in-process"][..]] {
            let mut extra = vec!["--backend", backend];
            extra.extend_from_slice(reader);
            let (typed, converted) = (rows(&int16_dir, &extra), rows(&f32_dir, &extra));
            assert!(json_lines(&typed).len() >= 4, "{typed}");
            assert_eq!(typed, converted, "{extra:?}");
        }
    }
}

/// Finding 5 of sweep 21: int16 counts packed with CF `scale_factor`/`add_offset` (as
/// netCDF-4 and ADC loggers write them) diagnose as the float32 values they stand for, against
/// a float32 baseline, with both readers; read as bare counts they gave severe ring faults.
#[test]
fn int16_counts_with_cf_packing_attributes_diagnose_as_their_unpacked_values() {
    let root = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.3], 1, 22);
    let (packed_dir, f32_dir) = (root.path().join("packed"), root.path().join("f32"));
    std::fs::create_dir(&packed_dir).unwrap();
    std::fs::create_dir(&f32_dir).unwrap();
    let (base, test, _) = write_fleet(&packed_dir, &config);
    let counts = counts_of(&test);
    // Unpacked, the counts are the records' own values (to within a count), offset by a
    // constant the mean removal takes away.
    let peak = {
        let f = File::open(&test).unwrap();
        let signal: Array2<f32> = f.dataset("records/signal").unwrap().read_2d().unwrap();
        signal.row(0).iter().fold(0.0f32, |m, v| m.max(v.abs()))
    };
    let (scale, offset) = (f64::from(peak) / 8000.0, 0.125);
    store(&test, &counts, true);
    let signal = File::open_rw(&test)
        .unwrap()
        .dataset("records/signal")
        .unwrap();
    for (name, v) in [("scale_factor", scale), ("add_offset", offset)] {
        signal
            .new_attr::<f64>()
            .shape(())
            .create(name)
            .unwrap()
            .write_scalar(&v)
            .unwrap();
    }
    drop(signal);
    // The twin holds the unpacked values as float32; both share the float32 baseline.
    let twin = f32_dir.join("fleet.h5");
    std::fs::copy(&test, &twin).unwrap();
    {
        let f = File::open_rw(&twin).unwrap();
        let g = f.group("records").unwrap();
        let rate: f64 = g
            .dataset("signal")
            .unwrap()
            .attr("sample_rate_hz")
            .unwrap()
            .read_scalar()
            .unwrap();
        g.unlink("signal").unwrap();
        let values = counts.mapv(|c| (f64::from(c) * scale + offset) as f32);
        let s = g
            .new_dataset_builder()
            .with_data(&values)
            .create("signal")
            .unwrap();
        s.new_attr::<f64>()
            .shape(())
            .create("sample_rate_hz")
            .unwrap()
            .write_scalar(&rate)
            .unwrap();
    }
    std::fs::copy(&base, f32_dir.join("baseline.h5")).unwrap();
    let reader = ArchiveReader::open(&test, &Layout::default()).unwrap();
    assert_eq!(reader.sample_type(), SampleType::F32);
    let rows = |dir: &Path, extra: &[&str]| {
        let out = diagnose_paths(&dir.join("fleet.h5"), &dir.join("baseline.h5"), extra);
        assert!(out.status.success(), "{extra:?}: {}", stderr(&out));
        stdout(&out).replace(dir.to_str().unwrap(), "DIR")
    };
    for extra in [&[][..], &["--in-process"][..]] {
        let (packed, plain) = (rows(&packed_dir, extra), rows(&f32_dir, extra));
        let lines = json_lines(&packed);
        assert!(lines.len() >= 4, "{packed}");
        // The baseline's healthy records stay healthy: counts against floats did not.
        assert!(lines.iter().any(|r| r["location"] == "healthy"), "{packed}");
        assert_eq!(packed, plain, "{extra:?}");
    }
}
