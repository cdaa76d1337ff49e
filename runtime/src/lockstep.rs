//! Lockstep time (DESIGN.md, "Time"): the plant owns simulated time. At tick k it publishes
//! state(k) and the tick; every loop due at k reads state(k) and the other loops' outputs of
//! ticks before k, publishes its outputs for k and acknowledges the tick; the plant waits for
//! every acknowledgement due at k, applies the commands over [k, k+1) and steps. Results do
//! not depend on scheduling, so two lockstep runs give the same trajectory bit for bit.
//!
//! This module holds the process-wide time base the bus and the laws consult: in lockstep,
//! publish stamps are simulated time and a sample is visible at tick k only when it is from
//! an earlier tick, or from the master at tick k (or when the reader is the master).

use core::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

use crate::clock::now_ns;
use crate::msg::Header;

static ACTIVE: AtomicBool = AtomicBool::new(false);
static IS_MASTER: AtomicBool = AtomicBool::new(false);
static MASTER: AtomicU32 = AtomicU32::new(0);
static TICK: AtomicU64 = AtomicU64::new(0);
static SIM_NS: AtomicU64 = AtomicU64::new(0);

/// Topic of the master's ticks (and its final stop).
pub const TICK_TOPIC: &str = "lockstep/tick";
/// Topic of the loops' acknowledgements.
pub const ACK_TOPIC: &str = "lockstep/ack";

/// Switches this process to lockstep with the master's source id.
pub fn enable(master_source: u32, is_master: bool) {
    MASTER.store(master_source, Ordering::SeqCst);
    IS_MASTER.store(is_master, Ordering::SeqCst);
    ACTIVE.store(true, Ordering::SeqCst);
}

/// True in lockstep.
#[inline]
pub fn active() -> bool {
    ACTIVE.load(Ordering::Relaxed)
}

/// Sets the current tick and simulated time [ns].
#[inline]
pub fn set_time(tick: u64, sim_ns: u64) {
    TICK.store(tick, Ordering::Relaxed);
    SIM_NS.store(sim_ns, Ordering::Relaxed);
}

/// The current tick (lockstep).
#[inline]
pub fn tick() -> u64 {
    TICK.load(Ordering::Relaxed)
}

/// The time base of this process: simulated time in lockstep, CLOCK_MONOTONIC otherwise.
#[inline]
pub fn time_ns() -> u64 {
    if active() {
        SIM_NS.load(Ordering::Relaxed)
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
    h.tick < k
        || (h.tick == k
            && (h.source == MASTER.load(Ordering::Relaxed) || IS_MASTER.load(Ordering::Relaxed)))
}
