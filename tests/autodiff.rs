//! Autodiff against analytic Jacobians, against finite differences (proptest), our `Dual<N>`
//! against `num_dual::DualSVec64<N>`, and the conformance suite — shown to pass on correct
//! models and to fail on broken ones.

use std::any::TypeId;

use fusekit::autodiff::{
    finite_difference, input_jacobian, jacobian, measurement_jacobian, state_jacobian,
};
use fusekit::manifold::{quat_exp, quat_mul};
use fusekit::testing::{
    check_measurement_model, check_process_model, check_state_space, ConformanceError, Tolerance,
};
use fusekit::{
    Dual, Euclidean, MeasurementModel, ProcessModel, QuaternionBlock, Scalar, StateSpace,
};
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3, Vector4};
use proptest::prelude::*;

use crate::common::{assert_close, seeded};

// ---------------------------------------------------------------------------------------
// Models with known derivatives
// ---------------------------------------------------------------------------------------

/// A damped, driven pendulum: x = [θ, θ̇], u = [torque].
struct Pendulum {
    g_over_l: f64,
    damping: f64,
    inv_inertia: f64,
}

impl ProcessModel<2, 1> for Pendulum {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, 2> {
        Vector2::new(
            x[1],
            -x[0].sin() * self.g_over_l - x[1] * self.damping + u[0] * self.inv_inertia,
        )
    }
}

impl Pendulum {
    fn analytic(&self, x: &Vector2<f64>) -> (Matrix2<f64>, SMatrix<f64, 2, 1>) {
        let fx = Matrix2::new(0.0, 1.0, -self.g_over_l * x[0].cos(), -self.damping);
        let fu = SMatrix::<f64, 2, 1>::new(0.0, self.inv_inertia);
        (fx, fu)
    }
}

/// A model touching every elementary function we rely on: sin, cos, tan, atan2, sqrt,
/// powi, exp, ln, products and quotients. x ∈ ℝ³, u ∈ ℝ².
struct Zoo;

impl ProcessModel<3, 2> for Zoo {
    fn derivative<S: Scalar>(&self, x: &SVector<S, 3>, u: &SVector<S, 2>, t: f64) -> SVector<S, 3> {
        let r = (x[0] * x[0] + x[1] * x[1] + 1.0).sqrt();
        Vector3::new(
            x[0].sin() * x[1].cos() + u[0] * (1.0 + t),
            x[2].tan() + x[0].atan2(x[1]),
            r * (-x[2]).exp() + (x[2] * x[2] + 1.0).ln() + x[1].powi(3) * u[1],
        )
    }
}

impl Zoo {
    fn analytic(
        &self,
        x: &Vector3<f64>,
        u: &Vector2<f64>,
        t: f64,
    ) -> (Matrix3<f64>, SMatrix<f64, 3, 2>) {
        let (x0, x1, x2) = (x[0], x[1], x[2]);
        let r = (x0 * x0 + x1 * x1 + 1.0).sqrt();
        let e = (-x2).exp();
        let q = x0 * x0 + x1 * x1;
        let fx = Matrix3::new(
            x0.cos() * x1.cos(),
            -x0.sin() * x1.sin(),
            0.0,
            x1 / q,
            -x0 / q,
            1.0 / (x2.cos() * x2.cos()),
            x0 / r * e,
            x1 / r * e + 3.0 * x1 * x1 * u[1],
            -r * e + 2.0 * x2 / (1.0 + x2 * x2),
        );
        let fu = SMatrix::<f64, 3, 2>::new(1.0 + t, 0.0, 0.0, 0.0, 0.0, x1.powi(3));
        (fx, fu)
    }
}

/// Attitude kinematics with damped rates: x = [q (scalar first), ω], u = angular
/// acceleration; q̇ = ½ q ⊗ [0, ω], ω̇ = u − kω.
struct QuatKinematics {
    k: f64,
}

impl ProcessModel<7, 3> for QuatKinematics {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 7>,
        u: &SVector<S, 3>,
        _t: f64,
    ) -> SVector<S, 7> {
        let q = Vector4::new(x[0], x[1], x[2], x[3]);
        let w = Vector4::new(S::zero(), x[4], x[5], x[6]);
        let qdot = quat_mul(&q, &w) * S::from_f64(0.5);
        let mut out = SVector::<S, 7>::zeros();
        for k in 0..4 {
            out[k] = qdot[k];
        }
        for k in 0..3 {
            out[4 + k] = u[k] - x[4 + k] * self.k;
        }
        out
    }
}

