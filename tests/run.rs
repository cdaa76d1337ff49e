//! Whole runs of the flightloop binary: real processes over real iceoryx2 shared memory.
//! The tests of this file share the machine's two cores, so they run one at a time.

use flightloop_runtime::report::Report;
use flightloop_runtime::stats::LoopSummary;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());

fn exe() -> &'static str {
    flightloop_runtime::bus::quiet_iceoryx2();
    env!("CARGO_BIN_EXE_flightloop")
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fl-it-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn only_run_dir(runs: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

fn summaries(run_dir: &Path, name: &str) -> Vec<LoopSummary> {
    std::fs::read_dir(run_dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let f = p.file_name().unwrap().to_string_lossy().to_string();
            f.starts_with(&format!("{name}.")) && f.ends_with(".json")
        })
        .map(|p| serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap())
        .collect()
}

fn run(args: &[&str]) -> Output {
    Command::new(exe()).args(args).output().unwrap()
}

/// Runs flightloop, requires success and returns the JSON report.
fn run_report(args: &[&str]) -> Report {
    let out = run(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    report_of(&out)
}

fn report_of(out: &Output) -> Report {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "no JSON report ({e}); stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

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
    assert!(c.superseded >= 3 * c.received, "{c:?}");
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

fn check_fails_with(config: &str, expected: &[&str]) {
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = tmp(&format!("bad{n}"));
    let path = dir.join("bad.toml");
    std::fs::write(&path, config).unwrap();
    let out = run(&["check", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    for e in expected {
        assert!(err.contains(e), "expected {e:?} in:\n{err}");
    }
    // `run` refuses the same config before spawning anything.
    let out = run(&[
        "run",
        path.to_str().unwrap(),
        "--runs-dir",
        dir.join("runs").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        !dir.join("runs").exists(),
        "a run directory was created for an invalid config"
    );
}

const BASE: &str = "[run]\nname = \"bad\"\nduration_s = 1\n";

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
    let relay = data_triggered_relay("data500", 500);
    assert_eq!(relay.expected_releases, 1000);
    assert!(relay.releases > 900, "{}", relay.releases);
    // 1 kHz on a 1 kHz trigger: every sample releases it.
    let relay = data_triggered_relay("data1000", 1000);
    assert_eq!(relay.expected_releases, 2000);
    assert!(relay.releases > 1800, "{}", relay.releases);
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

/// The run directory under `runs` once its supervisor has started the loops (pids.json).
fn started_run_dir(runs: &Path) -> PathBuf {
    let start = Instant::now();
    loop {
        if let Some(Ok(e)) = std::fs::read_dir(runs).ok().and_then(|mut r| r.next()) {
            if e.path().join("pids.json").exists() {
                return e.path();
            }
        }
        assert!(start.elapsed() < Duration::from_secs(20), "no pids.json");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Whether process `pid` has ended (gone, or a zombie nobody reaped yet).
fn ended(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(s) => s
            .rsplit_once(')')
            .map(|(_, rest)| rest.trim_start().starts_with('Z'))
            .unwrap_or(true),
    }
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

fn trajectory(run_dir: &Path) -> String {
    std::fs::read_to_string(run_dir.join("trajectory.csv")).unwrap()
}

/// The plant's trajectory as rows (t, pn, pe, pd, vn, ve, vd, q0, qx, qy, qz, p, q, r).
fn trajectory_rows(run_dir: &Path) -> Vec<Vec<f64>> {
    trajectory(run_dir)
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// Runs `configs/<name>` in lockstep into a fresh runs directory: its report and run dir.
fn lockstep_run(name: &str, extra: &[&str]) -> (Report, PathBuf) {
    lockstep_run_tagged(name, name, extra)
}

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
fn the_quadrotor_mission_in_lockstep_reaches_every_waypoint() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, run_dir) = lockstep_run("quadrotor.toml", &[]);
    let pos = loop_of(&rep, "position");
    let n = pos.counters["waypoints"] as usize;
    assert_eq!(n, 5);
    assert_eq!(
        pos.counters["active_waypoint"] as usize,
        n - 1,
        "did not get to the last waypoint"
    );
    for i in 0..n {
        let d = pos.counters[&format!("closest_m.{i:02}")];
        assert!(d < 1.0, "waypoint {i}: closest approach {d} m");
    }
    // Distance to the planned segment, measured by the position loop every release: the
    // legs are flown at 3 m/s with 0.4 m acceptance, so the corners are cut by well under
    // 1.5 m and the error is mostly a fraction of a metre.
    let track = rep
        .tracking
        .iter()
        .find(|t| t.loop_name == "position" && t.name == "path_error_m")
        .expect("the position loop reports its path error");
    assert!(
        track.samples + 2 >= pos.releases && track.samples <= pos.releases,
        "one per release with a state: {track:?}"
    );
    assert!(track.rms < 0.5 && track.max < 1.5, "{track:?}");
    // The state / setpoint log: one row per recorder release, its state the plant's own.
    let log = std::fs::read_to_string(run_dir.join("log.csv")).unwrap();
    let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
    assert_eq!(header[..4], ["t_s", "pn", "pe", "pd"]);
    let rows: Vec<Vec<String>> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    assert!((rows.len() as i64 - 3000).abs() <= 1, "{} rows", rows.len());
    let traj = trajectory_rows(&run_dir);
    for row in rows.iter().step_by(250) {
        let t: f64 = row[0].parse().unwrap();
        let x = traj
            .iter()
            .find(|r| (r[0] - t).abs() < 1e-9)
            .expect("the logged state is one the plant published");
        for c in 1..4 {
            assert_eq!(row[c].parse::<f64>().unwrap(), x[c], "t {t} column {c}");
        }
        assert!(!row[24].is_empty(), "actuator columns filled");
    }
    for p in [
        "plot_top.png",
        "plot_altitude.png",
        "plot_attitude.png",
        "plot_tracking.png",
        "plot_latency.png",
        "plot_timeline.png",
    ] {
        let bytes = std::fs::read(run_dir.join(p)).unwrap_or_default();
        assert!(bytes.starts_with(b"\x89PNG"), "{p} is a PNG");
    }
    // The plant's interval log: one interval per simulated second, each with the second's
    // 1000 releases, summing to the run total (what the report took its percentiles from).
    let hlog = std::fs::read_dir(&run_dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with("plant.") && n.ends_with(".hlog")
        })
        .unwrap();
    let series = flightloop_runtime::stats::read_interval_series(&hlog).unwrap();
    let resp = &series["response"];
    let seconds = rep.duration_s.round() as usize;
    assert_eq!(resp.len(), seconds);
    for (k, (start, dur, h)) in resp.iter().enumerate() {
        assert_eq!((*start, *dur, h.len()), (k as f64, 1.0, 1000), "second {k}");
    }
    assert_eq!(
        resp.iter().map(|(_, _, h)| h.len()).sum::<u64>(),
        loop_of(&rep, "plant").response_ns.count
    );
    // The plant's own end-to-end histogram is logged second by second too: every second
    // applied about 500 commands (the attitude loop's rate), and they sum to its total.
    let e2e = &series["end_to_end"];
    assert_eq!(e2e.len(), seconds);
    assert!(
        e2e.iter()
            .skip(1)
            .all(|(_, _, h)| (495..=505).contains(&h.len())),
        "{:?}",
        e2e.iter().map(|i| i.2.len()).collect::<Vec<_>>()
    );
    assert_eq!(
        e2e.iter().map(|(_, _, h)| h.len()).sum::<u64>(),
        loop_of(&rep, "plant").histograms["end_to_end"].count
    );
    // Ends hovering at the last waypoint (0, 0, -12): 12 m up, within a metre.
    let plant = loop_of(&rep, "plant");
    assert!(
        (plant.counters["altitude_m"] - 12.0).abs() < 1.0,
        "{:?}",
        plant.counters
    );
    // Through three loops and the plant, every command still answers the state one tick old.
    let e2e = &plant.histograms["end_to_end"];
    assert!((e2e.max as f64 - 1e6).abs() <= 1e3, "{e2e:?}");
    assert!(rep
        .loops
        .iter()
        .all(|l| l.counters["heap_allocs_in_releases"] == 0.0));
}

#[test]
fn the_mission_flown_on_the_estimate_passes_every_waypoint_in_truth() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, run_dir) = lockstep_run("quadrotor-estimator.toml", &[]);
    let est = loop_of(&rep, "estimator");
    // 10 Hz GPS over 60 s (the first fix arrives after its 100 ms latency).
    assert!(
        (est.counters["gps_fixes"] - 599.0).abs() <= 2.0,
        "{:?}",
        est.counters
    );
    // The loops saw only the estimate; the truth is the plant's trajectory.
    let rows: Vec<[f64; 3]> = trajectory_rows(&run_dir)
        .iter()
        .map(|v| [v[1], v[2], v[3]])
        .collect();
    for w in [
        [10.0, 0.0, -10.0],
        [10.0, 10.0, -15.0],
        [0.0, 10.0, -15.0],
        [0.0, 0.0, -12.0],
    ] {
        let d = rows
            .iter()
            .map(|p| ((p[0] - w[0]).powi(2) + (p[1] - w[1]).powi(2) + (p[2] - w[2]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert!(d < 1.0, "waypoint {w:?}: true closest approach {d} m");
    }
}

/// Cross-track RMS on the loiter circle of the fixed-wing configs (centre (300, 900), R 300 m)
/// and altitude RMS about 100 m, over t > 100 s of the run's trajectory, with the sample count.
fn circle_errors(run_dir: &Path) -> (f64, f64, usize) {
    let (mut xt, mut alt, mut n) = (0.0, 0.0, 0usize);
    for v in trajectory_rows(run_dir) {
        if v[0] > 100.0 {
            xt += (((v[1] - 300.0).powi(2) + (v[2] - 900.0).powi(2)).sqrt() - 300.0).powi(2);
            alt += (-v[3] - 100.0).powi(2);
            n += 1;
        }
    }
    ((xt / n as f64).sqrt(), (alt / n as f64).sqrt(), n)
}

#[test]
fn the_fixed_wing_holds_the_300_m_circle_in_light_turbulence() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, run_dir) = lockstep_run("fixedwing.toml", &[]);
    let guidance = loop_of(&rep, "guidance");
    assert_eq!(
        guidance.counters["on_circle"], 1.0,
        "never reached the circle"
    );
    // Cross-track error on the circle (centre (300, 900), R 300 m) over the last 80 s
    // (about one revolution at 25 m/s), and altitude held at 100 m.
    let (rms, alt_rms, n) = circle_errors(&run_dir);
    assert!(n > 70_000);
    assert!(rms < 2.0, "cross-track RMS {rms} m");
    assert!(alt_rms < 3.0, "altitude RMS {alt_rms} m");
    // The guidance loop's own measure agrees: from capture on the circle, and on the legs
    // and their 200 m arcs.
    let metric = |name: &str| {
        rep.tracking
            .iter()
            .find(|t| t.loop_name == "guidance" && t.name == name)
            .unwrap_or_else(|| panic!("no {name} in {:?}", rep.tracking))
            .clone()
    };
    let circle = metric("cross_track_circle_m");
    assert!(circle.samples > 4000 && circle.rms < 2.0, "{circle:?}");
    let path = metric("cross_track_path_m");
    assert!(path.samples > 1000 && path.rms < 2.0, "{path:?}");
    assert_eq!(
        rep.loops
            .iter()
            .find(|l| l.name == "plant")
            .unwrap()
            .counters["failsafe_releases"],
        0.0
    );
}

#[test]
fn lqr_servo_tracks_altitude_and_airspeed_steps_with_zero_steady_state_error() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (_, run_dir) = lockstep_run("fixedwing-lqr.toml", &[]);
    let rows = trajectory_rows(&run_dir);
    let at = |t: f64| -> (f64, f64) {
        let v = rows.iter().find(|v| v[0] >= t).unwrap();
        (-v[3], (v[4] * v[4] + v[5] * v[5] + v[6] * v[6]).sqrt())
    };
    // No wind: ground speed is airspeed. +10 m at 20 s, +2 m/s at 60 s; the integrators of
    // the servo (1.81) leave no steady-state error (1 cm, 1 cm/s after 40 s of settling).
    let (h, v) = at(59.0);
    assert!(
        (h - 110.0).abs() < 0.01 && (v - 25.0).abs() < 0.01,
        "h {h} v {v}"
    );
    let (h, v) = at(99.9);
    assert!(
        (h - 110.0).abs() < 0.01 && (v - 27.0).abs() < 0.01,
        "h {h} v {v}"
    );
    // It did move: 10 s into the step, through the integrator alone (1.82), the altitude is
    // well past 105 m.
    assert!(at(30.0).0 > 105.0);
}

/// Runs `configs/<name>` in lockstep into a runs directory of its own (`tag`).
fn lockstep_run_tagged(name: &str, tag: &str, extra: &[&str]) -> (Report, PathBuf) {
    let runs = tmp(tag);
    let cfg = format!("{}/configs/{name}", env!("CARGO_MANIFEST_DIR"));
    let mut args = vec![
        "run",
        cfg.as_str(),
        "--lockstep",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let rep = run_report(&args);
    (rep, only_run_dir(&runs))
}

fn tracking_rms(rep: &Report, loop_name: &str, name: &str) -> f64 {
    rep.tracking
        .iter()
        .find(|t| t.loop_name == loop_name && t.name == name)
        .unwrap_or_else(|| panic!("no {loop_name}.{name} in {:?}", rep.tracking))
        .rms
}

#[test]
fn lqg_flies_on_its_estimate_alone_while_lqr_follows_a_bias_on_the_state() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // A +5 m bias on the down position of the state sample from 10 s on, on the receiving
    // side of one loop only: the LQG loop (which may read the state solely to book its
    // estimation error) or the LQR loop (which flies on it).
    let dir = tmp("state-bias");
    let fault = |reader: &str| {
        let f = dir.join(format!("bias-{reader}.toml"));
        std::fs::write(
            &f,
            format!(
                "[[fault]]\nname = \"bias\"\nkind = \"add\"\ntopic = \"state\"\nside = \"receive\"\nreader = \"{reader}\"\nfield = \"position_ned[2]\"\nvalue = 5.0\nstart_s = 10.0\n"
            ),
        )
        .unwrap();
        f.to_string_lossy().to_string()
    };
    let (f_lqg, f_lqr) = (fault("lqg"), fault("lqr"));
    let d = ["--duration", "60"];
    let (clean_rep, clean) = lockstep_run_tagged("fixedwing-lqg.toml", "lqg-clean", &d);
    let (bias_rep, biased) = lockstep_run_tagged(
        "fixedwing-lqg.toml",
        "lqg-bias",
        &["--duration", "60", "--faults", &f_lqg],
    );
    // The fault reached the LQG loop: every state sample it read from 10 s on was biased
    // (100 Hz for 50 s), and its booked altitude estimation error moved by the bias.
    assert!(ledger_rows(&biased, "bias").len() >= 4999);
    let (e_clean, e_bias) = (
        tracking_rms(&clean_rep, "lqg", "estimate_error_h_m"),
        tracking_rms(&bias_rep, "lqg", "estimate_error_h_m"),
    );
    assert!(
        e_clean < 0.5 && e_bias > 4.0,
        "h estimate error RMS {e_clean} / {e_bias}"
    );
    // ... and changed nothing in its flight: the trajectory is the clean one, bit for bit.
    assert!(
        trajectory(&clean) == trajectory(&biased),
        "the LQG flight reacted to the state topic"
    );
    // The same fault on the LQR loop moves the airplane by the bias: it holds the measured
    // altitude (true h - 5 m) at the reference, so it flies 5 m higher once settled.
    let (_, lqr_clean) = lockstep_run_tagged("fixedwing-lqr.toml", "lqr-clean", &d);
    let (_, lqr_biased) = lockstep_run_tagged(
        "fixedwing-lqr.toml",
        "lqr-bias",
        &["--duration", "60", "--faults", &f_lqr],
    );
    let h_end = |d: &Path| -trajectory_rows(d).last().unwrap()[3];
    let dh = h_end(&lqr_biased) - h_end(&lqr_clean);
    assert!((dh - 5.0).abs() < 0.2, "the LQR flew {dh} m higher");
}

#[test]
fn lqg_from_partial_measurements_is_stable_and_tracks() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, run_dir) = lockstep_run("fixedwing-lqg.toml", &[]);
    let lqg = loop_of(&rep, "lqg");
    assert!(
        lqg.counters["estimator_pole_max_re"] < 0.0,
        "{:?}",
        lqg.counters
    );
    let rows = trajectory_rows(&run_dir);
    let last = rows.last().unwrap();
    let v = (last[4] * last[4] + last[5] * last[5] + last[6] * last[6]).sqrt();
    // Noisy sensors with bias walks: the servo holds what it measures, so the truth is within
    // the airspeed sensor's bias (a few tenths of a m/s) and the baro-free altitude estimate.
    assert!((-last[3] - 110.0).abs() < 0.5, "altitude {}", -last[3]);
    assert!((v - 27.0).abs() < 0.5, "airspeed {v}");
    let peak = rows.iter().map(|v| -v[3]).fold(0.0, f64::max);
    assert!(peak < 115.0, "overshoot to {peak} m");
}

#[test]
fn the_h_infinity_pitch_loop_flies_the_circle() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, run_dir) = lockstep_run("fixedwing-hinf.toml", &[]);
    let att = loop_of(&rep, "attitude");
    // The mixed-sensitivity design met its weights: gamma below 1 means |S| < 1/|W_s| and
    // |K S| < 1/|W_u| at every frequency (1.95-1.100).
    assert!(
        att.counters["gamma"] < 1.0,
        "gamma {}",
        att.counters["gamma"]
    );
    let (rms, alt_rms, _) = circle_errors(&run_dir);
    assert!(alt_rms < 3.0, "altitude RMS {alt_rms} m");
    assert!(rms < 2.0, "cross-track RMS {rms} m");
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

