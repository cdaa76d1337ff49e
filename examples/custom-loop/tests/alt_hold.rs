//! The example's own kind flown by flightloop's command line in the example's binary: real
//! loop processes over iceoryx2, in lockstep (deterministic, so the assertions are about the
//! control law, not the machine).

use std::process::Command;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_custom-loop"))
        .args(args)
        .output()
        .expect("the custom-loop binary runs")
}

#[test]
fn the_binary_knows_its_own_kind_next_to_the_built_in_ones() {
    let out = run(&["kinds"]);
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
    let out = run(&["check", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("params.altitude_m"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn alt_hold_climbs_to_its_setpoint_and_holds_it_in_lockstep() {
    let runs = std::env::temp_dir().join(format!("custom-loop-runs-{}", std::process::id()));
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/alt-hold.toml");
    let out = run(&[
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
    std::fs::remove_dir_all(&runs).ok();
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
    let out = run(&["kinds"]);
    assert!(!String::from_utf8_lossy(&out.stderr).contains(warning));
}
