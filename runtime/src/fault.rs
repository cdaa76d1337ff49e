//! Fault injection between processes: `[[fault]]` tables of a loop set.
//!
//! Topic faults act on the publishing side of a topic (`side = "publish"`, the default), inside
//! `bus::Publisher`, where the sample leaves its producer: every reader of the topic sees the
//! same faulty stream. Or on the receiving side (`side = "receive"`), inside
//! `bus::Subscriber`, between the transport and the reader's checks: only that reader (or
//! `reader = "loop"` alone) sees it, a link to one consumer going bad. The port that injects
//! keeps the ledger (what it injected, when, on which sequence numbers). The publisher still
//! numbers every sample it was asked to send, so a dropped sample is a sequence gap downstream. Each fault has a window (`start_s`, `duration_s`, run time:
//! simulated time in lockstep), a probability per sample and a seed: in lockstep a fault is
//! reproducible sample for sample.
//!
//! | kind | what | what detects it |
//! |---|---|---|
//! | drop | the sample is not sent | sequence gap |
//! | burst | Gilbert-Elliott loss: good -> bad with `p`, bad -> good with `r`, loss `loss_bad` / `loss_good` | sequence gaps |
//! | delay | held `delay_ms` + a jitter (`jitter = "uniform"` on 0..`jitter_ms`, `"normal"`: half-normal of scale `jitter_ms`, `"exponential"`: mean `jitter_ms`; at most 10 x `jitter_ms`), sent in order, or in due order with `reorder = true` | staleness above the input's max age |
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

/// Kinds that act on a topic. A kind's index here is its wire value in a live request
/// (`msg::Control::fault_kind`): append new kinds, never reorder, or raise
/// `msg::LAYOUT_VERSION` (a test pins the order).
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
/// Kinds that act on a float field (`field`).
pub const FIELD_KINDS: [&str; 7] = ["nan", "inf", "set", "add", "ramp", "noise", "scale"];
/// Field kinds that take a `value`: the sample stays finite, so only a range check can see
/// them.
pub const VALUE_KINDS: [&str; 5] = ["set", "add", "ramp", "noise", "scale"];

/// Distributions of a delay's jitter (`FaultParams::jitter_dist` is the index, on the wire
/// too: append, never reorder).
pub const JITTERS: [&str; 3] = ["uniform", "normal", "exponential"];

/// The most payload bits a corrupt fault flips per sample.
pub const MAX_CORRUPT_BITS: u32 = 64;

