//! The run report: per-loop timing merged from the loops' files, rendered as a terminal
//! table, `report.md` and `report.json`.
//!
//! Each loop process leaves `<loop>.<pid>.json` (its summary) and `<loop>.<pid>.hlog` (its
//! histograms). A loop that was restarted has several; the report sums their counts and
//! merges their histograms, so percentiles are over every release of the run.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use crate::config::Resolved;
use crate::node::input_age_tag;
use crate::rt::RtGrant;
use crate::stats::{self, InputSummary, LoopSummary, Percentiles, TrackingMetric};
use crate::supervisor::ProcessEvent;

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
/// the run by what knows the mission (the flight stack measures path error, altitude, tilt
/// and recovery; see the flightloop crate's `plots::fault_outcomes`). The runtime stores and
/// renders them without knowing what they mean.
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

fn input_count(i: &InputSummary, detector: &str) -> u64 {
    match detector {
        "gap" => i.lost,
        "duplicate" => i.duplicates,
        "reordered" => i.reordered,
        "stale" => i.stale,
        "repeated" => i.repeated,
        "corrupted" => i.corrupted,
        "non_finite" => i.non_finite,
        "out_of_range" => i.out_of_range,
        _ => 0,
    }
}

/// Where `flightloop inject` records what it injected into a run in progress.
pub const INJECTED_DIR: &str = "injected";

/// The faults of a run as they happened: the config's, armed ones with the window of their
/// last live injection, then the live faults the config did not declare (in the order
/// `inject` numbered them: `live-<k>`, index config + k).
pub fn run_faults(run_dir: &Path, resolved: &Resolved) -> Vec<crate::fault::FaultConfig> {
    let mut faults = resolved.set.faults.clone();
    let read = |name: &str| -> Option<crate::fault::FaultConfig> {
        let text = std::fs::read_to_string(run_dir.join(INJECTED_DIR).join(name)).ok()?;
        toml::from_str(&text).ok()
    };
    let mut n = 0;
    while let Some(armed) = read(&format!("armed-{n}.toml")) {
        if let Some(f) = faults
            .iter_mut()
            .find(|f| f.armed && f.label() == armed.label())
        {
            f.start_s = armed.start_s;
            f.duration_s = armed.duration_s;
        }
        n += 1;
    }
    for k in 0..crate::fault::LIVE_SLOTS {
        match read(&format!("{}.toml", crate::fault::live_label(k))) {
            Some(f) => faults.push(f),
            None => break,
        }
    }
    faults
}

/// The ledger files (`ledger::Mapping`) of loop instances that did not end normally (no
/// `ledger.csv` part of their own): (loop, pid, records, time base [ns]). Unreadable files
/// are skipped.
fn leftover_ledgers(run_dir: &Path) -> Vec<(String, u32, Vec<crate::fault::FaultRecord>, u64)> {
    let mut out = vec![];
    let Ok(entries) = std::fs::read_dir(run_dir) else {
        return out;
    };
    for e in entries.flatten() {
        let path = e.path();
        let Some(stem) = path
            .file_name()
            .and_then(|f| f.to_str())
            .and_then(|f| f.strip_suffix(".ledger.bin"))
        else {
            continue;
        };
        // <loop>.<pid>.<k>
        let mut parts = stem.rsplitn(3, '.');
        let (Some(_k), Some(pid), Some(name)) = (parts.next(), parts.next(), parts.next()) else {
            continue;
        };
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        if run_dir
            .join(crate::run_dir::ledger_file(name, pid))
            .exists()
        {
            continue;
        }
        if let Ok((recs, base)) = crate::ledger::read(&path) {
            out.push((name.to_string(), pid, recs, base));
        }
    }
    out
}

/// Merges the loops' ledger files into the run's `ledger.csv`, in time order, with the
/// ledgers killed processes left behind. Returns the number of events, or None when no
/// fault acted.
pub fn merge_ledgers(run_dir: &Path) -> Result<Option<usize>, ReportError> {
    let mut rows: Vec<(f64, String)> = vec![];
    let entries = std::fs::read_dir(run_dir).map_err(|e| ReportError::Bad {
        path: run_dir.display().to_string(),
        what: e.to_string(),
    })?;
    let mut any = false;
    for e in entries.flatten() {
        let path = e.path();
        if !path
            .file_name()
            .and_then(|f| f.to_str())
            .is_some_and(crate::run_dir::is_process_ledger)
        {
            continue;
        }
        any = true;
        let text = std::fs::read_to_string(&path).map_err(|e| ReportError::Bad {
            path: path.display().to_string(),
            what: e.to_string(),
        })?;
        for line in text.lines().skip(1) {
            let t = line
                .split(',')
                .next()
                .and_then(|t| t.parse::<f64>().ok())
                .unwrap_or(0.0);
            rows.push((t, line.to_string()));
        }
    }
    for (name, _, recs, base) in leftover_ledgers(run_dir) {
        any = true;
        rows.extend(crate::node::ledger_rows(&name, &recs, base));
    }
    if !any {
        return Ok(None);
    }
    // By time, then by the row itself: rows of one instant from several ports come out in
    // the same order whichever process wrote its file first (a lockstep run's ledger is
    // then byte-identical from run to run).
    rows.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
    let mut out = String::from(crate::node::LEDGER_HEADER);
    out.push('\n');
    for (_, r) in &rows {
        out.push_str(r);
        out.push('\n');
    }
    let path = run_dir.join(crate::run_dir::LEDGER);
    std::fs::write(&path, out).map_err(|e| ReportError::Bad {
        path: path.display().to_string(),
        what: e.to_string(),
    })?;
    Ok(Some(rows.len()))
}

