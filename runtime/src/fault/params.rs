//! A topic fault compiled to plain data: from a `[[fault]]` table at start-up, or from a
//! live request (`msg::Control`), which carries exactly these fields.

use super::{FaultConfig, FaultKind, JITTERS, MAX_CORRUPT_BITS};

/// (on the receive side the reader's inbox is sized from it).
pub const HOLD: usize = 256;

/// A topic fault's parameters as plain data: compiled from a `[[fault]]` table at start-up,
/// or carried by a live injection request (`msg::Control`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FaultParams {
    /// A topic kind.
    pub kind: FaultKind,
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
        if !f.kind.is_topic() && !f.kind.is_link() {
            return Err(format!(
                "fault {:?}: {} is not a topic fault kind",
                f.label(),
                f.kind
            ));
        }
        Ok(FaultParams {
            kind: f.kind,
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

    /// The parameters a live request carries; Err("kind") when its kind is no topic kind's
    /// wire value (a request from a newer build, or a corrupt one).
    pub fn of_control(c: &crate::msg::Control) -> Result<Self, &'static str> {
        let kind = FaultKind::from_wire(c.fault_kind).ok_or("kind")?;
        Ok(FaultParams {
            kind,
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
        })
    }

    /// Writes these parameters into a live request.
    pub fn to_control(&self, c: &mut crate::msg::Control) {
        // A topic kind always has a wire value (`of` and `of_control` make no other).
        c.fault_kind = self.kind.wire().unwrap_or(u32::MAX);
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
        if !self.kind.is_topic() {
            return Some("kind");
        }
        if !unit(self.probability) {
            return Some("probability");
        }
        match self.kind {
            FaultKind::Corrupt if !(1..=MAX_CORRUPT_BITS).contains(&self.bits) => Some("bits"),
            FaultKind::Burst
                if ![self.p, self.r, self.loss_bad, self.loss_good]
                    .into_iter()
                    .all(unit) =>
            {
                Some("p, r, loss_bad, loss_good")
            }
            k if k.takes_value() && !self.value.is_finite() => Some("value"),
            _ if self.jitter_dist as usize >= JITTERS.len() => Some("jitter"),
            _ => None,
        }
    }

    /// The kind's name.
    pub fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// True when the kind acts on a float field.
    pub fn has_field(&self) -> bool {
        self.kind.acts_on_field()
    }

    pub(super) fn op(&self) -> Op {
        use FaultKind as K;
        let (i, v) = (self.field, self.value);
        match self.kind {
            K::Drop => Op::Drop,
            K::Burst => Op::Burst {
                bad: false,
                p: self.p,
                r: self.r,
                loss_bad: self.loss_bad,
                loss_good: self.loss_good,
            },
            K::Delay => Op::Delay {
                delay_ns: self.delay_ns,
                jitter_ns: self.jitter_ns,
                jitter_dist: self.jitter_dist,
                reorder: self.reorder,
            },
            K::Duplicate => Op::Duplicate,
            K::Reorder => Op::Reorder,
            K::Freeze => Op::Freeze,
            K::Corrupt => Op::Corrupt {
                bits: self.bits.max(1),
            },
            K::Nan => Op::SetNan(i),
            K::Inf => Op::SetInf(i),
            K::Set => Op::Set(i, v),
            K::Add => Op::Add(i, v),
            K::Ramp => Op::Ramp(i, v),
            K::Noise => Op::Noise(i, v),
            K::Scale => Op::Scale(i, v),
            // `of` and `of_control` make topic kinds only; `install` refuses the rest.
            // A partition loses every sample that would cross.
            K::Kill | K::Hang | K::Hog | K::Slow | K::Partition => Op::Drop,
        }
    }
}

/// What a topic fault does to a sample, with its state.
pub(super) enum Op {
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
