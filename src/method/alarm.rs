//! Alarm levels learnt from the baseline's own healthy spread (issue #11).
//!
//! The paper's alarm is one fixed ALR level. How far a healthy record's scores wander depends
//! on the noise, the record length and how many lines each hypothesis has, so a fixed level
//! either throws incipient faults away or raises false alarms. When the baseline holds at least
//! `min_records` records, each baseline record is diagnosed against the median of the others
//! (leave-one-out): that gives, per hypothesis, a sample of healthy ALR-side scores and of
//! healthy envelope scores ([`HealthySpread`]). Each alarm is then
//!
//! `alarm = max(floor, m + k · max(s, relative_scale · m))`
//!
//! with `m` the median of the leave-one-out scores and `s` their robust scale
//! (1.2533 × the mean absolute deviation from the median, σ for normal scores; more stable than
//! the MAD at three records). A score the hypothesis could not be assessed on (too few lines
//! above the floor) counts as 0: the healthy records showed nothing there.
//!
//! Guards against a noisy spread, with few records the spread is itself a guess:
//! - `k` (default 3): a nominal one-sided false-alarm rate of 0.13 % per score under a normal
//!   model, about 1 % per record over the six scores;
//! - the scale is never under `relative_scale` (default 1) of the location: three records can
//!   agree by chance, a healthy score's spread grows with its level, and records under test
//!   wander more than the baseline's records do among themselves (measured: 0.5 left a healthy
//!   envelope score at 0.99 of its alarm, 1 at 0.62, with the same detections);
//! - never below the floor (ALR 0.1, envelope 0.25: half the fixed levels);
//! - a hypothesis the healthy records could not assess at all has no spread to learn from; its
//!   alarm is the floor, but a score there counts only when it rests on at least
//!   `silent_lines_factor` (2) times the usual minimum of lines: a handful of lines barely over
//!   the floor is what noise gives, and a real fault raises dozens;
//! - a record whose score rests on more exclusive lines than any healthy score did meets a
//!   tighter alarm ([`Alarms::for_lines`]): the spread of a mean over n lines falls as 1/√n.
//!
//! Measured on synthetic fleets of the paper's box (10 dB, 8 s, 3 baseline records): see
//! `docs/method.md`, "Alarm levels".

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::method::geometry::Fault;
use crate::method::spectrum::median;

/// How alarm levels are set (`[alarms]` in the gearbox TOML).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlarmConfig {
    /// Learn the alarms from the baseline's healthy spread; default true.
    pub learn: bool,
    /// Fewest baseline records to learn from; with fewer the fixed levels serve, with a
    /// warning. Default 3.
    pub min_records: usize,
    /// Robust scales above the healthy location; default 3.
    pub k: f64,
    /// The scale is at least this fraction of the location; default 1.
    pub relative_scale: f64,
    /// Lowest learnt ALR-side alarm; default 0.1.
    pub alr_floor: f64,
    /// Lowest learnt envelope alarm; default 0.25.
    pub envelope_floor: f64,
    /// A hypothesis the healthy records could not assess needs this many times the minimum
    /// of lines to alarm; default 2.
    pub silent_lines_factor: usize,
    /// The ALR-side alarm is `[thresholds] alarm`, not learnt: set by `--alarm` and by an
    /// `alarm` key in `[thresholds]`.
    pub fixed_alr: bool,
    /// The envelope alarm is `[envelope.thresholds] alarm`, not learnt: set by an `alarm` key
    /// there.
    pub fixed_envelope: bool,
}

impl Default for AlarmConfig {
    fn default() -> Self {
        AlarmConfig {
            learn: true,
            min_records: 3,
            k: 3.0,
            relative_scale: 1.0,
            alr_floor: 0.1,
            envelope_floor: 0.25,
            silent_lines_factor: 2,
            fixed_alr: false,
            fixed_envelope: false,
        }
    }
}

/// Largest `k` and `relative_scale`: far past any useful alarm, and small enough that their
/// product times a finite score stays finite.
pub const MAX_FACTOR: f64 = 1e6;

