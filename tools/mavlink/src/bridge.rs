//! The MAVLink bridge (`[mavlink]` in a loop set): a ground station such as QGroundControl
//! sees the vehicle, reads and sets its live parameters and injects failures.
//!
//! It is a process of its own (`flightloop mavlink-bridge --run DIR`, started by the
//! supervisor before the loops, like the recorder), at normal priority and niced behind the
//! SCHED_FIFO loops: it reads the run's topics as one more subscriber and a loop never waits
//! for it. Telemetry is timed by the samples' own clock (simulated time in lockstep), so a
//! lockstep run streams the same messages per simulated second as a real-time one.
//!
//! Who may command: the socket binds to `[mavlink] bind` (loopback by default). PARAM_SET and
//! COMMAND_LONG are acted on only from a system in `allowed_systems`; with a `signing_key`
//! every incoming packet must carry a valid MAVLink 2 signature with a fresh timestamp.
//! Anything refused is counted by reason (`mavlink.json`, the report's MAVLink section);
//! every accepted command is in the run's ledger (a parameter change as the loop's `param`
//! row, a failure as the injected fault).

pub mod failure;
pub mod frame;
pub mod mission;
pub mod params;
pub mod telemetry;

use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::Message as _;
use mavlink::MessageData as _;

use crate::config::{parse_key, BridgeLatency, BridgeReport, MavlinkConfig};
use flightloop_runtime::bus::{Bus, BusError, Qos, Receiver};
use flightloop_runtime::config::Resolved;
use flightloop_runtime::msg::{
    param_refusal, source_id, Control, ControlKind, LoopStatsSnapshot, Mission, ParamState,
    FLAG_FAILSAFE, MAVLINK_REQUEST, MAX_MISSION,
};
use flightloop_runtime::port::Publisher;
use flightloop_runtime::{clock, node, supervisor};
use flightloop_stack::msg::{ActuatorCommand, Sensors, VehicleState};

use frame::Signing;
use params::LiveParam;
use telemetry::{Home, VehicleType};

/// The bridge's component id (MAV_COMP_ID_AUTOPILOT1).
const COMPONENT: u8 = 1;
/// Nice value (behind every process of normal priority).
const NICE: libc::c_int = 10;
/// The longest wait of a pass for a datagram [ns]: the bridge wakes at least 100 times a
/// second. In real time it wakes sooner when a message is due (`flightloop_runtime::wake`):
/// the pass bounds the heartbeat's and the answers' delay. A fixed 1 ms pass (1000 wake-ups
/// a second) raised the plant's wake-up lateness p99 from 101 to 141 us and its deadline
/// misses from 61 to 232 in five 20 s runs (bench/mavlink_ab.sh).
const PASS_NS: u64 = 10_000_000;
/// The same in lockstep, where no loop's timing is at stake and simulated time runs 20 to 30
/// times faster than the wall clock: a 10 ms pass let 200 to 300 state samples pile up, and a
/// bridge descheduled for two passes lost what passed its 512-sample buffer
/// (`bus::RECORD_BUFFER`; seen once in tests/mavlink.rs as 141 of 160 ATTITUDE messages).
const LOCKSTEP_PASS_NS: u64 = 1_000_000;
/// In real time the bridge wakes this long after the state sample a message is due at
/// should have come [ns] (`flightloop_runtime::wake::Arrivals`): the spread of the plant's
/// stamps around their phase (its wake-up lateness and response, tens of microseconds here)
/// and the bridge's own wake-up lateness (it runs at nice 10, with the default timer slack),
/// with room; ground stations do not need it sooner.
const WAKE_MARGIN_NS: u64 = 100_000;
/// How soon it looks again when that sample is not there yet [ns].
const WAKE_RETRY_NS: u64 = 100_000;
/// How long a parameter change may wait for the loop's answer.
const PARAM_TIMEOUT: Duration = Duration::from_secs(5);
/// Sensors older than this (by the state's clock) make SYS_STATUS report them unhealthy.
const SENSORS_FRESH_NS: u64 = 200_000_000;
/// Sensor samples at most kept ahead of the state (seconds of them at the plant's rate).
const SENSORS_AHEAD: usize = 8192;
/// Most STATUSTEXTs about one loop's detected faults per second.
const FAULT_TEXT_PERIOD_NS: u64 = 1_000_000_000;
/// Names of `LoopStatsSnapshot::input_faults`.
const DETECT_NAMES: [&str; 8] = [
    "lost",
    "duplicated",
    "reordered",
    "stale",
    "corrupted",
    "non-finite",
    "repeated",
    "out-of-range",
];

/// The vehicle type a run flies: the config's, else its plant's vehicle.
fn vehicle_type(r: &Resolved, cfg: &MavlinkConfig) -> VehicleType {
    let named = cfg.vehicle.clone().or_else(|| {
        // The plant that publishes the state this system reports.
        let publishes = |l: &&flightloop_runtime::config::LoopConfig| {
            l.outputs.get("state").unwrap_or(&"state".to_string()) == &cfg.state_topic
        };
        let plant = r
            .set
            .loops
            .iter()
            .filter(|l| l.kind == "plant")
            .find(publishes)?;
        let v = plant.params.get("vehicle")?.as_str()?.to_string();
        match flightloop_plant::vehicle::Vehicle::load(&v).ok()? {
            flightloop_plant::vehicle::Vehicle::FixedWing(_) => Some("fixedwing".into()),
            flightloop_plant::vehicle::Vehicle::Quadrotor(_) => Some("quadrotor".into()),
        }
    });
    match named.as_deref() {
        Some("fixedwing") => VehicleType::FixedWing,
        _ => VehicleType::Quadrotor,
    }
}

/// A parameter change waiting for the loop's answer.
struct PendingSet {
    param: usize,
    request: u64,
    control: Control,
    sent: Instant,
    until: Instant,
    peer: SocketAddr,
}

/// What an injection thread says.
struct Injected {
    result: Result<String, String>,
    peer: SocketAddr,
}

/// A loop's stats as last seen, for STATUSTEXT about what it detected.
#[derive(Default, Clone)]
struct Watched {
    faults: [u64; 8],
    misses: u64,
    last_text_ns: u64,
    /// The loop's last snapshot said it flies its failsafe.
    failsafe: bool,
}

/// A telemetry message's schedule on the samples' clock.
struct Stream {
    name: &'static str,
    /// Its MAVLink message id.
    id: u32,
    /// 0: off.
    period_ns: u64,
    /// The configured period (`[mavlink] rates`, else `DEFAULT_RATES`), restored by
    /// MAV_CMD_SET_MESSAGE_INTERVAL with interval 0.
    default_ns: u64,
    next_ns: u64,
}

/// The period [ns] of a rate [Hz] (0: off).
fn period_of(hz: f64) -> u64 {
    if hz > 0.0 {
        (1e9 / hz) as u64
    } else {
        0
    }
}

/// A lockstep run's hold on the master: the bridge has read its topics up to `tick`, so
/// the master does not run further ahead than the bridge's buffers hold (as for the
/// recorder). Detached when dropped, on every way out.
struct Tap {
    bells: flightloop_runtime::lockstep::bells::Bells,
    slot: usize,
    /// The newest lockstep tick of a sample read.
    tick: u64,
}

impl Drop for Tap {
    fn drop(&mut self) {
        self.bells.detach(self.slot);
    }
}

