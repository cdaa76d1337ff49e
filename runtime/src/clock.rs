//! Time in nanoseconds on CLOCK_MONOTONIC's scale, and absolute sleeps.
//!
//! All release times and stamps of a run are nanoseconds on CLOCK_MONOTONIC's scale, shared
//! by every process of the run (the supervisor hands the epoch to each child). Sleeping to an
//! absolute time with `clock_nanosleep(TIMER_ABSTIME)` does not accumulate drift the way
//! relative sleeps do.
//!
//! The time base (DESIGN.md, "Time"): where the CPU's counter is trustworthy (x86_64 with an
//! invariant TSC, `constant_tsc` and `nonstop_tsc`, and the kernel's clocksource `tsc`, which
//! the kernel keeps only while the TSCs of all CPUs agree; aarch64's CNTVCT_EL0 with the
//! clocksource `arch_sys_counter`), the supervisor calibrates the counter once against
//! CLOCK_MONOTONIC ([`calibrate`]: paired reads over at least 100 ms, a least-squares line) and
//! hands the line to every process of its run in [`ENV`]. [`now_ns`] then reads the counter
//! and converts it with one 64 x 64 -> 128-bit multiply and a shift (no division, no vDSO
//! sequence lock). Everywhere else, in lockstep (whose stamps are simulated time), and with
//! `[run] time_base = "monotonic"`, [`now_ns`] is `clock_gettime(CLOCK_MONOTONIC)`.
//!
//! The x86_64 read is `lfence; rdtsc`: the fence keeps the read from executing before the
//! instructions ahead of it, as the kernel's own ordered read does, so an execution time is
//! not shortened and a receiver's clock is not read before the sample it ages.

use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};

/// Nanoseconds per second.
pub const NS_PER_S: u64 = 1_000_000_000;

/// The environment variable through which a supervisor hands its run's time base to the
/// processes it starts: `counter BASE_COUNT BASE_NS MULT` or `monotonic`.
pub const ENV: &str = "FLIGHTLOOP_TIME_BASE";

/// The fixed-point shift of the counter's scale: ns = count * MULT >> SHIFT. 2^-40 keeps the
/// scale's rounding (half a unit of MULT) under 20 ns an hour for counters up to 10 GHz.
const SHIFT: u32 = 40;
/// The shortest calibration window the supervisor uses [ns].
pub const CALIBRATION_NS: u64 = 100_000_000;

static COUNTER: AtomicBool = AtomicBool::new(false);
static BASE_COUNT: AtomicU64 = AtomicU64::new(0);
static BASE_NS: AtomicU64 = AtomicU64::new(0);
static MULT: AtomicU64 = AtomicU64::new(0);

/// Now [ns, CLOCK_MONOTONIC's scale]: the calibrated CPU counter when this process was given
/// one ([`install`], [`adopt_env`]), else CLOCK_MONOTONIC.
#[inline]
pub fn now_ns() -> u64 {
    if COUNTER.load(Relaxed) {
        convert(
            counter::read(),
            BASE_COUNT.load(Relaxed),
            BASE_NS.load(Relaxed),
            MULT.load(Relaxed),
        )
    } else {
        monotonic_ns()
    }
}

/// CLOCK_MONOTONIC now [ns], whatever the time base.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid timespec; CLOCK_MONOTONIC always exists on Linux. clock_gettime
    // is served by the vDSO, so this is not a system call.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64
}

/// A counter reading as nanoseconds: `base_ns + (count - base_count) * mult >> SHIFT`, signed,
/// so a reading from before the base converts too.
#[inline]
fn convert(count: u64, base_count: u64, base_ns: u64, mult: u64) -> u64 {
    let d = count.wrapping_sub(base_count) as i64 as i128;
    (base_ns as i128 + ((d * mult as i128) >> SHIFT)) as u64
}

