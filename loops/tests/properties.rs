//! Properties the math guarantees, on random stabilisable systems (a fixed-seed generator),
//! and the refusals of bad input.

use flightloop_loops::design::analysis::{freqresp_ss, margins, Tf};
use flightloop_loops::design::c2d::Ss;
use flightloop_loops::design::hinf::hinfnorm;
use flightloop_loops::design::linalg::{eig, spectral_abscissa, spectral_radius};
use flightloop_loops::design::lqr::{bryson, lqe, lqg, lqr, lqr_servo, reference_gain};
use flightloop_loops::design::place::{acker, place};
use flightloop_loops::design::riccati::{care, dare};
use flightloop_loops::design::DesignError;
use nalgebra::{Complex, DMatrix};

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn mat(&mut self, r: usize, c: usize) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| self.next())
    }
}

fn spd(g: &mut Lcg, n: usize) -> DMatrix<f64> {
    let m = g.mat(n, n);
    &m * m.transpose() + DMatrix::identity(n, n) * 0.1
}

#[test]
fn riccati_solutions_of_random_systems_have_tiny_residuals_and_stabilise() {
    let mut g = Lcg(1);
    for trial in 0..60 {
        let n = 2 + trial % 9;
        let m = 1 + trial % 3;
        let a = g.mat(n, n) * 2.0;
        let b = g.mat(n, m);
        let q = spd(&mut g, n);
        let r = spd(&mut g, m);
        let c = care(&a, &b, &q, &r).unwrap();
        assert!(
            c.residual < 1e-10,
            "trial {trial}: CARE residual {:.2e}",
            c.residual
        );
        let k = r.clone().lu().solve(&(b.transpose() * &c.x)).unwrap();
        assert!(spectral_abscissa(&(&a - &b * &k)).unwrap() < 0.0);
        let ad = &a * 0.6;
        let d = dare(&ad, &b, &q, &r).unwrap();
        assert!(
            d.residual < 1e-10,
            "trial {trial}: DARE residual {:.2e}",
            d.residual
        );
        assert!(spectral_radius(&d.poles_matrix(&ad, &b, &r)).unwrap() < 1.0);
    }
}

trait PolesMatrix {
    fn poles_matrix(&self, a: &DMatrix<f64>, b: &DMatrix<f64>, r: &DMatrix<f64>) -> DMatrix<f64>;
}
impl PolesMatrix for flightloop_loops::design::riccati::Riccati {
    fn poles_matrix(&self, a: &DMatrix<f64>, b: &DMatrix<f64>, r: &DMatrix<f64>) -> DMatrix<f64> {
        let s = r + b.transpose() * &self.x * b;
        let k = s.lu().solve(&(b.transpose() * &self.x * a)).unwrap();
        a - b * k
    }
}

fn sigma_max(sys: &Ss, w: f64) -> f64 {
    freqresp_ss(sys, Complex::new(0.0, w))
        .unwrap()
        .svd(false, false)
        .singular_values
        .max()
}

#[test]
fn hinf_norm_bounds_and_matches_a_refined_sweep() {
    let mut g = Lcg(7);
    for trial in 0..20 {
        let n = 2 + trial % 6;
        let mut a = g.mat(n, n) * 3.0;
        let shift = spectral_abscissa(&a).unwrap() + 0.05 + 0.5 * (trial % 3) as f64;
        a -= DMatrix::identity(n, n) * shift;
        let sys = Ss::new(a, g.mat(n, 2), g.mat(2, n), g.mat(2, 2) * 0.1, None).unwrap();
        let h = hinfnorm(&sys, 1e-12).unwrap();
        // Dense sweep, then golden-section refinement around its best point.
        let ws: Vec<f64> = (0..4000)
            .map(|k| 10f64.powf(-3.0 + 7.0 * k as f64 / 3999.0))
            .collect();
        let (k, peak) = ws
            .iter()
            .enumerate()
            .map(|(k, w)| (k, sigma_max(&sys, *w)))
            .fold((0, 0.0), |b, x| if x.1 > b.1 { x } else { b });
        assert!(
            h.gamma >= peak * (1.0 - 1e-12),
            "trial {trial}: norm {} below sweep peak {peak}",
            h.gamma
        );
        let (mut lo, mut hi) = (
            ws[k.saturating_sub(1)].ln(),
            ws[(k + 1).min(ws.len() - 1)].ln(),
        );
        let gr = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..100 {
            let (c, d) = (hi - gr * (hi - lo), lo + gr * (hi - lo));
            if sigma_max(&sys, c.exp()) > sigma_max(&sys, d.exp()) {
                hi = d;
            } else {
                lo = c;
            }
        }
        let refined = sigma_max(&sys, (0.5 * (lo + hi)).exp())
            .max(sigma_max(&sys, 0.0))
            .max(sys.d.clone().svd(false, false).singular_values.max());
        assert!(
            (h.gamma / refined - 1.0).abs() < 1e-6,
            "trial {trial}: {} vs refined {refined}",
            h.gamma
        );
    }
}

