//! The flightloop command line, for the `flightloop` binary and for a user's own: `main`
//! takes the registry of loop kinds, so a crate that adds kinds gets every command (`run`,
//! `sim`, `check`, `bench`, `inject`, ...) with them, in its own executable
//! (docs/own-loop.md). Loop processes are that executable started again, so they know the same
//! kinds.

use crate::registry::{self, Registry};
use crate::{checks, design_cli, inject, plant_cli, plots, probe};
use flightloop_loops::design::json::Command;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use flightloop_runtime::config::{self, Resolved};
use flightloop_runtime::node::{self, NodeSpec};
use flightloop_runtime::{bus, report, rt, sched, supervisor};
use std::path::PathBuf;

use crate::args::DEFAULT_CONFIG;

#[derive(Parser)]
#[command(
    name = "flightloop",
    version,
    about = "Hard-rate flight-control loop sets on Linux, with timing evidence"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// `flightloop run`.
#[derive(clap::Args)]
struct RunArgs {
    /// The loop-set TOML file.
    config: Option<PathBuf>,
    /// Override run.duration_s: seconds, or with a unit (90, 90s, 500ms).
    #[arg(long, value_parser = crate::args::seconds)]
    duration: Option<f64>,
    /// Fail when a real-time request (pinning, FIFO, mlockall, ...) is refused.
    #[arg(long)]
    require_rt: bool,
    /// Run in simulated time, as fast as the machine allows (deterministic).
    #[arg(long)]
    lockstep: bool,
    /// Where run directories are created.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Print the report as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Add the [[fault]] tables of these files (e.g. configs/faults/loss.toml).
    #[arg(long)]
    faults: Vec<PathBuf>,
    /// Do not record run.mcap (run.mcap = false).
    #[arg(long)]
    no_mcap: bool,
    /// Start the loops of this host of the set (`[[loop]] host`; default main); the topics
    /// that cross hosts go through this host's Zenoh bridge.
    #[arg(long)]
    host: Option<String>,
    /// Serve the run live to Foxglove on ADDR (default 127.0.0.1:8765; sets `[foxglove]
    /// listen`, adding the table): open ws://ADDR in Foxglove's app.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    foxglove: Option<String>,
}

#[derive(clap::Args)]
struct SimArgs {
    /// The loop-set TOML file (default: the embedded set).
    config: Option<PathBuf>,
    /// Override run.duration_s: seconds, or with a unit (90, 90s, 500ms).
    #[arg(long, value_parser = crate::args::seconds)]
    duration: Option<f64>,
    /// Where run directories are created.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Print the report as JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Add the [[fault]] tables of these files (e.g. configs/faults/loss.toml).
    #[arg(long)]
    faults: Vec<PathBuf>,
    /// Draw no PNG plots (campaigns' runs, which keep only their summaries, pass it).
    #[arg(long)]
    no_plots: bool,
}

#[derive(clap::Args)]
struct CheckArgs {
    /// The loop-set TOML file (default: the embedded set).
    config: Option<PathBuf>,
    /// Take the execution times from this run directory (default: the newest run of the
    /// same loop set under --runs-dir).
    #[arg(long)]
    from: Option<PathBuf>,
    /// Measure them now, in a realtime calibration run this long (seconds, or 10s, 500ms).
    #[arg(long, value_parser = crate::args::seconds)]
    calibrate: Option<f64>,
    /// Which measured value stands for the worst case: p99, p99.9 or max (on a shared VM
    /// p99.9 and max are host stalls of milliseconds, not the loops' own demand).
    #[arg(long, default_value = "p99",
          value_parser = clap::builder::PossibleValuesParser::new(crate::args::WORST_CASES))]
    percentile: String,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
}

#[derive(clap::Args)]
struct DoctorArgs {
    /// The loop-set TOML file whose pinned cores to check (default: the embedded set).
    config: Option<PathBuf>,
    /// Print the facts as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct KindsArgs {
    /// Print the reference as Markdown (what docs/kinds.md holds).
    #[arg(long)]
    markdown: bool,
}

#[derive(clap::Args)]
struct ReportArgs {
    run_dir: PathBuf,
    #[arg(long)]
    json: bool,
    /// Rebuild from the loops' files even when report.json exists.
    #[arg(long)]
    rebuild: bool,
}

#[derive(clap::Args)]
struct NodeArgs {
    name: String,
    #[arg(long)]
    run: PathBuf,
    #[arg(long)]
    epoch_ns: u64,
    #[arg(long)]
    end_ns: u64,
}

