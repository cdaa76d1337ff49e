//! The fixed-wing path manager (chapter 1.4): waypoint legs, joined by fillet arcs where
//! they are asked for, then a loiter circle. Each step takes the vehicle's horizontal position
//! and velocity and gives the L1 reference point on the current path element (a point L1
//! ahead on a leg, the L1 circle's intersection on an arc or the loiter circle), switching
//! element when the vehicle passes the end of the current one:
//! - a leg ends where its arc starts (or at its waypoint when it has none);
//! - an arc ends at the half-plane through its end point normal to the next leg;
//! - after the last leg comes the circle.
//!
//! It also says how far the vehicle is from the element it tracks (cross-track error), so the
//! caller can book it; on the circle only once captured (within 5 m and flying along it:
//! the entry transient is not tracking error).

use crate::laws::l1::{Fillet, L1};
use glam::DVec2;

/// Most waypoints of a mission.
pub const MAX_WP: usize = 16;

/// Where the vehicle's cross-track error was measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CrossTrack {
    /// On a leg or an arc [m] (signed from the arc's circle, unsigned from a leg).
    Path(f64),
    /// On the loiter circle, once captured [m] (positive outside).
    Circle(f64),
    /// On the circle, not yet captured.
    None,
}

/// Waypoint legs with optional fillets, then a loiter circle.
#[derive(Debug, Clone, Copy)]
pub struct PathManager {
    wps: [DVec2; MAX_WP],
    n: usize,
    seg: usize,
    /// Fillet at waypoint i (joining leg i - 1 to leg i).
    fillets: [Option<Fillet>; MAX_WP],
    center: DVec2,
    radius: f64,
    cw: bool,
    on_circle: bool,
    on_arc: bool,
    circle_captured: bool,
}

impl PathManager {
    /// The legs between `wps` (at most [`MAX_WP`]; fewer than two means the circle at once),
    /// joined at each inner waypoint by a fillet arc of `fillet_m` when it is positive, then
    /// the circle of `radius` about `center`, clockwise seen from above when `cw`. Err(i)
    /// when no arc of that radius fits at waypoint i (legs collinear or too short).
    pub fn new(
        wps: &[DVec2],
        fillet_m: f64,
        center: DVec2,
        radius: f64,
        cw: bool,
    ) -> Result<Self, usize> {
        let n = wps.len().min(MAX_WP);
        let mut w = [DVec2::ZERO; MAX_WP];
        w[..n].copy_from_slice(&wps[..n]);
        let mut fillets = [None; MAX_WP];
        if fillet_m > 0.0 {
            for i in 1..n.saturating_sub(1) {
                fillets[i] = Some(Fillet::new(w[i - 1], w[i], w[i + 1], fillet_m).ok_or(i)?);
            }
        }
        Ok(Self {
            wps: w,
            n,
            seg: 0,
            fillets,
            center,
            radius,
            cw,
            on_circle: n < 2,
            on_arc: false,
            circle_captured: false,
        })
    }

    /// True once the vehicle has left the last leg for the circle.
    pub fn on_circle(&self) -> bool {
        self.on_circle
    }

    /// The number of waypoints.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True with no waypoints (the circle from the start).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The leg being flown (0 for the first), or the arc at its end.
    pub fn segment(&self) -> usize {
        self.seg
    }

