//! Adaptive Dormand-Prince 5(4), the pair MATLAB's ode45 uses, with its 4th-order continuous
//! extension (Hairer, Nørsett & Wanner, *Solving ODEs I*, sec. II.6, `dopri5`'s `contd5`), so
//! output samples cost no extra steps.

/// Why an integration stopped short.
#[derive(Clone, Debug, PartialEq)]
pub enum Failure {
    /// The step size fell below what the time resolution allows.
    StepTooSmall { t: f64, h: f64 },
    /// More steps than allowed.
    TooManySteps { t: f64, steps: usize },
    /// The state became NaN or infinite.
    NonFinite { t: f64 },
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::StepTooSmall { t, h } => {
                write!(f, "step size fell to {h:.3e} s at t = {t:.6} s")
            }
            Failure::TooManySteps { t, steps } => {
                write!(f, "gave up after {steps} steps at t = {t:.6} s")
            }
            Failure::NonFinite { t } => write!(f, "the state became non-finite at t = {t:.6} s"),
        }
    }
}

/// Step-size control.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    /// Relative tolerance on each state.
    pub rtol: f64,
    /// Largest step in seconds.
    pub max_step: f64,
    pub max_steps: usize,
}

/// Counts of one integration.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stats {
    pub accepted: usize,
    pub rejected: usize,
}

const C2: f64 = 1.0 / 5.0;
const C3: f64 = 3.0 / 10.0;
const C4: f64 = 4.0 / 5.0;
const C5: f64 = 8.0 / 9.0;
const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const A71: f64 = 35.0 / 384.0;
const A73: f64 = 500.0 / 1113.0;
const A74: f64 = 125.0 / 192.0;
const A75: f64 = -2187.0 / 6784.0;
const A76: f64 = 11.0 / 84.0;
// Error coefficients: 5th-order weights minus the embedded 4th-order ones.
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;
// Dense output.
const D1: f64 = -12715105075.0 / 11282082432.0;
const D3: f64 = 87487479700.0 / 32700410799.0;
const D4: f64 = -10690763975.0 / 1880347072.0;
const D5: f64 = 701980252875.0 / 199316789632.0;
const D6: f64 = -1453857185.0 / 822651844.0;
const D7: f64 = 69997945.0 / 29380423.0;

