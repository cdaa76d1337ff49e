//! `[zenoh]` and `[[loop]] host`: one loop set over several computers. The hard-rate loops
//! stay on iceoryx2 within a host; the topics that cross hosts go over Zenoh, through one
//! bridge process per host (`flightloop zenoh-bridge`, a process of the `flightloop` binary)
//! under the key `flightloop/<vehicle>/<topic>`. This is the configuration, the split of a
//! loop set into hosts, and what a bridge reports at the end.

use crate::config::{LoopSet, Resolved};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The host of a loop without `host` (and of `flightloop run` without `--host`).
pub const MAIN_HOST: &str = "main";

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
}

/// Where one host's bridge listens and what it connects to.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HostEndpoints {
    #[serde(default)]
    pub listen: Vec<String>,
    #[serde(default)]
    pub connect: Vec<String>,
}

fn default_vehicle() -> String {
    "vehicle".into()
}

fn default_queue() -> usize {
    256
}

/// The host loop `l` runs on.
pub fn host_of(l: &crate::config::LoopConfig) -> &str {
    l.host.as_deref().unwrap_or(MAIN_HOST)
}

/// Every host a loop set names, `main` first when a loop runs there.
pub fn hosts(set: &LoopSet) -> Vec<String> {
    let mut h: Vec<String> = vec![];
    for l in &set.loops {
        let n = host_of(l).to_string();
        if !h.contains(&n) {
            h.push(n);
        }
    }
    h.sort_by_key(|n| (n != MAIN_HOST, n.clone()));
    h
}

/// What crosses a host's border: the topics it sends to Zenoh and those it takes from it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Split {
    pub host: String,
    /// Published by a loop of this host, read on another (or named in `export`).
    pub exports: Vec<String>,
    /// Read by a loop of this host, published on another: the remote inputs, with the loop
    /// that publishes each (the only source a bridge admits on it).
    pub imports: Vec<(String, String)>,
}

impl Split {
    /// The split of `r` for `host`.
    pub fn of(r: &Resolved, host: &str) -> Split {
        let here = |loop_name: &str| r.loop_named(loop_name).is_some_and(|l| host_of(l) == host);
        let mut s = Split {
            host: host.to_string(),
            ..Split::default()
        };
        let exported = r.set.zenoh.as_ref().map_or(&[][..], |z| &z.export[..]);
        for t in r.topics.values() {
            let pub_here = t.publishers.iter().any(|(l, _)| here(l));
            let pub_away = t.publishers.iter().find(|(l, _)| !here(l));
            let sub_here = t.subscribers.iter().any(|(l, _)| here(l));
            let sub_away = t.subscribers.iter().any(|(l, _)| !here(l));
            if pub_here && (sub_away || exported.contains(&t.name)) {
                s.exports.push(t.name.clone());
            }
            if let (Some((p, _)), true, false) = (pub_away, sub_here, pub_here) {
                s.imports.push((t.name.clone(), p.clone()));
            }
        }
        s
    }

    /// True when nothing crosses the border.
    pub fn is_empty(&self) -> bool {
        self.exports.is_empty() && self.imports.is_empty()
    }
}

/// The loop set as host `host` runs it: its own loops only (the topics keep every
/// publisher and subscriber, so rates, ages and types are those of the whole set). Err names
/// the hosts there are.
pub fn on_host(r: &Resolved, host: &str) -> Result<Resolved, String> {
    let all = hosts(&r.set);
    if !all.iter().any(|h| h == host) {
        return Err(format!(
            "--host {host:?}: no loop of the set runs there; its hosts: {} (a loop without `host` runs on {MAIN_HOST:?})",
            all.join(", ")
        ));
    }
    let mut v = r.clone();
    v.set.loops.retain(|l| host_of(l) == host);
    v.remote_loops += r.set.loops.len() - v.set.loops.len();
    Ok(v)
}

/// Problems of a set's hosts and `[zenoh]` table, each naming its field and the fix.
pub fn problems(set: &LoopSet) -> Vec<String> {
    let mut p = vec![];
    let names = hosts(set);
    for (i, l) in set.loops.iter().enumerate() {
        if let Some(h) = &l.host {
            if !valid_name(h) {
                p.push(format!(
                    "loop[{i}] {:?}.host: {h:?}; give letters, digits, '-' and '_'",
                    l.name
                ));
            }
        }
    }
    let Some(z) = &set.zenoh else {
        if names.len() > 1 {
            p.push(format!(
                "loop set: its loops run on {} hosts ({}), which only a [zenoh] table connects; add one (see README, \"Two computers\")",
                names.len(),
                names.join(", ")
            ));
        }
        return p;
    };
    if !valid_name(&z.vehicle) {
        p.push(format!(
            "zenoh.vehicle: {:?}; give letters, digits, '-' and '_' (it is a key segment)",
            z.vehicle
        ));
    }
    if z.queue == 0 || z.queue > 65_536 {
        p.push(format!("zenoh.queue: {}; give 1..65536 samples", z.queue));
    }
    for (h, e) in &z.hosts {
        if !names.contains(h) {
            p.push(format!(
                "zenoh.hosts.{h}: no loop runs on {h:?}; its hosts: {}",
                names.join(", ")
            ));
        }
        for (field, list) in [("listen", &e.listen), ("connect", &e.connect)] {
            for ep in list {
                if let Err(why) = endpoint_problem(ep) {
                    p.push(format!("zenoh.hosts.{h}.{field}: {ep:?}: {why}"));
                }
            }
        }
    }
    if set.run.lockstep && names.len() > 1 {
        p.push(
            "run.lockstep: a loop set split over hosts runs in real time only (lockstep ticks do not cross the Zenoh bridge yet); drop --lockstep or run it on one host"
                .into(),
        );
    }
    p
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Why `ep` is not a Zenoh endpoint flightloop's bridge can use (`tcp/HOST:PORT`).
fn endpoint_problem(ep: &str) -> Result<(), String> {
    let Some(addr) = ep.strip_prefix("tcp/") else {
        return Err("give tcp/IP:PORT (this bridge speaks Zenoh over TCP)".into());
    };
    match addr.rsplit_once(':') {
        Some((h, port)) if !h.is_empty() && port.parse::<u16>().is_ok() => Ok(()),
        _ => Err("give tcp/IP:PORT, e.g. tcp/127.0.0.1:7447".into()),
    }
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
    /// The other hosts' clocks (CLOCK_MONOTONIC) against this one's.
    pub clocks: BTreeMap<String, ClockEstimate>,
    /// The bridge's own CPU time [s] (user + system).
    pub cpu_s: f64,
    pub problems: Vec<String>,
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
    fn endpoints_are_tcp_addresses() {
        assert!(endpoint_problem("tcp/127.0.0.1:7447").is_ok());
        assert!(endpoint_problem("tcp/[::1]:7447").is_ok());
        assert!(endpoint_problem("udp/127.0.0.1:7447").is_err());
        assert!(endpoint_problem("tcp/127.0.0.1").is_err());
        assert!(endpoint_problem("tcp/:7447").is_err());
    }
}
