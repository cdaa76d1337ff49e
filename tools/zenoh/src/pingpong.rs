//! `flightloop zenoh-pingpong`: Zenoh's own one-way latency on a link, the baseline the
//! bridge is measured against (issue 36: bridged p50 within 2x of it). Two processes, each
//! a Zenoh peer as the bridges are (TCP or QUIC, no scouting, express publishers, blocking
//! congestion control): the pinger listens, the ponger connects and echoes every payload
//! from Zenoh's own callback; the pinger times each round trip in its callback too (no
//! hand-over to another thread on either side: the fastest Zenoh goes) and takes half of it
//! as the one-way latency (both ends on one clock, so nothing is estimated). Nothing of
//! flightloop's bus is involved. With [`Tls`] (a CA, and one certificate and key both ends
//! present) the link is QUIC or TLS with mutual certificates, as the bridges' with
//! `[zenoh.tls]` (without their access control, which sits in the bridges' sessions too).

use anyhow::{anyhow, Context, Result};
use std::time::{Duration, Instant};
use zenoh::Wait;

use crate::bridge::{peer_config, with_tls};

/// What one ping-pong measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PingPong {
    pub endpoint: String,
    pub payload_bytes: usize,
    pub samples: usize,
    /// Round trips that got no answer within a second.
    pub lost: usize,
    /// Half the round trip [us]: p50, p99, max.
    pub one_way_us: [f64; 3],
}

/// PEM files of a QUIC or TLS link with mutual certificates: the CA, and the certificate and
/// key both ends present.
#[derive(Debug, Clone)]
pub struct Tls {
    pub ca: String,
    pub cert: String,
    pub key: String,
}

impl Tls {
    /// The arguments that hand it to the ponger.
    fn args(&self) -> [&str; 6] {
        ["--ca", &self.ca, "--cert", &self.cert, "--key", &self.key]
    }
}

/// A peer's session listening on `listen` or connecting to `connect`, with `tls`.
fn session(listen: &[String], connect: &[String], tls: Option<&Tls>) -> Result<zenoh::Session> {
    let mut c = peer_config(listen, connect)?;
    if let Some(t) = tls {
        with_tls(&mut c, &t.ca, &t.cert, &t.key)?;
    }
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("zenoh session on {listen:?} {connect:?}: {e}"))
}

const PING: &str = "flightloop-pingpong/ping";
const PONG: &str = "flightloop-pingpong/pong";

