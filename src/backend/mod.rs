//! The backend seam: what runs the comb filter and the ALR over a batch of spectra. The CPU
//! backend is the oracle; other backends must give the same numbers within their stated
//! tolerance.

pub mod cpu;

use crate::comb::{Band, CombConfig, LineMeasure};
use crate::error::Result;
use crate::indicator::Alr;
use crate::plan::Plan;

/// One record ready for the comb: its amplitude spectrum and one band per plan line, in the
/// plan's flat line order (ring, sun, planet).
#[derive(Clone, Debug)]
pub struct RecordBands {
    pub magnitude: Vec<f64>,
    pub bands: Vec<Band>,
}

pub trait Backend: Send + Sync {
    /// Human-readable name, with the adapter for a GPU backend.
    fn name(&self) -> String;

    /// Kurtosis band search, floor gate and line magnitude for every band of every record.
    fn measure(&self, config: &CombConfig, batch: &[RecordBands]) -> Result<Vec<Vec<LineMeasure>>>;

    /// ALR per hypothesis of every record against the combined baseline (flat line order).
    fn alr(
        &self,
        plan: &Plan,
        measures: &[Vec<LineMeasure>],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>>;
}
