//! Live parameters: changes to a running loop's `.live()` parameters, applied by the law at
//! the start of a release.
//!
//! A change comes from the config (`[[param]]`: at a time of the run, simulated time in
//! lockstep, so a gain step is reproducible) or from `flightloop param set` (a
//! `ControlKind::ParamSet` on the control topic, read before every release). Each is checked
//! against the kind's table (known, live, in range) and handed to `Loop::set_param`; the
//! loop then publishes its live values and the request's outcome on `params/<loop>`
//! (`ParamState`, also every 100 ms), which `param get` reads and `param set` waits for. Every change, applied
//! or refused, is logged (into a buffer reserved before the first release: no allocation,
//! no lock, no syscall on the way) and goes into the loop's summary, the report and run.mcap.

use super::{Loop, NodeError};
use crate::bus::{Bus, Qos};
use crate::config::{KindInfo, LoopConfig, Resolved};
use crate::msg::{Control, ControlKind, Mission, ParamState, MAX_LIVE_PARAMS};
use crate::param::ParamSpec;
use crate::periodic::Release;
use crate::port::{Publisher, Subscriber};
use crate::stats::ParamChange;

/// Changes one process logs; more are counted, not kept.
const LOG_CAPACITY: usize = 1024;

/// Who asked for a change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Who {
    /// A `[[param]]` of the config.
    Config,
    /// `flightloop param set` from process `pid`.
    Command { pid: u32 },
    /// PARAM_SET from MAVLink system `system`, through the bridge, process `pid`.
    Mavlink { pid: u32, system: u32 },
    /// A mission uploaded by MAVLink system `system`, through the bridge, process `pid`.
    MavlinkMission { pid: u32, system: u32 },
}

/// `Entry::index` of a mission (old and new: the waypoint counts).
const MISSION_ENTRY: u32 = u32::MAX;

/// One logged request.
#[derive(Debug, Clone, Copy)]
struct Entry {
    t_ns: u64,
    /// The release's index on the loop's grid.
    release: u64,
    index: u32,
    old: f64,
    new: f64,
    who: Who,
    result: u32,
}

/// The live parameters of one loop process.
pub(super) struct Tuner {
    specs: &'static [ParamSpec],
    /// Indices into `specs` of the live ones (ParamState's order).
    live: Vec<usize>,
    /// Config changes: (time [ns, the run's clock], index into `specs`, value), in time order.
    schedule: Vec<(u64, usize, f64)>,
    next: usize,
    control: Subscriber<Control>,
    out: Publisher<ParamState>,
    state: ParamState,
    me: u32,
    log: Vec<Entry>,
    log_dropped: u64,
    /// When `params/<loop>` is next due anyway [ns, CLOCK_MONOTONIC]: iceoryx2 hands a new
    /// reader the last sample only at the publisher's next send, so it sends every 100 ms.
    next_publish: u64,
    lockstep: bool,
    /// `mission/<loop>`, for a kind that flies waypoints.
    mission: Option<Subscriber<Mission>>,
}

impl Tuner {
    pub(super) fn new(
        bus: &Bus,
        resolved: &Resolved,
        lp: &LoopConfig,
        kind: &KindInfo,
        base_ns: u64,
        flies_mission: bool,
    ) -> Result<Self, NodeError> {
        let live: Vec<usize> = (0..kind.params.len())
            .filter(|&i| kind.params[i].live)
            .take(MAX_LIVE_PARAMS)
            .collect();
        let mut schedule: Vec<(u64, usize, f64)> = resolved
            .set
            .params
            .iter()
            .filter(|p| p.loop_name == lp.name)
            .filter_map(|p| {
                let i = kind.params.iter().position(|s| s.name == p.name)?;
                Some((base_ns + (p.at_s * 1e9) as u64, i, p.value))
            })
            .collect();
        schedule.sort_by_key(|c| c.0);
        let mut state = ParamState {
            count: live.len() as u32,
            ..Default::default()
        };
        state.values = [f64::NAN; MAX_LIVE_PARAMS];
        Ok(Tuner {
            specs: kind.params,
            live,
            schedule,
            next: 0,
            control: bus
                .subscriber(super::CONTROL_TOPIC, super::control_qos(resolved), u64::MAX)?
                .multi_source(),
            out: bus.publisher(&super::params_topic(&lp.name), Qos::latest())?,
            state,
            me: crate::msg::source_id(&lp.name),
            log: Vec::with_capacity(LOG_CAPACITY),
            log_dropped: 0,
            next_publish: 0,
            lockstep: resolved.set.run.lockstep,
            mission: match flies_mission {
                true => Some(
                    bus.subscriber(&super::mission_topic(&lp.name), Qos::latest(), u64::MAX)?
                        .multi_source(),
                ),
                false => None,
            },
        })
    }

    /// Connects the ports (before the first release, like every port).
    pub(super) fn connect(&self) {
        self.control.connector().connect();
        self.out.connector().connect();
        if let Some(m) = &self.mission {
            m.connector().connect();
        }
    }

