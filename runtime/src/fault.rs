//! Fault injection between processes: `[[fault]]` tables of a loop set.
//!
//! Topic faults act on the publishing side of a topic, inside `bus::Publisher`, where the
//! sample leaves its producer: every reader of the topic sees the same faulty stream, and
//! the publisher keeps the ledger (what it injected, when, on which sequence numbers). The
//! publisher still numbers every sample it was asked to send, so a dropped sample is a
//! sequence gap downstream. Each fault has a window (`start_s`, `duration_s`, run time:
//! simulated time in lockstep), a probability per sample and a seed: in lockstep a fault is
//! reproducible sample for sample.
//!
//! | kind | what | what detects it |
//! |---|---|---|
//! | drop | the sample is not sent | sequence gap |
//! | burst | Gilbert-Elliott loss: good -> bad with `p`, bad -> good with `r`, loss `loss_bad` / `loss_good` | sequence gaps |
//! | delay | held `delay_ms` (+ uniform `jitter_ms`), sent in order, or in due order with `reorder = true` | staleness above the input's max age |
//! | duplicate | sent twice | duplicate |
//! | reorder | each pair of samples swapped | reordered (old sample not used) |
//! | freeze | the last good payload replayed with fresh stamps: stale data that looks alive | repeated payload |
//! | corrupt | `bits` random payload bits flipped after the checksum | checksum |
//! | nan / inf | `field` set to NaN / +Inf | non-finite value |
//! | set | `field` = `value` (stuck actuator, out-of-range value) | the consumer's range check, if any |
//! | add | `field` += `value` (bias step) | closed loop only |
//! | ramp | `field` += `value` x time since start (drift) | closed loop only |
//! | noise | `field` += `value` x N(0, 1) | closed loop only |
//! | scale | `field` *= `value` (lost effectiveness) | closed loop only |
//!
//! Process faults (`target` = a loop) are carried out by the supervisor: `kill` (SIGKILL),
//! `hang` (SIGSTOP, SIGCONT after the duration), `hog` (a busy process on the loop's core at
//! `priority`), and `slow` (the loop spins `extra_us` more per release).

use serde::{Deserialize, Serialize};

use crate::bus::BusError;
use crate::msg::{checksum_of, Message, HEADER_BYTES};

/// Kinds that act on a topic.
pub const TOPIC_KINDS: [&str; 14] = [
    "drop",
    "burst",
    "delay",
    "duplicate",
    "reorder",
    "freeze",
    "corrupt",
    "nan",
    "inf",
    "set",
    "add",
    "ramp",
    "noise",
    "scale",
];
/// Kinds that act on a process.
pub const PROCESS_KINDS: [&str; 4] = ["kill", "hang", "hog", "slow"];

/// One `[[fault]]` table.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// Name in the ledger and the report (default: kind@topic).
    pub name: Option<String>,
    pub kind: String,
    /// Topic faults: the topic.
    pub topic: Option<String>,
    /// Process faults: the loop.
    pub target: Option<String>,
    /// Start, run time [s].
    #[serde(default)]
    pub start_s: f64,
    /// Length [s] (default: to the end of the run; a kill is instantaneous).
    pub duration_s: Option<f64>,
    /// Probability per sample (default 1).
    pub probability: Option<f64>,
    #[serde(default)]
    pub seed: u64,
    /// Float field for nan / inf / set / add / ramp / noise / scale: `name` or `name[i]`.
    pub field: Option<String>,
    pub value: Option<f64>,
    /// corrupt: bits flipped per sample (default 1).
    pub bits: Option<u32>,
    /// delay [ms] and its jitter [ms].
    pub delay_ms: Option<f64>,
    pub jitter_ms: Option<f64>,
    /// delay: release in due order (jitter reorders) instead of arrival order.
    #[serde(default)]
    pub reorder: bool,
    /// burst: Gilbert-Elliott transition probabilities and loss probabilities.
    pub p: Option<f64>,
    pub r: Option<f64>,
    pub loss_bad: Option<f64>,
    pub loss_good: Option<f64>,
    /// hog: SCHED_FIFO priority of the hog (default 99) and its core (default the target's).
    pub priority: Option<i32>,
    pub core: Option<usize>,
    /// slow: extra execution time per release [us].
    pub extra_us: Option<u64>,
    /// Topic faults: inactive until `flightloop inject --fault NAME` switches them on live
    /// (start_s and duration_s are then ignored).
    #[serde(default)]
    pub armed: bool,
}