#[derive(clap::Args)]
struct EchoArgs {
    /// The topic (e.g. state, cmd/actuators).
    topic: String,
    /// The run directory (default: the newest run in progress under --runs-dir).
    #[arg(long)]
    run: Option<PathBuf>,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Only this field (e.g. position_ned).
    #[arg(long)]
    field: Option<String>,
    /// Stop after this many samples (1 or more).
    #[arg(long, default_value_t = 10, value_parser = crate::args::count)]
    count: usize,
    /// Stop after this long at most (seconds, or with a unit).
    #[arg(long, default_value = "10", value_parser = crate::args::period)]
    timeout: f64,
    /// One JSON object per sample.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct HzArgs {
    topic: String,
    #[arg(long)]
    run: Option<PathBuf>,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// How long to listen (seconds, or with a unit).
    #[arg(long, default_value = "2", value_parser = crate::args::period)]
    window: f64,
    /// Stop after this many samples (1 or more; default: the window decides).
    #[arg(long, default_value_t = usize::MAX, value_parser = crate::args::count)]
    count: usize,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct TopArgs {
    #[arg(long, conflicts_with = "zenoh")]
    run: Option<PathBuf>,
    /// Connect to this Zenoh endpoint (a host's bridge, e.g. tcp/127.0.0.1:7447) and show
    /// every vehicle's state there (`[zenoh] export = ["state"]`).
    #[arg(long, value_name = "ENDPOINT")]
    zenoh: Option<String>,
    /// With --zenoh: the first table waits (up to 5 s) until these vehicles are seen.
    #[arg(long = "vehicle", requires = "zenoh")]
    vehicles: Vec<String>,
    /// With --zenoh over TLS: the loop set's config, whose `[zenoh.tls]` gives the CA
    /// and the monitor's certificate and key (with --as).
    #[arg(long, requires_all = ["zenoh", "monitor"], value_name = "FILE")]
    config: Option<PathBuf>,
    /// With --config: connect as this monitor of `[zenoh.tls.monitors]` (it may read
    /// what the hosts export, and write nothing).
    #[arg(long = "as", requires = "config", value_name = "MONITOR")]
    monitor: Option<String>,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Refresh period (seconds, or with a unit).
    #[arg(long, default_value = "0.5", value_parser = crate::args::period)]
    period: f64,
    /// One table (or one JSON array with --json) and exit.
    #[arg(long)]
    once: bool,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct HogArgs {
    #[arg(long)]
    core: usize,
    #[arg(long)]
    priority: i32,
    #[arg(long)]
    seconds: f64,
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// The run directory.
    run: PathBuf,
    /// The loop to replay.
    #[arg(long = "loop")]
    loop_name: String,
    /// Replay with this loop set instead of the run's (e.g. a retuned gain).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Which process of the loop (default: the first; a restart makes another).
    #[arg(long)]
    pid: Option<u32>,
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a loop set (default: the embedded quadrotor mission) and report its timing.
    Run(RunArgs),
    /// Run a loop set in one thread, in simulated time, as fast as it goes: every loop
    /// stepped in the order of its ticks (same laws, ports, checks, faults and files as
    /// `run --lockstep`, the same trajectory, bit for bit), with no handshakes.
    Sim(SimArgs),
    /// Validate a loop set without running it.
    /// Validate a loop set and check that it can be scheduled: per-core utilisation and a
    /// response-time analysis from measured execution times.
    Check(CheckArgs),
    /// List the registered loop kinds, their ports and their parameters (type, range, unit,
    /// default).
    Kinds(KindsArgs),
    /// What this machine does to real-time loops, with advice: preemption model, isolated
    /// cores, RT throttling, frequency governor and idle states, transparent huge pages,
    /// swap, virtualisation, this user's memlock and rtprio limits, /dev/cpu_dma_latency;
    /// and, for a loop set, what shares the cores it pins (SMT siblings, device interrupts).
    Doctor(DoctorArgs),
    /// Re-render the report of a run directory; when the run has none (its supervisor was
    /// killed), rebuild it from what the loops left, marked as recovered.
    Report(ReportArgs),
    /// Run one loop of a run (spawned by `run`; not for direct use).
    #[command(hide = true)]
    Node(NodeArgs),
    /// Step one loop of a recorded run again on what it read there and compare its outputs
    /// with the recorded ones (needs the run's run.mcap and read traces).
    Replay(ReplayArgs),
    /// A running loop set's live parameters: list, get, set (LOOP.NAME).
    Param {
        #[command(subcommand)]
        which: crate::param_cli::ParamCmd,
    },
    /// Record a run's topics into its run.mcap (spawned by `run`; not for direct use).
    #[command(hide = true)]
    Record {
        #[arg(long)]
        run: PathBuf,
    },
    /// Bridge a run to MAVLink ground stations (spawned by `run` for `[mavlink]`; not for
    /// direct use).
    #[command(hide = true, name = "mavlink-bridge")]
    MavlinkBridge {
        #[arg(long)]
        run: PathBuf,
        /// The bridge of `[mavlink.vehicles.<NAME>]` (default: the table's own vehicle).
        #[arg(long)]
        vehicle: Option<String>,
    },
    /// Bridge this host's topics to the other hosts of the set over Zenoh (spawned by `run`
    /// for `[zenoh]`; not for direct use).
    #[command(hide = true, name = "zenoh-bridge")]
    ZenohBridge {
        #[arg(long)]
        run: PathBuf,
        #[arg(long)]
        host: String,
    },
    /// Serve a run live to Foxglove (spawned by `run` for `[foxglove]` or `--foxglove`; not
    /// for direct use).
    #[command(hide = true, name = "foxglove-serve")]
    FoxgloveServe {
        #[arg(long)]
        run: PathBuf,
    },
    /// Zenoh's own one-way latency on a link (half the round trip of a ping-pong between two
    /// Zenoh peers, TCP or QUIC, express publishers): the baseline of the bridge's latency
    /// (bench/zenoh_vs_own.sh).
    #[command(name = "zenoh-pingpong")]
    ZenohPingpong(PingpongArgs),
    /// flightloop's plant as PX4 SITL's simulator (TCP 4560, HIL_SENSOR / HIL_GPS out,
    /// HIL_ACTUATOR_CONTROLS in, PX4's lockstep or real time).
    #[command(name = "px4-sim")]
    #[cfg(feature = "mavlink")]
    Px4Sim(crate::px4sim::Px4SimArgs),
    /// The plant library: state derivatives, forces and moments.
    Plant {
        #[command(subcommand)]
        which: plant_cli::PlantCmd,
    },
    /// Trim a vehicle: straight and level, climb, or a helical turn (hover for a quadrotor).
    Trim(plant_cli::TrimArgs),
    /// Linearise a vehicle at a trim: A, B, B_w, longitudinal and lateral models, modes, transfer functions.
    Linearize(plant_cli::TrimArgs),
    /// Mode analysis of a given A matrix (JSON nested arrays, or a file holding them).
    Modes {
        #[arg(long)]
        a: String,
        #[arg(long)]
        json: bool,
    },
    /// The control design toolkit (chapter 1.3) on JSON input.
    #[command(after_help = design_cli::EXAMPLES)]
    Design {
        #[arg(value_parser = clap::builder::TypedValueParser::map(
            clap::builder::PossibleValuesParser::new(Command::NAMES),
            |n| Command::named(&n).expect("a possible value is a command"),
        ))]
        which: Command,
        /// The input JSON file, or - for standard input.
        #[arg(long, default_value = "-")]
        input: String,
        #[arg(long)]
        json: bool,
    },
    /// Many lockstep runs of a loop set with varied parameters, seeds and faults, and one
    /// verdict (`campaign FILE`, `campaign rerun DIR --index K`, `campaign merge`).
    Campaign(Box<crate::campaign::CampaignArgs>),
    /// Benchmarks: ipc, wakeup.
    Bench {
        /// What the benchmark's clock reads, in its own process and its peers: `auto` (the
        /// calibrated CPU counter where this machine qualifies, as a run's), `monotonic`.
        #[arg(long, default_value = "auto", value_parser = ["auto", "monotonic"])]
        time_base: String,
        #[command(subcommand)]
        which: crate::bench::BenchCmd,
    },
    /// Inject a fault into a run in progress, live: an armed fault of its config
    /// (--fault NAME), or a topic fault described with --topic, --kind and its options.
    Inject(Box<inject::InjectArgs>),
    /// Check a run in progress as a stray process would: each command topic must refuse a
    /// second publisher.
    Probe {
        /// The run directory (runs/<id>) of a run in progress.
        #[arg(long)]
        run: PathBuf,
    },
    /// Print the samples of a topic of a run in progress as they come: header and fields.
    Echo(EchoArgs),
    /// Rate, gaps and jitter of a topic of a run in progress, from the publishers' stamps.
    Hz(HzArgs),
    /// A live table of every loop of a run in progress (rate, lateness, response, misses,
    /// input faults, restarts) from the loops' 100 ms stats snapshots; with --zenoh, a
    /// ground station's table of every vehicle whose state a run puts on Zenoh.
    Top(TopArgs),
    /// A CPU hog for the `hog` fault (spawned by the supervisor; not for direct use).
    #[command(hide = true)]
    Hog(HogArgs),
    /// A benchmark's peer process (spawned by `bench`; not for direct use).
    #[command(hide = true)]
    BenchPeer {
        #[command(subcommand)]
        which: crate::bench::PeerCmd,
    },
}

