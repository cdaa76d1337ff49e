//! `flightloop echo`, `hz` and `top`: a run in progress watched from the outside, as one more
//! subscriber of its topics. They open the run's own topics with the run's own settings and
//! sample types, take no publisher, and read what a loop publishes anyway: a loop does not
//! wait for them (every topic drops its oldest sample for a slow reader, none blocks), so
//! they cannot slow it. What they do not receive in time (a latest-value topic keeps one
//! sample) they count as missed, never as the loop's loss.
//!
//! flightloop-watch: these commands, and [`probe`], the check that a run's command topics
//! refuse a stray publisher. Each reaches a sample type through its entry in the runtime's
//! registry of sample types ([`Entry`], [`probe::Entry`]), which the binary adds to every type
//! it registers.

pub mod probe;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use flightloop_runtime::bus::{Bus, BusError, Qos, Receiver};
use flightloop_runtime::config::{Resolved, ResolvedTopic};
use flightloop_runtime::msg::{Header, LoopStatsSnapshot, Message};
use flightloop_runtime::{node, run_dir, supervisor};

/// The run to watch: `run` as given, else the newest run in progress under `runs`.
pub fn run_dir(run: Option<&Path>, runs: &Path) -> Result<PathBuf> {
    if let Some(r) = run {
        if !r.join(run_dir::CONFIG).exists() {
            bail!("{}: not a run directory (no config.toml)", r.display());
        }
        return Ok(r.to_path_buf());
    }
    let mut dirs: Vec<(std::time::SystemTime, PathBuf)> = std::fs::read_dir(runs)
        .with_context(|| format!("no runs directory {}", runs.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join(run_dir::CONFIG).exists() && !p.join(run_dir::REPORT_JSON).exists())
        .filter_map(|p| Some((p.metadata().ok()?.modified().ok()?, p)))
        .collect();
    dirs.sort();
    match dirs.pop() {
        Some((_, p)) => Ok(p),
        None => bail!(
            "no run in progress under {} (start one with `flightloop run`, or give --run DIR)",
            runs.display()
        ),
    }
}

fn ended(run: &Path) -> bool {
    run.join(run_dir::REPORT_JSON).exists()
}

/// Topic `name` of the run, or an error listing its topics.
fn topic<'a>(r: &'a Resolved, name: &str) -> Result<&'a ResolvedTopic> {
    r.topics.get(name).with_context(|| {
        format!(
            "the run has no topic {name:?}; its topics: {}",
            r.topics.keys().cloned().collect::<Vec<_>>().join(", ")
        )
    })
}

/// One received sample, decoded: the header and the float fields by name.
#[derive(Debug, Clone, Serialize)]
pub struct Decoded {
    pub seq: u64,
    pub stamp_ns: u64,
    pub origin_ns: u64,
    pub tick: u64,
    pub source: u32,
    pub flags: u32,
    pub instance: u32,
    pub fields: Vec<(String, Vec<f64>)>,
}

fn decode<T: Message>(s: &T) -> Decoded {
    let h: &Header = s.header();
    let mut at = 0;
    let floats = s.floats();
    let fields = T::FIELDS
        .iter()
        .map(|(name, n)| {
            let v = floats[at..at + n].to_vec();
            at += n;
            (name.to_string(), v)
        })
        .collect();
    Decoded {
        seq: h.seq,
        stamp_ns: h.stamp_ns,
        origin_ns: h.origin_ns,
        tick: h.tick,
        source: h.source,
        flags: h.flags,
        instance: h.instance,
        fields,
    }
}

/// Receives the samples of one topic, decoded, until `keep_on` says stop (or the run ends).
struct Watch<'a> {
    bus: &'a Bus,
    topic: &'a ResolvedTopic,
    run: &'a Path,
    until: Instant,
    on_sample: &'a mut dyn FnMut(Decoded) -> bool,
}

