use super::integrate::Tolerance;
use super::lumped::MeshKind;
use super::modes::{mode_groups, ModeClass};
use super::signal::{fault_factor, mesh_shape, smooth_step};
use super::*;
use crate::error::Error;
use crate::method::geometry::{Fault, Gearbox, GearboxSpec};
use crate::method::spectrum::SpectrumAnalyzer;
use std::f64::consts::PI;

fn short(fault: Option<LocalFault>, seconds: f64) -> SimConfig {
    SimConfig {
        fault,
        duration_s: seconds,
        settle_s: 0.05,
        ..SimConfig::paper()
    }
}

fn sun(loss: f64) -> Option<LocalFault> {
    Some(LocalFault {
        location: Fault::Sun,
        stiffness_loss: loss,
        planet: 0,
    })
}

/// Lin & Parker (1999): rotational modes are simple, translational ones double, planet modes
/// of multiplicity P − 3, and nothing else, for the planetary stage with time-averaged meshes.
#[test]
fn lin_parker_mode_classes_for_four_and_five_planets() {
    for spec in [
        GearboxSpec::new(100, 28, 36, 4),
        GearboxSpec::new(100, 30, 35, 5),
    ] {
        let planets = spec.planets as usize;
        let config = SimConfig {
            gearbox: spec,
            fixed_stage: None,
            parameters: Parameters {
                // Lin & Parker's free carrier and sun.
                carrier_torsional: 0.0,
                ..Parameters::default()
            },
            ..SimConfig::paper()
        };
        let layout = config.layout().unwrap();
        let model = lumped::Lumped::new(&config.parameters, &layout);
        let k = model.stiffness_with(config.parameters.mean_mesh_stiffness());
        let groups = mode_groups(&model, &k);
        let count = |c: ModeClass| groups.iter().filter(|g| g.class == c).count();
        assert_eq!(count(ModeClass::Mixed), 0, "P={planets}: {groups:?}");
        for g in &groups {
            let want = match g.class {
                ModeClass::Rotational => 1,
                ModeClass::Translational => 2,
                ModeClass::Planet => planets - 3,
                ModeClass::Mixed => unreachable!(),
            };
            assert_eq!(g.multiplicity, want, "P={planets}: {g:?}");
        }
        // 3(P + 3) degrees of freedom: 6 rotational, 6 translational pairs, 3 planet groups.
        assert_eq!(count(ModeClass::Rotational), 6, "P={planets}");
        assert_eq!(count(ModeClass::Translational), 6, "P={planets}");
        assert_eq!(count(ModeClass::Planet), 3, "P={planets}");
        let dofs: usize = groups.iter().map(|g| g.multiplicity).sum();
        assert_eq!(dofs, 3 * (planets + 3));
    }
}

#[test]
fn unequal_spacing_breaks_the_mode_classes() {
    let mut spec = GearboxSpec::new(100, 28, 36, 4);
    spec.planet_angles_deg = Some(vec![0.0, 85.0, 180.0, 275.0]);
    let config = SimConfig {
        gearbox: spec,
        fixed_stage: None,
        ..SimConfig::paper()
    };
    let layout = config.layout().unwrap();
    let model = lumped::Lumped::new(&config.parameters, &layout);
    let k = model.stiffness_with(config.parameters.mean_mesh_stiffness());
    let groups = mode_groups(&model, &k);
    assert!(groups.iter().all(|g| g.multiplicity == 1));
    assert!(groups.iter().any(|g| g.class == ModeClass::Mixed));
}

