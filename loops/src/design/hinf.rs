//! The H-infinity norm (1.101-1.103) of a stable system by the Hamiltonian test, with the
//! Bruinsma-Steinbuch iteration: at each level gamma, the imaginary-axis eigenvalues of the
//! Hamiltonian bracket the frequencies where sigma_max exceeds gamma; the midpoints give the
//! next, higher level. Imaginary-axis eigenvalues are decided with a tolerance scaled to the
//! Hamiltonian's norm, never a fixed absolute one.

use nalgebra::{Complex, DMatrix};

use super::analysis::{freqresp_ss, logspace};
use super::c2d::Ss;
use super::linalg::eig;
use super::{DesignError, Result};

/// ||G||inf with the frequency where it peaks [rad/s] (inf frequency as f64::INFINITY).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HinfNorm {
    pub gamma: f64,
    pub w_peak: f64,
    pub iterations: usize,
}

fn sigma_max(sys: &Ss, w: f64) -> Result<f64> {
    let g = freqresp_ss(sys, Complex::new(0.0, w))?;
    super::linalg::finite_entries(
        g.iter().flat_map(|z| [z.re, z.im]),
        "the frequency response",
    )?;
    Ok(g.svd(false, false)
        .singular_values
        .iter()
        .copied()
        .fold(0.0, f64::max))
}

/// The Hamiltonian of (1.102)-(1.103) at level gamma (R = gamma^2 I - D' D).
fn hamiltonian(sys: &Ss, gamma: f64) -> Result<DMatrix<f64>> {
    let (a, b, c, d) = (&sys.a, &sys.b, &sys.c, &sys.d);
    let m = b.ncols();
    let p = c.nrows();
    let r = DMatrix::<f64>::identity(m, m) * (gamma * gamma) - d.transpose() * d;
    let ri = r
        .try_inverse()
        .ok_or_else(|| DesignError::Invalid("gamma^2 I - D' D is singular".into()))?;
    let s = DMatrix::<f64>::identity(p, p) + d * &ri * d.transpose();
    let a11 = a + b * &ri * d.transpose() * c;
    let n = a.nrows();
    let mut h = DMatrix::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(&a11);
    h.view_mut((0, n), (n, n))
        .copy_from(&(b * &ri * b.transpose()));
    h.view_mut((n, 0), (n, n))
        .copy_from(&(-(c.transpose() * s * c)));
    h.view_mut((n, n), (n, n)).copy_from(&(-a11.transpose()));
    Ok(h)
}

/// The starting level of the Boyd-Balakrishnan iteration and where it is: the largest
/// sigma_max of D, at w = 0, near each lightly damped pole's peak, and on a grid spanning
/// the poles.
fn starting_level(sys: &Ss, poles: &[Complex<f64>], dnorm: f64) -> Result<(f64, f64)> {
    let mut lb = dnorm;
    let mut w_peak = f64::INFINITY;
    let mut cands = vec![0.0];
    for p in poles {
        let wn = p.norm();
        let zeta = -p.re / wn.max(f64::MIN_POSITIVE);
        cands.push(if zeta < 1.0 / 2f64.sqrt() {
            wn * (1.0 - 2.0 * zeta * zeta).max(0.0).sqrt()
        } else {
            wn
        });
        cands.push(p.im.abs());
    }
    cands.extend(
        logspace(-3.0, 4.0, 60)
            .iter()
            .map(|w| w * poles.iter().map(|p| p.norm()).fold(1e-3, f64::max).max(1.0) / 10.0),
    );
    for w in cands {
        let s = sigma_max(sys, w)?;
        if s > lb {
            lb = s;
            w_peak = w;
        }
    }
    Ok((lb, w_peak))
}

/// ||G||inf of a stable continuous system, to a relative `tol` (e.g. 1e-10).
pub fn hinfnorm(sys: &Ss, tol: f64) -> Result<HinfNorm> {
    if sys.dt.is_some() {
        return Err(DesignError::Invalid(
            "hinfnorm: give a continuous system".into(),
        ));
    }
    let n = sys.a.nrows();
    super::linalg::finite_entries(sys.d.iter().copied(), "hinfnorm: D")?;
    let dnorm = sys
        .d
        .clone()
        .svd(false, false)
        .singular_values
        .iter()
        .copied()
        .fold(0.0, f64::max);
    if n == 0 {
        return Ok(HinfNorm {
            gamma: dnorm,
            w_peak: f64::INFINITY,
            iterations: 0,
        });
    }
    let poles = eig(&sys.a)?;
    if let Some(p) = poles.iter().find(|l| l.re >= 0.0) {
        return Err(DesignError::Unstable {
            what: "the system".into(),
            eig: format!("{:.6}{:+.6}j", p.re, p.im),
            why: "its H-infinity norm is not defined (the L-infinity norm is not what was asked)"
                .into(),
        });
    }
    let (mut lb, mut w_peak) = starting_level(sys, &poles, dnorm)?;
    let mut iterations = 0;
    loop {
        iterations += 1;
        let gamma = (1.0 + 2.0 * tol) * lb;
        let h = hamiltonian(sys, gamma)?;
        let hn = h.norm().max(1.0);
        let ev = eig(&h)?;
        // Imaginary-axis eigenvalues, up to a tolerance scaled to ||H||.
        let mut ws: Vec<f64> = ev
            .iter()
            .filter(|l| l.re.abs() <= 1e-8 * hn && l.im >= 0.0)
            .map(|l| l.im)
            .collect();
        ws.sort_by(f64::total_cmp);
        ws.dedup_by(|a, b| (*a - *b).abs() <= 1e-12 * hn);
        if ws.is_empty() {
            return Ok(HinfNorm {
                gamma: lb,
                w_peak,
                iterations,
            });
        }
        let mut best = lb;
        let mut arg = w_peak;
        let mut mids: Vec<f64> = ws.windows(2).map(|p| 0.5 * (p[0] + p[1])).collect();
        mids.extend(ws.iter().copied());
        for w in mids {
            let s = sigma_max(sys, w)?;
            if s > best {
                best = s;
                arg = w;
            }
        }
        if best <= lb * (1.0 + tol) || iterations > 50 {
            return Ok(HinfNorm {
                gamma: best.max(lb),
                w_peak: arg,
                iterations,
            });
        }
        lb = best;
        w_peak = arg;
    }
}