#[test]
fn lqr_has_the_guaranteed_margins() {
    // SISO LQR: |1 + L(jw)| >= 1 (Kalman's inequality), so PM >= 60 deg (chapter 1.3.4.2).
    let a = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 2.0, -1.0, 0.5]);
    let b = DMatrix::from_row_slice(3, 1, &[0.0, 0.0, 1.0]);
    let d = lqr(
        &a,
        &b,
        &DMatrix::identity(3, 3),
        &DMatrix::from_element(1, 1, 0.1),
    )
    .unwrap();
    let sys = Ss::new(
        a.clone(),
        b.clone(),
        d.k.clone(),
        DMatrix::zeros(1, 1),
        None,
    )
    .unwrap();
    let ws: Vec<f64> = (0..3000)
        .map(|k| 10f64.powf(-3.0 + 6.0 * k as f64 / 2999.0))
        .collect();
    for w in ws {
        let l = freqresp_ss(&sys, Complex::new(0.0, w)).unwrap()[(0, 0)];
        assert!(
            (l + 1.0).norm() >= 1.0 - 1e-9,
            "|1 + L| = {} at {w}",
            (l + 1.0).norm()
        );
    }
}

#[test]
fn lqg_poles_are_the_union_of_regulator_and_estimator_poles() {
    let a = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, -2.0, -0.3, 1.0, 0.0, 0.0, -1.0]);
    let b = DMatrix::from_row_slice(3, 1, &[0.0, 0.0, 1.0]);
    let c = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
    let g = DMatrix::identity(3, 3);
    let k = lqg(
        &a,
        &b,
        &c,
        &DMatrix::identity(3, 3),
        &DMatrix::from_element(1, 1, 1.0),
        &g,
        &(DMatrix::identity(3, 3) * 0.1),
        &DMatrix::from_element(1, 1, 0.01),
    )
    .unwrap();
    let mut union = k.regulator_poles.clone();
    union.extend(k.estimator_poles.iter().copied());
    for p in &k.closed_loop_poles {
        assert!(
            union
                .iter()
                .any(|q| (p - q).norm() < 1e-7 * p.norm().max(1.0)),
            "{p} not in the union"
        );
    }
    assert_eq!(k.closed_loop_poles.len(), 6);
    assert!(k.closed_loop_poles.iter().all(|p| p.re < 0.0));
}