/// Magnitudes at the lines of interest: the mesh harmonics 1-3 with their ±P·fc window
/// sidebands, the fixed-axis mesh, and the strongest sun-fault sidebands (±P·fsc).
fn lines_of_interest(signal: &[f64], fs: f64, carrier_hz: f64) -> Vec<f64> {
    let n = signal.len();
    let sp = SpectrumAnalyzer::new(n, fs).analyze(signal, n / 2);
    let mut orders = Vec::new();
    for j in 1..=3 {
        let m = 100.0 * j as f64;
        orders.extend([m, m - 4.0, m + 4.0, m - 400.0 / 28.0, m + 400.0 / 28.0]);
    }
    orders.push(48.0 * (1.0 + 100.0 / 28.0));
    orders
        .iter()
        .map(|o| {
            let bin = o * carrier_hz / sp.df;
            sp.peak_near(bin, 2).map_or(0.0, |(_, m)| m)
        })
        .collect()
}

/// Tightening the tolerance a hundredfold moves no line of interest by 1 %.
#[test]
fn spectral_lines_converge_with_the_tolerance() {
    let base = short(sun(0.35), 0.5);
    let fc = base.input_rpm / 60.0;
    let coarse = simulate_clean(&base, 0.0).unwrap();
    let fine = simulate_clean(
        &SimConfig {
            rtol: base.rtol / 100.0,
            ..base.clone()
        },
        0.0,
    )
    .unwrap();
    assert!(fine.steps > coarse.steps);
    let a = lines_of_interest(&coarse.clean, base.sample_rate_hz, fc);
    let b = lines_of_interest(&fine.clean, base.sample_rate_hz, fc);
    // Lines more than 80 dB under the mesh line lie 30 dB below a 10-dB-SNR noise floor; the
    // sun-fault sidebands at the fundamental (≈ −50 dB) are among those compared.
    let top = b.iter().fold(0.0f64, |m, v| m.max(*v));
    let compared = b.iter().filter(|&&y| y > 1e-4 * top).count();
    assert!(compared >= 10, "{b:?}");
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        if *y <= 1e-4 * top {
            continue;
        }
        assert!(((x - y) / y).abs() < 0.01, "line {i}: {x} vs {y}");
    }
}

#[test]
fn fixed_axis_line_appears_only_with_the_stage() {
    let fc = 913.0 / 60.0;
    let fixed_bin = 48.0 * (1.0 + 100.0 / 28.0) * fc;
    let level = |config: &SimConfig| {
        let s = simulate_clean(config, 0.0).unwrap();
        let n = s.clean.len();
        let sp = SpectrumAnalyzer::new(n, s.sample_rate_hz).analyze(&s.clean, n / 2);
        let peak = sp.peak_near(fixed_bin / sp.df, 2).unwrap().1;
        let mesh = sp.peak_near(100.0 * fc / sp.df, 2).unwrap().1;
        peak / mesh
    };
    let with = level(&short(None, 0.5));
    let without = level(&SimConfig {
        fixed_stage: None,
        ..short(None, 0.5)
    });
    assert!(with > 0.01, "fixed-axis line at {with} of the mesh line");
    assert!(without < with / 30.0, "{without} vs {with}");
}

#[test]
fn a_sun_fault_adds_sidebands_that_grow_with_the_loss() {
    let fc = 913.0 / 60.0;
    let energy = |loss: f64| {
        let s = simulate_clean(&short(sun(loss), 0.5), 0.0).unwrap();
        let n = s.clean.len();
        let sp = SpectrumAnalyzer::new(n, s.sample_rate_hz).analyze(&s.clean, n / 2);
        // 100 ± 4·Na/Ns orders: the sun-fault lines the planets do not cancel.
        [100.0 - 400.0 / 28.0, 100.0 + 400.0 / 28.0]
            .iter()
            .map(|o| sp.peak_near(o * fc / sp.df, 2).unwrap().1)
            .sum::<f64>()
    };
    let (e0, e35, e65) = (energy(0.0), energy(0.35), energy(0.65));
    assert!(e35 > 3.0 * e0, "{e0} {e35}");
    assert!(e65 > 1.3 * e35, "{e35} {e65}");
}

