//! What a builder opens its ports with: [`NodeContext`]. Each port gets its topic's QoS,
//! its faults (publish side at an output, receive side at an input) with their ledgers,
//! and, at an input, its limits and the watches that attribute a detection to a fault.

use serde::de::DeserializeOwned;
use std::cell::{Cell, RefCell};
use std::path::PathBuf;
use std::rc::Rc;

use super::{NodeError, DETECT_GRACE_NS};
use crate::bus::{Bus, Connector, Qos};
use crate::config::{KindInfo, LoopConfig, PortDecl, Resolved};
use crate::msg::{Control, Message};
use crate::periodic::Trigger;
use crate::port::{Publisher, Subscriber};
use crate::run_dir::ledger_bin;
use crate::stats::{self, InputStats};

/// Switches fault `index` on for [start, end) [ns] at one port.
pub(super) type ArmFault = Box<dyn Fn(usize, u64, u64)>;
/// Installs a live fault request at one port if it is for that port; true when installed.
pub(super) type LiveFault = Box<dyn Fn(&Control, &crate::fault::FaultParams, u64, u64) -> bool>;

/// Which of the run's faults one input watches, with the detector that sees it.
pub(super) struct InputWatch {
    /// `source_id` of the input's topic.
    pub(super) topic: u32,
    /// Word spans of its limits (a field fault inside them is detectable as out of range).
    pub(super) limits: Vec<(usize, usize, f64, f64)>,
}

/// The end of the detection window of a fault on [start, end) [ns] delaying by `delay_ns`.
pub(super) fn watch_end(end_ns: u64, delay_ns: u64) -> u64 {
    end_ns
        .saturating_add(DETECT_GRACE_NS)
        .saturating_add(delay_ns)
}

/// The detectors that see a fault of kind `kind` on field word `field` at an input with
/// `limits`, the main one first: the transport's checks, the range check for a field pushed
/// outside limits, and staleness too for a loss (a long enough loss leaves the reader with
/// an old sample well before the next one shows the gap).
pub(super) fn detectors_for(
    kind: crate::fault::FaultKind,
    field: usize,
    limits: &[(usize, usize, f64, f64)],
) -> [Option<stats::Detect>; 2] {
    let main = match kind.detector() {
        Some(n) => stats::DETECT_NAMES
            .iter()
            .position(|x| *x == n)
            .map(stats::Detect::from_index),
        None if kind.takes_value()
            && limits
                .iter()
                .any(|&(a, n, _, _)| field >= a && field < a + n) =>
        {
            Some(stats::Detect::OutOfRange)
        }
        None => None,
    };
    let also = kind.is_loss().then_some(stats::Detect::Stale);
    [main, also]
}

/// What a loop builder gets: the bus, its config, and port constructors.
pub struct NodeContext<'a> {
    pub bus: &'a Bus,
    pub resolved: &'a Resolved,
    pub lp: &'a LoopConfig,
    pub kind: &'a KindInfo,
    ports: Ports,
    trigger: Option<Trigger>,
    /// Time zero of the run for fault windows: the epoch, or 0 in lockstep.
    pub fault_base_ns: u64,
    /// The run directory (ledger files go there); None outside a run.
    pub run_dir: Option<PathBuf>,
}

/// The handles the runtime keeps on the ports a builder opened: their stats, connectors,
/// fault ledgers and live-injection entry points.
#[derive(Default)]
pub(super) struct Ports {
    pub(super) inputs: Vec<Rc<RefCell<InputStats>>>,
    input_connectors: Vec<Connector>,
    /// (topic, samples published, connector) of each output.
    pub(super) outputs: Vec<(String, Rc<Cell<u64>>, Connector)>,
    /// The flags of each output's last sample, in the order of `outputs`.
    pub(super) output_flags: Vec<Rc<Cell<u32>>>,
    ledgers: Vec<Box<dyn Fn() -> Vec<crate::fault::FaultRecord>>>,
    /// Samples the faults of each port have acted on so far (real-time safe).
    injected: Vec<Box<dyn Fn() -> u64>>,
    /// Switches a fault of this loop's ports on or off (live injection).
    pub(super) arms: Vec<ArmFault>,
    /// Installs live faults the config did not declare at this loop's ports.
    pub(super) lives: Vec<LiveFault>,
    ledger_bins: Vec<PathBuf>,
    /// What each input watches for, in the order of `inputs`.
    pub(super) watches: Vec<InputWatch>,
}