impl FaultConfig {
    /// The fault's name: its own or kind@topic / kind@target.
    pub fn label(&self) -> String {
        self.name.clone().unwrap_or_else(|| {
            format!(
                "{}@{}",
                self.kind,
                self.topic
                    .as_deref()
                    .or(self.target.as_deref())
                    .unwrap_or("?")
            )
        })
    }

    pub fn is_topic_fault(&self) -> bool {
        TOPIC_KINDS.contains(&self.kind.as_str())
    }

    /// End of the window [s] (infinite without a duration).
    pub fn end_s(&self) -> f64 {
        self.duration_s.map_or(f64::INFINITY, |d| self.start_s + d)
    }

    /// Problems with this table, each naming the field and the fix (`at` = "fault[i]").
    pub fn problems(&self, at: &str) -> Vec<String> {
        let mut p = vec![];
        let k = self.kind.as_str();
        let topic = TOPIC_KINDS.contains(&k);
        if !topic && !PROCESS_KINDS.contains(&k) {
            p.push(format!(
                "{at}.kind: {k:?} is not a fault kind; topic faults: {}; process faults: {}",
                TOPIC_KINDS.join(", "),
                PROCESS_KINDS.join(", ")
            ));
            return p;
        }
        if topic && self.topic.is_none() {
            p.push(format!("{at}.topic: a {k} fault acts on a topic; name it"));
        }
        if !topic && self.target.is_none() {
            p.push(format!("{at}.target: a {k} fault acts on a loop; name it"));
        }
        if !(self.start_s.is_finite() && self.start_s >= 0.0) {
            p.push(format!("{at}.start_s: {} must be >= 0", self.start_s));
        }
        if let Some(d) = self.duration_s {
            if !(d.is_finite() && d > 0.0) {
                p.push(format!("{at}.duration_s: {d} must be positive"));
            }
        }
        if let Some(pr) = self.probability {
            if !(0.0..=1.0).contains(&pr) {
                p.push(format!("{at}.probability: {pr} is outside 0..1"));
            }
        }
        let needs_field = ["nan", "inf", "set", "add", "ramp", "noise", "scale"].contains(&k);
        if needs_field && self.field.is_none() {
            p.push(format!("{at}.field: a {k} fault needs the float field it acts on, e.g. field = \"position_ned[2]\""));
        }
        if ["set", "add", "ramp", "noise", "scale"].contains(&k)
            && !self.value.is_some_and(f64::is_finite)
        {
            p.push(format!("{at}.value: a {k} fault needs a finite value"));
        }
        if k == "delay" && !self.delay_ms.is_some_and(|d| d.is_finite() && d > 0.0) {
            p.push(format!(
                "{at}.delay_ms: a delay fault needs a positive delay_ms"
            ));
        }
        if let Some(j) = self.jitter_ms {
            if !(j.is_finite() && j >= 0.0) {
                p.push(format!("{at}.jitter_ms: {j} must be >= 0"));
            }
        }
        if k == "burst" {
            for (n, v) in [("p", self.p), ("r", self.r)] {
                if !v.is_some_and(|v| (0.0..=1.0).contains(&v)) {
                    p.push(format!("{at}.{n}: a burst fault needs {n} in 0..1 (Gilbert-Elliott transition probability)"));
                }
            }
        }
        if k == "corrupt" && self.bits == Some(0) {
            p.push(format!("{at}.bits: flip at least one bit"));
        }
        if k == "slow" && self.extra_us.is_none() {
            p.push(format!("{at}.extra_us: a slow fault needs extra_us"));
        }
        if self.armed && !topic {
            p.push(format!(
                "{at}.armed: only topic faults can be armed for live injection"
            ));
        }
        if k == "hang" && self.duration_s.is_none() {
            p.push(format!(
                "{at}.duration_s: a hang needs a duration (SIGCONT after it)"
            ));
        }
        p
    }
}