/// The CPU counter of this architecture.
mod counter {
    /// Its name in reports.
    #[cfg(target_arch = "x86_64")]
    pub const NAME: &str = "TSC";
    #[cfg(target_arch = "aarch64")]
    pub const NAME: &str = "CNTVCT_EL0";
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub const NAME: &str = "none";

    /// `lfence; rdtsc`: ordered after the instructions before it.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub fn read() -> u64 {
        // SAFETY: lfence and rdtsc exist on every x86_64 CPU.
        unsafe {
            core::arch::x86_64::_mm_lfence();
            core::arch::x86_64::_rdtsc()
        }
    }

    /// `isb; mrs cntvct_el0`: the barrier keeps the read from being speculated early.
    #[cfg(target_arch = "aarch64")]
    #[inline(always)]
    pub fn read() -> u64 {
        let v: u64;
        // SAFETY: CNTVCT_EL0 is readable at EL0 on Linux (the kernel enables it for the vDSO).
        unsafe { core::arch::asm!("isb", "mrs {v}, cntvct_el0", v = out(reg) v, options(nostack)) };
        v
    }

    /// No counter: never installed (the time base qualifies only on the two above).
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    #[inline(always)]
    pub fn read() -> u64 {
        0
    }
}

/// `[run] time_base`: what a run's stamps and release times read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TimeBaseChoice {
    /// The calibrated CPU counter where this machine qualifies ([`qualifies`]), else
    /// CLOCK_MONOTONIC.
    #[default]
    Auto,
    /// CLOCK_MONOTONIC (`clock_gettime`) in every process.
    Monotonic,
}

/// A counter's line against CLOCK_MONOTONIC: ns = base_ns + (count - base_count) * mult >> 40.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The counter (`TSC`, `CNTVCT_EL0`).
    pub counter: String,
    /// Its frequency, from the fit [Hz].
    pub hz: f64,
    pub base_count: u64,
    pub base_ns: u64,
    pub mult: u64,
    /// How long the paired reads spanned [ms], and how many anchors the line was fitted to.
    pub window_ms: f64,
    pub anchors: usize,
    /// How long a span the scale was measured over [s]: the window, or back to the first
    /// anchor any run took on this machine since its boot (see [`with_long_baseline`]).
    #[serde(default)]
    pub scale_baseline_s: f64,
    /// The largest distance of an anchor from the line plus half its read's bracket [ns]: how
    /// far the converted counter may lie from CLOCK_MONOTONIC within the window.
    pub error_ns: f64,
}

/// The time base of a run, as machine.json and the report name it: the counter's line, or
/// CLOCK_MONOTONIC when there is none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimeBase {
    /// Why this base (the counter's qualification, or why CLOCK_MONOTONIC).
    pub why: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
}

impl TimeBase {
    /// CLOCK_MONOTONIC, for `why`.
    pub fn monotonic(why: impl Into<String>) -> TimeBase {
        TimeBase {
            why: why.into(),
            calibration: None,
        }
    }

    /// Whether stamps read the calibrated counter.
    pub fn is_counter(&self) -> bool {
        self.calibration.is_some()
    }

    /// One line for reports and the doctor.
    pub fn describe(&self) -> String {
        match &self.calibration {
            Some(c) => format!(
                "time base: the CPU counter ({}, {:.6} MHz), calibrated against CLOCK_MONOTONIC over {:.0} ms ({} anchors, within {:.0} ns; its rate over {:.1} s); {}",
                c.counter,
                c.hz * 1e-6,
                c.window_ms,
                c.anchors,
                c.error_ns,
                c.scale_baseline_s,
                self.why
            ),
            None => format!("time base: CLOCK_MONOTONIC (clock_gettime): {}", self.why),
        }
    }
}

