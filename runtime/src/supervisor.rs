//! The supervisor: runs a validated loop set as one pinned process per loop.
//!
//! It cleans dead nodes' iceoryx2 resources, creates the run directory, writes the resolved
//! config there, sets the shared epoch, spawns every loop as `<exe> node NAME --run DIR
//! --epoch-ns E --end-ns X`, watches the children, stops them all at the end or on Ctrl-C
//! (SIGTERM, then SIGKILL after a grace period; children also die with the supervisor through
//! PR_SET_PDEATHSIG), cleans up after killed children and builds the report.

use crate::fault::FaultKind;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::bus;
use crate::clock::{now_ns, NS_PER_S};
use crate::config::Resolved;
use crate::periodic;
use crate::report::{self, Report};

/// How long children get after the end before SIGTERM, and after SIGTERM before SIGKILL [ns].
const GRACE_NS: u64 = 3 * NS_PER_S;

/// Options of `flightloop run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The flightloop executable the children run.
    pub exe: PathBuf,
    /// Where run directories are created (`runs/`).
    pub runs_root: PathBuf,
    /// The config text as given (written into the run directory).
    pub config_text: String,
    /// Print progress lines.
    pub verbose: bool,
}

/// Errors of the supervisor.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    #[error("cannot create the run directory {path}: {source}")]
    RunDir {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot start loop {loop_name:?} ({exe}): {source}")]
    Spawn {
        loop_name: String,
        exe: String,
        source: std::io::Error,
    },
    #[error("report: {0}")]
    Report(String),
}

/// One child as the supervisor sees it.
struct Watched {
    name: String,
    child: Child,
    ended: Option<String>,
    started_ns: u64,
}

/// What happened to a child process.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct ProcessEvent {
    pub loop_name: String,
    pub pid: u32,
    /// Seconds after the epoch.
    pub t_s: f64,
    pub what: String,
    /// True when the process ended abnormally (signal, non-zero exit) before the end.
    pub failure: bool,
    /// A process that died without writing its files: its counts from its last stats
    /// snapshot (at most 100 ms old); its histograms are lost.
    #[serde(default)]
    pub lost: Option<LostInstance>,
}

/// What the last stats snapshot of a dead process said.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq, Default)]
pub struct LostInstance {
    pub releases: u64,
    pub skipped: u64,
    pub deadline_misses: u64,
    /// Input faults its inputs had detected, by `stats::Detect` index.
    #[serde(default)]
    pub input_faults: [u64; 8],
    /// Samples its fault injectors had acted on (its ledger is lost with it).
    #[serde(default)]
    pub faults_injected: u64,
}

/// A new run directory under `root`: `<UTC timestamp>-p<pid>`, suffixed if it exists. Its
/// name is the run id in every iceoryx2 service name, so it must be unique on the machine:
/// two runs started in the same second from different runs directories would otherwise
/// share their topics (the pid of the live supervisor tells them apart).
pub fn create_run_dir(root: &Path) -> Result<PathBuf, SupervisorError> {
    let stamp = format!("{}-p{}", utc_stamp(), std::process::id());
    std::fs::create_dir_all(root).map_err(|source| SupervisorError::RunDir {
        path: root.display().to_string(),
        source,
    })?;
    for i in 0..1000 {
        let name = if i == 0 {
            stamp.clone()
        } else {
            format!("{stamp}-{i}")
        };
        let dir = root.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(source) => {
                return Err(SupervisorError::RunDir {
                    path: dir.display().to_string(),
                    source,
                })
            }
        }
    }
    Err(SupervisorError::RunDir {
        path: root.display().to_string(),
        source: std::io::Error::other("too many runs with the same timestamp"),
    })
}

fn utc_stamp() -> String {
    // SAFETY: time and gmtime_r write into locals.
    let mut tm: libc::tm = unsafe { core::mem::zeroed() };
    unsafe {
        let t = libc::time(core::ptr::null_mut());
        libc::gmtime_r(&t, &mut tm);
    }
    format!(
        "{:04}{:02}{:02}-{:02}{:02}{:02}",
        tm.tm_year + 1900,
        tm.tm_mon + 1,
        tm.tm_mday,
        tm.tm_hour,
        tm.tm_min,
        tm.tm_sec
    )
}

