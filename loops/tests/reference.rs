//! The design toolkit against reference values from python-control / slycot / scipy
//! (`tests/fixtures/gen_design.py` writes `tests/fixtures/design.json`; Python is not needed
//! to run these tests).
//!
//! Tolerances: the Riccati solvers are polished to relative residuals near 1e-15, so their
//! forward error is bounded by (condition of the problem) x (residual). The fixtures' problems
//! have condition numbers up to ~1e6 (the ill-conditioned CARE case), so solutions are
//! compared to a relative 1e-8, and 1e-6 for that case.

use flightloop_loops::design::analysis::{bode, margins, step, Tf};
use flightloop_loops::design::c2d::{c2d, Method, Ss};
use flightloop_loops::design::hinf::hinfnorm;
use flightloop_loops::design::lqr::{dlqe, dlqr, lqe, lqr};
use flightloop_loops::design::place::{acker, closed_loop_poles, ctrb, matrix_rank, obsv, place};
use flightloop_loops::design::riccati::{care, dare};
use nalgebra::{Complex, DMatrix};

mod common;
use common::{fixtures, m, poles};

fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    (a - b).norm() / b.norm().max(1e-300)
}

/// Each pole of `a` has a match in `b` within `tol` (relative to its modulus, floor 1).
fn same_poles(a: &[Complex<f64>], b: &[Complex<f64>], tol: f64) -> bool {
    a.len() == b.len()
        && a.iter()
            .all(|p| b.iter().any(|q| (p - q).norm() <= tol * p.norm().max(1.0)))
}

