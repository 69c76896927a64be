//! The vibration spectrum V(f) (paper step 1, after preprocessing) and the refinement of the
//! carrier speed from the record itself.
//!
//! Spectra are amplitude-scaled one-sided Hann spectra: a sinusoid of amplitude A that falls on
//! a bin reads |V| = A there, and the energy of any line summed over its main lobe is
//! A²·ENBW, whatever its position between bins.

use realfft::{RealFftPlanner, RealToComplex};
use rustfft::num_complex::{Complex32, Complex64};
use std::cell::RefCell;
use std::sync::{Arc, Mutex};

/// Equivalent noise bandwidth of the Hann window, in bins.
pub const HANN_ENBW: f64 = 1.5;

/// An amplitude spectrum, up to the highest bin a plan needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Spectrum {
    /// |V| per bin, amplitude-scaled.
    pub magnitude: Vec<f64>,
    /// Bin spacing in Hz (sample_rate / n_samples).
    pub df: f64,
}

impl Spectrum {
    /// The amplitude spectrum of a transform up to bin `max_bin` (inclusive, clamped to the
    /// transform), |bin|·`scale` per bin.
    pub fn from_bins<B: Bin>(bins: &[B], max_bin: usize, scale: f64, df: f64) -> Spectrum {
        let top = max_bin.min(bins.len() - 1);
        Spectrum {
            magnitude: bins[..=top].iter().map(|b| b.magnitude() * scale).collect(),
            df,
        }
    }

    /// Linear interpolation of |V| at a fractional bin.
    pub fn magnitude_at(&self, bin: f64) -> f64 {
        if bin < 0.0 {
            return 0.0;
        }
        // bin ≥ 0 (NaN gives 0 either way): the cast is the floor, without a call to libm.
        let i = bin as usize;
        if i + 1 >= self.magnitude.len() {
            return 0.0;
        }
        let t = bin - i as f64;
        self.magnitude[i] * (1.0 - t) + self.magnitude[i + 1] * t
    }

    /// The local maximum within ±`reach` bins of `bin`, interpolated by a parabola through the
    /// log magnitudes (near-exact for a Hann main lobe). Returns (fractional bin, magnitude).
    pub fn peak_near(&self, bin: f64, reach: usize) -> Option<(f64, f64)> {
        let centre = bin.round() as isize;
        let lo = (centre - reach as isize).max(1) as usize;
        let hi = ((centre + reach as isize) as usize).min(self.magnitude.len().checked_sub(2)?);
        if lo > hi {
            return None;
        }
        let k = (lo..=hi).max_by(|&a, &b| self.magnitude[a].total_cmp(&self.magnitude[b]))?;
        let m = &self.magnitude;
        Some((parabolic_peak(k, m[k - 1], m[k], m[k + 1]), m[k]))
    }
}

/// The fractional bin of a peak at bin `k` with magnitudes `a`, `b`, `c` at k − 1, k, k + 1:
/// the vertex of the parabola through their logs (near-exact for a Hann main lobe).
pub fn parabolic_peak(k: usize, a: f64, b: f64, c: f64) -> f64 {
    let (a, b, c) = (a.max(1e-300).ln(), b.max(1e-300).ln(), c.max(1e-300).ln());
    let denom = a - 2.0 * b + c;
    let delta = if denom < 0.0 {
        (0.5 * (a - c) / denom).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    k as f64 + delta
}

/// One bin of a record's transform. Everything downstream of the transform reads bins as
/// f64, whatever precision the transform ran in.
pub trait Bin: Copy + Send + Sync {
    fn c64(self) -> Complex64;
    /// |bin|², without `norm()`'s overflow-safe hypot (it costs more than the butterflies).
    fn power(self) -> f64;
    /// |bin|, in the bin's own precision (an f32 square root vectorises four or eight to an
    /// instruction; the f64 one of an f32 power took a tenth of a record's preparation).
    fn magnitude(self) -> f64;
}

impl Bin for Complex32 {
    #[inline]
    fn c64(self) -> Complex64 {
        Complex64::new(self.re as f64, self.im as f64)
    }
    #[inline]
    fn power(self) -> f64 {
        (self.re * self.re + self.im * self.im) as f64
    }
    #[inline]
    fn magnitude(self) -> f64 {
        (self.re * self.re + self.im * self.im).sqrt() as f64
    }
}

impl Bin for Complex64 {
    #[inline]
    fn c64(self) -> Complex64 {
        self
    }
    #[inline]
    fn power(self) -> f64 {
        self.re * self.re + self.im * self.im
    }
    #[inline]
    fn magnitude(self) -> f64 {
        self.power().sqrt()
    }
}

/// A sample as a record may hold it.
pub trait Sample: Copy + Send + Sync {
    fn to_f32(self) -> f32;

    /// A record as f32 (order tracking resamples f32): converted, or borrowed if it is.
    fn to_f32s(signal: &[Self]) -> std::borrow::Cow<'_, [f32]> {
        match Self::as_f32s(signal) {
            Some(samples) => samples.into(),
            None => signal.iter().map(|v| v.to_f32()).collect::<Vec<_>>().into(),
        }
    }

    /// The samples themselves when they are f32.
    fn as_f32s(_signal: &[Self]) -> Option<&[f32]> {
        None
    }
}

