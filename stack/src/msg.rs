//! The flight sample types: the plant's true state and sensor readings, the setpoints the
//! loops hand down the chain, and the actuator command. The runtime carries them like any
//! other sample type (`flightloop_runtime::message!`); the binary registers them as topic
//! types (`Registry::builtin()`).
//!
//! Vectors are NED (inertial) or body axes as named; quaternions are Hamilton, scalar first,
//! mapping body to inertial (`R_IB = R(q)`), as in EQUATIONS.md.

use flightloop_runtime::message;
use flightloop_runtime::msg::{Header, ZeroCopySend};

/// True vehicle state, published by the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.VehicleState.v3")]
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
message!(
    VehicleState,
    "VehicleState",
    48 + 17 * 8,
    [
        ("position_ned", 3),
        ("velocity_ned", 3),
        ("attitude", 4),
        ("rates_body", 3),
        ("specific_force_body", 3),
        ("sim_time_s", 1)
    ],
    limits[("attitude", -1.0, 1.0)]
);

/// Sensor readings, published by the plant.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.Sensors.v3")]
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
message!(
    Sensors,
    "Sensors",
    48 + 17 * 8 + 8 + 16,
    [
        ("gyro", 3),
        ("accel", 3),
        ("gps_position_ned", 3),
        ("gps_velocity_ned", 3),
        ("baro_alt_m", 1),
        ("mag", 3),
        ("airspeed", 1)
    ],
    tail[
        ("gps_stamp_ns", U64, 1),
        ("gps_valid", U32, 1),
        ("baro_valid", U32, 1),
        ("mag_valid", U32, 1),
        ("airspeed_valid", U32, 1)
    ]
);

/// Attitude setpoint: desired attitude and collective thrust.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.AttitudeSetpoint.v3")]
pub struct AttitudeSetpoint {
    pub header: Header,
    /// Desired attitude (q0, qx, qy, qz), body to NED.
    pub attitude: [f64; 4],
    /// Feed-forward body rates [rad/s].
    pub rates_ff: [f64; 3],
    /// Collective thrust, normalised 0..1 (or throttle for the fixed-wing).
    pub thrust: f64,
}
message!(
    AttitudeSetpoint,
    "AttitudeSetpoint",
    48 + 8 * 8,
    [("attitude", 4), ("rates_ff", 3), ("thrust", 1)],
    limits [("attitude", -1.0, 1.0), ("thrust", 0.0, 1.0)]
);

/// Velocity setpoint, NED, with a yaw (heading) reference.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.VelocitySetpoint.v3")]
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
message!(
    VelocitySetpoint,
    "VelocitySetpoint",
    48 + 8 * 8,
    [
        ("velocity_ned", 3),
        ("yaw", 1),
        ("airspeed", 1),
        ("altitude_m", 1),
        ("bank", 1)
    ],
    tail[("_pad", F64, 1)]
);

/// Position / path setpoint: a waypoint, or a path segment to follow.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.PathSetpoint.v3")]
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
message!(
    PathSetpoint,
    "PathSetpoint",
    48 + 9 * 8,
    [
        ("position_ned", 3),
        ("start_ned", 3),
        ("radius_m", 1),
        ("yaw", 1)
    ],
    tail[("waypoint", U32, 1), ("kind", U32, 1)]
);

/// Actuator command: normalised channels plus the body torque / thrust demand behind them.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("flightloop.ActuatorCommand.v3")]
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
message!(
    ActuatorCommand,
    "ActuatorCommand",
    48 + 12 * 8 + 8,
    [("channels", 8), ("torque_body", 3), ("thrust", 1)],
    limits[("channels", -1.0, 1.0)],
    tail[("n_channels", U32, 1), ("_pad", U32, 1)]
);

#[cfg(test)]
mod tests {
    use super::*;
    use flightloop_runtime::cdr::{cdr, from_cdr, ros2_schema};
    use flightloop_runtime::msg::{carries_layout_version, field_offset, Message};

