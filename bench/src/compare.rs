//! `flightloop bench compare OLD.json NEW.json`: the latency regression gate.
//!
//! Every benchmark JSON holds `series`, each with the percentiles of every repeat and of all
//! repeats merged. For each series in both files the gate compares the chosen percentile of
//! the merged run. The allowed change is the threshold plus the measured spread: the larger
//! of the two files' repeat-to-repeat spreads ((max - min) / median of that percentile over
//! the repeats). A series regressed when NEW > OLD x (1 + allowed); the command then exits 1.
//! On a noisy machine a single-repeat file has no spread to offer: the threshold alone
//! applies, and the verdict says so.

use serde::Serialize;
use serde_json::Value;

/// The verdict on one series.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    pub bench: String,
    pub series: String,
    pub old_ns: f64,
    pub new_ns: f64,
    /// new / old.
    pub ratio: f64,
    /// Allowed relative increase (threshold + spread).
    pub allowed: f64,
    pub spread: f64,
    pub regressed: bool,
}

fn field<'a>(v: &'a Value, key: &str) -> Option<&'a Value> {
    v.as_object()?.get(key)
}

fn spread(series: &Value, pct: &str) -> f64 {
    let mut vals: Vec<f64> = field(series, "repeats")
        .and_then(Value::as_array)
        .map(|r| r.iter().filter_map(|p| field(p, pct)?.as_f64()).collect())
        .unwrap_or_default();
    if vals.len() < 2 {
        return 0.0;
    }
    vals.sort_by(f64::total_cmp);
    let med = vals[vals.len() / 2];
    if med <= 0.0 {
        return 0.0;
    }
    (vals[vals.len() - 1] - vals[0]) / med
}

/// The percentiles a comparison may be made at (`bench compare --percentile`).
pub const PERCENTILES: [&str; 6] = ["p50", "p90", "p99", "p999", "max", "mean"];

/// Compares two benchmark results at percentile `pct` (one of [`PERCENTILES`]).
pub fn compare(
    old: &Value,
    new: &Value,
    pct: &str,
    threshold: f64,
) -> Result<Vec<Verdict>, String> {
    if !PERCENTILES.contains(&pct) {
        return Err(format!(
            "--percentile {pct:?}: use p50, p90, p99, p999, max or mean"
        ));
    }
    if !(threshold.is_finite() && threshold >= 0.0) {
        return Err(format!(
            "--threshold {threshold}: must be a fraction >= 0 (0.1 = 10 %)"
        ));
    }
    let bench = |v: &Value| {
        field(v, "bench")
            .and_then(Value::as_str)
            .unwrap_or("?")
            .to_string()
    };
    let (bo, bn) = (bench(old), bench(new));
    if bo != bn {
        return Err(format!(
            "OLD is a {bo:?} benchmark and NEW a {bn:?} one: compare like with like"
        ));
    }
    let series = |v: &Value, which: &str| -> Result<Vec<Value>, String> {
        field(v, "series")
            .and_then(Value::as_array)
            .cloned()
            .ok_or_else(|| format!("{which}: no \"series\" array: not a flightloop bench JSON"))
    };
    let (so, sn) = (series(old, "OLD")?, series(new, "NEW")?);
    let mut out = vec![];
    for n in &sn {
        let Some(name) = field(n, "name").and_then(Value::as_str) else {
            continue;
        };
        let Some(o) = so
            .iter()
            .find(|o| field(o, "name").and_then(Value::as_str) == Some(name))
        else {
            continue;
        };
        let get = |s: &Value| {
            field(s, "all")
                .and_then(|a| field(a, pct))
                .and_then(Value::as_f64)
        };
        let (Some(old_ns), Some(new_ns)) = (get(o), get(n)) else {
            return Err(format!("series {name:?}: no all.{pct} in both files"));
        };
        let sp = spread(o, pct).max(spread(n, pct));
        let allowed = threshold + sp;
        let ratio = if old_ns > 0.0 {
            new_ns / old_ns
        } else {
            f64::INFINITY
        };
        out.push(Verdict {
            bench: bn.clone(),
            series: name.to_string(),
            old_ns,
            new_ns,
            ratio,
            allowed,
            spread: sp,
            regressed: ratio > 1.0 + allowed,
        });
    }
    if out.is_empty() {
        return Err("no series in common between OLD and NEW".into());
    }
    Ok(out)
}

