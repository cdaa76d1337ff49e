//! flightloop-bench: the loop-set benchmarks of `flightloop bench`, each measured against a
//! baseline in the same run, and (`cargo bench -p flightloop-bench`) the criterion
//! micro-benchmarks of the runtime: a bus hop, the checks and clocks on it, the fault engine,
//! the executive's bookkeeping.
//!
//! - `ipc`: two pinned processes ping-pong a sample through the flightloop bus, alternated
//!   (A B C A B C ...) with the same ping-pong written directly on iceoryx2 (the baseline) and
//!   over a Unix-domain socket (what a user would otherwise pick).
//! - `wakeup`: the executive's wake-up lateness at 1 kHz on one core at FIFO 80, in short
//!   blocks alternated with cyclictest at the same settings when it is installed, reported as
//!   the median per-block ratio with a 95 % interval, idle or under `--load`.
//! - `e2e`, `scale`, `faults`, `lockstep`, `laws`, `compare`: see their modules.
//!
//! Each prints a table and writes JSON; the committed results are in `baseline/` and
//! `README.md` here. The benchmarks spawn the executable they run in (`current_exe`): the
//! flightloop binary, or a user's binary built on its CLI, which runs `bench` the same way.

pub mod compare;
pub mod e2e;
pub mod faults;
pub mod ipc;
pub mod laws;
pub mod lockstep;
pub mod scale;
pub mod wakeup;

use clap::Subcommand;
use flightloop_runtime::stats::Percentiles;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// `flightloop bench ...`
#[derive(Subcommand, Debug, Clone)]
pub enum BenchCmd {
    /// Round-trip latency: flightloop bus vs raw iceoryx2 vs a Unix-domain socket.
    Ipc {
        /// Round trips per block and transport.
        #[arg(long, default_value_t = 5_000)]
        samples: usize,
        /// Blocks (each runs every transport once, in turn); the bus / iceoryx2 ratio is
        /// taken per block and given as a median with its 95 % interval.
        #[arg(long, default_value_t = 20)]
        repeats: usize,
        /// Where the JSON goes.
        #[arg(long, default_value = "bench-ipc.json")]
        out: PathBuf,
    },
    /// Wake-up lateness of the executive vs cyclictest, in alternating short blocks.
    Wakeup {
        /// Releases per block and tool.
        #[arg(long, default_value_t = 5_000)]
        loops: u64,
        /// Block pairs (executive then cyclictest).
        #[arg(long, alias = "repeats", default_value_t = 20)]
        blocks: usize,
        /// Run a CPU and memory hog on every other core meanwhile.
        #[arg(long)]
        load: bool,
        /// Core to run on.
        #[arg(long, default_value_t = 1)]
        core: usize,
        /// SCHED_FIFO priority.
        #[arg(long, default_value_t = 80)]
        priority: i32,
        #[arg(long, default_value = "bench-wakeup.json")]
        out: PathBuf,
    },
    /// Sensor-to-actuator latency of the default loop set: time-triggered unaligned,
    /// phase-aligned and data-triggered, interleaved in one invocation.
    E2e {
        /// Seconds per run.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Repeats (each runs the three variants once).
        #[arg(long, default_value_t = 2)]
        repeats: usize,
        #[arg(long, default_value = "bench-e2e.json")]
        out: PathBuf,
    },
    /// How the cost grows with the loop set: 1 .. 32 synthetic loops, and 1 .. 32
    /// subscribers on one topic.
    Scale {
        /// Seconds per loop set.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Busy work per release [us].
        #[arg(long, default_value_t = 10)]
        work_us: u64,
        #[arg(long, default_value = "bench-scale.json")]
        out: PathBuf,
    },
    /// Simulated time per wall second in lockstep against the number of loops, and the
    /// reference missions' wall time, by each executor (`run --lockstep`, `sim`).
    Lockstep {
        /// Simulated seconds per synthetic set.
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Interleaved repeats of every set.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        #[arg(long, default_value = "bench-lockstep.json")]
        out: PathBuf,
    },
    /// Fault detection latency per kind, restart time after SIGKILL, checksum cost.
    Faults {
        /// Real-time runs of configs/faults/chaos.toml.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// SIGKILLs of the attitude loop.
        #[arg(long, default_value_t = 20)]
        kills: usize,
        /// Live injections with `flightloop inject`.
        #[arg(long, default_value_t = 10)]
        injections: usize,
        #[arg(long, default_value = "bench-faults.json")]
        out: PathBuf,
    },
    /// The criterion results of the plant, laws and design functions, summarised (run
    /// `cargo bench` first).
    Laws {
        /// Criterion's output directory.
        #[arg(long, default_value = "target/criterion")]
        criterion_dir: PathBuf,
        #[arg(long, default_value = "bench-laws.json")]
        out: PathBuf,
    },
    /// ipc, wakeup, e2e, scale, faults and laws with their defaults, JSON into --dir.
    All {
        #[arg(long, default_value = ".")]
        dir: PathBuf,
    },
    /// The regression gate: exit 1 when NEW regressed against OLD beyond the threshold plus
    /// the measured spread of the repeats.
    Compare {
        old: PathBuf,
        new: PathBuf,
        #[arg(long, default_value = "p50",
              value_parser = clap::builder::PossibleValuesParser::new(compare::PERCENTILES))]
        percentile: String,
        /// Allowed relative increase before the spread is added (0.1 = 10 %).
        #[arg(long, default_value_t = 0.1)]
        threshold: f64,
    },
}

