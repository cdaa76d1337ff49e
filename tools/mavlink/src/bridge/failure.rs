//! MAV_CMD_INJECT_FAILURE onto flightloop's topic faults.
//!
//! The command names a failure unit (param1, `FAILURE_UNIT`), a failure type (param2,
//! `FAILURE_TYPE`) and an instance (param3, 0 for all); it has no duration, so the fault lasts
//! `[mavlink] failure_s`. flightloop's faults act on a topic's samples: a sensor's failure
//! acts on its field of the sensors sample where the fault kind takes a field (off, garbage,
//! wrong), and on the whole sensors sample where it does not (stuck, slow, delayed,
//! intermittent: every sensor of the sample then). The table:
//!
//! | type         | sensor (gyro, accel, mag, baro, gps, airspeed) | motor (instance i, 0 all) |
//! |--------------|-----------------------------------------------|---------------------------|
//! | off          | nan on its field (readers drop the sample)   | set channels[i-1] = 0     |
//! | stuck        | freeze the sensors sample                    | freeze the actuators      |
//! | garbage      | noise on its field (`GARBAGE_STD`)           | noise 0.5 on the channel  |
//! | wrong        | add a bias to its field (`WRONG_BIAS`)       | scale the channel by 0.5  |
//! | slow         | drop 4 samples of 5                          | refused                   |
//! | delayed      | delay 200 ms                                 | delay 200 ms              |
//! | intermittent | drop half the samples                        | drop half                 |
//!
//! Everything else (ok, the other units) is refused with a reason.

use flightloop_runtime::fault::FaultKind;

/// A failure as the inject command's options.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapped {
    pub topic: String,
    pub kind: FaultKind,
    pub field: Option<String>,
    pub value: Option<f64>,
    pub probability: Option<f64>,
    pub delay_ms: Option<f64>,
    /// What it does, for STATUSTEXT and the report.
    pub text: String,
}

/// The failure units flightloop simulates: (FAILURE_UNIT value, name, sensors field).
const SENSORS: &[(u32, &str, &str)] = &[
    (0, "gyro", "gyro"),
    (1, "accel", "accel"),
    (2, "mag", "mag"),
    (3, "baro", "baro_alt_m"),
    (4, "gps", "gps_position_ned"),
    (8, "airspeed", "airspeed"),
];
/// FAILURE_UNIT_SYSTEM_MOTOR.
const MOTOR: u32 = 101;

/// Noise standard deviation of a garbage sensor, in the field's unit.
fn garbage_std(unit: u32) -> f64 {
    match unit {
        0 => 1.0,  // rad/s
        1 => 10.0, // m/s^2
        2 => 1.0,  // normalised field
        8 => 10.0, // m/s
        _ => 20.0, // m (baro, gps)
    }
}

/// Bias of a wrong sensor, in the field's unit.
fn wrong_bias(unit: u32) -> f64 {
    match unit {
        0 => 0.2, // rad/s
        1 => 2.0, // m/s^2
        2 => 0.5,
        8 => 5.0,  // m/s
        _ => 10.0, // m
    }
}

fn type_name(ty: u32) -> &'static str {
    match ty {
        0 => "ok",
        1 => "off",
        2 => "stuck",
        3 => "garbage",
        4 => "wrong",
        5 => "slow",
        6 => "delayed",
        7 => "intermittent",
        _ => "unknown",
    }
}

impl Mapped {
    fn new(topic: &str, kind: FaultKind, field: Option<String>, text: String) -> Mapped {
        Mapped {
            topic: topic.to_string(),
            kind,
            field,
            value: None,
            probability: None,
            delay_ms: None,
            text,
        }
    }
}

/// The fault for failure `unit` / `ty` / `instance` on the run's `sensors` and `actuators`
/// topics, or why there is none.
pub fn map(
    unit: u32,
    ty: u32,
    instance: u32,
    sensors: &str,
    actuators: &str,
) -> Result<Mapped, String> {
    let tname = type_name(ty);
    if ty == 0 {
        return Err("failure type ok: a failure ends by itself after [mavlink] failure_s".into());
    }
    if tname == "unknown" {
        return Err(format!("failure type {ty} is not in FAILURE_TYPE"));
    }
    if let Some(&(_, name, field)) = SENSORS.iter().find(|(u, _, _)| *u == unit) {
        return Ok(sensor(unit, name, field, ty, sensors));
    }
    if unit != MOTOR {
        return Err(format!(
            "failure unit {unit} is not simulated; flightloop injects gyro (0), accel (1), mag (2), baro (3), gps (4), airspeed (8) and motor (101)"
        ));
    }
    motor(instance, ty, actuators)
}

