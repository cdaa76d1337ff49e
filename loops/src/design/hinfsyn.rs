//! H-infinity synthesis (chapter 1.3.4.4): the central controller by gamma-iteration on two
//! Riccati equations, and the mixed-sensitivity set-up of Figure 1.14 (1.95-1.100).
//!
//! The chapter's formulas (1.105-1.107) assume D11 = 0, D12' [C1 D12] = [0 I] and
//! [B1; D21] D21' = [0; I]. Its own mixed-sensitivity example has D11 != 0 (W_s is biproper),
//! so this implements the general solution (Zhou, Doyle & Glover, Robust and Optimal Control,
//! Theorem 17.1): the plant is first normalised so that D12 = [0; I] and D21 = [0 I] (an
//! orthogonal change of z and w coordinates and a scaling of u and y, which leave the norm
//! unchanged), then the X and Y Riccati equations carry D11 in their R matrices, and the
//! central controller's D-matrix is nonzero. With D11 = 0 and the chapter's assumptions this
//! reduces to (1.105-1.107). Each assumption is checked and named when it fails.

use nalgebra::DMatrix;

use super::analysis::Tf;
use super::c2d::Ss;
use super::hinf::hinfnorm;
use super::linalg::{eig, rank, spectral_radius};
use super::riccati::{care_g, check_detectable, check_stabilisable};
use super::{check_shape, DesignError, Result};

/// A generalised plant P = [A, B1, B2; C1, D11, D12; C2, D21, D22] (1.104).
#[derive(Debug, Clone)]
pub struct Plant {
    pub a: DMatrix<f64>,
    pub b1: DMatrix<f64>,
    pub b2: DMatrix<f64>,
    pub c1: DMatrix<f64>,
    pub c2: DMatrix<f64>,
    pub d11: DMatrix<f64>,
    pub d12: DMatrix<f64>,
    pub d21: DMatrix<f64>,
    pub d22: DMatrix<f64>,
}

impl Plant {
    /// Checks the partition shapes.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        a: DMatrix<f64>,
        b1: DMatrix<f64>,
        b2: DMatrix<f64>,
        c1: DMatrix<f64>,
        c2: DMatrix<f64>,
        d11: DMatrix<f64>,
        d12: DMatrix<f64>,
        d21: DMatrix<f64>,
        d22: DMatrix<f64>,
    ) -> Result<Plant> {
        let n = a.nrows();
        check_shape(&a, "A", n, n)?;
        let (m1, m2, p1, p2) = (b1.ncols(), b2.ncols(), c1.nrows(), c2.nrows());
        check_shape(&b1, "B1", n, m1)?;
        check_shape(&b2, "B2", n, m2)?;
        check_shape(&c1, "C1", p1, n)?;
        check_shape(&c2, "C2", p2, n)?;
        check_shape(&d11, "D11", p1, m1)?;
        check_shape(&d12, "D12", p1, m2)?;
        check_shape(&d21, "D21", p2, m1)?;
        check_shape(&d22, "D22", p2, m2)?;
        if m2 == 0 || p2 == 0 {
            return Err(DesignError::Invalid(
                "the plant needs at least one control input (ncon) and one measurement (nmeas)"
                    .into(),
            ));
        }
        Ok(Plant {
            a,
            b1,
            b2,
            c1,
            c2,
            d11,
            d12,
            d21,
            d22,
        })
    }

    /// From a partitioned (A, B, C, D) with the last `ncon` inputs and `nmeas` outputs the
    /// control and measurement channels.
    pub fn from_partitioned(sys: &Ss, nmeas: usize, ncon: usize) -> Result<Plant> {
        let (m, p) = (sys.b.ncols(), sys.c.nrows());
        if ncon == 0 || nmeas == 0 || ncon >= m || nmeas >= p {
            return Err(DesignError::Invalid(format!("nmeas = {nmeas}, ncon = {ncon}: need 0 < ncon < {m} inputs and 0 < nmeas < {p} outputs")));
        }
        let (m1, p1) = (m - ncon, p - nmeas);
        Plant::new(
            sys.a.clone(),
            sys.b.columns(0, m1).into_owned(),
            sys.b.columns(m1, ncon).into_owned(),
            sys.c.rows(0, p1).into_owned(),
            sys.c.rows(p1, nmeas).into_owned(),
            sys.d.view((0, 0), (p1, m1)).into_owned(),
            sys.d.view((0, m1), (p1, ncon)).into_owned(),
            sys.d.view((p1, 0), (nmeas, m1)).into_owned(),
            sys.d.view((p1, m1), (nmeas, ncon)).into_owned(),
        )
    }
}

