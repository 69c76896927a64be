//! `epicycle diagnose` end to end, through the real binary, on synthetic archives with known
//! faults.

use crate::common;

use common::*;
use epicycle::method::geometry::GearboxSpec;

#[test]
fn locates_moderate_and_large_faults_and_leaves_healthy_records_alone() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.2, 0.5], 2, 11);
    let (base, test, truth) = write_fleet(dir.path(), &config);
    let out = diagnose_paths(&test, &base, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), truth.len());
    for (row, t) in rows.iter().zip(&truth) {
        let want = t.fault.map_or("healthy", |f| f.name());
        assert_eq!(row["label"], t.label.as_str());
        assert_eq!(row["location"], want, "record {}: {row}", t.id);
        let alr = &row["alr"];
        // The wrong hypotheses stay near 0, as in the paper.
        for h in ["ring", "sun", "planet"] {
            if h != want {
                assert!(alr[h].as_f64().unwrap() < 0.2, "record {} {h}: {row}", t.id);
            }
        }
        if t.fault.is_some() {
            assert_ne!(row["severity"], "none");
        } else {
            assert_eq!(row["severity"], "none");
        }
        // The speed is refined from the record, not taken from the ±1 % guess.
        let refined = row["refined_rpm"].as_f64().unwrap();
        assert!(
            (refined / t.true_rpm - 1.0).abs() < 1e-4,
            "{refined} vs {}",
            t.true_rpm
        );
    }
}

#[test]
fn larger_faults_give_larger_alr() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.2, 0.5], 1, 5);
    let (base, test, truth) = write_fleet(dir.path(), &config);
    let out = diagnose_paths(&test, &base, &[]);
    let rows = json_lines(&stdout(&out));
    for f in ["ring", "sun", "planet"] {
        let alr_at = |d: f64| {
            rows.iter()
                .zip(&truth)
                .find(|(_, t)| t.fault.map(|x| x.name()) == Some(f) && t.depth == d)
                .map(|(r, _)| r["alr"][f].as_f64().unwrap())
                .unwrap()
        };
        assert!(alr_at(0.5) > alr_at(0.2), "{f}");
    }
}

#[test]
fn writes_json_csv_and_hdf5_reports() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 3);
    let (base, test, truth) = write_fleet(dir.path(), &config);
    for ext in ["json", "csv", "h5"] {
        let report = dir.path().join(format!("report.{ext}"));
        let out = epicycle(&[
            "diagnose",
            test.to_str().unwrap(),
            "--baseline",
            base.to_str().unwrap(),
            "--output",
            report.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{ext}: {}", stderr(&out));
        assert!(report.exists());
        // The three share report.summary.json, which a run does not take from another
        // report's: the next one would be refused.
        std::fs::remove_file(dir.path().join("report.summary.json")).unwrap();
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    }
    let json = std::fs::read_to_string(dir.path().join("report.json")).unwrap();
    assert_eq!(json_lines(&json).len(), truth.len());
    let csv = std::fs::read_to_string(dir.path().join("report.csv")).unwrap();
    let mut lines = csv.lines();
    assert!(lines.next().unwrap().starts_with("file,record,id,label"));
    assert_eq!(lines.count(), truth.len());

    let Some(py) = h5py() else { return };
    let script = format!(
        "import h5py\nf = h5py.File('{}', 'r')\ng = f['report']\n\
         print(len(g['record']), g.attrs['ring_teeth'], g.attrs['threshold_severe'], \
         g['location'].asstr()[-1], 'alr_planet' in g and 'envelope_sun' in g)",
        dir.path().join("report.h5").display()
    );
    let text = run_python(py, &script);
    assert_eq!(
        text.split_whitespace().collect::<Vec<_>>(),
        [&truth.len().to_string(), "100", "1.09", "planet", "True"]
    );
}

#[test]
fn bad_records_are_reported_and_the_rest_is_diagnosed() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 9);
    let fleet = config.generate().unwrap();
    let base = dir.path().join("baseline.h5");
    epicycle::simulate::synth::write_records(&base, &config, &fleet.baseline).unwrap();
    let mut records = fleet.test.clone();
    records[1].signal[100] = f64::NAN;
    records[2].signal[7] = f64::INFINITY;
    records[3].input_rpm = -5.0;
    let test = dir.path().join("bad.h5");
    epicycle::simulate::synth::write_records(&test, &config, &records).unwrap();
    let out = diagnose_paths(&test, &base, &[]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), records.len(), "every record gets a row");
    let err = stderr(&out);
    assert!(err.contains("record 1: sample 100 is NaN"), "{err}");
    assert!(err.contains("record 2: sample 7 is inf"), "{err}");
    assert!(err.contains("record 3: input speed -5"), "{err}");
    assert!(rows[1]["error"].as_str().unwrap().contains("non-finite"));
    assert_eq!(rows[0]["location"], "healthy");
    assert_eq!(rows.last().unwrap()["location"], "planet");
}

