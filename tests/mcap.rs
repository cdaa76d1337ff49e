//! run.mcap read back: every channel's message count against what the recorder says it wrote,
//! the recorder's accounting against the publishers' own sequence numbers and the fault
//! ledger, the state samples against trajectory.csv value for value, the attachments and
//! the JSON channels; decoded by the `mcap` crate here and by an independent reader
//! (Python's `mcap` with `mcap-ros2-support`, which decodes the ros2msg schema and CDR).
mod common;
use common::*;

use flightloop::recorder::from_cdr;
use flightloop::stack::msg::VehicleState;
use flightloop_runtime::report::Recording;
use std::collections::BTreeMap;

/// Faults of the real-time run: a publish-side loss on the actuator commands and a kill of
/// the attitude loop (its restart publishes the same topic again from sequence 1).
const FAULTS: &str = r#"
[[fault]]
name = "command-loss"
kind = "drop"
topic = "actuators"
start_s = 0.5
duration_s = 1.0
probability = 0.2
seed = 1

[[fault]]
name = "attitude-kill"
kind = "kill"
target = "attitude"
start_s = 2.0
"#;

fn read_mcap(run: &Path) -> Vec<u8> {
    std::fs::read(run.join("run.mcap")).expect("run.mcap")
}

/// Messages per channel topic, from the file's own summary.
fn channel_counts(data: &[u8]) -> BTreeMap<String, u64> {
    let summary = mcap::Summary::read(data)
        .expect("readable summary")
        .expect("a summary section");
    let stats = summary.stats.expect("statistics");
    summary
        .channels
        .iter()
        .map(|(id, c)| {
            (
                c.topic.clone(),
                *stats.channel_message_counts.get(id).unwrap_or(&0),
            )
        })
        .collect()
}

/// The samples of `topic` in the file, in file order, decoded as `VehicleState`.
fn states(data: &[u8]) -> Vec<VehicleState> {
    mcap::MessageStream::new(data)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "state")
        .map(|m| {
            assert_eq!(m.channel.message_encoding, "cdr");
            let s: VehicleState = from_cdr(&m.data).expect("a VehicleState");
            assert_eq!(
                m.log_time, s.header.stamp_ns,
                "log time is the sample's stamp"
            );
            s
        })
        .collect()
}

/// Every recorded state sample equals trajectory.csv's row of its step, bit for bit.
fn states_match_trajectory(run: &Path, data: &[u8]) -> usize {
    let rows = trajectory_rows(run);
    let st = states(data);
    for s in &st {
        let r = &rows[s.header.seq as usize - 1];
        let mut v = vec![];
        v.extend_from_slice(&s.position_ned);
        v.extend_from_slice(&s.velocity_ned);
        v.extend_from_slice(&s.attitude);
        v.extend_from_slice(&s.rates_body);
        assert_eq!(&r[1..14], &v[..], "state seq {}", s.header.seq);
        assert_eq!(r[0], s.sim_time_s);
    }
    st.len()
}

/// Publish-side ledger rows per topic.
fn ledger_publish_rows(run: &Path) -> BTreeMap<String, u64> {
    let mut m = BTreeMap::new();
    if let Ok(t) = std::fs::read_to_string(run.join("ledger.csv")) {
        for l in t.lines().skip(1) {
            let c: Vec<&str> = l.split(',').collect();
            if c[4] == "publish" {
                *m.entry(c[3].to_string()).or_insert(0) += 1;
            }
        }
    }
    m
}

