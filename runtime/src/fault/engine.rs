//! What a port does to its samples: the active faults of one port, the samples they
//! hold, and the ledger they keep (in memory and in the port's ledger file).

use super::params::Op;
use super::{
    FaultConfig, FaultKind, FaultParams, FaultRecord, HOLD, LEDGER_SEQS, LIVE_LEDGER, MAX_LEDGER,
};
use crate::bus::BusError;
use crate::msg::{checksum_of, Message, HEADER_BYTES};

/// Which port of a topic injects: its publisher, the subscriber of loop `reader`, or the
/// Zenoh bridge of host `here` that brings the topic in from host `from`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side<'a> {
    Publish,
    Receive(&'a str),
    Bridge { from: &'a str, here: &'a str },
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

struct Active {
    op: Op,
    kind: FaultKind,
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
    mirror: Option<crate::fault::ledger::Slot>,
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
            kind: p.kind,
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

/// What one fault does with a sample (see `TopicFaults::act`).
enum Act {
    /// Nothing (or the sample was changed in place).
    Pass,
    /// The sample is not sent (dropped, lost in a burst).
    Swallow,
    /// The sample is sent twice.
    Duplicate,
    /// The sample is held until `due_ns` (in arrival order unless `reorder`).
    Hold { due_ns: u64, reorder: bool },
    /// The sample is the first or second of a swapped pair.
    Pair,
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
    /// Samples swallowed since the last one let through: announced in the next one's header
    /// (`msg::FLAG_SWALLOWED_SHIFT`), so a reader tells them from samples superseded.
    swallowed: u32,
    /// The ledger file the faults also book into (see `persist`).
    mapping: Option<crate::fault::ledger::Mapping>,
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
            out.push(Self::compile(f, index, topic, base_ns, rate_hz, run_s)?);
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
            Side::Bridge { here, .. } => ("bridge", here.to_string()),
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
            swallowed: 0,
            mapping: None,
        }))
    }

    /// Fault `f` (number `index` of the run's list) at a port of `topic`, its window from
    /// `base_ns` and its ledger sized for `rate_hz` over the part of `run_s` it spans.
    fn compile(
        f: &FaultConfig,
        index: usize,
        topic: &str,
        base_ns: u64,
        rate_hz: f64,
        run_s: f64,
    ) -> Result<Active, String> {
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
        if params.kind == FaultKind::Corrupt && core::mem::size_of::<T>() <= HEADER_BYTES {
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
        Ok(Active::new(
            &params,
            index,
            Some(f.label()),
            window,
            capacity,
        ))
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
        let fits = p.invalid().is_none()
            && (!p.has_field() || p.field < T::FLOAT_WORDS)
            && (p.kind != FaultKind::Corrupt || core::mem::size_of::<T>() > HEADER_BYTES);
        if !fits {
            return false;
        }
        let Some(a) = self.faults.iter_mut().find(|a| a.free) else {
            return false;
        };
        if let Some(m) = a.mirror {
            let mut name = [0u8; 24];
            let n = crate::fault::ledger::live_name(index - self.configured, &mut name);
            m.set_name(&name[..n], p.name());
        }
        if p.kind == FaultKind::Freeze && !self.has_freeze {
            // Replays start from the next sample, not one from before the request.
            self.has_freeze = true;
            self.last_sent = None;
        }
        a.op = p.op();
        a.kind = p.kind;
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
            && self.swallowed == 0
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
        self.close_reorder(now_ns, send)?;
        let seq = sample.header().seq;
        if let Some(mut frozen) = self.freeze(&sample, seq, now_ns) {
            self.announce_swallowed(&mut frozen);
            return send(frozen);
        }
        let mut touched = false;
        let mut dup = false;
        for i in 0..self.faults.len() {
            let room = self.held.len() < HOLD;
            match Self::act(
                &mut self.faults[i],
                &mut sample,
                seq,
                now_ns,
                room,
                &mut touched,
            ) {
                Act::Pass => {}
                Act::Swallow => {
                    self.swallowed = self.swallowed.saturating_add(1);
                    return Ok(());
                }
                Act::Duplicate => dup = true,
                Act::Hold { due_ns, reorder } => {
                    self.arrivals += 1;
                    let order = if reorder { 0 } else { self.arrivals };
                    self.held.push((due_ns, order, sample));
                    return Ok(());
                }
                Act::Pair => match self.pending.take() {
                    None => {
                        self.pending = Some(sample);
                        return Ok(());
                    }
                    Some(first) => {
                        // The later sample goes first: the earlier one arrives old.
                        Self::book(&mut self.faults[i], first.header().seq, now_ns);
                        send(sample)?;
                        return send(first);
                    }
                },
            }
        }
        if touched {
            sample.header_mut().flags |= crate::msg::FLAG_FAULT_INJECTED;
            sample.header_mut().checksum = checksum_of(&sample);
        }
        self.announce_swallowed(&mut sample);
        self.last_sent = Some(sample);
        send(sample)?;
        if dup {
            send(sample)?;
        }
        Ok(())
    }

    /// Announces in `sample`'s header how many samples were swallowed since the last one let
    /// through. A checksum that held is redone; one that did not (a corrupted sample on the
    /// receive side) stays wrong, so the reader still refuses the sample.
    #[inline]
    fn announce_swallowed(&mut self, sample: &mut T) {
        if self.swallowed == 0 {
            return;
        }
        let valid = sample.header().checksum == checksum_of(sample);
        let max = crate::msg::FLAG_SWALLOWED_MASK >> crate::msg::FLAG_SWALLOWED_SHIFT;
        let h = sample.header_mut();
        h.flags = (h.flags & !crate::msg::FLAG_SWALLOWED_MASK)
            | (self.swallowed.min(max) << crate::msg::FLAG_SWALLOWED_SHIFT);
        if valid {
            sample.header_mut().checksum = checksum_of(sample);
        }
        self.swallowed = 0;
    }

    /// A reorder window that closed on the first of a pair: that sample goes out now,
    /// before the next one (late by a period, in order).
    #[inline]
    fn close_reorder(
        &mut self,
        now_ns: u64,
        send: &mut dyn FnMut(T) -> Result<(), BusError>,
    ) -> Result<(), BusError> {
        let open = self
            .faults
            .iter()
            .any(|a| matches!(a.op, Op::Reorder) && now_ns >= a.start_ns && now_ns < a.end_ns);
        match self.pending.take() {
            Some(p) if !open => send(p),
            p => {
                self.pending = p;
                Ok(())
            }
        }
    }

    /// Freeze first and alone: the last sample sent goes out again, verbatim but for its
    /// header (fresh seq and stamp), whatever the other faults would have done.
    #[inline]
    fn freeze(&mut self, sample: &T, seq: u64, now_ns: u64) -> Option<T> {
        for a in self.faults.iter_mut() {
            if matches!(a.op, Op::Freeze) && now_ns >= a.start_ns && now_ns < a.end_ns {
                let hit = a.probability >= 1.0 || a.rng.uniform() < a.probability;
                if let (true, Some(g)) = (hit, self.last_sent) {
                    let mut h = *sample.header();
                    h.flags |= crate::msg::FLAG_FAULT_INJECTED;
                    let mut frozen = g;
                    *frozen.header_mut() = h;
                    frozen.header_mut().checksum = checksum_of(&frozen);
                    Self::book(a, seq, now_ns);
                    return Some(frozen);
                }
            }
        }
        None
    }

    /// What fault `a` does to `sample` (number `seq`) at `now_ns`; `room` says whether a
    /// delayed sample can be held, `touched` that a field changed (the checksum is redone).
    #[inline]
    fn act(
        a: &mut Active,
        sample: &mut T,
        seq: u64,
        now_ns: u64,
        room: bool,
        touched: &mut bool,
    ) -> Act {
        if now_ns < a.start_ns || now_ns >= a.end_ns {
            return Act::Pass;
        }
        let hit = a.probability >= 1.0 || a.rng.uniform() < a.probability;
        if let Some(act) = Self::burst(a, seq, now_ns, hit) {
            return act;
        }
        if !hit {
            return Act::Pass;
        }
        match a.op {
            Op::Drop => {
                Self::book(a, seq, now_ns);
                Act::Swallow
            }
            Op::Delay {
                delay_ns,
                jitter_ns,
                jitter_dist,
                reorder,
            } => {
                let jitter = Self::jitter(a, jitter_ns, jitter_dist);
                if room {
                    Self::book(a, seq, now_ns);
                    let due_ns = now_ns.saturating_add(delay_ns).saturating_add(jitter);
                    return Act::Hold { due_ns, reorder };
                }
                a.overflow += 1;
                Act::Pass
            }
            Op::Duplicate => {
                Self::book(a, seq, now_ns);
                Act::Duplicate
            }
            Op::Reorder => Act::Pair,
            Op::Freeze | Op::Burst { .. } => Act::Pass,
            Op::Corrupt { bits } => {
                // After the checksum: only the subscriber's check can catch it.
                if *touched {
                    sample.header_mut().checksum = checksum_of(sample);
                    *touched = false;
                }
                Self::flip(a, sample, bits);
                Self::book(a, seq, now_ns);
                Act::Pass
            }
            Op::SetNan(i)
            | Op::SetInf(i)
            | Op::Set(i, _)
            | Op::Add(i, _)
            | Op::Ramp(i, _)
            | Op::Noise(i, _)
            | Op::Scale(i, _) => {
                Self::set_field(a, &mut sample.floats_mut()[i], now_ns);
                *touched = true;
                Self::book(a, seq, now_ns);
                Act::Pass
            }
        }
    }

    /// A Gilbert-Elliott burst's act on sample `seq` (None when `a` is another fault): its
    /// state moves on every sample, hit or not, and a hit sample is lost with the state's
    /// loss probability.
    #[inline]
    fn burst(a: &mut Active, seq: u64, now_ns: u64, hit: bool) -> Option<Act> {
        let Op::Burst {
            bad,
            p,
            r,
            loss_bad,
            loss_good,
        } = &mut a.op
        else {
            return None;
        };
        *bad = if *bad {
            a.rng.uniform() >= *r
        } else {
            a.rng.uniform() < *p
        };
        let loss = if *bad { *loss_bad } else { *loss_good };
        if hit && a.rng.uniform() < loss {
            Self::book(a, seq, now_ns);
            return Some(Act::Swallow);
        }
        Some(Act::Pass)
    }

    /// A field fault on float word `x`.
    #[inline]
    fn set_field(a: &mut Active, x: &mut f64, now_ns: u64) {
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
    }

    /// A delay's jitter [ns] drawn from its distribution (at most 10 x `jitter_ns`).
    #[inline]
    fn jitter(a: &mut Active, jitter_ns: u64, jitter_dist: u32) -> u64 {
        if jitter_ns == 0 {
            return 0;
        }
        let j = jitter_ns as f64;
        let x = match jitter_dist {
            1 => a.rng.normal().abs() * j,
            2 => -(1.0 - a.rng.uniform()).ln() * j,
            _ => a.rng.uniform() * j,
        };
        x.min(10.0 * j) as u64
    }

    /// Flips `bits` random payload bits of `sample`.
    #[inline]
    fn flip(a: &mut Active, sample: &mut T, bits: u32) {
        let n = core::mem::size_of::<T>() - HEADER_BYTES;
        // SAFETY: flipping bits of plain data within the sample's payload.
        let bytes = unsafe {
            core::slice::from_raw_parts_mut((sample as *mut T as *mut u8).add(HEADER_BYTES), n)
        };
        for _ in 0..bits {
            let bit = (a.rng.next_u64() % (n as u64 * 8)) as usize;
            bytes[bit / 8] ^= 1 << (bit % 8);
        }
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
        let m = crate::fault::ledger::Mapping::create(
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
                slot.set_name(n.as_bytes(), a.kind.name());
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
                kind: a.kind,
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
