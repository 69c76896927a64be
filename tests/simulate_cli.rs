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
