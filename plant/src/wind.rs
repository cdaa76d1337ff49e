//! Wind (chapter 1.2.5): a steady wind in NED plus Dryden gusts (MIL-F-8785C, low altitude)
//! in body axes, as shaping filters driven by seeded white noise, with the gust rotation
//! terms p_g, q_g, r_g of the same specification.
//!
//! Filters, with a = Va / L:
//!   H_u = sigma_u sqrt(2 Va / (pi L_u)) / (s + a_u)
//!   H_v = sigma_v sqrt(3 Va / (pi L_v)) (s + a_v / sqrt 3) / (s + a_v)^2, likewise H_w,
//!   H_p = sigma_w sqrt(0.8 / Va) (pi / (4 b))^(1/6) / (L_w^(1/3) (1 + 4 b s / (pi Va))),
//!   q_g = (s / Va) / (1 + 4 b s / (pi Va)) w_g,  r_g = -(s / Va) / (1 + 3 b s / (pi Va)) v_g.
//! The spectra are one-sided in rad/s, so each filter is driven by white noise of intensity
//! pi, which gives the gust the specified standard deviation.

use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use crate::vehicle::Wind;

/// Turbulence parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Dryden {
    pub l_u: f64,
    pub l_v: f64,
    pub l_w: f64,
    pub sigma_u: f64,
    pub sigma_v: f64,
    pub sigma_w: f64,
}

impl Dryden {
    /// Low altitude, light: L 200 / 200 / 50 m, sigma 1.06 / 1.06 / 0.7 m/s.
    pub const LIGHT: Dryden = Dryden {
        l_u: 200.0,
        l_v: 200.0,
        l_w: 50.0,
        sigma_u: 1.06,
        sigma_v: 1.06,
        sigma_w: 0.7,
    };
    /// Low altitude, moderate: sigma 2.12 / 2.12 / 1.4 m/s.
    pub const MODERATE: Dryden = Dryden {
        l_u: 200.0,
        l_v: 200.0,
        l_w: 50.0,
        sigma_u: 2.12,
        sigma_v: 2.12,
        sigma_w: 1.4,
    };
    /// No turbulence.
    pub const NONE: Dryden = Dryden {
        l_u: 200.0,
        l_v: 200.0,
        l_w: 50.0,
        sigma_u: 0.0,
        sigma_v: 0.0,
        sigma_w: 0.0,
    };
}

/// A seeded normal generator (SplitMix64 and Box-Muller): runs are reproducible.
#[derive(Debug, Clone)]
pub struct Gaussian {
    state: u64,
    spare: Option<f64>,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed ^ 0x9e37_79b9_7f4a_7c15,
            spare: None,
        }
    }
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1].
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// The airspeed the Dryden filters are scheduled on [m/s]: the vehicle's speed through the
/// mean air mass, |v_body - R^T w_steady|, without the gust. MIL-F-8785C's V is the
/// vehicle's airspeed, which the gust is a perturbation of; with the gust itself in it, each
/// filter's gain and corner would depend on its own output, an algebraic loop that runs
/// away once a filter state is large (at hover the v filter's slow state reaches ~1000 and
/// the loop gain passes 1: the default mission's plant went non-finite after 323 s).
pub fn dryden_airspeed(v_body: DVec3, r_ib: glam::DMat3, steady_ned: DVec3) -> f64 {
    (v_body - r_ib.transpose() * steady_ned).length()
}

/// Steady wind plus Dryden gusts, stepped with the plant.
#[derive(Debug, Clone)]
pub struct WindModel {
    pub steady_ned: DVec3,
    pub dryden: Dryden,
    /// Span used by the rotation terms [m].
    pub span: f64,
    rng: Gaussian,
    xu: f64,
    xv: [f64; 2],
    xw: [f64; 2],
    xp: f64,
    xq: f64,
    xr: f64,
    current: Wind,
}

impl WindModel {
    /// A wind model; `seed` fixes the gust sequence.
    pub fn new(steady_ned: DVec3, dryden: Dryden, span: f64, seed: u64) -> Self {
        Self {
            steady_ned,
            dryden,
            span: span.max(0.1),
            rng: Gaussian::new(seed),
            xu: 0.0,
            xv: [0.0; 2],
            xw: [0.0; 2],
            xp: 0.0,
            xq: 0.0,
            xr: 0.0,
            current: Wind {
                steady_ned,
                ..Default::default()
            },
        }
    }

