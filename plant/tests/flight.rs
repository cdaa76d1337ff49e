//! Whole-model checks of the plant: trims flown open loop, the linear model against the
//! nonlinear one, and the Aerosonde's modes.

use flightloop_plant::linear::{linearize, modes, transfer_functions, ModeSet};
use flightloop_plant::rigid_body::{rk4, State};
use flightloop_plant::rotation::quat_to_euler;
use flightloop_plant::trim::{trim, TrimRequest};
use flightloop_plant::{Vehicle, Wind};
use nalgebra::{Complex, DMatrix, DVector};

fn fly(
    v: &Vehicle,
    x0: &State,
    seconds: f64,
    input: impl Fn(f64) -> [f64; 4],
    mut each: impl FnMut(f64, &State),
) -> State {
    let dt = 1e-3;
    let mut x = *x0;
    let n = (seconds / dt).round() as usize;
    for k in 0..n {
        let t = k as f64 * dt;
        let u = input(t);
        x = rk4(&x, dt, |s| v.derivative(s, &u, &Wind::default()).0);
        each(t + dt, &x);
    }
    x
}

/// A doublet of `amp` for 1 s each way on vehicle input `input` (the linear model's input
/// `model_input`), flown by the nonlinear model from the trim and by x' = A x + B u alongside
/// (RK4, input held over each step) for `seconds`; `nl` maps the nonlinear state to the
/// model's deviations. Returns the peak of each deviation and the largest difference.
fn doublet_against_model(
    v: &Vehicle,
    t: &flightloop_plant::trim::Trim,
    (a, b): (&DMatrix<f64>, &DMatrix<f64>),
    (input, model_input): (usize, usize),
    amp: f64,
    seconds: f64,
    nl: impl Fn(&State) -> [f64; 4],
) -> ([f64; 4], [f64; 4]) {
    let doublet = move |t_s: f64| {
        if t_s < 1.0 {
            amp
        } else if t_s < 2.0 {
            -amp
        } else {
            0.0
        }
    };
    let dt = 1e-3;
    let mut xl = DVector::<f64>::zeros(4);
    let (mut peak, mut err) = ([0.0f64; 4], [0.0f64; 4]);
    fly(
        v,
        &t.state,
        seconds,
        |s| {
            let mut u = t.input;
            u[input] += doublet(s);
            u
        },
        |s, x| {
            let mut du = DVector::zeros(b.ncols());
            du[model_input] = doublet(s - dt);
            let f = |x: &DVector<f64>| a * x + b * &du;
            let k1 = f(&xl);
            let k2 = f(&(&xl + &k1 * (dt / 2.0)));
            let k3 = f(&(&xl + &k2 * (dt / 2.0)));
            let k4 = f(&(&xl + &k3 * dt));
            xl += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
            let d = nl(x);
            for i in 0..4 {
                peak[i] = peak[i].max(d[i].abs());
                err[i] = err[i].max((d[i] - xl[i]).abs());
            }
        },
    );
    (peak, err)
}

#[test]
fn a_trimmed_aerosonde_flown_open_loop_stays_in_trim_for_10_s() {
    let v = Vehicle::load("aerosonde").unwrap();
    let t = trim(&v, &TrimRequest::level(25.0)).unwrap();
    let lin = linearize(&v, &t);
    let spiral = lin.lat_modes.iter().find(|m| m.name == "spiral").unwrap();
    let mut worst: f64 = 0.0;
    let end = fly(
        &v,
        &t.state,
        10.0,
        |_| t.input,
        |_, x| {
            let dv = (x.v - t.state.v).length();
            let dw = (x.w - t.state.w).length();
            worst = worst.max(dv).max(dw);
        },
    );
    let (phi, theta, _) = quat_to_euler(end.q);
    // The trim residual is below 1e-8 m/s^2; its effect over 10 s grows at most with the
    // unstable spiral, e^(lambda 10 s), and through the lightly damped phugoid. A bound of
    // 1e-3 m/s (rad/s) is many orders above that and far below any real departure.
    let growth = (spiral.eigenvalue.0.max(0.0) * 10.0).exp();
    assert!(worst < 1e-3 * growth, "max deviation {worst}");
    assert!((phi - t.phi).abs() < 1e-3 && (theta - t.theta).abs() < 1e-3);
    // Level flight: altitude held (NED down constant) to a millimetre.
    assert!(end.p.z.abs() < 1e-2, "altitude change {}", end.p.z);
    assert!((end.p.x - 250.0 * (t.theta - t.alpha).cos()).abs() < 0.1);
}

