//! The ring-mounted sensor's signal from the dynamic model: mesh stiffness shapes and the
//! fault's factor, the integration, decimation, noise, and simulated archives.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::path::Path;

use crate::error::{Error, Result};
use crate::fleet::archive::{write_archive, ArchiveContents, AttrValue};
use integrate::{dopri5, Tolerance};
use lumped::{Lumped, MeshKind};

use super::*;

/// Raised-cosine step from 0 to 1 over [−r/2, r/2].
pub(crate) fn smooth_step(x: f64, r: f64) -> f64 {
    let u = x / r + 0.5;
    // Off the ramp (most of a cycle) the value is exactly what the cosine gives there, 0 or 1:
    // the cosines were a third of a simulation's time.
    if u <= 0.0 {
        0.0
    } else if u >= 1.0 {
        1.0
    } else {
        0.5 - 0.5 * (PI * u).cos()
    }
}

/// A smoothed indicator of [a, b) (b − a > r).
fn smooth_box(x: f64, a: f64, b: f64, r: f64) -> f64 {
    smooth_step(x - a, r) - smooth_step(x - b, r)
}

/// The smoothed square-wave factor in [0, 1] (1 in double contact) and the smoothed
/// saw-tooth in [−1, 1] at mesh position `s` cycles.
pub(crate) fn mesh_shape(s: f64, double: f64, r: f64) -> (f64, f64) {
    let n = s.floor();
    let x = s - n;
    let (start, end) = (smooth_step(x, r), smooth_step(x - 1.0, r));
    let square = start - smooth_step(x - double, r) + end;
    // Saw-tooth with its reset at each cycle start spread over the same ramp.
    let reset = start + end - 1.0;
    let saw = 2.0 * (x - reset) - 1.0;
    (square, saw)
}

/// The stiffness factor of a damaged tooth: `1 − loss` for as long as the tooth is in contact.
/// It engages at the start of mesh cycle `tooth` (mod `teeth`) and leaves `contact` cycles
/// later (the contact ratio: it shares the load in the double-contact spans either side), as
/// Chaari et al. (2008, the paper's ref 20) model a spall or breakage. A span of exactly one
/// cycle would be an artefact: its spectrum has nulls at every mesh harmonic, where the
/// diagnosis looks.
pub(crate) fn fault_factor(
    s: f64,
    teeth: u32,
    tooth: u32,
    offset: f64,
    loss: f64,
    contact: f64,
    r: f64,
) -> f64 {
    let nt = teeth as f64;
    let y = (s - offset).rem_euclid(nt);
    let a = tooth as f64;
    let w = smooth_box(y, a, a + contact, r)
        + smooth_box(y, a + nt, a + nt + contact, r)
        + smooth_box(y, a - nt, a - nt + contact, r);
    1.0 - loss * w
}

/// One simulated record, before noise, and how the integration went.
#[derive(Clone, Debug)]
pub struct Simulated {
    /// Sensor signal, m/s², noise-free.
    pub clean: Vec<f64>,
    pub sample_rate_hz: f64,
    pub steps: usize,
    pub rejected: usize,
    /// Natural frequencies of the time-averaged system, Hz.
    pub lowest_mode_hz: f64,
    pub highest_mode_hz: f64,
    /// Smallest planetary mesh force over its static value during the record. Below 0 a
    /// mesh pulled: real teeth would have separated, which this linear model cannot show
    /// (raise the load, or lower the transmission error).
    pub contact_margin: f64,
}

