//! epicycle: the diagnostic scheme of Hong, Qu, Dhupia et al., "Vibration based diagnosis for
//! planetary gearboxes using an analytical model", as a library.
//!
//! Five parts, whose dependencies run one way (`cli → simulate → fleet → backend → method`;
//! `tests/layout.rs` guards it):
//! - [`method`]: the paper's steps as plain data and functions (geometry, model, spectrum,
//!   track, comb, envelope, indicator, plan, config);
//! - [`backend`]: executes a plan over a batch of records, on the CPU (the oracle) or a GPU;
//! - [`fleet`]: reads archives and runs jobs over them: baselines, reports, journals, shards;
//! - [`simulate`]: test signals, from the lumped-parameter dynamic model and from the
//!   analytical model ([`simulate::synth`]), and figures;
//! - the `epicycle` binary's `cli` module, thin glue that parses arguments and reports.
//!
//! The entry points a library user needs are re-exported here: a [`GearboxSpec`] and a
//! [`DiagnosisConfig`] make a [`Plan`]; a [`Job`] over archives, diagnosed against
//! [`References`] (a [`SavedBaseline`] or a [`BaselineMap`]), runs with [`run_job`] on a
//! [`Backend`] such as [`CpuBackend`]; each record's row is a [`RecordOutcome`].
//!
//! ```
//! use std::path::{Path, PathBuf};
//! use epicycle::{run_job, CpuBackend, DiagnosisConfig, Job, Location, RecordOutcome, SourceOptions};
//!
//! let inputs = [PathBuf::from("datasets/paper-box/fleet.h5")];
//! let job = Job {
//!     baseline: Some(Path::new("datasets/paper-box/baseline.h5")),
//!     baseline_map: None,
//!     inputs: &inputs,
//!     options: SourceOptions { chunk_records: 64, ..SourceOptions::default() },
//!     config: DiagnosisConfig::default(),
//!     skip: None,
//! };
//! let mut rows: Vec<RecordOutcome> = Vec::new();
//! let summary = run_job(&job, &CpuBackend, |row: RecordOutcome| rows.push(row))?;
//! assert_eq!(summary.records_ok, 11);
//! let large_sun = rows[7].result.as_ref().unwrap();
//! assert_eq!(large_sun.location, Location::Sun);
//! # Ok::<(), epicycle::Error>(())
//! ```

// Parameter checks are written `!(x > 0.0)` on purpose: they reject NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod backend;
pub mod error;
pub mod fleet;
pub mod method;
pub mod simulate;

pub use backend::{cpu::CpuBackend, Backend};
pub use error::{Error, Result};
pub use fleet::baseline::{BaselineMap, References, SavedBaseline};
pub use fleet::pipeline::{run_job, Job, JobSummary};
pub use fleet::record::{Diagnosis, RecordOutcome};
pub use fleet::source::SourceOptions;
pub use method::geometry::{Fault, Gearbox, GearboxSpec};
pub use method::indicator::{Location, Severity};
pub use method::plan::{DiagnosisConfig, Plan};
