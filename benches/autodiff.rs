//! Model evaluation with `f64`, with our `Dual<16>` and with `num_dual::DualSVec64<16>` on
//! the same generic 16-state model, and the cost of the Jacobian helpers.
//!
//! `cargo bench --bench autodiff`. The ratio dual / f64 is the price of a full 16-column
//! Jacobian in one pass; compare with the 32 model calls of central differences.

mod common;

use std::hint::black_box;

use common::{input, state, Kinematic16};
use criterion::{criterion_group, criterion_main, Criterion};
use fusekit::autodiff::{finite_difference, input_jacobian, jacobian, seed, state_jacobian};
use fusekit::model::rk4_step;
use fusekit::scalar::lift;
use fusekit::ProcessModel;
use nalgebra::SVector;

fn model_evaluation(c: &mut Criterion) {
    let model = Kinematic16::default();
    let (x, u) = (state(), input());
    let mut group = c.benchmark_group("model_eval_16");

    group.bench_function("f64", |b| {
        b.iter(|| model.derivative(black_box(&x), black_box(&u), 0.0))
    });

    let xd = seed(&x);
    let ud = lift::<fusekit::Dual<16>, 6>(&u);
    group.bench_function("fusekit_Dual16", |b| {
        b.iter(|| model.derivative(black_box(&xd), black_box(&ud), 0.0))
    });

    type Nd = num_dual::DualSVec64<16>;
    let xn: SVector<Nd, 16> = SVector::from_fn(|i, _| Nd::from_re(x[i]).derivative(i));
    let un: SVector<Nd, 6> = u.map(<Nd as fusekit::Scalar>::from_f64);
    group.bench_function("num_dual_DualSVec64_16", |b| {
        b.iter(|| model.derivative(black_box(&xn), black_box(&un), 0.0))
    });
    group.finish();
}

fn jacobians(c: &mut Criterion) {
    let model = Kinematic16::default();
    let (x, u) = (state(), input());
    let mut group = c.benchmark_group("jacobian_16");

    group.bench_function("state_jacobian_16x16", |b| {
        b.iter(|| state_jacobian(&model, black_box(&x), black_box(&u), 0.0))
    });
    group.bench_function("input_jacobian_16x6", |b| {
        b.iter(|| input_jacobian(&model, black_box(&x), black_box(&u), 0.0))
    });
    group.bench_function("finite_difference_16x16", |b| {
        b.iter(|| finite_difference(black_box(&x), |xp| model.derivative(xp, &u, 0.0)))
    });
    group.bench_function("rk4_step_jacobian_16x16", |b| {
        b.iter(|| {
            jacobian(black_box(&x), |xd| {
                rk4_step(&model, xd, &lift(black_box(&u)), 0.0, 0.01)
            })
        })
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = common::criterion();
    targets = model_evaluation, jacobians
}
criterion_main!(benches);
