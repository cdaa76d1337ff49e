//! Micro-benchmarks of the runtime's per-release overhead: publish + receive over iceoryx2
//! in one process, recording one cycle in the stats, one executive cycle without the sleep,
//! and each per-sample check a subscriber makes (checksum, finiteness, range, repeated
//! payload, sequence bookkeeping) and the connection check before each operation.

use criterion::{criterion_group, criterion_main, Criterion};
use flightloop_runtime::bus::{Bus, Qos};
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::config::Overrun;
use flightloop_runtime::fault::{Side, TopicFaults, LIVE_SLOTS};
use flightloop_runtime::msg::{checksum_of, Message, Synthetic};
use flightloop_runtime::periodic::{Executive, Schedule};
use flightloop_runtime::stats::new_histogram;
use flightloop_stack::msg::VehicleState;

/// One hop over the bus and over raw iceoryx2, its parts, and an empty poll.
fn transport(c: &mut Criterion) {
    flightloop_runtime::bus::quiet_iceoryx2();
    let run = format!("crit{}", std::process::id());
    let bus = Bus::new(&run, "bench").expect("bus");
    let mut tx = bus.publisher::<Synthetic>("x", Qos::latest()).expect("pub");
    let mut rx = bus
        .subscriber::<Synthetic>("x", Qos::latest(), u64::MAX)
        .expect("sub");
    c.bench_function("publish+latest (state sample, one process)", |b| {
        b.iter(|| {
            tx.publish(Synthetic::default()).expect("publish");
            rx.latest(now_ns()).expect("latest")
        })
    });
    // The same through raw iceoryx2 (the transport alone: what the bus is compared with).
    let node = iceoryx2::prelude::NodeBuilder::new()
        .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
        .create::<iceoryx2::prelude::ipc::Service>()
        .expect("node");
    let name: iceoryx2::prelude::ServiceName = format!("flightloop-crit/{run}/raw")
        .as_str()
        .try_into()
        .expect("name");
    let svc = node
        .service_builder(&name)
        .publish_subscribe::<Synthetic>()
        .history_size(4)
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .open_or_create()
        .expect("service");
    let raw_tx = svc.publisher_builder().create().expect("pub");
    let raw_rx = svc.subscriber_builder().create().expect("sub");
    c.bench_function("raw iceoryx2 send+receive (one process)", |b| {
        b.iter(|| {
            let l = raw_tx.loan_uninit().expect("loan");
            l.write_payload(Synthetic::default()).send().expect("send");
            raw_rx.receive().expect("receive").map(|s| *s.payload())
        })
    });
    // What one hop of `bench ipc` does on the bus: publish, then recv (queue read).
    // (A new payload each time, as in `bench ipc`: a repeated one is a detection.)
    let mut k = 0.0;
    let mut next = || {
        k += 1.0;
        let mut s = Synthetic::default();
        s.values[0] = k;
        s
    };
    let mut qtx = bus.publisher::<Synthetic>("q", Qos::queue(4)).expect("pub");
    let mut qrx = bus
        .subscriber::<Synthetic>("q", Qos::queue(4), u64::MAX)
        .expect("sub");
    c.bench_function("bus publish+recv (one process)", |b| {
        b.iter(|| {
            qtx.publish(next()).expect("publish");
            qrx.recv().expect("recv")
        })
    });
    c.bench_function("checksum (CRC-32 of the synthetic sample)", |b| {
        let s = next();
        b.iter(|| checksum_of(std::hint::black_box(&s)))
    });
    // An empty poll, what a busy-polling reader does between samples.
    c.bench_function("empty poll: bus recv", |b| {
        b.iter(|| qrx.recv().expect("recv"))
    });
    c.bench_function("empty poll: bus has_data", |b| b.iter(|| rx.has_data()));
    c.bench_function("empty poll: raw iceoryx2 receive", |b| {
        b.iter(|| raw_rx.receive().expect("receive").map(|s| *s.payload()))
    });
}

/// The two time bases of a run (runtime/src/clock.rs): `now_ns` on CLOCK_MONOTONIC, and on
/// the calibrated CPU counter where this machine qualifies; with the executive's per-release
/// bookkeeping without the sleep (three clock reads and the records) on each. (Before
/// 2026-12-24 the CLOCK_MONOTONIC pair was "clock read (now_ns)" and "executive cycle
/// without sleep".)
fn time_bases(c: &mut Criterion) {
    use flightloop_runtime::clock;
    let m = flightloop_runtime::machine::Machine::probe();
    let mut ex = Executive::new(Schedule {
        epoch_ns: now_ns(),
        phase_ns: 0,
        period_ns: 1_000_000,
        deadline_ns: 1_000_000,
        end_ns: u64::MAX,
        overrun: Overrun::Skip,
    });
    let mut cycle = |c: &mut Criterion, name: &str| {
        c.bench_function(name, |b| {
            b.iter(|| {
                let r = now_ns();
                let w = now_ns();
                let d = now_ns();
                ex.record(r.saturating_sub(20_000), w, d);
            })
        });
    };
    clock::install_monotonic();
    c.bench_function("time base: now_ns on CLOCK_MONOTONIC", |b| b.iter(now_ns));
    cycle(c, "time base: executive cycle on CLOCK_MONOTONIC");
    let tb = clock::for_run(
        clock::TimeBaseChoice::Auto,
        false,
        &m.counter_flags,
        m.clocksource.as_deref(),
    );
    if tb.calibration.is_some() {
        c.bench_function("time base: now_ns on the calibrated counter", |b| {
            b.iter(now_ns)
        });
        cycle(c, "time base: executive cycle on the calibrated counter");
    }
    clock::install_monotonic();
}