/// Where a topic fault acts.
pub const SIDES: [&str; 2] = ["publish", "receive"];
/// Spare fault slots of every port for faults injected live (`flightloop inject` with a
/// kind the config did not declare).
pub const LIVE_SLOTS: usize = 4;
/// Events a live slot's ledger keeps (the count is always exact).
pub const LIVE_LEDGER: usize = 2048;
/// Most events one fault's ledger keeps.
pub const MAX_LEDGER: usize = 1 << 17;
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
    /// delay: the jitter's distribution: "uniform" (default), "normal", "exponential".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jitter: Option<String>,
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
    /// Topic faults: "publish" (default; at the publisher, every reader sees it) or
    /// "receive" (at the readers, each its own stream).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub side: Option<String>,
    /// Receive side: the one loop whose input is faulted (default: every reader).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reader: Option<String>,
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

    /// True for a fault on the receiving side.
    pub fn is_receive(&self) -> bool {
        self.side.as_deref() == Some("receive")
    }

    /// True when this topic fault acts at port `at` of topic `topic`.
    pub fn acts_at(&self, topic: &str, at: Side) -> bool {
        self.is_topic_fault()
            && self.topic.as_deref() == Some(topic)
            && match at {
                Side::Publish => !self.is_receive(),
                Side::Receive(reader) => {
                    self.is_receive() && self.reader.as_deref().is_none_or(|r| r == reader)
                }
            }
    }

    /// End of the window [s] (infinite without a duration).
    pub fn end_s(&self) -> f64 {
        self.duration_s.map_or(f64::INFINITY, |d| self.start_s + d)
    }

    /// The Gilbert-Elliott probabilities p, r, loss_bad, loss_good: a burst fault needs p and
    /// r, and each that is given must lie in 0..1, whatever the kind (unused by the others,
    /// but a value that is no probability is still a mistake, and a NaN would not survive a
    /// live request's round trip unchanged).
    fn probability_problems(&self, k: &str, at: &str) -> Vec<String> {
        let mut p = vec![];
        let given = [
            ("p", self.p),
            ("r", self.r),
            ("loss_bad", self.loss_bad),
            ("loss_good", self.loss_good),
        ];
        for (i, (n, v)) in given.into_iter().enumerate() {
            let ok = v.is_none_or(|v| (0.0..=1.0).contains(&v));
            match (k == "burst", i < 2) {
                (true, true) if !(v.is_some() && ok) => p.push(format!(
                    "{at}.{n}: a burst fault needs {n} in 0..1 (Gilbert-Elliott transition probability)"
                )),
                (true, false) if !ok => p.push(format!(
                    "{at}.{n}: {} is a loss probability; give it in 0..1",
                    v.unwrap_or_default()
                )),
                (false, _) if !ok => p.push(format!(
                    "{at}.{n}: {} is a probability; give it in 0..1 (it acts in burst faults only)",
                    v.unwrap_or_default()
                )),
                _ => {}
            }
        }
        p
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
        let needs_field = FIELD_KINDS.contains(&k);
        if needs_field && self.field.is_none() {
            p.push(format!("{at}.field: a {k} fault needs the float field it acts on, e.g. field = \"position_ned[2]\""));
        }
        if VALUE_KINDS.contains(&k) && !self.value.is_some_and(f64::is_finite) {
            p.push(format!("{at}.value: a {k} fault needs a finite value"));
        }
        if k == "delay" && !self.delay_ms.is_some_and(|d| d.is_finite() && d > 0.0) {
            p.push(format!(
                "{at}.delay_ms: a delay fault needs a positive delay_ms"
            ));
        }
        if let Some(d) = &self.jitter {
            if !JITTERS.contains(&d.as_str()) {
                p.push(format!(
                    "{at}.jitter: {d:?} is not a distribution; use {}",
                    JITTERS.join(", ")
                ));
            }
        }
        if let Some(j) = self.jitter_ms {
            if !(j.is_finite() && j >= 0.0) {
                p.push(format!("{at}.jitter_ms: {j} must be >= 0"));
            }
        }
        if k == "corrupt" {
            if let Some(b) = self.bits.filter(|b| !(1..=MAX_CORRUPT_BITS).contains(b)) {
                p.push(format!(
                    "{at}.bits: {b}: flip 1 to {MAX_CORRUPT_BITS} bits per sample (the checksum catches one as surely as many)"
                ));
            }
        }
        p.extend(self.probability_problems(k, at));
        if k == "slow" && self.extra_us.is_none() {
            p.push(format!("{at}.extra_us: a slow fault needs extra_us"));
        }
        if self.armed && !topic {
            p.push(format!(
                "{at}.armed: only topic faults can be armed for live injection"
            ));
        }
        if let Some(n) = &self.name {
            if n.strip_prefix("live-")
                .is_some_and(|k| k.parse::<usize>().is_ok())
            {
                p.push(format!(
                    "{at}.name: {n:?} is reserved for faults injected live; choose another name"
                ));
            }
        }
        if let Some(side) = &self.side {
            if !SIDES.contains(&side.as_str()) {
                p.push(format!(
                    "{at}.side: {side:?}: a topic fault acts on the \"publish\" side (every reader) or the \"receive\" side (one reader's link)"
                ));
            } else if !topic {
                p.push(format!("{at}.side: only topic faults have a side"));
            }
        }
        if self.reader.is_some() && !self.is_receive() {
            p.push(format!(
                "{at}.reader: only a receive-side fault has a reader; add side = \"receive\""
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

/// Most sequence numbers a ledger record in a loop's summary lists (the count is always
/// exact; every event goes to the run's `ledger.csv`).
pub const LEDGER_SEQS: usize = 32;

/// The `[[fault]]` tables of a `--faults` file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultFile {
    #[serde(rename = "fault", default)]
    pub faults: Vec<FaultConfig>,
}

/// Which port of a topic injects: its publisher, or the subscriber of loop `reader`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side<'a> {
    Publish,
    Receive(&'a str),
}

/// The ledger of one fault at one port.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct FaultRecord {
    pub name: String,
    pub kind: String,
    pub topic: String,
    /// "publish", or "receive" (then `reader` is the loop whose input it faulted).
    #[serde(default)]
    pub side: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub reader: String,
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
    /// Events beyond the ledger's preallocated capacity (counted, not listed).
    #[serde(default)]
    pub unlisted: u64,
    /// Every event (time [ns, the run's time base], seq), for the run's ledger.csv.
    #[serde(skip)]
    pub events: Vec<(u64, u64)>,
}

/// How many samples a delay fault can hold
/// (on the receive side the reader's inbox is sized from it).
pub const HOLD: usize = 256;

/// A topic fault's parameters as plain data: compiled from a `[[fault]]` table at start-up,
/// or carried by a live injection request (`msg::Control`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FaultParams {
    /// Index into `TOPIC_KINDS`.
    pub kind: usize,
    /// Float word index (field faults).
    pub field: usize,
    pub value: f64,
    pub probability: f64,
    pub seed: u64,
    pub bits: u32,
    pub delay_ns: u64,
    pub jitter_ns: u64,
    /// Index into `JITTERS`.
    pub jitter_dist: u32,
    pub reorder: bool,
    pub p: f64,
    pub r: f64,
    pub loss_bad: f64,
    pub loss_good: f64,
}

impl FaultParams {
    /// The parameters of table `f` (`field` already resolved; 0 when the kind has none).
    pub fn of(f: &FaultConfig, field: usize) -> Result<Self, String> {
        let kind = TOPIC_KINDS
            .iter()
            .position(|k| *k == f.kind)
            .ok_or_else(|| {
                format!(
                    "fault {:?}: {:?} is not a topic fault kind",
                    f.label(),
                    f.kind
                )
            })?;
        Ok(FaultParams {
            kind,
            field,
            value: f.value.unwrap_or(0.0),
            probability: f.probability.unwrap_or(1.0),
            seed: f.seed,
            bits: f.bits.unwrap_or(1),
            delay_ns: (f.delay_ms.unwrap_or(0.0) * 1e6) as u64,
            jitter_ns: (f.jitter_ms.unwrap_or(0.0) * 1e6) as u64,
            jitter_dist: f
                .jitter
                .as_deref()
                .and_then(|d| JITTERS.iter().position(|x| *x == d))
                .unwrap_or(0) as u32,
            reorder: f.reorder,
            p: f.p.unwrap_or(0.0),
            r: f.r.unwrap_or(1.0),
            loss_bad: f.loss_bad.unwrap_or(1.0),
            loss_good: f.loss_good.unwrap_or(0.0),
        })
    }

    /// The parameters a live request carries.
    pub fn of_control(c: &crate::msg::Control) -> Self {
        FaultParams {
            kind: c.fault_kind as usize,
            field: c.field as usize,
            value: c.value,
            probability: c.probability,
            seed: c.seed,
            bits: c.bits,
            delay_ns: (c.delay_ms.max(0.0) * 1e6) as u64,
            jitter_ns: (c.jitter_ms.max(0.0) * 1e6) as u64,
            jitter_dist: c.jitter_dist.min(JITTERS.len() as u32 - 1),
            reorder: c.reorder != 0,
            p: c.p,
            r: c.r,
            loss_bad: c.loss_bad,
            loss_good: c.loss_good,
        }
    }

    /// Writes these parameters into a live request.
    pub fn to_control(&self, c: &mut crate::msg::Control) {
        c.fault_kind = self.kind as u32;
        c.field = self.field as u32;
        c.value = self.value;
        c.probability = self.probability;
        c.seed = self.seed;
        c.bits = self.bits;
        c.delay_ms = self.delay_ns as f64 * 1e-6;
        c.jitter_ms = self.jitter_ns as f64 * 1e-6;
        c.jitter_dist = self.jitter_dist;
        c.reorder = self.reorder as u32;
        c.p = self.p;
        c.r = self.r;
        c.loss_bad = self.loss_bad;
        c.loss_good = self.loss_good;
    }

    /// Why these parameters cannot act (what `FaultConfig::problems` refuses in a table, for a
    /// live request that arrives already compiled); None when they can.
    pub fn invalid(&self) -> Option<&'static str> {
        let unit = |x: f64| (0.0..=1.0).contains(&x);
        let Some(name) = TOPIC_KINDS.get(self.kind) else {
            return Some("kind");
        };
        if !unit(self.probability) {
            return Some("probability");
        }
        match *name {
            "corrupt" if !(1..=MAX_CORRUPT_BITS).contains(&self.bits) => Some("bits"),
            "burst"
                if ![self.p, self.r, self.loss_bad, self.loss_good]
                    .into_iter()
                    .all(unit) =>
            {
                Some("p, r, loss_bad, loss_good")
            }
            n if VALUE_KINDS.contains(&n) && !self.value.is_finite() => Some("value"),
            _ if self.jitter_dist as usize >= JITTERS.len() => Some("jitter"),
            _ => None,
        }
    }

    /// The kind's name (the last kind for an index out of range: callers check it).
    pub fn name(&self) -> &'static str {
        TOPIC_KINDS[self.kind.min(TOPIC_KINDS.len() - 1)]
    }

    /// True when the kind acts on a float field.
    pub fn has_field(&self) -> bool {
        FIELD_KINDS.contains(&self.name())
    }

    fn op(&self) -> Op {
        let (i, v) = (self.field, self.value);
        match self.name() {
            "drop" => Op::Drop,
            "burst" => Op::Burst {
                bad: false,
                p: self.p,
                r: self.r,
                loss_bad: self.loss_bad,
                loss_good: self.loss_good,
            },
            "delay" => Op::Delay {
                delay_ns: self.delay_ns,
                jitter_ns: self.jitter_ns,
                jitter_dist: self.jitter_dist,
                reorder: self.reorder,
            },
            "duplicate" => Op::Duplicate,
            "reorder" => Op::Reorder,
            "freeze" => Op::Freeze,
            "corrupt" => Op::Corrupt {
                bits: self.bits.max(1),
            },
            "nan" => Op::SetNan(i),
            "inf" => Op::SetInf(i),
            "set" => Op::Set(i, v),
            "add" => Op::Add(i, v),
            "ramp" => Op::Ramp(i, v),
            "noise" => Op::Noise(i, v),
            _ => Op::Scale(i, v),
        }
    }
}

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
        jitter_dist: u32,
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
    kind: &'static str,
    /// Index of the fault in the run's fault list (config faults, then live ones).
    index: usize,
    /// The config's name; None for a live slot (named `live-<k>` in the ledger).
    name: Option<String>,
    /// A live slot not yet given a fault.
    free: bool,
    start_ns: u64,
    end_ns: u64,
    probability: f64,
    rng: Rng,
    injected: u64,
    first_ns: u64,
    last_ns: u64,
    overflow: u64,
    /// (time, seq) of every event, up to the capacity reserved at start-up.
    events: Vec<(u64, u64)>,
    /// The same, in the port's ledger file (it survives a SIGKILL of this process).
    mirror: Option<crate::ledger::Slot>,
}