/// The fault section: each configured fault with its ledger and what the readers saw.
fn fault_reports(
    resolved: &Resolved,
    faults: &[crate::fault::FaultConfig],
    parts: &BTreeMap<String, Vec<crate::fault::FaultRecord>>,
    loops: &[LoopReport],
    events: &[ProcessEvent],
) -> Vec<FaultReport> {
    let mut out = vec![];
    for f in faults {
        let name = f.label();
        let mut fr = FaultReport {
            name: name.clone(),
            kind: f.kind,
            at: match (&f.topic, &f.target) {
                (Some(t), _) if f.is_receive() => format!(
                    "{t} (receive side, {})",
                    f.reader.as_deref().unwrap_or("every reader")
                ),
                (Some(t), _) => t.clone(),
                (None, Some(l)) => l.clone(),
                _ => String::new(),
            },
            start_s: f.start_s,
            end_s: f.duration_s.map(|d| f.start_s + d),
            ..Default::default()
        };
        if f.is_topic_fault() {
            let recs: Vec<&crate::fault::FaultRecord> = parts
                .values()
                .flatten()
                .filter(|r| r.name == name)
                .collect();
            fr.injected = recs.iter().map(|r| r.injected).sum();
            fr.first_sequence_numbers = recs
                .iter()
                .flat_map(|r| r.seqs.iter().copied())
                .take(16)
                .collect();
            let first_ns = recs
                .iter()
                .filter(|r| r.injected > 0)
                .map(|r| r.first_ns)
                .min();
            let topic = f.topic.as_deref().unwrap_or("");
            // Each reader the fault reaches, with the detectors that watch it there: (loop,
            // detector, first detection, count). A reader without a watch of this fault
            // (none was set up) shows its input's first detection and count over the run.
            let mut rows: Vec<(String, String, Option<u64>, u64, bool)> = vec![];
            for l in loops {
                if f.is_receive() && f.reader.as_deref().is_some_and(|r| r != l.name) {
                    continue;
                }
                for i in l.inputs.iter().filter(|i| i.topic == topic) {
                    let ws: Vec<&stats::FaultWatch> =
                        i.fault_watches.iter().filter(|w| w.fault == name).collect();
                    if ws.is_empty() {
                        if let Some(d) = f.kind.detector() {
                            let first = i.first_detected_ns.get(d).copied();
                            rows.push((l.name.clone(), d.into(), first, input_count(i, d), false));
                        }
                    }
                    for w in ws {
                        let first = (w.first_ns != 0).then_some(w.first_ns);
                        rows.push((l.name.clone(), w.detector.clone(), first, w.count, true));
                    }
                }
            }
            match rows.first().map(|r| r.1.clone()) {
                Some(d0) => {
                    for (l, d, first, count, _) in &rows {
                        fr.detections.push(FaultDetection {
                            loop_name: l.clone(),
                            detector: d.clone(),
                            count: *count,
                            // From the first injection; a detection in the window before it
                            // (a natural one) counts as at once.
                            time_to_detect_ms: match (first, first_ns) {
                                (Some(t), Some(f0)) => Some(t.saturating_sub(f0) as f64 * 1e-6),
                                _ => None,
                            },
                        });
                    }
                    let d = d0.as_str();
                    // Detected when a reader's watch of this fault fired (a detection in its
                    // window), or, unwatched, when the input counted any.
                    let mut fired: Vec<&str> = rows
                        .iter()
                        .filter(|r| if r.4 { r.2.is_some() } else { r.3 > 0 })
                        .map(|r| r.1.as_str())
                        .collect();
                    fired.sort_unstable();
                    fired.dedup();
                    let depth = resolved.topics.get(topic).map_or(1, |t| t.qos.depth);
                    let busiest = |f: fn(&stats::InputSummary) -> u64| {
                        loops
                            .iter()
                            .flat_map(|l| l.inputs.iter().filter(|i| i.topic == topic))
                            .map(f)
                            .max()
                            .unwrap_or(0)
                    };
                    fr.verdict = transport_verdict(&TransportOutcome {
                        kind: f.kind,
                        injected: fr.injected,
                        depth,
                        first_detector: d,
                        fired: &fired,
                        gaps: busiest(|i| i.gaps),
                        superseded: busiest(|i| i.superseded),
                    });
                }
                None => {
                    // Valid samples: a consumer's own range check is the only detector; its
                    // count is over the whole run, so it is reported, not attributed.
                    let rejected: f64 = loops
                        .iter()
                        .filter(|l| l.inputs.iter().any(|i| i.topic == topic))
                        .filter_map(|l| l.counters.get("commands_rejected"))
                        .sum();
                    fr.verdict = if rejected > 0.0 {
                        format!("undetectable at the transport by design (valid, finite samples); the consumers' range checks rejected {rejected} commands over the run (never applied)")
                    } else {
                        "undetectable at the transport by design (valid, finite samples): see the closed-loop outcome".into()
                    };
                }
            }
        } else if f.kind == crate::fault::FaultKind::Slow {
            // Carried out inside the loop's own process, release by release: its counters
            // say on how many and from when.
            let target = loops.iter().find(|l| l.name == fr.at);
            let get = |k: String| target.and_then(|l| l.counters.get(&k).copied());
            let n = get(format!("fault.{name}.releases_slowed")).unwrap_or(0.0);
            fr.injected = n as u64;
            fr.verdict = match get(format!("fault.{name}.first_s.min")) {
                Some(t) if n > 0.0 => format!(
                    "{n} releases slowed by {} us from {t:.3} s",
                    f.extra_us.unwrap_or(0)
                ),
                _ => "not carried out".into(),
            };
        } else {
            let evs: Vec<&ProcessEvent> = events
                .iter()
                .filter(|e| e.loop_name == fr.at && e.what.contains(&name))
                .collect();
            fr.injected = evs.len() as u64;
            fr.verdict = if evs.is_empty() {
                "not carried out".into()
            } else {
                evs.iter()
                    .map(|e| format!("{} at {:.2} s", e.what, e.t_s))
                    .collect::<Vec<_>>()
                    .join("; ")
            };
        }
        out.push(fr);
    }
    out
}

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
    pub auto_phases: Vec<crate::phase::AutoPhase>,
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
}

