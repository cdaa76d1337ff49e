//! The design toolkit on JSON (`flightloop design <command> --input FILE|-`): one command's
//! input as a JSON object in, its result as a JSON object out. Pure: no files, no printing.
//!
//! Matrices are nested arrays (row by row), transfer functions `{"num": [...], "den": [...]}`
//! (highest power first), poles `[[re, im], ...]` or plain numbers. Results use the chapter's
//! symbols (K, P or X, L, N, poles, gamma, ...). A key a command does not read is refused, and
//! so is a missing or malformed one, each naming `input.<key>`.

use nalgebra::{Complex, DMatrix};
use serde_json::{json, Value};

use super::analysis::{bode, logspace, margins, step, Tf};
use super::c2d::{c2d, Method, Ss};
use super::classical::{c2d_tf, lag, lead, pid_tf};
use super::hinf::hinfnorm;
use super::hinfsyn::{hinfsyn, mixsyn_plant, Plant};
use super::lqr::{bryson, channel_margins, dlqe, dlqr, lqe, lqg, lqr, lqr_servo, reference_gain};
use super::place::{acker, acker_estimator, closed_loop_poles, ctrb, matrix_rank, obsv, place};
use super::riccati::{care, dare};
use super::DesignError;

/// The design commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    Care,
    Dare,
    Lqr,
    Dlqr,
    Lqe,
    Dlqe,
    Lqg,
    Place,
    Acker,
    Ctrb,
    Obsv,
    Margins,
    Bode,
    Step,
    Hinfnorm,
    Hinfsyn,
    Mixsyn,
    C2d,
    Leadlag,
    Pid,
}

impl Command {
    /// Every command, in the order of [`EXAMPLES`].
    pub const ALL: [Command; 20] = [
        Command::Care,
        Command::Dare,
        Command::Lqr,
        Command::Dlqr,
        Command::Lqe,
        Command::Dlqe,
        Command::Lqg,
        Command::Place,
        Command::Acker,
        Command::Ctrb,
        Command::Obsv,
        Command::Margins,
        Command::Bode,
        Command::Step,
        Command::Hinfnorm,
        Command::Hinfsyn,
        Command::Mixsyn,
        Command::C2d,
        Command::Leadlag,
        Command::Pid,
    ];

    /// Its name on the command line (`lqr`, `c2d`, ...).
    pub fn name(self) -> &'static str {
        Self::NAMES[Self::ALL.iter().position(|c| *c == self).expect("in ALL")]
    }

    /// The names, in the order of [`Command::ALL`].
    pub const NAMES: [&'static str; 20] = [
        "care", "dare", "lqr", "dlqr", "lqe", "dlqe", "lqg", "place", "acker", "ctrb", "obsv",
        "margins", "bode", "step", "hinfnorm", "hinfsyn", "mixsyn", "c2d", "leadlag", "pid",
    ];

    /// The command named `name`.
    pub fn named(name: &str) -> Option<Self> {
        Self::NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| Self::ALL[i])
    }
}

/// Why a design input gave no result: the input itself (a key missing, malformed or not
/// read by the command), or the design (an unstabilisable system, a wrong shape, ...).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("{0}")]
    Input(String),
    #[error(transparent)]
    Design(#[from] DesignError),
}

macro_rules! bail {
    ($($t:tt)*) => { return Err(InputError::Input(format!($($t)*))) };
}

/// `what`, or `what: cause` (the option names the key, the cause says what was wrong).
trait Context<T> {
    fn context(self, what: &str) -> Result<T, InputError>;
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T, InputError>;
}

impl<T> Context<T> for Option<T> {
    fn context(self, what: &str) -> Result<T, InputError> {
        self.ok_or_else(|| InputError::Input(what.to_string()))
    }
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T, InputError> {
        self.ok_or_else(|| InputError::Input(what()))
    }
}

impl<T> Context<T> for Result<T, serde_json::Error> {
    fn context(self, what: &str) -> Result<T, InputError> {
        self.map_err(|e| InputError::Input(format!("{what}: {e}")))
    }
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T, InputError> {
        self.map_err(|e| InputError::Input(format!("{}: {e}", what())))
    }
}

