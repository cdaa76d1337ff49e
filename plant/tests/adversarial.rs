//! Property tests (proptest) of the plant over random states, requests and vehicle files:
//! an error or a finite answer, never a panic and never a NaN in a success.

use flightloop_plant::trim::{trim, TrimRequest};
use flightloop_plant::vehicle::N_IN;
use flightloop_plant::{State, Vehicle, Wind};
use glam::DVec3;
use proptest::prelude::*;

const X500: &str = include_str!("../vehicles/x500.toml");
const AEROSONDE: &str = include_str!("../vehicles/aerosonde.toml");

fn vec3(lim: f64) -> impl Strategy<Value = DVec3> {
    (-lim..lim, -lim..lim, -lim..lim).prop_map(|(x, y, z)| DVec3::new(x, y, z))
}

/// A state inside what a flight reaches: speeds to 60 m/s, rates to 10 rad/s, any attitude.
fn state() -> impl Strategy<Value = State> {
    (
        vec3(1e3),
        vec3(60.0),
        (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64),
        vec3(10.0),
    )
        .prop_filter_map("a quaternion needs a norm", |(p, v, (a, b, c, d), w)| {
            let n = (a * a + b * b + c * c + d * d).sqrt();
            (n > 1e-3).then(|| State {
                p,
                v,
                q: [a / n, b / n, c / n, d / n],
                w,
                ..State::default()
            })
        })
}

/// A built-in vehicle's file with each number scaled, one time in sixteen, by a factor from
/// ordinary (0.5, 2) to hostile (0, -1, 1e-9, 1e9).
fn perturbed_vehicle() -> impl Strategy<Value = String> {
    (
        any::<bool>(),
        proptest::collection::vec((0usize..16, 0usize..8), 64),
    )
        .prop_map(|(quad, picks)| {
            let text = if quad { X500 } else { AEROSONDE };
            let factors = [0.5, 2.0, 0.0, -1.0, 1e-9, 1e9, 1.1, 0.9];
            let mut out = String::new();
            let mut k = 0;
            for line in text.lines() {
                let (code, comment) = line.split_once('#').unwrap_or((line, ""));
                let mut new = String::new();
                for tok in code.split_inclusive([' ', ',', '[', ']']) {
                    let t = tok.trim_end_matches([' ', ',', '[', ']']);
                    match t.parse::<f64>() {
                        Ok(x) if !code.trim_start().starts_with("kind") => {
                            let (roll, f) = picks[k % picks.len()];
                            k += 1;
                            let y = if roll == 0 { x * factors[f] } else { x };
                            new.push_str(&tok.replacen(t, &format!("{y:?}"), 1));
                        }
                        _ => new.push_str(tok),
                    }
                }
                out.push_str(&new);
                if !comment.is_empty() {
                    out.push('#');
                    out.push_str(comment);
                }
                out.push('\n');
            }
            out
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, failure_persistence: None, ..ProptestConfig::default() })]

    /// The equations of motion of both built-in vehicles are finite at any flight state and
    /// any input inside the actuators' range.
    #[test]
    fn derivatives_are_finite_inside_the_envelope(x in state(), u in proptest::collection::vec(0.0..1.0f64, N_IN), quad in any::<bool>(), wind in vec3(20.0)) {
        let v = Vehicle::load(if quad { "x500" } else { "aerosonde" }).unwrap();
        let range = v.input_range();
        let mut cmd = [0.0; N_IN];
        for i in 0..N_IN {
            cmd[i] = range[i].0 + u[i] * (range[i].1 - range[i].0);
        }
        let w = Wind { steady_ned: wind, ..Wind::default() };
        let (d, _) = v.derivative(&x, &cmd, &w);
        prop_assert!(d.is_finite(), "derivative not finite at {x:?}, {cmd:?}: {d:?}");
    }

    /// A trim request at any airspeed and climb angle: an error, or a finite trim whose
    /// accelerations vanish.
    #[test]
    fn trim_is_an_error_or_an_equilibrium(va in prop_oneof![0.0..60.0f64, Just(f64::NAN), Just(-5.0), Just(1e9)], gamma in -0.5..0.5f64, quad in any::<bool>()) {
        let v = Vehicle::load(if quad { "x500" } else { "aerosonde" }).unwrap();
        let req = TrimRequest { gamma, ..TrimRequest::level(va) };
        if let Ok(t) = trim(&v, &req) {
            prop_assert!(t.state.is_finite() && t.input.iter().all(|u| u.is_finite()), "{t:?}");
            let (d, _) = v.derivative(&t.state, &t.input, &Wind::default());
            prop_assert!(d.v.length() < 1e-6 && d.w.length() < 1e-6, "not an equilibrium at va {va}, gamma {gamma}: {d:?}");
        }
    }

    /// A vehicle file with its numbers scaled, zeroed or negated: refused, or a vehicle whose
    /// trim is finite (or refused) and whose equations at it are finite.
    #[test]
    fn vehicle_files_are_refused_or_fly_finite(text in perturbed_vehicle()) {
        let Ok(v) = Vehicle::from_toml(&text, "perturbed.toml") else { return Ok(()) };
        let va = if matches!(v, Vehicle::FixedWing(_)) { 25.0 } else { 0.0 };
        if let Ok(t) = trim(&v, &TrimRequest::level(va)) {
            prop_assert!(t.state.is_finite() && t.input.iter().all(|u| u.is_finite()), "{t:?}");
            let (d, _) = v.derivative(&t.state, &t.input, &Wind::default());
            prop_assert!(d.is_finite(), "derivative not finite at the trim:\n{text}");
        }
    }
}
