//! The diagnosis plan: everything that depends only on the gearbox, the configuration, the
//! nominal speed and the coarsest record resolution, computed once and kept as plain data
//! (template lines, comb bands, harmonic regions, reference lines for the speed). Backends
//! execute it on any number of records.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::Range;

use crate::error::{Error, Result};
use crate::method::alarm::AlarmConfig;
use crate::method::comb::{self, Comb, CombConfig, CombLine, Region};
use crate::method::envelope::{EnvelopeConfig, EnvelopePlan};
use crate::method::geometry::{Fault, Gearbox, Kinematics};
use crate::method::indicator::Thresholds;
use crate::method::model::{ModelConfig, Templates};
use crate::method::screen::ScreenConfig;
use crate::method::track::{TrackTarget, TrackingMode};

/// Everything a user can tune, with the documented defaults of each part.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DiagnosisConfig {
    pub model: ModelConfig,
    pub comb: CombConfig,
    pub thresholds: Thresholds,
    pub speed: SpeedConfig,
    pub tracking: TrackingConfig,
    pub harmonics: HarmonicsConfig,
    pub envelope: EnvelopeConfig,
    pub alarms: AlarmConfig,
    /// Records refused for clipping or dropouts before any transform (`[screen]`).
    pub screen: ScreenConfig,
}

/// How the mesh harmonics of the plan are chosen (`[harmonics]` in the TOML file,
/// `--harmonics` on `diagnose`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HarmonicsConfig {
    /// `auto` (default): from the baseline's spectra ([`choose_harmonics`]); `fixed`: the
    /// `[model] mesh_harmonics` list.
    pub choose: HarmonicsMode,
    /// A harmonic is used when its mesh line stands at least this far above its region's
    /// noise floor in the baseline (median over the records looked at), or, where the planets
    /// cancel the mesh line, would stand by its sidebands ([`choose_harmonics`]); default 20 dB.
    pub min_prominence_db: f64,
    /// At most this many harmonics, the most prominent; default 3.
    pub max_count: usize,
    /// Highest harmonic looked at (the Nyquist limit may stop earlier); default 40.
    pub max_harmonic: u32,
    /// Baseline records whose spectra are looked at; default 4.
    pub records: usize,
    /// With `auto`, also estimate the transfer-path window's floor (the share of each
    /// planet's vibration that reaches the sensor wherever the planet is) from the baseline's
    /// ±P·fc healthy sidebands ([`estimate_window_floor`]); default true.
    pub window_floor: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HarmonicsMode {
    Auto,
    Fixed,
}

impl Default for HarmonicsConfig {
    fn default() -> Self {
        HarmonicsConfig {
            choose: HarmonicsMode::Auto,
            min_prominence_db: 20.0,
            max_count: 3,
            max_harmonic: 40,
            records: 4,
            window_floor: true,
        }
    }
}

/// What [`choose_harmonics`] saw: every harmonic below the Nyquist limit, and the choice.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HarmonicChoice {
    /// Chosen harmonics, ascending.
    pub harmonics: Vec<u32>,
    /// (harmonic, mesh line amplitude, prominence over the regional floor in dB) for every
    /// harmonic looked at, medians over the records.
    pub seen: Vec<(u32, f64, f64)>,
    /// The window floor found in the baseline and used by the model, when one was.
    pub window_floor: Option<f64>,
}

impl HarmonicChoice {
    /// Amplitude of harmonic `j`'s mesh line relative to the strongest chosen one.
    pub fn relative_gain(&self, j: u32) -> Option<f64> {
        let top = self
            .seen
            .iter()
            .filter(|s| self.harmonics.contains(&s.0))
            .map(|s| s.1)
            .fold(0.0, f64::max);
        let a = self.seen.iter().find(|s| s.0 == j)?.1;
        (top > 0.0).then(|| a / top)
    }
}

/// How many lines of each fault hypothesis score the speed search.
pub const SPEED_FAULT_LINES: usize = 3;

/// The lines of each fault hypothesis that score the speed search beside the strongest
/// healthy lines (`spectrum::SpeedSearch`): its [`SPEED_FAULT_LINES`] strongest candidate
/// lines (those whose predicted magnitude differs from healthy) where no healthy line is,
/// weighed by the chosen harmonics' measured gains when there is a choice. A healthy record
/// leaves them at the floor, where they score the same at every speed; a fault's own lines
/// then vote for the speed at which they stand.
pub fn speed_fault_lines(
    templates: &crate::method::model::Templates,
    choice: Option<&HarmonicChoice>,
) -> Vec<(f64, f64)> {
    let healthy: std::collections::HashSet<i64> =
        templates.healthy.lines.iter().map(|l| l.key).collect();
    let mut out: Vec<(f64, f64)> = Vec::new();
    for candidates in &templates.candidates {
        let mut lines: Vec<(f64, f64)> = candidates
            .iter()
            .filter(|l| !healthy.contains(&l.key))
            .map(|l| {
                let gain = choice.and_then(|c| c.relative_gain(l.harmonic));
                (l.order, l.magnitude() * gain.unwrap_or(1.0))
            })
            .collect();
        lines.sort_by(|a, b| b.1.total_cmp(&a.1));
        for line in lines.into_iter().take(SPEED_FAULT_LINES) {
            if !out.iter().any(|o| o.0 == line.0) {
                out.push(line);
            }
        }
    }
    out
}

