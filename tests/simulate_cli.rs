//! `simulate`, `calibrate` and `diagnose --plot` through the binary, as a user would.

use crate::common;

use common::{epicycle, stderr};

/// `epicycle diagnose ARGS --format json --backend cpu`, which must succeed: its rows.
fn diagnose_json(args: &[&str]) -> Vec<serde_json::Value> {
    let mut all = vec!["diagnose"];
    all.extend_from_slice(args);
    all.extend(["--format", "json", "--backend", "cpu"]);
    let o = epicycle(&all);
    assert!(o.status.success(), "{}", stderr(&o));
    common::json_lines(&common::stdout(&o))
}

/// `calibrate` through the binary on a user's gearbox file (the paper's planetary stage
/// alone), then `diagnose --gearbox` with the file it wrote, as a user would. At 3 s records
/// the ring's 10 % and 40 % runs separate and the sun's do not (its 40 % run stays under the
/// alarm, docs/study-paper.md): the ring gets its own grades, the sun is reported as not
/// calibrated (exit 2), and the file is still written. Diagnosing the kept archives with that
/// file grades the ring's 40 % run severe, which the paper's default thresholds call moderate.
#[test]
fn calibrate_writes_per_location_thresholds_that_diagnose_uses() {
    let dir = tempfile::tempdir().unwrap();
    let file = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    std::fs::write(
        file("box.toml"),
        "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n\n\
         [simulation]\ninput_rpm = 913\n\n[comb]\nfloor_gate = 4.0\n",
    )
    .unwrap();
    let calibrate = |extra: &[&str], out: &str| {
        // One record per case keeps it short; the grades then sit on the runs' own ALRs.
        let mut args = vec![
            "calibrate",
            "--backend",
            "cpu",
            "--records",
            "1",
            "--gearbox",
        ];
        let gearbox = file("box.toml");
        let out = file(out);
        args.extend([gearbox.as_str(), "--output", out.as_str()]);
        args.extend_from_slice(extra);
        epicycle(&args)
    };
    let o = calibrate(
        &[
            "--locations",
            "ring,sun",
            "--duration",
            "3",
            "--keep",
            &file("runs"),
        ],
        "thresholds.toml",
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // The table of the runs, diagnosed with the default and with the calibrated thresholds.
    assert!(
        err.contains("| ring | 40 % |") && err.contains("| sun | 10 % |"),
        "{err}"
    );
    assert!(
        !err.contains("| planet |"),
        "only the chosen locations run: {err}"
    );
    assert!(err.contains("found, calibrated thresholds"), "{err}");
    assert!(err.contains("error: sun not calibrated"), "{err}");

    let text = std::fs::read_to_string(file("thresholds.toml")).unwrap();
    let table: toml::Table = text.parse().unwrap();
    let t = &table["thresholds"];
    let ring = &t["ring"];
    assert!(t.get("sun").is_none(), "{text}");
    assert!(text.contains("# sun: not calibrated"), "{text}");
    // The settings the thresholds were calibrated with travel with them.
    assert_eq!(table["comb"]["floor_gate"].as_float(), Some(4.0), "{text}");
    assert_eq!(
        table["simulation"]["input_rpm"].as_integer(),
        Some(913),
        "{text}"
    );
    let (alarm, moderate, severe) = (
        t["alarm"].as_float().unwrap(),
        ring["moderate"].as_float().unwrap(),
        ring["severe"].as_float().unwrap(),
    );
    assert!(
        0.0 < alarm && alarm < moderate && moderate < severe,
        "{text}"
    );

    let runs = |name: &str| format!("{}/{name}.h5", file("runs"));
    let inputs = [runs("healthy"), runs("ring-10"), runs("ring-40")];
    let mut args = vec!["--baseline".to_string(), runs("baseline")];
    args.extend(inputs.iter().cloned());
    let with = |extra: &[&str]| {
        let mut all: Vec<&str> = extra.to_vec();
        all.extend(args.iter().map(String::as_str));
        diagnose_json(&all)
    };
    let calibrated = with(&["--gearbox", &file("thresholds.toml")]);
    let by_file = |rows: &[serde_json::Value], name: &str| {
        rows.iter()
            .find(|r| {
                r["file"]
                    .as_str()
                    .unwrap()
                    .ends_with(&format!("/{name}.h5"))
            })
            .unwrap_or_else(|| panic!("no {name} row in {rows:?}"))
            .clone()
    };
    let grade = |rows: &[serde_json::Value], name: &str| {
        let r = by_file(rows, name);
        (
            r["location"].as_str().unwrap().to_string(),
            r["severity"].as_str().unwrap().to_string(),
        )
    };
    let pair = |l: &str, s: &str| (l.to_string(), s.to_string());
    let healthy: Vec<&serde_json::Value> = calibrated
        .iter()
        .filter(|r| r["file"].as_str().unwrap().ends_with("/healthy.h5"))
        .collect();
    assert_eq!(
        healthy.len(),
        3,
        "calibrate simulates 3 healthy test records"
    );
    for r in healthy {
        assert_eq!(r["location"], "healthy", "{r}");
    }
    assert_eq!(grade(&calibrated, "ring-10"), pair("ring", "incipient"));
    assert_eq!(grade(&calibrated, "ring-40"), pair("ring", "severe"));
    // The grades are the runs' own ALRs (reported to 6 decimals).
    let ring_alr = |name: &str| by_file(&calibrated, name)["alr"]["ring"].as_f64().unwrap();
    assert!((ring_alr("ring-10") - moderate).abs() < 1e-6, "{text}");
    assert!((ring_alr("ring-40") - severe).abs() < 1e-6, "{text}");
    // The same archives under the paper's thresholds: the 40 % run is only moderate.
    let default = with(&[]);
    assert_eq!(grade(&default, "ring-40"), pair("ring", "moderate"));

    // Nothing calibrated at all (1 s records, too short for either location): refused, and
    // no file is written.
    let o = calibrate(
        &[
            "--locations",
            "sun,planet",
            "--duration",
            "1.0",
            "--sample-rate",
            "12000",
        ],
        "none.toml",
    );
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("no location could be calibrated"), "{err}");
    assert!(!dir.path().join("none.toml").exists());
}