fn input<'a>(
    rep: &'a Report,
    loop_name: &str,
    topic: &str,
) -> &'a flightloop_runtime::stats::InputSummary {
    rep.loops
        .iter()
        .find(|l| l.name == loop_name)
        .and_then(|l| l.inputs.iter().find(|i| i.topic == topic))
        .unwrap_or_else(|| panic!("{loop_name} reads no {topic}"))
}

fn loop_of<'a>(rep: &'a Report, name: &str) -> &'a flightloop_runtime::report::LoopReport {
    rep.loops
        .iter()
        .find(|l| l.name == name)
        .unwrap_or_else(|| panic!("no loop {name} in the report"))
}

fn fault<'a>(rep: &'a Report, name: &str) -> &'a flightloop_runtime::report::FaultReport {
    rep.faults
        .iter()
        .find(|f| f.name == name)
        .unwrap_or_else(|| panic!("no fault {name} in {:?}", rep.faults))
}

/// Samples fault `name` acted on; it must have acted.
fn injected(rep: &Report, name: &str) -> u64 {
    let f = fault(rep, name);
    assert!(f.injected > 0, "{name} never acted: {f:?}");
    f.injected
}

#[test]
fn every_topic_fault_kind_is_detected_exactly_in_lockstep() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let chaos = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/faults/chaos.toml");
    let slow = tmp("slow-fault").join("slow.toml");
    std::fs::write(
        &slow,
        "[[fault]]\nname = \"slow\"\nkind = \"slow\"\ntarget = \"position\"\nstart_s = 2.0\nduration_s = 5.0\nextra_us = 500\n",
    )
    .unwrap();
    let (rep, run_dir) = lockstep_run(
        "quadrotor.toml",
        &[
            "--duration",
            "13",
            "--faults",
            chaos,
            "--faults",
            slow.to_str().unwrap(),
        ],
    );
    // slow: every position release in [2, 7) s of simulated time, 50 Hz: exactly 250.
    let pos = loop_of(&rep, "position");
    assert_eq!(pos.counters["fault.releases_slowed"], 250.0);
    let injected = |name: &str| injected(&rep, name);
    // Readers that take every sample of their input (the plant at 1 kHz reads the 500 Hz
    // commands, the attitude loop the 100 Hz attitude setpoints, the velocity loop the 50 Hz
    // velocity setpoints) count exactly what was done to the stream.
    let cmd = input(&rep, "plant", "actuators");
    assert_eq!(
        cmd.gaps,
        injected("command-loss"),
        "each dropped command is one gap"
    );
    assert_eq!(cmd.non_finite, injected("motor-nan"));
    let att = input(&rep, "attitude", "attitude_sp");
    assert_eq!(att.duplicates, injected("setpoint-duplicates"));
    assert_eq!(att.corrupted, injected("setpoint-bitflips"));
    // A corrupted header cannot be trusted: the sample is not booked and shows as a gap.
    assert_eq!(att.gaps, injected("setpoint-bitflips"));
    assert_eq!(att.non_finite, injected("thrust-inf"));
    let vel = input(&rep, "velocity", "velocity_sp");
    assert_eq!(vel.reordered, injected("setpoint-reorder"));
    // The later sample of a swapped pair arrives first: one gap per pair, then the old one.
    assert_eq!(
        vel.gaps,
        injected("setpoint-bursts") + injected("setpoint-reorder")
    );
    // Frozen state: every replayed sample repeats the one before, bit for bit (the state
    // carries its simulated time, so a live plant never repeats itself).
    let state = input(&rep, "attitude", "state");
    assert_eq!(state.repeated, injected("state-freeze"));
    // Delayed state: 40 ms against a max age of 3 ms; seen at the first read of a late
    // sample, within two attitude periods of the first delay.
    let d = fault(&rep, "state-delay");
    let ttd = d
        .detections
        .iter()
        .find(|x| x.loop_name == "attitude")
        .unwrap();
    assert!(
        ttd.count > 0 && ttd.time_to_detect_ms.unwrap() <= 4.0 + 1e-9,
        "{ttd:?}"
    );
    // Out of range: every such command is dropped by the plant's input check (the sample
    // type's limits), none applied; the plant's own range check had nothing left to refuse.
    let plant = loop_of(&rep, "plant");
    assert_eq!(cmd.out_of_range, injected("motor-out-of-range"));
    assert!(fault(&rep, "motor-out-of-range")
        .verdict
        .contains("detected by the out_of_range check"));
    assert_eq!(plant.counters["commands_rejected"], 0.0);
    // A bias on valid samples is undetectable at the transport; the report says so, and the
    // vehicle stays in its envelope: above 9 m (it starts at 10 m), tilt under the 30 deg
    // limit of its velocity loop (plus the attitude loop's overshoot).
    assert!(fault(&rep, "altitude-bias")
        .verdict
        .contains("undetectable"));
    assert!(
        plant.counters["envelope.altitude_m.min"] > 9.0,
        "{:?}",
        plant.counters
    );
    assert!(
        plant.counters["envelope.tilt_deg.max"] < 35.0,
        "{:?}",
        plant.counters
    );
    for row in trajectory_rows(&run_dir) {
        assert!(
            row.iter().all(|v| v.is_finite()),
            "no NaN reached the vehicle"
        );
    }
    // Every fault has its closed-loop outcome from the trajectory: the 20 % command loss
    // for a second barely moves the vehicle off its path (under half a metre more than
    // before it), and it is back within tolerance.
    assert!(
        rep.faults.iter().all(|f| f.outcome.is_some()),
        "{:?}",
        rep.faults
    );
    let o = fault(&rep, "command-loss").outcome.clone().unwrap();
    assert!(
        o.path_error_during_max_m < o.path_error_before_m + 0.5,
        "{o:?}"
    );
    assert!(o.recovery_s.is_some() && o.min_altitude_m > 9.0, "{o:?}");
    // The ledger names the samples: the first dropped command is the first gap's.
    let loss = fault(&rep, "command-loss");
    assert_eq!(loss.first_sequence_numbers.len(), 16);
    assert!(loss.first_sequence_numbers.windows(2).all(|w| w[0] < w[1]));
}