impl AlarmConfig {
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &'static str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(Error::parameter(
                    name,
                    format!("{v} is not a positive number"),
                ))
            }
        };
        positive("alarms.k", self.k)?;
        positive("alarms.alr_floor", self.alr_floor)?;
        positive("alarms.envelope_floor", self.envelope_floor)?;
        if !(self.relative_scale >= 0.0 && self.relative_scale.is_finite()) {
            return Err(Error::parameter(
                "alarms.relative_scale",
                format!("{} is not a number ≥ 0", self.relative_scale),
            ));
        }
        // k × relative_scale × a score must stay finite: 1e300 × 1e300 made the learnt alarm
        // inf, which read every fault as healthy and was saved as null.
        for (name, v) in [
            ("alarms.k", self.k),
            ("alarms.relative_scale", self.relative_scale),
        ] {
            if v > MAX_FACTOR {
                return Err(Error::parameter(
                    name,
                    format!("{v} is above {MAX_FACTOR:e}: the learnt alarm would overflow"),
                ));
            }
        }
        if self.min_records < 3 {
            return Err(Error::parameter(
                "alarms.min_records",
                format!(
                    "{} is too few: a spread needs at least 3 leave-one-out scores",
                    self.min_records
                ),
            ));
        }
        // It multiplies a count of lines: beyond 1000 no hypothesis could ever alarm.
        if !(1..=1000).contains(&self.silent_lines_factor) {
            return Err(Error::parameter(
                "alarms.silent_lines_factor",
                format!("{} is not in 1..=1000", self.silent_lines_factor),
            ));
        }
        Ok(())
    }
}

/// Each baseline record's scores against the median of the other baseline records: per
/// hypothesis (ring, sun, planet), the ALR side's score and the envelope's, `None` where the
/// hypothesis could not be assessed in that record.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HealthySpread {
    pub alr: [Vec<Option<f64>>; 3],
    pub envelope: [Vec<Option<f64>>; 3],
    /// Per hypothesis, the exclusive comb lines above the floor each ALR score rested on
    /// (empty in baselines saved before they were kept).
    #[serde(default)]
    pub alr_lines: [Vec<usize>; 3],
}

impl HealthySpread {
    pub fn records(&self) -> usize {
        self.alr[0].len()
    }
}

/// Where a record's alarms came from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AlarmSource {
    /// The fixed levels (`[thresholds] alarm`, `[envelope.thresholds] alarm`).
    #[default]
    Fixed,
    /// Learnt from the baseline's spread.
    Baseline,
}

/// The alarm level of each hypothesis for each witness, and the fewest lines a score needs to
/// alarm at that level.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Alarms {
    pub alr: [f64; 3],
    pub envelope: [f64; 3],
    pub alr_lines: [usize; 3],
    pub envelope_lines: [usize; 3],
    pub alr_source: AlarmSource,
    pub envelope_source: AlarmSource,
    /// Baseline records the spread came from (0 when nothing was learnt).
    pub records: usize,
    /// Per hypothesis, the learnt ALR alarm's location (the healthy median) and the most
    /// exclusive lines a healthy score rested on: a score resting on more lines has its
    /// alarm's spread part shrunk ([`Alarms::for_lines`]). 0 lines: not learnt.
    #[serde(default)]
    pub alr_location: [f64; 3],
    #[serde(default)]
    pub alr_healthy_lines: [usize; 3],
    /// The lowest learnt ALR alarm.
    #[serde(default)]
    pub alr_floor: f64,
    /// Per hypothesis, the learnt alarm of the total log change (eq 6's sum: the ALR times
    /// the lines it rests on), from the healthy records' scores; 0: not learnt
    /// ([`crate::method::indicator::name_many_lines_raised`]).
    #[serde(default)]
    pub alr_total: [f64; 3],
}

impl Alarms {
    /// The fixed levels for every hypothesis.
    pub fn fixed(alr: f64, alr_lines: usize, envelope: f64, envelope_lines: usize) -> Self {
        Alarms {
            alr: [alr; 3],
            envelope: [envelope; 3],
            alr_lines: [alr_lines.max(1); 3],
            envelope_lines: [envelope_lines.max(1); 3],
            alr_source: AlarmSource::Fixed,
            envelope_source: AlarmSource::Fixed,
            records: 0,
            alr_location: [0.0; 3],
            alr_healthy_lines: [0; 3],
            alr_floor: 0.0,
            alr_total: [0.0; 3],
        }
    }

