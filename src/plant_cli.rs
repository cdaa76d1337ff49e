//! `flightloop plant derivatives`, `trim`, `linearize` and `modes`: the plant library as a
//! command-line tool. JSON with --json, a readable summary otherwise.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use flightloop_plant::linear::{self, linearize, modes, transfer_functions, Linear, ModeSet};
use flightloop_plant::rigid_body::{rigid_derivative, State};
use flightloop_plant::rotation::quat_normalize;
use flightloop_plant::trim::{trim, Trim, TrimRequest};
use flightloop_plant::{Vehicle, Wind};
use glam::DVec3;
use serde_json::{json, Value};

/// Trim arguments shared by `trim` and `linearize`.
#[derive(Args, Debug, Clone)]
pub struct TrimArgs {
    /// aerosonde, x500, or a vehicle TOML file.
    #[arg(long)]
    pub vehicle: String,
    /// Airspeed (fixed-wing) or speed (quadrotor) [m/s].
    #[arg(long, default_value_t = 25.0)]
    pub va: f64,
    /// Flight-path angle [deg], positive climbing.
    #[arg(long, default_value_t = 0.0)]
    pub gamma_deg: f64,
    /// Turn radius [m], positive to the right; omit for a straight line.
    #[arg(long)]
    pub radius_m: Option<f64>,
    #[arg(long)]
    pub json: bool,
}

