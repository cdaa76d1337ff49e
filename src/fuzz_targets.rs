//! The bodies of the fuzz targets: every parser that takes outside input, fed arbitrary
//! bytes. Each returns normally for any input (an error is a fine answer); a panic, a hang
//! or a broken invariant on a success is a bug. `fuzz/` drives them with libFuzzer
//! (`cargo fuzz`), `tests/fuzz.rs` replays the committed corpus and mutates it for a bounded
//! time on the stable toolchain, in CI.

use flightloop_plant::trim::{trim, TrimRequest};
use flightloop_plant::vehicle::{Vehicle, Wind};
use flightloop_runtime::config::{self, Resolved};
use flightloop_runtime::fault::{FaultConfig, FaultFile, FaultParams, Side, TopicFaults};
use flightloop_runtime::msg::{checksum_of, Control, Synthetic};
use std::sync::OnceLock;

/// A fuzz target: takes any bytes.
pub type Target = fn(&[u8]);

/// The targets by name (what `fuzz/fuzz_targets/<name>.rs` and the corpus folders use).
pub const TARGETS: &[(&str, Target)] = &[
    ("loopset", loopset),
    ("fault_file", fault_file),
    ("design_json", design_json),
    ("vehicle", vehicle),
    ("control", control),
    ("inject", inject),
    ("campaign", campaign),
    ("tables", tables),
];

/// Cores the validator is told the machine has (fixed, so a finding reproduces anywhere).
const CORES: usize = 2;

/// A loop-set TOML file: parse, validate, warnings. A validated set written back as TOML
/// (what the supervisor stores as the run's config.toml, which `report`, `inject` and
/// recovery read) validates again to the same set.
pub fn loopset(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let infos = crate::registry::infos();
    let Ok(set) = config::parse(text, None) else {
        return;
    };
    let _ = config::warnings(&set);
    let Ok(resolved) = config::validate(set, &infos, CORES, None) else {
        return;
    };
    let again = toml::to_string(&resolved.set).expect("a validated set serialises");
    let set2 = config::parse(&again, None).expect("a validated set, written, parses");
    let resolved2 = config::validate(set2, &infos, CORES, None)
        .expect("a validated set, written and read back, validates");
    assert_eq!(resolved.set.loops.len(), resolved2.set.loops.len());
    assert_eq!(resolved.topics.len(), resolved2.topics.len());
}

/// The synthetic loop set, validated: the run that fault files and live requests meet.
fn synthetic() -> &'static Resolved {
    static R: OnceLock<Resolved> = OnceLock::new();
    R.get_or_init(|| {
        let set = config::parse(include_str!("../configs/synthetic.toml"), None).unwrap();
        config::validate(set, &crate::registry::infos(), CORES, None).unwrap()
    })
}

/// The default mission, validated: the run that fault files meet.
fn mission() -> &'static Resolved {
    static R: OnceLock<Resolved> = OnceLock::new();
    R.get_or_init(|| {
        let set = config::parse(include_str!("../configs/quadrotor.toml"), None).unwrap();
        config::validate(set, &crate::registry::infos(), CORES, None).unwrap()
    })
}

/// Compiles the faults of `topic` (of sample type `T`) at its publisher and every reader.
fn compile<T: flightloop_runtime::msg::Message>(resolved: &Resolved, topic: &str) {
    let Some(rt) = resolved.topics.get(topic) else {
        return;
    };
    let faults = &resolved.set.faults;
    TopicFaults::<T>::new(topic, faults, Side::Publish, 2, 0, 1000.0, 5.0)
        .expect("faults that passed validation compile");
    for (reader, _) in &rt.subscribers {
        TopicFaults::<T>::new(topic, faults, Side::Receive(reader), 2, 0, 1000.0, 5.0)
            .expect("faults that passed validation compile");
    }
}

/// A `--faults` file: parsed, then validated with the default mission as a run would.
/// Every topic fault that passes compiles into the ports it names.
pub fn fault_file(data: &[u8]) {
    use flightloop_stack::msg::{ActuatorCommand, AttitudeSetpoint, VehicleState};
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(ff) = toml::from_str::<FaultFile>(text) else {
        return;
    };
    let mut set = mission().set.clone();
    set.faults.extend(ff.faults);
    let _ = config::warnings(&set);
    let Ok(resolved) = config::validate(set, &crate::registry::infos(), CORES, None) else {
        return;
    };
    compile::<VehicleState>(&resolved, "state");
    compile::<ActuatorCommand>(&resolved, "actuators");
    compile::<AttitudeSetpoint>(&resolved, "attitude_sp");
}

/// A design command's JSON input, to every design command.
pub fn design_json(data: &[u8]) {
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) else {
        return;
    };
    for cmd in flightloop_loops::design::json::Command::ALL {
        let _ = flightloop_loops::design::json::eval(cmd, &v);
    }
}

