//! epicycle: the diagnostic scheme of Hong, Qu, Dhupia et al., "Vibration based diagnosis for
//! planetary gearboxes using an analytical model", as a library. One module per step:
//! [`geometry`] (kinematics), [`model`] (eqs 1-5 and templates), [`spectrum`], [`comb`] (the
//! comb filter), [`indicator`] (ALR, location, severity), [`plan`] (all of it prepared once per
//! gearbox), [`backend`] (CPU, and the seam for others), [`baseline`] (saved baselines, per-file
//! baselines), [`pipeline`] (records and archives), [`archive`] (HDF5), [`report`], [`journal`]
//! (resumable runs), [`summary`], [`merge`] (shards), [`synth`] (records from the analytical model), [`track`]
//! (tachless order tracking), [`simulate`] (records from the lumped-parameter dynamic model of
//! section 4.1), [`figures`].

// Parameter checks are written `!(x > 0.0)` on purpose: they reject NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod archive;
pub mod backend;
pub mod baseline;
pub mod comb;
pub mod config;
pub mod envelope;
pub mod error;
pub mod figures;
pub mod geometry;
pub mod indicator;
pub mod ingest;
pub mod journal;
pub mod merge;
pub mod model;
pub mod pipeline;
pub mod plan;
pub mod report;
pub mod simulate;
pub mod spectrum;
pub mod summary;
pub mod synth;
pub mod track;
