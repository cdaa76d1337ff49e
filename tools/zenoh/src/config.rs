//! `[zenoh]`: the topics that cross hosts, through one bridge per host (`flightloop
//! zenoh-bridge`, a process the supervisor starts) under the key
//! `flightloop/<vehicle>/<topic>`. The runtime keeps the table raw (it knows only that a set
//! on several hosts needs one, and each loop's host: `hosts`, `split`); this is the table,
//! its checks (through the tool table this crate registers, [`table`]) and what a bridge
//! reports at the end.

use flightloop_runtime::config::{LoopSet, Resolved};
use flightloop_runtime::hosts::{host_names, valid_name, MAIN_HOST};
use flightloop_runtime::split::{self, Split};
use flightloop_runtime::tool::{ToolProcess, ToolTable};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The bridge's summary file in the run directory.
pub const SUMMARY: &str = "zenoh.json";

/// The tool of `[zenoh]`: the runtime checks the table with it, starts this host's bridge
/// before the loops when anything crosses its border (in lockstep a bridge that cannot
/// start stops the run), and renders the bridge's summary (`zenoh` in report.json).
pub fn table() -> ToolTable {
    ToolTable {
        key: "zenoh",
        what: "the Zenoh bridge",
        check,
        extra_subscribers: |_| 0,
        processes,
        report_keys: &["zenoh"],
        render,
    }
}

/// The `[zenoh]` table of `set`, read: None without one, or why it does not read, naming
/// the field.
pub fn of(set: &LoopSet) -> Result<Option<ZenohConfig>, String> {
    set.tool("zenoh").map(read).transpose()
}

fn read(table: &toml::Value) -> Result<ZenohConfig, String> {
    flightloop_runtime::tool::read_table("zenoh", table)
}

/// The bridge's summary in a run's report, read.
pub fn bridge_in(report: &flightloop_runtime::report::Report) -> Option<ZenohReport> {
    ZenohReport::deserialize(report.tools.get("zenoh")?).ok()
}

/// What this host exports and imports (`Split::of` with the table's `export`).
pub fn split_of(r: &Resolved, z: &ZenohConfig, host: &str) -> Split {
    Split::of(r, host, &z.export)
}

fn check(table: &toml::Value, set: &LoopSet, topics: &[&str]) -> Vec<String> {
    let z = match read(table) {
        Ok(z) => z,
        Err(e) => return vec![e],
    };
    let mut p = table_problems(&z, &host_names(&split::loop_hosts(set)));
    for (i, t) in z.export.iter().enumerate() {
        if !topics.contains(&t.as_str()) {
            let mut known = topics.to_vec();
            known.sort();
            p.push(format!(
                "zenoh.export[{i}]: {t:?}: no loop publishes or reads it; its topics: {}",
                known.join(", ")
            ));
        }
    }
    p
}

/// This host's bridge (the host of the set's first loop: the supervisor's set is its own
/// host's), when anything crosses its border.
fn processes(table: &toml::Value, r: &Resolved) -> Vec<ToolProcess> {
    let Ok(z) = read(table) else {
        return vec![];
    };
    let host = r.set.loops.first().map_or(MAIN_HOST, split::host_of);
    if split_of(r, &z, host).is_empty() {
        return vec![];
    }
    vec![ToolProcess {
        command: "zenoh-bridge",
        args: vec!["--host".into(), host.into()],
        summary_file: SUMMARY.into(),
        label: "zenoh".into(),
        report_key: "zenoh",
        part: None,
        lockstep_needs_it: true,
    }]
}

fn render(_: &str, value: &serde_json::Value) -> String {
    let mut s = String::new();
    match ZenohReport::deserialize(value) {
        Ok(z) => bridge_section(&mut s, &z),
        Err(e) => _ = writeln!(s, "\n## Zenoh\n\nIts summary does not read: {e}."),
    }
    s
}

