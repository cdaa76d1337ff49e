//! Property tests (proptest) of the design code over random and adversarial inputs: every call returns
//! an error or a correct answer (a stabilising gain, a solution with a small residual, a
//! finite model), never a panic and never a NaN in a success. Entries are mostly ordinary
//! reals with, one time in eight, an edge value: zero, subnormal, huge, infinite, NaN.

use flightloop_loops::design::analysis::{margins, step, Tf};
use flightloop_loops::design::c2d::{c2d, Method, Ss};
use flightloop_loops::design::linalg::{eig, fro, lyap, spectral_abscissa, spectral_radius};
use flightloop_loops::design::lqr::{dlqr, lqr};
use nalgebra::DMatrix;
use proptest::prelude::*;

const EDGES: [f64; 12] = [
    0.0,
    -0.0,
    1e-300,
    -1e-300,
    1e-320,
    1e300,
    -1e300,
    f64::MAX,
    f64::MIN_POSITIVE,
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
];

fn entry() -> impl Strategy<Value = f64> {
    prop_oneof![
        7 => -10.0..10.0f64,
        1 => proptest::sample::select(EDGES.to_vec()),
    ]
}

fn ordinary() -> impl Strategy<Value = f64> {
    -10.0..10.0f64
}

fn matrix(
    r: usize,
    c: usize,
    e: impl Strategy<Value = f64>,
) -> impl Strategy<Value = DMatrix<f64>> {
    proptest::collection::vec(e, r * c).prop_map(move |v| DMatrix::from_row_slice(r, c, &v))
}

/// (A, B, Q, R) with n states and m inputs; Q = M'M and R = N'N + I/10 when `psd`.
fn system(
    edges: bool,
) -> impl Strategy<Value = (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)> {
    (1usize..=5, 1usize..=3).prop_flat_map(move |(n, m)| {
        let e = move || -> BoxedStrategy<f64> {
            if edges {
                entry().boxed()
            } else {
                ordinary().boxed()
            }
        };
        (
            matrix(n, n, e()),
            matrix(n, m, e()),
            matrix(n, n, e()),
            matrix(m, m, e()),
        )
            .prop_map(move |(a, b, mq, mr)| {
                let q = mq.transpose() * &mq;
                let r = mr.transpose() * &mr + DMatrix::identity(m, m) * 0.1;
                (a, b, q, r)
            })
    })
}

