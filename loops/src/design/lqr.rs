//! LQR and Kalman filters (chapter 1.3.4): `lqr` (1.76-1.78), `dlqr`, Bryson's rule, reference
//! scaling N (1.80), LQR-servo (1.81-1.82), `lqe` (1.86-1.89), `dlqe`, and the LQG compensator
//! (1.93-1.94) with the separation check.

use nalgebra::{Complex, DMatrix};

use super::linalg::{check_pd, eig};
use super::riccati::{care, dare, Riccati};
use super::{check_shape, check_square, DesignError, Result};

/// A state-feedback design: u = -K x.
#[derive(Debug, Clone)]
pub struct Lqr {
    pub k: DMatrix<f64>,
    /// The Riccati solution (P in the chapter).
    pub p: DMatrix<f64>,
    /// Closed-loop poles, eig(A - B K).
    pub poles: Vec<Complex<f64>>,
    pub residual: f64,
}

fn from_riccati(k: DMatrix<f64>, r: Riccati) -> Lqr {
    Lqr {
        k,
        p: r.x,
        poles: r.poles,
        residual: r.residual,
    }
}

/// Continuous LQR: K = R^-1 B' P with P from the CARE (1.77-1.78).
pub fn lqr(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<Lqr> {
    let ric = care(a, b, q, r)?;
    let k = r.clone().lu().solve(&(b.transpose() * &ric.x)).ok_or(
        DesignError::NotPositiveDefinite {
            what: "R".into(),
            semi: false,
        },
    )?; // (1.77)
    Ok(from_riccati(k, ric))
}

/// Discrete LQR: K = (R + B' P B)^-1 B' P A with P from the DARE.
pub fn dlqr(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Result<Lqr> {
    let ric = dare(a, b, q, r)?;
    let s = r + b.transpose() * &ric.x * b;
    let k = s
        .lu()
        .solve(&(b.transpose() * &ric.x * a))
        .ok_or_else(|| DesignError::Invalid("R + B' P B is singular".into()))?;
    Ok(from_riccati(k, ric))
}

/// Bryson's rule: Q = diag(alpha_i^2 / x_max_i^2), R = rho diag(beta_i^2 / u_max_i^2).
/// `alpha` and `beta` default to equal weights summing (squared) to 1.
pub fn bryson(
    x_max: &[f64],
    u_max: &[f64],
    alpha: Option<&[f64]>,
    beta: Option<&[f64]>,
    rho: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let chk = |v: &[f64], what: &str| -> Result<()> {
        if v.is_empty() || v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
            return Err(DesignError::Invalid(format!(
                "{what}: every entry must be a positive maximum"
            )));
        }
        Ok(())
    };
    chk(x_max, "x_max")?;
    chk(u_max, "u_max")?;
    if !(rho.is_finite() && rho > 0.0) {
        return Err(DesignError::Invalid(format!(
            "rho = {rho} must be positive"
        )));
    }
    let w = |n: usize, v: Option<&[f64]>, what: &str| -> Result<Vec<f64>> {
        match v {
            None => Ok(vec![1.0 / (n as f64).sqrt(); n]),
            Some(v) if v.len() == n => Ok(v.to_vec()),
            Some(v) => Err(DesignError::Shape {
                what: what.into(),
                expected: format!("{n} weights"),
                got: format!("{}", v.len()),
            }),
        }
    };
    let a = w(x_max.len(), alpha, "alpha")?;
    let b = w(u_max.len(), beta, "beta")?;
    let q = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
        x_max.len(),
        x_max.iter().zip(&a).map(|(x, a)| a * a / (x * x)),
    ));
    let r = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
        u_max.len(),
        u_max.iter().zip(&b).map(|(u, b)| rho * b * b / (u * u)),
    ));
    Ok((q, r))
}

/// Reference scaling N = -(C (A - B K)^-1 B)^-1 (1.80), so that y follows r in steady state.
pub fn reference_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> Result<DMatrix<f64>> {
    let n = check_square(a, "A")?;
    check_shape(b, "B", n, b.ncols())?;
    check_shape(c, "C", c.nrows(), n)?;
    check_shape(k, "K", b.ncols(), n)?;
    let acl = a - b * k;
    let x = acl.lu().solve(b).ok_or_else(|| {
        DesignError::Invalid("A - B K is singular: the closed loop has a pole at 0".into())
    })?;
    let dc = c * x;
    if dc.nrows() != dc.ncols() {
        return Err(DesignError::Shape {
            what: "C (A - B K)^-1 B".into(),
            expected: "square (as many outputs as inputs)".into(),
            got: format!("{}x{}", dc.nrows(), dc.ncols()),
        });
    }
    (-dc).try_inverse().ok_or_else(|| DesignError::Invalid("C (A - B K)^-1 B is singular: the outputs cannot be held by these inputs (a zero at s = 0)".into()))
}

