//! Live faults switched on in a running loop set by `flightloop inject`.
//! Whole runs of the flightloop binary: real processes over real iceoryx2 shared memory.

mod common;
use common::*;

#[test]
fn inject_switches_an_armed_fault_on_live_and_refuses_bad_requests() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("inject");
    let faults = runs.join("armed.toml");
    std::fs::write(
        &faults,
        "[[fault]]\nname = \"live-loss\"\nkind = \"drop\"\ntopic = \"actuators\"\narmed = true\n\n\
         [[fault]]\nname = \"scheduled\"\nkind = \"duplicate\"\ntopic = \"attitude_sp\"\nstart_s = 100.0\n",
    )
    .unwrap();
    let runs_dir = runs.join("runs");
    let child = Command::new(exe())
        .args(["run", "--duration", "5", "--json", "--faults"])
        .arg(&faults)
        .arg("--runs-dir")
        .arg(&runs_dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let run_dir = started_run_dir(&runs_dir);
    std::thread::sleep(Duration::from_millis(1500));
    let inject = |args: &[&str]| {
        let mut a = vec!["inject", "--run", run_dir.to_str().unwrap()];
        a.extend_from_slice(args);
        run(&a)
    };
    // Refused, each with its reason.
    for (args, why) in [
        (
            vec!["--fault", "nope", "--for", "1"],
            "its armed faults: live-loss",
        ),
        (vec!["--fault", "scheduled", "--for", "1"], "is not armed"),
        (vec!["--fault", "live-loss", "--for", "-1"], "--for"),
        (
            vec!["--topic", "nope", "--kind", "drop", "--for", "1"],
            "--topic: no loop publishes or reads \"nope\"",
        ),
        (
            vec!["--topic", "state", "--kind", "nan", "--for", "1"],
            "--field: a nan fault needs",
        ),
        (
            vec![
                "--topic", "state", "--kind", "nan", "--field", "speed", "--for", "1",
            ],
            "--field: field \"speed\": VehicleState has no such float field",
        ),
        (
            vec![
                "--topic", "state", "--kind", "drop", "--side", "receive", "--reader", "plant",
                "--for", "1",
            ],
            "--reader: loop \"plant\" does not read \"state\"",
        ),
        (
            vec![
                "--topic",
                "state",
                "--kind",
                "drop",
                "--probability",
                "2",
                "--for",
                "1",
            ],
            "--probability: 2 is outside 0..1",
        ),
    ] {
        let out = inject(&args);
        assert!(!out.status.success(), "{args:?} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(why), "{args:?}: {err}");
    }
    let out = inject(&["--topic", "actuators", "--kind", "drop", "--for", "500ms"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A fault the config never declared, on one reader's link only: NaN in half the
    // states the velocity loop receives.
    let out = inject(&[
        "--topic",
        "state",
        "--kind",
        "nan",
        "--field",
        "position_ned[2]",
        "--side",
        "receive",
        "--reader",
        "velocity",
        "--probability",
        "0.5",
        "--seed",
        "3",
        "--for",
        "0.5s",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout)
        .contains("live-0 (nan on state, receive side of velocity)"));
    // A stray process (this test, from the outside, with the run's own settings) cannot
    // open a second publisher on the actuator topic; the probe says so and succeeds.
    let probe = run(&["probe", "--run", run_dir.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&probe.stdout);
    assert!(
        probe.status.success(),
        "{said} {}",
        String::from_utf8_lossy(&probe.stderr)
    );
    assert!(
        said.contains("actuators: refused: topic \"actuators\" already has its one publisher"),
        "{said}"
    );
    let out = child.wait_with_output().unwrap();
    let rep = report_of(&out);
    // The velocity loop receives the newest state at each of its releases and every one
    // passes its link's fault: it counts exactly what was injected; the attitude loop,
    // reading the same topic, saw nothing.
    let live = fault(&rep, "live-0");
    assert!(live.injected > 10, "{live:?}");
    assert_eq!(input(&rep, "velocity", "state").non_finite, live.injected);
    assert_eq!(input(&rep, "attitude", "state").non_finite, 0);
    // The inputs no fault touched lost nothing in this real-time run (a clean 60 s run
    // once booked position/state 7, record/state 3 and record/sensors 2 as lost: samples
    // sent and superseded, their publisher preempted between stamp and send).
    for (l, t) in [
        ("position", "state"),
        ("attitude", "state"),
        ("record", "state"),
        ("record", "sensors"),
    ] {
        assert_eq!(
            input(&rep, l, t).lost,
            0,
            "{l}/{t}: {:?}",
            input(&rep, l, t)
        );
    }
    assert_eq!(live.detections.len(), 1, "{live:?}");
    assert!(live.verdict.contains("non_finite"), "{live:?}");
    assert!((live.end_s.unwrap() - live.start_s - 0.5).abs() < 1e-9);
    let run_dir = only_run_dir(&runs_dir);
    let rows = ledger_rows(&run_dir, "live-0");
    assert_eq!(rows.len() as u64, live.injected);
    assert!(rows.iter().all(|r| r.1 == "receive" && r.2 == "velocity"));
    // The live window is where the ledger's events are.
    assert!(
        rows.iter()
            .all(|r| r.0 >= live.start_s - 0.2 && r.0 <= live.end_s.unwrap() + 0.01),
        "{rows:?} {live:?}"
    );
    let f = fault(&rep, "live-loss");
    // Half a second of the 500 Hz commands, all dropped: 250 (the window opens 200 ms after
    // the request, which the loops take at their next 100 ms control check), each a gap at
    // the plant. Releases a loaded host made the loop skip send nothing to drop: up to 100 ms
    // of them allowed for.
    assert!(f.injected >= 200 && f.injected <= 251, "{f:?}");
    let cmd = input(&rep, "plant", "actuators");
    assert!(cmd.gaps >= f.injected, "{cmd:?}");
    assert_eq!(fault(&rep, "scheduled").injected, 0);
    // Each inject's control publisher was connected inside every loop's releases, counted
    // as reconnecting; nothing else in a release reached malloc.
    for l in &rep.loops {
        assert!(l.counters["heap_allocs_in_reconnects"] > 0.0, "{}", l.name);
        assert_eq!(l.counters["heap_allocs_in_releases"], 0.0, "{}", l.name);
    }
    // An ended run refuses injection.
    let out = inject(&["--fault", "live-loss", "--for", "1"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("has ended"));
}
