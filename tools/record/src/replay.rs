//! `flightloop replay RUN --loop NAME`: one loop of a recorded run stepped again on what it
//! read there, its outputs compared with the recorded ones.
//!
//! What the loop read comes from two files of the run: its read trace
//! (`<loop>.<pid>.reads`: per release the wake time, and per input the read time and the
//! publisher instance and sequence number of the newest sample taken) and run.mcap (every
//! sample on the wire with its header). Before each traced release the samples the loop had
//! taken since the previous one go onto its input topics, headers and all, in sequence
//! order; then the law steps at the traced read time (`node::replay::Replayer`), and what it
//! publishes is compared, field by field, with what that process published in the run.
//! Unchanged, a deterministic law reproduces its outputs bit for bit; with `--config` (a
//! retuned gain) the comparison shows what the change does against the same real timing.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use flightloop_runtime::bus::{Bus, BusError, Qos, Receiver, Sender};
use flightloop_runtime::config::{self, Resolved};
use flightloop_runtime::msg::Message;
use flightloop_runtime::node::{replay::Replayer, trace};
use flightloop_runtime::{rt, run_dir};

use flightloop_runtime::cdr::from_cdr;

/// A recorded sample: (instance, seq) -> CDR bytes.
type Recorded = BTreeMap<(u32, u64), Vec<u8>>;

/// The replay's verdict on one output topic.
#[derive(Debug, Clone, Serialize, Default)]
pub struct OutputCompare {
    pub topic: String,
    /// Samples the process published in the run (in run.mcap) and the replay published.
    pub recorded: u64,
    pub replayed: u64,
    /// Pairs compared (by sequence number).
    pub compared: u64,
    /// Pairs equal in every float field, bit for bit.
    pub identical: u64,
    /// Largest |replayed - recorded| per float field (NaN against a number counts as inf).
    pub max_diff: BTreeMap<String, f64>,
    pub first_divergence: Option<Divergence>,
}

/// The first sample of a topic that differs.
#[derive(Debug, Clone, Serialize)]
pub struct Divergence {
    pub seq: u64,
    /// Seconds after the run's epoch (simulated in lockstep).
    pub t_s: f64,
    pub field: String,
    pub recorded: f64,
    pub replayed: f64,
}

/// What `replay` found.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    pub run: String,
    #[serde(rename = "loop")]
    pub loop_name: String,
    pub pid: u32,
    /// The config replayed (the run's, or `--config`).
    pub config: String,
    pub releases: u64,
    /// Samples the trace says were taken that run.mcap does not hold (decimated, missed
    /// by the recorder): the replay is not exact where this is not 0.
    pub inputs_missing: u64,
    pub outputs: Vec<OutputCompare>,
    /// True when every output sample matched bit for bit and none is missing or extra.
    pub reproduced: bool,
    /// The plot of each output's most different field (`replay.<loop>.png` in the run).
    pub plot: Option<String>,
    /// The live parameter changes the run applied to this loop (`param set`, MAVLink
    /// PARAM_SET, `[[param]]`), applied again before the release each took effect at.
    pub changes_applied: Vec<String>,
    /// Recorded changes not applied: of a parameter `--config` sets otherwise (the retuned
    /// value stands), or without the release they took effect at (a summary of an older run).
    pub changes_overridden: Vec<String>,
}

/// A recorded change to apply again: before release `release`, `name` = `value`, or a
/// mission's waypoints.
struct Change {
    release: u64,
    name: String,
    value: f64,
    mission: Option<Vec<f64>>,
    text: String,
}

/// The distinct missions recorded on loop `name`'s mission topic, in the order they were
/// sent (each upload is sent a few times, under one id): their waypoints.
fn recorded_missions(samples: &HashMap<String, Recorded>, name: &str) -> Vec<Vec<f64>> {
    let topic = flightloop_runtime::node::mission_topic(name);
    let mut ids: Vec<u64> = vec![];
    let mut out = vec![];
    for bytes in samples.get(&topic).into_iter().flat_map(|r| r.values()) {
        let Some(m) = from_cdr::<flightloop_runtime::msg::Mission>(bytes) else {
            continue;
        };
        if m.id == 0 || ids.contains(&m.id) {
            continue;
        }
        ids.push(m.id);
        let n = (m.count as usize).min(flightloop_runtime::msg::MAX_MISSION);
        out.push(m.waypoints[..3 * n].to_vec());
    }
    out
}

