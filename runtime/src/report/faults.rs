//! The fault section of the report: the faults of the run as they happened (config, armed
//! and live ones), their ledgers merged over every port and process (killed ones' ledger
//! files too), what the readers detected and each fault's verdict.

use std::collections::BTreeMap;
use std::path::Path;

use super::ProcessEvent;
use super::{FaultDetection, FaultReport, LoopReport};
use crate::config::Resolved;
use crate::fault::{FaultConfig, FaultKind, FaultRecord};
use crate::stats::{self, InputSummary};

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

/// The fault section: each configured fault with its ledger and what the readers saw.
pub(super) fn fault_reports(
    resolved: &Resolved,
    faults: &[FaultConfig],
    parts: &BTreeMap<String, Vec<FaultRecord>>,
    loops: &[LoopReport],
    events: &[ProcessEvent],
) -> Vec<FaultReport> {
    faults
        .iter()
        .map(|f| {
            let mut fr = new_report(f);
            if f.is_topic_fault() {
                topic_fault(&mut fr, f, resolved, parts, loops);
            } else if f.kind.is_link() {
                link_fault(&mut fr, f, resolved, parts, loops);
            } else if f.kind == FaultKind::Slow {
                slow_fault(&mut fr, f, loops);
            } else {
                process_fault(&mut fr, events);
            }
            fr
        })
        .collect()
}

/// The report line of fault `f` before its outcome.
fn new_report(f: &FaultConfig) -> FaultReport {
    FaultReport {
        name: f.label(),
        kind: f.kind,
        at: match (&f.topic, &f.target) {
            (Some(t), _) if f.is_receive() => format!(
                "{t} (receive side, {})",
                f.reader.as_deref().unwrap_or("every reader")
            ),
            (Some(t), _) if f.is_bridge() => format!("{t} (bridge side)"),
            (Some(t), _) => t.clone(),
            (None, Some(h)) if f.kind.is_link() => format!("host {h} (every topic between hosts)"),
            (None, Some(l)) => l.clone(),
            _ => String::new(),
        },
        start_s: f.start_s,
        end_s: f.duration_s.map(|d| f.start_s + d),
        ..Default::default()
    }
}

/// A row of a topic fault's detections: (loop, detector, first detection [ns], count,
/// whether a watch of this fault counted it).
type Row = (String, String, Option<u64>, u64, bool);

/// The ledger of fault `fr` over every port (and bridge) that booked it: its count and
/// first sequence numbers into `fr`; its records and its first injection [ns].
fn booked<'a>(
    fr: &mut FaultReport,
    parts: &'a BTreeMap<String, Vec<FaultRecord>>,
) -> (Vec<&'a FaultRecord>, Option<u64>) {
    let recs: Vec<&FaultRecord> = parts
        .values()
        .flatten()
        .filter(|r| r.name == fr.name)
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
    (recs, first_ns)
}

/// A topic fault: its ledger over every port that injected it, and what its readers saw.
fn topic_fault(
    fr: &mut FaultReport,
    f: &FaultConfig,
    resolved: &Resolved,
    parts: &BTreeMap<String, Vec<FaultRecord>>,
    loops: &[LoopReport],
) {
    let name = fr.name.clone();
    let (_, first_ns) = booked(fr, parts);
    let topic = f.topic.as_deref().unwrap_or("");
    let rows = detection_rows(f, &name, topic, loops);
    match rows.first().map(|r| r.1.clone()) {
        Some(d0) => {
            let depth = resolved.topics.get(topic).map_or(1, |t| t.qos.depth);
            detected(fr, f, &rows, &d0, first_ns, depth, topic, loops)
        }
        None => undetectable(fr, topic, loops),
    }
}

