//! Algebraic Riccati equations.
//!
//! CARE  A' X + X A - X B R^-1 B' X + Q = 0 (1.78): the matrix sign function of the
//! Hamiltonian [[A, -G], [-Q, -A']] (G = B R^-1 B') with determinant scaling, the stabilising
//! X from its stable invariant subspace, then Newton-Kleinman steps (each a Lyapunov solve)
//! to polish. DARE  X = A' X A - A' X B (R + B' X B)^-1 B' X A + Q: the structured doubling
//! algorithm, polished by Newton (Hewer) steps. Both report the relative residual and refuse
//! unstabilisable (A, B), undetectable (A, Q), R not positive definite and wrong shapes.

use nalgebra::{Complex, DMatrix};

use super::linalg::{check_pd, dlyap, eig, fro, lyap, rank_c, spectral_abscissa, spectral_radius};
use super::{check_shape, check_square, DesignError, Result};

/// A Riccati solution with its quality.
#[derive(Debug, Clone)]
pub struct Riccati {
    /// The stabilising solution.
    pub x: DMatrix<f64>,
    /// Closed-loop eigenvalues (A - B K).
    pub poles: Vec<Complex<f64>>,
    /// ||residual||_F / (sum of the norms of its terms).
    pub residual: f64,
    /// Iterations of the main method and of the polishing.
    pub iterations: (usize, usize),
    /// Condition estimate: ||X||_F ||X^-1||_F (inf when X is singular).
    pub cond: f64,
}

/// Which side of the stability boundary counts as stable.
#[derive(Clone, Copy, PartialEq)]
enum Domain {
    Continuous,
    Discrete,
}

fn unstable(l: Complex<f64>, d: Domain) -> bool {
    match d {
        Domain::Continuous => l.re >= -1e-12,
        Domain::Discrete => l.norm() >= 1.0 - 1e-12,
    }
}

fn fmt_eig(l: Complex<f64>) -> String {
    if l.im.abs() < 1e-12 {
        format!("{:.6}", l.re)
    } else {
        format!("{:.6}{:+.6}j", l.re, l.im)
    }
}

/// PBH test: every eigenvalue of A that is not stable must be reachable through B
/// (`continuous`: Re >= 0 is not stable; discrete: |z| >= 1).
pub fn check_stabilisable(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    bname: &str,
    continuous: bool,
) -> Result<()> {
    let d = if continuous {
        Domain::Continuous
    } else {
        Domain::Discrete
    };
    let n = a.nrows();
    for l in eig(a)? {
        if !unstable(l, d) {
            continue;
        }
        let mut m = DMatrix::<Complex<f64>>::zeros(n, n + b.ncols());
        for i in 0..n {
            for j in 0..n {
                m[(i, j)] =
                    Complex::new(a[(i, j)], 0.0) - if i == j { l } else { Complex::new(0.0, 0.0) };
            }
            for j in 0..b.ncols() {
                m[(i, n + j)] = Complex::new(b[(i, j)], 0.0);
            }
        }
        let r = rank_c(&m)?;
        if r < n {
            return Err(DesignError::NotStabilisable {
                b: bname.into(),
                mode: fmt_eig(l),
                rank: r,
                n,
            });
        }
    }
    Ok(())
}

/// PBH test for detectability of (A, C).
pub fn check_detectable(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    cname: &str,
    continuous: bool,
) -> Result<()> {
    check_stabilisable(&a.transpose(), &c.transpose(), cname, continuous).map_err(|e| match e {
        DesignError::NotStabilisable { mode, rank, n, .. } => DesignError::NotDetectable {
            c: cname.into(),
            mode,
            rank,
            n,
        },
        other => other,
    })
}

/// A square root factor C with C' C = Q for a PSD Q (for the detectability test).
fn psd_root(q: &DMatrix<f64>) -> DMatrix<f64> {
    let e = q.clone().symmetric_eigen();
    let n = q.nrows();
    let mut c = DMatrix::zeros(n, n);
    for k in 0..n {
        let s = e.eigenvalues[k].max(0.0).sqrt();
        for j in 0..n {
            c[(k, j)] = s * e.eigenvectors[(j, k)];
        }
    }
    c
}