    /// The L1 reference point for position `p` and velocity `v` (NE [m], [m/s]) and the
    /// cross-track error there, advancing along the path as the vehicle passes each element.
    pub fn step(&mut self, l1: &L1, p: DVec2, v: DVec2) -> (DVec2, CrossTrack) {
        if self.on_circle {
            let e = (p - self.center).length() - self.radius;
            // Captured: within 5 m of the circle and flying along it (velocity within 15 deg
            // of the tangent); the entry transient is not tracking error.
            let radial = (p - self.center).normalize_or_zero();
            let along = v.normalize_or_zero().dot(radial).abs() < 15f64.to_radians().sin();
            self.circle_captured |= e.abs() < 5.0 && along;
            let xt = if self.circle_captured {
                CrossTrack::Circle(e)
            } else {
                CrossTrack::None
            };
            (l1.circle_point(p, self.center, self.radius, self.cw), xt)
        } else if let (true, Some(f)) = (self.on_arc, self.fillets[self.seg + 1]) {
            // On the arc at waypoint seg + 1 until past its end (half-plane through z2).
            let xt = CrossTrack::Path((p - f.center).length() - f.radius);
            if (p - f.end).dot(f.q2) >= 0.0 {
                self.on_arc = false;
                self.seg += 1;
            }
            (l1.circle_point(p, f.center, f.radius, f.cw), xt)
        } else {
            let (a, b) = (self.wps[self.seg], self.wps[self.seg + 1]);
            let d = (b - a).normalize_or_zero();
            let t = (p - a).dot(d);
            // The leg ends where the arc to the next one starts, or at its waypoint.
            let end = match self.fillets.get(self.seg + 1).copied().flatten() {
                Some(f) => (f.start - a).dot(d),
                None => (b - a).length(),
            };
            if t > end {
                // Past the end of this leg: the arc, the next leg, or the circle.
                if self.fillets.get(self.seg + 1).copied().flatten().is_some() {
                    self.on_arc = true;
                } else if self.seg + 2 < self.n {
                    self.seg += 1;
                } else {
                    self.on_circle = true;
                }
            }
            let e = (p - a).perp_dot(d).abs();
            let ahead = if e < l1.l1 {
                (l1.l1 * l1.l1 - e * e).sqrt()
            } else {
                0.0
            };
            (a + d * (t + ahead), CrossTrack::Path(e))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn l1() -> L1 {
        L1::design(25.0, 10.0, 0.707, 45f64.to_radians()).unwrap()
    }

    #[test]
    fn on_a_leg_the_reference_is_l1_ahead_on_the_line() {
        let l1 = l1();
        let wps = [
            DVec2::ZERO,
            DVec2::new(1000.0, 0.0),
            DVec2::new(1000.0, 1000.0),
        ];
        let mut pm = PathManager::new(&wps, 0.0, DVec2::ZERO, 300.0, true).unwrap();
        // 30 m right of the first leg, 100 m along: the reference is on the leg, at distance
        // L1 from the vehicle.
        let p = DVec2::new(100.0, 30.0);
        let (r, xt) = pm.step(&l1, p, DVec2::new(25.0, 0.0));
        assert_eq!(xt, CrossTrack::Path(30.0));
        assert!(r.y.abs() < 1e-12);
        assert!(((r - p).length() - l1.l1).abs() < 1e-9);
        assert_eq!(pm.segment(), 0);
    }

    #[test]
    fn legs_then_the_circle_in_order() {
        let l1 = l1();
        let wps = [
            DVec2::ZERO,
            DVec2::new(1000.0, 0.0),
            DVec2::new(1000.0, 1000.0),
        ];
        let mut pm = PathManager::new(&wps, 0.0, DVec2::new(0.0, 2000.0), 300.0, true).unwrap();
        // Past the first waypoint: the second leg.
        pm.step(&l1, DVec2::new(1001.0, 0.0), DVec2::new(25.0, 0.0));
        assert_eq!(pm.segment(), 1);
        assert!(!pm.on_circle());
        // Past the last: the circle, its cross-track not booked until captured.
        pm.step(&l1, DVec2::new(1000.0, 1001.0), DVec2::new(0.0, 25.0));
        assert!(pm.on_circle());
        let (_, xt) = pm.step(&l1, DVec2::new(1000.0, 1001.0), DVec2::new(0.0, 25.0));
        assert_eq!(xt, CrossTrack::None);
        // On the circle (300 m from its centre), flying along it: captured, error 0.
        let (_, xt) = pm.step(&l1, DVec2::new(300.0, 2000.0), DVec2::new(0.0, -25.0));
        match xt {
            CrossTrack::Circle(e) => assert!(e.abs() < 1e-9, "{e}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn an_arc_that_does_not_fit_names_its_waypoint() {
        // Legs of 100 m cannot hold a 200 m arc at a right angle (it needs 200 m of each).
        let wps = [
            DVec2::ZERO,
            DVec2::new(100.0, 0.0),
            DVec2::new(100.0, 100.0),
        ];
        assert_eq!(
            PathManager::new(&wps, 200.0, DVec2::ZERO, 300.0, true).err(),
            Some(1)
        );
        assert!(PathManager::new(&wps, 50.0, DVec2::ZERO, 300.0, true).is_ok());
    }

    #[test]
    fn a_fillet_is_flown_between_its_legs() {
        let l1 = l1();
        let wps = [
            DVec2::ZERO,
            DVec2::new(1000.0, 0.0),
            DVec2::new(1000.0, 1000.0),
        ];
        let f = Fillet::new(wps[0], wps[1], wps[2], 200.0).unwrap();
        let mut pm = PathManager::new(&wps, 200.0, DVec2::new(0.0, 2000.0), 300.0, true).unwrap();
        // A 90-degree corner with a 200 m arc: it starts 200 m before the waypoint.
        assert!((f.start - DVec2::new(800.0, 0.0)).length() < 1e-9, "{f:?}");
        // Before the arc's start: still the leg; just past it: the arc, tracked from its
        // circle; past its end (200 m along the second leg): the second leg.
        pm.step(&l1, DVec2::new(790.0, 0.0), DVec2::new(25.0, 0.0));
        assert_eq!(pm.segment(), 0);
        pm.step(&l1, DVec2::new(801.0, 0.0), DVec2::new(25.0, 0.0));
        let on_arc = DVec2::new(
            f.center.x + 200.0 * 0.5f64.sqrt(),
            f.center.y - 200.0 * 0.5f64.sqrt(),
        );
        let (_, xt) = pm.step(&l1, on_arc, DVec2::new(17.7, 17.7));
        match xt {
            CrossTrack::Path(e) => assert!(e.abs() < 1e-9, "{e}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(pm.segment(), 0);
        pm.step(&l1, DVec2::new(1000.0, 201.0), DVec2::new(0.0, 25.0));
        assert_eq!(pm.segment(), 1);
    }
}
