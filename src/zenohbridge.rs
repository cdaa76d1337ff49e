//! `flightloop zenoh-bridge --run DIR --host H`: one host's topics to and from the others
//! over Zenoh (started by the supervisor of `flightloop run --host H` before its loops,
//! closed through its standard input after them; it writes `zenoh.json`).
//!
//! - Every topic this host publishes and another host reads (or `[zenoh] export` names) is
//!   read from iceoryx2 as it comes and put on Zenoh under `flightloop/<vehicle>/<topic>`:
//!   the sample's fixed layout as is, with the CDR encapsulation the MCAP recording uses
//!   (the same ros2msg schema decodes both).
//! - Every topic this host reads and another publishes is a remote input. The subscription's
//!   callback only queues what arrives (bounded by `queue`; a full queue drops and counts);
//!   the bridge's loop checks each sample (its size, its checksum, that its source is the
//!   loop that publishes the topic, that its sequence moves on) and publishes it on iceoryx2
//!   with its header (seq, source, instance, origin) as it came. Its stamps are moved onto
//!   this host's clock by the estimated offset, so a consumer's input age and the plant's
//!   end-to-end latency are measured across hosts. Anything else put under the vehicle's
//!   keys is refused and counted, by reason.
//! - The bridges estimate each other's clock (CLOCK_MONOTONIC) as NTP does: a ping every
//!   200 ms, answered at once; the offset of the round trip with the least delay, within
//!   half that delay.
//!
//! It is not a real-time process: SCHED_OTHER, never in a hard loop's way. It polls
//! iceoryx2 every `POLL` (a sample waits at most that long before it is put on Zenoh). Its
//! publications are reliable with blocking congestion control: a slow link blocks the
//! bridge, never a loop, and loses nothing.

use anyhow::{anyhow, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flightloop_runtime::bus::{Bus, BusError, Receiver};
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::config::Resolved;
use flightloop_runtime::hosts::{self, ClockEstimate, ImportStats, ZenohConfig, ZenohReport};
use flightloop_runtime::msg::{self, Message};
use flightloop_runtime::port::Publisher;
use flightloop_runtime::split::{self, Split};
use flightloop_runtime::supervisor;
use zenoh::Wait;

use crate::recorder::{cdr, from_cdr};
use crate::watch::{with_type, ForType};

/// How often the bridge looks for new samples on iceoryx2.
const POLL: Duration = Duration::from_micros(500);
/// How often it pings the other hosts' bridges.
const PING_PERIOD: Duration = Duration::from_millis(200);
/// Round trips an estimate is chosen from (the last ones).
const CLOCK_WINDOW: usize = 32;

/// The key of `topic` of `vehicle`.
pub fn key(vehicle: &str, topic: &str) -> String {
    format!("flightloop/{vehicle}/{topic}")
}

/// A sample as it came from Zenoh: key, payload, arrival [ns, this host's clock].
type Arrival = (String, Vec<u8>, u64);

/// One topic sent to Zenoh.
trait Export {
    /// Puts every new sample on Zenoh; how many.
    fn pump(&mut self, buf: &mut Vec<u8>) -> Result<u64>;
}

struct Exp<T: Message> {
    rx: Receiver<T>,
    zpub: zenoh::pubsub::Publisher<'static>,
}

impl<T: Message> Export for Exp<T> {
    fn pump(&mut self, buf: &mut Vec<u8>) -> Result<u64> {
        let mut n = 0;
        while let Some(s) = self.rx.receive().map_err(BusError::from)? {
            cdr(&s, buf);
            self.zpub
                .put(buf.clone())
                .wait()
                .map_err(|e| anyhow!("zenoh put: {e}"))?;
            n += 1;
        }
        Ok(n)
    }
}

struct OpenExport<'a> {
    bus: &'a Bus,
    session: &'a zenoh::Session,
    r: &'a Resolved,
    topic: &'a str,
    vehicle: &'a str,
}

