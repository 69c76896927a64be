//! Fleets of archives: reading them, the streamed run over their records, baselines, reports,
//! resumable journals and shards.
//!
//! - [`archive`]: HDF5 and `.mat` archives, read and written;
//! - [`ingest`]: the reader, in-process or in an isolated worker process;
//! - [`samples`]: records as read, a chunk in one block (shared with the worker process);
//! - [`record`]: one record's preparation, and the rows of a run;
//! - [`source`]: an opened archive, the healthy reference built from it, the plan and the
//!   diagnosis of its records;
//! - [`pipeline`]: the run over archives (a [`pipeline::Job`]), streamed to a sink;
//! - [`baseline`]: saved baselines, per-file baselines and baseline maps;
//! - [`report`], [`journal`], [`summary`], [`merge`]: what a run writes, each file through
//!   [`atomic`].

pub mod archive;
pub mod atomic;
pub mod baseline;
pub mod ingest;
pub mod journal;
pub mod merge;
pub mod pipeline;
pub mod record;
pub mod report;
pub mod samples;
pub mod source;
pub mod summary;