/// What echo and hz do with a sample type: its entry in the registry
/// (`flightloop_runtime::registry::TopicType`), made where the type is registered.
pub struct Entry {
    watch: fn(Watch<'_>) -> Result<()>,
}

impl Entry {
    pub fn of<T: Message>() -> Self {
        Self {
            watch: |v| v.call::<T>(),
        }
    }
}

impl Watch<'_> {
    fn call<T: Message>(self) -> Result<()> {
        let rx: Receiver<T> = self
            .bus
            .receiver(&self.topic.name, self.topic.qos)
            .map_err(BusError::from)
            .with_context(|| format!("cannot subscribe to {}", self.topic.name))?;
        while Instant::now() < self.until {
            match rx.receive() {
                Ok(Some(s)) => {
                    if !(self.on_sample)(decode(&s)) {
                        return Ok(());
                    }
                }
                // Nothing new: has the run ended (a file to look for, not at every sample)?
                Ok(None) if ended(self.run) => return Ok(()),
                Ok(None) => std::thread::sleep(Duration::from_micros(200)),
                Err(e) => bail!("{}: {e}", self.topic.name),
            }
        }
        Ok(())
    }
}

fn watch(
    run: &Path,
    topic_name: &str,
    seconds: f64,
    mut on_sample: impl FnMut(Decoded) -> bool,
) -> Result<()> {
    let r = flightloop_runtime::registry::run_config(run)?;
    let t = topic(&r, topic_name)?;
    let Some(m) = t.msg else {
        bail!("{topic_name}: its loops do not declare the sample type");
    };
    let bus = Bus::new(
        &supervisor::run_id_of(run),
        &format!("watch-{}", std::process::id()),
    )?;
    let w = Watch {
        bus: &bus,
        topic: t,
        run,
        until: Instant::now() + Duration::from_secs_f64(seconds),
        on_sample: &mut on_sample,
    };
    match flightloop_runtime::registry::entry::<Entry>(m.name) {
        Some(e) => (e.watch)(w),
        None => bail!(
            "{topic_name}: this executable cannot decode {} samples (a type not registered: \
             `.with_topic::<{}>()` in the registry of the binary that ran it)",
            m.name,
            m.name
        ),
    }
}

/// The header fields `echo --field header.<name>` prints.
const HEADER_FIELDS: [&str; 7] = [
    "seq",
    "stamp_ns",
    "origin_ns",
    "tick",
    "source",
    "flags",
    "instance",
];

/// What `echo --field` selects: a float field, one element of it, or a header field.
#[derive(Debug, Clone, PartialEq)]
enum Select {
    Field(String),
    Element(String, usize),
    Header(&'static str),
}

impl Select {
    /// `text` (`position_ned`, `position_ned[2]`, `header.seq`) against the float fields
    /// `fields` (name, length) of `type_name`.
    fn parse(text: &str, type_name: &str, fields: &[(&str, usize)]) -> Result<Self> {
        let listing = || {
            let mut all: Vec<String> = fields.iter().map(|(n, _)| n.to_string()).collect();
            all.extend(HEADER_FIELDS.iter().map(|h| format!("header.{h}")));
            all.join(", ")
        };
        if let Some(h) = text.strip_prefix("header.") {
            return match HEADER_FIELDS.iter().find(|x| **x == h) {
                Some(x) => Ok(Select::Header(x)),
                None => bail!(
                    "--field {text:?}: the header has no field {h:?}; {type_name}'s fields: {}",
                    listing()
                ),
            };
        }
        let (name, index) = match text.strip_suffix(']').and_then(|t| t.split_once('[')) {
            Some((n, i)) => {
                let i: usize = i
                    .parse()
                    .map_err(|_| anyhow::anyhow!("--field {text:?}: an element is NAME[i]"))?;
                (n, Some(i))
            }
            None => (text, None),
        };
        let Some(&(_, len)) = fields.iter().find(|(n, _)| *n == name) else {
            bail!(
                "--field {text:?}: {type_name} has no field {name:?}; its fields: {}",
                listing()
            );
        };
        match index {
            None => Ok(Select::Field(name.to_string())),
            Some(i) if i < len => Ok(Select::Element(name.to_string(), i)),
            Some(_) => bail!(
                "--field {text:?}: {name} has {len} elements: give {name}[0] .. {name}[{}]",
                len.saturating_sub(1)
            ),
        }
    }

