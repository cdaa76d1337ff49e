//! The MCAP recorder: `run.mcap`, every topic of a run with each sample's header and payload,
//! the loops' stats snapshots, the fault ledger and the process events, with the config, the
//! report and the interval logs attached.
//!
//! It is its own process (`flightloop record --run DIR`, started by the supervisor before the
//! loops), at normal priority behind the SCHED_FIFO loops and niced, reading every topic as
//! one more subscriber with a deep buffer (`bus::RECORD_BUFFER`). A loop never waits for it:
//! when it falls behind, its oldest unread sample is overwritten. What it did not receive is
//! counted at the end from the publishers' own sequence numbers (each loop's summary gives
//! its last one per output) and split into what a publish-side fault took (the fault ledger
//! lists those) and what the recorder missed; both go into the report.
//!
//! Encoding: each sample type has a ROS 2 message schema (`ros2msg`) made from its full field
//! list (`Message::LAYOUT`, checked at compile time to cover every byte), and each message
//! is CDR: the four-byte little-endian encapsulation header, then the sample's bytes as they
//! are. repr(C) on this target and CDR align every field to its size, so the layout is the
//! encoding, and Foxglove and PlotJuggler decode it without plugins (`state.position_ned[2]`).
//! The ledger and the events are JSON channels with a JSON schema.
//!
//! Times: a message's log and publish time are the sample's `stamp_ns`, the run's clock
//! (CLOCK_MONOTONIC in real time, simulated time in lockstep), so a plot of a recorded topic
//! lines up with trajectory.csv, whatever the recorder's own delay.

use anyhow::{bail, Context, Result};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Duration;

use flightloop_runtime::bus::{Bus, BusError, Qos, Receiver};
pub use flightloop_runtime::cdr::{cdr, from_cdr, ros2_schema, schema_name};
use flightloop_runtime::msg::{Message, LAYOUT_VERSION};
use flightloop_runtime::report::{RecordedTopic, Recording};
use flightloop_runtime::stats::LoopSummary;
use flightloop_runtime::{node, run_dir, supervisor};

type Out = mcap::Writer<BufWriter<File>>;

/// Nice value of the recorder (behind every SCHED_OTHER process of normal priority too).
const NICE: libc::c_int = 10;

/// The sequence numbers one publisher instance used that reached the recorder.
#[derive(Default)]
struct Seen {
    bits: Vec<u64>,
    distinct: u64,
    max: u64,
}

impl Seen {
    fn add(&mut self, seq: u64) {
        let (w, b) = ((seq / 64) as usize, seq % 64);
        if w >= self.bits.len() {
            self.bits.resize(w + 1, 0);
        }
        if self.bits[w] & (1 << b) == 0 {
            self.bits[w] |= 1 << b;
            self.distinct += 1;
        }
        self.max = self.max.max(seq);
    }
    fn has(&self, seq: u64) -> bool {
        let w = (seq / 64) as usize;
        w < self.bits.len() && self.bits[w] & (1 << (seq % 64)) != 0
    }
}

/// What the run's files say at the end, for counting what did not arrive.
struct Ends {
    /// (topic, instance) -> the publisher's last sequence number.
    last_seq: HashMap<(String, u32), u64>,
    /// topic -> sequence numbers a publish-side fault acted on.
    faulted: HashMap<String, Vec<u64>>,
}

/// One recorded topic of sample type `T`.
struct Tap<T: Message> {
    topic: String,
    rx: Receiver<T>,
    channel: u16,
    every: u64,
    received: u64,
    written: u64,
    /// (source, instance) -> what arrived.
    streams: HashMap<(u32, u32), Seen>,
}

/// A recorded topic whatever its type.
trait Recorded {
    /// Writes what arrived since the last call; how many samples that was. `tick` rises to
    /// the newest lockstep tick seen.
    fn drain(&mut self, out: &mut Out, buf: &mut Vec<u8>, tick: &mut u64) -> Result<usize>;
    /// The topic's row of the recording.
    fn row(&self, ends: &Ends) -> RecordedTopic;
}

