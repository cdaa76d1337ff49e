//! The one-thread executor of a lockstep set (`flightloop sim`, DESIGN.md "Time"): every
//! loop of the set in this thread, stepped in the order of simulated time.
//!
//! In lockstep the order of a tick is fixed: every loop due on tick k steps at simulated time
//! k dt, reading the master's state of tick k and the others' outputs of earlier ticks
//! (`lockstep::visible`), then the master steps over [k, k+1). A loop's samples become
//! visible to the others only at the next tick, so the order of the followers within a tick
//! does not matter, and one thread that steps them and then the master gives the
//! trajectory of `run --lockstep`'s processes, bit for bit, with none of their handshakes:
//! no tick or acknowledgement samples, no doorbells, no start barrier, no threads of its
//! own (each loop's interval log keeps its writer thread).
//!
//! Each loop is the same as in its process: its own iceoryx2 node, ports, checks, faults,
//! chores (stats snapshots, the control topic), tuner, read trace and files; the samples
//! cross iceoryx2 shared memory inside this process. Before each step the executor sets the
//! thread's lockstep time base to that loop's (its tick, its simulated time, whether it is
//! the master), which in a process of its own each loop sets once.

use super::{files, lockstep, tune, Builder, Loop, NodeError, NodeSpec, Process};
use crate::bus::Bus;
use crate::clock::now_ns;
use crate::config::{KindInfo, Resolved};
use crate::periodic::{self, Executive, Exit};
use crate::stats::LoopSummary;

/// One loop of the set, set up.
struct Stepped<'a> {
    p: Process<'a>,
    law: Box<dyn Loop>,
    ex: Executive,
    intervals: crate::stats::intervals::IntervalLog,
    grant: crate::rt::RtGrant,
    late_start: u64,
    first_release: u64,
    /// Its simulated time at its last step [ns] (the end of its interval log).
    last_ns: u64,
    master: bool,
    divisor: u64,
    /// What the release phase allocated in its steps (heap, pool) [count].
    allocs: (u64, u64),
}

/// A set stepped to its end: each loop's summary (in the set's order) and the pace of its
/// ticks.
#[derive(Debug)]
pub struct SetRun {
    pub summaries: Vec<LoopSummary>,
    /// Ticks of the base rate stepped.
    pub ticks: u64,
    /// Wall time of the ticks alone (not the set-up, not the files) [s].
    pub ticks_s: f64,
}

/// A loop of the set that failed, and why: the set's end.
#[derive(Debug)]
pub struct Failed {
    pub loop_name: String,
    pub error: NodeError,
}

impl std::fmt::Display for Failed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.error)
    }
}

/// Runs every loop of the lockstep set `resolved` in this thread to the end of simulated
/// time (or a stop request) and leaves each loop's files in the run directory, as its
/// process would. `loops` gives each loop's kind and builder, `specs` its run, in the set's
/// order. Returns the summaries, in that order. A loop that cannot be set up ends the set
/// before any step; one that fails in a step ends it there: its summary names its error,
/// the others' say they were stopped.
pub fn run_set(
    resolved: &Resolved,
    loops: &[(KindInfo, Builder)],
    specs: &[NodeSpec],
) -> Result<SetRun, Failed> {
    periodic::install_stop_handler();
    let buses = specs
        .iter()
        .map(|s| Bus::new(&s.run_id, &s.loop_name).map_err(|e| failed(&s.loop_name, e.into())))
        .collect::<Result<Vec<_>, _>>()?;
    let mut set = vec![];
    for ((spec, bus), (kind, build)) in specs.iter().zip(&buses).zip(loops) {
        set.push(open(resolved, kind, *build, spec, bus).map_err(|e| failed(&spec.loop_name, e))?);
    }
    begin(&mut set);
    let counts = files::ReleaseCounts::enter();
    let t0 = now_ns();
    let ticked = tick(&mut set, resolved);
    let t_end = now_ns();
    let counts = counts.leave();
    // Every loop's files, the failed one's with its error; the first error of all is the
    // set's (a failed step, else a loop that could not write its files).
    let mut failure = ticked.failure;
    let mut summaries = vec![];
    let mut first_err: Option<Failed> = None;
    for (i, s) in set.into_iter().enumerate() {
        let name = s.p.lp.name.clone();
        let result = match failure.take_if(|(f, _)| *f == i) {
            Some((_, e)) => Err(e),
            None => Ok(ticked.exit.clone()),
        };
        let (summary, error) = s.finish(resolved, result, (&counts, t_end));
        if let Some(e) = error {
            first_err.get_or_insert_with(|| failed(&name, e));
        }
        summaries.extend(summary);
    }
    match first_err {
        Some(e) => Err(e),
        None => Ok(SetRun {
            summaries,
            ticks: ticked.ticks,
            ticks_s: (t_end - t0) as f64 * 1e-9,
        }),
    }
}

