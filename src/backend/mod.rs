//! The backend seam: what turns a batch of raw records (f32 samples, their speeds and sample
//! rate) into everything the decision needs: per record the comb's line measures, the ALR
//! against a baseline, the envelope lines, the carrier speed found and what order tracking
//! did ([`Backend::measure_records`]). The CPU backend is the oracle; the GPU backend gives
//! the same numbers within its stated tolerance. The lower stages (band search and ALR over
//! spectra already made) stay callable on their own, for tests and `bench`.

pub mod cpu;
pub mod gpu;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::method::comb::{Band, CombConfig, LineMeasure};
use crate::method::indicator::Alr;
use crate::method::plan::Plan;
use crate::method::track::TrackInfo;

/// One record as read: its samples and the input speed given for it.
#[derive(Clone, Copy, Debug)]
pub struct RawRecord<'a> {
    pub samples: SampleSlice<'a>,
    pub input_rpm: f64,
}

/// A record's samples as stored: f32, or int16 ADC counts (half the bytes), which a backend
/// converts where it loads them (each count is exact in f32, so both read the same values).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SampleSlice<'a> {
    F32(&'a [f32]),
    I16(&'a [i16]),
}

impl<'a> SampleSlice<'a> {
    pub fn len(&self) -> usize {
        match self {
            SampleSlice::F32(s) => s.len(),
            SampleSlice::I16(s) => s.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes the samples take as stored.
    pub fn bytes(&self) -> usize {
        match self {
            SampleSlice::F32(s) => std::mem::size_of_val(*s),
            SampleSlice::I16(s) => std::mem::size_of_val(*s),
        }
    }

    /// The samples as f32: borrowed when they are f32, converted (exactly) when not.
    pub fn to_f32(&self) -> std::borrow::Cow<'a, [f32]> {
        match *self {
            SampleSlice::F32(s) => s.into(),
            SampleSlice::I16(s) => s.iter().map(|&v| f32::from(v)).collect::<Vec<_>>().into(),
        }
    }

    /// Why the samples are too large for an f32 spectrum, if they are
    /// ([`crate::method::spectrum::too_large_for_f32`]); an error path only (a pass over them).
    pub fn too_large_for_f32(&self) -> Option<String> {
        use crate::method::spectrum::{peak, too_large_for_f32};
        let peak = match self {
            SampleSlice::F32(s) => peak(s),
            SampleSlice::I16(s) => peak(s),
        };
        too_large_for_f32(peak, self.len())
    }

    /// The sum of the samples, as [`crate::method::spectrum::sum`] takes it.
    pub fn sum(&self) -> f64 {
        match self {
            SampleSlice::F32(s) => crate::method::spectrum::sum(s),
            SampleSlice::I16(s) => crate::method::spectrum::sum(s),
        }
    }
}

impl<'a> From<&'a [f32]> for SampleSlice<'a> {
    fn from(s: &'a [f32]) -> Self {
        SampleSlice::F32(s)
    }
}

impl<'a> From<&'a Vec<f32>> for SampleSlice<'a> {
    fn from(s: &'a Vec<f32>) -> Self {
        SampleSlice::F32(s)
    }
}

impl<'a> From<&'a [i16]> for SampleSlice<'a> {
    fn from(s: &'a [i16]) -> Self {
        SampleSlice::I16(s)
    }
}

/// Everything the decision needs from one record.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordMeasures {
    /// One measure per plan line, in the plan's flat line order (ring, sun, planet).
    pub lines: Vec<LineMeasure>,
    /// ALR per hypothesis against the baseline's lines, when a baseline was given.
    pub alr: Option<[Alr; 3]>,
    /// Envelope order lines, in the plan's `bands × orders` layout.
    pub envelope: Vec<LineMeasure>,
    /// The carrier speed found in the record (of the resampled record when tracked).
    pub carrier_hz: f64,
    pub tracking: TrackInfo,
}

/// A record measured, or why its data could not be (the batch goes on without it).
pub type Measured = std::result::Result<RecordMeasures, String>;

/// A record's measures, refused when a comb line or the speed came out infinite or not a
/// number: its spectrum overflowed f32 (samples too large), and no later step can mend that.
/// Both backends pass every record through it.
pub fn refuse_unfinite(measured: Measured, samples: &SampleSlice) -> Measured {
    let m = measured?;
    let finite = m.carrier_hz.is_finite()
        && m.lines
            .iter()
            .all(|l| l.magnitude.is_finite() && l.limit.is_finite());
    if finite {
        return Ok(m);
    }
    Err(samples
        .too_large_for_f32()
        .unwrap_or_else(|| "a comb line of the record measured as not a finite number".into()))
}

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

    /// Raw records of `sample_rate_hz` to line measures (and ALRs against `baseline`'s lines,
    /// flat order, when given), one result per record in order. An `Err` of the whole call is
    /// a backend failure; a record's own bad data is its `Err(reason)`.
    fn measure_records(
        &self,
        plan: &Plan,
        sample_rate_hz: f64,
        records: &[RawRecord],
        baseline: Option<&[LineMeasure]>,
    ) -> Result<Vec<Measured>>;

    /// Kurtosis band search, floor gate and line magnitude for every band of every record.
    fn measure(&self, config: &CombConfig, batch: &[RecordBands]) -> Result<Vec<Vec<LineMeasure>>>;

    /// ALR per hypothesis of every record against the combined baseline (flat line order).
    fn alr(
        &self,
        plan: &Plan,
        measures: &[Vec<LineMeasure>],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>>;

    /// Both steps; a device backend keeps the measures on the device in between.
    fn measure_and_alr(
        &self,
        plan: &Plan,
        batch: &[RecordBands],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>> {
        let m = self.measure(&plan.config.comb, batch)?;
        self.alr(plan, &m, baseline)
    }

    /// How many chunks a run may have this backend measure at once. Two let the next chunk
    /// fill the cores while the last records of one finish. More than one also means that
    /// calls may come side by side (a chunk beside a chunk, or beside the next archive's
    /// baseline). A backend that one call already keeps busy, or that has not been measured
    /// concurrently, keeps 1.
    fn chunks_in_flight(&self) -> usize {
        1
    }
}

/// What `--backend` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU if there is one, else the CPU.
    Auto,
    Cpu,
    /// Any GPU adapter, a CPU adapter such as lavapipe included; an error if there is none.
    Gpu,
}