/// Help text with an example input per command.
pub const EXAMPLES: &str = r#"Examples (echo the JSON into `flightloop design CMD --input -`):
  care     {"A": [[0,1],[0,0]], "B": [[0],[1]], "Q": [[1,0],[0,1]], "R": [[1]]}             -> X, residual
  dare     same keys as care, discrete A                                                  -> X
  lqr      {"A": ..., "B": ..., "Q": ..., "R": ...}  or Bryson: "x_max": [...], "u_max": [...], "rho": 1
           optional "C" for the reference gain N (1.80), "servo_C" for LQR-servo (1.81)   -> K, P, poles, N,
                                                   channel_margins (per input: min |1 + L_i|, PM)
  dlqr     as lqr, discrete                                                               -> K, P, poles
  lqe      {"A", "G", "C", "QN", "RN"}                                                     -> L, P, poles
  dlqe     as lqe, discrete (predictor form)                                              -> L, P, poles
  lqg      {"A", "B", "C", "Q", "R", "G", "QN", "RN"}                                      -> Ac, Bc, Cc, K, L, poles,
                     input_peak_sensitivity (warned above 20), estimator_speed_ratio (warned below 2)
  place    {"A", "B", "poles": [[-1,0],[-2,0]]}                                            -> K, poles
  acker    {"A", "B", "poles"} (or "C" instead of "B" for the estimator gain L, (1.85))    -> K or L
  ctrb     {"A", "B"}     obsv {"A", "C"}                                                  -> matrix, rank
  margins  {"num": [10], "den": [1,6,5,0]}                  -> every gain / phase crossover, the worst as gm, pm_deg (w_pc, w_gc),
                                                             ||S||inf, delay margin, closed-loop poles, stability, Nyquist count
  bode     {"num", "den", "w": [..] (optional)}                                           -> w, mag, phase_deg
  step     {"num", "den", "t_final": 10 (default: 10 slowest time constants)}
                                                          -> rise, settling, overshoot, dt (fitted to the fastest pole); unstable refused
  hinfnorm {"A", "B", "C", "D"}                                                            -> gamma, w_peak
  hinfsyn  {"A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22"} or {"A","B","C","D","nmeas","ncon"}
                                                                                          -> gamma, K (Ak, Bk, Ck, Dk)
  mixsyn   {"G": {"num", "den"}, "Ws": {...}, "Wu": {...}}  (Figure 1.14)                  -> gamma, K
  c2d      {"A", "B", "C", "D", "T": 0.01, "method": "zoh"|"tustin"|"gbt", "prewarp": w, "alpha": a}
           or {"num", "den", "T", "method"}
  leadlag  {"num", "den", "wc": 20, "pm_deg": 45}  (lead)  or  {"wc": 20, "kc_low": 5}  (lag)
  pid      {"kp": 2, "ki": 1, "kd": 0.1, "tf": 0.01, "T": 0.001 (optional: Tustin c2d)}"#;

fn mat(v: &Value, key: &str) -> Result<DMatrix<f64>, InputError> {
    let x = v
        .get(key)
        .with_context(|| format!("input.{key}: missing (a matrix as nested arrays)"))?;
    let rows: Vec<Vec<f64>> = match serde_json::from_value(x.clone()) {
        Ok(r) => r,
        Err(_) => match x.as_f64() {
            Some(s) => vec![vec![s]],
            None => bail!("input.{key}: not a matrix of numbers (give nested arrays, row by row)"),
        },
    };
    let n = rows.len();
    let m = rows.first().map(|r| r.len()).unwrap_or(0);
    if n > MAX_DIM || m > MAX_DIM {
        bail!("input.{key}: {n} x {m} is above the {MAX_DIM} x {MAX_DIM} the dense solvers take (O(n^3): seconds at n = 500); reduce the model first");
    }
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != m) {
        bail!(
            "input.{key}: row {i} has {} entries, row 0 has {m}",
            r.len()
        );
    }
    Ok(DMatrix::from_fn(n, m, |i, j| rows[i][j]))
}

fn opt_mat(v: &Value, key: &str) -> Result<Option<DMatrix<f64>>, InputError> {
    if v.get(key).is_some() {
        Ok(Some(mat(v, key)?))
    } else {
        Ok(None)
    }
}

fn num(v: &Value, key: &str) -> Result<f64, InputError> {
    v.get(key)
        .and_then(Value::as_f64)
        .with_context(|| format!("input.{key}: missing or not a number"))
}