/// The recording's rows agree with the file and with the publishers' sequence numbers.
fn check_accounting(run: &Path, rep: &Report, data: &[u8]) -> Recording {
    let rec = rep.recording.clone().expect("a recording section");
    assert!(rec.problems.is_empty(), "{:?}", rec.problems);
    let on_disk: Recording =
        serde_json::from_str(&std::fs::read_to_string(run.join("recording.json")).unwrap())
            .unwrap();
    assert_eq!(on_disk.topics, rec.topics);
    assert_eq!(
        rec.bytes,
        std::fs::metadata(run.join("run.mcap")).unwrap().len()
    );
    let counts = channel_counts(data);
    assert_eq!(counts.values().sum::<u64>(), rec.messages);
    // Published: per publishing process its last sequence number, from its summary; a
    // killed process left none, so the newest of its samples in the file stands for it.
    let mut last: BTreeMap<(String, u32), u64> = BTreeMap::new();
    for m in mcap::MessageStream::new(data).unwrap().map(|m| m.unwrap()) {
        if m.channel.message_encoding == "cdr" {
            let seq = u64::from_le_bytes(m.data[4..12].try_into().unwrap());
            let instance = u32::from_le_bytes(m.data[48..52].try_into().unwrap());
            let e = last.entry((m.channel.topic.clone(), instance)).or_insert(0);
            *e = (*e).max(seq);
        }
    }
    for l in &rep.loops {
        for s in summaries(run, &l.name) {
            for o in &s.outputs {
                last.insert((o.topic.clone(), s.pid), o.last_seq);
            }
        }
    }
    let mut published: BTreeMap<String, u64> = BTreeMap::new();
    for ((topic, _), q) in last {
        *published.entry(topic).or_insert(0) += q;
    }
    let ledger = ledger_publish_rows(run);
    for t in &rec.topics {
        assert_eq!(counts.get(&t.topic), Some(&t.written), "{}", t.topic);
        if t.topic.starts_with("stats/") {
            continue;
        }
        // No duplicating fault: each received sample has its own sequence number.
        assert_eq!(
            t.received + t.faulted + t.missed,
            published[&t.topic],
            "{}: every published sequence number is received, taken by a fault or missed",
            t.topic
        );
        // Every sample a publish-side fault took is in the ledger and never arrived.
        assert_eq!(
            t.faulted,
            ledger.get(&t.topic).copied().unwrap_or(0),
            "{}",
            t.topic
        );
    }
    assert_eq!(rec.missed, rec.topics.iter().map(|t| t.missed).sum::<u64>());
    rec
}

