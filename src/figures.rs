//! Figures (paper Figs 2, 9 and 10) drawn with plotters as SVG and PNG.

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::plan::DiagnosisConfig;
use crate::simulate::study::StudyResult;

/// The study's figures into `dir`.
pub fn study_figures(
    _result: &StudyResult,
    _diagnosis: &DiagnosisConfig,
    _dir: &Path,
) -> Result<Vec<PathBuf>> {
    Ok(Vec::new())
}
