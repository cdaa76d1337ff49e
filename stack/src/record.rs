//! The `record` kind: the state / setpoint log of a run (`log.csv`).
//!
//! A recorder reads the true state and, where the loop set has them, the velocity (or
//! guidance) setpoint, the attitude setpoint, the actuator command and the airspeed sensor,
//! at its own rate, into rows preallocated for the whole run (no allocation on the real-time
//! path: rows beyond the capacity are counted, not stored). The file is written after the last
//! release. Missing inputs leave their columns empty.

use crate::msg::{ActuatorCommand, AttitudeSetpoint, Sensors, VehicleState, VelocitySetpoint};
use flightloop_plant::rotation::quat_to_euler;
use flightloop_runtime::config::{KindInfo, PortDecl};
use flightloop_runtime::lockstep::time_ns;
use flightloop_runtime::node::{Builder, Loop, NodeContext, NodeError};
use flightloop_runtime::periodic::Release;
use flightloop_runtime::port::Subscriber;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The columns of `log.csv`, in order. Angles in degrees, NED positions and velocities.
pub const COLUMNS: [&str; 31] = [
    "t_s",
    "pn",
    "pe",
    "pd",
    "vn",
    "ve",
    "vd",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
    "p",
    "q",
    "r",
    "sp_vn",
    "sp_ve",
    "sp_vd",
    "sp_yaw_deg",
    "sp_airspeed",
    "sp_altitude_m",
    "sp_bank_deg",
    "att_sp_roll_deg",
    "att_sp_pitch_deg",
    "att_sp_yaw_deg",
    "att_sp_thrust",
    "act0",
    "act1",
    "act2",
    "act3",
    "airspeed",
    "input_age_state_us",
    "release",
];

const N: usize = COLUMNS.len();

/// Most rows one recorder keeps (a week at 50 Hz would be 30 M).
const MAX_ROWS: usize = 1_000_000;

fn optional(port: &'static str) -> PortDecl {
    PortDecl {
        port,
        default_topic: port,
        command: false,
        depth: 1,
        optional: true,
        msg: crate::quad::msg_of(port),
    }
}

/// The recorder kind.
pub fn kinds() -> Vec<(KindInfo, Builder)> {
    vec![(
        KindInfo {
            name: "record",
            description: "the state / setpoint log log.csv: true state, velocity or guidance setpoint, attitude setpoint, actuators, airspeed, at the loop's rate; optional inputs left empty when absent",
            inputs: vec![
                crate::quad::port("state", "state", false),
                optional("velocity_sp"),
                optional("attitude_sp"),
                optional("actuators"),
                optional("sensors"),
            ],
            outputs: vec![],
            params: &[],
        },
        build as Builder,
    )]
}

/// The recorder.
pub struct Recorder {
    state: Subscriber<VehicleState>,
    vel: Option<Subscriber<VelocitySetpoint>>,
    att: Option<Subscriber<AttitudeSetpoint>>,
    act: Option<Subscriber<ActuatorCommand>>,
    sensors: Option<Subscriber<Sensors>>,
    rows: Vec<[f64; N]>,
    dropped: u64,
}

fn build(ctx: &mut NodeContext) -> Result<Box<dyn Loop>, NodeError> {
    let run = &ctx.resolved.set.run;
    // Every release of the run, plus slack for the start-up.
    // At most MAX_ROWS rows (31 columns of 8 bytes: 248 MB); a longer log counts what it
    // could not keep.
    let capacity = ((run.duration_s * ctx.lp.rate_hz as f64).ceil() as usize + 64).min(MAX_ROWS);
    Ok(Box::new(Recorder {
        state: ctx.input("state")?,
        vel: ctx.input_opt("velocity_sp")?,
        att: ctx.input_opt("attitude_sp")?,
        act: ctx.input_opt("actuators")?,
        sensors: ctx.input_opt("sensors")?,
        rows: Vec::with_capacity(capacity),
        dropped: 0,
    }))
}

impl Loop for Recorder {
    fn step(&mut self, rel: &Release) -> Result<(), NodeError> {
        let now = time_ns();
        let Some(s) = self.state.latest(now)? else {
            return Ok(());
        };
        let mut row = [f64::NAN; N];
        let x = &s.sample;
        row[0] = x.sim_time_s;
        row[1..4].copy_from_slice(&x.position_ned);
        row[4..7].copy_from_slice(&x.velocity_ned);
        let (phi, theta, psi) = quat_to_euler(x.attitude);
        row[7..10].copy_from_slice(&[phi.to_degrees(), theta.to_degrees(), psi.to_degrees()]);
        row[10..13].copy_from_slice(&x.rates_body);
        // A failed read is an error of the run (lockstep overflow, a broken port), not an
        // empty cell.
        if let Some(v) = self
            .vel
            .as_mut()
            .map(|v| v.latest(now))
            .transpose()?
            .flatten()
        {
            let v = &v.sample;
            row[13..16].copy_from_slice(&v.velocity_ned);
            row[16] = v.yaw.to_degrees();
            row[17] = v.airspeed;
            row[18] = v.altitude_m;
            row[19] = v.bank.to_degrees();
        }
        if let Some(a) = self
            .att
            .as_mut()
            .map(|a| a.latest(now))
            .transpose()?
            .flatten()
        {
            let (r, p, y) = quat_to_euler(a.sample.attitude);
            row[20..23].copy_from_slice(&[r.to_degrees(), p.to_degrees(), y.to_degrees()]);
            row[23] = a.sample.thrust;
        }
        if let Some(c) = self
            .act
            .as_mut()
            .map(|c| c.latest(now))
            .transpose()?
            .flatten()
        {
            row[24..28].copy_from_slice(&c.sample.channels[..4]);
        }
        if let Some(m) = self
            .sensors
            .as_mut()
            .map(|m| m.latest(now))
            .transpose()?
            .flatten()
        {
            if m.sample.airspeed_valid != 0 {
                row[28] = m.sample.airspeed;
            }
        }
        row[29] = now.saturating_sub(x.header.stamp_ns) as f64 * 1e-3;
        row[30] = rel.index as f64;
        if self.rows.len() < self.rows.capacity() {
            self.rows.push(row);
        } else {
            self.dropped += 1;
        }
        Ok(())
    }

    fn counters(&self, out: &mut BTreeMap<String, f64>) {
        out.insert("log_rows".into(), self.rows.len() as f64);
        out.insert("log_rows_dropped".into(), self.dropped as f64);
    }

    fn finish(&mut self, run_dir: &std::path::Path) -> Result<(), NodeError> {
        let mut s = COLUMNS.join(",");
        s.push('\n');
        for row in &self.rows {
            for (i, v) in row.iter().enumerate() {
                if i > 0 {
                    s.push(',');
                }
                if v.is_finite() {
                    let _ = write!(s, "{v}");
                }
            }
            s.push('\n');
        }
        let path = run_dir.join(flightloop_runtime::run_dir::LOG);
        std::fs::write(&path, s).map_err(|e| NodeError::Law {
            loop_name: "record".into(),
            what: format!("cannot write {}: {e}", path.display()),
        })
    }
}
