//! Record synthesis from the analytical model, evaluated in the time domain (eqs 1-4 sample by
//! sample, not through the line series of `model`, so each checks the other). It feeds `demo`,
//! the bundled datasets and the end-to-end tests: labelled fleets with noise, manufacturing
//! scatter and an imperfectly known speed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

use crate::method::geometry::{Fault, Gearbox, GearboxSpec};
use crate::method::model::{Condition, FaultModulation, ModelConfig, Window};

/// What the sensor sees besides the planetary stage.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorConfig {
    pub sample_rate_hz: f64,
    pub n_samples: usize,
    /// White noise, signal power over noise power in dB.
    pub snr_db: f64,
    /// The transfer-path window of the simulated sensor (it need not match the model's).
    pub window: Window,
    /// Mesh harmonics and their amplitudes X_j (Y_j = X_j).
    pub harmonics: Vec<(u32, f64)>,
    /// Extra stationary lines (Hz, amplitude).
    pub interference: Vec<(f64, f64)>,
    /// Extra lines locked to the shaft speed (carrier order, amplitude), e.g. the fixed-axis
    /// stage's mesh on the sun shaft at 48·(1 + Na/Ns) orders.
    pub interference_orders: Vec<(f64, f64)>,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            sample_rate_hz: 12_000.0,
            n_samples: 1 << 15,
            snr_db: 10.0,
            window: Window {
                width_deg: 100.0,
                ..Window::default()
            },
            harmonics: vec![(1, 1.0), (2, 0.7), (3, 0.5)],
            interference: Vec::new(),
            interference_orders: Vec::new(),
        }
    }
}

impl SensorConfig {
    /// The measured-signal case of issue #7: a partly windowed path (a window weight of 0.2:
    /// 80 % of each planet's vibration reaches the sensor wherever the planet is) and
    /// resonance-shaped harmonic gains, mesh harmonics 1-7 with the strongest at 5. Choose a
    /// speed that keeps 7·Na·fc under Nyquist (480 rpm for Na=84 at 12 kHz).
    pub fn partly_windowed_resonant() -> Self {
        SensorConfig {
            window: Window {
                width_deg: 100.0,
                floor: 0.8,
                ..Window::default()
            },
            harmonics: vec![
                (1, 0.1),
                (2, 0.15),
                (3, 0.2),
                (4, 0.4),
                (5, 1.0),
                (6, 0.6),
                (7, 0.3),
            ],
            ..SensorConfig::default()
        }
    }
}

/// Largest fault modulation depth a fleet may ask for.
pub const MAX_DEPTH: f64 = 10.0;
/// Largest harmonic gain: the mesh amplitudes are relative (default 1, 0.7, 0.5), and squares
/// of far larger ones overflow in the noise's power.
pub const MAX_HARMONIC_GAIN: f64 = 1e6;
/// Sample rates a sensor may have, Hz.
pub const SAMPLE_RATE_RANGE: std::ops::RangeInclusive<f64> = 1.0..=1e9;
/// Largest mean speed, rpm.
pub const MAX_RPM: f64 = 1e6;

impl SensorConfig {
    /// Refuses a sensor that would give records `diagnose` cannot read, or non-finite samples.
    pub fn validate(&self) -> crate::error::Result<()> {
        use crate::error::Error;
        if !SAMPLE_RATE_RANGE.contains(&self.sample_rate_hz) {
            return Err(Error::parameter(
                "sample_rate",
                format!(
                    "{:?} Hz is not in [{:?}, {:?}] Hz",
                    self.sample_rate_hz,
                    SAMPLE_RATE_RANGE.start(),
                    SAMPLE_RATE_RANGE.end()
                ),
            ));
        }
        let max = crate::simulate::MAX_RECORD_SAMPLES;
        if !(1..=max).contains(&self.n_samples) {
            return Err(Error::parameter(
                "samples",
                format!("{} samples per record is not in 1..={max}", self.n_samples),
            ));
        }
        crate::simulate::check_snr_db(self.snr_db)?;
        if self.harmonics.is_empty() {
            return Err(Error::parameter(
                "harmonic_gains",
                "need at least one harmonic",
            ));
        }
        for &(j, gain) in &self.harmonics {
            let top = crate::method::model::MAX_HARMONIC;
            if !(1..=top).contains(&j) {
                return Err(Error::parameter(
                    "harmonic_gains",
                    format!("harmonic {j} is not in 1..={top}"),
                ));
            }
            if !(gain.is_finite() && (0.0..=MAX_HARMONIC_GAIN).contains(&gain)) {
                return Err(Error::parameter(
                    "harmonic_gains",
                    format!(
                        "the gain {gain:?} of harmonic {j} is not in [0, {MAX_HARMONIC_GAIN:?}]"
                    ),
                ));
            }
        }
        for &(f, a) in self.interference.iter().chain(&self.interference_orders) {
            if !(f.is_finite() && a.is_finite() && a.abs() <= MAX_HARMONIC_GAIN) {
                return Err(Error::parameter(
                    "interference",
                    format!("a line at {f:?} of amplitude {a:?} is not finite and within ±{MAX_HARMONIC_GAIN:?}"),
                ));
            }
        }
        Ok(())
    }
}

