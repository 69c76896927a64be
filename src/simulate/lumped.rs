//! The 2-D lumped-parameter model (paper section 4.1, eqs 7-11) as matrices and mesh rows.
//!
//! Coordinates follow Lin & Parker (1999): every central member j (carrier, ring, sun) has
//! x_j, y_j and u_j = r_j·θ_j (r the base radius; the centre distance for the carrier); planet n
//! has radial ζ_n, tangential η_n and u_n, all in the carrier frame. Gyroscopic terms are left
//! out (the carrier turns at 15 Hz, the modes that matter lie above 500 Hz), as the paper's
//! eqs 7-8 do by using the fixed angles ψᵢ. The mesh deflections are Lin & Parker's
//!
//! ```text
//! δ_sn = −x_s sin ψ_sn + y_s cos ψ_sn − ζ_n sin α − η_n cos α + u_s + u_n,  ψ_sn = ψ_n − α
//! δ_rn = −x_r sin ψ_rn + y_r cos ψ_rn + ζ_n sin α − η_n cos α + u_r − u_n,  ψ_rn = ψ_n + α
//! ```
//!
//! which are the paper's eqs 7 and 8 with a consistent sign for each rotation, and eq 9 for the
//! fixed-axis pair. Every spring is a row g with δ = g·q, so K = Σ k·g·gᵀ is symmetric by
//! construction and the mesh force of eq 10 acts as −g·F on the coordinates.

use nalgebra::{DMatrix, DVector};

use super::{Parameters, StageLayout};

/// A spring (or mesh) acting on `δ = Σ coeff·q[idx]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Row(pub Vec<(usize, f64)>);

impl Row {
    pub fn dot(&self, q: &[f64]) -> f64 {
        self.0.iter().map(|&(i, c)| c * q[i]).sum()
    }
}