impl QuatKinematics {
    fn analytic(&self, x: &SVector<f64, 7>) -> (SMatrix<f64, 7, 7>, SMatrix<f64, 7, 3>) {
        let (q0, q1, q2, q3) = (x[0], x[1], x[2], x[3]);
        let (wx, wy, wz) = (x[4], x[5], x[6]);
        let mut fx = SMatrix::<f64, 7, 7>::zeros();
        // ∂(q ⊗ [0, ω])/∂q: the right-multiplication matrix of [0, ω].
        #[rustfmt::skip]
        let omega = SMatrix::<f64, 4, 4>::new(
            0.0, -wx, -wy, -wz,
            wx,  0.0,  wz, -wy,
            wy,  -wz, 0.0,  wx,
            wz,   wy, -wx, 0.0,
        ) * 0.5;
        // ∂(q ⊗ [0, ω])/∂ω = [−q_v ; q₀ I + [q_v]×].
        #[rustfmt::skip]
        let xi = SMatrix::<f64, 4, 3>::new(
            -q1, -q2, -q3,
             q0, -q3,  q2,
             q3,  q0, -q1,
            -q2,  q1,  q0,
        ) * 0.5;
        fx.fixed_view_mut::<4, 4>(0, 0).copy_from(&omega);
        fx.fixed_view_mut::<4, 3>(0, 4).copy_from(&xi);
        fx.fixed_view_mut::<3, 3>(4, 4)
            .copy_from(&(-Matrix3::identity() * self.k));
        let mut fu = SMatrix::<f64, 7, 3>::zeros();
        fu.fixed_view_mut::<3, 3>(4, 0)
            .copy_from(&Matrix3::identity());
        (fx, fu)
    }
}

/// Range, bearing and a synthetic third channel (powi, exp, ln) from x ∈ ℝ³.
struct RangeBearingPlus;

impl MeasurementModel<3, 3> for RangeBearingPlus {
    fn measure<S: Scalar>(&self, x: &SVector<S, 3>) -> SVector<S, 3> {
        Vector3::new(
            (x[0] * x[0] + x[1] * x[1]).sqrt(),
            x[1].atan2(x[0]),
            x[2].powi(2) * x[0].exp() + (x[1] + 3.0).ln(),
        )
    }

    fn noise(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::new(1.0, 1e-4, 0.1))
    }
}

impl RangeBearingPlus {
    fn analytic(&self, x: &Vector3<f64>) -> Matrix3<f64> {
        let (x0, x1, x2) = (x[0], x[1], x[2]);
        let r2 = x0 * x0 + x1 * x1;
        let r = r2.sqrt();
        Matrix3::new(
            x0 / r,
            x1 / r,
            0.0,
            -x1 / r2,
            x0 / r2,
            0.0,
            x2 * x2 * x0.exp(),
            1.0 / (x1 + 3.0),
            2.0 * x2 * x0.exp(),
        )
    }
}

fn unit_quat_state(rv: Vector3<f64>, w: Vector3<f64>) -> SVector<f64, 7> {
    let q = quat_exp(&rv);
    SVector::<f64, 7>::from_column_slice(&[q[0], q[1], q[2], q[3], w[0], w[1], w[2]])
}

// ---------------------------------------------------------------------------------------
// Autodiff = analytic, to 1e-12
// ---------------------------------------------------------------------------------------

#[test]
fn pendulum_jacobians_equal_analytic() {
    let m = Pendulum {
        g_over_l: 9.81 / 0.7,
        damping: 0.3,
        inv_inertia: 2.5,
    };
    for (th, om) in [(0.0, 0.0), (0.4, -1.2), (3.0, 2.0), (-2.2, 0.1)] {
        let x = Vector2::new(th, om);
        let u = SVector::<f64, 1>::new(0.7);
        let (fx, fu) = m.analytic(&x);
        assert_close(
            "pendulum df/dx",
            &state_jacobian(&m, &x, &u, 0.0),
            &fx,
            1e-12,
        );
        assert_close(
            "pendulum df/du",
            &input_jacobian(&m, &x, &u, 0.0),
            &fu,
            1e-12,
        );
    }
}

