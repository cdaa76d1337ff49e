//! Fixed-layout samples exchanged between loop processes.
//!
//! Every sample is `#[repr(C)]`, `Copy` and `ZeroCopySend`, starts with a [`Header`], and has
//! its size and alignment checked at compile time. The iceoryx2 type name of each sample carries
//! [`LAYOUT_VERSION`], and each service is created with the `flightloop.layout` attribute, so a
//! peer built with another layout is refused when it opens the topic (see `bus`).
//!
//! Vectors are NED (inertial) or body axes as named; quaternions are Hamilton, scalar first,
//! mapping body to inertial (`R_IB = R(q)`), as in EQUATIONS.md.

use core::fmt::Debug;
use iceoryx2::prelude::ZeroCopySend;

/// Version of the sample layouts below. Bump it whenever a field of any sample changes.
pub const LAYOUT_VERSION: u32 = 1;

/// `Header::flags` bit: the payload is valid (a producer clears it when it has nothing good).
pub const FLAG_VALID: u32 = 1 << 0;
/// `Header::flags` bit: a fault injector touched this sample (set by the fault layer).
pub const FLAG_FAULT_INJECTED: u32 = 1 << 1;
/// `Header::flags` bit: the producer is in a failsafe mode.
pub const FLAG_FAILSAFE: u32 = 1 << 2;

/// The header every sample starts with (DESIGN.md, "Samples").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct Header {
    /// Per-publisher sequence number, starting at 1; a gap means loss.
    pub seq: u64,
    /// When the sample was published [ns, CLOCK_MONOTONIC, or sim time in lockstep].
    pub stamp_ns: u64,
    /// When the sensor sample this one descends from was taken [ns]; propagated by every loop.
    pub origin_ns: u64,
    /// The plant tick the data belongs to (lockstep bookkeeping).
    pub tick: u64,
    /// Publisher id (a hash of the publishing loop's name).
    pub source: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
}

const _: () = assert!(core::mem::size_of::<Header>() == 40);

