//! `flightloop px4-sim`: flightloop's plant as PX4 SITL's simulator, over PX4's simulator
//! MAVLink interface (what Gazebo Classic and jMAVSim speak).
//!
//! PX4 connects as a TCP client to port 4560; the simulator sends HIL_SENSOR (every step),
//! HIL_GPS (at the GPS model's rate, with its latency) and HIL_STATE_QUATERNION (ground
//! truth) and reads HIL_ACTUATOR_CONTROLS. A quadrotor's motors are its first four outputs
//! (0..1) in PX4's quad-x order, which is the x500 file's own; a fixed-wing's surfaces and
//! throttle are the outputs of PX4's gazebo-classic plane (see [`surfaces`]). The plant is
//! the one `run` flies: the same vehicle file, the same nonlinear 6-DOF equations and RK4 at
//! 1 kHz, the same sensor model (with a pitot: HIL_SENSOR's differential pressure); only its
//! clock is PX4's here, which is why it is a process of its own and not the `plant` loop: in
//! lockstep (the default, PX4's `lockstep` mode) the simulator sends the sensors of time t
//! and steps to t + dt only when PX4's controls for them have arrived, so sensor time
//! advances exactly as fast as PX4 answers; with `--realtime` it steps on the wall clock
//! with the latest controls.
//!
//! The vehicle starts at rest on the ground at the NED origin (`--home` on the globe),
//! facing north. The ground is a plane at down = 0 that the vehicle cannot go below. A
//! quadrotor whose rotors do not lift it stays there level at its yaw. An airplane stands on
//! its wheels on a runway along its heading: it rolls along it (no sideslip, rolling
//! friction 0.04 of the normal force, never backwards), wings level, and may pitch up to 12
//! degrees (rotating for lift-off), until its lift carries it. Either way the accelerometer
//! reads the ground's reaction too.

use anyhow::{bail, Context, Result};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use glam::DVec3;
use mavlink::dialects::common::*;
use serde::Serialize;

use flightloop_plant::model::{Wind, N_IN};
use flightloop_plant::rigid_body::{rk4, State};
use flightloop_plant::rotation::{euler_to_quat, quat_to_euler};
use flightloop_plant::sensors::{SensorModel, SensorParams};
use flightloop_plant::vehicle::Vehicle;

use crate::bridge::frame::{self, Refusal};
use crate::bridge::telemetry::{isa_pressure_hpa, Home};

/// What `flightloop px4-sim` takes.
#[derive(clap::Args, Debug, Clone)]
pub struct Px4SimArgs {
    /// The vehicle: x500 (PX4's quad-x outputs), aerosonde (PX4's plane outputs) or the path
    /// of a vehicle file.
    #[arg(long, default_value = "x500")]
    pub vehicle: String,
    /// Where to listen for PX4 (PX4's simulator port is 4560).
    #[arg(long, default_value = "127.0.0.1:4560")]
    pub listen: String,
    /// Step on the wall clock with the latest controls instead of PX4's lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Sensor rate [Hz]: one HIL_SENSOR per step (PX4's simulators use 250).
    #[arg(long, default_value_t = 250)]
    pub rate_hz: u32,
    /// Simulated seconds to run, then close the connection (default: until PX4 leaves).
    #[arg(long)]
    pub duration: Option<f64>,
    /// How long to wait for PX4 to connect [s].
    #[arg(long, default_value_t = 120.0)]
    pub wait: f64,
    /// Home: latitude [deg], longitude [deg], altitude above mean sea level [m].
    #[arg(long, num_args = 3, value_delimiter = ',', allow_hyphen_values = true,
          default_values_t = [47.397742, 8.545594, 488.0])]
    pub home: Vec<f64>,
    /// "noisy" (the plant's default sensor model) or "ideal".
    #[arg(long, default_value = "noisy")]
    pub sensors: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where to write trajectory.csv and px4sim.json (default: nowhere).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// What a session did (px4sim.json).
#[derive(Debug, Default, Serialize)]
pub struct Summary {
    pub steps: u64,
    pub sim_time_s: f64,
    pub controls_received: u64,
    /// Controls refused (non-finite or outside -1..1), by reason, and refused frames.
    pub refused: std::collections::BTreeMap<String, u64>,
    /// Lockstep: the longest wait for PX4's controls [ms].
    pub longest_wait_ms: f64,
    pub max_altitude_m: f64,
    pub ended: String,
}

