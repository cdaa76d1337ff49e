//! The anatomy of a loop process: a law behind the [`Loop`] trait, its ports made by a
//! [`NodeContext`], and [`run_node`], which sets up real time, runs the executive, publishes
//! stats snapshots and leaves the loop's histograms and summary in the run directory.
//!
//! Writing a new loop kind means implementing [`Loop`] and a builder that asks the context for
//! its inputs and outputs by port name; the runtime does the rest.

use serde::de::DeserializeOwned;
use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use crate::bus::{Bus, BusError, Connector, Publisher, Qos, Subscriber};
use crate::clock::now_ns;
use crate::config::{KindInfo, LoopConfig, PortDecl, Resolved};
use crate::msg::{Control, ControlKind, LoopStatsSnapshot, Message};
use crate::periodic::{self, Executive, Exit, Release, Schedule, Trigger};
use crate::rt::{self, RtRequest};
use crate::stats::{self, InputStats, InputSummary, LoopSummary, OutputSummary, Percentiles};

/// Topic of the control messages of a run.
pub const CONTROL_TOPIC: &str = "control";

/// QoS of the control topic: every loop of the set reads it (iceoryx2's default of 8
/// subscribers would refuse the ninth loop), the supervisor and tools publish.
pub fn control_qos(resolved: &Resolved) -> Qos {
    Qos::queue(16)
        .max_subscribers(resolved.set.loops.len() + 2)
        .max_publishers(4)
}
/// How often a loop publishes its stats snapshot [ns].
pub const SNAPSHOT_PERIOD_NS: u64 = 100_000_000;

/// The stats topic of loop `name`.
pub fn stats_topic(name: &str) -> String {
    format!("stats/{name}")
}

/// Switches fault `index` on for [start, end) [ns] at one port.
type ArmFault = Box<dyn Fn(usize, u64, u64)>;
/// Installs a live fault request at one port if it is for that port; true when installed.
type LiveFault = Box<dyn Fn(&Control, &crate::fault::FaultParams, u64, u64) -> bool>;

/// Which of the run's faults one input watches, with the detector that sees it.
struct InputWatch {
    /// `source_id` of the input's topic.
    topic: u32,
    /// Word spans of its limits (a field fault inside them is detectable as out of range).
    limits: Vec<(usize, usize, f64, f64)>,
}

/// How long after a fault's window a detection still counts for it [ns]: the next read
/// of the slowest reader (10 Hz), plus the delay of a delay fault.
pub const DETECT_GRACE_NS: u64 = 100_000_000;

/// The end of the detection window of a fault on [start, end) [ns] delaying by `delay_ns`.
fn watch_end(end_ns: u64, delay_ns: u64) -> u64 {
    end_ns
        .saturating_add(DETECT_GRACE_NS)
        .saturating_add(delay_ns)
}

/// The detectors that see a fault of kind `kind` on field word `field` at an input with
/// `limits`, the main one first: the transport's checks, the range check for a field pushed
/// outside limits, and staleness too for a loss (a long enough loss leaves the reader with
/// an old sample well before the next one shows the gap).
fn detectors_for(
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

/// A law slowed by `slow` faults: it spins the extra time per release inside the windows.
struct Slowed<'a> {
    inner: &'a mut dyn Loop,
    /// (start, end, extra) [ns, the run's time base] of each slow fault.
    windows: Vec<(u64, u64, u64)>,
    /// Per window: its fault's name, the releases it slowed, the first one's time [ns].
    booked: Vec<(String, u64, u64)>,
    releases_slowed: u64,
    /// The run's time zero [ns] (the epoch, or 0 in lockstep).
    base_ns: u64,
}

impl Loop for Slowed<'_> {
    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        let t = crate::lockstep::time_ns();
        for (&(a, b, extra), book) in self.windows.iter().zip(self.booked.iter_mut()) {
            if t >= a && t < b {
                crate::clock::spin_for(extra);
                self.releases_slowed += 1;
                if book.1 == 0 {
                    book.2 = t;
                }
                book.1 += 1;
            }
        }
        self.inner.step(rel)
    }
    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        self.inner.counters(out);
        out.insert("fault.releases_slowed".into(), self.releases_slowed as f64);
        // Per fault, for the Faults table: carried out on how many releases, from when.
        for (name, n, first) in &self.booked {
            out.insert(format!("fault.{name}.releases_slowed"), *n as f64);
            if *n > 0 {
                let at = first.saturating_sub(self.base_ns) as f64 * 1e-9;
                out.insert(format!("fault.{name}.first_s.min"), at);
            }
        }
    }
    fn histograms(&self) -> Vec<(&'static str, &hdrhistogram::Histogram<u64>)> {
        self.inner.histograms()
    }
    fn attach_intervals(&mut self, rec: &dyn Fn(&str) -> Option<crate::intervals::Rec>) {
        self.inner.attach_intervals(rec)
    }
    fn finish(&mut self, run_dir: &Path) -> Result<(), NodeError> {
        self.inner.finish(run_dir)
    }
    fn bandwidths(&self) -> Vec<Bandwidth> {
        self.inner.bandwidths()
    }
    fn design_warnings(&self) -> Vec<String> {
        self.inner.design_warnings()
    }
}