/// The run id of a run directory: its name.
pub fn run_id_of(run_dir: &Path) -> String {
    run_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into())
}

/// Length of the warm-up run that measures response times for `phase = "auto"` [s].
pub const WARMUP_S: f64 = 2.0;

/// Runs `resolved` to the end and returns its report (also written as report.json / .md).
///
/// With loops at `phase = "auto"` (and not in lockstep) it first runs the set for
/// `WARMUP_S` into `<runs>/warmup/`, chooses the phases from that run's response times
/// (`phase::choose`) and runs the set with them; the report lists the chosen phases.
pub fn run(resolved: &Resolved, opts: &RunOptions) -> Result<(PathBuf, Report), SupervisorError> {
    let auto = crate::phase::auto_loops(resolved);
    if auto.is_empty() {
        return run_once(resolved, opts);
    }
    if resolved.set.run.lockstep {
        let (dir, mut rep) = run_once(resolved, opts)?;
        rep.notes.push(format!(
            "phase = \"auto\" of {} not applied: in lockstep the loops exchange samples by tick, phases do not change input ages",
            auto.join(", ")
        ));
        report::write(&dir, &rep).map_err(|e| SupervisorError::Report(e.to_string()))?;
        return Ok((dir, rep));
    }
    let mut warm = crate::phase::apply(resolved, &[]);
    warm.set.run.duration_s = WARMUP_S;
    for l in warm.set.loops.iter_mut() {
        l.phase = None;
    }
    let wopts = RunOptions {
        runs_root: opts.runs_root.join("warmup"),
        config_text: toml::to_string(&warm.set)
            .map_err(|e| SupervisorError::Report(format!("cannot serialise the config: {e}")))?,
        ..opts.clone()
    };
    if opts.verbose {
        eprintln!(
            "flightloop: phase = \"auto\" for {}: a {WARMUP_S} s warm-up measures the producers' response times",
            auto.join(", ")
        );
    }
    let (wdir, wrep) = run_once(&warm, &wopts)?;
    let phases = crate::phase::choose(resolved, &wrep.loops).map_err(|e| {
        SupervisorError::Report(format!(
            "phase = \"auto\" (warm-up {}): {e}",
            wdir.display()
        ))
    })?;
    let chosen = crate::phase::apply(resolved, &phases);
    // The loops read their config from the run directory: give them the chosen phases.
    let copts = RunOptions {
        config_text: toml::to_string(&chosen.set)
            .map_err(|e| SupervisorError::Report(format!("cannot serialise the config: {e}")))?,
        ..opts.clone()
    };
    let (dir, mut rep) = run_once(&chosen, &copts)?;
    for a in &phases {
        rep.notes.push(format!(
            "phase auto: {} released {} us after the epoch grid, after {} (phase {} us + response p99 {} us + {} us margin), from the warm-up {}",
            a.loop_name,
            a.phase_us,
            a.producer,
            a.producer_phase_us,
            a.producer_response_p99_us,
            crate::phase::MARGIN_NS / 1000,
            wdir.display()
        ));
    }
    rep.auto_phases = phases;
    report::write(&dir, &rep).map_err(|e| SupervisorError::Report(e.to_string()))?;
    Ok((dir, rep))
}