fn vecf(v: &Value, key: &str) -> Result<Vec<f64>, InputError> {
    serde_json::from_value(
        v.get(key)
            .cloned()
            .with_context(|| format!("input.{key}: missing"))?,
    )
    .with_context(|| format!("input.{key}: give an array of numbers"))
}

fn tf_of(v: &Value, what: &str) -> Result<Tf, InputError> {
    let n: Vec<f64> = serde_json::from_value(
        v.get("num")
            .cloned()
            .with_context(|| format!("{what}.num: missing"))?,
    )
    .with_context(|| format!("{what}.num: an array of numbers"))?;
    let d: Vec<f64> = serde_json::from_value(
        v.get("den")
            .cloned()
            .with_context(|| format!("{what}.den: missing"))?,
    )
    .with_context(|| format!("{what}.den: an array of numbers"))?;
    Ok(Tf::new(n, d)?)
}

fn poles_of(v: &Value) -> Result<Vec<Complex<f64>>, InputError> {
    let arr = v
        .get("poles")
        .and_then(Value::as_array)
        .context("input.poles: missing (an array of [re, im] or numbers)")?;
    arr.iter()
        .enumerate()
        .map(|(i, p)| {
            if let Some(x) = p.as_f64() {
                Ok(Complex::new(x, 0.0))
            } else {
                let z: [f64; 2] = serde_json::from_value(p.clone())
                    .with_context(|| format!("input.poles[{i}]: a number or [re, im]"))?;
                Ok(Complex::new(z[0], z[1]))
            }
        })
        .collect()
}

fn jm(m: &DMatrix<f64>) -> Value {
    json!((0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect::<Vec<_>>())
        .collect::<Vec<_>>())
}

fn jp(p: &[Complex<f64>]) -> Value {
    json!(p.iter().map(|z| [z.re, z.im]).collect::<Vec<_>>())
}

fn jf(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

fn ss_json(s: &Ss) -> Value {
    json!({"A": jm(&s.a), "B": jm(&s.b), "C": jm(&s.c), "D": jm(&s.d), "dt": s.dt})
}

fn weights(
    v: &Value,
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), InputError> {
    if v.get("x_max").is_some() {
        let xm = vecf(v, "x_max")?;
        let um = vecf(v, "u_max")?;
        if xm.len() != a.nrows() || um.len() != b.ncols() {
            bail!(
                "input.x_max / u_max: give {} and {} maxima",
                a.nrows(),
                b.ncols()
            );
        }
        let alpha = v.get("alpha").map(|_| vecf(v, "alpha")).transpose()?;
        let beta = v.get("beta").map(|_| vecf(v, "beta")).transpose()?;
        let rho = v.get("rho").and_then(Value::as_f64).unwrap_or(1.0);
        Ok(bryson(&xm, &um, alpha.as_deref(), beta.as_deref(), rho)?)
    } else {
        Ok((mat(v, "Q")?, mat(v, "R")?))
    }
}

fn plant_of(v: &Value) -> Result<Plant, InputError> {
    if v.get("B1").is_some() {
        Ok(Plant::new(
            mat(v, "A")?,
            mat(v, "B1")?,
            mat(v, "B2")?,
            mat(v, "C1")?,
            mat(v, "C2")?,
            mat(v, "D11")?,
            mat(v, "D12")?,
            mat(v, "D21")?,
            mat(v, "D22")?,
        )?)
    } else {
        let sys = Ss::new(mat(v, "A")?, mat(v, "B")?, mat(v, "C")?, mat(v, "D")?, None)?;
        Ok(Plant::from_partitioned(
            &sys,
            num(v, "nmeas")? as usize,
            num(v, "ncon")? as usize,
        )?)
    }
}

fn hinfsyn_json(h: &super::hinfsyn::Hinfsyn) -> Value {
    json!({"gamma": h.gamma, "gamma_opt": h.gamma_opt, "closed_loop_norm": h.closed_loop_norm,
           "closed_loop_poles": jp(&h.closed_loop_poles), "K": ss_json(&h.k), "bisection_steps": h.bisection_steps})
}

/// The input keys each command reads; anything else is refused (a misspelt "c" must not
/// silently drop the reference gain).
fn known_keys(cmd: Command) -> &'static [&'static str] {
    use Command::*;
    match cmd {
        Care | Dare => &["A", "B", "Q", "R"],
        Lqr | Dlqr => &[
            "A", "B", "Q", "R", "x_max", "u_max", "alpha", "beta", "rho", "C", "servo_C", "Q_aug",
        ],
        Lqe | Dlqe => &["A", "G", "C", "QN", "RN"],
        Lqg => &["A", "B", "C", "Q", "R", "G", "QN", "RN"],
        Place => &["A", "B", "poles"],
        Acker => &["A", "B", "C", "poles"],
        Ctrb => &["A", "B"],
        Obsv => &["A", "C"],
        Margins => &["num", "den"],
        Bode => &["num", "den", "w"],
        Step => &["num", "den", "t_final"],
        Hinfnorm => &["A", "B", "C", "D"],
        Hinfsyn => &[
            "A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22", "B", "C", "D", "nmeas",
            "ncon", "margin",
        ],
        Mixsyn => &["G", "Ws", "Wu"],
        C2d => &[
            "A", "B", "C", "D", "T", "method", "prewarp", "alpha", "num", "den",
        ],
        Leadlag => &["num", "den", "wc", "pm_deg", "kc_low"],
        Pid => &["kp", "ki", "kd", "tf", "T"],
    }
}

