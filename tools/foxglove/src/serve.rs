//! `flightloop foxglove-serve --run DIR`: the run live in Foxglove.
//!
//! The supervisor starts it before the loops when the set has a `[foxglove]` table (or
//! `run --foxglove`). It is a niced SCHED_OTHER process, one more subscriber of each topic it
//! serves, reading with the recorder's deep buffer (`Bus::recording_receiver`): a loop never
//! waits for it, and a sample it was too slow for is overwritten and counted as missed (from
//! the publishers' sequence numbers). It serves through Foxglove's own WebSocket server (the
//! `foxglove` crate, protocol `foxglove.sdk.v1`), on tokio threads of its own.
//!
//! What it serves is what run.mcap holds, so a Foxglove layout made for run.mcap works on
//! the live run: each topic under its own name as a channel of ROS 2 message schema
//! (`ros2msg`, [`ros2_schema`]) and CDR encoding ([`cdr`]), every message at its sample's
//! stamp (`log_time`, the run's clock: CLOCK_MONOTONIC in real time, simulated time in
//! lockstep), and each loop's `stats/<loop>` and `params/<loop>`.
//!
//! When it wakes (DESIGN.md, "Time"): in real time, for the sample of its fastest topic due
//! `max_delay_ms` after the newest it sent (the phase of that topic's stamps on its
//! producer's period, `wake::Arrivals`), then it sends everything that came since, on every
//! topic. The default 10 ms is 100 wake-ups a second rather than 1,000, and shorter than a
//! 60 Hz display's frame (16.7 ms). In lockstep simulated time runs many times faster
//! than the wall clock, and the server is not part of it (simulated time never waits for a
//! view): it drains as it can, resting 1 ms when nothing came.

use anyhow::{Context as _, Result};
use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use flightloop_runtime::bus::{Bus, BusError, Qos, Receiver};
use flightloop_runtime::cdr::{cdr, ros2_schema, schema_name};
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::msg::{Message, LAYOUT_VERSION};
use flightloop_runtime::wake::Arrivals;
use flightloop_runtime::{node, supervisor};

use crate::config::{FoxgloveConfig, FoxgloveReport, ServedTopic, SUMMARY};

/// Nice value of the server (as the recorder's: behind every process of normal priority).
const NICE: libc::c_int = 10;
/// After a sample's expected arrival, how long the server gives it [ns].
const WAKE_MARGIN_NS: u64 = 100_000;
/// How soon it looks again when the sample it woke for is not there yet [ns].
const WAKE_RETRY_NS: u64 = 100_000;
/// The longest it sleeps [ns]: before the first sample, and for a topic that stopped.
const WAKE_CAP_NS: u64 = 50_000_000;
/// Lockstep: its rest when nothing came.
const LOCKSTEP_REST: Duration = Duration::from_millis(1);

/// What the server does with a sample type: its entry in the registry.
pub struct Entry {
    open: fn(Open<'_>) -> Result<Box<dyn Served>>,
}

impl Entry {
    pub fn of<T: Message>() -> Self {
        Self {
            open: |o| o.call::<T>(),
        }
    }
}

/// Opens topic `topic` as sample type `T` and adds its channel.
struct Open<'a> {
    bus: &'a Bus,
    ctx: &'a Arc<foxglove::Context>,
    topic: &'a str,
    qos: Qos,
}

impl Open<'_> {
    fn call<T: Message>(self) -> Result<Box<dyn Served>> {
        // The same schema and metadata as run.mcap's channel of the topic.
        let schema = foxglove::Schema::new(
            schema_name(T::NAME),
            "ros2msg",
            ros2_schema::<T>().into_bytes(),
        );
        let meta = BTreeMap::from([
            ("flightloop.type".to_string(), T::NAME.to_string()),
            ("flightloop.layout".to_string(), LAYOUT_VERSION.to_string()),
        ]);
        let channel = foxglove::ChannelBuilder::new(self.topic)
            .message_encoding("cdr")
            .schema(schema)
            .metadata(meta)
            .context(self.ctx)
            .build_raw()
            .with_context(|| format!("{}: cannot add its Foxglove channel", self.topic))?;
        let rx = self
            .bus
            .recording_receiver::<T>(self.topic, self.qos)
            .map_err(BusError::from)
            .with_context(|| format!("cannot subscribe to {}", self.topic))?;
        Ok(Box::new(Tap {
            topic: self.topic.to_string(),
            rx,
            channel,
            row: ServedTopic {
                msg: T::NAME.to_string(),
                ..ServedTopic::default()
            },
            last_seq: HashMap::new(),
        }))
    }
}

