//! The paper's simulation study (section 4) and threshold calibration.