struct Bridge {
    run: PathBuf,
    /// Lockstep: this bridge's tap on the master (`bells::tap`), None in real time.
    tap: Option<Tap>,
    /// Its summary file in the run directory (`config::summary_file`).
    file: String,
    cfg: MavlinkConfig,
    vehicle: VehicleType,
    home: Home,
    lockstep: bool,
    socket: UdpSocket,
    signing: Option<Signing>,
    peers: Vec<SocketAddr>,
    seq: u8,
    buf: Vec<u8>,
    state_rx: Receiver<VehicleState>,
    sensors_rx: Receiver<Sensors>,
    actuators_rx: Receiver<ActuatorCommand>,
    param_rx: Vec<(String, Receiver<ParamState>)>,
    stats_rx: Vec<(String, Receiver<LoopStatsSnapshot>)>,
    control: Publisher<Control>,
    state: Option<VehicleState>,
    sensors: Option<Sensors>,
    /// Sensor samples read ahead of the state being sent: a state's telemetry uses the
    /// newest sensor sample of its own time or before (in a lockstep run the bridge may
    /// read seconds of both topics at once).
    sensors_ahead: std::collections::VecDeque<Sensors>,
    /// The last sensor sample that carried a new GPS fix.
    gps_fix: Option<Sensors>,
    actuators: Option<ActuatorCommand>,
    param_state: BTreeMap<String, ParamState>,
    watched: BTreeMap<String, Watched>,
    failsafe: bool,
    params: Vec<LiveParam>,
    pending: Vec<PendingSet>,
    /// Parameter reads (one index, or all) waiting for the loops' first live values.
    waiting_reads: Vec<(Option<usize>, SocketAddr, Instant)>,
    injected_tx: mpsc::Sender<Injected>,
    injected_rx: mpsc::Receiver<Injected>,
    streams: Vec<Stream>,
    /// When the last HEARTBEAT went out, and the (armed, failsafe) it said.
    last_heartbeat: Option<(Instant, bool, bool)>,
    /// The loop missions go to, its topic, and the mission it flies (the config's
    /// waypoints until one is uploaded).
    mission_loop: Option<String>,
    mission_tx: Option<Publisher<Mission>>,
    flown: Vec<[f64; 3]>,
    upload: Option<mission::Upload>,
    /// A complete upload sent to the loop, until it says it flies it.
    sent_mission: Option<(Mission, mission::Upload, Instant, Instant)>,
    t0: Instant,
    report: BridgeReport,
    latency: hdrhistogram::Histogram<u64>,
    /// When the state samples arrive: in real time the bridge wakes when the one the next
    /// message is due at should be there.
    arrivals: flightloop_runtime::wake::Arrivals,
}

/// `flightloop mavlink-bridge --run DIR`: bridges the run until its standard input closes
/// (the supervisor closes it when the loops have ended), then writes `mavlink.json`.
/// The tap of the bridge of `vehicle` on a lockstep run's master (`bells::tap`: 0 for the
/// table's own vehicle, 1 + its place among `[mavlink.vehicles]` for another), attached.
/// None past the last tap: that bridge then reads without holding the master, and may miss
/// samples when it falls behind by more than its buffer.
fn tap(run: &Path, r: &Resolved, vehicle: Option<&str>) -> Result<Option<Tap>> {
    use flightloop_runtime::lockstep::bells;
    let j = match vehicle {
        None => 0,
        Some(v) => {
            let m = crate::config::of(&r.set).ok().flatten();
            1 + m
                .and_then(|m| m.vehicles.keys().position(|k| k == v))
                .unwrap_or(bells::TAPS)
        }
    };
    if j >= bells::TAPS {
        eprintln!(
            "flightloop mavlink-bridge: more than {} bridges; {vehicle:?} does not hold lockstep back",
            bells::TAPS
        );
        return Ok(None);
    }
    let bells =
        bells::Bells::open(run, r.set.loops.len()).context("cannot map the lockstep bells")?;
    let slot = bells::tap(r.set.loops.len(), j);
    bells.set_read(slot, 0);
    Ok(Some(Tap {
        bells,
        slot,
        tick: 0,
    }))
}

pub fn bridge(run: &Path, vehicle: Option<&str>) -> Result<()> {
    // SAFETY: setting a signal disposition and this process's nice value.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
        libc::setpriority(libc::PRIO_PROCESS, 0, NICE);
    }
    let resolved = flightloop_runtime::registry::run_config(run)?;
    let cfg = crate::config::of(&resolved.set)
        .map_err(anyhow::Error::msg)?
        .context("the run's config has no [mavlink] table")?;
    let owned = |v: &str| flightloop_runtime::config::loops_of_vehicle(&resolved.set, v);
    let cfg = match vehicle {
        Some(v) => cfg
            .for_vehicle(v, owned)
            .with_context(|| format!("the run's config has no [mavlink.vehicles.{v}]"))?,
        None => {
            let all: Vec<String> = resolved.set.loops.iter().map(|l| l.name.clone()).collect();
            cfg.for_table(&all, owned)
        }
    };
    let mut b = Bridge::open(run, &resolved, cfg)?;
    b.file = crate::config::summary_file(vehicle);
    if resolved.set.run.lockstep {
        b.tap = tap(run, &resolved, vehicle)?;
    }
    let closed = flightloop_runtime::supervisor::child::ready()?;
    while !closed.load(Ordering::Acquire) {
        b.pass()?;
    }
    // The last samples and answers.
    b.pass()?;
    b.finish()
}

/// The bridge's socket (bound to `mavlink.bind`, non-blocking), the address it is bound to,
/// the peers it sends to (`mavlink.endpoints`) and its signing, if `mavlink.signing_key`.
fn link_of(
    cfg: &MavlinkConfig,
) -> Result<(UdpSocket, SocketAddr, Vec<SocketAddr>, Option<Signing>)> {
    let socket = UdpSocket::bind(&cfg.bind)
        .with_context(|| format!("mavlink.bind: cannot bind {}", cfg.bind))?;
    socket.set_nonblocking(true)?;
    let bound = socket.local_addr()?;
    let peers = cfg
        .endpoints
        .iter()
        .filter_map(|e| e.parse().ok())
        .collect();
    let signing = cfg
        .signing_key
        .as_deref()
        .map(parse_key)
        .transpose()
        .map_err(anyhow::Error::msg)?
        .map(Signing::new);
    Ok((socket, bound, peers, signing))
}

/// When the state samples arrive (their producer's period), looked for `WAKE_MARGIN_NS`
/// after their expected arrival.
fn state_arrivals(r: &Resolved, cfg: &MavlinkConfig) -> flightloop_runtime::wake::Arrivals {
    let period = r
        .topics
        .get(&cfg.state_topic)
        .map_or(0, |t| t.producer_period_ns);
    flightloop_runtime::wake::Arrivals::new(period, WAKE_MARGIN_NS, WAKE_RETRY_NS)
}

