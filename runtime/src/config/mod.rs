//! The TOML loop-set schema and its validation.
//!
//! A loop set names a run (`[run]`), optional topic settings (`[topic."name"]`) and the loops
//! (`[[loop]]`). Validation collects every problem, each naming the field and the fix, e.g.
//! `loop[2] "relay".rate_hz: 300 Hz does not divide the base rate 1000 Hz; use 500, 250, ...`.
//! Loop kinds are not known here: the binary's registry passes their port declarations in.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub mod tool;

use crate::bus::Qos;
use crate::clock::NS_PER_S;

/// A loop set, as written in TOML. Its own tables are `[run]`, `[topic.*]`, `[[loop]]`,
/// `[[fault]]` and `[[param]]`; every other key is a tool's table (`tools`), which the
/// tool registered for that key reads and checks, and which is refused when no tool of this
/// executable has that key (a misspelt table too: the message names the set's own tables
/// and the tools').
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LoopSet {
    pub run: RunConfig,
    /// Topic settings by topic name (optional; defaults are derived from the loops).
    #[serde(default)]
    pub topic: BTreeMap<String, TopicConfig>,
    #[serde(rename = "loop")]
    pub loops: Vec<LoopConfig>,
    /// Faults to inject (`[[fault]]`, see `fault`).
    #[serde(default, rename = "fault", skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<crate::fault::FaultConfig>,
    /// Changes of live parameters at given times (`[[param]]`).
    #[serde(default, rename = "param", skip_serializing_if = "Vec::is_empty")]
    pub params: Vec<ParamChangeConfig>,
    /// The tools' tables by key, as written (`[mavlink]`, `[zenoh]`, `[foxglove]`, a
    /// user's own): each tool reads and checks its own (see `tool`).
    #[serde(flatten)]
    pub tools: BTreeMap<String, toml::Value>,
}

impl LoopSet {
    /// The table of the tool `key`, as written, if the set has one.
    pub fn tool(&self, key: &str) -> Option<&toml::Value> {
        self.tools.get(key)
    }
}

/// `[[param]]`: set live parameter `name` of loop `loop` to `value` at `at_s` seconds of the
/// run (simulated seconds in lockstep: a reproducible gain step).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ParamChangeConfig {
    pub at_s: f64,
    #[serde(rename = "loop")]
    pub loop_name: String,
    pub name: String,
    pub value: f64,
}

/// Restart policy of a loop.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// A dead loop stays dead (the run is reported as failed).
    #[default]
    Never,
    /// Restart after an abnormal end (signal, non-zero exit).
    OnFailure,
    /// Restart after any end before the run's end.
    Always,
}

fn default_restart_limit() -> u32 {
    3
}

fn default_backoff_ms() -> u64 {
    50
}

/// `[run]`: settings of the whole run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Name of the loop set (shown in the report).
    pub name: String,
    /// How long the loops run [s].
    pub duration_s: f64,
    /// The base (plant) rate; every loop rate must divide it [Hz].
    #[serde(default = "default_base_rate")]
    pub base_rate_hz: u32,
    /// Time from spawning the loops to the shared epoch (their set-up time) [ms].
    #[serde(default = "default_startup_ms")]
    pub startup_ms: u64,
    /// Fail instead of warning when a real-time request is refused.
    #[serde(default)]
    pub require_rt: bool,
    /// Lock memory (mlockall) in every loop process.
    #[serde(default = "yes")]
    pub mlockall: bool,
    /// Hold /dev/cpu_dma_latency at 0 in every loop process.
    #[serde(default)]
    pub cpu_dma_latency: bool,
    /// Use SCHED_FIFO (priorities rate-monotonic unless a loop sets `priority`).
    #[serde(default = "yes")]
    pub fifo: bool,
    /// Run in simulated time, as fast as the machine allows (DESIGN.md, "Time").
    #[serde(default)]
    pub lockstep: bool,
    /// The loop that owns simulated time in lockstep (default: the first loop of kind
    /// "plant", else the first loop). It must run at the base rate.
    pub lockstep_master: Option<String>,
    /// Record every topic of the run into `run.mcap` (a recorder process at normal
    /// priority; `[topic.NAME] record_every` decimates or leaves a topic out).
    #[serde(default = "yes")]
    pub mcap: bool,
    /// What stamps and release times read: `auto` (the CPU counter, calibrated against
    /// CLOCK_MONOTONIC, where the machine qualifies: `flightloop doctor` says) or
    /// `monotonic` (`clock_gettime` everywhere). Lockstep reads simulated time either way.
    #[serde(default)]
    pub time_base: crate::clock::TimeBaseChoice,
}

fn default_base_rate() -> u32 {
    1000
}
fn default_startup_ms() -> u64 {
    500
}
fn yes() -> bool {
    true
}

/// `[topic."name"]`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TopicConfig {
    /// Samples kept per subscriber (1 = latest value).
    pub depth: Option<usize>,
    /// At most one publisher.
    pub command: Option<bool>,
    /// Most subscribers (default 8, or the loops reading it plus three for tools: the
    /// recorder, and two watchers such as `flightloop echo` and `top`).
    pub max_subscribers: Option<usize>,
    /// Record one sample in N of this topic into run.mcap (by sequence number: seq % N ==
    /// 0, or the first sample of each publisher instance); 0 leaves the topic out.
    /// Default 1: every sample.
    pub record_every: Option<u32>,
}

/// What to do when a release starts after the next one was due.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Overrun {
    /// Skip the releases that were missed and count them (the default).
    #[default]
    Skip,
    /// Run the missed releases back to back.
    CatchUp,
}

