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

/// The longest wait or window a command takes [s]: a day.
pub const MAX_WAIT_S: f64 = 86_400.0;

/// A positive duration up to a day (`echo --timeout`, `hz --window`, `top --period`, `param
/// set --timeout`): what [`seconds`] reads, finite, above 0 and at most [`MAX_WAIT_S`].
pub fn period(text: &str) -> Result<f64, String> {
    let v = seconds(text)?;
    if v.is_finite() && v > 0.0 && v <= MAX_WAIT_S {
        Ok(v)
    } else {
        Err(format!(
            "{text:?}: give a positive duration up to a day, e.g. 2, 2s or 500ms"
        ))
    }
}

/// A count of one or more (`echo --count`, `hz --count`).
pub fn count(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("{text:?}: give a whole number of at least 1")),
    }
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

    #[test]
    fn a_period_is_positive_finite_and_at_most_a_day() {
        assert_eq!(super::period("500ms"), Ok(0.5));
        assert_eq!(super::period("86400"), Ok(86_400.0));
        for bad in ["-1", "0", "nan", "inf", "1e30", "86401"] {
            let e = super::period(bad).unwrap_err();
            assert!(
                e.contains("give a positive duration up to a day"),
                "{bad}: {e}"
            );
        }
        assert_eq!(super::count("1"), Ok(1));
        assert!(super::count("0").unwrap_err().contains("at least 1"));
        assert!(super::count("-3").is_err());
    }
}
