//! The comb filter (paper step 2): bands centred on a hypothesis's template lines, each band's
//! width chosen by watching the kurtosis of |V| inside it, bands at the noise floor set to zero.
//!
//! Design happens once per plan ([`design`]); extraction ([`measure_line`]) runs per record and
//! per line, and is what the backends execute.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::method::geometry::Fault;
use crate::method::model::Templates;
use crate::method::spectrum::HANN_ENBW;

/// Comb parameters. Defaults are documented per field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CombConfig {
    /// Smallest band half-width in bins; 2 holds a Hann main lobe wherever the line falls.
    pub min_half_width_bins: u32,
    /// Largest band half-width in carrier orders, before the neighbour limit; default 0.5.
    pub max_half_width_orders: f64,
    /// A band is at the noise floor unless its power exceeds this multiple of the floor's
    /// power over the same bins; default 4 (6 dB).
    pub floor_gate: f64,
    /// Lines of different hypotheses closer than this many bins cannot be told apart and are
    /// dropped from both combs; default 4. At 2 (a Hann main lobe's half-width) a strong line
    /// leaks into a neighbour's ±2-bin band: the paper box's sun and planet lines 1/63 order
    /// apart (2.4 bins at 10 s) then put a sun fault's energy into the planet comb
    /// (docs/study-paper.md, fourth pass).
    pub resolution_bins: f64,
    /// Quantile of |V|² in a harmonic's region taken as the noise floor; default 0.25, robust
    /// to regions crowded with lines.
    pub floor_quantile: f64,
    /// The band search stops once the kurtosis rises this far (relative) above the lowest value
    /// seen so far; default 0.25.
    pub kurtosis_rise: f64,
}

impl Default for CombConfig {
    fn default() -> Self {
        CombConfig {
            min_half_width_bins: 2,
            max_half_width_orders: 0.5,
            floor_gate: 4.0,
            resolution_bins: 4.0,
            floor_quantile: 0.25,
            kurtosis_rise: 0.25,
        }
    }
}

/// Largest `min_half_width_bins`: a band wider than ±1000 bins is no longer a line's, and the
/// minimum overrides the neighbour limit, so it would swallow the lines around it.
pub const MAX_MIN_HALF_WIDTH_BINS: u32 = 1000;

impl CombConfig {
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_MIN_HALF_WIDTH_BINS).contains(&self.min_half_width_bins) {
            return Err(Error::parameter(
                "comb.min_half_width_bins",
                format!(
                    "{} is not in 1..={MAX_MIN_HALF_WIDTH_BINS}",
                    self.min_half_width_bins
                ),
            ));
        }
        if !(self.max_half_width_orders > 0.0 && self.max_half_width_orders.is_finite()) {
            return Err(Error::parameter(
                "comb.max_half_width_orders",
                "must be finite and > 0",
            ));
        }
        if !(self.floor_gate > 1.0 && self.floor_gate.is_finite()) {
            return Err(Error::parameter(
                "comb.floor_gate",
                "must be finite and > 1",
            ));
        }
        if !(self.resolution_bins >= 0.0 && self.resolution_bins.is_finite()) {
            return Err(Error::parameter(
                "comb.resolution_bins",
                "must be finite and ≥ 0",
            ));
        }
        if !(self.kurtosis_rise >= 0.0 && self.kurtosis_rise.is_finite()) {
            return Err(Error::parameter(
                "comb.kurtosis_rise",
                "must be finite and ≥ 0",
            ));
        }
        if !(self.floor_quantile > 0.0 && self.floor_quantile < 1.0) {
            return Err(Error::parameter("comb.floor_quantile", "must be in (0, 1)"));
        }
        Ok(())
    }

    /// Noise power per bin from the floor quantile of |V|², for complex Gaussian noise whose
    /// |V|² is exponential: `quantile = −mean·ln(1 − q)`.
    pub fn floor_power_from_quantile(&self, quantile_power: f64) -> f64 {
        quantile_power / -(1.0 - self.floor_quantile).ln()
    }

    /// Noise amplitude per bin of a span of amplitude bins, as the comb gates bands.
    pub fn floor_amplitude(&self, magnitude: &[f64]) -> f64 {
        let power: Vec<f64> = magnitude.iter().map(|m| m * m).collect();
        self.floor_power_from_quantile(crate::method::spectrum::quantile(
            &power,
            self.floor_quantile,
        ))
        .sqrt()
    }
}

