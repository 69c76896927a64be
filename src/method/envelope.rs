//! The envelope-order witness (issue #7, item 3): a second, independent witness of where the
//! fault is, for spectra where the comb's exclusive lines are few, weak or absent.
//!
//! A local fault modulates the mesh vibration at its characteristic order; the Hilbert envelope
//! of a band around a mesh harmonic demodulates it, whatever the transfer path does to the
//! sidebands' relative weights. Per record and per selected mesh harmonic:
//!
//! 1. **Band.** The band is taken from the template, not searched by spectral kurtosis: it is
//!    the plan's region of harmonic j (every line any hypothesis predicts there, plus the speed
//!    margin), cut at half a mesh order on either side so neighbouring harmonics never leak in.
//!    The log ratio compares a record with the baseline, so every record must be demodulated in
//!    the same band; a per-record kurtogram would move the band with the noise, and the
//!    analytical faults modulate smoothly (not impulsively), which is where kurtosis helps least.
//! 2. **Envelope.** Frequency-domain band-pass of the record's Hann-windowed FFT, negative
//!    frequencies zeroed (only the band's positive bins are kept), inverse FFT at a decimated
//!    length (the band shifted to baseband; |·| is unchanged by the shift) → the analytic signal
//!    `w(t)·a(t)` → its magnitude `w(t)·|a(t)|`. The mean is removed in the window's weighting,
//!    `w·(|a| − M)` with `M = Σ w|a| / Σ w`, so the envelope's spectrum is a Hann spectrum of the
//!    mean-free envelope. Dividing by `M` gives modulation depth per order, which does not move
//!    with the mesh amplitude (load) from record to record.
//! 3. **Lines.** The envelope spectrum is read at each hypothesis's modulation orders with ±1
//!    carrier-order sidebands — ring `P·k`, sun `P·(Na/Ns)·k`, planet `(Na/Np)·k` and
//!    `2·(Na/Np)·k`, `k = 1..=max_k` — each as the energy within ±1 bin of the order's bin
//!    (order → bin from the record's refined carrier frequency and length), gated against the
//!    envelope spectrum's noise floor as the comb gates its bands ([`crate::method::comb::measure_line`]
//!    with a fixed half-width of one bin). Orders beyond what the band's half-width can carry
//!    are not measured.
//! 4. **Score.** Per hypothesis, eq 6 (the mean absolute log ratio, [`crate::method::indicator::alr`],
//!    with its rule for lines at the floor) over its *exclusive* orders against the baseline's
//!    median envelope lines. An order another hypothesis also predicts (within the comb's
//!    resolution) is *shared*. A hypothesis with no exclusive order left (the sun of
//!    Na=84/Ns=21/P=3, whose `12·k` all sit on the ring's `3·k`) is scored on its shared orders
//!    less the largest score among the exclusive orders of the hypotheses it shares with: the
//!    shared orders changed while the other hypothesis's own orders did not. Sharing is judged
//!    against every k the bands carry (not only `max_k`), and the planet's dense orders also
//!    count as shared with the sun near the sun fault's window cross-terms `l·(1 + Na/Ns) + P·j`.
//!
//! This is the CPU oracle; the GPU backend computes the same on the device
//! (`backend::gpu::envelope`).

use realfft::{RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::method::comb::{measure_line, Band, CombConfig, LineMeasure, Region};
use crate::method::geometry::{Fault, Gearbox};
use crate::method::indicator::{alr, Alr, EnvelopeThresholds};
use crate::method::spectrum::{periodic_hann, quantile, Bin};

/// Envelope witness parameters. Defaults are documented per field.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EnvelopeConfig {
    /// Compute the witness at all; default true. Off, every score is 0 on 0 lines and the
    /// location is the ALR's alone.
    pub enabled: bool,
    /// Multiples k of each hypothesis's modulation order; default 6 (further limited by the
    /// band's half-width).
    pub max_k: u32,
    /// Alarm and severity levels of the envelope score.
    pub thresholds: EnvelopeThresholds,
}

impl Default for EnvelopeConfig {
    fn default() -> Self {
        EnvelopeConfig {
            enabled: true,
            max_k: 6,
            thresholds: EnvelopeThresholds::default(),
        }
    }
}

