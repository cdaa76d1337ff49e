//! The fixed-wing flight stack as loop kinds (successive loop closure, Figure 1.13): guidance
//! (L1 pure pursuit on lines and a loiter circle, (1.108)-(1.110)) hands airspeed, altitude
//! and bank inward; the autopilot turns them into an attitude setpoint and throttle (altitude
//! to pitch, airspeed to throttle, with the pitch limited to keep alpha below stall); the
//! attitude loop runs the quaternion law (1.62-1.66) and maps the torque demand to the
//! surfaces with the vehicle's control derivatives at the current dynamic pressure.

use crate::msg::{ActuatorCommand, AttitudeSetpoint, Sensors, VehicleState, VelocitySetpoint};
use crate::quad::{attitude_bandwidths, gain, perr, port, rad_s, vehicle_param, ZETA};
use flightloop_loops::laws::airplane::coordinated_turn_rates;
use flightloop_loops::laws::airplane::{level_turn_pitch, AirplaneGains, AirplaneVelocity};
use flightloop_loops::laws::attitude::{quat, second_order_bandwidth, Attitude, AttitudeLaw};
use flightloop_loops::laws::estimator::AttitudeFilter;
use flightloop_loops::laws::l1::{linearised, L1};
use flightloop_loops::laws::path::{CrossTrack, PathManager, MAX_WP};
use flightloop_loops::laws::servo::{LqrServo, Observer};
use flightloop_loops::laws::throttle::ThrottlePi;
use flightloop_plant::fixedwing::FixedWing;
use flightloop_plant::rotation::{euler_to_quat, quat_to_euler};
use flightloop_plant::trim::{trim, TrimRequest};
use flightloop_plant::Vehicle;
use flightloop_runtime::config::{KindInfo, PortDecl};
use flightloop_runtime::lockstep::time_ns;
use flightloop_runtime::msg::{failsafe_flag, Message};
use flightloop_runtime::node::{Bandwidth, Builder, Loop, NodeContext, NodeError};
use flightloop_runtime::param::{ParamSpec, ParamType, Range};
use flightloop_runtime::periodic::Release;
use flightloop_runtime::port::{Publisher, Received, Subscriber};
use flightloop_runtime::stats::ErrorStat;
use glam::{DQuat, DVec2, DVec3};
use std::collections::BTreeMap;

const VEHICLE: ParamSpec = vehicle_param("\"aerosonde\"");

const VA_TRIM: ParamSpec = ParamSpec::real(
    "va_trim",
    Range::positive(200.0),
    "m/s",
    "25.0",
    "airspeed of the level trim the loop is designed about",
);

const KP_V: ParamSpec = gain(
    "kp_v",
    10.0,
    "1/(m/s)",
    "0.08",
    "airspeed to throttle P gain",
);
const KI_V: ParamSpec = gain("ki_v", 10.0, "1/m", "0.02", "airspeed to throttle I gain");

const fn pitch_limits(min: &'static str, max: &'static str) -> [ParamSpec; 2] {
    [
        ParamSpec::real(
            "pitch_min_deg",
            Range::closed(-89.0, 0.0),
            "deg",
            min,
            "lowest pitch commanded",
        ),
        ParamSpec::real(
            "pitch_max_deg",
            Range::closed(0.0, 89.0),
            "deg",
            max,
            "highest pitch commanded (keeps alpha below stall)",
        ),
    ]
}

const fn bank_max(default: &'static str) -> ParamSpec {
    ParamSpec::real(
        "bank_max_deg",
        Range::positive(80.0),
        "deg",
        default,
        "bank limit (sets the tightest turn, V^2 / (g tan(bank_max)))",
    )
}

const WN_ROLL: ParamSpec = rad_s("wn_roll", "8.0", "natural frequency of the roll loop");
const WN_PITCH: ParamSpec = rad_s("wn_pitch", "8.0", "natural frequency of the pitch loop");
const WN_YAW: ParamSpec = rad_s("wn_yaw", "4.0", "natural frequency of the yaw loop");

const GUIDANCE_PARAMS: &[ParamSpec] = &[
    ParamSpec::of("waypoints", ParamType::Points { dim: 2, max: MAX_WP, range: Range::closed(-1e6, 1e6) }, "m", "[]", "waypoints north-east, flown as legs before the loiter circle (fewer than 2: straight to the circle)"),
    ParamSpec::real("fillet_m", Range::closed(0.0, 1e5), "m", "0.0", "radius of the arcs joining the legs (0: sharp corners)"),
    ParamSpec::of("circle_center", ParamType::Vector { len: 2, range: Range::closed(-1e6, 1e6) }, "m", "[0.0, 0.0]", "loiter circle centre, north-east"),
    ParamSpec::real("radius_m", Range::positive(1e5), "m", "300.0", "loiter circle radius"),
    ParamSpec::of("clockwise", ParamType::Bool, "", "true", "loiter direction seen from above"),
    ParamSpec::real("l1_m", Range::positive(1e4), "m", "100.0", "L1 distance (1.108); give it or l1_period_s, not both"),
    ParamSpec::real("l1_period_s", Range::positive(1e3), "s", "20.0", "period of the linearised L1 response (1.109), from which L1 is chosen; instead of l1_m"),
    ParamSpec::real("l1_damping", Range::positive(5.0), "", "0.7071067811865476", "damping of the L1 response, with l1_period_s"),
    bank_max("15.0"),
    ParamSpec::real("airspeed", Range::positive(200.0), "m/s", "25.0", "commanded airspeed").live(),
    ParamSpec::real("altitude_m", Range::closed(-500.0, 20_000.0), "m", "100.0", "commanded altitude").live(),
    ParamSpec::of("steps", ParamType::Points { dim: 3, max: 4, range: Range::closed(-1e6, 1e6) }, "s, m/s, m", "[]", "reference steps [t_s, d_airspeed, d_altitude] added from time t_s"),
];

const AUTOPILOT_PARAMS: &[ParamSpec] = &{
    let [pmin, pmax] = pitch_limits("-15.0", "20.0");
    [
        VEHICLE,
        VA_TRIM,
        gain("kp_h", 10.0, "rad/m", "0.02", "altitude to pitch P gain").live(),
        gain(
            "ki_h",
            10.0,
            "rad/(m s)",
            "0.002",
            "altitude to pitch I gain",
        )
        .live(),
        gain(
            "kd_h",
            10.0,
            "rad s/m",
            "0.03",
            "altitude to pitch D gain (on the climb rate)",
        )
        .live(),
        KP_V,
        KI_V,
        pmin,
        pmax,
        ParamSpec::of(
            "lift_ff",
            ParamType::Bool,
            "",
            "true",
            "adds the pitch of the commanded bank's lift increment (level_turn_pitch)",
        ),
    ]
};

const FW_VELOCITY_PARAMS: &[ParamSpec] = &{
    let [pmin, pmax] = pitch_limits("-15.0", "20.0");
    [
        VEHICLE,
        VA_TRIM,
        gain(
            "kp_vy",
            10.0,
            "rad/(m/s)",
            "0.042",
            "lateral velocity error to bank, P (1.70)",
        ),
        gain(
            "ki_vy",
            10.0,
            "rad/m",
            "0.0",
            "lateral velocity error to bank, I",
        ),
        gain(
            "kp_vz",
            10.0,
            "rad/(m/s)",
            "0.03",
            "vertical velocity error to pitch, P (1.70)",
        ),
        gain(
            "ki_vz",
            10.0,
            "rad/m",
            "0.01",
            "vertical velocity error to pitch, I",
        ),
        gain(
            "kp_vr",
            10.0,
            "rad/(m/s)",
            "0.0",
            "side-slip velocity to yaw rate, P",
        ),
        gain(
            "ki_vr",
            10.0,
            "rad/m",
            "0.0",
            "side-slip velocity to yaw rate, I",
        ),
        gain(
            "kp_z",
            10.0,
            "1/s",
            "0.0",
            "altitude error to climb rate (0: follow the guidance's vertical velocity)",
        ),
        gain(
            "kv_z",
            10.0,
            "",
            "0.0",
            "authority limiting gain on the vertical channel (1.71-1.72)",
        ),
        bank_max("25.0"),
        pmin,
        pmax,
        KP_V,
        KI_V,
    ]
};

const FW_ATTITUDE_PARAMS: &[ParamSpec] = &[
    VEHICLE,
    VA_TRIM,
    WN_ROLL,
    WN_PITCH,
    WN_YAW,
    ZETA,
    gain(
        "ki",
        100.0,
        "1/s",
        "1.0",
        "integral action, as a fraction of wn^2",
    ),
    ParamSpec::real(
        "decay_s",
        Range::positive(1e3),
        "s",
        "1.0",
        "time constant of the return to the trim when the setpoint goes stale",
    ),
];