impl ForType for OpenExport<'_> {
    type Out = Result<Box<dyn Export>>;
    fn call<T: Message>(self) -> Self::Out {
        let qos = self.r.topics[self.topic].qos;
        let rx = self
            .bus
            .recording_receiver::<T>(self.topic, qos)
            .map_err(BusError::from)
            .with_context(|| format!("cannot subscribe to {}", self.topic))?;
        let zpub = self
            .session
            .declare_publisher(key(self.vehicle, self.topic))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("zenoh publisher for {}: {e}", self.topic))?;
        Ok(Box::new(Exp { rx, zpub }))
    }
}

/// One remote input.
trait Import {
    /// Checks the sample in `data` and publishes it here with its stamps moved by
    /// `offset_ns` (the producer's host clock minus this one's); its transport latency
    /// [ns] when the offset is known, or the reason it is refused.
    fn deliver(
        &mut self,
        data: &[u8],
        offset_ns: Option<i64>,
        now: u64,
    ) -> Result<Option<u64>, &'static str>;
}

struct Imp<T: Message> {
    tx: Publisher<T>,
    source: u32,
    /// (instance, seq) of the last sample delivered.
    last: Option<(u32, u64)>,
}

impl<T: Message> Import for Imp<T> {
    fn deliver(
        &mut self,
        data: &[u8],
        offset_ns: Option<i64>,
        now: u64,
    ) -> Result<Option<u64>, &'static str> {
        let mut s = from_cdr::<T>(data).ok_or("wrong_size")?;
        if msg::checksum_of(&s) != s.header().checksum {
            return Err("bad_checksum");
        }
        let h = *s.header();
        if h.source != self.source {
            return Err("wrong_source");
        }
        if matches!(self.last, Some((i, q)) if i == h.instance && h.seq <= q) {
            return Err("old_sequence");
        }
        self.last = Some((h.instance, h.seq));
        let latency = offset_ns.map(|off| {
            let hm = s.header_mut();
            hm.stamp_ns = hm.stamp_ns.saturating_add_signed(-off);
            if hm.origin_ns != 0 {
                hm.origin_ns = hm.origin_ns.saturating_add_signed(-off);
            }
            let sum = msg::checksum_of(&s);
            s.header_mut().checksum = sum;
            now.saturating_sub(s.header().stamp_ns)
        });
        self.tx.send_raw(s).map_err(|_| "iceoryx2_send_failed")?;
        Ok(latency)
    }
}

struct OpenImport<'a> {
    bus: &'a Bus,
    r: &'a Resolved,
    topic: &'a str,
    from_loop: &'a str,
}

impl ForType for OpenImport<'_> {
    type Out = Result<Box<dyn Import>>;
    fn call<T: Message>(self) -> Self::Out {
        let qos = self.r.topics[self.topic].qos;
        let tx = self
            .bus
            .publisher::<T>(self.topic, qos)
            .with_context(|| format!("cannot publish {}", self.topic))?;
        Ok(Box::new(Imp {
            tx,
            source: msg::source_id(self.from_loop),
            last: None,
        }))
    }
}

/// What this bridge knows of another host's clock.
#[derive(Default)]
struct Clock {
    /// (offset, delay) of the last round trips [ns].
    trips: Vec<(i64, u64)>,
    samples: u64,
}

impl Clock {
    fn add(&mut self, offset: i64, delay: u64) {
        if self.trips.len() == CLOCK_WINDOW {
            self.trips.remove(0);
        }
        self.trips.push((offset, delay));
        self.samples += 1;
    }

    /// The offset of the round trip with the least delay, and that delay.
    fn best(&self) -> Option<(i64, u64)> {
        self.trips.iter().copied().min_by_key(|t| t.1)
    }
}

/// The Zenoh configuration of host `host`'s bridge: a peer that listens and connects where
/// `[zenoh.hosts.<host>]` says, with multicast scouting off (peers are named, not found).
fn session_config(z: &ZenohConfig, host: &str) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    let e = z.hosts.get(host).cloned().unwrap_or_default();
    set(
        &mut c,
        "listen/endpoints",
        serde_json::to_string(&e.listen)?,
    )?;
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(&e.connect)?,
    )?;
    Ok(c)
}

