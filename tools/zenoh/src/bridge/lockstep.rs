//! Lockstep across hosts: the bridge stands in for the other hosts' loops in the protocol of
//! simulated time (`flightloop_runtime::node::lockstep`).
//!
//! - On the master's host it reads the ticks of every rate a remote follower is due on and
//!   puts them on Zenoh, and publishes the remote followers' acknowledgements for the
//!   master; the master rings the bridge's bell for a remote follower.
//! - On another host it publishes the ticks for that host's followers (ringing their bells)
//!   and puts their acknowledgements on Zenoh; they ring the bridge's bell as the master's.
//! - A tick must reach a follower after the states the master published before it, and an
//!   acknowledgement the master after the outputs of the step it acknowledges. So each
//!   control is put on Zenoh after the samples published before it, and carries the last
//!   sequence number put of each topic this host exports; the other side holds it until it
//!   has received those (Zenoh keeps one publisher's order, not necessarily several
//!   publishers': this does not depend on it).
//! - The bridge is one more at its host's start barrier. On the master's host it arrives
//!   only once every other host's bridge said that its loops are at theirs, so the first
//!   tick finds every follower listening, whichever host started first.
//!
//! Faults on the link are refused in lockstep (config): a held tick would stop simulated
//! time, and the bridge's windows are wall-clock.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::LockstepLink;
use anyhow::{anyhow, Result};
use flightloop_runtime::bus::{Bus, BusError, Receiver, Sender};
use flightloop_runtime::config::Resolved;
use flightloop_runtime::lockstep::bells::{self, Bells};
use flightloop_runtime::lockstep::{self as ls, ACK_TOPIC};
use flightloop_runtime::msg::Control;
use flightloop_runtime::split::host_of;
use zenoh::Wait;

use flightloop_runtime::cdr::{cdr, from_cdr};

/// How long a control waits for the samples it follows before it is let go (counted).
const HOLD_LIMIT: Duration = Duration::from_secs(2);
/// How long a control waits for them before this host asks for them again, and then
/// between requests: Zenoh reopens a link that closed within tens of milliseconds, and what
/// was in flight on it is lost (its reliability is per link).
const REPAIR_AFTER: Duration = Duration::from_millis(100);
/// How often a host whose loops are at their barrier says so, until the first tick comes.
const READY_PERIOD: Duration = Duration::from_millis(100);
/// How long the master's host waits for the others before it says which it waits for.
const WAIT_TOLD_AFTER: Duration = Duration::from_secs(2);

/// The key suffixes of the protocol (under `flightloop/<vehicle>/`).
fn tick_key(divisor: u64) -> String {
    format!("_lockstep/tick/{divisor}")
}
const ACK_KEY: &str = "_lockstep/ack";
/// A request for samples again: a line "key seq" per topic, for the samples after seq.
const REPAIR_KEY: &str = "_lockstep/repair";
fn ready_key(host: &str) -> String {
    format!("_lockstep/ready/{host}")
}

/// A control from Zenoh that waits for the samples it follows.
struct Held {
    c: Control,
    /// Tick topic's divisor, or None for an acknowledgement.
    divisor: Option<u64>,
    /// (Zenoh key, sequence number) the sender had put before it.
    after: Vec<(String, u64)>,
    since: Instant,
    /// Counted as held.
    counted: bool,
    /// When its samples were last asked for again.
    asked: Option<Instant>,
}