/// Integrates the model and samples the sensor. `t0` shifts the start (the record's phase).
pub fn simulate_clean(config: &SimConfig, t0: f64) -> Result<Simulated> {
    let layout = config.layout()?;
    let p = &config.parameters;
    p.check_held()?;
    let model = Lumped::new(p, &layout);
    let n = model.n;
    let k_mean = p.mean_mesh_stiffness();
    let kbar = model.stiffness_with(k_mean);
    let (freqs, _) = model.modes(&kbar);
    let (q0, load) = model.preload(k_mean).ok_or_else(|| Error::Simulation {
        reason: "the time-averaged stiffness matrix is singular: some body is not held \
                     (give the carrier or the sun a torsional support)"
            .into(),
    })?;
    // Mean mesh forces, removed before the window (their windowed DC is no vibration).
    let static_force: Vec<f64> = model
        .meshes
        .iter()
        .map(|m| k_mean * m.row.dot(&q0))
        .collect();

    let r = p.edge_fraction;
    let double = p.contact_ratio - 1.0;
    let dk = p.k_max - p.k_min;
    let loss = config.fault.map_or(0.0, |f| f.stiffness_loss);
    let te = p.te_amplitude;
    let fixed = layout.fixed.clone();
    let runout = fixed.as_ref().map_or(0.0, |f| f.runout);
    let (wheel_hz, pinion_hz) = fixed
        .as_ref()
        .map_or((0.0, 0.0), |f| (f.wheel_hz, f.pinion_hz));

    // Per-mesh stiffness and error at time t.
    let mesh_state = |m: &lumped::Mesh, t: f64| -> (f64, f64) {
        let s = m.freq_hz * t + m.phase_cycles;
        let (sq, saw) = mesh_shape(s, double, r);
        let mut k = p.k_min + dk * sq;
        if let Some((teeth, tooth, off)) = m.fault {
            k *= fault_factor(s, teeth, tooth, off, loss, p.contact_ratio, r);
        }
        let mut e = te * saw;
        if m.kind == MeshKind::FixedAxis {
            e += runout * ((2.0 * PI * wheel_hz * t).sin() + (2.0 * PI * pinion_hz * t).sin());
        }
        (k, e)
    };

    let inv_mass: Vec<f64> = model.mass.iter().map(|m| 1.0 / m).collect();
    let kc: Vec<f64> = (0..n * n).map(|i| model.k_const[(i / n, i % n)]).collect();
    let cc: Vec<f64> = (0..n * n).map(|i| model.c_const[(i / n, i % n)]).collect();
    // The state is the deviation x = q − q0 from the static deflection, so the tolerance
    // applies to the vibration itself, not to a static offset several times larger (at a
    // realistic load the static deflection is ~3× the transmission error).
    let static_rest: Vec<f64> = (0..n)
        .map(|i| load[i] - (0..n).map(|j| kc[i * n + j] * q0[j]).sum::<f64>())
        .collect();
    let mesh_static: Vec<f64> = model.meshes.iter().map(|m| m.row.dot(&q0)).collect();
    // The constant stiffness and damping row by row without their zeros, in the same order:
    // each body is held by a few springs, and the dense rows' products were half of a
    // simulation's time.
    let springs: Vec<Vec<(usize, f64, f64)>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| (j, kc[i * n + j], cc[i * n + j]))
                .filter(|&(_, k, c)| k != 0.0 || c != 0.0)
                .collect()
        })
        .collect();
    let rhs = |t: f64, y: &[f64], dy: &mut [f64]| {
        let (x, v) = y.split_at(n);
        let (dq, dv) = dy.split_at_mut(n);
        dq.copy_from_slice(v);
        for ((d, row), rest) in dv.iter_mut().zip(&springs).zip(&static_rest) {
            let mut f = *rest;
            for &(j, k, c) in row {
                f -= k * x[j] + c * v[j];
            }
            *d = f;
        }
        for (mi, m) in model.meshes.iter().enumerate() {
            let (k, e) = mesh_state(m, t);
            let force = k * (mesh_static[mi] + m.row.dot(x) + e) + m.damping * m.row.dot(v);
            for &(i, g) in &m.row.0 {
                dv[i] -= g * force;
            }
        }
        for i in 0..n {
            dv[i] *= inv_mass[i];
        }
    };

    // Output grid: oversampled, with margin for the decimation filter.
    let fs_out = config.sample_rate_hz;
    let os = config.oversample;
    let fs_in = fs_out * os as f64;
    let n_out = config.n_samples();
    let taps = decimation_filter(os);
    let half = taps.len() / 2;
    let n_in = n_out * os + 2 * half;
    let t_start = t0 + config.settle_s;
    let times: Vec<f64> = (0..n_in)
        .map(|k| t_start + (k as f64 - half as f64) / fs_in)
        .collect();
    let t_first = t0.min(times[0]);
    let t_end = *times.last().expect("at least one sample");

    // The vibration's size: the transmission error (or the static deflection without one).
    let disp_scale = if p.te_amplitude > 0.0 {
        p.te_amplitude
    } else {
        q0.iter().fold(1e-9f64, |a, v| a.max(v.abs()))
    };
    let vel_scale = disp_scale * 2.0 * PI * layout.mesh_hz;
    let mut scale = vec![disp_scale; n];
    scale.extend(std::iter::repeat_n(vel_scale, n));
    let y0 = vec![0.0; 2 * n];

    let m_ring = p.ring.mass;
    let planets = layout.planet_angles.len();
    let mut raw = vec![0.0; n_in];
    // Bearing forces of the fixed-axis pair in y, the housing path's input.
    let bearing_y = fixed.as_ref().map(|f| {
        let w = 3 + planets;
        let c = |m: f64| 2.0 * p.damping_ratio * (f.bearing * m).sqrt();
        (
            lumped::body(w)[1],
            lumped::body(w + 1)[1],
            f.bearing,
            c(f.wheel.mass),
            c(f.pinion.mass),
        )
    });
    let window = config.window;
    let sensor = |t: f64, y: &[f64]| -> (f64, f64) {
        let (x, v) = y.split_at(n);
        let phi = 2.0 * PI * layout.carrier_hz * t;
        let mut z = 0.0;
        let mut margin = f64::INFINITY;
        for (mi, m) in model.meshes.iter().enumerate() {
            let planet = match m.kind {
                MeshKind::Sun(i) | MeshKind::Ring(i) => i,
                MeshKind::FixedAxis => continue,
            };
            let (k, e) = mesh_state(m, t);
            let force = k * (mesh_static[mi] + m.row.dot(x) + e) + m.damping * m.row.dot(v)
                - static_force[mi];
            z += window.value(phi - layout.planet_angles[planet]) * force;
            // Contact margin: the mesh force over its static value (< 0: the teeth pull).
            let sf = static_force[mi];
            if sf != 0.0 {
                margin = margin.min((force + sf) / sf);
            }
        }
        if let Some((yw, yp, kb, cw, cp)) = bearing_y {
            let fb = -(kb * (q0[yw] + x[yw] + q0[yp] + x[yp]) + cw * v[yw] + cp * v[yp]);
            z += config.housing_path * fb;
        }
        (z / m_ring, margin)
    };

    let max_step = 0.25
        / layout
            .mesh_hz
            .max(fixed.as_ref().map_or(0.0, |f| f.mesh_hz));
    let tol = Tolerance {
        rtol: config.rtol,
        max_step,
        max_steps: ((t_end - t_first) * 2e6) as usize + 100_000,
    };
    let mut contact_margin = f64::INFINITY;
    let (_, stats) = dopri5(rhs, t_first, &y0, t_end, &scale, tol, &times, |i, t, y| {
        let (z, m) = sensor(t, y);
        raw[i] = z;
        if t >= t_start {
            contact_margin = contact_margin.min(m);
        }
    })
    .map_err(|f| Error::Simulation {
        reason: format!("the integration did not converge: {f}; nothing was written"),
    })?;
    if raw.iter().any(|v| !v.is_finite()) {
        return Err(Error::Simulation {
            reason: "the sensor signal is non-finite; nothing was written".into(),
        });
    }
    // Inf when no planetary mesh carries a static load; written, it would read as a margin.
    if !contact_margin.is_finite() {
        return Err(Error::Simulation {
            reason: format!(
                "the contact margin is {contact_margin}: output_torque_nm = {} preloads no \
                 mesh measurably; nothing was written",
                p.output_torque_nm
            ),
        });
    }
    let clean = decimate(&raw, &taps, os, n_out);
    Ok(Simulated {
        clean,
        sample_rate_hz: fs_out,
        steps: stats.accepted,
        rejected: stats.rejected,
        lowest_mode_hz: freqs.first().copied().unwrap_or(0.0),
        highest_mode_hz: freqs.last().copied().unwrap_or(0.0),
        contact_margin,
    })
}

