//! The ALR indicator (paper step 3, eq 6), fault location and severity.
//!
//! `ALR = (1/N)·Σ |ln(α_after/α_before)|` over the comb lines of one hypothesis.
//!
//! Lines at the noise floor: a line at the floor in both the record and the baseline carries no
//! information and is left out of N. A line at the floor in only one of them is known only to be
//! below that spectrum's detection limit; it contributes the smallest change consistent with
//! that, measured from the higher of the two spectra's detection limits:
//! `max(0, ln(present / max(limit_record, limit_baseline)))`. So a line that merely sinks under
//! the floor, or barely clears a floor higher than the baseline's, does not fake a change, and
//! `ln 0` never occurs.

use serde::{Deserialize, Serialize};

use crate::comb::LineMeasure;
use crate::error::{Error, Result};
use crate::geometry::Fault;
use crate::spectrum::median;

/// ALR of one hypothesis and the number of lines N that entered it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Alr {
    pub value: f64,
    pub lines: usize,
}

/// Eq 6 over paired line measures (record, baseline).
pub fn alr(record: &[LineMeasure], baseline: &[LineMeasure]) -> Alr {
    debug_assert_eq!(record.len(), baseline.len());
    let (mut sum, mut n) = (0.0, 0usize);
    for (a, b) in record.iter().zip(baseline) {
        let term = match (a.present(), b.present()) {
            (false, false) => continue,
            (true, true) => (a.magnitude / b.magnitude).ln().abs(),
            (true, false) => (a.magnitude / a.limit.max(b.limit)).ln().max(0.0),
            (false, true) => (b.magnitude / b.limit.max(a.limit)).ln().max(0.0),
        };
        sum += term;
        n += 1;
    }
    Alr {
        value: if n == 0 { 0.0 } else { sum / n as f64 },
        lines: n,
    }
}

/// Alarm level and the paper's severity thresholds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Thresholds {
    /// Below this largest ALR the record is called healthy. Default 0.2: the largest ALR of
    /// healthy synthetic records at 10 dB SNR against a six-record baseline stays under 0.1
    /// (see `tests/`), and the paper's incipient band starts at 0.
    pub alarm: f64,
    /// ALR above this is moderate (paper: 0.34, from 10 % stiffness loss).
    pub moderate: f64,
    /// ALR at or above this is severe (paper: 1.09, from 40 % stiffness loss).
    pub severe: f64,
    /// A hypothesis is located only when its ALR rests on at least this many lines; default 3.
    /// One or two lines barely clearing the floor are a noisy measurement, not a fault
    /// signature (a real fault moves dozens).
    pub min_lines: usize,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds {
            alarm: 0.2,
            moderate: 0.34,
            severe: 1.09,
            min_lines: 3,
        }
    }
}

