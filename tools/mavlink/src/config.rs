//! `[mavlink]`: the run's MAVLink bridge (a ground station such as QGroundControl sees the
//! vehicle, sets its live parameters and injects failures). The bridge itself is a process
//! of the `flightloop` binary; this is its configuration, checked with the rest of the loop
//! set through the tool table this crate registers ([`table`]: the runtime keeps the table
//! raw and knows none of its fields), and what it reports at the end.

use flightloop_runtime::config::{loops_of_vehicle, LoopSet, Resolved};
use flightloop_runtime::tool::{ToolProcess, ToolTable};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::net::SocketAddr;

/// The summary file of the table's own vehicle's bridge.
pub const SUMMARY: &str = "mavlink.json";

/// The summary file of the bridge of `[mavlink.vehicles.<v>]` (`mavlink-<v>.json`), or of
/// the table's own vehicle (`SUMMARY`).
pub fn summary_file(vehicle: Option<&str>) -> String {
    match vehicle {
        Some(v) => format!("mavlink-{v}.json"),
        None => SUMMARY.to_string(),
    }
}

/// The tool of `[mavlink]`: the runtime checks the table with it, starts one
/// `mavlink-bridge` per vehicle before the loops, and renders the bridges' summaries
/// (`mavlink`, and `mavlink_vehicles` by name, in report.json).
pub fn table() -> ToolTable {
    ToolTable {
        key: "mavlink",
        what: "the MAVLink bridge",
        check,
        extra_subscribers: |t| read(t).map_or(0, |m| m.vehicles.len()),
        processes,
        report_keys: &["mavlink", "mavlink_vehicles"],
        render,
    }
}

/// The `[mavlink]` table of `set`, read: None without one, or why it does not read (a
/// field it does not have, a value of the wrong type), naming the field.
pub fn of(set: &LoopSet) -> Result<Option<MavlinkConfig>, String> {
    set.tool("mavlink").map(read).transpose()
}

/// The summary of the bridge of `vehicle` (None: the table's own) in a run's report, read.
pub fn bridge_in(
    report: &flightloop_runtime::report::Report,
    vehicle: Option<&str>,
) -> Option<BridgeReport> {
    let v = match vehicle {
        None => report.tools.get("mavlink")?,
        Some(v) => report.tools.get("mavlink_vehicles")?.get(v)?,
    };
    BridgeReport::deserialize(v).ok()
}

fn read(table: &toml::Value) -> Result<MavlinkConfig, String> {
    flightloop_runtime::tool::read_table("mavlink", table)
}

fn check(table: &toml::Value, set: &LoopSet, topics: &[&str]) -> Vec<String> {
    let m = match read(table) {
        Ok(m) => m,
        Err(e) => return vec![e],
    };
    let loops: Vec<(&str, &str)> = set
        .loops
        .iter()
        .map(|l| (l.name.as_str(), l.kind.as_str()))
        .collect();
    m.problems(topics, &loops, |v| loops_of_vehicle(set, v))
}

/// A bridge for the table's own vehicle, then one per `[mavlink.vehicles.<name>]`.
fn processes(table: &toml::Value, _: &Resolved) -> Vec<ToolProcess> {
    let Ok(m) = read(table) else {
        return vec![];
    };
    let vehicles = std::iter::once(None).chain(m.vehicles.keys().map(|v| Some(v.clone())));
    vehicles
        .map(|v| ToolProcess {
            command: "mavlink-bridge",
            args: v
                .iter()
                .flat_map(|v| ["--vehicle".into(), v.clone()])
                .collect(),
            summary_file: summary_file(v.as_deref()),
            label: v
                .as_ref()
                .map_or("mavlink".into(), |v| format!("mavlink (vehicle {v})")),
            report_key: if v.is_some() {
                "mavlink_vehicles"
            } else {
                "mavlink"
            },
            part: v,
            lockstep_needs_it: false,
        })
        .collect()
}

