//! The plant command line: `trim`, `linearize`, `modes`, `plant derivatives`.

use serde_json::Value;
use std::process::Command;

fn flightloop(args: &[&str]) -> (i32, Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_flightloop"))
        .args(args)
        .output()
        .unwrap();
    let v = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
    (
        out.status.code().unwrap_or(-1),
        v,
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn trim_reports_the_state_inputs_and_residual() {
    let (code, v, err) = flightloop(&["trim", "--vehicle", "aerosonde", "--va", "25", "--json"]);
    assert_eq!(code, 0, "{err}");
    assert!(v["residual"].as_f64().unwrap() < 1e-8);
    let de = v["input"]["delta_e"].as_f64().unwrap();
    assert!((de + 0.1248).abs() < 1e-3, "{de}");
    // The trim state holds: u^2 + w^2 = Va^2 at beta = 0.
    let (u, w) = (
        v["state"]["u"].as_f64().unwrap(),
        v["state"]["w"].as_f64().unwrap(),
    );
    assert!(((u * u + w * w).sqrt() - 25.0).abs() < 1e-9);
    let (code, _, err) = flightloop(&["trim", "--vehicle", "aerosonde", "--va", "8"]);
    assert_eq!(code, 2);
    assert!(err.contains("no trim at Va = 8 m/s"), "{err}");
    let (code, _, err) = flightloop(&["trim", "--vehicle", "boeing747"]);
    assert_eq!(code, 2);
    assert!(err.contains("unknown vehicle \"boeing747\""), "{err}");
}

#[test]
fn derivatives_rigid_body_part_and_full_model() {
    // 22 N forward on the 11 kg Aerosonde at rest, level: U' = 2 m/s^2, nothing else moves.
    let (code, v, err) = flightloop(&[
        "plant",
        "derivatives",
        "--vehicle",
        "aerosonde",
        "--state",
        "{\"pd\": -100}",
        "--forces",
        "[22, 0, 0]",
        "--moments",
        "[0, 0, 0]",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!((v["derivative"]["u"].as_f64().unwrap() - 2.0).abs() < 1e-12);
    assert_eq!(v["derivative"]["q"].as_f64().unwrap(), 0.0);
    // The full model at rest with no throttle: gravity only, W' = g.
    let (code, v, err) = flightloop(&[
        "plant",
        "derivatives",
        "--vehicle",
        "aerosonde",
        "--state",
        "{}",
        "--input",
        "{\"delta_t\": 0}",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!((v["derivative"]["w"].as_f64().unwrap() - 9.81).abs() < 1e-12);
    assert!((v["force"]["gravity"][2].as_f64().unwrap() - 11.0 * 9.81).abs() < 1e-9);
    let (code, _, err) = flightloop(&[
        "plant",
        "derivatives",
        "--vehicle",
        "x500",
        "--state",
        "{\"speed\": 1}",
        "--input",
        "[0,0,0,0]",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("--state.speed: unknown field"), "{err}");
}

#[test]
fn linearize_and_modes() {
    let (code, v, err) = flightloop(&[
        "linearize",
        "--vehicle",
        "aerosonde",
        "--va",
        "25",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(
        v["longitudinal"]["states"],
        serde_json::json!(["u", "alpha", "q", "theta"])
    );
    assert_eq!(
        v["lateral"]["inputs"],
        serde_json::json!(["delta_a", "delta_r"])
    );
    assert_eq!(v["full"]["a"].as_array().unwrap().len(), 12);
    assert_eq!(v["lon_transfer_functions"].as_array().unwrap().len(), 8);
    let names: Vec<&str> = v["lat_modes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, vec!["roll", "Dutch roll", "spiral"]);
    let (code, v, err) = flightloop(&["modes", "--a", "[[0, 1], [-4, -0.4]]", "--json"]);
    assert_eq!(code, 0, "{err}");
    assert!((v[0]["wn"].as_f64().unwrap() - 2.0).abs() < 1e-12);
    let (code, _, err) = flightloop(&["modes", "--a", "[[0, 1], [-4]]"]);
    assert_eq!(code, 2);
    assert!(err.contains("row 1 has 1 entries, row 0 has 2"), "{err}");
}

#[test]
fn bad_plant_inputs_get_errors_not_panics_or_silent_answers() {
    // Hover: the alpha / beta models divide by the airspeed.
    let (code, _, err) = flightloop(&["linearize", "--vehicle", "x500", "--va", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--va 0: the longitudinal and lateral models (1.42-1.46) use alpha")
            && !err.contains("panicked"),
        "{err}"
    );
    let (code, _, err) = flightloop(&["linearize", "--vehicle", "x500", "--va", "0.001"]);
    assert_eq!(code, 2, "{err}");
    // An input outside the actuators' range is refused, not clipped silently.
    let (code, _, err) = flightloop(&[
        "plant",
        "derivatives",
        "--vehicle",
        "aerosonde",
        "--state",
        r#"{"u": 25}"#,
        "--input",
        r#"{"delta_t": 7}"#,
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("--input.delta_t: 7 is outside its range 0..1"),
        "{err}"
    );
    // Vehicle files: limits ordered, failsafes within the actuators' ranges.
    let dir = std::env::temp_dir().join(format!("fl-plant-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let aero = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/plant/vehicles/aerosonde.toml"
    ))
    .unwrap();
    let x500 = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/plant/vehicles/x500.toml"
    ))
    .unwrap();
    let cases = [
        (
            aero.replace("max_deflection_rad = 0.5", "max_deflection_rad = -0.5"),
            "actuators.max_deflection_rad must be in (0, pi/2) (got -0.5)",
        ),
        (
            with_failsafe(&aero, "throttle", "7.0"),
            "failsafe.throttle = 7 is outside the throttle's range 0..1",
        ),
        (
            with_failsafe(&x500, "motor", "-3.0"),
            "failsafe.motor = -3 is outside the motor command's range 0..1",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let f = dir.join(format!("v{i}.toml"));
        std::fs::write(&f, text).unwrap();
        let (code, _, err) = flightloop(&["trim", "--vehicle", f.to_str().unwrap(), "--va", "25"]);
        assert_eq!(code, 2, "{want}: {err}");
        assert!(
            err.contains(want) && !err.contains("panicked"),
            "expected {want:?} in {err}"
        );
    }
}

/// The vehicle file with `[failsafe]`'s `key` set to `value`.
fn with_failsafe(text: &str, key: &str, value: &str) -> String {
    let mut in_failsafe = false;
    text.lines()
        .map(|l| {
            if l.starts_with('[') {
                in_failsafe = l.trim() == "[failsafe]";
            }
            if in_failsafe && l.trim_start().starts_with(&format!("{key} ")) {
                format!("{key} = {value}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_closed_pipe_ends_a_printing_command_quietly() {
    use std::io::Read;
    // 20 000 Bode points: far more than a pipe buffer holds, so the writer meets the closed
    // pipe. A CLI ends there without a panic (as ripgrep does), killed by SIGPIPE.
    let w: Vec<String> = (1..=20_000)
        .map(|i| format!("{}", i as f64 * 1e-3))
        .collect();
    let input = format!(r#"{{"num": [1], "den": [1, 1], "w": [{}]}}"#, w.join(","));
    let f = std::env::temp_dir().join(format!("fl-bode-{}.json", std::process::id()));
    std::fs::write(&f, input).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_flightloop"))
        .args(["design", "bode", "--input", f.to_str().unwrap(), "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 16];
    child
        .stdout
        .as_mut()
        .unwrap()
        .read_exact(&mut first)
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !err.contains("panicked") && !err.contains("Broken pipe"),
        "{err}"
    );
    use std::os::unix::process::ExitStatusExt;
    assert!(
        out.status.success() || out.status.signal() == Some(libc::SIGPIPE),
        "{:?}",
        out.status
    );
}