#[test]
fn the_longitudinal_model_predicts_an_elevator_doublet() {
    let v = Vehicle::load("aerosonde").unwrap();
    let t = trim(&v, &TrimRequest::level(25.0)).unwrap();
    let lin = linearize(&v, &t);
    let a = lin.longitudinal.a();
    let b = lin.longitudinal.b();
    // Structure of (1.42): theta' = q at wings level.
    for (j, want) in [0.0, 0.0, 1.0, 0.0].iter().enumerate() {
        assert!((a[(3, j)] - want).abs() < 1e-6, "A[3][{j}] = {}", a[(3, j)]);
    }
    // 0.01 rad of elevator (input 0; the model's input 1): small, so second-order terms are
    // ~1 % of the response.
    let x0 = t.state;
    let alpha0 = x0.v.z.atan2(x0.v.x);
    let (_, th0, _) = quat_to_euler(x0.q);
    let (peak, err) = doublet_against_model(&v, &t, (&a, &b), (0, 1), 0.01, 6.0, |x| {
        let (_, th, _) = quat_to_euler(x.q);
        [
            x.v.x - x0.v.x,
            x.v.z.atan2(x.v.x) - alpha0,
            x.w.y - x0.w.y,
            th - th0,
        ]
    });
    for i in 0..4 {
        assert!(peak[i] > 0.0);
        // Within 5 % of the peak response: linearisation error is second order in a 1 %
        // input, plus the central-difference Jacobian.
        assert!(
            err[i] < 0.05 * peak[i],
            "state {i}: error {} vs peak {}",
            err[i],
            peak[i]
        );
    }
}

#[test]
fn aerosonde_modes_at_25_m_s() {
    let v = Vehicle::load("aerosonde").unwrap();
    let t = trim(&v, &TrimRequest::level(25.0)).unwrap();
    let lin = linearize(&v, &t);
    let find = |ms: &[flightloop_plant::linear::Mode], n: &str| {
        ms.iter()
            .find(|m| m.name == n)
            .cloned()
            .unwrap_or_else(|| panic!("no {n} in {ms:?}"))
    };
    let sp = find(&lin.lon_modes, "short period");
    let ph = find(&lin.lon_modes, "phugoid");
    let roll = find(&lin.lat_modes, "roll");
    let spiral = find(&lin.lat_modes, "spiral");
    let dutch = find(&lin.lat_modes, "Dutch roll");
    assert!(
        sp.wn > 10.0 * ph.wn,
        "short period {} vs phugoid {}",
        sp.wn,
        ph.wn
    );
    assert!(sp.stable && sp.zeta > 0.3, "{sp:?}");
    // Roll: a fast, well damped real mode; spiral: slow, unstable or nearly neutral.
    assert!(
        roll.eigenvalue.1 == 0.0 && roll.eigenvalue.0 < -5.0,
        "{roll:?}"
    );
    assert!(
        spiral.eigenvalue.1 == 0.0 && spiral.eigenvalue.0 > -0.1,
        "{spiral:?}"
    );
    assert!(roll.wn > 20.0 * spiral.wn);
    assert!(dutch.eigenvalue.1 > 0.5 && dutch.stable, "{dutch:?}");
}

