//! The run report: per-loop timing merged from the loops' files, rendered as a terminal
//! table, `report.md` and `report.json`.
//!
//! Each loop process leaves `<loop>.<pid>.json` (its summary) and `<loop>.<pid>.hlog` (its
//! histograms). A loop that was restarted has several; the report sums their counts and
//! merges their histograms, so percentiles are over every release of the run.

//!
//! In parts: this module holds the model (what a report says), [`build`] (reading a run
//! directory into it), `faults` (the fault section) and [`render`] (the terminal table and
//! `report.md`).

pub mod build;
mod faults;
pub mod render;

pub use build::{attach_bridges, attach_recording, build, recover};
pub use faults::{run_faults, INJECTED_DIR};
pub use render::{render_markdown, render_table};

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

use crate::rt::RtGrant;
use crate::stats::{self, InputSummary, Percentiles, TrackingMetric};

/// What the readers of a faulty topic detected.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct FaultDetection {
    pub loop_name: String,
    /// The detector that applies (`gap`, `stale`, ...).
    pub detector: String,
    pub count: u64,
    /// First detection minus first injection [ms].
    pub time_to_detect_ms: Option<f64>,
}

/// One fault of the run.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct FaultReport {
    pub name: String,
    pub kind: crate::fault::FaultKind,
    /// Topic or target loop.
    pub at: String,
    pub start_s: f64,
    pub end_s: Option<f64>,
    /// Samples acted on (topic faults) or times carried out (process faults).
    pub injected: u64,
    pub first_sequence_numbers: Vec<u64>,
    pub detections: Vec<FaultDetection>,
    /// What the run shows about it, in words.
    pub verdict: String,
    /// Closed-loop outcome from the trajectory (filled after the run where the mission's
    /// path is known).
    #[serde(default)]
    pub outcome: Option<FaultOutcome>,
}

/// How the system under test fared during and after a fault: named measures, filled after
/// the run by what knows the mission (an [`Outcomes`] hook: the flight stack's
/// `outcome::fault_outcomes` measures path error, altitude, tilt and recovery). The runtime
/// stores and renders them without knowing what they mean.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct FaultOutcome {
    pub measures: Vec<Measure>,
}

/// One named value of a fault's outcome.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Measure {
    /// What it is, as the report prints it (e.g. "max path error during").
    pub name: String,
    /// Its key in the JSON and for [`FaultOutcome::get`] (e.g. "path_error_during_max_m").
    pub key: String,
    /// None when it has no value in this run; `none` then says why.
    pub value: Option<f64>,
    pub unit: String,
    /// Decimals printed.
    pub decimals: usize,
    #[serde(default)]
    pub none: String,
}

impl Measure {
    /// Measure `name` (`key` in scripts) of `value` in `unit`, shown with `decimals`, or
    /// `none` when there is no value.
    pub fn new(
        name: &str,
        key: &str,
        value: Option<f64>,
        unit: &str,
        decimals: usize,
        none: &str,
    ) -> Self {
        Measure {
            name: name.into(),
            key: key.into(),
            value,
            unit: unit.into(),
            decimals,
            none: none.into(),
        }
    }
}

impl FaultOutcome {
    /// The value of the measure `key`, None when absent or without a value.
    pub fn get(&self, key: &str) -> Option<f64> {
        self.measures
            .iter()
            .find(|m| m.key == key)
            .and_then(|m| m.value)
    }

