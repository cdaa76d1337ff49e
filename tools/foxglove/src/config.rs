//! `[foxglove]`: the run's live view in Foxglove (a WebSocket server on `listen`; Foxglove's
//! app opens `ws://ADDR`). `flightloop run --foxglove [ADDR]` adds the table, or sets its
//! `listen`. The server is a process of the `flightloop` binary ([`crate::serve`]); this is
//! its configuration, checked with the rest of the loop set through the tool table this
//! crate registers ([`table`]), and what it reports at the end.

use flightloop_runtime::config::{LoopSet, Resolved};
use flightloop_runtime::hosts::MAIN_HOST;
use flightloop_runtime::tool::{ToolProcess, ToolTable};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::net::SocketAddr;

/// The server's summary file in the run directory.
pub const SUMMARY: &str = "foxglove.json";

/// Where the server listens unless told (Foxglove's own default port).
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";

/// The longest `max_delay_ms` may be [ms]: a view a second behind is not live.
pub const MAX_DELAY_LIMIT_MS: f64 = 1000.0;

/// The longest `wait_for_client_s` may be [s]: the supervisor gives a tool 20 s to be ready.
pub const MAX_WAIT_FOR_CLIENT_S: f64 = 15.0;

/// The tool of `[foxglove]`: the runtime checks the table with it, starts the server before
/// the loops on the table's host, and renders its summary (`foxglove` in report.json).
pub fn table() -> ToolTable {
    ToolTable {
        key: "foxglove",
        what: "the Foxglove server",
        check,
        extra_subscribers: |_| 0,
        processes,
        report_keys: &["foxglove"],
        render,
    }
}

/// `[foxglove]` of a loop set.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FoxgloveConfig {
    /// The server's address and port (`127.0.0.1:8765`; `0.0.0.0:8765` for other machines,
    /// port 0 for any free one, which the report names).
    #[serde(default = "default_listen")]
    pub listen: String,
    /// The host of a split set whose run serves (its topics, imported ones too).
    #[serde(default = "default_host")]
    pub host: String,
    /// The topics served (empty: every topic of the run with a sample type, and each loop's
    /// `stats/<loop>` and `params/<loop>`).
    #[serde(default)]
    pub topics: Vec<String>,
    /// How long a sample may wait in the server before it is sent [ms]: it wakes for the
    /// sample of its fastest topic due this long after the last it sent, and sends what came
    /// since (every sample; it reads with the recorder's deep buffer). 0: it wakes for every
    /// sample of its fastest topic.
    #[serde(default = "default_max_delay_ms")]
    pub max_delay_ms: f64,
    /// Before the loops start, how long the server waits for a client to subscribe [s] (0:
    /// it does not wait): a view from the first sample, in lockstep above all, where a
    /// whole mission may take less time than opening the connection.
    #[serde(default)]
    pub wait_for_client_s: f64,
    /// Messages queued per client before the oldest are dropped (Foxglove's SDK's policy):
    /// the most a slow client may lag. 4,096 is about a second of the default mission's
    /// topics; a lockstep run watched whole wants its whole subscribed topics.
    #[serde(default = "default_backlog")]
    pub backlog: usize,
}

fn default_backlog() -> usize {
    DEFAULT_BACKLOG
}

/// `backlog` unless told.
pub const DEFAULT_BACKLOG: usize = 4096;

/// The most `backlog` may be: a million messages of a few hundred bytes, per client.
pub const MAX_BACKLOG: usize = 1_000_000;

fn default_listen() -> String {
    DEFAULT_LISTEN.into()
}

fn default_host() -> String {
    MAIN_HOST.into()
}

fn default_max_delay_ms() -> f64 {
    10.0
}