#[test]
fn servo_and_reference_gain_give_unit_dc_gain() {
    // Short-period-like 2-state plant, output: the first state.
    let a = DMatrix::from_row_slice(2, 2, &[-1.0, 1.0, -10.0, -2.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 5.0]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    let d = lqr(
        &a,
        &b,
        &DMatrix::identity(2, 2),
        &DMatrix::from_element(1, 1, 1.0),
    )
    .unwrap();
    let n = reference_gain(&a, &b, &c, &d.k).unwrap();
    // y_ss = -C (A - B K)^-1 B N r = r (1.80).
    let acl = &a - &b * &d.k;
    let dc = -(&c * acl.try_inverse().unwrap() * &b * &n);
    assert!((dc[(0, 0)] - 1.0).abs() < 1e-12);
    // Servo: with integral action the DC gain from r to y is exactly 1 (1.81-1.82).
    let (k, ki, _) = lqr_servo(
        &a,
        &b,
        &c,
        &DMatrix::identity(3, 3),
        &DMatrix::from_element(1, 1, 1.0),
    )
    .unwrap();
    let mut acl = DMatrix::zeros(3, 3);
    acl.view_mut((0, 0), (2, 2)).copy_from(&(&a - &b * &k));
    acl.view_mut((0, 2), (2, 1)).copy_from(&(-(&b * &ki)));
    acl.view_mut((2, 0), (1, 2)).copy_from(&(-&c));
    let br = DMatrix::from_row_slice(3, 1, &[0.0, 0.0, 1.0]);
    let cy = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
    assert!(eig(&acl).unwrap().iter().all(|p| p.re < 0.0));
    let dc = -(&cy * acl.try_inverse().unwrap() * &br);
    assert!((dc[(0, 0)] - 1.0).abs() < 1e-12);
}

#[test]
fn bryson_weights() {
    let (q, r) = bryson(&[0.1, 2.0], &[0.5], None, None, 3.0).unwrap();
    // alpha_i^2 = 1/2 each; beta^2 = 1.
    assert!((q[(0, 0)] - 0.5 / 0.01).abs() < 1e-12 && (q[(1, 1)] - 0.5 / 4.0).abs() < 1e-12);
    assert!((r[(0, 0)] - 3.0 / 0.25).abs() < 1e-12);
    assert!(bryson(&[0.0], &[1.0], None, None, 1.0).is_err());
}

#[test]
fn refusals_name_the_matrix_and_the_reason() {
    let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
    let i2 = DMatrix::<f64>::identity(2, 2);
    let r1 = DMatrix::from_element(1, 1, 1.0);
    // Wrong shape.
    let e = care(&a, &DMatrix::zeros(3, 1), &i2, &r1).unwrap_err();
    assert!(
        matches!(&e, DesignError::Shape { what, .. } if what == "B"),
        "{e}"
    );
    assert!(e.to_string().contains("B: expected 2x1, got 3x1"), "{e}");
    // The unstable mode at 1 is not reachable.
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let e = lqr(&a, &b, &i2, &r1).unwrap_err();
    assert!(matches!(e, DesignError::NotStabilisable { .. }), "{e}");
    assert!(e.to_string().contains("mode at 1.000000"), "{e}");
    // ... nor seen by the sensor.
    let c = DMatrix::from_row_slice(1, 2, &[0.0, 1.0]);
    let e = lqe(&a, &i2, &c, &i2, &r1).unwrap_err();
    assert!(matches!(e, DesignError::NotDetectable { .. }), "{e}");
    // R not positive definite.
    let bb = DMatrix::from_row_slice(2, 1, &[1.0, 1.0]);
    let e = lqr(&a, &bb, &i2, &DMatrix::from_element(1, 1, 0.0)).unwrap_err();
    assert!(
        matches!(&e, DesignError::NotPositiveDefinite { what, .. } if what == "R"),
        "{e}"
    );
    let e = lqr(&a, &bb, &i2, &DMatrix::from_element(1, 1, -2.0)).unwrap_err();
    assert!(e.to_string().contains("R is not positive definite"), "{e}");
    // The norm of an unstable system.
    let sys = Ss::new(a.clone(), bb.clone(), c.clone(), DMatrix::zeros(1, 1), None).unwrap();
    let e = hinfnorm(&sys, 1e-9).unwrap_err();
    assert!(matches!(e, DesignError::Unstable { .. }), "{e}");
    // Placement: uncontrollable, repeated beyond rank(B), a pole without its conjugate.
    let p2 = [Complex::new(-1.0, 0.0), Complex::new(-2.0, 0.0)];
    assert!(matches!(
        acker(&a, &b, &p2).unwrap_err(),
        DesignError::NotControllable { rank: 1, n: 2 }
    ));
    let rep = [Complex::new(-1.0, 0.0), Complex::new(-1.0, 0.0)];
    assert!(matches!(
        place(&a, &bb, &rep).unwrap_err(),
        DesignError::Poles(_)
    ));
    let lone = [Complex::new(-1.0, 1.0), Complex::new(-2.0, 0.0)];
    assert!(acker(&a, &bb, &lone)
        .unwrap_err()
        .to_string()
        .contains("has no conjugate"));
    // A single-input request with several inputs.
    assert!(acker(&a, &i2, &p2)
        .unwrap_err()
        .to_string()
        .contains("Ackermann is single-input"));
}

#[test]
fn margins_of_a_pure_integrator_with_lag() {
    // L = 1 / (s (s + 1)): |L| = 1 at w^2 sqrt(w^2 + 1) = 1, PM = 90 - atan(w) deg, GM infinite.
    let m = margins(&Tf::new(vec![1.0], vec![1.0, 1.0, 0.0]).unwrap()).unwrap();
    let wc = ((5f64.sqrt() - 1.0) / 2.0).sqrt();
    assert!((m.w_gc - wc).abs() < 1e-9);
    assert!((m.pm_deg - (90.0 - wc.atan().to_degrees())).abs() < 1e-7);
    assert!(m.gm.is_infinite());
    assert!((m.delay_margin_s - m.pm_deg.to_radians() / wc).abs() < 1e-12);
}

#[test]
fn lead_design_gives_the_requested_phase_margin_at_the_crossover() {
    use flightloop_loops::design::classical::{lag, lead};
    // The chapter's example plant G = 200 / ((0.05 s + 1)^2 (10 s + 1)).
    let den = flightloop_loops::design::analysis::polymul(
        &flightloop_loops::design::analysis::polymul(&[0.05, 1.0], &[0.05, 1.0]),
        &[10.0, 1.0],
    );
    let g = Tf::new(vec![200.0], den).unwrap();
    let c = lead(&g, 20.0, 45.0).unwrap();
    let l = g.series(&c.tf());
    let m = margins(&l).unwrap();
    assert!((m.w_gc - 20.0).abs() < 1e-6, "crossover {}", m.w_gc);
    assert!((m.pm_deg - 45.0).abs() < 1e-6, "phase margin {}", m.pm_deg);
    // Lag: unit gain at high frequency, kc at DC, zero a decade below crossover.
    let lg = lag(30.0, 5.0).unwrap();
    assert!((lg.tf().eval(Complex::new(0.0, 0.0)).re - 5.0).abs() < 1e-12);
    assert!((lg.tf().eval(Complex::new(0.0, 1e6)).norm() - 1.0).abs() < 1e-5);
    assert!((lg.z - 3.0).abs() < 1e-12);
    assert!(
        lead(&g, 30.0, 150.0).is_err(),
        "150 deg cannot come from one lead"
    );
}

#[test]
fn discrete_pid_tracks_and_does_not_wind_up() {
    use flightloop_loops::design::classical::{pid_tf, Pid};
    // Plant y' = -y + u, PI control: the closed loop settles at r.
    let mut pid = Pid::new(2.0, 1.0, 0.0, 0.01, 10.0, 5.0);
    let (mut y, dt) = (0.0, 1e-3);
    // Closed-loop poles -0.38 and -2.6: after 60 s the error is below e^-22.
    for _ in 0..60_000 {
        let u = pid.step(1.0, y, dt);
        y += dt * (-y + u);
    }
    assert!((y - 1.0).abs() < 1e-6, "{y}");
    // Saturated: the integrator stops growing (conditional integration) and stays bounded.
    let mut pid = Pid::new(1.0, 10.0, 0.0, 0.01, 1e9, 0.5);
    let mut i_max: f64 = 0.0;
    for _ in 0..10_000 {
        pid.step(100.0, 0.0, 1e-3);
        i_max = i_max.max(pid.integral().abs());
    }
    assert!(i_max < 0.01, "integrator wound up to {i_max}");
    // The transfer function: Kp + Ki/s + Kd s/(tf s + 1) at s = j.
    let g = pid_tf(2.0, 3.0, 0.5, 0.1).unwrap();
    let s = Complex::new(0.0, 1.0);
    let want = Complex::new(2.0, 0.0) + 3.0 / s + s * 0.5 / (s * 0.1 + 1.0);
    assert!((g.eval(s) - want).norm() < 1e-12);
}

#[test]
fn tustin_and_zoh_of_a_first_order_lag() {
    use flightloop_loops::design::c2d::Method;
    use flightloop_loops::design::classical::c2d_tf;
    let (a, t) = (2.0, 0.1);
    let g = Tf::new(vec![a], vec![1.0, a]).unwrap();
    // ZOH: (1 - e^-aT) / (z - e^-aT).
    let z = c2d_tf(&g, t, Method::Zoh).unwrap();
    let e = (-a * t).exp();
    assert!(
        (z.den[1] + e).abs() < 1e-12 && (z.num[z.num.len() - 1] - (1.0 - e)).abs() < 1e-12,
        "{z:?}"
    );
    // Tustin: a T (z + 1) / ((2 + a T) z + (a T - 2)), normalised.
    let tu = c2d_tf(&g, t, Method::Tustin(None)).unwrap();
    let k = 2.0 + a * t;
    assert!(
        (tu.num[0] - a * t / k).abs() < 1e-12 && (tu.den[1] - (a * t - 2.0) / k).abs() < 1e-12,
        "{tu:?}"
    );
}

#[test]
fn transfer_function_algebra() {
    use flightloop_loops::design::analysis::{complementary_sensitivity, sensitivity};
    let g = Tf::new(vec![1.0, 2.0], vec![1.0, 3.0, 2.0]).unwrap(); // (s + 2) / ((s + 1)(s + 2))
    let mut z = g.zeros().unwrap();
    z.sort_by(|a, b| a.re.total_cmp(&b.re));
    assert!((z[0] - Complex::new(-2.0, 0.0)).norm() < 1e-12);
    let mut p = g.poles().unwrap();
    p.sort_by(|a, b| a.re.total_cmp(&b.re));
    assert!((p[0] + 2.0).norm() < 1e-12 && (p[1] + 1.0).norm() < 1e-12);
    assert!((g.dc_gain() - 1.0).abs() < 1e-15);
    let h = Tf::new(vec![3.0], vec![1.0, 5.0]).unwrap();
    let s = Complex::new(0.2, 1.3);
    assert!((g.parallel(&h).eval(s) - (g.eval(s) + h.eval(s))).norm() < 1e-12);
    assert!((g.feedback(&h).eval(s) - g.eval(s) / (1.0 + g.eval(s) * h.eval(s))).norm() < 1e-12);
    // S + T = 1 at every frequency.
    let (ss, tt) = (sensitivity(&g), complementary_sensitivity(&g));
    for w in [0.01, 0.3, 2.0, 40.0] {
        let jw = Complex::new(0.0, w);
        assert!((ss.eval(jw) + tt.eval(jw) - 1.0).norm() < 1e-12);
    }
}

#[test]
fn covariance_propagation_converges_to_the_steady_state_filters() {
    use flightloop_loops::design::lqr::{covariance_step, dcovariance_step, dlqe};
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -2.0, -0.5]);
    let g = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    let (qn, rn) = (
        DMatrix::from_element(1, 1, 0.5),
        DMatrix::from_element(1, 1, 0.1),
    );
    let steady = lqe(&a, &g, &c, &qn, &rn).unwrap();
    let gqg = &g * &qn * g.transpose();
    let rinv = rn.clone().try_inverse().unwrap();
    let mut p = DMatrix::identity(2, 2) * 5.0;
    for _ in 0..40_000 {
        p = covariance_step(&a, &gqg, &c, &rinv, &p, 1e-3);
    }
    assert!(
        (&p - &steady.p).norm() < 1e-9 * steady.p.norm(),
        "{p} vs {}",
        steady.p
    );
    let ad = DMatrix::from_row_slice(2, 2, &[1.0, 0.01, -0.02, 0.995]);
    let ds = dlqe(&ad, &g, &c, &qn, &rn).unwrap();
    let mut p = DMatrix::identity(2, 2);
    for _ in 0..20_000 {
        p = dcovariance_step(&ad, &gqg, &c, &rn, &p).unwrap();
    }
    assert!((&p - &ds.p).norm() < 1e-9 * ds.p.norm());
}

