//! Linearisation (chapter 1.2.4): Jacobians of the full nonlinear model at a trim, by
//! central differences, in Euler-angle coordinates (pn, pe, pd, u, v, w, phi, theta, psi,
//! p, q, r); the decoupled longitudinal model in (u, alpha, q, theta) with inputs
//! (delta_t, delta_e) (1.42-1.43) and lateral model in (phi, beta, p, r) with inputs
//! (delta_a, delta_r) (1.44-1.46), gust inputs B_w (1.50-1.52); mode analysis and transfer
//! functions G_ij(s) = C_i (sI - A)^-1 B_j (1.47-1.48).
//!
//! Actuator dynamics are not states of these models: inputs act directly (a quadrotor's
//! inputs are then its rotor speeds as fractions of the maximum).

use glam::DVec3;
use nalgebra::{Complex, DMatrix};
use serde::Serialize;

use crate::rigid_body::State;
use crate::rotation::{euler_rates, euler_to_quat, quat_to_euler};
use crate::trim::Trim;
use crate::vehicle::{Vehicle, Wind, N_IN};

/// Names of the full linear model's states.
pub const FULL_STATES: [&str; 12] = [
    "pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r",
];
/// Longitudinal states (1.42).
pub const LON_STATES: [&str; 4] = ["u", "alpha", "q", "theta"];
/// Lateral states (1.44).
pub const LAT_STATES: [&str; 4] = ["phi", "beta", "p", "r"];

/// A linear model x' = A x + B u + B_w w.
#[derive(Debug, Clone, Serialize)]
pub struct Linear {
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    pub gusts: Vec<String>,
    pub a: Vec<Vec<f64>>,
    pub b: Vec<Vec<f64>>,
    pub b_w: Vec<Vec<f64>>,
}

/// Everything `flightloop linearize` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Linearization {
    pub full: Linear,
    pub longitudinal: Linear,
    pub lateral: Linear,
    pub lon_modes: Vec<Mode>,
    pub lat_modes: Vec<Mode>,
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

/// Converts nested rows to a matrix; errors name the shape problem.
pub fn matrix(rows: &[Vec<f64>], what: &str) -> Result<DMatrix<f64>, String> {
    let n = rows.len();
    let m = rows.first().map(|r| r.len()).unwrap_or(0);
    if n == 0 || m == 0 {
        return Err(format!("{what}: empty matrix"));
    }
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != m) {
        return Err(format!(
            "{what}: row {i} has {} entries, row 0 has {m}",
            r.len()
        ));
    }
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err(format!("{what}: non-finite entry"));
    }
    Ok(DMatrix::from_fn(n, m, |i, j| rows[i][j]))
}

impl Linear {
    /// A as a matrix.
    pub fn a(&self) -> DMatrix<f64> {
        matrix(&self.a, "A").expect("built here")
    }
    /// B as a matrix.
    pub fn b(&self) -> DMatrix<f64> {
        matrix(&self.b, "B").expect("built here")
    }
}

/// Central-difference Jacobian of f: R^n -> R^m at x with per-coordinate steps.
fn jacobian(f: &dyn Fn(&[f64]) -> Vec<f64>, x: &[f64], steps: &[f64]) -> DMatrix<f64> {
    let m = f(x).len();
    let mut jac = DMatrix::zeros(m, x.len());
    for j in 0..x.len() {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[j] += steps[j];
        xm[j] -= steps[j];
        let (fp, fm) = (f(&xp), f(&xm));
        for i in 0..m {
            jac[(i, j)] = (fp[i] - fm[i]) / (2.0 * steps[j]);
        }
    }
    jac
}

fn state_from_euler(x: &[f64], act: [f64; 4]) -> State {
    State {
        p: DVec3::new(x[0], x[1], x[2]),
        v: DVec3::new(x[3], x[4], x[5]),
        q: euler_to_quat(x[6], x[7], x[8]),
        w: DVec3::new(x[9], x[10], x[11]),
        act,
    }
}

