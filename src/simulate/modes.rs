//! Free vibration of the time-invariant planetary stage (every mesh at its average stiffness)
//! and Lin & Parker's mode classes (J. Lin and R. G. Parker, J. Vib. Acoust. 121 (1999)
//! 316-321): for P equally spaced planets every mode is
//! - rotational (multiplicity 1): central members only rotate, all planets move alike;
//! - translational (multiplicity 2): central members only translate;
//! - a planet mode (multiplicity P − 3): central members do not move at all.

use nalgebra::DMatrix;

use super::lumped::Lumped;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ModeClass {
    Rotational,
    Translational,
    Planet,
    /// Fits none of the three (unequal spacing, or a near-coincidence of two classes).
    Mixed,
}

/// A natural frequency with its multiplicity and class.
#[derive(Clone, Debug, PartialEq)]
pub struct ModeGroup {
    pub freq_hz: f64,
    pub multiplicity: usize,
    pub class: ModeClass,
}

/// Classifies one mass-normalised shape by where its kinetic energy sits.
fn classify(model: &Lumped, shape: &[f64], planets: usize) -> ModeClass {
    let e = |i: usize| model.mass[i] * shape[i] * shape[i];
    let total: f64 = (0..model.n).map(e).sum();
    let central_trans: f64 = (0..3).map(|b| e(3 * b) + e(3 * b + 1)).sum::<f64>() / total;
    let central_rot: f64 = (0..3).map(|b| e(3 * b + 2)).sum::<f64>() / total;
    let tol = 1e-8;
    if central_trans < tol && central_rot < tol {
        return ModeClass::Planet;
    }
    if central_trans < tol {
        // All planets alike.
        let first = &shape[9..12];
        let alike = (1..planets).all(|i| {
            let other = &shape[9 + 3 * i..12 + 3 * i];
            first.iter().zip(other).all(|(a, b)| {
                (a - b).abs() <= 1e-6 * first.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300)
            })
        });
        return if alike {
            ModeClass::Rotational
        } else {
            ModeClass::Mixed
        };
    }
    if central_rot < tol {
        return ModeClass::Translational;
    }
    ModeClass::Mixed
}

/// Natural frequencies grouped by (relative) coincidence, with each group's class: the one
/// every shape in the group shares, or `Mixed`.
pub fn mode_groups(model: &Lumped, k: &DMatrix<f64>) -> Vec<ModeGroup> {
    let (freqs, shapes) = model.modes(k);
    let planets = model.layout.planet_angles.len();
    let top = freqs.last().copied().unwrap_or(1.0);
    let mut groups: Vec<(f64, Vec<usize>)> = Vec::new();
    for (i, &f) in freqs.iter().enumerate() {
        match groups.last_mut() {
            Some((f0, members)) if (f - *f0).abs() <= 1e-6 * f0.max(1e-6 * top) => members.push(i),
            _ => groups.push((f, vec![i])),
        }
    }
    groups
        .into_iter()
        .map(|(f, members)| {
            let classes: Vec<ModeClass> = members
                .iter()
                .map(|&c| {
                    let col: Vec<f64> = shapes.column(c).iter().copied().collect();
                    classify(model, &col, planets)
                })
                .collect();
            let class = if classes.iter().all(|&c| c == classes[0]) {
                classes[0]
            } else {
                ModeClass::Mixed
            };
            ModeGroup {
                freq_hz: f,
                multiplicity: members.len(),
                class,
            }
        })
        .collect()
}
