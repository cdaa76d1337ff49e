//! Real-time runs as processes: counts, kills, signals, a dead supervisor, locked-out shared memory, data-triggered and phase-aligned releases, overruns.
//! Whole runs of the flightloop binary: real processes over real iceoryx2 shared memory.

mod common;
use common::*;

#[test]
fn synthetic_set_runs_and_counts_add_up() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("synthetic");
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/synthetic.toml");
    let rep = run_report(&[
        "run",
        cfg,
        "--duration",
        "3",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    let run_dir = only_run_dir(&runs);
    for f in ["report.json", "report.md", "config.toml"] {
        assert!(run_dir.join(f).exists(), "{f} missing");
    }
    assert_eq!(rep.loops.len(), 3);
    for (name, rate) in [("producer", 1000u64), ("relay", 500), ("consumer", 100)] {
        let l = loop_of(&rep, name);
        // The grid has exactly duration x rate releases; each is executed or counted skipped.
        assert_eq!(l.expected_releases, 3 * rate, "{name}");
        assert_eq!(l.releases + l.skipped, l.expected_releases, "{name}");
        assert!(l.releases > 0, "{name}");
        // Every release of the grid is in the lateness histogram (skipped ones with the
        // lateness they would have had), the executed ones alone in its uncorrected twin.
        assert_eq!(l.wakeup_lateness_ns.count, l.expected_releases, "{name}");
        assert_eq!(l.response_ns.count, l.expected_releases, "{name}");
        assert_eq!(l.wakeup_lateness_executed_ns.count, l.releases, "{name}");
        assert_eq!(l.instances, 1);
        assert_eq!(l.exit, "end");
        // The release phase never reached malloc.
        assert_eq!(l.counters["heap_allocs_in_releases"], 0.0, "{name}");
        // Pinned where the config says (this machine has the cores the config names).
        assert_eq!(l.rt.core, Some(if name == "producer" { 0 } else { 1 }));
    }
    // Sequence accounting, from the loops' own files.
    let producer = &summaries(&run_dir, "producer")[0];
    let relay = &summaries(&run_dir, "relay")[0];
    let consumer = &summaries(&run_dir, "consumer")[0];
    let published = producer.outputs[0].published;
    assert_eq!(published, producer.releases, "one sample per release");
    let input = &relay.inputs[0];
    assert_eq!((input.duplicates, input.reordered), (0, 0));
    // The relay's queue (64 deep) holds every sample across host stalls of up to 64 ms;
    // whatever it missed is counted: seen + gaps spans first..last exactly.
    assert_eq!(
        input.first_seq, 1,
        "the relay saw the producer's first sample"
    );
    assert_eq!(
        input.received + input.gaps,
        input.last_seq - input.first_seq + 1
    );
    assert!(input.last_seq <= published);
    // Samples published after the relay's last read: at most a few periods' worth.
    assert!(
        published - input.last_seq <= 50,
        "{} vs {}",
        published,
        input.last_seq
    );
    // The consumer reads the newest of a 500 Hz topic at 100 Hz: it sees a fraction and
    // books the rest as gaps, exactly.
    let c = &consumer.inputs[0];
    assert_eq!((c.duplicates, c.reordered), (0, 0));
    assert_eq!(c.received + c.gaps, c.last_seq - c.first_seq + 1);
    assert!(
        c.gaps > c.received,
        "latest-value sampling skips most relay samples"
    );
    // Those it skips were replaced by newer ones between its reads (about 4 of every 5): they
    // are superseded, apart from anything a read should have had (lost).
    assert_eq!(c.superseded + c.lost, c.gaps);
    // No fault swallowed any: none is lost, however the host delayed a publisher between
    // its stamp and its send (a clean realtime run once booked 7 lost states here).
    assert_eq!(c.lost, 0, "{c:?}");
    // (At 500 Hz against 100 Hz that is 4 per read; a relay slowed by this host's stalls
    // gives fewer: 2.8 per read once, when it published 1119 of about 1500. The bound is 2.)
    assert!(c.superseded >= 2 * c.received, "{c:?}");
    assert!(c.last_seq <= relay.outputs[0].published);
    // The machine's facts at the run's start are in the report (what `doctor` shows).
    let m = rep.machine.as_ref().expect("the report's machine section");
    assert!(m.cpus >= 2 && !m.preemption.is_empty(), "{m:?}");
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(
        md.contains("## Machine") && md.contains("preemption: "),
        "{md}"
    );
    // The report re-renders from the run directory.
    let again = run(&["report", run_dir.to_str().unwrap(), "--json"]);
    assert!(again.status.success());
    assert_eq!(report_of(&again), rep);
}

#[test]
fn a_killed_child_is_reported_and_the_next_run_starts_cleanly() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("kill");
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/synthetic.toml");
    let child = Command::new(exe())
        .args([
            "run",
            cfg,
            "--duration",
            "4",
            "--runs-dir",
            runs.to_str().unwrap(),
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the supervisor to list its children, then SIGKILL the relay mid-run.
    let start = Instant::now();
    let pids_path = loop {
        if let Ok(mut rd) = std::fs::read_dir(&runs) {
            if let Some(Ok(e)) = rd.next() {
                let p = e.path().join("pids.json");
                if p.exists() {
                    break p;
                }
            }
        }
        assert!(start.elapsed() < Duration::from_secs(20), "no pids.json");
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(2000));
    let pids: Vec<(String, u32)> =
        serde_json::from_str(&std::fs::read_to_string(&pids_path).unwrap()).unwrap();
    let relay_pid = pids.iter().find(|(n, _)| n == "relay").unwrap().1;
    unsafe { libc::kill(relay_pid as i32, libc::SIGKILL) };
    let out = child.wait_with_output().unwrap();
    // A failed loop makes the run fail.
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report_of(&out);
    let ev = rep
        .process_events
        .iter()
        .find(|e| e.loop_name == "relay")
        .unwrap();
    assert!(ev.failure && ev.what.contains("SIGKILL"), "{ev:?}");
    assert!(ev.t_s > 0.5 && ev.t_s < 4.0, "{ev:?}");
    assert!(!rep.deadlines_met);
    assert!(
        rep.warnings
            .iter()
            .any(|w| w.contains("relay") && w.contains("SIGKILL")),
        "{:?}",
        rep.warnings
    );
    // The consumer lived on and saw its input go stale once the relay was gone.
    let consumer = loop_of(&rep, "consumer");
    assert_eq!(consumer.exit, "end");
    assert!(consumer.inputs[0].stale > 0);
    // The killed process's shared memory was cleaned: no dead node is left.
    assert_eq!(flightloop_runtime::bus::dead_node_count(), 0);
    // And the next run starts and ends cleanly.
    let runs2 = tmp("after-kill");
    let rep = run_report(&[
        "run",
        cfg,
        "--duration",
        "1",
        "--runs-dir",
        runs2.to_str().unwrap(),
        "--json",
    ]);
    assert!(rep.process_events.iter().all(|e| !e.failure));
    assert!(rep.loops.iter().all(|l| l.releases > 0 && l.exit == "end"));
}

/// The synthetic set with its relay triggered by the producer's samples, at `relay_hz`.
fn data_triggered_relay(tag: &str, relay_hz: u32) -> flightloop_runtime::report::LoopReport {
    let dir = tmp(tag);
    let path = dir.join("d.toml");
    let cfg = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/synthetic.toml"
    ))
    .unwrap()
    .replace(
        "kind = \"synthetic.relay\"\nrate_hz = 500",
        &format!("kind = \"synthetic.relay\"\nrate_hz = {relay_hz}\ntrigger = \"in\""),
    );
    assert!(cfg.contains("trigger = \"in\""));
    std::fs::write(&path, cfg).unwrap();
    let rep = run_report(&[
        "run",
        path.to_str().unwrap(),
        "--duration",
        "2",
        "--runs-dir",
        dir.join("runs").to_str().unwrap(),
        "--json",
    ]);
    let relay = loop_of(&rep, "relay").clone();
    let producer = loop_of(&rep, "producer");
    assert_eq!(relay.trigger, "data");
    // Every slot of the relay's grid is released by a trigger sample or booked as skipped,
    // and the histograms hold every slot (skipped ones with their lateness).
    assert_eq!(relay.releases + relay.skipped, relay.expected_releases);
    assert_eq!(relay.wakeup_lateness_ns.count, relay.expected_releases);
    assert_eq!(relay.wakeup_lateness_executed_ns.count, relay.releases);
    // At most one release per trigger sample.
    assert!(relay.releases <= producer.releases);
    // A release is timed from its trigger sample's publish stamp, not from the wake-up: a
    // release woken after its sample was published has a lateness (wake-up minus release)
    // above zero. Timed from the wake-up every one would be 0. (A sample published between
    // the wake-up and the read falls back to the wake-up, hence the median.)
    assert!(
        relay.wakeup_lateness_executed_ns.p50 > 0,
        "{:?}",
        relay.wakeup_lateness_executed_ns
    );
    let input = &relay.inputs[0];
    assert_eq!(input.first_seq, 1);
    assert_eq!(
        input.received + input.gaps,
        input.last_seq - input.first_seq + 1
    );
    relay
}