impl Ports {
    /// True when the last sample of one of the outputs carries `FLAG_FAILSAFE`: the law flies
    /// its failsafe.
    pub(super) fn failsafe(&self) -> bool {
        self.output_flags
            .iter()
            .any(|f| f.get() & crate::msg::FLAG_FAILSAFE != 0)
    }

    /// Connects every port to the peers present now.
    pub(super) fn connect(&self) {
        for (_, _, c) in &self.outputs {
            c.connect();
        }
        for c in &self.input_connectors {
            c.connect();
        }
    }

    /// Samples the faults of these ports have acted on (real-time safe).
    pub(super) fn injected(&self) -> u64 {
        self.injected.iter().map(|n| n()).sum()
    }

    /// The ledgers of every faulted port (allocates: after the run).
    pub(super) fn fault_records(&self) -> Vec<crate::fault::FaultRecord> {
        self.ledgers.iter().flat_map(|l| l()).collect()
    }

    /// Removes the ledger files once the ledger is written in full: they are for a process
    /// that is killed.
    pub(super) fn remove_ledger_files(&self) {
        for b in &self.ledger_bins {
            let _ = std::fs::remove_file(b);
        }
    }
}

impl<'a> NodeContext<'a> {
    /// A context for loop `lp` of kind `kind`.
    pub fn new(
        bus: &'a Bus,
        resolved: &'a Resolved,
        lp: &'a LoopConfig,
        kind: &'a KindInfo,
    ) -> Self {
        Self {
            bus,
            resolved,
            lp,
            kind,
            ports: Ports::default(),
            trigger: None,
            fault_base_ns: 0,
            run_dir: None,
        }
    }

    /// What releases the loop, if a builder made it data-triggered (`input` on the port the
    /// config names as trigger).
    pub(super) fn take_trigger(&mut self) -> Option<Trigger> {
        self.trigger.take()
    }

    /// The handles on the ports opened so far.
    pub(super) fn take_ports(&mut self) -> Ports {
        std::mem::take(&mut self.ports)
    }

    /// Spare fault slots per port for live injection (none in lockstep: `inject` is for
    /// runs in real time).
    fn live_slots(&self) -> usize {
        if self.resolved.set.run.lockstep {
            0
        } else {
            crate::fault::LIVE_SLOTS
        }
    }

    /// Checks that port `decl` carries `T` when the kind declares its type.
    fn check_type<T: Message>(&self, decl: &PortDecl) -> Result<(), NodeError> {
        match decl.msg {
            Some(m) if m.name != T::NAME => Err(NodeError::Setup {
                loop_name: self.lp.name.clone(),
                what: format!(
                    "port {:?} is declared to carry {} but the law opened it as {}",
                    decl.port,
                    m.name,
                    T::NAME
                ),
            }),
            _ => Ok(()),
        }
    }

