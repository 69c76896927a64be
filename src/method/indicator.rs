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

use crate::error::{Error, Result};
use crate::method::alarm::Alarms;
use crate::method::comb::LineMeasure;
use crate::method::geometry::Fault;
use crate::method::spectrum::median;

/// ALR of one hypothesis and the number of lines N that entered it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Alr {
    pub value: f64,
    pub lines: usize,
}

/// One line's term of eq 6; `None` for a line at the floor in both spectra.
pub fn alr_term(a: &LineMeasure, b: &LineMeasure) -> Option<f64> {
    Some(match (a.present(), b.present()) {
        (false, false) => return None,
        (true, true) => (a.magnitude / b.magnitude).ln().abs(),
        (true, false) => (a.magnitude / a.limit.max(b.limit)).ln().max(0.0),
        (false, true) => (b.magnitude / b.limit.max(a.limit)).ln().max(0.0),
    })
}

fn mean_of(terms: impl Iterator<Item = f64>) -> Alr {
    let (mut sum, mut n) = (0.0, 0usize);
    for t in terms {
        sum += t;
        n += 1;
    }
    Alr {
        value: if n == 0 { 0.0 } else { sum / n as f64 },
        lines: n,
    }
}

/// Eq 6 over paired line measures (record, baseline).
pub fn alr(record: &[LineMeasure], baseline: &[LineMeasure]) -> Alr {
    debug_assert_eq!(record.len(), baseline.len());
    mean_of(
        record
            .iter()
            .zip(baseline)
            .filter_map(|(a, b)| alr_term(a, b)),
    )
}

/// What decided a hypothesis's score.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Basis {
    /// Its exclusive lines.
    Exclusive,
    /// Shared lines attributed to it (see [`evidence`]).
    Shared,
    /// Not assessable: fewer than `min_lines` exclusive lines and attributable shared lines.
    None,
}

/// The evidence for one hypothesis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evidence {
    /// Eq 6 over its exclusive lines.
    pub exclusive: Alr,
    /// Eq 6 over all its shared lines (reported whether attributed or not).
    pub shared: Alr,
    /// Eq 6 over the shared lines attributed to it.
    pub attributed: Alr,
    /// The hypothesis's score, `None` when not assessable.
    pub score: Option<f64>,
    pub basis: Basis,
    /// Exclusive lines in its comb (present or not).
    pub comb_lines: usize,
}

impl Evidence {
    /// The lines the score rests on (0 when not assessable).
    pub fn score_lines(&self) -> usize {
        match self.basis {
            Basis::Exclusive => self.exclusive.lines,
            Basis::Shared => self.attributed.lines,
            Basis::None => 0,
        }
    }
}

/// Scores each hypothesis from its exclusive lines and its shared lines.
///
/// `shared[h]` holds, for each shared line of hypothesis h, its eq 6 term (`None` at the floor
/// in both spectra) and the other hypotheses that predict it (bit `Fault::index()`);
/// `comb_lines[h]` is the number of exclusive lines in h's comb (reported). A hypothesis G is
/// *cleared* when its exclusive ALR rests on at least `min_lines` lines above the floor and
/// stays under `clear_fraction` of its alarm level: its own lines were seen and did not change. A
/// shared line is
/// attributed to h only when every other hypothesis predicting it is cleared and h itself is
/// not (a cleared h is no more the fault than its rivals), since then only h explains a change
/// there. The score is the larger of the exclusive ALR and the ALR over the attributed shared
/// lines, each counted only when it rests on at least `min_lines` lines; a hypothesis with
/// neither is not assessable (no score), which is not a zero.
pub fn evidence(
    exclusive: &[Alr; 3],
    comb_lines: &[usize; 3],
    shared: &[Vec<(Option<f64>, u8)>; 3],
    thresholds: &Thresholds,
    alarms: &Alarms,
) -> [Evidence; 3] {
    let min = thresholds.min_lines.max(1);
    let cleared: [bool; 3] = std::array::from_fn(|g| {
        exclusive[g].lines >= min && exclusive[g].value < thresholds.clear_fraction * alarms.alr[g]
    });
    let cleared_mask = (0..3)
        .filter(|&g| cleared[g])
        .fold(0u8, |m, g| m | (1 << g));
    std::array::from_fn(|h| {
        let all = mean_of(shared[h].iter().filter_map(|t| t.0));
        let attributed = mean_of(
            shared[h]
                .iter()
                .filter(|t| !cleared[h] && t.1 & !cleared_mask == 0)
                .filter_map(|t| t.0),
        );
        let excl = (exclusive[h].lines >= min).then_some(exclusive[h].value);
        let attr = (attributed.lines >= min).then_some(attributed.value);
        let (score, basis) = match (excl, attr) {
            (Some(e), Some(a)) if a > e => (Some(a), Basis::Shared),
            (Some(e), _) => (Some(e), Basis::Exclusive),
            (None, Some(a)) => (Some(a), Basis::Shared),
            (None, None) => (None, Basis::None),
        };
        Evidence {
            exclusive: exclusive[h],
            shared: all,
            attributed,
            score,
            basis,
            comb_lines: comb_lines[h],
        }
    })
}

/// How well each hypothesis explains a record's change at every comb line (issue #16): the
/// change (eq 6) on the lines the hypothesis predicts, and on the lines it does not. Where
/// the lines coincide (every fault frequency a whole carrier order) the sets differ only on
/// the lines one hypothesis predicts and its rival does not, and that is what tells them apart.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    /// Eq 6 over the lines the hypothesis predicts.
    pub explained: Alr,
    /// Eq 6 over the comb lines it does not predict: the change it leaves unexplained.
    pub unexplained: Alr,
    /// The magnitude-pattern fit's residual ([`magnitude_fit`]): the share of the record's
    /// change the hypothesis's predicted sizes of change leave unexplained; `None` when no
    /// line changed.
    pub residual: Option<f64>,
}

/// The [`Fit`] of each hypothesis from every distinct comb line's eq 6 term (`None` at the
/// floor in both spectra) and the hypotheses predicting it (bit `Fault::index()`).
pub fn pattern_fit(lines: &[(Option<f64>, u8)]) -> [Fit; 3] {
    std::array::from_fn(|h| {
        let predicted = |m: u8| m & (1 << h) != 0;
        Fit {
            explained: mean_of(lines.iter().filter(|l| predicted(l.1)).filter_map(|l| l.0)),
            unexplained: mean_of(lines.iter().filter(|l| !predicted(l.1)).filter_map(|l| l.0)),
            residual: None,
        }
    })
}

/// One distinct comb line as the magnitude-pattern fit sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatternLine {
    /// The record's change against the baseline, as a signed amplitude
    /// `sgn(A² − B²)·√|A² − B²|` (a line at the floor counts 0); `None` at the floor in both.
    pub change: Option<f64>,
    /// The mesh harmonic the line belongs to: each harmonic gets its own scale, since the
    /// transfer path's gain per harmonic is not the model's.
    pub harmonic: u32,
    /// Per hypothesis, the change eqs 1-5 predict there, in the same signed amplitude.
    pub predicted: [f64; 3],
}

/// The signed amplitude of a power change, `sgn(p)·√|p|`: linear in a fault's depth where the
/// fault adds a line.
pub fn signed_amplitude(power_change: f64) -> f64 {
    power_change.signum() * power_change.abs().sqrt()
}

/// A record's line change in the fit's terms (see [`PatternLine::change`]).
pub fn observed_change(record: &LineMeasure, baseline: &LineMeasure) -> Option<f64> {
    if !record.present() && !baseline.present() {
        return None;
    }
    Some(signed_amplitude(
        record.magnitude.powi(2) - baseline.magnitude.powi(2),
    ))
}

/// The magnitude-pattern fit (issue #16): per hypothesis, the share of the record's change
/// across the comb lines that its predicted pattern leaves unexplained, after the best
/// non-negative scale per mesh harmonic (least squares). 0 is a perfect fit, 1 nothing
/// explained; `None` when no line changed. Where the lines coincide the hypotheses still
/// predict different sizes of change at each shared line, and this is what tells them apart.
pub fn magnitude_fit(lines: &[PatternLine]) -> [Option<f64>; 3] {
    let seen = || lines.iter().filter_map(|l| l.change.map(|c| (c, l)));
    let total: f64 = seen().map(|(c, _)| c * c).sum();
    let mut harmonics: Vec<u32> = lines.iter().map(|l| l.harmonic).collect();
    harmonics.sort_unstable();
    harmonics.dedup();
    std::array::from_fn(|h| {
        if !(total > 0.0) {
            return None;
        }
        let explained: f64 = harmonics
            .iter()
            .map(|&j| {
                let (xy, yy) = seen()
                    .filter(|(_, l)| l.harmonic == j)
                    .fold((0.0, 0.0), |(xy, yy), (c, l)| {
                        (xy + c * l.predicted[h], yy + l.predicted[h].powi(2))
                    });
                // The least-squares scale s = xy/yy removes xy²/yy of the squared change.
                if xy > 0.0 && yy > 0.0 {
                    xy * xy / yy
                } else {
                    0.0
                }
            })
            .sum();
        Some((1.0 - explained / total).clamp(0.0, 1.0))
    })
}

/// Location, severity and confidence from the evidence: among the assessable hypotheses whose
/// score reaches its alarm level (on at least that alarm's lines), the one with the largest
/// score; healthy when there is none. Confidence in [0, 1]: for a fault, `1 − runner-up/score`
/// (the runner-up among the other assessable hypotheses), times, when shared lines decided and
/// the exclusive lines alone would not have raised the alarm, how clearly the hypotheses
/// sharing them stayed unchanged (`1 − ALR/(clear_fraction·alarm)`, the least clear of them);
/// for healthy, `1 − largest score/alarm` over the scores and the exclusive ALRs of hypotheses
/// with at least `min_lines` comb lines (lines at the floor in both spectra speak for health
/// too), and 0 when there is no such evidence.
pub fn decide(
    ev: &[Evidence; 3],
    shared_with: &[u8; 3],
    thresholds: &Thresholds,
    alarms: &Alarms,
) -> (Location, Severity, f64) {
    let scored = || {
        ev.iter()
            .enumerate()
            .filter_map(|(i, e)| e.score.map(|s| (i, s)))
    };
    let alarmed = scored()
        .filter(|&(i, s)| s >= alarms.alr[i] && judged(&ev[i], alarms.alr_lines[i]))
        .max_by(|a, b| a.1.total_cmp(&b.1));
    let Some((fi, best)) = alarmed else {
        let min = thresholds.min_lines.max(1);
        let evidence = ev
            .iter()
            .enumerate()
            .filter(|(_, e)| e.score.is_some() || e.comb_lines >= min)
            .filter(|&(i, _)| alarms.alr[i] > 0.0)
            .map(|(i, e)| e.score.unwrap_or(e.exclusive.value) / alarms.alr[i])
            .reduce(f64::max);
        let c = evidence.map_or(0.0, |b| 1.0 - b);
        return (Location::Healthy, Severity::None, c.clamp(0.0, 1.0));
    };
    let runner = scored()
        .filter(|&(i, _)| i != fi)
        .map(|(_, s)| s)
        .fold(0.0, f64::max);
    let mut c = 1.0 - runner / best;
    let min = thresholds.min_lines.max(1);
    let exclusive_alone = ev[fi].exclusive.lines >= min && ev[fi].exclusive.value >= alarms.alr[fi];
    if ev[fi].basis == Basis::Shared && !exclusive_alone {
        let clear = (0..3)
            .filter(|g| shared_with[fi] & (1 << g) != 0)
            .filter(|&g| alarms.alr[g] > 0.0)
            .map(|g| 1.0 - ev[g].exclusive.value / (thresholds.clear_fraction * alarms.alr[g]))
            .fold(1.0, f64::min);
        c *= clear;
    }
    (
        Fault::ALL[fi].into(),
        grade(best, thresholds.grades(Fault::ALL[fi])),
        c.clamp(0.0, 1.0),
    )
}

/// The paper's grading of a score: `≤ moderate` incipient, `< severe` moderate, else severe.
pub fn grade(value: f64, grades: Grades) -> Severity {
    if value <= grades.moderate {
        Severity::Incipient
    } else if value < grades.severe {
        Severity::Moderate
    } else {
        Severity::Severe
    }
}

/// Levels of the envelope score (eq 6 over envelope lines, so the same units as the ALR).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnvelopeThresholds {
    /// Below this the envelope names no fault; default 0.5. Healthy synthetic records at
    /// 10 dB SNR against a six-record baseline stay under 0.25 (see the tests).
    pub alarm: f64,
    /// Above this an envelope-only decision is graded moderate; default 1.0.
    pub moderate: f64,
    /// At or above this, severe; default 2.0. Neither level is calibrated against stiffness
    /// loss as the paper's ALR thresholds are: they grade modulation depth on synthetic
    /// records (depth 0.2 moderate, 0.5 large), nothing more.
    pub severe: f64,
    /// A hypothesis's score counts only when it rests on at least this many lines; default 2.
    pub min_lines: usize,
}

impl Default for EnvelopeThresholds {
    fn default() -> Self {
        EnvelopeThresholds {
            alarm: 0.5,
            moderate: 1.0,
            severe: 2.0,
            min_lines: 2,
        }
    }
}