impl FoxgloveConfig {
    /// The table's problems, each naming its field: `topics` are the run's, `hosts` the
    /// set's.
    pub fn problems(&self, topics: &[&str], loops: &[&str], hosts: &[&str]) -> Vec<String> {
        let mut p = vec![];
        if self.listen.parse::<SocketAddr>().is_err() {
            p.push(format!(
                "foxglove.listen: {:?} is not an address and port; give one such as {DEFAULT_LISTEN:?} (0.0.0.0:8765 to serve other machines, port 0 for any free one)",
                self.listen
            ));
        }
        if !hosts.contains(&self.host.as_str()) {
            p.push(format!(
                "foxglove.host: no host {:?} in this set; its hosts: {}",
                self.host,
                hosts.join(", ")
            ));
        }
        let side = |t: &str| {
            ["stats/", "params/"]
                .iter()
                .any(|s| t.strip_prefix(s).is_some_and(|l| loops.contains(&l)))
        };
        for (i, t) in self.topics.iter().enumerate() {
            if !topics.contains(&t.as_str()) && !side(t) {
                p.push(format!(
                    "foxglove.topics[{i}]: no topic {t:?} in this run; its topics: {}, and stats/<loop>, params/<loop> of each loop",
                    topics.join(", ")
                ));
            }
        }
        if !(self.max_delay_ms.is_finite()
            && (0.0..=MAX_DELAY_LIMIT_MS).contains(&self.max_delay_ms))
        {
            p.push(format!(
                "foxglove.max_delay_ms: {} is not a delay from 0 to {MAX_DELAY_LIMIT_MS} ms; give one such as 10 (0: a wake-up for every sample of the fastest topic)",
                self.max_delay_ms
            ));
        }
        if !(self.wait_for_client_s.is_finite()
            && (0.0..=MAX_WAIT_FOR_CLIENT_S).contains(&self.wait_for_client_s))
        {
            p.push(format!(
                "foxglove.wait_for_client_s: {} is not a wait from 0 to {MAX_WAIT_FOR_CLIENT_S} s (the supervisor gives a tool 20 s to be ready); give one such as 10, or 0 not to wait",
                self.wait_for_client_s
            ));
        }
        if !(1..=MAX_BACKLOG).contains(&self.backlog) {
            p.push(format!(
                "foxglove.backlog: {} is not a queue of 1 to {MAX_BACKLOG} messages; give one such as {DEFAULT_BACKLOG}",
                self.backlog
            ));
        }
        p
    }

    /// Whether topic `t` is served.
    pub fn serves(&self, t: &str) -> bool {
        self.topics.is_empty() || self.topics.iter().any(|x| x == t)
    }
}

/// The `[foxglove]` table of `set`, read: None without one, or why it does not read.
pub fn of(set: &LoopSet) -> Result<Option<FoxgloveConfig>, String> {
    set.tool("foxglove").map(read).transpose()
}

/// `set` with its `[foxglove]` table's `listen` at `addr` (the table added when it has
/// none): what `run --foxglove ADDR` does before the set is checked.
pub fn served_at(set: &mut LoopSet, addr: &str) {
    let t = set
        .tools
        .entry("foxglove".into())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if !t.is_table() {
        *t = toml::Value::Table(toml::Table::new());
    }
    if let Some(t) = t.as_table_mut() {
        t.insert("listen".into(), toml::Value::String(addr.into()));
    }
}

fn read(table: &toml::Value) -> Result<FoxgloveConfig, String> {
    flightloop_runtime::tool::read_table("foxglove", table)
}

fn check(table: &toml::Value, set: &LoopSet, topics: &[&str]) -> Vec<String> {
    let f = match read(table) {
        Ok(f) => f,
        Err(e) => return vec![e],
    };
    let loops: Vec<&str> = set.loops.iter().map(|l| l.name.as_str()).collect();
    let mut hosts = vec![MAIN_HOST];
    for h in set.loops.iter().filter_map(|l| l.host.as_deref()) {
        if !hosts.contains(&h) {
            hosts.push(h);
        }
    }
    f.problems(topics, &loops, &hosts)
}

/// The server, on the table's host only.
fn processes(table: &toml::Value, r: &Resolved) -> Vec<ToolProcess> {
    let Ok(f) = read(table) else {
        return vec![];
    };
    let host = r
        .set
        .loops
        .first()
        .map_or(MAIN_HOST, flightloop_runtime::split::host_of);
    if host != f.host {
        return vec![];
    }
    vec![ToolProcess {
        command: "foxglove-serve",
        args: vec![],
        summary_file: SUMMARY.into(),
        label: "foxglove".into(),
        report_key: "foxglove",
        part: None,
        lockstep_needs_it: false,
    }]
}

