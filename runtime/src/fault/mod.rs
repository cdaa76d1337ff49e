//! Fault injection between processes: `[[fault]]` tables of a loop set.
//!
//! Topic faults act on the publishing side of a topic (`side = "publish"`, the default), inside
//! `port::Publisher`, where the sample leaves its producer: every reader of the topic sees the
//! same faulty stream. Or on the receiving side (`side = "receive"`), inside
//! `port::Subscriber`, between the transport and the reader's checks: only that reader (or
//! `reader = "loop"` alone) sees it, a link to one consumer going bad. The port that injects
//! keeps the ledger (what it injected, when, on which sequence numbers). The publisher still
//! numbers every sample it was asked to send, so a dropped sample is a sequence gap downstream. Each fault has a window (`start_s`, `duration_s`, run time:
//! simulated time in lockstep), a probability per sample and a seed: in lockstep a fault is
//! reproducible sample for sample.
//!
//! | kind | what | what detects it |
//! |---|---|---|
//! | drop | the sample is not sent | sequence gap |
//! | burst | Gilbert-Elliott loss: good -> bad with `p`, bad -> good with `r`, loss `loss_bad` / `loss_good` | sequence gaps |
//! | delay | held `delay_ms` + a jitter (`jitter = "uniform"` on 0..`jitter_ms`, `"normal"`: half-normal of scale `jitter_ms`, `"exponential"`: mean `jitter_ms`; at most 10 x `jitter_ms`), sent in order, or in due order with `reorder = true` | staleness above the input's max age |
//! | duplicate | sent twice | duplicate |
//! | reorder | each pair of samples swapped | reordered (old sample not used) |
//! | freeze | the last good payload replayed with fresh stamps: stale data that looks alive | repeated payload |
//! | corrupt | `bits` random payload bits flipped after the checksum | checksum |
//! | nan / inf | `field` set to NaN / +Inf | non-finite value |
//! | set | `field` = `value` (stuck actuator, out-of-range value) | the consumer's range check, if any |
//! | add | `field` += `value` (bias step) | closed loop only |
//! | ramp | `field` += `value` x time since start (drift) | closed loop only |
//! | noise | `field` += `value` x N(0, 1) | closed loop only |
//! | scale | `field` *= `value` (lost effectiveness) | closed loop only |
//!
//! On a set split over hosts (`[zenoh]`), a topic fault can also act on the link:
//! `side = "bridge"` puts it in the Zenoh bridge that brings the topic into the reading host,
//! between Zenoh and iceoryx2 (every reader on that host sees it, none on the producer's).
//! And a link fault, `kind = "partition"` with `target` = a host, cuts that host off from
//! the others: every bridge at either end loses every sample (and clock round trip) that
//! would cross between them, in the window. Each bridge books what it held or lost in its
//! own ledger file (`zenoh.<pid>.<k>.ledger.bin`, side `bridge`), merged into the host's
//! `ledger.csv` and report as any port's. Windows are each host's own run time; bridge
//! faults are not armed or injected live (the bridge has no control port).
//!
//! Process faults (`target` = a loop) are carried out by the supervisor: `kill` (SIGKILL),
//! `hang` (SIGSTOP, SIGCONT after the duration), `hog` (a busy process on the loop's core at
//! `priority`), and `slow` (the loop spins `extra_us` more per release).
//!
//! The module in parts: [`kind`] (the kinds, their wire values and detectors), [`config`]
//! (the `[[fault]]` table and its validation), [`params`] (a topic fault compiled to plain
//! data, as a live request carries it), [`engine`] (what a port does to its samples, with
//! the ledger it keeps), [`ledger`] (the ledger files that outlive a killed process, and the
//! run's `ledger.csv`).

pub mod config;
pub mod engine;
pub mod kind;
pub mod ledger;
pub mod params;

pub use config::{FaultConfig, FaultFile};
pub use engine::{live_label, Rng, Side, TopicFaults};
pub use kind::FaultKind;
pub use ledger::{FaultRecord, LEDGER_SEQS};
pub use params::FaultParams;

/// Distributions of a delay's jitter (`FaultParams::jitter_dist` is the index, on the wire
/// too: append, never reorder).
pub const JITTERS: [&str; 3] = ["uniform", "normal", "exponential"];

/// The most payload bits a corrupt fault flips per sample.
pub const MAX_CORRUPT_BITS: u32 = 64;

/// Where a topic fault acts.
pub const SIDES: [&str; 3] = ["publish", "receive", "bridge"];
/// Spare fault slots of every port for faults injected live (`flightloop inject` with a
/// kind the config did not declare).
pub const LIVE_SLOTS: usize = 4;
/// Events a live slot's ledger keeps (the count is always exact).
pub const LIVE_LEDGER: usize = 2048;
/// Most events one fault's ledger keeps.
pub const MAX_LEDGER: usize = 1 << 17;
/// How many samples a delay fault can hold
/// (on the receive side the reader's inbox is sized from it).
pub const HOLD: usize = 256;

#[cfg(test)]
mod tests;
