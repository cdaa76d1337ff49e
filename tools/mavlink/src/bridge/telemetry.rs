//! The telemetry a ground station needs, made from the run's samples: what each MAVLink
//! message's fields mean (common dialect, mavlink.io) in flightloop's frames.
//!
//! Frames: the state's position and velocity are NED about the run's origin, which is
//! `[mavlink] home` on the globe (a flat earth about home: the runs are a few kilometres
//! across, where the error is centimetres); the attitude quaternion is body to NED
//! (q0, qx, qy, qz), MAVLink's ATTITUDE_QUATERNION order too.

use mavlink::dialects::common::*;

use flightloop_plant::rotation::quat_to_euler;
use flightloop_stack::msg::{ActuatorCommand, Sensors, VehicleState};

/// Mean earth radius [m] (WGS-84's authalic radius), for the flat-earth conversion.
const EARTH_RADIUS_M: f64 = 6_371_007.2;

/// The vehicle as the telemetry shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleType {
    Quadrotor,
    FixedWing,
}

impl VehicleType {
    pub fn mav_type(self) -> MavType {
        match self {
            VehicleType::Quadrotor => MavType::MAV_TYPE_QUADROTOR,
            VehicleType::FixedWing => MavType::MAV_TYPE_FIXED_WING,
        }
    }
}

/// Home: the NED origin on the globe.
#[derive(Debug, Clone, Copy)]
pub struct Home {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Above mean sea level [m].
    pub alt_m: f64,
}

impl Home {
    /// Latitude and longitude [deg] of NED position (north, east) about home.
    pub fn lat_lon(&self, north: f64, east: f64) -> (f64, f64) {
        let lat = self.lat_deg + (north / EARTH_RADIUS_M).to_degrees();
        let lon =
            self.lon_deg + (east / (EARTH_RADIUS_M * self.lat_deg.to_radians().cos())).to_degrees();
        (lat, lon)
    }
}

/// Milliseconds since the run's start, MAVLink's `time_boot_ms`, from simulated time.
pub fn time_boot_ms(s: &VehicleState) -> u32 {
    (s.sim_time_s.max(0.0) * 1000.0).round() as u32
}

/// Heading [deg] 0..360 from yaw [rad].
fn heading_deg(yaw: f64) -> f64 {
    yaw.to_degrees().rem_euclid(360.0)
}

/// Pressure [hPa] at `alt_m` above mean sea level in the standard atmosphere (ISA, below
/// 11 km).
pub fn isa_pressure_hpa(alt_m: f64) -> f64 {
    1013.25 * (1.0 - 2.25577e-5 * alt_m).powf(5.25588)
}

/// What the stack does, as the HEARTBEAT's custom mode says it. There are no modes to switch
/// (the set flies from its start), so the mode only names what it flies: PX4's encoding
/// (main mode in byte 2, sub mode in byte 3), which MAVSDK and QGroundControl read for any
/// autopilot but ArduPilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StackMode {
    /// A loop of the set flies waypoints: AUTO / MISSION.
    Mission,
    /// No loop flies waypoints: the set holds its setpoints, AUTO / LOITER (MAVSDK's Hold).
    Hold,
}

impl StackMode {
    /// PX4_CUSTOM_MAIN_MODE_AUTO.
    const AUTO: u32 = 4;

    pub fn custom_mode(self) -> u32 {
        // PX4_CUSTOM_SUB_MODE_AUTO_MISSION 4, _LOITER 3.
        let sub = match self {
            StackMode::Mission => 4,
            StackMode::Hold => 3,
        };
        (Self::AUTO << 16) | (sub << 24)
    }
}

pub fn heartbeat(
    vehicle: VehicleType,
    mode: StackMode,
    flying: bool,
    failsafe: bool,
) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_HIL_ENABLED;
    if flying {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    let system_status = match (flying, failsafe) {
        (_, true) => MavState::MAV_STATE_CRITICAL,
        (true, false) => MavState::MAV_STATE_ACTIVE,
        (false, false) => MavState::MAV_STATE_STANDBY,
    };
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: mode.custom_mode(),
        mavtype: vehicle.mav_type(),
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode: base,
        system_status,
        mavlink_version: 3,
    })
}

