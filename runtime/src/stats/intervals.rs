//! Per-second interval histograms: a loop's `.hlog` grows by one interval per second per
//! metric while the loop runs, so a process killed by SIGKILL leaves everything up to its last
//! full second, and a report can show when a tail happened.
//!
//! The real-time thread records every value twice: into the run-total histogram (as before)
//! and into the current interval histogram of its tag, one of two buffers. Once a second,
//! after a release, it hands the filled buffer to a writer thread and goes on in the other
//! one; the handover is one atomic store, with no allocation, lock or system call on the
//! real-time thread. The writer thread (spawned before the process takes its real-time
//! priority and core, so it runs SCHED_OTHER anywhere) encodes the buffer as interval-log
//! lines (HdrHistogram V2 + deflate, the crate's own writer), appends and flushes them, clears
//! the buffer and gives it back. If it has not given the buffer back by the next second, that
//! interval simply runs on to the one after. At the end the loop appends, per tag, the rest
//! of its run-total histogram (the total minus every interval written), so the intervals of a
//! tag always sum to its run total.

use crate::stats::{new_histogram, StatsFileError};
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;
use std::cell::UnsafeCell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

/// Interval length [ns].
pub const INTERVAL_NS: u64 = 1_000_000_000;

struct Shared {
    /// Per tag, the two interval buffers.
    bufs: Vec<[UnsafeCell<Histogram<u64>>; 2]>,
    tags: Vec<String>,
    /// The buffer the real-time thread records into.
    active: AtomicUsize,
    /// 0: the writer holds no buffer; b + 1: buffer b is the writer's to write and clear.
    pending: AtomicUsize,
    /// The pending interval's start and end [ns, CLOCK_MONOTONIC or the run's clock].
    start_ns: AtomicU64,
    end_ns: AtomicU64,
    stop: AtomicBool,
    /// Intervals written (one per handover).
    written: AtomicU64,
}

// SAFETY: buffer `b` of every tag is touched only by the real-time thread while
// `active == b`, and only by the writer while `pending == b + 1`; the real-time thread hands a
// buffer over (Release) only when `pending == 0` (Acquire), after switching `active` away
// from it, and the writer gives it back (Release) after its last access.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

/// Records into one tag's current interval (held by the real-time thread's histograms'
/// owners: the executive's stats, an input's stats).
#[derive(Clone)]
pub struct Rec {
    shared: Arc<Shared>,
    tag: usize,
}

impl Rec {
    /// Records `v` into the current interval of this tag (real-time thread only).
    #[inline]
    pub fn record(&self, v: u64) {
        let a = self.shared.active.load(Ordering::Relaxed);
        // SAFETY: the active buffer belongs to the real-time thread (see `Shared`).
        unsafe { (*self.shared.bufs[self.tag][a].get()).saturating_record(v) };
    }
}

/// The real-time side of a loop's interval log.
pub struct IntervalLog {
    shared: Arc<Shared>,
    path: PathBuf,
    next_ns: u64,
    start_ns: u64,
    /// Simulated time (lockstep): wait for the writer rather than let an interval run on,
    /// and wake it at each handover.
    wait: bool,
    writer: Option<std::thread::JoinHandle<Result<Vec<Histogram<u64>>, StatsFileError>>>,
}

