//! Tachless order tracking (paper step 1): the shaft speed from the vibration itself, and the
//! record resampled to uniform carrier angle.
//!
//! The classic angular-resampling scheme (after Bonnardot et al. 2005), worked on the record's
//! own windowed transform, so that tracking costs no record-length FFT of its own:
//! 1. the band: the bins around the tracked mesh line (the strongest healthy line of the first
//!    mesh harmonic, placed from the approximate speed and the geometry), wide enough for the
//!    speed's whole excursion, are cut from the transform and inverse-transformed at a
//!    decimated length, giving the line's analytic signal at a low rate (the Hann window,
//!    being real and positive, changes its amplitude only, and is divided out);
//! 2. a ridge: short-time spectra of that band follow the line frame by frame, with
//!    interpolated peaks;
//! 3. phase demodulation: the band is heterodyned with the ridge's phase and low-passed by
//!    moving averages whose nulls fall on the line's ±P·fc sidebands; the residual phase
//!    corrects the ridge, so the line's phase, and from it the carrier angle, is known on the
//!    decimated grid;
//! 4. resampling: the record is interpolated (windowed sinc) at uniform carrier angle, with as
//!    many samples as it had, the sample times found inside the decimated phase map, so that
//!    it reads as a record at the mean speed.
//!
//! The confidence is the share of the record over which the demodulated line stays strong
//! and its phase steady.

use rustfft::num_complex::Complex64;
use rustfft::FftPlanner;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::sync::{Arc, Mutex};

use crate::method::spectrum::Bin;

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
    pub signal: Vec<f32>,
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

/// The tracked line's band at a decimated rate: `z[j]` is the band's analytic signal at
/// `j / rate_hz` seconds, shifted down by `shift_hz` (the band's lowest bin).
#[derive(Clone, Debug)]
pub struct LineBand {
    pub z: Vec<Complex64>,
    pub rate_hz: f64,
    pub shift_hz: f64,
    /// The record's length and sample rate.
    pub n_samples: usize,
    pub sample_rate_hz: f64,
    /// Highest baseband frequency the band holds (Hz).
    pub width_hz: f64,
}

impl LineBand {
    /// Record samples per decimated sample.
    fn decimation(&self) -> f64 {
        self.n_samples as f64 / self.z.len() as f64
    }
}

/// A power-of-two-free complex FFT of length `len`, shared by every thread.
fn complex_fft(len: usize, inverse: bool) -> Arc<dyn rustfft::Fft<f64>> {
    static PLANNER: Mutex<Option<FftPlanner<f64>>> = Mutex::new(None);
    let mut guard = PLANNER.lock().unwrap_or_else(|e| e.into_inner());
    let planner = guard.get_or_insert_with(FftPlanner::new);
    if inverse {
        planner.plan_fft_inverse(len)
    } else {
        planner.plan_fft_forward(len)
    }
}

/// Short-time frame length (record samples) that keeps the line's ±P·fc neighbours apart:
/// bins a quarter of the neighbour spacing wide keep Hann main lobes apart.
fn frame_samples(sample_rate_hz: f64, spacing_hz: f64) -> usize {
    let min_len = (4.0 * sample_rate_hz / spacing_hz).ceil() as usize;
    min_len.next_power_of_two().max(256)
}

/// Pass 1: cuts the tracked line's band from the record's Hann-windowed transform (bins
/// 0..=n/2 of an n-sample record) and brings it to a decimated rate. The band spans the
/// search range, two neighbour spacings either side and room for the ridge's floor.
pub fn line_band<B: Bin>(
    transform: &[B],
    n_samples: usize,
    sample_rate_hz: f64,
    carrier_hz: f64,
    target: &TrackTarget,
) -> Result<LineBand, String> {
    let df = sample_rate_hz / n_samples as f64;
    let f0 = target.order * carrier_hz;
    let spacing_hz = target.neighbour_spacing * carrier_hz;
    let frame = frame_samples(sample_rate_hz, spacing_hz);
    if n_samples < 4 * frame {
        return Err(format!(
            "record too short to follow the speed: {n_samples} samples, need at least {}",
            4 * frame
        ));
    }
    let margin = 4.0 * spacing_hz;
    let lo = (((f0 * (1.0 - target.search) - margin) / df)
        .floor()
        .max(1.0)) as usize;
    let hi_hz = f0 * (1.0 + target.search) + margin;
    let top = transform.len().saturating_sub(1);
    if hi_hz / df >= top as f64 || lo + 16 >= top {
        return Err("the tracked line lies beyond the Nyquist frequency".into());
    }
    let hi = (hi_hz / df).ceil() as usize;
    let width = hi - lo + 1;
    // A quarter more than the band, so that the complex band never wraps onto itself, at a
    // length of small factors: the next power of two could add 60 % more decimated samples
    // for every later pass to work through.
    let m = smooth_length((width + width / 4).max(256));
    let mut z = vec![Complex64::new(0.0, 0.0); m];
    for (v, b) in z.iter_mut().zip(&transform[lo..=hi]) {
        *v = b.c64();
    }
    complex_fft(m, true).process(&mut z);
    // z[j] sits at record sample j·n/m, where the periodic Hann window is hann_m(j); divide it
    // out (it scales line and noise alike), held above 1e-4 at the record's very ends.
    for (v, d) in z.iter_mut().zip(window_divisors(m, n_samples).iter()) {
        *v /= d;
    }
    Ok(LineBand {
        z,
        rate_hz: m as f64 * df,
        shift_hz: lo as f64 * df,
        n_samples,
        sample_rate_hz,
        width_hz: width as f64 * df,
    })
}