impl EnvelopeConfig {
    pub fn validate(&self) -> Result<()> {
        // The orders read, k times a modulation order of at least 1, stop at the band's reach,
        // under half a mesh order (tens to a few hundred orders on real gear sets): a larger k
        // measures nothing and only lengthens the plan's loops over k.
        const MAX_K: u32 = 1000;
        if !(1..=MAX_K).contains(&self.max_k) {
            return Err(Error::parameter(
                "envelope.max_k",
                format!("{} is not in 1..={MAX_K}", self.max_k),
            ));
        }
        let t = &self.thresholds;
        if !(t.alarm > 0.0
            && t.alarm <= t.moderate
            && t.moderate < t.severe
            && t.severe.is_finite())
        {
            return Err(Error::parameter(
                "envelope.thresholds",
                format!(
                    "need 0 < alarm ≤ moderate < severe, got {} / {} / {}",
                    t.alarm, t.moderate, t.severe
                ),
            ));
        }
        Ok(())
    }
}

/// One demodulation band, around one mesh harmonic.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EnvelopeBand {
    pub harmonic: u32,
    pub lo_order: f64,
    pub hi_order: f64,
    /// Highest envelope order the band can carry: its smaller half-width about the harmonic.
    pub reach: f64,
}

impl EnvelopeBand {
    /// The record transform's bins the band covers (`n_bins` bins of spacing `df`, carrier
    /// `carrier_hz`); None when it spans too few to demodulate.
    pub fn bins(
        &self,
        carrier_hz: f64,
        df: f64,
        n_bins: usize,
    ) -> Option<std::ops::RangeInclusive<usize>> {
        let lo = ((self.lo_order * carrier_hz / df).ceil() as usize).max(1);
        let hi = ((self.hi_order * carrier_hz / df).floor() as usize).min(n_bins.saturating_sub(1));
        (hi > lo + 8).then_some(lo..=hi)
    }

    /// How many bins of the envelope spectrum the orders read: up to the band's reach.
    pub fn wanted_bins(&self, carrier_hz: f64, df: f64) -> usize {
        (self.reach * carrier_hz / df).floor().max(0.0) as usize + 2
    }
}

/// The envelope transform's length for a band of `band_bins` bins: |a| reaches about the
/// band's width W and the orders read stop at W/2, so m ≥ 1.5·W keeps whatever folds back
/// about m/2 above them. The smallest 2^k or 3·2^k that holds it, lengths both backends
/// transform fast: a power of two alone took up to twice the points (the paper box's bands
/// of 50-55 k bins, 131 072 points against 98 304).
pub fn envelope_length(band_bins: usize) -> usize {
    let min = (band_bins + band_bins / 2 + 16).max(64);
    let two = min.next_power_of_two();
    let three = two / 4 * 3;
    if three >= min {
        three
    } else {
        two
    }
}

/// One modulation order of one hypothesis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EnvelopeOrder {
    pub order: f64,
    pub fault: Fault,
    /// Other hypotheses predicting an order within the resolution, as `Fault::index()` bits.
    pub shared_with: u8,
}

impl EnvelopeOrder {
    pub fn is_shared(&self) -> bool {
        self.shared_with != 0
    }
}

/// The envelope part of a plan: bands and orders as plain data. A record's envelope lines are
/// the flat array `bands × orders` (band-major).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EnvelopePlan {
    pub enabled: bool,
    pub bands: Vec<EnvelopeBand>,
    /// Ring orders, then sun, then planet, each ascending.
    pub orders: Vec<EnvelopeOrder>,
    /// Lowest order the noise floor is taken from.
    pub floor_from_order: f64,
    /// Per hypothesis, the other hypotheses whose window cross-terms land on its exclusive
    /// orders (bit `Fault::index()`): a fault there raises this hypothesis's score too.
    pub reached_by: [u8; 3],
}