/// Rolling friction of a paved runway under an airplane's tyres (normal force fraction).
const ROLLING_FRICTION: f64 = 0.04;
/// The largest pitch an airplane reaches on its wheels before its tail touches [rad] (12 deg).
const MAX_GROUND_PITCH: f64 = 12.0 * std::f64::consts::PI / 180.0;

/// Integration steps per sensor step (the plant's 1 kHz at 250 Hz sensors).
fn substeps(rate_hz: u32) -> usize {
    (1000 / rate_hz.max(1)).max(1) as usize
}

/// The plant as PX4's simulator.
pub struct Sim {
    pub vehicle: Vehicle,
    pub x: State,
    sensors: SensorModel,
    pub t_s: f64,
    dt: f64,
    substeps: usize,
    pub on_ground: bool,
}

impl Sim {
    pub fn new(vehicle: Vehicle, rate_hz: u32, params: SensorParams, seed: u64) -> Sim {
        Sim {
            vehicle,
            x: State::default(),
            sensors: SensorModel::new(params, seed),
            t_s: 0.0,
            dt: 1.0 / rate_hz as f64,
            substeps: substeps(rate_hz),
            on_ground: true,
        }
    }

    /// Specific force in body axes [m/s^2] with commands `u`: what the accelerometer reads.
    /// On the ground the ground's reaction is in it: a quadrotor at rest reads minus gravity;
    /// an airplane on its wheels reads what moves it along the runway and the reaction
    /// that holds it up.
    fn specific_force(&self, u: &[f64; N_IN]) -> DVec3 {
        let (_, b) = self.vehicle.derivative(&self.x, u, &Wind::default());
        let m = self.vehicle.mass().m;
        match (self.on_ground, &self.vehicle) {
            (false, _) => (b.force() - b.f_grav) / m,
            (true, Vehicle::Quadrotor(_)) => -b.f_grav / m,
            (true, Vehicle::FixedWing(_)) => {
                let r = self.x.r_ib();
                let a = self.runway_acceleration(r * (b.force() / m));
                r.transpose() * (a - r * (b.f_grav / m))
            }
        }
    }

    /// The acceleration [m/s^2, NED] the runway leaves of the free acceleration `a`: none
    /// into the ground or sideways (the wheels), rolling friction against the motion along
    /// the heading, and the airplane does not roll backwards.
    fn runway_acceleration(&self, a: DVec3) -> DVec3 {
        let (_, _, psi) = quat_to_euler(self.x.q);
        let heading = DVec3::new(psi.cos(), psi.sin(), 0.0);
        let rolling = self.x.velocity_ned().dot(heading) > 1e-6;
        // The normal force is what the free motion presses into the ground.
        let friction = ROLLING_FRICTION * a.z.max(0.0);
        let along = a.dot(heading);
        let along = match rolling {
            true => along - friction,
            false => (along - friction).max(0.0),
        };
        heading * along + DVec3::Z * a.z.min(0.0)
    }

    /// One sensor step with commands `u` (RK4 at the plant's rate), then the ground.
    pub fn step(&mut self, u: &[f64; N_IN]) {
        let h = self.dt / self.substeps as f64;
        for _ in 0..self.substeps {
            let v = &self.vehicle;
            let before = self.x.velocity_ned();
            let heading_before = quat_to_euler(self.x.q).2;
            self.x = rk4(&self.x, h, |s| v.derivative(s, u, &Wind::default()).0);
            self.on_ground = self.x.p.z >= 0.0;
            if !self.on_ground {
                continue;
            }
            let (_, theta, psi) = quat_to_euler(self.x.q);
            self.x = match &self.vehicle {
                // It stays at down = 0, level, at rest; the rotors spin on.
                Vehicle::Quadrotor(_) => State {
                    q: euler_to_quat(0.0, 0.0, psi),
                    act: self.x.act,
                    ..State::default()
                },
                // The wheels hold the heading it had (no yaw on the runway).
                Vehicle::FixedWing(_) => self.on_wheels(before, theta, heading_before, h),
            };
        }
        self.t_s += self.dt;
    }