/// Euler-coordinate derivative of the full model; inputs act directly.
fn euler_derivative(v: &Vehicle, x: &[f64], u: &[f64], wind: &Wind) -> Vec<f64> {
    let u4: [f64; N_IN] = [u[0], u[1], u[2], u[3]];
    let mut s = state_from_euler(x, [0.0; 4]);
    v.settle_actuators(&mut s, &u4);
    let eff = match v {
        Vehicle::FixedWing(_) => u4,
        Vehicle::Quadrotor(_) => s.act,
    };
    let b = v.forces(&s, &eff, wind);
    let d = crate::rigid_body::rigid_derivative(&s, v.mass(), b.force(), b.moment());
    // Kinematics in Euler angles (1.19); trims are far from gimbal lock.
    let e = euler_rates(x[6], x[7], s.w).unwrap_or(DVec3::splat(f64::NAN));
    vec![
        d.p.x, d.p.y, d.p.z, d.v.x, d.v.y, d.v.z, e.x, e.y, e.z, d.w.x, d.w.y, d.w.z,
    ]
}

fn gust_wind(g: &[f64]) -> Wind {
    Wind {
        steady_ned: DVec3::ZERO,
        gust_body: DVec3::new(g[0], g[1], g[2]),
        gust_rates: DVec3::new(g[3], g[4], g[5]),
    }
}

/// Linearises `vehicle` about `trim`.
pub fn linearize(vehicle: &Vehicle, trim: &Trim) -> Linearization {
    let t = &trim.state;
    let (phi, theta, psi) = quat_to_euler(t.q);
    let x0 = vec![
        t.p.x, t.p.y, t.p.z, t.v.x, t.v.y, t.v.z, phi, theta, psi, t.w.x, t.w.y, t.w.z,
    ];
    let u0: Vec<f64> = trim.input.to_vec();
    let full = full_model(vehicle, &x0, &u0);
    let at = Point {
        vehicle,
        trim,
        x0: &x0,
        u0: &u0,
    };
    let (longitudinal, a_lon) = at.longitudinal();
    let (lateral, a_lat) = at.lateral();
    Linearization {
        full,
        longitudinal,
        lateral,
        lon_modes: modes(&a_lon, ModeSet::Longitudinal).unwrap_or_default(),
        lat_modes: modes(&a_lat, ModeSet::Lateral).unwrap_or_default(),
    }
}

fn names(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// The 12-state model (x0, u0: the trim in Euler-angle coordinates), with the six gusts.
fn full_model(vehicle: &Vehicle, x0: &[f64], u0: &[f64]) -> Linear {
    let g0 = vec![0.0; 6];
    let xs: Vec<f64> = x0
        .iter()
        .enumerate()
        .map(|(i, v)| {
            if (6..9).contains(&i) {
                1e-6
            } else {
                1e-6 * v.abs().max(1.0)
            }
        })
        .collect();
    let us = vec![1e-6; N_IN];
    let gs = vec![1e-6; 6];
    let a = jacobian(
        &|x| euler_derivative(vehicle, x, u0, &Wind::default()),
        x0,
        &xs,
    );
    let b = jacobian(
        &|u| euler_derivative(vehicle, x0, u, &Wind::default()),
        u0,
        &us,
    );
    let bw = jacobian(
        &|g| euler_derivative(vehicle, x0, u0, &gust_wind(g)),
        &g0,
        &gs,
    );
    Linear {
        states: names(&FULL_STATES),
        inputs: names(&vehicle.input_names()),
        gusts: names(&["u_g", "v_g", "w_g", "p_g", "q_g", "r_g"]),
        a: rows(&a),
        b: rows(&b),
        b_w: rows(&bw),
    }
}

/// The trim a reduced model is taken about: the vehicle, and the trim's state and input in
/// Euler-angle coordinates.
struct Point<'a> {
    vehicle: &'a Vehicle,
    trim: &'a Trim,
    x0: &'a [f64],
    u0: &'a [f64],
}

