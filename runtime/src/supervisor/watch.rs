//! One run of a loop set as processes: the run directory's first files, the children,
//! and the watch loop every 10 ms (ended children and the restart policy, due restarts,
//! process faults, the end of the run, Ctrl-C), then the report.

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

use super::progress::Progress;
use super::recording::{Recorder, TableTool};
use super::{
    create_run_dir, run_id_of, signal_name, ProcessEvent, RunOptions, SupervisorError, GRACE_NS,
};
use crate::bus;
use crate::clock::{now_ns, NS_PER_S};
use crate::config::tool::ToolProcess;
use crate::config::{Resolved, Restart};
use crate::fault::{FaultConfig, FaultKind};
use crate::periodic;
use crate::report::{self, Report};

/// One child as the supervisor sees it.
struct Watched {
    name: String,
    child: Child,
    ended: Option<String>,
    started_ns: u64,
}

/// A process fault of the run: (fault, started, finished).
struct ProcessFault<'a> {
    f: &'a FaultConfig,
    started: bool,
    finished: bool,
}

/// The supervisor's state during one run.
struct Supervision<'a> {
    resolved: &'a Resolved,
    opts: &'a RunOptions,
    run_dir: PathBuf,
    epoch_ns: u64,
    end_ns: u64,
    wall_end_ns: u64,
    lockstep: bool,
    children: Vec<Watched>,
    events: Vec<ProcessEvent>,
    progress: Progress,
    interrupted: bool,
    term_sent_at: Option<u64>,
    /// The wall-clock bound of a lockstep run stopped its loops before simulated time ended.
    wall_limit_hit: bool,
    faults: Vec<ProcessFault<'a>>,
    hogs: Vec<Child>,
    /// Loops whose last death was an injected kill: (loop, time of the kill).
    killed_by_fault: Vec<(String, u64)>,
    /// Restarts so far, per loop.
    restarts: BTreeMap<String, u32>,
    /// Restarts due: (loop, due time).
    due_restarts: Vec<(String, u64)>,
    /// Quick failures in a row (instances that lived under a second), per loop.
    quick_failures: BTreeMap<String, u32>,
    /// The MCAP recorder (`run.mcap`), or why it is not running.
    recorder: Result<Option<Recorder>, String>,
    /// The processes of the tools' tables (`[mavlink]`: the table's vehicle's bridge, then
    /// each of `[mavlink.vehicles]`'; `[zenoh]`: this host's bridge when topics cross
    /// hosts), each running or why it is not.
    bridges: Vec<Started>,
}

/// A process of a tool's table, and it running or why it is not.
type Started = (ToolProcess, Result<TableTool, String>);

/// The processes of the tools' tables, before the loops (the MAVLink bridges of
/// `[mavlink]`: the table's vehicle's, then each of its `vehicles`; this host's Zenoh bridge
/// when topics cross hosts), each running or why it is not. In lockstep one the run cannot
/// go on without (`lockstep_needs_it`: simulated time needs the Zenoh bridge at the start
/// barrier, and without it the loops would wait there until the wall-clock bound) is an
/// error.
fn start_tools(
    resolved: &Resolved,
    opts: &RunOptions,
    run_dir: &Path,
) -> Result<Vec<Started>, SupervisorError> {
    let mut out = vec![];
    for (t, p) in crate::config::tool::processes_of(resolved) {
        let b = TableTool::start(&opts.exe, run_dir, p.clone(), t.what);
        match &b {
            Err(e) if p.lockstep_needs_it && resolved.set.run.lockstep => {
                return Err(SupervisorError::NoLockstepBridge {
                    what: t.what.trim_start_matches("the "),
                    why: e.clone(),
                })
            }
            Err(e) if opts.verbose || p.lockstep_needs_it => {
                eprintln!("flightloop: warning: no {} ({}): {e}", t.what, p.label)
            }
            _ => {}
        }
        out.push((p, b));
    }
    Ok(out)
}

