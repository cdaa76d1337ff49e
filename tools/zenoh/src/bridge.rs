//! `flightloop zenoh-bridge --run DIR --host H`: one host's topics to and from the others
//! over Zenoh (started by the supervisor of `flightloop run --host H` before its loops,
//! closed through its standard input after them; it writes `zenoh.json`).
//!
//! - Every topic this host publishes and another host reads (or `[zenoh] export` names) is
//!   read from iceoryx2 as it comes and put on Zenoh under `flightloop/<vehicle>/<topic>`
//!   (`flightloop/<v>/<rest>` for a topic `<v>/<rest>` of another vehicle of
//!   `[zenoh] vehicles`): the sample's fixed layout as is, with the CDR encapsulation the
//!   MCAP recording uses (the same ros2msg schema decodes both).
//! - Faults on the link (`side = "bridge"`, `kind = "partition"`) act in the bridge that
//!   brings a topic in, between Zenoh and iceoryx2, with the ports' fault engine and ledger.
//! - Every topic this host reads and another publishes is a remote input. The subscription's
//!   callback only queues what arrives (bounded by `queue`; a full queue drops and counts);
//!   the bridge's loop checks each sample (its size, its checksum, that its source is the
//!   loop that publishes the topic, that its sequence moves on) and publishes it on iceoryx2
//!   with its header (seq, source, instance, origin) as it came. Its stamps are moved onto
//!   this host's clock by the estimated offset, so a consumer's input age and the plant's
//!   end-to-end latency are measured across hosts. Anything else put under the vehicle's
//!   keys is refused and counted, by reason.
//! - The bridges estimate each other's clock (CLOCK_MONOTONIC) as NTP does: a ping every
//!   200 ms, stamped where it leaves and where it comes; the pong says when the ping came
//!   and when the pong left, so the time the answer waited is out of both the offset and
//!   the delay (RFC 5905's four timestamps); the offset of the round trip with the least
//!   delay, within half that delay.
//!
//! It is not a real-time process: SCHED_OTHER, never in a hard loop's way. In real time it
//! does not poll iceoryx2 on a fixed period: each exported topic comes from a loop of known
//! period whose samples arrive at a steady phase of it, so the bridge sleeps until the next
//! sample of any export should be there (`flightloop_runtime::wake`, `WAKE_MARGIN_NS` after
//! its expected arrival), or until something comes from Zenoh, whichever is first; at most
//! `IDLE` (`POLL` while a fault on the link holds samples to release). In lockstep it sleeps
//! on its bell. Its publications are reliable with blocking congestion control: a slow link
//! blocks the bridge, never a loop, and loses nothing.

use anyhow::{anyhow, bail, Context, Result};
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::{ClockEstimate, ImportStats, ZenohConfig, ZenohReport};
use flightloop_runtime::bus::{Bus, BusError, Receiver};
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::config::Resolved;
use flightloop_runtime::fault::{FaultConfig, FaultKind, Side, TopicFaults};
use flightloop_runtime::hosts;
use flightloop_runtime::msg::{self, Message};
use flightloop_runtime::port::Publisher;
use flightloop_runtime::split::{self, Split};
use flightloop_runtime::supervisor;
use zenoh::Wait;

use flightloop_runtime::cdr::{cdr, from_cdr};

mod lockstep;

/// How often the bridge looks for work while a fault on a link holds samples (their release
/// times are the fault's, not a producer's).
const POLL: Duration = Duration::from_micros(500);
/// The longest it sleeps otherwise, waiting for an export's next sample or Zenoh.
const IDLE: Duration = Duration::from_millis(10);

/// The bridge's sleep: until the first export's next sample is due (`first_due(cap)`, each
/// export's wait computed under the cap [ns]; None without exports), at most `IDLE`, and at
/// most `POLL` while a fault on a link is `holding` samples whose release times are the
/// fault's.
fn sleep_within(holding: bool, first_due: impl FnOnce(u64) -> Option<u64>) -> Duration {
    let cap = if holding { POLL } else { IDLE }.as_nanos() as u64;
    Duration::from_nanos(first_due(cap).unwrap_or(cap).min(cap))
}
/// It looks for an export's sample this long after its expected arrival [ns]: the spread of
/// a loop's stamps around their phase (tens of microseconds here) and the bridge's own
/// wake-up lateness (its timer slack is 1 us), kept small: what it adds is the bridge's
/// latency over Zenoh's own.
const WAKE_MARGIN_NS: u64 = 20_000;
/// How soon it looks again when that sample is not there yet [ns].
const WAKE_RETRY_NS: u64 = 20_000;
/// How often it pings the other hosts' bridges.
const PING_PERIOD: Duration = Duration::from_millis(50);
/// Round trips an estimate is chosen from (the last ones, 6.4 s of them).
const CLOCK_WINDOW: usize = 128;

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

    /// The sequence number of the last sample put (0 before the first).
    fn last_seq(&self) -> u64;

    /// How long to sleep at `now` for this topic's next sample, at most `cap` [ns].
    fn wait_ns(&self, now: u64, cap: u64) -> u64;

    /// Puts again the kept samples after sequence number `after` (lockstep's repair of a
    /// link that closed and opened again); how many.
    fn resend(&mut self, after: u64) -> Result<u64>;
}

/// How many of the last samples put an export keeps for a repair in lockstep: the master
/// waits for the acknowledgements, so what is in flight is at most the samples of one
/// period of the slowest remote follower (20 states at 1 kHz for a 50 Hz loop).
const KEPT: usize = 1024;

struct Exp<T: Message> {
    rx: Receiver<T>,
    zpub: zenoh::pubsub::Publisher<'static>,
    last_seq: u64,
    /// (seq, CDR) of the last `keep` samples put.
    kept: VecDeque<(u64, Vec<u8>)>,
    keep: usize,
    /// When its samples arrive, and the stamp of the last one put.
    arrivals: flightloop_runtime::wake::Arrivals,
    last_stamp: u64,
}

impl<T: Message> Export for Exp<T> {
    fn last_seq(&self) -> u64 {
        self.last_seq
    }

    fn wait_ns(&self, now: u64, cap: u64) -> u64 {
        let last = (self.last_stamp > 0).then_some(self.last_stamp);
        self.arrivals.wait_after_ns(last, now, cap)
    }

    fn pump(&mut self, buf: &mut Vec<u8>) -> Result<u64> {
        let mut n = 0;
        while let Some(s) = self.rx.receive().map_err(BusError::from)? {
            self.last_seq = s.header().seq;
            self.last_stamp = s.header().stamp_ns;
            self.arrivals.observe(self.last_stamp);
            cdr(&s, buf);
            self.zpub
                .put(buf.clone())
                .wait()
                .map_err(|e| anyhow!("zenoh put: {e}"))?;
            if self.keep > 0 {
                if self.kept.len() == self.keep {
                    self.kept.pop_front();
                }
                self.kept.push_back((self.last_seq, buf.clone()));
            }
            n += 1;
        }
        Ok(n)
    }

    fn resend(&mut self, after: u64) -> Result<u64> {
        let mut n = 0;
        for (_, b) in self.kept.iter().filter(|(q, _)| *q > after) {
            self.zpub
                .put(b.clone())
                .wait()
                .map_err(|e| anyhow!("zenoh put: {e}"))?;
            n += 1;
        }
        Ok(n)
    }
}

