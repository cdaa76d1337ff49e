//! Quadrotor position control: waypoints to velocity setpoints, with a speed limit (the
//! reference handed inward is saturated) and waypoint switching on an acceptance radius.

use glam::DVec3;

/// Most waypoints a mission holds (fixed size: no allocation in the loop).
pub const MAX_WAYPOINTS: usize = 32;

/// The position loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    /// Proportional gain [1/s].
    pub kp: f64,
    /// Horizontal / vertical speed limits [m/s].
    pub v_max_xy: f64,
    pub v_max_z: f64,
    /// Distance at which a waypoint counts as reached [m].
    pub accept_m: f64,
    waypoints: [DVec3; MAX_WAYPOINTS],
    n: usize,
    active: usize,
    /// Closest approach to each waypoint while it was the active one [m].
    pub closest: [f64; MAX_WAYPOINTS],
}

impl Position {
    /// A mission over `wps` (at most MAX_WAYPOINTS, NED).
    pub fn new(
        kp: f64,
        v_max_xy: f64,
        v_max_z: f64,
        accept_m: f64,
        wps: &[DVec3],
    ) -> Result<Self, String> {
        if wps.is_empty() || wps.len() > MAX_WAYPOINTS {
            return Err(format!(
                "give 1..{MAX_WAYPOINTS} waypoints, got {}",
                wps.len()
            ));
        }
        let mut w = [DVec3::ZERO; MAX_WAYPOINTS];
        w[..wps.len()].copy_from_slice(wps);
        Ok(Self {
            kp,
            v_max_xy,
            v_max_z,
            accept_m,
            waypoints: w,
            n: wps.len(),
            active: 0,
            closest: [f64::INFINITY; MAX_WAYPOINTS],
        })
    }

    /// Replaces the waypoints with `ned` (north, east, down [m], three numbers each) and
    /// flies them from the first; refused (nothing changed) unless it holds 1..MAX_WAYPOINTS
    /// finite waypoints. No allocation: the waypoints are a fixed array.
    pub fn replace(&mut self, ned: &[f64]) -> Result<(), &'static str> {
        let n = ned.len() / 3;
        if !ned.len().is_multiple_of(3) || n == 0 || n > MAX_WAYPOINTS {
            return Err("a mission has 1..32 waypoints of three numbers each");
        }
        if !ned.iter().all(|x| x.is_finite()) {
            return Err("a waypoint is not finite");
        }
        for (i, w) in ned.chunks_exact(3).enumerate() {
            self.waypoints[i] = DVec3::new(w[0], w[1], w[2]);
        }
        self.n = n;
        self.active = 0;
        self.closest = [f64::INFINITY; MAX_WAYPOINTS];
        Ok(())
    }

    /// Index of the active waypoint.
    pub fn active(&self) -> usize {
        self.active
    }

    /// Number of waypoints.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True with no waypoints (never: `new` refuses it).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The active waypoint.
    pub fn target(&self) -> DVec3 {
        self.waypoints[self.active]
    }

    /// Distance from `p` to the planned path: the segment from the previous waypoint to the
    /// active one (the active waypoint itself before the first switch) [m].
    pub fn path_error(&self, p: DVec3) -> f64 {
        let b = self.target();
        if self.active == 0 {
            return (b - p).length();
        }
        segment_distance(p, self.waypoints[self.active - 1], b)
    }

    /// Velocity setpoint for position `p`; switches to the next waypoint when within the
    /// acceptance radius (the last one is held).
    #[inline]
    pub fn step(&mut self, p: DVec3) -> DVec3 {
        let d = (self.target() - p).length();
        self.closest[self.active] = self.closest[self.active].min(d);
        if d < self.accept_m && self.active + 1 < self.n {
            self.active += 1;
        }
        let v = (self.target() - p) * self.kp;
        let h = DVec3::new(v.x, v.y, 0.0);
        let h = if h.length() > self.v_max_xy {
            h * (self.v_max_xy / h.length())
        } else {
            h
        };
        DVec3::new(h.x, h.y, v.z.clamp(-self.v_max_z, self.v_max_z))
    }
}

/// Distance from `p` to the segment from `a` to `b` (to `a` when they coincide) [m].
pub fn segment_distance(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = b - a;
    let t = if ab.length_squared() > 0.0 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).length()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_mission_is_flown_from_its_first_waypoint() {
        let wps = [DVec3::ZERO, DVec3::new(10.0, 0.0, 0.0)];
        let mut l = Position::new(1.0, 3.0, 1.0, 0.5, &wps).unwrap();
        l.step(DVec3::ZERO);
        assert_eq!(l.active(), 1);
        l.replace(&[1.0, 2.0, -3.0, 4.0, 5.0, -6.0, 7.0, 8.0, -9.0])
            .unwrap();
        assert_eq!((l.active(), l.len()), (0, 3));
        assert_eq!(l.target(), DVec3::new(1.0, 2.0, -3.0));
        // Refused without a change: none, a partial triple, NaN, too many.
        assert!(l.replace(&[]).is_err());
        assert!(l.replace(&[1.0, 2.0]).is_err());
        assert!(l.replace(&[1.0, f64::NAN, 0.0]).is_err());
        assert!(l.replace(&[0.0; 3 * (MAX_WAYPOINTS + 1)]).is_err());
        assert_eq!((l.active(), l.len()), (0, 3));
    }

    #[test]
    fn path_error_is_the_distance_to_the_active_segment() {
        let wps = [DVec3::ZERO, DVec3::new(10.0, 0.0, 0.0)];
        let mut l = Position::new(1.0, 3.0, 1.0, 0.5, &wps).unwrap();
        // Before the first switch: the distance to the first waypoint.
        assert!((l.path_error(DVec3::new(3.0, 4.0, 0.0)) - 5.0).abs() < 1e-12);
        l.step(DVec3::ZERO);
        assert_eq!(l.active(), 1);
        // Beside the segment: the perpendicular distance; beyond its end: to the end.
        assert!((l.path_error(DVec3::new(4.0, 2.0, -1.0)) - 5f64.sqrt()).abs() < 1e-12);
        assert!((l.path_error(DVec3::new(13.0, 4.0, 0.0)) - 5.0).abs() < 1e-12);
        assert!((l.path_error(DVec3::new(-3.0, 0.0, 4.0)) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn speed_is_limited_and_waypoints_switch() {
        let mut p = Position::new(
            1.0,
            2.0,
            1.0,
            0.5,
            &[DVec3::new(10.0, 0.0, -5.0), DVec3::new(10.0, 10.0, -5.0)],
        )
        .unwrap();
        let v = p.step(DVec3::ZERO);
        assert!((DVec3::new(v.x, v.y, 0.0).length() - 2.0).abs() < 1e-12);
        assert_eq!(v.z, -1.0);
        p.step(DVec3::new(9.8, 0.0, -5.0));
        assert_eq!(p.active(), 1);
        assert!(p.closest[0] < 0.21);
        // Waypoint 1 only counts from its first step as the active one.
        assert!(p.closest[1].is_infinite());
        p.step(DVec3::new(9.8, 0.0, -5.0));
        assert!((p.closest[1] - DVec3::new(0.2, 10.0, 0.0).length()).abs() < 1e-12);
        assert!(Position::new(1.0, 1.0, 1.0, 0.5, &[]).is_err());
    }
}