/// The held controls that may go, from the front, in their order: those whose samples are
/// in, and those held `limit` already (counted unmatched). A control that must wait is
/// counted held once.
fn take_due(
    held: &mut VecDeque<Held>,
    seen: &dyn Fn(&str) -> Option<u64>,
    limit: Duration,
    stats: &mut LockstepLink,
) -> Vec<Held> {
    let mut due = vec![];
    while let Some(h) = held.front_mut() {
        let waiting = h.after.iter().any(|(k, q)| seen(k).is_some_and(|s| s < *q));
        if waiting {
            if h.since.elapsed() < limit {
                if !h.counted {
                    h.counted = true;
                    stats.held += 1;
                }
                break;
            }
            stats.unmatched += 1;
            if stats.unmatched <= 3 {
                let missing: Vec<String> = h
                    .after
                    .iter()
                    .filter_map(|(k, q)| {
                        seen(k)
                            .filter(|s| s < q)
                            .map(|s| format!("{k} {q} (came up to {s})"))
                    })
                    .collect();
                eprintln!(
                    "flightloop: lockstep: tick {} let go after {:.1} s without {}",
                    h.c.header.tick,
                    limit.as_secs_f64(),
                    missing.join(", ")
                );
            }
        }
        due.extend(held.pop_front());
    }
    due
}

/// The samples the held controls still lack after `after` (and `after` since they were
/// last asked for): (Zenoh key, the last sequence number that came), each key once.
fn repairs_due(
    held: &mut VecDeque<Held>,
    seen: &dyn Fn(&str) -> Option<u64>,
    after: Duration,
) -> Vec<(String, u64)> {
    let mut ask: Vec<(String, u64)> = vec![];
    let now = Instant::now();
    for h in held.iter_mut() {
        let due = now.duration_since(h.asked.unwrap_or(h.since)) >= after;
        let missing: Vec<(String, u64)> = h
            .after
            .iter()
            .filter_map(|(k, q)| seen(k).filter(|s| s < q).map(|s| (k.clone(), s)))
            .collect();
        if !due || missing.is_empty() {
            continue;
        }
        h.asked = Some(now);
        for m in missing {
            if !ask.iter().any(|a| a.0 == m.0) {
                ask.push(m);
            }
        }
    }
    ask
}

/// The lines "key seq" of a control's tail or of a repair request.
fn parse_seqs(data: &[u8]) -> Vec<(String, u64)> {
    String::from_utf8_lossy(data)
        .lines()
        .filter_map(|l| {
            let (k, q) = l.rsplit_once(' ')?;
            Some((k.to_string(), q.parse().ok()?))
        })
        .collect()
}

/// One host's side of the lockstep protocol across hosts.
pub(super) struct Link {
    bells: Arc<Bells>,
    /// The bridge's bell.
    slot: usize,
    master_here: bool,
    vehicle: String,
    /// Master's host: (divisor, reader) of each rate a remote follower is due on.
    tick_rx: Vec<(u64, Receiver<Control>)>,
    /// Master's host: where the remote followers' acknowledgements go.
    ack_tx: Option<Sender<Control>>,
    /// Another host: (publisher, bells of its followers) by divisor.
    tick_tx: BTreeMap<u64, (Sender<Control>, Vec<usize>)>,
    /// Another host: its followers' acknowledgements.
    ack_rx: Option<Receiver<Control>>,
    /// Processes at this host's barrier (its loops and this bridge), and how often this
    /// bridge has arrived (0, 1, 2).
    at_barrier: u32,
    arrived: u32,
    /// Master's host: the other hosts with loops, and those whose loops are at their
    /// barrier.
    others: BTreeSet<String>,
    ready: BTreeSet<String>,
    host: String,
    started: Instant,
    last_ready: Option<Instant>,
    /// Said on standard error that this host waits for another's loops.
    told_waiting: bool,
    first_tick_seen: bool,
    held: VecDeque<Held>,
    /// Other hosts' requests for samples again: (Zenoh key, after seq).
    repairs: Vec<(String, u64)>,
    cdr_len: usize,
    pub(super) stats: LockstepLink,
}