/// `n_out` samples of `raw` filtered by `taps` and kept every `os`-th: output k is the filter
/// over `raw[k·os..k·os + taps.len()]` (`raw` holds at least that much).
pub(crate) fn decimate(raw: &[f64], taps: &[f64], os: usize, n_out: usize) -> Vec<f64> {
    (0..n_out)
        .map(|k| {
            let window = &raw[k * os..k * os + taps.len()];
            taps.iter().zip(window).map(|(h, v)| h * v).sum()
        })
        .collect()
}

/// Blackman-windowed sinc low-pass for decimation by `os`, cut at 0.45 of the output rate
/// (passband flat to 0.4 of it, where the mesh harmonics the diagnosis uses lie).
pub(crate) fn decimation_filter(os: usize) -> Vec<f64> {
    if os == 1 {
        return vec![1.0];
    }
    let len = 32 * os + 1;
    let cut = 0.45 / os as f64;
    let mid = (len / 2) as f64;
    let mut h: Vec<f64> = (0..len)
        .map(|i| {
            let x = i as f64 - mid;
            let sinc = if x == 0.0 {
                2.0 * cut
            } else {
                (2.0 * PI * cut * x).sin() / (PI * x)
            };
            let w = 0.42 - 0.5 * (2.0 * PI * i as f64 / (len - 1) as f64).cos()
                + 0.08 * (4.0 * PI * i as f64 / (len - 1) as f64).cos();
            sinc * w
        })
        .collect();
    let sum: f64 = h.iter().sum();
    h.iter_mut().for_each(|v| *v /= sum);
    h
}