impl Sample for f32 {
    #[inline]
    fn to_f32(self) -> f32 {
        self
    }

    fn as_f32s(signal: &[f32]) -> Option<&[f32]> {
        Some(signal)
    }
}

impl Sample for f64 {
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
}

/// int16 ADC counts as stored: every count is exact in f32.
impl Sample for i16 {
    #[inline]
    fn to_f32(self) -> f32 {
        f32::from(self)
    }
}

/// The sum of a record's samples, accumulated in f64 over short f32 runs (eight lanes, so
/// that it vectorises; a run of 1024 keeps the f32 part exact to ~1e-5 relative). NaN or
/// infinity in the record makes it non-finite.
pub fn sum<S: Sample>(signal: &[S]) -> f64 {
    signal.chunks(SUM_RUN).map(run_sum).sum()
}

/// Samples per f32 run of [`sum`].
pub const SUM_RUN: usize = 1024;

/// One run's part of [`sum`]: eight f32 lanes, then their f64 total and the tail's.
#[inline]
pub fn run_sum<S: Sample>(run: &[S]) -> f64 {
    let mut lanes = [0.0f32; 8];
    let mut blocks = run.chunks_exact(8);
    for b in &mut blocks {
        for (l, v) in lanes.iter_mut().zip(b) {
            *l += v.to_f32();
        }
    }
    run_total(lanes, blocks.remainder())
}

/// The end of [`run_sum`]: the lanes' f64 total, then the tail's (past the last whole block of
/// eight). Callers that sum the lanes themselves finish here, to keep the same bits.
#[inline]
pub fn run_total<S: Sample>(lanes: [f32; 8], tail: &[S]) -> f64 {
    let tail: f64 = tail.iter().map(|v| v.to_f32() as f64).sum();
    lanes.iter().map(|&l| l as f64).sum::<f64>() + tail
}

/// Why no speed was found in a record whose samples are too large for an f32 spectrum: a bin
/// of the Hann transform reaches at most the samples' peak times n/2, and past √f32::MAX its
/// power overflows (the lines read infinite, the speed search finds nothing). None when the
/// samples fit; `peak` is their largest magnitude, `n` the record's length.
pub fn too_large_for_f32(peak: f64, n: usize) -> Option<String> {
    let limit = (f32::MAX as f64).sqrt() / (n as f64 / 2.0);
    (peak >= limit).then(|| {
        format!(
            "its samples reach {peak:.3e}, too large for an f32 spectrum of {n} samples \
             (at most about {limit:.1e}): divide the records and the baseline by the same \
             factor (a change of unit)"
        )
    })
}

/// The largest magnitude of the samples, for [`too_large_for_f32`] (an error path only).
pub fn peak<S: Sample>(signal: &[S]) -> f64 {
    signal
        .iter()
        .map(|v| v.to_f32().abs() as f64)
        .fold(0.0, f64::max)
}

/// What a record's preparation needs of a spectrum analyzer: the record's Hann-windowed
/// transform. [`SpectrumAnalyzer`] runs it in f32; a test can run an f64 reference.
pub trait Transform: Sync {
    type Bin: Bin;
    fn n_samples(&self) -> usize;
    /// Bin spacing in Hz.
    fn df(&self) -> f64;
    /// |bin|·scale is the amplitude |V| of a line on the bin.
    fn scale(&self) -> f64;
    /// Runs `f` on the unscaled FFT (bins 0..=n/2) of `signal` (length n) with `mean` removed
    /// and the periodic Hann window applied.
    fn transform<S: Sample, R>(
        &self,
        signal: &[S],
        mean: f64,
        f: impl FnOnce(&[Self::Bin]) -> R,
    ) -> R;
}

/// Computes f32 spectra of one record length. Cheap to share across threads.
pub struct SpectrumAnalyzer {
    n: usize,
    sample_rate_hz: f64,
    window: Vec<f32>,
    fft: Arc<dyn RealToComplex<f32>>,
    scale: f64,
}

