//! The fixed-rate executive.
//!
//! Releases happen at `epoch + phase + n * period`, the same grid in every process of a run.
//! Each cycle records wake-up lateness (release to wake), execution time (wake to the end of
//! the step), response time (release to the end of the step, when the outputs are published)
//! and deadline misses (response > deadline). When a release starts after the next one was due,
//! policy `skip` drops the missed releases and counts them; `catch-up` runs them back to back.
//!
//! Data-triggered mode: instead of sleeping to a release time, the loop blocks on the events of
//! its trigger input. It keeps its rate: the grid is cut into slots of one period, each opened
//! half a trigger period (or half its own, if shorter) before its grid point, and the first
//! trigger sample in a slot releases it; later samples in the same slot only wake the loop
//! (a 500 Hz loop on a 1 kHz state takes every other sample, always the same one). A slot with
//! no trigger sample is a skipped release, booked as a time-triggered skip is. The release
//! time of a cycle is the publish stamp of the newest trigger sample the step consumed, so
//! wake-up lateness is the hand-over cost (event wake-up included) and the deadline counts from
//! the sample.
//!
//! The loop blocks in `ppoll` on the listener's socket, not in iceoryx2's `timed_wait`: that
//! sets the socket blocking and its receive timeout before every wait and non-blocking again
//! to drain it after (two `fcntl`, a `setsockopt` and a second `recvfrom`), and the three
//! after the wake-up lay between the sample and the law. Here the event is drained after the
//! release, before the next wait; the poll is level-triggered, so an event that comes
//! meanwhile makes it return at once.

use core::sync::atomic::{AtomicBool, Ordering};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use std::cell::RefCell;
use std::rc::Rc;

use crate::clock::{now_ns, sleep_until};
use crate::config::Overrun;
use crate::stats::{InputStats, LoopStats};

static STOP: AtomicBool = AtomicBool::new(false);

/// True once SIGINT / SIGTERM arrived (see [`install_stop_handler`]).
#[inline]
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Asks the executive of this process to stop after the current release.
pub fn request_stop() {
    STOP.store(true, Ordering::Relaxed);
}

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Routes SIGINT and SIGTERM to [`stop_requested`] (async-signal-safe: one atomic store).
pub fn install_stop_handler() {
    // SAFETY: the handler only stores to an atomic; sigaction struct is zero-initialised.
    unsafe {
        let mut sa: libc::sigaction = core::mem::zeroed();
        sa.sa_sigaction = on_stop_signal as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGINT, &sa, core::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &sa, core::ptr::null_mut());
    }
}

/// When a loop is released.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// Shared start of the run [ns, CLOCK_MONOTONIC].
    pub epoch_ns: u64,
    /// Offset of this loop's releases from the epoch [ns].
    pub phase_ns: u64,
    pub period_ns: u64,
    pub deadline_ns: u64,
    /// No release at or after this time [ns].
    pub end_ns: u64,
    pub overrun: Overrun,
}

impl Schedule {
    /// Release time of release `n` [ns].
    #[inline]
    pub fn release_ns(&self, n: u64) -> u64 {
        self.epoch_ns + self.phase_ns + n * self.period_ns
    }

    /// Releases due in [epoch, end) on this loop's grid.
    pub fn due_releases(&self) -> u64 {
        let first = self.epoch_ns + self.phase_ns;
        if self.end_ns <= first {
            0
        } else {
            (self.end_ns - first).div_ceil(self.period_ns)
        }
    }
}

/// One release as the step sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Release {
    /// Index on the release grid (time-triggered) or count of releases (data-triggered).
    pub index: u64,
    /// Release time [ns].
    pub release_ns: u64,
    /// When the loop woke [ns].
    pub wake_ns: u64,
}

/// How a loop is woken.
pub enum Trigger {
    /// On its release grid.
    Time,
    /// On the arrival of samples of one input: its event listener and its statistics (whose
    /// `last_stamp_ns` gives the release time).
    Data {
        listener: Box<Listener<ipc::Service>>,
        input: Rc<RefCell<InputStats>>,
    },
}

