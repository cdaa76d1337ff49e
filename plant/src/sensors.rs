//! Sensors: gyro, accelerometer (specific force), GPS position / velocity at its own rate with
//! latency, barometer, magnetometer and airspeed, each with white noise and a bias random
//! walk (GPS: on position), all from one seeded generator; ideal when configured so.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::rigid_body::State;
use crate::wind::Gaussian;

/// Sensor parameters (noise as standard deviations per sample).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParams {
    /// No noise, no bias, no latency.
    pub ideal: bool,
    pub gyro_noise: f64,
    /// Bias random walk [rad/s / sqrt(s)].
    pub gyro_bias_walk: f64,
    pub accel_noise: f64,
    /// [m/s^2 / sqrt(s)]
    pub accel_bias_walk: f64,
    pub gps_rate_hz: f64,
    pub gps_latency_s: f64,
    pub gps_pos_noise: f64,
    pub gps_vel_noise: f64,
    pub baro_noise: f64,
    /// [m / sqrt(s)]
    pub baro_bias_walk: f64,
    pub mag_noise: f64,
    /// [1 / sqrt(s)] of the normalised field
    pub mag_bias_walk: f64,
    pub airspeed_noise: f64,
    /// [m/s / sqrt(s)]
    pub airspeed_bias_walk: f64,
    /// GPS position bias walk [m / sqrt(s)]
    pub gps_bias_walk: f64,
    /// Magnetic inclination [deg] of the NED field (1, 0, tan(incl)) normalised.
    pub mag_inclination_deg: f64,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            ideal: false,
            gyro_noise: 0.003,
            gyro_bias_walk: 1e-4,
            accel_noise: 0.05,
            accel_bias_walk: 1e-3,
            gps_rate_hz: 10.0,
            gps_latency_s: 0.1,
            gps_pos_noise: 0.3,
            gps_vel_noise: 0.05,
            baro_noise: 0.2,
            baro_bias_walk: 0.01,
            mag_noise: 0.005,
            mag_bias_walk: 1e-4,
            airspeed_noise: 0.2,
            airspeed_bias_walk: 0.005,
            gps_bias_walk: 0.02,
            mag_inclination_deg: 60.0,
        }
    }
}

/// One reading of every sensor.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reading {
    pub gyro: DVec3,
    pub accel: DVec3,
    pub gps_position: DVec3,
    pub gps_velocity: DVec3,
    /// Time the delivered fix was taken [s]; valid when `gps_new`.
    pub gps_time_s: f64,
    pub gps_new: bool,
    pub baro_alt: f64,
    pub mag: DVec3,
    pub airspeed: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct Fix {
    due_s: f64,
    taken_s: f64,
    pos: DVec3,
    vel: DVec3,
    pending: bool,
}

/// The sensor models of one vehicle.
#[derive(Debug, Clone)]
pub struct SensorModel {
    pub p: SensorParams,
    rng: Gaussian,
    gyro_bias: DVec3,
    accel_bias: DVec3,
    mag_bias: DVec3,
    gps_bias: DVec3,
    baro_bias: f64,
    airspeed_bias: f64,
    fixes: [Fix; 8],
    next_fix_s: f64,
    mag_ned: DVec3,
}

impl SensorModel {
    pub fn new(p: SensorParams, seed: u64) -> Self {
        let inc = p.mag_inclination_deg.to_radians();
        Self {
            p,
            rng: Gaussian::new(seed),
            gyro_bias: DVec3::ZERO,
            accel_bias: DVec3::ZERO,
            mag_bias: DVec3::ZERO,
            gps_bias: DVec3::ZERO,
            baro_bias: 0.0,
            airspeed_bias: 0.0,
            fixes: [Fix::default(); 8],
            next_fix_s: 0.0,
            mag_ned: DVec3::new(inc.cos(), 0.0, inc.sin()),
        }
    }

    fn n3(&mut self, s: f64) -> DVec3 {
        DVec3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * s
    }

