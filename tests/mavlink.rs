//! The MAVLink bridge against an independent implementation: pymavlink (tests/mavlink/gcs.py)
//! is the ground station. Real runs of the default mission with `[mavlink]`:
//! - in lockstep, every ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT the ground
//!   station decoded equals the plant's trajectory at the message's time;
//! - in real time, the parameter protocol lists, sets and reads back a live parameter
//!   (refusing an out-of-range one), MAV_CMD_INJECT_FAILURE injects a motor failure the
//!   report and ledger show (and refuses a unit flightloop does not simulate), and malformed
//!   packets and a system that is not allowed change nothing;
//! - with a signing key, signed commands are accepted, unsigned, foreign-key and replayed
//!   ones refused and counted, and the telemetry is signed;
//! - a loop that flies its failsafe is named in a STATUSTEXT and the HEARTBEAT turns
//!   CRITICAL until it has recovered.
mod common;
use common::*;

use flightloop::mavlink::config::bridge_in;
use flightloop_plant::rotation::quat_to_euler;
use serde_json::Value;
use std::process::{Child, Stdio};

/// MAV_RESULT values.
const ACCEPTED: i64 = 0;
const UNSUPPORTED: i64 = 3;
const IN_PROGRESS: i64 = 5;

/// A UDP port nobody uses right now on loopback.
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts the ground station listening on `port`, running `actions`.
fn gcs(port: u16, out: &Path, actions: &str, key: Option<&str>) -> Child {
    gcs_with(port, out, actions, key, &[])
}

/// The ground station with more arguments (`--waypoints JSON`).
fn gcs_with(port: u16, out: &Path, actions: &str, key: Option<&str>, extra: &[&str]) -> Child {
    let mut args: Vec<&str> = extra.to_vec();
    if let Some(k) = key {
        args.extend(["--key", k]);
    }
    station("gcs.py", port, out, actions, &args)
}

/// Starts ground-station script `script` of tests/mavlink/ listening on `port`, running
/// `actions`, once it says its socket is bound (heartbeats sent before would be lost).
fn station(script: &str, port: u16, out: &Path, actions: &str, extra: &[&str]) -> Child {
    let script = format!("{}/tests/mavlink/{script}", env!("CARGO_MANIFEST_DIR"));
    let mut child = Command::new(python())
        .arg(&script)
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .arg("--out")
        .arg(out)
        .args(["--actions", actions, "--seconds", "2"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the tests' python");
    let mut o = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut o, &mut line).unwrap();
    assert_eq!(line.trim(), "listening", "{script} did not start");
    // Whatever else it prints is read, so that it never writes into a closed pipe.
    std::thread::spawn(move || std::io::copy(&mut o, &mut std::io::sink()));
    child
}

/// The ground station's findings, once it has ended.
fn findings(child: Child, out: &Path) -> Value {
    let o = child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "the ground station failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
}

/// The default mission with a `[mavlink]` table sending to `port` (plus `extra` lines).
fn config(dir: &Path, port: u16, extra: &str) -> PathBuf {
    let path = dir.join("quad.toml");
    std::fs::write(
        &path,
        format!(
            "{}\n[mavlink]\nendpoints = [\"127.0.0.1:{port}\"]\n{extra}",
            default_config_text()
        ),
    )
    .unwrap();
    path
}

fn seen<'a>(g: &'a Value, name: &str) -> &'a Vec<Value> {
    g["seen"][name]
        .as_array()
        .unwrap_or_else(|| panic!("the ground station saw no {name}: {}", g["seen"]))
}

/// The bridge counted at least one refusal of each reason in `why`.
fn refused_each(m: &flightloop::mavlink::config::BridgeReport, why: &[&str]) {
    for w in why {
        assert!(
            m.refused.get(*w).copied().unwrap_or(0) >= 1,
            "{w}: {:?}",
            m.refused
        );
    }
}

