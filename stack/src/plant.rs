//! The plant node: `flightloop node` of kind `plant`. At its rate it steps the vehicle (RK4,
//! optional sub-steps) in wind, publishes the true state and the sensor readings (origin_ns =
//! the sample's own time), reads the newest actuator command (with its age), holds the last
//! good command for `hold_ms`, then applies the vehicle's failsafe, and records the
//! end-to-end latency of every applied command from its origin_ns.
//!
//! Defence in depth: a command with a non-finite or out-of-range channel never reaches the
//! actuators; it is counted and the last good command is held.
//!
//! Parameters (`[loop.params]`): `vehicle` (aerosonde, x500 or a file), `sensors` ("ideal" or
//! "noisy"), `seed`, `wind_ned` [m/s], `turbulence` ("none", "light", "moderate"), `hold_ms`,
//! `substeps`, `va` (initial trim speed), `altitude_m` (initial altitude).

use glam::DVec3;
use hdrhistogram::Histogram;
use std::collections::BTreeMap;

use flightloop_runtime::config::{KindInfo, PortDecl};
use flightloop_runtime::lockstep;
use flightloop_runtime::msg::{failsafe_flag, MsgInfo, FLAG_VALID};
use flightloop_runtime::node::{Builder, Loop, NodeContext, NodeError};
use flightloop_runtime::param::{ParamSpec, ParamType, Range};
use flightloop_runtime::periodic::Release;
use flightloop_runtime::port::{Publisher, Subscriber};
use flightloop_runtime::stats::new_histogram;

use flightloop_plant::rigid_body::{rk4, State};
use flightloop_plant::sensors::{SensorModel, SensorParams};
use flightloop_plant::trim::{trim, TrimRequest};
use flightloop_plant::vehicle::{ActuatorFaults, Vehicle, N_IN};
use flightloop_plant::wind::{Dryden, WindModel};

use crate::msg::{ActuatorCommand, Sensors, VehicleState};

const VEHICLE: ParamSpec = ParamSpec::of(
    "vehicle",
    ParamType::Text,
    "",
    "\"x500\"",
    "built-in vehicle (x500, aerosonde) or the path of a vehicle TOML file",
);

const VA: ParamSpec = ParamSpec::real(
    "va",
    Range::closed(0.0, 200.0),
    "m/s",
    "",
    "trim airspeed (default 25 for a fixed-wing, 0 (hover) for a quadrotor)",
);

const PLANT_PARAMS: &[ParamSpec] = &[
    VEHICLE,
    ParamSpec::of(
        "sensors",
        ParamType::Choice(&["noisy", "ideal"]),
        "",
        "\"noisy\"",
        "sensor model: noise and biases, or the true values",
    ),
    ParamSpec::of(
        "seed",
        ParamType::Int {
            lo: 0,
            hi: i64::MAX,
        },
        "",
        "1",
        "seed of the wind and sensor noise",
    ),
    ParamSpec::of(
        "wind_ned",
        ParamType::Vector {
            len: 3,
            range: Range::closed(-100.0, 100.0),
        },
        "m/s",
        "[0.0, 0.0, 0.0]",
        "steady wind, north-east-down",
    ),
    ParamSpec::of(
        "turbulence",
        ParamType::Choice(&["none", "light", "moderate"]),
        "",
        "\"none\"",
        "Dryden turbulence (MIL-F-8785C intensities)",
    ),
    ParamSpec::real(
        "hold_ms",
        Range::closed(0.0, 1e6),
        "ms",
        "100.0",
        "how long the last good command is held before the failsafe inputs engage",
    ),
    ParamSpec::of(
        "substeps",
        ParamType::Int { lo: 1, hi: 100 },
        "",
        "1",
        "RK4 steps per release",
    ),
    VA,
    ParamSpec::real(
        "altitude_m",
        Range::closed(-500.0, 20_000.0),
        "m",
        "",
        "start altitude (default 100 for a fixed-wing, 0 for a quadrotor)",
    ),
];

const TRIM_HOLD_PARAMS: &[ParamSpec] = &[
    VEHICLE,
    VA,
    ParamSpec::real(
        "alt_m",
        Range::closed(-500.0, 20_000.0),
        "m",
        "0.0",
        "altitude the PD holds",
    ),
    ParamSpec::real(
        "kp_alt",
        Range::closed(0.0, 100.0),
        "1/m",
        "0.0",
        "altitude PD proportional gain (0: hold the trim inputs only)",
    ),
    ParamSpec::real(
        "kd_alt",
        Range::closed(0.0, 100.0),
        "s/m",
        "0.0",
        "altitude PD derivative gain",
    ),
];

