//! Timing statistics of a loop: preallocated HdrHistograms, snapshots, interval logs and the
//! JSON summary each loop leaves in the run directory.
//!
//! Histograms hold nanoseconds from 1 ns to 60 s at 3 significant digits; values beyond the
//! top are clamped (`saturating_record`), so recording never allocates or fails. At exit each
//! loop writes `<loop>.hlog` (HdrHistogram interval log, V2 + deflate, one interval per metric
//! covering the whole run, the metric name as the tag) and `<loop>.json` (the summary below).

pub mod intervals;

use base64::Engine;
use hdrhistogram::serialization::interval_log::{
    IntervalLogIterator, IntervalLogWriterBuilder, LogEntry, Tag,
};
use hdrhistogram::serialization::{Deserializer, V2DeflateSerializer};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

use crate::rt::RtGrant;

/// Highest value a histogram tracks [ns]: 60 s.
pub const HIGHEST_NS: u64 = 60_000_000_000;

/// A new empty nanosecond histogram (1 ns .. 60 s, 3 significant digits).
pub fn new_histogram() -> Histogram<u64> {
    // The bounds are constants that satisfy hdrhistogram's preconditions.
    Histogram::new_with_bounds(1, HIGHEST_NS, 3).expect("constant histogram bounds are valid")
}

/// Per-loop timing histograms and counters, filled by the executive.
pub struct LoopStats {
    /// Release time to wake-up [ns] (what cyclictest measures), for every release of the
    /// grid: a release skipped after an overrun enters with the lateness it would have had
    /// (from its release time to the moment the loop was free again), so the count is the
    /// grid's and a stall shows in the tail (no coordinated omission).
    pub wakeup_lateness: Histogram<u64>,
    /// Wake-up to the end of the law's step [ns] (executed releases only: a skipped one did
    /// no work).
    pub execution: Histogram<u64>,
    /// Release time to outputs published [ns], every release of the grid as for
    /// `wakeup_lateness` (a skipped release's response is at least its lateness).
    pub response: Histogram<u64>,
    /// `wakeup_lateness` of the executed releases alone (uncorrected).
    pub wakeup_lateness_executed: Histogram<u64>,
    /// `response` of the executed releases alone (uncorrected).
    pub response_executed: Histogram<u64>,
    /// Releases executed.
    pub releases: u64,
    /// Releases skipped after overruns (policy `skip`).
    pub skipped: u64,
    /// Responses later than the deadline.
    pub deadline_misses: u64,
    /// The per-second intervals of the five histograms above, in their order (see
    /// `intervals`); None when the loop keeps run totals only.
    pub intervals: Option<[crate::stats::intervals::Rec; 5]>,
}

/// Tags of `LoopStats`' histograms in a loop's interval log, in the order of
/// `LoopStats::intervals`.
pub const LOOP_TAGS: [&str; 5] = [
    "wakeup_lateness",
    "execution",
    "response",
    "wakeup_lateness_executed",
    "response_executed",
];

impl Default for LoopStats {
    fn default() -> Self {
        Self {
            wakeup_lateness: new_histogram(),
            execution: new_histogram(),
            response: new_histogram(),
            wakeup_lateness_executed: new_histogram(),
            response_executed: new_histogram(),
            releases: 0,
            skipped: 0,
            deadline_misses: 0,
            intervals: None,
        }
    }
}

