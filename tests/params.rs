//! Live parameters: a gain step and a limit step in lockstep change the position loop's
//! output exactly as its law says (checked sample by sample on run.mcap against the state
//! each setpoint was computed from); `param set` on a real-time run applies a change,
//! refuses bad ones with the reason, and every change reaches the report and run.mcap with
//! no allocation in any release; `[[param]]` tables are validated.
mod common;
use common::*;

use flightloop::recorder::from_cdr;
use flightloop::stack::msg::{VehicleState, VelocitySetpoint};
use glam::DVec3;
use std::collections::HashMap;

const WAYPOINT: [f64; 3] = [4.0, 2.0, -11.0];

/// The default mission with one waypoint (the law's target is then known at every release)
/// and the given extra tables.
fn config(dir: &Path, extra: &str) -> PathBuf {
    let text = default_config_text();
    let wps = "waypoints = [[0.0, 0.0, -10.0], [10.0, 0.0, -10.0], [10.0, 10.0, -15.0], [0.0, 10.0, -15.0], [0.0, 0.0, -12.0]]";
    assert!(
        text.contains(wps),
        "the default mission's waypoints changed"
    );
    let one = format!(
        "waypoints = [[{:.1}, {:.1}, {:.1}]]",
        WAYPOINT[0], WAYPOINT[1], WAYPOINT[2]
    );
    let path = dir.join("quad.toml");
    std::fs::write(&path, format!("{}\n{extra}", text.replace(wps, &one))).unwrap();
    path
}

/// quad.position's law (loops::laws::position, `Position::step`): v = kp (target - p), the
/// horizontal part limited to v_max_xy, the vertical one to v_max_z.
fn law(kp: f64, v_max_xy: f64, v_max_z: f64, p: DVec3) -> DVec3 {
    let v = (DVec3::from_array(WAYPOINT) - p) * kp;
    let h = DVec3::new(v.x, v.y, 0.0);
    let h = if h.length() > v_max_xy {
        h * (v_max_xy / h.length())
    } else {
        h
    };
    DVec3::new(h.x, h.y, v.z.clamp(-v_max_z, v_max_z))
}

/// (velocity setpoint, the state it was computed from) pairs of run.mcap, by the setpoint's
/// origin stamp (the state's).
fn pairs(run: &Path) -> Vec<(VelocitySetpoint, VehicleState)> {
    let data = std::fs::read(run.join("run.mcap")).unwrap();
    let mut states: HashMap<u64, VehicleState> = HashMap::new();
    let mut sps = vec![];
    for m in mcap::MessageStream::new(&data).unwrap().map(|m| m.unwrap()) {
        match m.channel.topic.as_str() {
            "state" => {
                let s: VehicleState = from_cdr(&m.data).unwrap();
                states.insert(s.header.origin_ns, s);
            }
            "velocity_sp" => sps.push(from_cdr::<VelocitySetpoint>(&m.data).unwrap()),
            _ => {}
        }
    }
    sps.into_iter()
        .filter_map(|v| Some((v, *states.get(&v.header.origin_ns)?)))
        .collect()
}

#[test]
fn a_scheduled_gain_step_changes_the_output_as_the_law_says() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("param-step");
    let cfg = config(
        &dir,
        "[[param]]\nat_s = 3.0\nloop = \"position\"\nname = \"kp\"\nvalue = 1.3\n\n\
         [[param]]\nat_s = 5.0\nloop = \"position\"\nname = \"v_max_xy\"\nvalue = 1.0\n",
    );
    let (rep, run_dir) = lockstep_file(&cfg, "7", &dir);
    // Both changes applied at their release, with the values they replaced.
    let c: Vec<_> = rep.param_changes.iter().map(|p| &p.change).collect();
    assert_eq!(c.len(), 2, "{c:?}");
    assert_eq!(
        (c[0].t_s, c[0].name.as_str(), c[0].old, c[0].new),
        (3.0, "kp", 0.65, 1.3)
    );
    assert_eq!((c[1].t_s, c[1].old, c[1].new), (5.0, 3.0, 1.0));
    assert!(c
        .iter()
        .all(|c| c.result == "applied" && c.who == "config [[param]]"));
    // ... and in the run's ledger, as rows of kind `param`.
    let ledger = std::fs::read_to_string(run_dir.join("ledger.csv")).unwrap();
    let rows: Vec<&str> = ledger.lines().filter(|l| l.contains(",param,")).collect();
    assert_eq!(
        rows,
        [
            "3.000000,position.kp = 1.3 (was 0.65; applied; config [[param]]),param,,,position,",
            "5.000000,position.v_max_xy = 1 (was 3; applied; config [[param]]),param,,,position,"
        ]
    );
    let (mut before, mut after_kp, mut after_limit, mut differs) = (0, 0, 0, 0);
    for (sp, s) in pairs(&run_dir) {
        let t = sp.header.stamp_ns as f64 * 1e-9;
        let p = DVec3::from_array(s.position_ned);
        let (kp, vxy) = match t {
            t if t < 3.0 => (0.65, 3.0),
            t if t < 5.0 => (1.3, 3.0),
            _ => (1.3, 1.0),
        };
        let got = DVec3::from_array(sp.velocity_ned);
        assert_eq!(got, law(kp, vxy, 1.5, p), "t = {t} s");
        // The old settings would have commanded something else.
        differs += (t >= 3.0 && got != law(0.65, 3.0, 1.5, p)) as u32;
        match t {
            t if t < 3.0 => before += 1,
            t if t < 5.0 => after_kp += 1,
            _ => {
                // The new limit holds whenever the law would exceed it.
                assert!(DVec3::new(got.x, got.y, 0.0).length() <= 1.0 + 1e-12);
                after_limit += 1
            }
        }
    }
    // 50 Hz over 7 s; the release at t = 0 has no state yet and publishes nothing.
    assert_eq!((before, after_kp, after_limit), (149, 100, 100));
    assert_eq!(
        differs, 200,
        "every setpoint after the step differs from the old law's"
    );
    for l in &rep.loops {
        assert_eq!(
            l.counters.get("heap_allocs_in_releases"),
            Some(&0.0),
            "{}",
            l.name
        );
    }
}

