//! The run's time base (DESIGN.md, "Time"; runtime/src/clock.rs): every process of a real-time
//! run reads the CPU counter through the one line its supervisor calibrated, and stays within
//! 2 us of CLOCK_MONOTONIC for a whole 60 s mission; `time_base = "monotonic"` and lockstep
//! read CLOCK_MONOTONIC, and say so.

mod common;
use common::*;

/// Whether this machine's counter qualifies (the doctor's finding, from the same files).
fn counter_qualifies() -> bool {
    flightloop_runtime::machine::Machine::probe()
        .counter_qualifies()
        .is_ok()
}

fn time_base(rep: &Report) -> flightloop_runtime::clock::TimeBase {
    rep.machine
        .as_ref()
        .and_then(|m| m.time_base.clone())
        .expect("machine.json names the run's time base")
}

#[test]
fn every_process_of_a_60_s_run_reads_the_handed_counter_within_2_us_of_clock_monotonic() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("time-base-60");
    // A short run first: the machine's first anchor (clock::with_long_baseline) is then at
    // least a second older than the long run's window, whichever test ran first.
    run_report(&[
        "run",
        "--duration",
        "1",
        "--no-mcap",
        "--runs-dir",
        runs.join("first").to_str().unwrap(),
        "--json",
    ]);
    let rep = run_report(&[
        "run",
        "--duration",
        "60",
        "--no-mcap",
        "--runs-dir",
        runs.join("long").to_str().unwrap(),
        "--json",
    ]);
    let tb = time_base(&rep);
    // Every loop process left its check; the mission has five.
    assert_eq!(rep.clock_checks.len(), 5, "{:?}", rep.clock_checks);
    if !counter_qualifies() {
        assert!(!tb.is_counter(), "{tb:?}");
        assert!(rep.clock_checks.iter().all(|c| !c.check.counter));
        return;
    }
    let cal = tb
        .calibration
        .as_ref()
        .expect("a qualifying machine calibrates");
    assert!(cal.window_ms >= 100.0, "{cal:?}");
    // Its rate over the span back to that anchor, not the 100 ms window alone.
    assert!(cal.scale_baseline_s >= 1.0, "{cal:?}");
    for c in &rep.clock_checks {
        // Each process took the supervisor's line (clock::ENV), not its own clock.
        assert!(c.check.counter, "{c:?}");
        // 60 s after the calibration, each process's converted counter against
        // CLOCK_MONOTONIC: the 2 us, beyond the check's own bracket of reads.
        let beyond = c
            .check
            .offset_ns
            .unsigned_abs()
            .saturating_sub(c.check.bracket_ns);
        assert!(beyond <= 2_000, "{c:?}, calibration {cal:?}");
    }
    // And the report would have said so otherwise.
    assert!(
        !rep.warnings.iter().any(|w| w.contains("time base")),
        "{:?}",
        rep.warnings
    );
    // Stamps crossed processes on that base: the plant's sensor-to-actuator latency is the
    // plant's now against a stamp the chain carried, never below one plant step's input age.
    let e2e = &loop_of(&rep, "plant").histograms["end_to_end"];
    assert!(e2e.count > 0 && e2e.min > 0, "{e2e:?}");
}

#[test]
fn monotonic_when_asked_and_in_lockstep_and_the_report_says_which() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("time-base-mono");
    let cfg = dir.join("mono.toml");
    let text = default_config_text().replacen("[run]\n", "[run]\ntime_base = \"monotonic\"\n", 1);
    assert!(
        text.contains("time_base = \"monotonic\""),
        "no [run] line in the default set"
    );
    std::fs::write(&cfg, text).unwrap();
    let runs = dir.join("runs");
    let rep = run_report(&[
        "run",
        cfg.to_str().unwrap(),
        "--duration",
        "2",
        "--no-mcap",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    let tb = time_base(&rep);
    assert!(!tb.is_counter(), "{tb:?}");
    assert!(tb.why.contains("time_base"), "{tb:?}");
    // The fallback path is the one taken: no process read the counter, and each process's
    // clock is CLOCK_MONOTONIC itself.
    assert_eq!(rep.clock_checks.len(), 5);
    for c in &rep.clock_checks {
        assert_eq!((c.check.counter, c.check.offset_ns), (false, 0), "{c:?}");
    }
    let e2e = &loop_of(&rep, "plant").histograms["end_to_end"];
    assert!(e2e.count > 0 && e2e.min > 0, "{e2e:?}");
    let md = std::fs::read_to_string(only_run_dir(&runs).join("report.md")).unwrap();
    assert!(md.contains("time base: CLOCK_MONOTONIC"), "{md}");

    // Lockstep's stamps are simulated time: CLOCK_MONOTONIC (the wall clock only times the
    // releases), and no process checks a clock it did not stamp with.
    let (rep, _) = default_lockstep("time-base-lockstep", "1", &["--no-mcap"]);
    let tb = time_base(&rep);
    assert!(!tb.is_counter(), "{tb:?}");
    assert!(tb.why.contains("lockstep"), "{tb:?}");
    assert!(rep.clock_checks.is_empty(), "{:?}", rep.clock_checks);
}

#[test]
fn a_time_base_that_is_not_one_is_refused_naming_the_field() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let text = default_config_text().replacen("[run]\n", "[run]\ntime_base = \"tsc\"\n", 1);
    check_fails_with(&text, &["time_base", "auto", "monotonic"]);
}