/// Largest matrix dimension (and polynomial length) a design input may have. The solvers
/// are dense O(n^3) (CARE n = 100 in about 50 ms here, so n = 500 in several seconds, n = 2000
/// in minutes): beyond this a structured or sparse solver is the right tool.
pub const MAX_DIM: usize = 500;

fn check_keys(cmd: Command, v: &Value) -> Result<(), InputError> {
    let Some(obj) = v.as_object() else {
        bail!("input: a JSON object of named matrices and numbers (see flightloop design --help)");
    };
    let known = known_keys(cmd);
    for k in obj.keys() {
        if !known.contains(&k.as_str()) {
            bail!(
                "input.{k}: design {} takes no such key; it takes: {}",
                cmd.name(),
                known.join(", ")
            );
        }
    }
    if let Command::Mixsyn = cmd {
        for w in ["G", "Ws", "Wu"] {
            if let Some(o) = v.get(w).and_then(Value::as_object) {
                if let Some(k) = o.keys().find(|k| *k != "num" && *k != "den") {
                    bail!("input.{w}.{k}: a transfer function takes only num and den");
                }
            }
        }
    }
    Ok(())
}

/// Computes one command's result as JSON.
pub fn eval(cmd: Command, v: &Value) -> Result<Value, InputError> {
    use Command::*;
    check_keys(cmd, v)?;
    match cmd {
        Care | Dare => riccati(cmd, v),
        Lqr | Dlqr => regulator(cmd, v),
        Lqe | Dlqe => estimator(cmd, v),
        Lqg => lqg_json(v),
        Place => place_json(v),
        Acker => acker_json(v),
        Ctrb => ctrb_json(v),
        Obsv => obsv_json(v),
        Margins => margins_json(v),
        Bode => bode_json(v),
        Step => step_json(v),
        Hinfnorm => hinfnorm_json(v),
        Hinfsyn => Ok(hinfsyn_json(&hinfsyn(
            &plant_of(v)?,
            1e-7,
            v.get("margin").and_then(Value::as_f64).unwrap_or(0.01),
        )?)),
        Mixsyn => mixsyn_json(v),
        C2d => c2d_json(v),
        Leadlag => leadlag_json(v),
        Pid => pid_json(v),
    }
}

/// CARE or DARE: the stabilising solution X (1.72; its discrete form).
fn riccati(cmd: Command, v: &Value) -> Result<Value, InputError> {
    Ok({
        let (a, b, q, r) = (mat(v, "A")?, mat(v, "B")?, mat(v, "Q")?, mat(v, "R")?);
        let s = if matches!(cmd, Command::Care) {
            care(&a, &b, &q, &r)?
        } else {
            dare(&a, &b, &q, &r)?
        };
        json!({"X": jm(&s.x), "poles": jp(&s.poles), "residual": s.residual, "cond": jf(s.cond), "iterations": [s.iterations.0, s.iterations.1]})
    })
}