/// fw.lqr's parameters first, fw.lqg's extra ones after them.
const SERVO_PARAMS: [ParamSpec; 16] = [
    VEHICLE,
    VA_TRIM,
    ParamSpec::of(
        "x_max",
        ParamType::Vector {
            len: 5,
            range: Range::positive(1e4),
        },
        "m/s, rad, rad/s, rad, m",
        "[2.0, 0.1, 0.5, 0.2, 5.0]",
        "Bryson's rule: largest acceptable (u, alpha, q, theta, h) deviations",
    ),
    ParamSpec::of(
        "xi_max",
        ParamType::Vector {
            len: 2,
            range: Range::positive(1e6),
        },
        "m s, m s",
        "[5.0, 20.0]",
        "Bryson's rule: largest acceptable integrated airspeed and altitude errors",
    ),
    ParamSpec::of(
        "u_max",
        ParamType::Vector {
            len: 2,
            range: Range::positive(10.0),
        },
        ", rad",
        "[0.3, 0.15]",
        "Bryson's rule: largest acceptable (delta_t, delta_e) deviations",
    ),
    ParamSpec::real(
        "rho",
        Range::positive(1e6),
        "",
        "1.0",
        "weight of the input cost against the state cost (1.77)",
    ),
    WN_ROLL,
    WN_YAW,
    ZETA,
    ParamSpec::of(
        "feedforward",
        ParamType::Bool,
        "",
        "false",
        "adds the reference to the state error (else it acts through the integrators only)",
    ),
    ParamSpec::real(
        "sigma_w",
        Range::positive(100.0),
        "",
        "0.2",
        "Kalman design: process noise intensity",
    ),
    ParamSpec::real(
        "sigma_va",
        Range::positive(100.0),
        "m/s",
        "0.2",
        "Kalman design: airspeed sensor noise",
    ),
    ParamSpec::real(
        "sigma_h",
        Range::positive(1e3),
        "m",
        "0.3",
        "Kalman design: baro altitude noise",
    ),
    ParamSpec::real(
        "sigma_q",
        Range::positive(10.0),
        "rad/s",
        "0.01",
        "Kalman design: pitch-rate gyro noise",
    ),
    gain(
        "kp_att",
        100.0,
        "1/s",
        "2.0",
        "attitude filter: accelerometer / magnetometer correction gain",
    ),
    gain(
        "ki_att",
        100.0,
        "1/s^2",
        "0.5",
        "attitude filter: gyro bias gain",
    ),
];
const LQR_PARAMS: &[ParamSpec] = SERVO_PARAMS.split_at(10).0;
const LQG_PARAMS: &[ParamSpec] = &SERVO_PARAMS;

const HINF_PARAMS: &[ParamSpec] = &[
    VEHICLE,
    VA_TRIM,
    ParamSpec::real(
        "ws_m",
        Range::positive(1e3),
        "",
        "1.5",
        "W_s: high-frequency bound on the sensitivity, M (1.95-1.100)",
    ),
    ParamSpec::real(
        "ws_wb",
        Range::positive(1e3),
        "rad/s",
        "5.0",
        "W_s: desired bandwidth, w_B",
    ),
    ParamSpec::real(
        "ws_a",
        Range::positive(1.0),
        "",
        "0.001",
        "W_s: low-frequency bound on the sensitivity, A",
    ),
    ParamSpec::real(
        "wu",
        Range::positive(1e3),
        "",
        "0.5",
        "W_u: constant weight on the control effort",
    ),
    WN_ROLL,
    WN_YAW,
    ZETA,
];

/// The fixed-wing kinds.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    vec![
        (
            KindInfo {
                name: "fw.guidance",
                description: "L1 guidance (1.108-1.110) on waypoint legs, joined by arcs of radius fillet_m when given, then a loiter circle; L1 given as l1_m or chosen from the response (1.109) as l1_period_s with l1_damping; radii below V^2 / (g tan(bank_max)) refused",
                params: GUIDANCE_PARAMS,
                inputs: vec![port("state", "state", false)],
                outputs: vec![port("guidance_sp", "guidance_sp", false)],
            },
            build_guidance as Builder,
        ),
        (
            KindInfo {
                name: "fw.autopilot",
                description: "altitude to pitch (with the lift increment of the commanded bank, (1.110), unless lift_ff = false), airspeed to throttle, bank and coordinated yaw rate to an attitude setpoint",
                params: AUTOPILOT_PARAMS,
                inputs: vec![port("state", "state", false), port("sensors", "sensors", false), port("guidance_sp", "guidance_sp", false)],
                outputs: vec![port("attitude_sp", "attitude_sp", false)],
            },
            build_autopilot as Builder,
        ),
        (
            KindInfo {
                name: "fw.velocity",
                description: "airplane velocity control (1.70) with authority limiting (1.71-1.72) to an attitude setpoint, airspeed PI to throttle; follows the guidance's desired velocity",
                params: FW_VELOCITY_PARAMS,
                inputs: vec![port("state", "state", false), port("sensors", "sensors", false), port("guidance_sp", "guidance_sp", false)],
                outputs: vec![port("attitude_sp", "attitude_sp", false)],
            },
            build_fw_velocity as Builder,
        ),
        (
            KindInfo {
                name: "fw.attitude",
                description: "quaternion attitude law (1.62-1.66) with integral action, torques to surfaces by the control derivatives",
                params: FW_ATTITUDE_PARAMS,
                inputs: vec![port("state", "state", false), port("sensors", "sensors", false), port("attitude_sp", "attitude_sp", false)],
                outputs: vec![port("actuators", "actuators", true)],
            },
            build_attitude as Builder,
        ),
        (
            KindInfo {
                name: "fw.lqr",
                description: "longitudinal LQR-servo on airspeed and altitude (1.76-1.82, Bryson's rule) about the trim, designed at start-up from the trim linearisation, the reference through the integrators (feedforward = true adds it to the state error); lateral by the quaternion law",
                params: LQR_PARAMS,
                inputs: vec![port("state", "state", false), port("sensors", "sensors", false), port("guidance_sp", "guidance_sp", false)],
                outputs: vec![port("actuators", "actuators", true)],
            },
            build_lqr as Builder,
        ),
        (
            KindInfo {
                name: "fw.lqg",
                description: "LQG (1.90-1.94): the fw.lqr regulator on a Kalman estimate from the sensor sample alone (airspeed, baro altitude, pitch rate; attitude for the lateral law from gyro, accelerometer and magnetometer); the optional input truth (topic state) only books the estimation error",
                params: LQG_PARAMS,
                inputs: vec![PortDecl { optional: true, ..port("truth", "state", false) }, port("sensors", "sensors", false), port("guidance_sp", "guidance_sp", false)],
                outputs: vec![port("actuators", "actuators", true)],
            },
            build_lqg as Builder,
        ),
        (
            KindInfo {
                name: "fw.hinf-attitude",
                description: "fw.attitude with the pitch channel on an H-infinity mixed-sensitivity controller (Figure 1.14) designed at start-up on theta / delta_e of the trim linearisation",
                params: HINF_PARAMS,
                inputs: vec![port("state", "state", false), port("sensors", "sensors", false), port("attitude_sp", "attitude_sp", false)],
                outputs: vec![port("actuators", "actuators", true)],
            },
            build_hinf as Builder,
        ),
    ]
}

fn airplane(ctx: &NodeContext) -> Result<(Vehicle, FixedWing), NodeError> {
    let name: String = ctx.param("vehicle")?;
    let v = Vehicle::load(&name).map_err(|e| perr(ctx, "vehicle", e.to_string()))?;
    match &v {
        Vehicle::FixedWing(f) => {
            let f = f.clone();
            Ok((v, f))
        }
        Vehicle::Quadrotor(_) => Err(perr(
            ctx,
            "vehicle",
            format!("{name:?} is a quadrotor; the fw.* loops need a fixed-wing"),
        )),
    }
}

/// Airspeed from the airspeed sensor, or the ground speed when it has none [m/s].
/// What a fixed-wing loop reads each release: state, setpoint, airspeed [m/s].
type FwInputs<Sp> = (Received<VehicleState>, Received<Sp>, f64);

/// The newest state and setpoint of a fixed-wing loop with the airspeed, read in that order;
/// None until both state and setpoint have arrived.
fn read_inputs<Sp: Message>(
    state: &mut Subscriber<VehicleState>,
    sp: &mut Subscriber<Sp>,
    sensors: &mut Subscriber<Sensors>,
    now: u64,
) -> Result<Option<FwInputs<Sp>>, NodeError> {
    let Some(s) = state.latest(now)? else {
        return Ok(None);
    };
    let Some(g) = sp.latest(now)? else {
        return Ok(None);
    };
    let va = airspeed(sensors, &s.sample, now)?;
    Ok(Some((s, g, va)))
}

fn airspeed(
    sensors: &mut Subscriber<Sensors>,
    s: &VehicleState,
    now: u64,
) -> Result<f64, NodeError> {
    Ok(match sensors.latest(now)? {
        Some(r) if r.sample.airspeed_valid != 0 => r.sample.airspeed,
        _ => DVec3::from_array(s.velocity_ned).length(),
    })
}