/// One band of a comb.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CombLine {
    /// Centre in carrier orders.
    pub order: f64,
    /// Predicted relative magnitude (largest line of the hypothesis = 1). The paper normalises
    /// the comb's weights to one; this is kept for reports and figures.
    pub weight: f64,
    /// Largest half-width the kurtosis search may reach, in orders: half the distance to the
    /// nearest other predicted line, capped by `max_half_width_orders`.
    pub max_half_width_orders: f64,
    /// Index of the harmonic region whose noise floor gates this band.
    pub region: usize,
    /// The other hypotheses that predict a line within the resolution (bit `Fault::index()`);
    /// 0 for an exclusive line.
    pub shared_with: u8,
    #[serde(skip)]
    pub key: i64,
}

/// The comb of one hypothesis.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comb {
    pub fault: Fault,
    /// Exclusive lines: no other hypothesis predicts a line within the resolution.
    pub lines: Vec<CombLine>,
    /// Shared lines: candidates that another hypothesis also predicts (see `shared_with`).
    /// They do not enter this hypothesis's ALR; `indicator::evidence` weighs them.
    pub shared: Vec<CombLine>,
    /// Candidate lines left out of the exclusive comb (`shared.len()`).
    pub dropped: usize,
}

/// A span of orders around one mesh harmonic, over which the noise floor is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Region {
    pub harmonic: u32,
    pub lo_order: f64,
    pub hi_order: f64,
}

impl Region {
    /// The bins of a spectrum of `len` bins (spacing `df`, carrier `fc`) the region's noise
    /// floor is taken from, and the stride that keeps a quantile to about 16k of them (long
    /// records are subsampled). Every backend reads the floor from these.
    pub fn floor_bins(&self, fc: f64, df: f64, len: usize) -> (std::ops::Range<usize>, usize) {
        let lo = ((self.lo_order * fc / df) as usize).min(len.saturating_sub(1));
        let hi = ((self.hi_order * fc / df).ceil() as usize).min(len).max(lo);
        (lo..hi, ((hi - lo) / 16_384).max(1))
    }
}

/// Builds the three combs. `resolution_orders` is the coarsest record resolution (df/fc) the
/// plan serves, times `resolution_bins`.
pub fn design(
    templates: &Templates,
    config: &CombConfig,
    resolution_orders: f64,
    regions: &[Region],
) -> [Comb; 3] {
    // Every predicted line of every hypothesis bounds its neighbours' bands.
    let mut all_orders: Vec<f64> = templates
        .faults
        .iter()
        .chain(std::iter::once(&templates.healthy))
        .flat_map(|t| t.lines.iter().map(|l| l.order))
        .collect();
    all_orders.sort_by(f64::total_cmp);
    all_orders.dedup();

    Fault::ALL.map(|fault| {
        let own = templates.candidates(fault);
        let peak = templates.fault(fault).max_magnitude();
        let (mut lines, mut shared) = (Vec::new(), Vec::new());
        for l in own {
            let shared_with = Fault::ALL
                .iter()
                .filter(|&&f| f != fault)
                .filter(|&&f| {
                    templates.reach[f.index()]
                        .iter()
                        .any(|o| (o - l.order).abs() <= resolution_orders)
                })
                .fold(0u8, |m, f| m | (1 << f.index()));
            let nearest = nearest_other(&all_orders, l.order);
            let line = CombLine {
                order: l.order,
                weight: l.magnitude() / peak,
                max_half_width_orders: (nearest / 2.0).min(config.max_half_width_orders),
                region: region_of(regions, l.order),
                shared_with,
                key: l.key,
            };
            if shared_with == 0 {
                lines.push(line);
            } else {
                shared.push(line);
            }
        }
        Comb {
            fault,
            lines,
            dropped: shared.len(),
            shared,
        }
    })
}