/// The report's sections of the bridges: `mavlink` holds the table's own vehicle's
/// summary, `mavlink_vehicles` the others' by name.
fn render(report_key: &str, value: &serde_json::Value) -> String {
    let mut s = String::new();
    let one =
        |s: &mut String, title: &str, v: &serde_json::Value| match BridgeReport::deserialize(v) {
            Ok(m) => bridge_section(s, title, &m),
            Err(e) => _ = writeln!(s, "\n## {title}\n\nIts summary does not read: {e}."),
        };
    match report_key {
        "mavlink_vehicles" => {
            for (v, m) in value.as_object().into_iter().flatten() {
                one(&mut s, &format!("MAVLink: vehicle {v}"), m);
            }
        }
        _ => one(&mut s, "MAVLink", value),
    }
    s
}

/// What one bridge sent, received, refused and accepted.
fn bridge_section(s: &mut String, title: &str, m: &BridgeReport) {
    let list = |x: &BTreeMap<String, u64>| match x.is_empty() {
        true => "none".to_string(),
        false => x
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", "),
    };
    if m.bound.is_empty() {
        let _ = writeln!(
            s,
            "\n## {title}\n\nNo bridge ran: {}.",
            match m.problems.is_empty() {
                true => "it never bound its socket".to_string(),
                false => m.problems.join("; "),
            }
        );
        return;
    }
    let _ = writeln!(
        s,
        "\n## {title}\n\nSystem {} on {}, {:.2} s of the bridge's CPU time.\n\n- sent: {}\n- received: {}\n- refused: {}",
        m.system_id,
        m.bound,
        m.cpu_s,
        list(&m.sent),
        list(&m.received),
        list(&m.refused)
    );
    if let Some(l) = &m.latency_us {
        let _ = writeln!(
            s,
            "- state sample to ATTITUDE datagram: p50 {:.0} us, p99 {:.0} us, max {:.0} us ({} datagrams)",
            l.p50, l.p99, l.max, l.count
        );
    }
    for a in &m.accepted {
        let _ = writeln!(s, "- accepted: {a}");
    }
    for p in &m.problems {
        let _ = writeln!(s, "- problem: {p}");
    }
}

/// `[mavlink]` of a loop set.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MavlinkConfig {
    /// The bridge's own UDP address (commands and replies arrive here). Loopback unless the
    /// config names another address.
    #[serde(default = "default_bind")]
    pub bind: String,
    /// Where telemetry goes (QGroundControl listens on 14550). A ground station that sends
    /// the bridge a valid packet from an allowed system also gets telemetry.
    #[serde(default = "default_endpoints")]
    pub endpoints: Vec<String>,
    /// The vehicle's MAVLink system id (1..=255).
    #[serde(default = "default_system_id")]
    pub system_id: u8,
    /// The systems whose commands (PARAM_SET, COMMAND_LONG, missions) are accepted;
    /// QGroundControl is 255.
    #[serde(default = "default_allowed")]
    pub allowed_systems: Vec<u8>,
    /// MAVLink 2 signing key, 64 hex digits (32 bytes). With a key, a command must carry a
    /// valid signature with a fresh timestamp, and telemetry is signed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signing_key: Option<String>,
    /// Home: latitude [deg], longitude [deg], altitude above mean sea level [m] of the NED
    /// origin (default: PX4's SITL home in Zurich).
    #[serde(default = "default_home")]
    pub home: [f64; 3],
    /// "quadrotor" or "fixedwing" (HEARTBEAT type; default: from the plant's vehicle).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// The topics the telemetry comes from.
    #[serde(default = "default_state")]
    pub state_topic: String,
    #[serde(default = "default_sensors")]
    pub sensors_topic: String,
    #[serde(default = "default_actuators")]
    pub actuators_topic: String,
    /// How long a failure injected with MAV_CMD_INJECT_FAILURE lasts [s] (the command has
    /// no duration; flightloop's faults always have one).
    #[serde(default = "default_failure_s")]
    pub failure_s: f64,
    /// The loop an uploaded mission goes to (default: the first loop of a kind in
    /// `MISSION_KINDS`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mission_loop: Option<String>,
    /// Message name -> rate [Hz] of the run's clock, over the defaults (`DEFAULT_RATES`);
    /// 0 turns a message off.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub rates: BTreeMap<String, f64>,
    /// The loops whose live parameters this system lists and sets, and where its missions
    /// may go (default: every loop that is none of `vehicles`').
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loops: Option<Vec<String>>,
    /// `[mavlink.vehicles.<name>]`: the run's other vehicles, each on a system id of its own
    /// through a bridge of its own, with this table's endpoints, commanders, key, failure
    /// duration and rates.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub vehicles: BTreeMap<String, MavlinkVehicle>,
}

