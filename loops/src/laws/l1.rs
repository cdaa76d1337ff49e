//! L1 pure-pursuit path following (chapter 1.4, (1.108)-(1.110)): the reference point is on
//! the path at distance L1 ahead; a_cmd = k V^2 / L1 sin(eta), eta the angle from the velocity
//! to the L1 line (the chapter's k = 2); bank phi_d = atan(a_cmd / g), saturated.
//!
//! Linearised about a straight path (1.109), with d the cross-track error, sin(eta) ~
//! d / L1 + d' / V and d'' = -a_cmd: d'' + k (V / L1) d' + k (V / L1)^2 d = 0, a second-order
//! loop with wn = sqrt(k) V / L1 and zeta = sqrt(k) / 2. The chapter's k = 2 gives zeta =
//! 1 / sqrt(2) whatever L1; L1 then sets the speed of the response, L1 = sqrt(2) V / wn. For
//! another damping the gain changes with it, k = 4 zeta^2, and L1 = zeta V T / pi for a period
//! T = 2 pi / wn (the form PX4's L1 controller takes, `L1_PERIOD` / `L1_DAMPING`):
//! [`L1::design`].

use glam::DVec2;

/// L1 guidance with its bank limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct L1 {
    /// L1 distance [m].
    pub l1: f64,
    /// Gain k of a_cmd = k V^2 / L1 sin(eta): 2 in (1.108), 4 zeta^2 in general.
    pub k: f64,
    /// Bank limit [rad] (typically 15 deg).
    pub bank_max: f64,
    pub g: f64,
}

/// The guidance output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct L1Output {
    /// Lateral acceleration command [m/s^2], positive to the right.
    pub a_cmd: f64,
    /// Bank command [rad].
    pub phi_d: f64,
    pub eta: f64,
    pub saturated: bool,
}

/// Natural frequency [rad/s] and damping ratio of the linearised L1 loop (1.109) at ground
/// speed `v` [m/s] with distance `l1` [m] and gain `k`.
pub fn linearised(v: f64, l1: f64, k: f64) -> (f64, f64) {
    (k.sqrt() * v / l1, k.sqrt() / 2.0)
}

impl L1 {
    /// The L1 distance and gain for a cross-track response of period `period_s` [s]
    /// (wn = 2 pi / T) and damping ratio `zeta` at ground speed `v` [m/s], from (1.109):
    /// k = 4 zeta^2, L1 = zeta V T / pi. With zeta = 1 / sqrt(2), k = 2: the chapter's law.
    pub fn design(v: f64, period_s: f64, zeta: f64, bank_max: f64) -> Result<L1, String> {
        if !(v > 0.0 && v.is_finite()) {
            return Err(format!("speed {v} m/s: must be positive"));
        }
        if !(period_s > 0.0 && period_s.is_finite()) {
            return Err(format!("period {period_s} s: must be positive"));
        }
        if !(zeta > 0.0 && zeta < 2.0) {
            return Err(format!(
                "damping {zeta}: use 0 < zeta < 2 (0.707 is the chapter's law)"
            ));
        }
        Ok(L1 {
            l1: zeta * v * period_s / std::f64::consts::PI,
            k: 4.0 * zeta * zeta,
            bank_max,
            g: 9.81,
        })
    }

    /// The smallest circle radius [m] the bank limit lets the vehicle hold at speed `v`
    /// [m/s]: v^2 / (g tan(bank_max)), from tan(phi) = a / g (1.110) with a = v^2 / R.
    pub fn min_radius(&self, v: f64) -> f64 {
        v * v / (self.g * self.bank_max.tan())
    }
    /// Guidance toward reference point `r` from position `p` with ground velocity `v` (NE
    /// plane).
    #[inline]
    pub fn to_point(&self, p: DVec2, v: DVec2, r: DVec2) -> L1Output {
        let los = r - p;
        let speed = v.length();
        // Signed angle from v to the line of sight, positive when the point is to the right
        // (NE axes: right of north is east).
        let cross = v.x * los.y - v.y * los.x;
        let eta = cross.atan2(v.dot(los));
        let a_cmd = self.k * speed * speed / self.l1 * eta.sin(); // (1.108)
        let phi = (a_cmd / self.g).atan(); // (1.110)
        let phi_d = phi.clamp(-self.bank_max, self.bank_max);
        L1Output {
            a_cmd,
            phi_d,
            eta,
            saturated: phi_d != phi,
        }
    }