/// LQR-servo (1.81-1.82): integrators x_I' = r - C_y x appended; returns (K, K_I) with
/// u = -K x - K_I x_I, for weights on [x; x_I].
pub fn lqr_servo(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    cy: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>, Lqr)> {
    let n = check_square(a, "A")?;
    let m = b.ncols();
    let p = cy.nrows();
    check_shape(cy, "C_y", p, n)?;
    check_shape(q, "Q", n + p, n + p)?;
    let mut aa = DMatrix::zeros(n + p, n + p);
    aa.view_mut((0, 0), (n, n)).copy_from(a);
    aa.view_mut((n, 0), (p, n)).copy_from(&(-cy)); // (1.81)
    let mut ba = DMatrix::zeros(n + p, m);
    ba.view_mut((0, 0), (n, m)).copy_from(b);
    let d = lqr(&aa, &ba, q, r)?;
    let k = d.k.columns(0, n).into_owned();
    let ki = d.k.columns(n, p).into_owned();
    Ok((k, ki, d))
}

/// An estimator design: xh' = A xh + B u + L (y - C xh).
#[derive(Debug, Clone)]
pub struct Lqe {
    pub l: DMatrix<f64>,
    /// Steady-state error covariance.
    pub p: DMatrix<f64>,
    /// Estimator poles, eig(A - L C).
    pub poles: Vec<Complex<f64>>,
    pub residual: f64,
}

fn check_noise(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    c: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    rn: &DMatrix<f64>,
) -> Result<()> {
    let n = check_square(a, "A")?;
    check_shape(g, "G (B_w)", n, g.ncols())?;
    check_shape(c, "C", c.nrows(), n)?;
    check_shape(qn, "QN (Rww)", g.ncols(), g.ncols())?;
    check_shape(rn, "RN (Rvv)", c.nrows(), c.nrows())?;
    check_pd(qn, "QN (Rww)", true)?;
    check_pd(rn, "RN (Rvv)", false)
}

/// Steady-state Kalman filter (1.86-1.89): L = P C' Rvv^-1 with P from the dual CARE
/// (python-control `lqe(A, G, C, QN, RN)`).
pub fn lqe(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    c: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    rn: &DMatrix<f64>,
) -> Result<Lqe> {
    check_noise(a, g, c, qn, rn)?;
    let ric = care(
        &a.transpose(),
        &c.transpose(),
        &(g * qn * g.transpose()),
        rn,
    )
    .map_err(dualise)?;
    let l = (rn
        .clone()
        .lu()
        .solve(&(c * &ric.x))
        .ok_or_else(|| DesignError::Invalid("RN is singular".into()))?)
    .transpose(); // (1.89)
    Ok(Lqe {
        poles: eig(&(a - &l * c))?,
        l,
        p: ric.x,
        residual: ric.residual,
    })
}

/// Discrete steady-state Kalman filter, predictor form as python-control's `dlqe`:
/// L = A P C' (C P C' + RN)^-1 with P the a-priori covariance from the dual DARE.
pub fn dlqe(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    c: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    rn: &DMatrix<f64>,
) -> Result<Lqe> {
    check_noise(a, g, c, qn, rn)?;
    let ric = dare(
        &a.transpose(),
        &c.transpose(),
        &(g * qn * g.transpose()),
        rn,
    )
    .map_err(dualise)?;
    let s = c * &ric.x * c.transpose() + rn;
    let l = (s
        .lu()
        .solve(&(c * &ric.x * a.transpose()))
        .ok_or_else(|| DesignError::Invalid("C P C' + RN is singular".into()))?)
    .transpose();
    Ok(Lqe {
        poles: eig(&(a - &l * c))?,
        l,
        p: ric.x,
        residual: ric.residual,
    })
}

/// The dual problem's words in the estimator's terms.
fn dualise(e: DesignError) -> DesignError {
    match e {
        DesignError::NotStabilisable { mode, rank, n, .. } => DesignError::NotDetectable {
            c: "C".into(),
            mode,
            rank,
            n,
        },
        DesignError::NotDetectable { mode, rank, n, .. } => DesignError::NotStabilisable {
            b: "G QN^(1/2) (process noise)".into(),
            mode,
            rank,
            n,
        },
        other => other,
    }
}

