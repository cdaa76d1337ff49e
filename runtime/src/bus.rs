//! Typed topics over iceoryx2 shared memory.
//!
//! A topic is the iceoryx2 publish-subscribe service `flightloop/<run-id>/<topic>` carrying one
//! [`Message`] type. Its [`Qos`] is a property of the topic, the same for every process of a run:
//!
//! - `Latest` (state-like topics): history 1 so a late joiner gets the last sample, buffer 1,
//!   safe overflow (the newest sample replaces the unread one).
//! - `Queue { depth }`: every sample is kept until read, up to `depth` (then the oldest goes).
//! - `command`: at most one publisher (a stray process cannot command the vehicle).
//! - `notify`: the publisher also signals an iceoryx2 event after each send, so a consumer
//!   can be data-triggered.
//!
//! The publisher fills `seq`, `stamp_ns` and `source`; the subscriber returns the newest sample
//! with its age and books sequence gaps, duplicates and reordering in its [`InputStats`].

use core::time::Duration;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::cell::{Cell, RefCell};
use std::rc::Rc;

use crate::msg::{source_id, Message, LAYOUT_VERSION};
use crate::stats::{self, InputStats};

/// Subscribers a topic admits unless its QoS says more. Port slots are not free: every send
/// walks them, and 40 slots instead of 8 cost 0.25 us per round trip on this machine class
/// (`flightloop bench ipc`), so the default is iceoryx2's own.
pub const DEFAULT_MAX_SUBSCRIBERS: usize = 8;
/// Most publishers a non-command topic admits.
pub const MAX_PUBLISHERS: usize = 2;
/// Most processes (iceoryx2 nodes) that may open one topic.
pub const MAX_NODES: usize = 20;
const LAYOUT_KEY: &str = "flightloop.layout";

/// Delivery semantics of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples kept for each subscriber (1 = latest value).
    pub depth: usize,
    /// At most one publisher.
    pub command: bool,
    /// Publishers signal an event after each sample (for data-triggered consumers).
    pub notify: bool,
    /// Most subscribers the topic admits.
    pub max_subscribers: usize,
    /// Most publishers a non-command topic admits.
    pub max_publishers: usize,
}

impl Qos {
    /// Latest value: history 1, buffer 1, safe overflow.
    pub const fn latest() -> Self {
        Self {
            depth: 1,
            command: false,
            notify: false,
            max_subscribers: DEFAULT_MAX_SUBSCRIBERS,
            max_publishers: MAX_PUBLISHERS,
        }
    }
    /// Keep up to `depth` samples for each subscriber.
    pub const fn queue(depth: usize) -> Self {
        Self {
            depth,
            command: false,
            notify: false,
            max_subscribers: DEFAULT_MAX_SUBSCRIBERS,
            max_publishers: MAX_PUBLISHERS,
        }
    }
    /// This topic admits one publisher only.
    pub const fn command(mut self) -> Self {
        self.command = true;
        self
    }
    /// Publishers signal an event after each sample.
    pub const fn notify(mut self) -> Self {
        self.notify = true;
        self
    }
    /// Admit up to `n` publishers (non-command topics).
    pub const fn max_publishers(mut self, n: usize) -> Self {
        self.max_publishers = n;
        self
    }
    /// Admit up to `n` subscribers.
    pub const fn max_subscribers(mut self, n: usize) -> Self {
        self.max_subscribers = n;
        self
    }
}

/// Errors of the bus, each naming the topic and what to do.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("topic name {name:?} is not a valid iceoryx2 service name (use letters, digits, '/', '_', '-', at most 200 characters)")]
    BadName { name: String },
    #[error("cannot create the iceoryx2 node {name:?}: {what}")]
    Node { name: String, what: String },
    #[error("topic {topic:?} already has its one publisher: it is a command topic, and a second publisher is refused so a stray process cannot command the vehicle")]
    CommandTopicTaken { topic: String },
    #[error("topic {topic:?} was created with another sample layout: this process carries {ours} (layout v{LAYOUT_VERSION}, {size} bytes); rebuild every process of the run from the same flightloop")]
    LayoutMismatch {
        topic: String,
        ours: &'static str,
        size: usize,
    },
    #[error("topic {topic:?} exists with other settings than {qos:?} (another run with the same id, or a config changed mid-run): {what}")]
    QosMismatch {
        topic: String,
        qos: Qos,
        what: String,
    },
    #[error("topic {topic:?}: iceoryx2 failed: {what}")]
    Iceoryx { topic: String, what: String },
}