/// LQR or DLQR (1.72 - 1.74), Bryson's weights (1.75), the reference gain N (1.80) and
/// LQR-servo (1.81).
fn regulator(cmd: Command, v: &Value) -> Result<Value, InputError> {
    Ok({
        let (a, b) = (mat(v, "A")?, mat(v, "B")?);
        let (q, r) = weights(v, &a, &b)?;
        if let Some(cy) = opt_mat(v, "servo_C")? {
            let qa = opt_mat(v, "Q_aug")?.unwrap_or_else(|| {
                let n = a.nrows() + cy.nrows();
                let mut m = DMatrix::identity(n, n);
                m.view_mut((0, 0), (a.nrows(), a.nrows())).copy_from(&q);
                m
            });
            let (k, ki, d) = lqr_servo(&a, &b, &cy, &qa, &r)?;
            return Ok(
                json!({"K": jm(&k), "K_I": jm(&ki), "P": jm(&d.p), "poles": jp(&d.poles), "Q": jm(&qa), "R": jm(&r)}),
            );
        }
        let d = if matches!(cmd, Command::Lqr) {
            lqr(&a, &b, &q, &r)?
        } else {
            dlqr(&a, &b, &q, &r)?
        };
        let mut o = json!({"K": jm(&d.k), "P": jm(&d.p), "poles": jp(&d.poles), "residual": d.residual, "Q": jm(&q), "R": jm(&r)});
        if matches!(cmd, Command::Lqr) {
            // The guaranteed margins per input channel (the loop broken at that input,
            // the others closed): |1 + L_i| >= 1 and PM >= 60 deg when R is diagonal.
            let diagonal =
                (0..r.nrows()).all(|i| (0..r.ncols()).all(|j| i == j || r[(i, j)] == 0.0));
            o["channel_margins"] = json!(channel_margins(&a, &b, &d.k)?
                .iter()
                .enumerate()
                .map(|(i, (rd, pm))| json!({"input": i, "min_return_difference": rd, "pm_deg": jf(*pm),
                                           "guaranteed": diagonal, "holds": *rd >= 1.0 - 1e-6}))
                .collect::<Vec<_>>());
        }
        if let (Some(c), Command::Lqr) = (opt_mat(v, "C")?, cmd) {
            o["N"] = jm(&reference_gain(&a, &b, &c, &d.k)?);
        }
        o
    })
}

/// LQE or DLQE: the Kalman gain L (1.86 - 1.87).
fn estimator(cmd: Command, v: &Value) -> Result<Value, InputError> {
    Ok({
        let (a, g, c, qn, rn) = (
            mat(v, "A")?,
            mat(v, "G")?,
            mat(v, "C")?,
            mat(v, "QN")?,
            mat(v, "RN")?,
        );
        let e = if matches!(cmd, Command::Lqe) {
            lqe(&a, &g, &c, &qn, &rn)?
        } else {
            dlqe(&a, &g, &c, &qn, &rn)?
        };
        json!({"L": jm(&e.l), "P": jm(&e.p), "poles": jp(&e.poles), "residual": e.residual})
    })
}

/// LQG: regulator and estimator together (1.88), with its robustness checks.
fn lqg_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let k = lqg(
            &mat(v, "A")?,
            &mat(v, "B")?,
            &mat(v, "C")?,
            &mat(v, "Q")?,
            &mat(v, "R")?,
            &mat(v, "G")?,
            &mat(v, "QN")?,
            &mat(v, "RN")?,
        )?;
        json!({"Ac": jm(&k.ac), "Bc": jm(&k.bc), "Cc": jm(&k.cc), "K": jm(&k.k), "L": jm(&k.l),
               "closed_loop_poles": jp(&k.closed_loop_poles), "regulator_poles": jp(&k.regulator_poles), "estimator_poles": jp(&k.estimator_poles),
               "input_peak_sensitivity": jf(k.checks.input_peak_sensitivity), "w_peak": k.checks.w_peak,
               "estimator_speed_ratio": k.checks.estimator_speed_ratio,
               "warning": if k.checks.warnings.is_empty() { Value::Null } else { json!(k.checks.warnings.join("; ")) }})
    })
}

/// Pole placement (1.82).
fn place_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let (a, b, p) = (mat(v, "A")?, mat(v, "B")?, poles_of(v)?);
        let k = place(&a, &b, &p)?;
        json!({"K": jm(&k), "poles": jp(&closed_loop_poles(&a, &b, &k)?)})
    })
}

