//! The LQR-servo (1.81-1.82) and the continuous-time observer / Kalman filter (1.83, 1.86)
//! that turns it into an LQG compensator (1.90-1.94), as plain fixed-size structs.
//!
//! Both act on deviations from a trim point: the regulator's state `dx` is x - x_trim, its
//! command u_trim + du. The reference enters through the integrators only, x_I' = r - y
//! (1.81), unless the explicit reference feed-forward is switched on (see [`LqrServo`]).

use nalgebra::{SMatrix, SVector};

/// u = u_trim - K dx - K_I x_I (1.82), x_I' = r - C_y x (1.81), with conditional integration
/// (the integrators hold while a command saturates).
///
/// With `feedforward` the state error is taken from the reference deviation instead of the
/// trim, u = u_trim - K (dx - dx_ref) - K_I x_I: the step reaches the proportional path at
/// once (a reference feed-forward K dx_ref) and the integrators only remove what remains.
/// Off by default: then a reference step acts through x_I alone, as (1.82) is written.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LqrServo<const N: usize, const M: usize, const P: usize> {
    pub k: SMatrix<f64, M, N>,
    pub k_i: SMatrix<f64, M, P>,
    pub x_i: SVector<f64, P>,
    pub u_trim: SVector<f64, M>,
    pub u_min: SVector<f64, M>,
    pub u_max: SVector<f64, M>,
    pub feedforward: bool,
}

impl<const N: usize, const M: usize, const P: usize> LqrServo<N, M, P> {
    /// The command for state deviation `dx`, reference deviation `dx_ref` (used only with
    /// `feedforward`) and tracking error `e = r - y` of the servoed outputs, over `dt` [s];
    /// returns (u, saturated).
    #[inline]
    pub fn step(
        &mut self,
        dx: SVector<f64, N>,
        dx_ref: SVector<f64, N>,
        e: SVector<f64, P>,
        dt: f64,
    ) -> (SVector<f64, M>, bool) {
        let x = if self.feedforward { dx - dx_ref } else { dx };
        let u = self.u_trim - self.k * x - self.k_i * self.x_i; // (1.82)
        let c = u.zip_zip_map(&self.u_min, &self.u_max, |v, lo, hi| v.clamp(lo, hi));
        let saturated = c != u;
        if !saturated {
            self.x_i += e * dt; // (1.81)
        }
        (c, saturated)
    }
}

/// xh' = A xh + B du + L (y - C xh) (1.83; with L = Le of (1.89) a Kalman filter), stepped by
/// forward Euler at the loop's rate, on deviations from trim.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observer<const N: usize, const M: usize, const P: usize> {
    pub a: SMatrix<f64, N, N>,
    pub b: SMatrix<f64, N, M>,
    pub c: SMatrix<f64, P, N>,
    pub l: SMatrix<f64, N, P>,
    pub xh: SVector<f64, N>,
}

