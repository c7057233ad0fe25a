//! Linearisation of one step and of a measurement in an engine's chart, by autodiff.

use nalgebra::{SMatrix, SVector};

use crate::autodiff::{jacobian, seed};
use crate::backend::{sparse_sandwich, sparse_sandwich_into};
use crate::dual::Dual;
use crate::engine::{InputNoiseScaling, ProcessNoise};
use crate::manifold::{chart_jacobian, StateSpace};
use crate::model::{Propagator, Transition};
use crate::scalar::lift;

/// Φ (`K×K`) and `G = ∂x⁺/∂u` (`K×U`) of one step, in chart `C` around `x`, written into
/// `phi` and `g` (kilobyte matrices: returned by value they would be copied at every level).
///
/// Φ is the Jacobian of `δ ↦ map(x ⊞ δ) ⊟ map(x)` at `δ = 0`, where `map` is the
/// propagator's linearisation map; for the series transitions `map` is the Euler step, so
/// `Φ₁ = I + FΔT` and the higher-order series are formed from `A = Φ₁ − I = FΔT`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn step_jacobians<P, C, const N: usize, const K: usize, const U: usize>(
    propagator: &P,
    chart: &C,
    x: &SVector<f64, N>,
    u: &SVector<f64, U>,
    t: f64,
    dt: f64,
    phi: &mut SMatrix<f64, K, K>,
    g: &mut SMatrix<f64, K, U>,
) where
    P: Propagator<N, U>,
    C: StateSpace<N, K>,
{
    if C::EUCLIDEAN && K == N && euler_jacobians(propagator, x, u, t, dt, phi, g) {
        series_transition(propagator.transition(), phi);
        return;
    }
    let mut a = SMatrix::<f64, N, N>::zeros();
    let mut g_ambient = SMatrix::<f64, N, U>::zeros();
    if C::EUCLIDEAN && K == N {
        // Fast path, same bits: `x ⊞ δ` seeds `x` directly, and `⊟ center` subtracts a
        // constant (its derivative parts are zero), so Φ is the map's derivative parts.
        let seeded = SVector::<Dual<K>, N>::from_fn(|i, _| Dual::variable(x[i], i));
        let moved = propagator.linearization_map(&seeded, &lift(u), t, dt);
        *phi = SMatrix::<f64, K, K>::from_fn(|r, c| moved[r].eps[c]);
        *g = input_jacobian_in_chart(propagator, chart, x, u, t, dt);
    } else if euler_jacobians(propagator, x, u, t, dt, &mut a, &mut g_ambient) {
        // A manifold chart (the error-state EKF): the chain rule through the ambient
        // Jacobians of `f` alone, Φ₁ = T (I + A) E and G = T G_ambient, with
        // E = ∂(x ⊞ δ)/∂δ at x and T = ∂(y ⊟ x⁺)/∂y at the Euler point x⁺. The same
        // derivatives as seeding δ (or u) through ⊞, the Euler map and ⊟, at the cost of
        // the ambient passes through `f` and two small chart Jacobians.
        let center = propagator.linearization_map(x, u, t, dt);
        add_identity(&mut a);
        let moved = chart.ambient_of_tangent_right_product(x, &a);
        *phi = chart.tangent_of_ambient_left_product(&center, &moved);
        *g = chart.tangent_of_ambient_left_product(&center, &g_ambient);
    } else {
        let center = propagator.linearization_map(x, u, t, dt);
        *phi = jacobian(&SVector::<f64, K>::zeros(), |d| {
            let moved = propagator.linearization_map(&chart.plus(&lift(x), d), &lift(u), t, dt);
            chart.minus(&moved, &lift::<Dual<K>, N>(&center))
        })
        .1;
        *g = input_jacobian_in_chart(propagator, chart, x, u, t, dt);
    }
    match propagator.transition() {
        Transition::FirstOrder | Transition::ExactStep => {}
        series => {
            *phi -= SMatrix::<f64, K, K>::identity();
            series_transition(series, phi);
        }
    }
}