impl Thresholds {
    pub fn validate(&self) -> Result<()> {
        if !(self.alarm >= 0.0 && self.alarm <= self.moderate && self.moderate < self.severe) {
            return Err(Error::parameter(
                "thresholds",
                format!(
                    "need 0 ≤ alarm ≤ moderate < severe, got {} / {} / {}",
                    self.alarm, self.moderate, self.severe
                ),
            ));
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Location {
    Healthy,
    Ring,
    Sun,
    Planet,
}

impl From<Fault> for Location {
    fn from(f: Fault) -> Self {
        match f {
            Fault::Ring => Location::Ring,
            Fault::Sun => Location::Sun,
            Fault::Planet => Location::Planet,
        }
    }
}

impl Location {
    pub fn name(self) -> &'static str {
        match self {
            Location::Healthy => "healthy",
            Location::Ring => "ring",
            Location::Sun => "sun",
            Location::Planet => "planet",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    None,
    Incipient,
    Moderate,
    Severe,
}

impl Severity {
    pub fn name(self) -> &'static str {
        match self {
            Severity::None => "none",
            Severity::Incipient => "incipient",
            Severity::Moderate => "moderate",
            Severity::Severe => "severe",
        }
    }
}

/// The hypothesis with the largest ALR among those resting on at least `min_lines` lines, or
/// healthy below the alarm level; graded by the thresholds (`0 < ALR ≤ moderate` incipient, `< severe` moderate, else severe).
pub fn locate(alr: &[Alr; 3], thresholds: &Thresholds) -> (Location, Severity) {
    let Some((fi, best)) = alr
        .iter()
        .enumerate()
        .filter(|(_, a)| a.lines >= thresholds.min_lines.max(1))
        .max_by(|a, b| a.1.value.total_cmp(&b.1.value))
    else {
        return (Location::Healthy, Severity::None);
    };
    if !(best.value >= thresholds.alarm) {
        return (Location::Healthy, Severity::None);
    }
    let severity = if best.value <= thresholds.moderate {
        Severity::Incipient
    } else if best.value < thresholds.severe {
        Severity::Moderate
    } else {
        Severity::Severe
    };
    (Fault::ALL[fi].into(), severity)
}

/// Combines the line measures of several baseline records line by line: the median
/// magnitude (a line at the floor counts as 0, so a line present in fewer than half the
/// records is at the floor) and the median detection limit.
pub fn combine_baseline(records: &[&[LineMeasure]]) -> Vec<LineMeasure> {
    let Some(first) = records.first() else {
        return Vec::new();
    };
    (0..first.len())
        .map(|i| {
            let mags: Vec<f64> = records.iter().map(|r| r[i].magnitude).collect();
            let limits: Vec<f64> = records.iter().map(|r| r[i].limit).collect();
            LineMeasure {
                magnitude: median(&mags),
                limit: median(&limits),
                half_width: 0,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(magnitude: f64, limit: f64) -> LineMeasure {
        LineMeasure {
            magnitude,
            limit,
            half_width: 2,
        }
    }

    #[test]
    fn alr_of_identical_spectra_is_zero() {
        let a = [m(1.0, 0.1), m(0.5, 0.1), m(0.0, 0.1)];
        let r = alr(&a, &a);
        assert_eq!(r.value, 0.0);
        assert_eq!(r.lines, 2, "the line at the floor in both is left out");
    }

    #[test]
    fn alr_is_the_mean_absolute_log_ratio() {
        let base = [m(1.0, 0.1), m(1.0, 0.1)];
        let rec = [m(2.0, 0.1), m(0.5, 0.1)];
        let r = alr(&rec, &base);
        assert!((r.value - 2f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn a_line_at_the_floor_never_gives_ln_zero() {
        // New line in the record, baseline at the floor with limit 0.1.
        let r = alr(&[m(1.0, 0.1)], &[m(0.0, 0.1)]);
        assert!((r.value - 10f64.ln()).abs() < 1e-12);
        // Against the higher of the two limits: a line barely over a noisier record's floor.
        let r = alr(&[m(0.5, 0.4)], &[m(0.0, 0.1)]);
        assert!((r.value - 1.25f64.ln()).abs() < 1e-12);
        // A line that sinks under a floor above it is consistent with no change.
        let r = alr(&[m(0.0, 0.5)], &[m(0.3, 0.1)]);
        assert_eq!(r.value, 0.0);
        assert_eq!(r.lines, 1);
        assert!(r.value.is_finite());
    }

    #[test]
    fn location_and_severity() {
        let t = Thresholds::default();
        let a = |v: [f64; 3]| v.map(|value| Alr { value, lines: 5 });
        assert_eq!(
            locate(&a([0.05, 0.1, 0.02]), &t),
            (Location::Healthy, Severity::None)
        );
        assert_eq!(
            locate(&a([0.05, 0.3, 0.02]), &t),
            (Location::Sun, Severity::Incipient)
        );
        assert_eq!(
            locate(&a([0.99, 0.3, 0.02]), &t),
            (Location::Ring, Severity::Moderate)
        );
        assert_eq!(
            locate(&a([0.0, 0.3, 1.28]), &t),
            (Location::Planet, Severity::Severe)
        );
        assert_eq!(
            locate(&a([0.0, 0.3, 1.09]), &t).1,
            Severity::Severe,
            "1.09 itself is severe"
        );
        assert_eq!(
            locate(&a([0.0, 0.34, 0.0]), &t).1,
            Severity::Incipient,
            "0.34 itself is incipient"
        );
        let bad = Thresholds { moderate: 2.0, ..t };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn baseline_combines_by_median() {
        let a = [m(1.0, 0.1), m(0.0, 0.1)];
        let b = [m(2.0, 0.2), m(0.0, 0.1)];
        let c = [m(3.0, 0.3), m(0.4, 0.1)];
        let comb = combine_baseline(&[&a, &b, &c]);
        assert_eq!(comb[0].magnitude, 2.0);
        assert_eq!(comb[0].limit, 0.2);
        assert_eq!(comb[1].magnitude, 0.0, "present in one record of three");
    }
}