/// The result of `hinfsyn`.
#[derive(Debug, Clone)]
pub struct Hinfsyn {
    /// The controller u = K y.
    pub k: Ss,
    /// The level the controller was built for (slightly above `gamma_opt`).
    pub gamma: f64,
    /// The smallest feasible level found by the bisection.
    pub gamma_opt: f64,
    /// ||F_l(P, K)||inf, computed.
    pub closed_loop_norm: f64,
    pub closed_loop_poles: Vec<nalgebra::Complex<f64>>,
    pub bisection_steps: usize,
}

/// The lower LFT F_l(P, K) (1.104) as a state-space system.
pub fn lft(p: &Plant, k: &Ss) -> Result<Ss> {
    let (n, nk) = (p.a.nrows(), k.a.nrows());
    let (m2, p2) = (p.b2.ncols(), p.c2.nrows());
    let im = DMatrix::<f64>::identity(m2, m2);
    let ip = DMatrix::<f64>::identity(p2, p2);
    let nm = (&im - &k.d * &p.d22).try_inverse().ok_or_else(|| {
        DesignError::Invalid("the loop is not well posed: I - DK D22 is singular".into())
    })?;
    let mm = (&ip - &p.d22 * &k.d).try_inverse().ok_or_else(|| {
        DesignError::Invalid("the loop is not well posed: I - D22 DK is singular".into())
    })?;
    let mut a = DMatrix::zeros(n + nk, n + nk);
    a.view_mut((0, 0), (n, n))
        .copy_from(&(&p.a + &p.b2 * &nm * &k.d * &p.c2));
    a.view_mut((0, n), (n, nk)).copy_from(&(&p.b2 * &nm * &k.c));
    a.view_mut((n, 0), (nk, n)).copy_from(&(&k.b * &mm * &p.c2));
    a.view_mut((n, n), (nk, nk))
        .copy_from(&(&k.a + &k.b * &mm * &p.d22 * &k.c));
    let mut b = DMatrix::zeros(n + nk, p.b1.ncols());
    b.view_mut((0, 0), (n, p.b1.ncols()))
        .copy_from(&(&p.b1 + &p.b2 * &nm * &k.d * &p.d21));
    b.view_mut((n, 0), (nk, p.b1.ncols()))
        .copy_from(&(&k.b * &mm * &p.d21));
    let mut c = DMatrix::zeros(p.c1.nrows(), n + nk);
    c.view_mut((0, 0), (p.c1.nrows(), n))
        .copy_from(&(&p.c1 + &p.d12 * &nm * &k.d * &p.c2));
    c.view_mut((0, n), (p.c1.nrows(), nk))
        .copy_from(&(&p.d12 * &nm * &k.c));
    let d = &p.d11 + &p.d12 * &nm * &k.d * &p.d21;
    Ss::new(a, b, c, d, None)
}

fn smax(m: &DMatrix<f64>) -> f64 {
    if m.is_empty() {
        0.0
    } else if m.iter().any(|x| !x.is_finite()) {
        f64::INFINITY
    } else {
        m.clone().svd(false, false).singular_values.max()
    }
}

/// The normalised plant and the scalings back: u = ru * u~, y~ = ry * y.
struct Normalised {
    p: Plant,
    ru: DMatrix<f64>,
    ry: DMatrix<f64>,
}

