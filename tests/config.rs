//! Loop sets that are refused or warned about before any process starts, the design checks of `check`, and `doctor`.
//! Whole runs of the flightloop binary: real processes over real iceoryx2 shared memory.

mod common;
use common::*;

#[test]
fn odd_and_impossible_loop_sets_are_refused_or_warned_about() {
    let prod = |extra: &str| {
        format!(
            "{BASE}[[loop]]\nname = \"p\"\nkind = \"synthetic.producer\"\nrate_hz = 100\n{extra}"
        )
    };
    // Durations the clock and the buffers cannot hold.
    check_fails_with(
        &prod("").replace("duration_s = 1", "duration_s = 1e12"),
        &["run.duration_s: 1000000000000 s is longer than the 1e6 s (11.6 days) a run may last"],
    );
    let out = run(&["run", "--duration", "2e10", "--lockstep"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--duration: 20000000000 s is longer"));
    // Rates, start-up and time limits whose arithmetic would overflow (found by fuzzing:
    // a base rate of 4294967295 Hz listed its divisors for minutes; a phase of 2^62 us
    // overflowed).
    let huge =
        "[run]\nname = \"bad\"\nduration_s = 1\nbase_rate_hz = 4294967295\nstartup_ms = 86400000\n\
                [[loop]]\nname = \"p\"\nkind = \"synthetic.producer\"\nrate_hz = 100\n\
                phase_us = 4611686018427387904\ndeadline_us = 4611686018427387904\n";
    check_fails_with(
        huge,
        &[
            "run.base_rate_hz: 4294967295 Hz is above the 100000 Hz",
            "run.startup_ms: 86400000 ms is longer than the 60000 ms",
            "\"p\".deadline_us: 4611686018427387904 us is longer than the 3600000000 us",
        ],
    );
    // A parameter of the wrong type is refused by check, before any process.
    check_fails_with(
        &prod("params = { work_us = \"fifty\" }\n"),
        &["loop[0] \"p\".params.work_us: \"fifty\" is not a number; give a number (0 <= work_us <= 1e6)"],
    );
    // Values outside the kind's declared range, and unknown words, are refused by name.
    check_fails_with(
        &prod("params = { work_us = 2e6, fail_at_release = -1 }\n"),
        &[
            "loop[0] \"p\".params.work_us: 2000000.0 us is out of range; give 0 <= work_us <= 1e6 us",
            "loop[0] \"p\".params.fail_at_release: -1 is out of range; give an integer 0 <= fail_at_release <=",
        ],
    );
    // Data-triggered loops that only wake each other.
    let ring = format!(
        "{BASE}[topic.\"synth/a\"]\ndepth = 4\n[topic.\"synth/b\"]\ndepth = 4\n\
         [[loop]]\nname = \"r1\"\nkind = \"synthetic.relay\"\nrate_hz = 100\ntrigger = \"in\"\ninputs = {{ in = \"synth/a\" }}\noutputs = {{ out = \"synth/b\" }}\n\
         [[loop]]\nname = \"r2\"\nkind = \"synthetic.relay\"\nrate_hz = 100\ntrigger = \"in\"\ninputs = {{ in = \"synth/b\" }}\noutputs = {{ out = \"synth/a\" }}\n"
    );
    check_fails_with(&ring, &["loop \"r1\".trigger: the data-triggered loops r1 <- r2 <- r1 only wake on each other and would never run"]);
    // A max age of 0 makes every sample stale.
    let cons = format!(
        "{}[[loop]]\nname = \"c\"\nkind = \"synthetic.consumer\"\nrate_hz = 100\ninputs = {{ in = \"synth/a\" }}\nmax_age_us = {{ in = 0 }}\n",
        prod("")
    );
    check_fails_with(
        &cons,
        &["loop[1] \"c\".max_age_us.in: 0 makes every sample stale"],
    );
    // Two faults of one name would share their counts.
    let twice = format!(
        "{}[[fault]]\nname = \"f\"\nkind = \"drop\"\ntopic = \"synth/a\"\n[[fault]]\nname = \"f\"\nkind = \"duplicate\"\ntopic = \"synth/a\"\n",
        cons.replace("max_age_us = { in = 0 }\n", "")
    );
    check_fails_with(&twice, &["fault[1] \"f\".name: fault[0] has the same name"]);
}

#[test]
fn invalid_configs_give_the_documented_errors() {
    check_fails_with(
        &format!("{BASE}[[loop]]\nname = \"a\"\nkind = \"warp.drive\"\nrate_hz = 100\n"),
        &["loop[0] \"a\".kind: unknown loop kind \"warp.drive\"; known kinds: synthetic.producer"],
    );
    check_fails_with(
        &format!("{BASE}[[loop]]\nname = \"a\"\nkind = \"synthetic.producer\"\nrate_hz = 100\ncore = 64\n"),
        &["loop[0] \"a\".core: core 64 does not exist; this machine has"],
    );
    check_fails_with(
        &format!("{BASE}[[loop]]\nname = \"a\"\nkind = \"synthetic.producer\"\nrate_hz = 300\n"),
        &["rate_hz: 300 Hz does not divide the base rate 1000 Hz; use one of 1000, 500, 250"],
    );
    check_fails_with(
        &format!("{BASE}[[loop]]\nname = \"a\"\nkind = \"synthetic.consumer\"\nrate_hz = 100\n"),
        &["loop \"a\".inputs.in: no loop publishes topic \"synth/b\""],
    );
    check_fails_with(
        &format!("{BASE}speed = 3\n[[loop]]\nname = \"a\"\nkind = \"synthetic.producer\"\nrate_hz = 100\n"),
        &["unknown field `speed`"],
    );
    check_fails_with(
        &format!("{BASE}[[loop]]\nname = \"a\"\nkind = \"synthetic.producer\"\nrate_hz = 100\n[[loop]]\nname = \"a\"\nkind = \"synthetic.producer\"\nrate_hz = 100\noutputs = {{ out = \"x\" }}\n"),
        &["another loop has this name"],
    );
    check_fails_with(
        &format!("{BASE}[[loop]]\nname = \"a\"\nkind = \"synthetic.producer\"\nrate_hz = 100\n[topic.\"synth/a\"]\ncommand = true\n[[loop]]\nname = \"b\"\nkind = \"synthetic.producer\"\nrate_hz = 100\n"),
        &["topic \"synth/a\": is a command topic with two publishers (\"a\" and \"b\")"],
    );
    // Limits and faults name fields of the sample the port carries, checked before a run.
    let pc = "[[loop]]\nname = \"p\"\nkind = \"synthetic.producer\"\nrate_hz = 100\noutputs = { out = \"synth/b\" }\n[[loop]]\nname = \"c\"\nkind = \"synthetic.consumer\"\nrate_hz = 100\n";
    check_fails_with(
        &format!("{BASE}{pc}limits.in = {{ speed = [0.0, 1.0], \"values[2]\" = [1.0, 0.0] }}\nlimits.nope = {{ x = [0.0, 1.0] }}\n"),
        &[
            "loop[1] \"c\".limits.in.speed: field \"speed\": Synthetic has no such float field; its fields: values[0..13]",
            "loop[1] \"c\".limits.in.values[2]: [1, 0]: give [lowest, highest], finite, lowest < highest",
            "loop[1] \"c\".limits.nope: kind \"synthetic.consumer\" has no input port \"nope\"",
        ],
    );
    check_fails_with(
        &format!("{BASE}{pc}[[fault]]\nkind = \"nan\"\ntopic = \"synth/b\"\nfield = \"values[13]\"\n[[fault]]\nkind = \"drop\"\ntopic = \"synth/b\"\nside = \"receive\"\nreader = \"p\"\n"),
        &[
            "fault[0] \"nan@synth/b\".field: field \"values[13]\": values has 13 elements",
            "fault[1] \"drop@synth/b\".reader: loop \"p\" does not read \"synth/b\"; its readers: c",
        ],
    );
}

#[test]
fn a_bad_loop_parameter_fails_the_loop_with_its_name() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("param");
    let path = dir.join("p.toml");
    // A misspelt parameter is refused before any process starts (the preflight builds every
    // loop in the supervisor): exit 2, no run directory.
    std::fs::write(
        &path,
        format!("{BASE}startup_ms = 200\n[[loop]]\nname = \"p\"\nkind = \"synthetic.producer\"\nrate_hz = 100\nparams = {{ wrk_us = 5 }}\n"),
    )
    .unwrap();
    let runs = dir.join("runs");
    let out = run(&[
        "run",
        path.to_str().unwrap(),
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("loop[0] \"p\".params.wrk_us: kind \"synthetic.producer\" has no such parameter; it takes: work_us, fail_at_release"), "{err}");
    assert!(
        !runs.exists(),
        "a run directory was created for a refused loop set"
    );
    // A loop that fails while running fails the run (exit 1) and is named in its report.
    std::fs::write(
        &path,
        format!("{BASE}startup_ms = 200\n[[loop]]\nname = \"p\"\nkind = \"synthetic.producer\"\nrate_hz = 100\nparams = {{ fail_at_release = 20 }}\n"),
    )
    .unwrap();
    let out = run(&[
        "run",
        path.to_str().unwrap(),
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("loop \"p\": fail_at_release = 20: failing as asked"),
        "{err}"
    );
    let rep = report_of(&out);
    assert!(
        rep.warnings
            .iter()
            .any(|w| w.contains("\"p\"") && w.contains("exited with status")),
        "{:?}",
        rep.warnings
    );
}

#[test]
fn loop_params_are_judged_by_check_before_any_process_starts() {
    // What only the kinds' builders can judge, for every loop at once: a wrong type, an
    // unknown key, a loiter circle tighter than the bank limit allows (1.110), a fillet
    // likewise, L1 given twice.
    let turn = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/fixedwing-turn.toml"
    ))
    .unwrap();
    check_fails_with(
        &turn.replace("lift_ff = true", "lift_ff = true, kp_h = \"fifty\""),
        &["\"autopilot\".params.kp_h: \"fifty\" is not a number; give a number (0 <= kp_h <= 10)"],
    );
    check_fails_with(
        &turn.replace("radius_m = 175.0", "radius_m = 120.0"),
        &["loop \"guidance\".params.radius_m: 120 m: below the smallest radius the bank limit allows at 25 m/s, V^2 / (g tan(bank_max)) = 136.6 m"],
    );
    // The declared ranges and shapes: a bank limit past 80 deg, too many waypoints, a
    // Bryson vector of the wrong length, a turbulence word the plant does not know.
    check_fails_with(
        &turn.replace("bank_max_deg = 25.0", "bank_max_deg = 90.0"),
        &["\"guidance\".params.bank_max_deg: 90.0 deg is out of range; give 0 < bank_max_deg <= 80 deg"],
    );
    let many: Vec<String> = (0..17).map(|i| format!("[{}.0, 0.0]", 100 * i)).collect();
    check_fails_with(
        &turn.replace(
            "waypoints = []",
            &format!("waypoints = [{}]", many.join(", ")),
        ),
        &["\"guidance\".params.waypoints: 17 points: give at most 16"],
    );
    let quad = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/quadrotor.toml"
    ))
    .unwrap();
    check_fails_with(
        &quad.replace("law = \"angle\"", "law = \"quat\""),
        &["\"attitude\".params.law: \"quat\" is not one of: angle, sign, half"],
    );
    check_fails_with(
        &turn.replace(
            "waypoints = []",
            "waypoints = [[0.0, 0.0], [600.0, 0.0], [600.0, 600.0]], fillet_m = 100.0",
        ),
        &["loop \"guidance\".params.fillet_m: 100 m: below the smallest radius"],
    );
    check_fails_with(
        &turn.replace(
            "waypoints = []",
            "waypoints = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]], fillet_m = 150.0",
        ),
        &["loop \"guidance\".params.fillet_m: 150 m: no arc of this radius fits at waypoint 1"],
    );
    check_fails_with(
        &turn.replace("l1_m = 60.0", "l1_m = 60.0, l1_period_s = 20.0"),
        &["params.l1_period_s: give either l1_m or l1_period_s"],
    );
    check_fails_with(
        &turn.replace("lift_ff = true", "lift_ff = true, kp_x = 1.0"),
        &["\"autopilot\".params.kp_x: kind \"fw.autopilot\" has no such parameter"],
    );
}