/// The smallest length ≥ `min` whose only prime factors are 2, 3 and 5 (fast to transform).
fn smooth_length(min: usize) -> usize {
    let mut best = min.next_power_of_two();
    let mut fives = 1;
    while fives < best {
        let mut threes = fives;
        while threes < best {
            // The smallest power-of-two multiple of threes reaching min.
            let mut length = threes;
            while length < min {
                length *= 2;
            }
            best = best.min(length);
            threes *= 3;
        }
        fives *= 5;
    }
    best
}

/// `line_band`'s divisors `max(hann_m(j), 1e-4)·n`, kept for the last (m, n): every record of
/// a fleet has the same, and a cosine per decimated sample showed in the profile.
fn window_divisors(m: usize, n: usize) -> Arc<Vec<f64>> {
    /// The divisors, with the (m, n) they are for.
    type Divisors = ((usize, usize), Arc<Vec<f64>>);
    static LAST: Mutex<Option<Divisors>> = Mutex::new(None);
    let mut last = LAST.lock().unwrap_or_else(|e| e.into_inner());
    match &*last {
        Some((key, d)) if *key == (m, n) => d.clone(),
        _ => {
            let d: Arc<Vec<f64>> = Arc::new(
                (0..m)
                    .map(|j| {
                        let w = 0.5 - 0.5 * (2.0 * PI * j as f64 / m as f64).cos();
                        w.max(1e-4) * n as f64
                    })
                    .collect(),
            );
            *last = Some(((m, n), d.clone()));
            d
        }
    }
}

