//! Rotations (chapter section 1.2.2) in flightloop's conventions: NED inertial frame, Hamilton
//! quaternions scalar first, `q` maps body to inertial (`R_IB = R(q)`). See EQUATIONS.md.
//!
//! Quaternions are `[q0, qx, qy, qz]` arrays at the sample boundary and in this module; glam's
//! `DQuat` (stored x, y, z, w) is used for vector algebra where convenient.

use glam::{DMat3, DQuat, DVec3};

/// Euler angles closer than this to +-90 deg pitch are flagged as gimbal lock [rad].
pub const GIMBAL_MARGIN: f64 = 1e-6;

/// Errors of the Euler-angle conversions.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RotationError {
    #[error("pitch {theta_deg:.6} deg is at gimbal lock (+-90 deg): roll and yaw rates are undefined; use the quaternion kinematics (1.10)")]
    GimbalLock { theta_deg: f64 },
}

/// hat(u): the matrix with hat(u) v = u x v.
pub fn hat(u: DVec3) -> DMat3 {
    // Columns of [[0, -u3, u2], [u3, 0, -u1], [-u2, u1, 0]].
    DMat3::from_cols(
        DVec3::new(0.0, u.z, -u.y),
        DVec3::new(-u.z, 0.0, u.x),
        DVec3::new(u.y, -u.x, 0.0),
    )
}

/// Rotation by `theta` about the unit axis `v` (Rodrigues, (1.7)).
pub fn rodrigues(theta: f64, v: DVec3) -> DMat3 {
    let h = hat(v);
    DMat3::IDENTITY + h * theta.sin() + h * h * (1.0 - theta.cos()) // (1.7)
}

/// Quaternion (cos(theta/2), sin(theta/2) v) of a rotation by `theta` about unit `v` (1.8).
pub fn quat_from_axis_angle(theta: f64, v: DVec3) -> [f64; 4] {
    let (s, c) = (theta / 2.0).sin_cos();
    [c, s * v.x, s * v.y, s * v.z] // (1.8)
}

/// Hamilton product q1 * q2.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let (a0, av) = (a[0], DVec3::new(a[1], a[2], a[3]));
    let (b0, bv) = (b[0], DVec3::new(b[1], b[2], b[3]));
    let v = a0 * bv + b0 * av + av.cross(bv);
    [a0 * b0 - av.dot(bv), v.x, v.y, v.z]
}

/// Conjugate (the inverse of a unit quaternion).
pub fn quat_conj(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// q / |q|; the identity for a zero quaternion.
pub fn quat_normalize(q: [f64; 4]) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n > 0.0 && n.is_finite() {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    } else {
        [1.0, 0.0, 0.0, 0.0]
    }
}

/// Rotation matrix R(q) (body to inertial) of a unit quaternion (1.9).
pub fn quat_to_rot(q: [f64; 4]) -> DMat3 {
    let [q0, x, y, z] = q;
    // Rows of (1.9) in the Hamilton convention.
    DMat3::from_cols(
        DVec3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + q0 * z),
            2.0 * (x * z - q0 * y),
        ),
        DVec3::new(
            2.0 * (x * y - q0 * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + q0 * x),
        ),
        DVec3::new(
            2.0 * (x * z + q0 * y),
            2.0 * (y * z - q0 * x),
            1.0 - 2.0 * (x * x + y * y),
        ),
    )
}

/// To glam (x, y, z, w).
pub fn to_dquat(q: [f64; 4]) -> DQuat {
    DQuat::from_xyzw(q[1], q[2], q[3], q[0])
}

/// From glam (x, y, z, w).
pub fn from_dquat(q: DQuat) -> [f64; 4] {
    [q.w, q.x, q.y, q.z]
}

/// R_IB = Rz(psi) Ry(theta) Rx(phi) (1.13).
pub fn euler_to_rot(phi: f64, theta: f64, psi: f64) -> DMat3 {
    let (sph, cph) = phi.sin_cos();
    let (sth, cth) = theta.sin_cos();
    let (sps, cps) = psi.sin_cos();
    // (1.13), written by columns.
    DMat3::from_cols(
        DVec3::new(cth * cps, cth * sps, -sth),
        DVec3::new(
            sph * sth * cps - cph * sps,
            sph * sth * sps + cph * cps,
            sph * cth,
        ),
        DVec3::new(
            cph * sth * cps + sph * sps,
            cph * sth * sps - sph * cps,
            cph * cth,
        ),
    )
}

