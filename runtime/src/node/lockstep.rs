//! The lockstep protocol of simulated time: the master (the plant, or the fastest loop)
//! publishes tick k, every loop due on it steps once and acknowledges, then the master steps
//! over [k, k+1). Trajectories are then deterministic and as fast as the machine allows.
//!
//! Ticks go out on one topic per follower rate (`lockstep::tick_topic(divisor)`): a loop is
//! sent, and woken for, only the ticks it is due on. A 50 Hz loop of a 1 kHz set wakes 50
//! times per simulated second, not 1000 times to discard 950 ticks.
//!
//! The samples travel over iceoryx2; the wake-ups are doorbells (`lockstep::bells`, futex
//! words in the run directory): a loop rings the bell of whom it sent a tick or an
//! acknowledgement. The processes start together at a barrier on the same bells, once every
//! one has set up its ports, instead of sleeping out the real-time start-up time.
//!
//! In a set split over hosts each host has its own bus and bells, and its Zenoh bridge
//! stands in for the loops of the others: it carries the ticks of a remote follower's rate
//! to its host and its acknowledgements back (the bridge's bell is that follower's, and on a
//! host without the master, the master's), and it is one more at the start barrier, arriving
//! on the master's host only once every other host's loops are at theirs.

use super::{Loop, NodeError};
use crate::bus::Bus;
use crate::clock::now_ns;
use crate::config::{LoopConfig, Resolved};
use crate::lockstep::bells::{self, Bells};
use crate::msg::{Control, ControlKind};
use crate::periodic::{self, Executive, Exit, Release};
use crate::port::{Publisher, Subscriber};
use crate::stats;

/// The lockstep protocol's ports of one loop process.
pub(super) struct LockstepPorts {
    pub(super) master: bool,
    /// base rate / this loop's rate.
    divisor: u64,
    base_period_ns: u64,
    total_ticks: u64,
    /// Master: one tick publisher per follower divisor.
    tick_pubs: Vec<(u64, Publisher<Control>)>,
    tick_sub: Option<Subscriber<Control>>,
    ack_pub: Option<Publisher<Control>>,
    ack_sub: Option<Subscriber<Control>>,
    bells: Bells,
    /// This loop's bell.
    bell: usize,
    /// The bell a follower rings with its acknowledgement: the master's, or on a host
    /// without the master, the Zenoh bridge's.
    master_bell: usize,
    /// Loops in the set (the bells' layout).
    loops: u32,
    /// Processes at this host's start barrier: its loops, and its Zenoh bridge when the set
    /// is split over hosts.
    at_barrier: u32,
    /// Master: (source, divisor, ticks acknowledged, bell) of every other loop.
    followers: Vec<(u32, u64, u64, usize)>,
    names: Vec<String>,
    /// Master: ticks sent again because a follower had not acknowledged them in time.
    pub(super) resends: u64,
    /// Follower: repeated ticks acknowledged again.
    pub(super) repeats: u64,
    /// Master: ticks held back until the recorder caught up.
    pub(super) recorder_waits: u64,
    /// Master: false once the recorder stalled (it died or hung): simulated time goes on.
    wait_for_recorder: bool,
}

/// The run's lockstep bells (`n` loops), mapped for loop `lp`.
fn open_bells(run_dir: &std::path::Path, n: usize, lp: &LoopConfig) -> Result<Bells, NodeError> {
    Bells::open(run_dir, n).map_err(|e| NodeError::Setup {
        loop_name: lp.name.clone(),
        what: format!(
            "cannot map the lockstep bells in {}: {e}",
            run_dir.display()
        ),
    })
}

/// The protocol's ports of one loop: tick publishers by divisor, its tick subscriber, its
/// acknowledgement publisher, the master's acknowledgement subscriber.
type ProtocolPorts = (
    Vec<(u64, Publisher<Control>)>,
    Option<Subscriber<Control>>,
    Option<Publisher<Control>>,
    Option<Subscriber<Control>>,
);

/// The master's: a tick publisher per divisor of the other loops (`divisors`, of `n`
/// loops), and the acknowledgements' subscriber.
fn master_ports(bus: &Bus, n: usize, divisors: &[u64]) -> Result<ProtocolPorts, NodeError> {
    let tick_q = crate::lockstep::tick_qos(n);
    let pubs = divisors
        .iter()
        .map(|&d| Ok((d, bus.publisher(&crate::lockstep::tick_topic(d), tick_q)?)))
        .collect::<Result<_, NodeError>>()?;
    let acks = bus.subscriber(
        crate::lockstep::ACK_TOPIC,
        crate::lockstep::ack_qos(n),
        u64::MAX,
    )?;
    Ok((pubs, None, None, Some(acks.ungated())))
}

