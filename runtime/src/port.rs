//! The port layer: what a loop's inputs and outputs add to the transport ([`crate::bus`]).
//!
//! A [`Publisher`] numbers, stamps and checksums each sample and passes it through the
//! publish-side faults of its topic. A [`Subscriber`] passes what arrives through the
//! receive-side faults, checks it (checksum, finite floats, limits, sequence), books it in
//! its [`InputStats`] (gaps, duplicates, reordering, staleness, ages), holds back in lockstep
//! what a reader may not see yet, and returns the newest sample with its age.

use core::time::Duration;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::cell::{Cell, RefCell};
use std::rc::Rc;

use crate::bus::{Bus, BusError, Connector, Qos, ReceiveError, Receiver, Sender};
use crate::msg::Message;
use crate::stats::{self, InputStats};

impl Bus {
    /// A publisher of `T` on `topic`.
    pub fn publisher<T: Message>(&self, topic: &str, qos: Qos) -> Result<Publisher<T>, BusError> {
        Ok(Publisher {
            link: self.sender(topic, qos)?,
            seq: Rc::new(Cell::new(0)),
            flags: Rc::new(Cell::new(0)),
            source: self.source(),
            instance: std::process::id(),
            faults: None,
        })
    }

    /// A subscriber of `T` on `topic`. `max_age_ns` is the age above which a used sample
    /// counts as stale.
    pub fn subscriber<T: Message>(
        &self,
        topic: &str,
        qos: Qos,
        max_age_ns: u64,
    ) -> Result<Subscriber<T>, BusError> {
        Ok(Subscriber {
            link: self.receiver(topic, qos)?,
            listener: None,
            last: None,
            held: [None; HELD],
            held_arrivals: 0,
            seq_checked: true,
            gated: true,
            max_age_ns,
            stats: Rc::new(RefCell::new(InputStats {
                latest_value: qos.depth == 1,
                ..InputStats::new(topic)
            })),
            limits: vec![],
            faults: None,
            inbox: std::collections::VecDeque::new(),
            refused: 0,
        })
    }
}

/// Puts `x` into `slot`, shared: the port keeps one handle, the caller gets the other.
fn share<X>(slot: &mut Option<Rc<RefCell<X>>>, x: X) -> Rc<RefCell<X>> {
    let rc = Rc::new(RefCell::new(x));
    *slot = Some(rc.clone());
    rc
}

/// Publishes `T` on one topic, filling the header's seq, stamp and source.
pub struct Publisher<T: Message> {
    link: Sender<T>,
    seq: Rc<Cell<u64>>,
    /// `Header::flags` of the last sample published (the node's stats say a loop is in
    /// failsafe when its last output says so).
    flags: Rc<Cell<u32>>,
    source: u32,
    instance: u32,
    faults: Option<Rc<RefCell<crate::fault::TopicFaults<T>>>>,
}

impl<T: Message> Publisher<T> {
    /// Installs the topic faults this publisher injects; returns a handle on their ledger.
    pub fn set_faults(
        &mut self,
        f: crate::fault::TopicFaults<T>,
    ) -> Rc<RefCell<crate::fault::TopicFaults<T>>> {
        share(&mut self.faults, f)
    }

    /// Publishes `sample` stamped now (simulated time and the current tick in lockstep). An
    /// `origin_ns` of 0 becomes the stamp (a new origin).
    #[inline]
    pub fn publish(&mut self, sample: T) -> Result<u64, BusError> {
        self.publish_at(sample, crate::lockstep::time_ns())
    }

    /// Publishes `sample` stamped `stamp_ns` (sim time in lockstep). Returns its seq.
    #[inline]
    pub fn publish_at(&mut self, mut sample: T, stamp_ns: u64) -> Result<u64, BusError> {
        let seq = self.seq.get() + 1;
        self.seq.set(seq);
        let h = sample.header_mut();
        h.seq = seq;
        h.stamp_ns = stamp_ns;
        h.source = self.source;
        h.instance = self.instance;
        if crate::lockstep::active() {
            h.tick = crate::lockstep::tick();
        }
        if h.origin_ns == 0 {
            h.origin_ns = stamp_ns;
        }
        self.flags.set(h.flags);
        sample.header_mut().checksum = crate::msg::checksum_of(&sample);
        match self.faults.clone() {
            Some(f) if !f.borrow().idle(stamp_ns) => {
                f.borrow_mut()
                    .process(sample, stamp_ns, &mut |s| self.send_raw(sent_now(s)))?
            }
            Some(f) => {
                f.borrow_mut().pass(&sample);
                self.send_raw(sample)?
            }
            None => self.send_raw(sample)?,
        }
        Ok(seq)
    }