    /// Installs the topic faults of port `at` of `topic` (config and live slots).
    fn faults_for<T: Message>(
        &mut self,
        topic: &str,
        at: crate::fault::Side,
        rate_hz: f64,
    ) -> Result<Option<crate::fault::TopicFaults<T>>, NodeError> {
        let mut tf = crate::fault::TopicFaults::<T>::new(
            topic,
            &self.resolved.set.faults,
            at,
            self.live_slots(),
            self.fault_base_ns,
            rate_hz,
            self.resolved.set.run.duration_s,
        )
        .map_err(|what| NodeError::Law {
            loop_name: self.lp.name.clone(),
            what,
        })?;
        // The ledger also goes to a file in the run directory as it is booked: it survives a
        // SIGKILL of this process.
        if let (Some(f), Some(dir)) = (tf.as_mut(), &self.run_dir) {
            let path = dir.join(ledger_bin(
                &self.lp.name,
                std::process::id(),
                self.ports.ledger_bins.len(),
            ));
            f.persist(&path, self.fault_base_ns)
                .map_err(|e| NodeError::Setup {
                    loop_name: self.lp.name.clone(),
                    what: format!("ledger file {}: {e}", path.display()),
                })?;
            self.ports.ledger_bins.push(path);
        }
        Ok(tf)
    }

    /// Keeps the ledger, arm and live-install handles of a port's faults.
    fn keep_faults<T: Message>(
        &mut self,
        h: Rc<RefCell<crate::fault::TopicFaults<T>>>,
        topic: &str,
        side: u32,
    ) {
        let (a, l, n) = (h.clone(), h.clone(), h.clone());
        self.ports
            .injected
            .push(Box::new(move || n.borrow().injected()));
        self.ports
            .ledgers
            .push(Box::new(move || h.borrow().records()));
        self.ports
            .arms
            .push(Box::new(move |i, s, e| a.borrow_mut().arm(i, s, e)));
        let (topic_id, me) = (
            crate::msg::source_id(topic),
            crate::msg::source_id(&self.lp.name),
        );
        self.ports.lives.push(Box::new(move |c, p, s, e| {
            c.topic == topic_id
                && c.side == side
                && (side == 0 || c.target == 0 || c.target == me)
                && l.borrow_mut().install(c.fault_id as usize, p, s, e)
        }));
    }

    fn decl(&self, port: &str, input: bool) -> Result<(&'a PortDecl, String), NodeError> {
        let list = if input {
            &self.kind.inputs
        } else {
            &self.kind.outputs
        };
        let d = list
            .iter()
            .find(|d| d.port == port)
            .ok_or_else(|| NodeError::Setup {
                loop_name: self.lp.name.clone(),
                what: format!(
                    "kind {:?} asked for undeclared {} port {port:?}",
                    self.kind.name,
                    if input { "input" } else { "output" }
                ),
            })?;
        Ok((d, Resolved::topic_of(self.lp, d, input).to_string()))
    }

    fn qos(&self, topic: &str) -> Qos {
        self.resolved
            .topics
            .get(topic)
            .map(|t| t.qos)
            .unwrap_or(Qos::latest())
    }

    /// The subscriber of input `port`. If the loop is data-triggered on this port, the
    /// executive waits on its events.
    pub fn input<T: Message>(&mut self, port: &str) -> Result<Subscriber<T>, NodeError> {
        let (_, topic) = self.decl(port, true)?;
        let producer = self
            .resolved
            .topics
            .get(&topic)
            .map(|t| t.producer_period_ns)
            .unwrap_or(u64::MAX / 4);
        let max_age_ns = self
            .lp
            .max_age_us
            .get(port)
            .map(|us| us.saturating_mul(1000))
            .unwrap_or(producer.saturating_mul(3));
        let mut sub = self
            .bus
            .subscriber::<T>(&topic, self.qos(&topic), max_age_ns)?;
        if producer < u64::MAX / 4 {
            sub.set_producer_period(producer);
        }
        if self.lp.trigger.as_deref() == Some(port) {
            self.trigger = Some(Trigger::Data {
                listener: Box::new(self.bus.listener(&topic)?),
                input: sub.stats(),
            });
        }
        let (decl, _) = self.decl(port, true)?;
        self.check_type::<T>(decl)?;
        let limits = self.limits_of::<T>(port)?;
        sub.set_limits(limits.clone());
        // Receive-side faults of this input.
        let me = self.lp.name.clone();
        let rate_hz = 1e9 / producer.max(1) as f64;
        if let Some(f) = self.faults_for::<T>(&topic, crate::fault::Side::Receive(&me), rate_hz)? {
            let h = sub.set_faults(f);
            self.keep_faults(h, &topic, 1);
        }
        self.watch_faults(&sub, &topic, &limits);
        self.ports.watches.push(InputWatch {
            topic: crate::msg::source_id(&topic),
            limits,
        });
        self.ports.inputs.push(sub.stats());
        self.ports.input_connectors.push(sub.connector());
        Ok(sub)
    }