impl IntervalLog {
    /// Creates `path` with its header and starts the writer thread, for `tags` (the
    /// executive's and the inputs' metrics). Call before the process takes its real-time
    /// settings, so that the writer thread does not inherit them.
    pub fn create(path: &Path, comment: &str, tags: &[String]) -> Result<Self, StatsFileError> {
        let werr = |e: String| StatsFileError::Format {
            path: path.display().to_string(),
            what: e,
        };
        let mut header = Vec::new();
        let mut ser = V2DeflateSerializer::new();
        IntervalLogWriterBuilder::new()
            .add_comment(comment)
            .add_comment("one interval per second per tag; a tag's intervals sum to its run total")
            .with_base_time(std::time::SystemTime::UNIX_EPOCH)
            .with_max_value_divisor(1.0)
            .begin_log_with(&mut header, &mut ser)
            .map_err(|e| werr(e.to_string()))?;
        std::fs::write(path, header).map_err(|source| StatsFileError::Write {
            path: path.display().to_string(),
            source,
        })?;
        for t in tags {
            Tag::new(t).ok_or_else(|| werr(format!("bad tag {t:?}")))?;
        }
        let shared = Arc::new(Shared {
            bufs: tags
                .iter()
                .map(|_| {
                    [
                        UnsafeCell::new(new_histogram()),
                        UnsafeCell::new(new_histogram()),
                    ]
                })
                .collect(),
            tags: tags.to_vec(),
            active: AtomicUsize::new(0),
            pending: AtomicUsize::new(0),
            start_ns: AtomicU64::new(0),
            end_ns: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            written: AtomicU64::new(0),
        });
        let s = shared.clone();
        let p = path.to_path_buf();
        let writer = std::thread::Builder::new()
            .name("hlog-writer".into())
            .spawn(move || write_loop(&s, &p))
            .map_err(|e| werr(format!("cannot start the interval writer: {e}")))?;
        Ok(Self {
            shared,
            path: path.to_path_buf(),
            next_ns: u64::MAX,
            start_ns: 0,
            wait: false,
            writer: Some(writer),
        })
    }

    /// The recorder of tag `i` (in the order given to `create`).
    pub fn rec(&self, i: usize) -> Rec {
        Rec {
            shared: self.shared.clone(),
            tag: i,
        }
    }

    /// For simulated time, which runs faster than the writer: a handover waits for the
    /// writer to give the last buffer back, so that every interval is exactly one simulated
    /// second (lockstep is not real-time; its intervals must be reproducible).
    pub fn wait_for_writer(&mut self) {
        self.wait = true;
    }

    /// Starts the first interval at `now_ns`.
    pub fn start(&mut self, now_ns: u64) {
        self.start_ns = now_ns;
        self.next_ns = now_ns.saturating_add(INTERVAL_NS);
    }

    /// After a release: hands the current interval to the writer once a second (real-time
    /// safe: atomics only). A writer still busy with the last one lets this one run on.
    #[inline]
    pub fn tick(&mut self, now_ns: u64) {
        if now_ns < self.next_ns {
            return;
        }
        let s = &self.shared;
        while self.wait && s.pending.load(Ordering::Acquire) != 0 {
            std::thread::yield_now();
        }
        if s.pending.load(Ordering::Acquire) != 0 {
            self.next_ns = now_ns.saturating_add(INTERVAL_NS / 10);
            return;
        }
        let a = s.active.load(Ordering::Relaxed);
        s.active.store(1 - a, Ordering::Relaxed);
        s.start_ns.store(self.start_ns, Ordering::Relaxed);
        s.end_ns.store(now_ns, Ordering::Relaxed);
        s.pending.store(a + 1, Ordering::Release);
        if self.wait {
            // Simulated seconds pass in milliseconds: the writer must not sleep out its
            // poll period on each. (Real time lets it poll: no wake-up syscall there.)
            if let Some(w) = &self.writer {
                w.thread().unpark();
            }
        }
        self.start_ns = now_ns;
        self.next_ns = now_ns.saturating_add(INTERVAL_NS);
    }

    /// Intervals handed over so far.
    pub fn intervals_written(&self) -> u64 {
        self.shared.written.load(Ordering::Relaxed)
    }

