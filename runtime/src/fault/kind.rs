//! The fault kinds: one enum for the `[[fault]]` tables, the wire format of live requests,
//! the ledger and the report, with what each kind needs and what detects it.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// What a fault does. Topic kinds act on a topic's samples at a port; process kinds are
/// carried out by the supervisor on a loop's process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub enum FaultKind {
    /// The sample is not sent.
    #[default]
    Drop,
    /// Gilbert-Elliott loss.
    Burst,
    /// Held `delay_ms` plus a jitter.
    Delay,
    /// Sent twice.
    Duplicate,
    /// Each pair of samples swapped.
    Reorder,
    /// The last good payload replayed with fresh stamps.
    Freeze,
    /// Payload bits flipped after the checksum.
    Corrupt,
    /// `field` set to NaN.
    Nan,
    /// `field` set to +Inf.
    Inf,
    /// `field` = `value`.
    Set,
    /// `field` += `value`.
    Add,
    /// `field` += `value` x time since start.
    Ramp,
    /// `field` += `value` x N(0, 1).
    Noise,
    /// `field` *= `value`.
    Scale,
    /// SIGKILL of the target loop.
    Kill,
    /// SIGSTOP, SIGCONT after the duration.
    Hang,
    /// A busy process on the target's core.
    Hog,
    /// The target spins `extra_us` more per release.
    Slow,
    /// Host `target` cut off from the others: the Zenoh bridges lose everything that would
    /// cross between it and them, both ways.
    Partition,
}

use FaultKind::*;

impl FaultKind {
    /// The kinds that act on a topic. A kind's index here is its wire value in a live
    /// request (`msg::Control::fault_kind`): append new kinds, never reorder, or raise
    /// `msg::LAYOUT_VERSION` (a test pins the order).
    pub const TOPIC: [FaultKind; 14] = [
        Drop, Burst, Delay, Duplicate, Reorder, Freeze, Corrupt, Nan, Inf, Set, Add, Ramp, Noise,
        Scale,
    ];
    /// The kinds that act on a process.
    pub const PROCESS: [FaultKind; 4] = [Kill, Hang, Hog, Slow];
    /// The kinds that act on the link between hosts (at their Zenoh bridges).
    pub const LINK: [FaultKind; 1] = [Partition];

