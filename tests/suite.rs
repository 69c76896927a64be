//! The integration tests, one crate: each file of tests/ is a module of it, so that the suite
//! compiles and links once instead of once per file (CI's clean build spent 5 minutes linking
//! 29 binaries). Run one file's tests with `cargo test --test suite golden::`.

mod common;

mod alarms;
mod amplitude;
mod archive_layouts;
mod bad_files;
mod baselines;
mod bench;
mod diagnose;
mod envelope;
mod filters;
mod fleet;
mod geometries;
mod golden;
mod gpu_backend;
mod int16;
mod isolation;
mod layout;
mod levels;
mod mat;
mod mutants;
mod non_utf8_names;
mod outputs;
mod precision;
mod realistic;
mod screen;
mod signals;
mod simulate_cli;
mod summaries_outputs;
mod tracking;
mod unwritten;