fn failed(loop_name: &str, error: NodeError) -> Failed {
    Failed {
        loop_name: loop_name.to_string(),
        error,
    }
}

/// Every loop's ports exist: connects them all, then begins the releases together at
/// simulated time 0 (the processes' start barrier does this across processes).
fn begin(set: &mut [Stepped<'_>]) {
    for s in set.iter() {
        s.p.ports.connect();
        s.p.chores.connect();
        s.p.tuner.connect();
    }
    let first = now_ns();
    for s in set.iter_mut() {
        s.first_release = first;
        s.p.chores.next_snapshot = first + super::SNAPSHOT_PERIOD_NS;
        s.intervals.wait_for_writer();
        s.intervals.start(0);
    }
}

/// How the ticks ended.
struct Ticked {
    /// Ticks stepped whole.
    ticks: u64,
    exit: Exit,
    /// The loop (its index in the set) whose step failed, and why.
    failure: Option<(usize, NodeError)>,
}

/// Steps the set over simulated time: on each tick k the followers due on it, then the
/// master over [k, k+1), each with the thread's lockstep time base set to its own.
fn tick(set: &mut [Stepped<'_>], resolved: &Resolved) -> Ticked {
    let master_source = crate::msg::source_id(resolved.lockstep_master());
    let base = resolved.set.run.base_rate_hz;
    let dt = crate::clock::NS_PER_S / base as u64;
    let ticks = (resolved.set.run.duration_s * base as f64).round() as u64;
    for k in 0..ticks {
        for pass in [false, true] {
            for (i, s) in set.iter_mut().enumerate().filter(|(_, s)| s.master == pass) {
                if !s.master && !k.is_multiple_of(s.divisor) {
                    continue;
                }
                let (tick, t_ns, index) = match s.master {
                    true => (k + 1, (k + 1) * dt, k),
                    false => (k, k * dt, k / s.divisor),
                };
                crate::lockstep::enable(master_source, s.master);
                crate::lockstep::set_time(tick, t_ns);
                if let Err(e) = s.step(index, t_ns) {
                    return Ticked {
                        ticks: k,
                        exit: Exit::Stopped,
                        failure: Some((i, e)),
                    };
                }
            }
        }
        if periodic::stop_requested() {
            return Ticked {
                ticks: k + 1,
                exit: Exit::Stopped,
                failure: None,
            };
        }
    }
    Ticked {
        ticks,
        exit: Exit::End,
        failure: None,
    }
}

/// Sets up loop `spec.loop_name` as its process does before its releases.
fn open<'a>(
    resolved: &'a Resolved,
    kind: &KindInfo,
    build: Builder,
    spec: &'a NodeSpec,
    bus: &Bus,
) -> Result<Stepped<'a>, NodeError> {
    let super::Opened {
        p,
        law,
        intervals,
        grant,
        rt_guard: _,
    } = super::open_loop(resolved, kind, build, spec, bus)?;
    let lp = p.lp;
    let mut ex = Executive::new(super::schedule_of(lp, spec));
    let start = now_ns();
    ex.join_grid_at(start);
    let late_start = ex.next_index();
    let divisor = p.lockstep.as_ref().map_or(1, |l| l.divisor());
    let mut s = Stepped {
        p,
        law,
        ex,
        intervals,
        grant,
        late_start,
        first_release: start,
        last_ns: 0,
        master: lp.name == resolved.lockstep_master(),
        divisor,
        allocs: (0, 0),
    };
    s.ex.stats.intervals = Some(std::array::from_fn(|i| s.intervals.rec(i)));
    Ok(s)
}