/// Pass 2: follows the tracked line through short-time spectra of its band. Returns frame
/// centre times and the line's frequency there, or why it could not.
pub fn ridge(
    band: &LineBand,
    carrier_hz: f64,
    target: &TrackTarget,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    let spacing_hz = target.neighbour_spacing * carrier_hz;
    // The frame lasts as long as a full-rate frame would.
    let full = frame_samples(band.sample_rate_hz, spacing_hz);
    let frame = ((full as f64 / band.decimation()).round() as usize).max(16) & !1;
    let hop = frame / 2;
    let df = band.rate_hz / frame as f64;
    let window: Vec<f64> = (0..frame)
        .map(|k| 0.5 - 0.5 * (2.0 * PI * k as f64 / frame as f64).cos())
        .collect();
    let fft = complex_fft(frame, false);
    let mut buf = vec![Complex64::new(0.0, 0.0); frame];
    let mut power = vec![0.0; frame];
    // Bins that hold the band.
    let last_bin = ((band.width_hz / df).floor() as usize).min(frame - 1);
    let f0 = target.order * carrier_hz;
    let mut times = Vec::new();
    let mut freqs = Vec::new();
    let mut lost = 0usize;
    let mut previous: Option<f64> = None;
    let mut start = 0;
    while start + frame <= band.z.len() {
        for ((b, &x), w) in buf
            .iter_mut()
            .zip(&band.z[start..start + frame])
            .zip(&window)
        {
            *b = x * w;
        }
        fft.process(&mut buf);
        // First frame: anywhere in the search range; then near the last frequency, within a
        // third of the neighbour spacing so that the ridge cannot jump to a sideband.
        let (centre, reach) = match previous {
            None => (f0, f0 * target.search),
            Some(f) => (f, spacing_hz / 3.0),
        };
        let to_bin = |hz: f64| (hz - band.shift_hz) / df;
        let lo = (to_bin(centre - reach).floor().max(1.0)) as usize;
        let hi = (to_bin(centre + reach).ceil().max(0.0) as usize).min(last_bin - 1);
        if lo >= hi {
            return Err("the tracked line left its band".into());
        }
        // Power only where it is looked at: the search range and a margin for the floor.
        let (plo, phi) = (lo.saturating_sub(64).max(1) - 1, (hi + 64).min(last_bin));
        for i in plo..=phi {
            power[i] = buf[i].re * buf[i].re + buf[i].im * buf[i].im;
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
        let f = band.shift_hz + (k as f64 + delta) * df;
        times.push((start + frame / 2) as f64 / band.rate_hz);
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

/// The frequency track read at increasing times: linear between frame centres, held beyond
/// them. Each piece's slope is found once: a division per sample showed in the profile.
struct TrackCursor<'a> {
    times: &'a [f64],
    freqs: &'a [f64],
    /// The frame centre at or before the last time read.
    j: usize,
    slope: f64,
}

impl<'a> TrackCursor<'a> {
    fn new(times: &'a [f64], freqs: &'a [f64]) -> Self {
        let mut cursor = TrackCursor {
            times,
            freqs,
            j: 0,
            slope: 0.0,
        };
        cursor.slope = cursor.slope_after(0);
        cursor
    }

    fn slope_after(&self, j: usize) -> f64 {
        match (self.times.get(j + 1), self.freqs.get(j + 1)) {
            (Some(t1), Some(f1)) => (f1 - self.freqs[j]) / (t1 - self.times[j]),
            _ => 0.0,
        }
    }

    /// The frequency at `t` (no earlier than the last time read), and the piece of the track
    /// it lies on: 0 before the first frame centre, j + 1 after centre j.
    #[inline(always)]
    fn at(&mut self, t: f64) -> (f64, usize) {
        let (times, freqs) = (self.times, self.freqs);
        while self.j + 1 < times.len() && times[self.j + 1] <= t {
            self.j += 1;
            self.slope = self.slope_after(self.j);
        }
        let j = self.j;
        if t <= times[0] {
            (freqs[0], 0)
        } else if j + 1 >= times.len() {
            (freqs[freqs.len() - 1], j + 1)
        } else {
            (freqs[j] + self.slope * (t - times[j]), j + 1)
        }
    }
}

/// `e^{−iθ}` for successive phases θ whose steps change by the same amount along each piece
/// (a frequency linear in time): two complex products a sample instead of a sine and a
/// cosine, which showed in the profile. Taken from θ itself where a piece starts and every
/// [`Rotor::RESYNC`] samples, so rounding never builds up. The steps come from the
/// frequencies, not from differences of θ: θ grows to 10^5-10^6 rad over a record, and its
/// rounding, compounded over a period, would reach 1e-7 rad.
#[derive(Default)]
struct Rotor {
    value: Complex64,
    /// `e^{−i(θ_k − θ_{k−1})}` and its ratio from sample to sample.
    step: Complex64,
    turn: Complex64,
    /// Samples since the value was last taken from θ (0: not yet).
    since: usize,
    piece: usize,
    last_step: f64,
}

impl Rotor {
    const RESYNC: usize = 64;

    /// `e^{−iθ}`, with `step` = θ less the previous θ.
    #[inline(always)]
    fn next(&mut self, theta: f64, step: f64, piece: usize) -> Complex64 {
        let polar = |a: f64| Complex64::from_polar(1.0, -a);
        if self.since == 0 || piece != self.piece || self.since >= Self::RESYNC {
            self.value = polar(theta);
            self.since = 1;
        } else {
            if self.since == 1 {
                self.step = polar(step);
            } else {
                if self.since == 2 {
                    self.turn = polar(step - self.last_step);
                }
                self.step *= self.turn;
            }
            self.value *= self.step;
            self.since += 1;
        }
        self.piece = piece;
        self.last_step = step;
        self.value
    }
}

/// A centred moving average of odd length `len` (shorter at the ends), into `out`, by a
/// running sum: one addition and one subtraction a sample.
fn moving_average(x: &[Complex64], len: usize, out: &mut Vec<Complex64>) {
    let (n, half) = (x.len(), len / 2);
    out.clear();
    out.resize(n, Complex64::new(0.0, 0.0));
    // The windows cut by the ends, summed afresh: `half` samples at each end at most.
    let head = half.min(n);
    for i in (0..head).chain(n.saturating_sub(half).max(head)..n) {
        let (lo, hi) = (i.saturating_sub(half), (i + half + 1).min(n));
        out[i] = x[lo..hi].iter().sum::<Complex64>() / (hi - lo) as f64;
    }
    if n > 2 * half {
        // One reciprocal for the full windows: a division per sample showed in the profile.
        let inverse = 1.0 / len as f64;
        let mut sum: Complex64 = x[..2 * half].iter().sum();
        let (added, removed) = (&x[2 * half..], &x[..n - 2 * half]);
        for ((o, &add), &remove) in out[half..n - half].iter_mut().zip(added).zip(removed) {
            sum += add;
            *o = sum * inverse;
            sum -= remove;
        }
    }
}

/// The angle of `z` in (−π, π]: by the arctangent's series where it is within ±1/8 rad or
/// so, and by `atan2` elsewhere.
#[inline(always)]
fn angle(z: Complex64) -> f64 {
    if z.re > 0.0 && z.im.abs() <= 0.125 * z.re {
        // atan t = t·(1 − t²/3 + t⁴/5 − …): at |t| ≤ 1/8 the terms left out are below 1e-19
        // of it.
        let t = z.im / z.re;
        let t2 = t * t;
        let series = [
            1.0 / 19.0,
            -1.0 / 17.0,
            1.0 / 15.0,
            -1.0 / 13.0,
            1.0 / 11.0,
            -1.0 / 9.0,
            1.0 / 7.0,
            -1.0 / 5.0,
            1.0 / 3.0,
            -1.0,
        ];
        -t * series.iter().fold(0.0, |acc, c| acc * t2 + c)
    } else {
        z.im.atan2(z.re)
    }
}

/// Passes 3 and 4: demodulates the tracked line around the ridge's phase and resamples the
/// record to uniform carrier angle.
pub fn resample(
    signal: &[f32],
    band: &LineBand,
    carrier_hz: f64,
    target: &TrackTarget,
    times: &[f64],
    freqs: &[f64],
) -> Result<Tracked, String> {
    let n = signal.len();
    let m = band.z.len();
    let dt = 1.0 / band.rate_hz;
    // Heterodyne the line to 0 Hz with the ridge's phase (and the band's shift).
    // The heterodyne's phase, with room for the phase map's last point.
    let mut coarse = Vec::with_capacity(m + 1);
    coarse.resize(m, 0.0);
    let mut shifted = vec![Complex64::new(0.0, 0.0); m];
    let mut track = TrackCursor::new(times, freqs);
    let (mut acc, mut f_prev) = (0.0, track.at(0.0).0);
    let mut rotor = Rotor::default();
    let shift_step = 2.0 * PI * band.shift_hz * dt;
    let outputs = shifted.iter_mut().zip(coarse.iter_mut());
    for (i, ((s, c), &z)) in outputs.zip(&band.z).enumerate() {
        let t = i as f64 * dt;
        let (f, piece) = track.at(t);
        let advance = PI * (f + f_prev) * dt;
        if i > 0 {
            acc += advance;
        }
        f_prev = f;
        *c = acc;
        let theta = acc - 2.0 * PI * band.shift_hz * t;
        *s = z * rotor.next(theta, advance - shift_step, piece);
    }
    // Three cascaded moving averages with nulls at multiples of the neighbour spacing remove
    // the strong sidebands. Odd, so that each is centred.
    let spacing_hz = target.neighbour_spacing * carrier_hz;
    let len = ((band.rate_hz / spacing_hz).round() as usize).max(3) | 1;
    let (mut low, mut spare) = (shifted, Vec::new());
    for _ in 0..3 {
        moving_average(&low, len, &mut spare);
        std::mem::swap(&mut low, &mut spare);
    }
    let edge = 3 * (len / 2) + len;
    if m <= 2 * edge + 4 * len {
        return Err("record too short to demodulate the tracked line".into());
    }
    let valid = edge..m - edge;
    // The line's phase on the decimated grid: the heterodyne's phase plus the residual,
    // unwrapped over the valid span (held beyond it) by adding the angle from each sample to
    // the next, which is small where the line is followed (an arctangent a sample showed in
    // the profile). The residual and the amplitude are kept on a grid of half a sideband
    // period, for the confidence.
    let step = (len / 2).max(1);
    let grid: Vec<usize> = valid.clone().step_by(step).collect();
    let (mut grid_residual, mut amps) = (Vec::with_capacity(grid.len()), Vec::new());
    let mut phase = coarse;
    let mut residual = low[valid.start].arg();
    phase[..valid.start].iter_mut().for_each(|p| *p += residual);
    let mut to_grid = 0;
    for i in valid.clone() {
        if i > valid.start {
            residual += angle(low[i] * low[i - 1].conj());
        }
        phase[i] += residual;
        if to_grid == 0 {
            grid_residual.push(residual);
            amps.push(low[i].norm());
            to_grid = step;
        }
        to_grid -= 1;
    }
    phase[valid.end..].iter_mut().for_each(|p| *p += residual);
    let typical = crate::method::spectrum::median(&amps);
    let steady = grid_residual
        .windows(2)
        .zip(amps.windows(2))
        .filter(|(r, a)| (r[1] - r[0]).abs() < 0.5 && a[1] > 0.3 * typical)
        .count();
    let confidence = steady as f64 / (grid.len() - 1).max(1) as f64;

    // One point past its end (record sample n).
    let next = 2.0 * phase[m - 1] - phase[m - 2];
    phase.push(next);
    if phase.windows(2).any(|w| w[1] <= w[0]) {
        return Err("the tracked phase runs backwards: the line was not followed".into());
    }
    let decimation = band.decimation();
    // Phase at a (fractional) record sample.
    let phase_at = |k: f64| {
        let x = k / decimation;
        let i = (x.floor() as usize).min(m - 1);
        phase[i] + (phase[i + 1] - phase[i]) * (x - i as f64)
    };
    let (start, stop) = (phase_at(0.0), phase_at((n - 1) as f64));
    let span = stop - start;
    let step_phase = span / (n - 1) as f64;
    let out = interpolate_at_phase(signal, &phase, decimation, start, step_phase);
    let mean_line_hz = span / (2.0 * PI) / ((n - 1) as f64 / band.sample_rate_hz);
    let profile_times: Vec<f64> = grid.iter().map(|&i| i as f64 * dt).collect();
    let profile_hz: Vec<f64> = grid
        .windows(2)
        .map(|w| {
            (phase[w[1]] - phase[w[0]]) / (2.0 * PI) / ((w[1] - w[0]) as f64 * dt) / target.order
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

/// The record at uniform phase: output sample k sits where the phase map (`phase[g]` at record
/// sample g·decimation, linear between) reaches `start + k·step_phase`. Within one decimated
/// step the phase is linear, so the source position is a linear function of k there: each
/// step's positions are laid down in fixed point, one addition an output sample, and the
/// interpolation kernel then runs over blocks of them.
fn interpolate_at_phase(
    signal: &[f32],
    phase: &[f64],
    decimation: f64,
    start: f64,
    step_phase: f64,
) -> Vec<f32> {
    let sinc = SincTable::shared();
    let n = signal.len();
    let mut out = vec![0.0f32; n];
    let map = PhaseMap {
        phase,
        decimation,
        start,
        step_phase,
    };
    let mut block = Block {
        positions: [0; Block::LEN],
        len: 0,
        first: 0,
    };
    map.for_each_step(n, |step, first, end| match step.fixed_run(first, end, n) {
        Some((mut position, increment)) => {
            let mut k = first;
            while k < end {
                if block.len == 0 {
                    block.first = k;
                }
                let take = (end - k).min(Block::LEN - block.len);
                for slot in &mut block.positions[block.len..block.len + take] {
                    *slot = position;
                    position += increment;
                }
                block.len += take;
                k += take;
                if block.len == Block::LEN {
                    block.interpolate(signal, sinc, &mut out);
                }
            }
        }
        None => {
            // Near the record's ends (taps held at the edges) or where a clamp acts.
            block.interpolate(signal, sinc, &mut out);
            for (o, k) in out[first..end].iter_mut().zip(first..) {
                let at = step.position(k as f64);
                // Truncation is the floor here (at ≥ 0); through i64, which x86-64 converts
                // in one instruction (u64 takes several).
                let j = at as i64 as usize;
                *o = sinc.apply(signal, j, sinc.row(at - j as f64), dot);
            }
        }
    });
    block.interpolate(signal, sinc, &mut out);
    out
}

/// Output positions waiting for the interpolation kernel: `positions[i]` is that of output
/// sample `first + i`, in [`Step::fixed_run`]'s fixed point. Small enough to stay in L1.
struct Block {
    positions: [u64; Block::LEN],
    len: usize,
    first: usize,
}

impl Block {
    const LEN: usize = 512;

    /// Interpolates the waiting positions into `out` and empties the block.
    fn interpolate(&mut self, signal: &[f32], sinc: &SincTable, out: &mut [f32]) {
        let positions = &self.positions[..self.len];
        let out = &mut out[self.first..self.first + self.len];
        self.len = 0;
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above), and every position was laid down
            // by `Step::fixed_run`, which keeps the taps inside the record.
            unsafe { interpolate_fixed_avx2(signal, sinc, positions, out) };
            return;
        }
        for (o, &p) in out.iter_mut().zip(positions) {
            let (j, row) = fixed_sample(p);
            let taps = signal[j + 1 - TAPS / 2..j + 1 + TAPS / 2]
                .try_into()
                .expect("TAPS samples");
            *o = dot(taps, &sinc.weights[row].0);
        }
    }
}

/// The left neighbour and the table row of a fixed-point position.
#[inline(always)]
fn fixed_sample(p: u64) -> (usize, usize) {
    (
        (p >> 32) as usize,
        ((p >> 20) & (PHASES as u64 - 1)) as usize,
    )
}

/// The interpolation kernel on AVX2, eight output samples at a time: for each, two 8-lane
/// products of taps and weights, added, then the lane sums of eight by horizontal additions
/// in [`dot`]'s order. The same bits as [`dot`].
///
/// # Safety
/// The CPU must have AVX2, and every position's taps, samples `j − 7 ..= j + 8`, must lie in
/// `signal`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn interpolate_fixed_avx2(
    signal: &[f32],
    sinc: &SincTable,
    positions: &[u64],
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let (s, w) = (signal.as_ptr(), sinc.weights.as_ptr().cast::<f32>());
    // Products of taps and weights, elements 0..8 and 8..16.
    let products = |p: u64| {
        let (j, row) = fixed_sample(p);
        debug_assert!(j + 1 >= TAPS / 2 && j + 1 + TAPS / 2 <= signal.len());
        // SAFETY: the taps lie in `signal` (this function's contract); the row is one of the
        // table's, 64-byte aligned.
        unsafe {
            let (taps, weights) = (s.add(j + 1 - TAPS / 2), w.add(row * TAPS));
            (
                _mm256_mul_ps(_mm256_loadu_ps(taps), _mm256_load_ps(weights)),
                _mm256_mul_ps(_mm256_loadu_ps(taps.add(8)), _mm256_load_ps(weights.add(8))),
            )
        }
    };
    // Each output's eight lane partials `v[l] = s[l]·w[l] + s[8+l]·w[8+l]`.
    let partials = |p: u64| {
        let (a, b) = products(p);
        _mm256_add_ps(a, b)
    };
    let mut chunks = out.chunks_exact_mut(8);
    for (o, p) in (&mut chunks).zip(positions.chunks_exact(8)) {
        let v: [__m256; 8] = std::array::from_fn(|i| partials(p[i]));
        // hadd adds neighbouring lanes within each half: twice gives, for four outputs,
        // `(v0 + v1) + (v2 + v3)` in the low half and `(v4 + v5) + (v6 + v7)` in the high.
        let quad = |a, b, c, d| _mm256_hadd_ps(_mm256_hadd_ps(a, b), _mm256_hadd_ps(c, d));
        let (first, second) = (quad(v[0], v[1], v[2], v[3]), quad(v[4], v[5], v[6], v[7]));
        let low = _mm256_permute2f128_ps::<0x20>(first, second);
        let high = _mm256_permute2f128_ps::<0x31>(first, second);
        // SAFETY: `o` holds eight floats.
        unsafe { _mm256_storeu_ps(o.as_mut_ptr(), _mm256_add_ps(low, high)) };
    }
    let rest = positions.len() / 8 * 8;
    for (o, &p) in chunks.into_remainder().iter_mut().zip(&positions[rest..]) {
        let (j, row) = fixed_sample(p);
        // SAFETY: as above.
        let taps = unsafe { &*s.add(j + 1 - TAPS / 2).cast::<[f32; TAPS]>() };
        *o = dot(taps, &sinc.weights[row].0);
    }
}

/// The phase map of [`interpolate_at_phase`] (`phase[g]` at record sample g·decimation,
/// linear between) and the uniform phase grid `start + k·step_phase` of the output.
struct PhaseMap<'a> {
    phase: &'a [f64],
    decimation: f64,
    start: f64,
    step_phase: f64,
}

impl PhaseMap<'_> {
    /// Calls `body(step, first, end)` for each decimated step with the output samples
    /// `first..end` (of `n`) whose phase falls in it (all the rest in the last step). A sample
    /// within rounding of a step's end may go to either side: the map is continuous there.
    #[inline(always)]
    fn for_each_step(&self, n: usize, mut body: impl FnMut(&Step, usize, usize)) {
        let (phase, start, step_phase) = (self.phase, self.start, self.step_phase);
        let per_radian = 1.0 / step_phase;
        let m = phase.len() - 1;
        let mut k = 0usize;
        for g in 0..m {
            let step = Step {
                p0: phase[g],
                samples_per_radian: self.decimation / (phase[g + 1] - phase[g]),
                origin: g as i64 as f64 * self.decimation,
                start,
                step_phase,
                last: (n - 1) as i64 as f64,
            };
            let first = k;
            k = if g + 1 == m {
                n
            } else {
                // The first sample whose phase reaches the step's end, by a ceiling without
                // a libm call (NaN gives none).
                let x = (phase[g + 1] - start) * per_radian;
                let below = x as i64;
                let ceiling = below + i64::from((below as f64) < x);
                ceiling.clamp(first as i64, n as i64) as usize
            };
            body(&step, first, k);
        }
    }
}

