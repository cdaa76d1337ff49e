//! Building the report from a run directory: the loops' summaries and interval logs (every
//! instance of a restarted loop merged), the fault ledgers, the process events, the
//! schedulability analysis on the run's own execution times, and the verdict.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::faults::{fault_reports, run_faults};
use super::ProcessEvent;
use super::{LoopReport, Report, ReportError};
use crate::config::tool::ToolProcess;
use crate::config::{LoopConfig, Resolved};
use crate::fault::ledger::{leftovers as leftover_ledgers, Leftover};
use crate::node::input_age_tag;
use crate::stats::{self, InputSummary, LoopSummary, Percentiles};
use serde_json::json;

/// The summaries of every instance of each loop, with their interval log.
type Instances = Vec<(LoopSummary, PathBuf)>;

/// Merged histograms by tag.
type Merged = BTreeMap<String, hdrhistogram::Histogram<u64>>;

/// Reads the loops' files in `run_dir` and builds the report.
pub fn build(
    run_dir: &Path,
    resolved: &Resolved,
    events: &[ProcessEvent],
    interrupted: bool,
    epoch_ns: u64,
) -> Result<Report, ReportError> {
    let mut per_loop = read_summaries(run_dir, resolved)?;
    let mut report = header(run_dir, resolved, events, interrupted);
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
        per_instance(&lp.name, &parts, &mut report);
        let base_ns = if report.lockstep { 0 } else { epoch_ns };
        let ctx = LoopFiles {
            run_dir,
            lp,
            parts: &parts,
            events,
            leftovers: &leftovers,
        };
        let lr = ctx.loop_report(base_ns, &mut report)?;
        for w in &parts[parts.len() - 1].0.rt.warnings {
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
    report
        .param_changes
        .sort_by(|a, b| a.change.t_s.total_cmp(&b.change.t_s));
    clock_drift_warning(&mut report);
    verdict(run_dir, resolved, events, &ledgers, &mut report);
    Ok(report)
}

/// What each process of loop `name` reports of its own: its live parameter changes and its
/// clock check.
fn per_instance(name: &str, parts: &Instances, report: &mut Report) {
    for (s, _) in parts {
        if let Some(c) = s.clock_check {
            report.clock_checks.push(super::ClockCheckOf {
                loop_name: name.to_string(),
                pid: s.pid,
                check: c,
            });
        }
        report
            .param_changes
            .extend(s.param_changes.iter().map(|c| super::LoopParamChange {
                loop_name: name.to_string(),
                change: c.clone(),
            }));
    }
}

/// How far apart the time base may lie from CLOCK_MONOTONIC before the run says so [ns]: a
/// wake-up lateness or an input age is then off by as much.
pub const CLOCK_DRIFT_WARN_NS: u64 = 2_000;

/// A warning when a process's clock lay more than [`CLOCK_DRIFT_WARN_NS`] (beyond its
/// check's bracket) from CLOCK_MONOTONIC at its end.
fn clock_drift_warning(report: &mut Report) {
    let worst = report.clock_checks.iter().max_by_key(|c| {
        c.check
            .offset_ns
            .unsigned_abs()
            .saturating_sub(c.check.bracket_ns)
    });
    if let Some(c) = worst {
        let beyond = c
            .check
            .offset_ns
            .unsigned_abs()
            .saturating_sub(c.check.bracket_ns);
        if beyond > CLOCK_DRIFT_WARN_NS {
            report.warnings.push(format!(
                "the time base lay {} ns from CLOCK_MONOTONIC in loop {:?} (pid {}) at its end (over {} us): its lateness and ages are off by as much; time_base = \"monotonic\" in [run] reads clock_gettime instead",
                c.check.offset_ns, c.loop_name, c.pid, CLOCK_DRIFT_WARN_NS / 1000
            ));
        }
    }
}

/// The summaries (`<loop>.<pid>.json`) in `run_dir` of the loops of `resolved`, by loop.
fn read_summaries(
    run_dir: &Path,
    resolved: &Resolved,
) -> Result<BTreeMap<String, Instances>, ReportError> {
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

    Ok(per_loop)
}

/// The report's header: the run, the machine, the process events.
fn header(
    run_dir: &Path,
    resolved: &Resolved,
    events: &[ProcessEvent],
    interrupted: bool,
) -> Report {
    let machine: Option<crate::machine::Machine> =
        std::fs::read_to_string(run_dir.join(crate::machine::FILE))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    let machine_warnings = match (&machine, resolved.set.run.lockstep) {
        (Some(m), false) => m.core_warnings(&crate::machine::pinned_cores(resolved)),
        _ => vec![],
    };
    Report {
        machine,
        machine_warnings,
        name: resolved.set.run.name.clone(),
        run_id: crate::run_dir::run_id_of(run_dir),
        duration_s: resolved.set.run.duration_s,
        interrupted,
        lockstep: resolved.set.run.lockstep,
        process_events: events.to_vec(),
        ..Default::default()
    }
}

/// The files one loop's instances left, and what the run says about them.
struct LoopFiles<'a> {
    run_dir: &'a Path,
    lp: &'a LoopConfig,
    parts: &'a Instances,
    events: &'a [ProcessEvent],
    leftovers: &'a [Leftover],
}