    /// Sends `sample` exactly as given, header included (fault injection and replays).
    /// (A sample a fault held back goes through [`sent_now`] first.)
    #[inline]
    pub fn send_raw(&mut self, sample: T) -> Result<(), BusError> {
        Ok(self.link.send(sample)?)
    }

    /// Sequence number of the last sample published (0 before the first).
    pub fn last_seq(&self) -> u64 {
        self.seq.get()
    }

    /// A handle that connects this publisher to the subscribers that exist now (see
    /// `bus::Sender::connector`).
    pub fn connector(&self) -> Connector {
        self.link.connector()
    }

    /// Shared handle on the sequence counter (the node reports it at exit).
    pub fn seq_handle(&self) -> Rc<Cell<u64>> {
        self.seq.clone()
    }

    /// Shared handle on the flags of the last sample published.
    pub fn flags_handle(&self) -> Rc<Cell<u32>> {
        self.flags.clone()
    }

    /// The topic name.
    pub fn topic(&self) -> &str {
        self.link.topic()
    }
}

/// Samples a lockstep subscriber can hold back (a producer is at most one tick ahead).
const HELD: usize = 8;

/// In lockstep a sample is visible to readers from the tick after the one it was sent in,
/// by its header's tick. A sample a publish-side fault held back (a delay, the first of a
/// reordered pair) leaves at a later tick than it was made in: it takes the tick it is sent
/// in, or a reader that happens to read later in that same tick would see it and one that
/// read earlier would not (runs would depend on scheduling). The checksum is renewed only if
/// it held: a corrupted sample stays corrupted.
fn sent_now<T: Message>(mut s: T) -> T {
    if crate::lockstep::active() {
        let now = crate::lockstep::tick();
        if s.header().tick < now {
            let intact = s.header().checksum == crate::msg::checksum_of(&s);
            s.header_mut().tick = now;
            if intact {
                s.header_mut().checksum = crate::msg::checksum_of(&s);
            }
        }
    }
    s
}

/// A sample as a loop uses it.
#[derive(Debug, Clone, Copy)]
pub struct Received<T> {
    /// The newest sample known.
    pub sample: T,
    /// now - stamp_ns at the read [ns].
    pub age_ns: u64,
    /// True when the sample arrived since the previous read.
    pub fresh: bool,
}

/// Receives `T` from one topic.
pub struct Subscriber<T: Message> {
    link: Receiver<T>,
    listener: Option<Listener<ipc::Service>>,
    last: Option<T>,
    /// Lockstep: samples received before they may be used (from the current tick).
    /// Samples ahead of the current tick (lockstep), with their arrival number.
    held: [Option<(u64, T)>; HELD],
    held_arrivals: u64,
    /// Sequence bookkeeping applies (one publisher); off for multi-publisher topics.
    seq_checked: bool,
    /// Subject to lockstep visibility (false for the lockstep protocol's own topics).
    gated: bool,
    max_age_ns: u64,
    stats: Rc<RefCell<InputStats>>,
    /// Word spans with their limits: (first word, count, lowest, highest).
    limits: Vec<(usize, usize, f64, f64)>,
    /// Receive-side faults, and the samples they let through, in order (fixed capacity).
    faults: Option<Rc<RefCell<crate::fault::TopicFaults<T>>>>,
    inbox: std::collections::VecDeque<T>,
    /// Samples refused as corrupted since the last one booked: their headers cannot be
    /// trusted, so they are a gap at the next one, and lost (see `InputStats::observe_announced`).
    refused: u64,
}

impl<T: Message> Subscriber<T> {
    /// Installs receive-side faults between the transport and this reader's checks;
    /// returns a handle on their ledger.
    pub fn set_faults(
        &mut self,
        f: crate::fault::TopicFaults<T>,
    ) -> Rc<RefCell<crate::fault::TopicFaults<T>>> {
        // A delay fault can release its whole hold buffer at once.
        self.inbox = std::collections::VecDeque::with_capacity(crate::fault::HOLD + 8);
        share(&mut self.faults, f)
    }

    /// Sets the limits a sample's fields must lie within (first word, count, lowest,
    /// highest); a sample outside is counted as out of range and not used.
    pub fn set_limits(&mut self, limits: Vec<(usize, usize, f64, f64)>) {
        self.limits = limits;
    }

    /// The first held sample, in arrival order, that has become visible. Arrival order, not
    /// sequence order: whether a sample waited here or in the transport's buffer depends on
    /// when the reader happened to read, and must not change what it sees (a reordered pair
    /// stays reordered either way).
    fn take_held(&mut self) -> Option<T> {
        let mut best: Option<usize> = None;
        for (i, h) in self.held.iter().enumerate() {
            if let Some((n, s)) = h {
                if crate::lockstep::visible(s.header())
                    && best.is_none_or(|b| self.held[b].is_some_and(|(m, _)| m > *n))
                {
                    best = Some(i);
                }
            }
        }
        best.and_then(|i| self.held[i].take()).map(|(_, s)| s)
    }

