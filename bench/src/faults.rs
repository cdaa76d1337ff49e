//! `bench faults`: what the fault machinery costs and how fast it reacts, in real time.
//!
//! - detection latency per fault kind: `configs/faults/chaos.toml` on the default mission,
//!   in real time, `repeats` times; per fault, the first detection by any reader minus the
//!   first injection (p50 and max over the repeats);
//! - restart time after SIGKILL: the attitude loop killed 20 times, 1.5 s apart; per kill,
//!   kill to the new process spawned and kill to its first release (p50 and max);
//! - per-sample check cost on the state sample: CRC-32 and the finiteness check (ns, mean of
//!   a million calls; criterion has the same in `cargo bench -p flightloop-bench`).

use anyhow::{Context, Result};
use flightloop_runtime::msg::{checksum_of, Message, VehicleState};
use flightloop_runtime::report::Report;
use serde::Serialize;
use std::path::Path;
use std::process::Command;

use crate::{machine, Machine};

#[derive(Debug, Clone, Serialize)]
struct Detect {
    fault: String,
    kind: String,
    detector: String,
    /// Time to first detection of each repeat [ms].
    ms: Vec<f64>,
    p50_ms: f64,
    max_ms: f64,
}

#[derive(Serialize)]
struct FaultsResult {
    bench: &'static str,
    machine: Machine,
    repeats: usize,
    detection: Vec<Detect>,
    kills: usize,
    spawn_ms: Vec<f64>,
    first_release_ms: Vec<f64>,
    spawn_p50_ms: f64,
    spawn_max_ms: f64,
    first_release_p50_ms: f64,
    first_release_max_ms: f64,
    checksum_ns: f64,
    finite_check_ns: f64,
    series: Vec<crate::Series>,
    goal: &'static str,
}

fn p50_max(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (s[s.len() / 2], s[s.len() - 1])
}

fn run_json(exe: &Path, args: &[&str]) -> Result<Report> {
    let o = Command::new(exe)
        .args(args)
        .output()
        .context("cannot run flightloop")?;
    serde_json::from_slice(&o.stdout)
        .with_context(|| format!("no report: {}", String::from_utf8_lossy(&o.stderr)))
}

