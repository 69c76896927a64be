//! The paper's method, one module per step, as plain data and functions: nothing here reads
//! files, knows the command line or runs a batch.
//!
//! - [`geometry`]: tooth counts and kinematics (fc, fm, fsc, fpc);
//! - [`model`]: eqs 1-5, the window's Fourier series and the line templates of each hypothesis;
//! - [`spectrum`]: the windowed amplitude spectrum, quantiles and speed refinement;
//! - [`track`]: tachless order tracking;
//! - [`comb`]: the comb filter, kurtosis-chosen band widths and the floor gate;
//! - [`envelope`]: the envelope-order witness;
//! - [`indicator`]: the ALR (eq 6), location, severity and their thresholds;
//! - [`level`]: the record's level against the baseline's, which eq 6 takes as shared;
//! - [`alarm`]: alarm levels learnt from the baseline's healthy spread;
//! - [`screen`]: records refused for clipping or dropouts, before any transform;
//! - [`plan`]: all of it prepared once per gearbox and record length;
//! - [`config`]: the gearbox TOML file.

pub mod alarm;
pub mod comb;
pub mod config;
pub mod envelope;
pub mod geometry;
pub mod indicator;
pub mod level;
pub mod model;
pub mod plan;
pub mod screen;
pub mod spectrum;
pub mod track;