/// The refusal of `what`, whose tool this executable was built without.
fn without(feature: &str, what: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{what} needs flightloop's {feature:?} feature, which this executable was built \
         without; enable it in the crate that builds the binary: flightloop = {{ ..., \
         features = [{feature:?}] }}"
    )
}

/// `run --foxglove ADDR`: the set's `[foxglove]` table serving at ADDR.
#[cfg(feature = "foxglove")]
fn serve_foxglove(set: &mut config::LoopSet, addr: &str, _: &str) -> Result<()> {
    crate::foxglove::config::served_at(set, addr);
    Ok(())
}

#[cfg(not(feature = "foxglove"))]
fn serve_foxglove(_: &mut config::LoopSet, _: &str, _: &str) -> Result<()> {
    Err(without("foxglove", "--foxglove"))
}

/// Whether this executable was built with flightloop's tool feature `feature`.
fn built_with(feature: &str) -> bool {
    (feature == "mavlink" && cfg!(feature = "mavlink"))
        || (feature == "zenoh" && cfg!(feature = "zenoh"))
        || (feature == "mcap" && cfg!(feature = "mcap"))
        || (feature == "foxglove" && cfg!(feature = "foxglove"))
}

/// Refuses a tool's table in loop set `name` when its tool is not `built` into this
/// executable, naming the table and the feature to enable.
fn tables_built(set: &config::LoopSet, name: &str, built: fn(&str) -> bool) -> Result<()> {
    for key in set.tools.keys() {
        let key = key.as_str();
        if flightloop_runtime::tool::FLIGHTLOOP_TOOLS.contains(&key) && !built(key) {
            return Err(without(key, &format!("{name}: its [{key}] table")));
        }
    }
    Ok(())
}

fn load(path: Option<&PathBuf>) -> Result<(Resolved, String)> {
    load_with_faults(path, &[])
}

/// Loads a loop set and adds the faults of each `--faults` file before validation.
fn load_with_faults(path: Option<&PathBuf>, faults: &[PathBuf]) -> Result<(Resolved, String)> {
    let (text, name) = match path {
        Some(p) => (
            std::fs::read_to_string(p)
                .with_context(|| format!("cannot read the loop set {}", p.display()))?,
            p.display().to_string(),
        ),
        None => (
            DEFAULT_CONFIG.to_string(),
            "(embedded quadrotor.toml)".to_string(),
        ),
    };
    let mut set = config::parse(&text, Some(&name))?;
    tables_built(&set, &name, built_with)?;
    for f in faults {
        let text = std::fs::read_to_string(f)
            .with_context(|| format!("cannot read the fault file {}", f.display()))?;
        let ff: flightloop_runtime::fault::FaultFile = toml::from_str(&text)
            .with_context(|| format!("{}: not a fault file ([[fault]] tables)", f.display()))?;
        if ff.faults.is_empty() {
            bail!("{}: no [[fault]] table in it", f.display());
        }
        set.faults.extend(ff.faults);
    }
    let mut resolved = config::validate(set, &registry::infos(), rt::cpu_count(), Some(&name))?;
    if resolved.set.run.mcap && !cfg!(feature = "mcap") {
        eprintln!(
            "flightloop: run.mcap is not written: this executable was built without \
             flightloop's \"mcap\" feature (`[run] mcap = false` says so in the loop set)"
        );
        resolved.set.run.mcap = false;
    }
    Ok((resolved, name))
}

