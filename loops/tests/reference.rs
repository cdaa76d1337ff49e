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
        assert_eq!(matrix_rank(&mc), case["rank_c"].as_u64().unwrap() as usize);
        assert_eq!(matrix_rank(&mo), case["rank_o"].as_u64().unwrap() as usize);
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
        let mg = margins(&Tf::new(num, den).unwrap());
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
        let s = step(&Tf::new(num, den).unwrap(), 20.0, 200_000).unwrap();
        let name = case["name"].as_str().unwrap();
        // 1e-4 s sampling: metrics agree to a few samples.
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
