//! `bench faults`: what the fault machinery costs and how fast it reacts, in real time.
//!
//! - detection latency per fault kind: `configs/faults/chaos.toml` on the default mission,
//!   in real time, `repeats` times; per fault, the first detection by any reader minus the
//!   first injection (p50 and max over the repeats);
//! - restart time after SIGKILL: the attitude loop killed 20 times, 1.5 s apart; per kill,
//!   kill to the new process spawned and kill to its first release (p50 and max);
//! - per-sample check cost on the state sample: CRC-32 and the finiteness check (ns, mean of
//!   a million calls; criterion has the same in `cargo bench -p flightloop-bench`);
//! - the cost of being injectable: publish + latest() over iceoryx2 in one process with and
//!   without idle live-fault slots on both sides and a range check, interleaved rounds, so
//!   both see the same host;
//! - live injection latency: an armed fault injected `injections` times into a real-time run
//!   with `flightloop inject`; per injection, the opening of its window (200 ms after the
//!   request is sent) to the first sample the fault acted on (from the run's ledger.csv): a
//!   request that reached the loops in time acts at the first sample of its window.

use anyhow::{Context, Result};
use flightloop_runtime::msg::{checksum_of, Message};
use flightloop_runtime::report::Report;
use flightloop_stack::msg::VehicleState;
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
    /// publish + latest() per round [ns]: plain ports, and ports with idle fault slots.
    idle_rounds: usize,
    plain_p50_ns: f64,
    idle_slots_p50_ns: f64,
    /// Per round idle / plain, p50 (the same-run baseline).
    idle_ratio_p50: f64,
    injections: usize,
    inject_ms: Vec<f64>,
    inject_p50_ms: f64,
    inject_max_ms: f64,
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
pub fn run(repeats: usize, kills: usize, injections: usize, out: &Path) -> Result<()> {
    let exe = std::env::current_exe()?;
    let work = std::env::temp_dir().join(format!("flightloop-bench-faults-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let runs = work.join("runs");
    let runs_s = runs.to_str().context("path")?.to_string();
    let detection = detection_latency(&exe, &runs_s, repeats)?;
    let (spawn_ms, first_ms) = restart_times(&exe, &work, &runs_s, kills)?;
    let (checksum_ns, finite_check_ns) = check_costs();
    let (plain_p50, idle_p50, ratio_p50, rounds) = idle_cost();
    let inject_ms = inject_latency(&exe, &work, &runs_s, injections)?;
    let _ = std::fs::remove_dir_all(&work);
    let (ip50, imax) = p50_max(&inject_ms);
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
        idle_rounds: rounds,
        plain_p50_ns: plain_p50,
        idle_slots_p50_ns: idle_p50,
        idle_ratio_p50: ratio_p50,
        injections: inject_ms.len(),
        inject_p50_ms: ip50,
        inject_max_ms: imax,
        inject_ms,
        series: vec![],
        goal: "checksum under 100 ns for the state sample",
    };
    print_tables(&result);
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// Detection latency per fault of chaos.toml in real time, `repeats` runs: the first
/// detection by any reader after the first injection.
fn detection_latency(exe: &Path, runs_s: &str, repeats: usize) -> Result<Vec<Detect>> {
    let mut detection: Vec<Detect> = vec![];
    for r in 0..repeats {
        let rep = run_json(
            exe,
            &[
                "run",
                "--faults",
                "configs/faults/chaos.toml",
                "--duration",
                "13",
                "--runs-dir",
                runs_s,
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
                    kind: f.kind.to_string(),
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
    Ok(detection)
}

/// The attitude loop of the default set killed `kills` times, 1.5 s apart: per kill, kill to
/// the new process spawned and kill to its first release [ms].
fn restart_times(
    exe: &Path,
    work: &Path,
    runs_s: &str,
    kills: usize,
) -> Result<(Vec<f64>, Vec<f64>)> {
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
        exe,
        &[
            "run",
            cfg.to_str().context("path")?,
            "--faults",
            ffile.to_str().context("path")?,
            "--duration",
            &(4.0 + 1.5 * kills as f64).to_string(),
            "--runs-dir",
            runs_s,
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
    Ok((spawn_ms, first_ms))
}

/// CRC-32 and the finiteness check on the state sample, mean of a million calls [ns].
fn check_costs() -> (f64, f64) {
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
    (checksum_ns, finite_check_ns)
}

fn print_tables(r: &FaultsResult) {
    println!("Fault detection latency (chaos.toml in real time, {} repeats): first detection by any reader after the first injection", r.repeats);
    println!("| fault | kind | detector | p50 ms | max ms |");
    println!("|---|---|---|---|---|");
    for d in &r.detection {
        println!(
            "| {} | {} | {} | {:.2} | {:.2} |",
            d.fault, d.kind, d.detector, d.p50_ms, d.max_ms
        );
    }
    println!(
        "\nRestart after SIGKILL ({} kills of the attitude loop): spawned p50 {:.1} ms / max {:.1} ms; first release p50 {:.1} ms / max {:.1} ms",
        r.spawn_ms.len(), r.spawn_p50_ms, r.spawn_max_ms, r.first_release_p50_ms, r.first_release_max_ms
    );
    println!(
        "Per-sample checks on the state sample ({} B): CRC-32 {:.1} ns, finite floats {:.1} ns (goal: checksum under 100 ns)",
        core::mem::size_of::<VehicleState>(),
        r.checksum_ns,
        r.finite_check_ns
    );
    println!(
        "Injectable ports ({} interleaved rounds of publish + latest): plain p50 {:.0} ns, with {} idle fault slots on both sides and a range check p50 {:.0} ns, ratio p50 {:.3}",
        r.idle_rounds,
        r.plain_p50_ns,
        flightloop_runtime::fault::LIVE_SLOTS,
        r.idle_slots_p50_ns,
        r.idle_ratio_p50
    );
    println!(
        "Live injection ({} requests with flightloop inject): window opening (200 ms after the request) to first faulty sample p50 {:.1} ms / max {:.1} ms (the loops take control requests at their 100 ms snapshot; 1 in 2 samples of 500 Hz dropped)",
        r.inject_ms.len(),
        r.inject_p50_ms,
        r.inject_max_ms
    );
}

/// publish + latest() per call, plain and with idle fault slots, in interleaved rounds:
/// (plain p50, idle p50, ratio p50 [per round], rounds).
fn idle_cost() -> (f64, f64, f64, usize) {
    use flightloop_runtime::bus::{Bus, Qos};
    use flightloop_runtime::clock::now_ns;
    use flightloop_runtime::fault::{Side, TopicFaults, LIVE_SLOTS};
    use flightloop_runtime::msg::Synthetic;
    flightloop_runtime::bus::quiet_iceoryx2();
    let run = format!("benchidle{}", std::process::id());
    let Ok(bus) = Bus::new(&run, "bench") else {
        return (f64::NAN, f64::NAN, f64::NAN, 0);
    };
    let ports = |t: &str, faults: bool| {
        let mut tx = bus.publisher::<Synthetic>(t, Qos::latest()).ok()?;
        let mut rx = bus
            .subscriber::<Synthetic>(t, Qos::latest(), u64::MAX)
            .ok()?;
        if faults {
            let idle = |side| TopicFaults::<Synthetic>::new(t, &[], side, LIVE_SLOTS, 0, 1e3, 1.0);
            tx.set_faults(idle(Side::Publish).ok()??);
            rx.set_faults(idle(Side::Receive("bench")).ok()??);
            rx.set_limits(vec![(0, 13, -1e9, 1e9)]);
        }
        Some((tx, rx))
    };
    let (Some(mut a), Some(mut b)) = (ports("plain", false), ports("idle", true)) else {
        return (f64::NAN, f64::NAN, f64::NAN, 0);
    };
    const N: u64 = 2000;
    const ROUNDS: usize = 201;
    let round = |(tx, rx): &mut (
        flightloop_runtime::port::Publisher<Synthetic>,
        flightloop_runtime::port::Subscriber<Synthetic>,
    )| {
        let t0 = now_ns();
        for _ in 0..N {
            let _ = tx.publish(Synthetic::default());
            let _ = std::hint::black_box(rx.latest(now_ns()));
        }
        (now_ns() - t0) as f64 / N as f64
    };
    // Warm both, then alternate.
    round(&mut a);
    round(&mut b);
    let (mut pa, mut pb, mut r) = (vec![], vec![], vec![]);
    for _ in 0..ROUNDS {
        let x = round(&mut a);
        let y = round(&mut b);
        pa.push(x);
        pb.push(y);
        r.push(y / x);
    }
    (p50_max(&pa).0, p50_max(&pb).0, p50_max(&r).0, ROUNDS)
}

/// Injects an armed fault `n` times into a real-time run of the default mission; per
/// injection, its window's opening to the first sample it acted on [ms].
fn inject_latency(exe: &Path, work: &Path, runs_s: &str, n: usize) -> Result<Vec<f64>> {
    if n == 0 {
        return Ok(vec![]);
    }
    let armed = work.join("armed.toml");
    std::fs::write(
        &armed,
        "[[fault]]\nname = \"armed-loss\"\nkind = \"drop\"\ntopic = \"actuators\"\nprobability = 0.5\narmed = true\n",
    )?;
    let runs = Path::new(runs_s).join("inject");
    let duration = 3.0 + 0.7 * n as f64;
    let child = Command::new(exe)
        .args(["run", "--faults"])
        .arg(&armed)
        .args(["--duration", &duration.to_string(), "--runs-dir"])
        .arg(&runs)
        .arg("--json")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()?;
    let t0 = std::time::Instant::now();
    let run_dir = loop {
        let found = std::fs::read_dir(&runs)
            .ok()
            .and_then(|mut r| r.next())
            .and_then(|e| e.ok())
            .map(|e| e.path())
            .filter(|d| d.join("pids.json").exists());
        if let Some(d) = found {
            break d;
        }
        anyhow::ensure!(t0.elapsed().as_secs() < 20, "the run did not start");
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    std::thread::sleep(std::time::Duration::from_millis(1500));
    for _ in 0..n {
        let o = Command::new(exe)
            .args(["inject", "--run"])
            .arg(&run_dir)
            .args(["--fault", "armed-loss", "--for", "0.2"])
            .output()?;
        anyhow::ensure!(
            o.status.success(),
            "inject: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        // inject itself takes ~0.4 s (it sends the request three times); leave a gap.
        std::thread::sleep(std::time::Duration::from_millis(300));
    }
    let out = child.wait_with_output()?;
    anyhow::ensure!(out.status.success(), "the run failed");
    // Each injection's window from `injected/armed-<k>.toml`, its first event in the ledger.
    let ledger = std::fs::read_to_string(run_dir.join("ledger.csv"))?;
    let times: Vec<f64> = ledger
        .lines()
        .skip(1)
        .filter(|l| l.contains(",armed-loss,"))
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .collect();
    let mut ms = vec![];
    for k in 0..n {
        let text = std::fs::read_to_string(
            run_dir
                .join(flightloop_runtime::report::INJECTED_DIR)
                .join(format!("armed-{k}.toml")),
        )?;
        let f: flightloop_runtime::fault::FaultConfig = toml::from_str(&text)?;
        if let Some(t) = times.iter().find(|t| **t >= f.start_s) {
            if *t < f.end_s() {
                ms.push((t - f.start_s) * 1e3);
            }
        }
    }
    Ok(ms)
}