/// `[[loop]]`: one loop process.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    /// Unique name of the loop (its process, stats and files).
    pub name: String,
    /// Registered loop kind.
    pub kind: String,
    /// The computer it runs on (`flightloop run --host NAME` starts that host's loops;
    /// default `main`). Topics between hosts cross the `[zenoh]` bridge.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host: Option<String>,
    /// Release rate [Hz].
    pub rate_hz: u32,
    /// Core to pin to.
    pub core: Option<usize>,
    /// SCHED_FIFO priority 1..99 (default: rate-monotonic).
    pub priority: Option<i32>,
    /// Release offset from the epoch [us].
    #[serde(default)]
    pub phase_us: u64,
    /// What the supervisor does when this loop's process dies before the end.
    #[serde(default)]
    pub restart: Restart,
    /// Most restarts (default 3).
    #[serde(default = "default_restart_limit")]
    pub restart_limit: u32,
    /// Wait before a restart, doubled after each [ms] (default 50).
    #[serde(default = "default_backoff_ms")]
    pub restart_backoff_ms: u64,
    /// `"auto"`: the supervisor measures the producers' response times in a warm-up run and
    /// sets `phase_us` so the loop is released just after its fastest input is published.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phase: Option<String>,
    /// Deadline relative to the release [us] (default: the period).
    pub deadline_us: Option<u64>,
    #[serde(default)]
    pub overrun: Overrun,
    /// Wake on the arrival of this input port's samples instead of a timer.
    pub trigger: Option<String>,
    /// Input port -> topic (overrides the kind's defaults).
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    /// Output port -> topic (overrides the kind's defaults).
    #[serde(default)]
    pub outputs: BTreeMap<String, String>,
    /// Age above which an input counts as stale [us] (default: 3 periods of its producer).
    #[serde(default)]
    pub max_age_us: BTreeMap<String, u64>,
    /// Input port -> field -> [lowest, highest]: a sample with the field outside is counted
    /// as out of range and not used (on top of the sample type's own limits).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub limits: BTreeMap<String, BTreeMap<String, [f64; 2]>>,
    /// Kind-specific parameters.
    #[serde(default)]
    pub params: toml::Table,
}

impl LoopConfig {
    /// Period [ns].
    pub fn period_ns(&self) -> u64 {
        NS_PER_S / self.rate_hz.max(1) as u64
    }
    /// Deadline [ns].
    pub fn deadline_ns(&self) -> u64 {
        self.deadline_us
            .map(|d| d.saturating_mul(1000))
            .unwrap_or_else(|| self.period_ns())
    }
}

/// A port a loop kind declares.
#[derive(Debug, Clone, Copy)]
pub struct PortDecl {
    /// Port name, as used in `inputs` / `outputs`.
    pub port: &'static str,
    /// Topic used when the config does not remap the port.
    pub default_topic: &'static str,
    /// Output ports: the topic is a command topic (one publisher).
    pub command: bool,
    /// Queue depth the kind needs on this topic (1 = latest value).
    pub depth: usize,
    /// Input ports: the loop runs without this input when no loop publishes its topic
    /// (`NodeContext::input_opt`), instead of the config being refused.
    pub optional: bool,
    /// The sample type, when the kind declares it (field names in faults and limits are
    /// then checked when the config is validated, not when the loop starts).
    pub msg: Option<crate::msg::MsgInfo>,
}

/// What the validator needs to know of a loop kind.
#[derive(Debug, Clone)]
pub struct KindInfo {
    pub name: &'static str,
    pub description: &'static str,
    pub inputs: Vec<PortDecl>,
    pub outputs: Vec<PortDecl>,
    /// The parameters it takes (validated by `validate`, read by `NodeContext::param`).
    pub params: &'static [crate::param::ParamSpec],
}

impl KindInfo {
    /// Its live parameters, as a refusal names them: `the live parameters of kind "k": a,
    /// b`, or `kind "k" has no live parameters`.
    pub fn live_params_text(&self) -> String {
        let live: Vec<&str> = self
            .params
            .iter()
            .filter(|s| s.live)
            .map(|s| s.name)
            .collect();
        match live.is_empty() {
            true => format!("kind {:?} has no live parameters", self.name),
            false => format!(
                "the live parameters of kind {:?}: {}",
                self.name,
                live.join(", ")
            ),
        }
    }
}

impl LoopSet {
    /// The loops' names, comma-separated (for errors that list them).
    pub fn loop_names(&self) -> String {
        self.loops
            .iter()
            .map(|l| l.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Problems of topic fault `f` against the run's topics: the topic exists and has a
/// publisher, the reader reads it, the field is one of its sample's (`at` names the table).
pub fn fault_topic_problems(
    f: &crate::fault::FaultConfig,
    at: &str,
    topics: &BTreeMap<String, ResolvedTopic>,
) -> Vec<String> {
    let mut p = vec![];
    let Some(t) = &f.topic else {
        return p;
    };
    match topics.get(t) {
        None => p.push(format!(
            "{at}.topic: no loop publishes or reads {t:?}; topics: {}",
            topics.keys().cloned().collect::<Vec<_>>().join(", ")
        )),
        Some(rt) if rt.publishers.is_empty() => {
            p.push(format!("{at}.topic: {t:?} has no publisher to inject at"))
        }
        Some(rt) => {
            if let Some(r) = &f.reader {
                if !rt.subscribers.iter().any(|(l, _)| l == r) {
                    let readers: Vec<&str> =
                        rt.subscribers.iter().map(|(l, _)| l.as_str()).collect();
                    p.push(format!(
                        "{at}.reader: loop {r:?} does not read {t:?}; its readers: {}",
                        readers.join(", ")
                    ));
                }
            }
            if let (Some(field), Some(m)) = (&f.field, rt.msg) {
                if let Err(e) = crate::msg::field_index_in(m.name, m.fields, field) {
                    p.push(format!("{at}.field: {e}"));
                }
            }
        }
    }
    p
}

/// A config that failed validation: every problem, one per line.
#[derive(Debug, thiserror::Error)]
#[error("invalid loop set{}:\n  - {}", .source_name.as_ref().map(|s| format!(" {s}")).unwrap_or_default(), .problems.join("\n  - "))]
pub struct ConfigError {
    pub source_name: Option<String>,
    pub problems: Vec<String>,
}

/// A topic as the run uses it: name, QoS, who publishes and who reads.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedTopic {
    pub name: String,
    pub qos: Qos,
    /// (loop, port) pairs.
    pub publishers: Vec<(String, String)>,
    pub subscribers: Vec<(String, String)>,
    /// Fastest publishing loop's period [ns].
    pub producer_period_ns: u64,
    /// The sample type, if a port of it declares it.
    pub msg: Option<crate::msg::MsgInfo>,
    /// `[topic.NAME] record_every`: 1 records every sample, 0 none.
    pub record_every: u32,
}

/// A validated loop set with its topics resolved.
#[derive(Debug, Clone)]
pub struct Resolved {
    pub set: LoopSet,
    pub topics: BTreeMap<String, ResolvedTopic>,
    /// Loops of the set that run on other hosts (`hosts::on_host` took them out of `set`):
    /// the control topic is sized for the whole set either way.
    pub remote_loops: usize,
}

impl Resolved {
    /// Topic of `port` of `lp` (config override, else the kind default).
    pub fn topic_of<'a>(lp: &'a LoopConfig, port: &PortDecl, input: bool) -> &'a str {
        let map = if input { &lp.inputs } else { &lp.outputs };
        map.get(port.port)
            .map(String::as_str)
            .unwrap_or(port.default_topic)
    }

