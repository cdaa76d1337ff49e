//! Airspeed to throttle: a PI about the trim throttle (the chapter's airspeed loop, 1.3.3: the
//! forward speed is left to the throttle), with the integrator held while the throttle is
//! clipped to 0..1 (conditional integration, so a long saturation does not wind it up) and
//! bounded to +-20 m s either way.

/// Bound of the integral of the airspeed error [m s].
pub const INTEGRAL_LIMIT: f64 = 20.0;

/// The airspeed PI: throttle = trim + kp e + ki int(e), clipped to 0..1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrottlePi {
    /// Trim throttle (0..1), the output at zero error and zero integral.
    pub trim: f64,
    /// Proportional gain [1/(m/s)].
    pub kp: f64,
    /// Integral gain [1/m].
    pub ki: f64,
    integral: f64,
}

impl ThrottlePi {
    pub fn new(trim: f64, kp: f64, ki: f64) -> Self {
        Self {
            trim,
            kp,
            ki,
            integral: 0.0,
        }
    }

    /// Throttle in 0..1 for the airspeed error `e_v` = V_d - V [m/s] over `dt` [s].
    #[inline]
    pub fn step(&mut self, e_v: f64, dt: f64) -> f64 {
        let u = self.trim + self.kp * e_v + self.ki * self.integral;
        let thr = u.clamp(0.0, 1.0);
        if thr == u {
            self.integral = (self.integral + e_v * dt).clamp(-INTEGRAL_LIMIT, INTEGRAL_LIMIT);
        }
        thr
    }

    /// The integral of the airspeed error [m s].
    pub fn integral(&self) -> f64 {
        self.integral
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_zero_error_it_holds_the_trim() {
        let mut t = ThrottlePi::new(0.4, 0.05, 0.02);
        for _ in 0..100 {
            assert_eq!(t.step(0.0, 0.01), 0.4);
        }
        assert_eq!(t.integral(), 0.0);
    }

    #[test]
    fn a_constant_error_is_integrated_exactly() {
        // Unsaturated: u_k = trim + kp e + ki (k dt e), the integral growing by e dt a step.
        let (trim, kp, ki, e, dt) = (0.3, 0.05, 0.02, 1.0, 0.01);
        let mut t = ThrottlePi::new(trim, kp, ki);
        for k in 0..50 {
            let u = t.step(e, dt);
            let expected = trim + kp * e + ki * (k as f64 * e * dt);
            assert!((u - expected).abs() < 1e-12, "step {k}: {u} vs {expected}");
        }
        assert!((t.integral() - 50.0 * e * dt).abs() < 1e-12);
    }

    #[test]
    fn the_integrator_holds_while_the_throttle_is_clipped() {
        // A large error saturates at full throttle at once: the integral stays 0, so the
        // throttle comes off full as soon as the error shrinks (no wind-up).
        let mut t = ThrottlePi::new(0.5, 0.5, 0.1);
        for _ in 0..1000 {
            assert_eq!(t.step(10.0, 0.01), 1.0);
        }
        assert_eq!(t.integral(), 0.0);
        assert!(t.step(0.5, 0.01) < 1.0);
        // And negative errors clip at 0 the same way.
        let mut t = ThrottlePi::new(0.1, 0.5, 0.1);
        for _ in 0..1000 {
            assert_eq!(t.step(-10.0, 0.01), 0.0);
        }
        assert_eq!(t.integral(), 0.0);
    }

    #[test]
    fn the_integral_is_bounded() {
        // ki = 0 never saturates the output, so only the bound stops the integral.
        let mut t = ThrottlePi::new(0.5, 0.0, 0.0);
        for _ in 0..10_000 {
            t.step(5.0, 0.01);
        }
        assert_eq!(t.integral(), INTEGRAL_LIMIT);
    }
}