/// Builds every loop of `resolved` in this process against a throwaway bus (its own run id,
/// gone when this returns), so that what only a loop's builder can judge (an unknown or
/// ill-typed parameter, a design that fails, a radius below the bank limit) is reported for
/// every loop at once, by `check` and before `run` or `sim` starts any process.
fn preflight(resolved: &Resolved) -> Result<Vec<String>> {
    let run_id = format!("preflight-p{}", std::process::id());
    let mut errors = vec![];
    let mut built = vec![];
    for lp in &resolved.set.loops {
        let Some((kind, build)) = registry::find(&lp.kind) else {
            continue; // validation refused unknown kinds already
        };
        let bus = bus::Bus::new(&run_id, &lp.name)
            .with_context(|| format!("loop {:?}: cannot set up its preflight", lp.name))?;
        let mut ctx = node::NodeContext::new(&bus, resolved, lp, &kind);
        match ctx.known_params().and_then(|()| build(&mut ctx)) {
            Ok(law) => built.push(checks::BuiltLoop {
                name: lp.name.clone(),
                rate_hz: lp.rate_hz,
                bandwidths: law.bandwidths(),
                warnings: law.design_warnings(),
            }),
            Err(e) => errors.push(e.to_string().trim_end().to_string()),
        }
    }
    if !errors.is_empty() {
        bail!("invalid loop set:\n  {}", errors.join("\n  "));
    }
    Ok(checks::design_checks(resolved, &built))
}

/// `flightloop run`: the loop set checked, run by the supervisor, its report printed.
fn run_cmd(args: RunArgs) -> Result<()> {
    let RunArgs {
        config,
        duration,
        require_rt,
        lockstep,
        runs_dir,
        json,
        faults,
        no_mcap,
        host,
        foxglove,
    } = args;
    let (mut resolved, name) = load_with_faults(config.as_ref(), &faults)?;
    resolved.set.run.mcap &= !no_mcap;
    if (lockstep && !resolved.set.run.lockstep) || foxglove.is_some() {
        // Re-validate: lockstep changes topic depths and needs a master at the base rate;
        // `--foxglove` adds a table its tool checks (and, built without it, refuses).
        let mut set = resolved.set.clone();
        set.run.lockstep |= lockstep;
        if let Some(addr) = &foxglove {
            serve_foxglove(&mut set, addr, &name)?;
        }
        resolved = config::validate(set, &registry::infos(), rt::cpu_count(), Some(&name))?;
    }
    if let Some(d) = duration {
        config::check_duration(d).map_err(|e| anyhow::anyhow!("--duration: {e}"))?;
        resolved.set.run.duration_s = d;
    }
    resolved.set.run.require_rt |= require_rt;
    let design_checks = preflight(&resolved)?;
    let odd = config::warnings(&resolved.set);
    if !json {
        for c in &design_checks {
            eprintln!("flightloop: design check: {c}");
        }
    }
    for w in &odd {
        eprintln!("flightloop: warning: {w}");
    }
    let opts = supervisor::RunOptions {
        exe: std::env::current_exe().context("cannot find the flightloop executable")?,
        runs_root: runs_dir,
        config_text: toml::to_string(&resolved.set)
            .context("cannot serialise the resolved config")?,
        verbose: !json,
        outcomes: registry::installed().outcomes(),
    };
    // Split over hosts: the run directory keeps the whole set (the loops and the bridge read
    // it); this supervisor starts its own host's loops.
    let hosts = flightloop_runtime::split::hosts(&resolved.set);
    if host.is_some() || hosts.len() > 1 {
        let h = host
            .as_deref()
            .unwrap_or(flightloop_runtime::hosts::MAIN_HOST);
        resolved = flightloop_runtime::split::on_host(&resolved, h).map_err(anyhow::Error::msg)?;
    }
    if !resolved.set.run.lockstep && !json {
        warn_if_unschedulable(&resolved, &opts.runs_root);
    }
    let (run_dir, mut rep) = supervisor::run(&resolved, &opts)?;
    rep.design_checks = design_checks;
    rep.notes.extend(odd);
    add_plots(&run_dir, &resolved, &mut rep)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        println!("{}", report::render_markdown(&rep));
        println!("run directory: {}", run_dir.display());
    }
    if rep.process_events.iter().any(|e| e.failure) {
        std::process::exit(1);
    }
    Ok(())
}

/// The check on the last measured run of this set, before running it again: a warning when
/// its execution times cannot be scheduled as configured.
fn warn_if_unschedulable(resolved: &Resolved, runs_root: &std::path::Path) {
    let Some(dir) = latest_run(runs_root, &resolved.set.run.name) else {
        return;
    };
    if let Ok(prev) = report::read(&dir) {
        let (a, _) = schedulability(resolved, &prev, sched::Pick::P99);
        if !a.schedulable {
            eprintln!(
                "flightloop: warning: with the execution times of {} this loop set cannot be scheduled (flightloop check for details)",
                dir.display()
            );
        }
    }
}

/// `flightloop sim`: every loop of the lockstep set `resolved` in this thread
/// (`node::executor`), its files in a new run directory under `runs_dir`, and its report.
fn sim(
    resolved: &Resolved,
    runs_dir: &std::path::Path,
    design_checks: Vec<String>,
    plots: bool,
) -> Result<report::Report> {
    let run_dir = supervisor::create_run_dir(runs_dir)?;
    std::fs::write(
        run_dir.join(flightloop_runtime::run_dir::CONFIG),
        toml::to_string(&resolved.set)?,
    )?;
    let run_id = supervisor::run_id_of(&run_dir);
    let epoch_ns = flightloop_runtime::clock::now_ns() + resolved.set.run.startup_ms * 1_000_000;
    let mut loops = vec![];
    let mut specs = vec![];
    for lp in &resolved.set.loops {
        loops
            .push(registry::find(&lp.kind).with_context(|| format!("unknown kind {:?}", lp.kind))?);
        specs.push(NodeSpec {
            run_dir: run_dir.clone(),
            run_id: run_id.clone(),
            loop_name: lp.name.clone(),
            epoch_ns,
            end_ns: u64::MAX / 4,
        });
    }
    // Every loop in this thread, stepped in the order of simulated time (node::executor).
    let mut events = vec![];
    let mut pace = None;
    match node::executor::run_set(resolved, &loops, &specs) {
        Ok(r) => pace = Some((r.ticks, r.ticks_s)),
        Err(e) => {
            eprintln!("flightloop: {e}");
            events.push(supervisor::ProcessEvent {
                loop_name: e.loop_name.clone(),
                pid: std::process::id(),
                t_s: 0.0,
                what: e.to_string(),
                failure: true,
                lost: None,
            });
        }
    }
    bus::cleanup_dead_nodes();
    let _ = std::fs::remove_file(run_dir.join(flightloop_runtime::run_dir::LOCKSTEP_BELLS));
    let mut rep = report::build(&run_dir, resolved, &events, false, epoch_ns)?;
    if let Some(measure) = registry::installed().outcomes() {
        measure(&run_dir, resolved, &mut rep);
    }
    rep.design_checks = design_checks;
    if let Some((ticks, secs)) = pace {
        rep.notes.push(format!(
            "sim: {ticks} ticks of {} Hz in {secs:.3} s of wall time in one thread ({:.0} ticks/s, {:.0}x real time), set-up and files aside",
            resolved.set.run.base_rate_hz,
            ticks as f64 / secs.max(1e-9),
            ticks as f64 / resolved.set.run.base_rate_hz as f64 / secs.max(1e-9)
        ));
    }
    match plots {
        true => add_plots(&run_dir, resolved, &mut rep)?,
        false => {
            rep.notes.push("plots not drawn (--no-plots)".into());
            report::write(&run_dir, &rep)?;
        }
    }
    Ok(rep)
}

