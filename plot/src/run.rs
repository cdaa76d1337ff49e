//! PNG plots of a run, drawn with plotters from the run directory's files: the top view of
//! the planned path against the flown track, altitude (and airspeed) with their setpoints,
//! attitude with its setpoint, the tracking error, and latency percentile curves.
//!
//! Text needs a TrueType font: DejaVu Sans (or Liberation Sans) from the system. Without one
//! the plots are not drawn and the run says why; nothing else depends on them.

use crate::{panel, percentile_png, png, register_font, Series, C3, FLOWN, SP};
use flightloop_runtime::config::Resolved;
use flightloop_runtime::stats;
use flightloop_stack::outcome::{Log, Mission};
use glam::DVec2;
use std::path::{Path, PathBuf};

/// Draws every plot the run's files allow into `run_dir`; returns the files written.
pub fn write_all(run_dir: &Path, resolved: &Resolved) -> Result<Vec<PathBuf>, String> {
    register_font()?;
    // Three groups from different files, drawn at once: after the flight itself, drawing is
    // the longest part of a lockstep run.
    let panicked = |_| "a plot panicked".to_string();
    let (logged, latency, timeline) = std::thread::scope(|s| {
        let logged = s.spawn(|| log_plots(run_dir, resolved));
        let latency = s.spawn(|| {
            let p = run_dir.join("plot_latency.png");
            latency_plot(run_dir, resolved, &p).map(|drawn| drawn.then_some(p))
        });
        let timeline = s.spawn(|| {
            let p = run_dir.join("plot_timeline.png");
            timeline_plot(run_dir, resolved, &p).map(|drawn| drawn.then_some(p))
        });
        (logged.join(), latency.join(), timeline.join())
    });
    let mut written = logged.map_err(panicked)??;
    written.extend(latency.map_err(panicked)??);
    written.extend(timeline.map_err(panicked)??);
    Ok(written)
}

/// The plots of the run's log: top view, altitude (and airspeed), attitude, tracking error.
fn log_plots(run_dir: &Path, resolved: &Resolved) -> Result<Vec<PathBuf>, String> {
    let mission = Mission::of(resolved);
    let Some(log) = Log::read(&run_dir.join(flightloop_runtime::run_dir::LOG)) else {
        return Ok(vec![]);
    };
    let mut written = vec![
        top_plot(run_dir, &log, &mission)?,
        altitude_plot(run_dir, &log)?,
        attitude_plot(run_dir, &log)?,
    ];
    written.extend(tracking_plot(run_dir, &log, &mission)?);
    Ok(written)
}

/// Top view: east right, north up; the plan and the flown track.
fn top_plot(run_dir: &Path, log: &Log, mission: &Mission) -> Result<PathBuf, String> {
    let (e, n) = (log.series("pe"), log.series("pn"));
    let flown: Vec<(f64, f64)> = e.iter().zip(&n).map(|(x, y)| (x.1, y.1)).collect();
    let p = run_dir.join("plot_top.png");
    let (path, circle) = mission.top_view();
    let mut s = crate::plan_series(path, circle);
    s.push(("flown", flown, FLOWN));
    panel(
        &png(&p, 800, 800),
        "Top view",
        "east [m]",
        "north [m]",
        &s,
        true,
    )?;
    Ok(p)
}

/// Altitude and, for the fixed-wing, airspeed, with their setpoints.
fn altitude_plot(run_dir: &Path, log: &Log) -> Result<PathBuf, String> {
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
    Ok(p.clone())
}

/// Roll, pitch and yaw with their setpoints.
fn attitude_plot(run_dir: &Path, log: &Log) -> Result<PathBuf, String> {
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
    Ok(p.clone())
}

/// Tracking error: distance to the planned path, altitude error (None when there is
/// neither a plan nor an altitude setpoint).
fn tracking_plot(run_dir: &Path, log: &Log, mission: &Mission) -> Result<Option<PathBuf>, String> {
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
    if s.is_empty() {
        return Ok(None);
    }
    panel(
        &png(&p, 1000, 500),
        "Tracking error",
        "t [s]",
        "m",
        &s,
        false,
    )?;
    Ok(Some(p))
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
            stats::for_each_interval(
                &e.path(),
                |tag| tag == "response",
                |_, start, _, h| {
                    if !h.is_empty() {
                        t0 = t0.min(start);
                        let us = |v: u64| v as f64 * 1e-3;
                        rows.push([
                            start,
                            us(h.value_at_quantile(0.5)),
                            us(h.value_at_quantile(0.99)),
                            us(h.max()),
                        ]);
                    }
                    Ok(())
                },
            )
            .map_err(|e| e.to_string())?;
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
