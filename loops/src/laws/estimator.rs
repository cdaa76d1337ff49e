//! The navigation system of Figure 1.1: attitude from gyro integration corrected by the
//! accelerometer and magnetometer (a complementary filter: the quaternion kinematics (1.10)
//! driven by the gyro plus a proportional-integral correction toward the measured gravity
//! and field directions), and position / velocity by a steady-state Kalman filter per axis
//! (1.86-1.89) designed with the toolkit, the accelerometer as its input and delayed GPS
//! fixes as its measurements.

use glam::{DQuat, DVec3};
use nalgebra::{DMatrix, Matrix2};

use crate::design::lqr::dlqe;
use crate::design::Result;

/// Complementary attitude filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeFilter {
    pub q: DQuat,
    /// Gyro bias estimate [rad/s].
    pub bias: DVec3,
    pub kp: f64,
    pub ki: f64,
    /// Magnetic field direction in NED.
    pub mag_ned: DVec3,
}

impl AttitudeFilter {
    pub fn new(kp: f64, ki: f64, mag_inclination: f64) -> Self {
        Self {
            q: DQuat::IDENTITY,
            bias: DVec3::ZERO,
            kp,
            ki,
            mag_ned: DVec3::new(mag_inclination.cos(), 0.0, mag_inclination.sin()),
        }
    }

    /// Sets the attitude from one accelerometer and magnetometer reading, taken at rest or
    /// in unaccelerated flight, where the specific force is R^T (0, 0, -g):
    /// theta = atan2(a_x, sqrt(a_y^2 + a_z^2)), phi = atan2(-a_y, -a_z); the heading from the
    /// field with the tilt removed, R_z(psi)^T m_NED = R_y(theta) R_x(phi) m_B.
    pub fn align(&mut self, accel: DVec3, mag: DVec3) {
        let theta = accel.x.atan2(accel.y.hypot(accel.z));
        let phi = (-accel.y).atan2(-accel.z);
        let m_h = DQuat::from_rotation_y(theta) * (DQuat::from_rotation_x(phi) * mag);
        let psi = (-m_h.y).atan2(m_h.x) + self.mag_ned.y.atan2(self.mag_ned.x);
        self.q = DQuat::from_euler(glam::EulerRot::ZYX, psi, theta, phi);
    }

    /// One step of `dt` with gyro [rad/s], accelerometer (specific force) [m/s^2] and
    /// magnetometer (any scale) in body axes.
    #[inline]
    pub fn step(&mut self, gyro: DVec3, accel: DVec3, mag: DVec3, dt: f64) -> DQuat {
        let r_bi = self.q.conjugate();
        let mut e = DVec3::ZERO;
        // At rest the accelerometer reads -g e3 of NED in body axes: its direction is
        // predicted as R^T (0, 0, -1); the error rotates the estimate toward the measurement.
        if accel.length() > 1e-6 {
            e += accel.normalize().cross(r_bi * DVec3::NEG_Z);
        }
        if mag.length() > 1e-9 {
            e += mag.normalize().cross(r_bi * self.mag_ned);
        }
        self.bias -= self.ki * e * dt;
        let w = gyro - self.bias + self.kp * e;
        // q' = 1/2 q * (0, w) (1.10), integrated exactly over dt for constant w.
        let dq = DQuat::from_scaled_axis(w * dt);
        self.q = (self.q * dq).normalize();
        self.q
    }
}

/// Position and velocity along one axis: predicted with the acceleration, corrected with
/// (delayed) position and velocity fixes through a steady-state gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFilter {
    pub p: f64,
    pub v: f64,
    /// Gain on the (position, velocity) innovation: L (2 x 2).
    pub l: Matrix2<f64>,
}

/// Most past states kept for delayed fixes (at the filter rate).
pub const HISTORY: usize = 512;

/// Position / velocity filter in NED with a history for delayed measurements.
#[derive(Debug, Clone)]
pub struct NavFilter {
    pub axes: [AxisFilter; 3],
    history: [[f64; 6]; HISTORY],
    head: usize,
    filled: usize,
}

