//! Vehicles: parameter files (`plant/vehicles/*.toml`), forces and moments, and the full
//! state derivative. Two kinds: a fixed-wing airplane (the Aerosonde) and a quadrotor (x500).
//!
//! Inputs: fixed-wing `[delta_e, delta_a, delta_r, delta_t]` (surfaces [rad], throttle 0..1);
//! quadrotor `[u0, u1, u2, u3]`, each motor's commanded speed as a fraction of its maximum.

use serde::Deserialize;
use std::path::Path;

use crate::fixedwing::FixedWing;
use crate::quadrotor::Quadrotor;
use crate::rigid_body::{rigid_derivative, MassProps, State};

pub use crate::model::{gravity_body, positive, Air, Breakdown, MassParams, Wind, N_IN};

/// Errors loading or using a vehicle.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    #[error("unknown vehicle {0:?}: give aerosonde, x500 or the path of a vehicle TOML file")]
    Unknown(String),
    #[error("cannot read vehicle file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("vehicle file {path}: {what}")]
    Parse { path: String, what: String },
}

/// The vehicle files that ship with flightloop.
pub const AEROSONDE_TOML: &str = include_str!("../vehicles/aerosonde.toml");
/// See [`AEROSONDE_TOML`].
pub const X500_TOML: &str = include_str!("../vehicles/x500.toml");

/// A vehicle of either kind.
#[derive(Debug, Clone, PartialEq)]
pub enum Vehicle {
    FixedWing(FixedWing),
    Quadrotor(Quadrotor),
}

#[derive(Deserialize)]
struct KindOnly {
    kind: String,
}

impl Vehicle {
    /// Parses a vehicle file's text; `path` names it in errors.
    pub fn from_toml(text: &str, path: &str) -> Result<Vehicle, VehicleError> {
        let perr = |e: toml::de::Error| VehicleError::Parse {
            path: path.to_string(),
            what: e.to_string(),
        };
        let k: KindOnly = toml::from_str(text).map_err(perr)?;
        let table: toml::Table = toml::from_str(text).map_err(perr)?;
        if let Some(what) = out_of_bounds("", &toml::Value::Table(table)) {
            return Err(VehicleError::Parse {
                path: path.to_string(),
                what,
            });
        }
        match k.kind.as_str() {
            "fixed-wing" => Ok(Vehicle::FixedWing(
                FixedWing::new(toml::from_str(text).map_err(perr)?).map_err(|what| {
                    VehicleError::Parse {
                        path: path.to_string(),
                        what,
                    }
                })?,
            )),
            "quadrotor" => Ok(Vehicle::Quadrotor(
                Quadrotor::new(toml::from_str(text).map_err(perr)?).map_err(|what| {
                    VehicleError::Parse {
                        path: path.to_string(),
                        what,
                    }
                })?,
            )),
            other => Err(VehicleError::Parse {
                path: path.to_string(),
                what: format!("kind: {other:?} is not \"fixed-wing\" or \"quadrotor\""),
            }),
        }
    }

    /// A shipped vehicle by name, or a vehicle file by path.
    pub fn load(name_or_path: &str) -> Result<Vehicle, VehicleError> {
        match name_or_path {
            "aerosonde" => Vehicle::from_toml(AEROSONDE_TOML, "vehicles/aerosonde.toml"),
            "x500" => Vehicle::from_toml(X500_TOML, "vehicles/x500.toml"),
            p if Path::new(p).exists() => {
                let text = std::fs::read_to_string(p).map_err(|source| VehicleError::Read {
                    path: p.to_string(),
                    source,
                })?;
                Vehicle::from_toml(&text, p)
            }
            other => Err(VehicleError::Unknown(other.to_string())),
        }
    }

    /// Mass properties.
    pub fn mass(&self) -> &MassProps {
        match self {
            Vehicle::FixedWing(v) => &v.mass,
            Vehicle::Quadrotor(v) => &v.mass,
        }
    }

    /// Gravity [m/s^2].
    pub fn g(&self) -> f64 {
        match self {
            Vehicle::FixedWing(v) => v.p.mass.g,
            Vehicle::Quadrotor(v) => v.p.mass.g,
        }
    }

    /// Names of the four inputs.
    pub fn input_names(&self) -> [&'static str; N_IN] {
        match self {
            Vehicle::FixedWing(_) => ["delta_e", "delta_a", "delta_r", "delta_t"],
            Vehicle::Quadrotor(_) => ["u0", "u1", "u2", "u3"],
        }
    }

    /// Forces and moments at state `x` with effective actuator values `u` in `wind`.
    pub fn forces(&self, x: &State, u: &[f64; N_IN], wind: &Wind) -> Breakdown {
        match self {
            Vehicle::FixedWing(v) => v.forces(x, u, wind),
            Vehicle::Quadrotor(v) => v.forces(x, u, wind),
        }
    }

    /// Full state derivative for commanded inputs `cmd` (actuator dynamics included).
    pub fn derivative(&self, x: &State, cmd: &[f64; N_IN], wind: &Wind) -> (State, Breakdown) {
        let (u, act_dot) = match self {
            Vehicle::FixedWing(v) => v.actuators(x, cmd),
            Vehicle::Quadrotor(v) => v.actuators(x, cmd),
        };
        let b = self.forces(x, &u, wind);
        let mut d = rigid_derivative(x, self.mass(), b.force(), b.moment());
        d.act = act_dot;
        (d, b)
    }