/// Runs `resolved` once, as it is (no warm-up): see `supervisor::run`.
pub(super) fn run_once(
    resolved: &Resolved,
    opts: &RunOptions,
) -> Result<(PathBuf, Report), SupervisorError> {
    periodic::install_stop_handler();
    let (cleaned, _) = bus::cleanup_dead_nodes();
    let run_dir = create_run_dir(&opts.runs_root)?;
    let run_id = run_id_of(&run_dir);
    write_first_files(resolved, opts, &run_dir)?;
    let set = &resolved.set;
    // Before the loops: it subscribes to every topic first, so it sees their first samples.
    let recorder = match set.run.mcap {
        true => Recorder::start(&opts.exe, &run_dir).map(Some),
        false => Ok(None),
    };
    if let (Err(e), true) = (&recorder, opts.verbose) {
        eprintln!("flightloop: warning: no run.mcap: {e}");
    }
    let bridges = start_tools(resolved, opts, &run_dir)?;
    let startup_ns = set.run.startup_ms.saturating_mul(1_000_000);
    let duration_ns = (set.run.duration_s * 1e9) as u64;
    let epoch_ns = now_ns() + startup_ns;
    // In lockstep the loops end when the master's simulated time is over; the wall clock
    // only bounds how long the supervisor waits for that.
    let lockstep = set.run.lockstep;
    let (end_ns, wall_end_ns) = match lockstep {
        true => (
            u64::MAX / 4,
            epoch_ns + (20 * duration_ns).max(30 * NS_PER_S),
        ),
        false => (epoch_ns + duration_ns, epoch_ns + duration_ns),
    };
    if opts.verbose {
        say_start(resolved, &run_id, &run_dir, cleaned);
    }
    let mut s = Supervision {
        resolved,
        opts,
        run_dir,
        epoch_ns,
        end_ns,
        wall_end_ns,
        lockstep,
        children: vec![],
        events: vec![],
        progress: Progress::new(resolved, &run_id, opts.verbose),
        interrupted: false,
        term_sent_at: None,
        wall_limit_hit: false,
        faults: process_faults(set),
        hogs: vec![],
        killed_by_fault: vec![],
        restarts: BTreeMap::new(),
        due_restarts: vec![],
        quick_failures: BTreeMap::new(),
        recorder,
        bridges,
    };
    s.start_children()?;
    s.watch();
    s.finish()
}

/// The line a verbose run starts with, and the dead nodes it cleaned.
fn say_start(resolved: &Resolved, run_id: &str, run_dir: &Path, cleaned: u64) {
    let set = &resolved.set;
    eprintln!(
        "flightloop: run {} ({}), {} loops, {:.1} s, directory {}",
        run_id,
        set.run.name,
        set.loops.len(),
        set.run.duration_s,
        run_dir.display()
    );
    if cleaned > 0 {
        eprintln!("flightloop: removed the shared memory of {cleaned} dead iceoryx2 nodes");
    }
}

/// The process faults the supervisor applies itself (kills, hangs, hogs; a slow release is
/// the loop's own).
fn process_faults(set: &crate::config::LoopSet) -> Vec<ProcessFault<'_>> {
    set.faults
        .iter()
        .filter(|f| f.kind.is_process() && f.kind != FaultKind::Slow)
        .map(|f| ProcessFault {
            f,
            started: false,
            finished: false,
        })
        .collect()
}

/// The resolved config as given and what the machine does to real-time loops (for the
/// report's machine section); and what shares the cores this set pins (real time only:
/// lockstep does not pin).
fn write_first_files(
    resolved: &Resolved,
    opts: &RunOptions,
    run_dir: &std::path::Path,
) -> Result<(), SupervisorError> {
    let io = |source| SupervisorError::RunDir {
        path: run_dir.display().to_string(),
        source,
    };
    std::fs::write(run_dir.join(crate::run_dir::CONFIG), &opts.config_text).map_err(io)?;
    let mut machine = crate::machine::Machine::probe();
    // Before any process of the run starts: each is handed this base (clock::ENV).
    let run = &resolved.set.run;
    machine.time_base = Some(crate::clock::for_run(
        run.time_base,
        run.lockstep,
        &machine.counter_flags,
        machine.clocksource.as_deref(),
    ));
    if let Ok(json) = serde_json::to_string_pretty(&machine) {
        std::fs::write(run_dir.join(crate::machine::FILE), json).map_err(io)?;
    }
    if opts.verbose && !resolved.set.run.lockstep {
        for w in machine.core_warnings(&crate::machine::pinned_cores(resolved)) {
            eprintln!("flightloop: warning: {w}");
        }
    }
    Ok(())
}