/// The changes the run applied to loop `name` (process `pid`), from its summary: those
/// to apply again, and the text of those not applied, with why. A parameter that `--config`
/// (`retuned`) sets to another value than the run's config (`recorded`) keeps the retuned
/// value.
fn recorded_changes(
    run: &Path,
    name: &str,
    pid: u32,
    (recorded, retuned): (&Resolved, Option<&Resolved>),
    samples: &HashMap<String, Recorded>,
) -> Result<(Vec<Change>, Vec<String>)> {
    let mut missions = recorded_missions(samples, name).into_iter();
    let path = run.join(run_dir::summary_file(name, pid));
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok((vec![], vec![]));
    };
    let summary: flightloop_runtime::stats::LoopSummary = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a loop summary", path.display()))?;
    let own = |r: &Resolved, p: &str| r.loop_named(name).and_then(|l| l.params.get(p).cloned());
    let (mut apply, mut not) = (vec![], vec![]);
    for c in summary
        .param_changes
        .iter()
        .filter(|c| c.result == "applied")
    {
        let text = format!("{:.3} s {name}.{} = {} ({})", c.t_s, c.name, c.new, c.who);
        if c.name == "mission (waypoints)" {
            match (c.release, missions.next()) {
                (Some(release), Some(w)) => apply.push(Change {
                    release,
                    name: c.name.clone(),
                    value: c.new,
                    mission: Some(w),
                    text: format!(
                        "{:.3} s {name}: a mission of {} waypoints ({})",
                        c.t_s, c.new, c.who
                    ),
                }),
                (None, _) => not.push(format!("{text}: the summary has no release index")),
                (_, None) => not.push(format!("{text}: run.mcap holds no such mission")),
            }
            continue;
        }
        match (c.release, retuned) {
            (None, _) => not.push(format!("{text}: the summary has no release index")),
            (Some(_), Some(r)) if own(r, &c.name) != own(recorded, &c.name) => {
                not.push(format!("{text}: --config sets {} itself", c.name))
            }
            (Some(release), _) => apply.push(Change {
                release,
                name: c.name.clone(),
                value: c.new,
                mission: None,
                text,
            }),
        }
    }
    apply.sort_by_key(|c| c.release);
    Ok((apply, not))
}

/// Feeds one input topic.
trait Feed {
    /// Sends the samples of `instance` after `after` up to `upto` (sequence numbers);
    /// returns how many of them run.mcap lacks.
    fn feed(&mut self, instance: u32, after: u64, upto: u64) -> Result<u64>;
}

struct Feeder<T: Message> {
    tx: Sender<T>,
    samples: Recorded,
    /// Sequence numbers a publish-side fault took (the ledger): never on the wire.
    faulted: std::collections::HashSet<u64>,
}

impl<T: Message> Feed for Feeder<T> {
    fn feed(&mut self, instance: u32, after: u64, upto: u64) -> Result<u64> {
        let mut missing = 0;
        for seq in after + 1..=upto {
            match self.samples.get(&(instance, seq)) {
                Some(data) => {
                    let s: T = from_cdr(data).context("a recorded sample of the wrong size")?;
                    self.tx.send(s).map_err(BusError::from)?;
                }
                None => missing += !self.faulted.contains(&seq) as u64,
            }
        }
        Ok(missing)
    }
}

/// A field's name, and its recorded and replayed values against time [s].
type FieldSeries = (String, Vec<(f64, f64)>, Vec<(f64, f64)>);

/// Collects and compares one output topic.
trait Collect {
    fn collect(&mut self, base_ns: u64) -> Result<()>;
    fn verdict(&self) -> OutputCompare;
    /// The field that differs most (the first one when none does): its name and the
    /// recorded and replayed values against time.
    fn series(&self) -> FieldSeries;
}