/// Euler angles (roll, pitch, yaw) [rad] of the state's attitude (3-2-1).
pub fn euler(s: &VehicleState) -> (f64, f64, f64) {
    quat_to_euler(s.attitude)
}

pub fn attitude(s: &VehicleState) -> MavMessage {
    let (roll, pitch, yaw) = euler(s);
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: time_boot_ms(s),
        roll: roll as f32,
        pitch: pitch as f32,
        yaw: yaw as f32,
        rollspeed: s.rates_body[0] as f32,
        pitchspeed: s.rates_body[1] as f32,
        yawspeed: s.rates_body[2] as f32,
    })
}

pub fn attitude_quaternion(s: &VehicleState) -> MavMessage {
    let q = s.attitude;
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: time_boot_ms(s),
        q1: q[0] as f32,
        q2: q[1] as f32,
        q3: q[2] as f32,
        q4: q[3] as f32,
        rollspeed: s.rates_body[0] as f32,
        pitchspeed: s.rates_body[1] as f32,
        yawspeed: s.rates_body[2] as f32,
    })
}

pub fn local_position_ned(s: &VehicleState) -> MavMessage {
    let (p, v) = (s.position_ned, s.velocity_ned);
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: time_boot_ms(s),
        x: p[0] as f32,
        y: p[1] as f32,
        z: p[2] as f32,
        vx: v[0] as f32,
        vy: v[1] as f32,
        vz: v[2] as f32,
    })
}

fn clamp_i16(x: f64) -> i16 {
    x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

pub fn global_position_int(s: &VehicleState, home: &Home) -> MavMessage {
    let (p, v) = (s.position_ned, s.velocity_ned);
    let (lat, lon) = home.lat_lon(p[0], p[1]);
    let (_, _, yaw) = euler(s);
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: time_boot_ms(s),
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: ((home.alt_m - p[2]) * 1000.0).round() as i32,
        relative_alt: (-p[2] * 1000.0).round() as i32,
        vx: clamp_i16(v[0] * 100.0),
        vy: clamp_i16(v[1] * 100.0),
        vz: clamp_i16(v[2] * 100.0),
        hdg: ((heading_deg(yaw) * 100.0).round() as u16) % 36000,
    })
}

/// GPS_RAW_INT from the sensors' last GPS fix (its position and velocity NED about home):
/// a 3D fix; accuracy and satellites unknown (UINT16_MAX / 255, as the message allows).
pub fn gps_raw_int(x: &Sensors, home: &Home, time_usec: u64) -> MavMessage {
    let (p, v) = (x.gps_position_ned, x.gps_velocity_ned);
    let (lat, lon) = home.lat_lon(p[0], p[1]);
    let ground = v[0].hypot(v[1]);
    let cog = match ground > 0.1 {
        true => (v[1].atan2(v[0]).to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000,
        false => u16::MAX,
    };
    MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        time_usec,
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: ((home.alt_m - p[2]) * 1000.0).round() as i32,
        eph: u16::MAX,
        epv: u16::MAX,
        vel: (ground * 100.0).round().min(65534.0) as u16,
        cog,
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: 255,
    })
}

/// HOME_POSITION: the NED origin (QGroundControl puts its home marker there).
pub fn home_position(home: &Home) -> MavMessage {
    MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: (home.lat_deg * 1e7).round() as i32,
        longitude: (home.lon_deg * 1e7).round() as i32,
        altitude: (home.alt_m * 1000.0).round() as i32,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        q: [1.0, 0.0, 0.0, 0.0],
        approach_x: 0.0,
        approach_y: 0.0,
        approach_z: 0.0,
    })
}

/// Throttle 0..1 of an actuator command: the mean motor command of a quadrotor, channel 3
/// (delta_t) of a fixed-wing.
pub fn throttle(vehicle: VehicleType, a: &ActuatorCommand) -> f64 {
    let n = (a.n_channels as usize).min(a.channels.len());
    let t = match vehicle {
        VehicleType::Quadrotor if n > 0 => a.channels[..n].iter().sum::<f64>() / n as f64,
        VehicleType::FixedWing if n > 3 => a.channels[3],
        _ => 0.0,
    };
    t.clamp(0.0, 1.0)
}

