//! What the dynamic simulation is given: body inertias, mesh and bearing stiffnesses, the
//! optional fixed-axis stage, the fault, and the `[simulation]` section of a gearbox TOML.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;

use crate::error::{Error, Result};
use crate::method::geometry::{Fault, Gearbox, GearboxSpec};
use crate::method::model::Window;
use crate::simulate::{MAX_RECORD_SAMPLES, MAX_SIMULATED_SAMPLES};

/// Mass and rotational inertia (as I/r², kg) of one body.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inertia {
    pub mass: f64,
    pub inertia_over_r2: f64,
}

/// Physical parameters. Defaults: the paper where it gives a value, Lin & Parker (1999)
/// otherwise, our choices last (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Parameters {
    pub sun: Inertia,
    pub ring: Inertia,
    pub carrier: Inertia,
    pub planet: Inertia,
    /// Mesh stiffness in single and double tooth contact, N/m (paper: 3e8, 5e8).
    pub k_min: f64,
    pub k_max: f64,
    /// Average number of tooth pairs in contact; double contact for `contact_ratio − 1` of a cycle.
    pub contact_ratio: f64,
    /// Peak of the saw-tooth transmission error, m (paper: 5 µm).
    pub te_amplitude: f64,
    /// Raised-cosine edge width, in mesh cycles.
    pub edge_fraction: f64,
    /// Bearing stiffness of sun, ring and carrier in x and y, N/m (Lin & Parker: 1e8).
    pub bearing: f64,
    /// Planet pin (carrier-planet) stiffness, N/m (Lin & Parker: 1e8).
    pub planet_bearing: f64,
    /// Torsional supports in u = r·θ units, N/m: ring (Lin & Parker: 1e9), carrier (the input
    /// shaft; ours: 1e8), sun (0: held by the load through the output shaft).
    pub ring_torsional: f64,
    pub carrier_torsional: f64,
    pub sun_torsional: f64,
    /// Pressure angle of the planetary stage (Lin & Parker: 24.6°).
    pub pressure_angle_deg: f64,
    /// Module in mm; base radii follow from the tooth counts.
    pub module_mm: f64,
    /// Viscous damping ratio of every mesh and bearing.
    pub damping_ratio: f64,
    /// Torque carried by the sun shaft, N·m (with the fixed-axis stage on, the pinion's load
    /// is this over the wheel/pinion ratio). Default 1000 N·m, our choice: the paper gives no
    /// load, and this model is linear, so it is valid only while every mesh stays in contact.
    /// With the 5 µm error the dynamic mesh force swings by ≈ 0.9 of the static one; below
    /// ≈ 770 N·m the paper box's ring meshes would pull (at the former 100 N·m every mesh did,
    /// by up to 3.5× its load). 1000 N·m is 6.4 kN per mesh, 320 N/mm on the ≈ 20 mm face
    /// that 4e8 N/m implies at ISO 6336's mesh stiffness of ≈ 20 N/(mm·µm): a moderate
    /// industrial tooth load. [`Simulated::contact_margin`] reports the margin for any box.
    pub output_torque_nm: f64,
    /// Phase γ between a planet's sun and ring meshes, in mesh cycles.
    pub sun_ring_phase_cycles: f64,
}

impl Default for Parameters {
    fn default() -> Self {
        Parameters {
            sun: Inertia {
                mass: 0.4,
                inertia_over_r2: 0.39,
            },
            ring: Inertia {
                mass: 2.35,
                inertia_over_r2: 3.00,
            },
            carrier: Inertia {
                mass: 5.43,
                inertia_over_r2: 6.29,
            },
            planet: Inertia {
                mass: 0.66,
                inertia_over_r2: 0.61,
            },
            k_min: 3e8,
            k_max: 5e8,
            contact_ratio: 1.6,
            te_amplitude: 5e-6,
            edge_fraction: 0.1,
            bearing: 1e8,
            planet_bearing: 1e8,
            ring_torsional: 1e9,
            carrier_torsional: 1e8,
            sun_torsional: 0.0,
            pressure_angle_deg: 24.6,
            // Lin & Parker's sun base diameter over 28 teeth at 24.6°.
            module_mm: 77.4 / (28.0 * 24.6f64.to_radians().cos()),
            damping_ratio: 0.05,
            // The smallest round load at which no mesh of the paper's box loses contact under
            // the 5 µm error (see the field's docs).
            output_torque_nm: 1000.0,
            sun_ring_phase_cycles: 0.0,
        }
    }
}

