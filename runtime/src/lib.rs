//! flightloop-runtime: the generic real-time machinery of flightloop. It knows nothing
//! about flight: plants and control laws plug in as loop kinds.
//!
//! The modules, in the order they import one another (each uses only those before it;
//! `tests/layers.rs` fails on an import circle):
//!
//! - leaves: [`msg`] (fixed-layout samples, the header, the control message), [`clock`]
//!   (monotonic time), [`alloc`] (the allocator that keeps releases off malloc), [`rt`]
//!   (real-time setup), [`param`] (per-kind parameter tables), [`run_dir`] (every file name
//!   of a run directory), [`shm`] (a file mapped shared), [`wake`] (when a tool that
//!   forwards samples wakes: at their expected arrival, not on a poll);
//! - [`bus`]: the transport over iceoryx2 (topics, QoS, senders, receivers, per-operation
//!   errors), and [`lockstep`] (simulated time, and its doorbells);
//! - [`fault`]: one `FaultKind` enum, the `[[fault]]` table and its validation, the engine
//!   a port runs its samples through, live requests, and the ledger files;
//! - [`config`]: the loop-set schema and its validation;
//! - [`stats`]: timing histograms and input bookkeeping, with the per-second interval logs;
//! - [`port`]: a loop's input and output ports (stamps, checks, stats, faults, lockstep
//!   hold-back) on the transport;
//! - [`periodic`]: the fixed-rate executive; [`sched`]: response-time analysis;
//!   [`machine`]: the machine's real-time facts;
//! - [`node`]: the loop process (the `Loop` trait, its context, its files);
//! - [`report`]: the run report (model, build, faults, render); [`phase`]: the phase choice
//!   from a warm-up's loop reports;
//! - [`supervisor`]: runs a loop set as pinned processes and builds its report;
//! - [`synthetic`]: a synthetic loop for tests and benchmarks.
//!
//! `intervals` and `ledger` stay reachable at their old paths.

pub mod alloc;
pub mod bus;
pub mod cdr;
pub mod clock;
pub mod config;
pub mod fault;
pub mod hosts;
pub mod inject;
pub mod lockstep;
pub mod machine;
pub mod msg;
pub mod node;
pub mod param;
pub mod periodic;
pub mod phase;
pub mod port;
pub mod registry;
pub mod report;
pub mod rt;
pub mod run_dir;
pub mod sched;
pub mod shm;
pub mod split;
pub mod stats;
pub mod supervisor;
pub mod synthetic;
pub mod wake;

/// The tools' tables of a loop set (they live in `config`).
pub use config::tool;

/// The fault ledger files, at their old path (they live in `fault`).
pub use fault::ledger;
/// The per-second interval logs, at their old path (they live in `stats`).
pub use stats::intervals;