/// `flightloop zenoh-bridge --run DIR --host H`.
pub fn bridge(run: &Path, host: &str) -> Result<()> {
    // SAFETY: setting a signal disposition.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
    }
    let full = crate::watch::resolved(run)?;
    let z = full
        .set
        .zenoh
        .clone()
        .context("the run's config has no [zenoh] table")?;
    let split = Split::of(&full, host);
    let bus = Bus::new(&supervisor::run_id_of(run), "zenoh")?;
    let session = zenoh::open(session_config(&z, host)?)
        .wait()
        .map_err(|e| anyhow!("cannot open the Zenoh session: {e}"))?;
    let mut report = ZenohReport {
        host: host.to_string(),
        zid: session.zid().to_string(),
        ..ZenohReport::default()
    };
    let mut exports: Vec<(String, Box<dyn Export>)> = vec![];
    for t in &split.exports {
        let Some(m) = full.topics[t].msg else {
            report
                .problems
                .push(format!("{t}: no sample type; not exported"));
            continue;
        };
        let open = OpenExport {
            bus: &bus,
            session: &session,
            r: &full,
            topic: t,
            vehicle: &z.vehicle,
        };
        let e =
            with_type(m.name, open).ok_or_else(|| anyhow!("{t}: unknown type {}", m.name))??;
        exports.push((t.clone(), e));
        report.exported.insert(t.clone(), 0);
    }
    let mut imports: BTreeMap<String, (Box<dyn Import>, hdrhistogram::Histogram<u64>)> =
        BTreeMap::new();
    for (t, from) in &split.imports {
        let Some(m) = full.topics[t].msg else {
            report
                .problems
                .push(format!("{t}: no sample type; not imported"));
            continue;
        };
        let open = OpenImport {
            bus: &bus,
            r: &full,
            topic: t,
            from_loop: from,
        };
        let i =
            with_type(m.name, open).ok_or_else(|| anyhow!("{t}: unknown type {}", m.name))??;
        let from_host = full
            .loop_named(from)
            .map_or(hosts::MAIN_HOST, split::host_of)
            .to_string();
        imports.insert(
            key(&z.vehicle, t),
            (
                i,
                hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3)?,
            ),
        );
        report.imported.insert(
            t.clone(),
            ImportStats {
                from_loop: from.clone(),
                host: from_host,
                ..ImportStats::default()
            },
        );
    }
    // Everything under the vehicle's keys comes through the queue: remote inputs, the other
    // bridges' clock pings, and whatever else someone puts there (refused, counted).
    let (tx, rx) = mpsc::sync_channel::<Arrival>(z.queue);
    let dropped = Arc::new(AtomicU64::new(0));
    let _sub = subscribe(&session, &z.vehicle, tx, dropped.clone())?;
    let clock_key = |h: &str, what: &str| key(&z.vehicle, &format!("_clock/{h}/{what}"));
    let ping_pub = session
        .declare_publisher(clock_key(host, "ping"))
        .express(true)
        .wait()
        .map_err(|e| anyhow!("zenoh publisher: {e}"))?;
    let mut clocks: BTreeMap<String, Clock> = BTreeMap::new();
    let closed = crate::recorder::ready()?;
    let mut buf = Vec::with_capacity(1024);
    let mut next_ping = Instant::now();
    let prefix = key(&z.vehicle, "");
    loop {
        let last = closed.load(Ordering::Acquire);
        for (t, e) in exports.iter_mut() {
            let n = e.pump(&mut buf)?;
            *report.exported.get_mut(t).expect("declared") += n;
        }
        if Instant::now() >= next_ping {
            next_ping += PING_PERIOD;
            let _ = ping_pub.put(format!("{host} {}", now_ns())).wait();
        }
        let mut first = true;
        loop {
            let a = match first {
                true => rx.recv_timeout(POLL),
                false => rx.try_recv().map_err(|_| RecvTimeoutError::Timeout),
            };
            first = false;
            let Ok((k, data, at)) = a else { break };
            let topic = k.strip_prefix(&prefix).unwrap_or(&k).to_string();
            if let Some(rest) = topic.strip_prefix("_clock/") {
                clock_message(&session, &z.vehicle, host, rest, &data, at, &mut clocks);
                continue;
            }
            let Some((imp, lat)) = imports.get_mut(&k) else {
                *report
                    .refused
                    .entry("not_a_remote_input".into())
                    .or_default() += 1;
                continue;
            };
            let st = report.imported.get_mut(&topic).expect("declared");
            let offset = clocks.get(&st.host).and_then(Clock::best).map(|b| b.0);
            match imp.deliver(&data, offset, now_ns()) {
                Ok(l) => {
                    st.delivered += 1;
                    match l {
                        Some(l) => lat.saturating_record(l.max(1)),
                        None => st.before_clock += 1,
                    }
                }
                Err(why) => *report.refused.entry(why.into()).or_default() += 1,
            }
        }
        if last {
            break;
        }
    }
    report.dropped = dropped.load(Ordering::Relaxed);
    for (k, (_, lat)) in &imports {
        let t = k.strip_prefix(&prefix).unwrap_or(k);
        if let (Some(st), false) = (report.imported.get_mut(t), lat.is_empty()) {
            let us = |q: f64| lat.value_at_quantile(q) as f64 / 1e3;
            st.latency_us = Some([us(0.5), us(0.99), lat.max() as f64 / 1e3]);
        }
    }
    for (h, c) in &clocks {
        if let Some((offset_ns, rtt_ns)) = c.best() {
            report.clocks.insert(
                h.clone(),
                ClockEstimate {
                    offset_ns,
                    rtt_ns,
                    samples: c.samples,
                },
            );
        }
    }
    report.cpu_s = crate::recorder::cpu_seconds();
    std::fs::write(
        run.join(flightloop_runtime::run_dir::ZENOH),
        serde_json::to_string_pretty(&report)?,
    )?;
    let _ = session.close().wait();
    Ok(())
}