/// Chooses the mesh harmonics from healthy spectra (amplitude spectra as `spectrum` makes
/// them, carrier near `carrier_hz`, sampled at `sample_rate_hz`): each harmonic j whose
/// every predicted sideband (the template's span around j·Na, plus the region margin and
/// the speed tolerance) lies below fs/2 is looked at; its mesh line is the largest peak within
/// the speed tolerance of j·Na·fc, its floor the region's noise floor (`comb.floor_quantile`
/// of |V|² over the region, as the comb gates bands). The `max_count` most prominent
/// harmonics at least `min_prominence_db` above the floor are chosen. An error when none is.
///
/// Where equally spaced planets cancel the mesh line (j·Na not a multiple of P), what is left
/// of it measures only their scatter, while a fault's lines keep the mesh's full strength.
/// Such a harmonic is also measured by its surviving healthy sidebands j·Na + k (the nearest
/// multiples of P), found from the most prominent on-lattice mesh line's speed, and counts
/// with the prominence its mesh line would have had: the sideband's plus 20·log10 |c₀/c_k| of
/// the window, for the window floor estimated from the on-lattice harmonics. A sideband
/// counts only where it stands [`SIDEBAND_CLEAR_DB`] above its floor, and the extrapolation
/// only where it clears the threshold by [`EXTRAPOLATION_MARGIN_DB`].
pub fn choose_harmonics(
    gearbox: &Gearbox,
    config: &DiagnosisConfig,
    spectra: &[crate::method::spectrum::Spectrum],
    carrier_hz: f64,
    sample_rate_hz: f64,
) -> Result<HarmonicChoice> {
    let hc = &config.harmonics;
    // Said as it is: with no vibration every harmonic reads −∞ dB, which explains nothing.
    if spectra
        .iter()
        .all(|s| s.magnitude.iter().all(|&m| m == 0.0))
    {
        return Err(Error::parameter(
            "harmonics",
            "every baseline record the harmonics are chosen from is constant (no vibration)",
        ));
    }
    let na = gearbox.ring_teeth() as f64;
    let tol = config.speed.tolerance;
    // Span of the lines around one harmonic, from the template of the fundamental.
    let one = ModelConfig {
        mesh_harmonics: vec![1],
        ..config.model.clone()
    };
    let t = Templates::new(gearbox, &one)?;
    let span = t
        .faults
        .iter()
        .chain(std::iter::once(&t.healthy))
        .flat_map(|t| t.lines.iter())
        .map(|l| (l.order - na).abs())
        .fold(0.0, f64::max);
    let nyquist = sample_rate_hz / 2.0;
    let m = crate::method::spectrum::median;
    // Per harmonic looked at: per spectrum, the mesh peak's (bin, amplitude) and the floor.
    type PeakAndFloor = Option<(f64, f64, f64)>;
    // Each harmonic's floors are a quantile over a mesh order of bins per spectrum: on the
    // pool, since the plan, and so the whole run, waits for them.
    let harmonics_below_nyquist: Vec<(u32, f64, f64)> = (1..=hc.max_harmonic)
        .map(|j| {
            let centre = j as f64 * na;
            let hi = centre + span + 2.0 + tol * (centre + span);
            (j, centre, hi)
        })
        .take_while(|&(_, _, hi)| hi * carrier_hz * (1.0 + tol) < nyquist)
        .collect();
    // Said as it is: no list of harmonics would help, the sample rate is too low.
    if harmonics_below_nyquist.is_empty() {
        let hi = na + span + 2.0 + tol * (na + span);
        let top_hz = hi * carrier_hz * (1.0 + tol);
        return Err(Error::parameter(
            "harmonics",
            format!(
                "sample rate {} Hz too low for the mesh fundamental: its sidebands reach {} \
                 Hz, above the Nyquist frequency {} Hz (use at least {} Hz)",
                compact(sample_rate_hz, None),
                compact(top_hz, Some(1)),
                compact(nyquist, Some(1)),
                compact((2.0 * top_hz).floor() + 1.0, Some(0))
            ),
        ));
    }
    let looked: Vec<(u32, Vec<PeakAndFloor>)> = harmonics_below_nyquist
        .par_iter()
        .map(|&(j, centre, hi)| {
            let lo = (centre - span - 2.0 - tol * centre).max(0.5);
            let per_spectrum = spectra
                .par_iter()
                .map(|s| {
                    let bin =
                        |o: f64| ((o * carrier_hz / s.df) as usize).min(s.magnitude.len() - 1);
                    let (b0, b1) = (bin(lo), bin(hi) + 1);
                    if b1 <= b0 + 4 {
                        return None;
                    }
                    let floor = config.comb.floor_amplitude(&s.magnitude[b0..b1]);
                    let reach = (tol * centre * carrier_hz / s.df).ceil() as usize + 2;
                    let (at, peak) = s.peak_near(centre * carrier_hz / s.df, reach)?;
                    Some((at, peak, floor))
                })
                .collect();
            (j, per_spectrum)
        })
        .collect();
    let db = |a: f64, floor: f64| 20.0 * (a / floor.max(1e-300)).log10();
    let mut seen: Vec<(u32, f64, f64)> = looked
        .iter()
        .filter_map(|(j, per)| {
            let (amps, proms): (Vec<f64>, Vec<f64>) =
                per.iter().flatten().map(|&(_, a, f)| (a, db(a, f))).unzip();
            (!amps.is_empty()).then(|| (*j, m(&amps), m(&proms)))
        })
        .collect();
    let p = gearbox.planets() as u32;
    let equally_spaced = gearbox.spec().planet_angles_deg.is_none();
    let on_lattice = |j: u32| (j * gearbox.ring_teeth()).is_multiple_of(p);
    let prominent_on_lattice: Vec<u32> = {
        let mut on: Vec<&(u32, f64, f64)> = seen
            .iter()
            .filter(|s| on_lattice(s.0) && s.2 >= hc.min_prominence_db)
            .collect();
        on.sort_by(|a, b| b.2.total_cmp(&a.2));
        on.iter().map(|s| s.0).take(hc.max_count.max(1)).collect()
    };
    // The floor shows only where the mesh line itself is a line; the window is one for every
    // harmonic.
    let window_floor = if hc.window_floor {
        estimate_window_floor(gearbox, config, spectra, carrier_hz, &prominent_on_lattice)
    } else {
        None
    };
    let anchor = prominent_on_lattice
        .first()
        .and_then(|&a| looked.iter().find(|l| l.0 == a).map(|l| (a, &l.1)));
    if let (true, Some((anchor, anchors))) = (equally_spaced, anchor) {
        let window = crate::method::model::Window {
            floor: window_floor.unwrap_or(config.model.window.floor),
            ..config.model.window
        };
        let c = window.fourier_series(p as usize);
        let gain_db =
            |k: i64| 20.0 * (c[p as usize].norm() / c[(k + p as i64) as usize].norm()).log10();
        for (j, per) in looked.iter().filter(|l| !on_lattice(l.0)) {
            let d = ((j * gearbox.ring_teeth()) % p) as i64;
            let (mut amps, mut proms) = (Vec::new(), Vec::new());
            for ((s, mine), anchored) in spectra.iter().zip(per).zip(anchors) {
                let (Some(&(_, mesh, floor)), Some(&(at, _, _))) =
                    (mine.as_ref(), anchored.as_ref())
                else {
                    continue;
                };
                let fc = at * s.df / (anchor as f64 * na);
                let (mut amp, mut prom) = (mesh, db(mesh, floor));
                // A sideband the window does not carry would extrapolate without bound.
                for k in [-d, p as i64 - d]
                    .into_iter()
                    .filter(|&k| gain_db(k) < 60.0)
                {
                    let o = *j as f64 * na + k as f64;
                    let Some((_, side)) = s.peak_near(o * fc / s.df, 2) else {
                        continue;
                    };
                    let clear = db(side, floor);
                    let extrapolated = clear + gain_db(k);
                    if clear >= SIDEBAND_CLEAR_DB
                        && extrapolated > prom
                        && extrapolated >= hc.min_prominence_db + EXTRAPOLATION_MARGIN_DB
                    {
                        prom = extrapolated;
                        amp = side * 10f64.powf(gain_db(k) / 20.0);
                    }
                }
                amps.push(amp);
                proms.push(prom);
            }
            if let Some(entry) = seen.iter_mut().find(|s| s.0 == *j) {
                if !amps.is_empty() {
                    *entry = (*j, m(&amps), m(&proms));
                }
            }
        }
    }
    let mut ranked: Vec<&(u32, f64, f64)> = seen
        .iter()
        .filter(|s| s.2 >= hc.min_prominence_db)
        .collect();
    ranked.sort_by(|a, b| b.2.total_cmp(&a.2));
    let mut harmonics: Vec<u32> = ranked
        .iter()
        .take(hc.max_count.max(1))
        .map(|s| s.0)
        .collect();
    harmonics.sort_unstable();
    if harmonics.is_empty() {
        let Some(best) = seen.iter().max_by(|a, b| a.2.total_cmp(&b.2)) else {
            return Err(Error::parameter(
                "harmonics",
                "no mesh harmonic could be measured in the baseline: its records resolve too \
                 few bins around each",
            ));
        };
        let best = format!(
            "the most prominent, harmonic {}, stands {:.1} dB above its floor",
            best.0, best.2
        );
        return Err(Error::parameter(
            "harmonics",
            format!(
                "no mesh harmonic stands {} dB above the noise floor in the baseline ({best}); \
                 give them with --harmonics 1,2,3",
                hc.min_prominence_db
            ),
        ));
    }
    Ok(HarmonicChoice {
        harmonics,
        seen,
        window_floor,
    })
}