/// Φ from `A = Φ₁ − I`, in place (`FΔT` for the series transitions; the whole step's
/// Jacobian less the identity for [`Transition::ExactStep`]).
#[inline(always)]
fn series_transition<const K: usize>(transition: Transition, a: &mut SMatrix<f64, K, K>) {
    match transition {
        Transition::FirstOrder | Transition::ExactStep => add_identity(a),
        Transition::SecondOrder => {
            let half_square = *a * *a * 0.5;
            add_identity(a);
            *a += half_square;
        }
        Transition::Exponential => *a = expm(a),
    }
}

/// `M += I` (`m + I` would build the identity and a third matrix).
#[inline(always)]
fn add_identity<const K: usize>(m: &mut SMatrix<f64, K, K>) {
    for i in 0..K {
        m[(i, i)] += 1.0;
    }
}

/// `A = FΔT` and `G = (∂f/∂u)ΔT` in the ambient chart, into `a` and `g`, from the
/// propagator's [`Propagator::linearization_rate`]; `false` (and `a`, `g` not to be read)
/// when it has none. Two autodiff passes through `f` alone (the Euler map's `x +` and
/// `·ΔT` would otherwise ride along in every lane).
#[inline(always)]
fn euler_jacobians<P, const N: usize, const K: usize, const U: usize>(
    propagator: &P,
    x: &SVector<f64, N>,
    u: &SVector<f64, U>,
    t: f64,
    dt: f64,
    a: &mut SMatrix<f64, K, K>,
    g: &mut SMatrix<f64, K, U>,
) -> bool
where
    P: Propagator<N, U>,
{
    let seeded = SVector::<Dual<K>, N>::from_fn(|i, _| Dual::variable(x[i], i));
    // Borrowed, not moved out of the `Option`: a `Dual<K>` vector is kilobytes.
    let Some(rate) = &crate::backend::vectorized(
        K * K,
        #[inline(always)]
        || propagator.linearization_rate(&seeded, &lift(u), t),
    ) else {
        return false;
    };
    for (c, col) in a.column_iter_mut().enumerate() {
        for (v, r) in col.into_iter().zip(rate.iter()) {
            *v = r.eps[c] * dt;
        }
    }
    match euler_input_jacobian(propagator, x, u, t, dt) {
        Some(input) => {
            *g = input;
            true
        }
        None => false,
    }
}

/// `G = (∂f/∂u)ΔT` (ambient, `K = N` rows) from [`Propagator::linearization_rate`].
#[inline(always)]
fn euler_input_jacobian<P, const N: usize, const K: usize, const U: usize>(
    propagator: &P,
    x: &SVector<f64, N>,
    u: &SVector<f64, U>,
    t: f64,
    dt: f64,
) -> Option<SMatrix<f64, K, U>>
where
    P: Propagator<N, U>,
{
    let seeded = seed(u);
    let Some(rate) = &propagator.linearization_rate(&lift(x), &seeded, t) else {
        return None;
    };
    Some(SMatrix::<f64, K, U>::from_fn(|r, c| rate[r].eps[c] * dt))
}

/// `G = ∂x⁺/∂u` (`K×U`) of one step in chart `C` around `x` (what [`step_jacobians`]
/// returns as its second part, without Φ).
pub(crate) fn input_jacobian_in_chart<P, C, const N: usize, const K: usize, const U: usize>(
    propagator: &P,
    chart: &C,
    x: &SVector<f64, N>,
    u: &SVector<f64, U>,
    t: f64,
    dt: f64,
) -> SMatrix<f64, K, U>
where
    P: Propagator<N, U>,
    C: StateSpace<N, K>,
{
    if C::EUCLIDEAN && K == N {
        // Fast path, same bits (see `step_jacobians`).
        let seeded = seed(u);
        let moved = propagator.linearization_map(&lift(x), &seeded, t, dt);
        return SMatrix::<f64, K, U>::from_fn(|r, c| moved[r].eps[c]);
    }
    if let Some(g) = euler_input_jacobian::<P, N, N, U>(propagator, x, u, t, dt) {
        // The chain rule, as for Φ in `step_jacobians`: G = T (∂f/∂u)ΔT, T at x⁺.
        let center = propagator.linearization_map(x, u, t, dt);
        return chart.tangent_of_ambient_left_product(&center, &g);
    }
    let center = propagator.linearization_map(x, u, t, dt);
    jacobian(u, |ud| {
        let moved = propagator.linearization_map(&lift(x), ud, t, dt);
        chart.minus(&moved, &lift::<Dual<U>, N>(&center))
    })
    .1
}

