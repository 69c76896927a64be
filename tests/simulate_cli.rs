//! `calibrate` through the binary on a small gearbox file: 1 s records, the CPU backend.

mod common;

use common::{epicycle, stderr};

#[test]
fn calibrate_runs_on_a_user_gearbox_and_writes_or_refuses_thresholds() {
    let dir = tempfile::tempdir().unwrap();
    let toml = dir.path().join("box.toml");
    // The paper's planetary stage alone (no [simulation.fixed_stage]), at its speed.
    std::fs::write(
        &toml,
        "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n\n\
         [simulation]\ninput_rpm = 913\n",
    )
    .unwrap();
    let out = dir.path().join("thresholds.toml");
    let o = epicycle(&[
        "calibrate",
        "--gearbox",
        toml.to_str().unwrap(),
        "--duration",
        "1.0",
        "--sample-rate",
        "12000",
        "--backend",
        "cpu",
        "--output",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    // The table of the 10 % and 40 % runs is always shown.
    assert!(err.contains("| sun | 40 % |"), "{err}");
    if o.status.success() {
        let text = std::fs::read_to_string(&out).unwrap();
        assert!(
            text.contains("[thresholds]") && text.contains("ring_teeth = 100"),
            "{text}"
        );
    } else {
        // At 1 s and 10 dB the ALR may not separate the severities: said so, nothing written.
        assert!(err.contains("does not separate the severities"), "{err}");
        assert!(!out.exists());
    }
}

/// As a new user would: `simulate` a healthy baseline and sun faults at 35 % and 65 %, then
/// `diagnose` names both `sun`, the worse one with the larger ALR. At 40 dB SNR: with 4 s
/// records (kept short for the test) the 35 % fault's lines are under the noise floor at
/// 10 dB (see docs/study-paper.md), and this test is about the chain, not the noise.
#[test]
fn simulated_sun_faults_are_named_sun_against_a_simulated_baseline() {
    let dir = tempfile::tempdir().unwrap();
    let toml = dir.path().join("box.toml");
    std::fs::write(
        &toml,
        "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n\n\
         [simulation]\ninput_rpm = 913\n",
    )
    .unwrap();
    let path = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let sim = |extra: &[&str], out: &str| {
        let mut args = vec![
            "simulate",
            "--gearbox",
            toml.to_str().unwrap(),
            "--duration",
            "4",
            "--sample-rate",
            "12000",
            "--snr-db",
            "40",
        ];
        args.extend_from_slice(extra);
        let out = path(out);
        args.extend(["--output", out.as_str()]);
        let o = epicycle(&args);
        assert!(o.status.success(), "{}", stderr(&o));
    };
    sim(&["--fault", "none", "--records", "2"], "base.h5");
    sim(
        &["--fault", "sun", "--stiffness-loss", "0.35", "--seed", "7"],
        "sun35.h5",
    );
    sim(
        &["--fault", "sun", "--stiffness-loss", "0.65", "--seed", "7"],
        "sun65.h5",
    );
    let o = epicycle(&[
        "diagnose",
        "--baseline",
        &path("base.h5"),
        &path("sun35.h5"),
        &path("sun65.h5"),
        "--format",
        "json",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = common::json_lines(&common::stdout(&o));
    assert_eq!(rows.len(), 2, "{rows:?}");
    for r in &rows {
        assert_eq!(r["location"], "sun", "{r}");
    }
    let sun = |r: &serde_json::Value| r["alr"]["sun"].as_f64().unwrap();
    assert!(sun(&rows[1]) > sun(&rows[0]), "{rows:?}");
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
    for i in 0..3 {
        for fig in ["fig9-raw-spectrum.png", "fig10-comb-sun.svg"] {
            let want = format!("fleet-r{i}-{fig}");
            assert!(names.contains(&want), "{want} not in {names:?}");
        }
    }
    assert!(
        !names.iter().any(|n| n.starts_with("fleet-r3-")),
        "{names:?}"
    );
}
