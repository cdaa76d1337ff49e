//! The flight stack as loop kinds, built on the laws of `flightloop-loops` and the vehicles of
//! `flightloop-plant`; the runtime knows nothing of flight, and this crate knows nothing of
//! the command line.
//!
//! Modules: `quad` (the quadrotor: position, velocity, attitude, the estimator, the state
//! probe), `fixedwing` (the fixed-wing: L1 guidance and path manager, autopilot, attitude,
//! LQR-servo, LQG, H-infinity), `record` (the state / setpoint log and its plots' data),
//! `outcome` (what a fault did to the flight, for the report), `msg` (the flight sample
//! types: state, sensors, setpoints, actuators) and `plant` (the plant node: the vehicle of
//! `flightloop-plant` as a loop process).

/// The embedded default loop set (`flightloop run` without a config): the quadrotor mission
/// of `configs/quadrotor.toml`, flown by this crate's kinds.
pub const DEFAULT_CONFIG: &str = include_str!("../../configs/quadrotor.toml");

pub mod fixedwing;
pub mod msg;
pub mod outcome;
pub mod plant;
pub mod quad;
pub mod record;

use flightloop_runtime::config::KindInfo;
use flightloop_runtime::node::Builder;

/// Every kind of the flight stack, quadrotor first.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    let mut k = quad::kinds();
    k.extend(fixedwing::kinds());
    k.extend(record::kinds());
    k
}