/// As a new user would, at the settings (the paper's two-stage box, 10 s records at
/// 20 kHz, 10 dB SNR): `simulate` a healthy baseline and sun faults at 35 % and 65 %, then
/// `diagnose`. Both are named `sun`: with the harmonics chosen from the baseline and the sun
/// lines 1/63 order from planet lines scored as shared lines (issue #7). With harmonics 1-3
/// and only exclusive lines, one sun line clears the gate at 35 % (docs/study-paper.md, fourth
/// pass); `[comb] resolution_bins = 2` keeps those lines exclusive.
#[test]
fn simulated_sun_faults_stand_out_under_the_sun_hypothesis_at_10_db() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let sim = |extra: &[&str], out: &str| {
        let mut args = vec![
            "simulate",
            "--duration",
            "10",
            "--sample-rate",
            "20000",
            "--snr-db",
            "10",
        ];
        args.extend_from_slice(extra);
        let out = path(out);
        args.extend(["--output", out.as_str()]);
        let o = epicycle(&args);
        assert!(o.status.success(), "{}", stderr(&o));
    };
    // Side by side: each faulty run integrates one record on one core.
    std::thread::scope(|s| {
        s.spawn(|| sim(&["--fault", "none", "--records", "2"], "base.h5"));
        s.spawn(|| {
            sim(
                &["--fault", "sun", "--stiffness-loss", "0.35", "--seed", "7"],
                "sun35.h5",
            )
        });
        sim(
            &["--fault", "sun", "--stiffness-loss", "0.65", "--seed", "7"],
            "sun65.h5",
        );
    });
    let rows = diagnose_json(&[
        "--baseline",
        &path("base.h5"),
        &path("sun35.h5"),
        &path("sun65.h5"),
    ]);
    assert_eq!(rows.len(), 2, "{rows:?}");

    let alr = |r: &serde_json::Value, h: &str| r["alr"][h].as_f64().unwrap();
    for r in &rows {
        let sun = alr(r, "sun");
        assert!(sun > 0.2, "{r}");
        assert!(sun > 4.0 * alr(r, "ring").max(alr(r, "planet")), "{r}");
    }
    let lines = |r: &serde_json::Value| r["lines"]["sun"]["exclusive"].as_u64().unwrap();
    // With the harmonics chosen from the baseline (the default since issue #7: 1, 4 and 5
    // here) and the shared lines scored, both faults are named `sun` at these settings.
    for r in &rows {
        assert_eq!(r["location"], "sun", "{r}");
        assert_ne!(r["severity"], "none", "{r}");
    }
    assert_ne!(rows[1]["severity"], "none", "{}", rows[1]);
    assert!(lines(&rows[1]) >= 3, "{}", rows[1]);
    // The signature grows with the loss in lines above the gate (the ALR, a mean over those
    // lines, need not: one strong line at 35 % can out-average ten at 65 %).
    assert!(lines(&rows[1]) > lines(&rows[0]), "{rows:?}");
    // The finer comb keeps the 35 % fault's harmonic-3 lines: located at the sun.
    let toml = path("fine.toml");
    std::fs::write(
        &toml,
        "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n\n\
         [comb]\nresolution_bins = 2\n",
    )
    .unwrap();
    let fine = diagnose_json(&[
        "--gearbox",
        &toml,
        "--baseline",
        &path("base.h5"),
        &path("sun35.h5"),
    ]);
    assert_eq!(fine[0]["location"], "sun", "{}", fine[0]);
    assert!(
        lines(&fine[0]) >= 3 && lines(&fine[0]) > lines(&rows[0]),
        "{}",
        fine[0]
    );
}

