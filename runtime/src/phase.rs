//! `phase = "auto"`: release offsets from measured response times.
//!
//! A loop reads its inputs' newest samples at its release. Released on the same grid point
//! as its producer, it gets the previous period's sample (input age about one producer
//! period); released just after the producer has published, it gets the fresh one. The
//! supervisor runs the loop set for a short warm-up with the auto loops at phase 0, reads the
//! producers' response-time percentiles from the warm-up's report, and sets
//!
//!   phase(loop) = phase(producer) + response_p99(producer) + margin   (mod the loop's period)
//!
//! where the producer is the publisher of the loop's fastest input (ties: the first port
//! declared). The p99 keeps one release in a hundred from reading the older sample; the
//! margin covers the hand-over through shared memory.

use crate::config::Resolved;
use crate::report::LoopReport;

/// Added to the producer's response p99 [ns].
pub const MARGIN_NS: u64 = 20_000;

pub use crate::report::AutoPhase;

/// The loops of `resolved` with `phase = "auto"`.
pub fn auto_loops(resolved: &Resolved) -> Vec<String> {
    resolved
        .set
        .loops
        .iter()
        .filter(|l| l.phase.as_deref() == Some("auto"))
        .map(|l| l.name.clone())
        .collect()
}

/// Phases for the auto loops from a warm-up run's loop reports; loops are settled in
/// dependency order (an auto loop whose producer is also auto takes the producer's new
/// phase).
pub fn choose(resolved: &Resolved, warmup: &[LoopReport]) -> Result<Vec<AutoPhase>, String> {
    let auto = auto_loops(resolved);
    let mut phase_of: std::collections::BTreeMap<String, u64> = resolved
        .set
        .loops
        .iter()
        .map(|l| (l.name.clone(), l.phase_us))
        .collect();
    let mut out: Vec<AutoPhase> = vec![];
    // At most one pass per auto loop: a producer chain settles front to back.
    for _ in 0..auto.len() {
        out.clear();
        for name in &auto {
            let lp = resolved.loop_named(name).expect("auto loop exists");
            let producer = fastest_producer(resolved, name)
                .ok_or_else(|| format!("loop {name:?}: phase = \"auto\" needs an input whose producer is a loop of the set"))?;
            let p = warmup
                .iter()
                .find(|l| l.name == producer)
                .filter(|l| l.response_ns.count > 0)
                .ok_or_else(|| {
                    format!("loop {name:?}: the warm-up measured no response time of its producer {producer:?}")
                })?;
            let pp = phase_of[&producer] * 1000;
            let at = (pp + p.response_ns.p99 + MARGIN_NS) % lp.period_ns();
            let phase_us = at / 1000;
            out.push(AutoPhase {
                loop_name: name.clone(),
                producer: producer.clone(),
                producer_phase_us: pp / 1000,
                producer_response_p99_us: p.response_ns.p99 / 1000,
                phase_us,
            });
        }
        for a in &out {
            phase_of.insert(a.loop_name.clone(), a.phase_us);
        }
    }
    Ok(out)
}

/// The publisher of `name`'s input with the shortest producer period.
fn fastest_producer(resolved: &Resolved, name: &str) -> Option<String> {
    let mut best: Option<(u64, String)> = None;
    for t in resolved.topics.values() {
        if !t.subscribers.iter().any(|(l, _)| l == name) {
            continue;
        }
        for (publisher, _) in &t.publishers {
            if publisher == name {
                continue;
            }
            let period = resolved.loop_named(publisher)?.period_ns();
            if best.as_ref().is_none_or(|(p, _)| period < *p) {
                best = Some((period, publisher.clone()));
            }
        }
    }
    best.map(|(_, n)| n)
}

