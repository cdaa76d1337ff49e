//! H-infinity synthesis: the chapter's mixed-sensitivity example (D11 != 0), random plants,
//! against slycot's gamma where the fixtures have it, and the assumption refusals.

use flightloop_loops::design::analysis::{polymul, Tf};
use flightloop_loops::design::c2d::Ss;
use flightloop_loops::design::hinfsyn::{hinfsyn, mixsyn_plant, Plant};
use flightloop_loops::design::DesignError;
mod common;

use nalgebra::{Complex, DMatrix};

fn chapter_example() -> Plant {
    // G = 200 / ((0.05 s + 1)^2 (10 s + 1)), Ws = (s / 1.5 + 10) / (s + 0.001), Wu = 1.
    let den = polymul(&polymul(&[0.05, 1.0], &[0.05, 1.0]), &[10.0, 1.0]);
    let g = Tf::new(vec![200.0], den).unwrap();
    let ws = Tf::new(vec![1.0 / 1.5, 10.0], vec![1.0, 0.001]).unwrap();
    let wu = Tf::new(vec![1.0], vec![1.0]).unwrap();
    mixsyn_plant(&g, &ws, &wu).unwrap()
}

#[test]
fn the_chapter_mixed_sensitivity_example_is_solved_despite_d11() {
    let p = chapter_example();
    assert!(p.d11[(0, 0)] != 0.0, "the example has D11 != 0");
    let h = hinfsyn(&p, 1e-6, 0.01).unwrap();
    // slycot's sb10ad (python-control mixsyn) finds gamma = 1.36593 for this problem.
    assert!(
        (h.gamma_opt / 1.365925226789438 - 1.0).abs() < 1e-5,
        "gamma_opt {}",
        h.gamma_opt
    );
    assert!(h.closed_loop_poles.iter().all(|l| l.re < 0.0));
    assert!(
        h.closed_loop_norm < h.gamma,
        "achieved {} vs gamma {}",
        h.closed_loop_norm,
        h.gamma
    );
}

#[test]
fn random_plants_close_with_norm_below_gamma() {
    let mut s = 3u64;
    let mut r = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    for trial in 0..12 {
        let n = 2 + trial % 4;
        let a = DMatrix::from_fn(n, n, |_, _| r());
        let b = DMatrix::from_fn(n, 3, |_, _| r());
        let c = DMatrix::from_fn(3, n, |_, _| r());
        let mut d = DMatrix::from_fn(3, 3, |_, _| 0.3 * r());
        if trial % 2 == 0 {
            // D11 = 0 on even trials, the chapter's case.
            for i in 0..2 {
                for j in 0..2 {
                    d[(i, j)] = 0.0;
                }
            }
        }
        d[(2, 2)] = 0.0; // D22 = 0
        let p = Plant::from_partitioned(&Ss::new(a, b, c, d, None).unwrap(), 1, 1).unwrap();
        let h = hinfsyn(&p, 1e-5, 0.02).unwrap_or_else(|e| panic!("trial {trial}: {e}"));
        assert!(
            h.closed_loop_poles.iter().all(|l| l.re < 0.0),
            "trial {trial}"
        );
        assert!(
            h.closed_loop_norm < h.gamma * (1.0 + 1e-9),
            "trial {trial}: {} vs {}",
            h.closed_loop_norm,
            h.gamma
        );
        // Not much below gamma_opt either: gamma_opt is the optimum to the bisection tolerance.
        assert!(
            h.closed_loop_norm > h.gamma_opt * (1.0 - 1e-3),
            "trial {trial}: {} vs opt {}",
            h.closed_loop_norm,
            h.gamma_opt
        );
    }
}

#[test]
fn violated_assumptions_are_named() {
    let mut p = chapter_example();
    // No penalty on the control: D12 = 0 and Wu removed.
    p.d12 = DMatrix::zeros(2, 1);
    p.c1.row_mut(1).fill(0.0);
    let e = hinfsyn(&p, 1e-4, 0.01).unwrap_err();
    assert!(
        matches!(&e, DesignError::Assumption { which, .. } if which.contains("A2 (D12")),
        "{e}"
    );
    // An unstabilisable plant: a mode at +1 that u cannot reach.
    let mut q = chapter_example();
    let n = q.a.nrows();
    let mut a = DMatrix::zeros(n + 1, n + 1);
    a.view_mut((0, 0), (n, n)).copy_from(&q.a);
    a[(n, n)] = 1.0;
    let grow = |m: &DMatrix<f64>| {
        let mut o = DMatrix::zeros(m.nrows() + 1, m.ncols());
        o.view_mut((0, 0), (m.nrows(), m.ncols())).copy_from(m);
        o
    };
    q.b1 = grow(&q.b1);
    q.b2 = grow(&q.b2);
    q.c1 = q.c1.clone().insert_column(n, 0.0);
    q.c2 = q.c2.clone().insert_column(n, 1.0);
    q.a = a;
    let e = hinfsyn(&q, 1e-4, 0.01).unwrap_err();
    assert!(
        matches!(&e, DesignError::Assumption { which, .. } if which.contains("A1")),
        "{e}"
    );
    let _ = Complex::new(0.0, 0.0);
}

#[test]
fn gamma_matches_slycot() {
    let f = common::fixtures();
    let m = common::m;
    for case in f["hinfsyn"].as_array().unwrap() {
        let sys = Ss::new(
            m(&case["A"]),
            m(&case["B"]),
            m(&case["C"]),
            m(&case["D"]),
            None,
        )
        .unwrap();
        let p = Plant::from_partitioned(&sys, 1, 1).unwrap();
        let h = hinfsyn(&p, 1e-7, 0.01).unwrap();
        let g = case["gamma"].as_f64().unwrap();
        // Both bisect to tight tolerances (ours 1e-7): measured agreement is 1e-8 relative.
        assert!(
            (h.gamma_opt / g - 1.0).abs() < 1e-6,
            "{} vs slycot {g}",
            h.gamma_opt
        );
        assert!(h.closed_loop_norm < h.gamma);
    }
    let mx = &f["mixsyn"];
    let tf = |v: &serde_json::Value| {
        Tf::new(
            serde_json::from_value(v["num"].clone()).unwrap(),
            serde_json::from_value(v["den"].clone()).unwrap(),
        )
        .unwrap()
    };
    let p = mixsyn_plant(&tf(&mx["G"]), &tf(&mx["Ws"]), &tf(&mx["Wu"])).unwrap();
    let h = hinfsyn(&p, 1e-7, 0.01).unwrap();
    let g = mx["gamma"].as_f64().unwrap();
    // The weight's pole at -0.001 makes this problem's Riccati equations ill conditioned:
    // agreement is 1.3e-6 here, against 1e-8 for the random plants.
    assert!(
        (h.gamma_opt / g - 1.0).abs() < 1e-5,
        "mixsyn {} vs {g}",
        h.gamma_opt
    );
}