/// Whether this architecture's counter may be the time base, given the CPU's flags
/// (`/proc/cpuinfo`) and the kernel's current clocksource: Ok with why, or Err with why not
/// and the fix.
pub fn qualifies(
    arch: &str,
    flags: &[String],
    clocksource: Option<&str>,
) -> Result<String, String> {
    let has = |f: &str| flags.iter().any(|x| x == f);
    match arch {
        "x86_64" => {
            let missing: Vec<&str> = ["constant_tsc", "nonstop_tsc"]
                .into_iter()
                .filter(|f| !has(f))
                .collect();
            if !missing.is_empty() {
                return Err(format!(
                    "the CPU lacks {} (its TSC may change rate or stop in idle states), so stamps read CLOCK_MONOTONIC",
                    missing.join(" and ")
                ));
            }
            match clocksource {
                Some("tsc") => Ok("invariant TSC (constant_tsc, nonstop_tsc) and the kernel's clocksource is tsc".into()),
                other => Err(format!(
                    "the kernel's clocksource is {} rather than tsc (the kernel keeps tsc only while the CPUs' TSCs agree), so stamps read CLOCK_MONOTONIC; if the kernel marked the TSC unstable, boot with tsc=reliable only on hardware known to keep it in step",
                    other.unwrap_or("unknown")
                )),
            }
        }
        "aarch64" => match clocksource {
            Some("arch_sys_counter") => Ok("the architected counter CNTVCT_EL0 is the kernel's clocksource".into()),
            other => Err(format!(
                "the kernel's clocksource is {} rather than arch_sys_counter, so stamps read CLOCK_MONOTONIC",
                other.unwrap_or("unknown")
            )),
        },
        a => Err(format!("no CPU counter is used on {a}: stamps read CLOCK_MONOTONIC")),
    }
}

/// Reads the counter and CLOCK_MONOTONIC `tries` times and keeps the pair whose counter
/// reads bracket the clock's read most narrowly: (counter at the bracket's middle, the
/// clock, the bracket in counts).
fn anchor(tries: usize) -> (f64, u64, u64) {
    let mut best = (0.0, 0, u64::MAX);
    for _ in 0..tries {
        let a = counter::read();
        let m = monotonic_ns();
        let b = counter::read();
        let w = b.wrapping_sub(a);
        if w < best.2 {
            best = ((a as f64 + b as f64) / 2.0, m, w);
        }
    }
    best
}

/// Fits the counter against CLOCK_MONOTONIC over `window_ns` (11 anchors, each the narrowest
/// of 64 paired reads, a least-squares line), with the anchors. None on an architecture
/// without a counter or when the counter does not advance with the clock.
fn calibrate(window_ns: u64) -> Option<(Calibration, Vec<Anchor>)> {
    if counter::NAME == "none" {
        return None;
    }
    const ANCHORS: usize = 11;
    let step = std::time::Duration::from_nanos(window_ns / (ANCHORS as u64 - 1));
    let mut pts = Vec::with_capacity(ANCHORS);
    for k in 0..ANCHORS {
        if k > 0 {
            std::thread::sleep(step);
        }
        pts.push(anchor(64));
    }
    fit(&pts).map(|c| (c, pts))
}

/// A paired read: (counter at the bracket's middle, CLOCK_MONOTONIC [ns], bracket [counts]).
type Anchor = (f64, u64, u64);

/// The shortest span back to a machine's first anchor worth taking its rate over [ns].
const LONG_BASELINE_NS: u64 = 1_000_000_000;

