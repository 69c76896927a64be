//! The analytical model of the ring-mounted sensor signal (paper eqs 1-5) and the line templates
//! it predicts for the healthy gear set and for each fault hypothesis.
//!
//! The signal is `z(t) = Σᵢ wᵢ(t)·[x′ᵢ(t) + y′ᵢ(t)]`, with the transfer-path window
//! `wᵢ(t) = w(ωc·t − ψᵢ)` periodic in the carrier angle (method.md's convention). Expanding the
//! window in its Fourier series `Σₙ cₙ e^{inφ}` and each mesh modulation `(1 + a(θ))·e^{i b(θ)}` in
//! its own series `Σ_q d_q e^{iqθ}` turns the sum into discrete lines at
//! `f = (j·Na + n)·fc + q·f_char`, whose complex amplitudes are the phase sums over the actual
//! planet angles. Nothing here hard-codes the line rules of method.md; tests check them.
//!
//! Frequencies are carried in carrier orders (multiples of fc). Every line order is a rational
//! number with denominator `Ns·Np`, so lines are keyed by the exact integer `order·Ns·Np` and
//! contributions landing on the same line add up coherently.

use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::f64::consts::PI;
use std::hash::{BuildHasherDefault, Hasher};
use std::sync::Mutex;

use crate::error::{Error, Result};
use crate::method::geometry::{Fault, Gearbox, GearboxSpec};

/// Shape of the transfer-path window, a bump centred on the sensor. Written as a name
/// (`shape = "hann"`, `shape = "tukey"`) or as a table (`shape = { shape = "tukey", taper =
/// 0.2 }`, the form saved baselines store).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "lowercase", tag = "shape")]
pub enum WindowShape {
    Hann,
    /// Flat top with cosine tapers; `taper` is the tapered fraction of the width (0..=1),
    /// default [`DEFAULT_TUKEY_TAPER`].
    Tukey {
        taper: f64,
    },
}

/// The taper of a `tukey` window given without one.
pub const DEFAULT_TUKEY_TAPER: f64 = 0.5;

/// The window shapes, as a message names them.
const WINDOW_SHAPES: &str = "`hann` or `tukey` (shape = \"hann\", or shape = { shape = \"tukey\", \
                             taper = 0.5 })";

impl WindowShape {
    fn named(name: &str, taper: Option<f64>) -> std::result::Result<Self, String> {
        match (name, taper) {
            ("hann", None) => Ok(WindowShape::Hann),
            ("hann", Some(_)) => Err("a `hann` window takes no taper".into()),
            ("tukey", taper) => Ok(WindowShape::Tukey {
                taper: taper.unwrap_or(DEFAULT_TUKEY_TAPER),
            }),
            (other, _) => Err(format!(
                "unknown window shape `{other}`: expected {WINDOW_SHAPES}"
            )),
        }
    }
}

impl<'de> Deserialize<'de> for WindowShape {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::{self, MapAccess, Visitor};
        struct Shape;
        impl<'de> Visitor<'de> for Shape {
            type Value = WindowShape;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "a window shape, {WINDOW_SHAPES}")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> std::result::Result<WindowShape, E> {
                WindowShape::named(v, None).map_err(E::custom)
            }
            fn visit_map<A: MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<WindowShape, A::Error> {
                let (mut name, mut taper): (Option<String>, Option<f64>) = (None, None);
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "shape" => name = Some(map.next_value()?),
                        "taper" => taper = Some(map.next_value()?),
                        other => return Err(de::Error::unknown_field(other, &["shape", "taper"])),
                    }
                }
                let name = name.ok_or_else(|| {
                    de::Error::custom(format!("missing field `shape`: expected {WINDOW_SHAPES}"))
                })?;
                WindowShape::named(&name, taper).map_err(de::Error::custom)
            }
        }
        d.deserialize_any(Shape)
    }
}

/// The transfer-path window `w(φ)` over one carrier revolution. A field left out takes the
/// default's value (a 90° Hann bump, floor 0).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Window {
    pub shape: WindowShape,
    /// Full width of the bump in degrees of carrier angle (at most 360).
    pub width_deg: f64,
    /// Share of the planet's vibration that reaches the sensor wherever the planet is
    /// (0 = fully windowed path, as in the paper).
    #[serde(default)]
    pub floor: f64,
}

impl Default for Window {
    fn default() -> Self {
        Window {
            shape: WindowShape::Hann,
            width_deg: 90.0,
            floor: 0.0,
        }
    }
}

impl Window {
    fn validate(&self) -> Result<()> {
        if !(self.width_deg > 0.0 && self.width_deg <= 360.0) {
            return Err(Error::parameter(
                "window.width_deg",
                format!("{} is not in (0, 360]", self.width_deg),
            ));
        }
        if !(0.0..1.0).contains(&self.floor) {
            return Err(Error::parameter(
                "window.floor",
                format!("{} is not in [0, 1)", self.floor),
            ));
        }
        if let WindowShape::Tukey { taper } = self.shape {
            if !(0.0..=1.0).contains(&taper) {
                return Err(Error::parameter(
                    "window.taper",
                    format!("{taper} is not in [0, 1]"),
                ));
            }
        }
        Ok(())
    }

