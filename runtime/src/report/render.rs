//! The report as text: the per-loop table for the terminal and `report.md`.

use std::fmt::Write as _;

use super::{FaultDetection, LoopReport, Report};
use crate::rt::RtGrant;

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
    verdict_section(&mut s, r);
    s.push_str(&render_table(r));
    inputs_section(&mut s, r);
    metrics_sections(&mut s, r);
    restarts_section(&mut s, r);
    faults_section(&mut s, r);
    recording_section(&mut s, r);
    tools_section(&mut s, r);
    params_section(&mut s, r);
    closing_sections(&mut s, r);
    s
}

/// Live parameter changes, applied and refused.
fn params_section(s: &mut String, r: &Report) {
    if r.param_changes.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Parameter changes\n\n| t [s] | loop | parameter | before | asked | result | by |\n|---:|---|---|---:|---:|---|---|"
    );
    for p in &r.param_changes {
        let c = &p.change;
        let _ = writeln!(
            s,
            "| {:.3} | {} | {} | {} | {} | {} | {} |",
            c.t_s, p.loop_name, c.name, c.old, c.new, c.result, c.who
        );
    }
}

/// The tools' tables' sections (the MAVLink bridges', the Zenoh bridge's), each as its tool
/// renders it.
fn tools_section(s: &mut String, r: &Report) {
    for (key, v) in &r.tools {
        s.push_str(&crate::config::tool::render(key, v));
    }
}

/// What reached run.mcap, per topic, and what the recorder missed.
fn recording_section(s: &mut String, r: &Report) {
    let Some(rec) = &r.recording else {
        return;
    };
    let _ = writeln!(
        s,
        "\n## Recording\n\n{}: {:.1} MB, {} messages, {:.2} s of the recorder's CPU time; {}.\n",
        rec.file,
        rec.bytes as f64 / 1e6,
        rec.messages,
        rec.cpu_s,
        match rec.missed {
            0 => "the recorder received every sample published".to_string(),
            n => format!("the recorder MISSED {n} published samples (its buffer overflowed or it joined late)"),
        }
    );
    let _ = writeln!(
        s,
        "| topic | type | every | received | written | taken by faults | missed by the recorder |\n|---|---|---:|---:|---:|---:|---:|"
    );
    for t in &rec.topics {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            t.topic, t.msg, t.every, t.received, t.written, t.faulted, t.missed
        );
    }
    for p in &rec.problems {
        let _ = writeln!(s, "\n- recording problem: {p}");
    }
}

/// The title, the verdict and the loops that missed deadlines or skipped releases.
fn verdict_section(s: &mut String, r: &Report) {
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
}

/// Every input of every loop: what it received, what it detected, the ages.
fn inputs_section(s: &mut String, r: &Report) {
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
}

/// The loops' own histograms, tracking errors, saturation and failsafe counts.
fn metrics_sections(s: &mut String, r: &Report) {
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
}

/// Restarted loops with their instances' first releases, and the process events.
fn restarts_section(s: &mut String, r: &Report) {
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
}

/// The faults: injected, detected by what and how soon, the verdict and outcome.
fn faults_section(s: &mut String, r: &Report) {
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
}

/// Schedulability, files, design checks, notes, the machine, warnings.
fn closing_sections(s: &mut String, r: &Report) {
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
        if let Some(c) = r
            .clock_checks
            .iter()
            .max_by_key(|c| c.check.offset_ns.unsigned_abs())
        {
            let _ = writeln!(
                s,
                "- at their ends, the {} loop processes' clocks lay within {} ns of CLOCK_MONOTONIC (largest: {}, its reads {} ns apart)",
                r.clock_checks.len(),
                c.check.offset_ns.unsigned_abs(),
                c.loop_name,
                c.check.bracket_ns
            );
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
}