/// The plant kind and its builder.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    vec![(
        KindInfo {
            name: "plant",
            description: "6-DOF vehicle: integrates the nonlinear equations of motion (RK4) and publishes the true state and the sensors",
            params: PLANT_PARAMS,
            inputs: vec![PortDecl {
                port: "actuators",
                default_topic: "actuators",
                command: true,
                depth: 1,
                optional: false,
                msg: Some(MsgInfo::of::<ActuatorCommand>()),
            }],
            outputs: vec![
                PortDecl {
                    port: "state",
                    default_topic: "state",
                    command: false,
                    depth: 1,
                    optional: false,
                msg: Some(MsgInfo::of::<VehicleState>()),
                },
                PortDecl {
                    port: "sensors",
                    default_topic: "sensors",
                    command: false,
                    depth: 1,
                    optional: false,
                msg: Some(MsgInfo::of::<Sensors>()),
                },
            ],
        },
        build as Builder,
    ), (
        KindInfo {
            name: "trim-hold",
            description: "commands the trim inputs plus an optional altitude PD, one command per fresh state",
            params: TRIM_HOLD_PARAMS,
            inputs: vec![PortDecl {
                port: "state",
                default_topic: "state",
                command: false,
                depth: 1,
                optional: false,
                msg: Some(MsgInfo::of::<VehicleState>()),
            }],
            outputs: vec![PortDecl {
                port: "actuators",
                default_topic: "actuators",
                command: true,
                depth: 1,
                optional: false,
                msg: Some(MsgInfo::of::<ActuatorCommand>()),
            }],
        },
        build_trim_hold as Builder,
    )]
}

/// Holds the trim inputs, plus an optional altitude PD on the collective (quadrotor) or the
/// throttle (fixed-wing): the simplest closed chain for timing runs and lockstep tests.
pub struct TrimHold {
    input: [f64; N_IN],
    quad: bool,
    alt_m: f64,
    kp: f64,
    kd: f64,
    state_in: Subscriber<VehicleState>,
    out: Publisher<ActuatorCommand>,
}

fn build_trim_hold(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let name: String = ctx.param("vehicle")?;
    let vehicle = Vehicle::load(&name).map_err(|e| param_err(ctx, "vehicle", e.to_string()))?;
    let va: f64 = ctx.param_or(
        "va",
        if matches!(vehicle, Vehicle::FixedWing(_)) {
            25.0
        } else {
            0.0
        },
    )?;
    let t =
        trim(&vehicle, &TrimRequest::level(va)).map_err(|e| param_err(ctx, "va", e.to_string()))?;
    Ok(Box::new(TrimHold {
        input: t.input,
        quad: matches!(vehicle, Vehicle::Quadrotor(_)),
        alt_m: ctx.param("alt_m")?,
        kp: ctx.param("kp_alt")?,
        kd: ctx.param("kd_alt")?,
        state_in: ctx.input("state")?,
        out: ctx.output("actuators")?,
    }))
}

impl Loop for TrimHold {
    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        if let Some(r) = self.state_in.latest(lockstep::time_ns())? {
            if r.fresh {
                let mut c = ActuatorCommand::default();
                c.header.origin_ns = r.sample.header.origin_ns;
                c.header.tick = r.sample.header.tick;
                c.channels[..N_IN].copy_from_slice(&self.input);
                // Altitude PD: the error alt_m - (-pd) is positive below the target, and a
                // positive vd (descending) asks for more thrust too.
                let s = &r.sample;
                let du = self.kp * (self.alt_m + s.position_ned[2]) + self.kd * s.velocity_ned[2];
                if self.quad {
                    for ch in c.channels[..N_IN].iter_mut() {
                        *ch = (*ch + du).clamp(0.0, 1.0);
                    }
                } else {
                    c.channels[3] = (c.channels[3] + du).clamp(0.0, 1.0);
                }
                c.n_channels = N_IN as u32;
                self.out.publish(c)?;
            }
        }
        Ok(())
    }
}

/// Most trajectory rows one plant keeps (1000 s at 1 kHz).
const MAX_LOG_ROWS: usize = 1_000_000;