/// Why the executive returned.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Exit {
    /// The schedule's end was reached.
    End,
    /// A stop was requested (signal or control message).
    Stopped,
}

/// Runs a step function on a schedule and keeps its timing statistics.
pub struct Executive {
    pub schedule: Schedule,
    pub stats: LoopStats,
    /// Next release index.
    next: u64,
}

impl Executive {
    /// An executive for `schedule`, first release at index 0.
    pub fn new(schedule: Schedule) -> Self {
        Self {
            schedule,
            stats: LoopStats::default(),
            next: 0,
        }
    }

    /// Starts from the first release not yet past (a loop that starts late, e.g. after a
    /// restart, joins the grid instead of counting the releases it was not alive for).
    pub fn join_grid_at(&mut self, now: u64) {
        let first = self.schedule.release_ns(0);
        if now > first {
            self.next = (now - first).div_ceil(self.schedule.period_ns);
        }
    }

    /// Index of the next release.
    pub fn next_index(&self) -> u64 {
        self.next
    }

    /// Runs releases until the end of the schedule or a stop request. `step` runs the law and
    /// publishes its outputs; its error ends the run.
    pub fn run<E>(
        &mut self,
        trigger: &Trigger,
        mut step: impl FnMut(&Release) -> Result<(), E>,
        mut after: impl FnMut(&Release, &LoopStats),
    ) -> Result<Exit, E> {
        loop {
            let Some(rel) = (match trigger {
                Trigger::Time => self.wait_time(),
                Trigger::Data { listener, input } => {
                    let producer = input.borrow().producer_period_ns;
                    self.wait_data(listener, producer)
                }
            }) else {
                return Ok(if stop_requested() {
                    Exit::Stopped
                } else {
                    Exit::End
                });
            };
            step(&rel)?;
            let release_ns = match trigger {
                Trigger::Time => rel.release_ns,
                // The newest trigger sample the step consumed defines the release.
                Trigger::Data { input, .. } => {
                    let s = input.borrow().last_stamp_ns;
                    if s == 0 || s > rel.wake_ns {
                        rel.wake_ns
                    } else {
                        s
                    }
                }
            };
            let done = now_ns();
            self.record(release_ns, rel.wake_ns, done);
            let rel = Release { release_ns, ..rel };
            after(&rel, &self.stats);
            if stop_requested() {
                return Ok(Exit::Stopped);
            }
        }
    }

    /// Books one cycle: lateness, execution, response and a deadline miss if any.
    #[inline]
    pub fn record(&mut self, release_ns: u64, wake_ns: u64, done_ns: u64) {
        let st = &mut self.stats;
        st.releases += 1;
        let lateness = wake_ns.saturating_sub(release_ns);
        let execution = done_ns.saturating_sub(wake_ns);
        let response = done_ns.saturating_sub(release_ns);
        st.wakeup_lateness.saturating_record(lateness);
        st.wakeup_lateness_executed.saturating_record(lateness);
        st.execution.saturating_record(execution);
        st.response.saturating_record(response);
        st.response_executed.saturating_record(response);
        if let Some(iv) = &st.intervals {
            for (r, v) in iv
                .iter()
                .zip([lateness, execution, response, lateness, response])
            {
                r.record(v);
            }
        }
        if response > self.schedule.deadline_ns {
            st.deadline_misses += 1;
        }
    }

    /// Skips the next `n` releases at `now_ns`: counts them, and each enters lateness and
    /// response with the time from its release to `now_ns`, when the loop was free to take
    /// it (a lower bound of what it would have had), and misses its deadline if that is past.
    #[inline]
    fn skip(&mut self, n: u64, now_ns: u64) {
        let first = self.next;
        self.stats.skipped += n;
        self.next += n;
        for j in first..first + n {
            let late = now_ns.saturating_sub(self.schedule.release_ns(j));
            self.stats.wakeup_lateness.saturating_record(late);
            self.stats.response.saturating_record(late);
            if let Some(iv) = &self.stats.intervals {
                iv[0].record(late);
                iv[2].record(late);
            }
            if late > self.schedule.deadline_ns {
                self.stats.deadline_misses += 1;
            }
        }
    }

