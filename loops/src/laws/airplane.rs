//! Airplane velocity control (1.70) with authority limiting (1.71-1.72).
//!
//! The velocity error v_e = v_d - v_a (1.67), in the heading frame (x forward, y right, z
//! down), drives PI terms that tilt the desired attitude relative to the level attitude at
//! the current heading:
//!
//!   q_dx = Kp_vy v_ey + Ki_vy int v_ey     (bank toward a lateral error)
//!   q_dy = -Kp_vz v_ez - Ki_vz int v_ez    (pitch to hold the vertical speed)
//!   q_dz = Kp_vr v_ey + Ki_vr int v_ey     (yaw toward it)              (1.70)
//!
//! then q_d = normalise(1, q_dx - k_x, q_dy - k_y, q_dz) (1.71). Forward speed is left to an
//! airspeed (throttle) loop, as the chapter says.
//!
//! Authority limiting (1.71-1.72) with z_e = z_d - z_a in NED (negative when the vehicle is
//! below its desired altitude): the tilt terms are reduced while the vehicle is below its
//! altitude or asked to climb, so that a lateral correction does not spend the lift that the
//! climb needs (the chapter: "the commanded attitude does not result in an undesired loss of
//! altitude"), and increased above it.
//!
//!   k_y = Kp_z sgn(v_ax) z_e + Kv_z sgn(v_ax) v_dz          (1.72), as the chapter has it:
//!         below the altitude, q_dy - k_y pitches the nose up (or less down);
//!   k_x = -(Kp_z s z_e + Kv_z s v_dz), s = sgn(q_dx).
//!
//! Two departures for an airplane, both tested. The chapter's k_x takes its sign from the
//! lateral velocity v_ay, which on a rotorcraft follows the tilt; an airplane flies without
//! sideslip, so v_ay in the heading frame is near zero and its sign is noise (crab, gusts):
//! flightloop takes the sign of the bank demand q_dx itself. And read in the Hamilton / NED
//! convention the chapter's sign would *increase* the bank below the altitude, so flightloop
//! negates it. Limiting never reverses the bank: a k_x larger than q_dx levels the wings.
//!
//! The commanded pitch is limited to [pitch_min, pitch_max] (keeping alpha below stall, the
//! chapter's caution), the bank to bank_max; each integrator holds while its output is
//! clipped (anti-windup).

use glam::{DQuat, DVec3};

/// Gains and limits of the airplane velocity loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AirplaneGains {
    pub kp_vy: f64,
    pub ki_vy: f64,
    pub kp_vz: f64,
    pub ki_vz: f64,
    pub kp_vr: f64,
    pub ki_vr: f64,
    /// Authority limiting (1.72): gains on the altitude error and the desired climb rate.
    pub kp_z: f64,
    pub kv_z: f64,
    /// Pitch limits [rad] (stall margin) and bank limit [rad].
    pub pitch_min: f64,
    pub pitch_max: f64,
    pub bank_max: f64,
    /// Integrator limit (on the integrated velocity error) [m].
    pub i_limit: f64,
}

/// The airplane velocity loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AirplaneVelocity {
    pub g: AirplaneGains,
    int_y: f64,
    int_z: f64,
}

/// Its output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AirplaneCommand {
    /// Desired attitude, body to NED.
    pub q_d: DQuat,
    /// The tilt terms of (1.71) before normalisation (heading frame).
    pub q_rel: [f64; 3],
    /// The bank term was clipped to bank_max.
    pub bank_saturated: bool,
    /// The pitch term was clipped to [pitch_min, pitch_max].
    pub pitch_saturated: bool,
    pub saturated: bool,
}

impl AirplaneVelocity {
    pub fn new(g: AirplaneGains) -> Self {
        Self {
            g,
            int_y: 0.0,
            int_z: 0.0,
        }
    }

