//! `bench lockstep`: how fast simulated time runs, against the number of loops, by each of
//! the two executors: `run --lockstep` (a process per loop, the tick protocol between them)
//! and `sim` (every loop in one thread, node::executor).
//!
//! For n = 1, 2, 4, 8 loops (the `bench scale` synthetic set: a 1 kHz producer, consumers at
//! 1000 / 500 / 250 / 100 Hz in turn, no busy work) and for the two reference missions (60 s
//! and 180 s of simulated time), each
//! run in lockstep `repeats` times, interleaved (n = 1, 2, 4, 8, quadrotor, fixed-wing, then
//! again): ticks of simulated time per second of the lockstep phase (the master's releases
//! over its active time), the real-time factor of that phase, and the wall time of the whole
//! `flightloop run` (start-up, report and plots included) with its real-time factor. Medians
//! over the repeats.

use anyhow::{Context, Result};
use flightloop_runtime::report::Report;
use serde::Serialize;
use std::path::Path;
use std::process::Command;

use crate::{machine, Machine};

const SIZES: [usize; 4] = [1, 2, 4, 8];

#[derive(Debug, Clone, Serialize)]
struct Point {
    set: String,
    loops: usize,
    /// "processes" (`run --lockstep`, a process per loop) or "sim" (one thread).
    executor: &'static str,
    /// Ticks of simulated time per wall second of the lockstep phase (median).
    ticks_per_s: f64,
    /// Simulated seconds per wall second of the lockstep phase (median).
    realtime_factor: f64,
    /// Wall time of the whole run [s] (median).
    wall_s: f64,
    /// Simulated seconds per wall second of the whole `flightloop run` (median).
    wall_realtime_factor: f64,
    /// Every repeat's (ticks per second, wall s).
    repeats: Vec<(f64, f64)>,
}

#[derive(Serialize)]
struct LockstepResult {
    bench: &'static str,
    machine: Machine,
    seconds: f64,
    points: Vec<Point>,
    goal: &'static str,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// The two executors of a lockstep set: the command and its first arguments.
const EXECUTORS: [(&str, &[&str]); 2] = [("processes", &["run", "--lockstep"]), ("sim", &["sim"])];

/// One lockstep run of `cfg` by `executor` (its command): (ticks per second of the phase,
/// simulated s per wall s of the phase, wall s, simulated s).
fn one(exe: &Path, executor: &[&str], cfg: &Path, runs: &Path) -> Result<(f64, f64, f64, f64)> {
    let t0 = std::time::Instant::now();
    let o = Command::new(exe)
        .arg(executor[0])
        .arg(cfg)
        .args(&executor[1..])
        .arg("--json")
        .arg("--runs-dir")
        .arg(runs)
        .output()
        .context("cannot run flightloop")?;
    let wall = t0.elapsed().as_secs_f64();
    let rep: Report = serde_json::from_slice(&o.stdout).with_context(|| {
        format!(
            "{}: no report: {}",
            cfg.display(),
            String::from_utf8_lossy(&o.stderr)
        )
    })?;
    // The master runs at the base rate: its releases are the ticks.
    let master = rep
        .loops
        .iter()
        .max_by(|a, b| a.rate_hz.total_cmp(&b.rate_hz))
        .context("no loop in the report")?;
    let phase_s = if master.achieved_rate_hz > 0.0 {
        master.releases as f64 / master.achieved_rate_hz
    } else {
        f64::INFINITY
    };
    let ticks = master.releases as f64 / phase_s;
    Ok((ticks, rep.duration_s / phase_s, wall, rep.duration_s))
}

/// The points as a markdown table.
fn print_table(points: &[Point], repeats: usize, seconds: f64) {
    println!(
        "Lockstep speed on {} cores, {repeats} interleaved repeats (synthetic sets {seconds} s of simulated time)",
        machine().cpus
    );
    println!(
        "| set | loops | executor | ticks / s (lockstep phase) | x real time (phase) | wall s (whole run) | x real time (whole run) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for p in points {
        println!(
            "| {} | {} | {} | {:.0} | {:.1} | {:.2} | {:.1} |",
            p.set,
            p.loops,
            p.executor,
            p.ticks_per_s,
            p.realtime_factor,
            p.wall_s,
            p.wall_realtime_factor
        );
    }
}

/// Runs the benchmark and writes `out`.
pub fn run(seconds: f64, repeats: usize, out: &Path) -> Result<()> {
    let exe = std::env::current_exe()?;
    let work =
        std::env::temp_dir().join(format!("flightloop-bench-lockstep-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    // The shipped configs, from the workspace root (this crate is its bench/).
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut sets: Vec<(String, usize, std::path::PathBuf)> = vec![];
    for n in SIZES {
        let cfg = work.join(format!("synthetic-{n}.toml"));
        std::fs::write(&cfg, crate::scale::loop_set(n, seconds, 0))?;
        sets.push((format!("synthetic x {n}"), n, cfg));
    }
    for (name, n) in [("quadrotor", 5), ("fixedwing", 5)] {
        sets.push((
            format!("{name}.toml"),
            n,
            root.join("configs").join(format!("{name}.toml")),
        ));
    }
    // Each set by each executor, interleaved.
    let cases: Vec<(usize, usize)> = (0..sets.len())
        .flat_map(|i| (0..EXECUTORS.len()).map(move |e| (i, e)))
        .collect();
    let mut got: Vec<Vec<(f64, f64, f64, f64)>> = vec![vec![]; cases.len()];
    for r in 0..repeats {
        for (c, &(i, e)) in cases.iter().enumerate() {
            let (name, _, cfg) = &sets[i];
            let x = one(&exe, EXECUTORS[e].1, cfg, &work.join("runs"))?;
            eprintln!(
                "bench lockstep: repeat {}: {name} ({}): {:.0} ticks/s, wall {:.2} s",
                r + 1,
                EXECUTORS[e].0,
                x.0,
                x.2
            );
            got[c].push(x);
        }
        let _ = std::fs::remove_dir_all(work.join("runs"));
    }
    let _ = std::fs::remove_dir_all(&work);
    let points: Vec<Point> = cases
        .iter()
        .zip(&got)
        .map(|(&(i, e), g)| (&sets[i], EXECUTORS[e].0, g))
        .map(|((name, n, _), executor, g)| Point {
            set: name.clone(),
            loops: *n,
            executor,
            ticks_per_s: median(g.iter().map(|x| x.0).collect()),
            realtime_factor: median(g.iter().map(|x| x.1).collect()),
            wall_s: median(g.iter().map(|x| x.2).collect()),
            wall_realtime_factor: median(g.iter().map(|x| x.3 / x.2).collect()),
            repeats: g.iter().map(|x| (x.0, x.2)).collect(),
        })
        .collect();
    print_table(&points, repeats, seconds);
    let result = LockstepResult {
        bench: "lockstep",
        machine: machine(),
        seconds,
        points,
        goal: "the 60 s default mission: run --lockstep >= 50x real time (whole command); sim <= 0.12 s of compute (500x)",
    };
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    println!("wrote {}", out.display());
    Ok(())
}