#[test]
fn every_input_channel_of_a_mimo_lqr_keeps_the_guaranteed_margins() {
    use flightloop_loops::design::lqr::channel_margins;
    // Random 6-state, 3-input plant, diagonal R: broken at any one input with the others
    // closed, |1 + L_i| >= 1, hence PM >= 60 deg and a gain reduction to 1/2 (1.3.4.2).
    let mut seed = 3u64;
    let mut rand =
        |r: usize, c: usize| flightloop_loops::design::linalg::lcg_matrix(&mut seed, r, c);
    let a = rand(6, 6) * 2.0;
    let b = rand(6, 3);
    let r = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![0.5, 2.0, 0.1]));
    let d = lqr(&a, &b, &DMatrix::identity(6, 6), &r).unwrap();
    let ch = channel_margins(&a, &b, &d.k).unwrap();
    assert_eq!(ch.len(), 3);
    for (i, (rd, pm)) in ch.iter().enumerate() {
        assert!(*rd >= 1.0 - 1e-6, "input {i}: min |1 + L| = {rd}");
        assert!(*pm >= 60.0 - 1e-6, "input {i}: PM {pm} deg");
    }
    // The per-channel loop is the one the definition names: for the double integrator with
    // damping (A = [[0, 1], [0, -1]], b = [0; 1]) and K = [k, 0], L = k / (s (s + 1)), whose
    // crossover solves wc^2 sqrt(1 + wc^2) = k and whose PM is 90 - atan(wc) deg.
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, -1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let k = DMatrix::from_row_slice(1, 2, &[4.0, 0.0]);
    let (_, pm) = channel_margins(&a, &b, &k).unwrap()[0];
    let wc = ((-1.0 + (1.0f64 + 64.0).sqrt()) / 2.0).sqrt(); // wc^4 + wc^2 = 16
    assert!(
        (pm - (90.0 - wc.atan().to_degrees())).abs() < 1e-6,
        "PM {pm}"
    );
}