/// The hop with every port ready for live injection.
fn live_slots(c: &mut Criterion) {
    flightloop_runtime::bus::quiet_iceoryx2();
    let run = format!("crit{}", std::process::id());
    let bus = Bus::new(&run, "bench-live").expect("bus");
    // The same with both ports ready for live injection (fault::LIVE_SLOTS idle slots on
    // the publishing and the receiving side, as every port of a real-time run has) and a
    // range check on all 13 floats: the cost of being injectable when nothing is injected.
    let mut tx2 = bus.publisher::<Synthetic>("y", Qos::latest()).expect("pub");
    let mut rx2 = bus
        .subscriber::<Synthetic>("y", Qos::latest(), u64::MAX)
        .expect("sub");
    let idle = |side| {
        TopicFaults::<Synthetic>::new("y", &[], side, LIVE_SLOTS, 0, 1000.0, 1.0)
            .expect("faults")
            .expect("live slots")
    };
    tx2.set_faults(idle(Side::Publish));
    rx2.set_faults(idle(Side::Receive("bench")));
    rx2.set_limits(vec![(0, 13, -1e9, 1e9)]);
    c.bench_function(
        "publish+latest, idle live-fault slots both sides + range check",
        |b| {
            b.iter(|| {
                tx2.publish(Synthetic::default()).expect("publish");
                rx2.latest(now_ns()).expect("latest")
            })
        },
    );
}

/// The subscriber's per-sample checks, one by one.
fn checks(c: &mut Criterion) {
    // The subscriber's per-sample checks on the state sample (184 bytes): CRC-32 and
    // finite floats.
    let state = VehicleState {
        position_ned: [1.0, 2.0, -10.0],
        ..Default::default()
    };
    c.bench_function("checksum (CRC-32 of the state sample)", |b| {
        b.iter(|| checksum_of(std::hint::black_box(&state)))
    });
    c.bench_function("finite check (17 floats of the state sample)", |b| {
        b.iter(|| std::hint::black_box(&state).all_finite())
    });
    // The rest of a received sample's checks, one by one (issue 13's per-check table).
    let limits: Vec<(usize, usize, f64, f64)> = vec![(0, VehicleState::FLOAT_WORDS, -1e9, 1e9)];
    c.bench_function("range check (17 floats against limits)", |b| {
        b.iter(|| {
            let f = std::hint::black_box(&state).floats();
            limits
                .iter()
                .any(|&(a, n, lo, hi)| f[a..a + n].iter().any(|x| !(lo..=hi).contains(x)))
        })
    });
    let prev = state;
    c.bench_function("repeated-payload compare (17 floats, bit for bit)", |b| {
        b.iter(|| {
            std::hint::black_box(&prev)
                .floats()
                .iter()
                .zip(std::hint::black_box(&state).floats())
                .all(|(a, b)| a.to_bits() == b.to_bits())
        })
    });
    let mut st = flightloop_runtime::stats::InputStats::new("t");
    st.latest_value = true;
    st.producer_period_ns = 1_000_000;
    let mut seq = 0u64;
    c.bench_function("sequence bookkeeping (observe, with a read mark)", |b| {
        b.iter(|| {
            seq += 2;
            st.reading(seq * 1_000_000);
            st.observe(seq, seq * 1_000_000, seq * 1_000_000)
        })
    });
}

/// The bookkeeping around the transport: the connection check, the histogram, the executive.
fn bookkeeping(c: &mut Criterion) {
    flightloop_runtime::bus::quiet_iceoryx2();
    let run = format!("crit{}", std::process::id());
    let bus = Bus::new(&run, "bench-book").expect("bus");
    // The two iceoryx2 calls the bus adds per operation besides the transport's own: the
    // explicit connection check before a receive (nothing new to connect).
    let mut tx3 = bus.publisher::<Synthetic>("z", Qos::latest()).expect("pub");
    let mut rx3 = bus
        .subscriber::<Synthetic>("z", Qos::latest(), u64::MAX)
        .expect("sub");
    tx3.publish(Synthetic::default()).expect("publish");
    let conn = rx3.connector();
    c.bench_function("connection check (update_connections, no new peer)", |b| {
        b.iter(|| conn.connect())
    });
    let _ = rx3.latest(now_ns());
    let mut h = new_histogram();
    let mut v = 1u64;
    c.bench_function("histogram record", |b| {
        b.iter(|| {
            v = v.wrapping_mul(6364136223846793005).wrapping_add(1);
            h.saturating_record(v >> 44);
        })
    });
}

criterion_group!(
    benches,
    transport,
    live_slots,
    checks,
    bookkeeping,
    time_bases
);
criterion_main!(benches);