    /// Next sample that may be used, unchecked: held ones first, then the transport; in
    /// lockstep, samples from the current tick are held back until they may be used.
    #[inline]
    fn next_visible(&mut self) -> Result<Option<T>, BusError> {
        let gated = crate::lockstep::active() && self.gated;
        if gated {
            if let Some(v) = self.take_held() {
                return Ok(Some(v));
            }
        }
        while let Some(v) = self.receive_raw_unbooked()? {
            if gated && !crate::lockstep::visible(v.header()) {
                match self.held.iter_mut().find(|h| h.is_none()) {
                    Some(slot) => {
                        self.held_arrivals += 1;
                        *slot = Some((self.held_arrivals, v));
                    }
                    None => {
                        let topic = self.link.topic().to_string();
                        return Err(ReceiveError::HoldFull { topic }.into());
                    }
                }
                continue;
            }
            return Ok(Some(v));
        }
        Ok(None)
    }

    /// Next usable sample, through the receive-side faults if any. Samples that fail the
    /// checks (checksum, finite floats, limits, sequence) are counted and skipped; a sample
    /// is booked when it is used.
    #[inline]
    fn receive_one(&mut self) -> Result<Option<T>, BusError> {
        let Some(f) = self.faults.clone() else {
            while let Some(v) = self.next_visible()? {
                if self.accept(&v) {
                    return Ok(Some(v));
                }
            }
            return Ok(None);
        };
        loop {
            while let Some(v) = self.inbox.pop_front() {
                if self.accept(&v) {
                    return Ok(Some(v));
                }
            }
            if f.borrow().holds() {
                let inbox = &mut self.inbox;
                f.borrow_mut()
                    .release_due(crate::lockstep::time_ns(), &mut |s| {
                        inbox.push_back(s);
                        Ok(())
                    })?;
                if !self.inbox.is_empty() {
                    continue;
                }
            }
            let Some(v) = self.next_visible()? else {
                return Ok(None);
            };
            // Straight through while no receive-side fault acts at the sample's stamp (the
            // common case: no clock read, no copy).
            if f.borrow().idle(v.header().stamp_ns) {
                f.borrow_mut().pass(&v);
                if self.accept(&v) {
                    return Ok(Some(v));
                }
                continue;
            }
            let inbox = &mut self.inbox;
            f.borrow_mut()
                .process(v, crate::lockstep::time_ns(), &mut |s| {
                    inbox.push_back(s);
                    Ok(())
                })?;
        }
    }

    /// Checks a received sample and books it: a bad checksum or a non-finite float field
    /// drops it (counted), an old or repeated sequence number is counted and not used.
    /// Returns true when `v` becomes the newest sample.
    #[inline]
    fn accept(&mut self, v: &T) -> bool {
        let h = v.header();
        let mut st = self.stats.borrow_mut();
        if h.checksum != crate::msg::checksum_of(v) {
            self.refused += 1;
            st.corrupted += 1;
            st.detected(stats::Detect::Corrupted, crate::lockstep::time_ns());
            return false;
        }
        // What was swallowed before this sample: announced by the fault layers it passed,
        // and refused here since the last sample booked.
        let swallowed = crate::msg::swallowed_before(h) + std::mem::take(&mut self.refused);
        if !v.all_finite() {
            // The checksum held, so the header is the publisher's: book the seq, drop the data.
            st.non_finite += 1;
            let now = crate::lockstep::time_ns();
            st.detected(stats::Detect::NonFinite, now);
            st.observe_announced(h.seq, h.stamp_ns, now, swallowed);
            return false;
        }
        let floats = v.floats();
        let outside = self
            .limits
            .iter()
            .any(|&(a, n, lo, hi)| floats[a..a + n].iter().any(|x| !(lo..=hi).contains(x)));
        if outside {
            st.out_of_range += 1;
            let now = crate::lockstep::time_ns();
            st.detected(stats::Detect::OutOfRange, now);
            st.observe_announced(h.seq, h.stamp_ns, now, swallowed);
            return false;
        }
        if !self.seq_checked {
            st.received += 1;
            drop(st);
            self.last = Some(*v);
            return true;
        }
        if st.first_seq != 0 && h.instance != st.last_instance {
            // The publisher was restarted: its numbering starts again.
            st.publisher_restarts += 1;
            st.first_seq = 0;
            st.last_seq = 0;
        }
        st.last_instance = h.instance;
        let now = if st.first_seq != 0 && h.seq != st.last_seq + 1 {
            crate::lockstep::time_ns()
        } else {
            0
        };
        match st.observe_announced(h.seq, h.stamp_ns, now, swallowed) {
            stats::SeqVerdict::Fresh => {
                if T::FLOAT_WORDS > 0 {
                    if let Some(prev) = &self.last {
                        let same = prev
                            .floats()
                            .iter()
                            .zip(v.floats())
                            .all(|(a, b)| a.to_bits() == b.to_bits());
                        if same {
                            st.repeated += 1;
                            st.detected(stats::Detect::Repeated, crate::lockstep::time_ns());
                        }
                    }
                }
                drop(st);
                self.last = Some(*v);
                true
            }
            _ => false,
        }
    }

