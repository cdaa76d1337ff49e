//! Live injection: a fault into a run in progress (`flightloop inject`, the MAVLink bridge's
//! MAV_CMD_INJECT_FAILURE).
//!
//! Either an armed fault of the run's config (by name, or by topic and kind matching exactly
//! one armed fault with nothing else described), or a topic fault described in the request,
//! which the loops install in a spare slot of the ports it is for (`fault::LIVE_SLOTS` per
//! run). The request is checked against the run's own config first (topic, reader, field,
//! parameters) and refused with the reason, each problem under the command-line option that
//! gives it; what was injected is recorded under `<run>/injected/` so the run's report and
//! ledger include it. The request goes over the run's control topic, which every loop reads
//! between releases (`node::chores`).

use std::path::{Path, PathBuf};

use crate::bus::BusError;
use crate::config::{self, ConfigError};
use crate::fault::{self, FaultConfig, FaultKind, FaultParams};
use crate::msg::{source_id, Control, ControlKind};
use crate::{bus, clock, node, report, rt, run_dir};

/// A live fault request.
#[derive(Debug, Clone, Default)]
pub struct Request {
    /// The run directory (runs/<id>) of a run in progress.
    pub run: PathBuf,
    /// An armed fault of the run's config, by name.
    pub fault: Option<String>,
    /// The fault's kind, when the request names one (with `spec.topic`: an armed fault of
    /// that topic and kind, or a fault described here).
    pub kind: Option<FaultKind>,
    /// The fault described: topic, side, reader, field and parameters as a `[[fault]]`
    /// table has them (its kind, name and window are filled in here).
    pub spec: FaultConfig,
    /// How long [s].
    pub for_s: f64,
}

impl Request {
    /// True when anything beyond topic and kind describes the fault.
    fn describes(&self) -> bool {
        let f = &self.spec;
        f.side.is_some()
            || f.reader.is_some()
            || f.field.is_some()
            || f.value.is_some()
            || f.probability.is_some()
            || f.seed != 0
            || f.bits.is_some()
            || f.delay_ms.is_some()
            || f.jitter_ms.is_some()
            || f.jitter.is_some()
            || f.reorder
            || f.p.is_some()
            || f.r.is_some()
            || f.loss_bad.is_some()
            || f.loss_good.is_some()
    }

    /// The fault as a `[[fault]]` table (name and window filled in later).
    fn table(&self) -> FaultConfig {
        FaultConfig {
            kind: self.kind.unwrap_or_default(),
            duration_s: Some(self.for_s),
            ..self.spec.clone()
        }
    }
}

/// Why a live request was not sent.
#[derive(Debug, thiserror::Error)]
pub enum InjectError {
    /// The request does not fit the run (its reason names the option to fix).
    #[error("{0}")]
    Refused(String),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{what}: {err}")]
    Io { what: String, err: std::io::Error },
}

macro_rules! refuse {
    ($($t:tt)*) => { return Err(InjectError::Refused(format!($($t)*))) };
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> InjectError {
    let what = what.into();
    move |err| InjectError::Io { what, err }
}

/// How long after the request is sent its window opens [ns]: two of the loops' 100 ms
/// control checks (a request takes effect p50 60 ms, max 109 ms after it is sent; docs/faults.md).
pub const LIVE_LEAD_NS: u64 = 200_000_000;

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
fn epoch_of(run: &Path) -> Result<u64, InjectError> {
    let text = std::fs::read_to_string(run.join(run_dir::EPOCH))
        .map_err(io("the run has no epoch.json yet (is it starting?)"))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| InjectError::Refused(format!("epoch.json: {e}")))?;
    match v["epoch_ns"].as_u64() {
        Some(e) => Ok(e),
        None => refuse!("epoch.json has no epoch_ns"),
    }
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
pub fn described(f: &FaultConfig, resolved: &config::Resolved) -> Result<FaultParams, InjectError> {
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
        refuse!("refused:\n  - {}", problems.join("\n  - "));
    }
    let topic = f.topic.clone().unwrap_or_default();
    let rt_topic = &resolved.topics[&topic];
    let mut field = 0;
    if let Some(name) = &f.field {
        let Some(m) = rt_topic.msg else {
            refuse!("--field: the sample type of topic {topic:?} is not declared by its loops, so its fields are unknown here; declare the fault in the config (armed = true)");
        };
        field = crate::msg::field_index_in(m.name, m.fields, name)
            .map_err(|e| InjectError::Refused(format!("--field: {e}")))?;
    }
    FaultParams::of(f, field).map_err(InjectError::Refused)
}