    /// The measures in words, in their order.
    pub fn render(&self) -> String {
        self.measures
            .iter()
            .map(|m| match m.value {
                Some(v) => format!("{} {v:.*} {}", m.name, m.decimals, m.unit)
                    .trim_end()
                    .to_string(),
                None => format!("{} {}", m.name, m.none),
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// A hook that measures what each fault did in the run's own terms (a flight stack: path
/// error, altitude, tilt) and fills [`FaultReport::outcome`]. The runtime calls it once the
/// loops have ended and the report is built, before the report is written, knowing nothing
/// of what it measures (`supervisor::RunOptions::outcomes`, [`recover`]).
pub type Outcomes = fn(&Path, &crate::config::Resolved, &mut Report);

/// One loop in the report.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct LoopReport {
    pub name: String,
    pub kind: String,
    pub rate_hz: f64,
    /// Releases executed per second of activity.
    pub achieved_rate_hz: f64,
    pub deadline_ns: u64,
    pub trigger: String,
    /// Processes that ran this loop (1 unless restarted).
    pub instances: usize,
    pub expected_releases: u64,
    pub releases: u64,
    pub skipped: u64,
    pub deadline_misses: u64,
    /// Every release of the grid, skipped ones with the lateness they would have had.
    pub wakeup_lateness_ns: Percentiles,
    pub execution_ns: Percentiles,
    /// Every release of the grid, as `wakeup_lateness_ns`.
    pub response_ns: Percentiles,
    /// The executed releases alone (uncorrected).
    #[serde(default)]
    pub wakeup_lateness_executed_ns: Percentiles,
    #[serde(default)]
    pub response_executed_ns: Percentiles,
    pub inputs: Vec<InputSummary>,
    /// Real-time settings granted (of the last instance).
    pub rt: RtGrant,
    pub exit: String,
    /// Law-specific histograms merged over instances [ns].
    #[serde(default)]
    pub histograms: BTreeMap<String, Percentiles>,
    pub counters: BTreeMap<String, f64>,
    /// First release of each instance, seconds after the epoch (a restart adds one).
    #[serde(default)]
    pub instance_starts_s: Vec<f64>,
}

impl LoopReport {
    /// What the schedulability analysis takes from this loop: execution time, and as
    /// jitter the lateness of its executed releases (the corrected histogram also holds the
    /// lateness its own overruns caused, which is not jitter).
    pub fn measured(&self) -> crate::sched::Measured<'_> {
        crate::sched::Measured {
            name: &self.name,
            kind: &self.kind,
            execution_ns: &self.execution_ns,
            jitter_ns: if self.wakeup_lateness_executed_ns.count > 0 {
                &self.wakeup_lateness_executed_ns
            } else {
                &self.wakeup_lateness_ns
            },
        }
    }
}

/// The measurements of `loops`, for `sched::tasks_from`.
pub fn measured(loops: &[LoopReport]) -> Vec<crate::sched::Measured<'_>> {
    loops.iter().map(LoopReport::measured).collect()
}

/// A loop process's clock check (`stats::ClockCheck`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ClockCheckOf {
    #[serde(rename = "loop")]
    pub loop_name: String,
    pub pid: u32,
    #[serde(flatten)]
    pub check: crate::stats::ClockCheck,
}

/// The report of a run.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Report {
    pub name: String,
    pub run_id: String,
    pub duration_s: f64,
    pub interrupted: bool,
    /// Rebuilt by `flightloop report` from what the loops left, after the supervisor died
    /// before writing it: process events are unknown and the verdict is withheld.
    #[serde(default)]
    pub recovered: bool,
    /// Simulated time: timing columns are wall-clock costs, not deadlines.
    #[serde(default)]
    pub lockstep: bool,
    pub loops: Vec<LoopReport>,
    pub process_events: Vec<ProcessEvent>,
    /// Real-time requests that were refused, and loops that left no results.
    pub warnings: Vec<String>,
    /// True when every loop met every deadline, got every real-time request, and no process
    /// failed.
    pub deadlines_met: bool,
    /// Tracking errors the loops measured (their `track.*` counters).
    #[serde(default)]
    pub tracking: Vec<TrackingMetric>,
    /// Files the run left besides the loops' own (logs, plots).
    #[serde(default)]
    pub files: Vec<String>,
    /// Remarks that do not change the verdict (a plot that could not be drawn).
    #[serde(default)]
    pub notes: Vec<String>,
    /// Findings of the design checks run before the run started (the loops' bandwidths
    /// against each other and their rates, the loops' own checks); they do not change the
    /// timing verdict.
    #[serde(default)]
    pub design_checks: Vec<String>,
    /// Phases chosen for `phase = "auto"` loops.
    #[serde(default)]
    pub auto_phases: Vec<AutoPhase>,
    /// Response-time analysis on this run's own execution times (realtime runs).
    #[serde(default)]
    pub schedulability: Option<crate::sched::Analysis>,
    /// Injected faults and what was detected.
    #[serde(default)]
    pub faults: Vec<FaultReport>,
    /// The machine at the run's start (`flightloop doctor`'s facts), and what shares the
    /// cores the set pins (realtime runs).
    #[serde(default)]
    pub machine: Option<crate::machine::Machine>,
    #[serde(default)]
    pub machine_warnings: Vec<String>,
    /// Each loop process's clock against CLOCK_MONOTONIC at its end (real time only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub clock_checks: Vec<ClockCheckOf>,
    /// What the MCAP recorder wrote (None: `run.mcap = false`, or a run without a recorder).
    #[serde(default)]
    pub recording: Option<Recording>,
    /// Every change of a live parameter, applied or refused, in time order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub param_changes: Vec<LoopParamChange>,
    /// The summaries of the tools' tables' processes, by the key each tool gives them
    /// (`tool::ToolProcess::report_key`): `mavlink`, what the MAVLink bridge sent,
    /// received and refused, `mavlink_vehicles`, the same of each further vehicle's bridge
    /// by name, and `zenoh`, what this host's Zenoh bridge sent, delivered and refused.
    /// Kept as the tools wrote them: the runtime knows no tool's fields.
    #[serde(flatten, default)]
    pub tools: BTreeMap<String, serde_json::Value>,
}