/// Aileron and rudder for a roll / yaw torque demand [N m] at airspeed `va`, from the
/// control derivatives C_ell_delta_a and C_n_delta_r (cross terms neglected), saturated.
fn lateral_surfaces(fw: &FixedWing, va: f64, tau: DVec3) -> (f64, f64) {
    let a = &fw.p.aero;
    let qbar = 0.5 * a.rho * va * va;
    let m = fw.p.actuators.max_deflection_rad;
    (
        (tau.x / (qbar * a.s * a.b * a.c_ell_delta_a)).clamp(-m, m),
        (tau.z / (qbar * a.s * a.b * a.c_n_delta_r)).clamp(-m, m),
    )
}

/// L1 guidance: lines between waypoints, then a loiter circle (the path manager's).
pub struct GuidanceNode {
    l1: L1,
    path: PathManager,
    /// The path's arcs, loiter radius and direction, for a mission's new path.
    fillet_m: f64,
    radius: f64,
    clockwise: bool,
    /// A mission sent while running (`mission/<loop>`): its waypoint count and altitudes [m];
    /// the path is then the current position to its waypoints, then the loiter circle about
    /// the last.
    mission: Option<usize>,
    mission_alt: [f64; MAX_WP],
    /// The horizontal position at the last release [m, NE].
    last_p: DVec2,
    airspeed: f64,
    altitude: f64,
    state: Subscriber<VehicleState>,
    out: Publisher<VelocitySetpoint>,
    saturations: u64,
    steps: [[f64; 3]; 4],
    period_s: f64,
    /// Cross-track error on the legs and arcs, and on the loiter circle once captured.
    xt_path: ErrorStat,
    xt_circle: ErrorStat,
}

/// L1 from the response the user asks for (1.109), or given directly (`l1_m`, with the
/// chapter's damping 0.707).
fn l1_of(ctx: &NodeContext, airspeed: f64, bank_max: f64) -> Result<L1, NodeError> {
    if ctx.has_param("l1_period_s") {
        if ctx.has_param("l1_m") {
            return Err(perr(
                ctx,
                "l1_period_s",
                "give either l1_m or l1_period_s (with l1_damping), not both".into(),
            ));
        }
        let period: f64 = ctx.param("l1_period_s")?;
        let zeta: f64 = ctx.param("l1_damping")?;
        return L1::design(airspeed, period, zeta, bank_max)
            .map_err(|e| perr(ctx, "l1_period_s", e));
    }
    if ctx.has_param("l1_damping") {
        return Err(perr(
            ctx,
            "l1_damping",
            "l1_damping goes with l1_period_s; with l1_m the chapter's law has damping 0.707"
                .into(),
        ));
    }
    Ok(L1 {
        l1: ctx.param("l1_m")?,
        k: 2.0,
        bank_max,
        g: 9.81,
    })
}

/// What the guidance's turns must fit: the fillets' and the circle's radii against the
/// smallest radius the bank limit allows at the fastest commanded airspeed, and L1 against
/// their diameters.
struct Turns {
    fillet_m: f64,
    radius: f64,
    r_min: f64,
    v_max: f64,
    l1_m: f64,
}

fn check_turns(ctx: &NodeContext, t: Turns) -> Result<(), NodeError> {
    let Turns {
        fillet_m,
        radius,
        r_min,
        v_max,
        l1_m,
    } = t;
    if fillet_m > 0.0 && fillet_m < r_min {
        return Err(perr(ctx, "fillet_m", format!("{fillet_m} m: below the smallest radius the bank limit allows at {v_max} m/s, V^2 / (g tan(bank_max)) = {r_min:.1} m; use a radius of at least that or raise bank_max_deg")));
    }
    if radius < r_min {
        return Err(perr(ctx, "radius_m", format!("{radius} m: below the smallest radius the bank limit allows at {v_max} m/s, V^2 / (g tan(bank_max)) = {r_min:.1} m; use a radius of at least that or raise bank_max_deg")));
    }
    if fillet_m > 0.0 && l1_m >= 2.0 * fillet_m {
        return Err(perr(
            ctx,
            "fillet_m",
            format!("{fillet_m} m: L1 ({l1_m} m) must be below the arcs' diameter"),
        ));
    }
    if !(l1_m > 0.0 && l1_m < 2.0 * radius) {
        return Err(perr(
            ctx,
            "l1_m",
            format!(
                "{l1_m} m: L1 must be positive and below the circle's diameter {} m",
                2.0 * radius
            ),
        ));
    }
    Ok(())
}

fn build_guidance(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    // Optional reference steps: [t_s, d_airspeed, d_altitude] each.
    let steps: Vec<[f64; 3]> = ctx.param("steps")?;
    let mut st = [[f64::INFINITY, 0.0, 0.0]; 4];
    st[..steps.len()].copy_from_slice(&steps);
    let wps: Vec<DVec2> = ctx
        .param::<Vec<[f64; 2]>>("waypoints")?
        .into_iter()
        .map(DVec2::from_array)
        .collect();
    let radius: f64 = ctx.param("radius_m")?;
    let airspeed: f64 = ctx.param("airspeed")?;
    let bank_max = ctx.param::<f64>("bank_max_deg")?.to_radians();
    let l1 = l1_of(ctx, airspeed, bank_max)?;
    let l1_m = l1.l1;
    // The tightest turn the bank limit allows at the fastest commanded airspeed (in still
    // air; wind raises the ground speed and the radius needed with it).
    let v_max = airspeed
        + st.iter()
            .filter(|x| x[0].is_finite())
            .map(|x| x[1])
            .sum::<f64>()
            .max(0.0);
    let r_min = l1.min_radius(v_max);
    let fillet_m: f64 = ctx.param("fillet_m")?;
    check_turns(
        ctx,
        Turns {
            fillet_m,
            radius,
            r_min,
            v_max,
            l1_m,
        },
    )?;
    let clockwise: bool = ctx.param("clockwise")?;
    Ok(Box::new(GuidanceNode {
        l1,
        path: PathManager::new(
            &wps,
            fillet_m,
            DVec2::from_array(ctx.param("circle_center")?),
            radius,
            clockwise,
        )
        .map_err(|i| perr(ctx, "fillet_m", format!("{fillet_m} m: no arc of this radius fits at waypoint {i} (legs collinear or too short); use a smaller radius")))?,
        fillet_m,
        radius,
        clockwise,
        mission: None,
        mission_alt: [0.0; MAX_WP],
        last_p: wps.first().copied().unwrap_or(DVec2::ZERO),
        airspeed,
        altitude: ctx.param("altitude_m")?,
        state: ctx.input("state")?,
        out: ctx.output("guidance_sp")?,
        saturations: 0,
        steps: st,
        period_s: 1.0 / ctx.lp.rate_hz as f64,
        xt_path: ErrorStat::default(),
        xt_circle: ErrorStat::default(),
    }))
}