    /// Sleeps to the next release on the grid; None at the end or on a stop request.
    #[inline]
    fn wait_time(&mut self) -> Option<Release> {
        let s = self.schedule;
        let mut release = s.release_ns(self.next);
        if s.overrun == Overrun::Skip && self.next > 0 {
            let now = now_ns();
            if now > release {
                // Releases whose time has fully passed are skipped: join at the first one not
                // yet due, unless we are within its period (then run it late, as cyclictest).
                // Never count releases beyond the end of the schedule.
                let behind =
                    ((now - release) / s.period_ns).min(s.due_releases().saturating_sub(self.next));
                self.skip(behind, now);
                release = s.release_ns(self.next);
            }
        }
        if release >= s.end_ns || stop_requested() {
            return None;
        }
        if !sleep_until(release, stop_requested) {
            return None;
        }
        let wake_ns = now_ns();
        let rel = Release {
            index: self.next,
            release_ns: release,
            wake_ns,
        };
        self.next += 1;
        Some(rel)
    }

    /// How early a data-triggered slot opens before its grid point [ns]: half the trigger's
    /// period, or half the loop's own if that is shorter, so that a trigger sample published
    /// a little before or after the grid point (jitter) releases the same slot every time.
    #[inline]
    pub fn slot_lead_ns(&self, producer_period_ns: u64) -> u64 {
        let p = if producer_period_ns == 0 {
            self.schedule.period_ns
        } else {
            producer_period_ns.min(self.schedule.period_ns)
        };
        p / 2
    }

    /// Decides whether a trigger sample seen at `now` releases a slot: None while the next
    /// slot is not yet open (the sample belongs to a slot already released), else the release,
    /// after booking the slots that passed without a trigger sample as skipped.
    #[inline]
    pub fn take_slot(&mut self, now: u64, lead_ns: u64) -> Option<Release> {
        let s = self.schedule;
        let open = s.release_ns(self.next).saturating_sub(lead_ns);
        if now < open {
            return None;
        }
        let behind = ((now - open) / s.period_ns).min(s.due_releases().saturating_sub(self.next));
        self.skip(behind, now);
        // A sample that came after the last slot closed (the wait ends at the run's end, the
        // sample was taken a moment later) releases nothing: the grid has no slot left.
        if self.next >= s.due_releases() {
            return None;
        }
        let rel = Release {
            index: self.next,
            release_ns: now,
            wake_ns: now,
        };
        self.next += 1;
        Some(rel)
    }

    /// Blocks until a trigger sample opens the next slot; None at the end or on a stop request.
    fn wait_data(
        &mut self,
        listener: &Listener<ipc::Service>,
        producer_period_ns: u64,
    ) -> Option<Release> {
        let lead = self.slot_lead_ns(producer_period_ns);
        loop {
            let now = now_ns();
            if stop_requested() {
                return None;
            }
            let due = self.schedule.due_releases();
            if now >= self.schedule.end_ns || self.next >= due {
                // Slots that opened before the end without a trigger sample were skipped.
                self.skip(due.saturating_sub(self.next), now);
                return None;
            }
            // The events since the last look: the one that released the previous slot, and
            // any that came during its release (which may open the next slot at once).
            let mut got = false;
            let _ = listener.try_wait(|_| got = true);
            if got {
                if let Some(rel) = self.take_slot(now_ns(), lead) {
                    return Some(rel);
                }
            }
            let timeout = (self.schedule.end_ns - now).min(50_000_000);
            if poll_readable(listener, timeout) {
                // Drained at the next look, after this release: nothing but the clock read
                // between the wake-up and the law.
                if let Some(rel) = self.take_slot(now_ns(), lead) {
                    return Some(rel);
                }
            }
        }
    }
}

