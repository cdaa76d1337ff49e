//! Trim (chapter 1.2.4.1): relative equilibria, where body velocity and rates are constant
//! under constant inputs: straight lines and vertical-axis helices at constant Va, alpha,
//! beta (fixed-wing), and hover or constant-velocity flight (quadrotor).
//!
//! Each trim is a Newton solve with a numerical Jacobian and a backtracking line search on the
//! body accelerations; the residual is reported, and a trim that needs inputs beyond their
//! limits or does not converge is refused with the reason.

use glam::DVec3;
use nalgebra::{SMatrix, SVector};
use serde::Serialize;

use crate::fixedwing::FixedWing;
use crate::quadrotor::Quadrotor;
use crate::rigid_body::State;
use crate::rotation::{euler_to_quat, quat_to_euler};
use crate::vehicle::{Vehicle, Wind, N_IN};

/// A converged trim.
#[derive(Debug, Clone, Serialize)]
pub struct Trim {
    pub state: State,
    /// Inputs that hold it (the vehicle's input order).
    pub input: [f64; N_IN],
    pub va: f64,
    pub alpha: f64,
    pub beta: f64,
    pub phi: f64,
    pub theta: f64,
    /// Flight-path angle [rad].
    pub gamma: f64,
    /// Heading rate [rad/s].
    pub psi_dot: f64,
    /// |(U', V', W', P', Q', R')| at the solution.
    pub residual: f64,
    pub iterations: usize,
}

/// What to trim for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrimRequest {
    /// Airspeed (fixed-wing) or ground speed (quadrotor) [m/s].
    pub va: f64,
    /// Flight-path angle, positive climbing [rad].
    pub gamma: f64,
    /// Turn radius [m], positive turning right; None for a straight line.
    pub radius: Option<f64>,
    /// Course for the quadrotor's constant velocity [rad] (heading stays 0).
    pub course: f64,
}

impl TrimRequest {
    /// Straight and level at `va`.
    pub fn level(va: f64) -> Self {
        Self {
            va,
            gamma: 0.0,
            radius: None,
            course: 0.0,
        }
    }
}

/// Why no trim was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrimError {
    #[error("no trim at Va = {va} m/s, gamma = {gamma_deg:.2} deg{}: {why}", .radius.map(|r| format!(", R = {r} m")).unwrap_or_default())]
    NoTrim {
        va: f64,
        gamma_deg: f64,
        radius: Option<f64>,
        why: String,
    },
    #[error("bad trim request: {0}")]
    Request(String),
}

/// Newton's method on f(z) = 0 with a numerical Jacobian and a backtracking line search.
fn newton<const N: usize>(
    f: impl Fn(&SVector<f64, N>) -> SVector<f64, N>,
    mut z: SVector<f64, N>,
    tol: f64,
) -> Result<(SVector<f64, N>, f64, usize), String> {
    let mut r = f(&z);
    for it in 0..100 {
        let norm = r.norm();
        if !norm.is_finite() {
            return Err("the model returned non-finite accelerations".into());
        }
        if norm < tol {
            return Ok((z, norm, it));
        }
        let mut jac = SMatrix::<f64, N, N>::zeros();
        for j in 0..N {
            let h = 1e-7 * (1.0 + z[j].abs());
            let mut zp = z;
            let mut zm = z;
            zp[j] += h;
            zm[j] -= h;
            jac.set_column(j, &((f(&zp) - f(&zm)) / (2.0 * h)));
        }
        let jd = nalgebra::DMatrix::from_column_slice(N, N, jac.as_slice());
        let rd = nalgebra::DVector::from_column_slice(r.as_slice());
        let sd = jd
            .lu()
            .solve(&(-rd))
            .ok_or("the trim Jacobian is singular (the inputs cannot balance the accelerations)")?;
        let step = SVector::<f64, N>::from_column_slice(sd.as_slice());
        let mut t = 1.0;
        loop {
            let zn = z + step * t;
            let rn = f(&zn);
            if rn.norm() < norm || t < 1e-4 {
                z = zn;
                r = rn;
                break;
            }
            t /= 2.0;
        }
    }
    Err(format!(
        "Newton did not converge (residual {:.3e} after 100 iterations)",
        r.norm()
    ))
}