impl<T: Message> Recorded for Tap<T> {
    fn drain(&mut self, out: &mut Out, buf: &mut Vec<u8>, tick: &mut u64) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.rx.receive().map_err(BusError::from)? {
            n += 1;
            self.received += 1;
            let h = *s.header();
            *tick = (*tick).max(h.tick);
            self.streams
                .entry((h.source, h.instance))
                .or_default()
                .add(h.seq);
            if h.seq % self.every != 0 {
                continue;
            }
            cdr(&s, buf);
            out.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.channel,
                    sequence: h.seq as u32,
                    log_time: h.stamp_ns,
                    publish_time: h.stamp_ns,
                },
                buf,
            )?;
            self.written += 1;
        }
        Ok(n)
    }

    fn row(&self, ends: &Ends) -> RecordedTopic {
        let none = vec![];
        let faulted_seqs = ends.faulted.get(&self.topic).unwrap_or(&none);
        let (mut faulted, mut missing) = (0, 0);
        for (&(_, instance), seen) in &self.streams {
            let last = ends
                .last_seq
                .get(&(self.topic.clone(), instance))
                .copied()
                .unwrap_or(seen.max)
                .max(seen.max);
            let gone = last.saturating_sub(seen.distinct);
            // Of what never came, what a publish-side fault took (the ledger may list a
            // long fault's samples only in part: the rest counts as the recorder's).
            let taken = faulted_seqs
                .iter()
                .filter(|&&q| q >= 1 && q <= last && !seen.has(q))
                .count() as u64;
            faulted += taken.min(gone);
            missing += gone - taken.min(gone);
        }
        // A publisher instance the recorder never heard from at all.
        for ((topic, instance), last) in &ends.last_seq {
            if topic == &self.topic && !self.streams.keys().any(|(_, i)| i == instance) {
                missing += last;
            }
        }
        RecordedTopic {
            topic: self.topic.clone(),
            msg: T::NAME.to_string(),
            every: self.every as u32,
            received: self.received,
            written: self.written,
            faulted,
            missed: missing,
        }
    }
}

/// Opens topic `topic` as sample type `T` and adds its schema and channel.
struct Open<'a> {
    bus: &'a Bus,
    out: &'a mut Out,
    topic: &'a str,
    qos: Qos,
    every: u32,
    schemas: &'a mut BTreeMap<&'static str, u16>,
}

/// What the recorder does with a sample type: its entry in the registry.
pub struct Entry {
    open: fn(Open<'_>) -> Result<Box<dyn Recorded>>,
}

impl Entry {
    pub fn of<T: Message>() -> Self {
        Self {
            open: |v| v.call::<T>(),
        }
    }
}

impl Open<'_> {
    fn call<T: Message>(self) -> Result<Box<dyn Recorded>> {
        let schema = match self.schemas.get(T::NAME) {
            Some(id) => *id,
            None => {
                let id = self.out.add_schema(
                    &schema_name(T::NAME),
                    "ros2msg",
                    ros2_schema::<T>().as_bytes(),
                )?;
                self.schemas.insert(T::NAME, id);
                id
            }
        };
        let meta = BTreeMap::from([
            ("flightloop.type".to_string(), T::NAME.to_string()),
            ("flightloop.layout".to_string(), LAYOUT_VERSION.to_string()),
            ("flightloop.every".to_string(), self.every.to_string()),
        ]);
        let channel = self.out.add_channel(schema, self.topic, "cdr", &meta)?;
        let rx = self
            .bus
            .recording_receiver::<T>(self.topic, self.qos)
            .map_err(BusError::from)
            .with_context(|| format!("cannot subscribe to {}", self.topic))?;
        Ok(Box::new(Tap {
            topic: self.topic.to_string(),
            rx,
            channel,
            every: self.every.max(1) as u64,
            received: 0,
            written: 0,
            streams: HashMap::new(),
        }))
    }
}

/// Subscribes to every recorded topic of the run and to each loop's stats and parameter
/// topics, and adds their schemas and channels.
fn open_taps(
    bus: &Bus,
    resolved: &flightloop_runtime::config::Resolved,
    out: &mut Out,
) -> Result<Vec<Box<dyn Recorded>>> {
    let mut schemas = BTreeMap::new();
    let mut taps: Vec<Box<dyn Recorded>> = vec![];
    for t in resolved.topics.values() {
        let Some(m) = t.msg else { continue };
        if t.record_every == 0 {
            continue;
        }
        let open = Open {
            bus,
            out,
            topic: &t.name,
            qos: t.qos,
            every: t.record_every,
            schemas: &mut schemas,
        };
        match flightloop_runtime::registry::entry::<Entry>(m.name) {
            Some(e) => taps.push((e.open)(open)?),
            None => eprintln!(
                "flightloop record: {}: cannot decode {} samples; not recorded",
                t.name, m.name
            ),
        }
    }
    // The per-loop channels beside the topics: stats, live parameters and, with a
    // `[mavlink]` table, the missions uploaded through the bridge (replay applies them).
    enum Side {
        Stats,
        Params,
        Mission,
    }
    for lp in &resolved.set.loops {
        let mut sides = vec![
            (node::stats_topic(&lp.name), Side::Stats),
            (node::params_topic(&lp.name), Side::Params),
        ];
        if resolved.set.tool("mavlink").is_some() {
            sides.push((node::mission_topic(&lp.name), Side::Mission));
        }
        for (topic, side) in sides {
            let open = Open {
                bus,
                out,
                topic: &topic,
                qos: Qos::latest(),
                every: 1,
                schemas: &mut schemas,
            };
            taps.push(match side {
                Side::Stats => open.call::<flightloop_runtime::msg::LoopStatsSnapshot>()?,
                Side::Params => open.call::<flightloop_runtime::msg::ParamState>()?,
                Side::Mission => open.call::<flightloop_runtime::msg::Mission>()?,
            });
        }
    }
    Ok(taps)
}

