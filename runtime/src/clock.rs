//! Monotonic time in nanoseconds and absolute sleeps.
//!
//! All release times of a run are CLOCK_MONOTONIC nanoseconds, shared by every process of the
//! run (the supervisor hands the epoch to each child). Sleeping to an absolute time with
//! `clock_nanosleep(TIMER_ABSTIME)` does not accumulate drift the way relative sleeps do.

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// CLOCK_MONOTONIC now [ns].
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid timespec; CLOCK_MONOTONIC always exists on Linux. clock_gettime
    // is served by the vDSO, so this is not a system call.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it has passed).
/// Restarts after signal interruptions unless `interrupted()` says to stop; returns false
/// when it stopped early because of that.
#[inline]
pub fn sleep_until(deadline_ns: u64, interrupted: impl Fn() -> bool) -> bool {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: ts is valid; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return true;
        }
        if interrupted() {
            return false;
        }
    }
}

/// Busy-waits for `ns` nanoseconds of wall time (synthetic work and benchmarks only).
pub fn spin_for(ns: u64) {
    let end = now_ns() + ns;
    while now_ns() < end {
        core::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_sleep_reaches_deadline() {
        let t0 = now_ns();
        let deadline = t0 + 2_000_000;
        assert!(sleep_until(deadline, || false));
        // The contract of an absolute sleep: never return before the deadline.
        assert!(now_ns() >= deadline);
        // A deadline in the past returns at once (no assertion on how fast: machine is noisy).
        assert!(sleep_until(t0, || false));
    }
}
