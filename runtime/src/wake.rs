//! When a tool that forwards samples wakes (a bridge, in real time). Not on a fixed poll
//! (DESIGN.md, "Time"): the samples come from a loop of known period and arrive at a steady
//! phase of that period, so the tool sleeps until the sample it waits for should be on the
//! bus, gives it a margin, and looks; the loops make no call for it (no notify on the
//! publisher's side, no topic of theirs read more often). Its wake-ups still come in phase
//! with the loops the same samples release, which on a 2-vCPU host raised the loops'
//! response p99 in a split run (bench/README.md, "The loops' timing with the waking
//! bridges").

/// The phase of a topic's stamps on its producer's period, followed as the samples come, and
/// how long a tool gives a sample after its expected arrival.
#[derive(Debug, Clone, Copy)]
pub struct Arrivals {
    period_ns: u64,
    phase_ns: Option<u64>,
    /// After a sample's expected arrival, how long the tool gives it before it looks [ns]:
    /// the spread of the producer's stamps around their phase (its wake-up lateness and
    /// response) and the tool's own wake-up lateness.
    margin_ns: u64,
    /// How soon it looks again when the sample it woke for is not there yet [ns].
    retry_ns: u64,
}

impl Arrivals {
    /// Samples published every `period_ns` (0: unknown; the tool then waits its cap), looked
    /// for `margin_ns` after their expected arrival and every `retry_ns` after that.
    pub fn new(period_ns: u64, margin_ns: u64, retry_ns: u64) -> Self {
        Self {
            period_ns,
            phase_ns: None,
            margin_ns,
            retry_ns: retry_ns.max(1),
        }
    }

    /// Takes a sample stamped `stamp_ns`: the phase moves half the way to a later one and a
    /// sixteenth of the way to an earlier one, along the shorter way round the period. It
    /// follows the late side of the stamps' spread (waking for a sample that is not there
    /// yet costs a wake-up; waking a little after it costs only latency), and forgets a
    /// single late sample within a few dozen.
    pub fn observe(&mut self, stamp_ns: u64) {
        let p = self.period_ns;
        if p == 0 {
            return;
        }
        let x = stamp_ns % p;
        self.phase_ns = Some(match self.phase_ns {
            None => x,
            Some(ph) => {
                let (p, mut d) = (p as i64, x as i64 - ph as i64);
                if d > p / 2 {
                    d -= p;
                } else if d <= -p / 2 {
                    d += p;
                }
                let step = if d > 0 { d / 2 } else { d / 16 };
                (ph as i64 + step).rem_euclid(p) as u64
            }
        });
    }

    /// When the first sample stamped at or after `t_ns` is expected.
    pub fn expected(&self, t_ns: u64) -> Option<u64> {
        let (p, ph) = (self.period_ns, self.phase_ns?);
        if p == 0 {
            return None;
        }
        let at = t_ns - t_ns % p + ph;
        Some(if at >= t_ns { at } else { at + p })
    }

    /// How long to sleep at `now_ns` for the first sample stamped at or after `due_ns` (None:
    /// nothing is awaited), at most `cap_ns`. Before any sample came the tool waits `cap_ns`;
    /// once the awaited one is late it looks every `retry_ns` for a period, then less often
    /// the later it is (the topic stopped: a fault, the producer's end).
    pub fn wait_ns(&self, due_ns: Option<u64>, now_ns: u64, cap_ns: u64) -> u64 {
        let Some(due) = due_ns else { return cap_ns };
        let Some(at) = self.expected(due.max(1)).map(|a| a + self.margin_ns) else {
            return cap_ns;
        };
        if at > now_ns {
            return (at - now_ns).min(cap_ns);
        }
        // Late: every `retry_ns` for four margins (a producer's ordinary lateness), then
        // backing off with the lateness (a quarter of it: a late or stopped topic costs a few
        // wake-ups, and one that resumes waits at most a quarter of its gap), up to the cap.
        let late = now_ns - at;
        if late <= (4 * self.margin_ns).max(self.retry_ns) {
            self.retry_ns.min(cap_ns)
        } else {
            (late / 4).clamp(self.retry_ns, cap_ns)
        }
    }

