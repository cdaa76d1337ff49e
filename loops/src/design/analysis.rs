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
    // Factors of s are exact roots at the origin (an eigenvalue solver scatters a multiple
    // root there by eps^(1/k)).
    let z = p.iter().rev().take_while(|x| **x == 0.0).count();
    if z > 0 {
        let mut r = roots(&p[..p.len() - z])?;
        r.extend(std::iter::repeat_n(Complex::new(0.0, 0.0), z));
        return Ok(r);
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

/// Stability margins of a loop L(s), python-control's `stability_margins` conventions.
#[derive(Debug, Clone, PartialEq)]
pub struct Margins {
    /// Gain margin (absolute): of all phase crossovers, the one closest to 1 in log
    /// (|ln gm| smallest); inf when the phase never crosses -180.
    pub gm: f64,
    /// Phase margin [deg]: of all gain crossovers, the smallest in magnitude; inf when |L|
    /// never crosses 1.
    pub pm_deg: f64,
    /// Phase crossover frequency of `gm` [rad/s] (NaN when none).
    pub w_pc: f64,
    /// Gain crossover frequency of `pm_deg` [rad/s] (NaN when none).
    pub w_gc: f64,
    /// Every phase crossover, L(jw) on the negative real axis: (w [rad/s], 1 / |L|), by w.
    pub phase_crossovers: Vec<(f64, f64)>,
    /// Every gain crossover, |L(jw)| = 1: (w [rad/s], phase margin there [deg]), by w.
    pub gain_crossovers: Vec<(f64, f64)>,
    /// min over w of |1 + L(jw)|.
    pub stability_margin: f64,
    /// ||S||inf = 1 / min |1 + L| [absolute].
    pub peak_sensitivity: f64,
    /// Time-delay margin: the smallest PM / w over the gain crossovers with PM > 0 [s].
    pub delay_margin_s: f64,
    /// Poles of the closed loop, roots of den + num (1 + L = 0).
    pub closed_loop_poles: Vec<Complex<f64>>,
    /// True when every closed-loop pole has a negative real part. The margins of an
    /// unstable loop describe how far it is from the -1 point, not a safety factor.
    pub stable: bool,
    /// Open-loop poles in the open right half plane (P of the Nyquist criterion).
    pub open_loop_rhp_poles: usize,
    /// Clockwise encirclements of -1 by L(jw) over the Nyquist contour (indented to the
    /// right of poles on the imaginary axis), counted from the frequency response: the
    /// criterion says Z = N + P closed-loop poles in the right half plane.
    pub nyquist_encirclements: i64,
}

impl Margins {
    /// A warning for the reader when the numbers above must not be read as margins of a
    /// working loop; None for a stable one.
    pub fn warning(&self) -> Option<String> {
        if self.stable {
            return None;
        }
        let rhp = self
            .closed_loop_poles
            .iter()
            .filter(|p| p.re >= 0.0)
            .map(|p| format!("{:.4}{:+.4}j", p.re, p.im))
            .collect::<Vec<_>>()
            .join(", ");
        Some(format!(
            "the closed loop is unstable (poles {rhp}; Nyquist: {} clockwise encirclements of -1 with {} open-loop unstable poles): the margins are distances from instability, not safety factors",
            self.nyquist_encirclements, self.open_loop_rhp_poles
        ))
    }
}

fn bisect(f: &dyn Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
    let mut flo = f(lo);
    for _ in 0..200 {
        let mid = if lo > 0.0 {
            (lo * hi).sqrt()
        } else {
            0.5 * (lo + hi)
        };
        let fm = f(mid);
        if (fm > 0.0) == (flo > 0.0) {
            lo = mid;
            flo = fm;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-14 * hi {
            break;
        }
    }
    if lo > 0.0 {
        (lo * hi).sqrt()
    } else {
        0.5 * (lo + hi)
    }
}

/// The range of pole and zero magnitudes the margin search grids [rad/s]: 24 decades,
/// 10^4 points per ten decades.
pub const GRID_MIN_RAD_S: f64 = 1e-12;
pub const GRID_MAX_RAD_S: f64 = 1e12;

/// The frequency grid of the margin search: 400 points per decade over two decades beyond
/// the poles and zeros, and, around each lightly damped root (zeta < 0.2) at wn, points at
/// wn (1 +- k zeta / 8) for |k| <= 80 and wn (1 +- 10^-j) for j = 2..12, so that a resonance
/// or an anti-resonance, whose width is about 2 zeta wn, is never stepped over.
fn margin_grid(roots: &[Complex<f64>]) -> Vec<f64> {
    let mags: Vec<f64> = roots
        .iter()
        .map(|r| r.norm())
        .filter(|m| *m > 0.0)
        .collect();
    let lo = mags.iter().copied().fold(1.0f64, f64::min).min(1e-2) / 100.0;
    let hi = mags.iter().copied().fold(1.0f64, f64::max).max(1e2) * 100.0;
    let (l0, l1) = (lo.log10(), hi.log10());
    let n = ((l1 - l0) * 400.0).ceil() as usize + 1;
    let mut w = logspace(l0, l1, n);
    for r in roots {
        let wn = r.norm();
        if wn == 0.0 {
            continue;
        }
        let zeta = -r.re / wn;
        if zeta.abs() < 0.2 && r.im > 0.0 {
            let z = zeta.abs();
            for k in -80..=80 {
                w.push(wn * (1.0 + k as f64 * z / 8.0));
            }
            for j in 2..=12 {
                let d = 10f64.powi(-j);
                w.push(wn * (1.0 + d));
                w.push(wn * (1.0 - d));
            }
        }
    }
    w.retain(|x| *x > 0.0 && x.is_finite());
    w.sort_by(f64::total_cmp);
    w.dedup();
    w
}

/// Clockwise encirclements of -1 by L(s) along s = delta + jw, w from -inf to inf (the
/// Nyquist contour moved right by delta, which indents it around poles on the imaginary
/// axis), from the unwrapped phase of 1 + L: by conjugate symmetry twice the change over
/// w >= 0. Steps of the grid are split until the phase moves less than 0.3 rad per step.
fn nyquist_encirclements(l: &Tf, grid: &[f64], delta: f64) -> i64 {
    let f = |w: f64| l.eval(Complex::new(delta, w)) + 1.0;
    let mut ws = vec![0.0];
    ws.extend_from_slice(grid);
    let w_top = ws.last().copied().unwrap_or(1.0) * 1e3;
    ws.push(w_top);
    let mut total = 0.0;
    for k in 1..ws.len() {
        let mut stack = vec![(ws[k - 1], ws[k], f(ws[k - 1]), f(ws[k]), 0u32)];
        while let Some((a, b, fa, fb, depth)) = stack.pop() {
            let d = (fb / fa).arg();
            if d.abs() > 0.3 && depth < 60 {
                let m = 0.5 * (a + b);
                let fm = f(m);
                // Left half last so it is taken first: the sum does not depend on the order.
                stack.push((m, b, fm, fb, depth + 1));
                stack.push((a, m, fa, fm, depth + 1));
            } else {
                total += d;
            }
        }
    }
    // Counter-clockwise turns of 1 + L along the contour taken upward; the contour encloses
    // the right half plane clockwise.
    -(2.0 * total / (2.0 * std::f64::consts::PI)).round() as i64
}

/// Gain and phase margins of L = `l` (python-control `stability_margins`): every crossover,
/// bracketed on a grid fitted to the poles and zeros (see `margin_grid`) and refined by
/// bisection; the worst of each kind reported as gm / pm; closed-loop stability from the
/// poles of 1 + L, with the Nyquist count beside it.
pub fn margins(l: &Tf) -> Result<Margins> {
    let mut roots_all = l.poles()?;
    roots_all.extend(l.zeros()?);
    if let Some(r) = roots_all
        .iter()
        .map(|r| r.norm())
        .find(|m| *m != 0.0 && !(GRID_MIN_RAD_S..=GRID_MAX_RAD_S).contains(m))
    {
        return Err(DesignError::Invalid(format!(
            "margins: a pole or zero at |s| = {r:e} rad/s is outside the {GRID_MIN_RAD_S:e}..{GRID_MAX_RAD_S:e} rad/s the frequency grid covers; rescale time (or drop the root if it is numerical noise)"
        )));
    }
    let grid = margin_grid(&roots_all);
    let (phase_crossovers, gain_crossovers) = crossovers(l, &grid);
    let smin = min_return_difference(l, &grid);
    let (gm, w_pc) = phase_crossovers
        .iter()
        .min_by(|x, y| x.1.ln().abs().total_cmp(&y.1.ln().abs()))
        .map(|&(w, g)| (g, w))
        .unwrap_or((f64::INFINITY, f64::NAN));
    let (pm_deg, w_gc) = gain_crossovers
        .iter()
        .min_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
        .map(|&(w, p)| (p, w))
        .unwrap_or((f64::INFINITY, f64::NAN));
    let delay_margin_s = gain_crossovers
        .iter()
        .filter(|(_, p)| *p > 0.0)
        .map(|(w, p)| p.to_radians() / w)
        .fold(f64::INFINITY, f64::min);
    let closed_loop_poles = roots(&polyadd(&l.den, &l.num))?;
    let stable = closed_loop_poles.iter().all(|p| p.re < 0.0);
    let (open_loop_rhp_poles, nyquist_encirclements) =
        nyquist(l, &roots_all, &closed_loop_poles, &grid)?;
    Ok(Margins {
        gm,
        pm_deg,
        w_pc,
        w_gc,
        stability_margin: smin,
        peak_sensitivity: 1.0 / smin,
        delay_margin_s,
        nyquist_encirclements,
        phase_crossovers,
        gain_crossovers,
        closed_loop_poles,
        stable,
        open_loop_rhp_poles,
    })
}

/// Every phase crossover (w, 1 / |L|) and gain crossover (w, PM [deg]) of L, bracketed on
/// `grid` and refined by bisection.
#[allow(clippy::type_complexity)]
fn crossovers(l: &Tf, grid: &[f64]) -> (Vec<(f64, f64)>, Vec<(f64, f64)>) {
    let at = |w: f64| l.eval(Complex::new(0.0, w));
    let mut phase = vec![];
    let mut gain = vec![];
    // A real negative L(0) is a phase crossover at w = 0 (python-control counts it).
    let l0 = at(0.0);
    if l0.re.is_finite() && l0.re < 0.0 && l0.im == 0.0 {
        phase.push((0.0, 1.0 / l0.norm()));
    }
    for k in 1..grid.len() {
        let (wa, wb) = (grid[k - 1], grid[k]);
        let (la, lb) = (at(wa), at(wb));
        if !la.norm().is_finite() || !lb.norm().is_finite() {
            continue;
        }
        if (la.im > 0.0) != (lb.im > 0.0) {
            let wc = bisect(&|x| at(x).im, wa, wb);
            let v = at(wc);
            // A true crossing of the negative real axis, not a pass through a pole.
            if v.re < 0.0 && v.im.abs() <= 1e-6 * v.norm() && v.norm().is_finite() {
                phase.push((wc, 1.0 / v.norm()));
            }
        }
        if (la.norm() > 1.0) != (lb.norm() > 1.0) {
            let wc = bisect(&|x| at(x).norm().ln(), wa, wb);
            let v = at(wc);
            if (v.norm() - 1.0).abs() < 1e-6 {
                // python-control: PM = (arg L mod 360) - 180.
                gain.push((wc, v.arg().to_degrees().rem_euclid(360.0) - 180.0));
            }
        }
    }
    (phase, gain)
}

/// min over w of |1 + L(jw)|: the grid's minimum refined by a golden-section search
/// between its neighbours, and DC.
fn min_return_difference(l: &Tf, grid: &[f64]) -> f64 {
    let fs = |x: f64| (l.eval(Complex::new(0.0, x)) + 1.0).norm();
    let (k, mut smin) =
        grid.iter()
            .map(|w| fs(*w))
            .enumerate()
            .fold(
                (0, f64::INFINITY),
                |b, (i, v)| if v < b.1 { (i, v) } else { b },
            );
    let (mut a, mut b) = (
        grid[k.saturating_sub(1)].ln(),
        grid[(k + 1).min(grid.len() - 1)].ln(),
    );
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..200 {
        let c = b - g * (b - a);
        let d = a + g * (b - a);
        if fs(c.exp()) < fs(d.exp()) {
            b = d;
        } else {
            a = c;
        }
        if (b - a).abs() < 1e-14 {
            break;
        }
    }
    // f64::min ignores a NaN (0 / 0 at DC).
    smin = smin.min(fs((0.5 * (a + b)).exp())).min(fs(0.0));
    smin
}

/// The Nyquist criterion's numbers for L: open-loop poles in the right half plane (P) and
/// clockwise encirclements of -1 (N), on a contour moved right of the imaginary axis by far
/// less than any root's distance from it, indented around the poles on it.
fn nyquist(
    l: &Tf,
    roots_all: &[Complex<f64>],
    closed_loop_poles: &[Complex<f64>],
    grid: &[f64],
) -> Result<(usize, i64)> {
    let poles = l.poles()?;
    let scale = roots_all
        .iter()
        .chain(closed_loop_poles)
        .map(|r| r.norm())
        .fold(1.0f64, f64::max);
    // A root within 1e-9 of the scale from the imaginary axis is on it (an integrator's pole
    // comes out of the eigenvalue solver as +-1e-17): not counted in P, and the contour is
    // indented around it.
    let on_axis = |r: &Complex<f64>| r.re.abs() <= 1e-9 * scale;
    let rhp = poles.iter().filter(|p| p.re > 0.0 && !on_axis(p)).count();
    let off_axis = roots_all
        .iter()
        .chain(closed_loop_poles)
        .filter(|r| !on_axis(r))
        .map(|r| r.re.abs())
        .fold(scale, f64::min);
    let delta = (off_axis * 1e-3).min(1e-6 * scale);
    let mut ngrid = grid.to_vec();
    for p in poles.iter().filter(|p| on_axis(p) && p.im >= 0.0) {
        for j in -2..=8 {
            let d = delta * 10f64.powi(j);
            ngrid.push(p.im + d);
            if p.im - d > 0.0 {
                ngrid.push(p.im - d);
            }
        }
    }
    ngrid.sort_by(f64::total_cmp);
    ngrid.dedup();
    Ok((rhp, nyquist_encirclements(l, &ngrid, delta)))
}

/// Step-response metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct StepInfo {
    pub t: Vec<f64>,
    pub y: Vec<f64>,
    /// 10 % to 90 % of the final value, crossings interpolated between samples [s].
    pub rise_time: f64,
    /// Last time outside +-2 % of the final value, interpolated [s]; NaN when the response
    /// is still outside the band at the horizon (`settled` false).
    pub settling_time: f64,
    /// Peak above the final value [% of final].
    pub overshoot_pct: f64,
    /// Final value (the DC gain of the stable system).
    pub final_value: f64,
    /// 1 - final value (unit step, unity feedback reference).
    pub steady_state_error: f64,
    /// Sample period used [s]: a fiftieth of the fastest time constant (1 / max |pole|), or
    /// finer when the horizon asks for it.
    pub dt: f64,
    /// False when the response left the 2 % band after the horizon's last sample could tell.
    pub settled: bool,
}

/// Most samples of one step response (the resolution is then stated in `dt`).
pub const STEP_MAX_SAMPLES: usize = 2_000_000;

/// The exact (ZOH) samples of `g`'s unit-step response over `t_final` at a period fitted to
/// the fastest pole's `scale`: times, outputs and the period.
fn sampled_step(g: &Tf, t_final: f64, scale: f64) -> Result<(Vec<f64>, Vec<f64>, f64)> {
    let dt_fit = if scale > 0.0 { 0.02 / scale } else { t_final };
    let n = ((t_final / dt_fit).ceil() as usize).clamp(1000, STEP_MAX_SAMPLES);
    let dt = t_final / n as f64;
    let sys = g.to_ss()?;
    let (t, y) = if sys.a.nrows() == 0 {
        (
            (0..=n).map(|k| k as f64 * dt).collect::<Vec<_>>(),
            vec![sys.d[(0, 0)]; n + 1],
        )
    } else {
        let d = c2d(&sys, dt, Method::Zoh)?;
        let mut x = DMatrix::zeros(sys.a.nrows(), 1);
        let u = DMatrix::from_element(1, 1, 1.0);
        let mut t = Vec::with_capacity(n + 1);
        let mut y = Vec::with_capacity(n + 1);
        for k in 0..=n {
            t.push(k as f64 * dt);
            y.push((&d.c * &x + &d.d * &u)[(0, 0)]);
            x = &d.a * &x + &d.b * &u;
        }
        (t, y)
    };
    Ok((t, y, dt))
}

/// Rise time (10 to 90 %), settling time (2 % band) and whether the response `y` at `t`
/// (period `dt`) settled on the final value `fv`.
fn step_times(t: &[f64], y: &[f64], dt: f64, fv: f64) -> (f64, f64, bool) {
    let n = y.len() - 1;
    // The time between samples k-1 and k where y crosses `level`, linearly interpolated.
    let cross = |k: usize, level: f64| {
        let (y0, y1) = (y[k - 1], y[k]);
        if y1 == y0 {
            t[k]
        } else {
            t[k - 1] + dt * ((level - y0) / (y1 - y0)).clamp(0.0, 1.0)
        }
    };
    let first = |frac: f64| {
        let level = frac * fv;
        match (0..y.len()).find(|&k| (y[k] - level) * fv.signum() >= 0.0) {
            Some(0) => 0.0,
            Some(k) => cross(k, level),
            None => f64::NAN,
        }
    };
    let rise_time = first(0.9) - first(0.1);
    let band = 0.02 * fv.abs();
    let settled = (y[n] - fv).abs() <= band;
    let settling_time = if !settled {
        f64::NAN
    } else {
        match (0..y.len()).rev().find(|&k| (y[k] - fv).abs() > band) {
            None => 0.0,
            Some(k) => {
                // Leaves the band between k and k + 1: interpolate onto its edge.
                let edge = if y[k] > fv { fv + band } else { fv - band };
                let (y0, y1) = (y[k], y[k + 1]);
                t[k] + dt * ((edge - y0) / (y1 - y0)).clamp(0.0, 1.0)
            }
        }
    };
    (rise_time, settling_time, settled)
}

/// Unit-step response of a stable SISO system, sampled exactly (ZOH of a step) at a period
/// fitted to its time constants, over `t_final` [s] or, when None, ten of its slowest time
/// constants (1 / min |Re pole|). A system with a pole on or right of the imaginary axis is
/// refused: its response diverges or never settles, and its "metrics" would be the horizon's.
pub fn step(g: &Tf, t_final: Option<f64>) -> Result<StepInfo> {
    let poles = g.poles()?;
    let scale = poles.iter().map(|p| p.norm()).fold(0.0f64, f64::max);
    if let Some(p) = poles.iter().find(|p| p.re >= -1e-12 * scale.max(1.0)) {
        return Err(DesignError::Unstable {
            what: "the system".into(),
            eig: format!("{:.6}{:+.6}j", p.re, p.im),
            why: "its step response diverges or never settles; stabilise it first (e.g. close the loop: G / (1 + G))".into(),
        });
    }
    let slow = poles.iter().map(|p| -p.re).fold(f64::INFINITY, f64::min);
    let t_final = match t_final {
        Some(t) if t.is_finite() && t > 0.0 => t,
        Some(t) => {
            return Err(DesignError::Invalid(format!(
                "t_final: {t} s; give a positive, finite horizon or leave it out"
            )))
        }
        None if slow.is_finite() => 10.0 / slow,
        None => 1.0,
    };
    let (t, y, dt) = sampled_step(g, t_final, scale)?;
    let fv = g.eval(Complex::new(0.0, 0.0)).re;
    let (rise_time, settling_time, settled) = step_times(&t, &y, dt, fv);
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
        dt,
        settled,
        t,
        y,
    })
}