pub fn vfr_hud(
    vehicle: VehicleType,
    s: &VehicleState,
    sensors: Option<&Sensors>,
    a: Option<&ActuatorCommand>,
    home: &Home,
) -> MavMessage {
    let v = s.velocity_ned;
    let ground = v[0].hypot(v[1]);
    let air = match sensors {
        Some(x) if x.airspeed_valid != 0 => x.airspeed,
        _ => ground.hypot(v[2]),
    };
    let (_, _, yaw) = euler(s);
    MavMessage::VFR_HUD(VFR_HUD_DATA {
        airspeed: air as f32,
        groundspeed: ground as f32,
        alt: (home.alt_m - s.position_ned[2]) as f32,
        climb: (-v[2]) as f32,
        heading: heading_deg(yaw).round() as i16 % 360,
        throttle: a.map_or(0, |a| (throttle(vehicle, a) * 100.0).round() as u16),
    })
}

/// Air density at sea level in the standard atmosphere [kg/m^3].
const RHO_0: f32 = 1.225;

pub fn highres_imu(x: &Sensors, home: &Home, time_usec: u64) -> MavMessage {
    let alt = home.alt_m + x.baro_alt_m;
    let mut fields = HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XACC
        | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YACC
        | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZACC
        | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XGYRO
        | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YGYRO
        | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZGYRO;
    if x.mag_valid != 0 {
        fields |= HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XMAG
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YMAG
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZMAG;
    }
    if x.baro_valid != 0 {
        fields |= HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ABS_PRESSURE
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_PRESSURE_ALT;
    }
    if x.airspeed_valid != 0 {
        fields |= HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_DIFF_PRESSURE;
    }
    MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
        time_usec,
        xacc: x.accel[0] as f32,
        yacc: x.accel[1] as f32,
        zacc: x.accel[2] as f32,
        xgyro: x.gyro[0] as f32,
        ygyro: x.gyro[1] as f32,
        zgyro: x.gyro[2] as f32,
        // The plant's field is normalised; MAVLink's unit is gauss (about 0.5 at mid
        // latitudes).
        xmag: (x.mag[0] * 0.5) as f32,
        ymag: (x.mag[1] * 0.5) as f32,
        zmag: (x.mag[2] * 0.5) as f32,
        abs_pressure: isa_pressure_hpa(alt) as f32,
        diff_pressure: 0.5 * RHO_0 * (x.airspeed * x.airspeed) as f32 / 100.0,
        pressure_alt: alt as f32,
        temperature: 15.0,
        fields_updated: fields,
    })
}

/// PWM [us] of a normalised channel: 1000..2000 for motors and throttle (0..1), 1500 +- 500
/// for surfaces (-1..1).
pub fn pwm(vehicle: VehicleType, channel: usize, x: f64) -> u16 {
    let motor = match vehicle {
        VehicleType::Quadrotor => true,
        VehicleType::FixedWing => channel == 3,
    };
    let us = match motor {
        true => 1000.0 + 1000.0 * x.clamp(0.0, 1.0),
        false => 1500.0 + 500.0 * x.clamp(-1.0, 1.0),
    };
    us.round() as u16
}

pub fn servo_output_raw(vehicle: VehicleType, a: &ActuatorCommand, time_usec: u64) -> MavMessage {
    let n = (a.n_channels as usize).min(8);
    let ch = |i: usize| match i < n {
        true => pwm(vehicle, i, a.channels[i]),
        false => 0,
    };
    MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
        time_usec: time_usec as u32,
        servo1_raw: ch(0),
        servo2_raw: ch(1),
        servo3_raw: ch(2),
        servo4_raw: ch(3),
        servo5_raw: ch(4),
        servo6_raw: ch(5),
        servo7_raw: ch(6),
        servo8_raw: ch(7),
        port: 0,
    })
}

