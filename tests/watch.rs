//! `echo`, `hz` and `top` on a run in progress (real processes over iceoryx2): what they
//! read is what the loops published, exactly (lockstep stamps are simulated time), and a
//! watched run is the run it would have been without them.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const CFG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/plant-lockstep.toml");
/// Simulated seconds: long enough (several wall seconds) for the watchers to attach.
const DURATION: &str = "1200";

fn out_of(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(exe()).args(args).output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The run directory under `runs` once every loop of it has started.
fn started_run(runs: &Path) -> PathBuf {
    let t0 = std::time::Instant::now();
    loop {
        if let Some(d) = std::fs::read_dir(runs).ok().and_then(|r| {
            r.flatten()
                .map(|e| e.path())
                .find(|p| p.join("pids.json").exists())
        }) {
            return d;
        }
        assert!(t0.elapsed().as_secs() < 60, "the run did not start");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

#[test]
fn echo_hz_and_top_read_a_run_in_progress_without_changing_it() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let alone = tmp("watch-alone");
    let rep_alone = run_report(&[
        "run",
        CFG,
        "--duration",
        DURATION,
        "--runs-dir",
        alone.to_str().unwrap(),
        "--json",
    ]);
    let watched = tmp("watch-watched");
    let child = Command::new(exe())
        .args([
            "run",
            CFG,
            "--duration",
            DURATION,
            "--runs-dir",
            watched.to_str().unwrap(),
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let run = started_run(&watched);
    let r = run.to_str().unwrap();

    // top: a row per loop with its configured rate and its releases so far.
    let (ok, out, err) = out_of(&["top", "--run", r, "--once", "--json", "--period", "0.3"]);
    assert!(ok, "{err}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(out.trim()).unwrap();
    let by_name: Vec<(&str, f64, u64)> = rows
        .iter()
        .map(|x| {
            (
                x["name"].as_str().unwrap(),
                x["rate_hz"].as_f64().unwrap(),
                x["releases"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(by_name.len(), 2, "{out}");
    assert_eq!((by_name[0].0, by_name[0].1), ("plant", 1000.0));
    assert_eq!((by_name[1].0, by_name[1].1), ("hold", 250.0));
    assert!(by_name.iter().all(|x| x.2 > 0), "{out}");

    // echo: the plant's state, header and every field in the sample type's order. In
    // lockstep the state of tick k is stamped k ms of simulated time.
    let (ok, out, err) = out_of(&["echo", "state", "--run", r, "--count", "3", "--json"]);
    assert!(ok, "{err}");
    let samples: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(samples.len(), 3, "{out}");
    let mut last_seq = 0;
    for s in &samples {
        let names: Vec<&str> = s["fields"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f[0].as_str().unwrap())
            .collect();
        assert_eq!(
            names,
            [
                "position_ned",
                "velocity_ned",
                "attitude",
                "rates_body",
                "specific_force_body",
                "sim_time_s"
            ]
        );
        let (seq, tick, stamp) = (
            s["seq"].as_u64().unwrap(),
            s["tick"].as_u64().unwrap(),
            s["stamp_ns"].as_u64().unwrap(),
        );
        assert!(seq > last_seq, "{out}");
        last_seq = seq;
        assert_eq!(stamp, tick * 1_000_000, "{s}");
        let sim_time = s["fields"][5][1][0].as_f64().unwrap();
        assert!((sim_time - tick as f64 * 1e-3).abs() < 1e-9, "{s}");
    }
    // One field; a field or a topic that is not there is named, with the way out.
    let (ok, out, _) = out_of(&[
        "echo", "state", "--run", r, "--count", "1", "--field", "attitude",
    ]);
    assert!(
        ok && out.contains("attitude=[") && !out.contains("position_ned"),
        "{out}"
    );
    let (ok, _, err) = out_of(&["echo", "state", "--run", r, "--field", "nope"]);
    assert!(!ok && err.contains("no field \"nope\""), "{err}");
    let (ok, _, err) = out_of(&["echo", "nope", "--run", r]);
    assert!(
        !ok && err.contains("its topics: actuators, sensors, state"),
        "{err}"
    );

    // hz: the rate from the publisher's stamps, exact in simulated time.
    let (ok, out, err) = out_of(&["hz", "state", "--run", r, "--count", "500", "--json"]);
    assert!(ok, "{err}");
    let hz: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(hz["received"], 500);
    assert!(
        (hz["rate_hz"].as_f64().unwrap() - 1000.0).abs() < 1e-6,
        "{hz}"
    );
    assert_eq!(
        hz["published"].as_u64().unwrap(),
        500 + hz["missed"].as_u64().unwrap()
    );

    // The watched run is the run alone: the same trajectory, bit for bit, and the same counts.
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success());
    let rep_watched = report_of(&o);
    assert_eq!(
        trajectory(&only_run_dir(&alone)),
        trajectory(&only_run_dir(&watched)),
        "watching changed the flight"
    );
    for (a, w) in rep_alone.loops.iter().zip(&rep_watched.loops) {
        assert_eq!(
            (a.releases, a.skipped, a.deadline_misses),
            (w.releases, w.skipped, w.deadline_misses),
            "{}",
            a.name
        );
        for (ia, iw) in a.inputs.iter().zip(&w.inputs) {
            assert_eq!(ia.received, iw.received, "{} {}", a.name, ia.topic);
        }
    }
    // After the run there is nothing to watch, and `top` says so.
    let (ok, _, err) = out_of(&["top", "--runs-dir", watched.to_str().unwrap(), "--once"]);
    assert!(!ok && err.contains("no run in progress"), "{err}");
}
