//! IPC round trip: flightloop bus vs raw iceoryx2 vs Unix-domain socket.
//!
//! The measuring process (core 0) sends a 144-byte sample and busy-polls for the echo from a
//! peer process (core 1). Both stay SCHED_OTHER: two spinning FIFO processes could starve this
//! 2-core machine (MACHINE.md). Transports alternate within each repeat, so host noise hits
//! all of them alike; the ratio to raw iceoryx2 is the figure of merit.

use anyhow::{bail, Context, Result};
use flightloop_runtime::bus::{Bus, Qos};
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::msg::Synthetic;
use flightloop_runtime::stats::{new_histogram, Percentiles};
use iceoryx2::prelude::*;
use serde::Serialize;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::{machine, ratio, us, Machine, Series};

pub const TRANSPORTS: [&str; 3] = ["bus", "iceoryx2", "uds"];
/// Marks the last message of a series (values[0]).
const STOP: f64 = -1.0;
const WARMUP: usize = 2_000;
/// Give up on a peer that does not answer [ns].
const PEER_TIMEOUT_NS: u64 = 10_000_000_000;

#[derive(Serialize)]
struct IpcResult {
    bench: &'static str,
    machine: Machine,
    samples: usize,
    payload_bytes: usize,
    series: Vec<Series>,
    /// p50 / p99 ratios to raw iceoryx2.
    ratio_bus_p50: f64,
    ratio_bus_p99: f64,
    ratio_uds_p50: f64,
    /// bus / raw per block pair (each repeat runs every transport once, in turn).
    paired_bus_p50: Option<crate::PairedRatio>,
    paired_bus_p99: Option<crate::PairedRatio>,
    goal: &'static str,
}

fn pin(core: usize) {
    core_affinity::set_for_current(core_affinity::CoreId { id: core });
}

fn spawn_peer(transport: &str, id: &str, subscribers: usize) -> Result<Child> {
    let exe = std::env::current_exe()?;
    Command::new(exe)
        .args(["bench-peer", "ipc", transport, id, "--core", "1"])
        .args(["--subscribers", &subscribers.to_string()])
        .stdin(Stdio::null())
        .spawn()
        .context("cannot start the benchmark peer")
}

/// A ping-pong endpoint: send one sample, poll for one.
trait Endpoint {
    fn send(&mut self, s: &Synthetic) -> Result<()>;
    fn poll(&mut self) -> Result<Option<Synthetic>>;
}

struct BusEnd {
    tx: flightloop_runtime::port::Publisher<Synthetic>,
    rx: flightloop_runtime::port::Subscriber<Synthetic>,
    _bus: Bus,
}
impl Endpoint for BusEnd {
    #[inline]
    fn send(&mut self, s: &Synthetic) -> Result<()> {
        self.tx.publish(*s)?;
        Ok(())
    }
    #[inline]
    fn poll(&mut self) -> Result<Option<Synthetic>> {
        Ok(self.rx.recv()?)
    }
}

/// The ping topic's QoS with room for `subscribers` readers.
fn ping_qos(subscribers: usize) -> Qos {
    Qos::queue(4).max_subscribers(subscribers.max(8))
}

fn bus_end(id: &str, me: &str, tx: &str, rx: &str, subscribers: usize) -> Result<BusEnd> {
    let bus = Bus::new(id, me)?;
    let (tq, rq) = if tx == "ping" {
        (ping_qos(subscribers), Qos::queue(4))
    } else {
        (Qos::queue(4), ping_qos(subscribers))
    };
    Ok(BusEnd {
        tx: bus.publisher(tx, tq)?,
        rx: bus.subscriber(rx, rq, u64::MAX)?,
        _bus: bus,
    })
}

struct RawEnd {
    tx: iceoryx2::port::publisher::Publisher<ipc::Service, Synthetic, ()>,
    rx: iceoryx2::port::subscriber::Subscriber<ipc::Service, Synthetic, ()>,
    _node: Node<ipc::Service>,
}
impl Endpoint for RawEnd {
    #[inline]
    fn send(&mut self, s: &Synthetic) -> Result<()> {
        let l = self
            .tx
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        l.write_payload(*s)
            .send()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        Ok(())
    }
    #[inline]
    fn poll(&mut self) -> Result<Option<Synthetic>> {
        Ok(self
            .rx
            .receive()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            .map(|s| *s.payload()))
    }
}

