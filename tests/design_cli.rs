//! `flightloop design ...` end to end: JSON in, the chapter's symbols out, refusals with the
//! reason and exit status 2.

use serde_json::Value;
use std::io::Write;
use std::process::{Command, Stdio};

fn design(cmd: &str, input: &str) -> (i32, Value, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_flightloop"))
        .args(["design", cmd, "--input", "-", "--json"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        serde_json::from_slice(&out.stdout).unwrap_or(Value::Null),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn lqr_of_the_double_integrator_and_its_reference_gain() {
    // Textbook: Q = I, R = 1 gives K = [1, sqrt 3], closed-loop poles -sqrt3/2 +- j/2, N = 1.
    let (code, v, err) = design(
        "lqr",
        r#"{"A": [[0,1],[0,0]], "B": [[0],[1]], "Q": [[1,0],[0,1]], "R": [[1]], "C": [[1,0]]}"#,
    );
    assert_eq!(code, 0, "{err}");
    let k = v["K"][0].as_array().unwrap();
    assert!(
        (k[0].as_f64().unwrap() - 1.0).abs() < 1e-12
            && (k[1].as_f64().unwrap() - 3f64.sqrt()).abs() < 1e-12
    );
    assert!((v["N"][0][0].as_f64().unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn each_command_answers_with_its_symbols() {
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "care",
            r#"{"A": [[0,1],[0,0]], "B": [[0],[1]], "Q": [[1,0],[0,1]], "R": [[1]]}"#,
            &["X", "residual"],
        ),
        (
            "dare",
            r#"{"A": [[1,0.1],[0,1]], "B": [[0],[0.1]], "Q": [[1,0],[0,1]], "R": [[1]]}"#,
            &["X", "poles"],
        ),
        (
            "dlqr",
            r#"{"A": [[1,0.1],[0,1]], "B": [[0],[0.1]], "x_max": [1, 2], "u_max": [3], "rho": 1}"#,
            &["K", "P", "Q"],
        ),
        (
            "lqe",
            r#"{"A": [[0,1],[-1,-1]], "G": [[0],[1]], "C": [[1,0]], "QN": [[1]], "RN": [[0.1]]}"#,
            &["L", "P", "poles"],
        ),
        (
            "dlqe",
            r#"{"A": [[0.9,0.1],[0,0.8]], "G": [[0],[1]], "C": [[1,0]], "QN": [[1]], "RN": [[0.1]]}"#,
            &["L", "P"],
        ),
        (
            "lqg",
            r#"{"A": [[0,1],[-1,-1]], "B": [[0],[1]], "C": [[1,0]], "Q": [[1,0],[0,1]], "R": [[1]], "G": [[0],[1]], "QN": [[1]], "RN": [[0.1]]}"#,
            &["Ac", "Bc", "Cc", "closed_loop_poles"],
        ),
        (
            "place",
            r#"{"A": [[0,1],[0,0]], "B": [[0],[1]], "poles": [-1, -2]}"#,
            &["K", "poles"],
        ),
        (
            "acker",
            r#"{"A": [[0,1],[0,0]], "C": [[1,0]], "poles": [[-2,1],[-2,-1]]}"#,
            &["L", "poles"],
        ),
        (
            "ctrb",
            r#"{"A": [[0,1],[0,0]], "B": [[0],[1]]}"#,
            &["Mc", "rank"],
        ),
        (
            "obsv",
            r#"{"A": [[0,1],[0,0]], "C": [[0,1]]}"#,
            &["Mo", "rank"],
        ),
        (
            "margins",
            r#"{"num": [10], "den": [1,6,5,0]}"#,
            &["gm", "pm_deg", "w_gc", "peak_sensitivity"],
        ),
        (
            "bode",
            r#"{"num": [1], "den": [1,1], "w": [0.1, 1, 10]}"#,
            &["mag", "phase_deg"],
        ),
        (
            "step",
            r#"{"num": [4], "den": [1,1.2,4], "t_final": 20}"#,
            &["rise_time", "overshoot_pct"],
        ),
        (
            "hinfnorm",
            r#"{"A": [[0,1],[-25,-0.01]], "B": [[0],[1]], "C": [[1,0]], "D": [[0]]}"#,
            &["gamma", "w_peak"],
        ),
        (
            "hinfsyn",
            r#"{"A": [[-1]], "B": [[1, 1]], "C": [[1],[1]], "D": [[0,1],[1,0]], "nmeas": 1, "ncon": 1}"#,
            &["gamma", "K"],
        ),
        (
            "mixsyn",
            r#"{"G": {"num": [200], "den": [0.025, 1.0025, 10.1, 1]}, "Ws": {"num": [0.6666666667, 10], "den": [1, 0.001]}, "Wu": {"num": [1], "den": [1]}}"#,
            &["gamma", "K", "closed_loop_norm"],
        ),
        (
            "c2d",
            r#"{"A": [[-1]], "B": [[1]], "C": [[1]], "D": [[0]], "T": 0.1, "method": "zoh"}"#,
            &["A", "B"],
        ),
        (
            "leadlag",
            r#"{"num": [200], "den": [0.025, 1.0025, 10.1, 1], "wc": 20, "pm_deg": 45}"#,
            &["Kc", "z", "p", "achieved_pm_deg"],
        ),
        (
            "pid",
            r#"{"kp": 2, "ki": 1, "kd": 0.1, "tf": 0.01, "T": 0.001}"#,
            &["num", "den", "discrete"],
        ),
    ];
    for (cmd, input, keys) in cases {
        let (code, v, err) = design(cmd, input);
        assert_eq!(code, 0, "{cmd}: {err}");
        for k in *keys {
            assert!(!v[*k].is_null(), "{cmd}: no {k} in {v}");
        }
    }
    // Spot values: the hinf norm of 1/(s^2 + 0.01 s + 25) is about 1/(0.01 * 5) = 20.
    let (_, v, _) = design(
        "hinfnorm",
        r#"{"A": [[0,1],[-25,-0.01]], "B": [[0],[1]], "C": [[1,0]], "D": [[0]]}"#,
    );
    assert!(
        (v["gamma"].as_f64().unwrap() - 20.000010000007503).abs() < 1e-6,
        "{v}"
    );
    // ZOH of 1/(s+1) at T = 0.1: e^-0.1.
    let (_, v, _) = design(
        "c2d",
        r#"{"A": [[-1]], "B": [[1]], "C": [[1]], "D": [[0]], "T": 0.1}"#,
    );
    assert!((v["A"][0][0].as_f64().unwrap() - (-0.1f64).exp()).abs() < 1e-15);
}

#[test]
fn margins_list_every_crossover_and_flag_an_unstable_closed_loop() {
    // 10 / (s + 1)^3: phase crossover at sqrt(3) rad/s where |L| = 10 / 8, so gm = 0.8 and
    // the closed loop has a pair of poles in the right half plane.
    let (code, v, err) = design("margins", r#"{"num": [10], "den": [1, 3, 3, 1]}"#);
    assert_eq!(code, 0, "{err}");
    assert!((v["gm"].as_f64().unwrap() - 0.8).abs() < 1e-9, "{v}");
    assert_eq!(v["closed_loop_stable"], Value::Bool(false));
    assert!(v["warning"].as_str().unwrap().contains("unstable"), "{v}");
    assert_eq!(v["nyquist_encirclements"].as_i64(), Some(2));
    // A flexible mode above crossover: three gain crossovers, each listed with its margin.
    let (code, v, err) = design(
        "margins",
        r#"{"num": [500], "den": [1, 1.2, 100.2, 100, 0]}"#,
    );
    assert_eq!(code, 0, "{err}");
    assert_eq!(v["gain_crossovers"].as_array().unwrap().len(), 3, "{v}");
    assert_eq!(v["closed_loop_stable"], Value::Bool(true));
    assert_eq!(v["warning"], Value::Null);
    // A diverging step is refused, naming the pole.
    let (code, _, err) = design("step", r#"{"num": [1], "den": [1, -1]}"#);
    assert_eq!(code, 2);
    assert!(
        err.contains("never settles") && err.contains("1.000000"),
        "{err}"
    );
}

#[test]
fn bad_inputs_are_refused_with_the_reason() {
    let cases = [
        (
            "lqr",
            r#"{"A": [[0,1],[0,0]], "B": [[0],[1],[2]], "Q": [[1,0],[0,1]], "R": [[1]]}"#,
            "B: expected 2x1, got 3x1",
        ),
        (
            "lqr",
            r#"{"A": [[1,0],[0,-1]], "B": [[0],[1]], "Q": [[1,0],[0,1]], "R": [[1]]}"#,
            "is not stabilisable",
        ),
        (
            "lqe",
            r#"{"A": [[1,0],[0,-1]], "G": [[1,0],[0,1]], "C": [[0,1]], "QN": [[1,0],[0,1]], "RN": [[1]]}"#,
            "is not detectable",
        ),
        (
            "care",
            r#"{"A": [[0,1],[0,0]], "B": [[0],[1]], "Q": [[1,0],[0,1]], "R": [[-1]]}"#,
            "R is not positive definite",
        ),
        (
            "hinfnorm",
            r#"{"A": [[1]], "B": [[1]], "C": [[1]], "D": [[0]]}"#,
            "is unstable",
        ),
        (
            "hinfsyn",
            r#"{"A": [[-1]], "B": [[1, 1]], "C": [[1],[1]], "D": [[0,0],[1,0]], "nmeas": 1, "ncon": 1}"#,
            "assumption A2",
        ),
        (
            "acker",
            r#"{"A": [[1,0],[0,-1]], "B": [[0],[1]], "poles": [-1, -2]}"#,
            "not controllable",
        ),
        (
            "lqr",
            r#"{"A": [[0,1],[0]], "B": [[0],[1]], "Q": [[1]], "R": [[1]]}"#,
            "input.A: row 1 has 1 entries, row 0 has 2",
        ),
        (
            "margins",
            r#"{"num": [1, 2, 3], "den": [1, 1]}"#,
            "improper transfer function",
        ),
        (
            "lqr",
            r#"{"A": [[0,1],[0,0]], "B": [[0],[1]], "Q": [[1,0],[0,1]], "R": [[1]], "c": [[1,0]]}"#,
            "input.c: design lqr takes no such key; it takes: A, B, Q, R, x_max",
        ),
        (
            "mixsyn",
            r#"{"G": {"num": [1], "dem": [1, 1]}, "Ws": {"num": [1], "den": [1, 1]}}"#,
            "input.G.dem: a transfer function takes only num and den",
        ),
    ];
    for (cmd, input, want) in cases {
        let (code, _, err) = design(cmd, input);
        assert_eq!(code, 2, "{cmd} accepted {input}");
        assert!(err.contains(want), "{cmd}: expected {want:?} in {err}");
    }
}