    /// Window value at carrier angle `phi` (radians; periodic), peak 1 at 0.
    pub fn value(&self, phi: f64) -> f64 {
        let x = (phi + PI).rem_euclid(2.0 * PI) - PI;
        let half = self.width_deg.to_radians() / 2.0;
        let bump = if x.abs() >= half {
            0.0
        } else {
            match self.shape {
                WindowShape::Hann => 0.5 * (1.0 + (PI * x / half).cos()),
                WindowShape::Tukey { taper } => {
                    let flat = half * (1.0 - taper);
                    if x.abs() <= flat {
                        1.0
                    } else {
                        0.5 * (1.0 + (PI * (x.abs() - flat) / (half - flat)).cos())
                    }
                }
            }
        };
        self.floor + (1.0 - self.floor) * bump
    }

    /// Fourier coefficients `cₙ = (1/2π)∫ w(φ)·e^{−inφ} dφ` for n in `-n_max..=n_max`, index
    /// `n + n_max`, in closed form. The window is even, so they are real.
    pub fn fourier_series(&self, n_max: usize) -> Vec<Complex64> {
        let half = self.width_deg.to_radians() / 2.0;
        let taper = match self.shape {
            WindowShape::Hann => 1.0,
            WindowShape::Tukey { taper } => taper,
        };
        (-(n_max as i64)..=n_max as i64)
            .map(|n| {
                let floor = if n == 0 { self.floor } else { 0.0 };
                let bump = bump_coefficient(half, taper, n.unsigned_abs() as f64);
                Complex64::new(floor + (1.0 - self.floor) * bump, 0.0)
            })
            .collect()
    }
}

/// `∫₀ᵗ cos(u·y + phase) dy`, written with sinc so that u → 0 needs no special case.
fn cos_integral(u: f64, phase: f64, t: f64) -> f64 {
    let sinc = |x: f64| if x == 0.0 { 1.0 } else { x.sin() / x };
    let half_angle = u * t / 2.0;
    t * (phase.cos() * sinc(u * t) - phase.sin() * half_angle.sin() * sinc(half_angle))
}

/// Fourier coefficient `(1/2π)∫ b(x)·cos(n·x) dx` of the bump `b` of [`Window::value`]: 1 on
/// `|x| ≤ F = half·(1 − taper)`, a cosine taper `½(1 + cos(β(|x| − F)))` with `β = π/T` on the
/// `T = half − F` beyond, 0 outside (Hann: taper 1). By symmetry it is `(1/π)∫₀^half`; on the
/// taper `y = x − F` and `cos(βy)·cos(n(y + F))` splits into the cosines of `(β ± n)y ± nF`.
fn bump_coefficient(half: f64, taper: f64, n: f64) -> f64 {
    let flat = half * (1.0 - taper);
    let t = half - flat;
    let mut sum = cos_integral(n, 0.0, flat);
    if t > 0.0 {
        let beta = PI / t;
        sum += 0.5 * cos_integral(n, n * flat, t)
            + 0.25 * cos_integral(beta + n, n * flat, t)
            + 0.25 * cos_integral(beta - n, -n * flat, t);
    }
    sum / PI
}

/// Fourier coefficients `c_k = (1/M)·Σ f(2πm/M)·e^{-ik·2πm/M}` of a 2π-periodic function, for k
/// in `-k_max..=k_max` (index `k + k_max`), from `m` samples.
fn fourier_coefficients(m: usize, k_max: usize, f: impl Fn(f64) -> Complex64) -> Vec<Complex64> {
    let samples: Vec<Complex64> = (0..m).map(|i| f(2.0 * PI * i as f64 / m as f64)).collect();
    (-(k_max as i64)..=k_max as i64)
        .map(|k| {
            samples
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    v * Complex64::from_polar(1.0, -(k as f64) * 2.0 * PI * i as f64 / m as f64)
                })
                .sum::<Complex64>()
                / m as f64
        })
        .collect()
}

/// Parameters of the analytical model. Defaults are documented per field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ModelConfig {
    /// Transfer-path window; default a 90° Hann bump.
    pub window: Window,
    /// Mesh harmonics j evaluated (eq 2's J); default 1, 2, 3.
    pub mesh_harmonics: Vec<u32>,
    /// Fault modulation harmonics L of eq 5; default 6 (a local fault is a short pulse, rich in harmonics).
    pub fault_harmonics: u32,
    /// Amplitude modulation depth A_jl of eq 5 used for templates; default 0.5.
    pub fault_amplitude: f64,
    /// Phase modulation depth B_jl (radians) of eq 5 used for templates; default 0.
    pub fault_phase: f64,
    /// Phase γ between the sun-planet and ring-planet meshes (radians); default 0.
    pub sun_ring_phase: f64,
    /// Sun-mesh to ring-mesh amplitude ratio Y_j/X_j; default 1.
    pub sun_mesh_gain: f64,
    /// Lines below this fraction of the template's largest line are dropped; default 0.02.
    pub prune: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            window: Window::default(),
            mesh_harmonics: vec![1, 2, 3],
            fault_harmonics: 6,
            fault_amplitude: 0.5,
            fault_phase: 0.0,
            sun_ring_phase: 0.0,
            sun_mesh_gain: 1.0,
            prune: 0.02,
        }
    }
}

