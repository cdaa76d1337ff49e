//! Fixed-layout samples exchanged between loop processes.
//!
//! Every sample is `#[repr(C)]`, `Copy` and `ZeroCopySend`, starts with a [`Header`], and has
//! its size and alignment checked at compile time. The iceoryx2 type name of each sample carries
//! [`LAYOUT_VERSION`], and each service is created with the `flightloop.layout` attribute, so a
//! peer built with another layout is refused when it opens the topic (see `bus`).
//!
//! The runtime's own samples are here (the header, control, stats, parameter state, missions,
//! the synthetic payload); it knows nothing of flight, and the flight sample types (state,
//! sensors, setpoints, actuators) are the stack's (`flightloop_stack::msg`), declared with
//! the same [`message!`](crate::message).

use core::fmt::Debug;
/// The derive and trait every sample type needs (`#[derive(ZeroCopySend)]`, with
/// `#[repr(C)]` and `#[type_name("...")]`), re-exported so that a user's crate defines
/// its own sample types without naming iceoryx2.
pub use iceoryx2::prelude::ZeroCopySend;

/// Version of the sample layouts below. Bump it whenever a field of any sample changes.
pub const LAYOUT_VERSION: u32 = 3;

/// `Header::flags` bit: the payload is valid (a producer clears it when it has nothing good).
pub const FLAG_VALID: u32 = 1 << 0;
/// `Header::flags` bit: a fault injector touched this sample (set by the fault layer).
pub const FLAG_FAULT_INJECTED: u32 = 1 << 1;
/// `Header::flags` bit: the producer is in a failsafe mode.
pub const FLAG_FAILSAFE: u32 = 1 << 2;

/// `Header::flags` bits 8..31: how many samples the fault layer swallowed (dropped, lost in
/// a burst) on this sample's way since the previous sample it let through, saturating. A
/// reader counts a missing sequence number as lost only when one was announced: a sample
/// that was sent and superseded before a read is not lost, however late its publisher's
/// stamp made it look (a VM preempting the publisher between stamp and send).
pub const FLAG_SWALLOWED_SHIFT: u32 = 8;
/// The bits of [`FLAG_SWALLOWED_SHIFT`].
pub const FLAG_SWALLOWED_MASK: u32 = !0 << FLAG_SWALLOWED_SHIFT;

/// The samples swallowed just before the one with header `h` (see [`FLAG_SWALLOWED_SHIFT`]).
#[inline]
pub fn swallowed_before(h: &Header) -> u64 {
    (h.flags >> FLAG_SWALLOWED_SHIFT) as u64
}

/// `FLAG_FAILSAFE` when `on`, else no flag: what a law ORs into its output's header while it
/// flies its failsafe (the node's stats snapshot then says so, and the MAVLink bridge tells
/// the ground station).
#[inline]
pub fn failsafe_flag(on: bool) -> u32 {
    if on {
        FLAG_FAILSAFE
    } else {
        0
    }
}

/// The header every sample starts with (DESIGN.md, "Samples").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct Header {
    /// Per-publisher sequence number, starting at 1; a gap means loss.
    pub seq: u64,
    /// When the sample was published [ns, CLOCK_MONOTONIC, or sim time in lockstep].
    pub stamp_ns: u64,
    /// When the sensor sample this one descends from was taken [ns]; propagated by every loop.
    pub origin_ns: u64,
    /// The plant tick the data belongs to (lockstep bookkeeping).
    pub tick: u64,
    /// Publisher id (a hash of the publishing loop's name).
    pub source: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// CRC-32 (IEEE) of the whole sample with this field zero, set by the publisher and
    /// checked by every subscriber: a corrupted sample is counted and never used.
    pub checksum: u32,
    /// The publishing process's instance (its pid): a restarted publisher starts its
    /// sequence numbers again, and readers see the new instance instead of reordering.
    pub instance: u32,
}

/// Size of [`Header`] [bytes].
pub const HEADER_BYTES: usize = 48;
const _: () = assert!(core::mem::size_of::<Header>() == HEADER_BYTES);