    /// The alarms for a record whose hypotheses' scores rest on `lines` exclusive lines above
    /// the floor. A learnt ALR alarm is the healthy location plus k robust scales of scores
    /// that rested on at most `alr_healthy_lines` lines; a mean over n lines wanders as 1/√n,
    /// so where n is larger the scales shrink by √(healthy lines / n), never under the
    /// floor. Healthy records on the rig keep 6-15 planet lines above the floor, a planet
    /// fault lifts 60-100.
    pub fn for_lines(&self, lines: [usize; 3]) -> Alarms {
        let mut out = *self;
        for (i, &n) in lines.iter().enumerate() {
            let healthy = self.alr_healthy_lines[i];
            if healthy == 0 || n <= healthy || self.alr[i] <= self.alr_location[i] {
                continue;
            }
            let shrink = (healthy as f64 / n as f64).sqrt();
            out.alr[i] = (self.alr_location[i] + (self.alr[i] - self.alr_location[i]) * shrink)
                .max(self.alr_floor);
        }
        out
    }

    pub fn alr_of(&self, f: Fault) -> f64 {
        self.alr[f.index()]
    }

    pub fn envelope_of(&self, f: Fault) -> f64 {
        self.envelope[f.index()]
    }

    /// Whether hypothesis `i`'s envelope score, resting on `lines` lines, could raise its
    /// alarm: at least the alarm's lines and the witness's `min_lines`.
    pub fn envelope_judged(&self, i: usize, lines: usize, min_lines: usize) -> bool {
        lines >= min_lines.max(1).max(self.envelope_lines[i])
    }
}

/// A learnt level from one hypothesis's leave-one-out scores, with their location (median);
/// `None` when the healthy records could not assess it at all.
fn level(scores: &[Option<f64>], config: &AlarmConfig, floor: f64) -> Option<(f64, f64)> {
    if scores.iter().all(Option::is_none) {
        return None;
    }
    let x: Vec<f64> = scores.iter().map(|s| s.unwrap_or(0.0)).collect();
    let m = median(&x);
    let mean_abs_dev = x.iter().map(|v| (v - m).abs()).sum::<f64>() / x.len() as f64;
    let scale = (1.2533 * mean_abs_dev).max(config.relative_scale * m);
    Some(((m + config.k * scale).max(floor), m))
}

/// The alarm of hypothesis `i`'s total log change (score × lines), learnt as the scores' own
/// alarm is; 0 where the spread kept no line counts or never assessed `i`.
fn healthy_total_alarm(spread: &HealthySpread, i: usize, config: &AlarmConfig) -> f64 {
    let (scores, lines) = (&spread.alr[i], &spread.alr_lines[i]);
    if lines.len() != scores.len() {
        return 0.0;
    }
    let totals: Vec<Option<f64>> = scores
        .iter()
        .zip(lines)
        .map(|(s, &n)| s.map(|v| v * n as f64))
        .collect();
    level(&totals, config, config.alr_floor).map_or(0.0, |(a, _)| a)
}

/// One witness's learnt levels: each hypothesis's from its leave-one-out scores, or the floor
/// on `silent_lines_factor` times the lines where the healthy records never assessed it.
fn learn(
    levels: &mut [f64; 3],
    lines: &mut [usize; 3],
    scores: &[Vec<Option<f64>>; 3],
    floor: f64,
    config: &AlarmConfig,
) -> [f64; 3] {
    let mut locations = [0.0; 3];
    for i in 0..3 {
        match level(&scores[i], config, floor) {
            Some((a, m)) => {
                levels[i] = a;
                locations[i] = m;
            }
            None => {
                levels[i] = floor;
                lines[i] = lines[i].saturating_mul(config.silent_lines_factor.max(1));
            }
        }
    }
    locations
}