/// Integrates `y' = f(t, y)` from `t0` to `t_end`, calling `output(t, y)` at each of
/// `outputs` (ascending, within the span) from the continuous extension. `scale[i]` is the
/// absolute size of component i below which relative accuracy is not asked for.
#[allow(clippy::too_many_arguments)]
pub fn dopri5(
    mut f: impl FnMut(f64, &[f64], &mut [f64]),
    t0: f64,
    y0: &[f64],
    t_end: f64,
    scale: &[f64],
    tol: Tolerance,
    outputs: &[f64],
    mut output: impl FnMut(usize, f64, &[f64]),
) -> Result<(Vec<f64>, Stats), Failure> {
    let n = y0.len();
    let mut y = y0.to_vec();
    let mut t = t0;
    let mut k: [Vec<f64>; 7] = std::array::from_fn(|_| vec![0.0; n]);
    let mut tmp = vec![0.0; n];
    let mut y_new = vec![0.0; n];
    let mut dense = vec![0.0; n];
    let mut stats = Stats::default();
    f(t, &y, &mut k[0]);
    let mut h = tol.max_step.min(t_end - t0);
    let mut next_out = 0;
    while next_out < outputs.len() && outputs[next_out] <= t0 {
        output(next_out, t0, &y);
        next_out += 1;
    }
    let mut err_prev: f64 = 1e-4;
    while t < t_end {
        if stats.accepted + stats.rejected >= tol.max_steps {
            return Err(Failure::TooManySteps {
                t,
                steps: tol.max_steps,
            });
        }
        if t + h > t_end {
            h = t_end - t;
        }
        if h < 1e-14 * t.abs().max(1.0) {
            return Err(Failure::StepTooSmall { t, h });
        }
        let stage = |tmp: &mut Vec<f64>, k: &[Vec<f64>; 7], coef: &[(usize, f64)]| {
            for i in 0..n {
                let mut s = y[i];
                for &(j, a) in coef {
                    s += h * a * k[j][i];
                }
                tmp[i] = s;
            }
        };
        stage(&mut tmp, &k, &[(0, A21)]);
        f(t + C2 * h, &tmp, &mut k[1]);
        stage(&mut tmp, &k, &[(0, A31), (1, A32)]);
        f(t + C3 * h, &tmp, &mut k[2]);
        stage(&mut tmp, &k, &[(0, A41), (1, A42), (2, A43)]);
        f(t + C4 * h, &tmp, &mut k[3]);
        stage(&mut tmp, &k, &[(0, A51), (1, A52), (2, A53), (3, A54)]);
        f(t + C5 * h, &tmp, &mut k[4]);
        stage(
            &mut tmp,
            &k,
            &[(0, A61), (1, A62), (2, A63), (3, A64), (4, A65)],
        );
        f(t + h, &tmp, &mut k[5]);
        stage(
            &mut y_new,
            &k,
            &[(0, A71), (2, A73), (3, A74), (4, A75), (5, A76)],
        );
        f(t + h, &y_new, &mut k[6]);
        let mut err = 0.0f64;
        for i in 0..n {
            let e = h
                * (E1 * k[0][i]
                    + E3 * k[2][i]
                    + E4 * k[3][i]
                    + E5 * k[4][i]
                    + E6 * k[5][i]
                    + E7 * k[6][i]);
            let sc = tol.rtol * scale[i].max(y[i].abs()).max(y_new[i].abs());
            err = err.max((e / sc).abs());
        }
        if !err.is_finite() {
            if y_new.iter().all(|v| v.is_finite()) {
                h *= 0.2;
                stats.rejected += 1;
                continue;
            }
            return Err(Failure::NonFinite { t });
        }
        if err <= 1.0 {
            let t_new = t + h;
            // Dense output over [t, t_new] for every sample inside it.
            if next_out < outputs.len() && outputs[next_out] <= t_new {
                for i in 0..n {
                    dense[i] = h
                        * (D1 * k[0][i]
                            + D3 * k[2][i]
                            + D4 * k[3][i]
                            + D5 * k[4][i]
                            + D6 * k[5][i]
                            + D7 * k[6][i]);
                }
                while next_out < outputs.len() && outputs[next_out] <= t_new {
                    let th = (outputs[next_out] - t) / h;
                    let th1 = 1.0 - th;
                    for i in 0..n {
                        let ydiff = y_new[i] - y[i];
                        let bspl = h * k[0][i] - ydiff;
                        let r4 = ydiff - h * k[6][i] - bspl;
                        tmp[i] = y[i] + th * (ydiff + th1 * (bspl + th * (r4 + th1 * dense[i])));
                    }
                    output(next_out, outputs[next_out], &tmp);
                    next_out += 1;
                }
            }
            std::mem::swap(&mut y, &mut y_new);
            k.swap(0, 6);
            t = t_new;
            stats.accepted += 1;
            // PI control (Hairer's β = 0.04) keeps the step from oscillating at the limit.
            let fac = 0.9 * err.max(1e-10).powf(-0.17) * err_prev.powf(0.04);
            err_prev = err.max(1e-4);
            h = (h * fac.clamp(0.2, 5.0)).min(tol.max_step);
        } else {
            stats.rejected += 1;
            h *= (0.9 * err.powf(-0.2)).max(0.2);
        }
    }
    Ok((y, stats))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damped_oscillator_matches_the_exact_solution() {
        // x'' + 2ζω x' + ω² x = 0, x(0) = 1, x'(0) = 0.
        let (w, z): (f64, f64) = (2.0 * std::f64::consts::PI * 50.0, 0.05);
        let wd = w * (1.0 - z * z).sqrt();
        let exact = |t: f64| (-z * w * t).exp() * ((wd * t).cos() + z * w / wd * (wd * t).sin());
        let outputs: Vec<f64> = (0..200).map(|i| i as f64 * 1e-3).collect();
        let mut worst = 0.0f64;
        let (_, stats) = dopri5(
            |_, y, d| {
                d[0] = y[1];
                d[1] = -2.0 * z * w * y[1] - w * w * y[0];
            },
            0.0,
            &[1.0, 0.0],
            0.2,
            &[1.0, w],
            Tolerance {
                rtol: 1e-8,
                max_step: 1e-2,
                max_steps: 100_000,
            },
            &outputs,
            |_, t, y| worst = worst.max((y[0] - exact(t)).abs()),
        )
        .unwrap();
        assert!(worst < 1e-6, "dense output error {worst}");
        assert!(stats.accepted > 10);
    }

    #[test]
    fn blow_up_is_reported() {
        let r = dopri5(
            |_, y, d| d[0] = y[0] * y[0],
            0.0,
            &[1.0],
            2.0,
            &[1.0],
            Tolerance {
                rtol: 1e-6,
                max_step: 0.1,
                max_steps: 10_000,
            },
            &[],
            |_, _, _| {},
        );
        assert!(r.is_err(), "{r:?}");
    }
}
