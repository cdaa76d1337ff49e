//! flightloop-mavlink: flightloop to MAVLink.
//!
//! - [`bridge`]: the MAVLink bridge of a run (`[mavlink]` in a loop set, `flightloop
//!   mavlink-bridge`, a process the supervisor starts): telemetry to a ground station, its
//!   live parameters, mission upload and download, and failures injected by command.
//! - [`px4sim`]: `flightloop px4-sim`, flightloop's plant as PX4 SITL's simulator over PX4's
//!   simulator MAVLink interface.
//!
//! - [`config`]: the `[mavlink]` table, which the runtime keeps raw: this crate's tool table
//!   ([`config::table`], registered by the binary) checks it with the rest of the loop set,
//!   names the bridges a run starts, and renders their summaries in the report.

pub mod bridge;
pub mod config;
pub mod px4sim;
