//! The linear control design toolkit (chapter section 1.3).
//!
//! Every function checks its inputs and refuses, with a [`DesignError`] that names the matrix
//! and the reason, what it cannot do right: wrong shapes, an unstabilisable (A, B), an
//! undetectable (A, C), R not positive definite, the norm of an unstable system.

pub mod analysis;
pub mod c2d;
pub mod classical;
pub mod hinf;
pub mod hinfsyn;
pub mod json;
pub mod linalg;
pub mod lqr;
pub mod place;
pub mod riccati;

use nalgebra::DMatrix;

/// Errors of the design functions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        what: String,
        expected: String,
        got: String,
    },
    #[error("{what} is not positive definite{}", if *.semi { " (nor semidefinite)" } else { "" })]
    NotPositiveDefinite { what: String, semi: bool },
    #[error("{what} is not symmetric (largest asymmetry {asym:.3e})")]
    NotSymmetric { what: String, asym: f64 },
    #[error("(A, {b}) is not stabilisable: the mode at {mode} is not reachable from {b} and is not stable (PBH rank {rank} < {n})")]
    NotStabilisable {
        b: String,
        mode: String,
        rank: usize,
        n: usize,
    },
    #[error("(A, {c}) is not detectable: the mode at {mode} is not seen by {c} and is not stable (PBH rank {rank} < {n})")]
    NotDetectable {
        c: String,
        mode: String,
        rank: usize,
        n: usize,
    },
    #[error("(A, B) is not controllable (rank of the controllability matrix {rank} < {n}); the poles cannot all be placed")]
    NotControllable { rank: usize, n: usize },
    #[error("{0}")]
    Poles(String),
    #[error("{what} is unstable (eigenvalue {eig}): {why}")]
    Unstable {
        what: String,
        eig: String,
        why: String,
    },
    #[error("{what} did not converge: {why}")]
    NoConvergence { what: String, why: String },
    #[error("H-infinity assumption {which} fails: {why}")]
    Assumption { which: String, why: String },
    #[error("{0}")]
    Invalid(String),
}

/// Result of the design functions.
pub type Result<T> = std::result::Result<T, DesignError>;

/// Checks that `m` is `rows` x `cols`.
pub fn check_shape(m: &DMatrix<f64>, what: &str, rows: usize, cols: usize) -> Result<()> {
    if m.nrows() != rows || m.ncols() != cols {
        return Err(DesignError::Shape {
            what: what.to_string(),
            expected: format!("{rows}x{cols}"),
            got: format!("{}x{}", m.nrows(), m.ncols()),
        });
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(DesignError::Invalid(format!(
            "{what} has a non-finite entry"
        )));
    }
    Ok(())
}

/// Checks that `m` is square.
pub fn check_square(m: &DMatrix<f64>, what: &str) -> Result<usize> {
    check_shape(m, what, m.nrows(), m.nrows())?;
    if m.nrows() == 0 {
        return Err(DesignError::Invalid(format!("{what} is empty")));
    }
    Ok(m.nrows())
}
