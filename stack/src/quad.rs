//! The quadrotor flight stack as loop kinds: position (waypoints to velocity setpoints),
//! velocity (1.67-1.69, to attitude and thrust), attitude (1.62-1.66, to torques, then the
//! vehicle's mixer to motor commands). The laws come from flightloop-loops, the vehicle's
//! mass, inertia and mixer from flightloop-plant: the binary composes the two.
//!
//! Every node propagates origin_ns from the state sample it answers, so the plant measures
//! sensor-to-actuator latency through the whole chain.

use crate::msg::{ActuatorCommand, AttitudeSetpoint, Sensors, VehicleState, VelocitySetpoint};
use flightloop_loops::laws::attitude::{quat, second_order_bandwidth, Attitude, AttitudeLaw};
use flightloop_loops::laws::estimator::{AttitudeFilter, NavFilter};
use flightloop_loops::laws::position::Position;
use flightloop_loops::laws::velocity::{Velocity, VelocityGains};
use flightloop_plant::quadrotor::Quadrotor;
use flightloop_plant::Vehicle;
use flightloop_runtime::config::{KindInfo, PortDecl};
use flightloop_runtime::lockstep::time_ns;
use flightloop_runtime::msg::failsafe_flag;
use flightloop_runtime::node::{Bandwidth, Builder, Loop, NodeContext, NodeError};
use flightloop_runtime::param::{ParamSpec, ParamType, Range};
use flightloop_runtime::periodic::Release;
use flightloop_runtime::port::{Publisher, Subscriber};
use flightloop_runtime::stats::ErrorStat;
use glam::{DQuat, DVec3};
use std::collections::BTreeMap;

/// A port declaration with depth 1 (latest value).
pub(crate) fn port(port: &'static str, topic: &'static str, command: bool) -> PortDecl {
    PortDecl {
        port,
        default_topic: topic,
        command,
        depth: 1,
        optional: false,
        msg: msg_of(port),
    }
}

/// The sample type of the flight stack's port `port` (its ports are named by what they
/// carry).
pub(crate) fn msg_of(port: &str) -> Option<flightloop_runtime::msg::MsgInfo> {
    use crate::msg::{
        ActuatorCommand, AttitudeSetpoint, PathSetpoint, Sensors, VehicleState, VelocitySetpoint,
    };
    use flightloop_runtime::msg::MsgInfo;
    match port {
        "state" | "estimate" | "truth" => Some(MsgInfo::of::<VehicleState>()),
        "sensors" => Some(MsgInfo::of::<Sensors>()),
        "velocity_sp" | "guidance_sp" => Some(MsgInfo::of::<VelocitySetpoint>()),
        "attitude_sp" => Some(MsgInfo::of::<AttitudeSetpoint>()),
        "path_sp" => Some(MsgInfo::of::<PathSetpoint>()),
        "actuators" => Some(MsgInfo::of::<ActuatorCommand>()),
        _ => None,
    }
}

/// Built-in vehicle or a vehicle file (every flight-stack kind that needs the airframe).
pub(crate) const fn vehicle_param(default: &'static str) -> ParamSpec {
    ParamSpec::of(
        "vehicle",
        ParamType::Text,
        "",
        default,
        "built-in vehicle (x500, aerosonde) or the path of a vehicle TOML file; the same one as the plant's",
    )
}

/// A gain in `0..=hi`.
pub(crate) const fn gain(
    name: &'static str,
    hi: f64,
    unit: &'static str,
    default: &'static str,
    doc: &'static str,
) -> ParamSpec {
    ParamSpec::real(name, Range::closed(0.0, hi), unit, default, doc)
}

/// A natural frequency or bandwidth, `0 < x <= 1000` rad/s.
pub(crate) const fn rad_s(
    name: &'static str,
    default: &'static str,
    doc: &'static str,
) -> ParamSpec {
    ParamSpec::real(name, Range::positive(1000.0), "rad/s", default, doc)
}

/// A damping ratio, `0 < zeta <= 5`.
pub(crate) const ZETA: ParamSpec = ParamSpec::real(
    "zeta",
    Range::positive(5.0),
    "",
    "0.8",
    "damping ratio of the attitude loop's closed-loop poles",
);

