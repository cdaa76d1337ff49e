//! A synthetic loop set that really exchanges samples: a producer, a relay and a consumer with
//! a configurable amount of busy work per release. It exercises the runtime before (and
//! besides) the flight stack and backs the runtime's integration tests and benchmarks.
//!
//! - `synthetic.producer`: publishes a `Synthetic` sample on `out` every release.
//! - `synthetic.relay`: reads every sample that arrived on `in` (a queue topic) and publishes
//!   one sample on `out` carrying the newest input's origin.
//! - `synthetic.consumer`: reads the newest sample of `in` and keeps the end-to-end latency
//!   (origin to use) as a counter.
//!
//! Parameter of each: `work_us`, busy work per release [us] (default 20).

use std::collections::BTreeMap;

use crate::clock::spin_for;
use crate::config::{KindInfo, PortDecl};
use crate::msg::Synthetic;
use crate::node::{Builder, Loop, NodeContext, NodeError};
use crate::param::{ParamSpec, ParamType, Range};
use crate::periodic::Release;
use crate::port::{Publisher, Subscriber};

/// Queue depth of the relay's input: it must see every producer sample even when it is
/// released at a fraction of the producer's rate or stalled by the host for a few periods.
pub const RELAY_DEPTH: usize = 64;

const WORK_US: ParamSpec = ParamSpec::real(
    "work_us",
    Range::closed(0.0, 1e6),
    "us",
    "20.0",
    "busy work per release",
);

const PRODUCER_PARAMS: &[ParamSpec] = &[
    WORK_US,
    ParamSpec::of(
        "fail_at_release",
        ParamType::Int {
            lo: 0,
            hi: i64::MAX,
        },
        "",
        "",
        "fails its step at this release, to exercise a loop failing mid-run (absent: never)",
    ),
];

fn port(port: &'static str, topic: &'static str, depth: usize) -> PortDecl {
    PortDecl {
        port,
        default_topic: topic,
        command: false,
        depth,
        optional: false,
        msg: Some(crate::msg::MsgInfo::of::<crate::msg::Synthetic>()),
    }
}

/// The synthetic kinds and their builders.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    vec![
        (
            KindInfo {
                name: "synthetic.producer",
                description: "publishes a sample every release",
                inputs: vec![],
                outputs: vec![port("out", "synth/a", 1)],
                params: PRODUCER_PARAMS,
            },
            build_producer as Builder,
        ),
        (
            KindInfo {
                name: "synthetic.relay",
                description: "reads every input sample, publishes one per release",
                inputs: vec![port("in", "synth/a", RELAY_DEPTH)],
                outputs: vec![port("out", "synth/b", 1)],
                params: &[WORK_US],
            },
            build_relay as Builder,
        ),
        (
            KindInfo {
                name: "synthetic.consumer",
                description: "reads the newest input sample",
                inputs: vec![port("in", "synth/b", 1)],
                outputs: vec![],
                params: &[WORK_US],
            },
            build_consumer as Builder,
        ),
    ]
}

fn work_ns(ctx: &NodeContext) -> Result<u64, NodeError> {
    let us: f64 = ctx.param("work_us")?;
    Ok((us * 1000.0) as u64)
}

/// Publishes one sample per release.
pub struct Producer {
    out: Publisher<Synthetic>,
    work_ns: u64,
    /// Fails its step at this release (to exercise how a run handles a loop that fails
    /// while running); None: never.
    fail_at: Option<u64>,
    name: String,
}

fn build_producer(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    Ok(Box::new(Producer {
        work_ns: work_ns(ctx)?,
        fail_at: ctx.param_opt("fail_at_release")?,
        name: ctx.lp.name.clone(),
        out: ctx.output("out")?,
    }))
}

impl Loop for Producer {
    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        if self.fail_at == Some(rel.index) {
            return Err(NodeError::Law {
                loop_name: self.name.clone(),
                what: format!("fail_at_release = {}: failing as asked", rel.index),
            });
        }
        spin_for(self.work_ns);
        let mut s = Synthetic::default();
        s.values[0] = rel.index as f64;
        s.header.tick = rel.index;
        self.out.publish(s)?;
        Ok(())
    }
}

/// Reads every input sample and republishes the newest.
pub struct Relay {
    input: Subscriber<Synthetic>,
    out: Publisher<Synthetic>,
    work_ns: u64,
    forwarded: u64,
}

fn build_relay(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    Ok(Box::new(Relay {
        work_ns: work_ns(ctx)?,
        input: ctx.input("in")?,
        out: ctx.output("out")?,
        forwarded: 0,
    }))
}

impl Loop for Relay {
    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let mut newest = None;
        while let Some(s) = self.input.recv()? {
            newest = Some(s);
        }
        spin_for(self.work_ns);
        if let Some(s) = newest {
            // Republished as is: the publisher sets its own seq and stamp, origin_ns stays,
            // so the latency chain runs through the relay.
            self.out.publish(s)?;
            self.forwarded += 1;
        }
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("forwarded".into(), self.forwarded as f64);
    }
}

/// Reads the newest input sample.
pub struct Consumer {
    input: Subscriber<Synthetic>,
    work_ns: u64,
    used: u64,
    e2e_max_ns: u64,
    e2e_sum_ns: f64,
}

fn build_consumer(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    Ok(Box::new(Consumer {
        work_ns: work_ns(ctx)?,
        input: ctx.input("in")?,
        used: 0,
        e2e_max_ns: 0,
        e2e_sum_ns: 0.0,
    }))
}

impl Loop for Consumer {
    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = crate::lockstep::time_ns();
        if let Some(r) = self.input.latest(now)? {
            if r.fresh {
                let e2e = now.saturating_sub(r.sample.header.origin_ns);
                self.used += 1;
                self.e2e_max_ns = self.e2e_max_ns.max(e2e);
                self.e2e_sum_ns += e2e as f64;
            }
        }
        spin_for(self.work_ns);
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("fresh_samples_used".into(), self.used as f64);
        out.insert("e2e_max_ns".into(), self.e2e_max_ns as f64);
        if self.used > 0 {
            out.insert("e2e_mean_ns".into(), self.e2e_sum_ns / self.used as f64);
        }
    }
}
