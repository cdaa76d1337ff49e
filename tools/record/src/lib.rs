//! flightloop-record: a run's recording, `run.mcap`, and what reads it back.
//!
//! - [`recorder`]: the recorder process (`flightloop record --run DIR`, started by the
//!   supervisor when `[run] mcap` is on), one more subscriber of every topic;
//! - [`replay`]: one loop of a recorded run, fed its recorded inputs at their recorded
//!   times, its outputs compared with the recording (`flightloop replay`).
//!
//! Both open a topic as its sample type through the runtime's registry: the binary
//! registers each type with this crate's entries ([`recorder::Entry`], [`replay::Entry`]),
//! so a user's own types are recorded and replayed like the built-in ones.

pub mod recorder;
pub mod replay;