/// Eqs 1-4 at carrier angles `phi[k]` (radians, cumulative), without noise.
pub fn planetary_signal(
    gearbox: &Gearbox,
    sensor: &SensorConfig,
    condition: &Condition,
    phi: &[f64],
) -> Vec<f64> {
    let na = gearbox.ring_teeth() as f64;
    let ns = gearbox.sun_teeth() as f64;
    let sun_order = na / ns;
    let planet_order = na / gearbox.planet_teeth() as f64;
    let psi = gearbox.planet_angles();
    let fault = condition.fault.as_ref();
    phi.iter()
        .map(|&ph| {
            let mut z = 0.0;
            for (i, &psi_i) in psi.iter().enumerate() {
                let w = sensor.window.value(ph - psi_i);
                if w == 0.0 {
                    continue;
                }
                let (mx, my) = modulation(fault, i, psi_i, ph, sun_order, planet_order);
                let mut xy = 0.0;
                for (ji, &(j, _)) in sensor.harmonics.iter().enumerate() {
                    let jf = j as f64;
                    let x_arg = jf * na * (ph - psi_i) + condition.ring_phase[ji];
                    let y_arg = jf * (na * ph + ns * psi_i + condition.sun_ring_phase)
                        + condition.sun_phase[ji];
                    xy += condition.ring_gain[i][ji]
                        * (mx * rustfft::num_complex::Complex64::cis(x_arg)).re;
                    xy += condition.sun_gain[i][ji]
                        * (my * rustfft::num_complex::Complex64::cis(y_arg)).re;
                }
                z += w * xy;
            }
            z
        })
        .collect()
}

/// `(1 + a)·e^{ib}` on the ring-planet and sun-planet mesh of planet `i`.
fn modulation(
    fault: Option<&FaultModulation>,
    i: usize,
    psi_i: f64,
    phi: f64,
    sun_order: f64,
    planet_order: f64,
) -> (
    rustfft::num_complex::Complex64,
    rustfft::num_complex::Complex64,
) {
    let one = rustfft::num_complex::Complex64::new(1.0, 0.0);
    match fault {
        None => (one, one),
        Some(m) => match m.fault {
            Fault::Ring => (m.value(phi - psi_i), one),
            Fault::Sun => (one, m.value(sun_order * phi + psi_i)),
            Fault::Planet if i == m.planet => {
                let theta = planet_order * phi;
                (m.value(theta), m.value(theta + PI))
            }
            Fault::Planet => (one, one),
        },
    }
}

/// How the carrier speed moves within a record, relative to its mean.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SpeedProfile {
    Constant,
    /// `1 + depth·sin(2π·cycles·t/T + phase)`.
    Sine {
        depth: f64,
        cycles: f64,
        phase: f64,
    },
    /// A linear ramp through the mean: `1 + fraction·(t/T − ½)`.
    RunUp {
        fraction: f64,
    },
    /// A slow wander of about ±depth: two incommensurate slow sines.
    Drift {
        depth: f64,
        phase: f64,
    },
}

impl SpeedProfile {
    /// Relative speed at time `t` of a record of duration `duration`.
    pub fn factor(&self, t: f64, duration: f64) -> f64 {
        let x = t / duration;
        match *self {
            SpeedProfile::Constant => 1.0,
            SpeedProfile::Sine {
                depth,
                cycles,
                phase,
            } => 1.0 + depth * (2.0 * PI * cycles * x + phase).sin(),
            SpeedProfile::RunUp { fraction } => 1.0 + fraction * (x - 0.5),
            SpeedProfile::Drift { depth, phase } => {
                1.0 + depth
                    * (0.6 * (2.0 * PI * 0.45 * x + phase).sin()
                        + 0.4 * (2.0 * PI * 1.15 * x + 2.0 * phase).sin())
            }
        }
    }

    /// ∫₀ᵗ factor dt, in closed form.
    fn integral(&self, t: f64, duration: f64) -> f64 {
        let x = t / duration;
        let osc = |depth: f64, cycles: f64, phase: f64| {
            let w = 2.0 * PI * cycles / duration;
            depth * ((phase).cos() - (w * t + phase).cos()) / w
        };
        match *self {
            SpeedProfile::Constant => t,
            SpeedProfile::Sine {
                depth,
                cycles,
                phase,
            } => t + osc(depth, cycles, phase),
            SpeedProfile::RunUp { fraction } => t + fraction * duration * (x * x / 2.0 - x / 2.0),
            SpeedProfile::Drift { depth, phase } => {
                t + osc(0.6 * depth, 0.45, phase) + osc(0.4 * depth, 1.15, 2.0 * phase)
            }
        }
    }

    /// Carrier angles (radians) of `n` samples at `sample_rate_hz`, mean speed `carrier_hz`.
    pub fn angles(&self, carrier_hz: f64, sample_rate_hz: f64, n: usize) -> Vec<f64> {
        let duration = n as f64 / sample_rate_hz;
        (0..n)
            .map(|k| 2.0 * PI * carrier_hz * self.integral(k as f64 / sample_rate_hz, duration))
            .collect()
    }
}