    /// The reference point on a circle (centre c, radius R, clockwise when `cw`): the
    /// intersection of the circle with the L1 circle around p, ahead in the direction of travel.
    pub fn circle_point(&self, p: DVec2, c: DVec2, radius: f64, cw: bool) -> DVec2 {
        let d = (p - c).length().max(1e-9);
        let u = (p - c) / d;
        // Law of cosines: the point at angle +-beta from u on the circle at distance L1 from p.
        let cosb =
            ((d * d + radius * radius - self.l1 * self.l1) / (2.0 * d * radius)).clamp(-1.0, 1.0);
        let b = cosb.acos();
        let rot = |v: DVec2, a: f64| {
            DVec2::new(v.x * a.cos() - v.y * a.sin(), v.x * a.sin() + v.y * a.cos())
        };
        // Clockwise seen from above in NE axes is increasing bearing: rotate u by +b.
        c + rot(u, if cw { b } else { -b }) * radius
    }
}

/// The arc joining two straight legs at a waypoint (a fillet of radius R tangent to both).
///
/// With q1 the unit direction into the waypoint w and q2 the one out of it, the half
/// turn angle is r = acos(-q1 . q2); the centre lies on the bisector at R / sin(r / 2) from w,
/// the arc starts at z1 = w - R / tan(r / 2) q1 (leaving the first leg) and ends at
/// z2 = w + R / tan(r / 2) q2 (joining the second). Clockwise seen from above when the turn is
/// to the right (q1 x q2 > 0 in NE axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fillet {
    pub center: DVec2,
    pub radius: f64,
    pub cw: bool,
    pub start: DVec2,
    pub end: DVec2,
    /// Direction of the leg the arc joins: the arc is left when (p - end) . q2 >= 0.
    pub q2: DVec2,
}

