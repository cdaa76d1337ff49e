//! Discretisation (chapter 1.3.2 and 1.3.4): zero-order hold through the matrix exponential of
//! the augmented matrix [[A, B], [0, 0]] T, and Tustin / the generalised bilinear transform
//! with optional prewarping, for state space; transfer functions convert through state space.

use nalgebra::DMatrix;

use super::linalg::expm;
use super::{check_shape, DesignError, Result};

/// A state-space system (continuous or discrete with sample time `dt`).
#[derive(Debug, Clone, PartialEq)]
pub struct Ss {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    /// Sample time [s]; None for continuous.
    pub dt: Option<f64>,
}

impl Ss {
    /// Checks shapes: A n x n, B n x m, C p x n, D p x m.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
        dt: Option<f64>,
    ) -> Result<Ss> {
        let n = a.nrows();
        check_shape(&a, "A", n, n)?;
        check_shape(&b, "B", n, b.ncols())?;
        check_shape(&c, "C", c.nrows(), n)?;
        check_shape(&d, "D", c.nrows(), b.ncols())?;
        Ok(Ss { a, b, c, d, dt })
    }
}

/// Method of `c2d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    Zoh,
    /// Tustin, with an optional prewarp frequency [rad/s].
    Tustin(Option<f64>),
    /// Generalised bilinear transform with parameter alpha (0 forward Euler, 1/2 Tustin,
    /// 1 backward Euler), as scipy's `cont2discrete(..., method="gbt", alpha=...)`.
    Gbt(f64),
}

/// Discretises a continuous system with sample time `t`.
pub fn c2d(sys: &Ss, t: f64, method: Method) -> Result<Ss> {
    if sys.dt.is_some() {
        return Err(DesignError::Invalid(
            "c2d: the system is already discrete".into(),
        ));
    }
    if !(t.is_finite() && t > 0.0) {
        return Err(DesignError::Invalid(format!(
            "c2d: sample time {t} must be positive"
        )));
    }
    let finite = |s: &Ss| {
        [&s.a, &s.b, &s.c, &s.d]
            .iter()
            .all(|m| m.iter().all(|x| x.is_finite()))
    };
    if !finite(sys) {
        return Err(DesignError::Invalid(
            "c2d: the model has non-finite entries".into(),
        ));
    }
    let n = sys.a.nrows();
    let m = sys.b.ncols();
    let d = c2d_unchecked(sys, t, method, n, m)?;
    if !finite(&d) {
        return Err(DesignError::Invalid(format!(
            "c2d: the discrete model overflows at T = {t} s (|A| T = {:.3e}: the sample time is far longer than the fastest mode)",
            sys.a.abs().max() * t
        )));
    }
    Ok(d)
}

fn c2d_unchecked(sys: &Ss, t: f64, method: Method, n: usize, m: usize) -> Result<Ss> {
    match method {
        Method::Zoh => {
            let mut aug = DMatrix::zeros(n + m, n + m);
            aug.view_mut((0, 0), (n, n)).copy_from(&(&sys.a * t));
            aug.view_mut((0, n), (n, m)).copy_from(&(&sys.b * t));
            let e = expm(&aug);
            Ss::new(
                e.view((0, 0), (n, n)).into_owned(),
                e.view((0, n), (n, m)).into_owned(),
                sys.c.clone(),
                sys.d.clone(),
                Some(t),
            )
        }
        Method::Tustin(_) | Method::Gbt(_) => {
            // With prewarping at w, T is replaced by 2 tan(w T / 2) / w in the transform.
            let (tt, alpha) = match method {
                Method::Tustin(Some(w)) if w > 0.0 => (2.0 * (w * t / 2.0).tan() / w, 0.5),
                Method::Gbt(a) if (0.0..=1.0).contains(&a) => (t, a),
                Method::Gbt(a) => {
                    return Err(DesignError::Invalid(format!(
                        "c2d gbt: alpha = {a} must be in 0..1"
                    )))
                }
                _ => (t, 0.5),
            };
            let i = DMatrix::<f64>::identity(n, n);
            let ima = &i - &sys.a * (alpha * tt);
            let lu = ima.clone().lu();
            let ad = lu
                .solve(&(&i + &sys.a * ((1.0 - alpha) * tt)))
                .ok_or_else(|| {
                    DesignError::Invalid(
                        "c2d: I - alpha A T is singular (a pole at 1 / (alpha T))".into(),
                    )
                })?;
            let bd = lu
                .solve(&(&sys.b * tt))
                .ok_or_else(|| DesignError::Invalid("c2d: I - alpha A T is singular".into()))?;
            // C (I - alpha A T)^-1 and D + alpha C bd, as scipy's transform.
            let cd = ima
                .transpose()
                .lu()
                .solve(&sys.c.transpose())
                .ok_or_else(|| DesignError::Invalid("c2d: I - alpha A T is singular".into()))?
                .transpose();
            let dd = &sys.d + &sys.c * &bd * alpha;
            Ss::new(ad, bd, cd, dd, Some(t))
        }
    }
}
