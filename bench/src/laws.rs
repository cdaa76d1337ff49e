//! `bench laws`: the criterion results (plant, laws, design functions, runtime paths)
//! summarised into one table and a JSON with one series per benchmark (median and mean
//! point estimates in ns; the 95 % interval of the median as the spread).

use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::Path;

use crate::machine;

#[derive(Serialize)]
struct LawsResult {
    bench: &'static str,
    machine: crate::Machine,
    series: Vec<serde_json::Value>,
}

/// Reads `<dir>/<bench>/new/{benchmark,estimates}.json` of every criterion benchmark.
pub fn run(dir: &Path, out: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        bail!(
            "{}: no criterion results; run `cargo bench -p flightloop-loops -p flightloop-plant -p flightloop-bench` first",
            dir.display()
        );
    };
    let mut rows = vec![];
    for e in entries.flatten() {
        let new = e.path().join("new");
        let (Ok(b), Ok(est)) = (
            std::fs::read_to_string(new.join("benchmark.json")),
            std::fs::read_to_string(new.join("estimates.json")),
        ) else {
            continue;
        };
        let b: serde_json::Value = serde_json::from_str(&b).context("benchmark.json")?;
        let est: serde_json::Value = serde_json::from_str(&est).context("estimates.json")?;
        let name = b["full_id"].as_str().unwrap_or("?").to_string();
        let med = est["median"]["point_estimate"].as_f64().unwrap_or(f64::NAN);
        let lo = est["median"]["confidence_interval"]["lower_bound"]
            .as_f64()
            .unwrap_or(med);
        let hi = est["median"]["confidence_interval"]["upper_bound"]
            .as_f64()
            .unwrap_or(med);
        let mean = est["mean"]["point_estimate"].as_f64().unwrap_or(f64::NAN);
        rows.push((name, med, lo, hi, mean));
    }
    if rows.is_empty() {
        bail!("{}: no criterion benchmark results in it", dir.display());
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0));
    println!("| benchmark | median ns | 95 % interval ns | mean ns |");
    println!("|---|---|---|---|");
    let mut series = vec![];
    for (name, med, lo, hi, mean) in &rows {
        println!("| {name} | {med:.1} | {lo:.1} .. {hi:.1} | {mean:.1} |");
        // The interval's ends as two "repeats": the regression gate reads them as the spread.
        series.push(serde_json::json!({
            "name": name,
            "repeats": [{"p50": lo, "mean": lo}, {"p50": hi, "mean": hi}],
            "all": {"p50": med, "mean": mean},
        }));
    }
    let result = LawsResult {
        bench: "laws",
        machine: machine(),
        series,
    };
    std::fs::write(out, serde_json::to_string_pretty(&result)?)?;
    println!("wrote {}", out.display());
    Ok(())
}