/// `flightloop plant ...`
#[derive(Subcommand, Debug, Clone)]
pub enum PlantCmd {
    /// State derivative, forces and moments of a vehicle at a state and input.
    Derivatives {
        #[arg(long)]
        vehicle: String,
        /// State as JSON or a JSON file: fields pn pe pd u v w e0 e1 e2 e3 p q r (missing = 0, e0 = 1).
        #[arg(long)]
        state: String,
        /// Input as JSON: an array of 4, or fields by the vehicle's input names.
        #[arg(long)]
        input: Option<String>,
        /// Body force [N] as a JSON array: with --moments, the rigid-body part alone.
        #[arg(long)]
        forces: Option<String>,
        /// Body moment [N m] as a JSON array.
        #[arg(long)]
        moments: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

fn read_json(arg: &str, what: &str) -> Result<Value> {
    let text = if std::path::Path::new(arg).exists() {
        std::fs::read_to_string(arg).with_context(|| format!("cannot read {what} file {arg}"))?
    } else {
        arg.to_string()
    };
    serde_json::from_str(&text)
        .with_context(|| format!("{what}: not valid JSON (give a JSON value or a file)"))
}

fn vec3(v: &Value, what: &str) -> Result<DVec3> {
    let a: Vec<f64> = serde_json::from_value(v.clone())
        .with_context(|| format!("{what}: give an array of 3 numbers"))?;
    if a.len() != 3 {
        bail!("{what}: give an array of 3 numbers, got {}", a.len());
    }
    Ok(DVec3::new(a[0], a[1], a[2]))
}

fn parse_state(v: &Value) -> Result<State> {
    let obj = v
        .as_object()
        .context("--state: give an object with fields pn pe pd u v w e0 e1 e2 e3 p q r")?;
    const FIELDS: [&str; 13] = [
        "pn", "pe", "pd", "u", "v", "w", "e0", "e1", "e2", "e3", "p", "q", "r",
    ];
    for k in obj.keys() {
        if !FIELDS.contains(&k.as_str()) {
            bail!(
                "--state.{k}: unknown field; the fields are {}",
                FIELDS.join(" ")
            );
        }
    }
    let f = |k: &str, d: f64| -> Result<f64> {
        match obj.get(k) {
            None => Ok(d),
            Some(x) => x
                .as_f64()
                .with_context(|| format!("--state.{k}: not a number")),
        }
    };
    let q = [f("e0", 1.0)?, f("e1", 0.0)?, f("e2", 0.0)?, f("e3", 0.0)?];
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !flightloop_plant::vehicle::positive(n - 1e-9) {
        bail!("--state: the quaternion e0..e3 is zero");
    }
    Ok(State {
        p: DVec3::new(f("pn", 0.0)?, f("pe", 0.0)?, f("pd", 0.0)?),
        v: DVec3::new(f("u", 0.0)?, f("v", 0.0)?, f("w", 0.0)?),
        q: quat_normalize(q),
        w: DVec3::new(f("p", 0.0)?, f("q", 0.0)?, f("r", 0.0)?),
        act: [0.0; 4],
    })
}

fn parse_input(v: &Value, names: [&str; 4]) -> Result<[f64; 4]> {
    if let Some(a) = v.as_array() {
        if a.len() != 4 {
            bail!(
                "--input: give 4 values ({}), got {}",
                names.join(", "),
                a.len()
            );
        }
        let mut u = [0.0; 4];
        for (i, x) in a.iter().enumerate() {
            u[i] = x
                .as_f64()
                .with_context(|| format!("--input[{i}]: not a number"))?;
        }
        return Ok(u);
    }
    let obj = v.as_object().with_context(|| {
        format!(
            "--input: give an array or an object with {}",
            names.join(", ")
        )
    })?;
    let mut u = [0.0; 4];
    for (k, x) in obj {
        let i = names.iter().position(|n| n == k).with_context(|| {
            format!(
                "--input.{k}: this vehicle's inputs are {}",
                names.join(", ")
            )
        })?;
        u[i] = x
            .as_f64()
            .with_context(|| format!("--input.{k}: not a number"))?;
    }
    Ok(u)
}

fn state_json(x: &State) -> Value {
    json!({"pn": x.p.x, "pe": x.p.y, "pd": x.p.z, "u": x.v.x, "v": x.v.y, "w": x.v.z,
           "e0": x.q[0], "e1": x.q[1], "e2": x.q[2], "e3": x.q[3], "p": x.w.x, "q": x.w.y, "r": x.w.z})
}

fn v3(v: DVec3) -> Value {
    json!([v.x, v.y, v.z])
}

/// Runs `flightloop plant ...`.
pub fn plant(cmd: PlantCmd) -> Result<()> {
    let PlantCmd::Derivatives {
        vehicle,
        state,
        input,
        forces,
        moments,
        json,
    } = cmd;
    let v = Vehicle::load(&vehicle)?;
    let mut x = parse_state(&read_json(&state, "--state")?)?;
    let out = match (forces, moments) {
        (Some(f), Some(m)) => {
            let d = rigid_derivative(
                &x,
                v.mass(),
                vec3(&read_json(&f, "--forces")?, "--forces")?,
                vec3(&read_json(&m, "--moments")?, "--moments")?,
            );
            json!({"derivative": state_json(&d)})
        }
        (None, None) => {
            let u = parse_input(
                &read_json(
                    input
                        .as_deref()
                        .context("--input is required without --forces/--moments")?,
                    "--input",
                )?,
                v.input_names(),
            )?;
            // The actuators clip what is outside their range: say so instead of answering for
            // another input than the one asked.
            for ((name, (lo, hi)), ui) in v.input_names().iter().zip(v.input_range()).zip(u) {
                if !(lo..=hi).contains(&ui) {
                    bail!("--input.{name}: {ui} is outside its range {lo}..{hi} (the actuators would clip it to {})", ui.clamp(lo, hi));
                }
            }
            v.settle_actuators(&mut x, &u);
            let (d, b) = v.derivative(&x, &u, &Wind::default());
            json!({
                "derivative": state_json(&d),
                "force": {"total": v3(b.force()), "aero": v3(b.f_aero), "propulsion": v3(b.f_prop), "gravity": v3(b.f_grav)},
                "moment": {"total": v3(b.moment()), "aero": v3(b.m_aero), "propulsion": v3(b.m_prop)},
                "air": {"va": b.air.va, "alpha": b.air.alpha, "beta": b.air.beta, "qbar": b.air.qbar},
            })
        }
        _ => bail!("--forces and --moments go together (the rigid-body part alone)"),
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print_derivatives(&out);
    }
    Ok(())
}

/// The summary of `plant derivatives` without `--json`.
fn print_derivatives(out: &Value) {
    let d = &out["derivative"];
    println!("state derivative:");
    for k in [
        "pn", "pe", "pd", "u", "v", "w", "e0", "e1", "e2", "e3", "p", "q", "r",
    ] {
        println!("  {k}' = {:.6}", d[k].as_f64().unwrap_or(f64::NAN));
    }
    if let Some(f) = out.get("force") {
        println!(
            "force [N]: total {} aero {} propulsion {} gravity {}",
            f["total"], f["aero"], f["propulsion"], f["gravity"]
        );
        let m = &out["moment"];
        println!(
            "moment [N m]: total {} aero {} propulsion {}",
            m["total"], m["aero"], m["propulsion"]
        );
        let a = &out["air"];
        println!(
            "Va {:.3} m/s, alpha {:.4} rad, beta {:.4} rad, qbar {:.2} Pa",
            a["va"].as_f64().unwrap_or(0.0),
            a["alpha"].as_f64().unwrap_or(0.0),
            a["beta"].as_f64().unwrap_or(0.0),
            a["qbar"].as_f64().unwrap_or(0.0)
        );
    }
}

fn do_trim(a: &TrimArgs) -> Result<(Vehicle, Trim)> {
    let v = Vehicle::load(&a.vehicle)?;
    let t = trim(
        &v,
        &TrimRequest {
            va: a.va,
            gamma: a.gamma_deg.to_radians(),
            radius: a.radius_m,
            course: 0.0,
        },
    )?;
    Ok((v, t))
}

fn trim_json(v: &Vehicle, t: &Trim) -> Value {
    let names = v.input_names();
    let inputs: serde_json::Map<String, Value> = names
        .iter()
        .zip(t.input)
        .map(|(n, u)| (n.to_string(), json!(u)))
        .collect();
    json!({"state": state_json(&t.state), "input": inputs, "va": t.va, "alpha": t.alpha, "beta": t.beta,
           "phi": t.phi, "theta": t.theta, "gamma": t.gamma, "psi_dot": t.psi_dot,
           "rotor_speeds": if matches!(v, Vehicle::Quadrotor(_)) { json!(t.state.act) } else { Value::Null },
           "residual": t.residual, "iterations": t.iterations})
}

/// `flightloop trim`.
pub fn trim_cmd(a: TrimArgs) -> Result<()> {
    let (v, t) = do_trim(&a)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&trim_json(&v, &t))?);
    } else {
        println!(
            "trim at Va {} m/s, gamma {} deg{}:",
            a.va,
            a.gamma_deg,
            a.radius_m.map(|r| format!(", R {r} m")).unwrap_or_default()
        );
        println!(
            "  alpha {:.5} rad ({:.3} deg), beta {:.5}, theta {:.5} rad, phi {:.5} rad",
            t.alpha,
            t.alpha.to_degrees(),
            t.beta,
            t.theta,
            t.phi
        );
        for (n, u) in v.input_names().iter().zip(t.input) {
            println!("  {n} = {u:.5}");
        }
        println!(
            "  residual |accelerations| = {:.2e} after {} Newton steps",
            t.residual, t.iterations
        );
    }
    Ok(())
}