impl NavFilter {
    /// Steady-state gains by the toolkit's `dlqe` for fixes every `t_fix` [s] with
    /// acceleration noise `sigma_a` [m/s^2] and fix noise `sigma_p` [m], `sigma_v` [m/s].
    pub fn design(t_fix: f64, sigma_a: f64, sigma_p: f64, sigma_v: f64) -> Result<Matrix2<f64>> {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, t_fix, 0.0, 1.0]);
        let g = DMatrix::from_row_slice(2, 1, &[t_fix * t_fix / 2.0, t_fix]);
        let c = DMatrix::<f64>::identity(2, 2);
        let qn = DMatrix::from_element(1, 1, sigma_a * sigma_a);
        let rn = DMatrix::from_row_slice(2, 2, &[sigma_p * sigma_p, 0.0, 0.0, sigma_v * sigma_v]);
        let e = dlqe(&a, &g, &c, &qn, &rn)?;
        // dlqe is in predictor form (L = A P C' S^-1); the update gain is A^-1 L.
        let ai = a
            .clone()
            .try_inverse()
            .expect("A = [[1, T], [0, 1]] is invertible");
        let m = ai * e.l;
        Ok(Matrix2::new(m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]))
    }

    pub fn new(l: Matrix2<f64>, p0: DVec3) -> Self {
        let ax = |p: f64| AxisFilter { p, v: 0.0, l };
        Self {
            axes: [ax(p0.x), ax(p0.y), ax(p0.z)],
            history: [[0.0; 6]; HISTORY],
            head: 0,
            filled: 0,
        }
    }

    /// Predicts over `dt` with the NED acceleration `a` [m/s^2].
    #[inline]
    pub fn predict(&mut self, a: DVec3, dt: f64) {
        for (ax, ai) in self.axes.iter_mut().zip(a.to_array()) {
            ax.p += ax.v * dt + 0.5 * ai * dt * dt;
            ax.v += ai * dt;
        }
        self.history[self.head] = self.snapshot();
        self.head = (self.head + 1) % HISTORY;
        self.filled = (self.filled + 1).min(HISTORY);
    }

    /// Corrects with a fix taken `steps_ago` predictions ago: the innovation against the
    /// estimate of that time is applied to the current state.
    #[inline]
    pub fn correct(&mut self, p: DVec3, v: DVec3, steps_ago: usize) {
        let then = if steps_ago < self.filled && steps_ago > 0 {
            self.history[(self.head + HISTORY - steps_ago) % HISTORY]
        } else {
            self.snapshot()
        };
        for i in 0..3 {
            let ax = &mut self.axes[i];
            let innov = nalgebra::Vector2::new(p[i] - then[i], v[i] - then[3 + i]);
            let d = ax.l * innov;
            ax.p += d[0];
            ax.v += d[1];
        }
    }

    fn snapshot(&self) -> [f64; 6] {
        let a = &self.axes;
        [a[0].p, a[1].p, a[2].p, a[0].v, a[1].v, a[2].v]
    }

    pub fn position(&self) -> DVec3 {
        DVec3::new(self.axes[0].p, self.axes[1].p, self.axes[2].p)
    }
    pub fn velocity(&self) -> DVec3 {
        DVec3::new(self.axes[0].v, self.axes[1].v, self.axes[2].v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn align_recovers_the_attitude_from_gravity_and_the_field() {
        let mut f = AttitudeFilter::new(2.0, 0.5, 60f64.to_radians());
        for (yaw, pitch, roll) in [(0.0, 0.0, 0.0), (0.8, 0.2, -0.3), (-2.5, -0.4, 0.6)] {
            let truth = DQuat::from_euler(glam::EulerRot::ZYX, yaw, pitch, roll);
            let r_bi = truth.conjugate();
            f.align(r_bi * DVec3::new(0.0, 0.0, -9.81), r_bi * f.mag_ned * 3.0);
            // Same rotation (q or -q): |<q, truth>| = 1.
            assert!(
                f.q.dot(truth).abs() > 1.0 - 1e-12,
                "{yaw} {pitch} {roll}: {:?}",
                f.q
            );
        }
    }

    #[test]
    fn the_attitude_filter_converges_from_a_wrong_start() {
        let truth = DQuat::from_euler(glam::EulerRot::ZYX, 0.8, 0.2, -0.3);
        // kp = 2, ki = 1: the error dynamics s^2 + kp s + ki have a double root at -1 (1 s).
        let mut f = AttitudeFilter::new(2.0, 1.0, 60f64.to_radians());
        let g_body = truth.conjugate() * DVec3::new(0.0, 0.0, -9.81);
        let m_body = truth.conjugate() * f.mag_ned;
        let bias = DVec3::new(0.01, -0.02, 0.005);
        let mut errs = vec![];
        for k in 0..60_000 {
            f.step(bias, g_body, m_body, 1e-3);
            if k % 10_000 == 9_999 {
                errs.push((f.q.conjugate() * truth).to_axis_angle().1.abs());
            }
        }
        // Converging throughout (yaw, seen only through the field's horizontal part, is the
        // slowest), and settled within a milliradian after 60 s.
        assert!(errs.windows(2).all(|w| w[1] < w[0]), "{errs:?}");
        let err = (f.q.conjugate() * truth).to_axis_angle().1;
        assert!(err.abs() < 1e-3, "attitude error {err} rad");
        assert!((f.bias - bias).length() < 1e-3, "bias {:?}", f.bias);
    }

    #[test]
    fn the_kalman_gains_are_stable_and_fixes_pull_the_estimate() {
        let l = NavFilter::design(0.1, 0.5, 0.3, 0.05).unwrap();
        // The update (I - L C) with the predictor A must be stable (|eig| < 1).
        let a = Matrix2::new(1.0, 0.1, 0.0, 1.0);
        let m = a * (Matrix2::identity() - l);
        let ev = m.complex_eigenvalues();
        assert!(ev.iter().all(|z| z.norm() < 1.0), "{ev:?}");
        let mut f = NavFilter::new(l, DVec3::ZERO);
        for k in 0..20_000 {
            f.predict(DVec3::ZERO, 1e-3);
            if k % 100 == 0 {
                f.correct(DVec3::new(5.0, 0.0, 0.0), DVec3::ZERO, 0);
            }
        }
        // 200 fixes in 20 s: the velocity fixes (trusted six times more than the position
        // ones) hold the estimate back, so it approaches the fix slowly but surely.
        assert!((f.position().x - 5.0).abs() < 0.25, "{}", f.position().x);
    }
}
