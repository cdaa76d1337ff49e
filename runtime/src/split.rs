//! A resolved loop set split into hosts (`[[loop]] host`): what each host runs and what
//! crosses its border through its Zenoh bridge (see `hosts`; the bridge is the Zenoh tool's).

use crate::config::{LoopConfig, LoopSet, Resolved};
use crate::hosts::MAIN_HOST;

/// The host loop `l` runs on.
pub fn host_of(l: &LoopConfig) -> &str {
    l.host.as_deref().unwrap_or(MAIN_HOST)
}

/// Every host a loop set names, `main` first when a loop runs there.
pub fn hosts(set: &LoopSet) -> Vec<String> {
    crate::hosts::host_names(&loop_hosts(set))
}

pub use crate::config::loop_hosts;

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
    /// The split of `r` for `host`, which also sends its topics named in `exported` (the
    /// Zenoh table's `export`) though no other host reads them.
    pub fn of(r: &Resolved, host: &str, exported: &[String]) -> Split {
        let here = |loop_name: &str| r.loop_named(loop_name).is_some_and(|l| host_of(l) == host);
        let mut s = Split {
            host: host.to_string(),
            ..Split::default()
        };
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
