//! Rotorcraft velocity control (1.67-1.69): the velocity error in the heading frame drives a
//! PI law whose output tilts the desired attitude (the small-angle form of (1.69): q_dx from
//! v_ey, q_dy from -v_ex) and sets the collective thrust, with integrator limits and the tilt
//! clipped to a maximum (the successive-loop-closure rule that every reference passed inward
//! is saturated, section 1.3.3; this is a plain clamp, not the altitude-dependent authority
//! limiting of (1.71-1.72), which is in `laws::airplane`).
//!
//! Generalised to large angles: the PI output is a desired acceleration a_d [m/s^2, NED];
//! the thrust vector F = m (a_d - g e3) gives the body z axis and the collective, and the
//! heading psi_d completes the attitude. For small tilts this is exactly (1.69).

use glam::{DMat3, DQuat, DVec3};

/// Velocity-loop gains and limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityGains {
    /// Proportional gain horizontal / vertical [1/s].
    pub kp_xy: f64,
    pub kp_z: f64,
    /// Integral gain [1/s^2].
    pub ki_xy: f64,
    pub ki_z: f64,
    /// Integrator limit [m/s^2 of acceleration].
    pub i_limit: f64,
    /// Largest tilt [rad].
    pub tilt_max: f64,
    /// Largest climb / descent acceleration [m/s^2].
    pub accel_z_max: f64,
}

/// The velocity loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Velocity {
    pub g: VelocityGains,
    pub mass: f64,
    pub gravity: f64,
    integral: DVec3,
}

/// What the velocity loop commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeCommand {
    /// Desired attitude, body to NED.
    pub q_d: DQuat,
    /// Collective thrust [N].
    pub thrust: f64,
    /// True when a limit (tilt or vertical acceleration) clipped the demand.
    pub saturated: bool,
}

impl Velocity {
    pub fn new(g: VelocityGains, mass: f64, gravity: f64) -> Self {
        Self {
            g,
            mass,
            gravity,
            integral: DVec3::ZERO,
        }
    }

    /// One step of `dt` for desired / actual NED velocity and desired heading.
    #[inline]
    pub fn step(&mut self, v_d: DVec3, v: DVec3, psi_d: f64, dt: f64) -> AttitudeCommand {
        let v_e = v_d - v; // (1.67)
        let kp = DVec3::new(self.g.kp_xy, self.g.kp_xy, self.g.kp_z);
        let ki = DVec3::new(self.g.ki_xy, self.g.ki_xy, self.g.ki_z);
        let mut a_d = kp * v_e + ki * self.integral;
        // Authority limits: vertical acceleration, then tilt.
        let mut saturated = false;
        if a_d.z.abs() > self.g.accel_z_max {
            a_d.z = a_d.z.signum() * self.g.accel_z_max;
            saturated = true;
        }
        let up = self.gravity - a_d.z; // thrust per mass needed along -z
        let horiz = DVec3::new(a_d.x, a_d.y, 0.0);
        let max_h = up.max(0.1) * self.g.tilt_max.tan();
        let h = if horiz.length() > max_h {
            saturated = true;
            horiz * (max_h / horiz.length())
        } else {
            horiz
        };
        // Conditional integration: hold the integrator while saturated.
        if !saturated {
            self.integral = (self.integral + v_e * dt)
                .clamp(DVec3::splat(-self.g.i_limit), DVec3::splat(self.g.i_limit));
        }
        let f = self.mass * (DVec3::new(h.x, h.y, -up)); // m (a_d - g e3), NED
        let thrust = f.length();
        let b3 = -f / thrust.max(1e-9);
        let b1c = DVec3::new(psi_d.cos(), psi_d.sin(), 0.0);
        let b2 = b3.cross(b1c).normalize_or(DVec3::Y);
        let b1 = b2.cross(b3);
        let q_d = DQuat::from_mat3(&DMat3::from_cols(b1, b2, b3)).normalize();
        AttitudeCommand {
            q_d,
            thrust,
            saturated,
        }
    }

    /// Resets the integrator.
    pub fn reset(&mut self) {
        self.integral = DVec3::ZERO;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vel() -> Velocity {
        Velocity::new(
            VelocityGains {
                kp_xy: 2.0,
                kp_z: 3.0,
                ki_xy: 0.5,
                ki_z: 0.5,
                i_limit: 5.0,
                tilt_max: 0.5,
                accel_z_max: 4.0,
            },
            2.0,
            9.81,
        )
    }

    #[test]
    fn at_the_setpoint_it_hovers_level_at_the_heading() {
        let mut v = vel();
        let c = v.step(DVec3::ZERO, DVec3::ZERO, 0.7, 0.01);
        assert!((c.thrust - 2.0 * 9.81).abs() < 1e-12);
        let (yaw, pitch, roll) = c.q_d.to_euler(glam::EulerRot::ZYX);
        assert!((yaw - 0.7).abs() < 1e-12 && pitch.abs() < 1e-12 && roll.abs() < 1e-12);
    }

    #[test]
    fn small_errors_tilt_as_1_69_says() {
        // Heading north; wanting to go east (v_ey > 0) rolls right: q_dx ~ Kp v_ey / (2 g).
        let mut v = vel();
        let c = v.step(DVec3::new(0.0, 0.1, 0.0), DVec3::ZERO, 0.0, 0.0);
        assert!(
            (c.q_d.x - 2.0 * 0.1 / 9.81 / 2.0).abs() < 1e-4,
            "{:?}",
            c.q_d
        );
        // Wanting to go north (v_ex > 0) pitches nose down: q_dy < 0.
        let c = v.step(DVec3::new(0.1, 0.0, 0.0), DVec3::ZERO, 0.0, 0.0);
        assert!(c.q_d.y < 0.0 && (c.q_d.y + 2.0 * 0.1 / 9.81 / 2.0).abs() < 1e-4);
    }

    #[test]
    fn tilt_is_saturated_and_the_integrator_holds() {
        let mut v = vel();
        let c = v.step(DVec3::new(50.0, 0.0, 0.0), DVec3::ZERO, 0.0, 0.01);
        assert!(c.saturated);
        let tilt = 2.0 * (c.q_d.x * c.q_d.x + c.q_d.y * c.q_d.y).sqrt().asin();
        assert!((tilt - 0.5).abs() < 1e-9, "{tilt}");
        assert_eq!(v.integral, DVec3::ZERO);
    }
}