/// A served topic whatever its type.
trait Served {
    /// Sends what arrived since the last call (encoded only for a subscribed client); how
    /// many samples that was. `sent(stamp)` is called with each sample's stamp.
    fn drain(&mut self, buf: &mut Vec<u8>, sent: &mut dyn FnMut(u64)) -> Result<usize>;
    fn topic(&self) -> &str;
    fn row(&self) -> ServedTopic;
}

/// One served topic of sample type `T`.
struct Tap<T: Message> {
    topic: String,
    rx: Receiver<T>,
    channel: Arc<foxglove::RawChannel>,
    row: ServedTopic,
    /// (source, instance) -> the last sequence number read.
    last_seq: HashMap<(u32, u32), u64>,
}

impl<T: Message> Served for Tap<T> {
    fn drain(&mut self, buf: &mut Vec<u8>, sent: &mut dyn FnMut(u64)) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.rx.receive().map_err(BusError::from)? {
            n += 1;
            self.row.received += 1;
            let h = *s.header();
            let last = self.last_seq.entry((h.source, h.instance)).or_insert(0);
            self.row.missed += h.seq.saturating_sub(*last + 1);
            *last = (*last).max(h.seq);
            // Encoded only for a client that subscribed (the SDK drops it otherwise).
            if self.channel.has_sinks() {
                cdr(&s, buf);
                self.channel.log_with_meta(
                    buf,
                    foxglove::PartialMetadata {
                        log_time: Some(h.stamp_ns),
                    },
                );
            }
            sent(h.stamp_ns);
        }
        Ok(n)
    }

    fn topic(&self) -> &str {
        &self.topic
    }

    fn row(&self) -> ServedTopic {
        self.row.clone()
    }
}

/// Counts the server's clients and their subscriptions (called on the SDK's threads).
#[derive(Default)]
struct Clients {
    now: AtomicU64,
    most: AtomicU64,
    connections: AtomicU64,
    subscribed: Mutex<BTreeMap<String, u64>>,
}