/// The recorder attached to the lockstep bells, detached when dropped.
struct Attached<'a>(
    Option<&'a flightloop_runtime::lockstep::bells::Bells>,
    usize,
);

impl Drop for Attached<'_> {
    fn drop(&mut self) {
        if let Some(b) = self.0 {
            b.detach_recorder(self.1);
        }
    }
}

/// `flightloop record --run DIR`: records the run until its standard input closes (the
/// supervisor closes it after the report), then writes `recording.json`.
pub fn record(run: &Path) -> Result<()> {
    // Ctrl-C reaches the whole process group: the recorder closes when the supervisor says,
    // after the loops, so the file gets everything they sent.
    // SAFETY: setting a signal disposition and this process's nice value.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_IGN);
        libc::setpriority(libc::PRIO_PROCESS, 0, NICE);
    }
    let resolved = flightloop_runtime::registry::run_config(run)?;
    let path = run.join(run_dir::MCAP);
    let file = File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = mcap::WriteOptions::new()
        // lz4 chunks: in a lockstep run of the default mission zstd writes a file 14 %
        // smaller (20.7 against 24.0 MB) for 1.7 times the recorder's CPU time (0.29 against
        // 0.17 s), which the loops then lack on a small machine. Foxglove and PlotJuggler
        // read both.
        .compression(Some(mcap::Compression::Lz4))
        .library(format!("flightloop {}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, file))?;
    let bus = Bus::new(&supervisor::run_id_of(run), "recorder")?;
    let mut taps = open_taps(&bus, &resolved, &mut out)?;
    // In lockstep the master holds simulated time back for the recorder (`bells`).
    let n_loops = resolved.set.loops.len();
    let bells = match resolved.set.run.lockstep {
        true => Some(
            flightloop_runtime::lockstep::bells::Bells::open(run, n_loops)
                .context("cannot map the lockstep bells")?,
        ),
        false => None,
    };
    // Detached on every way out (an error too): the master must not wait for a recorder
    // that is gone.
    let attached = Attached(bells.as_ref(), n_loops);
    if let Some(b) = attached.0 {
        b.set_recorded(n_loops, 0);
    }
    // Every subscriber exists: the supervisor may start the loops.
    let closed = flightloop_runtime::supervisor::child::ready()?;
    let mut buf = Vec::with_capacity(1024);
    // Real time: a pass every 20 ms (20 samples per 1 kHz topic, a 25th of the buffer), so
    // the recorder wakes 50 times a second, not after every sample. Lockstep: as fast as
    // the master goes, resting only when nothing came.
    let (pause, rest_always) = match bells {
        Some(_) => (Duration::from_micros(200), false),
        None => (Duration::from_millis(20), true),
    };
    let mut tick = 0;
    loop {
        // Read the flag before draining: a close seen here means every loop had ended
        // before this pass, so what the pass finds is the last of it.
        let last = closed.load(Ordering::Acquire);
        // Every topic is read below after the master reached `before`: what it published
        // up to that tick is in the file once this pass ends.
        let before = tick;
        let mut n = 0;
        for t in taps.iter_mut() {
            n += t.drain(&mut out, &mut buf, &mut tick)?;
        }
        if let Some(b) = attached.0 {
            b.set_recorded(n_loops, before);
        }
        if last && n == 0 {
            break;
        }
        if n == 0 || rest_always {
            std::thread::sleep(pause);
        }
    }
    drop(attached);
    close(run, &resolved, out, &taps)
}

/// The end of the recording: what did not arrive, the ledger and the events as channels, the
/// run's files as attachments, then `recording.json`.
fn close(
    run: &Path,
    resolved: &flightloop_runtime::config::Resolved,
    mut out: Out,
    taps: &[Box<dyn Recorded>],
) -> Result<()> {
    let ends = ends(run)?;
    let rows: Vec<RecordedTopic> = taps.iter().map(|t| t.row(&ends)).collect();
    let t0 = run_dir::time_base_ns(run, resolved.set.run.lockstep);
    let mut messages: u64 = rows.iter().map(|r| r.written).sum();
    messages += ledger_channel(run, &mut out, t0)?;
    let report = flightloop_runtime::report::read(run).ok();
    if let Some(r) = &report {
        messages += events_channel(&r.process_events, &mut out, t0)?;
        messages += params_channel(&r.param_changes, &mut out, t0)?;
    }
    out.write_metadata(&mcap::records::Metadata {
        name: "flightloop.run".into(),
        metadata: BTreeMap::from([
            ("run_id".to_string(), supervisor::run_id_of(run)),
            ("name".to_string(), resolved.set.run.name.clone()),
            (
                "clock".to_string(),
                if resolved.set.run.lockstep {
                    "simulated time [ns]".to_string()
                } else {
                    "CLOCK_MONOTONIC [ns]".to_string()
                },
            ),
            ("epoch_ns".to_string(), t0.to_string()),
            (
                "duration_s".to_string(),
                resolved.set.run.duration_s.to_string(),
            ),
        ]),
    })?;
    attach_files(run, &mut out, t0)?;
    out.finish()?;
    drop(out);
    let missed = rows.iter().map(|r| r.missed).sum();
    let rec = Recording {
        file: run_dir::MCAP.to_string(),
        bytes: std::fs::metadata(run.join(run_dir::MCAP))
            .map(|m| m.len())
            .unwrap_or(0),
        messages,
        topics: rows,
        missed,
        cpu_s: flightloop_runtime::supervisor::child::cpu_seconds(),
        problems: vec![],
    };
    std::fs::write(
        run.join(run_dir::RECORDING),
        serde_json::to_string_pretty(&rec)?,
    )?;
    Ok(())
}

/// The publishers' last sequence numbers (the loops' summaries) and the samples faults
/// acted on at publication or on the link into this host (the merged ledger).
fn ends(run: &Path) -> Result<Ends> {
    let mut last_seq = HashMap::new();
    for e in std::fs::read_dir(run)?.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        // `<loop>.<pid>.json`: the loops' summaries (report.json, machine.json ... are not).
        let is_summary = name
            .strip_suffix(".json")
            .and_then(|b| b.rsplit_once('.'))
            .is_some_and(|(_, pid)| pid.parse::<u32>().is_ok());
        if !is_summary {
            continue;
        }
        let Ok(s) = serde_json::from_str::<LoopSummary>(&std::fs::read_to_string(&p)?) else {
            continue;
        };
        for o in &s.outputs {
            last_seq.insert((o.topic.clone(), s.pid), o.last_seq);
        }
    }
    let mut faulted: HashMap<String, Vec<u64>> = HashMap::new();
    if let Ok(text) = std::fs::read_to_string(run.join(run_dir::LEDGER)) {
        // t_s,fault,kind,topic,side,port_of,seq
        for line in text.lines().skip(1) {
            let c: Vec<&str> = line.split(',').collect();
            // A fault on the Zenoh link into this host (side "bridge") took its samples
            // before they were published here, as a publish-side one does.
            if c.len() >= 7 && (c[4] == "publish" || c[4] == "bridge") {
                if let Ok(seq) = c[6].parse::<u64>() {
                    faulted.entry(c[3].to_string()).or_default().push(seq);
                }
            }
        }
    }
    Ok(Ends { last_seq, faulted })
}