/// Runs loop set `cfg` in real time for `seconds` into `dir/runs`: its report.
fn realtime(cfg: &Path, seconds: &str, dir: &Path) -> flightloop_runtime::report::Report {
    let runs = dir.join("runs");
    report_of(&run(&[
        "run",
        cfg.to_str().unwrap(),
        "--duration",
        seconds,
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ]))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn telemetry_equals_the_trajectory_at_the_same_time() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-telemetry");
    let port = free_port();
    let out = dir.join("gcs.json");
    let station = gcs(port, &out, "", None);
    let cfg = config(&dir, port, "");
    let (rep, run_dir) = lockstep_file(&cfg, "8", &dir);
    let g = findings(station, &out);
    // HEARTBEAT: a quadrotor (MAV_TYPE 2), generic autopilot (0), system 1, component 1,
    // armed (MAV_MODE_FLAG_SAFETY_ARMED, 128) while it flies.
    let hb = &g["heartbeat"];
    assert_eq!(
        (hb["type"].as_i64(), hb["autopilot"].as_i64()),
        (Some(2), Some(0))
    );
    assert_eq!(
        (hb["system"].as_i64(), hb["component"].as_i64()),
        (Some(1), Some(1))
    );
    let armed = seen(&g, "HEARTBEAT")
        .iter()
        .any(|h| h["base_mode"].as_i64().unwrap() & 128 != 0);
    assert!(armed, "no armed heartbeat");
    // The plant's trajectory by millisecond of simulated time.
    let rows: std::collections::HashMap<i64, Vec<f64>> = trajectory_rows(&run_dir)
        .into_iter()
        .map(|r| ((r[0] * 1000.0).round() as i64, r))
        .collect();
    let at = |m: &Value| -> &Vec<f64> {
        let t = m["time_boot_ms"].as_i64().unwrap();
        rows.get(&t)
            .unwrap_or_else(|| panic!("no trajectory row at {t} ms"))
    };
    // Every message of the 8 simulated seconds, each on its own time: at 20 Hz, 160
    // attitudes 50 ms apart from 1 ms on. In lockstep none is missing: the bridge holds the
    // master back as the recorder does (its tap of the lockstep bells); without it a
    // descheduled bridge lost what passed its buffer (148 and 130 of 160 seen here).
    let att = seen(&g, "ATTITUDE");
    let times: Vec<i64> = att
        .iter()
        .map(|m| m["time_boot_ms"].as_i64().unwrap())
        .collect();
    assert_eq!(times, (0..160).map(|i| 1 + 50 * i).collect::<Vec<_>>());
    for m in att {
        let r = at(m);
        let (roll, pitch, yaw) = quat_to_euler([r[7], r[8], r[9], r[10]]);
        // f32 on the wire: 7 digits, 1e-6 rad on angles within pi.
        for (got, want) in [(&m["roll"], roll), (&m["pitch"], pitch), (&m["yaw"], yaw)] {
            assert!((f(got) - want).abs() < 1e-6, "{m}: want {want}");
        }
        assert!((f(&m["rollspeed"]) - r[11]).abs() < 1e-6, "{m}");
    }
    let lp = seen(&g, "LOCAL_POSITION_NED");
    assert_eq!(lp.len(), 80, "LOCAL_POSITION_NED at 10 Hz");
    for m in lp {
        let r = at(m);
        for (k, i) in [
            ("x", 1),
            ("y", 2),
            ("z", 3),
            ("vx", 4),
            ("vy", 5),
            ("vz", 6),
        ] {
            // f32: 1e-6 relative, 1e-6 m at the origin.
            let tol = 1e-6 * (1.0 + r[i].abs());
            assert!((f(&m[k]) - r[i]).abs() < tol, "{k}: {m} against {}", r[i]);
        }
    }
    // GLOBAL_POSITION_INT: home (PX4's SITL home) plus the NED offset on a sphere of
    // radius 6371007.2 m; 1e-7 deg and 1 mm are the message's units.
    let (lat0, lon0, alt0) = (47.397742f64, 8.545594f64, 488.0f64);
    let radius = 6_371_007.2f64;
    for m in seen(&g, "GLOBAL_POSITION_INT") {
        let r = at(m);
        let lat = lat0 + (r[1] / radius).to_degrees();
        let lon = lon0 + (r[2] / (radius * lat0.to_radians().cos())).to_degrees();
        assert!((f(&m["lat"]) - lat * 1e7).abs() <= 1.0, "{m}");
        assert!((f(&m["lon"]) - lon * 1e7).abs() <= 1.0, "{m}");
        assert!((f(&m["relative_alt"]) + r[3] * 1000.0).abs() <= 1.0, "{m}");
        assert!((f(&m["alt"]) - (alt0 - r[3]) * 1000.0).abs() <= 1.0, "{m}");
    }
    // The rest arrives too, at its rate.
    for (name, least) in [
        ("ATTITUDE_QUATERNION", 75),
        ("VFR_HUD", 30),
        ("HIGHRES_IMU", 75),
        ("SERVO_OUTPUT_RAW", 38),
        ("SYS_STATUS", 7),
        ("GPS_RAW_INT", 30),
        ("HOME_POSITION", 1),
    ] {
        assert!(
            seen(&g, name).len() >= least,
            "{name}: {}",
            seen(&g, name).len()
        );
    }
    // SYS_STATUS: every simulated sensor present, enabled and, with fresh samples, healthy.
    // The first may come before the bridge has read the plant's first sensor sample (the
    // plant publishes the state first): not yet healthy, which is true.
    for m in seen(&g, "SYS_STATUS").iter().skip(1) {
        let present = m["onboard_control_sensors_present"].as_i64().unwrap();
        assert!(present & 0b111 == 0b111, "gyro, accel, mag: {m}");
        assert_eq!(
            m["onboard_control_sensors_health"].as_i64(),
            Some(present),
            "{m}"
        );
    }
    // Motors of a hovering x500: PWM between idle and full, the same on all four within
    // the attitude loop's authority.
    for m in seen(&g, "SERVO_OUTPUT_RAW") {
        for k in ["servo1_raw", "servo2_raw", "servo3_raw", "servo4_raw"] {
            let us = m[k].as_i64().unwrap();
            assert!((1000..=2000).contains(&us), "{k} = {us}");
        }
    }
    let m = bridge_in(&rep, None).expect("the report's MAVLink section");
    assert!(m.sent["ATTITUDE"] >= att.len() as u64);
    assert!(m.refused.is_empty(), "{:?}", m.refused);
    assert!(m.latency_us.is_none(), "no wall-clock latency in lockstep");
}

#[test]
fn a_ground_station_sets_a_parameter_injects_a_failure_and_cannot_break_the_run() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-commands");
    let port = free_port();
    let out = dir.join("gcs.json");
    let station = gcs(port, &out, "version,params,inject,malformed,foreign", None);
    let cfg = config(&dir, port, "failure_s = 2.0\n");
    let rep = realtime(&cfg, "14", &dir);
    let run_dir = only_run_dir(&dir.join("runs"));
    let g = findings(station, &out);
    let a = &g["actions"];
    // The parameter list: every live parameter of the set, with the values the loops run.
    let p = &a["params"];
    assert_eq!(p["count"].as_i64(), Some(12), "{p}");
    assert_eq!(p["list"].as_object().unwrap().len(), 12, "{p}");
    assert_eq!(f(&p["list"]["position.kp"]), 0.65f32 as f64);
    assert_eq!(f(&p["list"]["positio.v_max_xy"]), 3.0);
    assert_eq!(f(&p["list"]["attitude.wn"]), 12.0);
    // Set and read back; the out-of-range set answered with the value as it stays.
    assert_eq!(f(&p["set"]), 4.5);
    assert_eq!(f(&p["read"]), 4.5);
    assert_eq!(f(&p["out_of_range"]), 0.65f32 as f64);
    // Malformed packets and a foreign system: the value is still 4.5.
    assert_eq!(f(&a["malformed"]["after"]), 4.5);
    assert_eq!(f(&a["foreign"]["after"]), 4.5);
    // AUTOPILOT_VERSION: MAVLink 2 (8192), integer missions (4), parameters cast to float
    // (PARAM_ENCODE_C_CAST, 131072).
    assert_eq!(
        a["version"]["capabilities"],
        8192 + 4 + 131072,
        "{}",
        a["version"]
    );
    // The failure: in progress, then accepted; a battery failure is not simulated.
    let acks: Vec<i64> = a["inject"]["acks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    assert_eq!(acks, vec![IN_PROGRESS, ACCEPTED]);
    assert_eq!(a["inject"]["battery"].as_i64(), Some(UNSUPPORTED));
    let texts: Vec<&str> = seen(&g, "STATUSTEXT")
        .iter()
        .map(|t| t["text"].as_str().unwrap())
        .collect();
    assert!(
        texts.iter().any(|t| t.starts_with("motor 1 off")),
        "{texts:?}"
    );
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("position.kp: 500 refused")),
        "{texts:?}"
    );
    // In the run's report: the change (by MAVLink, from system 255), the fault on motor 1's
    // channel with the samples it set, and the bridge's counts.
    let change = rep
        .param_changes
        .iter()
        .find(|c| c.change.name == "kp_z")
        .expect("the kp_z change in the report");
    assert_eq!((change.change.old, change.change.new), (3.0, 4.5));
    assert!(change
        .change
        .who
        .starts_with("MAVLink PARAM_SET from system 255"));
    assert_eq!(rep.param_changes.len(), 1, "nothing else was applied");
    let live = fault(&rep, "live-0");
    assert_eq!(live.at, "actuators");
    assert!(injected(&rep, "live-0") > 0);
    assert!(!ledger_rows(&run_dir, "live-0").is_empty());
    let m = bridge_in(&rep, None).expect("the report's MAVLink section");
    refused_each(
        &m,
        &[
            "bad_crc",
            "truncated",
            "mavlink1",
            "not_mavlink",
            "unknown_message",
            "system_not_allowed",
            "failure_unsupported",
        ],
    );
    // 500 and NaN.
    assert_eq!(m.refused.get("out_of_range"), Some(&2), "{:?}", m.refused);
    assert_eq!(m.accepted.len(), 2, "{:?}", m.accepted);
    assert_eq!(m.received.get("COMMAND_LONG"), Some(&3), "{:?}", m.received);
    let lat = m
        .latency_us
        .expect("sample-to-datagram latency in real time");
    assert!(lat.count > 100 && lat.p50 <= lat.p99 && lat.p99 <= lat.max);
    assert!(rep.files.contains(&"mavlink.json".to_string()));
    // The run itself was not disturbed by the refused packets: every loop ran to the end.
    assert!(!rep.interrupted);
    assert!(
        rep.process_events
            .iter()
            .all(|e| !e.failure && e.what == "exited normally"),
        "{:?}",
        rep.process_events
    );
}