#[test]
fn short_records_and_slow_sampling_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[], 1, 2);
    let (base, _, _) = write_fleet(dir.path(), &config);
    let g = GearboxSpec::paper_simulation();
    // 0.34 s at 12 kHz: 2.9 Hz resolution, far coarser than fc = 15.2 Hz allows.
    let short = dir.path().join("short.h5");
    write_signals(
        &short,
        &g,
        12_000.0,
        &[vec![0.1; 4096], vec![0.2; 4096]],
        913.0,
    );
    let out = diagnose_paths(&short, &base, &[]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("record 0: record too short to resolve the carrier sidebands"),
        "{err}"
    );
    assert!(err.contains("record 1:"), "{err}");

    // 6 kHz cannot hold the third mesh harmonic (4.6 kHz) and its sidebands.
    let slow = dir.path().join("slow.h5");
    let signal: Vec<f64> = (0..1 << 16).map(|k| (k as f64 * 0.37).sin()).collect();
    write_signals(&slow, &g, 6_000.0, &[signal], 913.0);
    let out = diagnose_paths(&slow, &base, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("too low for mesh harmonic 3"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn missing_datasets_wrong_rank_and_other_gearbox_are_file_errors() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 4);
    let (base, test, truth) = write_fleet(dir.path(), &config);

    // A baseline of another gear set.
    let other_cfg = epicycle::simulate::synth::FleetConfig {
        gearbox: GearboxSpec::new(84, 28, 28, 4),
        nominal_rpm: 350.0,
        ..config.clone()
    };
    let other_dir = dir.path().join("other");
    std::fs::create_dir(&other_dir).unwrap();
    let (other_base, _, _) = write_fleet(&other_dir, &other_cfg);
    let out = diagnose_paths(&test, &other_base, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("differs from the records' Na=100"),
        "{}",
        stderr(&out)
    );

    // A missing signal dataset is named.
    let out = diagnose_paths(&test, &base, &["--signal-dataset", "/records/nothing"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("/records/nothing"),
        "{}",
        stderr(&out)
    );

    let not_h5 = dir.path().join("not.h5");
    std::fs::write(&not_h5, b"this is not hdf5").unwrap();
    let out = epicycle(&[
        "diagnose",
        not_h5.to_str().unwrap(),
        test.to_str().unwrap(),
        "--baseline",
        base.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), 1 + truth.len());
    // Rows come in canonical order (path as text): fleet.h5's records, then not.h5's row.
    let bad = rows.last().unwrap();
    assert!(bad["record"].is_null());
    assert!(bad["error"].as_str().unwrap().contains("not.h5"));
    assert_eq!(rows[rows.len() - 2]["location"], "planet");

    // Wrong rank: a 1-D signal.
    let rank1 = dir.path().join("rank1.h5");
    write_odd_archive(&rank1, 1, |records| {
        records
            .new_dataset_builder()
            .with_data(&vec![0.0f64; 65536])
            .create("signal")
    });
    let out = diagnose_paths(&rank1, &base, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("`/records/signal` has rank 1, expected 2"),
        "{}",
        stderr(&out)
    );
}

/// Writes an archive of the paper's gear set with the hdf5 crate, its `/records/signal` made
/// by `signal` (then given a 12 kHz rate) and `records` input speeds of 913 rpm.
fn write_odd_archive(
    path: &std::path::Path,
    records: usize,
    signal: impl FnOnce(&hdf5::Group) -> hdf5::Result<hdf5::Dataset>,
) {
    let f = hdf5::File::create(path).unwrap();
    let g = f.create_group("gearbox").unwrap();
    for (name, teeth) in [
        ("ring_teeth", 100i64),
        ("sun_teeth", 28),
        ("planet_teeth", 36),
        ("planets", 4),
    ] {
        let a = g.new_attr::<i64>().shape(()).create(name).unwrap();
        a.write_scalar(&teeth).unwrap();
    }
    let rec = f.create_group("records").unwrap();
    let d = signal(&rec).unwrap();
    let a = d
        .new_attr::<f64>()
        .shape(())
        .create("sample_rate_hz")
        .unwrap();
    a.write_scalar(&12_000.0).unwrap();
    rec.new_dataset_builder()
        .with_data(&vec![913.0f64; records])
        .create("input_rpm")
        .unwrap();
}

#[test]
fn geometry_that_cannot_be_equally_spaced_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[], 1, 2);
    let (base, test, _) = write_fleet(dir.path(), &config);
    let out = diagnose_paths(
        &test,
        &base,
        &[
            "--ring",
            "100",
            "--sun",
            "29",
            "--planet",
            "35",
            "--planets",
            "4",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("cannot be equally spaced"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn reads_an_archive_written_by_h5py() {
    let Some(py) = h5py() else { return };
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 8);
    let (base, test, truth) = write_fleet(dir.path(), &config);
    // Rewrite the fleet the way a user's h5py script would: float64, int8 tooth counts,
    // vlen strings, no rpm dataset (given on the command line instead).
    let copy = dir.path().join("from_h5py.h5");
    let script = format!(
        "import h5py, numpy as np\nsrc = h5py.File('{src}', 'r')\nf = h5py.File('{dst}', 'w')\n\
         g = f.create_group('gearbox')\nfor k in ['ring_teeth','sun_teeth','planet_teeth','planets']:\n\
         \x20   g.attrs[k] = np.int8(src['gearbox'].attrs[k])\n\
         d = f.create_dataset('records/signal', data=src['records/signal'][...].astype('f8'))\n\
         d.attrs['sample_rate_hz'] = 12000\n\
         f.create_dataset('records/id', data=[s for s in src['records/id'].asstr()], dtype=h5py.string_dtype())\n",
        src = test.display(),
        dst = copy.display()
    );
    run_python(py, &script);
    let out = diagnose_paths(&copy, &base, &["--input-rpm", "913"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), truth.len());
    assert_eq!(rows[0]["id"], "rec-0000");
    assert!(rows[0]["label"].is_null());
    assert_eq!(rows.last().unwrap()["location"], "planet");
}

#[test]
fn absurd_dimensions_are_refused_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[], 1, 2);
    let (base, _, _) = write_fleet(dir.path(), &config);
    // A chunked dataset claiming 10^12 samples per record, never written (no disk used).
    let huge = dir.path().join("huge.h5");
    write_odd_archive(&huge, 2, |records| {
        records
            .new_dataset::<f32>()
            .chunk((1, 1 << 20))
            .shape((2, 1_000_000_000_000))
            .create("signal")
    });
    let out = diagnose_paths(&huge, &base, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("claims 1000000000000 samples"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn diagnoses_every_archive_of_a_directory() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 6);
    let (base, test, truth) = write_fleet(dir.path(), &config);
    let fleet_dir = dir.path().join("fleet");
    std::fs::create_dir_all(fleet_dir.join("turbine-2")).unwrap();
    std::fs::copy(&test, fleet_dir.join("turbine-1.h5")).unwrap();
    std::fs::copy(&test, fleet_dir.join("turbine-2/2026-12.h5")).unwrap();
    std::fs::write(fleet_dir.join("notes.txt"), b"not an archive").unwrap();
    let out = diagnose_paths(&fleet_dir, &base, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), 2 * truth.len());
    assert!(rows[0]["file"].as_str().unwrap().ends_with("turbine-1.h5"));
    assert!(rows.last().unwrap()["file"]
        .as_str()
        .unwrap()
        .ends_with("2026-12.h5"));
    // A glob that matches nothing is an error; the rest still runs.
    let out = epicycle(&[
        "diagnose",
        fleet_dir.join("nothing-*.h5").to_str().unwrap(),
        test.to_str().unwrap(),
        "--baseline",
        base.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("pattern matches no file"),
        "{}",
        stderr(&out)
    );
    // Every record, and the pattern's own error row.
    let rows = json_lines(&stdout(&out));
    assert_eq!(rows.len(), truth.len() + 1);
    assert_eq!(
        rows.iter()
            .filter(|r| r["error"]
                .as_str()
                .is_some_and(|e| e.contains("pattern matches no file")))
            .count(),
        1,
        "{rows:?}"
    );
}

#[test]
fn inspect_shows_the_layout_and_what_diagnose_would_read() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-box/fleet.h5");
    let out = epicycle(&["inspect", data.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for want in [
        "/records/signal",
        "floats [11 × 65536]",
        "sample_rate_hz",
        "11 records × 65536 samples at 12000 Hz",
        "gear set Na=100 Ns=28 Np=36 P=4",
        "records can be diagnosed",
    ] {
        assert!(text.contains(want), "missing {want:?} in:\n{text}");
    }
    // Too short a record for the carrier sidebands is said plainly.
    let dir = tempfile::tempdir().unwrap();
    let short = dir.path().join("short.h5");
    write_signals(
        &short,
        &GearboxSpec::paper_simulation(),
        12_000.0,
        &[vec![0.0; 4096]],
        913.0,
    );
    let out = epicycle(&["inspect", short.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stdout(&out).contains("cannot be diagnosed"),
        "{}",
        stdout(&out)
    );
}

/// `inspect` says what `diagnose` would do with the same settings: with the harmonics chosen
/// from the baseline (the default) a list in the settings that reaches past the Nyquist
/// frequency is not used, so both accept the file; with `choose = "fixed"` both refuse it. A
/// speed that is not a number is said, not left out of the range.
#[test]
fn inspect_judges_settings_and_speeds_as_diagnose_does() {
    let dir = tempfile::tempdir().unwrap();
    let config = fleet_config(&[0.5], 1, 35);
    let fleet = config.generate().unwrap();
    let mut records = fleet.test.clone();
    records[1].input_rpm = f64::NAN;
    let (base, test) = (dir.path().join("baseline.h5"), dir.path().join("fleet.h5"));
    epicycle::simulate::synth::write_records(&base, &config, &fleet.baseline).unwrap();
    epicycle::simulate::synth::write_records(&test, &config, &records).unwrap();
    for (choose, accepted) in [("auto", true), ("fixed", false)] {
        let settings = dir.path().join(format!("{choose}.toml"));
        std::fs::write(
            &settings,
            format!("[model]\nmesh_harmonics = [1, 2, 40]\n[harmonics]\nchoose = \"{choose}\"\n"),
        )
        .unwrap();
        let settings = settings.to_str().unwrap();
        let inspect = epicycle(&["inspect", test.to_str().unwrap(), "--gearbox", settings]);
        let text = stdout(&inspect);
        assert_eq!(
            text.contains("records can be diagnosed"),
            accepted,
            "{choose}: {text}"
        );
        let out = diagnose_paths(&test, &base, &["--gearbox", settings]);
        let diagnosed = json_lines(&stdout(&out))
            .iter()
            .filter(|r| r.get("location").is_some())
            .count();
        assert_eq!(diagnosed > 0, accepted, "{choose}: {}", stderr(&out));
        if accepted {
            assert!(
                text.contains(
                    "1 of the records' speeds are not a positive number (record 1: NaN rpm)"
                ),
                "{text}"
            );
        }
    }
}

/// A gear set given on the command line or in a settings file that differs from an archive's
/// own `/gearbox` is used, and said, for the records and the baseline archive alike: a
/// settings file meant for one box silently planned another's (its sun faults read planet).
#[test]
fn a_gear_set_given_over_an_archives_own_is_said() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = fleet_config(&[0.5], 1, 37);
    config.gearbox = GearboxSpec::new(96, 24, 36, 4);
    let (base, test, _) = write_fleet(dir.path(), &config);
    let out = diagnose_paths(&test, &base, &PAPER_GEAR);
    let err = stderr(&out);
    for file in [&test, &base] {
        let want = format!(
            "{}: its `/gearbox` is Na=96 Ns=24 Np=36 P=4, but the gear set given",
            file.display()
        );
        assert!(err.contains(&want), "missing {want:?} in:\n{err}");
    }
    // The archive's own gear set given again is no override.
    let own = [
        "--ring",
        "96",
        "--sun",
        "24",
        "--planet",
        "36",
        "--planets",
        "4",
    ];
    let err = stderr(&diagnose_paths(&test, &base, &own));
    assert!(!err.contains("its `/gearbox` is"), "{err}");
    let inspect = stdout(&epicycle(
        &[&["inspect", test.to_str().unwrap()][..], &PAPER_GEAR].concat(),
    ));
    assert!(
        inspect.contains("warning: ") && inspect.contains("its `/gearbox` is"),
        "{inspect}"
    );
}

/// A report that cannot be written is refused before any record is read, naming the report
/// and why; an archive or baseline that is not there is said to be missing, once.
#[test]
fn missing_output_folders_and_missing_files_are_named_plainly() {
    let dir = tempfile::tempdir().unwrap();
    let (fleet, base) = paper_box();
    let (fleet, base) = (fleet.to_str().unwrap(), base.to_str().unwrap());
    let report = dir.path().join("no-such-folder").join("report.json");
    let out = epicycle(&[
        "diagnose",
        fleet,
        "--baseline",
        base,
        "--output",
        report.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains(&format!("cannot write the report {}", report.display()))
            && err.contains("no-such-folder does not exist"),
        "{err}"
    );
    assert!(
        !err.contains("mesh harmonics chosen"),
        "it read the baseline first: {err}"
    );
    // The same for the other commands that write a file.
    let nowhere = dir.path().join("no-such-folder");
    let at = |name: &str| nowhere.join(name).to_str().unwrap().to_string();
    for (args, what) in [
        (
            vec!["baseline", "build", base, "--output", &at("b.json")],
            "the baseline",
        ),
        (
            vec!["simulate", "--duration", "0.2", "--output", &at("s.h5")],
            "the archive",
        ),
    ] {
        let out = epicycle(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = stderr(&out);
        assert!(
            err.contains(&format!("cannot write {what}")) && err.contains("does not exist"),
            "{args:?}: {err}"
        );
    }

    let missing = dir.path().join("missing.h5");
    let missing = missing.to_str().unwrap();
    for extra in [&[][..], &["--in-process"][..]] {
        let mut args = vec![
            "diagnose",
            "--quiet",
            "--format",
            "json",
            "--baseline",
            base,
            missing,
        ];
        args.extend(extra);
        let out = epicycle(&args);
        assert_eq!(out.status.code(), Some(2));
        let rows = json_lines(&stdout(&out));
        assert_eq!(rows.len(), 1, "{rows:?}");
        let e = rows[0]["error"].as_str().unwrap();
        assert_eq!(
            e,
            format!("{missing}: No such file or directory (os error 2)"),
            "{extra:?}"
        );

        let mut args = vec!["diagnose", "--quiet", fleet, "--baseline", missing];
        args.extend(extra);
        let err = stderr(&epicycle(&args));
        let want = format!("baseline {missing}: {missing}: No such file or directory (os error 2)");
        assert!(
            err.contains(&want) && err.matches("No such file").count() == 1,
            "{err}"
        );
    }
}

/// A negative number is a value, not a flag: it reaches the option's own check, and where it
/// is valid (an SNR in dB) it is used.
#[test]
fn negative_numbers_are_values() {
    let (fleet, base) = paper_box();
    let (fleet, base) = (fleet.to_str().unwrap(), base.to_str().unwrap());
    let out = epicycle(&[
        "diagnose",
        fleet,
        "--baseline",
        base,
        "--alarm",
        "-1",
        "--quiet",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("need 0 ≤ alarm") && !err.contains("baseline"),
        "{err}"
    );
    let dir = tempfile::tempdir().unwrap();
    let out = epicycle(&[
        "synth",
        "--snr-db",
        "-5",
        "--samples",
        "16384",
        "--output-dir",
        dir.path().to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dir.path().join("fleet.h5").exists());
}