/// The newest run directory under `runs` whose report is of loop set `name` (realtime).
fn latest_run(runs: &std::path::Path, name: &str) -> Option<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(runs)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join(flightloop_runtime::run_dir::REPORT_JSON).exists())
        .collect();
    dirs.sort();
    dirs.into_iter().rev().find(|d| {
        report::read(d).is_ok_and(|r| r.name == name && !r.lockstep && !r.loops.is_empty())
    })
}

fn schedulability(
    resolved: &Resolved,
    measured: &report::Report,
    pick: sched::Pick,
) -> (sched::Analysis, Vec<String>) {
    let (tasks, missing) = sched::tasks_from(resolved, &report::measured(&measured.loops), pick);
    (sched::analyse(&tasks, pick.percentile()), missing)
}

/// Draws the run's plots, lists its files in the report and rewrites report.json / .md.
fn add_plots(
    run_dir: &std::path::Path,
    resolved: &Resolved,
    rep: &mut report::Report,
) -> Result<()> {
    use flightloop_runtime::run_dir::{LEDGER, LOG, TRAJECTORY};
    for f in [TRAJECTORY, LOG, LEDGER] {
        if run_dir.join(f).exists() {
            rep.files.push(f.to_string());
        }
    }
    match plots::write_all(run_dir, resolved) {
        Ok(files) => rep.files.extend(
            files
                .iter()
                .filter_map(|p| p.file_name())
                .map(|f| f.to_string_lossy().into_owned()),
        ),
        Err(e) => rep.notes.push(format!("plots not drawn: {e}")),
    }
    report::write(run_dir, rep)?;
    Ok(())
}

/// Runs the command line with the kinds of `registry` and exits with its status: 0, 1 for a
/// verdict that failed (a run that missed deadlines, a check that found problems), 2 for an
/// error. The binary should run on `flightloop_runtime::alloc::RtAllocator` (declare it as
/// its `#[global_allocator]`), or the release phase's allocation counts are not measured; a
/// warning says so.
pub fn main(registry: Registry) -> ! {
    registry.install();
    // The time base this process's supervisor calibrated, before anything reads the clock.
    if let Err(e) = flightloop_runtime::clock::adopt_env() {
        eprintln!("flightloop: warning: {e}");
    }
    if !flightloop_runtime::alloc::is_global_allocator() {
        eprintln!(
            "flightloop: warning: this binary does not run on flightloop_runtime::alloc::RtAllocator, so heap allocations in releases are not counted (heap_allocs_in_releases reads 0); add `#[global_allocator] static A: flightloop_runtime::alloc::RtAllocator = flightloop_runtime::alloc::RtAllocator;` to its main.rs"
        );
    }
    match real_main() {
        Ok(()) => std::process::exit(0),
        Err(e) => {
            eprintln!("flightloop: {e:#}");
            std::process::exit(2);
        }
    }
}

/// `flightloop zenoh-pingpong`.
#[derive(clap::Args, Debug, Clone)]
pub struct PingpongArgs {
    /// The pinger listens here (the ponger connects).
    #[arg(long, default_value = "tcp/127.0.0.1:17990")]
    pub endpoint: String,
    /// Round trips timed.
    #[arg(long, default_value_t = 5000, value_parser = crate::args::count)]
    pub samples: usize,
    /// Payload [bytes] (at least 8: the ping's number).
    #[arg(long, default_value_t = 200)]
    pub payload: usize,
    /// One ping every this long [us].
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// The result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Be the ponger of a pinger listening on this endpoint (started by the pinger).
    #[arg(long, hide = true)]
    pub pong: Option<String>,
    /// A QUIC or TLS link (`--endpoint quic/IP:PORT`) with mutual certificates: the CA's
    /// PEM file, as `[zenoh.tls] ca` (tests/fixtures/zenoh-tls has a test CA).
    #[arg(long, requires_all = ["cert", "key"])]
    pub ca: Option<String>,
    /// The certificate both ends present (PEM), signed by `--ca`.
    #[arg(long, requires = "ca")]
    pub cert: Option<String>,
    /// Its private key (PEM).
    #[arg(long, requires = "ca")]
    pub key: Option<String>,
}

/// `flightloop zenoh-pingpong`: Zenoh's own one-way latency (or, with `--pong`, its ponger).
#[cfg(feature = "zenoh")]
fn zenoh_pingpong(a: &PingpongArgs) -> Result<()> {
    use flightloop_zenoh::pingpong;
    let tls = match (&a.ca, &a.cert, &a.key) {
        (Some(ca), Some(cert), Some(key)) => Some(pingpong::Tls {
            ca: ca.clone(),
            cert: cert.clone(),
            key: key.clone(),
        }),
        _ => None,
    };
    if let Some(e) = &a.pong {
        return pingpong::pong(e, tls.as_ref());
    }
    let exe = std::env::current_exe()?;
    let period = std::time::Duration::from_micros(a.period_us.max(1));
    let r = pingpong::ping(
        &exe,
        &a.endpoint,
        tls.as_ref(),
        a.samples,
        a.payload,
        period,
    )?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "Zenoh's own one way on {} ({} B, {} round trips, {} lost): p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            r.endpoint, r.payload_bytes, r.samples, r.lost, r.one_way_us[0], r.one_way_us[1], r.one_way_us[2]
        );
    }
    Ok(())
}