/// `[zenoh]` of a loop set.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ZenohConfig {
    /// The vehicle's name in the keys (`flightloop/<vehicle>/<topic>`): letters, digits,
    /// `-` and `_`.
    #[serde(default = "default_vehicle")]
    pub vehicle: String,
    /// Each host's Zenoh endpoints: where its bridge listens and which it connects to
    /// (`tcp/127.0.0.1:7447`). A host that is not named listens and connects nowhere (and
    /// finds no peer).
    #[serde(default)]
    pub hosts: BTreeMap<String, HostEndpoints>,
    /// Topics of this host published to Zenoh as well, for a monitor or another vehicle,
    /// though no loop of another host reads them.
    #[serde(default)]
    pub export: Vec<String>,
    /// Samples a bridge holds between Zenoh and iceoryx2 before it drops the newest (each
    /// drop counted).
    #[serde(default = "default_queue")]
    pub queue: usize,
    /// The other vehicles of a run that flies several: a topic named `<v>/<topic>` with `v`
    /// listed here goes under `flightloop/<v>/<topic>` (every other topic under `vehicle`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub vehicles: Vec<String>,
    /// `[zenoh.tls]`: the bridges speak QUIC or TLS with mutual certificates (`quic/IP:PORT`
    /// or `tls/IP:PORT` endpoints; QUIC is the sound one, see `tls_link_warning`) and
    /// Zenoh's access control admits each host's writes only on the topics
    /// the others read from it. Required when a bridge listens beyond loopback.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tls: Option<TlsConfig>,
}

/// `[zenoh.tls]`: the certificate authority that signed every host's certificate.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// PEM file of the CA (paths relative to the directory `flightloop run` starts in).
    pub ca: String,
    /// `[zenoh.tls.monitors.<name>]`: stations that may only read what the hosts export
    /// (`flightloop top --zenoh ... --config FILE --as <name>`), by their certificates'
    /// common names; they may write nothing.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub monitors: BTreeMap<String, Monitor>,
}

/// A monitor's certificate (common name: its name) and private key, PEM files.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Monitor {
    pub cert: String,
    pub key: String,
}

impl ZenohConfig {
    /// The Zenoh key of `topic`: `flightloop/<v>/<rest>` for a topic `<v>/<rest>` of another
    /// vehicle `v` of `vehicles`, else `flightloop/<vehicle>/<topic>`.
    pub fn key_of(&self, topic: &str) -> String {
        match topic.split_once('/') {
            Some((v, rest)) if self.vehicles.iter().any(|x| x == v) => {
                format!("flightloop/{v}/{rest}")
            }
            _ => format!("flightloop/{}/{topic}", self.vehicle),
        }
    }

    /// Every vehicle of the run: `vehicle`, then `vehicles`.
    pub fn all_vehicles(&self) -> Vec<&str> {
        std::iter::once(self.vehicle.as_str())
            .chain(self.vehicles.iter().map(String::as_str))
            .collect()
    }
}

/// Where one host's bridge listens and what it connects to.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HostEndpoints {
    #[serde(default)]
    pub listen: Vec<String>,
    #[serde(default)]
    pub connect: Vec<String>,
    /// With `[zenoh.tls]`: this host's certificate (PEM; its common name is the host's
    /// name, which the others' access control admits) and its private key.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cert: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
}

fn default_vehicle() -> String {
    "vehicle".into()
}

fn default_queue() -> usize {
    256
}

