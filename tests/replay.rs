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
}