const POSITION_PARAMS: &[ParamSpec] = &[
    ParamSpec::of(
        "waypoints",
        ParamType::Points {
            dim: 3,
            max: 64,
            range: Range::closed(-1e5, 1e5),
        },
        "m",
        "[[0.0, 0.0, -10.0]]",
        "waypoints north-east-down, flown in order (at least one)",
    ),
    ParamSpec::real(
        "kp",
        Range::positive(100.0),
        "1/s",
        "0.8",
        "position error to velocity gain (the loop's bandwidth)",
    )
    .live(),
    ParamSpec::real(
        "v_max_xy",
        Range::positive(100.0),
        "m/s",
        "3.0",
        "horizontal speed limit",
    )
    .live(),
    ParamSpec::real(
        "v_max_z",
        Range::positive(50.0),
        "m/s",
        "1.5",
        "vertical speed limit",
    )
    .live(),
    ParamSpec::real(
        "accept_m",
        Range::positive(1e4),
        "m",
        "0.4",
        "distance at which a waypoint counts as reached",
    ),
    ParamSpec::real(
        "yaw_deg",
        Range::closed(-360.0, 360.0),
        "deg",
        "0.0",
        "commanded heading",
    )
    .live(),
];

const VELOCITY_PARAMS: &[ParamSpec] = &[
    vehicle_param("\"x500\""),
    gain(
        "kp_xy",
        100.0,
        "1/s",
        "2.0",
        "horizontal velocity P gain (1.67)",
    )
    .live(),
    gain("kp_z", 100.0, "1/s", "3.0", "vertical velocity P gain").live(),
    gain("ki_xy", 100.0, "1/s^2", "0.6", "horizontal velocity I gain").live(),
    gain("ki_z", 100.0, "1/s^2", "0.8", "vertical velocity I gain").live(),
    gain("i_limit", 100.0, "m/s^2", "5.0", "integrator limit").live(),
    ParamSpec::real(
        "tilt_max_deg",
        Range::positive(80.0),
        "deg",
        "30.0",
        "tilt limit of the attitude setpoint",
    ),
    ParamSpec::real(
        "accel_z_max",
        Range::positive(50.0),
        "m/s^2",
        "4.0",
        "vertical acceleration limit",
    ),
];

const ESTIMATOR_PARAMS: &[ParamSpec] = &[
    gain(
        "kp_att",
        100.0,
        "1/s",
        "2.0",
        "complementary filter: accelerometer / magnetometer correction gain",
    ),
    gain(
        "ki_att",
        100.0,
        "1/s^2",
        "0.5",
        "complementary filter: gyro bias gain",
    ),
    ParamSpec::real(
        "mag_inclination_deg",
        Range::closed(-90.0, 90.0),
        "deg",
        "60.0",
        "inclination of the Earth's field the magnetometer sees",
    ),
    ParamSpec::real(
        "gps_period_s",
        Range::positive(10.0),
        "s",
        "0.1",
        "GPS fix period the Kalman gain is designed for",
    ),
    ParamSpec::real(
        "sigma_a",
        Range::positive(100.0),
        "m/s^2",
        "0.5",
        "Kalman design: accelerometer noise (process noise)",
    ),
    ParamSpec::real(
        "sigma_p",
        Range::positive(1e3),
        "m",
        "0.3",
        "Kalman design: GPS position noise",
    ),
    ParamSpec::real(
        "sigma_v",
        Range::positive(100.0),
        "m/s",
        "0.05",
        "Kalman design: GPS velocity noise",
    ),
    ParamSpec::of(
        "p0",
        ParamType::Vector {
            len: 3,
            range: Range::closed(-1e5, 1e5),
        },
        "m",
        "[0.0, 0.0, -10.0]",
        "initial position estimate, north-east-down",
    ),
];

const ATTITUDE_PARAMS: &[ParamSpec] = &[
    vehicle_param("\"x500\""),
    ParamSpec::of(
        "law",
        ParamType::Choice(&["angle", "sign", "half"]),
        "",
        "\"angle\"",
        "quaternion error law: sign (1.64), half (1.65) or angle (1.66)",
    ),
    rad_s(
        "wn",
        "12.0",
        "natural frequency of the attitude loop on every axis",
    )
    .live(),
    ZETA.live(),
    ParamSpec::real(
        "max_accel",
        Range::positive(1e4),
        "rad/s^2",
        "60.0",
        "angular acceleration limit",
    )
    .live(),
];