/// The short fit `short` of `pts`, with its rate taken instead from `first` (an anchor an
/// earlier run took on this machine since its boot) to the anchors' centroid, when that
/// line passes through every anchor of the window as closely as the short fit (within its
/// error + 50 ns) and the span is at least a second.
///
/// Why: 11 anchors a few ns off over 100 ms fix the rate only to some 30-50 ppb, which is
/// 2-3 us over a 60 s run (measured: 2.3 us). The same reads a minute apart fix it to
/// well under 1 ppb, while the kernel keeps CLOCK_MONOTONIC a fixed line of the TSC (no NTP
/// slewing it). A slewing clock would bend the long line away from the window's anchors, and
/// the check then keeps the short fit (and the caller starts a new first anchor).
/// Returns the calibration and whether `first` may stay the machine's first anchor.
pub fn with_long_baseline(
    short: Calibration,
    pts: &[Anchor],
    first: Option<Anchor>,
) -> (Calibration, bool) {
    let Some(first) = first else {
        return (short, false);
    };
    let n = pts.len() as f64;
    let cx = pts.iter().map(|p| p.0 - first.0).sum::<f64>() / n;
    let ty = pts.iter().map(|p| p.1 as f64 - first.1 as f64).sum::<f64>() / n;
    if pts[0].1 < first.1 + LONG_BASELINE_NS || cx <= 0.0 {
        // Too recent to help (or from before a counter reset): keep it for later runs.
        return (short, pts[0].1 >= first.1);
    }
    let slope = ty / cx;
    let off = |p: &Anchor| {
        let x = p.0 - first.0;
        (ty + slope * (x - cx) - (p.1 as f64 - first.1 as f64)).abs() + p.2 as f64 * slope / 2.0
    };
    let worst = pts.iter().map(off).fold(0.0, f64::max);
    if !(slope > 0.0 && worst <= short.error_ns + 50.0) {
        return (short, false);
    }
    let base = pts[0];
    let base_ns = first.1 as f64 + ty + slope * (base.0 - first.0 - cx);
    let c = Calibration {
        hz: 1e9 / slope,
        base_count: base.0.round() as u64,
        base_ns: base_ns.round() as u64,
        mult: (slope * (1u64 << SHIFT) as f64).round() as u64,
        error_ns: worst,
        scale_baseline_s: (pts[pts.len() - 1].1 - first.1) as f64 * 1e-9,
        ..short
    };
    (c, true)
}

/// Where a machine's first anchor since its boot is kept: (boot id, anchor).
fn first_anchor_file() -> std::path::PathBuf {
    // SAFETY: getuid has no preconditions.
    let uid = unsafe { libc::getuid() };
    let dir = match std::path::Path::new("/dev/shm").is_dir() {
        true => std::path::PathBuf::from("/dev/shm"),
        false => std::env::temp_dir(),
    };
    dir.join(format!("flightloop-time-anchor-{uid}"))
}

fn boot_id() -> String {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id")
        .unwrap_or_default()
        .trim()
        .to_string()
}

fn read_first_anchor() -> Option<Anchor> {
    let t = std::fs::read_to_string(first_anchor_file()).ok()?;
    let w: Vec<&str> = t.split_whitespace().collect();
    match w.as_slice() {
        [boot, c, ns, br] if *boot == boot_id() && !boot.is_empty() => {
            Some((c.parse().ok()?, ns.parse().ok()?, br.parse().ok()?))
        }
        _ => None,
    }
}

fn write_first_anchor(a: Anchor) {
    let text = format!("{} {} {} {}\n", boot_id(), a.0, a.1, a.2);
    // Best effort: without it each run takes its rate from its own window.
    let path = first_anchor_file();
    let tmp = path.with_extension(format!("{}", std::process::id()));
    if std::fs::write(&tmp, text).is_ok() {
        let _ = std::fs::rename(&tmp, &path);
    }
}

/// The least-squares line ns(count) through `pts` (counter, ns, bracket in counts).
fn fit(pts: &[Anchor]) -> Option<Calibration> {
    let n = pts.len() as f64;
    let (c0, t0) = (pts[0].0, pts[0].1);
    // Centred on the first anchor: f64 keeps the differences exact to well under a count.
    let xs: Vec<f64> = pts.iter().map(|p| p.0 - c0).collect();
    let ys: Vec<f64> = pts.iter().map(|p| p.1 as f64 - t0 as f64).collect();
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    if !(slope.is_finite() && slope > 0.0) {
        return None;
    }
    let at0 = my - slope * mx;
    let span_ns = (pts[pts.len() - 1].1 - t0) as f64;
    let error_ns = pts
        .iter()
        .zip(xs.iter().zip(&ys))
        .map(|(p, (x, y))| (at0 + slope * x - y).abs() + p.2 as f64 * slope / 2.0)
        .fold(0.0, f64::max);
    Some(Calibration {
        counter: counter::NAME.into(),
        hz: 1e9 / slope,
        base_count: c0.round() as u64,
        base_ns: (t0 as f64 + at0).round() as u64,
        mult: (slope * (1u64 << SHIFT) as f64).round() as u64,
        window_ms: span_ns * 1e-6,
        anchors: pts.len(),
        error_ns,
        scale_baseline_s: span_ns * 1e-9,
    })
}