/// What the readers of a topic fault's topic saw, for its verdict.
struct TransportOutcome<'a> {
    kind: crate::fault::FaultKind,
    injected: u64,
    /// The topic's depth (1: latest value).
    depth: usize,
    /// The detector of the fault's kind at its first reader.
    first_detector: &'a str,
    /// The detectors that fired in the fault's window (or, unwatched, over the run).
    fired: &'a [&'a str],
    /// Sequence gaps and superseded samples on the busiest reader.
    gaps: u64,
    superseded: u64,
}

/// The verdict of a topic fault that a transport detector watches.
fn transport_verdict(o: &TransportOutcome) -> String {
    let detected = !o.fired.is_empty();
    let latest = o.depth == 1;
    if o.injected == 0 {
        "not injected (no sample in the window, or probability too low)".into()
    } else if !detected && latest && o.kind == crate::fault::FaultKind::Duplicate {
        "invisible on a latest-value topic (depth 1): the second copy replaces the first in each reader's one-sample buffer, so no reader uses it twice; harmless by design".into()
    } else if !detected && latest && o.kind == crate::fault::FaultKind::Reorder {
        format!("on a latest-value topic (depth 1) the late older sample replaces the newer one in the readers' buffer: the newer is lost, seen as sequence gaps ({} on the busiest reader)", o.gaps)
    } else if !detected && latest && o.kind.is_loss() && o.superseded > 0 {
        // The gap detector counts lost samples only: none was, every drop fell between reads.
        format!("not seen as lost: on this latest-value topic (depth 1) every dropped sample would have been replaced by a newer one before its readers' next read (they read slower than it is written: {} superseded on the busiest reader); harmless at these rates", o.superseded)
    } else if detected {
        format!(
            "detected by the {} check{}",
            o.fired.join(" and "),
            if o.fired.len() > 1 { "s" } else { "" }
        )
    } else if o.first_detector == "stale" {
        "not detected: the delay stays below the readers' max_age".into()
    } else if o.first_detector == "out_of_range" {
        "undetectable at the transport: the values stayed within the readers' limits (valid, finite samples); see the closed-loop outcome".into()
    } else {
        "NOT detected".into()
    }
}

/// Adds one process's histograms (read from `path`) into the loop's merge, tag by tag.
fn merge_log(
    merged: &mut BTreeMap<String, hdrhistogram::Histogram<u64>>,
    logged: BTreeMap<String, hdrhistogram::Histogram<u64>>,
    path: &Path,
) -> Result<(), ReportError> {
    for (tag, h) in logged {
        match merged.get_mut(&tag) {
            Some(acc) => acc.add(&h).map_err(|e| ReportError::Bad {
                path: path.display().to_string(),
                what: format!("{e:?}"),
            })?,
            None => {
                merged.insert(tag, h);
            }
        }
    }
    Ok(())
}

/// Error building the report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Stats(#[from] stats::StatsFileError),
    #[error("{path}: {what}")]
    Bad { path: String, what: String },
}

