//! Gear-set geometry and kinematics (paper section 2).
//!
//! The ring (annulus) is fixed, the carrier is the input and the sun the output, as in the paper:
//! `fm = Na·fc = Ns·(fs − fc) = Np·(fp + fc)`.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use crate::error::{Error, Result};

/// Tooth counts and planet layout, as a user writes them (HDF5 attributes or TOML).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GearboxSpec {
    pub ring_teeth: u32,
    pub sun_teeth: u32,
    pub planet_teeth: u32,
    pub planets: u32,
    /// Initial angular positions of the planets in degrees; equal spacing when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planet_angles_deg: Option<Vec<f64>>,
}

impl GearboxSpec {
    pub fn new(ring_teeth: u32, sun_teeth: u32, planet_teeth: u32, planets: u32) -> Self {
        GearboxSpec {
            ring_teeth,
            sun_teeth,
            planet_teeth,
            planets,
            planet_angles_deg: None,
        }
    }

    /// The simulated box of the paper's section 4: Na=100, Ns=28, Np=36, P=4.
    pub fn paper_simulation() -> Self {
        GearboxSpec::new(100, 28, 36, 4)
    }
}

/// The faulty component a hypothesis blames.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fault {
    Ring,
    Sun,
    Planet,
}

impl Fault {
    pub const ALL: [Fault; 3] = [Fault::Ring, Fault::Sun, Fault::Planet];

