//! The 6-DOF rigid body (chapter 1.2.1, equations (1.1)-(1.6)) and its RK4 integration.
//!
//! State: position NED, body velocity (U, V, W), attitude quaternion (body to NED, scalar
//! first), body rates (P, Q, R), plus up to four actuator states (the vehicle's: motor speeds
//! of a quadrotor). Forces and moments are in body axes.

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::rotation::{quat_derivative, quat_normalize, quat_to_rot};

/// Number of actuator states carried with the rigid body.
pub const N_ACT: usize = 4;

/// Full plant state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Position, NED [m].
    pub p: DVec3,
    /// Velocity in body axes (U, V, W) [m/s].
    pub v: DVec3,
    /// Attitude quaternion (q0, qx, qy, qz), body to NED.
    pub q: [f64; 4],
    /// Body rates (P, Q, R) [rad/s].
    pub w: DVec3,
    /// Actuator states (vehicle-specific).
    pub act: [f64; N_ACT],
}

impl Default for State {
    fn default() -> Self {
        Self {
            p: DVec3::ZERO,
            v: DVec3::ZERO,
            q: [1.0, 0.0, 0.0, 0.0],
            w: DVec3::ZERO,
            act: [0.0; N_ACT],
        }
    }
}

impl State {
    /// self + h * d, component-wise (d is a derivative in the same layout).
    #[inline]
    pub fn add_scaled(&self, d: &State, h: f64) -> State {
        let mut act = self.act;
        for (a, da) in act.iter_mut().zip(d.act) {
            *a += h * da;
        }
        State {
            p: self.p + d.p * h,
            v: self.v + d.v * h,
            q: [
                self.q[0] + h * d.q[0],
                self.q[1] + h * d.q[1],
                self.q[2] + h * d.q[2],
                self.q[3] + h * d.q[3],
            ],
            w: self.w + d.w * h,
            act,
        }
    }

    /// R_IB of the attitude.
    #[inline]
    pub fn r_ib(&self) -> DMat3 {
        quat_to_rot(self.q)
    }

    /// Velocity in NED [m/s].
    #[inline]
    pub fn velocity_ned(&self) -> DVec3 {
        self.r_ib() * self.v
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.p.is_finite()
            && self.v.is_finite()
            && self.w.is_finite()
            && self.q.iter().all(|x| x.is_finite())
            && self.act.iter().all(|x| x.is_finite())
    }
}

/// Mass properties with the x-z symmetry plane (J = [[Jx, 0, -Jxz], [0, Jy, 0], [-Jxz, 0, Jz]]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassProps {
    /// Mass [kg].
    pub m: f64,
    pub j: DMat3,
    pub j_inv: DMat3,
}

impl MassProps {
    /// Mass [kg] and inertia [kg m^2]; `jxz` is the product of inertia of (1.3)-(1.4).
    pub fn new(m: f64, jx: f64, jy: f64, jz: f64, jxz: f64) -> Self {
        let j = DMat3::from_cols(
            DVec3::new(jx, 0.0, -jxz),
            DVec3::new(0.0, jy, 0.0),
            DVec3::new(-jxz, 0.0, jz),
        );
        Self {
            m,
            j,
            j_inv: j.inverse(),
        }
    }
}

/// Rigid-body part of the derivative for body force `f` and moment `m` [N, N m]; the
/// actuator derivatives are left zero (the vehicle fills them).
#[inline]
pub fn rigid_derivative(x: &State, mp: &MassProps, f: DVec3, m: DVec3) -> State {
    let r = x.r_ib();
    State {
        p: r * x.v,                                // (1.5)
        v: f / mp.m - x.w.cross(x.v),              // (1.1)-(1.2)
        q: quat_derivative(x.q, x.w),              // (1.10)
        w: mp.j_inv * (m - x.w.cross(mp.j * x.w)), // (1.3)-(1.4) with Jxz
        act: [0.0; N_ACT],
    }
}

/// One classical RK4 step of `f` over `dt`, then the quaternion renormalised.
#[inline]
pub fn rk4(x: &State, dt: f64, f: impl Fn(&State) -> State) -> State {
    let k1 = f(x);
    let k2 = f(&x.add_scaled(&k1, dt / 2.0));
    let k3 = f(&x.add_scaled(&k2, dt / 2.0));
    let k4 = f(&x.add_scaled(&k3, dt));
    let mut out = *x;
    out = out.add_scaled(&k1, dt / 6.0);
    out = out.add_scaled(&k2, dt / 3.0);
    out = out.add_scaled(&k3, dt / 3.0);
    out = out.add_scaled(&k4, dt / 6.0);
    out.q = quat_normalize(out.q);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torque_free_body_conserves_momentum_and_energy_for_100_s() {
        // Aerosonde inertia (with Jxz coupling) tumbling about all three axes.
        let mp = MassProps::new(11.0, 0.8244, 1.135, 1.759, 0.1204);
        let mut x = State {
            w: DVec3::new(1.2, -0.7, 0.9),
            ..Default::default()
        };
        let h_i = |x: &State| x.r_ib() * (mp.j * x.w);
        let e = |x: &State| 0.5 * x.w.dot(mp.j * x.w);
        let (h0, e0) = (h_i(&x), e(&x));
        let dt = 1e-3;
        for _ in 0..100_000 {
            x = rk4(&x, dt, |s| {
                rigid_derivative(s, &mp, DVec3::ZERO, DVec3::ZERO)
            });
        }
        let dh = (h_i(&x) - h0).length() / h0.length();
        let de = (e(&x) - e0).abs() / e0;
        assert!(dh < 1e-6, "angular momentum drift {dh}");
        assert!(de < 1e-6, "energy drift {de}");
        let n = x.q.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!((n - 1.0).abs() < 1e-12);
    }

    #[test]
    fn free_fall_matches_g_t_squared_over_two() {
        let mp = MassProps::new(2.0, 0.02, 0.02, 0.04, 0.0);
        // Pitched and rolled: gravity expressed in body axes, velocity integrated in body axes.
        let q = crate::rotation::euler_to_quat(0.4, -0.3, 1.0);
        let mut x = State {
            q,
            ..Default::default()
        };
        let g = 9.81;
        let dt = 1e-3;
        for _ in 0..3000 {
            x = rk4(&x, dt, |s| {
                let f = s.r_ib().transpose() * DVec3::new(0.0, 0.0, mp.m * g);
                rigid_derivative(s, &mp, f, DVec3::ZERO)
            });
        }
        let t = 3.0;
        assert!((x.p.z - 0.5 * g * t * t).abs() < 1e-9, "{}", x.p.z);
        assert!(x.p.x.abs() < 1e-9 && x.p.y.abs() < 1e-9);
        assert!((x.velocity_ned().z - g * t).abs() < 1e-9);
    }
}