/// Reads the loops' files in `run_dir` and builds the report.
pub fn build(
    run_dir: &Path,
    resolved: &Resolved,
    events: &[ProcessEvent],
    interrupted: bool,
    epoch_ns: u64,
) -> Result<Report, ReportError> {
    let mut per_loop: BTreeMap<String, Vec<(LoopSummary, std::path::PathBuf)>> = BTreeMap::new();
    let entries = std::fs::read_dir(run_dir).map_err(|e| ReportError::Bad {
        path: run_dir.display().to_string(),
        what: e.to_string(),
    })?;
    for entry in entries.flatten() {
        let path = entry.path();
        let Some(fname) = path.file_name().and_then(|f| f.to_str()) else {
            continue;
        };
        let Some(stem) = fname.strip_suffix(".json") else {
            continue;
        };
        let Some((name, pid)) = stem.rsplit_once('.') else {
            continue;
        };
        if pid.parse::<u32>().is_err() || resolved.loop_named(name).is_none() {
            continue;
        }
        let text = std::fs::read_to_string(&path).map_err(|e| ReportError::Bad {
            path: path.display().to_string(),
            what: e.to_string(),
        })?;
        let s: LoopSummary = serde_json::from_str(&text).map_err(|e| ReportError::Bad {
            path: path.display().to_string(),
            what: e.to_string(),
        })?;
        per_loop
            .entry(name.to_string())
            .or_default()
            .push((s, path.with_extension("hlog")));
    }

    let machine: Option<crate::machine::Machine> =
        std::fs::read_to_string(run_dir.join(crate::machine::FILE))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    let machine_warnings = match (&machine, resolved.set.run.lockstep) {
        (Some(m), false) => m.core_warnings(&crate::machine::pinned_cores(resolved)),
        _ => vec![],
    };
    let mut report = Report {
        machine,
        machine_warnings,
        name: resolved.set.run.name.clone(),
        run_id: crate::supervisor::run_id_of(run_dir),
        duration_s: resolved.set.run.duration_s,
        interrupted,
        lockstep: resolved.set.run.lockstep,
        process_events: events.to_vec(),
        ..Default::default()
    };
    let mut ledgers: BTreeMap<String, Vec<crate::fault::FaultRecord>> = per_loop
        .iter()
        .map(|(n, parts)| {
            (
                n.clone(),
                parts.iter().flat_map(|(s, _)| s.faults.clone()).collect(),
            )
        })
        .collect();
    // Killed processes left their ledger files instead.
    let leftovers = leftover_ledgers(run_dir);
    for (name, _, recs, _) in &leftovers {
        ledgers
            .entry(name.clone())
            .or_default()
            .extend(recs.iter().cloned());
    }
    for lp in &resolved.set.loops {
        let Some(mut parts) = per_loop.remove(&lp.name) else {
            report.warnings.push(format!(
                "loop {:?} left no results (it did not start or was killed)",
                lp.name
            ));
            report.loops.push(LoopReport {
                name: lp.name.clone(),
                kind: lp.kind.clone(),
                rate_hz: lp.rate_hz as f64,
                exit: "no results".into(),
                ..Default::default()
            });
            continue;
        };
        parts.sort_by_key(|(s, _)| s.pid);
        let mut merged: BTreeMap<String, hdrhistogram::Histogram<u64>> = BTreeMap::new();
        for (_, hlog) in &parts {
            merge_log(&mut merged, stats::read_interval_log(hlog)?, hlog)?;
        }
        // A process killed without writing its results left its interval log up to its last
        // full second: those releases' histograms join the merge.
        let mut recovered_logs: BTreeMap<u32, u64> = BTreeMap::new();
        for e in events
            .iter()
            .filter(|e| e.loop_name == lp.name && e.lost.is_some())
        {
            let hlog = run_dir.join(crate::run_dir::hlog_file(&lp.name, e.pid));
            let Ok(logged) = stats::read_interval_log(&hlog) else {
                continue;
            };
            let n = logged.get("wakeup_lateness").map_or(0, |h| h.len());
            merge_log(&mut merged, logged, &hlog)?;
            recovered_logs.insert(e.pid, n);
        }
        let pct = |tag: &str| merged.get(tag).map(Percentiles::of).unwrap_or_default();
        let last = &parts[parts.len() - 1].0;
        let mut lr = LoopReport {
            name: lp.name.clone(),
            kind: lp.kind.clone(),
            rate_hz: lp.rate_hz as f64,
            deadline_ns: last.deadline_ns,
            trigger: last.trigger.clone(),
            instances: parts.len(),
            wakeup_lateness_ns: pct("wakeup_lateness"),
            execution_ns: pct("execution"),
            response_ns: pct("response"),
            wakeup_lateness_executed_ns: pct("wakeup_lateness_executed"),
            response_executed_ns: pct("response_executed"),
            rt: last.rt.clone(),
            exit: last.exit.clone(),
            ..Default::default()
        };
        lr.instance_starts_s = parts
            .iter()
            .map(|(s, _)| {
                let base = if report.lockstep { 0 } else { epoch_ns };
                (s.first_release_ns as f64 - base as f64) * 1e-9
            })
            .collect();
        lr.instance_starts_s.sort_by(f64::total_cmp);
        let mut active_s = 0.0;
        for (s, _) in &parts {
            lr.releases += s.releases;
            lr.skipped += s.skipped;
            lr.deadline_misses += s.deadline_misses;
            active_s += s.active_s;
            for (k, v) in &s.counters {
                // Maxima and minima merge as such; everything else is a count or a sum.
                match lr.counters.get_mut(k) {
                    None => {
                        lr.counters.insert(k.clone(), *v);
                    }
                    Some(acc) if k.ends_with(".max") => *acc = acc.max(*v),
                    Some(acc) if k.ends_with(".min") => *acc = acc.min(*v),
                    Some(acc) => *acc += v,
                }
            }
        }
        // Processes that died without their files: their counts from the last snapshot.
        for e in events.iter().filter(|e| e.loop_name == lp.name) {
            if let Some(l) = e.lost {
                lr.instances += 1;
                lr.releases += l.releases;
                lr.skipped += l.skipped;
                lr.deadline_misses += l.deadline_misses;
                let detected: Vec<String> = stats::DETECT_NAMES
                    .iter()
                    .zip(l.input_faults)
                    .filter(|(_, n)| *n > 0)
                    .map(|(d, n)| format!("{n} {d}"))
                    .collect();
                report.notes.push(format!(
                    "loop {:?} pid {} died at {:.3} s without writing its results: its {} releases are counted from its last stats snapshot (its inputs had detected {}), {}{}",
                    lp.name,
                    e.pid,
                    e.t_s,
                    l.releases,
                    if detected.is_empty() {
                        "nothing".into()
                    } else {
                        detected.join(", ")
                    },
                    match recovered_logs.get(&e.pid) {
                        Some(n) => format!("its histograms up to its last full second ({n} releases) were recovered from its interval log"),
                        None => "its histograms are lost".into(),
                    },
                    match (
                        l.faults_injected,
                        leftovers.iter().any(|x| x.0 == lp.name && x.1 == e.pid),
                    ) {
                        (0, _) => String::new(),
                        (n, true) => format!(
                            "; its fault ledger ({n} samples faulted by its last snapshot) was recovered from its ledger file"
                        ),
                        (n, false) => format!(
                            ", and so is its fault ledger: its ports had faulted {n} samples, missing from ledger.csv and the Faults table's counts"
                        ),
                    }
                ));
            }
        }
        lr.expected_releases = last.expected_releases;
        // A restarted instance counts the grid points before its start as skipped, the
        // earlier instances' releases among them: every grid point is executed or skipped.
        if lr.instances > 1 && lr.trigger != "lockstep" {
            lr.skipped = lr.expected_releases.saturating_sub(lr.releases);
        }
        lr.achieved_rate_hz = if active_s > 0.0 {
            lr.releases as f64 / active_s
        } else {
            0.0
        };
        // Inputs: counts summed over instances, age from the merged histogram.
        for (s, _) in &parts {
            for i in &s.inputs {
                match lr.inputs.iter_mut().find(|x| x.topic == i.topic) {
                    Some(x) => {
                        x.received += i.received;
                        x.gaps += i.gaps;
                        x.superseded += i.superseded;
                        x.lost += i.lost;
                        x.duplicates += i.duplicates;
                        x.reordered += i.reordered;
                        x.stale += i.stale;
                        x.no_new_data += i.no_new_data;
                        x.corrupted += i.corrupted;
                        x.non_finite += i.non_finite;
                        x.repeated += i.repeated;
                        x.out_of_range += i.out_of_range;
                        // Restarted instances watch the same faults: merge them.
                        for w in &i.fault_watches {
                            match x
                                .fault_watches
                                .iter_mut()
                                .find(|y| y.fault == w.fault && y.detector == w.detector)
                            {
                                Some(y) => {
                                    y.count += w.count;
                                    if y.first_ns == 0
                                        || (w.first_ns != 0 && w.first_ns < y.first_ns)
                                    {
                                        y.first_ns = w.first_ns;
                                    }
                                }
                                None => x.fault_watches.push(w.clone()),
                            }
                        }
                        x.last_seq = x.last_seq.max(i.last_seq);
                    }
                    None => lr.inputs.push(i.clone()),
                }
            }
        }
        for i in &mut lr.inputs {
            if let Some(h) = merged.get(&input_age_tag(&i.topic)) {
                i.age_ns = Percentiles::of(h);
            }
        }
        for name in parts.iter().flat_map(|(s, _)| s.histograms.keys()) {
            if let Some(h) = merged.get(name) {
                lr.histograms.insert(name.clone(), Percentiles::of(h));
            }
        }
        for w in &last.rt.warnings {
            report.warnings.push(format!(
                "loop {:?}: real-time request refused: {w}",
                lp.name
            ));
        }
        report
            .tracking
            .extend(stats::tracking_metrics(&lr.name, &lr.counters));
        report.loops.push(lr);
    }
    for e in events.iter().filter(|e| e.failure) {
        report.warnings.push(format!(
            "loop {:?} (pid {}) {} at t = {:.2} s",
            e.loop_name, e.pid, e.what, e.t_s
        ));
    }
    let faults = run_faults(run_dir, resolved);
    report.faults = fault_reports(resolved, &faults, &ledgers, &report.loops, events);
    if !report.lockstep {
        let pick = crate::sched::Pick::P99;
        let (tasks, _) = crate::sched::tasks_from(resolved, &report.loops, pick);
        report.schedulability = Some(crate::sched::analyse(&tasks, pick.percentile()));
    }
    if report.lockstep {
        // Simulated time: a release's wall-clock response says nothing about a deadline, and
        // the verdict says deadlines are not evaluated; none are counted as missed either.
        for l in report.loops.iter_mut() {
            l.deadline_misses = 0;
        }
    }
    report.deadlines_met = !report.lockstep
        && report.warnings.is_empty()
        && report
            .loops
            .iter()
            .all(|l| l.deadline_misses == 0 && l.skipped == 0 && l.releases > 0);
    Ok(report)
}