/// The verdicts as a markdown table.
pub fn render(v: &[Verdict], pct: &str) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| bench | series | old {pct} us | new {pct} us | new / old | allowed | verdict |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for x in v {
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {:.2} | {:.3} | +{:.0} % (spread {:.0} %) | {} |",
            x.bench,
            x.series,
            x.old_ns / 1e3,
            x.new_ns / 1e3,
            x.ratio,
            x.allowed * 100.0,
            x.spread * 100.0,
            if x.regressed { "**REGRESSED**" } else { "ok" }
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn bench(p50s: &[u64]) -> Value {
        let all = p50s.iter().sum::<u64>() / p50s.len() as u64;
        json!({
            "bench": "ipc",
            "series": [{
                "name": "bus",
                "repeats": p50s.iter().map(|p| json!({"p50": p, "p99": p * 2})).collect::<Vec<_>>(),
                "all": {"p50": all, "p99": all * 2}
            }]
        })
    }

    #[test]
    fn a_regression_beyond_threshold_and_spread_fails() {
        // Tight repeats (spread 2 %): +30 % at p50 is beyond 10 % + 2 %.
        let old = bench(&[1000, 1010, 1020]);
        let new = bench(&[1300, 1310, 1320]);
        let v = compare(&old, &new, "p50", 0.10).unwrap();
        assert_eq!(v.len(), 1);
        assert!(v[0].regressed, "{v:?}");
        assert!((v[0].spread - 20.0 / 1010.0).abs() < 1e-9);
        assert!((v[0].ratio - 1310.0 / 1010.0).abs() < 1e-9);
    }

    #[test]
    fn a_change_within_the_measured_spread_passes() {
        // Old repeats spread 1000..1500 (spread 40 % of the 1250 median): +30 % passes.
        let old = bench(&[1000, 1250, 1500]);
        let new = bench(&[1600, 1625, 1650]);
        let v = compare(&old, &new, "p50", 0.10).unwrap();
        assert!(!v[0].regressed, "{v:?}");
        assert!((v[0].allowed - 0.5).abs() < 1e-9);
        // An improvement is never a regression.
        let v = compare(&new, &old, "p99", 0.0).unwrap();
        assert!(!v[0].regressed);
    }

    #[test]
    fn single_repeat_files_use_the_threshold_alone() {
        let v = compare(&bench(&[1000]), &bench(&[1150]), "p50", 0.10).unwrap();
        assert_eq!(v[0].spread, 0.0);
        assert!(v[0].regressed);
        let v = compare(&bench(&[1000]), &bench(&[1090]), "p50", 0.10).unwrap();
        assert!(!v[0].regressed);
    }

    #[test]
    fn mismatched_or_malformed_inputs_are_refused_with_a_reason() {
        let mut other = bench(&[1000]);
        other["bench"] = json!("wakeup");
        assert!(compare(&bench(&[1000]), &other, "p50", 0.1)
            .unwrap_err()
            .contains("compare like with like"));
        assert!(
            compare(&bench(&[1000]), &json!({"bench": "ipc"}), "p50", 0.1)
                .unwrap_err()
                .contains("no \"series\"")
        );
        assert!(compare(&bench(&[1000]), &bench(&[1000]), "p42", 0.1)
            .unwrap_err()
            .contains("--percentile"));
        assert!(compare(&bench(&[1000]), &bench(&[1000]), "p50", -1.0).is_err());
    }
}