    /// The airplane on its wheels after a step of `h` from NED velocity `before`: at
    /// down = 0, wings level, its pitch between level and the tail's limit (it rotates for
    /// lift-off about its centre of gravity), rolling along its heading with the
    /// acceleration the runway leaves (see `runway_acceleration`).
    fn on_wheels(&self, before: DVec3, theta: f64, psi: f64, h: f64) -> State {
        let x = &self.x;
        let heading = DVec3::new(psi.cos(), psi.sin(), 0.0);
        let a = (x.velocity_ned() - before) / h;
        let a = self.runway_acceleration(a);
        let along = (before.dot(heading) + a.dot(heading) * h).max(0.0);
        let climb = (before.z + a.z * h).min(0.0);
        let v_ned = heading * along + DVec3::Z * climb;
        let pitch = theta.clamp(0.0, MAX_GROUND_PITCH);
        let q_rate = match pitch == theta {
            true => x.w.y,
            false => 0.0,
        };
        let q = euler_to_quat(0.0, pitch, psi);
        State {
            p: DVec3::new(x.p.x, x.p.y, 0.0),
            v: flightloop_plant::rotation::quat_to_rot(q).transpose() * v_ned,
            q,
            w: DVec3::new(0.0, q_rate, 0.0),
            act: x.act,
        }
    }

    /// The sensors now.
    pub fn read(&mut self, u: &[f64; N_IN]) -> flightloop_plant::sensors::Reading {
        let f = self.specific_force(u);
        let va = self.air().va;
        self.sensors.sample(self.t_s, self.dt, &self.x, f, va)
    }

    /// The air about the vehicle (still air: airspeed is the velocity).
    pub fn air(&self) -> flightloop_plant::model::Air {
        flightloop_plant::model::Air::of(&self.x, &Wind::default(), self.air_density())
    }

    /// The air density of the vehicle's model [kg/m^3] (ISA sea level for a quadrotor).
    pub fn air_density(&self) -> f64 {
        match &self.vehicle {
            Vehicle::FixedWing(v) => v.p.aero.rho,
            Vehicle::Quadrotor(_) => ISA_RHO0,
        }
    }
}

/// ISA sea-level air density [kg/m^3]: PX4 turns a differential pressure into indicated
/// airspeed with it.
const ISA_RHO0: f64 = 1.225;

/// HIL_SENSOR of a reading at `t_us`.
/// The pitot's differential pressure is the dynamic pressure of the measured airspeed
/// (`rho`, the vehicle's air density), signed as the airspeed's noise may make it.
pub fn hil_sensor(
    r: &flightloop_plant::sensors::Reading,
    rho: f64,
    home: &Home,
    t_us: u64,
) -> MavMessage {
    let alt = home.alt_m + r.baro_alt;
    MavMessage::HIL_SENSOR(HIL_SENSOR_DATA {
        time_usec: t_us,
        xacc: r.accel.x as f32,
        yacc: r.accel.y as f32,
        zacc: r.accel.z as f32,
        xgyro: r.gyro.x as f32,
        ygyro: r.gyro.y as f32,
        zgyro: r.gyro.z as f32,
        // Normalised field to gauss (about 0.5 at mid latitudes), as the bridge's HIGHRES_IMU.
        xmag: (r.mag.x * 0.5) as f32,
        ymag: (r.mag.y * 0.5) as f32,
        zmag: (r.mag.z * 0.5) as f32,
        abs_pressure: isa_pressure_hpa(alt) as f32,
        diff_pressure: (0.5 * rho * r.airspeed * r.airspeed.abs() / 100.0) as f32,
        pressure_alt: alt as f32,
        temperature: 15.0,
        // Accelerometer, gyro, magnetometer, pressures, pressure altitude, temperature.
        fields_updated: HilSensorUpdatedFlags::from_bits_truncate(0x1FFF),
    })
}