/// A control law as the runtime runs it: one call per release, no I/O besides its ports,
/// no allocation.
pub trait Loop {
    /// One release: read inputs, compute, publish outputs.
    fn step(&mut self, rel: &Release) -> Result<(), NodeError>;
    /// Law-specific counters for the summary (saturations, failsafes, ...).
    fn counters(&self, _out: &mut BTreeMap<String, f64>) {}
    /// Law-specific histograms [ns] (e.g. the plant's end-to-end latency), by metric name;
    /// they go into the loop's interval log and summary like the executive's own.
    fn histograms(&self) -> Vec<(&'static str, &hdrhistogram::Histogram<u64>)> {
        vec![]
    }
    /// Gives the law the per-second recorders of its `histograms()`, by name (called once,
    /// before the first release): a law that records each value into it as well gets its
    /// histograms in the interval log second by second, not only as a run total.
    fn attach_intervals(&mut self, _rec: &dyn Fn(&str) -> Option<crate::intervals::Rec>) {}
    /// Called once after the last release, outside the release phase: write logs into the
    /// run directory.
    fn finish(&mut self, _run_dir: &Path) -> Result<(), NodeError> {
        Ok(())
    }
    /// The closed-loop bandwidth of each channel the loop closes, as designed, for the
    /// successive-loop-closure checks (inner loops several times faster than the outer ones,
    /// each well below its own rate). Empty for loops that close no loop.
    fn bandwidths(&self) -> Vec<Bandwidth> {
        vec![]
    }
    /// Findings about the loop's own design made at start-up (e.g. an LQG's fragility).
    fn design_warnings(&self) -> Vec<String> {
        vec![]
    }
}

/// One channel a loop closes: its name, its closed-loop bandwidth [rad/s] and the channels of
/// the loops downstream whose references it sets (its inner loops), by name. The runtime
/// knows nothing of what the names mean; they only have to match between kinds.
#[derive(Debug, Clone, PartialEq)]
pub struct Bandwidth {
    pub channel: &'static str,
    pub rad_s: f64,
    pub drives: &'static [&'static str],
}

/// Errors of a loop process.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("loop {loop_name:?}: {what}")]
    Setup { loop_name: String, what: String },
    #[error("loop {loop_name:?}.params.{field}: {what}")]
    Param {
        loop_name: String,
        field: String,
        what: String,
    },
    #[error("loop {loop_name:?} requires real time (--require-rt) and was refused: {what}")]
    RtRefused { loop_name: String, what: String },
    #[error("loop {loop_name:?}: {what}")]
    Law { loop_name: String, what: String },
    #[error(transparent)]
    Stats(#[from] stats::StatsFileError),
}