impl Bridge {
    fn open(run: &Path, r: &Resolved, cfg: MavlinkConfig) -> Result<Bridge> {
        let bus = Bus::new(&supervisor::run_id_of(run), "mavlink")?;
        let qos = |t: &str| r.topics.get(t).map(|t| t.qos).unwrap_or_else(Qos::latest);
        let state_rx = bus
            .recording_receiver(&cfg.state_topic, qos(&cfg.state_topic))
            .map_err(BusError::from)?;
        let sensors_rx = bus
            .recording_receiver(&cfg.sensors_topic, qos(&cfg.sensors_topic))
            .map_err(BusError::from)?;
        let actuators_rx = bus
            .recording_receiver(&cfg.actuators_topic, qos(&cfg.actuators_topic))
            .map_err(BusError::from)?;
        let (params, mut problems) = params::table(r, &cfg);
        let (param_rx, stats_rx) = loop_receivers(&bus, r, &cfg, &params)?;
        let control = bus.publisher::<Control>(node::CONTROL_TOPIC, node::control_qos(r))?;
        let (mission_loop, mission_tx, flown) = mission_of(&bus, r, &cfg)?;
        let (socket, bound, peers, signing) = link_of(&cfg)?;
        let streams = streams_of(&cfg);
        let arrivals = state_arrivals(r, &cfg);
        let (injected_tx, injected_rx) = mpsc::channel();
        problems.retain(|p| !p.is_empty());
        let report = BridgeReport {
            bound: bound.to_string(),
            system_id: cfg.system_id,
            problems,
            ..Default::default()
        };
        Ok(Bridge {
            tap: None,
            run: run.to_path_buf(),
            file: crate::config::SUMMARY.to_string(),
            vehicle: vehicle_type(r, &cfg),
            home: Home {
                lat_deg: cfg.home[0],
                lon_deg: cfg.home[1],
                alt_m: cfg.home[2],
            },
            lockstep: r.set.run.lockstep,
            cfg,
            socket,
            signing,
            peers,
            seq: 0,
            buf: Vec::with_capacity(300),
            state_rx,
            sensors_rx,
            actuators_rx,
            param_rx,
            stats_rx,
            control,
            state: None,
            sensors: None,
            sensors_ahead: std::collections::VecDeque::new(),
            gps_fix: None,
            actuators: None,
            param_state: BTreeMap::new(),
            watched: BTreeMap::new(),
            failsafe: false,
            params,
            pending: vec![],
            waiting_reads: vec![],
            injected_tx,
            injected_rx,
            streams,
            last_heartbeat: None,
            mission_loop,
            mission_tx,
            flown,
            upload: None,
            sent_mission: None,
            t0: Instant::now(),
            report,
            latency: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3)
                .expect("valid bounds"),
            arrivals,
        })
    }

    /// One pass: the topics, the telemetry due, what arrived on the socket (waiting up to
    /// `PASS_NS` for it), the answers to commands.
    fn pass(&mut self) -> Result<()> {
        self.read_topics()?;
        // 1 Hz, and at once when it would say something new: armed, or the failsafe on or
        // off (a lockstep run may fly its mission within a wall-clock second).
        let flying = self.state.is_some();
        if self.last_heartbeat.is_none_or(|(t, f, fs)| {
            t.elapsed() >= Duration::from_secs(1) || (f, fs) != (flying, self.failsafe)
        }) {
            self.last_heartbeat = Some((Instant::now(), flying, self.failsafe));
            let mode = match self.mission_loop {
                Some(_) => telemetry::StackMode::Mission,
                None => telemetry::StackMode::Hold,
            };
            let hb = telemetry::heartbeat(self.vehicle, mode, flying, self.failsafe);
            self.broadcast(&hb);
        }
        self.receive()?;
        self.answer_reads();
        self.answer_param_sets()?;
        self.mission_pass()?;
        while let Ok(done) = self.injected_rx.try_recv() {
            self.injected(done);
        }
        Ok(())
    }

    fn read_topics(&mut self) -> Result<()> {
        // Every topic is read below after the master reached `before` (a sample of that
        // tick was read): what it published up to that tick is read once this pass ends.
        let before = self.tap.as_ref().map_or(0, |t| t.tick);
        let mut tick = before;
        // The states first, then the sensors: the plant publishes a tick's state before its
        // sensors, so every state read here has its sensor sample read too (read the other
        // way, a lockstep run's states would run seconds ahead of the sensors read).
        let mut states = vec![];
        while let Some(s) = self.state_rx.receive().map_err(BusError::from)? {
            tick = tick.max(s.header.tick);
            self.arrivals.observe(s.header.stamp_ns);
            states.push(s);
        }
        while let Some(s) = self.sensors_rx.receive().map_err(BusError::from)? {
            tick = tick.max(s.header.tick);
            self.sensors_ahead.push_back(s);
        }
        // While no state comes (a fault on it), the sensors do not pile up.
        if let Some(last) = self.sensors_ahead.iter().rev().nth(SENSORS_AHEAD) {
            self.sensors_until(last.header.stamp_ns);
        }
        while let Some(a) = self.actuators_rx.receive().map_err(BusError::from)? {
            tick = tick.max(a.header.tick);
            self.actuators = Some(a);
        }
        if let Some(t) = self.tap.as_mut() {
            t.tick = tick;
            t.bells.set_read(t.slot, before);
        }
        for (name, rx) in &self.param_rx {
            while let Some(p) = rx.receive().map_err(BusError::from)? {
                self.param_state.insert(name.clone(), p);
            }
        }
        let mut texts: Vec<(MavSeverity, String)> = vec![];
        for (name, rx) in &self.stats_rx {
            while let Some(s) = rx.receive().map_err(BusError::from)? {
                let w = self.watched.entry(name.clone()).or_default();
                texts.extend(failsafe_text(name, w, &s));
                texts.extend(fault_text(name, w, &s));
            }
        }
        self.failsafe = self.watched.values().any(|w| w.failsafe);
        for (sev, t) in texts {
            for m in telemetry::statustexts(sev, &t) {
                self.broadcast(&m);
            }
        }
        // Telemetry on the state's clock, a sample at a time.
        for s in states {
            self.sensors_until(s.header.stamp_ns);
            self.state = Some(s);
            self.telemetry(&s);
        }
        Ok(())
    }

    /// Takes the sensor samples read ahead up to time `t` [ns]: the newest is the current
    /// one, the newest with a GPS fix the current fix.
    fn sensors_until(&mut self, t: u64) {
        while let Some(s) = self.sensors_ahead.pop_front_if(|x| x.header.stamp_ns <= t) {
            if s.gps_valid != 0 {
                self.gps_fix = Some(s);
            }
            self.sensors = Some(s);
        }
    }

    /// The slot of the next message due (the first state sample stamped at or after it
    /// sends it): None while no stream is on or none has a slot yet (before the first
    /// state, or just after a rate change: then the next state sends it).
    fn next_due(&self) -> Option<u64> {
        self.streams
            .iter()
            .filter(|s| s.period_ns > 0 && s.next_ns > 0)
            .map(|s| s.next_ns)
            .min()
    }

    /// The messages due at state sample `s`.
    fn telemetry(&mut self, s: &VehicleState) {
        let t = s.header.stamp_ns;
        for i in 0..self.streams.len() {
            let st = &mut self.streams[i];
            if st.period_ns == 0 || t < st.next_ns {
                continue;
            }
            // The next one a period on from this one's slot (no burst after a gap).
            st.next_ns = match st.next_ns {
                0 => t + st.period_ns,
                n => (n + st.period_ns).max(t),
            };
            let name = st.name;
            if let Some(m) = self.compose(name, s) {
                self.broadcast(&m);
                if matches!(m, MavMessage::ATTITUDE(_)) && !self.lockstep {
                    let us = clock::now_ns().saturating_sub(s.header.stamp_ns) / 1000;
                    let _ = self.latency.record(us.max(1));
                }
            }
        }
    }

    /// Message `name` as of state sample `s` (None while what it reports is not known yet).
    fn compose(&self, name: &str, s: &VehicleState) -> Option<MavMessage> {
        let t = s.header.stamp_ns;
        let usec = (s.sim_time_s.max(0.0) * 1e6) as u64;
        match name {
            "SYS_STATUS" => {
                let healthy = self
                    .sensors
                    .is_some_and(|x| t.saturating_sub(x.header.stamp_ns) < SENSORS_FRESH_NS);
                Some(telemetry::sys_status(self.vehicle, healthy, 0))
            }
            "ATTITUDE" => Some(telemetry::attitude(s)),
            "ATTITUDE_QUATERNION" => Some(telemetry::attitude_quaternion(s)),
            "LOCAL_POSITION_NED" => Some(telemetry::local_position_ned(s)),
            "GLOBAL_POSITION_INT" => Some(telemetry::global_position_int(s, &self.home)),
            "VFR_HUD" => Some(telemetry::vfr_hud(
                self.vehicle,
                s,
                self.sensors.as_ref(),
                self.actuators.as_ref(),
                &self.home,
            )),
            "HIGHRES_IMU" => self
                .sensors
                .map(|x| telemetry::highres_imu(&x, &self.home, usec)),
            "GPS_RAW_INT" => self
                .gps_fix
                .map(|x| telemetry::gps_raw_int(&x, &self.home, usec)),
            "HOME_POSITION" => Some(telemetry::home_position(&self.home)),
            "MISSION_CURRENT" => self
                .mission_loop
                .as_ref()
                .and_then(|n| self.param_state.get(n))
                .map(|st| telemetry::mission_current(st.mission_active as u16)),
            "SERVO_OUTPUT_RAW" => self
                .actuators
                .map(|a| telemetry::servo_output_raw(self.vehicle, &a, usec)),
            _ => None,
        }
    }

    fn send_to(&mut self, msg: &MavMessage, to: SocketAddr) {
        frame::encode(
            msg,
            self.cfg.system_id,
            COMPONENT,
            self.seq,
            self.signing.as_ref(),
            &mut self.buf,
        );
        self.seq = self.seq.wrapping_add(1);
        match self.socket.send_to(&self.buf, to) {
            Ok(_) => {
                *self
                    .report
                    .sent
                    .entry(msg.message_name().into())
                    .or_default() += 1
            }
            // A ground station that is not listening (ICMP port unreachable) is not an error.
            Err(_) => *self.report.refused.entry("send_failed".into()).or_default() += 1,
        }
    }

    fn broadcast(&mut self, msg: &MavMessage) {
        for i in 0..self.peers.len() {
            let to = self.peers[i];
            self.send_to(msg, to);
        }
    }

    fn refuse(&mut self, why: &str) {
        *self.report.refused.entry(why.into()).or_default() += 1;
    }

    fn receive(&mut self) -> Result<()> {
        use std::os::fd::AsRawFd;
        let mut buf = [0u8; 2048];
        // Until a datagram comes or the next message's sample should be on the bus (in
        // lockstep up to LOCKSTEP_PASS_NS), at most PASS_NS. ppoll's timeout is an hrtimer
        // (SO_RCVTIMEO's is rounded up to the kernel's tick).
        let mut fd = libc::pollfd {
            fd: self.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let wait_ns = if self.lockstep {
            LOCKSTEP_PASS_NS
        } else {
            self.arrivals
                .wait_ns(self.next_due(), clock::now_ns(), PASS_NS)
        };
        let ts = libc::timespec {
            tv_sec: (wait_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (wait_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: one valid pollfd and timespec for the duration of the call.
        unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
        loop {
            let (n, from) = match self.socket.recv_from(&mut buf) {
                Ok(x) => x,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(())
                }
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => continue,
                Err(e) => return Err(e.into()),
            };
            for f in frame::parse(&buf[..n], self.signing.as_ref()) {
                match f {
                    Ok(f) => self.handle(f, from),
                    Err(r) => self.refuse(r.name()),
                }
            }
        }
    }

    /// Is `f` addressed to this vehicle (its system id, or broadcast)?
    fn for_us(&self, target: u8) -> bool {
        target == 0 || target == self.cfg.system_id
    }

    /// May `f` change the running vehicle? Counts the refusal when not.
    fn may_command(&mut self, f: &frame::Frame) -> bool {
        let ok = f.system_id <= 255 && self.cfg.allowed_systems.contains(&(f.system_id as u8));
        if !ok {
            self.refuse("system_not_allowed");
        }
        ok
    }

    fn handle(&mut self, f: frame::Frame, from: SocketAddr) {
        *self
            .report
            .received
            .entry(f.msg.message_name().into())
            .or_default() += 1;
        let allowed = f.system_id <= 255 && self.cfg.allowed_systems.contains(&(f.system_id as u8));
        if allowed && !self.peers.contains(&from) {
            // An allowed ground station gets telemetry where it sends from.
            self.peers.push(from);
        }
        match &f.msg {
            MavMessage::PARAM_REQUEST_LIST(m) if self.for_us(m.target_system) => {
                self.waiting_reads.push((None, from, Instant::now()));
            }
            MavMessage::PARAM_REQUEST_READ(m) if self.for_us(m.target_system) => {
                let id = params::id_of(&m.param_id[..]);
                let i = match m.param_index {
                    -1 => self.params.iter().position(|p| p.id == id),
                    i if i >= 0 && (i as usize) < self.params.len() => Some(i as usize),
                    _ => None,
                };
                match i {
                    Some(i) => self.waiting_reads.push((Some(i), from, Instant::now())),
                    None => {
                        self.refuse("unknown_parameter");
                        self.text_to(
                            from,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("no parameter {id}"),
                        );
                    }
                }
            }
            MavMessage::PARAM_SET(m) if self.for_us(m.target_system) && self.may_command(&f) => {
                let m = m.clone();
                self.param_set(&m, (f.system_id, f.component_id), from);
            }
            MavMessage::COMMAND_LONG(m) if self.for_us(m.target_system) => {
                let m = m.clone();
                self.command_from(&f, &m, from);
            }
            MavMessage::COMMAND_INT(m) if self.for_us(m.target_system) => {
                let m = command_long(m);
                self.command_from(&f, &m, from);
            }
            _ => self.mission_message(&f, from),
        }
    }

    /// The mission protocol's messages (upload, download), from `f`'s sender at `from`.
    fn mission_message(&mut self, f: &frame::Frame, from: SocketAddr) {
        match &f.msg {
            MavMessage::MISSION_COUNT(m) if self.for_us(m.target_system) && self.may_command(f) => {
                let count = m.count;
                self.mission_count(f, count, from);
            }
            MavMessage::MISSION_ITEM_INT(m) if self.for_us(m.target_system) => {
                let ned = mission::item_ned(
                    &self.home, m.frame, m.command, m.x as f64, m.y as f64, m.z as f64, true,
                );
                self.mission_item(m.seq, ned, from);
            }
            // The float form (deprecated, still sent by some ground stations): degrees and
            // metres as they are; a non-finite one is refused with MAV_MISSION_INVALID.
            #[allow(deprecated)]
            MavMessage::MISSION_ITEM(m) if self.for_us(m.target_system) => {
                let ned = mission::item_ned(
                    &self.home, m.frame, m.command, m.x as f64, m.y as f64, m.z as f64, false,
                );
                self.mission_item(m.seq, ned, from);
            }
            MavMessage::MISSION_REQUEST_LIST(m) if self.for_us(m.target_system) => {
                let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: self.flown.len() as u16,
                    target_system: f.system_id as u8,
                    target_component: f.component_id,
                });
                self.send_to(&count, from);
            }
            MavMessage::MISSION_REQUEST_INT(m) if self.for_us(m.target_system) => {
                let seq = m.seq;
                self.mission_item_to(f, seq, from);
            }
            _ => {}
        }
    }

    /// MISSION_REQUEST_INT: item `seq` of the mission flown, to the ground station that
    /// downloads it.
    fn mission_item_to(&mut self, f: &frame::Frame, seq: u16, from: SocketAddr) {
        match self.flown.get(seq as usize) {
            Some(&ned) => {
                let active = self
                    .mission_loop
                    .as_ref()
                    .and_then(|n| self.param_state.get(n))
                    .map_or(0, |st| st.mission_active as u16);
                let to = (f.system_id as u8, f.component_id);
                let item = mission::item_int(&self.home, seq, ned, seq == active, to);
                self.send_to(&item, from);
            }
            None => {
                self.refuse("mission_no_such_item");
                self.mission_ack(f, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE, from);
            }
        }
    }

    fn mission_ack(&mut self, f: &frame::Frame, result: MavMissionResult, to: SocketAddr) {
        let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: f.system_id as u8,
            target_component: f.component_id,
            mavtype: result,
        });
        self.send_to(&ack, to);
    }

    fn ms(&self) -> u64 {
        self.t0.elapsed().as_millis() as u64
    }

    /// MISSION_COUNT: an upload begins (a new one replaces one in progress).
    fn mission_count(&mut self, f: &frame::Frame, count: u16, from: SocketAddr) {
        if self.mission_loop.is_none() {
            self.refuse("mission_unsupported");
            self.mission_ack(f, MavMissionResult::MAV_MISSION_UNSUPPORTED, from);
            self.text_to(
                from,
                MavSeverity::MAV_SEVERITY_WARNING,
                "missions: no loop of the set flies waypoints",
            );
            return;
        }
        match mission::Upload::start(from, f.system_id, f.component_id, count) {
            Ok(mut u) => {
                let now = self.ms();
                u.asked_ms = now;
                u.waiting_since_ms = now;
                self.upload = Some(u);
                self.request_item(0);
            }
            Err(r) => {
                self.refuse("mission_refused");
                self.mission_ack(f, r, from);
                self.text_to(
                    from,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("missions: give 1..{MAX_MISSION} items"),
                );
            }
        }
    }

    fn request_item(&mut self, seq: u16) {
        let Some(u) = &self.upload else { return };
        let (to, sys, comp) = (u.from, u.system as u8, u.component);
        let m = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: sys,
            target_component: comp,
        });
        self.send_to(&m, to);
    }

    /// An item of the upload in progress (from its ground station only).
    fn mission_item(
        &mut self,
        seq: u16,
        ned: Result<[f64; 3], MavMissionResult>,
        from: SocketAddr,
    ) {
        let now = self.ms();
        let Some(u) = self.upload.as_mut().filter(|u| u.from == from) else {
            self.refuse("mission_item_unexpected");
            return;
        };
        match u.item(seq, ned, now) {
            mission::Step::Request(k) => {
                u.asked_ms = now;
                self.request_item(k);
            }
            mission::Step::Refuse(r) => self.drop_upload(r, "mission_refused"),
            mission::Step::Done => {
                let u = self.upload.take().expect("an upload");
                let mut m = Mission {
                    id: ((std::process::id() as u64) << 32) | (clock::now_ns() & 0xffff_ffff) | 1,
                    count: u.items.len() as u32,
                    system: u.system,
                    pid: std::process::id(),
                    ..Default::default()
                };
                for (i, w) in u.items.iter().enumerate() {
                    m.waypoints[3 * i..3 * i + 3].copy_from_slice(w);
                }
                let now = Instant::now();
                self.sent_mission = Some((m, u, now - Duration::from_secs(1), now));
            }
        }
    }

    /// Drops the upload in progress, answering its ground station with `result`.
    fn drop_upload(&mut self, result: MavMissionResult, why: &str) {
        if let Some(u) = self.upload.take() {
            self.refuse(why);
            let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: u.system as u8,
                target_component: u.component,
                mavtype: result,
            });
            self.send_to(&ack, u.from);
        }
    }

    /// The upload's resends and time-out; a complete one sent to the loop until it says it
    /// flies it (then MISSION_ACK ACCEPTED).
    fn mission_pass(&mut self) -> Result<()> {
        let now = self.ms();
        if let Some(step) = self.upload.as_mut().and_then(|u| u.tick(now)) {
            match step {
                mission::Step::Request(k) => self.request_item(k),
                mission::Step::Refuse(r) => self.drop_upload(r, "mission_timed_out"),
                mission::Step::Done => {}
            }
        }
        let Some((m, u, sent, since)) = self.sent_mission.take() else {
            return Ok(());
        };
        let answer = self
            .mission_loop
            .as_ref()
            .and_then(|n| self.param_state.get(n))
            .filter(|st| st.mission_id == m.id)
            .map(|st| st.mission_result);
        let ack = |b: &mut Self, r| {
            let a = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: u.system as u8,
                target_component: u.component,
                mavtype: r,
            });
            b.send_to(&a, u.from);
        };
        if let Some(code @ 1..) = answer {
            self.refuse("mission_refused_by_loop");
            ack(self, MavMissionResult::MAV_MISSION_ERROR);
            let why = format!("mission refused: {}", param_refusal(code));
            self.text_to(u.from, MavSeverity::MAV_SEVERITY_WARNING, &why);
            return Ok(());
        }
        if answer == Some(0) {
            self.flown = u.items.clone();
            self.report.accepted.push(format!(
                "MISSION {} waypoints to loop {}",
                u.items.len(),
                self.mission_loop.as_deref().unwrap_or("?")
            ));
            ack(self, MavMissionResult::MAV_MISSION_ACCEPTED);
            return Ok(());
        }
        if since.elapsed() > PARAM_TIMEOUT {
            self.refuse("mission_no_answer");
            ack(self, MavMissionResult::MAV_MISSION_ERROR);
            let why = format!(
                "loop {} did not take the mission",
                self.mission_loop.as_deref().unwrap_or("?")
            );
            self.text_to(u.from, MavSeverity::MAV_SEVERITY_WARNING, &why);
            return Ok(());
        }
        let mut sent = sent;
        if sent.elapsed() > Duration::from_millis(100) {
            if let Some(tx) = &mut self.mission_tx {
                tx.connector().connect();
                tx.publish(m)?;
            }
            sent = Instant::now();
        }
        self.sent_mission = Some((m, u, sent, since));
        Ok(())
    }

    fn text_to(&mut self, to: SocketAddr, sev: MavSeverity, text: &str) {
        for m in telemetry::statustexts(sev, text) {
            self.send_to(&m, to);
        }
    }

    fn ack(&mut self, command: MavCmd, result: MavResult, to: SocketAddr) {
        let m = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result });
        self.send_to(&m, to);
    }

    /// The live value of parameter `i`: the loop's last published one, else the configured
    /// or default one.
    fn value_of(&self, i: usize) -> f64 {
        let p = &self.params[i];
        self.param_state
            .get(&p.loop_name)
            .filter(|st| (p.live_index as u32) < st.count)
            .map(|st| st.values[p.live_index])
            .unwrap_or(p.configured)
    }

    fn param_value(&mut self, i: usize, to: SocketAddr) {
        let m = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: self.value_of(i) as f32,
            param_count: self.params.len() as u16,
            param_index: i as u16,
            param_id: params::id_bytes(&self.params[i].id).into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        self.send_to(&m, to);
    }

    /// PARAM_ERROR (MAVLink's newer answer, which MAVSDK reports as the set's result) to the
    /// ground station `to` (system, component) at `addr`.
    fn param_error(&mut self, id: &str, error: MavParamError, to: (u32, u8), addr: SocketAddr) {
        let m = MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
            param_index: -1,
            target_system: to.0 as u8,
            target_component: to.1,
            param_id: params::id_bytes(id).into(),
            error,
        });
        self.send_to(&m, addr);
    }

    fn param_set(&mut self, m: &PARAM_SET_DATA, sender: (u32, u8), from: SocketAddr) {
        let system = sender.0;
        let id = params::id_of(&m.param_id[..]);
        let Some(i) = self.params.iter().position(|p| p.id == id) else {
            self.refuse("unknown_parameter");
            self.param_error(
                &id,
                MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                sender,
                from,
            );
            self.text_to(
                from,
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("no live parameter {id}"),
            );
            return;
        };
        let value = m.param_value as f64;
        let range = self.params[i].spec.live_range().expect("a live parameter");
        if !range.contains(value) {
            self.refuse("out_of_range");
            let why = format!("{id}: {value} refused; {}", range.describe(&id));
            self.text_to(from, MavSeverity::MAV_SEVERITY_WARNING, &why);
            let error = MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE;
            self.param_error(&id, error, sender, from);
            // The basic protocol's answer to a refused set: the value as it stays.
            self.param_value(i, from);
            return;
        }
        let p = &self.params[i];
        let request = ((std::process::id() as u64) << 32) | (clock::now_ns() & 0xffff_ffff) | 1;
        let mut c = Control {
            kind: ControlKind::ParamSet as u32,
            target: source_id(&p.loop_name),
            field: p.index as u32,
            value,
            seed: request,
            topic: std::process::id(),
            bits: MAVLINK_REQUEST | (system & 0xff),
            ..Default::default()
        };
        c.header.origin_ns = clock::now_ns();
        let now = Instant::now();
        self.pending.push(PendingSet {
            param: i,
            request,
            control: c,
            sent: now - Duration::from_secs(1),
            until: now + PARAM_TIMEOUT,
            peer: from,
        });
    }

    /// Answers the parameter reads whose loops have published their live values (a read
    /// before the loops' first release waits up to `PARAM_TIMEOUT` for them, then gets what
    /// there is: NaN for a value not yet known).
    fn answer_reads(&mut self) {
        let mut k = 0;
        while k < self.waiting_reads.len() {
            let (which, to, since) = self.waiting_reads[k];
            let known = |i: usize| self.param_state.contains_key(&self.params[i].loop_name);
            let ready = match which {
                Some(i) => known(i),
                None => (0..self.params.len()).all(known),
            };
            if !ready && since.elapsed() < PARAM_TIMEOUT {
                k += 1;
                continue;
            }
            self.waiting_reads.remove(k);
            match which {
                Some(i) => self.param_value(i, to),
                None => {
                    for i in 0..self.params.len() {
                        self.param_value(i, to);
                    }
                }
            }
        }
    }

    /// Sends pending changes (again every 100 ms, as `flightloop param set` does) and answers
    /// those the loops have answered.
    fn answer_param_sets(&mut self) -> Result<()> {
        let mut k = 0;
        while k < self.pending.len() {
            let (i, request, peer) = {
                let p = &self.pending[k];
                (p.param, p.request, p.peer)
            };
            let name = self.params[i].loop_name.clone();
            let answered = self
                .param_state
                .get(&name)
                .filter(|st| st.last_request == request)
                .copied();
            if let Some(st) = answered {
                self.pending.remove(k);
                let id = self.params[i].id.clone();
                match st.last_result {
                    0 => self
                        .report
                        .accepted
                        .push(format!("PARAM_SET {id} {} -> {}", st.last_old, st.last_new)),
                    code => {
                        self.refuse("refused_by_loop");
                        let why = format!("{id}: refused: {}", param_refusal(code));
                        self.text_to(peer, MavSeverity::MAV_SEVERITY_WARNING, &why);
                    }
                }
                self.param_value(i, peer);
                // Every other ground station sees the change too.
                for j in 0..self.peers.len() {
                    if self.peers[j] != peer {
                        let to = self.peers[j];
                        self.param_value(i, to);
                    }
                }
                continue;
            }
            if Instant::now() > self.pending[k].until {
                let p = self.pending.remove(k);
                self.refuse("no_answer");
                let id = self.params[i].id.clone();
                self.text_to(
                    p.peer,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("{id}: no answer from loop {name}"),
                );
                continue;
            }
            if self.pending[k].sent.elapsed() > Duration::from_millis(100) {
                self.control.connector().connect();
                self.control.publish(self.pending[k].control)?;
                self.pending[k].sent = Instant::now();
            }
            k += 1;
        }
        Ok(())
    }

    /// A command, acted on if its sender may command, else denied.
    fn command_from(&mut self, f: &frame::Frame, m: &COMMAND_LONG_DATA, from: SocketAddr) {
        if self.may_command(f) {
            self.command(m, from);
        } else {
            self.ack(m.command, MavResult::MAV_RESULT_DENIED, from);
        }
    }

    fn command(&mut self, m: &COMMAND_LONG_DATA, from: SocketAddr) {
        match m.command {
            MavCmd::MAV_CMD_INJECT_FAILURE => self.inject_failure(m, from),
            // QGroundControl asks for AUTOPILOT_VERSION when it connects, MAVSDK for
            // HOME_POSITION and the rates of what it shows.
            MavCmd::MAV_CMD_REQUEST_MESSAGE => self.request_message(m, from),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.set_message_interval(m, from),
            #[allow(deprecated)]
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => match message_id(m.param1) {
                Some(id) => {
                    self.ack(m.command, MavResult::MAV_RESULT_ACCEPTED, from);
                    let i = self.message_interval(id);
                    self.send_to(&i, from);
                }
                None => self.bad_parameters(m.command, from),
            },
            #[allow(deprecated)]
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.ack(m.command, MavResult::MAV_RESULT_ACCEPTED, from);
                self.send_to(&telemetry::autopilot_version(self.cfg.system_id), from);
            }
            MavCmd::MAV_CMD_DO_SET_MODE
            | MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
            | MavCmd::MAV_CMD_NAV_TAKEOFF
            | MavCmd::MAV_CMD_NAV_LAND
            | MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => {
                self.refuse("command_unsupported");
                self.ack(m.command, MavResult::MAV_RESULT_UNSUPPORTED, from);
                self.text_to(
                    from,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "no modes: the stack flies its mission from start",
                );
            }
            other => {
                self.refuse("command_unsupported");
                self.ack(other, MavResult::MAV_RESULT_UNSUPPORTED, from);
            }
        }
    }

    fn bad_parameters(&mut self, cmd: MavCmd, from: SocketAddr) {
        self.refuse("bad_command_parameters");
        self.ack(cmd, MavResult::MAV_RESULT_DENIED, from);
    }

    /// MAV_CMD_REQUEST_MESSAGE: one message now, to who asked (param1 its id; for
    /// MESSAGE_INTERVAL, param2 the id whose interval).
    fn request_message(&mut self, m: &COMMAND_LONG_DATA, from: SocketAddr) {
        let cmd = m.command;
        let Some(id) = message_id(m.param1) else {
            return self.bad_parameters(cmd, from);
        };
        let now = match id {
            HEARTBEAT_DATA::ID => {
                let mode = match self.mission_loop {
                    Some(_) => telemetry::StackMode::Mission,
                    None => telemetry::StackMode::Hold,
                };
                let flying = self.state.is_some();
                Some(Some(telemetry::heartbeat(
                    self.vehicle,
                    mode,
                    flying,
                    self.failsafe,
                )))
            }
            AUTOPILOT_VERSION_DATA::ID => {
                Some(Some(telemetry::autopilot_version(self.cfg.system_id)))
            }
            HOME_POSITION_DATA::ID => Some(Some(telemetry::home_position(&self.home))),
            MESSAGE_INTERVAL_DATA::ID => match message_id(m.param2) {
                Some(of) => Some(Some(self.message_interval(of))),
                None => return self.bad_parameters(cmd, from),
            },
            _ => self
                .streams
                .iter()
                .find(|st| st.id == id)
                .map(|st| self.state.and_then(|s| self.compose(st.name, &s))),
        };
        match now {
            Some(Some(msg)) => {
                self.ack(cmd, MavResult::MAV_RESULT_ACCEPTED, from);
                self.send_to(&msg, from);
            }
            // A message of the vehicle's state before its first state sample.
            Some(None) => self.ack(cmd, MavResult::MAV_RESULT_TEMPORARILY_REJECTED, from),
            None => {
                // By id: which message a ground station wanted and did not get.
                self.refuse(&format!("message_unsupported:{id}"));
                self.ack(cmd, MavResult::MAV_RESULT_UNSUPPORTED, from);
            }
        }
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: a stream's interval from now on (param1 the message id,
    /// param2 the interval [us]; -1 turns it off, 0 restores its configured rate). The rate is
    /// on the samples' clock, as every stream's, for every ground station of the bridge.
    fn set_message_interval(&mut self, m: &COMMAND_LONG_DATA, from: SocketAddr) {
        let cmd = m.command;
        let us = m.param2;
        let (Some(id), true) = (
            message_id(m.param1),
            us == -1.0 || (us >= 0.0 && us <= i32::MAX as f32),
        ) else {
            return self.bad_parameters(cmd, from);
        };
        let Some(st) = self.streams.iter_mut().find(|st| st.id == id) else {
            // HEARTBEAT's 1 Hz is MAVLink's own; anything else is not sent at all.
            self.refuse(&format!("message_unsupported:{id}"));
            return self.ack(cmd, MavResult::MAV_RESULT_UNSUPPORTED, from);
        };
        st.period_ns = match us {
            -1.0 => 0,
            0.0 => st.default_ns,
            // At most one a state sample, however short the interval.
            us => (us as u64).max(1) * 1000,
        };
        st.next_ns = 0;
        let line = match st.period_ns {
            0 => format!("SET_MESSAGE_INTERVAL {} off", st.name),
            ns => format!("SET_MESSAGE_INTERVAL {} {} us", st.name, ns / 1000),
        };
        self.report.accepted.push(line);
        self.ack(cmd, MavResult::MAV_RESULT_ACCEPTED, from);
    }

    /// MESSAGE_INTERVAL of message `id`: -1 off, 0 a message the bridge does not send.
    fn message_interval(&self, id: u32) -> MavMessage {
        let interval_us = match id {
            HEARTBEAT_DATA::ID => 1_000_000,
            _ => match self.streams.iter().find(|st| st.id == id) {
                Some(st) if st.period_ns == 0 => -1,
                Some(st) => (st.period_ns / 1000).min(i32::MAX as u64) as i32,
                None => 0,
            },
        };
        MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us,
            message_id: id.min(u16::MAX as u32) as u16,
        })
    }

    fn inject_failure(&mut self, m: &COMMAND_LONG_DATA, from: SocketAddr) {
        let cmd = MavCmd::MAV_CMD_INJECT_FAILURE;
        let ok_number = |x: f32| x.is_finite() && x >= 0.0 && x.fract() == 0.0 && x < 1e6;
        if !(ok_number(m.param1) && ok_number(m.param2) && ok_number(m.param3)) {
            self.refuse("bad_command_parameters");
            self.ack(cmd, MavResult::MAV_RESULT_DENIED, from);
            return;
        }
        let mapped = failure::map(
            m.param1 as u32,
            m.param2 as u32,
            m.param3 as u32,
            &self.cfg.sensors_topic,
            &self.cfg.actuators_topic,
        );
        let f = match mapped {
            Ok(f) if self.lockstep => {
                let _ = f;
                Err("a lockstep run: declare the fault in the config with start_s".into())
            }
            other => other,
        };
        let f = match f {
            Ok(f) => f,
            Err(why) => {
                self.refuse("failure_unsupported");
                self.ack(cmd, MavResult::MAV_RESULT_UNSUPPORTED, from);
                self.text_to(from, MavSeverity::MAV_SEVERITY_WARNING, &why);
                return;
            }
        };
        // The injection takes a few hundred ms (it sends the request until the loops have
        // read it): in a thread, the ack when it is done.
        self.ack(cmd, MavResult::MAV_RESULT_IN_PROGRESS, from);
        let request = flightloop_runtime::inject::Request {
            run: self.run.clone(),
            kind: Some(f.kind),
            spec: flightloop_runtime::fault::FaultConfig {
                topic: Some(f.topic.clone()),
                field: f.field.clone(),
                value: f.value,
                probability: f.probability,
                delay_ms: f.delay_ms,
                // Described here (not an armed fault of the config).
                side: Some("publish".into()),
                ..Default::default()
            },
            for_s: self.cfg.failure_s,
            ..Default::default()
        };
        let tx = self.injected_tx.clone();
        let text = f.text.clone();
        std::thread::spawn(move || {
            let result = flightloop_runtime::inject::inject(&request)
                .map(|line| format!("{text}: {line}"))
                .map_err(|e| e.to_string());
            let _ = tx.send(Injected { result, peer: from });
        });
    }

    fn injected(&mut self, done: Injected) {
        let cmd = MavCmd::MAV_CMD_INJECT_FAILURE;
        match done.result {
            Ok(line) => {
                self.report.accepted.push(format!("INJECT_FAILURE {line}"));
                self.ack(cmd, MavResult::MAV_RESULT_ACCEPTED, done.peer);
                let short = line.split(": injected").next().unwrap_or(&line).to_string();
                for m in telemetry::statustexts(MavSeverity::MAV_SEVERITY_CRITICAL, &short) {
                    self.broadcast(&m);
                }
            }
            Err(why) => {
                self.refuse("failure_refused");
                self.ack(cmd, MavResult::MAV_RESULT_FAILED, done.peer);
                self.text_to(done.peer, MavSeverity::MAV_SEVERITY_WARNING, &why);
            }
        }
    }

    fn finish(mut self) -> Result<()> {
        if !self.latency.is_empty() {
            let h = &self.latency;
            self.report.latency_us = Some(BridgeLatency {
                count: h.len(),
                p50: h.value_at_quantile(0.5) as f64,
                p99: h.value_at_quantile(0.99) as f64,
                max: h.max() as f64,
            });
        }
        self.report.cpu_s = flightloop_runtime::supervisor::child::cpu_seconds();
        let path = self.run.join(&self.file);
        std::fs::write(&path, serde_json::to_string_pretty(&self.report)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    }
}

