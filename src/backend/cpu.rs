//! The rayon backend, and the reference for every other backend.

use rayon::prelude::*;

use super::{Backend, RecordBands};
use crate::error::Result;
use crate::method::comb::{measure_line, CombConfig, LineMeasure};
use crate::method::indicator::{alr, Alr};
use crate::method::plan::Plan;

#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

impl Backend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu (rayon, {} threads)", rayon::current_num_threads())
    }

    fn measure(&self, config: &CombConfig, batch: &[RecordBands]) -> Result<Vec<Vec<LineMeasure>>> {
        Ok(batch
            .par_iter()
            .map(|r| {
                r.bands
                    .iter()
                    .map(|&b| measure_line(&r.magnitude, b, config))
                    .collect()
            })
            .collect())
    }

    fn alr(
        &self,
        plan: &Plan,
        measures: &[Vec<LineMeasure>],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>> {
        let ranges = plan.fault_ranges();
        Ok(measures
            .par_iter()
            .map(|m| ranges.clone().map(|r| alr(&m[r.clone()], &baseline[r])))
            .collect())
    }
}