impl Loop for GuidanceNode {
    fn set_param(&mut self, name: &str, value: f64) -> Result<f64, &'static str> {
        let slot = match name {
            "airspeed" => &mut self.airspeed,
            "altitude_m" => &mut self.altitude,
            _ => return Err("not a live parameter of fw.guidance"),
        };
        Ok(core::mem::replace(slot, value))
    }

    fn get_param(&self, name: &str) -> Option<f64> {
        match name {
            "airspeed" => Some(self.airspeed),
            "altitude_m" => Some(self.altitude),
            _ => None,
        }
    }

    fn flies_mission(&self) -> bool {
        true
    }

    /// A mission replaces the path: from where the airplane is to each waypoint in turn (the
    /// legs joined by the config's arcs), then the loiter circle of the config's radius about
    /// the last, as PX4 loiters at a mission's end. Each leg is flown at the altitude of the
    /// waypoint it leads to. No allocation: the path is fixed arrays.
    fn set_mission(&mut self, ned: &[f64]) -> Result<(), &'static str> {
        let n = ned.len() / 3;
        if !ned.len().is_multiple_of(3) || n == 0 || n >= MAX_WP {
            return Err("an airplane's mission has 1..15 waypoints of three numbers each");
        }
        if !ned.iter().all(|x| x.is_finite()) {
            return Err("a waypoint is not finite");
        }
        let mut wps = [DVec2::ZERO; MAX_WP];
        wps[0] = self.last_p;
        for (i, w) in ned.chunks_exact(3).enumerate() {
            wps[i + 1] = DVec2::new(w[0], w[1]);
            self.mission_alt[i] = -w[2];
        }
        self.path = PathManager::new(
            &wps[..n + 1],
            self.fillet_m,
            wps[n],
            self.radius,
            self.clockwise,
        )
        .map_err(|_| "no arc of fillet_m fits at a waypoint (legs collinear or too short)")?;
        self.mission = Some(n);
        Ok(())
    }

    /// The waypoint the airplane flies to (the last once on the loiter circle).
    fn mission_progress(&self) -> Option<(usize, usize)> {
        let n = self.mission.unwrap_or(self.path.len());
        let toward = match (self.mission.is_some(), self.path.on_circle()) {
            (_, true) => n.saturating_sub(1),
            // A mission's path starts at the position it was sent from.
            (true, false) => self.path.segment(),
            (false, false) => self.path.segment() + 1,
        };
        Some((toward.min(n.saturating_sub(1)), n))
    }

    fn bandwidths(&self) -> Vec<Bandwidth> {
        // The linearised L1 loop (1.109) at the commanded airspeed.
        let (wn, zeta) = linearised(self.airspeed, self.l1.l1, self.l1.k);
        vec![Bandwidth {
            channel: "lateral",
            rad_s: second_order_bandwidth(wn, zeta),
            drives: &["roll"],
        }]
    }

    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        let Some(s) = self.state.latest(time_ns())? else {
            return Ok(());
        };
        // Simulated or wall time since the first release [s].
        let t_s = rel.index as f64 * self.period_s;
        let (mut dva, mut dh) = (0.0, 0.0);
        for st in &self.steps {
            if t_s >= st[0] {
                dva += st[1];
                dh += st[2];
            }
        }
        let p = DVec2::new(s.sample.position_ned[0], s.sample.position_ned[1]);
        let v = DVec2::new(s.sample.velocity_ned[0], s.sample.velocity_ned[1]);
        self.last_p = p;
        let (r, xt) = self.path.step(&self.l1, p, v);
        match xt {
            CrossTrack::Path(e) => self.xt_path.record(e),
            CrossTrack::Circle(e) => self.xt_circle.record(e),
            CrossTrack::None => {}
        }
        let o = self.l1.to_point(p, v, r);
        self.saturations += o.saturated as u64;
        let mut sp = VelocitySetpoint::default();
        sp.header.origin_ns = s.sample.header.origin_ns;
        sp.airspeed = self.airspeed + dva;
        let altitude = match self.mission_progress() {
            Some((k, _)) if self.mission.is_some() => self.mission_alt[k],
            _ => self.altitude,
        };
        sp.altitude_m = altitude + dh;
        sp.bank = o.phi_d;
        // The same guidance as a desired velocity, for velocity-controlled airplanes (1.70):
        // toward the L1 reference point at the current ground speed, climbing toward the
        // altitude at 0.3 m/s per metre of error, at most 3 m/s.
        let dir = (r - p).normalize_or_zero();
        let h = -s.sample.position_ned[2];
        let vd = (-0.3 * (sp.altitude_m - h)).clamp(-3.0, 3.0);
        sp.velocity_ned = [dir.x * v.length(), dir.y * v.length(), vd];
        self.out.publish(sp)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("on_circle".into(), self.path.on_circle() as u8 as f64);
        out.insert("segment".into(), self.path.segment() as f64);
        out.insert("bank_saturations".into(), self.saturations as f64);
        self.xt_path.emit("cross_track_path_m", out);
        self.xt_circle.emit("cross_track_circle_m", out);
    }
}

/// Altitude, airspeed and bank to an attitude setpoint and throttle.
pub struct AutopilotNode {
    theta_trim: f64,
    va_trim: f64,
    /// The lift increment of a banked turn fed to the pitch (1.110): weight [N], wing area
    /// [m^2], air density [kg/m^3] and lift-curve slope [1/rad]; None when `lift_ff = false`.
    turn_ff: Option<(f64, f64, f64, f64)>,
    throttle: ThrottlePi,
    kp_h: f64,
    ki_h: f64,
    kd_h: f64,
    pitch_min: f64,
    pitch_max: f64,
    i_h: f64,
    dt: f64,
    state: Subscriber<VehicleState>,
    sensors: Subscriber<Sensors>,
    sp: Subscriber<VelocitySetpoint>,
    out: Publisher<AttitudeSetpoint>,
    err_alt: ErrorStat,
    err_va: ErrorStat,
    failsafe_releases: u64,
}

/// Bank of the fixed-wing's failsafe circle when its guidance is stale [deg, right].
const FW_FAILSAFE_BANK_DEG: f64 = 10.0;

fn build_autopilot(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let (v, fw) = airplane(ctx)?;
    let t = trim(&v, &TrimRequest::level(ctx.param("va_trim")?))
        .map_err(|e| perr(ctx, "va_trim", e.to_string()))?;
    let a = &fw.p.aero;
    Ok(Box::new(AutopilotNode {
        theta_trim: t.theta,
        va_trim: t.va,
        turn_ff: ctx.param::<bool>("lift_ff")?.then_some((
            fw.mass.m * fw.p.mass.g,
            a.s,
            a.rho,
            a.c_l_alpha,
        )),
        throttle: ThrottlePi::new(t.input[3], ctx.param("kp_v")?, ctx.param("ki_v")?),
        kp_h: ctx.param("kp_h")?,
        ki_h: ctx.param("ki_h")?,
        kd_h: ctx.param("kd_h")?,
        pitch_min: ctx.param::<f64>("pitch_min_deg")?.to_radians(),
        pitch_max: ctx.param::<f64>("pitch_max_deg")?.to_radians(),
        i_h: 0.0,
        dt: 1.0 / ctx.lp.rate_hz as f64,
        state: ctx.input("state")?,
        sensors: ctx.input("sensors")?,
        sp: ctx.input("guidance_sp")?,
        out: ctx.output("attitude_sp")?,
        err_alt: ErrorStat::default(),
        err_va: ErrorStat::default(),
        failsafe_releases: 0,
    }))
}

impl Loop for AutopilotNode {
    fn set_param(&mut self, name: &str, value: f64) -> Result<f64, &'static str> {
        let slot = match name {
            "kp_h" => &mut self.kp_h,
            "ki_h" => &mut self.ki_h,
            "kd_h" => &mut self.kd_h,
            _ => return Err("not a live parameter of fw.autopilot"),
        };
        Ok(core::mem::replace(slot, value))
    }

    fn get_param(&self, name: &str) -> Option<f64> {
        match name {
            "kp_h" => Some(self.kp_h),
            "ki_h" => Some(self.ki_h),
            "kd_h" => Some(self.kd_h),
            _ => None,
        }
    }

    fn bandwidths(&self) -> Vec<Bandwidth> {
        // h' ~ V theta with theta = kp_h e_h: first order at kp_h V.
        vec![Bandwidth {
            channel: "altitude",
            rad_s: self.kp_h * self.va_trim,
            drives: &["pitch"],
        }]
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        self.err_alt.emit("altitude_error_m", out);
        self.err_va.emit("airspeed_error_mps", out);
        out.insert("failsafe_releases".into(), self.failsafe_releases as f64);
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let Some((s, g, va)) = read_inputs(&mut self.state, &mut self.sp, &mut self.sensors, now)?
        else {
            return Ok(());
        };
        let stale = g.age_ns > self.sp.max_age_ns();
        let mut g = g.sample;
        if stale {
            // Failsafe: the guidance is silent (dead, hung, its samples lost): hold the last
            // altitude and airspeed and circle at a gentle bank until it is back.
            g.bank = FW_FAILSAFE_BANK_DEG.to_radians();
            self.failsafe_releases += 1;
        }
        let s = s.sample;
        let h = -s.position_ned[2];
        let h_dot = -s.velocity_ned[2];
        let e_h = g.altitude_m - h;
        // Wings level the trim pitch; in a turn the pitch that gives the lift of its load
        // factor (1.110), so the altitude loop does not have to find it by losing height.
        let theta_ff = match self.turn_ff {
            Some((weight, s_w, rho, cla)) => level_turn_pitch(
                self.theta_trim,
                quat_to_euler(s.attitude).0,
                weight,
                0.5 * rho * va * va * s_w,
                cla,
            ),
            None => self.theta_trim,
        };
        let theta_u = theta_ff + self.kp_h * e_h + self.ki_h * self.i_h - self.kd_h * h_dot;
        let theta_d = theta_u.clamp(self.pitch_min, self.pitch_max);
        if theta_d == theta_u {
            self.i_h = (self.i_h + e_h * self.dt).clamp(-200.0, 200.0);
        }
        let e_v = g.airspeed - va;
        self.err_alt.record(e_h);
        self.err_va.record(e_v);
        let thr = self.throttle.step(e_v, self.dt);
        let (_, _, psi) = quat_to_euler(s.attitude);
        let phi_d = g.bank;
        let mut sp = AttitudeSetpoint::default();
        sp.header.origin_ns = s.header.origin_ns;
        sp.header.flags = failsafe_flag(stale);
        sp.attitude = euler_to_quat(phi_d, theta_d, psi);
        sp.rates_ff = coordinated_turn_rates(phi_d, theta_d, va);
        sp.thrust = thr;
        self.out.publish(sp)?;
        Ok(())
    }
}

