//! flightloop-runtime: the generic real-time machinery of flightloop.
//!
//! Fixed-layout samples ([`msg`]), typed iceoryx2 topics ([`bus`]), monotonic time and
//! real-time setup ([`clock`], [`rt`]), the allocator that keeps releases off malloc
//! ([`alloc`]), the fixed-rate executive ([`periodic`]), timing histograms and input
//! bookkeeping ([`stats`]) with their per-second interval logs ([`intervals`]), the loop-set
//! schema ([`config`]) and per-kind parameter tables ([`param`]), topic and process faults
//! ([`fault`]) and their ledger ([`ledger`]), simulated time ([`lockstep`]), the loop process
//! ([`node`]), the supervisor that runs a loop set as pinned processes ([`supervisor`]), its
//! report ([`report`]) with the phase choice ([`phase`]) and response-time analysis
//! ([`sched`]), the machine's real-time facts ([`machine`]), every file name of a run directory
//! ([`run_dir`]), and a synthetic loop for tests and
//! benchmarks ([`synthetic`]). It knows nothing about flight: plants and control laws plug in
//! as loop kinds.

pub mod alloc;
pub mod bus;
pub mod clock;
pub mod config;
pub mod fault;
pub mod intervals;
pub mod ledger;
pub mod lockstep;
pub mod machine;
pub mod msg;
pub mod node;
pub mod param;
pub mod periodic;
pub mod phase;
pub mod port;
pub mod report;
pub mod rt;
pub mod run_dir;
pub mod sched;
pub mod stats;
pub mod supervisor;
pub mod synthetic;