fn raw_end(id: &str, tx: &str, rx: &str) -> Result<RawEnd> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let svc = |t: &str| -> Result<_> {
        let name: ServiceName = format!("flightloop-raw/{id}/{t}")
            .as_str()
            .try_into()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        node.service_builder(&name)
            .publish_subscribe::<Synthetic>()
            .history_size(4)
            .subscriber_max_buffer_size(4)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
    };
    let txs = svc(tx)?;
    let rxs = svc(rx)?;
    Ok(RawEnd {
        tx: txs
            .publisher_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?,
        rx: rxs
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?,
        _node: node,
    })
}

struct UdsEnd {
    s: UnixStream,
}
impl Endpoint for UdsEnd {
    fn send(&mut self, s: &Synthetic) -> Result<()> {
        // SAFETY: Synthetic is repr(C), Copy, without padding-dependent invariants.
        let bytes = unsafe {
            core::slice::from_raw_parts(s as *const Synthetic as *const u8, size_of::<Synthetic>())
        };
        self.s.write_all(bytes)?;
        Ok(())
    }
    fn poll(&mut self) -> Result<Option<Synthetic>> {
        let mut v = Synthetic::default();
        // SAFETY: every bit pattern is a valid Synthetic (integers and floats).
        let bytes = unsafe {
            core::slice::from_raw_parts_mut(
                &mut v as *mut Synthetic as *mut u8,
                size_of::<Synthetic>(),
            )
        };
        self.s.read_exact(bytes)?;
        Ok(Some(v))
    }
}

fn uds_path(id: &str) -> String {
    format!("/tmp/flightloop-bench-{id}.sock")
}

/// The echo peer.
pub fn peer(transport: &str, id: &str, core: usize, subscribers: usize) -> Result<()> {
    pin(core);
    let mut end: Box<dyn Endpoint> = match transport {
        "bus" => Box::new(bus_end(id, "peer", "pong", "ping", subscribers)?),
        "iceoryx2" => Box::new(raw_end(id, "pong", "ping")?),
        "uds" => Box::new(UdsEnd {
            s: UnixStream::connect(uds_path(id))?,
        }),
        t => bail!("unknown transport {t:?}"),
    };
    let start = now_ns();
    loop {
        if let Some(s) = end.poll()? {
            end.send(&s)?;
            if s.values[0] == STOP {
                return Ok(());
            }
        } else if now_ns() - start > 4 * PEER_TIMEOUT_NS {
            bail!("peer: no stop message within the time limit");
        }
    }
}

/// Round trips over `transport`; for the bus, `subscribers` readers on the ping topic in
/// all (the peer and `subscribers - 1` passive ones in this process: each send delivers to
/// every one).
pub fn measure(
    transport: &str,
    samples: usize,
    id: &str,
    subscribers: usize,
) -> Result<hdrhistogram::Histogram<u64>> {
    let path = uds_path(id);
    let listener = if transport == "uds" {
        let _ = std::fs::remove_file(&path);
        Some(UnixListener::bind(&path)?)
    } else {
        None
    };
    let (mut end, mut child): (Box<dyn Endpoint>, Child) = match transport {
        "bus" => {
            let e = bus_end(id, "measure", "ping", "pong", subscribers)?;
            (Box::new(e), spawn_peer(transport, id, subscribers)?)
        }
        "iceoryx2" => {
            let e = raw_end(id, "ping", "pong")?;
            (Box::new(e), spawn_peer(transport, id, 1)?)
        }
        _ => {
            let c = spawn_peer(transport, id, 1)?;
            let (s, _) = listener.as_ref().context("no listener")?.accept()?;
            (Box::new(UdsEnd { s }), c)
        }
    };
    let passive_bus = if transport == "bus" && subscribers > 1 {
        Some(Bus::new(id, "passive")?)
    } else {
        None
    };
    let mut passive = vec![];
    if let Some(b) = &passive_bus {
        for _ in 1..subscribers {
            passive.push(b.subscriber::<Synthetic>("ping", ping_qos(subscribers), u64::MAX)?);
        }
    }
    let mut h = new_histogram();
    let mut msg = Synthetic::default();
    for i in 0..(WARMUP + samples + 1) {
        msg.values[0] = if i == WARMUP + samples {
            STOP
        } else {
            i as f64
        };
        let t0 = now_ns();
        // Until the peer is connected, the first pings may go unheard: resend on timeout.
        loop {
            end.send(&msg)?;
            let sent = now_ns();
            let mut got = false;
            while now_ns() - sent < if i == 0 { 50_000_000 } else { PEER_TIMEOUT_NS } {
                if let Some(r) = end.poll()? {
                    if r.values[0] == msg.values[0] {
                        got = true;
                        break;
                    }
                }
            }
            if got {
                break;
            }
            if i != 0 || now_ns() - t0 > PEER_TIMEOUT_NS {
                bail!("{transport}: the peer stopped answering at round trip {i}");
            }
        }
        if i >= WARMUP && i < WARMUP + samples {
            h.saturating_record(now_ns() - t0);
        }
    }
    child.wait()?;
    if transport == "uds" {
        let _ = std::fs::remove_file(&path);
    }
    Ok(h)
}