/// Airplane velocity control (1.70)-(1.72) and an airspeed PI.
pub struct FwVelocityNode {
    law: AirplaneVelocity,
    theta_trim: f64,
    throttle: ThrottlePi,
    dt: f64,
    state: Subscriber<VehicleState>,
    sensors: Subscriber<Sensors>,
    sp: Subscriber<VelocitySetpoint>,
    out: Publisher<AttitudeSetpoint>,
    saturations: u64,
    bank_saturations: u64,
    pitch_saturations: u64,
    err_alt: ErrorStat,
    err_va: ErrorStat,
}

fn build_fw_velocity(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let (v, _) = airplane(ctx)?;
    let t = trim(&v, &TrimRequest::level(ctx.param("va_trim")?))
        .map_err(|e| perr(ctx, "va_trim", e.to_string()))?;
    let g = AirplaneGains {
        kp_vy: ctx.param("kp_vy")?,
        // No integrator on the lateral error by default: with pure pursuit it would pull the
        // velocity onto the L1 point (a smaller circle).
        ki_vy: ctx.param("ki_vy")?,
        kp_vz: ctx.param("kp_vz")?,
        ki_vz: ctx.param("ki_vz")?,
        kp_vr: ctx.param("kp_vr")?,
        ki_vr: ctx.param("ki_vr")?,
        kp_z: ctx.param("kp_z")?,
        kv_z: ctx.param("kv_z")?,
        // Relative to the trim pitch, which the node adds.
        pitch_min: ctx.param::<f64>("pitch_min_deg")?.to_radians() - t.theta,
        pitch_max: ctx.param::<f64>("pitch_max_deg")?.to_radians() - t.theta,
        bank_max: ctx.param::<f64>("bank_max_deg")?.to_radians(),
        i_limit: 50.0,
    };
    Ok(Box::new(FwVelocityNode {
        law: AirplaneVelocity::new(g),
        theta_trim: t.theta,
        throttle: ThrottlePi::new(t.input[3], ctx.param("kp_v")?, ctx.param("ki_v")?),
        dt: 1.0 / ctx.lp.rate_hz as f64,
        state: ctx.input("state")?,
        sensors: ctx.input("sensors")?,
        sp: ctx.input("guidance_sp")?,
        out: ctx.output("attitude_sp")?,
        saturations: 0,
        bank_saturations: 0,
        pitch_saturations: 0,
        err_alt: ErrorStat::default(),
        err_va: ErrorStat::default(),
    }))
}

impl Loop for FwVelocityNode {
    fn bandwidths(&self) -> Vec<Bandwidth> {
        // Bank ~ 2 q_dx = 2 kp_vy v_ey gives the lateral acceleration g tan(phi): the lateral
        // velocity loop is first order at 2 g kp_vy.
        vec![Bandwidth {
            channel: "lateral",
            rad_s: 2.0 * 9.81 * self.law.g.kp_vy,
            drives: &["roll"],
        }]
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let Some((s, g, va)) = read_inputs(&mut self.state, &mut self.sp, &mut self.sensors, now)?
        else {
            return Ok(());
        };
        let (g, s) = (g.sample, s.sample);
        let (_, _, psi) = quat_to_euler(s.attitude);
        let z_d = -g.altitude_m;
        let c = self.law.step(
            DVec3::from_array(g.velocity_ned),
            DVec3::from_array(s.velocity_ned),
            z_d,
            s.position_ned[2],
            psi,
            self.dt,
        );
        self.saturations += c.saturated as u64;
        self.bank_saturations += c.bank_saturated as u64;
        self.pitch_saturations += c.pitch_saturated as u64;
        // The trim pitch on top of the law's tilt (the law works about level flight).
        let q_d = c.q_d * DQuat::from_rotation_y(self.theta_trim);
        let e_v = g.airspeed - va;
        self.err_alt.record(g.altitude_m + s.position_ned[2]);
        self.err_va.record(e_v);
        let thr = self.throttle.step(e_v, self.dt);
        let q = [q_d.w, q_d.x, q_d.y, q_d.z];
        let (phi_d, theta_d, _) = quat_to_euler(q);
        let mut sp = AttitudeSetpoint::default();
        sp.header.origin_ns = s.header.origin_ns;
        sp.attitude = q;
        sp.rates_ff = coordinated_turn_rates(phi_d, theta_d, va);
        sp.thrust = thr;
        self.out.publish(sp)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("saturations".into(), self.saturations as f64);
        out.insert("bank_saturations".into(), self.bank_saturations as f64);
        out.insert("pitch_saturations".into(), self.pitch_saturations as f64);
        self.err_alt.emit("altitude_error_m", out);
        self.err_va.emit("airspeed_error_mps", out);
    }
}

/// The attitude law and the surface allocation.
pub struct FwAttitudeNode {
    law: Attitude,
    fw: FixedWing,
    ki: DVec3,
    integral: DVec3,
    dt: f64,
    trim_de: f64,
    state: Subscriber<VehicleState>,
    sensors: Subscriber<Sensors>,
    sp: Subscriber<AttitudeSetpoint>,
    out: Publisher<ActuatorCommand>,
    saturations: u64,
    /// Trim pitch [rad] and throttle: the safe setpoint a stale one decays to.
    trim_theta: f64,
    trim_throttle: f64,
    /// Time constant of that decay [s].
    decay_s: f64,
    failsafe_releases: u64,
}

/// The setpoint the fixed-wing's attitude loop flies when its setpoint is stale: the last one
/// decays, with time constant `decay_s`, toward wings level at trim pitch and trim throttle
/// (which holds the trim airspeed), on the current heading. `stale_s` is how long it has been
/// stale (its age beyond the input's max age).
fn decayed_setpoint(
    last: &AttitudeSetpoint,
    heading: f64,
    trim_theta: f64,
    trim_throttle: f64,
    stale_s: f64,
    decay_s: f64,
) -> AttitudeSetpoint {
    let w = (-stale_s / decay_s).exp();
    let (phi, theta, _) = quat_to_euler(last.attitude);
    let mut sp = *last;
    sp.attitude = euler_to_quat(w * phi, trim_theta + w * (theta - trim_theta), heading);
    sp.rates_ff = [0.0; 3];
    sp.thrust = trim_throttle + w * (last.thrust - trim_throttle);
    sp
}

fn build_attitude(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let (v, fw) = airplane(ctx)?;
    let t = trim(&v, &TrimRequest::level(ctx.param("va_trim")?))
        .map_err(|e| perr(ctx, "va_trim", e.to_string()))?;
    let wn = DVec3::new(
        ctx.param("wn_roll")?,
        ctx.param("wn_pitch")?,
        ctx.param("wn_yaw")?,
    );
    let zeta: f64 = ctx.param("zeta")?;
    let ki: f64 = ctx.param("ki")?;
    Ok(Box::new(FwAttitudeNode {
        law: Attitude::tuned(AttitudeLaw::Angle, wn, zeta, DVec3::splat(200.0)),
        ki: wn * wn * ki,
        integral: DVec3::ZERO,
        dt: 1.0 / ctx.lp.rate_hz as f64,
        trim_de: t.input[0],
        fw,
        state: ctx.input("state")?,
        sensors: ctx.input("sensors")?,
        sp: ctx.input("attitude_sp")?,
        out: ctx.output("actuators")?,
        saturations: 0,
        trim_theta: t.theta,
        trim_throttle: t.input[3],
        decay_s: ctx.param("decay_s")?,
        failsafe_releases: 0,
    }))
}

impl Loop for FwAttitudeNode {
    fn bandwidths(&self) -> Vec<Bandwidth> {
        attitude_bandwidths(&self.law, [true, true, true])
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let Some((s, sp, va)) = read_inputs(&mut self.state, &mut self.sp, &mut self.sensors, now)?
        else {
            return Ok(());
        };
        let va = va.max(10.0);
        let max_age = self.sp.max_age_ns();
        let stale = sp.age_ns > max_age;
        let (s, sp) = if stale {
            // Failsafe: the autopilot is silent (dead, hung, its samples lost or bad): decay
            // its last setpoint to wings level at trim, holding the heading and the trim
            // airspeed, until it is back.
            self.failsafe_releases += 1;
            let (_, _, psi) = quat_to_euler(s.sample.attitude);
            let stale_s = (sp.age_ns - max_age) as f64 * 1e-9;
            let d = decayed_setpoint(
                &sp.sample,
                psi,
                self.trim_theta,
                self.trim_throttle,
                stale_s,
                self.decay_s,
            );
            (s.sample, d)
        } else {
            (s.sample, sp.sample)
        };
        let q_a = quat(s.attitude);
        let q_d = quat(sp.attitude);
        let w = DVec3::from_array(s.rates_body);
        let (mut alpha, sat) = self.law.step(q_a, q_d, w, DVec3::from_array(sp.rates_ff));
        // Integral action on the attitude error against the airframe's own aerodynamic
        // stiffness (C_m_alpha and friends), held while saturated.
        let q_e = q_a.conjugate() * q_d;
        let v_e = DVec3::new(q_e.x, q_e.y, q_e.z) * q_e.w.signum();
        if !sat {
            self.integral =
                (self.integral + v_e * self.dt).clamp(DVec3::splat(-0.2), DVec3::splat(0.2));
        }
        alpha += self.ki * self.integral;
        self.saturations += sat as u64;
        let j = self.fw.mass.j;
        let tau = j * alpha + w.cross(j * w);
        // Surfaces from the control derivatives at the current dynamic pressure.
        let a = &self.fw.p.aero;
        let qbar = 0.5 * a.rho * va * va;
        let m = self.fw.p.actuators.max_deflection_rad;
        let de = (self.trim_de + tau.y / (qbar * a.s * a.c * a.c_m_delta_e)).clamp(-m, m);
        let (da, dr) = lateral_surfaces(&self.fw, va, tau);
        let mut c = ActuatorCommand::default();
        c.header.origin_ns = s.header.origin_ns;
        c.header.flags = failsafe_flag(stale);
        c.channels[..4].copy_from_slice(&[de, da, dr, sp.thrust.clamp(0.0, 1.0)]);
        c.n_channels = 4;
        c.torque_body = tau.to_array();
        self.out.publish(c)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("saturations".into(), self.saturations as f64);
        out.insert("failsafe_releases".into(), self.failsafe_releases as f64);
    }
}