/// Statistics of one input (a subscriber): age at use and sequence bookkeeping.
pub struct InputStats {
    /// Topic name.
    pub topic: String,
    /// Age of the sample when the loop used it: now - stamp_ns [ns].
    pub age: Histogram<u64>,
    /// Samples received.
    pub received: u64,
    /// Sequence numbers missing between consecutive samples (`superseded` + `lost`).
    pub gaps: u64,
    /// Of the gaps, samples a newer one replaced in the latest-value buffer before the
    /// reader's next read: expected whenever the reader is slower than the writer.
    pub superseded: u64,
    /// Of the gaps, samples the reader should have had: on a latest-value topic, those that
    /// by the producer's timing were published before one of its reads that did not get them
    /// (it got an older sample or nothing: lost, or published late); on a queue, every one.
    /// The `gap` detector counts these.
    pub lost: u64,
    /// The topic keeps only its newest sample (depth 1): missing samples may be superseded.
    pub latest_value: bool,
    /// The producer's period [ns]: it publishes at most one sample per period, which bounds
    /// when a missing sample can have been published (0 = unknown: none counts as lost).
    pub producer_period_ns: u64,
    /// Start of the read in progress and of the one before it [ns, the run's clock].
    pub read_ns: u64,
    pub prev_read_ns: u64,
    /// Stamp of the sample with `last_seq`.
    pub last_seq_stamp_ns: u64,
    /// Samples whose seq equals the previous one.
    pub duplicates: u64,
    /// Samples whose seq is below the previous one.
    pub reordered: u64,
    /// Samples used while older than `max_age_ns`.
    pub stale: u64,
    /// Reads that found nothing newer than what the loop already had.
    pub no_new_data: u64,
    /// First and last sequence number seen (0 before the first).
    pub first_seq: u64,
    pub last_seq: u64,
    /// Publish stamp of the newest sample received [ns].
    pub last_stamp_ns: u64,
    /// Samples whose checksum did not match (dropped, never used).
    pub corrupted: u64,
    /// Samples with a NaN or infinite float field (dropped, never used).
    pub non_finite: u64,
    /// New samples whose float payload equals the previous one bit for bit.
    pub repeated: u64,
    /// Samples with a float field outside the input's limits (dropped, never used).
    pub out_of_range: u64,
    /// Publisher instance of the newest sample, and how often it changed (restarts).
    pub last_instance: u32,
    pub publisher_restarts: u64,
    /// When each kind of fault was first detected, by `Detect` index [ns, 0 = never].
    pub first_detected_ns: [u64; DETECT_KINDS],
    /// Faults on this input's topic whose first detection is timed from their window.
    pub watches: Vec<Watch>,
    /// The per-second intervals of `age` (see `intervals`).
    pub age_interval: Option<crate::stats::intervals::Rec>,
}

/// The first detection of one fault's kind at or after its window opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watch {
    /// Index of the fault in the run's list (config faults, then live ones).
    pub fault: usize,
    /// `Detect` index; `NO_DETECTOR` for a live slot not yet given a fault.
    pub detect: u8,
    pub from_ns: u64,
    /// Detections after this do not count for the fault (its window's end plus a grace for
    /// late effects: a delayed sample, the next read).
    pub to_ns: u64,
    /// [ns, 0 = not yet]
    pub first_ns: u64,
    /// Detections in the window (samples; a gap counts its missing sequence numbers).
    pub count: u64,
}

/// `Watch::detect` of a live slot not yet in use.
pub const NO_DETECTOR: u8 = u8::MAX;

/// What a subscriber detects on an input (index into `first_detected_ns`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Detect {
    Gap = 0,
    Duplicate = 1,
    Reordered = 2,
    Stale = 3,
    Corrupted = 4,
    NonFinite = 5,
    /// A new sample with exactly the previous float payload (frozen data looks like this).
    Repeated = 6,
    /// A float field outside the input's limits.
    OutOfRange = 7,
}

impl Detect {
    /// The kind of index `i` (of `DETECT_NAMES`).
    pub fn from_index(i: usize) -> Detect {
        match i {
            0 => Detect::Gap,
            1 => Detect::Duplicate,
            2 => Detect::Reordered,
            3 => Detect::Stale,
            4 => Detect::Corrupted,
            5 => Detect::NonFinite,
            6 => Detect::Repeated,
            _ => Detect::OutOfRange,
        }
    }
}

/// Number of `Detect` kinds.
pub const DETECT_KINDS: usize = 8;
/// Their names, by index (the report and the fault ledger use them).
pub const DETECT_NAMES: [&str; DETECT_KINDS] = [
    "gap",
    "duplicate",
    "reordered",
    "stale",
    "corrupted",
    "non_finite",
    "repeated",
    "out_of_range",
];

/// What `InputStats::observe` made of a sample's sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqVerdict {
    /// Newer than anything before: use it.
    Fresh,
    /// The same seq again.
    Duplicate,
    /// Older than the newest seen: arrived out of order, not used.
    Old,
}

impl InputStats {
    /// Records a detection of `d` at `now_ns` (the first of each kind, and for every
    /// fault watching `d` whose window holds `now_ns`, its first and its count).
    #[inline]
    pub fn detected(&mut self, d: Detect, now_ns: u64) {
        self.detected_n(d, now_ns, 1);
    }

    /// As `detected`, for `n` samples at once (a sequence gap of n).
    #[inline]
    pub fn detected_n(&mut self, d: Detect, now_ns: u64, n: u64) {
        let slot = &mut self.first_detected_ns[d as usize];
        if *slot == 0 {
            *slot = now_ns.max(1);
        }
        for w in self.watches.iter_mut() {
            if w.detect == d as u8 && now_ns >= w.from_ns && now_ns < w.to_ns {
                if w.first_ns == 0 {
                    w.first_ns = now_ns.max(1);
                }
                w.count += n;
            }
        }
    }