/// Makes [`now_ns`] read the counter through `c` in this process.
pub fn install(c: &Calibration) {
    set_line(c.base_count, c.base_ns, c.mult);
}

fn set_line(base_count: u64, base_ns: u64, mult: u64) {
    BASE_COUNT.store(base_count, Relaxed);
    BASE_NS.store(base_ns, Relaxed);
    MULT.store(mult, Relaxed);
    COUNTER.store(true, Relaxed);
}

/// Makes [`now_ns`] read CLOCK_MONOTONIC in this process.
pub fn install_monotonic() {
    COUNTER.store(false, Relaxed);
}

/// Whether [`now_ns`] reads the counter in this process.
pub fn uses_counter() -> bool {
    COUNTER.load(Relaxed)
}

/// [`ENV`]'s value for this process's time base, for the processes it starts.
pub fn env_value() -> String {
    match uses_counter() {
        true => format!(
            "counter {} {} {}",
            BASE_COUNT.load(Relaxed),
            BASE_NS.load(Relaxed),
            MULT.load(Relaxed)
        ),
        false => "monotonic".into(),
    }
}

/// Takes the time base the supervisor handed this process in [`ENV`] (none: CLOCK_MONOTONIC).
/// Err names a value that is not one, and the process stays on CLOCK_MONOTONIC.
pub fn adopt_env() -> Result<(), String> {
    let Ok(v) = std::env::var(ENV) else {
        return Ok(());
    };
    match parse_env(&v)? {
        Some((base_count, base_ns, mult)) => set_line(base_count, base_ns, mult),
        None => install_monotonic(),
    }
    Ok(())
}

/// [`ENV`]'s value as (base count, base ns, mult), or None for `monotonic`.
fn parse_env(v: &str) -> Result<Option<(u64, u64, u64)>, String> {
    let w: Vec<&str> = v.split_whitespace().collect();
    match w.as_slice() {
        ["monotonic"] => Ok(None),
        ["counter", a, b, m] if counter::NAME != "none" => match (a.parse(), b.parse(), m.parse()) {
            (Ok(a), Ok(b), Ok(m)) if m > 0 => Ok(Some((a, b, m))),
            _ => Err(format!("{ENV}={v:?}: the counter's base and scale are not three unsigned integers with a non-zero scale; this process reads CLOCK_MONOTONIC")),
        },
        _ => Err(format!("{ENV}={v:?} is not `counter BASE_COUNT BASE_NS MULT` or `monotonic` (a supervisor sets it); this process reads CLOCK_MONOTONIC")),
    }
}

/// The time base a run takes: CLOCK_MONOTONIC in lockstep or when chosen or when the counter
/// does not qualify, else the counter (calibrated now, or the line this process already
/// has), installed in this process either way.
pub fn for_run(
    choice: TimeBaseChoice,
    lockstep: bool,
    flags: &[String],
    clocksource: Option<&str>,
) -> TimeBase {
    let tb = choose(choice, lockstep, flags, clocksource);
    match &tb.calibration {
        Some(c) => install(c),
        None => install_monotonic(),
    }
    tb
}