impl Point<'_> {
    /// Longitudinal: (u, alpha, q, theta), inputs (delta_t, delta_e), gusts (u_g, alpha_g,
    /// q_g); with its A for the modes.
    fn longitudinal(&self) -> (Linear, DMatrix<f64>) {
        let (vehicle, t, x0, u0) = (self.vehicle, &self.trim.state, self.x0, self.u0);
        let theta = x0[7];
        let lon = |xl: &[f64], ul: &[f64], gl: &[f64]| -> Vec<f64> {
            let mut x = x0.to_vec();
            x[3] = xl[0];
            x[5] = xl[0] * xl[1].tan();
            x[10] = xl[2];
            x[7] = xl[3];
            let mut u = u0.to_vec();
            u[3] = ul[0];
            u[0] = ul[1];
            // The gust (u_g, alpha_g, q_g) in the state's own coordinates (1.50-1.52): the
            // air moves so that the airspeed components relative to it are those of (u -
            // u_g, alpha - alpha_g), i.e. the body gust is v - v_rel.
            let (u_rel, a_rel) = (xl[0] - gl[0], xl[1] - gl[1]);
            let wind = gust_wind(&[
                x[3] - u_rel,
                0.0,
                x[5] - u_rel * a_rel.tan(),
                0.0,
                gl[2],
                0.0,
            ]);
            let d = euler_derivative(vehicle, &x, &u, &wind);
            let (uu, ww) = (x[3], x[5]);
            let alpha_dot = (uu * d[5] - ww * d[3]) / (uu * uu + ww * ww);
            vec![d[3], alpha_dot, d[10], d[7]]
        };
        let xl0 = [t.v.x, t.v.z.atan2(t.v.x), t.w.y, theta];
        let ul0 = [u0[3], u0[0]];
        let a_lon = jacobian(
            &|x| lon(x, &ul0, &[0.0; 3]),
            &xl0,
            &[1e-6 * xl0[0].abs().max(1.0), 1e-7, 1e-7, 1e-7],
        );
        let b_lon = jacobian(&|u| lon(&xl0, u, &[0.0; 3]), &ul0, &[1e-6; 2]);
        let bw_lon = jacobian(&|g| lon(&xl0, &ul0, g), &[0.0; 3], &[1e-6; 3]);
        let inames = vehicle.input_names();
        let m = Linear {
            states: names(&LON_STATES),
            inputs: vec![inames[3].to_string(), inames[0].to_string()],
            gusts: names(&["u_g", "alpha_g", "q_g"]),
            a: rows(&a_lon),
            b: rows(&b_lon),
            b_w: rows(&bw_lon),
        };
        (m, a_lon)
    }

    /// Lateral: (phi, beta, p, r), inputs (delta_a, delta_r), gusts (beta_g, p_g, r_g); with
    /// its A for the modes.
    fn lateral(&self) -> (Linear, DMatrix<f64>) {
        let (vehicle, t, x0, u0) = (self.vehicle, &self.trim.state, self.x0, self.u0);
        let phi = x0[6];
        let va0 = self.trim.va.max(1e-6);
        let alpha0 = t.v.z.atan2(t.v.x);
        let lat = |xl: &[f64], ul: &[f64], gl: &[f64]| -> Vec<f64> {
            let mut x = x0.to_vec();
            x[6] = xl[0];
            let (sb, cb) = xl[1].sin_cos();
            x[3] = va0 * cb * alpha0.cos();
            x[4] = va0 * sb;
            x[5] = va0 * cb * alpha0.sin();
            x[9] = xl[2];
            x[11] = xl[3];
            let mut u = u0.to_vec();
            u[1] = ul[0];
            u[2] = ul[1];
            let wind = gust_wind(&[0.0, va0 * gl[0], 0.0, gl[1], 0.0, gl[2]]);
            let d = euler_derivative(vehicle, &x, &u, &wind);
            let va = (x[3] * x[3] + x[4] * x[4] + x[5] * x[5]).sqrt();
            let va_dot = (x[3] * d[3] + x[4] * d[4] + x[5] * d[5]) / va;
            let beta_dot = (d[4] * va - x[4] * va_dot) / (va * va * cb);
            vec![d[6], beta_dot, d[9], d[11]]
        };
        let xt0 = [phi, (t.v.y / va0).clamp(-1.0, 1.0).asin(), t.w.x, t.w.z];
        let ut0 = [u0[1], u0[2]];
        let a_lat = jacobian(&|x| lat(x, &ut0, &[0.0; 3]), &xt0, &[1e-7; 4]);
        let b_lat = jacobian(&|u| lat(&xt0, u, &[0.0; 3]), &ut0, &[1e-6; 2]);
        let bw_lat = jacobian(&|g| lat(&xt0, &ut0, g), &[0.0; 3], &[1e-6; 3]);
        let inames = vehicle.input_names();
        let m = Linear {
            states: names(&LAT_STATES),
            inputs: vec![inames[1].to_string(), inames[2].to_string()],
            gusts: names(&["beta_g", "p_g", "r_g"]),
            a: rows(&a_lat),
            b: rows(&b_lat),
            b_w: rows(&bw_lat),
        };
        (m, a_lat)
    }
}