impl Stepped<'_> {
    /// Release `index` at simulated time `t_ns`, and what follows it in a loop's process:
    /// its interval log, read trace and chores.
    fn step(&mut self, index: u64, t_ns: u64) -> Result<(), NodeError> {
        let (heap, pool) = crate::alloc::release_phase_counts();
        let mut tuned = tune::Tuned {
            law: &mut *self.law,
            tuner: &mut self.p.tuner,
        };
        let rel = lockstep::step(&mut self.ex, &mut tuned, index, t_ns)?;
        self.last_ns = t_ns;
        self.intervals.tick(rel.wake_ns);
        if let Some(t) = self.p.trace.as_mut() {
            t.row(rel.index, rel.wake_ns, &self.p.ports.inputs);
        }
        self.p.chores.after(&rel, &self.ex.stats, &self.p.ports);
        let (h, q) = crate::alloc::release_phase_counts();
        self.allocs.0 += h - heap;
        self.allocs.1 += q - pool;
        Ok(())
    }

    /// The loop's summary and files, as its process leaves them (its exit named by
    /// `result`, its active time ending with the set's ticks at `end.1`), and its error:
    /// `result`'s, else one writing its files.
    fn finish(
        self,
        resolved: &Resolved,
        result: Result<Exit, NodeError>,
        end: (&files::ReleaseCounts, u64),
    ) -> (Option<LoopSummary>, Option<NodeError>) {
        let exit = super::exit_name(&result, self.p.chores.stop_cmd);
        match (self.files(resolved, exit, end), result) {
            (Ok(s), Ok(_)) => (Some(s), None),
            (Ok(s), Err(e)) => (Some(s), Some(e)),
            (Err(e), Ok(_)) => (None, Some(e)),
            (Err(_), Err(e)) => (None, Some(e)),
        }
    }

    fn files(
        mut self,
        resolved: &Resolved,
        exit: String,
        (counts, end_ns): (&files::ReleaseCounts, u64),
    ) -> Result<LoopSummary, NodeError> {
        let run = files::RunEnd {
            exit,
            trigger: super::trigger_name(&self.p.trigger, true),
            late_start: self.late_start,
            first_release: self.first_release,
            // The end of the set's ticks, not of the files of the loops before this one.
            end_ns,
            counts: counts.share(self.allocs),
            grant: self.grant,
        };
        let schedule = self.ex.schedule;
        let law: &mut dyn Loop = &mut *self.law;
        let mut summary = files::summarize(
            self.p.lp,
            resolved,
            &schedule,
            &mut self.ex,
            &self.p.ports,
            law,
            &self.p.chores,
            self.p.lockstep.as_ref(),
            run,
        );
        let (changes, dropped) = self
            .p
            .tuner
            .changes(files::time_base(resolved, self.p.spec));
        summary.param_changes = changes;
        if dropped > 0 {
            summary
                .counters
                .insert("param.changes_not_logged".into(), dropped as f64);
        }
        let log = (self.intervals, self.last_ns);
        files::write_all(
            resolved,
            self.p.spec,
            &summary,
            &self.ex,
            &self.p.ports,
            law,
            log,
        )?;
        law.finish(&self.p.spec.run_dir)?;
        Ok(summary)
    }
}