#[test]
fn a_loop_flying_its_failsafe_is_named_to_the_ground_station_until_it_recovers() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-failsafe");
    let port = free_port();
    let out = dir.join("gcs.json");
    let station = gcs(port, &out, "", None);
    // The position loop's setpoints are lost for 2 s: the velocity loop sees them go stale
    // and flies its failsafe (hold, descend slowly), then takes them again.
    let cfg = config(
        &dir,
        port,
        "\n[[fault]]\nname = \"cut\"\nkind = \"drop\"\ntopic = \"velocity_sp\"\nstart_s = 4.0\nduration_s = 2.0\n",
    );
    let rep = realtime(&cfg, "10", &dir);
    let g = findings(station, &out);
    let texts: Vec<(i64, &str)> = seen(&g, "STATUSTEXT")
        .iter()
        .map(|t| (t["severity"].as_i64().unwrap(), t["text"].as_str().unwrap()))
        .collect();
    // MAV_SEVERITY_CRITICAL (2) when it starts, NOTICE (5) when it ends, in that order.
    let on = texts
        .iter()
        .position(|t| *t == (2, "velocity: failsafe"))
        .unwrap_or_else(|| panic!("no failsafe text: {texts:?}"));
    let off = texts
        .iter()
        .position(|t| *t == (5, "velocity: failsafe ended"))
        .unwrap_or_else(|| panic!("no failsafe-ended text: {texts:?}"));
    assert!(on < off, "{texts:?}");
    // HEARTBEAT: MAV_STATE_CRITICAL (5) while it lasts, ACTIVE (4) before and after.
    let states: Vec<i64> = seen(&g, "HEARTBEAT")
        .iter()
        .map(|h| h["system_status"].as_i64().unwrap())
        .collect();
    let critical = states.iter().position(|&s| s == 5);
    assert!(
        critical.is_some_and(|c| states[..c].contains(&4) && states[c..].contains(&4)),
        "{states:?}"
    );
    // The report agrees: the velocity loop flew failsafe releases during the cut (at 100 Hz,
    // at most the 2 s of it). The cut does not reach the attitude loop or the plant: their
    // setpoints and commands stay fresh. In real time on a shared host a stall of the
    // producer (tens of ms, MACHINE.md) can still make a few of their releases stale (CI saw
    // 6 of the attitude loop's 500 Hz releases), so the bound is 100 ms of releases, a
    // twentieth of what the 2 s cut would give them if it reached them.
    let fs = loop_of(&rep, "velocity").counters["failsafe_releases"];
    assert!(fs > 0.0 && fs <= 200.0, "velocity failsafe releases {fs}");
    for (l, rate_hz) in [("attitude", 500.0), ("plant", 1000.0)] {
        let n = loop_of(&rep, l).counters["failsafe_releases"];
        assert!(n <= 0.1 * rate_hz, "{l}: {n} failsafe releases");
    }
    // A loop other than the velocity loop is named only for such a stall, never for the cut.
    for l in ["attitude", "plant"] {
        let named = texts
            .iter()
            .any(|(_, t)| *t == format!("{l}: failsafe").as_str());
        let n = loop_of(&rep, l).counters["failsafe_releases"];
        assert!(
            !named || n > 0.0,
            "{l} named without a failsafe release: {texts:?}"
        );
    }
}

#[test]
fn with_a_key_only_signed_fresh_commands_are_accepted() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-signing");
    let key = "a1".repeat(32);
    let port = free_port();
    let out = dir.join("gcs.json");
    let station = gcs(port, &out, "params,unsigned,foreign,replay", Some(&key));
    let cfg = config(&dir, port, &format!("signing_key = \"{key}\"\n"));
    let rep = realtime(&cfg, "14", &dir);
    let g = findings(station, &out);
    // pymavlink with the key drops unsigned packets: the heartbeat it decoded was signed.
    assert_eq!(g["heartbeat"]["signed"], true);
    let a = &g["actions"];
    assert_eq!(f(&a["params"]["set"]), 4.5, "a signed set is applied");
    assert_eq!(
        f(&a["unsigned"]["after"]),
        4.5,
        "unsigned / foreign-key sets are not"
    );
    assert_eq!(
        f(&a["foreign"]["after"]),
        4.5,
        "a signed set from system 42 is not"
    );
    assert_eq!(f(&a["replay"]["first"]), 3.5);
    assert_eq!(f(&a["replay"]["back"]), 3.0);
    assert_eq!(f(&a["replay"]["after"]), 3.0, "the replayed copy is not");
    let m = bridge_in(&rep, None).expect("the report's MAVLink section");
    refused_each(
        &m,
        &[
            "unsigned",
            "bad_signature",
            "replayed",
            "system_not_allowed",
        ],
    );
    let kp_z: Vec<(f64, f64)> = rep
        .param_changes
        .iter()
        .filter(|c| c.change.name == "kp_z")
        .map(|c| (c.change.old, c.change.new))
        .collect();
    assert_eq!(kp_z, vec![(3.0, 4.5), (4.5, 3.5), (3.5, 3.0)]);
}

