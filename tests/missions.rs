//! The missions flown in lockstep, judged by what the chapter's laws promise: waypoints, circles, steps, LQG on its estimate alone, H-infinity.
//! Whole runs of the flightloop binary: real processes over real iceoryx2 shared memory.

mod common;
use common::*;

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
    // Nothing was swallowed on the way (no fault): nothing is lost at any input, whatever
    // its readers skipped (superseded).
    for l in &rep.loops {
        for i in &l.inputs {
            assert_eq!(i.lost, 0, "{}/{}: {i:?}", l.name, i.topic);
        }
    }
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
    // The lockstep barrier's second half: every process connected before any release, so
    // no release paid for a connection either.
    for l in &rep.loops {
        assert_eq!(l.counters["heap_allocs_in_reconnects"], 0.0, "{}", l.name);
    }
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