/// Dimensional stability derivatives at a fixed-wing trim, in stability axes (x along the
/// trim's relative wind in the plane of symmetry, y right, z down; the body axes turned by
/// alpha0 about y): the aerodynamic and propulsive force [N] and moment [N m] per unit of
/// velocity [m/s], rate [rad/s] or input (surface [rad], throttle [0..1]), by central
/// differences. X, Y, Z are forces, L, M, N moments; u, v, w velocities, p, q, r rates;
/// de, da, dr, dt the elevator, aileron, rudder and throttle. Gravity is not in them.
pub fn stability_derivatives(
    vehicle: &Vehicle,
    trim: &Trim,
) -> std::collections::BTreeMap<String, f64> {
    let x0 = trim.state;
    let (sa, ca) = trim.alpha.sin_cos();
    // Body from stability axes, and back.
    let to_body = |v: DVec3| DVec3::new(ca * v.x - sa * v.z, v.y, sa * v.x + ca * v.z);
    let to_stab = |v: DVec3| DVec3::new(ca * v.x + sa * v.z, v.y, -sa * v.x + ca * v.z);
    let fm = |x: &State, u: &[f64; N_IN]| {
        let b = vehicle.forces(x, u, &Wind::default());
        (to_stab(b.f_aero + b.f_prop), to_stab(b.moment()))
    };
    let mut out = std::collections::BTreeMap::new();
    let mut put = |name: String, v: f64| {
        out.insert(name, v);
    };
    // Velocity and rate perturbations in stability axes.
    for (k, var) in ["u", "v", "w", "p", "q", "r"].iter().enumerate() {
        let h = if k < 3 { 1e-4 } else { 1e-5 };
        let mut e = DVec3::ZERO;
        e[k % 3] = h;
        let shifted = |sign: f64| {
            let mut x = x0;
            if k < 3 {
                x.v += to_body(e * sign);
            } else {
                x.w += to_body(e * sign);
            }
            fm(&x, &trim.input)
        };
        let ((fp, mp), (fmn, mm)) = (shifted(1.0), shifted(-1.0));
        let (df, dm) = ((fp - fmn) / (2.0 * h), (mp - mm) / (2.0 * h));
        for (force, moment, f, m) in [
            ("X", "L", df.x, dm.x),
            ("Y", "M", df.y, dm.y),
            ("Z", "N", df.z, dm.z),
        ] {
            put(format!("{force}{var}"), f);
            put(format!("{moment}{var}"), m);
        }
    }
    // Inputs, in the vehicle's order (delta_e, delta_a, delta_r, delta_t for the fixed-wing).
    for (j, var) in ["de", "da", "dr", "dt"].iter().enumerate().take(N_IN) {
        let h = 1e-6;
        let at = |sign: f64| {
            let mut u = trim.input;
            u[j] += sign * h;
            fm(&x0, &u)
        };
        let ((fp, mp), (fmn, mm)) = (at(1.0), at(-1.0));
        let (df, dm) = ((fp - fmn) / (2.0 * h), (mp - mm) / (2.0 * h));
        put(format!("X{var}"), df.x);
        put(format!("Y{var}"), df.y);
        put(format!("Z{var}"), df.z);
        put(format!("L{var}"), dm.x);
        put(format!("M{var}"), dm.y);
        put(format!("N{var}"), dm.z);
    }
    out
}

/// A mode of a linear model.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Mode {
    pub name: String,
    /// Eigenvalue (real, imaginary) [1/s]; a pair is listed once with imag > 0.
    pub eigenvalue: (f64, f64),
    /// Natural frequency |lambda| [rad/s].
    pub wn: f64,
    /// Damping ratio -Re / |lambda|.
    pub zeta: f64,
    /// Time to half amplitude (stable) or to double (unstable), ln 2 / |Re| [s]; None if
    /// neutral.
    pub time_to_half_or_double_s: Option<f64>,
    pub stable: bool,
}

/// How to name the modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeSet {
    /// Short period (fast pair) and phugoid (slow pair).
    Longitudinal,
    /// Roll (fast real), spiral (slow real), Dutch roll (pair).
    Lateral,
    /// Generic names.
    Any,
}

