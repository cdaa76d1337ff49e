//! The fixed-wing airplane model of Beard & McLain (mavsim), in the chapter's frames.
//!
//! Lift blends the linear and the flat-plate lift with a sigmoid of (M, alpha0); drag is the
//! quadratic polar C_D_p + (C_L_0 + C_L_alpha alpha)^2 / (pi e AR); lift, drag and side force
//! are rotated from wind into body axes with R_BW (1.20-1.21); the propeller speed solves the
//! motor / propeller torque balance, a quadratic in Omega, for the throttle voltage and the
//! airspeed; thrust acts along body x and the propeller torque on the roll axis.

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use crate::model::{gravity_body, positive, Air, Breakdown, MassParams, Wind, N_IN};
use crate::rigid_body::{MassProps, State, N_ACT};

/// `[aero]` of a fixed-wing vehicle file (coefficients per radian; rates nondimensionalised
/// with b / 2Va or c / 2Va).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct AeroParams {
    pub s: f64,
    pub b: f64,
    pub c: f64,
    pub rho: f64,
    pub e: f64,
    pub m_blend: f64,
    pub alpha0: f64,
    pub epsilon: f64,
    pub c_d_p: f64,
    pub c_l_0: f64,
    pub c_d_0: f64,
    pub c_m_0: f64,
    pub c_l_alpha: f64,
    pub c_d_alpha: f64,
    pub c_m_alpha: f64,
    pub c_l_q: f64,
    pub c_d_q: f64,
    pub c_m_q: f64,
    pub c_l_delta_e: f64,
    pub c_d_delta_e: f64,
    pub c_m_delta_e: f64,
    pub c_y_0: f64,
    pub c_ell_0: f64,
    pub c_n_0: f64,
    pub c_y_beta: f64,
    pub c_ell_beta: f64,
    pub c_n_beta: f64,
    pub c_y_p: f64,
    pub c_ell_p: f64,
    pub c_n_p: f64,
    pub c_y_r: f64,
    pub c_ell_r: f64,
    pub c_n_r: f64,
    pub c_y_delta_a: f64,
    pub c_ell_delta_a: f64,
    pub c_n_delta_a: f64,
    pub c_y_delta_r: f64,
    pub c_ell_delta_r: f64,
    pub c_n_delta_r: f64,
}

/// `[propulsion]`: motor and propeller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct PropParams {
    pub d_prop: f64,
    pub kv_rpm_per_volt: f64,
    pub r_motor: f64,
    pub i0: f64,
    pub ncells: f64,
    pub v_cell: f64,
    pub c_q2: f64,
    pub c_q1: f64,
    pub c_q0: f64,
    pub c_t2: f64,
    pub c_t1: f64,
    pub c_t0: f64,
}

/// `[actuators]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceParams {
    /// Surface limit [rad].
    pub max_deflection_rad: f64,
    /// First-order lag of every channel [s] (0 = ideal).
    pub time_constant_s: f64,
    /// Surface rate limit [rad/s] (0 = none).
    pub rate_limit_rad_s: f64,
}

/// `[failsafe]`: commands held when the command stream is lost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct FixedWingFailsafe {
    pub elevator: f64,
    pub aileron: f64,
    pub rudder: f64,
    pub throttle: f64,
}

/// A fixed-wing vehicle file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct FixedWingParams {
    pub kind: String,
    pub name: String,
    pub mass: MassParams,
    pub aero: AeroParams,
    pub propulsion: PropParams,
    pub actuators: SurfaceParams,
    pub failsafe: FixedWingFailsafe,
}

/// A fixed-wing airplane ready to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct FixedWing {
    pub p: FixedWingParams,
    pub mass: MassProps,
    /// Aspect ratio b^2 / S.
    pub ar: f64,
    /// Motor constant KQ = KV in SI [V s / rad].
    pub kq: f64,
    /// Battery voltage at full throttle [V].
    pub v_max: f64,
}

/// Propeller thrust [N], torque [N m] and speed [rad/s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PropOutput {
    pub thrust: f64,
    pub torque: f64,
    pub omega: f64,
}