    /// The loop named `name`.
    pub fn loop_named(&self, name: &str) -> Option<&LoopConfig> {
        self.set.loops.iter().find(|l| l.name == name)
    }

    /// The lockstep master's name.
    pub fn lockstep_master(&self) -> &str {
        if let Some(m) = &self.set.run.lockstep_master {
            return m;
        }
        self.set
            .loops
            .iter()
            .find(|l| l.kind == "plant")
            .or(self.set.loops.first())
            .map(|l| l.name.as_str())
            .unwrap_or("")
    }

    /// SCHED_FIFO priority of `lp`: its own, or rate-monotonic (fastest rate 90, then 85, ...).
    pub fn priority_of(&self, lp: &LoopConfig) -> Option<i32> {
        if !self.set.run.fifo {
            return None;
        }
        if lp.priority.is_some() {
            return lp.priority;
        }
        let mut rates: Vec<u32> = self.set.loops.iter().map(|l| l.rate_hz).collect();
        rates.sort_unstable_by(|a, b| b.cmp(a));
        rates.dedup();
        let rank = rates.iter().position(|&r| r == lp.rate_hz).unwrap_or(0) as i32;
        Some((90 - 5 * rank).max(10))
    }
}

/// Parses TOML text into a loop set (syntax and field names only).
pub fn parse(text: &str, source_name: Option<&str>) -> Result<LoopSet, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError {
        source_name: source_name.map(str::to_string),
        problems: vec![e.to_string().trim_end().to_string()],
    })
}

/// What is legal but odd in a loop set at its final duration (after `--duration`): faults
/// that can never act. Printed before a run and kept in its report's notes.
pub fn warnings(set: &LoopSet) -> Vec<String> {
    let mut w = vec![];
    for (i, f) in set.faults.iter().enumerate() {
        let at = format!("fault[{i}] {:?}", f.label());
        if f.start_s.is_finite() && f.start_s >= set.run.duration_s && !f.armed {
            w.push(format!(
                "{at}.start_s: {} s is at or after the end of the run ({} s): it will never act",
                f.start_s, set.run.duration_s
            ));
        }
        if let Some(d) = f.delay_ms {
            if d.is_finite() && d * 1e-3 >= set.run.duration_s {
                w.push(format!(
                    "{at}.delay_ms: {d} ms is longer than the run ({} s): no delayed sample will arrive",
                    set.run.duration_s
                ));
            }
        }
    }
    w
}

/// The topic that triggers data-triggered loop `l` (the one its trigger port reads), None for
/// a time-triggered loop.
fn trigger_topic<'a>(
    l: &LoopConfig,
    topics: &'a BTreeMap<String, ResolvedTopic>,
) -> Option<&'a ResolvedTopic> {
    let port = l.trigger.as_ref()?;
    topics.values().find(|t| {
        t.subscribers
            .iter()
            .any(|(n, pt)| n == &l.name && pt == port)
    })
}

/// Data-triggered loops that wake each other in a ring (each triggered by a topic the next
/// one publishes) never run: no timer starts the first sample.
fn trigger_cycles(set: &LoopSet, topics: &BTreeMap<String, ResolvedTopic>) -> Vec<String> {
    // trigger_of[l] = the loops whose output topic triggers loop l.
    let triggered_by = |l: &LoopConfig| -> Vec<String> {
        trigger_topic(l, topics)
            .into_iter()
            .flat_map(|t| t.publishers.iter().map(|(n, _)| n.clone()))
            .collect()
    };
    let mut out = vec![];
    for start in set.loops.iter().filter(|l| l.trigger.is_some()) {
        // Follow the trigger chain back from `start`; a chain that returns to it is a ring
        // of loops that only wake on each other.
        let mut path = vec![start.name.clone()];
        let mut frontier = triggered_by(start);
        let mut seen = std::collections::BTreeSet::new();
        while let Some(n) = frontier.pop() {
            if n == start.name {
                path.push(n);
                break;
            }
            if !seen.insert(n.clone()) {
                continue;
            }
            match set.loops.iter().find(|l| l.name == n) {
                Some(l) if l.trigger.is_some() => {
                    path.push(n.clone());
                    frontier.extend(triggered_by(l));
                }
                _ => {}
            }
        }
        if path.len() > 1 && path.last() == Some(&start.name) {
            let ring = path.join(" <- ");
            // Report each ring once, from its first loop in the set.
            if set
                .loops
                .iter()
                .find(|l| path.contains(&l.name))
                .map(|l| &l.name)
                == Some(&start.name)
            {
                out.push(format!(
                    "loop {:?}.trigger: the data-triggered loops {ring} only wake on each other and would never run; give one of them a timer (remove its trigger)",
                    start.name
                ));
            }
        }
    }
    out
}