#[test]
fn a_realtime_run_with_faults_is_recorded_and_accounted_for() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (out, run_dir, _) = realtime_with_faults("mcap-rt", "4", FAULTS);
    let rep = report_of(&out);
    let data = read_mcap(&run_dir);
    let rec = check_accounting(&run_dir, &rep, &data);
    let act = rec.topics.iter().find(|t| t.topic == "actuators").unwrap();
    assert!(act.faulted > 0, "the loss fault took samples: {act:?}");
    // The killed attitude loop's two instances both published actuator commands, each
    // numbering its samples from 1.
    let mut instances = std::collections::BTreeSet::new();
    for m in mcap::MessageStream::new(&data).unwrap().map(|m| m.unwrap()) {
        if m.channel.topic == "actuators" {
            instances.insert(u32::from_le_bytes(m.data[48..52].try_into().unwrap()));
        }
    }
    assert_eq!(instances.len(), 2, "{instances:?}");
    let n = states_match_trajectory(&run_dir, &data);
    let st = rec.topics.iter().find(|t| t.topic == "state").unwrap();
    assert_eq!(n as u64, st.written);
    assert_eq!(n as u64 + st.missed, trajectory_rows(&run_dir).len() as u64);

    // The JSON channels: one fault message per ledger row, the kill among the events.
    let mut faults_n = 0;
    let mut kill_seen = false;
    for m in mcap::MessageStream::new(&data).unwrap().map(|m| m.unwrap()) {
        match m.channel.topic.as_str() {
            "faults" => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                assert_eq!(v["topic"], "actuators");
                faults_n += 1;
            }
            "events" => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                kill_seen |=
                    v["loop"] == "attitude" && v["what"].as_str().unwrap().contains("SIGKILL");
            }
            _ => {}
        }
    }
    let ledger_rows = std::fs::read_to_string(run_dir.join("ledger.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(faults_n, ledger_rows);
    assert!(kill_seen, "the attitude loop's kill is an event");

    // Attachments: the config as run, the interval log of every loop process.
    let summary = mcap::Summary::read(&data).unwrap().unwrap();
    let names: Vec<String> = summary
        .attachment_indexes
        .iter()
        .map(|a| a.name.clone())
        .collect();
    for l in &rep.loops {
        for s in summaries(&run_dir, &l.name) {
            let h = format!("{}.{}.hlog", l.name, s.pid);
            assert!(names.contains(&h), "{h} not in {names:?}");
        }
    }
    let cfg = summary
        .attachment_indexes
        .iter()
        .find(|a| a.name == "config.toml")
        .expect("config.toml attached");
    let att = mcap::read::attachment(&data, cfg).unwrap();
    assert_eq!(
        att.data.as_ref(),
        std::fs::read(run_dir.join("config.toml"))
            .unwrap()
            .as_slice()
    );

    // The report says it, in both forms.
    let md = std::fs::read_to_string(run_dir.join("report.md")).unwrap();
    assert!(md.contains("## Recording") && md.contains("| actuators | ActuatorCommand |"));

    // An independent reader decodes the schema and CDR to the same values.
    python_reader_agrees(&run_dir);
}

/// Python's `mcap` reader with the ROS 2 decoder (the tests' own environment,
/// tests/requirements.txt) reads the state channel: `position_ned[2]` of every sample, by its
/// sequence number, equals what trajectory.csv says, bit for bit.
fn python_reader_agrees(run: &Path) {
    let script = r#"
import json, struct, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    seqs, pd = [], []
    for _, ch, msg, m in r.iter_decoded_messages(topics=["state"]):
        seqs.append(m.header.seq)
        # The bits, so that no decimal conversion stands between the two readers.
        pd.append(struct.unpack("<Q", struct.pack("<d", m.position_ned[2]))[0])
print(json.dumps({"seqs": seqs, "pd": pd}))
"#;
    let out = Command::new(python())
        .arg("-c")
        .arg(script)
        .arg(run.join("run.mcap"))
        .output()
        .expect("the tests' python");
    assert!(
        out.status.success(),
        "the Python MCAP reader failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = trajectory_rows(run);
    let seqs = v["seqs"].as_array().unwrap();
    let pd = v["pd"].as_array().unwrap();
    assert!(!seqs.is_empty());
    for (q, z) in seqs.iter().zip(pd) {
        let q = q.as_u64().unwrap() as usize;
        assert_eq!(
            f64::from_bits(z.as_u64().unwrap()),
            rows[q - 1][3],
            "state seq {q}"
        );
    }
}

#[test]
fn a_lockstep_recording_misses_nothing_and_decimates_by_sequence() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tmp("mcap-ls");
    let cfg = dir.join("quad.toml");
    let text = default_config_text();
    std::fs::write(
        &cfg,
        format!(
            "{text}\n[topic.sensors]\nrecord_every = 10\n\n[topic.velocity_sp]\nrecord_every = 0\n"
        ),
    )
    .unwrap();
    let (rep, run_dir) = lockstep_file(&cfg, "10", &dir);
    let data = read_mcap(&run_dir);
    let rec = check_accounting(&run_dir, &rep, &data);
    // The master holds simulated time back for the recorder: nothing is missed.
    for t in &rec.topics {
        assert_eq!(t.missed, 0, "{t:?}");
    }
    let n = states_match_trajectory(&run_dir, &data);
    assert_eq!(n, trajectory_rows(&run_dir).len());
    let sensors = rec.topics.iter().find(|t| t.topic == "sensors").unwrap();
    assert_eq!(sensors.every, 10);
    assert_eq!(sensors.written, sensors.received / 10, "{sensors:?}");
    assert!(
        !channel_counts(&data).contains_key("velocity_sp"),
        "record_every = 0 leaves the topic out"
    );
    // A report rebuilt from the run's files keeps its Recording section and run.mcap.
    let rebuilt = rebuilt_report(&run_dir);
    assert_eq!(rebuilt.recording, rep.recording);
    assert!(
        rebuilt.files.iter().any(|f| f == "run.mcap"),
        "{:?}",
        rebuilt.files
    );
    // Damaged files are named, with what to do. A recording cut short:
    let mcap = run_dir.join("run.mcap");
    let bytes = std::fs::read(&mcap).unwrap();
    std::fs::write(&mcap, &bytes[..bytes.len() / 2]).unwrap();
    let out = run(&["replay", run_dir.to_str().unwrap(), "--loop", "attitude"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("run.mcap: a damaged recording"),
        "{err}"
    );
    // A report that does not parse points to --rebuild.
    std::fs::write(run_dir.join("report.json"), "{ not json").unwrap();
    let out = run(&["report", run_dir.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--rebuild"), "{err}");
}

#[test]
fn no_mcap_records_nothing() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (rep, run_dir) = default_lockstep("mcap-off", "1", &["--no-mcap"]);
    assert!(rep.recording.is_none());
    assert!(!run_dir.join("run.mcap").exists());
}

#[test]
fn the_recorder_does_not_change_a_lockstep_flight() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // The master waits for the recorder now and then; what it simulates must not depend on
    // it: the trajectory with and without run.mcap is the same, bit for bit.
    let traj = |tag: &str, extra: &[&str]| {
        let (rep, run_dir) = default_lockstep(tag, "3", extra);
        (rep, trajectory(&run_dir))
    };
    let (with, t_with) = traj("mcap-on", &[]);
    let (without, t_without) = traj("mcap-off", &["--no-mcap"]);
    assert!(with.recording.is_some() && without.recording.is_none());
    assert_eq!(t_with.lines().count(), 3001);
    assert!(t_with == t_without, "the trajectories differ");
}