/// Mean-square power of `signal` in the band [0, `top_hz`], from its spectrum (Parseval).
pub fn band_power(signal: &[f64], fs: f64, top_hz: f64) -> f64 {
    let n = signal.len();
    if n == 0 {
        return 0.0;
    }
    let mut planner = realfft::RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(n);
    let mut input = signal.to_vec();
    let mut spectrum = fft.make_output_vec();
    if fft.process(&mut input, &mut spectrum).is_err() {
        return signal.iter().map(|v| v * v).sum::<f64>() / n as f64;
    }
    let top = ((top_hz / fs * n as f64).floor() as usize).min(spectrum.len() - 1);
    let sum: f64 = spectrum[..=top]
        .iter()
        .enumerate()
        .map(|(k, c)| {
            // One-sided: every bin but DC and Nyquist stands for two.
            let w = if k == 0 || 2 * k == n { 1.0 } else { 2.0 };
            w * c.norm_sqr()
        })
        .sum();
    sum / (n as f64 * n as f64)
}

/// Adds white Gaussian noise of the given variance; an error, not a noise-free record, when
/// the variance is not a usable one.
fn add_white_noise(z: &mut [f64], variance: f64, rng: &mut impl Rng) -> Result<()> {
    use rand_distr::{Distribution, Normal};
    let normal = Normal::new(0.0, variance.sqrt())
        .ok()
        .filter(|_| variance.is_finite() && variance > 0.0)
        .ok_or_else(|| {
            Error::parameter(
                "snr_db",
                format!("the noise variance {variance:?} is not positive and finite"),
            )
        })?;
    z.iter_mut().for_each(|v| *v += normal.sample(rng));
    Ok(())
}

/// Whether every sample is finite once written as f32.
pub(crate) fn fits_f32(signal: &[f64]) -> bool {
    // NaN or ±inf given on purpose (tests of bad records) are written as given; only the
    // cast's overflow of a finite sample is refused.
    signal
        .iter()
        .all(|v| !v.is_finite() || (*v as f32).is_finite())
}

/// A simulated record with noise, and its truth.
#[derive(Clone, Debug)]
pub struct SimRecord {
    pub id: String,
    pub label: String,
    pub fault: Option<LocalFault>,
    pub start_s: f64,
    pub signal: Vec<f64>,
    pub steps: usize,
    /// [`Simulated::contact_margin`] of this record.
    pub contact_margin: f64,
}

/// `count` realisations of `config`: each starts at a random carrier angle and gets its own
/// noise. Deterministic in `seed`. Runs in parallel. Refuses a sample rate that `diagnose`
/// with the default configuration would refuse.
pub fn simulate_records(config: &SimConfig, count: usize, seed: u64) -> Result<Vec<SimRecord>> {
    simulate_records_for(
        config,
        count,
        seed,
        &crate::method::plan::DiagnosisConfig::default(),
    )
}

/// [`simulate_records`] for records to be diagnosed with `diagnosis` (a gearbox file's
/// settings): the sample rate is checked against those.
pub fn simulate_records_for(
    config: &SimConfig,
    count: usize,
    seed: u64,
    diagnosis: &crate::method::plan::DiagnosisConfig,
) -> Result<Vec<SimRecord>> {
    use rayon::prelude::*;
    let band_hz = config.snr_band_hz(&config.layout()?);
    // Every record is held until all are written.
    if count.saturating_mul(config.n_samples()) > super::MAX_TOTAL_SAMPLES {
        return Err(Error::parameter(
            "records",
            format!(
                "{count} records of {} samples are more than the {} samples held at once",
                config.n_samples(),
                super::MAX_TOTAL_SAMPLES
            ),
        ));
    }
    config.check_diagnosable(diagnosis)?;
    let fc = config.input_rpm / 60.0;
    (0..count)
        .into_par_iter()
        .map(|i| {
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9).wrapping_add(i as u64));
            let t0 = rng.gen_range(0.0..1.0 / fc);
            let sim = simulate_clean(config, t0)?;
            let mut signal = sim.clean;
            let power = band_power(&signal, config.sample_rate_hz, band_hz);
            // Zero band power gives an all-zero record, and no noise to label "10 dB".
            if !(power > 0.0 && power.is_finite()) {
                return Err(Error::Simulation {
                    reason: format!(
                        "the sensor signal has no usable power ({power:?}) up to {band_hz:.0} Hz: \
                         check window_width_deg and the stiffnesses (k_min, k_max) in \
                         [simulation]; nothing was written"
                    ),
                });
            }
            add_white_noise(
                &mut signal,
                power / 10f64.powf(config.snr_db / 10.0),
                &mut rng,
            )?;
            Ok(SimRecord {
                id: format!("sim-{i:04}"),
                label: config.label(),
                fault: config.fault,
                start_s: t0,
                signal,
                steps: sim.steps,
                contact_margin: sim.contact_margin,
            })
        })
        .collect()
}