fn finite(m: &DMatrix<f64>) -> bool {
    m.iter().all(|x| x.is_finite())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    /// LQR (1.76-1.79): an error, or a finite gain whose closed loop A - B K is stable.
    #[test]
    fn lqr_is_an_error_or_a_stabilising_gain((a, b, q, r) in system(true)) {
        if let Ok(l) = lqr(&a, &b, &q, &r) {
            prop_assert!(finite(&l.k) && finite(&l.p), "non-finite K or P: {l:?}");
            prop_assert!(l.residual.is_finite());
            let acl = &a - &b * &l.k;
            let abscissa = spectral_abscissa(&acl).unwrap();
            prop_assert!(abscissa < 1e-9 * (1.0 + fro(&acl)), "unstable closed loop {abscissa}: A = {a}, B = {b}, K = {}", l.k);
            prop_assert!(l.poles.iter().all(|p| p.re.is_finite() && p.im.is_finite()));
        }
    }

    /// On ordinary entries the same, and the Riccati residual is small against the terms.
    #[test]
    fn lqr_on_ordinary_systems_solves_the_riccati_equation((a, b, q, r) in system(false)) {
        if let Ok(l) = lqr(&a, &b, &q, &r) {
            let p = &l.p;
            let rinv = r.clone().try_inverse().unwrap();
            let res = a.transpose() * p + p * &a - p * &b * &rinv * b.transpose() * p + &q;
            let scale = 1.0 + fro(&a) * fro(p) + fro(&q) + fro(p).powi(2) * fro(&b).powi(2) * fro(&rinv);
            prop_assert!(fro(&res) <= 1e-7 * scale, "residual {} against {scale}", fro(&res));
            prop_assert!(fro(&(p - p.transpose())) <= 1e-8 * (1.0 + fro(p)), "P not symmetric");
        }
    }

    /// Discrete LQR: an error, or a finite gain with the closed loop inside the unit circle.
    #[test]
    fn dlqr_is_an_error_or_a_stabilising_gain((a, b, q, r) in system(true)) {
        if let Ok(l) = dlqr(&a, &b, &q, &r) {
            prop_assert!(finite(&l.k) && finite(&l.p));
            let acl = &a - &b * &l.k;
            let rho = spectral_radius(&acl).unwrap();
            prop_assert!(rho < 1.0 + 1e-9, "closed loop radius {rho}");
        }
    }

    /// The Lyapunov solver on a stable A: X with A X + X A' + Q small against the terms; on
    /// any A an error or a finite X.
    #[test]
    fn lyap_solves_or_refuses(m in (1usize..=6).prop_flat_map(|n| (matrix(n, n, entry()), matrix(n, n, ordinary())))) {
        let (a, mq) = m;
        let q = mq.transpose() * &mq;
        if let Ok(x) = lyap(&a, &q) {
            prop_assert!(finite(&x));
        }
        if finite(&a) && a.iter().all(|x| x.abs() < 1e6) {
            let n = a.nrows();
            let shift = spectral_abscissa(&a).unwrap() + 1.0;
            let s = &a - DMatrix::identity(n, n) * shift;
            let x = lyap(&s, &q).unwrap();
            let res = &s * &x + &x * s.transpose() + &q;
            prop_assert!(fro(&res) <= 1e-8 * (1.0 + 2.0 * fro(&s) * fro(&x) + fro(&q)), "residual {}", fro(&res));
        }
    }

    /// Discretisation: an error or a finite model, for any A, B and sample time.
    #[test]
    fn c2d_is_an_error_or_finite(
        (a, b) in (1usize..=4, 1usize..=2).prop_flat_map(|(n, m)| (matrix(n, n, entry()), matrix(n, m, entry()))),
        t in prop_oneof![0.0001..1.0f64, proptest::sample::select(EDGES.to_vec())],
        method in 0usize..3,
    ) {
        let n = a.nrows();
        let m = b.ncols();
        let Ok(sys) = Ss::new(a, b, DMatrix::identity(n, n), DMatrix::zeros(n, m), None) else { return Ok(()) };
        let method = [Method::Zoh, Method::Tustin(None), Method::Gbt(0.3)][method];
        if let Ok(d) = c2d(&sys, t, method) {
            prop_assert!(finite(&d.a) && finite(&d.b) && finite(&d.c) && finite(&d.d), "non-finite discrete model at T = {t}");
        }
    }

    /// Margins of L = num / den: an error, or margins that are numbers (inf where the chapter
    /// says so, never NaN) and a stability flag that agrees with the closed-loop poles.
    #[test]
    fn margins_are_an_error_or_consistent(
        num in proptest::collection::vec(entry(), 1..4),
        den in proptest::collection::vec(entry(), 1..6),
    ) {
        let Ok(l) = Tf::new(num, den) else { return Ok(()) };
        if let Ok(m) = margins(&l) {
            prop_assert!(!m.gm.is_nan() && !m.pm_deg.is_nan(), "NaN margin: {m:?}");
            prop_assert!(!m.stability_margin.is_nan() && !m.peak_sensitivity.is_nan());
            let stable = m.closed_loop_poles.iter().all(|p| p.re < 0.0);
            prop_assert_eq!(m.stable, stable, "stable flag against the poles {:?}", m.closed_loop_poles);
        }
        let _ = step(&l, None);
    }

    /// Eigenvalues: an error for a non-finite matrix, finite values otherwise.
    #[test]
    fn eig_is_an_error_or_finite(a in (1usize..=6).prop_flat_map(|n| matrix(n, n, entry()))) {
        if let Ok(ev) = eig(&a) {
            prop_assert!(finite(&a), "eig accepted a non-finite matrix");
            prop_assert!(ev.iter().all(|z| z.re.is_finite() && z.im.is_finite()));
        }
    }
}
