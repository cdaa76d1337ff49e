//! Schedulability of a loop set: per-core utilisation and fixed-priority response-time
//! analysis from measured execution times.
//!
//! Each pinned loop is a periodic task (period T = 1 / rate, deadline D, SCHED_FIFO
//! priority P) with an execution time C and a release jitter J taken at a chosen percentile
//! of the histograms a run measured (`execution` and `wakeup_lateness`). On one core, the
//! worst-case response time of loop i is the fixed point of the classic recurrence with
//! jitter (Audsley et al., Tindell):
//!
//!   w = C_i + sum_{j in hp(i)} ceil((w + J_j) / T_j) C_j,    R_i = J_i + w
//!
//! where hp(i) are the other loops on the core with priority >= P_i (equal priorities are
//! FIFO among themselves, so they interfere: counted, conservatively). A loop meets its
//! deadline when R_i <= D_i. A percentile below the maximum makes this a statistical check,
//! not a proof: the report says which percentile was used.
//!
//! `suggest` searches assignments of loops to cores (exhaustively for small sets, otherwise
//! first-fit by decreasing utilisation) for one where every loop meets its deadline, keeping
//! the configured priorities.

use serde::{Deserialize, Serialize};

use crate::stats::Percentiles;

/// One loop as the analysis sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Task {
    pub name: String,
    pub core: Option<usize>,
    pub priority: i32,
    pub period_ns: u64,
    pub deadline_ns: u64,
    /// Execution time at the chosen percentile [ns].
    pub exec_ns: u64,
    /// Release jitter (wake-up lateness) at the chosen percentile [ns].
    pub jitter_ns: u64,
}

/// The verdict for one loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    pub name: String,
    pub core: Option<usize>,
    /// Worst-case response time, None when the recurrence diverges past the deadline.
    pub response_ns: Option<u64>,
    pub deadline_ns: u64,
    pub meets: bool,
    /// Deadline minus response [ns] (negative: missed by that much).
    pub margin_ns: i64,
}

/// Utilisation of one core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoreLoad {
    pub core: usize,
    pub utilisation: f64,
    pub loops: Vec<String>,
}

/// The whole analysis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Analysis {
    pub percentile: f64,
    pub cores: Vec<CoreLoad>,
    pub tasks: Vec<TaskResult>,
    /// Loops without a core are not analysed (the kernel may run them anywhere).
    pub unpinned: Vec<String>,
    pub schedulable: bool,
}

/// Response time of `t` among the tasks of its core (`others` excludes `t`), or None when it
/// exceeds the deadline plus one period (the recurrence is stopped there).
pub fn response_time(t: &Task, others: &[&Task]) -> Option<u64> {
    let hp: Vec<&&Task> = others.iter().filter(|o| o.priority >= t.priority).collect();
    let limit = t.deadline_ns.max(t.period_ns) * 2;
    let mut w = t.exec_ns;
    loop {
        let next = t.exec_ns
            + hp.iter()
                .map(|o| (w + o.jitter_ns).div_ceil(o.period_ns.max(1)) * o.exec_ns)
                .sum::<u64>();
        if next == w {
            return Some(t.jitter_ns + w);
        }
        if next > limit {
            return None;
        }
        w = next;
    }
}

/// Analyses `tasks` on their configured cores.
pub fn analyse(tasks: &[Task], percentile: f64) -> Analysis {
    let mut cores: Vec<CoreLoad> = vec![];
    let mut results = vec![];
    let mut unpinned = vec![];
    for t in tasks {
        let Some(c) = t.core else {
            unpinned.push(t.name.clone());
            continue;
        };
        let others: Vec<&Task> = tasks
            .iter()
            .filter(|o| o.core == Some(c) && o.name != t.name)
            .collect();
        let r = response_time(t, &others);
        let meets = r.is_some_and(|r| r <= t.deadline_ns);
        results.push(TaskResult {
            name: t.name.clone(),
            core: t.core,
            response_ns: r,
            deadline_ns: t.deadline_ns,
            meets,
            margin_ns: r.map_or(i64::MIN, |r| t.deadline_ns as i64 - r as i64),
        });
        let u = t.exec_ns as f64 / t.period_ns.max(1) as f64;
        match cores.iter_mut().find(|l| l.core == c) {
            Some(l) => {
                l.utilisation += u;
                l.loops.push(t.name.clone());
            }
            None => cores.push(CoreLoad {
                core: c,
                utilisation: u,
                loops: vec![t.name.clone()],
            }),
        }
    }
    cores.sort_by_key(|c| c.core);
    // Over 100 % of a core, later jobs fall ever further behind whatever the first did.
    let schedulable = results.iter().all(|r| r.meets) && cores.iter().all(|c| c.utilisation <= 1.0);
    Analysis {
        percentile,
        cores,
        tasks: results,
        unpinned,
        schedulable,
    }
}