#[test]
fn elementary_function_model_jacobians_equal_analytic() {
    let points = [
        (Vector3::new(0.3, 1.1, -0.4), Vector2::new(0.5, -2.0), 0.0),
        (Vector3::new(-1.7, 0.2, 1.2), Vector2::new(-1.0, 0.3), 2.5),
        (Vector3::new(2.0, -3.0, 0.05), Vector2::new(4.0, 1.5), -1.0),
    ];
    for (x, u, t) in points {
        let (fx, fu) = Zoo.analytic(&x, &u, t);
        assert_close("zoo df/dx", &state_jacobian(&Zoo, &x, &u, t), &fx, 1e-12);
        assert_close("zoo df/du", &input_jacobian(&Zoo, &x, &u, t), &fu, 1e-12);
    }
}

#[test]
fn quaternion_kinematics_jacobians_equal_analytic() {
    let m = QuatKinematics { k: 0.2 };
    let points = [
        unit_quat_state(Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0)),
        unit_quat_state(Vector3::new(0.3, -0.2, 1.1), Vector3::new(0.5, -1.0, 2.0)),
        unit_quat_state(Vector3::new(-2.0, 0.7, 0.4), Vector3::new(-3.0, 0.2, 0.1)),
    ];
    let u = Vector3::new(0.1, -0.2, 0.3);
    for x in points {
        let (fx, fu) = m.analytic(&x);
        assert_close("quat df/dx", &state_jacobian(&m, &x, &u, 0.0), &fx, 1e-12);
        assert_close("quat df/du", &input_jacobian(&m, &x, &u, 0.0), &fu, 1e-12);
    }
}

#[test]
fn measurement_jacobian_equals_analytic() {
    for x in [
        Vector3::new(3.0, 4.0, 0.5),
        Vector3::new(-2.0, 0.5, -1.5),
        Vector3::new(-0.3, -2.0, 2.0),
    ] {
        assert_close(
            "dh/dx",
            &measurement_jacobian(&RangeBearingPlus, &x),
            &RangeBearingPlus.analytic(&x),
            1e-12,
        );
    }
}

#[test]
fn jacobian_value_equals_plain_evaluation() {
    let x = Vector3::new(0.3, 1.1, -0.4);
    let u = Vector2::new(0.5, -2.0);
    let (value, _) = jacobian(&x, |xd| Zoo.derivative(xd, &fusekit::scalar::lift(&u), 1.0));
    assert_eq!(value, Zoo.derivative(&x, &u, 1.0));
}

// ---------------------------------------------------------------------------------------
// Autodiff = finite differences on random points (proptest, fixed seed)
// ---------------------------------------------------------------------------------------

fn fd_tolerance(ad: f64, fd: f64) -> f64 {
    1e-6 + 1e-6 * ad.abs().max(fd.abs())
}

fn assert_matches_fd<const R: usize, const C: usize>(
    what: &str,
    ad: &SMatrix<f64, R, C>,
    fd: &SMatrix<f64, R, C>,
) -> Result<(), TestCaseError> {
    for r in 0..R {
        for c in 0..C {
            let (a, b) = (ad[(r, c)], fd[(r, c)]);
            prop_assert!(
                (a - b).abs() <= fd_tolerance(a, b),
                "{}[{},{}]: autodiff {:e} vs finite difference {:e}",
                what,
                r,
                c,
                a,
                b
            );
        }
    }
    Ok(())
}

/// The property tests' seed.
const PROPTEST_SEED: u64 = 0x5eed_f05e;

