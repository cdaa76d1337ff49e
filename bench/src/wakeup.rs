//! Wake-up lateness of the executive against cyclictest, same core, priority and interval.
//!
//! The executive's figure compared is the lateness of the releases it executed, as cyclictest
//! books one lateness per wake-up it made; the corrected figure (every release of the grid,
//! skipped ones with the lateness they would have had) is reported beside it.
//!
//! Short blocks alternate: executive, cyclictest, executive, cyclictest, ... (default 20 x 5000
//! releases each); each pair's ratio at p50, p99 and p99.9 gives a median and a 95 % interval
//! (`PairedRatio`), so host drift between blocks widens the interval instead of biasing the
//! estimate, and the verdict against the goal uses the interval. `--load` runs a CPU and
//! memory hog on every other core throughout. Both sleep with
//! clock_nanosleep(TIMER_ABSTIME) at 1 kHz under SCHED_FIFO with mlockall; lateness is release
//! to wake, both with /dev/cpu_dma_latency held at 0 (cyclictest's default; without it the
//! executive's p50 is about 60 us here against cyclictest's 22 us: idle-state exit latency,
//! not the executive). cyclictest's histogram (`-h`, 1 us buckets) is parsed back into an HdrHistogram.

use anyhow::{Context, Result};
use flightloop_runtime::config::Overrun;
use flightloop_runtime::periodic::{Executive, Schedule, Trigger};
use flightloop_runtime::rt::{self, RtRequest};
use flightloop_runtime::stats::{new_histogram, Percentiles};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::path::Path;
use std::process::Command;

use crate::{machine, ratio, Machine, PairedRatio, Series};

#[derive(Serialize)]
struct WakeupResult {
    bench: &'static str,
    machine: Machine,
    loops: u64,
    core: usize,
    priority: i32,
    interval_us: u64,
    series: Vec<Series>,
    cyclictest: Option<String>,
    /// Hog threads running during the measurement (0: idle machine).
    load: usize,
    ratio_p50: f64,
    ratio_p99: f64,
    paired_p50: Option<PairedRatio>,
    paired_p99: Option<PairedRatio>,
    paired_p999: Option<PairedRatio>,
    rt_warnings: Vec<String>,
    goal: &'static str,
}

fn executive_once(
    loops: u64,
    core: usize,
    priority: i32,
) -> Result<(Histogram<u64>, Histogram<u64>, Vec<String>)> {
    let h = std::thread::spawn(move || {
        let (grant, _g) = rt::apply(&RtRequest {
            core: Some(core),
            fifo_priority: Some(priority),
            mlockall: true,
            prefault_stack_bytes: 64 * 1024,
            timer_slack_1ns: true,
            // cyclictest holds /dev/cpu_dma_latency at 0 unless told otherwise: same settings.
            cpu_dma_latency: true,
        });
        let epoch = flightloop_runtime::clock::now_ns() + 10_000_000;
        let period = 1_000_000;
        let mut ex = Executive::new(Schedule {
            epoch_ns: epoch,
            phase_ns: 0,
            period_ns: period,
            deadline_ns: period,
            end_ns: epoch + loops * period,
            overrun: Overrun::Skip,
        });
        let _ = ex.run(&Trigger::Time, |_| Ok::<(), ()>(()), |_, _| {});
        // cyclictest books one lateness per wake-up it made: the executive's executed
        // releases are the like-for-like figure; the corrected one (skipped releases in with
        // the lateness they would have had) is kept beside it.
        (
            ex.stats.wakeup_lateness_executed.clone(),
            ex.stats.wakeup_lateness.clone(),
            grant.warnings,
        )
    })
    .join()
    .map_err(|_| anyhow::anyhow!("executive thread panicked"))?;
    Ok(h)
}

/// Parses cyclictest `-h` output: `%06d count` lines (1 us buckets) into a histogram [ns].
/// Overflows (beyond the histogram range) are recorded at the max latency of the footer.
pub fn parse_cyclictest_histogram(text: &str) -> Histogram<u64> {
    let mut h = new_histogram();
    let mut max_us = 0u64;
    let mut overflows = 0u64;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        } else if !line.starts_with('#') {
            let mut it = line.split_whitespace();
            if let (Some(b), Some(c)) = (it.next(), it.next()) {
                if let (Ok(b), Ok(c)) = (b.parse::<u64>(), c.parse::<u64>()) {
                    if c > 0 {
                        h.saturating_record_n(b * 1000 + 500, c);
                    }
                }
            }
        }
    }
    if overflows > 0 {
        h.saturating_record_n(max_us * 1000, overflows);
    }
    h
}

