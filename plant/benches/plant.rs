//! Criterion benchmarks of the plant: one RK4 step of each vehicle, trim, full linearisation.

use criterion::{criterion_group, criterion_main, Criterion};
use flightloop_plant::linear::linearize;
use flightloop_plant::rigid_body::rk4;
use flightloop_plant::trim::{trim, TrimRequest};
use flightloop_plant::{Vehicle, Wind};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    for (name, va) in [("aerosonde", 25.0), ("x500", 0.0)] {
        let v = Vehicle::load(name).unwrap();
        let t = trim(&v, &TrimRequest::level(va)).unwrap();
        let wind = Wind::default();
        let mut x = t.state;
        c.bench_function(&format!("rk4 step {name}"), |b| {
            b.iter(|| {
                x = rk4(&x, 1e-3, |s| v.derivative(s, &t.input, &wind).0);
                black_box(&x);
            })
        });
        c.bench_function(&format!("trim {name}"), |b| {
            b.iter(|| trim(&v, &TrimRequest::level(va)).unwrap())
        });
        c.bench_function(&format!("linearize {name}"), |b| {
            b.iter(|| linearize(&v, &t))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