/// Longitudinal LQR-servo (airspeed, altitude) with the lateral attitude law; as `fw.lqg`
/// the regulator acts on a Kalman estimate built from the sensor sample alone.
pub struct LqrNode {
    /// u = u_trim - K dx - K_I x_I about the trim (1.82); dx = (u - U0, alpha - alpha0, q,
    /// theta - theta0, h - h0).
    servo: LqrServo<5, 2, 2>,
    trim_va: f64,
    alpha0: f64,
    theta0: f64,
    /// The altitude of the linearisation: the one measured at the first release [m] (the
    /// dynamics do not depend on it; the integrators take the reference from there).
    h0: Option<f64>,
    lateral: Attitude,
    fw: FixedWing,
    dt: f64,
    /// fw.lqr: the measured state. fw.lqg: the truth, read only to book the estimation
    /// error; nothing of it reaches the command.
    state: Option<Subscriber<VehicleState>>,
    sensors: Subscriber<Sensors>,
    sp: Subscriber<VelocitySetpoint>,
    out: Publisher<ActuatorCommand>,
    saturations: u64,
    lqg: Option<Box<Lqg>>,
    err_alt: ErrorStat,
    err_va: ErrorStat,
}

/// What `fw.lqg` estimates from the sensors: the longitudinal deviations by a Kalman filter
/// on (airspeed, baro altitude, pitch rate) (1.86-1.89), the attitude for the lateral law by
/// the complementary filter on gyro, accelerometer and magnetometer.
pub struct Lqg {
    /// The chapter's checks on the compensator (peak sensitivity at the plant input,
    /// estimator against regulator speed), made at start-up.
    checks: flightloop_loops::design::lqr::LqgChecks,
    kf: Observer<5, 2, 3>,
    att: AttitudeFilter,
    aligned: bool,
    /// The input deviation applied at the previous release (what the plant flew since).
    du: nalgebra::Vector2<f64>,
    /// Largest real part of the designed estimator poles.
    pole_max_re: f64,
    /// x_hat - x per longitudinal state, against the truth when the loop set has it.
    est_err: [ErrorStat; 5],
}

/// Names of the estimation-error metrics of `fw.lqg`, in the order of dx.
const EST_ERR: [&str; 5] = [
    "estimate_error_u_mps",
    "estimate_error_alpha_rad",
    "estimate_error_q_radps",
    "estimate_error_theta_rad",
    "estimate_error_h_m",
];

fn build_lqg(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    build_servo(ctx, true)
}

fn build_lqr(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    build_servo(ctx, false)
}

/// The longitudinal model of the servo: (u, alpha, q, theta) of the trim linearisation with
/// the altitude appended, h' = U0 (theta - alpha) for small angles; inputs (delta_t, delta_e).
fn servo_model(
    ctx: &NodeContext,
    v: &Vehicle,
    va: f64,
) -> Result<
    (
        flightloop_plant::trim::Trim,
        nalgebra::DMatrix<f64>,
        nalgebra::DMatrix<f64>,
    ),
    NodeError,
> {
    use nalgebra::DMatrix;
    let t = trim(v, &TrimRequest::level(va)).map_err(|e| perr(ctx, "va_trim", e.to_string()))?;
    let lin = flightloop_plant::linear::linearize(v, &t);
    let mut a = DMatrix::zeros(5, 5);
    a.view_mut((0, 0), (4, 4)).copy_from(&lin.longitudinal.a());
    a[(4, 1)] = -va;
    a[(4, 3)] = va;
    let mut b = DMatrix::zeros(5, 2);
    b.view_mut((0, 0), (4, 2)).copy_from(&lin.longitudinal.b());
    Ok((t, a, b))
}

fn build_servo(ctx: &mut NodeContext, lqg: bool) -> Result<Box<dyn Loop>, NodeError> {
    use flightloop_loops::design::lqr::{bryson, lqr_servo};
    use nalgebra::{DMatrix, SMatrix, Vector2};
    let (v, fw) = airplane(ctx)?;
    let va: f64 = ctx.param("va_trim")?;
    let (t, a, b) = servo_model(ctx, &v, va)?;
    let cy = DMatrix::from_row_slice(2, 5, &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    let x_max: Vec<f64> = ctx.param("x_max")?;
    let xi_max: Vec<f64> = ctx.param("xi_max")?;
    let u_max: Vec<f64> = ctx.param("u_max")?;
    let rho: f64 = ctx.param("rho")?;
    let all: Vec<f64> = x_max.iter().chain(&xi_max).copied().collect();
    let (q, r) =
        bryson(&all, &u_max, None, None, rho).map_err(|e| perr(ctx, "x_max", e.to_string()))?;
    let (k, ki, reg) = lqr_servo(&a, &b, &cy, &q, &r)
        .map_err(|e| perr(ctx, "x_max", format!("LQR-servo design failed: {e}")))?;
    let m = fw.p.actuators.max_deflection_rad;
    let servo = LqrServo {
        k: SMatrix::from_fn(|i, j| k[(i, j)]),
        k_i: SMatrix::from_fn(|i, j| ki[(i, j)]),
        x_i: Vector2::zeros(),
        // Inputs (delta_t, delta_e); the trim's input vector is (delta_e, delta_a, delta_r,
        // delta_t).
        u_trim: Vector2::new(t.input[3], t.input[0]),
        u_min: Vector2::new(0.0, -m),
        u_max: Vector2::new(1.0, m),
        feedforward: ctx.param("feedforward")?,
    };
    let lqg = if lqg {
        Some(design_lqg(ctx, &a, &b, (&k, &ki), &reg.poles)?)
    } else {
        None
    };
    let wn_roll: f64 = ctx.param("wn_roll")?;
    let wn_yaw: f64 = ctx.param("wn_yaw")?;
    let zeta: f64 = ctx.param("zeta")?;
    let wn = DVec3::new(wn_roll, 0.0, wn_yaw);
    let state = if lqg.is_some() {
        ctx.input_opt("truth")?
    } else {
        Some(ctx.input("state")?)
    };
    Ok(Box::new(LqrNode {
        servo,
        trim_va: va,
        alpha0: t.alpha,
        theta0: t.theta,
        h0: None,
        lateral: Attitude::tuned(AttitudeLaw::Angle, wn, zeta, DVec3::splat(200.0)),
        fw,
        dt: 1.0 / ctx.lp.rate_hz as f64,
        state,
        sensors: ctx.input("sensors")?,
        sp: ctx.input("guidance_sp")?,
        out: ctx.output("actuators")?,
        saturations: 0,
        lqg,
        err_alt: ErrorStat::default(),
        err_va: ErrorStat::default(),
    }))
}

/// The LQG half of `fw.lqg`: the Kalman filter of the longitudinal model `a`, `b` on
/// (airspeed, baro altitude, pitch rate), the attitude filter for the lateral law, and the
/// chapter's checks on the compensator the filter and the servo gains `k`, `k_i` make.
fn design_lqg(
    ctx: &NodeContext,
    a: &nalgebra::DMatrix<f64>,
    b: &nalgebra::DMatrix<f64>,
    (k, ki): (&nalgebra::DMatrix<f64>, &nalgebra::DMatrix<f64>),
    reg_poles: &[nalgebra::Complex<f64>],
) -> Result<Box<Lqg>, NodeError> {
    use flightloop_loops::design::lqr::lqe;
    use nalgebra::{DMatrix, SMatrix, Vector2};
    // Measured: airspeed (the model's u), baro altitude and pitch rate; alpha and theta
    // are not.
    let c = DMatrix::from_row_slice(
        3,
        5,
        &[
            1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0,
        ],
    );
    // Process noise 0.2 on every state (model error and gusts): the slowest estimator pole decays 3.4x as fast
    // as the slowest regulator pole (the chapter's "about 2x"), input peak sensitivity
    // 1.31; at 0.05 the estimator was barely faster than the regulator (1.05x).
    let sw: f64 = ctx.param("sigma_w")?;
    let rn = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
        ctx.param::<f64>("sigma_va")?.powi(2),
        ctx.param::<f64>("sigma_h")?.powi(2),
        ctx.param::<f64>("sigma_q")?.powi(2),
    ]));
    let g = DMatrix::<f64>::identity(5, 5);
    let qn = DMatrix::<f64>::identity(5, 5) * (sw * sw);
    let e = lqe(a, &g, &c, &qn, &rn)
        .map_err(|e| perr(ctx, "sigma_w", format!("Kalman design failed: {e}")))?;
    let pole_max_re = e
        .poles
        .iter()
        .map(|p| p.re)
        .fold(f64::NEG_INFINITY, f64::max);
    // The compensator from y to u, for the chapter's checks: states (x_hat, x_I),
    // x_hat' = (A - L C - B K) x_hat - B K_I x_I + L y, x_I' = -(Va, h) of y (r = 0),
    // u = -(K x_hat + K_I x_I).
    let mut ac = DMatrix::zeros(7, 7);
    ac.view_mut((0, 0), (5, 5))
        .copy_from(&(a - &e.l * &c - b * k));
    ac.view_mut((0, 5), (5, 2)).copy_from(&(-(b * ki)));
    let mut bc = DMatrix::zeros(7, 3);
    bc.view_mut((0, 0), (5, 3)).copy_from(&e.l);
    bc[(5, 0)] = -1.0;
    bc[(6, 1)] = -1.0;
    let mut cc = DMatrix::zeros(2, 7);
    cc.view_mut((0, 0), (2, 5)).copy_from(k);
    cc.view_mut((0, 5), (2, 2)).copy_from(ki);
    let checks =
        flightloop_loops::design::lqr::lqg_checks((a, b, &c), (&ac, &bc, &cc), reg_poles, &e.poles)
            .map_err(|e| perr(ctx, "sigma_w", format!("LQG checks failed: {e}")))?;
    Ok(Box::new(Lqg {
        checks,
        kf: Observer {
            a: SMatrix::from_fn(|i, j| a[(i, j)]),
            b: SMatrix::from_fn(|i, j| b[(i, j)]),
            c: SMatrix::from_fn(|i, j| c[(i, j)]),
            l: SMatrix::from_fn(|i, j| e.l[(i, j)]),
            xh: nalgebra::SVector::zeros(),
        },
        att: AttitudeFilter::new(
            ctx.param("kp_att")?,
            ctx.param("ki_att")?,
            60f64.to_radians(),
        ),
        aligned: false,
        du: Vector2::zeros(),
        pole_max_re,
        est_err: Default::default(),
    }))
}