/// A vehicle file: parsed and validated; an accepted vehicle trims to finite inputs or says
/// why not, and its equations of motion at the trim are finite.
pub fn vehicle(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(v) = Vehicle::from_toml(text, "fuzz.toml") else {
        return;
    };
    let va = match v {
        Vehicle::FixedWing(_) => 25.0,
        Vehicle::Quadrotor(_) => 0.0,
    };
    let _ = v.failsafe();
    let Ok(t) = trim(&v, &TrimRequest::level(va)) else {
        return;
    };
    assert!(t.state.is_finite(), "trim state not finite: {t:?}");
    assert!(
        t.input.iter().all(|u| u.is_finite()),
        "trim input not finite: {t:?}"
    );
    let (d, _) = v.derivative(&t.state, &t.input, &Wind::default());
    assert!(d.is_finite(), "derivative at the trim not finite: {d:?}");
    let _ = v.input_range();
}

/// Samples through a topic's fault slots for 200 ms of a 1 kHz topic.
fn exercise(tf: &mut TopicFaults<Synthetic>) {
    let mut sent = 0u64;
    let mut send = |_s: Synthetic| -> Result<(), flightloop_runtime::bus::BusError> {
        sent += 1;
        Ok(())
    };
    for i in 0..200u64 {
        let mut s = Synthetic::default();
        s.header.seq = i + 1;
        s.header.stamp_ns = i * 1_000_000;
        s.values = [i as f64; 13];
        s.header.checksum = checksum_of(&s);
        let _ = tf.process(s, i * 1_000_000, &mut send);
    }
    let _ = tf.release_due(u64::MAX / 2, &mut send);
    let _ = tf.records();
}

/// A control-topic message, as any process of the run could publish it: its bytes as they
/// arrive. A live fault request is installed in a spare slot (or refused) and the topic's
/// samples go through it; nothing panics whatever the fields hold.
pub fn control(data: &[u8]) {
    let mut c = Control::default();
    let n = data.len().min(std::mem::size_of::<Control>());
    // SAFETY: Control is repr(C) plain data of integers and floats, for which every bit
    // pattern is a value; at most its size is copied into it.
    unsafe {
        std::ptr::copy_nonoverlapping(data.as_ptr(), (&mut c as *mut Control).cast::<u8>(), n)
    };
    let _ = c.control_kind();
    let Ok(params) = FaultParams::of_control(&c) else {
        // No topic kind's wire value: nothing to install (the loops count it refused).
        return;
    };
    let _ = params.name();
    let mut tf = TopicFaults::<Synthetic>::new("synth/a", &[], Side::Publish, 2, 0, 1000.0, 1.0)
        .unwrap()
        .unwrap();
    let start = c.header.origin_ns % 100_000_000;
    let end = start.saturating_add(c.duration_ms as u64 * 1_000_000);
    tf.install(c.fault_id as usize, &params, start, end);
    exercise(&mut tf);
}

/// A live fault described the way `flightloop inject` describes one (its options as a
/// `[[fault]]` table), checked against the synthetic run. One that passes survives the trip
/// through the control message unchanged and installs in a spare slot of its topic.
pub fn inject(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(f) = toml::from_str::<FaultConfig>(text) else {
        return;
    };
    let Ok(params) = flightloop_runtime::inject::described(&f, synthetic()) else {
        return;
    };
    let mut c = Control::default();
    params.to_control(&mut c);
    let back = FaultParams::of_control(&c).expect("a described fault has a topic kind");
    // Delays travel in ms as f64: equal to the ns they came from within a rounding step.
    let close = |a: u64, b: u64| a.abs_diff(b) <= 1 + a / 1_000_000_000_000;
    assert!(
        close(back.delay_ns, params.delay_ns) && close(back.jitter_ns, params.jitter_ns),
        "delay changed on the way: {params:?} -> {back:?}"
    );
    let same = FaultParams {
        delay_ns: params.delay_ns,
        jitter_ns: params.jitter_ns,
        ..back
    };
    assert!(
        same == params || (params.value.is_nan() && same.value.is_nan()),
        "a live request changed on the way: {params:?} -> {back:?}"
    );
    let topic = f.topic.as_deref().unwrap_or_default();
    let mut tf = TopicFaults::<Synthetic>::new(topic, &[], Side::Publish, 2, 0, 1000.0, 1.0)
        .unwrap()
        .unwrap();
    assert!(
        tf.install(synthetic().set.faults.len(), &back, 0, 100_000_000),
        "a request inject accepts is refused by the loops: {back:?}"
    );
    exercise(&mut tf);
}

/// A campaign file: parsed and checked. An accepted one plans at most `MAX_RUNS` runs, and
/// its first and last run specs are made without a panic (the grid's and the draws' ends).
pub fn campaign(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(c) = flightloop_campaign::parse(text, "fuzz") else {
        return;
    };
    assert!(
        !c.is_empty() && c.len() <= flightloop_campaign::MAX_RUNS,
        "{}",
        c.len()
    );
    let (first, last) = (c.spec(0), c.spec(c.len() - 1));
    assert_eq!((first.index, last.index), (0, c.len() - 1));
}

/// The tools' tables (`[mavlink]`, `[zenoh]`, and whatever else the bytes say) after the
/// default mission: parse and validate without a panic; an accepted set writes and reads
/// back to a set that validates again.
pub fn tables(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    loopset(format!("{}\n{text}", flightloop_stack::DEFAULT_CONFIG).as_bytes());
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_target_takes_the_empty_input() {
        for (_, t) in super::TARGETS {
            t(b"");
        }
    }
}
