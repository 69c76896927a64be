//! Tachless order tracking (paper step 1): the shaft speed from the vibration itself, and the
//! record resampled to uniform carrier angle.
//!
//! The classic angular-resampling scheme (after Bonnardot et al. 2005), in three passes:
//! 1. a ridge: short-time spectra follow the tracked mesh line (the strongest healthy line of
//!    the first mesh harmonic, placed from the approximate speed and the geometry), frame by
//!    frame, with interpolated peaks;
//! 2. phase demodulation: the record is heterodyned with the ridge's phase and low-passed by
//!    moving averages whose nulls fall on the line's ±P·fc sidebands; the residual phase
//!    corrects the ridge, so the tracked line's phase, and from it the carrier angle, is known
//!    sample by sample;
//! 3. resampling: the record is interpolated (windowed sinc) at uniform carrier angle, with as many
//!    samples as it had, so that it reads as a record at the mean speed.
//!
//! The confidence is the share of the record over which the demodulated line stays strong
//! and its phase steady.

use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// `--order-tracking`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrackingMode {
    /// Track when the speed varies measurably within the record.
    #[default]
    Auto,
    On,
    Off,
}

/// What tracking found in one record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackInfo {
    /// Whether the record was resampled to uniform angle.
    pub applied: bool,
    /// Carrier speed range found (rpm), from the ridge when not applied.
    pub rpm_min: f64,
    pub rpm_max: f64,
    pub rpm_mean: f64,
    /// 0..1: share of the record where the tracked line was followed cleanly.
    pub confidence: f64,
    /// Why tracking was not applied, when it was asked for or needed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The tracked record and its speed profile.
#[derive(Clone, Debug)]
pub struct Tracked {
    /// The record at uniform carrier angle, same length and sample rate, as if at the mean
    /// speed.
    pub signal: Vec<f64>,
    /// Carrier speed (Hz) at `profile_times` (s).
    pub profile_hz: Vec<f64>,
    pub profile_times: Vec<f64>,
    pub mean_carrier_hz: f64,
    pub confidence: f64,
}

/// What to track: the line's carrier order and the spacing of its strong neighbours.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackTarget {
    /// Carrier order of the tracked line (e.g. Na for the mesh fundamental).
    pub order: f64,
    /// Orders to the nearest strong neighbours (P for equally spaced planets).
    pub neighbour_spacing: f64,
    /// Relative range around the given speed where the line may be at the record's start.
    pub search: f64,
}

