//! `echo`, `hz` and `top` on a run in progress (real processes over iceoryx2): what they
//! read is what the loops published, exactly (lockstep stamps are simulated time), and a
//! watched run flies the trajectory of the run alone.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const CFG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/plant-lockstep.toml");
/// The run alone, simulated seconds (the watched one runs until it is interrupted).
const ALONE_S: usize = 10;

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
    run_report(&[
        "run",
        CFG,
        "--duration",
        &ALONE_S.to_string(),
        "--runs-dir",
        alone.to_str().unwrap(),
        "--json",
    ]);
    // The watched run lasts until the watchers are done (a day of simulated time, stopped
    // with SIGINT): its start is the run alone, tick for tick, whatever the machine's speed.
    let watched = tmp("watch-watched");
    let child = Command::new(exe())
        .args([
            "run",
            CFG,
            "--duration",
            "86400",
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

    check_top(r);
    check_echo(r);
    check_hz(r);
    past_the_run_alone(r);

    // Stopped like Ctrl-C: the watched run flew the run alone's trajectory, bit for bit,
    // over the alone run's ticks, and no loop skipped a release or missed a sample.
    // SAFETY: a signal to the child this test spawned and has not reaped.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    let rep_watched = report_of(&o);
    assert!(rep_watched.interrupted);
    // The recorder ignores the Ctrl-C and closes after the loops: a complete file.
    let rec = rep_watched.recording.as_ref().expect("a recording");
    assert!(rec.problems.is_empty() && rec.missed == 0, "{rec:?}");
    let data = std::fs::read(only_run_dir(&watched).join("run.mcap")).unwrap();
    assert!(
        mcap::Summary::read(&data).unwrap().is_some(),
        "run.mcap has its summary"
    );
    let alone_rows = trajectory(&only_run_dir(&alone));
    let watched_rows = trajectory(&only_run_dir(&watched));
    let n = alone_rows.lines().count();
    assert_eq!(n, ALONE_S * 1000 + 1);
    assert!(
        watched_rows.lines().count() > n,
        "the watched run ended early"
    );
    assert!(
        alone_rows.lines().eq(watched_rows.lines().take(n)),
        "watching changed the flight"
    );
    for l in &rep_watched.loops {
        assert_eq!(l.skipped, 0, "{}", l.name);
        for i in &l.inputs {
            assert_eq!(
                (i.gaps, i.lost, i.duplicates, i.reordered),
                (0, 0, 0, 0),
                "{} {}",
                l.name,
                i.topic
            );
        }
    }
    // After the run there is nothing to watch, and `top` says so.
    let (ok, _, err) = out_of(&["top", "--runs-dir", watched.to_str().unwrap(), "--once"]);
    assert!(!ok && err.contains("no run in progress"), "{err}");
}

/// `top`: a row per loop with its rate, its releases and its newest second.
/// Waits until the watched run's plant has stepped past the run alone's last tick (its
/// stats snapshots, read by `top`): how long that takes depends on the machine and the
/// build, not what the test checks.
fn past_the_run_alone(r: &str) {
    let t0 = std::time::Instant::now();
    loop {
        let (ok, out, err) = out_of(&["top", "--run", r, "--once", "--json", "--period", "0.1"]);
        assert!(ok, "{err}");
        let rows: Vec<serde_json::Value> = serde_json::from_str(out.trim()).unwrap();
        let plant = rows.iter().find(|x| x["name"] == "plant").unwrap();
        if plant["releases"].as_u64().unwrap() > (ALONE_S as u64 + 1) * 1000 {
            return;
        }
        assert!(
            t0.elapsed().as_secs() < 300,
            "the watched run does not advance: {out}"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

fn check_top(r: &str) {
    // top: a row per loop with its configured rate and its releases so far. Asked again
    // until every loop has a newest second in its interval log (a slow host may not have
    // flown one yet at the first ask).
    let t0 = std::time::Instant::now();
    let (out, rows) = loop {
        let (ok, out, err) = out_of(&["top", "--run", r, "--once", "--json", "--period", "0.3"]);
        assert!(ok, "{err}");
        let rows: Vec<serde_json::Value> = serde_json::from_str(out.trim()).unwrap();
        if rows.iter().all(|x| x["response_last_s_us"].is_array()) {
            break (out, rows);
        }
        assert!(
            t0.elapsed().as_secs() < 300,
            "no loop's newest second within 300 s: {out}"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    };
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
    // The newest second of each loop's interval log: response p50 <= p99 <= max, measured.
    for x in &rows {
        let r: Vec<f64> = x["response_last_s_us"]
            .as_array()
            .unwrap_or_else(|| panic!("no last second in {x}"))
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert!(r[0] > 0.0 && r[0] <= r[1] && r[1] <= r[2], "{x}");
    }
}

/// `echo`: the plant's state as published, one field, and the errors that name the way out.
fn check_echo(r: &str) {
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
}

/// `hz`: the rate from the publisher's stamps, exact in simulated time.
fn check_hz(r: &str) {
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
}

#[test]
fn bad_durations_and_counts_are_refused_with_the_option_not_a_panic() {
    for args in [
        vec!["echo", "state", "--timeout=-1"],
        vec!["echo", "state", "--timeout", "nan"],
        vec!["echo", "state", "--timeout", "inf"],
        vec!["echo", "state", "--timeout", "1e30"],
        vec!["hz", "state", "--window=-1"],
        vec!["hz", "state", "--window", "nan"],
        vec!["top", "--period=-1"],
        vec!["top", "--period", "nan"],
        vec!["top", "--zenoh", "tcp/127.0.0.1:1", "--period", "nan"],
        vec!["param", "set", "attitude.wn", "13", "--timeout=-1"],
    ] {
        let (ok, _, err) = out_of(&args);
        assert!(!ok, "{args:?} accepted");
        assert!(
            err.contains("give a positive duration up to a day") && !err.contains("panicked"),
            "{args:?}: {err}"
        );
    }
    let (ok, _, err) = out_of(&["top", "--zenoh", "garbage", "--once"]);
    assert!(
        !ok && err.contains("--zenoh \"garbage\": not a Zenoh endpoint") && !err.contains("Json5"),
        "{err}"
    );
    let (ok, _, err) = out_of(&["echo", "state", "--count", "0"]);
    assert!(
        !ok && err.contains("--count") && err.contains("at least 1"),
        "{err}"
    );
}