    /// The count of every detector, by `Detect` index (the gap detector's is `lost`).
    pub fn counts(&self) -> [u64; DETECT_KINDS] {
        [
            self.lost,
            self.duplicates,
            self.reordered,
            self.stale,
            self.corrupted,
            self.non_finite,
            self.repeated,
            self.out_of_range,
        ]
    }

    /// Restarts the watches of fault `fault` from `from_ns`, same detectors (an armed fault
    /// switched on live).
    #[inline]
    pub fn restart_watch(&mut self, fault: usize, from_ns: u64, to_ns: u64) {
        for w in self.watches.iter_mut().filter(|w| w.fault == fault) {
            if w.from_ns != from_ns {
                w.from_ns = from_ns;
                w.to_ns = to_ns;
                w.first_ns = 0;
                w.count = 0;
            }
        }
    }

    /// Restarts the watches of fault `fault` from `from_ns` with detectors `d` (a live
    /// injection: its slot's watches, in order). Real-time safe: the slots exist.
    #[inline]
    pub fn rewatch(&mut self, fault: usize, d: [Option<Detect>; 2], from_ns: u64, to_ns: u64) {
        for (w, d) in self.watches.iter_mut().filter(|w| w.fault == fault).zip(d) {
            let detect = d.map_or(NO_DETECTOR, |d| d as u8);
            if w.from_ns != from_ns || w.detect != detect {
                *w = Watch {
                    fault,
                    detect,
                    from_ns,
                    to_ns,
                    first_ns: 0,
                    count: 0,
                };
            }
        }
    }

    /// Watches for the first detection of `d` at or after `from_ns` (a fault's window
    /// opening): readers that see natural gaps before a fault still time the fault's own.
    /// Call before the first release (it allocates).
    pub fn watch(&mut self, fault: usize, d: Option<Detect>, from_ns: u64, to_ns: u64) {
        self.watches.push(Watch {
            fault,
            detect: d.map_or(NO_DETECTOR, |d| d as u8),
            from_ns,
            to_ns,
            first_ns: 0,
            count: 0,
        });
    }

    /// Empty statistics for `topic`.
    pub fn new(topic: &str) -> Self {
        Self {
            topic: topic.to_string(),
            age: new_histogram(),
            received: 0,
            gaps: 0,
            superseded: 0,
            lost: 0,
            latest_value: false,
            producer_period_ns: 0,
            read_ns: 0,
            prev_read_ns: 0,
            last_seq_stamp_ns: 0,
            duplicates: 0,
            reordered: 0,
            stale: 0,
            no_new_data: 0,
            first_seq: 0,
            last_seq: 0,
            last_stamp_ns: 0,
            corrupted: 0,
            non_finite: 0,
            repeated: 0,
            out_of_range: 0,
            last_instance: 0,
            publisher_restarts: 0,
            first_detected_ns: [0; DETECT_KINDS],
            watches: vec![],
            age_interval: None,
        }
    }

    /// Books the sequence number and stamp of a newly received sample, not knowing what
    /// was swallowed before it (the stamps alone bound the loss).
    #[inline]
    pub fn observe(&mut self, seq: u64, stamp_ns: u64, now_ns: u64) -> SeqVerdict {
        self.observe_announced(seq, stamp_ns, now_ns, u64::MAX)
    }

    /// Books the sequence number and stamp of a newly received sample, before which
    /// `swallowed` samples were dropped on its way (announced in its header, and the ones
    /// this reader refused): of a gap on a latest-value topic, at most those are lost; the
    /// rest were sent and superseded before a read could see them.
    #[inline]
    pub fn observe_announced(
        &mut self,
        seq: u64,
        stamp_ns: u64,
        now_ns: u64,
        swallowed: u64,
    ) -> SeqVerdict {
        self.received += 1;
        self.last_stamp_ns = self.last_stamp_ns.max(stamp_ns);
        if self.first_seq == 0 {
            self.first_seq = seq;
        } else if seq == self.last_seq {
            self.duplicates += 1;
            self.detected(Detect::Duplicate, now_ns);
            return SeqVerdict::Duplicate;
        } else if seq < self.last_seq {
            self.reordered += 1;
            self.detected(Detect::Reordered, now_ns);
            return SeqVerdict::Old;
        } else if seq > self.last_seq + 1 {
            let missing = seq - self.last_seq - 1;
            let lost = if self.latest_value {
                // A sample is visible from just after its stamp: the next tick in lockstep,
                // a send's few microseconds in real time.
                let slack = if crate::lockstep::active() {
                    0
                } else {
                    LOST_SLACK_NS
                };
                let read = self.prev_read_ns.saturating_sub(slack);
                surely_lost(missing, stamp_ns, self.producer_period_ns, read)
                    .min(lost_between(
                        (self.last_seq, self.last_seq_stamp_ns),
                        (seq, stamp_ns),
                        read,
                    ))
                    .min(swallowed)
            } else {
                missing
            };
            self.gaps += missing;
            self.lost += lost;
            self.superseded += missing - lost;
            if lost > 0 {
                self.detected_n(Detect::Gap, now_ns, lost);
            }
        }
        self.last_seq = seq;
        self.last_seq_stamp_ns = stamp_ns;
        SeqVerdict::Fresh
    }