impl EnvelopeThresholds {
    /// Grade of an envelope score at or above the alarm level.
    pub fn severity(&self, score: f64) -> Severity {
        if score <= self.moderate {
            Severity::Incipient
        } else if score < self.severe {
            Severity::Moderate
        } else {
            Severity::Severe
        }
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
    /// A hypothesis's own lines count as unchanged (it is *cleared*, see [`evidence`]) when
    /// their ALR stays under this fraction of the alarm level; default 0.5, so a hypothesis
    /// that moved but not yet to the alarm cannot hand its shared lines to another.
    pub clear_fraction: f64,
    /// A hypothesis is located only when its ALR rests on at least this many lines; default 3.
    /// One or two lines barely clearing the floor are a noisy measurement, not a fault
    /// signature (a real fault moves dozens).
    pub min_lines: usize,
    /// Severity grades of a fault located at the ring, sun or planet, when that location has
    /// its own (`[thresholds.sun]` in TOML, written by `calibrate`); `moderate`/`severe` above
    /// otherwise. Each hypothesis's ALR is a mean over its own lines, so the same stiffness loss
    /// reads differently at each location (docs/study-paper.md): one pair of grades cannot
    /// serve all three.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ring: Option<Grades>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sun: Option<Grades>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub planet: Option<Grades>,
}

/// The severity grades of one location: ALR above `moderate` is moderate, from `severe` severe.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grades {
    pub moderate: f64,
    pub severe: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds {
            alarm: 0.2,
            moderate: 0.34,
            severe: 1.09,
            clear_fraction: 0.5,
            min_lines: 3,
            ring: None,
            sun: None,
            planet: None,
        }
    }
}