fn at_ns(t0: u64, t_s: f64) -> u64 {
    (t0 as f64 + t_s.max(0.0) * 1e9) as u64
}

/// Writes `msgs` ((time [s after the epoch], message)) as JSON channel `topic` whose schema
/// `title` has the fields `props` ((name, JSON type)); no channel when there is none.
fn json_messages(
    out: &mut Out,
    t0: u64,
    (topic, title): (&str, &str),
    props: &[(&str, &str)],
    msgs: Vec<(f64, serde_json::Value)>,
) -> Result<u64> {
    if msgs.is_empty() {
        return Ok(0);
    }
    let properties: serde_json::Map<String, serde_json::Value> = props
        .iter()
        .map(|(k, t)| (k.to_string(), serde_json::json!({ "type": t })))
        .collect();
    let schema = serde_json::json!({ "title": title, "type": "object", "properties": properties });
    let id = out.add_schema(title, "jsonschema", schema.to_string().as_bytes())?;
    let ch = out.add_channel(id, topic, "json", &BTreeMap::new())?;
    for (i, (t_s, msg)) in msgs.iter().enumerate() {
        let t = at_ns(t0, *t_s);
        out.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            msg.to_string().as_bytes(),
        )?;
    }
    Ok(msgs.len() as u64)
}