#[test]
fn sensor_and_actuator_faults_on_valid_samples_are_bounded_in_the_closed_loop() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for (file, duration) in [("sensor.toml", "52"), ("actuator.toml", "45")] {
        let faults = format!("{}/configs/faults/{file}", env!("CARGO_MANIFEST_DIR"));
        let (rep, run_dir) = lockstep_run(
            "quadrotor.toml",
            &["--duration", duration, "--faults", &faults],
        );
        for f in &rep.faults {
            assert!(f.injected > 0, "{}", f.name);
            if f.name == "motor3-out-of-range" {
                // 5.0 on a motor channel: outside the sample type's -1..1, dropped by the
                // plant's input check, every one.
                assert!(
                    f.verdict.starts_with("detected by the out_of_range check"),
                    "{f:?}"
                );
                let plant = f
                    .detections
                    .iter()
                    .find(|d| d.loop_name == "plant")
                    .unwrap();
                assert_eq!(plant.count, f.injected, "{f:?}");
            } else {
                // Valid, finite, in range: a bias, a drift, noise, a weak or stuck motor.
                assert!(
                    f.verdict.contains("undetectable"),
                    "{}: {}",
                    f.name,
                    f.verdict
                );
            }
            // The closed loop bounds them: under a metre off the path during the fault (the
            // mission's own error is 0.2 m RMS), never below 9 m (it flies at 10 to 15 m),
            // tilt under 35 deg (the velocity loop's 30 deg limit plus the attitude loop's
            // overshoot), back within tolerance afterwards. The weak motor (81 % thrust for
            // 5 s) flipped the vehicle before the mixer gave up yaw first.
            let o = f.outcome.as_ref().unwrap();
            assert!(o.path_error_during_max_m < 1.0, "{}: {o:?}", f.name);
            assert!(
                o.min_altitude_m > 9.0 && o.max_tilt_deg < 35.0,
                "{}: {o:?}",
                f.name
            );
            assert!(o.recovery_s.is_some(), "{}: {o:?}", f.name);
        }
        for row in trajectory_rows(&run_dir) {
            assert!(row.iter().all(|v| v.is_finite()));
        }
    }
}