/// Carrier angles at constant speed.
pub fn constant_speed_angles(carrier_hz: f64, sample_rate_hz: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| 2.0 * PI * carrier_hz * k as f64 / sample_rate_hz)
        .collect()
}

/// One record of a fleet: the signal and what is known about it.
#[derive(Clone, Debug)]
pub struct SynthRecord {
    pub id: String,
    pub label: String,
    pub fault: Option<Fault>,
    /// Modulation depth of the fault (0 for healthy).
    pub depth: f64,
    /// Mean speed over the record.
    pub true_rpm: f64,
    /// How the speed moved within the record.
    pub speed: SpeedProfile,
    /// The speed as the user knows it (within `rpm_uncertainty`).
    pub input_rpm: f64,
    pub signal: Vec<f64>,
}

/// A labelled synthetic fleet: one gearbox, a healthy baseline and a set of test records.
#[derive(Clone, Debug)]
pub struct FleetConfig {
    pub gearbox: GearboxSpec,
    pub sensor: SensorConfig,
    pub nominal_rpm: f64,
    /// Record-to-record speed change (relative, uniform ±).
    pub rpm_spread: f64,
    /// How well the user knows the speed (relative, uniform ±).
    pub rpm_uncertainty: f64,
    /// Speed variation within each record (its phase is drawn per record).
    pub speed: SpeedProfile,
    /// Manufacturing scatter of per-planet mesh amplitudes (relative σ), fixed per gearbox.
    pub planet_scatter: f64,
    /// Record-to-record variation of mesh amplitudes (relative σ), e.g. load.
    pub record_scatter: f64,
    /// Fault modulation harmonics in the synthesized fault.
    pub fault_harmonics: u32,
    pub baseline_records: usize,
    pub healthy_records: usize,
    /// Faults and depths in the test set, `records_per_case` each.
    pub cases: Vec<(Fault, f64)>,
    pub records_per_case: usize,
    pub seed: u64,
}

impl Default for FleetConfig {
    fn default() -> Self {
        let mut cases = Vec::new();
        for f in Fault::ALL {
            for d in [0.05, 0.2, 0.5] {
                cases.push((f, d));
            }
        }
        FleetConfig {
            gearbox: GearboxSpec::paper_simulation(),
            sensor: SensorConfig::default(),
            nominal_rpm: 913.0,
            rpm_spread: 0.01,
            rpm_uncertainty: 0.01,
            speed: SpeedProfile::Constant,
            planet_scatter: 0.05,
            record_scatter: 0.02,
            fault_harmonics: 8,
            baseline_records: 6,
            healthy_records: 4,
            cases,
            records_per_case: 1,
            seed: 7,
        }
    }
}

/// Depth names used in labels: incipient below 0.1, moderate below 0.35, large above.
pub fn depth_class(depth: f64) -> &'static str {
    if depth <= 0.0 {
        "none"
    } else if depth < 0.1 {
        "small"
    } else if depth < 0.35 {
        "moderate"
    } else {
        "large"
    }
}

/// A synthesized fleet: baseline and test records of one gearbox.
pub struct Fleet {
    pub gearbox: Gearbox,
    pub baseline: Vec<SynthRecord>,
    pub test: Vec<SynthRecord>,
}

