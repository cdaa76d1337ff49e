//! `flightloop param list | get | set`: a running loop set's live parameters.
//!
//! `list` and `get` read each loop's `params/<loop>` topic (its live values, published at
//! its first release and after every change; a latest-value topic, so the last sample waits
//! for a late reader) and the config for the others. `set` checks the change against the
//! kind's table (known, live, in range) and refuses it with the reason before sending
//! anything; then it sends a `ParamSet` on the control topic until the loop's
//! `params/<loop>` answers that request (applied at its next release, or refused).

use anyhow::{bail, Context, Result};
use clap::Subcommand;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use flightloop_runtime::bus::{Bus, BusError, Qos, Receiver};
use flightloop_runtime::config::{KindInfo, LoopConfig, Resolved};
use flightloop_runtime::msg::{param_refusal, Control, ControlKind, ParamState};
use flightloop_runtime::param::ParamSpec;
use flightloop_runtime::{node, supervisor};

#[derive(Subcommand)]
pub enum ParamCmd {
    /// Every parameter of the run's loops (or of LOOP): live ones with their current value.
    List {
        #[arg(value_name = "LOOP")]
        loop_name: Option<String>,
        #[command(flatten)]
        at: RunArg,
        #[arg(long)]
        json: bool,
    },
    /// One parameter's current value: LOOP.NAME.
    Get {
        target: String,
        #[command(flatten)]
        at: RunArg,
        #[arg(long)]
        json: bool,
    },
    /// Change a live parameter of a running loop: LOOP.NAME VALUE.
    Set {
        target: String,
        value: f64,
        #[command(flatten)]
        at: RunArg,
        /// How long to wait for the loop's answer (seconds, or with a unit).
        #[arg(long, default_value = "5", value_parser = crate::args::period)]
        timeout: f64,
    },
}

/// The run to act on.
#[derive(clap::Args)]
pub struct RunArg {
    /// The run directory (default: the newest run in progress under --runs-dir).
    #[arg(long)]
    run: Option<PathBuf>,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
}

/// A loop of the run with its kind.
struct Target<'a> {
    lp: &'a LoopConfig,
    kind: KindInfo,
}

fn target<'a>(r: &'a Resolved, name: &str) -> Result<Target<'a>> {
    let lp = r.loop_named(name).with_context(|| {
        format!(
            "the run has no loop {name:?}; its loops: {}",
            r.set.loop_names()
        )
    })?;
    let (kind, _) = crate::registry::find(&lp.kind)
        .with_context(|| format!("loop {name:?}: this executable has no kind {:?}", lp.kind))?;
    Ok(Target { lp, kind })
}

fn split(target: &str) -> Result<(&str, &str)> {
    target
        .split_once('.')
        .with_context(|| format!("{target:?}: write the parameter as LOOP.NAME, e.g. position.kp"))
}

fn spec<'k>(t: &'k Target, name: &str) -> Result<(usize, &'k ParamSpec)> {
    t.kind
        .params
        .iter()
        .enumerate()
        .find(|(_, s)| s.name == name)
        .with_context(|| {
            format!(
                "loop {:?} has no parameter {name:?}; {}",
                t.lp.name,
                t.kind.live_params_text()
            )
        })
}

/// The value the config gives (or the kind's default), as text.
fn configured(t: &Target, s: &ParamSpec) -> String {
    match t.lp.params.get(s.name) {
        Some(v) => v.to_string(),
        None if s.default.is_empty() => "(kind's choice)".into(),
        None => s.default.to_string(),
    }
}