/// How far a healthy sideband must stand above its region's floor to measure a harmonic
/// whose mesh line the planets cancel: the noise's own largest peaks within a few bins of
/// a line reach 8-10 dB over the floor.
pub const SIDEBAND_CLEAR_DB: f64 = 12.0;

/// How far a prominence extrapolated from sidebands must clear `min_prominence_db`: the
/// window's true shape, and the planets' scatter, make |c₀/c_k| uncertain by several dB,
/// and a harmonic that barely clears adds more noisy comb lines than evidence (on a
/// 5-planet box, a fundamental 25 dB under the resonance raised false alarms).
pub const EXTRAPOLATION_MARGIN_DB: f64 = 15.0;

/// Estimates the window floor from healthy spectra: the healthy ±P·fc sidebands of a mesh
/// line, relative to the line, are `|c_P|/|c_0|` of the window, and for the model's window
/// shape with floor f, `c_P = (1−f)·b_P`, `c_0 = f + (1−f)·b_0` (b: the bump's
/// coefficients). Solving for f from the median ratio over `harmonics` and records; a
/// sideband at the noise floor counts at the floor (an upper bound). Estimates under 0.2
/// are taken as the model's own window (a width or shape mismatch alone gives a few
/// hundredths); the result is capped at 0.95. Equally spaced planets only, and only
/// harmonics whose mesh order j·Na is a multiple of P count: elsewhere the planets' phases
/// cancel the mesh line, the window's c_0 appears in no healthy line, and the floor cannot
/// be read from that harmonic.
pub fn estimate_window_floor(
    gearbox: &Gearbox,
    config: &DiagnosisConfig,
    spectra: &[crate::method::spectrum::Spectrum],
    carrier_hz: f64,
    harmonics: &[u32],
) -> Option<f64> {
    if gearbox.spec().planet_angles_deg.is_some() {
        return None;
    }
    let p = gearbox.planets();
    let na = gearbox.ring_teeth() as f64;
    let tol = config.speed.tolerance;
    let mut ratios = Vec::new();
    for s in spectra {
        // Elsewhere the line at j·Na is absent and its neighbours carry no c_0.
        for &j in harmonics
            .iter()
            .filter(|&&j| (j as usize * na as usize).is_multiple_of(p))
        {
            let centre = j as f64 * na;
            let reach = (tol * centre * carrier_hz / s.df).ceil() as usize + 2;
            let Some((bin, mesh)) = s.peak_near(centre * carrier_hz / s.df, reach) else {
                continue;
            };
            let fc = bin * s.df / centre;
            let to_bin = |o: f64| ((o * fc / s.df) as usize).min(s.magnitude.len() - 1);
            let (b0, b1) = (
                to_bin(centre - 2.0 * p as f64),
                to_bin(centre + 2.0 * p as f64),
            );
            let floor = config
                .comb
                .floor_amplitude(&s.magnitude[b0..b1.max(b0 + 1)]);
            let side: f64 = [-1.0, 1.0]
                .iter()
                .map(|sign| {
                    let o = centre + sign * p as f64;
                    s.peak_near(o * fc / s.df, 2)
                        .map_or(floor, |(_, m)| m.max(floor))
                })
                .sum::<f64>()
                / 2.0;
            if mesh > 0.0 {
                ratios.push(side / mesh);
            }
        }
    }
    if ratios.is_empty() {
        return None;
    }
    let r = crate::method::spectrum::median(&ratios);
    let bump = crate::method::model::Window {
        floor: 0.0,
        ..config.model.window
    }
    .fourier_series(p);
    let (b0, bp) = (bump[p].norm(), bump[2 * p].norm());
    let f = (bp - r * b0) / (r * (1.0 - b0) + bp);
    (f.is_finite() && f >= 0.2).then(|| f.min(0.95))
}

/// Tachless order tracking (see `track`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackingConfig {
    /// auto (default): track when the speed varies measurably within a record.
    pub mode: TrackingMode,
    /// Largest speed change within a record to look for (relative); default 0.08.
    pub max_variation: f64,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        TrackingConfig {
            mode: TrackingMode::Auto,
            max_variation: 0.08,
        }
    }
}

/// The largest `[thresholds] min_lines` (and the envelope's): more lines than a comb holds
/// at any ordinary setting (the paper box's planet comb, the largest, holds 330 at three
/// harmonics).
pub const MAX_MIN_LINES: usize = 1000;

/// How far the given speed may be off, and how fine the records must resolve the carrier.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SpeedConfig {
    /// Relative search range around the given speed; default 0.015 (users know it to ±1 %).
    pub tolerance: f64,
    /// Bins per carrier order a record must have (fc/df); default 8, so that lines a
    /// fraction of fc apart stay separate.
    pub min_bins_per_order: f64,
}

impl Default for SpeedConfig {
    fn default() -> Self {
        SpeedConfig {
            tolerance: 0.015,
            min_bins_per_order: 8.0,
        }
    }
}

impl DiagnosisConfig {
    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        self.comb.validate()?;
        self.thresholds.validate()?;
        self.envelope.validate()?;
        self.alarms.validate()?;
        self.screen.validate()?;
        if !(self.speed.tolerance > 0.0 && self.speed.tolerance < 0.2) {
            return Err(Error::parameter("speed.tolerance", "must be in (0, 0.2)"));
        }
        if !(self.tracking.max_variation > 0.0 && self.tracking.max_variation < 0.5) {
            return Err(Error::parameter(
                "tracking.max_variation",
                "must be in (0, 0.5)",
            ));
        }
        if !(self.harmonics.min_prominence_db.is_finite() && self.harmonics.max_count >= 1) {
            return Err(Error::parameter(
                "harmonics",
                "min_prominence_db must be finite and max_count ≥ 1",
            ));
        }
        if self.harmonics.max_harmonic > crate::method::model::MAX_HARMONIC {
            return Err(Error::parameter(
                "harmonics.max_harmonic",
                format!("at most {}", crate::method::model::MAX_HARMONIC),
            ));
        }
        if self.harmonics.max_harmonic == 0 {
            return Err(Error::parameter(
                "harmonics.max_harmonic",
                "0 looks at no harmonic: the choice needs at least the fundamental (1)",
            ));
        }
        if self.harmonics.records == 0 {
            return Err(Error::parameter(
                "harmonics.records",
                "0 looks at no baseline record: the harmonics are chosen from at least one",
            ));
        }
        if !(1..=MAX_MIN_LINES).contains(&self.thresholds.min_lines) {
            return Err(Error::parameter(
                "thresholds.min_lines",
                format!(
                    "{} is not in 1..={MAX_MIN_LINES}: a hypothesis is located on at least one \
                     comb line, and a minimum above its comb's size (a few hundred lines on \
                     the paper's box) leaves its ALR never assessed",
                    self.thresholds.min_lines
                ),
            ));
        }
        if !(1..=MAX_MIN_LINES).contains(&self.envelope.thresholds.min_lines) {
            return Err(Error::parameter(
                "envelope.thresholds.min_lines",
                format!(
                    "{} is not in 1..={MAX_MIN_LINES}: a score rests on at least one order",
                    self.envelope.thresholds.min_lines
                ),
            ));
        }
        // `comb` allows 0; less than a bin apart, two lines fall in one band, and its power
        // would count for both hypotheses.
        if self.comb.resolution_bins < 1.0 {
            return Err(Error::parameter(
                "comb.resolution_bins",
                format!(
                    "{} is under 1: lines of different hypotheses less than a bin apart share \
                     one band and cannot be told apart",
                    self.comb.resolution_bins
                ),
            ));
        }
        if !(self.speed.min_bins_per_order >= 2.0 && self.speed.min_bins_per_order.is_finite()) {
            return Err(Error::parameter(
                "speed.min_bins_per_order",
                "must be finite and ≥ 2",
            ));
        }
        Ok(())
    }
}