/// A measurement linearised at `x` in chart `C`: its noise `R(x, t)`, the Jacobian
/// `H = ∂h(x ⊞ δ)/∂δ` at `δ = 0` and the residual `z ⊟ h(x)`, each checked finite (`z`
/// first, so that a bad measurement is named before anything is computed from it).
#[inline(always)]
#[allow(clippy::type_complexity)]
pub(crate) fn measurement_at<H, C, const N: usize, const K: usize, const M: usize>(
    model: &H,
    chart: &C,
    x: &SVector<f64, N>,
    t: f64,
    z: &SVector<f64, M>,
) -> crate::error::Result<(SMatrix<f64, M, M>, SMatrix<f64, M, K>, SVector<f64, M>)>
where
    H: crate::model::MeasurementModel<N, M>,
    C: StateSpace<N, K>,
{
    use crate::error::check_finite;
    check_finite("measurement z", z.as_slice())?;
    let r = model.noise_at(x, t);
    check_finite("measurement noise R", r.as_slice())?;
    let (zhat, h) = jacobian(&SVector::<f64, K>::zeros(), |d| {
        model.measure(&chart.plus(&lift::<Dual<K>, N>(x), d))
    });
    check_finite("predicted measurement", zhat.as_slice())?;
    let nu = model.residual(z, &zhat);
    check_finite("innovation", nu.as_slice())?;
    Ok((r, h, nu))
}

/// The process noise of one step in chart `C` (size `K`), given `G` of the step, written
/// into `q` (every entry).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn process_noise<Sp, C, const N: usize, const K: usize, const D: usize, const U: usize>(
    noise: &ProcessNoise<U, D>,
    input_now: Option<&SMatrix<f64, U, U>>,
    space: &Sp,
    chart: &C,
    x: &SVector<f64, N>,
    g: &SMatrix<f64, K, U>,
    dt: f64,
    q: &mut SMatrix<f64, K, K>,
) where
    Sp: StateSpace<N, D>,
    C: StateSpace<N, K>,
{
    // The model's W_u(x, t) where it has one, else the fixed W_u.
    let input = input_now.or(noise.input.as_ref());
    match input {
        Some(w) => sparse_sandwich_into(g, w, q),
        None => q.fill(0.0),
    }
    if input.is_some() && noise.scaling == InputNoiseScaling::Dt {
        *q /= dt;
    }
    if noise.additive_density.is_some() || noise.per_step.is_some() {
        let l: SMatrix<f64, K, D> = chart_jacobian(space, chart, x);
        if let Some(qc) = &noise.additive_density {
            *q += sparse_sandwich(&l, qc) * dt;
        }
        if let Some(qd) = &noise.per_step {
            *q += sparse_sandwich(&l, qd);
        }
    }
}