/// The LQG compensator (1.93-1.94): xc' = Ac xc + Bc y, u = -Cc xc.
#[derive(Debug, Clone)]
pub struct Lqg {
    pub ac: DMatrix<f64>,
    pub bc: DMatrix<f64>,
    pub cc: DMatrix<f64>,
    pub k: DMatrix<f64>,
    pub l: DMatrix<f64>,
    /// Poles of the closed loop [[A, -B K], [L C, A - B K - L C]] (1.92).
    pub closed_loop_poles: Vec<Complex<f64>>,
    pub regulator_poles: Vec<Complex<f64>>,
    pub estimator_poles: Vec<Complex<f64>>,
    /// The chapter's checks on the design (section 1.3.4.3).
    pub checks: LqgChecks,
}

/// What the chapter asks of an LQG design: its peak sensitivity with the loop broken at the
/// plant input (designs with peaks of 20-50 are fragile: the estimator destroys the LQR's
/// guaranteed margins), and estimator poles about twice as fast as the regulator's.
#[derive(Debug, Clone, PartialEq)]
pub struct LqgChecks {
    /// sup_w sigma_max((I + K(jw) G(jw))^-1), K the compensator, G the plant.
    pub input_peak_sensitivity: f64,
    /// Where that peak is [rad/s].
    pub w_peak: f64,
    /// Decay rate of the slowest estimator pole over that of the slowest regulator pole.
    pub estimator_speed_ratio: f64,
    /// One line per check that fails, naming the check and the number.
    pub warnings: Vec<String>,
}

/// The frequencies a loop with these poles and zeros acts over [rad/s]: two decades beyond
/// the smallest and the largest nonzero magnitude (and beyond 1 rad/s either way).
fn frequency_span(roots: &[Complex<f64>]) -> (f64, f64) {
    let hi = roots
        .iter()
        .map(|r| r.norm())
        .filter(|x| x.is_finite())
        .fold(1.0f64, f64::max)
        * 100.0;
    // Roots more than MAX_DECADES below the fastest are integrators as far as any grid can
    // tell (a root at 1e-320 would ask for 300 decades).
    let floor = hi * 10f64.powi(-MAX_DECADES);
    let lo = (roots
        .iter()
        .map(|r| r.norm())
        .filter(|x| *x > floor)
        .fold(1.0f64, f64::min)
        / 100.0)
        .max(floor);
    (lo, hi)
}

/// The widest frequency span the LQR / LQG loop checks grid [decades].
const MAX_DECADES: i32 = 12;

/// Peak sensitivity above which the chapter calls an LQG design fragile.
pub const FRAGILE_PEAK: f64 = 20.0;

/// Runs the chapter's LQG checks on plant (A, B, C) and compensator xc' = Ac xc + Bc y,
/// u = -Cc xc, with the regulator and estimator poles they came from.
pub fn lqg_checks(
    (a, b, c): (&DMatrix<f64>, &DMatrix<f64>, &DMatrix<f64>),
    (ac, bc, cc): (&DMatrix<f64>, &DMatrix<f64>, &DMatrix<f64>),
    regulator_poles: &[Complex<f64>],
    estimator_poles: &[Complex<f64>],
) -> Result<LqgChecks> {
    use super::c2d::Ss;
    let m = b.ncols();
    let g = Ss::new(
        a.clone(),
        b.clone(),
        c.clone(),
        DMatrix::zeros(c.nrows(), m),
        None,
    )?;
    let k = Ss::new(
        ac.clone(),
        bc.clone(),
        cc.clone(),
        DMatrix::zeros(m, c.nrows()),
        None,
    )?;
    let mut roots = eig(a)?;
    roots.extend(eig(ac)?);
    roots.extend(regulator_poles);
    roots.extend(estimator_poles);
    let (peak, w_peak) = input_peak_sensitivity(&g, &k, &roots);
    let slowest = |p: &[Complex<f64>]| p.iter().map(|z| -z.re).fold(f64::INFINITY, f64::min);
    let ratio = slowest(estimator_poles) / slowest(regulator_poles);
    let mut warnings = vec![];
    if peak > FRAGILE_PEAK {
        warnings.push(format!(
            "LQG input peak sensitivity {peak:.1} at {w_peak:.3} rad/s is above {FRAGILE_PEAK}: a fragile design (chapter 1.3.4.3); a small gain or phase change at the plant input destabilises it"
        ));
    }
    if ratio < 2.0 {
        warnings.push(format!(
            "the slowest estimator pole decays {ratio:.2}x as fast as the slowest regulator pole; the chapter places estimator poles about 2x faster (raise the process noise or lower the sensor noise)"
        ));
    }
    Ok(LqgChecks {
        input_peak_sensitivity: peak,
        w_peak,
        estimator_speed_ratio: ratio,
        warnings,
    })
}