fn normalise(p: &Plant) -> Result<Normalised> {
    let (m2, p2) = (p.b2.ncols(), p.c2.nrows());
    let (p1, m1) = (p.c1.nrows(), p.b1.ncols());
    let (r12, r21) = (rank(&p.d12)?, rank(&p.d21)?);
    if r12 < m2 || p1 < m2 {
        return Err(DesignError::Assumption {
            which: "A2 (D12 full column rank)".into(),
            why: format!(
                "D12 ({p1}x{m2}) has rank {r12}: every control input must be penalised in z"
            ),
        });
    }
    if r21 < p2 || m1 < p2 {
        return Err(DesignError::Assumption {
            which: "A2 (D21 full row rank)".into(),
            why: format!(
                "D21 ({p2}x{m1}) has rank {r21}: every measurement must be corrupted by some w"
            ),
        });
    }
    // D12 = Q [R; 0]: theta_z = [Q2 Q1] gives theta_z' D12 R^-1 = [0; I].
    let (q, r) = (full_q(&p.d12), p.d12.clone().qr().r());
    let theta_z = hstack(
        &q.columns(m2, p1 - m2).into_owned(),
        &q.columns(0, m2).into_owned(),
    );
    let ru = r
        .try_inverse()
        .ok_or_else(|| DesignError::Invalid("D12 is rank deficient".into()))?;
    // D21' = Q [R; 0]: theta_w = [Q2 Q1], ry = R'^-1 gives ry D21 theta_w = [0 I].
    let (q, r) = (full_q(&p.d21.transpose()), p.d21.transpose().qr().r());
    let theta_w = hstack(
        &q.columns(p2, m1 - p2).into_owned(),
        &q.columns(0, p2).into_owned(),
    );
    let ry = r
        .transpose()
        .try_inverse()
        .ok_or_else(|| DesignError::Invalid("D21 is rank deficient".into()))?;
    let np = Plant {
        a: p.a.clone(),
        b1: &p.b1 * &theta_w,
        b2: &p.b2 * &ru,
        c1: theta_z.transpose() * &p.c1,
        c2: &ry * &p.c2,
        d11: theta_z.transpose() * &p.d11 * &theta_w,
        d12: theta_z.transpose() * &p.d12 * &ru,
        d21: &ry * &p.d21 * &theta_w,
        d22: &ry * &p.d22 * &ru,
    };
    Ok(Normalised { p: np, ru, ry })
}

/// The full orthogonal Q (n x n) of a QR of the n x k matrix m: Householder QR of [m, I]
/// keeps m's factor in its first k columns and completes them to an orthogonal basis.
fn full_q(m: &DMatrix<f64>) -> DMatrix<f64> {
    let n = m.nrows();
    hstack(m, &DMatrix::<f64>::identity(n, n)).qr().q()
}

fn hstack(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(a.nrows(), a.ncols() + b.ncols());
    m.view_mut((0, 0), (a.nrows(), a.ncols())).copy_from(a);
    m.view_mut((0, a.ncols()), (b.nrows(), b.ncols()))
        .copy_from(b);
    m
}

fn vstack(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    hstack(&a.transpose(), &b.transpose()).transpose()
}

/// X and Y and the gains at level gamma (normalised plant), or why gamma is infeasible.
struct Level {
    x: DMatrix<f64>,
    y: DMatrix<f64>,
    f: DMatrix<f64>,
    l: DMatrix<f64>,
}

fn blk_gamma(dim: usize, first: usize, gamma: f64) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(dim, dim);
    for i in 0..first {
        m[(i, i)] = gamma * gamma;
    }
    m
}