/// Matrix exponential by scaling and squaring of a Taylor series.
///
/// `A = FΔT` is small in filtering, so few squarings are needed; the series is summed to
/// 16 terms after scaling to `‖A‖∞ ≤ ½`, which leaves a truncation error below 1e-19.
/// (nalgebra's `exp` needs dimension bounds that generic const sizes cannot state.)
pub(crate) fn expm<const K: usize>(a: &SMatrix<f64, K, K>) -> SMatrix<f64, K, K> {
    let norm = a.row_iter().map(|r| r.abs().sum()).fold(0.0, f64::max);
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let scaled = a / 2f64.powi(squarings);
    let mut term = SMatrix::<f64, K, K>::identity();
    let mut sum = term;
    for k in 1..=16 {
        term = term * scaled / k as f64;
        sum += term;
    }
    for _ in 0..squarings {
        sum = sum * sum;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A body spinning at a state-dependent rate, with a drifting scalar either side of
    /// its quaternion: `QuaternionBlock<1, 6, 5>`.
    struct Spinner;
    impl crate::model::ProcessModel<6, 2> for Spinner {
        fn derivative<S: crate::Scalar>(
            &self,
            x: &SVector<S, 6>,
            u: &SVector<S, 2>,
            _t: f64,
        ) -> SVector<S, 6> {
            let q = nalgebra::Vector4::new(x[1], x[2], x[3], x[4]);
            let w = nalgebra::Vector3::new(u[0] - x[5], x[0].sin(), u[1] * x[0]);
            let dq = crate::manifold::quat_mul_pure(&q, &w);
            SVector::<S, 6>::from_column_slice(&[
                x[5] * x[2] + u[0],
                dq[0] * 0.5,
                dq[1] * 0.5,
                dq[2] * 0.5,
                dq[3] * 0.5,
                x[0].cos() - u[1],
            ])
        }
    }

    /// The chain rule of the manifold-chart path equals seeding `δ` through `⊞`, the
    /// Euler map and `⊟` (the general path), for Φ and G, for each series transition.
    #[test]
    fn chart_chain_rule_equals_the_direct_jacobian() {
        use crate::manifold::{quat_exp, QuaternionBlock};
        use crate::model::Continuous;
        let chart = QuaternionBlock::<1, 6, 5>;
        let q = quat_exp(&nalgebra::Vector3::new(0.3, -0.8, 1.1));
        let x = SVector::<f64, 6>::from_column_slice(&[0.7, q[0], q[1], q[2], q[3], -0.4]);
        let u = SVector::<f64, 2>::new(0.25, -1.5);
        let (t, dt) = (0.0, 0.05);
        for transition in [
            Transition::FirstOrder,
            Transition::SecondOrder,
            Transition::Exponential,
        ] {
            let propagator = Continuous {
                transition,
                ..Continuous::new(Spinner)
            };
            let (mut phi, mut g) = (SMatrix::<f64, 5, 5>::zeros(), SMatrix::<f64, 5, 2>::zeros());
            step_jacobians(&propagator, &chart, &x, &u, t, dt, &mut phi, &mut g);
            let center = propagator.linearization_map(&x, &u, t, dt);
            let phi1 = jacobian(&SVector::<f64, 5>::zeros(), |d| {
                let moved =
                    propagator.linearization_map(&chart.plus(&lift(&x), d), &lift(&u), t, dt);
                chart.minus(&moved, &lift::<Dual<5>, 6>(&center))
            })
            .1;
            let mut want_phi = phi1 - SMatrix::<f64, 5, 5>::identity();
            series_transition(transition, &mut want_phi);
            let want_g = jacobian(&u, |ud| {
                let moved = propagator.linearization_map(&lift(&x), ud, t, dt);
                chart.minus(&moved, &lift::<Dual<2>, 6>(&center))
            })
            .1;
            assert!(
                (phi - want_phi).amax() < 1e-14,
                "{transition:?}: Φ {phi} vs {want_phi}"
            );
            assert!(
                (g - want_g).amax() < 1e-15,
                "{transition:?}: G {g} vs {want_g}"
            );
            let g_alone: SMatrix<f64, 5, 2> =
                input_jacobian_in_chart(&propagator, &chart, &x, &u, t, dt);
            assert!((g_alone - want_g).amax() < 1e-15, "{g_alone} vs {want_g}");
            assert!(
                (phi - SMatrix::<f64, 5, 5>::identity()).amax() > 1e-3,
                "a non-trivial Φ"
            );
        }
    }

    #[test]
    fn expm_of_rotation_generator() {
        // exp([[0, -θ], [θ, 0]]) is the rotation by θ.
        let theta = 2.5_f64;
        let a = SMatrix::<f64, 2, 2>::new(0.0, -theta, theta, 0.0);
        let e = expm(&a);
        let want = SMatrix::<f64, 2, 2>::new(theta.cos(), -theta.sin(), theta.sin(), theta.cos());
        assert!((e - want).amax() < 1e-13, "{e}");
    }
}
