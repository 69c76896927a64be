//! The diagnosis plan: everything that depends only on the gearbox, the configuration, the
//! nominal speed and the coarsest record resolution, computed once and kept as plain data
//! (template lines, comb bands, harmonic regions, reference lines for the speed). Backends
//! execute it on any number of records.

use serde::{Deserialize, Serialize};
use std::ops::Range;

use crate::comb::{self, Comb, CombConfig, CombLine, Region};
use crate::envelope::{EnvelopeConfig, EnvelopePlan};
use crate::error::{Error, Result};
use crate::geometry::{Fault, Gearbox, Kinematics};
use crate::indicator::Thresholds;
use crate::model::{ModelConfig, Templates};
use crate::track::{TrackTarget, TrackingMode};

/// Everything a user can tune, with the documented defaults of each part.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DiagnosisConfig {
    pub model: ModelConfig,
    pub comb: CombConfig,
    pub thresholds: Thresholds,
    pub speed: SpeedConfig,
    pub tracking: TrackingConfig,
    pub envelope: EnvelopeConfig,
}

/// Tachless order tracking (see `track`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackingConfig {
    /// auto (default): track when the speed varies measurably within a record.
    pub mode: TrackingMode,
    /// Largest speed change within a record to look for (relative); default 0.08.
    pub max_variation: f64,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        TrackingConfig {
            mode: TrackingMode::Auto,
            max_variation: 0.08,
        }
    }
}

/// How far the given speed may be off, and how fine the records must resolve the carrier.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SpeedConfig {
    /// Relative search range around the given speed; default 0.015 (users know it to ±1 %).
    pub tolerance: f64,
    /// Bins per carrier order a record must have (fc/df); default 8, so that lines a
    /// fraction of fc apart stay separate.
    pub min_bins_per_order: f64,
}

impl Default for SpeedConfig {
    fn default() -> Self {
        SpeedConfig {
            tolerance: 0.015,
            min_bins_per_order: 8.0,
        }
    }
}

impl DiagnosisConfig {
    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        self.comb.validate()?;
        self.thresholds.validate()?;
        self.envelope.validate()?;
        if !(self.speed.tolerance > 0.0 && self.speed.tolerance < 0.2) {
            return Err(Error::parameter("speed.tolerance", "must be in (0, 0.2)"));
        }
        if !(self.tracking.max_variation > 0.0 && self.tracking.max_variation < 0.5) {
            return Err(Error::parameter(
                "tracking.max_variation",
                "must be in (0, 0.5)",
            ));
        }
        if !(self.speed.min_bins_per_order >= 2.0) {
            return Err(Error::parameter("speed.min_bins_per_order", "must be ≥ 2"));
        }
        Ok(())
    }
}

/// The immutable plan for one gearbox.
#[derive(Clone, Debug)]
pub struct Plan {
    pub gearbox: Gearbox,
    pub config: DiagnosisConfig,
    pub templates: Templates,
    pub nominal: Kinematics,
    /// The coarsest bin spacing (Hz) the combs were designed for.
    pub resolution_hz: f64,
    pub regions: Vec<Region>,
    /// Strongest healthy lines (order, weight), which steer the speed refinement.
    pub reference_lines: Vec<(f64, f64)>,
    /// Ring, sun and planet combs, indexed by `Fault::index()`.
    pub combs: [Comb; 3],
    /// Highest order any band or search may touch.
    pub max_order: f64,
    /// The line order tracking follows, and its neighbours' spacing.
    pub track_target: TrackTarget,
    /// Envelope bands and modulation orders (see `envelope`).
    pub envelope: EnvelopePlan,
}

