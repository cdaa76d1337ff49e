//! The bus over real iceoryx2 shared memory, inside one process with several nodes (each
//! `Bus` is its own iceoryx2 node, as each loop process is).

use flightloop_runtime::bus::{Bus, BusError, OpenError, Qos};
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::message;
use flightloop_runtime::msg::{Header, Message, Synthetic, ZeroCopySend};

// Samples of the flight types' shapes: the flight types themselves are the stack's
// (flightloop_stack::msg), and the runtime knows nothing of flight.

/// The plant's state, as far as the bus sees it: a header and 17 floats.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.test.State.v3")]
struct State {
    header: Header,
    position_ned: [f64; 3],
    velocity_ned: [f64; 3],
    attitude: [f64; 4],
    rates_body: [f64; 3],
    specific_force_body: [f64; 3],
    sim_time_s: f64,
}
message!(
    State,
    "State",
    48 + 17 * 8,
    [
        ("position_ned", 3),
        ("velocity_ned", 3),
        ("attitude", 4),
        ("rates_body", 3),
        ("specific_force_body", 3),
        ("sim_time_s", 1)
    ],
    limits[("attitude", -1.0, 1.0)]
);

/// An attitude setpoint's shape: another type, for the refusals of a mismatched topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.test.Setpoint.v3")]
struct Setpoint {
    header: Header,
    attitude: [f64; 4],
    rates_ff: [f64; 3],
    thrust: f64,
}
message!(
    Setpoint,
    "Setpoint",
    48 + 8 * 8,
    [("attitude", 4), ("rates_ff", 3), ("thrust", 1)]
);

fn run_id(tag: &str) -> String {
    format!("t{}-{tag}", std::process::id())
}

#[test]
fn publisher_fills_the_header_and_latest_counts_superseded_samples_exactly() {
    let id = run_id("latest");
    let a = Bus::new(&id, "producer").unwrap();
    let b = Bus::new(&id, "consumer").unwrap();
    let mut tx = a.publisher::<State>("state", Qos::latest()).unwrap();
    let mut rx = b
        .subscriber::<State>("state", Qos::latest(), 1_000_000_000)
        .unwrap();
    assert!(rx.latest(now_ns()).unwrap().is_none());
    // 10 reads, each after 7 new samples: the latest-value topic keeps only the newest, so
    // every read skips exactly 6 sequence numbers.
    for read in 0..10u64 {
        for _ in 0..7 {
            let s = State {
                sim_time_s: read as f64,
                ..Default::default()
            };
            tx.publish(s).unwrap();
        }
        let r = rx.latest(now_ns()).unwrap().unwrap();
        assert!(r.fresh);
        assert_eq!(r.sample.header.seq, 7 * (read + 1));
        assert_eq!(r.sample.header.source, a.source());
        assert!(r.sample.header.stamp_ns > 0);
        assert_eq!(r.sample.header.origin_ns, r.sample.header.stamp_ns);
    }
    // A read with nothing new returns the same sample, not fresh.
    let again = rx.latest(now_ns()).unwrap().unwrap();
    assert!(!again.fresh);
    assert_eq!(again.sample.header.seq, 70);
    let st = rx.stats();
    let st = st.borrow();
    assert_eq!(st.received, 10);
    assert_eq!(st.first_seq, 7);
    // Holes between 7, 14, ..., 70: 9 reads after the first, 6 missing each, every one
    // published after a read and replaced before the next: superseded, none lost.
    assert_eq!(st.gaps, 9 * 6);
    assert_eq!((st.superseded, st.lost), (9 * 6, 0));
    assert_eq!((st.duplicates, st.reordered), (0, 0));
    assert_eq!(st.no_new_data, 1);
    assert_eq!(st.age.len(), 11);
}

#[test]
fn queue_topic_delivers_every_sample_in_order_and_a_late_joiner_gets_history() {
    let id = run_id("queue");
    let a = Bus::new(&id, "p").unwrap();
    let mut tx = a.publisher::<Synthetic>("q", Qos::queue(16)).unwrap();
    for i in 0..5 {
        let mut s = Synthetic::default();
        s.values[0] = i as f64;
        tx.publish(s).unwrap();
    }
    // Joined after the five samples: iceoryx2 hands the history over when the publisher
    // next sends (it connects new subscribers then), so the sixth brings all six.
    let b = Bus::new(&id, "c").unwrap();
    let mut rx = b
        .subscriber::<Synthetic>("q", Qos::queue(16), u64::MAX)
        .unwrap();
    tx.publish(Synthetic::default()).unwrap();
    let mut seqs = vec![];
    while let Some(s) = rx.recv().unwrap() {
        seqs.push(s.header.seq);
    }
    assert_eq!(seqs, vec![1, 2, 3, 4, 5, 6]);
    assert_eq!(rx.stats().borrow().gaps, 0);
}