fn accel(v: &Vehicle, x: &State, u: &[f64; N_IN]) -> SVector<f64, 6> {
    let (d, _) = v.derivative(x, u, &Wind::default());
    SVector::<f64, 6>::new(d.v.x, d.v.y, d.v.z, d.w.x, d.w.y, d.w.z)
}

/// Trims `vehicle` for `req`.
pub fn trim(vehicle: &Vehicle, req: &TrimRequest) -> Result<Trim, TrimError> {
    if !(req.va.is_finite() && req.va >= 0.0) {
        return Err(TrimError::Request(format!(
            "va = {} must be a non-negative speed",
            req.va
        )));
    }
    if let Some(r) = req.radius {
        if !(r.is_finite() && r.abs() > 1.0) {
            return Err(TrimError::Request(format!(
                "radius {r} m: give |R| > 1 m, or no radius for a straight line"
            )));
        }
    }
    match vehicle {
        Vehicle::FixedWing(fw) => trim_fixed_wing(vehicle, fw, req),
        Vehicle::Quadrotor(q) => trim_quadrotor(vehicle, q, req),
    }
}

/// The state of a coordinated (beta = 0) relative equilibrium with alpha and phi.
fn fixed_wing_state(va: f64, gamma: f64, psi_dot: f64, alpha: f64, phi: f64) -> (State, f64) {
    let (u, w) = (va * alpha.cos(), va * alpha.sin());
    // Climb rate from the kinematics: u sin(th) - w cos(ph) cos(th) = Va sin(gamma).
    let (a, b) = (u, w * phi.cos());
    let theta = b.atan2(a)
        + (va * gamma.sin() / (a * a + b * b).sqrt())
            .clamp(-1.0, 1.0)
            .asin();
    // R_IB w_B = (0, 0, psi_dot): body rates of a vertical-axis helix.
    let rates = DVec3::new(
        -theta.sin(),
        phi.sin() * theta.cos(),
        phi.cos() * theta.cos(),
    ) * psi_dot;
    let x = State {
        v: DVec3::new(u, 0.0, w),
        q: euler_to_quat(phi, theta, 0.0),
        w: rates,
        ..Default::default()
    };
    (x, theta)
}