impl SpectrumAnalyzer {
    pub fn new(n: usize, sample_rate_hz: f64) -> Self {
        // One planner per process: realfft reuses twiddles for equal lengths.
        static PLANNER: Mutex<Option<RealFftPlanner<f32>>> = Mutex::new(None);
        // Planning (the twiddles) and the window are a few tens of ms at 2^20, once per
        // process and length: side by side.
        let (fft, window) = rayon::join(
            || {
                let mut guard = PLANNER.lock().unwrap_or_else(|e| e.into_inner());
                guard
                    .get_or_insert_with(RealFftPlanner::new)
                    .plan_fft_forward(n)
            },
            || periodic_hann(n),
        );
        // Σ of the periodic Hann is n/2 exactly (Σ cos 2πk/n = 0 for n ≥ 2).
        let scale = if n >= 2 { 4.0 / n as f64 } else { 2.0 };
        SpectrumAnalyzer {
            n,
            sample_rate_hz,
            window,
            fft,
            scale,
        }
    }

    pub fn n_samples(&self) -> usize {
        self.n
    }

    pub fn df(&self) -> f64 {
        self.sample_rate_hz / self.n as f64
    }

    /// Runs `f` on the windowed, unscaled FFT of `signal` (length n, mean removed).
    pub fn with_transform<S: Sample, R>(
        &self,
        signal: &[S],
        f: impl FnOnce(&[Complex32]) -> R,
    ) -> R {
        self.run(signal, sum(signal) / self.n as f64, f)
    }

    /// The amplitude spectrum of `signal` (length n) up to bin `max_bin` (inclusive, clamped
    /// to Nyquist). The signal's mean is removed first.
    pub fn analyze<S: Sample>(&self, signal: &[S], max_bin: usize) -> Spectrum {
        self.with_transform(signal, |bins| {
            Spectrum::from_bins(bins, max_bin, self.scale, self.df())
        })
    }

    /// Mean removal and window in one pass into the FFT's input; the output buffer comes
    /// from the calling thread's pool, so a transform taken inside another's `f` (a tracked
    /// record's second spectrum) gets its own, and buffers are reused from record to record.
    fn run<S: Sample, R>(&self, signal: &[S], mean: f64, f: impl FnOnce(&[Complex32]) -> R) -> R {
        assert_eq!(signal.len(), self.n, "analyzer built for another length");
        thread_local! {
            static WORK: RefCell<(Vec<f32>, Vec<Complex32>)> =
                const { RefCell::new((Vec::new(), Vec::new())) };
            static OUTPUTS: RefCell<Vec<Vec<Complex32>>> = const { RefCell::new(Vec::new()) };
        }
        let mut output = OUTPUTS.with(|p| p.borrow_mut().pop()).unwrap_or_default();
        output.resize(self.n / 2 + 1, Complex32::new(0.0, 0.0));
        WORK.with(|w| {
            let (input, scratch) = &mut *w.borrow_mut();
            let mean = mean as f32;
            input.clear();
            input.extend(
                signal
                    .iter()
                    .zip(&self.window)
                    .map(|(&x, &w)| (x.to_f32() - mean) * w),
            );
            scratch.resize(self.fft.get_scratch_len(), Complex32::new(0.0, 0.0));
            self.fft
                .process_with_scratch(input, &mut output, scratch)
                .expect("buffer sizes come from the plan");
        });
        let r = f(&output);
        OUTPUTS.with(|p| p.borrow_mut().push(output));
        r
    }
}

/// The periodic Hann window of length `n`, in f32 from f64 cosines of the first quarter
/// only: w(n/2 − k) = 1 − w(k) and w(n − k) = w(k) give the rest (a 2^20 window costs 2^18
/// cosines, not 2^21 as it did: a tenth of a short run).
pub fn periodic_hann(n: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let hann = |k: usize| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos();
    if n < 8 || !n.is_multiple_of(4) {
        return (0..n).map(|k| hann(k) as f32).collect();
    }
    let q = n / 4;
    // The cosines over the threads (they are most of the cost), in f64 as before the split.
    let quarter: Vec<f64> = (0..q + 1)
        .into_par_iter()
        .with_min_len(4096)
        .map(hann)
        .collect();
    let mut w = vec![0.0f32; n];
    for k in 0..=q {
        w[k] = quarter[k] as f32;
    }
    for k in q + 1..=n / 2 {
        w[k] = (1.0 - quarter[n / 2 - k]) as f32;
    }
    for k in n / 2 + 1..n {
        w[k] = w[n - k];
    }
    w
}