    /// The kind's name in a config, a ledger and a report.
    pub const fn name(self) -> &'static str {
        match self {
            Drop => "drop",
            Burst => "burst",
            Delay => "delay",
            Duplicate => "duplicate",
            Reorder => "reorder",
            Freeze => "freeze",
            Corrupt => "corrupt",
            Nan => "nan",
            Inf => "inf",
            Set => "set",
            Add => "add",
            Ramp => "ramp",
            Noise => "noise",
            Scale => "scale",
            Kill => "kill",
            Hang => "hang",
            Hog => "hog",
            Slow => "slow",
            Partition => "partition",
        }
    }

    /// The kind named `name`.
    pub fn parse(name: &str) -> Option<Self> {
        Self::TOPIC
            .into_iter()
            .chain(Self::PROCESS)
            .chain(Self::LINK)
            .find(|k| k.name() == name)
    }

    /// The names of `kinds`, comma-separated (for messages).
    pub fn list(kinds: &[FaultKind]) -> String {
        kinds
            .iter()
            .map(|k| k.name())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The names of the topic kinds (for the CLI's possible values).
    pub fn topic_names() -> [&'static str; 14] {
        Self::TOPIC.map(FaultKind::name)
    }

    /// True for a kind the supervisor carries out on a process (kill, hang, hog, slow).
    pub const fn is_process(self) -> bool {
        matches!(self, Kill | Hang | Hog | Slow)
    }

    /// True for a kind that acts on the link between hosts (partition).
    pub const fn is_link(self) -> bool {
        matches!(self, Partition)
    }

    /// True for a kind that acts on a topic's samples.
    pub const fn is_topic(self) -> bool {
        !self.is_process() && !self.is_link()
    }

    /// The wire value of a topic kind; None for a process kind.
    pub fn wire(self) -> Option<u32> {
        Self::TOPIC
            .iter()
            .position(|k| *k == self)
            .map(|i| i as u32)
    }

    /// The topic kind of wire value `v`.
    pub fn from_wire(v: u32) -> Option<Self> {
        Self::TOPIC.get(v as usize).copied()
    }

    /// True when the kind acts on a float field (`field`).
    pub const fn acts_on_field(self) -> bool {
        matches!(self, Nan | Inf | Set | Add | Ramp | Noise | Scale)
    }

    /// True for a field kind that takes a `value`: the sample stays finite, so only a range
    /// check (or the closed loop) can see it.
    pub const fn takes_value(self) -> bool {
        matches!(self, Set | Add | Ramp | Noise | Scale)
    }

    /// The table fields a fault of this kind must give, besides `topic` / `target`.
    pub const fn needs(self) -> &'static [&'static str] {
        match self {
            Burst => &["p", "r"],
            Delay => &["delay_ms"],
            Nan | Inf => &["field"],
            Set | Add | Ramp | Noise | Scale => &["field", "value"],
            Hang => &["duration_s"],
            Slow => &["extra_us"],
            _ => &[],
        }
    }

    /// The transport check of a reader that sees this kind (a `stats::DETECT_NAMES` entry);
    /// None when only a range check or the closed loop can (see `takes_value`) or when it
    /// acts on a process.
    pub const fn detector(self) -> Option<&'static str> {
        match self {
            Drop | Burst | Partition => Some("gap"),
            Duplicate => Some("duplicate"),
            Reorder => Some("reordered"),
            Delay => Some("stale"),
            Freeze => Some("repeated"),
            Corrupt => Some("corrupted"),
            Nan | Inf => Some("non_finite"),
            _ => None,
        }
    }

    /// True for a loss: a long enough one also leaves the reader with an old sample before
    /// the next one shows the gap, so staleness sees it too.
    pub const fn is_loss(self) -> bool {
        matches!(self, Drop | Burst | Partition)
    }
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for FaultKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::parse(s).ok_or_else(|| {
            format!(
                "{s:?} is not a fault kind; topic faults: {}; process faults: {}; link faults: {}",
                Self::list(&Self::TOPIC),
                Self::list(&Self::PROCESS),
                Self::list(&Self::LINK)
            )
        })
    }
}

impl Serialize for FaultKind {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for FaultKind {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wire_values_of_topic_kinds_do_not_move() {
        // Live requests carry these values between processes of possibly different builds:
        // reordering them is a protocol change (see `FaultKind::TOPIC`).
        let wire = [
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
        for (v, name) in wire.iter().enumerate() {
            let k = FaultKind::parse(name).unwrap();
            assert_eq!(k.wire(), Some(v as u32), "{name}");
            assert_eq!(FaultKind::from_wire(v as u32), Some(k));
        }
        assert_eq!(FaultKind::from_wire(14), None);
        for k in FaultKind::PROCESS {
            assert_eq!(k.wire(), None, "{k}");
            assert!(k.is_process() && k.detector().is_none());
        }
    }

    #[test]
    fn names_round_trip_through_serde_and_unknown_ones_are_refused_with_the_list() {
        #[derive(Serialize, Deserialize)]
        struct T {
            kind: FaultKind,
        }
        for k in FaultKind::TOPIC.into_iter().chain(FaultKind::PROCESS) {
            let text = toml::to_string(&T { kind: k }).unwrap();
            assert_eq!(text.trim(), format!("kind = \"{}\"", k.name()));
            assert_eq!(toml::from_str::<T>(&text).unwrap().kind, k);
        }
        let e = toml::from_str::<T>("kind = \"explode\"").err().unwrap();
        let e = e.to_string();
        assert!(e.contains("\"explode\" is not a fault kind"), "{e}");
        assert!(
            e.contains("drop, burst") && e.contains("kill, hang, hog, slow"),
            "{e}"
        );
    }

    #[test]
    fn every_field_kind_names_its_field_and_every_value_kind_its_value() {
        for k in FaultKind::TOPIC {
            assert_eq!(k.acts_on_field(), k.needs().contains(&"field"), "{k}");
            assert_eq!(k.takes_value(), k.needs().contains(&"value"), "{k}");
            // A kind is seen by a transport check, or it keeps the sample finite.
            assert!(k.detector().is_some() != k.takes_value(), "{k}");
        }
    }
}
