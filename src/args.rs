//! The closed sets of values and the parsers of the command line, so that every command takes
//! a duration the same way and clap lists the possible values of a closed set in its help and
//! in its error. The sets themselves come from where they are defined (fault kinds and jitter
//! distributions from the runtime's fault module); the ones defined here are the command
//! line's own.

/// Sides a topic fault acts on (`inject --side`, a fault's `side`).
pub const SIDES: [&str; 2] = ["publish", "receive"];

/// What `check` takes as a loop's worst case (`check --percentile`, `sched::Pick`).
pub const WORST_CASES: [&str; 3] = ["p99", "p99.9", "max"];

/// A duration in seconds: `2`, `2s`, `1.5s` or `500ms`.
pub fn seconds(text: &str) -> Result<f64, String> {
    let t = text.trim();
    let (num, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1.0)
    } else {
        (t, 1.0)
    };
    num.trim()
        .parse::<f64>()
        .map(|v| v * scale)
        .map_err(|_| format!("{text:?}: give seconds, e.g. 2, 2s or 500ms"))
}

/// The embedded default loop set (`flightloop run` without a config): the quadrotor mission.
pub use flightloop_stack::DEFAULT_CONFIG;

#[cfg(test)]
mod tests {
    #[test]
    fn durations_take_units() {
        assert_eq!(super::seconds("2"), Ok(2.0));
        assert_eq!(super::seconds("2s"), Ok(2.0));
        assert_eq!(super::seconds("500ms"), Ok(0.5));
        assert_eq!(
            super::seconds("-1"),
            Ok(-1.0),
            "refused later, with the option named"
        );
        assert!(super::seconds("2 min").unwrap_err().contains("500ms"));
    }
}