fn print_linear(name: &str, l: &Linear) {
    println!(
        "{name}: states ({}), inputs ({})",
        l.states.join(", "),
        l.inputs.join(", ")
    );
    for (i, r) in l.a.iter().enumerate() {
        let a: Vec<String> = r.iter().map(|x| format!("{x:10.4}")).collect();
        let b: Vec<String> = l.b[i].iter().map(|x| format!("{x:10.4}")).collect();
        println!("  {:>6} | {} | {}", l.states[i], a.join(" "), b.join(" "));
    }
}

fn print_modes(ms: &[linear::Mode]) {
    for m in ms {
        let t = m
            .time_to_half_or_double_s
            .map(|t| format!("{} {t:.2} s", if m.stable { "half" } else { "double" }))
            .unwrap_or("neutral".into());
        println!(
            "  {:<13} {:>9.4} {:+9.4}j  wn {:7.3} rad/s  zeta {:6.3}  {t}",
            m.name, m.eigenvalue.0, m.eigenvalue.1, m.wn, m.zeta
        );
    }
}

/// Lowest airspeed `linearize` accepts [m/s].
const MIN_LINEARIZE_VA: f64 = 1.0;

/// `flightloop linearize`.
pub fn linearize_cmd(a: TrimArgs) -> Result<()> {
    let (v, t) = do_trim(&a)?;
    // The decoupled models are written in alpha and beta, which divide by the airspeed: at
    // hover they do not exist, and just above it their entries grow as 1 / Va.
    if t.va < MIN_LINEARIZE_VA {
        bail!(
            "--va {}: the longitudinal and lateral models (1.42-1.46) use alpha = atan(w / u) and beta = asin(v / Va), undefined at hover and ill-conditioned below {MIN_LINEARIZE_VA} m/s; linearise at --va {MIN_LINEARIZE_VA} or more",
            a.va
        );
    }
    let lin = linearize(&v, &t);
    for (what, m) in [
        ("longitudinal", &lin.longitudinal),
        ("lateral", &lin.lateral),
    ] {
        if m.a.iter().chain(&m.b).flatten().any(|x| !x.is_finite()) {
            bail!("the {what} model has non-finite entries at this trim (Va {} m/s); the trim is outside the model's range", t.va);
        }
    }
    let tf_lon = transfer_functions(&lin.longitudinal).map_err(anyhow::Error::msg)?;
    let tf_lat = transfer_functions(&lin.lateral).map_err(anyhow::Error::msg)?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({"trim": trim_json(&v, &t), "full": lin.full,
            "stability_derivatives": matches!(v, flightloop_plant::Vehicle::FixedWing(_)).then(|| linear::stability_derivatives(&v, &t)),
            "longitudinal": lin.longitudinal, "lateral": lin.lateral, "lon_modes": lin.lon_modes, "lat_modes": lin.lat_modes,
            "lon_transfer_functions": tf_lon, "lat_transfer_functions": tf_lat}))?
        );
    } else {
        print_linear("longitudinal (1.42-1.43)", &lin.longitudinal);
        println!("modes:");
        print_modes(&lin.lon_modes);
        print_linear("lateral (1.44-1.46)", &lin.lateral);
        println!("modes:");
        print_modes(&lin.lat_modes);
        println!("(--json for the full A, B, B_w and the transfer functions)");
    }
    Ok(())
}

/// `flightloop modes --a FILE`.
pub fn modes_cmd(a: &str, json_out: bool) -> Result<()> {
    let v = read_json(a, "--a")?;
    let rows: Vec<Vec<f64>> =
        serde_json::from_value(v).context("--a: give A as nested arrays of numbers")?;
    let m = linear::matrix(&rows, "--a").map_err(anyhow::Error::msg)?;
    if m.nrows() != m.ncols() {
        bail!("--a: A must be square, it is {}x{}", m.nrows(), m.ncols());
    }
    let ms = modes(&m, ModeSet::Any).map_err(anyhow::Error::msg)?;
    if json_out {
        println!("{}", serde_json::to_string_pretty(&ms)?);
    } else {
        print_modes(&ms);
    }
    Ok(())
}