    /// The limits of input `port`: the sample type's, then the config's for this input.
    fn limits_of<T: Message>(
        &self,
        port: &str,
    ) -> Result<Vec<(usize, usize, f64, f64)>, NodeError> {
        let mut limits =
            crate::msg::resolve_limits(T::NAME, T::FIELDS, T::LIMITS).map_err(|what| {
                NodeError::Setup {
                    loop_name: self.lp.name.clone(),
                    what,
                }
            })?;
        for (field, [lo, hi]) in self.lp.limits.get(port).into_iter().flatten() {
            let (a, n) = crate::msg::field_span_in(T::NAME, T::FIELDS, field).map_err(|e| {
                NodeError::Setup {
                    loop_name: self.lp.name.clone(),
                    what: format!("limits.{port}.{field}: {e}"),
                }
            })?;
            limits.push((a, n, *lo, *hi));
        }
        Ok(limits)
    }

    /// Watches every fault that reaches the input `sub` of `topic` (publish side, or receive
    /// side at this loop) from its own window, with the detectors that see it; then two
    /// idle watches per live slot.
    fn watch_faults<T: Message>(
        &self,
        sub: &Subscriber<T>,
        topic: &str,
        limits: &[(usize, usize, f64, f64)],
    ) {
        let me = self.lp.name.as_str();
        // The host the topic comes from, when a bridge brings it here from another one.
        let here = crate::split::host_of(self.lp);
        let from = self
            .resolved
            .topics
            .get(topic)
            .and_then(|t| t.publishers.first())
            .and_then(|(l, _)| self.resolved.loop_named(l))
            .map(crate::split::host_of)
            .filter(|h| *h != here);
        let reaches = |f: &crate::fault::FaultConfig| {
            f.acts_at(topic, crate::fault::Side::Publish)
                || f.acts_at(topic, crate::fault::Side::Receive(me))
                || from
                    .is_some_and(|from| f.acts_at(topic, crate::fault::Side::Bridge { from, here }))
        };
        for (i, f) in self.resolved.set.faults.iter().enumerate() {
            if !reaches(f) {
                continue;
            }
            let field = f
                .field
                .as_deref()
                .and_then(|x| T::field_index(x).ok())
                .unwrap_or(usize::MAX);
            let end = if f.end_s().is_finite() {
                self.fault_base_ns + (f.end_s() * 1e9) as u64
            } else {
                u64::MAX
            };
            let delay = (f.delay_ms.unwrap_or(0.0) + f.jitter_ms.unwrap_or(0.0)) * 1e6;
            // An armed fault is watched from when `inject` switches it on.
            let from = if f.armed {
                u64::MAX
            } else {
                self.fault_base_ns + (f.start_s * 1e9) as u64
            };
            for d in detectors_for(f.kind, field, limits).into_iter().flatten() {
                sub.stats()
                    .borrow_mut()
                    .watch(i, Some(d), from, watch_end(end, delay as u64));
            }
        }
        // Two idle watches per live slot (`detectors_for` gives at most two).
        for k in 0..self.live_slots() {
            for _ in 0..2 {
                sub.stats().borrow_mut().watch(
                    self.resolved.set.faults.len() + k,
                    None,
                    u64::MAX,
                    u64::MAX,
                );
            }
        }
    }