/// Writes `h` [ns] in cyclictest's `-h` format: one `%06d %06d` line per 1 us bucket from 0
/// to `buckets - 1`, then the `# Total` / `# Min Latencies` / `# Avg Latencies` /
/// `# Max Latencies` / `# Histogram Overflows` footer (latencies in us), so a flightloop
/// histogram overlays cyclictest's in the same tools. Buckets are exact below 1.024 ms; above,
/// the histogram's 3 significant digits can move a count by one bucket.
pub fn write_cyclictest_histogram(h: &Histogram<u64>, buckets: u64) -> String {
    use std::fmt::Write as _;
    let mut counts = vec![0u64; buckets as usize];
    let mut overflows = 0u64;
    for v in h.iter_recorded() {
        let b = v.value_iterated_to() / 1000;
        if b < buckets {
            counts[b as usize] += v.count_at_value();
        } else {
            overflows += v.count_at_value();
        }
    }
    let mut s = String::from("# Histogram\n");
    for (b, c) in counts.iter().enumerate() {
        let _ = writeln!(s, "{b:06} {c:06}");
    }
    let (min, max) = if h.is_empty() {
        (0, 0)
    } else {
        (h.min(), h.max())
    };
    let _ = writeln!(s, "# Total: {:09}", h.len());
    let _ = writeln!(s, "# Min Latencies: {:05}", min / 1000);
    let _ = writeln!(
        s,
        "# Avg Latencies: {:05}",
        (h.mean() / 1000.0).round() as u64
    );
    let _ = writeln!(s, "# Max Latencies: {:05}", max / 1000);
    let _ = writeln!(s, "# Histogram Overflows: {overflows:05}");
    s
}

fn cyclictest_once(exe: &str, loops: u64, core: usize, priority: i32) -> Result<Histogram<u64>> {
    let out = Command::new(exe)
        .args([
            "-m",
            "-p",
            &priority.to_string(),
            "-i",
            "1000",
            "-l",
            &loops.to_string(),
            "-q",
            "-t1",
            &format!("-a{core}"),
            "-h",
            "2000",
        ])
        .output()
        .context("cannot run cyclictest")?;
    Ok(parse_cyclictest_histogram(&String::from_utf8_lossy(
        &out.stdout,
    )))
}

fn find_cyclictest() -> Option<String> {
    for p in [
        "/usr/bin/cyclictest",
        "/usr/local/bin/cyclictest",
        "/usr/sbin/cyclictest",
    ] {
        if Path::new(p).exists() {
            return Some(p.to_string());
        }
    }
    None
}

/// Runs the wake-up benchmark and writes `out`: `blocks` short blocks of `loops` releases
/// per tool, alternating (executive, cyclictest, executive, ...), the ratio of each pair's
/// p50 / p99 / p99.9 with its median and 95 % interval; under `load`, a CPU and memory hog
/// on every other core for the whole measurement (both tools under the same load).
pub fn run(
    loops: u64,
    blocks: usize,
    core: usize,
    priority: i32,
    load: bool,
    out: &Path,
) -> Result<()> {
    let ct = find_cyclictest();
    let mut ours = Series::named("executive (executed releases)");
    let mut theirs = Series::named("cyclictest");
    let mut corrected = Series::named("executive, every release (corrected)");
    let mut ours_all = new_histogram();
    let mut corrected_all = new_histogram();
    let mut theirs_all = new_histogram();
    let mut warnings = vec![];
    let hog = load.then(|| crate::Load::start(&[core]));
    for _ in 0..blocks {
        let (h, every, w) = executive_once(loops, core, priority)?;
        warnings.extend(w);
        ours.repeats.push(Percentiles::of(&h));
        ours_all.add(&h).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        corrected.repeats.push(Percentiles::of(&every));
        corrected_all
            .add(&every)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        if let Some(exe) = &ct {
            let h = cyclictest_once(exe, loops, core, priority)?;
            theirs.repeats.push(Percentiles::of(&h));
            theirs_all.add(&h).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        }
    }
    let hog_threads = hog.as_ref().map_or(0, |h| h.threads());
    drop(hog);
    ours.all = Percentiles::of(&ours_all);
    corrected.all = Percentiles::of(&corrected_all);
    theirs.all = Percentiles::of(&theirs_all);
    warnings.sort();
    warnings.dedup();
    let pick = |s: &Series, f: fn(&Percentiles) -> u64| -> Vec<f64> {
        s.repeats.iter().map(|p| f(p) as f64).collect()
    };
    let paired = |f: fn(&Percentiles) -> u64| PairedRatio::of(&pick(&ours, f), &pick(&theirs, f));
    let (r50, r99, r999) = (paired(|p| p.p50), paired(|p| p.p99), paired(|p| p.p999));
    let result = WakeupResult {
        bench: "wakeup",
        machine: machine(),
        loops,
        core,
        priority,
        interval_us: 1000,
        load: hog_threads,
        ratio_p50: ratio(ours.all.p50, theirs.all.p50),
        ratio_p99: ratio(ours.all.p99, theirs.all.p99),
        paired_p50: r50,
        paired_p99: r99,
        paired_p999: r999,
        cyclictest: ct.clone(),
        series: if ct.is_some() {
            vec![ours, theirs, corrected]
        } else {
            vec![ours, corrected]
        },
        rt_warnings: warnings,
        goal: "executive / cyclictest <= 1.1 at p50, p99 and p99.9: the 95 % interval of the per-block ratio below 1.1",
    };
    print_table(&result, blocks);
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    println!("wrote {}", out.display());
    write_histograms(out, &ours_all, ct.is_some().then_some(&theirs_all))
}