/// (phi, theta, psi) of R_IB: theta = -asin(R31), phi = atan2(R32, R33), psi = atan2(R21, R11).
pub fn rot_to_euler(r: DMat3) -> (f64, f64, f64) {
    // glam is column-major: R_ij = col(j)[i].
    let r31 = r.x_axis.z.clamp(-1.0, 1.0);
    let theta = -r31.asin();
    let phi = r.y_axis.z.atan2(r.z_axis.z);
    let psi = r.x_axis.y.atan2(r.x_axis.x);
    (phi, theta, psi)
}

/// Euler angles of a unit quaternion (1.14).
pub fn quat_to_euler(q: [f64; 4]) -> (f64, f64, f64) {
    let [q0, x, y, z] = q;
    let theta = -(2.0 * (x * z - q0 * y)).clamp(-1.0, 1.0).asin(); // (1.14)
    let phi = (2.0 * (y * z + q0 * x)).atan2(1.0 - 2.0 * (x * x + y * y));
    let psi = (2.0 * (x * y + q0 * z)).atan2(1.0 - 2.0 * (y * y + z * z));
    (phi, theta, psi)
}

/// Quaternion of Euler angles (1.15-1.18), with q0 >= 0 when the angles are in range.
pub fn euler_to_quat(phi: f64, theta: f64, psi: f64) -> [f64; 4] {
    let (sph, cph) = (phi / 2.0).sin_cos();
    let (sth, cth) = (theta / 2.0).sin_cos();
    let (sps, cps) = (psi / 2.0).sin_cos();
    [
        cph * cth * cps + sph * sth * sps, // (1.15)
        sph * cth * cps - cph * sth * sps, // (1.16)
        cph * sth * cps + sph * cth * sps, // (1.17)
        cph * cth * sps - sph * sth * cps, // (1.18)
    ]
}

/// q_dot = 1/2 q * (0, w_B) (1.10-1.12).
pub fn quat_derivative(q: [f64; 4], w: DVec3) -> [f64; 4] {
    let [q0, x, y, z] = q;
    let (p, qq, r) = (w.x, w.y, w.z);
    [
        -0.5 * (p * x + qq * y + r * z),
        0.5 * (p * q0 + r * y - qq * z),
        0.5 * (qq * q0 - r * x + p * z),
        0.5 * (r * q0 + qq * x - p * y),
    ]
}

