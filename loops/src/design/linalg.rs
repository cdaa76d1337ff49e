//! Linear-algebra helpers: eigenvalues with an iteration cap, SVD ranks with a stated
//! tolerance, symmetric checks, Lyapunov equations, the matrix exponential.

use nalgebra::{Complex, DMatrix, DVector};

use super::{DesignError, Result};

/// Eigenvalues of a square matrix. nalgebra's plain `Schur::new` can loop forever on hard
/// matrices, so this uses `try_new` with an iteration cap.
pub fn eig(a: &DMatrix<f64>) -> Result<Vec<Complex<f64>>> {
    // Balance first (a diagonal similarity: same eigenvalues), which helps the QR iteration
    // on badly scaled matrices such as Hamiltonians at small gamma.
    // Scaled to unit size first (eigenvalues scale with it): tiny or huge entries otherwise
    // stall the iteration's relative tests.
    let scale = a.abs().max();
    if scale == 0.0 || !scale.is_finite() {
        if scale == 0.0 {
            return Ok(vec![Complex::new(0.0, 0.0); a.nrows()]);
        }
        return Err(DesignError::Invalid(
            "eigenvalues of a matrix with non-finite entries".into(),
        ));
    }
    let b = balance(&(a / scale));
    // nalgebra's eps bounds a negligible subdiagonal against its diagonal neighbours; at
    // machine epsilon the iteration can stall on matrices with eigenvalues near zero.
    let s = nalgebra::linalg::Schur::try_new(b, 1e-14, 10_000 * a.nrows().max(10)).ok_or_else(
        || DesignError::NoConvergence {
            what: "the Schur decomposition".into(),
            why: "the QR iteration hit its iteration cap".into(),
        },
    )?;
    Ok(s.complex_eigenvalues().iter().map(|l| l * scale).collect())
}

/// Parlett-Reinsch balancing: D^-1 A D with D diagonal powers of 2 equalising row and column
/// norms.
pub fn balance(a: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let mut m = a.clone();
    for _ in 0..100 {
        let mut done = true;
        for i in 0..n {
            let c: f64 = (0..n).filter(|&k| k != i).map(|k| m[(k, i)].abs()).sum();
            let r: f64 = (0..n).filter(|&k| k != i).map(|k| m[(i, k)].abs()).sum();
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let mut f = 1.0;
            let s = c + r;
            let (mut c2, mut r2) = (c, r);
            while c2 < r2 / 2.0 {
                c2 *= 2.0;
                r2 /= 2.0;
                f *= 2.0;
            }
            while c2 >= r2 * 2.0 {
                c2 /= 2.0;
                r2 *= 2.0;
                f /= 2.0;
            }
            if (c2 + r2) < 0.95 * s {
                done = false;
                for k in 0..n {
                    m[(i, k)] /= f;
                    m[(k, i)] *= f;
                }
            }
        }
        if done {
            break;
        }
    }
    m
}

/// Largest real part of the eigenvalues.
pub fn spectral_abscissa(a: &DMatrix<f64>) -> Result<f64> {
    Ok(eig(a)?
        .iter()
        .map(|l| l.re)
        .fold(f64::NEG_INFINITY, f64::max))
}

/// Largest modulus of the eigenvalues.
pub fn spectral_radius(a: &DMatrix<f64>) -> Result<f64> {
    Ok(eig(a)?.iter().map(|l| l.norm()).fold(0.0, f64::max))
}

/// Numerical rank: singular values above max(rows, cols) * sigma_max * eps (the tolerance
/// of MATLAB's and numpy's `rank`).
pub fn rank(m: &DMatrix<f64>) -> usize {
    let sv = m.clone().svd(false, false).singular_values;
    let smax = sv.iter().copied().fold(0.0, f64::max);
    let tol = m.nrows().max(m.ncols()) as f64 * smax * f64::EPSILON;
    sv.iter().filter(|s| **s > tol).count()
}

/// Numerical rank of a complex matrix (same tolerance).
pub fn rank_c(m: &DMatrix<Complex<f64>>) -> usize {
    let sv = m.clone().svd(false, false).singular_values;
    let smax = sv.iter().copied().fold(0.0, f64::max);
    let tol = m.nrows().max(m.ncols()) as f64 * smax * f64::EPSILON * 10.0;
    sv.iter().filter(|s| **s > tol).count()
}

/// Refuses a matrix that is not symmetric to a relative 1e-10.
pub fn check_symmetric(m: &DMatrix<f64>, what: &str) -> Result<()> {
    let asym = (m - m.transpose()).abs().max();
    if asym > 1e-10 * m.abs().max().max(1.0) {
        return Err(DesignError::NotSymmetric {
            what: what.into(),
            asym,
        });
    }
    Ok(())
}