/// `diagnose --plot` draws Figs 9 and 10 for every record of every input, named by file
/// stem and record index, and `--plot-records` caps the records drawn per file.
#[test]
fn plot_draws_every_record_up_to_the_cap() {
    let (fleet, base) = common::paper_box();
    let dir = tempfile::tempdir().unwrap();
    let figs = dir.path().join("figs");
    let o = common::diagnose_paths(
        &fleet,
        &base,
        &["--plot", figs.to_str().unwrap(), "--plot-records", "3"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let names: Vec<String> = std::fs::read_dir(&figs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    // Each figure is a PNG and an SVG whose panels are titled with the record's name.
    let figure = |name: &str, title: &str| {
        let png = std::fs::read(figs.join(format!("{name}.png")))
            .unwrap_or_else(|e| panic!("{name}.png: {e} (have {names:?})"));
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}.png");
        let svg = std::fs::read_to_string(figs.join(format!("{name}.svg")))
            .unwrap_or_else(|e| panic!("{name}.svg: {e} (have {names:?})"));
        assert!(
            svg.starts_with("<svg") || svg.starts_with("<?xml"),
            "{name}.svg"
        );
        assert!(svg.contains(title), "{name}.svg has no title {title:?}");
    };
    for i in 0..3 {
        let record = format!("fleet-r{i}");
        figure(
            &format!("{record}-fig9-raw-spectrum"),
            &format!("raw spectrum, {record}"),
        );
        for f in ["ring", "sun", "planet"] {
            figure(
                &format!("{record}-fig10-comb-{f}"),
                &format!("{f} comb, {record}"),
            );
        }
    }
    assert!(
        !names.iter().any(|n| n.starts_with("fleet-r3-")),
        "{names:?}"
    );
}

/// An integration that cannot converge (a tolerance far below what the step budget allows)
/// says so, exits non-zero, and leaves a file already at the output path as it was.
#[test]
fn simulate_that_cannot_converge_says_so_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.h5");
    std::fs::write(&out, "an earlier run").unwrap();
    let o = epicycle(&[
        "simulate",
        "--fault",
        "none",
        "--duration",
        "0.1",
        "--sample-rate",
        "12000",
        "--rtol",
        "1e-13",
        "--output",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains("did not converge") && err.contains("nothing was written"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier run");
}

/// Sizes past what one record may hold are refused by name before anything is allocated
/// (these once aborted on a failed allocation or panicked on a capacity overflow).
/// `--faulty-planet` names the planet of a planet fault; given with another fault it was
/// ignored without a word.
#[test]
fn a_faulty_planet_without_a_planet_fault_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sun.h5");
    let o = epicycle(&[
        "simulate",
        "--fault",
        "sun",
        "--faulty-planet",
        "1",
        "--duration",
        "0.3",
        "--output",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--faulty-planet 1 is for --fault planet"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
}

#[test]
fn oversized_records_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let (s, st, sx) = (path("s.h5"), path("st"), path("sx"));
    let runs: [(Vec<&str>, &str); 6] = [
        (
            vec![
                "simulate",
                "--output",
                &s,
                "--duration",
                "0.3",
                "--sample-rate",
                "1e300",
            ],
            "`sample_rate`",
        ),
        (
            vec![
                "simulate",
                "--output",
                &s,
                "--duration",
                "0.3",
                "--sample-rate",
                "1e12",
            ],
            "`sample_rate`",
        ),
        (
            vec!["calibrate", "--sample-rate", "1e19", "--duration", "0.3"],
            "`sample_rate`",
        ),
        (
            vec![
                "study",
                "paper",
                "--output",
                &st,
                "--sample-rate",
                "1e300",
                "--duration",
                "0.3",
            ],
            "`sample_rate`",
        ),
        (
            vec!["synth", "--output-dir", &sx, "--samples", "4294967296"],
            "`samples`",
        ),
        (
            vec!["bench", "--records", "1", "--samples", "4294967296"],
            "`samples`",
        ),
    ];
    for (args, want) in runs {
        let o = epicycle(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    assert!(!dir.path().join("s.h5").exists() && !dir.path().join("sx").exists());
}

/// Fleets that would be unusable (infinite or NaN samples, no record) are refused with the
/// option named, by `synth` and by `demo --analytical`, and nothing is written.
#[test]
fn synth_and_demo_refuse_unusable_fleets() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sx");
    let out = out.to_str().unwrap();
    let cases: [(&[&str], &str); 4] = [
        (&["--depths", "1e300"], "`depths`"),
        (&["--harmonic-gains", "1:1e300"], "`harmonic_gains`"),
        (&["--sample-rate", "1e-300"], "`sample_rate`"),
        (
            &["--healthy-records", "0", "--records-per-case", "0"],
            "no record",
        ),
    ];
    for (extra, want) in cases {
        let mut args = vec!["synth", "--output-dir", out];
        args.extend_from_slice(extra);
        let o = epicycle(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(want), "{extra:?}: {err}");
        let mut args = vec!["demo", "--analytical", "--backend", "cpu"];
        args.extend_from_slice(extra);
        let o = epicycle(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(want), "demo {extra:?}: {err}");
    }
    assert!(!dir.path().join("sx").exists());
    // `--keep` on a file: the error names it.
    let file = dir.path().join("existing");
    std::fs::write(&file, "").unwrap();
    let o = epicycle(&["demo", "--keep", file.to_str().unwrap()]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains(file.to_str().unwrap()), "{err}");
}

/// Gearbox files whose settings would panic or run without end are refused, and a value of
/// the wrong type names its key and line.
#[test]
fn diagnose_names_bad_settings_in_the_gearbox_file() {
    let dir = tempfile::tempdir().unwrap();
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/datasets/paper-box");
    let (fleet, baseline) = (format!("{data}/fleet.h5"), format!("{data}/baseline.h5"));
    let gearbox = "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n";
    let cases = [
        (
            "[comb]\nmin_half_width_bins = 20000\n",
            "comb.min_half_width_bins",
        ),
        (
            "[comb]\nmin_half_width_bins = 4294967295\n",
            "comb.min_half_width_bins",
        ),
        ("[envelope]\nmax_k = 4294967295\n", "envelope.max_k"),
        (
            "[alarms]\nmin_records = -1\n",
            "`alarms.min_records` (line 7)",
        ),
        (
            "[model.window]\nshape = \"round\"\n",
            "`model.window.shape` (line 7)",
        ),
        ("[thresholds]\nring = 5\n", "`thresholds.ring` (line 7)"),
    ];
    for (i, (section, want)) in cases.iter().enumerate() {
        let toml = dir.path().join(format!("m{i}.toml"));
        std::fs::write(&toml, format!("{gearbox}{section}")).unwrap();
        let o = epicycle(&[
            "diagnose",
            &fleet,
            "--baseline",
            &baseline,
            "--gearbox",
            toml.to_str().unwrap(),
            "--backend",
            "cpu",
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{section}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains(want), "{section}: {err}");
    }
}

/// `model --gearbox FILE` names the file a bad `[gearbox]` or a misspelt `[simulation]` key
/// is in, and takes `--harmonics` as `diagnose` does.
#[test]
fn model_names_the_settings_file_at_fault() {
    let dir = tempfile::tempdir().unwrap();
    let gear = "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n";
    let angles = dir.path().join("angles3.toml");
    std::fs::write(&angles, format!("{gear}planet_angles_deg = [0, 90, 180]\n")).unwrap();
    let sim = dir.path().join("sim.toml");
    std::fs::write(&sim, format!("{gear}[simulation]\nno_such_key = 1\n")).unwrap();
    for (file, want) in [
        (&angles, "[gearbox]: 3 planet angles given for 4 planets"),
        (&sim, "no_such_key"),
    ] {
        let o = epicycle(&[
            "model",
            "--gearbox",
            file.to_str().unwrap(),
            "--input-rpm",
            "913",
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains(&format!("{}: ", file.display())) && err.contains(want),
            "{err}"
        );
    }
    let ok = dir.path().join("ok.toml");
    std::fs::write(&ok, gear).unwrap();
    let harmonics = |list: &str| {
        let o = epicycle(&[
            "model",
            "--gearbox",
            ok.to_str().unwrap(),
            "--input-rpm",
            "913",
            "--harmonics",
            list,
            "--format",
            "csv",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        common::stdout(&o)
    };
    assert_eq!(harmonics("2,1,1"), harmonics("1,2"));
}

/// A speed so slow that four decimals of Hz read zero still shows its frequencies.
#[test]
fn model_shows_tiny_frequencies_in_scientific_notation() {
    let dir = tempfile::tempdir().unwrap();
    let gearbox = box_file(dir.path(), "box.toml", "");
    let o = epicycle(&["model", "--gearbox", &gearbox, "--input-rpm", "1e-300"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = common::stdout(&o);
    assert!(out.contains("carrier fc            1.667e-302 Hz"), "{out}");
    assert!(!out.contains(" 0.000"), "{out}");
}

/// The paper's planetary stage, as a gearbox file with `extra` appended.
fn box_file(dir: &std::path::Path, name: &str, extra: &str) -> String {
    let path = dir.join(name);
    std::fs::write(
        &path,
        format!(
            "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n{extra}"
        ),
    )
    .unwrap();
    path.to_str().unwrap().to_string()
}

/// Runs `args`, which must be refused (exit 2) with `want` in the message and no panic.
fn refused(args: &[&str], want: &str) {
    let o = epicycle(args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    assert!(err.contains(want), "{args:?}: want {want:?} in {err}");
}

/// Sweep 22, findings 3-6 and 14: settings that wrote a record of an unheld model, all
/// zeros, ±inf samples or no noise, or that overwrote the settings file, are refused by
/// name before anything is written (0.2 s records: the refusals come first).
#[test]
fn simulate_refuses_settings_that_write_no_usable_record() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.h5");
    let out = out.to_str().unwrap();
    fn sim<'a>(extra: &[&'a str]) -> Vec<&'a str> {
        let mut a = vec!["simulate", "--duration", "0.2", "--sample-rate", "12000"];
        a.extend_from_slice(extra);
        a
    }
    let free = box_file(
        dir.path(),
        "free.toml",
        "[simulation.parameters]\ncarrier_torsional = 0\n",
    );
    refused(
        &sim(&["--gearbox", &free, "--output", out]),
        "carrier_torsional = 0",
    );
    for (name, extra, want) in [
        (
            "w0.toml",
            "[simulation]\nwindow_width_deg = 0\n",
            "`simulation.window_width_deg`: 0 is not in (0, 360]",
        ),
        (
            "w1000.toml",
            "[simulation]\nwindow_width_deg = 1000\n",
            "`simulation.window_width_deg`: 1000 is not in (0, 360]",
        ),
        (
            "wnan.toml",
            "[simulation]\nwindow_width_deg = nan\n",
            "`simulation.window_width_deg`",
        ),
        (
            "inert.toml",
            "[simulation.parameters.sun]\nmass = 0.4\ninertia_over_r2 = inf\n",
            "[simulation.parameters.sun] inertia_over_r2 = inf",
        ),
        (
            "phase.toml",
            "[simulation.parameters]\nsun_ring_phase_cycles = nan\n",
            "`sun_ring_phase_cycles`",
        ),
        (
            "torque.toml",
            "[simulation.parameters]\noutput_torque_nm = 0\n",
            "`output_torque_nm`",
        ),
    ] {
        let file = box_file(dir.path(), name, extra);
        refused(&sim(&["--gearbox", &file, "--output", out]), want);
    }
    for snr in ["-800", "-4000"] {
        refused(
            &sim(&["--snr-db", snr, "--output", out]),
            "dB is not in [-100, 300] dB",
        );
    }
    refused(
        &sim(&["--fault", "planet", "--faulty-planet", "4", "--output", out]),
        "--faulty-planet 4: the gearbox has 4 planets, numbered 0 to 3",
    );
    assert!(!std::path::Path::new(out).exists());
    // The settings file named as the output is left as it was.
    let own = box_file(dir.path(), "own.toml", "");
    let before = std::fs::read(&own).unwrap();
    refused(
        &sim(&["--gearbox", &own, "--output", &own]),
        "which this run reads",
    );
    assert_eq!(std::fs::read(&own).unwrap(), before);
}

/// Sweep 22, findings 4, 7 and 8: `study` and `calibrate` refuse empty archives, an output
/// that is their own settings file, and a rate the gearbox file's own diagnosis settings
/// refuse, all before simulating (these ran every case first, or never refused).
#[test]
fn study_and_calibrate_refuse_before_simulating() {
    let dir = tempfile::tempdir().unwrap();
    let st = dir.path().join("st");
    let st = st.to_str().unwrap();
    let quick = ["--duration", "0.2", "--sample-rate", "12000"];
    for (flag, want) in [
        (
            "--baseline-records",
            "`--baseline-records`: must be at least 1",
        ),
        ("--records", "`--records`: must be at least 1"),
    ] {
        let mut a = vec!["study", "paper", "--output", st, flag, "0"];
        a.extend_from_slice(&quick);
        refused(&a, want);
        assert!(!std::path::Path::new(st).exists(), "{flag}");
    }
    let mut a = vec!["calibrate", "--records", "0"];
    a.extend_from_slice(&quick);
    refused(&a, "--records must be at least 1");
    let own = box_file(dir.path(), "own.toml", "");
    let mut a = vec!["calibrate", "--gearbox", &own, "--output", &own];
    a.extend_from_slice(&quick);
    refused(&a, "which this run reads");
    let h4 = box_file(
        dir.path(),
        "h4.toml",
        "[harmonics]\nchoose = \"fixed\"\n[model]\nmesh_harmonics = [1, 2, 3, 4]\n",
    );
    let keep = dir.path().join("keep");
    let keep = keep.to_str().unwrap();
    let rate = [
        "--gearbox",
        h4.as_str(),
        "--duration",
        "0.2",
        "--sample-rate",
        "11000",
    ];
    for cmd in [
        vec!["calibrate", "--keep", keep],
        vec!["study", "paper", "--output", keep],
        vec!["simulate", "--output", st],
    ] {
        let mut a = cmd.clone();
        a.extend_from_slice(&rate);
        refused(&a, "too low for mesh harmonic 4");
        refused(&a, &format!("the settings of {h4}"));
    }
    assert!(!std::path::Path::new(keep).exists() && !std::path::Path::new(st).exists());
}

/// Sweep 22, findings 5, 10 and 12: `synth` refuses an SNR whose noise does not fit the
/// archive and a rate under twice the mesh frequency; the simulated `demo` refuses the fleet
/// options it would ignore (a missing `--gearbox` file included).
#[test]
fn synth_and_demo_refuse_what_they_would_not_honour() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sx");
    let out = out.to_str().unwrap();
    for (extra, want) in [
        (vec!["--snr-db", "-800"], "`snr_db`"),
        (vec!["--snr-db", "-4000"], "`snr_db`"),
        (vec!["--sample-rate", "1000"], "twice the mesh frequency"),
    ] {
        let mut a = vec!["synth", "--output-dir", out, "--samples", "4096"];
        a.extend_from_slice(&extra);
        refused(&a, want);
    }
    assert!(!std::path::Path::new(out).exists());
    refused(
        &["demo", "--gearbox", "/nonexistent.toml", "--snr-db", "-5"],
        "apply only with --analytical",
    );
    refused(&["demo", "--samples", "3"], "apply only with --analytical");
}