struct Collector<T: Message> {
    rx: Receiver<T>,
    /// The recorded outputs of the replayed process, by sequence number.
    recorded: BTreeMap<u64, T>,
    out: OutputCompare,
    /// (time [s], recorded, replayed) of every compared pair.
    pairs: Vec<(f64, T, T)>,
}

impl<T: Message> Collect for Collector<T> {
    fn collect(&mut self, base_ns: u64) -> Result<()> {
        while let Some(s) = self.rx.receive().map_err(BusError::from)? {
            self.out.replayed += 1;
            let Some(r) = self.recorded.get(&s.header().seq) else {
                continue;
            };
            self.out.compared += 1;
            let t_s = r.header().stamp_ns.saturating_sub(base_ns) as f64 * 1e-9;
            self.pairs.push((t_s, *r, s));
            let mut same = true;
            let mut at = 0;
            for (name, n) in T::FIELDS {
                for i in 0..*n {
                    let (a, b) = (r.floats()[at + i], s.floats()[at + i]);
                    if a.to_bits() == b.to_bits() {
                        continue;
                    }
                    same = false;
                    let d = if a.is_finite() && b.is_finite() {
                        (a - b).abs()
                    } else {
                        f64::INFINITY
                    };
                    let field = if *n == 1 {
                        name.to_string()
                    } else {
                        format!("{name}[{i}]")
                    };
                    let m = self.out.max_diff.entry(field.clone()).or_insert(0.0);
                    *m = m.max(d);
                    if self.out.first_divergence.is_none() {
                        self.out.first_divergence = Some(Divergence {
                            seq: s.header().seq,
                            t_s,
                            field,
                            recorded: a,
                            replayed: b,
                        });
                    }
                }
                at += n;
            }
            self.out.identical += same as u64;
        }
        Ok(())
    }

    fn verdict(&self) -> OutputCompare {
        self.out.clone()
    }

    fn series(&self) -> FieldSeries {
        let worst = self
            .out
            .max_diff
            .iter()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(f, _)| f.clone());
        let field = worst.unwrap_or_else(|| {
            let (n, len) = T::FIELDS.first().copied().unwrap_or(("", 1));
            if len == 1 {
                n.to_string()
            } else {
                format!("{n}[0]")
            }
        });
        let Ok(at) = T::field_index(&field) else {
            return (field, vec![], vec![]);
        };
        let rec = self
            .pairs
            .iter()
            .map(|(t, r, _)| (*t, r.floats()[at]))
            .collect();
        let rep = self
            .pairs
            .iter()
            .map(|(t, _, s)| (*t, s.floats()[at]))
            .collect();
        (field, rec, rep)
    }
}

/// What replay does with a sample type: its entry in the registry.
pub struct Entry {
    feed: fn(MakeFeed<'_>) -> Result<Box<dyn Feed>>,
    collect: fn(MakeCollect<'_>) -> Result<Box<dyn Collect>>,
}

impl Entry {
    pub fn of<T: Message>() -> Self {
        Self {
            feed: |v| v.call::<T>(),
            collect: |v| v.call::<T>(),
        }
    }
}

struct MakeFeed<'a> {
    bus: &'a Bus,
    topic: &'a str,
    qos: Qos,
    samples: Recorded,
    faulted: std::collections::HashSet<u64>,
}

impl MakeFeed<'_> {
    fn call<T: Message>(self) -> Result<Box<dyn Feed>> {
        Ok(Box::new(Feeder::<T> {
            tx: self
                .bus
                .sender(self.topic, self.qos)
                .map_err(BusError::from)?,
            samples: self.samples,
            faulted: self.faulted,
        }))
    }
}

struct MakeCollect<'a> {
    bus: &'a Bus,
    topic: &'a str,
    qos: Qos,
    recorded: Vec<Vec<u8>>,
}