/// The flight-stack kinds.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    vec![
        (
            KindInfo {
                name: "quad.position",
                description: "waypoints to velocity setpoints",
                params: POSITION_PARAMS,
                inputs: vec![port("state", "state", false)],
                outputs: vec![port("velocity_sp", "velocity_sp", false)],
            },
            build_position as Builder,
        ),
        (
            KindInfo {
                name: "quad.velocity",
                description: "velocity PI to attitude and thrust, (1.67-1.69)",
                params: VELOCITY_PARAMS,
                inputs: vec![port("state", "state", false), port("velocity_sp", "velocity_sp", false)],
                outputs: vec![port("attitude_sp", "attitude_sp", false)],
            },
            build_velocity as Builder,
        ),
        (
            KindInfo {
                name: "probe.state",
                description: "reads the newest state each release and does nothing else: its input-age histogram measures phase alignment",
                params: &[],
                inputs: vec![port("state", "state", false)],
                outputs: vec![],
            },
            build_probe as Builder,
        ),
        (
            KindInfo {
                name: "estimator",
                description: "complementary attitude filter and a Kalman filter for position / velocity from the sensors",
                params: ESTIMATOR_PARAMS,
                inputs: vec![port("sensors", "sensors", false)],
                outputs: vec![port("estimate", "estimate", false)],
            },
            build_estimator as Builder,
        ),
        (
            KindInfo {
                name: "quad.attitude",
                description: "quaternion attitude law (1.62-1.66) and the mixer",
                params: ATTITUDE_PARAMS,
                inputs: vec![port("state", "state", false), port("attitude_sp", "attitude_sp", false)],
                outputs: vec![port("actuators", "actuators", true)],
            },
            build_attitude as Builder,
        ),
    ]
}

/// A parameter error of the loop being built.
pub(crate) fn perr(ctx: &NodeContext, field: &str, what: String) -> NodeError {
    NodeError::Param {
        loop_name: ctx.lp.name.clone(),
        field: field.into(),
        what,
    }
}

fn quadrotor(ctx: &NodeContext) -> Result<Quadrotor, NodeError> {
    let name: String = ctx.param("vehicle")?;
    match Vehicle::load(&name).map_err(|e| perr(ctx, "vehicle", e.to_string()))? {
        Vehicle::Quadrotor(q) => Ok(q),
        Vehicle::FixedWing(_) => Err(perr(
            ctx,
            "vehicle",
            format!("{name:?} is a fixed-wing; the quad.* loops need a quadrotor"),
        )),
    }
}

/// The closed-loop bandwidth of each axis of an attitude law (the ones `axes` selects:
/// roll, pitch, yaw), a second-order loop on a unit inertia.
pub(crate) fn attitude_bandwidths(law: &Attitude, axes: [bool; 3]) -> Vec<Bandwidth> {
    law.closed_loop()
        .iter()
        .zip(["roll", "pitch", "yaw"])
        .zip(axes)
        .filter(|(_, on)| *on)
        .map(|(((wn, zeta), channel), _)| Bandwidth {
            channel,
            rad_s: second_order_bandwidth(*wn, *zeta),
            drives: &[],
        })
        .collect()
}

/// Waypoints to velocity setpoints.
pub struct PositionNode {
    law: Position,
    yaw: f64,
    state: Subscriber<VehicleState>,
    out: Publisher<VelocitySetpoint>,
    path_error: ErrorStat,
}

fn build_position(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let wps: Vec<[f64; 3]> = ctx.param("waypoints")?;
    let wps: Vec<DVec3> = wps.iter().map(|w| DVec3::from_array(*w)).collect();
    let law = Position::new(
        ctx.param("kp")?,
        ctx.param("v_max_xy")?,
        ctx.param("v_max_z")?,
        ctx.param("accept_m")?,
        &wps,
    )
    .map_err(|e| perr(ctx, "waypoints", e))?;
    Ok(Box::new(PositionNode {
        law,
        yaw: ctx.param::<f64>("yaw_deg")?.to_radians(),
        state: ctx.input("state")?,
        out: ctx.output("velocity_sp")?,
        path_error: ErrorStat::default(),
    }))
}

impl Loop for PositionNode {
    fn bandwidths(&self) -> Vec<Bandwidth> {
        // p' = v = kp e: first order at kp.
        vec![Bandwidth {
            channel: "position",
            rad_s: self.law.kp,
            drives: &["velocity"],
        }]
    }

