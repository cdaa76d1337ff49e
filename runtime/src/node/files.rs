//! What a loop process leaves in the run directory: its summary (`<loop>.<pid>.json`), its
//! histograms as an interval log (`.hlog`) and its fault ledger (`.ledger.csv`); and the
//! summary itself, built from the executive's stats, the ports and the law's counters.

use std::collections::BTreeMap;
use std::path::Path;

use super::context::Ports;
use super::lockstep::LockstepPorts;
use super::{chores::Chores, Loop, NodeError, NodeSpec};
use crate::config::{LoopConfig, Resolved};
use crate::periodic::{Executive, Schedule};
use crate::rt::RtGrant;
use crate::run_dir::ledger_file;
use crate::stats::{self, InputStats, InputSummary, LoopSummary, OutputSummary, Percentiles};

/// Time zero of fault windows and ledger times: 0 in lockstep, the epoch otherwise.
pub(super) fn time_base(resolved: &Resolved, spec: &NodeSpec) -> u64 {
    if resolved.set.run.lockstep {
        0
    } else {
        spec.epoch_ns
    }
}

/// Opens the loop's per-second interval log (with its writer thread) and gives the inputs
/// and the law their recorders.
pub(super) fn open_interval_log(
    spec: &NodeSpec,
    resolved: &Resolved,
    lp: &LoopConfig,
    ports: &Ports,
    law: &mut dyn Loop,
) -> Result<crate::stats::intervals::IntervalLog, NodeError> {
    let law_tags: Vec<String> = law
        .histograms()
        .iter()
        .map(|(n, _)| n.to_string())
        .collect();
    let interval_tags: Vec<String> = stats::LOOP_TAGS
        .iter()
        .map(|t| t.to_string())
        .chain(
            ports
                .inputs
                .iter()
                .map(|i| input_age_tag(&i.borrow().topic)),
        )
        .chain(law_tags.iter().cloned())
        .collect();
    let hlog_path = spec
        .run_dir
        .join(crate::run_dir::hlog_file(&lp.name, std::process::id()));
    let intervals = crate::stats::intervals::IntervalLog::create(
        &hlog_path,
        &hlog_comment(&lp.name, &lp.kind, resolved.set.run.lockstep),
        &interval_tags,
    )?;
    for (i, input) in ports.inputs.iter().enumerate() {
        input.borrow_mut().age_interval = Some(intervals.rec(stats::LOOP_TAGS.len() + i));
    }
    let law_base = stats::LOOP_TAGS.len() + ports.inputs.len();
    law.attach_intervals(&|name: &str| {
        law_tags
            .iter()
            .position(|t| t == name)
            .map(|i| intervals.rec(law_base + i))
    });
    Ok(intervals)
}

/// The allocator's counts over the release phase (see `alloc`).
pub(super) struct ReleaseCounts {
    heap: u64,
    pool: u64,
    reconnect_heap: u64,
    reconnects: u64,
}

impl ReleaseCounts {
    /// Enters the release phase and notes the counts at its start.
    pub(super) fn enter() -> Self {
        crate::alloc::enter_release_phase();
        let (heap, pool) = crate::alloc::release_phase_counts();
        let (reconnect_heap, reconnects) = crate::alloc::connect_counts();
        Self {
            heap,
            pool,
            reconnect_heap,
            reconnects,
        }
    }

    /// Leaves the release phase: the counts over it.
    pub(super) fn leave(self) -> Self {
        crate::alloc::leave_release_phase();
        let (heap, pool) = crate::alloc::release_phase_counts();
        let (reconnect_heap, reconnects) = crate::alloc::connect_counts();
        Self {
            heap: heap - self.heap,
            pool: pool - self.pool,
            reconnect_heap: reconnect_heap - self.reconnect_heap,
            reconnects: reconnects - self.reconnects,
        }
    }

    /// One loop's share of the counts of a release phase that several loops ran in one
    /// thread (`executor`): its own steps' allocations (`heap`, `pool`), and the phase's
    /// reconnections, which no one loop made alone.
    pub(super) fn share(&self, (heap, pool): (u64, u64)) -> Self {
        Self {
            heap,
            pool,
            reconnect_heap: self.reconnect_heap,
            reconnects: self.reconnects,
        }
    }
}

/// How the release phase ended.
pub(super) struct RunEnd {
    pub(super) exit: String,
    pub(super) trigger: &'static str,
    /// Grid points missed before the first release (a late start).
    pub(super) late_start: u64,
    pub(super) first_release: u64,
    pub(super) end_ns: u64,
    pub(super) counts: ReleaseCounts,
    pub(super) grant: RtGrant,
}

