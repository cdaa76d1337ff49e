//! `bench scale`: how the cost grows with the loop set on this machine's cores.
//!
//! For n = 1, 2, 4, 8, 16, 32 loops: a 1 kHz synthetic producer on core 0 and n - 1
//! consumers of its topic at 1000 / 500 / 250 / 100 Hz in turn, alternating cores 1 and 0,
//! each doing `work_us` of busy work per release. Per n: wake-up lateness (p50 of the loops'
//! p50s, worst p99), deadline misses and skips, CPU per loop (mean execution time x achieved
//! rate) and the consumers' input age. Then the bus round trip with 1 .. 32 subscribers on
//! the ping topic (`ipc::measure`), as the ratio to one subscriber. Plots against n.

use anyhow::{Context, Result};
use flightloop_runtime::report::Report;
use serde::Serialize;
use std::path::Path;
use std::process::Command;

use crate::{machine, Machine};

const SIZES: [usize; 6] = [1, 2, 4, 8, 16, 32];
const RATES: [u32; 4] = [1000, 500, 250, 100];

#[derive(Debug, Clone, Serialize)]
struct Point {
    loops: usize,
    wakeup_p50_ns: u64,
    wakeup_p99_worst_ns: u64,
    misses: u64,
    skipped: u64,
    cpu_per_loop: f64,
    cpu_total: f64,
    input_age_p50_ns: u64,
    rt_warnings: usize,
}

#[derive(Debug, Clone, Serialize)]
struct SubPoint {
    subscribers: usize,
    p50_ns: u64,
    p99_ns: u64,
    ratio_p50: f64,
}

#[derive(Serialize)]
struct ScaleResult {
    bench: &'static str,
    machine: Machine,
    seconds: f64,
    work_us: u64,
    loops: Vec<Point>,
    subscribers: Vec<SubPoint>,
    /// Empty: the scale figures are a curve, not series for the regression gate.
    series: Vec<crate::Series>,
    goal: &'static str,
}

/// The synthetic loop set of `n` loops.
pub fn loop_set(n: usize, seconds: f64, work_us: u64) -> String {
    let mut s = format!(
        "[run]\nname = \"scale-{n}\"\nduration_s = {seconds}\nbase_rate_hz = 1000\ncpu_dma_latency = true\nstartup_ms = {}\n\n\
         [topic.\"synth/a\"]\nmax_subscribers = {}\n\n\
         [[loop]]\nname = \"producer\"\nkind = \"synthetic.producer\"\nrate_hz = 1000\ncore = 0\nparams = {{ work_us = {work_us} }}\n",
        // Every process needs its start-up before the shared epoch: 32 of them on 2 cores take
        // longer than the default 500 ms.
        500 + 100 * n,
        n.max(8)
    );
    for i in 1..n {
        s.push_str(&format!(
            "\n[[loop]]\nname = \"consumer{i}\"\nkind = \"synthetic.consumer\"\nrate_hz = {}\ncore = {}\ninputs = {{ in = \"synth/a\" }}\nparams = {{ work_us = {work_us} }}\n",
            RATES[i % RATES.len()],
            i % 2,
        ));
    }
    s
}

fn point(n: usize, rep: &Report) -> Point {
    let mut p50s: Vec<u64> = rep.loops.iter().map(|l| l.wakeup_lateness_ns.p50).collect();
    p50s.sort_unstable();
    let cpu: Vec<f64> = rep
        .loops
        .iter()
        .map(|l| l.execution_ns.mean * l.achieved_rate_hz / 1e9)
        .collect();
    let mut ages: Vec<u64> = rep
        .loops
        .iter()
        .flat_map(|l| l.inputs.iter().map(|i| i.age_ns.p50))
        .collect();
    ages.sort_unstable();
    Point {
        loops: n,
        wakeup_p50_ns: p50s.get(p50s.len() / 2).copied().unwrap_or(0),
        wakeup_p99_worst_ns: rep
            .loops
            .iter()
            .map(|l| l.wakeup_lateness_ns.p99)
            .max()
            .unwrap_or(0),
        misses: rep.loops.iter().map(|l| l.deadline_misses).sum(),
        skipped: rep.loops.iter().map(|l| l.skipped).sum(),
        cpu_per_loop: cpu.iter().sum::<f64>() / cpu.len().max(1) as f64,
        cpu_total: cpu.iter().sum(),
        input_age_p50_ns: ages.get(ages.len() / 2).copied().unwrap_or(0),
        rt_warnings: rep.warnings.len(),
    }
}

