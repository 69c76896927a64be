//! The record's level against the baseline's: what eq 6 takes for granted. The ALR compares
//! line magnitudes, so records and baseline must share the unit, the sensor's gain and the
//! operating point; and the combs must sit on the record's lines, which a wrong speed or
//! sample rate moves them off. Either failure raises every ALR alike and reads as a fault.
//!
//! Two medians tell them from a fault, which changes some lines and leaves the rest:
//! - the **strong lines**: over the baseline's strongest lines (the healthy mesh pattern), the
//!   record's magnitude against the baseline's. A gain shifts them all; combs off the record's
//!   lines find them gone (an absent line counts at its detection limit, an upper bound);
//! - the **floor**: over all lines, the record's detection limit against the baseline's. A gain
//!   shifts it too; a wrong speed does not.

use crate::method::comb::LineMeasure;
use crate::method::spectrum::{median, quantile};

/// How many of the baseline's strongest lines the strong-line level is taken over.
pub const STRONG_LINES: usize = 12;

/// A record's levels against the baseline's, in dB (20·log10 of the amplitude ratio).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelChange {
    /// Median over the baseline's strongest lines of the record's level there.
    pub strong_db: f64,
    /// Median over the lines of the record's detection limit against the baseline's.
    pub floor_db: f64,
    /// How far the strong lines' changes spread: their interquartile range. A gain moves
    /// every line alike; a fault moves some lines and not others.
    pub strong_spread_db: f64,
    /// The strong lines the first median is taken over.
    pub strong_lines: usize,
}

fn db(ratio: f64) -> f64 {
    20.0 * ratio.log10()
}

/// The levels of `record` against `baseline` over the distinct lines `distinct` (indices in
/// both flat line arrays). None when the baseline has no line present to compare.
pub fn level_change(
    distinct: &[usize],
    record: &[LineMeasure],
    baseline: &[LineMeasure],
) -> Option<LevelChange> {
    let pairs = || {
        distinct
            .iter()
            .filter_map(|&i| Some((record.get(i)?, baseline.get(i)?)))
    };
    let mut strong: Vec<(&LineMeasure, &LineMeasure)> = pairs()
        .filter(|(a, b)| b.present() && b.magnitude.is_finite() && a.limit.is_finite())
        .collect();
    if strong.is_empty() {
        return None;
    }
    strong.sort_by(|x, y| y.1.magnitude.total_cmp(&x.1.magnitude));
    strong.truncate(STRONG_LINES);
    let strong_db: Vec<f64> = strong
        .iter()
        .map(|(a, b)| {
            let a = if a.present() { a.magnitude } else { a.limit };
            db(a.max(f64::MIN_POSITIVE) / b.magnitude)
        })
        .collect();
    let floor_db: Vec<f64> = pairs()
        .filter(|(a, b)| a.limit > 0.0 && b.limit > 0.0)
        .map(|(a, b)| db(a.limit / b.limit))
        .filter(|d| d.is_finite())
        .collect();
    Some(LevelChange {
        strong_db: median(&strong_db),
        floor_db: median(&floor_db),
        strong_spread_db: quantile(&strong_db, 0.75) - quantile(&strong_db, 0.25),
        strong_lines: strong_db.len(),
    })
}

/// Where a record's levels stop it being compared with the baseline (`[screen]`
/// `missing_lines_db` and `gain_change_db`, [`crate::method::screen::ScreenConfig`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelLimits {
    /// The baseline's strongest lines count as missing when they stand this far under the
    /// baseline's, and as far under the floor's change (medians, dB).
    pub missing_db: f64,
    /// Lines and floor shifted together by this much or more, every strong line alike
    /// (within [`ALIKE_DB`]), are another unit or gain (dB).
    pub gain_db: f64,
}

/// Strong lines whose changes spread less than this (interquartile, dB), and stand this near
/// the floor's, moved alike: a gain. A fault moves its own lines, not the others.
pub const ALIKE_DB: f64 = 3.0;

