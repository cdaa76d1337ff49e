//! The live view in Foxglove (`run --foxglove`, `[foxglove]`): a real run served by
//! Foxglove's own WebSocket server, read by a client of the tests' own written from
//! Foxglove's protocol specification in Python (tests/foxglove/client.py, `websockets`, with
//! mcap_ros2 decoding each message by the schema the server advertised).
mod common;
use common::*;

use flightloop::foxglove::config::server_in;
use std::collections::BTreeMap;
use std::process::Stdio;

/// run.mcap's CDR channels: topic -> (schema name, schema encoding, schema text).
fn mcap_channels(run: &Path) -> BTreeMap<String, (String, String, String)> {
    let data = std::fs::read(run.join("run.mcap")).expect("run.mcap");
    let summary = mcap::Summary::read(&data)
        .expect("readable summary")
        .expect("a summary section");
    summary
        .channels
        .values()
        .filter(|c| c.message_encoding == "cdr")
        .map(|c| {
            let s = c.schema.as_ref().expect("a schema");
            (
                c.topic.clone(),
                (
                    s.name.clone(),
                    s.encoding.clone(),
                    String::from_utf8(s.data.to_vec()).unwrap(),
                ),
            )
        })
        .collect()
}

/// Every state sample the client got equals trajectory.csv's row of its step, bit for bit,
/// and its message time is its stamp; the samples come in order.
fn states_match_trajectory(run: &Path, samples: &[serde_json::Value]) {
    let rows = trajectory_rows(run);
    let mut last = 0;
    for s in samples {
        let seq = s["seq"].as_u64().unwrap();
        assert!(seq > last, "state seq {seq} after {last}");
        last = seq;
        assert_eq!(
            s["log_time"], s["stamp_ns"],
            "a message's time is its stamp"
        );
        let row = &rows[seq as usize - 1];
        let got: Vec<f64> = s["state"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| f64::from_bits(b.as_u64().unwrap()))
            .collect();
        assert_eq!(&row[1..14], &got[..], "state seq {seq}");
        assert_eq!(
            row[0],
            f64::from_bits(s["sim_time_s"].as_u64().unwrap()),
            "state seq {seq}"
        );
    }
}

