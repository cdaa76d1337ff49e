//! Steady-state releases do not reach malloc: counting allocators around 1000 releases of a
//! real loop process body (`run_node`: executive, iceoryx2 publish and receive, input
//! bookkeeping, stats snapshots every 100 ms and control-topic polling), including two
//! faults injected live into the loop's own ports in the middle of the window (taken from the
//! control topic, installed into idle slots, then acting on every sample and ledgered) and a
//! mission sent on its `mission/<loop>` topic (handed to the law at a release, logged).

use flightloop_runtime::alloc::{
    connect_counts, on_real_time_thread, release_phase_counts, RtAllocator,
};
use flightloop_runtime::bus::Qos;
use flightloop_runtime::clock::now_ns;
use flightloop_runtime::config::{self, KindInfo, PortDecl};
use flightloop_runtime::msg::{source_id, Control, ControlKind, Mission, Synthetic};
use flightloop_runtime::node::{
    control_qos, mission_topic, run_node, Loop, NodeContext, NodeError, NodeSpec, CONTROL_TOPIC,
};
use flightloop_runtime::periodic::Release;
use flightloop_runtime::port::{Publisher, Subscriber};
use std::alloc::{GlobalAlloc, Layout};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

// The allocator the flightloop binary runs loops on; it counts what reaches malloc during
// release phases. A second counter here, independent of it, counts every allocation call
// in the measured window, pool-served or not.
struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static WINDOW_START_NS: AtomicU64 = AtomicU64::new(0);
static WINDOW_END_NS: AtomicU64 = AtomicU64::new(0);
static INJECTOR_HEAP: AtomicU64 = AtomicU64::new(0);
static INJECTOR_CONNECT: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        // The interval-log writer thread encodes and writes off the real-time thread.
        if COUNTING.load(Ordering::Relaxed) && on_real_time_thread() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { RtAllocator.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { RtAllocator.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) && on_real_time_thread() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { RtAllocator.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const WARMUP: u64 = 100;
const COUNTED: u64 = 1000;

struct SelfLoop {
    out: Publisher<Synthetic>,
    out2: Publisher<Synthetic>,
    latest: Subscriber<Synthetic>,
    queue: Subscriber<Synthetic>,
    control: Publisher<Control>,
    mission_out: Publisher<Mission>,
    /// The mission the law flies (a fixed array, as a real law keeps it).
    mission: [f64; 6],
    missions: u32,
    /// The injector's publishers have connected (at release 10, or the first one after it
    /// when host noise skipped it).
    connected: bool,
    counted: u64,
}

/// A live fault request as `flightloop inject` sends it: kind index `kind` on `topic`.
fn live(fault_id: u32, kind: u32, topic: &str, side: u32, field: u32) -> Control {
    let mut c = Control {
        kind: ControlKind::FaultSpec as u32,
        fault_id,
        topic: source_id(topic),
        fault_kind: kind,
        side,
        target: 0,
        field,
        probability: 1.0,
        duration_ms: 300,
        ..Default::default()
    };
    c.header.origin_ns = now_ns();
    c
}

impl Loop for SelfLoop {
    fn flies_mission(&self) -> bool {
        true
    }
    fn set_mission(&mut self, ned: &[f64]) -> Result<(), &'static str> {
        if ned.len() != 6 {
            return Err("two waypoints");
        }
        self.mission.copy_from_slice(ned);
        self.missions += 1;
        Ok(())
    }
    fn mission_progress(&self) -> Option<(usize, usize)> {
        Some((0, 2))
    }
    fn counters(&self, out: &mut std::collections::BTreeMap<String, f64>) {
        out.insert("missions".into(), self.missions as f64);
        out.insert("mission_last_down".into(), self.mission[5]);
    }
    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        // Skipped releases (host noise) may jump over an index: compare, do not match.
        if rel.index >= WARMUP && self.counted == 0 {
            COUNTING.store(true, Ordering::SeqCst);
            WINDOW_START_NS.store(now_ns(), Ordering::SeqCst);
        }
        if COUNTING.load(Ordering::Relaxed) {
            self.counted += 1;
        }
        // Connects the control publisher to the loop's control subscriber (its first send
        // maps the peer's memory) before the counted window. In a real run this publisher is
        // in the `inject` process; here its connecting allocations are counted apart.
        if rel.index >= 10 && !self.connected {
            self.connected = true;
            let (h0, _) = release_phase_counts();
            let (c0, _) = connect_counts();
            self.control.publish(Control::default())?;
            // The mission publisher too (id 0: no mission, nothing applied).
            self.mission_out.publish(Mission::default())?;
            let (h1, _) = release_phase_counts();
            let (c1, _) = connect_counts();
            INJECTOR_HEAP.store(h1 - h0, Ordering::SeqCst);
            INJECTOR_CONNECT.store(c1 - c0, Ordering::SeqCst);
        }
        // Into the window: NaN in values[1] of topic b at the publisher, freeze on the
        // receiving side of topic a, both for 300 ms (the loop takes them from the control
        // topic at its next 100 ms snapshot).
        if self.counted == 100 {
            self.control.publish(live(0, 7, "b", 0, 1))?;
            self.control.publish(live(1, 5, "a", 1, 0))?;
        }
        // And a mission of two waypoints, taken before the next release.
        if self.counted == 500 {
            let mut m = Mission {
                id: 7,
                count: 2,
                ..Default::default()
            };
            m.waypoints[..6].copy_from_slice(&[1.0, 2.0, -3.0, 4.0, 5.0, -6.0]);
            self.mission_out.publish(m)?;
        }
        let mut s = Synthetic::default();
        s.values[0] = rel.index as f64;
        self.out.publish(s)?;
        self.out2.publish(s)?;
        let _ = self.latest.latest(now_ns())?;
        while self.queue.recv()?.is_some() {}
        if self.counted >= COUNTED && COUNTING.swap(false, Ordering::SeqCst) {
            WINDOW_END_NS.store(now_ns(), Ordering::SeqCst);
        }
        Ok(())
    }
}

