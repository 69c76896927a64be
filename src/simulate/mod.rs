//! The dynamic simulation of the paper's section 4.1: a 2-D lumped-parameter model of a
//! planetary stage (optionally followed by a fixed-axis pair on the sun shaft), integrated with
//! adaptive Dormand-Prince 5(4) as ode45 is, seen by a ring-mounted accelerometer.
//!
//! # The model
//! - Bodies and meshes: [`lumped`] (eqs 7-11). Every gear and the carrier translate in x, y
//!   and rotate.
//! - Mesh stiffness: a square wave between `k_min` and `k_max` (paper: 3e8 and 5e8 N/m), in
//!   double contact for `contact_ratio − 1` of each mesh cycle. Planet i's ring mesh is at
//!   `Na·(φ − ψᵢ)/2π` cycles and its sun mesh at `(Na·φ + Ns·ψᵢ)/2π + γ/2π`, φ the carrier
//!   angle: the mesh phasing relationships of Parker & Lin (2004), in the same convention as
//!   [`crate::method::model`]'s eqs 2-3, so the simulated lines land where the templates predict.
//! - Transmission error: a 5 µm saw-tooth per mesh cycle, added to every mesh deflection.
//! - Edges: the square wave's and the saw-tooth's jumps are raised-cosine ramps over
//!   `edge_fraction` of a mesh cycle (default 0.1, our choice). A tooth pair engages over a
//!   finite roll angle, and an instantaneous step would put energy at every harmonic, which
//!   no sample rate keeps from aliasing.
//! - Local tooth fault: while the damaged tooth is in contact (`contact_ratio` mesh cycles
//!   once per revolution of the faulty gear relative to the carrier: it enters in double
//!   contact, carries the load alone, and leaves in double contact; for a planet once at the
//!   ring and half a planet revolution later at the sun), that mesh's stiffness is multiplied
//!   by `1 − stiffness_loss` (the paper's "local drop", Fig 8b, over the tooth's contact as in
//!   Chaari et al. 2008, the paper's ref 20).
//! - Damping: viscous, 2ζ√(k·m_eq) on every mesh (at mean stiffness) and every bearing, with
//!   ζ = `damping_ratio` (default 0.05, our choice; the paper gives none).
//!
//! # The sensor
//! The accelerometer sits on the ring. Planet i's vibration reaches it through a transfer path
//! whose gain depends on where planet i is: `w(φ − ψᵢ)`, a [`Window`] periodic in the carrier
//! angle (the paper's eq 1). What travels that path is planet i's two dynamic mesh forces
//! (ring-planet and sun-planet, eq 1's xᵢ + yᵢ; the static load removed), divided by the ring
//! mass to read as acceleration:
//!
//! ```text
//! z(t) = Σᵢ w(φ(t) − ψᵢ)·[F_rpᵢ(t) + F_spᵢ(t) − F̄ᵢ]/m_r  +  h·F_bearing,y(t)/m_r
//! ```
//!
//! The static load flows from the output through the train to the carrier's input shaft and
//! the ring ([`lumped::Lumped::preload`]); the integrator works on the deviation from that
//! static state. Every record reports its contact margin ([`Simulated::contact_margin`]):
//! the model is linear, so a mesh force that changes sign (teeth that would separate) is
//! flagged, not represented.
//!
//! The last term is the fixed-axis stage's bearing force, which reaches the sensor through the
//! housing on a fixed path of gain h = `housing_path` (default 1): its mesh line (48·fs,
//! 3338 Hz for the paper's box at 913 rpm) and the run-out sidebands are in the spectrum, as in
//! the paper's Fig 9. The sensor is sampled at `oversample`× the output rate and decimated
//! through a windowed-sinc anti-alias filter, as a data-acquisition front end would. White
//! noise is added last, at the given SNR measured against the clean signal's power in the
//! diagnostic band ([`SimConfig::snr_band_hz`]; the paper does not say which power its 10 dB
//! refers to).
//!
//! # Parameters the paper does not give
//! Lin & Parker's planetary set (J. Lin and R. G. Parker, "Analytical characterization of the
//! unique properties of planetary gear free vibration", J. Vib. Acoust. 121 (1999) 316-321,
//! Table 1): masses sun 0.4, ring 2.35, carrier 5.43, planet 0.66 kg; I/r² sun 0.39, ring 3.00,
//! carrier 6.29, planet 0.61 kg; bearing stiffness 1e8 N/m; ring torsional 1e9 N/m; pressure
//! angle 24.6°; base diameters sun 77.4, ring 275.0, planet 100.3 mm. Their base diameters
//! match a 3.04 mm module on the paper's 28/100/36 teeth within 1.5 %, so the radii here come
//! from the tooth counts with that module (`module_mm`). Our own choices, not from either
//! paper: the carrier's torsional support by the input shaft (1e8 N/m), contact ratio 1.6,
//! ζ = 0.05, the edge ramps, an output torque of 1000 N·m (the smallest round load that keeps
//! every mesh in contact: see [`Parameters::output_torque_nm`]), and the fixed-axis pair's
//! masses, bearings (1e8 N/m), 20° pressure angle, shaft and load stiffness (1e8 N/m) and 1 µm
//! run-out.

pub mod figures;
pub mod integrate;
pub mod lumped;
pub mod modes;
pub mod parameters;
pub mod signal;
pub mod study;
pub mod synth;

/// Most samples in one record, as `diagnose` reads them (2^27: 1 GiB of f64).
pub const MAX_RECORD_SAMPLES: usize = crate::fleet::source::MAX_SAMPLES;

/// Most samples the dynamic model is integrated at before decimation: a record at the cap at
/// the default 4× oversampling.
pub const MAX_SIMULATED_SAMPLES: usize = 4 * MAX_RECORD_SAMPLES;

/// Most samples a generator holds at once over all its records (8 GiB of f64).
pub const MAX_TOTAL_SAMPLES: usize = 1 << 30;

pub use parameters::*;
pub use signal::*;

#[cfg(test)]
mod tests;
