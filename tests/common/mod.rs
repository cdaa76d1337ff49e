//! Helpers the whole-run tests share: one to run the binary and parse its JSON report, one
//! to find a started run and wait for its processes, and the readers of a run directory.
//! Each test file is its own binary and its tests take `SERIAL`: they share the machine's
//! two cores, so they run one at a time (cargo runs the binaries one after the other).
#![allow(dead_code)]

pub use flightloop_runtime::report::Report;
pub use flightloop_runtime::stats::LoopSummary;
pub use std::path::{Path, PathBuf};
pub use std::process::{Command, Output};
use std::sync::Mutex;
pub use std::time::{Duration, Instant};

pub static SERIAL: Mutex<()> = Mutex::new(());

mod python;
#[allow(unused_imports)]
pub use python::python;

pub fn exe() -> &'static str {
    flightloop_runtime::bus::quiet_iceoryx2();
    env!("CARGO_BIN_EXE_flightloop")
}

pub fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fl-it-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn only_run_dir(runs: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

pub fn summaries(run_dir: &Path, name: &str) -> Vec<LoopSummary> {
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

pub fn run(args: &[&str]) -> Output {
    Command::new(exe()).args(args).output().unwrap()
}

/// Runs flightloop, requires success and returns the JSON report.
pub fn run_report(args: &[&str]) -> Report {
    let out = run(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    report_of(&out)
}

pub fn report_of(out: &Output) -> Report {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "no JSON report ({e}); stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

pub fn check_fails_with(config: &str, expected: &[&str]) {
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

pub const BASE: &str = "[run]\nname = \"bad\"\nduration_s = 1\n";

/// The run directory under `runs` once its supervisor has started the loops (pids.json).
pub fn started_run_dir(runs: &Path) -> PathBuf {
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

/// The report `flightloop report RUN --rebuild` makes from the run's files (marked
/// recovered).
pub fn rebuilt_report(run_dir: &Path) -> Report {
    let out = run(&["report", run_dir.to_str().unwrap(), "--rebuild", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report_of(&out);
    assert!(rep.recovered);
    rep
}

/// Whether process `pid` has ended (gone, or a zombie nobody reaped yet).
pub fn ended(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        Ok(s) => s
            .rsplit_once(')')
            .map(|(_, rest)| rest.trim_start().starts_with('Z'))
            .unwrap_or(true),
    }
}

pub fn trajectory(run_dir: &Path) -> String {
    std::fs::read_to_string(run_dir.join("trajectory.csv")).unwrap()
}

/// The plant's trajectory as rows (t, pn, pe, pd, vn, ve, vd, q0, qx, qy, qz, p, q, r).
pub fn trajectory_rows(run_dir: &Path) -> Vec<Vec<f64>> {
    trajectory(run_dir)
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// The default mission's config text (configs/quadrotor.toml).
pub fn default_config_text() -> String {
    std::fs::read_to_string(format!(
        "{}/configs/quadrotor.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

/// Runs the default mission in real time for `seconds` with the `[[fault]]` tables of
/// `faults` (TOML text), in a runs directory of its own (`tag`): the run's output, its run
/// directory and the test's directory.
pub fn realtime_with_faults(tag: &str, seconds: &str, faults: &str) -> (Output, PathBuf, PathBuf) {
    let dir = tmp(tag);
    let path = dir.join("faults.toml");
    std::fs::write(&path, faults).unwrap();
    let runs = dir.join("runs");
    let out = run(&[
        "run",
        "--duration",
        seconds,
        "--faults",
        path.to_str().unwrap(),
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    (out, only_run_dir(&runs), dir)
}

/// Runs the default mission in lockstep for `seconds` with `extra` arguments, in a runs
/// directory of its own (`tag`): its report and run directory.
pub fn default_lockstep(tag: &str, seconds: &str, extra: &[&str]) -> (Report, PathBuf) {
    let runs = tmp(tag);
    let mut a = vec![
        "run",
        "--lockstep",
        "--duration",
        seconds,
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ];
    a.extend_from_slice(extra);
    let rep = run_report(&a);
    (rep, only_run_dir(&runs))
}

/// Runs loop set `cfg` in lockstep for `seconds` into `dir/runs`: its report and run dir.
pub fn lockstep_file(cfg: &Path, seconds: &str, dir: &Path) -> (Report, PathBuf) {
    let runs = dir.join("runs");
    let rep = run_report(&[
        "run",
        cfg.to_str().unwrap(),
        "--lockstep",
        "--duration",
        seconds,
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    (rep, only_run_dir(&runs))
}

/// Runs `configs/<name>` in lockstep into a fresh runs directory: its report and run dir.
pub fn lockstep_run(name: &str, extra: &[&str]) -> (Report, PathBuf) {
    lockstep_run_tagged(name, name, extra)
}

/// Cross-track RMS on the loiter circle of the fixed-wing configs (centre (300, 900), R 300 m)
/// and altitude RMS about 100 m, over t > 100 s of the run's trajectory, with the sample count.
pub fn circle_errors(run_dir: &Path) -> (f64, f64, usize) {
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

/// Runs `configs/<name>` in lockstep into a runs directory of its own (`tag`).
pub fn lockstep_run_tagged(name: &str, tag: &str, extra: &[&str]) -> (Report, PathBuf) {
    config_run(("run", &["--lockstep"]), name, tag, extra)
}

/// Runs `configs/<name>` with `sim` (the one-thread executor) into a runs directory of its
/// own (`tag`).
pub fn sim_run_tagged(name: &str, tag: &str, extra: &[&str]) -> (Report, PathBuf) {
    config_run(("sim", &[]), name, tag, extra)
}

/// `flightloop <command> configs/<name> <options> --runs-dir <tag's> --json <extra>`.
fn config_run(
    (command, options): (&str, &[&str]),
    name: &str,
    tag: &str,
    extra: &[&str],
) -> (Report, PathBuf) {
    let runs = tmp(tag);
    let cfg = format!("{}/configs/{name}", env!("CARGO_MANIFEST_DIR"));
    let mut args = vec![command, cfg.as_str()];
    args.extend_from_slice(options);
    args.extend_from_slice(&["--runs-dir", runs.to_str().unwrap(), "--json"]);
    args.extend_from_slice(extra);
    let rep = run_report(&args);
    (rep, only_run_dir(&runs))
}

pub fn tracking_rms(rep: &Report, loop_name: &str, name: &str) -> f64 {
    rep.tracking
        .iter()
        .find(|t| t.loop_name == loop_name && t.name == name)
        .unwrap_or_else(|| panic!("no {loop_name}.{name} in {:?}", rep.tracking))
        .rms
}

pub fn input<'a>(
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

pub fn loop_of<'a>(rep: &'a Report, name: &str) -> &'a flightloop_runtime::report::LoopReport {
    rep.loops
        .iter()
        .find(|l| l.name == name)
        .unwrap_or_else(|| panic!("no loop {name} in the report"))
}

pub fn fault<'a>(rep: &'a Report, name: &str) -> &'a flightloop_runtime::report::FaultReport {
    rep.faults
        .iter()
        .find(|f| f.name == name)
        .unwrap_or_else(|| panic!("no fault {name} in {:?}", rep.faults))
}

/// Samples fault `name` acted on; it must have acted.
pub fn injected(rep: &Report, name: &str) -> u64 {
    let f = fault(rep, name);
    assert!(f.injected > 0, "{name} never acted: {f:?}");
    f.injected
}

/// Events of `fault` in the run's ledger.csv: (time [s], side, port_of, seq).
pub fn ledger_rows(run_dir: &Path, fault: &str) -> Vec<(f64, String, String, u64)> {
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

/// The fixed-wing mission in lockstep for `total_s`, every sample of `topic` dropped for
/// `duration_s` from `start_s` (fault `name`).
pub fn fixed_wing_silence(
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

/// What a lockstep run's readers saw and did: per loop, its releases, every input's counts
/// and first detections, and its law counters (without the wall-clock ones).
pub fn lockstep_signature(rep: &Report) -> String {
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

/// A TCP port nobody listens on right now on loopback.
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}