/// `[mavlink.vehicles.<name>]`: another vehicle of the run and its MAVLink system.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MavlinkVehicle {
    /// Its system id (1..=255), none other's.
    pub system_id: u8,
    /// Its bridge's own address (default: loopback, any port).
    #[serde(default = "default_bind")]
    pub bind: String,
    /// Its topics (default `<name>/state`, `<name>/sensors`, `<name>/actuators`: a vehicle
    /// whose loops remap their ports under its name, as in configs/two-quads.toml).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_topic: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensors_topic: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuators_topic: Option<String>,
    /// Its home (default: the table's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub home: Option<[f64; 3]>,
    /// "quadrotor" or "fixedwing" (default: from the plant that publishes its state).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// The loop its missions go to (default: the first mission kind among `loops`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mission_loop: Option<String>,
    /// Its loops: whose parameters it lists, where its missions go (default: every loop
    /// with `<name>/` in a topic it reads or writes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loops: Option<Vec<String>>,
}

/// Telemetry messages and their default rates [Hz] (about what PX4 streams to a ground
/// station on a UDP link).
pub const DEFAULT_RATES: &[(&str, f64)] = &[
    ("HEARTBEAT", 1.0),
    ("SYS_STATUS", 1.0),
    ("ATTITUDE", 20.0),
    ("ATTITUDE_QUATERNION", 10.0),
    ("LOCAL_POSITION_NED", 10.0),
    ("GLOBAL_POSITION_INT", 5.0),
    ("VFR_HUD", 4.0),
    ("HIGHRES_IMU", 10.0),
    ("SERVO_OUTPUT_RAW", 5.0),
    ("GPS_RAW_INT", 5.0),
    ("HOME_POSITION", 0.2),
    ("MISSION_CURRENT", 1.0),
];

/// Loop kinds a mission is uploaded to by default (they fly waypoints and take new ones).
pub const MISSION_KINDS: &[&str] = &["quad.position", "fw.guidance"];

/// Vehicle types the bridge knows.
pub const VEHICLES: &[&str] = &["quadrotor", "fixedwing"];

fn default_bind() -> String {
    "127.0.0.1:0".into()
}
fn default_endpoints() -> Vec<String> {
    vec!["127.0.0.1:14550".into()]
}
fn default_system_id() -> u8 {
    1
}
fn default_allowed() -> Vec<u8> {
    vec![255]
}
fn default_home() -> [f64; 3] {
    [47.397742, 8.545594, 488.0]
}
fn default_state() -> String {
    "state".into()
}
fn default_sensors() -> String {
    "sensors".into()
}
fn default_actuators() -> String {
    "actuators".into()
}
fn default_failure_s() -> f64 {
    5.0
}

/// A 64-hex-digit key as its 32 bytes.
pub fn parse_key(hex: &str) -> Result<[u8; 32], String> {
    let hex = hex.trim();
    if hex.len() != 64 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!(
            "give 64 hex digits (a 32-byte key), not {} characters",
            hex.len()
        ));
    }
    let mut key = [0u8; 32];
    for (i, k) in key.iter_mut().enumerate() {
        *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).expect("checked hex");
    }
    Ok(key)
}