/// `v` as a message shows it: with `decimals` places (Display's shortest form for None),
/// or in scientific notation where that would take hundreds of digits or show only zeros
/// (|v| ≥ 1e9 or under 1e-4). A sample rate of 1e300 Hz reads `1e300`, not 301 digits.
pub fn compact(v: f64, decimals: Option<usize>) -> String {
    let extreme = v.is_finite() && v != 0.0 && !(1e-4..1e9).contains(&v.abs());
    match (extreme, decimals) {
        (true, None) => format!("{v:e}"),
        (true, Some(_)) => format!("{v:.3e}"),
        (false, None) => format!("{v}"),
        (false, Some(d)) => format!("{v:.d$}"),
    }
}

/// The immutable plan for one gearbox.
#[derive(Clone, Debug)]
pub struct Plan {
    pub gearbox: Gearbox,
    pub config: DiagnosisConfig,
    pub templates: Templates,
    pub nominal: Kinematics,
    /// The coarsest bin spacing (Hz) the combs were designed for.
    pub resolution_hz: f64,
    pub regions: Vec<Region>,
    /// Strongest healthy lines (order, weight), which steer the speed refinement.
    pub reference_lines: Vec<(f64, f64)>,
    /// Each hypothesis's strongest fault lines, which score the speed search beside the
    /// reference lines (see [`speed_fault_lines`]).
    pub speed_fault_lines: Vec<(f64, f64)>,
    /// Ring, sun and planet combs, indexed by `Fault::index()`.
    pub combs: [Comb; 3],
    /// Highest order any band or search may touch.
    pub max_order: f64,
    /// The line order tracking follows, and its neighbours' spacing.
    pub track_target: TrackTarget,
    /// How the harmonics were chosen from the baseline, when they were.
    pub harmonic_choice: Option<HarmonicChoice>,
    /// Envelope bands and modulation orders (see `envelope`).
    pub envelope: EnvelopePlan,
    /// What eqs 1-5 predict at each distinct comb line (see [`Plan::predicted_changes`]),
    /// computed once per plan.
    predicted: Vec<(u32, [f64; 3])>,
}

impl Plan {
    /// Builds the plan. `nominal_rpm` is the typical input speed; `resolution_hz` the coarsest
    /// bin spacing among the records it will serve (baseline included).
    pub fn new(
        gearbox: Gearbox,
        config: DiagnosisConfig,
        nominal_rpm: f64,
        resolution_hz: f64,
    ) -> Result<Self> {
        config.validate()?;
        let templates = Templates::new(&gearbox, &config.model)?;
        Self::with_templates(gearbox, config, templates, nominal_rpm, resolution_hz)
    }

    /// The same plan for records of another bin spacing: the templates, the harmonic choice
    /// and the speed's reference weights are kept, the combs and bands designed anew.
    pub fn at_resolution(&self, resolution_hz: f64) -> Result<Self> {
        let mut again = Self::with_templates(
            self.gearbox.clone(),
            self.config.clone(),
            self.templates.clone(),
            self.nominal.carrier_hz * 60.0,
            resolution_hz,
        )?;
        if let Some(c) = &self.harmonic_choice {
            again.set_harmonic_choice(c.clone());
        }
        Ok(again)
    }

    /// [`Plan::new`] with the templates given: they must be `Templates::new(&gearbox,
    /// &config.model)`'s.
    pub fn with_templates(
        gearbox: Gearbox,
        config: DiagnosisConfig,
        templates: Templates,
        nominal_rpm: f64,
        resolution_hz: f64,
    ) -> Result<Self> {
        config.validate()?;
        let nominal = gearbox.kinematics(nominal_rpm)?;
        let fc = nominal.carrier_hz;
        if !(resolution_hz > 0.0 && resolution_hz.is_finite()) {
            return Err(Error::parameter(
                "resolution_hz",
                format!(
                    "{} is not a positive bin spacing",
                    compact(resolution_hz, None)
                ),
            ));
        }
        let needed = fc / config.speed.min_bins_per_order;
        if resolution_hz > needed * (1.0 + 1e-9) {
            return Err(Error::parameter(
                "record length",
                format!(
                    "records resolve {} Hz, too coarse for carrier sidebands (fc = {} Hz \
                     needs ≤ {} Hz, {} bins per carrier order)",
                    compact(resolution_hz, Some(4)),
                    compact(fc, Some(3)),
                    compact(needed, Some(4)),
                    config.speed.min_bins_per_order
                ),
            ));
        }
        let tol = config.speed.tolerance;

        let regions: Vec<Region> = config
            .model
            .mesh_harmonics
            .iter()
            .map(|&j| {
                let orders = templates
                    .faults
                    .iter()
                    .chain(std::iter::once(&templates.healthy))
                    .flat_map(|t| t.lines.iter())
                    .filter(|l| l.harmonic == j)
                    .map(|l| l.order);
                let (lo, hi) =
                    orders.fold((f64::MAX, f64::MIN), |(lo, hi), o| (lo.min(o), hi.max(o)));
                let margin = 2.0 + tol * hi.max(1.0);
                Region {
                    harmonic: j,
                    lo_order: (lo - margin).max(0.5),
                    hi_order: hi + margin,
                }
            })
            .collect();

        let resolution_orders = config.comb.resolution_bins * resolution_hz / fc;
        let combs = comb::design(&templates, &config.comb, resolution_orders, &regions);
        let envelope = EnvelopePlan::new(&gearbox, &regions, &config.envelope, resolution_orders);

        let peak = templates.healthy.max_magnitude();
        let reference_lines: Vec<(f64, f64)> = templates
            .healthy
            .lines
            .iter()
            .filter(|l| l.magnitude() >= 0.3 * peak)
            .map(|l| (l.order, l.magnitude() / peak))
            .collect();

        let max_order = regions
            .iter()
            .map(|r| r.hi_order)
            .chain(
                combs
                    .iter()
                    .flat_map(|c| c.lines.iter())
                    .map(|l| l.order + l.max_half_width_orders),
            )
            .fold(0.0, f64::max);

        // Track the strongest healthy line of the lowest harmonic; its neighbours in the healthy
        // template (±P orders for equal spacing) bound the tracking filters.
        let lowest = templates
            .healthy
            .lines
            .iter()
            .map(|l| l.harmonic)
            .min()
            .unwrap_or(1);
        let first: Vec<&crate::method::model::Line> = templates
            .healthy
            .lines
            .iter()
            .filter(|l| l.harmonic == lowest)
            .collect();
        let tracked = first
            .iter()
            .max_by(|a, b| a.magnitude().total_cmp(&b.magnitude()))
            .map_or(gearbox.ring_teeth() as f64, |l| l.order);
        let spacing = first
            .iter()
            .map(|l| (l.order - tracked).abs())
            .filter(|&d| d > 1e-9)
            .fold(f64::INFINITY, f64::min);
        let track_target = TrackTarget {
            order: tracked,
            neighbour_spacing: if spacing.is_finite() {
                spacing
            } else {
                gearbox.planets() as f64
            },
            search: tol + config.tracking.max_variation,
        };
        let speed_fault_lines = speed_fault_lines(&templates, None);
        let mut plan = Plan {
            track_target,
            gearbox,
            config,
            templates,
            nominal,
            resolution_hz,
            regions,
            speed_fault_lines,
            reference_lines,
            combs,
            max_order,
            harmonic_choice: None,
            envelope,
            predicted: Vec::new(),
        };
        plan.predicted = plan.predict_changes();
        Ok(plan)
    }