impl MakeCollect<'_> {
    fn call<T: Message>(self) -> Result<Box<dyn Collect>> {
        let recorded: BTreeMap<u64, T> = self
            .recorded
            .iter()
            .filter_map(|d| from_cdr::<T>(d))
            .map(|s| (s.header().seq, s))
            .collect();
        Ok(Box::new(Collector::<T> {
            // Deep enough for every sample of one release.
            rx: self
                .bus
                .recording_receiver(self.topic, self.qos)
                .map_err(BusError::from)?,
            out: OutputCompare {
                topic: self.topic.to_string(),
                recorded: recorded.len() as u64,
                ..Default::default()
            },
            recorded,
            pairs: vec![],
        }))
    }
}

/// The run's samples per topic, by (instance, seq).
fn recorded_samples(run: &Path) -> Result<HashMap<String, Recorded>> {
    let path = run.join(run_dir::MCAP);
    let data = std::fs::read(&path).with_context(|| {
        format!(
            "cannot read {} (replay needs the run's recording: run it with run.mcap on)",
            path.display()
        )
    })?;
    let damaged = |e: mcap::McapError| {
        anyhow::anyhow!(
            "{}: a damaged recording ({e}); replay needs the whole file the recorder wrote",
            path.display()
        )
    };
    let mut out: HashMap<String, Recorded> = HashMap::new();
    for m in mcap::MessageStream::new(&data).map_err(damaged)? {
        let m = m.map_err(damaged)?;
        if m.channel.message_encoding != "cdr" || m.data.len() < 4 + 48 {
            continue;
        }
        let seq = u64::from_le_bytes(m.data[4..12].try_into()?);
        let instance = u32::from_le_bytes(m.data[48..52].try_into()?);
        out.entry(m.channel.topic.clone())
            .or_default()
            .insert((instance, seq), m.data.into_owned());
    }
    Ok(out)
}

/// The sequence numbers of `topic` that publish-side faults took (ledger.csv).
fn publish_faulted(run: &Path, topic: &str) -> std::collections::HashSet<u64> {
    let Ok(text) = std::fs::read_to_string(run.join(run_dir::LEDGER)) else {
        return Default::default();
    };
    // t_s,fault,kind,topic,side,port_of,seq
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (c.len() >= 7 && c[3] == topic && c[4] == "publish")
                .then(|| c[6].parse().ok())
                .flatten()
        })
        .collect()
}

/// The read traces of loop `name` in `run`: (pid, path), oldest process first.
fn traces(run: &Path, name: &str) -> Result<Vec<(u32, PathBuf)>> {
    let mut v: Vec<(u32, PathBuf)> = std::fs::read_dir(run)?
        .flatten()
        .filter_map(|e| {
            let f = e.file_name().to_string_lossy().into_owned();
            let pid = f
                .strip_prefix(&format!("{name}."))?
                .strip_suffix(".reads")?;
            Some((pid.parse().ok()?, e.path()))
        })
        .collect();
    v.sort_by_key(|(_, p)| p.metadata().and_then(|m| m.modified()).ok());
    Ok(v)
}

/// A `--config` loop set, validated: (the set, its name).
fn load_config(p: &Path) -> Result<(Resolved, String)> {
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    let n = p.display().to_string();
    let set = config::parse(&text, Some(&n))?;
    Ok((
        config::validate(
            set,
            &flightloop_runtime::registry::infos(),
            rt::cpu_count(),
            Some(&n),
        )?,
        n,
    ))
}