/// Hidden peer processes of the benchmarks.
#[derive(Subcommand, Debug, Clone)]
pub enum PeerCmd {
    /// The echo side of the IPC ping-pong.
    Ipc {
        #[arg(value_parser = clap::builder::PossibleValuesParser::new(ipc::TRANSPORTS))]
        transport: String,
        /// Run id / socket path.
        id: String,
        #[arg(long, default_value_t = 1)]
        core: usize,
        /// Readers on the ping topic in all (bus only).
        #[arg(long, default_value_t = 1)]
        subscribers: usize,
    },
}

/// Runs a benchmark.
/// `--out` is checked before a benchmark that runs for minutes: a file name in a folder
/// that exists.
fn writable_out(out: &std::path::Path) -> anyhow::Result<()> {
    let folder = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => std::path::Path::new("."),
    };
    if out.is_dir() {
        anyhow::bail!(
            "--out {}: a directory; give a file name, e.g. {}",
            out.display(),
            out.join("bench.json").display()
        );
    }
    if !folder.is_dir() {
        anyhow::bail!(
            "--out {}: {} is not a directory; give a file in one that exists",
            out.display(),
            folder.display()
        );
    }
    Ok(())
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    match cmd {
        BenchCmd::Ipc {
            samples,
            repeats,
            out,
        } => writable_out(&out).and_then(|()| ipc::run(samples, repeats, &out)),
        BenchCmd::Wakeup {
            loops,
            blocks,
            load,
            core,
            priority,
            out,
        } => {
            writable_out(&out).and_then(|()| wakeup::run(loops, blocks, core, priority, load, &out))
        }
        BenchCmd::E2e {
            seconds,
            repeats,
            out,
        } => writable_out(&out).and_then(|()| e2e::run(seconds, repeats, &out)),
        BenchCmd::Scale {
            seconds,
            work_us,
            out,
        } => writable_out(&out).and_then(|()| scale::run(seconds, work_us, &out)),
        BenchCmd::Lockstep {
            seconds,
            repeats,
            out,
        } => writable_out(&out).and_then(|()| lockstep::run(seconds, repeats, &out)),
        BenchCmd::Faults {
            repeats,
            kills,
            injections,
            out,
        } => writable_out(&out).and_then(|()| faults::run(repeats, kills, injections, &out)),
        BenchCmd::Laws { criterion_dir, out } => {
            writable_out(&out).and_then(|()| laws::run(&criterion_dir, &out))
        }
        BenchCmd::All { dir } => all(&dir),
        BenchCmd::Compare {
            old,
            new,
            percentile,
            threshold,
        } => compare_files(&old, &new, &percentile, threshold),
    }
}