    /// `d` with only what is selected.
    fn apply(&self, mut d: Decoded) -> Decoded {
        match self {
            Select::Field(n) => d.fields.retain(|(k, _)| k == n),
            Select::Element(n, i) => {
                d.fields.retain(|(k, _)| k == n);
                for (k, v) in d.fields.iter_mut() {
                    *k = format!("{k}[{i}]");
                    *v = vec![v[*i]];
                }
            }
            Select::Header(_) => d.fields.clear(),
        }
        d
    }
}

/// `flightloop echo`: the samples of `topic` as they come, `count` of them (or for
/// `seconds`), every field or the one named `field` (`name`, `name[i]`, `header.seq`).
pub fn echo(
    run: &Path,
    topic: &str,
    field: Option<&str>,
    count: usize,
    seconds: f64,
    json: bool,
) -> Result<usize> {
    let select = match field {
        None => None,
        Some(f) => {
            let r = flightloop_runtime::registry::run_config(run)?;
            let Some(m) = self::topic(&r, topic)?.msg else {
                bail!("{topic}: its loops do not declare the sample type");
            };
            Some(Select::parse(f, m.name, m.fields)?)
        }
    };
    let mut n = 0;
    watch(run, topic, seconds, |d| {
        let d = match &select {
            Some(s) => s.apply(d),
            None => d,
        };
        match (&select, json) {
            (Some(Select::Header(h)), true) => {
                let v = serde_json::to_value(&d).unwrap_or_default();
                println!("{}", serde_json::json!({ *h: v[*h] }));
            }
            (Some(Select::Header(h)), false) => {
                let v = serde_json::to_value(&d).unwrap_or_default();
                println!("header.{h}={}", v[*h]);
            }
            (_, true) => println!("{}", serde_json::to_string(&d).unwrap_or_default()),
            (_, false) => print_sample(&d),
        }
        n += 1;
        n < count
    })?;
    Ok(n)
}

/// One sample as a line: the header, then each field.
fn print_sample(d: &Decoded) {
    let fields: Vec<String> = d
        .fields
        .iter()
        .map(|(k, v)| match v.as_slice() {
            [x] => format!("{k}={x}"),
            _ => format!("{k}={v:?}"),
        })
        .collect();
    println!(
        "seq={} stamp_ns={} origin_ns={} tick={} source={:#010x} flags={:#x} instance={} {}",
        d.seq,
        d.stamp_ns,
        d.origin_ns,
        d.tick,
        d.source,
        d.flags,
        d.instance,
        fields.join(" ")
    );
}

/// What `flightloop hz` measured of a topic, from the publishers' stamps.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Rate {
    pub topic: String,
    /// Samples received.
    pub received: u64,
    /// Samples published over the window (by sequence numbers), per publisher instance.
    pub published: u64,
    /// Published but not received by `hz` (a latest-value topic keeps one sample; or lost).
    pub missed: u64,
    /// Samples per second of the publisher's clock (simulated time in lockstep).
    pub rate_hz: f64,
    /// Mean and standard deviation of the interval between consecutive samples [us].
    pub interval_mean_us: f64,
    pub interval_std_us: f64,
    /// Largest deviation of one interval from the mean [us].
    pub jitter_max_us: f64,
}

/// Rate, gaps and jitter of a stream of (instance, seq, stamp_ns).
pub fn rate_of(topic: &str, samples: &[(u32, u64, u64)]) -> Rate {
    let mut r = Rate {
        topic: topic.into(),
        received: samples.len() as u64,
        ..Default::default()
    };
    let mut spans = (0u64, 0u64); // (sequence numbers covered, stamp ns covered)
    let mut intervals: Vec<f64> = vec![];
    for w in samples.windows(2) {
        let ((ia, sa, ta), (ib, sb, tb)) = (w[0], w[1]);
        if ia != ib || sb <= sa || tb < ta {
            continue; // a restarted publisher, or another publisher's sample
        }
        spans.0 += sb - sa;
        spans.1 += tb - ta;
        r.missed += sb - sa - 1;
        if sb == sa + 1 {
            intervals.push((tb - ta) as f64 * 1e-3);
        }
    }
    r.published = r.received + r.missed;
    if spans.1 > 0 {
        r.rate_hz = spans.0 as f64 / (spans.1 as f64 * 1e-9);
    }
    if !intervals.is_empty() {
        let n = intervals.len() as f64;
        let mean = intervals.iter().sum::<f64>() / n;
        let var = intervals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        r.interval_mean_us = mean;
        r.interval_std_us = var.sqrt();
        r.jitter_max_us = intervals
            .iter()
            .map(|x| (x - mean).abs())
            .fold(0.0, f64::max);
    }
    r
}