impl Active {
    fn new(
        p: &FaultParams,
        index: usize,
        name: Option<String>,
        window: (u64, u64),
        capacity: usize,
    ) -> Self {
        Active {
            op: p.op(),
            kind: p.name(),
            index,
            name,
            free: false,
            start_ns: window.0,
            end_ns: window.1,
            probability: p.probability,
            rng: Rng::new(p.seed),
            injected: 0,
            first_ns: 0,
            last_ns: 0,
            overflow: 0,
            events: Vec::with_capacity(capacity),
            mirror: None,
        }
    }
}

/// Label of live fault `k` (the run's k-th live injection).
pub fn live_label(k: usize) -> String {
    format!("live-{k}")
}

/// The topic faults of one port, with their ledgers and the samples they hold.
pub struct TopicFaults<T: Message> {
    faults: Vec<Active>,
    topic: String,
    side: &'static str,
    reader: String,
    /// Faults declared in the config (live slots have the indices after them).
    configured: usize,
    /// Delayed samples: (due, arrival order, sample); fixed capacity.
    held: Vec<(u64, u64, T)>,
    arrivals: u64,
    /// reorder: the sample waiting for its successor.
    pending: Option<T>,
    /// freeze: the last sample sent.
    last_sent: Option<T>,
    /// A freeze fault is among the slots: the last sample sent is kept even while idle.
    has_freeze: bool,
    /// The ledger file the faults also book into (see `persist`).
    mapping: Option<crate::ledger::Mapping>,
}