/// A deterministic generator (SplitMix64) for per-sample decisions.
#[derive(Debug, Clone, Copy)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9e37_79b9_7f4a_7c15)
    }
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Standard normal (Box-Muller).
    #[inline]
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
    }
}

/// Most sequence numbers the ledger keeps per fault (the count is always exact).
pub const LEDGER_SEQS: usize = 32;

/// The ledger of one fault, kept by the publisher.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct FaultRecord {
    pub name: String,
    pub kind: String,
    pub topic: String,
    /// Samples the fault acted on.
    pub injected: u64,
    /// When it first / last acted [ns, the run's time base].
    pub first_ns: u64,
    pub last_ns: u64,
    /// The first sequence numbers it acted on.
    pub seqs: Vec<u64>,
    /// Delayed samples sent undelayed because the hold buffer was full.
    #[serde(default)]
    pub overflow: u64,
}

/// How many samples a delay fault can hold.
const HOLD: usize = 256;

enum Op {
    Drop,
    Burst {
        bad: bool,
        p: f64,
        r: f64,
        loss_bad: f64,
        loss_good: f64,
    },
    Delay {
        delay_ns: u64,
        jitter_ns: u64,
        reorder: bool,
    },
    Duplicate,
    Reorder,
    Freeze,
    Corrupt {
        bits: u32,
    },
    SetNan(usize),
    SetInf(usize),
    Set(usize, f64),
    Add(usize, f64),
    Ramp(usize, f64),
    Noise(usize, f64),
    Scale(usize, f64),
}

struct Active {
    op: Op,
    /// Index of the fault in the loop set's `[[fault]]` list.
    index: usize,
    start_ns: u64,
    end_ns: u64,
    probability: f64,
    rng: Rng,
    seqs: [u64; LEDGER_SEQS],
    rec: FaultRecord,
}

/// The topic faults of one publisher, with their ledgers and the samples they hold.
pub struct TopicFaults<T: Message> {
    faults: Vec<Active>,
    /// Delayed samples: (due, arrival order, sample); fixed capacity.
    held: Vec<(u64, u64, T)>,
    arrivals: u64,
    /// reorder: the sample waiting for its successor.
    pending: Option<T>,
    /// freeze: the last sample sent.
    last_sent: Option<T>,
}

