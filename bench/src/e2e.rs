//! `bench e2e`: sensor-to-actuator latency of the default loop set in three forms, run
//! interleaved (unaligned, aligned, data-triggered, unaligned, ...), with iceoryx2's own
//! blocking event wake-up latency measured between them as the baseline of the
//! data-triggered chain: notifier and waiter threads with the plant's and the attitude
//! loop's core, FIFO priority, mlockall, timer slack and cpu_dma_latency (as granted in the
//! data-triggered run), counting events sent and wake-ups seen rather than aborting when
//! events coalesce.
//!
//! - unaligned: the attitude loop released on the plant's grid points (phase 0);
//! - aligned: released 150 us after the plant (the default config's phase);
//! - data-triggered: the attitude loop wakes on the state sample's event.
//!
//! Two figures per run, from the plant: `end_to_end` (state origin to the command being
//! applied at the plant's next release: bounded below by the plant's period whatever the
//! chain does) and `sensor_to_command` (state origin to the command's publication: the
//! chain itself). The data-triggered chain has one hop (state -> attitude); its
//! sensor_to_command p50 is compared with the event wake-up p50.

use anyhow::{Context, Result};
use flightloop_runtime::report::Report;
use flightloop_runtime::stats::{self, new_histogram, Percentiles};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::{machine, ratio, Machine, Series};

const VARIANTS: [&str; 3] = ["unaligned", "aligned", "data-triggered"];
const METRICS: [&str; 2] = ["end_to_end", "sensor_to_command"];

#[derive(Serialize)]
struct E2eResult {
    bench: &'static str,
    machine: Machine,
    seconds: f64,
    repeats: usize,
    series: Vec<Series>,
    /// Hops of the data-triggered chain that wait on an event.
    hops: u32,
    /// data-triggered sensor_to_command p50 / (hops x event wake-up p50).
    ratio_data_to_event_p50: f64,
    /// Per repeat: the event baseline's counts and settings.
    event_baselines: Vec<EventBaseline>,
    goal: &'static str,
}

fn variant_config(base: &toml::Value, variant: &str, seconds: f64) -> Result<String> {
    let mut v = base.clone();
    v["run"]["duration_s"] = toml::Value::Float(seconds);
    v["run"]
        .as_table_mut()
        .context("the config has no [run]")?
        .insert(
            "time_base".into(),
            toml::Value::String(crate::time_base_choice().into()),
        );
    let loops = v
        .get_mut("loop")
        .and_then(|l| l.as_array_mut())
        .context("the config has no [[loop]]")?;
    let att = loops
        .iter_mut()
        .find(|l| l.get("name").and_then(|n| n.as_str()) == Some("attitude"))
        .context("the config has no loop named \"attitude\"")?;
    let t = att.as_table_mut().context("loop is not a table")?;
    t.remove("trigger");
    t.remove("phase");
    match variant {
        "unaligned" => {
            t.insert("phase_us".into(), toml::Value::Integer(0));
        }
        "aligned" => {
            t.insert("phase_us".into(), toml::Value::Integer(150));
        }
        _ => {
            t.insert("phase_us".into(), toml::Value::Integer(0));
            t.insert("trigger".into(), toml::Value::String("state".into()));
        }
    }
    Ok(toml::to_string(&v)?)
}

/// The plant's merged histograms of a run directory.
fn plant_histograms(run_dir: &Path) -> Result<Vec<(String, Histogram<u64>)>> {
    let mut out: Vec<(String, Histogram<u64>)> = vec![];
    for e in std::fs::read_dir(run_dir)?.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with("plant.") && name.ends_with(".hlog")) {
            continue;
        }
        for (tag, h) in stats::read_interval_log(&e.path())? {
            match out.iter_mut().find(|(t, _)| *t == tag) {
                Some((_, acc)) => acc.add(&h).map_err(|e| anyhow::anyhow!("{e:?}"))?,
                None => out.push((tag, h)),
            }
        }
    }
    Ok(out)
}

