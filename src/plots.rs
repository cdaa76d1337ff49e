//! PNG plots of a run, drawn with plotters from the run directory's files: the top view of
//! the planned path against the flown track, altitude (and airspeed) with their setpoints,
//! attitude with its setpoint, the tracking error, and latency percentile curves.
//!
//! Text needs a TrueType font: DejaVu Sans (or Liberation Sans) from the system. Without one
//! the plots are not drawn and the run says why; nothing else depends on them.

use flightloop_loops::laws::l1::Fillet;
use flightloop_plot::{panel, percentile_png, png, register_font, Series, C3, FLOWN, PLAN, SP};
use flightloop_runtime::config::Resolved;
use flightloop_runtime::report::{FaultOutcome, Measure};
use flightloop_runtime::stats;
use glam::{DVec2, DVec3};
use std::path::{Path, PathBuf};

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

impl Mission {
    pub fn of(resolved: &Resolved) -> Mission {
        let mut m = Mission::default();
        for lp in &resolved.set.loops {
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
fn fillet_path(w: &[DVec2], radius: f64) -> Vec<DVec2> {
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
pub fn fault_outcomes(
    run_dir: &Path,
    resolved: &Resolved,
    rep: &mut flightloop_runtime::report::Report,
) {
    let mission = Mission::of(resolved);
    if mission.path.is_empty() && mission.circle.is_none() {
        return;
    }
    let Some(traj) = Log::read(&run_dir.join(flightloop_runtime::run_dir::TRAJECTORY)) else {
        return;
    };
    // t, path error, altitude, tilt [deg].
    let (pn, pe, pd) = (traj.series("pn"), traj.series("pe"), traj.series("pd"));
    let (qx, qy) = (traj.series("qx"), traj.series("qy"));
    let rows: Vec<(f64, f64, f64, f64)> = pn
        .iter()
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
        .collect();
    if rows.is_empty() {
        return;
    }
    let t_end = rows[rows.len() - 1].0;
    for f in rep.faults.iter_mut() {
        if f.start_s >= t_end {
            continue; // after the end of the run
        }
        let (a, b) = (f.start_s, f.end_s.unwrap_or(t_end).min(t_end));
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
        let m = |name: &str, key: &str, value: Option<f64>, unit: &str, decimals| Measure {
            name: name.into(),
            key: key.into(),
            value,
            unit: unit.into(),
            decimals,
            none: "not within the run".into(),
        };
        f.outcome = Some(FaultOutcome {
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
        });
    }
}

/// Draws every plot the run's files allow into `run_dir`; returns the files written.
pub fn write_all(run_dir: &Path, resolved: &Resolved) -> Result<Vec<PathBuf>, String> {
    register_font()?;
    let mut written = vec![];
    let mission = Mission::of(resolved);
    if let Some(log) = Log::read(&run_dir.join(flightloop_runtime::run_dir::LOG)) {
        let ne = |n: &str, e: &str| -> Vec<(f64, f64)> {
            let (a, b) = (log.series(e), log.series(n));
            a.iter().zip(&b).map(|(x, y)| (x.1, y.1)).collect()
        };
        // Top view: east right, north up.
        let p = run_dir.join("plot_top.png");
        let mut s: Vec<Series> = vec![];
        if !mission.path.is_empty() {
            s.push((
                "planned",
                mission.path.iter().map(|p| (p.y, p.x)).collect(),
                PLAN,
            ));
        }
        if let Some((c, r)) = mission.circle {
            let pts = (0..=180)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 180.0;
                    (c.y + r * a.sin(), c.x + r * a.cos())
                })
                .collect();
            s.push(("loiter circle", pts, PLAN));
        }
        s.push(("flown", ne("pn", "pe"), FLOWN));
        panel(
            &png(&p, 800, 800),
            "Top view",
            "east [m]",
            "north [m]",
            &s,
            true,
        )?;
        written.push(p.clone());

        // Altitude and, for the fixed-wing, airspeed.
        let p = run_dir.join("plot_altitude.png");
        let h: Vec<(f64, f64)> = log.series("pd").iter().map(|&(t, d)| (t, -d)).collect();
        let root = png(&p, 1000, 700);
        let va = log.series("airspeed");
        let areas = if va.is_empty() {
            vec![root]
        } else {
            root.split_evenly((2, 1))
        };
        panel(
            &areas[0],
            "Altitude",
            "t [s]",
            "h [m]",
            &[
                ("flown", h, FLOWN),
                ("setpoint", log.series("sp_altitude_m"), SP),
            ],
            false,
        )?;
        if areas.len() > 1 {
            panel(
                &areas[1],
                "Airspeed",
                "t [s]",
                "Va [m/s]",
                &[
                    ("measured", va, FLOWN),
                    ("setpoint", log.series("sp_airspeed"), SP),
                ],
                false,
            )?;
        }
        written.push(p.clone());

        // Attitude and its setpoint.
        let p = run_dir.join("plot_attitude.png");
        let root = png(&p, 1000, 900);
        let areas = root.split_evenly((3, 1));
        for (i, axis) in ["roll", "pitch", "yaw"].iter().enumerate() {
            panel(
                &areas[i],
                axis,
                "t [s]",
                "deg",
                &[
                    ("flown", log.series(&format!("{axis}_deg")), FLOWN),
                    ("setpoint", log.series(&format!("att_sp_{axis}_deg")), SP),
                ],
                false,
            )?;
        }
        written.push(p.clone());

        // Tracking error: distance to the planned path, altitude error.
        let p = run_dir.join("plot_tracking.png");
        let (pn, pe) = (log.series("pn"), log.series("pe"));
        let mut s: Vec<Series> = vec![];
        if !mission.path.is_empty() || mission.circle.is_some() {
            let d = pn
                .iter()
                .zip(&pe)
                .map(|(a, b)| (a.0, mission.distance(DVec2::new(a.1, b.1))))
                .collect();
            s.push(("horizontal distance to the planned path [m]", d, FLOWN));
        }
        let sp_h = log.series("sp_altitude_m");
        if !sp_h.is_empty() {
            let pd = log.series("pd");
            let e = sp_h
                .iter()
                .filter_map(|&(t, r)| pd.iter().find(|x| x.0 == t).map(|&(_, d)| (t, r + d)))
                .collect();
            s.push(("altitude error [m]", e, SP));
        }
        if !s.is_empty() {
            panel(
                &png(&p, 1000, 500),
                "Tracking error",
                "t [s]",
                "m",
                &s,
                false,
            )?;
            written.push(p.clone());
        }
    }
    let p = run_dir.join("plot_latency.png");
    if latency_plot(run_dir, resolved, &p)? {
        written.push(p.clone());
    }
    let p = run_dir.join("plot_timeline.png");
    if timeline_plot(run_dir, resolved, &p)? {
        written.push(p.clone());
    }
    Ok(written)
}

/// One loop's seconds: (loop, [(t since the first interval [s], p50, p99, max [us])]).
pub type Timeline = (String, Vec<[f64; 4]>);

/// Per loop, the response time's p50, p99 and max in each second of the run (from the
/// interval logs of all its instances), so that a reader sees when a tail happened.
pub fn timeline(run_dir: &Path, resolved: &Resolved) -> Result<Vec<Timeline>, String> {
    let mut out = vec![];
    let mut t0 = f64::INFINITY;
    for lp in &resolved.set.loops {
        let Ok(dir) = std::fs::read_dir(run_dir) else {
            continue;
        };
        let prefix = format!("{}.", lp.name);
        let mut rows: Vec<[f64; 4]> = vec![];
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let is_log = name
                .strip_prefix(&prefix)
                .and_then(|r| r.strip_suffix(".hlog"))
                .is_some_and(|pid| pid.parse::<u32>().is_ok());
            if !is_log {
                continue;
            }
            let series = stats::read_interval_series(&e.path()).map_err(|e| e.to_string())?;
            for (start, _, h) in series.get("response").into_iter().flatten() {
                if h.is_empty() {
                    continue;
                }
                t0 = t0.min(*start);
                let us = |v: u64| v as f64 * 1e-3;
                rows.push([
                    *start,
                    us(h.value_at_quantile(0.5)),
                    us(h.value_at_quantile(0.99)),
                    us(h.max()),
                ]);
            }
        }
        rows.sort_by(|a, b| a[0].total_cmp(&b[0]));
        if !rows.is_empty() {
            out.push((lp.name.clone(), rows));
        }
    }
    for (_, rows) in &mut out {
        for r in rows.iter_mut() {
            r[0] -= t0;
        }
    }
    Ok(out)
}

fn timeline_plot(run_dir: &Path, resolved: &Resolved, out: &Path) -> Result<bool, String> {
    let loops = timeline(run_dir, resolved)?;
    if loops.is_empty() {
        return Ok(false);
    }
    let root = png(out, 1000, 220 * loops.len() as u32);
    let areas = root.split_evenly((loops.len(), 1));
    for ((name, rows), area) in loops.iter().zip(&areas) {
        let col = |k: usize| rows.iter().map(|r| (r[0], r[k])).collect::<Vec<_>>();
        panel(
            area,
            &format!("{name}: response time per second"),
            "t [s]",
            "us",
            &[
                ("p50", col(1), FLOWN),
                ("p99", col(2), C3),
                ("max", col(3), SP),
            ],
            false,
        )?;
    }
    Ok(true)
}

/// Percentile curves (x: log10 of 1 / (1 - q), so 1 = p90, 2 = p99, 3 = p99.9) of the
/// end-to-end latency and of each loop's wake-up lateness, from the interval logs.
fn latency_plot(run_dir: &Path, resolved: &Resolved, out: &Path) -> Result<bool, String> {
    let mut series: Vec<(String, hdrhistogram::Histogram<u64>)> = vec![];
    for lp in &resolved.set.loops {
        let Ok(dir) = std::fs::read_dir(run_dir) else {
            continue;
        };
        let prefix = format!("{}.", lp.name);
        let mut merged: std::collections::BTreeMap<String, hdrhistogram::Histogram<u64>> =
            Default::default();
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(pid) = name
                .strip_prefix(&prefix)
                .and_then(|r| r.strip_suffix(".hlog"))
            else {
                continue;
            };
            if pid.parse::<u32>().is_err() {
                continue;
            }
            for (tag, h) in stats::read_interval_log(&e.path()).map_err(|e| e.to_string())? {
                match merged.get_mut(&tag) {
                    Some(acc) => {
                        let _ = acc.add(&h);
                    }
                    None => {
                        merged.insert(tag, h);
                    }
                }
            }
        }
        for (tag, label) in [
            ("end_to_end", format!("{}: end-to-end", lp.name)),
            ("wakeup_lateness", format!("{}: wake-up lateness", lp.name)),
        ] {
            if let Some(h) = merged.remove(tag).filter(|h| !h.is_empty()) {
                series.push((label, h));
            }
        }
    }
    if series.is_empty() {
        return Ok(false);
    }
    let tagged: Vec<(&str, &hdrhistogram::Histogram<u64>)> =
        series.iter().map(|(n, h)| (n.as_str(), h)).collect();
    percentile_png(
        out,
        "Latency percentiles (x: 1 = p90, 2 = p99, 3 = p99.9; y: log10 us)",
        &tagged,
    )?;
    Ok(true)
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
