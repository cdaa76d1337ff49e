//! flightloop-loops: the chapter's section 1.3 as a library.
//!
//! [`design`] holds the linear control design toolkit (state space, Riccati equations, LQR,
//! Kalman filters, pole placement, frequency-domain analysis, H-infinity norm, discretisation),
//! named and shaped like python-control so that results can be checked against it. The
//! control laws the loops fly with (`laws`) come with the flight-stack issue.

pub mod design;
pub mod laws;