/// Why iceoryx2's root directory (where every node and service keeps its files) may refuse
/// this process, with the fix; None when it is usable or absent (iceoryx2 creates it).
pub fn root_dir_problem() -> Option<String> {
    let root = Config::global_config()
        .global
        .root_path()
        .as_str()
        .to_string();
    root_dir_problem_at(std::path::Path::new(&root))
}

/// `root_dir_problem` for directory `root`.
pub fn root_dir_problem_at(root: &std::path::Path) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::metadata(root).ok()?;
    let c = std::ffi::CString::new(root.as_os_str().as_encoded_bytes()).ok()?;
    // SAFETY: access(2) on a NUL-terminated path; no memory is written.
    let writable = unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } == 0;
    if writable {
        return None;
    }
    // SAFETY: getuid has no preconditions.
    let me = unsafe { libc::getuid() };
    Some(format!(
        "; iceoryx2's directory {} belongs to uid {} (mode {:o}) and this user (uid {me}) cannot \
         write it: a run by another user (often root) left it. Remove it as that user \
         (`sudo rm -rf {}`) when no flightloop run is active, or run as the same user",
        root.display(),
        meta.uid(),
        meta.mode() & 0o7777,
        root.display()
    ))
}

/// The service name of `topic` in run `run_id`.
pub fn service_name(run_id: &str, topic: &str) -> String {
    format!("flightloop/{run_id}/{topic}")
}

/// Removes the iceoryx2 resources of dead nodes (processes killed without cleanup).
/// Returns (cleaned, failed). Call it before creating services.
pub fn cleanup_dead_nodes() -> (u64, u64) {
    let mut cleaned = 0;
    let mut failed = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                Err(_) => failed += 1,
            }
        }
        CallbackProgression::Continue
    });
    (cleaned, failed)
}

/// Number of dead iceoryx2 nodes whose resources are still on this machine.
pub fn dead_node_count() -> usize {
    let mut n = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if matches!(state, NodeState::<ipc::Service>::Dead(_)) {
            n += 1;
        }
        CallbackProgression::Continue
    });
    n
}

/// Silences iceoryx2's own logging below errors (its warnings are ours to report).
pub fn quiet_iceoryx2() {
    set_log_level(LogLevel::Error);
}

/// One process's connection to a run's topics.
pub struct Bus {
    node: Node<ipc::Service>,
    run_id: String,
    source: u32,
}