impl Parameters {
    /// Time average of the square-wave mesh stiffness.
    pub fn mean_mesh_stiffness(&self) -> f64 {
        self.k_min + (self.k_max - self.k_min) * (self.contact_ratio - 1.0)
    }

    pub fn validate(&self) -> Result<()> {
        for (name, b) in [
            ("sun", self.sun),
            ("ring", self.ring),
            ("carrier", self.carrier),
            ("planet", self.planet),
        ] {
            for (key, v) in [("mass", b.mass), ("inertia_over_r2", b.inertia_over_r2)] {
                if !(v > 0.0 && v.is_finite()) {
                    return Err(Error::parameter(
                        "simulation mass",
                        format!(
                            "[simulation.parameters.{name}] {key} = {v}: must be positive and \
                             finite"
                        ),
                    ));
                }
            }
        }
        positive("k_min", self.k_min)?;
        positive("k_max", self.k_max)?;
        if self.k_max < self.k_min {
            return Err(Error::parameter(
                "k_max",
                format!("{} is below k_min = {}", self.k_max, self.k_min),
            ));
        }
        positive("bearing", self.bearing)?;
        positive("planet_bearing", self.planet_bearing)?;
        positive("ring_torsional", self.ring_torsional)?;
        non_negative("carrier_torsional", self.carrier_torsional)?;
        non_negative("sun_torsional", self.sun_torsional)?;
        non_negative("te_amplitude", self.te_amplitude)?;
        non_negative("damping_ratio", self.damping_ratio)?;
        positive("module_mm", self.module_mm)?;
        if !(self.contact_ratio >= 1.0 && self.contact_ratio < 2.0) {
            return Err(Error::parameter("contact_ratio", "must be in [1, 2)"));
        }
        if !(self.edge_fraction > 0.0 && self.edge_fraction <= 0.25) {
            return Err(Error::parameter("edge_fraction", "must be in (0, 0.25]"));
        }
        if !(self.pressure_angle_deg > 0.0 && self.pressure_angle_deg < 45.0) {
            return Err(Error::parameter("pressure_angle_deg", "must be in (0, 45)"));
        }
        // Zero load: no mesh is preloaded, so every dynamic force separates the teeth and the
        // contact margin (force over static force) has nothing to measure against.
        if !(self.output_torque_nm.is_finite() && self.output_torque_nm != 0.0) {
            return Err(Error::parameter(
                "output_torque_nm",
                format!(
                    "{} N·m: must be finite and not 0 (with no load every mesh would separate, \
                     which this linear model does not represent)",
                    self.output_torque_nm
                ),
            ));
        }
        if !self.sun_ring_phase_cycles.is_finite() {
            return Err(Error::parameter(
                "sun_ring_phase_cycles",
                format!("{} must be finite", self.sun_ring_phase_cycles),
            ));
        }
        Ok(())
    }

    /// Refuses a model nothing holds for the static load: the output torque flows to the
    /// carrier's input shaft, so with `carrier_torsional = 0` the static deflection is that
    /// of a free rigid-body mode (near-singular, not exactly: rounding lets LU solve it into
    /// garbage). The mode analysis of a free carrier, Lin & Parker's, stays allowed.
    pub fn check_held(&self) -> Result<()> {
        if !(self.carrier_torsional > 0.0) {
            return Err(Error::parameter(
                "carrier_torsional",
                format!(
                    "[simulation.parameters] carrier_torsional = {}: the carrier must have a \
                     torsional support (the input shaft) to carry the output torque; with none \
                     the gear train turns freely and the static state is not defined",
                    self.carrier_torsional
                ),
            ));
        }
        Ok(())
    }
}

/// Signal-to-noise ratios a generator accepts, dB. Far below, the noise overflows the
/// archive's f32 samples (−800 dB wrote ±inf) or its variance overflows f64 (−4000 dB wrote a
/// noise-free record); far above, the noise is under f32's resolution of the signal.
pub const SNR_DB_RANGE: std::ops::RangeInclusive<f64> = -100.0..=300.0;