/// Events of `fault` in the run's ledger.csv: (time [s], side, port_of, seq).
fn ledger_rows(run_dir: &Path, fault: &str) -> Vec<(f64, String, String, u64)> {
    let text = std::fs::read_to_string(run_dir.join("ledger.csv")).expect("ledger.csv");
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("t_s,fault,kind,topic,side,port_of,seq"),
        "ledger header"
    );
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|c| c[1] == fault)
        .map(|c| {
            (
                c[0].parse().unwrap(),
                c[4].into(),
                c[5].into(),
                c[6].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn every_topic_fault_kind_on_the_receiving_side_reaches_only_its_reader() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let recv = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/faults/receive.toml");
    let (rep, run_dir) = lockstep_run("quadrotor.toml", &["--duration", "14", "--faults", recv]);
    let injected = |name: &str| injected(&rep, name);
    // Each reader below takes every sample of its input, so it counts exactly what was done
    // to its own link.
    let vel_sp = input(&rep, "velocity", "velocity_sp");
    assert_eq!(
        vel_sp.gaps,
        injected("link-loss"),
        "one gap per dropped sample"
    );
    assert_eq!(vel_sp.repeated, injected("link-freeze"));
    assert_eq!(vel_sp.out_of_range, injected("link-climb-out-of-range"));
    // The other reader of the same topic saw a clean stream.
    let rec_sp = input(&rep, "record", "velocity_sp");
    assert_eq!(
        (rec_sp.gaps, rec_sp.repeated, rec_sp.out_of_range),
        (0, 0, 0),
        "{rec_sp:?}"
    );
    let cmd = input(&rep, "plant", "actuators");
    assert_eq!(cmd.reordered, injected("link-reorder"));
    // Lost in bursts, plus the newer sample of each swapped pair arriving first.
    assert_eq!(cmd.gaps, injected("link-bursts") + injected("link-reorder"));
    assert_eq!(cmd.non_finite, injected("link-nan"));
    let att = input(&rep, "attitude", "attitude_sp");
    assert_eq!(att.duplicates, injected("link-duplicates"));
    assert_eq!(att.corrupted, injected("link-bitflips"));
    assert_eq!(att.gaps, injected("link-bitflips"));
    assert_eq!(att.non_finite, injected("link-inf"));
    assert_eq!(att.out_of_range, injected("link-thrust-out-of-range"));
    // Per fault, the report counts the detections in its own window: exactly what it did.
    for n in [
        "link-loss",
        "link-bursts",
        "link-duplicates",
        "link-reorder",
        "link-bitflips",
        "link-freeze",
        "link-nan",
        "link-inf",
        "link-thrust-out-of-range",
        "link-climb-out-of-range",
    ] {
        let f = fault(&rep, n);
        // A loss is watched for staleness too.
        let watchers = if ["link-loss", "link-bursts"].contains(&n) {
            2
        } else {
            1
        };
        assert_eq!(f.detections.len(), watchers, "{f:?}");
        assert_eq!(f.detections[0].count, f.injected, "{f:?}");
    }
    // The delayed state is seen stale by its reader within a velocity period of the first
    // delayed sample's due time (30 ms against a max age of 3 ms)...
    let d = fault(&rep, "link-delay");
    assert_eq!(
        d.detections.len(),
        1,
        "only the velocity loop's link: {d:?}"
    );
    let ttd = &d.detections[0];
    assert_eq!(
        (ttd.loop_name.as_str(), ttd.detector.as_str()),
        ("velocity", "stale")
    );
    assert!(
        ttd.count > 0 && ttd.time_to_detect_ms.unwrap() <= 30.0 + 10.0 + 1e-9,
        "{ttd:?}"
    );
    // ...while the attitude loop, reading the same topic, never saw a stale state.
    assert_eq!(input(&rep, "attitude", "state").stale, 0);
    // Every verdict names its detector, or says why there is none.
    for f in &rep.faults {
        assert!(
            f.verdict.starts_with("detected by the ") || f.verdict.contains("undetectable"),
            "{}: {}",
            f.name,
            f.verdict
        );
        assert!(f.at.contains("receive side"), "{}", f.at);
    }
    for n in [
        "link-climb-bias",
        "link-altitude-drift",
        "link-velocity-noise",
        "link-weak-motor",
    ] {
        assert!(fault(&rep, n).verdict.contains("undetectable"), "{n}");
    }
    // The undetectable ones are bounded in the closed loop instead: no NaN reached the
    // vehicle, it stayed above 9 m (it starts at 10 m and climbs) and within 35 deg of level.
    let plant = loop_of(&rep, "plant");
    assert!(
        plant.counters["envelope.altitude_m.min"] > 9.0,
        "{:?}",
        plant.counters
    );
    assert!(
        plant.counters["envelope.tilt_deg.max"] < 35.0,
        "{:?}",
        plant.counters
    );
    assert_eq!(
        plant.counters["commands_rejected"], 0.0,
        "the link's checks caught them first"
    );
    for row in trajectory_rows(&run_dir) {
        assert!(row.iter().all(|v| v.is_finite()));
    }
    // The ledger lists every event: as many rows as injected, each inside its window, at
    // the reader's port, in increasing sequence order for a loss.
    for f in &rep.faults {
        let rows = ledger_rows(&run_dir, &f.name);
        assert_eq!(rows.len() as u64, f.injected, "{}", f.name);
        let end = f.end_s.unwrap();
        assert!(
            rows.iter()
                .all(|r| r.0 >= f.start_s - 1e-9 && r.0 < end + 1e-9 && r.1 == "receive"),
            "{}",
            f.name
        );
    }
    let loss = ledger_rows(&run_dir, "link-loss");
    assert!(loss.iter().all(|r| r.2 == "velocity"));
    assert!(loss.windows(2).all(|w| w[0].3 < w[1].3));
}

#[test]
fn a_killed_loop_restarts_and_a_hung_one_is_caught_by_its_consumers() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("process-faults");
    let faults = runs.join("faults.toml");
    std::fs::write(
        &faults,
        "[[fault]]\nname = \"kill\"\nkind = \"kill\"\ntarget = \"attitude\"\nstart_s = 3.0\n\n\
         [[fault]]\nname = \"hang\"\nkind = \"hang\"\ntarget = \"velocity\"\nstart_s = 6.0\nduration_s = 0.5\n\n\
         [[fault]]\nname = \"hog\"\nkind = \"hog\"\ntarget = \"attitude\"\nstart_s = 8.0\nduration_s = 0.3\npriority = 50\n\n\
         [[fault]]\nname = \"dup\"\nkind = \"duplicate\"\ntopic = \"actuators\"\nstart_s = 1.0\nprobability = 0.1\nseed = 4\n",
    )
    .unwrap();
    let out = run(&[
        "run",
        "--duration",
        "10",
        "--faults",
        faults.to_str().unwrap(),
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    // The injected kill was recovered by the restart policy: not a failed run.
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report_of(&out);
    let att = loop_of(&rep, "attitude");
    assert_eq!(att.instances, 2, "{:?}", rep.process_events);
    // The default mission's attitude loop is released by the state sample; across the
    // restart every slot of its grid is executed or skipped.
    assert_eq!(att.trigger, "data");
    assert_eq!(att.releases + att.skipped, att.expected_releases);
    // The killed instance's fault ledger (duplicates it had injected into the actuator
    // commands, harmless on the latest-value topic) survived it in its ledger file: the
    // report says so, and counts and lists every duplicate of both instances.
    assert!(
        rep.notes
            .iter()
            .any(|n| n.contains("loop \"attitude\"")
                && n.contains("was recovered from its ledger file")),
        "{:?}",
        rep.notes
    );
    let run_dir = only_run_dir(&runs);
    let dup = fault(&rep, "dup");
    let rows = ledger_rows(&run_dir, "dup");
    assert_eq!(rows.len() as u64, dup.injected);
    let before_kill = rows.iter().filter(|r| r.0 < 3.0).count();
    assert!(
        before_kill > 50,
        "the killed instance's rows: {before_kill}"
    );
    let killed = rep
        .process_events
        .iter()
        .find(|e| e.what.contains("SIGKILL") && e.what.contains("restart 1 of 3"))
        .expect("the kill and the restart decision");
    assert!(
        killed.lost.is_some_and(|l| l.releases > 0),
        "counts kept from the last snapshot"
    );
    // Its histograms up to its last full second survived it in its interval log (it ran
    // about 3 s: at least 2 full seconds of 500 releases) and are in the loop's percentiles.
    let killed_log = run_dir.join(format!("attitude.{}.hlog", killed.pid));
    let logged = flightloop_runtime::stats::read_interval_series(&killed_log).unwrap();
    assert!(logged["wakeup_lateness"].len() >= 2, "{:?}", logged.keys());
    assert!(
        rep.notes
            .iter()
            .any(|n| n.contains(&format!("pid {}", killed.pid))
                && n.contains("were recovered from its interval log")),
        "{:?}",
        rep.notes
    );
    let kept: u64 = logged["wakeup_lateness"].iter().map(|i| i.2.len()).sum();
    assert!(kept >= 900, "{kept}");
    let survivor = &summaries(&run_dir, "attitude")[0];
    assert_eq!(
        att.wakeup_lateness_ns.count,
        survivor.wakeup_lateness_ns.count + kept
    );
    let restarted = rep
        .process_events
        .iter()
        .find(|e| e.what == "restarted")
        .unwrap();
    assert!(restarted.t_s > killed.t_s);
    // The new instance released after the restart and ran to the end.
    let first = *att.instance_starts_s.last().unwrap();
    assert!(
        first >= restarted.t_s && first < 9.0,
        "{:?}",
        att.instance_starts_s
    );
    assert_eq!(att.exit, "end");
    // The plant took the restarted publisher's commands (new instance, numbering from 1);
    // the gap while no attitude process ran shows as stale commands (older than 3 periods).
    let cmd = input(&rep, "plant", "actuators");
    assert_eq!(cmd.publisher_restarts, 1);
    assert!(cmd.stale > 0, "{cmd:?}");
    // Connecting to the new instance (its actuator publisher, its sensor subscriber)
    // allocated in the plant's releases; it is counted as reconnecting, and nothing else in
    // any loop's releases reached malloc.
    let plant = loop_of(&rep, "plant");
    assert!(
        plant.counters["heap_allocs_in_reconnects"] > 0.0 && plant.counters["reconnects"] >= 1.0,
        "{:?}",
        plant.counters
    );
    for l in &rep.loops {
        assert_eq!(l.counters["heap_allocs_in_releases"], 0.0, "{}", l.name);
    }
    // The time to first output after the restart is in the report's events.
    let out_again = rep
        .process_events
        .iter()
        .find(|e| {
            e.loop_name == "attitude" && e.what.starts_with("first release of the new process")
        })
        .expect("first release after the restart");
    assert!(
        out_again.t_s > killed.t_s && out_again.t_s - killed.t_s < 2.0,
        "{out_again:?}"
    );
    // The hang: the attitude loop saw its setpoint go stale, flew its failsafe and came
    // back after SIGCONT (it is not in failsafe for the rest of the run).
    let sp = input(&rep, "attitude", "attitude_sp");
    assert!(
        sp.stale > 0 && sp.first_detected_ns.contains_key("stale"),
        "{sp:?}"
    );
    let fs = att.counters["failsafe_releases"];
    assert!(fs > 0.0 && fs < 2.0 * 500.0, "failsafe releases {fs}");
    let vel = loop_of(&rep, "velocity");
    assert_eq!(vel.exit, "end");
    assert!(
        vel.skipped >= 40,
        "the hung releases are skipped: {}",
        vel.skipped
    );
    // The hog ran on the attitude loop's core (FIFO 50, below the loops' rate-monotonic 75..90).
    assert!(rep
        .process_events
        .iter()
        .any(|e| e.what == "fault hog: CPU hog on core 1 for 0.3 s"));
    // The vehicle stayed in its envelope.
    let plant = loop_of(&rep, "plant");
    assert!(
        plant.counters["envelope.altitude_m.min"] > 3.0,
        "{:?}",
        plant.counters
    );
    assert!(
        plant.counters["envelope.tilt_deg.max"] < 60.0,
        "{:?}",
        plant.counters
    );
}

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
    // Wait for the run directory and its processes.
    let t0 = Instant::now();
    let run_dir = loop {
        if let Some(d) = std::fs::read_dir(&runs_dir)
            .ok()
            .and_then(|mut r| r.next())
            .and_then(|e| e.ok())
            .map(|e| e.path())
            .filter(|d| d.join("pids.json").exists())
        {
            break d;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "no run directory");
        std::thread::sleep(Duration::from_millis(50));
    };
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
    // Half a second of the 500 Hz commands, all dropped: about 250 (the loops take the
    // request at their next 100 ms control check), each a gap at the plant.
    assert!(f.injected > 100 && f.injected <= 260, "{f:?}");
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

#[test]
fn airplane_velocity_control_flies_the_mission() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, _) = lockstep_run("fixedwing-velocity.toml", &[]);
    let metric = |l: &str, name: &str| {
        rep.tracking
            .iter()
            .find(|t| t.loop_name == l && t.name == name)
            .unwrap_or_else(|| panic!("no {name} in {:?}", rep.tracking))
            .clone()
    };
    // Pure pursuit in velocity form holds the 300 m circle a few metres off (measured
    // 4.2 m RMS, max 6.0 m, against 1.2 m for the bank-commanding autopilot) and the
    // altitude within half a metre RMS (the climb-rate command of the guidance).
    let circle = metric("guidance", "cross_track_circle_m");
    assert!(circle.samples > 4000, "{circle:?}");
    assert!(circle.rms < 5.0 && circle.max < 10.0, "{circle:?}");
    let alt = metric("velocity", "altitude_error_m");
    assert!(alt.rms < 1.0 && alt.max < 3.0, "{alt:?}");
    let va = metric("velocity", "airspeed_error_mps");
    assert!(va.rms < 1.0, "{va:?}");
    let plant = loop_of(&rep, "plant");
    assert_eq!(plant.counters["failsafe_releases"], 0.0);
}

#[test]
fn authority_limiting_trades_bank_for_altitude_when_both_errors_are_large() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // 20 m below the path and 400 m beside it with 50 deg of bank authority: the same run
    // with the authority-limiting gain kp_z = 0.011 (the config) and at 0 (1.71-1.72).
    let (on, on_dir) = lockstep_run_tagged("fixedwing-authority.toml", "auth-on", &[]);
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/fixedwing-authority.toml"
    ))
    .unwrap();
    assert!(text.contains("kp_z = 0.011"));
    let dir = tmp("auth-off-cfg");
    let off_cfg = dir.join("fixedwing-authority-off.toml");
    std::fs::write(&off_cfg, text.replace("kp_z = 0.011", "kp_z = 0.0")).unwrap();
    let runs = tmp("auth-off");
    let off = run_report(&[
        "run",
        off_cfg.to_str().unwrap(),
        "--lockstep",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    let off_dir = only_run_dir(&runs);
    let counter = |r: &Report, c: &str| loop_of(r, "velocity").counters[c];
    // The bank demand is clipped at its authority less often (measured 452 against 505
    // releases) ...
    assert!(
        counter(&on, "bank_saturations") < 0.95 * counter(&off, "bank_saturations"),
        "bank saturations {} vs {}",
        counter(&on, "bank_saturations"),
        counter(&off, "bank_saturations")
    );
    // ... and the altitude comes back sooner: RMS error to 120 m over the first 30 s
    // (measured 5.4 m against 7.1 m) ...
    let alt_rms = |d: &Path| {
        let rows = trajectory_rows(d);
        let e: Vec<f64> = rows
            .iter()
            .filter(|r| r[0] < 30.0)
            .map(|r| -r[3] - 120.0)
            .collect();
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    };
    let (a_on, a_off) = (alt_rms(&on_dir), alt_rms(&off_dir));
    assert!(a_on < 0.85 * a_off, "altitude RMS {a_on} vs {a_off} m");
    // ... at no cost in the lateral convergence (cross-track RMS within 5 %).
    let xt = |r: &Report| tracking_rms(r, "guidance", "cross_track_path_m");
    assert!(
        xt(&on) < 1.05 * xt(&off),
        "cross-track {} vs {}",
        xt(&on),
        xt(&off)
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
        &turn.replace("l1_m = 60.0", "l1_m = 60.0, l1_period_s = 20.0"),
        &["params.l1_period_s: give either l1_m or l1_period_s"],
    );
    check_fails_with(
        &turn.replace("lift_ff = true", "lift_ff = true, kp_x = 1.0"),
        &["\"autopilot\".params.kp_x: kind \"fw.autopilot\" has no such parameter"],
    );
}

#[test]
fn the_lift_increment_of_a_turn_saves_altitude_at_its_entry() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // A 20 deg bank circle entered from wings level, with the (1.110) lift increment fed to
    // the pitch and without it, in the same test.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/fixedwing-turn.toml"
    ))
    .unwrap();
    let loss = |ff: bool| {
        let dir = tmp(&format!("turn-{ff}"));
        let cfg = dir.join("turn.toml");
        std::fs::write(
            &cfg,
            text.replace("lift_ff = true", &format!("lift_ff = {ff}")),
        )
        .unwrap();
        let runs = dir.join("runs");
        let rep = run_report(&[
            "run",
            cfg.to_str().unwrap(),
            "--lockstep",
            "--runs-dir",
            runs.to_str().unwrap(),
            "--json",
        ]);
        let rows = trajectory_rows(&only_run_dir(&runs));
        // It did fly the circle: radius 175 m at 25 m/s (measured 176.5 m at the end).
        let last = rows.last().unwrap();
        let r = (last[1].powi(2) + (last[2] - 175.0).powi(2)).sqrt();
        assert!((r - 175.0).abs() < 5.0, "radius {r}");
        assert_eq!(loop_of(&rep, "plant").counters["failsafe_releases"], 0.0);
        100.0 - rows.iter().map(|v| -v[3]).fold(f64::INFINITY, f64::min)
    };
    let (with, without) = (loss(true), loss(false));
    // Measured 0.67 m against 0.78 m: the rest of the dip is the pitch loop's lag while the
    // wings roll in, which no feed-forward of the steady turn removes.
    assert!(
        with < 0.9 * without,
        "altitude lost {with} m with (1.110), {without} m without"
    );
}

