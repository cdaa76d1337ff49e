//! The transport: typed topics over iceoryx2 shared memory, and nothing else.
//!
//! A topic is the iceoryx2 publish-subscribe service `flightloop/<run-id>/<topic>` carrying one
//! [`Message`] type. Its [`Qos`] is a property of the topic, the same for every process of a run:
//!
//! - `Latest` (state-like topics): history 1 so a late joiner gets the last sample, buffer 1,
//!   safe overflow (the newest sample replaces the unread one).
//! - `Queue { depth }`: every sample is kept until read, up to `depth` (then the oldest goes).
//! - `command`: at most one publisher (a stray process cannot command the vehicle).
//! - `notify`: the sender also signals an iceoryx2 event after each send, so a consumer
//!   can be data-triggered.
//!
//! Every topic also admits one deeper subscriber buffer, [`RECORD_BUFFER`], for the MCAP
//! recorder: a loop's subscribers keep their topic's depth, the recorder reads every sample
//! late without a loop ever waiting for it (overflow stays safe: its oldest unread sample
//! goes, and the recorder counts the gap).
//!
//! [`Bus`] is a process's node; [`Sender`] and [`Receiver`] move samples as they are. What a
//! loop's ports add on top (sequence numbers and stamps, checks and statistics, faults,
//! lockstep hold-back) is the port layer, `crate::port`. Errors are per operation:
//! [`OpenError`], [`SendError`], [`ReceiveError`], gathered in [`BusError`].

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use std::rc::Rc;

use crate::msg::{source_id, Message, LAYOUT_VERSION};

/// Subscribers a topic admits unless its QoS says more. Port slots are not free: every send
/// walks them, and 40 slots instead of 8 cost 0.25 us per round trip on this machine class
/// (`flightloop bench ipc`), so the default is iceoryx2's own.
pub const DEFAULT_MAX_SUBSCRIBERS: usize = 8;
/// Most publishers a non-command topic admits.
pub const MAX_PUBLISHERS: usize = 2;
/// Most processes (iceoryx2 nodes) that may open one topic.
pub const MAX_NODES: usize = 20;
/// Samples a recording subscriber (the MCAP recorder) may hold unread on each topic: at
/// 1 kHz, half a second of slack for a process at normal priority behind real-time loops.
/// Every topic admits this buffer; a loop's own subscribers ask for their topic's depth.
pub const RECORD_BUFFER: usize = 512;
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

/// Opening a node, a topic or a port: each names the topic and what to do.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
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
    #[error("topic {topic:?}: iceoryx2 failed to open {what}")]
    Iceoryx { topic: String, what: String },
}

/// Sending one sample.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    #[error("topic {topic:?}: no sample to loan ({what}): the subscribers hold every slot")]
    Loan { topic: String, what: String },
    #[error("topic {topic:?}: iceoryx2 failed to send: {what}")]
    Send { topic: String, what: String },
    #[error("topic {topic:?}: iceoryx2 failed to notify the listeners: {what}")]
    Notify { topic: String, what: String },
}

/// Receiving one sample.
#[derive(Debug, thiserror::Error)]
pub enum ReceiveError {
    #[error("topic {topic:?}: iceoryx2 failed to receive: {what}")]
    Receive { topic: String, what: String },
    #[error("topic {topic:?}: lockstep: more samples ahead of the current tick than can be held")]
    HoldFull { topic: String },
}

