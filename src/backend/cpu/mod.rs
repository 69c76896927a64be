//! The rayon backend, and the reference for every other backend: each record is prepared
//! ([`prepare`]: one f32 transform feeds its spectrum, speed, bands and envelope) and its
//! lines measured on one thread, records in parallel.

mod prepare;

pub use prepare::{
    analyzer, diagnosed_spectrum, line_bands, line_is_smeared, prepare, speed_not_found, Prepared,
};

use rayon::prelude::*;

use super::{
    refuse_unfinite, Backend, Measured, RawRecord, RecordBands, RecordMeasures, SampleSlice,
};
use crate::error::Result;
use crate::method::comb::{measure_line, CombConfig, LineMeasure};
use crate::method::indicator::{alr, Alr};
use crate::method::plan::Plan;

#[derive(Clone, Copy, Debug, Default)]
pub struct CpuBackend;

/// Kurtosis band search, gate and magnitude of every band of one record.
fn lines_of(record: &RecordBands, config: &CombConfig) -> Vec<LineMeasure> {
    record
        .bands
        .iter()
        .map(|&b| measure_line(&record.magnitude, b, config))
        .collect()
}

/// ALR per hypothesis of one record's lines against the baseline (flat line order).
pub fn record_alr(plan: &Plan, lines: &[LineMeasure], baseline: &[LineMeasure]) -> [Alr; 3] {
    plan.fault_ranges()
        .map(|r| alr(&lines[r.clone()], &baseline[r]))
}

impl Backend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu (rayon, {} threads)", rayon::current_num_threads())
    }

    /// Two: a chunk's records split over the threads, and the last one's thread waits for
    /// the others unless the next chunk is there to take (about 3 % of a 64-record run on 2
    /// cores, more with a baseline per archive).
    fn chunks_in_flight(&self) -> usize {
        2
    }

    fn measure_records(
        &self,
        plan: &Plan,
        sample_rate_hz: f64,
        records: &[RawRecord],
        baseline: Option<&[LineMeasure]>,
    ) -> Result<Vec<Measured>> {
        // A run's first batch of a record length would otherwise have every thread build the
        // same analyzer (FFT plan and window) while the envelope's planning waits on a lock:
        // one core builds the analyzer and the other plans the envelope's transforms. Later
        // batches find both cached.
        if let Some(n) = records.first().map(|r| r.samples.len()) {
            if n >= 2 && sample_rate_hz > 0.0 {
                let df = sample_rate_hz / n as f64;
                rayon::join(
                    || drop(analyzer(n, sample_rate_hz)),
                    || {
                        plan.envelope
                            .plan_transforms(plan.nominal.carrier_hz, df, n / 2 + 1)
                    },
                );
            }
        }
        // Prepared and measured on one thread: the spectrum is dropped as soon as its lines
        // are read, while it is still in cache.
        Ok(records
            .par_iter()
            .map(|r| {
                let a = analyzer(r.samples.len(), sample_rate_hz);
                // int16 counts go into the window load as they are (the generic path).
                let p = match r.samples {
                    SampleSlice::F32(s) => prepare(plan, a.as_ref(), s, r.input_rpm),
                    SampleSlice::I16(s) => prepare(plan, a.as_ref(), s, r.input_rpm),
                }?;
                let lines = lines_of(&p.bands, &plan.config.comb);
                let measures = Ok(RecordMeasures {
                    alr: baseline.map(|b| record_alr(plan, &lines, b)),
                    lines,
                    envelope: p.envelope,
                    carrier_hz: p.carrier_hz,
                    tracking: p.tracking,
                });
                refuse_unfinite(measures, &r.samples)
            })
            .collect())
    }

    fn measure(&self, config: &CombConfig, batch: &[RecordBands]) -> Result<Vec<Vec<LineMeasure>>> {
        Ok(batch.par_iter().map(|r| lines_of(r, config)).collect())
    }

    fn alr(
        &self,
        plan: &Plan,
        measures: &[Vec<LineMeasure>],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>> {
        Ok(measures
            .par_iter()
            .map(|m| record_alr(plan, m, baseline))
            .collect())
    }
}
