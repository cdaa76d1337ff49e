//! Simulated time: identical runs, the one-tick hand-over, failures, `sim` against `run --lockstep`.
//! Whole runs of the flightloop binary: real processes over real iceoryx2 shared memory.

mod common;
use common::*;

#[test]
fn lockstep_runs_are_identical_and_hand_over_in_exactly_one_tick() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/plant-lockstep.toml");
    let mut trajs = vec![];
    for i in 0..2 {
        let runs = tmp(&format!("lockstep{i}"));
        let rep = run_report(&["run", cfg, "--runs-dir", runs.to_str().unwrap(), "--json"]);
        assert!(rep.lockstep && !rep.deadlines_met);
        let plant = loop_of(&rep, "plant");
        let hold = loop_of(&rep, "hold");
        // Every tick of 5 s at 1 kHz, every 250 Hz release: simulated time loses nothing.
        assert_eq!((plant.releases, plant.skipped), (5000, 0));
        assert_eq!((hold.releases, hold.skipped), (1250, 0));
        // A command computed at tick k from state(k) is applied over [k, k+1): end-to-end is
        // one plant period for every command (3 significant digits of the histogram).
        let e2e = &plant.histograms["end_to_end"];
        assert_eq!(
            e2e.count as u64,
            hold.releases - 1,
            "the first release has no state yet"
        );
        assert!(
            (e2e.min as f64 - 1e6).abs() <= 1e3 && (e2e.max as f64 - 1e6).abs() <= 1e3,
            "{e2e:?}"
        );
        trajs.push(trajectory(&only_run_dir(&runs)));
    }
    assert_eq!(trajs[0], trajs[1], "two lockstep runs differ");
    // Deadlines are not evaluated in simulated time: none is counted or listed as missed,
    // and `check --from` refuses the run as a source of execution times.
    let runs = tmp("lockstep0");
    let rep = run_report(&["run", cfg, "--runs-dir", runs.to_str().unwrap(), "--json"]);
    assert!(rep.loops.iter().all(|l| l.deadline_misses == 0));
    let md = flightloop_runtime::report::render_markdown(&rep);
    assert!(
        md.contains("deadlines are not evaluated") && !md.contains("missed the"),
        "{md}"
    );
    let out = run(&[
        "check",
        cfg,
        "--from",
        only_run_dir(&runs).to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("a lockstep run; its execution times are wall-clock costs"));
    // The trajectory is not trivial: the PD climbs from 10 m toward 12 m in the wind.
    let rows: Vec<Vec<f64>> = trajs[0]
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 5000);
    let alt_end = -rows.last().unwrap()[3];
    assert!(alt_end > 11.0 && alt_end < 12.5, "{alt_end}");
    assert!(rows.last().unwrap()[1] > 0.5, "the wind pushes it north");
}

/// Lockstep processes start together at a barrier once all have set up their ports, not
/// after the real-time start-up time: with a minute of `run.startup_ms` the whole run is over
/// before the epoch it would have waited for (an order of events on one clock, not a
/// duration).
#[test]
fn lockstep_starts_at_the_barrier_not_after_the_start_up_time() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("lsbarrier");
    let path = dir.join("b.toml");
    let cfg = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/plant-lockstep.toml"
    ))
    .unwrap()
    .replace("[run]", "[run]\nstartup_ms = 60000");
    assert!(cfg.contains("startup_ms = 60000"), "{cfg}");
    std::fs::write(&path, cfg).unwrap();
    let runs = dir.join("runs");
    let rep = run_report(&[
        "run",
        path.to_str().unwrap(),
        "--duration",
        "2",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    let ended_ns = flightloop_runtime::clock::now_ns();
    let run_dir = only_run_dir(&runs);
    let epoch: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run_dir.join(flightloop_runtime::run_dir::EPOCH)).unwrap(),
    )
    .unwrap();
    assert!(
        ended_ns < epoch["epoch_ns"].as_u64().unwrap(),
        "the lockstep run waited for the real-time epoch"
    );
    let plant = loop_of(&rep, "plant");
    assert_eq!((plant.releases, plant.skipped), (2000, 0));
    // Every loop's first release is at simulated time 0, and the bells are gone.
    for l in &rep.loops {
        assert_eq!(l.instance_starts_s, vec![0.0], "{}", l.name);
    }
    assert!(!run_dir
        .join(flightloop_runtime::run_dir::LOCKSTEP_BELLS)
        .exists());
}

