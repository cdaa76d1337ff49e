//! Quaternion attitude control (1.62-1.66) in the Hamilton convention of EQUATIONS.md:
//! q_e = q_a^-1 * q_d, the rotation from the actual to the desired body frame in body axes,
//! and one of the consistent laws, which give the same command for q_e and -q_e (no
//! unwinding). The output is an angular-acceleration demand [rad/s^2] per axis; the node
//! multiplies it by the inertia and hands the torque to the vehicle's allocation.

use glam::{DQuat, DVec3};

/// Which consistent law (1.64), (1.65) or (1.66).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AttitudeLaw {
    /// u = sgn(q_e0) Kp vec(q_e) - Kd w (1.64).
    Sign,
    /// u = (q_e0 / 2) Kp vec(q_e) - Kd w (1.65): smooth through 180 deg, weak near it.
    HalfScalar,
    /// u = (theta_e / sin(theta_e / 2)) Kp vec(q_e) - Kd w (1.66): proportional to the angle.
    Angle,
}

/// The attitude law with per-axis gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attitude {
    pub law: AttitudeLaw,
    /// Gain on vec(q_e) per body axis [1/s^2].
    pub kp: DVec3,
    /// Rate damping per body axis [1/s].
    pub kd: DVec3,
    /// Limit of the demand per axis [rad/s^2].
    pub max_accel: DVec3,
}

/// Hamilton (q0, qx, qy, qz) array to glam.
#[inline]
pub fn quat(q: [f64; 4]) -> DQuat {
    DQuat::from_xyzw(q[1], q[2], q[3], q[0])
}

impl Attitude {
    /// Angular-acceleration demand for actual attitude `q_a`, desired `q_d` (both body to
    /// NED) and body rates `w` [rad/s]; returns (demand, saturated).
    #[inline]
    pub fn step(&self, q_a: DQuat, q_d: DQuat, w: DVec3, w_ff: DVec3) -> (DVec3, bool) {
        let q_e = q_a.conjugate() * q_d; // (1.62)-(1.63), Hamilton
        let v = DVec3::new(q_e.x, q_e.y, q_e.z);
        let e0 = q_e.w;
        let k = match self.law {
            AttitudeLaw::Sign => {
                if e0 >= 0.0 {
                    1.0
                } else {
                    -1.0
                }
            } // (1.64)
            AttitudeLaw::HalfScalar => e0 / 2.0, // (1.65)
            AttitudeLaw::Angle => {
                // (1.66), in the hemisphere q_e0 >= 0: theta_e / sin(theta_e / 2).
                let (e0h, s) = if e0 >= 0.0 { (e0, 1.0) } else { (-e0, -1.0) };
                let th = 2.0 * e0h.clamp(-1.0, 1.0).acos();
                let sh = (th / 2.0).sin();
                s * if sh > 1e-9 { th / sh } else { 2.0 }
            }
        };
        let u = self.kp * v * k - self.kd * (w - w_ff);
        let c = u.clamp(-self.max_accel, self.max_accel);
        (c, c != u)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law(l: AttitudeLaw) -> Attitude {
        Attitude {
            law: l,
            kp: DVec3::splat(100.0),
            kd: DVec3::splat(10.0),
            max_accel: DVec3::splat(1e9),
        }
    }

    #[test]
    fn flipping_the_sign_of_the_measured_quaternion_changes_nothing() {
        let q_a = DQuat::from_euler(glam::EulerRot::ZYX, 0.4, -0.2, 0.7);
        let q_d = DQuat::from_euler(glam::EulerRot::ZYX, -1.0, 0.3, 0.1);
        let w = DVec3::new(0.1, -0.3, 0.2);
        for l in [
            AttitudeLaw::Sign,
            AttitudeLaw::HalfScalar,
            AttitudeLaw::Angle,
        ] {
            let (a, _) = law(l).step(q_a, q_d, w, DVec3::ZERO);
            let (b, _) = law(l).step(-q_a, q_d, w, DVec3::ZERO);
            assert!((a - b).length() < 1e-12, "{l:?}");
        }
    }

    #[test]
    fn rolled_right_gives_a_left_roll_demand_proportional_to_the_error() {
        // Roll right by 0.1 rad: vec(q_e) = -sin(0.05) x, the demand rolls back left.
        let q_a = DQuat::from_rotation_x(0.1);
        let (u, _) = law(AttitudeLaw::Angle).step(q_a, DQuat::IDENTITY, DVec3::ZERO, DVec3::ZERO);
        // (1.66): Kp theta_e n = 100 * 0.1 * (-x).
        assert!((u - DVec3::new(-10.0, 0.0, 0.0)).length() < 1e-9, "{u}");
        let (u, _) = law(AttitudeLaw::Sign).step(q_a, DQuat::IDENTITY, DVec3::ZERO, DVec3::ZERO);
        assert!((u.x + 100.0 * 0.05f64.sin()).abs() < 1e-12);
    }

    #[test]
    fn a_manoeuvre_of_180_minus_epsilon_takes_the_short_way() {
        let eps = 0.05;
        // Desired: yaw +(pi - eps) from identity. Short way: positive yaw demand.
        let q_d = DQuat::from_rotation_z(std::f64::consts::PI - eps);
        for l in [
            AttitudeLaw::Sign,
            AttitudeLaw::HalfScalar,
            AttitudeLaw::Angle,
        ] {
            let (u, _) = law(l).step(DQuat::IDENTITY, q_d, DVec3::ZERO, DVec3::ZERO);
            assert!(u.z > 0.0, "{l:?}: {u}");
            // The same target reached the long way round (-(pi + eps)) is the same rotation.
            let q_long = DQuat::from_rotation_z(-(std::f64::consts::PI + eps));
            let (v, _) = law(l).step(DQuat::IDENTITY, q_long, DVec3::ZERO, DVec3::ZERO);
            assert!((u - v).length() < 1e-9, "{l:?}");
        }
    }

    #[test]
    fn rate_damping_and_saturation() {
        let mut a = law(AttitudeLaw::Sign);
        a.max_accel = DVec3::splat(5.0);
        let (u, sat) = a.step(
            DQuat::IDENTITY,
            DQuat::IDENTITY,
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::ZERO,
        );
        assert!(sat && (u.x + 5.0).abs() < 1e-12);
    }
}