fn real_main() -> Result<()> {
    bus::quiet_iceoryx2();
    let cli = Cli::parse();
    let networked = match &cli.cmd {
        Cmd::MavlinkBridge { .. }
        | Cmd::ZenohBridge { .. }
        | Cmd::ZenohPingpong(_)
        | Cmd::FoxgloveServe { .. } => true,
        #[cfg(feature = "mavlink")]
        Cmd::Px4Sim(_) => true,
        Cmd::Top(a) => a.zenoh.is_some(),
        _ => false,
    };
    if !matches!(cli.cmd, Cmd::Run(_) | Cmd::Sim(_) | Cmd::Node(_)) && !networked {
        // A command that only prints ends quietly when its reader goes away (`flightloop kinds
        // | head`), as Unix tools do, instead of panicking on the broken pipe. A run keeps the
        // default of ignoring SIGPIPE: it must stop its loops and write its report. So do the
        // processes that talk to peers over sockets: a peer that goes away mid-write (a TLS
        // handshake refused, a ground station closed) is an error they handle, not their end.
        // SAFETY: resetting a signal's disposition at start-up, before any thread exists.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    match cli.cmd {
        Cmd::Run(args) => run_cmd(args)?,
        Cmd::Sim(a) => sim_cmd(a)?,
        Cmd::Check(a) => check_cmd(a)?,
        Cmd::Doctor(a) => doctor_cmd(a)?,
        Cmd::Kinds(a) => kinds_cmd(a)?,
        Cmd::Report(a) => report_cmd(a)?,
        Cmd::Node(a) => node_cmd(a)?,
        #[cfg(feature = "mcap")]
        Cmd::Record { run } => crate::recorder::record(&run)?,
        #[cfg(not(feature = "mcap"))]
        Cmd::Record { .. } => return Err(without("mcap", "the recorder")),
        #[cfg(feature = "mavlink")]
        Cmd::MavlinkBridge { run, vehicle } => crate::mavbridge::bridge(&run, vehicle.as_deref())?,
        #[cfg(not(feature = "mavlink"))]
        Cmd::MavlinkBridge { .. } => return Err(without("mavlink", "the MAVLink bridge")),
        #[cfg(feature = "foxglove")]
        Cmd::FoxgloveServe { run } => crate::foxglove::serve::serve(&run)?,
        #[cfg(not(feature = "foxglove"))]
        Cmd::FoxgloveServe { .. } => return Err(without("foxglove", "the Foxglove server")),
        #[cfg(feature = "zenoh")]
        Cmd::ZenohBridge { run, host } => crate::zenohbridge::bridge(&run, &host)?,
        #[cfg(not(feature = "zenoh"))]
        Cmd::ZenohBridge { .. } => return Err(without("zenoh", "the Zenoh bridge")),
        #[cfg(feature = "zenoh")]
        Cmd::ZenohPingpong(a) => zenoh_pingpong(&a)?,
        #[cfg(not(feature = "zenoh"))]
        Cmd::ZenohPingpong(_) => return Err(without("zenoh", "the Zenoh ping-pong")),
        #[cfg(feature = "mavlink")]
        Cmd::Px4Sim(a) => crate::px4sim::main(&a)?,
        Cmd::Param { which } => crate::param_cli::main(which)?,
        #[cfg(feature = "mcap")]
        Cmd::Replay(a) => replay_cmd(a)?,
        #[cfg(not(feature = "mcap"))]
        Cmd::Replay(_) => return Err(without("mcap", "replay (of run.mcap)")),
        Cmd::Plant { which } => plant_cli::plant(which)?,
        Cmd::Trim(a) => plant_cli::trim_cmd(a)?,
        Cmd::Linearize(a) => plant_cli::linearize_cmd(a)?,
        Cmd::Modes { a, json } => plant_cli::modes_cmd(&a, json)?,
        Cmd::Design { which, input, json } => design_cli::run(which, &input, json)?,
        Cmd::Campaign(a) => crate::campaign::main(&a)?,
        Cmd::Bench { which, time_base } => {
            crate::bench::take_time_base(&time_base);
            crate::bench::run(which)?
        }
        Cmd::BenchPeer { which } => crate::bench::peer(which)?,
        Cmd::Inject(args) => inject::inject(&args)?,
        Cmd::Probe { run } => probe::probe(&run)?,
        Cmd::Echo(a) => echo_cmd(a)?,
        Cmd::Hz(a) => hz_cmd(a)?,
        Cmd::Top(a) => top_cmd(a)?,
        Cmd::Hog(a) => hog_cmd(a)?,
    }
    Ok(())
}

fn sim_cmd(a: SimArgs) -> Result<()> {
    let SimArgs {
        config,
        duration,
        runs_dir,
        json,
        faults,
        no_plots,
    } = a;
    let (resolved, name) = load_with_faults(config.as_ref(), &faults)?;
    let mut set = resolved.set.clone();
    if let Some(d) = duration {
        config::check_duration(d).map_err(|e| anyhow::anyhow!("--duration: {e}"))?;
        set.run.duration_s = d;
    }
    // Simulated time needs no real-time settings: threads share the machine freely.
    set.run.lockstep = true;
    set.run.fifo = false;
    set.run.mlockall = false;
    set.run.cpu_dma_latency = false;
    set.run.require_rt = false;
    for l in set.loops.iter_mut() {
        l.core = None;
    }
    let resolved = config::validate(set, &registry::infos(), rt::cpu_count(), Some(&name))?;
    let design_checks = preflight(&resolved)?;
    let rep = sim(&resolved, &runs_dir, design_checks, !no_plots)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        println!("{}", report::render_markdown(&rep));
    }
    if rep.loops.iter().any(|l| l.exit != "end") {
        std::process::exit(1);
    }
    Ok(())
}