    /// Records the harmonic choice and weights the speed's reference lines by the measured
    /// strength of their harmonic, so the strongest harmonic steers the refinement (its lines
    /// give the finest speed and the best SNR).
    pub fn set_harmonic_choice(&mut self, choice: HarmonicChoice) {
        let harmonic_of = |order: f64| {
            self.templates
                .healthy
                .lines
                .iter()
                .find(|l| l.order == order)
                .map_or(1, |l| l.harmonic)
        };
        let mut weighted: Vec<(f64, f64)> = self
            .reference_lines
            .iter()
            .map(|&(o, w)| (o, w * choice.relative_gain(harmonic_of(o)).unwrap_or(1.0)))
            .collect();
        let top = weighted.iter().map(|r| r.1).fold(0.0, f64::max);
        if top > 0.0 {
            weighted.retain(|r| r.1 >= 0.1 * top);
            self.reference_lines = weighted;
        }
        self.speed_fault_lines = speed_fault_lines(&self.templates, Some(&choice));
        self.harmonic_choice = Some(choice);
    }

    /// The mesh harmonics the combs are built on.
    pub fn harmonics(&self) -> &[u32] {
        &self.config.model.mesh_harmonics
    }

    /// What the user should know about this plan: hypotheses whose comb is empty, because
    /// every line they predict is shared with another hypothesis at this resolution.
    pub fn warnings(&self) -> Vec<String> {
        let mut w: Vec<String> = self.gearbox.warnings().to_vec();
        for c in &self.combs {
            if c.lines.is_empty() {
                w.push(format!(
                    "the {} comb has no exclusive line: all {} of its candidate lines lie on \
                     or within {:.3} Hz of another hypothesis's lines, so a {} fault is told \
                     apart only by shared lines (see `lines` and `confidence` in the report)",
                    c.fault,
                    c.dropped,
                    self.config.comb.resolution_bins * self.resolution_hz,
                    c.fault
                ));
            }
        }
        for f in Fault::ALL {
            if self.envelope.scored_net(f) {
                let shared = self.envelope.shared_orders(f);
                let partners = shared.iter().fold(0u8, |m, s| m | s.1);
                let names: Vec<&str> = Fault::ALL
                    .iter()
                    .filter(|g| partners & (1 << g.index()) != 0)
                    .map(|g| g.name())
                    .collect();
                let orders: Vec<String> = shared.iter().map(|s| format!("{:.2}", s.0)).collect();
                w.push(format!(
                    "every {f} envelope order ({}) is also a {} order: the {f} envelope \
                     score is the change on these orders less the change on the {} orders \
                     of its own",
                    orders.join(", "),
                    names.join("/"),
                    names.join("/")
                ));
            }
        }
        w
    }

    pub fn comb(&self, fault: Fault) -> &Comb {
        &self.combs[fault.index()]
    }

    /// All comb lines, the layout of every flat line array: the exclusive lines of ring, sun
    /// and planet (`fault_ranges`), then their shared lines (`shared_ranges`).
    pub fn lines(&self) -> impl Iterator<Item = &CombLine> {
        self.combs
            .iter()
            .flat_map(|c| c.lines.iter())
            .chain(self.combs.iter().flat_map(|c| c.shared.iter()))
    }

    /// Every distinct comb line once (a shared line sits in each sharer's comb): its index in
    /// a flat line array and the hypotheses predicting it (bit `Fault::index()`), in order.
    pub fn distinct_lines(&self) -> Vec<(usize, u8)> {
        let mut by_key: std::collections::BTreeMap<i64, (usize, u8)> = Default::default();
        let owners = self
            .combs
            .iter()
            .map(|c| (c.fault, &c.lines))
            .chain(self.combs.iter().map(|c| (c.fault, &c.shared)))
            .flat_map(|(f, lines)| lines.iter().map(move |l| (f, l)));
        for (i, (f, l)) in owners.enumerate() {
            let e = by_key.entry(l.key).or_insert((i, 0));
            e.1 |= (1 << f.index()) | l.shared_with;
        }
        by_key.into_values().collect()
    }

    /// What eqs 1-5 predict at each distinct comb line (as [`Plan::distinct_lines`], same
    /// order): the line's mesh harmonic and, per hypothesis (`Fault::index()`), the change of
    /// the line's power a fault there makes, `|T_fault|² − |T_healthy|²` from the templates
    /// (0 where the hypothesis predicts no line). The magnitude-pattern fit
    /// (`indicator::magnitude_fit`) compares a record's change with these.
    pub fn predicted_changes(&self) -> &[(u32, [f64; 3])] {
        &self.predicted
    }

    fn predict_changes(&self) -> Vec<(u32, [f64; 3])> {
        use std::collections::HashMap;
        let power = |t: &crate::method::model::Template| -> HashMap<i64, (f64, u32)> {
            t.lines
                .iter()
                .map(|l| (l.key, (l.magnitude().powi(2), l.harmonic)))
                .collect()
        };
        let healthy = power(&self.templates.healthy);
        let faults = self.templates.faults.each_ref().map(power);
        let flat: Vec<&CombLine> = self.lines().collect();
        self.distinct_lines()
            .into_iter()
            .map(|(i, _)| {
                let key = flat[i].key;
                let (h, j) = healthy.get(&key).copied().unwrap_or((0.0, 0));
                let harmonic = faults
                    .iter()
                    .find_map(|f| f.get(&key).map(|e| e.1))
                    .unwrap_or(j);
                (
                    harmonic,
                    faults
                        .each_ref()
                        .map(|f| f.get(&key).map_or(0.0, |e| e.0) - h),
                )
            })
            .collect()
    }

    pub fn n_lines(&self) -> usize {
        self.combs
            .iter()
            .map(|c| c.lines.len() + c.shared.len())
            .sum()
    }

    /// Where each hypothesis's shared lines sit in a flat line array.
    pub fn shared_ranges(&self) -> [Range<usize>; 3] {
        let mut start = self.fault_ranges()[2].end;
        self.combs.each_ref().map(|c| {
            let r = start..start + c.shared.len();
            start = r.end;
            r
        })
    }

    /// Where each hypothesis's lines sit in a flat line array.
    pub fn fault_ranges(&self) -> [Range<usize>; 3] {
        let mut start = 0;
        self.combs.each_ref().map(|c| {
            let r = start..start + c.lines.len();
            start = r.end;
            r
        })
    }