fn run_once(resolved: &Resolved, opts: &RunOptions) -> Result<(PathBuf, Report), SupervisorError> {
    periodic::install_stop_handler();
    let (cleaned, _) = bus::cleanup_dead_nodes();
    let run_dir = create_run_dir(&opts.runs_root)?;
    let run_id = run_id_of(&run_dir);
    let io = |source| SupervisorError::RunDir {
        path: run_dir.display().to_string(),
        source,
    };
    std::fs::write(run_dir.join(crate::run_dir::CONFIG), &opts.config_text).map_err(io)?;
    // What the machine does to real-time loops, for the report's machine section; and what
    // shares the cores this set pins (real time only: lockstep does not pin).
    let machine = crate::machine::Machine::probe();
    if let Ok(json) = serde_json::to_string_pretty(&machine) {
        std::fs::write(run_dir.join(crate::machine::FILE), json).map_err(io)?;
    }
    if opts.verbose && !resolved.set.run.lockstep {
        for w in machine.core_warnings(&crate::machine::pinned_cores(resolved)) {
            eprintln!("flightloop: warning: {w}");
        }
    }
    let set = &resolved.set;
    let startup_ns = set.run.startup_ms.saturating_mul(1_000_000);
    let duration_ns = (set.run.duration_s * 1e9) as u64;
    let epoch_ns = now_ns() + startup_ns;
    // In lockstep the loops end when the master's simulated time is over; the wall clock
    // only bounds how long the supervisor waits for that.
    let lockstep = set.run.lockstep;
    let end_ns = if lockstep {
        u64::MAX / 4
    } else {
        epoch_ns + duration_ns
    };
    let wall_end_ns = if lockstep {
        epoch_ns + (20 * duration_ns).max(30 * NS_PER_S)
    } else {
        end_ns
    };
    if opts.verbose {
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

    let spawn = |name: &str| -> Result<Child, SupervisorError> {
        Command::new(&opts.exe)
            .arg("node")
            .arg(name)
            .arg("--run")
            .arg(&run_dir)
            .arg("--epoch-ns")
            .arg(epoch_ns.to_string())
            .arg("--end-ns")
            .arg(end_ns.to_string())
            .stdin(Stdio::null())
            .spawn()
            .map_err(|source| SupervisorError::Spawn {
                loop_name: name.to_string(),
                exe: opts.exe.display().to_string(),
                source,
            })
    };
    let mut children: Vec<Watched> = Vec::new();
    for lp in &set.loops {
        match spawn(&lp.name) {
            Ok(child) => children.push(Watched {
                name: lp.name.clone(),
                child,
                ended: None,
                started_ns: now_ns(),
            }),
            Err(e) => {
                stop_all(&mut children);
                return Err(e);
            }
        }
    }
    let pids: Vec<(String, u32)> = children
        .iter()
        .map(|c| (c.name.clone(), c.child.id()))
        .collect();
    let pids_json = serde_json::to_string_pretty(&pids).unwrap_or_default();
    // The time base of the run, for tools that act on it live (`flightloop inject`).
    std::fs::write(
        run_dir.join(crate::run_dir::EPOCH),
        format!("{{\"epoch_ns\": {epoch_ns}, \"end_ns\": {end_ns}}}\n"),
    )
    .map_err(io)?;
    std::fs::write(run_dir.join(crate::run_dir::PIDS), pids_json).map_err(io)?;

    let mut progress = Progress::new(resolved, &run_id, opts.verbose);
    let mut events: Vec<ProcessEvent> = Vec::new();
    let mut interrupted = false;
    let mut term_sent_at: Option<u64> = None;
    let t_of = |now: u64| (now as f64 - epoch_ns as f64) * 1e-9;
    // Process faults: (fault, started, finished).
    let mut pfaults: Vec<(&crate::fault::FaultConfig, bool, bool)> = set
        .faults
        .iter()
        .filter(|f| !f.is_topic_fault() && f.kind != FaultKind::Slow)
        .map(|f| (f, false, false))
        .collect();
    let mut hogs: Vec<Child> = vec![];
    // Loops whose last death was an injected kill: (loop, time of the kill).
    let mut killed_by_fault: Vec<(String, u64)> = vec![];
    // Restarts: (loop, due time, restarts so far).
    let mut restarts: std::collections::BTreeMap<String, u32> = Default::default();
    let mut due_restarts: Vec<(String, u64)> = vec![];
    let mut quick_failures: std::collections::BTreeMap<String, u32> = Default::default();
    loop {
        let now = now_ns();
        for w in children.iter_mut().filter(|w| w.ended.is_none()) {
            if let Ok(Some(status)) = w.child.try_wait() {
                let early = !lockstep && now + NS_PER_S / 10 < end_ns;
                let (mut what, failure) = match (status.code(), status.signal()) {
                    (Some(0), _) => ("exited normally".to_string(), false),
                    (Some(c), _) => (format!("exited with status {c}"), true),
                    (None, Some(s)) => (
                        format!("killed by signal {s} ({})", signal_name(s)),
                        term_sent_at.is_none(),
                    ),
                    _ => ("ended".to_string(), true),
                };
                let mut failure = failure
                    || (early
                        && !interrupted
                        && term_sent_at.is_none()
                        && status.code() != Some(0));
                let lp = resolved.loop_named(&w.name);
                let injected = killed_by_fault.iter().position(|(n, _)| *n == w.name);
                if let Some(k) = injected {
                    killed_by_fault.swap_remove(k);
                    what.push_str(" (injected)");
                }
                // Restart policy.
                if let Some(lp) = lp {
                    let wants = match lp.restart {
                        crate::config::Restart::Never => false,
                        crate::config::Restart::OnFailure => failure,
                        crate::config::Restart::Always => early,
                    };
                    let n = restarts.get(&w.name).copied().unwrap_or(0);
                    // The backoff doubles with each quick failure in a row (an instance that
                    // lived under a second) and starts again after a stable one.
                    let quick = quick_failures.entry(w.name.clone()).or_insert(0u32);
                    if now.saturating_sub(w.started_ns) < NS_PER_S {
                        *quick += 1;
                    } else {
                        *quick = 0;
                    }
                    if wants && early && !interrupted && term_sent_at.is_none() && !lockstep {
                        if n < lp.restart_limit {
                            let backoff = (lp.restart_backoff_ms * 1_000_000) << (*quick).min(10);
                            due_restarts.push((w.name.clone(), now + backoff));
                            restarts.insert(w.name.clone(), n + 1);
                            what.push_str(&format!(
                                "; restart {} of {} in {} ms",
                                n + 1,
                                lp.restart_limit,
                                backoff / 1_000_000
                            ));
                            // Recovered by policy: an injected kill is not a run failure.
                            failure = failure && injected.is_none();
                        } else {
                            what.push_str(&format!("; restart limit {} reached", lp.restart_limit));
                        }
                    }
                }
                if opts.verbose && failure {
                    progress.println(&format!(
                        "flightloop: loop {:?} (pid {}) {what}",
                        w.name,
                        w.child.id()
                    ));
                }
                events.push(ProcessEvent {
                    loop_name: w.name.clone(),
                    pid: w.child.id(),
                    t_s: t_of(now),
                    what: what.clone(),
                    failure,
                    lost: (status.code() != Some(0))
                        .then(|| progress.last_of(&w.name))
                        .flatten(),
                });
                w.ended = Some(what);
            }
        }
        // Due restarts: the dead node's shared memory first, then the same command line.
        let mut k = 0;
        while k < due_restarts.len() {
            if due_restarts[k].1 <= now && term_sent_at.is_none() {
                let (name, _) = due_restarts.swap_remove(k);
                bus::cleanup_dead_nodes();
                match spawn(&name) {
                    Ok(child) => {
                        events.push(ProcessEvent {
                            loop_name: name.clone(),
                            pid: child.id(),
                            t_s: t_of(now_ns()),
                            what: "restarted".into(),
                            failure: false,
                            lost: None,
                        });
                        children.push(Watched {
                            name,
                            child,
                            ended: None,
                            started_ns: now_ns(),
                        });
                    }
                    Err(e) => events.push(ProcessEvent {
                        loop_name: name,
                        pid: 0,
                        t_s: t_of(now),
                        what: format!("restart failed: {e}"),
                        failure: true,
                        lost: None,
                    }),
                }
            } else {
                k += 1;
            }
        }
        // Process faults.
        let t = t_of(now);
        for (f, started, finished) in pfaults.iter_mut() {
            let target = f.target.as_deref().unwrap_or("");
            let pid = children
                .iter()
                .rev()
                .find(|w| w.name == target && w.ended.is_none())
                .map(|w| w.child.id() as libc::pid_t);
            if !*started && t >= f.start_s && term_sent_at.is_none() {
                *started = true;
                let what = match (f.kind, pid) {
                    (_, None) if f.kind != FaultKind::Hog => {
                        format!("fault {}: {target} not running", f.label())
                    }
                    (FaultKind::Kill, Some(p)) => {
                        killed_by_fault.push((target.to_string(), now));
                        // SAFETY: kill on a child we spawned and have not reaped.
                        unsafe { libc::kill(p, libc::SIGKILL) };
                        *finished = true;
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
                            .or(resolved.loop_named(target).and_then(|l| l.core))
                            .unwrap_or(0);
                        let secs = f.duration_s.unwrap_or(1.0);
                        match Command::new(&opts.exe)
                            .args(["hog", "--core", &core.to_string(), "--priority"])
                            .arg(f.priority.unwrap_or(99).to_string())
                            .arg("--seconds")
                            .arg(secs.to_string())
                            .stdin(Stdio::null())
                            .spawn()
                        {
                            Ok(c) => {
                                hogs.push(c);
                                format!("fault {}: CPU hog on core {core} for {secs} s", f.label())
                            }
                            Err(e) => format!("fault {}: cannot start the hog: {e}", f.label()),
                        }
                    }
                    _ => format!("fault {}: not a supervisor fault", f.label()),
                };
                events.push(ProcessEvent {
                    loop_name: target.to_string(),
                    pid: pid.unwrap_or(0) as u32,
                    t_s: t,
                    what,
                    failure: false,
                    lost: None,
                });
            }
            if *started && !*finished && t >= f.end_s() {
                *finished = true;
                if f.kind == FaultKind::Hang {
                    if let Some(p) = pid {
                        // SAFETY: as above.
                        unsafe { libc::kill(p, libc::SIGCONT) };
                    }
                    events.push(ProcessEvent {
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
        if children.iter().all(|w| w.ended.is_some()) && due_restarts.is_empty() {
            break;
        }
        // In lockstep every loop waits for every other: one that failed stalls the rest,
        // so the run ends (it is reported as failed).
        if lockstep && term_sent_at.is_none() && events.iter().any(|e| e.failure) {
            if opts.verbose {
                progress.println("flightloop: a loop failed in lockstep, stopping the others");
            }
            signal_all(&children, libc::SIGTERM);
            term_sent_at = Some(now);
        }
        if periodic::stop_requested() && !interrupted {
            interrupted = true;
            if opts.verbose {
                progress.println("flightloop: interrupted, stopping the loops");
            }
            signal_all(&children, libc::SIGCONT);
            signal_all(&children, libc::SIGTERM);
            term_sent_at = Some(now);
        }
        if term_sent_at.is_none() && now > wall_end_ns + GRACE_NS {
            signal_all(&children, libc::SIGCONT);
            signal_all(&children, libc::SIGTERM);
            term_sent_at = Some(now);
        }
        if let Some(t) = term_sent_at {
            if now > t + GRACE_NS {
                signal_all(&children, libc::SIGKILL);
            }
        }
        for (name, pid, first) in progress.update() {
            events.push(ProcessEvent {
                loop_name: name,
                pid,
                t_s: t_of(first),
                what: "first release of the new process (from its first stats snapshot)".into(),
                failure: false,
                lost: None,
            });
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    progress.finish();
    drop(progress);
    for mut h in hogs {
        let _ = h.kill();
        let _ = h.wait();
    }
    // Killed children leave their iceoryx2 resources behind.
    bus::cleanup_dead_nodes();

    let report = report::build(&run_dir, resolved, &events, interrupted, epoch_ns)
        .map_err(|e| SupervisorError::Report(e.to_string()))?;
    report::write(&run_dir, &report).map_err(|e| SupervisorError::Report(e.to_string()))?;
    Ok((run_dir, report))
}

/// The progress bar of a run: simulated (or wall) time from the loops' stats snapshots, the
/// releases of the slowest loop against its schedule, and the deadline misses and input
/// faults so far. Hidden when stderr is not a terminal.
struct Progress {
    bar: indicatif::ProgressBar,
    loops: Vec<(String, f64, bus::Subscriber<crate::msg::LoopStatsSnapshot>)>,
    /// The newest snapshot of each loop's current process.
    last: Vec<Option<crate::msg::LoopStatsSnapshot>>,
    last_ns: u64,
    /// The supervisor's iceoryx2 node (after the subscribers: dropped last, cleanly).
    _node: Option<bus::Bus>,
}

impl Progress {
    fn new(resolved: &Resolved, run_id: &str, verbose: bool) -> Progress {
        let duration = resolved.set.run.duration_s;
        let bar = if verbose {
            indicatif::ProgressBar::new((duration * 10.0).ceil() as u64)
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos:>5}/{len} ds  {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_prefix(if resolved.set.run.lockstep {
            "sim time"
        } else {
            "run time"
        });
        let mut loops = vec![];
        let mut node = None;
        // Subscribed even without a bar: the last snapshot of a process that dies is what
        // the report keeps of it.
        {
            if let Ok(b) = bus::Bus::new(run_id, "supervisor") {
                for lp in &resolved.set.loops {
                    let topic = crate::node::stats_topic(&lp.name);
                    if let Ok(s) = b.subscriber(&topic, bus::Qos::latest(), u64::MAX) {
                        loops.push((lp.name.clone(), lp.rate_hz as f64, s));
                    }
                }
                node = Some(b);
            }
        }
        let last = vec![None; loops.len()];
        Progress {
            bar,
            loops,
            last,
            last_ns: 0,
            _node: node,
        }
    }

    /// The last snapshot of loop `name` as a lost instance's counts.
    fn last_of(&self, name: &str) -> Option<LostInstance> {
        let i = self.loops.iter().position(|(n, _, _)| n == name)?;
        self.last[i].map(|s: crate::msg::LoopStatsSnapshot| LostInstance {
            releases: s.releases,
            skipped: s.skipped,
            deadline_misses: s.deadline_misses,
            input_faults: s.input_faults,
            faults_injected: s.faults_injected,
        })
    }

    /// Reads the snapshots; returns the processes seen for the first time after a restart
    /// (loop, pid, estimated first release [ns]).
    fn update(&mut self) -> Vec<(String, u32, u64)> {
        let now = now_ns();
        let mut new = vec![];
        for (i, (name, rate, sub)) in self.loops.iter_mut().enumerate() {
            if let Ok(Some(s)) = sub.latest(0) {
                if s.fresh {
                    let prev = self.last[i].map(|p| p.header.instance);
                    if prev.is_some_and(|p| p != s.sample.header.instance) {
                        // Releases so far, one period apart, the newest just before the stamp.
                        let period = (1e9 / *rate) as u64;
                        let first = s
                            .sample
                            .header
                            .stamp_ns
                            .saturating_sub(s.sample.releases.saturating_sub(1) * period);
                        new.push((name.clone(), s.sample.header.instance, first));
                    }
                    self.last[i] = Some(s.sample);
                }
            }
        }
        if self.bar.is_hidden() || now < self.last_ns + 100_000_000 {
            return new;
        }
        self.last_ns = now;
        let (mut t_s, mut misses, mut faults) = (f64::INFINITY, 0, 0);
        let mut seen = 0;
        for (s, (_, rate, _)) in self.last.iter().zip(&self.loops) {
            let Some(s) = s else { continue };
            seen += 1;
            t_s = t_s.min(s.releases as f64 / *rate);
            misses += s.deadline_misses + s.skipped;
            // Sequence gaps count lost samples only, not those a slower reader of a faster
            // topic skips by design.
            faults += s.input_faults.iter().sum::<u64>();
        }
        if seen == 0 {
            return new;
        }
        self.bar.set_position((t_s * 10.0) as u64);
        self.bar.set_message(format!(
            "{seen}/{} loops, {misses} misses, {faults} input faults",
            self.loops.len()
        ));
        new
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }

    /// A line above the bar (or on stderr without one).
    fn println(&self, line: &str) {
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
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

/// Name of a signal number.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        _ => "signal",
    }
}