/// Refuses an SNR outside [`SNR_DB_RANGE`] (NaN included).
pub fn check_snr_db(snr_db: f64) -> Result<()> {
    if !SNR_DB_RANGE.contains(&snr_db) {
        return Err(Error::parameter(
            "snr_db",
            format!(
                "{snr_db} dB is not in [{}, {}] dB",
                SNR_DB_RANGE.start(),
                SNR_DB_RANGE.end()
            ),
        ));
    }
    Ok(())
}

fn positive(name: &'static str, v: f64) -> Result<()> {
    if !(v > 0.0 && v.is_finite()) {
        return Err(Error::parameter(
            name,
            format!("{v} is not a positive stiffness or size"),
        ));
    }
    Ok(())
}

fn non_negative(name: &'static str, v: f64) -> Result<()> {
    if !(v >= 0.0 && v.is_finite()) {
        return Err(Error::parameter(
            name,
            format!("{v} must be ≥ 0 and finite"),
        ));
    }
    Ok(())
}

/// The fixed-axis pair after the planetary stage: a wheel on the sun shaft and a pinion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FixedStage {
    pub wheel_teeth: u32,
    pub pinion_teeth: u32,
    pub wheel: Inertia,
    pub pinion: Inertia,
    pub bearing: f64,
    pub pressure_angle_deg: f64,
    pub module_mm: f64,
    /// Sun-shaft torsion between sun and wheel, referred to the sun's base radius, N/m.
    pub shaft_torsional: f64,
    /// Load on the pinion shaft, referred to the pinion's base radius, N/m.
    pub load_torsional: f64,
    /// Run-out of wheel and pinion: a transmission error at each shaft's speed, m.
    pub runout: f64,
}

impl Default for FixedStage {
    fn default() -> Self {
        FixedStage {
            wheel_teeth: 48,
            pinion_teeth: 30,
            wheel: Inertia {
                mass: 1.2,
                inertia_over_r2: 0.6,
            },
            pinion: Inertia {
                mass: 0.6,
                inertia_over_r2: 0.3,
            },
            bearing: 1e8,
            pressure_angle_deg: 20.0,
            module_mm: 3.0,
            shaft_torsional: 1e8,
            load_torsional: 1e8,
            runout: 1e-6,
        }
    }
}

/// Resolved geometry of one simulation, shared by the model and the sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct StageLayout {
    pub planet_angles: Vec<f64>,
    pub ring_teeth: u32,
    pub sun_teeth: u32,
    pub planet_teeth: u32,
    pub carrier_hz: f64,
    pub mesh_hz: f64,
    pub sun_base_radius: f64,
    pub ring_phase: Vec<f64>,
    pub sun_phase: Vec<f64>,
    pub fixed: Option<FixedLayout>,
    pub fault: Option<LocalFault>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct FixedLayout {
    pub wheel: Inertia,
    pub pinion: Inertia,
    pub bearing: f64,
    pub pressure_angle_deg: f64,
    pub shaft_torsional: f64,
    pub load_torsional: f64,
    pub wheel_base_radius: f64,
    pub pinion_base_radius: f64,
    pub mesh_hz: f64,
    /// Pinion torque over wheel torque (teeth ratio).
    pub ratio: f64,
    pub wheel_hz: f64,
    pub pinion_hz: f64,
    pub runout: f64,
}

/// A damaged tooth: where, and how much mesh stiffness it loses.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LocalFault {
    pub location: Fault,
    /// Fraction of the mesh stiffness lost while the tooth is in mesh, in [0, 1).
    pub stiffness_loss: f64,
    /// The faulty planet, for a planet fault.
    pub planet: usize,
}

impl StageLayout {
    pub(crate) fn sun_fault(&self, i: usize) -> Option<(u32, u32, f64)> {
        match self.fault {
            Some(f) if f.location == Fault::Sun => Some((self.sun_teeth, 0, 0.0)),
            Some(f) if f.location == Fault::Planet && f.planet == i => {
                // Half a planet revolution after the ring mesh (the model's shift π on y).
                let off = self.sun_phase[i] - self.planet_teeth as f64 / 2.0;
                Some((self.planet_teeth, 0, off))
            }
            _ => None,
        }
    }

