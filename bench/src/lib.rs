//! flightloop-bench: the loop-set benchmarks, each measured against a baseline in the same run.
//!
//! - `ipc`: two pinned processes ping-pong a sample through the flightloop bus, alternated
//!   (A B C A B C ...) with the same ping-pong written directly on iceoryx2 (the baseline) and
//!   over a Unix-domain socket (what a user would otherwise pick).
//! - `wakeup`: the executive's wake-up lateness at 1 kHz on one core at FIFO 80, alternated
//!   with cyclictest at the same settings when it is installed.
//!
//! Each prints a table and writes JSON. Criterion micro-benchmarks live in `benches/`.

pub mod compare;
pub mod e2e;
pub mod faults;
pub mod ipc;
pub mod laws;
pub mod plot;
pub mod scale;
pub mod wakeup;

use clap::Subcommand;
use flightloop_runtime::stats::Percentiles;
use serde::Serialize;
use std::path::PathBuf;

/// `flightloop bench ...`
#[derive(Subcommand, Debug, Clone)]
pub enum BenchCmd {
    /// Round-trip latency: flightloop bus vs raw iceoryx2 vs a Unix-domain socket.
    Ipc {
        /// Round trips per repeat and transport.
        #[arg(long, default_value_t = 20_000)]
        samples: usize,
        /// Repeats (each runs every transport once, interleaved).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Where the JSON goes.
        #[arg(long, default_value = "bench-ipc.json")]
        out: PathBuf,
    },
    /// Wake-up lateness of the executive vs cyclictest.
    Wakeup {
        /// Releases per repeat and tool.
        #[arg(long, default_value_t = 10_000)]
        loops: u64,
        /// Repeats (interleaved).
        #[arg(long, default_value_t = 2)]
        repeats: usize,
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
        /// p50, p90, p99, p999, max or mean.
        #[arg(long, default_value = "p50")]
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
        /// bus, iceoryx2 or uds.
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
pub fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    match cmd {
        BenchCmd::Ipc {
            samples,
            repeats,
            out,
        } => ipc::run(samples, repeats, &out),
        BenchCmd::Wakeup {
            loops,
            repeats,
            core,
            priority,
            out,
        } => wakeup::run(loops, repeats, core, priority, &out),
        BenchCmd::E2e {
            seconds,
            repeats,
            out,
        } => e2e::run(seconds, repeats, &out),
        BenchCmd::Scale {
            seconds,
            work_us,
            out,
        } => scale::run(seconds, work_us, &out),
        BenchCmd::Faults {
            repeats,
            kills,
            injections,
            out,
        } => faults::run(repeats, kills, injections, &out),
        BenchCmd::Laws { criterion_dir, out } => laws::run(&criterion_dir, &out),
        BenchCmd::All { dir } => {
            std::fs::create_dir_all(&dir)?;
            ipc::run(20_000, 3, &dir.join("bench-ipc.json"))?;
            wakeup::run(10_000, 2, 1, 80, &dir.join("bench-wakeup.json"))?;
            e2e::run(10.0, 2, &dir.join("bench-e2e.json"))?;
            scale::run(5.0, 10, &dir.join("bench-scale.json"))?;
            faults::run(3, 20, 10, &dir.join("bench-faults.json"))?;
            laws::run(
                std::path::Path::new("target/criterion"),
                &dir.join("bench-laws.json"),
            )
        }
        BenchCmd::Compare {
            old,
            new,
            percentile,
            threshold,
        } => {
            let read = |p: &PathBuf| -> anyhow::Result<serde_json::Value> {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
                serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
            };
            let v = compare::compare(&read(&old)?, &read(&new)?, &percentile, threshold)
                .map_err(anyhow::Error::msg)?;
            print!("{}", compare::render(&v, &percentile));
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
    }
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

/// Machine facts written into every benchmark JSON.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub kernel: String,
    pub cpus: usize,
    pub model: String,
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