/// docs/foxglove/layout.json plots only fields of topics served live (and so recorded in
/// run.mcap, whose channels are the same), and its pose script reads a served topic.
fn layout_names_only_what_is_served(live: &BTreeMap<String, (String, String, String)>) {
    let path = format!("{}/docs/foxglove/layout.json", env!("CARGO_MANIFEST_DIR"));
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut plotted = 0;
    for (id, panel) in layout["configById"].as_object().unwrap() {
        for p in panel["paths"].as_array().into_iter().flatten() {
            let value = p["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').expect("topic.field");
            let field = field.split(['[', '.']).next().unwrap();
            let (_, _, schema) = live
                .get(topic)
                .unwrap_or_else(|| panic!("{id}: {value}: topic {topic} is not served"));
            assert!(
                schema
                    .lines()
                    .any(|l| l.split_whitespace().nth(1) == Some(field)),
                "{id}: {value}: no field {field} in {topic}'s schema:\n{schema}"
            );
            plotted += 1;
        }
    }
    assert!(plotted >= 10, "{plotted} paths");
    let script = layout["userNodes"]["flightloop-pose"]["sourceCode"]
        .as_str()
        .unwrap();
    assert!(script.contains("export const inputs = [\"state\"];"));
    for field in ["position_ned", "attitude"] {
        assert!(live["state"]
            .2
            .lines()
            .any(|l| l.ends_with(&format!(" {field}"))));
    }
}

/// Runs `flightloop ARGS --json --runs-dir RUNS` and, beside it, the Python client on
/// `ws://ADDR` for `count` states within `timeout_s`: the run's report and run directory,
/// and what the client printed.
fn run_with_client(
    args: &[&str],
    runs: &Path,
    addr: &str,
    count: usize,
    timeout_s: u32,
) -> (Report, PathBuf, serde_json::Value) {
    // The client's environment first: made on a fresh machine, it takes longer than a run.
    let py = python();
    let run = Command::new(exe())
        .args(args)
        .arg("--json")
        .arg("--runs-dir")
        .arg(runs)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let client = Command::new(py)
        .arg(format!(
            "{}/tests/foxglove/client.py",
            env!("CARGO_MANIFEST_DIR")
        ))
        .args([
            &format!("ws://{addr}"),
            "state",
            &count.to_string(),
            &timeout_s.to_string(),
        ])
        .output()
        .expect("the tests' python");
    let rep = report_of(&run.wait_with_output().unwrap());
    assert!(
        client.status.success(),
        "the Foxglove client failed:\n{}",
        String::from_utf8_lossy(&client.stderr)
    );
    let got = serde_json::from_slice(&client.stdout).unwrap();
    (rep, only_run_dir(runs), got)
}

#[test]
fn a_foxglove_client_is_served_every_recorded_topic_live_and_its_states_are_the_trajectory() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("foxglove-live");
    let runs = dir.join("runs");
    let port = free_tcp_port();
    let addr = format!("127.0.0.1:{port}");
    const COUNT: usize = 500;
    let (rep, run_dir, got) = run_with_client(
        &["run", "--foxglove", &addr, "--duration", "8"],
        &runs,
        &addr,
        COUNT,
        20,
    );
    assert_eq!(got["subprotocol"], "foxglove.sdk.v1");
    assert!(
        got["server_name"]
            .as_str()
            .unwrap()
            .starts_with("flightloop "),
        "{}",
        got["server_name"]
    );
    // Every topic run.mcap records, advertised live under its name with the same schema
    // (name, encoding and text) and encoding: a layout made for run.mcap finds them.
    let live: BTreeMap<String, (String, String, String)> = got["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            assert_eq!(c["encoding"], "cdr", "{c}");
            let s = |k: &str| c[k].as_str().unwrap().to_string();
            (
                s("topic"),
                (s("schemaName"), s("schemaEncoding"), s("schema")),
            )
        })
        .collect();
    let recorded = mcap_channels(&run_dir);
    assert!(recorded.contains_key("state") && recorded.contains_key("stats/attitude"));
    assert_eq!(live, recorded);
    layout_names_only_what_is_served(&live);
    // The states it got are the plant's, at their stamps.
    let samples = got["samples"].as_array().unwrap();
    assert_eq!(samples.len(), COUNT, "the client got too few states");
    states_match_trajectory(&run_dir, samples);
    // The server's own account: one client, which subscribed to the state; it read every
    // state sample but those its buffer lost (each counted).
    let f = server_in(&rep).expect("a foxglove section");
    assert!(f.problems.is_empty(), "{:?}", f.problems);
    assert_eq!(f.bound, addr);
    assert_eq!((f.connections, f.clients_at_once), (1, 1));
    assert_eq!(f.subscribed, BTreeMap::from([("state".to_string(), 1)]));
    let st = &f.topics["state"];
    assert_eq!(
        st.received + st.missed,
        trajectory_rows(&run_dir).len() as u64,
        "{st:?}"
    );
    assert!(f.delay_us.is_some());
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(md.contains(&format!("Served at ws://{addr}")), "{md}");
}