/// What the bridge does with a sample type: its entry in the registry.
pub struct Entry {
    export: fn(OpenExport<'_>) -> Result<Box<dyn Export>>,
    import: fn(OpenImport<'_>) -> Result<Box<dyn Import>>,
}

impl Entry {
    pub fn of<T: Message>() -> Self {
        Self {
            export: |v| v.call::<T>(),
            import: |v| v.call::<T>(),
        }
    }
}

struct OpenExport<'a> {
    bus: &'a Bus,
    session: &'a zenoh::Session,
    r: &'a Resolved,
    topic: &'a str,
    /// Its Zenoh key.
    key: String,
}

impl OpenExport<'_> {
    fn call<T: Message>(self) -> Result<Box<dyn Export>> {
        let qos = self.r.topics[self.topic].qos;
        let rx = self
            .bus
            .recording_receiver::<T>(self.topic, qos)
            .map_err(BusError::from)
            .with_context(|| format!("cannot subscribe to {}", self.topic))?;
        let zpub = self
            .session
            .declare_publisher(self.key)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| anyhow!("zenoh publisher for {}: {e}", self.topic))?;
        Ok(Box::new(Exp {
            rx,
            zpub,
            last_seq: 0,
            kept: VecDeque::new(),
            keep: if self.r.set.run.lockstep { KEPT } else { 0 },
            arrivals: flightloop_runtime::wake::Arrivals::new(
                self.r.topics[self.topic].producer_period_ns,
                WAKE_MARGIN_NS,
                WAKE_RETRY_NS,
            ),
            last_stamp: 0,
        }))
    }
}

/// One remote input.
trait Import {
    /// Checks the sample in `data` and publishes it here with its stamps moved by
    /// `offset_ns` (the producer's host clock minus this one's), through the faults on the
    /// link if any; its transport latency [ns] when the offset is known, or the reason it
    /// is refused.
    fn deliver(
        &mut self,
        data: &[u8],
        offset_ns: Option<i64>,
        now: u64,
    ) -> Result<Option<u64>, &'static str>;

    /// Installs the faults on the link that bring this topic here (`side = "bridge"` ones
    /// and partitions), their windows from `base_ns`, their ledger in file `ledger`.
    fn install_faults(&mut self, link: &LinkFaults, ledger: &Path) -> Result<()>;

    /// Publishes the samples a delay on the link held that are due at `now`.
    fn release_due(&mut self, now: u64) -> Result<()>;

    /// Whether a fault on the link may hold samples to release later.
    fn holds(&self) -> bool;

    /// The highest sequence number that came (delivered or refused; 0 before the first).
    fn seen(&self) -> u64;
}

/// What the bridge needs to compile the faults on one link.
struct LinkFaults<'a> {
    faults: &'a [FaultConfig],
    topic: &'a str,
    /// The producer's host and this one.
    from: &'a str,
    here: &'a str,
    /// This host's run time zero (the ledger's), and the reference host's on this host's
    /// clock (the windows').
    base_ns: u64,
    window_base_ns: u64,
    rate_hz: f64,
    run_s: f64,
}

struct Imp<T: Message> {
    tx: Publisher<T>,
    source: u32,
    /// (instance, seq) of the last sample delivered.
    last: Option<(u32, u64)>,
    /// The highest sequence number that came.
    seen: u64,
    faults: Option<TopicFaults<T>>,
}

impl<T: Message> Imp<T> {
    fn send(&mut self, s: T, now: u64) -> Result<(), BusError> {
        let tx = &mut self.tx;
        match &mut self.faults {
            Some(f) if !f.idle(now) => f.process(s, now, &mut |x| tx.send_raw(x)),
            Some(f) => {
                f.pass(&s);
                tx.send_raw(s)
            }
            None => tx.send_raw(s),
        }
    }
}

impl<T: Message> Import for Imp<T> {
    fn seen(&self) -> u64 {
        self.seen
    }

    fn install_faults(&mut self, l: &LinkFaults, ledger: &Path) -> Result<()> {
        let side = Side::Bridge {
            from: l.from,
            here: l.here,
        };
        let f = TopicFaults::<T>::new(
            l.topic,
            l.faults,
            side,
            0,
            l.window_base_ns,
            l.rate_hz,
            l.run_s,
        )
        .map_err(|e| anyhow!(e))?;
        if let Some(mut f) = f {
            f.persist(ledger, l.base_ns)
                .with_context(|| format!("ledger file {}", ledger.display()))?;
            self.faults = Some(f);
        }
        Ok(())
    }

    fn holds(&self) -> bool {
        self.faults.as_ref().is_some_and(|f| f.holds())
    }

    fn release_due(&mut self, now: u64) -> Result<()> {
        let tx = &mut self.tx;
        if let Some(f) = self.faults.as_mut().filter(|f| f.holds()) {
            f.release_due(now, &mut |x| tx.send_raw(x))?;
        }
        Ok(())
    }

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
        self.seen = self.seen.max(h.seq);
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
        self.send(s, now).map_err(|_| "iceoryx2_send_failed")?;
        Ok(latency)
    }
}

struct OpenImport<'a> {
    bus: &'a Bus,
    r: &'a Resolved,
    topic: &'a str,
    from_loop: &'a str,
}