#[test]
fn care_and_lqr_match_scipy_and_python_control() {
    let f = fixtures();
    for case in f["care"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let r = care(
            &m(&case["A"]),
            &m(&case["B"]),
            &m(&case["Q"]),
            &m(&case["R"]),
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        let tol = if name.contains("q0.000001") {
            1e-6
        } else {
            1e-8
        };
        let err = rel(&r.x, &m(&case["X"]));
        assert!(
            err < tol,
            "{name}: relative error {err:.2e} (residual {:.1e}, cond {:.1e})",
            r.residual,
            r.cond
        );
        assert!(r.residual < 1e-10, "{name}: residual {:.2e}", r.residual);
    }
    for case in f["lqr"].as_array().unwrap() {
        let d = lqr(
            &m(&case["A"]),
            &m(&case["B"]),
            &m(&case["Q"]),
            &m(&case["R"]),
        )
        .unwrap();
        assert!(rel(&d.k, &m(&case["K"])) < 1e-8, "{}", case["name"]);
        assert!(same_poles(&d.poles, &poles(&case["poles"]), 1e-8));
    }
}

#[test]
fn dare_and_dlqr_match() {
    let f = fixtures();
    for case in f["dare"].as_array().unwrap() {
        let r = dare(
            &m(&case["A"]),
            &m(&case["B"]),
            &m(&case["Q"]),
            &m(&case["R"]),
        )
        .unwrap();
        assert!(
            rel(&r.x, &m(&case["X"])) < 1e-8,
            "{}: {:.2e}",
            case["name"],
            rel(&r.x, &m(&case["X"]))
        );
        assert!(r.residual < 1e-10);
    }
    for case in f["dlqr"].as_array().unwrap() {
        let d = dlqr(
            &m(&case["A"]),
            &m(&case["B"]),
            &m(&case["Q"]),
            &m(&case["R"]),
        )
        .unwrap();
        assert!(rel(&d.k, &m(&case["K"])) < 1e-8);
        assert!(same_poles(&d.poles, &poles(&case["poles"]), 1e-8));
    }
}

#[test]
fn kalman_filters_match() {
    let f = fixtures();
    for case in f["lqe"].as_array().unwrap() {
        let e = lqe(
            &m(&case["A"]),
            &m(&case["G"]),
            &m(&case["C"]),
            &m(&case["QN"]),
            &m(&case["RN"]),
        )
        .unwrap();
        assert!(rel(&e.l, &m(&case["L"])) < 1e-8);
        assert!(rel(&e.p, &m(&case["P"])) < 1e-8);
        assert!(same_poles(&e.poles, &poles(&case["poles"]), 1e-8));
    }
    for case in f["dlqe"].as_array().unwrap() {
        let e = dlqe(
            &m(&case["A"]),
            &m(&case["G"]),
            &m(&case["C"]),
            &m(&case["QN"]),
            &m(&case["RN"]),
        )
        .unwrap();
        assert!(
            rel(&e.l, &m(&case["L"])) < 1e-8,
            "{:.2e}",
            rel(&e.l, &m(&case["L"]))
        );
        assert!(rel(&e.p, &m(&case["P"])) < 1e-8);
    }
}

#[test]
fn pole_placement_matches() {
    let f = fixtures();
    for case in f["acker"].as_array().unwrap() {
        let p = poles(&case["poles"]);
        let k = acker(&m(&case["A"]), &m(&case["B"]), &p).unwrap();
        assert!(
            rel(&k, &m(&case["K"])) < 1e-8,
            "{:.2e}",
            rel(&k, &m(&case["K"]))
        );
    }
    for case in f["place"].as_array().unwrap() {
        // Several inputs: the gain is not unique, the poles are.
        let (a, b) = (m(&case["A"]), m(&case["B"]));
        let p = poles(&case["poles"]);
        let k = place(&a, &b, &p).unwrap();
        assert!(same_poles(
            &closed_loop_poles(&a, &b, &k).unwrap(),
            &p,
            1e-6
        ));
        assert!(same_poles(
            &closed_loop_poles(&a, &b, &m(&case["K_knv"])).unwrap(),
            &p,
            1e-6
        ));
    }
}

#[test]
fn controllability_and_observability_match() {
    let f = fixtures();
    for case in f["ctrb"].as_array().unwrap() {
        let (a, b, c) = (m(&case["A"]), m(&case["B"]), m(&case["C"]));
        let mc = ctrb(&a, &b).unwrap();
        let mo = obsv(&a, &c).unwrap();
        assert!(rel(&mc, &m(&case["Mc"])) < 1e-12);
        assert!(rel(&mo, &m(&case["Mo"])) < 1e-12);
        assert_eq!(
            matrix_rank(&mc).unwrap(),
            case["rank_c"].as_u64().unwrap() as usize
        );
        assert_eq!(
            matrix_rank(&mo).unwrap(),
            case["rank_o"].as_u64().unwrap() as usize
        );
    }
}

#[test]
fn discretisation_matches_scipy() {
    let f = fixtures();
    for case in f["c2d"].as_array().unwrap() {
        let sys = Ss::new(
            m(&case["A"]),
            m(&case["B"]),
            m(&case["C"]),
            m(&case["D"]),
            None,
        )
        .unwrap();
        let t = case["T"].as_f64().unwrap();
        for (method, key) in [
            (Method::Zoh, "zoh"),
            (Method::Tustin(None), "tustin"),
            (Method::Gbt(0.3), "gbt0.3"),
        ] {
            let d = c2d(&sys, t, method).unwrap();
            for (got, k) in [(&d.a, "A"), (&d.b, "B"), (&d.c, "C"), (&d.d, "D")] {
                let want = m(&case[key][k]);
                assert!(
                    rel(got, &want) < 1e-11,
                    "{key} {k} T={t}: {:.2e}",
                    rel(got, &want)
                );
            }
        }
    }
}

#[test]
fn margins_match_python_control() {
    let f = fixtures();
    for case in f["margins"].as_array().unwrap() {
        let num: Vec<f64> = serde_json::from_value(case["num"].clone()).unwrap();
        let den: Vec<f64> = serde_json::from_value(case["den"].clone()).unwrap();
        let mg = margins(&Tf::new(num, den).unwrap()).unwrap();
        let name = case["name"].as_str().unwrap();
        match case["gm"].as_f64() {
            Some(gm) => assert!(
                (mg.gm / gm - 1.0).abs() < 1e-6,
                "{name}: gm {} vs {gm}",
                mg.gm
            ),
            None => assert!(mg.gm.is_infinite(), "{name}: gm {}", mg.gm),
        }
        let pm = case["pm_deg"].as_f64().unwrap();
        assert!(
            (mg.pm_deg - pm).abs() < 1e-6,
            "{name}: pm {} vs {pm}",
            mg.pm_deg
        );
        assert!((mg.w_gc / case["w_gc"].as_f64().unwrap() - 1.0).abs() < 1e-6);
        // Bode data at the fixture's frequencies (phase compared modulo 360 deg).
        let ws: Vec<f64> = serde_json::from_value(case["bode_w"].clone()).unwrap();
        let mags: Vec<f64> = serde_json::from_value(case["bode_mag"].clone()).unwrap();
        let phs: Vec<f64> = serde_json::from_value(case["bode_phase_deg"].clone()).unwrap();
        let num2: Vec<f64> = serde_json::from_value(case["num"].clone()).unwrap();
        let den2: Vec<f64> = serde_json::from_value(case["den"].clone()).unwrap();
        let (mag, ph) = bode(&Tf::new(num2, den2).unwrap(), &ws);
        for k in 0..ws.len() {
            assert!(
                (mag[k] / mags[k] - 1.0).abs() < 1e-12,
                "{name}: |L| at {}",
                ws[k]
            );
            let d = (ph[k] - phs[k]).rem_euclid(360.0);
            assert!(
                d.min(360.0 - d) < 1e-9,
                "{name}: phase at {}: {} vs {}",
                ws[k],
                ph[k],
                phs[k]
            );
        }
        let sm = case["stability_margin"].as_f64().unwrap();
        assert!(
            (mg.stability_margin / sm - 1.0).abs() < 1e-8,
            "{name}: {} vs {sm}",
            mg.stability_margin
        );
    }
}

#[test]
fn hinf_norm_matches_slycot() {
    let f = fixtures();
    for case in f["hinfnorm"].as_array().unwrap() {
        let sys = Ss::new(
            m(&case["A"]),
            m(&case["B"]),
            m(&case["C"]),
            m(&case["D"]),
            None,
        )
        .unwrap();
        let h = hinfnorm(&sys, 1e-10).unwrap();
        let g = case["gamma"].as_f64().unwrap();
        assert!(
            (h.gamma / g - 1.0).abs() < 1e-7,
            "{}: {} vs {g}",
            case["name"],
            h.gamma
        );
    }
}

#[test]
fn step_metrics_match() {
    let f = fixtures();
    for case in f["step"].as_array().unwrap() {
        let num: Vec<f64> = serde_json::from_value(case["num"].clone()).unwrap();
        let den: Vec<f64> = serde_json::from_value(case["den"].clone()).unwrap();
        let s = step(&Tf::new(num, den).unwrap(), Some(20.0)).unwrap();
        let name = case["name"].as_str().unwrap();
        // The fixture samples at 1e-4 s without interpolating; ours is finer (a fiftieth of
        // the fastest time constant, interpolated): agreement to a few fixture samples.
        assert!(
            (s.rise_time - case["rise_time"].as_f64().unwrap()).abs() < 5e-3,
            "{name} rise {}",
            s.rise_time
        );
        assert!(
            (s.settling_time - case["settling_time"].as_f64().unwrap()).abs() < 2e-2,
            "{name} settling {}",
            s.settling_time
        );
        assert!(
            (s.overshoot_pct - case["overshoot_pct"].as_f64().unwrap()).abs() < 0.05,
            "{name} overshoot {}",
            s.overshoot_pct
        );
        assert!((s.final_value - case["final_value"].as_f64().unwrap()).abs() < 1e-9);
    }
}

fn margin_fixtures() -> serde_json::Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/margins.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("tests/fixtures/margins.json"))
        .unwrap()
}