/// The plant as a loop.
pub struct PlantNode {
    vehicle: Vehicle,
    x: State,
    wind: WindModel,
    sensors: SensorModel,
    cmd_in: Subscriber<ActuatorCommand>,
    state_out: Publisher<VehicleState>,
    sensors_out: Publisher<Sensors>,
    dt: f64,
    substeps: usize,
    hold_ns: u64,
    last_good: Option<([f64; N_IN], u64)>,
    e2e: Histogram<u64>,
    /// Origin of the state to the command's publication (the chain without the wait for
    /// the plant's next release).
    chain: Histogram<u64>,
    /// Their per-second intervals (see `Loop::attach_intervals`).
    e2e_interval: Option<flightloop_runtime::intervals::Rec>,
    chain_interval: Option<flightloop_runtime::intervals::Rec>,
    /// (t, position NED, velocity NED, quaternion, body rates) per step, preallocated.
    log: Vec<[f64; 14]>,
    log_dropped: u64,
    /// Actuator faults in effect (the fault layer sets them).
    pub faults: ActuatorFaults,
    rejected: u64,
    failsafe_releases: u64,
    /// The envelope flown: lowest altitude [m] and largest tilt from level [deg].
    min_altitude_m: f64,
    max_tilt_deg: f64,
    commands_applied: u64,
    /// Where `finish` writes the trajectory (`run_dir::trajectory_file`).
    trajectory_file: String,
}

fn param_err(ctx: &NodeContext, field: &str, what: String) -> NodeError {
    NodeError::Param {
        loop_name: ctx.lp.name.clone(),
        field: field.into(),
        what,
    }
}

fn build(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let name: String = ctx.param("vehicle")?;
    let vehicle = Vehicle::load(&name).map_err(|e| param_err(ctx, "vehicle", e.to_string()))?;
    let seed: u64 = ctx.param("seed")?;
    let wind_ned: [f64; 3] = ctx.param("wind_ned")?;
    // The table admits only the words matched here.
    let turbulence = match ctx.param::<String>("turbulence")?.as_str() {
        "light" => Dryden::LIGHT,
        "moderate" => Dryden::MODERATE,
        _ => Dryden::NONE,
    };
    let sensors = match ctx.param::<String>("sensors")?.as_str() {
        "ideal" => SensorParams {
            ideal: true,
            ..Default::default()
        },
        _ => SensorParams::default(),
    };
    let hold_ms: f64 = ctx.param("hold_ms")?;
    let substeps: usize = ctx.param("substeps")?;
    let is_fw = matches!(vehicle, Vehicle::FixedWing(_));
    let va: f64 = ctx.param_or("va", if is_fw { 25.0 } else { 0.0 })?;
    let altitude: f64 = ctx.param_or("altitude_m", if is_fw { 100.0 } else { 0.0 })?;
    let t =
        trim(&vehicle, &TrimRequest::level(va)).map_err(|e| param_err(ctx, "va", e.to_string()))?;
    let mut x = t.state;
    x.p.z = -altitude;
    let span = match &vehicle {
        Vehicle::FixedWing(f) => f.p.aero.b,
        Vehicle::Quadrotor(_) => 0.5,
    };
    let dt = 1.0 / ctx.lp.rate_hz as f64;
    let first_plant = ctx
        .resolved
        .set
        .loops
        .iter()
        .find(|l| l.kind == ctx.lp.kind)
        .map(|l| l.name.as_str());
    Ok(Box::new(PlantNode {
        wind: WindModel::new(DVec3::from_array(wind_ned), turbulence, span, seed),
        sensors: SensorModel::new(sensors, seed.wrapping_add(1)),
        cmd_in: ctx.input("actuators")?,
        state_out: ctx.output("state")?,
        sensors_out: ctx.output("sensors")?,
        x,
        // Time 0: "since the first release" (the time base is not known before it).
        last_good: Some((t.input, 0)),
        // At most MAX_LOG_ROWS rows (112 MB): a longer run counts the rows it could not keep.
        log: Vec::with_capacity(
            ((ctx.resolved.set.run.duration_s * ctx.lp.rate_hz as f64) as usize + 16)
                .min(MAX_LOG_ROWS),
        ),
        log_dropped: 0,
        faults: ActuatorFaults::default(),
        vehicle,
        dt,
        substeps,
        hold_ns: (hold_ms * 1e6) as u64,
        e2e: new_histogram(),
        chain: new_histogram(),
        e2e_interval: None,
        chain_interval: None,
        rejected: 0,
        failsafe_releases: 0,
        min_altitude_m: f64::INFINITY,
        max_tilt_deg: 0.0,
        commands_applied: 0,
        trajectory_file: flightloop_runtime::run_dir::trajectory_file(
            &ctx.lp.name,
            first_plant == Some(ctx.lp.name.as_str()),
        ),
    }))
}