impl OpenImport<'_> {
    fn call<T: Message>(self) -> Result<Box<dyn Import>> {
        let qos = self.r.topics[self.topic].qos;
        let tx = self
            .bus
            .publisher::<T>(self.topic, qos)
            .with_context(|| format!("cannot publish {}", self.topic))?;
        Ok(Box::new(Imp {
            tx,
            source: msg::source_id(self.from_loop),
            last: None,
            seen: 0,
            faults: None,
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

    /// The offset of the round trip with the least delay that another round trip agrees
    /// with, and that delay. A round trip of delay d bounds the true offset to within d/2 of
    /// its own, so two honest ones always overlap: one sample alone (a forged answer among
    /// them) never sets the estimate.
    fn best(&self) -> Option<(i64, u64)> {
        let agrees = |a: &(i64, u64), b: &(i64, u64)| {
            (a.0 as i128 - b.0 as i128).unsigned_abs() <= (a.1 as u128 + b.1 as u128) / 2
        };
        let mut by_delay: Vec<(usize, &(i64, u64))> = self.trips.iter().enumerate().collect();
        by_delay.sort_by_key(|(_, t)| t.1);
        by_delay
            .into_iter()
            .find(|(i, t)| {
                self.trips
                    .iter()
                    .enumerate()
                    .any(|(j, u)| j != *i && agrees(t, u))
            })
            .map(|(_, t)| *t)
    }
}

/// The Zenoh configuration of host `host`'s bridge: a peer that listens and connects where
/// `[zenoh.hosts.<host>]` says; with `[zenoh.tls]`, over QUIC or TLS with mutual
/// certificates and Zenoh's access control (see `access_control`) for this host's remote
/// inputs and the lockstep master's host.
fn session_config(full: &Resolved, z: &ZenohConfig, host: &str) -> Result<zenoh::Config> {
    let e = z.hosts.get(host).cloned().unwrap_or_default();
    let mut c = peer_config(&e.listen, &e.connect)?;
    let Some(tls) = &z.tls else {
        return Ok(c);
    };
    let (cert, key) = (e.cert.unwrap_or_default(), e.key.unwrap_or_default());
    with_tls(&mut c, &tls.ca, &cert, &key)?;
    let inputs = remote_inputs(full, host);
    set_json(
        &mut c,
        "access_control",
        access_control(z, host, &inputs, master_host(full)),
    )?;
    // The session's own admin space, where Zenoh counts what its access control denied
    // (`access_control_denials`); the access control denies the other sessions' queries.
    set_json(&mut c, "adminspace/enabled", true.into())?;
    Ok(c)
}

/// This host's remote inputs: (topic, the host of the loop that publishes it).
fn remote_inputs(full: &Resolved, host: &str) -> Vec<(String, String)> {
    Split::of(full, host, &[])
        .imports
        .iter()
        .map(|(t, from)| {
            let h = full
                .loop_named(from)
                .map_or(hosts::MAIN_HOST, split::host_of);
            (t.clone(), h.to_string())
        })
        .collect()
}

/// The host of the lockstep master (the plant's by default): the reference of the hosts'
/// clocks and link-fault windows, and the only host whose lockstep ticks are admitted.
fn master_host(full: &Resolved) -> &str {
    full.loop_named(full.lockstep_master())
        .map_or(hosts::MAIN_HOST, split::host_of)
}

/// What Zenoh's access control denied on the way in, by the sender's certificate common
/// name: from the session's own admin space, where Zenoh's `stats` feature counts every
/// message an interceptor drops, labelled by the reason and the message's kind (OpenMetrics
/// text at `@/<zid>/peer/metrics`, with the sessions that closed).
fn access_control_denials(session: &zenoh::Session) -> Result<Denials> {
    let selector = format!(
        "@/{}/peer/metrics?compression=false;descriptors=false;disconnected=true;per_key=false;per_link=false",
        session.zid()
    );
    let replies = session
        .get(&selector)
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(|e| anyhow!("{selector}: {e}"))?;
    let mut text = String::new();
    while let Ok(r) = replies.recv() {
        let sample = r
            .result()
            .map_err(|e| anyhow!("{selector}: {:?}", e.payload().try_to_string()))?;
        text += &sample.payload().try_to_string()?;
    }
    if text.is_empty() {
        bail!("{selector}: no reply");
    }
    Ok(denials_in(&text))
}

/// Messages the access control denied, by sender: `writes` (puts and deletes) by the
/// sender's name, and every other kind (declarations, interests, queries, replies) by
/// "<sender> <kind>". The two are apart because only a write is a sample: the other kinds
/// are Zenoh's own traffic, which comes or not with the order in which two sessions open
/// and close (a peer's query of its own metrics at the end was once denied here).
#[derive(Debug, Default, PartialEq)]
struct Denials {
    writes: BTreeMap<String, u64>,
    other: BTreeMap<String, u64>,
}

/// The ingress drops for `reason="access-control"` in Zenoh's OpenMetrics text (the count
/// of the per-transport histogram of their payloads), summed by the sender's `remote_cn`
/// (its `remote_zid` when it has none) over open and closed sessions, writes apart.
fn denials_in(metrics: &str) -> Denials {
    let mut d = Denials::default();
    for line in metrics.lines() {
        let Some((name, rest)) = line.split_once('{') else {
            continue;
        };
        let Some((labels, value)) = rest.rsplit_once('}') else {
            continue;
        };
        if name != "zenoh_rx_network_message_dropped_payload_per_transport_bytes_count" {
            continue;
        }
        let label = |k: &str| {
            labels
                .split(',')
                .find_map(|l| l.strip_prefix(&format!("{k}=\"")))
                .map(|v| v.trim_end_matches('"').to_string())
        };
        if label("reason").as_deref() != Some("access-control") {
            continue;
        }
        let Ok(n) = value.trim().parse::<u64>() else {
            continue;
        };
        let who = label("remote_cn")
            .filter(|cn| !cn.is_empty())
            .or_else(|| label("remote_zid"))
            .unwrap_or_else(|| "?".into());
        match label("message").unwrap_or_default().as_str() {
            "put" | "delete" => *d.writes.entry(who).or_default() += n,
            kind => *d.other.entry(format!("{who} {kind}")).or_default() += n,
        }
    }
    d.writes.retain(|_, n| *n > 0);
    d.other.retain(|_, n| *n > 0);
    d
}

fn set_json(c: &mut zenoh::Config, k: &str, v: serde_json::Value) -> Result<()> {
    c.insert_json5(k, &v.to_string())
        .map_err(|err| anyhow!("zenoh config {k} = {v}: {err}"))
}

/// QUIC or TLS with mutual certificates, and no other link: the CA `ca`, this side's
/// certificate `cert` and key `key` (PEM files).
pub(crate) fn with_tls(c: &mut zenoh::Config, ca: &str, cert: &str, key: &str) -> Result<()> {
    let link = "transport/link/tls";
    set_json(c, &format!("{link}/root_ca_certificate"), ca.into())?;
    for side in ["listen", "connect"] {
        set_json(c, &format!("{link}/{side}_certificate"), cert.into())?;
        set_json(c, &format!("{link}/{side}_private_key"), key.into())?;
    }
    set_json(c, &format!("{link}/enable_mtls"), true.into())?;
    // Hosts are named by their certificates' common names, not by their addresses.
    set_json(c, &format!("{link}/verify_name_on_connect"), false.into())?;
    // No other link, in or out: without this a bridge also connected over plain TCP to the
    // sessions Zenoh's gossip told it of (their default listener), where no certificate
    // names anyone.
    set_json(
        c,
        "transport/link/protocols",
        serde_json::json!(["quic", "tls"]),
    )
}

/// The Zenoh configuration of monitor `who` of `[zenoh.tls.monitors]` connecting to
/// `endpoint`: a peer over TLS with the monitor's certificate.
pub fn monitor_config(z: &ZenohConfig, who: &str, endpoint: &str) -> Result<zenoh::Config> {
    let tls = z
        .tls
        .as_ref()
        .context("--as needs the config's [zenoh.tls] table (the CA and the monitors)")?;
    let m = tls.monitors.get(who).with_context(|| {
        format!(
            "--as {who}: no [zenoh.tls.monitors.{who}] (its certificate and key); the config's monitors: {}",
            tls.monitors.keys().cloned().collect::<Vec<_>>().join(", ")
        )
    })?;
    let mut c = peer_config(&[], &[endpoint.to_string()])?;
    with_tls(&mut c, &tls.ca, &m.cert, &m.key)?;
    Ok(c)
}

/// Zenoh's access control for host `here`'s bridge, by the other hosts' certificate common
/// names, everything else denied:
/// - a host may put only on the keys of this host's remote inputs that it publishes, and
///   on its own keys of the bridges' protocols: its clock pings and epoch, its lockstep
///   readiness, and the pongs, acknowledgements and repair requests every host puts; the
///   lockstep ticks only from `ticks_from`, the lockstep master's host;
/// - every host may declare subscriptions under `flightloop/**` here (to get what this host
///   exports), and this host may put and declare subscriptions to them.
///
/// A session without a certificate of the CA does not connect (mutual TLS); one whose
/// certificate names no host of the set is denied every message.
pub fn access_control(
    z: &ZenohConfig,
    here: &str,
    inputs: &[(String, String)],
    ticks_from: &str,
) -> serde_json::Value {
    use serde_json::json;
    let others: Vec<&String> = z.hosts.keys().filter(|h| *h != here).collect();
    let mut rules = vec![
        json!({"id": "subscribe", "messages": ["declare_subscriber"], "flows": ["ingress", "egress"], "permission": "allow", "key_exprs": ["flightloop/**"]}),
        json!({"id": "out", "messages": ["put"], "flows": ["egress"], "permission": "allow", "key_exprs": ["flightloop/**"]}),
    ];
    let mut policies = vec![json!({"rules": ["subscribe", "out"], "subjects": others})];
    // Monitors read what the hosts export, and write nothing.
    let monitors: Vec<&String> = z.tls.iter().flat_map(|t| t.monitors.keys()).collect();
    if !monitors.is_empty() {
        policies.push(json!({"rules": ["subscribe", "out"], "subjects": monitors}));
    }
    for h in &others {
        let mut keys: Vec<String> = [
            format!("_clock/{h}/*"),
            "_clock/*/pong".into(),
            format!("_lockstep/ready/{h}"),
            "_lockstep/ack".into(),
            "_lockstep/repair".into(),
        ]
        .iter()
        .map(|k| key(&z.vehicle, k))
        .collect();
        if *h == ticks_from {
            keys.push(key(&z.vehicle, "_lockstep/tick/*"));
        }
        keys.extend(
            inputs
                .iter()
                .filter(|(_, from)| from == *h)
                .map(|(t, _)| z.key_of(t)),
        );
        let id = format!("from-{h}");
        rules.push(json!({"id": id, "messages": ["put"], "flows": ["ingress"], "permission": "allow", "key_exprs": keys}));
        policies.push(json!({"rules": [id], "subjects": [h]}));
    }
    let subjects: Vec<serde_json::Value> = others
        .iter()
        .chain(&monitors)
        .map(|h| json!({"id": h, "cert_common_names": [h]}))
        .collect();
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// A Zenoh peer that listens on `listen` and connects to `connect`, with multicast scouting
/// off (peers are named, not found).
pub fn peer_config(listen: &[String], connect: &[String]) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "listen/endpoints", serde_json::to_string(listen)?)?;
    set(&mut c, "connect/endpoints", serde_json::to_string(connect)?)?;
    Ok(c)
}

/// Zenoh's own log on the bridge's standard error when RUST_LOG asks for it (for example
/// RUST_LOG=zenoh_transport=debug): links opened and closed, congestion. Not on its standard
/// output, which is the supervisor's pipe.
fn zenoh_log_on_stderr() {
    if let Ok(filter) = tracing_subscriber::EnvFilter::try_from_default_env() {
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .init();
    }
}

/// `flightloop zenoh-bridge --run DIR --host H`.
pub fn bridge(run: &Path, host: &str) -> Result<()> {
    // SAFETY: setting a signal disposition.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
    }
    zenoh_log_on_stderr();
    let full = flightloop_runtime::registry::run_config(run)?;
    let z = crate::config::of(&full.set)
        .map_err(anyhow::Error::msg)?
        .context("the run's config has no [zenoh] table")?;
    let bus = Bus::new(&supervisor::run_id_of(run), "zenoh")?;
    let session = zenoh::open(session_config(&full, &z, host)?)
        .wait()
        .map_err(|e| anyhow!("cannot open the Zenoh session: {e}"))?;
    // The bridge's own sleeps end on time, not up to 50 us late: its wake-up is part of a
    // sample's latency. Set after the session opened, so that Zenoh's own threads keep the
    // default; refused only by a kernel without it, and the bridge works either way.
    let _ = flightloop_runtime::rt::timer_slack_1ns();
    let mut b = Bridge::open(run, host, &full, &z, &bus, &session)?;
    let mut link = lockstep::Link::open(&bus, &full, host, &z.vehicle, run)?;
    // Everything under the vehicle's keys comes through the queue: remote inputs, the other
    // bridges' clock pings, and whatever else someone puts there (refused, counted). In
    // lockstep an arrival rings the bridge's bell, which it sleeps on.
    let dropped = Arc::new(AtomicU64::new(0));
    let bell = link.as_ref().map(lockstep::Link::bells);
    let (rx, _subs) = subscribe_all(&session, &z, &dropped, bell)?;
    let ping_pub = ping_publisher(&session, &z.vehicle, host)?;
    let closed = flightloop_runtime::supervisor::child::ready()?;
    let mut buf = Vec::with_capacity(1024);
    let mut next_ping = Instant::now();
    loop {
        let last = closed.load(Ordering::Acquire);
        let seen = link.as_ref().map(lockstep::Link::seq);
        // The protocol's controls first, then the samples published before them, then the
        // controls with the sequence numbers they follow.
        let outgoing = match &mut link {
            Some(l) => l.take_outgoing()?,
            None => vec![],
        };
        let mut busy = !outgoing.is_empty();
        b.pump_exports(&mut buf)?;
        if let Some(l) = &link {
            l.put(&session, &outgoing, &b.exported_seqs())?;
        }
        if Instant::now() >= next_ping {
            next_ping += PING_PERIOD;
            b.every_ping(&ping_pub)?;
        }
        if let Some(l) = &mut link {
            l.barrier(&session);
        }
        busy |= drain(&rx, &mut b, link.as_mut());
        if let Some(l) = &mut link {
            for (k, after) in l.take_repairs() {
                l.stats.samples_resent += b.resend(&k, after)?;
            }
            busy |= l.release(&session, &|k| b.seen(k))?;
        }
        b.release_due(now_ns())?;
        if last {
            break;
        }
        if let (Some(l), Some(seen), false) = (&link, seen, busy) {
            l.wait(seen, Duration::from_millis(20));
        }
    }
    b.release_due(u64::MAX)?;
    let mut report = b.finish(dropped.load(Ordering::Relaxed));
    if let Some(l) = link {
        l.finish(&mut report);
    }
    std::fs::write(
        run.join(crate::config::SUMMARY),
        serde_json::to_string_pretty(&report)?,
    )?;
    let _ = session.close().wait();
    Ok(())
}

/// The publisher of `host`'s clock pings.
fn ping_publisher(
    session: &zenoh::Session,
    vehicle: &str,
    host: &str,
) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key(vehicle, &format!("_clock/{host}/ping")))
        .express(true)
        .wait()
        .map_err(|e| anyhow!("zenoh publisher: {e}"))
}