    fn set_param(&mut self, name: &str, value: f64) -> Result<f64, &'static str> {
        let l = &mut self.law;
        let slot = match name {
            "kp" => &mut l.kp,
            "v_max_xy" => &mut l.v_max_xy,
            "v_max_z" => &mut l.v_max_z,
            "yaw_deg" => {
                let old = self.yaw.to_degrees();
                self.yaw = value.to_radians();
                return Ok(old);
            }
            _ => return Err("not a live parameter of quad.position"),
        };
        Ok(core::mem::replace(slot, value))
    }

    fn get_param(&self, name: &str) -> Option<f64> {
        let l = &self.law;
        Some(match name {
            "kp" => l.kp,
            "v_max_xy" => l.v_max_xy,
            "v_max_z" => l.v_max_z,
            "yaw_deg" => self.yaw.to_degrees(),
            _ => return None,
        })
    }

    fn flies_mission(&self) -> bool {
        true
    }

    fn set_mission(&mut self, ned: &[f64]) -> Result<(), &'static str> {
        self.law.replace(ned)
    }

    fn mission_progress(&self) -> Option<(usize, usize)> {
        Some((self.law.active(), self.law.len()))
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let Some(s) = self.state.latest(time_ns())? else {
            return Ok(());
        };
        let p = DVec3::from_array(s.sample.position_ned);
        self.path_error.record(self.law.path_error(p));
        let v = self.law.step(DVec3::from_array(s.sample.position_ned));
        let mut sp = VelocitySetpoint::default();
        sp.header.origin_ns = s.sample.header.origin_ns;
        sp.velocity_ned = v.to_array();
        sp.yaw = self.yaw;
        self.out.publish(sp)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("active_waypoint".into(), self.law.active() as f64);
        out.insert("waypoints".into(), self.law.len() as f64);
        self.path_error.emit("path_error_m", out);
        for i in 0..self.law.len() {
            out.insert(format!("closest_m.{i:02}"), self.law.closest[i]);
        }
    }
}

/// Velocity PI to attitude and thrust.
pub struct VelocityNode {
    law: Velocity,
    thrust_max: f64,
    dt: f64,
    state: Subscriber<VehicleState>,
    sp: Subscriber<VelocitySetpoint>,
    out: Publisher<AttitudeSetpoint>,
    saturations: u64,
    failsafe_releases: u64,
}

fn build_velocity(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let q = quadrotor(ctx)?;
    let g = VelocityGains {
        kp_xy: ctx.param("kp_xy")?,
        kp_z: ctx.param("kp_z")?,
        ki_xy: ctx.param("ki_xy")?,
        ki_z: ctx.param("ki_z")?,
        i_limit: ctx.param("i_limit")?,
        tilt_max: ctx.param::<f64>("tilt_max_deg")?.to_radians(),
        accel_z_max: ctx.param("accel_z_max")?,
    };
    let r = &q.p.rotors;
    Ok(Box::new(VelocityNode {
        law: Velocity::new(g, q.mass.m, q.p.mass.g),
        thrust_max: 4.0 * r.motor_constant * r.max_rot_velocity * r.max_rot_velocity,
        dt: 1.0 / ctx.lp.rate_hz as f64,
        state: ctx.input("state")?,
        sp: ctx.input("velocity_sp")?,
        out: ctx.output("attitude_sp")?,
        saturations: 0,
        failsafe_releases: 0,
    }))
}

/// Failsafe descent rate of the quadrotor when its velocity setpoint is stale [m/s, down].
const FAILSAFE_DESCENT: f64 = 0.5;