/// A data-triggered loop releases at most once per trigger sample, so it cannot run faster
/// than the trigger's producer: such a loop would skip most of its releases.
fn trigger_rates(set: &LoopSet, topics: &BTreeMap<String, ResolvedTopic>) -> Vec<String> {
    let mut out = vec![];
    for l in set.loops.iter().filter(|l| l.rate_hz > 0) {
        let Some(t) = trigger_topic(l, topics) else {
            continue;
        };
        if t.producer_period_ns == u64::MAX || t.producer_period_ns <= l.period_ns() {
            continue;
        }
        let producer_hz = 1e9 / t.producer_period_ns as f64;
        out.push(format!(
            "loop {:?}.rate_hz: {} Hz is faster than its trigger {:?}, published at {producer_hz:.0} Hz; a data-triggered loop releases at most once per trigger sample: set rate_hz to at most {producer_hz:.0} or trigger on a faster topic",
            l.name, l.rate_hz, t.name
        ));
    }
    out
}

/// Longest run [s]: 10^6 s (11.6 days). Release times are CLOCK_MONOTONIC nanoseconds in a
/// u64 (which would hold 584 years), but a run's end, its epoch plus the duration, must stay
/// far from overflow, and every per-run buffer (the plant's trajectory, the recorder's log) is
/// sized from it.
pub const MAX_DURATION_S: f64 = 1e6;

/// Subscriber slots every topic keeps beyond its loops' own: the MCAP recorder, one process
/// of a tool's table (the MAVLink bridge), the Zenoh bridge and two watchers (`flightloop
/// echo`, `hz`, `top`, `probe`). Each further process of a tool's table (a bridge per
/// vehicle of `[mavlink.vehicles]`) adds one (`tool_subscribers`).
pub const TOOL_SUBSCRIBERS: usize = 5;

/// The tool subscriber slots of `set`: `TOOL_SUBSCRIBERS` and one per further process of a
/// tool's table.
pub fn tool_subscribers(set: &LoopSet) -> usize {
    TOOL_SUBSCRIBERS + tool::extra_subscribers(set)
}

/// The loops of the set's vehicle `name`: those with `<name>/` in a topic they read or write
/// (a vehicle's loops remap their ports under its name, as in configs/two-quads.toml).
pub fn loops_of_vehicle(set: &LoopSet, name: &str) -> Vec<String> {
    let prefix = format!("{name}/");
    set.loops
        .iter()
        .filter(|l| {
            l.inputs
                .values()
                .chain(l.outputs.values())
                .any(|t| t.starts_with(&prefix))
        })
        .map(|l| l.name.clone())
        .collect()
}

/// Checks a run duration [s]: positive, finite, at most [`MAX_DURATION_S`].
pub fn check_duration(d: f64) -> Result<(), String> {
    if !(d.is_finite() && d > 0.0) {
        return Err(format!("{d} is not a positive number of seconds"));
    }
    if d > MAX_DURATION_S {
        return Err(format!(
            "{d} s is longer than the {MAX_DURATION_S:e} s (11.6 days) a run may last; split it into several runs"
        ));
    }
    Ok(())
}

/// The longest deadline or input age limit [us] (an hour): a longer one is a typo, and its
/// nanoseconds would not fit the clock's arithmetic.
pub const MAX_TIME_US: u64 = 3_600_000_000;

/// The longest start-up delay [ms].
pub const MAX_STARTUP_MS: u64 = 60_000;

/// The highest base rate a loop set may run at [Hz].
pub const MAX_RATE_HZ: u32 = 100_000;

/// Validates `set` against the known loop kinds and this machine's `cores`, and its tools'
/// tables against the installed registry's tools (`tool::problems`).
pub fn validate(
    set: LoopSet,
    kinds: &[KindInfo],
    cores: usize,
    source_name: Option<&str>,
) -> Result<Resolved, ConfigError> {
    let mut p = run_problems(&set.run);
    if set.loops.is_empty() {
        p.push("loop: the set has no [[loop]] tables; add at least one".into());
    }
    let mut topics: BTreeMap<String, ResolvedTopic> = BTreeMap::new();
    let mut optional: Vec<(String, String)> = Vec::new();
    for (i, lp) in set.loops.iter().enumerate() {
        let at = format!("loop[{i}] {:?}", lp.name);
        let kind = kinds.iter().find(|k| k.name == lp.kind);
        p.extend(loop_problems(&at, i, &set, kind, kinds, cores));
        let Some(kind) = kind else { continue };
        p.extend(port_problems(&at, lp, kind));
        add_topics(lp, kind, &mut topics, &mut optional);
    }
    p.extend(topic_table_problems(&set, &mut topics));
    size_topics(&set, &mut topics);
    p.extend(topic_problems(&topics, &optional));
    p.extend(fault_problems(&set, &topics));
    p.extend(param_change_problems(&set, kinds));
    let names: Vec<&str> = topics.keys().map(String::as_str).collect();
    p.extend(tool::problems(&set, &names));
    p.extend(crate::hosts::problems(
        set.tool("zenoh").is_some(),
        &loop_hosts(&set),
    ));
    p.extend(trigger_cycles(&set, &topics));
    p.extend(trigger_rates(&set, &topics));
    // An optional input without a producer is not connected at all.
    topics.retain(|_, t| {
        !t.publishers.is_empty() || t.subscribers.iter().any(|w| !optional.contains(w))
    });
    if p.is_empty() {
        let r = Resolved {
            set,
            topics,
            remote_loops: 0,
        };
        p.extend(lockstep_master_problems(&r));
        if p.is_empty() {
            return Ok(r);
        }
    }
    Err(ConfigError {
        source_name: source_name.map(str::to_string),
        problems: p,
    })
}