    /// Marks the start of a read at `now_ns` (a `latest` or `recv` call).
    #[inline]
    pub fn reading(&mut self, now_ns: u64) {
        self.prev_read_ns = self.read_ns;
        self.read_ns = now_ns;
    }
}

/// Publish-to-visible time allowed in real time before a sample counts as one a read should
/// have seen [ns].
pub const LOST_SLACK_NS: u64 = 50_000;

/// Of the sequence numbers strictly between `a` and `b` (seq, stamp), how many were
/// published before `read_ns` if their stamps were spread evenly between the two known ones.
/// Taken together with [`surely_lost`] (the smaller of the two counts): spreading alone
/// would call samples published after a stall of the producer lost, the period bound alone
/// samples it sent in quick succession while catching up after a late release.
#[inline]
pub fn lost_between(a: (u64, u64), b: (u64, u64), read_ns: u64) -> u64 {
    let (m, n) = (b.0 - a.0, b.0 - a.0 - 1);
    if n == 0 || read_ns <= a.1 {
        return 0;
    }
    if b.1 <= a.1 {
        return n;
    }
    // k in 1..=n with a.1 + k (b.1 - a.1) / m < read_ns: k < (read_ns - a.1) m / (b.1 - a.1).
    let num = (read_ns - a.1) as u128 * m as u128;
    let d = (b.1 - a.1) as u128;
    (num.div_ceil(d) - 1).min(n as u128) as u64
}

/// Of the `n` sequence numbers missing just before a sample stamped `stamp_ns`, how many
/// must have been published before a read at `read_ns` that did not return them: the j-th
/// before it was stamped at most `stamp_ns - j period` (the producer publishes at most once
/// per period), so it was lost if that bound is before the read. The others may have come
/// after that read and been superseded before the next one. Conservative: a producer
/// running late (wake-up jitter) makes it count fewer, never more; a producer's stall makes
/// no difference, where spreading the missing stamps evenly would call every sample
/// published after the stall lost.
#[inline]
pub fn surely_lost(n: u64, stamp_ns: u64, period_ns: u64, read_ns: u64) -> u64 {
    if n == 0 || read_ns == 0 {
        return 0;
    }
    if stamp_ns < read_ns {
        return n;
    }
    if period_ns == 0 {
        return 0;
    }
    // Lost: j in 1..=n with stamp - j period < read, i.e. j > (stamp - read) / period.
    let j_min = (stamp_ns - read_ns) / period_ns + 1;
    (n + 1).saturating_sub(j_min)
}

/// Percentiles of one histogram [ns].
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Percentiles {
    pub count: u64,
    pub min: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
    pub mean: f64,
}

impl Percentiles {
    /// Percentiles of `h` (all zero when empty).
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            min: h.min(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
            mean: h.mean(),
        }
    }
}

/// Summary of one input in the loop's JSON file.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct InputSummary {
    pub topic: String,
    pub received: u64,
    /// Missing sequence numbers: `superseded` + `lost`.
    pub gaps: u64,
    /// Replaced by a newer sample before a read (a reader slower than its writer).
    #[serde(default)]
    pub superseded: u64,
    /// Not seen by a read that should have had them (see `InputStats::lost`).
    #[serde(default)]
    pub lost: u64,
    pub duplicates: u64,
    pub reordered: u64,
    pub stale: u64,
    pub no_new_data: u64,
    pub first_seq: u64,
    pub last_seq: u64,
    pub age_ns: Percentiles,
    #[serde(default)]
    pub corrupted: u64,
    #[serde(default)]
    pub non_finite: u64,
    #[serde(default)]
    pub repeated: u64,
    #[serde(default)]
    pub publisher_restarts: u64,
    #[serde(default)]
    pub out_of_range: u64,
    /// First detection of each kind, by name [ns since the epoch's clock, 0 = never].
    #[serde(default)]
    pub first_detected_ns: BTreeMap<String, u64>,
    /// Per fault reaching this input and detector watching it: the first detection in the
    /// fault's window and the detections in it.
    #[serde(default)]
    pub fault_watches: Vec<FaultWatch>,
}