/// Refuses a symmetric matrix that is not positive definite (or semidefinite with `semi`).
pub fn check_pd(m: &DMatrix<f64>, what: &str, semi: bool) -> Result<()> {
    check_symmetric(m, what)?;
    let ev = m.clone().symmetric_eigen().eigenvalues;
    let scale = m.abs().max().max(f64::MIN_POSITIVE);
    let min = ev.iter().copied().fold(f64::INFINITY, f64::min);
    let ok = if semi {
        min >= -1e-12 * scale
    } else {
        min > 1e-14 * scale
    };
    if ok {
        Ok(())
    } else {
        Err(DesignError::NotPositiveDefinite {
            what: what.into(),
            semi,
        })
    }
}

fn vec_of(m: &DMatrix<f64>) -> DVector<f64> {
    DVector::from_column_slice(m.as_slice())
}

/// Solves the continuous Lyapunov equation A X + X A' + Q = 0 (Kronecker form; n up to ~30).
pub fn lyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let n = a.nrows();
    let i = DMatrix::<f64>::identity(n, n);
    let k = i.kronecker(a) + a.kronecker(&i);
    let x = k.lu().solve(&(-vec_of(q))).ok_or_else(|| {
        DesignError::Invalid(
            "the Lyapunov equation is singular (A has eigenvalues summing to zero)".into(),
        )
    })?;
    let x = DMatrix::from_column_slice(n, n, x.as_slice());
    Ok((&x + x.transpose()) * 0.5)
}

/// Solves the discrete Lyapunov equation A X A' - X + Q = 0.
pub fn dlyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let n = a.nrows();
    let k = a.kronecker(a) - DMatrix::<f64>::identity(n * n, n * n);
    let x = k.lu().solve(&(-vec_of(q))).ok_or_else(|| {
        DesignError::Invalid(
            "the discrete Lyapunov equation is singular (A has reciprocal eigenvalues)".into(),
        )
    })?;
    let x = DMatrix::from_column_slice(n, n, x.as_slice());
    Ok((&x + x.transpose()) * 0.5)
}

/// Matrix exponential by scaling and squaring with a (6, 6) Pade approximant.
pub fn expm(a: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let norm = a.abs().column_sum().max();
    let s = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let a = a / 2f64.powi(s);
    const C: [f64; 7] = [
        1.0,
        0.5,
        5.0 / 44.0,
        1.0 / 66.0,
        1.0 / 792.0,
        1.0 / 15840.0,
        1.0 / 665280.0,
    ];
    let i = DMatrix::<f64>::identity(n, n);
    let mut num = &i * C[0];
    let mut den = &i * C[0];
    let mut p = i.clone();
    for (k, c) in C.iter().enumerate().skip(1) {
        p = &p * &a;
        num += &p * *c;
        den += &p * (if k % 2 == 1 { -*c } else { *c });
    }
    let mut e = den.lu().solve(&num).unwrap_or(i);
    for _ in 0..s {
        e = &e * &e;
    }
    e
}

/// Frobenius norm.
pub fn fro(m: &DMatrix<f64>) -> f64 {
    m.norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expm_of_a_rotation_generator_and_a_nilpotent() {
        let th = 2.5;
        let a = DMatrix::from_row_slice(2, 2, &[0.0, -th, th, 0.0]);
        let e = expm(&a);
        let r = DMatrix::from_row_slice(2, 2, &[th.cos(), -th.sin(), th.sin(), th.cos()]);
        assert!((e - r).abs().max() < 1e-14);
        let n = DMatrix::from_row_slice(2, 2, &[0.0, 3.0, 0.0, 0.0]);
        let e = expm(&n);
        assert!(
            (e - DMatrix::from_row_slice(2, 2, &[1.0, 3.0, 0.0, 1.0]))
                .abs()
                .max()
                < 1e-15
        );
    }

    #[test]
    fn lyapunov_solutions_satisfy_their_equations() {
        let a = DMatrix::from_row_slice(3, 3, &[-1.0, 2.0, 0.0, -3.0, -0.5, 1.0, 0.0, 0.2, -2.0]);
        let q = DMatrix::from_row_slice(3, 3, &[2.0, 0.5, 0.0, 0.5, 1.0, 0.1, 0.0, 0.1, 3.0]);
        let x = lyap(&a, &q).unwrap();
        assert!((&a * &x + &x * a.transpose() + &q).abs().max() < 1e-12);
        let ad = &a * 0.3;
        let x = dlyap(&ad, &q).unwrap();
        assert!((&ad * &x * ad.transpose() - &x + &q).abs().max() < 1e-12);
    }
}