proptest! {
    #![proptest_config(seeded(PROPTEST_SEED, 128))]

    #[test]
    fn zoo_autodiff_matches_finite_differences(
        x0 in -2.0f64..2.0, x1 in 0.3f64..3.0, x2 in -1.2f64..1.2,
        u0 in -3.0f64..3.0, u1 in -3.0f64..3.0, t in -2.0f64..2.0,
    ) {
        let x = Vector3::new(x0, x1, x2);
        let u = Vector2::new(u0, u1);
        let fx = state_jacobian(&Zoo, &x, &u, t);
        let fx_fd = finite_difference(&x, |xp| Zoo.derivative(xp, &u, t));
        assert_matches_fd("df/dx", &fx, &fx_fd)?;
        let fu = input_jacobian(&Zoo, &x, &u, t);
        let fu_fd = finite_difference(&u, |up| Zoo.derivative(&x, up, t));
        assert_matches_fd("df/du", &fu, &fu_fd)?;
    }

    #[test]
    fn quaternion_autodiff_matches_finite_differences(
        r0 in -3.0f64..3.0, r1 in -3.0f64..3.0, r2 in -3.0f64..3.0,
        w0 in -5.0f64..5.0, w1 in -5.0f64..5.0, w2 in -5.0f64..5.0,
    ) {
        let m = QuatKinematics { k: 0.7 };
        let x = unit_quat_state(Vector3::new(r0, r1, r2), Vector3::new(w0, w1, w2));
        let u = Vector3::new(w2, w0, w1);
        let fx = state_jacobian(&m, &x, &u, 0.0);
        assert_matches_fd("df/dx", &fx, &finite_difference(&x, |xp| m.derivative(xp, &u, 0.0)))?;
        let fu = input_jacobian(&m, &x, &u, 0.0);
        assert_matches_fd("df/du", &fu, &finite_difference(&u, |up| m.derivative(&x, up, 0.0)))?;
        // And the analytic form holds everywhere, not only at the hand-picked points.
        let (fx_a, _) = m.analytic(&x);
        prop_assert!((fx - fx_a).amax() <= 1e-12 * (1.0 + fx_a.amax()));
    }

    #[test]
    fn measurement_autodiff_matches_finite_differences(
        x0 in -5.0f64..5.0, x1 in -2.5f64..5.0, x2 in -2.0f64..2.0,
    ) {
        let x = Vector3::new(x0, x1, x2);
        prop_assume!(x0.hypot(x1) > 0.5);
        let hx = measurement_jacobian(&RangeBearingPlus, &x);
        let hx_fd = finite_difference(&x, |xp| RangeBearingPlus.measure(xp));
        assert_matches_fd("dh/dx", &hx, &hx_fd)?;
    }

    #[test]
    fn rk4_step_jacobian_matches_finite_differences(
        th in -3.0f64..3.0, om in -3.0f64..3.0, tau in -1.0f64..1.0, dt in 0.001f64..0.2,
    ) {
        // Autodiff through a whole integrator step (what Transition::ExactStep uses).
        let m = Pendulum { g_over_l: 14.0, damping: 0.3, inv_inertia: 2.0 };
        let x = Vector2::new(th, om);
        let u = SVector::<f64, 1>::new(tau);
        let (_, phi) = jacobian(&x, |xd| {
            fusekit::model::rk4_step(&m, xd, &fusekit::scalar::lift(&u), 0.0, dt)
        });
        let phi_fd = finite_difference(&x, |xp| fusekit::model::rk4_step(&m, xp, &u, 0.0, dt));
        assert_matches_fd("dRK4/dx", &phi, &phi_fd)?;
    }
}

// ---------------------------------------------------------------------------------------
// Our Dual<N> against num_dual::DualSVec64<N>
// ---------------------------------------------------------------------------------------

/// Value and all `N` derivative lanes of every output, as plain arrays.
type Lanes<const M: usize, const N: usize> = [(f64, [f64; N]); M];

fn lanes_ours<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    f: impl Fn(&SVector<Dual<N>, N>) -> SVector<Dual<N>, M>,
) -> Lanes<M, N> {
    let y = f(&SVector::from_fn(|i, _| Dual::variable(x[i], i)));
    std::array::from_fn(|r| (y[r].re, y[r].eps))
}

fn lanes_num_dual<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    f: impl Fn(&SVector<num_dual::DualSVec64<N>, N>) -> SVector<num_dual::DualSVec64<N>, M>,
) -> Lanes<M, N> {
    let seeded = SVector::from_fn(|i, _| num_dual::DualSVec64::<N>::from_re(x[i]).derivative(i));
    let y = f(&seeded);
    std::array::from_fn(|r| {
        let eps = y[r]
            .eps
            .unwrap_generic(nalgebra::Const::<N>, nalgebra::Const::<1>);
        (y[r].re, std::array::from_fn(|c| eps[c]))
    })
}