#[test]
fn an_uploaded_mission_is_flown_in_lockstep() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-mission");
    let port = free_port();
    let out = dir.join("gcs.json");
    let station = gcs(port, &out, "mission", None);
    let cfg = config(&dir, port, "");
    let (rep, run_dir) = lockstep_file(&cfg, "40", &dir);
    let g = findings(station, &out);
    let a = &g["actions"]["mission"];
    // Asked for item 0 then 1, accepted (MAV_MISSION_ACCEPTED 0); 40 items: no space (4).
    assert_eq!(a["asked"], serde_json::json!([0, 1]), "{a}");
    assert_eq!(a["ack"], 0, "{a}");
    assert_eq!(a["too_many"], 4, "{a}");
    // MAV_MISSION_INVALID (5) for a float item with a NaN latitude, and the upload counted
    // as refused (the mission flown stays the one uploaded before).
    assert_eq!(a["nan_item"], 5, "{a}");
    // Downloaded back: the same two points (1e-7 deg each way of the conversion), as
    // NAV_WAYPOINT (16) in the global frame with relative altitude (3).
    assert_eq!(a["count"], 2);
    let sent = a["sent"].as_array().unwrap();
    for (s, d) in sent.iter().zip(a["downloaded"].as_array().unwrap()) {
        assert!(
            (f(&s[0]) - f(&d[0])).abs() <= 2.0 && (f(&s[1]) - f(&d[1])).abs() <= 2.0,
            "{s} {d}"
        );
        assert_eq!(
            (f(&s[2]), d[3].as_i64(), d[4].as_i64()),
            (f(&d[2]), Some(3), Some(16))
        );
    }
    // The loop took it at a release: in the report (and so the ledger) as who sent it.
    let c = rep
        .param_changes
        .iter()
        .find(|c| c.change.name == "mission (waypoints)")
        .expect("the mission in the report's changes");
    assert_eq!((c.change.new, c.change.result.as_str()), (2.0, "applied"));
    assert!(c
        .change
        .who
        .starts_with("MAVLink mission upload from system 255"));
    // Then flown: within 1 m of the first new waypoint (its acceptance radius is 0.4 m),
    // then of the second, after the change.
    let wps = [[6.0, -4.0, -12.0], [-2.0, 5.0, -10.0]];
    let rows = trajectory_rows(&run_dir);
    let mut from = c.change.t_s;
    for w in wps {
        let (t, d) = rows
            .iter()
            .filter(|r| r[0] >= from)
            .map(|r| {
                (
                    r[0],
                    ((r[1] - w[0]).powi(2) + (r[2] - w[1]).powi(2) + (r[3] - w[2]).powi(2)).sqrt(),
                )
            })
            .fold((0.0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
        assert!(d < 1.0, "closest to {w:?} after {from} s: {d} m at {t} s");
        from = t;
    }
    // MISSION_CURRENT ends on the new mission's last waypoint (1; the config's mission, had
    // it gone on, would hold its fifth, 4).
    let seqs: Vec<i64> = seen(&g, "MISSION_CURRENT")
        .iter()
        .map(|m| m["seq"].as_i64().unwrap())
        .collect();
    assert_eq!(seqs.last(), Some(&1), "{seqs:?}");
    assert!(bridge_in(&rep, None)
        .unwrap()
        .accepted
        .iter()
        .any(|x| x.starts_with("MISSION 2 waypoints")));
    // A report rebuilt from the run's files keeps the bridge's section.
    let rebuilt = rebuilt_report(&run_dir);
    assert!(bridge_in(&rebuilt, None).is_some());
    assert_eq!(bridge_in(&rebuilt, None), bridge_in(&rep, None));
    // Replayed, the position loop takes the upload where it took it in the run (from
    // run.mcap's mission channel): every output bit for bit.
    let out = run(&[
        "replay",
        run_dir.to_str().unwrap(),
        "--loop",
        "position",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
    assert_eq!(
        v["reproduced"],
        true,
        "{v:#} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let applied = v["changes_applied"].as_array().unwrap();
    assert!(
        applied.iter().any(|c| c
            .as_str()
            .unwrap()
            .contains("position: a mission of 2 waypoints")),
        "{applied:?}"
    );
}

#[test]
fn an_airplane_flies_an_uploaded_mission_with_its_l1_guidance() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-fw-mission");
    let port = free_port();
    let out = dir.join("gcs.json");
    // Two waypoints, north / east from home and altitude above it [m], turns of 10 and 25
    // degrees (the L1 distance, 60 m, is below the 175 m turn radius the 20 deg bank limit
    // allows: a sharp corner would overshoot the next leg by more than L1).
    let wps = [[600.0, 100.0, 120.0], [1100.0, 450.0, 110.0]];
    let station = gcs_with(
        port,
        &out,
        "mission",
        None,
        &["--waypoints", &serde_json::to_string(&wps).unwrap()],
    );
    // The fixed-wing mission without gusts; its 200 m arcs at the corners pass within
    // 200 (1 / cos(12.5 deg) - 1) = 4.8 m of the first waypoint.
    let text = std::fs::read_to_string(format!(
        "{}/configs/fixedwing.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
    .replace("turbulence = \"light\"", "turbulence = \"none\"");
    let cfg = dir.join("fw.toml");
    std::fs::write(
        &cfg,
        format!("{text}\n[mavlink]\nendpoints = [\"127.0.0.1:{port}\"]\n"),
    )
    .unwrap();
    let (rep, run_dir) = lockstep_file(&cfg, "100", &dir);
    let g = findings(station, &out);
    let a = &g["actions"]["mission"];
    assert_eq!(a["ack"], 0, "accepted: {a}");
    assert_eq!(a["count"], 2, "{a}");
    let c = rep
        .param_changes
        .iter()
        .find(|c| c.loop_name == "guidance" && c.change.name == "mission (waypoints)")
        .expect("the mission in the report's changes");
    assert_eq!((c.change.new, c.change.result.as_str()), (2.0, "applied"));
    // Flown in order: the leg to each waypoint ends within 15 m of it (L1 = 60 m turns
    // toward the next leg only once past it), at its altitude within 5 m (the altitude
    // loop had the leg's length to get there).
    let rows = trajectory_rows(&run_dir);
    let mut from = c.change.t_s;
    for w in wps {
        let (t, d, h) = rows
            .iter()
            .filter(|r| r[0] >= from)
            .map(|r| (r[0], (r[1] - w[0]).hypot(r[2] - w[1]), -r[3]))
            .fold(
                (0.0, f64::INFINITY, 0.0),
                |b, x| if x.1 < b.1 { x } else { b },
            );
        assert!(d < 15.0, "closest to {w:?} after {from} s: {d} m at {t} s");
        assert!((h - w[2]).abs() < 5.0, "at {w:?}: altitude {h} m");
        from = t;
    }
    // Then it loiters about the last waypoint on the config's 300 m circle.
    let last = rows.last().unwrap();
    let r = (last[1] - wps[1][0]).hypot(last[2] - wps[1][1]);
    assert!(
        from < last[0] - 20.0 && (r - 300.0).abs() < 30.0,
        "{r} m from the last waypoint at {} s, passed at {from} s, sent at {} s",
        last[0],
        c.change.t_s
    );
    let seqs: Vec<i64> = seen(&g, "MISSION_CURRENT")
        .iter()
        .map(|m| m["seq"].as_i64().unwrap())
        .collect();
    assert!(seqs.contains(&0) && seqs.last() == Some(&1), "{seqs:?}");
}

#[test]
fn a_bad_mavlink_table_is_refused_naming_each_field() {
    check_fails_with(
        &format!(
            "{}\n[mavlink]\nbind = \"everywhere\"\nsystem_id = 0\nsigning_key = \"short\"\nstate_topic = \"truth\"\n",
            default_config_text()
        ),
        &[
            "mavlink.bind",
            "mavlink.system_id",
            "mavlink.signing_key: give 64 hex digits",
            "mavlink.state_topic: the run has no topic \"truth\"",
        ],
    );
    // Endpoints a datagram cannot reach a ground station at, and a mission loop whose
    // kind flies none (an upload would get no answer).
    check_fails_with(
        &format!(
            "{}\n[mavlink]\nendpoints = [\"127.0.0.1:0\", \"255.255.255.255:14550\"]\nmission_loop = \"velocity\"\n",
            default_config_text()
        ),
        &[
            "mavlink.endpoints: \"127.0.0.1:0\": port 0 is no destination",
            "mavlink.endpoints: \"255.255.255.255:14550\": telemetry goes to one ground station's address",
            "mavlink.mission_loop: loop \"velocity\" (quad.velocity) flies no mission",
        ],
    );
    // An address this machine does not have passes the check (another machine's config
    // may be right), and the run says why its bridge failed, in the bridge's own words.
    let dir = tmp("mavlink-bind");
    let cfg = dir.join("bind.toml");
    std::fs::write(
        &cfg,
        format!(
            "{}\n[mavlink]\nbind = \"1.2.3.4:5\"\n",
            default_config_text()
        ),
    )
    .unwrap();
    let out = run(&[
        "run",
        cfg.to_str().unwrap(),
        "--lockstep",
        "--duration",
        "1",
        "--runs-dir",
        dir.join("runs").to_str().unwrap(),
    ]);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        said.contains("the MAVLink bridge failed") && said.contains("cannot bind 1.2.3.4:5"),
        "{said}"
    );
}

/// Half of vehicle b's velocity setpoints lost from 4 to 8 s: b's velocity loop detects the
/// gaps, a's loops see nothing.
const LOSS_B: &str = "[[fault]]\nname = \"loss-b\"\nkind = \"drop\"\ntopic = \"b/velocity_sp\"\nstart_s = 4.0\nduration_s = 4.0\nprobability = 0.5\nseed = 3\n";

/// Two quadrotors in one run (configs/two-quads.toml without its Zenoh table), vehicle b on
/// a system of its own: the ground station sees two systems, each reporting its own plant's
/// trajectory, listing only its own loops' parameters and telling only its own loops'
/// detections.
#[test]
fn each_vehicle_of_a_run_is_a_system_of_its_own() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-two");
    let port = free_port();
    let out = dir.join("gcs.json");
    let two = std::fs::read_to_string(format!(
        "{}/configs/two-quads.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let set = &two[..two.find("[zenoh]").unwrap()];
    let cfg = dir.join("two.toml");
    std::fs::write(
        &cfg,
        format!("{set}\n[mavlink]\nendpoints = [\"127.0.0.1:{port}\"]\n[mavlink.vehicles.b]\nsystem_id = 2\n{LOSS_B}"),
    )
    .unwrap();
    let station = gcs(port, &out, "vehicles", None);
    let rep = realtime(&cfg, "14", &dir);
    let g = findings(station, &out);
    let run_dir = only_run_dir(&dir.join("runs"));
    // Two bridges, each with its summary file and report section.
    assert_eq!(bridge_in(&rep, None).map(|m| m.system_id), Some(1));
    let b = &bridge_in(&rep, Some("b")).unwrap();
    assert_eq!(b.system_id, 2);
    assert!(rep.warnings.is_empty(), "{:?}", rep.warnings);
    assert!(run_dir.join("mavlink-b.json").exists());
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(
        md.contains("\n## MAVLink: vehicle b\n\nSystem 2 on 127.0.0.1:"),
        "{md}"
    );
    // Two systems, both quadrotors (MAV_TYPE 2).
    let systems = |name: &str| -> Vec<i64> {
        let mut s: Vec<i64> = seen(&g, name)
            .iter()
            .map(|m| m["_sys"].as_i64().unwrap())
            .collect();
        s.sort();
        s.dedup();
        s
    };
    assert_eq!(systems("HEARTBEAT"), [1, 2]);
    assert!(seen(&g, "HEARTBEAT").iter().all(|h| h["type"] == 2));
    // Each system's positions are its own plant's at the same simulated millisecond: a's in
    // trajectory.csv, b's (20 m further east) in trajectory-plant_b.csv.
    let rows_of = |file: &str| -> std::collections::HashMap<i64, Vec<f64>> {
        std::fs::read_to_string(run_dir.join(file))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .map(|v| v.parse().unwrap())
                    .collect::<Vec<f64>>()
            })
            .map(|r| ((r[0] * 1000.0).round() as i64, r))
            .collect()
    };
    let (ta, tb) = (rows_of("trajectory.csv"), rows_of("trajectory-plant_b.csv"));
    let mut checked = [0, 0];
    for m in seen(&g, "LOCAL_POSITION_NED") {
        let sys = m["_sys"].as_i64().unwrap();
        let rows = if sys == 1 { &ta } else { &tb };
        let t = m["time_boot_ms"].as_i64().unwrap();
        let Some(r) = rows.get(&t) else {
            // The last milliseconds of a run whose plant stopped first.
            continue;
        };
        for (k, i) in [("x", 1), ("y", 2), ("z", 3)] {
            let tol = 1e-6 * (1.0 + r[i].abs());
            assert!(
                (f(&m[k]) - r[i]).abs() < tol,
                "system {sys}: {k}: {m} against {}",
                r[i]
            );
        }
        checked[(sys - 1) as usize] += 1;
    }
    // 10 Hz for most of 14 s, each.
    assert!(checked[0] >= 100 && checked[1] >= 100, "{checked:?}");
    // Each lists its own loops' live parameters, none of the other's.
    let params = &g["actions"]["vehicles"]["params"];
    let ids = |sys: &str| -> Vec<String> {
        params[sys]
            .as_array()
            .unwrap_or_else(|| panic!("no parameters of system {sys}: {params}"))
            .iter()
            .map(|v| v.as_str().unwrap().to_string())
            .collect()
    };
    let (a, b) = (ids("1"), ids("2"));
    let has = |l: &[String], p: &str| l.iter().any(|x| x == p);
    for p in ["position.kp", "velocity.kp_xy", "attitude.wn"] {
        assert!(has(&a, p) && !has(&b, p), "{p}: {a:?} {b:?}");
    }
    for p in ["position_b.kp", "attitude_b.wn"] {
        assert!(has(&b, p) && !has(&a, p), "{p}: {a:?} {b:?}");
    }
    assert!(
        a.iter().all(|p| !p.contains("_b.")),
        "a lists b's loops: {a:?}"
    );
    // The same kinds of loops on both: as many parameters each.
    assert_eq!(a.len(), b.len(), "{a:?} {b:?}");
    // b's velocity loop's detections of the loss come from system 2 alone, and system 1
    // tells of no loop of b's.
    let texts: Vec<(i64, String)> = seen(&g, "STATUSTEXT")
        .iter()
        .map(|m| {
            (
                m["_sys"].as_i64().unwrap(),
                m["text"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert!(
        texts
            .iter()
            .any(|(sys, t)| *sys == 2 && t.starts_with("velocity_b: ")),
        "{texts:?}"
    );
    assert!(
        texts
            .iter()
            .all(|(sys, t)| *sys == 2 || !t.split(':').next().unwrap().ends_with("_b")),
        "{texts:?}"
    );
}

/// MAVSDK's ground-station system id (tests/mavlink/mavsdk_gcs.py).
const MAVSDK_SYSTEM: u8 = 245;
/// A home of the southern and eastern hemispheres (ArduPilot's SITL field at Canberra), so
/// that a sign or an axis the telemetry gets wrong shows as metres.
const CANBERRA: [f64; 3] = [-35.363262, 149.165237, 584.0];

/// MAVSDK as the ground station (tests/mavlink/mavsdk_gcs.py), listening on `port`.
fn mavsdk(port: u16, out: &Path, actions: &str, extra: &[&str]) -> Child {
    station("mavsdk_gcs.py", port, out, actions, extra)
}

/// The default mission with a `[mavlink]` table for MAVSDK at Canberra.
fn mavsdk_config(dir: &Path, port: u16) -> PathBuf {
    let [lat, lon, alt] = CANBERRA;
    let extra = format!("allowed_systems = [{MAVSDK_SYSTEM}]\nhome = [{lat}, {lon}, {alt}]\n");
    config(dir, port, &extra)
}

/// NED (north, east, down) [m] about `home` of a latitude, longitude [deg] and altitude
/// above mean sea level [m]: the inverse of the bridge's flat earth (sphere of radius
/// 6371007.2 m).
fn ned_of(home: [f64; 3], lat: f64, lon: f64, alt: f64) -> [f64; 3] {
    let r = 6_371_007.2f64;
    [
        (lat - home[0]).to_radians() * r,
        (lon - home[1]).to_radians() * r * home[0].to_radians().cos(),
        home[2] - alt,
    ]
}

/// The trajectory row nearest to NED point `p` (and its distance [m]).
fn nearest(rows: &[Vec<f64>], p: [f64; 3]) -> (&Vec<f64>, f64) {
    rows.iter()
        .map(|r| {
            let d = ((r[1] - p[0]).powi(2) + (r[2] - p[1]).powi(2) + (r[3] - p[2]).powi(2)).sqrt();
            (r, d)
        })
        .fold(
            (&rows[0], f64::INFINITY),
            |b, x| if x.1 < b.1 { x } else { b },
        )
}

/// The difference of two angles [deg], wrapped to -180..180.
fn angle_diff_deg(a: f64, b: f64) -> f64 {
    (a - b + 540.0).rem_euclid(360.0) - 180.0
}

#[test]
fn mavsdk_finds_the_vehicle_and_its_telemetry_equals_the_trajectory() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavsdk-telemetry");
    let port = free_port();
    let out = dir.join("mavsdk.json");
    let station = mavsdk(port, &out, "", &[]);
    let cfg = mavsdk_config(&dir, port);
    let (rep, run_dir) = lockstep_file(&cfg, "30", &dir);
    let g = findings(station, &out);
    // Discovery: system 1, an autopilot of a multicopter (HEARTBEAT's MAV_TYPE_QUADROTOR).
    assert_eq!(g["found"], true, "MAVSDK found no autopilot: {g}");
    assert_eq!(g["system_id"].as_i64(), Some(1));
    assert_eq!(g["vehicle_type"], "MULTICOPTER", "{g}");
    // The HEARTBEAT's mode says what the stack does: it flies its mission.
    assert_eq!(
        g["flight_mode_now"], "MISSION",
        "{}",
        g["seen"]["flight_mode"]
    );
    let rows = trajectory_rows(&run_dir);
    let by_ms: std::collections::HashMap<i64, &Vec<f64>> = rows
        .iter()
        .map(|r| ((r[0] * 1000.0).round() as i64, r))
        .collect();
    let at = |m: &Value| -> &Vec<f64> {
        let t = m["t_us"].as_i64().unwrap() / 1000;
        by_ms
            .get(&t)
            .unwrap_or_else(|| panic!("no trajectory row at {t} ms: {m}"))
    };
    let seen = |name: &str| -> Vec<Value> {
        g["seen"][name]
            .as_array()
            .unwrap_or_else(|| panic!("MAVSDK reported no {name}: {}", g["seen"]))
            .clone()
    };
    // Attitude at MAVSDK's own timestamps (time_boot_ms, the state's simulated time). The
    // wire carries f32 (1e-7 rad) and MAVSDK converts in float: 1e-3 deg is far above both
    // and far below any error of frame or order (degrees).
    let euler = seen("attitude_euler");
    assert!(euler.len() >= 50, "{} attitudes", euler.len());
    for m in &euler {
        let r = at(m);
        let (roll, pitch, yaw) = quat_to_euler([r[7], r[8], r[9], r[10]]);
        for (k, want) in [("roll", roll), ("pitch", pitch), ("yaw", yaw)] {
            let d = angle_diff_deg(f(&m[k]), want.to_degrees());
            assert!(d.abs() < 1e-3, "{k}: {m} against {} deg", want.to_degrees());
        }
    }
    for m in &seen("attitude_quaternion") {
        let r = at(m);
        for (k, i) in [("w", 7), ("x", 8), ("y", 9), ("z", 10)] {
            assert!((f(&m[k]) - r[i]).abs() < 1e-6, "{k}: {m} against {}", r[i]);
        }
    }
    // Position and velocity carry no timestamp in MAVSDK: each must be the state of some
    // instant of the trajectory. The nearest row lies within the messages' resolution
    // (1e-7 deg is 1.1 cm, altitude in mm); a wrong home, sign or axis is metres off.
    let pos = seen("position");
    assert!(pos.len() >= 20, "{} positions", pos.len());
    for m in &pos {
        let p = ned_of(CANBERRA, f(&m["lat"]), f(&m["lon"]), f(&m["alt"]));
        let (r, d) = nearest(&rows, p);
        assert!(d < 0.03, "{m}: {d} m from the trajectory (nearest {r:?})");
        assert!((f(&m["rel"]) + r[3]).abs() < 0.01, "{m}: relative altitude");
    }
    // LOCAL_POSITION_NED in f32: position and velocity of one row together.
    let pv = seen("position_velocity_ned");
    assert!(pv.len() >= 20, "{} local positions", pv.len());
    for m in &pv {
        let (r, d) = nearest(&rows, [f(&m["n"]), f(&m["e"]), f(&m["d"])]);
        assert!(d < 1e-4, "{m}: {d} m from the trajectory");
        for (k, i) in [("vn", 4), ("ve", 5), ("vd", 6)] {
            assert!((f(&m[k]) - r[i]).abs() < 1e-4, "{k}: {m} against {}", r[i]);
        }
    }
    // Velocity from GLOBAL_POSITION_INT, in cm/s: some row's velocity to half a unit.
    for m in &seen("velocity_ned") {
        let v = [f(&m["n"]), f(&m["e"]), f(&m["d"])];
        let ok = rows
            .iter()
            .any(|r| (0..3).all(|k| (v[k] - r[4 + k]).abs() <= 0.0051));
        assert!(ok, "{m}: no state with this velocity");
    }
    // Home is the config's, in HOME_POSITION's units (1e-7 deg, mm).
    let home = seen("home");
    let h = home.last().expect("a home");
    assert!((f(&h["lat"]) - CANBERRA[0]).abs() < 1e-7, "{h}");
    assert!((f(&h["lon"]) - CANBERRA[1]).abs() < 1e-7, "{h}");
    assert!((f(&h["alt"]) - CANBERRA[2]).abs() < 1e-3, "{h}");
    // Nothing refused but messages MAVSDK asks for and the bridge does not send, by id.
    let m = bridge_in(&rep, None).expect("the report's MAVLink section");
    assert!(
        m.refused
            .keys()
            .all(|k| k.starts_with("message_unsupported:")),
        "{:?}",
        m.refused
    );
}

#[test]
fn mavsdk_sets_rates_and_parameters_flies_an_upload_and_hears_unsupported_at_once() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavsdk-commands");
    let port = free_port();
    let out = dir.join("mavsdk.json");
    // Two waypoints as lat, lon, relative altitude: NED (6, -4, -12) and (-2, 5, -10).
    let wps = [[6.0, -4.0, -12.0], [-2.0, 5.0, -10.0]];
    let r = 6_371_007.2f64;
    let geo: Vec<[f64; 3]> = wps
        .iter()
        .map(|w| {
            [
                CANBERRA[0] + (w[0] / r).to_degrees(),
                CANBERRA[1] + (w[1] / (r * CANBERRA[0].to_radians().cos())).to_degrees(),
                -w[2],
            ]
        })
        .collect();
    let geo_json = serde_json::to_string(&geo).unwrap();
    let station = mavsdk(
        port,
        &out,
        "rate,home,params,actions,mission",
        &["--waypoints", &geo_json],
    );
    let cfg = mavsdk_config(&dir, port);
    let rep = realtime(&cfg, "30", &dir);
    let run_dir = only_run_dir(&dir.join("runs"));
    let g = findings(station, &out);
    assert_eq!(g["found"], true, "MAVSDK found no autopilot: {g}");
    let a = &g["actions"];
    let m = bridge_in(&rep, None).expect("the report's MAVLink section");
    // set_rate_position(10 Hz): GLOBAL_POSITION_INT every 100 ms from then on. Against the
    // default 5 Hz over 30 s (150 messages) that is over 200 if it took effect in the first
    // 15 s (MAVSDK found the vehicle in well under that).
    assert_eq!(a["rate"]["result"], "SUCCESS", "{a}");
    assert!(
        m.accepted
            .contains(&"SET_MESSAGE_INTERVAL GLOBAL_POSITION_INT 100000 us".to_string()),
        "{:?}",
        m.accepted
    );
    let gpi = m.sent["GLOBAL_POSITION_INT"];
    assert!(gpi > 225, "{gpi} GLOBAL_POSITION_INT in 30 s");
    // home(): the config's, and MAVSDK's health says so.
    let h = &a["home"];
    assert!((f(&h["lat"]) - CANBERRA[0]).abs() < 1e-7, "{h}");
    assert!((f(&h["lon"]) - CANBERRA[1]).abs() < 1e-7, "{h}");
    assert!((f(&h["alt"]) - CANBERRA[2]).abs() < 1e-3, "{h}");
    assert_eq!(h["health_home_ok"], true, "{h}");
    // Parameters: the 12 live ones with the values the loops run; a set applied and read
    // back; an out-of-range set refused, the value as it was.
    let p = &a["params"];
    let all = p["all"].as_object().unwrap();
    assert_eq!(all.len(), 12, "{p}");
    assert_eq!(f(&all["attitude.wn"]), 12.0);
    assert_eq!(f(&all["position.kp"]), 0.65f32 as f64);
    assert_eq!(f(&p["before"]), 3.0);
    assert_eq!(p["set"], "SUCCESS", "{p}");
    assert_eq!(f(&p["read_back"]), 3.5, "{p}");
    // PARAM_ERROR VALUE_OUT_OF_RANGE: MAVSDK says so at once (with PARAM_VALUE alone, the
    // basic protocol's answer, it retries and reports TIMEOUT).
    assert_eq!(p["refused_set"], "VALUE_OUT_OF_RANGE", "{p}");
    assert_eq!(f(&p["after_refused"]), 3.5, "{p}");
    assert_eq!(m.refused.get("out_of_range"), Some(&1), "{:?}", m.refused);
    let change = rep
        .param_changes
        .iter()
        .find(|c| c.change.name == "kp_z")
        .expect("the kp_z change in the report");
    assert_eq!((change.change.old, change.change.new), (3.0, 3.5));
    assert!(change
        .change
        .who
        .starts_with(&format!("MAVLink PARAM_SET from system {MAVSDK_SYSTEM}")));
    // Arming, take-off and mode changes: answered unsupported (MAVSDK would say TIMEOUT had
    // no answer come).
    for name in ["arm", "takeoff", "hold", "return_to_launch", "land"] {
        assert_eq!(a["actions"][name]["result"], "UNSUPPORTED", "{name}: {a}");
    }
    // MissionRaw: the config's five waypoints down, two up, the two down again.
    let ms = &a["mission"];
    assert_eq!(ms["before"].as_array().map(Vec::len), Some(5), "{ms}");
    assert_eq!(ms["upload"], "SUCCESS", "{ms}");
    let after = ms["after"].as_array().expect("a download after the upload");
    assert_eq!(after.len(), 2, "{ms}");
    for (s, d) in ms["sent"].as_array().unwrap().iter().zip(after) {
        assert!((f(&s["x"]) - f(&d["x"])).abs() <= 2.0, "{s} {d}");
        assert!((f(&s["y"]) - f(&d["y"])).abs() <= 2.0, "{s} {d}");
        assert!((f(&s["z"]) - f(&d["z"])).abs() < 1e-3, "{s} {d}");
        assert_eq!(d["command"].as_i64(), Some(16), "{d}");
    }
    // Flown: within 1 m of each new waypoint in turn after the loop took the upload.
    let c = rep
        .param_changes
        .iter()
        .find(|c| c.change.name == "mission (waypoints)")
        .expect("the mission in the report's changes");
    assert_eq!((c.change.new, c.change.result.as_str()), (2.0, "applied"));
    let rows = trajectory_rows(&run_dir);
    let mut from = c.change.t_s;
    for w in wps {
        let later: Vec<Vec<f64>> = rows.iter().filter(|r| r[0] >= from).cloned().collect();
        let (r, d) = nearest(&later, w);
        assert!(
            d < 1.0,
            "closest to {w:?} after {from} s: {d} m at {} s",
            r[0]
        );
        from = r[0];
    }
    refused_each(&m, &["command_unsupported"]);
}

/// MAV_RESULT_DENIED.
const DENIED: i64 = 2;

#[test]
fn messages_are_sent_on_request_and_their_rates_set_live() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mavlink-intervals");
    let port = free_port();
    let out = dir.join("gcs.json");
    let station = gcs(port, &out, "intervals", None);
    let cfg = config(&dir, port, "");
    let rep = realtime(&cfg, "14", &dir);
    let g = findings(station, &out);
    let a = &g["actions"]["intervals"];
    // REQUEST_MESSAGE: HOME_POSITION (the default home, 1e-7 deg and mm), AUTOPILOT_VERSION
    // in a COMMAND_INT, MESSAGE_INTERVAL of ATTITUDE (20 Hz: 50 000 us); BATTERY_STATUS is
    // not simulated.
    assert_eq!(a["home_ack"].as_i64(), Some(ACCEPTED), "{a}");
    assert_eq!(
        a["home"],
        serde_json::json!([473977420, 85455940, 488000]),
        "{a}"
    );
    assert_eq!(a["version_ack_int"].as_i64(), Some(ACCEPTED), "{a}");
    assert_eq!(a["battery_ack"].as_i64(), Some(UNSUPPORTED), "{a}");
    assert_eq!(
        a["interval_of_attitude_ack"].as_i64(),
        Some(ACCEPTED),
        "{a}"
    );
    assert_eq!(a["attitude_interval_us"].as_i64(), Some(50_000), "{a}");
    // SET_MESSAGE_INTERVAL: -1 stops ATTITUDE, 10 000 us makes it 100 Hz, 0 brings back the
    // configured 20 Hz. Counted over wall-clock windows of a real-time run, so only the
    // order is asserted: none while off, the fast window well above the default one.
    for k in ["off_ack", "fast_ack", "default_ack"] {
        assert_eq!(a[k].as_i64(), Some(ACCEPTED), "{k}: {a}");
    }
    assert_eq!(a["attitude_off_1s"].as_i64(), Some(0), "{a}");
    let (fast, default) = (
        a["attitude_fast_2s"].as_i64().unwrap(),
        a["attitude_default_2s"].as_i64().unwrap(),
    );
    assert!(default > 0 && fast > 2 * default, "{a}");
    // A negative interval other than -1 is denied; a message the bridge does not send is not
    // streamed.
    assert_eq!(a["bad_ack"].as_i64(), Some(DENIED), "{a}");
    assert_eq!(a["unsent_ack"].as_i64(), Some(UNSUPPORTED), "{a}");
    let m = bridge_in(&rep, None).expect("the report's MAVLink section");
    for line in [
        "SET_MESSAGE_INTERVAL ATTITUDE off",
        "SET_MESSAGE_INTERVAL ATTITUDE 10000 us",
        "SET_MESSAGE_INTERVAL ATTITUDE 50000 us",
    ] {
        assert!(
            m.accepted.iter().any(|x| x == line),
            "{line}: {:?}",
            m.accepted
        );
    }
    assert_eq!(
        m.refused.get("message_unsupported:147"),
        Some(&2),
        "{:?}",
        m.refused
    );
    assert_eq!(
        m.refused.get("bad_command_parameters"),
        Some(&1),
        "{:?}",
        m.refused
    );
    assert_eq!(m.received.get("COMMAND_INT"), Some(&1), "{:?}", m.received);
}