#[test]
fn transfer_functions_equal_c_si_minus_a_inverse_b() {
    let v = Vehicle::load("aerosonde").unwrap();
    let t = trim(&v, &TrimRequest::level(25.0)).unwrap();
    let lin = linearize(&v, &t);
    let tfs = transfer_functions(&lin.longitudinal).unwrap();
    assert_eq!(tfs.len(), 8);
    let a = lin.longitudinal.a();
    let b = lin.longitudinal.b();
    let s = Complex::new(0.3, 2.0);
    let ac = a.map(|x| Complex::new(x, 0.0));
    let si = DMatrix::<Complex<f64>>::identity(4, 4) * s;
    let inv = (si - ac).try_inverse().unwrap();
    let eval = |p: &[f64]| p.iter().fold(Complex::new(0.0, 0.0), |acc, c| acc * s + c);
    for tf in &tfs {
        let i = lin
            .longitudinal
            .states
            .iter()
            .position(|n| *n == tf.output)
            .unwrap();
        let j = lin
            .longitudinal
            .inputs
            .iter()
            .position(|n| *n == tf.input)
            .unwrap();
        let direct: Complex<f64> = (0..4).map(|k| inv[(i, k)] * b[(k, j)]).sum();
        let g = eval(&tf.num) / eval(&tf.den);
        assert!(
            (g - direct).norm() < 1e-8 * direct.norm().max(1e-6),
            "{} / {}: {g} vs {direct}",
            tf.output,
            tf.input
        );
    }
}

#[test]
fn modes_of_a_given_matrix() {
    // Mass-spring-damper wn = 2, zeta = 0.1, plus a real pole at -3.
    let a = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, -4.0, -0.4, 0.0, 0.0, 0.0, -3.0]);
    let m = modes(&a, ModeSet::Any).unwrap();
    let osc = m.iter().find(|m| m.name == "oscillatory").unwrap();
    assert!((osc.wn - 2.0).abs() < 1e-12 && (osc.zeta - 0.1).abs() < 1e-12);
    let real = m.iter().find(|m| m.name == "real").unwrap();
    assert!((real.time_to_half_or_double_s.unwrap() - std::f64::consts::LN_2 / 3.0).abs() < 1e-12);
}

/// The x500's mixer: the requested torque exactly when it fits; when the yaw torque does
/// not, roll and pitch torque and collective thrust are kept and only yaw is cut back, to
/// the share that keeps every rotor within its range.
#[test]
fn the_quadrotor_mixer_gives_up_yaw_first() {
    let Vehicle::Quadrotor(q) = Vehicle::load("x500").unwrap() else {
        panic!("x500 is a quadrotor")
    };
    let r = &q.p.rotors;
    let hover = q.mass.m * q.p.mass.g;
    // Rotor thrusts back from commands (fractions of max speed): T = k (u w_max)^2.
    let wrench = |u: [f64; 4]| {
        let t = nalgebra::Vector4::from_iterator(
            u.iter()
                .map(|u| r.motor_constant * (u * r.max_rot_velocity).powi(2)),
        );
        q.alloc * t
    };
    let small = glam::DVec3::new(0.05, -0.03, 0.01);
    let w = wrench(q.mix(hover, small));
    for (got, want) in w.iter().zip([hover, small.x, small.y, small.z]) {
        assert!((got - want).abs() < 1e-9, "{w:?}");
    }
    // A yaw demand far beyond what drag torque can give at hover.
    let big = glam::DVec3::new(0.3, -0.2, 5.0);
    let u = q.mix(hover, big);
    assert!(u.iter().all(|u| (0.0..=1.0).contains(u)), "{u:?}");
    let w = wrench(u);
    for (got, want) in w.iter().zip([hover, big.x, big.y]) {
        assert!(
            (got - want).abs() < 1e-6,
            "roll, pitch and thrust kept: {w:?}"
        );
    }
    assert!(
        w[3] > 0.0 && w[3] < big.z,
        "yaw cut back, same sign: {}",
        w[3]
    );
    // ...to the most that fits: one rotor at a limit of its range.
    let at_limit = u.iter().any(|u| *u < 1e-9 || *u > 1.0 - 1e-9);
    assert!(at_limit, "{u:?}");
}