/// Values and lanes agree to 1e-13 relative to the size of that output's entries (its
/// value and largest lane), so a lane that is zero in exact arithmetic may differ by
/// round-off in either implementation.
fn assert_lanes_agree<const M: usize, const N: usize>(
    what: &str,
    ours: &Lanes<M, N>,
    theirs: &Lanes<M, N>,
) {
    for r in 0..M {
        let (va, la) = ours[r];
        let (vb, lb) = theirs[r];
        let scale = la
            .iter()
            .chain(lb.iter())
            .chain([va, vb].iter())
            .fold(f64::MIN_POSITIVE, |m, v| m.max(v.abs()));
        assert!(
            (va - vb).abs() <= 1e-13 * scale,
            "{what} output {r}: value {va:e} vs num-dual {vb:e}"
        );
        for c in 0..N {
            assert!(
                (la[c] - lb[c]).abs() <= 1e-13 * scale,
                "{what} output {r} lane {c}: {:e} vs num-dual {:e}",
                la[c],
                lb[c]
            );
        }
    }
}

/// Every `Scalar` method in one generic map, to cross-check the two dual types.
fn everything<S: Scalar>(x: &SVector<S, 4>) -> SVector<S, 8> {
    let (s, c) = (x[0] * 0.5).sin_cos();
    SVector::<S, 8>::from_column_slice(&[
        s * c + x[1].tan() * x[2],
        x[0].atan2(x[1]) + (x[2] * 0.3).asin() - (x[3] * 0.2).acos(),
        x[2].atan() * x[3].sinh() + x[0].cosh() / (x[1] * x[1] + 1.0),
        x[0].tanh() + (x[1] * x[1] + 2.0).sqrt() * (x[2] * x[2] + 1.0).cbrt(),
        (x[3] * 0.5).exp() * (x[0] * x[0] + 0.5).ln() - (x[1] * x[1] + 1.0).log10(),
        x[0].powi(3) * x[1].powi(-2) + (x[2] * x[2] + 1.0).powf(1.7),
        x[3].abs() * x[0].recip() + x[1].hypot(x[2]),
        x[0].max(x[1]) * x[2].min(x[3]) - x[1] / x[3],
    ])
}

#[test]
fn dual_agrees_with_num_dual_on_every_function() {
    for x in [
        SVector::<f64, 4>::new(0.7, -1.3, 2.1, 0.4),
        SVector::<f64, 4>::new(-1.1, 2.0, -0.6, -2.5),
        SVector::<f64, 4>::new(2.5, 0.3, 1.0, 1.9),
    ] {
        assert_lanes_agree(
            "everything",
            &lanes_ours(&x, everything),
            &lanes_num_dual(&x, everything),
        );
    }
}

#[test]
fn dual_agrees_with_num_dual_on_models() {
    let m = QuatKinematics { k: 0.3 };
    let u = Vector3::new(0.2, -0.1, 0.4);
    let x = unit_quat_state(Vector3::new(0.4, -1.0, 0.3), Vector3::new(1.0, -2.0, 0.5));
    let lu = u.map(Scalar::from_f64);
    let lu_nd = u.map(<num_dual::DualSVec64<7> as Scalar>::from_f64);
    assert_lanes_agree(
        "quaternion kinematics",
        &lanes_ours(&x, |v| m.derivative(v, &lu, 0.0)),
        &lanes_num_dual(&x, |v| m.derivative(v, &lu_nd, 0.0)),
    );
    // A whole RK4 step: many chained operations.
    assert_lanes_agree(
        "rk4 step",
        &lanes_ours(&x, |v| fusekit::model::rk4_step(&m, v, &lu, 0.0, 0.05)),
        &lanes_num_dual(&x, |v| fusekit::model::rk4_step(&m, v, &lu_nd, 0.0, 0.05)),
    );
    let z = Vector3::new(1.5, -0.4, 0.8);
    assert_lanes_agree(
        "range bearing",
        &lanes_ours(&z, |v| RangeBearingPlus.measure(v)),
        &lanes_num_dual(&z, |v| RangeBearingPlus.measure(v)),
    );
}

proptest! {
    #![proptest_config(seeded(PROPTEST_SEED, 64))]

    #[test]
    fn dual_agrees_with_num_dual_on_random_points(
        a in -2.0f64..2.0, b in 0.2f64..2.0, c in -2.0f64..2.0, d in 0.5f64..3.0,
    ) {
        let x = SVector::<f64, 4>::new(a, b, c, d);
        assert_lanes_agree(
            "everything",
            &lanes_ours(&x, everything),
            &lanes_num_dual(&x, everything),
        );
    }
}