#[test]
fn bad_input_is_refused_before_integrating() {
    let expect = |c: SimConfig, what: &str| {
        let e = simulate_clean(&c, 0.0).unwrap_err().to_string();
        assert!(e.contains(what), "{e}");
    };
    let mut c = short(None, 0.1);
    c.parameters.k_min = -1e8;
    expect(c, "k_min");
    let mut c = short(None, 0.1);
    c.parameters.bearing = -5.0;
    expect(c, "bearing");
    expect(short(sun(1.0), 0.1), "outside [0, 1)");
    expect(short(sun(-0.1), 0.1), "outside [0, 1)");
    expect(
        SimConfig {
            sample_rate_hz: 8000.0,
            ..short(None, 0.1)
        },
        "below twice the highest mesh harmonic",
    );
    for rate in [f64::INFINITY, f64::NAN] {
        expect(
            SimConfig {
                sample_rate_hz: rate,
                ..short(None, 0.1)
            },
            "Hz is not a sample rate",
        );
    }
    expect(
        SimConfig {
            gearbox: GearboxSpec::new(100, 28, 36, 8),
            ..short(None, 0.1)
        },
        "collide",
    );
}

#[test]
fn record_lengths_past_the_cap_are_refused_before_allocating() {
    for rate in [1e12, 1e19, 1e300] {
        let c = SimConfig {
            sample_rate_hz: rate,
            ..short(None, 0.3)
        };
        let e = c.layout().unwrap_err().to_string();
        assert!(
            e.contains("`sample_rate`") && e.contains("samples per record"),
            "{e}"
        );
        let e = simulate_records(&c, 1, 1).unwrap_err().to_string();
        assert!(e.contains("`sample_rate`"), "{e}");
    }
    // Under the record cap, but not at 16× oversampling.
    let c = SimConfig {
        sample_rate_hz: 4e8,
        oversample: 16,
        ..short(None, 0.3)
    };
    let e = c.layout().unwrap_err().to_string();
    assert!(e.contains("`oversample`"), "{e}");
    let c = SimConfig {
        duration_s: 1e-6,
        ..short(None, 0.3)
    };
    assert!(c
        .layout()
        .unwrap_err()
        .to_string()
        .contains("`sample_rate`"));
    let e = simulate_records(&short(None, 0.3), usize::MAX, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("`records`"), "{e}");
}

#[test]
fn an_integration_that_cannot_converge_says_so() {
    // A step budget far too small for the stiffness makes the solver give up.
    let c = SimConfig {
        rtol: 1e-12,
        ..short(None, 0.05)
    };
    let e = simulate_clean(&c, 0.0).unwrap_err();
    assert!(matches!(e, Error::Simulation { .. }), "{e:?}");
    assert!(
        e.to_string().contains("did not converge") && e.to_string().contains("nothing was written"),
        "{e}"
    );
    let e = integrate::dopri5(
        |_, y, d| d[0] = y[0] * y[0],
        0.0,
        &[1.0],
        2.0,
        &[1.0],
        Tolerance {
            rtol: 1e-6,
            max_step: 0.1,
            max_steps: 1000,
        },
        &[],
        |_, _, _| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("t = "), "{e}");
}

#[test]
fn records_are_labelled_deterministic_and_written_with_parameters() {
    let c = short(sun(0.35), 0.6);
    let a = simulate_records(&c, 2, 9).unwrap();
    let b = simulate_records(&c, 2, 9).unwrap();
    assert_eq!(a[0].signal, b[0].signal);
    assert_ne!(a[0].start_s, a[1].start_s);
    assert_eq!(a[0].label, "sun:35%");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.h5");
    write_simulated(&path, &c, &a).unwrap();
    let r = crate::fleet::archive::ArchiveReader::open(&path, &Default::default()).unwrap();
    assert_eq!(r.n_records(), 2);
    assert_eq!(r.n_samples(), 12_000);
    assert_eq!(r.labels().unwrap()[1], "sun:35%");
}