/// The read trace of process `pid` of loop `name` (default: its first process).
fn pick_trace(run: &Path, name: &str, pid: Option<u32>) -> Result<(u32, PathBuf)> {
    let all = traces(run, name)?;
    if all.is_empty() {
        bail!(
            "{}: no read trace of loop {name:?} ({name}.<pid>.reads): the run was made without run.mcap, or before flightloop traced reads",
            run.display()
        );
    }
    match pid {
        None => Ok(all[0].clone()),
        Some(p) => all.iter().find(|(q, _)| *q == p).cloned().with_context(|| {
            format!(
                "--pid {p}: loop {name:?} ran as {}",
                all.iter()
                    .map(|(q, _)| q.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }),
    }
}

/// Opens the replay's feeders and collectors on its bus, typed by the loop set's topics.
struct Ports<'a> {
    bus: &'a Bus,
    resolved: &'a Resolved,
    cfg_name: &'a str,
}

impl Ports<'_> {
    fn topic(&self, t: &str) -> Result<(Qos, &'static str)> {
        let rt = self
            .resolved
            .topics
            .get(t)
            .with_context(|| format!("no topic {t:?} in {}", self.cfg_name))?;
        let m = rt.msg.with_context(|| format!("{t}: no sample type"))?;
        Ok((rt.qos, m.name))
    }

    /// A feeder per input topic, with its recorded samples.
    fn feeds(
        &self,
        run: &Path,
        inputs: &[String],
        samples: &mut HashMap<String, Recorded>,
    ) -> Result<Vec<Box<dyn Feed>>> {
        let mut feeds = vec![];
        for t in inputs {
            let (qos, msg) = self.topic(t)?;
            let make = MakeFeed {
                bus: self.bus,
                topic: t,
                qos,
                samples: samples.remove(t).unwrap_or_default(),
                faulted: publish_faulted(run, t),
            };
            let e = flightloop_runtime::registry::entry::<Entry>(msg)
                .context("an input type this executable lacks")?;
            feeds.push((e.feed)(make)?);
        }
        Ok(feeds)
    }

    /// A collector per output topic, with what process `pid` of loop `name` published.
    fn collects(
        &self,
        outputs: &[String],
        samples: &HashMap<String, Recorded>,
        name: &str,
        pid: u32,
    ) -> Result<Vec<Box<dyn Collect>>> {
        let me = flightloop_runtime::msg::source_id(name);
        let mut collects = vec![];
        for t in outputs {
            let (qos, msg) = self.topic(t)?;
            // The header's source, after the encapsulation: bytes 32..36 of the header.
            let mine: Vec<Vec<u8>> = samples
                .get(t)
                .map(|s| {
                    s.iter()
                        .filter(|((inst, _), d)| {
                            *inst == pid
                                && u32::from_le_bytes(d[4 + 32..4 + 36].try_into().unwrap()) == me
                        })
                        .map(|(_, d)| d.clone())
                        .collect()
                })
                .unwrap_or_default();
            let make = MakeCollect {
                bus: self.bus,
                topic: t,
                qos,
                recorded: mine,
            };
            let e = flightloop_runtime::registry::entry::<Entry>(msg)
                .context("an output type this executable lacks")?;
            collects.push((e.collect)(make)?);
        }
        Ok(collects)
    }
}

/// A --config whose loop reads other topics has inputs the run never recorded for it:
/// nothing to replay on (refused, naming both sets).
fn same_inputs(recorded: &Resolved, asked: &Resolved, name: &str, cfg_name: &str) -> Result<()> {
    let reads = |r: &Resolved| -> Vec<String> {
        let mut t: Vec<String> = r
            .topics
            .values()
            .filter(|t| t.subscribers.iter().any(|(l, _)| l == name))
            .map(|t| t.name.clone())
            .collect();
        t.sort();
        t
    };
    let (ran, now) = (reads(recorded), reads(asked));
    if ran != now {
        bail!(
            "--config: loop {name:?} reads {} in {cfg_name} but read {} in the run: replay needs the run's inputs (change its parameters, not its ports)",
            now.join(", "),
            ran.join(", ")
        );
    }
    Ok(())
}