impl MavlinkConfig {
    /// The configuration of vehicle `name`'s bridge: this table with the vehicle's own
    /// system, topics and loops (`owned` gives the loops with `<name>/` in a topic, for the
    /// default), and no vehicles of its own. None without `[mavlink.vehicles.<name>]`.
    pub fn for_vehicle(
        &self,
        name: &str,
        owned: impl Fn(&str) -> Vec<String>,
    ) -> Option<MavlinkConfig> {
        let v = self.vehicles.get(name)?;
        let topic =
            |t: &Option<String>, what: &str| t.clone().unwrap_or_else(|| format!("{name}/{what}"));
        Some(MavlinkConfig {
            bind: v.bind.clone(),
            system_id: v.system_id,
            home: v.home.unwrap_or(self.home),
            vehicle: v.vehicle.clone(),
            state_topic: topic(&v.state_topic, "state"),
            sensors_topic: topic(&v.sensors_topic, "sensors"),
            actuators_topic: topic(&v.actuators_topic, "actuators"),
            mission_loop: v.mission_loop.clone(),
            loops: Some(v.loops.clone().unwrap_or_else(|| owned(name))),
            vehicles: BTreeMap::new(),
            ..self.clone()
        })
    }

    /// The configuration of the table's own vehicle's bridge: without `loops`, every loop
    /// of `all` that is none of the vehicles' (`for_vehicle`).
    pub fn for_table(&self, all: &[String], owned: impl Fn(&str) -> Vec<String>) -> MavlinkConfig {
        let mut c = self.clone();
        if c.loops.is_none() && !c.vehicles.is_empty() {
            let theirs: Vec<String> = self
                .vehicles
                .keys()
                .filter_map(|v| self.for_vehicle(v, &owned)?.loops)
                .flatten()
                .collect();
            c.loops = Some(
                all.iter()
                    .filter(|l| !theirs.contains(l))
                    .cloned()
                    .collect(),
            );
        }
        c
    }

    /// Bridges beyond the first: one per `[mavlink.vehicles]` entry.
    pub fn extra_bridges(m: Option<&MavlinkConfig>) -> usize {
        m.map_or(0, |m| m.vehicles.len())
    }

    /// Is loop `name` one of this system's (`loops`, default every loop)?
    pub fn has_loop(&self, name: &str) -> bool {
        self.loops
            .as_ref()
            .is_none_or(|l| l.iter().any(|x| x == name))
    }

    /// The rate of telemetry message `name` [Hz].
    pub fn rate(&self, name: &str) -> f64 {
        self.rates.get(name).copied().unwrap_or_else(|| {
            DEFAULT_RATES
                .iter()
                .find(|(n, _)| *n == name)
                .map_or(0.0, |(_, r)| *r)
        })
    }

