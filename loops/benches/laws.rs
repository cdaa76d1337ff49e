//! Per-step cost of each control law: attitude, velocity, position, L1, and the estimator's
//! attitude filter and Kalman prediction / update.

use criterion::{criterion_group, criterion_main, Criterion};
use flightloop_loops::laws::attitude::{Attitude, AttitudeLaw};
use flightloop_loops::laws::estimator::{AttitudeFilter, NavFilter};
use flightloop_loops::laws::l1::L1;
use flightloop_loops::laws::position::Position;
use flightloop_loops::laws::velocity::{Velocity, VelocityGains};
use glam::{DQuat, DVec2, DVec3};
use std::hint::black_box;

/// The quadrotor's cascade: attitude, velocity, position.
fn cascade(c: &mut Criterion) {
    let att = Attitude {
        law: AttitudeLaw::Angle,
        kp: DVec3::splat(144.0),
        kd: DVec3::splat(19.2),
        max_accel: DVec3::splat(60.0),
    };
    let (qa, qd) = (DQuat::from_rotation_x(0.1), DQuat::from_rotation_z(0.3));
    c.bench_function("attitude law step", |b| {
        b.iter(|| {
            att.step(
                black_box(qa),
                black_box(qd),
                black_box(DVec3::X),
                DVec3::ZERO,
            )
        })
    });
    let mut vel = Velocity::new(
        VelocityGains {
            kp_xy: 2.0,
            kp_z: 3.0,
            ki_xy: 0.6,
            ki_z: 0.8,
            i_limit: 5.0,
            tilt_max: 0.5,
            accel_z_max: 4.0,
        },
        2.06,
        9.81,
    );
    c.bench_function("velocity law step", |b| {
        b.iter(|| {
            vel.step(
                black_box(DVec3::new(1.0, 0.5, 0.0)),
                black_box(DVec3::ZERO),
                0.3,
                0.01,
            )
        })
    });
    let mut pos = Position::new(
        0.8,
        3.0,
        1.5,
        0.4,
        &[DVec3::new(10.0, 0.0, -10.0), DVec3::new(10.0, 10.0, -15.0)],
    )
    .unwrap();
    c.bench_function("position law step", |b| {
        b.iter(|| pos.step(black_box(DVec3::new(1.0, 2.0, -10.0))))
    });
}

/// The fixed-wing's L1 guidance and the estimator's filters.
fn guidance_and_estimation(c: &mut Criterion) {
    let l1 = L1 {
        l1: 60.0,
        k: 2.0,
        bank_max: 0.35,
        g: 9.81,
    };
    c.bench_function("L1 on a circle (reference point + command)", |b| {
        b.iter(|| {
            let p = black_box(DVec2::new(310.0, 5.0));
            let r = l1.circle_point(p, DVec2::ZERO, 300.0, true);
            l1.to_point(p, DVec2::new(0.0, 25.0), r)
        })
    });
    let mut af = AttitudeFilter::new(2.0, 0.5, 1.047);
    c.bench_function("attitude filter step", |b| {
        b.iter(|| {
            af.step(
                black_box(DVec3::new(0.01, 0.0, 0.0)),
                DVec3::new(0.0, 0.0, -9.81),
                DVec3::new(0.5, 0.0, 0.866),
                0.002,
            )
        })
    });
    let l = NavFilter::design(0.1, 0.5, 0.3, 0.05).unwrap();
    let mut nf = NavFilter::new(l, DVec3::ZERO);
    c.bench_function("Kalman predict + update", |b| {
        b.iter(|| {
            nf.predict(black_box(DVec3::new(0.1, 0.0, 0.0)), 0.002);
            nf.correct(black_box(DVec3::new(0.1, 0.0, 0.0)), DVec3::ZERO, 50);
        })
    });
}

criterion_group!(benches, cascade, guidance_and_estimation);
criterion_main!(benches);