impl Loop for VelocityNode {
    fn set_param(&mut self, name: &str, value: f64) -> Result<f64, &'static str> {
        let g = &mut self.law.g;
        let slot = match name {
            "kp_xy" => &mut g.kp_xy,
            "kp_z" => &mut g.kp_z,
            "ki_xy" => &mut g.ki_xy,
            "ki_z" => &mut g.ki_z,
            "i_limit" => &mut g.i_limit,
            _ => return Err("not a live parameter of quad.velocity"),
        };
        Ok(core::mem::replace(slot, value))
    }

    fn get_param(&self, name: &str) -> Option<f64> {
        let g = &self.law.g;
        Some(match name {
            "kp_xy" => g.kp_xy,
            "kp_z" => g.kp_z,
            "ki_xy" => g.ki_xy,
            "ki_z" => g.ki_z,
            "i_limit" => g.i_limit,
            _ => return None,
        })
    }

    fn bandwidths(&self) -> Vec<Bandwidth> {
        // v' = a = kp e + ki int(e): about kp, the PI's zero ki / kp sitting well below it.
        vec![Bandwidth {
            channel: "velocity",
            rad_s: self.law.g.kp_xy,
            drives: &["roll", "pitch"],
        }]
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let Some(s) = self.state.latest(now)? else {
            return Ok(());
        };
        let mut failsafe = false;
        let (v_d, yaw) = match self.sp.latest(now)? {
            Some(r) if r.age_ns <= self.sp.max_age_ns() => {
                (DVec3::from_array(r.sample.velocity_ned), r.sample.yaw)
            }
            // Failsafe: the setpoint is stale (its producer died, hangs or its samples are
            // lost): hold the position horizontally and descend slowly, keeping the heading.
            Some(r) => {
                self.failsafe_releases += 1;
                failsafe = true;
                (DVec3::new(0.0, 0.0, FAILSAFE_DESCENT), r.sample.yaw)
            }
            None => (DVec3::ZERO, 0.0),
        };
        let c = self
            .law
            .step(v_d, DVec3::from_array(s.sample.velocity_ned), yaw, self.dt);
        self.saturations += c.saturated as u64;
        let mut sp = AttitudeSetpoint::default();
        sp.header.origin_ns = s.sample.header.origin_ns;
        sp.header.flags = failsafe_flag(failsafe);
        sp.attitude = [c.q_d.w, c.q_d.x, c.q_d.y, c.q_d.z];
        sp.thrust = (c.thrust / self.thrust_max).clamp(0.0, 1.0);
        self.out.publish(sp)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("saturations".into(), self.saturations as f64);
        out.insert("failsafe_releases".into(), self.failsafe_releases as f64);
    }
}

/// Reads the state (for input-age measurements).
pub struct Probe {
    state: Subscriber<VehicleState>,
}

fn build_probe(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    Ok(Box::new(Probe {
        state: ctx.input("state")?,
    }))
}

impl Loop for Probe {
    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        self.state.latest(time_ns())?;
        Ok(())
    }
}

/// The navigation system: sensors to a state estimate.
pub struct EstimatorNode {
    att: AttitudeFilter,
    nav: NavFilter,
    g: f64,
    dt: f64,
    period_ns: u64,
    sensors: Subscriber<Sensors>,
    out: Publisher<VehicleState>,
    fixes: u64,
}

fn build_estimator(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let l = NavFilter::design(
        ctx.param("gps_period_s")?,
        ctx.param("sigma_a")?,
        ctx.param("sigma_p")?,
        ctx.param("sigma_v")?,
    )
    .map_err(|e| perr(ctx, "sigma_a", format!("the Kalman design failed: {e}")))?;
    let p0: [f64; 3] = ctx.param("p0")?;
    let period_ns = flightloop_runtime::clock::NS_PER_S / ctx.lp.rate_hz as u64;
    Ok(Box::new(EstimatorNode {
        att: AttitudeFilter::new(
            ctx.param("kp_att")?,
            ctx.param("ki_att")?,
            ctx.param::<f64>("mag_inclination_deg")?.to_radians(),
        ),
        nav: NavFilter::new(l, DVec3::from_array(p0)),
        g: 9.81,
        dt: period_ns as f64 * 1e-9,
        period_ns,
        sensors: ctx.input("sensors")?,
        out: ctx.output("estimate")?,
        fixes: 0,
    }))
}

impl Loop for EstimatorNode {
    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let Some(r) = self.sensors.latest(time_ns())? else {
            return Ok(());
        };
        let s = &r.sample;
        let (gyro, accel) = (DVec3::from_array(s.gyro), DVec3::from_array(s.accel));
        let q = self
            .att
            .step(gyro, accel, DVec3::from_array(s.mag), self.dt);
        // Acceleration in NED: the specific force rotated out of the body, plus gravity.
        self.nav
            .predict(q * accel + DVec3::new(0.0, 0.0, self.g), self.dt);
        if s.gps_valid != 0 {
            let ago = s.header.stamp_ns.saturating_sub(s.gps_stamp_ns) / self.period_ns;
            self.nav.correct(
                DVec3::from_array(s.gps_position_ned),
                DVec3::from_array(s.gps_velocity_ned),
                ago as usize,
            );
            self.fixes += 1;
        }
        let mut e = VehicleState::default();
        e.header.origin_ns = s.header.origin_ns;
        e.position_ned = self.nav.position().to_array();
        e.velocity_ned = self.nav.velocity().to_array();
        e.attitude = [q.w, q.x, q.y, q.z];
        e.rates_body = (gyro - self.att.bias).to_array();
        e.specific_force_body = s.accel;
        self.out.publish(e)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("gps_fixes".into(), self.fixes as f64);
    }
}