/// What the server served, in report.json's `foxglove`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct FoxgloveReport {
    /// The address it listened on as configured, and as bound (port 0 made concrete).
    pub listen: String,
    pub bound: String,
    /// The most clients connected at once, and how many connected in all.
    pub clients_at_once: u64,
    pub connections: u64,
    /// Per topic, how many times a client subscribed to it.
    pub subscribed: BTreeMap<String, u64>,
    /// Per topic: the samples it read, and those it never read (overwritten in its buffer
    /// before it came, from the publishers' sequence numbers).
    pub topics: BTreeMap<String, ServedTopic>,
    /// Real time: how long after its stamp a sample was handed to the server's clients
    /// [us] (p50, p99, max), over the samples of the fastest topic.
    pub delay_us: Option<[f64; 3]>,
    /// How long it waited for a client before the loops started [s] (`wait_for_client_s`).
    pub waited_s: f64,
    /// How often it woke.
    pub wakeups: u64,
    pub cpu_s: f64,
    pub problems: Vec<String>,
}

/// One served topic.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct ServedTopic {
    /// Its sample type.
    pub msg: String,
    pub received: u64,
    pub missed: u64,
}

/// The server's summary in a run's report, read.
pub fn server_in(report: &flightloop_runtime::report::Report) -> Option<FoxgloveReport> {
    FoxgloveReport::deserialize(report.tools.get("foxglove")?).ok()
}