/// The highest mesh harmonic a model or a harmonic choice may use: with
/// [`crate::method::geometry::MAX_TEETH`], its products with tooth counts fit in u32.
pub const MAX_HARMONIC: u32 = 1000;

impl ModelConfig {
    pub fn validate(&self) -> Result<()> {
        self.window.validate()?;
        if self.mesh_harmonics.is_empty() || self.mesh_harmonics.contains(&0) {
            return Err(Error::parameter(
                "mesh_harmonics",
                "need at least one harmonic, each ≥ 1",
            ));
        }
        if let Some(j) = self.mesh_harmonics.iter().find(|&&j| j > MAX_HARMONIC) {
            return Err(Error::parameter(
                "mesh_harmonics",
                format!("harmonic {j}: at most {MAX_HARMONIC} is supported"),
            ));
        }
        if self.fault_harmonics == 0 || self.fault_harmonics > 64 {
            return Err(Error::parameter("fault_harmonics", "must be in 1..=64"));
        }
        if !(self.prune > 0.0 && self.prune < 1.0) {
            return Err(Error::parameter("prune", "must be in (0, 1)"));
        }
        for (name, v) in [
            ("fault_amplitude", self.fault_amplitude),
            ("fault_phase", self.fault_phase),
            ("sun_ring_phase", self.sun_ring_phase),
            ("sun_mesh_gain", self.sun_mesh_gain),
        ] {
            if !v.is_finite() {
                return Err(Error::parameter(name, "must be finite"));
            }
        }
        // A depth (eq 5's A_jl ≥ 0): a negative one flips the sign of every modulation
        // harmonic, which is no shift of the fault in time, and changes the templates' pattern.
        if self.fault_amplitude < 0.0 {
            return Err(Error::parameter(
                "fault_amplitude",
                format!(
                    "{:?} is negative: the amplitude modulation depth A of eq 5 is ≥ 0",
                    self.fault_amplitude
                ),
            ));
        }
        // Lines go as products of these; far larger ratios overflow in the line powers.
        for (name, v) in [
            ("fault_amplitude", self.fault_amplitude),
            ("sun_mesh_gain", self.sun_mesh_gain),
        ] {
            if v.abs() > 1e6 {
                return Err(Error::parameter(name, format!("{v:?} is beyond ±1e6")));
            }
        }
        Ok(())
    }
}

/// What the model is asked to predict.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hypothesis {
    Healthy,
    Fault(Fault),
}

/// The state of one gear set to evaluate: per-planet mesh gains and phases (manufacturing
/// scatter), and an optional fault with its modulation. `Condition::ideal` is the model's
/// template; the synthesizer draws scattered ones.
#[derive(Clone, Debug, PartialEq)]
pub struct Condition {
    /// Ring-mesh amplitude X_ij per planet i and harmonic index j (outer: planet).
    pub ring_gain: Vec<Vec<f64>>,
    /// Sun-mesh amplitude Y_ij.
    pub sun_gain: Vec<Vec<f64>>,
    /// θ_j per harmonic index.
    pub ring_phase: Vec<f64>,
    /// δ_j per harmonic index.
    pub sun_phase: Vec<f64>,
    /// γ.
    pub sun_ring_phase: f64,
    pub fault: Option<FaultModulation>,
}

/// A local fault's amplitude and phase modulation (eq 5), the same for every mesh harmonic.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultModulation {
    pub fault: Fault,
    /// A_l for l = 1..=L.
    pub amplitude: Vec<f64>,
    /// B_l for l = 1..=L.
    pub phase: Vec<f64>,
    /// The faulty planet, for a planet fault (index into the planet angles).
    pub planet: usize,
}

impl FaultModulation {
    pub fn uniform(fault: Fault, harmonics: u32, amplitude: f64, phase: f64) -> Self {
        FaultModulation {
            fault,
            amplitude: vec![amplitude; harmonics as usize],
            phase: vec![phase; harmonics as usize],
            planet: 0,
        }
    }

    /// `(1 + a(θ))·e^{i b(θ)}` at characteristic angle θ.
    pub fn value(&self, theta: f64) -> Complex64 {
        let (mut a, mut b) = (1.0, 0.0);
        for (l, (&al, &bl)) in self.amplitude.iter().zip(&self.phase).enumerate() {
            let c = ((l + 1) as f64 * theta).cos();
            a += al * c;
            b += bl * c;
        }
        Complex64::from_polar(a, b)
    }

    /// Fourier coefficients d_q for q in `-q_max..=q_max`, index `q + q_max`. Templates ask
    /// for the same modulation once per hypothesis and mesh, so the last one is kept.
    fn fourier_series(&self, q_max: usize) -> Vec<Complex64> {
        type Key = (Vec<f64>, Vec<f64>, usize);
        thread_local! {
            static LAST: std::cell::RefCell<Option<(Key, Vec<Complex64>)>> =
                const { std::cell::RefCell::new(None) };
        }
        LAST.with(|last| {
            let mut last = last.borrow_mut();
            if let Some(((a, b, q), d)) = &*last {
                if *a == self.amplitude && *b == self.phase && *q == q_max {
                    return d.clone();
                }
            }
            let d = fourier_coefficients(512, q_max, |theta| self.value(theta));
            *last = Some((
                (self.amplitude.clone(), self.phase.clone(), q_max),
                d.clone(),
            ));
            d
        })
    }
}