/// One decimated step of the phase map: there the source position of output sample k is
/// linear in k.
struct Step {
    p0: f64,
    samples_per_radian: f64,
    origin: f64,
    start: f64,
    step_phase: f64,
    last: f64,
}

impl Step {
    /// The (fractional) record sample of output sample `k`, within `0..=last`.
    #[inline(always)]
    fn position(&self, k: f64) -> f64 {
        let target_phase = self.start + k * self.step_phase;
        (self.origin + (target_phase - self.p0).max(0.0) * self.samples_per_radian).min(self.last)
    }

    /// The positions of output samples `first..end` (of `n`) as a run in fixed point: the
    /// first, and the increment from one to the next, with 32 fractional bits and biased by
    /// half a table row, so that the bits above 32 are the left neighbour and the next 12 the
    /// nearest row. None where a tap would fall outside the record (the edges are held there)
    /// or a clamp of [`Step::position`] acts, beyond 2^31 samples, and for NaN.
    #[inline(always)]
    fn fixed_run(&self, first: usize, end: usize, n: usize) -> Option<(u64, u64)> {
        const ONE: f64 = (1u64 << 32) as f64;
        if end <= first {
            return None;
        }
        let slope = self.step_phase * self.samples_per_radian;
        let at = self.origin
            + (self.start + first as i64 as f64 * self.step_phase - self.p0)
                * self.samples_per_radian;
        let last = at + (end - 1 - first) as i64 as f64 * slope;
        // A sample's margin either side covers the bias and the increments' rounding.
        let inside = at >= self.origin
            && at >= TAPS as f64 / 2.0
            && last + (TAPS / 2 + 2) as f64 <= n as i64 as f64
            && (0.0..4.0).contains(&slope)
            // Positions fit 31 integer bits, so that neither conversion nor sum overflows.
            && last < (1u64 << 31) as f64;
        if !inside {
            return None;
        }
        let half_row = 1u64 << (32 - PHASES.trailing_zeros() - 1);
        // Through i64, which x86-64 converts in one instruction; both are positive here.
        Some((
            (at * ONE) as i64 as u64 + half_row,
            (slope * ONE + 0.5) as i64 as u64,
        ))
    }
}