/// Problems of the `[run]` table.
/// Problems of the `[[param]]` tables: the loop exists, its kind declares the parameter as
/// live, the value is in its range, the time inside the run.
fn param_change_problems(set: &LoopSet, kinds: &[KindInfo]) -> Vec<String> {
    let mut p = vec![];
    for (i, c) in set.params.iter().enumerate() {
        let at = format!("param[{i}]");
        let Some(lp) = set.loops.iter().find(|l| l.name == c.loop_name) else {
            p.push(format!(
                "{at}.loop: no loop {:?}; the loops are {}",
                c.loop_name,
                set.loop_names()
            ));
            continue;
        };
        let Some(kind) = kinds.iter().find(|k| k.name == lp.kind) else {
            continue;
        };
        let listed = kind.live_params_text();
        match kind.params.iter().find(|s| s.name == c.name) {
            None => p.push(format!(
                "{at}.name: loop {:?} has no parameter {:?}; {listed}",
                c.loop_name, c.name
            )),
            Some(s) => match s.live_range() {
                None => p.push(format!(
                    "{at}.name: {:?} of loop {:?} cannot change while the loop runs; {listed}",
                    c.name, c.loop_name
                )),
                Some(r) if !r.contains(c.value) => p.push(format!(
                    "{at}.value: {} is out of range; give {}",
                    c.value,
                    r.describe(&c.name)
                )),
                Some(_) => {}
            },
        }
        if !(c.at_s.is_finite() && c.at_s >= 0.0 && c.at_s <= set.run.duration_s) {
            p.push(format!(
                "{at}.at_s: {} is outside the run; give 0 <= at_s <= {} (run.duration_s)",
                c.at_s, set.run.duration_s
            ));
        }
    }
    p
}

fn run_problems(run: &RunConfig) -> Vec<String> {
    let mut p: Vec<String> = Vec::new();
    if let Err(e) = check_duration(run.duration_s) {
        p.push(format!("run.duration_s: {e}"));
    }
    if run.base_rate_hz == 0 {
        p.push("run.base_rate_hz: must be at least 1 Hz".into());
    }
    if run.startup_ms > MAX_STARTUP_MS {
        p.push(format!(
            "run.startup_ms: {} ms is longer than the {MAX_STARTUP_MS} ms (a minute) start-up may take",
            run.startup_ms
        ));
    }
    if run.base_rate_hz > MAX_RATE_HZ {
        p.push(format!(
            "run.base_rate_hz: {} Hz is above the {MAX_RATE_HZ} Hz (a 10 us period) a loop set may run at; wake-up lateness alone is tens of microseconds",
            run.base_rate_hz
        ));
    }
    p
}

/// Problems of loop `i` of `set` (`at` names it) on its own: name, kind and parameters,
/// then its timing.
fn loop_problems(
    at: &str,
    i: usize,
    set: &LoopSet,
    kind: Option<&KindInfo>,
    kinds: &[KindInfo],
    cores: usize,
) -> Vec<String> {
    let lp = &set.loops[i];
    let mut p: Vec<String> = Vec::new();
    if lp.name.is_empty()
        || !lp
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        p.push(format!(
            "{at}.name: use letters, digits, '_' and '-' only (it names a process and files)"
        ));
    }
    if set.loops[..i].iter().any(|o| o.name == lp.name) {
        p.push(format!(
            "{at}.name: another loop has this name; names must be unique"
        ));
    }
    if let Some(k) = kind {
        for e in crate::param::problems(k.name, k.params, &lp.params) {
            p.push(format!("{at}.{e}"));
        }
    }
    if kind.is_none() {
        let known: Vec<&str> = kinds.iter().map(|k| k.name).collect();
        p.push(format!(
            "{at}.kind: unknown loop kind {:?}; known kinds: {}",
            lp.kind,
            known.join(", ")
        ));
    }
    p.extend(timing_problems(at, lp, &set.run, cores));
    p
}

/// Problems of loop `lp`'s timing and placement: rate, core, priority, phase, deadline.
fn timing_problems(at: &str, lp: &LoopConfig, run: &RunConfig, cores: usize) -> Vec<String> {
    let mut p: Vec<String> = Vec::new();
    if lp.rate_hz == 0 {
        p.push(format!("{at}.rate_hz: must be at least 1 Hz"));
    } else if run.base_rate_hz > 0
        && run.base_rate_hz <= MAX_RATE_HZ
        && !run.base_rate_hz.is_multiple_of(lp.rate_hz)
    {
        let divisors: Vec<String> = (1..=run.base_rate_hz)
            .rev()
            .filter(|d| run.base_rate_hz.is_multiple_of(*d))
            .take(6)
            .map(|d| d.to_string())
            .collect();
        p.push(format!(
            "{at}.rate_hz: {} Hz does not divide the base rate {} Hz; use one of {}, ...",
            lp.rate_hz,
            run.base_rate_hz,
            divisors.join(", ")
        ));
    } else if lp.rate_hz > run.base_rate_hz {
        p.push(format!(
            "{at}.rate_hz: {} Hz is faster than the base rate {} Hz",
            lp.rate_hz, run.base_rate_hz
        ));
    }
    if let Some(c) = lp.core {
        if c >= cores {
            p.push(format!(
                "{at}.core: core {c} does not exist; this machine has {cores} cores (0..{})",
                cores.saturating_sub(1)
            ));
        }
    }
    if let Some(pr) = lp.priority {
        if !(1..=99).contains(&pr) {
            p.push(format!("{at}.priority: {pr} is outside SCHED_FIFO's 1..99"));
        }
    }
    if lp.rate_hz > 0 && lp.phase_us.saturating_mul(1000) >= lp.period_ns() {
        p.push(format!(
            "{at}.phase_us: {} us is not shorter than the period {} us",
            lp.phase_us,
            lp.period_ns() / 1000
        ));
    }
    if let Some(ph) = &lp.phase {
        if ph != "auto" {
            p.push(format!(
                "{at}.phase: {ph:?} is not understood; the only value is \"auto\" (or give phase_us)"
            ));
        } else if lp.phase_us != 0 {
            p.push(format!(
                "{at}.phase: \"auto\" and phase_us = {} both given; keep one",
                lp.phase_us
            ));
        } else if lp.trigger.is_some() {
            p.push(format!(
                "{at}.phase: a data-triggered loop has no phase; remove phase or trigger"
            ));
        }
    }
    match lp.deadline_us {
        Some(0) => p.push(format!("{at}.deadline_us: must be positive")),
        Some(d) if d > MAX_TIME_US => p.push(format!(
            "{at}.deadline_us: {d} us is longer than the {MAX_TIME_US} us (an hour) a deadline may be"
        )),
        _ => {}
    }
    p
}

