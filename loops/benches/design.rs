//! Criterion benchmarks of the design toolkit: CARE and DARE for n = 4, 8, 16, 32, 100 (random
//! A, max(2, n / 10) inputs, Q = I, R = I), the H-infinity norm of an n = 10 system, hinfsyn of the
//! chapter's mixed-sensitivity example.

use criterion::{criterion_group, criterion_main, Criterion};
use flightloop_loops::design::analysis::{polymul, Tf};
use flightloop_loops::design::c2d::Ss;
use flightloop_loops::design::hinf::hinfnorm;
use flightloop_loops::design::hinfsyn::{hinfsyn, mixsyn_plant};
use flightloop_loops::design::linalg::{lcg_matrix as rand, spectral_abscissa, spectral_radius};
use flightloop_loops::design::riccati::{care, dare};
use nalgebra::DMatrix;

fn bench(c: &mut Criterion) {
    let mut s = 5;
    let mut g = c.benchmark_group("riccati");
    g.sample_size(10);
    for n in [4, 8, 16, 32, 100] {
        // Inputs m = max(2, n / 10): a random A of order 100 with two random inputs is
        // numerically unstabilisable (scipy finds no finite solution either).
        let m = (n / 10).max(2);
        let a = rand(&mut s, n, n);
        let b = rand(&mut s, n, m);
        let q = DMatrix::identity(n, n);
        let r = DMatrix::identity(m, m);
        g.bench_function(format!("care n={n}"), |bn| {
            bn.iter(|| care(&a, &b, &q, &r).unwrap())
        });
        let ad = &a * (0.9 / spectral_radius(&a).unwrap());
        g.bench_function(format!("dare n={n}"), |bn| {
            bn.iter(|| dare(&ad, &b, &q, &r).unwrap())
        });
    }
    g.finish();
    let mut a = rand(&mut s, 10, 10) * 2.0;
    let shift = spectral_abscissa(&a).unwrap() + 0.1;
    a -= DMatrix::identity(10, 10) * shift;
    let sys = Ss::new(
        a,
        rand(&mut s, 10, 2),
        rand(&mut s, 2, 10),
        DMatrix::zeros(2, 2),
        None,
    )
    .unwrap();
    c.bench_function("hinfnorm n=10", |bn| {
        bn.iter(|| hinfnorm(&sys, 1e-10).unwrap())
    });
    let den = polymul(&polymul(&[0.05, 1.0], &[0.05, 1.0]), &[10.0, 1.0]);
    let p = mixsyn_plant(
        &Tf::new(vec![200.0], den).unwrap(),
        &Tf::new(vec![1.0 / 1.5, 10.0], vec![1.0, 0.001]).unwrap(),
        &Tf::new(vec![1.0], vec![1.0]).unwrap(),
    )
    .unwrap();
    c.bench_function("hinfsyn chapter mixsyn", |bn| {
        bn.iter(|| hinfsyn(&p, 1e-4, 0.01).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