fn cond(x: &DMatrix<f64>) -> f64 {
    match x.clone().try_inverse() {
        Some(i) => fro(x) * fro(&i),
        None => f64::INFINITY,
    }
}

fn check_inputs(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<usize> {
    let n = check_square(a, "A")?;
    check_shape(b, "B", n, b.ncols())?;
    if b.ncols() == 0 {
        return Err(DesignError::Invalid("B has no columns".into()));
    }
    let m = b.ncols();
    check_shape(q, "Q", n, n)?;
    check_shape(r, "R", m, m)?;
    check_pd(q, "Q", true)?;
    check_pd(r, "R", false)?;
    Ok(n)
}

/// CARE residual A' X + X A - X G X + Q, relative to its terms.
fn care_residual(a: &DMatrix<f64>, g: &DMatrix<f64>, q: &DMatrix<f64>, x: &DMatrix<f64>) -> f64 {
    let ax = a.transpose() * x;
    let xgx = x * g * x;
    let res = &ax + ax.transpose() - &xgx + q;
    fro(&res) / (2.0 * fro(&ax) + fro(&xgx) + fro(q)).max(f64::MIN_POSITIVE)
}

/// Solves the CARE for the stabilising X (python-control / scipy `care(A, B, Q, R)`).
pub fn care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Riccati> {
    check_inputs(a, b, q, r)?;
    check_detectable_unless_pd(a, q, true)?;
    let r_inv = r
        .clone()
        .try_inverse()
        .ok_or(DesignError::NotPositiveDefinite {
            what: "R".into(),
            semi: false,
        })?;
    let g = b * &r_inv * b.transpose();
    // A stabilising solution proves (A, B) stabilisable; the PBH test (O(n^4): a rank per
    // unstable mode) runs only to explain a failure.
    care_g(a, &g, q, Some((b, &r_inv))).map_err(|e| match check_stabilisable(a, b, "B", true) {
        Err(why) => why,
        Ok(()) => e,
    })
}

/// (A, Q^(1/2)) is observable when Q is positive definite; otherwise the PBH test.
fn check_detectable_unless_pd(a: &DMatrix<f64>, q: &DMatrix<f64>, continuous: bool) -> Result<()> {
    if q.clone().cholesky().is_some() {
        return Ok(());
    }
    check_detectable(a, &psd_root(q), "Q^(1/2)", continuous)
}

/// CARE with G given directly (G = B R^-1 B', possibly indefinite as in H-infinity); the
/// stabilising solution X makes A - G X stable. Used by `care` and the H-infinity code.
pub fn care_g(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
    br: Option<(&DMatrix<f64>, &DMatrix<f64>)>,
) -> Result<Riccati> {
    let n = a.nrows();
    if n == 0 {
        // No states: the empty matrix is the solution (and nalgebra has no SVD of it).
        return Ok(Riccati {
            x: DMatrix::zeros(0, 0),
            poles: vec![],
            residual: 0.0,
            iterations: (0, 0),
            cond: 1.0,
        });
    }
    let (z, iters) = hamiltonian_sign(a, g, q)?;
    let x = care_from_sign(&z, n)?;
    let (x, res, polish) = care_polished(a, g, q, x)?;
    let ac = a - g * &x;
    let poles = eig(&ac)?;
    if poles.iter().any(|l| l.re >= 0.0) {
        return Err(DesignError::NoConvergence {
            what: "the CARE".into(),
            why: "the solution found does not stabilise A - G X".into(),
        });
    }
    let _ = br;
    Ok(Riccati {
        cond: cond(&x),
        x,
        poles,
        residual: res,
        iterations: (iters, polish),
    })
}

/// The sign of the Hamiltonian [A, -G; -Q, -A'] by the Newton iteration with determinant
/// scaling, and the iterations it took.
fn hamiltonian_sign(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, usize)> {
    let n = a.nrows();
    let mut z = DMatrix::<f64>::zeros(2 * n, 2 * n);
    z.view_mut((0, 0), (n, n)).copy_from(a);
    z.view_mut((0, n), (n, n)).copy_from(&(-g));
    z.view_mut((n, 0), (n, n)).copy_from(&(-q));
    z.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));
    let scale = fro(&z).max(1.0);
    let mut iters = 0;
    loop {
        iters += 1;
        let lu = z.clone().lu();
        let det = lu.determinant();
        let zi = lu.try_inverse().ok_or_else(|| DesignError::NoConvergence {
            what: "the CARE".into(),
            why: "the Hamiltonian has eigenvalues on the imaginary axis (no stabilising solution)"
                .into(),
        })?;
        let c = if det.is_finite() && det != 0.0 {
            det.abs().powf(1.0 / (2.0 * n as f64))
        } else {
            1.0
        };
        let zn = (&z / c + &zi * c) * 0.5;
        let delta = fro(&(&zn - &z));
        z = zn;
        if delta <= 1e-13 * fro(&z).max(1.0) || iters >= 100 {
            return Ok((z, iters));
        }
        if !delta.is_finite() || fro(&z) > 1e12 * scale * 1e6 {
            return Err(DesignError::NoConvergence {
                what: "the CARE".into(),
                why:
                    "the matrix sign iteration diverged (eigenvalues on or near the imaginary axis)"
                        .into(),
            });
        }
    }
}