impl Clients {
    /// Per topic, how many times a client subscribed to it so far.
    fn subscribed(&self) -> BTreeMap<String, u64> {
        self.subscribed
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// Waits up to `seconds` for a client to subscribe to anything (before the loops start: the
/// server is not ready yet); how long it waited [s].
fn wait_for_client(clients: &Clients, seconds: f64) -> f64 {
    let start = std::time::Instant::now();
    let limit = Duration::from_secs_f64(seconds);
    while clients.subscribed().is_empty() && start.elapsed() < limit {
        std::thread::sleep(Duration::from_millis(10));
    }
    start.elapsed().as_secs_f64()
}

impl foxglove::websocket::ServerListener for Clients {
    fn on_client_connect(&self) {
        self.connections.fetch_add(1, Ordering::Relaxed);
        let n = self.now.fetch_add(1, Ordering::Relaxed) + 1;
        self.most.fetch_max(n, Ordering::Relaxed);
    }

    fn on_client_disconnect(&self) {
        let _ = self
            .now
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
    }

    fn on_subscribe(
        &self,
        _client: foxglove::websocket::Client,
        channel: foxglove::websocket::ChannelView,
    ) {
        let mut s = self.subscribed.lock().unwrap_or_else(|e| e.into_inner());
        *s.entry(channel.topic().to_string()).or_insert(0) += 1;
    }
}

/// The topics served: the run's with a sample type the registry knows, then each loop's
/// stats and parameters, those the table names (all when it names none).
fn open_taps(
    bus: &Bus,
    r: &flightloop_runtime::config::Resolved,
    f: &FoxgloveConfig,
    ctx: &Arc<foxglove::Context>,
    problems: &mut Vec<String>,
) -> Result<Vec<Box<dyn Served>>> {
    let mut taps = vec![];
    for t in r.topics.values().filter(|t| f.serves(&t.name)) {
        let Some(m) = t.msg else {
            problems.push(format!("{}: no sample type; not served", t.name));
            continue;
        };
        let Some(e) = flightloop_runtime::registry::entry::<Entry>(m.name) else {
            problems.push(format!(
                "{}: this executable cannot decode {} samples; not served",
                t.name, m.name
            ));
            continue;
        };
        let open = Open {
            bus,
            ctx,
            topic: &t.name,
            qos: t.qos,
        };
        taps.push((e.open)(open)?);
    }
    for lp in &r.set.loops {
        let stats = node::stats_topic(&lp.name);
        if f.serves(&stats) {
            let open = Open {
                bus,
                ctx,
                topic: &stats,
                qos: Qos::latest(),
            };
            taps.push(open.call::<flightloop_runtime::msg::LoopStatsSnapshot>()?);
        }
        let params = node::params_topic(&lp.name);
        if f.serves(&params) {
            let open = Open {
                bus,
                ctx,
                topic: &params,
                qos: Qos::latest(),
            };
            taps.push(open.call::<flightloop_runtime::msg::ParamState>()?);
        }
    }
    Ok(taps)
}

/// The served topic whose producer is fastest (the one the server wakes for), with its
/// period [ns].
fn fastest(taps: &[Box<dyn Served>], r: &flightloop_runtime::config::Resolved) -> (usize, u64) {
    taps.iter()
        .enumerate()
        .filter_map(|(i, t)| {
            let p = r.topics.get(t.topic())?.producer_period_ns;
            (p > 0).then_some((i, p))
        })
        .min_by_key(|&(_, p)| p)
        .unwrap_or((0, 0))
}

/// Binds the server at `f.listen`, or says why it cannot (naming the field).
fn start_server(
    f: &FoxgloveConfig,
    run: &Path,
    ctx: &Arc<foxglove::Context>,
    clients: &Arc<Clients>,
) -> Result<(foxglove::WebSocketServerHandle, SocketAddr), String> {
    let addr: SocketAddr = f
        .listen
        .parse()
        .map_err(|e| format!("foxglove.listen: {:?}: {e}", f.listen))?;
    let handle = foxglove::WebSocketServer::new()
        .name(format!("flightloop {}", supervisor::run_id_of(run)))
        .bind(addr.ip().to_string(), addr.port())
        .context(ctx)
        .listener(clients.clone())
        .message_backlog_size(f.backlog)
        .start_blocking()
        .map_err(|e| format!("foxglove.listen: cannot serve on {addr}: {e}"))?;
    let bound = SocketAddr::new(addr.ip(), handle.port());
    Ok((handle, bound))
}

fn write_summary(run: &Path, rep: &FoxgloveReport) -> Result<()> {
    std::fs::write(run.join(SUMMARY), serde_json::to_string_pretty(rep)?)?;
    Ok(())
}

/// Sends what comes on `taps` to the server's clients until `closed` and nothing more came,
/// waking as the module's docs say; the delays from the fastest topic's stamps to their
/// hand-off [ns] (real time only).
fn forward(
    taps: &mut [Box<dyn Served>],
    r: &flightloop_runtime::config::Resolved,
    f: &FoxgloveConfig,
    closed: &AtomicBool,
    rep: &mut FoxgloveReport,
) -> Result<hdrhistogram::Histogram<u64>> {
    let lockstep = r.set.run.lockstep;
    let (fast, period_ns) = fastest(taps, r);
    let mut arrivals = Arrivals::new(period_ns, WAKE_MARGIN_NS, WAKE_RETRY_NS);
    let hold_ns = ((f.max_delay_ms * 1e6) as u64).max(period_ns / 2).max(1);
    let mut delays = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut buf = Vec::with_capacity(1024);
    let mut newest: Option<u64> = None;
    loop {
        // A close seen before the pass: every loop had ended, so what it finds is the last.
        let last = closed.load(Ordering::Acquire);
        rep.wakeups += 1;
        let mut n = 0;
        for (i, t) in taps.iter_mut().enumerate() {
            let now = now_ns();
            n += match i == fast {
                true => t.drain(&mut buf, &mut |stamp| {
                    arrivals.observe(stamp);
                    newest = Some(newest.map_or(stamp, |x| x.max(stamp)));
                    if !lockstep {
                        let _ = delays.record(now.saturating_sub(stamp).max(1));
                    }
                })?,
                false => t.drain(&mut buf, &mut |_| {})?,
            };
        }
        if last && n == 0 {
            return Ok(delays);
        }
        match lockstep {
            true if n == 0 => std::thread::sleep(LOCKSTEP_REST),
            true => {}
            false => {
                let due = newest.map(|t| t + hold_ns);
                let wait = arrivals.wait_ns(due, now_ns(), WAKE_CAP_NS);
                std::thread::sleep(Duration::from_nanos(wait));
            }
        }
    }
}

/// `flightloop foxglove-serve --run DIR`: serves the run until its standard input closes
/// (the supervisor closes it after the loops), then writes `foxglove.json`.
pub fn serve(run: &Path) -> Result<()> {
    // SAFETY: setting a signal disposition and this process's nice value.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
        libc::setpriority(libc::PRIO_PROCESS, 0, NICE);
    }
    let r = flightloop_runtime::registry::run_config(run)?;
    let f = crate::config::of(&r.set)
        .map_err(anyhow::Error::msg)?
        .context("the run's config has no [foxglove] table")?;
    let mut rep = FoxgloveReport {
        listen: f.listen.clone(),
        ..FoxgloveReport::default()
    };
    let ctx = foxglove::Context::new();
    let bus = Bus::new(&supervisor::run_id_of(run), "foxglove")?;
    let mut taps = open_taps(&bus, &r, &f, &ctx, &mut rep.problems)?;
    let clients = Arc::new(Clients::default());
    let (server, bound) = match start_server(&f, run, &ctx, &clients) {
        Ok(s) => s,
        Err(e) => {
            // No server: the summary says why, and the supervisor's report with it.
            rep.problems.push(e.clone());
            write_summary(run, &rep)?;
            anyhow::bail!(e);
        }
    };
    rep.bound = bound.to_string();
    eprintln!("flightloop: Foxglove: open ws://{bound} in Foxglove's app (Open connection, Foxglove WebSocket)");
    if f.wait_for_client_s > 0.0 {
        rep.waited_s = wait_for_client(&clients, f.wait_for_client_s);
        if clients.subscribed().is_empty() {
            rep.problems.push(format!(
                "no client subscribed within foxglove.wait_for_client_s = {} s: the loops started without one",
                f.wait_for_client_s
            ));
        }
    }
    // Every subscriber exists: the supervisor may start the loops.
    let closed = supervisor::child::ready()?;
    let delays = forward(&mut taps, &r, &f, &closed, &mut rep)?;
    rep.clients_at_once = clients.most.load(Ordering::Relaxed);
    rep.connections = clients.connections.load(Ordering::Relaxed);
    rep.subscribed = clients.subscribed();
    rep.topics = taps
        .iter()
        .map(|t| (t.topic().to_string(), t.row()))
        .collect();
    if !delays.is_empty() {
        let us = |q: f64| delays.value_at_quantile(q) as f64 / 1e3;
        rep.delay_us = Some([us(0.5), us(0.99), delays.max() as f64 / 1e3]);
    }
    rep.cpu_s = supervisor::child::cpu_seconds();
    server.stop().wait_blocking();
    write_summary(run, &rep)
}
