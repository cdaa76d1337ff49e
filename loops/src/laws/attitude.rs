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

impl AttitudeLaw {
    /// The gain on vec(q_e) that gives natural frequency `wn` [rad/s] in angle for small
    /// errors, where vec(q_e) ~ (theta / 2) n and q_e0 ~ 1:
    /// (1.64) u ~ Kp theta / 2, so Kp = 2 wn^2; (1.65) u ~ Kp theta / 4, so Kp = 4 wn^2;
    /// (1.66) u = Kp theta, so Kp = wn^2. [1/s^2]
    pub fn kp_for(self, wn: f64) -> f64 {
        match self {
            AttitudeLaw::Sign => 2.0 * wn * wn,
            AttitudeLaw::HalfScalar => 4.0 * wn * wn,
            AttitudeLaw::Angle => wn * wn,
        }
    }
}

/// The -3 dB bandwidth [rad/s] of wn^2 / (s^2 + 2 zeta wn s + wn^2):
/// wn sqrt(1 - 2 zeta^2 + sqrt(4 zeta^4 - 4 zeta^2 + 2)).
pub fn second_order_bandwidth(wn: f64, zeta: f64) -> f64 {
    let z2 = zeta * zeta;
    wn * (1.0 - 2.0 * z2 + (4.0 * z2 * z2 - 4.0 * z2 + 2.0).sqrt()).sqrt()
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
    /// The law with the gains for natural frequency `wn` [rad/s] per axis and damping ratio
    /// `zeta` on a unit-inertia axis (theta'' = u): Kp from [`AttitudeLaw::kp_for`],
    /// Kd = 2 zeta wn.
    pub fn tuned(law: AttitudeLaw, wn: DVec3, zeta: f64, max_accel: DVec3) -> Attitude {
        Attitude {
            law,
            kp: DVec3::new(law.kp_for(wn.x), law.kp_for(wn.y), law.kp_for(wn.z)),
            kd: wn * 2.0 * zeta,
            max_accel,
        }
    }

    /// The small-angle closed loop per axis on a unit inertia: (wn [rad/s], zeta), inverting
    /// [`Attitude::tuned`].
    pub fn closed_loop(&self) -> [(f64, f64); 3] {
        let per = match self.law {
            AttitudeLaw::Sign => 0.5,
            AttitudeLaw::HalfScalar => 0.25,
            AttitudeLaw::Angle => 1.0,
        };
        let axis = |kp: f64, kd: f64| {
            let wn = (kp * per).sqrt();
            (wn, if wn > 0.0 { kd / (2.0 * wn) } else { 0.0 })
        };
        [
            axis(self.kp.x, self.kd.x),
            axis(self.kp.y, self.kd.y),
            axis(self.kp.z, self.kd.z),
        ]
    }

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

    /// Small-angle step of one axis, theta'' = u, integrated finely (RK4 at 0.1 ms); returns
    /// (peak overshoot fraction, time of the peak [s]).
    fn roll_step(a: &Attitude, theta_d: f64) -> (f64, f64) {
        let q_d = DQuat::from_rotation_x(theta_d);
        let f = |th: f64, w: f64| {
            a.step(
                DQuat::from_rotation_x(th),
                q_d,
                DVec3::new(w, 0.0, 0.0),
                DVec3::ZERO,
            )
            .0
            .x
        };
        let (mut th, mut w, dt) = (0.0f64, 0.0f64, 1e-4);
        let (mut peak, mut t_peak) = (0.0f64, 0.0);
        for k in 1..=40_000 {
            let k1 = (w, f(th, w));
            let k2 = (
                w + 0.5 * dt * k1.1,
                f(th + 0.5 * dt * k1.0, w + 0.5 * dt * k1.1),
            );
            let k3 = (
                w + 0.5 * dt * k2.1,
                f(th + 0.5 * dt * k2.0, w + 0.5 * dt * k2.1),
            );
            let k4 = (w + dt * k3.1, f(th + dt * k3.0, w + dt * k3.1));
            th += dt / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
            w += dt / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
            if th > peak {
                peak = th;
                t_peak = k as f64 * dt;
            }
        }
        (peak / theta_d - 1.0, t_peak)
    }

    #[test]
    fn each_law_tuned_for_wn_and_zeta_gives_them_in_a_small_step() {
        // For a second-order step: overshoot Mp = exp(-pi zeta / sqrt(1 - zeta^2)) and peak
        // time tp = pi / (wn sqrt(1 - zeta^2)); inverted, the response gives zeta and wn.
        // A 0.01 rad step keeps the nonlinearity of vec(q_e) = sin(theta / 2) n below
        // theta^2 / 24 ~ 4e-6 relative, so 0.5 % is ample; the step's 0.1 ms grid bounds tp
        // to 1e-4 / tp ~ 0.05 %.
        let (wn, zeta) = (10.0, 0.5);
        for l in [
            AttitudeLaw::Sign,
            AttitudeLaw::HalfScalar,
            AttitudeLaw::Angle,
        ] {
            let a = Attitude::tuned(l, DVec3::splat(wn), zeta, DVec3::splat(1e9));
            let (mp, tp) = roll_step(&a, 0.01);
            let lm = mp.ln();
            let z = -lm / (std::f64::consts::PI.powi(2) + lm * lm).sqrt();
            let w = std::f64::consts::PI / (tp * (1.0 - z * z).sqrt());
            assert!((z - zeta).abs() < 0.005 * zeta, "{l:?}: zeta {z}");
            assert!((w - wn).abs() < 0.005 * wn, "{l:?}: wn {w}");
        }
    }

    #[test]
    fn the_second_order_bandwidth_is_where_the_gain_is_minus_3_db() {
        for (wn, zeta) in [
            (1.0, 0.3),
            (12.0, 0.8),
            (5.0, 1.0),
            (2.0, std::f64::consts::FRAC_1_SQRT_2),
        ] {
            let wb = second_order_bandwidth(wn, zeta);
            let t = wn * wn / ((wn * wn - wb * wb).powi(2) + (2.0 * zeta * wn * wb).powi(2)).sqrt();
            assert!(
                (t - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12,
                "{wn} {zeta}: |T| {t}"
            );
        }
        // zeta = 1 / sqrt(2): the bandwidth is wn.
        assert!((second_order_bandwidth(3.0, std::f64::consts::FRAC_1_SQRT_2) - 3.0).abs() < 1e-12);
        let a = Attitude::tuned(
            AttitudeLaw::Sign,
            DVec3::new(8.0, 9.0, 4.0),
            0.6,
            DVec3::ONE,
        );
        let cl = a.closed_loop();
        assert!((cl[1].0 - 9.0).abs() < 1e-12 && (cl[2].1 - 0.6).abs() < 1e-12);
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