// ---------------------------------------------------------------------------------------
// The conformance suite passes on correct models ...
// ---------------------------------------------------------------------------------------

fn quat_samples() -> Vec<(SVector<f64, 7>, Vector3<f64>, f64)> {
    vec![
        (
            unit_quat_state(Vector3::new(0.3, -0.2, 1.1), Vector3::new(0.5, -1.0, 2.0)),
            Vector3::new(0.1, 0.2, -0.3),
            0.0,
        ),
        (
            unit_quat_state(Vector3::new(-2.0, 0.7, 0.4), Vector3::new(-3.0, 0.2, 0.1)),
            Vector3::new(1.0, -1.0, 0.0),
            1.0,
        ),
    ]
}

#[test]
fn conformance_suite_passes_correct_models() {
    let m = QuatKinematics { k: 0.2 };
    let report = check_process_model(&m, &quat_samples(), Tolerance::default()).unwrap();
    assert_eq!(report.samples, 2);
    assert!(report.worst_state_jacobian_error < 1e-8, "{report:?}");
    assert!(report.worst_input_jacobian_error < 1e-8, "{report:?}");

    let zoo_samples = [
        (Vector3::new(0.3, 1.1, -0.4), Vector2::new(0.5, -2.0), 0.0),
        (Vector3::new(-1.7, 0.2, 1.2), Vector2::new(-1.0, 0.3), 2.5),
    ];
    check_process_model(&Zoo, &zoo_samples, Tolerance::default()).unwrap();

    let z_samples = [Vector3::new(3.0, 4.0, 0.5), Vector3::new(-2.0, 0.5, -1.5)];
    let report =
        check_measurement_model(&RangeBearingPlus, &z_samples, Tolerance::default()).unwrap();
    assert_eq!(report.samples, 2);

    let sp = QuaternionBlock::<0, 7, 6>;
    let space_samples: Vec<(SVector<f64, 7>, SVector<f64, 6>)> = quat_samples()
        .into_iter()
        .map(|(x, _, _)| (x, SVector::<f64, 6>::new(0.1, -0.3, 0.2, 1.0, -2.0, 0.5)))
        .collect();
    let report = check_state_space(
        &sp,
        &space_samples,
        Tolerance {
            abs: 1e-12,
            rel: 0.0,
        },
    )
    .unwrap();
    assert_eq!(report.samples, space_samples.len());
    assert!(report.worst_law_error < 1e-12);
    check_state_space(
        &Euclidean,
        &[(Vector3::new(1.0, 2.0, 3.0), Vector3::new(-0.5, 0.1, 7.0))],
        Tolerance {
            abs: 1e-12,
            rel: 0.0,
        },
    )
    .unwrap();
}

// ---------------------------------------------------------------------------------------
// ... and rejects broken ones
// ---------------------------------------------------------------------------------------

/// A model that drops the derivative of one term: it computes `2·x₀` from the value part,
/// as a hand-written "fast path" that forgot the chain rule would. Values are right; ∂f/∂x
/// is not.
struct DetachedState;

impl ProcessModel<2, 1> for DetachedState {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, 2> {
        Vector2::new(S::from_f64(2.0 * x[0].re()) + x[1], x[1].sin() + u[0])
    }
}

/// The same mistake in the input path: ∂f/∂u is wrong.
struct DetachedInput;

impl ProcessModel<2, 1> for DetachedInput {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, 2> {
        Vector2::new(x[1], -x[0] + S::from_f64(u[0].re().powi(2)))
    }
}

/// A model whose f64 path and dual path compute different values.
struct TwoFaced;

fn is_f64<S: Scalar>() -> bool {
    TypeId::of::<S>() == TypeId::of::<f64>()
}

impl ProcessModel<2, 1> for TwoFaced {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, 2> {
        let bias = if is_f64::<S>() { 0.0 } else { 1e-3 };
        Vector2::new(x[1] + bias, -x[0] + u[0])
    }
}

/// A model that is not finite at the sample (√ of a negative number).
struct Undefined;

impl ProcessModel<2, 1> for Undefined {
    fn derivative<S: Scalar>(
        &self,
        x: &SVector<S, 2>,
        u: &SVector<S, 1>,
        _t: f64,
    ) -> SVector<S, 2> {
        Vector2::new(x[0].sqrt(), x[1] + u[0])
    }
}

