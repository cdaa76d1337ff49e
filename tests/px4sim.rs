//! `flightloop px4-sim` against PX4's side of the simulator link played by pymavlink
//! (tests/mavlink/px4.py): the lockstep handshake (sensor time advances only when the
//! controls for the last sensor time have come back, one step of 4 ms each time), the
//! physics (at rest on the ground the accelerometer reads -g; a second at full throttle
//! climbs what thrust over weight gives), real time (time advances without controls), and
//! malformed or out-of-range controls refused without a step; and an airplane driven by
//! PX4's plane outputs rolls down the runway and climbs, its pitot read as 0.5 rho V^2.
mod common;
use common::*;

use serde_json::Value;
use std::process::{Child, Stdio};

/// The simulator on `port` with ideal sensors, writing into `dir`.
fn simulator(port: u16, dir: &Path, extra: &[&str]) -> Child {
    Command::new(exe())
        .args(["px4-sim", "--sensors", "ideal", "--wait", "60", "--listen"])
        .arg(format!("127.0.0.1:{port}"))
        .arg("--out")
        .arg(dir)
        .args(extra)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// PX4's side running `script`; what it saw.
fn px4(port: u16, dir: &Path, script: &str) -> Value {
    let out = dir.join("px4.json");
    let o = Command::new(python())
        .arg(format!(
            "{}/tests/mavlink/px4.py",
            env!("CARGO_MANIFEST_DIR")
        ))
        .args([
            "--connect",
            &format!("127.0.0.1:{port}"),
            "--script",
            script,
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("the tests' python");
    assert!(
        o.status.success(),
        "px4.py failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

fn ended(sim: Child, dir: &Path) -> Value {
    let o = sim.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "px4-sim failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(dir.join("px4sim.json")).unwrap()).unwrap()
}

fn times(g: &Value) -> Vec<i64> {
    g["seen"]["sensor"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["t"].as_i64().unwrap())
        .collect()
}

#[test]
fn lockstep_steps_only_when_the_controls_come_back() {
    let dir = tmp("px4-lockstep");
    let port = free_tcp_port();
    let sim = simulator(port, &dir, &[]);
    let g = px4(port, &dir, "lockstep");
    let s = ended(sim, &dir);
    // 250 Hz: every HIL_SENSOR 4000 us after the one before, none skipped, none repeated.
    let t = times(&g);
    assert!(t.len() > 500, "{} sensors", t.len());
    assert!(t.windows(2).all(|w| w[1] - w[0] == 4000), "{t:?}");
    // Held for half a second of wall time: no sensor of a later time came.
    assert_eq!(g["sensors_while_held"], 0);
    assert_eq!(
        g["after_answer"].as_i64().unwrap(),
        g["held_at"].as_i64().unwrap() + 4000
    );
    // At rest on the ground: the accelerometer reads the reaction to gravity, -g in body z
    // (the x500 file's g = 9.81; f32 on the wire).
    for z in g["idle_zacc"].as_array().unwrap() {
        assert!((z.as_f64().unwrap() + 9.81).abs() < 1e-5, "{z}");
    }
    // One second at full throttle from rest: a = 4 k w_max^2 / m - g = 6.75 m/s^2, lifted
    // after the motors' lag: 0.5 a (1 s - tau)^2 with tau 0..40 ms, 3.11..3.38 m.
    let from = g["climb_from_us"].as_f64().unwrap() * 1e-6 - 0.004;
    let rows = trajectory_rows(&dir);
    let at = |t: f64| {
        rows.iter()
            .find(|r| (r[0] - t).abs() < 1e-6)
            .unwrap_or_else(|| panic!("no row at {t}"))
            .clone()
    };
    assert_eq!(at(from)[3], 0.0, "on the ground before");
    let h = -at(from + 1.0)[3];
    assert!((3.11..3.38).contains(&h), "climbed {h} m");
    // GPS at 10 Hz of simulated time, climbing with the vehicle (it lags 100 ms).
    let gps = g["seen"]["gps"].as_array().unwrap();
    let span_s = (t[t.len() - 1] - t[0]) as f64 * 1e-6;
    assert!(
        (gps.len() as f64 - span_s * 10.0).abs() <= 2.0,
        "{} fixes",
        gps.len()
    );
    let alts: Vec<i64> = gps.iter().map(|x| x["alt"].as_i64().unwrap()).collect();
    assert!(alts[alts.len() - 1] - alts[0] > 2000, "{alts:?}");
    // Every step answered, nothing refused.
    assert_eq!(s["controls_received"], s["steps"]);
    assert!(s["refused"].as_object().unwrap().is_empty(), "{s}");
    assert_eq!(s["ended"], "PX4 closed the connection");
}

#[test]
fn in_real_time_sensor_time_advances_without_controls() {
    let dir = tmp("px4-realtime");
    let port = free_tcp_port();
    let sim = simulator(port, &dir, &["--realtime"]);
    let g = px4(port, &dir, "realtime");
    let s = ended(sim, &dir);
    let t = times(&g);
    assert!(t.len() >= 2, "{t:?}");
    assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
    assert_eq!(s["controls_received"], 0);
}

#[test]
fn malformed_and_out_of_range_controls_are_refused_without_a_step() {
    let dir = tmp("px4-malformed");
    let port = free_tcp_port();
    let sim = simulator(port, &dir, &[]);
    let g = px4(port, &dir, "malformed");
    let s = ended(sim, &dir);
    assert_eq!(g["sensors_while_refused"], 0);
    // 50 valid answers: 50 steps on from the first sensor.
    assert_eq!(
        g["last"].as_i64().unwrap(),
        g["first"].as_i64().unwrap() + 50 * 4000
    );
    let r = &s["refused"];
    assert_eq!(r["non_finite_control"], 1, "{s}");
    assert_eq!(r["control_out_of_range"], 1, "{s}");
    assert!(r["not_mavlink"].as_u64().unwrap() >= 1, "{s}");
}

#[test]
fn an_airplane_on_px4s_plane_outputs_rolls_down_the_runway_and_climbs() {
    let dir = tmp("px4-plane");
    let port = free_tcp_port();
    let sim = simulator(port, &dir, &["--vehicle", "aerosonde"]);
    let g = px4(port, &dir, "takeoff");
    let s = ended(sim, &dir);
    let t = times(&g);
    assert!(t.windows(2).all(|w| w[1] - w[0] == 4000), "lockstep");
    assert_eq!(s["controls_received"], s["steps"]);
    assert!(s["refused"].as_object().unwrap().is_empty(), "{s}");
    // It rolls north along the runway (east and down stay 0), then flies and climbs.
    let rows = trajectory_rows(&dir);
    let first_airborne = rows
        .iter()
        .position(|r| r[3] < 0.0)
        .expect("it never left the runway");
    assert!(
        first_airborne > 250,
        "airborne after {first_airborne} steps"
    );
    for r in &rows[..first_airborne] {
        assert!(r[3] == 0.0 && r[2].abs() < 1e-6 && r[4] >= 0.0, "{r:?}");
    }
    let lo = &rows[first_airborne];
    assert!(lo[1] > 20.0 && lo[4] > 15.0, "lift-off at {lo:?}");
    let last = rows.last().unwrap();
    assert!(
        -last[3] > 5.0 && last[6] < 0.0,
        "climbed {} m: {last:?}",
        -last[3]
    );
    // The pitot: HIL_SENSOR's differential pressure is the dynamic pressure of the airspeed
    // (still air, ideal sensors: the velocity), 0.5 rho V^2 with the Aerosonde's rho
    // 1.2682 kg/m^3, in hPa. The row of sensor time t is the state the sensors read.
    let sensors = g["seen"]["sensor"].as_array().unwrap();
    let mut checked = 0;
    for x in sensors.iter().step_by(100) {
        let ts = x["t"].as_f64().unwrap() * 1e-6;
        let Some(r) = rows.iter().find(|r| (r[0] - ts).abs() < 1e-6) else {
            continue;
        };
        let v2 = r[4] * r[4] + r[5] * r[5] + r[6] * r[6];
        let dp = x["diff_pressure"].as_f64().unwrap();
        let want = 0.5 * 1.2682 * v2 / 100.0;
        assert!(
            (dp - want).abs() <= 1e-5 * want.max(1.0),
            "{dp} hPa at {ts} s, {want} hPa"
        );
        checked += 1;
    }
    assert!(checked > 10, "{checked} sensors checked");
}

#[test]
fn a_bad_rate_is_refused_with_the_reason() {
    let out = run(&["px4-sim", "--rate-hz", "300", "--wait", "0"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--rate-hz 300: give a divisor of 1000"));
}

#[test]
fn a_home_off_the_globe_and_bad_durations_are_refused_before_listening() {
    for (args, why) in [
        (
            vec!["--home", "200", "400", "1e12"],
            "--home 200,400,1000000000000: give latitude",
        ),
        (
            vec!["--home", "nan", "8", "488"],
            "--home NaN,8,488: give latitude",
        ),
        (
            vec!["--duration=-1"],
            "--duration -1: give a positive number",
        ),
        (
            vec!["--duration", "nan"],
            "--duration NaN: give a positive number",
        ),
        (vec!["--wait=-1"], "--wait -1: give 0 to 86400 s"),
    ] {
        let mut a = vec!["px4-sim", "--listen", "127.0.0.1:0"];
        a.extend_from_slice(&args);
        let out = run(&a);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(why),
            "{args:?}: {err}"
        );
    }
}