fn cm_s(x: f64) -> i16 {
    (x * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// HIL_GPS of a fix.
pub fn hil_gps(r: &flightloop_plant::sensors::Reading, home: &Home, t_us: u64) -> MavMessage {
    let (p, v) = (r.gps_position, r.gps_velocity);
    let (lat, lon) = home.lat_lon(p.x, p.y);
    let ground = v.x.hypot(v.y);
    MavMessage::HIL_GPS(HIL_GPS_DATA {
        time_usec: t_us,
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: ((home.alt_m - p.z) * 1000.0).round() as i32,
        // HDOP and VDOP 1.0 (x 100).
        eph: 100,
        epv: 100,
        vel: (ground * 100.0).round().min(65534.0) as u16,
        vn: cm_s(v.x),
        ve: cm_s(v.y),
        vd: cm_s(v.z),
        cog: match ground > 0.1 {
            true => (v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0) as u16 % 36000,
            false => u16::MAX,
        },
        fix_type: 3,
        satellites_visible: 10,
    })
}

/// HIL_STATE_QUATERNION: the true state (PX4 logs it as ground truth).
pub fn hil_state(sim: &Sim, u: &[f64; N_IN], home: &Home, t_us: u64) -> MavMessage {
    let x = &sim.x;
    let v = x.velocity_ned();
    let (lat, lon) = home.lat_lon(x.p.x, x.p.y);
    let f = sim.specific_force(u);
    let air = sim.air();
    let mg = |a: f64| (a / 9.80665 * 1000.0).round().clamp(-32768.0, 32767.0) as i16;
    MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
        time_usec: t_us,
        attitude_quaternion: x.q.map(|c| c as f32),
        rollspeed: x.w.x as f32,
        pitchspeed: x.w.y as f32,
        yawspeed: x.w.z as f32,
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: ((home.alt_m - x.p.z) * 1000.0).round() as i32,
        vx: cm_s(v.x),
        vy: cm_s(v.y),
        vz: cm_s(v.z),
        // cm/s; indicated: the airspeed of the same dynamic pressure at ISA sea level.
        ind_airspeed: cm_s((2.0 * air.qbar / ISA_RHO0).sqrt()) as u16,
        true_airspeed: cm_s(air.va) as u16,
        xacc: mg(f.x),
        yacc: mg(f.y),
        zacc: mg(f.z),
    })
}

/// Output `i` of HIL_ACTUATOR_CONTROLS, or why it is refused (PX4's outputs are -1..1).
fn output(c: &HIL_ACTUATOR_CONTROLS_DATA, i: usize) -> Result<f64, &'static str> {
    let x = c.controls[i] as f64;
    if !x.is_finite() {
        return Err("non_finite_control");
    }
    if !(-1.0..=1.0).contains(&x) {
        return Err("control_out_of_range");
    }
    Ok(x)
}

/// The motor commands of HIL_ACTUATOR_CONTROLS (its first four outputs, 0..1, in PX4's
/// quad-x order), or why they are refused.
pub fn motors(c: &HIL_ACTUATOR_CONTROLS_DATA) -> Result<[f64; N_IN], &'static str> {
    let mut u = [0.0; N_IN];
    for (i, v) in u.iter_mut().enumerate() {
        *v = output(c, i)?.clamp(0.0, 1.0);
    }
    Ok(u)
}

/// PX4's outputs of its gazebo-classic plane (airframe 1030_gazebo-classic_plane, PX4 1.14
/// and later): `PWM_MAIN_FUNCn` is HIL_ACTUATOR_CONTROLS output n - 1. Output 2 is servo 4,
/// the rudder (`CA_SV_CS3`, yaw torque +1); 4 is motor 1; 5 and 6 are servos 1 and 2, the
/// left and right ailerons (`CA_SV_CS0` / `CS1`, roll torque -0.5 / +0.5); 7 is servo 3,
/// the elevator (`CA_SV_CS2`, pitch torque +1). Outputs 3 and 8 are the flaps, which the
/// Aerosonde model does not have: they are ignored.
pub const PLANE_RUDDER: usize = 2;
pub const PLANE_THROTTLE: usize = 4;
pub const PLANE_AILERON_LEFT: usize = 5;
pub const PLANE_AILERON_RIGHT: usize = 6;
pub const PLANE_ELEVATOR: usize = 7;

/// The fixed-wing's inputs (delta_e, delta_a, delta_r [rad], delta_t) from PX4's plane
/// outputs, a servo's -1..1 spanning the surfaces' +-`max_deflection` [rad].
///
/// The signs: PX4's positive torques are right wing down, nose up and nose right. In the
/// chapter's (and Beard & McLain's) convention a positive aileron rolls right
/// (C_ell_delta_a > 0) and positive elevator and rudder pitch the nose down and yaw it left
/// (C_m_delta_e, C_n_delta_r < 0), so the elevator and rudder change sign.
pub fn surfaces(
    c: &HIL_ACTUATOR_CONTROLS_DATA,
    max_deflection: f64,
) -> Result<[f64; N_IN], &'static str> {
    let [r, t, al, ar, e] = [
        PLANE_RUDDER,
        PLANE_THROTTLE,
        PLANE_AILERON_LEFT,
        PLANE_AILERON_RIGHT,
        PLANE_ELEVATOR,
    ]
    .map(|i| output(c, i));
    let m = max_deflection;
    Ok([-m * e?, m * 0.5 * (ar? - al?), -m * r?, t?.clamp(0.0, 1.0)])
}

