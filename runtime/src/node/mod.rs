//! The anatomy of a loop process: a law behind the [`Loop`] trait, its ports made by a
//! [`NodeContext`], and [`run_node`], which sets up real time, runs the executive, publishes
//! stats snapshots and leaves the loop's histograms and summary in the run directory.
//!
//! Writing a new loop kind means implementing [`Loop`] and a builder that asks the context for
//! its inputs and outputs by port name; the runtime does the rest.
//!
//! In parts: [`context`] (ports, their faults and detectors, parameters), `chores` (what a
//! loop does between releases: stats snapshots and the control topic), `slowed` (the `slow`
//! process fault), `lockstep` (the tick / ack protocol of simulated time), [`files`] (the
//! loop's summary, histograms and fault ledger in the run directory).

mod chores;
pub mod context;
pub mod executor;
pub mod files;
mod lockstep;
pub mod replay;
mod slowed;
pub mod trace;
mod tune;

pub use crate::run_dir::ledger_bin;
pub use context::NodeContext;
pub use files::input_age_tag;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::bus::{Bus, BusError, Qos};
use crate::clock::now_ns;
use crate::config::{KindInfo, LoopConfig, Resolved};
use crate::periodic::{self, Executive, Exit, Release, Schedule, Trigger};
use crate::rt::{self, RtGrant, RtRequest};
use crate::stats::{self, LoopSummary};

/// Topic of the control messages of a run.
pub const CONTROL_TOPIC: &str = "control";

/// QoS of the control topic: every loop of the set reads it (iceoryx2's default of 8
/// subscribers would refuse the ninth loop), the supervisor and tools publish.
pub fn control_qos(resolved: &Resolved) -> Qos {
    Qos::queue(16)
        .max_subscribers(
            2 * (resolved.set.loops.len() + resolved.remote_loops)
                + crate::config::tool_subscribers(&resolved.set),
        )
        .max_publishers(6 + crate::config::tool::extra_subscribers(&resolved.set))
}
/// How often a loop publishes its stats snapshot [ns].
pub const SNAPSHOT_PERIOD_NS: u64 = 100_000_000;

/// The mission topic of loop `name` (a kind that flies waypoints reads it).
pub fn mission_topic(name: &str) -> String {
    format!("mission/{name}")
}

/// The stats topic of loop `name`.
pub fn stats_topic(name: &str) -> String {
    format!("stats/{name}")
}

/// The live-parameter topic of loop `name` (`msg::ParamState`).
pub fn params_topic(name: &str) -> String {
    format!("params/{name}")
}

/// The counters the runtime adds to every loop's own (how the process ran: a late start,
/// lockstep resends and repeats, live requests, allocations, reconnects). They describe the
/// machine's scheduling, not the flight: two lockstep runs of one set may differ in them.
pub const RUNTIME_COUNTERS: [&str; 10] = [
    "late_start_releases",
    "lockstep.tick_resends",
    "lockstep.repeated_ticks",
    "lockstep.recorder_waits",
    "fault.live_requests",
    "fault.live_refused",
    "heap_allocs_in_releases",
    "pool_allocs_in_releases",
    "heap_allocs_in_reconnects",
    "reconnects",
];

/// How long after a fault's window a detection still counts for it [ns]: the next read
/// of the slowest reader (10 Hz), plus the delay of a delay fault.
pub const DETECT_GRACE_NS: u64 = 100_000_000;