/// A measurement model with a detached derivative.
struct DetachedMeasurement;

impl MeasurementModel<2, 1> for DetachedMeasurement {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        SVector::<S, 1>::new(x[0] + S::from_f64(x[1].re().sin()))
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(0.1)
    }
}

/// A measurement model whose f64 and dual paths disagree.
struct TwoFacedMeasurement;

impl MeasurementModel<2, 1> for TwoFacedMeasurement {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        let bias = if is_f64::<S>() { 0.0 } else { 0.5 };
        SVector::<S, 1>::new(x[0] + bias)
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(0.1)
    }
}

/// A measurement model with a NaN in R.
struct NanNoise;

impl MeasurementModel<2, 1> for NanNoise {
    fn measure<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 1> {
        SVector::<S, 1>::new(x[0])
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(f64::NAN)
    }
}

/// ⊟ off by a factor: `(x ⊞ δ) ⊟ x = 2δ`.
struct ScaledMinus;

impl StateSpace<2, 2> for ScaledMinus {
    fn plus<S: Scalar>(&self, x: &SVector<S, 2>, delta: &SVector<S, 2>) -> SVector<S, 2> {
        x + delta
    }
    fn minus<S: Scalar>(&self, y: &SVector<S, 2>, x: &SVector<S, 2>) -> SVector<S, 2> {
        (y - x) * S::from_f64(2.0)
    }
}

/// `x ⊞ 0 ≠ x`.
struct OffsetPlus;

impl StateSpace<2, 2> for OffsetPlus {
    fn plus<S: Scalar>(&self, x: &SVector<S, 2>, delta: &SVector<S, 2>) -> SVector<S, 2> {
        x + delta + SVector::<S, 2>::repeat(S::from_f64(1e-3))
    }
    fn minus<S: Scalar>(&self, y: &SVector<S, 2>, x: &SVector<S, 2>) -> SVector<S, 2> {
        y - x
    }
}

/// A quaternion chart whose ⊞ adds δθ to the vector part (not a group operation): the
/// round trip `(x ⊞ δ) ⊟ x = δ` fails for a finite δ.
struct NaiveQuaternion;

impl StateSpace<4, 3> for NaiveQuaternion {
    fn plus<S: Scalar>(&self, x: &SVector<S, 4>, delta: &SVector<S, 3>) -> SVector<S, 4> {
        let q = Vector4::new(x[0], x[1] + delta[0], x[2] + delta[1], x[3] + delta[2]);
        fusekit::manifold::quat_normalize(&q)
    }
    fn minus<S: Scalar>(&self, y: &SVector<S, 4>, x: &SVector<S, 4>) -> SVector<S, 3> {
        let qx = Vector4::new(x[0], x[1], x[2], x[3]);
        let qy = Vector4::new(y[0], y[1], y[2], y[3]);
        let d = quat_mul(&fusekit::manifold::quat_conj(&qx), &qy);
        fusekit::manifold::quat_log(&d)
    }
}

/// A state space whose ⊟ ignores the derivative (its value part is right): caught by the
/// autodiff identity `∂[(x ⊞ δ) ⊟ x]/∂δ = I`.
struct DetachedMinus;

impl StateSpace<2, 2> for DetachedMinus {
    fn plus<S: Scalar>(&self, x: &SVector<S, 2>, delta: &SVector<S, 2>) -> SVector<S, 2> {
        x + delta
    }
    fn minus<S: Scalar>(&self, y: &SVector<S, 2>, x: &SVector<S, 2>) -> SVector<S, 2> {
        (y - x).map(|v| S::from_f64(v.re()))
    }
}

fn two_samples() -> [(Vector2<f64>, SVector<f64, 1>, f64); 2] {
    [
        (Vector2::new(0.4, -1.0), SVector::<f64, 1>::new(0.5), 0.0),
        (Vector2::new(2.0, 0.3), SVector::<f64, 1>::new(-1.5), 1.0),
    ]
}

#[test]
fn conformance_rejects_detached_state_derivative() {
    match check_process_model(&DetachedState, &two_samples(), Tolerance::default()) {
        Err(ConformanceError::JacobianMismatch {
            what,
            row,
            col,
            autodiff,
            finite_difference,
            ..
        }) => {
            assert_eq!((what, row, col), ("df/dx", 0, 0));
            assert_eq!(autodiff, 0.0);
            assert!((finite_difference - 2.0).abs() < 1e-6);
        }
        other => panic!("expected a df/dx mismatch, got {other:?}"),
    }
}

