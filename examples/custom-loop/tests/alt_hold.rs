//! The example's own kind flown by flightloop's command line in the example's binary: real
//! loop processes over iceoryx2, in lockstep (deterministic, so the assertions are about the
//! control law, not the machine).

use std::process::Command;

// The workspace's own Python helper (a virtual environment with tests/requirements.txt).
#[path = "../../../tests/common/python.rs"]
mod python;

fn run_cmd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_custom-loop"))
        .args(args)
        .output()
        .expect("the custom-loop binary runs")
}

#[test]
fn the_binary_knows_its_own_kind_next_to_the_built_in_ones() {
    let out = run_cmd(&["kinds"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("alt.hold"), "{text}");
    assert!(text.contains("quad.attitude"), "{text}");
    // Its parameters are checked like a built-in kind's, before any process starts.
    let dir = std::env::temp_dir().join(format!("custom-loop-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/alt-hold.toml"))
        .unwrap()
        .replace("altitude_m = 12.0 }", "altitude_m = -3.0 }");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, cfg).unwrap();
    let out = run_cmd(&["check", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("params.altitude_m"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn alt_hold_climbs_to_its_setpoint_and_holds_it_in_lockstep() {
    let runs = std::env::temp_dir().join(format!("custom-loop-runs-{}", std::process::id()));
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/alt-hold.toml");
    let out = run_cmd(&[
        "run",
        cfg,
        "--lockstep",
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let loops = rep["loops"].as_array().unwrap();
    let of = |n: &str| loops.iter().find(|l| l["name"] == n).unwrap();
    // The example's loop ran in its own process at its own rate: 10 s x 100 Hz.
    assert_eq!(of("alt")["kind"], "alt.hold");
    assert_eq!(of("alt")["releases"], 1000);
    // From 10 m to the 12 m it holds: within 5 cm at the end of the 10 s (the closed loop
    // s^3 + kd s^2 + kp s + ki = 0 has its slowest pole near -0.3 1/s, nearly cancelled by
    // the PI zero at -ki/kp = -0.25 1/s), and never 0.5 m past it.
    let traj = std::fs::read_to_string(
        std::fs::read_dir(&runs)
            .unwrap()
            .flatten()
            .next()
            .unwrap()
            .path()
            .join("trajectory.csv"),
    )
    .unwrap();
    let h: Vec<f64> = traj
        .lines()
        .skip(1)
        .map(|l| -l.split(',').nth(3).unwrap().parse::<f64>().unwrap())
        .collect();
    let last = *h.last().unwrap();
    let peak = h.iter().cloned().fold(f64::MIN, f64::max);
    assert!((last - 12.0).abs() < 0.05, "final altitude {last}");
    assert!(peak < 12.5, "peak {peak}");
    assert!((h[0] - 10.0).abs() < 0.01, "start {}", h[0]);
    let run_dir = std::fs::read_dir(&runs)
        .unwrap()
        .flatten()
        .next()
        .unwrap()
        .path();
    the_example_s_own_sample_type_is_in_run_mcap(&run_dir);
    the_example_s_loop_replays_with_its_own_type(&run_dir);
    std::fs::remove_dir_all(&runs).ok();
}

/// The recorder knows `AltHoldStatus` only because this binary registered it: Python's
/// `mcap` reader with the ROS 2 decoder (an independent reader) finds its channel under its
/// own schema and decodes every sample of the 1000 releases, the error from 2 m (10 m
/// towards 12 m) to under the 5 cm the trajectory ends within.
fn the_example_s_own_sample_type_is_in_run_mcap(run: &std::path::Path) {
    let script = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    rows, schema = [], None
    for sch, ch, msg, m in r.iter_decoded_messages(topics=["alt_status"]):
        schema = sch.name
        rows.append([m.header.seq, m.altitude_error_m, m.climb_accel, m.thrust])
print(json.dumps({"schema": schema, "rows": rows}))
"#;
    let out = Command::new(python::python())
        .arg("-c")
        .arg(script)
        .arg(run.join("run.mcap"))
        .output()
        .expect("the tests' python");
    assert!(
        out.status.success(),
        "the Python MCAP reader failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["schema"], "flightloop/msg/AltHoldStatus");
    let rows = v["rows"].as_array().unwrap();
    let col = |i: usize, j: usize| rows[i][j].as_f64().unwrap();
    // One sample a release from the first (the plant's state is there at t = 0 in
    // lockstep), none missed: sequence numbers 1..=n.
    assert!((999..=1000).contains(&rows.len()), "{} samples", rows.len());
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[0].as_u64(), Some(i as u64 + 1), "seq of sample {i}");
        let thrust = r[3].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&thrust), "thrust {thrust}");
    }
    assert!((col(0, 1) - 2.0).abs() < 0.01, "first error {}", col(0, 1));
    let last = rows.len() - 1;
    assert!(col(last, 1).abs() < 0.05, "last error {}", col(last, 1));
    // Climbing at first: a positive error asks for a positive climb acceleration.
    assert!(col(0, 2) > 0.0, "first climb acceleration {}", col(0, 2));
}

/// Replay feeds the loop its recorded inputs and compares what it publishes with the
/// recording, the example's own topic included, sample for sample.
fn the_example_s_loop_replays_with_its_own_type(run: &std::path::Path) {
    let out = run_cmd(&["replay", run.to_str().unwrap(), "--loop", "alt", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
    assert!(
        out.status.success(),
        "{}\n{v:#}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(v["reproduced"], true, "{v:#}");
    let outputs = v["outputs"].as_array().unwrap();
    let status = outputs
        .iter()
        .find(|o| o["topic"] == "alt_status")
        .unwrap_or_else(|| panic!("no alt_status output: {v:#}"));
    let recorded = status["recorded"].as_u64().unwrap();
    assert!(recorded >= 999, "{status}");
    assert_eq!(status["identical"].as_u64(), Some(recorded), "{status}");
}

#[test]
fn the_book_s_short_loop_is_the_one_that_builds_here() {
    // The book's "Write your own loop" (docs/own-loop.md) shows src/bin/level.rs, which
    // cargo builds with the example: the two must stay the same text.
    let readme = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/own-loop.md"
    ))
    .unwrap();
    let at = readme
        .find("The thirty-line version")
        .expect("the section in docs/own-loop.md");
    let start = readme[at..].find("```rust\n").unwrap() + at + "```rust\n".len();
    let end = readme[start..].find("```\n").unwrap() + start;
    let file =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/src/bin/level.rs")).unwrap();
    assert_eq!(&readme[start..end], file);
    // And it runs: `kinds` lists its kind.
    let out = Command::new(env!("CARGO_BIN_EXE_level"))
        .arg("kinds")
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("level: level attitude, half thrust"));
}

#[test]
fn a_binary_without_the_rt_allocator_is_told_that_release_allocations_are_not_counted() {
    let warning = "does not run on flightloop_runtime::alloc::RtAllocator";
    let out = Command::new(env!("CARGO_BIN_EXE_plain-allocator"))
        .arg("kinds")
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(warning));
    // With it (this crate's own binary), no warning.
    let out = run_cmd(&["kinds"]);
    assert!(!String::from_utf8_lossy(&out.stderr).contains(warning));
}

#[test]
fn the_example_compiles_none_of_the_tools() {
    // flightloop without its default features: no Zenoh, MAVLink, MCAP or Foxglove in the example's
    // own build (its tests add the recorder, a dev-dependency), as `cargo tree` resolves it.
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "tree",
            "-p",
            "custom-loop",
            "-e",
            "normal",
            "--prefix",
            "none",
        ])
        .args(["--offline", "--locked"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    let has = |name: &str| tree.lines().any(|l| l.starts_with(&format!("{name} v")));
    assert!(has("flightloop") && has("iceoryx2"), "{tree}");
    for tool in [
        "zenoh",
        "mavlink",
        "mcap",
        "quinn",
        "flightloop-zenoh",
        "flightloop-mavlink",
        "flightloop-record",
        "flightloop-foxglove",
        "foxglove",
        "tokio-tungstenite",
    ] {
        assert!(!has(tool), "{tool} is in the example's tree:\n{tree}");
    }
}