    pub(crate) fn ring_fault(&self, i: usize) -> Option<(u32, u32, f64)> {
        match self.fault {
            Some(f) if f.location == Fault::Ring => Some((self.ring_teeth, 0, 0.0)),
            Some(f) if f.location == Fault::Planet && f.planet == i => {
                Some((self.planet_teeth, 0, self.ring_phase[i]))
            }
            _ => None,
        }
    }
}

/// Everything one simulated record needs.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    pub gearbox: GearboxSpec,
    pub fixed_stage: Option<FixedStage>,
    pub parameters: Parameters,
    pub input_rpm: f64,
    pub fault: Option<LocalFault>,
    pub duration_s: f64,
    pub sample_rate_hz: f64,
    pub snr_db: f64,
    /// Simulated time discarded before the record starts, so the start-up transient decays.
    pub settle_s: f64,
    /// Transfer-path window of each planet.
    pub window: Window,
    /// Gain of the fixed-axis stage's path through the housing.
    pub housing_path: f64,
    /// Integrator relative tolerance.
    pub rtol: f64,
    pub oversample: usize,
    /// Highest mesh harmonic the records must carry (the diagnosis uses 1-3).
    pub max_mesh_harmonic: u32,
}

impl SimConfig {
    /// The paper's simulated box: Na=100, Ns=28, Np=36, P=4, fixed-axis 48/30, 913 rpm,
    /// 20 kHz, 10 dB SNR.
    pub fn paper() -> Self {
        SimConfig {
            gearbox: GearboxSpec::paper_simulation(),
            fixed_stage: Some(FixedStage::default()),
            parameters: Parameters::default(),
            input_rpm: 913.0,
            fault: None,
            duration_s: 10.0,
            sample_rate_hz: 20_000.0,
            snr_db: 10.0,
            settle_s: 0.2,
            window: Window {
                width_deg: 100.0,
                ..Window::default()
            },
            housing_path: 1.0,
            rtol: 1e-4,
            oversample: 4,
            max_mesh_harmonic: 3,
        }
    }