/// The loop's summary at the end of its run.
#[allow(clippy::too_many_arguments)]
pub(super) fn summarize(
    lp: &LoopConfig,
    resolved: &Resolved,
    schedule: &Schedule,
    ex: &mut Executive,
    ports: &Ports,
    law: &dyn Loop,
    chores: &Chores,
    lockstep: Option<&LockstepPorts>,
    run: RunEnd,
) -> LoopSummary {
    if lockstep.is_none() {
        ex.stats.skipped += run.late_start;
    }
    let st = &ex.stats;
    let fault_names: Vec<String> = resolved
        .set
        .faults
        .iter()
        .map(|f| f.label())
        .chain((0..crate::fault::LIVE_SLOTS).map(crate::fault::live_label))
        .collect();
    LoopSummary {
        name: lp.name.clone(),
        kind: lp.kind.clone(),
        pid: std::process::id(),
        rate_hz: lp.rate_hz as f64,
        period_ns: schedule.period_ns,
        deadline_ns: schedule.deadline_ns,
        trigger: run.trigger.into(),
        // A data-triggered loop keeps its grid too: one release per slot (see periodic).
        expected_releases: match lockstep {
            Some(ls) => ls.due_releases(),
            // Stopped early (a signal, a stop command, a failure): the grid up to the stop,
            // every point of which it executed or skipped.
            None if run.exit != "end" => st.releases + st.skipped,
            None => schedule.due_releases(),
        },
        releases: st.releases,
        skipped: st.skipped,
        deadline_misses: st.deadline_misses,
        active_s: run.end_ns.saturating_sub(run.first_release) as f64 * 1e-9,
        // On the run's time base: simulated time in lockstep, where every loop starts at 0.
        first_release_ns: match lockstep {
            Some(_) => 0,
            None => run.first_release,
        },
        wakeup_lateness_ns: Percentiles::of(&st.wakeup_lateness),
        execution_ns: Percentiles::of(&st.execution),
        response_ns: Percentiles::of(&st.response),
        wakeup_lateness_executed_ns: Percentiles::of(&st.wakeup_lateness_executed),
        response_executed_ns: Percentiles::of(&st.response_executed),
        inputs: ports
            .inputs
            .iter()
            .map(|i| input_summary(&i.borrow(), &fault_names))
            .collect(),
        outputs: ports
            .outputs
            .iter()
            .map(|(t, s, _)| OutputSummary {
                topic: t.clone(),
                published: s.get(),
                last_seq: s.get(),
            })
            .collect(),
        histograms: law
            .histograms()
            .iter()
            .map(|(n, h)| (n.to_string(), Percentiles::of(h)))
            .collect(),
        counters: counters(law, chores, lockstep, &run),
        faults: ports.fault_records(),
        param_changes: vec![],
        rt: run.grant,
        exit: run.exit,
        clock_check: lockstep.is_none().then(crate::stats::ClockCheck::now),
    }
}

/// Leaves the loop's files in the run directory: the fault ledger (then the ledger files
/// kept for a kill are removed), the interval log and the summary.
pub(super) fn write_all(
    resolved: &Resolved,
    spec: &NodeSpec,
    summary: &LoopSummary,
    ex: &Executive,
    ports: &Ports,
    law: &dyn Loop,
    log: (crate::stats::intervals::IntervalLog, u64),
) -> Result<(), NodeError> {
    write_ledger(&spec.run_dir, summary, time_base(resolved, spec))?;
    ports.remove_ledger_files();
    let hists = law.histograms();
    write_loop_files(&spec.run_dir, summary, ex, ports, &hists, spec, log)
}

/// The law's counters and the runtime's own.
fn counters(
    law: &dyn Loop,
    chores: &Chores,
    lockstep: Option<&LockstepPorts>,
    run: &RunEnd,
) -> BTreeMap<String, f64> {
    let mut counters = BTreeMap::new();
    law.counters(&mut counters);
    // JSON has no infinities: a counter that is not finite (e.g. "closest approach" to a
    // waypoint never flown to) is left out.
    counters.retain(|_, v| v.is_finite());
    // Every runtime counter is one of `RUNTIME_COUNTERS` (campaigns leave them out).
    let put = |c: &mut BTreeMap<String, f64>, k: &str, v: f64| {
        assert!(
            super::RUNTIME_COUNTERS.contains(&k),
            "{k} is not in RUNTIME_COUNTERS"
        );
        c.insert(k.to_string(), v);
    };
    put(&mut counters, "late_start_releases", run.late_start as f64);
    if let Some(ls) = lockstep {
        let name = match ls.master {
            true => "lockstep.tick_resends",
            false => "lockstep.repeated_ticks",
        };
        put(&mut counters, name, (ls.resends + ls.repeats) as f64);
        if ls.master {
            put(
                &mut counters,
                "lockstep.recorder_waits",
                ls.recorder_waits as f64,
            );
        }
    }
    if chores.live_requests > 0 {
        put(
            &mut counters,
            "fault.live_requests",
            chores.live_requests as f64,
        );
        put(
            &mut counters,
            "fault.live_refused",
            chores.live_refused as f64,
        );
    }
    let c = &run.counts;
    // Meaningful when the process runs on `alloc::RtAllocator` (the flightloop binary does).
    put(&mut counters, "heap_allocs_in_releases", c.heap as f64);
    put(&mut counters, "pool_allocs_in_releases", c.pool as f64);
    // Connecting to peers that appeared during the run (restarts, `inject`): see alloc.
    put(
        &mut counters,
        "heap_allocs_in_reconnects",
        c.reconnect_heap as f64,
    );
    put(&mut counters, "reconnects", c.reconnects as f64);
    counters
}