/// Problems of loop `lp`'s port tables against its kind: inputs, outputs, trigger, age
/// limits, value limits.
fn port_problems(at: &str, lp: &LoopConfig, kind: &KindInfo) -> Vec<String> {
    let mut p: Vec<String> = Vec::new();
    for port in lp.inputs.keys() {
        if !kind.inputs.iter().any(|d| d.port == port) {
            p.push(format!(
                "{at}.inputs.{port}: kind {:?} has no input port {port:?}; its inputs: {}",
                kind.name,
                port_list(&kind.inputs)
            ));
        }
    }
    for port in lp.outputs.keys() {
        if !kind.outputs.iter().any(|d| d.port == port) {
            p.push(format!(
                "{at}.outputs.{port}: kind {:?} has no output port {port:?}; its outputs: {}",
                kind.name,
                port_list(&kind.outputs)
            ));
        }
    }
    if let Some(t) = &lp.trigger {
        if !kind.inputs.iter().any(|d| d.port == t) {
            p.push(format!(
                "{at}.trigger: {t:?} is not an input port of kind {:?}; its inputs: {}",
                kind.name,
                port_list(&kind.inputs)
            ));
        }
    }
    for (port, us) in &lp.max_age_us {
        if !kind.inputs.iter().any(|d| d.port == port) {
            p.push(format!("{at}.max_age_us.{port}: no such input port"));
        }
        if *us == 0 {
            p.push(format!(
                "{at}.max_age_us.{port}: 0 makes every sample stale; give the age in us above which a sample is stale (default: three producer periods)"
            ));
        } else if *us > MAX_TIME_US {
            p.push(format!(
                "{at}.max_age_us.{port}: {us} us is longer than the {MAX_TIME_US} us (an hour) an age limit may be"
            ));
        }
    }
    for (port, fields) in &lp.limits {
        let Some(d) = kind.inputs.iter().find(|d| d.port == port) else {
            p.push(format!(
                "{at}.limits.{port}: kind {:?} has no input port {port:?}; its inputs: {}",
                kind.name,
                port_list(&kind.inputs)
            ));
            continue;
        };
        for (field, [lo, hi]) in fields {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                p.push(format!(
                    "{at}.limits.{port}.{field}: [{lo}, {hi}]: give [lowest, highest], finite, lowest < highest"
                ));
            }
            if let Some(m) = d.msg {
                if let Err(e) = crate::msg::field_span_in(m.name, m.fields, field) {
                    p.push(format!("{at}.limits.{port}.{field}: {e}"));
                }
            }
        }
    }
    p
}

/// Adds the topics of loop `lp`'s ports, with their publishers, subscribers, QoS and
/// producer period; `optional` collects the optional inputs.
fn add_topics(
    lp: &LoopConfig,
    kind: &KindInfo,
    topics: &mut BTreeMap<String, ResolvedTopic>,
    optional: &mut Vec<(String, String)>,
) {
    for (decl, input) in kind
        .inputs
        .iter()
        .map(|d| (d, true))
        .chain(kind.outputs.iter().map(|d| (d, false)))
    {
        let name = Resolved::topic_of(lp, decl, input).to_string();
        let t = topics.entry(name.clone()).or_insert_with(|| ResolvedTopic {
            name,
            qos: Qos::latest(),
            publishers: vec![],
            subscribers: vec![],
            producer_period_ns: u64::MAX,
            msg: None,
            record_every: 1,
        });
        t.qos.depth = t.qos.depth.max(decl.depth);
        t.msg = t.msg.or(decl.msg);
        let who = (lp.name.clone(), decl.port.to_string());
        if input {
            if decl.optional {
                optional.push(who.clone());
            }
            t.subscribers.push(who);
            if lp.trigger.as_deref() == Some(decl.port) {
                t.qos.notify = true;
            }
        } else {
            t.publishers.push(who);
            t.qos.command |= decl.command;
            t.producer_period_ns = t.producer_period_ns.min(lp.period_ns());
        }
    }
}

/// Problems of the `[topic.NAME]` tables, whose settings go into `topics`.
fn topic_table_problems(
    set: &LoopSet,
    topics: &mut BTreeMap<String, ResolvedTopic>,
) -> Vec<String> {
    let mut p: Vec<String> = Vec::new();
    for (name, tc) in &set.topic {
        match topics.get_mut(name) {
            None => p.push(format!(
                "topic.{name:?}: no loop publishes or reads this topic; remove it or fix the name"
            )),
            Some(t) => {
                if let Some(d) = tc.depth {
                    if d == 0 || d > 1024 {
                        p.push(format!("topic.{name:?}.depth: {d} is outside 1..1024"));
                    }
                    t.qos.depth = d.max(t.qos.depth);
                }
                if let Some(c) = tc.command {
                    t.qos.command = c || t.qos.command;
                }
                if let Some(m) = tc.max_subscribers {
                    if m == 0 || m > 256 {
                        p.push(format!(
                            "topic.{name:?}.max_subscribers: {m} is outside 1..256"
                        ));
                    }
                    t.qos.max_subscribers = m;
                }
                if let Some(n) = tc.record_every {
                    if n > 1_000_000 {
                        p.push(format!(
                            "topic.{name:?}.record_every: {n} is outside 0..1000000 (0 leaves the topic out of run.mcap, 1 records every sample)"
                        ));
                    }
                    t.record_every = n;
                }
            }
        }
    }
    p
}