fn us(ns: u64) -> String {
    let v = ns as f64 / 1000.0;
    if v >= 1000.0 {
        format!("{:.1}ms", v / 1000.0)
    } else if v >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

fn rt_text(rt: &RtGrant) -> String {
    let mut parts = vec![];
    if let Some(c) = rt.core {
        parts.push(format!("core {c}"));
    }
    if let Some(p) = rt.fifo_priority {
        parts.push(format!("FIFO {p}"));
    }
    if rt.mlockall {
        parts.push("mlock".into());
    }
    if rt.timer_slack_1ns {
        parts.push("slack 1ns".into());
    }
    if rt.cpu_dma_latency {
        parts.push("dma_lat 0".into());
    }
    if !rt.warnings.is_empty() {
        parts.push(format!("{} refused", rt.warnings.len()));
    }
    parts.join(", ")
}

/// The per-loop table (markdown, also readable in a terminal). Times in microseconds.
pub fn render_table(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| loop | rate Hz (achieved) | releases | skipped | misses | wake-up lateness p50 / p99 / p99.9 / max us | execution p50 / p99 / max us | response p50 / p99 / max us | input age p50 / p99 us | real time |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for l in &r.loops {
        let w = &l.wakeup_lateness_ns;
        let e = &l.execution_ns;
        let rs = &l.response_ns;
        let ages: Vec<String> = l
            .inputs
            .iter()
            .map(|i| format!("{} / {}", us(i.age_ns.p50), us(i.age_ns.p99)))
            .collect();
        let _ = writeln!(
            s,
            "| {} | {} ({:.1}) | {} | {} | {} | {} / {} / {} / {} | {} / {} / {} | {} / {} / {} | {} | {} |",
            l.name,
            l.rate_hz,
            l.achieved_rate_hz,
            l.releases,
            l.skipped,
            if r.lockstep {
                "-".to_string()
            } else {
                l.deadline_misses.to_string()
            },
            us(w.p50),
            us(w.p99),
            us(w.p999),
            us(w.max),
            us(e.p50),
            us(e.p99),
            us(e.max),
            us(rs.p50),
            us(rs.p99),
            us(rs.max),
            if ages.is_empty() { "-".into() } else { ages.join("; ") },
            rt_text(&l.rt)
        );
    }
    s
}

/// The whole report as markdown.
pub fn render_markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# flightloop run {} ({})\n", r.run_id, r.name);
    let _ = writeln!(
        s,
        "Duration {:.1} s{}. Verdict: **{}**.\n",
        r.duration_s,
        if r.interrupted { ", interrupted" } else { "" },
        if r.recovered {
            "withheld: recovered after the supervisor died (process events unknown)"
        } else if r.lockstep {
            "lockstep (simulated time): deadlines are not evaluated; execution columns are wall-clock costs, achieved rate is simulated releases per wall second"
        } else if r.deadlines_met {
            "every deadline met, every real-time request granted"
        } else {
            "NOT all deadlines met or real-time requests granted"
        }
    );
    for l in r
        .loops
        .iter()
        .filter(|l| l.deadline_misses > 0 || l.skipped > 0)
    {
        let _ = writeln!(
            s,
            "- {}: {} of {} releases missed the {} us deadline, {} releases skipped",
            l.name,
            l.deadline_misses,
            l.releases,
            l.deadline_ns / 1000,
            l.skipped
        );
    }
    if r.loops
        .iter()
        .any(|l| l.deadline_misses > 0 || l.skipped > 0)
    {
        s.push('\n');
    }
    s.push_str(&render_table(r));
    let inputs: Vec<_> = r
        .loops
        .iter()
        .flat_map(|l| l.inputs.iter().map(move |i| (l, i)))
        .collect();
    if !inputs.is_empty() {
        let _ = writeln!(s, "\n## Inputs\n");
        let _ = writeln!(s, "Missing sequence numbers are split: superseded (a newer sample replaced them before a read: expected when a loop reads a faster topic) and lost (a read should have had them and did not).\n");
        let _ = writeln!(s, "| loop | topic | received | superseded | lost | duplicates | reordered | stale | corrupted | non-finite | out of range | repeated | age p50 / p99 / max us |");
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for (l, i) in inputs {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} / {} / {} |",
                l.name,
                i.topic,
                i.received,
                i.superseded,
                i.lost,
                i.duplicates,
                i.reordered,
                i.stale,
                i.corrupted,
                i.non_finite,
                i.out_of_range,
                i.repeated,
                us(i.age_ns.p50),
                us(i.age_ns.p99),
                us(i.age_ns.max)
            );
        }
    }
    let extra: Vec<_> = r
        .loops
        .iter()
        .flat_map(|l| l.histograms.iter().map(move |(n, p)| (l, n, p)))
        .collect();
    if !extra.is_empty() {
        let _ = writeln!(s, "\n## Loop metrics\n");
        let _ = writeln!(s, "| loop | metric | count | p50 / p99 / p99.9 / max us |");
        let _ = writeln!(s, "|---|---|---|---|");
        for (l, n, p) in extra {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} / {} / {} / {} |",
                l.name,
                n,
                p.count,
                us(p.p50),
                us(p.p99),
                us(p.p999),
                us(p.max)
            );
        }
    }
    if !r.tracking.is_empty() {
        let _ = writeln!(s, "\n## Tracking\n");
        let _ = writeln!(
            s,
            "Errors each loop measured against its own reference at its own rate.\n"
        );
        let _ = writeln!(s, "| loop | error | samples | RMS | max |");
        let _ = writeln!(s, "|---|---|---|---|---|");
        for t in &r.tracking {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.3} | {:.3} |",
                t.loop_name, t.name, t.samples, t.rms, t.max
            );
        }
    }
    let sat: Vec<_> = r
        .loops
        .iter()
        .flat_map(|l| {
            l.counters
                .iter()
                .filter(|(k, _)| k.contains("saturation") || k.contains("failsafe"))
                .map(move |(k, v)| (l, k, v))
        })
        .collect();
    if !sat.is_empty() {
        let _ = writeln!(s, "\n## Saturation and failsafe counts\n");
        let _ = writeln!(s, "| loop | counter | releases | count |");
        let _ = writeln!(s, "|---|---|---|---|");
        for (l, k, v) in sat {
            let _ = writeln!(s, "| {} | {} | {} | {} |", l.name, k, l.releases, v);
        }
    }
    let restarted: Vec<&LoopReport> = r.loops.iter().filter(|l| l.instances > 1).collect();
    if !restarted.is_empty() {
        let _ = writeln!(s, "\n## Restarts\n");
        for l in restarted {
            let starts: Vec<String> = l
                .instance_starts_s
                .iter()
                .map(|t| format!("{t:.3} s"))
                .collect();
            let _ = writeln!(
                s,
                "- {}: {} instances, first releases at {}",
                l.name,
                l.instances,
                starts.join(", ")
            );
        }
        for e in &r.process_events {
            let _ = writeln!(
                s,
                "- {:.3} s {} (pid {}): {}",
                e.t_s, e.loop_name, e.pid, e.what
            );
        }
    }
    if !r.faults.is_empty() {
        let _ = writeln!(s, "\n## Faults\n");
        let _ = writeln!(
            s,
            "| fault | kind | at | window s | injected | detected by | time to detect ms | verdict |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
        for f in &r.faults {
            // A fault that went undetected lists no empty rows of the checks that watched it.
            let shown: Vec<&FaultDetection> = f
                .detections
                .iter()
                .filter(|d| {
                    !f.verdict.contains("undetectable")
                        || d.count > 0
                        || d.time_to_detect_ms.is_some()
                })
                .collect();
            let det: Vec<String> = shown
                .iter()
                .map(|d| format!("{}: {} {}", d.loop_name, d.count, d.detector))
                .collect();
            let ttd: Vec<String> = shown
                .iter()
                .map(|d| {
                    d.time_to_detect_ms
                        .map_or("-".into(), |t| format!("{t:.1}"))
                })
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.1} .. {} | {} | {} | {} | {}{} |",
                f.name,
                f.kind,
                f.at,
                f.start_s,
                f.end_s.map_or("end".into(), |e| format!("{e:.1}")),
                f.injected,
                if det.is_empty() {
                    "-".into()
                } else {
                    det.join("; ")
                },
                if ttd.is_empty() {
                    "-".into()
                } else {
                    ttd.join("; ")
                },
                f.verdict,
                f.outcome
                    .as_ref()
                    .map_or(String::new(), |o| format!("; {}", o.render()))
            );
        }
        let env: Vec<String> = r
            .loops
            .iter()
            .flat_map(|l| {
                l.counters
                    .iter()
                    .filter(|(k, _)| {
                        k.starts_with("envelope.")
                            || *k == "commands_rejected"
                            || *k == "failsafe_releases"
                    })
                    .map(move |(k, v)| format!("{}.{k} = {v:.2}", l.name))
            })
            .collect();
        if !env.is_empty() {
            let _ = writeln!(
                s,
                "\nClosed-loop outcome: {}; tracking above.",
                env.join(", ")
            );
        }
    }
    if let Some(a) = &r.schedulability {
        let _ = writeln!(s, "\n## Schedulability\n");
        s.push_str(&crate::sched::render(a));
    }
    if !r.files.is_empty() {
        let _ = writeln!(s, "\n## Files\n");
        for f in &r.files {
            let _ = writeln!(s, "- {f}");
        }
    }
    if !r.design_checks.is_empty() {
        let _ = writeln!(s, "\n## Design checks\n");
        for n in &r.design_checks {
            let _ = writeln!(s, "- {n}");
        }
    }
    if !r.notes.is_empty() {
        let _ = writeln!(s, "\n## Notes\n");
        for n in &r.notes {
            let _ = writeln!(s, "- {n}");
        }
    }
    if let Some(m) = &r.machine {
        let _ = writeln!(
            s,
            "\n## Machine\n\nAt the run's start (`flightloop doctor` says the same, with advice): kernel {} {}, {} CPUs.\n",
            m.kernel_release.as_deref().unwrap_or("?"),
            m.kernel_version.as_deref().unwrap_or(""),
            m.cpus
        );
        for f in m.findings() {
            let _ = writeln!(s, "- {}{}", if f.ok { "" } else { "**note** " }, f.what);
        }
        for w in &r.machine_warnings {
            let _ = writeln!(s, "- **note** {w}");
        }
    }
    if !r.warnings.is_empty() {
        let _ = writeln!(s, "\n## Warnings\n");
        for w in &r.warnings {
            let _ = writeln!(s, "- {w}");
        }
    }
    s
}

