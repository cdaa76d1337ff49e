//! A loop's law run again on what it read in a recorded run (`flightloop replay`).
//!
//! The law is built exactly as in its process (same kind, builder and parameters, or a
//! changed config), its ports on a bus of its own. The caller feeds each release's inputs
//! (the samples the read trace says it had taken, from run.mcap, with their original
//! headers) onto the input topics, then `step`s the law at the traced time: simulated time
//! set to the release's read time, so ages and fault windows are those of the run. What the
//! law publishes the caller reads off the output topics and compares with the recording.

use super::{context::NodeContext, Builder, Loop, NodeError};
use crate::bus::Bus;
use crate::config::{KindInfo, LoopConfig, Resolved};
use crate::periodic::Release;

/// The law of one loop, ready to step on recorded inputs.
pub struct Replayer {
    law: Box<dyn Loop>,
    inputs: Vec<String>,
    outputs: Vec<String>,
}

/// The tick every replayed sample is visible from (recorded real-time samples carry tick 0).
const TICK: u64 = u64::MAX / 4;

impl Replayer {
    /// Builds loop `lp` of `kind` on `bus`; fault windows count from `fault_base_ns` (the
    /// recorded run's epoch).
    pub fn new(
        bus: &Bus,
        resolved: &Resolved,
        lp: &LoopConfig,
        kind: &KindInfo,
        build: Builder,
        fault_base_ns: u64,
    ) -> Result<Self, NodeError> {
        // Simulated time in this process: `time_ns()` is what `step` sets.
        crate::lockstep::enable(crate::msg::source_id("flightloop replay"), false);
        crate::lockstep::set_time(TICK, fault_base_ns);
        let mut ctx = NodeContext::new(bus, resolved, lp, kind);
        ctx.fault_base_ns = fault_base_ns;
        ctx.known_params()?;
        let law = build(&mut ctx)?;
        let ports = ctx.take_ports();
        let inputs = ports
            .inputs
            .iter()
            .map(|s| s.borrow().topic.clone())
            .collect();
        let outputs = ports.outputs.iter().map(|(t, _, _)| t.clone()).collect();
        ports.connect();
        Ok(Replayer {
            law,
            inputs,
            outputs,
        })
    }

    /// The input topics, in the order of the read trace's columns.
    pub fn inputs(&self) -> &[String] {
        &self.inputs
    }

    /// The output topics.
    pub fn outputs(&self) -> &[String] {
        &self.outputs
    }

    /// Sets live parameter `name` as a change recorded in the run did (its tuner's
    /// `Loop::set_param`): the value before, or why the law refused it.
    pub fn set_param(&mut self, name: &str, value: f64) -> Result<f64, &'static str> {
        self.law.set_param(name, value)
    }

    /// Hands the law a mission (north, east, down of each waypoint) as the run's tuner did
    /// with an upload (`Loop::set_mission`).
    pub fn set_mission(&mut self, ned: &[f64]) -> Result<(), &'static str> {
        self.law.set_mission(ned)
    }

    /// Steps release `index` at `now_ns` (the run's clock at its reads).
    pub fn step(&mut self, index: u64, wake_ns: u64, now_ns: u64) -> Result<(), NodeError> {
        crate::lockstep::set_time(TICK, now_ns);
        self.law.step(&Release {
            index,
            release_ns: wake_ns,
            wake_ns,
        })
    }
}