/// `bench all DIR`: every benchmark with its defaults, each JSON into `dir`.
fn all(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    ipc::run(5_000, 20, &dir.join("bench-ipc.json"))?;
    wakeup::run(5_000, 20, 1, 80, false, &dir.join("bench-wakeup.json"))?;
    e2e::run(10.0, 2, &dir.join("bench-e2e.json"))?;
    scale::run(5.0, 10, &dir.join("bench-scale.json"))?;
    lockstep::run(20.0, 3, &dir.join("bench-lockstep.json"))?;
    faults::run(3, 20, 10, &dir.join("bench-faults.json"))?;
    laws::run(
        std::path::Path::new("target/criterion"),
        &dir.join("bench-laws.json"),
    )
}

/// `bench compare OLD NEW`: the series of NEW against OLD's; exits 1 on a regression.
fn compare_files(old: &Path, new: &Path, percentile: &str, threshold: f64) -> anyhow::Result<()> {
    let read = |p: &Path| -> anyhow::Result<serde_json::Value> {
        let text =
            std::fs::read_to_string(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
    };
    let v = compare::compare(&read(old)?, &read(new)?, percentile, threshold)
        .map_err(anyhow::Error::msg)?;
    print!("{}", compare::render(&v, percentile));
    if v.iter().any(|x| x.regressed) {
        println!(
            "regression: {} of {} series",
            v.iter().filter(|x| x.regressed).count(),
            v.len()
        );
        std::process::exit(1);
    }
    println!("no regression ({} series)", v.len());
    Ok(())
}

/// Runs a benchmark's peer.
pub fn peer(cmd: PeerCmd) -> anyhow::Result<()> {
    match cmd {
        PeerCmd::Ipc {
            transport,
            id,
            core,
            subscribers,
        } => ipc::peer(&transport, &id, core, subscribers),
    }
}

/// One measured series in a benchmark's JSON.
#[derive(Debug, Clone, Serialize)]
pub struct Series {
    pub name: String,
    /// Percentiles of each repeat [ns].
    pub repeats: Vec<Percentiles>,
    /// Percentiles over all repeats merged [ns].
    pub all: Percentiles,
}

impl Series {
    /// A series named `name` with nothing measured yet.
    pub fn named(name: &str) -> Self {
        Self {
            name: name.to_string(),
            repeats: vec![],
            all: Percentiles::default(),
        }
    }
}

/// Machine facts written into every benchmark JSON.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub kernel: String,
    pub cpus: usize,
    pub model: String,
    /// What the benchmark's clock read (`flightloop bench --time-base`).
    pub time_base: String,
}

/// Takes `choice` (`auto` or `monotonic`) as this process's time base, as a run's supervisor
/// does, and hands it to the peers it starts (they inherit `clock::ENV`).
pub fn take_time_base(choice: &str) {
    use flightloop_runtime::clock;
    let m = flightloop_runtime::machine::Machine::probe();
    let (choice, name) = match choice {
        "monotonic" => (clock::TimeBaseChoice::Monotonic, "monotonic"),
        _ => (clock::TimeBaseChoice::Auto, "auto"),
    };
    let tb = clock::for_run(choice, false, &m.counter_flags, m.clocksource.as_deref());
    // Before any thread or peer: the peers read it at their start.
    std::env::set_var(clock::ENV, clock::env_value());
    let _ = TIME_BASE.set(tb.describe());
    let _ = TIME_BASE_CHOICE.set(name);
}