/// Runs the benchmark and writes `out`.
pub fn run(repeats: usize, kills: usize, out: &Path) -> Result<()> {
    let exe = std::env::current_exe()?;
    let work = std::env::temp_dir().join(format!("flightloop-bench-faults-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let runs = work.join("runs");
    let runs_s = runs.to_str().context("path")?.to_string();

    // Detection latency.
    let mut detection: Vec<Detect> = vec![];
    for r in 0..repeats {
        let rep = run_json(
            &exe,
            &[
                "run",
                "--faults",
                "configs/faults/chaos.toml",
                "--duration",
                "13",
                "--runs-dir",
                &runs_s,
                "--json",
            ],
        )?;
        for f in &rep.faults {
            let first = f
                .detections
                .iter()
                .filter_map(|d| d.time_to_detect_ms)
                .fold(f64::INFINITY, f64::min);
            let Some(d) = f.detections.first() else {
                continue;
            };
            if !first.is_finite() {
                continue;
            }
            match detection.iter_mut().find(|x| x.fault == f.name) {
                Some(x) => x.ms.push(first),
                None => detection.push(Detect {
                    fault: f.name.clone(),
                    kind: f.kind.clone(),
                    detector: d.detector.clone(),
                    ms: vec![first],
                    p50_ms: 0.0,
                    max_ms: 0.0,
                }),
            }
        }
        eprintln!("bench faults: detection repeat {} done", r + 1);
    }
    for d in &mut detection {
        (d.p50_ms, d.max_ms) = p50_max(&d.ms);
    }

    // Restart time: the default set with room for `kills` restarts.
    let mut set: toml::Value = toml::from_str(
        &std::fs::read_to_string("configs/quadrotor.toml")
            .context("configs/quadrotor.toml: run from the repository root")?,
    )?;
    for l in set["loop"].as_array_mut().context("[[loop]]")? {
        if l["name"].as_str() == Some("attitude") {
            let t = l.as_table_mut().context("loop")?;
            t.insert("restart".into(), "on-failure".into());
            t.insert(
                "restart_limit".into(),
                toml::Value::Integer(kills as i64 + 5),
            );
        }
    }
    let cfg = work.join("kills.toml");
    std::fs::write(&cfg, toml::to_string(&set)?)?;
    let mut ff = String::new();
    for k in 0..kills {
        ff.push_str(&format!(
            "[[fault]]\nname = \"kill{k}\"\nkind = \"kill\"\ntarget = \"attitude\"\nstart_s = {}\n\n",
            // 1.5 s apart: each instance lives over a second, so the backoff stays at its base.
            2.0 + 1.5 * k as f64
        ));
    }
    let ffile = work.join("kills-faults.toml");
    std::fs::write(&ffile, ff)?;
    let rep = run_json(
        &exe,
        &[
            "run",
            cfg.to_str().context("path")?,
            "--faults",
            ffile.to_str().context("path")?,
            "--duration",
            &(4.0 + 1.5 * kills as f64).to_string(),
            "--runs-dir",
            &runs_s,
            "--json",
        ],
    )?;
    let ev = &rep.process_events;
    let (mut spawn_ms, mut first_ms) = (vec![], vec![]);
    for (i, e) in ev.iter().enumerate() {
        if e.loop_name != "attitude" || !e.what.ends_with(": SIGKILL") {
            continue;
        }
        if let Some(r) = ev[i..]
            .iter()
            .find(|x| x.loop_name == "attitude" && x.what == "restarted")
        {
            spawn_ms.push((r.t_s - e.t_s) * 1e3);
        }
        if let Some(r) = ev[i..].iter().find(|x| {
            x.loop_name == "attitude" && x.what.starts_with("first release of the new process")
        }) {
            first_ms.push((r.t_s - e.t_s) * 1e3);
        }
    }
    let _ = std::fs::remove_dir_all(&work);

    // Per-sample checks.
    let s = VehicleState {
        position_ned: [1.0, 2.0, -10.0],
        ..Default::default()
    };
    let n = 1_000_000u64;
    let t0 = flightloop_runtime::clock::now_ns();
    let mut acc = 0u32;
    for _ in 0..n {
        acc ^= checksum_of(std::hint::black_box(&s));
    }
    let checksum_ns = (flightloop_runtime::clock::now_ns() - t0) as f64 / n as f64;
    let t0 = flightloop_runtime::clock::now_ns();
    let mut fin = 0u32;
    for _ in 0..n {
        fin += std::hint::black_box(&s).all_finite() as u32;
    }
    let finite_check_ns = (flightloop_runtime::clock::now_ns() - t0) as f64 / n as f64;
    std::hint::black_box((acc, fin));

    let (sp50, smax) = p50_max(&spawn_ms);
    let (fp50, fmax) = p50_max(&first_ms);
    let result = FaultsResult {
        bench: "faults",
        machine: machine(),
        repeats,
        detection,
        kills,
        spawn_p50_ms: sp50,
        spawn_max_ms: smax,
        first_release_p50_ms: fp50,
        first_release_max_ms: fmax,
        spawn_ms,
        first_release_ms: first_ms,
        checksum_ns,
        finite_check_ns,
        series: vec![],
        goal: "checksum under 100 ns for the state sample",
    };
    println!("Fault detection latency (chaos.toml in real time, {repeats} repeats): first detection by any reader after the first injection");
    println!("| fault | kind | detector | p50 ms | max ms |");
    println!("|---|---|---|---|---|");
    for d in &result.detection {
        println!(
            "| {} | {} | {} | {:.2} | {:.2} |",
            d.fault, d.kind, d.detector, d.p50_ms, d.max_ms
        );
    }
    println!(
        "\nRestart after SIGKILL ({} kills of the attitude loop): spawned p50 {:.1} ms / max {:.1} ms; first release p50 {:.1} ms / max {:.1} ms",
        result.spawn_ms.len(), sp50, smax, fp50, fmax
    );
    println!(
        "Per-sample checks on the state sample ({} B): CRC-32 {:.1} ns, finite floats {:.1} ns (goal: checksum under 100 ns)",
        core::mem::size_of::<VehicleState>(),
        checksum_ns,
        finite_check_ns
    );
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    println!("wrote {}", out.display());
    Ok(())
}