/// The subscriber counts, and in lockstep the depths, the topics need.
fn size_topics(set: &LoopSet, topics: &mut BTreeMap<String, ResolvedTopic>) {
    for t in topics.values_mut() {
        t.qos.max_subscribers = t
            .qos
            .max_subscribers
            .max(t.subscribers.len() + tool_subscribers(set));
        // Lockstep: a reader at tick k uses every sample of the ticks before k, while the
        // producer's sample of tick k may already be there or not (that depends on which
        // process ran first). Keep all a reader's period can bring, twice over for faults
        // that send two samples at once (duplicates, a reordered pair), plus that one: then
        // no sample is ever pushed out of a buffer and what a reader sees does not depend on
        // scheduling.
        if set.run.lockstep {
            let period_of = |name: &str| {
                set.loops
                    .iter()
                    .find(|l| l.name == name)
                    .map(|l| l.period_ns())
                    .unwrap_or(1)
            };
            let slowest_reader = t
                .subscribers
                .iter()
                .map(|(l, _)| period_of(l))
                .max()
                .unwrap_or(1);
            let per_read = slowest_reader.div_ceil(t.producer_period_ns.max(1)) as usize;
            t.qos.depth = t.qos.depth.max(2 * per_read + 2);
        }
    }
}

/// Problems of the topics as the loops connect them: two publishers of a command topic,
/// an input nobody publishes.
fn topic_problems(
    topics: &BTreeMap<String, ResolvedTopic>,
    optional: &[(String, String)],
) -> Vec<String> {
    let mut p: Vec<String> = Vec::new();
    for t in topics.values() {
        if t.qos.command && t.publishers.len() > 1 {
            let who: Vec<String> = t.publishers.iter().map(|(l, _)| format!("{l:?}")).collect();
            p.push(format!(
                "topic {:?}: is a command topic with two publishers ({}); a command topic admits one, remap one loop's output",
                t.name,
                who.join(" and ")
            ));
        }
        if t.publishers.is_empty() {
            for (l, port) in t.subscribers.iter().filter(|w| !optional.contains(w)) {
                p.push(format!(
                    "loop {l:?}.inputs.{port}: no loop publishes topic {:?}; add its producer or remap the port",
                    t.name
                ));
            }
        }
    }
    p
}

/// Problems of the `[[fault]]` tables against the set.
fn fault_problems(set: &LoopSet, topics: &BTreeMap<String, ResolvedTopic>) -> Vec<String> {
    let mut p: Vec<String> = Vec::new();
    let mut labels: BTreeMap<String, usize> = BTreeMap::new();
    for (i, f) in set.faults.iter().enumerate() {
        let at = format!("fault[{i}] {:?}", f.label());
        p.extend(f.problems(&at));
        // Faults are told apart by name in the ledger, the report and `inject --fault`.
        if let Some(j) = labels.insert(f.label(), i) {
            p.push(format!(
                "{at}.name: fault[{j}] has the same name; give each fault its own name (their counts would be summed)"
            ));
        }

        p.extend(fault_topic_problems(f, &at, topics));
        if f.is_bridge() {
            p.extend(bridge_fault_problems(set, f, &at, topics));
        } else if let Some(l) = &f.target {
            if !set.loops.iter().any(|x| &x.name == l) {
                p.push(format!("{at}.target: no loop is named {l:?}"));
            } else if set.run.lockstep && f.kind != crate::fault::FaultKind::Slow {
                p.push(format!(
                    "{at}.kind: {} is a process fault of the real-time supervisor; lockstep runs take topic faults and slow",
                    f.kind
                ));
            }
        }
    }
    p
}

/// The (name, host) of every loop of `set`.
pub fn loop_hosts(set: &LoopSet) -> Vec<(&str, Option<&str>)> {
    set.loops
        .iter()
        .map(|l| (l.name.as_str(), l.host.as_deref()))
        .collect()
}

/// Problems of a fault on the link between hosts (a topic fault with `side = "bridge"`, or a
/// partition): the set must be split over hosts, a partition's target must be one of them,
/// and a bridge-side topic must cross between hosts (published on one, read on another).
fn bridge_fault_problems(
    set: &LoopSet,
    f: &crate::fault::FaultConfig,
    at: &str,
    topics: &BTreeMap<String, ResolvedTopic>,
) -> Vec<String> {
    let hosts = crate::hosts::host_names(&loop_hosts(set));
    let what = if f.kind.is_link() {
        format!("a {}", f.kind)
    } else {
        "a bridge-side fault".to_string()
    };
    if set.tool("zenoh").is_none() || hosts.len() < 2 {
        return vec![format!(
            "{at}.kind: {what} acts at the Zenoh bridges between hosts; this set runs on one host (give loops a host and add a [zenoh] table, or use side = \"publish\" / \"receive\")"
        )];
    }
    let mut p = vec![];
    if set.run.lockstep {
        // A held tick would stop simulated time, and the bridge's windows are wall-clock.
        let field = if f.kind.is_link() { "kind" } else { "side" };
        p.push(format!(
            "{at}.{field}: {what} acts on the wall clock between Zenoh and iceoryx2, and in lockstep the ticks of simulated time cross that link too; run the set in real time, or put the fault on a port (side = \"publish\" / \"receive\")"
        ));
    }
    if let Some(h) = f.target.as_deref().filter(|_| f.kind.is_link()) {
        if !hosts.iter().any(|x| x == h) {
            p.push(format!(
                "{at}.target: no loop runs on a host named {h:?}; hosts: {}",
                hosts.join(", ")
            ));
        }
    }
    if let (Some(t), Some(rt)) = (
        f.topic.as_deref(),
        f.topic.as_deref().and_then(|t| topics.get(t)),
    ) {
        let host_of = |n: &str| {
            set.loops
                .iter()
                .find(|l| l.name == n)
                .and_then(|l| l.host.as_deref())
                .unwrap_or(crate::hosts::MAIN_HOST)
        };
        let from: Vec<&str> = rt.publishers.iter().map(|(l, _)| host_of(l)).collect();
        let crosses = rt
            .subscribers
            .iter()
            .any(|(l, _)| from.iter().all(|h| *h != host_of(l)));
        if !crosses {
            p.push(format!(
                "{at}.side: {t:?} does not cross between hosts (its publisher and readers run on one host), so no bridge carries it; use side = \"publish\" or \"receive\""
            ));
        }
    }
    p
}