impl Plan {
    /// Builds the plan. `nominal_rpm` is the typical input speed; `resolution_hz` the coarsest
    /// bin spacing among the records it will serve (baseline included).
    pub fn new(
        gearbox: Gearbox,
        config: DiagnosisConfig,
        nominal_rpm: f64,
        resolution_hz: f64,
    ) -> Result<Self> {
        config.validate()?;
        let nominal = gearbox.kinematics(nominal_rpm)?;
        let fc = nominal.carrier_hz;
        if !(resolution_hz > 0.0 && resolution_hz.is_finite()) {
            return Err(Error::parameter(
                "resolution_hz",
                format!("{resolution_hz} is not a positive bin spacing"),
            ));
        }
        let needed = fc / config.speed.min_bins_per_order;
        if resolution_hz > needed * (1.0 + 1e-9) {
            return Err(Error::parameter(
                "record length",
                format!(
                    "records resolve {resolution_hz:.4} Hz, too coarse for carrier sidebands \
                     (fc = {fc:.3} Hz needs ≤ {needed:.4} Hz, {} bins per carrier order)",
                    config.speed.min_bins_per_order
                ),
            ));
        }
        let templates = Templates::new(&gearbox, &config.model)?;
        let tol = config.speed.tolerance;

        let regions: Vec<Region> = config
            .model
            .mesh_harmonics
            .iter()
            .map(|&j| {
                let orders = templates
                    .faults
                    .iter()
                    .chain(std::iter::once(&templates.healthy))
                    .flat_map(|t| t.lines.iter())
                    .filter(|l| l.harmonic == j)
                    .map(|l| l.order);
                let (lo, hi) =
                    orders.fold((f64::MAX, f64::MIN), |(lo, hi), o| (lo.min(o), hi.max(o)));
                let margin = 2.0 + tol * hi.max(1.0);
                Region {
                    harmonic: j,
                    lo_order: (lo - margin).max(0.5),
                    hi_order: hi + margin,
                }
            })
            .collect();

        let resolution_orders = config.comb.resolution_bins * resolution_hz / fc;
        let combs = comb::design(&templates, &config.comb, resolution_orders, &regions);
        let envelope = EnvelopePlan::new(&gearbox, &regions, &config.envelope, resolution_orders);

        let peak = templates.healthy.max_magnitude();
        let reference_lines: Vec<(f64, f64)> = templates
            .healthy
            .lines
            .iter()
            .filter(|l| l.magnitude() >= 0.3 * peak)
            .map(|l| (l.order, l.magnitude() / peak))
            .collect();

        let max_order = regions
            .iter()
            .map(|r| r.hi_order)
            .chain(
                combs
                    .iter()
                    .flat_map(|c| c.lines.iter())
                    .map(|l| l.order + l.max_half_width_orders),
            )
            .fold(0.0, f64::max);

        // Track the strongest healthy line of the lowest harmonic; its neighbours in the healthy
        // template (±P orders for equal spacing) bound the tracking filters.
        let lowest = templates
            .healthy
            .lines
            .iter()
            .map(|l| l.harmonic)
            .min()
            .unwrap_or(1);
        let first: Vec<&crate::model::Line> = templates
            .healthy
            .lines
            .iter()
            .filter(|l| l.harmonic == lowest)
            .collect();
        let tracked = first
            .iter()
            .max_by(|a, b| a.magnitude().total_cmp(&b.magnitude()))
            .map_or(gearbox.ring_teeth() as f64, |l| l.order);
        let spacing = first
            .iter()
            .map(|l| (l.order - tracked).abs())
            .filter(|&d| d > 1e-9)
            .fold(f64::INFINITY, f64::min);
        let track_target = TrackTarget {
            order: tracked,
            neighbour_spacing: if spacing.is_finite() {
                spacing
            } else {
                gearbox.planets() as f64
            },
            search: tol + config.tracking.max_variation,
        };
        Ok(Plan {
            track_target,
            gearbox,
            config,
            templates,
            nominal,
            resolution_hz,
            regions,
            reference_lines,
            combs,
            max_order,
            envelope,
        })
    }

    /// What the user should know about this plan: hypotheses whose comb is empty, because
    /// every line they predict is shared with another hypothesis at this resolution.
    pub fn warnings(&self) -> Vec<String> {
        let mut w: Vec<String> = self.gearbox.warnings().to_vec();
        for c in &self.combs {
            if c.lines.is_empty() {
                w.push(format!(
                    "the {} comb is empty: all {} of its candidate lines lie on or within \
                     {:.3} Hz of another hypothesis's lines, so a {} fault cannot be told \
                     apart by exclusive lines and its ALR stays 0",
                    c.fault,
                    c.dropped,
                    self.config.comb.resolution_bins * self.resolution_hz,
                    c.fault
                ));
            }
        }
        for f in Fault::ALL {
            let shared = self.envelope.shared_orders(f);
            let all = self.envelope.orders.iter().filter(|o| o.fault == f).count();
            if !shared.is_empty() && shared.len() == all {
                let partners = shared.iter().fold(0u8, |m, s| m | s.1);
                let names: Vec<&str> = Fault::ALL
                    .iter()
                    .filter(|g| partners & (1 << g.index()) != 0)
                    .map(|g| g.name())
                    .collect();
                let orders: Vec<String> = shared.iter().map(|s| format!("{:.2}", s.0)).collect();
                w.push(format!(
                    "every {f} envelope order ({}) is also a {} order: the {f} envelope \
                     score is the change on these orders less the change on the {} orders \
                     of its own",
                    orders.join(", "),
                    names.join("/"),
                    names.join("/")
                ));
            }
        }
        w
    }

    pub fn comb(&self, fault: Fault) -> &Comb {
        &self.combs[fault.index()]
    }

    /// All comb lines, ring then sun then planet: the layout of every flat line array.
    pub fn lines(&self) -> impl Iterator<Item = &CombLine> {
        self.combs.iter().flat_map(|c| c.lines.iter())
    }