/// SYS_STATUS: the sensors the plant simulates, healthy while their samples arrive and carry
/// no fault flag; no battery model (voltage and remaining unknown, as the message allows).
pub fn sys_status(vehicle: VehicleType, sensors_healthy: bool, drops: u16) -> MavMessage {
    let mut present = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    if vehicle == VehicleType::FixedWing {
        present |= MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE;
    }
    let health = match sensors_healthy {
        true => present,
        false => MavSysStatusSensor::empty(),
    };
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: present,
        onboard_control_sensors_health: health,
        load: 0,
        voltage_battery: u16::MAX,
        current_battery: -1,
        drop_rate_comm: drops,
        errors_comm: 0,
        errors_count1: 0,
        errors_count2: 0,
        errors_count3: 0,
        errors_count4: 0,
        battery_remaining: -1,
    })
}

/// AUTOPILOT_VERSION: what the bridge speaks (MAVLink 2, parameters cast to float, integer
/// missions); the version is flightloop's.
pub fn autopilot_version(system_id: u8) -> MavMessage {
    let v: Vec<u32> = env!("CARGO_PKG_VERSION")
        .split('.')
        .map(|x| x.parse().unwrap_or(0))
        .collect();
    let sw = (v.first().copied().unwrap_or(0) << 24)
        | (v.get(1).copied().unwrap_or(0) << 16)
        | (v.get(2).copied().unwrap_or(0) << 8)
        | 255; // FIRMWARE_VERSION_TYPE_OFFICIAL
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        uid: system_id as u64,
        flight_sw_version: sw,
        middleware_sw_version: 0,
        os_sw_version: 0,
        board_version: 0,
        vendor_id: 0,
        product_id: 0,
        flight_custom_version: [0; 8],
        middleware_custom_version: [0; 8],
        os_custom_version: [0; 8],
    })
}

pub fn mission_current(seq: u16) -> MavMessage {
    MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA { seq })
}