/// A fixed-layout sample: what `bus` can carry.
pub trait Message: Copy + Debug + Default + ZeroCopySend + 'static {
    /// Readable type name, used in errors and reports.
    const NAME: &'static str;
    /// The header at the start of the sample.
    fn header(&self) -> &Header;
    /// The header, mutable (the publisher fills seq and stamps).
    fn header_mut(&mut self) -> &mut Header;
    /// The f64 fields right after the header, in order: (name, length). Checked for
    /// non-finite values by every subscriber and addressable by fault injection.
    const FIELDS: &'static [(&'static str, usize)];
    /// Number of f64 words after the header that `FIELDS` covers.
    const FLOAT_WORDS: usize;
    /// Physical limits of fields, every element: (field, lowest, highest). Every subscriber
    /// drops a sample outside them (counted as out of range); an input's `limits` in the
    /// config add their own.
    const LIMITS: &'static [(&'static str, f64, f64)] = &[];
    /// Every field after the header, in order: the float `FIELDS`, then the rest. It covers
    /// the sample to its last byte (checked at compile time), so a schema made from it
    /// describes the bytes exactly.
    const LAYOUT: &'static [Field];

    /// The f64 words after the header.
    #[inline]
    fn floats(&self) -> &[f64] {
        // SAFETY: `message!` asserts that the sample is repr(C), 8-aligned, starts with the
        // header and that FLOAT_WORDS f64 fields follow it within its size.
        unsafe {
            core::slice::from_raw_parts(
                (self as *const Self as *const u8).add(HEADER_BYTES) as *const f64,
                Self::FLOAT_WORDS,
            )
        }
    }

    /// The f64 words after the header, mutable (fault injection).
    #[inline]
    fn floats_mut(&mut self) -> &mut [f64] {
        // SAFETY: as in `floats`; the borrow is exclusive.
        unsafe {
            core::slice::from_raw_parts_mut(
                (self as *mut Self as *mut u8).add(HEADER_BYTES) as *mut f64,
                Self::FLOAT_WORDS,
            )
        }
    }

    /// The word index of field `name` or `name[i]`, with the fields listed when unknown.
    fn field_index(name: &str) -> Result<usize, String> {
        field_index_in(Self::NAME, Self::FIELDS, name)
    }

    /// True when every float field is finite.
    #[inline]
    fn all_finite(&self) -> bool {
        self.floats().iter().all(|v| v.is_finite())
    }
}

/// The word index of field `name` or `name[i]` among `fields` of sample type `type_name`,
/// with the fields listed when unknown.
pub fn field_index_in(
    type_name: &str,
    fields: &[(&str, usize)],
    name: &str,
) -> Result<usize, String> {
    field_span_in(type_name, fields, name).map(|(at, _)| at)
}

/// The words field `name` covers in `fields`: (first word, count); `name[i]` is one word,
/// a bare array name all of its elements.
pub fn field_span_in(
    type_name: &str,
    fields: &[(&str, usize)],
    name: &str,
) -> Result<(usize, usize), String> {
    let (base, idx) = match name.split_once('[') {
        Some((b, rest)) => (
            b,
            Some(
                rest.strip_suffix(']')
                    .and_then(|i| i.parse::<usize>().ok())
                    .ok_or_else(|| format!("field {name:?}: write it as name or name[i]"))?,
            ),
        ),
        None => (name, None),
    };
    let mut at = 0;
    for (n, len) in fields {
        if *n == base {
            return match idx {
                Some(i) if i >= *len => Err(format!("field {name:?}: {base} has {len} elements")),
                Some(i) => Ok((at + i, 1)),
                None => Ok((at, *len)),
            };
        }
        at += len;
    }
    let known: Vec<String> = fields
        .iter()
        .map(|(n, l)| {
            if *l == 1 {
                n.to_string()
            } else {
                format!("{n}[0..{l}]")
            }
        })
        .collect();
    Err(format!(
        "field {name:?}: {type_name} has no such float field; its fields: {}",
        if known.is_empty() {
            "none".into()
        } else {
            known.join(", ")
        }
    ))
}

