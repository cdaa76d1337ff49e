//! A user's own loop kind next to flightloop's: `alt.hold` holds the quadrotor's altitude with
//! a PID on the climb acceleration (the chapter's PID, 1.58, on h'' = a) and keeps it level,
//! publishing the attitude setpoint the built-in `quad.attitude` loop flies, and what it did
//! at each step as a sample type of its own (`AltHoldStatus`), which the binary registers so
//! that echo, hz, run.mcap, replay and the bridges understand it. This binary has every
//! flightloop command with the extra kind and type: `cargo run -p custom-loop -- run
//! examples/custom-loop/alt-hold.toml`.

use flightloop::loops::design::classical::Pid;
use flightloop::plant::Vehicle;
use flightloop::registry::Registry;
use flightloop::runtime::config::{KindInfo, PortDecl};
use flightloop::runtime::lockstep::time_ns;
use flightloop::runtime::message;
use flightloop::runtime::msg::{Header, MsgInfo, ZeroCopySend};
use flightloop::runtime::node::{Builder, Loop, NodeContext, NodeError};
use flightloop::runtime::param::{ParamSpec, ParamType, Range};
use flightloop::runtime::periodic::Release;
use flightloop::runtime::port::{Publisher, Subscriber};
use flightloop::stack::msg::{AttitudeSetpoint, VehicleState};

#[global_allocator]
static ALLOC: flightloop::runtime::alloc::RtAllocator = flightloop::runtime::alloc::RtAllocator;

/// The parameters `check` validates before any process starts.
const PARAMS: &[ParamSpec] = &[
    ParamSpec::of(
        "vehicle",
        ParamType::Text,
        "",
        "\"x500\"",
        "the plant's quadrotor",
    ),
    ParamSpec::real(
        "altitude_m",
        Range::closed(0.0, 1e4),
        "m",
        "10.0",
        "altitude to hold",
    ),
    ParamSpec::real(
        "kp",
        Range::closed(0.0, 100.0),
        "1/s^2",
        "4.0",
        "proportional gain",
    ),
    ParamSpec::real(
        "ki",
        Range::closed(0.0, 100.0),
        "1/s^3",
        "1.0",
        "integral gain",
    ),
    ParamSpec::real(
        "kd",
        Range::closed(0.0, 100.0),
        "1/s",
        "2.8",
        "derivative gain",
    ),
];

/// What `alt.hold` did at one release: the example's own sample type. `#[repr(C)]`, the
/// header first, then the floats; `message!` checks the layout at compile time, and the
/// iceoryx2 type name carries a version, like the built-in types'.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("custom.AltHoldStatus.v1")]
pub struct AltHoldStatus {
    pub header: Header,
    /// Altitude setpoint minus altitude [m].
    pub altitude_error_m: f64,
    /// Climb acceleration the PID commands [m/s^2].
    pub climb_accel: f64,
    /// Thrust commanded, as a fraction of the full thrust.
    pub thrust: f64,
}
message!(
    AltHoldStatus,
    "AltHoldStatus",
    48 + 3 * 8,
    [("altitude_error_m", 1), ("climb_accel", 1), ("thrust", 1)]
);

struct AltHold {
    pid: Pid,
    altitude_m: f64,
    /// Hover thrust as a fraction of the full thrust, and gravity [m/s^2].
    hover: f64,
    g: f64,
    dt: f64,
    state: Subscriber<VehicleState>,
    out: Publisher<AttitudeSetpoint>,
    status: Publisher<AltHoldStatus>,
}

impl Loop for AltHold {
    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let Some(s) = self.state.latest(time_ns())? else {
            return Ok(());
        };
        let h = -s.sample.position_ned[2];
        let a = self.pid.step(self.altitude_m, h, self.dt);
        let mut sp = AttitudeSetpoint::default();
        sp.header.origin_ns = s.sample.header.origin_ns;
        sp.attitude = [1.0, 0.0, 0.0, 0.0];
        sp.thrust = (self.hover * (1.0 + a / self.g)).clamp(0.0, 1.0);
        self.out.publish(sp)?;
        let mut st = AltHoldStatus {
            altitude_error_m: self.altitude_m - h,
            climb_accel: a,
            thrust: sp.thrust,
            ..Default::default()
        };
        st.header.origin_ns = s.sample.header.origin_ns;
        self.status.publish(st)?;
        Ok(())
    }
}

fn build(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let name: String = ctx.param("vehicle")?;
    let Ok(Vehicle::Quadrotor(q)) = Vehicle::load(&name) else {
        return Err(NodeError::Param {
            loop_name: ctx.lp.name.clone(),
            field: "vehicle".into(),
            what: format!("{name:?} is not a quadrotor; give x500 or a quadrotor file"),
        });
    };
    let r = &q.p.rotors;
    let thrust_max = 4.0 * r.motor_constant * r.max_rot_velocity * r.max_rot_velocity;
    Ok(Box::new(AltHold {
        pid: Pid::new(
            ctx.param("kp")?,
            ctx.param("ki")?,
            ctx.param("kd")?,
            0.05,
            5.0,
            5.0,
        ),
        altitude_m: ctx.param("altitude_m")?,
        hover: q.mass.m * q.p.mass.g / thrust_max,
        g: q.p.mass.g,
        dt: 1.0 / ctx.lp.rate_hz as f64,
        state: ctx.input("state")?,
        out: ctx.output("attitude_sp")?,
        status: ctx.output("status")?,
    }))
}

fn port<T: flightloop::runtime::msg::Message>(port: &'static str, topic: &'static str) -> PortDecl {
    PortDecl {
        port,
        default_topic: topic,
        command: false,
        depth: 1,
        optional: false,
        msg: Some(MsgInfo::of::<T>()),
    }
}

fn my_kinds() -> Vec<(KindInfo, Builder)> {
    vec![(
        KindInfo {
            name: "alt.hold",
            description: "altitude hold: PID on the climb acceleration, level attitude",
            params: PARAMS,
            inputs: vec![port::<VehicleState>("state", "state")],
            outputs: vec![
                port::<AttitudeSetpoint>("attitude_sp", "attitude_sp"),
                port::<AltHoldStatus>("status", "alt_status"),
            ],
        },
        build as Builder,
    )]
}

fn main() {
    flightloop::cli::main(
        Registry::builtin()
            .with(my_kinds())
            .with_topic::<AltHoldStatus>(),
    )
}
