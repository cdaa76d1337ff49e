//! `flightloop top --zenoh ENDPOINT`: a ground station's view of every vehicle whose state a
//! run puts on Zenoh (`[zenoh] export = ["state", "b/state"]`, or a state another host
//! reads). It connects to a bridge as one more Zenoh peer, subscribes to
//! `flightloop/*/state` and writes nothing. Per vehicle and refresh: the samples that came
//! and their rate, the sequence gaps, samples refused (wrong size or checksum), the newest
//! position, speed and altitude, whether the plant flies its failsafe inputs (FLAG_FAILSAFE
//! on its state), and how long ago the newest sample came.

use anyhow::{anyhow, Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::ZenohConfig;
use flightloop_runtime::msg::{self, FLAG_FAILSAFE};
use flightloop_stack::msg::VehicleState;
use zenoh::Wait;

use flightloop_runtime::cdr::from_cdr;

/// How long the first refresh waits for every vehicle asked for.
const FIRST_WAIT: Duration = Duration::from_secs(5);

/// One vehicle's row.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VehicleRow {
    pub vehicle: String,
    /// Samples since the view started.
    pub samples: u64,
    /// Samples per second of this refresh.
    pub rate_hz: f64,
    /// Sequence numbers skipped (samples lost between the plant and here).
    pub gaps: u64,
    /// Samples of the wrong size or with a bad checksum.
    pub refused: u64,
    pub position_ned: [f64; 3],
    pub speed_m_s: f64,
    pub altitude_m: f64,
    /// The plant flies its failsafe inputs (its commands went stale).
    pub failsafe: bool,
    /// Since the newest sample came [ms].
    pub last_ms: f64,
}

#[derive(Default)]
struct Seen {
    row: VehicleRow,
    /// (instance, seq) of the newest sample.
    last: Option<(u32, u64)>,
    at: Option<Instant>,
    in_refresh: u64,
}

impl Seen {
    fn take(&mut self, data: &[u8], at: Instant) {
        let Some(s) =
            from_cdr::<VehicleState>(data).filter(|s| msg::checksum_of(s) == s.header.checksum)
        else {
            self.row.refused += 1;
            return;
        };
        let h = s.header;
        if let Some((i, q)) = self.last {
            if i == h.instance && h.seq > q + 1 {
                self.row.gaps += h.seq - q - 1;
            }
        }
        self.last = Some((h.instance, h.seq));
        self.at = Some(at);
        self.in_refresh += 1;
        let r = &mut self.row;
        r.samples += 1;
        r.position_ned = s.position_ned;
        r.speed_m_s = s.velocity_ned.iter().map(|v| v * v).sum::<f64>().sqrt();
        r.altitude_m = -s.position_ned[2];
        r.failsafe = h.flags & FLAG_FAILSAFE != 0;
    }
}

/// The `[zenoh]` table of loop set file `path`.
pub fn zenoh_table(path: &std::path::Path) -> Result<ZenohConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let v: toml::Value =
        toml::from_str(&text).with_context(|| format!("{}: not TOML", path.display()))?;
    let z = v
        .get("zenoh")
        .with_context(|| format!("{}: no [zenoh] table", path.display()))?;
    z.clone()
        .try_into()
        .with_context(|| format!("{}: [zenoh]", path.display()))
}

/// The monitor's Zenoh session to `endpoint` (refused, with the form to give, when it is
/// not one), as a peer or as `monitor` of `[zenoh.tls]`.
fn session_config(endpoint: &str, monitor: Option<(&ZenohConfig, &str)>) -> Result<zenoh::Config> {
    if let Err(e) = endpoint.parse::<zenoh::config::EndPoint>() {
        anyhow::bail!(
            "--zenoh {endpoint:?}: not a Zenoh endpoint ({e}); give PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447 or quic/10.0.0.2:7447"
        );
    }
    match monitor {
        Some((z, who)) => crate::bridge::monitor_config(z, who, endpoint),
        None => crate::bridge::peer_config(&[], &[endpoint.to_string()]),
    }
}