fn level(p: &Plant, gamma: f64) -> std::result::Result<Level, String> {
    let (m1, m2, p1, p2) = (p.b1.ncols(), p.b2.ncols(), p.c1.nrows(), p.c2.nrows());
    let n = p.a.nrows();
    // D1. = [D11 D12], R = D1.' D1. - [g^2 I 0; 0 0].
    let d1 = hstack(&p.d11, &p.d12);
    let r = d1.transpose() * &d1 - blk_gamma(m1 + m2, m1, gamma);
    let ri = r.try_inverse().ok_or("R is singular")?;
    let b = hstack(&p.b1, &p.b2);
    let ax = &p.a - &b * &ri * d1.transpose() * &p.c1;
    let gx = &b * &ri * b.transpose();
    let qx =
        p.c1.transpose() * (DMatrix::<f64>::identity(p1, p1) - &d1 * &ri * d1.transpose()) * &p.c1;
    let xr = care_g(&ax, &gx, &qx, None).map_err(|e| format!("X: {e}"))?;
    if xr.residual > 1e-8 {
        return Err(format!(
            "X: the Riccati solution is inaccurate (relative residual {:.1e})",
            xr.residual
        ));
    }
    let x = xr.x;
    // D.1 = [D11; D21], R~ = D.1 D.1' - [g^2 I 0; 0 0].
    let dd = vstack(&p.d11, &p.d21);
    let rt = &dd * dd.transpose() - blk_gamma(p1 + p2, p1, gamma);
    let rti = rt.try_inverse().ok_or("R~ is singular")?;
    let c = vstack(&p.c1, &p.c2);
    let ay = p.a.transpose() - c.transpose() * &rti * &dd * p.b1.transpose();
    let gy = c.transpose() * &rti * &c;
    let qy =
        &p.b1 * (DMatrix::<f64>::identity(m1, m1) - dd.transpose() * &rti * &dd) * p.b1.transpose();
    let yr = care_g(&ay, &gy, &qy, None).map_err(|e| format!("Y: {e}"))?;
    if yr.residual > 1e-8 {
        return Err(format!(
            "Y: the Riccati solution is inaccurate (relative residual {:.1e})",
            yr.residual
        ));
    }
    let y = yr.x;
    // Semidefiniteness relative to each matrix's own size.
    if x.clone().symmetric_eigen().eigenvalues.min() < -1e-7 * x.norm() - 1e-12 {
        return Err("X is not positive semidefinite".into());
    }
    if y.clone().symmetric_eigen().eigenvalues.min() < -1e-7 * y.norm() - 1e-12 {
        return Err("Y is not positive semidefinite".into());
    }
    let rho = spectral_radius(&(&x * &y)).map_err(|e| e.to_string())?;
    if rho >= gamma * gamma * (1.0 - 1e-9) {
        return Err(format!("rho(X Y) = {rho:.4e} is not below gamma^2"));
    }
    let f = -(&ri * (d1.transpose() * &p.c1 + b.transpose() * &x));
    let l = -((&p.b1 * dd.transpose() + &y * c.transpose()) * &rti);
    let _ = n;
    Ok(Level { x, y, f, l })
}