impl Bus {
    /// Joins run `run_id` as `name` (the loop name; also the `source` of its samples).
    /// Cleans dead nodes' resources first.
    pub fn new(run_id: &str, name: &str) -> Result<Self, BusError> {
        cleanup_dead_nodes();
        let node_name: NodeName = format!("flightloop/{run_id}/{name}")
            .as_str()
            .try_into()
            .map_err(|_| BusError::BadName {
                name: name.to_string(),
            })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            // Loops handle SIGINT / SIGTERM themselves (see `periodic::stop_requested`).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node {
                name: name.to_string(),
                what: format!("{e:?}{}", root_dir_problem().unwrap_or_default()),
            })?;
        Ok(Self {
            node,
            run_id: run_id.to_string(),
            source: source_id(name),
        })
    }

    /// The run id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The `source` id stamped into published samples.
    pub fn source(&self) -> u32 {
        self.source
    }

    fn service<T: Message>(
        &self,
        topic: &str,
        qos: Qos,
    ) -> Result<PortFactory<ipc::Service, T, ()>, BusError> {
        let name = service_name(&self.run_id, topic);
        let sname: ServiceName = name.as_str().try_into().map_err(|_| BusError::BadName {
            name: topic.to_string(),
        })?;
        let iox = |what: String| BusError::Iceoryx {
            topic: topic.to_string(),
            what,
        };
        let verifier = AttributeVerifier::new()
            .require(
                &LAYOUT_KEY.try_into().map_err(|e| iox(format!("{e:?}")))?,
                &LAYOUT_VERSION
                    .to_string()
                    .as_str()
                    .try_into()
                    .map_err(|e| iox(format!("{e:?}")))?,
            )
            .map_err(|e| iox(format!("{e:?}")))?;
        let depth = qos.depth.max(1);
        self.node
            .service_builder(&sname)
            .publish_subscribe::<T>()
            .history_size(depth)
            .subscriber_max_buffer_size(depth)
            .enable_safe_overflow(true)
            .max_publishers(if qos.command {
                1
            } else {
                qos.max_publishers.max(1)
            })
            .max_subscribers(qos.max_subscribers.max(1))
            .max_nodes(MAX_NODES.max(qos.max_subscribers + qos.max_publishers + 2))
            .open_or_create_with_attributes(&verifier)
            .map_err(|e| self.open_error::<T>(topic, qos, e))
    }

    fn open_error<T: Message>(
        &self,
        topic: &str,
        qos: Qos,
        e: PublishSubscribeOpenOrCreateError,
    ) -> BusError {
        use PublishSubscribeOpenError as O;
        match e {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                O::IncompatibleTypes | O::IncompatibleAttributes,
            ) => BusError::LayoutMismatch {
                topic: topic.to_string(),
                ours: T::NAME,
                size: core::mem::size_of::<T>(),
            },
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                o @ (O::DoesNotSupportRequestedMinBufferSize
                | O::DoesNotSupportRequestedMinHistorySize
                | O::DoesNotSupportRequestedAmountOfPublishers
                | O::DoesNotSupportRequestedAmountOfSubscribers
                | O::DoesNotSupportRequestedAmountOfNodes
                | O::IncompatibleOverflowBehavior),
            ) => BusError::QosMismatch {
                topic: topic.to_string(),
                qos,
                what: format!("{o:?}"),
            },
            other => BusError::Iceoryx {
                topic: topic.to_string(),
                what: format!("{other:?}"),
            },
        }
    }

    fn event_service(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
        let name = service_name(&self.run_id, topic);
        let sname: ServiceName = name.as_str().try_into().map_err(|_| BusError::BadName {
            name: topic.to_string(),
        })?;
        self.node
            .service_builder(&sname)
            .event()
            .max_notifiers(MAX_NODES)
            .max_listeners(DEFAULT_MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| BusError::Iceoryx {
                topic: topic.to_string(),
                what: format!("event service: {e:?}"),
            })
    }

    /// A publisher of `T` on `topic`.
    pub fn publisher<T: Message>(&self, topic: &str, qos: Qos) -> Result<Publisher<T>, BusError> {
        let service = self.service::<T>(topic, qos)?;
        let inner = service.publisher_builder().create().map_err(|e| {
            use iceoryx2::port::publisher::PublisherCreateError as P;
            match e {
                P::ExceedsMaxSupportedPublishers if qos.command => BusError::CommandTopicTaken {
                    topic: topic.to_string(),
                },
                other => BusError::Iceoryx {
                    topic: topic.to_string(),
                    what: format!("publisher: {other:?}"),
                },
            }
        })?;
        let notifier = if qos.notify {
            let ev = self.event_service(topic)?;
            Some(Rc::new(ev.notifier_builder().create().map_err(|e| {
                BusError::Iceoryx {
                    topic: topic.to_string(),
                    what: format!("notifier: {e:?}"),
                }
            })?))
        } else {
            None
        };
        Ok(Publisher {
            topic: topic.to_string(),
            inner: Rc::new(inner),
            notifier,
            _service: service,
            seq: Rc::new(Cell::new(0)),
            source: self.source,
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
        let service = self.service::<T>(topic, qos)?;
        let inner = service
            .subscriber_builder()
            .create()
            .map_err(|e| BusError::Iceoryx {
                topic: topic.to_string(),
                what: format!("subscriber: {e:?}"),
            })?;
        Ok(Subscriber {
            inner: Rc::new(inner),
            _service: service,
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
        })
    }

    /// A listener for the events of `topic` (data-triggered releases).
    pub fn listener(&self, topic: &str) -> Result<Listener<ipc::Service>, BusError> {
        let ev = self.event_service(topic)?;
        ev.listener_builder()
            .create()
            .map_err(|e| BusError::Iceoryx {
                topic: topic.to_string(),
                what: format!("listener: {e:?}"),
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
    topic: String,
    inner: Rc<iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>>,
    notifier: Option<Rc<Notifier<ipc::Service>>>,
    _service: PortFactory<ipc::Service, T, ()>,
    seq: Rc<Cell<u64>>,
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
        // New subscribers (a restarted loop) are connected here, counted apart.
        crate::alloc::connecting(|| {
            let _ = self.inner.update_connections();
            if let Some(n) = &self.notifier {
                let _ = n.update_connections();
            }
        });
        let topic = &self.topic;
        let loaned = self.inner.loan_uninit().map_err(|e| BusError::Iceoryx {
            topic: topic.clone(),
            what: format!("loan: {e:?}"),
        })?;
        loaned
            .write_payload(sample)
            .send()
            .map_err(|e| BusError::Iceoryx {
                topic: topic.clone(),
                what: format!("send: {e:?}"),
            })?;
        if let Some(n) = &self.notifier {
            // The notify connects a listener that appeared since the update above (a
            // restarted data-triggered loop): counted apart too. A notify to known listeners
            // allocates nothing, so nothing else is counted there.
            crate::alloc::connecting(|| n.notify()).map_err(|e| BusError::Iceoryx {
                topic: topic.clone(),
                what: format!("notify: {e:?}"),
            })?;
        }
        Ok(())
    }

    /// Sequence number of the last sample published (0 before the first).
    pub fn last_seq(&self) -> u64 {
        self.seq.get()
    }

    /// A handle that connects this publisher to the subscribers that exist now. A publisher
    /// connects new subscribers at its next send, which allocates; loops connect before their
    /// first release so that it happens outside the release phase.
    pub fn connector(&self) -> Connector {
        let mut ports: Vec<Rc<dyn UpdateConnections>> = vec![self.inner.clone()];
        if let Some(n) = &self.notifier {
            ports.push(n.clone());
        }
        Connector(ports)
    }

    /// Shared handle on the sequence counter (the node reports it at exit).
    pub fn seq_handle(&self) -> Rc<Cell<u64>> {
        self.seq.clone()
    }

    /// The topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// Samples a lockstep subscriber can hold back (a producer is at most one tick ahead).
const HELD: usize = 8;

/// Connects a port to its current peers (see [`Publisher::connector`]).
#[derive(Clone)]
pub struct Connector(Vec<Rc<dyn UpdateConnections>>);

impl Connector {
    /// Connects now; errors are left for the next send to report.
    pub fn connect(&self) {
        for p in &self.0 {
            let _ = p.update_connections();
        }
    }
}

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
    inner: Rc<iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>>,
    _service: PortFactory<ipc::Service, T, ()>,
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
                        return Err(BusError::Iceoryx {
                            topic: self.stats.borrow().topic.clone(),
                            what:
                                "lockstep: more samples ahead of the current tick than can be held"
                                    .into(),
                        })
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
            st.corrupted += 1;
            st.detected(stats::Detect::Corrupted, crate::lockstep::time_ns());
            return false;
        }
        if !v.all_finite() {
            // The checksum held, so the header is the publisher's: book the seq, drop the data.
            st.non_finite += 1;
            let now = crate::lockstep::time_ns();
            st.detected(stats::Detect::NonFinite, now);
            st.observe(h.seq, h.stamp_ns, now);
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
            st.observe(h.seq, h.stamp_ns, now);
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
        match st.observe(h.seq, h.stamp_ns, now) {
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
        // New publishers (a restarted loop, `inject`) are connected here, counted apart; an
        // error is left for the receive to report.
        crate::alloc::connecting(|| {
            let _ = self.inner.update_connections();
        });
        match self.inner.receive() {
            Ok(Some(s)) => Ok(Some(*s.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(BusError::Iceoryx {
                topic: self.stats.borrow().topic.clone(),
                what: format!("receive: {e:?}"),
            }),
        }
    }

    /// The next unread sample in arrival order (queue topics), booked in the stats with its
    /// age now.
    #[inline]
    pub fn recv(&mut self) -> Result<Option<T>, BusError> {
        let now = crate::lockstep::time_ns();
        self.stats.borrow_mut().reading(now);
        let v = self.receive_one()?;
        if let Some(v) = &v {
            let age_ns = now.saturating_sub(v.header().stamp_ns);
            self.book_age(age_ns);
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
        crate::alloc::connecting(|| {
            let _ = self.inner.update_connections();
        });
        self.inner.has_samples().unwrap_or(false)
    }

    /// A handle that connects this subscriber to the publishers that exist now (it would
    /// otherwise map their memory at its next receive, inside a release).
    pub fn connector(&self) -> Connector {
        Connector(vec![self.inner.clone()])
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