/// The fixed-wing mission in lockstep for `total_s`, every sample of `topic` dropped for
/// `duration_s` from `start_s` (fault `name`).
fn fixed_wing_silence(
    name: &str,
    topic: &str,
    start_s: f64,
    duration_s: f64,
    total_s: f64,
) -> (Report, PathBuf) {
    let faults = tmp(name).join("silence.toml");
    std::fs::write(
        &faults,
        format!("[[fault]]\nname = \"{name}\"\nkind = \"drop\"\ntopic = \"{topic}\"\nstart_s = {start_s}\nduration_s = {duration_s}\n"),
    )
    .unwrap();
    lockstep_run(
        "fixedwing.toml",
        &[
            "--duration",
            &total_s.to_string(),
            "--faults",
            faults.to_str().unwrap(),
        ],
    )
}

#[test]
fn the_fixed_wing_circles_on_its_failsafe_while_the_guidance_is_silent() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, _) = fixed_wing_silence("silent-guidance", "guidance_sp", 40.0, 20.0, 70.0);
    // The last setpoint before the silence is from 39.98 s; it is stale once older than its
    // max age of 60 ms (three 50 Hz periods), from the 40.05 s release, until the first one
    // after the silence is visible, after the 60.00 s release: 1996 releases, to the release.
    let ap = loop_of(&rep, "autopilot");
    assert_eq!(
        ap.counters["failsafe_releases"], 1996.0,
        "{:?}",
        ap.counters
    );
    assert_eq!(fault(&rep, "silent-guidance").injected, 1000);
    // Altitude and airspeed held through it, wings at the failsafe bank (10 deg, under the
    // 20 deg of the mission's turns), the plant never without commands.
    let alt = rep
        .tracking
        .iter()
        .find(|t| t.loop_name == "autopilot" && t.name == "altitude_error_m")
        .unwrap();
    assert!(alt.max < 5.0, "{alt:?}");
    let plant = loop_of(&rep, "plant");
    assert!(
        plant.counters["envelope.altitude_m.min"] > 95.0,
        "{:?}",
        plant.counters
    );
    assert!(
        plant.counters["envelope.tilt_deg.max"] < 30.0,
        "{:?}",
        plant.counters
    );
    assert_eq!(plant.counters["failsafe_releases"], 0.0);
}