impl Link {
    /// The protocol's ports of `host`'s bridge in lockstep run `full` (None when the run is
    /// not in lockstep).
    pub(super) fn open(
        bus: &Bus,
        full: &Resolved,
        host: &str,
        vehicle: &str,
        run: &std::path::Path,
    ) -> Result<Option<Link>> {
        if !full.set.run.lockstep {
            return Ok(None);
        }
        let n = full.set.loops.len();
        let master = full.lockstep_master();
        let master_host = full.loop_named(master).map_or("", host_of);
        let base = full.set.run.base_rate_hz as u64;
        let divisor_of =
            |l: &flightloop_runtime::config::LoopConfig| base / l.rate_hz.max(1) as u64;
        let bells = Arc::new(
            Bells::open(run, n).map_err(|e| anyhow!("cannot map the lockstep bells: {e}"))?,
        );
        let master_here = master_host == host;
        let followers: Vec<(usize, &str, u64)> = full
            .set
            .loops
            .iter()
            .enumerate()
            .filter(|(_, l)| l.name != master)
            .map(|(i, l)| (i, host_of(l), divisor_of(l)))
            .collect();
        let mut link = Link {
            bells,
            slot: bells::bridge(n),
            master_here,
            vehicle: vehicle.to_string(),
            tick_rx: vec![],
            ack_tx: None,
            tick_tx: BTreeMap::new(),
            ack_rx: None,
            at_barrier: full.set.loops.iter().filter(|l| host_of(l) == host).count() as u32 + 1,
            arrived: 0,
            others: full
                .set
                .loops
                .iter()
                .map(host_of)
                .filter(|h| *h != host)
                .map(str::to_string)
                .collect(),
            ready: BTreeSet::new(),
            host: host.to_string(),
            started: Instant::now(),
            last_ready: None,
            told_waiting: false,
            first_tick_seen: false,
            held: VecDeque::new(),
            repairs: vec![],
            cdr_len: {
                let mut b = vec![];
                cdr(&Control::default(), &mut b);
                b.len()
            },
            stats: LockstepLink::default(),
        };
        link.open_ports(bus, n, &followers)?;
        Ok(Some(link))
    }

    /// Opens the protocol's topics: on the master's host the ticks of remote followers and
    /// the acknowledgements out; elsewhere the ticks of this host's followers out and the
    /// acknowledgements in. `followers`: (index, host, divisor) of every loop but the master.
    fn open_ports(&mut self, bus: &Bus, n: usize, followers: &[(usize, &str, u64)]) -> Result<()> {
        let opened = |e: flightloop_runtime::bus::OpenError| anyhow!(BusError::from(e));
        if self.master_here {
            let mut remote: Vec<u64> = followers
                .iter()
                .filter(|f| f.1 != self.host)
                .map(|f| f.2)
                .collect();
            remote.sort_unstable();
            remote.dedup();
            for d in remote {
                let rx = bus
                    .receiver::<Control>(&ls::tick_topic(d), ls::tick_qos(n))
                    .map_err(opened)?;
                self.tick_rx.push((d, rx));
            }
            self.ack_tx = Some(bus.sender(ACK_TOPIC, ls::ack_qos(n)).map_err(opened)?);
        } else {
            for (i, _, d) in followers.iter().filter(|f| f.1 == self.host) {
                let e = match self.tick_tx.entry(*d) {
                    std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
                    std::collections::btree_map::Entry::Vacant(v) => v.insert((
                        bus.sender(&ls::tick_topic(*d), ls::tick_qos(n))
                            .map_err(opened)?,
                        vec![],
                    )),
                };
                e.1.push(bells::of_loop(*i));
            }
            self.ack_rx = Some(
                bus.receiver::<Control>(ACK_TOPIC, ls::ack_qos(n))
                    .map_err(opened)?,
            );
        }
        Ok(())
    }

    /// The bells, for the subscription's callback to ring the bridge's.
    pub(super) fn bells(&self) -> (Arc<Bells>, usize) {
        (self.bells.clone(), self.slot)
    }

    /// The bridge's bell's sequence: read it before looking for work, then `wait` on it.
    pub(super) fn seq(&self) -> u32 {
        self.bells.seq(self.slot)
    }

