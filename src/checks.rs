//! The chapter's design checks on a built loop set, before it runs: successive loop closure
//! (section 1.3.3: every inner loop several times faster than the loop that sets its
//! reference, every loop well below its own rate) and what each loop found about its own
//! design at start-up (an LQG's fragility, ...). They go to `flightloop check`, to stderr
//! before a run, and into the report's "Design checks"; they do not change the timing verdict.

use flightloop_runtime::config::Resolved;
use flightloop_runtime::node::Bandwidth;
use std::collections::{BTreeSet, VecDeque};

/// What the preflight learnt from one built loop.
pub struct BuiltLoop {
    pub name: String,
    pub rate_hz: u32,
    pub bandwidths: Vec<Bandwidth>,
    pub warnings: Vec<String>,
}

/// Inner over outer bandwidth below which a pair is reported (the chapter: 3-5).
pub const MIN_SEPARATION: f64 = 3.0;

/// A loop's bandwidth may be at most this fraction of its Nyquist frequency (pi rate rad/s).
pub const NYQUIST_FRACTION: f64 = 0.1;

/// The findings, one line each.
pub fn design_checks(resolved: &Resolved, built: &[BuiltLoop]) -> Vec<String> {
    let mut out = vec![];
    for l in built {
        out.extend(l.warnings.iter().map(|w| format!("loop {:?}: {w}", l.name)));
        let limit = NYQUIST_FRACTION * std::f64::consts::PI * l.rate_hz as f64;
        for b in &l.bandwidths {
            if b.rad_s > limit {
                out.push(format!(
                    "loop {:?}: its {} bandwidth {:.2} rad/s is above a tenth of its Nyquist frequency (pi x {} Hz / 10 = {limit:.2} rad/s); run it faster or lower its gains",
                    l.name, b.channel, b.rad_s, l.rate_hz
                ));
            }
        }
    }
    for outer in built {
        for b in outer.bandwidths.iter().filter(|b| !b.drives.is_empty()) {
            for (inner, ib) in inner_loops(resolved, built, &outer.name, b.drives) {
                let ratio = ib.rad_s / b.rad_s;
                if ratio < MIN_SEPARATION {
                    out.push(format!(
                        "successive loop closure: loop {:?} ({}, {:.2} rad/s) is only {ratio:.1}x as fast as loop {:?} ({}, {:.2} rad/s), which sets its reference; the chapter wants each inner loop 3-5x faster (section 1.3.3)",
                        inner.name, ib.channel, ib.rad_s, outer.name, b.channel, b.rad_s
                    ));
                }
            }
        }
    }
    out
}

/// The channels named in `drives` of the loops downstream of loop `from`: breadth first over
/// the topics it publishes, through loops that do not close such a channel themselves
/// (an autopilot passing the bank on), stopping at loops that read a command topic (the
/// plant: beyond it the graph closes on itself).
fn inner_loops<'a>(
    resolved: &Resolved,
    built: &'a [BuiltLoop],
    from: &str,
    drives: &[&str],
) -> Vec<(&'a BuiltLoop, &'a Bandwidth)> {
    let mut found = vec![];
    let mut seen = BTreeSet::from([from.to_string()]);
    let mut queue = VecDeque::from([from.to_string()]);
    while let Some(name) = queue.pop_front() {
        for t in resolved.topics.values() {
            if !t.publishers.iter().any(|p| p.0 == name) {
                continue;
            }
            for (reader, _) in &t.subscribers {
                if !seen.insert(reader.clone()) {
                    continue;
                }
                let Some(l) = built.iter().find(|l| &l.name == reader) else {
                    continue;
                };
                let hits: Vec<&Bandwidth> = l
                    .bandwidths
                    .iter()
                    .filter(|b| drives.contains(&b.channel))
                    .collect();
                if !hits.is_empty() {
                    found.extend(hits.into_iter().map(|b| (l, b)));
                    continue;
                }
                let reads_command = resolved
                    .topics
                    .values()
                    .any(|t| t.qos.command && t.subscribers.iter().any(|s| &s.0 == reader));
                if !reads_command {
                    queue.push_back(reader.clone());
                }
            }
        }
    }
    found
}
