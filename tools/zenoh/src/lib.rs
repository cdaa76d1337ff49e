//! flightloop-zenoh: a loop set over more than one computer, and a ground station's view.
//!
//! - [`bridge`]: `flightloop zenoh-bridge`, one host's topics to and from the others over
//!   Zenoh, started by the supervisor of a run with a `[zenoh]` table;
//! - [`top`]: `flightloop top --zenoh`, every vehicle whose state a run puts on Zenoh;
//! - [`pingpong`]: `flightloop zenoh-pingpong`, Zenoh's own one-way latency on a link (the
//!   bridge's baseline in `bench/zenoh_vs_own.sh`);
//! - [`config`]: the `[zenoh]` table, which the runtime keeps raw: this crate's tool table
//!   ([`config::table`], registered by the binary) checks it with the rest of the loop set,
//!   starts a host's bridge when anything crosses its border, and renders its summary.
//!
//! The bridge opens a topic as its sample type through the runtime's registry: the binary
//! registers each type with this crate's entry ([`bridge::Entry`]).

pub mod bridge;
pub mod config;
pub mod pingpong;
pub mod top;