    /// One step: desired / actual NED velocity, desired / actual NED down position, heading
    /// psi [rad], time step dt [s].
    #[inline]
    pub fn step(
        &mut self,
        v_d: DVec3,
        v_a: DVec3,
        z_d: f64,
        z_a: f64,
        psi: f64,
        dt: f64,
    ) -> AirplaneCommand {
        // Heading frame: rotate NED by -psi about down.
        let heading = DQuat::from_rotation_z(psi);
        let v_e = heading.conjugate() * (v_d - v_a); // (1.67)
        let v_ah = heading.conjugate() * v_a;
        let v_dh = heading.conjugate() * v_d;
        let g = &self.g;
        let qx = g.kp_vy * v_e.y + g.ki_vy * self.int_y;
        let qy = -g.kp_vz * v_e.z - g.ki_vz * self.int_z;
        let qz = g.kp_vr * v_e.y + g.ki_vr * self.int_y; // (1.70)
        let z_e = z_d - z_a;
        let sgn = |x: f64| if x == 0.0 { 0.0 } else { x.signum() };
        let k_x = -(g.kp_z * sgn(qx) * z_e + g.kv_z * sgn(qx) * v_dh.z);
        let k_y = g.kp_z * sgn(v_ah.x) * z_e + g.kv_z * sgn(v_ah.x) * v_dh.z; // (1.72)
                                                                              // Limits on the tilt terms: a rotation by angle a about an axis has the term tan(a/2)
                                                                              // relative to the scalar 1 of (1.71).
        let lim = |a: f64| (a / 2.0).tan();
        // (1.71); the limited bank keeps the sign of the demand.
        let bx = if sgn(qx - k_x) == sgn(qx) {
            qx - k_x
        } else {
            0.0
        };
        let by = qy - k_y;
        let bx_c = bx.clamp(-lim(g.bank_max), lim(g.bank_max));
        let by_c = by.clamp(lim(g.pitch_min), lim(g.pitch_max));
        let sat_y = bx_c != bx;
        let sat_z = by_c != by;
        if !sat_y {
            self.int_y = (self.int_y + v_e.y * dt).clamp(-g.i_limit, g.i_limit);
        }
        if !sat_z {
            self.int_z = (self.int_z + v_e.z * dt).clamp(-g.i_limit, g.i_limit);
        }
        let rel = DQuat::from_xyzw(bx_c, by_c, qz, 1.0).normalize(); // (1.71)
        AirplaneCommand {
            q_d: heading * rel,
            q_rel: [bx_c, by_c, qz],
            bank_saturated: sat_y,
            pitch_saturated: sat_z,
            saturated: sat_y || sat_z,
        }
    }
}

/// The Euler pitch [rad] that holds a level coordinated turn at bank `phi` [rad] (1.110):
/// the load factor n = 1 / cos(phi) asks for the lift increment dC_L = (n - 1) W / (Qbar S)
/// above the wings-level trim, i.e. the angle of attack alpha0 + dC_L / C_L_alpha (the linear
/// lift curve), and with the wings banked the nose sits alpha cos(phi) above the horizon.
/// `alpha0` is the wings-level trim angle of attack [rad], `weight` m g [N], `qbar_s` the
/// dynamic pressure times the wing area [N], `c_l_alpha` [1/rad]. At phi = 0 it is alpha0.
pub fn level_turn_pitch(alpha0: f64, phi: f64, weight: f64, qbar_s: f64, c_l_alpha: f64) -> f64 {
    let n = 1.0 / phi.cos();
    let d_cl = (n - 1.0) * weight / qbar_s; // (1.110)
    (alpha0 + d_cl / c_l_alpha) * phi.cos()
}

