//! `flightloop inject`: a fault into a run in progress, live.
//!
//! Either an armed fault of the run's config (`--fault NAME`, or `--topic` and `--kind`
//! matching exactly one armed fault and no other fault option), or a topic fault described on
//! the command line, which the loops install in a spare slot of the ports it is for
//! (`fault::LIVE_SLOTS` per run). The request is checked against the run's own config first
//! (topic, reader, field, parameters) and refused with the reason; what was injected is
//! recorded under `<run>/injected/` so the run's report and ledger include it.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

use clap::builder::PossibleValuesParser;
use flightloop_runtime::fault::{self, FaultConfig, FaultKind, FaultParams, JITTERS};
use flightloop_runtime::msg::{source_id, Control, ControlKind};
use flightloop_runtime::{bus, clock, config, node, report, rt, run_dir, supervisor};

/// What `flightloop inject` takes.
#[derive(clap::Args, Debug, Default)]
pub struct InjectArgs {
    /// The run directory (runs/<id>) of a run in progress.
    #[arg(long)]
    pub run: PathBuf,
    /// An armed fault of the run's config, by name.
    #[arg(long)]
    pub fault: Option<String>,
    /// The topic of a fault described here.
    #[arg(long)]
    pub topic: Option<String>,
    /// Its kind: drop, burst, delay, duplicate, reorder, freeze, corrupt, nan, inf, set,
    /// add, ramp, noise, scale.
    #[arg(long, value_parser = clap::builder::TypedValueParser::map(
            PossibleValuesParser::new(FaultKind::topic_names()),|k| k.parse::<FaultKind>().expect("a possible value is a kind")
        ))]
    pub kind: Option<FaultKind>,
    /// "publish" (default: every reader) or "receive" (the readers' side).
    #[arg(long, value_parser = PossibleValuesParser::new(crate::args::SIDES))]
    pub side: Option<String>,
    /// Receive side: the one loop whose input is faulted (default: every reader).
    #[arg(long)]
    pub reader: Option<String>,
    /// Float field (nan, inf, set, add, ramp, noise, scale): name or name[i].
    #[arg(long)]
    pub field: Option<String>,
    #[arg(long, allow_hyphen_values = true)]
    pub value: Option<f64>,
    /// Per sample (default 1).
    #[arg(long)]
    pub probability: Option<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// corrupt: bits flipped per sample.
    #[arg(long)]
    pub bits: Option<u32>,
    /// delay [ms] and its uniform jitter [ms].
    #[arg(long = "delay-ms")]
    pub delay_ms: Option<f64>,
    #[arg(long = "jitter-ms")]
    pub jitter_ms: Option<f64>,
    /// delay: the jitter's distribution: uniform (default), normal, exponential.
    #[arg(long, value_parser = PossibleValuesParser::new(JITTERS))]
    pub jitter: Option<String>,
    /// delay: release in due order (jitter reorders).
    #[arg(long)]
    pub reorder: bool,
    /// burst: Gilbert-Elliott good -> bad and bad -> good probabilities, loss in each.
    #[arg(long)]
    pub p: Option<f64>,
    #[arg(long)]
    pub r: Option<f64>,
    #[arg(long = "loss-bad")]
    pub loss_bad: Option<f64>,
    #[arg(long = "loss-good")]
    pub loss_good: Option<f64>,
    /// How long: seconds, or with a unit (2s, 500ms).
    #[arg(long = "for", value_parser = crate::args::seconds, allow_hyphen_values = true)]
    pub for_s: f64,
}

impl InjectArgs {
    /// True when any option beyond topic and kind describes the fault.
    fn describes(&self) -> bool {
        self.side.is_some()
            || self.reader.is_some()
            || self.field.is_some()
            || self.value.is_some()
            || self.probability.is_some()
            || self.seed != 0
            || self.bits.is_some()
            || self.delay_ms.is_some()
            || self.jitter_ms.is_some()
            || self.jitter.is_some()
            || self.reorder
            || self.p.is_some()
            || self.r.is_some()
            || self.loss_bad.is_some()
            || self.loss_good.is_some()
    }

    /// The fault as a `[[fault]]` table (name and window filled in later).
    fn table(&self) -> FaultConfig {
        FaultConfig {
            kind: self.kind.unwrap_or_default(),
            topic: self.topic.clone(),
            side: self.side.clone(),
            reader: self.reader.clone(),
            field: self.field.clone(),
            value: self.value,
            probability: self.probability,
            seed: self.seed,
            bits: self.bits,
            delay_ms: self.delay_ms,
            jitter_ms: self.jitter_ms,
            jitter: self.jitter.clone(),
            reorder: self.reorder,
            p: self.p,
            r: self.r,
            loss_bad: self.loss_bad,
            loss_good: self.loss_good,
            duration_s: Some(self.for_s),
            ..Default::default()
        }
    }
}