/// The subscriptions of every vehicle's keys, feeding one queue of `depth` arrivals (what
/// does not fit is counted in `dropped`); in lockstep an arrival rings `bell`.
fn subscribe_all(
    session: &zenoh::Session,
    z: &ZenohConfig,
    dropped: &Arc<AtomicU64>,
    bell: Option<(Arc<flightloop_runtime::lockstep::bells::Bells>, usize)>,
) -> Result<(mpsc::Receiver<Arrival>, Vec<zenoh::pubsub::Subscriber<()>>)> {
    let (tx, rx) = mpsc::sync_channel::<Arrival>(z.queue);
    let subs = z
        .all_vehicles()
        .into_iter()
        .map(|v| subscribe(session, v, tx.clone(), dropped.clone(), bell.clone()))
        .collect::<Result<Vec<_>>>()?;
    Ok((rx, subs))
}

/// Hands what came from Zenoh to the lockstep link or the bridge: in real time waiting for
/// the first until an export's next sample is due (`Bridge::wait`; in lockstep the bridge
/// sleeps on its bell instead). True when something came.
fn drain(
    rx: &mpsc::Receiver<Arrival>,
    b: &mut Bridge,
    mut link: Option<&mut lockstep::Link>,
) -> bool {
    let prefix = key(&b.vehicle, "");
    let mut first = link.is_none();
    let wait = if first { b.wait() } else { Duration::ZERO };
    let mut any = false;
    loop {
        let a = match first {
            true => rx.recv_timeout(wait),
            false => rx.try_recv().map_err(|_| RecvTimeoutError::Timeout),
        };
        first = false;
        let Ok((k, data, at)) = a else { return any };
        any = true;
        let rest = k.strip_prefix(&prefix).unwrap_or(&k);
        if !link.as_mut().is_some_and(|l| l.arrive(rest, &data)) {
            b.arrive(&k, &data, at);
        }
    }
}

/// A remote input of the bridge: its port, its latency histogram, the host it comes from.
struct Input {
    imp: Box<dyn Import>,
    latency: hdrhistogram::Histogram<u64>,
    topic: String,
    from_host: String,
}

/// A partition of the run: (host cut off, window [ns, this host's clock]).
type Cut = (String, u64, u64);

/// One host's bridge while it runs.
struct Bridge<'a> {
    run: &'a Path,
    host: &'a str,
    full: &'a Resolved,
    session: &'a zenoh::Session,
    vehicle: String,
    /// (topic, Zenoh key, export).
    exports: Vec<(String, String, Box<dyn Export>)>,
    /// By key.
    imports: BTreeMap<String, Input>,
    clocks: BTreeMap<String, Clock>,
    report: ZenohReport,
    /// The run's `[zenoh]`, read.
    cfg: ZenohConfig,
    /// The faults on the links are installed once the run's time base is known (the
    /// supervisor writes it after the bridge is up).
    armed: bool,
    cuts: Vec<Cut>,
    /// The host whose run time the faults' windows are (the lockstep master's, the
    /// plant's), and its epoch [ns, its clock] once its bridge said it.
    reference: String,
    reference_epoch: Option<u64>,
    /// The stamps of this bridge's last pings: a pong is a round trip only for one of them.
    pings: std::collections::VecDeque<u64>,
}