impl<const N: usize, const M: usize, const P: usize> Observer<N, M, P> {
    /// Propagates over `dt` [s] with the applied input deviation `du` and measurement `y`;
    /// returns the new estimate.
    #[inline]
    pub fn step(&mut self, du: SVector<f64, M>, y: SVector<f64, P>, dt: f64) -> SVector<f64, N> {
        let dx = self.a * self.xh + self.b * du + self.l * (y - self.c * self.xh); // (1.83)
        self.xh += dx * dt;
        self.xh
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::lqr::{lqe, lqr_servo};
    use nalgebra::{DMatrix, Matrix1, Matrix2, Vector1, Vector2};

    /// A double integrator x = (position, velocity), u = acceleration, y = position.
    fn plant() -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        (
            DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]),
            DMatrix::from_row_slice(2, 1, &[0.0, 1.0]),
            DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
        )
    }

    fn servo(feedforward: bool) -> LqrServo<2, 1, 1> {
        let (a, b, c) = plant();
        let q = DMatrix::<f64>::identity(3, 3);
        let r = DMatrix::<f64>::identity(1, 1);
        let (k, ki, _) = lqr_servo(&a, &b, &c, &q, &r).unwrap();
        LqrServo {
            k: SMatrix::from_fn(|i, j| k[(i, j)]),
            k_i: Matrix1::new(ki[(0, 0)]),
            x_i: Vector1::zeros(),
            u_trim: Vector1::new(0.0),
            u_min: Vector1::new(-1e9),
            u_max: Vector1::new(1e9),
            feedforward,
        }
    }

    /// Unit position step from rest, RK-free Euler at 1 ms for 30 s: (final position, time
    /// to first reach 90 %).
    fn step_response(s: &mut LqrServo<2, 1, 1>) -> (f64, f64) {
        let (mut x, dt) = (Vector2::new(0.0, 0.0), 1e-3);
        let mut t90 = f64::NAN;
        for k in 0..30_000 {
            let (u, _) = s.step(x, Vector2::new(1.0, 0.0), Vector1::new(1.0 - x[0]), dt);
            x += Vector2::new(x[1], u[0]) * dt;
            if t90.is_nan() && x[0] >= 0.9 {
                t90 = k as f64 * dt;
            }
        }
        (x[0], t90)
    }

    #[test]
    fn the_servo_reaches_a_step_through_its_integrator_and_faster_with_the_feed_forward() {
        let (p_int, t_int) = step_response(&mut servo(false));
        let (p_ff, t_ff) = step_response(&mut servo(true));
        // Zero steady-state error both ways (1.81): the closed loop is stable, so after 30 s
        // (many time constants of poles near -1) the error is far below 1e-3.
        assert!(
            (p_int - 1.0).abs() < 1e-3 && (p_ff - 1.0).abs() < 1e-3,
            "{p_int} {p_ff}"
        );
        // Through x_I alone the reference passes an extra integration: slower.
        assert!(
            t_ff < t_int,
            "feed-forward {t_ff} s, integrator only {t_int} s"
        );
    }

    #[test]
    fn the_servo_holds_its_integrators_while_saturated() {
        let mut s = servo(false);
        s.u_max = Vector1::new(0.0);
        let (u, sat) = s.step(
            Vector2::new(-1.0, 0.0),
            Vector2::zeros(),
            Vector1::new(1.0),
            0.1,
        );
        assert!(sat && u[0] == 0.0 && s.x_i[0] == 0.0);
    }

    #[test]
    fn the_kalman_observer_converges_to_the_state_from_the_output_alone() {
        let (a, b, c) = plant();
        let e = lqe(
            &a,
            &DMatrix::identity(2, 2),
            &c,
            &DMatrix::identity(2, 2),
            &DMatrix::identity(1, 1),
        )
        .unwrap();
        let mut o: Observer<2, 1, 1> = Observer {
            a: Matrix2::from_fn(|i, j| a[(i, j)]),
            b: SMatrix::from_fn(|i, j| b[(i, j)]),
            c: SMatrix::from_fn(|i, j| c[(i, j)]),
            l: SMatrix::from_fn(|i, j| e.l[(i, j)]),
            xh: Vector2::zeros(),
        };
        // The true system moves at constant velocity 0.5 from position 2; the estimate starts
        // at zero and sees only the position. The error decays as exp(max Re(eig(A - L C)) t).
        let (mut x, dt) = (Vector2::new(2.0, 0.5), 1e-3);
        for _ in 0..20_000 {
            o.step(Vector1::zeros(), Vector1::new(x[0]), dt);
            x[0] += x[1] * dt;
        }
        let decay = e
            .poles
            .iter()
            .map(|p| p.re)
            .fold(f64::NEG_INFINITY, f64::max);
        let bound = 3.0 * (decay * 20.0).exp() + 1e-6;
        assert!(
            (o.xh - x).norm() < bound,
            "error {} > {bound}",
            (o.xh - x).norm()
        );
    }
}