/// An assignment of every task to one of `n_cores` cores under which all meet their
/// deadlines, or None. Exhaustive up to 65 536 assignments, first-fit decreasing beyond.
pub fn suggest(tasks: &[Task], n_cores: usize) -> Option<Vec<(String, usize)>> {
    let n = tasks.len();
    let n_cores = n_cores.max(1);
    let ok = |assign: &[usize]| {
        let placed: Vec<Task> = tasks
            .iter()
            .zip(assign)
            .map(|(t, &c)| Task {
                core: Some(c),
                ..t.clone()
            })
            .collect();
        analyse(&placed, 0.0).schedulable
    };
    let total = (n_cores as f64).powi(n as i32);
    if total <= 65_536.0 {
        let mut best: Option<(f64, Vec<usize>)> = None;
        let mut assign = vec![0usize; n];
        for code in 0..total as u64 {
            let mut x = code;
            for a in assign.iter_mut() {
                *a = (x % n_cores as u64) as usize;
                x /= n_cores as u64;
            }
            if ok(&assign) {
                // Prefer the assignment with the least loaded busiest core.
                let mut load = vec![0.0; n_cores];
                for (t, &c) in tasks.iter().zip(&assign) {
                    load[c] += t.exec_ns as f64 / t.period_ns.max(1) as f64;
                }
                let worst = load.iter().cloned().fold(0.0, f64::max);
                if best.as_ref().is_none_or(|(b, _)| worst < *b) {
                    best = Some((worst, assign.clone()));
                }
            }
        }
        return best.map(|(_, a)| {
            tasks
                .iter()
                .zip(a)
                .map(|(t, c)| (t.name.clone(), c))
                .collect()
        });
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| {
        let u = |t: &Task| t.exec_ns as f64 / t.period_ns.max(1) as f64;
        u(&tasks[b]).total_cmp(&u(&tasks[a]))
    });
    let mut assign = vec![usize::MAX; n];
    for &i in &order {
        let placed = (0..n_cores).find(|&c| {
            assign[i] = c;
            let sub: Vec<Task> = tasks
                .iter()
                .zip(&assign)
                .filter(|(_, &a)| a != usize::MAX)
                .map(|(t, &a)| Task {
                    core: Some(a),
                    ..t.clone()
                })
                .collect();
            analyse(&sub, 0.0).schedulable
        });
        placed?;
    }
    Some(
        tasks
            .iter()
            .zip(assign)
            .map(|(t, c)| (t.name.clone(), c))
            .collect(),
    )
}