    /// Checks that a record of `n_samples` at `sample_rate_hz` (carrier near `carrier_hz`)
    /// can be diagnosed with this plan; the reason otherwise.
    pub fn check_record(
        &self,
        n_samples: usize,
        sample_rate_hz: f64,
        carrier_hz: f64,
    ) -> std::result::Result<(), String> {
        if n_samples < 16 {
            return Err(format!("{n_samples} samples is not a record"));
        }
        let df = sample_rate_hz / n_samples as f64;
        let needed_df = (carrier_hz / self.config.speed.min_bins_per_order).min(self.resolution_hz);
        if df > needed_df * (1.0 + 1e-9) {
            let needed_n = (sample_rate_hz / needed_df).ceil();
            return Err(format!(
                "record too short to resolve the carrier sidebands: {n_samples} samples at \
                 {} Hz resolve {} Hz, the plan needs ≤ {} Hz (fc = {} Hz), i.e. at least {} \
                 samples",
                compact(sample_rate_hz, None),
                compact(df, Some(4)),
                compact(needed_df, Some(4)),
                compact(carrier_hz, Some(3)),
                compact(needed_n, None)
            ));
        }
        // A record's speed far from the baseline's is more often a wrong speed than a slow
        // sampler: the message names both.
        self.check_sample_rate(sample_rate_hz, carrier_hz)
            .map_err(|reason| {
                let ratio = carrier_hz / self.nominal.carrier_hz;
                if (0.8..=1.25).contains(&ratio) {
                    return reason;
                }
                format!(
                    "{reason}; or the record's speed is wrong: {} rpm given, {}× the \
                     baseline's {} rpm",
                    compact(carrier_hz * 60.0, Some(1)),
                    compact(ratio, Some(2)),
                    compact(self.nominal.carrier_hz * 60.0, Some(1))
                )
            })
    }