/// A message id in a command's float parameter (a whole number of 24 bits), if it is one.
fn message_id(p: f32) -> Option<u32> {
    (p.is_finite() && p >= 0.0 && p.fract() == 0.0 && p < (1 << 24) as f32).then_some(p as u32)
}

/// COMMAND_INT as the COMMAND_LONG it stands for: x, y and z are params 5 to 7 (no command
/// the bridge acts on takes a position).
fn command_long(m: &COMMAND_INT_DATA) -> COMMAND_LONG_DATA {
    COMMAND_LONG_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        param5: m.x as f32,
        param6: m.y as f32,
        param7: m.z,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        confirmation: 0,
    }
}

/// The mission a loop's config gives it (NED [m]): the position loop's waypoints, or the
/// L1 guidance's (north, east) at its `altitude_m`.
fn config_mission(l: &flightloop_runtime::config::LoopConfig) -> Vec<[f64; 3]> {
    let w = l.params.get("waypoints").cloned();
    if let Some(Ok(v)) = w.clone().map(|w| w.try_into::<Vec<[f64; 3]>>()) {
        return v;
    }
    let alt = l
        .params
        .get("altitude_m")
        .and_then(|a| a.as_float().or(a.as_integer().map(|i| i as f64)))
        .unwrap_or(100.0); // fw.guidance's default
    match w.map(|w| w.try_into::<Vec<[f64; 2]>>()) {
        Some(Ok(v)) => v.into_iter().map(|[n, e]| [n, e, -alt]).collect(),
        _ => vec![],
    }
}