impl FleetConfig {
    /// Refuses settings that describe no real recording: a speed that is not positive or can
    /// reach zero within a record, scatters and depths that are negative or not finite.
    pub fn validate(&self) -> crate::error::Result<()> {
        use crate::error::Error;
        let finite_at_least_0 = |name: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::parameter(
                    name,
                    format!("{v} is not a finite number ≥ 0"),
                ))
            }
        };
        if !(self.nominal_rpm.is_finite() && self.nominal_rpm > 0.0) {
            return Err(Error::parameter(
                "nominal_rpm",
                format!("{} is not a positive speed", self.nominal_rpm),
            ));
        }
        for (name, v) in [
            ("rpm_spread", self.rpm_spread),
            ("rpm_uncertainty", self.rpm_uncertainty),
        ] {
            finite_at_least_0(name, v)?;
            if v >= 0.5 {
                return Err(Error::parameter(name, format!("{v} is not below 0.5")));
            }
        }
        if self.nominal_rpm > MAX_RPM {
            return Err(Error::parameter(
                "nominal_rpm",
                format!(
                    "{:?} rpm is above the {MAX_RPM:?} supported",
                    self.nominal_rpm
                ),
            ));
        }
        finite_at_least_0("planet_scatter", self.planet_scatter)?;
        finite_at_least_0("record_scatter", self.record_scatter)?;
        for &(_, depth) in &self.cases {
            finite_at_least_0("depths", depth)?;
            if depth > MAX_DEPTH {
                return Err(Error::parameter(
                    "depths",
                    format!(
                        "{depth:?} is above {MAX_DEPTH:?}: each fault harmonic would modulate \
                         the mesh by more than {MAX_DEPTH:?} times its amplitude"
                    ),
                ));
            }
        }
        self.sensor.validate()?;
        // A mesh above Nyquist is removed by the front end: the records would hold no mesh
        // line, only their labels (`simulate` refuses such a rate too).
        let mesh_hz = Gearbox::new(self.gearbox.clone())?
            .kinematics(self.nominal_rpm)?
            .mesh_hz;
        if !(self.sensor.sample_rate_hz > 2.0 * mesh_hz) {
            return Err(Error::parameter(
                "sample_rate",
                format!(
                    "{:?} Hz is below twice the mesh frequency ({mesh_hz:.1} Hz at {} rpm): the \
                     anti-alias filter would remove every mesh line; use at least {:.0} Hz",
                    self.sensor.sample_rate_hz,
                    self.nominal_rpm,
                    (2.0 * mesh_hz).ceil() + 1.0
                ),
            ));
        }
        let test = self
            .cases
            .len()
            .saturating_mul(self.records_per_case)
            .saturating_add(self.healthy_records);
        let records = test.saturating_add(self.baseline_records);
        if records == 0 {
            return Err(Error::parameter(
                "records",
                "the fleet would hold no record",
            ));
        }
        // Every record is held until it is written.
        if records.saturating_mul(self.sensor.n_samples) > crate::simulate::MAX_TOTAL_SAMPLES {
            return Err(Error::parameter(
                "records",
                format!(
                    "{records} records of {} samples are more than the {} samples held at once",
                    self.sensor.n_samples,
                    crate::simulate::MAX_TOTAL_SAMPLES
                ),
            ));
        }
        // The relative speed stays above 0 over the whole record.
        let reach = match self.speed {
            SpeedProfile::Constant => 0.0,
            SpeedProfile::Sine { depth, cycles, .. } => {
                if !cycles.is_finite() {
                    return Err(Error::parameter("speed", "the cycles must be finite"));
                }
                depth
            }
            SpeedProfile::RunUp { fraction } => fraction.abs() / 2.0,
            SpeedProfile::Drift { depth, .. } => depth,
        };
        if !(reach.is_finite() && (0.0..1.0).contains(&reach)) {
            return Err(Error::parameter(
                "speed",
                format!("a variation of ±{reach} would stop or reverse the gearbox (need < 1)"),
            ));
        }
        Ok(())
    }

    pub fn generate(&self) -> crate::error::Result<Fleet> {
        self.validate()?;
        let gearbox = Gearbox::new(self.gearbox.clone())?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let nj = self.sensor.harmonics.len();
        let p = gearbox.planets();
        let normal = Normal::new(0.0, 1.0).expect("unit normal");
        // The box's own manufacturing scatter, shared by all its records.
        let box_gain: Vec<Vec<f64>> = (0..p)
            .map(|_| {
                (0..nj)
                    .map(|_| 1.0 + self.planet_scatter * normal.sample(&mut rng))
                    .collect()
            })
            .collect();
        let ring_phase: Vec<f64> = (0..nj).map(|_| rng.gen_range(0.0..2.0 * PI)).collect();
        let sun_phase: Vec<f64> = (0..nj).map(|_| rng.gen_range(0.0..2.0 * PI)).collect();

        let make = |rng: &mut ChaCha8Rng, idx: usize, fault: Option<(Fault, f64)>| {
            let gain = |rng: &mut ChaCha8Rng| -> Vec<Vec<f64>> {
                box_gain
                    .iter()
                    .map(|row| {
                        row.iter()
                            .zip(&self.sensor.harmonics)
                            .map(|(g, &(_, amp))| {
                                amp * g * (1.0 + self.record_scatter * normal.sample(rng))
                            })
                            .collect()
                    })
                    .collect()
            };
            let condition = Condition {
                ring_gain: gain(rng),
                sun_gain: gain(rng),
                ring_phase: ring_phase.clone(),
                sun_phase: sun_phase.clone(),
                sun_ring_phase: 0.0,
                fault: fault.map(|(f, d)| {
                    let mut m = FaultModulation::uniform(f, self.fault_harmonics, d, 0.2 * d);
                    m.planet = rng.gen_range(0..p);
                    m
                }),
            };
            let true_rpm = self.nominal_rpm * (1.0 + rng.gen_range(-1.0..=1.0) * self.rpm_spread);
            let input_rpm = true_rpm * (1.0 + rng.gen_range(-1.0..=1.0) * self.rpm_uncertainty);
            let speed = match self.speed {
                SpeedProfile::Sine { depth, cycles, .. } => SpeedProfile::Sine {
                    depth,
                    cycles,
                    phase: rng.gen_range(0.0..2.0 * PI),
                },
                SpeedProfile::Drift { depth, .. } => SpeedProfile::Drift {
                    depth,
                    phase: rng.gen_range(0.0..2.0 * PI),
                },
                other => other,
            };
            let signal = synthesize(
                &gearbox,
                &self.sensor,
                &condition,
                true_rpm / 60.0,
                speed,
                rng,
            );
            let (label, depth) = match fault {
                None => ("healthy".to_string(), 0.0),
                Some((f, d)) => (format!("{}:{}", f, depth_class(d)), d),
            };
            SynthRecord {
                id: format!("rec-{idx:04}"),
                label,
                fault: fault.map(|(f, _)| f),
                depth,
                true_rpm,
                speed,
                input_rpm,
                signal,
            }
        };

        let baseline: Vec<SynthRecord> = (0..self.baseline_records)
            .map(|i| make(&mut rng, i, None))
            .collect();
        let mut test = Vec::new();
        for i in 0..self.healthy_records {
            test.push(make(&mut rng, test.len(), None));
            let _ = i;
        }
        for &(f, d) in &self.cases {
            for _ in 0..self.records_per_case {
                test.push(make(&mut rng, test.len(), Some((f, d))));
            }
        }
        // What the checks above cannot foresee (a speed and gain that overflow together) is
        // refused here rather than written.
        if let Some(r) = baseline
            .iter()
            .chain(&test)
            .find(|r| r.signal.iter().any(|v| !v.is_finite()))
        {
            return Err(crate::error::Error::Simulation {
                reason: format!(
                    "record {} ({}) has non-finite samples; nothing was written",
                    r.id, r.label
                ),
            });
        }
        Ok(Fleet {
            gearbox,
            baseline,
            test,
        })
    }
}

