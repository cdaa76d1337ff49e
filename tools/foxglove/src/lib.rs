//! flightloop-foxglove: a run, live in Foxglove.
//!
//! - [`serve`]: `flightloop foxglove-serve`, a WebSocket server (Foxglove's own SDK) that
//!   reads a run's topics as one more subscriber and serves each as run.mcap records it:
//!   the same topic names, ROS 2 message schemas and CDR encoding, each message at its
//!   sample's stamp, plus the loops' stats and parameters, so a Foxglove layout made for
//!   run.mcap works on a live run;
//! - [`config`]: the `[foxglove]` table (and `run --foxglove [ADDR]`), which the runtime
//!   keeps raw: this crate's tool table ([`config::table`], registered by the binary)
//!   checks it, starts the server before the loops and renders its summary.
//!
//! The server opens a topic as its sample type through the runtime's registry: the binary
//! registers each type with this crate's entry ([`serve::Entry`]).

pub mod config;
pub mod serve;