/// A fixed-layout sample: what `bus` can carry.
pub trait Message: Copy + Debug + Default + ZeroCopySend + 'static {
    /// Readable type name, used in errors and reports.
    const NAME: &'static str;
    /// The header at the start of the sample.
    fn header(&self) -> &Header;
    /// The header, mutable (the publisher fills seq and stamps).
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! message {
    ($t:ident, $name:literal, $size:expr) => {
        impl Message for $t {
            const NAME: &'static str = $name;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
        const _: () = assert!(core::mem::size_of::<$t>() == $size);
        const _: () = assert!(core::mem::align_of::<$t>() == 8);
        const _: () = assert!(core::mem::offset_of!($t, header) == 0);
    };
}

/// True vehicle state, published by the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.VehicleState.v1")]
pub struct VehicleState {
    pub header: Header,
    /// Position, NED [m].
    pub position_ned: [f64; 3],
    /// Velocity, NED [m/s].
    pub velocity_ned: [f64; 3],
    /// Attitude quaternion (q0, qx, qy, qz), body to NED.
    pub attitude: [f64; 4],
    /// Body rates P, Q, R [rad/s].
    pub rates_body: [f64; 3],
    /// Specific force in body axes [m/s^2] (what an ideal accelerometer reads).
    pub specific_force_body: [f64; 3],
    /// Simulation time [s].
    pub sim_time_s: f64,
}
message!(VehicleState, "VehicleState", 40 + 17 * 8);

/// Sensor readings, published by the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.Sensors.v1")]
pub struct Sensors {
    pub header: Header,
    /// Gyro, body [rad/s].
    pub gyro: [f64; 3],
    /// Accelerometer (specific force), body [m/s^2].
    pub accel: [f64; 3],
    /// GPS position, NED relative to the origin [m].
    pub gps_position_ned: [f64; 3],
    /// GPS velocity, NED [m/s].
    pub gps_velocity_ned: [f64; 3],
    /// Barometric altitude above the origin [m].
    pub baro_alt_m: f64,
    /// Magnetometer, body, normalised field.
    pub mag: [f64; 3],
    /// Airspeed [m/s].
    pub airspeed: f64,
    /// Time the GPS fix was taken [ns]; it arrives with latency.
    pub gps_stamp_ns: u64,
    /// 1 when this sample carries a new GPS fix.
    pub gps_valid: u32,
    /// 1 when the barometer reading is new.
    pub baro_valid: u32,
    /// 1 when the magnetometer reading is new.
    pub mag_valid: u32,
    /// 1 when the airspeed reading is valid.
    pub airspeed_valid: u32,
}
message!(Sensors, "Sensors", 40 + 17 * 8 + 8 + 16);

/// Attitude setpoint: desired attitude and collective thrust.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.AttitudeSetpoint.v1")]
pub struct AttitudeSetpoint {
    pub header: Header,
    /// Desired attitude (q0, qx, qy, qz), body to NED.
    pub attitude: [f64; 4],
    /// Feed-forward body rates [rad/s].
    pub rates_ff: [f64; 3],
    /// Collective thrust, normalised 0..1 (or throttle for the fixed-wing).
    pub thrust: f64,
}
message!(AttitudeSetpoint, "AttitudeSetpoint", 40 + 8 * 8);

/// Velocity setpoint, NED, with a yaw (heading) reference.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.VelocitySetpoint.v1")]
pub struct VelocitySetpoint {
    pub header: Header,
    /// Desired velocity, NED [m/s].
    pub velocity_ned: [f64; 3],
    /// Desired yaw [rad].
    pub yaw: f64,
    /// Desired airspeed for the fixed-wing [m/s] (0 when unused).
    pub airspeed: f64,
    /// Desired altitude for the fixed-wing [m] (NaN-free; see `flags`).
    pub altitude_m: f64,
    /// Desired bank angle from guidance [rad] (fixed-wing).
    pub bank: f64,
    pub _pad: f64,
}
message!(VelocitySetpoint, "VelocitySetpoint", 40 + 8 * 8);

/// Position / path setpoint: a waypoint, or a path segment to follow.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.PathSetpoint.v1")]
pub struct PathSetpoint {
    pub header: Header,
    /// Target position, NED [m] (line end or circle centre).
    pub position_ned: [f64; 3],
    /// Line start, NED [m] (for line segments).
    pub start_ned: [f64; 3],
    /// Circle radius [m], 0 for a line; sign gives the direction (+ clockwise seen from above).
    pub radius_m: f64,
    /// Desired yaw [rad].
    pub yaw: f64,
    /// Index of the active waypoint.
    pub waypoint: u32,
    /// 0 waypoint, 1 line, 2 circle.
    pub kind: u32,
}
message!(PathSetpoint, "PathSetpoint", 40 + 9 * 8);

/// Actuator command: normalised channels plus the body torque / thrust demand behind them.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.ActuatorCommand.v1")]
pub struct ActuatorCommand {
    pub header: Header,
    /// Normalised channels (motors 0..1, surfaces -1..1, scaled by the vehicle file).
    pub channels: [f64; 8],
    /// Body torque demand L, M, N [N m].
    pub torque_body: [f64; 3],
    /// Collective thrust demand [N].
    pub thrust: f64,
    /// How many of `channels` are used.
    pub n_channels: u32,
    pub _pad: u32,
}
message!(ActuatorCommand, "ActuatorCommand", 40 + 12 * 8 + 8);

/// Periodic snapshot of a loop's timing, published on the loop's stats topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.LoopStats.v1")]
pub struct LoopStatsSnapshot {
    pub header: Header,
    /// Releases executed so far.
    pub releases: u64,
    /// Releases skipped because of overruns.
    pub skipped: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Wake-up lateness p50 / p99 / max so far [ns].
    pub wakeup_lateness_ns: [u64; 3],
    /// Execution time p50 / p99 / max so far [ns].
    pub execution_ns: [u64; 3],
    /// Response time p50 / p99 / max so far [ns].
    pub response_ns: [u64; 3],
    /// Input faults seen so far: sequence gaps, duplicates, reordered, stale.
    pub input_faults: [u64; 4],
}
message!(LoopStatsSnapshot, "LoopStatsSnapshot", 40 + 16 * 8);

/// What a control message asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// Nothing (a default sample).
    None = 0,
    /// Stop the loop set.
    Stop = 1,
    /// Switch the fault `fault_id` on.
    FaultOn = 2,
    /// Switch the fault `fault_id` off.
    FaultOff = 3,
}