impl EnvelopePlan {
    /// Bands from the plan's harmonic regions; orders from the gearbox; two orders closer than
    /// `resolution_orders` (the comb's resolution in carrier orders) are shared.
    pub fn new(
        gearbox: &Gearbox,
        regions: &[Region],
        config: &EnvelopeConfig,
        resolution_orders: f64,
    ) -> Self {
        let na = gearbox.ring_teeth() as f64;
        let p = gearbox.planets() as f64;
        let bands: Vec<EnvelopeBand> = regions
            .iter()
            .map(|r| {
                let centre = r.harmonic as f64 * na;
                let lo = r.lo_order.max(centre - na / 2.0);
                let hi = r.hi_order.min(centre + na / 2.0);
                EnvelopeBand {
                    harmonic: r.harmonic,
                    lo_order: lo,
                    hi_order: hi,
                    reach: (centre - lo).min(hi - centre).max(0.0),
                }
            })
            .collect();
        let reach = bands.iter().map(|b| b.reach).fold(0.0, f64::max);
        let base = |f: Fault| -> Vec<f64> {
            match f {
                Fault::Ring => vec![p],
                Fault::Sun => vec![p * na / gearbox.sun_teeth() as f64],
                Fault::Planet => {
                    let o = na / gearbox.planet_teeth() as f64;
                    vec![o, 2.0 * o]
                }
            }
        };
        let tol = resolution_orders.max(1e-6);
        // Orders with k ≤ `max_k` are measured; sharing is judged against every k the bands
        // can carry, since a real fault modulates at all of them (the ring's 3·k reaches the
        // sun's 24 on Na=84/Ns=21/P=3 even when k stops at 6).
        let series = |f: Fault, max_k: u32| -> Vec<f64> {
            let mut v: Vec<f64> = base(f)
                .into_iter()
                .flat_map(|o| (1..=max_k).map(move |k| o * k as f64))
                .flat_map(|o| [o - 1.0, o, o + 1.0])
                .filter(|&o| o >= 1.0 && o <= reach)
                .collect();
            v.sort_by(f64::total_cmp);
            v.dedup_by(|a, b| (*a - *b).abs() < tol);
            v
        };
        let k_all = (reach + 2.0).max(1.0) as u32;
        let lattice = Fault::ALL.map(|f| series(f, k_all));
        // The planet's orders are dense (every carrier order about l·Na/Np), so they also catch
        // a sun fault's window cross-terms, at l·(1 + Na/Ns) + P·j (the absolute sun order's
        // harmonics, P-fold through the planets): 2·25/9 = 4.556 against 4.571 on the paper's
        // box. Planet orders near them count as shared with the sun. Ring and sun orders are
        // P-fold sparse and are compared with each other's series only.
        let sun_cross: Vec<f64> = {
            let fs = 1.0 + na / gearbox.sun_teeth() as f64;
            let mut v: Vec<f64> = (1..=config.max_k)
                .flat_map(|l| {
                    let first = (l as f64 * fs).rem_euclid(p);
                    (0..)
                        .map(move |j| first + p * j as f64)
                        .take_while(move |&o| o <= reach + 1.0)
                })
                .collect();
            v.sort_by(f64::total_cmp);
            v
        };
        // A planet fault's defect turns with the planet: the window adds every integer order to
        // its l·Na/Np, so when one of those is whole, every whole order is reached. The ring's
        // defect stands still: its orders stay on the P·k lattice.
        let planet_cross: Vec<f64> = {
            let o = na / gearbox.planet_teeth() as f64;
            let whole = (1..=2 * config.max_k).any(|l| {
                let x = l as f64 * o;
                (x - x.round()).abs() < tol
            });
            if whole {
                (1..=(reach + 1.0) as u32).map(f64::from).collect()
            } else {
                Vec::new()
            }
        };
        let measured = Fault::ALL.map(|f| {
            if config.enabled {
                series(f, config.max_k)
            } else {
                Vec::new()
            }
        });
        let mut orders = Vec::new();
        for f in Fault::ALL {
            for &o in &measured[f.index()] {
                let mut shared_with = 0u8;
                for g in Fault::ALL {
                    if g != f && lattice[g.index()].iter().any(|&q| (q - o).abs() < tol) {
                        shared_with |= 1 << g.index();
                    }
                }
                if f == Fault::Planet && sun_cross.iter().any(|&q| (q - o).abs() < tol) {
                    shared_with |= 1 << Fault::Sun.index();
                }
                orders.push(EnvelopeOrder {
                    order: o,
                    fault: f,
                    shared_with,
                });
            }
        }
        let cross = |g: Fault| match g {
            Fault::Ring => &[][..],
            Fault::Sun => &sun_cross[..],
            Fault::Planet => &planet_cross[..],
        };
        let reached_by = Fault::ALL.map(|f| {
            Fault::ALL
                .iter()
                .filter(|&&g| g != f)
                .filter(|&&g| {
                    orders
                        .iter()
                        .filter(|o| o.fault == f && !o.is_shared())
                        .any(|o| cross(g).iter().any(|&q| (q - o.order).abs() < tol))
                })
                .fold(0u8, |m, g| m | (1 << g.index()))
        });
        EnvelopePlan {
            enabled: config.enabled,
            bands,
            orders,
            floor_from_order: 0.5,
            reached_by,
        }
    }

