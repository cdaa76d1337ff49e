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
    // `max` passes over NaN entries: check every entry.
    let scale = if a.iter().all(|x| x.is_finite()) {
        a.abs().max()
    } else {
        f64::NAN
    };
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
    let ev: Vec<Complex<f64>> = s.complex_eigenvalues().iter().map(|l| l * scale).collect();
    if ev.iter().any(|l| !(l.re.is_finite() && l.im.is_finite())) {
        return Err(DesignError::Invalid(format!(
            "eigenvalues overflow f64 (entries up to {scale:e}); rescale the model"
        )));
    }
    Ok(ev)
}

/// `x` when every entry is finite, else the error that `what` has no finite solution.
fn finite_or(x: DMatrix<f64>, what: &str) -> Result<DMatrix<f64>> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(x)
    } else {
        Err(DesignError::Invalid(format!(
            "{what} has no finite solution in f64 (nearly singular: eigenvalues nearly cancelling, or entries too large); rescale the model"
        )))
    }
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
/// of MATLAB's and numpy's `rank`). An error for a matrix with non-finite entries (the SVD
/// has no answer for them; nalgebra's panics).
pub fn rank(m: &DMatrix<f64>) -> Result<usize> {
    finite_entries(m.iter().copied(), "rank")?;
    if m.is_empty() {
        // No rows or no columns: rank 0 (nalgebra's SVD panics on it).
        return Ok(0);
    }
    let sv = m.clone().svd(false, false).singular_values;
    let smax = sv.iter().copied().fold(0.0, f64::max);
    let tol = m.nrows().max(m.ncols()) as f64 * smax * f64::EPSILON;
    Ok(sv.iter().filter(|s| **s > tol).count())
}

/// Numerical rank of a complex matrix (same tolerance).
pub fn rank_c(m: &DMatrix<Complex<f64>>) -> Result<usize> {
    finite_entries(m.iter().flat_map(|z| [z.re, z.im]), "rank")?;
    if m.is_empty() {
        return Ok(0);
    }
    let sv = m.clone().svd(false, false).singular_values;
    let smax = sv.iter().copied().fold(0.0, f64::max);
    let tol = m.nrows().max(m.ncols()) as f64 * smax * f64::EPSILON * 10.0;
    Ok(sv.iter().filter(|s| **s > tol).count())
}

/// An error when any of `xs` is not finite (`what` names the computation).
pub fn finite_entries(mut xs: impl Iterator<Item = f64>, what: &str) -> Result<()> {
    if xs.all(f64::is_finite) {
        Ok(())
    } else {
        Err(DesignError::Invalid(format!(
            "{what}: the matrix has non-finite entries (an overflow upstream: rescale the model)"
        )))
    }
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

/// The real Schur form A = U T U' (T upper quasi-triangular: 1 x 1 blocks for real
/// eigenvalues, 2 x 2 for complex pairs), with the same iteration cap as [`eig`].
pub fn schur(a: &DMatrix<f64>) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    if a.iter().any(|x| !x.is_finite()) {
        return Err(DesignError::Invalid(
            "the Schur form of a matrix with non-finite entries".into(),
        ));
    }
    // Entries below eps^2 of the norm are flushed to zero first: a change far below
    // rounding, and nalgebra's QR iteration returned a wrong form (U T U' off A by 1.8 in a
    // unit-norm entry) for A with an entry of 1e-300 (found by tests/adversarial.rs).
    let norm = a.norm();
    let tiny = f64::EPSILON * f64::EPSILON * norm;
    let flushed = a.map(|x| if x.abs() < tiny { 0.0 } else { x });
    let s = nalgebra::linalg::Schur::try_new(flushed, 1e-14, 10_000 * a.nrows().max(10))
        .ok_or_else(|| DesignError::NoConvergence {
            what: "the Schur decomposition".into(),
            why: "the QR iteration hit its iteration cap".into(),
        })?;
    let (u, t) = s.unpack();
    // A wrong form is an error, never a wrong answer downstream.
    let err = (&u * &t * u.transpose() - a).norm();
    if err.is_nan() || err > 1e-10 * (1.0 + norm) {
        return Err(DesignError::NoConvergence {
            what: "the Schur decomposition".into(),
            why: format!("U T U' is off A by {err:.3e} (norm of A {norm:.3e})"),
        });
    }
    Ok((u, t))
}

/// The diagonal blocks (start, size) of an upper quasi-triangular T.
fn blocks(t: &DMatrix<f64>) -> Vec<(usize, usize)> {
    let n = t.nrows();
    let mut out = vec![];
    let mut i = 0;
    while i < n {
        if i + 1 < n && t[(i + 1, i)] != 0.0 {
            out.push((i, 2));
            i += 2;
        } else {
            out.push((i, 1));
            i += 1;
        }
    }
    out
}