/// The vehicle's inputs from PX4's outputs.
pub fn inputs(v: &Vehicle, c: &HIL_ACTUATOR_CONTROLS_DATA) -> Result<[f64; N_IN], &'static str> {
    match v {
        Vehicle::Quadrotor(_) => motors(c),
        Vehicle::FixedWing(f) => surfaces(c, f.p.actuators.max_deflection_rad),
    }
}

/// Reads frames from PX4's TCP stream into `tx` (a thread: the simulator never blocks on
/// the socket while it steps in real time).
fn reader(mut s: TcpStream, tx: mpsc::Sender<Result<MavMessage, Refusal>>) {
    let mut buf: Vec<u8> = Vec::with_capacity(4096);
    let mut chunk = [0u8; 2048];
    loop {
        let n = match s.read(&mut chunk) {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        buf.extend_from_slice(&chunk[..n]);
        loop {
            // Skip to the next MAVLink 2 start marker; what is skipped is refused.
            match buf.iter().position(|&b| b == 0xFD) {
                Some(0) => {}
                Some(k) => {
                    buf.drain(..k);
                    if tx.send(Err(Refusal::NotMavlink)).is_err() {
                        return;
                    }
                }
                None => {
                    if !buf.is_empty() {
                        buf.clear();
                        if tx.send(Err(Refusal::NotMavlink)).is_err() {
                            return;
                        }
                    }
                    break;
                }
            }
            match frame::next(&buf, None) {
                // Not all of it yet.
                (Err(Refusal::Truncated), 0) => break,
                (r, used) => {
                    buf.drain(..used.max(1));
                    if tx.send(r.map(|f| f.msg)).is_err() {
                        return;
                    }
                }
            }
        }
    }
}

fn send(s: &mut TcpStream, msg: &MavMessage, seq: &mut u8, out: &mut Vec<u8>) -> Result<()> {
    // System 1, component 51 (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY is 197; PX4 ignores the
    // simulator's ids).
    frame::encode(msg, 1, 51, *seq, None, out);
    *seq = seq.wrapping_add(1);
    s.write_all(out)?;
    Ok(())
}

/// The session's sensor model and home from `a`, every option checked with its reason.
fn checked(a: &Px4SimArgs) -> Result<(SensorParams, Home)> {
    if !(50..=1000).contains(&a.rate_hz) || 1000 % a.rate_hz != 0 {
        bail!(
            "--rate-hz {}: give a divisor of 1000 between 50 and 1000 (the plant integrates at 1 kHz)",
            a.rate_hz
        );
    }
    let params = match a.sensors.as_str() {
        "noisy" => SensorParams::default(),
        "ideal" => SensorParams {
            ideal: true,
            ..SensorParams::default()
        },
        s => bail!("--sensors {s:?}: give noisy or ideal"),
    };
    let [lat, lon, alt] = a.home[..] else {
        bail!("--home: give lat,lon,alt");
    };
    // HIL_GPS carries degrees * 1e7 and millimetres in 32-bit integers, and the barometer's
    // pressure needs an altitude the standard atmosphere covers.
    if !(lat.abs() <= 90.0 && lon.abs() <= 180.0 && (-500.0..=20_000.0).contains(&alt)) {
        bail!("--home {lat},{lon},{alt}: give latitude -90..90 deg, longitude -180..180 deg and altitude -500..20000 m");
    }
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration {d}: give a positive number of simulated seconds (or leave it out: until PX4 leaves)");
        }
    }
    if !(a.wait.is_finite() && (0.0..=86_400.0).contains(&a.wait)) {
        bail!("--wait {}: give 0 to 86400 s", a.wait);
    }
    let home = Home {
        lat_deg: lat,
        lon_deg: lon,
        alt_m: alt,
    };
    Ok((params, home))
}

