//! Faults between processes: every topic fault kind detected where it acts, closed-loop bounds, kills and hangs, failsafes.
//! Whole runs of the flightloop binary: real processes over real iceoryx2 shared memory.

mod common;
use common::*;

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
    // And lost: each would have been the newest at a plant read (announced by the sample
    // after it); nothing else of the stream is.
    assert_eq!(cmd.lost, injected("command-loss"), "{cmd:?}");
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
        o.get("path_error_during_max_m").unwrap() < o.get("path_error_before_m").unwrap() + 0.5,
        "{o:?}"
    );
    assert!(
        o.get("recovery_s").is_some() && o.get("min_altitude_m").unwrap() > 9.0,
        "{o:?}"
    );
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
            assert!(
                o.get("path_error_during_max_m").unwrap() < 1.0,
                "{}: {o:?}",
                f.name
            );
            assert!(
                o.get("min_altitude_m").unwrap() > 9.0 && o.get("max_tilt_deg").unwrap() < 35.0,
                "{}: {o:?}",
                f.name
            );
            assert!(o.get("recovery_s").is_some(), "{}: {o:?}", f.name);
        }
        for row in trajectory_rows(&run_dir) {
            assert!(row.iter().all(|v| v.is_finite()));
        }
    }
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