/// Where and how a side of the event baseline runs: the settings of the loop it stands for.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Side {
    pub core: usize,
    pub fifo_priority: Option<i32>,
}

/// What the event baseline measured: the wake-up latencies and how many events it sent
/// and how many wake-ups it saw (two events that reach a waiter that has not yet gone back
/// to sleep are one wake-up; both counts are reported, nothing aborts).
#[derive(Debug, Clone, Serialize)]
pub struct EventBaseline {
    pub events: u64,
    pub wakeups: u64,
    pub notifier: Side,
    pub waiter: Side,
    pub rt_warnings: Vec<String>,
}

fn rt_like(side: Side) -> flightloop_runtime::rt::RtGrant {
    let (g, guard) = flightloop_runtime::rt::apply(&flightloop_runtime::rt::RtRequest {
        core: Some(side.core),
        fifo_priority: side.fifo_priority,
        mlockall: true,
        prefault_stack_bytes: 64 * 1024,
        timer_slack_1ns: true,
        cpu_dma_latency: true,
    });
    // The guard holds /dev/cpu_dma_latency for the thread's life (the bench's end).
    std::mem::forget(guard);
    g
}

/// A node of its own and the event service `name` (each thread of the baseline opens its
/// own: iceoryx2 ports are not Send).
fn open_event(
    name: &str,
) -> Result<(
    Node<ipc::Service>,
    iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
)> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let sname: ServiceName = name.try_into().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let svc = node
        .service_builder(&sname)
        .event()
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok((node, svc))
}