    pub fn n_lines(&self) -> usize {
        self.bands.len() * self.orders.len()
    }

    /// Plans the transforms [`EnvelopePlan::measure`] will take for records of `n_bins` bins of
    /// spacing `df` at carrier `carrier_hz`, so that the first record does not (at 2^17 points
    /// the pair costs several ms, while the start of a run leaves a core idle). The lengths
    /// planned: one per distinct band width at that speed.
    pub fn plan_transforms(&self, carrier_hz: f64, df: f64, n_bins: usize) {
        if !self.enabled || self.orders.is_empty() {
            return;
        }
        let mut lengths: Vec<usize> = self
            .bands
            .iter()
            .filter_map(|b| b.bins(carrier_hz, df, n_bins))
            .map(|bins| envelope_length(bins.count()))
            .collect();
        lengths.sort_unstable();
        lengths.dedup();
        for m in lengths {
            transforms(m);
        }
    }

    /// Whether `fault` has orders and every one is shared: the witness then scores it net of
    /// its partners' own orders (step 4).
    pub fn scored_net(&self, fault: Fault) -> bool {
        let mut own = self.orders.iter().filter(|o| o.fault == fault).peekable();
        own.peek().is_some() && own.all(|o| o.is_shared())
    }

    /// Orders of `fault` shared with another hypothesis, for the plan's warnings.
    pub fn shared_orders(&self, fault: Fault) -> Vec<(f64, u8)> {
        self.orders
            .iter()
            .filter(|o| o.fault == fault && o.is_shared())
            .map(|o| (o.order, o.shared_with))
            .collect()
    }

    /// A record's envelope lines: `bands × orders`, each a [`LineMeasure`] of modulation depth
    /// (relative to the envelope's mean). `transform` is the Hann-windowed FFT the record's
    /// spectrum was taken from (of the resampled record when tracked), with bin spacing `df`;
    /// `carrier_hz` its refined carrier frequency. Only the bands' bins are read.
    pub fn measure<B: Bin>(
        &self,
        transform: &[B],
        df: f64,
        carrier_hz: f64,
        comb: &CombConfig,
    ) -> Vec<LineMeasure> {
        let absent = LineMeasure {
            magnitude: 0.0,
            limit: 0.0,
            half_width: 0,
        };
        if self.orders.is_empty() {
            return vec![absent; self.n_lines()];
        }
        let bin_of = |order: f64| order * carrier_hz / df;
        let x = transform;
        {
            let mut out = Vec::with_capacity(self.n_lines());
            for band in &self.bands {
                let wanted = band.wanted_bins(carrier_hz, df);
                let spectrum = band
                    .bins(carrier_hz, df, x.len())
                    .and_then(|bins| envelope_spectrum(&x[bins], wanted));
                let Some(spectrum) = spectrum else {
                    out.extend(std::iter::repeat_n(absent, self.orders.len()));
                    continue;
                };
                // The floor over the orders the band can carry.
                let top = (bin_of(band.reach).floor() as usize).min(spectrum.len() - 2);
                let from = (bin_of(self.floor_from_order).ceil() as usize).max(1);
                let power: Vec<f64> = spectrum
                    .get(from..top.max(from))
                    .unwrap_or(&[])
                    .iter()
                    .map(|m| m * m)
                    .collect();
                let floor_power =
                    comb.floor_power_from_quantile(quantile(&power, comb.floor_quantile));
                for o in &self.orders {
                    let centre = bin_of(o.order).round() as usize;
                    if o.order > band.reach || centre < 1 || centre + 1 > top || power.is_empty() {
                        out.push(absent);
                        continue;
                    }
                    out.push(measure_line(
                        &spectrum,
                        Band {
                            centre,
                            min_half_width: 1,
                            max_half_width: 1,
                            floor_power,
                        },
                        comb,
                    ));
                }
            }
            out
        }
    }