/// What the servo flies on at one release: airspeed and altitude (measured), the longitudinal
/// deviations from trim, attitude and body rates for the lateral law, and the origin stamp.
struct ServoInputs {
    va: f64,
    h: f64,
    dx: nalgebra::SVector<f64, 5>,
    q_a: DQuat,
    w: DVec3,
    origin_ns: u64,
}

/// Longitudinal deviations (u - U0, alpha - alpha0, q, theta - theta0, h - h0) of a state.
fn lon_deviations(
    s: &VehicleState,
    va: f64,
    (trim_va, alpha0, theta0, h0): (f64, f64, f64, f64),
) -> nalgebra::SVector<f64, 5> {
    let v_b = quat(s.attitude).conjugate() * DVec3::from_array(s.velocity_ned);
    let (_, theta, _) = quat_to_euler(s.attitude);
    nalgebra::SVector::<f64, 5>::from([
        va - trim_va,
        v_b.z.atan2(v_b.x) - alpha0,
        s.rates_body[1],
        theta - theta0,
        -s.position_ned[2] - h0,
    ])
}

impl LqrNode {
    /// fw.lqr: everything from the state sample, the airspeed from its sensor.
    fn read_state(&mut self, now: u64) -> Result<Option<ServoInputs>, NodeError> {
        let Some(state) = self.state.as_mut() else {
            return Ok(None);
        };
        let Some(s) = state.latest(now)? else {
            return Ok(None);
        };
        let va = airspeed(&mut self.sensors, &s.sample, now)?.max(10.0);
        let s = s.sample;
        let h = -s.position_ned[2];
        let h0 = *self.h0.get_or_insert(h);
        Ok(Some(ServoInputs {
            va,
            h,
            dx: lon_deviations(&s, va, (self.trim_va, self.alpha0, self.theta0, h0)),
            q_a: quat(s.attitude),
            w: DVec3::from_array(s.rates_body),
            origin_ns: s.header.origin_ns,
        }))
    }

    /// fw.lqg: the Kalman estimate from (airspeed, baro altitude, pitch rate) and the
    /// attitude filter, both from the sensor sample; the truth only books the error.
    fn estimate(&mut self, now: u64) -> Result<Option<ServoInputs>, NodeError> {
        let Some(r) = self.sensors.latest(now)? else {
            return Ok(None);
        };
        let Some(lqg) = self.lqg.as_mut() else {
            return Ok(None);
        };
        let s = r.sample;
        let (gyro, accel, mag) = (
            DVec3::from_array(s.gyro),
            DVec3::from_array(s.accel),
            DVec3::from_array(s.mag),
        );
        if !lqg.aligned {
            lqg.att.align(accel, mag);
            lqg.aligned = true;
        }
        let q_a = lqg.att.step(gyro, accel, mag, self.dt);
        let va = if s.airspeed_valid != 0 {
            s.airspeed
        } else {
            DVec3::from_array(s.gps_velocity_ned).length()
        }
        .max(10.0);
        let h = s.baro_alt_m;
        let h0 = *self.h0.get_or_insert(h);
        let y = nalgebra::Vector3::new(va - self.trim_va, h - h0, gyro.y);
        let dx = lqg.kf.step(lqg.du, y, self.dt);
        if let Some(truth) = self.state.as_mut() {
            if let Some(t) = truth.latest(now)? {
                let vt = DVec3::from_array(t.sample.velocity_ned).length();
                let x = lon_deviations(&t.sample, vt, (self.trim_va, self.alpha0, self.theta0, h0));
                for (i, e) in lqg.est_err.iter_mut().enumerate() {
                    e.record(dx[i] - x[i]);
                }
            }
        }
        Ok(Some(ServoInputs {
            va,
            h,
            dx,
            q_a,
            w: gyro - lqg.att.bias,
            origin_ns: s.header.origin_ns,
        }))
    }
}

impl Loop for LqrNode {
    fn design_warnings(&self) -> Vec<String> {
        self.lqg
            .as_ref()
            .map(|l| l.checks.warnings.clone())
            .unwrap_or_default()
    }
    fn bandwidths(&self) -> Vec<Bandwidth> {
        attitude_bandwidths(&self.lateral, [true, false, true])
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let x = if self.lqg.is_some() {
            self.estimate(now)?
        } else {
            self.read_state(now)?
        };
        let Some(x) = x else {
            return Ok(());
        };
        let Some(g) = self.sp.latest(now)? else {
            return Ok(());
        };
        let g = g.sample;
        let h0 = self.h0.unwrap_or(x.h);
        self.err_va.record(x.va - g.airspeed);
        self.err_alt.record(x.h - g.altitude_m);
        // The reference as a deviation from trim (used by the optional feed-forward only),
        // and the servoed outputs' errors r - y (1.81): airspeed (the lon model's u, measured
        // as Va) and altitude.
        let dx_ref = nalgebra::SVector::<f64, 5>::from([
            g.airspeed - self.trim_va,
            0.0,
            0.0,
            0.0,
            g.altitude_m - h0,
        ]);
        let e = nalgebra::Vector2::new(g.airspeed - x.va, g.altitude_m - x.h);
        let (u, saturated) = self.servo.step(x.dx, dx_ref, e, self.dt);
        self.saturations += saturated as u64;
        let (dt_c, de_c) = (u[0], u[1]);
        if let Some(lqg) = self.lqg.as_mut() {
            lqg.du = u - self.servo.u_trim;
        }
        // Lateral: bank to the guidance command at the current pitch and heading.
        let (_, theta, psi) = quat_to_euler(quat_array(x.q_a));
        let q_d = quat(euler_to_quat(g.bank, theta, psi));
        // The body rates of the desired attitude in a coordinated turn (shared with the
        // autopilot).
        let w_ff = DVec3::from_array(coordinated_turn_rates(g.bank, theta, x.va));
        let (alpha, _) = self.lateral.step(x.q_a, q_d, x.w, w_ff);
        let j = self.fw.mass.j;
        let tau = j * alpha + x.w.cross(j * x.w);
        let (da, dr) = lateral_surfaces(&self.fw, x.va, tau);
        let mut c = ActuatorCommand::default();
        c.header.origin_ns = x.origin_ns;
        c.channels[..4].copy_from_slice(&[de_c, da, dr, dt_c]);
        c.n_channels = 4;
        self.out.publish(c)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("saturations".into(), self.saturations as f64);
        self.err_alt.emit("altitude_error_m", out);
        self.err_va.emit("airspeed_error_mps", out);
        if let Some(lqg) = &self.lqg {
            out.insert("estimator_pole_max_re".into(), lqg.pole_max_re);
            out.insert(
                "lqg_input_peak_sensitivity".into(),
                lqg.checks.input_peak_sensitivity,
            );
            out.insert(
                "lqg_estimator_speed_ratio".into(),
                lqg.checks.estimator_speed_ratio,
            );
            for (e, name) in lqg.est_err.iter().zip(EST_ERR) {
                e.emit(name, out);
            }
        }
    }
}