/// [`for_run`]'s choice, calibrating the counter (once per process) when it is taken.
fn choose(
    choice: TimeBaseChoice,
    lockstep: bool,
    flags: &[String],
    clocksource: Option<&str>,
) -> TimeBase {
    if lockstep {
        return TimeBase::monotonic(
            "lockstep: stamps are simulated time, and the wall clock only times the releases",
        );
    }
    if choice == TimeBaseChoice::Monotonic {
        return TimeBase::monotonic("[run] time_base = \"monotonic\"");
    }
    let why = match qualifies(std::env::consts::ARCH, flags, clocksource) {
        Ok(why) => why,
        Err(why_not) => return TimeBase::monotonic(why_not),
    };
    let c = match INSTALLED.get() {
        Some(c) => c.clone(),
        None => {
            let Some((short, pts)) = calibrate(CALIBRATION_NS) else {
                return TimeBase::monotonic(
                    "the counter did not advance with CLOCK_MONOTONIC while it was calibrated",
                );
            };
            let (c, keep) = with_long_baseline(short, &pts, read_first_anchor());
            if !keep {
                write_first_anchor(pts[0]);
            }
            INSTALLED.get_or_init(|| c).clone()
        }
    };
    TimeBase {
        why,
        calibration: Some(c),
    }
}

/// The calibration this process made first (a supervisor's later runs reuse it).
static INSTALLED: std::sync::OnceLock<Calibration> = std::sync::OnceLock::new();

/// How far [`now_ns`] lies from CLOCK_MONOTONIC now: (now_ns - CLOCK_MONOTONIC [ns], the
/// bracket of the clock reads around it [ns]), the narrowest of `tries`; (0, 0) when
/// [`now_ns`] is CLOCK_MONOTONIC itself.
pub fn offset_now(tries: usize) -> (i64, u64) {
    match uses_counter() {
        true => offset_of(now_ns, tries),
        false => (0, 0),
    }
}

/// `read` against CLOCK_MONOTONIC: (read - the middle of the two clock reads around it, their
/// bracket), the narrowest of `tries`.
fn offset_of(read: impl Fn() -> u64, tries: usize) -> (i64, u64) {
    let mut best = (0i64, u64::MAX);
    for _ in 0..tries.max(1) {
        let a = monotonic_ns();
        let t = read();
        let b = monotonic_ns();
        let w = b.saturating_sub(a);
        if w < best.1 {
            best = (t as i64 - (a + w / 2) as i64, w);
        }
    }
    best
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it has passed).
/// Restarts after signal interruptions unless `interrupted()` says to stop; returns false
/// when it stopped early because of that.
#[inline]
pub fn sleep_until(deadline_ns: u64, interrupted: impl Fn() -> bool) -> bool {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: ts is valid; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return true;
        }
        if interrupted() {
            return false;
        }
    }
}