/// What this host's Zenoh bridge sent, delivered and refused, and the other hosts' clocks.
fn bridge_section(s: &mut String, z: &ZenohReport) {
    let _ = writeln!(
        s,
        "\n## Zenoh\n\nHost {} (session {}), {:.2} s of the bridge's CPU time; queue drops {}.\n",
        z.host, z.zid, z.cpu_s, z.dropped
    );
    for (t, n) in &z.exported {
        let _ = writeln!(s, "- sent {t}: {n} samples");
    }
    for (t, i) in &z.imported {
        let lat = match i.latency_us {
            Some([p50, p99, max]) => {
                format!(
                    "; publication to delivery p50 {p50:.0} us, p99 {p99:.0} us, max {max:.0} us"
                )
            }
            None => String::new(),
        };
        let _ = writeln!(
            s,
            "- received {t} from {} on {}: {} samples{lat}",
            i.from_loop, i.host, i.delivered
        );
    }
    for (h, c) in &z.clocks {
        let _ = writeln!(
            s,
            "- clock of {h}: {:+.1} us against this host's, within {:.1} us ({} round trips)",
            c.offset_ns as f64 / 1e3,
            c.rtt_ns as f64 / 2e3,
            c.samples
        );
    }
    if let Some(l) = &z.lockstep {
        let _ = writeln!(
            s,
            "- lockstep: ticks sent {} / delivered {}, acknowledgements sent {} / delivered {}; held for their samples {}, let go without them {}; lost samples asked again {}, put again {}; {:.2} s until every host was at its start barrier",
            l.ticks_sent, l.ticks_delivered, l.acks_sent, l.acks_delivered, l.held, l.unmatched, l.repairs_asked, l.samples_resent, l.barrier_wait_s
        );
    }
    if !z.refused.is_empty() {
        let list: Vec<String> = z.refused.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let _ = writeln!(s, "- refused: {}", list.join(", "));
    }
    for (what, denied) in [("writes", &z.denied), ("other messages", &z.denied_other)] {
        if !denied.is_empty() {
            let list: Vec<String> = denied.iter().map(|(k, v)| format!("{k} {v}")).collect();
            let _ = writeln!(
                s,
                "- denied by Zenoh's access control, {what} by the sender's certificate: {}",
                list.join(", ")
            );
        }
    }
    for p in &z.problems {
        let _ = writeln!(s, "- problem: {p}");
    }
}

/// Problems of `[zenoh]` for a set whose loops run on `names` hosts, each naming its field
/// and the fix.
fn table_problems(z: &ZenohConfig, names: &[String]) -> Vec<String> {
    let mut p = vec![];
    if !valid_name(&z.vehicle) {
        p.push(format!(
            "zenoh.vehicle: {:?}; give letters, digits, '-' and '_' (it is a key segment)",
            z.vehicle
        ));
    }
    for (i, v) in z.vehicles.iter().enumerate() {
        if !valid_name(v) {
            p.push(format!(
                "zenoh.vehicles[{i}]: {v:?}; give letters, digits, '-' and '_' (it is a key segment)"
            ));
        } else if z
            .all_vehicles()
            .iter()
            .filter(|x| **x == v.as_str())
            .count()
            > 1
        {
            p.push(format!(
                "zenoh.vehicles[{i}]: {v:?} is named twice (vehicle and vehicles); give each vehicle its own name"
            ));
        }
    }
    if z.queue == 0 || z.queue > 65_536 {
        p.push(format!("zenoh.queue: {}; give 1..65536 samples", z.queue));
    }
    for (h, e) in &z.hosts {
        p.extend(host_problems(z, h, e, names));
    }
    // Every host of the set has its endpoints (a bridge without any reaches nobody), and no
    // two bridges listen on one address (the second cannot bind it).
    for h in names {
        if !z.hosts.contains_key(h) {
            p.push(format!(
                "zenoh.hosts.{h}: missing: host {h:?} runs loops of the set; give its bridge's endpoints, e.g. [zenoh.hosts.{h}] listen = [\"tcp/127.0.0.1:7447\"]"
            ));
        }
    }
    let mut listened: BTreeMap<&str, &str> = BTreeMap::new();
    for (h, e) in &z.hosts {
        if e.listen.is_empty() && e.connect.is_empty() {
            p.push(format!(
                "zenoh.hosts.{h}: no endpoints: give listen (where its bridge accepts the others) or connect (a bridge it reaches), or both"
            ));
        }
        for ep in &e.listen {
            if let Some(other) = listened.insert(ep, h) {
                p.push(format!(
                    "zenoh.hosts.{h}.listen: {ep:?} is host {other:?}'s too: the second bridge could not bind it; give each host its own port"
                ));
            }
        }
    }
    p.extend(tls_problems(z, names));
    p
}