/// What a port carries, for validating a config's field names against it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MsgInfo {
    pub name: &'static str,
    pub fields: &'static [(&'static str, usize)],
    pub limits: &'static [(&'static str, f64, f64)],
}

impl MsgInfo {
    pub const fn of<T: Message>() -> Self {
        MsgInfo {
            name: T::NAME,
            fields: T::FIELDS,
            limits: T::LIMITS,
        }
    }
}

/// Word ranges and limits: each (first word, count, lowest, highest) of `limits` resolved
/// against `fields`.
pub fn resolve_limits(
    type_name: &str,
    fields: &[(&str, usize)],
    limits: &[(&str, f64, f64)],
) -> Result<Vec<(usize, usize, f64, f64)>, String> {
    limits
        .iter()
        .map(|(f, lo, hi)| field_span_in(type_name, fields, f).map(|(a, n)| (a, n, *lo, *hi)))
        .collect()
}

/// The CRC-32 of `s` with its checksum field zero.
#[inline]
pub fn checksum_of<T: Message>(s: &T) -> u32 {
    let mut c = *s;
    c.header_mut().checksum = 0;
    // SAFETY: a Message is repr(C) plain data; reading its bytes is sound. Padding bytes are
    // part of the copy as written by the publisher (samples are built from Default).
    let bytes = unsafe {
        core::slice::from_raw_parts(&c as *const T as *const u8, core::mem::size_of::<T>())
    };
    crc32fast::hash(bytes)
}

/// The primitive type of a sample field (what a schema names it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prim {
    U32,
    U64,
    F64,
}

impl Prim {
    /// Size and alignment [bytes] (repr(C) on this target and CDR agree on both).
    pub const fn size(self) -> usize {
        match self {
            Prim::U32 => 4,
            Prim::U64 | Prim::F64 => 8,
        }
    }
    /// The ROS 2 message (.msg) name of the type.
    pub const fn ros2(self) -> &'static str {
        match self {
            Prim::U32 => "uint32",
            Prim::U64 => "uint64",
            Prim::F64 => "float64",
        }
    }
}

/// One field of a sample's full layout: name, type and element count (1 for a scalar).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub prim: Prim,
    pub len: usize,
}

/// The header's fields, in order.
pub const HEADER_LAYOUT: &[Field] = &[
    Field {
        name: "seq",
        prim: Prim::U64,
        len: 1,
    },
    Field {
        name: "stamp_ns",
        prim: Prim::U64,
        len: 1,
    },
    Field {
        name: "origin_ns",
        prim: Prim::U64,
        len: 1,
    },
    Field {
        name: "tick",
        prim: Prim::U64,
        len: 1,
    },
    Field {
        name: "source",
        prim: Prim::U32,
        len: 1,
    },
    Field {
        name: "flags",
        prim: Prim::U32,
        len: 1,
    },
    Field {
        name: "checksum",
        prim: Prim::U32,
        len: 1,
    },
    Field {
        name: "instance",
        prim: Prim::U32,
        len: 1,
    },
];

/// Where a layout starting at byte `start` ends, each field aligned to its type's size (the
/// rule repr(C) and CDR share).
pub const fn layout_end(start: usize, fields: &[Field]) -> usize {
    let mut at = start;
    let mut i = 0;
    while i < fields.len() {
        let a = fields[i].prim.size();
        at = at.div_ceil(a) * a + a * fields[i].len;
        i += 1;
    }
    at
}

const _: () = assert!(layout_end(0, HEADER_LAYOUT) == HEADER_BYTES);

/// The byte offset of field `name` in a sample whose fields after the header are `layout`
/// (header fields first), or None.
pub fn field_offset(layout: &[Field], name: &str) -> Option<usize> {
    let mut at = 0usize;
    for f in HEADER_LAYOUT.iter().chain(layout) {
        let a = f.prim.size();
        at = at.div_ceil(a) * a;
        if f.name == name {
            return Some(at);
        }
        at += a * f.len;
    }
    None
}

