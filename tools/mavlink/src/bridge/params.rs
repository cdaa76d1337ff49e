//! The MAVLink parameter protocol over the loops' live parameters: each live parameter of
//! each loop is one MAVLink parameter, named `loop.name` (shortened to MAVLink's 16
//! characters where needed), a REAL32 with the value the loop publishes on `params/<loop>`.

use flightloop_runtime::config::Resolved;
use flightloop_runtime::param::ParamSpec;

/// MAVLink's longest parameter id.
pub const ID_LEN: usize = 16;

/// One live parameter as a MAVLink parameter.
#[derive(Debug, Clone)]
pub struct LiveParam {
    /// The MAVLink id.
    pub id: String,
    pub loop_name: String,
    /// Its index in the kind's parameter table (what `ParamSet` carries).
    pub index: usize,
    /// Its index among the kind's live parameters (in `ParamState::values`).
    pub live_index: usize,
    pub spec: &'static ParamSpec,
    /// Its value at the start: the loop's config, else the kind's default (what the bridge
    /// answers until the loop has published its live values).
    pub configured: f64,
}

/// The MAVLink id of parameter `name` of loop `loop_name`: `loop.name`, with the loop's name
/// cut so that the whole fits 16 characters; `None` if even a one-letter loop name does not
/// fit, or the id is taken.
pub fn param_id(loop_name: &str, name: &str, taken: &[String]) -> Option<String> {
    let full = format!("{loop_name}.{name}");
    let id = match full.len() <= ID_LEN {
        true => full,
        false => {
            let room = ID_LEN.checked_sub(name.len() + 1).filter(|&r| r > 0)?;
            let cut: String = loop_name.chars().take(room).collect();
            format!("{cut}.{name}")
        }
    };
    (!taken.contains(&id)).then_some(id)
}

/// Every live parameter of the run's loops, in the loops' order, and the ones that could
/// not get an id (a problem for the report).
pub fn table(r: &Resolved, cfg: &crate::config::MavlinkConfig) -> (Vec<LiveParam>, Vec<String>) {
    let (mut out, mut problems) = (vec![], vec![]);
    let mut taken: Vec<String> = vec![];
    for lp in r.set.loops.iter().filter(|l| cfg.has_loop(&l.name)) {
        let Some((kind, _)) = flightloop_runtime::registry::find(&lp.kind) else {
            continue;
        };
        let mut k = 0;
        for (index, spec) in kind.params.iter().enumerate() {
            if !spec.live {
                continue;
            }
            match param_id(&lp.name, spec.name, &taken) {
                Some(id) => {
                    taken.push(id.clone());
                    let number = |v: &toml::Value| {
                        v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
                    };
                    let configured = lp
                        .params
                        .get(spec.name)
                        .and_then(number)
                        .or_else(|| spec.default_value().as_ref().and_then(number))
                        .unwrap_or(f64::NAN);
                    out.push(LiveParam {
                        id,
                        loop_name: lp.name.clone(),
                        index,
                        live_index: k,
                        spec,
                        configured,
                    });
                }
                None => problems.push(format!(
                    "parameter {}.{} has no MAVLink id of 16 characters that is not taken; rename the loop",
                    lp.name, spec.name
                )),
            }
            k += 1;
        }
    }
    (out, problems)
}

/// The id as MAVLink's 16-byte field (NUL-padded; no NUL when it is 16 long).
pub fn id_bytes(id: &str) -> [u8; ID_LEN] {
    let mut b = [0u8; ID_LEN];
    let n = id.len().min(ID_LEN);
    b[..n].copy_from_slice(&id.as_bytes()[..n]);
    b
}

/// The id of a 16-byte field.
pub fn id_of(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kinds of the shipped loop sets (the binary's built-in registry has them too).
    fn infos() -> Vec<flightloop_runtime::config::KindInfo> {
        use flightloop_runtime::registry::{installed_or, Registry};
        installed_or(|| {
            Registry::new()
                .with(flightloop_runtime::synthetic::kinds())
                .with(flightloop_stack::plant::kinds())
                .with(flightloop_stack::kinds())
                .with_tool_table(crate::config::table())
        });
        flightloop_runtime::registry::infos()
    }

    #[test]
    fn ids_fit_sixteen_characters_and_stay_unique() {
        assert_eq!(param_id("position", "kp", &[]).unwrap(), "position.kp");
        let id = param_id("position", "v_max_xy", &[]).unwrap();
        assert_eq!(id, "positio.v_max_xy");
        assert_eq!(id.len(), 16);
        assert!(param_id("position", "v_max_xy", &[id]).is_none());
        assert!(param_id("a", "a_name_far_too_long", &[]).is_none());
    }

    #[test]
    fn the_default_mission_has_an_id_for_every_live_parameter() {
        let set =
            flightloop_runtime::config::parse(flightloop_stack::DEFAULT_CONFIG, None).unwrap();
        let r = flightloop_runtime::config::validate(set, &infos(), 64, None).unwrap();
        let every_loop: crate::config::MavlinkConfig = toml::from_str("").unwrap();
        let (t, problems) = table(&r, &every_loop);
        assert!(problems.is_empty(), "{problems:?}");
        let ids: Vec<&str> = t.iter().map(|p| p.id.as_str()).collect();
        for want in ["position.kp", "velocity.kp_xy", "attitude.wn"] {
            assert!(ids.contains(&want), "{want} not in {ids:?}");
        }
        // Before a loop has published its live values, each is its configured or default
        // one (velocity.kp_z: the kind's 3.0), not NaN.
        let kp_z = t.iter().find(|p| p.id == "velocity.kp_z").unwrap();
        assert_eq!(kp_z.configured, 3.0);
        assert_eq!(id_of(&id_bytes("attitude.wn")), "attitude.wn");
    }

    /// Each vehicle of `[mavlink.vehicles]` is one more bridge: one more subscriber slot on
    /// every topic and one more publisher of the control topic, besides the tools'.
    #[test]
    fn each_further_vehicle_takes_a_subscriber_slot_and_a_control_publisher() {
        let two = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/two-quads.toml"
        ))
        .unwrap();
        let set = &two[..two.find("[zenoh]").unwrap()];
        let resolve = |extra: &str| {
            let s = flightloop_runtime::config::parse(&format!("{set}\n[mavlink]\n{extra}"), None)
                .unwrap();
            flightloop_runtime::config::validate(s, &infos(), 64, None).unwrap()
        };
        let (one, two) = (
            resolve(""),
            resolve("[mavlink.vehicles.b]\nsystem_id = 2\n"),
        );
        // Every topic keeps room for its loops and every tool, the extra bridge among them
        // (a topic's slots never fall under iceoryx2's default, so on these few-reader
        // topics the count itself may not move).
        for (name, t) in &two.topics {
            let least = t.subscribers.len() + flightloop_runtime::config::TOOL_SUBSCRIBERS + 1;
            assert!(t.qos.max_subscribers >= least, "{name}: {:?}", t.qos);
        }
        let control = flightloop_runtime::node::control_qos;
        assert_eq!(
            control(&two).max_publishers,
            control(&one).max_publishers + 1
        );
        assert_eq!(
            control(&two).max_subscribers,
            control(&one).max_subscribers + 1
        );
    }
}