#[test]
fn the_lateral_model_predicts_aileron_and_rudder_doublets() {
    let v = Vehicle::load("aerosonde").unwrap();
    let t = trim(&v, &TrimRequest::level(25.0)).unwrap();
    let lin = linearize(&v, &t);
    let a = lin.lateral.a();
    let b = lin.lateral.b();
    // Structure of (1.44): phi' = p + tan(theta0) r.
    assert!((a[(0, 2)] - 1.0).abs() < 1e-6 && (a[(0, 3)] - t.theta.tan()).abs() < 1e-6);
    let va0 = t.va;
    for (input, amp) in [(1usize, 0.005), (2, 0.01)] {
        // A doublet on the aileron (input 1) or the rudder (input 2): small, so the
        // second-order terms (and the longitudinal coupling they carry) stay near 1 %.
        let (peak, err) =
            doublet_against_model(&v, &t, (&a, &b), (input, input - 1), amp, 5.0, |x| {
                let (phi, _, _) = quat_to_euler(x.q);
                [
                    phi - t.phi,
                    (x.v.y / va0).asin() - t.beta,
                    x.w.x - t.state.w.x,
                    x.w.z - t.state.w.z,
                ]
            });
        for i in 0..4 {
            assert!(peak[i] > 0.0);
            // Within 5 % of the peak, as for the elevator doublet.
            assert!(
                err[i] < 0.05 * peak[i],
                "input {input}, state {i}: error {} vs peak {}",
                err[i],
                peak[i]
            );
        }
    }
}

#[test]
fn a_gust_acts_as_the_opposite_motion_relative_to_the_air() {
    // (1.50-1.52): B_w = -(the aerodynamic part of A) column by column. A longitudinal gust
    // u_g moves the air as -u does, alpha_g as -alpha, q_g as -q except in the kinematics
    // (theta' = q and the 1 of alpha' = q + ...); laterally beta_g, p_g, r_g likewise. Both
    // matrices come from independent central differences (of the state and of the gust input).
    let v = Vehicle::load("aerosonde").unwrap();
    let t = trim(&v, &TrimRequest::level(25.0)).unwrap();
    let lin = linearize(&v, &t);
    let (a, bw) = (
        lin.longitudinal.a(),
        DMatrix::from_fn(4, 3, |i, j| lin.longitudinal.b_w[i][j]),
    );
    // Kinematic parts removed: u' = X / m - q w (the -w0 of column q), alpha' = q + ...,
    // theta' = q.
    let mut aero = a.columns(0, 3).into_owned();
    aero[(0, 2)] += t.state.v.z;
    aero[(1, 2)] -= 1.0;
    aero[(3, 2)] -= 1.0;
    // The gravity terms of column 1 (alpha) are not aerodynamic: alpha at fixed speed tilts
    // the velocity, not the air; they are zero in level flight (theta0 = alpha0 here), and
    // the tolerance below covers the difference scheme (steps 1e-6 to 1e-7).
    let tol = |x: f64| 1e-4 * x.abs().max(1e-2);
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                (bw[(i, j)] + aero[(i, j)]).abs() < tol(aero[(i, j)]),
                "lon B_w[{i}][{j}] = {} vs -A = {}",
                bw[(i, j)],
                -aero[(i, j)]
            );
        }
    }
    let (a, bw) = (
        lin.lateral.a(),
        DMatrix::from_fn(4, 3, |i, j| lin.lateral.b_w[i][j]),
    );
    // Lateral gusts (beta_g, p_g, r_g) against the columns of (beta, p, r), with the
    // kinematics of v' = Y / m + p w - r u removed from the row of beta (its p and r columns:
    // w0 / Va and -u0 / Va).
    let mut aero = DMatrix::from_fn(4, 3, |i, j| a[(i, j + 1)]);
    aero[(1, 1)] -= t.state.v.z / t.va;
    aero[(1, 2)] += t.state.v.x / t.va;
    for i in 1..4 {
        for j in 0..3 {
            assert!(
                (bw[(i, j)] + aero[(i, j)]).abs() < tol(aero[(i, j)]),
                "lat B_w[{i}][{j}] = {} vs -A = {}",
                bw[(i, j)],
                -aero[(i, j)]
            );
        }
    }
}