    /// The witness: one score per hypothesis (ring, sun, planet), see the module's step 4.
    pub fn witness(&self, record: &[LineMeasure], baseline: &[LineMeasure]) -> [Alr; 3] {
        let n = self.orders.len();
        if n == 0 || record.len() != self.n_lines() || baseline.len() != record.len() {
            return [Alr::default(); 3];
        }
        let score = |pick: &dyn Fn(&EnvelopeOrder) -> bool| -> Alr {
            let (mut r, mut b) = (Vec::new(), Vec::new());
            for band in 0..self.bands.len() {
                for (i, o) in self.orders.iter().enumerate() {
                    if pick(o) {
                        r.push(record[band * n + i]);
                        b.push(baseline[band * n + i]);
                    }
                }
            }
            alr(&r, &b)
        };
        let exclusive = Fault::ALL.map(|f| finite(score(&|o| o.fault == f && !o.is_shared())));
        Fault::ALL.map(|f| {
            let own = exclusive[f.index()];
            if own.lines > 0 {
                return own;
            }
            let shared = score(&|o| o.fault == f && o.is_shared());
            // The partners' own orders must not have moved as much as the shared ones.
            let partners = self
                .orders
                .iter()
                .filter(|o| o.fault == f)
                .fold(0u8, |m, o| m | o.shared_with);
            let against = Fault::ALL
                .iter()
                .filter(|g| partners & (1 << g.index()) != 0)
                .map(|g| exclusive[g.index()].value)
                .fold(0.0, f64::max);
            finite(Alr {
                value: (shared.value - against).max(0.0),
                lines: shared.lines,
            })
        })
    }
}

/// A score that is not a number rests on no line: it must never count as evidence (a NaN
/// compares above every alarm in `total_cmp`).
fn finite(score: Alr) -> Alr {
    if score.value.is_finite() {
        score
    } else {
        Alr::default()
    }
}

/// The envelope's two transforms of length `m` (complex inverse, real forward), planned once
/// per process and length: the planners keep them.
fn transforms(m: usize) -> (Arc<dyn Fft<f32>>, Arc<dyn RealToComplex<f32>>) {
    struct Plans {
        inverse: FftPlanner<f32>,
        forward: RealFftPlanner<f32>,
    }
    static PLANNERS: Mutex<Option<Plans>> = Mutex::new(None);
    #[cfg(test)]
    tests::ASKED.with(|a| a.borrow_mut().push(m));
    let mut guard = PLANNERS.lock().unwrap_or_else(|e| e.into_inner());
    let plans = guard.get_or_insert_with(|| Plans {
        inverse: FftPlanner::new(),
        forward: RealFftPlanner::new(),
    });
    (
        plans.inverse.plan_fft_inverse(m),
        plans.forward.plan_fft_forward(m),
    )
}

/// The largest f32 whose square is finite.
const F32_SQRT_MAX: f64 = 1.8e19;

/// Below this envelope mean (in the band's own units) the squares of |a| near its minima
/// lose digits to f32's subnormals: such a band is taken again, scaled.
const ENVELOPE_MEAN_IN_RANGE: f64 = 1e-12;

/// The power of two that brings the band's largest component near 1; None when the band is
/// all zero or not finite.
fn power_of_two_near<B: Bin>(x: &[B]) -> Option<f32> {
    let peak = x
        .iter()
        .map(|b| {
            let c = b.c64();
            c.re.abs().max(c.im.abs())
        })
        .fold(0.0f64, f64::max);
    if !(peak > 0.0 && peak.is_finite()) {
        return None;
    }
    // 2^-e with e = the exponent of the peak, kept inside f32's normal range.
    let e = peak.log2().floor().clamp(-120.0, 120.0) as i32;
    Some(2f32.powi(-e))
}