    /// The subscriber of an optional input `port`, or None when no loop of the set
    /// publishes its topic.
    pub fn input_opt<T: Message>(
        &mut self,
        port: &str,
    ) -> Result<Option<Subscriber<T>>, NodeError> {
        let (_, topic) = self.decl(port, true)?;
        if !self.resolved.topics.contains_key(&topic) {
            return Ok(None);
        }
        self.input(port).map(Some)
    }

    /// The publisher of output `port`.
    pub fn output<T: Message>(&mut self, port: &str) -> Result<Publisher<T>, NodeError> {
        let (decl, topic) = self.decl(port, false)?;
        self.check_type::<T>(decl)?;
        let mut p = self.bus.publisher::<T>(&topic, self.qos(&topic))?;
        let rate_hz = self.lp.rate_hz as f64;
        if let Some(f) = self.faults_for::<T>(&topic, crate::fault::Side::Publish, rate_hz)? {
            let h = p.set_faults(f);
            self.keep_faults(h, &topic, 0);
        }
        self.ports
            .outputs
            .push((topic, p.seq_handle(), p.connector()));
        self.ports.output_flags.push(p.flags_handle());
        Ok(p)
    }

    /// Parameter `key` of `[loop.params]`, or its declared default when absent. `key` must
    /// be declared in the kind's table with a default (`param_or` for one without).
    pub fn param<T: DeserializeOwned>(&self, key: &str) -> Result<T, NodeError> {
        match self.param_opt(key)? {
            Some(v) => Ok(v),
            None => {
                let spec = self.spec(key)?;
                let d = spec.default_value().ok_or_else(|| self.perr(key, format!(
                    "kind {:?} declares no default for it (a bug in the kind: read it with param_or)",
                    self.kind.name
                )))?;
                self.convert(key, d)
            }
        }
    }

    /// Parameter `key`, or `default` when absent (for a default the table cannot state,
    /// e.g. one that depends on the vehicle).
    pub fn param_or<T: DeserializeOwned>(&self, key: &str, default: T) -> Result<T, NodeError> {
        Ok(self.param_opt(key)?.unwrap_or(default))
    }

    /// Parameter `key` when the config gives it, checked against its declaration.
    pub fn param_opt<T: DeserializeOwned>(&self, key: &str) -> Result<Option<T>, NodeError> {
        let spec = self.spec(key)?;
        match self.lp.params.get(key) {
            None => Ok(None),
            Some(v) => {
                spec.check(v).map_err(|e| self.perr(key, e))?;
                self.convert(key, v.clone()).map(Some)
            }
        }
    }

    /// Whether the config gives parameter `key`.
    pub fn has_param(&self, key: &str) -> bool {
        self.lp.params.contains_key(key)
    }

    fn spec(&self, key: &str) -> Result<&'static crate::param::ParamSpec, NodeError> {
        self.kind.params.iter().find(|s| s.name == key).ok_or_else(|| {
            self.perr(
                key,
                format!(
                    "kind {:?} does not declare this parameter (a bug in the kind: add it to its table)",
                    self.kind.name
                ),
            )
        })
    }

    fn convert<T: DeserializeOwned>(&self, key: &str, v: toml::Value) -> Result<T, NodeError> {
        v.try_into().map_err(|e| self.perr(key, format!("{e}")))
    }

    fn perr(&self, key: &str, what: String) -> NodeError {
        NodeError::Param {
            loop_name: self.lp.name.clone(),
            field: key.to_string(),
            what,
        }
    }

    /// Refuses parameters the kind does not declare (a typo must not pass silently); the
    /// config validator does the same, this guards a child started on an unchecked set.
    pub fn known_params(&self) -> Result<(), NodeError> {
        match crate::param::problems(self.kind.name, self.kind.params, &self.lp.params)
            .into_iter()
            .next()
        {
            None => Ok(()),
            Some(p) => Err(NodeError::Setup {
                loop_name: self.lp.name.clone(),
                what: p,
            }),
        }
    }
}