/// Eigenvalues of a square matrix, with an iteration cap (nalgebra's plain Schur can loop).
pub fn eigenvalues(a: &DMatrix<f64>) -> Result<Vec<Complex<f64>>, String> {
    if a.nrows() != a.ncols() {
        return Err(format!(
            "A must be square, it is {}x{}",
            a.nrows(),
            a.ncols()
        ));
    }
    let schur = nalgebra::linalg::Schur::try_new(a.clone(), 1e-14, 10_000)
        .ok_or("the Schur decomposition did not converge in 10 000 iterations")?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

/// Mode analysis of A.
pub fn modes(a: &DMatrix<f64>, set: ModeSet) -> Result<Vec<Mode>, String> {
    let ev = eigenvalues(a)?;
    let mut reals: Vec<Complex<f64>> = vec![];
    let mut pairs: Vec<Complex<f64>> = vec![];
    for l in ev {
        if l.im.abs() < 1e-9 * l.norm().max(1e-12) {
            reals.push(Complex::new(l.re, 0.0));
        } else if l.im > 0.0 {
            pairs.push(l);
        }
    }
    let mode = |name: &str, l: Complex<f64>| {
        let wn = l.norm();
        Mode {
            name: name.to_string(),
            eigenvalue: (l.re, l.im),
            wn,
            zeta: if wn > 0.0 { -l.re / wn } else { 0.0 },
            time_to_half_or_double_s: if l.re.abs() > 1e-12 {
                Some(std::f64::consts::LN_2 / l.re.abs())
            } else {
                None
            },
            stable: l.re < 0.0,
        }
    };
    pairs.sort_by(|a, b| b.norm().total_cmp(&a.norm()));
    reals.sort_by(|a, b| b.norm().total_cmp(&a.norm()));
    let mut out = vec![];
    match set {
        ModeSet::Longitudinal if pairs.len() == 2 => {
            out.push(mode("short period", pairs[0]));
            out.push(mode("phugoid", pairs[1]));
            for l in reals {
                out.push(mode("real", l));
            }
        }
        ModeSet::Lateral if pairs.len() == 1 && reals.len() == 2 => {
            out.push(mode("roll", reals[0]));
            out.push(mode("Dutch roll", pairs[0]));
            out.push(mode("spiral", reals[1]));
        }
        _ => {
            for l in pairs {
                out.push(mode("oscillatory", l));
            }
            for l in reals {
                out.push(mode("real", l));
            }
        }
    }
    Ok(out)
}

/// Coefficients (highest power first) of prod (s - l_k), real parts.
fn poly_from_roots(roots: &[Complex<f64>]) -> Vec<f64> {
    let mut c = vec![Complex::new(1.0, 0.0)];
    for r in roots {
        let mut n = vec![Complex::new(0.0, 0.0); c.len() + 1];
        for (i, ci) in c.iter().enumerate() {
            n[i] += ci;
            n[i + 1] -= ci * r;
        }
        c = n;
    }
    c.iter().map(|z| z.re).collect()
}

/// A transfer function num(s) / den(s), coefficients highest power first.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TransferFunction {
    pub output: String,
    pub input: String,
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

/// G_ij(s) = C_i (sI - A)^-1 B_j for state outputs: num = det(sI - A + B_j C_i) - det(sI - A).
pub fn transfer_functions(lin: &Linear) -> Result<Vec<TransferFunction>, String> {
    let a = lin.a();
    let b = lin.b();
    let den = poly_from_roots(&eigenvalues(&a)?);
    let mut out = vec![];
    for (i, out_name) in lin.states.iter().enumerate() {
        for (j, in_name) in lin.inputs.iter().enumerate() {
            let mut abc = a.clone();
            for r in 0..a.nrows() {
                abc[(r, i)] -= b[(r, j)];
            }
            let p = poly_from_roots(&eigenvalues(&abc)?);
            let scale = den.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1.0);
            let mut num: Vec<f64> = p.iter().zip(&den).map(|(x, y)| x - y).skip(1).collect();
            for v in num.iter_mut() {
                if v.abs() < 1e-12 * scale {
                    *v = 0.0;
                }
            }
            out.push(TransferFunction {
                output: out_name.clone(),
                input: in_name.clone(),
                num,
                den: den.clone(),
            });
        }
    }
    Ok(out)
}