#[test]
fn a_loop_that_fails_in_lockstep_ends_the_run() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("lsfail");
    let path = dir.join("f.toml");
    let cfg = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/plant-lockstep.toml"
    ))
    .unwrap()
        + "\n[[loop]]\nname = \"boom\"\nkind = \"synthetic.producer\"\nrate_hz = 250\nparams = { fail_at_release = 300 }\n";
    std::fs::write(&path, cfg).unwrap();
    let mut child = Command::new(exe())
        .args([
            "run",
            path.to_str().unwrap(),
            "--runs-dir",
            dir.join("runs").to_str().unwrap(),
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Liveness, not timing: without the stop the plant would wait for the dead loop's
    // acknowledgements until the supervisor's wall limit (an hour).
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("the lockstep run did not end after a loop failed");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("loop \"boom\": fail_at_release = 300"),
        "{err}"
    );
    // The one-thread executor ends the set there too: the failed loop's summary names its
    // error, the others stopped after its tick, and the report has every loop.
    let out = run(&[
        "sim",
        path.to_str().unwrap(),
        "--runs-dir",
        dir.join("sim").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let rep = report_of(&out);
    let exits: Vec<(&str, &str, u64)> = rep
        .loops
        .iter()
        .map(|l| (l.name.as_str(), l.exit.as_str(), l.releases))
        .collect();
    assert_eq!(
        exits,
        [
            ("plant", "signal", 1200),
            ("hold", "signal", 301),
            (
                "boom",
                "error: loop \"boom\": fail_at_release = 300: failing as asked",
                300
            )
        ]
    );
    assert!(rep
        .process_events
        .iter()
        .any(|e| e.loop_name == "boom" && e.failure));
}

#[test]
fn sim_in_one_process_gives_the_lockstep_trajectory_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/quadrotor.toml");
    let a = tmp("sim-ls");
    run_report(&[
        "run",
        cfg,
        "--lockstep",
        "--duration",
        "10",
        "--runs-dir",
        a.to_str().unwrap(),
        "--json",
    ]);
    let b = tmp("sim-sim");
    let rep = run_report(&[
        "sim",
        cfg,
        "--duration",
        "10",
        "--runs-dir",
        b.to_str().unwrap(),
        "--json",
    ]);
    assert!(rep.lockstep);
    assert!(
        rep.loops.iter().all(|l| l.exit == "end"),
        "{:?}",
        rep.loops.iter().map(|l| &l.exit).collect::<Vec<_>>()
    );
    let (ta, tb) = (trajectory(&only_run_dir(&a)), trajectory(&only_run_dir(&b)));
    assert_eq!(ta.lines().count(), 10_001);
    assert!(ta == tb, "sim and lockstep trajectories differ");
}

#[test]
fn lockstep_stays_bit_identical_under_every_topic_fault_scenario() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Faults are keyed to simulated time, sequence numbers and seeds; a sample a fault holds
    // back takes the tick it is sent in, held samples keep their arrival order and lockstep
    // buffers hold all a reader's period brings: nothing depends on which process ran first.
    // Before: order.toml gave 3 trajectories in 4 runs, chaos.toml the record loop's
    // reorder count 6, 7 or 14. Each scenario twice, long enough for all its windows.
    for (scenario, duration) in [
        ("loss", "16"),
        ("delay", "12"),
        ("order", "11"),
        ("stale", "8"),
        ("corruption", "12"),
        ("sensor", "50"),
        ("actuator", "41"),
        ("chaos", "13"),
        ("receive", "13"),
    ] {
        let faults = format!(
            "{}/configs/faults/{scenario}.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let mut seen = vec![];
        for i in 0..2 {
            let (rep, dir) = lockstep_run_tagged(
                "quadrotor.toml",
                &format!("det-{scenario}-{i}"),
                &["--duration", duration, "--faults", &faults],
            );
            seen.push((trajectory(&dir), lockstep_signature(&rep), ledger(&dir)));
        }
        // And the one-thread executor: the same flight, detections and ledger.
        let (rep, dir) = sim_run_tagged(
            "quadrotor.toml",
            &format!("det-{scenario}-sim"),
            &["--duration", duration, "--faults", &faults],
        );
        seen.push((trajectory(&dir), lockstep_signature(&rep), ledger(&dir)));
        assert!(
            seen[0].0 == seen[1].0,
            "{scenario}: two lockstep runs flew different trajectories"
        );
        assert_eq!(
            seen[0].1, seen[1].1,
            "{scenario}: two lockstep runs detected differently"
        );
        assert!(
            seen[0].0 == seen[2].0,
            "{scenario}: sim flew another trajectory than run --lockstep"
        );
        assert_eq!(
            seen[0].1, seen[2].1,
            "{scenario}: sim detected differently from run --lockstep"
        );
        assert_eq!(
            seen[0].2, seen[2].2,
            "{scenario}: sim's fault ledger is not run --lockstep's"
        );
    }
}

/// The run's fault ledger (empty without one).
fn ledger(run_dir: &Path) -> String {
    std::fs::read_to_string(run_dir.join("ledger.csv")).unwrap_or_default()
}

#[test]
fn a_slow_fault_slows_the_same_releases_in_sim_as_in_run_lockstep() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // 0.2 ms more per release of the position loop (50 Hz) for 1 s from 2 s: 50 releases,
    // in simulated time, by either executor (the law wrapped the same way in both).
    let dir = tmp("slow-sim");
    let faults = dir.join("slow.toml");
    std::fs::write(
        &faults,
        "[[fault]]\nname = \"position-slow\"\nkind = \"slow\"\ntarget = \"position\"\nstart_s = 2.0\nduration_s = 1.0\nextra_us = 200\n",
    )
    .unwrap();
    let extra = ["--duration", "4", "--faults", faults.to_str().unwrap()];
    let (a, _) = lockstep_run_tagged("quadrotor.toml", "slow-ls", &extra);
    let (b, _) = sim_run_tagged("quadrotor.toml", "slow-sim-run", &extra);
    let slowed = |r: &Report| loop_of(r, "position").counters["fault.releases_slowed"];
    assert_eq!(slowed(&a), 50.0);
    assert_eq!(slowed(&b), 50.0);
    assert_eq!(lockstep_signature(&a), lockstep_signature(&b));
}