/// STATUSTEXT when loop `name` starts or stops flying its failsafe (its stats snapshot
/// carries `FLAG_FAILSAFE` while its last output does).
fn failsafe_text(
    name: &str,
    w: &mut Watched,
    s: &LoopStatsSnapshot,
) -> Option<(MavSeverity, String)> {
    let on = s.header.flags & FLAG_FAILSAFE != 0;
    if on == w.failsafe {
        return None;
    }
    w.failsafe = on;
    Some(match on {
        true => (
            MavSeverity::MAV_SEVERITY_CRITICAL,
            format!("{name}: failsafe"),
        ),
        false => (
            MavSeverity::MAV_SEVERITY_NOTICE,
            format!("{name}: failsafe ended"),
        ),
    })
}

/// A STATUSTEXT when loop `name`'s stats show new detected input faults or deadline misses
/// (at most one a second per loop).
fn fault_text(name: &str, w: &mut Watched, s: &LoopStatsSnapshot) -> Option<(MavSeverity, String)> {
    let now = s.header.stamp_ns;
    let new: Vec<String> = (0..8)
        .filter(|&i| s.input_faults[i] > w.faults[i])
        .map(|i| format!("{} {}", s.input_faults[i] - w.faults[i], DETECT_NAMES[i]))
        .collect();
    let misses = s.deadline_misses.saturating_sub(w.misses);
    if (new.is_empty() && misses == 0) || now < w.last_text_ns + FAULT_TEXT_PERIOD_NS {
        return None;
    }
    w.faults = s.input_faults;
    w.misses = s.deadline_misses;
    w.last_text_ns = now;
    let mut parts = new;
    if misses > 0 {
        parts.push(format!("deadline misses {misses}"));
    }
    Some((
        MavSeverity::MAV_SEVERITY_WARNING,
        format!("{name}: {}", parts.join(", ")),
    ))
}