impl<T: Message> TopicFaults<T> {
    /// Compiles the faults of `topic` from `faults`; `base_ns` is the run's time zero
    /// (0 in lockstep, the epoch otherwise). Allocates here, never later.
    pub fn new(topic: &str, faults: &[FaultConfig], base_ns: u64) -> Result<Option<Self>, String> {
        let mut out = vec![];
        for (index, f) in faults
            .iter()
            .enumerate()
            .filter(|(_, f)| f.topic.as_deref() == Some(topic) && f.is_topic_fault())
        {
            let field = |f: &FaultConfig| -> Result<usize, String> {
                T::field_index(f.field.as_deref().unwrap_or("")).map_err(|e| {
                    format!(
                        "fault {:?} on topic {topic:?} ({}): {e}",
                        f.label(),
                        T::NAME
                    )
                })
            };
            let v = f.value.unwrap_or(0.0);
            let op = match f.kind.as_str() {
                "drop" => Op::Drop,
                "burst" => Op::Burst {
                    bad: false,
                    p: f.p.unwrap_or(0.0),
                    r: f.r.unwrap_or(1.0),
                    loss_bad: f.loss_bad.unwrap_or(1.0),
                    loss_good: f.loss_good.unwrap_or(0.0),
                },
                "delay" => Op::Delay {
                    delay_ns: (f.delay_ms.unwrap_or(0.0) * 1e6) as u64,
                    jitter_ns: (f.jitter_ms.unwrap_or(0.0) * 1e6) as u64,
                    reorder: f.reorder,
                },
                "duplicate" => Op::Duplicate,
                "reorder" => Op::Reorder,
                "freeze" => Op::Freeze,
                "corrupt" => Op::Corrupt {
                    bits: f.bits.unwrap_or(1),
                },
                "nan" => Op::SetNan(field(f)?),
                "inf" => Op::SetInf(field(f)?),
                "set" => Op::Set(field(f)?, v),
                "add" => Op::Add(field(f)?, v),
                "ramp" => Op::Ramp(field(f)?, v),
                "noise" => Op::Noise(field(f)?, v),
                "scale" => Op::Scale(field(f)?, v),
                k => {
                    return Err(format!(
                        "fault {:?}: unknown topic fault kind {k:?}",
                        f.label()
                    ))
                }
            };
            if matches!(op, Op::Corrupt { .. }) && core::mem::size_of::<T>() <= HEADER_BYTES {
                return Err(format!(
                    "fault {:?}: {} has no payload to corrupt",
                    f.label(),
                    T::NAME
                ));
            }
            out.push(Active {
                op,
                index,
                // An armed fault waits for `flightloop inject` (see `arm`).
                start_ns: if f.armed {
                    u64::MAX
                } else {
                    base_ns + (f.start_s * 1e9) as u64
                },
                end_ns: if f.armed {
                    u64::MAX
                } else if f.end_s().is_finite() {
                    base_ns + (f.end_s() * 1e9) as u64
                } else {
                    u64::MAX
                },
                probability: f.probability.unwrap_or(1.0),
                rng: Rng::new(f.seed),
                seqs: [0; LEDGER_SEQS],
                rec: FaultRecord {
                    name: f.label(),
                    kind: f.kind.clone(),
                    topic: topic.to_string(),
                    ..Default::default()
                },
            });
        }
        if out.is_empty() {
            return Ok(None);
        }
        Ok(Some(TopicFaults {
            faults: out,
            held: Vec::with_capacity(HOLD),
            arrivals: 0,
            pending: None,
            last_sent: None,
        }))
    }