/// Runs the benchmark and writes `out` (and `<out>.png`).
pub fn run(seconds: f64, work_us: u64, out: &Path) -> Result<()> {
    let exe = std::env::current_exe()?;
    let work = std::env::temp_dir().join(format!("flightloop-bench-scale-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let mut loops = vec![];
    for n in SIZES {
        let cfg = work.join(format!("scale-{n}.toml"));
        std::fs::write(&cfg, loop_set(n, seconds, work_us))?;
        let o = Command::new(&exe)
            .arg("run")
            .arg(&cfg)
            .arg("--json")
            .arg("--runs-dir")
            .arg(work.join("runs"))
            .output()
            .context("cannot run flightloop")?;
        let rep: Report = serde_json::from_slice(&o.stdout).with_context(|| {
            format!(
                "{n} loops: no report: {}",
                String::from_utf8_lossy(&o.stderr)
            )
        })?;
        let p = point(n, &rep);
        eprintln!("bench scale: {n} loops: {p:?}");
        loops.push(p);
    }
    let mut subs = vec![];
    for k in SIZES {
        let id = format!("scale{}-{k}", std::process::id());
        let h = crate::ipc::measure("bus", 5_000, &id, k)?;
        let p50 = h.value_at_quantile(0.5);
        let base = subs.first().map_or(p50, |s: &SubPoint| s.p50_ns);
        subs.push(SubPoint {
            subscribers: k,
            p50_ns: p50,
            p99_ns: h.value_at_quantile(0.99),
            ratio_p50: p50 as f64 / base.max(1) as f64,
        });
    }
    let _ = std::fs::remove_dir_all(&work);
    let result = ScaleResult {
        bench: "scale",
        machine: machine(),
        seconds,
        work_us,
        loops,
        subscribers: subs,
        series: vec![],
        goal: "IPC p50 with 32 subscribers under 4x the one-subscriber figure",
    };
    print_scale(&result);
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    let png = out.with_extension("png");
    match plot(&result, &png) {
        Ok(()) => println!("wrote {} and {}", out.display(), png.display()),
        Err(e) => println!("wrote {} (no plot: {e})", out.display()),
    }
    Ok(())
}

/// The scaling tables: the loop sets' timing by size, and the round trip by subscribers.
fn print_scale(r: &ScaleResult) {
    let (seconds, work_us, loops, subs) = (r.seconds, r.work_us, &r.loops, &r.subscribers);
    println!(
        "Scaling on {} cores, {seconds} s per set, {work_us} us of work per release",
        crate::machine().cpus
    );
    println!("| loops | wake-up p50 us (median loop) | worst loop p99 us | misses | skipped | CPU per loop % | CPU total % | input age p50 us |");
    println!("|---|---|---|---|---|---|---|---|");
    for p in loops {
        println!(
            "| {} | {:.1} | {:.1} | {} | {} | {:.2} | {:.1} | {:.1} |",
            p.loops,
            p.wakeup_p50_ns as f64 / 1e3,
            p.wakeup_p99_worst_ns as f64 / 1e3,
            p.misses,
            p.skipped,
            p.cpu_per_loop * 100.0,
            p.cpu_total * 100.0,
            p.input_age_p50_ns as f64 / 1e3
        );
    }
    println!(
        "\n| subscribers on the ping topic | round trip p50 us | p99 us | p50 / 1 subscriber |"
    );
    println!("|---|---|---|---|");
    for s in subs {
        println!(
            "| {} | {:.2} | {:.2} | {:.2} |",
            s.subscribers,
            s.p50_ns as f64 / 1e3,
            s.p99_ns as f64 / 1e3,
            s.ratio_p50
        );
    }
}

fn plot(r: &ScaleResult, path: &Path) -> Result<(), String> {
    use flightloop_plot::{panel, png, register_font, C3, FLOWN, SP};
    register_font()?;
    let root = png(path, 1200, 900);
    let areas = root.split_evenly((2, 2));
    let n = |f: &dyn Fn(&Point) -> f64| -> Vec<(f64, f64)> {
        r.loops.iter().map(|p| (p.loops as f64, f(p))).collect()
    };
    panel(
        &areas[0],
        "Wake-up lateness",
        "loops",
        "us",
        &[
            (
                "median loop p50",
                n(&|p| p.wakeup_p50_ns as f64 / 1e3),
                FLOWN,
            ),
            (
                "worst loop p99",
                n(&|p| p.wakeup_p99_worst_ns as f64 / 1e3),
                SP,
            ),
        ],
        false,
    )?;
    panel(
        &areas[1],
        "Deadline misses and skips",
        "loops",
        "count",
        &[
            ("misses", n(&|p| p.misses as f64), SP),
            ("skipped", n(&|p| p.skipped as f64), C3),
        ],
        false,
    )?;
    panel(
        &areas[2],
        "CPU",
        "loops",
        "% of a core",
        &[
            ("per loop", n(&|p| p.cpu_per_loop * 100.0), FLOWN),
            ("all loops", n(&|p| p.cpu_total * 100.0), SP),
        ],
        false,
    )?;
    let subs: Vec<(f64, f64)> = r
        .subscribers
        .iter()
        .map(|s| (s.subscribers as f64, s.p50_ns as f64 / 1e3))
        .collect();
    panel(
        &areas[3],
        "Bus round trip vs subscribers on the topic",
        "subscribers",
        "p50 us",
        &[("p50", subs, FLOWN)],
        false,
    )?;
    root.present().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_sets_are_valid_loop_sets_of_n_loops() {
        for n in SIZES {
            let set: flightloop_runtime::config::LoopSet =
                toml::from_str(&loop_set(n, 2.0, 10)).unwrap();
            assert_eq!(set.loops.len(), n);
            let kinds: Vec<_> = flightloop_runtime::synthetic::kinds()
                .into_iter()
                .map(|(k, _)| k)
                .collect();
            let r = flightloop_runtime::config::validate(set.clone(), &kinds, 2, None)
                .unwrap_or_else(|e| panic!("{n} loops: {e}"));
            assert_eq!(r.topics["synth/a"].subscribers.len(), n - 1);
            // Both cores used from two loops on; rates divide the base rate.
            if n >= 2 {
                assert!(set.loops.iter().any(|l| l.core == Some(1)));
            }
            assert!(set.loops.iter().all(|l| 1000 % l.rate_hz == 0));
        }
    }
}