    #[inline]
    fn receive_raw_unbooked(&mut self) -> Result<Option<T>, BusError> {
        Ok(self.link.receive()?)
    }

    /// The next unread sample in arrival order (queue topics), booked in the stats with its
    /// age now. The clock is read only when a sample came, after its checks: an empty poll
    /// costs no clock read, and the age is the sample's at its use.
    #[inline]
    pub fn recv(&mut self) -> Result<Option<T>, BusError> {
        let v = self.receive_one()?;
        if let Some(v) = &v {
            let now = crate::lockstep::time_ns();
            self.stats.borrow_mut().reading(now);
            self.book_age(now.saturating_sub(v.header().stamp_ns));
        }
        Ok(v)
    }

    #[inline]
    fn book_age(&mut self, age_ns: u64) {
        let mut st = self.stats.borrow_mut();
        st.age.saturating_record(age_ns);
        if let Some(r) = &st.age_interval {
            r.record(age_ns);
        }
        if age_ns > self.max_age_ns {
            st.stale += 1;
            // A clock read only when stale (lockstep: the simulated time).
            st.detected(stats::Detect::Stale, crate::lockstep::time_ns());
        }
    }

    /// Drains what arrived and returns the newest sample known with its age at `now_ns`,
    /// recording the age (and staleness) in the input's statistics. None before the first.
    #[inline]
    pub fn latest(&mut self, now_ns: u64) -> Result<Option<Received<T>>, BusError> {
        self.stats.borrow_mut().reading(now_ns);
        let mut fresh = false;
        while self.receive_one()?.is_some() {
            fresh = true;
        }
        let Some(sample) = self.last else {
            return Ok(None);
        };
        let age_ns = now_ns.saturating_sub(sample.header().stamp_ns);
        self.book_age(age_ns);
        if !fresh {
            self.stats.borrow_mut().no_new_data += 1;
        }
        Ok(Some(Received {
            sample,
            age_ns,
            fresh,
        }))
    }

    /// Tells the input its producer's period [ns], which decides which missing samples of a
    /// latest-value topic were lost rather than superseded (see `stats::surely_lost`).
    pub fn set_producer_period(&mut self, period_ns: u64) {
        self.stats.borrow_mut().producer_period_ns = period_ns;
    }

    /// Age above which a used sample counts as stale [ns].
    pub fn max_age_ns(&self) -> u64 {
        self.max_age_ns
    }

    /// True when an unread sample is waiting.
    pub fn has_data(&self) -> bool {
        self.link.has_samples()
    }

    /// A handle that connects this subscriber to the publishers that exist now (it would
    /// otherwise map their memory at its next receive, inside a release).
    pub fn connector(&self) -> Connector {
        self.link.connector()
    }

    /// Exempts this subscriber from lockstep visibility (the protocol's own topics, which
    /// have several publishers: no sequence bookkeeping either).
    pub fn ungated(mut self) -> Self {
        self.gated = false;
        self.seq_checked = false;
        self
    }

    /// A topic with several publishers (control): each has its own sequence numbers, so
    /// gaps and order are not checked; checksums and finiteness are.
    pub fn multi_source(mut self) -> Self {
        self.seq_checked = false;
        self
    }

    /// Shared handle on the input's statistics (the node reports them at exit).
    pub fn stats(&self) -> Rc<RefCell<InputStats>> {
        self.stats.clone()
    }

    /// Makes this input the trigger of a data-triggered loop: `wait` blocks on its events.
    pub fn attach_listener(&mut self, listener: Listener<ipc::Service>) {
        self.listener = Some(listener);
    }

    /// Blocks until a sample is waiting or `timeout` passes; true when data is waiting.
    /// Without a listener this polls once.
    pub fn wait(&self, timeout: Duration) -> bool {
        if self.has_data() {
            return true;
        }
        if let Some(l) = &self.listener {
            // Events only wake us; the data itself is read from the subscriber.
            let _ = l.timed_wait(|_| {}, timeout);
        }
        self.has_data()
    }
}
