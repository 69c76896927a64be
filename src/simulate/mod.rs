//! The dynamic simulation of the paper's section 4.1: a 2-D lumped-parameter model of a
//! planetary stage (optionally followed by a fixed-axis pair on the sun shaft), integrated with
//! adaptive Dormand-Prince 5(4) as ode45 is, seen by a ring-mounted accelerometer.
//!
//! # The model
//! - Bodies and meshes: [`lumped`] (eqs 7-11). Every gear and the carrier translate in x, y
//!   and rotate.
//! - Mesh stiffness: a square wave between `k_min` and `k_max` (paper: 3e8 and 5e8 N/m), in
//!   double contact for `contact_ratio − 1` of each mesh cycle. Planet i's ring mesh is at
//!   `Na·(φ − ψᵢ)/2π` cycles and its sun mesh at `(Na·φ + Ns·ψᵢ)/2π + γ/2π`, φ the carrier
//!   angle: the mesh phasing relationships of Parker & Lin (2004), in the same convention as
//!   [`crate::model`]'s eqs 2-3, so the simulated lines land where the templates predict.
//! - Transmission error: a 5 µm saw-tooth per mesh cycle, added to every mesh deflection.
//! - Edges: the square wave's and the saw-tooth's jumps are raised-cosine ramps over
//!   `edge_fraction` of a mesh cycle (default 0.1, our choice). A tooth pair engages over a
//!   finite roll angle, and an instantaneous step would put energy at every harmonic, which
//!   no sample rate keeps from aliasing.
//! - Local tooth fault: while the damaged tooth is in contact (`contact_ratio` mesh cycles
//!   once per revolution of the faulty gear relative to the carrier: it enters in double
//!   contact, carries the load alone, and leaves in double contact; for a planet once at the
//!   ring and half a planet revolution later at the sun), that mesh's stiffness is multiplied
//!   by `1 − stiffness_loss` (the paper's "local drop", Fig 8b, over the tooth's contact as in
//!   Chaari et al. 2008, the paper's ref 20).
//! - Damping: viscous, 2ζ√(k·m_eq) on every mesh (at mean stiffness) and every bearing, with
//!   ζ = `damping_ratio` (default 0.05, our choice; the paper gives none).
//!
//! # The sensor
//! The accelerometer sits on the ring. Planet i's vibration reaches it through a transfer path
//! whose gain depends on where planet i is: `w(φ − ψᵢ)`, a [`Window`] periodic in the carrier
//! angle (the paper's eq 1). What travels that path is planet i's two dynamic mesh forces
//! (ring-planet and sun-planet, eq 1's xᵢ + yᵢ; the static load removed), divided by the ring
//! mass to read as acceleration:
//!
//! ```text
//! z(t) = Σᵢ w(φ(t) − ψᵢ)·[F_rpᵢ(t) + F_spᵢ(t) − F̄ᵢ]/m_r  +  h·F_bearing,y(t)/m_r
//! ```
//!
//! The static load flows from the output through the train to the carrier's input shaft and
//! the ring ([`lumped::Lumped::preload`]); the integrator works on the deviation from that
//! static state. Every record reports its contact margin ([`Simulated::contact_margin`]):
//! the model is linear, so a mesh force that changes sign (teeth that would separate) is
//! flagged, not represented.
//!
//! The last term is the fixed-axis stage's bearing force, which reaches the sensor through the
//! housing on a fixed path of gain h = `housing_path` (default 1): its mesh line (48·fs,
//! 3338 Hz for the paper's box at 913 rpm) and the run-out sidebands are in the spectrum, as in
//! the paper's Fig 9. The sensor is sampled at `oversample`× the output rate and decimated
//! through a windowed-sinc anti-alias filter, as a data-acquisition front end would. White
//! noise is added last, at the given SNR measured against the clean signal's power in the
//! diagnostic band ([`SimConfig::snr_band_hz`]; the paper does not say which power its 10 dB
//! refers to).
//!
//! # Parameters the paper does not give
//! Lin & Parker's planetary set (J. Lin and R. G. Parker, "Analytical characterization of the
//! unique properties of planetary gear free vibration", J. Vib. Acoust. 121 (1999) 316-321,
//! Table 1): masses sun 0.4, ring 2.35, carrier 5.43, planet 0.66 kg; I/r² sun 0.39, ring 3.00,
//! carrier 6.29, planet 0.61 kg; bearing stiffness 1e8 N/m; ring torsional 1e9 N/m; pressure
//! angle 24.6°; base diameters sun 77.4, ring 275.0, planet 100.3 mm. Their base diameters
//! match a 3.04 mm module on the paper's 28/100/36 teeth within 1.5 %, so the radii here come
//! from the tooth counts with that module (`module_mm`). Our own choices, not from either
//! paper: the carrier's torsional support by the input shaft (1e8 N/m), contact ratio 1.6,
//! ζ = 0.05, the edge ramps, an output torque of 1000 N·m (the smallest round load that keeps
//! every mesh in contact: see [`Parameters::output_torque_nm`]), and the fixed-axis pair's
//! masses, bearings (1e8 N/m), 20° pressure angle, shaft and load stiffness (1e8 N/m) and 1 µm
//! run-out.

pub mod integrate;
pub mod lumped;
pub mod modes;
pub mod study;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::Path;

use crate::archive::{write_archive, ArchiveContents, AttrValue};
use crate::error::{Error, Result};
use crate::geometry::{Fault, Gearbox, GearboxSpec};
use crate::model::Window;
use integrate::{dopri5, Tolerance};
use lumped::{Lumped, MeshKind};