/// Euler-angle rates from body rates (1.19); refuses gimbal lock.
pub fn euler_rates(phi: f64, theta: f64, w: DVec3) -> Result<DVec3, RotationError> {
    let cth = theta.cos();
    if cth.abs() < GIMBAL_MARGIN {
        return Err(RotationError::GimbalLock {
            theta_deg: theta.to_degrees(),
        });
    }
    let (sph, cph) = phi.sin_cos();
    let (p, q, r) = (w.x, w.y, w.z);
    Ok(DVec3::new(
        p + theta.tan() * (q * sph + r * cph), // (1.19)
        q * cph - r * sph,
        (q * sph + r * cph) / cth,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator for random attitudes.
    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64
    }

    fn close(a: DMat3, b: DMat3, tol: f64) -> bool {
        (a - b).to_cols_array().iter().all(|e| e.abs() < tol)
    }

    #[test]
    fn hat_is_the_cross_product() {
        let u = DVec3::new(1.0, -2.0, 3.0);
        let v = DVec3::new(0.5, 4.0, -1.0);
        assert!((hat(u) * v - u.cross(v)).length() < 1e-15);
    }

    #[test]
    fn rodrigues_quaternion_and_glam_agree() {
        let mut s = 7;
        for _ in 0..200 {
            let axis =
                DVec3::new(lcg(&mut s) - 0.5, lcg(&mut s) - 0.5, lcg(&mut s) - 0.5).normalize();
            let th = (lcg(&mut s) - 0.5) * 6.0;
            let r = rodrigues(th, axis);
            let q = quat_from_axis_angle(th, axis);
            assert!(close(r, quat_to_rot(q), 1e-12));
            assert!(close(r, DMat3::from_quat(to_dquat(q)), 1e-12));
            // tr(R) = 1 + 2 cos(theta).
            let tr = r.x_axis.x + r.y_axis.y + r.z_axis.z;
            assert!((tr - (1.0 + 2.0 * th.cos())).abs() < 1e-12);
        }
    }

    #[test]
    fn product_composes_rotations_and_q_minus_q_is_the_same() {
        let a = quat_from_axis_angle(0.7, DVec3::X);
        let b = quat_from_axis_angle(-1.1, DVec3::new(0.0, 0.6, 0.8));
        assert!(close(
            quat_to_rot(quat_mul(a, b)),
            quat_to_rot(a) * quat_to_rot(b),
            1e-12
        ));
        let neg = [-a[0], -a[1], -a[2], -a[3]];
        assert!(close(quat_to_rot(a), quat_to_rot(neg), 1e-15));
    }

    #[test]
    fn euler_quaternion_matrix_round_trips_including_near_gimbal_lock() {
        let mut s = 11;
        let mut cases: Vec<(f64, f64, f64)> = (0..500)
            .map(|_| {
                (
                    (lcg(&mut s) - 0.5) * 2.0 * 3.1,
                    (lcg(&mut s) - 0.5) * 3.1,
                    (lcg(&mut s) - 0.5) * 2.0 * 3.1,
                )
            })
            .collect();
        // Near gimbal lock: the matrix and quaternion still round-trip; Euler angles only up
        // to the roll/yaw trade-off, so compare matrices there.
        // Deliberately near pi/2, not at it.
        #[allow(clippy::approx_constant)]
        for th in [1.5707, -1.5707, 1.57079, -1.57079] {
            cases.push((0.3, th, -0.4));
        }
        for (phi, th, psi) in cases {
            let r = euler_to_rot(phi, th, psi);
            let q = euler_to_quat(phi, th, psi);
            assert!(close(r, quat_to_rot(q), 1e-12), "{phi} {th} {psi}");
            let (p2, t2, s2) = rot_to_euler(r);
            let (p3, t3, s3) = quat_to_euler(q);
            assert!(close(euler_to_rot(p2, t2, s2), r, 1e-7));
            assert!(close(euler_to_rot(p3, t3, s3), r, 1e-7));
            if (th.abs() - std::f64::consts::FRAC_PI_2).abs() > 1e-3 {
                for (a, b) in [
                    (p2, phi),
                    (t2, th),
                    (s2, psi),
                    (p3, phi),
                    (t3, th),
                    (s3, psi),
                ] {
                    assert!((a - b).abs() < 1e-9, "{a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn quaternion_and_euler_kinematics_agree() {
        // d/dt of the Euler angles of q(t) from (1.10) equals (1.19).
        let (phi, th, psi) = (0.3, -0.5, 2.0);
        let w = DVec3::new(0.4, -0.2, 0.9);
        let q = euler_to_quat(phi, th, psi);
        let dq = quat_derivative(q, w);
        let h = 1e-6;
        let qp = quat_normalize([
            q[0] + h * dq[0],
            q[1] + h * dq[1],
            q[2] + h * dq[2],
            q[3] + h * dq[3],
        ]);
        let qm = quat_normalize([
            q[0] - h * dq[0],
            q[1] - h * dq[1],
            q[2] - h * dq[2],
            q[3] - h * dq[3],
        ]);
        let (a1, b1, c1) = quat_to_euler(qp);
        let (a0, b0, c0) = quat_to_euler(qm);
        let num = DVec3::new(a1 - a0, b1 - b0, c1 - c0) / (2.0 * h);
        let rates = euler_rates(phi, th, w).unwrap();
        assert!((num - rates).length() < 1e-6, "{num} vs {rates}");
    }

    #[test]
    fn gimbal_lock_is_refused() {
        let e = euler_rates(0.0, std::f64::consts::FRAC_PI_2, DVec3::X).unwrap_err();
        assert!(e.to_string().contains("gimbal lock"));
    }
}