/// The rotation from wind to body axes R_BW(alpha, beta) (1.20): its first column is the
/// relative-wind direction in body axes (cos a cos b, sin b, sin a cos b), so drag acts along
/// -x_W and lift along -z_W, normal to the relative wind at any sideslip.
pub fn r_bw(alpha: f64, beta: f64) -> DMat3 {
    let (sa, ca) = alpha.sin_cos();
    let (sb, cb) = beta.sin_cos();
    // glam's DMat3 is built from columns: x_W, y_W, z_W in body axes.
    DMat3::from_cols(
        DVec3::new(ca * cb, sb, sa * cb),
        DVec3::new(-ca * sb, cb, -sa * sb),
        DVec3::new(-sa, 0.0, ca),
    )
}

impl FixedWing {
    /// Checks a parameter set.
    pub fn new(p: FixedWingParams) -> Result<Self, String> {
        let mass = p.mass.check()?;
        let a = &p.aero;
        for (name, v) in [
            ("aero.s", a.s),
            ("aero.b", a.b),
            ("aero.c", a.c),
            ("aero.rho", a.rho),
            ("aero.e", a.e),
        ] {
            if !positive(v) {
                return Err(format!("{name} must be positive (got {v})"));
            }
        }
        if !(p.propulsion.d_prop > 0.0
            && p.propulsion.kv_rpm_per_volt > 0.0
            && p.propulsion.r_motor > 0.0)
        {
            return Err("propulsion: d_prop, kv_rpm_per_volt and r_motor must be positive".into());
        }
        if p.propulsion.c_q0 <= 0.0 {
            return Err("propulsion.c_q0 must be positive (the torque balance is a quadratic with a = rho D^5 C_Q0 / (2 pi)^2)".into());
        }
        let act = &p.actuators;
        if !(act.max_deflection_rad > 0.0 && act.max_deflection_rad < PI / 2.0) {
            return Err(format!(
                "actuators.max_deflection_rad must be in (0, pi/2) (got {}): the surfaces move within +-max_deflection_rad",
                act.max_deflection_rad
            ));
        }
        for (name, v) in [
            ("actuators.time_constant_s", act.time_constant_s),
            ("actuators.rate_limit_rad_s", act.rate_limit_rad_s),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(format!("{name} must be 0 (none) or positive (got {v})"));
            }
        }
        // The failsafe is a command like any other: within the actuators' range.
        let f = &p.failsafe;
        let m = act.max_deflection_rad;
        for (name, v) in [
            ("failsafe.elevator", f.elevator),
            ("failsafe.aileron", f.aileron),
            ("failsafe.rudder", f.rudder),
        ] {
            if v.is_nan() || v.abs() > m {
                return Err(format!(
                    "{name} = {v} rad is outside the surfaces' range +-{m} (actuators.max_deflection_rad)"
                ));
            }
        }
        if !(0.0..=1.0).contains(&f.throttle) {
            return Err(format!(
                "failsafe.throttle = {} is outside the throttle's range 0..1",
                f.throttle
            ));
        }
        let ar = a.b * a.b / a.s;
        let kq = 60.0 / (2.0 * PI * p.propulsion.kv_rpm_per_volt);
        let v_max = p.propulsion.ncells * p.propulsion.v_cell;
        Ok(Self {
            mass,
            ar,
            kq,
            v_max,
            p,
        })
    }

    /// Lift coefficient of alpha: linear lift blended into flat-plate lift past stall.
    pub fn c_l(&self, alpha: f64) -> f64 {
        let a = &self.p.aero;
        let e1 = (-a.m_blend * (alpha - a.alpha0)).exp();
        let e2 = (a.m_blend * (alpha + a.alpha0)).exp();
        let sigma = (1.0 + e1 + e2) / ((1.0 + e1) * (1.0 + e2));
        let flat = 2.0 * alpha.signum() * alpha.sin().powi(2) * alpha.cos();
        (1.0 - sigma) * (a.c_l_0 + a.c_l_alpha * alpha) + sigma * flat
    }

    /// Drag coefficient of alpha: the quadratic polar.
    pub fn c_d(&self, alpha: f64) -> f64 {
        let a = &self.p.aero;
        a.c_d_p + (a.c_l_0 + a.c_l_alpha * alpha).powi(2) / (PI * a.e * self.ar)
    }

    /// Propeller at airspeed `va` and throttle `delta_t` (0..1).
    pub fn propeller(&self, va: f64, delta_t: f64) -> PropOutput {
        let pp = &self.p.propulsion;
        let rho = self.p.aero.rho;
        let d = pp.d_prop;
        let v_in = self.v_max * delta_t;
        // Torque balance rho D^5 C_Q(J) Omega^2 / (2 pi)^2 = KQ (V_in - KQ Omega) / R - KQ i0.
        let a = rho * d.powi(5) * pp.c_q0 / (2.0 * PI).powi(2);
        let b = rho * d.powi(4) * pp.c_q1 * va / (2.0 * PI) + self.kq * self.kq / pp.r_motor;
        let c = rho * d.powi(3) * pp.c_q2 * va * va - self.kq * v_in / pp.r_motor + self.kq * pp.i0;
        let disc = (b * b - 4.0 * a * c).max(0.0);
        let omega = ((-b + disc.sqrt()) / (2.0 * a)).max(0.0);
        if omega < 1e-6 {
            return PropOutput {
                thrust: 0.0,
                torque: 0.0,
                omega: 0.0,
            };
        }
        let j = 2.0 * PI * va / (omega * d);
        let c_t = pp.c_t2 * j * j + pp.c_t1 * j + pp.c_t0;
        let c_q = pp.c_q2 * j * j + pp.c_q1 * j + pp.c_q0;
        let n = omega / (2.0 * PI);
        PropOutput {
            thrust: rho * n * n * d.powi(4) * c_t,
            torque: rho * n * n * d.powi(5) * c_q,
            omega,
        }
    }

    /// Commands within their limits: surfaces +-max, throttle 0..1.
    pub fn saturate(&self, cmd: &[f64; N_IN]) -> [f64; N_ACT] {
        let m = self.p.actuators.max_deflection_rad;
        [
            cmd[0].clamp(-m, m),
            cmd[1].clamp(-m, m),
            cmd[2].clamp(-m, m),
            cmd[3].clamp(0.0, 1.0),
        ]
    }

    /// Effective actuator values and actuator-state derivatives (lag, rate limit).
    pub fn actuators(&self, x: &State, cmd: &[f64; N_IN]) -> ([f64; N_IN], [f64; N_ACT]) {
        let sat = self.saturate(cmd);
        let tau = self.p.actuators.time_constant_s;
        if tau <= 0.0 {
            return (sat, [0.0; N_ACT]);
        }
        let rl = self.p.actuators.rate_limit_rad_s;
        let mut d = [0.0; N_ACT];
        for i in 0..N_ACT {
            d[i] = (sat[i] - x.act[i]) / tau;
            if rl > 0.0 && i < 3 {
                d[i] = d[i].clamp(-rl, rl);
            }
        }
        (x.act, d)
    }

    /// Forces and moments for effective inputs `u` = (delta_e, delta_a, delta_r, delta_t).
    pub fn forces(&self, x: &State, u: &[f64; N_IN], wind: &Wind) -> Breakdown {
        let a = &self.p.aero;
        let air = Air::of(x, wind, a.rho);
        let [de, da, dr, dt] = *u;
        let (alpha, beta, va, qbar) = (air.alpha, air.beta, air.va, air.qbar);
        // Rates relative to the air mass (gust rotation, 1.52).
        let w = x.w - wind.gust_rates;
        let (kb, kc) = if va > 1e-3 {
            (a.b / (2.0 * va), a.c / (2.0 * va))
        } else {
            (0.0, 0.0)
        };
        let lift = qbar * a.s * (self.c_l(alpha) + a.c_l_q * kc * w.y + a.c_l_delta_e * de);
        let drag = qbar * a.s * (self.c_d(alpha) + a.c_d_q * kc * w.y + a.c_d_delta_e * de);
        let side = qbar
            * a.s
            * (a.c_y_0
                + a.c_y_beta * beta
                + a.c_y_p * kb * w.x
                + a.c_y_r * kb * w.z
                + a.c_y_delta_a * da
                + a.c_y_delta_r * dr);
        let f_aero = r_bw(alpha, beta) * DVec3::new(-drag, side, -lift); // (1.20-1.21)
        let m_aero = DVec3::new(
            qbar * a.s
                * a.b
                * (a.c_ell_0
                    + a.c_ell_beta * beta
                    + a.c_ell_p * kb * w.x
                    + a.c_ell_r * kb * w.z
                    + a.c_ell_delta_a * da
                    + a.c_ell_delta_r * dr),
            qbar * a.s
                * a.c
                * (a.c_m_0 + a.c_m_alpha * alpha + a.c_m_q * kc * w.y + a.c_m_delta_e * de),
            qbar * a.s
                * a.b
                * (a.c_n_0
                    + a.c_n_beta * beta
                    + a.c_n_p * kb * w.x
                    + a.c_n_r * kb * w.z
                    + a.c_n_delta_a * da
                    + a.c_n_delta_r * dr),
        );
        let prop = self.propeller(va, dt);
        Breakdown {
            f_aero,
            // F_prop,B = |F_p| (cos aT, 0, -sin aT) with the thrust line along x (1.22).
            f_prop: DVec3::new(prop.thrust, 0.0, 0.0),
            f_grav: gravity_body(x, self.mass.m, self.p.mass.g),
            m_aero,
            // The reaction of the propeller torque acts on the roll axis.
            m_prop: DVec3::new(-prop.torque, 0.0, 0.0),
            air,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vehicle;

    #[test]
    fn r_bw_is_a_rotation_with_the_relative_wind_as_its_x_axis() {
        for (a, b) in [
            (0.0, 0.0),
            (0.1, 0.0),
            (0.0, 0.2),
            (0.15, -0.3),
            (-0.2, 0.5),
        ] {
            let r = r_bw(a, b);
            let e = (r.transpose() * r - DMat3::IDENTITY).to_cols_array();
            assert!(
                e.iter().all(|x| x.abs() < 1e-15),
                "{a} {b}: not orthonormal"
            );
            assert!((r.determinant() - 1.0).abs() < 1e-15);
            // v_a = Va (cos a cos b, sin b, sin a cos b) has alpha = a and beta = b (1.49).
            let x = r.col(0);
            assert!((x.z.atan2(x.x) - a).abs() < 1e-15 && (x.y.asin() - b).abs() < 1e-15);
        }
    }

    #[test]
    fn drag_acts_along_the_relative_wind_and_lift_normal_to_it_at_any_sideslip() {
        let Vehicle::FixedWing(fw) = Vehicle::load("aerosonde").unwrap() else {
            unreachable!()
        };
        let a = &fw.p.aero;
        for (alpha, beta) in [(0.05, 0.0), (0.1, 0.2), (-0.05, -0.3), (0.2, 0.4)] {
            let va = 25.0;
            let dir = r_bw(alpha, beta).col(0);
            let x = State {
                v: dir * va,
                ..State::default()
            };
            let f = fw.forces(&x, &[0.0; N_IN], &Wind::default());
            assert!((f.air.alpha - alpha).abs() < 1e-12 && (f.air.beta - beta).abs() < 1e-12);
            let qs = f.air.qbar * a.s;
            // Zero rates and surfaces: D = Qbar S C_D(alpha), L = Qbar S C_L(alpha),
            // Y = Qbar S (C_Y0 + C_Yb beta) (1.20-1.21).
            let (d, l) = (qs * fw.c_d(alpha), qs * fw.c_l(alpha));
            let y = qs * (a.c_y_0 + a.c_y_beta * beta);
            let tol = 1e-12 * (d.abs() + l.abs() + y.abs());
            // Along the wind: -D; along y_W: Y; along -z_W (the lift direction): L.
            assert!((f.f_aero.dot(dir) + d).abs() < tol, "{alpha} {beta}: drag");
            assert!((f.f_aero.dot(r_bw(alpha, beta).col(1)) - y).abs() < tol);
            assert!(
                (-f.f_aero.dot(r_bw(alpha, beta).col(2)) - l).abs() < tol,
                "lift"
            );
            // Lift is normal to the relative wind: the force minus the drag and side force
            // has no component along v_a.
            let lift = f.f_aero + dir * d - r_bw(alpha, beta).col(1) * y;
            assert!(lift.dot(dir).abs() < tol && (lift.length() - l.abs()).abs() < tol);
        }
    }
}
