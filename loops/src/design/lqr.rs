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
