//! Classical design (chapter 1.3.2): PID with a band-limited derivative (1.60) as a transfer
//! function and as a discrete controller with integrator limits (anti-windup), the lead design
//! for a phase margin at a crossover (the chapter's three steps), the lag for low-frequency
//! gain with z = wc / 10 (1.61), and discretisation of transfer functions.

use nalgebra::{Complex, DMatrix};
use std::f64::consts::PI;

use super::analysis::{polymul, Tf};
use super::c2d::{c2d, Method, Ss};
use super::linalg::eig;
use super::place::poly_from_poles;
use super::{DesignError, Result};

/// Gc = Kp + Ki / s + Kd s / (tf s + 1): PID with the derivative rolled off at 1 / tf (1.60).
pub fn pid_tf(kp: f64, ki: f64, kd: f64, tf: f64) -> Result<Tf> {
    if ![kp, ki, kd, tf].iter().all(|v| v.is_finite()) || tf < 0.0 {
        return Err(DesignError::Invalid(
            "pid: gains must be finite and tf >= 0".into(),
        ));
    }
    if kd != 0.0 && tf == 0.0 {
        return Err(DesignError::Invalid("pid: a derivative needs a filter time constant tf > 0 (an ideal derivative is improper)".into()));
    }
    // Common denominator s (tf s + 1).
    let num = vec![kp * tf + kd, kp + ki * tf, ki];
    let den = vec![tf, 1.0, 0.0];
    Tf::new(num, den)
}

/// A discrete PID controller: backward-Euler integrator clamped to +-i_limit (anti-windup),
/// derivative of the measurement filtered with time constant tf (no derivative kick), output
/// saturated to +-u_limit with conditional integration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pid {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Derivative filter time constant [s].
    pub tf: f64,
    /// Integrator state limit (in units of the integral of the error).
    pub i_limit: f64,
    /// Output limit.
    pub u_limit: f64,
    integral: f64,
    d_state: f64,
    prev_y: Option<f64>,
}

impl Pid {
    pub fn new(kp: f64, ki: f64, kd: f64, tf: f64, i_limit: f64, u_limit: f64) -> Self {
        Self {
            kp,
            ki,
            kd,
            tf,
            i_limit,
            u_limit,
            integral: 0.0,
            d_state: 0.0,
            prev_y: None,
        }
    }

    /// One step of `dt` for reference `r` and measurement `y`; returns the command.
    pub fn step(&mut self, r: f64, y: f64, dt: f64) -> f64 {
        let e = r - y;
        // Filtered derivative of -y: d' = (-y' - d) / tf, backward Euler.
        let dy = match self.prev_y {
            Some(p) => (y - p) / dt,
            None => 0.0,
        };
        self.prev_y = Some(y);
        self.d_state = if self.tf > 0.0 {
            (self.tf * self.d_state - dt * dy) / (self.tf + dt)
        } else {
            -dy
        };
        let unsat = self.kp * e + self.ki * (self.integral + e * dt) + self.kd * self.d_state;
        let u = unsat.clamp(-self.u_limit, self.u_limit);
        // Integrate only when not pushing further into saturation.
        if u == unsat || (unsat > u) != (e > 0.0) {
            self.integral = (self.integral + e * dt).clamp(-self.i_limit, self.i_limit);
        }
        u
    }

    /// The integrator state.
    pub fn integral(&self) -> f64 {
        self.integral
    }
}

/// A first-order compensator Kc (s + z) / (s + p) (1.61).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeadLag {
    pub kc: f64,
    pub z: f64,
    pub p: f64,
}

impl LeadLag {
    /// As a transfer function.
    pub fn tf(&self) -> Tf {
        Tf {
            num: vec![self.kc, self.kc * self.z],
            den: vec![1.0, self.p],
        }
    }
}