/// Reports a warning (the CLI prints it; tests collect it).
pub type Warn = Arc<dyn Fn(&str) + Send + Sync>;

/// Picks the backend. A GPU backend is wrapped so that a failure mid-run finishes the run on
/// the CPU with a warning.
pub fn select(choice: BackendChoice, warn: Warn) -> Result<Box<dyn Backend>> {
    let cpu = || -> Box<dyn Backend> { Box::new(cpu::CpuBackend) };
    let adapters = match choice {
        BackendChoice::Cpu => return Ok(cpu()),
        BackendChoice::Auto => gpu::AdapterChoice::Hardware,
        BackendChoice::Gpu => gpu::AdapterChoice::Any,
    };
    let opened = gpu::GpuContext::new(adapters).and_then(|ctx| match ctx {
        Some(ctx) => gpu::GpuBackend::new(ctx).map(Some),
        None => Ok(None),
    });
    match (choice, opened) {
        (_, Ok(Some(g))) => Ok(Box::new(WithCpuFallback::new(g, warn))),
        (BackendChoice::Auto, Ok(None)) => Ok(cpu()),
        (BackendChoice::Auto, Err(e)) => {
            warn(&format!("GPU unavailable, using the CPU: {e}"));
            Ok(cpu())
        }
        (_, Ok(None)) => Err(Error::Backend {
            backend: "gpu".into(),
            reason: "no GPU adapter found (wgpu found no Vulkan, Metal, DX12 or GL device; \
                     install a GPU driver, or Mesa's lavapipe from mesa-vulkan-drivers for a \
                     CPU adapter, or use --backend cpu)"
                .into(),
        }),
        (_, Err(e)) => Err(e),
    }
}

/// Runs `primary`; once it fails, warns and runs everything from then on on the CPU, the
/// failed batch included, so no record is lost.
pub struct WithCpuFallback<B: Backend> {
    primary: B,
    failed: AtomicBool,
    warn: Warn,
}

impl<B: Backend> WithCpuFallback<B> {
    pub fn new(primary: B, warn: Warn) -> Self {
        WithCpuFallback {
            primary,
            failed: AtomicBool::new(false),
            warn,
        }
    }

    fn run<T>(
        &self,
        on_primary: impl FnOnce(&B) -> Result<T>,
        on_cpu: impl FnOnce(&cpu::CpuBackend) -> Result<T>,
    ) -> Result<T> {
        if !self.failed.load(Ordering::SeqCst) {
            match on_primary(&self.primary) {
                Ok(v) => return Ok(v),
                Err(e) => {
                    self.failed.store(true, Ordering::SeqCst);
                    (self.warn)(&format!(
                        "{e}; finishing the batch and the run on the CPU backend"
                    ));
                }
            }
        }
        on_cpu(&cpu::CpuBackend)
    }
}

impl<B: Backend> Backend for WithCpuFallback<B> {
    fn name(&self) -> String {
        if self.failed.load(Ordering::SeqCst) {
            format!("{} (failed; cpu fallback)", self.primary.name())
        } else {
            self.primary.name()
        }
    }

    fn measure_records(
        &self,
        plan: &Plan,
        sample_rate_hz: f64,
        records: &[RawRecord],
        baseline: Option<&[LineMeasure]>,
    ) -> Result<Vec<Measured>> {
        self.run(
            |p| p.measure_records(plan, sample_rate_hz, records, baseline),
            |c| c.measure_records(plan, sample_rate_hz, records, baseline),
        )
    }

    fn measure(&self, config: &CombConfig, batch: &[RecordBands]) -> Result<Vec<Vec<LineMeasure>>> {
        self.run(|p| p.measure(config, batch), |c| c.measure(config, batch))
    }

    fn alr(
        &self,
        plan: &Plan,
        measures: &[Vec<LineMeasure>],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>> {
        self.run(
            |p| p.alr(plan, measures, baseline),
            |c| c.alr(plan, measures, baseline),
        )
    }

    fn measure_and_alr(
        &self,
        plan: &Plan,
        batch: &[RecordBands],
        baseline: &[LineMeasure],
    ) -> Result<Vec<[Alr; 3]>> {
        self.run(
            |p| p.measure_and_alr(plan, batch, baseline),
            |c| c.measure_and_alr(plan, batch, baseline),
        )
    }

    fn chunks_in_flight(&self) -> usize {
        self.primary.chunks_in_flight()
    }
}