/// Failure type `ty` (1..=7) of sensor `name` (FAILURE_UNIT `unit`), whose field of the
/// `sensors` sample is `field`.
fn sensor(unit: u32, name: &str, field: &str, ty: u32, sensors: &str) -> Mapped {
    let tname = type_name(ty);
    let f = Some(field.to_string());
    let whole = |kind| {
        Mapped::new(
            sensors,
            kind,
            None,
            format!("{name} {tname}: {kind} on the whole {sensors} sample"),
        )
    };
    match ty {
        1 => Mapped::new(
            sensors,
            FaultKind::Nan,
            f,
            format!("{name} off: nan on {sensors}.{field}"),
        ),
        2 => whole(FaultKind::Freeze),
        3 => Mapped {
            value: Some(garbage_std(unit)),
            ..Mapped::new(
                sensors,
                FaultKind::Noise,
                f,
                format!(
                    "{name} garbage: noise {} on {sensors}.{field}",
                    garbage_std(unit)
                ),
            )
        },
        4 => Mapped {
            value: Some(wrong_bias(unit)),
            ..Mapped::new(
                sensors,
                FaultKind::Add,
                f,
                format!("{name} wrong: {sensors}.{field} + {}", wrong_bias(unit)),
            )
        },
        5 => Mapped {
            probability: Some(0.8),
            ..whole(FaultKind::Drop)
        },
        6 => Mapped {
            delay_ms: Some(200.0),
            ..whole(FaultKind::Delay)
        },
        _ => Mapped {
            probability: Some(0.5),
            ..whole(FaultKind::Drop)
        },
    }
}

/// Failure type `ty` (1..=7) of motor `instance` (0: every motor) on the `actuators` topic.
fn motor(instance: u32, ty: u32, actuators: &str) -> Result<Mapped, String> {
    let (field, which) = match instance {
        0 => ("channels".to_string(), "every motor".to_string()),
        i if i <= 8 => (format!("channels[{}]", i - 1), format!("motor {i}")),
        i => return Err(format!("motor instance {i}: give 0 (all) or 1..8")),
    };
    let f = Some(field.clone());
    let m = |kind, field: Option<String>, text: String| Mapped::new(actuators, kind, field, text);
    Ok(match ty {
        1 => Mapped {
            value: Some(0.0),
            ..m(
                FaultKind::Set,
                f,
                format!("{which} off: {actuators}.{field} = 0"),
            )
        },
        2 => m(
            FaultKind::Freeze,
            None,
            format!("{which} stuck: freeze on the whole {actuators} sample"),
        ),
        3 => Mapped {
            value: Some(0.5),
            ..m(
                FaultKind::Noise,
                f,
                format!("{which} garbage: noise 0.5 on {actuators}.{field}"),
            )
        },
        4 => Mapped {
            value: Some(0.5),
            ..m(
                FaultKind::Scale,
                f,
                format!("{which} wrong: {actuators}.{field} x 0.5"),
            )
        },
        5 => return Err("motor slow has no flightloop fault".into()),
        6 => Mapped {
            delay_ms: Some(200.0),
            ..m(
                FaultKind::Delay,
                None,
                format!("{which} delayed: delay 200 ms on the whole {actuators} sample"),
            )
        },
        _ => Mapped {
            probability: Some(0.5),
            ..m(
                FaultKind::Drop,
                None,
                format!("{which} intermittent: drop half the {actuators} samples"),
            )
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sensor_off_is_nan_on_its_field() {
        let f = map(0, 1, 0, "sensors", "actuators").unwrap();
        assert_eq!((f.topic.as_str(), f.kind), ("sensors", FaultKind::Nan));
        assert_eq!(f.field.as_deref(), Some("gyro"));
        let g = map(4, 4, 0, "sensors", "actuators").unwrap();
        assert_eq!((g.kind, g.value), (FaultKind::Add, Some(10.0)));
        assert_eq!(g.field.as_deref(), Some("gps_position_ned"));
    }

    #[test]
    fn a_motor_off_sets_its_channel_to_zero() {
        let f = map(101, 1, 2, "sensors", "actuators").unwrap();
        assert_eq!((f.kind, f.value), (FaultKind::Set, Some(0.0)));
        assert_eq!(f.field.as_deref(), Some("channels[1]"));
        assert_eq!(
            map(101, 1, 0, "s", "a").unwrap().field.as_deref(),
            Some("channels")
        );
        assert!(map(101, 1, 9, "s", "a").is_err());
    }

    #[test]
    fn what_has_no_mapping_is_refused_with_a_reason() {
        assert!(map(100, 1, 0, "s", "a")
            .unwrap_err()
            .contains("not simulated"));
        assert!(map(0, 0, 0, "s", "a")
            .unwrap_err()
            .contains("ends by itself"));
        assert!(map(0, 42, 0, "s", "a")
            .unwrap_err()
            .contains("FAILURE_TYPE"));
        assert!(map(101, 5, 0, "s", "a").is_err());
    }
}
