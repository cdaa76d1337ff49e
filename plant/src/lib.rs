//! flightloop-plant: the flight dynamics behind flightloop's plant process.
//!
//! Rotations and quaternions ([`rotation`], chapter 1.2.2), the 6-DOF rigid body
//! ([`rigid_body`], 1.2.1), forces of a fixed-wing airplane and a quadrotor ([`fixedwing`],
//! [`quadrotor`], [`vehicle`], 1.2.3), wind and Dryden gusts ([`wind`], 1.2.5), trim
//! ([`trim`], 1.2.4.1), linearisation into the chapter's longitudinal and lateral models with
//! mode analysis and transfer functions ([`linear`], 1.2.4), and the point-mass model
//! ([`point_mass`], 1.53-1.59) and sensors ([`sensors`]). Pure physics: no bus, clocks or
//! processes; the plant node that runs it as a loop process is the stack's
//! (`flightloop_stack::plant`), next to the sample types it publishes.

pub mod fixedwing;
pub mod linear;
pub mod model;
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
