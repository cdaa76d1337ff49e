//! The point-mass model for path planning (1.53-1.59): position, speed VT, flight-path angle
//! gamma and heading psi driven by thrust T, bank phi and lift coefficient C_L, with
//! L = Qbar S C_L and D = Qbar S (C_D0 + K C_L^2). NED: z is down, so z' = -VT sin(gamma).

use serde::{Deserialize, Serialize};

/// Parameters of the point-mass model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointMassParams {
    pub m: f64,
    pub g: f64,
    pub rho: f64,
    pub s: f64,
    pub c_d0: f64,
    /// Induced-drag factor K.
    pub k: f64,
}

/// State (x north, y east, z down, VT, gamma, psi).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PointMass {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub vt: f64,
    pub gamma: f64,
    pub psi: f64,
}

/// Time derivative for thrust `t` [N], bank `phi` [rad] and lift coefficient `c_l`.
pub fn derivative(p: &PointMassParams, s: &PointMass, t: f64, phi: f64, c_l: f64) -> PointMass {
    let qbar = 0.5 * p.rho * s.vt * s.vt;
    let lift = qbar * p.s * c_l;
    let drag = qbar * p.s * (p.c_d0 + p.k * c_l * c_l);
    let (sg, cg) = s.gamma.sin_cos();
    PointMass {
        x: s.vt * cg * s.psi.cos(),                                // (1.53)
        y: s.vt * cg * s.psi.sin(),                                // (1.54)
        z: -s.vt * sg,                                             // (1.55)
        vt: (t - drag - p.m * p.g * sg) / p.m,                     // (1.56)
        gamma: (lift * phi.cos() - p.m * p.g * cg) / (p.m * s.vt), // (1.57)
        psi: lift * phi.sin() / (p.m * s.vt * cg),                 // (1.58)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_coordinated_level_turn_keeps_gamma_and_turns_at_g_tan_phi_over_v() {
        let p = PointMassParams {
            m: 11.0,
            g: 9.81,
            rho: 1.2682,
            s: 0.55,
            c_d0: 0.03,
            k: 0.05,
        };
        let (vt, phi): (f64, f64) = (25.0, 0.3);
        let qbar = 0.5 * p.rho * vt * vt;
        // Lift that holds the weight in the bank: L cos(phi) = m g (1.110).
        let c_l = p.m * p.g / (phi.cos() * qbar * p.s);
        let drag = qbar * p.s * (p.c_d0 + p.k * c_l * c_l);
        let s = PointMass {
            vt,
            ..Default::default()
        };
        let d = derivative(&p, &s, drag, phi, c_l);
        assert!(d.vt.abs() < 1e-12 && d.gamma.abs() < 1e-12 && d.z.abs() < 1e-12);
        assert!((d.psi - p.g * phi.tan() / vt).abs() < 1e-12);
        assert!((d.x - vt).abs() < 1e-12);
    }
}