/// The table of a wake-up run of `blocks` blocks, with the ratios when cyclictest ran.
fn print_table(r: &WakeupResult, blocks: usize) {
    println!(
        "Wake-up lateness at 1 kHz, core {}, FIFO {}, {blocks} blocks of {} releases per tool (alternating){}",
        r.core,
        r.priority,
        r.loops,
        if r.load > 0 {
            format!(", under load ({} hog threads on the other cores)", r.load)
        } else {
            String::new()
        }
    );
    if r.cyclictest.is_none() {
        println!("cyclictest not found (apt-get install -y rt-tests): no baseline, no ratios");
    }
    print!("{}", crate::series_table("tool", &r.series));
    if r.cyclictest.is_some() {
        println!(
            "merged: executive / cyclictest p50 {:.2}, p99 {:.2}",
            r.ratio_p50, r.ratio_p99
        );
        for (q, p) in [
            ("p50", &r.paired_p50),
            ("p99", &r.paired_p99),
            ("p99.9", &r.paired_p999),
        ] {
            if let Some(p) = p {
                println!(
                    "per-block ratio {q}: median {:.3}, 95 % interval {:.3} .. {:.3} ({} pairs): goal <= 1.1 {}",
                    p.median,
                    p.lo,
                    p.hi,
                    p.n,
                    p.verdict(1.1)
                );
            }
        }
    }
    for w in &r.rt_warnings {
        println!("warning: {w}");
    }
}

/// The executive's histogram as cyclictest writes its own, an interval log of both tools
/// and their percentile plot, beside `out`.
fn write_histograms(
    out: &Path,
    ours_all: &Histogram<u64>,
    theirs_all: Option<&Histogram<u64>>,
) -> Result<()> {
    let hist = out.with_extension("executive.hist");
    std::fs::write(&hist, write_cyclictest_histogram(ours_all, 2000))?;
    let hlog = out.with_extension("hlog");
    let mut tagged: Vec<(&str, &Histogram<u64>)> = vec![("executive", ours_all)];
    if let Some(t) = theirs_all {
        tagged.push(("cyclictest", t));
    }
    flightloop_runtime::stats::write_interval_log(
        &hlog,
        "flightloop bench wakeup",
        0.0,
        0.0,
        &tagged,
    )?;
    println!("wrote {} and {}", hist.display(), hlog.display());
    let png = out.with_extension("png");
    match flightloop_plot::percentile_png(&png, "Wake-up lateness at 1 kHz", &tagged) {
        Ok(()) => println!("wrote {}", png.display()),
        Err(e) => println!("no plot: {e}"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cyclictest_format_writer_reads_back() {
        let mut h = new_histogram();
        for (us_, n) in [
            (3u64, 10u64),
            (12, 500),
            (13, 200),
            (250, 7),
            (999, 1),
            (5000, 2),
        ] {
            h.record_n(us_ * 1000 + 400, n).unwrap();
        }
        let text = write_cyclictest_histogram(&h, 2000);
        assert_eq!(text.lines().filter(|l| !l.starts_with('#')).count(), 2000);
        assert!(text.contains("\n000012 000500\n") && text.contains("\n000999 000001\n"));
        assert!(text.contains("# Total: 000000720\n"));
        assert!(text.contains("# Min Latencies: 00003\n"));
        // The max is HdrHistogram's highest equivalent value: 5000.4 us to within 0.1 %.
        assert!(text.contains("# Max Latencies: 0500"));
        assert!(text.contains("# Histogram Overflows: 00002\n"));
        // Parsed back: the same count in every 1 us bucket (centred at +500 ns), the
        // overflows at the footer's max.
        let back = parse_cyclictest_histogram(&text);
        assert_eq!(back.len(), h.len());
        for b in [3u64, 12, 13, 250, 999] {
            assert_eq!(
                back.count_between(b * 1000, b * 1000 + 999),
                h.count_between(b * 1000, b * 1000 + 999),
                "bucket {b}"
            );
        }
        assert_eq!(back.count_between(4_990_000, 5_010_000), 2);
    }

    #[test]
    fn parses_cyclictest_histogram_output() {
        let text = "# Histogram\n000000 000000\n000012 000003\n000020 000001\n# Total: 000000004\n# Min Latencies: 00012\n# Avg Latencies: 00014\n# Max Latencies: 03500\n# Histogram Overflows: 00001\n";
        let h = parse_cyclictest_histogram(text);
        assert_eq!(h.len(), 5);
        // Bucket 12 us recorded at its centre, within the histogram's 0.1 %.
        let p50 = h.value_at_quantile(0.5) as f64;
        assert!((p50 - 12_500.0).abs() < 20.0, "{p50}");
        // The overflow is recorded at the footer's max.
        assert!((h.max() as f64 - 3_500_000.0).abs() < 3_500.0);
    }
}