/// `flightloop hz`: rate, gaps and jitter of `topic` over `seconds` (or `count` samples).
pub fn hz(run: &Path, topic: &str, seconds: f64, count: usize) -> Result<Rate> {
    let mut got: Vec<(u32, u64, u64)> = vec![];
    watch(run, topic, seconds, |d| {
        got.push((d.instance, d.seq, d.stamp_ns));
        got.len() < count
    })?;
    Ok(rate_of(topic, &got))
}

/// One loop's row of `flightloop top`, from its newest stats snapshot.
#[derive(Debug, Clone, Serialize)]
pub struct TopRow {
    pub name: String,
    pub rate_hz: f64,
    /// Releases per second over the last refresh, by the watcher's clock (NaN on the first).
    pub achieved_hz: f64,
    pub releases: u64,
    pub skipped: u64,
    pub deadline_misses: u64,
    /// Since the process started [us]: p50, p99, max.
    pub wakeup_lateness_us: [f64; 3],
    pub response_us: [f64; 3],
    /// The same over the newest full second of the loop's interval log (a simulated second
    /// in lockstep); None before its first second.
    pub wakeup_lateness_last_s_us: Option<[f64; 3]>,
    pub response_last_s_us: Option<[f64; 3]>,
    /// Input detections (gaps, duplicates, reordered, stale, corrupted, non-finite,
    /// repeated values, out of range), summed over the inputs: the report's, so far.
    pub input_detections: u64,
    pub faults_injected: u64,
    /// The process's instance (pid): a change is a restart.
    pub instance: u32,
    pub restarts: u32,
}

/// The newest full interval (one second) of a loop's interval log, read as the log grows.
struct HlogTail {
    path: PathBuf,
    offset: u64,
    /// Tag -> p50, p99, max of its newest interval [us].
    last: std::collections::BTreeMap<String, [f64; 3]>,
}

impl HlogTail {
    fn new(path: PathBuf) -> HlogTail {
        HlogTail {
            path,
            offset: 0,
            last: Default::default(),
        }
    }

    /// Reads the whole lines written since the last call (every interval line stands alone).
    fn update(&mut self) {
        use std::io::{Read, Seek, SeekFrom};
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return;
        };
        let mut buf = vec![];
        if f.seek(SeekFrom::Start(self.offset)).is_err() || f.read_to_end(&mut buf).is_err() {
            return;
        }
        let end = buf.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        self.offset += end as u64;
        let last = &mut self.last;
        let _ = flightloop_runtime::stats::for_each_interval_in(
            &buf[..end],
            &self.path,
            |t| t == "wakeup_lateness" || t == "response",
            |tag, _, _, h| {
                if !h.is_empty() {
                    let us = |v: u64| v as f64 * 1e-3;
                    last.insert(
                        tag.to_string(),
                        [
                            us(h.value_at_quantile(0.5)),
                            us(h.value_at_quantile(0.99)),
                            us(h.max()),
                        ],
                    );
                }
                Ok(())
            },
        );
    }
}

/// How long `top` waits for every loop's first snapshot.
const FIRST_WAIT: Duration = Duration::from_secs(5);

/// One loop as `top` follows it: its snapshots and its interval log.
struct Followed {
    name: String,
    rate_hz: f64,
    sub: Receiver<LoopStatsSnapshot>,
    /// The newest snapshot and when it came, and those of the refresh before.
    last: Option<(LoopStatsSnapshot, Instant)>,
    prev: Option<(LoopStatsSnapshot, Instant)>,
    restarts: u32,
    tail: Option<HlogTail>,
}

impl Followed {
    /// Takes every snapshot that came since the last call.
    fn receive(&mut self) {
        while let Ok(Some(x)) = self.sub.receive() {
            if self
                .last
                .is_some_and(|(l, _)| l.header.instance != x.header.instance)
            {
                self.restarts += 1;
            }
            self.last = Some((x, Instant::now()));
        }
    }