/// Makes a `#[repr(C)]` struct a sample type: `message!(Type, "Name", size_bytes, [(float
/// field, length), ...])`, optionally followed by `limits [(field, lowest, highest), ...]`
/// and `tail [(field, Prim, length), ...]` for the non-float fields after the floats. The
/// struct starts with `header: Header`, then the f64 fields in order, then the tail; its
/// size, alignment and layout are checked at compile time. A user's crate uses it for its
/// own sample types (examples/custom-loop), and registers them with
/// `Registry::with_topic::<T>()` so that echo, hz, the recorder, replay and the bridges
/// know them.
#[macro_export]
macro_rules! message {
    ($t:ident, $name:literal, $size:expr, [$(($f:literal, $n:expr)),*]) => {
        $crate::message!($t, $name, $size, [$(($f, $n)),*], limits [], tail []);
    };
    ($t:ident, $name:literal, $size:expr, [$(($f:literal, $n:expr)),*], limits [$(($lf:literal, $lo:expr, $hi:expr)),*]) => {
        $crate::message!($t, $name, $size, [$(($f, $n)),*], limits [$(($lf, $lo, $hi)),*], tail []);
    };
    ($t:ident, $name:literal, $size:expr, [$(($f:literal, $n:expr)),*], tail [$(($tf:literal, $tp:ident, $tn:expr)),*]) => {
        $crate::message!($t, $name, $size, [$(($f, $n)),*], limits [], tail [$(($tf, $tp, $tn)),*]);
    };
    ($t:ident, $name:literal, $size:expr, [$(($f:literal, $n:expr)),*], limits [$(($lf:literal, $lo:expr, $hi:expr)),*], tail [$(($tf:literal, $tp:ident, $tn:expr)),*]) => {
        impl $crate::msg::Message for $t {
            const NAME: &'static str = $name;
            const FIELDS: &'static [(&'static str, usize)] = &[$(($f, $n)),*];
            const FLOAT_WORDS: usize = 0 $(+ $n)*;
            const LIMITS: &'static [(&'static str, f64, f64)] = &[$(($lf, $lo, $hi)),*];
            const LAYOUT: &'static [$crate::msg::Field] = &[
                $($crate::msg::Field { name: $f, prim: $crate::msg::Prim::F64, len: $n },)*
                $($crate::msg::Field { name: $tf, prim: $crate::msg::Prim::$tp, len: $tn },)*
            ];
            fn header(&self) -> &$crate::msg::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut $crate::msg::Header {
                &mut self.header
            }
        }
        const _: () = assert!(core::mem::size_of::<$t>() == $size);
        const _: () = assert!(core::mem::align_of::<$t>() == 8);
        const _: () = assert!(core::mem::offset_of!($t, header) == 0);
        const _: () = assert!($crate::msg::HEADER_BYTES + 8 * (0 $(+ $n)*) <= $size);
        // The full layout covers the sample to its last byte: no field left out of a schema.
        const _: () = assert!($crate::msg::layout_end($crate::msg::HEADER_BYTES, <$t as $crate::msg::Message>::LAYOUT) == $size);
    };
}

/// Periodic snapshot of a loop's timing, published on the loop's stats topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.LoopStats.v3")]
pub struct LoopStatsSnapshot {
    pub header: Header,
    /// Releases executed so far.
    pub releases: u64,
    /// Releases skipped because of overruns.
    pub skipped: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Wake-up lateness p50 / p99 / max so far [ns].
    pub wakeup_lateness_ns: [u64; 3],
    /// Execution time p50 / p99 / max so far [ns].
    pub execution_ns: [u64; 3],
    /// Response time p50 / p99 / max so far [ns].
    pub response_ns: [u64; 3],
    /// Input faults detected so far, summed over the loop's inputs, by `stats::Detect`
    /// index: lost (the gap detector), duplicates, reordered, stale, corrupted, non-finite, repeated, out of
    /// range.
    pub input_faults: [u64; 8],
    /// Samples this loop's fault injectors (its ports) have acted on so far: what is lost
    /// from the ledger if the process is killed.
    pub faults_injected: u64,
}
message!(
    LoopStatsSnapshot,
    "LoopStatsSnapshot",
    48 + 21 * 8,
    [],
    tail[
        ("releases", U64, 1),
        ("skipped", U64, 1),
        ("deadline_misses", U64, 1),
        ("wakeup_lateness_ns", U64, 3),
        ("execution_ns", U64, 3),
        ("response_ns", U64, 3),
        ("input_faults", U64, 8),
        ("faults_injected", U64, 1)
    ]
);