    /// Checks the configuration and resolves the geometry.
    pub fn layout(&self) -> Result<StageLayout> {
        let gearbox = Gearbox::new(self.gearbox.clone())?;
        self.parameters.validate()?;
        let k = gearbox.kinematics(self.input_rpm)?;
        if !(self.duration_s > 0.0 && self.duration_s <= 3600.0) {
            return Err(Error::parameter(
                "duration",
                format!("{} s is not in (0, 3600]", self.duration_s),
            ));
        }
        if !(self.settle_s >= 0.0 && self.settle_s.is_finite()) {
            return Err(Error::parameter("settle", "must be ≥ 0"));
        }
        check_snr_db(self.snr_db)?;
        // The diagnosis window's rule: a width ≤ 0 weighs every planet 0 (an all-zero record).
        if !(self.window.width_deg > 0.0 && self.window.width_deg <= 360.0) {
            return Err(Error::parameter(
                "simulation.window_width_deg",
                format!("{} is not in (0, 360]", self.window.width_deg),
            ));
        }
        if !(self.rtol > 0.0 && self.rtol < 1e-2) {
            return Err(Error::parameter("rtol", "must be in (0, 0.01)"));
        }
        if self.oversample == 0 || self.oversample > 16 {
            return Err(Error::parameter("oversample", "must be in 1..=16"));
        }
        if !self.housing_path.is_finite() {
            return Err(Error::parameter("housing_path", "must be finite"));
        }
        if let Some(f) = self.fault {
            if !(0.0..1.0).contains(&f.stiffness_loss) {
                return Err(Error::parameter(
                    "stiffness_loss",
                    format!(
                        "{} is outside [0, 1): a tooth cannot lose all its stiffness or more",
                        f.stiffness_loss
                    ),
                ));
            }
            if f.planet >= gearbox.planets() {
                return Err(Error::parameter(
                    "faulty_planet",
                    format!(
                        "planet {} does not exist: the {} planets are numbered 0 to {}",
                        f.planet,
                        gearbox.planets(),
                        gearbox.planets() - 1
                    ),
                ));
            }
        }
        let p = &self.parameters;
        let alpha = p.pressure_angle_deg.to_radians();
        let m = p.module_mm * 1e-3;
        let sun_base_radius = m * gearbox.sun_teeth() as f64 / 2.0 * alpha.cos();
        let psi = gearbox.planet_angles().to_vec();
        let (na, ns) = (gearbox.ring_teeth() as f64, gearbox.sun_teeth() as f64);
        let ring_phase = psi.iter().map(|a| -na * a / (2.0 * PI)).collect();
        let sun_phase = psi
            .iter()
            .map(|a| ns * a / (2.0 * PI) + p.sun_ring_phase_cycles)
            .collect();
        let fixed = match &self.fixed_stage {
            None => None,
            Some(f) => {
                if f.wheel_teeth == 0 || f.pinion_teeth == 0 {
                    return Err(Error::geometry("fixed-axis stage teeth must be positive"));
                }
                for (name, v) in [
                    ("fixed_stage.bearing", f.bearing),
                    ("fixed_stage.shaft_torsional", f.shaft_torsional),
                    ("fixed_stage.load_torsional", f.load_torsional),
                    ("fixed_stage.module_mm", f.module_mm),
                    ("fixed_stage.wheel.mass", f.wheel.mass),
                    ("fixed_stage.pinion.mass", f.pinion.mass),
                    ("fixed_stage.wheel.inertia_over_r2", f.wheel.inertia_over_r2),
                    (
                        "fixed_stage.pinion.inertia_over_r2",
                        f.pinion.inertia_over_r2,
                    ),
                ] {
                    positive(name, v)?;
                }
                non_negative("fixed_stage.runout", f.runout)?;
                if !(f.pressure_angle_deg > 0.0 && f.pressure_angle_deg < 45.0) {
                    return Err(Error::parameter(
                        "fixed_stage.pressure_angle_deg",
                        "must be in (0, 45)",
                    ));
                }
                let af = f.pressure_angle_deg.to_radians();
                let mf = f.module_mm * 1e-3;
                let wheel_hz = k.sun_hz;
                Some(FixedLayout {
                    wheel: f.wheel,
                    pinion: f.pinion,
                    bearing: f.bearing,
                    pressure_angle_deg: f.pressure_angle_deg,
                    shaft_torsional: f.shaft_torsional,
                    load_torsional: f.load_torsional,
                    wheel_base_radius: mf * f.wheel_teeth as f64 / 2.0 * af.cos(),
                    pinion_base_radius: mf * f.pinion_teeth as f64 / 2.0 * af.cos(),
                    mesh_hz: f.wheel_teeth as f64 * wheel_hz,
                    ratio: f.pinion_teeth as f64 / f.wheel_teeth as f64,
                    wheel_hz,
                    pinion_hz: wheel_hz * f.wheel_teeth as f64 / f.pinion_teeth as f64,
                    runout: f.runout,
                })
            }
        };
        let top = (self.max_mesh_harmonic.max(1) as f64 * k.mesh_hz)
            .max(fixed.as_ref().map_or(0.0, |f| f.mesh_hz));
        if !self.sample_rate_hz.is_finite() {
            return Err(Error::parameter(
                "sample_rate",
                format!("{} Hz is not a sample rate", self.sample_rate_hz),
            ));
        }
        if !(self.sample_rate_hz > 2.0 * top) {
            return Err(Error::parameter(
                "sample_rate",
                format!(
                    "{} Hz is below twice the highest mesh harmonic ({top:.1} Hz: mesh harmonic \
                     {} of {:.1} Hz{}); use at least {:.0} Hz",
                    self.sample_rate_hz,
                    self.max_mesh_harmonic,
                    k.mesh_hz,
                    fixed.as_ref().map_or(String::new(), |f| format!(
                        ", fixed-axis mesh {:.1} Hz",
                        f.mesh_hz
                    )),
                    (2.0 * top).ceil() + 1.0
                ),
            ));
        }
        self.check_sample_counts()?;
        Ok(StageLayout {
            planet_angles: psi,
            ring_teeth: gearbox.ring_teeth(),
            sun_teeth: gearbox.sun_teeth(),
            planet_teeth: gearbox.planet_teeth(),
            carrier_hz: k.carrier_hz,
            mesh_hz: k.mesh_hz,
            sun_base_radius,
            ring_phase,
            sun_phase,
            fixed,
            fault: self.fault,
        })
    }