/// Rebuilds the report of a run whose supervisor died before writing it, from the run
/// directory alone: the config it ran (`config.toml`), its time base (`epoch.json`) and the
/// summaries, histogram logs and ledgers the loops left. `kinds` are the registered kinds.
/// Returns the report and the config it was built against.
pub fn recover(
    run_dir: &Path,
    kinds: &[crate::config::KindInfo],
    cores: usize,
) -> Result<(Report, Resolved), ReportError> {
    let bad = |f: &str, what: String| ReportError::Bad {
        path: run_dir.join(f).display().to_string(),
        what,
    };
    let text = std::fs::read_to_string(run_dir.join(crate::run_dir::CONFIG))
        .map_err(|e| bad("config.toml", format!("{e}; not a run directory?")))?;
    let resolved = crate::config::parse(&text, None)
        .and_then(|set| crate::config::validate(set, kinds, cores, None))
        .map_err(|e| bad("config.toml", e.to_string()))?;
    let epoch: serde_json::Value = std::fs::read_to_string(run_dir.join(crate::run_dir::EPOCH))
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
        .map_err(|e| {
            bad(
                "epoch.json",
                format!("{e}; the run never started its loops"),
            )
        })?;
    let epoch_ns = epoch["epoch_ns"]
        .as_u64()
        .ok_or_else(|| bad("epoch.json", "no epoch_ns".into()))?;
    let mut r = build(run_dir, &resolved, &[], true, epoch_ns)?;
    r.recovered = true;
    r.deadlines_met = false;
    r.warnings.push(
        "recovered: the supervisor did not finish this run (killed?); this report was rebuilt from \
         the loops' files, process events (exits, restarts, kills) are unknown and the verdict \
         is withheld"
            .into(),
    );
    Ok((r, resolved))
}