    /// Samples at time `t_s` for state `x`, specific force `f_spec` [m/s^2, body] and airspeed
    /// `va`; `dt` is the time since the previous sample (for the bias walks).
    pub fn sample(&mut self, t_s: f64, dt: f64, x: &State, f_spec: DVec3, va: f64) -> Reading {
        let r_bi = x.r_ib().transpose();
        let v_ned = x.velocity_ned();
        let ideal = self.p.ideal;
        let k = if ideal { 0.0 } else { 1.0 };
        if !ideal {
            let dg = self.n3(self.p.gyro_bias_walk * dt.sqrt());
            let da = self.n3(self.p.accel_bias_walk * dt.sqrt());
            self.gyro_bias += dg;
            self.accel_bias += da;
            let sq = dt.sqrt();
            let dm = self.n3(self.p.mag_bias_walk * sq);
            let dp = self.n3(self.p.gps_bias_walk * sq);
            self.mag_bias += dm;
            self.gps_bias += dp;
            self.baro_bias += self.rng.normal() * self.p.baro_bias_walk * sq;
            self.airspeed_bias += self.rng.normal() * self.p.airspeed_bias_walk * sq;
        }
        let gyro = x.w + self.gyro_bias + self.n3(k * self.p.gyro_noise);
        let accel = f_spec + self.accel_bias + self.n3(k * self.p.accel_noise);
        // GPS: fixes taken at its rate, delivered after the latency.
        let latency = if ideal { 0.0 } else { self.p.gps_latency_s };
        if t_s + 1e-12 >= self.next_fix_s {
            self.next_fix_s += 1.0 / self.p.gps_rate_hz.max(0.1);
            let pos = x.p + self.gps_bias + self.n3(k * self.p.gps_pos_noise);
            let vel = v_ned + self.n3(k * self.p.gps_vel_noise);
            if let Some(slot) = self.fixes.iter_mut().find(|f| !f.pending) {
                *slot = Fix {
                    due_s: t_s + latency,
                    taken_s: t_s,
                    pos,
                    vel,
                    pending: true,
                };
            }
        }
        let mut out = Reading {
            gyro,
            accel,
            baro_alt: -x.p.z + self.baro_bias + k * self.rng.normal() * self.p.baro_noise,
            mag: (r_bi * self.mag_ned + self.mag_bias + self.n3(k * self.p.mag_noise))
                .normalize_or_zero(),
            airspeed: (va + self.airspeed_bias + k * self.rng.normal() * self.p.airspeed_noise)
                .max(0.0),
            ..Default::default()
        };
        // Deliver the newest fix that is due.
        let mut best: Option<usize> = None;
        for (i, f) in self.fixes.iter().enumerate() {
            if f.pending
                && f.due_s <= t_s + 1e-12
                && best.is_none_or(|b| self.fixes[b].taken_s < f.taken_s)
            {
                best = Some(i);
            }
        }
        if let Some(b) = best {
            let f = self.fixes[b];
            for g in self.fixes.iter_mut() {
                if g.pending && g.taken_s <= f.taken_s {
                    g.pending = false;
                }
            }
            out.gps_position = f.pos;
            out.gps_velocity = f.vel;
            out.gps_time_s = f.taken_s;
            out.gps_new = true;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ideal_sensors_read_the_truth_and_gps_comes_at_its_rate() {
        let mut s = SensorModel::new(
            SensorParams {
                ideal: true,
                ..Default::default()
            },
            1,
        );
        let x = State {
            p: DVec3::new(1.0, 2.0, -30.0),
            w: DVec3::new(0.1, 0.2, 0.3),
            ..Default::default()
        };
        let mut fixes = 0;
        for k in 0..1000 {
            let r = s.sample(k as f64 * 1e-3, 1e-3, &x, DVec3::new(0.0, 0.0, -9.81), 0.0);
            assert_eq!(r.gyro, x.w);
            assert_eq!(r.baro_alt, 30.0);
            if r.gps_new {
                fixes += 1;
                assert_eq!(r.gps_position, x.p);
            }
        }
        assert_eq!(fixes, 10, "10 Hz over 1 s");
    }

    #[test]
    fn noise_and_bias_walks_have_their_sizes() {
        // Gyro at rest for 100 s: the white noise per sample is gyro_noise; the bias walks by
        // about gyro_bias_walk sqrt(100 s) (a random walk's standard deviation).
        let p = SensorParams::default();
        let mut s = SensorModel::new(p, 5);
        let x = State::default();
        let n = 100_000;
        let mut sq = 0.0;
        for k in 0..n {
            let r = s.sample(k as f64 * 1e-3, 1e-3, &x, DVec3::ZERO, 0.0);
            sq += (r.gyro - s.gyro_bias).length_squared();
        }
        let white = (sq / (3.0 * n as f64)).sqrt();
        assert!((white / p.gyro_noise - 1.0).abs() < 0.05, "white {white}");
        let walk = s.gyro_bias.length() / 3f64.sqrt();
        assert!(
            walk > 0.1 * p.gyro_bias_walk * 10.0 && walk < 4.0 * p.gyro_bias_walk * 10.0,
            "walk {walk}"
        );
    }

    #[test]
    fn noisy_gps_arrives_late_by_its_latency() {
        let mut s = SensorModel::new(SensorParams::default(), 3);
        let x = State::default();
        let mut first = None;
        for k in 0..1000 {
            let t = k as f64 * 1e-3;
            let r = s.sample(t, 1e-3, &x, DVec3::ZERO, 0.0);
            if r.gps_new && first.is_none() {
                first = Some((t, r.gps_time_s));
            }
        }
        let (arrived, taken) = first.unwrap();
        assert!((arrived - taken - 0.1).abs() < 1.5e-3, "{arrived} {taken}");
    }
}