/// A validation message about table field `x` (`inject.x: ...`) as the option `--x`.
fn as_option(problem: &str) -> String {
    match problem.strip_prefix("inject.") {
        Some(rest) => {
            let (key, why) = rest.split_once(':').unwrap_or((rest, ""));
            format!("--{}:{why}", key.replace('_', "-"))
        }
        None => problem.to_string(),
    }
}

/// The run's time base, from the supervisor's epoch.json.
fn epoch_of(run: &Path) -> Result<u64> {
    let text = std::fs::read_to_string(run.join(run_dir::EPOCH))
        .context("the run has no epoch.json yet (is it starting?)")?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    v["epoch_ns"].as_u64().context("epoch.json has no epoch_ns")
}

/// Creates `<run>/injected/<name>` with `text`, failing if it exists (concurrent injects
/// each take their own slot).
fn record_new(run: &Path, name: &str, text: &str) -> std::io::Result<bool> {
    use std::io::Write;
    let dir = run.join(report::INJECTED_DIR);
    std::fs::create_dir_all(&dir)?;
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(dir.join(name))
    {
        Ok(mut f) => f.write_all(text.as_bytes()).map(|_| true),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        Err(e) => Err(e),
    }
}

/// Checks a fault described on the command line (not an armed one) against the run's config
/// (kind, parameters, topic, reader, field) and compiles the parameters its live request
/// carries; the error lists every problem under the option that gives it.
pub fn described(f: &FaultConfig, resolved: &config::Resolved) -> Result<FaultParams> {
    let mut problems: Vec<String> = f.problems("inject").iter().map(|p| as_option(p)).collect();
    if !f.is_topic_fault() && problems.is_empty() {
        problems.push(format!(
            "--kind: {:?} is a {} fault; inject takes topic faults ({})",
            f.kind.name(),
            if f.kind.is_link() {
                "link (Zenoh bridge, config only)"
            } else {
                "process"
            },
            FaultKind::list(&FaultKind::TOPIC)
        ));
    }
    problems.extend(
        config::fault_topic_problems(f, "inject", &resolved.topics)
            .iter()
            .map(|p| as_option(p)),
    );
    if !problems.is_empty() {
        bail!("refused:\n  - {}", problems.join("\n  - "));
    }
    let topic = f.topic.clone().unwrap_or_default();
    let rt_topic = &resolved.topics[&topic];
    let mut field = 0;
    if let Some(name) = &f.field {
        let Some(m) = rt_topic.msg else {
            bail!("--field: the sample type of topic {topic:?} is not declared by its loops, so its fields are unknown here; declare the fault in the config (armed = true)");
        };
        field = flightloop_runtime::msg::field_index_in(m.name, m.fields, name)
            .map_err(|e| anyhow::anyhow!("--field: {e}"))?;
    }
    FaultParams::of(f, field).map_err(anyhow::Error::msg)
}

/// How long after the request is sent its window opens [ns]: two of the loops' 100 ms
/// control checks (a request takes effect p50 60 ms, max 109 ms after it is sent; docs/faults.md).
pub const LIVE_LEAD_NS: u64 = 200_000_000;

/// `flightloop inject`.
pub fn inject(a: &InjectArgs) -> Result<()> {
    println!("{}", inject_live(a)?);
    Ok(())
}

