//! The record screen: records whose samples show that the sensor saturated (clipping) or that
//! the signal was lost (dropouts: runs of one held value, zeros or not) are refused before any
//! transform. Either spreads the mesh lines over their neighbours, and the combs then read
//! confident faults in healthy records (sweep 22: 50 % clipping, or 7.6 % of a record in runs
//! of zeros, named healthy records ring or planet faults).
//!
//! - **Clipped**: samples at the record's maximum or minimum, where that value holds more
//!   than twice the samples of the next value inward (and at least 3). Saturation piles the
//!   tail of the distribution onto the rail, often as single samples: records of a few
//!   samples per mesh period, with noise, clipped at half their peak (sweep 22) hold 8-10 %
//!   of their samples at the rails, 1.7-3 % in flat runs of 2 or more and under 0.01 % in
//!   runs of 3. An unclipped float record meets each extreme once or twice.
//! - **Dropped out**: samples in runs of at least `dropout_run` identical consecutive values,
//!   whatever the value.
//!
//! Clipping is reported first when both apply: samples piled at the record's extremes are
//! the sensor's limit, however long their runs.
//!
//! The cost is one vectorised pass ([`survey`]), fused with the sum that the mean removal
//! takes anyway: the extremes, how many samples sit at each, and how many samples equal the
//! one before them. Clean float vibration has one sample at each extreme and almost no equal
//! neighbours, while a clipped record has many samples at its extremes and a dropped-out one
//! many equal neighbours (a run of `L` samples holds `L − 1`), so the run-by-run pass
//! ([`screen`]) runs only where one of them could reach its limit (int16 records of few
//! counts, corrupted records).

use serde::{Deserialize, Serialize};
use wide::{f32x8, i32x8, CmpEq};

use crate::error::{Error, Result};
use crate::method::spectrum::Sample;

/// Shortest `dropout_run` accepted: runs of 2 are ordinary in integer records.
const MIN_DROPOUT_RUN: usize = 3;

/// The longest `dropout_run` accepted (a longer one is a setting that checks nothing).
const MAX_DROPOUT_RUN: usize = 1 << 24;

/// `[screen]` in the settings TOML. Defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ScreenConfig {
    /// Screen the records at all; default true.
    pub enabled: bool,
    /// Largest fraction of a record's samples that may sit clipped at its extremes; default
    /// 0.01.
    pub max_clipped: f64,
    /// Largest fraction of a record's samples that may lie in runs of identical values of at
    /// least `dropout_run` samples; default 0.01.
    pub max_dropout: f64,
    /// Shortest run of identical values that counts as a dropout; default 16.
    pub dropout_run: usize,
    /// After measuring: a record whose lines and noise floor all moved alike by this much
    /// or more against the baseline's is refused as another unit or sensor gain
    /// ([`crate::method::level`]); default 15 dB, `inf` never refuses.
    pub gain_change_db: f64,
    /// After measuring: a record at whose speed the baseline's strongest lines stand this
    /// far under the baseline's, and as far under the floor's change, is refused (its combs
    /// sit beside the lines); default 10 dB, `inf` never refuses.
    pub missing_lines_db: f64,
}

impl Default for ScreenConfig {
    fn default() -> Self {
        ScreenConfig {
            enabled: true,
            max_clipped: 0.01,
            max_dropout: 0.01,
            dropout_run: 16,
            // Faults seen so far raise strong lines unevenly (up to +10 dB in median, the
            // paper box's large ring fault) and lower none by much; combs beside the lines (a
            // speed 2 % off) lose them by 4-36 dB in median; a g/m·s⁻² mix-up shifts every
            // line by 20 dB.
            gain_change_db: 15.0,
            missing_lines_db: 10.0,
        }
    }
}

