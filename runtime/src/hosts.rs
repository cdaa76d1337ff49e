//! `[[loop]] host`: one loop set over several computers. The hard-rate loops stay on
//! iceoryx2 within a host; the topics that cross hosts go through one bridge per host, the
//! Zenoh tool's (`[zenoh]`, which the runtime keeps raw: tools/zenoh reads and checks it).
//! This is the hosts' names and their checks; `split` is what each host runs.

/// The host of a loop without `host` (and of `flightloop run` without `--host`).
pub const MAIN_HOST: &str = "main";

/// Every host of the loops (name, host) in order, `main` first when a loop runs there.
pub fn host_names(loops: &[(&str, Option<&str>)]) -> Vec<String> {
    let mut h: Vec<String> = vec![];
    for (_, host) in loops {
        let n = host.unwrap_or(MAIN_HOST).to_string();
        if !h.contains(&n) {
            h.push(n);
        }
    }
    h.sort_by_key(|n| (n != MAIN_HOST, n.clone()));
    h
}

/// Problems of a set's hosts (its loops' (name, host)), each naming its field and the fix:
/// a host's name, and loops on several hosts without the `[zenoh]` table that connects
/// them (`zenoh`: whether the set has one; the Zenoh tool checks what it says).
pub fn problems(zenoh: bool, loops: &[(&str, Option<&str>)]) -> Vec<String> {
    let mut p = vec![];
    let names = host_names(loops);
    for (i, (name, host)) in loops.iter().enumerate() {
        if let Some(h) = host {
            if !valid_name(h) {
                p.push(format!(
                    "loop[{i}] {name:?}.host: {h:?}; give letters, digits, '-' and '_'"
                ));
            }
        }
    }
    if !zenoh && names.len() > 1 {
        p.push(format!(
            "loop set: its loops run on {} hosts ({}), which only a [zenoh] table connects; add one (see docs/zenoh.md)",
            names.len(),
            names.join(", ")
        ));
    }
    p
}

/// A name a host, vehicle or monitor may have: letters, digits, `-` and `_` (a key segment
/// of Zenoh's and a file name's part).
pub fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}