fn trim_fixed_wing(v: &Vehicle, fw: &FixedWing, req: &TrimRequest) -> Result<Trim, TrimError> {
    let no = |why: String| TrimError::NoTrim {
        va: req.va,
        gamma_deg: req.gamma.to_degrees(),
        radius: req.radius,
        why,
    };
    if req.va < 1.0 {
        return Err(no("a fixed-wing airplane needs airspeed".into()));
    }
    let g = fw.p.mass.g;
    let psi_dot = req
        .radius
        .map(|r| req.va * req.gamma.cos() / r)
        .unwrap_or(0.0);
    // Unknowns: alpha, phi, delta_e, delta_t, delta_a, delta_r (beta = 0, coordinated).
    let build = |z: &SVector<f64, 6>| {
        let (mut x, _) = fixed_wing_state(req.va, req.gamma, psi_dot, z[0], z[1]);
        let u = [z[2], z[4], z[5], z[3]];
        v.settle_actuators(&mut x, &u);
        (x, u)
    };
    let f = |z: &SVector<f64, 6>| {
        let (x, u) = build(z);
        // Evaluate without input limits: the limits are checked on the solution.
        let b = fw.forces(&x, &u, &Wind::default());
        let d = crate::rigid_body::rigid_derivative(&x, &fw.mass, b.force(), b.moment());
        SVector::<f64, 6>::new(d.v.x, d.v.y, d.v.z, d.w.x, d.w.y, d.w.z)
    };
    let phi0 = (req.va * psi_dot / g).atan();
    let z0 = SVector::<f64, 6>::from([0.05, phi0, -0.1, 0.5, 0.0, 0.0]);
    let (z, residual, iterations) = newton(f, z0, 1e-9).map_err(no)?;
    let (x, u) = build(&z);
    let alpha = z[0];
    if alpha.abs() > fw.p.aero.alpha0 {
        return Err(no(format!(
            "alpha = {:.1} deg is past stall (alpha0 = {:.1} deg): Va is below the stall speed",
            alpha.to_degrees(),
            fw.p.aero.alpha0.to_degrees()
        )));
    }
    let m = fw.p.actuators.max_deflection_rad;
    for (i, name) in ["delta_e", "delta_a", "delta_r"].iter().enumerate() {
        if u[i].abs() > m {
            return Err(no(format!(
                "{name} = {:.3} rad is beyond the +-{m} rad limit",
                u[i]
            )));
        }
    }
    if !(0.0..=1.0).contains(&u[3]) {
        return Err(no(format!(
            "throttle delta_t = {:.3} is outside 0..1",
            u[3]
        )));
    }
    let check = accel(v, &x, &u).norm();
    let (phi, theta, _) = quat_to_euler(x.q);
    Ok(Trim {
        state: x,
        input: u,
        va: req.va,
        alpha,
        beta: 0.0,
        phi,
        theta,
        gamma: req.gamma,
        psi_dot,
        residual: check.max(residual),
        iterations,
    })
}

