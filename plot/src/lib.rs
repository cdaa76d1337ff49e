//! PNG plots with plotters: the plots of a run ([`run`], from its directory's files, which
//! `flightloop run` and `sim` draw at the end) and the pieces the benchmarks (flightloop-bench)
//! and campaigns take from here too: line panels with a legend, optional equal axes,
//! percentile curves, a registered TrueType font.
//!
//! Text needs a TrueType font: DejaVu Sans (or Liberation Sans) from the system. Without one
//! nothing is drawn and the caller is told why.

pub mod run;

use plotters::prelude::*;
use std::path::Path;

const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

pub fn register_font() -> Result<(), String> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        for f in FONTS {
            if let Ok(bytes) = std::fs::read(f) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err(format!(
            "no TrueType font found (looked for {}); install fonts-dejavu-core",
            FONTS.join(", ")
        ))
    })
    .clone()
}

pub type Series<'a> = (&'a str, Vec<(f64, f64)>, RGBColor);

fn range(series: &[Series]) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (_, pts, _) in series {
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 > x1 {
        return (0.0..1.0, 0.0..1.0);
    }
    let pad = |a: f64, b: f64| {
        let m = ((b - a) * 0.05).max(1e-3);
        (a - m)..(b + m)
    };
    (pad(x0, x1), pad(y0, y1))
}

pub fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    xlabel: &str,
    ylabel: &str,
    series: &[Series],
    equal_axes: bool,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let (mut xr, mut yr) = range(series);
    if equal_axes {
        let (w, h) = area.dim_in_pixel();
        let (sx, sy) = (xr.end - xr.start, yr.end - yr.start);
        let scale = (sx / w as f64).max(sy / h as f64);
        let (cx, cy) = ((xr.start + xr.end) / 2.0, (yr.start + yr.end) / 2.0);
        xr = (cx - scale * w as f64 / 2.0)..(cx + scale * w as f64 / 2.0);
        yr = (cy - scale * h as f64 / 2.0)..(cy + scale * h as f64 / 2.0);
    }
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(xr, yr)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc(ylabel)
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(e)?;
    for (name, pts, color) in series {
        let c = *color;
        chart
            .draw_series(LineSeries::new(
                pts.iter().copied(),
                c.stroke_width(if c == PLAN { 6 } else { 2 }),
            ))
            .map_err(e)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

pub const FLOWN: RGBColor = RGBColor(31, 119, 180);
pub const PLAN: RGBColor = RGBColor(190, 190, 190);
pub const SP: RGBColor = RGBColor(214, 39, 40);
pub const C3: RGBColor = RGBColor(44, 160, 44);
pub const PALETTE: [RGBColor; 6] = [
    FLOWN,
    SP,
    C3,
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// A mission's planned path and loiter circle as top-view series: `path` and the circle's
/// centre as (east, north) points [m], its radius [m].
pub fn plan_series(
    path: Vec<(f64, f64)>,
    circle: Option<((f64, f64), f64)>,
) -> Vec<Series<'static>> {
    let mut s: Vec<Series> = vec![];
    if !path.is_empty() {
        s.push(("planned", path, PLAN));
    }
    if let Some(((e, n), r)) = circle {
        let pts = (0..=180)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 180.0;
                (e + r * a.sin(), n + r * a.cos())
            })
            .collect();
        s.push(("loiter circle", pts, PLAN));
    }
    s
}

pub fn png(path: &Path, w: u32, h: u32) -> DrawingArea<BitMapBackend<'_>, plotters::coord::Shift> {
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    let _ = root.fill(&WHITE);
    root
}

/// A percentile plot of latency histograms [ns] on log axes: x = log10(1 / (1 - q)) (1 = p90,
/// 2 = p99, 3 = p99.9, ...), y = log10 of the latency in us.
pub fn percentile_png(
    path: &Path,
    title: &str,
    hists: &[(&str, &hdrhistogram::Histogram<u64>)],
) -> Result<(), String> {
    register_font()?;
    let series: Vec<(String, Vec<(f64, f64)>)> = hists
        .iter()
        .filter(|(_, h)| !h.is_empty())
        .map(|(n, h)| {
            let pts = (0..=50)
                .map(|k| {
                    let x = k as f64 * 0.1;
                    let q = 1.0 - 10f64.powf(-x);
                    (x, (h.value_at_quantile(q).max(1) as f64 / 1000.0).log10())
                })
                .collect();
            (n.to_string(), pts)
        })
        .collect();
    let s: Vec<Series> = series
        .iter()
        .enumerate()
        .map(|(i, (n, p))| (n.as_str(), p.clone(), PALETTE[i % PALETTE.len()]))
        .collect();
    let root = png(path, 1000, 600);
    panel(
        &root,
        title,
        "log10(1 / (1 - q)): 1 = p90, 2 = p99, 3 = p99.9",
        "log10(latency / us)",
        &s,
        false,
    )?;
    root.present().map_err(|e| e.to_string())
}

/// A box plot: one box per group (the middle half of its values, the median as a line,
/// whiskers to the smallest and largest value, every value as a dot), groups left to right
/// with their labels under the axis.
pub fn boxes_png(
    path: &Path,
    title: &str,
    ylabel: &str,
    groups: &[(String, Vec<f64>)],
) -> Result<(), String> {
    register_font()?;
    let all: Vec<f64> = groups.iter().flat_map(|g| g.1.iter().copied()).collect();
    if all.is_empty() {
        return Err("no values to plot".into());
    }
    let (lo, hi) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    let pad = ((hi - lo) * 0.08).max(1e-6);
    let root = png(path, 200 + 160 * groups.len() as u32, 600);
    let labels: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(60)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..groups.len() as f64 - 0.5, (lo - pad)..(hi + pad))
        .map_err(|x| x.to_string())?;
    chart
        .configure_mesh()
        .y_desc(ylabel)
        .x_labels(groups.len())
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|x| x.to_string())?;
    for (i, (_, v)) in groups.iter().enumerate() {
        if v.is_empty() {
            continue;
        }
        let mut s = v.clone();
        s.sort_by(f64::total_cmp);
        let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
        let x = i as f64;
        let c = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x - 0.25, q(0.25)), (x + 0.25, q(0.75))],
                c.mix(0.3).filled(),
            )))
            .map_err(|x| x.to_string())?;
        let lines = [
            vec![(x - 0.25, q(0.5)), (x + 0.25, q(0.5))],
            vec![(x, s[0]), (x, q(0.25))],
            vec![(x, q(0.75)), (x, s[s.len() - 1])],
        ];
        for l in lines {
            chart
                .draw_series(std::iter::once(PathElement::new(l, c.stroke_width(2))))
                .map_err(|x| x.to_string())?;
        }
        chart
            .draw_series(v.iter().map(|&y| Circle::new((x, y), 3, c.filled())))
            .map_err(|x| x.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}