    /// Stops the writer after its last interval and appends, per tag, the rest of its run
    /// total (`totals`, by tag, in order; extra tags the intervals did not cover get their
    /// whole total), from the last handover to `end_ns`. Call after the last release.
    pub fn finish(
        mut self,
        totals: &[(&str, &Histogram<u64>)],
        end_ns: u64,
    ) -> Result<(), StatsFileError> {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(w) = &self.writer {
            w.thread().unpark();
        }
        let written = match self.writer.take().map(|w| w.join()) {
            Some(Ok(r)) => r?,
            _ => {
                return Err(StatsFileError::Format {
                    path: self.path.display().to_string(),
                    what: "the interval writer thread panicked".into(),
                })
            }
        };
        let mut lines = Vec::new();
        let mut ser = V2DeflateSerializer::new();
        let werr = |e: String| StatsFileError::Format {
            path: self.path.display().to_string(),
            what: e,
        };
        {
            let mut w = IntervalLogWriterBuilder::new()
                .with_max_value_divisor(1.0)
                .begin_log_with(&mut lines, &mut ser)
                .map_err(|e| werr(e.to_string()))?;
            let start = std::time::Duration::from_nanos(self.start_ns);
            let dur = std::time::Duration::from_nanos(end_ns.saturating_sub(self.start_ns));
            for (tag, total) in totals {
                let rest = match self.shared.tags.iter().position(|t| t == tag) {
                    Some(i) => {
                        let mut r = (*total).clone();
                        r.subtract(&written[i])
                            .map_err(|e| werr(format!("{tag}: {e:?}")))?;
                        r
                    }
                    None => (*total).clone(),
                };
                if rest.is_empty() {
                    continue;
                }
                let t = Tag::new(tag).ok_or_else(|| werr(format!("bad tag {tag:?}")))?;
                w.write_histogram(&rest, start, dur, Some(t))
                    .map_err(|e| werr(format!("{e:?}")))?;
            }
        }
        append(&self.path, &lines)
    }
}