/// Busy-waits for `ns` nanoseconds of wall time (synthetic work and benchmarks only).
pub fn spin_for(ns: u64) {
    let end = now_ns() + ns;
    while now_ns() < end {
        core::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_sleep_reaches_deadline() {
        let t0 = now_ns();
        let deadline = t0 + 2_000_000;
        assert!(sleep_until(deadline, || false));
        // The contract of an absolute sleep: never return before the deadline.
        assert!(monotonic_ns() >= deadline);
        // A deadline in the past returns at once (no assertion on how fast: machine is noisy).
        assert!(sleep_until(t0, || false));
    }

    #[test]
    fn the_conversion_is_the_line_it_was_given_on_both_sides_of_its_base() {
        // 2.5 GHz: 0.4 ns per count, mult = 0.4 * 2^40.
        let mult = (0.4 * (1u64 << SHIFT) as f64).round() as u64;
        let base = 1u64 << 40;
        assert_eq!(convert(base, base, 5_000, mult), 5_000);
        // 2.5e9 counts after the base: one second, within the scale's rounding (2^-40).
        let one_s = convert(base + 2_500_000_000, base, 5_000, mult);
        assert!(
            (one_s as i64 - (5_000 + NS_PER_S) as i64).abs() <= 1,
            "{one_s}"
        );
        // Before the base (a reading taken before the calibration): converted backwards.
        assert_eq!(convert(base - 2_500, base, 5_000, mult), 4_000);
        // An hour of counts does not overflow (9e12 counts * 4.4e11 fits in 128 bits), and the
        // scale's rounding (half a unit in 4.4e11: 1.1e-12) is under 4 ns over it.
        let hour = convert(base + 9_000_000_000_000, base, 0, mult);
        assert!((hour as i64 - 3_600 * NS_PER_S as i64).abs() <= 4, "{hour}");
    }

    #[test]
    fn the_fit_recovers_a_known_line_and_its_error_bound() {
        // Anchors on ns = 100 + 0.4 * (count - 1e12), one off the line by 30 ns, brackets
        // of 50 counts (20 ns each side).
        let pts: Vec<(f64, u64, u64)> = (0..11)
            .map(|k| {
                let c = 1e12 + k as f64 * 25_000_000.0;
                let off = if k == 5 { 30 } else { 0 };
                (c, 100 + (0.4 * (c - 1e12)) as u64 + off, 50)
            })
            .collect();
        let f = fit(&pts).unwrap();
        assert!((f.hz - 2.5e9).abs() < 1.0, "{}", f.hz);
        assert_eq!(f.base_count, 1_000_000_000_000);
        // The line least squares puts through one 30 ns outlier of 11 lies within 3 ns of
        // the true one at the base; the bound is that outlier's distance plus its bracket.
        assert!((f.base_ns as i64 - 100).abs() <= 3, "{}", f.base_ns);
        assert!(
            f.error_ns > 30.0 - 3.0 + 10.0 && f.error_ns < 30.0 + 10.0 + 1.0,
            "{}",
            f.error_ns
        );
        assert_eq!(f.window_ms, 100.0);
        // A counter that does not advance gives no line.
        assert!(fit(&[(5.0, 1, 1), (5.0, 2, 1)]).is_none());
    }

    #[test]
    fn a_first_anchor_a_minute_back_fixes_the_rate_unless_the_clock_bent_away_from_it() {
        // The true line: ns = 0.4 * count. The window's 11 anchors over 100 ms, 60 s after the
        // first, each a few ns off in a pattern that tilts the short fit.
        let line = |c: f64| (0.4 * c).round() as u64;
        let c0 = 1e12;
        let first = (c0, line(c0), 50);
        let w0 = c0 + 60.0 * 2.5e9;
        let pts: Vec<Anchor> = (0..11)
            .map(|k| {
                let c = w0 + k as f64 * 25_000_000.0;
                let tilt = (k as i64 - 5) * 2; // +-10 ns across the window
                (c, (line(c) as i64 + tilt) as u64, 50)
            })
            .collect();
        let short = fit(&pts).unwrap();
        // 20 ns over 100 ms: the short fit's rate is 200 ppb off.
        assert!((short.hz / 2.5e9 - 1.0).abs() > 1e-7, "{}", short.hz);
        let (long, keep) = with_long_baseline(short.clone(), &pts, Some(first));
        assert!(keep);
        // Over the minute, 10 ns of tilt is 0.2 ppb at most.
        assert!((long.hz / 2.5e9 - 1.0).abs() < 1e-9, "{}", long.hz);
        assert!((long.scale_baseline_s - 60.1).abs() < 1e-6, "{long:?}");
        // An hour on, the two lines part by the rate's error.
        let hour = w0 + 3_600.0 * 2.5e9;
        let at = |c: &Calibration| convert(hour as u64, c.base_count, c.base_ns, c.mult) as f64;
        assert!(
            (at(&long) - 0.4 * hour).abs() < 5_000.0,
            "{}",
            at(&long) - 0.4 * hour
        );
        assert!((at(&short) - 0.4 * hour).abs() > 500_000.0);
        // A first anchor on another line (the clock slewed 2 ppm since): the window's
        // anchors do not lie on the long line, so the short fit stays and the anchor goes.
        let slewed = (c0, (0.4 * c0 + 0.4 * 60.0 * 2.5e9 * 2e-6) as u64, 50);
        let (c, keep) = with_long_baseline(short.clone(), &pts, Some(slewed));
        assert_eq!((c, keep), (short.clone(), false));
        // Half a second back is too recent to help, but is kept for later runs.
        let recent = (w0 - 1.25e9, line(w0 - 1.25e9), 50);
        assert_eq!(
            with_long_baseline(short.clone(), &pts, Some(recent)),
            (short.clone(), true)
        );
        assert_eq!(
            with_long_baseline(short.clone(), &pts, None),
            (short, false)
        );
    }

    #[test]
    fn the_counter_qualifies_only_invariant_and_as_the_kernels_clocksource() {
        let f = |s: &str| s.split_whitespace().map(str::to_string).collect::<Vec<_>>();
        assert!(qualifies(
            "x86_64",
            &f("fpu constant_tsc nonstop_tsc rdtscp"),
            Some("tsc")
        )
        .is_ok());
        let e = qualifies("x86_64", &f("fpu constant_tsc"), Some("tsc")).unwrap_err();
        assert!(
            e.contains("nonstop_tsc") && !e.contains("constant_tsc and"),
            "{e}"
        );
        let e = qualifies("x86_64", &f("constant_tsc nonstop_tsc"), Some("kvm-clock")).unwrap_err();
        assert!(e.contains("kvm-clock") && e.contains("tsc=reliable"), "{e}");
        assert!(qualifies("aarch64", &[], Some("arch_sys_counter")).is_ok());
        assert!(qualifies("aarch64", &[], None)
            .unwrap_err()
            .contains("unknown"));
        assert!(qualifies("riscv64", &[], Some("riscv_clocksource")).is_err());
    }

    #[test]
    fn the_environment_hands_over_a_line_or_monotonic_and_refuses_anything_else() {
        // parse_env, not adopt_env: this process's time base is shared by the tests' threads.
        assert_eq!(parse_env("counter 7 11 13"), Ok(Some((7, 11, 13))));
        assert_eq!(parse_env(" monotonic "), Ok(None));
        for bad in ["counter 1 2", "counter 1 2 0", "counter a 2 3", "tsc", ""] {
            let e = parse_env(bad).unwrap_err();
            assert!(
                e.contains(ENV) && e.contains("CLOCK_MONOTONIC"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn a_calibrated_counter_reads_clock_monotonic_within_its_error() {
        let q = qualifies(
            std::env::consts::ARCH,
            &qualifying_flags(),
            Some(&clocksource()),
        );
        if q.is_err() {
            // Not this machine: the run tests exercise the fallback (time_base = "monotonic").
            return;
        }
        let (c, _) = calibrate(CALIBRATION_NS).expect("a qualifying counter advances");
        assert!(c.window_ms >= 100.0 && c.anchors == 11, "{c:?}");
        assert!(c.mult > 0 && c.hz > 1e6, "{c:?}");
        // The line, read now (not installed: the tests' threads share this process's base),
        // within the calibration's error, this check's bracket, and 200 ns of drift.
        let (off, bracket) = offset_of(
            || convert(counter::read(), c.base_count, c.base_ns, c.mult),
            64,
        );
        assert!(
            off.unsigned_abs() as f64 <= c.error_ns + bracket as f64 + 200.0,
            "offset {off} ns, bracket {bracket} ns, calibration {c:?}"
        );
    }

    fn qualifying_flags() -> Vec<String> {
        std::fs::read_to_string("/proc/cpuinfo")
            .unwrap_or_default()
            .lines()
            .find(|l| l.starts_with("flags"))
            .map(|l| l.split_whitespace().map(str::to_string).collect())
            .unwrap_or_default()
    }

    fn clocksource() -> String {
        std::fs::read_to_string("/sys/devices/system/clocksource/clocksource0/current_clocksource")
            .unwrap_or_default()
            .trim()
            .to_string()
    }
}