#[test]
fn origin_is_propagated_when_set() {
    let id = run_id("origin");
    let a = Bus::new(&id, "p").unwrap();
    let mut tx = a.publisher::<Synthetic>("o", Qos::latest()).unwrap();
    let mut rx = a
        .subscriber::<Synthetic>("o", Qos::latest(), u64::MAX)
        .unwrap();
    let mut s = Synthetic::default();
    s.header.origin_ns = 12345;
    tx.publish(s).unwrap();
    let r = rx.latest(now_ns()).unwrap().unwrap();
    assert_eq!(r.sample.header.origin_ns, 12345);
}

#[test]
fn a_second_publisher_on_a_command_topic_is_refused() {
    let id = run_id("cmd");
    let a = Bus::new(&id, "attitude").unwrap();
    let stray = Bus::new(&id, "stray").unwrap();
    let qos = Qos::latest().command();
    let _first = a.publisher::<Setpoint>("actuators", qos).unwrap();
    let err = match stray.publisher::<Setpoint>("actuators", qos) {
        Ok(_) => panic!("second publisher accepted"),
        Err(e) => e,
    };
    assert!(
        matches!(err, BusError::Open(OpenError::CommandTopicTaken { .. })),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("\"actuators\"") && msg.contains("second publisher is refused"),
        "{msg}"
    );
    // A non-command topic admits several.
    let _p1 = a.publisher::<Setpoint>("free", Qos::latest()).unwrap();
    let _p2 = stray.publisher::<Setpoint>("free", Qos::latest()).unwrap();
}

#[test]
fn a_peer_with_another_sample_type_is_refused_readably() {
    let id = run_id("layout");
    let a = Bus::new(&id, "a").unwrap();
    let b = Bus::new(&id, "b").unwrap();
    let _tx = a.publisher::<State>("state", Qos::latest()).unwrap();
    let err = match b.subscriber::<Synthetic>("state", Qos::latest(), u64::MAX) {
        Ok(_) => panic!("mismatching type accepted"),
        Err(e) => e,
    };
    assert!(
        matches!(err, BusError::Open(OpenError::LayoutMismatch { .. })),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(Synthetic::NAME) && msg.contains("rebuild every process"),
        "{msg}"
    );
}

#[test]
fn mismatching_qos_is_named() {
    let id = run_id("qos");
    let a = Bus::new(&id, "a").unwrap();
    let _tx = a.publisher::<Synthetic>("t", Qos::latest()).unwrap();
    let err = match a.subscriber::<Synthetic>("t", Qos::queue(8), u64::MAX) {
        Ok(_) => panic!("deeper queue accepted on a latest-value topic"),
        Err(e) => e,
    };
    assert!(
        matches!(err, BusError::Open(OpenError::QosMismatch { .. })),
        "{err:?}"
    );
}

#[test]
fn shared_memory_is_owner_only_and_runs_are_kept_apart() {
    use std::os::unix::fs::PermissionsExt;
    let before: std::collections::BTreeSet<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    let id = run_id("perm");
    let a = Bus::new(&id, "producer").unwrap();
    let mut tx = a.publisher::<State>("state", Qos::latest()).unwrap();
    tx.publish(State::default()).unwrap();
    let created: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| !before.contains(p))
        .collect();
    assert!(!created.is_empty(), "the publisher made shared memory");
    for p in &created {
        let mode = std::fs::metadata(p).unwrap().permissions().mode();
        assert_eq!(
            mode & 0o077,
            0,
            "{} is mode {:o}",
            p.display(),
            mode & 0o777
        );
    }
    // Another run's process, same topic name: it sees nothing of this run.
    let other = Bus::new(&run_id("perm-other"), "reader").unwrap();
    let mut rx = other
        .subscriber::<State>("state", Qos::latest(), u64::MAX)
        .unwrap();
    tx.publish(State::default()).unwrap();
    assert!(rx.latest(now_ns()).unwrap().is_none());
}