impl<T: Message> TopicFaults<T> {
    /// Compiles the faults of `topic` at port `at` from the run's `faults`, plus `live`
    /// spare slots; `base_ns` is the run's time zero (0 in lockstep, the epoch otherwise),
    /// `rate_hz` the topic's sample rate and `run_s` the run's length (they size the
    /// ledgers). Allocates here, never later. None when there is nothing to inject.
    pub fn new(
        topic: &str,
        faults: &[FaultConfig],
        at: Side,
        live: usize,
        base_ns: u64,
        rate_hz: f64,
        run_s: f64,
    ) -> Result<Option<Self>, String> {
        let mut out = vec![];
        for (index, f) in faults
            .iter()
            .enumerate()
            .filter(|(_, f)| f.acts_at(topic, at))
        {
            let mut params = FaultParams::of(f, 0)?;
            if params.has_field() {
                params.field = T::field_index(f.field.as_deref().unwrap_or("")).map_err(|e| {
                    format!(
                        "fault {:?} on topic {topic:?} ({}): {e}",
                        f.label(),
                        T::NAME
                    )
                })?;
            }
            if params.name() == "corrupt" && core::mem::size_of::<T>() <= HEADER_BYTES {
                return Err(format!(
                    "fault {:?}: {} has no payload to corrupt",
                    f.label(),
                    T::NAME
                ));
            }
            // An armed fault waits for `flightloop inject` (see `arm`).
            let window = if f.armed {
                (u64::MAX, u64::MAX)
            } else {
                (
                    base_ns + (f.start_s * 1e9) as u64,
                    if f.end_s().is_finite() {
                        base_ns + (f.end_s() * 1e9) as u64
                    } else {
                        u64::MAX
                    },
                )
            };
            let span_s = if f.armed {
                run_s
            } else {
                f.end_s().min(run_s) - f.start_s
            };
            let capacity = (span_s.max(0.0) * rate_hz * params.probability * 1.2 + 64.0)
                .min(MAX_LEDGER as f64) as usize;
            out.push(Active::new(
                &params,
                index,
                Some(f.label()),
                window,
                capacity,
            ));
        }
        for k in 0..live {
            let mut a = Active::new(
                &FaultParams::default(),
                faults.len() + k,
                None,
                (u64::MAX, u64::MAX),
                LIVE_LEDGER,
            );
            a.free = true;
            out.push(a);
        }
        if out.is_empty() {
            return Ok(None);
        }
        let (side, reader) = match at {
            Side::Publish => ("publish", String::new()),
            Side::Receive(r) => ("receive", r.to_string()),
        };
        let has_freeze = out.iter().any(|a| matches!(a.op, Op::Freeze));
        Ok(Some(TopicFaults {
            faults: out,
            topic: topic.to_string(),
            side,
            reader,
            configured: faults.len(),
            held: Vec::with_capacity(HOLD),
            arrivals: 0,
            pending: None,
            last_sent: None,
            has_freeze,
            mapping: None,
        }))
    }