fn controller(p: &Plant, g: f64, lv: &Level) -> Result<Ss> {
    let (m1, m2, p1, p2) = (p.b1.ncols(), p.b2.ncols(), p.c1.nrows(), p.c2.nrows());
    let n = p.a.nrows();
    let (r1, c1) = (p1 - m2, m1 - p2); // sizes of D1111
    let d1111 = p.d11.view((0, 0), (r1, c1)).into_owned();
    let d1112 = p.d11.view((0, c1), (r1, p2)).into_owned();
    let d1121 = p.d11.view((r1, 0), (m2, c1)).into_owned();
    let d1122 = p.d11.view((r1, c1), (m2, p2)).into_owned();
    let g2 = g * g;
    let inv = |m: DMatrix<f64>, what: &str| {
        m.try_inverse()
            .ok_or_else(|| DesignError::Invalid(format!("{what} is singular at gamma = {g}")))
    };
    let a1 = inv(
        DMatrix::<f64>::identity(r1, r1) * g2 - &d1111 * d1111.transpose(),
        "g^2 I - D1111 D1111'",
    )?;
    let a2 = inv(
        DMatrix::<f64>::identity(c1, c1) * g2 - d1111.transpose() * &d1111,
        "g^2 I - D1111' D1111",
    )?;
    let dh11 = -(&d1121 * d1111.transpose() * &a1 * &d1112) - &d1122;
    let chol = |m: DMatrix<f64>, what: &str| {
        m.cholesky().map(|c| c.l()).ok_or_else(|| {
            DesignError::Invalid(format!("{what} is not positive definite at gamma = {g}"))
        })
    };
    let dh12 = chol(
        DMatrix::<f64>::identity(m2, m2) - &d1121 * &a2 * d1121.transpose(),
        "I - D1121 (g^2 I - D1111' D1111)^-1 D1121'",
    )?;
    let dh21 = chol(
        DMatrix::<f64>::identity(p2, p2) - d1112.transpose() * &a1 * &d1112,
        "I - D1112' (g^2 I - D1111 D1111')^-1 D1112",
    )?
    .transpose();
    // F = [F1; F2] with F1 = [F11; F12] (rows m1 - p2, p2); L = [L1 L2], L1 = [L11 L12].
    let f2 = lv.f.rows(m1, m2).into_owned();
    let f12 = lv.f.rows(c1, p2).into_owned();
    let l2 = lv.l.columns(p1, p2).into_owned();
    let l12 = lv.l.columns(r1, m2).into_owned();
    let z = inv(
        DMatrix::<f64>::identity(n, n) - &lv.y * &lv.x / g2,
        "I - Y X / gamma^2",
    )?;
    let dh12i = inv(dh12.clone(), "D^12")?;
    let dh21i = inv(dh21.clone(), "D^21")?;
    let bh2 = &z * (&p.b2 + &l12) * &dh12;
    let ch2 = -(&dh21 * (&p.c2 + &f12));
    let bh1 = -(&z * &l2) + &bh2 * &dh12i * &dh11;
    let ch1 = &f2 + &dh11 * &dh21i * &ch2;
    let b = hstack(&p.b1, &p.b2);
    let ah = &p.a + &b * &lv.f + &bh1 * &dh21i * &ch2;
    let k = Ss::new(ah, bh1, ch1, dh11, None)?;
    // D22 != 0: K(I + D22 K)^-1 in state space.
    if p.d22.iter().all(|v| *v == 0.0) {
        return Ok(k);
    }
    let w = inv(
        DMatrix::<f64>::identity(p2, p2) + &p.d22 * &k.d,
        "I + D22 DK",
    )?;
    let ak = &k.a - &k.b * &w * &p.d22 * &k.c;
    let bk = &k.b * &w;
    let ck = (DMatrix::<f64>::identity(m2, m2) - &k.d * &w * &p.d22) * &k.c;
    let dk = &k.d * &w;
    Ss::new(ak, bk, ck, dk, None)
}