#[test]
fn a_sample_missing_at_a_read_that_should_have_had_it_is_lost() {
    use flightloop_runtime::fault::{FaultConfig, FaultKind, FaultParams, Side, TopicFaults};
    let id = run_id("lost");
    let a = Bus::new(&id, "producer").unwrap();
    let b = Bus::new(&id, "consumer").unwrap();
    let mut tx = a.publisher::<State>("state", Qos::latest()).unwrap();
    let mut rx = b
        .subscriber::<State>("state", Qos::latest(), 1_000_000_000)
        .unwrap();
    // A 50 Hz producer: one sample per 20 ms at most, with a live fault slot.
    rx.set_producer_period(20_000_000);
    let slots = TopicFaults::<State>::new("state", &[], Side::Publish, 1, 0, 50.0, 10.0)
        .unwrap()
        .unwrap();
    let faults = tx.set_faults(slots);
    let drop = FaultParams::of(
        &FaultConfig {
            kind: FaultKind::Drop,
            topic: Some("state".into()),
            ..Default::default()
        },
        0,
    )
    .unwrap();
    tx.publish(State::default()).unwrap();
    assert_eq!(rx.latest(now_ns()).unwrap().unwrap().sample.header.seq, 1);
    // Seq 2 is dropped by the fault while the reader keeps reading: its reads find nothing
    // newer than 1 for 50 ms ...
    assert!(faults.borrow_mut().install(0, &drop, 0, u64::MAX));
    tx.publish(State::default()).unwrap();
    assert!(
        faults.borrow_mut().install(0, &drop, 0, 0),
        "the window closed"
    );
    std::thread::sleep(std::time::Duration::from_millis(50));
    assert!(!rx.latest(now_ns()).unwrap().unwrap().fresh);
    // ... then seq 3 arrives, announcing that one sample was swallowed before it: 2 was
    // stamped at least one period (20 ms) before 3, so before the empty read, which should
    // have returned it: lost, not superseded.
    tx.publish(State::default()).unwrap();
    let got = rx.latest(now_ns()).unwrap().unwrap().sample;
    assert_eq!(got.header.seq, 3);
    assert_eq!(flightloop_runtime::msg::swallowed_before(&got.header), 1);
    {
        let st = rx.stats();
        let st = st.borrow();
        assert_eq!((st.gaps, st.lost, st.superseded), (1, 1, 0));
    }
    // A sample missing without an announcement was sent and superseded, however its stamp
    // looks against the reads (the publisher preempted between its stamp and its send):
    // seq 4 stamped now, the reader reads, then 4 and 5 are sent.
    let stamp = now_ns();
    std::thread::sleep(std::time::Duration::from_millis(30));
    assert!(!rx.latest(now_ns()).unwrap().unwrap().fresh);
    tx.publish_at(State::default(), stamp).unwrap();
    tx.publish(State::default()).unwrap();
    assert_eq!(rx.latest(now_ns()).unwrap().unwrap().sample.header.seq, 5);
    {
        let st = rx.stats();
        let st = st.borrow();
        assert_eq!((st.gaps, st.lost, st.superseded), (2, 1, 1));
    }
    // Three samples between two reads, 50 ms after the last: 6 and 7 were stamped at most 20
    // and 40 ms before 8, after that read: superseded, never any read's latest.
    std::thread::sleep(std::time::Duration::from_millis(50));
    for _ in 0..3 {
        tx.publish(State::default()).unwrap();
    }
    assert_eq!(rx.latest(now_ns()).unwrap().unwrap().sample.header.seq, 8);
    let st = rx.stats();
    let st = st.borrow();
    assert_eq!((st.gaps, st.lost, st.superseded), (4, 1, 3));
}

/// The data-triggered wait (periodic.rs) blocks in `ppoll` on the listener's socket and drains
/// the event only after the release it woke for. That is only safe if the poll is
/// level-triggered and a drain reports every event that came before it: then an event that
/// comes during a release is either still pending (the next poll returns at once) or reported
/// by the drain, and no wake-up is lost.
#[test]
fn the_event_poll_is_level_triggered_and_a_drain_reports_what_came_before_it() {
    use flightloop_runtime::periodic::poll_readable;
    let bus = Bus::new(&format!("pollev{}", std::process::id()), "t").unwrap();
    let mut tx = bus
        .publisher::<Synthetic>("trigger", Qos::latest().notify())
        .unwrap();
    let listener = bus.listener("trigger").unwrap();
    // Nothing sent: the poll ends at its timeout without an event.
    assert!(!poll_readable(&listener, 2_000_000));
    tx.publish(Synthetic::default()).unwrap();
    assert!(poll_readable(&listener, 1_000_000_000));
    // Not drained: the same event is still there for a second poll.
    assert!(poll_readable(&listener, 1_000_000_000));
    // A second sample during the "release", then the drain: it reports what came.
    tx.publish(Synthetic::default()).unwrap();
    let mut got = 0;
    listener.try_wait(|_| got += 1).unwrap();
    assert!(got >= 1);
    // Drained: the poll waits again (until its timeout here).
    assert!(!poll_readable(&listener, 2_000_000));
    // An event after the drain wakes the poll.
    tx.publish(Synthetic::default()).unwrap();
    assert!(poll_readable(&listener, 1_000_000_000));
}