    /// Gives live fault `index` (of the run's list) a free slot and switches it on for
    /// [start, end). A repeat of the same request only renews the window. False when no
    /// slot is free or the request does not fit this topic's sample (field out of range,
    /// no payload to corrupt). Real-time safe: no allocation.
    pub fn install(&mut self, index: usize, p: &FaultParams, start_ns: u64, end_ns: u64) -> bool {
        if let Some(a) = self.faults.iter_mut().find(|a| !a.free && a.index == index) {
            a.start_ns = start_ns;
            a.end_ns = end_ns;
            return true;
        }
        let fits = p.kind < TOPIC_KINDS.len()
            && p.invalid().is_none()
            && (!p.has_field() || p.field < T::FLOAT_WORDS)
            && (p.name() != "corrupt" || core::mem::size_of::<T>() > HEADER_BYTES);
        if !fits {
            return false;
        }
        let Some(a) = self.faults.iter_mut().find(|a| a.free) else {
            return false;
        };
        if let Some(m) = a.mirror {
            let mut name = [0u8; 24];
            let n = crate::ledger::live_name(index - self.configured, &mut name);
            m.set_name(&name[..n], p.name());
        }
        if p.name() == "freeze" && !self.has_freeze {
            // Replays start from the next sample, not one from before the request.
            self.has_freeze = true;
            self.last_sent = None;
        }
        a.op = p.op();
        a.kind = p.name();
        a.index = index;
        a.free = false;
        a.start_ns = start_ns;
        a.end_ns = end_ns;
        a.probability = p.probability;
        a.rng = Rng::new(p.seed);
        true
    }

    /// True when no fault acts at `now_ns` and nothing is held: the sample can go straight
    /// through (`pass`), the common case of a port ready for injection.
    #[inline]
    pub fn idle(&self, now_ns: u64) -> bool {
        self.held.is_empty()
            && self.pending.is_none()
            && self
                .faults
                .iter()
                .all(|a| now_ns < a.start_ns || now_ns >= a.end_ns)
    }