/// STATUSTEXT of `text` (cut at 50 bytes, the message's field).
/// STATUSTEXT messages of `text`: 50 bytes each (the field's size), split at characters and,
/// where one is near, at a space, so that a long reason (a parameter's range, a refusal with
/// its fix) arrives whole, in order, over several messages.
pub fn statustexts(severity: MavSeverity, text: &str) -> Vec<MavMessage> {
    let mut out = vec![];
    let mut rest = text;
    loop {
        let mut cut = rest.len().min(50);
        while !rest.is_char_boundary(cut) {
            cut -= 1;
        }
        if cut < rest.len() {
            if let Some(space) = rest[..cut].rfind(' ').filter(|&k| k >= 30) {
                cut = space + 1;
            }
        }
        let mut arr = [0u8; 50];
        arr[..cut].copy_from_slice(&rest.as_bytes()[..cut]);
        out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: arr.into(),
        }));
        rest = &rest[cut..];
        if rest.is_empty() {
            return out;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flightloop_plant::rotation::euler_to_quat;

    fn state() -> VehicleState {
        VehicleState {
            position_ned: [100.0, -50.0, -20.0],
            velocity_ned: [3.0, 4.0, -1.0],
            attitude: euler_to_quat(0.1, -0.2, 1.5),
            rates_body: [0.01, 0.02, 0.03],
            sim_time_s: 12.3456,
            ..Default::default()
        }
    }

    const HOME: Home = Home {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };

    #[test]
    fn the_heartbeats_mode_is_px4s_auto_mission_or_hold() {
        // The values a PX4 vehicle sends in AUTO / MISSION and AUTO / LOITER (its Hold).
        assert_eq!(StackMode::Mission.custom_mode(), 0x0404_0000);
        assert_eq!(StackMode::Hold.custom_mode(), 0x0304_0000);
        let MavMessage::HEARTBEAT(h) =
            heartbeat(VehicleType::FixedWing, StackMode::Mission, false, false)
        else {
            panic!("a heartbeat");
        };
        assert_eq!(h.custom_mode, 67_371_008);
        assert!(h
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
        assert!(!h
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    }

    #[test]
    fn attitude_is_the_states_euler_angles() {
        let MavMessage::ATTITUDE(a) = attitude(&state()) else {
            panic!()
        };
        assert_eq!(a.time_boot_ms, 12346);
        // f32 keeps 7 digits: 1e-6 rad.
        assert!((a.roll - 0.1).abs() < 1e-6 && (a.pitch + 0.2).abs() < 1e-6);
        assert!((a.yaw - 1.5).abs() < 1e-6);
        assert_eq!(a.yawspeed, 0.03);
    }

    #[test]
    fn global_position_is_home_plus_the_ned_offset() {
        let MavMessage::GLOBAL_POSITION_INT(g) = global_position_int(&state(), &HOME) else {
            panic!()
        };
        // 100 m north is 100 / R rad of latitude: 8.993e-4 deg.
        let dlat = 100.0 / EARTH_RADIUS_M * 180.0 / std::f64::consts::PI;
        assert_eq!(g.lat, ((HOME.lat_deg + dlat) * 1e7).round() as i32);
        assert!(g.lon < (HOME.lon_deg * 1e7) as i32, "50 m west");
        assert_eq!(g.alt, 508_000);
        assert_eq!(g.relative_alt, 20_000);
        assert_eq!((g.vx, g.vy, g.vz), (300, 400, -100));
        assert_eq!(g.hdg, (1.5f64.to_degrees() * 100.0).round() as u16);
    }

    #[test]
    fn a_round_trip_through_the_globe_is_within_a_millimetre() {
        // Back from lat/lon to metres with the same radius.
        let (lat, lon) = HOME.lat_lon(1234.5, -678.9);
        let n = (lat - HOME.lat_deg).to_radians() * EARTH_RADIUS_M;
        let e =
            (lon - HOME.lon_deg).to_radians() * EARTH_RADIUS_M * HOME.lat_deg.to_radians().cos();
        assert!((n - 1234.5).abs() < 1e-6 && (e + 678.9).abs() < 1e-6);
    }

    #[test]
    fn pwm_of_motors_and_surfaces() {
        assert_eq!(pwm(VehicleType::Quadrotor, 2, 0.5), 1500);
        assert_eq!(pwm(VehicleType::Quadrotor, 0, 1.5), 2000);
        assert_eq!(pwm(VehicleType::FixedWing, 0, -1.0), 1000);
        assert_eq!(pwm(VehicleType::FixedWing, 3, 0.25), 1250);
    }

    #[test]
    fn isa_pressure_at_sea_level_and_at_1000_m() {
        assert!((isa_pressure_hpa(0.0) - 1013.25).abs() < 1e-9);
        // ISA table: 898.76 hPa at 1000 m.
        assert!((isa_pressure_hpa(1000.0) - 898.76).abs() < 0.05);
    }

    #[test]
    fn a_long_statustext_arrives_whole_over_several_messages() {
        let text = format!(
            "velocity.kp_z: 400 is outside its range 0..100; {}",
            "x".repeat(60)
        );
        let parts = statustexts(MavSeverity::MAV_SEVERITY_INFO, &text);
        let mut joined = Vec::new();
        for m in &parts {
            let MavMessage::STATUSTEXT(t) = m else {
                panic!()
            };
            let bytes: Vec<u8> = t.text.iter().copied().take_while(|&b| b != 0).collect();
            assert!(bytes.len() <= 50);
            joined.extend(bytes);
        }
        assert!(parts.len() >= 3, "{}", parts.len());
        assert_eq!(String::from_utf8(joined).unwrap(), text);
        // The range's upper bound is in the first message, split at a space.
        let MavMessage::STATUSTEXT(t) = &parts[0] else {
            panic!()
        };
        let first: Vec<u8> = t.text.iter().copied().take_while(|&b| b != 0).collect();
        assert!(String::from_utf8(first).unwrap().ends_with("0..100; "));
        assert_eq!(
            statustexts(MavSeverity::MAV_SEVERITY_INFO, "short").len(),
            1
        );
    }
}