impl Fillet {
    /// The fillet at `w` between legs `a -> w` and `w -> b`, or None when the legs are
    /// (nearly) collinear or too short to hold an arc of this radius.
    pub fn new(a: DVec2, w: DVec2, b: DVec2, radius: f64) -> Option<Fillet> {
        let q1 = (w - a).normalize_or_zero();
        let q2 = (b - w).normalize_or_zero();
        let r = (-q1.dot(q2)).clamp(-1.0, 1.0).acos();
        if radius <= 0.0 || q1 == DVec2::ZERO || q2 == DVec2::ZERO || r > 179f64.to_radians() {
            return None;
        }
        let back = radius / (r / 2.0).tan();
        if back > (w - a).length() || back > (b - w).length() {
            return None;
        }
        let bis = (q1 - q2).normalize();
        Some(Fillet {
            center: w - bis * (radius / (r / 2.0).sin()),
            radius,
            cw: q1.perp_dot(q2) > 0.0,
            start: w - q1 * back,
            end: w + q2 * back,
            q2,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fillet_is_tangent_to_both_legs() {
        let (a, w) = (DVec2::new(0.0, 0.0), DVec2::new(600.0, 0.0));
        for b in [
            DVec2::new(600.0, 600.0),
            DVec2::new(600.0, -600.0),
            DVec2::new(1000.0, 300.0),
            DVec2::new(300.0, 600.0),
        ] {
            let f = Fillet::new(a, w, b, 150.0).unwrap();
            let (q1, q2) = ((w - a).normalize(), (b - w).normalize());
            // Start and end on the circle, the radius there perpendicular to the leg.
            assert!(((f.start - f.center).length() - 150.0).abs() < 1e-9);
            assert!(((f.end - f.center).length() - 150.0).abs() < 1e-9);
            assert!((f.start - f.center).dot(q1).abs() < 1e-9);
            assert!((f.end - f.center).dot(q2).abs() < 1e-9);
            // Start on the first leg, end on the second.
            assert!((f.start - a).perp_dot(q1).abs() < 1e-9);
            assert!((f.end - w).perp_dot(q2).abs() < 1e-9);
            // A right turn (east to south-east...) is clockwise from above.
            assert_eq!(f.cw, q1.perp_dot(q2) > 0.0);
        }
        assert!(Fillet::new(a, w, DVec2::new(1200.0, 0.0), 150.0).is_none());
        assert!(
            Fillet::new(a, w, DVec2::new(610.0, 10.0), 150.0).is_none(),
            "legs too short"
        );
    }

    #[test]
    fn on_a_circle_sin_eta_is_l1_over_2r_and_a_cmd_is_v2_over_r() {
        let g = L1 {
            l1: 60.0,
            k: 2.0,
            bank_max: 1.5,
            g: 9.81,
        };
        let (radius, v) = (200.0, 20.0);
        // On the circle at the north point, flying east (clockwise seen from above).
        let c = DVec2::ZERO;
        let p = DVec2::new(radius, 0.0);
        let vel = DVec2::new(0.0, v);
        let r = g.circle_point(p, c, radius, true);
        assert!(((r - p).length() - g.l1).abs() < 1e-9);
        let o = g.to_point(p, vel, r);
        assert!(
            (o.eta.sin() - g.l1 / (2.0 * radius)).abs() < 1e-12,
            "{}",
            o.eta.sin()
        );
        assert!((o.a_cmd - v * v / radius).abs() < 1e-9, "{}", o.a_cmd);
        assert!((o.phi_d - (v * v / radius / 9.81).atan()).abs() < 1e-12);
    }

    #[test]
    fn bank_saturates_at_the_limit() {
        let g = L1 {
            l1: 30.0,
            k: 2.0,
            bank_max: 15f64.to_radians(),
            g: 9.81,
        };
        // A point 90 deg to the right at full speed: far beyond 15 deg of bank.
        let o = g.to_point(DVec2::ZERO, DVec2::new(25.0, 0.0), DVec2::new(0.0, 30.0));
        assert!(o.saturated && (o.phi_d - 15f64.to_radians()).abs() < 1e-15);
        let o = g.to_point(DVec2::ZERO, DVec2::new(25.0, 0.0), DVec2::new(0.0, -30.0));
        assert!(o.saturated && (o.phi_d + 15f64.to_radians()).abs() < 1e-15);
    }

    /// The nonlinear law flown by a point mass at constant speed along the north axis from a
    /// small cross-track offset, against the second-order response (1.109) predicts.
    #[test]
    fn the_linearised_loop_1_109_predicts_the_nonlinear_law_for_small_errors() {
        let v = 25.0;
        for (period, zeta) in [
            (20.0, std::f64::consts::FRAC_1_SQRT_2),
            (15.0, 0.5),
            (25.0, 1.0),
        ] {
            let g = L1::design(v, period, zeta, 1.5).unwrap();
            let (wn, z) = linearised(v, g.l1, g.k);
            assert!((wn - 2.0 * std::f64::consts::PI / period).abs() < 1e-12);
            assert!((z - zeta).abs() < 1e-12);
            // East offset d0 = 1 m (d0 / L1 ~ 1e-2: the neglected terms are of order
            // (d / L1)^2 ~ 1e-4 relative), heading north; RK4 at 1 ms.
            let d0 = 1.0;
            let f = |s: [f64; 3]| -> [f64; 3] {
                let p = DVec2::new(s[0], s[1]);
                let vel = DVec2::new(s[2].cos(), s[2].sin()) * v;
                let r = DVec2::new(s[0] + (g.l1 * g.l1 - s[1] * s[1]).sqrt(), 0.0);
                let o = g.to_point(p, vel, r);
                [vel.x, vel.y, o.a_cmd / v]
            };
            let (mut s, dt) = ([0.0, d0, 0.0], 1e-3);
            let wd = wn * (1.0 - zeta * zeta).abs().sqrt();
            let mut worst = 0.0f64;
            for k in 1..=(3.0 * period / dt) as usize {
                let add = |a: [f64; 3], b: [f64; 3], h: f64| {
                    [a[0] + h * b[0], a[1] + h * b[1], a[2] + h * b[2]]
                };
                let k1 = f(s);
                let k2 = f(add(s, k1, dt / 2.0));
                let k3 = f(add(s, k2, dt / 2.0));
                let k4 = f(add(s, k3, dt));
                for i in 0..3 {
                    s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
                // d(0) = d0, d'(0) = 0 of d'' + 2 zeta wn d' + wn^2 d = 0.
                let t = k as f64 * dt;
                let e = (-zeta * wn * t).exp();
                let d = if zeta < 1.0 {
                    d0 * e * ((wd * t).cos() + zeta * wn / wd * (wd * t).sin())
                } else {
                    d0 * e * (1.0 + wn * t)
                };
                worst = worst.max((s[1] - d).abs());
            }
            assert!(
                worst < 2e-3 * d0,
                "T {period} zeta {zeta}: off by {worst} m"
            );
        }
        assert!(L1::design(25.0, 20.0, 0.0, 1.0).is_err());
    }

    #[test]
    fn the_minimum_radius_is_where_the_bank_limit_is_reached() {
        let g = L1 {
            l1: 60.0,
            k: 2.0,
            bank_max: 20f64.to_radians(),
            g: 9.81,
        };
        let r = g.min_radius(25.0);
        assert!((r - 625.0 / (9.81 * 20f64.to_radians().tan())).abs() < 1e-9);
        // Holding that circle needs a_cmd = V^2 / R, the bank limit exactly.
        assert!(((25.0f64 * 25.0 / r / 9.81).atan() - g.bank_max).abs() < 1e-12);
    }
}