static TIME_BASE: std::sync::OnceLock<String> = std::sync::OnceLock::new();
static TIME_BASE_CHOICE: std::sync::OnceLock<&'static str> = std::sync::OnceLock::new();

/// `bench --time-base` (`auto` unless given): the runs a benchmark starts take it as their
/// `[run] time_base`.
pub fn time_base_choice() -> &'static str {
    TIME_BASE_CHOICE.get().copied().unwrap_or("auto")
}

/// This machine.
pub fn machine() -> Machine {
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .unwrap_or_default()
        .trim()
        .to_string();
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .unwrap_or_default()
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .unwrap_or("")
        .trim()
        .to_string();
    Machine {
        kernel,
        cpus: flightloop_runtime::rt::cpu_count(),
        model,
        time_base: TIME_BASE
            .get()
            .cloned()
            .unwrap_or_else(|| "CLOCK_MONOTONIC (the bench's default)".into()),
    }
}

/// The markdown table of `series`: merged percentiles and the p50 of each repeat [us].
pub fn series_table(first_column: &str, series: &[Series]) -> String {
    use std::fmt::Write as _;
    let mut t = format!(
        "| {first_column} | p50 us | p90 us | p99 us | p99.9 us | max us | p50 per repeat us |\n|---|---|---|---|---|---|---|\n"
    );
    for s in series {
        let per: Vec<String> = s.repeats.iter().map(|p| us(p.p50)).collect();
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {} | {} | {} |",
            s.name,
            us(s.all.p50),
            us(s.all.p90),
            us(s.all.p99),
            us(s.all.p999),
            us(s.all.max),
            per.join(", ")
        );
    }
    t
}

/// Formats nanoseconds as microseconds with two decimals.
pub fn us(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1000.0)
}

/// Ratio a / b, NaN-safe for printing.
pub fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        f64::NAN
    } else {
        a as f64 / b as f64
    }
}

/// The ratio of two tools' figures over alternating blocks: per block pair ours / theirs,
/// then the median of those ratios and a distribution-free 95 % confidence interval of it
/// (order statistics of the sorted ratios: the k-th smallest and largest, k the largest
/// with P(Bin(n, 1/2) < k) <= 2.5 %). Drift of the host between blocks moves both members
/// of a pair together and cancels in their ratio; what it does not cancel widens the
/// interval instead of moving the estimate.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct PairedRatio {
    pub median: f64,
    pub lo: f64,
    pub hi: f64,
    /// Block pairs.
    pub n: usize,
}

impl PairedRatio {
    /// From the blocks' figures of the two tools, in block order.
    pub fn of(ours: &[f64], theirs: &[f64]) -> Option<PairedRatio> {
        let mut r: Vec<f64> = ours
            .iter()
            .zip(theirs)
            .filter(|(_, t)| **t > 0.0)
            .map(|(o, t)| o / t)
            .collect();
        let n = r.len();
        if n == 0 {
            return None;
        }
        r.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 {
            r[n / 2]
        } else {
            0.5 * (r[n / 2 - 1] + r[n / 2])
        };
        // P(Bin(n, 1/2) <= j), accumulated.
        let mut k = 0;
        let mut cdf = 0.0;
        let mut pmf = 0.5f64.powi(n as i32);
        for j in 0..n {
            cdf += pmf;
            if cdf > 0.025 {
                break;
            }
            k = j + 1;
            pmf *= (n - j) as f64 / (j + 1) as f64;
        }
        // k = 0 (too few pairs for 95 %): the interval is the whole range.
        let (lo, hi) = if k == 0 {
            (r[0], r[n - 1])
        } else {
            (r[k - 1], r[n - k])
        };
        Some(PairedRatio { median, lo, hi, n })
    }

    /// The verdict against a goal of at most `goal`: met when the whole interval is below it,
    /// missed when the whole interval is above it, open otherwise.
    pub fn verdict(&self, goal: f64) -> &'static str {
        if self.hi <= goal {
            "met"
        } else if self.lo > goal {
            "missed"
        } else {
            "open (the interval spans the goal)"
        }
    }
}