/// Why the record cannot be judged against the baseline, when its levels say so: every
/// level shifted alike (another unit or gain), or the baseline's strongest lines missing
/// where the combs read (the speed, the sample rate or the gearbox is not the record's).
pub fn check(level: &LevelChange, rpm_found: f64, limits: &LevelLimits) -> Result<(), String> {
    let LevelChange {
        strong_db,
        floor_db,
        strong_spread_db,
        strong_lines,
    } = *level;
    let alike = strong_spread_db < ALIKE_DB && (strong_db - floor_db).abs() < ALIKE_DB;
    if floor_db.abs() >= limits.gain_db && alike {
        return Err(format!(
            "its lines and noise floor stand {:+.0} dB against the baseline's (×{:.3} in \
             amplitude, medians over {strong_lines} lines): the records and the baseline \
             differ in unit or sensor gain, and the ALR would read every line as changed; \
             scale one of them to the other's unit ([screen] gain_change_db = {:?} dB)",
            strong_db.round() + 0.0,
            10f64.powf(strong_db / 20.0),
            limits.gain_db
        ));
    }
    if strong_db <= -limits.missing_db && strong_db - floor_db <= -limits.missing_db {
        return Err(format!(
            "the baseline's strongest lines are missing at the speed found ({rpm_found:.1} \
             rpm): they stand {:.0} dB under the baseline's, the noise floor at {:+.0} dB \
             (medians over {strong_lines} lines): the given speed or sample rate is wrong, the \
             speed varies within the record more than tracking followed, or the record is of \
             another gearbox ([screen] missing_lines_db = {:?} dB)",
            -strong_db,
            floor_db.round() + 0.0,
            limits.missing_db
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(magnitude: f64, limit: f64) -> LineMeasure {
        LineMeasure {
            magnitude,
            limit,
            half_width: 1,
        }
    }

    fn baseline() -> Vec<LineMeasure> {
        (0..40)
            .map(|i| {
                if i % 3 == 0 {
                    line(0.0, 0.01)
                } else {
                    line(1.0 + i as f64, 0.01)
                }
            })
            .collect()
    }

    fn all(n: usize) -> Vec<usize> {
        (0..n).collect()
    }

    #[test]
    fn a_gain_shifts_both_levels_by_its_decibels() {
        let b = baseline();
        let a: Vec<LineMeasure> = b
            .iter()
            .map(|l| line(l.magnitude * 10.0, l.limit * 10.0))
            .collect();
        let l = level_change(&all(40), &a, &b).unwrap();
        assert!((l.strong_db - 20.0).abs() < 1e-9, "{l:?}");
        assert!((l.floor_db - 20.0).abs() < 1e-9, "{l:?}");
        assert!(l.strong_spread_db.abs() < 1e-9, "{l:?}");
        assert_eq!(l.strong_lines, STRONG_LINES);
    }

    #[test]
    fn a_fault_on_some_lines_leaves_the_levels() {
        let b = baseline();
        // Every fourth line raised tenfold, the strongest among them.
        let a: Vec<LineMeasure> = b
            .iter()
            .enumerate()
            .map(|(i, l)| match i % 4 {
                0 => line(l.magnitude.max(0.5) * 10.0, l.limit),
                _ => *l,
            })
            .collect();
        let l = level_change(&all(40), &a, &b).unwrap();
        assert!(l.strong_db.abs() < 1e-9, "{l:?}");
        assert!(l.floor_db.abs() < 1e-9, "{l:?}");
    }

    #[test]
    fn combs_off_the_lines_find_the_strong_lines_gone_at_the_same_floor() {
        let b = baseline();
        let a: Vec<LineMeasure> = b.iter().map(|l| line(0.0, l.limit)).collect();
        let l = level_change(&all(40), &a, &b).unwrap();
        // The strongest baseline lines (40 down to 29) against a limit of 0.01.
        assert!(l.strong_db < -60.0, "{l:?}");
        assert!(l.floor_db.abs() < 1e-9, "{l:?}");
    }

    fn level(strong_db: f64, floor_db: f64) -> LevelChange {
        LevelChange {
            strong_db,
            floor_db,
            strong_spread_db: 0.5,
            strong_lines: 12,
        }
    }

    #[test]
    fn faults_pass_the_check_and_a_wrong_speed_or_unit_does_not() {
        let limits = crate::method::screen::ScreenConfig::default()
            .level_limits()
            .unwrap();
        // The paper box's large ring fault, large sun fault and a healthy record.
        for ok in [
            level(9.5, 7.4),
            level(-0.3, 1.2),
            level(0.0, 0.0),
            level(6.0, 6.0),
        ] {
            assert_eq!(check(&ok, 913.0, &limits), Ok(()), "{ok:?}");
        }
        // A louder floor with the lines where they were is a noisy record, not a unit.
        assert_eq!(check(&level(0.0, 20.0), 913.0, &limits), Ok(()));
        let speed = check(&level(-20.0, 0.0), 899.2, &limits).unwrap_err();
        assert!(
            speed.contains("missing at the speed found (899.2 rpm)"),
            "{speed}"
        );
        assert!(speed.contains("stand 20 dB under"), "{speed}");
        for (db, ratio) in [(20.0, "×10.000"), (-60.0, "×0.001")] {
            let unit = check(&level(db, db), 913.0, &limits).unwrap_err();
            assert!(unit.contains("unit or sensor gain"), "{unit}");
            assert!(unit.contains(ratio), "{unit}");
        }
        // A fault's own lines rise unevenly, with the floor where a fault raises it too.
        let fault = LevelChange {
            strong_spread_db: 8.0,
            ..level(17.0, 15.5)
        };
        assert_eq!(check(&fault, 913.0, &limits), Ok(()));
        assert!(check(&level(17.0, 15.5), 913.0, &limits).is_err());
        assert_eq!(check(&level(20.0, 16.0), 913.0, &limits), Ok(()));
        // Just inside the limits.
        assert_eq!(check(&level(-9.9, 0.0), 913.0, &limits), Ok(()));
        assert_eq!(check(&level(14.9, 14.9), 913.0, &limits), Ok(()));
    }

    #[test]
    fn no_line_present_in_the_baseline_gives_no_level() {
        let b: Vec<LineMeasure> = (0..5).map(|_| line(0.0, 0.01)).collect();
        assert_eq!(level_change(&all(5), &b, &b), None);
        // Indices past either array are left out, never read.
        assert_eq!(level_change(&[7, 9], &b, &b), None);
    }
}