/// What a control message asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// Nothing (a default sample).
    None = 0,
    /// Stop the loop set.
    Stop = 1,
    /// Switch the fault `fault_id` on.
    FaultOn = 2,
    /// Switch the fault `fault_id` off.
    FaultOff = 3,
    /// Install the live fault `fault_id` described by the request and switch it on.
    FaultSpec = 4,
    /// Set live parameter `field` (its index in the kind's parameter table) of loop
    /// `target` to `value`; `seed` is the request's id (resends of one id apply once),
    /// `topic` the requesting process's pid; `bits` 0 for `flightloop param set`, else
    /// `MAVLINK_REQUEST | system id` for a MAVLink PARAM_SET through the bridge.
    ParamSet = 5,
}

/// `Control::bits` of a ParamSet the MAVLink bridge sends (with the system id in the low
/// byte).
pub const MAVLINK_REQUEST: u32 = 0x100;

/// Control message from the supervisor (or `flightloop inject`) to the loops.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.Control.v3")]
pub struct Control {
    pub header: Header,
    /// A `ControlKind` as u32.
    pub kind: u32,
    /// Which fault (index into the run's fault table).
    pub fault_id: u32,
    /// Which loop it is for, as the `source` hash; 0 for all.
    pub target: u32,
    /// FaultOn / FaultSpec: how long [ms], from `header.origin_ns`.
    pub duration_ms: u32,
    /// FaultSpec (a live fault the config did not declare; `fault_id` is its index in the
    /// run's list, after the config's faults): the topic, as `source_id` of its name.
    pub topic: u32,
    /// The kind's wire value (`fault::FaultKind::wire`: its index in `FaultKind::TOPIC`).
    pub fault_kind: u32,
    /// 0 publish side, 1 receive side (`target` = the reader, 0 for every reader).
    pub side: u32,
    /// Float word index of the field.
    pub field: u32,
    pub bits: u32,
    /// delay: release in due order.
    pub reorder: u32,
    /// delay: index into `fault::JITTERS`.
    pub jitter_dist: u32,
    pub _pad: u32,
    pub seed: u64,
    pub value: f64,
    pub probability: f64,
    pub delay_ms: f64,
    pub jitter_ms: f64,
    pub p: f64,
    pub r: f64,
    pub loss_bad: f64,
    pub loss_good: f64,
}
message!(
    Control,
    "Control",
    48 + 16 + 32 + 8 + 64,
    [],
    tail[
        ("kind", U32, 1),
        ("fault_id", U32, 1),
        ("target", U32, 1),
        ("duration_ms", U32, 1),
        ("topic", U32, 1),
        ("fault_kind", U32, 1),
        ("side", U32, 1),
        ("field", U32, 1),
        ("bits", U32, 1),
        ("reorder", U32, 1),
        ("jitter_dist", U32, 1),
        ("_pad", U32, 1),
        ("seed", U64, 1),
        ("value", F64, 1),
        ("probability", F64, 1),
        ("delay_ms", F64, 1),
        ("jitter_ms", F64, 1),
        ("p", F64, 1),
        ("r", F64, 1),
        ("loss_bad", F64, 1),
        ("loss_good", F64, 1)
    ]
);

impl Control {
    /// The control kind, or `None` for an unknown value.
    pub fn control_kind(&self) -> ControlKind {
        match self.kind {
            1 => ControlKind::Stop,
            2 => ControlKind::FaultOn,
            3 => ControlKind::FaultOff,
            4 => ControlKind::FaultSpec,
            5 => ControlKind::ParamSet,
            _ => ControlKind::None,
        }
    }
}

/// Most live parameters one loop kind declares.
pub const MAX_LIVE_PARAMS: usize = 16;