/// A CPU and memory hog on every core but the ones given, as OSADL loads its latency
/// farm: each thread spins on arithmetic and writes through a 32 MiB buffer (cache and
/// memory bandwidth pressure). Runs until dropped.
pub struct Load {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Load {
    pub fn start(spare: &[usize]) -> Load {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let cpus = flightloop_runtime::rt::cpu_count();
        let threads = (0..cpus)
            .filter(|c| !spare.contains(c))
            .map(|c| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let _ = core_affinity::set_for_current(core_affinity::CoreId { id: c });
                    let mut buf = vec![0u64; 4 << 20];
                    let mut x = 1u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        for (i, b) in buf.iter_mut().enumerate().step_by(8) {
                            x = x.wrapping_mul(6364136223846793005).wrapping_add(i as u64);
                            *b = x;
                        }
                    }
                    std::hint::black_box(&buf);
                })
            })
            .collect();
        Load { stop, threads }
    }

    /// Hog threads running.
    pub fn threads(&self) -> usize {
        self.threads.len()
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod paired_tests {
    use super::*;

    #[test]
    fn the_interval_is_the_order_statistics_of_the_binomial() {
        // 20 pairs: P(Bin(20, 1/2) <= 5) = 0.0207, <= 6 = 0.0577: the 6th smallest and the
        // 6th largest (95.9 % coverage).
        let ours: Vec<f64> = (1..=20).map(|i| i as f64).collect();
        let theirs = vec![10.0; 20];
        let r = PairedRatio::of(&ours, &theirs).unwrap();
        assert_eq!(r.n, 20);
        assert!((r.median - 1.05).abs() < 1e-12);
        assert!(
            (r.lo - 0.6).abs() < 1e-12 && (r.hi - 1.5).abs() < 1e-12,
            "{r:?}"
        );
        assert_eq!(r.verdict(1.1), "open (the interval spans the goal)");
        assert_eq!(
            PairedRatio::of(&[1.0; 20], &[1.0; 20])
                .unwrap()
                .verdict(1.1),
            "met"
        );
        assert_eq!(
            PairedRatio::of(&[2.0; 20], &[1.0; 20])
                .unwrap()
                .verdict(1.1),
            "missed"
        );
        // 5 pairs: P(Bin(5, 1/2) = 0) = 0.031 > 2.5 %: no 95 % interval inside the range.
        let r = PairedRatio::of(&[1.0, 2.0, 3.0, 4.0, 5.0], &[1.0; 5]).unwrap();
        assert_eq!((r.lo, r.median, r.hi), (1.0, 3.0, 5.0));
        // 6 pairs: P(Bin(6, 1/2) = 0) = 0.016: the smallest and the largest.
        let r = PairedRatio::of(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[1.0; 6]).unwrap();
        assert_eq!((r.lo, r.hi), (1.0, 6.0));
        // A zero baseline is left out; none at all gives nothing.
        assert_eq!(PairedRatio::of(&[1.0, 2.0], &[0.0, 1.0]).unwrap().n, 1);
        assert!(PairedRatio::of(&[], &[]).is_none());
    }
}

#[cfg(test)]
mod out_tests {
    #[test]
    fn an_out_that_cannot_be_written_is_refused_before_the_benchmark() {
        let dir = std::env::temp_dir().join(format!("fl-bench-out-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("a-file");
        std::fs::write(&file, "x").unwrap();
        assert!(super::writable_out(&dir.join("bench.json")).is_ok());
        assert!(super::writable_out(std::path::Path::new("bench.json")).is_ok());
        let e = super::writable_out(&dir).unwrap_err().to_string();
        assert!(e.contains("a directory; give a file name"), "{e}");
        let e = super::writable_out(&file.join("bench.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("is not a directory"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
