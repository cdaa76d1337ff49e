//! What every vehicle model shares: its inputs' count, the air mass and the airspeed at the
//! vehicle, the forces and moments by origin, the mass properties of a vehicle file, and
//! gravity in body axes. The vehicle kinds build on it; `vehicle` puts them together.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::rigid_body::{MassProps, State};

/// Number of inputs of every vehicle.
pub const N_IN: usize = 4;

/// Air-mass motion at the vehicle (1.49-1.52).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Wind {
    /// Steady wind, NED [m/s].
    pub steady_ned: DVec3,
    /// Gust velocity in body axes [m/s].
    pub gust_body: DVec3,
    /// Gust rotation (p_g, q_g, r_g) [rad/s].
    pub gust_rates: DVec3,
}

/// Airspeed quantities (1.49).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Air {
    /// Airspeed vector in body axes [m/s].
    pub v_air: DVec3,
    /// |v_air| [m/s].
    pub va: f64,
    /// Angle of attack [rad].
    pub alpha: f64,
    /// Sideslip [rad].
    pub beta: f64,
    /// Dynamic pressure rho Va^2 / 2 [Pa].
    pub qbar: f64,
}

impl Air {
    /// Airspeed of state `x` in `wind`: v_a = v_B - R_IB^T W_g - gust (1.49).
    pub fn of(x: &State, wind: &Wind, rho: f64) -> Air {
        let v_air = x.v - x.r_ib().transpose() * wind.steady_ned - wind.gust_body; // (1.49)
        let va = v_air.length();
        let alpha = v_air.z.atan2(v_air.x);
        let beta = if va > 1e-9 {
            (v_air.y / va).clamp(-1.0, 1.0).asin()
        } else {
            0.0
        };
        Air {
            v_air,
            va,
            alpha,
            beta,
            qbar: 0.5 * rho * va * va,
        }
    }
}

/// Forces and moments in body axes, by origin.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Breakdown {
    pub f_aero: DVec3,
    pub f_prop: DVec3,
    pub f_grav: DVec3,
    pub m_aero: DVec3,
    pub m_prop: DVec3,
    pub air: Air,
}

impl Breakdown {
    /// Total force [N].
    pub fn force(&self) -> DVec3 {
        self.f_aero + self.f_prop + self.f_grav
    }
    /// Total moment [N m].
    pub fn moment(&self) -> DVec3 {
        self.m_aero + self.m_prop
    }
}

/// `[mass]` of a vehicle file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MassParams {
    pub m: f64,
    pub jx: f64,
    pub jy: f64,
    pub jz: f64,
    pub jxz: f64,
    pub g: f64,
}

impl MassParams {
    /// Checks positivity and that the inertia is positive definite.
    pub fn check(&self) -> Result<MassProps, String> {
        if !positive(self.m) || !positive(self.g) {
            return Err("mass.m and mass.g must be positive".into());
        }
        if !(self.jx > 0.0 && self.jy > 0.0 && self.jz > 0.0)
            || self.jx * self.jz <= self.jxz * self.jxz
        {
            return Err("mass: the inertia [[jx, 0, -jxz], [0, jy, 0], [-jxz, 0, jz]] must be positive definite".into());
        }
        Ok(MassProps::new(self.m, self.jx, self.jy, self.jz, self.jxz))
    }
}

/// True for a finite number above zero (NaN is not positive).
pub fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// Gravity in body axes, m g R_IB^T e3 (1.23).
pub fn gravity_body(x: &State, m: f64, g: f64) -> DVec3 {
    x.r_ib().transpose() * DVec3::new(0.0, 0.0, m * g) // (1.23)
}