/// Problems of `[zenoh.hosts.<h>]`: a host of the set (`names`), its endpoints, and its
/// certificate and key exactly when `[zenoh.tls]` is there.
fn host_problems(z: &ZenohConfig, h: &str, e: &HostEndpoints, names: &[String]) -> Vec<String> {
    let mut p = vec![];
    if !names.iter().any(|n| n == h) {
        p.push(format!(
            "zenoh.hosts.{h}: no loop runs on {h:?}; its hosts: {}",
            names.join(", ")
        ));
    }
    let tls = z.tls.is_some();
    for (field, list) in [("listen", &e.listen), ("connect", &e.connect)] {
        for ep in list {
            if let Err(why) = endpoint_problem(ep, tls, field == "listen") {
                p.push(format!("zenoh.hosts.{h}.{field}: {ep:?}: {why}"));
            }
        }
    }
    if tls {
        for (field, file) in [("cert", &e.cert), ("key", &e.key)] {
            match file {
                None => p.push(format!(
                    "zenoh.hosts.{h}.{field}: with [zenoh.tls] every host needs its certificate and key (PEM; the certificate's common name {h:?})"
                )),
                Some(f) if !std::path::Path::new(f).is_file() => {
                    p.push(format!("zenoh.hosts.{h}.{field}: no file {f:?}"))
                }
                Some(_) => {}
            }
        }
    } else if e.cert.is_some() || e.key.is_some() {
        p.push(format!(
            "zenoh.hosts.{h}: cert and key are for TLS; add [zenoh.tls] with the CA (ca = \"ca.pem\")"
        ));
    }
    p
}

/// Problems of `[zenoh.tls]`: its CA file, and a host table for every host of the set.
fn tls_problems(z: &ZenohConfig, names: &[String]) -> Vec<String> {
    let Some(t) = &z.tls else {
        return vec![];
    };
    let mut p = vec![];
    if !std::path::Path::new(&t.ca).is_file() {
        p.push(format!("zenoh.tls.ca: no file {:?}", t.ca));
    }
    for h in names {
        if !z.hosts.contains_key(h) {
            p.push(format!(
                "zenoh.hosts.{h}: with [zenoh.tls] every host needs its certificate and key; add the table"
            ));
        }
    }
    for (m, files) in &t.monitors {
        if !valid_name(m) || names.contains(m) {
            p.push(format!(
                "zenoh.tls.monitors.{m}: a monitor is named by letters, digits, - and _, and is none of the hosts ({})",
                names.join(", ")
            ));
        }
        for (field, f) in [("cert", &files.cert), ("key", &files.key)] {
            if !std::path::Path::new(f).is_file() {
                p.push(format!("zenoh.tls.monitors.{m}.{field}: no file {f:?}"));
            }
        }
    }
    p
}

/// What a run whose host `h` has a `tls/` endpoint must be told: Zenoh 1.10's TLS link
/// reads and writes one rustls stream from two tasks at once (eclipse-zenoh/zenoh#2557).
/// Under traffic both ways the link then fails ("handshake not complete") and reopens,
/// losing what was in flight, and here it crashed a bridge with SIGILL in 3 of 9 real-time
/// runs. QUIC takes the same certificates and access control and has neither fault.
pub fn tls_link_warning(z: &ZenohConfig, h: &str) -> Option<String> {
    let e = z.hosts.get(h)?;
    let tls: Vec<&String> = e
        .listen
        .iter()
        .chain(&e.connect)
        .filter(|ep| ep.starts_with("tls/"))
        .collect();
    let first = tls.first()?;
    Some(format!(
        "zenoh.hosts.{h}: {first:?} is Zenoh's TLS link, which can lose samples and crash the bridge under traffic both ways (eclipse-zenoh/zenoh#2557); quic/{} takes the same [zenoh.tls] certificates",
        first.trim_start_matches("tls/")
    ))
}

/// Why `ep` is not a Zenoh endpoint flightloop's bridge can use: `tcp/IP:PORT`, or with
/// `[zenoh.tls]` (`tls`) `quic/IP:PORT` or `tls/IP:PORT` (both with the table's
/// certificates), which a bridge listening beyond loopback must use (`listen`).
fn endpoint_problem(ep: &str, tls: bool, listen: bool) -> Result<(), String> {
    let schemes: &[&str] = if tls { &["quic", "tls"] } else { &["tcp"] };
    let Some((scheme, addr)) = schemes
        .iter()
        .find_map(|s| Some((*s, ep.strip_prefix(&format!("{s}/"))?)))
    else {
        return Err(match tls {
            true => "give quic/IP:PORT (or tls/IP:PORT): with [zenoh.tls] the bridges speak QUIC or TLS with the table's certificates".into(),
            false => "give tcp/IP:PORT (or quic/IP:PORT with [zenoh.tls])".into(),
        });
    };
    let Some((h, _)) = addr
        .rsplit_once(':')
        .filter(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok_and(|p| p != 0))
    else {
        return Err(format!(
            "give {scheme}/IP:PORT with a port 1..65535 (the other hosts connect to it), e.g. {scheme}/127.0.0.1:7447"
        ));
    };
    let loopback = h
        .trim_start_matches('[')
        .trim_end_matches(']')
        .parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_loopback())
        || h == "localhost";
    if listen && !tls && !loopback {
        return Err(format!(
            "{h} is beyond loopback: a bridge listening there admits any peer that can reach it; add [zenoh.tls] (a CA, each host's certificate and key) and listen on quic/{addr}, or listen on 127.0.0.1"
        ));
    }
    Ok(())
}