/// The inputs of command `c` if every used channel is finite and in range for `vehicle`
/// (surfaces within +-1 rad, throttle and motor commands within 0..1); None otherwise.
pub fn valid_command(vehicle: &Vehicle, c: &ActuatorCommand) -> Option<[f64; N_IN]> {
    let u = [c.channels[0], c.channels[1], c.channels[2], c.channels[3]];
    let ok = match vehicle {
        Vehicle::FixedWing(_) => {
            u[..3].iter().all(|d| d.is_finite() && d.abs() <= 1.0)
                && u[3].is_finite()
                && (0.0..=1.0).contains(&u[3])
        }
        Vehicle::Quadrotor(_) => u.iter().all(|d| d.is_finite() && (0.0..=1.0).contains(d)),
    };
    ok.then_some(u)
}

impl PlantNode {
    /// Takes the newest actuator command if it is fresh: applied when valid (recording its
    /// end-to-end and chain latency), counted as rejected otherwise.
    fn take_command(&mut self, now: u64) -> Result<(), NodeError> {
        if let Some(r) = self.cmd_in.latest(now)? {
            if r.fresh {
                match valid_command(&self.vehicle, &r.sample) {
                    Some(u) => {
                        self.last_good = Some((u, now));
                        self.commands_applied += 1;
                        // Applied now: end-to-end from the sensor sample it descends from.
                        let h = &r.sample.header;
                        let (e2e, chain) = (
                            now.saturating_sub(h.origin_ns),
                            h.stamp_ns.saturating_sub(h.origin_ns),
                        );
                        self.e2e.saturating_record(e2e);
                        self.chain.saturating_record(chain);
                        if let Some(r) = &self.e2e_interval {
                            r.record(e2e);
                        }
                        if let Some(r) = &self.chain_interval {
                            r.record(chain);
                        }
                    }
                    None => self.rejected += 1,
                }
            }
        }
        Ok(())
    }

    /// Integrates the vehicle over one period under input `u` (RK4, `substeps` steps, wind
    /// and gusts stepped with it); a non-finite state ends the run.
    fn integrate(&mut self, u: &[f64; N_IN]) -> Result<(), NodeError> {
        let h = self.dt / self.substeps as f64;
        for _ in 0..self.substeps {
            let va = flightloop_plant::wind::dryden_airspeed(
                self.x.v,
                self.x.r_ib(),
                self.wind.steady_ned,
            );
            let wind = self.wind.step(h, va);
            let v = &self.vehicle;
            self.x = rk4(&self.x, h, |s| v.derivative(s, u, &wind).0);
        }
        if !self.x.is_finite() {
            return Err(NodeError::Law {
                loop_name: "plant".into(),
                what: "the vehicle state became non-finite".into(),
            });
        }
        Ok(())
    }

    /// Publishes the true state and the sensor readings `r` of release `rel` at `t_s`.
    fn publish(
        &mut self,
        rel: &Release,
        t_s: f64,
        failsafe: bool,
        f_spec: glam::DVec3,
        r: &flightloop_plant::sensors::Reading,
    ) -> Result<(), NodeError> {
        let stamp = lockstep::time_ns();
        let mut st = VehicleState::default();
        st.header.tick = rel.index + 1;
        st.header.flags = FLAG_VALID | failsafe_flag(failsafe);
        st.header.origin_ns = stamp;
        st.position_ned = self.x.p.to_array();
        st.velocity_ned = self.x.velocity_ned().to_array();
        st.attitude = self.x.q;
        st.rates_body = self.x.w.to_array();
        st.specific_force_body = f_spec.to_array();
        st.sim_time_s = t_s;
        self.state_out.publish_at(st, stamp)?;
        let mut s = Sensors::default();
        s.header.tick = rel.index + 1;
        s.header.flags = FLAG_VALID | failsafe_flag(failsafe);
        s.header.origin_ns = stamp;
        s.gyro = r.gyro.to_array();
        s.accel = r.accel.to_array();
        s.gps_position_ned = r.gps_position.to_array();
        s.gps_velocity_ned = r.gps_velocity.to_array();
        s.gps_valid = r.gps_new as u32;
        s.gps_stamp_ns = if r.gps_new {
            stamp.saturating_sub(((t_s - r.gps_time_s) * 1e9) as u64)
        } else {
            0
        };
        s.baro_alt_m = r.baro_alt;
        s.baro_valid = 1;
        s.mag = r.mag.to_array();
        s.mag_valid = 1;
        s.airspeed = r.airspeed;
        s.airspeed_valid = matches!(self.vehicle, Vehicle::FixedWing(_)) as u32;
        self.sensors_out.publish_at(s, stamp)?;
        Ok(())
    }
}