fn nearest_other(sorted: &[f64], order: f64) -> f64 {
    let i = sorted.partition_point(|&o| o < order);
    let mut best = f64::INFINITY;
    for j in [i.wrapping_sub(1), i, i + 1] {
        if let Some(&o) = sorted.get(j) {
            let d = (o - order).abs();
            if d > 1e-12 {
                best = best.min(d);
            }
        }
    }
    best
}

fn region_of(regions: &[Region], order: f64) -> usize {
    regions
        .iter()
        .enumerate()
        .min_by(|a, b| {
            let da = distance_outside(a.1, order);
            let db = distance_outside(b.1, order);
            da.total_cmp(&db)
        })
        .map_or(0, |(i, _)| i)
}

fn distance_outside(r: &Region, order: f64) -> f64 {
    if order < r.lo_order {
        r.lo_order - order
    } else if order > r.hi_order {
        order - r.hi_order
    } else {
        0.0
    }
}

/// What one band of one record yields.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LineMeasure {
    /// Extracted line amplitude, 0 when the band is at the noise floor.
    pub magnitude: f64,
    /// The smallest amplitude the gate would have let through in this band: what a line at
    /// the floor may still hide.
    pub limit: f64,
    /// Selected half-width in bins.
    pub half_width: u32,
}

impl LineMeasure {
    pub fn present(&self) -> bool {
        self.magnitude > 0.0
    }
}

/// The per-record inputs to one band: centre and limits in bins, and the region's floor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Band {
    pub centre: usize,
    pub min_half_width: usize,
    pub max_half_width: usize,
    /// Noise power per bin (|V|² units).
    pub floor_power: f64,
}

/// Kurtosis `m4/m2²` of the values from raw sums around a shift (the centre bin's value),
/// which keeps the sums small and the subtraction benign.
fn kurtosis(n: f64, s1: f64, s2: f64, s3: f64, s4: f64) -> f64 {
    let mu = s1 / n;
    let m2 = s2 / n - mu * mu;
    let m4 = s4 / n - 4.0 * mu * s3 / n + 6.0 * mu * mu * s2 / n - 3.0 * mu.powi(4);
    if m2 <= 1e-300 {
        1.0
    } else {
        m4 / (m2 * m2)
    }
}