/// Replays loop `name` of `run` (its process `pid`, default the first), with the run's
/// config or `config`.
pub fn replay(
    run: &Path,
    name: &str,
    config: Option<&Path>,
    pid: Option<u32>,
) -> Result<ReplayReport> {
    let recorded_cfg = flightloop_runtime::registry::run_config(run)?;
    let (resolved, cfg_name) = replayed_config(run, &recorded_cfg, config)?;
    let lp = resolved.loop_named(name).with_context(|| {
        format!(
            "no loop {name:?} in {cfg_name}; its loops: {}",
            resolved.set.loop_names()
        )
    })?;
    let (pid, trace_path) = pick_trace(run, name, pid)?;
    let rows = trace::read(&trace_path)
        .with_context(|| format!("cannot read {}", trace_path.display()))?;
    let (kind, build) = flightloop_runtime::registry::find(&lp.kind)
        .with_context(|| format!("this executable has no kind {:?}", lp.kind))?;
    let base_ns = run_dir::time_base_ns(run, recorded_cfg.set.run.lockstep);
    let mut samples = recorded_samples(run)?;
    let bus = Bus::new(
        &format!("replay-{}", std::process::id()),
        &format!("replay-{name}"),
    )?;
    same_inputs(&recorded_cfg, &resolved, name, &cfg_name)?;
    let mut law = Replayer::new(&bus, &resolved, lp, &kind, build, base_ns)?;
    if rows
        .first()
        .is_some_and(|r| r.inputs.len() != law.inputs().len())
    {
        bail!(
            "loop {name:?} reads {} inputs in {cfg_name} but read {} in the run: replay it with the run's ports",
            law.inputs().len(),
            rows[0].inputs.len()
        );
    }
    let ports = Ports {
        bus: &bus,
        resolved: &resolved,
        cfg_name: &cfg_name,
    };
    let mut feeds = ports.feeds(run, law.inputs(), &mut samples)?;
    let mut collects = ports.collects(law.outputs(), &samples, name, pid)?;
    let retuned = config.map(|_| &resolved);
    let (changes, changes_overridden) =
        recorded_changes(run, name, pid, (&recorded_cfg, retuned), &samples)?;
    let changes_applied = changes.iter().map(|c| c.text.clone()).collect();
    let mut steps = Steps {
        law: &mut law,
        feeds: &mut feeds,
        collects: &mut collects,
        changes: &changes,
    };
    let missing = steps.all(&rows, base_ns)?;
    let outputs: Vec<OutputCompare> = collects.iter().map(|c| c.verdict()).collect();
    let plot = plot_file(run, name, &outputs, &collects);
    let reproduced = missing == 0
        && outputs.iter().all(|o| {
            o.first_divergence.is_none() && o.recorded == o.replayed && o.compared == o.recorded
        });
    Ok(ReplayReport {
        run: run.display().to_string(),
        loop_name: name.to_string(),
        pid,
        config: cfg_name,
        releases: rows.len() as u64,
        inputs_missing: missing,
        outputs,
        reproduced,
        plot,
        changes_applied,
        changes_overridden,
    })
}

/// The loop set replayed: the run's own, or `--config`'s; with its name for messages.
fn replayed_config(
    run: &Path,
    recorded: &Resolved,
    config: Option<&Path>,
) -> Result<(Resolved, String)> {
    match config {
        None => Ok((
            recorded.clone(),
            run.join(run_dir::CONFIG).display().to_string(),
        )),
        Some(p) => load_config(p),
    }
}

/// `replay.<loop>.png` in the run, when it could be drawn (else why not, on stderr).
fn plot_file(
    run: &Path,
    name: &str,
    outputs: &[OutputCompare],
    collects: &[Box<dyn Collect>],
) -> Option<String> {
    let plot = run.join(format!("replay.{name}.png"));
    match plot_outputs(&plot, outputs, collects) {
        Ok(()) => Some(plot.display().to_string()),
        Err(e) => {
            eprintln!("flightloop replay: no plot: {e}");
            None
        }
    }
}

/// What the replay steps: the law, its inputs' feeds, its outputs' collectors and the
/// recorded parameter changes (in release order).
struct Steps<'a> {
    law: &'a mut Replayer,
    feeds: &'a mut [Box<dyn Feed>],
    collects: &'a mut [Box<dyn Collect>],
    changes: &'a [Change],
}