impl Thresholds {
    /// The fixed alarm levels for every hypothesis: this alarm and `envelope`'s.
    pub fn fixed_alarms(&self, envelope: &EnvelopeThresholds) -> Alarms {
        Alarms::fixed(
            self.alarm,
            self.min_lines,
            envelope.alarm,
            envelope.min_lines,
        )
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.clear_fraction > 0.0 && self.clear_fraction <= 1.0) {
            return Err(Error::parameter(
                "thresholds.clear_fraction",
                format!("{} is not in (0, 1]", self.clear_fraction),
            ));
        }
        let check = |name: &'static str, g: Grades| {
            // A saved baseline writes an infinite level as null and cannot be read back.
            if self.alarm >= 0.0
                && self.alarm <= g.moderate
                && g.moderate < g.severe
                && g.severe.is_finite()
            {
                Ok(())
            } else {
                Err(Error::parameter(
                    name,
                    format!(
                        "need 0 ≤ alarm ≤ moderate < severe, got {} / {} / {}",
                        self.alarm, g.moderate, g.severe
                    ),
                ))
            }
        };
        check(
            "thresholds",
            Grades {
                moderate: self.moderate,
                severe: self.severe,
            },
        )?;
        for f in Fault::ALL {
            let name = match f {
                Fault::Ring => "thresholds.ring",
                Fault::Sun => "thresholds.sun",
                Fault::Planet => "thresholds.planet",
            };
            if let Some(g) = self.own_grades(f) {
                check(name, g)?;
            }
        }
        Ok(())
    }

    /// The grades of a fault located at `f`: its own when it has them, else the common ones.
    pub fn grades(&self, f: Fault) -> Grades {
        self.own_grades(f).unwrap_or(Grades {
            moderate: self.moderate,
            severe: self.severe,
        })
    }

    /// `f`'s own grades, if it has them.
    pub fn own_grades(&self, f: Fault) -> Option<Grades> {
        match f {
            Fault::Ring => self.ring,
            Fault::Sun => self.sun,
            Fault::Planet => self.planet,
        }
    }

    /// Sets `f`'s own grades.
    pub fn set_grades(&mut self, f: Fault, g: Option<Grades>) {
        match f {
            Fault::Ring => self.ring = g,
            Fault::Sun => self.sun = g,
            Fault::Planet => self.planet = g,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Location {
    Healthy,
    Ring,
    Sun,
    Planet,
    /// A fault the geometry cannot place between two hypotheses: neither has an exclusive
    /// comb line and the change fits both (see [`place_among_shared`]).
    #[serde(rename = "ring or sun")]
    RingOrSun,
    #[serde(rename = "ring or planet")]
    RingOrPlanet,
    #[serde(rename = "sun or planet")]
    SunOrPlanet,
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
    /// The fault hypothesis, `None` for healthy and for a fault between two hypotheses.
    pub fn fault(self) -> Option<Fault> {
        match self {
            Location::Ring => Some(Fault::Ring),
            Location::Sun => Some(Fault::Sun),
            Location::Planet => Some(Fault::Planet),
            _ => None,
        }
    }

    /// A fault at `a` or `b` (the same hypothesis twice is that hypothesis).
    pub fn either(a: Fault, b: Fault) -> Location {
        match (a.min(b), a.max(b)) {
            (Fault::Ring, Fault::Sun) => Location::RingOrSun,
            (Fault::Ring, Fault::Planet) => Location::RingOrPlanet,
            (Fault::Sun, Fault::Planet) => Location::SunOrPlanet,
            (f, _) => f.into(),
        }
    }

    /// The hypotheses the location names (bit `Fault::index()`): none for healthy, two for
    /// a fault between two.
    pub fn candidates(self) -> u8 {
        match self {
            Location::Healthy => 0,
            Location::Ring => 1,
            Location::Sun => 2,
            Location::Planet => 4,
            Location::RingOrSun => 3,
            Location::RingOrPlanet => 5,
            Location::SunOrPlanet => 6,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Location::Healthy => "healthy",
            Location::Ring => "ring",
            Location::Sun => "sun",
            Location::Planet => "planet",
            Location::RingOrSun => "ring or sun",
            Location::RingOrPlanet => "ring or planet",
            Location::SunOrPlanet => "sun or planet",
        }
    }
}

/// Places a fault among hypotheses told apart only by shared lines (issue #16). When the
/// decision names F on one witness alone (not both) and F has no exclusive comb line, the
/// pattern fit speaks among the hypotheses with no exclusive line (`no_exclusive`, bit
/// `Fault::index()`): each leaves some change unexplained (on the lines it does not
/// predict). Those within `thresholds.alarm` of the least, whose own lines changed by their
/// alarm, fit the record: one is named; two are reported as "F or G", the honest answer where
/// the geometry cannot tell them apart; of three, the two that leave the least. A decision
/// both witnesses agree on, or on a hypothesis with exclusive lines, stands.
///
/// Hypotheses in `ruled_out` (bit `Fault::index()`, see [`ruled_out_by_envelope`]) are not
/// named, though the least is still taken over all.
pub fn place_among_shared(
    decision: &Decision,
    fit: &[Fit; 3],
    no_exclusive: u8,
    thresholds: &Thresholds,
    alarms: &Alarms,
    ruled_out: u8,
) -> Location {
    let Some(f) = decision.location.fault() else {
        return decision.location;
    };
    if decision.evidence == Witness::Both || no_exclusive & (1 << f.index()) == 0 {
        return decision.location;
    }
    if let Some(g) = explains_it_all(f, fit, no_exclusive) {
        return g.into();
    }
    let unexplained = |h: &Fault| fit[h.index()].unexplained.value;
    let shared: Vec<Fault> = Fault::ALL
        .into_iter()
        .filter(|h| no_exclusive & (1 << h.index()) != 0)
        .collect();
    let least = shared.iter().map(unexplained).fold(f64::INFINITY, f64::min);
    let mut fitting: Vec<Fault> = shared
        .into_iter()
        .filter(|h| ruled_out & (1 << h.index()) == 0)
        .filter(|h| unexplained(h) - least < thresholds.alarm)
        .filter(|h| fit[h.index()].explained.value >= alarms.alr[h.index()])
        .collect();
    fitting.sort_by(|a, b| unexplained(a).total_cmp(&unexplained(b)));
    match fitting[..] {
        [] => decision.location,
        [one] => one.into(),
        [a, b, ..] => Location::either(a, b),
    }
}

/// A hypothesis leaving at most this unexplained (eq 6 over the comb lines it does not
/// predict) explains all of the change: those lines stayed where the baseline has them.
pub const FIT_EXPLAINS_ALL: f64 = 0.05;

/// For [`place_among_shared`]: a hypothesis with exclusive comb lines that explains all of the
/// comb's change ([`FIT_EXPLAINS_ALL`]), at least as much of it as the named `f` explains,
/// where `f` (with no exclusive line) leaves more unexplained than it explains. The envelope
/// named `f` on orders the other's fault reaches: on the paper's rig and on 80/40/20 P3,
/// moderate planet faults (their ALR and envelope scores just under their alarms) lifted
/// the ring's or the sun's net envelope score past its alarm, while the fit read the planet
/// explaining 0.37-0.53 and leaving nothing, the ring and the sun explaining 0.29-0.52 and
/// leaving 0.39-0.55, and read "ring or sun". Of the sweeps' 2 728 records (seeds 7-16) only
/// those 4 change; of 1 872 held out (seeds 21-23), 3 more, rig planet faults alike.
fn explains_it_all(f: Fault, fit: &[Fit; 3], no_exclusive: u8) -> Option<Fault> {
    let named = &fit[f.index()];
    if named.unexplained.value <= named.explained.value {
        return None;
    }
    Fault::ALL.into_iter().find(|g| {
        let other = &fit[g.index()];
        no_exclusive & (1 << g.index()) == 0
            && other.explained.lines > 0
            && other.unexplained.value <= FIT_EXPLAINS_ALL
            && other.explained.value >= named.explained.value
    })
}

/// How many times its alarm the envelope's verdict must stand to rule others out
/// ([`ruled_out_by_envelope`]). The large ring faults of 72/36/18 P6 it separates stand 2 to
/// 3.5 times; a moderate planet fault of 80/40/20 P3 (its ALR just under the alarm) read the
/// ring's orders at 1.16 times, and ruling the sun out named it ring, not "ring or sun".
pub const ENVELOPE_RULES_OUT: f64 = 1.5;

/// The hypotheses the envelope rules out beside the fault it named (bits `Fault::index()`),
/// for [`place_among_shared`]. A hypothesis with no envelope order of its own is scored on its
/// shared orders less the named one's own orders ([`crate::method::envelope`], step 4; bit in
/// `net_of_partners`): when that score, on at least `min_lines` orders, stays under its
/// alarm while the named fault has orders of its own, the named fault's own orders moved as
/// much as the shared ones, which a fault of the other does not do. On 72/36/18 P6 a large ring
/// fault read envelope ring 2.3 times its
/// alarm and sun 0; the comb's shared lines alone (sun leaving nothing unexplained, the ring
/// 0.27) named it sun. A low score on a hypothesis's own orders rules nothing out: on
/// 80/40/20 P3 ring faults that modulate mostly at the sun's (shared) orders read ring 0.2
/// and sun 0.8.
pub fn ruled_out_by_envelope(
    decision: &Decision,
    envelope: &[Alr; 3],
    net_of_partners: u8,
    alarms: &Alarms,
    min_lines: usize,
) -> u8 {
    let Some(f) = decision.location.fault() else {
        return 0;
    };
    // Only a fault named on orders of its own tells: one scored net of its partners is
    // itself a difference of the same orders.
    if decision.evidence != Witness::Envelope
        || net_of_partners & (1 << f.index()) != 0
        || decision.margin < ENVELOPE_RULES_OUT
    {
        return 0;
    }
    Fault::ALL
        .iter()
        .filter(|h| **h != f && net_of_partners & (1 << h.index()) != 0)
        .filter(|h| {
            let e = envelope[h.index()];
            e.lines >= min_lines && e.value < alarms.envelope[h.index()]
        })
        .fold(0, |m, h| m | (1 << h.index()))
}

/// A residual at most this is a good fit: the hypothesis explains most of the change.
pub const FIT_GOOD: f64 = 0.25;
/// Between two, one is named when its residual is at most this share of the other's.
pub const FIT_PAIR_SEPARATION: f64 = 0.4;
/// A hypothesis the fit explains this well (residual at most) may replace a single name...
/// On 72/36/18 P6 (held-out seed 23) two ring faults the shared lines' change named sun fitted
/// ring 0.115 and 0.138 against sun 0.56-0.69; a planet fault both witnesses named fitted sun
/// 0.17 (seed 34), which must not replace it.
pub const FIT_OVERRIDE: f64 = 0.15;
/// ...when its residual is at most this share of the named one's (and half the third's).
pub const FIT_OVERRIDE_SEPARATION: f64 = 0.25;
/// A named hypothesis fitting worst, with both others fitting well and this far better,
/// gives way to the two of them, between two.
pub const FIT_OUT_SEPARATION: f64 = 0.5;

/// The magnitude-pattern fit's word on a fault's location (issue #16), after the witnesses
/// and [`place_among_shared`]; `residuals` from [`magnitude_fit`]. Healthy stays healthy (the
/// fit locates, it does not detect), and without a residual for every hypothesis the
/// location stands. Otherwise, with the hypotheses ordered by residual:
///
/// - between two, the one that fits best is named when it fits well ([`FIT_GOOD`]) and its
///   residual is at most [`FIT_PAIR_SEPARATION`] of the other's (the shared lines' sizes of
///   change tell them apart where their frequencies do not), and of the third's where the
///   third has no exclusive comb line (bit in `no_exclusive`); a third with none that fits
///   well but not that far worse takes the other's place beside it. On 80/40/20 P3 a large
///   ring fault read "sun or planet" from the envelope, whose ring orders move in healthy
///   records too; the fit read sun 0.05, ring 0.09 and planet 0.30, and named sun;
/// - a single name the fit explains best stands;
/// - a hypothesis explained almost entirely ([`FIT_OVERRIDE`]), far better than the named one
///   ([`FIT_OVERRIDE_SEPARATION`]) and than the third ([`FIT_OUT_SEPARATION`]) is named
///   instead: the witnesses' scores were lifted by another fault's lines;
/// - a name that fits worst, where both others fit well and far better
///   ([`FIT_OUT_SEPARATION`]), gives way to those two, between two: a wrong name is worse than
///   an honest "ring or sun".
pub fn place_by_magnitude_fit(
    location: Location,
    residuals: &[Option<f64>; 3],
    no_exclusive: u8,
) -> Location {
    let Some(r) = residuals.iter().copied().collect::<Option<Vec<f64>>>() else {
        return location;
    };
    let named: Vec<usize> = Fault::ALL
        .iter()
        .map(|f| f.index())
        .filter(|&i| location.candidates() & (1 << i) != 0)
        .collect();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| r[a].total_cmp(&r[b]));
    let [b1, b2, b3] = order;
    match named[..] {
        [a, b] => {
            let other = if b1 == a { b } else { a };
            if (b1 == a || b1 == b) && r[b1] <= FIT_GOOD && r[b1] <= FIT_PAIR_SEPARATION * r[other]
            {
                let third = 3 - a - b;
                let unseparated = no_exclusive & (1 << third) != 0
                    && r[third] <= FIT_GOOD
                    && r[b1] > FIT_PAIR_SEPARATION * r[third];
                if unseparated {
                    Location::either(Fault::ALL[b1], Fault::ALL[third])
                } else {
                    Fault::ALL[b1].into()
                }
            } else {
                location
            }
        }
        [f] if f != b1 => {
            let third = if b2 == f { b3 } else { b2 };
            if r[b1] <= FIT_OVERRIDE
                && r[b1] <= FIT_OVERRIDE_SEPARATION * r[f]
                && r[b1] <= FIT_OUT_SEPARATION * r[third]
            {
                Fault::ALL[b1].into()
            } else if f == b3 && r[b2] <= FIT_GOOD && r[b2] <= FIT_OUT_SEPARATION * r[f] {
                Location::either(Fault::ALL[b1], Fault::ALL[b2])
            } else {
                location
            }
        }
        _ => location,
    }
}

/// An unjudged hypothesis sets a name beside it when its exclusive lines changed at least
/// this many times the named one's score: a change of the same size on a line or two is
/// what a real fault of the named hypothesis spills there (measured on the geometry sweep).
pub const UNJUDGED_MARGIN: f64 = 1.5;

/// Whether a hypothesis's score could raise its alarm: it rests on at least the alarm's lines
/// (twice the usual minimum where the healthy records never assessed it).
pub fn judged(ev: &Evidence, alarm_lines: usize) -> bool {
    ev.score.is_some() && ev.score_lines() >= alarm_lines
}

/// A single name set beside a hypothesis the alarms could not judge (issue #16). Where the
/// chosen harmonics leave a hypothesis G only a line or two above the floor (the sun of a
/// 5-planet box whose lattice harmonics lie above fs/2), its fault moves those few lines and
/// spills onto the lines of the others, which then carry the alarm. A named F stands when
/// its magnitude pattern fits ([`FIT_GOOD`]) or no unjudged G changed [`UNJUDGED_MARGIN`]
/// times F's score or more; otherwise the record is reported as "F or G", with G the
/// unjudged hypothesis whose exclusive lines changed most (by at least its alarm), when they
/// also outweigh F's score as evidence (value·√lines: a mean over n lines wanders as 1/√n, so 89
/// lines at 0.9 say
/// more than 2 at 2.2): its few lines then say more than F's score does, and a wrong name
/// is worse than an honest pair. Where the envelope named F (alone or with the ALR) and the
/// ALR side sets nothing beside it, the envelope's own scores are read the same way (the sun
/// of 72/36/18 P6 moves its few envelope orders by 1.9 while the planet's named 0.7).
pub fn place_beside_unjudged(
    decision: &Decision,
    ev: &[Evidence; 3],
    envelope: &[Alr; 3],
    envelope_min_lines: usize,
    residuals: &[Option<f64>; 3],
    alarms: &Alarms,
) -> Location {
    let location = decision.location;
    // `fault()` is None for a pair.
    let Some(f) = location.fault() else {
        return location;
    };
    let fi = f.index();
    if residuals[fi].is_some_and(|r| r <= FIT_GOOD) {
        return location;
    }
    // The ALR side: the named score against the others' exclusive lines.
    let mut alr = WitnessView {
        value: ev.map(|e| e.exclusive.value),
        lines: ev.map(|e| e.exclusive.lines),
        judged: std::array::from_fn(|i| judged(&ev[i], alarms.alr_lines[i])),
        alarm: alarms.alr,
    };
    alr.value[fi] = ev[fi].score.unwrap_or(ev[fi].exclusive.value);
    if ev[fi].score_lines() > 0 {
        alr.lines[fi] = ev[fi].score_lines();
    }
    let mut beside = alr.beside(f);
    // The envelope side, where the envelope named the fault.
    if beside.is_none() && matches!(decision.evidence, Witness::Envelope | Witness::Both) {
        let env = WitnessView {
            value: envelope.map(|a| a.value),
            lines: envelope.map(|a| a.lines),
            judged: std::array::from_fn(|i| {
                alarms.envelope_judged(i, envelope[i].lines, envelope_min_lines)
            }),
            alarm: alarms.envelope,
        };
        beside = env.beside(f);
    }
    beside.map_or(location, |g| Location::either(f, g))
}

/// How many times its alarm each witness must read, on a hypothesis neither could judge, for
/// [`name_corroborated`] to name it.
pub const CORROBORATED: f64 = 3.0;

/// A fault both witnesses see on a hypothesis neither can judge (issue #16). Where the chosen
/// harmonics leave a hypothesis only a line or two (82/30/26 P4 when the choice keeps only
/// the 2nd harmonic: its odd harmonics' mesh lines cancel among the 4 planets and read under
/// 20 dB), its fault moves those lines and its few envelope orders by ten times their alarms,
/// yet each witness alone rests on too few lines to alarm, and the record read healthy. A
/// healthy verdict is replaced by hypothesis G when G's exclusive ALR and its envelope score
/// each stand at least [`CORROBORATED`] times their alarms, on at least one line each, G is
/// the only such hypothesis, and no hypothesis raised an alarm. Graded by G's exclusive ALR,
/// as the ALR grades; evidence `both`.
pub fn name_corroborated(
    decision: &Decision,
    ev: &[Evidence; 3],
    envelope: &[Alr; 3],
    alarms: &Alarms,
    thresholds: &Thresholds,
) -> Decision {
    if decision.location != Location::Healthy {
        return *decision;
    }
    let seen: Vec<usize> = (0..3)
        .filter(|&i| {
            let e = &ev[i].exclusive;
            e.lines >= 1
                && e.value >= CORROBORATED * alarms.alr[i]
                && envelope[i].lines >= 1
                && envelope[i].value >= CORROBORATED * alarms.envelope[i]
        })
        .collect();
    let [g] = seen[..] else {
        return *decision;
    };
    let f = Fault::ALL[g];
    let value = ev[g].exclusive.value;
    Decision {
        location: f.into(),
        severity: grade(value, thresholds.grades(f)),
        evidence: Witness::Both,
        agree: true,
        margin: (value / alarms.alr[g].max(1e-12))
            .min(envelope[g].value / alarms.envelope[g].max(1e-12)),
    }
}

/// An ALR verdict under this many times its alarm is held to [`doubt_thin_alarm`].
pub const THIN_ALARM_MARGIN: f64 = 1.5;
/// ...when its score rests on at most this many times the lines the healthy records' scores
/// rested on.
pub const THIN_ALARM_LINES: usize = 2;

/// A fault the ALR alone names, barely, on no more lines than healthy records keep, that
/// nothing else supports (issue #16). A learnt alarm comes from a few baseline records, and a
/// healthy record under test sometimes reads past it: on the paper's rig (seed 15) a healthy
/// record read the planet's 9 exclusive lines at 1.13 times the alarm learnt from 3 records,
/// and on 68/22/23 P5 (seed 13) one read 3 lines at 1.38 times. A real fault lifts many
/// lines above the floor (a planet fault of the rig 60-100, where healthy records keep 6-15),
/// moves its envelope orders, or moves its lines in the pattern eqs 1-5 predict. A verdict
/// of the ALR alone on hypothesis F is read healthy when it stands under
/// [`THIN_ALARM_MARGIN`] times F's learnt alarm, F's score rests on at most
/// [`THIN_ALARM_LINES`] times the lines the healthy records' scores of F rested on (where the
/// healthy records never assessed F, its alarm is the floor, itself a guess, and any count
/// will do: on 68/22/23 P5, seed 32, five healthy records read the ring's 7 shared lines at
/// 1.02-1.42 times that floor), and nothing else in the record speaks of a fault: every
/// envelope score stays under its alarm and no hypothesis's magnitude fit is good
/// ([`FIT_GOOD`]). (A large ring fault of the rig read planet at 1.25
/// times on 13 lines, but the ring's pattern fitted at 0.04 and the sun's envelope stood at
/// 6.7 times: the fit then names the ring.) The margin is kept, so the report shows how far
/// past its alarm the score stood.
pub fn doubt_thin_alarm(
    decision: &Decision,
    ev: &[Evidence; 3],
    envelope: &[Alr; 3],
    residuals: &[Option<f64>; 3],
    alarms: &Alarms,
) -> Decision {
    // `fault()` is None for a pair.
    let Some(f) = decision.location.fault() else {
        return *decision;
    };
    let i = f.index();
    let healthy = alarms.alr_healthy_lines[i];
    // Lines count against the healthy records' where they assessed F; where they never did,
    // F's alarm is the floor, itself a guess.
    let few_lines = healthy == 0 || ev[i].score_lines() <= THIN_ALARM_LINES * healthy;
    let thin = decision.evidence == Witness::Alr
        && alarms.alr_source == crate::method::alarm::AlarmSource::Baseline
        && decision.margin < THIN_ALARM_MARGIN
        && few_lines
        && (0..3).all(|h| envelope[h].value < alarms.envelope[h])
        && residuals.iter().all(|r| r.is_none_or(|r| r > FIT_GOOD));
    if !thin {
        return *decision;
    }
    Decision {
        location: Location::Healthy,
        severity: Severity::None,
        evidence: Witness::None,
        ..*decision
    }
}

/// An envelope verdict on F that F's own comb lines deny, moved to the fault whose window
/// cross-terms reach F's envelope orders (issue #16). The envelope reads a fault's modulation
/// orders, and a sun fault's cross-terms (`l·(1 + Na/Ns) + P·j`) land on other hypotheses'
/// orders too (`EnvelopePlan::reached_by`). On 84/21/31 P3 (held-out seed 34) two moderate sun
/// faults read the ring's envelope orders at 1.9 times their alarm and were named ring, while
/// the ring's own exclusive comb lines, seen on 3 lines, stood at 0.01-0.09 of their alarm
/// and the sun's at 0.80-0.86 of its. When the envelope alone names F, the ALR side cleared F
/// (at least `min_lines` exclusive lines under `clear_fraction` of its alarm), and a
/// hypothesis G reaching F's orders has its own exclusive lines moved (at least
/// `clear_fraction` of its alarm), G is named, graded by its ALR; of several such G, the one
/// furthest towards its alarm. The margin stays the envelope's. Over the 7 056 sweep and
/// held-out records, the true faults the envelope names alone whose own lines were seen stand
/// at 0.66 of their alarm and more.
pub fn name_the_reaching_fault(
    decision: &Decision,
    ev: &[Evidence; 3],
    reached_by: &[u8; 3],
    thresholds: &Thresholds,
    alarms: &Alarms,
) -> Decision {
    let Some(f) = decision.location.fault() else {
        return *decision;
    };
    if decision.evidence != Witness::Envelope {
        return *decision;
    }
    let min = thresholds.min_lines.max(1);
    let share = |g: usize| ev[g].exclusive.value / (thresholds.clear_fraction * alarms.alr[g]);
    let seen = |g: usize| ev[g].exclusive.lines >= min && alarms.alr[g] > 0.0;
    if !(seen(f.index()) && share(f.index()) < 1.0) {
        return *decision;
    }
    let reaching = (0..3)
        .filter(|&g| g != f.index() && reached_by[f.index()] & (1 << g) != 0)
        .filter(|&g| seen(g) && share(g) >= 1.0)
        .max_by(|&a, &b| share(a).total_cmp(&share(b)));
    let Some(g) = reaching else {
        return *decision;
    };
    let g = Fault::ALL[g];
    Decision {
        location: g.into(),
        severity: grade(ev[g.index()].exclusive.value, thresholds.grades(g)),
        ..*decision
    }
}

/// A record [`name_many_lines_raised`] reads as faulty has its hypothesis's score rest on more
/// than this many times the lines the healthy records' scores rested on.
pub const MANY_LINES: usize = 2;

/// A fault that lifts many of its lines a little (issue #16). Eq 6 is a mean: a moderate
/// planet fault of the paper's rig lifts 48-73 exclusive lines just over the floor, where
/// healthy records keep 12-16, and each adds little, so the mean (0.36-0.47) stays under the
/// alarm (0.57-0.68) even after it shrinks with the lines ([`Alarms::for_lines`]). The sum
/// (the ALR times its lines) grows with every line the fault lifts. A record read healthy is
/// read as a fault of F when F's score rests on its exclusive lines, on more than
/// [`MANY_LINES`] times the lines the healthy records' scores of F rested on, and its total
/// reaches the total's learnt alarm ([`Alarms::alr_total`]); of several, the one furthest
/// past. Over 4 224 healthy sweep records, none whose score rested on twice the healthy
/// lines reached half its total's alarm, and none past the total's alarm rested on more
/// than 1.2 times the healthy lines. Learnt alarms only; graded by its ALR, the margin is
/// the total over its alarm.
pub fn name_many_lines_raised(
    decision: &Decision,
    ev: &[Evidence; 3],
    alarms: &Alarms,
    thresholds: &Thresholds,
) -> Decision {
    if decision.location != Location::Healthy
        || alarms.alr_source != crate::method::alarm::AlarmSource::Baseline
    {
        return *decision;
    }
    let past = |i: usize| -> Option<f64> {
        let (e, healthy, alarm) = (&ev[i], alarms.alr_healthy_lines[i], alarms.alr_total[i]);
        let lines = e.exclusive.lines;
        let total = e.exclusive.value * lines as f64;
        (e.basis == Basis::Exclusive
            && healthy > 0
            && alarm > 0.0
            && lines > MANY_LINES * healthy
            && total >= alarm)
            .then_some(total / alarm)
    };
    let best = (0..3)
        .filter_map(|i| past(i).map(|m| (i, m)))
        .max_by(|a, b| a.1.total_cmp(&b.1));
    let Some((i, margin)) = best else {
        return *decision;
    };
    let f = Fault::ALL[i];
    Decision {
        location: f.into(),
        severity: grade(ev[i].exclusive.value, thresholds.grades(f)),
        evidence: Witness::Alr,
        margin,
        ..*decision
    }
}

/// How many times its alarm an envelope score must read, on a hypothesis the healthy
/// records never assessed, for [`name_strong_silent`] to name it on the usual minimum of
/// orders: healthy records' scores on 1-3 such orders reach 2.2 times over 2 728 sweep
/// records, a fault's 5-12.
pub const SILENT_STRONG: f64 = 3.0;

/// A fault the envelope sees, strongly, on a hypothesis the healthy records never assessed
/// (issue #16). Such a hypothesis's alarm is the floor on twice the usual minimum of orders
/// (`[alarms] silent_lines_factor`): a handful of orders barely over the floor is what noise
/// gives. On 72/36/18 P6 (no hypothesis has an exclusive comb line) a moderate sun fault moves
/// the sun's 3 envelope orders to 5 times that floor and nothing else alarms, so it read
/// healthy. A healthy verdict is replaced by hypothesis G when G's envelope score stands at
/// least [`SILENT_STRONG`] times its alarm on at least the witness's `min_lines` orders (but
/// fewer than its alarm needs), G was never assessed by the healthy records, and G is the
/// only such hypothesis. Graded by the envelope's levels; evidence `envelope`.
pub fn name_strong_silent(
    decision: &Decision,
    envelope: &[Alr; 3],
    envelope_levels: &EnvelopeThresholds,
    alarms: &Alarms,
) -> Decision {
    if decision.location != Location::Healthy
        || alarms.envelope_source != crate::method::alarm::AlarmSource::Baseline
    {
        return *decision;
    }
    let min = envelope_levels.min_lines.max(1);
    // Unjudged on the witness's minimum of orders: only an alarm learnt for a hypothesis the
    // healthy records never assessed asks for more (`silent_lines_factor`).
    let strong: Vec<usize> = (0..3)
        .filter(|&i| {
            !alarms.envelope_judged(i, envelope[i].lines, min)
                && envelope[i].lines >= min
                && envelope[i].value >= SILENT_STRONG * alarms.envelope[i]
        })
        .collect();
    let [g] = strong[..] else {
        return *decision;
    };
    let value = envelope[g].value;
    Decision {
        location: Fault::ALL[g].into(),
        severity: envelope_levels.severity(value),
        evidence: Witness::Envelope,
        agree: true,
        margin: value / alarms.envelope[g].max(1e-12),
    }
}

/// One witness's view of the hypotheses for [`place_beside_unjudged`].
struct WitnessView {
    value: [f64; 3],
    lines: [usize; 3],
    /// Whether the value could raise its alarm (it rests on enough lines).
    judged: [bool; 3],
    alarm: [f64; 3],
}

impl WitnessView {
    /// The unjudged hypothesis, other than `f`, whose lines moved most, when they moved by its
    /// alarm, by [`UNJUDGED_MARGIN`] times `f`'s value and by more as evidence.
    fn beside(&self, f: Fault) -> Option<Fault> {
        // A mean over n lines wanders as 1/√n: value·√n weighs a score by what it rests on.
        let weight = |i: usize| self.value[i] * (self.lines[i] as f64).sqrt();
        let fi = f.index();
        Fault::ALL
            .into_iter()
            .map(|g| g.index())
            .filter(|&i| i != fi)
            .filter(|&i| {
                !self.judged[i]
                    && self.lines[i] >= 1
                    && self.value[i] >= self.alarm[i]
                    && self.value[i] >= UNJUDGED_MARGIN * self.value[fi]
                    && weight(i) >= weight(fi)
            })
            .max_by(|&a, &b| self.value[a].total_cmp(&self.value[b]))
            .map(|i| Fault::ALL[i])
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
/// healthy below the alarm level; graded by the thresholds (`0 < ALR ≤ moderate` incipient,
/// `< severe` moderate, else severe).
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
    (
        Fault::ALL[fi].into(),
        grade(best.value, thresholds.grades(Fault::ALL[fi])),
    )
}

/// Which witness decided a record's location.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Witness {
    /// Neither witness raised an alarm.
    None,
    Alr,
    Envelope,
    /// Both name the same hypothesis.
    Both,
}

impl Witness {
    pub fn name(self) -> &'static str {
        match self {
            Witness::None => "none",
            Witness::Alr => "alr",
            Witness::Envelope => "envelope",
            Witness::Both => "both",
        }
    }
}