/// Injects the fault `a` describes into the run in progress; what was injected, as a line of
/// text (the MAVLink bridge's MAV_CMD_INJECT_FAILURE uses it too).
pub fn inject_live(a: &InjectArgs) -> Result<String> {
    let run = a.run.as_path();
    if !(a.for_s.is_finite() && a.for_s > 0.0 && a.for_s < 86_400.0) {
        bail!("--for: {} s: give a positive duration under a day", a.for_s);
    }
    let cfg = run.join(run_dir::CONFIG);
    let text = std::fs::read_to_string(&cfg)
        .with_context(|| format!("{}: not a run directory (no config.toml)", run.display()))?;
    let set = config::parse(&text, Some(&cfg.display().to_string()))?;
    let resolved = config::validate(set, &crate::registry::infos(), rt::cpu_count(), None)?;
    if run.join(run_dir::REPORT_JSON).exists() {
        bail!(
            "{}: this run has ended (it has a report); inject into a run in progress",
            run.display()
        );
    }
    if resolved.set.run.lockstep {
        bail!("{}: a lockstep run runs on simulated time, faster than a person can inject; declare the fault in the config with start_s", run.display());
    }
    let pids: Vec<(String, u32)> = serde_json::from_str(
        &std::fs::read_to_string(run.join(run_dir::PIDS))
            .context("the run has no pids.json yet")?,
    )?;
    // SAFETY: kill with signal 0 only checks that the process exists.
    if !pids
        .iter()
        .any(|(_, p)| unsafe { libc::kill(*p as i32, 0) } == 0)
    {
        bail!("{}: none of the run's processes is alive", run.display());
    }
    let epoch_ns = epoch_of(run)?;
    let faults = &resolved.set.faults;
    let armed: Vec<String> = faults
        .iter()
        .filter(|f| f.armed)
        .map(|f| f.label())
        .collect();
    let by_topic_kind = |t: &str, k: FaultKind| -> Vec<usize> {
        (0..faults.len())
            .filter(|&i| {
                faults[i].armed && faults[i].topic.as_deref() == Some(t) && faults[i].kind == k
            })
            .collect()
    };
    let choice = match (&a.fault, &a.topic, &a.kind) {
        (Some(n), _, _) => {
            let Some(i) = faults.iter().position(|f| &f.label() == n) else {
                bail!(
                    "--fault {n:?}: no such fault in this run's config; its armed faults: {}",
                    if armed.is_empty() {
                        "none (declare one with armed = true, or describe one with --topic and --kind)".into()
                    } else {
                        armed.join(", ")
                    }
                );
            };
            if !faults[i].armed {
                bail!(
                    "fault {n:?} is not armed: it runs on its own schedule (start_s); set armed = true to inject it live"
                );
            }
            Some(i)
        }
        (None, Some(t), Some(k)) if !a.describes() => match by_topic_kind(t, *k).as_slice() {
            [one] => Some(*one),
            _ => None,
        },
        (None, Some(_), Some(_)) => None,
        _ => bail!("give --fault NAME (an armed fault), or --topic T and --kind K (a fault described here)"),
    };
    let run_id = supervisor::run_id_of(run);
    // The publisher first (opening the service and its first send connect to every loop's
    // subscriber, which a loaded host can stretch to tens of ms), then the window: it opens
    // `LIVE_LEAD_NS` after now, so that every loop holds the request (they read control
    // every 100 ms) before it starts, and `--for 0.5` gives half a second of fault.
    let b = bus::Bus::new(&run_id, "inject")?;
    let mut p = b.publisher::<Control>(node::CONTROL_TOPIC, node::control_qos(&resolved))?;
    let start = clock::now_ns() + LIVE_LEAD_NS;
    let start_s = start.saturating_sub(epoch_ns) as f64 * 1e-9;
    let duration_ms = (a.for_s * 1000.0).round() as u32;
    let mut c = Control {
        duration_ms,
        ..Default::default()
    };
    c.header.origin_ns = start;
    let what = match choice {
        Some(index) => {
            let f = &faults[index];
            c.kind = ControlKind::FaultOn as u32;
            c.fault_id = index as u32;
            let mut rec = FaultConfig {
                name: Some(f.label()),
                start_s,
                duration_s: Some(a.for_s),
                ..f.clone()
            };
            rec.armed = false;
            let text = toml::to_string(&rec)?;
            let mut n = 0;
            while !record_new(run, &format!("armed-{n}.toml"), &text)? {
                n += 1;
            }
            format!(
                "armed fault {:?} ({} on {})",
                f.label(),
                f.kind,
                f.topic.as_deref().unwrap_or("?")
            )
        }
        None => {
            let mut f = a.table();
            f.start_s = start_s;
            let params = described(&f, &resolved)?;
            let topic = f.topic.clone().unwrap_or_default();
            // A free live slot of the run: the k-th live fault has index config + k.
            let mut k = 0;
            loop {
                if k == fault::LIVE_SLOTS {
                    bail!(
                        "this run's {} live fault slots are used; declare more faults in the config with armed = true",
                        fault::LIVE_SLOTS
                    );
                }
                f.name = Some(fault::live_label(k));
                if record_new(
                    run,
                    &format!("{}.toml", fault::live_label(k)),
                    &toml::to_string(&f)?,
                )? {
                    break;
                }
                k += 1;
            }
            c.kind = ControlKind::FaultSpec as u32;
            c.fault_id = (faults.len() + k) as u32;
            c.topic = source_id(&topic);
            c.side = f.is_receive() as u32;
            c.target = f.reader.as_deref().map_or(0, source_id);
            params.to_control(&mut c);
            format!(
                "{} ({} on {}{})",
                fault::live_label(k),
                f.kind,
                topic,
                if f.is_receive() {
                    format!(
                        ", receive side of {}",
                        f.reader.as_deref().unwrap_or("every reader")
                    )
                } else {
                    String::new()
                }
            )
        }
    };
    // The loops read control between releases, every 100 ms: send it a few times (the same
    // window each time, so a repeat changes nothing).
    for _ in 0..3 {
        p.publish(c)?;
        std::thread::sleep(std::time::Duration::from_millis(120));
    }
    Ok(format!(
        "injected {what} for {} s at t = {start_s:.2} s into run {run_id}",
        a.for_s
    ))
}
