//! `epicycle bench` through the real binary: every figure issue #13 asks of it (the FFT floor,
//! each stage, reading in-process and through a worker, the plan's build, the pipeline and
//! its ratio to the floor) is in its `--json`, measured and positive, on a small run.

use crate::common;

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
        "screen_s",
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

/// `--chunk 0` is refused as `diagnose --chunk-records 0` is, not taken as 2.
#[test]
fn bench_refuses_an_empty_chunk() {
    let out = epicycle(&["bench", "--records", "1", "--chunk", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("'0' for '--chunk"),
        "{}",
        stderr(&out)
    );
}

fn bench_with_backend_env(value: &str, args: &[&str]) -> std::process::Output {
    epicycle_command()
        .arg("bench")
        .args(args)
        .env("WGPU_BACKEND", value)
        .output()
        .expect("run epicycle")
}

/// A `WGPU_BACKEND` that selects no backend is named, with the valid names, under `gpu`;
/// under `auto` it is a warning and the run goes on on the CPU.
#[test]
fn a_wgpu_backend_that_selects_nothing_is_named() {
    let small = ["--records", "1", "--samples", "65536", "--json"];
    let out = bench_with_backend_env("vulcan", &[&small[..], &["--backend", "gpu"]].concat());
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("WGPU_BACKEND=\"vulcan\": `vulcan` is not a backend")
            && err.contains("vulkan (vk)"),
        "{err}"
    );
    // A backend this build does not have (Metal off Apple systems, GL anywhere).
    for missing in ["gl", "metal"] {
        if missing == "metal" && cfg!(target_vendor = "apple") {
            continue;
        }
        let out = bench_with_backend_env(missing, &[&small[..], &["--backend", "gpu"]].concat());
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains(&format!(
                "WGPU_BACKEND=\"{missing}\": this build of epicycle has no such backend"
            )),
            "{err}"
        );
    }
    let out = bench_with_backend_env("vulcan", &[&small[..], &["--backend", "auto"]].concat());
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning: GPU unavailable, using the CPU")
            && err.contains("WGPU_BACKEND=\"vulcan\""),
        "{err}"
    );
    let v: serde_json::Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    assert!(v["gpu"].is_null(), "{v}");
    assert!(
        v["backend"].as_str().is_some_and(|b| b.starts_with("cpu")),
        "{v}"
    );
}

/// Records of a length the device's FFT does not take all run on the CPU: the GPU section
/// says so and gives no device figure (null), not the CPU's as the device's.
#[test]
fn bench_on_the_gpu_says_when_no_record_ran_on_the_device() {
    let gpu_present = matches!(
        epicycle::backend::gpu::GpuContext::new(epicycle::backend::gpu::AdapterChoice::Any),
        Ok(Some(_))
    );
    if !gpu_present {
        missing(
            "gpu",
            "no GPU adapter (install mesa-vulkan-drivers for lavapipe)",
        );
        return;
    }
    let run = |samples: &str| {
        let out = epicycle(&[
            "bench",
            "--records",
            "2",
            "--samples",
            samples,
            "--backend",
            "gpu",
            "--json",
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let v: serde_json::Value = serde_json::from_str(stdout(&out).trim()).unwrap();
        v["gpu"].clone()
    };
    let g = run("49152");
    assert_eq!(g["device_records"], 0, "{g}");
    assert_eq!(g["cpu_records"], 2, "{g}");
    for key in [
        "fft_passes",
        "pcie_fraction",
        "device_s",
        "bytes_up_per_record",
    ] {
        assert!(g[key].is_null(), "{key}: {g}");
    }
    let why = g["not_on_device"].as_str().unwrap_or_default();
    assert!(why.contains("49152 is not a power of two"), "{g}");
    // The records/s measured is still there, and a power of two runs on the device.
    assert!(g["records_per_s"].as_f64().is_some_and(|r| r > 0.0), "{g}");
    let g = run("65536");
    assert_eq!(g["device_records"], 2, "{g}");
    assert!(g["not_on_device"].is_null(), "{g}");
    assert!(g["fft_passes"].as_u64().is_some_and(|p| p > 0), "{g}");
    assert!(g["pcie_fraction"].as_f64().is_some_and(|f| f > 0.0), "{g}");
}
