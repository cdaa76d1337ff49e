//! flightloop-plant: the flight dynamics behind flightloop's plant process.
//!
//! Rotations and quaternions ([`rotation`], chapter 1.2.2), the 6-DOF rigid body
//! ([`rigid_body`], 1.2.1), forces of a fixed-wing airplane and a quadrotor ([`fixedwing`],
//! [`quadrotor`], [`vehicle`], 1.2.3), wind and Dryden gusts ([`wind`], 1.2.5), trim
//! ([`trim`], 1.2.4.1), linearisation into the chapter's longitudinal and lateral models with
//! mode analysis and transfer functions ([`linear`], 1.2.4), and the point-mass model
//! ([`point_mass`], 1.53-1.59), sensors ([`sensors`]), and the plant node ([`node`]) that
//! runs all of it as a loop process of the runtime.

pub mod fixedwing;
pub mod linear;
pub mod model;
pub mod node;
pub mod point_mass;
pub mod quadrotor;
pub mod rigid_body;
pub mod rotation;
pub mod sensors;
pub mod trim;
pub mod vehicle;
pub mod wind;

pub use rigid_body::State;
pub use vehicle::{Vehicle, Wind};