    /// Initial actuator states consistent with holding `cmd`.
    pub fn settle_actuators(&self, x: &mut State, cmd: &[f64; N_IN]) {
        match self {
            Vehicle::FixedWing(v) => x.act = v.saturate(cmd),
            Vehicle::Quadrotor(v) => {
                for (a, c) in x.act.iter_mut().zip(cmd) {
                    *a = c.clamp(0.0, 1.0) * v.p.rotors.max_rot_velocity;
                }
            }
        }
    }

    /// The range of each input, in the vehicle's input order: surfaces +-max_deflection_rad
    /// and throttle 0..1 (fixed-wing), rotor speeds 0..1 of the maximum (quadrotor).
    pub fn input_range(&self) -> [(f64, f64); N_IN] {
        match self {
            Vehicle::FixedWing(v) => {
                let m = v.p.actuators.max_deflection_rad;
                [(-m, m), (-m, m), (-m, m), (0.0, 1.0)]
            }
            Vehicle::Quadrotor(_) => [(0.0, 1.0); N_IN],
        }
    }

    /// Commands to apply when the command stream is lost.
    pub fn failsafe(&self) -> [f64; N_IN] {
        match self {
            Vehicle::FixedWing(v) => {
                let f = &v.p.failsafe;
                [f.elevator, f.aileron, f.rudder, f.throttle]
            }
            Vehicle::Quadrotor(v) => [v.p.failsafe.motor; N_IN],
        }
    }
}

/// Actuator faults (driven by the fault layer): a channel stuck at a value, or with lost
/// effectiveness (its command scaled by a factor in 0..1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorFaults {
    pub stuck: [Option<f64>; N_IN],
    pub effectiveness: [f64; N_IN],
}

impl Default for ActuatorFaults {
    fn default() -> Self {
        Self {
            stuck: [None; N_IN],
            effectiveness: [1.0; N_IN],
        }
    }
}

impl ActuatorFaults {
    /// The commands the actuators actually receive.
    pub fn apply(&self, cmd: &[f64; N_IN]) -> [f64; N_IN] {
        let mut out = *cmd;
        for i in 0..N_IN {
            out[i] = self.stuck[i].unwrap_or(cmd[i] * self.effectiveness[i]);
        }
        out
    }

    /// True when no fault is active.
    pub fn none(&self) -> bool {
        *self == Self::default()
    }
}

/// The largest magnitude any vehicle parameter may have: beyond it no airframe is described
/// (a mass of 1e6 kg, an inertia of 1e6 kg m^2), and the products in the equations of
/// motion leave the range of f64.
pub const MAX_PARAM: f64 = 1e6;

/// The smallest magnitude a nonzero vehicle parameter may have.
pub const MIN_PARAM: f64 = 1e-12;

/// The first number of `v` (a vehicle file's tree, at `at`) that is not finite or beyond
/// `MAX_PARAM`, as an error naming it.
fn out_of_bounds(at: &str, v: &toml::Value) -> Option<String> {
    match v {
        toml::Value::Float(x) if !(x.is_finite() && x.abs() <= MAX_PARAM) => Some(format!(
            "{at} = {x}: every vehicle parameter must be finite and within +-{MAX_PARAM:e}"
        )),
        toml::Value::Float(x) if *x != 0.0 && x.abs() < MIN_PARAM => Some(format!(
            "{at} = {x}: a nonzero vehicle parameter must be at least {MIN_PARAM:e} in magnitude (its inverse would overflow)"
        )),
        toml::Value::Integer(i) if (*i as f64).abs() > MAX_PARAM => Some(format!(
            "{at} = {i}: every vehicle parameter must be within +-{MAX_PARAM:e}"
        )),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| out_of_bounds(&format!("{at}[{i}]"), x)),
        toml::Value::Table(t) => t.iter().find_map(|(k, x)| {
            out_of_bounds(&if at.is_empty() { k.clone() } else { format!("{at}.{k}") }, x)
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rigid_body::rk4;
    use crate::trim::{trim, TrimRequest};

    #[test]
    fn a_stuck_motor_upsets_the_hover_and_lost_effectiveness_sinks_it() {
        let v = Vehicle::load("x500").unwrap();
        let t = trim(&v, &TrimRequest::level(0.0)).unwrap();
        let fly = |faults: ActuatorFaults| {
            let mut x = t.state;
            let u = faults.apply(&t.input);
            for _ in 0..500 {
                x = rk4(&x, 1e-3, |s| v.derivative(s, &u, &Wind::default()).0);
            }
            x
        };
        let healthy = fly(ActuatorFaults::default());
        assert!(healthy.w.length() < 1e-9 && healthy.p.z.abs() < 1e-9);
        // Motor 0 (front right, CCW) stopped: the thrust at (+x, +y) is missing, so it rolls
        // right (+p), pitches down (-q), and the missing CCW reaction yaws it left (-r).
        let mut stuck = ActuatorFaults::default();
        stuck.stuck[0] = Some(0.0);
        let x = fly(stuck);
        assert!(x.w.x > 0.1 && x.w.y < -0.1 && x.w.z < 0.0, "{:?}", x.w);
        // Half effectiveness on all four: thrust (speed^2) drops to a quarter, it falls.
        let weak = ActuatorFaults {
            effectiveness: [0.5; N_IN],
            ..Default::default()
        };
        let x = fly(weak);
        assert!(x.p.z > 0.5, "descended {} m", x.p.z);
        assert!(x.w.length() < 1e-9, "symmetric loss: no rotation");
    }
}