/// Injects the fault `a` describes into the run in progress; what was injected, as a line of
/// text.
pub fn inject(a: &Request) -> Result<String, InjectError> {
    let run = a.run.as_path();
    if !(a.for_s.is_finite() && a.for_s > 0.0 && a.for_s < 86_400.0) {
        refuse!("--for: {} s: give a positive duration under a day", a.for_s);
    }
    let resolved = run_in_progress(run)?;
    let epoch_ns = epoch_of(run)?;
    let choice = armed_choice(a, &resolved.set.faults)?;
    let run_id = run_dir::run_id_of(run);
    // The publisher first (opening the service and its first send connect to every loop's
    // subscriber, which a loaded host can stretch to tens of ms), then the window: it opens
    // `LIVE_LEAD_NS` after now, so that every loop holds the request (they read control
    // every 100 ms) before it starts, and `--for 0.5` gives half a second of fault.
    let b = bus::Bus::new(&run_id, "inject")?;
    let mut p = b.publisher::<Control>(node::CONTROL_TOPIC, node::control_qos(&resolved))?;
    let start = clock::now_ns() + LIVE_LEAD_NS;
    let start_s = start.saturating_sub(epoch_ns) as f64 * 1e-9;
    let mut c = Control {
        duration_ms: (a.for_s * 1000.0).round() as u32,
        ..Default::default()
    };
    c.header.origin_ns = start;
    let what = match choice {
        Some(index) => armed(a, &resolved, index, start_s, &mut c)?,
        None => described_request(a, &resolved, start_s, &mut c)?,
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

/// The loop set of the run in directory `run`, refused unless it runs now, in real time.
fn run_in_progress(run: &Path) -> Result<config::Resolved, InjectError> {
    let cfg = run.join(run_dir::CONFIG);
    let text = std::fs::read_to_string(&cfg).map_err(io(format!(
        "{}: not a run directory (no config.toml)",
        run.display()
    )))?;
    let set = config::parse(&text, Some(&cfg.display().to_string()))?;
    let resolved = config::validate(set, &crate::registry::infos(), rt::cpu_count(), None)?;
    if run.join(run_dir::REPORT_JSON).exists() {
        refuse!(
            "{}: this run has ended (it has a report); inject into a run in progress",
            run.display()
        );
    }
    if resolved.set.run.lockstep {
        refuse!("{}: a lockstep run runs on simulated time, faster than a person can inject; declare the fault in the config with start_s", run.display());
    }
    let pids: Vec<(String, u32)> = serde_json::from_str(
        &std::fs::read_to_string(run.join(run_dir::PIDS))
            .map_err(io("the run has no pids.json yet"))?,
    )
    .map_err(|e| InjectError::Refused(format!("pids.json: {e}")))?;
    // SAFETY: kill with signal 0 only checks that the process exists.
    if !pids
        .iter()
        .any(|(_, p)| unsafe { libc::kill(*p as i32, 0) } == 0)
    {
        refuse!("{}: none of the run's processes is alive", run.display());
    }
    Ok(resolved)
}

/// The armed fault of `faults` the request names (by name, or as the one armed fault of
/// its topic and kind when nothing else describes it); None for a fault described here.
fn armed_choice(a: &Request, faults: &[FaultConfig]) -> Result<Option<usize>, InjectError> {
    let armed: Vec<String> = faults
        .iter()
        .filter(|f| f.armed)
        .map(|f| f.label())
        .collect();
    Ok(match (&a.fault, &a.spec.topic, &a.kind) {
        (Some(n), _, _) => {
            let Some(i) = faults.iter().position(|f| &f.label() == n) else {
                refuse!(
                    "--fault {n:?}: no such fault in this run's config; its armed faults: {}",
                    if armed.is_empty() {
                        "none (declare one with armed = true, or describe one with --topic and --kind)".into()
                    } else {
                        armed.join(", ")
                    }
                );
            };
            if !faults[i].armed {
                refuse!(
                    "fault {n:?} is not armed: it runs on its own schedule (start_s); set armed = true to inject it live"
                );
            }
            Some(i)
        }
        (None, Some(t), Some(k)) if !a.describes() => {
            let of_kind: Vec<usize> = (0..faults.len())
                .filter(|&i| {
                    let f = &faults[i];
                    f.armed && f.topic.as_deref() == Some(t.as_str()) && f.kind == *k
                })
                .collect();
            match of_kind.as_slice() {
                [one] => Some(*one),
                _ => None,
            }
        }
        (None, Some(_), Some(_)) => None,
        _ => refuse!("give --fault NAME (an armed fault), or --topic T and --kind K (a fault described here)"),
    })
}

/// Switches on armed fault `index` from `start_s` (recorded as `injected/armed-<n>.toml`).
fn armed(
    a: &Request,
    resolved: &config::Resolved,
    index: usize,
    start_s: f64,
    c: &mut Control,
) -> Result<String, InjectError> {
    let f = &resolved.set.faults[index];
    c.kind = ControlKind::FaultOn as u32;
    c.fault_id = index as u32;
    let mut rec = FaultConfig {
        name: Some(f.label()),
        start_s,
        duration_s: Some(a.for_s),
        ..f.clone()
    };
    rec.armed = false;
    let text = toml::to_string(&rec).expect("a fault table serialises");
    let mut n = 0;
    while !record_new(&a.run, &format!("armed-{n}.toml"), &text).map_err(io("injected/"))? {
        n += 1;
    }
    Ok(format!(
        "armed fault {:?} ({} on {})",
        f.label(),
        f.kind,
        f.topic.as_deref().unwrap_or("?")
    ))
}

/// A fault described in the request, checked against the run and given a free live slot
/// from `start_s` (recorded as `injected/live-<k>.toml`).
fn described_request(
    a: &Request,
    resolved: &config::Resolved,
    start_s: f64,
    c: &mut Control,
) -> Result<String, InjectError> {
    let mut f = a.table();
    f.start_s = start_s;
    let params = described(&f, resolved)?;
    let topic = f.topic.clone().unwrap_or_default();
    // A free live slot of the run: the k-th live fault has index config + k.
    let mut k = 0;
    loop {
        if k == fault::LIVE_SLOTS {
            refuse!(
                "this run's {} live fault slots are used; declare more faults in the config with armed = true",
                fault::LIVE_SLOTS
            );
        }
        f.name = Some(fault::live_label(k));
        let text = toml::to_string(&f).expect("a fault table serialises");
        if record_new(&a.run, &format!("{}.toml", fault::live_label(k)), &text)
            .map_err(io("injected/"))?
        {
            break;
        }
        k += 1;
    }
    c.kind = ControlKind::FaultSpec as u32;
    c.fault_id = (resolved.set.faults.len() + k) as u32;
    c.topic = source_id(&topic);
    c.side = f.is_receive() as u32;
    c.target = f.reader.as_deref().map_or(0, source_id);
    params.to_control(c);
    let side = match f.is_receive() {
        true => format!(
            ", receive side of {}",
            f.reader.as_deref().unwrap_or("every reader")
        ),
        false => String::new(),
    };
    Ok(format!(
        "{} ({} on {topic}{side})",
        fault::live_label(k),
        f.kind
    ))
}