/// Pings a pong may answer (the last 3.2 s of them at `PING_PERIOD`).
const PINGS_KEPT: usize = 64;
/// The longest round trip a pong may take [ns].
const MAX_RTT_NS: u64 = 1_000_000_000;

impl<'a> Bridge<'a> {
    /// Opens the exports and imports of `host`'s split of the run.
    fn open(
        run: &'a Path,
        host: &'a str,
        full: &'a Resolved,
        z: &ZenohConfig,
        bus: &Bus,
        session: &'a zenoh::Session,
    ) -> Result<Bridge<'a>> {
        let split = crate::config::split_of(full, z, host);
        let mut b = Bridge {
            run,
            host,
            full,
            cfg: z.clone(),
            session,
            vehicle: z.vehicle.clone(),
            exports: vec![],
            imports: BTreeMap::new(),
            clocks: BTreeMap::new(),
            report: ZenohReport {
                host: host.to_string(),
                zid: session.zid().to_string(),
                ..ZenohReport::default()
            },
            armed: false,
            cuts: vec![],
            reference: master_host(full).to_string(),
            reference_epoch: None,
            pings: std::collections::VecDeque::with_capacity(PINGS_KEPT),
        };
        b.report
            .problems
            .extend(crate::config::tls_link_warning(z, host));
        for t in &split.exports {
            b.add_export(bus, z, t)?;
        }
        for (t, from) in &split.imports {
            b.add_import(bus, z, t, from)?;
        }
        Ok(b)
    }

    /// Exports topic `t` of this host's split (a topic without a sample type is named in
    /// the report's problems, not exported).
    fn add_export(&mut self, bus: &Bus, z: &ZenohConfig, t: &String) -> Result<()> {
        let Some(m) = self.full.topics[t].msg else {
            self.report
                .problems
                .push(format!("{t}: no sample type; not exported"));
            return Ok(());
        };
        let open = OpenExport {
            bus,
            session: self.session,
            r: self.full,
            topic: t,
            key: z.key_of(t),
        };
        let entry = flightloop_runtime::registry::entry::<Entry>(m.name)
            .ok_or_else(|| anyhow!("{t}: unknown type {}", m.name))?;
        let e = (entry.export)(open)?;
        self.exports.push((t.clone(), z.key_of(t), e));
        self.report.exported.insert(t.clone(), 0);
        Ok(())
    }

    /// Imports topic `t`, published by loop `from` on another host.
    fn add_import(&mut self, bus: &Bus, z: &ZenohConfig, t: &String, from: &String) -> Result<()> {
        let Some(m) = self.full.topics[t].msg else {
            self.report
                .problems
                .push(format!("{t}: no sample type; not imported"));
            return Ok(());
        };
        let open = OpenImport {
            bus,
            r: self.full,
            topic: t,
            from_loop: from,
        };
        let entry = flightloop_runtime::registry::entry::<Entry>(m.name)
            .ok_or_else(|| anyhow!("{t}: unknown type {}", m.name))?;
        let imp = (entry.import)(open)?;
        let from_host = self
            .full
            .loop_named(from)
            .map_or(hosts::MAIN_HOST, split::host_of)
            .to_string();
        self.imports.insert(
            z.key_of(t),
            Input {
                imp,
                latency: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3)?,
                topic: t.clone(),
                from_host: from_host.clone(),
            },
        );
        self.report.imported.insert(
            t.clone(),
            ImportStats {
                from_loop: from.clone(),
                host: from_host,
                ..ImportStats::default()
            },
        );
        Ok(())
    }

    /// What the bridge does every `PING_PERIOD`: arms the links' faults once the time base
    /// is known, tells its epoch, and pings the other hosts' bridges for their clocks.
    fn every_ping(&mut self, ping_pub: &zenoh::pubsub::Publisher<'_>) -> Result<()> {
        self.arm_faults()?;
        self.tell_epoch();
        let t1 = now_ns();
        self.sent_ping(t1);
        let _ = ping_pub.put(format!("{} {t1}", self.host)).wait();
        Ok(())
    }

    /// How long the bridge may sleep: until the next sample of an export should be there,
    /// at most `IDLE`, or `POLL` while a fault on a link holds samples.
    fn wait(&self) -> Duration {
        let holding = self.imports.values().any(|i| i.imp.holds());
        let now = now_ns();
        sleep_within(holding, |cap| {
            self.exports
                .iter()
                .map(|(_, _, e)| e.wait_ns(now, cap))
                .min()
        })
    }

    /// Puts every new sample of the exports on Zenoh.
    fn pump_exports(&mut self, buf: &mut Vec<u8>) -> Result<()> {
        for (t, _, e) in self.exports.iter_mut() {
            let n = e.pump(buf)?;
            *self.report.exported.get_mut(t).expect("declared") += n;
        }
        Ok(())
    }

    /// (Zenoh key, sequence number of the last sample put) of every export.
    fn exported_seqs(&self) -> Vec<(String, u64)> {
        self.exports
            .iter()
            .map(|(_, k, e)| (k.clone(), e.last_seq()))
            .collect()
    }

    /// Puts again the kept samples after sequence number `after` of the export under Zenoh
    /// key `k` (none when this host does not export it); how many.
    fn resend(&mut self, k: &str, after: u64) -> Result<u64> {
        match self.exports.iter_mut().find(|(_, key, _)| key == k) {
            Some((_, _, e)) => e.resend(after),
            None => Ok(0),
        }
    }

    /// The highest sequence number that came of the remote input under Zenoh key `k`; None
    /// when this host takes no such input.
    fn seen(&self, k: &str) -> Option<u64> {
        self.imports.get(k).map(|i| i.imp.seen())
    }

    /// Once the run's time base is in its directory: installs the faults on the links into
    /// this host. Their windows are the reference host's run time (the plant's host, whose
    /// bridge puts its epoch on Zenoh), so a partition cuts every host at one instant: on
    /// another host they wait for that epoch and the clock offset to move it onto this
    /// host's clock.
    fn arm_faults(&mut self) -> Result<()> {
        if self.armed || !self.run.join(flightloop_runtime::run_dir::EPOCH).exists() {
            return Ok(());
        }
        let set = &self.full.set;
        let base_ns = flightloop_runtime::run_dir::time_base_ns(self.run, set.run.lockstep);
        let window_base_ns = match (
            set.run.lockstep || self.host == self.reference,
            self.reference_epoch,
        ) {
            (true, _) => base_ns,
            (false, Some(e)) => match self.clocks.get(&self.reference).and_then(Clock::best) {
                // The offset is the reference's clock minus this one's.
                Some((offset, _)) => e.saturating_add_signed(-offset),
                None => return Ok(()),
            },
            (false, None) => return Ok(()),
        };
        self.armed = true;
        let window = |f: &FaultConfig| {
            let end = f.end_s();
            (
                window_base_ns + (f.start_s * 1e9) as u64,
                if end.is_finite() {
                    window_base_ns + (end * 1e9) as u64
                } else {
                    u64::MAX
                },
            )
        };
        self.cuts = set
            .faults
            .iter()
            .filter(|f| f.kind == FaultKind::Partition)
            .filter_map(|f| {
                let (a, b) = window(f);
                Some((f.target.clone()?, a, b))
            })
            .collect();
        for (k, input) in self.imports.values_mut().enumerate() {
            let t = &self.full.topics[&input.topic];
            let link = LinkFaults {
                faults: &set.faults,
                topic: &input.topic,
                from: &input.from_host,
                here: self.host,
                base_ns,
                window_base_ns,
                rate_hz: 1e9 / t.producer_period_ns.max(1) as f64,
                run_s: set.run.duration_s,
            };
            let ledger = self.run.join(flightloop_runtime::node::ledger_bin(
                "zenoh",
                std::process::id(),
                k,
            ));
            input.imp.install_faults(&link, &ledger)?;
        }
        Ok(())
    }

    /// On the reference host, puts its epoch for the others' fault windows (every ping: a
    /// host may come up later).
    fn tell_epoch(&self) {
        if self.host != self.reference || self.full.set.run.lockstep {
            return;
        }
        if !self.run.join(flightloop_runtime::run_dir::EPOCH).exists() {
            return;
        }
        let e = flightloop_runtime::run_dir::time_base_ns(self.run, false);
        let k = key(&self.vehicle, &format!("_clock/{}/epoch", self.host));
        let _ = self.session.put(k, e.to_string()).wait();
    }

    /// True while a partition cuts this host and `peer` apart.
    fn cut_off(&self, peer: &str, now: u64) -> bool {
        peer != self.host
            && self
                .cuts
                .iter()
                .any(|(h, a, b)| (h == peer || h == self.host) && (*a..*b).contains(&now))
    }

    /// Notes a ping stamped `t1`, which a pong may answer.
    fn sent_ping(&mut self, t1: u64) {
        if self.pings.len() == PINGS_KEPT {
            self.pings.pop_front();
        }
        self.pings.push_back(t1);
    }

    /// One arrival from Zenoh: a clock message, a remote input, or something refused.
    fn arrive(&mut self, k: &str, data: &[u8], at: u64) {
        let prefix = key(&self.vehicle, "");
        let topic = k.strip_prefix(&prefix).unwrap_or(k);
        if let Some(rest) = topic.strip_prefix("_clock/") {
            if rest.strip_suffix("/epoch") == Some(self.reference.as_str()) {
                self.reference_epoch = String::from_utf8_lossy(data).trim().parse().ok();
                return;
            }
            // A partition loses the clock's round trips too.
            let peer = clock_peer(rest, data);
            if !peer.is_some_and(|p| self.cut_off(&p, at)) {
                let hosts: Vec<&str> = self.cfg.hosts.keys().map(String::as_str).collect();
                let here = Here {
                    session: self.session,
                    vehicle: &self.vehicle,
                    me: self.host,
                    hosts: &hosts,
                    pings: &self.pings,
                };
                if let Err(why) = here.clock_message(rest, data, at, &mut self.clocks) {
                    *self.report.refused.entry(why.into()).or_default() += 1;
                }
            }
            return;
        }
        let Some(input) = self.imports.get_mut(k) else {
            *self
                .report
                .refused
                .entry("not_a_remote_input".into())
                .or_default() += 1;
            return;
        };
        let st = self
            .report
            .imported
            .get_mut(&input.topic)
            .expect("declared");
        // In lockstep the stamps are simulated time, one clock for every host.
        let offset = match self.full.set.run.lockstep {
            true => None,
            false => self
                .clocks
                .get(&input.from_host)
                .and_then(Clock::best)
                .map(|b| b.0),
        };
        match input.imp.deliver(data, offset, now_ns()) {
            Ok(l) => {
                st.delivered += 1;
                match l {
                    Some(l) => input.latency.saturating_record(l.max(1)),
                    None if self.full.set.run.lockstep => {}
                    None => st.before_clock += 1,
                }
            }
            Err(why) => *self.report.refused.entry(why.into()).or_default() += 1,
        }
    }

    /// Publishes what a delay on a link held that is due at `now` (everything at u64::MAX).
    fn release_due(&mut self, now: u64) -> Result<()> {
        for input in self.imports.values_mut() {
            input.imp.release_due(now)?;
        }
        Ok(())
    }

    /// The bridge's summary: counts, latencies, clocks, CPU time.
    fn finish(mut self, dropped: u64) -> ZenohReport {
        self.report.dropped = dropped;
        if self.cfg.tls.is_some() {
            match access_control_denials(self.session) {
                Ok(d) => (self.report.denied, self.report.denied_other) = (d.writes, d.other),
                Err(e) => self.report.problems.push(format!(
                    "what the access control denied is not known: {e:#}"
                )),
            }
        }
        for input in self.imports.values() {
            let lat = &input.latency;
            if let (Some(st), false) = (self.report.imported.get_mut(&input.topic), lat.is_empty())
            {
                let us = |q: f64| lat.value_at_quantile(q) as f64 / 1e3;
                st.latency_us = Some([us(0.5), us(0.99), lat.max() as f64 / 1e3]);
            }
        }
        for (h, c) in &self.clocks {
            if let Some((offset_ns, rtt_ns)) = c.best() {
                self.report.clocks.insert(
                    h.clone(),
                    ClockEstimate {
                        offset_ns,
                        rtt_ns,
                        samples: c.samples,
                    },
                );
            }
        }
        self.report.cpu_s = flightloop_runtime::supervisor::child::cpu_seconds();
        self.report
    }
}