/// A bridge's summary (`zenoh.json`, the report's *Zenoh* section).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ZenohReport {
    pub host: String,
    /// Zenoh's id of this bridge's session.
    pub zid: String,
    /// Per topic sent to Zenoh: samples.
    pub exported: BTreeMap<String, u64>,
    /// Per remote input: what came and what happened to it.
    pub imported: BTreeMap<String, ImportStats>,
    /// Samples the queue between Zenoh and iceoryx2 had no room for.
    pub dropped: u64,
    /// Samples refused, by reason (not_a_remote_input, wrong_size, bad_checksum,
    /// wrong_source, old_sequence).
    pub refused: BTreeMap<String, u64>,
    /// With `[zenoh.tls]`: writes (puts, deletes) Zenoh's access control denied before they
    /// reached the bridge, by the sender's certificate common name (a session of the CA
    /// whose name is no host's, a monitor's put, a host's put on a key this host takes from
    /// no one).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub denied: BTreeMap<String, u64>,
    /// With `[zenoh.tls]`: the other messages it denied (declarations, interests, queries,
    /// replies: Zenoh's own traffic, not samples), by "<certificate> <kind>".
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub denied_other: BTreeMap<String, u64>,
    /// The other hosts' clocks (CLOCK_MONOTONIC) against this one's.
    pub clocks: BTreeMap<String, ClockEstimate>,
    /// The bridge's own CPU time [s] (user + system).
    pub cpu_s: f64,
    pub problems: Vec<String>,
    /// In lockstep: the ticks and acknowledgements it carried.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lockstep: Option<LockstepLink>,
}

/// The lockstep protocol through one host's bridge (`node::lockstep`): the master's ticks
/// for the remote followers and their acknowledgements back.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct LockstepLink {
    /// Ticks read here (the master's) and put on Zenoh.
    pub ticks_sent: u64,
    /// Ticks from Zenoh published here for this host's followers.
    pub ticks_delivered: u64,
    /// Acknowledgements of this host's followers put on Zenoh.
    pub acks_sent: u64,
    /// Acknowledgements from Zenoh published here for the master.
    pub acks_delivered: u64,
    /// Ticks and acknowledgements that came before a sample they follow, held until it came
    /// (a tick follows the states the master published before it; an acknowledgement, the
    /// outputs of the step it acknowledges).
    pub held: u64,
    /// Held ones let go after `HOLD_LIMIT` without the samples they follow (simulated time
    /// then goes on without them; the run is no longer reproducible).
    pub unmatched: u64,
    /// Requests put for the samples a held one still lacked after `REPAIR_AFTER` (lost when
    /// Zenoh's link to that host closed and opened again: its reliability is per link), and
    /// the samples this host put again on the other hosts' requests.
    #[serde(default)]
    pub repairs_asked: u64,
    #[serde(default)]
    pub samples_resent: u64,
    /// Wall-clock seconds from the bridge's start until every host's loops were at their
    /// start barrier.
    pub barrier_wait_s: f64,
}

/// One remote input at a bridge.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ImportStats {
    /// The loop (on another host) whose samples are admitted.
    pub from_loop: String,
    pub host: String,
    /// Samples published on iceoryx2 here.
    pub delivered: u64,
    /// Before the first clock estimate: delivered with their stamps as they came.
    pub before_clock: u64,
    /// Remote publication to local delivery, on this host's clock [us]: p50, p99, max.
    pub latency_us: Option<[f64; 3]>,
}