/// What a loop builder gets: the bus, its config, and port constructors.
pub struct NodeContext<'a> {
    pub bus: &'a Bus,
    pub resolved: &'a Resolved,
    pub lp: &'a LoopConfig,
    pub kind: &'a KindInfo,
    inputs: Vec<Rc<RefCell<InputStats>>>,
    input_connectors: Vec<Connector>,
    outputs: Vec<(String, Rc<Cell<u64>>, Connector)>,
    trigger: Option<Trigger>,
    /// Time zero of the run for fault windows: the epoch, or 0 in lockstep.
    pub fault_base_ns: u64,
    ledgers: Vec<Box<dyn Fn() -> Vec<crate::fault::FaultRecord>>>,
    /// Samples the faults of each port have acted on so far (real-time safe).
    injected: Vec<Box<dyn Fn() -> u64>>,
    /// Switches a fault of this loop's ports on or off (live injection).
    arms: Vec<ArmFault>,
    /// Installs live faults the config did not declare at this loop's ports.
    lives: Vec<LiveFault>,
    /// The run directory (ledger files go there); None outside a run.
    pub run_dir: Option<PathBuf>,
    ledger_bins: Vec<PathBuf>,
    watches: Vec<InputWatch>,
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
            inputs: vec![],
            input_connectors: vec![],
            outputs: vec![],
            trigger: None,
            fault_base_ns: 0,
            ledgers: vec![],
            injected: vec![],
            arms: vec![],
            lives: vec![],
            watches: vec![],
            run_dir: None,
            ledger_bins: vec![],
        }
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
                self.ledger_bins.len(),
            ));
            f.persist(&path, self.fault_base_ns)
                .map_err(|e| NodeError::Setup {
                    loop_name: self.lp.name.clone(),
                    what: format!("ledger file {}: {e}", path.display()),
                })?;
            self.ledger_bins.push(path);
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
        self.injected.push(Box::new(move || n.borrow().injected()));
        self.ledgers.push(Box::new(move || h.borrow().records()));
        self.arms
            .push(Box::new(move |i, s, e| a.borrow_mut().arm(i, s, e)));
        let (topic_id, me) = (
            crate::msg::source_id(topic),
            crate::msg::source_id(&self.lp.name),
        );
        self.lives.push(Box::new(move |c, p, s, e| {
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
        // Limits: the sample type's, then the config's for this input.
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
        sub.set_limits(limits.clone());
        // Receive-side faults of this input.
        let me = self.lp.name.clone();
        let rate_hz = 1e9 / producer.max(1) as f64;
        if let Some(f) = self.faults_for::<T>(&topic, crate::fault::Side::Receive(&me), rate_hz)? {
            let h = sub.set_faults(f);
            self.keep_faults(h, &topic, 1);
        }
        // Time each fault that reaches this input from its own window.
        let reaches = |f: &crate::fault::FaultConfig| {
            f.acts_at(&topic, crate::fault::Side::Publish)
                || f.acts_at(&topic, crate::fault::Side::Receive(&me))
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
            for d in detectors_for(f.kind, field, &limits).into_iter().flatten() {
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
        self.watches.push(InputWatch {
            topic: crate::msg::source_id(&topic),
            limits,
        });
        self.inputs.push(sub.stats());
        self.input_connectors.push(sub.connector());
        Ok(sub)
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
        self.outputs.push((topic, p.seq_handle(), p.connector()));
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

/// Where and when a loop process runs.
#[derive(Debug, Clone)]
pub struct NodeSpec {
    pub run_dir: PathBuf,
    pub run_id: String,
    pub loop_name: String,
    pub epoch_ns: u64,
    pub end_ns: u64,
}

/// Builds the law of a loop from its context.
pub type Builder = fn(&mut NodeContext) -> Result<Box<dyn Loop>, NodeError>;

/// Runs loop `spec.loop_name` of `resolved` to the end and leaves `<loop>.json` and
/// `<loop>.hlog` in the run directory. Returns the summary.
pub fn run_node(
    resolved: &Resolved,
    kind: &KindInfo,
    build: Builder,
    spec: &NodeSpec,
) -> Result<LoopSummary, NodeError> {
    periodic::install_stop_handler();
    // SAFETY: plain prctl; the child dies with its supervisor instead of orphaning.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGTERM as libc::c_ulong,
            0,
            0,
            0,
        )
    };
    let lp = resolved
        .loop_named(&spec.loop_name)
        .ok_or_else(|| NodeError::Setup {
            loop_name: spec.loop_name.clone(),
            what: "no such loop in the run's config".into(),
        })?;
    let bus = Bus::new(&spec.run_id, &lp.name)?;
    let mut ctx = NodeContext::new(&bus, resolved, lp, kind);
    ctx.fault_base_ns = ctx_base(resolved, spec);
    ctx.run_dir = Some(spec.run_dir.clone());
    ctx.known_params()?;
    let mut law = build(&mut ctx)?;
    let mut stats_pub =
        bus.publisher::<LoopStatsSnapshot>(&stats_topic(&lp.name), Qos::latest())?;
    let mut control = bus
        .subscriber::<Control>(CONTROL_TOPIC, control_qos(resolved), u64::MAX)?
        .multi_source();
    let trigger = ctx.trigger.take().unwrap_or(Trigger::Time);
    let mut lockstep = if resolved.set.run.lockstep {
        Some(LockstepPorts::new(&bus, resolved, lp)?)
    } else {
        None
    };
    let inputs = std::mem::take(&mut ctx.inputs);
    let outputs = std::mem::take(&mut ctx.outputs);
    let ledgers = std::mem::take(&mut ctx.ledgers);
    let ledger_bins = std::mem::take(&mut ctx.ledger_bins);
    let injected = std::mem::take(&mut ctx.injected);
    let arms = std::mem::take(&mut ctx.arms);
    let lives = std::mem::take(&mut ctx.lives);
    let watches = std::mem::take(&mut ctx.watches);
    let n_config = resolved.set.faults.len();
    let input_connectors = std::mem::take(&mut ctx.input_connectors);

    // The per-second interval log and its writer thread, before the real-time settings
    // (the thread must not inherit the core and priority).
    let law_tags: Vec<String> = law
        .histograms()
        .iter()
        .map(|(n, _)| n.to_string())
        .collect();
    let interval_tags: Vec<String> = stats::LOOP_TAGS
        .iter()
        .map(|t| t.to_string())
        .chain(inputs.iter().map(|i| input_age_tag(&i.borrow().topic)))
        .chain(law_tags.iter().cloned())
        .collect();
    let hlog_path = spec
        .run_dir
        .join(crate::run_dir::hlog_file(&lp.name, std::process::id()));
    let mut intervals = crate::intervals::IntervalLog::create(
        &hlog_path,
        &hlog_comment(&lp.name, &lp.kind, resolved.set.run.lockstep),
        &interval_tags,
    )?;
    for (i, input) in inputs.iter().enumerate() {
        input.borrow_mut().age_interval = Some(intervals.rec(stats::LOOP_TAGS.len() + i));
    }
    let law_base = stats::LOOP_TAGS.len() + inputs.len();
    law.attach_intervals(&|name: &str| {
        law_tags
            .iter()
            .position(|t| t == name)
            .map(|i| intervals.rec(law_base + i))
    });

    let run = &resolved.set.run;
    let (grant, _rt_guard) = rt::apply(&RtRequest {
        core: lp.core,
        fifo_priority: resolved.priority_of(lp),
        mlockall: run.mlockall,
        prefault_stack_bytes: 256 * 1024,
        timer_slack_1ns: true,
        cpu_dma_latency: run.cpu_dma_latency,
    });
    if run.require_rt && !grant.complete() {
        return Err(NodeError::RtRefused {
            loop_name: lp.name.clone(),
            what: grant.warnings.join("; "),
        });
    }

    let schedule = Schedule {
        epoch_ns: spec.epoch_ns,
        phase_ns: lp.phase_us * 1000,
        period_ns: lp.period_ns(),
        deadline_ns: lp.deadline_ns(),
        end_ns: spec.end_ns,
        overrun: lp.overrun,
    };
    let mut ex = Executive::new(schedule);
    ex.stats.intervals = Some(std::array::from_fn(|i| intervals.rec(i)));
    let start = now_ns();
    ex.join_grid_at(start);
    let late_start = ex.next_index();
    let first_release = schedule.release_ns(late_start).max(start);
    let mut next_snapshot = first_release + SNAPSHOT_PERIOD_NS;
    let mut stop_cmd = false;
    let mut snap = LoopStatsSnapshot::default();
    let (mut live_requests, mut live_refused, mut live_seen) = (0u64, 0u64, 0u64);
    let me = crate::msg::source_id(&lp.name);

    // Every process of the run set up its ports during the start-up time; connect to their
    // subscribers just before the first release, so that no release pays for it.
    let connect_at = first_release.saturating_sub(2_000_000);
    crate::clock::sleep_until(connect_at, periodic::stop_requested);
    for (_, _, c) in &outputs {
        c.connect();
    }
    for c in &input_connectors {
        c.connect();
    }
    stats_pub.connector().connect();
    control.connector().connect();
    if let Some(ls) = &lockstep {
        ls.connect();
    }
    crate::alloc::enter_release_phase();
    let (heap0, pool0) = crate::alloc::release_phase_counts();
    let (conn0, connects0) = crate::alloc::connect_counts();
    if lockstep.is_some() {
        // Simulated time from 0, each interval one simulated second (see IntervalLog).
        intervals.wait_for_writer();
        intervals.start(0);
    } else {
        intervals.start(first_release);
    }
    let mut after = |rel: &Release, st: &stats::LoopStats| {
        intervals.tick(rel.wake_ns);
        if rel.wake_ns < next_snapshot {
            return;
        }
        next_snapshot += SNAPSHOT_PERIOD_NS;
        fill_snapshot(&mut snap, st, &inputs);
        snap.faults_injected = injected.iter().map(|n| n()).sum();
        // A failed snapshot is not worth stopping a control loop for.
        let _ = stats_pub.publish(snap);
        while let Ok(Some(c)) = control.recv() {
            match c.control_kind() {
                ControlKind::Stop => {
                    stop_cmd = true;
                    periodic::request_stop();
                }
                // Live injection: from the request's origin stamp, for duration_ms.
                ControlKind::FaultOn => {
                    let start = c.header.origin_ns;
                    let end = start.saturating_add(c.duration_ms as u64 * 1_000_000);
                    for arm in &arms {
                        arm(c.fault_id as usize, start, end);
                    }
                    let delay_ns = resolved
                        .set
                        .faults
                        .get(c.fault_id as usize)
                        .map_or(0.0, |f| {
                            (f.delay_ms.unwrap_or(0.0) + f.jitter_ms.unwrap_or(0.0)) * 1e6
                        }) as u64;
                    for i in &inputs {
                        i.borrow_mut().restart_watch(
                            c.fault_id as usize,
                            start,
                            watch_end(end, delay_ns),
                        );
                    }
                }
                ControlKind::FaultOff => {
                    for arm in &arms {
                        arm(c.fault_id as usize, 0, 0);
                    }
                }
                // A live fault the config did not declare: into a spare slot of the ports
                // it is for (the request names topic, side and reader).
                ControlKind::FaultSpec if (c.fault_id as usize) >= n_config => {
                    let start = c.header.origin_ns;
                    let end = start.saturating_add(c.duration_ms as u64 * 1_000_000);
                    let params = crate::fault::FaultParams::of_control(&c);
                    let mut installed = false;
                    for live in params
                        .iter()
                        .flat_map(|p| lives.iter().map(move |l| (p, l)))
                    {
                        installed |= (live.1)(&c, live.0, start, end);
                    }
                    // `inject` sends each request a few times: count it once.
                    let bit = 1u64 << ((c.fault_id as usize - n_config) % 64);
                    if live_seen & bit == 0 {
                        live_seen |= bit;
                        live_requests += 1;
                        if !installed {
                            live_refused += 1;
                        }
                    }
                    // A request of no known kind installs nowhere: refused, not watched.
                    let Ok(params) = params else { continue };
                    let reaches_me = c.side == 0 || c.target == 0 || c.target == me;
                    for (i, w) in inputs.iter().zip(&watches) {
                        if w.topic == c.topic && reaches_me {
                            let d = detectors_for(params.kind, params.field, &w.limits);
                            let to = watch_end(end, params.delay_ns + params.jitter_ns);
                            i.borrow_mut().rewatch(c.fault_id as usize, d, start, to);
                        }
                    }
                }
                ControlKind::FaultSpec => {}
                ControlKind::None => {}
            }
        }
    };
    let base = if lockstep.is_some() { 0 } else { spec.epoch_ns };
    let slow_faults: Vec<&crate::fault::FaultConfig> = resolved
        .set
        .faults
        .iter()
        .filter(|f| {
            f.kind == crate::fault::FaultKind::Slow && f.target.as_deref() == Some(lp.name.as_str())
        })
        .collect();
    let windows: Vec<(u64, u64, u64)> = slow_faults
        .iter()
        .map(|f| {
            let end = f.end_s();
            (
                base + (f.start_s * 1e9) as u64,
                if end.is_finite() {
                    base + (end * 1e9) as u64
                } else {
                    u64::MAX
                },
                f.extra_us.unwrap_or(0) * 1000,
            )
        })
        .collect();
    let mut slowed;
    let law: &mut dyn Loop = if windows.is_empty() {
        &mut *law
    } else {
        slowed = Slowed {
            inner: &mut *law,
            booked: slow_faults.iter().map(|f| (f.label(), 0, 0)).collect(),
            windows,
            releases_slowed: 0,
            base_ns: base,
        };
        &mut slowed
    };
    let result = match lockstep.as_mut() {
        None => ex.run(&trigger, |rel| law.step(rel), &mut after),
        Some(ls) => drive_lockstep(&mut ex, ls, law, &mut after),
    };
    crate::alloc::leave_release_phase();
    let (heap1, pool1) = crate::alloc::release_phase_counts();
    let (conn1, connects1) = crate::alloc::connect_counts();
    let end = now_ns();
    let exit = match &result {
        Ok(Exit::End) => "end".to_string(),
        Ok(Exit::Stopped) if stop_cmd => "stop-command".to_string(),
        Ok(Exit::Stopped) => "signal".to_string(),
        Err(e) => format!("error: {e}"),
    };
    let trigger_name = match (&trigger, lockstep.is_some()) {
        (_, true) => "lockstep",
        (Trigger::Time, _) => "time",
        (Trigger::Data { .. }, _) => "data",
    };
    if trigger_name != "lockstep" {
        ex.stats.skipped += late_start;
    }
    let st = &ex.stats;
    let fault_names: Vec<String> = resolved
        .set
        .faults
        .iter()
        .map(|f| f.label())
        .chain((0..crate::fault::LIVE_SLOTS).map(crate::fault::live_label))
        .collect();
    let mut counters = BTreeMap::new();
    law.counters(&mut counters);
    // JSON has no infinities: a counter that is not finite (e.g. "closest approach" to a
    // waypoint never flown to) is left out.
    counters.retain(|_, v| v.is_finite());
    counters.insert("late_start_releases".into(), late_start as f64);
    if let Some(ls) = &lockstep {
        counters.insert(
            if ls.master {
                "lockstep.tick_resends"
            } else {
                "lockstep.repeated_ticks"
            }
            .into(),
            (ls.resends + ls.repeats) as f64,
        );
    }
    if live_requests > 0 {
        counters.insert("fault.live_requests".into(), live_requests as f64);
        counters.insert("fault.live_refused".into(), live_refused as f64);
    }
    // Meaningful when the process runs on `alloc::RtAllocator` (the flightloop binary does).
    counters.insert("heap_allocs_in_releases".into(), (heap1 - heap0) as f64);
    counters.insert("pool_allocs_in_releases".into(), (pool1 - pool0) as f64);
    // Connecting to peers that appeared during the run (restarts, `inject`): see alloc.
    counters.insert("heap_allocs_in_reconnects".into(), (conn1 - conn0) as f64);
    counters.insert("reconnects".into(), (connects1 - connects0) as f64);
    let summary = LoopSummary {
        name: lp.name.clone(),
        kind: lp.kind.clone(),
        pid: std::process::id(),
        rate_hz: lp.rate_hz as f64,
        period_ns: schedule.period_ns,
        deadline_ns: schedule.deadline_ns,
        trigger: trigger_name.into(),
        // A data-triggered loop keeps its grid too: one release per slot (see periodic).
        expected_releases: match &lockstep {
            Some(ls) => ls.due_releases(),
            // Stopped early (a signal, a stop command, a failure): the grid up to the stop,
            // every point of which it executed or skipped.
            None if exit != "end" => st.releases + st.skipped,
            None => schedule.due_releases(),
        },
        releases: st.releases,
        skipped: st.skipped,
        deadline_misses: st.deadline_misses,
        active_s: end.saturating_sub(first_release) as f64 * 1e-9,
        first_release_ns: first_release,
        rt: grant,
        exit,
        wakeup_lateness_ns: Percentiles::of(&st.wakeup_lateness),
        execution_ns: Percentiles::of(&st.execution),
        response_ns: Percentiles::of(&st.response),
        wakeup_lateness_executed_ns: Percentiles::of(&st.wakeup_lateness_executed),
        response_executed_ns: Percentiles::of(&st.response_executed),
        inputs: inputs
            .iter()
            .map(|i| input_summary(&i.borrow(), &fault_names))
            .collect(),
        outputs: outputs
            .iter()
            .map(|(t, s, _)| OutputSummary {
                topic: t.clone(),
                published: s.get(),
                last_seq: s.get(),
            })
            .collect(),
        histograms: law
            .histograms()
            .iter()
            .map(|(n, h)| (n.to_string(), Percentiles::of(h)))
            .collect(),
        counters,
        faults: ledgers.iter().flat_map(|l| l()).collect(),
    };
    write_ledger(&spec.run_dir, &summary, ctx_base(resolved, spec))?;
    // Written in full: the files that would have survived a kill are not needed.
    for b in &ledger_bins {
        let _ = std::fs::remove_file(b);
    }
    let end_of_log = if lockstep.is_some() {
        crate::lockstep::time_ns()
    } else {
        end
    };
    write_loop_files(
        &spec.run_dir,
        &summary,
        &ex,
        &inputs,
        &law.histograms(),
        spec,
        (intervals, end_of_log),
    )?;
    law.finish(&spec.run_dir)?;
    result?;
    Ok(summary)
}

/// The lockstep protocol's ports of one loop process.
struct LockstepPorts {
    master: bool,
    /// base rate / this loop's rate.
    divisor: u64,
    base_period_ns: u64,
    total_ticks: u64,
    tick_pub: Option<Publisher<Control>>,
    tick_sub: Option<Subscriber<Control>>,
    ack_pub: Option<Publisher<Control>>,
    ack_sub: Option<Subscriber<Control>>,
    listener: iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
    /// Master: (source, divisor, ticks acknowledged) of every other loop.
    followers: Vec<(u32, u64, u64)>,
    names: Vec<String>,
    /// Master: ticks sent again because a follower had not acknowledged them in time.
    resends: u64,
    /// Follower: repeated ticks acknowledged again.
    repeats: u64,
}

impl LockstepPorts {
    fn new(bus: &Bus, r: &Resolved, lp: &LoopConfig) -> Result<Self, NodeError> {
        let master_name = r.lockstep_master();
        let master = lp.name == master_name;
        let n = r.set.loops.len();
        let base = r.set.run.base_rate_hz as u64;
        let tick_q = Qos::queue(1024).notify().max_subscribers(n + 2);
        let ack_q = Qos::queue(1024).notify().max_publishers(n + 2);
        crate::lockstep::enable(crate::msg::source_id(master_name), master);
        let others: Vec<&LoopConfig> = r
            .set
            .loops
            .iter()
            .filter(|l| l.name != master_name)
            .collect();
        Ok(Self {
            master,
            divisor: base / lp.rate_hz.max(1) as u64,
            base_period_ns: crate::clock::NS_PER_S / base,
            total_ticks: (r.set.run.duration_s * base as f64).round() as u64,
            tick_pub: if master {
                Some(bus.publisher(crate::lockstep::TICK_TOPIC, tick_q)?)
            } else {
                None
            },
            tick_sub: if master {
                None
            } else {
                Some(
                    bus.subscriber(crate::lockstep::TICK_TOPIC, tick_q, u64::MAX)?
                        .ungated(),
                )
            },
            ack_pub: if master {
                None
            } else {
                Some(bus.publisher(crate::lockstep::ACK_TOPIC, ack_q)?)
            },
            ack_sub: if master {
                Some(
                    bus.subscriber(crate::lockstep::ACK_TOPIC, ack_q, u64::MAX)?
                        .ungated(),
                )
            } else {
                None
            },
            listener: bus.listener(if master {
                crate::lockstep::ACK_TOPIC
            } else {
                crate::lockstep::TICK_TOPIC
            })?,
            followers: others
                .iter()
                .map(|l| {
                    (
                        crate::msg::source_id(&l.name),
                        base / l.rate_hz.max(1) as u64,
                        0,
                    )
                })
                .collect(),
            names: others.iter().map(|l| l.name.clone()).collect(),
            resends: 0,
            repeats: 0,
        })
    }

    fn connect(&self) {
        for c in [
            self.tick_pub.as_ref().map(|p| p.connector()),
            self.ack_pub.as_ref().map(|p| p.connector()),
        ]
        .into_iter()
        .flatten()
        {
            c.connect();
        }
        for c in [
            self.tick_sub.as_ref().map(|p| p.connector()),
            self.ack_sub.as_ref().map(|p| p.connector()),
        ]
        .into_iter()
        .flatten()
        {
            c.connect();
        }
    }

    fn due_releases(&self) -> u64 {
        self.total_ticks.div_ceil(self.divisor)
    }

    fn wait_event(&self) {
        let _ = self
            .listener
            .timed_wait(|_| {}, core::time::Duration::from_millis(20));
    }
}

/// How long the master waits for one tick's acknowledgements before giving up [ns].
const LOCKSTEP_TIMEOUT_NS: u64 = 10_000_000_000;
/// How long the master waits for a tick's acknowledgements before sending it again [ns].
const LOCKSTEP_RESEND_NS: u64 = 200_000_000;

fn drive_lockstep(
    ex: &mut Executive,
    ls: &mut LockstepPorts,
    law: &mut dyn Loop,
    after: &mut dyn FnMut(&Release, &stats::LoopStats),
) -> Result<Exit, NodeError> {
    let dt = ls.base_period_ns;
    if ls.master {
        for k in 0..ls.total_ticks {
            crate::lockstep::set_time(k, k * dt);
            let tick_pub = ls.tick_pub.as_mut().expect("master has the tick publisher");
            tick_pub.publish(Control::default())?;
            let t0 = now_ns();
            let mut resent = t0;
            loop {
                let ack_sub = ls.ack_sub.as_mut().expect("master has the ack subscriber");
                while let Some(a) = ack_sub.recv()? {
                    for f in ls.followers.iter_mut() {
                        if f.0 == a.header.source {
                            f.2 = f.2.max(a.header.tick + 1);
                        }
                    }
                }
                let pending = ls.followers.iter().position(|f| k % f.1 == 0 && f.2 <= k);
                let Some(i) = pending else { break };
                if periodic::stop_requested() {
                    return Ok(Exit::Stopped);
                }
                // A follower that opened its tick subscriber after this tick was sent (a slow
                // start on a loaded machine) never got it: send it again now and then; the
                // followers step each tick once and acknowledge repeats.
                if now_ns() - resent > LOCKSTEP_RESEND_NS {
                    resent = now_ns();
                    ls.resends += 1;
                    ls.tick_pub
                        .as_mut()
                        .expect("master has the tick publisher")
                        .publish(Control::default())?;
                }
                if now_ns() - t0 > LOCKSTEP_TIMEOUT_NS {
                    return Err(NodeError::Setup {
                        loop_name: "lockstep".into(),
                        what: format!(
                            "loop {:?} did not finish tick {k} within 10 s (died or hung?)",
                            ls.names[i]
                        ),
                    });
                }
                ls.wait_event();
            }
            // The master steps over [k, k+1): what it publishes belongs to tick k + 1.
            crate::lockstep::set_time(k + 1, (k + 1) * dt);
            let wake = now_ns();
            let rel = Release {
                index: k,
                release_ns: (k + 1) * dt,
                wake_ns: (k + 1) * dt,
            };
            law.step(&rel)?;
            ex.record(wake, wake, now_ns());
            after(&rel, &ex.stats);
        }
        let mut stop = Control {
            kind: ControlKind::Stop as u32,
            ..Default::default()
        };
        stop.header.tick = ls.total_ticks;
        ls.tick_pub.as_mut().expect("master").publish(stop)?;
        return Ok(Exit::End);
    }
    let mut done: Option<u64> = None;
    loop {
        let tick_sub = ls
            .tick_sub
            .as_mut()
            .expect("follower has the tick subscriber");
        let Some(c) = tick_sub.recv()? else {
            if periodic::stop_requested() {
                return Ok(Exit::Stopped);
            }
            ls.wait_event();
            continue;
        };
        if c.control_kind() == ControlKind::Stop {
            return Ok(Exit::End);
        }
        let k = c.header.tick;
        if k % ls.divisor != 0 {
            continue;
        }
        if done.is_some_and(|d| k <= d) {
            // A tick sent again: already stepped, acknowledge it again.
            ls.repeats += 1;
            ls.ack_pub
                .as_mut()
                .expect("follower has the ack publisher")
                .publish(Control::default())?;
            continue;
        }
        done = Some(k);
        crate::lockstep::set_time(k, k * dt);
        let wake = now_ns();
        let rel = Release {
            index: k / ls.divisor,
            release_ns: k * dt,
            wake_ns: k * dt,
        };
        law.step(&rel)?;
        ex.record(wake, wake, now_ns());
        ls.ack_pub
            .as_mut()
            .expect("follower has the ack publisher")
            .publish(Control::default())?;
        after(&rel, &ex.stats);
    }
}

fn fill_snapshot(
    snap: &mut LoopStatsSnapshot,
    st: &stats::LoopStats,
    inputs: &[Rc<RefCell<InputStats>>],
) {
    let q = |h: &hdrhistogram::Histogram<u64>| {
        if h.is_empty() {
            [0; 3]
        } else {
            [h.value_at_quantile(0.5), h.value_at_quantile(0.99), h.max()]
        }
    };
    snap.releases = st.releases;
    snap.skipped = st.skipped;
    snap.deadline_misses = st.deadline_misses;
    snap.wakeup_lateness_ns = q(&st.wakeup_lateness);
    snap.execution_ns = q(&st.execution);
    snap.response_ns = q(&st.response);
    snap.input_faults = [0; 8];
    for i in inputs {
        for (a, c) in snap.input_faults.iter_mut().zip(i.borrow().counts()) {
            *a += c;
        }
    }
}

/// Time zero of fault windows and ledger times: 0 in lockstep, the epoch otherwise.
fn ctx_base(resolved: &Resolved, spec: &NodeSpec) -> u64 {
    if resolved.set.run.lockstep {
        0
    } else {
        spec.epoch_ns
    }
}

use crate::run_dir::ledger_file;

/// Name of the `k`-th ledger file (one per faulted port) of this loop instance; a process
/// that ends normally removes them, a killed one leaves them for the report.
pub fn ledger_bin(loop_name: &str, pid: u32, k: usize) -> String {
    format!("{loop_name}.{pid}.{k}.ledger.bin")
}

/// Header of the ledger files.
pub const LEDGER_HEADER: &str = "t_s,fault,kind,topic,side,port_of,seq";

/// The rows of `ledger.csv` for the records of loop `loop_name`'s ports, with their times
/// [s after `base_ns`]: one row per sample a fault acted on.
pub fn ledger_rows(
    loop_name: &str,
    recs: &[crate::fault::FaultRecord],
    base_ns: u64,
) -> Vec<(f64, String)> {
    let mut out = vec![];
    for r in recs {
        // The port that injected: the reader's on the receive side, else this loop's.
        let who = if r.side == "receive" {
            r.reader.as_str()
        } else {
            loop_name
        };
        for (t, seq) in &r.events {
            let t_s = t.saturating_sub(base_ns) as f64 * 1e-9;
            out.push((
                t_s,
                format!(
                    "{t_s:.6},{},{},{},{},{who},{seq}",
                    r.name, r.kind, r.topic, r.side
                ),
            ));
        }
    }
    out
}

/// Writes every event of this instance's fault ledgers: one row per sample a fault acted on.
fn write_ledger(dir: &Path, summary: &LoopSummary, base_ns: u64) -> Result<(), NodeError> {
    if summary.faults.is_empty() {
        return Ok(());
    }
    let mut out = String::from(LEDGER_HEADER);
    out.push('\n');
    for (_, row) in ledger_rows(&summary.name, &summary.faults, base_ns) {
        out.push_str(&row);
        out.push('\n');
    }
    let path = dir.join(ledger_file(&summary.name, summary.pid));
    std::fs::write(&path, out).map_err(|source| {
        NodeError::Stats(stats::StatsFileError::Write {
            path: path.display().to_string(),
            source,
        })
    })
}

fn input_summary(i: &InputStats, fault_names: &[String]) -> InputSummary {
    InputSummary {
        topic: i.topic.clone(),
        received: i.received,
        gaps: i.gaps,
        superseded: i.superseded,
        lost: i.lost,
        duplicates: i.duplicates,
        reordered: i.reordered,
        stale: i.stale,
        no_new_data: i.no_new_data,
        first_seq: i.first_seq,
        last_seq: i.last_seq,
        age_ns: Percentiles::of(&i.age),
        corrupted: i.corrupted,
        non_finite: i.non_finite,
        repeated: i.repeated,
        publisher_restarts: i.publisher_restarts,
        first_detected_ns: stats::DETECT_NAMES
            .iter()
            .zip(i.first_detected_ns)
            .filter(|(_, t)| *t != 0)
            .map(|(n, t)| (n.to_string(), t))
            .collect(),
        out_of_range: i.out_of_range,
        fault_watches: i
            .watches
            .iter()
            .filter(|w| w.detect != stats::NO_DETECTOR)
            .filter_map(|w| {
                Some(stats::FaultWatch {
                    fault: fault_names.get(w.fault)?.clone(),
                    detector: stats::DETECT_NAMES.get(w.detect as usize)?.to_string(),
                    first_ns: w.first_ns,
                    count: w.count,
                })
            })
            .collect(),
    }
}

fn hlog_comment(name: &str, kind: &str, lockstep: bool) -> String {
    format!(
        "flightloop loop {name} ({kind}), times in ns, interval stamps in {} seconds",
        if lockstep {
            "simulated"
        } else {
            "CLOCK_MONOTONIC"
        }
    )
}

/// Tag of the input-age histogram of `topic` in a loop's interval log.
pub fn input_age_tag(topic: &str) -> String {
    format!("input_age:{}", topic.replace([' ', ','], "_"))
}

fn write_loop_files(
    dir: &Path,
    summary: &LoopSummary,
    ex: &Executive,
    inputs: &[Rc<RefCell<InputStats>>],
    extra: &[(&'static str, &hdrhistogram::Histogram<u64>)],
    spec: &NodeSpec,
    (intervals, end_ns): (crate::intervals::IntervalLog, u64),
) -> Result<(), NodeError> {
    let st = &ex.stats;
    let borrowed: Vec<_> = inputs.iter().map(|i| i.borrow()).collect();
    let tags: Vec<String> = borrowed.iter().map(|i| input_age_tag(&i.topic)).collect();
    let mut hists: Vec<(&str, &hdrhistogram::Histogram<u64>)> = vec![
        ("wakeup_lateness", &st.wakeup_lateness),
        ("execution", &st.execution),
        ("response", &st.response),
        ("wakeup_lateness_executed", &st.wakeup_lateness_executed),
        ("response_executed", &st.response_executed),
    ];
    for (t, i) in tags.iter().zip(&borrowed) {
        hists.push((t.as_str(), &i.age));
    }
    hists.extend_from_slice(extra);
    let start_s = spec.epoch_ns as f64 * 1e-9;
    let dur_s = spec.end_ns.saturating_sub(spec.epoch_ns) as f64 * 1e-9;
    // Several instances of one loop (restarts) leave one log each; the pid keeps them apart
    // (run_dir::hlog_file).
    // The per-second intervals are in the log already: append the rest of each total. If
    // that fails, the log is written again with the totals alone (nothing is lost).
    if intervals.finish(&hists, end_ns).is_err() {
        stats::write_interval_log(
            &dir.join(crate::run_dir::hlog_file(&summary.name, summary.pid)),
            &hlog_comment(&summary.name, &summary.kind, false),
            start_s,
            dur_s,
            &hists,
        )?;
    }
    let json = serde_json::to_string_pretty(summary).map_err(|e| NodeError::Setup {
        loop_name: summary.name.clone(),
        what: format!("summary: {e}"),
    })?;
    let path = dir.join(crate::run_dir::summary_file(&summary.name, summary.pid));
    std::fs::write(&path, json).map_err(|source| {
        NodeError::Stats(stats::StatsFileError::Write {
            path: path.display().to_string(),
            source,
        })
    })
}