impl Transform for SpectrumAnalyzer {
    type Bin = Complex32;
    fn n_samples(&self) -> usize {
        self.n
    }
    fn df(&self) -> f64 {
        SpectrumAnalyzer::df(self)
    }
    fn scale(&self) -> f64 {
        self.scale
    }
    fn transform<S: Sample, R>(
        &self,
        signal: &[S],
        mean: f64,
        f: impl FnOnce(&[Complex32]) -> R,
    ) -> R {
        self.run(signal, mean, f)
    }
}

/// The carrier speed found in a record.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedEstimate {
    pub carrier_hz: f64,
    /// Reference lines whose peak was found and used.
    pub lines_used: usize,
}

/// Refines the carrier speed from the record: first the scale `s` within ±`tolerance` of the
/// nominal speed at which the strongest reference lines (order, weight) and the faults' lines
/// `fault_lines` stand out of the spectrum together ([`SpeedSearch::score`]), then the
/// interpolated peaks of all the reference lines. Only peaks above `10·floor` (|V| units)
/// count. `None` when no line stands out.
pub fn refine_carrier_hz(
    spectrum: &Spectrum,
    reference: &[(f64, f64)],
    nominal_carrier_hz: f64,
    tolerance: f64,
    floor: f64,
    fault_lines: &[(f64, f64)],
) -> Option<SpeedEstimate> {
    let df = spectrum.df;
    let search = SpeedSearch::new(reference, nominal_carrier_hz, tolerance, df, fault_lines)?;
    let best_s = search.scale(search.best_step(spectrum, floor));
    let peaks = reference
        .iter()
        .map(|&(o, _)| spectrum.peak_near(search.bin_of(o, best_s), 2));
    carrier_from_peaks(reference, peaks, df, floor)
}

/// The coarse search of [`refine_carrier_hz`]: scales `1 + i·step`, |i| ≤ `n_steps`, scored
/// by the [`SPEED_HEALTHY_LINES`] strongest reference lines and the faults' lines the plan
/// gives (`Plan::speed_fault_lines`).
///
/// The score is the sum of the lines' log magnitudes, each no lower than the noise floor: the
/// scale where the lines stand out together. A sum of the magnitudes themselves let one
/// strong line decide, and a fault's sideband can be ten times the healthy line it sits
/// beside: a large sun fault on Na=82/Ns=38/P=5, whose healthy mesh mostly cancels, put its
/// sideband 3.16 orders above the strongest line within the ±1.5 % search, and the
/// speed came out 1.3 % high for most such records (issue #16).
///
/// The faults' lines score too. A fault's lines at the true speed stand where no healthy line
/// is, and a healthy record leaves them at the floor, where they count the same at every
/// scale. Scored by the healthy lines alone, a large sun fault of 82/38/22 put two sidebands
/// 2.16 orders below the lines at 245 and 250, at a scale 0.74 % low, while the 4th
/// harmonic's line sat at the floor at the true scale: two healthy lines against two
/// sidebands, and the speed came out 0.74 % low. With each hypothesis's three strongest fault
/// lines beside them, the sun's own sidebands vote at the true scale.
#[derive(Clone, Debug, PartialEq)]
pub struct SpeedSearch {
    pub nominal_carrier_hz: f64,
    pub df: f64,
    /// Half a bin at the highest reference line, as a fraction of the speed.
    pub step: f64,
    pub n_steps: i64,
    /// (order, weight) of the lines that score: the strongest reference lines, strongest
    /// first (`healthy` of them), then the faults' lines.
    pub strongest: Vec<(f64, f64)>,
    /// How many of `strongest` are reference lines.
    pub healthy: usize,
}

/// How many of the strongest reference lines score the speed search.
pub const SPEED_HEALTHY_LINES: usize = 3;
/// Steps over which [`SpeedSearch::best_step`] bounds what the faults' lines can add.
pub const SPEED_BLOCK: usize = 32;

impl SpeedSearch {
    /// `None` without a reference line of positive order. The steps follow the reference
    /// lines; `fault_lines` (order, weight) only score.
    pub fn new(
        reference: &[(f64, f64)],
        nominal_carrier_hz: f64,
        tolerance: f64,
        df: f64,
        fault_lines: &[(f64, f64)],
    ) -> Option<SpeedSearch> {
        let top_order = reference.iter().map(|r| r.0).fold(0.0, f64::max);
        if top_order <= 0.0 {
            return None;
        }
        // Steps of half a bin at the highest reference line.
        let step = 0.5 * df / (top_order * nominal_carrier_hz);
        let n_steps = (tolerance / step).ceil() as i64;
        // The coarse search scores the strongest lines; all lines refine the result.
        let mut strongest = reference.to_vec();
        strongest.sort_by(|a, b| b.1.total_cmp(&a.1));
        strongest.truncate(SPEED_HEALTHY_LINES);
        let healthy = strongest.len();
        strongest.extend(fault_lines.iter().filter(|l| l.0 > 0.0));
        Some(SpeedSearch {
            nominal_carrier_hz,
            df,
            step,
            n_steps,
            strongest,
            healthy,
        })
    }