/// Band-limited interpolation: a Kaiser-windowed sinc of 16 taps, tabulated at 4096
/// fractional positions. It keeps lines up to 0.4 of the sample rate (the third mesh harmonic
/// at 12 kHz) within a few tenths of a dB, where a cubic loses 2.5 dB.
struct SincTable {
    /// One row per fractional position, each one cache line (a row read per output sample).
    weights: Vec<Row>,
}

const TAPS: usize = 16;

#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Row([f32; TAPS]);
const PHASES: usize = 4096;

impl SincTable {
    /// The one table, built on first use.
    fn shared() -> &'static SincTable {
        static SINC: std::sync::OnceLock<SincTable> = std::sync::OnceLock::new();
        SINC.get_or_init(SincTable::new)
    }

    /// Built once a process, on first use: the sixteen taps of a row side by side, so that
    /// the Bessel series runs in SIMD lanes, and one sine a row (every tap's sine is ± the
    /// same), which took 3.5 ms a process before.
    fn new() -> Self {
        let half = (TAPS / 2) as f64;
        let beta = 7.0;
        // 1/k² for the Bessel series' terms: at β = 7 the 24th is below 1e-22 of the sum.
        let inverse_squares: [f64; 24] = std::array::from_fn(|k| 1.0 / (k * k).max(1) as f64);
        // Modified Bessel function of the first kind, order 0 (series), of each lane.
        let i0 = |x: [f64; TAPS]| {
            let quarter_squares = x.map(|x| (x / 2.0) * (x / 2.0));
            let (mut sum, mut term) = ([1.0; TAPS], [1.0; TAPS]);
            for c in &inverse_squares[1..] {
                for i in 0..TAPS {
                    term[i] *= quarter_squares[i] * c;
                    sum[i] += term[i];
                }
            }
            sum
        };
        let norm = i0([beta; TAPS])[0];
        let weights = (0..=PHASES)
            .map(|p| {
                let u = p as f64 / PHASES as f64;
                let sin_u = (PI * u).sin();
                // Tap i sits at sample offset i − (TAPS/2 − 1) from the left neighbour.
                let x: [f64; TAPS] = std::array::from_fn(|i| i as f64 - (half - 1.0) - u);
                let kaiser = i0(x.map(|x| {
                    let r = x / half;
                    beta * (1.0 - r * r).max(0.0).sqrt()
                }));
                let w: [f64; TAPS] = std::array::from_fn(|i| {
                    // sin(π(c − u)) = −(−1)^c·sin(πu) for the integer c = x + u.
                    let sinc = if x[i].abs() < 1e-12 {
                        1.0
                    } else {
                        let sign = if (i + TAPS / 2 + 1).is_multiple_of(2) {
                            -1.0
                        } else {
                            1.0
                        };
                        sign * sin_u / (PI * x[i])
                    };
                    let inside = (x[i] / half).abs() < 1.0;
                    if inside {
                        sinc * kaiser[i] / norm
                    } else {
                        0.0
                    }
                });
                let sum: f64 = w.iter().sum();
                Row(w.map(|v| (v / sum) as f32))
            })
            .collect();
        SincTable { weights }
    }

    /// The weights for fraction `u` ∈ [0, 1] between two samples: the nearest of the
    /// tabulated positions, by truncation (without a libm call per sample).
    #[inline(always)]
    fn row(&self, u: f64) -> &[f32; TAPS] {
        &self.weights[((u * PHASES as f64 + 0.5) as i64 as usize).min(PHASES)].0
    }

    /// `x` between samples `j` and `j+1`, with the weights `w` of the fraction (edges held).
    #[inline(always)]
    fn apply(
        &self,
        x: &[f32],
        j: usize,
        w: &[f32; TAPS],
        dot: impl Fn(&[f32; TAPS], &[f32; TAPS]) -> f32,
    ) -> f32 {
        let first = j as isize - (TAPS as isize / 2 - 1);
        if first >= 0 && (first as usize + TAPS) <= x.len() {
            let s: &[f32; TAPS] = x[first as usize..first as usize + TAPS]
                .try_into()
                .expect("TAPS samples");
            dot(s, w)
        } else {
            let last = x.len() as isize - 1;
            (0..TAPS)
                .map(|i| x[(first + i as isize).clamp(0, last) as usize] * w[i])
                .sum()
        }
    }
}

