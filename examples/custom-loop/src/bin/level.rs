use flightloop::registry::Registry;
use flightloop::runtime::config::{KindInfo, PortDecl};
use flightloop::runtime::msg::MsgInfo;
use flightloop::runtime::node::{Builder, Loop, NodeContext, NodeError};
use flightloop::runtime::port::{Publisher, Subscriber};
use flightloop::runtime::{lockstep::time_ns, periodic::Release};
use flightloop::stack::msg::{AttitudeSetpoint, VehicleState};

#[global_allocator] // counts heap allocations in releases (the report's heap_allocs_in_releases)
static A: flightloop::runtime::alloc::RtAllocator = flightloop::runtime::alloc::RtAllocator;

struct Level {
    state: Subscriber<VehicleState>,
    out: Publisher<AttitudeSetpoint>,
}

impl Loop for Level {
    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let Some(s) = self.state.latest(time_ns())? else {
            return Ok(());
        };
        let mut sp = AttitudeSetpoint {
            attitude: [1.0, 0.0, 0.0, 0.0],
            thrust: 0.5,
            ..Default::default()
        };
        sp.header.origin_ns = s.sample.header.origin_ns; // sensor-to-actuator latency
        self.out.publish(sp)?;
        Ok(())
    }
}

fn build(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    Ok(Box::new(Level {
        state: ctx.input("state")?,
        out: ctx.output("attitude_sp")?,
    }))
}

fn port(port: &'static str, msg: MsgInfo) -> PortDecl {
    PortDecl {
        port,
        default_topic: port,
        command: false,
        depth: 1,
        optional: false,
        msg: Some(msg),
    }
}

fn main() {
    let level = KindInfo {
        name: "level",
        description: "level attitude, half thrust",
        params: &[],
        inputs: vec![port("state", MsgInfo::of::<VehicleState>())],
        outputs: vec![port("attitude_sp", MsgInfo::of::<AttitudeSetpoint>())],
    };
    flightloop::cli::main(Registry::builtin().with([(level, build as Builder)]))
}