    /// How long to sleep at `now_ns` for the sample after the one stamped `last_ns` (None:
    /// none came yet), at most `cap_ns`: the first stamped half a period or more after it
    /// (the phase follows the late side of the spread, so the slot "at or after the last
    /// stamp" may be the last sample's own).
    pub fn wait_after_ns(&self, last_ns: Option<u64>, now_ns: u64, cap_ns: u64) -> u64 {
        self.wait_ns(
            last_ns.map(|t| t + (self.period_ns / 2).max(1)),
            now_ns,
            cap_ns,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const MARGIN_NS: u64 = 100_000;
    const RETRY_NS: u64 = 50_000;

    #[test]
    fn the_phase_goes_half_way_to_a_late_stamp_and_a_sixteenth_to_an_early_one() {
        let mut a = Arrivals::new(MS, MARGIN_NS, RETRY_NS);
        assert_eq!(a.expected(5 * MS), None, "no sample yet");
        for k in 0..10 {
            a.observe(1_000 * MS + k * MS + 40_000);
        }
        assert_eq!(a.phase_ns, Some(40_000));
        // Due at 5 ms: the sample stamped 5.04 ms; due at 5.05 ms: the one a period later.
        assert_eq!(a.expected(5 * MS), Some(5 * MS + 40_000));
        assert_eq!(a.expected(5 * MS + 50_000), Some(6 * MS + 40_000));
        a.observe(2_000 * MS + 120_000);
        assert_eq!(a.phase_ns, Some(40_000 + 80_000 / 2));
        a.observe(2_001 * MS + 80_000 - 160_000);
        assert_eq!(a.phase_ns, Some(80_000 - 160_000 / 16));
        // Across the period's end: a stamp just before a multiple pulls the phase back
        // the short way round, not forward by most of a period.
        let mut b = Arrivals::new(MS, MARGIN_NS, RETRY_NS);
        b.observe(10_000);
        b.observe(3 * MS - 310_000);
        assert_eq!(b.phase_ns, Some(MS - 10_000));
    }

    #[test]
    fn the_bridge_sleeps_to_the_due_sample_then_retries_then_falls_back() {
        let mut a = Arrivals::new(MS, MARGIN_NS, RETRY_NS);
        let cap = 10 * MS;
        assert_eq!(
            a.wait_ns(Some(50 * MS), 40 * MS, cap),
            cap,
            "no sample seen yet"
        );
        a.observe(40 * MS + 30_000);
        // A message due at 50 ms: its sample comes at 50.03 ms, looked for at 50.13 ms.
        assert_eq!(
            a.wait_ns(Some(50 * MS), 45 * MS, cap),
            5 * MS + 30_000 + MARGIN_NS
        );
        // Capped at the pass.
        assert_eq!(a.wait_ns(Some(80 * MS), 45 * MS, cap), cap);
        // Woken and the sample is not there yet: look again soon, for four margins.
        assert_eq!(a.wait_ns(Some(50 * MS), 50 * MS + 200_000, cap), RETRY_NS);
        assert_eq!(
            a.wait_ns(Some(50 * MS), 50 * MS + 130_000 + 4 * MARGIN_NS, cap),
            RETRY_NS
        );
        // Later: a quarter of the lateness (the state stopped, or the plant is late), up to
        // the pass.
        assert_eq!(
            a.wait_ns(Some(50 * MS), 52 * MS + 130_000, cap),
            (2 * MS) / 4
        );
        assert_eq!(a.wait_ns(Some(50 * MS), 95 * MS, cap), cap);
        // No stream on.
        assert_eq!(a.wait_ns(None, 45 * MS, cap), cap);
        // The sample after one stamped 45.06 ms (later than the phase): the next period's,
        // not the slot of 45.03 ms that is already past.
        a.observe(45 * MS + 60_000);
        assert_eq!(a.phase_ns, Some(45_000));
        assert_eq!(
            a.wait_after_ns(Some(45 * MS + 60_000), 45 * MS + 70_000, cap),
            MS + 45_000 - 70_000 + MARGIN_NS
        );
        assert_eq!(a.wait_after_ns(None, 45 * MS, cap), cap);
        // An unknown period (a producer without a rate): the pass.
        let u = Arrivals::new(0, MARGIN_NS, RETRY_NS);
        assert_eq!(u.wait_ns(Some(50 * MS), 45 * MS, cap), cap);
    }
}