/// Central H-infinity controller for `p` by bisection on gamma (relative tolerance `tol`),
/// built at gamma_opt (1 + `margin`) (e.g. 0.01: slightly suboptimal, well conditioned).
pub fn hinfsyn(p: &Plant, tol: f64, margin: f64) -> Result<Hinfsyn> {
    let nz = checked_and_scaled(p)?;
    let q = &nz.p;
    let lb = gamma_lower_bound(q)?;
    let (mut hi, mut steps) = feasible_level(q, lb)?;
    let mut lo = lb * (1.0 + 1e-9);
    while hi / lo - 1.0 > tol {
        steps += 1;
        let mid = (lo * hi).sqrt();
        if level(q, mid).is_ok() {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    let (gamma, lv) = backed_off(q, hi, margin)?;
    let kn = controller(q, gamma, &lv)?;
    // Back to the original coordinates: u = ru u~, y~ = ry y.
    let k = Ss::new(
        kn.a.clone(),
        &kn.b * &nz.ry,
        &nz.ru * &kn.c,
        &nz.ru * &kn.d * &nz.ry,
        None,
    )?;
    let cl = lft(p, &k)?;
    let closed_loop_poles = eig(&cl.a)?;
    if closed_loop_poles.iter().any(|l| l.re >= 0.0) {
        return Err(DesignError::NoConvergence {
            what: "hinfsyn".into(),
            why: "the central controller does not stabilise the closed loop (numerical trouble near the optimum: raise the margin)".into(),
        });
    }
    let closed_loop_norm = hinfnorm(&cl, 1e-9)?.gamma;
    Ok(Hinfsyn {
        k,
        gamma,
        gamma_opt: hi,
        closed_loop_norm,
        closed_loop_poles,
        bisection_steps: steps,
    })
}

/// `p` checked against assumption A1 and scaled so that D12 and D21 are normalised
/// (refused when the scaling leaves a non-finite entry).
fn checked_and_scaled(p: &Plant) -> Result<Normalised> {
    if p.a.nrows() == 0 {
        return Err(DesignError::Invalid(
            "hinfsyn: the generalised plant has no states (plant and weights all static): there is no dynamic controller to synthesise; give a plant or weight with dynamics".into(),
        ));
    }
    check_stabilisable(&p.a, &p.b2, "B2", true).map_err(|e| DesignError::Assumption {
        which: "A1 ((A, B2) stabilisable)".into(),
        why: e.to_string(),
    })?;
    check_detectable(&p.a, &p.c2, "C2", true).map_err(|e| DesignError::Assumption {
        which: "A1 ((A, C2) detectable)".into(),
        why: e.to_string(),
    })?;
    let nz = normalise(p)?;
    let q = &nz.p;
    let all = [
        &q.a, &q.b1, &q.b2, &q.c1, &q.c2, &q.d11, &q.d12, &q.d21, &q.d22,
    ];
    if all.iter().any(|m| m.iter().any(|x| !x.is_finite())) {
        return Err(DesignError::Invalid(
            "hinfsyn: the plant (after scaling D12 and D21) has non-finite entries; rescale its weights"
                .into(),
        ));
    }
    Ok(nz)
}

/// The lower bound on gamma that D11 sets, of the scaled plant `q`.
fn gamma_lower_bound(q: &Plant) -> Result<f64> {
    let (m1, m2, p1, p2) = (q.b1.ncols(), q.b2.ncols(), q.c1.nrows(), q.c2.nrows());
    let d1111 = q.d11.view((0, 0), (p1 - m2, m1 - p2)).into_owned();
    let d1112 = q.d11.view((0, m1 - p2), (p1 - m2, p2)).into_owned();
    let d1121 = q.d11.view((p1 - m2, 0), (m2, m1 - p2)).into_owned();
    let lb = smax(&hstack(&d1111, &d1112))
        .max(smax(&vstack(&d1111, &d1121)))
        .max(1e-12);
    if !lb.is_finite() || lb > 1e150 {
        return Err(DesignError::Invalid(format!(
            "hinfsyn: the lower bound on gamma from D11 is {lb:e}; the weights are far out of scale (rescale them)"
        )));
    }
    Ok(lb)
}

/// A feasible level above `lb`, found by growing gamma, and the steps it took. If even a
/// very large one (where the problem approaches the H2 one) has no stabilising X or Y, P12
/// or P21 has a zero on the imaginary axis: assumption A3 or A4.
fn feasible_level(q: &Plant, lb: f64) -> Result<(f64, usize)> {
    let big = 1e6 * lb.max(1.0);
    let mut hi = (2.0 * lb).max(1e-6);
    let mut steps = 0;
    loop {
        match level(q, hi) {
            Ok(_) => return Ok((hi, steps)),
            // 40 quadruplings span 24 decades: far past `big` from any finite start.
            Err(why) if hi > big || !hi.is_finite() || steps > 40 => {
                let which = if why.starts_with('X') {
                    "A3 ([A - jwI, B2; C1, D12] has full column rank for all w: no zero of P12 on the imaginary axis)"
                } else if why.starts_with('Y') {
                    "A4 ([A - jwI, B1; C2, D21] has full row rank for all w: no zero of P21 on the imaginary axis)"
                } else {
                    "feasibility"
                };
                return Err(DesignError::Assumption {
                    which: which.into(),
                    why: format!("no gamma up to {big:.3e} is feasible: {why}"),
                });
            }
            Err(_) => {
                hi *= 4.0;
                steps += 1;
            }
        }
    }
}

/// The level the controller is built at: gamma_opt (1 + `margin`). Close to the optimum the
/// Riccati equations become ill conditioned; if the requested margin is not enough, back
/// off further (up to twice gamma_opt).
fn backed_off(q: &Plant, gamma_opt: f64, margin: f64) -> Result<(f64, Level)> {
    let mut m = margin.max(1e-6);
    loop {
        let gamma = gamma_opt * (1.0 + m);
        match level(q, gamma) {
            Ok(lv) => return Ok((gamma, lv)),
            Err(why) if m >= 1.0 => {
                return Err(DesignError::NoConvergence {
                    what: "hinfsyn".into(),
                    why: format!("no level between gamma_opt and 2 gamma_opt = {gamma} gives an accurate solution: {why}"),
                })
            }
            Err(_) => m *= 2.0,
        }
    }
}

/// The mixed-sensitivity plant of Figure 1.14: z1 = Ws (r - G u), z2 = Wu u, y = r - G u
/// (1.95-1.100), for SISO G, Ws, Wu (python-control `augw(G, w1=Ws, w2=Wu)`).
pub fn mixsyn_plant(g: &Tf, ws: &Tf, wu: &Tf) -> Result<Plant> {
    let (g, s, u) = (g.to_ss()?, ws.to_ss()?, wu.to_ss()?);
    let (ng, ns, nu) = (g.a.nrows(), s.a.nrows(), u.a.nrows());
    let n = ng + ns + nu;
    let mut a = DMatrix::zeros(n, n);
    a.view_mut((0, 0), (ng, ng)).copy_from(&g.a);
    a.view_mut((ng, 0), (ns, ng)).copy_from(&(-(&s.b * &g.c)));
    a.view_mut((ng, ng), (ns, ns)).copy_from(&s.a);
    a.view_mut((ng + ns, ng + ns), (nu, nu)).copy_from(&u.a);
    let mut b1 = DMatrix::zeros(n, 1);
    b1.view_mut((ng, 0), (ns, 1)).copy_from(&s.b);
    let mut b2 = DMatrix::zeros(n, 1);
    b2.view_mut((0, 0), (ng, 1)).copy_from(&g.b);
    b2.view_mut((ng, 0), (ns, 1)).copy_from(&(-(&s.b * &g.d)));
    b2.view_mut((ng + ns, 0), (nu, 1)).copy_from(&u.b);
    let mut c1 = DMatrix::zeros(2, n);
    c1.view_mut((0, 0), (1, ng)).copy_from(&(-(&s.d * &g.c)));
    c1.view_mut((0, ng), (1, ns)).copy_from(&s.c);
    c1.view_mut((1, ng + ns), (1, nu)).copy_from(&u.c);
    let mut c2 = DMatrix::zeros(1, n);
    c2.view_mut((0, 0), (1, ng)).copy_from(&(-&g.c));
    let d11 = DMatrix::from_row_slice(2, 1, &[s.d[(0, 0)], 0.0]);
    let d12 = DMatrix::from_row_slice(2, 1, &[-(s.d[(0, 0)] * g.d[(0, 0)]), u.d[(0, 0)]]);
    let d21 = DMatrix::from_element(1, 1, 1.0);
    let d22 = DMatrix::from_element(1, 1, -g.d[(0, 0)]);
    Plant::new(a, b1, b2, c1, c2, d11, d12, d21, d22)
}