/// The analysis as a markdown table.
pub fn render(a: &Analysis) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Schedulability (execution times and release jitter at p{}):\n",
        a.percentile
    );
    let _ = writeln!(s, "| core | utilisation | loops |");
    let _ = writeln!(s, "|---|---|---|");
    for c in &a.cores {
        let _ = writeln!(
            s,
            "| {} | {:.1} % | {} |",
            c.core,
            c.utilisation * 100.0,
            c.loops.join(", ")
        );
    }
    let _ = writeln!(
        s,
        "\n| loop | core | worst-case response us | deadline us | margin us | meets |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for t in &a.tasks {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.1} | {} | {} |",
            t.name,
            t.core.map_or("-".into(), |c| c.to_string()),
            t.response_ns
                .map_or("diverges".into(), |r| format!("{:.1}", r as f64 / 1e3)),
            t.deadline_ns as f64 / 1e3,
            if t.margin_ns == i64::MIN {
                "-".into()
            } else {
                format!("{:.1}", t.margin_ns as f64 / 1e3)
            },
            if t.meets { "yes" } else { "**no**" }
        );
    }
    if !a.unpinned.is_empty() {
        let _ = writeln!(
            s,
            "\nNot analysed (no core: the kernel may run them anywhere): {}",
            a.unpinned.join(", ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn task(name: &str, core: usize, prio: i32, period_us: u64, exec_us: u64) -> Task {
        Task {
            name: name.into(),
            core: Some(core),
            priority: prio,
            period_ns: period_us * 1000,
            deadline_ns: period_us * 1000,
            exec_ns: exec_us * 1000,
            jitter_ns: 0,
        }
    }

    #[test]
    fn the_textbook_set_has_the_textbook_response_times() {
        // Burns & Wellings' example: (T, C) = (7, 3), (12, 3), (20, 5) rate-monotonic.
        // R1 = 3, R2 = 6, R3 = 20 (3 + 3 + 5 -> 11 -> 14 -> 17 -> 20 fixed point).
        let set = [
            task("a", 0, 90, 7, 3),
            task("b", 0, 85, 12, 3),
            task("c", 0, 80, 20, 5),
        ];
        let a = analyse(&set, 100.0);
        let r: Vec<u64> = a
            .tasks
            .iter()
            .map(|t| t.response_ns.unwrap() / 1000)
            .collect();
        assert_eq!(r, vec![3, 6, 20]);
        assert!(a.schedulable, "R3 = D3 exactly still meets");
        assert!((a.cores[0].utilisation - (3.0 / 7.0 + 3.0 / 12.0 + 5.0 / 20.0)).abs() < 1e-12);
    }

    #[test]
    fn an_overloaded_core_is_refused_and_a_split_is_suggested() {
        // 1 kHz with 600 us and 500 Hz with 900 us on one core: U = 0.6 + 0.45 > 1.
        let set = [
            task("fast", 1, 90, 1000, 600),
            task("slow", 1, 85, 2000, 900),
        ];
        let a = analyse(&set, 99.0);
        assert!(!a.schedulable);
        assert!(a.tasks[0].meets, "the higher priority one is unaffected");
        // The first job's response 900 + 3 x 600 = 2700 us is past its 2 ms deadline.
        assert_eq!(a.tasks[1].response_ns, Some(2_700_000));
        assert!(!a.tasks[1].meets && a.tasks[1].margin_ns == -700_000);
        // On two cores each alone fits.
        let s = suggest(&set, 2).unwrap();
        assert_ne!(s[0].1, s[1].1, "{s:?}");
        assert!(suggest(&set, 1).is_none());
    }

    #[test]
    fn jitter_adds_to_the_response_and_to_the_interference() {
        // b (T 10, C 2) behind a (T 4, C 1, J 3): w = 2 + ceil((w + 3) / 4) * 1 -> 4;
        // R_b = J_b + w = 1 + 4.
        let mut a = task("a", 0, 90, 4, 1);
        a.jitter_ns = 3000;
        let mut b = task("b", 0, 80, 10, 2);
        b.jitter_ns = 1000;
        assert_eq!(response_time(&b, &[&a]), Some(5000));
        assert_eq!(response_time(&a, &[&b]), Some(4000), "J_a + C_a");
    }

    #[test]
    fn measured_histograms_of_a_loop_set_give_its_verdict() {
        use crate::config::{self, KindInfo};
        use crate::report::{LoopReport, Report};
        use crate::stats::new_histogram;
        let kinds = vec![KindInfo {
            params: &[],
            name: "work",
            description: "",
            inputs: vec![],
            outputs: vec![],
        }];
        let text = "[run]\nname = \"t\"\nduration_s = 1.0\nbase_rate_hz = 1000\n\
            [[loop]]\nname = \"fast\"\nkind = \"work\"\nrate_hz = 1000\ncore = 1\n\
            [[loop]]\nname = \"slow\"\nkind = \"work\"\nrate_hz = 250\ncore = 1\n";
        let set: config::LoopSet = toml::from_str(text).unwrap();
        let r = config::validate(set, &kinds, 2, None).unwrap();
        // Execution-time histograms by hand: 1000 releases of each loop, 99 % of them at
        // the typical cost and 1 % at twice it; wake-up lateness 10 us throughout.
        let measured = |fast_us: u64, slow_us: u64| {
            let lr = |name: &str, c_us: u64| {
                let mut e = new_histogram();
                let mut w = new_histogram();
                for i in 0..1000 {
                    e.record(if i < 990 {
                        c_us * 1000
                    } else {
                        2 * c_us * 1000
                    })
                    .unwrap();
                    w.record(10_000).unwrap();
                }
                LoopReport {
                    name: name.into(),
                    kind: "work".into(),
                    execution_ns: Percentiles::of(&e),
                    wakeup_lateness_ns: Percentiles::of(&w),
                    ..Default::default()
                }
            };
            Report {
                loops: vec![lr("fast", fast_us), lr("slow", slow_us)],
                ..Default::default()
            }
        };
        // fast 200 us / 1 ms and slow 1 ms / 4 ms: at p99 (the typical values)
        // w = 1000 + ceil((w + 10) / 1000) * 200: 1000 -> 1400 -> 1400 (the jitter of fast
        // lets two of its releases fall in the window), R_slow = 10 + 1400 = 1410 us < 4 ms.
        let (tasks, missing) = tasks_from(
            &r,
            &crate::report::measured(&measured(200, 1000).loops),
            Pick::P99,
        );
        assert!(missing.is_empty());
        let a = analyse(&tasks, 99.0);
        assert!(a.schedulable, "{}", render(&a));
        let slow = a.tasks.iter().find(|t| t.name == "slow").unwrap();
        // The p99 of an HdrHistogram is within its 3 significant digits of the value.
        let r_us = slow.response_ns.unwrap() as f64 / 1000.0;
        assert!((r_us - 1410.0).abs() < 5.0, "{r_us}");
        // fast 600 us and slow 2 ms: U = 0.6 + 0.5 > 1 on core 1: refused.
        let (tasks, _) = tasks_from(
            &r,
            &crate::report::measured(&measured(600, 2000).loops),
            Pick::P99,
        );
        let a = analyse(&tasks, 99.0);
        assert!(!a.schedulable);
        assert!(a.cores[0].utilisation > 1.0);
        // ... and at max (twice the typical cost) even the first set is refused.
        let (tasks, _) = tasks_from(
            &r,
            &crate::report::measured(&measured(400, 2000).loops),
            Pick::Max,
        );
        assert!(!analyse(&tasks, 100.0).schedulable);
    }

    #[test]
    fn unpinned_loops_are_listed_not_analysed() {
        let mut t = task("free", 0, 50, 1000, 10);
        t.core = None;
        let a = analyse(&[t], 99.0);
        assert_eq!(a.unpinned, vec!["free".to_string()]);
        assert!(a.tasks.is_empty() && a.schedulable);
    }
}

/// Which measured value stands for a loop's execution time and jitter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pick {
    P99,
    P999,
    Max,
}