/// The SNR's reference power counts only the diagnostic band: a tone above it adds nothing.
#[test]
fn band_power_counts_only_the_band() {
    let fs = 20_000.0;
    let n = 20_000;
    let tone = |f: f64, a: f64, k: usize| a * (2.0 * PI * f * k as f64 / fs).sin();
    let x: Vec<f64> = (0..n)
        .map(|k| tone(1500.0, 2.0, k) + tone(8000.0, 3.0, k))
        .collect();
    let inside = band_power(&x, fs, 5000.0);
    let all = band_power(&x, fs, fs / 2.0);
    assert!((inside - 2.0).abs() < 1e-6, "{inside}");
    assert!((all - 6.5).abs() < 1e-6, "{all}");
    let c = short(None, 0.1);
    let band = c.snr_band_hz(&c.layout().unwrap());
    // 3.5 mesh orders of 1521.7 Hz: the fixed-axis mesh (3338 Hz) and every comb lie inside.
    assert!((band - 3.5 * 1521.7).abs() < 1.0, "{band}");
}

/// A damaged tooth is soft for its whole contact (contact_ratio cycles), once per
/// revolution of its gear, and stiff otherwise.
#[test]
fn the_fault_spans_the_damaged_tooths_contact() {
    let (loss, contact, r) = (0.4, 1.6, 0.05);
    let f = |s: f64| fault_factor(s, 28, 0, 0.0, loss, contact, r);
    assert!((f(0.5) - 0.6).abs() < 1e-12);
    assert!((f(1.4) - 0.6).abs() < 1e-12);
    assert!((f(28.0 + 1.5) - 0.6).abs() < 1e-12);
    assert_eq!(f(1.8), 1.0);
    assert_eq!(f(14.0), 1.0);
    assert_eq!(f(27.9), 1.0);
}

/// The output torque flows through the meshes: each planet's sun and ring mesh carries
/// T/(P·r_s) statically, with and without the fixed-axis stage (whose load shaft is grounded
/// at the pinion) and with a grounded sun shaft.
#[test]
fn the_output_torque_reaches_every_planetary_mesh() {
    for (fixed_stage, sun_torsional) in
        [(Some(FixedStage::default()), 0.0), (None, 0.0), (None, 1e8)]
    {
        let config = SimConfig {
            fixed_stage,
            parameters: Parameters {
                sun_torsional,
                ..Parameters::default()
            },
            ..SimConfig::paper()
        };
        let p = &config.parameters;
        let layout = config.layout().unwrap();
        let model = lumped::Lumped::new(p, &layout);
        let k = p.mean_mesh_stiffness();
        let (q0, load) = model.preload(k).unwrap();
        let want = p.output_torque_nm / (4.0 * layout.sun_base_radius);
        for m in model
            .meshes
            .iter()
            .filter(|m| m.kind != MeshKind::FixedAxis)
        {
            let f = (k * m.row.dot(&q0)).abs();
            assert!(
                (f - want).abs() < 0.01 * want,
                "{:?}: {f} N, want {want}",
                m.kind
            );
        }
        // The force that holds q0 is the applied torque plus the load shaft's pre-twist.
        let extra: f64 = load
            .iter()
            .zip(&model.force)
            .map(|(a, b)| (a - b).abs())
            .sum();
        let applied: f64 = model.force.iter().map(|f| f.abs()).sum();
        assert_eq!(
            extra > 1e-6 * applied,
            model.output_ground.is_some(),
            "{extra}"
        );
    }
}

/// At the default load the teeth stay in contact through the 5 µm transmission error; at a
/// tenth of it the linear model's mesh forces change sign (the teeth would separate).
#[test]
fn teeth_stay_in_contact_at_the_default_load() {
    let loaded = simulate_clean(&short(None, 0.2), 0.0).unwrap();
    assert!(loaded.contact_margin > 0.05, "{}", loaded.contact_margin);
    let mut light = short(None, 0.2);
    light.parameters.output_torque_nm /= 10.0;
    let light = simulate_clean(&light, 0.0).unwrap();
    assert!(light.contact_margin < 0.0, "{}", light.contact_margin);
}