#[test]
fn a_data_triggered_loop_wakes_on_its_input_at_its_own_rate() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // 500 Hz on a 1 kHz trigger: one release per 2 ms slot, the grid's count (2 s x 500),
    // not one per sample (the relay's input then reads every other sample: superseded).
    // (`data_triggered_relay` checks releases + skipped = the grid: a loop released by every
    // sample would overrun it.) A slot whose sample came late on this shared host is
    // skipped, so the bounds leave a quarter of the slots to the host at 500 Hz, and at 1 kHz
    // ask a tenth more than the 500 Hz grid could ever give (1000): CI saw 1703 of 2000 once,
    // and 1420 once when the bound was 1500.
    let relay = data_triggered_relay("data500", 500);
    assert_eq!(relay.expected_releases, 1000);
    assert!(relay.releases > 750, "{}", relay.releases);
    // 1 kHz on a 1 kHz trigger: every sample releases it.
    let relay = data_triggered_relay("data1000", 1000);
    assert_eq!(relay.expected_releases, 2000);
    assert!(relay.releases > 1100, "{}", relay.releases);
}

#[test]
fn ctrl_c_stops_every_loop_and_stats_snapshots_flow_meanwhile() {
    use flightloop_runtime::bus::{Bus, Qos};
    use flightloop_runtime::msg::LoopStatsSnapshot;
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("sigint");
    let child = Command::new(exe())
        .args([
            "run",
            "--duration",
            "30",
            "--runs-dir",
            runs.to_str().unwrap(),
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let run_dir = started_run_dir(&runs);
    let run_id = run_dir.file_name().unwrap().to_string_lossy().to_string();
    let bus = Bus::new(&run_id, "observer").unwrap();
    let mut stats = bus
        .subscriber::<LoopStatsSnapshot>("stats/plant", Qos::latest(), u64::MAX)
        .unwrap();
    let mut seen: Vec<u64> = vec![];
    while seen.len() < 3 && start.elapsed() < Duration::from_secs(20) {
        if let Some(r) = stats.latest(flightloop_runtime::clock::now_ns()).unwrap() {
            if r.fresh {
                seen.push(r.sample.releases);
            }
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    assert!(seen.len() >= 3, "snapshots: {seen:?}");
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    drop(stats);
    drop(bus);
    let pids: Vec<(String, u32)> =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("pids.json")).unwrap()).unwrap();
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    assert!(
        start.elapsed() < Duration::from_secs(25),
        "did not stop on SIGINT"
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report_of(&out);
    assert!(rep.interrupted);
    assert!(
        rep.loops
            .iter()
            .all(|l| l.exit == "signal" && l.releases > 0),
        "{:?}",
        rep.loops
    );
    // No orphans: every child is gone.
    for (_, pid) in pids {
        assert_ne!(
            unsafe { libc::kill(pid as i32, 0) },
            0,
            "child {pid} still alive"
        );
    }
    assert_eq!(flightloop_runtime::bus::dead_node_count(), 0);
}

#[test]
fn a_run_survives_its_supervisor_and_report_rebuilds_it() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("supkill");
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/synthetic.toml");
    let mut child = Command::new(exe())
        .args([
            "run",
            cfg,
            "--duration",
            "60",
            "--runs-dir",
            runs.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let run_dir = started_run_dir(&runs);
    // Past the 500 ms start-up: every loop is releasing.
    std::thread::sleep(Duration::from_millis(1500));
    let pids: Vec<(String, u32)> =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("pids.json")).unwrap()).unwrap();
    assert_eq!(pids.len(), 3);
    child.kill().unwrap(); // SIGKILL: no cleanup, no report
    child.wait().unwrap();
    let killed = Instant::now();
    // The loops stop on their own (PR_SET_PDEATHSIG, then their stop path): bounded well
    // inside the 58 s the run had left, so they stopped because the supervisor died.
    while !pids.iter().all(|(_, p)| ended(*p)) {
        assert!(
            killed.elapsed() < Duration::from_secs(20),
            "loops still running 20 s after their supervisor was killed: {pids:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!run_dir.join("report.json").exists());
    // `report` rebuilds what the loops left, marked as recovered, with the verdict withheld.
    let out = run(&["report", run_dir.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("rebuilt the report"));
    let rep = report_of(&out);
    assert!(rep.recovered && rep.interrupted && !rep.deadlines_met);
    assert!(
        rep.warnings.iter().any(|w| w.starts_with("recovered:")),
        "{:?}",
        rep.warnings
    );
    assert_eq!(rep.loops.len(), 3);
    for l in &rep.loops {
        assert!(
            l.releases > 0,
            "{}: no releases in the recovered summary",
            l.name
        );
        // Every release of the grid is in its histograms (the .hlog was read back).
        assert_eq!(l.response_ns.count, l.expected_releases, "{}", l.name);
        assert_eq!(l.response_executed_ns.count, l.releases, "{}", l.name);
    }
    let written: Report =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("report.json")).unwrap())
            .unwrap();
    assert_eq!(written, rep);
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(
        md.contains("withheld: recovered after the supervisor died"),
        "{md}"
    );
    // Nothing of the run is left in shared memory once `report` has cleaned up after it.
    assert_eq!(flightloop_runtime::bus::dead_node_count(), 0);
    // A report that exists is re-rendered as it is, not rebuilt.
    let again = run(&["report", run_dir.to_str().unwrap(), "--json"]);
    assert!(again.status.success() && !String::from_utf8_lossy(&again.stderr).contains("rebuilt"));
}

#[test]
fn a_user_locked_out_of_iceoryx2s_directory_is_told_why_and_what_to_do() {
    use std::os::unix::fs::PermissionsExt;
    use std::os::unix::process::CommandExt;
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    if unsafe { libc::getuid() } != 0 {
        eprintln!("skipped: needs root to create the situation (a root-owned iceoryx2 directory and a second user)");
        return;
    }
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/synthetic.toml");
    // As root: iceoryx2's directory exists and belongs to root.
    assert!(run(&["check", cfg]).status.success());
    let root = std::path::Path::new("/tmp/iceoryx2");
    let mode = std::fs::metadata(root).unwrap().permissions().mode();
    if mode & 0o002 != 0 {
        eprintln!(
            "skipped: {} is world-writable here (mode {mode:o})",
            root.display()
        );
        return;
    }
    let out = unsafe {
        Command::new(exe())
            .args(["check", cfg])
            .pre_exec(|| {
                if libc::setgid(65534) != 0 || libc::setuid(65534) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            })
            .output()
            .unwrap()
    };
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("iceoryx2's directory /tmp/iceoryx2")
            && err.contains("belongs to uid 0")
            && err.contains("this user (uid 65534) cannot write it")
            && err.contains("rm -rf"),
        "{err}"
    );
}

#[test]
fn the_plant_closes_a_loop_and_measures_end_to_end_latency() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("plant");
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/plant-hover.toml");
    let rep = run_report(&[
        "run",
        cfg,
        "--duration",
        "2",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    let plant = loop_of(&rep, "plant");
    let hold = loop_of(&rep, "hold");
    let e2e = &plant.histograms["end_to_end"];
    // Every applied command has an end-to-end latency, and every command was applied once.
    assert_eq!(e2e.count as f64, plant.counters["commands_applied"]);
    assert!(e2e.count > 0);
    assert_eq!(plant.counters["commands_rejected"], 0.0);
    assert!(plant.counters["commands_applied"] <= hold.releases as f64);
    // A command answers a state that is at least one plant step old when it is applied.
    assert!(e2e.min > 0);
    assert_eq!(plant.counters["heap_allocs_in_releases"], 0.0);
    // Trim inputs hold the x500's hover (10 m) open loop over 2 s to well within a metre.
    assert!(
        (plant.counters["altitude_m"] - 10.0).abs() < 1.0,
        "{:?}",
        plant.counters
    );
}

#[test]
fn phase_auto_sets_the_phase_from_the_warm_up_response_time() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("phase-auto");
    let hover = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/plant-hover.toml"
    ))
    .unwrap();
    let cfg = runs.join("auto.toml");
    std::fs::write(
        &cfg,
        format!("{hover}\n[[loop]]\nname = \"probe\"\nkind = \"probe.state\"\nrate_hz = 500\ncore = 1\nphase = \"auto\"\n"),
    )
    .unwrap();
    let rep = run_report(&[
        "run",
        cfg.to_str().unwrap(),
        "--duration",
        "1",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    // The warm-up ran first, in its own directory; its plant response p99 gives the phase.
    let warm_dir = only_run_dir(&runs.join("warmup"));
    let warm: Report =
        serde_json::from_str(&std::fs::read_to_string(warm_dir.join("report.json")).unwrap())
            .unwrap();
    let plant = loop_of(&warm, "plant");
    assert_eq!(rep.auto_phases.len(), 1, "{:?}", rep.auto_phases);
    let a = &rep.auto_phases[0];
    assert_eq!(
        (a.loop_name.as_str(), a.producer.as_str()),
        ("probe", "plant")
    );
    let expect_ns = (plant.response_ns.p99 + flightloop_runtime::phase::MARGIN_NS) % 2_000_000;
    assert_eq!(a.phase_us, expect_ns / 1000);
    // And the probe ran with it: the run directory's config carries the chosen phase.
    let run_dir = std::fs::read_dir(&runs)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.is_dir() && !p.ends_with("warmup"))
        .unwrap();
    let set: flightloop_runtime::config::LoopSet =
        toml::from_str(&std::fs::read_to_string(run_dir.join("config.toml")).unwrap()).unwrap();
    let probe = set.loops.iter().find(|l| l.name == "probe").unwrap();
    assert_eq!((probe.phase_us, probe.phase.as_deref()), (a.phase_us, None));
}

#[test]
fn an_overrunning_loop_keeps_every_release_in_its_histograms() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // The 1 kHz producer made 1.5 ms slower per release for 1 s: it overruns and skips
    // releases. None may vanish from the timing evidence (coordinated omission): every
    // release of the grid is in wake-up lateness and response, each skipped one with at
    // least a period of lateness.
    let dir = tmp("co");
    let faults = dir.join("slow.toml");
    std::fs::write(
        &faults,
        "[[fault]]\nname = \"slow\"\nkind = \"slow\"\ntarget = \"producer\"\nstart_s = 1.0\nduration_s = 1.0\nextra_us = 1500\n",
    )
    .unwrap();
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/synthetic.toml");
    let runs = dir.join("runs");
    let rep = report_of(&run(&[
        "run",
        cfg,
        "--duration",
        "3",
        "--faults",
        faults.to_str().unwrap(),
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]));
    let p = loop_of(&rep, "producer");
    assert_eq!(p.expected_releases, 3000);
    // A release that takes 2.5 ms at a 1 ms period: about half the slow second's releases
    // are skipped (host noise moves the exact number).
    assert!(p.skipped > 100, "skipped {}", p.skipped);
    assert_eq!(p.releases + p.skipped, p.expected_releases);
    assert_eq!(p.wakeup_lateness_ns.count, p.expected_releases);
    assert_eq!(p.response_ns.count, p.expected_releases);
    assert_eq!(p.wakeup_lateness_executed_ns.count, p.releases);
    // The skipped releases are at least a period late each, so the corrected tail is at a
    // period or more wherever the skipped share exceeds the percentile's tail share.
    let period = 1_000_000;
    if p.skipped * 100 > p.expected_releases {
        assert!(
            p.wakeup_lateness_ns.p99 >= period,
            "{:?}",
            p.wakeup_lateness_ns
        );
    }
    assert!(p.wakeup_lateness_ns.max >= p.wakeup_lateness_executed_ns.max);
    // Each skipped release also missed its deadline (its lateness alone exceeds the period).
    assert!(
        p.deadline_misses >= p.skipped,
        "{} misses, {} skipped",
        p.deadline_misses,
        p.skipped
    );
    // The slow fault is booked as carried out, on the releases it slowed, from its start: the
    // executed releases of its 1 s window (the skipped ones did not run).
    let f = rep
        .faults
        .iter()
        .find(|f| f.name == "slow")
        .expect("the slow fault in the report");
    assert!(f.injected > 100 && f.injected <= 1000, "{f:?}");
    assert!(
        f.verdict.contains("releases slowed by 1500 us from 1.0"),
        "{}",
        f.verdict
    );
}