impl Loop for PlantNode {
    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        // CLOCK_MONOTONIC, or simulated time in lockstep.
        let now = lockstep::time_ns();
        if let Some((_, t @ 0)) = &mut self.last_good {
            *t = now;
        }
        self.take_command(now)?;
        let (u, failsafe) = match self.last_good {
            Some((u, t)) if now.saturating_sub(t) <= self.hold_ns => (u, false),
            _ => {
                self.failsafe_releases += 1;
                (self.vehicle.failsafe(), true)
            }
        };
        let u = self.faults.apply(&u);
        self.integrate(&u)?;
        let q = self.x.q;
        // Tilt: the angle between body z and down, cos = R33 = 1 - 2 (qx^2 + qy^2).
        let tilt = (1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))
            .clamp(-1.0, 1.0)
            .acos();
        self.max_tilt_deg = self.max_tilt_deg.max(tilt.to_degrees());
        self.min_altitude_m = self.min_altitude_m.min(-self.x.p.z);
        let t_s = (rel.index + 1) as f64 * self.dt;
        let wind = self.wind.wind();
        let (_, b) = self.vehicle.derivative(&self.x, &u, &wind);
        let f_spec = (b.force() - b.f_grav) / self.vehicle.mass().m;
        let r = self.sensors.sample(t_s, self.dt, &self.x, f_spec, b.air.va);
        if self.log.len() < self.log.capacity() {
            let v = self.x.velocity_ned();
            let q = self.x.q;
            self.log.push([
                t_s, self.x.p.x, self.x.p.y, self.x.p.z, v.x, v.y, v.z, q[0], q[1], q[2], q[3],
                self.x.w.x, self.x.w.y, self.x.w.z,
            ]);
        } else {
            self.log_dropped += 1;
        }
        self.publish(rel, t_s, failsafe, f_spec, &r)
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("commands_applied".into(), self.commands_applied as f64);
        out.insert("commands_rejected".into(), self.rejected as f64);
        out.insert("failsafe_releases".into(), self.failsafe_releases as f64);
        out.insert("altitude_m".into(), -self.x.p.z);
        out.insert("envelope.altitude_m.min".into(), self.min_altitude_m);
        out.insert("envelope.tilt_deg.max".into(), self.max_tilt_deg);
        out.insert("log_rows_dropped".into(), self.log_dropped as f64);
    }

    fn finish(&mut self, run_dir: &std::path::Path) -> Result<(), NodeError> {
        use std::fmt::Write as _;
        let mut s = String::with_capacity(self.log.len() * 14 * 24 + 64);
        s.push_str("t_s,pn,pe,pd,vn,ve,vd,q0,qx,qy,qz,p,q,r\n");
        for row in &self.log {
            for (i, v) in row.iter().enumerate() {
                let sep = if i == 0 { "" } else { "," };
                let _ = write!(s, "{sep}{v:e}");
            }
            s.push('\n');
        }
        let path = run_dir.join(&self.trajectory_file);
        std::fs::write(&path, s).map_err(|e| NodeError::Law {
            loop_name: "plant".into(),
            what: format!("cannot write {}: {e}", path.display()),
        })
    }

    fn attach_intervals(
        &mut self,
        rec: &dyn Fn(&str) -> Option<flightloop_runtime::intervals::Rec>,
    ) {
        self.e2e_interval = rec("end_to_end");
        self.chain_interval = rec("sensor_to_command");
    }

    fn histograms(&self) -> Vec<(&'static str, &Histogram<u64>)> {
        vec![
            ("end_to_end", &self.e2e),
            ("sensor_to_command", &self.chain),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_or_out_of_range_commands_are_refused() {
        let quad = Vehicle::load("x500").unwrap();
        let fw = Vehicle::load("aerosonde").unwrap();
        let mut c = ActuatorCommand::default();
        c.channels[..4].copy_from_slice(&[0.5, 0.5, 0.5, 0.5]);
        assert_eq!(valid_command(&quad, &c), Some([0.5; 4]));
        for bad in [f64::NAN, f64::INFINITY, -0.1, 1.5] {
            let mut b = c;
            b.channels[2] = bad;
            assert_eq!(valid_command(&quad, &b), None, "{bad}");
        }
        c.channels[..4].copy_from_slice(&[-0.1, 0.05, 0.0, 0.7]);
        assert!(valid_command(&fw, &c).is_some());
        c.channels[3] = 1.2;
        assert!(valid_command(&fw, &c).is_none(), "throttle above 1");
        c.channels[3] = 0.7;
        c.channels[0] = f64::NEG_INFINITY;
        assert!(valid_command(&fw, &c).is_none());
    }
}