/// What drives a mesh's stiffness: its mesh frequency and phase, and the fault on it.
#[derive(Clone, Debug, PartialEq)]
pub struct Mesh {
    pub row: Row,
    /// Mesh cycles per second.
    pub freq_hz: f64,
    /// Mesh cycles at t = 0 (the mesh phasing relationship).
    pub phase_cycles: f64,
    /// Mean-stiffness damping along the line of action.
    pub damping: f64,
    /// `(teeth, tooth, cycle offset)`: the stiffness drops while the mesh cycle index
    /// `floor(s − offset)` is `tooth` modulo `teeth`.
    pub fault: Option<(u32, u32, f64)>,
    pub kind: MeshKind,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshKind {
    Sun(usize),
    Ring(usize),
    FixedAxis,
}

/// The assembled model.
#[derive(Clone, Debug)]
pub struct Lumped {
    pub n: usize,
    /// Diagonal of the mass matrix (kg; I/r² for u coordinates).
    pub mass: Vec<f64>,
    /// Bearings, supports, planet pins and shafts: constant K_b and C_b (eq 11).
    pub k_const: DMatrix<f64>,
    pub c_const: DMatrix<f64>,
    pub meshes: Vec<Mesh>,
    /// External generalised forces F (eq 11): the output torque.
    pub force: Vec<f64>,
    /// The output member's torsional support (coordinate, stiffness): the load's shaft. The
    /// static torque must flow through the gear train to the input, not into this spring
    /// (see [`Lumped::preload`]).
    pub output_ground: Option<(usize, f64)>,
    pub layout: StageLayout,
}

/// Indices of one body's x, y, u.
pub fn body(i: usize) -> [usize; 3] {
    [3 * i, 3 * i + 1, 3 * i + 2]
}

impl Lumped {
    /// Builds the model. `mesh_phases[(kind)]` give each mesh's phase in cycles.
    pub fn new(p: &Parameters, layout: &StageLayout) -> Lumped {
        let planets = layout.planet_angles.len();
        let n_bodies = 3 + planets + if layout.fixed.is_some() { 2 } else { 0 };
        let n = 3 * n_bodies;
        let [cx, cy, cu] = body(0);
        let [rx, ry, ru] = body(1);
        let [sx, sy, su] = body(2);
        let planet = |i: usize| body(3 + i);
        let mut mass = vec![0.0; n];
        let set = |mass: &mut Vec<f64>, b: usize, m: f64, j: f64| {
            let [x, y, u] = body(b);
            mass[x] = m;
            mass[y] = m;
            mass[u] = j;
        };
        set(&mut mass, 0, p.carrier.mass, p.carrier.inertia_over_r2);
        set(&mut mass, 1, p.ring.mass, p.ring.inertia_over_r2);
        set(&mut mass, 2, p.sun.mass, p.sun.inertia_over_r2);
        for i in 0..planets {
            set(&mut mass, 3 + i, p.planet.mass, p.planet.inertia_over_r2);
        }
        let mut springs: Vec<(f64, f64, Row)> = Vec::new();
        let zeta = p.damping_ratio;
        let crit = |k: f64, m: f64| 2.0 * zeta * (k * m).sqrt();
        let eq = |a: f64, b: f64| a * b / (a + b);
        // Central bearings and torsional supports.
        for (b, m, j, kt) in [
            (
                0,
                p.carrier.mass,
                p.carrier.inertia_over_r2,
                p.carrier_torsional,
            ),
            (1, p.ring.mass, p.ring.inertia_over_r2, p.ring_torsional),
            (2, p.sun.mass, p.sun.inertia_over_r2, p.sun_torsional),
        ] {
            let [x, y, u] = body(b);
            springs.push((p.bearing, crit(p.bearing, m), Row(vec![(x, 1.0)])));
            springs.push((p.bearing, crit(p.bearing, m), Row(vec![(y, 1.0)])));
            if kt > 0.0 {
                springs.push((kt, crit(kt, j), Row(vec![(u, 1.0)])));
            }
        }
        let alpha = p.pressure_angle_deg.to_radians();
        let (sa, ca) = alpha.sin_cos();
        let k_mean = p.mean_mesh_stiffness();
        let mut meshes = Vec::new();
        for (i, &psi) in layout.planet_angles.iter().enumerate() {
            let [z, e, u] = planet(i);
            // Planet pin on the carrier: radial and tangential.
            let mp = eq(p.planet.mass, p.carrier.mass);
            springs.push((
                p.planet_bearing,
                crit(p.planet_bearing, mp),
                Row(vec![(cx, psi.cos()), (cy, psi.sin()), (z, -1.0)]),
            ));
            springs.push((
                p.planet_bearing,
                crit(p.planet_bearing, mp),
                Row(vec![
                    (cx, -psi.sin()),
                    (cy, psi.cos()),
                    (cu, 1.0),
                    (e, -1.0),
                ]),
            ));
            let psn = psi - alpha;
            let sun_row = Row(vec![
                (sx, -psn.sin()),
                (sy, psn.cos()),
                (z, -sa),
                (e, -ca),
                (su, 1.0),
                (u, 1.0),
            ]);
            let prn = psi + alpha;
            let ring_row = Row(vec![
                (rx, -prn.sin()),
                (ry, prn.cos()),
                (z, sa),
                (e, -ca),
                (ru, 1.0),
                (u, -1.0),
            ]);
            let m_sp = eq(p.sun.inertia_over_r2, p.planet.inertia_over_r2);
            let m_rp = eq(p.ring.inertia_over_r2, p.planet.inertia_over_r2);
            meshes.push(Mesh {
                row: sun_row,
                freq_hz: layout.mesh_hz,
                phase_cycles: layout.sun_phase[i],
                damping: crit(k_mean, m_sp),
                fault: layout.sun_fault(i),
                kind: MeshKind::Sun(i),
            });
            meshes.push(Mesh {
                row: ring_row,
                freq_hz: layout.mesh_hz,
                phase_cycles: layout.ring_phase[i],
                damping: crit(k_mean, m_rp),
                fault: layout.ring_fault(i),
                kind: MeshKind::Ring(i),
            });
        }
        let mut force = vec![0.0; n];
        let mut output_ground = None;
        match &layout.fixed {
            None => {
                force[su] = -p.output_torque_nm / layout.sun_base_radius;
                if p.sun_torsional > 0.0 {
                    output_ground = Some((su, p.sun_torsional));
                }
            }
            Some(f) => {
                let w = 3 + planets;
                let pg = w + 1;
                set(&mut mass, w, f.wheel.mass, f.wheel.inertia_over_r2);
                set(&mut mass, pg, f.pinion.mass, f.pinion.inertia_over_r2);
                let [wx, wy, wu] = body(w);
                let [px, py, pu] = body(pg);
                for (b, m) in [(w, f.wheel.mass), (pg, f.pinion.mass)] {
                    let [x, y, _] = body(b);
                    springs.push((f.bearing, crit(f.bearing, m), Row(vec![(x, 1.0)])));
                    springs.push((f.bearing, crit(f.bearing, m), Row(vec![(y, 1.0)])));
                }
                // Sun shaft: θ_s − θ_wg, referred to the sun's base radius.
                let ratio = layout.sun_base_radius / f.wheel_base_radius;
                springs.push((
                    f.shaft_torsional,
                    crit(
                        f.shaft_torsional,
                        eq(p.sun.inertia_over_r2, f.wheel.inertia_over_r2),
                    ),
                    Row(vec![(su, 1.0), (wu, -ratio)]),
                ));
                springs.push((
                    f.load_torsional,
                    crit(f.load_torsional, f.pinion.inertia_over_r2),
                    Row(vec![(pu, 1.0)]),
                ));
                let af = f.pressure_angle_deg.to_radians();
                // Eq 9.
                let row = Row(vec![
                    (wx, af.sin()),
                    (px, -af.sin()),
                    (wy, af.cos()),
                    (py, -af.cos()),
                    (wu, 1.0),
                    (pu, -1.0),
                ]);
                meshes.push(Mesh {
                    row,
                    freq_hz: f.mesh_hz,
                    phase_cycles: 0.0,
                    damping: crit(
                        k_mean,
                        eq(f.wheel.inertia_over_r2, f.pinion.inertia_over_r2),
                    ),
                    fault: None,
                    kind: MeshKind::FixedAxis,
                });
                force[pu] = -p.output_torque_nm * f.ratio / f.pinion_base_radius;
                output_ground = Some((pu, f.load_torsional));
            }
        }
        let mut k_const = DMatrix::zeros(n, n);
        let mut c_const = DMatrix::zeros(n, n);
        for (k, c, row) in &springs {
            for &(i, gi) in &row.0 {
                for &(j, gj) in &row.0 {
                    k_const[(i, j)] += k * gi * gj;
                    c_const[(i, j)] += c * gi * gj;
                }
            }
        }
        Lumped {
            n,
            mass,
            k_const,
            c_const,
            meshes,
            force,
            output_ground,
            layout: layout.clone(),
        }
    }