fn check_cmd(a: CheckArgs) -> Result<()> {
    let CheckArgs {
        config,
        from,
        calibrate,
        percentile,
        runs_dir,
    } = a;
    let (resolved, name) = load(config.as_ref())?;
    let design_checks = preflight(&resolved)?;
    let pick = sched::Pick::parse(&percentile).map_err(anyhow::Error::msg)?;
    println!("{name}: valid, {} loops", resolved.set.loops.len());
    if design_checks.is_empty() {
        println!("  design checks: every inner loop at least {}x faster than its outer loop, every loop below a tenth of its Nyquist frequency", checks::MIN_SEPARATION);
    }
    for c in &design_checks {
        println!("  design check: {c}");
    }
    for (t, topic) in &resolved.topics {
        println!(
            "  topic {t}: depth {}{}{}, published by {:?}, read by {:?}",
            topic.qos.depth,
            if topic.qos.command { ", command" } else { "" },
            if topic.qos.notify { ", notify" } else { "" },
            topic.publishers.iter().map(|p| &p.0).collect::<Vec<_>>(),
            topic.subscribers.iter().map(|p| &p.0).collect::<Vec<_>>()
        );
    }
    let measured = measured_run(&resolved, from, calibrate, &runs_dir)?;
    let Some(dir) = measured else {
        println!(
            "no measured execution times: no earlier realtime run of {:?} under {}; run it once, or give --from RUN_DIR or --calibrate SECONDS",
            resolved.set.run.name,
            runs_dir.display()
        );
        return Ok(());
    };
    let rep = report::read(&dir)?;
    if rep.lockstep {
        bail!(
            "--from {}: a lockstep run; its execution times are wall-clock costs of simulated releases sharing the machine, not real-time measurements: give a real-time run of this set or --calibrate SECONDS",
            dir.display()
        );
    }
    let (a, missing) = schedulability(&resolved, &rep, pick);
    println!("\nexecution times from {}", dir.display());
    println!("{}", sched::render(&a));
    if !missing.is_empty() {
        println!("no measurement for: {}", missing.join(", "));
    }
    if !a.schedulable {
        println!("NOT schedulable as configured.");
        let (tasks, _) = sched::tasks_from(&resolved, &report::measured(&rep.loops), pick);
        match sched::suggest(&tasks, rt::cpu_count()) {
            Some(s) => println!(
                "An assignment that meets every deadline: {}",
                s.iter()
                    .map(|(n, c)| format!("{n} -> core {c}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            None => println!(
                "No assignment of these loops to the {} cores meets every deadline: lower a rate or the work per release.",
                rt::cpu_count()
            ),
        }
        std::process::exit(1);
    }
    Ok(())
}

/// The run whose execution times `check` analyses: `--from`, a calibration run of
/// `--calibrate` seconds, or the newest real-time run of the same set.
fn measured_run(
    resolved: &Resolved,
    from: Option<PathBuf>,
    calibrate: Option<f64>,
    runs_dir: &std::path::Path,
) -> Result<Option<PathBuf>> {
    Ok(match (from, calibrate) {
        (Some(dir), _) => Some(dir),
        (None, Some(secs)) => {
            if !(secs.is_finite() && secs > 0.0) {
                bail!("--calibrate: {secs} is not a positive number of seconds");
            }
            let mut cal = resolved.clone();
            cal.set.run.duration_s = secs;
            cal.set.run.lockstep = false;
            let opts = supervisor::RunOptions {
                exe: std::env::current_exe()?,
                runs_root: runs_dir.join("calibration"),
                config_text: toml::to_string(&cal.set)?,
                verbose: true,
                outcomes: registry::installed().outcomes(),
            };
            Some(supervisor::run(&cal, &opts)?.0)
        }
        (None, None) => latest_run(runs_dir, &resolved.set.run.name),
    })
}

fn doctor_cmd(a: DoctorArgs) -> Result<()> {
    let DoctorArgs { config, json } = a;
    let (resolved, _) = load(config.as_ref())?;
    let m = flightloop_runtime::machine::Machine::probe();
    let cores = flightloop_runtime::machine::pinned_cores(&resolved);
    if json {
        println!("{}", serde_json::to_string_pretty(&m)?);
    } else {
        print!("{}", flightloop_runtime::machine::render(&m, &cores));
    }
    Ok(())
}

fn kinds_cmd(a: KindsArgs) -> Result<()> {
    let KindsArgs { markdown } = a;
    if markdown {
        print!("{}", registry::markdown());
    } else {
        for (k, _) in registry::kinds() {
            println!("{}: {}", k.name, k.description);
            for p in &k.inputs {
                println!(
                    "    input  {} (default topic {}, depth {}{})",
                    p.port,
                    p.default_topic,
                    p.depth,
                    if p.optional { ", optional" } else { "" }
                );
            }
            for p in &k.outputs {
                println!(
                    "    output {} (default topic {}{})",
                    p.port,
                    p.default_topic,
                    if p.command { ", command" } else { "" }
                );
            }
            for p in k.params {
                println!(
                    "    param  {} = {} ({}{}{}): {}",
                    p.name,
                    if p.default.is_empty() { "-" } else { p.default },
                    p.describe_type(),
                    if p.unit.is_empty() { "" } else { ", " },
                    p.unit,
                    p.doc
                );
            }
        }
    }
    Ok(())
}

fn report_cmd(a: ReportArgs) -> Result<()> {
    let ReportArgs {
        run_dir,
        json,
        rebuild,
    } = a;
    let rep = if rebuild
        || !run_dir
            .join(flightloop_runtime::run_dir::REPORT_JSON)
            .exists()
    {
        let (mut rep, resolved) = report::recover(
            &run_dir,
            &registry::infos(),
            rt::cpu_count(),
            registry::installed().outcomes(),
        )?;
        // A killed supervisor leaves its own iceoryx2 node behind.
        let (cleaned, _) = bus::cleanup_dead_nodes();
        if cleaned > 0 {
            rep.notes.push(format!(
                "removed the shared memory of {cleaned} dead iceoryx2 nodes"
            ));
        }
        add_plots(&run_dir, &resolved, &mut rep)?;
        eprintln!(
            "flightloop: rebuilt the report of {} from the loops' files (recovered)",
            run_dir.display()
        );
        rep
    } else {
        report::read(&run_dir)?
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        println!("{}", report::render_markdown(&rep));
    }
    Ok(())
}

fn node_cmd(a: NodeArgs) -> Result<()> {
    let NodeArgs {
        name,
        run,
        epoch_ns,
        end_ns,
    } = a;
    let cfg_path = run.join(flightloop_runtime::run_dir::CONFIG);
    let text = std::fs::read_to_string(&cfg_path)
        .with_context(|| format!("cannot read {}", cfg_path.display()))?;
    let set = config::parse(&text, Some(&cfg_path.display().to_string()))?;
    let resolved = config::validate(set, &registry::infos(), rt::cpu_count(), None)?;
    let lp = resolved
        .loop_named(&name)
        .with_context(|| format!("no loop {name:?} in {}", cfg_path.display()))?;
    let (kind, build) =
        registry::find(&lp.kind).with_context(|| format!("unknown kind {:?}", lp.kind))?;
    let spec = NodeSpec {
        run_id: supervisor::run_id_of(&run),
        run_dir: run,
        loop_name: name,
        epoch_ns,
        end_ns,
    };
    node::run_node(&resolved, &kind, build, &spec)?;
    Ok(())
}

fn echo_cmd(a: EchoArgs) -> Result<()> {
    let EchoArgs {
        topic,
        run,
        runs_dir,
        field,
        count,
        timeout,
        json,
    } = a;
    let run = crate::watch::run_dir(run.as_deref(), &runs_dir)?;
    let n = crate::watch::echo(&run, &topic, field.as_deref(), count, timeout, json)?;
    if n == 0 {
        anyhow::bail!("no sample on {topic} within {timeout} s");
    }
    Ok(())
}

fn hz_cmd(a: HzArgs) -> Result<()> {
    let HzArgs {
        topic,
        run,
        runs_dir,
        window,
        count,
        json,
    } = a;
    let run = crate::watch::run_dir(run.as_deref(), &runs_dir)?;
    let r = crate::watch::hz(&run, &topic, window, count)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "{}: {:.2} Hz over {} samples received ({} published, {} missed by hz), interval {:.1} us mean, {:.1} us std, {:.1} us largest deviation",
            r.topic, r.rate_hz, r.received, r.published, r.missed, r.interval_mean_us, r.interval_std_us, r.jitter_max_us
        );
    }
    if r.received < 2 {
        anyhow::bail!("{topic}: fewer than two samples in {window} s");
    }
    Ok(())
}

