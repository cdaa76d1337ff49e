//! The supervisor: runs a validated loop set as one pinned process per loop.
//!
//! It cleans dead nodes' iceoryx2 resources, creates the run directory, writes the resolved
//! config there, sets the shared epoch, spawns every loop as `<exe> node NAME --run DIR
//! --epoch-ns E --end-ns X`, watches the children, stops them all at the end or on Ctrl-C
//! (SIGTERM, then SIGKILL after a grace period; children also die with the supervisor through
//! PR_SET_PDEATHSIG), cleans up after killed children and builds the report.

//!
//! In parts: `watch` (one run: the children, the restart policy, process faults, the
//! stop), `progress` (the progress bar from the loops' stats snapshots), `recording` (the
//! MCAP recorder child).

pub mod child;
mod progress;
mod recording;
mod watch;

use std::path::{Path, PathBuf};

use crate::clock::NS_PER_S;
use crate::config::Resolved;
use crate::report::{self, Report};
use watch::run_once;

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
    /// Measures each fault's outcome in the loop set's own terms before the report is
    /// written (the flight stack's path error, altitude and tilt); None: the report has the
    /// transport's view alone.
    pub outcomes: Option<report::Outcomes>,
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
    /// A process of a tool's table that lockstep cannot go on without did not start
    /// (`ToolProcess::lockstep_needs_it`: this host's Zenoh bridge).
    #[error("lockstep across hosts needs this host's {what}, and {why}: no loop was started (its standard error says why; RUST_LOG=zenoh=debug adds Zenoh's log)")]
    NoLockstepBridge { what: &'static str, why: String },
}

pub use crate::report::{LostInstance, ProcessEvent};
pub use crate::run_dir::run_id_of;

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