/// X from the sign W of the Hamiltonian: [W12; W22 + I] X = -[W11 + I; W21], by least
/// squares, symmetrised.
fn care_from_sign(z: &DMatrix<f64>, n: usize) -> Result<DMatrix<f64>> {
    let i = DMatrix::<f64>::identity(n, n);
    let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n))
        .copy_from(&z.view((0, n), (n, n)));
    lhs.view_mut((n, 0), (n, n))
        .copy_from(&(z.view((n, n), (n, n)) + &i));
    let mut rhs = DMatrix::<f64>::zeros(2 * n, n);
    rhs.view_mut((0, 0), (n, n))
        .copy_from(&(-(z.view((0, 0), (n, n)) + &i)));
    rhs.view_mut((n, 0), (n, n))
        .copy_from(&(-z.view((n, 0), (n, n))));
    super::linalg::finite_entries(
        lhs.iter().chain(rhs.iter()).copied(),
        "the Riccati solution's least-squares step",
    )?;
    let svd = lhs.svd(true, true);
    let x = svd
        .solve(&rhs, 1e-14)
        .map_err(|e| DesignError::NoConvergence {
            what: "the CARE".into(),
            why: e.to_string(),
        })?;
    Ok((&x + x.transpose()) * 0.5)
}

/// Newton-Kleinman polishing of the CARE's X: (A - G X)' X+ + X+ (A - G X) + Q + X G X = 0,
/// while it lowers the residual; X, its residual and the steps taken.
fn care_polished(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
    mut x: DMatrix<f64>,
) -> Result<(DMatrix<f64>, f64, usize)> {
    let mut polish = 0;
    let mut res = care_residual(a, g, q, &x);
    for _ in 0..20 {
        if res < 1e-14 {
            break;
        }
        let ac = a - g * &x;
        if spectral_abscissa(&ac)? >= 0.0 {
            break;
        }
        let rhs = q + &x * g * &x;
        let xn = lyap(&ac.transpose(), &rhs)?;
        let rn = care_residual(a, g, q, &xn);
        polish += 1;
        if rn >= res {
            break;
        }
        x = xn;
        res = rn;
    }
    Ok((x, res, polish))
}

fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> Result<f64> {
    let axb = a.transpose() * x * b;
    let s = r + b.transpose() * x * b;
    let si = s
        .try_inverse()
        .ok_or_else(|| DesignError::Invalid("R + B' X B is singular".into()))?;
    let axa = a.transpose() * x * a;
    let corr = &axb * si * axb.transpose();
    let res = &axa - &corr + q - x;
    Ok(fro(&res) / (fro(&axa) + fro(&corr) + fro(q) + fro(x)).max(f64::MIN_POSITIVE))
}