    /// The loop missions go to, among the run's (name, kind) loops (this system's).
    pub fn mission_target<'a>(&'a self, loops: &[(&'a str, &'a str)]) -> Option<&'a str> {
        match &self.mission_loop {
            Some(n) => Some(n.as_str()),
            None => loops
                .iter()
                .find(|(n, k)| MISSION_KINDS.contains(k) && self.has_loop(n))
                .map(|(n, _)| *n),
        }
    }

    /// Every problem of the table and its vehicles, each naming its field and the fix.
    /// `topics`: the run's topics; `loops`: its (name, kind) loops; `owned`: the loops with
    /// `<name>/` in a topic (`for_vehicle`).
    pub fn problems(
        &self,
        topics: &[&str],
        loops: &[(&str, &str)],
        owned: impl Fn(&str) -> Vec<String>,
    ) -> Vec<String> {
        let mut p = self.own_problems(topics, loops);
        let mut ids = vec![(self.system_id, "mavlink.system_id".to_string())];
        let mut binds = vec![(self.bind.clone(), "mavlink.bind".to_string())];
        // What a vehicle sets itself; the rest is the table's, checked above.
        const OWN: &[&str] = &[
            "bind",
            "home",
            "vehicle",
            "state_topic",
            "sensors_topic",
            "actuators_topic",
            "mission_loop",
            "loops",
        ];
        for name in self.vehicles.keys() {
            let at = format!("mavlink.vehicles.{name}");
            let v = self
                .for_vehicle(name, &owned)
                .expect("a vehicle of the table");
            for e in v.own_problems(topics, loops) {
                let field = e.trim_start_matches("mavlink.");
                if OWN.iter().any(|f| field.starts_with(&format!("{f}:"))) {
                    p.push(format!("{at}.{field}"));
                }
            }
            if v.loops.as_ref().is_some_and(Vec::is_empty) {
                p.push(format!(
                    "{at}.loops: no loop has \"{name}/\" in a topic; name the vehicle's loops"
                ));
            }
            if v.system_id == 0 || self.allowed_systems.contains(&v.system_id) {
                p.push(format!(
                    "{at}.system_id: {} is the broadcast id or a ground station's (allowed_systems); give another of 1..=255",
                    v.system_id
                ));
            }
            if let Some((_, other)) = ids.iter().find(|(id, _)| *id == v.system_id) {
                p.push(format!(
                    "{at}.system_id: {} is {other}'s too; give each vehicle its own",
                    v.system_id
                ));
            }
            ids.push((v.system_id, format!("{at}.system_id")));
            let fixed = v.bind.parse::<SocketAddr>().is_ok_and(|a| a.port() != 0);
            if let Some((_, other)) = binds.iter().find(|(b, _)| fixed && *b == v.bind) {
                p.push(format!(
                    "{at}.bind: {:?} is {other}'s too; give each bridge its own port (or port 0)",
                    v.bind
                ));
            }
            binds.push((v.bind.clone(), format!("{at}.bind")));
        }
        p
    }

    /// Problems of `home`: a point on the globe at an altitude the standard atmosphere has.
    fn home_problems(&self) -> Vec<String> {
        let mut p = vec![];
        let [lat, lon, alt] = self.home;
        if !(lat.is_finite() && lat.abs() < 89.0) {
            p.push(format!("mavlink.home: latitude {lat} deg; give -89..89"));
        }
        if !(lon.is_finite() && lon.abs() <= 180.0) {
            p.push(format!("mavlink.home: longitude {lon} deg; give -180..180"));
        }
        if !(alt.is_finite() && (-500.0..10_000.0).contains(&alt)) {
            p.push(format!(
                "mavlink.home: altitude {alt} m above mean sea level; give -500..10000"
            ));
        }
        p
    }

    /// Problems of `rates`: messages the bridge sends, at 0 (off) to 1000 Hz.
    fn rate_problems(&self) -> Vec<String> {
        let mut p = vec![];
        for (name, r) in &self.rates {
            if !DEFAULT_RATES.iter().any(|(n, _)| n == name) {
                let names: Vec<&str> = DEFAULT_RATES.iter().map(|(n, _)| *n).collect();
                p.push(format!(
                    "mavlink.rates: no telemetry message {name:?}; the bridge sends {}",
                    names.join(", ")
                ));
            } else if !(r.is_finite() && (0.0..=1000.0).contains(r)) {
                p.push(format!(
                    "mavlink.rates.{name}: {r} Hz; give 0 (off) to 1000"
                ));
            }
        }
        p
    }

    /// Problems of `endpoints`: each an address a datagram reaches one ground station at.
    fn endpoint_problems(&self) -> Vec<String> {
        let mut p = vec![];
        for e in &self.endpoints {
            match e.parse::<SocketAddr>() {
                Err(_) => p.push(format!(
                    "mavlink.endpoints: {e:?} is not an address; give IP:PORT, e.g. \"127.0.0.1:14550\""
                )),
                Ok(a) if a.port() == 0 => p.push(format!(
                    "mavlink.endpoints: {e:?}: port 0 is no destination; give the ground station's port (QGroundControl: 14550)"
                )),
                Ok(a) if a.ip().is_unspecified() || a.ip() == std::net::Ipv4Addr::BROADCAST => {
                    p.push(format!(
                        "mavlink.endpoints: {e:?}: telemetry goes to one ground station's address, not {}; give its IP (on this machine 127.0.0.1)",
                        a.ip()
                    ))
                }
                Ok(_) => {}
            }
        }
        p
    }

    /// A built-in kind flies a mission only if it is a mission kind (a user's kind may, and
    /// says so to the bridge at run time).
    fn mission_loop_problems(&self, loops: &[(&str, &str)]) -> Vec<String> {
        let mut p = vec![];
        if let Some(m) = &self.mission_loop {
            if let Some((_, k)) = loops.iter().find(|(l, _)| l == m) {
                let builtin = k.starts_with("quad.") || k.starts_with("fw.");
                if builtin && !MISSION_KINDS.contains(k) {
                    p.push(format!(
                        "mavlink.mission_loop: loop {m:?} ({k}) flies no mission; give a loop of a mission kind ({})",
                        MISSION_KINDS.join(", ")
                    ));
                }
            }
        }
        p
    }

    /// The problems of the table alone (the first vehicle's bridge).
    fn own_problems(&self, topics: &[&str], loops: &[(&str, &str)]) -> Vec<String> {
        // A kind of the user's may fly missions too (`Loop::flies_mission`), which only its
        // law knows: here the mission loop must exist; a loop that takes none answers no
        // upload.
        let named = self.loops.iter().flatten().map(|n| ("loops", n));
        let mission = self.mission_loop.iter().map(|n| ("mission_loop", n));
        let mut p: Vec<String> = named
            .chain(mission)
            .filter(|(_, n)| !loops.iter().any(|(l, _)| l == n))
            .map(|(field, n)| {
                let names: Vec<&str> = loops.iter().map(|(l, _)| *l).collect();
                format!(
                    "mavlink.{field}: the set has no loop {n:?}; its loops: {}",
                    names.join(", ")
                )
            })
            .collect();
        if self.bind.parse::<SocketAddr>().is_err() {
            p.push(format!(
                "mavlink.bind: {:?} is not an address; give IP:PORT, e.g. \"127.0.0.1:14580\"",
                self.bind
            ));
        }
        if self.endpoints.is_empty() {
            p.push(
                "mavlink.endpoints: empty; name at least one, e.g. [\"127.0.0.1:14550\"]".into(),
            );
        }
        p.extend(self.endpoint_problems());
        p.extend(self.mission_loop_problems(loops));
        if self.system_id == 0 {
            p.push("mavlink.system_id: 0 is the broadcast id; give 1..=255".into());
        }
        if self.allowed_systems.contains(&self.system_id) {
            p.push(format!(
                "mavlink.allowed_systems: {} is the vehicle's own system_id; name the ground stations' ids (QGroundControl: 255)",
                self.system_id
            ));
        }
        if let Some(k) = &self.signing_key {
            if let Err(e) = parse_key(k) {
                p.push(format!("mavlink.signing_key: {e}"));
            }
        }
        p.extend(self.home_problems());
        if let Some(v) = &self.vehicle {
            if !VEHICLES.contains(&v.as_str()) {
                p.push(format!(
                    "mavlink.vehicle: {v:?}; give one of {}",
                    VEHICLES.join(", ")
                ));
            }
        }
        for (field, t) in [
            ("state_topic", &self.state_topic),
            ("sensors_topic", &self.sensors_topic),
            ("actuators_topic", &self.actuators_topic),
        ] {
            if !topics.contains(&t.as_str()) {
                p.push(format!(
                    "mavlink.{field}: the run has no topic {t:?}; its topics: {}",
                    topics.join(", ")
                ));
            }
        }
        if !(self.failure_s.is_finite() && self.failure_s > 0.0 && self.failure_s < 86_400.0) {
            p.push(format!(
                "mavlink.failure_s: {}; give a positive duration under a day [s]",
                self.failure_s
            ));
        }
        p.extend(self.rate_problems());
        p
    }
}