/// `flightloop px4-sim`.
pub fn main(a: &Px4SimArgs) -> Result<()> {
    let vehicle = Vehicle::load(&a.vehicle).map_err(|e| anyhow::anyhow!("--vehicle: {e}"))?;
    let px4_target = match vehicle {
        Vehicle::Quadrotor(_) => "make px4_sitl none_iris",
        Vehicle::FixedWing(_) => "PX4_SIM_MODEL=gazebo-classic_plane, PX4's plane outputs",
    };
    let (params, home) = checked(a)?;
    let listener = TcpListener::bind(&a.listen)
        .with_context(|| format!("--listen: cannot bind {}", a.listen))?;
    eprintln!(
        "flightloop px4-sim: {} on {}, {}; waiting for PX4 ({px4_target})",
        a.vehicle,
        listener.local_addr()?,
        if a.realtime { "real time" } else { "lockstep" }
    );
    listener.set_nonblocking(true)?;
    let until = Instant::now() + Duration::from_secs_f64(a.wait.max(0.0));
    let stream = loop {
        match listener.accept() {
            Ok((s, _)) => break s,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if Instant::now() > until {
                    bail!(
                        "no PX4 connected to {} within {} s (start PX4 SITL without a simulator: {px4_target})",
                        a.listen,
                        a.wait
                    );
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => return Err(e.into()),
        }
    };
    stream.set_nonblocking(false)?;
    stream.set_nodelay(true)?;
    let (tx, rx) = mpsc::channel();
    let r = stream.try_clone()?;
    std::thread::spawn(move || reader(r, tx));
    let mut sim = Sim::new(vehicle, a.rate_hz, params, a.seed);
    let summary = fly(&mut sim, stream, rx, a, &home)?;
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)?;
        std::fs::write(
            dir.join("px4sim.json"),
            serde_json::to_string_pretty(&summary)?,
        )?;
    }
    eprintln!("flightloop px4-sim: {}", summary.ended);
    Ok(())
}

fn fly(
    sim: &mut Sim,
    mut s: TcpStream,
    rx: mpsc::Receiver<Result<MavMessage, Refusal>>,
    a: &Px4SimArgs,
    home: &Home,
) -> Result<Summary> {
    let mut sum = Summary::default();
    let (mut seq, mut out) = (0u8, Vec::with_capacity(300));
    let mut traj = match &a.out {
        Some(d) => Some(trajectory_file(d)?),
        None => None,
    };
    let mut u = [0.0; N_IN];
    let end_s = a.duration.unwrap_or(f64::INFINITY);
    let period = Duration::from_secs_f64(1.0 / a.rate_hz as f64);
    let mut next_wall = Instant::now();
    loop {
        let t_us = (sim.t_s * 1e6).round() as u64;
        let r = sim.read(&u);
        let mut msgs = vec![hil_sensor(&r, sim.air_density(), home, t_us)];
        if r.gps_new {
            msgs.push(hil_gps(&r, home, t_us));
        }
        msgs.push(hil_state(sim, &u, home, t_us));
        // A write that fails is PX4 gone (it closes the socket when it stops).
        if msgs
            .iter()
            .any(|m| send(&mut s, m, &mut seq, &mut out).is_err())
        {
            sum.ended = "PX4 closed the connection".into();
            break;
        }
        // Lockstep: wait for the controls that answer these sensors. Real time: take what
        // came, step on the wall clock.
        let waited = Instant::now();
        if !take_controls(&sim.vehicle, &rx, a.realtime, &mut u, &mut sum) {
            sum.ended = "PX4 closed the connection".into();
            return finish(sum, sim, traj);
        }
        sum.longest_wait_ms = sum
            .longest_wait_ms
            .max(waited.elapsed().as_secs_f64() * 1e3);
        sim.step(&u);
        sum.steps += 1;
        sum.max_altitude_m = sum.max_altitude_m.max(-sim.x.p.z);
        if let Some(f) = &mut traj {
            trajectory_row(f, sim)?;
        }
        if sim.t_s >= end_s - 1e-9 {
            sum.ended = format!("{:.3} simulated seconds flown", sim.t_s);
            break;
        }
        if a.realtime {
            next_wall += period;
            if let Some(d) = next_wall.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
    }
    finish(sum, sim, traj)
}

/// `trajectory.csv` in `dir`, its header written.
fn trajectory_file(dir: &std::path::Path) -> Result<std::io::BufWriter<std::fs::File>> {
    std::fs::create_dir_all(dir)?;
    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("trajectory.csv"))?);
    writeln!(f, "t_s,pn,pe,pd,vn,ve,vd,q0,qx,qy,qz,p,q,r")?;
    Ok(f)
}

/// One row of `trajectory.csv`: the simulator's time and state.
fn trajectory_row(f: &mut impl Write, sim: &Sim) -> Result<()> {
    let x = &sim.x;
    let v = x.velocity_ned();
    writeln!(
        f,
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        sim.t_s,
        x.p.x,
        x.p.y,
        x.p.z,
        v.x,
        v.y,
        v.z,
        x.q[0],
        x.q[1],
        x.q[2],
        x.q[3],
        x.w.x,
        x.w.y,
        x.w.z
    )?;
    Ok(())
}

