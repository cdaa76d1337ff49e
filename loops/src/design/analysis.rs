//! Frequency- and time-domain analysis (chapter 1.3.1): frequency response and Bode data,
//! gain and phase margins with their crossover frequencies, the stability margin min |1 + L|
//! and the peak sensitivity ||S||inf, the time-delay margin, step-response metrics.

use nalgebra::{Complex, DMatrix};

use super::c2d::{c2d, Method, Ss};
use super::{DesignError, Result};

/// A SISO transfer function num(s) / den(s), coefficients highest power first.
#[derive(Debug, Clone, PartialEq)]
pub struct Tf {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

impl Tf {
    /// Checks the polynomials: finite, a nonzero leading denominator coefficient, proper.
    pub fn new(num: Vec<f64>, den: Vec<f64>) -> Result<Tf> {
        let trim = |v: Vec<f64>| -> Vec<f64> {
            let k = v
                .iter()
                .position(|x| *x != 0.0)
                .unwrap_or(v.len().saturating_sub(1));
            v[k..].to_vec()
        };
        let (num, den) = (trim(num), trim(den));
        if den.is_empty() || den[0] == 0.0 {
            return Err(DesignError::Invalid("den: the denominator is zero".into()));
        }
        if num.iter().chain(&den).any(|x| !x.is_finite()) {
            return Err(DesignError::Invalid(
                "num / den: non-finite coefficient".into(),
            ));
        }
        if num.len() > den.len() {
            return Err(DesignError::Invalid(format!(
                "improper transfer function: numerator degree {} above denominator degree {}",
                num.len() - 1,
                den.len() - 1
            )));
        }
        Ok(Tf { num, den })
    }

    /// G(s).
    pub fn eval(&self, s: Complex<f64>) -> Complex<f64> {
        let p = |c: &[f64]| c.iter().fold(Complex::new(0.0, 0.0), |acc, x| acc * s + x);
        p(&self.num) / p(&self.den)
    }

    /// The product of two transfer functions (series).
    pub fn series(&self, o: &Tf) -> Tf {
        Tf {
            num: polymul(&self.num, &o.num),
            den: polymul(&self.den, &o.den),
        }
    }

    /// The sum of two transfer functions (parallel).
    pub fn parallel(&self, o: &Tf) -> Tf {
        Tf {
            num: polyadd(&polymul(&self.num, &o.den), &polymul(&o.num, &self.den)),
            den: polymul(&self.den, &o.den),
        }
    }

    /// Negative feedback of `self` (forward) around `h`: G / (1 + G H).
    pub fn feedback(&self, h: &Tf) -> Tf {
        Tf {
            num: polymul(&self.num, &h.den),
            den: polyadd(&polymul(&self.den, &h.den), &polymul(&self.num, &h.num)),
        }
    }

    /// Poles: roots of the denominator.
    pub fn poles(&self) -> Result<Vec<Complex<f64>>> {
        roots(&self.den)
    }

    /// Zeros: roots of the numerator.
    pub fn zeros(&self) -> Result<Vec<Complex<f64>>> {
        roots(&self.num)
    }

    /// G(0) (infinite for a pole at the origin).
    pub fn dc_gain(&self) -> f64 {
        let n = self.num.last().copied().unwrap_or(0.0);
        let d = self.den.last().copied().unwrap_or(0.0);
        if d == 0.0 {
            if n == 0.0 {
                f64::NAN
            } else {
                f64::INFINITY * n.signum()
            }
        } else {
            n / d
        }
    }