/// One fault watched at one input by one detector.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct FaultWatch {
    pub fault: String,
    pub detector: String,
    /// First detection in the window [ns, the run's time base; 0 = none].
    pub first_ns: u64,
    /// Detections in the window (samples; a gap counts its missing sequence numbers).
    pub count: u64,
}

/// One change of a live parameter, applied or refused.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ParamChange {
    /// Seconds after the epoch (simulated in lockstep): the release it took effect at.
    pub t_s: f64,
    pub name: String,
    /// The value before, and the one asked for.
    pub old: f64,
    pub new: f64,
    /// `config [[param]]` or `flightloop param set (pid N)`.
    pub who: String,
    /// `applied`, or why it was refused.
    pub result: String,
    /// The release it took effect at, as its index on the loop's grid (what `replay` applies
    /// it before); absent in summaries of older runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub release: Option<u64>,
}

/// Summary of one output.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct OutputSummary {
    pub topic: String,
    /// Samples published.
    pub published: u64,
    /// Last sequence number published.
    pub last_seq: u64,
}

/// What a loop process leaves in the run directory as `<loop>.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct LoopSummary {
    pub name: String,
    pub kind: String,
    pub pid: u32,
    pub rate_hz: f64,
    pub period_ns: u64,
    pub deadline_ns: u64,
    /// `time` or `data` (data-triggered).
    pub trigger: String,
    /// Releases due between the first release and the end (executed + skipped).
    pub expected_releases: u64,
    pub releases: u64,
    pub skipped: u64,
    pub deadline_misses: u64,
    /// Wall time from the first release to the end [s].
    pub active_s: f64,
    /// First release of this process [ns, CLOCK_MONOTONIC or sim time].
    #[serde(default)]
    pub first_release_ns: u64,
    /// Real-time settings granted.
    pub rt: RtGrant,
    /// Why the loop stopped: `end`, `signal`, `stop-command`, or an error.
    pub exit: String,
    pub wakeup_lateness_ns: Percentiles,
    pub execution_ns: Percentiles,
    pub response_ns: Percentiles,
    /// The executed releases alone (uncorrected for skipped ones).
    #[serde(default)]
    pub wakeup_lateness_executed_ns: Percentiles,
    #[serde(default)]
    pub response_executed_ns: Percentiles,
    pub inputs: Vec<InputSummary>,
    pub outputs: Vec<OutputSummary>,
    /// Law-specific histograms (e.g. end-to-end latency at the plant) [ns].
    #[serde(default)]
    pub histograms: BTreeMap<String, Percentiles>,
    /// Law-specific counters (saturations, failsafes, ...).
    pub counters: BTreeMap<String, f64>,
    /// The ledger of the faults this loop's publishers injected.
    #[serde(default)]
    pub faults: Vec<crate::fault::FaultRecord>,
    /// Changes of its live parameters, in order (`[[param]]`, `flightloop param set`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub param_changes: Vec<ParamChange>,
    /// This process's clock against CLOCK_MONOTONIC at its end (real time only): how far the
    /// run's time base had drifted in it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock_check: Option<ClockCheck>,
}

/// A process's `now_ns` against CLOCK_MONOTONIC, read at its end.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct ClockCheck {
    /// now_ns - CLOCK_MONOTONIC [ns] (0 on CLOCK_MONOTONIC itself).
    pub offset_ns: i64,
    /// The bracket of the clock reads around it [ns].
    pub bracket_ns: u64,
    /// Whether now_ns read the CPU counter.
    pub counter: bool,
}

impl ClockCheck {
    /// Measured now, in this process.
    pub fn now() -> ClockCheck {
        let (offset_ns, bracket_ns) = crate::clock::offset_now(64);
        ClockCheck {
            offset_ns,
            bracket_ns,
            counter: crate::clock::uses_counter(),
        }
    }
}

/// Error writing or reading stats files.
#[derive(Debug, thiserror::Error)]
pub enum StatsFileError {
    #[error("cannot write {path}: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {what}")]
    Format { path: String, what: String },
}

