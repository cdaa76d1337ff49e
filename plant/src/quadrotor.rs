//! The quadrotor model of PX4's gazebo x500: four rotors with thrust k_f w^2 along -z body,
//! yaw reaction torque +-k_m T, in-plane rotor drag, and motors as first-order lags with
//! different up / down time constants and a speed limit. The mixer maps a collective thrust
//! and body torques to rotor speeds.

use glam::DVec3;
use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

use crate::model::{gravity_body, Air, Breakdown, MassParams, Wind, N_IN};
use crate::rigid_body::{MassProps, State, N_ACT};

/// Air density used for the airspeed bookkeeping of the quadrotor [kg/m^3].
const RHO: f64 = 1.225;

/// `[rotors]` of a quadrotor vehicle file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorParams {
    /// Rotor positions, body x forward [m].
    pub x: [f64; 4],
    /// Rotor positions, body y right [m].
    pub y: [f64; 4],
    /// +1 for a rotor turning CCW seen from above (its reaction yaws the body +), -1 CW.
    pub dir: [f64; 4],
    /// Thrust per speed squared [N s^2].
    pub motor_constant: f64,
    /// Yaw torque per thrust [m].
    pub moment_constant: f64,
    pub time_constant_up_s: f64,
    pub time_constant_down_s: f64,
    /// [rad/s]
    pub max_rot_velocity: f64,
    /// In-plane drag per rotor speed and airspeed [N s^2 / m].
    pub rotor_drag_coefficient: f64,
}

/// `[failsafe]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadFailsafe {
    /// Motor command held when commands are lost (fraction of max speed).
    pub motor: f64,
}

/// A quadrotor vehicle file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadrotorParams {
    pub kind: String,
    pub name: String,
    pub mass: MassParams,
    pub rotors: RotorParams,
    pub failsafe: QuadFailsafe,
}

/// A quadrotor ready to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct Quadrotor {
    pub p: QuadrotorParams,
    pub mass: MassProps,
    /// (T, L, M, N) = alloc * (T_0 .. T_3).
    pub alloc: Matrix4<f64>,
    /// Its inverse: the mixer.
    pub mixer: Matrix4<f64>,
}

impl Quadrotor {
    /// Checks a parameter set and builds the mixer.
    pub fn new(p: QuadrotorParams) -> Result<Self, String> {
        let mass = p.mass.check()?;
        let r = &p.rotors;
        if !(r.motor_constant > 0.0
            && r.max_rot_velocity > 0.0
            && r.time_constant_up_s > 0.0
            && r.time_constant_down_s > 0.0)
        {
            return Err(
                "rotors: motor_constant, max_rot_velocity and the time constants must be positive"
                    .into(),
            );
        }
        if let Some(i) = (0..4).find(|&i| r.dir[i].abs() != 1.0) {
            return Err(format!(
                "rotors.dir[{i}] = {}: a rotor turns +1 (CCW seen from above) or -1 (CW)",
                r.dir[i]
            ));
        }
        if !(r.moment_constant >= 0.0 && r.rotor_drag_coefficient >= 0.0) {
            return Err(format!(
                "rotors: moment_constant ({}) and rotor_drag_coefficient ({}) must be >= 0",
                r.moment_constant, r.rotor_drag_coefficient
            ));
        }
        if !(0.0..=1.0).contains(&p.failsafe.motor) {
            return Err(format!(
                "failsafe.motor = {} is outside the motor command's range 0..1 (a fraction of max_rot_velocity)",
                p.failsafe.motor
            ));
        }
        let mut alloc = Matrix4::zeros();
        for i in 0..4 {
            alloc[(0, i)] = 1.0;
            // Thrust -T e3 at (x, y, 0): moment r x F = (-y T, x T, 0).
            alloc[(1, i)] = -r.y[i];
            alloc[(2, i)] = r.x[i];
            alloc[(3, i)] = r.dir[i] * r.moment_constant;
        }
        let mixer = alloc
            .try_inverse()
            .ok_or("rotors: the rotor layout cannot produce independent thrust, roll, pitch and yaw (allocation matrix singular)")?;
        Ok(Self {
            p,
            mass,
            alloc,
            mixer,
        })
    }

    /// Motor commands (fractions of max speed) for collective thrust `t` [N] and body torque
    /// `tau` [N m]. Yaw is given up first: when the yaw torque would push a rotor outside
    /// [0, its maximum thrust], only the share of it that fits is applied (yaw authority is
    /// small, drag torque, and chasing it saturates the rotors that hold roll and pitch: a
    /// quadrotor with one weak motor flipped that way); what still does not fit is clipped.
    pub fn mix(&self, t: f64, tau: DVec3) -> [f64; N_IN] {
        let r = &self.p.rotors;
        let t_max = r.motor_constant * r.max_rot_velocity * r.max_rot_velocity;
        let base = self.mixer * Vector4::new(t, tau.x, tau.y, 0.0);
        let yaw = self.mixer.column(3) * tau.z;
        let mut share: f64 = 1.0;
        for i in 0..N_IN {
            let (b, y) = (base[i], yaw[i]);
            if y > 0.0 && b + y > t_max {
                share = share.min(((t_max - b) / y).max(0.0));
            } else if y < 0.0 && b + y < 0.0 {
                share = share.min((-b / y).max(0.0));
            }
        }
        let thrusts = base + yaw * share;
        let mut u = [0.0; N_IN];
        for i in 0..N_IN {
            let w = (thrusts[i].max(0.0) / r.motor_constant).sqrt();
            u[i] = (w / r.max_rot_velocity).clamp(0.0, 1.0);
        }
        u
    }

    /// Rotor speeds are the actuator states; their derivatives are the motor lags.
    pub fn actuators(&self, x: &State, cmd: &[f64; N_IN]) -> ([f64; N_IN], [f64; N_ACT]) {
        let r = &self.p.rotors;
        let mut d = [0.0; N_ACT];
        for i in 0..N_IN {
            let target = cmd[i].clamp(0.0, 1.0) * r.max_rot_velocity;
            let tau = if target > x.act[i] {
                r.time_constant_up_s
            } else {
                r.time_constant_down_s
            };
            d[i] = (target - x.act[i]) / tau;
        }
        (x.act, d)
    }

    /// Forces and moments for rotor speeds `w` [rad/s].
    pub fn forces(&self, x: &State, w: &[f64; N_IN], wind: &Wind) -> Breakdown {
        let r = &self.p.rotors;
        let air = Air::of(x, wind, RHO);
        let mut f = DVec3::ZERO;
        let mut m = DVec3::ZERO;
        let in_plane = DVec3::new(air.v_air.x, air.v_air.y, 0.0);
        let mut f_drag = DVec3::ZERO;
        for (i, wi) in w.iter().enumerate() {
            let wi = wi.max(0.0);
            let t = r.motor_constant * wi * wi;
            f.z -= t;
            m += DVec3::new(-r.y[i] * t, r.x[i] * t, r.dir[i] * r.moment_constant * t);
            // Rotor drag opposes the in-plane airspeed, in proportion to rotor speed.
            f_drag -= r.rotor_drag_coefficient * wi * in_plane;
        }
        Breakdown {
            f_aero: f_drag,
            f_prop: f,
            f_grav: gravity_body(x, self.mass.m, self.p.mass.g),
            m_aero: DVec3::ZERO,
            m_prop: m,
            air,
        }
    }

    /// Rotor speed that holds the weight with four equal rotors [rad/s].
    pub fn hover_speed(&self) -> f64 {
        (self.mass.m * self.p.mass.g / (4.0 * self.p.rotors.motor_constant)).sqrt()
    }
}