    /// Passes `sample` (header and checksum filled) through the faults at time `now_ns`;
    /// `send` transmits a sample as given.
    #[inline]
    pub fn process(
        &mut self,
        mut sample: T,
        now_ns: u64,
        send: &mut dyn FnMut(T) -> Result<(), BusError>,
    ) -> Result<(), BusError> {
        self.release_due(now_ns, send)?;
        let seq = sample.header().seq;
        // Freeze first and alone: the last sample sent goes out again, verbatim but for its
        // header (fresh seq and stamp), whatever the other faults would have done.
        for a in self.faults.iter_mut() {
            if matches!(a.op, Op::Freeze) && now_ns >= a.start_ns && now_ns < a.end_ns {
                let hit = a.probability >= 1.0 || a.rng.uniform() < a.probability;
                if let (true, Some(g)) = (hit, self.last_sent) {
                    let mut h = *sample.header();
                    h.flags |= crate::msg::FLAG_FAULT_INJECTED;
                    sample = g;
                    *sample.header_mut() = h;
                    sample.header_mut().checksum = checksum_of(&sample);
                    Self::book(a, seq, now_ns);
                    return send(sample);
                }
            }
        }
        let mut touched = false;
        let mut dup = false;
        for i in 0..self.faults.len() {
            let a = &mut self.faults[i];
            if now_ns < a.start_ns || now_ns >= a.end_ns {
                continue;
            }
            let hit = a.probability >= 1.0 || a.rng.uniform() < a.probability;
            // Gilbert-Elliott moves its state on every sample, hit or not.
            if let Op::Burst {
                bad,
                p,
                r,
                loss_bad,
                loss_good,
            } = &mut a.op
            {
                *bad = if *bad {
                    a.rng.uniform() >= *r
                } else {
                    a.rng.uniform() < *p
                };
                let loss = if *bad { *loss_bad } else { *loss_good };
                if hit && a.rng.uniform() < loss {
                    Self::book(a, seq, now_ns);
                    return Ok(());
                }
                continue;
            }
            if !hit {
                continue;
            }
            match a.op {
                Op::Drop => {
                    Self::book(a, seq, now_ns);
                    return Ok(());
                }
                Op::Delay {
                    delay_ns,
                    jitter_ns,
                    reorder,
                } => {
                    let jitter = if jitter_ns > 0 {
                        (a.rng.uniform() * jitter_ns as f64) as u64
                    } else {
                        0
                    };
                    if self.held.len() < HOLD {
                        Self::book(a, seq, now_ns);
                        self.arrivals += 1;
                        let order = if reorder { 0 } else { self.arrivals };
                        self.held.push((now_ns + delay_ns + jitter, order, sample));
                        return Ok(());
                    }
                    a.rec.overflow += 1;
                }
                Op::Duplicate => {
                    Self::book(a, seq, now_ns);
                    dup = true;
                }
                Op::Reorder => {
                    match self.pending.take() {
                        None => {
                            self.pending = Some(sample);
                            return Ok(());
                        }
                        Some(first) => {
                            // The later sample goes first: the earlier one arrives old.
                            Self::book(a, first.header().seq, now_ns);
                            send(sample)?;
                            return send(first);
                        }
                    }
                }
                Op::Freeze => {}
                Op::Corrupt { bits } => {
                    // After the checksum: only the subscriber's check can catch it.
                    if touched {
                        sample.header_mut().checksum = checksum_of(&sample);
                        touched = false;
                    }
                    let n = core::mem::size_of::<T>() - HEADER_BYTES;
                    // SAFETY: flipping bits of plain data within the sample's payload.
                    let bytes = unsafe {
                        core::slice::from_raw_parts_mut(
                            (&mut sample as *mut T as *mut u8).add(HEADER_BYTES),
                            n,
                        )
                    };
                    for _ in 0..bits {
                        let bit = (a.rng.next_u64() % (n as u64 * 8)) as usize;
                        bytes[bit / 8] ^= 1 << (bit % 8);
                    }
                    Self::book(a, seq, now_ns);
                    continue;
                }
                Op::SetNan(i)
                | Op::SetInf(i)
                | Op::Set(i, _)
                | Op::Add(i, _)
                | Op::Ramp(i, _)
                | Op::Noise(i, _)
                | Op::Scale(i, _) => {
                    let x = &mut sample.floats_mut()[i];
                    *x = match a.op {
                        Op::SetNan(_) => f64::NAN,
                        Op::SetInf(_) => f64::INFINITY,
                        Op::Set(_, v) => v,
                        Op::Add(_, v) => *x + v,
                        Op::Ramp(_, v) => *x + v * (now_ns - a.start_ns) as f64 * 1e-9,
                        Op::Noise(_, v) => *x + v * a.rng.normal(),
                        Op::Scale(_, v) => *x * v,
                        _ => *x,
                    };
                    touched = true;
                    Self::book(a, seq, now_ns);
                }
                Op::Burst { .. } => {}
            }
        }
        if touched {
            sample.header_mut().flags |= crate::msg::FLAG_FAULT_INJECTED;
            sample.header_mut().checksum = checksum_of(&sample);
        }
        self.last_sent = Some(sample);
        send(sample)?;
        if dup {
            send(sample)?;
        }
        Ok(())
    }