/// The supremum over w of sigma_max of the input sensitivity (I + K G)^-1 of the loop `k`
/// `g`, and where it is; `roots` (every pole of the plant, compensator, regulator and
/// estimator) set the frequencies searched.
fn input_peak_sensitivity(
    g: &super::c2d::Ss,
    k: &super::c2d::Ss,
    roots: &[Complex<f64>],
) -> (f64, f64) {
    use super::analysis::freqresp_ss;
    let m = g.b.ncols();
    let (lo, hi) = frequency_span(roots);
    // sigma_max of the input sensitivity at w; poles on the axis (integrators) make the loop
    // gain infinite there, where S is 0.
    let s_at = |w: f64| -> f64 {
        let s = Complex::new(0.0, w);
        match (freqresp_ss(k, s), freqresp_ss(g, s)) {
            (Ok(kw), Ok(gw)) => {
                let rd = DMatrix::<Complex<f64>>::identity(m, m) + kw * gw;
                if rd.iter().any(|z| !(z.re.is_finite() && z.im.is_finite())) {
                    return 0.0; // an overflowing point says nothing either
                }
                let sv = rd.svd(false, false).singular_values;
                let smin = sv.iter().copied().fold(f64::INFINITY, f64::min);
                let smax = sv.iter().copied().fold(0.0, f64::max);
                // Near an integrator's pole the loop gain is huge and I + K G loses its
                // small singular value to rounding: such points say nothing.
                if smin > 1e-12 * smax && smax.is_finite() {
                    1.0 / smin
                } else {
                    0.0
                }
            }
            _ => 0.0,
        }
    };
    // 1000 points per decade, then each of the five highest local maxima refined by a
    // golden-section search between its neighbours (a peak as sharp as Doyle's example is
    // narrower than the grid step).
    let n = ((hi / lo).log10() * 1000.0).ceil() as usize + 2;
    let ws = super::analysis::logspace(lo.log10(), hi.log10(), n);
    let vs: Vec<f64> = ws.iter().map(|w| s_at(*w)).collect();
    let mut maxima: Vec<usize> = (0..n)
        .filter(|&i| (i == 0 || vs[i] >= vs[i - 1]) && (i + 1 == n || vs[i] >= vs[i + 1]))
        .collect();
    maxima.sort_by(|x, y| vs[*y].total_cmp(&vs[*x]));
    let gr = (5f64.sqrt() - 1.0) / 2.0;
    // The supremum may be at DC (w = 0 is not on the logarithmic grid), unless a pole sits
    // there (an integrator makes the loop gain infinite and S zero at DC).
    let at_origin = roots.iter().any(|r| r.norm() <= 1e-9 * hi);
    let (mut peak, mut w_peak) = if at_origin {
        (0.0, 0.0)
    } else {
        (s_at(0.0), 0.0)
    };
    for &i in maxima.iter().take(5) {
        let (mut x0, mut x1) = (ws[i.saturating_sub(1)].ln(), ws[(i + 1).min(n - 1)].ln());
        for _ in 0..100 {
            let (p1, p2) = (x1 - gr * (x1 - x0), x0 + gr * (x1 - x0));
            if s_at(p1.exp()) > s_at(p2.exp()) {
                x1 = p2;
            } else {
                x0 = p1;
            }
        }
        let w = (0.5 * (x0 + x1)).exp();
        for (wv, v) in [(w, s_at(w)), (ws[i], vs[i])] {
            if v > peak {
                peak = v;
                w_peak = wv;
            }
        }
    }
    (peak, w_peak)
}