#[test]
fn in_lockstep_a_client_that_came_before_the_loops_gets_the_trajectory_at_its_stamps() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("foxglove-ls-client");
    let port = free_tcp_port();
    let addr = format!("127.0.0.1:{port}");
    // The loops wait for the client (a lockstep mission takes less wall time than a
    // connection may).
    let cfg = dir.join("quad.toml");
    std::fs::write(
        &cfg,
        format!(
            "{}\n[foxglove]\nlisten = {addr:?}\nwait_for_client_s = 15\nbacklog = 100000\ntopics = [\"state\", \"stats/plant\"]\n",
            default_config_text()
        ),
    )
    .unwrap();
    const COUNT: usize = 300;
    let cfg = cfg.to_str().unwrap();
    let (rep, run_dir, got) = run_with_client(
        &["run", cfg, "--lockstep", "--duration", "20", "--no-mcap"],
        &dir.join("runs"),
        &addr,
        COUNT,
        30,
    );
    // Simulated time outruns the client, and the backlog holds every state of the run: it
    // gets them all from the first (it subscribed before any loop started), each the
    // plant's at its step and stamp.
    let samples = got["samples"].as_array().unwrap();
    assert_eq!(samples.len(), COUNT, "the client got too few states");
    let seqs: Vec<u64> = samples.iter().map(|s| s["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, (1..=COUNT as u64).collect::<Vec<_>>());
    states_match_trajectory(&run_dir, samples);
    let rows = trajectory_rows(&run_dir);
    for s in samples {
        // Lockstep stamps are simulated time: the step's own.
        let seq = s["seq"].as_u64().unwrap() as usize;
        let t = s["stamp_ns"].as_u64().unwrap() as f64 * 1e-9;
        assert!(
            (t - rows[seq - 1][0]).abs() < 1e-6,
            "seq {seq}: stamp {t} s"
        );
    }
    // `topics` names what is served: those two are advertised, and read, and nothing else.
    let mut advertised: Vec<&str> = got["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    advertised.sort();
    assert_eq!(advertised, ["state", "stats/plant"]);
    let f = server_in(&rep).expect("a foxglove section");
    assert!(f.problems.is_empty(), "{:?}", f.problems);
    assert_eq!(
        f.topics.keys().collect::<Vec<_>>(),
        ["state", "stats/plant"]
    );
    // It waited, and a client came (no problem says none did).
    assert!(f.waited_s > 0.0, "{}", f.waited_s);
    assert_eq!(f.subscribed, BTreeMap::from([("state".to_string(), 1)]));
}

#[test]
fn in_lockstep_the_live_view_changes_nothing_of_the_flight() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (plain, plain_dir) = default_lockstep("foxglove-ls-plain", "10", &["--no-mcap"]);
    let (served, served_dir) = default_lockstep(
        "foxglove-ls",
        "10",
        &["--no-mcap", "--foxglove", "127.0.0.1:0"],
    );
    // Simulated time never waits for the view: the flight is the same, bit for bit.
    assert_eq!(trajectory(&served_dir), trajectory(&plain_dir));
    assert_eq!(lockstep_signature(&served), lockstep_signature(&plain));
    assert!(server_in(&plain).is_none());
    let f = server_in(&served).expect("a foxglove section");
    assert!(f.problems.is_empty(), "{:?}", f.problems);
    assert_eq!(f.connections, 0);
    // It read the states as fast as it could; what its buffer lost is counted.
    let st = &f.topics["state"];
    assert_eq!(
        st.received + st.missed,
        trajectory_rows(&served_dir).len() as u64,
        "{st:?}"
    );
    assert!(
        f.delay_us.is_none(),
        "no wall-clock delay in simulated time"
    );
}

#[test]
fn a_bad_address_is_refused_and_a_taken_port_is_reported_while_the_run_flies() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let o = run(&["run", "--foxglove", "localhost", "--duration", "1"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("foxglove.listen: \"localhost\" is not an address and port; give one such as \"127.0.0.1:8765\""),
        "{err}"
    );
    // The port is someone else's: no view, said in the report; the flight goes on.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let runs = tmp("foxglove-taken");
    let rep = run_report(&[
        "run",
        "--foxglove",
        &addr,
        "--duration",
        "2",
        "--no-mcap",
        "--json",
        "--runs-dir",
        runs.to_str().unwrap(),
    ]);
    let f = server_in(&rep).expect("a foxglove section");
    assert!(f.bound.is_empty());
    assert!(
        f.problems
            .iter()
            .any(|p| p.contains(&format!("foxglove.listen: cannot serve on {addr}"))),
        "{:?}",
        f.problems
    );
    assert!(rep
        .loops
        .iter()
        .any(|l| l.name == "plant" && l.releases > 1000));
    let md = std::fs::read_to_string(only_run_dir(&runs).join("report.md")).unwrap();
    assert!(md.contains("No server ran: "), "{md}");
    assert!(
        md.contains(&format!("foxglove.listen: cannot serve on {addr}")),
        "{md}"
    );
    // A wait for a client that never comes: the loops start without one, and say so.
    let cfg = runs.join("wait.toml");
    std::fs::write(
        &cfg,
        format!(
            "{}\n[foxglove]\nlisten = \"127.0.0.1:0\"\nwait_for_client_s = 0.3\n",
            default_config_text()
        ),
    )
    .unwrap();
    let (rep, _) = lockstep_file(&cfg, "2", &runs.join("wait"));
    let f = server_in(&rep).expect("a foxglove section");
    assert_eq!(
        f.problems,
        ["no client subscribed within foxglove.wait_for_client_s = 0.3 s: the loops started without one"]
    );
    assert_eq!(f.connections, 0);
    assert!(rep.loops.iter().all(|l| l.exit == "end"));
}