    pub fn n_lines(&self) -> usize {
        self.combs.iter().map(|c| c.lines.len()).sum()
    }

    /// Where each hypothesis's lines sit in a flat line array.
    pub fn fault_ranges(&self) -> [Range<usize>; 3] {
        let mut start = 0;
        self.combs.each_ref().map(|c| {
            let r = start..start + c.lines.len();
            start = r.end;
            r
        })
    }

    /// Checks that a record of `n_samples` at `sample_rate_hz` (carrier near `carrier_hz`)
    /// can be diagnosed with this plan; the reason otherwise.
    pub fn check_record(
        &self,
        n_samples: usize,
        sample_rate_hz: f64,
        carrier_hz: f64,
    ) -> std::result::Result<(), String> {
        if n_samples < 16 {
            return Err(format!("{n_samples} samples is not a record"));
        }
        let df = sample_rate_hz / n_samples as f64;
        let needed_df = (carrier_hz / self.config.speed.min_bins_per_order).min(self.resolution_hz);
        if df > needed_df * (1.0 + 1e-9) {
            let needed_n = (sample_rate_hz / needed_df).ceil();
            return Err(format!(
                "record too short to resolve the carrier sidebands: {n_samples} samples at \
                 {sample_rate_hz} Hz resolve {df:.4} Hz, the plan needs ≤ {needed_df:.4} Hz \
                 (fc = {carrier_hz:.3} Hz), i.e. at least {needed_n} samples"
            ));
        }
        let top_hz = self.max_order * carrier_hz * (1.0 + self.config.speed.tolerance);
        if top_hz >= sample_rate_hz / 2.0 {
            let j = self
                .config
                .model
                .mesh_harmonics
                .iter()
                .max()
                .copied()
                .unwrap_or(1);
            return Err(format!(
                "sample rate {sample_rate_hz} Hz too low for mesh harmonic {j}: its sidebands \
                 reach {top_hz:.1} Hz, above the Nyquist frequency {:.1} Hz",
                sample_rate_hz / 2.0
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::GearboxSpec;

    fn paper_plan(resolution_hz: f64) -> Result<Plan> {
        let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        Plan::new(g, DiagnosisConfig::default(), 913.0, resolution_hz)
    }

    #[test]
    fn plan_is_plain_data_with_consistent_layout() {
        let plan = paper_plan(0.1).unwrap();
        assert_eq!(plan.regions.len(), 3);
        let ranges = plan.fault_ranges();
        assert_eq!(ranges[2].end, plan.n_lines());
        for f in Fault::ALL {
            assert!(!plan.comb(f).lines.is_empty(), "{f} comb empty");
            assert_eq!(ranges[f.index()].len(), plan.comb(f).lines.len());
        }
        // The mesh fundamental steers the speed.
        assert!(plan
            .reference_lines
            .iter()
            .any(|&(o, w)| o == 100.0 && w == 1.0));
        for l in plan.lines() {
            let r = &plan.regions[l.region];
            assert!(l.order >= r.lo_order && l.order <= r.hi_order);
        }
        // Building twice gives the same plan.
        let again = paper_plan(0.1).unwrap();
        assert_eq!(again.combs, plan.combs);
    }

    #[test]
    fn warns_when_a_geometry_shares_every_line() {
        assert!(paper_plan(0.05).unwrap().warnings().is_empty());
        // Na/Ns = Na/Np = 3: sun lines fall on the ring lattice, planet lines on every order.
        let rig = Gearbox::new(GearboxSpec::new(84, 28, 28, 4)).unwrap();
        let plan = Plan::new(rig, DiagnosisConfig::default(), 350.0, 0.05).unwrap();
        let w = plan.warnings();
        assert!(w.iter().any(|m| m.contains("ring comb is empty")), "{w:?}");
        assert!(w.iter().any(|m| m.contains("sun comb is empty")), "{w:?}");
    }

    #[test]
    fn coarser_resolution_drops_more_shared_lines() {
        let fine = paper_plan(0.01).unwrap();
        let coarse = paper_plan(1.0).unwrap();
        assert!(coarse.comb(Fault::Sun).dropped > fine.comb(Fault::Sun).dropped);
    }

    #[test]
    fn rejects_resolution_and_sample_rate_that_cannot_work() {
        let err = paper_plan(5.0).unwrap_err().to_string();
        assert!(err.contains("too coarse"), "{err}");
        let plan = paper_plan(0.4).unwrap();
        let fc = plan.nominal.carrier_hz;
        assert!(plan.check_record(1 << 15, 12_000.0, fc).is_ok());
        let short = plan.check_record(4096, 12_000.0, fc).unwrap_err();
        assert!(short.contains("too short"), "{short}");
        let slow = plan.check_record(1 << 14, 6_000.0, fc).unwrap_err();
        assert!(slow.contains("Nyquist"), "{slow}");
    }
}