    /// Reads what the current process's interval log gained.
    fn read_log(&mut self, run: &Path) {
        let Some((s, _)) = self.last else { return };
        let path = run.join(run_dir::hlog_file(&self.name, s.header.instance));
        if self.tail.as_ref().is_none_or(|t| t.path != path) {
            self.tail = Some(HlogTail::new(path));
        }
        if let Some(t) = self.tail.as_mut() {
            t.update();
        }
    }

    /// This refresh's row (None before the first snapshot); the next refresh's achieved rate
    /// counts from here.
    fn row(&mut self) -> Option<TopRow> {
        let (s, at) = self.last?;
        let tail = |tag: &str| self.tail.as_ref().and_then(|t| t.last.get(tag).copied());
        // Releases per second of the watcher's clock (per wall second in lockstep, as the
        // report's "achieved").
        let achieved = match self.prev {
            Some((p, pat)) if at > pat && p.header.instance == s.header.instance => {
                s.releases.saturating_sub(p.releases) as f64 / (at - pat).as_secs_f64()
            }
            _ => f64::NAN,
        };
        let us = |v: [u64; 3]| v.map(|x| x as f64 * 1e-3);
        let row = TopRow {
            name: self.name.clone(),
            rate_hz: self.rate_hz,
            achieved_hz: achieved,
            releases: s.releases,
            skipped: s.skipped,
            deadline_misses: s.deadline_misses,
            wakeup_lateness_us: us(s.wakeup_lateness_ns),
            response_us: us(s.response_ns),
            wakeup_lateness_last_s_us: tail("wakeup_lateness"),
            response_last_s_us: tail("response"),
            input_detections: s.input_faults.iter().sum(),
            faults_injected: s.faults_injected,
            instance: s.header.instance,
            restarts: self.restarts,
        };
        self.prev = self.last;
        Some(row)
    }
}

/// `flightloop top`: a table of every loop of the run, refreshed every `period` until the
/// run ends (or once).
pub fn top(run: &Path, period: Duration, once: bool, json: bool) -> Result<Vec<TopRow>> {
    let r = flightloop_runtime::registry::run_config(run)?;
    let bus = Bus::new(
        &supervisor::run_id_of(run),
        &format!("top-{}", std::process::id()),
    )?;
    let mut loops = vec![];
    for lp in &r.set.loops {
        loops.push(Followed {
            name: lp.name.clone(),
            rate_hz: lp.rate_hz as f64,
            sub: bus
                .receiver(&node::stats_topic(&lp.name), Qos::latest())
                .map_err(BusError::from)?,
            last: None,
            prev: None,
            restarts: 0,
            tail: None,
        });
    }
    loop {
        let t0 = Instant::now();
        // Snapshots come every 100 ms: a refresh reads whatever is newest. The first waits
        // (up to FIRST_WAIT) until every loop has sent one: a loop just started, or a
        // subscriber just connected, is not a loop with nothing to show.
        while t0.elapsed() < period
            || (loops.iter().any(|l| l.last.is_none()) && t0.elapsed() < FIRST_WAIT && !ended(run))
        {
            loops.iter_mut().for_each(Followed::receive);
            std::thread::sleep(Duration::from_millis(10));
        }
        for l in loops.iter_mut() {
            l.read_log(run);
        }
        let rows: Vec<TopRow> = loops.iter_mut().filter_map(Followed::row).collect();
        if json {
            println!("{}", serde_json::to_string(&rows)?);
        } else {
            // Clear the screen and home the cursor, then the table.
            print!("\x1b[2J\x1b[H");
            println!("{}", top_table(run, &rows, r.set.run.lockstep));
        }
        if once || ended(run) {
            return Ok(rows);
        }
    }
}