    /// Before release `rel`: the config's changes now due, then the requests that came.
    fn before(&mut self, rel: &Release, law: &mut dyn Loop) {
        let now = crate::lockstep::time_ns();
        let wall = match self.lockstep {
            true => crate::clock::now_ns(),
            false => rel.wake_ns,
        };
        let mut changed = wall >= self.next_publish;
        while self.next < self.schedule.len() && self.schedule[self.next].0 <= now {
            let (_, i, v) = self.schedule[self.next];
            self.next += 1;
            self.apply(law, rel, i as u32, v, Who::Config, 0);
            changed = true;
        }
        while let Ok(Some(c)) = self.control.recv() {
            if c.control_kind() != ControlKind::ParamSet || c.target != self.me {
                continue;
            }
            // `param set` sends a request until it sees it answered: apply it once.
            if c.seed != 0 && c.seed == self.state.last_request {
                continue;
            }
            let who = match c.bits {
                0 => Who::Command { pid: c.topic },
                b => Who::Mavlink {
                    pid: c.topic,
                    system: b & 0xff,
                },
            };
            self.apply(law, rel, c.field, c.value, who, c.seed);
            changed = true;
        }
        let mut mission = None;
        if let Some(rx) = &mut self.mission {
            while let Ok(Some(m)) = rx.recv() {
                mission = Some(m);
            }
        }
        if let Some(m) = mission.filter(|m| m.id != 0 && m.id != self.state.mission_id) {
            self.fly(law, rel, &m);
            changed = true;
        }
        if changed {
            self.next_publish = wall + super::SNAPSHOT_PERIOD_NS;
            self.publish(law, now);
        }
    }

    /// Hands mission `m` to the law; logs it.
    fn fly(&mut self, law: &mut dyn Loop, rel: &Release, m: &Mission) {
        let old = law.mission_progress().map_or(0, |(_, n)| n) as f64;
        let n = (m.count as usize).min(crate::msg::MAX_MISSION);
        let result = match law.set_mission(&m.waypoints[..3 * n]) {
            Ok(()) => 0,
            Err(_) => 4,
        };
        self.state.mission_id = m.id;
        self.state.mission_result = result;
        let e = Entry {
            t_ns: rel.release_ns,
            release: rel.index,
            index: MISSION_ENTRY,
            old,
            new: n as f64,
            who: Who::MavlinkMission {
                pid: m.pid,
                system: m.system,
            },
            result,
        };
        if self.log.len() < self.log.capacity() {
            self.log.push(e);
        } else {
            self.log_dropped += 1;
        }
    }

    /// Checks and applies one change; logs it.
    fn apply(&mut self, law: &mut dyn Loop, rel: &Release, index: u32, v: f64, who: Who, id: u64) {
        let spec = self.specs.get(index as usize);
        let (old, result) = match spec {
            None => (f64::NAN, 1),
            Some(s) => match s.live_range() {
                None => (f64::NAN, 2),
                Some(r) if !r.contains(v) => (law.get_param(s.name).unwrap_or(f64::NAN), 3),
                Some(_) => match law.set_param(s.name, v) {
                    Ok(old) => (old, 0),
                    Err(_) => (law.get_param(s.name).unwrap_or(f64::NAN), 4),
                },
            },
        };
        let st = &mut self.state;
        st.last_old = old;
        st.last_new = if result == 0 { v } else { old };
        st.last_index = index;
        st.last_result = result;
        st.last_request = id;
        match result {
            0 => st.applied += 1,
            _ => st.refused += 1,
        }
        let e = Entry {
            t_ns: rel.release_ns,
            release: rel.index,
            index,
            old,
            new: v,
            who,
            result,
        };
        if self.log.len() < self.log.capacity() {
            self.log.push(e);
        } else {
            self.log_dropped += 1;
        }
    }

    fn publish(&mut self, law: &dyn Loop, now: u64) {
        for (k, &i) in self.live.iter().enumerate() {
            self.state.values[k] = law.get_param(self.specs[i].name).unwrap_or(f64::NAN);
        }
        if let Some((active, n)) = law.mission_progress() {
            self.state.mission_active = active as u32;
            self.state.mission_count = n as u32;
        }
        // A failed publication is not worth stopping a control loop for: the log has it.
        let _ = self.out.publish_at(self.state, now);
    }

    /// The logged changes, with times in seconds after `base_ns`, and how many the log had
    /// no room for.
    pub(super) fn changes(&self, base_ns: u64) -> (Vec<ParamChange>, u64) {
        let v = self
            .log
            .iter()
            .map(|e| ParamChange {
                t_s: e.t_ns.saturating_sub(base_ns) as f64 * 1e-9,
                name: match e.index {
                    MISSION_ENTRY => "mission (waypoints)".to_string(),
                    i => self
                        .specs
                        .get(i as usize)
                        .map_or_else(|| format!("#{i}"), |s| s.name.to_string()),
                },
                old: e.old,
                new: e.new,
                who: match e.who {
                    Who::Config => "config [[param]]".to_string(),
                    Who::Command { pid } => format!("flightloop param set (pid {pid})"),
                    Who::Mavlink { pid, system } => {
                        format!("MAVLink PARAM_SET from system {system} (bridge pid {pid})")
                    }
                    Who::MavlinkMission { pid, system } => {
                        format!("MAVLink mission upload from system {system} (bridge pid {pid})")
                    }
                },
                result: crate::msg::param_refusal(e.result).to_string(),
                release: Some(e.release),
            })
            .collect();
        (v, self.log_dropped)
    }
}

/// The law with its live parameters: each release starts with the changes due.
pub(super) struct Tuned<'a> {
    pub(super) law: &'a mut dyn Loop,
    pub(super) tuner: &'a mut Tuner,
}

impl Loop for Tuned<'_> {
    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        self.tuner.before(rel, self.law);
        self.law.step(rel)
    }
}