/// The 16-tap dot product of the interpolator, in eight lanes: per lane
/// `v[l] = s[l]·w[l] + s[8+l]·w[8+l]`, then `((v0 + v1) + (v2 + v3)) + ((v4 + v5) + (v6 + v7))`.
/// Every variant sums in this order, so SSE, AVX2 and plain code give the same bits.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn dot(s: &[f32; TAPS], w: &[f32; TAPS]) -> f32 {
    use std::arch::x86_64::{_mm_add_ps, _mm_loadu_ps, _mm_mul_ps};
    // SAFETY: SSE is always present on x86-64, and every load reads four of the sixteen
    // elements of `s` and `w` (offsets 0, 4, 8, 12), in bounds.
    unsafe {
        let p = |i: usize| {
            _mm_mul_ps(
                _mm_loadu_ps(s.as_ptr().add(i)),
                _mm_loadu_ps(w.as_ptr().add(i)),
            )
        };
        horizontal_sum(_mm_add_ps(p(0), p(8))) + horizontal_sum(_mm_add_ps(p(4), p(12)))
    }
}

/// `(x0 + x1) + (x2 + x3)`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn horizontal_sum(x: std::arch::x86_64::__m128) -> f32 {
    let mut l = [0.0f32; 4];
    // SAFETY: SSE is always present on x86-64; the store writes the four lanes.
    unsafe { std::arch::x86_64::_mm_storeu_ps(l.as_mut_ptr(), x) };
    (l[0] + l[1]) + (l[2] + l[3])
}