impl Condition {
    /// Equal load sharing, zero phases: the model's template condition.
    pub fn ideal(gearbox: &Gearbox, config: &ModelConfig, hypothesis: Hypothesis) -> Self {
        let p = gearbox.planets();
        let nj = config.mesh_harmonics.len();
        Condition {
            ring_gain: vec![vec![1.0; nj]; p],
            sun_gain: vec![vec![config.sun_mesh_gain; nj]; p],
            ring_phase: vec![0.0; nj],
            sun_phase: vec![0.0; nj],
            sun_ring_phase: config.sun_ring_phase,
            fault: match hypothesis {
                Hypothesis::Healthy => None,
                Hypothesis::Fault(f) => Some(FaultModulation::uniform(
                    f,
                    config.fault_harmonics,
                    config.fault_amplitude,
                    config.fault_phase,
                )),
            },
        }
    }
}

/// One predicted spectral line.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Line {
    /// Frequency in carrier orders (Hz = order·fc).
    pub order: f64,
    /// Exact key `order·denominator`.
    #[serde(skip)]
    pub key: i64,
    /// Predicted complex amplitude of the real sinusoid (|amplitude| is its peak value).
    #[serde(skip)]
    pub amplitude: Complex64,
    /// Mesh harmonic j that produced most of it.
    pub harmonic: u32,
}

impl Line {
    pub fn magnitude(&self) -> f64 {
        self.amplitude.norm()
    }
}

/// The lines of one hypothesis, sorted by order.
#[derive(Clone, Debug, PartialEq)]
pub struct Template {
    pub hypothesis: Hypothesis,
    pub lines: Vec<Line>,
}

impl Template {
    pub fn max_magnitude(&self) -> f64 {
        self.lines.iter().map(Line::magnitude).fold(0.0, f64::max)
    }
}

/// Denominator of every line order: orders are integers plus multiples of Na/Ns or Na/Np.
pub fn order_denominator(gearbox: &Gearbox) -> i64 {
    gearbox.sun_teeth() as i64 * gearbox.planet_teeth() as i64
}

/// Hashes line keys with one multiply: they are plain integers, and std's SipHash costs
/// more than the arithmetic of each contribution.
#[derive(Default)]
struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }

    fn write_u64(&mut self, k: u64) {
        self.0 = (self.0 ^ k).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }

    fn write_i64(&mut self, k: i64) {
        self.write_u64(k as u64);
    }

    fn finish(&self) -> u64 {
        self.0 ^ (self.0 >> 29)
    }
}