    pub fn name(self) -> &'static str {
        match self {
            Fault::Ring => "ring",
            Fault::Sun => "sun",
            Fault::Planet => "planet",
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A validated gear set: the spec plus the planet angles in radians.
#[derive(Clone, Debug, PartialEq)]
pub struct Gearbox {
    spec: GearboxSpec,
    planet_angles: Vec<f64>,
    warnings: Vec<String>,
}

/// The most teeth a gear may have ([`Gearbox::new`]).
pub const MAX_TEETH: u32 = 10_000;
/// Fewer teeth than this on the sun or a planet is warned about ([`Gearbox::new`]): no real
/// gear has so few, so the count is likely a typing or unit error.
pub const FEW_TEETH: u32 = 6;
/// The most planets a gear set may have.
pub const MAX_PLANETS: u32 = 100;

impl Gearbox {
    /// Validates the geometry. Impossible sets are errors; a non-standard ring
    /// (`Na ≠ Ns + 2·Np`, which profile shift allows) is only a warning.
    pub fn new(spec: GearboxSpec) -> Result<Self> {
        let GearboxSpec {
            ring_teeth: na,
            sun_teeth: ns,
            planet_teeth: np,
            planets: p,
            ..
        } = spec;
        for (name, n) in [("ring", na), ("sun", ns), ("planet", np), ("planets", p)] {
            if n == 0 {
                return Err(Error::geometry(format!("{name} count must be positive")));
            }
        }
        // Far above any real gear set, and low enough that the model's products of tooth
        // counts and harmonics stay within their integers.
        for (name, n) in [("ring", na), ("sun", ns), ("planet", np)] {
            if n > MAX_TEETH {
                return Err(Error::geometry(format!(
                    "a {name} of {n} teeth: at most {MAX_TEETH} are supported"
                )));
            }
        }
        if p > MAX_PLANETS {
            return Err(Error::geometry(format!(
                "{p} planets: at most {MAX_PLANETS} are supported"
            )));
        }
        if na <= ns + np {
            return Err(Error::geometry(format!(
                "a ring of {na} teeth cannot hold a sun of {ns} and planets of {np} teeth \
                 (need Na > Ns + Np; a standard set has Na = Ns + 2·Np = {})",
                ns + 2 * np
            )));
        }
        let mut warnings = Vec::new();
        let small: Vec<String> = [("sun", ns), ("planet", np)]
            .iter()
            .filter(|(_, n)| *n < FEW_TEETH)
            .map(|(name, n)| {
                format!(
                    "a {name} of {n} {}",
                    if *n == 1 { "tooth" } else { "teeth" }
                )
            })
            .collect();
        if !small.is_empty() {
            warnings.push(format!(
                "{}: a gear set with fewer than {FEW_TEETH} teeth on a gear is hardly made \
                 (involute teeth undercut below about 17 without profile shift); check the \
                 tooth counts for a typing error",
                small.join(" and ")
            ));
        }
        if na != ns + 2 * np {
            warnings.push(format!(
                "Na = {na} differs from Ns + 2·Np = {}: assuming profile-shifted gears",
                ns + 2 * np
            ));
        }
        let planet_angles: Vec<f64> = match &spec.planet_angles_deg {
            None => {
                if (na + ns) % p != 0 {
                    return Err(Error::geometry(format!(
                        "{p} planets cannot be equally spaced: (Na + Ns)/P = {}/{p} is not an \
                         integer; give planet_angles_deg explicitly",
                        na + ns
                    )));
                }
                (0..p).map(|i| 2.0 * PI * i as f64 / p as f64).collect()
            }
            Some(deg) => {
                if deg.len() != p as usize {
                    return Err(Error::geometry(format!(
                        "{} planet angles given for {p} planets",
                        deg.len()
                    )));
                }
                if let Some(bad) = deg.iter().find(|a| !a.is_finite()) {
                    return Err(Error::geometry(format!("planet angle {bad} is not finite")));
                }
                deg.iter()
                    .map(|d| d.to_radians().rem_euclid(2.0 * PI))
                    .collect()
            }
        };
        check_planets_fit(ns, np, &planet_angles)?;
        Ok(Gearbox {
            spec,
            planet_angles,
            warnings,
        })
    }

    pub fn spec(&self) -> &GearboxSpec {
        &self.spec
    }

    pub fn ring_teeth(&self) -> u32 {
        self.spec.ring_teeth
    }

    pub fn sun_teeth(&self) -> u32 {
        self.spec.sun_teeth
    }

    pub fn planet_teeth(&self) -> u32 {
        self.spec.planet_teeth
    }

    pub fn planets(&self) -> usize {
        self.spec.planets as usize
    }

    /// Planet angles ψᵢ in radians.
    pub fn planet_angles(&self) -> &[f64] {
        &self.planet_angles
    }

    /// True when the planets sit at ψᵢ = 2π(i−1)/P.
    pub fn equally_spaced(&self) -> bool {
        let p = self.planets() as f64;
        self.planet_angles
            .iter()
            .enumerate()
            .all(|(i, a)| (a - 2.0 * PI * i as f64 / p).abs() < 1e-9)
    }

    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// A fault's characteristic frequency in carrier orders (multiples of fc):
    /// ring 1, sun Na/Ns (fsc/fc), planet Na/Np (fpc/fc).
    pub fn fault_order(&self, fault: Fault) -> f64 {
        let na = self.spec.ring_teeth as f64;
        match fault {
            Fault::Ring => 1.0,
            Fault::Sun => na / self.spec.sun_teeth as f64,
            Fault::Planet => na / self.spec.planet_teeth as f64,
        }
    }

    /// Kinematics at a carrier (input) speed in rpm.
    pub fn kinematics(&self, input_rpm: f64) -> Result<Kinematics> {
        if !(input_rpm.is_finite() && input_rpm > 0.0) {
            return Err(Error::parameter(
                "input_rpm",
                format!("{input_rpm} is not a positive speed"),
            ));
        }
        Ok(Kinematics::from_carrier_hz(self, input_rpm / 60.0))
    }
}

/// Adjacent planets must not collide: their tip circles (Np + 2 modules) must fit within the
/// chord between their centres on the carrier circle of radius (Ns + Np)/2 modules.
fn check_planets_fit(ns: u32, np: u32, angles: &[f64]) -> Result<()> {
    if angles.len() < 2 {
        return Ok(());
    }
    let mut sorted = angles.to_vec();
    sorted.sort_by(f64::total_cmp);
    let min_gap = sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .chain(std::iter::once(
            2.0 * PI - sorted[sorted.len() - 1] + sorted[0],
        ))
        .fold(f64::INFINITY, f64::min);
    let carrier_radius = (ns + np) as f64 / 2.0;
    let chord = 2.0 * carrier_radius * (min_gap / 2.0).sin();
    let tip_diameter = np as f64 + 2.0;
    if chord <= tip_diameter {
        return Err(Error::geometry(format!(
            "planets of {np} teeth collide: the closest pair is {:.1}° apart, their centres \
             {chord:.1} modules apart, less than the tip diameter of {tip_diameter} modules",
            min_gap.to_degrees()
        )));
    }
    Ok(())
}

/// Shaft and mesh frequencies in Hz.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Kinematics {
    /// Carrier (input) speed fc.
    pub carrier_hz: f64,
    /// Fundamental mesh frequency fm = Na·fc.
    pub mesh_hz: f64,
    /// Absolute sun (output) speed fs = fc·(1 + Na/Ns).
    pub sun_hz: f64,
    /// Sun speed relative to the carrier, fsc = fm/Ns: the sun fault's characteristic frequency.
    pub sun_rel_hz: f64,
    /// Planet speed relative to the carrier, fpc = fm/Np: the planet fault's characteristic frequency.
    pub planet_rel_hz: f64,
    /// Absolute planet speed fp = fpc − fc (it turns against the carrier).
    pub planet_hz: f64,
    /// Sun-to-carrier speed ratio fs/fc = 1 + Na/Ns (the paper's 4.57).
    pub ratio: f64,
}

impl Kinematics {
    pub fn from_carrier_hz(gearbox: &Gearbox, carrier_hz: f64) -> Self {
        let na = gearbox.ring_teeth() as f64;
        let ns = gearbox.sun_teeth() as f64;
        let np = gearbox.planet_teeth() as f64;
        let mesh_hz = na * carrier_hz;
        Kinematics {
            carrier_hz,
            mesh_hz,
            sun_hz: carrier_hz * (1.0 + na / ns),
            sun_rel_hz: mesh_hz / ns,
            planet_rel_hz: mesh_hz / np,
            planet_hz: mesh_hz / np - carrier_hz,
            ratio: 1.0 + na / ns,
        }
    }