/// Solves the small system K vec(Y) = vec(R) of one block pair, Y p x q.
fn solve_block(k: DMatrix<f64>, r: &DMatrix<f64>, what: &str) -> Result<DMatrix<f64>> {
    let (p, q) = r.shape();
    let y = k
        .lu()
        .solve(&vec_of(r))
        .ok_or_else(|| DesignError::Invalid(what.to_string()))?;
    Ok(DMatrix::from_column_slice(p, q, y.as_slice()))
}

/// Solves Ta Y + Y Tb = C for upper quasi-triangular Ta (n x n) and Tb (m x m): column
/// blocks of Y left to right, in each the row blocks bottom to top, each a system of at most
/// 4 unknowns (Bartels-Stewart). O(n^2 m + n m^2).
fn sylvester_tri(ta: &DMatrix<f64>, tb: &DMatrix<f64>, c: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let (n, m) = c.shape();
    let mut y = DMatrix::<f64>::zeros(n, m);
    let (ra, rb) = (blocks(ta), blocks(tb));
    for &(j, q) in &rb {
        // C_J - sum over K < J of Y_K Tb_KJ.
        let mut r = c.columns(j, q).into_owned();
        if j > 0 {
            r -= y.columns(0, j) * tb.view((0, j), (j, q));
        }
        for &(i, p) in ra.iter().rev() {
            let mut rij = r.rows(i, p).into_owned();
            let below = i + p;
            if below < n {
                rij -= ta.view((i, below), (p, n - below)) * y.view((below, j), (n - below, q));
            }
            let k = DMatrix::<f64>::identity(q, q).kronecker(&ta.view((i, i), (p, p)).into_owned())
                + tb.view((j, j), (q, q))
                    .transpose()
                    .kronecker(&DMatrix::<f64>::identity(p, p));
            let yij = solve_block(
                k,
                &rij,
                "the Sylvester equation is singular (an eigenvalue of A and one of B sum to zero)",
            )?;
            y.view_mut((i, j), (p, q)).copy_from(&yij);
        }
    }
    Ok(y)
}

/// Solves the Sylvester equation A X + X B = C by Bartels-Stewart on the real Schur forms of
/// A and B: O(n^3), where the Kronecker form is an n^2 x n^2 system (O(n^6)).
pub fn sylvester(a: &DMatrix<f64>, b: &DMatrix<f64>, c: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let (ua, ta) = schur(a)?;
    let (ub, tb) = schur(b)?;
    let y = sylvester_tri(&ta, &tb, &(ua.transpose() * c * &ub))?;
    finite_or(&ua * y * ub.transpose(), "the Sylvester equation")
}

/// Solves the continuous Lyapunov equation A X + X A' + Q = 0 (Bartels-Stewart: one real
/// Schur form A = U T U', then T Y + Y T' = -U' Q U, back-substituted by blocks). O(n^3).
pub fn lyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let (u, t) = schur(a)?;
    let c = -(u.transpose() * q * &u);
    // T Y + Y T' = C with T' lower: transpose the problem's second factor by solving for
    // the reversed index order, i.e. Sylvester with Tb = T' written in the flipped basis.
    let n = a.nrows();
    let flip = DMatrix::<f64>::from_fn(n, n, |i, j| if i + j == n - 1 { 1.0 } else { 0.0 });
    // P T' P is upper quasi-triangular (P the flip): T Y + Y T' = C  <=>
    // T (Y P) + (Y P) (P T' P) = C P.
    let tb = &flip * t.transpose() * &flip;
    let yp = sylvester_tri(&t, &tb, &(&c * &flip)).map_err(|_| {
        DesignError::Invalid(
            "the Lyapunov equation is singular (A has eigenvalues summing to zero)".into(),
        )
    })?;
    let x = &u * (yp * &flip) * u.transpose();
    finite_or((&x + x.transpose()) * 0.5, "the Lyapunov equation")
}

/// Solves the discrete Lyapunov (Stein) equation A X A' - X + Q = 0: A = U T U', then
/// T Y T' - Y = -U' Q U column blocks right to left, in each the row blocks bottom to top
/// (Barraud's form of Bartels-Stewart). O(n^3).
pub fn dlyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let n = a.nrows();
    let (u, t) = schur(a)?;
    let c = u.transpose() * q * &u;
    let mut y = DMatrix::<f64>::zeros(n, n);
    let bl = blocks(&t);
    for &(j, qj) in bl.iter().rev() {
        // W = sum over L > J of Y_L T_JL' (n x q); then T Y_J T_JJ' - Y_J = -C_J - T W.
        let right = j + qj;
        let mut r = -c.columns(j, qj).into_owned();
        if right < n {
            let w = y.columns(right, n - right) * t.view((j, right), (qj, n - right)).transpose();
            r -= &t * w;
        }
        let tjj = t.view((j, j), (qj, qj)).into_owned();
        for &(i, p) in bl.iter().rev() {
            let mut rij = r.rows(i, p).into_owned();
            let below = i + p;
            if below < n {
                let s = t.view((i, below), (p, n - below)) * y.view((below, j), (n - below, qj));
                rij -= s * tjj.transpose();
            }
            let k = tjj.kronecker(&t.view((i, i), (p, p)).into_owned())
                - DMatrix::<f64>::identity(p * qj, p * qj);
            let yij = solve_block(
                k,
                &rij,
                "the discrete Lyapunov equation is singular (A has reciprocal eigenvalues)",
            )?;
            y.view_mut((i, j), (p, qj)).copy_from(&yij);
        }
    }
    let x = &u * y * u.transpose();
    finite_or((&x + x.transpose()) * 0.5, "the discrete Lyapunov equation")
}

