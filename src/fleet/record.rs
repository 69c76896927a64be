//! The rows a run produces for a record, and the healthy reference they are judged against.
//! (A record's preparation is the backend's: [`crate::backend::cpu::prepare`].)

use serde::Serialize;
use std::path::PathBuf;

use crate::error::Error;
use crate::method::alarm::{Alarms, HealthySpread};
use crate::method::comb::LineMeasure;
use crate::method::geometry::GearboxSpec;
use crate::method::indicator::{Alr, Evidence, Fit, Location, Severity, Witness};
use crate::method::track::TrackInfo;

/// The healthy reference: combined line magnitudes of a set of healthy records.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Baseline {
    /// One measure per plan line (flat order).
    pub lines: Vec<LineMeasure>,
    /// Median envelope order lines (plan's `bands × orders` layout).
    pub envelope: Vec<LineMeasure>,
    pub records: usize,
    pub gearbox: GearboxSpec,
    pub source: PathBuf,
    /// Each record against the median of the others, when there were at least 3: what the
    /// alarms are learnt from (`method::alarm`).
    pub spread: Option<HealthySpread>,
}

/// The diagnosis of one record.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Diagnosis {
    pub carrier_hz: f64,
    pub refined_rpm: f64,
    /// Ring, sun, planet.
    pub alr: [Alr; 3],
    /// The envelope-order witness of each hypothesis (ring, sun, planet), in eq 6's units.
    pub envelope: [Alr; 3],
    pub location: Location,
    pub severity: Severity,
    /// Which witness decided the location, and whether the two agree
    /// (`indicator::combine_witnesses`).
    pub witness: Witness,
    pub agree: bool,
    /// What order tracking did.
    pub tracking: TrackInfo,
    /// Ring, sun, planet: exclusive and shared evidence, score (see `indicator::evidence`).
    pub evidence: [Evidence; 3],
    /// Ring, sun, planet: the change on the comb lines each predicts and on those it does not
    /// (`indicator::pattern_fit`).
    #[serde(default)]
    pub fit: [Fit; 3],
    /// How clearly the evidence decided, 0..1 (`indicator::decide`).
    pub confidence: f64,
    /// Mesh harmonics the combs were built on.
    pub harmonics: Vec<u32>,
    /// The alarm levels the record was judged against (`method::alarm`).
    #[serde(default)]
    pub alarms: Alarms,
    /// The deciding score over its alarm (≥ 1 for a fault); for a healthy record the largest
    /// score over its alarm (< 1).
    #[serde(default)]
    pub margin: f64,
}

/// One row of output: a record and what became of it.
#[derive(Debug)]
pub struct RecordOutcome {
    pub file: PathBuf,
    /// None when the whole file failed.
    pub record: Option<usize>,
    pub id: Option<String>,
    pub label: Option<String>,
    pub input_rpm: Option<f64>,
    pub result: std::result::Result<Diagnosis, Error>,
}