    /// The step of the highest [`SpeedSearch::score`], the last of equal ones: what scoring
    /// every step gives, with the faults' lines scored only where they could win. The
    /// reference lines' product is taken at every step (a logarithm per step costs more than
    /// the rest of the search). Over a block of [`SPEED_BLOCK`] steps, the faults' lines can
    /// add at most the sum of their largest log magnitudes over the bins they cross there, so
    /// a step whose reference lines read that much under the best full score cannot reach it.
    pub fn best_step(&self, spectrum: &Spectrum, floor: f64) -> i64 {
        let floor = score_floor(floor);
        let n = self.n_steps;
        let lead = self.lead_fits(spectrum, floor);
        let Some(top) = (0..lead.len()).max_by(|&a, &b| lead[a].total_cmp(&lead[b])) else {
            return 0;
        };
        let step_of = |index: usize| index as i64 - n;
        let faults = &self.strongest[self.healthy..];
        if faults.is_empty() {
            return step_of(top);
        }
        let last_bin = spectrum.magnitude.len().saturating_sub(1);
        let bounds: Vec<f64> = lead
            .chunks(SPEED_BLOCK)
            .enumerate()
            .map(|(b, block)| {
                let (first, last) = (b * SPEED_BLOCK, b * SPEED_BLOCK + block.len() - 1);
                faults
                    .iter()
                    .map(|&(o, _)| {
                        let lo = self.bin_of(o, self.scale(step_of(first)));
                        let hi = self.bin_of(o, self.scale(step_of(last)));
                        // |V| interpolated between bins k and k + 1 is at most their larger.
                        // Casts of non-negative bins are their floors (libm's calls showed).
                        let from = (lo.min(hi).max(0.0) as usize).min(last_bin);
                        let top = lo.max(hi).max(0.0);
                        let ceil = top as usize + usize::from((top as usize as f64) < top);
                        let to = (ceil + 1).min(last_bin);
                        let most = spectrum.magnitude[from..=to]
                            .iter()
                            .cloned()
                            .fold(0.0, f64::max);
                        most.max(floor).ln()
                    })
                    .sum()
            })
            .collect();
        let at_top = self.score(spectrum, self.scale(step_of(top)), floor);
        let mut best = (f64::NEG_INFINITY, step_of(top));
        for (b, block) in lead.chunks(SPEED_BLOCK).enumerate() {
            // With a margin for the rounding of exp and ln.
            let threshold = (at_top - bounds[b] - 1e-9).exp();
            for (k, &fit) in block.iter().enumerate() {
                if fit < threshold {
                    continue;
                }
                let i = step_of(b * SPEED_BLOCK + k);
                let score = self.score(spectrum, self.scale(i), floor);
                if score >= best.0 {
                    best = (score, i);
                }
            }
        }
        best.1
    }

    /// The speed's scale at step `i`.
    pub fn scale(&self, i: i64) -> f64 {
        1.0 + i as f64 * self.step
    }

    /// The fractional bin of a line of `order` at scale `s`.
    pub fn bin_of(&self, order: f64, s: f64) -> f64 {
        order * self.nominal_carrier_hz * s / self.df
    }

    /// How well scale `s` fits: Σ ln max(|V|, floor) over the scoring lines (|V| linearly
    /// interpolated at each line's bin). A line at or under the floor counts the same at
    /// every scale, so it neither helps nor hides the others.
    pub fn score(&self, spectrum: &Spectrum, s: f64, floor: f64) -> f64 {
        let floor = score_floor(floor);
        let magnitude = |o: f64| spectrum.magnitude_at(self.bin_of(o, s)).max(floor);
        self.lead_fit(spectrum, s, floor).ln()
            + self.strongest[self.healthy..]
                .iter()
                .map(|&(o, _)| magnitude(o).ln())
                .sum::<f64>()
    }

