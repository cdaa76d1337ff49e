//! `flightloop design <command> --input FILE|-`: the design toolkit on JSON input
//! (`flightloop_loops::design::json`). `--json` prints the result as JSON; otherwise a summary.

use anyhow::{Context, Result};
use flightloop_loops::design::json::{eval, Command};
use serde_json::{Map, Value};
use std::io::Read;

pub use flightloop_loops::design::json::EXAMPLES;

fn read_input(path: &str) -> Result<Value> {
    let text = if path == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .context("cannot read standard input")?;
        s
    } else {
        std::fs::read_to_string(path).with_context(|| format!("cannot read {path}"))?
    };
    serde_json::from_str(&text).context("--input: not valid JSON")
}

/// Runs one design command on the JSON at `input`.
pub fn run(cmd: Command, input: &str, json_out: bool) -> Result<()> {
    let v = read_input(input)?;
    let out = eval(cmd, &v)?;
    if json_out {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print_summary(&out);
    }
    Ok(())
}

fn print_summary(v: &Value) {
    let Some(obj) = v.as_object() else {
        println!("{v}");
        return;
    };
    let mut m: Map<String, Value> = obj.clone();
    for (k, x) in m.iter_mut() {
        match x {
            Value::Array(rows) if rows.first().is_some_and(Value::is_array) && rows.len() <= 20 => {
                println!("{k} =");
                for r in rows.iter() {
                    let cells: Vec<String> = r
                        .as_array()
                        .map(|c| {
                            c.iter()
                                .map(|e| {
                                    e.as_f64()
                                        .map(|f| format!("{f:12.6}"))
                                        .unwrap_or_else(|| e.to_string())
                                })
                                .collect()
                        })
                        .unwrap_or_default();
                    println!("  [{}]", cells.join(" "));
                }
            }
            Value::Object(_) => println!("{k} = {}", serde_json::to_string(x).unwrap_or_default()),
            _ => println!("{k} = {x}"),
        }
    }
}
