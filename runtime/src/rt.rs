//! Real-time setup of a loop process: core pinning, SCHED_FIFO, mlockall, stack prefault,
//! timer slack and /dev/cpu_dma_latency.
//!
//! Every request reports what was granted ([`RtGrant`]). A refusal is a warning in the report,
//! or an error when the run requires real time (`--require-rt`). Pinning builds
//! `core_affinity::CoreId { id }` directly: `get_core_ids()` lists only the cores of the
//! caller's current mask, so a child of a pinned parent would see a single core (MACHINE.md).

use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::Write;

/// What a loop process asked for.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct RtRequest {
    /// Core to pin to.
    pub core: Option<usize>,
    /// SCHED_FIFO priority 1..99; None keeps SCHED_OTHER.
    pub fifo_priority: Option<i32>,
    /// Lock all current and future pages in RAM.
    pub mlockall: bool,
    /// Bytes of stack to touch after mlockall so the first releases do not page-fault.
    pub prefault_stack_bytes: usize,
    /// Set the timer slack to 1 ns (the default 50 us shows in wake-up lateness).
    pub timer_slack_1ns: bool,
    /// Hold /dev/cpu_dma_latency at 0 for the life of the process.
    pub cpu_dma_latency: bool,
}

/// What the kernel granted; `warnings` lists each refusal in words.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct RtGrant {
    /// Core the process is pinned to.
    pub core: Option<usize>,
    /// FIFO priority in effect.
    pub fifo_priority: Option<i32>,
    pub mlockall: bool,
    pub timer_slack_1ns: bool,
    pub cpu_dma_latency: bool,
    /// One line per request that was refused.
    pub warnings: Vec<String>,
}

impl RtGrant {
    /// True when everything requested was granted.
    pub fn complete(&self) -> bool {
        self.warnings.is_empty()
    }
}

/// Keeps what must live as long as the process (the cpu_dma_latency file).
#[derive(Debug, Default)]
pub struct RtGuard {
    _dma_latency: Option<File>,
}

/// Number of CPUs configured on this machine (not the caller's mask).
pub fn cpu_count() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    if n < 1 {
        1
    } else {
        n as usize
    }
}

/// Applies `req` to the calling thread / process and reports what was granted.
pub fn apply(req: &RtRequest) -> (RtGrant, RtGuard) {
    let mut grant = RtGrant::default();
    let mut guard = RtGuard::default();

    if let Some(core) = req.core {
        if core >= cpu_count() {
            grant.warnings.push(format!(
                "core {core}: this machine has {} cores (0..{}); not pinned",
                cpu_count(),
                cpu_count() - 1
            ));
        } else if core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
            grant.core = Some(core);
        } else {
            grant.warnings.push(format!(
                "core {core}: sched_setaffinity refused; not pinned"
            ));
        }
    }

    if req.mlockall {
        // SAFETY: plain system call.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            grant.mlockall = true;
            prefault_stack(req.prefault_stack_bytes);
        } else {
            grant.warnings.push(format!(
                "mlockall refused ({}); pages may fault during releases",
                std::io::Error::last_os_error()
            ));
        }
    }

    if req.timer_slack_1ns {
        match timer_slack_1ns() {
            Ok(()) => grant.timer_slack_1ns = true,
            Err(e) => grant.warnings.push(format!(
                "PR_SET_TIMERSLACK 1 refused ({e}); sleeps may overshoot by the default 50 us"
            )),
        }
    }

    if req.cpu_dma_latency {
        match File::options().write(true).open("/dev/cpu_dma_latency") {
            Ok(mut f) => match f.write_all(&0i32.to_ne_bytes()) {
                Ok(()) => {
                    grant.cpu_dma_latency = true;
                    guard._dma_latency = Some(f);
                }
                Err(e) => grant
                    .warnings
                    .push(format!("/dev/cpu_dma_latency write refused ({e})")),
            },
            Err(e) => grant
                .warnings
                .push(format!("/dev/cpu_dma_latency cannot be opened ({e})")),
        }
    }

    // FIFO last, so the setup above does not run at real-time priority.
    if let Some(prio) = req.fifo_priority {
        match set_fifo(prio) {
            Ok(()) => grant.fifo_priority = Some(prio),
            Err(e) => grant.warnings.push(format!(
                "SCHED_FIFO priority {prio} refused ({e}); running SCHED_OTHER"
            )),
        }
    }
    (grant, guard)
}

/// Sets SCHED_FIFO with `priority` for the calling thread.
pub fn set_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: param is valid; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Back to SCHED_OTHER (used by benchmarks between phases).
pub fn set_other() -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as above.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Touches `bytes` of stack so those pages are resident before the first release.
#[inline(never)]
fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 4096;
    fn touch(left: usize) {
        let mut page = [0u8; CHUNK];
        // black_box keeps the write from being optimised away.
        core::hint::black_box(&mut page);
        if left > CHUNK {
            touch(left - CHUNK);
        }
    }
    if bytes > 0 {
        touch(bytes);
    }
}

/// Makes the calling thread's sleeps end within 1 ns of their time instead of the default
/// 50 us (PR_SET_TIMERSLACK; threads it starts afterwards inherit it).
pub fn timer_slack_1ns() -> std::io::Result<()> {
    // SAFETY: PR_SET_TIMERSLACK takes the slack in ns as an unsigned long.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_are_reported_not_fatal() {
        let req = RtRequest {
            core: Some(cpu_count() + 7),
            ..Default::default()
        };
        let (grant, _g) = apply(&req);
        assert_eq!(grant.core, None);
        assert_eq!(grant.warnings.len(), 1);
        assert!(
            grant.warnings[0].contains("this machine has"),
            "{:?}",
            grant.warnings
        );
    }

    #[test]
    fn pinning_to_core_zero_is_granted() {
        // Run in a thread so the test harness's main thread keeps its mask.
        std::thread::spawn(|| {
            let (grant, _g) = apply(&RtRequest {
                core: Some(0),
                timer_slack_1ns: true,
                ..Default::default()
            });
            assert_eq!(grant.core, Some(0));
            assert!(grant.timer_slack_1ns);
            assert!(grant.complete());
        })
        .join()
        .unwrap();
    }
}