    /// A fault's characteristic frequency in Hz.
    pub fn fault_hz(&self, fault: Fault) -> f64 {
        match fault {
            Fault::Ring => self.carrier_hz,
            Fault::Sun => self.sun_rel_hz,
            Fault::Planet => self.planet_rel_hz,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A gear of a handful of teeth is no real gear: said, as a warning (the set is still
    /// consistent), naming each such gear.
    #[test]
    fn a_gear_of_few_teeth_is_warned_about() {
        let tiny = Gearbox::new(GearboxSpec::new(3, 1, 1, 1)).unwrap();
        let w = tiny.warnings().join("\n");
        assert!(
            w.contains("a sun of 1 tooth and a planet of 1 tooth") && w.contains("typing error"),
            "{w}"
        );
        let w = Gearbox::new(GearboxSpec::new(24, 4, 10, 2))
            .unwrap()
            .warnings()
            .join("\n");
        assert!(
            w.contains("a sun of 4 teeth") && !w.contains("planet of"),
            "{w}"
        );
        for spec in [
            GearboxSpec::paper_simulation(),
            GearboxSpec::new(30, 12, 9, 3),
        ] {
            assert!(Gearbox::new(spec).unwrap().warnings().is_empty());
        }
    }

    fn paper() -> Gearbox {
        Gearbox::new(GearboxSpec::paper_simulation()).unwrap()
    }

    #[test]
    fn paper_kinematics_at_913_rpm() {
        let k = paper().kinematics(913.0).unwrap();
        assert!((k.carrier_hz - 15.2167).abs() < 1e-3);
        assert!((k.mesh_hz - 1521.67).abs() < 0.05, "fm = {}", k.mesh_hz);
        assert!((k.ratio - 4.571).abs() < 1e-3);
        assert!((k.sun_hz - 69.56).abs() < 0.01);
        assert!((k.sun_rel_hz - 54.35).abs() < 0.01);
        assert!((k.planet_rel_hz - 42.27).abs() < 0.01);
        // The three mesh identities of section 2.
        assert!((k.sun_rel_hz * 28.0 - k.mesh_hz).abs() < 1e-9);
        assert!(((k.planet_hz + k.carrier_hz) * 36.0 - k.mesh_hz).abs() < 1e-9);
        // The fixed-axis stage: a 48-tooth wheel on the sun shaft meshes at 3338.9 Hz.
        assert!((48.0 * k.sun_hz - 3338.9).abs() < 0.1);
    }

    #[test]
    fn test_rig_kinematics() {
        let rig = Gearbox::new(GearboxSpec::new(84, 28, 28, 4)).unwrap();
        let k = rig.kinematics(350.0).unwrap();
        assert!((k.carrier_hz - 5.833).abs() < 1e-3);
        assert!((k.mesh_hz - 490.0).abs() < 1e-9);
    }

    #[test]
    fn equal_spacing_needs_integer_assembly_ratio() {
        let err = Gearbox::new(GearboxSpec::new(100, 29, 35, 4)).unwrap_err();
        assert!(
            err.to_string().contains("cannot be equally spaced"),
            "{err}"
        );
        let mut spec = GearboxSpec::new(100, 29, 35, 4);
        spec.planet_angles_deg = Some(vec![0.0, 91.0, 180.0, 271.0]);
        let g = Gearbox::new(spec).unwrap();
        assert!(!g.equally_spaced());
    }

    #[test]
    fn non_standard_ring_is_a_warning() {
        let g = Gearbox::new(GearboxSpec::new(101, 28, 36, 3)).unwrap();
        assert_eq!(g.warnings().len(), 1);
        assert!(paper().warnings().is_empty());
    }

    #[test]
    fn impossible_sets_are_errors() {
        assert!(Gearbox::new(GearboxSpec::new(0, 28, 36, 4)).is_err());
        assert!(Gearbox::new(GearboxSpec::new(100, 28, 36, 0)).is_err());
        assert!(Gearbox::new(GearboxSpec::new(50, 28, 36, 2)).is_err());
        // Eight 36-tooth planets around a 28-tooth sun do not fit.
        let err = Gearbox::new(GearboxSpec::new(100, 28, 36, 8)).unwrap_err();
        assert!(err.to_string().contains("collide"), "{err}");
        let mut wrong_len = GearboxSpec::paper_simulation();
        wrong_len.planet_angles_deg = Some(vec![0.0, 90.0]);
        assert!(Gearbox::new(wrong_len).is_err());
    }

    /// Counts that would overflow the checks' sums (a panic in a debug build, a wrong message
    /// in a release one) are refused by name.
    #[test]
    fn huge_counts_are_errors_not_overflows() {
        for (spec, want) in [
            (
                GearboxSpec::new(u32::MAX, 28, 36, 4),
                "a ring of 4294967295 teeth",
            ),
            (
                GearboxSpec::new(100, u32::MAX, u32::MAX, 4),
                "a sun of 4294967295 teeth",
            ),
            (
                GearboxSpec::new(100, 28, 36, u32::MAX),
                "4294967295 planets",
            ),
        ] {
            let err = Gearbox::new(spec).unwrap_err().to_string();
            assert!(err.contains(want) && err.contains("at most"), "{err}");
        }
        assert!(Gearbox::new(GearboxSpec::new(MAX_TEETH, 28, 36, 4)).is_ok());
    }

    #[test]
    fn rejects_bad_speed() {
        assert!(paper().kinematics(0.0).is_err());
        assert!(paper().kinematics(f64::NAN).is_err());
    }

    #[test]
    fn fault_orders() {
        let g = paper();
        assert_eq!(g.fault_order(Fault::Ring), 1.0);
        assert!((g.fault_order(Fault::Sun) - 100.0 / 28.0).abs() < 1e-12);
        assert!((g.fault_order(Fault::Planet) - 100.0 / 36.0).abs() < 1e-12);
    }
}