/// The loop of a state feedback u = -K x broken at one input channel, the others closed:
/// (A - B_o K_o, b_i, k_i) for each input i. For an LQR with diagonal R each has
/// |1 + L_i(jw)| >= 1, hence at least 60 deg of phase margin and a gain margin of [1/2, inf)
/// (chapter 1.3.4.2).
pub fn channel_loops(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> Result<Vec<super::c2d::Ss>> {
    let m = b.ncols();
    (0..m)
        .map(|i| {
            let mut bo = b.clone();
            bo.column_mut(i).fill(0.0);
            let ai = a - &bo * k;
            super::c2d::Ss::new(
                ai,
                b.columns(i, 1).into_owned(),
                k.rows(i, 1).into_owned(),
                DMatrix::zeros(1, 1),
                None,
            )
        })
        .collect()
}

/// Per input channel of u = -K x: min over w of |1 + L_i(jw)| and the smallest phase margin
/// over its gain crossovers [deg] (inf when |L_i| never crosses 1), on a grid of 200 points
/// per decade over two decades beyond the loop's poles, each crossover refined by bisection.
pub fn channel_margins(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> Result<Vec<(f64, f64)>> {
    use super::analysis::{freqresp_ss, logspace};
    let mut out = vec![];
    for sys in channel_loops(a, b, k)? {
        let (lo, hi) = frequency_span(&eig(&sys.a)?);
        let l = |w: f64| {
            freqresp_ss(&sys, Complex::new(0.0, w))
                .map(|m| m[(0, 0)])
                .unwrap_or(Complex::new(f64::INFINITY, 0.0))
        };
        let ws = logspace(
            lo.log10(),
            hi.log10(),
            ((hi / lo).log10() * 200.0) as usize + 2,
        );
        let mut rd = f64::INFINITY;
        let mut pm = f64::INFINITY;
        for k in 0..ws.len() {
            rd = rd.min((l(ws[k]) + 1.0).norm());
            if k > 0 && (l(ws[k - 1]).norm() > 1.0) != (l(ws[k]).norm() > 1.0) {
                let (mut x0, mut x1) = (ws[k - 1], ws[k]);
                for _ in 0..100 {
                    let xm = (x0 * x1).sqrt();
                    if (l(xm).norm() > 1.0) == (l(x0).norm() > 1.0) {
                        x0 = xm;
                    } else {
                        x1 = xm;
                    }
                }
                let p = l((x0 * x1).sqrt()).arg().to_degrees().rem_euclid(360.0) - 180.0;
                pm = pm.min(p.abs());
            }
        }
        out.push((rd, pm));
    }
    Ok(out)
}

/// LQG from regulator weights (Q, R) and noise intensities (QN on G, RN).
#[allow(clippy::too_many_arguments)]
pub fn lqg(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    g: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    rn: &DMatrix<f64>,
) -> Result<Lqg> {
    let reg = lqr(a, b, q, r)?;
    let est = lqe(a, g, c, qn, rn)?;
    let (k, l) = (reg.k, est.l);
    let ac = a - b * &k - &l * c; // (1.94)
    let checks = lqg_checks((a, b, c), (&ac, &l, &k), &reg.poles, &est.poles)?;
    let n = a.nrows();
    let mut cl = DMatrix::zeros(2 * n, 2 * n);
    cl.view_mut((0, 0), (n, n)).copy_from(a);
    cl.view_mut((0, n), (n, n)).copy_from(&(-(b * &k)));
    cl.view_mut((n, 0), (n, n)).copy_from(&(&l * c));
    cl.view_mut((n, n), (n, n)).copy_from(&ac); // (1.92)
    Ok(Lqg {
        closed_loop_poles: eig(&cl)?,
        regulator_poles: reg.poles,
        estimator_poles: est.poles,
        checks,
        bc: l.clone(),
        cc: k.clone(),
        ac,
        k,
        l,
    })
}

/// One step of the continuous covariance equation (1.87),
/// Qe' = A Qe + Qe A' + B_w Rww B_w' - Qe C' Rvv^-1 C Qe, by RK4 over `dt` (the time-varying
/// Kalman filter); it converges to `lqe`'s P.
pub fn covariance_step(
    a: &DMatrix<f64>,
    bw_rww_bw: &DMatrix<f64>,
    c: &DMatrix<f64>,
    rvv_inv: &DMatrix<f64>,
    qe: &DMatrix<f64>,
    dt: f64,
) -> DMatrix<f64> {
    let f = |p: &DMatrix<f64>| {
        a * p + p * a.transpose() + bw_rww_bw - p * c.transpose() * rvv_inv * c * p
    };
    let k1 = f(qe);
    let k2 = f(&(qe + &k1 * (dt / 2.0)));
    let k3 = f(&(qe + &k2 * (dt / 2.0)));
    let k4 = f(&(qe + &k3 * dt));
    let p = qe + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
    (&p + p.transpose()) * 0.5
}

/// The discrete Kalman filter's covariance recursion, predictor form:
/// P+ = A P A' + G Q G' - A P C' (C P C' + R)^-1 C P A'; converges to `dlqe`'s P.
pub fn dcovariance_step(
    a: &DMatrix<f64>,
    gqg: &DMatrix<f64>,
    c: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<DMatrix<f64>> {
    let s = c * p * c.transpose() + r;
    let k = s
        .lu()
        .solve(&(c * p * a.transpose()))
        .ok_or_else(|| DesignError::Invalid("C P C' + R is singular".into()))?;
    let pn = a * p * a.transpose() + gqg - a * p * c.transpose() * k;
    Ok((&pn + pn.transpose()) * 0.5)
}
