//! Structure and pole placement (chapter 1.3.4.1): controllability and observability matrices
//! with SVD ranks, Ackermann's formula for the regulator (with Horner evaluation of the
//! desired polynomial and a solve instead of an inverse) and, by duality, the estimator (1.85),
//! and `place` for multi-input systems.

use nalgebra::{Complex, DMatrix, DVector};

use super::linalg::{eig, rank};
use super::{check_shape, check_square, DesignError, Result};

/// Controllability matrix [B, AB, ..., A^(n-1) B] (1.75).
pub fn ctrb(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let n = check_square(a, "A")?;
    check_shape(b, "B", n, b.ncols())?;
    let m = b.ncols();
    let mut out = DMatrix::zeros(n, n * m);
    let mut blk = b.clone();
    for k in 0..n {
        out.view_mut((0, k * m), (n, m)).copy_from(&blk);
        blk = a * blk;
    }
    Ok(out)
}

/// Observability matrix [C; CA; ...; C A^(n-1)].
pub fn obsv(a: &DMatrix<f64>, c: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    Ok(ctrb(&a.transpose(), &c.transpose())?.transpose())
}

/// Numerical rank with the tolerance max(rows, cols) * sigma_max * eps.
pub fn matrix_rank(m: &DMatrix<f64>) -> Result<usize> {
    rank(m)
}

/// Real coefficients (highest first, monic) of prod (s - p_k); refuses poles that are not
/// closed under complex conjugation.
pub fn poly_from_poles(poles: &[Complex<f64>]) -> Result<Vec<f64>> {
    for p in poles {
        if p.im.abs() > 1e-12 * p.norm().max(1.0)
            && !poles
                .iter()
                .any(|q| (q - p.conj()).norm() <= 1e-9 * p.norm().max(1.0))
        {
            return Err(DesignError::Poles(format!(
                "pole {}{:+}j has no conjugate: a real gain cannot place it",
                p.re, p.im
            )));
        }
        if !(p.re.is_finite() && p.im.is_finite()) {
            return Err(DesignError::Poles("a requested pole is not finite".into()));
        }
    }
    let mut c = vec![Complex::new(1.0, 0.0)];
    for p in poles {
        let mut n = vec![Complex::new(0.0, 0.0); c.len() + 1];
        for (i, ci) in c.iter().enumerate() {
            n[i] += ci;
            n[i + 1] -= ci * p;
        }
        c = n;
    }
    Ok(c.iter().map(|z| z.re).collect())
}

/// Phi(A) = A^n + c1 A^(n-1) + ... + cn I by Horner.
fn poly_of_matrix(coef: &[f64], a: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let i = DMatrix::<f64>::identity(n, n);
    let mut p = &i * coef[0];
    for c in &coef[1..] {
        p = &p * a + &i * *c;
    }
    p
}

/// Ackermann (single input): K = [0 ... 0 1] Mc^-1 Phi_c(A), so eig(A - B K) = poles.
pub fn acker(a: &DMatrix<f64>, b: &DMatrix<f64>, poles: &[Complex<f64>]) -> Result<DMatrix<f64>> {
    let n = check_square(a, "A")?;
    check_shape(b, "B", n, 1).map_err(|_| DesignError::Shape {
        what: "B (Ackermann is single-input; use place for several inputs)".into(),
        expected: format!("{n}x1"),
        got: format!("{}x{}", b.nrows(), b.ncols()),
    })?;
    if poles.len() != n {
        return Err(DesignError::Poles(format!(
            "{} poles requested for a system of order {n}",
            poles.len()
        )));
    }
    let mc = ctrb(a, b)?;
    let r = rank(&mc)?;
    if r < n {
        return Err(DesignError::NotControllable { rank: r, n });
    }
    let coef = poly_from_poles(poles)?;
    let mut en = DVector::zeros(n);
    en[n - 1] = 1.0;
    // w' = e_n' Mc^-1  <=>  Mc' w = e_n.
    let w = mc
        .transpose()
        .lu()
        .solve(&en)
        .ok_or(DesignError::NotControllable { rank: r, n })?;
    let k = w.transpose() * poly_of_matrix(&coef, a);
    Ok(DMatrix::from_row_slice(1, n, k.as_slice()))
}