    /// K_b plus every mesh at stiffness `k_mesh`: the time-invariant system of Lin & Parker.
    pub fn stiffness_with(&self, k_mesh: f64) -> DMatrix<f64> {
        let mut k = self.k_const.clone();
        for m in &self.meshes {
            for &(i, gi) in &m.row.0 {
                for &(j, gj) in &m.row.0 {
                    k[(i, j)] += k_mesh * gi * gj;
                }
            }
        }
        k
    }

    /// Natural frequencies (Hz, ascending) and mass-normalised mode shapes (columns) of
    /// `M q'' + K q = 0`, from the symmetric eigenproblem of `M^{-1/2} K M^{-1/2}`.
    pub fn modes(&self, k: &DMatrix<f64>) -> (Vec<f64>, DMatrix<f64>) {
        let n = self.n;
        let inv_sqrt: Vec<f64> = self.mass.iter().map(|m| 1.0 / m.sqrt()).collect();
        let a = DMatrix::from_fn(n, n, |i, j| k[(i, j)] * inv_sqrt[i] * inv_sqrt[j]);
        let eig = nalgebra::SymmetricEigen::new(a);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let freqs = order
            .iter()
            .map(|&i| eig.eigenvalues[i].max(0.0).sqrt() / (2.0 * std::f64::consts::PI))
            .collect();
        let shapes = DMatrix::from_fn(n, n, |r, c| eig.eigenvectors[(r, order[c])] * inv_sqrt[r]);
        (freqs, shapes)
    }

    /// Static deflection under the output torque at mean mesh stiffness, with the torque
    /// carried by the gear train to the input (carrier) and the ring, and the generalised force
    /// that holds it there in the full model.
    ///
    /// The output's torsional support stands for the load's shaft: a brake or generator acts
    /// at its far end, so in the static state that spring carries the whole output torque
    /// rather than shunting it to ground beside the applied torque. Solving with the support
    /// removed and then taking `F = K·q0` (the spring's pre-twist added to the torque) gives
    /// that state. Applying the torque and the grounded spring at the same coordinate instead
    /// let the spring take ~95 % of it: the meshes carried 33 N at a 100 N·m load, not 646 N.
    pub fn preload(&self, k_mesh: f64) -> Option<(Vec<f64>, Vec<f64>)> {
        let full = self.stiffness_with(k_mesh);
        let mut k = full.clone();
        if let Some((d, kg)) = self.output_ground {
            k[(d, d)] -= kg;
        }
        let f = DVector::from_vec(self.force.clone());
        let q0 = k.lu().solve(&f)?;
        let held = &full * &q0;
        Some((q0.iter().copied().collect(), held.iter().copied().collect()))
    }
}