fn build(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    Ok(Box::new(SelfLoop {
        out: ctx.output("out")?,
        out2: ctx.output("out2")?,
        latest: ctx.input("latest")?,
        queue: ctx.input("queue")?,
        control: ctx
            .bus
            .publisher::<Control>(CONTROL_TOPIC, control_qos(ctx.resolved))?,
        mission_out: ctx
            .bus
            .publisher::<Mission>(&mission_topic("selfloop"), Qos::latest())?,
        mission: [0.0; 6],
        missions: 0,
        connected: false,
        counted: 0,
    }))
}

#[test]
fn steady_state_releases_do_not_allocate() {
    let kind = KindInfo {
        params: &[],
        name: "test.self",
        description: "",
        inputs: vec![
            PortDecl {
                port: "latest",
                default_topic: "a",
                command: false,
                depth: 1,
                optional: false,
                msg: None,
            },
            PortDecl {
                port: "queue",
                default_topic: "b",
                command: false,
                depth: 8,
                optional: false,
                msg: None,
            },
        ],
        outputs: vec![
            PortDecl {
                port: "out",
                default_topic: "a",
                command: false,
                depth: 1,
                optional: false,
                msg: None,
            },
            PortDecl {
                port: "out2",
                default_topic: "b",
                command: false,
                depth: 1,
                optional: false,
                msg: None,
            },
        ],
    };
    let text = r#"
        [run]
        name = "noalloc"
        duration_s = 1.5
        fifo = false
        mlockall = false
        [[loop]]
        name = "selfloop"
        kind = "test.self"
        rate_hz = 1000
    "#;
    let set = config::parse(text, None).unwrap();
    let resolved = config::validate(set, std::slice::from_ref(&kind), 2, None).unwrap();
    let dir = std::env::temp_dir().join(format!("fl-noalloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let epoch = now_ns() + 100_000_000;
    let spec = NodeSpec {
        run_dir: dir.clone(),
        run_id: format!("noalloc{}", std::process::id()),
        loop_name: "selfloop".into(),
        epoch_ns: epoch,
        end_ns: epoch + 1_500_000_000,
    };
    let summary = run_node(&resolved, &kind, build, &spec).unwrap();
    assert!(
        !COUNTING.load(Ordering::SeqCst),
        "the counted window did not close"
    );
    // The window spanned 1000 releases (10 stats snapshots at 1 kHz).
    assert!(summary.releases > WARMUP + COUNTED);
    // The queue input really carried data through iceoryx2 during the window.
    assert!(summary.inputs[1].received >= COUNTED);
    // Nothing in the releases reached malloc: the injector's connecting (its publisher
    // mapping the loop's control subscriber, the subscriber mapping the publisher) allocated,
    // and was counted as reconnect allocations, not release allocations...
    assert_eq!(INJECTOR_HEAP.load(Ordering::SeqCst), 0);
    let injector = INJECTOR_CONNECT.load(Ordering::SeqCst);
    assert!(
        injector > 0,
        "the new publisher's connection allocated nothing"
    );
    assert_eq!(
        summary.counters["heap_allocs_in_releases"], 0.0,
        "{:?}",
        summary.counters
    );
    assert!(
        summary.counters["heap_allocs_in_reconnects"] >= injector as f64,
        "{:?}",
        summary.counters
    );
    // ... while the live faults acted: every sample of b in their window was NaN and dropped
    // by its reader, the frozen samples of a were seen as repeats, both ledgered.
    assert_eq!(summary.counters["fault.live_requests"], 2.0);
    assert_eq!(summary.counters["fault.live_refused"], 0.0);
    let nan = summary.faults.iter().find(|f| f.name == "live-0").unwrap();
    let freeze = summary.faults.iter().find(|f| f.name == "live-1").unwrap();
    assert_eq!((nan.kind.name(), nan.side.as_str()), ("nan", "publish"));
    assert_eq!(
        (freeze.kind.name(), freeze.side.as_str()),
        ("freeze", "receive")
    );
    assert!(
        nan.injected > 100 && freeze.injected > 100,
        "{nan:?} {freeze:?}"
    );
    assert_eq!(summary.inputs[1].non_finite, nan.injected);
    // ... and the mission reached the law once, and is in the loop's changes.
    assert_eq!(summary.counters["missions"], 1.0);
    assert_eq!(summary.counters["mission_last_down"], -6.0);
    assert!(summary
        .param_changes
        .iter()
        .any(|c| c.name == "mission (waypoints)" && c.new == 2.0 && c.result == "applied"));
    assert_eq!(summary.inputs[0].repeated, freeze.injected);
    // ... and iceoryx2's loans did allocate: one 48-byte block per publish, two publishes per
    // release, one per stats snapshot and one per live-parameter state (each once per 100
    // ms of the window, however long host stalls made it), the two live requests, the
    // mission and the live-parameter state published at once for it, all served by the
    // pool.
    let calls = ALLOCS.load(Ordering::SeqCst);
    let window_ns = WINDOW_END_NS.load(Ordering::SeqCst) - WINDOW_START_NS.load(Ordering::SeqCst);
    let periods = window_ns / 100_000_000;
    let expected = 2 * COUNTED + 2 + 2;
    assert!(
        calls >= expected + 2 * periods.saturating_sub(1) && calls <= expected + 2 * (periods + 1),
        "allocation calls in the window: {calls} (window {window_ns} ns)"
    );
    let (heap, pool) = release_phase_counts();
    assert_eq!(heap, 0);
    assert!(pool >= calls);
    std::fs::remove_dir_all(&dir).ok();
}
