//! `flightloop replay`: every loop of a real-time run with faults, stepped again on what its
//! read trace and run.mcap say it read, reproduces its recorded outputs bit for bit; a
//! retuned gain shows where and by how much it changes them; a run without a recording is
//! refused with the reason.
mod common;
use common::*;

/// A publish-side loss on the position loop's setpoints (the velocity loop reads a stream
/// with gaps, the loss detector fires, the replayed position loop loses the same samples).
const FAULTS: &str = r#"
[[fault]]
name = "sp-loss"
kind = "drop"
topic = "velocity_sp"
start_s = 1.0
duration_s = 2.0
probability = 0.3
seed = 3
"#;

fn replay(run_dir: &Path, args: &[&str]) -> (Output, serde_json::Value) {
    let mut a = vec!["replay", run_dir.to_str().unwrap(), "--json"];
    a.extend_from_slice(args);
    let out = run(&a);
    let v = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out, v)
}

#[test]
fn every_loop_of_a_realtime_run_with_faults_replays_bit_for_bit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (out, run_dir, dir) = realtime_with_faults("replay", "4", FAULTS);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rep = report_of(&out);
    let lost = rep
        .faults
        .iter()
        .find(|f| f.name == "sp-loss")
        .map(|f| f.injected)
        .unwrap();
    assert!(lost > 0, "the loss fault acted");
    for name in ["plant", "attitude", "velocity", "position"] {
        let (out, v) = replay(&run_dir, &["--loop", name]);
        assert!(
            out.status.success(),
            "{name}: {}\n{v:#}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(v["reproduced"], true, "{name}: {v:#}");
        assert_eq!(v["inputs_missing"], 0, "{name}");
        for o in v["outputs"].as_array().unwrap() {
            let recorded = o["recorded"].as_u64().unwrap();
            assert!(recorded > 0, "{name}: {o}");
            assert_eq!(o["identical"].as_u64(), Some(recorded), "{name}: {o}");
            assert_eq!(o["replayed"].as_u64(), Some(recorded), "{name}: {o}");
        }
        assert!(run_dir.join(format!("replay.{name}.json")).exists());
        assert!(run_dir.join(format!("replay.{name}.png")).exists());
    }
    // The replayed position loop loses what the run's lost: its publisher applies the same
    // seeded fault to the same sequence numbers.
    let (_, v) = replay(&run_dir, &["--loop", "position"]);
    let pos = &v["outputs"][0];
    let published = summaries(&run_dir, "position")[0].outputs[0].last_seq;
    assert_eq!(pos["recorded"].as_u64().unwrap() + lost, published);

    // A retuned gain against the same real timing: the outputs move, from the first
    // release with a velocity error, and the report says where.
    let cfg = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    let at = cfg.find("kind = \"quad.velocity\"").unwrap();
    let p = at + cfg[at..].find("[loop.params]\n").unwrap() + "[loop.params]\n".len();
    let retuned = format!("{}kp_xy = 2.5\n{}", &cfg[..p], &cfg[p..]);
    let retuned_path = dir.join("retuned.toml");
    std::fs::write(&retuned_path, retuned).unwrap();
    let (out, v) = replay(
        &run_dir,
        &[
            "--loop",
            "velocity",
            "--config",
            retuned_path.to_str().unwrap(),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(v["reproduced"], false);
    let o = &v["outputs"][0];
    assert_eq!(o["topic"], "attitude_sp");
    assert!(o["identical"].as_u64().unwrap() < o["compared"].as_u64().unwrap());
    assert!(o["first_divergence"]["field"].is_string(), "{o}");
    assert!(o["max_diff"]["attitude[1]"].as_f64().unwrap() > 1e-3, "{o}");
}

#[test]
fn a_run_without_a_recording_cannot_be_replayed() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (_, run_dir) = default_lockstep("replay-none", "1", &["--no-mcap"]);
    let (out, _) = replay(&run_dir, &["--loop", "velocity"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no read trace of loop \"velocity\""), "{err}");
    let (out, _) = replay(&run_dir, &["--loop", "pilot"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("no loop \"pilot\""));
    // A directory that is no run is named, with the question to ask.
    let nowhere = tmp("replay-nowhere");
    let (out, _) = replay(&nowhere, &["--loop", "velocity"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("config.toml") && err.contains("a run directory?"),
        "{err}"
    );
}

#[test]
fn replay_applies_the_parameter_changes_of_the_run_where_they_took_effect() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Lockstep with a [[param]] step: the velocity loop's kp_z to 4.0 at 5 s.
    let dir = tmp("replay-param");
    let cfg = dir.join("step.toml");
    let text = default_config_text();
    std::fs::write(
        &cfg,
        format!(
            "{text}\n[[param]]\nat_s = 5.0\nloop = \"velocity\"\nname = \"kp_z\"\nvalue = 4.0\n"
        ),
    )
    .unwrap();
    let (rep, run_dir) = lockstep_file(&cfg, "8", &dir);
    let of = |r: &flightloop_runtime::report::Report, l: &str| {
        r.param_changes
            .iter()
            .filter(|c| c.loop_name == l && c.change.result == "applied")
            .count()
    };
    assert_eq!(of(&rep, "velocity"), 1, "{:?}", rep.param_changes);
    let (out, v) = replay(&run_dir, &["--loop", "velocity"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(v["reproduced"], true, "{v:#}");
    let applied = v["changes_applied"].as_array().unwrap();
    assert_eq!(applied.len(), 1, "{v:#}");
    assert!(
        applied[0]
            .as_str()
            .unwrap()
            .starts_with("5.000 s velocity.kp_z = 4"),
        "{applied:?}"
    );
    // A --config that sets kp_z itself keeps its value: the change is said not applied, and
    // the outputs move.
    let at = text.find("kind = \"quad.velocity\"").unwrap();
    let p = at + text[at..].find("params = { vehicle = \"x500\" }").unwrap();
    let retuned = format!(
        "{}params = {{ vehicle = \"x500\", kp_z = 3.0 }}{}",
        &text[..p],
        &text[p + "params = { vehicle = \"x500\" }".len()..]
    );
    let retuned_cfg = dir.join("retuned.toml");
    std::fs::write(&retuned_cfg, retuned).unwrap();
    let (_, v) = replay(
        &run_dir,
        &[
            "--loop",
            "velocity",
            "--config",
            retuned_cfg.to_str().unwrap(),
        ],
    );
    assert_eq!(v["changes_applied"].as_array().unwrap().len(), 0, "{v:#}");
    let not = v["changes_overridden"].as_array().unwrap();
    assert!(
        not.len() == 1
            && not[0]
                .as_str()
                .unwrap()
                .ends_with("--config sets kp_z itself"),
        "{not:?}"
    );
    assert_eq!(v["reproduced"], false, "{v:#}");
    // A --config whose loop reads other topics (the estimator set's velocity loop reads the
    // estimate) is refused: the run recorded nothing of them for it.
    let est = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/quadrotor-estimator.toml"
    );
    let (out, _) = replay(&run_dir, &["--loop", "velocity", "--config", est]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--config: loop \"velocity\" reads"),
        "{err}"
    );
}

#[test]
fn replay_applies_a_live_param_set_of_a_realtime_run() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("replay-live-param");
    let runs = dir.join("runs");
    let child = std::process::Command::new(exe())
        .args(["run", "--duration", "6", "--json", "--runs-dir"])
        .arg(&runs)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let run_dir = started_run_dir(&runs);
    std::thread::sleep(std::time::Duration::from_millis(2500));
    let set = run(&[
        "param",
        "set",
        "attitude.wn",
        "13.2",
        "--run",
        run_dir.to_str().unwrap(),
    ]);
    assert!(
        set.status.success(),
        "{}",
        String::from_utf8_lossy(&set.stderr)
    );
    let out = child.wait_with_output().unwrap();
    let rep = report_of(&out);
    let applied = rep
        .param_changes
        .iter()
        .filter(|c| c.loop_name == "attitude" && c.change.result == "applied")
        .count();
    assert_eq!(applied, 1, "{:?}", rep.param_changes);
    let (out, v) = replay(&run_dir, &["--loop", "attitude"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(v["reproduced"], true, "{v:#}");
    let applied = v["changes_applied"].as_array().unwrap();
    assert!(
        applied.len() == 1 && applied[0].as_str().unwrap().contains("attitude.wn = 13.2"),
        "{applied:?}"
    );
}
