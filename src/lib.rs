//! flightloop as a library: the registry, the command line and the command implementations
//! and design checks, so the binary, the fuzz targets and a user's own binary (with its own
//! loop kinds and sample types, see `cli::main`) share them.
//!
//! Modules: `cli` (the command line, `cli::main(registry)`), `args` (its closed sets and
//! its duration parser), `registry` (the built-in loop kinds and sample types, each type with
//! the entries of the tools this build has), `checks` (the design checks before a run),
//! `design_cli` and `plant_cli` (the `design` and `plant` commands), `inject` and
//! `param_cli` (live faults and parameters), `fuzz_targets`.
//!
//! The tools in crates of their own are re-exported: `plots` (a run's PNGs; plot/), `watch` (echo, hz, top) and `probe`
//! (tools/watch), `bench` (loop-set benchmarks against same-run baselines; bench/),
//! `campaign` (many lockstep runs with varied parameters, seeds and faults, one verdict;
//! tools/campaign), and by feature `mavbridge` and `px4sim` (`mavlink`, tools/mavlink),
//! `recorder` and `replay` (`mcap`, tools/record), `zenohbridge` and `zenohtop` (`zenoh`,
//! tools/zenoh). So are the crates it builds on: `runtime` (transport, executive, registry,
//! reports, live injection), `plant` (vehicles, 6-DOF), `loops` (laws, design toolkit),
//! `stack` (the flight stack's loop kinds).

pub use flightloop_bench as bench;
pub use flightloop_campaign as campaign;
pub use flightloop_loops as loops;
pub use flightloop_plant as plant;
pub use flightloop_plot::run as plots;
pub use flightloop_runtime as runtime;
pub use flightloop_stack as stack;
pub use flightloop_watch::{self as watch, probe};

pub mod args;
pub mod checks;
pub mod cli;
pub mod design_cli;
pub mod fuzz_targets;
pub mod inject;
pub mod param_cli;
pub mod plant_cli;
#[cfg(feature = "mavlink")]
pub use flightloop_mavlink::{self as mavlink, bridge as mavbridge, px4sim};
#[cfg(feature = "mcap")]
pub use flightloop_record::recorder;
pub mod registry;
#[cfg(feature = "foxglove")]
pub use flightloop_foxglove as foxglove;
#[cfg(feature = "mcap")]
pub use flightloop_record::replay;
#[cfg(feature = "zenoh")]
pub use flightloop_zenoh::{self as zenoh, bridge as zenohbridge, top as zenohtop};