/// Writes report.json and report.md into `run_dir` (and the merged `ledger.csv`).
pub fn write(run_dir: &Path, r: &Report) -> Result<(), ReportError> {
    merge_ledgers(run_dir)?;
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

/// Reads a run directory's report.json.
pub fn read(run_dir: &Path) -> Result<Report, ReportError> {
    let path = run_dir.join(crate::run_dir::REPORT_JSON);
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::Bad {
        path: path.display().to_string(),
        what: e.to_string(),
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::Bad {
        path: path.display().to_string(),
        what: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_outcome_is_rendered_and_read_by_its_keys_alone() {
        let m = |name: &str, key: &str, value, unit: &str, decimals| Measure {
            name: name.into(),
            key: key.into(),
            value,
            unit: unit.into(),
            decimals,
            none: "not within the run".into(),
        };
        let o = FaultOutcome {
            measures: vec![
                m("error", "err_m", Some(0.123), "m", 2),
                m("recovery", "rec_s", None, "s", 2),
                m("count", "n", Some(3.0), "", 0),
            ],
        };
        assert_eq!(
            o.render(),
            "error 0.12 m, recovery not within the run, count 3"
        );
        assert_eq!(o.get("err_m"), Some(0.123));
        assert_eq!(o.get("rec_s"), None);
        assert_eq!(o.get("nope"), None);
    }

    fn verdict(kind: &str, depth: usize, fired: &[&str], superseded: u64) -> String {
        transport_verdict(&TransportOutcome {
            kind: kind.parse().unwrap(),
            injected: 10,
            depth,
            first_detector: "gap",
            fired,
            gaps: 40,
            superseded,
        })
    }

    #[test]
    fn a_drop_is_harmless_only_on_a_latest_value_topic_where_nothing_was_lost() {
        // No lost sample (the gap detector did not fire) and samples superseded between
        // reads: the drops fell where a newer sample would have replaced them anyway.
        assert!(verdict("drop", 1, &[], 30).starts_with("not seen as lost"));
        assert!(verdict("burst", 1, &[], 30).contains("30 superseded"));
        // A lost sample is a detection, whatever else happened.
        assert_eq!(
            verdict("drop", 1, &["gap"], 30),
            "detected by the gap check"
        );
        // On a queue every missing sample is lost; nothing seen there is a miss. So is a
        // latest-value topic where nothing was superseded either (no reader slower).
        assert_eq!(verdict("drop", 4, &[], 30), "NOT detected");
        assert_eq!(verdict("drop", 1, &[], 0), "NOT detected");
        // The other latest-value cases keep their own verdicts.
        assert!(verdict("duplicate", 1, &[], 0).starts_with("invisible"));
        assert!(verdict("reorder", 1, &[], 0).contains("40 on the busiest reader"));
        assert_eq!(
            verdict("duplicate", 1, &["duplicate", "gap"], 0),
            "detected by the duplicate and gap checks"
        );
        let mut o = TransportOutcome {
            kind: crate::fault::FaultKind::Drop,
            injected: 0,
            depth: 1,
            first_detector: "gap",
            fired: &[],
            gaps: 0,
            superseded: 0,
        };
        assert!(transport_verdict(&o).starts_with("not injected"));
        o.injected = 3;
        o.first_detector = "stale";
        assert!(transport_verdict(&o).starts_with("not detected: the delay"));
    }
}
