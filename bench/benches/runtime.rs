//! Micro-benchmarks of the runtime's per-release overhead: publish + receive over iceoryx2
//! in one process, recording one cycle in the stats, one executive cycle without the sleep,
//! and each per-sample check a subscriber makes (checksum, finiteness, range, repeated
//! payload, sequence bookkeeping) and the connection check before each operation.

use criterion::{criterion_group, criterion_main, Criterion};
use flightloop_runtime::bus::{Bus, Qos};
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::config::Overrun;
use flightloop_runtime::fault::{Side, TopicFaults, LIVE_SLOTS};
use flightloop_runtime::msg::{checksum_of, Message, Synthetic, VehicleState};
use flightloop_runtime::periodic::{Executive, Schedule};
use flightloop_runtime::stats::new_histogram;

fn bench(c: &mut Criterion) {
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
    let mut ex = Executive::new(Schedule {
        epoch_ns: 0,
        phase_ns: 0,
        period_ns: 1_000_000,
        deadline_ns: 1_000_000,
        end_ns: u64::MAX,
        overrun: Overrun::Skip,
    });
    c.bench_function(
        "executive cycle without sleep (clock reads + record)",
        |b| {
            b.iter(|| {
                let r = now_ns();
                let w = now_ns();
                let d = now_ns();
                ex.record(r.saturating_sub(20_000), w, d);
            })
        },
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
