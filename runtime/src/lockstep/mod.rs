//! Lockstep time (DESIGN.md, "Time"): the plant owns simulated time. At tick k it publishes
//! state(k) and the tick; every loop due at k reads state(k) and the other loops' outputs of
//! ticks before k, publishes its outputs for k and acknowledges the tick; the plant waits for
//! every acknowledgement due at k, applies the commands over [k, k+1) and steps. Results do
//! not depend on scheduling, so two lockstep runs give the same trajectory bit for bit.
//!
//! This module holds the process-wide time base the bus and the laws consult: in lockstep,
//! publish stamps are simulated time and a sample is visible at tick k only when it is from
//! an earlier tick, or from the master at tick k (or when the reader is the master).

pub mod bells;

use core::cell::Cell;

use crate::clock::now_ns;
use crate::msg::Header;

// Per thread: a loop process has one loop, and `flightloop sim` runs every loop of a set as a
// thread of one process, each with its own time base.
thread_local! {
    static ACTIVE: Cell<bool> = const { Cell::new(false) };
    static IS_MASTER: Cell<bool> = const { Cell::new(false) };
    static MASTER: Cell<u32> = const { Cell::new(0) };
    static TICK: Cell<u64> = const { Cell::new(0) };
    static SIM_NS: Cell<u64> = const { Cell::new(0) };
}

/// Topic of the master's ticks (and its final stop) for the loops with `divisor` = base
/// rate / loop rate: each loop gets the ticks it is due on, and only those.
pub fn tick_topic(divisor: u64) -> String {
    format!("lockstep/tick/{divisor}")
}
/// Topic of the loops' acknowledgements.
pub const ACK_TOPIC: &str = "lockstep/ack";

/// QoS of the tick topics in a set of `n` loops: every follower of a rate, the recorder and
/// a host's Zenoh bridge may read one.
pub fn tick_qos(n: usize) -> crate::bus::Qos {
    crate::bus::Qos::queue(1024).max_subscribers(n + 2)
}

/// QoS of the acknowledgement topic in a set of `n` loops: every follower and a host's Zenoh
/// bridge (the remote followers' acknowledgements) publish on it.
pub fn ack_qos(n: usize) -> crate::bus::Qos {
    crate::bus::Qos::queue(1024).max_publishers(n + 2)
}

/// Switches this process to lockstep with the master's source id.
pub fn enable(master_source: u32, is_master: bool) {
    MASTER.set(master_source);
    IS_MASTER.set(is_master);
    ACTIVE.set(true);
}

/// True in lockstep.
#[inline]
pub fn active() -> bool {
    ACTIVE.get()
}

/// Sets the current tick and simulated time [ns].
#[inline]
pub fn set_time(tick: u64, sim_ns: u64) {
    TICK.set(tick);
    SIM_NS.set(sim_ns);
}

/// The current tick (lockstep).
#[inline]
pub fn tick() -> u64 {
    TICK.get()
}

/// The time base of this process: simulated time in lockstep, CLOCK_MONOTONIC otherwise.
#[inline]
pub fn time_ns() -> u64 {
    if active() {
        SIM_NS.get()
    } else {
        now_ns()
    }
}

/// Whether a sample may be used at the current tick.
#[inline]
pub fn visible(h: &Header) -> bool {
    if !active() {
        return true;
    }
    let k = tick();
    h.tick < k || (h.tick == k && (h.source == MASTER.get() || IS_MASTER.get()))
}