/// Writes simulated records as an archive in the default layout, with the simulation
/// parameters as root attributes.
pub fn write_simulated(path: &Path, config: &SimConfig, records: &[SimRecord]) -> Result<()> {
    // The archive holds f32: a sample past its range would be written as ±inf.
    if let Some(r) = records.iter().find(|r| !fits_f32(&r.signal)) {
        return Err(Error::Simulation {
            reason: format!(
                "record {} has samples that are not finite in 32-bit floats (snr_db {}); \
                 nothing was written to {}",
                r.id,
                config.snr_db,
                path.display()
            ),
        });
    }
    let signals: Vec<Vec<f64>> = records.iter().map(|r| r.signal.clone()).collect();
    let rpm = vec![config.input_rpm; records.len()];
    let ids: Vec<String> = records.iter().map(|r| r.id.clone()).collect();
    let labels: Vec<String> = records.iter().map(|r| r.label.clone()).collect();
    let p = &config.parameters;
    let f = |v: f64| AttrValue::F64(v);
    let mut attributes = vec![
        (
            "generator".to_string(),
            AttrValue::Str(format!(
                "epicycle {} simulate (lumped-parameter model, section 4.1)",
                env!("CARGO_PKG_VERSION")
            )),
        ),
        (
            "fault".into(),
            AttrValue::Str(
                config
                    .fault
                    .map_or("none".into(), |f| f.location.to_string()),
            ),
        ),
        (
            "stiffness_loss".into(),
            f(config.fault.map_or(0.0, |f| f.stiffness_loss)),
        ),
        (
            "faulty_planet".into(),
            AttrValue::I64(config.fault.map_or(-1, |f| f.planet as i64)),
        ),
        ("duration_s".into(), f(config.duration_s)),
        ("snr_db".into(), f(config.snr_db)),
        ("nominal_rpm".into(), f(config.input_rpm)),
        ("settle_s".into(), f(config.settle_s)),
        ("rtol".into(), f(config.rtol)),
        (
            "oversample".into(),
            AttrValue::I64(config.oversample as i64),
        ),
        ("window_width_deg".into(), f(config.window.width_deg)),
        ("housing_path".into(), f(config.housing_path)),
        ("k_min".into(), f(p.k_min)),
        ("k_max".into(), f(p.k_max)),
        ("contact_ratio".into(), f(p.contact_ratio)),
        ("te_amplitude".into(), f(p.te_amplitude)),
        ("edge_fraction".into(), f(p.edge_fraction)),
        ("bearing".into(), f(p.bearing)),
        ("planet_bearing".into(), f(p.planet_bearing)),
        ("ring_torsional".into(), f(p.ring_torsional)),
        ("carrier_torsional".into(), f(p.carrier_torsional)),
        ("pressure_angle_deg".into(), f(p.pressure_angle_deg)),
        ("module_mm".into(), f(p.module_mm)),
        ("damping_ratio".into(), f(p.damping_ratio)),
        ("output_torque_nm".into(), f(p.output_torque_nm)),
        (
            "start_s".into(),
            AttrValue::F64s(records.iter().map(|r| r.start_s).collect()),
        ),
        (
            "contact_margin".into(),
            AttrValue::F64s(records.iter().map(|r| r.contact_margin).collect()),
        ),
    ];
    match &config.fixed_stage {
        Some(fs) => {
            attributes.push((
                "fixed_wheel_teeth".into(),
                AttrValue::I64(fs.wheel_teeth as i64),
            ));
            attributes.push((
                "fixed_pinion_teeth".into(),
                AttrValue::I64(fs.pinion_teeth as i64),
            ));
        }
        None => attributes.push(("fixed_wheel_teeth".into(), AttrValue::I64(0))),
    }
    write_archive(
        path,
        &ArchiveContents {
            gearbox: &config.gearbox,
            sample_rate_hz: config.sample_rate_hz,
            signals: &signals,
            input_rpm: &rpm,
            ids: Some(&ids),
            labels: Some(&labels),
            attributes: &attributes,
        },
    )
}