    /// [`Self::lead_fit`] at every step `-n_steps..=n_steps`, each by the same arithmetic
    /// (the line's bin `(order·f)·s / df`, then the product from the strongest), with the
    /// lines' `order·f` taken once.
    fn lead_fits(&self, spectrum: &Spectrum, floor: f64) -> Vec<f64> {
        let mut at = [0.0; SPEED_HEALTHY_LINES];
        for (a, &(o, _)) in at.iter_mut().zip(&self.strongest[..self.healthy]) {
            *a = o * self.nominal_carrier_hz;
        }
        let n = self.n_steps;
        if self.healthy > SPEED_HEALTHY_LINES {
            return (-n..=n)
                .map(|i| self.lead_fit(spectrum, self.scale(i), floor))
                .collect();
        }
        let at = &at[..self.healthy];
        (-n..=n)
            .map(|i| {
                let s = self.scale(i);
                let mut fit = 1.0;
                for &a in at {
                    fit *= spectrum.magnitude_at(a * s / self.df).max(floor);
                }
                fit
            })
            .collect()
    }

    /// The product of the reference lines' magnitudes at scale `s`, each at least `floor`
    /// (at most [`SPEED_HEALTHY_LINES`] lines of at least 1e-30 each: no underflow).
    fn lead_fit(&self, spectrum: &Spectrum, s: f64, floor: f64) -> f64 {
        self.strongest[..self.healthy]
            .iter()
            .map(|&(o, _)| spectrum.magnitude_at(self.bin_of(o, s)).max(floor))
            .product()
    }
}

/// The floor under the speed search's log magnitudes: the record's noise floor, or a tiny
/// amplitude where it has none (a noise-free record), so that no logarithm is of 0.
pub fn score_floor(floor: f64) -> f64 {
    if floor.is_finite() {
        floor.max(SCORE_FLOOR_MIN)
    } else {
        SCORE_FLOOR_MIN
    }
}

/// The least floor of [`score_floor`] (an amplitude far under any f32 record's resolution,
/// and a normal number in f32, as the device computes).
pub const SCORE_FLOOR_MIN: f64 = 1e-30;

/// The carrier from each reference line's peak (fractional bin, magnitude), or `None` where
/// none was found: the weighted mean over the peaks above `10·floor`.
pub fn carrier_from_peaks(
    reference: &[(f64, f64)],
    peaks: impl IntoIterator<Item = Option<(f64, f64)>>,
    df: f64,
    floor: f64,
) -> Option<SpeedEstimate> {
    let (mut sum_w, mut sum_fc, mut used) = (0.0, 0.0, 0);
    for (&(o, w), peak) in reference.iter().zip(peaks) {
        if let Some((bin, mag)) = peak {
            // Only lines that stand well out of the noise steer the speed.
            if mag > 10.0 * floor {
                let weight = w * mag;
                sum_w += weight;
                sum_fc += weight * bin * df / o;
                used += 1;
            }
        }
    }
    (used > 0).then(|| SpeedEstimate {
        carrier_hz: sum_fc / sum_w,
        lines_used: used,
    })
}

/// Median of a slice (NaN-free input).
pub fn median(values: &[f64]) -> f64 {
    quantile(values, 0.5)
}