/// The fault ledger as channel `faults`: one message per sample a fault acted on.
fn ledger_channel(run: &Path, out: &mut Out, t0: u64) -> Result<u64> {
    let Ok(text) = std::fs::read_to_string(run.join(run_dir::LEDGER)) else {
        return Ok(0);
    };
    let msgs = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<&str>>())
        // Parameter changes have their own channel.
        .filter(|c| c.len() >= 7 && c[2] != "param")
        .map(|c| {
            let t_s: f64 = c[0].parse().unwrap_or(0.0);
            let m = serde_json::json!({
                "t_s": t_s, "fault": c[1], "kind": c[2], "topic": c[3], "side": c[4],
                "port_of": c[5], "seq": c[6].parse::<u64>().unwrap_or(0),
            });
            (t_s, m)
        })
        .collect();
    let props = [
        ("t_s", "number"),
        ("fault", "string"),
        ("kind", "string"),
        ("topic", "string"),
        ("side", "string"),
        ("port_of", "string"),
        ("seq", "integer"),
    ];
    json_messages(out, t0, ("faults", "flightloop.FaultEvent"), &props, msgs)
}

/// The supervisor's process events as channel `events`.
fn events_channel(
    events: &[flightloop_runtime::report::ProcessEvent],
    out: &mut Out,
    t0: u64,
) -> Result<u64> {
    let msgs = events
        .iter()
        .map(|e| {
            let m = serde_json::json!({
                "t_s": e.t_s, "loop": e.loop_name, "pid": e.pid, "what": e.what,
                "failure": e.failure,
            });
            (e.t_s, m)
        })
        .collect();
    let props = [
        ("t_s", "number"),
        ("loop", "string"),
        ("pid", "integer"),
        ("what", "string"),
        ("failure", "boolean"),
    ];
    json_messages(out, t0, ("events", "flightloop.ProcessEvent"), &props, msgs)
}

/// The live parameter changes as channel `params`.
fn params_channel(
    changes: &[flightloop_runtime::report::LoopParamChange],
    out: &mut Out,
    t0: u64,
) -> Result<u64> {
    let msgs = changes
        .iter()
        .map(|p| Ok((p.change.t_s, serde_json::to_value(p)?)))
        .collect::<Result<Vec<_>>>()?;
    let props = [
        ("t_s", "number"),
        ("loop", "string"),
        ("name", "string"),
        ("old", "number"),
        ("new", "number"),
        ("who", "string"),
        ("result", "string"),
    ];
    json_messages(out, t0, ("params", "flightloop.ParamChange"), &props, msgs)
}

/// The config, the report, the machine's facts and the interval logs as attachments.
fn attach_files(run: &Path, out: &mut Out, t0: u64) -> Result<()> {
    let mut names: Vec<(String, &str)> = vec![
        (run_dir::CONFIG.into(), "application/toml"),
        (run_dir::REPORT_JSON.into(), "application/json"),
        (run_dir::REPORT_MD.into(), "text/markdown"),
        (run_dir::MACHINE.into(), "application/json"),
    ];
    let mut hlogs: Vec<String> = std::fs::read_dir(run)?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".hlog"))
        .collect();
    hlogs.sort();
    names.extend(hlogs.into_iter().map(|n| (n, "text/plain")));
    for (name, media) in names {
        let Ok(data) = std::fs::read(run.join(&name)) else {
            continue;
        };
        out.attach(&mcap::Attachment {
            log_time: t0,
            create_time: t0,
            name,
            media_type: media.to_string(),
            data: Cow::Owned(data),
        })?;
    }
    Ok(())
}

/// Checks that `path` is a complete MCAP file (its summary readable), for the supervisor's
/// verdict on a recorder that exited.
pub fn check(path: &Path) -> Result<()> {
    let data = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if mcap::Summary::read(&data)?.is_none() {
        bail!("{}: no summary section", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seen_counts_distinct_sequence_numbers() {
        let mut s = Seen::default();
        for q in [1, 2, 2, 5, 64, 65] {
            s.add(q);
        }
        assert_eq!((s.distinct, s.max), (5, 65));
        assert!(s.has(64) && !s.has(3) && !s.has(1000));
    }
}