/// One noisy record of `condition` at mean carrier speed `carrier_hz`, its speed following
/// `profile`.
pub fn synthesize(
    gearbox: &Gearbox,
    sensor: &SensorConfig,
    condition: &Condition,
    carrier_hz: f64,
    profile: SpeedProfile,
    rng: &mut impl Rng,
) -> Vec<f64> {
    let phi = profile.angles(carrier_hz, sensor.sample_rate_hz, sensor.n_samples);
    let mut z = match front_end_oversampling(gearbox, sensor, &phi) {
        1 => planetary_signal(gearbox, sensor, condition, &phi),
        os => band_limited_signal(gearbox, sensor, condition, carrier_hz, profile, os),
    };
    for &(order, amp) in &sensor.interference_orders {
        let phase = rng.gen_range(0.0..2.0 * PI);
        for (v, &ph) in z.iter_mut().zip(&phi) {
            *v += amp * (order * ph + phase).cos();
        }
    }
    for &(hz, amp) in &sensor.interference {
        let phase = rng.gen_range(0.0..2.0 * PI);
        for (k, v) in z.iter_mut().enumerate() {
            *v += amp * (2.0 * PI * hz * k as f64 / sensor.sample_rate_hz + phase).cos();
        }
    }
    add_noise(&mut z, sensor.snr_db, rng);
    z
}

/// How many times the output rate the sensor's front end samples at, so that nothing the
/// model puts above Nyquist folds back into the record: 1 when every mesh harmonic with half a
/// mesh order of sidebands stays under fs/2 at the record's fastest instant (the record is
/// then synthesized at its own rate, as before), else enough that what lies above the
/// anti-alias filter's cut (0.45·fs) lands beyond it once sampled. A real acquisition filters
/// before it samples; without this, a gear set whose upper harmonics pass Nyquist (82/38/22 P5
/// at 20 kHz: harmonics 6-7 at 11-14 kHz) put their folded images on other hypotheses' lines.
pub fn front_end_oversampling(gearbox: &Gearbox, sensor: &SensorConfig, phi: &[f64]) -> usize {
    let fs = sensor.sample_rate_hz;
    let fastest_carrier_hz = phi
        .windows(2)
        .map(|w| (w[1] - w[0]) * fs / (2.0 * PI))
        .fold(0.0, f64::max);
    let top_harmonic = sensor.harmonics.iter().map(|h| h.0).max().unwrap_or(0) as f64;
    let top_hz = (top_harmonic + 0.5) * gearbox.ring_teeth() as f64 * fastest_carrier_hz;
    if !(top_hz.is_finite() && fs > 0.0) || top_hz <= 0.5 * fs {
        return 1;
    }
    // Past 8× (harmonics far above the sample rate) what is left folds, as before.
    ((top_hz / fs + 0.55).ceil() as usize).clamp(2, 8)
}

/// [`planetary_signal`] as the front end delivers it: synthesized at `os`× the rate and
/// decimated through the simulator's anti-alias filter (flat to 0.4·fs, cut at 0.45·fs).
fn band_limited_signal(
    gearbox: &Gearbox,
    sensor: &SensorConfig,
    condition: &Condition,
    carrier_hz: f64,
    profile: SpeedProfile,
    os: usize,
) -> Vec<f64> {
    let taps = super::signal::decimation_filter(os);
    let (n, mid) = (sensor.n_samples, taps.len() / 2);
    if n == 0 {
        return Vec::new();
    }
    let raw_fs = sensor.sample_rate_hz * os as f64;
    let duration = n as f64 / sensor.sample_rate_hz;
    // Output sample k is the filter centred on raw sample k·os + mid, at time k/fs.
    let phi: Vec<f64> = (0..(n - 1) * os + taps.len())
        .map(|i| {
            let t = (i as f64 - mid as f64) / raw_fs;
            2.0 * PI * carrier_hz * profile.integral(t, duration)
        })
        .collect();
    let raw = planetary_signal(gearbox, sensor, condition, &phi);
    super::signal::decimate(&raw, &taps, os, n)
}

