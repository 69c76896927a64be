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
use crate::envelope::EnvelopeThresholds;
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
    /// The hypothesis named, None for healthy.
    pub fn fault(self) -> Option<Fault> {
        match self {
            Location::Healthy => None,
            Location::Ring => Some(Fault::Ring),
            Location::Sun => Some(Fault::Sun),
            Location::Planet => Some(Fault::Planet),
        }
    }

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

/// Which witness decided a record's location.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Evidence {
    /// Neither witness raised an alarm.
    None,
    Alr,
    Envelope,
    /// Both name the same hypothesis.
    Both,
}

impl Evidence {
    pub fn name(self) -> &'static str {
        match self {
            Evidence::None => "none",
            Evidence::Alr => "alr",
            Evidence::Envelope => "envelope",
            Evidence::Both => "both",
        }
    }
}

/// The combined verdict of the ALR and the envelope witness.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decision {
    pub location: Location,
    pub severity: Severity,
    pub evidence: Evidence,
    /// False when a witness that could speak on the other's verdict contradicts it.
    pub agree: bool,
}

/// Combines the two witnesses (issue #7). Each names a hypothesis on its own: the ALR by
/// [`locate`], the envelope as the largest score among hypotheses resting on at least
/// `envelope.min_lines` lines, if it reaches `envelope.alarm`. Then:
///
/// - neither alarms: healthy (evidence `none`);
/// - both name the same hypothesis: that one, graded by the ALR (evidence `both`);
/// - only one alarms: its hypothesis (evidence `alr` or `envelope`); they disagree when the
///   silent witness could assess that hypothesis (the ALR on at least `min_lines` lines, the
///   envelope on at least `envelope.min_lines`) and found it below its alarm. An empty comb
///   (the sun of Na=84/Ns=21/P=3) leaves the envelope to decide alone, without disagreement;
/// - they name different hypotheses: the stronger relative to its own alarm level decides,
///   and they disagree.
///
/// Severity is the ALR's (the paper's thresholds) whenever the ALR's hypothesis is the one
/// named; an envelope-only verdict is graded by the envelope's own levels. With no envelope
/// lines (witness off, or nothing above its floor) this is exactly [`locate`].
pub fn decide(
    alr: &[Alr; 3],
    envelope: &[Alr; 3],
    thresholds: &Thresholds,
    envelope_levels: &EnvelopeThresholds,
) -> Decision {
    let (alr_location, alr_severity) = locate(alr, thresholds);
    let alr_strength =
        alr_location.fault().map_or(0.0, |f| alr[f.index()].value) / thresholds.alarm.max(1e-12);
    let env_min = envelope_levels.min_lines.max(1);
    let env_best = envelope
        .iter()
        .enumerate()
        .filter(|(_, a)| a.lines >= env_min)
        .max_by(|a, b| a.1.value.total_cmp(&b.1.value));
    let (env_location, env_value) = match env_best {
        Some((i, a)) if a.value >= envelope_levels.alarm => {
            (Location::from(Fault::ALL[i]), a.value)
        }
        _ => (Location::Healthy, 0.0),
    };
    let env_strength = env_value / envelope_levels.alarm;
    let by_alr = |agree| Decision {
        location: alr_location,
        severity: alr_severity,
        evidence: Evidence::Alr,
        agree,
    };
    let by_envelope = |agree| Decision {
        location: env_location,
        severity: envelope_levels.severity(env_value),
        evidence: Evidence::Envelope,
        agree,
    };
    match (alr_location, env_location) {
        (Location::Healthy, Location::Healthy) => Decision {
            location: Location::Healthy,
            severity: Severity::None,
            evidence: Evidence::None,
            agree: true,
        },
        (a, e) if a == e => Decision {
            evidence: Evidence::Both,
            ..by_alr(true)
        },
        (a, Location::Healthy) => by_alr(
            a.fault()
                .is_none_or(|f| envelope[f.index()].lines < env_min),
        ),
        (Location::Healthy, e) => by_envelope(
            e.fault()
                .is_none_or(|f| alr[f.index()].lines < thresholds.min_lines.max(1)),
        ),
        _ if alr_strength >= env_strength => by_alr(false),
        _ => by_envelope(false),
    }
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
    fn the_two_witnesses_combine() {
        let t = Thresholds::default();
        let e = EnvelopeThresholds::default();
        let w = |v: [f64; 3], lines: usize| v.map(|value| Alr { value, lines });
        let none = w([0.0; 3], 0);
        // No envelope evidence: exactly `locate`.
        for a in [[0.05, 0.1, 0.02], [0.05, 0.6, 0.02], [1.5, 0.3, 0.0]] {
            let d = decide(&w(a, 5), &none, &t, &e);
            assert_eq!((d.location, d.severity), locate(&w(a, 5), &t));
            assert!(d.agree);
        }
        assert_eq!(
            decide(&w([0.05; 3], 5), &none, &t, &e).evidence,
            Evidence::None
        );
        assert_eq!(
            decide(&w([0.5, 0.0, 0.0], 5), &none, &t, &e).evidence,
            Evidence::Alr
        );
        // Both name the sun: the ALR grades it.
        let d = decide(&w([0.0, 0.6, 0.0], 5), &w([0.1, 2.5, 0.1], 4), &t, &e);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.agree),
            (Location::Sun, Severity::Moderate, Evidence::Both, true)
        );
        // Empty sun comb (0 lines): the envelope decides alone, with its own grade.
        let alr = [
            Alr {
                value: 0.05,
                lines: 8,
            },
            Alr::default(),
            Alr {
                value: 0.02,
                lines: 9,
            },
        ];
        let d = decide(&alr, &w([0.1, 1.5, 0.1], 4), &t, &e);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.agree),
            (Location::Sun, Severity::Moderate, Evidence::Envelope, true)
        );
        // The ALR could see the sun and did not: envelope decides, but they disagree.
        let d = decide(&w([0.05, 0.05, 0.02], 8), &w([0.1, 0.8, 0.1], 4), &t, &e);
        assert_eq!(
            (d.location, d.evidence, d.agree),
            (Location::Sun, Evidence::Envelope, false)
        );
        assert_eq!(d.severity, Severity::Incipient);
        // The envelope could see the ring and did not.
        let d = decide(&w([0.5, 0.05, 0.02], 8), &w([0.1, 0.1, 0.1], 4), &t, &e);
        assert_eq!(
            (d.location, d.evidence, d.agree),
            (Location::Ring, Evidence::Alr, false)
        );
        // One or two envelope lines are not evidence.
        let d = decide(&w([0.05; 3], 8), &w([0.0, 0.0, 3.0], 1), &t, &e);
        assert_eq!(
            (d.location, d.evidence),
            (Location::Healthy, Evidence::None)
        );
        // They name different hypotheses: the stronger relative to its alarm decides.
        let d = decide(&w([0.3, 0.0, 0.0], 8), &w([0.0, 0.0, 2.0], 4), &t, &e);
        assert_eq!(
            (d.location, d.evidence, d.agree),
            (Location::Planet, Evidence::Envelope, false)
        );
        let d = decide(&w([1.2, 0.0, 0.0], 8), &w([0.0, 0.0, 0.6], 4), &t, &e);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.agree),
            (Location::Ring, Severity::Severe, Evidence::Alr, false)
        );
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