    /// Sleeps until the bridge's bell moves on from `seen` (a tick or an acknowledgement
    /// for another host, or something from Zenoh), or `timeout`.
    pub(super) fn wait(&self, seen: u32, timeout: Duration) {
        self.bells.wait(self.slot, seen, timeout);
    }

    /// The controls published here for another host since the last call: (key, control).
    pub(super) fn take_outgoing(&mut self) -> Result<Vec<(String, Control)>> {
        let mut out = vec![];
        for (d, rx) in &self.tick_rx {
            while let Some(c) = rx.receive().map_err(BusError::from)? {
                out.push((tick_key(*d), c));
                self.stats.ticks_sent += 1;
            }
        }
        if let Some(rx) = &self.ack_rx {
            while let Some(c) = rx.receive().map_err(BusError::from)? {
                out.push((ACK_KEY.to_string(), c));
                self.stats.acks_sent += 1;
            }
        }
        Ok(out)
    }

    /// Puts the `outgoing` controls on Zenoh, each after the samples `exported` names
    /// ((Zenoh key, last sequence number put) of every topic this host exports).
    pub(super) fn put(
        &self,
        session: &zenoh::Session,
        outgoing: &[(String, Control)],
        exported: &[(String, u64)],
    ) -> Result<()> {
        for (k, c) in outgoing {
            session
                .put(super::key(&self.vehicle, k), self.payload(c, exported))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .wait()
                .map_err(|e| anyhow!("zenoh put {k}: {e}"))?;
        }
        Ok(())
    }

    /// The payload of control `c`: its CDR, then a line per exported topic with the last
    /// sequence number put (`exported`: (Zenoh key, seq)).
    fn payload(&self, c: &Control, exported: &[(String, u64)]) -> Vec<u8> {
        let mut b = vec![];
        cdr(c, &mut b);
        for (k, q) in exported {
            b.extend_from_slice(format!("{k} {q}\n").as_bytes());
        }
        b
    }

    /// A message of the protocol from Zenoh (`rest`: its key below the vehicle's): held
    /// until the samples it follows are in; true when it was one.
    pub(super) fn arrive(&mut self, rest: &str, data: &[u8]) -> bool {
        let Some(what) = rest.strip_prefix("_lockstep/") else {
            return false;
        };
        if let Some(h) = what.strip_prefix("ready/") {
            self.ready.insert(h.to_string());
            return true;
        }
        if what == "repair" {
            self.repairs.extend(parse_seqs(data));
            return true;
        }
        let divisor = match what.strip_prefix("tick/") {
            Some(d) => match d.parse::<u64>() {
                // Only the rates this host's followers are due on.
                Ok(d) if self.tick_tx.contains_key(&d) => Some(d),
                _ => return true,
            },
            None if what == "ack" && self.master_here => None,
            None => return true,
        };
        let Some(c) = data.get(..self.cdr_len).and_then(from_cdr::<Control>) else {
            return true;
        };
        self.held.push_back(Held {
            c,
            divisor,
            after: parse_seqs(&data[self.cdr_len..]),
            since: Instant::now(),
            counted: false,
            asked: None,
        });
        true
    }

    /// Publishes the held controls whose samples are in, in their order (`seen(key)`: the
    /// last sequence number received of a remote input, None for a key this host does not
    /// take), and asks the other hosts again for the samples those held `REPAIR_AFTER`
    /// still lack; true when one went.
    pub(super) fn release(
        &mut self,
        session: &zenoh::Session,
        seen: &dyn Fn(&str) -> Option<u64>,
    ) -> Result<bool> {
        let due = take_due(&mut self.held, seen, HOLD_LIMIT, &mut self.stats);
        for h in &due {
            self.deliver(h)?;
        }
        let ask = repairs_due(&mut self.held, seen, REPAIR_AFTER);
        if !ask.is_empty() {
            self.stats.repairs_asked += 1;
            let lines: String = ask.iter().map(|(k, q)| format!("{k} {q}\n")).collect();
            session
                .put(super::key(&self.vehicle, REPAIR_KEY), lines)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .wait()
                .map_err(|e| anyhow!("zenoh put {REPAIR_KEY}: {e}"))?;
        }
        Ok(!due.is_empty())
    }