/// Adds white Gaussian noise at `snr_db` below the signal's power.
pub fn add_noise(z: &mut [f64], snr_db: f64, rng: &mut impl Rng) {
    let power = z.iter().map(|v| v * v).sum::<f64>() / z.len().max(1) as f64;
    let sigma = (power / 10f64.powf(snr_db / 10.0)).sqrt();
    if sigma > 0.0 && sigma.is_finite() {
        let normal = Normal::new(0.0, sigma).expect("finite sigma");
        for v in z.iter_mut() {
            *v += normal.sample(rng);
        }
    }
}

/// The model's ideal condition with the sensor's harmonic amplitudes, for tests that compare
/// the synthesized spectrum with the template.
pub fn ideal_condition(
    gearbox: &Gearbox,
    sensor: &SensorConfig,
    fault: Option<FaultModulation>,
) -> Condition {
    let config = ModelConfig {
        mesh_harmonics: sensor.harmonics.iter().map(|h| h.0).collect(),
        ..ModelConfig::default()
    };
    let mut c = Condition::ideal(gearbox, &config, crate::method::model::Hypothesis::Healthy);
    for row in c.ring_gain.iter_mut().chain(c.sun_gain.iter_mut()) {
        for (g, &(_, amp)) in row.iter_mut().zip(&sensor.harmonics) {
            *g = amp;
        }
    }
    c.fault = fault;
    c
}