/// `flightloop top --zenoh ENDPOINT [--config FILE --as MONITOR] [--vehicle V]...`: a table (or JSON rows) of every
/// vehicle seen, refreshed every `period` (or once, after the first refresh that has every
/// vehicle of `vehicles`, or FIRST_WAIT).
pub fn top(
    endpoint: &str,
    monitor: Option<(&ZenohConfig, &str)>,
    vehicles: &[String],
    period: Duration,
    once: bool,
    json: bool,
) -> Result<Vec<VehicleRow>> {
    let c = session_config(endpoint, monitor)?;
    let session = zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("cannot open a Zenoh session to {endpoint}: {e}"))?;
    let (tx, rx) = mpsc::sync_channel::<(String, Vec<u8>, Instant)>(65_536);
    let dropped = Arc::new(AtomicU64::new(0));
    let d = dropped.clone();
    let _sub = session
        .declare_subscriber("flightloop/*/state")
        .callback(move |s| {
            let a = (
                s.key_expr().as_str().to_string(),
                s.payload().to_bytes().into_owned(),
                Instant::now(),
            );
            if let Err(TrySendError::Full(_)) = tx.try_send(a) {
                d.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh subscriber: {e}"))?;
    let mut seen: BTreeMap<String, Seen> = BTreeMap::new();
    let started = Instant::now();
    loop {
        let t0 = Instant::now();
        let all_seen = |seen: &BTreeMap<String, Seen>| {
            vehicles.iter().all(|v| seen.contains_key(v)) && !seen.is_empty()
        };
        while t0.elapsed() < period || (!all_seen(&seen) && started.elapsed() < FIRST_WAIT) {
            while let Ok((k, data, at)) = rx.try_recv() {
                let Some(v) = k
                    .strip_prefix("flightloop/")
                    .and_then(|r| r.strip_suffix("/state"))
                else {
                    continue;
                };
                let e = seen.entry(v.to_string()).or_default();
                e.row.vehicle = v.to_string();
                e.take(&data, at);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let dt = t0.elapsed().as_secs_f64();
        let rows: Vec<VehicleRow> = seen
            .values_mut()
            .map(|s| {
                s.row.rate_hz = s.in_refresh as f64 / dt;
                s.in_refresh = 0;
                s.row.last_ms = s.at.map_or(f64::NAN, |a| a.elapsed().as_secs_f64() * 1e3);
                s.row.clone()
            })
            .collect();
        if json {
            println!("{}", serde_json::to_string(&rows)?);
        } else {
            print!("\x1b[2J\x1b[H");
            println!(
                "{}",
                table(endpoint, &rows, dropped.load(Ordering::Relaxed))
            );
        }
        if once {
            let _ = session.close().wait();
            return Ok(rows);
        }
    }
}

fn table(endpoint: &str, rows: &[VehicleRow], dropped: u64) -> String {
    use std::fmt::Write as _;
    let mut s = format!(
        "flightloop top --zenoh {endpoint}: the vehicles' state over Zenoh ({dropped} dropped in this view's queue)\n\n"
    );
    let _ = writeln!(
        s,
        "{:<12} {:>9} {:>9} {:>6} {:>6} {:>26} {:>8} {:>8} {:>9} {:>8}",
        "vehicle",
        "samples",
        "rate",
        "gaps",
        "bad",
        "position n/e/d [m]",
        "speed",
        "alt",
        "failsafe",
        "last"
    );
    for r in rows {
        let p = r.position_ned;
        let _ = writeln!(
            s,
            "{:<12} {:>9} {:>9.1} {:>6} {:>6} {:>26} {:>8.2} {:>8.1} {:>9} {:>6.0}ms",
            r.vehicle,
            r.samples,
            r.rate_hz,
            r.gaps,
            r.refused,
            format!("{:.1}/{:.1}/{:.1}", p[0], p[1], p[2]),
            r.speed_m_s,
            r.altitude_m,
            if r.failsafe { "YES" } else { "no" },
            r.last_ms
        );
    }
    s
}