/// Follows the tracked line through short-time spectra. Returns frame centre times and the
/// line's frequency there, or why it could not.
pub fn ridge(
    signal: &[f64],
    sample_rate_hz: f64,
    carrier_hz: f64,
    target: &TrackTarget,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    let spacing_hz = target.neighbour_spacing * carrier_hz;
    // Bins a quarter of the neighbour spacing wide keep Hann main lobes apart.
    let min_len = (4.0 * sample_rate_hz / spacing_hz).ceil() as usize;
    let frame = min_len.next_power_of_two().max(256);
    if signal.len() < 4 * frame {
        return Err(format!(
            "record too short to follow the speed: {} samples, need at least {}",
            signal.len(),
            4 * frame
        ));
    }
    let hop = frame / 2;
    let df = sample_rate_hz / frame as f64;
    let window: Vec<f64> = (0..frame)
        .map(|k| 0.5 - 0.5 * (2.0 * PI * k as f64 / frame as f64).cos())
        .collect();
    let fft = realfft::RealFftPlanner::<f64>::new().plan_fft_forward(frame);
    let mut input = fft.make_input_vec();
    let mut output = fft.make_output_vec();
    let mut scratch = fft.make_scratch_vec();
    let f0 = target.order * carrier_hz;
    let mut times = Vec::new();
    let mut freqs = Vec::new();
    let mut lost = 0usize;
    let mut previous: Option<f64> = None;
    let mut start = 0;
    while start + frame <= signal.len() {
        let seg = &signal[start..start + frame];
        let mean = seg.iter().sum::<f64>() / frame as f64;
        for ((i, &x), w) in input.iter_mut().zip(seg).zip(&window) {
            *i = (x - mean) * w;
        }
        fft.process_with_scratch(&mut input, &mut output, &mut scratch)
            .map_err(|e| format!("short-time FFT: {e}"))?;
        let nbins = output.len();
        // First frame: anywhere in the search range; then near the last frequency, within a
        // third of the neighbour spacing so that the ridge cannot jump to a sideband.
        let (centre, reach) = match previous {
            None => (f0, f0 * target.search),
            Some(f) => (f, spacing_hz / 3.0),
        };
        let lo = (((centre - reach) / df).floor().max(1.0)) as usize;
        let hi = (((centre + reach) / df).ceil() as usize).min(nbins - 2);
        if lo >= hi {
            return Err("the tracked line lies beyond the Nyquist frequency".into());
        }
        // Power only where it is looked at: the search range and a margin for the floor.
        let (plo, phi) = (lo.saturating_sub(64).max(1) - 1, (hi + 64).min(nbins - 1));
        let mut power = vec![0.0; nbins];
        for i in plo..=phi {
            power[i] = output[i].re * output[i].re + output[i].im * output[i].im;
        }
        let k = (lo..=hi)
            .max_by(|&a, &b| power[a].total_cmp(&power[b]))
            .expect("non-empty range");
        let floor = crate::method::spectrum::median(&power[plo..=phi]);
        if power[k] < 10.0 * floor {
            lost += 1;
        }
        let (a, b, c) = (
            power[k - 1].max(1e-300).ln(),
            power[k].max(1e-300).ln(),
            power[k + 1].max(1e-300).ln(),
        );
        let d = a - 2.0 * b + c;
        let delta = if d < 0.0 {
            (0.5 * (a - c) / d).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let f = (k as f64 + delta) * df;
        times.push((start + frame / 2) as f64 / sample_rate_hz);
        freqs.push(f);
        previous = Some(f);
        start += hop;
    }
    if lost * 5 > times.len() {
        return Err(format!(
            "the tracked line (order {}) is lost in {} of {} short-time frames",
            target.order,
            lost,
            times.len()
        ));
    }
    Ok((times, freqs))
}

/// Cumulative phase (radians) of a frequency track, per sample, by linear interpolation of
/// the frequency between frame centres (held constant beyond them).
fn phase_from_track(times: &[f64], freqs: &[f64], n: usize, sample_rate_hz: f64) -> Vec<f64> {
    let mut phase = Vec::with_capacity(n);
    let mut acc = 0.0;
    let mut j = 0;
    let dt = 1.0 / sample_rate_hz;
    for k in 0..n {
        let t = k as f64 * dt;
        while j + 1 < times.len() && times[j + 1] <= t {
            j += 1;
        }
        let f = if t <= times[0] {
            freqs[0]
        } else if j + 1 >= times.len() {
            freqs[freqs.len() - 1]
        } else {
            let u = (t - times[j]) / (times[j + 1] - times[j]);
            freqs[j] * (1.0 - u) + freqs[j + 1] * u
        };
        phase.push(acc);
        acc += 2.0 * PI * f * dt;
    }
    phase
}

/// Passes 2 and 3: demodulates the tracked line around the ridge's phase and resamples the
/// record to uniform carrier angle.
pub fn resample(
    signal: &[f64],
    sample_rate_hz: f64,
    carrier_hz: f64,
    target: &TrackTarget,
    times: &[f64],
    freqs: &[f64],
) -> Result<Tracked, String> {
    let n = signal.len();
    let coarse = phase_from_track(times, freqs, n, sample_rate_hz);
    // Heterodyne the tracked line to 0 Hz; three cascaded moving averages with nulls at
    // multiples of the neighbour spacing remove the strong sidebands. One streaming pass:
    // running sums in ring buffers, kept only at the decimated grid.
    let spacing_hz = target.neighbour_spacing * carrier_hz;
    // Odd, so that the cascade's delay is a whole number of samples.
    let len = ((sample_rate_hz / spacing_hz).round() as usize).max(3) | 1;
    let step = (len / 2).max(1);
    let edge = 2 * len;
    if n <= 2 * edge + 4 * step {
        return Err("record too short to demodulate the tracked line".into());
    }
    let grid: Vec<usize> = (edge..n - edge).step_by(step).collect();
    let delay = 3 * (len - 1) / 2;
    let mean = signal.iter().sum::<f64>() / n as f64;
    let zero = Complex64::new(0.0, 0.0);
    let mut rings = [vec![zero; len], vec![zero; len], vec![zero; len]];
    let mut sums = [zero; 3];
    let scale = 1.0 / len as f64;
    let mut at_grid = Vec::with_capacity(grid.len());
    let (mut pos, mut next) = (0usize, 0usize);
    // e^{-ip} by rotation from sample to sample, re-anchored exactly every 64 samples: the
    // frequency barely moves in between, and a sincos per sample would cost more than the FFT.
    for (b, (block_x, block_p)) in signal.chunks(64).zip(coarse.chunks(64)).enumerate() {
        let mut rot = Complex64::from_polar(1.0, -block_p[0]);
        let turn = if block_p.len() > 1 {
            Complex64::from_polar(1.0, -(block_p[1] - block_p[0]))
        } else {
            Complex64::new(1.0, 0.0)
        };
        for (i, &x) in block_x.iter().enumerate() {
            let mut v = (x - mean) * rot;
            rot *= turn;
            for (sum, ring) in sums.iter_mut().zip(rings.iter_mut()) {
                *sum += v - ring[pos];
                ring[pos] = v;
                v = *sum * scale;
            }
            pos = if pos + 1 == len { 0 } else { pos + 1 };
            // `v` is the cascade's output for the sample `delay` earlier.
            let k = b * 64 + i;
            if next < grid.len() && k >= delay && k - delay == grid[next] {
                at_grid.push(v);
                next += 1;
            }
        }
    }
    // Residual phase, unwrapped, at the decimated grid; amplitude for the confidence.
    let amps: Vec<f64> = at_grid.iter().map(|z| z.norm()).collect();
    let typical = crate::method::spectrum::median(&amps);
    let mut residual = Vec::with_capacity(grid.len());
    let mut last = 0.0;
    let mut steady = 0usize;
    for (i, z) in at_grid.iter().enumerate() {
        let mut p = z.arg();
        if i > 0 {
            while p - last > PI {
                p -= 2.0 * PI;
            }
            while p - last < -PI {
                p += 2.0 * PI;
            }
            if (p - last).abs() < 0.5 && amps[i] > 0.3 * typical {
                steady += 1;
            }
        }
        residual.push(p);
        last = p;
    }
    let confidence = steady as f64 / (grid.len() - 1).max(1) as f64;

    // Line phase per sample: coarse + residual (linearly interpolated, held at the edges).
    let mut phase = coarse;
    let mut g = 0;
    for (k, p) in phase.iter_mut().enumerate() {
        while g + 1 < grid.len() && grid[g + 1] <= k {
            g += 1;
        }
        let r = if k <= grid[0] {
            residual[0]
        } else if g + 1 >= grid.len() {
            residual[residual.len() - 1]
        } else {
            let u = (k - grid[g]) as f64 / (grid[g + 1] - grid[g]) as f64;
            residual[g] * (1.0 - u) + residual[g + 1] * u
        };
        *p += r;
    }
    if phase.windows(2).any(|w| w[1] <= w[0]) {
        return Err("the tracked phase runs backwards: the line was not followed".into());
    }

    // Uniform angle grid with n samples over the record's angle span.
    let span = phase[n - 1] - phase[0];
    let step_phase = span / (n - 1) as f64;
    static SINC: std::sync::OnceLock<SincTable> = std::sync::OnceLock::new();
    let sinc = SINC.get_or_init(SincTable::new);
    let mut out = Vec::with_capacity(n);
    let mut j = 0usize;
    for k in 0..n {
        let target_phase = phase[0] + k as f64 * step_phase;
        while j + 2 < n && phase[j + 1] <= target_phase {
            j += 1;
        }
        let u = ((target_phase - phase[j]) / (phase[j + 1] - phase[j])).clamp(0.0, 1.0);
        out.push(sinc.at(signal, j, u));
    }
    let mean_line_hz = span / (2.0 * PI) / ((n - 1) as f64 / sample_rate_hz);
    let profile_times: Vec<f64> = grid.iter().map(|&k| k as f64 / sample_rate_hz).collect();
    let profile_hz: Vec<f64> = grid
        .windows(2)
        .map(|w| {
            (phase[w[1]] - phase[w[0]]) / (2.0 * PI) * sample_rate_hz
                / (w[1] - w[0]) as f64
                / target.order
        })
        .chain(std::iter::once(f64::NAN))
        .collect();
    Ok(Tracked {
        signal: out,
        profile_hz,
        profile_times,
        mean_carrier_hz: mean_line_hz / target.order,
        confidence,
    })
}

/// Band-limited interpolation: a Kaiser-windowed sinc of 16 taps, tabulated at 4096
/// fractional positions. It keeps lines up to 0.4 of the sample rate (the third mesh harmonic
/// at 12 kHz) within a few tenths of a dB, where a cubic loses 2.5 dB.
struct SincTable {
    weights: Vec<[f64; TAPS]>,
}

const TAPS: usize = 16;
const PHASES: usize = 4096;

impl SincTable {
    fn new() -> Self {
        let half = (TAPS / 2) as f64;
        let beta = 7.0;
        let i0 = |x: f64| {
            // Modified Bessel function of the first kind, order 0 (series).
            let (mut sum, mut term) = (1.0, 1.0);
            for k in 1..30 {
                term *= (x / 2.0) * (x / 2.0) / (k * k) as f64;
                sum += term;
            }
            sum
        };
        let norm = i0(beta);
        let weights = (0..=PHASES)
            .map(|p| {
                let u = p as f64 / PHASES as f64;
                let mut w = [0.0; TAPS];
                for (i, wi) in w.iter_mut().enumerate() {
                    // Tap i sits at sample offset i − (TAPS/2 − 1) from the left neighbour.
                    let x = i as f64 - (half - 1.0) - u;
                    let sinc = if x.abs() < 1e-12 {
                        1.0
                    } else {
                        (PI * x).sin() / (PI * x)
                    };
                    let r = x / half;
                    let kaiser = if r.abs() >= 1.0 {
                        0.0
                    } else {
                        i0(beta * (1.0 - r * r).sqrt()) / norm
                    };
                    *wi = sinc * kaiser;
                }
                let sum: f64 = w.iter().sum();
                w.iter_mut().for_each(|v| *v /= sum);
                w
            })
            .collect();
        SincTable { weights }
    }

    /// `x` between samples `j` and `j+1` at fraction `u` (edges held).
    fn at(&self, x: &[f64], j: usize, u: f64) -> f64 {
        let w = &self.weights[(u * PHASES as f64).round() as usize];
        let first = j as isize - (TAPS as isize / 2 - 1);
        if first >= 0 && (first as usize + TAPS) <= x.len() {
            let s: &[f64; TAPS] = x[first as usize..first as usize + TAPS]
                .try_into()
                .expect("TAPS samples");
            // Four accumulators let the compiler use vector lanes.
            let mut acc = [0.0; 4];
            for (a, b) in s.chunks_exact(4).zip(w.chunks_exact(4)) {
                for l in 0..4 {
                    acc[l] += a[l] * b[l];
                }
            }
            (acc[0] + acc[1]) + (acc[2] + acc[3])
        } else {
            let last = x.len() as isize - 1;
            (0..TAPS)
                .map(|i| x[(first + i as isize).clamp(0, last) as usize] * w[i])
                .sum()
        }
    }
}

/// Moving average of a track over `width` frames, to judge its range without frame noise.
fn smoothed(freqs: &[f64], width: usize) -> Vec<f64> {
    let half = width / 2;
    (0..freqs.len())
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(freqs.len());
            freqs[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect()
}

/// Decides and applies tracking for one record. Returns the signal to analyse (the input
/// when not tracked), the carrier speed to start from, and what was done.
pub fn track(
    signal: &[f64],
    sample_rate_hz: f64,
    carrier_hz: f64,
    target: &TrackTarget,
    mode: TrackingMode,
    smear_bins_per_hz: f64,
) -> (Option<Vec<f64>>, f64, TrackInfo) {
    let not_applied = |note: Option<String>, lo: f64, hi: f64, mean: f64| TrackInfo {
        applied: false,
        rpm_min: lo * 60.0,
        rpm_max: hi * 60.0,
        rpm_mean: mean * 60.0,
        confidence: 0.0,
        note,
    };
    if mode == TrackingMode::Off {
        return (
            None,
            carrier_hz,
            not_applied(None, carrier_hz, carrier_hz, carrier_hz),
        );
    }
    let (times, freqs) = match ridge(signal, sample_rate_hz, carrier_hz, target) {
        Ok(r) => r,
        Err(why) => {
            let note = format!("no tracking: {why}");
            return (
                None,
                carrier_hz,
                not_applied(Some(note), carrier_hz, carrier_hz, carrier_hz),
            );
        }
    };
    let width = (freqs.len() / 16).max(5);
    let s = smoothed(&freqs, width);
    let lo = s.iter().cloned().fold(f64::INFINITY, f64::min) / target.order;
    let hi = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max) / target.order;
    let mean = s.iter().sum::<f64>() / s.len() as f64 / target.order;
    // Measurable: the smear of the highest line the plan uses exceeds a bin, and the range
    // stands well above what frame-to-frame noise puts into the smoothed ridge.
    let jitter = (freqs.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum::<f64>()
        / (freqs.len() - 1).max(1) as f64
        / 2.0)
        .sqrt()
        / target.order;
    let smear = (hi - lo) * smear_bins_per_hz;
    let measurable = smear >= 1.0 && hi - lo > 6.0 * jitter / (width as f64).sqrt();
    if mode == TrackingMode::Auto && !measurable {
        return (None, mean, not_applied(None, lo, hi, mean));
    }
    match resample(signal, sample_rate_hz, carrier_hz, target, &times, &freqs) {
        Ok(t) => {
            let valid: Vec<f64> = t
                .profile_hz
                .iter()
                .cloned()
                .filter(|v| v.is_finite())
                .collect();
            let (pmin, pmax) = valid
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                    (a.min(v), b.max(v))
                });
            let info = TrackInfo {
                applied: true,
                rpm_min: pmin * 60.0,
                rpm_max: pmax * 60.0,
                rpm_mean: t.mean_carrier_hz * 60.0,
                confidence: t.confidence,
                note: None,
            };
            let fc = t.mean_carrier_hz;
            (Some(t.signal), fc, info)
        }
        Err(why) => {
            let note = format!("no tracking: {why}");
            (None, mean, not_applied(Some(note), lo, hi, mean))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::geometry::{Gearbox, GearboxSpec};
    use crate::method::plan::{DiagnosisConfig, Plan};
    use crate::method::spectrum::SpectrumAnalyzer;
    use crate::simulate::synth::{add_noise, ideal_condition, SensorConfig, SpeedProfile};
    use rand::SeedableRng;

    const FS: f64 = 12_000.0;
    const N: usize = 1 << 17;

    fn setup() -> (Gearbox, Plan, SensorConfig) {
        let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let plan = Plan::new(g.clone(), DiagnosisConfig::default(), 913.0, FS / N as f64).unwrap();
        let sensor = SensorConfig {
            n_samples: N,
            // The fixed-axis stage on the sun shaft: 48·(1 + 100/28) carrier orders (3338 Hz).
            interference_orders: vec![(48.0 * (1.0 + 100.0 / 28.0), 0.8)],
            ..SensorConfig::default()
        };
        (g, plan, sensor)
    }

    fn record(g: &Gearbox, sensor: &SensorConfig, profile: SpeedProfile, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let cond = ideal_condition(g, sensor, None);
        let fc = 913.0 / 60.0;
        crate::simulate::synth::synthesize(g, sensor, &cond, fc, profile, &mut rng)
    }

    fn profiles() -> Vec<SpeedProfile> {
        vec![
            SpeedProfile::Drift {
                depth: 0.05,
                phase: 0.7,
            },
            SpeedProfile::Sine {
                depth: 0.03,
                cycles: 2.0,
                phase: 0.3,
            },
            SpeedProfile::RunUp { fraction: 0.10 },
        ]
    }

    #[test]
    fn recovers_the_speed_profile_within_a_tenth_of_a_percent() {
        let (g, plan, sensor) = setup();
        let fc = 913.0 / 60.0;
        let duration = N as f64 / FS;
        for profile in profiles() {
            let z = record(&g, &sensor, profile, 1);
            // The speed is known to 1 %.
            let (times, freqs) = ridge(&z, FS, fc * 1.01, &plan.track_target).unwrap();
            let t = resample(&z, FS, fc * 1.01, &plan.track_target, &times, &freqs).unwrap();
            let (mut se, mut n) = (0.0, 0);
            for (&time, &f) in t.profile_times.iter().zip(&t.profile_hz) {
                if f.is_finite() && time > 0.02 * duration && time < 0.98 * duration {
                    let truth = fc * profile.factor(time, duration);
                    se += ((f - truth) / truth).powi(2);
                    n += 1;
                }
            }
            let rms = (se / n as f64).sqrt();
            assert!(
                rms < 1e-3,
                "{profile:?}: RMS speed error {:.4} %",
                rms * 100.0
            );
            assert!(
                t.confidence > 0.9,
                "{profile:?}: confidence {}",
                t.confidence
            );
        }
    }

    #[test]
    fn tracked_lines_are_as_sharp_as_at_constant_speed() {
        let (g, plan, sensor) = setup();
        let fc = 913.0 / 60.0;
        let an = SpectrumAnalyzer::new(N, FS);
        let steady = an.analyze(&record(&g, &sensor, SpeedProfile::Constant, 2), N / 2);
        // Line amplitude from the energy around its peak, free of Hann scalloping.
        let peak = |s: &crate::method::spectrum::Spectrum, order: f64, fc: f64| {
            let k = s.peak_near(order * fc / s.df, 3).unwrap().0.round() as usize;
            let e: f64 = s.magnitude[k - 3..=k + 3].iter().map(|m| m * m).sum();
            (e / crate::method::spectrum::HANN_ENBW).sqrt()
        };
        for profile in profiles() {
            let z = record(&g, &sensor, profile, 2);
            let (signal, mean, info) = track(
                &z,
                FS,
                fc * 0.99,
                &plan.track_target,
                TrackingMode::Auto,
                plan.max_order / an.df(),
            );
            assert!(info.applied, "{profile:?}: {info:?}");
            let tracked = an.analyze(&signal.unwrap(), N / 2);
            for order in [96.0, 100.0, 104.0, 196.0, 200.0, 204.0, 300.0] {
                let (a, b) = (peak(&tracked, order, mean), peak(&steady, order, fc));
                let db = 20.0 * (a / b).log10();
                assert!(db.abs() < 1.0, "{profile:?} order {order}: {db:.2} dB");
            }
            assert!(info.rpm_min < info.rpm_mean && info.rpm_mean < info.rpm_max);
        }
    }

    #[test]
    fn auto_leaves_constant_speed_records_alone() {
        let (g, plan, sensor) = setup();
        let z = record(&g, &sensor, SpeedProfile::Constant, 3);
        let (signal, _, info) = track(
            &z,
            FS,
            913.0 / 60.0,
            &plan.track_target,
            TrackingMode::Auto,
            plan.max_order / (FS / N as f64),
        );
        assert!(
            signal.is_none() && !info.applied && info.note.is_none(),
            "{info:?}"
        );
        assert!((info.rpm_mean / 913.0 - 1.0).abs() < 1e-3);
    }

    #[test]
    fn falls_back_when_the_line_cannot_be_found() {
        let (_, plan, _) = setup();
        // White noise: no mesh line to follow.
        let mut noise = vec![0.0; N];
        noise[0] = 1.0;
        add_noise(
            &mut noise,
            0.0,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(5),
        );
        let (signal, _, info) = track(
            &noise,
            FS,
            913.0 / 60.0,
            &plan.track_target,
            TrackingMode::On,
            10.0,
        );
        assert!(signal.is_none());
        assert!(
            info.note.as_deref().unwrap_or("").contains("no tracking"),
            "{info:?}"
        );
    }
}