/// A follower's: the ticks of its divisor, and its acknowledgements' publisher.
fn follower_ports(bus: &Bus, n: usize, divisor: u64) -> Result<ProtocolPorts, NodeError> {
    let ticks = bus.subscriber(
        &crate::lockstep::tick_topic(divisor),
        crate::lockstep::tick_qos(n),
        u64::MAX,
    )?;
    let acks = bus.publisher(crate::lockstep::ACK_TOPIC, crate::lockstep::ack_qos(n))?;
    Ok((vec![], Some(ticks.ungated()), Some(acks), None))
}

impl LockstepPorts {
    pub(super) fn new(
        bus: &Bus,
        r: &Resolved,
        lp: &LoopConfig,
        run_dir: &std::path::Path,
    ) -> Result<Self, NodeError> {
        let master_name = r.lockstep_master();
        let master = lp.name == master_name;
        let n = r.set.loops.len();
        let base = r.set.run.base_rate_hz as u64;
        let here = crate::split::host_of(lp);
        let local = |l: &LoopConfig| crate::split::host_of(l) == here;
        let split = r.set.loops.iter().any(|l| !local(l));
        let master_local = r.loop_named(master_name).is_none_or(local);
        // A loop on another host is reached through this host's Zenoh bridge.
        let bell_of = |i: usize, l: &LoopConfig| match local(l) {
            true => bells::of_loop(i),
            false => bells::bridge(n),
        };
        let bells = open_bells(run_dir, n, lp)?;
        crate::lockstep::enable(crate::msg::source_id(master_name), master);
        // (index in the set, config) of every loop but the master.
        let others: Vec<(usize, &LoopConfig)> = r
            .set
            .loops
            .iter()
            .enumerate()
            .filter(|(_, l)| l.name != master_name)
            .collect();
        let divisor_of = |l: &LoopConfig| base / l.rate_hz.max(1) as u64;
        let divisor = divisor_of(lp);
        let mut divisors: Vec<u64> = others.iter().map(|(_, l)| divisor_of(l)).collect();
        divisors.sort_unstable();
        divisors.dedup();
        let (tick_pubs, tick_sub, ack_pub, ack_sub) = match master {
            true => master_ports(bus, n, &divisors)?,
            false => follower_ports(bus, n, divisor)?,
        };
        Ok(Self {
            master,
            divisor,
            base_period_ns: crate::clock::NS_PER_S / base,
            total_ticks: (r.set.run.duration_s * base as f64).round() as u64,
            tick_pubs,
            tick_sub,
            ack_pub,
            ack_sub,
            bells,
            bell: match others.iter().find(|(_, l)| l.name == lp.name) {
                None => bells::MASTER,
                Some((i, _)) => bells::of_loop(*i),
            },
            master_bell: match master_local {
                true => bells::MASTER,
                false => bells::bridge(n),
            },
            loops: n as u32,
            at_barrier: r.set.loops.iter().filter(|l| local(l)).count() as u32 + split as u32,
            followers: others
                .iter()
                .map(|(i, l)| {
                    (
                        crate::msg::source_id(&l.name),
                        divisor_of(l),
                        0,
                        bell_of(*i, l),
                    )
                })
                .collect(),
            names: others.iter().map(|(_, l)| l.name.clone()).collect(),
            resends: 0,
            repeats: 0,
            recorder_waits: 0,
            wait_for_recorder: r.set.run.mcap,
        })
    }

    /// Waits at the start barrier until every loop process has set up its ports (or a stop
    /// request, which the protocol then sees), connects to them, and waits again until every
    /// one has connected: then `connect` (the caller's, for the data ports too) finds every
    /// connection made and no release pays for one.
    pub(super) fn start(&self, connect_data: &mut dyn FnMut()) {
        self.bells
            .arrive_and_wait(self.at_barrier, periodic::stop_requested);
        self.connect();
        connect_data();
        self.bells
            .arrive_and_wait(2 * self.at_barrier, periodic::stop_requested);
        self.connect();
        connect_data();
    }

