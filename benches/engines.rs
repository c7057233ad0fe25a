//! One predict (RK4 + autodiff Φ and G + Q + ΦPΦᵀ) and one 3-dim update of the EKF
//! (16×16 covariance) and of the error-state EKF (15×15) on the 16-state test model.
//!
//! `cargo bench --bench engines`. Each iteration works on a fresh clone of the same filter
//! (the clone is not timed), so every sample measures the same step.

mod common;

use std::hint::black_box;

use common::{input, input_variance, state, tangent_sigma, Antenna, Kinematic16};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use fusekit::{Continuous, Euclidean, Filter, Kalman, ProcessNoise, QuaternionBlock};
use nalgebra::{SMatrix, SVector, Vector3};

const DT: f64 = 0.01;

fn antenna() -> Antenna {
    Antenna {
        lever: Vector3::new(0.5, -0.1, -0.3),
        sigma: 1.5,
    }
}

/// A measurement near the prediction (so the update is an ordinary, accepted one).
fn measurement() -> Vector3<f64> {
    let x = state();
    Vector3::new(x[0] + 1.0, x[1] - 0.5, x[2] + 0.8)
}

fn ekf(c: &mut Criterion) {
    let sigma = tangent_sigma();
    // The EKF's ambient 16×16 covariance: the quaternion block gets a small variance.
    let mut diag = SVector::<f64, 16>::zeros();
    for i in 0..16 {
        diag[i] = match i {
            0..=5 => sigma[i].powi(2),
            6..=9 => 1e-4,
            _ => sigma[i - 1].powi(2),
        };
    }
    let filter = Kalman::ekf(
        Continuous::new(Kinematic16::default()),
        Euclidean,
        state(),
        SMatrix::from_diagonal(&diag),
        ProcessNoise::from_inputs(input_variance()),
        0.0,
    )
    .unwrap();
    let (u, z, sensor) = (input(), measurement(), antenna());
    let mut group = c.benchmark_group("ekf_16");
    group.bench_function("predict_rk4", |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.predict(black_box(&u), DT).unwrap(),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("update_3", |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.update(&sensor, black_box(&z)).unwrap(),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

fn eskf(c: &mut Criterion) {
    let sigma = tangent_sigma();
    let filter = Kalman::eskf(
        Continuous::new(Kinematic16::default()),
        QuaternionBlock::<6, 16, 15>,
        state(),
        SMatrix::<f64, 15, 15>::from_diagonal(&sigma.map(|s| s * s)),
        ProcessNoise::from_inputs(input_variance()),
        0.0,
    )
    .unwrap();
    let (u, z, sensor) = (input(), measurement(), antenna());
    let mut group = c.benchmark_group("eskf_16");
    group.bench_function("predict_rk4", |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.predict(black_box(&u), DT).unwrap(),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("update_3", |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.update(&sensor, black_box(&z)).unwrap(),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = common::criterion();
    targets = ekf, eskf
}
criterion_main!(benches);