/// One-hop blocking wake-up through an iceoryx2 event: a waiter thread blocks on a
/// listener, a notifier thread stamps and notifies; the waiter records wake time minus
/// stamp. Each side runs with the core, FIFO priority, mlockall, timer slack and
/// cpu_dma_latency of the loop it stands for (the plant notifies, the attitude loop waits),
/// as the loops under test do.
pub fn event_wakeup(
    samples: usize,
    notifier: Side,
    waiter: Side,
) -> Result<(Histogram<u64>, EventBaseline)> {
    let name = format!("flightloop-bench/e2e-{}/event", std::process::id());
    let open = open_event;
    let stamp = Arc::new(AtomicU64::new(0));
    let ready = Arc::new(AtomicU64::new(0));
    let (s2, r2, n2) = (stamp.clone(), ready.clone(), name.clone());
    // iceoryx2 ports are not Send: each thread makes its own node and port.
    let waiter_t = std::thread::spawn(move || -> Result<(Histogram<u64>, Vec<String>)> {
        let g = rt_like(waiter);
        let (_node, svc) = open(&n2)?;
        let listener = svc
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        r2.store(1, Ordering::Release);
        let mut h = new_histogram();
        // Until the notifier says it is done (ready = 2). The waiter waits as a data-triggered
        // loop does (periodic::poll_readable, the event drained after the stamp), so the
        // baseline is the same wake-up mechanism as the chain it is compared with.
        while r2.load(Ordering::Acquire) != 2 {
            let woke = flightloop_runtime::periodic::poll_readable(&listener, 1_000_000_000);
            let t = flightloop_runtime::clock::now_ns();
            if woke && r2.load(Ordering::Acquire) != 2 {
                h.saturating_record(t.saturating_sub(s2.load(Ordering::Acquire)));
            }
            let _ = listener.try_wait(|_| {});
        }
        Ok((h, g.warnings))
    });
    while ready.load(Ordering::Acquire) == 0 && !waiter_t.is_finished() {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let (s3, r3, n3) = (stamp.clone(), ready.clone(), name.clone());
    let notifier_t = std::thread::spawn(move || -> Result<(u64, Vec<String>)> {
        let g = rt_like(notifier);
        let (_node, svc) = open(&n3)?;
        let notifier = svc
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let mut sent = 0;
        for _ in 0..samples {
            // Let the waiter block again before the next event.
            std::thread::sleep(std::time::Duration::from_micros(300));
            s3.store(flightloop_runtime::clock::now_ns(), Ordering::Release);
            if notifier.notify().is_ok() {
                sent += 1;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
        r3.store(2, Ordering::Release);
        let _ = notifier.notify();
        Ok((sent, g.warnings))
    });
    let (events, mut warnings) = notifier_t
        .join()
        .map_err(|_| anyhow::anyhow!("event notifier panicked"))??;
    let (h, w) = waiter_t
        .join()
        .map_err(|_| anyhow::anyhow!("event waiter panicked"))??;
    warnings.extend(w);
    warnings.sort();
    warnings.dedup();
    let b = EventBaseline {
        events,
        wakeups: h.len(),
        notifier,
        waiter,
        rt_warnings: warnings,
    };
    Ok((h, b))
}

/// The core and FIFO priority a loop of a run was granted.
fn side_of(rep: &Report, name: &str, default_core: usize) -> Side {
    let l = rep.loops.iter().find(|l| l.name == name);
    Side {
        core: l.and_then(|l| l.rt.core).unwrap_or(default_core),
        fifo_priority: l.and_then(|l| l.rt.fifo_priority),
    }
}

/// Each series' per-repeat percentiles and its merged histogram, by name, in the order
/// first seen.
#[derive(Default)]
struct Merged(Vec<(String, Vec<Percentiles>, Histogram<u64>)>);

impl Merged {
    fn add(&mut self, name: String, h: &Histogram<u64>) -> Result<()> {
        match self.0.iter_mut().find(|(n, _, _)| *n == name) {
            Some((_, reps, all)) => {
                reps.push(Percentiles::of(h));
                all.add(h).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            }
            None => self.0.push((name, vec![Percentiles::of(h)], h.clone())),
        }
        Ok(())
    }

    fn into_series(self) -> Vec<Series> {
        self.0
            .into_iter()
            .map(|(name, repeats, all)| Series {
                name,
                repeats,
                all: Percentiles::of(&all),
            })
            .collect()
    }
}

/// Runs the benchmark with `configs/quadrotor.toml` and writes `out`.
pub fn run(seconds: f64, repeats: usize, out: &Path) -> Result<()> {
    let cfg = PathBuf::from("configs/quadrotor.toml");
    let base: toml::Value = toml::from_str(
        &std::fs::read_to_string(&cfg)
            .with_context(|| format!("{}: run from the repository root", cfg.display()))?,
    )?;
    let exe = std::env::current_exe()?;
    let work = std::env::temp_dir().join(format!("flightloop-bench-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let mut series = Merged::default();
    let mut add = |name: String, h: &Histogram<u64>| series.add(name, h);
    let mut baselines: Vec<EventBaseline> = vec![];
    // The event baseline runs as the data-triggered chain's hop does: notifier with the
    // plant's core and priority, waiter with the attitude loop's (from that run's report).
    let mut sides = (
        Side {
            core: 0,
            fifo_priority: None,
        },
        Side {
            core: 1,
            fifo_priority: None,
        },
    );
    for r in 0..repeats {
        for v in VARIANTS {
            let path = work.join(format!("{v}.toml"));
            std::fs::write(&path, variant_config(&base, v, seconds)?)?;
            let (rep, dir) = run_variant(&exe, &path, &work.join(format!("runs-{v}-{r}")), v)?;
            if v == "data-triggered" {
                sides = (side_of(&rep, "plant", 0), side_of(&rep, "attitude", 1));
            }
            let hists = plant_histograms(&dir)?;
            for m in METRICS {
                let (_, h) = hists.iter().find(|(t, _)| t == m).with_context(|| {
                    format!("{v}: the plant recorded no {m} (report {:?})", rep.run_id)
                })?;
                add(format!("{v} {m}"), h)?;
            }
            eprintln!("bench e2e: repeat {} {v} done", r + 1);
        }
        let (h, b) = event_wakeup(5_000, sides.0, sides.1)?;
        eprintln!(
            "bench e2e: repeat {} event baseline: {} wake-ups for {} events",
            r + 1,
            b.wakeups,
            b.events
        );
        baselines.push(b);
        add("iceoryx2 event wake-up".into(), &h)?;
    }
    let _ = std::fs::remove_dir_all(&work);
    let series = series.into_series();
    let p50 = |n: &str| series.iter().find(|s| s.name == n).map_or(0, |s| s.all.p50);
    let hops = 1;
    let result = E2eResult {
        bench: "e2e",
        machine: machine(),
        seconds,
        repeats,
        hops,
        ratio_data_to_event_p50: ratio(
            p50("data-triggered sensor_to_command"),
            hops as u64 * p50("iceoryx2 event wake-up"),
        ),
        series,
        event_baselines: baselines,
        goal: "data-triggered sensor_to_command p50 <= 1.2 x hops x iceoryx2 event wake-up p50",
    };
    print_table(&result);
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// Runs variant `v` (its config at `path`) into `runs`: its report and run directory.
fn run_variant(exe: &Path, path: &Path, runs: &Path, v: &str) -> Result<(Report, PathBuf)> {
    let o = Command::new(exe)
        .arg("run")
        .arg(path)
        .arg("--json")
        .arg("--runs-dir")
        .arg(runs)
        .output()
        .context("cannot run flightloop")?;
    let rep: Report = serde_json::from_slice(&o.stdout)
        .with_context(|| format!("{v}: no report: {}", String::from_utf8_lossy(&o.stderr)))?;
    let dir = std::fs::read_dir(runs)?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.join("report.json").exists())
        .context("no run directory")?;
    Ok((rep, dir))
}

/// The table of an e2e run, with the ratio to the event baseline and the chain's target.
fn print_table(result: &E2eResult) {
    let (seconds, repeats, hops) = (result.seconds, result.repeats, result.hops);
    println!("End-to-end latency of configs/quadrotor.toml, {seconds} s x {repeats} repeats per variant (interleaved)");
    print!("{}", crate::series_table("series", &result.series));
    println!(
        "data-triggered sensor_to_command p50 / ({hops} x event wake-up p50) = {:.2} (goal <= 1.2)",
        result.ratio_data_to_event_p50
    );
    // The default chain's target (issue 13): p50 <= 30 us, p99 <= 150 us, beside the
    // phase-aligned set of the same run.
    let of = |n: &str| {
        result
            .series
            .iter()
            .find(|s| s.name == n)
            .map(|s| s.all.clone())
    };
    if let (Some(d), Some(a)) = (
        of("data-triggered sensor_to_command"),
        of("aligned sensor_to_command"),
    ) {
        let met = d.p50 <= 30_000 && d.p99 <= 150_000;
        println!(
            "data-triggered sensor_to_command p50 {:.1} us, p99 {:.1} us (target <= 30 / <= 150: {}); phase-aligned p50 / data-triggered p50 = {:.1}",
            d.p50 as f64 / 1e3,
            d.p99 as f64 / 1e3,
            if met { "met" } else { "missed" },
            ratio(a.p50, d.p50)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_variants_change_only_the_attitude_loop_release() {
        let base: toml::Value = toml::from_str(
            "[run]\nname = \"q\"\nduration_s = 60.0\n[[loop]]\nname = \"plant\"\nkind = \"plant\"\n[[loop]]\nname = \"attitude\"\nkind = \"quad.attitude\"\nphase_us = 150\n",
        )
        .unwrap();
        let get = |v: &str| -> toml::Value {
            toml::from_str(&variant_config(&base, v, 3.0).unwrap()).unwrap()
        };
        let u = get("unaligned");
        assert_eq!(u["run"]["duration_s"].as_float(), Some(3.0));
        assert_eq!(u["loop"][1]["phase_us"].as_integer(), Some(0));
        assert!(u["loop"][1].get("trigger").is_none());
        assert_eq!(
            get("aligned")["loop"][1]["phase_us"].as_integer(),
            Some(150)
        );
        let d = get("data-triggered");
        assert_eq!(d["loop"][1]["trigger"].as_str(), Some("state"));
        assert_eq!(d["loop"][0], base["loop"][0], "the plant is untouched");
    }
}