/// glam to a Hamilton (q0, qx, qy, qz) array.
fn quat_array(q: DQuat) -> [f64; 4] {
    [q.w, q.x, q.y, q.z]
}

/// Largest controller order the H-infinity node runs (fixed-size matrices: no allocation).
const HK: usize = 8;

/// Pitch on a discretised H-infinity controller, roll and yaw on the quaternion law.
pub struct HinfNode {
    ad: nalgebra::SMatrix<f64, HK, HK>,
    bd: nalgebra::SVector<f64, HK>,
    cd: nalgebra::SVector<f64, HK>,
    dd: f64,
    xk: nalgebra::SVector<f64, HK>,
    trim_de: f64,
    gamma: f64,
    lateral: Attitude,
    fw: FixedWing,
    state: Subscriber<VehicleState>,
    sensors: Subscriber<Sensors>,
    sp: Subscriber<AttitudeSetpoint>,
    out: Publisher<ActuatorCommand>,
}

fn build_hinf(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    use flightloop_loops::design::analysis::Tf;
    use flightloop_loops::design::c2d::{c2d, Method};
    use flightloop_loops::design::hinfsyn::{hinfsyn, mixsyn_plant};
    let (v, fw) = airplane(ctx)?;
    let va: f64 = ctx.param("va_trim")?;
    let t = trim(&v, &TrimRequest::level(va)).map_err(|e| perr(ctx, "va_trim", e.to_string()))?;
    let lin = flightloop_plant::linear::linearize(&v, &t);
    let tfs = flightloop_plant::linear::transfer_functions(&lin.longitudinal)
        .map_err(|e| perr(ctx, "vehicle", e))?;
    let g = tfs
        .iter()
        .find(|tf| tf.output == "theta" && tf.input == "delta_e")
        .ok_or_else(|| {
            perr(
                ctx,
                "vehicle",
                "no theta / delta_e transfer function".into(),
            )
        })?;
    let g =
        Tf::new(g.num.clone(), g.den.clone()).map_err(|e| perr(ctx, "vehicle", e.to_string()))?;
    // W_s = (s / M + w_B) / (s + w_B A) (1.95-1.100), W_u constant.
    let (m, wb, a): (f64, f64, f64) = (ctx.param("ws_m")?, ctx.param("ws_wb")?, ctx.param("ws_a")?);
    let ws = Tf::new(vec![1.0 / m, wb], vec![1.0, wb * a])
        .map_err(|e| perr(ctx, "ws_m", e.to_string()))?;
    let wu =
        Tf::new(vec![ctx.param("wu")?], vec![1.0]).map_err(|e| perr(ctx, "wu", e.to_string()))?;
    let p = mixsyn_plant(&g, &ws, &wu).map_err(|e| perr(ctx, "ws_m", e.to_string()))?;
    let h = hinfsyn(&p, 1e-5, 0.05)
        .map_err(|e| perr(ctx, "ws_m", format!("H-infinity synthesis failed: {e}")))?;
    let n = h.k.a.nrows();
    if n > HK {
        return Err(perr(
            ctx,
            "ws_m",
            format!("the controller has {n} states; at most {HK} are supported"),
        ));
    }
    let kd = c2d(&h.k, 1.0 / ctx.lp.rate_hz as f64, Method::Tustin(None))
        .map_err(|e| perr(ctx, "ws_m", e.to_string()))?;
    let mut ad = nalgebra::SMatrix::<f64, HK, HK>::zeros();
    let mut bd = nalgebra::SVector::<f64, HK>::zeros();
    let mut cd = nalgebra::SVector::<f64, HK>::zeros();
    for i in 0..n {
        for j in 0..n {
            ad[(i, j)] = kd.a[(i, j)];
        }
        bd[i] = kd.b[(i, 0)];
        cd[i] = kd.c[(0, i)];
    }
    let wn = DVec3::new(ctx.param("wn_roll")?, 0.0, ctx.param("wn_yaw")?);
    let zeta: f64 = ctx.param("zeta")?;
    Ok(Box::new(HinfNode {
        ad,
        bd,
        cd,
        dd: kd.d[(0, 0)],
        xk: nalgebra::SVector::zeros(),
        trim_de: t.input[0],
        gamma: h.gamma,
        lateral: Attitude::tuned(AttitudeLaw::Angle, wn, zeta, DVec3::splat(200.0)),
        fw,
        state: ctx.input("state")?,
        sensors: ctx.input("sensors")?,
        sp: ctx.input("attitude_sp")?,
        out: ctx.output("actuators")?,
    }))
}

impl Loop for HinfNode {
    fn bandwidths(&self) -> Vec<Bandwidth> {
        attitude_bandwidths(&self.lateral, [true, false, true])
    }

    fn step(&mut self, _rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let Some((s, sp, va)) = read_inputs(&mut self.state, &mut self.sp, &mut self.sensors, now)?
        else {
            return Ok(());
        };
        let va = va.max(10.0);
        let (s, sp) = (s.sample, sp.sample);
        let (phi_d, theta_d, _) = quat_to_euler(sp.attitude);
        let (_, theta, psi) = quat_to_euler(s.attitude);
        // Pitch: the controller K(z) on the error e = theta_d - theta (y = r - G u).
        let e = theta_d - theta;
        let u = self.cd.dot(&self.xk) + self.dd * e;
        self.xk = self.ad * self.xk + self.bd * e;
        let m = self.fw.p.actuators.max_deflection_rad;
        let de = (self.trim_de + u).clamp(-m, m);
        // Roll and yaw: the quaternion law toward the bank at the current pitch and heading.
        let q_a = quat(s.attitude);
        let w = DVec3::from_array(s.rates_body);
        let q_d = quat(euler_to_quat(phi_d, theta, psi));
        let (alpha, _) = self
            .lateral
            .step(q_a, q_d, w, DVec3::from_array(sp.rates_ff));
        let j = self.fw.mass.j;
        let tau = j * alpha + w.cross(j * w);
        let (da, dr) = lateral_surfaces(&self.fw, va, tau);
        let mut c = ActuatorCommand::default();
        c.header.origin_ns = s.header.origin_ns;
        c.channels[..4].copy_from_slice(&[de, da, dr, sp.thrust.clamp(0.0, 1.0)]);
        c.n_channels = 4;
        self.out.publish(c)?;
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("gamma".into(), self.gamma);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stale_attitude_setpoint_decays_to_wings_level_at_trim() {
        let last = AttitudeSetpoint {
            attitude: euler_to_quat(0.3, 0.1, 1.0),
            thrust: 0.8,
            rates_ff: [0.1, 0.0, 0.05],
            ..Default::default()
        };
        let (trim_theta, trim_thr, tau) = (0.02, 0.4, 1.0);
        let at = |t: f64| {
            let d = decayed_setpoint(&last, 2.0, trim_theta, trim_thr, t, tau);
            let (phi, theta, psi) = quat_to_euler(d.attitude);
            (phi, theta, psi, d.thrust, d.rates_ff)
        };
        // Just stale: the last bank, pitch and throttle, on the current heading, no
        // feed-forward.
        let (phi, theta, psi, thr, ff) = at(0.0);
        assert!(
            (phi - 0.3).abs() < 1e-12 && (theta - 0.1).abs() < 1e-12,
            "{phi} {theta}"
        );
        assert!((psi - 2.0).abs() < 1e-12 && (thr - 0.8).abs() < 1e-12);
        assert_eq!(ff, [0.0; 3]);
        // One time constant on: e^-1 of the way from trim.
        let (phi, theta, _, thr, _) = at(tau);
        let e = (-1.0f64).exp();
        assert!((phi - 0.3 * e).abs() < 1e-12, "{phi}");
        assert!((theta - (trim_theta + 0.08 * e)).abs() < 1e-12, "{theta}");
        assert!((thr - (trim_thr + 0.4 * e)).abs() < 1e-12, "{thr}");
        // Long after: wings level at trim pitch and trim throttle.
        let (phi, theta, _, thr, _) = at(20.0 * tau);
        assert!(
            phi.abs() < 1e-8 && (theta - trim_theta).abs() < 1e-8 && (thr - trim_thr).abs() < 1e-8
        );
    }
}
