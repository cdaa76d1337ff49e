//! `flightloop probe`: checks a run in progress from the outside, as a stray process would
//! see it: each of its command topics must refuse a second publisher.
//!
//! The probe opens every command topic of the run with the run's own settings and sample
//! type (so that nothing but the one-publisher rule can stop it) and tries to create a
//! publisher. Refused is the expected answer; a publisher that is accepted is dropped at once
//! without sending anything, and the probe fails.

use anyhow::{bail, Context, Result};
use std::path::Path;

use flightloop_runtime::bus::{Bus, BusError, Qos};
use flightloop_runtime::msg::Message;
use flightloop_runtime::{config, rt, supervisor};

/// Tries to open a second publisher on `topic`, of the topic's own sample type.
struct TryPublish<'a> {
    bus: &'a Bus,
    topic: &'a str,
    qos: Qos,
}

/// What the probe does with a sample type: its entry in the registry.
pub struct Entry {
    try_publish: fn(TryPublish<'_>) -> Result<(), BusError>,
}

impl Entry {
    pub fn of<T: Message>() -> Self {
        Self {
            try_publish: |v| v.call::<T>(),
        }
    }
}

impl TryPublish<'_> {
    fn call<T: Message>(self) -> Result<(), BusError> {
        self.bus.publisher::<T>(self.topic, self.qos).map(drop)
    }
}

/// What happened when a second publisher was tried on `topic` carrying `type_name`.
fn attempt(bus: &Bus, topic: &str, type_name: &str, qos: Qos) -> Option<Result<(), BusError>> {
    flightloop_runtime::registry::entry::<Entry>(type_name)
        .map(|e| (e.try_publish)(TryPublish { bus, topic, qos }))
}

/// `flightloop probe --run DIR`: one line per command topic; an error when any of them took
/// a second publisher.
pub fn probe(run: &Path) -> Result<()> {
    let cfg = run.join(flightloop_runtime::run_dir::CONFIG);
    let text = std::fs::read_to_string(&cfg)
        .with_context(|| format!("{}: not a run directory (no config.toml)", run.display()))?;
    if run.join(flightloop_runtime::run_dir::REPORT_JSON).exists() {
        bail!(
            "{}: this run has ended (it has a report); probe a run in progress",
            run.display()
        );
    }
    let set = config::parse(&text, Some(&cfg.display().to_string()))?;
    let resolved = config::validate(
        set,
        &flightloop_runtime::registry::infos(),
        rt::cpu_count(),
        None,
    )?;
    let run_id = supervisor::run_id_of(run);
    let bus = Bus::new(&run_id, "probe")?;
    let mut accepted = vec![];
    let mut n = 0;
    for t in resolved.topics.values().filter(|t| t.qos.command) {
        n += 1;
        let Some(m) = t.msg else {
            println!(
                "{}: not probed (its loops do not declare the sample type)",
                t.name
            );
            continue;
        };
        match attempt(&bus, &t.name, m.name, t.qos) {
            None => println!("{}: not probed (no probe for {})", t.name, m.name),
            Some(Err(e)) => println!("{}: refused: {e}", t.name),
            Some(Ok(())) => {
                println!(
                    "{}: ACCEPTED a second publisher: a stray process could command the vehicle",
                    t.name
                );
                accepted.push(t.name.clone());
            }
        }
    }
    if n == 0 {
        println!("run {run_id} has no command topics");
    }
    if !accepted.is_empty() {
        bail!(
            "command topics that took a second publisher: {}",
            accepted.join(", ")
        );
    }
    Ok(())
}