#[test]
fn check_reports_the_chapters_design_checks() {
    let text = |name: &str| {
        std::fs::read_to_string(format!("{}/configs/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
    };
    let check = |cfg: String, tag: &str| {
        let dir = tmp(tag);
        let path = dir.join("c.toml");
        std::fs::write(&path, cfg).unwrap();
        let out = run(&["check", path.to_str().unwrap()]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    // The shipped missions pass (their gains were chosen for it).
    for name in ["quadrotor.toml", "fixedwing.toml", "fixedwing-lqg.toml"] {
        let out = check(text(name), "dc-ok");
        assert!(
            out.contains("design checks: every inner loop at least 3x faster"),
            "{name}: {out}"
        );
    }
    // Position kp 0.8 against the velocity loop's 2 rad/s: 2.5x, the pair is named.
    let out = check(
        text("quadrotor.toml").replace("kp = 0.65", "kp = 0.8"),
        "dc-pair",
    );
    assert!(out.contains("successive loop closure: loop \"velocity\" (velocity, 2.00 rad/s) is only 2.5x as fast as loop \"position\" (position, 0.80 rad/s)"), "{out}");
    // An attitude loop at 100 Hz with wn = 40: bandwidth 34.8 rad/s above pi x 100 / 10.
    let out = check(
        text("quadrotor.toml")
            .replace("wn = 12.0", "wn = 40.0")
            .replace("rate_hz = 500", "rate_hz = 100"),
        "dc-rate",
    );
    assert!(out.contains("loop \"attitude\": its roll bandwidth 34.84 rad/s is above a tenth of its Nyquist frequency (pi x 100 Hz / 10 = 31.42 rad/s)"), "{out}");
    // The LQG's own checks: with little process noise the estimator is not 2x faster.
    let out = check(
        text("fixedwing-lqg.toml").replace(
            "params = { vehicle = \"aerosonde\" }",
            "params = { vehicle = \"aerosonde\", sigma_w = 0.05 }",
        ),
        "dc-lqg",
    );
    assert!(out.contains("loop \"lqg\": the slowest estimator pole decays 1.05x as fast as the slowest regulator pole"), "{out}");
}

#[test]
fn lockstep_needs_a_master_at_the_base_rate() {
    let dir = tmp("lsbad");
    let path = dir.join("l.toml");
    std::fs::write(
        &path,
        "[run]\nname = \"x\"\nduration_s = 1\nlockstep = true\nlockstep_master = \"slow\"\n[[loop]]\nname = \"slow\"\nkind = \"synthetic.producer\"\nrate_hz = 100\n",
    )
    .unwrap();
    let out = run(&["check", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("run.lockstep_master: loop \"slow\" runs at 100 Hz; the master of simulated time must run at the base rate 1000 Hz"));
}

#[test]
fn doctor_describes_this_machine_and_the_cores_a_set_pins() {
    let out = run(&["doctor"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    // The default set pins its loops on cores 0 and 1.
    for expected in [
        "kernel ",
        "preemption: ",
        "transparent huge pages: ",
        "cores the loop set pins: 0, 1",
    ] {
        assert!(text.contains(expected), "{expected:?} in {text}");
    }
    let out = run(&["doctor", "--json"]);
    let m: flightloop_runtime::machine::Machine = serde_json::from_slice(&out.stdout).unwrap();
    // Every CPU this process may run on is one the machine has.
    assert!(m.cpus >= std::thread::available_parallelism().map_or(1, |n| n.get()));
    assert!(m.cpu_dma_latency.is_some());
    // A config that does not parse is refused with its reason, as by `check`.
    let bad = tmp("doctor").join("bad.toml");
    std::fs::write(&bad, "[run]\nnope = 1\n").unwrap();
    let out = run(&["doctor", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope"));
}