    /// Top of the band the SNR is measured in: half a mesh order above the highest mesh
    /// harmonic the diagnosis uses, or above the fixed-axis mesh if that is higher. It holds
    /// every line the combs look at (their sidebands reach a few tens of carrier orders, well
    /// under half a mesh order); what lies above (mesh harmonics 4+, the stiffness edges'
    /// resonances: about a third of the sensor's power for the paper's box) is no part of the
    /// diagnosis, and counting it would make "10 dB" noisier in the band that matters by an
    /// amount that depends on the model's high-frequency content, not on the fault.
    pub fn snr_band_hz(&self, layout: &StageLayout) -> f64 {
        let h = self.max_mesh_harmonic.max(1) as f64;
        let top = (h + 0.5) * layout.mesh_hz;
        let fixed = layout
            .fixed
            .as_ref()
            .map_or(0.0, |f| f.mesh_hz + 0.5 * layout.mesh_hz);
        top.max(fixed).min(self.sample_rate_hz / 2.0)
    }

    /// Refuses a sample rate that `diagnose` (with `diagnosis`) would refuse for these
    /// records: the same rule, [`crate::method::plan::Plan::check_sample_rate`].
    pub fn check_diagnosable(
        &self,
        diagnosis: &crate::method::plan::DiagnosisConfig,
    ) -> Result<()> {
        let gearbox = Gearbox::new(self.gearbox.clone())?;
        let fc = gearbox.kinematics(self.input_rpm)?.carrier_hz;
        // The finest of the record's resolution and what the plan needs: record length is
        // not this check's business (short records are for tests and figures).
        let resolution = (self.sample_rate_hz / self.n_samples().max(1) as f64)
            .min(fc / diagnosis.speed.min_bins_per_order);
        let plan =
            crate::method::plan::Plan::new(gearbox, diagnosis.clone(), self.input_rpm, resolution)?;
        plan.check_sample_rate(self.sample_rate_hz, fc)
            .map_err(|reason| Error::parameter("sample_rate", reason))
    }

    /// Refuses records longer than `diagnose` reads, or too long to integrate at the
    /// oversampled rate, before anything is allocated for them.
    fn check_sample_counts(&self) -> Result<()> {
        let n = self.duration_s * self.sample_rate_hz;
        if !(n.round() >= 1.0 && n.round() <= MAX_RECORD_SAMPLES as f64) {
            return Err(Error::parameter(
                "sample_rate",
                format!(
                    "{:?} Hz over {:?} s is {:?} samples per record, not in \
                     1..={MAX_RECORD_SAMPLES}",
                    self.sample_rate_hz,
                    self.duration_s,
                    n.round()
                ),
            ));
        }
        let oversampled = n * self.oversample as f64;
        if !(oversampled <= MAX_SIMULATED_SAMPLES as f64) {
            return Err(Error::parameter(
                "oversample",
                format!(
                    "{}× {:?} samples is {:?} simulated samples, more than the \
                     {MAX_SIMULATED_SAMPLES} supported",
                    self.oversample,
                    n.round(),
                    oversampled.round()
                ),
            ));
        }
        Ok(())
    }

    /// Samples per record.
    pub fn n_samples(&self) -> usize {
        (self.duration_s * self.sample_rate_hz).round() as usize
    }

    pub fn label(&self) -> String {
        match self.fault {
            None => "healthy".into(),
            Some(f) => format!("{}:{:.0}%", f.location, f.stiffness_loss * 100.0),
        }
    }
}

/// The `[simulation]` section of a gearbox TOML (the rest of the file is [`crate::method::config`]'s):
///
/// ```toml
/// [simulation]
/// input_rpm = 913
/// [simulation.fixed_stage]      # omit for a planetary stage alone
/// wheel_teeth = 48
/// pinion_teeth = 30
/// [simulation.parameters]       # any field of `Parameters`; Lin & Parker's otherwise
/// k_min = 3e8
/// ```
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationSection {
    pub input_rpm: Option<f64>,
    pub fixed_stage: Option<FixedStage>,
    #[serde(default)]
    pub parameters: Parameters,
    pub window_width_deg: Option<f64>,
}