/// Ackermann's formula: K (1.83), or the estimator gain L from C (1.85).
fn acker_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let (a, p) = (mat(v, "A")?, poles_of(v)?);
        match opt_mat(v, "C")? {
            Some(c) if v.get("B").is_none() => {
                let l = acker_estimator(&a, &c, &p)?;
                json!({"L": jm(&l), "poles": jp(&super::linalg::eig(&(&a - &l * &c))?)})
            }
            _ => {
                let b = mat(v, "B")?;
                let k = acker(&a, &b, &p)?;
                json!({"K": jm(&k), "poles": jp(&closed_loop_poles(&a, &b, &k)?)})
            }
        }
    })
}

/// The controllability matrix and its rank.
fn ctrb_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let m = ctrb(&mat(v, "A")?, &mat(v, "B")?)?;
        {
            let r = matrix_rank(&m)?;
            json!({"Mc": jm(&m), "rank": r, "n": m.nrows(), "controllable": r == m.nrows()})
        }
    })
}

/// The observability matrix and its rank.
fn obsv_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let m = obsv(&mat(v, "A")?, &mat(v, "C")?)?;
        {
            let r = matrix_rank(&m)?;
            json!({"Mo": jm(&m), "rank": r, "n": m.ncols(), "observable": r == m.ncols()})
        }
    })
}

/// Gain, phase, delay and stability margins of a loop transfer function (1.3.4).
fn margins_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let m = margins(&tf_of(v, "input")?)?;
        let mut warnings = vec![];
        if let Some(w) = m.warning() {
            warnings.push(w);
        }
        if m.peak_sensitivity > 20.0 {
            warnings.push("peak sensitivity above 20: a fragile design (chapter 1.3.4.3)".into());
        }
        json!({"gm": jf(m.gm), "gm_db": jf(20.0 * m.gm.log10()), "pm_deg": jf(m.pm_deg), "w_pc": jf(m.w_pc), "w_gc": jf(m.w_gc),
               "phase_crossovers": m.phase_crossovers.iter().map(|(w, g)| json!({"w": w, "gm": jf(*g), "gm_db": jf(20.0 * g.log10())})).collect::<Vec<_>>(),
               "gain_crossovers": m.gain_crossovers.iter().map(|(w, p)| json!({"w": w, "pm_deg": p})).collect::<Vec<_>>(),
               "stability_margin": m.stability_margin, "peak_sensitivity": m.peak_sensitivity, "delay_margin_s": jf(m.delay_margin_s),
               "closed_loop_stable": m.stable, "closed_loop_poles": jp(&m.closed_loop_poles),
               "open_loop_rhp_poles": m.open_loop_rhp_poles, "nyquist_encirclements": m.nyquist_encirclements,
               "warning": if warnings.is_empty() { Value::Null } else { json!(warnings.join("; ")) }})
    })
}

/// Magnitude and phase over frequency.
fn bode_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let g = tf_of(v, "input")?;
        let w = if v.get("w").is_some() {
            vecf(v, "w")?
        } else {
            logspace(-2.0, 3.0, 200)
        };
        let (mag, ph) = bode(&g, &w);
        json!({"w": w, "mag": mag, "mag_db": mag.iter().map(|m| 20.0 * m.log10()).collect::<Vec<_>>(), "phase_deg": ph})
    })
}

/// Step response figures.
fn step_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let t_final = match v.get("t_final") {
            None | Some(Value::Null) => None,
            Some(_) => Some(num(v, "t_final")?),
        };
        let s = step(&tf_of(v, "input")?, t_final)?;
        json!({"rise_time": jf(s.rise_time), "settling_time": jf(s.settling_time), "settled": s.settled, "overshoot_pct": s.overshoot_pct,
               "final_value": s.final_value, "steady_state_error": s.steady_state_error, "dt": s.dt, "t_final": s.t.last().copied().unwrap_or(0.0),
               "warning": if s.settled { Value::Null } else { json!("the response is still outside the 2 % band at t_final: give a longer t_final") }})
    })
}

/// The H-infinity norm (1.92).
fn hinfnorm_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let sys = Ss::new(mat(v, "A")?, mat(v, "B")?, mat(v, "C")?, mat(v, "D")?, None)?;
        let h = hinfnorm(&sys, 1e-10)?;
        json!({"gamma": h.gamma, "w_peak": jf(h.w_peak), "iterations": h.iterations})
    })
}