/// Errors of the bus and its ports: which operation failed, on which topic.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error(transparent)]
    Send(#[from] SendError),
    #[error(transparent)]
    Receive(#[from] ReceiveError),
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
            .map_err(|_| OpenError::BadName {
                name: name.to_string(),
            })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            // Loops handle SIGINT / SIGTERM themselves (see `periodic::stop_requested`).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| OpenError::Node {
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

    pub(crate) fn service<T: Message>(
        &self,
        topic: &str,
        qos: Qos,
    ) -> Result<PortFactory<ipc::Service, T, ()>, OpenError> {
        let name = service_name(&self.run_id, topic);
        let sname: ServiceName = name.as_str().try_into().map_err(|_| OpenError::BadName {
            name: topic.to_string(),
        })?;
        let iox = |what: String| OpenError::Iceoryx {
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
            .subscriber_max_buffer_size(depth.max(RECORD_BUFFER))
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
    ) -> OpenError {
        use PublishSubscribeOpenError as O;
        match e {
            PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                O::IncompatibleTypes | O::IncompatibleAttributes,
            ) => OpenError::LayoutMismatch {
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
            ) => OpenError::QosMismatch {
                topic: topic.to_string(),
                qos,
                what: format!("{o:?}"),
            },
            other => OpenError::Iceoryx {
                topic: topic.to_string(),
                what: format!("{other:?}"),
            },
        }
    }

    pub(crate) fn event_service(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, OpenError> {
        let name = service_name(&self.run_id, topic);
        let sname: ServiceName = name.as_str().try_into().map_err(|_| OpenError::BadName {
            name: topic.to_string(),
        })?;
        self.node
            .service_builder(&sname)
            .event()
            .max_notifiers(MAX_NODES)
            .max_listeners(DEFAULT_MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| OpenError::Iceoryx {
                topic: topic.to_string(),
                what: format!("event service: {e:?}"),
            })
    }

    /// The transport end of a publisher of `T` on `topic` (see `port::Publisher`).
    pub fn sender<T: Message>(&self, topic: &str, qos: Qos) -> Result<Sender<T>, OpenError> {
        let service = self.service::<T>(topic, qos)?;
        let inner = service.publisher_builder().create().map_err(|e| {
            use iceoryx2::port::publisher::PublisherCreateError as P;
            match e {
                P::ExceedsMaxSupportedPublishers if qos.command => OpenError::CommandTopicTaken {
                    topic: topic.to_string(),
                },
                other => OpenError::Iceoryx {
                    topic: topic.to_string(),
                    what: format!("a publisher: {other:?}"),
                },
            }
        })?;
        let notifier = if qos.notify {
            let ev = self.event_service(topic)?;
            Some(Rc::new(ev.notifier_builder().create().map_err(|e| {
                OpenError::Iceoryx {
                    topic: topic.to_string(),
                    what: format!("a notifier: {e:?}"),
                }
            })?))
        } else {
            None
        };
        Ok(Sender {
            topic: topic.to_string(),
            inner: Rc::new(inner),
            notifier,
            _service: service,
        })
    }

    /// The transport end of a subscriber of `T` on `topic` (see `port::Subscriber`).
    pub fn receiver<T: Message>(&self, topic: &str, qos: Qos) -> Result<Receiver<T>, OpenError> {
        self.receiver_with_buffer(topic, qos, qos.depth.max(1))
    }

    /// A receiver that holds up to [`RECORD_BUFFER`] unread samples whatever the topic's
    /// depth (the recorder's: it reads every sample, late, at normal priority).
    pub fn recording_receiver<T: Message>(
        &self,
        topic: &str,
        qos: Qos,
    ) -> Result<Receiver<T>, OpenError> {
        self.receiver_with_buffer(topic, qos, RECORD_BUFFER.max(qos.depth))
    }

    fn receiver_with_buffer<T: Message>(
        &self,
        topic: &str,
        qos: Qos,
        buffer: usize,
    ) -> Result<Receiver<T>, OpenError> {
        let service = self.service::<T>(topic, qos)?;
        let inner = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| OpenError::Iceoryx {
                topic: topic.to_string(),
                what: format!("a subscriber: {e:?}"),
            })?;
        Ok(Receiver {
            topic: topic.to_string(),
            inner: Rc::new(inner),
            _service: service,
        })
    }

    /// A listener for the events of `topic` (data-triggered releases).
    pub fn listener(&self, topic: &str) -> Result<Listener<ipc::Service>, BusError> {
        let ev = self.event_service(topic)?;
        Ok(ev
            .listener_builder()
            .create()
            .map_err(|e| OpenError::Iceoryx {
                topic: topic.to_string(),
                what: format!("a listener: {e:?}"),
            })?)
    }
}

/// Sends `T` on one topic as given (header included), notifying its listeners if the
/// topic's QoS says so. The transport alone: `port::Publisher` numbers, stamps and faults.
pub struct Sender<T: Message> {
    topic: String,
    inner: Rc<iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>>,
    notifier: Option<Rc<Notifier<ipc::Service>>>,
    _service: PortFactory<ipc::Service, T, ()>,
}

impl<T: Message> Sender<T> {
    /// Sends `sample` exactly as given.
    #[inline]
    pub fn send(&self, sample: T) -> Result<(), SendError> {
        // New subscribers (a restarted loop) are connected here, counted apart.
        crate::alloc::connecting(|| {
            let _ = self.inner.update_connections();
            if let Some(n) = &self.notifier {
                let _ = n.update_connections();
            }
        });
        let topic = &self.topic;
        let loaned = self.inner.loan_uninit().map_err(|e| SendError::Loan {
            topic: topic.clone(),
            what: format!("{e:?}"),
        })?;
        loaned
            .write_payload(sample)
            .send()
            .map_err(|e| SendError::Send {
                topic: topic.clone(),
                what: format!("{e:?}"),
            })?;
        if let Some(n) = &self.notifier {
            // The notify connects a listener that appeared since the update above (a
            // restarted data-triggered loop): counted apart too. A notify to known listeners
            // allocates nothing, so nothing else is counted there.
            crate::alloc::connecting(|| n.notify()).map_err(|e| SendError::Notify {
                topic: topic.clone(),
                what: format!("{e:?}"),
            })?;
        }
        Ok(())
    }

    /// A handle that connects this sender to the subscribers that exist now. A publisher
    /// connects new subscribers at its next send, which allocates; loops connect before their
    /// first release so that it happens outside the release phase.
    pub fn connector(&self) -> Connector {
        let mut ports: Vec<Rc<dyn UpdateConnections>> = vec![self.inner.clone()];
        if let Some(n) = &self.notifier {
            ports.push(n.clone());
        }
        Connector(ports)
    }

    /// The topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// Receives `T` from one topic as sent. The transport alone: `port::Subscriber` checks,
/// books, faults and holds back.
pub struct Receiver<T: Message> {
    topic: String,
    inner: Rc<iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>>,
    _service: PortFactory<ipc::Service, T, ()>,
}

impl<T: Message> Receiver<T> {
    /// The next sample the transport holds, if any.
    #[inline]
    pub fn receive(&self) -> Result<Option<T>, ReceiveError> {
        // New publishers (a restarted loop, `inject`) are connected here, counted apart; an
        // error is left for the receive to report.
        crate::alloc::connecting(|| {
            let _ = self.inner.update_connections();
        });
        match self.inner.receive() {
            Ok(Some(s)) => Ok(Some(*s.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(ReceiveError::Receive {
                topic: self.topic.clone(),
                what: format!("{e:?}"),
            }),
        }
    }

    /// True when an unread sample is waiting.
    pub fn has_samples(&self) -> bool {
        crate::alloc::connecting(|| {
            let _ = self.inner.update_connections();
        });
        self.inner.has_samples().unwrap_or(false)
    }

    /// A handle that connects this receiver to the publishers that exist now (it would
    /// otherwise map their memory at its next receive, inside a release).
    pub fn connector(&self) -> Connector {
        Connector(vec![self.inner.clone()])
    }

    /// The topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// Connects a port to its current peers (see [`Sender::connector`]).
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