/// Estimator gain by Ackermann's dual (1.85): L = Phi_e(A) Mo^-1 [0 ... 0 1]'.
pub fn acker_estimator(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    poles: &[Complex<f64>],
) -> Result<DMatrix<f64>> {
    let k = acker(&a.transpose(), &c.transpose(), poles).map_err(|e| match e {
        DesignError::NotControllable { rank, n } => DesignError::Invalid(format!("(A, C) is not observable (rank of the observability matrix {rank} < {n}); the estimator poles cannot all be placed")),
        o => o,
    })?;
    Ok(k.transpose())
}

/// Pole placement for any number of inputs: K with eig(A - B K) = poles.
///
/// Single input: Ackermann. Several inputs: a cyclic design, u = v k' x with a fixed input
/// direction v that makes (A, B v) controllable, then Ackermann on it. The gain is correct
/// but not the minimum-sensitivity one of Kautsky-Nichols-Van Dooren. A pole repeated more
/// often than B has columns is refused (it cannot be placed with independent eigenvectors).
pub fn place(a: &DMatrix<f64>, b: &DMatrix<f64>, poles: &[Complex<f64>]) -> Result<DMatrix<f64>> {
    let n = check_square(a, "A")?;
    check_shape(b, "B", n, b.ncols())?;
    let m = b.ncols();
    if poles.len() != n {
        return Err(DesignError::Poles(format!(
            "{} poles requested for a system of order {n}",
            poles.len()
        )));
    }
    for p in poles {
        let mult = poles
            .iter()
            .filter(|q| (*q - p).norm() <= 1e-9 * p.norm().max(1.0))
            .count();
        if mult > m {
            return Err(DesignError::Poles(format!(
                "pole {}{:+}j is requested {mult} times, more than rank(B) = {m}",
                p.re, p.im
            )));
        }
    }
    let r = rank(&ctrb(a, b)?)?;
    if r < n {
        return Err(DesignError::NotControllable { rank: r, n });
    }
    if m == 1 {
        return checked(a, b, acker(a, b, poles)?, poles);
    }
    // Deterministic directions: each column, then fixed mixtures of all.
    let mut candidates: Vec<DVector<f64>> = (0..m)
        .map(|j| DVector::from_fn(m, |i, _| if i == j { 1.0 } else { 0.0 }))
        .collect();
    for s in 1..=8 {
        candidates.push(DVector::from_fn(m, |i, _| {
            ((i + 1) as f64 * 0.618_033_988_7 * s as f64).fract() + 0.1
        }));
    }
    for v in candidates {
        let bv = DMatrix::from_column_slice(n, 1, (b * &v).as_slice());
        if rank(&ctrb(a, &bv)?)? == n {
            let k1 = acker(a, &bv, poles)?;
            let k = DMatrix::from_column_slice(m, 1, v.as_slice()) * k1;
            return checked(a, b, k, poles);
        }
    }
    Err(DesignError::Poles("A is not cyclic for any tried input direction: this placement needs the Kautsky-Nichols-Van Dooren method, which is not implemented".into()))
}

/// Refuses a gain whose closed-loop poles miss the requested ones (numerical trouble: poles
/// far from the open-loop ones on an ill-conditioned system).
fn checked(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: DMatrix<f64>,
    poles: &[Complex<f64>],
) -> Result<DMatrix<f64>> {
    let got = eig(&(a - b * &k))?;
    let scale = poles.iter().map(|p| p.norm()).fold(1.0, f64::max);
    for p in poles {
        let d = got
            .iter()
            .map(|g| (g - p).norm())
            .fold(f64::INFINITY, f64::min);
        if d > 1e-6 * scale {
            return Err(DesignError::Poles(format!(
                "the computed gain places a pole {d:.2e} away from {}{:+}j: the problem is too ill-conditioned for this method",
                p.re, p.im
            )));
        }
    }
    Ok(k)
}

/// Closed-loop eigenvalues of A - B K.
pub fn closed_loop_poles(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> Result<Vec<Complex<f64>>> {
    eig(&(a - b * k))
}