#[test]
fn sim_in_one_thread_flies_every_shipped_config_as_run_lockstep_does() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/configs");
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    // two-quads.toml is split over two hosts: `run --lockstep` of it needs both hosts'
    // supervisors and the Zenoh bridges (tests/zenoh.rs flies it).
    names.retain(|n| n != "two-quads.toml");
    assert!(names.len() >= 13, "{names:?}");
    for name in &names {
        let extra = ["--duration", "10"];
        let (a, da) = lockstep_run_tagged(name, &format!("every-{name}-ls"), &extra);
        let (b, db) = sim_run_tagged(name, &format!("every-{name}-sim"), &extra);
        assert!(
            b.loops.iter().all(|l| l.exit == "end"),
            "{name}: {:?}",
            b.loops.iter().map(|l| &l.exit).collect::<Vec<_>>()
        );
        // A set without a plant (synthetic.toml) flies no trajectory: its loops' figures
        // below are what is compared.
        let traj = |d: &Path| std::fs::read_to_string(d.join("trajectory.csv")).ok();
        let ta = traj(&da);
        let has_plant = a.loops.iter().any(|l| l.kind == "plant");
        assert_eq!(ta.is_some(), has_plant, "{name}: trajectory.csv");
        assert!(ta == traj(&db), "{name}: sim flew another trajectory");
        assert_eq!(
            lockstep_signature(&a),
            lockstep_signature(&b),
            "{name}: sim's loops saw otherwise"
        );
    }
}