    /// Controllable canonical state space.
    pub fn to_ss(&self) -> Result<Ss> {
        let n = self.den.len() - 1;
        let a0 = self.den[0];
        let den: Vec<f64> = self.den.iter().map(|x| x / a0).collect();
        let mut num: Vec<f64> = self.num.iter().map(|x| x / a0).collect();
        while num.len() < n + 1 {
            num.insert(0, 0.0);
        }
        let d = num[0];
        if n == 0 {
            return Ss::new(
                DMatrix::zeros(0, 0),
                DMatrix::zeros(0, 1),
                DMatrix::zeros(1, 0),
                DMatrix::from_element(1, 1, d),
                None,
            );
        }
        let mut a = DMatrix::zeros(n, n);
        for j in 0..n {
            a[(0, j)] = -den[j + 1];
        }
        for i in 1..n {
            a[(i, i - 1)] = 1.0;
        }
        let mut b = DMatrix::zeros(n, 1);
        b[(0, 0)] = 1.0;
        let c = DMatrix::from_fn(1, n, |_, j| num[j + 1] - d * den[j + 1]);
        Ss::new(a, b, c, DMatrix::from_element(1, 1, d), None)
    }
}

/// Sum of two polynomials (highest power first).
pub fn polyadd(a: &[f64], b: &[f64]) -> Vec<f64> {
    let n = a.len().max(b.len());
    let pad = |p: &[f64]| -> Vec<f64> {
        std::iter::repeat_n(0.0, n - p.len())
            .chain(p.iter().copied())
            .collect()
    };
    pad(a).iter().zip(pad(b)).map(|(x, y)| x + y).collect()
}

/// Roots of a polynomial (highest power first) as eigenvalues of its companion matrix.
pub fn roots(p: &[f64]) -> Result<Vec<Complex<f64>>> {
    let k = p.iter().position(|x| *x != 0.0).unwrap_or(p.len());
    let p = &p[k..];
    if p.len() <= 1 {
        return Ok(vec![]);
    }
    let n = p.len() - 1;
    let mut c = DMatrix::zeros(n, n);
    for j in 0..n {
        c[(0, j)] = -p[j + 1] / p[0];
    }
    for i in 1..n {
        c[(i, i - 1)] = 1.0;
    }
    super::linalg::eig(&c)
}

/// Sensitivity S = 1 / (1 + L) of a loop L (1.3.1).
pub fn sensitivity(l: &Tf) -> Tf {
    Tf {
        num: vec![1.0],
        den: vec![1.0],
    }
    .feedback(l)
}

/// Complementary sensitivity T = L / (1 + L); S + T = 1.
pub fn complementary_sensitivity(l: &Tf) -> Tf {
    l.feedback(&Tf {
        num: vec![1.0],
        den: vec![1.0],
    })
}

/// Polynomial product.
pub fn polymul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// Frequency response of a state-space system at s: C (sI - A)^-1 B + D.
pub fn freqresp_ss(sys: &Ss, s: Complex<f64>) -> Result<DMatrix<Complex<f64>>> {
    let n = sys.a.nrows();
    let cz = |m: &DMatrix<f64>| m.map(|x| Complex::new(x, 0.0));
    let si = DMatrix::<Complex<f64>>::identity(n, n) * s;
    let x = (si - cz(&sys.a))
        .lu()
        .solve(&cz(&sys.b))
        .ok_or_else(|| DesignError::Invalid(format!("s = {s} is a pole of the system")))?;
    Ok(cz(&sys.c) * x + cz(&sys.d))
}

/// Bode data: magnitude (absolute) and phase [deg, unwrapped] at `w` [rad/s].
pub fn bode(g: &Tf, w: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut mag = vec![];
    let mut ph = vec![];
    let mut prev: Option<f64> = None;
    for &wi in w {
        let v = g.eval(Complex::new(0.0, wi));
        mag.push(v.norm());
        let mut p = v.arg().to_degrees();
        if let Some(q) = prev {
            while p - q > 180.0 {
                p -= 360.0;
            }
            while p - q < -180.0 {
                p += 360.0;
            }
        }
        prev = Some(p);
        ph.push(p);
    }
    (mag, ph)
}

/// Logarithmically spaced frequencies.
pub fn logspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| 10f64.powf(lo + (hi - lo) * k as f64 / (n - 1) as f64))
        .collect()
}

/// Stability margins of a loop L(s).
#[derive(Debug, Clone, PartialEq)]
pub struct Margins {
    /// Gain margin (absolute, at the phase crossover); inf when the phase never crosses -180.
    pub gm: f64,
    /// Phase margin [deg] at the gain crossover; inf when |L| never crosses 1.
    pub pm_deg: f64,
    /// Phase crossover frequency [rad/s] (NaN when none).
    pub w_pc: f64,
    /// Gain crossover frequency [rad/s] (NaN when none).
    pub w_gc: f64,
    /// min over w of |1 + L(jw)|.
    pub stability_margin: f64,
    /// ||S||inf = 1 / min |1 + L| [absolute].
    pub peak_sensitivity: f64,
    /// Time-delay margin PM / w_gc [s].
    pub delay_margin_s: f64,
}

fn bisect(f: &dyn Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
    let (mut flo, _) = (f(lo), f(hi));
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        let fm = f(mid);
        if (fm > 0.0) == (flo > 0.0) {
            lo = mid;
            flo = fm;
        } else {
            hi = mid;
        }
        if hi / lo - 1.0 < 1e-13 {
            break;
        }
    }
    (lo * hi).sqrt()
}

