//! The bad-file corpus: one `diagnose` run over a directory that mixes good archives with every
//! kind of bad one. Each bad file (or record) gets a clear error row and a line on stderr, the
//! good records are all diagnosed, nothing crashes, and the exit code is 2.

mod common;

use common::*;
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
];

/// Writes the bad files (and the good variants) from `good.h5` in `dir`.
fn write_corpus(py: &str, dir: &Path) {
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
    let script = format!(
        r#"
import h5py, numpy as np, shutil, os
d = {dir:?}
good = os.path.join(d, "good.h5")
with h5py.File(good, "r") as f:
    sig = f["records/signal"][()]
    fs = f["records/signal"].attrs["sample_rate_hz"]
    rpm = f["records/input_rpm"][()]
def new(name, signal, rate=True, speed=True, gearbox=(100, 28, 36, 4), n_rpm=None):
    with h5py.File(os.path.join(d, name), "w") as f:
        if gearbox is not None:
            g = f.create_group("gearbox")
            for k, v in zip(["ring_teeth", "sun_teeth", "planet_teeth", "planets"], gearbox):
                if v is not None:
                    g.attrs[k] = v
        s = f.create_dataset("records/signal", data=signal) if not isinstance(signal, tuple) \
            else f.create_dataset("records/signal", shape=signal, dtype="f4", chunks=(1, min(signal[1], 1 << 16)))
        if rate:
            s.attrs["sample_rate_hz"] = fs
        n = s.shape[0] if s.ndim else 0
        if speed:
            f["records/input_rpm"] = np.full(n if n_rpm is None else n_rpm, rpm[0])
# Good variants: NaN and Inf records inside a good file; integer ADC counts.
shutil.copy(good, os.path.join(d, "nan_inside.h5"))
with h5py.File(os.path.join(d, "nan_inside.h5"), "r+") as f:
    s = f["records/signal"]
    s[2, 100] = np.nan
    s[4, 5000] = np.inf
scale = 20000 / np.abs(sig).max()
new("adc_counts.h5", np.round(sig * scale).astype(np.int16))
# Bad files.
new("strings.h5", np.array([["a", "b"], ["c", "d"]], dtype=object).astype(h5py.string_dtype()))
new("rank3.h5", sig[:2].reshape(2, 2, -1))
new("rank1.h5", sig[0])
new("zero_records.h5", np.zeros((0, sig.shape[1]), dtype="f4"))
new("zero_samples.h5", np.zeros((4, 0), dtype="f4"))
new("huge_samples.h5", (2, 10**12))
new("huge_records.h5", (10**12, 1024), speed=False)
new("no_rate.h5", sig[:2], rate=False)
new("no_speed.h5", sig[:2], speed=False)
new("no_sun.h5", sig[:2], gearbox=(100, None, 36, 4))
new("counts.h5", np.concatenate([sig, sig[:1]])[:8], n_rpm=7)
new("other_gearbox.h5", sig[:2], gearbox=(101, 29, 36, 5))
new("rpm_strings.h5", sig[:2], speed=False)
with h5py.File(os.path.join(d, "rpm_strings.h5"), "r+") as f:
    f.create_dataset("records/input_rpm", data=["913", "913"], dtype=h5py.string_dtype())
"#,
        dir = dir.to_str().unwrap()
    );
    run_python(py, &script);
}

fn rows_of<'a>(rows: &'a [Value], name: &str) -> Vec<&'a Value> {
    rows.iter()
        .filter(|r| r["file"].as_str().unwrap().ends_with(&format!("/{name}")))
        .collect()
}

#[test]
fn a_directory_of_good_and_bad_files_gives_complete_rows_and_one_error_per_bad_file() {
    let Some(py) = h5py() else { return };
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
    write_corpus(py, &inputs);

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
        for (a, g) in adc.iter().zip(&good) {
            assert!(a["error"].is_null(), "{a}");
            // Counts are a scaled copy (the ALR sees the scale); the speed found is the same.
            let (ra, rg) = (a["refined_rpm"].as_f64(), g["refined_rpm"].as_f64());
            assert!((ra.unwrap() - rg.unwrap()).abs() < 0.01, "{a}\n{g}");
        }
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
