//! The `slow` process fault: the law of the target loop spins `extra_us` more per release
//! inside the fault's window, and books on how many releases it did, from when.

use std::collections::BTreeMap;
use std::path::Path;

use super::{Bandwidth, Loop, NodeError};
use crate::config::{LoopConfig, Resolved};
use crate::fault::FaultKind;
use crate::periodic::Release;

/// A law slowed by `slow` faults: it spins the extra time per release inside the windows.
pub(super) struct Slowed {
    inner: Box<dyn Loop>,
    w: SlowWindows,
    releases_slowed: u64,
}

/// The `slow` faults aimed at one loop.
pub(super) struct SlowWindows {
    /// (start, end, extra) [ns, the run's time base] of each slow fault.
    windows: Vec<(u64, u64, u64)>,
    /// Per window: its fault's name, the releases it slowed, the first one's time [ns].
    booked: Vec<(String, u64, u64)>,
    /// The run's time zero [ns] (the epoch, or 0 in lockstep).
    base_ns: u64,
}

impl Slowed {
    /// The slow faults of the run aimed at `lp`, timed from `base_ns` (the run's time
    /// zero); None when there are none.
    pub(super) fn windows(
        resolved: &Resolved,
        lp: &LoopConfig,
        base_ns: u64,
    ) -> Option<SlowWindows> {
        let faults: Vec<&crate::fault::FaultConfig> = resolved
            .set
            .faults
            .iter()
            .filter(|f| f.kind == FaultKind::Slow && f.target.as_deref() == Some(lp.name.as_str()))
            .collect();
        if faults.is_empty() {
            return None;
        }
        let at = |s: f64| {
            if s.is_finite() {
                base_ns + (s * 1e9) as u64
            } else {
                u64::MAX
            }
        };
        Some(SlowWindows {
            windows: faults
                .iter()
                .map(|f| (at(f.start_s), at(f.end_s()), f.extra_us.unwrap_or(0) * 1000))
                .collect(),
            booked: faults.iter().map(|f| (f.label(), 0, 0)).collect(),
            base_ns,
        })
    }

    pub(super) fn new(inner: Box<dyn Loop>, w: SlowWindows) -> Self {
        Slowed {
            inner,
            w,
            releases_slowed: 0,
        }
    }
}

impl Loop for Slowed {
    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        let t = crate::lockstep::time_ns();
        for (&(a, b, extra), book) in self.w.windows.iter().zip(self.w.booked.iter_mut()) {
            if t >= a && t < b {
                crate::clock::spin_for(extra);
                self.releases_slowed += 1;
                if book.1 == 0 {
                    book.2 = t;
                }
                book.1 += 1;
            }
        }
        self.inner.step(rel)
    }
    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        self.inner.counters(out);
        out.insert("fault.releases_slowed".into(), self.releases_slowed as f64);
        // Per fault, for the Faults table: carried out on how many releases, from when.
        for (name, n, first) in &self.w.booked {
            out.insert(format!("fault.{name}.releases_slowed"), *n as f64);
            if *n > 0 {
                let at = first.saturating_sub(self.w.base_ns) as f64 * 1e-9;
                out.insert(format!("fault.{name}.first_s.min"), at);
            }
        }
    }
    fn histograms(&self) -> Vec<(&'static str, &hdrhistogram::Histogram<u64>)> {
        self.inner.histograms()
    }
    fn attach_intervals(&mut self, rec: &dyn Fn(&str) -> Option<crate::stats::intervals::Rec>) {
        self.inner.attach_intervals(rec)
    }
    fn finish(&mut self, run_dir: &Path) -> Result<(), NodeError> {
        self.inner.finish(run_dir)
    }
    fn bandwidths(&self) -> Vec<Bandwidth> {
        self.inner.bandwidths()
    }
    fn design_warnings(&self) -> Vec<String> {
        self.inner.design_warnings()
    }
}