/// Writes records as an archive in the default layout, with ids, labels, and the generator's
/// parameters (true speeds and fault depths included) as root attributes.
pub fn write_records(
    path: &std::path::Path,
    config: &FleetConfig,
    records: &[SynthRecord],
) -> crate::error::Result<()> {
    use crate::fleet::archive::{write_archive, ArchiveContents, AttrValue};
    // The archive holds f32: a sample past its range would be written as ±inf.
    if let Some(r) = records
        .iter()
        .find(|r| !crate::simulate::signal::fits_f32(&r.signal))
    {
        return Err(crate::error::Error::Simulation {
            reason: format!(
                "record {} has samples that are not finite in 32-bit floats (snr_db {}); \
                 nothing was written to {}",
                r.id,
                config.sensor.snr_db,
                path.display()
            ),
        });
    }
    let signals: Vec<Vec<f64>> = records.iter().map(|r| r.signal.clone()).collect();
    let rpm: Vec<f64> = records.iter().map(|r| r.input_rpm).collect();
    let ids: Vec<String> = records.iter().map(|r| r.id.clone()).collect();
    let labels: Vec<String> = records.iter().map(|r| r.label.clone()).collect();
    let attributes = vec![
        (
            "generator".to_string(),
            AttrValue::Str(format!(
                "epicycle {} synth (analytical model, eqs 1-5)",
                env!("CARGO_PKG_VERSION")
            )),
        ),
        ("snr_db".to_string(), AttrValue::F64(config.sensor.snr_db)),
        (
            "nominal_rpm".to_string(),
            AttrValue::F64(config.nominal_rpm),
        ),
        (
            "rpm_uncertainty".to_string(),
            AttrValue::F64(config.rpm_uncertainty),
        ),
        (
            "window_width_deg".to_string(),
            AttrValue::F64(config.sensor.window.width_deg),
        ),
        (
            "window_floor".to_string(),
            AttrValue::F64(config.sensor.window.floor),
        ),
        (
            "harmonics".to_string(),
            AttrValue::F64s(config.sensor.harmonics.iter().map(|h| h.0 as f64).collect()),
        ),
        (
            "harmonic_gains".to_string(),
            AttrValue::F64s(config.sensor.harmonics.iter().map(|h| h.1).collect()),
        ),
        (
            "planet_scatter".to_string(),
            AttrValue::F64(config.planet_scatter),
        ),
        ("seed".to_string(), AttrValue::I64(config.seed as i64)),
        (
            "true_rpm".to_string(),
            AttrValue::F64s(records.iter().map(|r| r.true_rpm).collect()),
        ),
        (
            "depth".to_string(),
            AttrValue::F64s(records.iter().map(|r| r.depth).collect()),
        ),
    ];
    write_archive(
        path,
        &ArchiveContents {
            gearbox: &config.gearbox,
            sample_rate_hz: config.sensor.sample_rate_hz,
            signals: &signals,
            input_rpm: &rpm,
            ids: Some(&ids),
            labels: Some(&labels),
            attributes: &attributes,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::model::{evaluate, Hypothesis};
    use crate::method::spectrum::SpectrumAnalyzer;

    /// 76/32/22 P6 at 20 kHz with energy at mesh harmonics 4 and 6: the 6th (10.7 kHz) lies
    /// above Nyquist. Sampled straight, it folds to 9.28 kHz, onto the 5th harmonic's planet
    /// lines; through the front end it is gone, and the 4th (7.1 kHz, in the passband) reads
    /// as before.
    /// Settings no recording could have are refused by name before anything is drawn.
    #[test]
    fn impossible_settings_are_refused() {
        let ok = FleetConfig::default();
        assert!(ok.validate().is_ok());
        let cases: [(FleetConfig, &str); 6] = [
            (
                FleetConfig {
                    nominal_rpm: 0.0,
                    ..ok.clone()
                },
                "nominal_rpm",
            ),
            (
                FleetConfig {
                    rpm_spread: f64::NAN,
                    ..ok.clone()
                },
                "rpm_spread",
            ),
            (
                FleetConfig {
                    cases: vec![(Fault::Sun, -1.0)],
                    ..ok.clone()
                },
                "depths",
            ),
            (
                FleetConfig {
                    speed: SpeedProfile::Drift {
                        depth: 2.0,
                        phase: 0.0,
                    },
                    ..ok.clone()
                },
                "would stop or reverse",
            ),
            (
                FleetConfig {
                    speed: SpeedProfile::RunUp { fraction: 2.0 },
                    ..ok.clone()
                },
                "would stop or reverse",
            ),
            (
                FleetConfig {
                    record_scatter: f64::INFINITY,
                    ..ok.clone()
                },
                "record_scatter",
            ),
        ];
        for (config, want) in cases {
            let e = config.generate().err().unwrap().to_string();
            assert!(e.contains(want), "{e}");
        }
    }

    /// Sweep 22, findings 5 and 10: an SNR whose noise overflows f32 (−800 dB) or f64
    /// (−4000 dB, which wrote no noise at all), and a rate under twice the mesh frequency (the
    /// front end removed every line and left labelled near-silence), are refused by name.
    #[test]
    fn extreme_snr_and_a_rate_under_the_mesh_are_refused() {
        let ok = FleetConfig::default();
        for snr_db in [-800.0, -4000.0, 1e4] {
            let c = FleetConfig {
                sensor: SensorConfig {
                    snr_db,
                    ..SensorConfig::default()
                },
                ..ok.clone()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("`snr_db`") && e.contains("dB is not in"), "{e}");
        }
        let c = FleetConfig {
            sensor: SensorConfig {
                sample_rate_hz: 1000.0,
                ..SensorConfig::default()
            },
            ..ok.clone()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("`sample_rate`") && e.contains("twice the mesh frequency (1521.7 Hz"),
            "{e}"
        );
        ok.validate().unwrap();
        // What reaches the archive must be finite as f32.
        let small = FleetConfig {
            sensor: SensorConfig {
                n_samples: 4096,
                ..SensorConfig::default()
            },
            baseline_records: 1,
            healthy_records: 1,
            cases: Vec::new(),
            ..ok.clone()
        };
        let mut fleet = small.generate().unwrap();
        fleet.baseline[0].signal[0] = 1e39;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("b.h5");
        let e = write_records(&path, &small, &fleet.baseline)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not finite in 32-bit floats"), "{e}");
        assert!(!path.exists());
    }

    /// Settings that would write infinite, NaN, empty or oversized records are refused.
    #[test]
    fn unusable_fleets_are_refused() {
        let ok = FleetConfig::default();
        let sensor = |s: SensorConfig| FleetConfig {
            sensor: s,
            ..ok.clone()
        };
        let cases: Vec<(FleetConfig, &str)> = vec![
            (
                FleetConfig {
                    cases: vec![(Fault::Sun, 1e300)],
                    ..ok.clone()
                },
                "`depths`",
            ),
            (
                sensor(SensorConfig {
                    harmonics: vec![(1, 1e300)],
                    ..SensorConfig::default()
                }),
                "`harmonic_gains`",
            ),
            (
                sensor(SensorConfig {
                    sample_rate_hz: 1e-300,
                    ..SensorConfig::default()
                }),
                "`sample_rate`",
            ),
            (
                sensor(SensorConfig {
                    n_samples: 1 << 32,
                    ..SensorConfig::default()
                }),
                "`samples`",
            ),
            (
                sensor(SensorConfig {
                    n_samples: 0,
                    ..SensorConfig::default()
                }),
                "`samples`",
            ),
            (
                FleetConfig {
                    baseline_records: 0,
                    healthy_records: 0,
                    records_per_case: 0,
                    ..ok.clone()
                },
                "no record",
            ),
            (
                FleetConfig {
                    records_per_case: usize::MAX,
                    ..ok.clone()
                },
                "`records`",
            ),
            (
                FleetConfig {
                    nominal_rpm: 1e300,
                    ..ok.clone()
                },
                "`nominal_rpm`",
            ),
        ];
        for (config, want) in cases {
            let e = config.generate().err().unwrap().to_string();
            assert!(e.contains(want), "{e}");
        }
    }

    #[test]
    fn what_lies_above_nyquist_is_filtered_not_folded() {
        let gearbox = Gearbox::new(GearboxSpec::new(76, 32, 22, 6)).unwrap();
        let (n, fs, fc) = (1 << 16, 20_000.0, 23.5);
        let sensor = SensorConfig {
            sample_rate_hz: fs,
            n_samples: n,
            snr_db: 300.0,
            harmonics: vec![(4, 1.0), (6, 0.5)],
            ..SensorConfig::default()
        };
        let condition = ideal_condition(&gearbox, &sensor, None);
        let profile = SpeedProfile::Constant;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let phi = profile.angles(fc, fs, n);
        assert_eq!(front_end_oversampling(&gearbox, &sensor, &phi), 2);
        let folded = planetary_signal(&gearbox, &sensor, &condition, &phi);
        let filtered = synthesize(&gearbox, &sensor, &condition, fc, profile, &mut rng);
        let analyzer = SpectrumAnalyzer::new(n, fs);
        let (a, b) = (
            analyzer.analyze(&folded, n / 2).magnitude,
            analyzer.analyze(&filtered, n / 2).magnitude,
        );
        let df = fs / n as f64;
        let peak = |m: &[f64], hz: f64| {
            let k = (hz / df).round() as usize;
            m[k - 3..=k + 3].iter().cloned().fold(0.0, f64::max)
        };
        let mesh = 76.0 * fc;
        let image = fs - 6.0 * mesh;
        assert!(
            peak(&a, image) > 0.1,
            "the straight sampling folds the 6th harmonic"
        );
        assert!(
            peak(&b, image) < 1e-3 * peak(&a, image),
            "{} against {}",
            peak(&b, image),
            peak(&a, image)
        );
        // The 4th harmonic's strongest sideband (six planets cancel its mesh line).
        let region = |m: &[f64]| {
            let (lo, hi) = ((3.5 * mesh / df) as usize, (4.5 * mesh / df) as usize);
            m[lo..hi].iter().cloned().fold(0.0, f64::max)
        };
        let (fourth_a, fourth_b) = (region(&a), region(&b));
        assert!(fourth_a > 0.1, "{fourth_a}");
        assert!(
            (fourth_a - fourth_b).abs() < 0.01 * fourth_a,
            "{fourth_a} {fourth_b}"
        );
        // A record whose harmonics stay under Nyquist is sampled at its own rate, as before.
        let low = SensorConfig {
            harmonics: vec![(1, 1.0), (2, 0.7), (3, 0.5)],
            ..sensor.clone()
        };
        assert_eq!(front_end_oversampling(&gearbox, &low, &phi), 1);
    }

    /// The time-domain synthesis and the line series are two evaluations of eqs 1-5: with the
    /// lines placed exactly on bins, the spectrum must read the template's magnitudes and
    /// nothing else.
    #[test]
    fn time_domain_synthesis_matches_the_line_series() {
        let gearbox = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let (n, fs) = (1 << 17, 16384.0);
        let df = fs / n as f64;
        // 252 bins per carrier order puts every order k + l·25/7 and k + l·25/9 on a bin.
        let fc = 252.0 * df;
        let sensor = SensorConfig {
            sample_rate_hz: fs,
            n_samples: n,
            window: Window::default(),
            harmonics: vec![(1, 1.0), (2, 0.6)],
            ..SensorConfig::default()
        };
        let config = ModelConfig {
            mesh_harmonics: vec![1, 2],
            prune: 1e-4,
            ..ModelConfig::default()
        };
        for fault in [
            None,
            Some(Fault::Ring),
            Some(Fault::Sun),
            Some(Fault::Planet),
        ] {
            let modulation = fault.map(|f| FaultModulation::uniform(f, 3, 0.3, 0.1));
            let condition = ideal_condition(&gearbox, &sensor, modulation);
            let phi = constant_speed_angles(fc, fs, n);
            let z = planetary_signal(&gearbox, &sensor, &condition, &phi);
            let spectrum = SpectrumAnalyzer::new(n, fs).analyze(&z, n / 2);
            let template = evaluate(&gearbox, &config, &condition);
            assert_eq!(
                template.hypothesis,
                fault.map_or(Hypothesis::Healthy, Hypothesis::Fault)
            );
            let peak = template.max_magnitude();
            let mut on_line = vec![false; spectrum.magnitude.len()];
            for line in &template.lines {
                let bin = (line.order * fc / df).round() as usize;
                let measured = spectrum.magnitude[bin];
                assert!(
                    (measured - line.magnitude()).abs() < 2e-3 * peak,
                    "{fault:?} order {}: spectrum {measured}, model {}",
                    line.order,
                    line.magnitude()
                );
                on_line[bin - 1..=bin + 1].fill(true);
            }
            let stray = spectrum
                .magnitude
                .iter()
                .zip(&on_line)
                .filter(|(_, &on)| !on)
                .map(|(m, _)| *m)
                .fold(0.0, f64::max);
            assert!(
                stray < 2e-3 * peak,
                "{fault:?}: unexplained line of {stray}"
            );
        }
    }

    #[test]
    fn fleet_is_labelled_and_deterministic() {
        let cfg = FleetConfig {
            sensor: SensorConfig {
                n_samples: 4096,
                ..SensorConfig::default()
            },
            ..FleetConfig::default()
        };
        let a = cfg.generate().unwrap();
        let b = cfg.generate().unwrap();
        assert_eq!(a.baseline.len(), 6);
        assert_eq!(a.test.len(), 4 + 9);
        assert_eq!(a.test[4].label, "ring:small");
        assert_eq!(a.test[0].signal, b.test[0].signal);
        for r in a.baseline.iter().chain(&a.test) {
            assert!((r.input_rpm / r.true_rpm - 1.0).abs() <= 0.0100001);
            assert!(r.signal.iter().all(|v| v.is_finite()));
        }
    }
}