/// Gain and phase margins of L = `l` (python-control `stability_margins` for the smallest gain
/// margin and the phase margin at the last gain crossover), from a dense sweep refined by
/// bisection.
pub fn margins(l: &Tf) -> Margins {
    let w = logspace(-4.0, 5.0, 20_000);
    let (mag, ph) = bode(l, &w);
    let mut gm = f64::INFINITY;
    let mut w_pc = f64::NAN;
    let mut pm = f64::INFINITY;
    let mut w_gc = f64::NAN;
    let mut smin = f64::INFINITY;
    for k in 0..w.len() {
        smin = smin.min((l.eval(Complex::new(0.0, w[k])) + 1.0).norm());
        if k == 0 {
            continue;
        }
        // Phase crossovers at -180 + 360 n.
        let n = ((ph[k - 1] + 180.0) / 360.0).floor();
        let target = -180.0 + 360.0 * n;
        let crossed = |a: f64, b: f64, t: f64| (a - t) * (b - t) <= 0.0 && a != b;
        for t in [target, target + 360.0] {
            if crossed(ph[k - 1], ph[k], t) {
                let f = |x: f64| {
                    let (_, p) = bode(l, &[w[k - 1], x]);
                    p[1] - t
                };
                let wc = bisect(&f, w[k - 1], w[k]);
                let g = 1.0 / l.eval(Complex::new(0.0, wc)).norm();
                if g < gm {
                    gm = g;
                    w_pc = wc;
                }
            }
        }
        if (mag[k - 1] - 1.0) * (mag[k] - 1.0) <= 0.0 && mag[k - 1] != mag[k] {
            let f = |x: f64| l.eval(Complex::new(0.0, x)).norm().ln();
            let wc = bisect(&f, w[k - 1], w[k]);
            let p = l.eval(Complex::new(0.0, wc)).arg().to_degrees();
            let mut m = 180.0 + p;
            while m > 180.0 {
                m -= 360.0;
            }
            while m <= -180.0 {
                m += 360.0;
            }
            pm = m;
            w_gc = wc;
        }
    }
    // Refine the minimum of |1 + L| by golden-section search around the best grid point.
    if let Some(k) = (0..w.len()).min_by(|&i, &j| {
        let f = |x: f64| (l.eval(Complex::new(0.0, x)) + 1.0).norm();
        f(w[i]).total_cmp(&f(w[j]))
    }) {
        let f = |x: f64| (l.eval(Complex::new(0.0, x)) + 1.0).norm();
        let (mut a, mut b) = (
            w[k.saturating_sub(1)].ln(),
            w[(k + 1).min(w.len() - 1)].ln(),
        );
        let g = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..200 {
            let c = b - g * (b - a);
            let d = a + g * (b - a);
            if f(c.exp()) < f(d.exp()) {
                b = d;
            } else {
                a = c;
            }
            if (b - a).abs() < 1e-14 {
                break;
            }
        }
        smin = smin.min(f((0.5 * (a + b)).exp()));
    }
    Margins {
        gm,
        pm_deg: pm,
        w_pc,
        w_gc,
        stability_margin: smin,
        peak_sensitivity: 1.0 / smin,
        delay_margin_s: if w_gc.is_finite() && pm.is_finite() {
            pm.to_radians() / w_gc
        } else {
            f64::INFINITY
        },
    }
}

/// Step-response metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct StepInfo {
    pub t: Vec<f64>,
    pub y: Vec<f64>,
    /// 10 % to 90 % of the final value [s].
    pub rise_time: f64,
    /// Last time outside +-2 % of the final value [s].
    pub settling_time: f64,
    /// Peak above the final value [% of final].
    pub overshoot_pct: f64,
    /// Final value (the DC gain for a stable system).
    pub final_value: f64,
    /// 1 - final value (unit step, unity feedback reference).
    pub steady_state_error: f64,
}

/// Unit-step response of a stable SISO system over `t_final` with `n` ZOH steps.
pub fn step(g: &Tf, t_final: f64, n: usize) -> Result<StepInfo> {
    let sys = g.to_ss()?;
    let dt = t_final / n as f64;
    let final_value = g.eval(Complex::new(0.0, 0.0)).re;
    let (t, y) = if sys.a.nrows() == 0 {
        (
            (0..=n).map(|k| k as f64 * dt).collect::<Vec<_>>(),
            vec![sys.d[(0, 0)]; n + 1],
        )
    } else {
        let d = c2d(&sys, dt, Method::Zoh)?;
        let mut x = DMatrix::zeros(sys.a.nrows(), 1);
        let u = DMatrix::from_element(1, 1, 1.0);
        let mut t = vec![];
        let mut y = vec![];
        for k in 0..=n {
            t.push(k as f64 * dt);
            y.push((&d.c * &x + &d.d * &u)[(0, 0)]);
            x = &d.a * &x + &d.b * &u;
        }
        (t, y)
    };
    let fv = final_value;
    let first = |frac: f64| {
        t.iter()
            .zip(&y)
            .find(|(_, v)| (**v - frac * fv) * fv.signum() >= 0.0)
            .map(|(t, _)| *t)
            .unwrap_or(f64::NAN)
    };
    let rise_time = first(0.9) - first(0.1);
    let settling_time = t
        .iter()
        .zip(&y)
        .rev()
        .find(|(_, v)| (**v - fv).abs() > 0.02 * fv.abs())
        .map(|(t, _)| *t + dt)
        .unwrap_or(0.0);
    let peak = y.iter().copied().fold(f64::NEG_INFINITY, |a, b| {
        if fv >= 0.0 {
            a.max(b)
        } else {
            a.max(-b)
        }
    });
    Ok(StepInfo {
        rise_time,
        settling_time,
        overshoot_pct: ((peak - fv.abs()) / fv.abs() * 100.0).max(0.0),
        final_value: fv,
        steady_state_error: 1.0 - fv,
        t,
        y,
    })
}
