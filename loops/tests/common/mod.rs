//! Reading `tests/fixtures/design.json` (written by `tests/fixtures/gen_design.py`).

use nalgebra::{Complex, DMatrix};
use serde_json::Value;

/// The whole fixture file.
pub fn fixtures() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/design.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("tests/fixtures/design.json"))
        .unwrap()
}

/// A matrix from nested rows (or a single row).
pub fn m(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone())
        .or_else(|_| serde_json::from_value::<Vec<f64>>(v.clone()).map(|r| vec![r]))
        .unwrap();
    let (r, c) = (rows.len(), rows[0].len());
    DMatrix::from_fn(r, c, |i, j| rows[i][j])
}

/// Poles as [re, im] pairs.
#[allow(dead_code)]
pub fn poles(v: &Value) -> Vec<Complex<f64>> {
    let p: Vec<[f64; 2]> = serde_json::from_value(v.clone()).unwrap();
    p.iter().map(|z| Complex::new(z[0], z[1])).collect()
}
