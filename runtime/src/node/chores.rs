//! What a loop process does between releases, outside its law: every 100 ms a stats
//! snapshot, then the control topic (stop, live fault switches and live fault requests).
//! Real-time safe: no allocation, the snapshot and the requests are plain data.

use super::context::{detectors_for, watch_end, Ports};
use super::{control_qos, stats_topic, NodeError, CONTROL_TOPIC, SNAPSHOT_PERIOD_NS};
use crate::bus::{Bus, Qos};
use crate::config::{LoopConfig, Resolved};
use crate::fault::FaultParams;
use crate::msg::{Control, ControlKind, LoopStatsSnapshot};
use crate::periodic::{self, Release};
use crate::port::{Publisher, Subscriber};
use crate::stats;

pub(super) struct Chores<'a> {
    resolved: &'a Resolved,
    stats_pub: Publisher<LoopStatsSnapshot>,
    control: Subscriber<Control>,
    snap: LoopStatsSnapshot,
    /// When the next snapshot is due [ns, CLOCK_MONOTONIC]. In lockstep too: releases carry
    /// simulated time there, and a watcher (the progress bar, `flightloop top`) wants a
    /// snapshot every 100 ms of its own time, not of the simulation's.
    pub(super) next_snapshot: u64,
    lockstep: bool,
    /// A stop command (not a signal) ended the run.
    pub(super) stop_cmd: bool,
    /// Live fault requests the config did not declare, and those no port installed.
    pub(super) live_requests: u64,
    pub(super) live_refused: u64,
    /// Bit k: live request k was counted (`inject` sends each a few times).
    live_seen: u64,
    /// This loop's `source_id`.
    me: u32,
}

impl<'a> Chores<'a> {
    pub(super) fn new(
        bus: &Bus,
        resolved: &'a Resolved,
        lp: &LoopConfig,
    ) -> Result<Self, NodeError> {
        Ok(Self {
            resolved,
            stats_pub: bus.publisher(&stats_topic(&lp.name), Qos::latest())?,
            control: bus
                .subscriber(CONTROL_TOPIC, control_qos(resolved), u64::MAX)?
                .multi_source(),
            snap: LoopStatsSnapshot::default(),
            next_snapshot: u64::MAX,
            lockstep: resolved.set.run.lockstep,
            stop_cmd: false,
            live_requests: 0,
            live_refused: 0,
            live_seen: 0,
            me: crate::msg::source_id(&lp.name),
        })
    }

    pub(super) fn connect(&self) {
        self.stats_pub.connector().connect();
        self.control.connector().connect();
    }

    /// After release `rel`: the snapshot and the control topic when a snapshot is due.
    pub(super) fn after(&mut self, rel: &Release, st: &stats::LoopStats, ports: &Ports) {
        let now = match self.lockstep {
            true => crate::clock::now_ns(),
            false => rel.wake_ns,
        };
        if now < self.next_snapshot {
            return;
        }
        self.next_snapshot = match self.lockstep {
            // Wall-clock periods: not a backlog of them after a slow stretch.
            true => now + SNAPSHOT_PERIOD_NS,
            false => self.next_snapshot + SNAPSHOT_PERIOD_NS,
        };
        fill_snapshot(&mut self.snap, st, ports);
        self.snap.faults_injected = ports.injected();
        // The snapshot says the loop flies its failsafe when its last output says so.
        self.snap.header.flags = match ports.failsafe() {
            true => crate::msg::FLAG_VALID | crate::msg::FLAG_FAILSAFE,
            false => crate::msg::FLAG_VALID,
        };
        // A failed snapshot is not worth stopping a control loop for.
        let _ = self.stats_pub.publish(self.snap);
        while let Ok(Some(c)) = self.control.recv() {
            self.handle(&c, ports);
        }
    }

    fn handle(&mut self, c: &Control, ports: &Ports) {
        let n_config = self.resolved.set.faults.len();
        match c.control_kind() {
            ControlKind::Stop => {
                self.stop_cmd = true;
                periodic::request_stop();
            }
            // Live injection: from the request's origin stamp, for duration_ms.
            ControlKind::FaultOn => {
                let (start, end) = window(c);
                for arm in &ports.arms {
                    arm(c.fault_id as usize, start, end);
                }
                let delay_ns = self
                    .resolved
                    .set
                    .faults
                    .get(c.fault_id as usize)
                    .map_or(0.0, |f| {
                        (f.delay_ms.unwrap_or(0.0) + f.jitter_ms.unwrap_or(0.0)) * 1e6
                    }) as u64;
                for i in &ports.inputs {
                    i.borrow_mut().restart_watch(
                        c.fault_id as usize,
                        start,
                        watch_end(end, delay_ns),
                    );
                }
            }
            ControlKind::FaultOff => {
                for arm in &ports.arms {
                    arm(c.fault_id as usize, 0, 0);
                }
            }
            // A live fault the config did not declare: into a spare slot of the ports
            // it is for (the request names topic, side and reader).
            ControlKind::FaultSpec if (c.fault_id as usize) >= n_config => {
                self.install_live(c, ports, c.fault_id as usize - n_config)
            }
            ControlKind::FaultSpec => {}
            // Parameter changes: the loop's tuner reads them before each release.
            ControlKind::ParamSet | ControlKind::None => {}
        }
    }

    /// Live request `k` (the run's k-th live fault): installed where it belongs and
    /// watched by the inputs it reaches.
    fn install_live(&mut self, c: &Control, ports: &Ports, k: usize) {
        let (start, end) = window(c);
        let params = FaultParams::of_control(c);
        let mut installed = false;
        if let Ok(p) = &params {
            for live in &ports.lives {
                installed |= live(c, p, start, end);
            }
        }
        // `inject` sends each request a few times: count it once.
        let bit = 1u64 << (k % 64);
        if self.live_seen & bit == 0 {
            self.live_seen |= bit;
            self.live_requests += 1;
            if !installed {
                self.live_refused += 1;
            }
        }
        // A request of no known kind installs nowhere: refused, not watched.
        let Ok(params) = params else { return };
        let reaches_me = c.side == 0 || c.target == 0 || c.target == self.me;
        for (i, w) in ports.inputs.iter().zip(&ports.watches) {
            if w.topic == c.topic && reaches_me {
                let d = detectors_for(params.kind, params.field, &w.limits);
                let to = watch_end(end, params.delay_ns + params.jitter_ns);
                i.borrow_mut().rewatch(c.fault_id as usize, d, start, to);
            }
        }
    }
}

/// A live request's window [ns]: from its origin stamp, for its duration.
fn window(c: &Control) -> (u64, u64) {
    let start = c.header.origin_ns;
    (
        start,
        start.saturating_add(c.duration_ms as u64 * 1_000_000),
    )
}

fn fill_snapshot(snap: &mut LoopStatsSnapshot, st: &stats::LoopStats, ports: &Ports) {
    let q = |h: &hdrhistogram::Histogram<u64>| {
        if h.is_empty() {
            [0; 3]
        } else {
            [h.value_at_quantile(0.5), h.value_at_quantile(0.99), h.max()]
        }
    };
    snap.releases = st.releases;
    snap.skipped = st.skipped;
    snap.deadline_misses = st.deadline_misses;
    snap.wakeup_lateness_ns = q(&st.wakeup_lateness);
    snap.execution_ns = q(&st.execution);
    snap.response_ns = q(&st.response);
    snap.input_faults = [0; 8];
    for i in &ports.inputs {
        for (a, c) in snap.input_faults.iter_mut().zip(i.borrow().counts()) {
            *a += c;
        }
    }
}