/// A control law as the runtime runs it: one call per release, no I/O besides its ports,
/// no allocation.
pub trait Loop {
    /// One release: read inputs, compute, publish outputs.
    fn step(&mut self, rel: &Release) -> Result<(), NodeError>;
    /// Law-specific counters for the summary (saturations, failsafes, ...).
    fn counters(&self, _out: &mut BTreeMap<String, f64>) {}
    /// Law-specific histograms [ns] (e.g. the plant's end-to-end latency), by metric name;
    /// they go into the loop's interval log and summary like the executive's own.
    fn histograms(&self) -> Vec<(&'static str, &hdrhistogram::Histogram<u64>)> {
        vec![]
    }
    /// Gives the law the per-second recorders of its `histograms()`, by name (called once,
    /// before the first release): a law that records each value into it as well gets its
    /// histograms in the interval log second by second, not only as a run total.
    fn attach_intervals(&mut self, _rec: &dyn Fn(&str) -> Option<crate::stats::intervals::Rec>) {}
    /// Called once after the last release, outside the release phase: write logs into the
    /// run directory.
    fn finish(&mut self, _run_dir: &Path) -> Result<(), NodeError> {
        Ok(())
    }
    /// The closed-loop bandwidth of each channel the loop closes, as designed, for the
    /// successive-loop-closure checks (inner loops several times faster than the outer ones,
    /// each well below its own rate). Empty for loops that close no loop.
    fn bandwidths(&self) -> Vec<Bandwidth> {
        vec![]
    }
    /// Findings about the loop's own design made at start-up (e.g. an LQG's fragility).
    fn design_warnings(&self) -> Vec<String> {
        vec![]
    }
    /// Sets live parameter `name` (one its kind declares `.live()`) to `value`, already
    /// checked against the declared range; returns the value it replaces. Called between
    /// releases of the running loop: no allocation, no lock, no I/O.
    fn set_param(&mut self, _name: &str, _value: f64) -> Result<f64, &'static str> {
        Err("this kind applies no change while running")
    }
    /// The current value of live parameter `name`.
    fn get_param(&self, _name: &str) -> Option<f64> {
        None
    }
    /// True for a kind that flies waypoints a running loop may be sent (`mission/<loop>`).
    fn flies_mission(&self) -> bool {
        false
    }
    /// Replaces the waypoints (north, east, down [m], three numbers each) and flies them from
    /// the first, at the start of a release: no allocation, no lock, no syscall.
    fn set_mission(&mut self, _ned: &[f64]) -> Result<(), &'static str> {
        Err("this kind flies no mission")
    }
    /// The active waypoint and how many there are.
    fn mission_progress(&self) -> Option<(usize, usize)> {
        None
    }
}

/// One channel a loop closes: its name, its closed-loop bandwidth [rad/s] and the channels of
/// the loops downstream whose references it sets (its inner loops), by name. The runtime
/// knows nothing of what the names mean; they only have to match between kinds.
#[derive(Debug, Clone, PartialEq)]
pub struct Bandwidth {
    pub channel: &'static str,
    pub rad_s: f64,
    pub drives: &'static [&'static str],
}

/// Errors of a loop process.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("loop {loop_name:?}: {what}")]
    Setup { loop_name: String, what: String },
    #[error("loop {loop_name:?}.params.{field}: {what}")]
    Param {
        loop_name: String,
        field: String,
        what: String,
    },
    #[error("loop {loop_name:?} requires real time (--require-rt) and was refused: {what}")]
    RtRefused { loop_name: String, what: String },
    #[error("loop {loop_name:?}: {what}")]
    Law { loop_name: String, what: String },
    #[error(transparent)]
    Stats(#[from] stats::StatsFileError),
}

/// Where and when a loop process runs.
#[derive(Debug, Clone)]
pub struct NodeSpec {
    pub run_dir: PathBuf,
    pub run_id: String,
    pub loop_name: String,
    pub epoch_ns: u64,
    pub end_ns: u64,
}

/// Builds the law of a loop from its context.
pub type Builder = fn(&mut NodeContext) -> Result<Box<dyn Loop>, NodeError>;

/// Runs loop `spec.loop_name` of `resolved` to the end and leaves `<loop>.json` and
/// `<loop>.hlog` in the run directory. Returns the summary.
pub fn run_node(
    resolved: &Resolved,
    kind: &KindInfo,
    build: Builder,
    spec: &NodeSpec,
) -> Result<LoopSummary, NodeError> {
    periodic::install_stop_handler();
    die_with_supervisor();
    let bus = Bus::new(&spec.run_id, &spec.loop_name)?;
    let Opened {
        mut p,
        mut law,
        mut intervals,
        grant,
        rt_guard: _rt_guard,
    } = open_loop(resolved, kind, build, spec, &bus)?;
    let lp = p.lp;
    let law: &mut dyn Loop = &mut *law;
    let (mut ex, run, result) = p.releases(law, &mut intervals, grant);
    let end_of_log = match p.lockstep.is_some() {
        true => crate::lockstep::time_ns(),
        false => run.end_ns,
    };
    let schedule = ex.schedule;
    let mut summary = files::summarize(
        lp,
        resolved,
        &schedule,
        &mut ex,
        &p.ports,
        law,
        &p.chores,
        p.lockstep.as_ref(),
        run,
    );
    let (changes, dropped) = p.tuner.changes(files::time_base(resolved, spec));
    summary.param_changes = changes;
    if dropped > 0 {
        let n = dropped as f64;
        summary
            .counters
            .insert("param.changes_not_logged".into(), n);
    }
    let log = (intervals, end_of_log);
    files::write_all(resolved, spec, &summary, &ex, &p.ports, law, log)?;
    law.finish(&spec.run_dir)?;
    result?;
    Ok(summary)
}