/// The loop's latest `ParamState`, if it publishes one within `wait`.
fn state_of(bus: &Bus, loop_name: &str, wait: Duration) -> Result<Option<ParamState>> {
    let rx: Receiver<ParamState> = bus
        .receiver(&node::params_topic(loop_name), Qos::latest())
        .map_err(BusError::from)?;
    let until = Instant::now() + wait;
    let mut last = None;
    loop {
        while let Some(s) = rx.receive().map_err(BusError::from)? {
            last = Some(s);
        }
        if last.is_some() || Instant::now() >= until {
            return Ok(last);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The live value of parameter `index` of `t` in `st`.
fn live_value(t: &Target, st: &ParamState, index: usize) -> Option<f64> {
    let k = t.kind.params[..index].iter().filter(|s| s.live).count();
    (t.kind.params[index].live && k < st.count as usize).then(|| st.values[k])
}

fn open(run: &Path) -> Result<(Resolved, Bus)> {
    let r = flightloop_runtime::registry::run_config(run)?;
    let bus = Bus::new(
        &supervisor::run_id_of(run),
        &format!("param-{}", std::process::id()),
    )?;
    Ok((r, bus))
}

pub fn main(cmd: ParamCmd) -> Result<()> {
    match cmd {
        ParamCmd::List {
            loop_name,
            at,
            json,
        } => list(loop_name.as_deref(), &at, json),
        ParamCmd::Get { target, at, json } => get(&target, &at, json),
        ParamCmd::Set {
            target,
            value,
            at,
            timeout,
        } => set_cmd(&target, value, &at, timeout),
    }
}

/// `param list`.
fn list(loop_name: Option<&str>, at: &RunArg, json: bool) -> Result<()> {
    let run = crate::watch::run_dir(at.run.as_deref(), &at.runs_dir)?;
    let (r, bus) = open(&run)?;
    let names: Vec<&str> = match &loop_name {
        Some(n) => vec![n],
        None => r.set.loops.iter().map(|l| l.name.as_str()).collect(),
    };
    let mut rows = vec![];
    for n in names {
        let t = target(&r, n)?;
        let st = state_of(&bus, n, Duration::from_millis(300))?;
        for (i, s) in t.kind.params.iter().enumerate() {
            let now = st.as_ref().and_then(|st| live_value(&t, st, i));
            rows.push(serde_json::json!({
                "loop": n, "name": s.name, "live": s.live,
                "type": s.describe_type(), "unit": s.unit,
                "configured": configured(&t, s), "value": now,
            }));
        }
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "{:<28} {:<5} {:>14} {:>14}  type",
            "parameter", "live", "now", "configured"
        );
        for v in &rows {
            println!(
                "{:<28} {:<5} {:>14} {:>14}  {}",
                format!(
                    "{}.{}",
                    v["loop"].as_str().unwrap(),
                    v["name"].as_str().unwrap()
                ),
                if v["live"] == true { "yes" } else { "" },
                v["value"].as_f64().map_or("-".into(), |x| format!("{x}")),
                v["configured"].as_str().unwrap(),
                v["type"].as_str().unwrap()
            );
        }
    }
    Ok(())
}

/// `param get`.
fn get(tg: &str, at: &RunArg, json: bool) -> Result<()> {
    let run = crate::watch::run_dir(at.run.as_deref(), &at.runs_dir)?;
    let (r, bus) = open(&run)?;
    let (l, name) = split(tg)?;
    let t = target(&r, l)?;
    let (i, s) = spec(&t, name)?;
    let now = match s.live {
        true => state_of(&bus, l, Duration::from_secs(1))?.and_then(|st| live_value(&t, &st, i)),
        false => None,
    };
    let cfg = configured(&t, s);
    if json {
        println!(
            "{}",
            serde_json::json!({"loop": l, "name": name, "live": s.live, "value": now, "configured": cfg})
        );
    } else {
        match now {
            Some(v) => println!("{tg} = {v}{}", unit(s)),
            None if s.live => println!(
                "{tg} = {cfg}{} (configured; the loop has not published its live values)",
                unit(s)
            ),
            None => println!("{tg} = {cfg}{} (fixed while the loop runs)", unit(s)),
        }
    }
    Ok(())
}

/// `param set`: checked here, then sent until the loop answers.
fn set_cmd(tg: &str, value: f64, at: &RunArg, timeout: f64) -> Result<()> {
    let run = crate::watch::run_dir(at.run.as_deref(), &at.runs_dir)?;
    let (r, bus) = open(&run)?;
    let (l, name) = split(tg)?;
    let t = target(&r, l)?;
    let (i, s) = spec(&t, name)?;
    let Some(range) = s.live_range() else {
        bail!(
            "{tg}: refused: {name:?} cannot change while the loop runs; {}",
            t.kind.live_params_text()
        );
    };
    if !range.contains(value) {
        bail!(
            "{tg}: refused: {value} is out of range; give {}{}",
            range.describe(name),
            unit(s)
        );
    }
    set(&bus, &r, &t, i, value, timeout, tg)
}

fn unit(s: &ParamSpec) -> String {
    match s.unit.is_empty() {
        true => String::new(),
        false => format!(" {}", s.unit),
    }
}

/// Sends the change until the loop answers it; prints the answer.
fn set(
    bus: &Bus,
    r: &Resolved,
    t: &Target,
    index: usize,
    value: f64,
    timeout: f64,
    tg: &str,
) -> Result<()> {
    let rx: Receiver<ParamState> = bus
        .receiver(&node::params_topic(&t.lp.name), Qos::latest())
        .map_err(BusError::from)?;
    let mut p = bus.publisher::<Control>(node::CONTROL_TOPIC, node::control_qos(r))?;
    let pid = std::process::id();
    let id = ((pid as u64) << 32) | (flightloop_runtime::clock::now_ns() & 0xffff_ffff) | 1;
    let mut c = Control {
        kind: ControlKind::ParamSet as u32,
        target: flightloop_runtime::msg::source_id(&t.lp.name),
        field: index as u32,
        value,
        seed: id,
        topic: pid,
        ..Default::default()
    };
    c.header.origin_ns = flightloop_runtime::clock::now_ns();
    let until = Instant::now() + Duration::from_secs_f64(timeout.max(0.1));
    let mut sent = Instant::now() - Duration::from_secs(1);
    while Instant::now() < until {
        // The loop reads the control topic before each release; a sample sent before this
        // publisher's connection reached it is lost, so send again until it answers.
        if sent.elapsed() > Duration::from_millis(100) {
            p.connector().connect();
            p.publish(c)?;
            sent = Instant::now();
        }
        while let Some(st) = rx.receive().map_err(BusError::from)? {
            if st.last_request == id {
                let what = param_refusal(st.last_result);
                if st.last_result == 0 {
                    println!("{tg}: {} -> {} (applied)", st.last_old, st.last_new);
                    return Ok(());
                }
                bail!("{tg}: refused by the loop: {what}");
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    bail!(
        "{tg}: no answer from loop {:?} within {timeout} s (has the run ended?)",
        t.lp.name
    )
}
