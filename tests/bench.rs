//! `epicycle bench` through the real binary: every figure issue #13 asks of it (the FFT floor,
//! each stage, reading in-process and through a worker, the plan's build, the pipeline and
//! its ratio to the floor) is in its `--json`, measured and positive, on a small run.

mod common;

use common::*;

#[test]
fn bench_json_reports_every_stage_of_a_small_run() {
    let out = epicycle(&["bench", "--records", "4", "--samples", "65536", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert_eq!(v["records"], 4);
    assert_eq!(v["samples"], 65536);
    let positive = [
        "plan_cold_s",
        "plan_cached_s",
        "read_s_per_record",
        "read_worker_s_per_record",
        "read_kept_worker_s_per_record",
        "floor_f32_fft_s",
        "floor_records_per_s",
        "fft_only_s",
        "spectrum_s",
        "spectrum_speed_s",
        "band_search_s",
        "pipeline_records_per_s",
        "track_full_s_per_record",
        "pipeline_over_floor",
    ];
    for key in positive {
        let x = v[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}: {}", v[key]));
        assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    }
    // The ratio is the two rates it names.
    let ratio =
        v["floor_records_per_s"].as_f64().unwrap() / v["pipeline_records_per_s"].as_f64().unwrap();
    let said = v["pipeline_over_floor"].as_f64().unwrap();
    assert!((ratio / said - 1.0).abs() < 1e-9, "{ratio} vs {said}");
    // The cached plan skips the templates.
    assert!(
        v["plan_cached_s"].as_f64() < v["plan_cold_s"].as_f64(),
        "{v}"
    );
}

#[test]
fn bench_refuses_an_empty_run() {
    let out = epicycle(&["bench", "--records", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("'0' for '--records"),
        "{}",
        stderr(&out)
    );
}