impl Pick {
    pub fn parse(s: &str) -> Result<Pick, String> {
        match s {
            "p99" | "99" => Ok(Pick::P99),
            "p99.9" | "99.9" => Ok(Pick::P999),
            "max" | "100" => Ok(Pick::Max),
            _ => Err(format!("--percentile {s:?}: use p99, p99.9 or max")),
        }
    }

    pub fn percentile(self) -> f64 {
        match self {
            Pick::P99 => 99.0,
            Pick::P999 => 99.9,
            Pick::Max => 100.0,
        }
    }

    fn of(self, p: &crate::stats::Percentiles) -> u64 {
        match self {
            Pick::P99 => p.p99,
            Pick::P999 => p.p999,
            Pick::Max => p.max,
        }
    }
}

/// What a measured run says of one loop: its execution time and its release jitter (the
/// lateness its executed releases saw: the corrected histogram also holds the lateness the
/// loop's own overruns caused, which is not jitter).
#[derive(Debug, Clone, Copy)]
pub struct Measured<'a> {
    pub name: &'a str,
    pub kind: &'a str,
    pub execution_ns: &'a Percentiles,
    pub jitter_ns: &'a Percentiles,
}

/// The loops of `resolved` as tasks, their execution times and jitter from a measured run
/// (matched by loop name, else by kind). Returns the tasks and the loops no measurement was
/// found for.
pub fn tasks_from(
    resolved: &crate::config::Resolved,
    measured: &[Measured],
    pick: Pick,
) -> (Vec<Task>, Vec<String>) {
    let mut tasks = vec![];
    let mut missing = vec![];
    for lp in &resolved.set.loops {
        let m = measured
            .iter()
            .find(|l| l.name == lp.name && l.execution_ns.count > 0)
            .or_else(|| {
                measured
                    .iter()
                    .find(|l| l.kind == lp.kind && l.execution_ns.count > 0)
            });
        let Some(m) = m else {
            missing.push(lp.name.clone());
            continue;
        };
        tasks.push(Task {
            name: lp.name.clone(),
            core: lp.core,
            priority: resolved.priority_of(lp).unwrap_or(0),
            period_ns: lp.period_ns(),
            deadline_ns: lp.deadline_ns(),
            exec_ns: pick.of(m.execution_ns),
            jitter_ns: pick.of(m.jitter_ns),
        });
    }
    (tasks, missing)
}
