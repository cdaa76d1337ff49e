//! The flight outcome of a run's faults: from the plant's trajectory and the mission's
//! planned path, each fault's path error before, during and after it, the recovery time,
//! the lowest altitude and the largest tilt. The runtime calls [`fault_outcomes`] through
//! its report hook (`report::Outcomes`) without knowing what it measures.
//!
//! Also the readers the plots share: the run's CSV logs ([`Log`]) and the mission's planned
//! path ([`Mission`]).

use flightloop_loops::laws::l1::Fillet;
use flightloop_runtime::config::Resolved;
use flightloop_runtime::report::{FaultOutcome, Measure, Report};
use glam::{DVec2, DVec3};
use std::path::Path;

/// The log's columns by name, rows as f64 (empty cells NaN).
pub struct Log {
    names: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Log {
    pub fn read(path: &Path) -> Option<Log> {
        let text = std::fs::read_to_string(path).ok()?;
        let mut lines = text.lines();
        let names = lines.next()?.split(',').map(str::to_string).collect();
        let rows = lines
            .map(|l| {
                l.split(',')
                    .map(|c| c.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        Some(Log { names, rows })
    }

    /// Column `name` against t_s, without the empty cells.
    pub fn series(&self, name: &str) -> Vec<(f64, f64)> {
        let (Some(t), Some(c)) = (
            self.col(self.names.first().map_or("", |s| s)),
            self.col(name),
        ) else {
            return vec![];
        };
        t.into_iter()
            .zip(c)
            .filter(|(t, v)| t.is_finite() && v.is_finite())
            .collect()
    }

    fn col(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.names.iter().position(|n| n == name)?;
        Some(
            self.rows
                .iter()
                .map(|r| r.get(i).copied().unwrap_or(f64::NAN))
                .collect(),
        )
    }
}

/// The planned path of the mission in the loop set (horizontal NE points), and, for the
/// quadrotor, its 3-D waypoints.
#[derive(Debug, Default)]
pub struct Mission {
    pub path: Vec<DVec2>,
    pub circle: Option<(DVec2, f64)>,
    pub waypoints3: Vec<DVec3>,
}

/// A mission seen from above: the planned path and the loiter circle (centre, radius), points
/// as (east, north) [m].
pub type TopView = (Vec<(f64, f64)>, Option<((f64, f64), f64)>);

impl Mission {
    /// The planned path and the loiter circle (centre, radius) seen from above: points as
    /// (east, north) [m], what a top-view plot draws.
    pub fn top_view(&self) -> TopView {
        (
            self.path.iter().map(|p| (p.y, p.x)).collect(),
            self.circle.map(|(c, r)| ((c.y, c.x), r)),
        )
    }

    pub fn of(resolved: &Resolved) -> Mission {
        Self::of_loops(&resolved.set.loops)
    }

    /// The mission of the run in `run_dir`. On a host of a split set the loop that knows
    /// the mission may run on another host: the run directory has the whole set.
    pub fn of_run(run_dir: &Path, resolved: &Resolved) -> Mission {
        let m = Self::of(resolved);
        if resolved.remote_loops == 0 || !m.path.is_empty() || m.circle.is_some() {
            return m;
        }
        std::fs::read_to_string(run_dir.join(flightloop_runtime::run_dir::CONFIG))
            .ok()
            .and_then(|t| flightloop_runtime::config::parse(&t, None).ok())
            .map_or(m, |set| Self::of_loops(&set.loops))
    }

    /// The mission of `loops`.
    pub fn of_loops(loops: &[flightloop_runtime::config::LoopConfig]) -> Mission {
        let mut m = Mission::default();
        for lp in loops {
            let get = |k: &str| lp.params.get(k).cloned();
            match lp.kind.as_str() {
                "quad.position" => {
                    let wps: Vec<[f64; 3]> = get("waypoints")
                        .and_then(|v| v.try_into().ok())
                        .unwrap_or_default();
                    m.waypoints3 = wps.iter().map(|w| DVec3::from_array(*w)).collect();
                    m.path = m.waypoints3.iter().map(|w| w.truncate()).collect();
                }
                "fw.guidance" => {
                    let wps: Vec<[f64; 2]> = get("waypoints")
                        .and_then(|v| v.try_into().ok())
                        .unwrap_or_default();
                    let w: Vec<DVec2> = wps.iter().map(|w| DVec2::from_array(*w)).collect();
                    let fillet: f64 = get("fillet_m")
                        .and_then(|v| v.try_into().ok())
                        .unwrap_or(0.0);
                    m.path = fillet_path(&w, fillet);
                    let c: [f64; 2] = get("circle_center")
                        .and_then(|v| v.try_into().ok())
                        .unwrap_or([0.0, 0.0]);
                    let r: f64 = get("radius_m")
                        .and_then(|v| v.try_into().ok())
                        .unwrap_or(300.0);
                    m.circle = Some((DVec2::from_array(c), r));
                }
                _ => {}
            }
        }
        m
    }

    /// Horizontal distance from `p` to the planned path (legs, arcs and circle) [m].
    pub fn distance(&self, p: DVec2) -> f64 {
        let mut d = f64::INFINITY;
        for s in self.path.windows(2) {
            d = d.min(segment_distance(p, s[0], s[1]));
        }
        if let Some((c, r)) = self.circle {
            d = d.min(((p - c).length() - r).abs());
        }
        if self.path.len() == 1 {
            d = d.min((p - self.path[0]).length());
        }
        d
    }
}

fn segment_distance(p: DVec2, a: DVec2, b: DVec2) -> f64 {
    flightloop_loops::laws::position::segment_distance(p.extend(0.0), a.extend(0.0), b.extend(0.0))
}

/// The legs with their fillet arcs sampled every 2 degrees, as the guidance flies them.
pub fn fillet_path(w: &[DVec2], radius: f64) -> Vec<DVec2> {
    let mut out = vec![];
    for i in 0..w.len() {
        let f = (i > 0 && i + 1 < w.len() && radius > 0.0)
            .then(|| Fillet::new(w[i - 1], w[i], w[i + 1], radius))
            .flatten();
        match f {
            None => out.push(w[i]),
            Some(f) => {
                let a0 = (f.start - f.center).to_angle();
                let mut a1 = (f.end - f.center).to_angle();
                if f.cw && a1 < a0 {
                    a1 += std::f64::consts::TAU;
                }
                if !f.cw && a1 > a0 {
                    a1 -= std::f64::consts::TAU;
                }
                let n = ((a1 - a0).abs().to_degrees() / 2.0).ceil().max(1.0) as usize;
                for k in 0..=n {
                    let a = a0 + (a1 - a0) * k as f64 / n as f64;
                    out.push(f.center + DVec2::from_angle(a) * f.radius);
                }
            }
        }
    }
    out
}

/// The closed-loop outcome of each fault from the plant's trajectory and the mission's
/// planned path (nothing when the set has no mission or no trajectory).
pub fn fault_outcomes(run_dir: &Path, resolved: &Resolved, rep: &mut Report) {
    let mission = Mission::of_run(run_dir, resolved);
    if mission.path.is_empty() && mission.circle.is_none() {
        return;
    }
    let Some(traj) = Log::read(&run_dir.join(flightloop_runtime::run_dir::TRAJECTORY)) else {
        return;
    };
    let rows = flight_rows(&traj, &mission);
    let Some(&(t_end, ..)) = rows.last() else {
        return;
    };
    for f in rep.faults.iter_mut() {
        if f.start_s >= t_end {
            continue; // after the end of the run
        }
        let (a, b) = (f.start_s, f.end_s.unwrap_or(t_end).min(t_end));
        f.outcome = Some(outcome_of(&rows, a, b, t_end));
    }
}

/// Per trajectory row: t, path error [m], altitude [m], tilt [deg].
fn flight_rows(traj: &Log, mission: &Mission) -> Vec<(f64, f64, f64, f64)> {
    let (pn, pe, pd) = (traj.series("pn"), traj.series("pe"), traj.series("pd"));
    let (qx, qy) = (traj.series("qx"), traj.series("qy"));
    pn.iter()
        .zip(&pe)
        .zip(&pd)
        .zip(qx.iter().zip(&qy))
        .map(|(((n, e), d), (x, y))| {
            let tilt = (1.0 - 2.0 * (x.1 * x.1 + y.1 * y.1))
                .clamp(-1.0, 1.0)
                .acos();
            (
                n.0,
                mission.distance(DVec2::new(n.1, e.1)),
                -d.1,
                tilt.to_degrees(),
            )
        })
        .collect()
}

/// The flight's outcome of a fault acting over [a, b) of a run ending at `t_end`, from its
/// rows (`flight_rows`).
fn outcome_of(rows: &[(f64, f64, f64, f64)], a: f64, b: f64, t_end: f64) -> FaultOutcome {
    let span = |lo: f64, hi: f64| rows.iter().filter(move |r| r.0 >= lo && r.0 < hi);
    let before: Vec<f64> = span(a - 5.0, a).map(|r| r.1).collect();
    let base = if before.is_empty() {
        0.0
    } else {
        before.iter().sum::<f64>() / before.len() as f64
    };
    let max = |lo, hi| span(lo, hi).map(|r| r.1).fold(0.0, f64::max);
    let tol = (2.0 * base).max(base + 0.5);
    // The first time after the end from which the error stays within tol for 1 s.
    let mut recovery = None;
    let mut since: Option<f64> = None;
    for r in span(b, t_end + 1.0) {
        if r.1 <= tol {
            let s0 = *since.get_or_insert(r.0);
            if r.0 - s0 >= 1.0 {
                recovery = Some(s0 - b);
                break;
            }
        } else {
            since = None;
        }
    }
    let m = |name: &str, key: &str, value: Option<f64>, unit: &str, decimals| {
        Measure::new(name, key, value, unit, decimals, "not within the run")
    };
    FaultOutcome {
        measures: vec![
            m(
                "path error before",
                "path_error_before_m",
                Some(base),
                "m",
                2,
            ),
            m(
                "max during",
                "path_error_during_max_m",
                Some(max(a, b)),
                "m",
                2,
            ),
            m(
                "max after",
                "path_error_after_max_m",
                Some(max(b, b + 10.0)),
                "m",
                2,
            ),
            m("recovery", "recovery_s", recovery, "s", 2),
            m(
                "lowest",
                "min_altitude_m",
                Some(span(a, b + 10.0).map(|r| r.2).fold(f64::INFINITY, f64::min)),
                "m",
                1,
            ),
            m(
                "tilt",
                "max_tilt_deg",
                Some(span(a, b + 10.0).map(|r| r.3).fold(0.0, f64::max)),
                "deg",
                0,
            ),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_distance_to_the_path_is_zero_on_it_and_the_offset_beside_it() {
        let m = Mission {
            path: fillet_path(
                &[
                    DVec2::ZERO,
                    DVec2::new(600.0, 0.0),
                    DVec2::new(600.0, 600.0),
                ],
                200.0,
            ),
            circle: Some((DVec2::new(300.0, 900.0), 300.0)),
            waypoints3: vec![],
        };
        assert!(m.distance(DVec2::new(100.0, 0.0)) < 1e-9);
        assert!((m.distance(DVec2::new(100.0, -7.0)) - 7.0).abs() < 1e-9);
        // On the arc (centre (400, 200), R 200) to within the 2-degree chords' sag.
        let on_arc = DVec2::new(400.0, 200.0) + DVec2::from_angle(-0.7) * 200.0;
        assert!(m.distance(on_arc) < 200.0 * (1.0 - 1f64.to_radians().cos()) + 1e-9);
        // The corner that the arc cuts is 200 (sqrt 2 - 1) m from it.
        let d = m.distance(DVec2::new(600.0, 0.0));
        assert!((d - 200.0 * (2f64.sqrt() - 1.0)).abs() < 0.1, "{d}");
        assert!(m.distance(DVec2::new(300.0, 1200.0)) < 1e-9);
    }
}
