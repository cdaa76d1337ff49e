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