    /// The other hosts' requests for samples again since the last call: (Zenoh key, the
    /// samples after this sequence number).
    pub(super) fn take_repairs(&mut self) -> Vec<(String, u64)> {
        std::mem::take(&mut self.repairs)
    }

    fn deliver(&mut self, h: &Held) -> Result<()> {
        match h.divisor {
            Some(d) => {
                self.first_tick_seen = true;
                let (tx, followers) = self.tick_tx.get(&d).expect("checked on arrival");
                tx.send(h.c).map_err(|e| anyhow!("tick: {e:?}"))?;
                for b in followers {
                    self.bells.ring(*b);
                }
                self.stats.ticks_delivered += 1;
            }
            None => {
                let tx = self.ack_tx.as_ref().expect("the master's host");
                tx.send(h.c)
                    .map_err(|e| anyhow!("acknowledgement: {e:?}"))?;
                self.bells.ring(bells::MASTER);
                self.stats.acks_delivered += 1;
            }
        }
        Ok(())
    }

    /// The start barrier: arrives once this host may start (on the master's host, once
    /// every other host's loops are at theirs), again once every process here has
    /// arrived; on another host, says when its loops are at theirs until the first tick
    /// comes.
    pub(super) fn barrier(&mut self, session: &zenoh::Session) {
        let waiting = self.waiting_for();
        if !waiting.is_empty() && !self.told_waiting && self.started.elapsed() > WAIT_TOLD_AFTER {
            self.told_waiting = true;
            eprintln!(
                "flightloop: lockstep: simulated time starts when the loops of {} are up (flightloop run --lockstep --host {})",
                waiting.join(", "),
                waiting[0]
            );
        }
        let count = self.bells.seq(bells::BARRIER);
        if self.arrived == 0 && (!self.master_here || self.ready.is_superset(&self.others)) {
            self.arrived = 1;
            self.bells.ring(bells::BARRIER);
            if self.master_here {
                self.stats.barrier_wait_s = self.started.elapsed().as_secs_f64();
            }
        } else if self.arrived == 1 && count >= self.at_barrier {
            self.arrived = 2;
            self.bells.ring(bells::BARRIER);
        }
        let all_here = count >= 2 * self.at_barrier;
        if !self.master_here && all_here && !self.first_tick_seen {
            if self.stats.barrier_wait_s == 0.0 {
                self.stats.barrier_wait_s = self.started.elapsed().as_secs_f64();
            }
            if self.last_ready.is_none_or(|t| t.elapsed() >= READY_PERIOD) {
                self.last_ready = Some(Instant::now());
                let _ = session
                    .put(
                        super::key(&self.vehicle, &ready_key(&self.host)),
                        Vec::<u8>::new(),
                    )
                    .wait();
            }
        }
    }

    /// While this host waits at its barrier for another host's loops: which hosts.
    fn waiting_for(&self) -> Vec<String> {
        match self.master_here && self.arrived == 0 {
            true => self.others.difference(&self.ready).cloned().collect(),
            false => vec![],
        }
    }