/// Writes every event of this instance's fault ledgers: one row per sample a fault acted on.
pub(super) fn write_ledger(
    dir: &Path,
    summary: &LoopSummary,
    base_ns: u64,
) -> Result<(), NodeError> {
    if summary.faults.is_empty() {
        return Ok(());
    }
    let mut out = String::from(crate::fault::ledger::LEDGER_HEADER);
    out.push('\n');
    for (_, row) in crate::fault::ledger::rows(&summary.name, &summary.faults, base_ns) {
        out.push_str(&row);
        out.push('\n');
    }
    let path = dir.join(ledger_file(&summary.name, summary.pid));
    std::fs::write(&path, out).map_err(|source| {
        NodeError::Stats(stats::StatsFileError::Write {
            path: path.display().to_string(),
            source,
        })
    })
}

fn input_summary(i: &InputStats, fault_names: &[String]) -> InputSummary {
    InputSummary {
        topic: i.topic.clone(),
        received: i.received,
        gaps: i.gaps,
        superseded: i.superseded,
        lost: i.lost,
        duplicates: i.duplicates,
        reordered: i.reordered,
        stale: i.stale,
        no_new_data: i.no_new_data,
        first_seq: i.first_seq,
        last_seq: i.last_seq,
        age_ns: Percentiles::of(&i.age),
        corrupted: i.corrupted,
        non_finite: i.non_finite,
        repeated: i.repeated,
        publisher_restarts: i.publisher_restarts,
        first_detected_ns: stats::DETECT_NAMES
            .iter()
            .zip(i.first_detected_ns)
            .filter(|(_, t)| *t != 0)
            .map(|(n, t)| (n.to_string(), t))
            .collect(),
        out_of_range: i.out_of_range,
        fault_watches: i
            .watches
            .iter()
            .filter(|w| w.detect != stats::NO_DETECTOR)
            .filter_map(|w| {
                Some(stats::FaultWatch {
                    fault: fault_names.get(w.fault)?.clone(),
                    detector: stats::DETECT_NAMES.get(w.detect as usize)?.to_string(),
                    first_ns: w.first_ns,
                    count: w.count,
                })
            })
            .collect(),
    }
}

fn hlog_comment(name: &str, kind: &str, lockstep: bool) -> String {
    format!(
        "flightloop loop {name} ({kind}), times in ns, interval stamps in {} seconds",
        if lockstep {
            "simulated"
        } else {
            "CLOCK_MONOTONIC"
        }
    )
}

/// Tag of the input-age histogram of `topic` in a loop's interval log.
pub fn input_age_tag(topic: &str) -> String {
    format!("input_age:{}", topic.replace([' ', ','], "_"))
}

fn write_loop_files(
    dir: &Path,
    summary: &LoopSummary,
    ex: &Executive,
    ports: &Ports,
    extra: &[(&'static str, &hdrhistogram::Histogram<u64>)],
    spec: &NodeSpec,
    (intervals, end_ns): (crate::stats::intervals::IntervalLog, u64),
) -> Result<(), NodeError> {
    let st = &ex.stats;
    let borrowed: Vec<_> = ports.inputs.iter().map(|i| i.borrow()).collect();
    let tags: Vec<String> = borrowed.iter().map(|i| input_age_tag(&i.topic)).collect();
    let mut hists: Vec<(&str, &hdrhistogram::Histogram<u64>)> = vec![
        ("wakeup_lateness", &st.wakeup_lateness),
        ("execution", &st.execution),
        ("response", &st.response),
        ("wakeup_lateness_executed", &st.wakeup_lateness_executed),
        ("response_executed", &st.response_executed),
    ];
    for (t, i) in tags.iter().zip(&borrowed) {
        hists.push((t.as_str(), &i.age));
    }
    hists.extend_from_slice(extra);
    let start_s = spec.epoch_ns as f64 * 1e-9;
    let dur_s = spec.end_ns.saturating_sub(spec.epoch_ns) as f64 * 1e-9;
    // Several instances of one loop (restarts) leave one log each; the pid keeps them apart
    // (run_dir::hlog_file).
    // The per-second intervals are in the log already: append the rest of each total. If
    // that fails, the log is written again with the totals alone (nothing is lost).
    if intervals.finish(&hists, end_ns).is_err() {
        stats::write_interval_log(
            &dir.join(crate::run_dir::hlog_file(&summary.name, summary.pid)),
            &hlog_comment(&summary.name, &summary.kind, false),
            start_s,
            dur_s,
            &hists,
        )?;
    }
    let json = serde_json::to_string_pretty(summary).map_err(|e| NodeError::Setup {
        loop_name: summary.name.clone(),
        what: format!("summary: {e}"),
    })?;
    let path = dir.join(crate::run_dir::summary_file(&summary.name, summary.pid));
    std::fs::write(&path, json).map_err(|source| {
        NodeError::Stats(stats::StatsFileError::Write {
            path: path.display().to_string(),
            source,
        })
    })
}