    /// Sends the held samples that are due (all of them when `now_ns` is u64::MAX).
    fn release_due(
        &mut self,
        now_ns: u64,
        send: &mut dyn FnMut(T) -> Result<(), BusError>,
    ) -> Result<(), BusError> {
        while !self.held.is_empty() {
            // Arrival order, or due order (reorder) among those due.
            let mut best: Option<usize> = None;
            for (i, h) in self.held.iter().enumerate() {
                if h.0 <= now_ns
                    && best.is_none_or(|b| {
                        let o = &self.held[b];
                        if h.1 == 0 {
                            h.0 < o.0
                        } else {
                            h.1 < o.1
                        }
                    })
                {
                    best = Some(i);
                }
            }
            // In arrival order a sample waits for every one held before it.
            let Some(i) = best else { break };
            if self.held[i].1 != 0 && self.held.iter().any(|h| h.1 != 0 && h.1 < self.held[i].1) {
                break;
            }
            let (_, _, s) = self.held.swap_remove(i);
            send(s)?;
        }
        Ok(())
    }

    #[inline]
    fn book(a: &mut Active, seq: u64, now_ns: u64) {
        let r = &mut a.rec;
        if r.injected == 0 {
            r.first_ns = now_ns;
        }
        if (r.injected as usize) < LEDGER_SEQS {
            a.seqs[r.injected as usize] = seq;
        }
        r.injected += 1;
        r.last_ns = now_ns;
    }

    /// Switches fault `index` (of the loop set's list) on for [start, end); an end at or
    /// before now switches it off. Real-time safe: two stores.
    #[inline]
    pub fn arm(&mut self, index: usize, start_ns: u64, end_ns: u64) {
        for a in self.faults.iter_mut().filter(|a| a.index == index) {
            a.start_ns = start_ns;
            a.end_ns = end_ns;
        }
    }