/// A live parameter change of one loop.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct LoopParamChange {
    #[serde(rename = "loop")]
    pub loop_name: String,
    #[serde(flatten)]
    pub change: crate::stats::ParamChange,
}

/// The run's MCAP recording: what reached `run.mcap` and what did not.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Recording {
    /// The file, in the run directory.
    pub file: String,
    /// Its size [bytes] (0 when it was not finished).
    pub bytes: u64,
    /// Messages in the file, on every channel (topics, faults, process events).
    pub messages: u64,
    /// One row per recorded topic.
    pub topics: Vec<RecordedTopic>,
    /// Samples published that the recorder never received, over every topic (its buffer
    /// overflowed, or it joined late): never silently dropped, always counted here.
    pub missed: u64,
    /// CPU time the recorder used, user and system [s].
    #[serde(default)]
    pub cpu_s: f64,
    /// Why the recording is incomplete (a recorder that failed or had to be killed).
    #[serde(default)]
    pub problems: Vec<String>,
}

/// One topic of the recording.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct RecordedTopic {
    pub topic: String,
    /// The sample type.
    pub msg: String,
    /// `record_every`: one sample in N written.
    pub every: u32,
    /// Samples the recorder received.
    pub received: u64,
    /// Messages written to the file (the received ones, decimated).
    pub written: u64,
    /// Sequence numbers published that never arrived and that a publish-side fault took (the
    /// fault ledger lists them): the vehicle's loss, not the recorder's.
    pub faulted: u64,
    /// Sequence numbers published that never arrived otherwise: the recorder's loss.
    pub missed: u64,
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

/// One phase the supervisor chose for a `phase = "auto"` loop (see `phase::choose`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AutoPhase {
    pub loop_name: String,
    pub producer: String,
    pub producer_phase_us: u64,
    pub producer_response_p99_us: u64,
    pub phase_us: u64,
}

/// Error building the report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Stats(#[from] stats::StatsFileError),
    #[error("{path}: {what}")]
    Bad { path: String, what: String },
}

/// Writes report.json and report.md into `run_dir` (and the merged `ledger.csv`, where the
/// live parameter changes are rows of kind `param` too).
pub fn write(run_dir: &Path, r: &Report) -> Result<(), ReportError> {
    let params: Vec<(f64, String)> = r.param_changes.iter().map(param_row).collect();
    crate::fault::ledger::merge(run_dir, &params).map_err(|e| ReportError::Bad {
        path: run_dir.display().to_string(),
        what: e.to_string(),
    })?;
    let bad = |what: String| ReportError::Bad {
        path: run_dir.display().to_string(),
        what,
    };
    let json = serde_json::to_string_pretty(r).map_err(|e| bad(e.to_string()))?;
    std::fs::write(run_dir.join(crate::run_dir::REPORT_JSON), json)
        .map_err(|e| bad(e.to_string()))?;
    std::fs::write(run_dir.join(crate::run_dir::REPORT_MD), render_markdown(r))
        .map_err(|e| bad(e.to_string()))?;
    Ok(())
}

/// A parameter change as a ledger row (`t_s,fault,kind,topic,side,port_of,seq`): the change
/// in the fault column, kind `param`, the loop as the port, no topic, side or seq.
fn param_row(p: &LoopParamChange) -> (f64, String) {
    let c = &p.change;
    let what = format!(
        "{}.{} = {} (was {}; {}; {})",
        p.loop_name, c.name, c.new, c.old, c.result, c.who
    )
    .replace(',', ";");
    (
        c.t_s,
        format!("{:.6},{what},param,,,{},", c.t_s, p.loop_name),
    )
}

/// Reads a run directory's report.json.
pub fn read(run_dir: &Path) -> Result<Report, ReportError> {
    let path = run_dir.join(crate::run_dir::REPORT_JSON);
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::Bad {
        path: path.display().to_string(),
        what: e.to_string(),
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::Bad {
        path: path.display().to_string(),
        what: format!(
            "{e}; rebuild it from the run's files with `flightloop report {} --rebuild`",
            run_dir.display()
        ),
    })
}

#[cfg(test)]
mod tests;