impl LoopFiles<'_> {
    /// The loop's line of the report: every instance's counts summed, histograms merged;
    /// instances that died without their files are noted in `report`.
    fn loop_report(&self, base_ns: u64, report: &mut Report) -> Result<LoopReport, ReportError> {
        let (lp, parts) = (self.lp, self.parts);
        let (merged, recovered_logs) = self.merge_histograms()?;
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
            .map(|(s, _)| (s.first_release_ns as f64 - base_ns as f64) * 1e-9)
            .collect();
        lr.instance_starts_s.sort_by(f64::total_cmp);
        let active_s = sum_instances(&mut lr, parts);
        self.lost_instances(&mut lr, &recovered_logs, report);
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
        merge_inputs(&mut lr, parts, &merged);
        Ok(lr)
    }

    /// The histograms of every instance merged, with those a killed instance left in its
    /// interval log up to its last full second (releases recovered, by pid).
    fn merge_histograms(&self) -> Result<(Merged, BTreeMap<u32, u64>), ReportError> {
        let (lp, parts, events, run_dir) = (self.lp, self.parts, self.events, self.run_dir);
        let mut merged: Merged = BTreeMap::new();
        for (_, hlog) in parts {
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
        Ok((merged, recovered_logs))
    }

    /// Processes that died without their files: their counts from the last snapshot, and a
    /// note saying what was recovered and what is lost.
    fn lost_instances(
        &self,
        lr: &mut LoopReport,
        recovered_logs: &BTreeMap<u32, u64>,
        report: &mut Report,
    ) {
        let (lp, events, leftovers) = (self.lp, self.events, self.leftovers);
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
    }
}