/// The combined verdict of the ALR and the envelope witness.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    pub location: Location,
    pub severity: Severity,
    pub evidence: Witness,
    /// False when a witness that could speak on the other's verdict contradicts it.
    pub agree: bool,
    /// How far past its alarm the deciding score is, as score / alarm (≥ 1 for a fault); for
    /// a healthy record the largest score / alarm over both witnesses (< 1, but an envelope
    /// score held to [`ENVELOPE_FEW_ORDERS`] or [`ENVELOPE_CONTESTED`] may stand under those).
    pub margin: f64,
}

/// Two envelope scores past their alarms whose values differ by at most this share of the
/// larger are a tie: the envelope names both, between two, and the ALR or the pattern fit may
/// then pick one. On 80/40/20 P3 a large sun fault read sun 1.12 and planet 1.13.
pub const ENVELOPE_TIE: f64 = 0.05;

/// How many times its alarm an envelope score must stand to name a fault alone (the ALR side
/// healthy) when it rests on no more orders than the witness's minimum (issue #16). A mean
/// over two orders swings far more than the few healthy records an alarm is learnt from
/// show: healthy records of the paper's rig read the planet's two envelope orders at up to
/// 1.8 times the alarm learnt from 3 baseline records, and 82/30/26's ring orders at 1.2
/// times the floor alarm, while the faults named so over the sweeps (seeds 7-16) stand 2.3
/// times and more.
pub const ENVELOPE_FEW_ORDERS: f64 = 2.0;

/// How many times its alarm an envelope score must stand to name a fault alone that the ALR
/// could assess and found under its alarm (issue #16), on more orders than the minimum and
/// one; on those few it needs [`ENVELOPE_FEW_ORDERS`]. Over the sweeps (seeds 7-16) such
/// verdicts on faults stand 1.4 times and more (4 times and more on 3 orders); 100 healthy
/// records of the paper's rig (seed 13) read the planet's 3 orders at up to 1.9 times, their
/// planet ALR on 7-11 lines at under 0.6 of its alarm.
pub const ENVELOPE_CONTESTED: f64 = 1.25;