/// The controls that came (real time), or the ones answering the last sensors (lockstep:
/// waits for them), into `u`; false when PX4 has gone.
fn take_controls(
    vehicle: &Vehicle,
    rx: &mpsc::Receiver<Result<MavMessage, Refusal>>,
    realtime: bool,
    u: &mut [f64; N_IN],
    sum: &mut Summary,
) -> bool {
    loop {
        let m = match realtime {
            true => match rx.try_recv() {
                Ok(m) => m,
                Err(mpsc::TryRecvError::Empty) => return true,
                Err(mpsc::TryRecvError::Disconnected) => return false,
            },
            false => match rx.recv() {
                Ok(m) => m,
                Err(_) => return false,
            },
        };
        match m {
            Ok(MavMessage::HIL_ACTUATOR_CONTROLS(c)) => match inputs(vehicle, &c) {
                Ok(m) => {
                    *u = m;
                    sum.controls_received += 1;
                    if !realtime {
                        return true;
                    }
                }
                Err(why) => *sum.refused.entry(why.into()).or_default() += 1,
            },
            Ok(_) => {}
            Err(r) => *sum.refused.entry(r.name().into()).or_default() += 1,
        }
    }
}

fn finish(
    mut sum: Summary,
    sim: &Sim,
    traj: Option<std::io::BufWriter<std::fs::File>>,
) -> Result<Summary> {
    sum.sim_time_s = sim.t_s;
    if let Some(mut f) = traj {
        f.flush()?;
    }
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn x500() -> Sim {
        let p = SensorParams {
            ideal: true,
            ..SensorParams::default()
        };
        Sim::new(Vehicle::load("x500").unwrap(), 250, p, 1)
    }

    #[test]
    fn at_rest_on_the_ground_the_accelerometer_reads_minus_g() {
        let mut s = x500();
        for _ in 0..250 {
            s.step(&[0.0; 4]);
        }
        let r = s.read(&[0.0; 4]);
        assert!(s.on_ground);
        assert_eq!(s.x.p, DVec3::ZERO);
        assert!((r.accel.z + 9.81).abs() < 1e-9, "{}", r.accel);
    }

    #[test]
    fn full_throttle_climbs_as_thrust_over_weight_says() {
        // x500: T = 4 k w_max^2 = 34.19 N on 2.064 kg: a = T/m - g = 6.75 m/s^2. From rest
        // with the motors' 12.5 ms lag (the weight is lifted about 18 ms in), one second
        // climbs 0.5 a (1 - tau_eff)^2 with tau_eff between 0 and 40 ms: 3.11..3.38 m.
        let mut s = x500();
        for _ in 0..250 {
            s.step(&[1.0; 4]);
        }
        let h = -s.x.p.z;
        assert!((3.11..3.38).contains(&h), "{h} m");
        assert!(!s.on_ground);
    }

    fn aerosonde() -> Sim {
        let p = SensorParams {
            ideal: true,
            ..SensorParams::default()
        };
        Sim::new(Vehicle::load("aerosonde").unwrap(), 250, p, 1)
    }

    fn plane_controls(pairs: &[(usize, f32)]) -> HIL_ACTUATOR_CONTROLS_DATA {
        let mut c = HIL_ACTUATOR_CONTROLS_DATA::default();
        for &(i, v) in pairs {
            c.controls[i] = v;
        }
        c
    }

    #[test]
    fn px4s_plane_outputs_turn_the_aerosonde_the_way_px4_means() {
        // In level flight at 25 m/s, each of PX4's positive torques (right wing down, nose
        // up, nose right) must accelerate the plant's body rate about that axis positively,
        // against the same flight with the surfaces at zero.
        let sim = aerosonde();
        let Vehicle::FixedWing(fw) = &sim.vehicle else {
            unreachable!()
        };
        let m = fw.p.actuators.max_deflection_rad;
        let x = State {
            p: DVec3::new(0.0, 0.0, -100.0),
            v: DVec3::new(25.0, 0.0, 0.0),
            ..State::default()
        };
        let w_dot = |pairs: &[(usize, f32)]| {
            let u = surfaces(&plane_controls(pairs), m).unwrap();
            sim.vehicle.derivative(&x, &u, &Wind::default()).0.w
        };
        let base = w_dot(&[(PLANE_THROTTLE, 0.5)]);
        let roll = w_dot(&[
            (PLANE_THROTTLE, 0.5),
            (PLANE_AILERON_LEFT, -0.5),
            (PLANE_AILERON_RIGHT, 0.5),
        ]) - base;
        let pitch = w_dot(&[(PLANE_THROTTLE, 0.5), (PLANE_ELEVATOR, 0.5)]) - base;
        let yaw = w_dot(&[(PLANE_THROTTLE, 0.5), (PLANE_RUDDER, 0.5)]) - base;
        assert!(roll.x > 1.0, "roll {roll}");
        assert!(pitch.y > 1.0, "pitch {pitch}");
        assert!(yaw.z > 0.1, "yaw {yaw}");
        // Full servo travel is the surfaces' full deflection; the flaps (3, 8) change nothing.
        let u = surfaces(
            &plane_controls(&[
                (PLANE_ELEVATOR, 1.0),
                (3, 1.0),
                (8, -1.0),
                (PLANE_THROTTLE, -0.3),
            ]),
            m,
        )
        .unwrap();
        assert_eq!(u, [-m, 0.0, 0.0, 0.0]);
        assert_eq!(
            surfaces(&plane_controls(&[(PLANE_AILERON_LEFT, f32::NAN)]), m),
            Err("non_finite_control")
        );
        assert_eq!(
            surfaces(&plane_controls(&[(PLANE_RUDDER, 1.5)]), m),
            Err("control_out_of_range")
        );
    }

    #[test]
    fn an_airplane_rests_on_its_wheels_then_rolls_down_the_runway_and_lifts_off() {
        let mut s = aerosonde();
        let Vehicle::FixedWing(fw) = s.vehicle.clone() else {
            unreachable!()
        };
        let m = fw.p.actuators.max_deflection_rad;
        // At rest, throttle closed: it stays where it stands, the accelerometer reads -g.
        for _ in 0..250 {
            s.step(&[0.0; 4]);
        }
        let r = s.read(&[0.0; 4]);
        assert!(s.on_ground);
        assert!(s.x.p.length() < 1e-9, "{}", s.x.p);
        assert!(
            (r.accel - DVec3::new(0.0, 0.0, -9.81)).length() < 1e-9,
            "{}",
            r.accel
        );
        // Full throttle, PX4's elevator a quarter nose up: it rolls north, on the ground,
        // faster and faster, until it flies.
        let u = surfaces(
            &plane_controls(&[(PLANE_THROTTLE, 1.0), (PLANE_ELEVATOR, 0.25)]),
            m,
        )
        .unwrap();
        let (mut v_prev, mut lift_off) = (0.0, None);
        for k in 0..250 * 20 {
            s.step(&u);
            let v = s.x.velocity_ned();
            if s.on_ground {
                assert_eq!(s.x.p.z, 0.0);
                assert!(
                    s.x.p.y.abs() < 1e-6 && v.y.abs() < 1e-6,
                    "{:?} {v:?}",
                    s.x.p
                );
                assert!(v.x >= v_prev - 1e-9, "slowed from {v_prev} to {}", v.x);
                v_prev = v.x;
            } else if lift_off.is_none() {
                lift_off = Some((k, v.x));
            }
            if -s.x.p.z > 10.0 {
                break;
            }
        }
        let (k, v_lo) = lift_off.expect("no lift-off in 20 s");
        // It cannot fly before the lift at its largest ground pitch carries the weight.
        let a = &fw.p.aero;
        let cl = (0..=12)
            .map(|d| fw.c_l((d as f64).to_radians()) + a.c_l_delta_e * u[0])
            .fold(f64::MIN, f64::max);
        let v_min = (2.0 * fw.mass.m * fw.p.mass.g / (a.rho * a.s * cl)).sqrt();
        assert!(
            v_lo > 0.95 * v_min,
            "lift-off at {v_lo} m/s, {v_min} m/s needed"
        );
        assert!(k < 250 * 15, "lift-off after {} s", k as f64 / 250.0);
        assert!(-s.x.p.z > 10.0, "it climbs: {} m", -s.x.p.z);
    }

    #[test]
    fn controls_outside_the_outputs_range_are_refused() {
        let mut c = HIL_ACTUATOR_CONTROLS_DATA::default();
        c.controls[0] = f32::NAN;
        assert_eq!(motors(&c), Err("non_finite_control"));
        c.controls[0] = 3.0;
        assert_eq!(motors(&c), Err("control_out_of_range"));
        c.controls[..4].copy_from_slice(&[0.5, 0.6, -0.2, 1.0]);
        assert_eq!(motors(&c), Ok([0.5, 0.6f32 as f64, 0.0, 1.0]));
    }
}