/// Evaluates eqs 1-5 for one condition and returns every line above `config.prune` of the
/// largest one.
pub fn evaluate(gearbox: &Gearbox, config: &ModelConfig, condition: &Condition) -> Template {
    let na = gearbox.ring_teeth() as i64;
    let den = order_denominator(gearbox);
    let psi = gearbox.planet_angles();
    // Window terms decay fast; 64 carrier orders either side is far below any pruning level.
    let n_max = 64usize;
    let c = config.window.fourier_series(n_max);
    let c_peak = c.iter().map(|v| v.norm()).fold(0.0, f64::max);

    let (fault, q_max, d, char_key) = match &condition.fault {
        None => (None, 0usize, vec![Complex64::new(1.0, 0.0)], 0i64),
        Some(m) => {
            // Phase modulation spreads beyond L; take generous extra terms.
            let q_max = m.amplitude.len() * 2 + 4;
            let char_key = match m.fault {
                Fault::Ring => den,
                Fault::Sun => na * den / gearbox.sun_teeth() as i64,
                Fault::Planet => na * den / gearbox.planet_teeth() as i64,
            };
            (Some(m), q_max, m.fourier_series(q_max), char_key)
        }
    };

    let mut lines: HashMap<i64, (Complex64, u32, f64), BuildHasherDefault<KeyHasher>> =
        HashMap::default();
    let mut add = |key: i64, amp: Complex64, j: u32| {
        let e = lines
            .entry(key)
            .or_insert((Complex64::new(0.0, 0.0), j, 0.0));
        e.0 += amp;
        // Attribute the line to the harmonic that contributes most.
        let norm = amp.norm();
        if norm > e.2 {
            e.1 = j;
            e.2 = norm;
        }
    };

    // Window terms cₙ e^{−inψᵢ} per planet, without the negligible ones.
    let window_terms: Vec<Vec<(i64, Complex64)>> = psi
        .iter()
        .map(|&psi_i| {
            c.iter()
                .enumerate()
                .filter(|(_, cn)| cn.norm() >= 1e-9 * c_peak)
                .map(|(ni, cn)| {
                    let n = ni as i64 - n_max as i64;
                    (n, cn * Complex64::from_polar(1.0, -(n as f64) * psi_i))
                })
                .collect()
        })
        .collect();

    for (ji, &j) in config.mesh_harmonics.iter().enumerate() {
        let jf = j as f64;
        for (i, &psi_i) in psi.iter().enumerate() {
            // Eq 2: ring-planet mesh, delayed by ψᵢ/ωc → phase −j·Na·ψᵢ + θ_j.
            let x_phase = -jf * na as f64 * psi_i + condition.ring_phase[ji];
            let x = Complex64::from_polar(condition.ring_gain[i][ji], x_phase);
            // Eq 3: sun-planet mesh, advanced by ψᵢ/(ωs−ωc) → phase +j·Ns·ψᵢ + jγ + δ_j.
            let y_phase = jf * gearbox.sun_teeth() as f64 * psi_i
                + jf * condition.sun_ring_phase
                + condition.sun_phase[ji];
            let y = Complex64::from_polar(condition.sun_gain[i][ji], y_phase);

            // Eq 4: which mesh carries the modulation, and the modulation's angular shift.
            // Ring: a(t − ψᵢ/ωc) → shift −ψᵢ on x. Sun: a(t + ψᵢ/(ωs−ωc)) → +ψᵢ on y.
            // Planet: only planet `m.planet`; the damaged tooth meets the sun half a planet
            // revolution after the ring, so the shift on y is π.
            let (x_shift, y_shift) = match fault {
                None => (None, None),
                Some(m) => match m.fault {
                    Fault::Ring => (Some(-psi_i), None),
                    Fault::Sun => (None, Some(psi_i)),
                    Fault::Planet if i == m.planet => (Some(0.0), Some(PI)),
                    Fault::Planet => (None, None),
                },
            };

            for (mesh_amp, shift) in [(x, x_shift), (y, y_shift)] {
                // A silent mesh (`evaluate_incoherent` runs each mesh alone) adds only zeros.
                if mesh_amp == Complex64::new(0.0, 0.0) {
                    continue;
                }
                let terms: Vec<(i64, Complex64)> = match shift {
                    None => vec![(0, Complex64::new(1.0, 0.0))],
                    Some(s) => (-(q_max as i64)..=q_max as i64)
                        .map(|q| {
                            let dq = d[(q + q_max as i64) as usize];
                            (q, dq * Complex64::from_polar(1.0, q as f64 * s))
                        })
                        .collect(),
                };
                for (q, dq) in terms {
                    if dq.norm() < 1e-12 {
                        continue;
                    }
                    for &(n, w) in &window_terms[i] {
                        // Window term cₙ e^{in(ωc t − ψᵢ)}.
                        let key = (j as i64 * na + n) * den + q * char_key;
                        if key <= 0 {
                            continue;
                        }
                        add(key, mesh_amp * dq * w, j);
                    }
                }
            }
        }
    }

    let peak = lines.values().map(|v| v.0.norm()).fold(0.0, f64::max);
    let mut lines: Vec<_> = lines.into_iter().collect();
    lines.sort_unstable_by_key(|&(key, _)| key);
    let lines = lines
        .into_iter()
        .filter(|(_, (amp, _, _))| amp.norm() > config.prune * peak)
        .map(|(key, (amplitude, harmonic, _))| Line {
            order: key as f64 / den as f64,
            key,
            amplitude,
            harmonic,
        })
        .collect();
    let hypothesis = match &condition.fault {
        None => Hypothesis::Healthy,
        Some(m) => Hypothesis::Fault(m.fault),
    };
    Template { hypothesis, lines }
}

/// Like [`evaluate`], but with the ring-mesh and sun-mesh paths added in power rather than
/// in phase. Their relative phase (γ, θ_j, δ_j) is unknown in a real gear set, and a coherent
/// sum with an arbitrary choice cancels lines by accident (with all phases 0, a planet fault's
/// odd harmonics vanish). The power sum is the mean over that phase; planet phase sums within
/// each mesh stay coherent, so the line rules are unchanged.
pub fn evaluate_incoherent(
    gearbox: &Gearbox,
    config: &ModelConfig,
    condition: &Condition,
) -> Template {
    let unpruned = ModelConfig {
        prune: 1e-12,
        ..config.clone()
    };
    let zero = |gains: &[Vec<f64>]| -> Vec<Vec<f64>> {
        gains.iter().map(|row| vec![0.0; row.len()]).collect()
    };
    let ring_only = Condition {
        sun_gain: zero(&condition.sun_gain),
        ..condition.clone()
    };
    let sun_only = Condition {
        ring_gain: zero(&condition.ring_gain),
        ..condition.clone()
    };
    let mut power: BTreeMap<i64, (f64, u32)> = BTreeMap::new();
    for part in [ring_only, sun_only] {
        for l in evaluate(gearbox, &unpruned, &part).lines {
            let e = power.entry(l.key).or_insert((0.0, l.harmonic));
            e.0 += l.magnitude().powi(2);
        }
    }
    let peak = power.values().map(|v| v.0).fold(0.0, f64::max).sqrt();
    let den = order_denominator(gearbox);
    let lines = power
        .into_iter()
        .map(|(key, (p, harmonic))| Line {
            order: key as f64 / den as f64,
            key,
            amplitude: Complex64::new(p.sqrt(), 0.0),
            harmonic,
        })
        .filter(|l| l.magnitude() > config.prune * peak)
        .collect();
    let hypothesis = match &condition.fault {
        None => Hypothesis::Healthy,
        Some(m) => Hypothesis::Fault(m.fault),
    };
    Template { hypothesis, lines }
}