fn top_table(run: &Path, rows: &[TopRow], lockstep: bool) -> String {
    use std::fmt::Write as _;
    let mut s = format!(
        "flightloop top: {} (lateness and response of the newest second of each loop's log; * since the process started, before its first second{})\n\n",
        run.display(),
        match lockstep {
            true => "; lockstep: deadlines are not evaluated, achieved is per wall second",
            false => "",
        }
    );
    let _ = writeln!(
        s,
        "{:<12} {:>8} {:>9} {:>9} {:>6} {:>6} {:>22} {:>22} {:>7} {:>7} {:>4}",
        "loop",
        "rate",
        "achieved",
        "releases",
        "skip",
        "miss",
        "lateness p50/p99/max",
        "response p50/p99/max",
        "detect",
        "faults",
        "rst"
    );
    for r in rows {
        let p = |last: Option<[f64; 3]>, all: [f64; 3]| match last {
            Some(v) => format!("{:.0}/{:.0}/{:.0} us", v[0], v[1], v[2]),
            None => format!("{:.0}/{:.0}/{:.0} us*", all[0], all[1], all[2]),
        };
        let _ = writeln!(
            s,
            "{:<12} {:>8.0} {:>9} {:>9} {:>6} {:>6} {:>22} {:>22} {:>7} {:>7} {:>4}",
            r.name,
            r.rate_hz,
            match r.achieved_hz.is_finite() {
                true => format!("{:.1}", r.achieved_hz),
                false => "-".into(),
            },
            r.releases,
            r.skipped,
            match lockstep {
                true => "-".to_string(),
                false => r.deadline_misses.to_string(),
            },
            p(r.wakeup_lateness_last_s_us, r.wakeup_lateness_us),
            p(r.response_last_s_us, r.response_us),
            r.input_detections,
            r.faults_injected,
            r.restarts
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_field_an_element_or_a_header_field_is_selected_and_anything_else_named() {
        let fields = [("position_ned", 3), ("speed", 1)];
        let sel = |t: &str| Select::parse(t, "VehicleState", &fields);
        assert_eq!(sel("speed").unwrap(), Select::Field("speed".into()));
        assert_eq!(
            sel("position_ned[2]").unwrap(),
            Select::Element("position_ned".into(), 2)
        );
        assert_eq!(sel("header.seq").unwrap(), Select::Header("seq"));
        let e = sel("position_ned[3]").unwrap_err().to_string();
        assert!(e.contains("position_ned has 3 elements"), "{e}");
        let e = sel("header.nope").unwrap_err().to_string();
        assert!(
            e.contains("the header has no field \"nope\"") && e.contains("header.seq"),
            "{e}"
        );
        let e = sel("nope").unwrap_err().to_string();
        assert!(
            e.contains("VehicleState has no field \"nope\"; its fields: position_ned, speed"),
            "{e}"
        );
        let d = Decoded {
            seq: 7,
            stamp_ns: 0,
            origin_ns: 0,
            tick: 0,
            source: 0,
            flags: 0,
            instance: 0,
            fields: vec![
                ("position_ned".into(), vec![1.0, 2.0, -10.0]),
                ("speed".into(), vec![3.0]),
            ],
        };
        let one = sel("position_ned[2]").unwrap().apply(d);
        assert_eq!(
            one.fields,
            vec![("position_ned[2]".to_string(), vec![-10.0])]
        );
    }

    #[test]
    fn the_rate_comes_from_the_stamps_and_gaps_are_counted_as_missed() {
        // 1 kHz, samples 1..=10 but 4 and 7 not received; a restart (instance 2) after.
        let mut s: Vec<(u32, u64, u64)> = (1..=10u64)
            .filter(|q| *q != 4 && *q != 7)
            .map(|q| (1, q, q * 1_000_000))
            .collect();
        s.push((2, 1, 50_000_000));
        s.push((2, 2, 51_000_000));
        let r = rate_of("t", &s);
        assert_eq!(r.received, 10);
        assert_eq!(r.missed, 2);
        assert_eq!(r.published, 12);
        assert!((r.rate_hz - 1000.0).abs() < 1e-9, "{r:?}");
        assert!((r.interval_mean_us - 1000.0).abs() < 1e-9);
        assert!(r.interval_std_us.abs() < 1e-9 && r.jitter_max_us.abs() < 1e-9);
        // An uneven stream: intervals 900 and 1100 us.
        let r = rate_of("t", &[(1, 1, 0), (1, 2, 900_000), (1, 3, 2_000_000)]);
        assert!((r.interval_mean_us - 1000.0).abs() < 1e-9);
        assert!((r.interval_std_us - 100.0).abs() < 1e-9);
        assert!((r.jitter_max_us - 100.0).abs() < 1e-9);
    }
}