/// Blocks until the listener's socket has an event or `timeout_ns` passes (or a signal
/// comes); true when an event is waiting. The event stays there: drain it with the
/// listener's `try_wait` when the work it woke for is done (the data-triggered wait above;
/// `bench e2e`'s event baseline waits the same way).
#[inline]
pub fn poll_readable(listener: &Listener<ipc::Service>, timeout_ns: u64) -> bool {
    use iceoryx2::prelude::FileDescriptorBased;
    // SAFETY: the descriptor belongs to the listener, which outlives this call; it is only
    // polled, never read or closed here.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: (timeout_ns / crate::clock::NS_PER_S) as libc::time_t,
        tv_nsec: (timeout_ns % crate::clock::NS_PER_S) as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
    let n = unsafe { libc::ppoll(&mut p, 1, &ts, core::ptr::null()) };
    n > 0 && p.revents & libc::POLLIN != 0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schedule(period_ns: u64, n: u64, overrun: Overrun) -> Schedule {
        let epoch_ns = now_ns() + 1_000_000;
        Schedule {
            epoch_ns,
            phase_ns: 0,
            period_ns,
            deadline_ns: period_ns,
            end_ns: epoch_ns + n * period_ns,
            overrun,
        }
    }

    #[test]
    fn releases_plus_skipped_equal_the_due_releases() {
        let s = schedule(1_000_000, 50, Overrun::Skip);
        let mut ex = Executive::new(s);
        let mut indices = vec![];
        let exit = ex
            .run(
                &Trigger::Time,
                |r| {
                    indices.push(r.index);
                    // Overrun three periods once, at release 10.
                    if r.index == 10 {
                        crate::clock::spin_for(3_500_000);
                    }
                    Ok::<(), ()>(())
                },
                |_, _| {},
            )
            .unwrap();
        assert_eq!(exit, Exit::End);
        assert_eq!(ex.stats.releases + ex.stats.skipped, s.due_releases());
        // Every release of the grid is in the corrected histograms, the executed ones alone
        // in the uncorrected; a skipped release was at least a period late.
        assert_eq!(ex.stats.wakeup_lateness.len(), s.due_releases());
        assert_eq!(ex.stats.response.len(), s.due_releases());
        assert_eq!(ex.stats.wakeup_lateness_executed.len(), ex.stats.releases);
        let at_least_a_period = ex
            .stats
            .wakeup_lateness
            .count_between(s.period_ns, u64::MAX);
        assert!(
            at_least_a_period >= ex.stats.skipped,
            "{at_least_a_period} < {}",
            ex.stats.skipped
        );
        assert_eq!(s.due_releases(), 50);
        // The overrun made at least the two releases fully inside it skip.
        assert!(ex.stats.skipped >= 2, "{}", ex.stats.skipped);
        assert!(ex.stats.deadline_misses >= 1);
        // Release indices are strictly increasing: never run twice, never go back.
        assert!(indices.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn catch_up_runs_every_release() {
        let s = schedule(1_000_000, 30, Overrun::CatchUp);
        let mut ex = Executive::new(s);
        ex.run(
            &Trigger::Time,
            |r| {
                if r.index == 5 {
                    crate::clock::spin_for(3_000_000);
                }
                Ok::<(), ()>(())
            },
            |_, _| {},
        )
        .unwrap();
        assert_eq!(ex.stats.releases, 30);
        assert_eq!(ex.stats.skipped, 0);
    }

    #[test]
    fn lateness_and_response_are_recorded_per_release() {
        let s = schedule(500_000, 20, Overrun::Skip);
        let mut ex = Executive::new(s);
        ex.run(&Trigger::Time, |_| Ok::<(), ()>(()), |_, _| {})
            .unwrap();
        let st = &ex.stats;
        // Every release of the grid (a host stall may skip some), the executed ones apart.
        assert_eq!(st.wakeup_lateness.len(), st.releases + st.skipped);
        assert_eq!(st.response.len(), st.releases + st.skipped);
        assert_eq!(st.wakeup_lateness_executed.len(), st.releases);
        assert_eq!(st.response_executed.len(), st.releases);
        // response = lateness + execution for each release, so its max bounds theirs.
        assert!(st.response.max() >= st.wakeup_lateness.max().min(st.execution.max()));
    }

    #[test]
    fn an_overrun_at_the_end_does_not_count_releases_past_the_end() {
        let s = schedule(1_000_000, 10, Overrun::Skip);
        let mut ex = Executive::new(s);
        ex.run(
            &Trigger::Time,
            |r| {
                if r.index == 8 {
                    crate::clock::spin_for(5_000_000);
                }
                Ok::<(), ()>(())
            },
            |_, _| {},
        )
        .unwrap();
        assert_eq!(ex.stats.releases + ex.stats.skipped, 10);
    }

    #[test]
    fn a_data_triggered_loop_takes_the_first_trigger_sample_of_each_slot() {
        // A 500 Hz loop on a 1 kHz trigger published 100 us after each millisecond.
        let s = Schedule {
            epoch_ns: 1_000_000_000,
            phase_ns: 0,
            period_ns: 2_000_000,
            deadline_ns: 2_000_000,
            end_ns: 1_000_000_000 + 20_000_000,
            overrun: Overrun::Skip,
        };
        let mut ex = Executive::new(s);
        let lead = ex.slot_lead_ns(1_000_000);
        assert_eq!(lead, 500_000);
        let at = |ms: u64, us: i64| (s.epoch_ns as i64 + ms as i64 * 1_000_000 + us * 1000) as u64;
        let mut taken = vec![];
        for ms in 0..20 {
            // Jitter of +-300 us around 100 us never moves a sample into another slot.
            let jitter = [300, -300, 0, 250][ms as usize % 4];
            if let Some(r) = ex.take_slot(at(ms, 100 + jitter), lead) {
                taken.push((ms, r.index));
            }
        }
        // Every even millisecond's sample, one per slot, in slot order.
        assert_eq!(
            taken,
            (0..10).map(|i| (2 * i, i)).collect::<Vec<_>>(),
            "{taken:?}"
        );
        assert_eq!(ex.stats.skipped, 0);

        // A trigger that falls silent for 5 ms: the slots it missed are skipped, each booked
        // with its lateness, and the loop resumes on the next sample.
        let mut ex = Executive::new(s);
        assert!(ex.take_slot(at(0, 100), lead).is_some());
        let r = ex.take_slot(at(7, 100), lead).unwrap();
        // Slot 3 (grid 6 ms) is open from 5.5 ms to 7.5 ms, so the sample at 7.1 ms
        // releases it; slots 1 (2 ms) and 2 (4 ms) passed without a sample.
        assert_eq!(r.index, 3);
        assert_eq!(ex.stats.skipped, 2);
        assert_eq!(ex.stats.wakeup_lateness.len(), 2);
        assert!(ex.stats.wakeup_lateness.min() >= 3_000_000);

        // A sample after the end (a stall at the last slot): the remaining slots are skipped
        // and none is released past the grid, so releases + skipped stay the due releases.
        let mut ex = Executive::new(s);
        assert!(ex.take_slot(at(0, 100), lead).is_some());
        assert!(ex.take_slot(at(25, 0), lead).is_none());
        // One slot released (slot 0), every other one skipped.
        assert_eq!(1 + ex.stats.skipped, s.due_releases());
        assert_eq!(ex.next_index(), s.due_releases());
    }

    #[test]
    fn join_grid_skips_the_past() {
        let s = schedule(1_000_000, 100, Overrun::Skip);
        let mut ex = Executive::new(s);
        ex.join_grid_at(s.release_ns(0) + 10_500_000);
        assert_eq!(ex.next_index(), 11);
    }
}