#[derive(Deserialize)]
struct SimulationFile {
    gearbox: Option<GearboxSpec>,
    simulation: Option<SimulationSection>,
}

/// Reads the `[gearbox]` and `[simulation]` sections of a TOML file.
pub fn load_simulation_file(
    path: &Path,
) -> Result<(Option<GearboxSpec>, Option<SimulationSection>)> {
    let text = crate::error::read_text_file(path)?;
    let f: SimulationFile =
        toml::from_str(&text).map_err(|e| Error::archive(path, format!("invalid TOML: {e}")))?;
    Ok((f.gearbox, f.simulation))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Settings that wrote all-zero, ±inf or noise-free records (sweep 22, findings 5, 6, 9,
    /// 14) are refused by `layout`, naming the key.
    #[test]
    fn degenerate_settings_are_refused_by_key() {
        let base = SimConfig::paper();
        let err = |c: SimConfig| c.layout().unwrap_err().to_string();
        for w in [0.0, -100.0, 1000.0, f64::NAN] {
            let mut c = base.clone();
            c.window.width_deg = w;
            let e = err(c);
            assert!(
                e.contains("`simulation.window_width_deg`") && e.contains("(0, 360]"),
                "{e}"
            );
        }
        let mut c = base.clone();
        c.parameters.sun.inertia_over_r2 = f64::INFINITY;
        let e = err(c);
        assert!(
            e.contains("[simulation.parameters.sun] inertia_over_r2 = inf"),
            "{e}"
        );
        let mut c = base.clone();
        c.parameters.sun_ring_phase_cycles = f64::NAN;
        assert!(err(c).contains("`sun_ring_phase_cycles`"));
        let mut c = base.clone();
        c.parameters.output_torque_nm = 0.0;
        let e = err(c);
        assert!(
            e.contains("`output_torque_nm`") && e.contains("separate"),
            "{e}"
        );
        for snr in [-800.0, -4000.0, 1e4, f64::NAN] {
            let c = SimConfig {
                snr_db: snr,
                ..base.clone()
            };
            assert!(err(c).contains("`snr_db`"), "{snr}");
        }
        let mut c = base.clone();
        c.fault = Some(LocalFault {
            location: Fault::Planet,
            stiffness_loss: 0.3,
            planet: 4,
        });
        let e = err(c);
        assert!(e.contains("the 4 planets are numbered 0 to 3"), "{e}");
        assert!(base.layout().is_ok());
    }

    /// Finding 3: with no torsional support on the carrier the train turns freely; refused
    /// naming the key (LU solved the near-singular static state into garbage).
    #[test]
    fn an_unheld_carrier_is_refused_by_key() {
        let c = SimConfig {
            fixed_stage: None,
            duration_s: 0.05,
            parameters: Parameters {
                carrier_torsional: 0.0,
                ..Parameters::default()
            },
            ..SimConfig::paper()
        };
        let e = crate::simulate::simulate_clean(&c, 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("carrier_torsional = 0"), "{e}");
        assert!(Parameters::default().check_held().is_ok());
    }

    /// A misspelt key is refused at every depth of `[simulation]`, a body's inertia included.
    #[test]
    fn unknown_keys_are_refused_inside_a_body() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("box.toml");
        std::fs::write(
            &path,
            "[simulation.parameters.sun]\nmass = 1.0\ninertia_over_r2 = 0.5\nmas = 2.0\n",
        )
        .unwrap();
        let e = load_simulation_file(&path).unwrap_err().to_string();
        assert!(e.contains("`mas`"), "{e}");
        std::fs::write(
            &path,
            "[simulation.parameters.sun]\nmass = 1.0\ninertia_over_r2 = 0.5\n",
        )
        .unwrap();
        let sun = load_simulation_file(&path)
            .unwrap()
            .1
            .unwrap()
            .parameters
            .sun;
        assert_eq!((sun.mass, sun.inertia_over_r2), (1.0, 0.5));
    }
}
