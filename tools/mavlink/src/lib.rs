//! flightloop-mavlink: flightloop to MAVLink.
//!
//! - [`bridge`]: the MAVLink bridge of a run (`[mavlink]` in a loop set, `flightloop
//!   mavlink-bridge`, a process the supervisor starts): telemetry to a ground station, its
//!   live parameters, mission upload and download, and failures injected by command.
//! - [`px4sim`]: `flightloop px4-sim`, flightloop's plant as PX4 SITL's simulator over PX4's
//!   simulator MAVLink interface.
//!
//! The `[mavlink]` table's schema is the runtime's (`flightloop_runtime::mavlink`): the
//! supervisor sizes the run's topics and control publishers by its vehicles.

pub mod bridge;
pub mod px4sim;