/// Coordinated-turn feed-forward: the yaw rate of a level coordinated turn at bank `phi`,
/// psi' = g tan(phi) / V (V held at 10 m/s or more), as body rates: the Euler rates
/// (0, 0, psi') through the inverse of (1.19), p = -sin(theta) psi',
/// q = sin(phi) cos(theta) psi', r = cos(phi) cos(theta) psi'.
#[inline]
pub fn coordinated_turn_rates(phi: f64, theta: f64, va: f64) -> [f64; 3] {
    let psi_dot = 9.81 * phi.tan() / va.max(10.0);
    [
        -theta.sin() * psi_dot,
        phi.sin() * theta.cos() * psi_dot,
        phi.cos() * theta.cos() * psi_dot,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinated_turn_rates_are_the_turn_rate_in_body_axes() {
        let (phi, theta, va) = (0.4_f64, 0.1_f64, 25.0);
        let w = coordinated_turn_rates(phi, theta, va);
        let psi_dot = 9.81 * phi.tan() / va;
        // The body rates are a rotation of (0, 0, psi') in the vehicle frame: same length.
        let norm = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        assert!((norm - psi_dot).abs() < 1e-12);
        // Back to Euler rates with (1.19): phi' = theta' = 0, psi' as asked.
        let phi_dot = w[0] + (w[1] * phi.sin() + w[2] * phi.cos()) * theta.tan();
        let theta_dot = w[1] * phi.cos() - w[2] * phi.sin();
        let psi = (w[1] * phi.sin() + w[2] * phi.cos()) / theta.cos();
        assert!(phi_dot.abs() < 1e-12 && theta_dot.abs() < 1e-12);
        assert!((psi - psi_dot).abs() < 1e-12);
        // Wings level: no turn; below 10 m/s the speed is held at 10 m/s.
        assert_eq!(coordinated_turn_rates(0.0, theta, va), [0.0, 0.0, 0.0]);
        assert_eq!(
            coordinated_turn_rates(phi, theta, 2.0),
            coordinated_turn_rates(phi, theta, 10.0)
        );
    }

    fn law() -> AirplaneVelocity {
        AirplaneVelocity::new(AirplaneGains {
            kp_vy: 0.05,
            ki_vy: 0.01,
            kp_vz: 0.04,
            ki_vz: 0.01,
            kp_vr: 0.02,
            ki_vr: 0.0,
            kp_z: 0.0,
            kv_z: 0.0,
            pitch_min: -15f64.to_radians(),
            pitch_max: 20f64.to_radians(),
            bank_max: 30f64.to_radians(),
            i_limit: 50.0,
        })
    }

    #[test]
    fn the_terms_are_those_of_1_70_in_the_heading_frame() {
        let mut l = law();
        // Flying east at 25 m/s (heading 90 deg) and wanting 1 m/s to the south (to the
        // right) and 0.5 m/s up: v_ey = 1, v_ez = -0.5.
        let psi = 90f64.to_radians();
        let v_a = DVec3::new(0.0, 25.0, 0.0);
        let v_d = DVec3::new(-1.0, 25.0, -0.5);
        let c = l.step(v_d, v_a, -100.0, -100.0, psi, 0.0);
        assert!((c.q_rel[0] - 0.05).abs() < 1e-12, "{:?}", c.q_rel);
        assert!((c.q_rel[1] - 0.02).abs() < 1e-12, "{:?}", c.q_rel);
        assert!((c.q_rel[2] - 0.02).abs() < 1e-12, "{:?}", c.q_rel);
        // Normalised, and the body rolls right and pitches up relative to the heading.
        assert!((c.q_d.length() - 1.0).abs() < 1e-12);
        let (yaw, pitch, roll) = c.q_d.to_euler(glam::EulerRot::ZYX);
        assert!(
            roll > 0.0 && pitch > 0.0 && yaw > psi,
            "{roll} {pitch} {yaw}"
        );
        // The integrators add Ki int(v_e) at the next step (dt = 1 s: int v_ey = 1).
        l.step(v_d, v_a, -100.0, -100.0, psi, 1.0);
        let c = l.step(v_d, v_a, -100.0, -100.0, psi, 0.0);
        assert!((c.q_rel[0] - (0.05 + 0.01)).abs() < 1e-12, "{:?}", c.q_rel);
        assert!((c.q_rel[1] - (0.02 + 0.005)).abs() < 1e-12, "{:?}", c.q_rel);
    }

    #[test]
    fn pitch_is_limited_and_the_integrator_holds() {
        let mut l = law();
        let v_a = DVec3::new(25.0, 0.0, 0.0);
        // A 30 m/s climb demand: far past 20 deg of pitch.
        let v_d = DVec3::new(25.0, 0.0, -30.0);
        let c = l.step(v_d, v_a, 0.0, 0.0, 0.0, 0.1);
        assert!(c.saturated);
        let (_, pitch, _) = c.q_d.to_euler(glam::EulerRot::ZYX);
        assert!((pitch - 20f64.to_radians()).abs() < 1e-9, "{pitch}");
        assert_eq!(l.int_z, 0.0);
    }

    #[test]
    fn authority_limiting_reduces_the_tilt_below_the_desired_altitude() {
        let mut g = law().g;
        g.kp_z = 0.01;
        // Flying north at 25 m/s and wanting to go right and descend, 10 m below the
        // desired altitude (z_a = -90 m, z_d = -100 m: z_e = -10).
        let v_a = DVec3::new(25.0, 0.0, 0.0);
        let v_d = DVec3::new(25.0, 2.0, 3.0);
        let mut plain = AirplaneVelocity::new(law().g);
        let mut limited = AirplaneVelocity::new(g);
        let p = plain.step(v_d, v_a, -100.0, -90.0, 0.0, 0.0);
        let q = limited.step(v_d, v_a, -100.0, -90.0, 0.0, 0.0);
        // Nose-down is reduced by Kp_z |z_e| = 0.1 (k_y as the chapter has it) ...
        assert!(
            (q.q_rel[1] - (p.q_rel[1] + 0.1)).abs() < 1e-12,
            "{p:?} {q:?}"
        );
        // ... and the bank toward the right is reduced by the same amount, whatever the
        // (sideslip-free) lateral velocity's sign.
        let v_d = DVec3::new(25.0, 4.0, 3.0);
        for v_ay in [0.3, 0.0, -0.3] {
            let v_a = DVec3::new(25.0, v_ay, 0.0);
            let p = plain.step(v_d, v_a, -100.0, -90.0, 0.0, 0.0);
            let q = limited.step(v_d, v_a, -100.0, -90.0, 0.0, 0.0);
            assert!(p.q_rel[0] > 0.1, "{p:?}");
            assert!(
                (q.q_rel[0] - (p.q_rel[0] - 0.1)).abs() < 1e-12,
                "{p:?} {q:?}"
            );
        }
        // Above the altitude the bank may grow (the chapter's symmetric law), and far below
        // it the wings are levelled, never banked the other way.
        let p = plain.step(v_d, v_a, -100.0, -110.0, 0.0, 0.0);
        let q = limited.step(v_d, v_a, -100.0, -110.0, 0.0, 0.0);
        assert!(q.q_rel[0] > p.q_rel[0]);
        let q = limited.step(v_d, v_a, -100.0, -40.0, 0.0, 0.0);
        assert_eq!(q.q_rel[0], 0.0);
        // A desired climb (v_dz < 0) limits like an altitude deficit: Kv_z |v_dz|.
        let mut g2 = law().g;
        g2.kv_z = 0.02;
        let v_d = DVec3::new(25.0, 2.0, -3.0);
        let p = plain.step(v_d, v_a, -100.0, -100.0, 0.0, 0.0);
        let q = AirplaneVelocity::new(g2).step(v_d, v_a, -100.0, -100.0, 0.0, 0.0);
        assert!(
            (q.q_rel[0] - (p.q_rel[0] - 0.06)).abs() < 1e-12,
            "{p:?} {q:?}"
        );
    }

    #[test]
    fn the_level_turn_pitch_gives_the_lift_of_the_load_factor() {
        // Linear lift C_L = C_L0 + C_La alpha; wings-level trim C_L(alpha0) Qbar S = W.
        let (cl0, cla, qs) = (0.28, 5.61, 218.0);
        let w = 107.9;
        let alpha0 = (w / qs - cl0) / cla;
        assert!((level_turn_pitch(alpha0, 0.0, w, qs, cla) - alpha0).abs() < 1e-15);
        for phi in [10f64, 20.0, 35.0].map(f64::to_radians) {
            let theta = level_turn_pitch(alpha0, phi, w, qs, cla);
            let alpha = theta / phi.cos();
            // L cos(phi) = W (1.110): the vertical component of the lift holds the weight.
            let lift = (cl0 + cla * alpha) * qs;
            assert!((lift * phi.cos() - w).abs() < 1e-9 * w, "{phi}");
        }
    }
}