    /// The ledger (after the run: allocates).
    pub fn records(&self) -> Vec<FaultRecord> {
        self.faults
            .iter()
            .map(|a| {
                let mut r = a.rec.clone();
                r.seqs = a.seqs[..(r.injected as usize).min(LEDGER_SEQS)].to_vec();
                r
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Synthetic;

    fn fault(kind: &str) -> FaultConfig {
        FaultConfig {
            kind: kind.into(),
            topic: Some("t".into()),
            ..Default::default()
        }
    }

    /// Runs `n` samples (seq 1..=n at 1 ms) through `faults`; returns what was sent.
    fn run(faults: &[FaultConfig], n: u64) -> (Vec<Synthetic>, Vec<FaultRecord>) {
        let mut tf = TopicFaults::<Synthetic>::new("t", faults, 0)
            .unwrap()
            .unwrap();
        let mut sent = vec![];
        for k in 1..=n {
            let mut s = Synthetic::default();
            s.header.seq = k;
            s.header.stamp_ns = k * 1_000_000;
            s.values[0] = k as f64;
            s.header.checksum = checksum_of(&s);
            tf.process(s, k * 1_000_000, &mut |x| {
                sent.push(x);
                Ok(())
            })
            .unwrap();
        }
        (sent, tf.records())
    }

    #[test]
    fn drop_with_probability_is_reproducible_and_ledgered() {
        let mut f = fault("drop");
        f.probability = Some(0.3);
        f.seed = 7;
        let (a, ra) = run(std::slice::from_ref(&f), 1000);
        let (b, _) = run(&[f], 1000);
        assert_eq!(a, b, "same seed, same samples");
        assert_eq!(a.len() as u64 + ra[0].injected, 1000);
        // About 30 % (binomial sd 14.5 of 1000: within 5 sd).
        assert!(
            (ra[0].injected as i64 - 300).abs() < 73,
            "{}",
            ra[0].injected
        );
        // The ledger's seqs are exactly the missing ones.
        let missing: Vec<u64> = (1..=1000)
            .filter(|k| !a.iter().any(|s| s.header.seq == *k))
            .collect();
        assert_eq!(&missing[..LEDGER_SEQS], &ra[0].seqs[..]);
    }

    #[test]
    fn the_window_bounds_the_fault() {
        let mut f = fault("drop");
        f.start_s = 0.1;
        f.duration_s = Some(0.05);
        let (sent, r) = run(&[f], 300);
        // Samples at 100 .. 149 ms are dropped: 50.
        assert_eq!(r[0].injected, 50);
        assert_eq!(r[0].first_ns, 100_000_000);
        assert_eq!(sent.len(), 250);
    }

    #[test]
    fn corrupt_breaks_the_checksum_and_nan_keeps_it() {
        let (sent, _) = run(&[fault("corrupt")], 50);
        assert!(sent.iter().all(|s| s.header.checksum != checksum_of(s)));
        let mut f = fault("nan");
        f.field = Some("values[3]".into());
        let (sent, _) = run(&[f], 50);
        assert!(sent
            .iter()
            .all(|s| s.header.checksum == checksum_of(s) && s.values[3].is_nan()));
    }

    #[test]
    fn delay_holds_in_order_and_reorder_swaps_pairs() {
        let mut f = fault("delay");
        f.delay_ms = Some(5.0);
        f.start_s = 0.0;
        f.duration_s = Some(0.0105);
        let (sent, r) = run(&[f], 40);
        assert_eq!(r[0].injected, 10);
        let seqs: Vec<u64> = sent.iter().map(|s| s.header.seq).collect();
        // 1..=10 are held 5 ms: 1 leaves when sample 6 is published, after it.
        let mut sorted = seqs.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (1..=40).collect::<Vec<_>>());
        assert!(seqs.windows(2).filter(|w| w[1] < w[0]).count() > 0);
        let (sent, r) = run(&[fault("reorder")], 10);
        let seqs: Vec<u64> = sent.iter().map(|s| s.header.seq).collect();
        assert_eq!(seqs, vec![2, 1, 4, 3, 6, 5, 8, 7, 10, 9]);
        assert_eq!(r[0].injected, 5);
        assert_eq!(
            r[0].seqs,
            vec![1, 3, 5, 7, 9],
            "the sample that arrives late"
        );
    }

    #[test]
    fn freeze_replays_the_last_good_payload_with_fresh_headers() {
        let mut f = fault("freeze");
        f.start_s = 0.0105;
        let (sent, r) = run(&[f], 20);
        assert_eq!(r[0].injected, 10);
        for s in &sent[10..] {
            assert_eq!(s.values[0], 10.0, "sample 10's payload");
            assert_eq!(s.header.checksum, checksum_of(s));
        }
        assert_eq!(sent[19].header.seq, 20);
    }

    #[test]
    fn burst_loss_comes_in_runs() {
        let mut f = fault("burst");
        f.p = Some(0.02);
        f.r = Some(0.2);
        f.seed = 3;
        let (sent, r) = run(&[f], 20_000);
        // Stationary bad-state share p / (p + r) = 1 / 11: about 1818 of 20 000 lost.
        let lost = r[0].injected as f64;
        assert!((lost - 20_000.0 / 11.0).abs() < 400.0, "{lost}");
        // Mean run length of losses 1 / r = 5.
        let mut runs = 0;
        let mut prev = 0;
        for s in &sent {
            if s.header.seq > prev + 1 {
                runs += 1;
            }
            prev = s.header.seq;
        }
        let mean_run = lost / runs as f64;
        assert!((mean_run - 5.0).abs() < 1.0, "{mean_run}");
    }

    #[test]
    fn bad_tables_are_refused_with_the_field() {
        let mut f = fault("delay");
        assert!(f.problems("fault[0]")[0].contains("fault[0].delay_ms"));
        f.kind = "explode".into();
        assert!(f.problems("fault[0]")[0].contains("not a fault kind"));
        let mut f = fault("nan");
        f.field = Some("speed".into());
        let e = TopicFaults::<Synthetic>::new("t", &[f], 0).err().unwrap();
        assert!(e.contains("values[0..13]"), "{e}");
        let f = FaultConfig {
            kind: "kill".into(),
            ..Default::default()
        };
        assert!(f.problems("fault[1]")[0].contains("fault[1].target"));
    }
}