/// The subscription to everything under the vehicle's keys: its callback queues (never
/// blocks Zenoh; a full queue drops and counts).
fn subscribe(
    session: &zenoh::Session,
    vehicle: &str,
    tx: SyncSender<Arrival>,
    dropped: Arc<AtomicU64>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    session
        .declare_subscriber(key(vehicle, "**"))
        // Not this session's own puts (its exports and pings).
        .allowed_origin(zenoh::sample::Locality::Remote)
        .callback(move |s| {
            let a = (
                s.key_expr().as_str().to_string(),
                s.payload().to_bytes().into_owned(),
                now_ns(),
            );
            if let Err(TrySendError::Full(_)) = tx.try_send(a) {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh subscriber: {e}"))
}

/// A clock message under `_clock/<host>/<ping|pong>`: a ping from another host is answered
/// with this host's time; a pong to this host is a round trip.
fn clock_message(
    session: &zenoh::Session,
    vehicle: &str,
    me: &str,
    rest: &str,
    data: &[u8],
    at: u64,
    clocks: &mut BTreeMap<String, Clock>,
) {
    let text = String::from_utf8_lossy(data);
    let f: Vec<&str> = text.split_whitespace().collect();
    match rest.rsplit_once('/') {
        // "<from> <t1>": answer "<me> <t1> <t2>" on <from>'s pong key.
        Some((from, "ping")) if from != me && f.len() == 2 => {
            let _ = session
                .put(
                    key(vehicle, &format!("_clock/{from}/pong")),
                    format!("{me} {} {at}", f[1]),
                )
                .wait();
        }
        // "<peer> <t1> <t2>" for me: offset = t2 - (t1 + t4) / 2, delay = t4 - t1.
        Some((to, "pong")) if to == me && f.len() == 3 => {
            let (Ok(t1), Ok(t2)) = (f[1].parse::<u64>(), f[2].parse::<u64>()) else {
                return;
            };
            let delay = at.saturating_sub(t1);
            let offset = t2 as i64 - (t1 / 2 + at / 2) as i64;
            clocks
                .entry(f[0].to_string())
                .or_default()
                .add(offset, delay);
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_estimate_is_the_round_trip_with_the_least_delay() {
        let mut c = Clock::default();
        c.add(500, 2_000);
        c.add(-40, 300);
        c.add(900, 5_000);
        assert_eq!(c.best(), Some((-40, 300)));
        for _ in 0..CLOCK_WINDOW {
            c.add(10, 1_000);
        }
        // The old best has left the window.
        assert_eq!(c.best(), Some((10, 1_000)));
        assert_eq!(c.samples, 3 + CLOCK_WINDOW as u64);
    }
}