    /// The wind now.
    pub fn wind(&self) -> Wind {
        self.current
    }

    /// Advances the gust filters by `dt` at airspeed `va` (floored at 1 m/s).
    pub fn step(&mut self, dt: f64, va: f64) -> Wind {
        let d = self.dryden;
        let va = va.max(1.0);
        let k = (PI / dt).sqrt();
        let (nu, nv, nw, np) = (
            self.rng.normal() * k,
            self.rng.normal() * k,
            self.rng.normal() * k,
            self.rng.normal() * k,
        );
        // u: first order.
        let au = va / d.l_u;
        self.xu += dt * (-au * self.xu + nu);
        let ug = d.sigma_u * (2.0 * va / (PI * d.l_u)).sqrt() * self.xu;
        // v, w: second order in controllable form, y = K (b x1 + x2).
        let second = |x: &mut [f64; 2], l: f64, sigma: f64, n: f64| {
            let a = va / l;
            let x1 = x[0] + dt * x[1];
            let x2 = x[1] + dt * (-a * a * x[0] - 2.0 * a * x[1] + n);
            *x = [x1, x2];
            sigma * (3.0 * va / (PI * l)).sqrt() * (a / 3f64.sqrt() * x[0] + x[1])
        };
        let vg = second(&mut self.xv, d.l_v, d.sigma_v, nv);
        let wg = second(&mut self.xw, d.l_w, d.sigma_w, nw);
        // Rotation terms: first-order lags of the span.
        let tp = 4.0 * self.span / (PI * va);
        self.xp += dt * (np - self.xp) / tp;
        let pg = d.sigma_w * (0.8 / va).sqrt() * (PI / (4.0 * self.span)).powf(1.0 / 6.0)
            / d.l_w.powf(1.0 / 3.0)
            * self.xp;
        // q_g = (s / Va) / (1 + tp s) w_g: the lag state xq follows w_g, q_g = (w_g - xq) / (Va tp).
        self.xq += dt * (wg - self.xq) / tp;
        let qg = (wg - self.xq) / (va * tp);
        let tr = 3.0 * self.span / (PI * va);
        self.xr += dt * (vg - self.xr) / tr;
        let rg = -(vg - self.xr) / (va * tr);
        self.current = Wind {
            steady_ned: self.steady_ned,
            gust_body: DVec3::new(ug, vg, wg),
            gust_rates: DVec3::new(pg, qg, rg),
        };
        self.current
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gusts_have_the_specified_standard_deviation() {
        let mut w = WindModel::new(DVec3::ZERO, Dryden::LIGHT, 2.9, 42);
        let dt = 0.01;
        let n = 400_000; // 4000 s: about 500 correlation times of the u gust at 25 m/s
        let (mut su, mut sv, mut sw) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let g = w.step(dt, 25.0).gust_body;
            su += g.x * g.x;
            sv += g.y * g.y;
            sw += g.z * g.z;
        }
        let rms = |s: f64| (s / n as f64).sqrt();
        // 15 %: the standard error of a correlated 4000 s record, plus Euler discretisation.
        for (got, want) in [(rms(su), 1.06), (rms(sv), 1.06), (rms(sw), 0.7)] {
            assert!((got / want - 1.0).abs() < 0.15, "rms {got} vs sigma {want}");
        }
    }

    #[test]
    fn gusts_at_hover_stay_bounded_over_a_long_run() {
        // The default mission's wind (light turbulence, 2.2 m/s steady, seed 11, the x500's
        // span) at its plant step, 600 s at hover: the filters are scheduled on the airspeed
        // through the mean air mass and stay stationary. Scheduled on the airspeed through
        // the gust (the mistake this guards), the same record runs away to infinity.
        let steady = DVec3::new(2.0, 1.0, 0.0);
        let mut m = WindModel::new(steady, Dryden::LIGHT, 0.5, 11);
        let r_ib = glam::DMat3::IDENTITY;
        let v_body = DVec3::ZERO;
        let mut worst: f64 = 0.0;
        for _ in 0..600_000 {
            let va = dryden_airspeed(v_body, r_ib, steady);
            let g = m.step(0.001, va).gust_body;
            assert!(g.is_finite());
            worst = worst.max(
                (g.x / 1.06)
                    .abs()
                    .max((g.y / 1.06).abs())
                    .max((g.z / 0.7).abs()),
            );
        }
        // A Gaussian record of 600 s with correlation times of ~100 s has only a few
        // independent samples: 6 sigma is far out for it and far below a runaway.
        assert!(worst < 6.0, "largest gust {worst} sigma");
    }