    /// The sample-rate rule, shared with `simulate` so that it writes no record that
    /// `diagnose` would refuse: every line of every mesh harmonic the plan reads, with its
    /// band and the speed tolerance, must lie below the Nyquist frequency.
    pub fn check_sample_rate(
        &self,
        sample_rate_hz: f64,
        carrier_hz: f64,
    ) -> std::result::Result<(), String> {
        let top_hz = self.max_order * carrier_hz * (1.0 + self.config.speed.tolerance);
        if top_hz >= sample_rate_hz / 2.0 {
            let j = self
                .config
                .model
                .mesh_harmonics
                .iter()
                .max()
                .copied()
                .unwrap_or(1);
            return Err(format!(
                "sample rate {} Hz too low for mesh harmonic {j}: its sidebands reach {} Hz, \
                 above the Nyquist frequency {} Hz (use at least {} Hz)",
                compact(sample_rate_hz, None),
                compact(top_hz, Some(1)),
                compact(sample_rate_hz / 2.0, Some(1)),
                compact((2.0 * top_hz).floor() + 1.0, Some(0))
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::geometry::GearboxSpec;

    fn paper_plan(resolution_hz: f64) -> Result<Plan> {
        let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        Plan::new(g, DiagnosisConfig::default(), 913.0, resolution_hz)
    }

    #[test]
    fn plan_is_plain_data_with_consistent_layout() {
        let plan = paper_plan(0.1).unwrap();
        assert_eq!(plan.regions.len(), 3);
        let ranges = plan.fault_ranges();
        let shared = plan.shared_ranges();
        assert_eq!(shared[0].start, ranges[2].end);
        assert_eq!(shared[2].end, plan.n_lines());
        assert_eq!(plan.lines().count(), plan.n_lines());
        for f in Fault::ALL {
            assert!(!plan.comb(f).lines.is_empty(), "{f} comb empty");
            assert_eq!(ranges[f.index()].len(), plan.comb(f).lines.len());
        }
        // The mesh fundamental steers the speed.
        assert!(plan
            .reference_lines
            .iter()
            .any(|&(o, w)| o == 100.0 && w == 1.0));
        for l in plan.lines() {
            let r = &plan.regions[l.region];
            assert!(l.order >= r.lo_order && l.order <= r.hi_order);
        }
        // Building twice gives the same plan.
        let again = paper_plan(0.1).unwrap();
        assert_eq!(again.combs, plan.combs);
    }

    /// Everything a plan computes, as one comparable value.
    fn parts(p: &Plan) -> impl PartialEq + std::fmt::Debug {
        (
            (p.templates.clone(), p.regions.clone(), p.combs.clone()),
            (p.reference_lines.clone(), p.max_order, p.track_target),
            (p.envelope.clone(), p.nominal, p.resolution_hz),
            (p.harmonic_choice.clone(), p.config.clone()),
        )
    }

    #[test]
    fn a_plan_from_given_templates_is_the_plan() {
        let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let config = DiagnosisConfig::default();
        let templates = Templates::compute(&g, &config.model).unwrap();
        let given = Plan::with_templates(g.clone(), config.clone(), templates, 913.0, 0.1).unwrap();
        let built = Plan::new(g, config, 913.0, 0.1).unwrap();
        assert_eq!(parts(&given), parts(&built));
    }

    #[test]
    fn a_plan_at_another_resolution_is_built_anew_but_keeps_the_choice() {
        let g = Gearbox::new(GearboxSpec::new(84, 21, 31, 3)).unwrap();
        let config = DiagnosisConfig {
            model: ModelConfig {
                mesh_harmonics: vec![1, 5],
                ..ModelConfig::default()
            },
            ..DiagnosisConfig::default()
        };
        let choice = HarmonicChoice {
            harmonics: vec![1, 5],
            seen: vec![(1, 0.05, 25.0), (5, 1.0, 50.0)],
            window_floor: None,
        };
        let mut fine = Plan::new(g.clone(), config.clone(), 900.0, 0.05).unwrap();
        fine.set_harmonic_choice(choice.clone());
        let coarse = fine.at_resolution(0.3).unwrap();
        let mut fresh = Plan::new(g, config, fine.nominal.carrier_hz * 60.0, 0.3).unwrap();
        fresh.set_harmonic_choice(choice);
        assert_eq!(parts(&coarse), parts(&fresh));
        assert_eq!(coarse.resolution_hz, 0.3);
        assert_ne!(coarse.combs, fine.combs, "the combs follow the resolution");
        assert_eq!(coarse.reference_lines, fine.reference_lines);
        assert!(coarse.harmonic_choice.is_some());
        // A resolution the carrier cannot take is refused as by `Plan::new`.
        let err = fine.at_resolution(5.0).unwrap_err().to_string();
        assert!(err.contains("too coarse"), "{err}");
    }

    #[test]
    fn plans_for_long_records_resolve_every_comb_line() {
        // 2^20 samples at 20 kHz: the resolution `epicycle bench` plans for.
        let plan = paper_plan(20_000.0 / (1 << 20) as f64).unwrap();
        let fine = paper_plan(0.01).unwrap();
        assert!(plan.n_lines() > 0);
        assert_eq!(
            plan.n_lines(),
            fine.n_lines(),
            "both finer than any line spacing"
        );
        for l in plan.lines() {
            assert!(l.max_half_width_orders > 0.0 && l.max_half_width_orders <= 0.5);
        }
    }

    /// Spectra of healthy records from the time-domain synthesizer.
    fn healthy_spectra(
        spec: GearboxSpec,
        floor: f64,
        harmonics: Vec<(u32, f64)>,
        fs: f64,
    ) -> Vec<crate::method::spectrum::Spectrum> {
        use crate::simulate::synth::{FleetConfig, SensorConfig};
        let n = 1 << 16;
        let mut sensor = SensorConfig {
            sample_rate_hz: fs,
            n_samples: n,
            snr_db: 10.0,
            harmonics,
            ..SensorConfig::default()
        };
        sensor.window.floor = floor;
        let fleet = FleetConfig {
            gearbox: spec,
            sensor,
            nominal_rpm: 900.0,
            baseline_records: 2,
            healthy_records: 0,
            cases: vec![],
            ..FleetConfig::default()
        }
        .generate()
        .unwrap();
        let a = crate::method::spectrum::SpectrumAnalyzer::new(n, fs);
        fleet
            .baseline
            .iter()
            .map(|r| a.analyze(&r.signal, n / 2))
            .collect()
    }

    #[test]
    fn an_infinite_bins_per_order_is_refused() {
        let mut config = DiagnosisConfig::default();
        config.validate().unwrap();
        config.speed.min_bins_per_order = f64::INFINITY;
        let e = config.validate().unwrap_err().to_string();
        assert!(e.contains("speed.min_bins_per_order"), "{e}");
    }

    #[test]
    fn harmonics_and_window_floor_come_from_the_spectra() {
        let spec = GearboxSpec::new(84, 21, 31, 3);
        let g = Gearbox::new(spec.clone()).unwrap();
        let gains = vec![(1, 0.05), (4, 0.6), (5, 1.0), (6, 0.5)];
        let spectra = healthy_spectra(spec.clone(), 0.8, gains.clone(), 20_000.0);
        let config = DiagnosisConfig::default();
        let c = choose_harmonics(&g, &config, &spectra, 15.0, 20_000.0).unwrap();
        // The three most prominent: the resonance, not the weak fundamental.
        assert_eq!(c.harmonics, vec![4, 5, 6], "{:?}", c.seen);
        let prominence = |j: u32| c.seen.iter().find(|s| s.0 == j).unwrap().2;
        assert!(prominence(5) > prominence(1) + 20.0, "{:?}", c.seen);
        assert!(prominence(2) < 20.0, "no line at 2: {:?}", c.seen);
        assert!((c.relative_gain(4).unwrap() - 0.6).abs() < 0.1);
        let floor = c.window_floor.expect("a partly windowed path");
        assert!((floor - 0.8).abs() < 0.08, "{floor}");
        // Every harmonic looked at fits below fs/2 with its sidebands.
        let top = c.seen.iter().map(|s| s.0).max().unwrap();
        assert!(((top as f64 + 1.0) * 84.0 + 20.0) * 15.0 > 10_000.0 * 0.9);
        assert!((top as f64 * 84.0) * 15.0 < 10_000.0);
        // Nothing prominent enough: an error naming the best harmonic.
        let strict = DiagnosisConfig {
            harmonics: HarmonicsConfig {
                min_prominence_db: 200.0,
                ..HarmonicsConfig::default()
            },
            ..DiagnosisConfig::default()
        };
        let err = choose_harmonics(&g, &strict, &spectra, 15.0, 20_000.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("harmonic 5"), "{err}");
        // A sample rate too low for the fundamental: said so, with the rate needed, not as
        // a prominence with a list of harmonics that would fail as well.
        let err = choose_harmonics(&g, &config, &spectra, 15.0, 2_000.0)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("sample rate 2000 Hz too low for the mesh fundamental")
                && err.contains("use at least")
                && !err.contains("--harmonics"),
            "{err}"
        );
        // Constant records: said so, not as a harmonic at −∞ dB.
        let silent: Vec<_> = spectra
            .iter()
            .map(|s| crate::method::spectrum::Spectrum {
                magnitude: vec![0.0; s.magnitude.len()],
                df: s.df,
            })
            .collect();
        let err = choose_harmonics(&g, &config, &silent, 15.0, 20_000.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("constant (no vibration)"), "{err}");
        // A fully windowed path keeps the model's window.
        let full = healthy_spectra(spec, 0.0, gains, 20_000.0);
        let c = choose_harmonics(&g, &config, &full, 15.0, 20_000.0).unwrap();
        assert_eq!(c.window_floor, None);
    }

    /// On 82 teeth and 4 planets only even harmonics put a line at the mesh order (82·j a
    /// multiple of 4): the floor is read from those alone, and not at all from odd ones.
    #[test]
    fn the_window_floor_is_read_only_where_the_mesh_line_is_a_line() {
        let spec = GearboxSpec::new(82, 30, 26, 4);
        let g = Gearbox::new(spec.clone()).unwrap();
        let gains = vec![(1, 1.0), (2, 0.8), (3, 0.6)];
        let spectra = healthy_spectra(spec, 0.8, gains, 20_000.0);
        let config = DiagnosisConfig::default();
        let floor = |j: &[u32]| estimate_window_floor(&g, &config, &spectra, 15.0, j);
        assert_eq!(floor(&[1, 3]), None);
        let even = floor(&[2]).expect("harmonic 2 carries the mesh line");
        assert!((even - 0.8).abs() < 0.08, "{even}");
        assert_eq!(
            floor(&[1, 2, 3]),
            Some(even),
            "the odd harmonics are left out"
        );
    }

    #[test]
    fn a_harmonic_whose_mesh_line_the_planets_cancel_is_measured_by_its_sidebands() {
        // 82·j is a multiple of 4 only for even j: the odd harmonics' mesh lines cancel, and
        // behind a weak window (floor 0.8) their surviving sidebands are small, yet a fault
        // modulates the full mesh.
        let spec = GearboxSpec::new(82, 30, 26, 4);
        let g = Gearbox::new(spec.clone()).unwrap();
        let config = DiagnosisConfig::default();
        let spectra = healthy_spectra(
            spec.clone(),
            0.8,
            vec![(1, 1.0), (2, 1.0), (3, 1.0)],
            20_000.0,
        );
        let c = choose_harmonics(&g, &config, &spectra, 15.0, 20_000.0).unwrap();
        assert_eq!(c.harmonics, vec![1, 2, 3], "{:?}", c.seen);
        let prominence = |c: &HarmonicChoice, j: u32| c.seen.iter().find(|s| s.0 == j).unwrap().2;
        // Extrapolated to the mesh line, an odd harmonic stands near the even one.
        assert!(
            (prominence(&c, 1) - prominence(&c, 2)).abs() < 10.0,
            "{:?}",
            c.seen
        );
        assert!(
            (c.relative_gain(3).unwrap() - 1.0).abs() < 0.5,
            "{:?}",
            c.seen
        );
        // A weak fundamental, 26 dB under the resonance (68·1 not a multiple of 5, fully
        // windowed path): its sidebands stand clear, but what they extrapolate to is too
        // thin to add.
        let spec = GearboxSpec::new(68, 22, 23, 5);
        let g = Gearbox::new(spec.clone()).unwrap();
        let weak = healthy_spectra(spec, 0.0, vec![(1, 0.05), (5, 1.0)], 20_000.0);
        let c = choose_harmonics(&g, &config, &weak, 15.0, 20_000.0).unwrap();
        assert_eq!(c.harmonics, vec![5], "{:?}", c.seen);
    }

    #[test]
    fn choice_weights_the_speed_towards_the_strongest_harmonic() {
        let mut plan = Plan::new(
            Gearbox::new(GearboxSpec::new(84, 21, 31, 3)).unwrap(),
            DiagnosisConfig {
                model: ModelConfig {
                    mesh_harmonics: vec![1, 5],
                    ..ModelConfig::default()
                },
                ..DiagnosisConfig::default()
            },
            900.0,
            0.3,
        )
        .unwrap();
        let choice = HarmonicChoice {
            harmonics: vec![1, 5],
            seen: vec![(1, 0.05, 25.0), (5, 1.0, 50.0)],
            window_floor: None,
        };
        plan.set_harmonic_choice(choice);
        // The fundamental's lines weigh a twentieth and drop out of the reference set.
        assert!(plan.reference_lines.iter().all(|&(o, _)| o > 84.0 * 4.0));
        assert!(plan
            .reference_lines
            .iter()
            .any(|&(o, w)| o == 420.0 && w == 1.0));
        // The faults' speed lines follow the measured gains too: the 5th harmonic's.
        let fifth = |o: f64| (o - 420.0).abs() < 42.0;
        assert!(plan.speed_fault_lines.iter().all(|&(o, _)| fifth(o)));
    }

    /// Each hypothesis's strongest fault lines score the speed search: at most
    /// [`SPEED_FAULT_LINES`] of each, none where a healthy line is, each a line the fault's
    /// template predicts a change at.
    #[test]
    fn speed_fault_lines_are_each_faults_strongest_changed_lines() {
        let plan = Plan::new(
            Gearbox::new(GearboxSpec::paper_simulation()).unwrap(),
            DiagnosisConfig::default(),
            900.0,
            0.3,
        )
        .unwrap();
        let lines = &plan.speed_fault_lines;
        assert!(lines.len() > SPEED_FAULT_LINES && lines.len() <= 3 * SPEED_FAULT_LINES);
        let healthy = &plan.templates.healthy.lines;
        for &(o, w) in lines {
            assert!(w > 0.0);
            assert!(
                !healthy.iter().any(|l| l.order == o),
                "{o} is a healthy line"
            );
            assert!(
                plan.templates
                    .candidates
                    .iter()
                    .flatten()
                    .any(|l| l.order == o),
                "{o} is no fault's candidate"
            );
        }
        for candidates in &plan.templates.candidates {
            let own = lines
                .iter()
                .filter(|&&(o, _)| candidates.iter().any(|l| l.order == o))
                .count();
            assert!(own >= 1, "a hypothesis without speed lines");
        }
    }

    /// On the paper's rig every ring and sun line coincide in frequency, yet eqs 1-5 predict
    /// different sizes of change there: what the magnitude-pattern fit reads.
    #[test]
    fn shared_lines_carry_different_predicted_changes() {
        let rig = Gearbox::new(GearboxSpec::new(84, 28, 28, 4)).unwrap();
        let plan = Plan::new(rig, DiagnosisConfig::default(), 350.0, 0.05).unwrap();
        let distinct = plan.distinct_lines();
        let predicted = plan.predicted_changes();
        assert_eq!(predicted.len(), distinct.len());
        assert!(predicted.iter().all(|(j, _)| plan.harmonics().contains(j)));
        let (ring, sun) = (Fault::Ring.index(), Fault::Sun.index());
        let both: Vec<[f64; 3]> = distinct
            .iter()
            .zip(predicted)
            .filter(|((_, mask), _)| mask & 0b011 == 0b011)
            .map(|(_, (_, p))| *p)
            .collect();
        assert!(
            both.len() >= 3,
            "{} lines shared by ring and sun",
            both.len()
        );
        // Normalised per hypothesis, the two patterns over the shared lines are not one.
        let unit = |h: usize| {
            let n = both.iter().map(|p| p[h] * p[h]).sum::<f64>().sqrt();
            both.iter().map(|p| p[h] / n).collect::<Vec<f64>>()
        };
        let cosine: f64 = unit(ring).iter().zip(unit(sun)).map(|(a, b)| a * b).sum();
        assert!(cosine < 0.9, "ring and sun predict alike: cos {cosine}");
    }

    #[test]
    fn warns_when_a_geometry_shares_every_line() {
        assert!(paper_plan(0.05).unwrap().warnings().is_empty());
        // Na/Ns = Na/Np = 3: sun lines fall on the ring lattice, planet lines on every order.
        let rig = Gearbox::new(GearboxSpec::new(84, 28, 28, 4)).unwrap();
        let plan = Plan::new(rig, DiagnosisConfig::default(), 350.0, 0.05).unwrap();
        let w = plan.warnings();
        assert!(
            w.iter()
                .any(|m| m.contains("ring comb has no exclusive line")),
            "{w:?}"
        );
        assert!(
            w.iter()
                .any(|m| m.contains("sun comb has no exclusive line")),
            "{w:?}"
        );
    }

    #[test]
    fn coarser_resolution_drops_more_shared_lines() {
        let fine = paper_plan(0.01).unwrap();
        let coarse = paper_plan(1.0).unwrap();
        assert!(coarse.comb(Fault::Sun).dropped > fine.comb(Fault::Sun).dropped);
    }

    /// Extreme values read in a few characters; ordinary ones as before.
    #[test]
    fn messages_write_extreme_numbers_compactly() {
        assert_eq!(compact(12_000.0, None), "12000");
        assert_eq!(compact(0.01831, Some(4)), "0.0183");
        assert_eq!(compact(1e300, None), "1e300");
        assert_eq!(compact(1e-300, Some(1)), "1.000e-300");
        assert_eq!(compact(0.0, Some(1)), "0.0");
        let plan = paper_plan(0.4).unwrap();
        let fc = plan.nominal.carrier_hz;
        for fs in [1e300, 1e-300] {
            let e = plan.check_record(1 << 16, fs, fc).unwrap_err();
            assert!(e.len() < 300, "{} characters: {e}", e.len());
        }
        let e = plan.check_record(1 << 16, 1e300, fc).unwrap_err();
        assert!(e.contains("65536 samples at 1e300 Hz"), "{e}");
        let e = plan.check_sample_rate(1e-300, fc).unwrap_err();
        assert!(e.starts_with("sample rate 1e-300 Hz too low"), "{e}");
    }

    #[test]
    fn rejects_resolution_and_sample_rate_that_cannot_work() {
        let err = paper_plan(5.0).unwrap_err().to_string();
        assert!(err.contains("too coarse"), "{err}");
        let plan = paper_plan(0.4).unwrap();
        let fc = plan.nominal.carrier_hz;
        assert!(plan.check_record(1 << 15, 12_000.0, fc).is_ok());
        let short = plan.check_record(4096, 12_000.0, fc).unwrap_err();
        assert!(short.contains("too short"), "{short}");
        let slow = plan.check_record(1 << 14, 6_000.0, fc).unwrap_err();
        assert!(slow.contains("Nyquist"), "{slow}");
        assert!(!slow.contains("speed is wrong"), "{slow}");
        // At twice the baseline's speed the sidebands pass Nyquist too; the speed is named.
        let fast = plan.check_record(1 << 15, 12_000.0, 2.0 * fc).unwrap_err();
        assert!(fast.contains("Nyquist"), "{fast}");
        assert!(
            fast.contains(
                "or the record's speed is wrong: 1826.0 rpm given, 2.00× the baseline's 913.0 rpm"
            ),
            "{fast}"
        );
    }
}