/// What the bridge reports at the end (`mavlink.json`, the report's MAVLink section). Every
/// field has a default: a bridge that never started has only its problems.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct BridgeReport {
    /// The address it was bound to.
    pub bound: String,
    pub system_id: u8,
    /// Telemetry datagrams sent, by message name.
    pub sent: BTreeMap<String, u64>,
    /// Valid packets received, by message name.
    pub received: BTreeMap<String, u64>,
    /// Packets or commands refused, by reason.
    pub refused: BTreeMap<String, u64>,
    /// Commands accepted (also in the run's ledger): "PARAM_SET position.kp = 0.8", ...
    pub accepted: Vec<String>,
    /// Sample to datagram: from a state sample's publication to the datagram made from it
    /// [us] (real time only: in lockstep the sample's stamp is simulated time).
    pub latency_us: Option<BridgeLatency>,
    /// CPU time the bridge used, user and system [s].
    #[serde(default)]
    pub cpu_s: f64,
    pub problems: Vec<String>,
}

/// Percentiles of the bridge's latency [us].
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct BridgeLatency {
    pub count: u64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> MavlinkConfig {
        toml::from_str("").unwrap()
    }

    #[test]
    fn defaults_bind_to_loopback_and_pass() {
        let c = cfg();
        assert_eq!(c.bind, "127.0.0.1:0");
        assert_eq!(c.allowed_systems, vec![255]);
        assert!(c
            .problems(&["state", "sensors", "actuators"], &[], |_| vec![])
            .is_empty());
        let loops = [("plant", "plant"), ("position", "quad.position")];
        assert_eq!(c.mission_target(&loops), Some("position"));
        assert_eq!(c.rate("ATTITUDE"), 20.0);
    }

    #[test]
    fn every_bad_field_is_named() {
        let c: MavlinkConfig = toml::from_str(
            r#"bind = "localhost"
endpoints = ["nowhere"]
system_id = 0
signing_key = "abc"
home = [95.0, 8.0, 400.0]
vehicle = "blimp"
state_topic = "truth"
failure_s = -1.0
rates = { ATTITUDE = -2.0, BATTERY = 1.0 }
mission_loop = "pilot""#,
        )
        .unwrap();
        let p = c
            .problems(
                &["state", "sensors", "actuators"],
                &[("plant", "plant")],
                |_| vec![],
            )
            .join("\n");
        for f in [
            "mavlink.bind",
            "mavlink.endpoints",
            "mavlink.system_id",
            "mavlink.signing_key",
            "mavlink.home: latitude",
            "mavlink.vehicle",
            "mavlink.state_topic",
            "mavlink.failure_s",
            "mavlink.rates.ATTITUDE",
            "no telemetry message \"BATTERY\"",
            "mavlink.mission_loop: the set has no loop \"pilot\"; its loops: plant",
        ] {
            assert!(p.contains(f), "{f} missing from:\n{p}");
        }
    }

    #[test]
    fn each_vehicle_gets_its_own_system_topics_and_loops_and_a_clash_is_named() {
        let c: MavlinkConfig = toml::from_str(
            r#"bind = "127.0.0.1:14580"
[vehicles.b]
system_id = 2
[vehicles.c]
system_id = 2
bind = "127.0.0.1:14580"
state_topic = "truth"
[vehicles.d]
system_id = 255
loops = ["pilot"]"#,
        )
        .unwrap();
        let owned = |v: &str| match v {
            "b" => vec!["plant_b".to_string(), "position_b".to_string()],
            _ => vec![],
        };
        // b: its topics under its name, its loops those with "b/" in a topic.
        let b = c.for_vehicle("b", owned).unwrap();
        assert_eq!(
            (
                b.system_id,
                b.state_topic.as_str(),
                b.actuators_topic.as_str()
            ),
            (2, "b/state", "b/actuators")
        );
        assert_eq!(
            b.loops.as_deref(),
            Some(&["plant_b".into(), "position_b".into()][..])
        );
        assert!(b.has_loop("position_b") && !b.has_loop("position"));
        assert!(b.vehicles.is_empty() && b.endpoints == c.endpoints);
        let loops = [
            ("position", "quad.position"),
            ("position_b", "quad.position"),
        ];
        assert_eq!(b.mission_target(&loops), Some("position_b"));
        // The table's own vehicle: every loop that is none of the vehicles'.
        let all: Vec<String> = ["plant", "position", "plant_b", "position_b"]
            .map(String::from)
            .to_vec();
        let a = c.for_table(&all, owned);
        assert_eq!(
            a.loops.as_deref(),
            Some(&["plant".into(), "position".into()][..])
        );
        assert_eq!(a.mission_target(&loops), Some("position"));
        let topics = [
            "state",
            "sensors",
            "actuators",
            "b/state",
            "b/sensors",
            "b/actuators",
        ];
        let set = [
            ("plant", "plant"),
            ("plant_b", "plant"),
            ("position_b", "quad.position"),
        ];
        let p = c.problems(&topics, &set, owned).join("\n");
        for want in [
            "mavlink.vehicles.c.system_id: 2 is mavlink.vehicles.b.system_id's too",
            "mavlink.vehicles.c.bind: \"127.0.0.1:14580\" is mavlink.bind's too",
            "mavlink.vehicles.c.state_topic: the run has no topic \"truth\"",
            "mavlink.vehicles.c.loops: no loop has \"c/\" in a topic",
            "mavlink.vehicles.d.system_id: 255 is the broadcast id or a ground station's",
            "mavlink.vehicles.d.loops: the set has no loop \"pilot\"",
            "mavlink.vehicles.d.sensors_topic: the run has no topic \"d/sensors\"",
        ] {
            assert!(p.contains(want), "{want} missing from:\n{p}");
        }
        // b is right: no problem is b's.
        assert!(
            !p.lines().any(|l| l.starts_with("mavlink.vehicles.b.")),
            "{p}"
        );
    }

    #[test]
    fn a_bridge_that_never_bound_is_said_to_have_run_no_bridge() {
        let summary = serde_json::json!({
            "problems": ["the MAVLink bridge failed before it was ready (exit status: 1)"]
        });
        let md = render("mavlink", &summary);
        assert!(
            md.contains(
                "## MAVLink\n\nNo bridge ran: the MAVLink bridge failed before it was ready"
            ),
            "{md}"
        );
        assert!(!md.contains("System 0 on ,"), "{md}");
        let vehicles = serde_json::json!({"b": {"bound": "127.0.0.1:14581", "system_id": 2}});
        let md = render("mavlink_vehicles", &vehicles);
        assert!(
            md.contains("## MAVLink: vehicle b\n\nSystem 2 on 127.0.0.1:14581"),
            "{md}"
        );
    }

    #[test]
    fn a_field_the_table_does_not_have_is_named_with_where_the_fields_are() {
        let set: LoopSet = flightloop_runtime::config::parse(
            "[run]\nname = \"t\"\nduration_s = 1.0\n[[loop]]\nname = \"a\"\nkind = \"synthetic\"\nrate_hz = 10\n[mavlink]\nrate = { ATTITUDE = 5.0 }\n[mavlink.vehicles.b]\nsystem_id = 2\n",
            None,
        )
        .unwrap();
        let p = check(set.tool("mavlink").unwrap(), &set, &[]).join("\n");
        assert!(
            p.starts_with("mavlink: unknown field `rate`, expected one of"),
            "{p}"
        );
        assert!(
            p.ends_with("docs/mavlink.md lists the table's fields"),
            "{p}"
        );
        // A table that does not read starts no bridge; one that does, one per vehicle.
        let r = Resolved {
            set: set.clone(),
            topics: BTreeMap::new(),
            remote_loops: 0,
        };
        assert!(processes(set.tool("mavlink").unwrap(), &r).is_empty());
        assert_eq!((table().extra_subscribers)(set.tool("mavlink").unwrap()), 0);
        let good: toml::Value = toml::from_str("[vehicles.b]\nsystem_id = 2\n").unwrap();
        assert_eq!((table().extra_subscribers)(&good), 1);
        let p = processes(&good, &r);
        assert_eq!(
            p.iter()
                .map(|p| (p.args.join(" "), p.summary_file.as_str(), p.report_key))
                .collect::<Vec<_>>(),
            [
                (String::new(), "mavlink.json", "mavlink"),
                (
                    "--vehicle b".to_string(),
                    "mavlink-b.json",
                    "mavlink_vehicles"
                )
            ]
        );
    }

    #[test]
    fn a_key_is_32_bytes_of_hex() {
        let k = parse_key(&"0f".repeat(32)).unwrap();
        assert_eq!(k, [0x0f; 32]);
        assert!(parse_key(&"0g".repeat(32)).is_err());
        assert!(parse_key("00").is_err());
    }
}