/// Pairs (w, value) from the fixture.
fn pairs(v: &serde_json::Value) -> Vec<(f64, f64)> {
    let p: Vec<[f64; 2]> = serde_json::from_value(v.clone()).unwrap();
    p.iter().map(|x| (x[0], x[1])).collect()
}

#[test]
fn every_crossover_and_the_closed_loop_verdict_match_python_control() {
    // Loops with several gain crossovers (a lightly damped flexible mode, a notch), a
    // conditionally stable one, unstable closed loops, unstable open loops and poles six
    // decades apart (tests/fixtures/gen_margins.py). python-control finds the crossovers as
    // polynomial roots: agreement to 1e-6 relative is what a bisection to 1e-14 on a
    // well-conditioned |L| or Im L gives.
    let f = margin_fixtures();
    for case in f["margins"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let num: Vec<f64> = serde_json::from_value(case["num"].clone()).unwrap();
        let den: Vec<f64> = serde_json::from_value(case["den"].clone()).unwrap();
        let m = margins(&Tf::new(num, den).unwrap()).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1e-3);
        let want_pc = pairs(&case["phase_crossovers"]);
        assert_eq!(
            m.phase_crossovers.len(),
            want_pc.len(),
            "{name}: phase crossovers {:?} vs {want_pc:?}",
            m.phase_crossovers
        );
        for (got, want) in m.phase_crossovers.iter().zip(&want_pc) {
            assert!(
                close(got.0, want.0) && close(got.1, want.1),
                "{name}: {got:?} vs {want:?}"
            );
        }
        let want_gc = pairs(&case["gain_crossovers"]);
        assert_eq!(
            m.gain_crossovers.len(),
            want_gc.len(),
            "{name}: gain crossovers {:?} vs {want_gc:?}",
            m.gain_crossovers
        );
        for (got, want) in m.gain_crossovers.iter().zip(&want_gc) {
            // The phase margin in degrees to 1e-6 deg.
            assert!(
                close(got.0, want.0) && (got.1 - want.1).abs() < 1e-6,
                "{name}: {got:?} vs {want:?}"
            );
        }
        // The single numbers: python-control's choice among them.
        match case["gm"].as_f64() {
            Some(gm) => assert!(
                close(m.gm, gm) && close(m.w_pc, case["w_pc"].as_f64().unwrap()),
                "{name}: gm {}",
                m.gm
            ),
            None => assert!(m.gm.is_infinite() && m.w_pc.is_nan(), "{name}: gm {}", m.gm),
        }
        match case["pm_deg"].as_f64() {
            Some(pm) => assert!(
                (m.pm_deg - pm).abs() < 1e-6 && close(m.w_gc, case["w_gc"].as_f64().unwrap()),
                "{name}: pm {}",
                m.pm_deg
            ),
            None => assert!(
                m.pm_deg.is_infinite() && m.w_gc.is_nan(),
                "{name}: pm {}",
                m.pm_deg
            ),
        }
        if let Some(sm) = case["stability_margin"].as_f64() {
            assert!(
                (m.stability_margin - sm).abs() < 1e-6 * sm.max(1e-3),
                "{name}: sm {} vs {sm}",
                m.stability_margin
            );
        }
        // Stability from the closed-loop poles, and the Nyquist criterion agreeing with it:
        // Z = N + P.
        assert_eq!(
            m.stable,
            case["closed_loop_stable"].as_bool().unwrap(),
            "{name}"
        );
        assert_eq!(m.warning().is_some(), !m.stable, "{name}");
        let z = case["closed_loop_rhp_poles"].as_i64().unwrap();
        let p = case["open_loop_rhp_poles"].as_i64().unwrap();
        assert_eq!(m.open_loop_rhp_poles as i64, p, "{name}");
        assert_eq!(
            m.nyquist_encirclements + p,
            z,
            "{name}: N = {}",
            m.nyquist_encirclements
        );
    }
}