#[test]
fn a_climbing_helix_trim_flown_open_loop_climbs_and_turns_as_asked() {
    let v = Vehicle::load("aerosonde").unwrap();
    let (va, gamma, radius) = (25.0, 3f64.to_radians(), 150.0);
    let t = trim(
        &v,
        &TrimRequest {
            va,
            gamma,
            radius: Some(radius),
            course: 0.0,
        },
    )
    .unwrap();
    assert!(t.residual < 1e-6, "residual {}", t.residual);
    // psi' = Va cos(gamma) / R (a right turn), climb rate Va sin(gamma).
    assert!((t.psi_dot - va * gamma.cos() / radius).abs() < 1e-9);
    let mut psi_prev = quat_to_euler(t.state.q).2;
    let mut turned = 0.0;
    let end = fly(
        &v,
        &t.state,
        10.0,
        |_| t.input,
        |_, x| {
            let psi = quat_to_euler(x.q).2;
            let mut d = psi - psi_prev;
            if d > std::f64::consts::PI {
                d -= 2.0 * std::f64::consts::PI;
            } else if d < -std::f64::consts::PI {
                d += 2.0 * std::f64::consts::PI;
            }
            turned += d;
            psi_prev = psi;
        },
    );
    // Over 10 s: heading turned by psi' 10 s and altitude gained Va sin(gamma) 10 s, to 1 %
    // (the spiral mode, unstable, grows a residual of 1e-6 by e^(0.09 10) ~ 2.5 only).
    let climb = -(end.p.z - t.state.p.z);
    assert!(
        (turned / (t.psi_dot * 10.0) - 1.0).abs() < 0.01,
        "turned {turned} rad"
    );
    assert!(
        (climb / (va * gamma.sin() * 10.0) - 1.0).abs() < 0.01,
        "climbed {climb} m"
    );
    // Still on the circle: constant airspeed, constant bank.
    let (phi, _, _) = quat_to_euler(end.q);
    assert!((phi - t.phi).abs() < 1e-3 && (end.v.length() - va).abs() < 1e-2);
}

#[test]
fn stability_derivatives_by_name_agree_with_the_models_and_have_the_classical_signs() {
    use flightloop_plant::linear::stability_derivatives;
    let v = Vehicle::load("aerosonde").unwrap();
    let t = trim(&v, &TrimRequest::level(25.0)).unwrap();
    let lin = linearize(&v, &t);
    let d = stability_derivatives(&v, &t);
    let Vehicle::FixedWing(fw) = &v else {
        unreachable!()
    };
    let (m, jyy) = (fw.mass.m, fw.mass.j.y_axis.y);
    // The same physics as the models' entries where the axes coincide: M_q / Jyy is
    // A_lon[q][q] (1.42) and Y_v / m is A_lat[beta][beta] (1.44, Y_beta = U0 Y_v); both are
    // central differences of the same forces, so they agree to the difference scheme.
    let (a_lon, a_lat) = (lin.longitudinal.a(), lin.lateral.a());
    assert!(
        (d["Mq"] / jyy - a_lon[(2, 2)]).abs() < 1e-5 * a_lon[(2, 2)].abs(),
        "Mq {}",
        d["Mq"]
    );
    assert!(
        (d["Yv"] / m - a_lat[(1, 1)]).abs() < 1e-4 * a_lat[(1, 1)].abs(),
        "Yv {}",
        d["Yv"]
    );
    // Static and dynamic stability of a conventional airplane: drag grows with speed, lift
    // with angle of attack (Z_w < 0), pitch stiffness and damping (M_w, M_q < 0), side force
    // against sideslip, weathercock stability (N_v > 0), dihedral effect (L_v < 0), roll and
    // yaw damping (L_p, N_r < 0); the elevator's trailing edge down pitches the nose down.
    for (name, sign) in [
        ("Xu", -1.0),
        ("Zw", -1.0),
        ("Mw", -1.0),
        ("Mq", -1.0),
        ("Yv", -1.0),
        ("Nv", 1.0),
        ("Lv", -1.0),
        ("Lp", -1.0),
        ("Nr", -1.0),
        ("Mde", -1.0),
        ("Xdt", 1.0),
    ] {
        assert!(d[name] * sign > 0.0, "{name} = {}", d[name]);
    }
}