/// Mixed-sensitivity synthesis (Figure 1.14).
fn mixsyn_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let g = tf_of(v.get("G").context("input.G: missing")?, "G")?;
        let ws = tf_of(v.get("Ws").context("input.Ws: missing")?, "Ws")?;
        let wu = match v.get("Wu") {
            Some(w) => tf_of(w, "Wu")?,
            None => Tf::new(vec![1.0], vec![1.0])?,
        };
        hinfsyn_json(&hinfsyn(&mixsyn_plant(&g, &ws, &wu)?, 1e-7, 0.01)?)
    })
}

/// Discretisation: ZOH, Tustin (prewarped) or the generalised bilinear transform.
fn c2d_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let t = num(v, "T")?;
        let method = match v.get("method").and_then(Value::as_str).unwrap_or("zoh") {
            "zoh" => Method::Zoh,
            "tustin" => Method::Tustin(v.get("prewarp").and_then(Value::as_f64)),
            "gbt" => Method::Gbt(num(v, "alpha")?),
            other => bail!(
                "input.method: {other:?}: use \"zoh\", \"tustin\" or \"gbt\" (with \"alpha\")"
            ),
        };
        if v.get("num").is_some() {
            let d = c2d_tf(&tf_of(v, "input")?, t, method)?;
            json!({"num": d.num, "den": d.den, "T": t})
        } else {
            ss_json(&c2d(
                &Ss::new(mat(v, "A")?, mat(v, "B")?, mat(v, "C")?, mat(v, "D")?, None)?,
                t,
                method,
            )?)
        }
    })
}

/// A lead compensator for a crossover and phase margin, or a lag for low-frequency gain.
fn leadlag_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        if v.get("kc_low").is_some() {
            let l = lag(num(v, "wc")?, num(v, "kc_low")?)?;
            json!({"kind": "lag", "Kc": l.kc, "z": l.z, "p": l.p, "num": l.tf().num, "den": l.tf().den})
        } else {
            let g = tf_of(v, "input")?;
            let l = lead(&g, num(v, "wc")?, num(v, "pm_deg")?)?;
            let m = margins(&g.series(&l.tf()))?;
            json!({"kind": "lead", "Kc": l.kc, "z": l.z, "p": l.p, "num": l.tf().num, "den": l.tf().den,
                   "achieved_pm_deg": jf(m.pm_deg), "achieved_w_gc": jf(m.w_gc)})
        }
    })
}

/// A PID with a derivative filter, and its Tustin discretisation.
fn pid_json(v: &Value) -> Result<Value, InputError> {
    Ok({
        let g = pid_tf(
            num(v, "kp")?,
            v.get("ki").and_then(Value::as_f64).unwrap_or(0.0),
            v.get("kd").and_then(Value::as_f64).unwrap_or(0.0),
            v.get("tf").and_then(Value::as_f64).unwrap_or(0.0),
        )?;
        let mut o = json!({"num": g.num, "den": g.den});
        if let Some(t) = v.get("T").and_then(Value::as_f64) {
            let d = c2d_tf(&g, t, Method::Tustin(None))?;
            o["discrete"] = json!({"num": d.num, "den": d.den, "T": t, "method": "tustin"});
        }
        o
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lqr_of_the_double_integrator_is_one_and_root_three() {
        // Q = I, R = 1: K = [1, sqrt(3)] (the CARE's closed form for this system).
        let v = json!({"A": [[0, 1], [0, 0]], "B": [[0], [1]], "Q": [[1, 0], [0, 1]], "R": [[1]]});
        let out = eval(Command::Lqr, &v).unwrap();
        let k: Vec<Vec<f64>> = serde_json::from_value(out["K"].clone()).unwrap();
        assert!((k[0][0] - 1.0).abs() < 1e-9 && (k[0][1] - 3f64.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn a_key_the_command_does_not_read_is_refused_by_name() {
        let v = json!({"A": [[0]], "B": [[1]], "Q": [[1]], "R": [[1]], "c": [[1]]});
        let e = eval(Command::Lqr, &v).unwrap_err().to_string();
        assert!(
            e.starts_with("input.c: design lqr takes no such key"),
            "{e}"
        );
        let e = eval(Command::Care, &json!({"A": [[0]]})).unwrap_err();
        assert_eq!(
            e,
            InputError::Input("input.B: missing (a matrix as nested arrays)".into())
        );
    }

    #[test]
    fn every_command_has_its_name() {
        for c in Command::ALL {
            assert_eq!(Command::named(c.name()), Some(c));
            assert_eq!(c.name(), format!("{c:?}").to_lowercase());
        }
    }
}