#[test]
fn step_resolution_fits_the_time_constants_and_diverging_responses_are_refused() {
    let f = margin_fixtures();
    for case in f["step"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let num: Vec<f64> = serde_json::from_value(case["num"].clone()).unwrap();
        let den: Vec<f64> = serde_json::from_value(case["den"].clone()).unwrap();
        let g = Tf::new(num, den).unwrap();
        let t_final = case["t_final"].as_f64().unwrap();
        let s = step(&g, Some(t_final)).unwrap();
        // The fixture samples every dt_f without interpolating: each of its crossing times is
        // late by up to one of its samples; ours are interpolated on a grid at least as fine.
        let tol = 2.0 * case["dt"].as_f64().unwrap() + s.dt;
        let rise = case["rise_time"].as_f64().unwrap();
        assert!(
            (s.rise_time - rise).abs() <= tol,
            "{name}: rise {} vs {rise}",
            s.rise_time
        );
        let settle = case["settling_time"].as_f64().unwrap();
        assert!(
            (s.settling_time - settle).abs() <= tol,
            "{name}: settling {} vs {settle}",
            s.settling_time
        );
        assert!(s.settled);
        // The period is fitted to the fastest pole, not to the horizon: a 1e3 rad/s pole is
        // sampled at 20 us or finer even over 20 s.
        let fastest = g
            .poles()
            .unwrap()
            .iter()
            .map(|p| p.norm())
            .fold(0.0, f64::max);
        assert!(s.dt <= 0.02 / fastest + 1e-15, "{name}: dt {}", s.dt);
        // Without a horizon: ten slowest time constants, settled.
        let auto = step(&g, None).unwrap();
        assert!(
            auto.settled && (auto.settling_time - settle).abs() <= tol.max(2.0 * auto.dt),
            "{name}: auto {}",
            auto.settling_time
        );
    }
    // Unstable, marginal (an integrator) and undamped systems have no step metrics.
    for den in [vec![1.0, -1.0], vec![1.0, 0.0], vec![1.0, 0.0, 4.0]] {
        let e = step(&Tf::new(vec![1.0], den.clone()).unwrap(), Some(10.0)).unwrap_err();
        assert!(e.to_string().contains("never settles"), "{den:?}: {e}");
    }
    // A horizon too short to settle is flagged, not reported as settled at the horizon.
    let s = step(&Tf::new(vec![1.0], vec![10.0, 1.0]).unwrap(), Some(5.0)).unwrap();
    assert!(!s.settled && s.settling_time.is_nan());
}