#[test]
fn conformance_rejects_detached_input_derivative() {
    match check_process_model(&DetachedInput, &two_samples(), Tolerance::default()) {
        Err(ConformanceError::JacobianMismatch { what, row, col, .. }) => {
            assert_eq!((what, row, col), ("df/du", 1, 0));
        }
        other => panic!("expected a df/du mismatch, got {other:?}"),
    }
}

#[test]
fn conformance_rejects_two_faced_model() {
    match check_process_model(&TwoFaced, &two_samples(), Tolerance::default()) {
        Err(ConformanceError::ValueMismatch { sample, index, .. }) => {
            assert_eq!((sample, index), (0, 0));
        }
        other => panic!("expected a value mismatch, got {other:?}"),
    }
}

#[test]
fn conformance_rejects_non_finite_model() {
    let samples = [(Vector2::new(-1.0, 0.0), SVector::<f64, 1>::new(0.0), 0.0)];
    assert!(matches!(
        check_process_model(&Undefined, &samples, Tolerance::default()),
        Err(ConformanceError::NonFinite {
            sample: 0,
            index: 0,
            ..
        })
    ));
}

#[test]
fn conformance_rejects_broken_measurement_models() {
    let samples = [Vector2::new(0.3, 1.2)];
    assert!(matches!(
        check_measurement_model(&DetachedMeasurement, &samples, Tolerance::default()),
        Err(ConformanceError::JacobianMismatch {
            what: "dh/dx",
            row: 0,
            col: 1,
            ..
        })
    ));
    assert!(matches!(
        check_measurement_model(&TwoFacedMeasurement, &samples, Tolerance::default()),
        Err(ConformanceError::ValueMismatch { index: 0, .. })
    ));
    assert!(matches!(
        check_measurement_model(&NanNoise, &samples, Tolerance::default()),
        Err(ConformanceError::NonFinite { what: "R", .. })
    ));
}

#[test]
fn conformance_rejects_broken_state_spaces() {
    let samples = [(Vector2::new(1.0, -2.0), Vector2::new(0.1, 0.2))];
    assert!(matches!(
        check_state_space(
            &ScaledMinus,
            &samples,
            Tolerance {
                abs: 1e-12,
                rel: 0.0
            }
        ),
        Err(ConformanceError::ManifoldLaw {
            law: "(x ⊞ δ) ⊟ x = δ",
            ..
        })
    ));
    assert!(matches!(
        check_state_space(
            &OffsetPlus,
            &samples,
            Tolerance {
                abs: 1e-12,
                rel: 0.0
            }
        ),
        Err(ConformanceError::ManifoldLaw {
            law: "x ⊞ 0 = x",
            ..
        })
    ));
    assert!(matches!(
        check_state_space(
            &DetachedMinus,
            &samples,
            Tolerance {
                abs: 1e-12,
                rel: 0.0
            }
        ),
        Err(ConformanceError::ManifoldLaw {
            law: "∂[(x ⊞ δ) ⊟ x]/∂δ = I",
            ..
        })
    ));
    let q = quat_exp(&Vector3::new(0.3, -0.5, 0.2));
    let quat_samples = [(
        Vector4::new(q[0], q[1], q[2], q[3]),
        Vector3::new(0.4, 0.1, -0.3),
    )];
    assert!(matches!(
        check_state_space(
            &NaiveQuaternion,
            &quat_samples,
            Tolerance {
                abs: 1e-9,
                rel: 0.0
            }
        ),
        Err(ConformanceError::ManifoldLaw { .. })
    ));
}

#[test]
fn tight_tolerance_flags_finite_difference_noise() {
    // With a zero tolerance the suite must fail even on a correct model: the comparison
    // really is against an independent (finite-difference) computation.
    let strict = Tolerance { abs: 0.0, rel: 0.0 };
    assert!(matches!(
        check_process_model(
            &Zoo,
            &[(Vector3::new(0.3, 1.1, -0.4), Vector2::new(0.5, -2.0), 0.0)],
            strict
        ),
        Err(ConformanceError::JacobianMismatch { .. })
    ));
}