fn render(_: &str, value: &serde_json::Value) -> String {
    let mut s = String::new();
    let f = match FoxgloveReport::deserialize(value) {
        Ok(f) => f,
        Err(e) => return format!("\n## Foxglove\n\nIts summary does not read: {e}.\n"),
    };
    let _ = writeln!(s, "\n## Foxglove\n");
    if f.bound.is_empty() {
        let why = match f.problems.is_empty() {
            true => "it never bound its address".to_string(),
            false => f.problems.join("; "),
        };
        let _ = writeln!(s, "No server ran: {why}.");
        return s;
    }
    let received: u64 = f.topics.values().map(|t| t.received).sum();
    let missed: u64 = f.topics.values().map(|t| t.missed).sum();
    let _ = writeln!(
        s,
        "Served at ws://{} ({} topics; {} connections, at most {} at once): {received} samples read, {missed} overwritten before it read them; {} wake-ups, {:.2} s CPU.",
        f.bound,
        f.topics.len(),
        f.connections,
        f.clients_at_once,
        f.wakeups,
        f.cpu_s
    );
    if f.waited_s > 0.0 {
        let _ = writeln!(
            s,
            "\nIt waited {:.1} s for a client before the loops started.",
            f.waited_s
        );
    }
    if !f.subscribed.is_empty() {
        let subs: Vec<String> = f
            .subscribed
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect();
        let _ = writeln!(s, "\nSubscriptions: {}.", subs.join(", "));
    }
    if let Some([p50, p99, max]) = f.delay_us {
        let _ = writeln!(
            s,
            "\nFrom a sample's stamp to its clients: p50 {p50:.0} us, p99 {p99:.0} us, max {max:.0} us."
        );
    }
    for p in &f.problems {
        let _ = writeln!(s, "\n- {p}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(text: &str) -> FoxgloveConfig {
        read(&toml::from_str::<toml::Value>(text).unwrap()).unwrap()
    }

    #[test]
    fn an_empty_table_serves_every_topic_at_foxgloves_port_on_main() {
        let f = cfg("");
        assert_eq!(f.listen, "127.0.0.1:8765");
        assert_eq!(f.host, "main");
        assert_eq!((f.max_delay_ms, f.wait_for_client_s), (10.0, 0.0));
        assert_eq!(f.backlog, 4096);
        assert!(f.serves("state") && f.serves("stats/attitude"));
        assert!(f.problems(&["state"], &["plant"], &["main"]).is_empty());
    }

    #[test]
    fn each_bad_field_is_named_with_its_fix() {
        let f = cfg(
            "listen = \"localhost\"\nhost = \"ground\"\ntopics = [\"state\", \"stats/plant\", \"stat\"]\nmax_delay_ms = 5000\nwait_for_client_s = 20\nbacklog = 0",
        );
        let p = f.problems(&["state", "sensors"], &["plant"], &["main", "companion"]);
        assert_eq!(p.len(), 6, "{p:?}");
        assert!(p[0].starts_with("foxglove.listen: \"localhost\" is not an address and port; give one such as \"127.0.0.1:8765\""), "{}", p[0]);
        assert!(
            p[1].starts_with(
                "foxglove.host: no host \"ground\" in this set; its hosts: main, companion"
            ),
            "{}",
            p[1]
        );
        assert!(
            p[2].starts_with(
                "foxglove.topics[2]: no topic \"stat\" in this run; its topics: state, sensors"
            ),
            "{}",
            p[2]
        );
        assert!(
            p[3].starts_with("foxglove.max_delay_ms: 5000 is not a delay from 0 to 1000 ms"),
            "{}",
            p[3]
        );
        assert!(
            p[4].starts_with("foxglove.wait_for_client_s: 20 is not a wait from 0 to 15 s"),
            "{}",
            p[4]
        );
        assert!(
            p[5].starts_with("foxglove.backlog: 0 is not a queue of 1 to 1000000 messages"),
            "{}",
            p[5]
        );
        assert!(f.serves("stats/plant") && !f.serves("sensors"));
        let typo = read(&toml::from_str::<toml::Value>("lisen = \"x\"").unwrap()).unwrap_err();
        assert!(
            typo.starts_with("foxglove: unknown field `lisen`"),
            "{typo}"
        );
        assert!(
            typo.ends_with("docs/foxglove.md lists the table's fields"),
            "{typo}"
        );
    }

    #[test]
    fn run_foxglove_adds_the_table_or_sets_its_address() {
        let mut set: LoopSet = toml::from_str(
            "[run]\nname = \"t\"\nduration_s = 1.0\n[[loop]]\nname = \"a\"\nkind = \"synthetic\"\nrate_hz = 10\n",
        )
        .unwrap();
        served_at(&mut set, "127.0.0.1:9000");
        assert_eq!(of(&set).unwrap().unwrap().listen, "127.0.0.1:9000");
        set.tools.insert(
            "foxglove".into(),
            toml::from_str("topics = [\"state\"]\nlisten = \"0.0.0.0:1\"").unwrap(),
        );
        served_at(&mut set, "127.0.0.1:9001");
        let f = of(&set).unwrap().unwrap();
        assert_eq!((f.listen.as_str(), f.topics.len()), ("127.0.0.1:9001", 1));
    }

    #[test]
    fn the_server_runs_on_the_tables_host_only() {
        // This host's set (a split run's loops are its own host's): its first loop's host.
        let on = |host: Option<&str>| {
            let h = host.map_or(String::new(), |h| format!("host = \"{h}\"\n"));
            let set: LoopSet = toml::from_str(&format!(
                "[run]\nname = \"t\"\nduration_s = 1.0\n[[loop]]\nname = \"a\"\nkind = \"synthetic\"\nrate_hz = 10\n{h}"
            ))
            .unwrap();
            Resolved {
                set,
                topics: BTreeMap::new(),
                remote_loops: 0,
            }
        };
        let main: toml::Value = toml::from_str("").unwrap();
        let companion: toml::Value = toml::from_str("host = \"companion\"").unwrap();
        let p = processes(&main, &on(None));
        assert_eq!(p.len(), 1);
        assert_eq!(
            (
                p[0].command,
                p[0].summary_file.as_str(),
                p[0].lockstep_needs_it
            ),
            ("foxglove-serve", "foxglove.json", false)
        );
        assert!(processes(&main, &on(Some("companion"))).is_empty());
        assert_eq!(processes(&companion, &on(Some("companion"))).len(), 1);
        assert!(processes(&companion, &on(None)).is_empty());
        let bad: toml::Value = toml::from_str("lisen = 1").unwrap();
        assert!(
            processes(&bad, &on(None)).is_empty(),
            "a table that does not read"
        );
    }

    #[test]
    fn the_report_says_where_it_served_or_why_it_did_not() {
        let mut f = FoxgloveReport {
            listen: "127.0.0.1:0".into(),
            bound: "127.0.0.1:40001".into(),
            clients_at_once: 1,
            connections: 2,
            delay_us: Some([800.0, 2100.0, 9000.0]),
            ..FoxgloveReport::default()
        };
        f.topics.insert(
            "state".into(),
            ServedTopic {
                msg: "VehicleState".into(),
                received: 900,
                missed: 3,
            },
        );
        let s = render("foxglove", &serde_json::to_value(&f).unwrap());
        assert!(s.contains("Served at ws://127.0.0.1:40001 (1 topics; 2 connections, at most 1 at once): 900 samples read, 3 overwritten"), "{s}");
        assert!(s.contains("p50 800 us, p99 2100 us"), "{s}");
        f.bound.clear();
        f.problems = vec!["foxglove.listen: cannot bind 127.0.0.1:80".into()];
        let s = render("foxglove", &serde_json::to_value(&f).unwrap());
        assert!(
            s.contains("No server ran: foxglove.listen: cannot bind 127.0.0.1:80."),
            "{s}"
        );
    }
}