/// A partition: its ledger over every topic the bridge here lost, and what the readers of
/// those topics saw (each a row per topic).
fn link_fault(
    fr: &mut FaultReport,
    f: &FaultConfig,
    resolved: &Resolved,
    parts: &BTreeMap<String, Vec<FaultRecord>>,
    loops: &[LoopReport],
) {
    let name = fr.name.clone();
    let (recs, first_ns) = booked(fr, parts);
    let mut topics: Vec<&str> = recs.iter().map(|r| r.topic.as_str()).collect();
    topics.sort_unstable();
    topics.dedup();
    let rows: Vec<Row> = topics
        .iter()
        .flat_map(|t| detection_rows(f, &name, t, loops))
        .collect();
    match (rows.first().map(|r| r.1.clone()), topics.first()) {
        (Some(d0), Some(t)) => {
            let depth = resolved.topics.get(*t).map_or(1, |x| x.qos.depth);
            detected(fr, f, &rows, &d0, first_ns, depth, t, loops)
        }
        _ if fr.injected == 0 => {
            fr.verdict = "not carried out (no sample crossed in its window)".into()
        }
        _ => fr.verdict = "no reader on this host watched the topics it cut".into(),
    }
}

/// Each reader the fault reaches, with the detectors that watch it there. A reader
/// without a watch of this fault (none was set up) shows its input's first detection and
/// count over the run.
fn detection_rows(f: &FaultConfig, name: &str, topic: &str, loops: &[LoopReport]) -> Vec<Row> {
    let mut rows: Vec<Row> = vec![];
    for l in loops {
        if f.is_receive() && f.reader.as_deref().is_some_and(|r| r != l.name) {
            continue;
        }
        for i in l.inputs.iter().filter(|i| i.topic == topic) {
            let ws: Vec<&stats::FaultWatch> =
                i.fault_watches.iter().filter(|w| w.fault == name).collect();
            // A fault on the bridge reaches only the readers it brings the topic to (they
            // watch it); a reader on the publisher's host reads it locally.
            if ws.is_empty() && !f.is_bridge() {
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
    rows
}

/// The detections of a topic fault a transport detector watches, and its verdict.
#[allow(clippy::too_many_arguments)]
fn detected(
    fr: &mut FaultReport,
    f: &FaultConfig,
    rows: &[Row],
    d0: &str,
    first_ns: Option<u64>,
    depth: usize,
    topic: &str,
    loops: &[LoopReport],
) {
    for (l, d, first, count, _) in rows {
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
    let d = d0;
    // Detected when a reader's watch of this fault fired (a detection in its
    // window), or, unwatched, when the input counted any.
    let mut fired: Vec<&str> = rows
        .iter()
        .filter(|r| if r.4 { r.2.is_some() } else { r.3 > 0 })
        .map(|r| r.1.as_str())
        .collect();
    fired.sort_unstable();
    fired.dedup();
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

/// A fault on valid samples: a consumer's own range check is the only detector; its count
/// is over the whole run, so it is reported, not attributed.
fn undetectable(fr: &mut FaultReport, topic: &str, loops: &[LoopReport]) {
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

/// A slow fault: carried out inside the loop's own process, release by release; its
/// counters say on how many and from when.
fn slow_fault(fr: &mut FaultReport, f: &FaultConfig, loops: &[LoopReport]) {
    let name = fr.name.clone();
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
}

/// A process fault the supervisor carried out: its events.
fn process_fault(fr: &mut FaultReport, events: &[ProcessEvent]) {
    let name = fr.name.clone();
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

/// What the readers of a topic fault's topic saw, for its verdict.
pub(super) struct TransportOutcome<'a> {
    pub(super) kind: crate::fault::FaultKind,
    pub(super) injected: u64,
    /// The topic's depth (1: latest value).
    pub(super) depth: usize,
    /// The detector of the fault's kind at its first reader.
    pub(super) first_detector: &'a str,
    /// The detectors that fired in the fault's window (or, unwatched, over the run).
    pub(super) fired: &'a [&'a str],
    /// Sequence gaps and superseded samples on the busiest reader.
    pub(super) gaps: u64,
    pub(super) superseded: u64,
}

/// The verdict of a topic fault that a transport detector watches.
pub(super) fn transport_verdict(o: &TransportOutcome) -> String {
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