/// A loop's live parameters and what became of the last request to change one, published
/// on `params/<loop>` at its first release, after each request and every 100 ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.ParamState.v4")]
pub struct ParamState {
    pub header: Header,
    /// The live parameters' values, in the kind's table order (NaN past `count`).
    pub values: [f64; MAX_LIVE_PARAMS],
    /// The last request: the value before it and after it (the same when refused).
    pub last_old: f64,
    pub last_new: f64,
    /// Requests applied and refused so far.
    pub applied: u64,
    pub refused: u64,
    /// The last request's id (0 for a `[[param]]` of the config).
    pub last_request: u64,
    /// Live parameters the kind declares.
    pub count: u32,
    /// The last request's parameter (index in the kind's table).
    pub last_index: u32,
    /// 0: applied; else a `param_refusal` code.
    pub last_result: u32,
    /// The last mission's outcome: 0 flown, else a `param_refusal` code (4: the law refused
    /// it).
    pub mission_result: u32,
    /// The last mission taken (`Mission::id`; 0: the config's waypoints).
    pub mission_id: u64,
    /// A kind that flies a mission: the active waypoint and how many there are (0 and 0
    /// for the others).
    pub mission_active: u32,
    pub mission_count: u32,
}
message!(
    ParamState,
    "ParamState",
    48 + 18 * 8 + 24 + 16 + 16,
    [("values", 16), ("last_old", 1), ("last_new", 1)],
    tail[
        ("applied", U64, 1),
        ("refused", U64, 1),
        ("last_request", U64, 1),
        ("count", U32, 1),
        ("last_index", U32, 1),
        ("last_result", U32, 1),
        ("mission_result", U32, 1),
        ("mission_id", U64, 1),
        ("mission_active", U32, 1),
        ("mission_count", U32, 1)
    ]
);

/// Most waypoints of a mission sent to a running loop.
pub const MAX_MISSION: usize = 32;

/// A mission for a running loop that flies waypoints, on `mission/<loop>` (the MAVLink
/// bridge sends what a ground station uploaded): it replaces the loop's waypoints at its next
/// release, and the loop flies them from the first. Its `params/<loop>` then carries the id.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.Mission.v1")]
pub struct Mission {
    pub header: Header,
    /// Waypoints north, east, down [m], `count` of them one after the other (0 after).
    pub waypoints: [f64; 3 * MAX_MISSION],
    /// The upload's id: a loop applies each id once.
    pub id: u64,
    pub count: u32,
    /// Who sent it: the MAVLink system id and the bridge's pid.
    pub system: u32,
    pub pid: u32,
    pub _pad: u32,
}
impl Default for Mission {
    fn default() -> Self {
        Mission {
            header: Header::default(),
            waypoints: [0.0; 3 * MAX_MISSION],
            id: 0,
            count: 0,
            system: 0,
            pid: 0,
            _pad: 0,
        }
    }
}
message!(
    Mission,
    "Mission",
    48 + 3 * MAX_MISSION * 8 + 8 + 16,
    [("waypoints", 96)],
    tail[
        ("id", U64, 1),
        ("count", U32, 1),
        ("system", U32, 1),
        ("pid", U32, 1),
        ("_pad", U32, 1)
    ]
);

/// Why a loop refused a parameter change (`ParamState::last_result`).
pub fn param_refusal(code: u32) -> &'static str {
    match code {
        0 => "applied",
        1 => "no such parameter",
        2 => "not changeable while running",
        3 => "out of range",
        4 => "the law refused it",
        _ => "unknown",
    }
}

/// A generic sample for synthetic loop sets and benchmarks: the header plus 13 values, the
/// size of a vehicle state (152 bytes in iceoryx2's terms with its own header).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.Synthetic.v3")]
pub struct Synthetic {
    pub header: Header,
    /// Payload values.
    pub values: [f64; 13],
}
message!(Synthetic, "Synthetic", 48 + 13 * 8, [("values", 13)]);

/// Stable 32-bit id of a loop name (FNV-1a), used as `Header::source`.
pub const fn source_id(name: &str) -> u32 {
    let bytes = name.as_bytes();
    let mut hash: u32 = 0x811c_9dc5;
    let mut i = 0;
    while i < bytes.len() {
        hash ^= bytes[i] as u32;
        hash = hash.wrapping_mul(0x0100_0193);
        i += 1;
    }
    hash
}