/// Combines the two witnesses (issue #7). The ALR side names a hypothesis by [`decide`] (its
/// exclusive and attributed shared lines, `alr_scores` being each hypothesis's score, `None`
/// when not assessable, resting on `alr_lines` lines); the envelope names the largest score among
/// hypotheses that reach
/// their envelope alarm on at least that alarm's lines (and `envelope.min_lines`), or two
/// when the next is within [`ENVELOPE_TIE`] of it. Then:
///
/// - neither alarms: healthy (evidence `none`);
/// - both name the same hypothesis, or the ALR one of the envelope's tied two: the ALR's,
///   graded by the ALR (evidence `both`);
/// - only one alarms: its hypothesis (evidence `alr` or `envelope`), the envelope alone on
///   no more than `envelope.min_lines` orders only at [`ENVELOPE_FEW_ORDERS`] times its
///   alarm, and on a hypothesis the ALR assessed and found quiet only at
///   [`ENVELOPE_CONTESTED`] times (at [`ENVELOPE_FEW_ORDERS`] on one order more than the
///   minimum) (else healthy); they disagree when the
///   silent witness could assess that hypothesis (an ALR score, or the envelope on at least
///   `envelope.min_lines` lines) and found it below its alarm. A hypothesis the ALR cannot
///   assess (the sun of Na=84/Ns=21/P=3, all lines shared) leaves the envelope to decide
///   alone, without disagreement;
/// - they name different hypotheses: the stronger relative to its own alarm level decides,
///   and they disagree; except when the envelope's hypothesis is in `explained_by_alr` (bit
///   `Fault::index()`): the ALR's hypothesis, named on its exclusive lines, modulates that
///   hypothesis's envelope orders too (a sun fault's window cross-terms on the ring's orders),
///   so the ALR decides and the envelope's rise is accounted for (they agree).
///
/// Severity is the ALR's (the paper's thresholds) whenever the ALR's hypothesis is the one
/// named; an envelope-only verdict is graded by the envelope's own levels. With no envelope
/// lines (witness off, or nothing above its floor) the ALR side's verdict stands.
pub fn combine_witnesses(
    alr_side: (Location, Severity),
    alr_scores: &[Option<f64>; 3],
    alr_lines: &[usize; 3],
    envelope: &[Alr; 3],
    envelope_levels: &EnvelopeThresholds,
    alarms: &Alarms,
    explained_by_alr: u8,
) -> Decision {
    let (alr_location, alr_severity) = alr_side;
    let ratio = |v: f64, alarm: f64| v / alarm.max(1e-12);
    let alr_strength = alr_location.fault().map_or(0.0, |f| {
        ratio(alr_scores[f.index()].unwrap_or(0.0), alarms.alr_of(f))
    });
    let env_min = envelope_levels.min_lines.max(1);
    let env_alarmed: Vec<(usize, &Alr)> = envelope
        .iter()
        .enumerate()
        .filter(|&(i, a)| {
            alarms.envelope_judged(i, a.lines, env_min) && a.value >= alarms.envelope[i]
        })
        .collect();
    let env_best = env_alarmed
        .iter()
        .copied()
        .max_by(|a, b| a.1.value.total_cmp(&b.1.value));
    // A runner-up within ENVELOPE_TIE of the best: the envelope cannot tell the two apart.
    let env_tied = env_best.and_then(|(i, best)| {
        env_alarmed
            .iter()
            .filter(|&&(j, a)| j != i && a.value >= (1.0 - ENVELOPE_TIE) * best.value)
            .max_by(|a, b| a.1.value.total_cmp(&b.1.value))
            .map(|&(j, _)| j)
    });
    let (env_location, env_value, env_strength) = match (env_best, env_tied) {
        (Some((i, a)), tied) => (
            tied.map_or(Location::from(Fault::ALL[i]), |j| {
                Location::either(Fault::ALL[i], Fault::ALL[j])
            }),
            a.value,
            ratio(a.value, alarms.envelope[i]),
        ),
        (None, _) => (Location::Healthy, 0.0, 0.0),
    };
    let by_alr = |agree| Decision {
        location: alr_location,
        severity: alr_severity,
        evidence: Witness::Alr,
        agree,
        margin: alr_strength,
    };
    let by_envelope = |agree| Decision {
        location: env_location,
        severity: envelope_levels.severity(env_value),
        evidence: Witness::Envelope,
        agree,
        margin: env_strength,
    };
    // The envelope alone on its fewest orders, or against the ALR's assessment, short of the
    // margin it then needs.
    let weak_alone = env_best.is_some_and(|(i, a)| {
        // The ALR assessed the hypothesis and found it under its alarm.
        let contested = env_tied.is_none() && alr_scores[i].is_some_and(|s| s < alarms.alr[i]);
        // Against a quiet ALR, one order more than the minimum is still few.
        let few = a.lines <= env_min + usize::from(contested);
        let needed = if few {
            ENVELOPE_FEW_ORDERS
        } else if contested {
            ENVELOPE_CONTESTED
        } else {
            1.0
        };
        ratio(a.value, alarms.envelope[i]) < needed
    });
    match (alr_location, env_location) {
        (Location::Healthy, e) if e == Location::Healthy || weak_alone => {
            // Only scores that could have raised their alarm (enough lines) count.
            let alr_ratios = (0..3)
                .filter(|&i| alr_lines[i] >= alarms.alr_lines[i])
                .filter_map(|i| alr_scores[i].map(|s| ratio(s, alarms.alr[i])));
            let env_ratios = (0..3)
                .filter(|&i| alarms.envelope_judged(i, envelope[i].lines, env_min))
                .map(|i| ratio(envelope[i].value, alarms.envelope[i]));
            Decision {
                location: Location::Healthy,
                severity: Severity::None,
                evidence: Witness::None,
                agree: true,
                margin: alr_ratios.chain(env_ratios).fold(0.0, f64::max),
            }
        }
        // The same hypothesis, or the ALR names one of the envelope's tied two.
        (a, e)
            if a == e
                || (e.fault().is_none()
                    && a.fault()
                        .is_some_and(|f| e.candidates() & (1 << f.index()) != 0)) =>
        {
            Decision {
                evidence: Witness::Both,
                margin: alr_strength.max(env_strength),
                ..by_alr(true)
            }
        }
        (a, Location::Healthy) => by_alr(
            a.fault()
                .is_none_or(|f| envelope[f.index()].lines < env_min),
        ),
        (Location::Healthy, e) => {
            by_envelope(e.fault().is_none_or(|f| alr_scores[f.index()].is_none()))
        }
        (_, e)
            if e.fault()
                .is_some_and(|f| explained_by_alr & (1 << f.index()) != 0) =>
        {
            by_alr(true)
        }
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

    /// Pattern fits of the three hypotheses: what each explains and leaves, on `lines` each.
    fn fits(explained: [f64; 3], unexplained: [f64; 3], lines: usize) -> [Fit; 3] {
        std::array::from_fn(|i| Fit {
            explained: Alr {
                value: explained[i],
                lines,
            },
            unexplained: Alr {
                value: unexplained[i],
                lines,
            },
            residual: None,
        })
    }

    fn fixed(t: &Thresholds) -> Alarms {
        t.fixed_alarms(&EnvelopeThresholds::default())
    }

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

    /// A location with its own grades is graded by them, the others by the common ones; the
    /// location itself (largest ALR over the alarm) does not depend on the grades.
    #[test]
    fn a_location_with_its_own_grades_is_graded_by_them() {
        let t = Thresholds {
            planet: Some(Grades {
                moderate: 0.25,
                severe: 0.5,
            }),
            ..Thresholds::default()
        };
        let a = |v: [f64; 3]| v.map(|value| Alr { value, lines: 5 });
        assert_eq!(
            locate(&a([0.0, 0.0, 0.6]), &t),
            (Location::Planet, Severity::Severe)
        );
        assert_eq!(
            locate(&a([0.0, 0.0, 0.3]), &t),
            (Location::Planet, Severity::Moderate)
        );
        assert_eq!(
            locate(&a([0.0, 0.6, 0.0]), &t),
            (Location::Sun, Severity::Moderate),
            "the sun keeps the common grades"
        );
        assert_eq!(t.grades(Fault::Ring).severe, 1.09);
        t.validate().unwrap();
        let mut bad = t;
        bad.set_grades(
            Fault::Sun,
            Some(Grades {
                moderate: 0.1,
                severe: 0.5,
            }),
        );
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("thresholds.sun"), "{e}");
    }

    #[test]
    fn infinite_grades_are_refused() {
        let t = Thresholds {
            severe: f64::INFINITY,
            ..Thresholds::default()
        };
        assert!(t.validate().is_err());
        let mut t = Thresholds::default();
        t.set_grades(
            Fault::Ring,
            Some(Grades {
                moderate: 0.5,
                severe: f64::INFINITY,
            }),
        );
        let e = t.validate().unwrap_err().to_string();
        assert!(e.contains("thresholds.ring"), "{e}");
    }

    #[test]
    fn shared_lines_go_to_the_hypothesis_whose_rivals_did_not_change() {
        let t = Thresholds::default();
        let ring = 1u8 << Fault::Ring.index();
        let big = |n: usize, mask: u8| vec![(Some(0.8), mask); n];
        // Sun fault on the 84/21/31/3 pattern: no sun exclusive line, its shared lines (shared
        // with ring) changed, the ring's exclusive lines did not.
        let excl = [
            Alr {
                value: 0.05,
                lines: 10,
            },
            Alr {
                value: 0.0,
                lines: 0,
            },
            Alr {
                value: 0.04,
                lines: 20,
            },
        ];
        let shared = [big(6, 1 << Fault::Sun.index()), big(12, ring), vec![]];
        let ev = evidence(&excl, &[10, 0, 20], &shared, &t, &fixed(&t));
        assert_eq!(ev[1].basis, Basis::Shared);
        assert!((ev[1].score.unwrap() - 0.8).abs() < 1e-12);
        // The ring's shared lines are shared with the sun, which is not cleared.
        assert_eq!(ev[0].basis, Basis::Exclusive);
        let (loc, sev, conf) = decide(&ev, &[2, ring, 0], &t, &fixed(&t));
        assert_eq!((loc, sev), (Location::Sun, Severity::Moderate));
        // 1 − runner-up/score, times how clearly the ring stayed under clear_fraction·alarm.
        let want = (1.0 - 0.05 / 0.8) * (1.0 - 0.05 / (0.5 * 0.2));
        assert!((conf - want).abs() < 1e-9, "{conf}");
        // Ring fault: the ring's exclusive lines changed, so the shared change is not the
        // sun's, and the sun is not assessable (no score, not zero).
        let excl = [
            Alr {
                value: 0.7,
                lines: 10,
            },
            Alr {
                value: 0.0,
                lines: 0,
            },
            Alr {
                value: 0.04,
                lines: 20,
            },
        ];
        let ev = evidence(&excl, &[10, 0, 20], &shared, &t, &fixed(&t));
        assert_eq!(ev[1].score, None);
        assert_eq!(ev[1].basis, Basis::None);
        assert_eq!(decide(&ev, &[2, ring, 0], &t, &fixed(&t)).0, Location::Ring);
        // Both rivals seen unchanged (the paper box's sun and planet at a small depth): the
        // shared change is attributed to neither.
        let excl = [
            Alr {
                value: 0.05,
                lines: 10,
            },
            Alr {
                value: 0.02,
                lines: 5,
            },
            Alr {
                value: 0.03,
                lines: 5,
            },
        ];
        let sun_planet = [vec![], big(6, 1 << Fault::Planet.index()), big(6, 2)];
        let ev = evidence(&excl, &[10, 5, 5], &sun_planet, &t, &fixed(&t));
        assert!(ev
            .iter()
            .all(|e| e.attributed.lines == 0 && e.basis == Basis::Exclusive));
        assert_eq!(decide(&ev, &[0, 4, 2], &t, &fixed(&t)).0, Location::Healthy);
        // Nothing assessable at all: healthy with no confidence, never a default hypothesis.
        let none = [Alr::default(); 3];
        let ev = evidence(&none, &[0; 3], &[vec![], vec![], vec![]], &t, &fixed(&t));
        assert_eq!(
            decide(&ev, &[0; 3], &t, &fixed(&t)),
            (Location::Healthy, Severity::None, 0.0)
        );
    }

    #[test]
    fn the_two_witnesses_combine() {
        let t = Thresholds::default();
        let e = EnvelopeThresholds::default();
        let w = |v: [f64; 3], lines: usize| v.map(|value| Alr { value, lines });
        let none = w([0.0; 3], 0);
        // The ALR side as `decide` gives it when no line is shared: `locate` and its scores.
        let decide = |alr: &[Alr; 3], env: &[Alr; 3], t: &Thresholds, e: &EnvelopeThresholds| {
            let scores = alr.map(|a| (a.lines >= t.min_lines.max(1)).then_some(a.value));
            combine_witnesses(
                locate(alr, t),
                &scores,
                &alr.map(|a| a.lines),
                env,
                e,
                &t.fixed_alarms(e),
                0,
            )
        };
        // No envelope evidence: exactly `locate`.
        for a in [[0.05, 0.1, 0.02], [0.05, 0.6, 0.02], [1.5, 0.3, 0.0]] {
            let d = decide(&w(a, 5), &none, &t, &e);
            assert_eq!((d.location, d.severity), locate(&w(a, 5), &t));
            assert!(d.agree);
        }
        assert_eq!(
            decide(&w([0.05; 3], 5), &none, &t, &e).evidence,
            Witness::None
        );
        assert_eq!(
            decide(&w([0.5, 0.0, 0.0], 5), &none, &t, &e).evidence,
            Witness::Alr
        );
        // Both name the sun: the ALR grades it.
        let d = decide(&w([0.0, 0.6, 0.0], 5), &w([0.1, 2.5, 0.1], 4), &t, &e);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.agree),
            (Location::Sun, Severity::Moderate, Witness::Both, true)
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
            (Location::Sun, Severity::Moderate, Witness::Envelope, true)
        );
        // The ALR could see the sun and did not: envelope decides, but they disagree.
        let d = decide(&w([0.05, 0.05, 0.02], 8), &w([0.1, 0.8, 0.1], 4), &t, &e);
        assert_eq!(
            (d.location, d.evidence, d.agree),
            (Location::Sun, Witness::Envelope, false)
        );
        assert_eq!(d.severity, Severity::Incipient);
        // The envelope could see the ring and did not.
        let d = decide(&w([0.5, 0.05, 0.02], 8), &w([0.1, 0.1, 0.1], 4), &t, &e);
        assert_eq!(
            (d.location, d.evidence, d.agree),
            (Location::Ring, Witness::Alr, false)
        );
        // One or two envelope lines are not evidence.
        let d = decide(&w([0.05; 3], 8), &w([0.0, 0.0, 3.0], 1), &t, &e);
        assert_eq!((d.location, d.evidence), (Location::Healthy, Witness::None));
        // They name different hypotheses: the stronger relative to its alarm decides.
        let d = decide(&w([0.3, 0.0, 0.0], 8), &w([0.0, 0.0, 2.0], 4), &t, &e);
        assert_eq!(
            (d.location, d.evidence, d.agree),
            (Location::Planet, Witness::Envelope, false)
        );
        let d = decide(&w([1.2, 0.0, 0.0], 8), &w([0.0, 0.0, 0.6], 4), &t, &e);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.agree),
            (Location::Ring, Severity::Severe, Witness::Alr, false)
        );
    }

    /// The envelope alone on no more than its minimum of orders names a fault only at
    /// `ENVELOPE_FEW_ORDERS` times its alarm (the paper rig's healthy records read 1.1-1.8
    /// times on the planet's two orders), and against the ALR's quiet assessment at
    /// `ENVELOPE_CONTESTED` times (`ENVELOPE_FEW_ORDERS` on one order more than the minimum);
    /// otherwise, or with the ALR naming the same hypothesis, its alarm is enough.
    #[test]
    fn the_envelope_alone_on_thin_evidence_needs_more_than_its_alarm() {
        let t = Thresholds::default();
        let e = EnvelopeThresholds::default();
        let alarms = t.fixed_alarms(&e);
        let planet =
            |value: f64, lines: usize| [Alr::default(), Alr::default(), Alr { value, lines }];
        let healthy = (Location::Healthy, Severity::None);
        // The ALR cannot assess the planet: the envelope is uncontested.
        let quiet = [Some(0.0), Some(0.0), None];
        let judge =
            |env: &[Alr; 3]| combine_witnesses(healthy, &quiet, &[10; 3], env, &e, &alarms, 0);
        let alarm = alarms.envelope[Fault::Planet.index()];
        let min = e.min_lines;
        for (value, lines, named) in [
            (1.5 * alarm, min, false),
            (1.99 * alarm, min, false),
            (2.01 * alarm, min, true),
            (1.5 * alarm, min + 1, true),
        ] {
            let d = judge(&planet(value, lines));
            let want = if named {
                (Location::Planet, Witness::Envelope)
            } else {
                (Location::Healthy, Witness::None)
            };
            assert_eq!((d.location, d.evidence), want, "{value} on {lines} orders");
            if !named {
                // The healthy verdict's margin still says how close it came.
                assert!((d.margin - value / alarm).abs() < 1e-9, "{}", d.margin);
            }
        }
        // Against an ALR that assessed the planet and found it quiet, one order more than
        // the minimum is still few, and more orders need a quarter more than the alarm;
        // where the ALR cannot assess the planet, the alarm is enough.
        for (alr_planet, value, lines, named) in [
            (Some(0.1), 1.9 * alarm, min + 1, false),
            (Some(0.1), 2.1 * alarm, min + 1, true),
            (Some(0.1), 1.1 * alarm, min + 2, false),
            (Some(0.1), 1.3 * alarm, min + 2, true),
            (None, 1.1 * alarm, min + 1, true),
            // An ALR score over its alarm, on too few lines to alarm, does not contest.
            (Some(1.5 * alarms.alr[2]), 1.1 * alarm, min + 1, true),
        ] {
            let scores = [Some(0.0), Some(0.0), alr_planet];
            let d = combine_witnesses(
                healthy,
                &scores,
                &[10; 3],
                &planet(value, lines),
                &e,
                &alarms,
                0,
            );
            assert_eq!(
                d.location == Location::Planet,
                named,
                "{alr_planet:?} {value} on {lines}"
            );
            assert_eq!(d.agree, !named || alr_planet.is_none());
        }
        // The ALR names the planet too: both witnesses, at the envelope's plain alarm.
        let alr = [Some(0.0), Some(0.0), Some(0.5)];
        let d = combine_witnesses(
            (Location::Planet, Severity::Moderate),
            &alr,
            &[10; 3],
            &planet(1.5 * alarm, min),
            &e,
            &alarms,
            0,
        );
        assert_eq!((d.location, d.evidence), (Location::Planet, Witness::Both));
    }

    /// Two envelope scores past their alarms within `ENVELOPE_TIE` of each other name both,
    /// between two (80/40/20 P3: a large sun fault read sun 1.12, planet 1.13); an ALR verdict
    /// on one of them decides; scores further apart keep the larger's name.
    #[test]
    fn an_envelope_tie_names_both_unless_the_alr_picks_one() {
        let t = Thresholds::default();
        let e = EnvelopeThresholds::default();
        let alarms = t.fixed_alarms(&e);
        let env = |sun: f64, planet: f64| [0.1, sun, planet].map(|value| Alr { value, lines: 12 });
        let healthy = (Location::Healthy, Severity::None);
        let quiet = [Some(0.0), Some(0.0), Some(0.19)];
        let d = combine_witnesses(healthy, &quiet, &[10; 3], &env(1.12, 1.13), &e, &alarms, 0);
        assert_eq!(
            (d.location, d.evidence),
            (Location::SunOrPlanet, Witness::Envelope)
        );
        let d = combine_witnesses(healthy, &quiet, &[10; 3], &env(1.0, 1.13), &e, &alarms, 0);
        assert_eq!(d.location, Location::Planet);
        // The ALR names the sun: it decides between the tied two, and grades.
        let sun = (Location::Sun, Severity::Moderate);
        let alr = [Some(0.0), Some(0.5), Some(0.0)];
        let d = combine_witnesses(sun, &alr, &[10; 3], &env(1.12, 1.13), &e, &alarms, 0);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.agree),
            (Location::Sun, Severity::Moderate, Witness::Both, true)
        );
    }

    /// A sun fault on the 84/21/31 pattern: the ALR names the sun on its exclusive lines, the
    /// envelope's ring orders rose more (the sun's cross-terms reach them). Told that the sun
    /// explains the ring's envelope orders, the ALR decides; not told, the stronger wins.
    #[test]
    fn an_envelope_rise_the_alr_verdict_explains_does_not_outvote_it() {
        let t = Thresholds::default();
        let e = EnvelopeThresholds::default();
        let alarms = t.fixed_alarms(&e);
        let alr = [Some(0.05), Some(0.3), Some(0.0)];
        let env = [
            Alr {
                value: 1.4,
                lines: 30,
            },
            Alr {
                value: 0.0,
                lines: 12,
            },
            Alr::default(),
        ];
        let sun = (Location::Sun, Severity::Incipient);
        let d = combine_witnesses(sun, &alr, &[10, 10, 10], &env, &e, &alarms, 0);
        assert_eq!((d.location, d.agree), (Location::Ring, false));
        let ring = 1 << Fault::Ring.index();
        let d = combine_witnesses(sun, &alr, &[10, 10, 10], &env, &e, &alarms, ring);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.agree),
            (Location::Sun, Severity::Incipient, Witness::Alr, true)
        );
        // Only the hypothesis explained is set aside: a planet envelope verdict still wins.
        let planet_env = [Alr::default(), Alr::default(), env[0]];
        let d = combine_witnesses(sun, &alr, &[10, 10, 10], &planet_env, &e, &alarms, ring);
        assert_eq!(d.location, Location::Planet);
    }

    /// Each hypothesis's fit: the change on the lines it predicts and on the rest. Lines at
    /// the floor in both spectra (`None`) count nowhere.
    #[test]
    fn the_pattern_fit_splits_the_change_by_prediction() {
        let (ring, sun, planet) = (1u8, 2u8, 4u8);
        let lines = [
            (Some(1.0), ring | sun),
            (Some(0.8), sun),
            (Some(0.1), planet),
            (None, ring),
            (Some(0.2), ring | planet),
        ];
        let f = pattern_fit(&lines);
        let close = |a: Alr, v: f64, n: usize| (a.value - v).abs() < 1e-12 && a.lines == n;
        assert!(close(f[0].explained, 0.6, 2), "{:?}", f[0]);
        assert!(close(f[0].unexplained, 0.45, 2), "{:?}", f[0]);
        assert!(close(f[1].explained, 0.9, 2), "{:?}", f[1]);
        assert!(close(f[1].unexplained, 0.15, 2), "{:?}", f[1]);
        assert!(close(f[2].explained, 0.15, 2), "{:?}", f[2]);
        assert!(close(f[2].unexplained, 0.9, 2), "{:?}", f[2]);
    }

    /// Lines where ring and sun coincide in frequency but not in the size of change they
    /// predict: a record changed as the ring predicts fits the ring and not the sun, and a
    /// scale per harmonic absorbs the transfer path's gain.
    #[test]
    fn the_magnitude_fit_tells_apart_what_the_frequencies_do_not() {
        // Predicted changes (ring, sun, planet) at four shared lines of harmonic 1 and two
        // of harmonic 2; the planet predicts nothing here.
        let predicted = [
            [1.0, 0.2, 0.0],
            [0.5, 1.0, 0.0],
            [0.0, 0.8, 0.0],
            [0.7, 0.1, 0.0],
            [1.0, 0.3, 0.0],
            [0.2, 1.0, 0.0],
        ];
        let harmonic = [1, 1, 1, 1, 2, 2];
        // The record: the ring's pattern, 3× at harmonic 1 and 0.5× at harmonic 2.
        let gain = |j: u32| if j == 1 { 3.0 } else { 0.5 };
        let lines: Vec<PatternLine> = (0..6)
            .map(|i| PatternLine {
                change: Some(gain(harmonic[i]) * predicted[i][0]),
                harmonic: harmonic[i],
                predicted: predicted[i],
            })
            .collect();
        let r = magnitude_fit(&lines);
        assert!(r[0].unwrap() < 1e-12, "{r:?}");
        assert!(r[1].unwrap() > 0.3, "{r:?}");
        assert_eq!(r[2], Some(1.0), "nothing predicted explains nothing");
        // A change against the prediction's sign is not explained by a negative scale.
        let against: Vec<PatternLine> = lines
            .iter()
            .map(|l| PatternLine {
                change: l.change.map(|c| -c),
                ..*l
            })
            .collect();
        assert_eq!(magnitude_fit(&against)[0], Some(1.0));
        // Lines at the floor in both spectra are left out; no change at all is no fit.
        let quiet: Vec<PatternLine> = lines
            .iter()
            .map(|l| PatternLine { change: None, ..*l })
            .collect();
        assert_eq!(magnitude_fit(&quiet), [None; 3]);
        let m = |magnitude| LineMeasure {
            magnitude,
            limit: 0.1,
            half_width: 2,
        };
        assert_eq!(observed_change(&m(0.0), &m(0.0)), None);
        assert!((observed_change(&m(0.5), &m(0.3)).unwrap() - 0.4).abs() < 1e-12);
        assert!((observed_change(&m(0.0), &m(0.3)).unwrap() + 0.3).abs() < 1e-12);
    }

    #[test]
    fn the_magnitude_fit_names_keeps_or_widens_a_location() {
        use Location::*;
        let s = Some;
        let cases = [
            // Between two: the one fitting well and far better is named (the paper's rig).
            (RingOrSun, [s(0.02), s(0.27), s(0.3)], Ring),
            (RingOrSun, [s(0.3), s(0.09), s(0.3)], Sun),
            // ... and than the third, when the third has no exclusive line (80/40/20 P3):
            // then the two fitting well.
            (SunOrPlanet, [s(0.086), s(0.05), s(0.3)], RingOrSun),
            (SunOrPlanet, [s(0.2), s(0.05), s(0.3)], Sun),
            // Not far enough apart, or neither fitting well: still between two.
            (RingOrSun, [s(0.06), s(0.05), s(0.3)], RingOrSun),
            (RingOrSun, [s(0.3), s(0.9), s(0.9)], RingOrSun),
            // A single name the fit explains best stands; so does one it cannot judge.
            (Planet, [s(0.9), s(0.9), s(0.5)], Planet),
            (Sun, [s(0.01), None, s(1.0)], Sun),
            // A name contradicted by an almost perfect fit elsewhere gives way to it...
            (Planet, [s(0.05), s(0.19), s(1.0)], Ring),
            (Sun, [s(0.06), s(0.95), s(1.0)], Ring),
            // ... or a good one far better than both (72/36/18 P6, seed 23)...
            (Sun, [s(0.115), s(0.562), s(0.81)], Ring),
            // ... but not to a merely good one (a planet fault whose own pattern fits poorly).
            (Planet, [s(0.76), s(0.24), s(0.78)], Planet),
            (Planet, [s(0.389), s(0.17), s(0.924)], Planet),
            // A name fitting worst, both others fitting well: between those two.
            (Planet, [s(0.06), s(0.06), s(0.32)], RingOrSun),
            // Healthy stays healthy: the fit locates, it does not detect.
            (Healthy, [s(0.0), s(1.0), s(1.0)], Healthy),
        ];
        for (location, residuals, want) in cases {
            assert_eq!(
                place_by_magnitude_fit(location, &residuals, 0b001),
                want,
                "{location:?} {residuals:?}"
            );
        }
    }

    /// The paper's rig, seed 15: a healthy record read the planet's 9 exclusive lines at 1.13
    /// times an alarm learnt from 3 records whose scores rested on up to 14 lines, with every
    /// envelope score under its alarm and no pattern fitting. Each condition, broken alone,
    /// keeps the name.
    #[test]
    fn a_thin_alr_verdict_nothing_else_supports_reads_healthy() {
        let alarms = Alarms {
            alr: [0.1, 0.1, 0.35],
            envelope: [0.25, 0.25, 0.78],
            alr_source: crate::method::alarm::AlarmSource::Baseline,
            alr_healthy_lines: [0, 0, 14],
            ..Alarms::fixed(0.1, 2, 0.25, 2)
        };
        let planet = planet_on_exclusive_lines;
        let named = |margin: f64, evidence: Witness| Decision {
            location: Location::Planet,
            severity: Severity::Moderate,
            evidence,
            agree: true,
            margin,
        };
        let quiet = [
            Alr {
                value: 0.0,
                lines: 8,
            },
            Alr {
                value: 0.0,
                lines: 0,
            },
            Alr {
                value: 0.19,
                lines: 3,
            },
        ];
        let poor = [Some(0.79), Some(0.81), Some(0.81)];
        let doubt = |d: &Decision, ev: &[Evidence; 3], env: &[Alr; 3], fit: &[Option<f64>; 3]| {
            doubt_thin_alarm(d, ev, env, fit, &alarms).location
        };
        let ev = planet(0.397, 9);
        let d = named(1.133, Witness::Alr);
        assert_eq!(doubt(&d, &ev, &quiet, &poor), Location::Healthy);
        let kept = doubt_thin_alarm(&d, &ev, &quiet, &poor, &alarms);
        assert_eq!((kept.severity, kept.margin), (Severity::None, 1.133));
        // Far enough past the alarm; on many more lines than healthy records keep; seen by
        // the envelope too; an envelope score past its alarm elsewhere; a pattern that fits.
        assert_eq!(
            doubt(&named(1.6, Witness::Alr), &ev, &quiet, &poor),
            Location::Planet
        );
        assert_eq!(
            doubt(&d, &planet(0.397, 29), &quiet, &poor),
            Location::Planet
        );
        assert_eq!(
            doubt(&named(1.133, Witness::Both), &ev, &quiet, &poor),
            Location::Planet
        );
        let mut sun_moved = quiet;
        sun_moved[1] = Alr {
            value: 1.7,
            lines: 3,
        };
        assert_eq!(doubt(&d, &ev, &sun_moved, &poor), Location::Planet);
        let ring_fits = [Some(0.04), Some(0.22), Some(0.26)];
        assert_eq!(doubt(&d, &ev, &quiet, &ring_fits), Location::Planet);
        // A hypothesis the healthy records never assessed: its alarm is the floor, and any
        // number of lines is few.
        let never = Alarms {
            alr_healthy_lines: [0; 3],
            ..alarms
        };
        let far_more = planet(0.397, 90);
        let d_never = doubt_thin_alarm(&d, &far_more, &quiet, &poor, &never);
        assert_eq!(d_never.location, Location::Healthy);
        // Fixed alarms are the user's: they stand.
        let fixed = Alarms {
            alr_source: crate::method::alarm::AlarmSource::Fixed,
            ..alarms
        };
        let d = doubt_thin_alarm(&d, &ev, &quiet, &poor, &fixed);
        assert_eq!(d.location, Location::Planet);
    }

    /// Evidence from exclusive lines alone: per hypothesis its ALR and lines (none on 0).
    fn on_exclusive_lines(each: [(f64, usize); 3]) -> [Evidence; 3] {
        each.map(|(value, lines)| Evidence {
            exclusive: Alr { value, lines },
            shared: Alr::default(),
            attributed: Alr::default(),
            score: (lines > 0).then_some(value),
            basis: if lines > 0 {
                Basis::Exclusive
            } else {
                Basis::None
            },
            comb_lines: lines,
        })
    }

    /// Evidence where only the planet is assessed: its exclusive ALR `value` on `lines` lines.
    fn planet_on_exclusive_lines(value: f64, lines: usize) -> [Evidence; 3] {
        on_exclusive_lines([(0.0, 0), (0.0, 0), (value, lines)])
    }

    /// 84/21/31 P3, seed 34: a moderate sun fault the envelope named ring (1.93 times), the
    /// ring's 3 comb lines at 0.013 of their alarm, the sun's at 0.80 of its; the sun's
    /// cross-terms reach the ring's orders. Each condition, broken alone, keeps the ring.
    #[test]
    fn an_envelope_verdict_its_own_lines_deny_goes_to_the_fault_reaching_its_orders() {
        let alarms = Alarms {
            alr: [0.1, 0.64, 0.1],
            ..Alarms::fixed(0.1, 3, 0.25, 2)
        };
        let t = Thresholds::default();
        let ring = Decision {
            location: Location::Ring,
            severity: Severity::Moderate,
            evidence: Witness::Envelope,
            agree: true,
            margin: 1.93,
        };
        let sun_reaches_ring = [1 << Fault::Sun.index(), 0, 0];
        let moved = |r: (f64, usize), s: (f64, usize)| on_exclusive_lines([r, s, (0.0, 0)]);
        let ev = moved((0.0013, 3), (0.515, 20));
        let d = name_the_reaching_fault(&ring, &ev, &sun_reaches_ring, &t, &alarms);
        assert_eq!(
            (d.location, d.severity, d.evidence, d.margin),
            (Location::Sun, Severity::Moderate, Witness::Envelope, 1.93)
        );
        let kept = |d: &Decision, ev: &[Evidence; 3], reached: &[u8; 3]| {
            name_the_reaching_fault(d, ev, reached, &t, &alarms).location
        };
        // The ALR named it too; the ring's lines too few to clear it, or moved; the sun's
        // own lines unmoved; nothing reaches the ring's orders.
        let both = Decision {
            evidence: Witness::Both,
            ..ring
        };
        assert_eq!(kept(&both, &ev, &sun_reaches_ring), Location::Ring);
        for ev in [
            moved((0.0013, 2), (0.515, 20)),
            moved((0.06, 3), (0.515, 20)),
            moved((0.0013, 3), (0.3, 20)),
            moved((0.0013, 3), (0.515, 2)),
        ] {
            assert_eq!(
                kept(&ring, &ev, &sun_reaches_ring),
                Location::Ring,
                "{ev:?}"
            );
        }
        assert_eq!(kept(&ring, &ev, &[0; 3]), Location::Ring);
    }

    /// The rig's moderate planet fault of seed 8: ALR 0.361 on 62 lines, where healthy
    /// records kept 16 and their totals' alarm is 15.55; read healthy by the mean, named
    /// planet by the total. Each condition, broken alone, keeps the record healthy.
    #[test]
    fn a_fault_lifting_many_lines_a_little_is_named_by_its_total() {
        let alarms = Alarms {
            alr: [0.1, 0.1, 0.973],
            alr_source: crate::method::alarm::AlarmSource::Baseline,
            alr_location: [0.0, 0.0, 0.243],
            alr_healthy_lines: [0, 0, 16],
            alr_total: [0.0, 0.0, 15.55],
            ..Alarms::fixed(0.1, 2, 0.25, 2)
        };
        let t = Thresholds::default();
        let healthy = Decision {
            location: Location::Healthy,
            severity: Severity::None,
            evidence: Witness::None,
            agree: true,
            margin: 0.7,
        };
        let read = |ev: &[Evidence; 3], alarms: &Alarms| {
            name_many_lines_raised(&healthy, ev, alarms, &t).location
        };
        let d =
            name_many_lines_raised(&healthy, &planet_on_exclusive_lines(0.361, 62), &alarms, &t);
        assert_eq!(
            (d.location, d.severity, d.evidence),
            (Location::Planet, Severity::Moderate, Witness::Alr)
        );
        assert!((d.margin - 0.361 * 62.0 / 15.55).abs() < 1e-12, "{d:?}");
        // Twice the healthy lines is not more; the total under its alarm; a healthy
        // record's few lines, however far they moved.
        for (value, lines) in [(0.5, 32), (0.25, 62), (1.2, 15)] {
            assert_eq!(
                read(&planet_on_exclusive_lines(value, lines), &alarms),
                Location::Healthy,
                "{value} on {lines}"
            );
        }
        let ev = planet_on_exclusive_lines(0.361, 62);
        // Shared lines, fixed alarms, an alarm not learnt (an older baseline).
        let mut shared = ev;
        shared[2].basis = Basis::Shared;
        assert_eq!(read(&shared, &alarms), Location::Healthy);
        let fixed = Alarms {
            alr_source: crate::method::alarm::AlarmSource::Fixed,
            ..alarms
        };
        assert_eq!(read(&ev, &fixed), Location::Healthy);
        let unlearnt = Alarms {
            alr_total: [0.0; 3],
            ..alarms
        };
        assert_eq!(read(&ev, &unlearnt), Location::Healthy);
        // A verdict already given stands.
        let sun = Decision {
            location: Location::Sun,
            ..healthy
        };
        assert_eq!(name_many_lines_raised(&sun, &ev, &alarms, &t), sun);
    }

    /// The 82/30/26 P4 pattern when the choice keeps only the 2nd harmonic: the sun's fault
    /// moves its 2 lines and its 2 envelope orders by ten times their alarms, each too few
    /// to alarm alone.
    #[test]
    fn both_witnesses_on_a_hypothesis_neither_can_judge_name_it() {
        let alarms = Alarms {
            alr: [0.46, 0.1, 0.1],
            ..Alarms::fixed(0.1, 6, 0.25, 4)
        };
        let thresholds = Thresholds::default();
        let ev = |values: [f64; 3], lines: [usize; 3]| -> [Evidence; 3] {
            std::array::from_fn(|i| Evidence {
                exclusive: Alr {
                    value: values[i],
                    lines: lines[i],
                },
                shared: Alr::default(),
                attributed: Alr::default(),
                score: None,
                basis: Basis::None,
                comb_lines: lines[i],
            })
        };
        let env = |values: [f64; 3], lines: [usize; 3]| -> [Alr; 3] {
            std::array::from_fn(|i| Alr {
                value: values[i],
                lines: lines[i],
            })
        };
        let healthy = Decision {
            location: Location::Healthy,
            severity: Severity::None,
            evidence: Witness::None,
            agree: true,
            margin: 0.4,
        };
        let sun = ev([0.18, 2.84, 0.0], [3, 2, 0]);
        let named = name_corroborated(
            &healthy,
            &sun,
            &env([0.07, 3.0, 0.0], [1, 2, 0]),
            &alarms,
            &thresholds,
        );
        assert_eq!(named.location, Location::Sun);
        assert_eq!(named.evidence, Witness::Both);
        assert_eq!(named.severity, grade(2.84, thresholds.grades(Fault::Sun)));
        assert!((named.margin - 12.0).abs() < 1e-9, "{}", named.margin);
        // One witness alone is not enough, nor both under three times their alarms.
        for e in [
            env([0.07, 0.0, 0.0], [1, 0, 0]),
            env([0.07, 0.7, 0.0], [1, 2, 0]),
        ] {
            assert_eq!(
                name_corroborated(&healthy, &sun, &e, &alarms, &thresholds),
                healthy
            );
        }
        let weak = ev([0.18, 0.25, 0.0], [3, 2, 0]);
        let e = env([0.07, 3.0, 0.0], [1, 2, 0]);
        assert_eq!(
            name_corroborated(&healthy, &weak, &e, &alarms, &thresholds),
            healthy
        );
        // Two such hypotheses: no single name.
        let two = ev([0.18, 2.84, 1.0], [3, 2, 1]);
        let e2 = env([0.07, 3.0, 1.0], [1, 2, 1]);
        assert_eq!(
            name_corroborated(&healthy, &two, &e2, &alarms, &thresholds),
            healthy
        );
        // A record already named keeps its name.
        let ring = Decision {
            location: Location::Ring,
            ..healthy
        };
        assert_eq!(
            name_corroborated(&ring, &sun, &e, &alarms, &thresholds),
            ring
        );
    }

    /// 72/36/18 P6, a moderate sun fault (seed 8): no comb line anywhere, the sun's 3
    /// envelope orders at 5 times its floor alarm; the healthy records never assessed the sun,
    /// so its alarm needs 4 orders.
    #[test]
    fn a_strong_envelope_on_a_hypothesis_the_healthy_records_never_assessed_names_it() {
        use crate::method::alarm::AlarmSource;
        let levels = EnvelopeThresholds::default();
        let alarms = Alarms {
            envelope: [0.81, 0.25, 0.25],
            envelope_lines: [2, 4, 4],
            envelope_source: AlarmSource::Baseline,
            ..Alarms::fixed(0.1, 3, 0.25, 2)
        };
        let healthy = Decision {
            location: Location::Healthy,
            severity: Severity::None,
            evidence: Witness::None,
            agree: true,
            margin: 0.9,
        };
        let env = |values: [f64; 3], lines: [usize; 3]| -> [Alr; 3] {
            std::array::from_fn(|i| Alr {
                value: values[i],
                lines: lines[i],
            })
        };
        let sun = env([0.69, 1.27, 0.18], [3, 3, 11]);
        let named = name_strong_silent(&healthy, &sun, &levels, &alarms);
        assert_eq!(named.location, Location::Sun);
        assert_eq!(named.evidence, Witness::Envelope);
        assert_eq!(named.severity, levels.severity(1.27));
        assert!((named.margin - 1.27 / 0.25).abs() < 1e-9);
        let stands = |e: &[Alr; 3], a: &Alarms| {
            assert_eq!(name_strong_silent(&healthy, e, &levels, a), healthy);
        };
        // Under three times the alarm: what noise on a few orders can give.
        stands(&env([0.69, 0.7, 0.18], [3, 3, 11]), &alarms);
        // Fewer orders than the witness's minimum.
        stands(&env([0.69, 1.27, 0.18], [3, 1, 11]), &alarms);
        // A hypothesis the healthy records assessed has its own learnt alarm and lines.
        stands(
            &sun,
            &Alarms {
                envelope_lines: [2, 2, 4],
                ..alarms
            },
        );
        // Fixed levels: nothing was learnt, nothing is silent.
        stands(
            &sun,
            &Alarms {
                envelope_source: AlarmSource::Fixed,
                ..alarms
            },
        );
        // Two such hypotheses: no single name.
        stands(&env([0.69, 1.27, 0.9], [3, 3, 2]), &alarms);
        // A record already named keeps its name.
        let ring = Decision {
            location: Location::Ring,
            ..healthy
        };
        assert_eq!(name_strong_silent(&ring, &sun, &levels, &alarms), ring);
    }

    /// The 82/38/22 P5 pattern: the sun's comb keeps a line or two above the floor at the
    /// usable harmonics, so its score cannot reach its alarm; its fault lifts the ring's lines.
    #[test]
    fn a_name_beside_a_hypothesis_the_alarms_could_not_judge_becomes_a_pair() {
        use Location::*;
        let alarms = Alarms {
            alr_lines: [3, 6, 6],
            ..Alarms::fixed(0.1, 3, 0.5, 2)
        };
        let ev = |values: [f64; 3], lines: [usize; 3]| -> [Evidence; 3] {
            std::array::from_fn(|i| {
                let exclusive = Alr {
                    value: values[i],
                    lines: lines[i],
                };
                Evidence {
                    exclusive,
                    shared: Alr::default(),
                    attributed: Alr::default(),
                    score: (lines[i] >= 3).then_some(values[i]),
                    basis: if lines[i] >= 3 {
                        Basis::Exclusive
                    } else {
                        Basis::None
                    },
                    comb_lines: lines[i].max(3),
                }
            })
        };
        let s = Some;
        let poor = [s(0.9), s(0.95), s(0.7)];
        let decided = |location, evidence| Decision {
            location,
            severity: Severity::Moderate,
            evidence,
            agree: true,
            margin: 2.0,
        };
        let quiet = [Alr::default(); 3];
        let at = |l, ev: &[Evidence; 3], r: &[Option<f64>; 3]| {
            place_beside_unjudged(&decided(l, Witness::Alr), ev, &quiet, 2, r, &alarms)
        };
        // Ring named on 6 lines at 0.8, the sun's 2 lines moved 2.5: ring or sun.
        let sun_fault = ev([0.8, 2.5, 0.0], [6, 2, 0]);
        assert_eq!(at(Ring, &sun_fault, &poor), RingOrSun);
        // The same with the ring's pattern fitting well: the ring stands.
        let good = [s(0.15), s(1.0), s(1.0)];
        assert_eq!(at(Ring, &sun_fault, &good), Ring);
        // The sun's lines moved, but not clearly more than the ring's score: the ring stands.
        let spill = ev([0.8, 1.1, 0.0], [6, 2, 0]);
        assert_eq!(at(Ring, &spill, &poor), Ring);
        // A sun judged on enough lines is no reason to doubt: decide() already weighed it.
        let judged_sun = ev([0.8, 2.5, 0.0], [6, 8, 0]);
        assert_eq!(at(Ring, &judged_sun, &poor), Ring);
        // Of two unjudged hypotheses the one whose lines moved most goes beside the name.
        let both = ev([0.9, 1.5, 2.6], [6, 2, 4]);
        assert_eq!(at(Ring, &both, &poor), RingOrPlanet);
        // Healthy and pairs stay as they are.
        assert_eq!(at(Healthy, &sun_fault, &poor), Healthy);
        assert_eq!(at(SunOrPlanet, &sun_fault, &poor), SunOrPlanet);
        // The envelope named the planet on its orders; the sun's few orders, too few for
        // its alarm, moved far more (72/36/18 P6): sun or planet. Named by the ALR alone, the
        // envelope's unjudged orders are not read.
        let alr_quiet = ev([0.0, 0.0, 0.0], [0, 0, 0]);
        let envelope = [
            Alr {
                value: 0.6,
                lines: 6,
            },
            Alr {
                value: 1.9,
                lines: 3,
            },
            Alr {
                value: 0.7,
                lines: 6,
            },
        ];
        let env_alarms = Alarms {
            envelope_lines: [2, 4, 2],
            envelope: [0.8, 0.25, 0.25],
            ..alarms
        };
        let named_by = |evidence| {
            place_beside_unjudged(
                &decided(Planet, evidence),
                &alr_quiet,
                &envelope,
                2,
                &poor,
                &env_alarms,
            )
        };
        assert_eq!(named_by(Witness::Envelope), SunOrPlanet);
        assert_eq!(named_by(Witness::Both), SunOrPlanet);
        assert_eq!(named_by(Witness::Alr), Planet);
    }

    /// 72/36/18 P6: the sun's envelope orders all lie on the ring's, so the sun is scored net
    /// of the ring's own orders. A ring fault named by the envelope on its own orders, well
    /// past its alarm, rules out a sun whose net score stays under its alarm; the comb's shared
    /// lines, which fit the sun best, then cannot name it.
    #[test]
    fn the_envelope_rules_out_a_hypothesis_its_named_fault_outscored_on_its_own_orders() {
        let t = Thresholds::default();
        let alarms = t.fixed_alarms(&EnvelopeThresholds::default());
        let (ring, sun, planet) = (0b001u8, 0b010u8, 0b100u8);
        let by = |location, evidence, margin| Decision {
            location,
            severity: Severity::Moderate,
            evidence,
            agree: true,
            margin,
        };
        let scores = |r: f64, s: f64, p: f64| [r, s, p].map(|value| Alr { value, lines: 4 });
        let ring_fault = scores(1.96, 0.0, 0.06);
        let named = by(Location::Ring, Witness::Envelope, 2.3);
        let out = |d: &Decision, e: &[Alr; 3], net| ruled_out_by_envelope(d, e, net, &alarms, 2);
        assert_eq!(out(&named, &ring_fault, sun), sun);
        // Not ruled out: a sun with orders of its own; a net sun over its alarm or on too few
        // orders; a verdict of the ALR, or both; a ring scored net itself; a weak verdict.
        assert_eq!(out(&named, &ring_fault, 0), 0);
        let over = 1.2 * alarms.envelope[Fault::Sun.index()];
        assert_eq!(out(&named, &scores(1.96, over, 0.06), sun), 0);
        let few = [
            ring_fault[0],
            Alr {
                value: 0.0,
                lines: 1,
            },
            ring_fault[2],
        ];
        assert_eq!(out(&named, &few, sun), 0);
        assert_eq!(
            out(&by(Location::Ring, Witness::Alr, 2.3), &ring_fault, sun),
            0
        );
        assert_eq!(
            out(&by(Location::Ring, Witness::Both, 2.3), &ring_fault, sun),
            0
        );
        assert_eq!(out(&named, &ring_fault, ring | sun), 0);
        let weak = by(Location::Ring, Witness::Envelope, ENVELOPE_RULES_OUT - 0.01);
        assert_eq!(out(&weak, &ring_fault, sun), 0);
        assert_eq!(
            out(&by(Location::Healthy, Witness::None, 0.5), &ring_fault, sun),
            0
        );
        // The planet net and quiet too: both go.
        assert_eq!(out(&named, &ring_fault, sun | planet), sun | planet);
        // Placed among the shared lines: the sun fits best (nothing unexplained), the ring
        // leaves 0.27; ruled out, the sun is not named, and the envelope's ring stands.
        let fit = fits([1.97, 1.77, 2.07], [0.27, 0.0, 0.37], 10);
        let place = |r| place_among_shared(&named, &fit, 0b111, &t, &alarms, r);
        assert_eq!(place(0), Location::Sun);
        assert_eq!(place(sun), Location::Ring);
    }

    /// The rig: the envelope names the sun (no exclusive comb line) on orders a moderate
    /// planet fault reached, and the comb's fit reads the planet (exclusive lines) explaining
    /// all of the change while the sun leaves more than it explains: the planet is named.
    #[test]
    fn a_hypothesis_that_explains_all_the_change_is_named_over_one_that_explains_less() {
        let t = Thresholds::default();
        let alarms = t.fixed_alarms(&EnvelopeThresholds::default());
        let fit = |e, u| fits(e, u, 20);
        let named = Decision {
            location: Location::Sun,
            severity: Severity::Moderate,
            evidence: Witness::Envelope,
            agree: true,
            margin: 1.36,
        };
        let ring_sun = 0b011;
        let at = |f: &[Fit; 3]| place_among_shared(&named, f, ring_sun, &t, &alarms, 0);
        // Named planet; not when the sun explains at least what it leaves, the planet leaves
        // some change, or explains less than the sun.
        for (explained, unexplained, want) in [
            ([0.38, 0.38, 0.42], [0.44, 0.44, 0.0], Location::Planet),
            ([0.38, 0.45, 0.42], [0.44, 0.44, 0.0], Location::RingOrSun),
            ([0.38, 0.38, 0.42], [0.44, 0.44, 0.06], Location::RingOrSun),
            ([0.38, 0.38, 0.30], [0.44, 0.44, 0.0], Location::RingOrSun),
        ] {
            assert_eq!(
                at(&fit(explained, unexplained)),
                want,
                "{explained:?} {unexplained:?}"
            );
        }
        // Nor when both witnesses named the sun.
        let both = Decision {
            evidence: Witness::Both,
            ..named
        };
        let f = fit([0.38, 0.38, 0.42], [0.44, 0.44, 0.0]);
        assert_eq!(
            place_among_shared(&both, &f, ring_sun, &t, &alarms, 0),
            Location::Sun
        );
    }

    /// The rig's pattern (ring and sun with no exclusive comb line, the planet with its own):
    /// a decision on one witness alone is placed by the fit, or reported between two.
    #[test]
    fn a_fault_told_apart_only_by_shared_lines_is_placed_by_the_fit_or_between_two() {
        let t = Thresholds::default();
        let alarms = t.fixed_alarms(&EnvelopeThresholds::default());
        let fit = |e, u| fits(e, u, 20);
        let by = |location, evidence| Decision {
            location,
            severity: Severity::Moderate,
            evidence,
            agree: true,
            margin: 2.0,
        };
        let (ring_sun, all) = (0b011, 0b111);
        let env = |l| by(l, Witness::Envelope);
        // A ring fault: the lines only the sun predicts stayed put, so both fit.
        let ring_fault = fit([1.0, 1.0, 0.7], [0.25, 0.25, 0.0]);
        let at = |d: &Decision, f: &[Fit; 3], m| place_among_shared(d, f, m, &t, &alarms, 0);
        assert_eq!(
            at(&env(Location::Sun), &ring_fault, ring_sun),
            Location::RingOrSun
        );
        assert_eq!(
            at(&env(Location::Ring), &ring_fault, ring_sun),
            Location::RingOrSun
        );
        // A sun fault: the sun-only lines changed, which the ring leaves unexplained.
        let sun_fault = fit([1.45, 1.48, 1.2], [0.75, 0.24, 0.0]);
        assert_eq!(
            at(&env(Location::Ring), &sun_fault, ring_sun),
            Location::Sun
        );
        // Both witnesses agreeing, a hypothesis with exclusive lines, healthy: unchanged.
        let both = by(Location::Ring, Witness::Both);
        assert_eq!(at(&both, &sun_fault, ring_sun), Location::Ring);
        assert_eq!(
            at(&env(Location::Planet), &sun_fault, ring_sun),
            Location::Planet
        );
        let healthy = by(Location::Healthy, Witness::None);
        assert_eq!(at(&healthy, &sun_fault, ring_sun), Location::Healthy);
        // Three without exclusive lines: the two that leave the least, least first.
        let three = fit([1.07, 0.82, 0.91], [0.49, 0.0, 0.03]);
        assert_eq!(
            at(&env(Location::Planet), &three, all),
            Location::SunOrPlanet
        );
        // The names and their JSON form.
        assert_eq!(
            Location::either(Fault::Sun, Fault::Ring),
            Location::RingOrSun
        );
        assert_eq!(Location::RingOrSun.name(), "ring or sun");
        assert_eq!(Location::RingOrSun.fault(), None);
        assert_eq!(Location::SunOrPlanet.candidates(), 0b110);
        let json = serde_json::to_string(&Location::RingOrPlanet).unwrap();
        assert_eq!(json, "\"ring or planet\"");
        let back: Location = serde_json::from_str(&json).unwrap();
        assert_eq!(back, Location::RingOrPlanet);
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

    /// With learnt alarms each hypothesis is judged against its own level: a score over its
    /// alarm locates even when another hypothesis scores higher under a higher alarm, and a
    /// hypothesis the healthy records never showed needs its larger count of lines.
    #[test]
    fn each_hypothesis_is_judged_against_its_own_alarm() {
        use crate::method::alarm::AlarmSource;
        let t = Thresholds::default();
        let e = EnvelopeThresholds::default();
        let alarms = Alarms {
            alr: [0.1, 0.3, 0.1],
            envelope: [0.4, 0.25, 0.25],
            alr_lines: [3, 3, 6],
            envelope_lines: [2, 4, 4],
            alr_source: AlarmSource::Baseline,
            envelope_source: AlarmSource::Baseline,
            records: 3,
            ..Alarms::default()
        };
        let ev = |v: [f64; 3], lines: [usize; 3]| {
            let excl = std::array::from_fn(|i| Alr {
                value: v[i],
                lines: lines[i],
            });
            evidence(&excl, &[20; 3], &[vec![], vec![], vec![]], &t, &alarms)
        };
        // Ring 0.13 over its 0.1; sun 0.25 under its 0.3 though larger.
        let (loc, _, _) = decide(&ev([0.13, 0.25, 0.0], [10, 10, 0]), &[0; 3], &t, &alarms);
        assert_eq!(loc, Location::Ring);
        // At the fixed level (0.2) the ring would read healthy and the sun would alarm.
        let fixed = t.fixed_alarms(&e);
        let (loc, _, _) = decide(&ev([0.13, 0.25, 0.0], [10, 10, 0]), &[0; 3], &t, &fixed);
        assert_eq!(loc, Location::Sun);
        // The planet at 0.15 on 3 lines: not enough lines for its learnt floor.
        let planet_few = ev([0.05, 0.0, 0.15], [10, 0, 3]);
        assert_eq!(
            decide(&planet_few, &[0; 3], &t, &alarms).0,
            Location::Healthy
        );
        let planet_many = ev([0.05, 0.0, 0.15], [10, 0, 12]);
        assert_eq!(
            decide(&planet_many, &[0; 3], &t, &alarms).0,
            Location::Planet
        );
        // The envelope: planet 0.3 on 3 lines does not alarm, on 20 it does; margin is the
        // deciding score over its alarm.
        let scores = |e: &[Evidence; 3]| e.map(|e| e.score);
        let lines = |e: &[Evidence; 3]| e.map(|e| e.score_lines());
        let quiet = ev([0.05, 0.0, 0.0], [10, 0, 0]);
        let env = |lines: usize| {
            [
                Alr {
                    value: 0.1,
                    lines: 10,
                },
                Alr::default(),
                Alr { value: 0.3, lines },
            ]
        };
        let d = combine_witnesses(
            (Location::Healthy, Severity::None),
            &scores(&quiet),
            &lines(&quiet),
            &env(3),
            &e,
            &alarms,
            0,
        );
        assert_eq!(d.location, Location::Healthy);
        assert!((d.margin - 0.5).abs() < 1e-12, "ring ALR 0.05 / 0.1: {d:?}");
        let d = combine_witnesses(
            (Location::Healthy, Severity::None),
            &scores(&quiet),
            &lines(&quiet),
            &env(20),
            &e,
            &alarms,
            0,
        );
        assert_eq!(
            (d.location, d.evidence),
            (Location::Planet, Witness::Envelope)
        );
        assert!((d.margin - 1.2).abs() < 1e-12, "{d:?}");
    }
}