/// A loop set up as its process has it before its releases.
struct Opened<'a> {
    /// Its ports, chores, tuner and read trace.
    p: Process<'a>,
    /// Its law, slowed where a slow fault aims at it.
    law: Box<dyn Loop>,
    intervals: crate::stats::intervals::IntervalLog,
    /// What the real-time settings granted, and the settings held for the run.
    grant: RtGrant,
    rt_guard: rt::RtGuard,
}

/// Sets up loop `spec.loop_name` of `resolved` on `bus`: its law from `build`, its ports,
/// chores, tuner, trace and interval log, then its real-time settings.
fn open_loop<'a>(
    resolved: &'a Resolved,
    kind: &KindInfo,
    build: Builder,
    spec: &'a NodeSpec,
    bus: &Bus,
) -> Result<Opened<'a>, NodeError> {
    let lp = resolved
        .loop_named(&spec.loop_name)
        .ok_or_else(|| NodeError::Setup {
            loop_name: spec.loop_name.clone(),
            what: "no such loop in the run's config".into(),
        })?;
    let mut ctx = NodeContext::new(bus, resolved, lp, kind);
    ctx.fault_base_ns = files::time_base(resolved, spec);
    ctx.run_dir = Some(spec.run_dir.clone());
    ctx.known_params()?;
    let mut law = build(&mut ctx)?;
    let mut p = Process::new(
        bus,
        resolved,
        (lp, kind),
        spec,
        &mut ctx,
        law.flies_mission(),
    )?;
    if resolved.set.run.mcap {
        p.trace = Some(read_trace(resolved, lp, spec, p.ports.inputs.len())?);
    }
    // Before the real-time settings: the log's writer thread must not inherit them.
    let intervals = files::open_interval_log(spec, resolved, lp, &p.ports, &mut *law)?;
    let (grant, rt_guard) = apply_rt(resolved, lp)?;
    let law: Box<dyn Loop> =
        match slowed::Slowed::windows(resolved, lp, files::time_base(resolved, spec)) {
            None => law,
            Some(w) => Box::new(slowed::Slowed::new(law, w)),
        };
    Ok(Opened {
        p,
        law,
        intervals,
        grant,
        rt_guard,
    })
}

/// The read trace of this process (`<loop>.<pid>.reads`, for replay), sized for the run.
fn read_trace(
    resolved: &Resolved,
    lp: &LoopConfig,
    spec: &NodeSpec,
    inputs: usize,
) -> Result<trace::Trace, NodeError> {
    let path = spec
        .run_dir
        .join(crate::run_dir::reads_file(&lp.name, std::process::id()));
    let rows = (resolved.set.run.duration_s * lp.rate_hz as f64).ceil() as usize + 64;
    trace::Trace::create(&path, inputs, rows).map_err(|e| NodeError::Setup {
        loop_name: lp.name.clone(),
        what: format!("cannot create the read trace {}: {e}", path.display()),
    })
}

/// A loop process between its set-up and its files.
struct Process<'a> {
    lp: &'a LoopConfig,
    spec: &'a NodeSpec,
    trigger: Trigger,
    ports: context::Ports,
    lockstep: Option<lockstep::LockstepPorts>,
    chores: chores::Chores<'a>,
    tuner: tune::Tuner,
    /// What each release read (with run.mcap on: replay needs both).
    trace: Option<trace::Trace>,
}