/// In lockstep, the master of simulated time must exist and run at the base rate.
fn lockstep_master_problems(r: &Resolved) -> Vec<String> {
    if !r.set.run.lockstep {
        return vec![];
    }
    let m = r.lockstep_master().to_string();
    match r.loop_named(&m) {
        None => vec![format!("run.lockstep_master: no loop is named {m:?}")],
        Some(l) if l.rate_hz != r.set.run.base_rate_hz => vec![format!(
            "run.lockstep_master: loop {m:?} runs at {} Hz; the master of simulated time must run at the base rate {} Hz",
            l.rate_hz, r.set.run.base_rate_hz
        )],
        Some(_) => vec![],
    }
}

fn port_list(ports: &[PortDecl]) -> String {
    if ports.is_empty() {
        return "none".into();
    }
    ports.iter().map(|d| d.port).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds() -> Vec<KindInfo> {
        vec![
            KindInfo {
                params: &[],
                name: "src",
                description: "",
                inputs: vec![],
                outputs: vec![PortDecl {
                    port: "out",
                    default_topic: "a",
                    command: false,
                    depth: 1,
                    optional: false,
                    msg: None,
                }],
            },
            KindInfo {
                params: &[],
                name: "cmd",
                description: "",
                inputs: vec![PortDecl {
                    port: "in",
                    default_topic: "a",
                    command: false,
                    depth: 4,
                    optional: false,
                    msg: None,
                }],
                outputs: vec![PortDecl {
                    port: "out",
                    default_topic: "act",
                    command: true,
                    depth: 1,
                    optional: false,
                    msg: None,
                }],
            },
        ]
    }

    const GOOD: &str = r#"
        [run]
        name = "t"
        duration_s = 1.0
        [[loop]]
        name = "s"
        kind = "src"
        rate_hz = 1000
        [[loop]]
        name = "c"
        kind = "cmd"
        rate_hz = 500
        trigger = "in"
    "#;

    #[test]
    fn good_set_resolves_topics_and_priorities() {
        let r = validate(parse(GOOD, None).unwrap(), &kinds(), 2, None).unwrap();
        let a = &r.topics["a"];
        assert_eq!(a.qos.depth, 4);
        assert!(a.qos.notify && !a.qos.command);
        assert_eq!(a.producer_period_ns, 1_000_000);
        assert!(r.topics["act"].qos.command);
        assert_eq!(r.priority_of(&r.set.loops[0]), Some(90));
        assert_eq!(r.priority_of(&r.set.loops[1]), Some(85));
    }

    #[test]
    fn faults_that_can_never_act_are_warned_about() {
        let text = format!(
            "{GOOD}\n[[fault]]\nname = \"late\"\nkind = \"drop\"\ntopic = \"a\"\nstart_s = 5.0\n[[fault]]\nname = \"long\"\nkind = \"delay\"\ntopic = \"a\"\ndelay_ms = 1e9\n"
        );
        let r = validate(parse(&text, None).unwrap(), &kinds(), 2, None).unwrap();
        let w = warnings(&r.set);
        assert!(
            w.iter().any(|m| m.contains(
                "fault[0] \"late\".start_s: 5 s is at or after the end of the run (1 s)"
            )),
            "{w:?}"
        );
        assert!(
            w.iter()
                .any(|m| m
                    .contains("fault[1] \"long\".delay_ms: 1000000000 ms is longer than the run")),
            "{w:?}"
        );
        assert!(warnings(&parse(GOOD, None).unwrap()).is_empty());
    }

    fn problems(text: &str) -> Vec<String> {
        match parse(text, None).and_then(|s| validate(s, &kinds(), 2, None)) {
            Ok(_) => panic!("accepted"),
            Err(e) => e.problems,
        }
    }

    #[test]
    fn bad_sets_name_the_field() {
        let p = problems(&GOOD.replace("kind = \"src\"", "kind = \"nope\""));
        assert!(
            p.iter().any(|m| m
                .contains("loop[0] \"s\".kind: unknown loop kind \"nope\"; known kinds: src, cmd")),
            "{p:?}"
        );
        let p = problems(&GOOD.replace("rate_hz = 500", "rate_hz = 300"));
        assert!(
            p.iter()
                .any(|m| m.contains("rate_hz: 300 Hz does not divide the base rate 1000 Hz")),
            "{p:?}"
        );
        let p = problems(&GOOD.replace("rate_hz = 500", "rate_hz = 500\ncore = 5"));
        assert!(
            p.iter()
                .any(|m| m.contains("core 5 does not exist; this machine has 2 cores")),
            "{p:?}"
        );
        let p = problems(&GOOD.replace("trigger = \"in\"", "trigger = \"x\""));
        let fast = problems(&GOOD.replace("rate_hz = 500", "rate_hz = 2000"));
        assert!(
            fast.iter().any(
                |m| m.contains(".rate_hz: 2000 Hz is faster than its trigger")
                    && m.contains("set rate_hz to at most")
            ),
            "{fast:?}"
        );
        assert!(
            p.iter()
                .any(|m| m.contains("trigger: \"x\" is not an input port")),
            "{p:?}"
        );
        let p = problems(&GOOD.replace("duration_s = 1.0", "duration_s = 1.0\ncolour = 3"));
        assert!(
            p.iter().any(|m| m.contains("unknown field `colour`")),
            "{p:?}"
        );
    }

    #[test]
    fn two_publishers_on_a_command_topic_are_refused() {
        let text = format!("{GOOD}\n[[loop]]\nname = \"c2\"\nkind = \"cmd\"\nrate_hz = 100\n");
        let p = problems(&text);
        assert!(
            p.iter().any(|m| m.contains(
                "topic \"act\": is a command topic with two publishers (\"c\" and \"c2\")"
            )),
            "{p:?}"
        );
    }

    #[test]
    fn an_input_without_producer_is_refused() {
        let p = problems(&GOOD.replace(
            "name = \"s\"\n        kind = \"src\"",
            "name = \"s\"\n        kind = \"src\"\n        outputs = { out = \"b\" }",
        ));
        assert!(
            p.iter()
                .any(|m| m.contains("no loop publishes topic \"a\"")),
            "{p:?}"
        );
    }
}