/// The q-quantile of a slice by selection (NaN-free input); 0 for an empty slice.
///
/// The selection runs on integer keys that order as `f64::total_cmp` does (the sign bit
/// flips the rest), so the value is the one a `total_cmp` selection picks, in a third fewer
/// instructions: the floors select over tens of thousands of bins per record.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    // An involution: applied twice it gives the bits back.
    let key = |bits: i64| bits ^ (((bits >> 63) as u64) >> 1) as i64;
    let mut v: Vec<i64> = values.iter().map(|x| key(x.to_bits() as i64)).collect();
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable(k);
    f64::from_bits(key(*x) as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn tone(n: usize, fs: f64, hz: f64, amp: f64) -> Vec<f64> {
        (0..n)
            .map(|k| amp * (2.0 * PI * hz * k as f64 / fs + 0.3).cos())
            .collect()
    }

    #[test]
    fn the_window_by_symmetry_is_the_direct_one() {
        for n in [4usize, 6, 8, 12, 1000, 4096, 1 << 16] {
            let w = periodic_hann(n);
            assert_eq!(w.len(), n);
            for (k, &v) in w.iter().enumerate() {
                let direct = 0.5 - 0.5 * (2.0 * PI * k as f64 / n as f64).cos();
                assert!(
                    (v as f64 - direct).abs() < 1e-7,
                    "n {n} k {k}: {v} vs {direct}"
                );
            }
            let sum: f64 = w.iter().map(|&v| v as f64).sum();
            assert!(
                (sum - n as f64 / 2.0).abs() < 1e-4 * n as f64,
                "n {n}: Σw {sum}"
            );
        }
    }

    #[test]
    fn amplitude_scaling_and_energy() {
        let (n, fs) = (4096, 4096.0);
        let a = SpectrumAnalyzer::new(n, fs);
        for hz in [200.0, 200.5, 200.25] {
            let s = a.analyze(&tone(n, fs, hz, 2.0), 1000);
            let energy: f64 = s.magnitude[190..211].iter().map(|m| m * m).sum();
            let amp = (energy / HANN_ENBW).sqrt();
            assert!((amp - 2.0).abs() < 0.01, "hz {hz}: {amp}");
            let (bin, _) = s.peak_near(hz, 3).unwrap();
            assert!((bin - hz).abs() < 0.05, "hz {hz}: peak at {bin}");
        }
        let s = a.analyze(&tone(n, fs, 200.0, 2.0), 1000);
        // f32 transform: a few parts in 10⁷.
        assert!((s.magnitude[200] - 2.0).abs() < 1e-5);
    }

    #[test]
    fn refines_speed_within_tolerance() {
        let (n, fs) = (1 << 15, 8192.0);
        let fc_true = 15.3;
        let sig: Vec<f64> = tone(n, fs, 100.0 * fc_true, 1.0)
            .iter()
            .zip(tone(n, fs, 96.0 * fc_true, 0.5))
            .map(|(a, b)| a + b)
            .collect();
        let a = SpectrumAnalyzer::new(n, fs);
        let s = a.analyze(&sig, n / 2);
        let est = refine_carrier_hz(
            &s,
            &[(100.0, 1.0), (96.0, 0.5)],
            15.3 * 1.012,
            0.015,
            1e-6,
            &[],
        )
        .unwrap();
        assert!(
            (est.carrier_hz / fc_true - 1.0).abs() < 1e-5,
            "{}",
            est.carrier_hz
        );
        assert_eq!(est.lines_used, 2);
    }

    /// A fault's sideband ten times the strongest healthy line, 3.16 orders above it (a
    /// large sun fault on Na=82/Ns=38/P=5), lies within the ±1.5 % search. Scored by the sum
    /// of magnitudes it won and the speed came out 1.3 % high; by the log magnitudes the
    /// healthy lines win together.
    #[test]
    fn a_strong_sideband_beside_the_strongest_line_does_not_steer_the_speed() {
        let (n, fs) = (1 << 15, 8192.0);
        let fc_true = 10.0;
        let reference = [(245.0, 1.0), (250.0, 0.52), (330.0, 0.31)];
        let lines: Vec<(f64, f64)> = reference
            .into_iter()
            .chain([(245.0 + 3.16, 10.0)])
            .collect();
        let s = lines_spectrum(n, fs, fc_true, &lines);
        let floor = 0.01;
        let search = SpeedSearch::new(&reference, fc_true, 0.015, s.df, &[]).unwrap();
        let trap = (245.0 + 3.16) / 245.0;
        // The trap is real: a sum of magnitudes prefers the sideband's scale.
        let linear = |scale: f64| -> f64 {
            reference
                .iter()
                .map(|&(o, w)| w * s.magnitude_at(search.bin_of(o, scale)))
                .sum()
        };
        assert!(linear(trap) > 3.0 * linear(1.0));
        assert!(search.score(&s, 1.0, floor) > search.score(&s, trap, floor) + 3.0);
        for given in [fc_true, fc_true * 1.004, fc_true * 0.996] {
            let est = refine_carrier_hz(&s, &reference, given, 0.015, floor, &[]).unwrap();
            assert!(
                (est.carrier_hz / fc_true - 1.0).abs() < 1e-5,
                "given {given}: {}",
                est.carrier_hz
            );
        }
        // A noise-free record (floor 0) still scores finitely.
        assert!(search.score(&s, 1.0, 0.0).is_finite());
        assert_eq!(score_floor(f64::NAN), SCORE_FLOOR_MIN);
    }

    /// Sums of tones (order, amplitude) at carrier `fc`, analysed.
    fn lines_spectrum(n: usize, fs: f64, fc: f64, lines: &[(f64, f64)]) -> Spectrum {
        let mut sig = vec![0.0; n];
        for &(order, amp) in lines {
            for (s, t) in sig.iter_mut().zip(tone(n, fs, order * fc, amp)) {
                *s += t;
            }
        }
        SpectrumAnalyzer::new(n, fs).analyze(&sig, n / 2)
    }

    /// The 82/38/22 P5 trap (a large sun fault, seed 8): the healthy lines at 245 and 250 are
    /// weak and the 4th harmonic's (330) is at the floor, while the fault's sidebands stand
    /// ten times higher at 243.20 and 248.16, where 245 and 250 fall at a scale 0.74 % low.
    /// Scored by the healthy lines alone the speed comes out there; with the fault's lines
    /// beside them (the sidebands themselves, and one more), at the true speed.
    #[test]
    fn a_faults_own_lines_keep_its_sidebands_from_steering_the_speed() {
        let (n, fs, fc_true) = (1 << 15, 8192.0, 10.0);
        let reference = [(245.0, 1.0), (250.0, 0.52), (330.0, 0.14)];
        let trap = 0.99264;
        let faults = [(245.0 * trap, 10.0), (250.0 * trap, 10.0), (253.1, 5.0)];
        let s = lines_spectrum(
            n,
            fs,
            fc_true,
            &[(245.0, 1.0), (250.0, 0.52)]
                .iter()
                .chain(&faults)
                .copied()
                .collect::<Vec<_>>(),
        );
        let floor = 0.01;
        let given = fc_true * 0.996;
        let alone = refine_carrier_hz(&s, &reference, given, 0.015, floor, &[]).unwrap();
        assert!(
            (alone.carrier_hz / (fc_true * trap) - 1.0).abs() < 1e-3,
            "the trap: {}",
            alone.carrier_hz
        );
        let fault_lines = faults.map(|(o, _)| (o, 1.0));
        let est = refine_carrier_hz(&s, &reference, given, 0.015, floor, &fault_lines).unwrap();
        assert!(
            (est.carrier_hz / fc_true - 1.0).abs() < 1e-5,
            "{}",
            est.carrier_hz
        );
    }

    /// [`SpeedSearch::best_step`] skips steps only where the faults' lines could not make up
    /// the difference: it finds what scoring every step finds (the last of equal scores), on
    /// spectra of noise and lines, with fault lines present, absent or beyond the spectrum.
    #[test]
    fn the_pruned_speed_search_finds_the_exhaustive_one() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (n, fs, fc) = (1 << 13, 4096.0, 10.0);
        let reference = [(100.0, 1.0), (104.0, 0.6), (96.0, 0.3)];
        for trial in 0..40 {
            let mut lines: Vec<(f64, f64)> = reference
                .iter()
                .map(|&(o, a)| (o * rng.gen_range(0.99..1.01), a * rng.gen_range(0.0..2.0)))
                .collect();
            let faults: Vec<(f64, f64)> = (0..rng.gen_range(0..5))
                .map(|_| (rng.gen_range(90.0..230.0), 1.0))
                .collect();
            lines.extend(faults.iter().map(|&(o, _)| (o, rng.gen_range(0.0..3.0))));
            let mut sig: Vec<f64> = (0..n).map(|_| rng.gen_range(-0.3..0.3)).collect();
            for &(order, amp) in &lines {
                for (s, t) in sig.iter_mut().zip(tone(n, fs, order * fc, amp)) {
                    *s += t;
                }
            }
            let s = SpectrumAnalyzer::new(n, fs).analyze(&sig, n / 2);
            let floor = rng.gen_range(0.0..0.05);
            let search = SpeedSearch::new(&reference, fc, 0.015, s.df, &faults).unwrap();
            let exhaustive = (-search.n_steps..=search.n_steps)
                .map(|i| (i, search.score(&s, search.scale(i), floor)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap()
                .0;
            assert_eq!(search.best_step(&s, floor), exhaustive, "trial {trial}");
            // The reference lines' fits at every step are those of one step at a time.
            let f = score_floor(floor);
            let fits = search.lead_fits(&s, f);
            for (k, i) in (-search.n_steps..=search.n_steps).enumerate() {
                let one = search.lead_fit(&s, search.scale(i), f);
                assert_eq!(fits[k].to_bits(), one.to_bits(), "trial {trial}, step {i}");
            }
        }
    }

    #[test]
    fn quantiles() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(quantile(&[], 0.5), 0.0);
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0, 5.0], 0.25), 2.0);
        // The order of `total_cmp`, signs, zeros and infinities included.
        let values = [
            -3.5,
            f64::INFINITY,
            0.0,
            -0.0,
            1e-300,
            -1e300,
            2.25,
            f64::NEG_INFINITY,
            7.0,
        ];
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        for (k, want) in sorted.iter().enumerate() {
            let q = k as f64 / (values.len() - 1) as f64;
            assert_eq!(quantile(&values, q).to_bits(), want.to_bits(), "q {q}");
        }
    }
}