/// The other host of a clock message under `_clock/<host>/<ping|pong>`: the sender of a
/// ping, the answerer of a pong (its first word).
fn clock_peer(rest: &str, data: &[u8]) -> Option<String> {
    match rest.rsplit_once('/') {
        Some((from, "ping")) => Some(from.to_string()),
        Some((_, "pong")) => String::from_utf8_lossy(data)
            .split_whitespace()
            .next()
            .map(str::to_string),
        _ => None,
    }
}

/// The subscription to everything under the vehicle's keys: its callback queues (never
/// blocks Zenoh; a full queue drops and counts).
fn subscribe(
    session: &zenoh::Session,
    vehicle: &str,
    tx: SyncSender<Arrival>,
    dropped: Arc<AtomicU64>,
    bell: Option<(Arc<flightloop_runtime::lockstep::bells::Bells>, usize)>,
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
            if let Some((bells, slot)) = &bell {
                bells.ring(*slot);
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh subscriber: {e}"))
}

/// What a clock message is judged against: this host, the set's hosts and its last pings.
struct Here<'a> {
    session: &'a zenoh::Session,
    vehicle: &'a str,
    me: &'a str,
    hosts: &'a [&'a str],
    pings: &'a std::collections::VecDeque<u64>,
}

impl Here<'_> {
    /// A clock message under `_clock/<host>/<ping|pong>`: a ping from another host of the
    /// set is answered with this host's time; a pong to this host is a round trip if it
    /// answers one of this host's last pings, from another host of the set, in under
    /// `MAX_RTT_NS` (else refused, with the reason counted).
    fn clock_message(
        &self,
        rest: &str,
        data: &[u8],
        at: u64,
        clocks: &mut BTreeMap<String, Clock>,
    ) -> Result<(), &'static str> {
        let text = String::from_utf8_lossy(data);
        let f: Vec<&str> = text.split_whitespace().collect();
        match rest.rsplit_once('/') {
            // "<from> <t1>", come at t2: answer "<me> <t1> <t2> <t3>" on <from>'s pong key,
            // t3 the time it leaves (the pong says how long it was held here).
            Some((from, "ping")) if from != self.me && f.len() == 2 => {
                if !self.hosts.contains(&from) {
                    return Err("clock_ping_from_no_host");
                }
                let t3 = now_ns();
                let _ = self
                    .session
                    .put(
                        key(self.vehicle, &format!("_clock/{from}/pong")),
                        format!("{} {} {at} {t3}", self.me, f[1]),
                    )
                    .wait();
                Ok(())
            }
            // "<peer> <t1> <t2> <t3>" for me, come at t4.
            Some((to, "pong")) if to == self.me && f.len() == 4 => {
                let (peer, offset, delay) = judge_pong(self.me, self.hosts, self.pings, &f, at)?;
                clocks.entry(peer).or_default().add(offset, delay);
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

/// A pong's words `f` ("<peer> <t1> <t2> <t3>": the ping left here at t1, came there at t2,
/// the pong left there at t3) arriving at `at` (t4) on host `me`: (peer, offset, delay) of
/// the round trip as NTP takes them (RFC 5905: offset = ((t2 - t1) + (t3 - t4)) / 2, delay
/// = (t4 - t1) - (t3 - t2), the time the peer held the ping left out of both), or why it is
/// none: not from another host of the set (`hosts`), not an answer to one of this host's
/// `pings`, held for a negative time, or a round trip of 0 or over `MAX_RTT_NS`.
fn judge_pong(
    me: &str,
    hosts: &[&str],
    pings: &std::collections::VecDeque<u64>,
    f: &[&str],
    at: u64,
) -> Result<(String, i64, u64), &'static str> {
    let (Ok(t1), Ok(t2), Ok(t3)) = (
        f[1].parse::<u64>(),
        f[2].parse::<u64>(),
        f[3].parse::<u64>(),
    ) else {
        return Err("clock_pong_malformed");
    };
    if t3 < t2 {
        return Err("clock_pong_malformed");
    }
    if f[0] == me || !hosts.contains(&f[0]) {
        return Err("clock_pong_from_no_host");
    }
    if !pings.contains(&t1) {
        return Err("clock_pong_for_no_ping");
    }
    let rtt = at.saturating_sub(t1);
    if rtt == 0 || rtt > MAX_RTT_NS {
        return Err("clock_pong_implausible_rtt");
    }
    let delay = rtt.saturating_sub(t3 - t2).max(1);
    let offset = ((t2 as i128 - t1 as i128) + (t3 as i128 - at as i128)) / 2;
    Ok((f[0].to_string(), offset as i64, delay))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fault holding samples caps the sleep at POLL whatever the exports say; without one
    /// the bridge sleeps until an export's next sample, at most IDLE.
    #[test]
    fn a_link_fault_holding_samples_keeps_the_bridge_looking_every_poll() {
        // An export of a 50 Hz producer whose last sample came now: its next is due in
        // about 20 ms, past both caps.
        let mut a = flightloop_runtime::wake::Arrivals::new(20_000_000, 20_000, 20_000);
        for k in 1..=10u64 {
            a.observe(k * 20_000_000);
        }
        let now = 10 * 20_000_000 + 100_000;
        let due = |cap| Some(a.wait_after_ns(Some(10 * 20_000_000), now, cap));
        assert_eq!(sleep_within(true, due), POLL);
        assert_eq!(sleep_within(false, due), IDLE);
        // Nothing exported: the caps alone.
        assert_eq!(sleep_within(true, |_| None), POLL);
        assert_eq!(sleep_within(false, |_| None), IDLE);
        // A sample due sooner than either cap is waited for, holding or not.
        let soon = |_| Some(200_000);
        assert_eq!(sleep_within(true, soon), Duration::from_micros(200));
        assert_eq!(sleep_within(false, soon), Duration::from_micros(200));
    }
    use flightloop_runtime::bus::Qos;

    #[test]
    fn a_pong_is_a_round_trip_only_for_a_ping_of_ours_from_a_host_of_the_set() {
        let pings: std::collections::VecDeque<u64> = [1_000_000, 201_000_000].into();
        let hosts = ["main", "companion"];
        let judge = |f: &[&str], at| judge_pong("main", &hosts, &pings, f, at);
        // The forged pong of the issue: not an answer to any ping.
        let max = u64::MAX.to_string();
        assert_eq!(
            judge(&["companion", &max, &max, &max], 300_000_000),
            Err("clock_pong_for_no_ping")
        );
        assert_eq!(
            judge(&["ground", "201000000", "5", "5"], 201_100_000),
            Err("clock_pong_from_no_host")
        );
        assert_eq!(
            judge(&["companion", "201000000", "5", "5"], 201_000_000),
            Err("clock_pong_implausible_rtt")
        );
        assert_eq!(
            judge(&["companion", "1000000", "5", "5"], 2_100_000_000),
            Err("clock_pong_implausible_rtt")
        );
        // Left before it came.
        assert_eq!(
            judge(
                &["companion", "201000000", "201050000", "201040000"],
                201_100_000
            ),
            Err("clock_pong_malformed")
        );
        // Symmetric 20 us paths, held 60 us there, the other clock 7 us ahead: NTP's offset
        // and delay see through the hold (t2 - (t1 + t4) / 2, the form without t3, says -23 us).
        let (peer, offset, delay) = judge(
            &["companion", "201000000", "201027000", "201087000"],
            201_100_000,
        )
        .unwrap();
        assert_eq!((peer.as_str(), offset, delay), ("companion", 7_000, 40_000));
    }

    /// Lines of a bridge's `@/<zid>/peer/metrics` (a run of the TLS intruder test, shortened):
    /// only what came in and was denied by the access control counts, by certificate, the
    /// writes apart from Zenoh's own messages.
    #[test]
    fn the_access_controls_denials_are_read_by_sender_from_zenohs_metrics() {
        let m = |dir: &str,
                 name: &str,
                 message: &str,
                 reason: &str,
                 zid: &str,
                 cn: &str,
                 closed: &str,
                 n: u64| {
            format!("zenoh_{dir}_network_message_dropped_payload_{name}{{local_id=\"4f95\",local_whatami=\"peer\",priority=\"data\",message=\"{message}\",protocol=\"\",reason=\"{reason}\",remote_zid=\"{zid}\",remote_whatami=\"peer\",remote_group=\"\",remote_cn=\"{cn}\",disconnected=\"{closed}\"}} {n}\n")
        };
        let l = |dir: &str, name: &str, reason: &str, zid: &str, cn: &str, closed: &str, n: u64| {
            m(dir, name, "put", reason, zid, cn, closed, n)
        };
        let pt = "per_transport_bytes_count";
        let text = [
            "zenoh_build_info{local_id=\"4f95\",local_whatami=\"peer\",version=\"v1.10.2\"} 1\n".to_string(),
            // Counted: ingress, access control, per transport, open or closed.
            l("rx", pt, "access-control", "94b1", "companion", "false", 60),
            l("rx", pt, "access-control", "77aa", "companion", "true", 5),
            l("rx", pt, "access-control", "d2f1", "", "false", 3),
            m("rx", pt, "delete", "access-control", "94b1", "companion", "false", 1),
            // Apart: Zenoh's own messages (a peer's query of its metrics, a declaration).
            m("rx", pt, "query", "access-control", "5bb1", "main", "true", 1),
            m("rx", pt, "declare", "access-control", "94b1", "companion", "false", 2),
            // Not: the egress, another reason, the sum and the buckets, the total over
            // transports (no sender), a zero.
            l("tx", pt, "access-control", "d2f1", "ground", "false", 2),
            l("rx", pt, "no-link", "94b1", "companion", "false", 4),
            l("rx", "per_transport_bytes_sum", "access-control", "94b1", "companion", "false", 3530),
            "zenoh_rx_network_message_dropped_payload_bytes_count{local_id=\"4f95\",reason=\"access-control\"} 60\n".into(),
            l("rx", pt, "access-control", "0e0e", "ground", "false", 0),
            "# EOF\n".into(),
        ]
        .concat();
        let d = denials_in(&text);
        let list = |m: BTreeMap<String, u64>| m.into_iter().collect::<Vec<_>>();
        assert_eq!(
            list(d.writes),
            [("companion".to_string(), 66), ("d2f1".to_string(), 3)]
        );
        assert_eq!(
            list(d.other),
            [
                ("companion declare".to_string(), 2),
                ("main query".to_string(), 1)
            ]
        );
    }
    use flightloop_stack::msg::VelocitySetpoint;

    /// A setpoint of loop `from` as its publisher makes it: seq, stamps, checksum.
    fn sample(from: &str, seq: u64, stamp_ns: u64) -> Vec<u8> {
        let mut s = VelocitySetpoint::default();
        s.header.source = msg::source_id(from);
        s.header.instance = 7;
        s.header.seq = seq;
        s.header.stamp_ns = stamp_ns;
        s.header.origin_ns = stamp_ns.saturating_sub(1_000);
        s.velocity_ned = [1.0, 2.0, 3.0];
        s.header.checksum = msg::checksum_of(&s);
        let mut b = vec![];
        cdr(&s, &mut b);
        b
    }

    /// An import of `velocity_sp` from loop "position" on a real iceoryx2 bus, and a reader.
    fn import(tag: &str) -> (Bus, Imp<VelocitySetpoint>, Receiver<VelocitySetpoint>) {
        let bus = Bus::new(&format!("zb-{tag}-{}", std::process::id()), "test").unwrap();
        let qos = Qos::queue(64);
        let rx = bus
            .receiver::<VelocitySetpoint>("velocity_sp", qos)
            .unwrap();
        let tx = bus
            .publisher::<VelocitySetpoint>("velocity_sp", qos)
            .unwrap();
        let imp = Imp {
            tx,
            source: msg::source_id("position"),
            last: None,
            seen: 0,
            faults: None,
        };
        (bus, imp, rx)
    }

    #[test]
    fn an_admitted_sample_keeps_its_header_with_its_stamps_moved_onto_this_hosts_clock() {
        let (_bus, mut imp, rx) = import("shift");
        // The producer's clock is 5 ms ahead of this one: its stamp 105 ms is 100 ms here.
        let lat = imp
            .deliver(
                &sample("position", 1, 105_000_000),
                Some(5_000_000),
                100_400_000,
            )
            .unwrap();
        assert_eq!(lat, Some(400_000), "arrival - stamp, on this clock");
        let got = rx.receive().unwrap().expect("delivered");
        assert_eq!(got.header.stamp_ns, 100_000_000);
        assert_eq!(got.header.origin_ns, 105_000_000 - 1_000 - 5_000_000);
        assert_eq!((got.header.seq, got.header.instance), (1, 7));
        assert_eq!(got.header.source, msg::source_id("position"));
        assert_eq!(
            got.header.checksum,
            msg::checksum_of(&got),
            "checksum renewed"
        );
        assert_eq!(got.velocity_ned, [1.0, 2.0, 3.0]);
        // Before a clock estimate: delivered as stamped, no latency.
        let lat = imp.deliver(&sample("position", 2, 7), None, 9).unwrap();
        assert_eq!(lat, None);
        assert_eq!(rx.receive().unwrap().unwrap().header.stamp_ns, 7);
    }

    #[test]
    fn a_sample_of_another_source_an_old_one_or_a_broken_one_is_refused() {
        let (_bus, mut imp, rx) = import("refuse");
        assert_eq!(imp.deliver(&sample("position", 5, 10), None, 0), Ok(None));
        assert_eq!(
            imp.deliver(&sample("intruder", 6, 10), None, 0),
            Err("wrong_source")
        );
        assert_eq!(
            imp.deliver(&sample("position", 5, 10), None, 0),
            Err("old_sequence")
        );
        let mut bad = sample("position", 6, 10);
        let n = bad.len();
        bad[n - 1] ^= 1;
        assert_eq!(imp.deliver(&bad, None, 0), Err("bad_checksum"));
        assert_eq!(imp.deliver(&bad[..n - 4], None, 0), Err("wrong_size"));
        // Only the first reached the bus.
        assert_eq!(rx.receive().unwrap().unwrap().header.seq, 5);
        assert!(rx.receive().unwrap().is_none());
    }

    /// A fault table for velocity_sp at the bridge of `here` (from "companion").
    fn link_faults(faults: &[FaultConfig], dir: &Path, imp: &mut Imp<VelocitySetpoint>) {
        let link = LinkFaults {
            faults,
            topic: "velocity_sp",
            from: "companion",
            here: "main",
            base_ns: 0,
            window_base_ns: 0,
            rate_hz: 50.0,
            run_s: 10.0,
        };
        imp.install_faults(&link, &dir.join("zenoh.1.0.ledger.bin"))
            .unwrap();
    }

    #[test]
    fn a_delay_on_the_link_holds_samples_and_a_partition_of_either_host_loses_them() {
        let dir = std::env::temp_dir().join(format!("zb-faults-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let delay = FaultConfig {
            name: Some("lag".into()),
            kind: FaultKind::Delay,
            topic: Some("velocity_sp".into()),
            side: Some("bridge".into()),
            delay_ms: Some(20.0),
            start_s: 1.0,
            duration_s: Some(1.0),
            ..FaultConfig::default()
        };
        let cut = |target: &str| FaultConfig {
            name: Some(format!("cut-{target}")),
            kind: FaultKind::Partition,
            target: Some(target.into()),
            start_s: 3.0,
            duration_s: Some(1.0),
            ..FaultConfig::default()
        };
        // A fault on another side or a partition of a third host does not act here.
        let other = FaultConfig {
            side: Some("receive".into()),
            name: Some("elsewhere".into()),
            ..delay.clone()
        };
        let faults = [delay, cut("companion"), cut("ground"), other];
        let (_bus, mut imp, rx) = import("faults");
        link_faults(&faults, &dir, &mut imp);
        let s = |seq: u64, t: u64| sample("position", seq, t);
        let ms = 1_000_000;
        // Before the delay: straight through.
        imp.deliver(&s(1, 500 * ms), None, 500 * ms).unwrap();
        assert_eq!(rx.receive().unwrap().unwrap().header.seq, 1);
        // In the delay: held 20 ms, then out as it came.
        imp.deliver(&s(2, 1_100 * ms), None, 1_100 * ms).unwrap();
        imp.release_due(1_110 * ms).unwrap();
        assert!(rx.receive().unwrap().is_none(), "held");
        imp.release_due(1_120 * ms).unwrap();
        let got = rx.receive().unwrap().unwrap();
        assert_eq!((got.header.seq, got.header.stamp_ns), (2, 1_100 * ms));
        // In the partition of the companion: lost.
        for (k, t) in [(3, 3_100), (4, 3_500), (5, 3_999)] {
            imp.deliver(&s(k, t * ms), None, t * ms).unwrap();
        }
        imp.release_due(u64::MAX).unwrap();
        assert!(rx.receive().unwrap().is_none(), "cut");
        // Healed: through again, the gap for the reader to see.
        imp.deliver(&s(6, 4_100 * ms), None, 4_100 * ms).unwrap();
        assert_eq!(rx.receive().unwrap().unwrap().header.seq, 6);
        // The ledger: the one delayed and the three lost, by name, on the bridge side.
        let recs = imp.faults.as_ref().unwrap().records();
        let by = |n: &str| recs.iter().find(|r| r.name == n).unwrap();
        assert_eq!((by("lag").injected, by("lag").side.as_str()), (1, "bridge"));
        assert_eq!(by("cut-companion").injected, 3);
        assert_eq!(by("cut-companion").kind, FaultKind::Partition);
        assert_eq!(by("cut-companion").seqs, [3, 4, 5]);
        assert!(recs
            .iter()
            .all(|r| r.name != "cut-ground" && r.name != "elsewhere"));
        std::fs::remove_dir_all(&dir).ok();
    }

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

    #[test]
    fn one_round_trip_alone_never_sets_the_estimate() {
        let mut c = Clock::default();
        // A forged answer: rtt 1 ns, an offset of centuries.
        c.add(9_223_370_335_191_403_022, 1);
        assert_eq!(c.best(), None);
        c.add(-40, 300);
        assert_eq!(c.best(), None, "the two disagree");
        c.add(60, 400);
        // -40 +- 150 and 60 +- 200 overlap: the honest pair sets it, the forged one does not.
        assert_eq!(c.best(), Some((-40, 300)));
    }
}