/// The live-parameter and stats receivers of the loops this bridge speaks for.
#[allow(clippy::type_complexity)]
fn loop_receivers(
    bus: &Bus,
    r: &Resolved,
    cfg: &MavlinkConfig,
    params: &[LiveParam],
) -> Result<(
    Vec<(String, Receiver<ParamState>)>,
    Vec<(String, Receiver<LoopStatsSnapshot>)>,
)> {
    let (mut param_rx, mut stats_rx) = (vec![], vec![]);
    for lp in r.set.loops.iter().filter(|l| cfg.has_loop(&l.name)) {
        if params.iter().any(|p| p.loop_name == lp.name) {
            param_rx.push((
                lp.name.clone(),
                bus.receiver(&node::params_topic(&lp.name), Qos::latest())
                    .map_err(BusError::from)?,
            ));
        }
        stats_rx.push((
            lp.name.clone(),
            bus.receiver(&node::stats_topic(&lp.name), Qos::latest())
                .map_err(BusError::from)?,
        ));
    }
    Ok((param_rx, stats_rx))
}

/// The loop an uploaded mission goes to, its mission publisher, and the waypoints it flies
/// from its config.
#[allow(clippy::type_complexity)]
fn mission_of(
    bus: &Bus,
    r: &Resolved,
    cfg: &MavlinkConfig,
) -> Result<(Option<String>, Option<Publisher<Mission>>, Vec<[f64; 3]>)> {
    let loops: Vec<(&str, &str)> = r
        .set
        .loops
        .iter()
        .map(|l| (l.name.as_str(), l.kind.as_str()))
        .collect();
    let mission_loop = cfg.mission_target(&loops).map(str::to_string);
    let mission_tx = match &mission_loop {
        Some(n) => Some(bus.publisher::<Mission>(&node::mission_topic(n), Qos::latest())?),
        None => None,
    };
    let flown = mission_loop
        .as_deref()
        .and_then(|n| r.loop_named(n))
        .map(config_mission)
        .unwrap_or_default();
    Ok((mission_loop, mission_tx, flown))
}