fn top_cmd(a: TopArgs) -> Result<()> {
    let TopArgs {
        run,
        zenoh,
        vehicles,
        config,
        monitor,
        runs_dir,
        period,
        once,
        json,
    } = a;
    let period = std::time::Duration::from_secs_f64(period);
    #[cfg(not(feature = "zenoh"))]
    let _ = (vehicles, config, monitor);
    match zenoh {
        #[cfg(not(feature = "zenoh"))]
        Some(_) => return Err(without("zenoh", "`top --zenoh`")),
        #[cfg(feature = "zenoh")]
        Some(ep) => {
            let z = match (&config, &monitor) {
                (Some(f), Some(m)) => Some((crate::zenohtop::zenoh_table(f)?, m.as_str())),
                _ => None,
            };
            crate::zenohtop::top(
                &ep,
                z.as_ref().map(|(z, m)| (z, *m)),
                &vehicles,
                period,
                once,
                json,
            )?;
        }
        None => {
            let run = crate::watch::run_dir(run.as_deref(), &runs_dir)?;
            crate::watch::top(&run, period, once, json)?;
        }
    }
    Ok(())
}

fn hog_cmd(a: HogArgs) -> Result<()> {
    let HogArgs {
        core,
        priority,
        seconds,
    } = a;
    let (grant, _g) = rt::apply(&rt::RtRequest {
        core: Some(core),
        fifo_priority: Some(priority),
        mlockall: false,
        prefault_stack_bytes: 0,
        timer_slack_1ns: false,
        cpu_dma_latency: false,
    });
    for w in &grant.warnings {
        eprintln!("flightloop hog: {w}");
    }
    flightloop_runtime::clock::spin_for((seconds.max(0.0) * 1e9) as u64);
    Ok(())
}

#[cfg(feature = "mcap")]
fn replay_cmd(a: ReplayArgs) -> Result<()> {
    crate::replay::main(&a.run, &a.loop_name, a.config.as_deref(), a.pid, a.json)
}

#[cfg(test)]
mod tool_table_tests {
    use super::*;

    // The binary a test runs is built with every tool (cargo unifies the workspace's
    // features), so the refusal is tested here, with the tools said to be absent.
    #[test]
    fn a_tool_s_table_is_refused_by_a_binary_without_it_naming_the_feature() {
        let base = flightloop_stack::DEFAULT_CONFIG;
        for (feature, table) in [
            (
                "mavlink",
                "\n[mavlink]\nendpoints = [\"127.0.0.1:14550\"]\n",
            ),
            ("zenoh", "\n[zenoh]\nvehicle = \"quad\"\n"),
        ] {
            let set = config::parse(&format!("{base}{table}"), Some("x.toml")).unwrap();
            let e = tables_built(&set, "x.toml", |_| false)
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with(&format!("x.toml: its [{feature}] table needs flightloop's \"{feature}\" feature, which this executable was built without"))
                    && e.contains(&format!("features = [\"{feature}\"]")),
                "{e}"
            );
            assert!(tables_built(&set, "x.toml", |_| true).is_ok());
        }
        let plain = config::parse(base, Some("x.toml")).unwrap();
        assert!(tables_built(&plain, "x.toml", |_| false).is_ok());
        assert!(!built_with("rocket"), "no such feature");
    }
}