/// `simulate` and `diagnose` apply one sample-rate rule: a rate the simulator accepts is one
/// the diagnosis plan accepts for those records, and the other way round.
#[test]
fn simulate_and_diagnose_agree_on_the_sample_rate() {
    use crate::method::plan::{DiagnosisConfig, Plan};
    let mut refused = 0;
    for fs in (9_500..=12_500).step_by(1000) {
        let config = SimConfig {
            sample_rate_hz: fs as f64,
            fixed_stage: None,
            ..short(None, 10.0)
        };
        let sim = config.check_diagnosable(&DiagnosisConfig::default());
        let g = Gearbox::new(config.gearbox.clone()).unwrap();
        let fc = config.input_rpm / 60.0;
        let df = config.sample_rate_hz / config.n_samples() as f64;
        let plan = Plan::new(g, DiagnosisConfig::default(), config.input_rpm, df).unwrap();
        let diag = plan.check_record(config.n_samples(), config.sample_rate_hz, fc);
        assert_eq!(sim.is_ok(), diag.is_ok(), "{fs} Hz: {sim:?} vs {diag:?}");
        if let Err(e) = sim {
            assert!(e.to_string().contains("Nyquist"), "{e}");
            refused += 1;
        }
    }
    // The range straddles the limit.
    assert!(refused > 0 && refused < 4, "{refused}");
}

#[test]
fn a_misspelt_simulation_setting_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("box.toml");
    std::fs::write(
        &path,
        "[gearbox]\nring_teeth = 100\nsun_teeth = 28\nplanet_teeth = 36\nplanets = 4\n\
         [simulation]\ninput_rmp = 900\n",
    )
    .unwrap();
    let e = load_simulation_file(&path).unwrap_err().to_string();
    assert!(e.contains("input_rmp"), "{e}");
    std::fs::write(
        &path,
        "[simulation]\ninput_rpm = 900\n[simulation.parameters]\nk_mn = 3e8\n",
    )
    .unwrap();
    let e = load_simulation_file(&path).unwrap_err().to_string();
    assert!(e.contains("k_mn"), "{e}");
    std::fs::write(&path, "[simulation]\ninput_rpm = 900\n").unwrap();
    assert_eq!(
        load_simulation_file(&path).unwrap().1.unwrap().input_rpm,
        Some(900.0)
    );
}

/// The stiffness shapes skip the cosine off the ramp, where it gives exactly 0 or 1: the
/// simulation must stay the same to the bit.
#[test]
fn shapes_off_the_ramp_are_the_cosine_values_to_the_bit() {
    let by_cosine = |x: f64, r: f64| 0.5 - 0.5 * (PI * (x / r + 0.5).clamp(0.0, 1.0)).cos();
    let r = 0.04;
    let (mut on, mut off) = (0, 0);
    for i in -300..=1300 {
        let x = i as f64 * 1e-3 + 1e-4;
        let value = smooth_step(x, r);
        assert_eq!(value.to_bits(), by_cosine(x, r).to_bits(), "x = {x}");
        if value == 0.0 || value == 1.0 {
            off += 1;
        } else {
            on += 1;
        }
    }
    assert!(on > 10 && off > 1000, "on the ramp {on}, off it {off}");
    // The mesh shape, written out from the boxes and steps it was built from.
    let (double, r) = (0.6, 0.05);
    for i in 0..2000 {
        let s = i as f64 * 0.001_37;
        let x = s - s.floor();
        let square = by_cosine(x, r) - by_cosine(x - double, r) + by_cosine(x - 1.0, r);
        let saw = 2.0 * (x - (by_cosine(x, r) + by_cosine(x - 1.0, r) - 1.0)) - 1.0;
        let (sq, sw) = mesh_shape(s, double, r);
        assert_eq!(
            (sq.to_bits(), sw.to_bits()),
            (square.to_bits(), saw.to_bits()),
            "s = {s}"
        );
    }
}