/// Asserts that field `f` (a path such as `header.instance`) of sample type `T` sits where
/// `T::LAYOUT` says, the check a type's schema rests on: `assert_field_at!(MyType, thrust)`.
/// For a crate's tests of its own sample types, as the runtime's and the stack's do.
#[macro_export]
macro_rules! assert_field_at {
    ($t:ty, $($f:ident).+) => {
        assert_eq!(
            $crate::msg::field_offset(
                <$t as $crate::msg::Message>::LAYOUT,
                stringify!($($f).+).rsplit('.').next().unwrap()
            ),
            Some(core::mem::offset_of!($t, $($f).+)),
            "{}::{}",
            stringify!($t),
            stringify!($($f).+)
        )
    };
}

/// Whether iceoryx2 type name `name` (of a `#[type_name("...")]`) is flightloop's and carries
/// the current [`LAYOUT_VERSION`]: `flightloop.<Name>.v<LAYOUT_VERSION>`.
pub fn carries_layout_version(name: &str) -> bool {
    name.starts_with("flightloop.") && name.ends_with(&format!(".v{LAYOUT_VERSION}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_carry_the_layout_version() {
        // SAFETY: type_name only returns the attribute string.
        let names = unsafe {
            [
                <LoopStatsSnapshot as ZeroCopySend>::type_name(),
                <Control as ZeroCopySend>::type_name(),
                <Synthetic as ZeroCopySend>::type_name(),
            ]
        };
        for n in names {
            assert!(carries_layout_version(n), "{n}");
        }
    }

    #[test]
    fn every_layout_field_sits_where_the_struct_has_it() {
        use crate::assert_field_at as at;
        at!(LoopStatsSnapshot, releases);
        at!(LoopStatsSnapshot, response_ns);
        at!(LoopStatsSnapshot, input_faults);
        at!(LoopStatsSnapshot, faults_injected);
        at!(Control, kind);
        at!(Control, jitter_dist);
        at!(Control, seed);
        at!(Control, value);
        at!(Control, loss_good);
        at!(Synthetic, values);
        assert_eq!(field_offset(Control::LAYOUT, "no_such"), None);
    }

    #[test]
    fn a_runtime_sample_without_floats_has_no_float_words() {
        assert_eq!(LoopStatsSnapshot::FLOAT_WORDS, 0);
        assert_eq!(Synthetic::FLOAT_WORDS, Synthetic::default().values.len());
    }

    #[test]
    fn the_checksum_sees_every_bit_but_its_own() {
        let mut s = Synthetic::default();
        s.values[5] = 1.5;
        let c = checksum_of(&s);
        s.header.checksum = c;
        assert_eq!(checksum_of(&s), c, "the field itself is excluded");
        for bit in [
            0usize,
            63,
            8 * HEADER_BYTES + 3,
            8 * core::mem::size_of::<Synthetic>() - 1,
        ] {
            let mut t = s;
            // SAFETY: flipping a bit of plain data.
            let bytes = unsafe {
                core::slice::from_raw_parts_mut(
                    &mut t as *mut Synthetic as *mut u8,
                    core::mem::size_of::<Synthetic>(),
                )
            };
            bytes[bit / 8] ^= 1 << (bit % 8);
            assert_ne!(checksum_of(&t), c, "bit {bit}");
        }
    }

    #[test]
    fn source_id_is_fnv1a() {
        // FNV-1a 32 of "a" is 0xe40c292c (reference value of the algorithm).
        assert_eq!(source_id("a"), 0xe40c_292c);
        assert_ne!(source_id("attitude"), source_id("velocity"));
    }

    #[test]
    fn control_kind_round_trips() {
        for k in [
            ControlKind::Stop,
            ControlKind::FaultOn,
            ControlKind::FaultOff,
        ] {
            let c = Control {
                kind: k as u32,
                ..Default::default()
            };
            assert_eq!(c.control_kind(), k);
        }
        let c = Control {
            kind: 99,
            ..Default::default()
        };
        assert_eq!(c.control_kind(), ControlKind::None);
    }
}