/// A reproducible matrix with entries uniform in -1..1 from a 64-bit LCG (Knuth's MMIX
/// constants), filled column by column: the random systems of the benches and tests, which
/// `tests/fixtures/gen_riccati_large.py` replicates for scipy. `seed` advances.
pub fn lcg_matrix(seed: &mut u64, rows: usize, cols: usize) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |_, _| {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    })
}

/// Matrix exponential by scaling and squaring with a (6, 6) Pade approximant.
pub fn expm(a: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows();
    let norm = a.abs().column_sum().max();
    // At most 1100 squarings: beyond that the result overflows whatever the norm (and an
    // infinite norm would otherwise ask for 2^31 of them); callers check the result.
    let s = if norm > 0.5 {
        ((norm / 0.5).log2().ceil() as i32).min(1100)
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

    /// tests/adversarial.rs's case: nalgebra's Schur form of this A (an entry of 1e-300)
    /// was off A by 1.8, and lyap's residual was 43.
    #[test]
    fn lyap_with_a_subnormal_sized_entry_solves_the_equation() {
        let a = DMatrix::from_row_slice(
            3,
            3,
            &[
                -1.0,
                0.0,
                0.0,
                8.719351698825013,
                -1.0,
                -0.9088994342542157,
                0.0,
                1e-300,
                -1.0,
            ],
        );
        let (u, t) = schur(&a).unwrap();
        assert!((&u * &t * u.transpose() - &a).norm() < 1e-12);
        let mut q = DMatrix::zeros(3, 3);
        q[(2, 2)] = 5.333704252224052f64.powi(2);
        let x = lyap(&a, &q).unwrap();
        let res = &a * &x + &x * a.transpose() + &q;
        assert!(
            res.norm() < 1e-10 * (1.0 + x.norm()),
            "residual {}",
            res.norm()
        );
    }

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

    use super::lcg_matrix as rand;

    #[test]
    fn bartels_stewart_solves_large_lyapunov_sylvester_and_stein_equations() {
        // Random matrices have complex pairs (2 x 2 Schur blocks) and real eigenvalues mixed;
        // shifted to make A + A' and A X A' - X nonsingular. The residual relative to the
        // terms is at rounding level times the condition: 1e-10 leaves room for n = 60.
        let mut seed = 11;
        for n in [1, 2, 5, 17, 60] {
            let mut a = rand(&mut seed, n, n);
            a -= DMatrix::identity(n, n) * (spectral_abscissa(&a).unwrap() + 0.5);
            let q0 = rand(&mut seed, n, n);
            let q = &q0 * q0.transpose();
            let x = lyap(&a, &q).unwrap();
            let ax = &a * &x;
            let res = fro(&(&ax + ax.transpose() + &q)) / (2.0 * fro(&ax) + fro(&q));
            assert!(res < 1e-10, "lyap n {n}: {res}");
            let b = rand(&mut seed, n + 3, n + 3) + DMatrix::identity(n + 3, n + 3) * 3.0;
            let c = rand(&mut seed, n, n + 3);
            let y = sylvester(&a, &b, &c).unwrap();
            let res =
                fro(&(&a * &y + &y * &b - &c)) / (fro(&(&a * &y)) + fro(&(&y * &b)) + fro(&c));
            assert!(res < 1e-10, "sylvester n {n}: {res}");
            let ad = &a / (spectral_radius(&a).unwrap() * 1.25);
            let x = dlyap(&ad, &q).unwrap();
            let axa = &ad * &x * ad.transpose();
            let res = fro(&(&axa - &x + &q)) / (fro(&axa) + fro(&x) + fro(&q));
            assert!(res < 1e-10, "dlyap n {n}: {res}");
        }
        // Singular equations are refused with the reason.
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        assert!(lyap(&a, &DMatrix::identity(2, 2))
            .unwrap_err()
            .to_string()
            .contains("summing to zero"));
        let a = DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 0.5]);
        assert!(dlyap(&a, &DMatrix::identity(2, 2))
            .unwrap_err()
            .to_string()
            .contains("reciprocal"));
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
