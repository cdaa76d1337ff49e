//! When the bridge wakes in real time. Not on a fixed pass (DESIGN.md, "Time"): a message is
//! due at the first state sample stamped at or after its slot, and the state comes from a
//! loop of known period whose samples arrive at a steady phase of that period; the bridge
//! sleeps until that sample should be on the bus (or a datagram comes), so a message leaves
//! within about `MARGIN_NS` of its sample and the loops pay nothing for it (no notify on
//! the plant's side).

/// After a sample's expected arrival, how long the bridge gives it before it looks [ns]:
/// the spread of the plant's stamps around their phase (its wake-up lateness and response,
/// tens of microseconds here) with room.
pub(super) const MARGIN_NS: u64 = 100_000;
/// How soon it looks again when the sample it woke for is not there yet [ns].
pub(super) const RETRY_NS: u64 = 100_000;

/// The phase of the state samples' stamps on their producer's period, followed as they
/// come.
#[derive(Debug, Clone, Copy)]
pub(super) struct Arrivals {
    period_ns: u64,
    phase_ns: Option<u64>,
}

impl Arrivals {
    /// Samples published every `period_ns` (0: unknown; the bridge then waits its pass).
    pub(super) fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            phase_ns: None,
        }
    }

    /// Takes a sample stamped `stamp_ns`: the phase moves an eighth of the way to it, along
    /// the shorter way round the period (a late sample moves it little).
    pub(super) fn observe(&mut self, stamp_ns: u64) {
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
                (ph as i64 + d / 8).rem_euclid(p) as u64
            }
        });
    }

    /// When the first sample stamped at or after `t_ns` is expected.
    pub(super) fn expected(&self, t_ns: u64) -> Option<u64> {
        let (p, ph) = (self.period_ns, self.phase_ns?);
        if p == 0 {
            return None;
        }
        let at = t_ns - t_ns % p + ph;
        Some(if at >= t_ns { at } else { at + p })
    }

    /// How long to sleep at `now_ns` for a message due at the first sample stamped at or
    /// after `due_ns` (None: no stream is on), at most `cap_ns`. Before any sample came, or
    /// once the due sample is more than a period late (the state stopped: a fault, the
    /// plant's end), the bridge falls back to `cap_ns`.
    pub(super) fn wait_ns(&self, due_ns: Option<u64>, now_ns: u64, cap_ns: u64) -> u64 {
        let Some(due) = due_ns else { return cap_ns };
        let Some(at) = self.expected(due.max(1)).map(|a| a + MARGIN_NS) else {
            return cap_ns;
        };
        if at > now_ns {
            (at - now_ns).min(cap_ns)
        } else if now_ns - at <= self.period_ns.max(RETRY_NS) {
            RETRY_NS.min(cap_ns)
        } else {
            cap_ns
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_phase_is_that_of_the_stamps_and_a_late_one_moves_it_an_eighth() {
        let mut a = Arrivals::new(MS);
        assert_eq!(a.expected(5 * MS), None, "no sample yet");
        for k in 0..10 {
            a.observe(1_000 * MS + k * MS + 40_000);
        }
        assert_eq!(a.phase_ns, Some(40_000));
        // Due at 5 ms: the sample stamped 5.04 ms; due at 5.05 ms: the one a period later.
        assert_eq!(a.expected(5 * MS), Some(5 * MS + 40_000));
        assert_eq!(a.expected(5 * MS + 50_000), Some(6 * MS + 40_000));
        a.observe(2_000 * MS + 120_000);
        assert_eq!(a.phase_ns, Some(40_000 + 80_000 / 8));
        // Across the period's end: a stamp just before a multiple pulls the phase back
        // the short way round, not forward by most of a period.
        let mut b = Arrivals::new(MS);
        b.observe(10_000);
        b.observe(3 * MS - 150_000);
        assert_eq!(b.phase_ns, Some(MS - 10_000));
    }

    #[test]
    fn the_bridge_sleeps_to_the_due_sample_then_retries_then_falls_back() {
        let mut a = Arrivals::new(MS);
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
        // Woken and the sample is not there yet: look again soon.
        assert_eq!(a.wait_ns(Some(50 * MS), 50 * MS + 200_000, cap), RETRY_NS);
        // More than a period late: the state stopped; the pass again.
        assert_eq!(a.wait_ns(Some(50 * MS), 52 * MS, cap), cap);
        // No stream on.
        assert_eq!(a.wait_ns(None, 45 * MS, cap), cap);
        // An unknown period (a producer without a rate): the pass.
        let u = Arrivals::new(0);
        assert_eq!(u.wait_ns(Some(50 * MS), 45 * MS, cap), cap);
    }
}