#[test]
fn doyles_lqg_is_flagged_fragile_and_a_slow_estimator_is_named() {
    // Doyle (1978): A = [[1, 1], [0, 1]], B = [0; 1], C = [1, 0], Q = q [1 1]' [1 1], G = [1; 1]
    // with noise sigma. As q and sigma grow, the LQG's margins vanish: the input peak
    // sensitivity grows without bound, though the LQR alone keeps its guarantees.
    let a = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    let g = DMatrix::from_row_slice(2, 1, &[1.0, 1.0]);
    let w = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
    let one = DMatrix::from_element(1, 1, 1.0);
    let design =
        |q: f64, sigma: f64| lqg(&a, &b, &c, &(&w * q), &one, &g, &(&one * sigma), &one).unwrap();
    let mild = design(1.0, 1.0);
    let harsh = design(1e4, 1e4);
    assert!(
        mild.checks.input_peak_sensitivity < 20.0,
        "{:?}",
        mild.checks
    );
    assert!(
        harsh.checks.input_peak_sensitivity > 20.0,
        "{:?}",
        harsh.checks
    );
    assert!(harsh.checks.warnings.iter().any(|w| w.contains("fragile")));
    // The peak is that of the SISO loop K(s) G(s): 1 / min |1 + L|, checked on a dense grid.
    let sys_g = Ss::new(a.clone(), b.clone(), c.clone(), DMatrix::zeros(1, 1), None).unwrap();
    let sys_k = Ss::new(
        harsh.ac.clone(),
        harsh.bc.clone(),
        harsh.cc.clone(),
        DMatrix::zeros(1, 1),
        None,
    )
    .unwrap();
    // (DC included: this peak is there.)
    let dense_min = std::iter::once(0.0)
        .chain((0..200_001).map(|i| 10f64.powf(-3.0 + 6.0 * i as f64 / 200_000.0)))
        .map(|w| {
            let s = Complex::new(0.0, w);
            let l =
                freqresp_ss(&sys_k, s).unwrap()[(0, 0)] * freqresp_ss(&sys_g, s).unwrap()[(0, 0)];
            (l + 1.0).norm()
        })
        .fold(f64::INFINITY, f64::min);
    let p = harsh.checks.input_peak_sensitivity;
    assert!(
        p >= 1.0 / dense_min * (1.0 - 1e-6) && p <= 1.0 / dense_min * 1.01,
        "{p} vs {}",
        1.0 / dense_min
    );
    // An estimator driven by little process noise keeps nearly the open-loop poles of a
    // lightly damped stable plant (-0.1 +- j) while the regulator is fast: named.
    let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, -0.2]);
    let slow = lqg(
        &a,
        &b,
        &c,
        &(DMatrix::identity(2, 2) * 100.0),
        &one,
        &g,
        &(&one * 1e-4),
        &one,
    )
    .unwrap();
    assert!(slow.checks.estimator_speed_ratio < 2.0);
    assert!(
        slow.checks.warnings.iter().any(|w| w.contains("2x faster")),
        "{:?}",
        slow.checks
    );
}