    #[test]
    fn type_names_carry_the_layout_version() {
        // SAFETY: type_name only returns the attribute string.
        let names = unsafe {
            [
                <VehicleState as ZeroCopySend>::type_name(),
                <Sensors as ZeroCopySend>::type_name(),
                <AttitudeSetpoint as ZeroCopySend>::type_name(),
                <VelocitySetpoint as ZeroCopySend>::type_name(),
                <PathSetpoint as ZeroCopySend>::type_name(),
                <ActuatorCommand as ZeroCopySend>::type_name(),
            ]
        };
        for n in names {
            assert!(carries_layout_version(n), "{n}");
        }
    }

    #[test]
    fn every_layout_field_sits_where_the_struct_has_it() {
        use flightloop_runtime::assert_field_at as at;
        at!(VehicleState, header.instance);
        at!(VehicleState, sim_time_s);
        at!(Sensors, airspeed);
        at!(Sensors, gps_stamp_ns);
        at!(Sensors, gps_valid);
        at!(Sensors, airspeed_valid);
        at!(AttitudeSetpoint, thrust);
        at!(VelocitySetpoint, bank);
        at!(VelocitySetpoint, _pad);
        at!(PathSetpoint, yaw);
        at!(PathSetpoint, waypoint);
        at!(PathSetpoint, kind);
        at!(ActuatorCommand, thrust);
        at!(ActuatorCommand, n_channels);
        assert_eq!(field_offset(Sensors::LAYOUT, "no_such"), None);
    }

    #[test]
    fn float_fields_cover_the_leading_f64_fields() {
        let mut s = VehicleState::default();
        s.rates_body[2] = 7.0;
        s.sim_time_s = 3.0;
        assert_eq!(VehicleState::FLOAT_WORDS, 17);
        assert_eq!(
            s.floats()[VehicleState::field_index("rates_body[2]").unwrap()],
            7.0
        );
        assert_eq!(
            s.floats()[VehicleState::field_index("sim_time_s").unwrap()],
            3.0
        );
        let e = VehicleState::field_index("speed").unwrap_err();
        assert!(
            e.contains("position_ned[0..3]") && e.contains("sim_time_s"),
            "{e}"
        );
        assert!(VehicleState::field_index("attitude[4]").is_err());
        let mut c = ActuatorCommand::default();
        c.floats_mut()[ActuatorCommand::field_index("channels[3]").unwrap()] = f64::NAN;
        assert!(c.channels[3].is_nan() && !c.all_finite());
        assert_eq!(Sensors::FLOAT_WORDS, 17);
    }

    #[test]
    fn the_schema_names_every_field_in_order() {
        let s = ros2_schema::<Sensors>();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines[0], "flightloop/Header header");
        assert_eq!(lines[1], "float64[3] gyro");
        assert!(lines.contains(&"uint64 gps_stamp_ns"));
        assert!(lines.contains(&"uint32 airspeed_valid"));
        assert!(lines.contains(&"MSG: flightloop/Header"));
        assert_eq!(*lines.last().unwrap(), "uint32 instance");
        // `_pad` gets a name ROS 2 accepts.
        assert!(ros2_schema::<VelocitySetpoint>().contains("float64 pad\n"));
    }

    #[test]
    fn cdr_is_the_encapsulation_then_the_bytes_and_decodes_back() {
        let mut s = PathSetpoint::default();
        s.header.seq = 7;
        s.position_ned = [1.0, -2.0, 3.5];
        s.waypoint = 4;
        s.kind = 2;
        let mut buf = vec![];
        cdr(&s, &mut buf);
        assert_eq!(&buf[..4], &[0x00, 0x01, 0x00, 0x00]);
        assert_eq!(buf.len(), 4 + core::mem::size_of::<PathSetpoint>());
        // seq is the first uint64 after the encapsulation, little endian.
        assert_eq!(u64::from_le_bytes(buf[4..12].try_into().unwrap()), 7);
        // position_ned[2] sits right after the 48-byte header and two doubles.
        let at = 4 + 48 + 16;
        assert_eq!(f64::from_le_bytes(buf[at..at + 8].try_into().unwrap()), 3.5);
        assert_eq!(from_cdr::<PathSetpoint>(&buf), Some(s));
        assert_eq!(from_cdr::<VehicleState>(&buf), None);
    }
}