impl ScreenConfig {
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("screen.max_clipped", self.max_clipped),
            ("screen.max_dropout", self.max_dropout),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(Error::parameter(
                    name,
                    format!("{v} is not a fraction of the samples in 0..=1"),
                ));
            }
        }
        if !(MIN_DROPOUT_RUN..=MAX_DROPOUT_RUN).contains(&self.dropout_run) {
            return Err(Error::parameter(
                "screen.dropout_run",
                format!(
                    "{} is not in {MIN_DROPOUT_RUN}..={MAX_DROPOUT_RUN}: shorter runs of \
                     equal values are ordinary in integer records",
                    self.dropout_run
                ),
            ));
        }
        for (name, v) in [
            ("screen.gain_change_db", self.gain_change_db),
            ("screen.missing_lines_db", self.missing_lines_db),
        ] {
            // Under ALIKE_DB a change could not be told from the spread it is judged by.
            if !(v >= crate::method::level::ALIKE_DB) {
                return Err(Error::parameter(
                    name,
                    format!(
                        "{v} dB is not at least {} dB (inf turns the check off)",
                        crate::method::level::ALIKE_DB
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The level checks' limits, or none with the screen off.
    pub fn level_limits(&self) -> Option<crate::method::level::LevelLimits> {
        self.enabled.then_some(crate::method::level::LevelLimits {
            missing_db: self.missing_lines_db,
            gain_db: self.gain_change_db,
        })
    }
}

/// What one pass over a record tells the screen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Survey {
    /// The samples' sum, bit for bit as [`crate::method::spectrum::sum`] takes it (the mean
    /// the transform removes); non-finite when a sample is.
    pub sum: f64,
    /// Extremes of the samples, and how many samples sit at each (meaningless when `sum` is
    /// not finite).
    pub min: f32,
    pub max: f32,
    pub at_min: usize,
    pub at_max: usize,
    /// Samples equal to the one before them.
    pub equal_neighbours: usize,
}

/// Samples per f32 run of the sum (as in `spectrum::sum`).
const RUN: usize = crate::method::spectrum::SUM_RUN;

/// The sum, extremes (with their counts) and equal-neighbour count of a record in one pass
/// over memory, in explicit 8-lane vectors (`wide`): written as plain lane arrays, the
/// compares and selects compiled to shuffles and masks, and the survey cost 2.8 ms a 2^20
/// record where the sum alone takes 0.3 (BENCHMARKS, twenty-fourth pass). The samples at each
/// extreme are counted at the end, in the runs of 1024 whose own extreme it is: one or two
/// runs in clean vibration.
pub fn survey<S: Sample>(signal: &[S]) -> Survey {
    let mut whole = Survey {
        // As `Iterator::sum` of f64 starts: an empty record's sum is -0.
        sum: -0.0,
        min: f32::INFINITY,
        max: f32::NEG_INFINITY,
        at_min: 0,
        at_max: 0,
        equal_neighbours: 0,
    };
    // The runs holding the extreme so far.
    let (mut min_runs, mut max_runs) = (Vec::new(), Vec::new());
    let mut converted = [0.0f32; RUN];
    let mut before: Option<f32> = None;
    for (j, run) in signal.chunks(RUN).enumerate() {
        let run = as_f32s(run, &mut converted);
        let part = survey_run(run, before);
        // The sum's arithmetic is `spectrum::sum`'s, in the same order: the mean must not move.
        whole.sum += part.sum;
        // Ties keep the earlier value (lane order, then run order).
        if part.min < whole.min {
            whole.min = part.min;
            min_runs.clear();
        }
        if part.min == whole.min {
            min_runs.push(j);
        }
        if part.max > whole.max {
            whole.max = part.max;
            max_runs.clear();
        }
        if part.max == whole.max {
            max_runs.push(j);
        }
        whole.equal_neighbours += part.equal_neighbours;
        before = run.last().copied();
    }
    let count_at = |runs: &[usize], v: f32, converted: &mut [f32; RUN]| -> usize {
        runs.iter()
            .map(|&j| {
                let run = &signal[j * RUN..((j + 1) * RUN).min(signal.len())];
                count_of(as_f32s(run, converted), v)
            })
            .sum()
    };
    whole.at_min = count_at(&min_runs, whole.min, &mut converted);
    whole.at_max = count_at(&max_runs, whole.max, &mut converted);
    whole
}

/// A run of samples as f32: themselves, or converted into `buffer`.
fn as_f32s<'a, S: Sample>(run: &'a [S], buffer: &'a mut [f32; RUN]) -> &'a [f32] {
    match S::as_f32s(run) {
        Some(samples) => samples,
        None => {
            for (c, v) in buffer.iter_mut().zip(run) {
                *c = v.to_f32();
            }
            &buffer[..run.len()]
        }
    }
}

/// Eight samples as a vector.
#[inline(always)]
fn lanes(x: &[f32]) -> f32x8 {
    f32x8::new(x.try_into().expect("eight samples"))
}

/// The total of an equal-lanes count (a compare's mask is all ones, -1 as an integer).
fn lane_total(n: i32x8) -> usize {
    n.to_array().iter().map(|&c| c as usize).sum()
}

/// [`survey`] of one run, whose samples follow `before` (the previous run's last sample),
/// without the extremes' counts.
fn survey_run(run: &[f32], before: Option<f32>) -> Survey {
    let blocks = run.chunks_exact(8);
    let rest = blocks.remainder();
    // The sum's lanes (`spectrum::run_sum`'s, lane by lane), the extremes, and each sample
    // against the one before it (past the first block; its loads hit the same lines).
    // `v < e ? v : e` keeps the earlier value on ties and passes over NaN (the sum tells of
    // those).
    let mut total = f32x8::splat(0.0);
    let (mut lo, mut hi) = (f32x8::splat(f32::INFINITY), f32x8::splat(f32::NEG_INFINITY));
    let mut equal = i32x8::splat(0);
    for (k, b) in blocks.enumerate() {
        let v = lanes(b);
        total += v;
        lo = v.fast_min(lo);
        hi = v.fast_max(hi);
        if k > 0 {
            let i = 8 * k;
            let mask = v.cmp_eq(lanes(&run[i - 1..i + 7]));
            equal -= bytemuck::cast::<f32x8, i32x8>(mask);
        }
    }
    let sum = crate::method::spectrum::run_total(total.to_array(), rest);
    let min = lo
        .to_array()
        .into_iter()
        .chain(rest.iter().copied())
        .fold(f32::INFINITY, |e, v| if v < e { v } else { e });
    let max = hi
        .to_array()
        .into_iter()
        .chain(rest.iter().copied())
        .fold(f32::NEG_INFINITY, |e, v| if v > e { v } else { e });
    // The pairs the loop left: the seam with `before`, the first block's and the tail's.
    let first = run.len().min(8);
    let tail_from = (run.len() - rest.len()).max(first);
    let equal_pairs =
        |from: usize, to: usize| (from.max(1)..to).filter(|&i| run[i] == run[i - 1]).count();
    let seam = match (before, run.first()) {
        (Some(b), Some(&a)) => (a == b) as usize,
        _ => 0,
    };
    let equal_neighbours =
        lane_total(equal) + seam + equal_pairs(0, first) + equal_pairs(tail_from, run.len());
    Survey {
        sum,
        min,
        max,
        at_min: 0,
        at_max: 0,
        equal_neighbours,
    }
}

/// How many samples of `run` equal `v`, in eight lanes.
fn count_of(run: &[f32], v: f32) -> usize {
    let blocks = run.chunks_exact(8);
    let tail = blocks.remainder().iter().filter(|&&x| x == v).count();
    let at = f32x8::splat(v);
    let mut n = i32x8::splat(0);
    for b in blocks {
        n -= bytemuck::cast::<f32x8, i32x8>(lanes(b).cmp_eq(at));
    }
    lane_total(n) + tail
}

/// A record's sum (as [`crate::method::spectrum::sum`] takes it) and the screen's verdict on
/// it, from one pass; the verdict is `Ok` for non-finite samples, which are refused apart.
/// Both backends take them from here, so that they refuse the same records.
pub fn sum_and_screen<S: Sample>(
    config: &ScreenConfig,
    signal: &[S],
) -> (f64, std::result::Result<(), String>) {
    if !config.enabled {
        return (crate::method::spectrum::sum(signal), Ok(()));
    }
    let s = survey(signal);
    (s.sum, screen(config, signal, &s))
}

/// The reason to refuse a record of finite samples, from its [`survey`]; `Ok` when it passes
/// or the screen is off. A constant record passes: the spectrum says it has no vibration.
pub fn screen<S: Sample>(
    config: &ScreenConfig,
    signal: &[S],
    survey: &Survey,
) -> std::result::Result<(), String> {
    let n = signal.len() as f64;
    if !config.enabled || signal.is_empty() || !survey.sum.is_finite() || survey.min == survey.max {
        return Ok(());
    }
    // Clipped samples are samples at the extremes, and a dropout of L ≥ dropout_run = r
    // samples holds L − 1 ≥ L·(r − 1)/r equal neighbours: under both bounds no limit is
    // passed, and the run-by-run pass is not needed.
    let r = config.dropout_run as f64;
    let could_clip = (survey.at_min + survey.at_max) as f64 > config.max_clipped * n;
    let could_drop = survey.equal_neighbours as f64 * r / (r - 1.0) > config.max_dropout * n;
    if !could_clip && !could_drop {
        return Ok(());
    }
    let runs = Runs::of(signal, survey, config.dropout_run);
    let piled = |at: usize, next: usize| at >= 3 && at > PILE * next;
    let low = piled(survey.at_min, runs.above_min.1);
    let high = piled(survey.at_max, runs.below_max.1);
    let clipped = (low as usize * survey.at_min + high as usize * survey.at_max) as f64 / n;
    if clipped > config.max_clipped {
        let at = match (low, high) {
            (true, true) => format!(
                "the record's extremes ({} and {})",
                value(survey.min),
                value(survey.max)
            ),
            (true, false) => format!("the record's minimum ({})", value(survey.min)),
            _ => format!("the record's maximum ({})", value(survey.max)),
        };
        return Err(format!(
            "clipped: {} of the samples sit flat at {at}: the sensor or its amplifier \
             saturated (more than `[screen] max_clipped` {} allows)",
            percent(clipped),
            percent(config.max_clipped)
        ));
    }
    let dropped = runs.dropped as f64 / n;
    if dropped > config.max_dropout {
        let (start, len, v) = runs.longest;
        let count = match runs.dropouts {
            1 => "1 run".to_string(),
            k => format!("{k} runs"),
        };
        return Err(format!(
            "drops out: {} of the samples lie in {count} of identical values (the longest {len} \
             samples at {}, from sample {start}): a lost connection, a held value or a signal \
             under the converter's resolution (more than `[screen] max_dropout` {} allows)",
            percent(dropped),
            value(v),
            percent(config.max_dropout)
        ));
    }
    Ok(())
}

/// An extreme counts as clipped when it holds more than this many times the samples of the
/// next value inward. Saturation piles the tail of the distribution onto the rail; an
/// unclipped float record meets its extremes once, and integer counts hold no more samples
/// at their extremes than next to them (a quantised sine's last level about 1.4 times).
const PILE: usize = 2;

/// The runs of identical values of a record, and the values next to its extremes.
#[derive(Debug)]
struct Runs {
    /// Samples in runs of at least the dropout length, and how many such runs.
    dropped: usize,
    dropouts: usize,
    /// The longest such run: its first sample, its length and its value.
    longest: (usize, usize, f32),
    /// The largest value under the maximum and the smallest over the minimum, with how
    /// many samples hold each.
    below_max: (f32, usize),
    above_min: (f32, usize),
}

impl Runs {
    fn of<S: Sample>(signal: &[S], survey: &Survey, dropout_run: usize) -> Runs {
        let mut runs = Runs {
            dropped: 0,
            dropouts: 0,
            longest: (0, 0, 0.0),
            below_max: (f32::NEG_INFINITY, 0),
            above_min: (f32::INFINITY, 0),
        };
        let mut i = 0;
        while i < signal.len() {
            let v = signal[i].to_f32();
            let len = signal[i..]
                .iter()
                .position(|s| s.to_f32() != v)
                .unwrap_or(signal.len() - i);
            if len >= dropout_run {
                runs.dropped += len;
                runs.dropouts += 1;
                if len > runs.longest.1 {
                    runs.longest = (i, len, v);
                }
            }
            if v < survey.max {
                if v > runs.below_max.0 {
                    runs.below_max = (v, len);
                } else if v == runs.below_max.0 {
                    runs.below_max.1 += len;
                }
            }
            if v > survey.min {
                if v < runs.above_min.0 {
                    runs.above_min = (v, len);
                } else if v == runs.above_min.0 {
                    runs.above_min.1 += len;
                }
            }
            i += len;
        }
        runs
    }
}

/// A fraction as a percentage, with a decimal more where one would read as 0.
fn percent(f: f64) -> String {
    let p = f * 100.0;
    if p != 0.0 && p < 0.1 {
        format!("{p:.3} %")
    } else {
        format!("{p:.1} %")
    }
}

/// A sample value in four significant digits (integer counts whole).
fn value(v: f32) -> String {
    let v = v as f64;
    let a = v.abs();
    if v == v.trunc() && a < 1e7 {
        format!("{v:.0}")
    } else if !(1e-3..1e6).contains(&a) {
        format!("{v:.3e}")
    } else {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    const N: usize = 1 << 16;

    fn rng(seed: u64) -> rand_chacha::ChaCha8Rng {
        rand_chacha::ChaCha8Rng::seed_from_u64(seed)
    }

    /// A gear-like record: a mesh line with sidebands, plus noise (10 dB SNR).
    fn vibration(seed: u64) -> Vec<f32> {
        let mut r = rng(seed);
        let noise = Normal::new(0.0, 0.7).unwrap();
        (0..N)
            .map(|k| {
                let t = k as f64 / 12_000.0;
                let fm = 1521.7;
                let a = (2.0 * std::f64::consts::PI * fm * t).sin()
                    + 0.3 * (2.0 * std::f64::consts::PI * (fm + 60.9) * t).sin()
                    + 0.2 * (2.0 * std::f64::consts::PI * 2.0 * fm * t).cos();
                (a + noise.sample(&mut r)) as f32
            })
            .collect()
    }

    fn check<S: Sample>(config: &ScreenConfig, signal: &[S]) -> std::result::Result<(), String> {
        screen(config, signal, &survey(signal))
    }

    fn on() -> ScreenConfig {
        ScreenConfig::default()
    }

    /// The fused pass's sum is `spectrum::sum` bit for bit (the transform's mean depends on
    /// it), and its extremes and count are right, at lengths off the lanes and runs.
    #[test]
    fn the_survey_sums_as_the_spectrum_does() {
        let mut r = rng(1);
        for n in [0, 1, 7, 8, 9, 1023, 1024, 1025, 3 * 1024 + 5, N + 3] {
            let mut x: Vec<f32> = (0..n).map(|_| r.gen_range(-3.0..5.0)).collect();
            // Equal neighbours across the runs' seams and inside them.
            for k in [1, 1023, 1024, 2047, 2048, 3000] {
                if k < n {
                    x[k] = x[k - 1];
                }
            }
            let s = survey(&x);
            let sum = crate::method::spectrum::sum(&x);
            assert_eq!(s.sum.to_bits(), sum.to_bits(), "n = {n}");
            let eq = x.windows(2).filter(|w| w[0] == w[1]).count();
            assert_eq!(s.equal_neighbours, eq, "n = {n}");
            if n >= 10 {
                // Extremes held more than once, in a lane, across lanes and in a tail.
                let (lo, hi) = (-3.5, 5.5);
                for k in [0, 8, 9, n - 1, n / 2] {
                    x[k] = if k % 2 == 0 { hi } else { lo };
                }
                let s = survey(&x);
                let count = |v: f32| x.iter().filter(|&&y| y == v).count();
                assert_eq!((s.min, s.max), (lo, hi), "n = {n}");
                assert_eq!((s.at_min, s.at_max), (count(lo), count(hi)), "n = {n}");
            }
            let counts: Vec<i16> = x.iter().map(|&v| (v * 1000.0) as i16).collect();
            let s = survey(&counts);
            let sum = crate::method::spectrum::sum(&counts);
            assert_eq!(s.sum.to_bits(), sum.to_bits(), "n = {n}");
            assert_eq!(s, survey_by_sample(&counts), "n = {n}");
            let wide: Vec<f64> = x.iter().map(|&v| v as f64).collect();
            assert_eq!(survey(&wide), survey(&x), "n = {n}");
        }
    }

    /// The survey's counts, sample by sample.
    fn survey_by_sample<S: Sample>(signal: &[S]) -> Survey {
        let x: Vec<f32> = signal.iter().map(|v| v.to_f32()).collect();
        let min = x.iter().cloned().fold(f32::INFINITY, f32::min);
        let max = x.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        Survey {
            sum: crate::method::spectrum::sum(signal),
            min,
            max,
            at_min: x.iter().filter(|&&v| v == min).count(),
            at_max: x.iter().filter(|&&v| v == max).count(),
            equal_neighbours: x.windows(2).filter(|w| w[0] == w[1]).count(),
        }
    }

    /// Extremes held in many runs, an extreme that a later run passes (its earlier runs no
    /// longer count), and equal neighbours at every seam and lane: the counts are the
    /// sample-by-sample ones, for f32 and int16 records.
    #[test]
    fn the_survey_counts_extremes_across_runs() {
        let mut r = rng(2);
        let n = 9 * 1024 + 13;
        let mut x: Vec<f32> = (0..n).map(|_| r.gen_range(-2.0f32..2.0).round()).collect();
        assert_eq!(survey(&x), survey_by_sample(&x));
        x[5000] = -7.0;
        x[3] = 9.0;
        x[n - 1] = 9.0;
        assert_eq!(survey(&x), survey_by_sample(&x));
        for k in (1023..n).step_by(1024) {
            x[k + 1] = x[k];
        }
        let s = survey(&x);
        assert_eq!(s, survey_by_sample(&x));
        assert_eq!((s.at_min, s.at_max), (1, 2));
        let counts: Vec<i16> = x.iter().map(|&v| v as i16).collect();
        assert_eq!(survey(&counts), survey_by_sample(&counts));
    }

    #[test]
    fn clean_vibration_sines_and_noise_pass() {
        let x = vibration(2);
        let s = survey(&x);
        assert_eq!(s.equal_neighbours, 0);
        check(&on(), &x).unwrap();
        // A pure sine of 8 samples a period: a quarter of its samples at its extremes, but
        // as many again at the values next to them (not piled up).
        let sine: Vec<f32> = (0..N)
            .map(|k| (2.0 * std::f64::consts::PI * k as f64 / 8.0).sin() as f32)
            .collect();
        let s = survey(&sine);
        let at = sine.iter().filter(|&&v| v == s.max || v == s.min).count();
        assert_eq!(at, N / 4);
        check(&on(), &sine).unwrap();
        // One whose peak falls between two samples, once in the record.
        let sine: Vec<f32> = (0..N)
            .map(|k| (2.0 * std::f64::consts::PI * (k as f64 + 0.5) / 1000.3).sin() as f32)
            .collect();
        check(&on(), &sine).unwrap();
        let mut r = rng(3);
        let noise: Vec<f32> = (0..N).map(|_| r.gen_range(-1.0..1.0)).collect();
        check(&on(), &noise).unwrap();
    }

    /// A slow sine in int16 counts holds 1 % of its samples at each extreme, about 1.4 times
    /// the level next to it: not piled up, not clipped. Clipped, its rails hold far more.
    #[test]
    fn a_quantised_sine_is_not_clipped_until_it_is() {
        let sine = |amplitude: f64, limit: f64| -> Vec<i16> {
            (0..N)
                .map(|k| {
                    let v = amplitude * (2.0 * std::f64::consts::PI * k as f64 / 1000.3).sin();
                    v.round().clamp(-limit, limit) as i16
                })
                .collect()
        };
        let counts = sine(1000.0, 32767.0);
        let s = survey(&counts);
        assert!(s.at_max + s.at_min > N / 50, "{s:?}");
        check(&on(), &counts).unwrap();
        let e = check(&on(), &sine(1000.0, 900.0)).unwrap_err();
        assert!(
            e.contains("sit flat at the record's extremes (-900 and 900)"),
            "{e}"
        );
    }

    /// int16 counts of a few counts' noise have many equal neighbours, but no long runs and
    /// no flat extremes: the slower pass runs and passes them.
    #[test]
    fn low_amplitude_int16_noise_passes() {
        let mut r = rng(4);
        let noise = Normal::new(0.0f64, 3.0).unwrap();
        let counts: Vec<i16> = (0..N)
            .map(|_| noise.sample(&mut r).round() as i16)
            .collect();
        let s = survey(&counts);
        assert!(s.equal_neighbours > N / 20, "{s:?}");
        check(&on(), &counts).unwrap();
        // And a vibration in counts.
        let counts: Vec<i16> = vibration(5)
            .iter()
            .map(|&v| (v * 400.0).round() as i16)
            .collect();
        check(&on(), &counts).unwrap();
    }

    #[test]
    fn a_record_clipped_at_half_its_peak_is_refused() {
        let x = vibration(6);
        let peak = x.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let c = 0.5 * peak;
        let clipped: Vec<f32> = x.iter().map(|v| v.clamp(-c, c)).collect();
        let e = check(&on(), &clipped).unwrap_err();
        assert!(
            e.starts_with("clipped: ") && e.contains("% of the samples"),
            "{e}"
        );
        assert!(e.contains("extremes") && e.contains("saturated"), "{e}");
        // The fraction said is the one counted, most of it single samples at the rails.
        let at = |k: usize| clipped[k].abs() == c;
        let all = (0..N).filter(|&k| at(k)).count();
        let flat = (0..N)
            .filter(|&k| at(k) && ((k > 0 && at(k - 1)) || (k + 1 < N && at(k + 1))))
            .count();
        assert!(all > N / 100 && flat < all / 4, "{flat} {all}");
        let said = format!("{} of the samples sit flat", percent(all as f64 / N as f64));
        assert!(e.contains(&said), "{e}: {said}");
        // One rail only is named as such.
        let top: Vec<f32> = x.iter().map(|v| v.min(c)).collect();
        let e = check(&on(), &top).unwrap_err();
        assert!(e.contains("the record's maximum ("), "{e}");
        // int16 counts at the ADC's rail.
        let counts: Vec<i16> = x
            .iter()
            .map(|&v| (v * 30_000.0).clamp(-32768.0, 32767.0) as i16)
            .collect();
        let e = check(&on(), &counts).unwrap_err();
        assert!(e.contains("(-32768 and 32767)"), "{e}");
    }

    #[test]
    fn zeros_held_values_and_half_silent_records_are_refused() {
        let x = vibration(7);
        let mut r = rng(8);
        // 5 % zeros, in 10 runs.
        let mut zeros = x.clone();
        let starts: Vec<usize> = (0..10).map(|k| 100 + k * 6000).collect();
        for &s in &starts {
            zeros[s..s + N / 200].fill(0.0);
        }
        let e = check(&on(), &zeros).unwrap_err();
        let want = 10.0 * (N / 200) as f64 / N as f64;
        assert!(e.starts_with("drops out: "), "{e}");
        assert!(
            e.contains(&format!("{} of the samples", percent(want))),
            "{e}"
        );
        assert!(
            e.contains("10 runs") && e.contains("at 0, from sample 100"),
            "{e}"
        );
        // The last value held, at random places.
        let mut held = x.clone();
        for _ in 0..10 {
            let s = r.gen_range(1..N - 500);
            let v = held[s - 1];
            held[s..s + 500].fill(v);
        }
        let e = check(&on(), &held).unwrap_err();
        assert!(
            e.starts_with("drops out: ") && e.contains("held value"),
            "{e}"
        );
        // The second half silent.
        let mut half = x.clone();
        half[N / 2..].fill(0.0);
        let e = check(&on(), &half).unwrap_err();
        assert!(e.contains("50.0 % of the samples lie in 1 run"), "{e}");
        assert!(e.contains(&format!("the longest {} samples", N / 2)), "{e}");
    }

    /// Both at once: clipping is said, whatever the dropouts' share.
    #[test]
    fn clipping_is_reported_before_dropouts() {
        let x = vibration(9);
        let peak = x.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let c = 0.5 * peak;
        let mut both: Vec<f32> = x.iter().map(|v| v.clamp(-c, c)).collect();
        both[1000..1000 + N / 5].fill(0.0);
        let e = check(&on(), &both).unwrap_err();
        assert!(e.starts_with("clipped: "), "{e}");
    }

    #[test]
    fn limits_and_switch_are_respected() {
        let x = vibration(10);
        let mut zeros = x.clone();
        // 2 % in dropouts of 40 samples.
        let runs = N / 50 / 40;
        for k in 0..runs {
            zeros[k * 1000..k * 1000 + 40].fill(0.0);
        }
        let dropped = runs * 40;
        assert!(check(&on(), &zeros).is_err());
        // A limit just above the fraction passes it, one just under refuses it.
        let f = dropped as f64 / N as f64;
        let at = |max_dropout| ScreenConfig {
            max_dropout,
            ..on()
        };
        check(&at(f), &zeros).unwrap();
        check(&at(f * 1.001), &zeros).unwrap();
        assert!(check(&at(f * 0.999), &zeros).is_err());
        // Runs shorter than `dropout_run` are not dropouts.
        let long = ScreenConfig {
            dropout_run: 41,
            ..on()
        };
        check(&long, &zeros).unwrap();
        let off = ScreenConfig {
            enabled: false,
            ..on()
        };
        check(&off, &zeros).unwrap();
        // Clipping's limit.
        let peak = x.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let c = 0.5 * peak;
        let clipped: Vec<f32> = x.iter().map(|v| v.clamp(-c, c)).collect();
        check(&off, &clipped).unwrap();
        let loose = ScreenConfig {
            max_clipped: 0.5,
            ..on()
        };
        check(&loose, &clipped).unwrap();
    }

    /// A record just under the limits passes: 0.9 % in dropouts, 0.9 % flat at the peaks.
    #[test]
    fn a_record_just_under_the_limits_passes() {
        let x = vibration(11);
        let mut y = x.clone();
        let dropped = (0.009 * N as f64) as usize;
        y[5000..5000 + dropped].fill(0.0);
        check(&on(), &y).unwrap();
        y[5000..5000 + dropped + N / 500].fill(0.0);
        assert!(check(&on(), &y).is_err());
        // Clipped just under: flat runs of 3 at the maximum, 0.9 % of the samples in all.
        let mut y = x.clone();
        let top = y.iter().cloned().fold(f32::NEG_INFINITY, f32::max) + 1.0;
        let flats = (0.009 * N as f64 / 3.0) as usize;
        for k in 0..flats {
            y[k * 20..k * 20 + 3].fill(top);
        }
        check(&on(), &y).unwrap();
        for k in flats..flats + N / 500 {
            y[k * 20..k * 20 + 3].fill(top);
        }
        let e = check(&on(), &y).unwrap_err();
        assert!(e.contains("the record's maximum ("), "{e}");
    }

    #[test]
    fn constant_and_tiny_records_are_left_to_the_spectrum() {
        check(&on(), &vec![0.25f32; N]).unwrap();
        check(&on(), &[1.0f32]).unwrap();
        check::<f32>(&on(), &[]).unwrap();
    }

    #[test]
    fn settings_out_of_range_name_their_key() {
        on().validate().unwrap();
        for (c, key) in [
            (
                ScreenConfig {
                    max_clipped: -0.1,
                    ..on()
                },
                "screen.max_clipped",
            ),
            (
                ScreenConfig {
                    max_dropout: f64::NAN,
                    ..on()
                },
                "screen.max_dropout",
            ),
            (
                ScreenConfig {
                    max_dropout: 1.5,
                    ..on()
                },
                "screen.max_dropout",
            ),
            (
                ScreenConfig {
                    dropout_run: 2,
                    ..on()
                },
                "screen.dropout_run",
            ),
        ] {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
    }

    #[test]
    fn values_read_in_four_digits() {
        assert_eq!(value(2.3094213), "2.309");
        assert_eq!(value(-32768.0), "-32768");
        assert_eq!(value(0.0), "0");
        assert_eq!(value(1.5e-5), "1.500e-5");
        assert_eq!(value(123.456), "123.5");
        assert_eq!(percent(0.046), "4.6 %");
        assert_eq!(percent(0.0004), "0.040 %");
    }
}