/// Lead design for phase margin `pm_deg` at crossover `wc` on plant `g` (the chapter's
/// three steps): phi = PM - (180 + arg G(j wc)); alpha = (1 - sin phi) / (1 + sin phi);
/// z = wc sqrt(alpha), p = wc / sqrt(alpha); Kc sets |Gc G(j wc)| = 1.
pub fn lead(g: &Tf, wc: f64, pm_deg: f64) -> Result<LeadLag> {
    if !(wc.is_finite() && wc > 0.0) {
        return Err(DesignError::Invalid(format!(
            "lead: crossover {wc} rad/s must be positive"
        )));
    }
    let gj = g.eval(Complex::new(0.0, wc));
    let mut arg = gj.arg().to_degrees();
    while arg > 0.0 {
        arg -= 360.0;
    }
    let phi = pm_deg - (180.0 + arg);
    if phi <= 0.0 {
        return Err(DesignError::Invalid(format!("lead: the plant already has {:.1} deg of phase margin at {wc} rad/s; no lead is needed (use a gain or a lag)", 180.0 + arg)));
    }
    if phi >= 70.0 {
        return Err(DesignError::Invalid(format!("lead: {phi:.1} deg of phase lead is needed; one lead stage gives at most about 65 deg usefully: cascade two or lower the crossover")));
    }
    let s = phi.to_radians().sin();
    let alpha = (1.0 - s) / (1.0 + s);
    let z = wc * alpha.sqrt();
    let p = wc / alpha.sqrt();
    let unit = LeadLag { kc: 1.0, z, p };
    let kc = 1.0 / (unit.tf().eval(Complex::new(0.0, wc)) * gj).norm();
    Ok(LeadLag { kc, z, p })
}

/// Lag for low-frequency gain `kc_low` (> 1) below crossover `wc`: z = wc / 10, p = z / kc,
/// G_lag = (s + z) / (s + p), unit gain at high frequency.
pub fn lag(wc: f64, kc_low: f64) -> Result<LeadLag> {
    if !(wc.is_finite() && wc > 0.0 && kc_low.is_finite() && kc_low > 1.0) {
        return Err(DesignError::Invalid(
            "lag: give wc > 0 and a low-frequency gain increase kc > 1".into(),
        ));
    }
    let z = wc / 10.0;
    Ok(LeadLag {
        kc: 1.0,
        z,
        p: z / kc_low,
    })
}

/// SISO state space to transfer function: den = det(sI - A), num = det(sI - A + B C) - den
/// + D den.
pub fn ss2tf(sys: &Ss) -> Result<Tf> {
    if sys.b.ncols() != 1 || sys.c.nrows() != 1 {
        return Err(DesignError::Invalid(
            "ss2tf: single input and single output only".into(),
        ));
    }
    let den = poly_from_poles(&eig(&sys.a)?)?;
    let abc: DMatrix<f64> = &sys.a - &sys.b * &sys.c;
    let p = poly_from_poles(&eig(&abc)?)?;
    let d = sys.d[(0, 0)];
    let num: Vec<f64> = p.iter().zip(&den).map(|(x, y)| x - y + d * y).collect();
    Tf::new(num, den)
}

/// Discretises a transfer function (ZOH or Tustin) with sample time `t`; returns z-domain
/// coefficients (highest power of z first).
pub fn c2d_tf(g: &Tf, t: f64, method: Method) -> Result<Tf> {
    match method {
        Method::Tustin(prewarp) => {
            // s = k (z - 1) / (z + 1), k = 2 / T or w / tan(w T / 2).
            let k = match prewarp {
                Some(w) if w > 0.0 => w / (w * t / 2.0).tan(),
                _ => 2.0 / t,
            };
            let n = g.den.len() - 1;
            let sub = |c: &[f64]| -> Vec<f64> {
                let deg = c.len() - 1;
                let mut out = vec![0.0; n + 1];
                for (i, ci) in c.iter().enumerate() {
                    let pw = deg - i; // power of s
                                      // k^pw (z - 1)^pw (z + 1)^(n - pw)
                    let mut term = vec![ci * k.powi(pw as i32)];
                    for _ in 0..pw {
                        term = polymul(&term, &[1.0, -1.0]);
                    }
                    for _ in 0..(n - pw) {
                        term = polymul(&term, &[1.0, 1.0]);
                    }
                    for (o, tv) in out.iter_mut().zip(term) {
                        *o += tv;
                    }
                }
                out
            };
            let (num, den) = (sub(&g.num), sub(&g.den));
            let a0 = den[0];
            Tf::new(
                num.iter().map(|x| x / a0).collect(),
                den.iter().map(|x| x / a0).collect(),
            )
        }
        Method::Zoh | Method::Gbt(_) => {
            let d = c2d(&g.to_ss()?, t, method)?;
            ss2tf(&d)
        }
    }
}

/// Phase of G at w [deg] in (-360, 0].
pub fn phase_deg(g: &Tf, w: f64) -> f64 {
    let mut a = g.eval(Complex::new(0.0, w)).arg() * 180.0 / PI;
    while a > 0.0 {
        a -= 360.0;
    }
    a
}