/// The kurtosis watershed and the floor gate for one band (paper Fig 5): grow the half-width
/// h from the minimum, stop at the first h where the kurtosis of |V| in `[c−h, c+h]` turns up
/// (or at the maximum), then keep the band's power if it clears the gate.
pub fn measure_line(magnitude: &[f64], band: Band, config: &CombConfig) -> LineMeasure {
    // A centre past the spectrum (a band planned for a longer record) reads its last bin.
    let Some(last) = magnitude.len().checked_sub(1) else {
        return LineMeasure {
            magnitude: 0.0,
            limit: 0.0,
            half_width: 0,
        };
    };
    let c = band.centre.min(last);
    let hmax = band.max_half_width.min(c).min(last - c);
    let hmin = band.min_half_width.min(hmax);
    let shift = magnitude[c];
    let (mut s1, mut s2, mut s3, mut s4) = (0.0, 0.0, 0.0, 0.0);
    let mut power = 0.0;
    let add = |v: f64, s1: &mut f64, s2: &mut f64, s3: &mut f64, s4: &mut f64| {
        let x = v - shift;
        let x2 = x * x;
        *s1 += x;
        *s2 += x2;
        *s3 += x2 * x;
        *s4 += x2 * x2;
    };
    add(magnitude[c], &mut s1, &mut s2, &mut s3, &mut s4);
    power += magnitude[c] * magnitude[c];
    for h in 1..=hmin {
        for v in [magnitude[c - h], magnitude[c + h]] {
            add(v, &mut s1, &mut s2, &mut s3, &mut s4);
            power += v * v;
        }
    }
    // Grow the band while the kurtosis has not turned: stop once it rises `kurtosis_rise`
    // above the lowest value seen, and keep the width of that lowest value. The margin keeps
    // a wiggle inside a smeared peak from ending the search early.
    let mut best = (hmin, kurtosis((2 * hmin + 1) as f64, s1, s2, s3, s4), power);
    let mut h = hmin;
    while h < hmax {
        h += 1;
        for v in [magnitude[c - h], magnitude[c + h]] {
            add(v, &mut s1, &mut s2, &mut s3, &mut s4);
            power += v * v;
        }
        let k = kurtosis((2 * h + 1) as f64, s1, s2, s3, s4);
        if k < best.1 {
            best = (h, k, power);
        } else if k > best.1 * (1.0 + config.kurtosis_rise) {
            break;
        }
    }
    let (h, _, power) = best;
    let bins = (2 * h + 1) as f64;
    let noise = bins * band.floor_power;
    let limit = ((config.floor_gate - 1.0) * noise / HANN_ENBW).sqrt();
    let magnitude = if power > config.floor_gate * noise {
        ((power - noise) / HANN_ENBW).sqrt()
    } else {
        0.0
    };
    LineMeasure {
        magnitude,
        limit,
        half_width: h as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::geometry::{Gearbox, GearboxSpec};
    use crate::method::model::ModelConfig;
    use crate::method::spectrum::SpectrumAnalyzer;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn spectrum_of(hz: &[(f64, f64, f64)], sigma: f64, n: usize, fs: f64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, sigma.max(1e-300)).unwrap();
        let z: Vec<f64> = (0..n)
            .map(|k| {
                let t = k as f64 / fs;
                hz.iter()
                    .map(|&(f, a, ph)| a * (2.0 * std::f64::consts::PI * f * t + ph).sin())
                    .sum::<f64>()
                    + if sigma > 0.0 {
                        noise.sample(&mut rng)
                    } else {
                        0.0
                    }
            })
            .collect();
        SpectrumAnalyzer::new(n, fs).analyze(&z, n / 2).magnitude
    }

    #[test]
    fn isolated_line_is_measured_and_band_stays_narrow() {
        let (n, fs) = (8192, 8192.0);
        let sigma = 0.5;
        let mag = spectrum_of(&[(1000.3, 1.0, 0.0)], sigma, n, fs);
        // White noise σ gives |V|² per bin of 4σ²/(n·ENBW... ) — estimate it from the data.
        let floor_power = mag[2000..3000].iter().map(|m| m * m).sum::<f64>() / 1000.0;
        let band = Band {
            centre: 1000,
            min_half_width: 2,
            max_half_width: 30,
            floor_power,
        };
        let m = measure_line(&mag, band, &CombConfig::default());
        assert!((m.magnitude - 1.0).abs() < 0.05, "{m:?}");
        assert!(m.half_width <= 4, "{m:?}");
        // Pure noise band is gated.
        let quiet = Band {
            centre: 1500,
            ..band
        };
        let q = measure_line(&mag, quiet, &CombConfig::default());
        assert_eq!(q.magnitude, 0.0);
        assert!(q.limit > 0.0);
    }

    #[test]
    fn smeared_line_widens_the_band() {
        // A line whose frequency drifts by 40 bins over the record, as under a speed drift:
        // the band must grow to take in the whole smear, and the energy gives its amplitude.
        let (n, fs) = (8192, 8192.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let noise = Normal::new(0.0, 0.05).unwrap();
        let z: Vec<f64> = (0..n)
            .map(|k| {
                let t = k as f64 / fs;
                let phase = 2.0 * std::f64::consts::PI * (980.0 * t + 20.0 * t * t);
                phase.sin() + noise.sample(&mut rng)
            })
            .collect();
        let mag = SpectrumAnalyzer::new(n, fs).analyze(&z, n / 2).magnitude;
        let floor_power = mag[2000..3000].iter().map(|m| m * m).sum::<f64>() / 1000.0;
        let band = Band {
            centre: 1000,
            min_half_width: 2,
            max_half_width: 40,
            floor_power,
        };
        let m = measure_line(&mag, band, &CombConfig::default());
        assert!(m.half_width >= 10, "{m:?}");
        assert!((m.magnitude - 1.0).abs() < 0.1, "{m:?}");
        // The same line held to the minimum band loses most of its energy.
        let narrow = measure_line(
            &mag,
            Band {
                max_half_width: 2,
                ..band
            },
            &CombConfig::default(),
        );
        assert!(narrow.magnitude < 0.8, "{narrow:?}");
    }

    #[test]
    fn design_drops_lines_shared_within_the_resolution() {
        let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let t = Templates::new(&g, &ModelConfig::default()).unwrap();
        let regions = [Region {
            harmonic: 1,
            lo_order: 0.0,
            hi_order: 1000.0,
        }];
        let fine = design(&t, &CombConfig::default(), 0.001, &regions);
        let coarse = design(&t, &CombConfig::default(), 0.03, &regions);
        // Sun line 101 + 25/7 and planet line 99 + 2·25/9 are 0.016 orders apart: kept when
        // resolved, dropped from both combs when not.
        let has = |c: &Comb, o: f64| c.lines.iter().any(|l| (l.order - o).abs() < 1e-3);
        let (sun, planet) = (101.0 + 25.0 / 7.0, 99.0 + 50.0 / 9.0);
        assert!(has(&fine[1], sun) && has(&fine[2], planet));
        assert!(!has(&coarse[1], sun) && !has(&coarse[2], planet));
        assert!(coarse[1].dropped > 0);
        // What is dropped from the exclusive comb is kept as shared, naming its sharers.
        let shared_sun = coarse[1]
            .shared
            .iter()
            .find(|l| (l.order - sun).abs() < 1e-3);
        assert_eq!(
            shared_sun.map(|l| l.shared_with),
            Some(1 << Fault::Planet.index())
        );
        assert!(fine[1].lines.iter().all(|l| l.shared_with == 0));
        for comb in &fine {
            assert!(comb.lines.iter().all(|l| l.max_half_width_orders > 0.0));
        }
    }

    #[test]
    fn validate_bounds_every_field() {
        CombConfig::default().validate().unwrap();
        let max = CombConfig {
            min_half_width_bins: MAX_MIN_HALF_WIDTH_BINS,
            ..CombConfig::default()
        };
        max.validate().unwrap();
        let bad = [
            CombConfig {
                min_half_width_bins: 0,
                ..CombConfig::default()
            },
            CombConfig {
                min_half_width_bins: 20_000,
                ..CombConfig::default()
            },
            CombConfig {
                min_half_width_bins: u32::MAX,
                ..CombConfig::default()
            },
            CombConfig {
                max_half_width_orders: f64::INFINITY,
                ..CombConfig::default()
            },
            CombConfig {
                floor_gate: f64::INFINITY,
                ..CombConfig::default()
            },
            CombConfig {
                resolution_bins: f64::INFINITY,
                ..CombConfig::default()
            },
            CombConfig {
                kurtosis_rise: f64::NAN,
                ..CombConfig::default()
            },
        ];
        for c in bad {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("comb."), "{e}");
        }
        let e = CombConfig {
            min_half_width_bins: 20_000,
            ..CombConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("comb.min_half_width_bins"), "{e}");
    }

    #[test]
    fn a_band_beyond_the_spectrum_does_not_panic() {
        let mag = vec![1.0; 100];
        let config = CombConfig::default();
        for (centre, min, max) in [(40_000, 40_000, 40_000), (99, 500, 10), (0, 2, 2)] {
            let band = Band {
                centre,
                min_half_width: min,
                max_half_width: max,
                floor_power: 1.0,
            };
            let m = measure_line(&mag, band, &config);
            assert!(m.limit.is_finite(), "{m:?}");
        }
        let band = Band {
            centre: 3,
            min_half_width: 2,
            max_half_width: 2,
            floor_power: 1.0,
        };
        assert_eq!(measure_line(&[], band, &config).magnitude, 0.0);
    }
}