/// The alarms a record is judged against: learnt from `spread` (of a baseline of
/// `baseline_records` records) when it holds at least `min_records` records and learning is
/// on, else the fixed levels. The second value says why the fixed levels serve when learning
/// was wanted.
pub fn alarms(
    spread: Option<&HealthySpread>,
    baseline_records: usize,
    config: &AlarmConfig,
    fixed: Alarms,
) -> (Alarms, Option<String>) {
    if !config.learn || (config.fixed_alr && config.fixed_envelope) {
        return (fixed, None);
    }
    let records = spread.map_or(baseline_records, HealthySpread::records);
    let Some(spread) = spread.filter(|_| records >= config.min_records) else {
        return (
            fixed,
            Some(format!(
                "the baseline has {records} healthy record{}, fewer than the {} needed to learn \
                 alarm levels from its spread: the fixed levels serve (alarm {}, envelope {})",
                if records == 1 { "" } else { "s" },
                config.min_records,
                fixed.alr[0],
                fixed.envelope[0]
            )),
        );
    };
    let mut out = fixed;
    out.records = records;
    if !config.fixed_alr {
        out.alr_source = AlarmSource::Baseline;
        out.alr_location = learn(
            &mut out.alr,
            &mut out.alr_lines,
            &spread.alr,
            config.alr_floor,
            config,
        );
        out.alr_floor = config.alr_floor;
        for i in 0..3 {
            out.alr_healthy_lines[i] = spread.alr_lines[i].iter().copied().max().unwrap_or(0);
            out.alr_total[i] = healthy_total_alarm(spread, i, config);
        }
    }
    if !config.fixed_envelope {
        out.envelope_source = AlarmSource::Baseline;
        let (levels, lines) = (&mut out.envelope, &mut out.envelope_lines);
        learn(
            levels,
            lines,
            &spread.envelope,
            config.envelope_floor,
            config,
        );
    }
    (out, None)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spread(alr: [&[Option<f64>]; 3], envelope: [&[Option<f64>]; 3]) -> HealthySpread {
        HealthySpread {
            alr: alr.map(<[Option<f64>]>::to_vec),
            envelope: envelope.map(<[Option<f64>]>::to_vec),
            alr_lines: Default::default(),
        }
    }

    const FIXED: Alarms = Alarms {
        alr: [0.2; 3],
        envelope: [0.5; 3],
        alr_lines: [3; 3],
        envelope_lines: [2; 3],
        alr_source: AlarmSource::Fixed,
        envelope_source: AlarmSource::Fixed,
        records: 0,
        alr_location: [0.0; 3],
        alr_healthy_lines: [0; 3],
        alr_floor: 0.0,
        alr_total: [0.0; 3],
    };

    #[test]
    fn the_level_is_the_median_plus_k_robust_scales() {
        let c = AlarmConfig::default();
        // Median 0.02, deviations 0.01, 0, 0.08: scale 1.2533 · 0.03 = 0.0376 > 1 · 0.02.
        let s = spread(
            [
                &[Some(0.01), Some(0.02), Some(0.10)],
                &[None; 3],
                &[None; 3],
            ],
            [&[Some(0.1), Some(0.12), Some(0.14)], &[None; 3], &[None; 3]],
        );
        let (a, warn) = alarms(Some(&s), 3, &c, FIXED);
        assert!(warn.is_none());
        assert!(
            (a.alr[0] - (0.02 + 3.0 * 1.2533 * 0.03)).abs() < 1e-12,
            "{a:?}"
        );
        // Envelope: scale 1.2533 · 0.0133 = 0.0167 < 1 · 0.12, so the relative guard.
        assert!((a.envelope[0] - (0.12 + 3.0 * 0.12)).abs() < 1e-12, "{a:?}");
        assert_eq!(
            (a.alr_source, a.envelope_source),
            (AlarmSource::Baseline, AlarmSource::Baseline)
        );
        assert_eq!(a.records, 3);
    }

    /// The rig's planet: healthy scores on at most 14 lines, a fault's on 100. The alarm's
    /// spread part shrinks by √(14/100); a score on no more lines than the healthy ones keeps
    /// the learnt alarm, and nothing goes under the floor.
    #[test]
    fn a_score_on_more_lines_than_the_healthy_ones_meets_a_tighter_alarm() {
        let c = AlarmConfig::default();
        let mut s = spread(
            [&[None; 3], &[None; 3], &[Some(0.2), Some(0.24), Some(0.3)]],
            [&[None; 3], &[None; 3], &[None; 3]],
        );
        s.alr_lines = [vec![0; 3], vec![0; 3], vec![9, 14, 12]];
        let (a, _) = alarms(Some(&s), 3, &c, FIXED);
        let learnt = a.alr[2];
        assert!((learnt - 0.24 * 4.0).abs() < 1e-12, "{a:?}");
        assert_eq!((a.alr_location[2], a.alr_healthy_lines[2]), (0.24, 14));
        let many = a.for_lines([0, 0, 100]);
        let want = 0.24 + (learnt - 0.24) * (14.0f64 / 100.0).sqrt();
        assert!((many.alr[2] - want).abs() < 1e-12, "{many:?}");
        assert_eq!(a.for_lines([0, 0, 14]), a);
        assert_eq!(a.for_lines([0, 0, 3]), a);
        // Hypotheses the healthy records never assessed stay at the floor.
        assert_eq!(many.alr[..2], a.alr[..2]);
        // A baseline saved before the lines were kept learns the same alarms, never shrunk.
        s.alr_lines = Default::default();
        let (old, _) = alarms(Some(&s), 3, &c, FIXED);
        assert_eq!(old.for_lines([0, 0, 100]), old);
        // Never under the floor.
        let tight = Alarms {
            alr_location: [0.0; 3],
            ..a
        };
        assert!(tight.for_lines([0, 0, 100_000]).alr[2] >= c.alr_floor);
    }

    /// The rig's planet as `baseline build` learnt it on seed 8: scores 0.253, 0.176, 0.243,
    /// each on 16 lines. The total's alarm is learnt from the totals as a score's is from the
    /// scores; nothing is learnt without line counts or where no healthy record assessed
    /// the hypothesis.
    #[test]
    fn the_totals_alarm_is_learnt_from_the_healthy_totals() {
        let c = AlarmConfig::default();
        let mut s = spread(
            [
                &[None; 3],
                &[Some(0.05), None, Some(0.1)],
                &[Some(0.253), Some(0.176), Some(0.243)],
            ],
            [&[None; 3], &[None; 3], &[None; 3]],
        );
        s.alr_lines = [vec![0; 3], vec![2, 0, 4], vec![16, 16, 16]];
        let (a, _) = alarms(Some(&s), 3, &c, FIXED);
        // Totals 4.048, 2.816, 3.888: median 3.888, mean deviation 0.4107 · 1.2533 under the
        // median, so 4 times the median.
        assert!((a.alr_total[2] - 4.0 * 0.243 * 16.0).abs() < 1e-9, "{a:?}");
        // The sun: totals 0.1, 0 (not assessed), 0.4; median 0.1, mean deviation 0.4 / 3.
        assert!(
            (a.alr_total[1] - (0.1 + 1.2533 * 0.4)).abs() < 1e-12,
            "{a:?}"
        );
        assert_eq!(a.alr_total[0], 0.0);
        s.alr_lines = Default::default();
        assert_eq!(alarms(Some(&s), 3, &c, FIXED).0.alr_total, [0.0; 3]);
        assert_eq!(FIXED.alr_total, [0.0; 3]);
    }

    /// Three records that agree by chance must not give a razor-thin alarm: the relative
    /// scale and the floor hold it up.
    #[test]
    fn a_spread_that_agrees_by_chance_is_guarded() {
        let c = AlarmConfig::default();
        let s = spread(
            [&[Some(0.06); 3], &[Some(0.01); 3], &[Some(0.0); 3]],
            [&[Some(0.2); 3], &[None; 3], &[None; 3]],
        );
        let (a, _) = alarms(Some(&s), 3, &c, FIXED);
        assert!(
            (a.alr[0] - 0.06 * 4.0).abs() < 1e-12,
            "relative scale: {a:?}"
        );
        assert_eq!(a.alr[1], 0.1, "floor");
        assert_eq!(a.alr[2], 0.1, "floor");
        assert!((a.envelope[0] - 0.8).abs() < 1e-12);
        assert_eq!(
            a.alr_lines,
            [3, 3, 3],
            "assessed hypotheses keep the usual minimum"
        );
        // Silent hypotheses: the floor, on twice the lines.
        assert_eq!(a.envelope[1], 0.25);
        assert_eq!(a.envelope_lines, [2, 4, 4]);
        // An outlier in the spread raises the level rather than being averaged away.
        let s = spread(
            [
                &[Some(0.03), Some(0.04), Some(0.30)],
                &[None; 3],
                &[None; 3],
            ],
            [&[None; 3], &[None; 3], &[None; 3]],
        );
        let (a, _) = alarms(Some(&s), 3, &c, FIXED);
        assert!(a.alr[0] > 0.3, "{a:?}");
    }

    #[test]
    fn too_few_records_or_an_override_keep_the_fixed_levels() {
        let c = AlarmConfig::default();
        let s = spread([&[Some(0.05); 2], &[None; 2], &[None; 2]], [&[None; 2]; 3]);
        let (a, warn) = alarms(Some(&s), 3, &c, FIXED);
        assert_eq!(a, FIXED);
        assert!(warn.unwrap().contains("2 healthy records"));
        let (a, warn) = alarms(None, 0, &c, FIXED);
        assert_eq!(a, FIXED);
        assert!(warn.unwrap().contains("0 healthy records"));
        let s = spread([&[Some(0.05); 3], &[None; 3], &[None; 3]], [&[None; 3]; 3]);
        let fixed_alr = AlarmConfig {
            fixed_alr: true,
            ..c
        };
        let (a, _) = alarms(Some(&s), 3, &fixed_alr, FIXED);
        assert_eq!(a.alr, FIXED.alr);
        assert_eq!(a.alr_source, AlarmSource::Fixed);
        assert_eq!(a.envelope, [0.25; 3], "the envelope still learns");
        let off = AlarmConfig { learn: false, ..c };
        assert_eq!(alarms(Some(&s), 3, &off, FIXED), (FIXED, None));
    }

    /// Each factor finite but their product past f64: refused by key, and at the largest
    /// allowed factors the learnt level stays finite.
    #[test]
    fn factors_whose_product_overflows_the_alarm_are_refused() {
        let ok = AlarmConfig::default();
        let huge = AlarmConfig {
            k: 1e300,
            relative_scale: 1e300,
            ..ok
        };
        let e = huge.validate().unwrap_err().to_string();
        assert!(e.contains("`alarms.k`") && e.contains("overflow"), "{e}");
        let e = AlarmConfig { k: 3.0, ..huge }
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("`alarms.relative_scale`"), "{e}");
        let top = AlarmConfig {
            k: MAX_FACTOR,
            relative_scale: MAX_FACTOR,
            ..ok
        };
        top.validate().unwrap();
        let (a, _) = level(&[Some(1e3), Some(2e3), Some(3e3)], &top, 0.1).unwrap();
        assert!(a.is_finite() && a > 1e12, "{a}");
    }

    #[test]
    fn bad_settings_are_refused() {
        let ok = AlarmConfig::default();
        ok.validate().unwrap();
        for bad in [
            AlarmConfig { k: 0.0, ..ok },
            AlarmConfig {
                min_records: 2,
                ..ok
            },
            AlarmConfig {
                alr_floor: f64::NAN,
                ..ok
            },
            AlarmConfig {
                relative_scale: -1.0,
                ..ok
            },
            AlarmConfig {
                silent_lines_factor: 1001,
                ..ok
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_huge_line_minimum_saturates() {
        // A hypothesis the healthy records never assessed multiplies its minimum of lines.
        let s = spread([&[None; 3], &[None; 3], &[None; 3]], [&[None; 3]; 3]);
        let fixed = Alarms::fixed(0.2, usize::MAX, 0.5, usize::MAX);
        let (a, _) = alarms(Some(&s), 3, &AlarmConfig::default(), fixed);
        assert_eq!(a.alr_lines, [usize::MAX; 3]);
    }
}