/// Another host's clock, estimated from the round trip with the least delay (NTP's filter):
/// `offset_ns` is its clock minus this one's; the estimate is within `rtt_ns` / 2.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct ClockEstimate {
    pub offset_ns: i64,
    pub rtt_ns: u64,
    pub samples: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_tcp_addresses_and_tls_beyond_loopback() {
        let tcp = |ep: &str, listen: bool| endpoint_problem(ep, false, listen);
        assert!(tcp("tcp/127.0.0.1:7447", true).is_ok());
        assert!(tcp("tcp/[::1]:7447", true).is_ok());
        assert!(tcp("udp/127.0.0.1:7447", false).is_err());
        assert!(tcp("tcp/127.0.0.1", false).is_err());
        assert!(tcp("tcp/:7447", false).is_err());
        // Listening beyond loopback takes TLS; connecting there is the listener's choice.
        let e = tcp("tcp/192.168.1.10:7447", true).unwrap_err();
        assert!(e.contains("192.168.1.10 is beyond loopback"), "{e}");
        assert!(tcp("tcp/192.168.1.10:7447", false).is_ok());
        // With [zenoh.tls]: QUIC or TLS, and nothing else.
        let tls = |ep: &str| endpoint_problem(ep, true, true);
        assert!(tls("quic/192.168.1.10:7447").is_ok());
        assert!(tls("tls/192.168.1.10:7447").is_ok());
        assert!(tls("quic/192.168.1.10").is_err());
        let e = tls("tcp/127.0.0.1:7447").unwrap_err();
        assert!(e.contains("give quic/IP:PORT"), "{e}");
        assert!(endpoint_problem("tls/127.0.0.1:7447", false, true).is_err());
        assert!(endpoint_problem("quic/127.0.0.1:7447", false, true).is_err());
    }

    #[test]
    fn a_host_on_zenohs_tls_link_is_warned_and_one_on_quic_is_not() {
        let mut z: ZenohConfig = toml::from_str("[hosts.main]\nlisten = [\"quic/10.0.0.1:7447\"]\n[hosts.companion]\nconnect = [\"quic/10.0.0.1:7447\", \"tls/10.0.0.1:7448\"]\n").unwrap();
        assert_eq!(tls_link_warning(&z, "main"), None);
        let w = tls_link_warning(&z, "companion").unwrap();
        assert!(
            w.starts_with("zenoh.hosts.companion: \"tls/10.0.0.1:7448\""),
            "{w}"
        );
        assert!(
            w.contains("zenoh#2557") && w.contains("quic/10.0.0.1:7448"),
            "{w}"
        );
        z.hosts.get_mut("main").unwrap().listen = vec!["tls/10.0.0.1:7447".into()];
        assert!(tls_link_warning(&z, "main").is_some());
        assert_eq!(tls_link_warning(&z, "nowhere"), None);
    }

    #[test]
    fn a_topic_of_another_vehicle_goes_under_that_vehicles_key() {
        let z = ZenohConfig {
            vehicle: "a".into(),
            hosts: BTreeMap::new(),
            export: vec![],
            queue: 1,
            vehicles: vec!["b".into()],
            tls: None,
        };
        assert_eq!(z.key_of("state"), "flightloop/a/state");
        assert_eq!(z.key_of("b/state"), "flightloop/b/state");
        assert_eq!(z.key_of("b/cmd/actuators"), "flightloop/b/cmd/actuators");
        // A prefix that is no vehicle of the run stays part of the topic.
        assert_eq!(z.key_of("cmd/actuators"), "flightloop/a/cmd/actuators");
        assert_eq!(z.all_vehicles(), ["a", "b"]);
        let twice = ZenohConfig {
            vehicles: vec!["b".into(), "a".into(), "b c".into()],
            ..z
        };
        let p = table_problems(&twice, &["main".to_string()]);
        assert!(
            p.iter()
                .any(|x| x.contains("zenoh.vehicles[1]: \"a\" is named twice")),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|x| x.contains("zenoh.vehicles[2]: \"b c\"; give letters")),
            "{p:?}"
        );
    }
}
