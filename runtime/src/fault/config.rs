//! The `[[fault]]` table of a loop set and its validation: every problem names the field
//! and the fix.

use serde::{Deserialize, Serialize};

use super::{FaultKind, Side, JITTERS, MAX_CORRUPT_BITS, SIDES};

/// One `[[fault]]` table.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// Name in the ledger and the report (default: kind@topic).
    pub name: Option<String>,
    pub kind: FaultKind,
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
        self.kind.is_topic()
    }

    /// True for a fault on the receiving side.
    pub fn is_receive(&self) -> bool {
        self.side.as_deref() == Some("receive")
    }

    /// True for a fault on the link between hosts: a topic fault on the `bridge` side, or a
    /// partition.
    pub fn is_bridge(&self) -> bool {
        self.side.as_deref() == Some("bridge") || self.kind.is_link()
    }

    /// True when this fault acts at port `at` of topic `topic`: a topic fault at its side,
    /// or a partition of either end of the bridge that brings the topic in.
    pub fn acts_at(&self, topic: &str, at: Side) -> bool {
        if let (FaultKind::Partition, Side::Bridge { from, here }) = (self.kind, at) {
            return from != here
                && self
                    .target
                    .as_deref()
                    .is_some_and(|h| h == from || h == here);
        }
        self.is_topic_fault()
            && self.topic.as_deref() == Some(topic)
            && match at {
                Side::Publish => self.side.as_deref().is_none_or(|s| s == "publish"),
                Side::Receive(reader) => {
                    self.is_receive() && self.reader.as_deref().is_none_or(|r| r == reader)
                }
                Side::Bridge { from, here } => from != here && self.is_bridge(),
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
    fn probability_problems(&self, k: FaultKind, at: &str) -> Vec<String> {
        let mut p = vec![];
        let given = [
            ("p", self.p),
            ("r", self.r),
            ("loss_bad", self.loss_bad),
            ("loss_good", self.loss_good),
        ];
        for (i, (n, v)) in given.into_iter().enumerate() {
            let ok = v.is_none_or(|v| (0.0..=1.0).contains(&v));
            match (k == FaultKind::Burst, i < 2) {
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
        let k = self.kind;
        let topic = k.is_topic();
        if topic && self.topic.is_none() {
            p.push(format!("{at}.topic: a {k} fault acts on a topic; name it"));
        }
        if k.is_link() {
            if self.target.is_none() {
                p.push(format!(
                    "{at}.target: a {k} fault cuts a host off from the others; name the host"
                ));
            }
            if self.topic.is_some() {
                p.push(format!(
                    "{at}.topic: a {k} cuts every topic between the hosts; for one topic use a topic fault with side = \"bridge\""
                ));
            }
        } else if !topic && self.target.is_none() {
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
        if k.acts_on_field() && self.field.is_none() {
            p.push(format!("{at}.field: a {k} fault needs the float field it acts on, e.g. field = \"position_ned[2]\""));
        }
        if k.takes_value() && !self.value.is_some_and(f64::is_finite) {
            p.push(format!("{at}.value: a {k} fault needs a finite value"));
        }
        if k == FaultKind::Delay && !self.delay_ms.is_some_and(|d| d.is_finite() && d > 0.0) {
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
        if k == FaultKind::Corrupt {
            if let Some(b) = self.bits.filter(|b| !(1..=MAX_CORRUPT_BITS).contains(b)) {
                p.push(format!(
                    "{at}.bits: {b}: flip 1 to {MAX_CORRUPT_BITS} bits per sample (the checksum catches one as surely as many)"
                ));
            }
        }
        p.extend(self.probability_problems(k, at));
        p.extend(self.process_and_port_problems(at));
        p
    }

    /// Problems of the process-fault fields and of where a topic fault acts: slow and hang
    /// needs, arming, the name, the side and the reader.
    fn process_and_port_problems(&self, at: &str) -> Vec<String> {
        let mut p = vec![];
        let k = self.kind;
        let topic = k.is_topic();
        if k == FaultKind::Slow && self.extra_us.is_none() {
            p.push(format!("{at}.extra_us: a slow fault needs extra_us"));
        }
        if self.armed && !topic {
            p.push(format!(
                "{at}.armed: only topic faults can be armed for live injection"
            ));
        } else if self.armed && self.is_bridge() {
            p.push(format!(
                "{at}.armed: a fault on the bridge acts in its window; live injection reaches the loops' ports, not the bridge"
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
                    "{at}.side: {side:?}: a topic fault acts on the \"publish\" side (every reader), the \"receive\" side (one reader's link) or the \"bridge\" side (the Zenoh link into the reading host)"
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
        if k == FaultKind::Hang && self.duration_s.is_none() {
            p.push(format!(
                "{at}.duration_s: a hang needs a duration (SIGCONT after it)"
            ));
        }
        p
    }
}

/// The `[[fault]]` tables of a `--faults` file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultFile {
    #[serde(rename = "fault", default)]
    pub faults: Vec<FaultConfig>,
}