/// The healthy template, each fault hypothesis's template, and each hypothesis's comb
/// candidates: the lines where its prediction differs from the healthy one.
#[derive(Clone, Debug, PartialEq)]
pub struct Templates {
    pub healthy: Template,
    /// Indexed by `Fault::index()`.
    pub faults: [Template; 3],
    /// Lines of `faults[f]` whose predicted magnitude differs from the healthy prediction by
    /// more than `prune` of the template's largest line.
    pub candidates: [Vec<Line>; 3],
    /// Orders where each fault may put energy at all: the lines that differ from healthy in a
    /// deeper evaluation (twice the fault harmonics, a tenth of the pruning level). Real faults
    /// are richer than the template, so other hypotheses' combs keep clear of these.
    pub reach: [Vec<f64>; 3],
    pub denominator: i64,
}

/// Lines of `template` whose magnitude differs from the healthy one by more than `limit`.
fn differing(template: &Template, healthy: &BTreeMap<i64, Complex64>, limit: f64) -> Vec<Line> {
    template
        .lines
        .iter()
        .filter(|l| {
            let h = healthy.get(&l.key).map_or(0.0, |a| a.norm());
            (l.magnitude() - h).abs() > limit
        })
        .copied()
        .collect()
}

/// Template sets kept for reuse, most recent first: a run asks for the same gear set and
/// settings in its plan, its harmonic choice, each replan and each saved baseline.
const CACHED_TEMPLATES: usize = 16;

type TemplateCache = Vec<(GearboxSpec, ModelConfig, Templates)>;

impl Templates {
    /// The templates of a gear set under `config`, from a small process-wide cache when they
    /// were computed before (see [`Templates::compute`]).
    pub fn new(gearbox: &Gearbox, config: &ModelConfig) -> Result<Self> {
        static CACHE: Mutex<TemplateCache> = Mutex::new(Vec::new());
        config.validate()?;
        let spec = gearbox.spec();
        {
            let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(i) = cache.iter().position(|(s, c, _)| s == spec && c == config) {
                let hit = cache.remove(i);
                let templates = hit.2.clone();
                cache.insert(0, hit);
                return Ok(templates);
            }
        }
        // Computed outside the lock, so that threads planning other gear sets do not wait.
        let templates = Self::compute(gearbox, config)?;
        let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
        if !cache.iter().any(|(s, c, _)| s == spec && c == config) {
            cache.insert(0, (spec.clone(), config.clone(), templates.clone()));
            cache.truncate(CACHED_TEMPLATES);
        }
        Ok(templates)
    }

    /// Evaluates the templates (eqs 1-5 for the healthy set and each fault, twice: at the
    /// model's settings and at the deeper ones of `reach`), bypassing the cache.
    pub fn compute(gearbox: &Gearbox, config: &ModelConfig) -> Result<Self> {
        config.validate()?;
        let predict = |config: &ModelConfig| {
            let healthy = evaluate_incoherent(
                gearbox,
                config,
                &Condition::ideal(gearbox, config, Hypothesis::Healthy),
            );
            let faults = Fault::ALL.map(|f| {
                evaluate_incoherent(
                    gearbox,
                    config,
                    &Condition::ideal(gearbox, config, Hypothesis::Fault(f)),
                )
            });
            let healthy_by_key: BTreeMap<i64, Complex64> =
                healthy.lines.iter().map(|l| (l.key, l.amplitude)).collect();
            let differ = faults
                .each_ref()
                .map(|t| differing(t, &healthy_by_key, config.prune * t.max_magnitude()));
            (healthy, faults, differ)
        };
        let (healthy, faults, candidates) = predict(config);
        let deep = ModelConfig {
            fault_harmonics: (config.fault_harmonics * 2).min(64),
            prune: config.prune / 10.0,
            ..config.clone()
        };
        let (_, _, deep_differ) = predict(&deep);
        let reach = deep_differ.map(|lines| lines.iter().map(|l| l.order).collect());
        Ok(Templates {
            healthy,
            faults,
            candidates,
            reach,
            denominator: order_denominator(gearbox),
        })
    }

    pub fn fault(&self, fault: Fault) -> &Template {
        &self.faults[fault.index()]
    }