/// Writes tagged histograms as an HdrHistogram interval log (V2 + deflate).
/// `start_s`/`duration_s` are seconds since the log's base time.
pub fn write_interval_log(
    path: &Path,
    comment: &str,
    start_s: f64,
    duration_s: f64,
    hists: &[(&str, &Histogram<u64>)],
) -> Result<(), StatsFileError> {
    let werr = |e: String| StatsFileError::Format {
        path: path.display().to_string(),
        what: e,
    };
    let mut buf = Vec::new();
    let mut ser = V2DeflateSerializer::new();
    {
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment(comment)
            .with_base_time(std::time::SystemTime::UNIX_EPOCH)
            .with_max_value_divisor(1.0)
            .begin_log_with(&mut buf, &mut ser)
            .map_err(|e| werr(e.to_string()))?;
        for (tag, h) in hists {
            let tag = Tag::new(tag).ok_or_else(|| werr(format!("bad tag {tag:?}")))?;
            w.write_histogram(
                h,
                std::time::Duration::from_secs_f64(start_s.max(0.0)),
                std::time::Duration::from_secs_f64(duration_s.max(0.0)),
                Some(tag),
            )
            .map_err(|e| werr(format!("{e:?}")))?;
        }
    }
    std::fs::write(path, buf).map_err(|source| StatsFileError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// One interval of a log: start and length [s, the log's time base] and its histogram.
pub type Interval = (f64, f64, Histogram<u64>);

/// Reads an interval log back interval by interval: tag -> its intervals in log order.
pub fn read_interval_series(
    path: &Path,
) -> Result<BTreeMap<String, Vec<Interval>>, StatsFileError> {
    let mut out: BTreeMap<String, Vec<Interval>> = BTreeMap::new();
    for_each_interval(
        path,
        |_| true,
        |tag, start, dur, h| {
            out.entry(tag.to_string())
                .or_default()
                .push((start, dur, h.clone()));
            Ok(())
        },
    )?;
    Ok(out)
}

/// Visits the intervals of an interval log in log order, as (tag, start [s], length [s],
/// histogram), decoding only those whose tag `wanted` accepts. Each histogram is dropped
/// after its visit: a 60 s run's log holds a few thousand, a few hundred KB each decoded.
pub fn for_each_interval(
    path: &Path,
    wanted: impl Fn(&str) -> bool,
    visit: impl FnMut(&str, f64, f64, &Histogram<u64>) -> Result<(), String>,
) -> Result<(), StatsFileError> {
    let bytes = std::fs::read(path).map_err(|source| StatsFileError::Read {
        path: path.display().to_string(),
        source,
    })?;
    for_each_interval_in(&bytes, path, wanted, visit)
}

/// `for_each_interval` over whole lines of a log read from `path` (a tail of it will do:
/// every interval line stands alone).
pub fn for_each_interval_in(
    bytes: &[u8],
    path: &Path,
    wanted: impl Fn(&str) -> bool,
    mut visit: impl FnMut(&str, f64, f64, &Histogram<u64>) -> Result<(), String>,
) -> Result<(), StatsFileError> {
    let ferr = |what: String| StatsFileError::Format {
        path: path.display().to_string(),
        what,
    };
    let mut de = Deserializer::new();
    let mut raw = Vec::new();
    for entry in IntervalLogIterator::new(bytes) {
        let entry = entry.map_err(|e| ferr(format!("{e:?}")))?;
        let LogEntry::Interval(ilh) = entry else {
            continue;
        };
        let tag = ilh.tag().map(|t| t.as_str()).unwrap_or_default();
        if !wanted(tag) {
            continue;
        }
        raw.clear();
        base64::engine::general_purpose::STANDARD
            .decode_vec(ilh.encoded_histogram(), &mut raw)
            .map_err(|e| ferr(format!("bad base64: {e}")))?;
        let h: Histogram<u64> = de
            .deserialize(&mut std::io::Cursor::new(&raw))
            .map_err(|e| ferr(format!("{e:?}")))?;
        visit(
            tag,
            ilh.start_timestamp().as_secs_f64(),
            ilh.duration().as_secs_f64(),
            &h,
        )
        .map_err(|e| ferr(format!("{tag}: {e}")))?;
    }
    Ok(())
}

/// Reads an interval log back: tag -> the sum of all its intervals.
pub fn read_interval_log(path: &Path) -> Result<BTreeMap<String, Histogram<u64>>, StatsFileError> {
    let mut out: BTreeMap<String, Histogram<u64>> = BTreeMap::new();
    for_each_interval(
        path,
        |_| true,
        |tag, _, _, h| {
            let acc = match out.get_mut(tag) {
                Some(acc) => acc,
                None => out.entry(tag.to_string()).or_insert_with(new_histogram),
            };
            acc.add(h).map_err(|e| format!("{e:?}"))
        },
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_bookkeeping_counts_exactly() {
        let mut s = InputStats::new("t");
        for seq in [1, 2, 3, 7, 7, 5, 8, 20] {
            s.observe(seq, seq * 10, 1);
        }
        assert_eq!(s.received, 8);
        assert_eq!(s.duplicates, 1);
        assert_eq!(s.reordered, 1);
        // 4,5,6 missing before 7; 9..19 missing before 20. 5 arrived late (reordered) but was
        // already counted as a gap when 7 came: gaps count holes at the time they open.
        assert_eq!(s.gaps, 3 + 11);
        // Not a latest-value topic: every missing sample is lost.
        assert_eq!((s.lost, s.superseded), (3 + 11, 0));
        assert_eq!((s.first_seq, s.last_seq), (1, 20));
        assert_eq!(s.last_stamp_ns, 200);
    }

    #[test]
    fn missing_samples_are_lost_only_if_a_read_should_have_had_them() {
        // 9 missing just before a sample stamped 200 from a producer of period 10: they were
        // stamped at most 190, 180, .., 110.
        assert_eq!(surely_lost(9, 200, 10, 100), 0);
        assert_eq!(surely_lost(9, 200, 10, 110), 0);
        assert_eq!(surely_lost(9, 200, 10, 111), 1);
        // A read at 150 should have had those stamped at most 140 .. 110; 150 itself is not
        // yet visible to a read at 150.
        assert_eq!(surely_lost(9, 200, 10, 150), 4);
        assert_eq!(surely_lost(9, 200, 10, 151), 5);
        assert_eq!(surely_lost(9, 200, 10, 191), 9);
        // The received sample itself came before the read: everything before it too.
        assert_eq!(surely_lost(9, 200, 10, 201), 9);
        // Nothing missing, no read yet, or an unknown producer period.
        assert_eq!(surely_lost(0, 200, 10, 1000), 0);
        assert_eq!(surely_lost(9, 200, 10, 0), 0);
        assert_eq!(surely_lost(9, 200, 0, 150), 0);
        // Spread evenly between seq 10 (stamp 100) and 20 (stamp 200): 110 .. 190.
        assert_eq!(lost_between((10, 100), (20, 200), 100), 0);
        assert_eq!(lost_between((10, 100), (20, 200), 150), 4);
        assert_eq!(lost_between((10, 100), (20, 200), 1000), 9);
        assert_eq!(lost_between((10, 100), (13, 100), 1000), 2);
    }

    #[test]
    fn a_latest_value_reader_books_superseded_and_lost_apart() {
        const MS: u64 = 1_000_000;
        let mut s = InputStats::new("t");
        s.latest_value = true;
        s.producer_period_ns = MS;
        // A writer every 1 ms (stamp = seq ms); reads every 3.5 ms get the newest.
        let mut next_read = 3 * MS + MS / 2;
        let mut newest = 0;
        for seq in 1..=100u64 {
            if seq * MS > next_read {
                s.reading(next_read);
                s.observe(newest, newest * MS, next_read);
                next_read += 3 * MS + MS / 2;
            }
            newest = seq;
        }
        // Every missing sample was published after a read and replaced before the next.
        assert!(s.gaps > 50, "{}", s.gaps);
        assert_eq!((s.lost, s.superseded), (0, s.gaps));
        // Seq 200 read at 201 ms; a read at 205.5 ms finds nothing new; seq 206 arrives by
        // 207 ms. 201..205 (stamps 201..205 ms) were published before the empty read: lost.
        let mut s = InputStats::new("t");
        s.latest_value = true;
        s.producer_period_ns = MS;
        s.reading(201 * MS);
        s.observe(200, 200 * MS, 201 * MS);
        s.reading(205 * MS + MS / 2);
        s.reading(207 * MS);
        s.observe(206, 206 * MS, 207 * MS);
        assert_eq!((s.gaps, s.lost, s.superseded), (5, 5, 0));
        assert_eq!(s.counts()[Detect::Gap as usize], 5);
        // The same with the empty read at 203.5 ms: 201..203 lost, 204 and 205 superseded.
        let mut s = InputStats::new("t");
        s.latest_value = true;
        s.producer_period_ns = MS;
        s.reading(201 * MS);
        s.observe(200, 200 * MS, 201 * MS);
        s.reading(203 * MS + MS / 2);
        s.reading(207 * MS);
        s.observe(206, 206 * MS, 207 * MS);
        assert_eq!((s.gaps, s.lost, s.superseded), (5, 3, 2));
    }

    #[test]
    fn only_announced_drops_are_lost() {
        const MS: u64 = 1_000_000;
        // The empty read at 205.5 ms again, but the publisher says nothing was swallowed:
        // 201..205 were sent, only too late for that read (stamped before it, sent after).
        let reader = || {
            let mut s = InputStats::new("t");
            s.latest_value = true;
            s.producer_period_ns = MS;
            s.reading(201 * MS);
            s.observe_announced(200, 200 * MS, 201 * MS, 0);
            s.reading(205 * MS + MS / 2);
            s.reading(207 * MS);
            s
        };
        let mut s = reader();
        s.observe_announced(206, 206 * MS, 207 * MS, 0);
        assert_eq!((s.gaps, s.lost, s.superseded), (5, 0, 5));
        assert_eq!(s.counts()[Detect::Gap as usize], 0);
        // Two of them swallowed by a fault: lost, the other three superseded.
        let mut s = reader();
        s.observe_announced(206, 206 * MS, 207 * MS, 2);
        assert_eq!((s.gaps, s.lost, s.superseded), (5, 2, 3));
        // More announced than are missing (a count carried over): the stamps bound it, as
        // without an announcement.
        let mut s = reader();
        s.observe_announced(206, 206 * MS, 207 * MS, 9);
        assert_eq!((s.gaps, s.lost, s.superseded), (5, 5, 0));
    }

    #[test]
    fn interval_log_round_trips_and_merges() {
        let dir = std::env::temp_dir().join(format!("fl-stats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut a = new_histogram();
        let mut b = new_histogram();
        for v in 1..=1000u64 {
            a.record(v * 1000).unwrap();
            b.record(v * 7).unwrap();
        }
        let path = dir.join("x.hlog");
        write_interval_log(
            &path,
            "test",
            0.0,
            1.0,
            &[("alpha", &a), ("beta", &b), ("alpha", &a)],
        )
        .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("Tag=alpha"), "{text}");
        let back = read_interval_log(&path).unwrap();
        assert_eq!(back["alpha"].len(), 2000);
        assert_eq!(back["beta"].len(), 1000);
        // 3 significant digits: the median of 1..1000 us is 500 us within 0.1 %.
        let p50 = back["alpha"].value_at_quantile(0.5) as f64;
        assert!((p50 - 500_000.0).abs() <= 500.0, "{p50}");
        assert_eq!(back["beta"].max(), b.max());
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// A tracking error accumulated on the real-time path: sum of squares, count and largest
/// magnitude. A loop emits it as the counters `track.<name>.sq_sum`, `.n` and `.max`; the
/// report merges them over restarts (sums add, maxima take the larger) and shows RMS and max.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ErrorStat {
    pub sq_sum: f64,
    pub n: u64,
    pub max: f64,
}

impl ErrorStat {
    /// Adds one error sample (non-finite samples are ignored: they are counted elsewhere).
    #[inline]
    pub fn record(&mut self, e: f64) {
        if e.is_finite() {
            self.sq_sum += e * e;
            self.n += 1;
            self.max = self.max.max(e.abs());
        }
    }

    pub fn rms(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            (self.sq_sum / self.n as f64).sqrt()
        }
    }

    /// Writes the three counters under `track.<name>`.
    pub fn emit(&self, name: &str, out: &mut BTreeMap<String, f64>) {
        out.insert(format!("track.{name}.sq_sum"), self.sq_sum);
        out.insert(format!("track.{name}.n"), self.n as f64);
        out.insert(format!("track.{name}.max"), self.max);
    }
}

/// A tracking metric of the report, from a loop's `track.*` counters.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct TrackingMetric {
    pub loop_name: String,
    /// Metric name, its unit as suffix (`cross_track_circle_m`).
    pub name: String,
    pub samples: u64,
    pub rms: f64,
    pub max: f64,
}

/// The tracking metrics found in a loop's merged counters.
pub fn tracking_metrics(loop_name: &str, counters: &BTreeMap<String, f64>) -> Vec<TrackingMetric> {
    let mut out = vec![];
    for (k, n) in counters {
        let Some(name) = k.strip_prefix("track.").and_then(|k| k.strip_suffix(".n")) else {
            continue;
        };
        let get = |s: &str| {
            counters
                .get(&format!("track.{name}.{s}"))
                .copied()
                .unwrap_or(0.0)
        };
        let n = *n as u64;
        out.push(TrackingMetric {
            loop_name: loop_name.to_string(),
            name: name.to_string(),
            samples: n,
            rms: if n == 0 {
                0.0
            } else {
                (get("sq_sum") / n as f64).sqrt()
            },
            max: get("max"),
        });
    }
    out
}
