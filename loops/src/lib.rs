//! flightloop-loops: the chapter's section 1.3 as a library.
//!
//! [`design`] holds the linear control design toolkit (state space, Riccati equations, LQR,
//! Kalman filters, pole placement, frequency-domain analysis, H-infinity norm, discretisation),
//! named and shaped like python-control so that results can be checked against it.
//! [`laws`] holds the control laws the flight loops fly with, as plain structs: quaternion
//! attitude control, velocity and position loops, L1 guidance, the fixed-wing autopilot, the
//! estimator and the LQR-servo law (the loop kinds that run them are in the flightloop
//! binary's `stack` modules).

pub mod design;
pub mod laws;