    pub fn candidates(&self, fault: Fault) -> &[Line] {
        &self.candidates[fault.index()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::geometry::GearboxSpec;

    fn templates(spec: GearboxSpec) -> (Gearbox, Templates) {
        let g = Gearbox::new(spec).unwrap();
        let t = Templates::new(&g, &ModelConfig::default()).unwrap();
        (g, t)
    }

    fn residue(k: i64, p: i64) -> i64 {
        k.rem_euclid(p)
    }

    /// Splits an order into k + l·ρ with ρ = Na/N (the fault's characteristic order), |l| ≤ l_max,
    /// k integer. Returns every (k, l) that fits.
    fn decompose(key: i64, den: i64, char_key: i64, l_max: i64) -> Vec<(i64, i64)> {
        (-l_max..=l_max)
            .filter_map(|l| {
                let rest = key - l * char_key;
                (rest % den == 0).then_some((rest / den, l))
            })
            .collect()
    }

    /// The largest gear set and harmonic allowed build their templates (the model's integer
    /// products of tooth counts and harmonics do not overflow); one harmonic more is refused.
    #[test]
    fn the_largest_allowed_set_and_harmonic_build() {
        use crate::method::geometry::MAX_TEETH;
        let g = Gearbox::new(GearboxSpec::new(MAX_TEETH, 2_000, 3_999, 4)).unwrap();
        let config = ModelConfig {
            mesh_harmonics: vec![1, MAX_HARMONIC],
            ..ModelConfig::default()
        };
        let t = Templates::new(&g, &config).unwrap();
        let top = t.healthy.lines.iter().map(|l| l.order).fold(0.0, f64::max);
        assert!(top >= (MAX_HARMONIC * MAX_TEETH) as f64, "{top}");
        let over = ModelConfig {
            mesh_harmonics: vec![MAX_HARMONIC + 1],
            ..ModelConfig::default()
        };
        let e = over.validate().unwrap_err().to_string();
        assert!(e.contains("harmonic 1001: at most 1000"), "{e}");
        let huge = ModelConfig {
            fault_amplitude: 1e300,
            ..ModelConfig::default()
        };
        let e = huge.validate().unwrap_err().to_string();
        assert!(e.contains("fault_amplitude"), "{e}");
    }

    #[test]
    fn window_series_reconstructs_the_window() {
        let w = Window::default();
        let c = w.fourier_series(64);
        for phi in [0.0, 0.3, 1.0, 2.5, -1.0] {
            let v: Complex64 = c
                .iter()
                .enumerate()
                .map(|(i, cn)| cn * Complex64::from_polar(1.0, (i as f64 - 64.0) * phi))
                .sum();
            assert!((v.re - w.value(phi)).abs() < 1e-3, "phi {phi}");
            assert!(v.im.abs() < 1e-9);
        }
        // Hann bump of width W has mean W/(2·2π).
        assert!((c[64].re - 90.0 / 720.0).abs() < 1e-6);
    }

    /// The quadrature the closed form replaced, at 4096 points, and a fine one at 2^16 whose
    /// aliasing error (coefficients fall as n⁻³ for a tapered bump) is below 1e-13.
    fn quadrature(w: &Window, points: usize, n_max: usize) -> Vec<Complex64> {
        fourier_coefficients(points, n_max, |phi| w.value(phi).into())
    }

    #[test]
    fn window_series_in_closed_form_matches_the_quadrature() {
        let windows = [
            Window::default(),
            Window {
                width_deg: 73.0,
                floor: 0.3,
                ..Window::default()
            },
            Window {
                shape: WindowShape::Tukey { taper: 0.5 },
                width_deg: 120.0,
                floor: 0.0,
            },
            Window {
                shape: WindowShape::Tukey { taper: 0.2 },
                width_deg: 360.0,
                floor: 0.1,
            },
            Window {
                shape: WindowShape::Hann,
                width_deg: 360.0,
                floor: 0.0,
            },
        ];
        for w in windows {
            let exact = w.fourier_series(32);
            let fine = quadrature(&w, 1 << 16, 32);
            let old = quadrature(&w, 4096, 32);
            for (n, ((e, f), o)) in exact.iter().zip(&fine).zip(&old).enumerate() {
                assert_eq!(e.im, 0.0);
                assert!((e - f).norm() < 1e-12, "{w:?} n {n}: {e} vs {f}");
                assert!((e - o).norm() < 1e-9, "{w:?} n {n}: {e} vs {o}");
            }
        }
    }

    #[test]
    fn window_series_of_a_rectangle_is_a_sinc() {
        // Taper 0: a rectangle of half-width h, c_n = sin(n·h)/(π·n), c_0 = h/π.
        let w = Window {
            shape: WindowShape::Tukey { taper: 0.0 },
            width_deg: 100.0,
            floor: 0.0,
        };
        let h = 50f64.to_radians();
        let c = w.fourier_series(20);
        for (i, cn) in c.iter().enumerate() {
            let n = i as f64 - 20.0;
            let want = if n == 0.0 {
                h / PI
            } else {
                (n * h).sin() / (PI * n)
            };
            assert!((cn.re - want).abs() < 1e-15, "n {n}: {} vs {want}", cn.re);
        }
    }

    #[test]
    fn cached_templates_are_the_computed_ones() {
        let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let other = Gearbox::new(GearboxSpec::new(84, 21, 31, 3)).unwrap();
        let wide = ModelConfig {
            window: Window {
                width_deg: 120.0,
                ..Window::default()
            },
            ..ModelConfig::default()
        };
        for (gearbox, config) in [
            (&g, ModelConfig::default()),
            (&g, wide.clone()),
            (&other, ModelConfig::default()),
        ] {
            let fresh = Templates::compute(gearbox, &config).unwrap();
            // The first call may fill the cache, the second reads it; both equal a fresh one.
            assert_eq!(Templates::new(gearbox, &config).unwrap(), fresh);
            assert_eq!(Templates::new(gearbox, &config).unwrap(), fresh);
        }
        // Settings and gear sets are told apart.
        assert_ne!(
            Templates::new(&g, &wide).unwrap(),
            Templates::new(&g, &ModelConfig::default()).unwrap()
        );
        assert_ne!(
            Templates::new(&other, &ModelConfig::default()).unwrap(),
            Templates::new(&g, &ModelConfig::default()).unwrap()
        );
        // A bad setting is an error, never a cached answer.
        let mut bad = ModelConfig::default();
        bad.window.width_deg = 0.0;
        assert!(Templates::new(&g, &bad).is_err());
    }

    #[test]
    fn healthy_lines_sit_on_the_planet_lattice() {
        let (g, t) = templates(GearboxSpec::paper_simulation());
        let p = g.planets() as i64;
        // The window's sidebands at ±P·fc around every mesh harmonic.
        assert!(t.healthy.lines.len() >= 9, "{}", t.healthy.lines.len());
        for o in [96.0, 104.0, 196.0, 204.0] {
            assert!(
                t.healthy.lines.iter().any(|l| l.order == o),
                "no healthy line at {o}"
            );
        }
        for l in &t.healthy.lines {
            assert_eq!(
                l.key % t.denominator,
                0,
                "healthy line off-integer: {}",
                l.order
            );
            let k = l.key / t.denominator;
            assert_eq!(residue(k, p), 0, "healthy line at k = {k}");
        }
        // The strongest lines are the mesh harmonics themselves.
        let top = t.healthy.max_magnitude();
        let mesh = t.healthy.lines.iter().find(|l| l.order == 100.0).unwrap();
        assert!((mesh.magnitude() - top).abs() < 1e-9 * top);
    }

    #[test]
    fn ring_fault_lines_stay_on_the_lattice_and_spread() {
        let (g, t) = templates(GearboxSpec::paper_simulation());
        let p = g.planets() as i64;
        let ring = t.fault(Fault::Ring);
        for l in &ring.lines {
            assert_eq!(l.key % t.denominator, 0);
            assert_eq!(residue(l.key / t.denominator, p), 0);
        }
        let span = |tpl: &Template| {
            let near: Vec<f64> = tpl
                .lines
                .iter()
                .filter(|l| l.harmonic == 1)
                .map(|l| l.order)
                .collect();
            near.iter().cloned().fold(f64::MIN, f64::max)
                - near.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(
            span(ring) > span(&t.healthy),
            "ring fault must spread wider"
        );
        assert!(!t.candidates(Fault::Ring).is_empty());
    }

    #[test]
    fn sun_fault_lines_obey_k_equiv_l_mod_p() {
        for spec in [
            GearboxSpec::paper_simulation(),
            GearboxSpec::new(84, 28, 28, 4),
            GearboxSpec::new(81, 21, 30, 3),
        ] {
            let (g, t) = templates(spec);
            let p = g.planets() as i64;
            let char_key = g.ring_teeth() as i64 * t.denominator / g.sun_teeth() as i64;
            let cands = t.candidates(Fault::Sun);
            assert!(!cands.is_empty());
            for l in &t.fault(Fault::Sun).lines {
                let fits = decompose(l.key, t.denominator, char_key, 20);
                assert!(
                    fits.iter().any(|&(k, l)| residue(k - l, p) == 0),
                    "sun line at order {} breaks k ≡ l (mod P): {fits:?}",
                    l.order
                );
            }
            // The candidates are the sidebands, not the healthy lattice.
            assert!(cands
                .iter()
                .all(|l| decompose(l.key, t.denominator, char_key, 20)
                    .iter()
                    .any(|&(_, l)| l != 0)));
        }
    }

    #[test]
    fn planet_fault_lines_fill_every_carrier_order() {
        let (g, t) = templates(GearboxSpec::paper_simulation());
        let p = g.planets() as i64;
        let char_key = g.ring_teeth() as i64 * t.denominator / g.planet_teeth() as i64;
        let mut residues = std::collections::BTreeSet::new();
        for l in t.candidates(Fault::Planet) {
            let fits = decompose(l.key, t.denominator, char_key, 20);
            assert!(!fits.is_empty(), "planet line off k + l·fpc: {}", l.order);
            let (k, _) = fits[0];
            residues.insert(residue(k, p));
        }
        // One planet breaks the cancellation: every residue class of k appears.
        assert_eq!(residues.len(), p as usize, "{residues:?}");
    }

    #[test]
    fn issue_example_sun_and_planet_lines_are_close() {
        // Sun lines at k·fc + 4.571·fc and planet lines at k·fc + 4.556·fc (0.23 Hz at 913 rpm).
        let (_, t) = templates(GearboxSpec::paper_simulation());
        let frac = |o: f64| o - o.floor();
        let sun = t
            .candidates(Fault::Sun)
            .iter()
            .any(|l| (frac(l.order) - 0.5714).abs() < 1e-3);
        let planet = t
            .candidates(Fault::Planet)
            .iter()
            .any(|l| (frac(l.order) - 0.5556).abs() < 1e-3);
        assert!(sun && planet);
    }

    #[test]
    fn unequal_spacing_breaks_the_cancellation() {
        let mut spec = GearboxSpec::new(100, 29, 35, 4);
        spec.planet_angles_deg = Some(vec![0.0, 88.0, 181.0, 270.0]);
        let (_, t) = templates(spec);
        let off_lattice = t
            .healthy
            .lines
            .iter()
            .filter(|l| (l.key / t.denominator).rem_euclid(4) != 0)
            .count();
        assert!(off_lattice > 0);
    }

    #[test]
    fn rejects_bad_config() {
        let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
        let mut c = ModelConfig::default();
        c.window.width_deg = 0.0;
        assert!(Templates::new(&g, &c).is_err());
        let c = ModelConfig {
            mesh_harmonics: vec![],
            ..ModelConfig::default()
        };
        assert!(Templates::new(&g, &c).is_err());
    }
}