    #[test]
    fn same_seed_same_gusts_and_no_turbulence_is_steady() {
        let mut a = WindModel::new(DVec3::ZERO, Dryden::LIGHT, 1.0, 7);
        let mut b = WindModel::new(DVec3::ZERO, Dryden::LIGHT, 1.0, 7);
        for _ in 0..1000 {
            assert_eq!(a.step(0.001, 20.0), b.step(0.001, 20.0));
        }
        let steady = DVec3::new(3.0, -1.0, 0.0);
        let mut c = WindModel::new(steady, Dryden::NONE, 1.0, 7);
        let w = c.step(0.001, 20.0);
        assert_eq!(w.steady_ned, steady);
        assert_eq!(w.gust_body, DVec3::ZERO);
    }

    /// The one-sided spectrum of a record at w [rad/s], normalised so that its integral over
    /// 0..inf is the variance: the Hann-windowed periodogram dt |sum w_j x_j e^(-i w t_j)|^2 /
    /// (pi sum w_j^2), averaged over the record's segments.
    fn psd(x: &[f64], dt: f64, seg: usize, w: f64) -> f64 {
        let win: Vec<f64> = (0..seg)
            .map(|j| 0.5 - 0.5 * (2.0 * PI * j as f64 / seg as f64).cos())
            .collect();
        let w2: f64 = win.iter().map(|v| v * v).sum();
        let chunks: Vec<&[f64]> = x.chunks_exact(seg).collect();
        chunks
            .iter()
            .map(|c| {
                let (mut re, mut im) = (0.0, 0.0);
                for (j, (v, h)) in c.iter().zip(&win).enumerate() {
                    let (s, co) = (w * j as f64 * dt).sin_cos();
                    re += h * v * co;
                    im -= h * v * s;
                }
                dt * (re * re + im * im) / (PI * w2)
            })
            .sum::<f64>()
            / chunks.len() as f64
    }

    #[test]
    fn the_gust_spectra_are_the_dryden_spectra_of_mil_f_8785c() {
        // One-sided in w [rad/s], integral = sigma^2 (MIL-F-8785C, Dryden form):
        //   Phi_u = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w / V)^2)
        //   Phi_w = sigma_w^2 (L_w / (pi V)) (1 + 3 (L_w w / V)^2) / (1 + (L_w w / V)^2)^2
        let (va, dt) = (25.0, 0.01);
        let d = Dryden::LIGHT;
        let mut m = WindModel::new(DVec3::ZERO, d, 2.9, 9);
        let n = 2_000_000; // 20 000 s
        let (mut u, mut wv) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            let g = m.step(dt, va).gust_body;
            u.push(g.x);
            wv.push(g.z);
        }
        let phi_u = |w: f64| {
            let x = d.l_u * w / va;
            d.sigma_u.powi(2) * 2.0 * d.l_u / (PI * va) / (1.0 + x * x)
        };
        let phi_w = |w: f64| {
            let x = d.l_w * w / va;
            d.sigma_w.powi(2) * d.l_w / (PI * va) * (1.0 + 3.0 * x * x) / (1.0 + x * x).powi(2)
        };
        // 100 segments of 200 s (25 correlation times of u): each estimate has a relative
        // standard error near 1 / sqrt(100) = 10 %; 30 % is three of them, and far below the
        // factor of 2-10 that a wrong length scale, sigma or filter order would show at these
        // frequencies (below, at and above V / L).
        let seg = 20_000;
        for w in [0.05, 0.125, 0.5, 2.0] {
            let (got, want) = (psd(&u, dt, seg, w), phi_u(w));
            assert!(
                (got / want - 1.0).abs() < 0.3,
                "Phi_u({w}) = {got}, Dryden {want}"
            );
        }
        for w in [0.2, 0.5, 2.0, 5.0] {
            let (got, want) = (psd(&wv, dt, seg, w), phi_w(w));
            assert!(
                (got / want - 1.0).abs() < 0.3,
                "Phi_w({w}) = {got}, Dryden {want}"
            );
        }
    }
}