impl<'a> Process<'a> {
    /// The process of loop `lp` (of `kind`): the ports its law's builder declared in
    /// `ctx`, the lockstep ports, the chores and the tuner.
    fn new(
        bus: &Bus,
        resolved: &'a Resolved,
        (lp, kind): (&'a LoopConfig, &KindInfo),
        spec: &'a NodeSpec,
        ctx: &mut NodeContext,
        flies_mission: bool,
    ) -> Result<Self, NodeError> {
        Ok(Process {
            lp,
            spec,
            trigger: ctx.take_trigger().unwrap_or(Trigger::Time),
            ports: ctx.take_ports(),
            lockstep: match resolved.set.run.lockstep {
                true => Some(lockstep::LockstepPorts::new(
                    bus,
                    resolved,
                    lp,
                    &spec.run_dir,
                )?),
                false => None,
            },
            chores: chores::Chores::new(bus, resolved, lp)?,
            tuner: tune::Tuner::new(
                bus,
                resolved,
                lp,
                kind,
                files::time_base(resolved, spec),
                flies_mission,
            )?,
            trace: None,
        })
    }

    /// The release phase: joins the grid, connects to the peers just before the first
    /// release, runs the law to the end (or a stop) and counts what the allocator saw.
    fn releases(
        &mut self,
        law: &mut dyn Loop,
        intervals: &mut crate::stats::intervals::IntervalLog,
        grant: RtGrant,
    ) -> (Executive, files::RunEnd, Result<Exit, NodeError>) {
        let schedule = schedule_of(self.lp, self.spec);
        let mut ex = Executive::new(schedule);
        ex.stats.intervals = Some(std::array::from_fn(|i| intervals.rec(i)));
        let start = now_ns();
        ex.join_grid_at(start);
        let late_start = ex.next_index();
        let on_grid = schedule.release_ns(late_start).max(start);
        // Every process of the run set up its ports during the start-up time; connect to
        // their subscribers just before the first release, so that no release pays for it.
        // In lockstep the processes start together at a barrier instead, connected before
        // they pass its second half, and the releases begin there.
        let first_release = match &self.lockstep {
            None => {
                crate::clock::sleep_until(
                    on_grid.saturating_sub(2_000_000),
                    periodic::stop_requested,
                );
                self.ports.connect();
                self.chores.connect();
                self.tuner.connect();
                on_grid
            }
            Some(ls) => {
                ls.start(&mut || {
                    self.ports.connect();
                    self.chores.connect();
                    self.tuner.connect();
                });
                now_ns()
            }
        };
        self.chores.next_snapshot = first_release + SNAPSHOT_PERIOD_NS;
        let counts = files::ReleaseCounts::enter();
        if self.lockstep.is_some() {
            // Simulated time from 0, each interval one simulated second (see IntervalLog).
            intervals.wait_for_writer();
            intervals.start(0);
        } else {
            intervals.start(first_release);
        }
        let (chores, ports, trace) = (&mut self.chores, &self.ports, &mut self.trace);
        let mut after = |rel: &Release, st: &stats::LoopStats| {
            intervals.tick(rel.wake_ns);
            if let Some(t) = trace.as_mut() {
                t.row(rel.index, rel.wake_ns, &ports.inputs);
            }
            chores.after(rel, st, ports);
        };
        let mut tuned = tune::Tuned {
            law,
            tuner: &mut self.tuner,
        };
        let result = match self.lockstep.as_mut() {
            None => ex.run(&self.trigger, |rel| tuned.step(rel), &mut after),
            Some(ls) => lockstep::drive(&mut ex, ls, &mut tuned, &mut after),
        };
        let counts = counts.leave();
        let run = files::RunEnd {
            exit: exit_name(&result, self.chores.stop_cmd),
            trigger: trigger_name(&self.trigger, self.lockstep.is_some()),
            late_start,
            first_release,
            end_ns: now_ns(),
            counts,
            grant,
        };
        (ex, run, result)
    }
}

/// The executive's schedule of loop `lp` in the run `spec`.
fn schedule_of(lp: &LoopConfig, spec: &NodeSpec) -> Schedule {
    Schedule {
        epoch_ns: spec.epoch_ns,
        phase_ns: lp.phase_us * 1000,
        period_ns: lp.period_ns(),
        deadline_ns: lp.deadline_ns(),
        end_ns: spec.end_ns,
        overrun: lp.overrun,
    }
}

/// The child dies with its supervisor instead of orphaning.
fn die_with_supervisor() {
    // SAFETY: plain prctl with integer arguments.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGTERM as libc::c_ulong,
            0,
            0,
            0,
        )
    };
}

/// Applies the loop's real-time requests; an incomplete grant is an error when the run
/// requires real time, else it is reported with the loop.
fn apply_rt(resolved: &Resolved, lp: &LoopConfig) -> Result<(RtGrant, rt::RtGuard), NodeError> {
    let run = &resolved.set.run;
    let (grant, guard) = rt::apply(&RtRequest {
        core: lp.core,
        fifo_priority: resolved.priority_of(lp),
        mlockall: run.mlockall,
        prefault_stack_bytes: 256 * 1024,
        timer_slack_1ns: true,
        cpu_dma_latency: run.cpu_dma_latency,
    });
    if run.require_rt && !grant.complete() {
        return Err(NodeError::RtRefused {
            loop_name: lp.name.clone(),
            what: grant.warnings.join("; "),
        });
    }
    Ok((grant, guard))
}

/// How the loop ended, for its summary.
fn exit_name(result: &Result<Exit, NodeError>, stop_cmd: bool) -> String {
    match result {
        Ok(Exit::End) => "end".to_string(),
        Ok(Exit::Stopped) if stop_cmd => "stop-command".to_string(),
        Ok(Exit::Stopped) => "signal".to_string(),
        Err(e) => format!("error: {e}"),
    }
}

/// What released the loop, for its summary.
fn trigger_name(trigger: &Trigger, lockstep: bool) -> &'static str {
    match (trigger, lockstep) {
        (_, true) => "lockstep",
        (Trigger::Time, _) => "time",
        (Trigger::Data { .. }, _) => "data",
    }
}