/// Sums the instances' counts and counters into `lr`; returns their active time [s].
fn sum_instances(lr: &mut LoopReport, parts: &Instances) -> f64 {
    let mut active_s = 0.0;
    for (s, _) in parts {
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
    active_s
}

/// Inputs: counts summed over instances, age from the merged histogram; the law's
/// histograms from the merge.
fn merge_inputs(lr: &mut LoopReport, parts: &Instances, merged: &Merged) {
    for (s, _) in parts {
        for i in &s.inputs {
            match lr.inputs.iter_mut().find(|x| x.topic == i.topic) {
                Some(x) => add_input(x, i),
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
}

/// Adds instance input `i` into the loop's input `x`.
fn add_input(x: &mut InputSummary, i: &InputSummary) {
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
                if y.first_ns == 0 || (w.first_ns != 0 && w.first_ns < y.first_ns) {
                    y.first_ns = w.first_ns;
                }
            }
            None => x.fault_watches.push(w.clone()),
        }
    }
    x.last_seq = x.last_seq.max(i.last_seq);
}

/// The end of the report: failed processes, the faults, the schedulability analysis and
/// the verdict.
fn verdict(
    run_dir: &Path,
    resolved: &Resolved,
    events: &[ProcessEvent],
    ledgers: &BTreeMap<String, Vec<crate::fault::FaultRecord>>,
    report: &mut Report,
) {
    for e in events.iter().filter(|e| e.failure) {
        report.warnings.push(format!(
            "loop {:?} (pid {}) {} at t = {:.2} s",
            e.loop_name, e.pid, e.what, e.t_s
        ));
    }
    let faults = run_faults(run_dir, resolved);
    report.faults = fault_reports(resolved, &faults, ledgers, &report.loops, events);
    if !report.lockstep {
        let pick = crate::sched::Pick::P99;
        let (tasks, _) = crate::sched::tasks_from(resolved, &super::measured(&report.loops), pick);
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

/// The tools' own summaries a run directory holds (recording.json, mavlink.json and one per
/// further vehicle, zenoh.json), attached as the supervisor attaches them at the end: a
/// rebuilt report keeps its Recording, MAVLink and Zenoh sections. A summary that does not
/// parse is named in the warnings.
fn attach_tool_summaries(run_dir: &Path, resolved: &Resolved, r: &mut Report) {
    fn read<T: serde::de::DeserializeOwned>(
        run_dir: &Path,
        file: &str,
        r: &mut Report,
    ) -> Option<T> {
        let text = std::fs::read_to_string(run_dir.join(file)).ok()?;
        serde_json::from_str(&text)
            .map_err(|e| {
                r.warnings
                    .push(format!("{file}: not a summary this flightloop reads ({e})"))
            })
            .ok()
    }
    let mut tools = vec![];
    for (_, p) in crate::config::tool::processes_of(resolved) {
        if let Some(v) = read::<serde_json::Value>(run_dir, &p.summary_file, r) {
            tools.push((p, v));
        }
    }
    attach_bridges(r, run_dir, tools);
    if let Some(rec) = read(run_dir, crate::run_dir::RECORDING, r) {
        attach_recording(r, run_dir, rec);
    }
}

/// The bridges' summaries into the report: their sections, their files, their problems
/// as warnings.
pub fn attach_bridges(
    report: &mut Report,
    run_dir: &Path,
    tools: Vec<(ToolProcess, serde_json::Value)>,
) {
    for (p, summary) in tools {
        for w in crate::config::tool::problems_in(&summary) {
            report.warnings.push(format!("{}: {w}", p.label));
        }
        if run_dir.join(&p.summary_file).exists() {
            report.files.push(p.summary_file.clone());
        }
        let key = p.report_key.to_string();
        match p.part {
            None => _ = report.tools.insert(key, summary),
            Some(part) => {
                let parts = report.tools.entry(key).or_insert_with(|| json!({}));
                if let Some(m) = parts.as_object_mut() {
                    m.insert(part, summary);
                }
            }
        }
    }
}

/// The recording's summary into the report: its section, run.mcap, what it missed.
pub fn attach_recording(report: &mut Report, run_dir: &Path, rec: crate::report::Recording) {
    if rec.missed > 0 {
        report.warnings.push(format!(
            "run.mcap: the recorder missed {} published samples (see Recording)",
            rec.missed
        ));
    }
    for p in &rec.problems {
        report.warnings.push(format!("run.mcap: {p}"));
    }
    if run_dir.join(crate::run_dir::MCAP).exists() {
        report.files.push(crate::run_dir::MCAP.to_string());
    }
    report.recording = Some(rec);
}

/// Rebuilds the report of a run whose supervisor died before writing it, from the run
/// directory alone: the config it ran (`config.toml`), its time base (`epoch.json`) and the
/// summaries, histogram logs and ledgers the loops left. `kinds` are the registered kinds.
/// Returns the report and the config it was built against.
pub fn recover(
    run_dir: &Path,
    kinds: &[crate::config::KindInfo],
    cores: usize,
    outcomes: Option<super::Outcomes>,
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
    if let Some(measure) = outcomes {
        measure(run_dir, &resolved, &mut r);
    }
    attach_tool_summaries(run_dir, &resolved, &mut r);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn checked(offsets: &[(i64, u64)]) -> Report {
        let mut r = Report {
            clock_checks: offsets
                .iter()
                .enumerate()
                .map(|(k, &(offset_ns, bracket_ns))| super::super::ClockCheckOf {
                    loop_name: format!("l{k}"),
                    pid: k as u32,
                    check: crate::stats::ClockCheck {
                        offset_ns,
                        bracket_ns,
                        counter: true,
                    },
                })
                .collect(),
            ..Default::default()
        };
        clock_drift_warning(&mut r);
        r
    }

    #[test]
    fn a_process_more_than_2_us_off_beyond_its_bracket_is_a_warning_naming_it() {
        // Within 2 us, or beyond it only by the check's own bracket: no warning.
        assert!(checked(&[(36, 50), (-1_990, 50), (2_040, 50)])
            .warnings
            .is_empty());
        // 2.3 us off (the drift a 100 ms fit alone gave in a 60 s run): named, with the fix.
        let r = checked(&[(36, 50), (-2_295, 50), (2_100, 50)]);
        assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
        let w = &r.warnings[0];
        assert!(w.contains("-2295 ns") && w.contains("\"l1\""), "{w}");
        assert!(w.contains("time_base = \"monotonic\""), "{w}");
        // No checks (lockstep): nothing to say.
        assert!(checked(&[]).warnings.is_empty());
    }
}