#[test]
fn param_set_changes_a_running_loop_and_refuses_with_the_reason() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let runs = tmp("param-set");
    let child = Command::new(exe())
        .args(["run", "--duration", "6", "--json", "--runs-dir"])
        .arg(&runs)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let run_dir = started_run_dir(&runs);
    let run_arg = ["--run", run_dir.to_str().unwrap()];
    let param = |args: &[&str]| {
        let mut a = vec!["param"];
        a.extend_from_slice(args);
        a.extend_from_slice(&run_arg);
        run(&a)
    };
    let refused = |args: &[&str], why: &str| {
        let out = param(args);
        assert!(!out.status.success(), "{args:?} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(why), "{args:?}: expected {why:?} in {err}");
    };
    refused(
        &["set", "position.kp", "500"],
        "out of range; give 0 < kp <= 100",
    );
    refused(
        &["set", "position.waypoints", "1"],
        "cannot change while the loop runs; the live parameters of kind \"quad.position\": kp, v_max_xy, v_max_z, yaw_deg",
    );
    refused(&["set", "position.gain", "1"], "has no parameter \"gain\"");
    refused(&["set", "pilot.kp", "1"], "the run has no loop \"pilot\"");
    refused(
        &["set", "position", "1"],
        "write the parameter as LOOP.NAME",
    );
    let out = param(&["set", "velocity.kp_z", "4.5"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "velocity.kp_z: 3 -> 4.5 (applied)"
    );
    // A design parameter: the attitude loop re-tunes its gains from it.
    let out = param(&["set", "attitude.zeta", "0.9"]);
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "attitude.zeta: 0.8 -> 0.9 (applied)",
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = param(&["get", "velocity.kp_z", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&got.stdout).unwrap();
    assert_eq!(v["value"], 4.5);
    assert_eq!(v["configured"], "3.0");
    let out = child.wait_with_output().unwrap();
    let rep = report_of(&out);
    let c: Vec<_> = rep.param_changes.iter().collect();
    assert_eq!(
        c.len(),
        2,
        "the refused requests never reached the loop: {c:?}"
    );
    assert_eq!(c[1].loop_name, "attitude");
    assert_eq!((c[1].change.old, c[1].change.new), (0.8, 0.9));
    assert_eq!(c[0].loop_name, "velocity");
    assert_eq!((c[0].change.old, c[0].change.new), (3.0, 4.5));
    assert!(c[0].change.who.starts_with("flightloop param set (pid "));
    let ledger = std::fs::read_to_string(run_dir.join("ledger.csv")).unwrap();
    assert!(
        ledger.contains("velocity.kp_z = 4.5 (was 3; applied; flightloop param set (pid "),
        "{ledger}"
    );
    for l in &rep.loops {
        assert_eq!(
            l.counters.get("heap_allocs_in_releases"),
            Some(&0.0),
            "{}",
            l.name
        );
    }
    // run.mcap has it as a message of its params channel.
    let data = std::fs::read(run_dir.join("run.mcap")).unwrap();
    let msgs: Vec<serde_json::Value> = mcap::MessageStream::new(&data)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "params")
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect();
    assert_eq!(msgs.len(), 2);
    assert_eq!(msgs[0]["name"], "kp_z");
    assert_eq!(msgs[0]["new"], 4.5);
}

#[test]
fn bad_param_tables_are_refused_with_the_field_and_the_fix() {
    let base = default_config_text();
    // (at_s, loop, name, value) and what the refusal says.
    let cases = [
        ("1.0", "pilot", "kp", "1.0", "param[0].loop: no loop \"pilot\""),
        (
            "1.0",
            "position",
            "accept_m",
            "1.0",
            "param[0].name: \"accept_m\" of loop \"position\" cannot change while the loop runs; the live parameters of kind \"quad.position\": kp, v_max_xy, v_max_z, yaw_deg",
        ),
        ("1.0", "position", "kp", "0.0", "param[0].value: 0 is out of range; give 0 < kp <= 100"),
        ("99.0", "position", "kp", "1.0", "param[0].at_s: 99 is outside the run; give 0 <= at_s <= 60"),
        (
            "1.0",
            "plant",
            "kp",
            "1.0",
            "param[0].name: loop \"plant\" has no parameter \"kp\"; kind \"plant\" has no live parameters",
        ),
    ];
    for (at_s, lp, name, value, expected) in cases {
        check_fails_with(
            &format!(
                "{base}\n[[param]]\nat_s = {at_s}\nloop = \"{lp}\"\nname = \"{name}\"\nvalue = {value}\n"
            ),
            &[expected],
        );
    }
}