#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
fn dot(s: &[f32; TAPS], w: &[f32; TAPS]) -> f32 {
    let v: [f32; 8] = std::array::from_fn(|l| s[l] * w[l] + s[8 + l] * w[8 + l]);
    ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]))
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

/// Decides and applies tracking for one record, from the record and its Hann-windowed
/// transform. Returns the signal to analyse (None when not tracked), the carrier speed to
/// start from, and what was done.
pub fn track<B: Bin>(
    signal: &[f32],
    transform: &[B],
    sample_rate_hz: f64,
    carrier_hz: f64,
    target: &TrackTarget,
    mode: TrackingMode,
    smear_bins_per_hz: f64,
) -> (Option<Vec<f32>>, f64, TrackInfo) {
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
    let followed = line_band(transform, signal.len(), sample_rate_hz, carrier_hz, target)
        .and_then(|band| ridge(&band, carrier_hz, target).map(|r| (band, r)));
    let (band, (times, freqs)) = match followed {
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
    match resample(signal, &band, carrier_hz, target, &times, &freqs) {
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

    /// The interpolation as first written, one output sample at a time with the step found by
    /// scanning: the reference for the per-step (and AVX2) version.
    fn interpolate_by_scan(
        signal: &[f32],
        phase: &[f64],
        decimation: f64,
        start: f64,
        step_phase: f64,
    ) -> Vec<f32> {
        let sinc = SincTable::new();
        let (n, m) = (signal.len(), phase.len() - 1);
        let mut out = Vec::with_capacity(n);
        let mut k = 0usize;
        for g in 0..m {
            let (p0, p1) = (phase[g], phase[g + 1]);
            let samples_per_radian = decimation / (p1 - p0);
            while k < n {
                let target_phase = start + k as f64 * step_phase;
                if target_phase >= p1 && g + 1 != m {
                    break;
                }
                let at = (g as f64 * decimation
                    + (target_phase - p0).max(0.0) * samples_per_radian)
                    .min((n - 1) as f64);
                let j = at as i64 as usize;
                out.push(sinc.apply(signal, j, sinc.row(at - j as f64), dot));
                k += 1;
            }
        }
        out
    }

    /// The fixed-point runs against the per-sample scan in f64: a position differs by
    /// nanosamples, so an output differs only where that moves it to the neighbouring table
    /// row, and then by about the table's resolution.
    #[test]
    fn interpolation_in_fixed_point_follows_the_per_sample_scan() {
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (n, m) in [
            (4096usize, 256usize),
            (10_007, 613),
            (333, 64),
            (1 << 16, 4096),
        ] {
            let signal: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            // A phase map that speeds up and slows down by up to ±20 % per step.
            let mut phase = vec![0.3];
            for _ in 0..m {
                let last = *phase.last().unwrap();
                phase.push(last + 0.7 * rng.gen_range(0.8..1.2));
            }
            let decimation = n as f64 / m as f64;
            let at = |k: f64| {
                let x = k / decimation;
                let i = (x.floor() as usize).min(m - 1);
                phase[i] + (phase[i + 1] - phase[i]) * (x - i as f64)
            };
            let (start, stop) = (at(0.0), at((n - 1) as f64));
            let step_phase = (stop - start) / (n - 1) as f64;
            let want = interpolate_by_scan(&signal, &phase, decimation, start, step_phase);
            let got = interpolate_at_phase(&signal, &phase, decimation, start, step_phase);
            assert_eq!(got.len(), want.len());
            let differ: Vec<f32> = got
                .iter()
                .zip(&want)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .map(|(a, b)| (a - b).abs())
                .collect();
            // A neighbouring row moves the output by at most Σ|Δw| ≈ 16·π/4096 for samples
            // within ±1.
            let worst = differ.iter().cloned().fold(0.0, f32::max);
            assert!(worst < 0.02, "n = {n}, m = {m}: worst difference {worst}");
            assert!(
                differ.len() * 1000 <= n,
                "n = {n}, m = {m}: {} of {n} outputs differ",
                differ.len()
            );
        }
    }

    /// The AVX2 kernel against the plain one on the same positions: the same bits.
    #[test]
    fn the_kernels_give_the_same_bits() {
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let n = 5000;
        let signal: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let sinc = SincTable::shared();
        let mut block = Block {
            positions: [0; Block::LEN],
            len: 0,
            first: 3,
        };
        for p in block.positions.iter_mut().take(Block::LEN - 5) {
            *p = rng.gen_range(8u64 << 32..((n as u64 - 9) << 32));
        }
        block.len = Block::LEN - 5;
        let mut plain = vec![0.0f32; n];
        for (o, &p) in plain[3..].iter_mut().zip(&block.positions[..block.len]) {
            let (j, row) = fixed_sample(p);
            *o = dot(
                signal[j - 7..j + 9].try_into().unwrap(),
                &sinc.weights[row].0,
            );
        }
        let mut fast = vec![0.0f32; n];
        block.interpolate(&signal, sinc, &mut fast);
        assert!(plain
            .iter()
            .zip(&fast)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        assert!(plain[3..3 + Block::LEN - 5].iter().all(|v| *v != 0.0));
    }

    /// The running sum against the window summed afresh at every sample, ends included.
    #[test]
    fn the_moving_average_is_the_mean_of_its_window() {
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (n, len) in [
            (1000usize, 21usize),
            (30, 21),
            (21, 21),
            (5, 21),
            (7, 3),
            (1, 3),
        ] {
            let x: Vec<Complex64> = (0..n)
                .map(|_| Complex64::new(rng.gen_range(-1.0..1.0), rng.gen_range(5.0..6.0)))
                .collect();
            let mut got = vec![Complex64::new(9.0, 9.0); 3];
            moving_average(&x, len, &mut got);
            assert_eq!(got.len(), n);
            for (i, g) in got.iter().enumerate() {
                let window = &x[i.saturating_sub(len / 2)..(i + len / 2 + 1).min(n)];
                let want = window.iter().sum::<Complex64>() / window.len() as f64;
                assert!((g - want).norm() < 1e-12, "n = {n}, len = {len}, i = {i}");
            }
        }
    }

    #[test]
    fn the_angle_is_atan2() {
        let mut worst = 0.0f64;
        for k in 0..20_000 {
            let a = -PI + 2.0 * PI * k as f64 / 20_000.0;
            let z = Complex64::from_polar(0.5 + k as f64 * 1e-4, a);
            worst = worst.max((angle(z) - z.im.atan2(z.re)).abs());
            for small in [1e-9, -3e-5, 0.1, 0.124] {
                let z = Complex64::new(2.0, 2.0 * small);
                worst = worst.max((angle(z) - z.im.atan2(z.re)).abs());
            }
        }
        assert!(worst < 1e-15, "{worst}");
        assert_eq!(angle(Complex64::new(-1.0, 0.0)), PI);
    }

    #[test]
    fn smooth_lengths_are_the_smallest_of_small_factors() {
        let smooth = |mut x: usize| {
            for p in [2, 3, 5] {
                while x.is_multiple_of(p) {
                    x /= p;
                }
            }
            x == 1
        };
        for min in [1usize, 2, 7, 100, 256, 257, 1000, 51_065, 65_537, 100_001] {
            let m = smooth_length(min);
            assert!(m >= min && smooth(m), "{min} → {m}");
            assert!(
                (min..m).all(|x| !smooth(x)),
                "{min} → {m}: a smaller one exists"
            );
        }
        assert_eq!(smooth_length(51_065), 51_200);
    }

    /// The rotor against the sine and cosine it replaces: a phase quadratic in pieces (a
    /// frequency linear between frame centres, held at the ends), over far more samples than
    /// the resynchronisation period, with large phases.
    #[test]
    fn the_rotor_is_the_polar_of_its_phase() {
        let (dt, f0) = (1.0 / 1250.0, 310.0);
        let mut rotor = Rotor::default();
        let (mut theta, mut worst) = (1.0e4, 0.0f64);
        for i in 0..20_000usize {
            let piece = i / 700;
            let slope = [3.0, -1.5, 0.25][piece % 3];
            let f = f0 + slope * (i % 700) as f64 * dt;
            let step = 2.0 * PI * f * dt;
            theta += step;
            let got = rotor.next(theta, step, piece);
            let want = Complex64::from_polar(1.0, -theta);
            worst = worst.max((got - want).norm());
        }
        assert!(worst < 1e-10, "{worst}");
        // Restarted at a new piece, it is exact there.
        let at = rotor.next(theta + 1.0, 1.0, 99);
        assert_eq!(at, Complex64::from_polar(1.0, -(theta + 1.0)));
    }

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

    fn record(g: &Gearbox, sensor: &SensorConfig, profile: SpeedProfile, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let cond = ideal_condition(g, sensor, None);
        let fc = 913.0 / 60.0;
        crate::simulate::synth::synthesize(g, sensor, &cond, fc, profile, &mut rng)
            .into_iter()
            .map(|v| v as f32)
            .collect()
    }

    /// `track` of a record, with the record's transform as `prepare` takes it.
    fn track_record(
        z: &[f32],
        fc: f64,
        plan: &Plan,
        mode: TrackingMode,
        smear: f64,
    ) -> (Option<Vec<f32>>, f64, TrackInfo) {
        let an = SpectrumAnalyzer::new(z.len(), FS);
        an.with_transform(z, |x| track(z, x, FS, fc, &plan.track_target, mode, smear))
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
            let an = SpectrumAnalyzer::new(N, FS);
            let band = an
                .with_transform(&z, |x| line_band(x, N, FS, fc * 1.01, &plan.track_target))
                .unwrap();
            let (times, freqs) = ridge(&band, fc * 1.01, &plan.track_target).unwrap();
            let t = resample(&z, &band, fc * 1.01, &plan.track_target, &times, &freqs).unwrap();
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
            let (signal, mean, info) = track_record(
                &z,
                fc * 0.99,
                &plan,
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
        let (signal, _, info) = track_record(
            &z,
            913.0 / 60.0,
            &plan,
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
        let noise: Vec<f32> = noise.iter().map(|&v| v as f32).collect();
        let (signal, _, info) = track_record(&noise, 913.0 / 60.0, &plan, TrackingMode::On, 10.0);
        assert!(signal.is_none());
        assert!(
            info.note.as_deref().unwrap_or("").contains("no tracking"),
            "{info:?}"
        );
    }
}