#[test]
fn a_random_stabilisable_care_of_order_100_matches_scipy() {
    // tests/fixtures/gen_riccati_large.py: A 100 x 100 and B 100 x 10 from the LCG of the
    // criterion bench (entries in -1..1, column-major), Q = I, R = I, 55 unstable modes.
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/riccati_large.json"
    );
    let f: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("riccati_large.json")).unwrap();
    let (n, m) = (100, 10);
    let mut seed = f["seed"].as_u64().unwrap();
    let mut rand =
        |r: usize, c: usize| flightloop_loops::design::linalg::lcg_matrix(&mut seed, r, c);
    let a = rand(n, n);
    let b = rand(n, m);
    // The same system as the fixture's (the generator replicates the LCG).
    assert_eq!(a[(0, 0)], f["a00"].as_f64().unwrap());
    assert_eq!(a[(n - 1, n - 1)], f["a_last"].as_f64().unwrap());
    assert_eq!(b[(n - 1, m - 1)], f["b_last"].as_f64().unwrap());
    let x = care(&a, &b, &DMatrix::identity(n, n), &DMatrix::identity(m, m)).unwrap();
    // ||X|| ~ 1e5 with a residual of 1e-12 relative: the entries agree with scipy's Schur
    // method to the conditioning of the problem; 1e-7 relative is well above both solvers'
    // rounding here and far below any real disagreement.
    let rel = |got: f64, key: &str| {
        let want = f[key].as_f64().unwrap();
        assert!(
            (got - want).abs() <= 1e-7 * want.abs(),
            "{key}: {got} vs scipy {want}"
        );
    };
    rel(x.x.trace(), "trace_x");
    rel(x.x.norm(), "fro_x");
    rel(x.x[(0, 0)], "x00");
    rel(x.x[(n - 1, n - 1)], "x_last");
    rel(x.x[(0, n - 1)], "x0_last");
    let abscissa = x
        .poles
        .iter()
        .map(|p| p.re)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!((abscissa - f["closed_loop_abscissa"].as_f64().unwrap()).abs() < 1e-8);
    assert!(x.residual < 1e-10, "residual {}", x.residual);
}