/// Solves the DARE for the stabilising X (scipy `solve_discrete_are(A, B, Q, R)`).
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Riccati> {
    let n = check_inputs(a, b, q, r)?;
    check_detectable_unless_pd(a, q, false)?;
    dare_solve(a, b, q, r, n).map_err(|e| match check_stabilisable(a, b, "B", false) {
        Err(why) => why,
        Ok(()) => e,
    })
}

/// The DARE once the inputs are checked (see [`dare`]).
fn dare_solve(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    n: usize,
) -> Result<Riccati> {
    let r_inv = r
        .clone()
        .try_inverse()
        .ok_or(DesignError::NotPositiveDefinite {
            what: "R".into(),
            semi: false,
        })?;
    let (x, iters) = dare_doubling(a, &(b * &r_inv * b.transpose()), q, n)?;
    let (x, res, polish) = dare_polished(a, b, q, r, x)?;
    let s = r + b.transpose() * &x * b;
    let k = s
        .lu()
        .solve(&(b.transpose() * &x * a))
        .ok_or_else(|| DesignError::Invalid("R + B' X B is singular".into()))?;
    let poles = eig(&(a - b * &k))?;
    if poles.iter().any(|l| l.norm() >= 1.0) {
        return Err(DesignError::NoConvergence {
            what: "the DARE".into(),
            why: "the solution found does not stabilise A - B K".into(),
        });
    }
    Ok(Riccati {
        cond: cond(&x),
        x,
        poles,
        residual: res,
        iterations: (iters, polish),
    })
}

/// The structured doubling for the DARE (G = B R^-1 B', H = Q), and the iterations it took.
fn dare_doubling(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
    n: usize,
) -> Result<(DMatrix<f64>, usize)> {
    let i = DMatrix::<f64>::identity(n, n);
    let (mut ak, mut gk, mut hk) = (a.clone(), g.clone(), q.clone());
    let mut iters = 0;
    loop {
        iters += 1;
        let w = (&i + &gk * &hk)
            .try_inverse()
            .ok_or_else(|| DesignError::NoConvergence {
                what: "the DARE".into(),
                why: "I + G H became singular in the doubling".into(),
            })?;
        let a1 = &ak * &w * &ak;
        let g1 = &gk + &ak * &w * &gk * ak.transpose();
        let h1 = &hk + ak.transpose() * &hk * &w * &ak;
        let delta = fro(&(&h1 - &hk));
        ak = a1;
        gk = (&g1 + g1.transpose()) * 0.5;
        hk = (&h1 + h1.transpose()) * 0.5;
        if delta <= 1e-14 * fro(&hk).max(1.0) {
            return Ok((hk, iters));
        }
        if iters >= 100 || !delta.is_finite() {
            return Err(DesignError::NoConvergence {
                what: "the DARE".into(),
                why: "the doubling did not converge (eigenvalues on or near the unit circle)"
                    .into(),
            });
        }
    }
}

/// Newton (Hewer) polishing of the DARE's X while it lowers the residual; X, its residual
/// and the steps taken.
fn dare_polished(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    mut x: DMatrix<f64>,
) -> Result<(DMatrix<f64>, f64, usize)> {
    let mut res = dare_residual(a, b, q, r, &x)?;
    let mut polish = 0;
    for _ in 0..20 {
        if res < 1e-14 {
            break;
        }
        let s = r + b.transpose() * &x * b;
        let k = s
            .lu()
            .solve(&(b.transpose() * &x * a))
            .ok_or_else(|| DesignError::Invalid("R + B' X B is singular".into()))?;
        let ac = a - b * &k;
        if spectral_radius(&ac)? >= 1.0 {
            break;
        }
        let xn = dlyap(&ac.transpose(), &(q + k.transpose() * r * &k))?;
        let rn = dare_residual(a, b, q, r, &xn)?;
        polish += 1;
        if rn >= res {
            break;
        }
        x = xn;
        res = rn;
    }
    Ok((x, res, polish))
}