/// Every message the bridge can stream, those turned off too: a ground station may turn
/// them on.
fn streams_of(cfg: &MavlinkConfig) -> Vec<Stream> {
    crate::config::DEFAULT_RATES
        .iter()
        .filter(|(n, _)| *n != "HEARTBEAT")
        .map(|(n, _)| Stream {
            name: n,
            id: MavMessage::message_id_from_name(n).expect("a common-dialect message"),
            period_ns: period_of(cfg.rate(n)),
            default_ns: period_of(cfg.rate(n)),
            next_ns: 0,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snapshot(t_s: u64, faults: [u64; 8], misses: u64) -> LoopStatsSnapshot {
        let mut s = LoopStatsSnapshot {
            input_faults: faults,
            deadline_misses: misses,
            ..Default::default()
        };
        s.header.stamp_ns = t_s * 1_000_000_000;
        s
    }

    #[test]
    fn a_failsafe_is_told_once_when_it_starts_and_once_when_it_ends() {
        let mut w = Watched::default();
        let mut snap = snapshot(1, [0; 8], 0);
        assert!(failsafe_text("velocity", &mut w, &snap).is_none());
        snap.header.flags = FLAG_FAILSAFE;
        let (sev, text) = failsafe_text("velocity", &mut w, &snap).unwrap();
        assert_eq!(
            (sev, text.as_str()),
            (MavSeverity::MAV_SEVERITY_CRITICAL, "velocity: failsafe")
        );
        // Still in failsafe: nothing new to say.
        assert!(failsafe_text("velocity", &mut w, &snap).is_none());
        snap.header.flags = 0;
        let (sev, text) = failsafe_text("velocity", &mut w, &snap).unwrap();
        assert_eq!(
            (sev, text.as_str()),
            (MavSeverity::MAV_SEVERITY_NOTICE, "velocity: failsafe ended")
        );
        assert!(!w.failsafe);
    }

    #[test]
    fn a_loops_new_detections_become_one_statustext_a_second() {
        let mut w = Watched::default();
        assert!(fault_text("plant", &mut w, &snapshot(1, [0; 8], 0)).is_none());
        let mut f = [0; 8];
        f[3] = 4; // stale
        f[4] = 1; // corrupted
        let (sev, t) = fault_text("plant", &mut w, &snapshot(2, f, 2)).unwrap();
        assert_eq!(sev, MavSeverity::MAV_SEVERITY_WARNING);
        assert_eq!(t, "plant: 4 stale, 1 corrupted, deadline misses 2");
        // More within the second: held back, then reported as the increase since.
        f[3] = 6;
        let later = snapshot(2, f, 2);
        assert!(fault_text("plant", &mut w, &later).is_none());
        let (_, t) = fault_text("plant", &mut w, &snapshot(4, f, 2)).unwrap();
        assert_eq!(t, "plant: 2 stale");
        assert!(
            fault_text("plant", &mut w, &snapshot(6, f, 2)).is_none(),
            "nothing new"
        );
    }
}