/// Runs the IPC benchmark and writes `out`.
pub fn run(samples: usize, repeats: usize, out: &Path) -> Result<()> {
    pin(0);
    let mut series: Vec<Series> = TRANSPORTS
        .iter()
        .map(|t| Series {
            name: t.to_string(),
            repeats: vec![],
            all: Percentiles::default(),
        })
        .collect();
    let mut merged: Vec<_> = TRANSPORTS.iter().map(|_| new_histogram()).collect();
    for r in 0..repeats {
        for (k, t) in TRANSPORTS.iter().enumerate() {
            let id = format!("ipc{}-{r}-{t}", std::process::id());
            let h = measure(t, samples, &id, 1)?;
            series[k].repeats.push(Percentiles::of(&h));
            merged[k].add(&h).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    for (s, h) in series.iter_mut().zip(&merged) {
        s.all = Percentiles::of(h);
    }
    let (bus, raw, uds) = (
        series[0].all.clone(),
        series[1].all.clone(),
        series[2].all.clone(),
    );
    let per = |k: usize, f: fn(&Percentiles) -> u64| -> Vec<f64> {
        series[k].repeats.iter().map(|p| f(p) as f64).collect()
    };
    let paired_bus_p50 = crate::PairedRatio::of(&per(0, |p| p.p50), &per(1, |p| p.p50));
    let paired_bus_p99 = crate::PairedRatio::of(&per(0, |p| p.p99), &per(1, |p| p.p99));
    let result = IpcResult {
        bench: "ipc",
        machine: machine(),
        samples,
        payload_bytes: size_of::<Synthetic>(),
        ratio_bus_p50: ratio(bus.p50, raw.p50),
        ratio_bus_p99: ratio(bus.p99, raw.p99),
        ratio_uds_p50: ratio(uds.p50, raw.p50),
        paired_bus_p50,
        paired_bus_p99,
        goal: "bus / raw iceoryx2 p50 <= 1.1: the 95 % interval of the per-block ratio below it",
        series,
    };
    print_ipc(&result, repeats);
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    println!("wrote {}", out.display());
    let png = out.with_extension("png");
    let tagged: Vec<(&str, &hdrhistogram::Histogram<u64>)> =
        TRANSPORTS.iter().copied().zip(merged.iter()).collect();
    match flightloop_plot::percentile_png(&png, "IPC round trip", &tagged) {
        Ok(()) => println!("wrote {}", png.display()),
        Err(e) => println!("no plot: {e}"),
    }
    Ok(())
}

/// The IPC table: each transport's round trip, and the bus against raw iceoryx2.
fn print_ipc(r: &IpcResult, repeats: usize) {
    let samples = r.samples;
    let raw = &r.series[1].all;
    println!("IPC round trip, {} B sample, {samples} round trips x {repeats} repeats (interleaved), cores 0 <-> 1, busy-poll", r.payload_bytes);
    println!("{}", r.machine.time_base);
    println!(
        "| transport | p50 us | p99 us | p99.9 us | max us | p50 / iceoryx2 | p50 per repeat us |"
    );
    println!("|---|---|---|---|---|---|---|");
    for s in &r.series {
        let per: Vec<String> = s.repeats.iter().map(|p| us(p.p50)).collect();
        println!(
            "| {} | {} | {} | {} | {} | {:.2} | {} |",
            s.name,
            us(s.all.p50),
            us(s.all.p99),
            us(s.all.p999),
            us(s.all.max),
            ratio(s.all.p50, raw.p50),
            per.join(", ")
        );
    }
    println!(
        "bus / iceoryx2 merged: p50 {:.2}, p99 {:.2}",
        r.ratio_bus_p50, r.ratio_bus_p99
    );
    for (q, p) in [("p50", &r.paired_bus_p50), ("p99", &r.paired_bus_p99)] {
        if let Some(p) = p {
            println!(
                "bus / iceoryx2 per block pair {q}: median {:.3}, 95 % interval {:.3} .. {:.3} ({} pairs): goal <= 1.1 {}",
                p.median,
                p.lo,
                p.hi,
                p.n,
                p.verdict(1.1)
            );
        }
    }
}