/// Mass and rotational inertia (as I/r², kg) of one body.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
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
            if !(b.mass > 0.0 && b.inertia_over_r2 > 0.0 && b.mass.is_finite()) {
                return Err(Error::parameter(
                    "simulation mass",
                    format!("{name}: mass and I/r² must be positive and finite"),
                ));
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
        if !self.output_torque_nm.is_finite() || !self.sun_ring_phase_cycles.is_finite() {
            return Err(Error::parameter("output_torque_nm", "must be finite"));
        }
        Ok(())
    }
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
    fn sun_fault(&self, i: usize) -> Option<(u32, u32, f64)> {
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

    fn ring_fault(&self, i: usize) -> Option<(u32, u32, f64)> {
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
        if !self.snr_db.is_finite() {
            return Err(Error::parameter("snr_db", "must be finite"));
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
                    "planet",
                    format!("planet {} of {}", f.planet, gearbox.planets()),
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
        if !(self.sample_rate_hz > 2.0 * top) || !self.sample_rate_hz.is_finite() {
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
    /// records: the same rule, [`crate::plan::Plan::check_sample_rate`].
    pub fn check_diagnosable(&self, diagnosis: &crate::plan::DiagnosisConfig) -> Result<()> {
        let gearbox = Gearbox::new(self.gearbox.clone())?;
        let fc = gearbox.kinematics(self.input_rpm)?.carrier_hz;
        // The finest of the record's resolution and what the plan needs: record length is
        // not this check's business (short records are for tests and figures).
        let resolution = (self.sample_rate_hz / self.n_samples().max(1) as f64)
            .min(fc / diagnosis.speed.min_bins_per_order);
        let plan = crate::plan::Plan::new(gearbox, diagnosis.clone(), self.input_rpm, resolution)?;
        plan.check_sample_rate(self.sample_rate_hz, fc)
            .map_err(|reason| Error::parameter("sample_rate", reason))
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

/// Raised-cosine step from 0 to 1 over [−r/2, r/2].
fn smooth_step(x: f64, r: f64) -> f64 {
    let u = (x / r + 0.5).clamp(0.0, 1.0);
    0.5 - 0.5 * (PI * u).cos()
}

/// A smoothed indicator of [a, b) (b − a > r).
fn smooth_box(x: f64, a: f64, b: f64, r: f64) -> f64 {
    smooth_step(x - a, r) - smooth_step(x - b, r)
}

/// The smoothed square-wave factor in [0, 1] (1 in double contact) and the smoothed
/// saw-tooth in [−1, 1] at mesh position `s` cycles.
fn mesh_shape(s: f64, double: f64, r: f64) -> (f64, f64) {
    let n = s.floor();
    let x = s - n;
    let square = smooth_box(x, 0.0, double, r) + smooth_step(x - 1.0, r);
    // Saw-tooth with its reset at each cycle start spread over the same ramp.
    let reset = smooth_step(x, r) + smooth_step(x - 1.0, r) - 1.0;
    let saw = 2.0 * (x - reset) - 1.0;
    (square, saw)
}

/// The stiffness factor of a damaged tooth: `1 − loss` for as long as the tooth is in contact.
/// It engages at the start of mesh cycle `tooth` (mod `teeth`) and leaves `contact` cycles
/// later (the contact ratio: it shares the load in the double-contact spans either side), as
/// Chaari et al. (2008, the paper's ref 20) model a spall or breakage. A span of exactly one
/// cycle would be an artefact: its spectrum has nulls at every mesh harmonic, where the
/// diagnosis looks.
fn fault_factor(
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
    let rhs = |t: f64, y: &[f64], dy: &mut [f64]| {
        let (x, v) = y.split_at(n);
        let (dq, dv) = dy.split_at_mut(n);
        dq.copy_from_slice(v);
        for i in 0..n {
            let (kr, cr) = (&kc[i * n..(i + 1) * n], &cc[i * n..(i + 1) * n]);
            let mut f = static_rest[i];
            for j in 0..n {
                f -= kr[j] * x[j] + cr[j] * v[j];
            }
            dv[i] = f;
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
    let clean: Vec<f64> = (0..n_out)
        .map(|k| {
            let base = k * os;
            taps.iter()
                .enumerate()
                .map(|(j, h)| h * raw[base + j])
                .sum()
        })
        .collect();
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

/// Blackman-windowed sinc low-pass for decimation by `os`, cut at 0.45 of the output rate
/// (passband flat to 0.4 of it, where the mesh harmonics the diagnosis uses lie).
fn decimation_filter(os: usize) -> Vec<f64> {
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

/// Adds white Gaussian noise of the given variance.
fn add_white_noise(z: &mut [f64], variance: f64, rng: &mut impl Rng) {
    use rand_distr::{Distribution, Normal};
    if let Ok(normal) = Normal::new(0.0, variance.sqrt()) {
        if variance > 0.0 {
            z.iter_mut().for_each(|v| *v += normal.sample(rng));
        }
    }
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
    use rayon::prelude::*;
    let band_hz = config.snr_band_hz(&config.layout()?);
    config.check_diagnosable(&crate::plan::DiagnosisConfig::default())?;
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
            add_white_noise(
                &mut signal,
                power / 10f64.powf(config.snr_db / 10.0),
                &mut rng,
            );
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

/// The `[simulation]` section of a gearbox TOML (the rest of the file is [`crate::config`]'s):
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
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let f: SimulationFile =
        toml::from_str(&text).map_err(|e| Error::archive(path, format!("invalid TOML: {e}")))?;
    Ok((f.gearbox, f.simulation))
}

#[cfg(test)]
mod tests;