impl Steps<'_> {
    /// Steps every traced release: its inputs fed, the changes due applied, the law stepped
    /// at the traced read time, its outputs collected. Returns the input samples run.mcap
    /// lacked.
    fn all(&mut self, rows: &[trace::Row], base_ns: u64) -> Result<u64> {
        let changes = self.changes;
        let mut fed: Vec<(u32, u64)> = vec![(0, 0); self.feeds.len()];
        let mut missing = 0;
        let mut next_change = 0;
        for r in rows {
            for (k, inp) in r.inputs.iter().enumerate() {
                if inp.seq == 0 {
                    continue;
                }
                let after = match fed[k] {
                    (i, s) if i == inp.instance => s,
                    _ => 0,
                };
                if inp.seq > after {
                    missing += self.feeds[k].feed(inp.instance, after, inp.seq)?;
                }
                fed[k] = (inp.instance, inp.seq);
            }
            // The tuner applied them at the start of the release, before the law stepped.
            while let Some(c) = changes.get(next_change).filter(|c| c.release <= r.index) {
                match &c.mission {
                    Some(w) => self.law.set_mission(w),
                    None => self.law.set_param(&c.name, c.value).map(drop),
                }
                .map_err(|e| anyhow::anyhow!("{}: refused in the replay: {e}", c.text))?;
                next_change += 1;
            }
            let now = r
                .inputs
                .iter()
                .map(|i| i.read_ns)
                .max()
                .filter(|&t| t >= r.wake_ns)
                .unwrap_or(r.wake_ns);
            self.law.step(r.index, r.wake_ns, now)?;
            for c in self.collects.iter_mut() {
                c.collect(base_ns)?;
            }
        }
        Ok(missing)
    }
}

/// One panel per output topic: its most different field, recorded and replayed.
fn plot_outputs(
    path: &Path,
    outputs: &[OutputCompare],
    collects: &[Box<dyn Collect>],
) -> Result<()> {
    use flightloop_plot::{panel, png, register_font, FLOWN, SP};
    register_font().map_err(anyhow::Error::msg)?;
    let root = png(path, 1000, 320 * outputs.len().max(1) as u32);
    let areas = root.split_evenly((outputs.len().max(1), 1));
    for ((o, c), area) in outputs.iter().zip(collects).zip(areas.iter()) {
        let (field, rec, rep) = c.series();
        let title = format!("{}.{field}: recorded and replayed", o.topic);
        panel(
            area,
            &title,
            "t [s]",
            &field,
            &[("recorded", rec, FLOWN), ("replayed", rep, SP)],
            false,
        )
        .map_err(anyhow::Error::msg)?;
    }
    root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// `flightloop replay`: the replay, its report beside the run (`replay.<loop>.json`) and
/// printed; exit status 1 when an unchanged loop is not reproduced.
pub fn main(
    run: &Path,
    name: &str,
    config: Option<&Path>,
    pid: Option<u32>,
    json: bool,
) -> Result<()> {
    let r = replay(run, name, config, pid)?;
    std::fs::write(
        run.join(format!("replay.{name}.json")),
        serde_json::to_string_pretty(&r)?,
    )?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", render(&r));
    }
    if !r.reproduced && config.is_none() {
        std::process::exit(1);
    }
    Ok(())
}

/// The report as text.
pub fn render(r: &ReplayReport) -> String {
    let mut s = format!(
        "replay of loop {:?} (pid {}) of {} with {}: {} releases{}\n",
        r.loop_name,
        r.pid,
        r.run,
        r.config,
        r.releases,
        match r.inputs_missing {
            0 => String::new(),
            n => format!(", {n} input samples missing from run.mcap (not exact)"),
        }
    );
    for o in &r.outputs {
        s.push_str(&format!(
            "  {}: recorded {}, replayed {}, compared {}, identical {}\n",
            o.topic, o.recorded, o.replayed, o.compared, o.identical
        ));
        for (f, d) in &o.max_diff {
            s.push_str(&format!("    max |difference| {f}: {d:e}\n"));
        }
        if let Some(d) = &o.first_divergence {
            s.push_str(&format!(
                "    first divergence: seq {} at {:.3} s, {}: recorded {} replayed {}\n",
                d.seq, d.t_s, d.field, d.recorded, d.replayed
            ));
        }
    }
    for c in &r.changes_applied {
        s.push_str(&format!("  applied as in the run: {c}\n"));
    }
    for c in &r.changes_overridden {
        s.push_str(&format!("  not applied: {c}\n"));
    }
    s.push_str(if r.reproduced {
        "reproduced: every output bit for bit\n"
    } else {
        "NOT reproduced\n"
    });
    if let Some(p) = &r.plot {
        s.push_str(&format!("plot: {p}\n"));
    }
    s
}