    fn connect(&self) {
        for (_, p) in &self.tick_pubs {
            p.connector().connect();
        }
        if let Some(p) = &self.ack_pub {
            p.connector().connect();
        }
        for c in [
            self.tick_sub.as_ref().map(|p| p.connector()),
            self.ack_sub.as_ref().map(|p| p.connector()),
        ]
        .into_iter()
        .flatten()
        {
            c.connect();
        }
    }

    /// Base rate / this loop's rate: it is due on every `divisor`-th tick.
    pub(super) fn divisor(&self) -> u64 {
        self.divisor
    }

    pub(super) fn due_releases(&self) -> u64 {
        self.total_ticks.div_ceil(self.divisor)
    }

    /// Sleeps until this loop's bell moves on from `seen` (or 20 ms, to look at a stop).
    fn wait_bell(&self, seen: u32) {
        self.bells
            .wait(self.bell, seen, core::time::Duration::from_millis(20));
    }
}

/// How long the master waits for one tick's acknowledgements before giving up [ns].
const LOCKSTEP_TIMEOUT_NS: u64 = 10_000_000_000;
/// How long the master waits for a tick's acknowledgements before sending it again [ns].
const LOCKSTEP_RESEND_NS: u64 = 200_000_000;

/// Steps the law on the ticks of simulated time: the master sends each tick and waits for
/// the loops due on it; a follower steps on each tick it is due on and acknowledges it.
pub(super) fn drive(
    ex: &mut Executive,
    ls: &mut LockstepPorts,
    law: &mut dyn Loop,
    after: &mut dyn FnMut(&Release, &stats::LoopStats),
) -> Result<Exit, NodeError> {
    if ls.master {
        lead(ex, ls, law, after)
    } else {
        follow(ex, ls, law, after)
    }
}

fn lead(
    ex: &mut Executive,
    ls: &mut LockstepPorts,
    law: &mut dyn Loop,
    after: &mut dyn FnMut(&Release, &stats::LoopStats),
) -> Result<Exit, NodeError> {
    let dt = ls.base_period_ns;
    for k in 0..ls.total_ticks {
        crate::lockstep::set_time(k, k * dt);
        ls.wait_recorder(k);
        ls.send_tick(k, Control::default())?;
        if let Some(exit) = ls.wait_acks(k)? {
            return Ok(exit);
        }
        // The master steps over [k, k+1): what it publishes belongs to tick k + 1.
        crate::lockstep::set_time(k + 1, (k + 1) * dt);
        let rel = step(ex, law, k, (k + 1) * dt)?;
        after(&rel, &ex.stats);
    }
    let mut stop = Control {
        kind: ControlKind::Stop as u32,
        ..Default::default()
    };
    stop.header.tick = ls.total_ticks;
    for (_, p) in ls.tick_pubs.iter_mut() {
        p.publish(stop)?;
    }
    for f in &ls.followers {
        ls.bells.ring(f.3);
    }
    Ok(Exit::End)
}

fn follow(
    ex: &mut Executive,
    ls: &mut LockstepPorts,
    law: &mut dyn Loop,
    after: &mut dyn FnMut(&Release, &stats::LoopStats),
) -> Result<Exit, NodeError> {
    let dt = ls.base_period_ns;
    let mut done: Option<u64> = None;
    loop {
        let seen = ls.bells.seq(ls.bell);
        let tick_sub = ls
            .tick_sub
            .as_mut()
            .expect("follower has the tick subscriber");
        let Some(c) = tick_sub.recv()? else {
            if periodic::stop_requested() {
                return Ok(Exit::Stopped);
            }
            ls.wait_bell(seen);
            continue;
        };
        if c.control_kind() == ControlKind::Stop {
            return Ok(Exit::End);
        }
        let k = c.header.tick;
        if k % ls.divisor != 0 {
            continue;
        }
        if done.is_some_and(|d| k <= d) {
            // A tick sent again: already stepped, acknowledge it again.
            ls.repeats += 1;
            ls.ack()?;
            continue;
        }
        done = Some(k);
        crate::lockstep::set_time(k, k * dt);
        let rel = step(ex, law, k / ls.divisor, k * dt)?;
        ls.ack()?;
        after(&rel, &ex.stats);
    }
}

/// Release `index` of the law at simulated time `t_ns`, its execution time recorded
/// (lateness is 0 in simulated time).
pub(super) fn step(
    ex: &mut Executive,
    law: &mut dyn Loop,
    index: u64,
    t_ns: u64,
) -> Result<Release, NodeError> {
    let wake = now_ns();
    let rel = Release {
        index,
        release_ns: t_ns,
        wake_ns: t_ns,
    };
    law.step(&rel)?;
    ex.record(wake, wake, now_ns());
    Ok(rel)
}