fn trim_quadrotor(v: &Vehicle, q: &Quadrotor, req: &TrimRequest) -> Result<Trim, TrimError> {
    let no = |why: String| TrimError::NoTrim {
        va: req.va,
        gamma_deg: req.gamma.to_degrees(),
        radius: req.radius,
        why,
    };
    if req.radius.is_some() {
        return Err(TrimError::Request(
            "quadrotor trims are hover or constant velocity; give no radius".into(),
        ));
    }
    let (sg, cg) = req.gamma.sin_cos();
    let v_ned = DVec3::new(
        req.va * cg * req.course.cos(),
        req.va * cg * req.course.sin(),
        -req.va * sg,
    );
    let wmax = q.p.rotors.max_rot_velocity;
    // Unknowns: phi, theta, common rotor speed as a fraction of max.
    let build = |z: &SVector<f64, 3>| {
        let qa = euler_to_quat(z[0], z[1], 0.0);
        let mut x = State {
            q: qa,
            ..Default::default()
        };
        x.v = x.r_ib().transpose() * v_ned;
        let u = [z[2]; N_IN];
        x.act = [z[2] * wmax; N_IN];
        (x, u)
    };
    let f = |z: &SVector<f64, 3>| {
        let (x, _) = build(z);
        let b = q.forces(&x, &x.act, &Wind::default());
        b.force() / q.mass.m
    };
    let f3 = |z: &SVector<f64, 3>| {
        let a = f(z);
        SVector::<f64, 3>::new(a.x, a.y, a.z)
    };
    let z0 = SVector::<f64, 3>::new(0.0, 0.0, q.hover_speed() / wmax);
    let (z, residual, iterations) = newton(f3, z0, 1e-10).map_err(no)?;
    if !(0.0..=1.0).contains(&z[2]) {
        return Err(no(format!(
            "rotors would need {:.0} % of their maximum speed",
            z[2] * 100.0
        )));
    }
    let (x, u) = build(&z);
    let check = accel(v, &x, &u).norm();
    Ok(Trim {
        state: x,
        input: u,
        va: req.va,
        alpha: 0.0,
        beta: 0.0,
        phi: z[0],
        theta: z[1],
        gamma: req.gamma,
        psi_dot: 0.0,
        residual: check.max(residual),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn x500_hover_balances_weight() {
        let v = Vehicle::load("x500").unwrap();
        let t = trim(&v, &TrimRequest::level(0.0)).unwrap();
        let Vehicle::Quadrotor(q) = &v else {
            unreachable!()
        };
        let w = t.state.act[0];
        // Four rotors of k w^2 carry m g.
        let thrust = 4.0 * q.p.rotors.motor_constant * w * w;
        assert!((thrust - q.mass.m * q.p.mass.g).abs() < 1e-8, "{thrust}");
        assert!((w - q.hover_speed()).abs() < 1e-6);
        assert!(t.phi.abs() < 1e-12 && t.theta.abs() < 1e-12);
        assert!(t.residual < 1e-9);
    }

    #[test]
    fn x500_forward_flight_tilts_against_rotor_drag() {
        let v = Vehicle::load("x500").unwrap();
        let t = trim(&v, &TrimRequest::level(5.0)).unwrap();
        // Flying north the drag points south: the thrust must tilt nose-down (theta < 0).
        assert!(t.theta < -0.01, "{}", t.theta);
        assert!(t.phi.abs() < 1e-9);
        assert!(t.residual < 1e-9);
    }

    #[test]
    fn aerosonde_level_climb_and_turn_trims() {
        let v = Vehicle::load("aerosonde").unwrap();
        let level = trim(&v, &TrimRequest::level(25.0)).unwrap();
        assert!(level.residual < 1e-8, "{}", level.residual);
        assert!(
            level.alpha > 0.0 && level.alpha < 0.15,
            "alpha {}",
            level.alpha
        );
        // The propeller torque needs a little aileron, and beta = 0 then a bank of 1e-4 rad,
        // so theta = atan2(w cos(phi), u) equals alpha to within alpha phi^2 / 2.
        assert!(level.phi.abs() < 1e-3);
        assert!(
            (level.theta - level.alpha).abs() < 1e-6,
            "level: theta = alpha"
        );
        // Beard & McLain's mavsim trims the same model at Va = 25 m/s to alpha 0.0501 rad,
        // delta_e -0.1248 rad, delta_t 0.6768.
        assert!((level.alpha - 0.0501).abs() < 5e-4, "{}", level.alpha);
        assert!((level.input[0] + 0.1248).abs() < 1e-3, "{}", level.input[0]);
        assert!((level.input[3] - 0.6768).abs() < 1e-3, "{}", level.input[3]);
        assert!(
            level.input[0] < 0.0,
            "elevator trailing edge up to hold the nose"
        );
        assert!(level.input[3] > 0.2 && level.input[3] < 1.0);
        let climb = trim(
            &v,
            &TrimRequest {
                gamma: 3f64.to_radians(),
                ..TrimRequest::level(25.0)
            },
        )
        .unwrap();
        assert!(
            climb.input[3] > level.input[3],
            "climbing takes more throttle"
        );
        assert!((climb.theta - climb.alpha - climb.gamma).abs() < 1e-6);
        let r = 150.0;
        let turn = trim(
            &v,
            &TrimRequest {
                radius: Some(r),
                ..TrimRequest::level(25.0)
            },
        )
        .unwrap();
        // A coordinated level turn banks by about atan(V^2 / (g R)).
        let expect = (25.0f64 * 25.0 / (9.81 * r)).atan();
        assert!((turn.phi - expect).abs() < 0.03, "{} vs {expect}", turn.phi);
        assert!((turn.psi_dot - 25.0 / r).abs() < 1e-12);
        assert!(turn.residual < 1e-8);
    }

    #[test]
    fn below_stall_there_is_no_trim() {
        let v = Vehicle::load("aerosonde").unwrap();
        let e = trim(&v, &TrimRequest::level(8.0)).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("no trim at Va = 8 m/s"), "{msg}");
    }
}