/// The Hann amplitude spectrum of the mean-free envelope of the band `x` (positive-frequency
/// bins of a Hann-windowed FFT), relative to the envelope's mean, up to bin `bins` (fewer if
/// the transform has fewer); bin k is k·df as in the record's own spectrum. None when the
/// band holds no energy. The two short FFTs run in f32 like the record's own (the second a
/// real FFT: the envelope is real); the envelope's mean is summed in f64.
fn envelope_spectrum<B: Bin>(x: &[B], bins: usize) -> Option<Vec<f64>> {
    thread_local! {
        static WORK: RefCell<Work> = const {
            RefCell::new(Work {
                band: Vec::new(),
                scratch: Vec::new(),
                envelope: Vec::new(),
                spectrum: Vec::new(),
                hann: Vec::new(),
            })
        };
    }
    let m = envelope_length(x.len());
    let (inverse, forward) = transforms(m);
    WORK.with(|w| {
        let work = &mut *w.borrow_mut();
        if work.hann.len() != m {
            work.hann = periodic_hann(m);
        }
        let scratch_len = inverse
            .get_inplace_scratch_len()
            .max(forward.get_scratch_len());
        work.scratch.resize(scratch_len, Complex32::new(0.0, 0.0));
        // In f32 the squares of |a| and of the envelope's spectrum overflow or underflow for
        // records of huge or tiny amplitude. Such a band is taken again scaled by a power of
        // two, which f32 carries exactly: the envelope relative to its mean is then that of an
        // unbounded f32, and a record in range costs nothing more.
        let first = envelope_spectrum_scaled(work, x, bins, 1.0, &*inverse, &*forward);
        match first {
            Attempt::Done(spectrum) => spectrum,
            Attempt::OutOfRange => {
                let scale = power_of_two_near(x)?;
                match envelope_spectrum_scaled(work, x, bins, scale, &*inverse, &*forward) {
                    Attempt::Done(spectrum) => spectrum,
                    Attempt::OutOfRange => None,
                }
            }
        }
    })
}

/// One thread's buffers for [`envelope_spectrum`].
struct Work {
    band: Vec<Complex32>,
    scratch: Vec<Complex32>,
    envelope: Vec<f32>,
    spectrum: Vec<Complex32>,
    /// The periodic Hann window of the last length used.
    hann: Vec<f32>,
}

enum Attempt {
    /// The spectrum, or None when the band holds no energy.
    Done(Option<Vec<f64>>),
    /// The band's values left f32's range somewhere: take it again, scaled.
    OutOfRange,
}

/// One try of [`envelope_spectrum`] with the band multiplied by `scale`.
fn envelope_spectrum_scaled<B: Bin>(
    work: &mut Work,
    x: &[B],
    bins: usize,
    scale: f32,
    inverse: &dyn Fft<f32>,
    forward: &dyn RealToComplex<f32>,
) -> Attempt {
    let m = work.hann.len();
    let band = &mut work.band;
    band.clear();
    band.extend(x.iter().map(|b| {
        let c = b.c64();
        Complex32::new(c.re as f32 * scale, c.im as f32 * scale)
    }));
    band.resize(m, Complex32::new(0.0, 0.0));
    inverse.process_with_scratch(band, &mut work.scratch);
    // band is w(t)·a(t) (shifted to baseband) at m instants; Σ w over them is m/2.
    let envelope = &mut work.envelope;
    envelope.clear();
    envelope.extend(band.iter().map(|c| (c.re * c.re + c.im * c.im).sqrt()));
    let sum: f64 = crate::method::spectrum::sum(envelope);
    let mean = sum / (m as f64 / 2.0);
    if mean == 0.0 {
        return Attempt::Done(None);
    }
    // |a| past √f32::MAX made the sum infinite; the spectrum's bins reach at most
    // Σ|w·(|a| − M)| ≤ m·M, so under √f32::MAX their squares cannot overflow either.
    if !(mean.is_finite() && mean > ENVELOPE_MEAN_IN_RANGE && mean * (m as f64) < F32_SQRT_MAX) {
        return Attempt::OutOfRange;
    }
    // w·(|a| − M).
    let mean32 = mean as f32;
    for (e, &h) in envelope.iter_mut().zip(&work.hann) {
        *e -= mean32 * h;
    }
    work.spectrum.resize(m / 2 + 1, Complex32::new(0.0, 0.0));
    if forward
        .process_with_scratch(envelope, &mut work.spectrum, &mut work.scratch)
        .is_err()
    {
        return Attempt::Done(None);
    }
    // Hann amplitude scaling 2/Σw, relative to the mean.
    let scale = 2.0 / (m as f64 / 2.0) / mean;
    Attempt::Done(Some(
        work.spectrum[..bins.min(m / 2)]
            .iter()
            .map(|c| (c.re * c.re + c.im * c.im).sqrt() as f64 * scale)
            .collect(),
    ))
}

#[cfg(test)]
mod tests;