impl Supervision<'_> {
    fn io_error(&self, source: std::io::Error) -> SupervisorError {
        SupervisorError::RunDir {
            path: self.run_dir.display().to_string(),
            source,
        }
    }

    /// Seconds after the epoch.
    fn t_of(&self, now: u64) -> f64 {
        (now as f64 - self.epoch_ns as f64) * 1e-9
    }

    fn spawn(&self, name: &str) -> Result<Child, SupervisorError> {
        Command::new(&self.opts.exe)
            .arg("node")
            .arg(name)
            .arg("--run")
            .arg(&self.run_dir)
            .arg("--epoch-ns")
            .arg(self.epoch_ns.to_string())
            .arg("--end-ns")
            .arg(self.end_ns.to_string())
            .env(crate::clock::ENV, crate::clock::env_value())
            .stdin(Stdio::null())
            .spawn()
            .map_err(|source| SupervisorError::Spawn {
                loop_name: name.to_string(),
                exe: self.opts.exe.display().to_string(),
                source,
            })
    }

    /// Spawns every loop (all or none) and writes the run's time base and pids.
    fn start_children(&mut self) -> Result<(), SupervisorError> {
        for lp in &self.resolved.set.loops {
            match self.spawn(&lp.name) {
                Ok(child) => self.children.push(Watched {
                    name: lp.name.clone(),
                    child,
                    ended: None,
                    started_ns: now_ns(),
                }),
                Err(e) => {
                    stop_all(&mut self.children);
                    return Err(e);
                }
            }
        }
        let pids: Vec<(String, u32)> = self
            .children
            .iter()
            .map(|c| (c.name.clone(), c.child.id()))
            .collect();
        let pids_json = serde_json::to_string_pretty(&pids).unwrap_or_default();
        // The time base of the run, for tools that act on it live (`flightloop inject`).
        let epoch = format!(
            "{{\"epoch_ns\": {}, \"end_ns\": {}}}\n",
            self.epoch_ns, self.end_ns
        );
        std::fs::write(self.run_dir.join(crate::run_dir::EPOCH), epoch)
            .map_err(|e| self.io_error(e))?;
        std::fs::write(self.run_dir.join(crate::run_dir::PIDS), pids_json)
            .map_err(|e| self.io_error(e))
    }

    /// Watches the children until every one has ended and no restart is due.
    fn watch(&mut self) {
        loop {
            let now = now_ns();
            self.reap(now);
            self.restart_due(now);
            self.process_faults(now);
            if self.children.iter().all(|w| w.ended.is_some()) && self.due_restarts.is_empty() {
                break;
            }
            self.stop_when_due(now);
            for (name, pid, first) in self.progress.update() {
                self.events.push(ProcessEvent {
                    loop_name: name,
                    pid,
                    t_s: self.t_of(first),
                    what: "first release of the new process (from its first stats snapshot)".into(),
                    failure: false,
                    lost: None,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Books every child that ended since the last look, with the restart policy's answer.
    fn reap(&mut self, now: u64) {
        for k in 0..self.children.len() {
            if self.children[k].ended.is_some() {
                continue;
            }
            if let Ok(Some(status)) = self.children[k].child.try_wait() {
                self.ended(k, status, now);
            }
        }
    }

    /// Child `k` ended with `status` at `now`.
    fn ended(&mut self, k: usize, status: ExitStatus, now: u64) {
        let early = !self.lockstep && now + NS_PER_S / 10 < self.end_ns;
        let (mut what, failure) = match (status.code(), status.signal()) {
            (Some(0), _) => ("exited normally".to_string(), false),
            (Some(c), _) => (format!("exited with status {c}"), true),
            (None, Some(s)) => (
                format!("killed by signal {s} ({})", signal_name(s)),
                self.term_sent_at.is_none(),
            ),
            _ => ("ended".to_string(), true),
        };
        let stopping = self.interrupted || self.term_sent_at.is_some();
        let mut failure = failure || (early && !stopping && status.code() != Some(0));
        let name = self.children[k].name.clone();
        let injected = self.killed_by_fault.iter().position(|(n, _)| *n == name);
        if let Some(i) = injected {
            self.killed_by_fault.swap_remove(i);
            what.push_str(" (injected)");
        }
        if let Some((restart, scheduled)) = self.restart_policy(k, failure, early, now) {
            what.push_str(&restart);
            // Recovered by policy: an injected kill is not a run failure.
            if scheduled {
                failure = failure && injected.is_none();
            }
        }
        let w = &self.children[k];
        if self.opts.verbose && failure {
            self.progress.println(&format!(
                "flightloop: loop {:?} (pid {}) {what}",
                w.name,
                w.child.id()
            ));
        }
        self.events.push(ProcessEvent {
            loop_name: w.name.clone(),
            pid: w.child.id(),
            t_s: self.t_of(now),
            what: what.clone(),
            failure,
            lost: (status.code() != Some(0))
                .then(|| self.progress.last_of(&w.name))
                .flatten(),
        });
        self.children[k].ended = Some(what);
    }

    /// The restart policy of child `k`'s loop: schedules a restart with its backoff (it
    /// doubles with each quick failure in a row and starts again after a stable instance)
    /// and says so (true), or says that the limit is reached (false); None when no restart
    /// is wanted.
    fn restart_policy(
        &mut self,
        k: usize,
        failure: bool,
        early: bool,
        now: u64,
    ) -> Option<(String, bool)> {
        let w = &self.children[k];
        let lp = self.resolved.loop_named(&w.name)?;
        let wants = match lp.restart {
            Restart::Never => false,
            Restart::OnFailure => failure,
            Restart::Always => early,
        };
        let n = self.restarts.get(&w.name).copied().unwrap_or(0);
        let quick = self.quick_failures.entry(w.name.clone()).or_insert(0u32);
        if now.saturating_sub(w.started_ns) < NS_PER_S {
            *quick += 1;
        } else {
            *quick = 0;
        }
        let stopping = self.interrupted || self.term_sent_at.is_some();
        let restarts = wants && early && !stopping && !self.lockstep;
        if !restarts {
            return None;
        }
        if n >= lp.restart_limit {
            return Some((
                format!("; restart limit {} reached", lp.restart_limit),
                false,
            ));
        }
        let backoff = (lp.restart_backoff_ms * 1_000_000) << (*quick).min(10);
        self.due_restarts.push((w.name.clone(), now + backoff));
        self.restarts.insert(w.name.clone(), n + 1);
        let what = format!(
            "; restart {} of {} in {} ms",
            n + 1,
            lp.restart_limit,
            backoff / 1_000_000
        );
        Some((what, true))
    }

    /// Due restarts: the dead node's shared memory first, then the same command line.
    fn restart_due(&mut self, now: u64) {
        let mut k = 0;
        while k < self.due_restarts.len() {
            if self.due_restarts[k].1 > now || self.term_sent_at.is_some() {
                k += 1;
                continue;
            }
            let (name, _) = self.due_restarts.swap_remove(k);
            bus::cleanup_dead_nodes();
            match self.spawn(&name) {
                Ok(child) => {
                    self.events.push(ProcessEvent {
                        loop_name: name.clone(),
                        pid: child.id(),
                        t_s: self.t_of(now_ns()),
                        what: "restarted".into(),
                        failure: false,
                        lost: None,
                    });
                    self.children.push(Watched {
                        name,
                        child,
                        ended: None,
                        started_ns: now_ns(),
                    });
                }
                Err(e) => self.events.push(ProcessEvent {
                    loop_name: name,
                    pid: 0,
                    t_s: self.t_of(now),
                    what: format!("restart failed: {e}"),
                    failure: true,
                    lost: None,
                }),
            }
        }
    }

    /// Starts the process faults that are due, and ends the hangs whose time is over.
    fn process_faults(&mut self, now: u64) {
        let t = self.t_of(now);
        for i in 0..self.faults.len() {
            let f = self.faults[i].f;
            let target = f.target.as_deref().unwrap_or("");
            let pid = self
                .children
                .iter()
                .rev()
                .find(|w| w.name == target && w.ended.is_none())
                .map(|w| w.child.id() as libc::pid_t);
            if !self.faults[i].started && t >= f.start_s && self.term_sent_at.is_none() {
                self.faults[i].started = true;
                let what = self.start_fault(i, pid, now);
                self.events.push(ProcessEvent {
                    loop_name: target.to_string(),
                    pid: pid.unwrap_or(0) as u32,
                    t_s: t,
                    what,
                    failure: false,
                    lost: None,
                });
            }
            let pf = &mut self.faults[i];
            if pf.started && !pf.finished && t >= f.end_s() {
                pf.finished = true;
                if f.kind == FaultKind::Hang {
                    if let Some(p) = pid {
                        // SAFETY: kill on a child we spawned and have not reaped.
                        unsafe { libc::kill(p, libc::SIGCONT) };
                    }
                    self.events.push(ProcessEvent {
                        loop_name: target.to_string(),
                        pid: pid.unwrap_or(0) as u32,
                        t_s: t,
                        what: format!("fault {}: SIGCONT", f.label()),
                        failure: false,
                        lost: None,
                    });
                }
            }
        }
    }

    /// Carries out process fault `i` on the target's live process `pid`: what it did.
    fn start_fault(&mut self, i: usize, pid: Option<libc::pid_t>, now: u64) -> String {
        let f = self.faults[i].f;
        let target = f.target.as_deref().unwrap_or("");
        match (f.kind, pid) {
            (_, None) if f.kind != FaultKind::Hog => {
                format!("fault {}: {target} not running", f.label())
            }
            (FaultKind::Kill, Some(p)) => {
                self.killed_by_fault.push((target.to_string(), now));
                // SAFETY: kill on a child we spawned and have not reaped.
                unsafe { libc::kill(p, libc::SIGKILL) };
                self.faults[i].finished = true;
                format!("fault {}: SIGKILL", f.label())
            }
            (FaultKind::Hang, Some(p)) => {
                // SAFETY: as above.
                unsafe { libc::kill(p, libc::SIGSTOP) };
                format!("fault {}: SIGSTOP", f.label())
            }
            (FaultKind::Hog, _) => {
                let core = f
                    .core
                    .or(self.resolved.loop_named(target).and_then(|l| l.core))
                    .unwrap_or(0);
                let secs = f.duration_s.unwrap_or(1.0);
                match Command::new(&self.opts.exe)
                    .args(["hog", "--core", &core.to_string(), "--priority"])
                    .arg(f.priority.unwrap_or(99).to_string())
                    .arg("--seconds")
                    .arg(secs.to_string())
                    .stdin(Stdio::null())
                    .spawn()
                {
                    Ok(c) => {
                        self.hogs.push(c);
                        format!("fault {}: CPU hog on core {core} for {secs} s", f.label())
                    }
                    Err(e) => format!("fault {}: cannot start the hog: {e}", f.label()),
                }
            }
            _ => format!("fault {}: not a supervisor fault", f.label()),
        }
    }

    /// Stops the children: after a failure in lockstep (every loop waits for every other),
    /// on Ctrl-C, or at the end of the run; SIGKILL after the grace period.
    fn stop_when_due(&mut self, now: u64) {
        if self.lockstep && self.term_sent_at.is_none() && self.events.iter().any(|e| e.failure) {
            if self.opts.verbose {
                self.progress
                    .println("flightloop: a loop failed in lockstep, stopping the others");
            }
            signal_all(&self.children, libc::SIGTERM);
            self.term_sent_at = Some(now);
        }
        if periodic::stop_requested() && !self.interrupted {
            self.interrupted = true;
            if self.opts.verbose {
                self.progress
                    .println("flightloop: interrupted, stopping the loops");
            }
            signal_all(&self.children, libc::SIGCONT);
            signal_all(&self.children, libc::SIGTERM);
            self.term_sent_at = Some(now);
        }
        if self.term_sent_at.is_none() && now > self.wall_end_ns + GRACE_NS {
            self.wall_limit_hit = self.lockstep;
            signal_all(&self.children, libc::SIGCONT);
            signal_all(&self.children, libc::SIGTERM);
            self.term_sent_at = Some(now);
        }
        if let Some(t) = self.term_sent_at {
            if now > t + GRACE_NS {
                signal_all(&self.children, libc::SIGKILL);
            }
        }
    }

    /// After the last child: the hogs stopped, dead nodes cleaned, the report built.
    fn finish(self) -> Result<(PathBuf, Report), SupervisorError> {
        self.progress.finish();
        drop(self.progress);
        for mut h in self.hogs {
            let _ = h.kill();
            let _ = h.wait();
        }
        // Killed children leave their iceoryx2 resources behind.
        bus::cleanup_dead_nodes();
        let _ = std::fs::remove_file(self.run_dir.join(crate::run_dir::LOCKSTEP_BELLS));
        // The bridges end with the loops: their summaries go into the report.
        let tools: Vec<(ToolProcess, serde_json::Value)> = self
            .bridges
            .into_iter()
            .map(|(p, b)| {
                let rep = b.map_or_else(
                    |e| serde_json::json!({ "problems": [e] }),
                    |b| b.close(&self.run_dir),
                );
                (p, rep)
            })
            .collect();
        let mut report = report::build(
            &self.run_dir,
            self.resolved,
            &self.events,
            self.interrupted,
            self.epoch_ns,
        )
        .map_err(|e| SupervisorError::Report(e.to_string()))?;
        if let Some(measure) = self.opts.outcomes {
            measure(&self.run_dir, self.resolved, &mut report);
        }
        if self.wall_limit_hit {
            report.warnings.push(format!(
                "lockstep: simulated time did not reach its end within the supervisor's bound of {:.0} s of wall-clock time, and the loops were stopped (a loop hung, or another host's loops of a split set never came up)",
                (self.wall_end_ns - self.epoch_ns) as f64 / 1e9
            ));
        }
        report::attach_bridges(&mut report, &self.run_dir, tools);
        report::write(&self.run_dir, &report)
            .map_err(|e| SupervisorError::Report(e.to_string()))?;
        // The recorder attaches the report as written above, then says what it recorded.
        let recording = match self.recorder {
            Ok(Some(r)) => Some(r.close(&self.run_dir)),
            Ok(None) => None,
            Err(e) => Some(crate::report::Recording {
                problems: vec![e],
                ..Default::default()
            }),
        };
        if let Some(rec) = recording {
            report::attach_recording(&mut report, &self.run_dir, rec);
            report::write(&self.run_dir, &report)
                .map_err(|e| SupervisorError::Report(e.to_string()))?;
        }
        Ok((self.run_dir, report))
    }
}

fn signal_all(children: &[Watched], sig: libc::c_int) {
    for w in children.iter().filter(|w| w.ended.is_none()) {
        // SAFETY: kill on a pid we spawned and have not reaped.
        unsafe { libc::kill(w.child.id() as libc::pid_t, sig) };
    }
}

fn stop_all(children: &mut [Watched]) {
    signal_all(children, libc::SIGKILL);
    for w in children.iter_mut() {
        let _ = w.child.wait();
    }
    bus::cleanup_dead_nodes();
}