impl Drop for IntervalLog {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

fn append(path: &Path, bytes: &[u8]) -> Result<(), StatsFileError> {
    let werr = |source| StatsFileError::Write {
        path: path.display().to_string(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(werr)?;
    f.write_all(bytes).map_err(werr)?;
    f.flush().map_err(werr)
}

/// The writer thread: waits for handovers, writes them, returns what it wrote per tag.
fn write_loop(s: &Shared, path: &Path) -> Result<Vec<Histogram<u64>>, StatsFileError> {
    crate::alloc::leave_real_time_thread();
    let mut written: Vec<Histogram<u64>> = s.tags.iter().map(|_| new_histogram()).collect();
    let mut ser = V2DeflateSerializer::new();
    let mut lines = Vec::new();
    loop {
        let p = s.pending.load(Ordering::Acquire);
        if p == 0 {
            if s.stop.load(Ordering::Acquire) {
                return Ok(written);
            }
            // Polls every 20 ms; in lockstep the handover unparks it at once.
            std::thread::park_timeout(std::time::Duration::from_millis(20));
            continue;
        }
        let b = p - 1;
        let start = std::time::Duration::from_nanos(s.start_ns.load(Ordering::Relaxed));
        let end = s.end_ns.load(Ordering::Relaxed);
        let dur =
            std::time::Duration::from_nanos(end.saturating_sub(s.start_ns.load(Ordering::Relaxed)));
        lines.clear();
        let werr = |e: String| StatsFileError::Format {
            path: path.display().to_string(),
            what: e,
        };
        {
            let mut w = IntervalLogWriterBuilder::new()
                .with_max_value_divisor(1.0)
                .begin_log_with(&mut lines, &mut ser)
                .map_err(|e| werr(e.to_string()))?;
            for (i, tag) in s.tags.iter().enumerate() {
                // SAFETY: buffer b is the writer's while pending == b + 1 (see `Shared`).
                let h = unsafe { &mut *s.bufs[i][b].get() };
                if h.is_empty() {
                    continue;
                }
                let t = Tag::new(tag).ok_or_else(|| werr(format!("bad tag {tag:?}")))?;
                w.write_histogram(h, start, dur, Some(t))
                    .map_err(|e| werr(format!("{e:?}")))?;
                written[i]
                    .add(&*h)
                    .map_err(|e| werr(format!("{tag}: {e:?}")))?;
                h.reset();
            }
        }
        let r = append(path, &lines);
        s.written.fetch_add(1, Ordering::Relaxed);
        s.pending.store(0, Ordering::Release);
        r?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::read_interval_series;

    const S: u64 = INTERVAL_NS;

    fn wait_for(log: &IntervalLog, n: u64) {
        let t0 = std::time::Instant::now();
        while log.intervals_written() < n {
            assert!(t0.elapsed().as_secs() < 20, "the writer did not write");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    #[test]
    fn each_second_is_an_interval_and_the_intervals_sum_to_the_total() {
        let dir = std::env::temp_dir().join(format!("fl-intervals-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.hlog");
        let tags = vec!["a".to_string(), "b".to_string()];
        let mut log = IntervalLog::create(&path, "test", &tags).unwrap();
        let (ra, rb) = (log.rec(0), log.rec(1));
        let (mut ta, mut tb) = (new_histogram(), new_histogram());
        let mut extra = new_histogram();
        log.start(10 * S);
        // Three seconds, then half of a fourth: second k records 100 (k + 1) values of
        // 1000 (k + 1) ns in `a`, and one value of 7 ns in `b` in the first second only.
        for k in 0..4u64 {
            let n = if k == 3 { 50 } else { 100 * (k + 1) };
            for _ in 0..n {
                ra.record(1000 * (k + 1));
                ta.record(1000 * (k + 1)).unwrap();
            }
            if k == 0 {
                rb.record(7);
                tb.record(7).unwrap();
            }
            extra.record(5).unwrap();
            if k < 3 {
                log.tick((11 + k) * S);
                wait_for(&log, k + 1);
            }
        }
        // A value in the total alone (recorded before the log existed): it lands in the rest.
        ta.record(3).unwrap();
        log.finish(&[("a", &ta), ("b", &tb), ("law", &extra)], 13 * S + S / 2)
            .unwrap();
        let series = read_interval_series(&path).unwrap();
        let a = &series["a"];
        // Three full seconds and the rest (the half second and the value before the log).
        assert_eq!(a.len(), 4);
        for (k, (start, dur, h)) in a.iter().take(3).enumerate() {
            assert_eq!(*start, 10.0 + k as f64);
            assert_eq!(*dur, 1.0);
            assert_eq!(h.len(), 100 * (k as u64 + 1));
            let v = 1000 * (k as u64 + 1);
            assert!(h.equivalent(h.max(), v) && h.equivalent(h.min(), v));
        }
        assert_eq!((a[3].0, a[3].1, a[3].2.len()), (13.0, 0.5, 51));
        let sum = a.iter().fold(new_histogram(), |mut s, (_, _, h)| {
            s.add(h).unwrap();
            s
        });
        assert_eq!(sum, ta);
        // An empty interval is not written; a tag the intervals did not cover gets its total.
        assert_eq!(series["b"].len(), 1);
        assert_eq!(series["law"].len(), 1);
        assert_eq!(series["law"][0].2.len(), 4);
        // What the standard reader (the crate's, summed per tag) gives is the totals.
        let totals = crate::stats::read_interval_log(&path).unwrap();
        assert_eq!(totals["a"], ta);
        assert_eq!(totals["b"], tb);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_busy_writer_lets_the_interval_run_on() {
        let dir = std::env::temp_dir().join(format!("fl-intervals-busy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.hlog");
        let mut log = IntervalLog::create(&path, "test", &["a".to_string()]).unwrap();
        let r = log.rec(0);
        let mut total = new_histogram();
        log.start(0);
        r.record(1);
        total.record(1).unwrap();
        // Two handovers in a row: the second finds the first not yet given back (the writer
        // polls every 20 ms) and does not hand over; its values stay in the current interval.
        log.tick(S);
        r.record(2);
        total.record(2).unwrap();
        log.tick(2 * S);
        wait_for(&log, 1);
        log.finish(&[("a", &total)], 3 * S).unwrap();
        let a = &read_interval_series(&path).unwrap()["a"];
        assert_eq!(a.len(), 2);
        assert_eq!((a[0].0, a[0].1, a[0].2.len()), (0.0, 1.0, 1));
        // The rest: from the one handover to the end, both later values.
        assert_eq!((a[1].0, a[1].1, a[1].2.len()), (1.0, 2.0, 1));
        std::fs::remove_dir_all(&dir).ok();
    }
}