/// Control message from the supervisor (or `flightloop inject`) to the loops.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.Control.v1")]
pub struct Control {
    pub header: Header,
    /// A `ControlKind` as u32.
    pub kind: u32,
    /// Which fault (index into the run's fault table).
    pub fault_id: u32,
    /// Which loop it is for, as the `source` hash; 0 for all.
    pub target: u32,
    pub _pad: u32,
}
message!(Control, "Control", 40 + 16);

impl Control {
    /// The control kind, or `None` for an unknown value.
    pub fn control_kind(&self) -> ControlKind {
        match self.kind {
            1 => ControlKind::Stop,
            2 => ControlKind::FaultOn,
            3 => ControlKind::FaultOff,
            _ => ControlKind::None,
        }
    }
}

/// A generic sample for synthetic loop sets and benchmarks: the header plus 13 values, the
/// size of a vehicle state (152 bytes in iceoryx2's terms with its own header).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.Synthetic.v1")]
pub struct Synthetic {
    pub header: Header,
    /// Payload values.
    pub values: [f64; 13],
}
message!(Synthetic, "Synthetic", 40 + 13 * 8);

/// Stable 32-bit id of a loop name (FNV-1a), used as `Header::source`.
pub const fn source_id(name: &str) -> u32 {
    let bytes = name.as_bytes();
    let mut hash: u32 = 0x811c_9dc5;
    let mut i = 0;
    while i < bytes.len() {
        hash ^= bytes[i] as u32;
        hash = hash.wrapping_mul(0x0100_0193);
        i += 1;
    }
    hash
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_carry_the_layout_version() {
        let suffix = format!(".v{LAYOUT_VERSION}");
        // SAFETY: type_name only returns the attribute string.
        let names = unsafe {
            [
                <VehicleState as ZeroCopySend>::type_name(),
                <Sensors as ZeroCopySend>::type_name(),
                <AttitudeSetpoint as ZeroCopySend>::type_name(),
                <VelocitySetpoint as ZeroCopySend>::type_name(),
                <PathSetpoint as ZeroCopySend>::type_name(),
                <ActuatorCommand as ZeroCopySend>::type_name(),
                <LoopStatsSnapshot as ZeroCopySend>::type_name(),
                <Control as ZeroCopySend>::type_name(),
                <Synthetic as ZeroCopySend>::type_name(),
            ]
        };
        for n in names {
            assert!(n.starts_with("flightloop.") && n.ends_with(&suffix), "{n}");
        }
    }

    #[test]
    fn source_id_is_fnv1a() {
        // FNV-1a 32 of "a" is 0xe40c292c (reference value of the algorithm).
        assert_eq!(source_id("a"), 0xe40c_292c);
        assert_ne!(source_id("attitude"), source_id("velocity"));
    }

    #[test]
    fn control_kind_round_trips() {
        for k in [
            ControlKind::Stop,
            ControlKind::FaultOn,
            ControlKind::FaultOff,
        ] {
            let c = Control {
                kind: k as u32,
                ..Default::default()
            };
            assert_eq!(c.control_kind(), k);
        }
        let c = Control {
            kind: 99,
            ..Default::default()
        };
        assert_eq!(c.control_kind(), ControlKind::None);
    }
}