/// How far (in ticks) the master runs ahead of what the recorder has read: half its buffer
/// less a margin, so a topic published on every tick, twice on some (a duplicating fault),
/// never overflows the recorder's buffer.
const RECORDER_WINDOW: u64 = (crate::bus::RECORD_BUFFER as u64) / 2 - 56;
/// How long the master waits for a recorder that does not move before it goes on without
/// it (the recorder then counts what it missed) [ns].
const RECORDER_STALL_NS: u64 = 5_000_000_000;

impl LockstepPorts {
    /// Master: before tick `k`, waits until the recorder and every tap (the MAVLink
    /// bridges), those attached, have read what they read up to tick `k - RECORDER_WINDOW`.
    /// Two atomic loads a slot when they have.
    fn wait_recorder(&mut self, k: u64) {
        if !self.wait_for_recorder || k < RECORDER_WINDOW {
            return;
        }
        let n = self.loops as usize;
        let mut since: Option<u64> = None;
        loop {
            // The first attached reader too far behind, with its bell's sequence read
            // before its tick (a ring in between then ends the wait at once).
            let lagging = bells::readers(n).find_map(|slot| {
                let seen = self.bells.seq(slot);
                match self.bells.read_up_to(slot) {
                    Some(t) if t + RECORDER_WINDOW < k => Some((slot, seen)),
                    _ => None,
                }
            });
            let Some((slot, seen)) = lagging else {
                return;
            };
            if periodic::stop_requested() {
                return;
            }
            let t0 = *since.get_or_insert_with(|| {
                self.recorder_waits += 1;
                now_ns()
            });
            if now_ns() - t0 > RECORDER_STALL_NS {
                self.wait_for_recorder = false;
                return;
            }
            self.bells
                .wait(slot, seen, core::time::Duration::from_millis(20));
        }
    }

    /// Master: sends tick `k` to the followers due on it (none are on some ticks).
    fn send_tick(&mut self, k: u64, c: Control) -> Result<(), NodeError> {
        for (d, p) in self.tick_pubs.iter_mut() {
            if k.is_multiple_of(*d) {
                p.publish(c)?;
            }
        }
        for f in &self.followers {
            if k.is_multiple_of(f.1) {
                self.bells.ring(f.3);
            }
        }
        Ok(())
    }

    /// Follower: acknowledges the tick it stepped (or a repeat) and rings the master.
    fn ack(&mut self) -> Result<(), NodeError> {
        self.ack_pub
            .as_mut()
            .expect("follower has the ack publisher")
            .publish(Control::default())?;
        self.bells.ring(self.master_bell);
        Ok(())
    }

    /// Master: waits until every follower due on tick `k` has acknowledged it, sending the
    /// tick again now and then. Some(Stopped) on a stop request.
    fn wait_acks(&mut self, k: u64) -> Result<Option<Exit>, NodeError> {
        let t0 = now_ns();
        let mut resent = t0;
        loop {
            let seen = self.bells.seq(bells::MASTER);
            let ack_sub = self
                .ack_sub
                .as_mut()
                .expect("master has the ack subscriber");
            while let Some(a) = ack_sub.recv()? {
                for f in self.followers.iter_mut() {
                    if f.0 == a.header.source {
                        f.2 = f.2.max(a.header.tick + 1);
                    }
                }
            }
            let pending = self
                .followers
                .iter()
                .position(|f| k.is_multiple_of(f.1) && f.2 <= k);
            let Some(i) = pending else { return Ok(None) };
            if periodic::stop_requested() {
                return Ok(Some(Exit::Stopped));
            }
            // A follower that opened its tick subscriber after this tick was sent (a slow
            // start on a loaded machine) never got it: send it again now and then; the
            // followers step each tick once and acknowledge repeats.
            if now_ns() - resent > LOCKSTEP_RESEND_NS {
                resent = now_ns();
                self.resends += 1;
                self.send_tick(k, Control::default())?;
            }
            if now_ns() - t0 > LOCKSTEP_TIMEOUT_NS {
                return Err(NodeError::Setup {
                    loop_name: "lockstep".into(),
                    what: format!(
                        "loop {:?} did not finish tick {k} within 10 s (died or hung?)",
                        self.names[i]
                    ),
                });
            }
            self.wait_bell(seen);
        }
    }
}