#[test]
fn the_fixed_wing_attitude_loop_decays_a_silent_setpoint_to_wings_level() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, run_dir) = fixed_wing_silence("silent-autopilot", "attitude_sp", 40.0, 5.0, 50.0);
    // The autopilot's last setpoint before the silence is from 39.99 s; older than its max
    // age of 30 ms (three 100 Hz periods) from the 40.022 s release of the 500 Hz attitude
    // loop, until the first one after the silence is visible, after the 45.000 s release:
    // (45.000 - 40.022) / 0.002 + 1 = 2490 releases.
    let att = loop_of(&rep, "attitude");
    assert_eq!(
        att.counters["failsafe_releases"], 2490.0,
        "{:?}",
        att.counters
    );
    let f = fault(&rep, "silent-autopilot");
    assert_eq!(f.injected, 500);
    // The gap shows only when samples come back; staleness flags the silence at once.
    let gap = f
        .detections
        .iter()
        .find(|d| d.loop_name == "attitude" && d.detector == "gap");
    let stale = f
        .detections
        .iter()
        .find(|d| d.loop_name == "attitude" && d.detector == "stale");
    assert_eq!(gap.unwrap().count, 500, "{f:?}");
    let ttd = stale.unwrap().time_to_detect_ms.unwrap();
    assert!(
        (ttd - 22.0).abs() < 1e-6,
        "first stale release 22 ms after the first lost sample: {ttd}"
    );
    // The setpoint decays to wings level (time constant 1 s): from 2 s into the silence the
    // bank stays within the turbulence's few degrees; the plant never lacked commands, the
    // airplane kept its altitude.
    for row in trajectory_rows(&run_dir)
        .iter()
        .filter(|r| r[0] >= 42.0 && r[0] <= 45.0)
    {
        let (q0, qx, qy, qz) = (row[7], row[8], row[9], row[10]);
        let phi = (2.0 * (q0 * qx + qy * qz))
            .atan2(1.0 - 2.0 * (qx * qx + qy * qy))
            .to_degrees();
        assert!(phi.abs() < 5.0, "bank {phi} deg at {} s", row[0]);
    }
    let plant = loop_of(&rep, "plant");
    assert_eq!(plant.counters["failsafe_releases"], 0.0);
    assert!(
        plant.counters["envelope.altitude_m.min"] > 95.0,
        "{:?}",
        plant.counters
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

/// What a lockstep run's readers saw and did: per loop, its releases, every input's counts
/// and first detections, and its law counters (without the wall-clock ones).
fn lockstep_signature(rep: &Report) -> String {
    let loops: Vec<serde_json::Value> = rep
        .loops
        .iter()
        .map(|l| {
            let inputs = serde_json::to_value(&l.inputs).unwrap();
            let inputs: Vec<serde_json::Value> = inputs
                .as_array()
                .unwrap()
                .iter()
                .map(|i| {
                    let mut i = i.clone();
                    i.as_object_mut().unwrap().remove("age_ns"); // an HdrHistogram summary: same values
                    i
                })
                .collect();
            let counters: std::collections::BTreeMap<&String, &f64> = l
                .counters
                .iter()
                .filter(|(k, _)| !k.starts_with("heap") && !k.starts_with("pool") && !k.starts_with("lockstep") && !k.starts_with("late"))
                .collect();
            serde_json::json!({"loop": l.name, "releases": l.releases, "inputs": inputs, "counters": counters})
        })
        .collect();
    let faults = serde_json::to_value(&rep.faults).unwrap();
    serde_json::to_string(&serde_json::json!({"loops": loops, "faults": faults})).unwrap()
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
            seen.push((trajectory(&dir), lockstep_signature(&rep)));
        }
        assert!(
            seen[0].0 == seen[1].0,
            "{scenario}: two lockstep runs flew different trajectories"
        );
        assert_eq!(
            seen[0].1, seen[1].1,
            "{scenario}: two lockstep runs detected differently"
        );
    }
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