fn publisher(s: &zenoh::Session, key: &'static str) -> Result<zenoh::pubsub::Publisher<'static>> {
    s.declare_publisher(key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("zenoh publisher {key}: {e}"))
}

/// The ponger: connects to `endpoint` and echoes every ping from Zenoh's own callback (no
/// hand-over to another thread) until an empty one (the pinger's end) or none for 10 s.
pub fn pong(endpoint: &str, tls: Option<&Tls>) -> Result<()> {
    let s = session(&[], &[endpoint.to_string()], tls)?;
    let tx = publisher(&s, PONG)?;
    let (end_tx, end_rx) = std::sync::mpsc::channel::<()>();
    let _rx = s
        .declare_subscriber(PING)
        .callback(move |p| {
            if p.payload().is_empty() {
                let _ = end_tx.send(());
                return;
            }
            let _ = tx.put(p.payload().clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow!("zenoh subscriber: {e}"))?;
    let _ = end_rx.recv_timeout(Duration::from_secs(600));
    Ok(())
}

/// The pinger's side of the link: its publisher, the ping in flight (number, sent at [ns
/// since `t0`]) and the round trips its callback timed.
struct Pinger {
    tx: zenoh::pubsub::Publisher<'static>,
    flying: std::sync::Arc<std::sync::Mutex<(u64, u64)>>,
    t0: Instant,
    done: std::sync::mpsc::Receiver<u64>,
    payload: usize,
    next: u64,
}

impl Pinger {
    /// Puts the next ping (its number in its first 8 bytes) and marks it in flight.
    fn put(&mut self) -> Result<()> {
        let k = self.next;
        self.next += 1;
        let mut body = vec![0u8; self.payload];
        body[..8].copy_from_slice(&k.to_le_bytes());
        *self.flying.lock().unwrap_or_else(|e| e.into_inner()) =
            (k, self.t0.elapsed().as_nanos() as u64);
        self.tx
            .put(body)
            .wait()
            .map_err(|e| anyhow!("zenoh put: {e}"))
    }

    /// The round trip of the ping in flight [ns], if its answer comes within `timeout`.
    fn round_trip(&self, timeout: Duration) -> Option<u64> {
        self.done.recv_timeout(timeout).ok()
    }
}

/// The pinger: listens on `endpoint` (with `tls`), starts `exe zenoh-pingpong --pong
/// ENDPOINT`, and times `samples` round trips of `payload` bytes, one every `period`.
pub fn ping(
    exe: &std::path::Path,
    endpoint: &str,
    tls: Option<&Tls>,
    samples: usize,
    payload: usize,
    period: Duration,
) -> Result<PingPong> {
    if let Err(e) = endpoint.parse::<zenoh::config::EndPoint>() {
        anyhow::bail!(
            "--endpoint {endpoint:?}: not a Zenoh endpoint ({e}); give PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:17990"
        );
    }
    let s = session(&[endpoint.to_string()], &[], tls)?;
    // The answer is timed in Zenoh's callback, against the stamp of the ping it echoes.
    let t0 = Instant::now();
    let flying = std::sync::Arc::new(std::sync::Mutex::new((u64::MAX, 0u64)));
    let (done_tx, done) = std::sync::mpsc::channel::<u64>();
    let f2 = flying.clone();
    let _sub = s
        .declare_subscriber(PONG)
        .callback(move |p| {
            let now = t0.elapsed().as_nanos() as u64;
            let b = p.payload().to_bytes();
            let (k, at) = *f2.lock().unwrap_or_else(|e| e.into_inner());
            if b.len() >= 8 && b[..8] == k.to_le_bytes() {
                let _ = done_tx.send(now.saturating_sub(at));
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh subscriber: {e}"))?;
    let mut pinger = Pinger {
        tx: publisher(&s, PING)?,
        flying,
        t0,
        done,
        payload: payload.max(8),
        next: 0,
    };
    let mut child = std::process::Command::new(exe)
        .args(["zenoh-pingpong", "--pong", endpoint])
        .args(tls.map(Tls::args).into_iter().flatten())
        .spawn()
        .context("cannot start the ponger")?;
    let result = time_round_trips(&mut pinger, endpoint, samples, period);
    let _ = pinger.tx.put(Vec::<u8>::new()).wait();
    let _ = child.wait();
    let _ = s.close().wait();
    result
}

/// Waits for the ponger (a ping answered), then times `samples` round trips, one every
/// `period`; one unanswered within a second is lost.
fn time_round_trips(
    p: &mut Pinger,
    endpoint: &str,
    samples: usize,
    period: Duration,
) -> Result<PingPong> {
    let up = Instant::now();
    loop {
        p.put()?;
        if p.round_trip(Duration::from_millis(100)).is_some() {
            break;
        }
        if up.elapsed() > Duration::from_secs(10) {
            anyhow::bail!("the ponger did not answer within 10 s on {endpoint}");
        }
    }
    let mut h = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
    let mut lost = 0;
    let mut next = Instant::now();
    for _ in 0..samples {
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        p.put()?;
        match p.round_trip(Duration::from_secs(1)) {
            Some(rtt) => h.saturating_record((rtt / 2).max(1)),
            None => lost += 1,
        }
    }
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    Ok(PingPong {
        endpoint: endpoint.to_string(),
        payload_bytes: p.payload,
        samples,
        lost,
        one_way_us: [us(0.5), us(0.99), h.max() as f64 / 1e3],
    })
}