/// `resolved` with the chosen phases written in (and `phase` cleared).
pub fn apply(resolved: &Resolved, phases: &[AutoPhase]) -> Resolved {
    let mut r = resolved.clone();
    for l in r.set.loops.iter_mut() {
        if let Some(a) = phases.iter().find(|a| a.loop_name == l.name) {
            l.phase_us = a.phase_us;
            l.phase = None;
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{self, KindInfo, PortDecl};
    use crate::report::Report;
    use crate::stats::Percentiles;

    fn decl(port: &'static str, topic: &'static str) -> PortDecl {
        PortDecl {
            port,
            default_topic: topic,
            command: false,
            depth: 1,
            optional: false,
            msg: None,
        }
    }

    #[test]
    fn an_auto_loop_is_released_after_its_fastest_producer_has_published() {
        let kinds = vec![
            KindInfo {
                params: &[],
                name: "src",
                description: "",
                inputs: vec![],
                outputs: vec![decl("out", "fast")],
            },
            KindInfo {
                params: &[],
                name: "slow",
                description: "",
                inputs: vec![],
                outputs: vec![decl("out", "slow")],
            },
            KindInfo {
                params: &[],
                name: "mid",
                description: "",
                inputs: vec![decl("a", "slow"), decl("b", "fast")],
                outputs: vec![decl("out", "mid")],
            },
            KindInfo {
                params: &[],
                name: "last",
                description: "",
                inputs: vec![decl("a", "mid")],
                outputs: vec![],
            },
        ];
        let text = r#"
            [run]
            name = "t"
            duration_s = 1.0
            base_rate_hz = 1000
            [[loop]]
            name = "src"
            kind = "src"
            rate_hz = 1000
            phase_us = 100
            [[loop]]
            name = "slow"
            kind = "slow"
            rate_hz = 50
            [[loop]]
            name = "mid"
            kind = "mid"
            rate_hz = 500
            phase = "auto"
            [[loop]]
            name = "last"
            kind = "last"
            rate_hz = 500
            phase = "auto"
        "#;
        let set: config::LoopSet = toml::from_str(text).unwrap();
        let r = config::validate(set, &kinds, 2, None).unwrap();
        let lr = |name: &str, p99: u64| LoopReport {
            name: name.into(),
            response_ns: Percentiles {
                count: 100,
                p99,
                ..Default::default()
            },
            ..Default::default()
        };
        let warm = Report {
            loops: vec![
                lr("src", 130_000),
                lr("slow", 5_000),
                lr("mid", 400_000),
                lr("last", 1),
            ],
            ..Default::default()
        };
        let ph = choose(&r, &warm.loops).unwrap();
        // mid follows src (1 kHz, not the 50 Hz producer): 100 + 130 + 20 us.
        assert_eq!(ph[0].producer, "src");
        assert_eq!(ph[0].phase_us, 250);
        // last follows mid at its new phase: 250 + 400 + 20 = 670 us, inside its 2 ms period.
        assert_eq!(ph[1].producer, "mid");
        assert_eq!(ph[1].phase_us, 670);
        let applied = apply(&r, &ph);
        assert_eq!(applied.loop_named("last").unwrap().phase_us, 670);
        assert!(applied.loop_named("last").unwrap().phase.is_none());
        // Without its producer's response time the choice is refused, not guessed.
        let warm = Report {
            loops: vec![lr("slow", 5_000)],
            ..Default::default()
        };
        assert!(choose(&r, &warm.loops).unwrap_err().contains("\"src\""));
    }

    #[test]
    fn phase_accepts_only_auto_and_not_with_phase_us() {
        let kinds = vec![KindInfo {
            params: &[],
            name: "src",
            description: "",
            inputs: vec![],
            outputs: vec![decl("out", "fast")],
        }];
        for (extra, what) in [
            ("phase = \"early\"", "only value is \"auto\""),
            ("phase = \"auto\"\nphase_us = 10", "both given"),
        ] {
            let text = format!(
                "[run]\nname = \"t\"\nduration_s = 1.0\nbase_rate_hz = 1000\n[[loop]]\nname = \"src\"\nkind = \"src\"\nrate_hz = 1000\n{extra}\n"
            );
            let set: config::LoopSet = toml::from_str(&text).unwrap();
            let e = config::validate(set, &kinds, 2, None)
                .unwrap_err()
                .to_string();
            assert!(e.contains("loop[0] \"src\".phase:"), "names the field: {e}");
            assert!(e.contains(what), "{e}");
        }
    }
}