    /// Into the bridge's report: what it carried, and a problem when simulated time never
    /// started for want of another host's loops.
    pub(super) fn finish(self, report: &mut crate::config::ZenohReport) {
        let waiting = self.waiting_for();
        if !waiting.is_empty() {
            report.problems.push(format!(
                "lockstep: simulated time never started: the loops of {} were never up (start them with flightloop run --lockstep --host <host>)",
                waiting.join(", ")
            ));
        }
        report.lockstep = Some(self.stats);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn held(tick: u64, after: &[(&str, u64)]) -> Held {
        let mut c = Control::default();
        c.header.tick = tick;
        Held {
            c,
            divisor: Some(20),
            after: after.iter().map(|(k, q)| (k.to_string(), *q)).collect(),
            since: Instant::now(),
            counted: false,
            asked: None,
        }
    }

    #[test]
    fn a_control_waits_for_the_samples_it_follows_and_keeps_its_order() {
        let mut q: VecDeque<Held> = [
            held(
                20,
                &[("flightloop/quad/state", 5), ("flightloop/quad/other", 99)],
            ),
            held(40, &[("flightloop/quad/state", 6)]),
        ]
        .into();
        let mut st = LockstepLink::default();
        // Only state is a remote input here; "other" goes to another host and is not
        // waited for.
        let seen = |n: u64| move |k: &str| (k == "flightloop/quad/state").then_some(n);
        let long = Duration::from_secs(60);
        // State 4 came: tick 20 waits, and tick 40 behind it.
        assert!(take_due(&mut q, &seen(4), long, &mut st).is_empty());
        assert!(take_due(&mut q, &seen(4), long, &mut st).is_empty());
        assert_eq!((st.held, q.len()), (1, 2), "counted once");
        // State 5: tick 20 goes, tick 40 (after state 6) waits.
        let due = take_due(&mut q, &seen(5), long, &mut st);
        assert_eq!(
            due.iter().map(|h| h.c.header.tick).collect::<Vec<_>>(),
            [20]
        );
        assert_eq!(st.held, 2);
        // State 7: the rest.
        let due = take_due(&mut q, &seen(7), long, &mut st);
        assert_eq!(
            due.iter().map(|h| h.c.header.tick).collect::<Vec<_>>(),
            [40]
        );
        assert_eq!(st.unmatched, 0);
    }

    #[test]
    fn a_control_whose_samples_never_come_goes_after_the_limit_counted() {
        let mut q: VecDeque<Held> = [held(20, &[("flightloop/quad/state", 5)])].into();
        let mut st = LockstepLink::default();
        let never = |_: &str| Some(0);
        assert!(take_due(&mut q, &never, Duration::from_secs(60), &mut st).is_empty());
        let due = take_due(&mut q, &never, Duration::ZERO, &mut st);
        assert_eq!((due.len(), st.held, st.unmatched), (1, 1, 1));
    }

    #[test]
    fn the_samples_a_held_control_lacks_are_asked_for_after_a_while_and_again() {
        let (state, sp) = ("flightloop/quad/state", "flightloop/quad/sp");
        let mut q: VecDeque<Held> = [
            held(20, &[(state, 5), ("flightloop/quad/other", 9)]),
            held(40, &[(state, 8), (sp, 3)]),
        ]
        .into();
        // State came up to 4 and sp to 3; "other" is not taken here.
        let seen = |k: &str| match k {
            k if k == state => Some(4),
            k if k == sp => Some(3),
            _ => None,
        };
        let a_while = Duration::from_secs(60);
        assert!(repairs_due(&mut q, &seen, a_while).is_empty(), "too soon");
        // Each key once, after what came; sp is in.
        assert_eq!(
            repairs_due(&mut q, &seen, Duration::ZERO),
            [(state.to_string(), 4)]
        );
        assert!(q.iter().all(|h| h.asked.is_some()));
        // Asked again only once `after` has passed since.
        assert!(repairs_due(&mut q, &seen, a_while).is_empty());
        assert_eq!(repairs_due(&mut q, &seen, Duration::ZERO).len(), 1);
        // Nothing is asked for what came.
        assert!(repairs_due(&mut q, &|_: &str| Some(100), Duration::ZERO).is_empty());
    }

    #[test]
    fn sequence_lines_parse_and_skip_what_is_not_one() {
        assert_eq!(
            parse_seqs(b"flightloop/quad/state 12\nnonsense\nflightloop/a b/c 7\n"),
            [
                ("flightloop/quad/state".to_string(), 12),
                ("flightloop/a b/c".to_string(), 7)
            ]
        );
    }
}