    /// True when samples are held (a delay, or the first of a reordered pair).
    #[inline]
    pub fn holds(&self) -> bool {
        !self.held.is_empty() || self.pending.is_some()
    }

    /// Notes a sample that went straight through (`idle`): a later freeze replays it.
    #[inline]
    pub fn pass(&mut self, sample: &T) {
        if self.has_freeze {
            self.last_sent = Some(*sample);
        }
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
        // A reorder window that closed on the first of a pair: that sample goes out now,
        // before this one (late by a period, in order).
        if self.pending.is_some()
            && !self
                .faults
                .iter()
                .any(|a| matches!(a.op, Op::Reorder) && now_ns >= a.start_ns && now_ns < a.end_ns)
        {
            if let Some(p) = self.pending.take() {
                send(p)?;
            }
        }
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
                    jitter_dist,
                    reorder,
                } => {
                    let jitter = if jitter_ns > 0 {
                        let j = jitter_ns as f64;
                        let x = match jitter_dist {
                            1 => a.rng.normal().abs() * j,
                            2 => -(1.0 - a.rng.uniform()).ln() * j,
                            _ => a.rng.uniform() * j,
                        };
                        x.min(10.0 * j) as u64
                    } else {
                        0
                    };
                    if self.held.len() < HOLD {
                        Self::book(a, seq, now_ns);
                        self.arrivals += 1;
                        let order = if reorder { 0 } else { self.arrivals };
                        self.held.push((
                            now_ns.saturating_add(delay_ns).saturating_add(jitter),
                            order,
                            sample,
                        ));
                        return Ok(());
                    }
                    a.overflow += 1;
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

    /// Sends the held samples that are due (all of them when `now_ns` is u64::MAX): a
    /// receiving side calls it on every read, a publisher on every publish.
    pub fn release_due(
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
        if a.injected == 0 {
            a.first_ns = now_ns;
        }
        let listed = a.events.len();
        if listed < a.events.capacity() {
            a.events.push((now_ns, seq));
        }
        a.injected += 1;
        a.last_ns = now_ns;
        if let Some(m) = &a.mirror {
            m.book(listed, now_ns, seq, a.injected, a.first_ns);
        }
    }

    /// Books every event into the ledger file `path` as well, so that the ledger survives
    /// a SIGKILL of this process (`ledger::read` reads it back). Call at start-up.
    pub fn persist(&mut self, path: &std::path::Path, base_ns: u64) -> std::io::Result<()> {
        let caps: Vec<usize> = self.faults.iter().map(|a| a.events.capacity()).collect();
        let m = crate::ledger::Mapping::create(
            path,
            &self.topic,
            self.side,
            &self.reader,
            base_ns,
            &caps,
        )?;
        for (i, a) in self.faults.iter_mut().enumerate() {
            let slot = m.slot(i);
            if let Some(n) = &a.name {
                slot.set_name(n.as_bytes(), a.kind);
            }
            a.mirror = Some(slot);
        }
        self.mapping = Some(m);
        Ok(())
    }

    /// Switches fault `index` (of the run's list) on for [start, end); an end at or before
    /// now switches it off. Real-time safe: two stores.
    #[inline]
    pub fn arm(&mut self, index: usize, start_ns: u64, end_ns: u64) {
        for a in self
            .faults
            .iter_mut()
            .filter(|a| !a.free && a.index == index)
        {
            a.start_ns = start_ns;
            a.end_ns = end_ns;
        }
    }

    /// Samples all faults of this port have acted on (real-time safe).
    pub fn injected(&self) -> u64 {
        self.faults.iter().map(|a| a.injected).sum()
    }

    /// The ledger (after the run: allocates). Unused live slots are left out.
    pub fn records(&self) -> Vec<FaultRecord> {
        self.faults
            .iter()
            .filter(|a| !a.free)
            .map(|a| FaultRecord {
                name: a
                    .name
                    .clone()
                    .unwrap_or_else(|| live_label(a.index - self.configured)),
                kind: a.kind.to_string(),
                topic: self.topic.clone(),
                side: self.side.to_string(),
                reader: self.reader.clone(),
                injected: a.injected,
                first_ns: a.first_ns,
                last_ns: a.last_ns,
                seqs: a.events.iter().take(LEDGER_SEQS).map(|e| e.1).collect(),
                overflow: a.overflow,
                unlisted: a.injected - a.events.len() as u64,
                events: a.events.clone(),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wire_values_of_fault_kinds_and_jitters_do_not_move() {
        // Live requests carry these indices between processes of possibly different
        // builds: reordering them is a protocol change (see TOPIC_KINDS).
        let wire: [(&str, u32); 14] = [
            ("drop", 0),
            ("burst", 1),
            ("delay", 2),
            ("duplicate", 3),
            ("reorder", 4),
            ("freeze", 5),
            ("corrupt", 6),
            ("nan", 7),
            ("inf", 8),
            ("set", 9),
            ("add", 10),
            ("ramp", 11),
            ("noise", 12),
            ("scale", 13),
        ];
        for (k, v) in wire {
            assert_eq!(
                TOPIC_KINDS.iter().position(|x| *x == k),
                Some(v as usize),
                "{k}"
            );
        }
        assert_eq!(JITTERS, ["uniform", "normal", "exponential"]);
    }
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
        let mut tf = TopicFaults::<Synthetic>::new("t", faults, Side::Publish, 0, 0, 1000.0, 10.0)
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
        let e = TopicFaults::<Synthetic>::new("t", &[f], Side::Publish, 0, 0, 1000.0, 1.0)
            .err()
            .unwrap();
        assert!(e.contains("values[0..13]"), "{e}");
        let f = FaultConfig {
            kind: "kill".into(),
            ..Default::default()
        };
        assert!(f.problems("fault[1]")[0].contains("fault[1].target"));
    }

    #[test]
    fn gilbert_elliott_probabilities_are_checked_for_every_kind() {
        // A burst fault needs p and r in 0..1, and its losses in 0..1.
        let mut b = fault("burst");
        b.p = None;
        b.r = Some(0.5);
        b.loss_bad = Some(1.5);
        let pb = b.problems("fault[0]");
        assert!(
            pb.iter()
                .any(|m| m.contains("fault[0].p: a burst fault needs p")),
            "{pb:?}"
        );
        assert!(pb
            .iter()
            .any(|m| m.contains("fault[0].loss_bad: 1.5 is a loss probability")));
        assert!(!pb.iter().any(|m| m.contains("fault[0].r")), "{pb:?}");
        // Another kind ignores them, but a value that is no probability is refused (a NaN
        // did not survive a live request's round trip: a fuzz finding).
        let mut d = fault("delay");
        d.delay_ms = Some(2.0);
        assert!(
            d.problems("fault[1]").is_empty(),
            "{:?}",
            d.problems("fault[1]")
        );
        d.loss_bad = Some(f64::NAN);
        let pd = d.problems("fault[1]");
        assert!(
            pd.iter()
                .any(|m| m.contains("fault[1].loss_bad: NaN is a probability")),
            "{pd:?}"
        );
    }

    #[test]
    fn live_slots_install_renew_and_refuse() {
        let mut tf = TopicFaults::<Synthetic>::new("t", &[], Side::Publish, 2, 0, 1000.0, 1.0)
            .unwrap()
            .unwrap();
        let nan = FaultParams {
            kind: 7,
            field: 3,
            probability: 1.0,
            ..Default::default()
        };
        assert!(tf.idle(0), "free slots never act");
        // A field the sample does not have, a probability outside 0..1: refused.
        assert!(!tf.install(5, &FaultParams { field: 13, ..nan }, 0, 10));
        assert!(!tf.install(
            5,
            &FaultParams {
                probability: 1.5,
                ..nan
            },
            0,
            10
        ));
        assert!(tf.install(5, &nan, 2_000_000, 4_000_000));
        // The same request again renews the window, it takes no second slot.
        assert!(tf.install(5, &nan, 2_000_000, 5_000_000));
        let drop = FaultParams {
            kind: 0,
            probability: 1.0,
            ..Default::default()
        };
        assert!(tf.install(6, &drop, 7_000_000, 8_000_000));
        assert!(!tf.install(7, &drop, 0, 1), "both slots are taken");
        let mut sent = vec![];
        for k in 1..=10u64 {
            let mut s = Synthetic::default();
            s.header.seq = k;
            s.header.checksum = checksum_of(&s);
            tf.process(s, k * 1_000_000, &mut |x| {
                sent.push(x);
                Ok(())
            })
            .unwrap();
        }
        // NaN on samples at 2, 3, 4 ms; sample 7 dropped.
        let nans: Vec<u64> = sent
            .iter()
            .filter(|s| s.values[3].is_nan())
            .map(|s| s.header.seq)
            .collect();
        assert_eq!(nans, vec![2, 3, 4]);
        assert_eq!(sent.len(), 9);
        let r = tf.records();
        assert_eq!(r.len(), 2);
        assert_eq!(
            (r[0].name.as_str(), r[0].kind.as_str(), r[0].injected),
            ("live-5", "nan", 3)
        );
        assert_eq!((r[1].name.as_str(), r[1].seqs.clone()), ("live-6", vec![7]));
        assert_eq!(
            r[0].events,
            vec![(2_000_000, 2), (3_000_000, 3), (4_000_000, 4)]
        );
    }

    #[test]
    fn a_closing_reorder_window_sends_the_waiting_sample_in_order() {
        let mut f = fault("reorder");
        f.duration_s = Some(0.0025);
        let (sent, r) = run(&[f], 6);
        let seqs: Vec<u64> = sent.iter().map(|s| s.header.seq).collect();
        // 1 and 2 swapped; 3 waits for its pair, the window closes: 3 then 4, in order.
        assert_eq!(seqs, vec![2, 1, 3, 4, 5, 6]);
        assert_eq!(r[0].injected, 1);
    }

    #[test]
    fn sides_and_readers_select_the_port() {
        let mut f = fault("drop");
        f.side = Some("receive".into());
        f.reader = Some("a".into());
        assert!(f.acts_at("t", Side::Receive("a")));
        assert!(!f.acts_at("t", Side::Receive("b")));
        assert!(!f.acts_at("t", Side::Publish));
        f.reader = None;
        assert!(f.acts_at("t", Side::Receive("b")), "every reader");
        f.side = Some("sideways".into());
        assert!(f.problems("fault[0]")[0].contains("fault[0].side"));
        let mut g = fault("drop");
        g.reader = Some("a".into());
        assert!(g.problems("fault[2]")[0].contains("fault[2].reader: only a receive-side"));
        g.reader = None;
        g.name = Some("live-3".into());
        assert!(g.problems("fault[2]")[0].contains("reserved"));
    }

    #[test]
    fn delay_jitter_follows_its_distribution() {
        // 20 000 samples 100 us apart, each held 5 ms plus its jitter (scale 2 ms), released
        // in due order at the first publish after it is due: the mean hold is 5 ms plus the
        // jitter's mean (uniform 1 ms, half-normal 2 sqrt(2 / pi) = 1.596 ms, exponential
        // 2 ms; the cap at 10 x the scale removes e^-10 of it) plus half a step (0.05 ms) of
        // release granularity. Standard error of the mean under 0.015 ms: within 0.1 ms.
        for (dist, mean_jitter_ms) in [
            ("uniform", 1.0),
            ("normal", 2.0 * (2.0 / core::f64::consts::PI).sqrt()),
            ("exponential", 2.0),
        ] {
            let mut f = fault("delay");
            f.delay_ms = Some(5.0);
            f.jitter_ms = Some(2.0);
            f.jitter = Some(dist.into());
            f.reorder = true;
            f.seed = 9;
            let mut tf = TopicFaults::<Synthetic>::new("t", &[f], Side::Publish, 0, 0, 1e4, 3.0)
                .unwrap()
                .unwrap();
            let step = 100_000u64;
            let mut held_ms = vec![];
            for k in 1..=20_000u64 {
                let mut s = Synthetic::default();
                s.header.seq = k;
                s.header.stamp_ns = k * step;
                s.header.checksum = checksum_of(&s);
                tf.process(s, k * step, &mut |x| {
                    held_ms.push((k * step - x.header.stamp_ns) as f64 * 1e-6);
                    Ok(())
                })
                .unwrap();
            }
            let mean = held_ms.iter().sum::<f64>() / held_ms.len() as f64;
            let want = 5.0 + mean_jitter_ms + 0.05;
            assert!(held_ms.len() > 19_000, "{dist}: {}", held_ms.len());
            assert!(
                (mean - want).abs() < 0.1,
                "{dist}: mean hold {mean} ms, want {want}"
            );
            assert!(
                held_ms.iter().all(|h| *h <= 5.0 + 20.0 + 0.1),
                "{dist}: capped"
            );
        }
        let mut f = fault("delay");
        f.delay_ms = Some(1.0);
        f.jitter = Some("pareto".into());
        assert!(f.problems("fault[0]")[0].contains("fault[0].jitter: \"pareto\""));
    }
}