/// Quaternion attitude law and the mixer.
pub struct AttitudeNode {
    law: Attitude,
    /// The design the gains come from (live: a change re-tunes them).
    wn: f64,
    zeta: f64,
    quad: Quadrotor,
    thrust_max: f64,
    state: Subscriber<VehicleState>,
    sp: Subscriber<AttitudeSetpoint>,
    out: Publisher<ActuatorCommand>,
    saturations: u64,
    failsafe_releases: u64,
}

fn build_attitude(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let quad = quadrotor(ctx)?;
    // The table admits only the words matched here.
    let law = match ctx.param::<String>("law")?.as_str() {
        "sign" => AttitudeLaw::Sign,
        "half" => AttitudeLaw::HalfScalar,
        _ => AttitudeLaw::Angle,
    };
    let wn: f64 = ctx.param("wn")?;
    let zeta: f64 = ctx.param("zeta")?;
    let r = &quad.p.rotors;
    Ok(Box::new(AttitudeNode {
        law: Attitude::tuned(
            law,
            DVec3::splat(wn),
            zeta,
            DVec3::splat(ctx.param("max_accel")?),
        ),
        wn,
        zeta,
        thrust_max: 4.0 * r.motor_constant * r.max_rot_velocity * r.max_rot_velocity,
        quad,
        state: ctx.input("state")?,
        sp: ctx.input("attitude_sp")?,
        out: ctx.output("actuators")?,
        saturations: 0,
        failsafe_releases: 0,
    }))
}

impl Loop for AttitudeNode {
    fn set_param(&mut self, name: &str, value: f64) -> Result<f64, &'static str> {
        let old = self
            .get_param(name)
            .ok_or("not a live parameter of quad.attitude")?;
        match name {
            "wn" => self.wn = value,
            "zeta" => self.zeta = value,
            _ => self.law.max_accel = DVec3::splat(value),
        }
        // Kp and Kd from the design again (1.64-1.66 with Kd = 2 zeta wn): a few flops.
        let max_accel = self.law.max_accel;
        self.law = Attitude::tuned(self.law.law, DVec3::splat(self.wn), self.zeta, max_accel);
        Ok(old)
    }

    fn get_param(&self, name: &str) -> Option<f64> {
        match name {
            "wn" => Some(self.wn),
            "zeta" => Some(self.zeta),
            "max_accel" => Some(self.law.max_accel.x),
            _ => None,
        }
    }

    fn bandwidths(&self) -> Vec<Bandwidth> {
        attitude_bandwidths(&self.law, [true, true, true])
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let Some(s) = self.state.latest(now)? else {
            return Ok(());
        };
        let hover = self.quad.mass.m * self.quad.p.mass.g;
        let mut failsafe = false;
        let (q_d, thrust) = match self.sp.latest(now)? {
            Some(r) if r.age_ns <= self.sp.max_age_ns() => {
                (quat(r.sample.attitude), r.sample.thrust * self.thrust_max)
            }
            // Failsafe: a stale attitude setpoint: level at the current heading and 90 % of
            // the hover thrust (a slow descent).
            Some(_) => {
                self.failsafe_releases += 1;
                failsafe = true;
                let (_, _, psi) = flightloop_plant::rotation::quat_to_euler(s.sample.attitude);
                (DQuat::from_rotation_z(psi), 0.9 * hover)
            }
            None => (DQuat::IDENTITY, hover),
        };
        let w = DVec3::from_array(s.sample.rates_body);
        let (alpha, sat) = self.law.step(quat(s.sample.attitude), q_d, w, DVec3::ZERO);
        self.saturations += sat as u64;
        // Torque = J alpha + w x J w (the rigid body's gyroscopic term, (1.3)-(1.4)).
        let j = self.quad.mass.j;
        let tau = j * alpha + w.cross(j * w);
        let u = self.quad.mix(thrust, tau);
        let mut c = ActuatorCommand::default();
        c.header.origin_ns = s.sample.header.origin_ns;
        c.header.flags = failsafe_flag(failsafe);
        c.channels[..4].copy_from_slice(&u);
        c.n_channels = 4;
        c.torque_body = tau.to_array();
        c.thrust = thrust;
        self.out.publish(c)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("saturations".into(), self.saturations as f64);
        out.insert("failsafe_releases".into(), self.failsafe_releases as f64);
    }
}
