//! State spaces with a manifold structure: `x ⊞ δ` and `y ⊟ x`.
//!
//! A state lives in an ambient vector of size `N`; corrections and errors live in a tangent
//! space of size `D`. Euclidean states have `D = N`, `⊞ = +`, `⊟ = −`. A unit quaternion
//! block of four ambient elements has a three-element tangent (a rotation vector). Both
//! operations are generic over the scalar so that engines differentiate through them:
//! error-state Jacobians come from autodiff through `⊞`, never by hand.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector4};

use crate::autodiff::jacobian;
use crate::backend::{sparse_left_product, sparse_right_product, sparse_sandwich, symmetrize};
use crate::dual::Dual;
use crate::scalar::lift;

use crate::scalar::Scalar;

/// A state space: how to apply a tangent correction and how to take a difference.
///
/// Laws (checked by [`crate::testing::check_state_space`]):
/// `x ⊞ 0 = x`, `(x ⊞ δ) ⊟ x = δ` for small `δ`, `x ⊞ (y ⊟ x) = y`.
pub trait StateSpace<const N: usize, const D: usize> {
    /// True when `⊞` is plain addition (lets engines skip needless work).
    const EUCLIDEAN: bool = false;

    /// `x ⊞ delta`.
    fn plus<S: Scalar>(&self, x: &SVector<S, N>, delta: &SVector<S, D>) -> SVector<S, N>;

    /// `y ⊟ x`: the tangent vector that takes `x` to `y`.
    fn minus<S: Scalar>(&self, y: &SVector<S, N>, x: &SVector<S, N>) -> SVector<S, D>;

    /// Projects a state back onto the manifold (e.g. renormalises a quaternion).
    fn normalize(&self, _x: &mut SVector<f64, N>) {}

    /// `∂[(x + ε) ⊟ x]/∂ε` at `ε = 0` (`D×N`): how an ambient perturbation reads in the
    /// tangent space, i.e. [`chart_jacobian`] from [`Euclidean`] to this space. Autodiff
    /// through `⊟` with `N` lanes; a space may use fewer (same bits).
    fn tangent_of_ambient(&self, x: &SVector<f64, N>) -> SMatrix<f64, D, N> {
        chart_jacobian(&Euclidean, self, x)
    }

    /// `∂(x ⊞ δ)/∂δ` at `δ = 0` (`N×D`): how a tangent perturbation moves the ambient
    /// coordinates, i.e. [`chart_jacobian`] from this space to [`Euclidean`]. Autodiff
    /// through `⊞` with `D` lanes; a space may use fewer (same bits).
    fn ambient_of_tangent(&self, x: &SVector<f64, N>) -> SMatrix<f64, N, D> {
        chart_jacobian(self, &Euclidean, x)
    }

    /// `J M` (`D×C`) with `J` = [`StateSpace::tangent_of_ambient`] at `x`: ambient
    /// columns read in the tangent space. A space may use its structure (same values).
    fn tangent_of_ambient_left_product<const C: usize>(
        &self,
        x: &SVector<f64, N>,
        m: &SMatrix<f64, N, C>,
    ) -> SMatrix<f64, D, C> {
        sparse_left_product(&self.tangent_of_ambient(x), m)
    }

    /// `M E` (`R×D`) with `E` = [`StateSpace::ambient_of_tangent`] at `x`: a map of
    /// ambient vectors applied to tangent perturbations. A space may use its structure
    /// (same values).
    fn ambient_of_tangent_right_product<const R: usize>(
        &self,
        x: &SVector<f64, N>,
        m: &SMatrix<f64, R, N>,
    ) -> SMatrix<f64, R, D> {
        sparse_right_product(m, &self.ambient_of_tangent(x))
    }

    /// A symmetric ambient covariance `P` (`N×N`) read in the tangent space at `x`:
    /// `J P Jᵀ` with `J` = [`StateSpace::tangent_of_ambient`], symmetrised. A space may
    /// use its structure (same values up to round-off).
    fn tangent_covariance(
        &self,
        x: &SVector<f64, N>,
        p: &SMatrix<f64, N, N>,
    ) -> SMatrix<f64, D, D> {
        symmetrize(&sparse_sandwich(&self.tangent_of_ambient(x), p))
    }

    /// The weighted mean `μ` of `points` (weights summing to 1) from `start`, with the
    /// deviations `χᵢ ⊟ μ` written to `deviations` (one per point):
    /// [`karcher_mean_within`] at `relative`. A space may use its structure (the same
    /// mean within the tolerance).
    fn mean_and_deviations(
        &self,
        points: &[SVector<f64, N>],
        weights: &[f64],
        start: &SVector<f64, N>,
        relative: f64,
        deviations: &mut [SVector<f64, D>],
    ) -> SVector<f64, N> {
        karcher_mean_within(self, points, weights, *start, relative, Some(deviations))
    }
}

/// The Euclidean space ℝᴺ.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Euclidean;

impl<const N: usize> StateSpace<N, N> for Euclidean {
    const EUCLIDEAN: bool = true;

    fn plus<S: Scalar>(&self, x: &SVector<S, N>, delta: &SVector<S, N>) -> SVector<S, N> {
        x + delta
    }

    fn minus<S: Scalar>(&self, y: &SVector<S, N>, x: &SVector<S, N>) -> SVector<S, N> {
        y - x
    }
}

/// A Euclidean state of `N` elements with one unit quaternion (Hamilton, scalar first) at
/// ambient index `AT..AT + 4`. The tangent has `D = N − 1` elements: the ambient ones before
/// the quaternion, a rotation vector `δθ` at `AT..AT + 3`, then the rest. (`N` and `D` are
/// parameters so that engines can infer them; a mismatch fails to compile.)
///
/// The perturbation is local (right): `q ⊞ δθ = q ⊗ Exp(δθ)`, so `δθ` is an attitude error in
/// the frame the quaternion rotates *from* (body axes for a body→navigation quaternion).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QuaternionBlock<const AT: usize, const N: usize, const D: usize>;

impl<const AT: usize, const N: usize, const D: usize> QuaternionBlock<AT, N, D> {
    /// `Jq = ∂[(q + ε) ⊟ q]/∂ε` (3×4) at `x`'s quaternion: autodiff with four lanes through
    /// the quaternion's `⊟` alone.
    #[inline(always)]
    fn rotation_of_quaternion(&self, x: &SVector<f64, N>) -> SMatrix<f64, 3, 4> {
        let q = Vector4::new(x[AT], x[AT + 1], x[AT + 2], x[AT + 3]);
        let base = lift::<Dual<4>, 4>(&q);
        let moved = Vector4::from_fn(|k, _| Dual::variable(q[k], k));
        let d = QuaternionBlock::<0, 4, 3>.minus(&moved, &base);
        SMatrix::from_fn(|r, k| d[r].eps[k])
    }

    /// `Eq = ∂(q ⊞ δ)/∂δ` (4×3) at `δ = 0`: three lanes through the quaternion's `⊞`.
    #[inline(always)]
    fn quaternion_of_rotation(&self, x: &SVector<f64, N>) -> SMatrix<f64, 4, 3> {
        let q = Vector4::new(x[AT], x[AT + 1], x[AT + 2], x[AT + 3]);
        let delta = Vector3::from_fn(|k, _| Dual::<3>::variable(0.0, k));
        let moved = QuaternionBlock::<0, 4, 3>.plus(&lift(&q), &delta);
        SMatrix::from_fn(|r, k| moved[r].eps[k])
    }
}

impl<const AT: usize, const N: usize, const D: usize> StateSpace<N, D>
    for QuaternionBlock<AT, N, D>
{
    #[inline(always)]
    fn plus<S: Scalar>(&self, x: &SVector<S, N>, delta: &SVector<S, D>) -> SVector<S, N> {
        const { assert!(D + 1 == N && AT + 4 <= N, "QuaternionBlock needs D = N - 1") };
        let mut out = *x;
        for i in 0..AT {
            out[i] = x[i] + delta[i];
        }
        for i in AT + 4..N {
            out[i] = x[i] + delta[i - 1];
        }
        let q = quat_normalize(&Vector4::new(x[AT], x[AT + 1], x[AT + 2], x[AT + 3]));
        let dq = quat_exp(&Vector3::new(delta[AT], delta[AT + 1], delta[AT + 2]));
        let q = quat_mul(&q, &dq);
        for k in 0..4 {
            out[AT + k] = q[k];
        }
        out
    }

    #[inline(always)]
    fn minus<S: Scalar>(&self, y: &SVector<S, N>, x: &SVector<S, N>) -> SVector<S, D> {
        const { assert!(D + 1 == N && AT + 4 <= N, "QuaternionBlock needs D = N - 1") };
        let mut out = SVector::<S, D>::zeros();
        for i in 0..AT {
            out[i] = y[i] - x[i];
        }
        for i in AT + 4..N {
            out[i - 1] = y[i] - x[i];
        }
        // No normalisation: the logarithm reads a quaternion's rotation whatever its norm.
        let qx = Vector4::new(x[AT], x[AT + 1], x[AT + 2], x[AT + 3]);
        let qy = Vector4::new(y[AT], y[AT + 1], y[AT + 2], y[AT + 3]);
        let dtheta = quat_log(&quat_mul(&quat_conj(&qx), &qy));
        for k in 0..3 {
            out[AT + k] = dtheta[k];
        }
        out
    }

    /// The Euclidean rows are the identity; only the quaternion's four lanes are seeded
    /// through `⊟` (instead of `N`).
    fn tangent_of_ambient(&self, x: &SVector<f64, N>) -> SMatrix<f64, D, N> {
        let jq = self.rotation_of_quaternion(x);
        let mut j = SMatrix::<f64, D, N>::zeros();
        for i in 0..AT {
            j[(i, i)] = 1.0;
        }
        for i in AT + 4..N {
            j[(i - 1, i)] = 1.0;
        }
        j.fixed_view_mut::<3, 4>(AT, AT).copy_from(&jq);
        j
    }

    /// The Euclidean columns are the identity; only the rotation vector's three lanes are
    /// seeded through `⊞` (instead of `D`).
    fn ambient_of_tangent(&self, x: &SVector<f64, N>) -> SMatrix<f64, N, D> {
        let eq = self.quaternion_of_rotation(x);
        let mut e = SMatrix::<f64, N, D>::zeros();
        for i in 0..AT {
            e[(i, i)] = 1.0;
        }
        for i in AT + 4..N {
            e[(i, i - 1)] = 1.0;
        }
        e.fixed_view_mut::<4, 3>(AT, AT).copy_from(&eq);
        e
    }

    /// Row by row: the Euclidean rows of `M` copied, the rotation rows `Jq M_q`.
    fn tangent_of_ambient_left_product<const C: usize>(
        &self,
        x: &SVector<f64, N>,
        m: &SMatrix<f64, N, C>,
    ) -> SMatrix<f64, D, C> {
        let jq = self.rotation_of_quaternion(x);
        let rotation = jq * m.fixed_view::<4, C>(AT, 0);
        SMatrix::from_fn(|r, c| match r {
            r if r < AT => m[(r, c)],
            r if r < AT + 3 => rotation[(r - AT, c)],
            r => m[(r + 1, c)],
        })
    }

    /// Column by column: the Euclidean columns of `M` copied, the rotation columns
    /// `M_q Eq`.
    fn ambient_of_tangent_right_product<const R: usize>(
        &self,
        x: &SVector<f64, N>,
        m: &SMatrix<f64, R, N>,
    ) -> SMatrix<f64, R, D> {
        let eq = self.quaternion_of_rotation(x);
        let rotation = m.fixed_view::<R, 4>(0, AT) * eq;
        SMatrix::from_fn(|r, c| match c {
            c if c < AT => m[(r, c)],
            c if c < AT + 3 => rotation[(r, c - AT)],
            c => m[(r, c + 1)],
        })
    }

    /// Block by block: the Euclidean rows and columns of `P` are copied, the quaternion's
    /// are mapped by the 3×4 block `Jq` of [`StateSpace::tangent_of_ambient`]
    /// (`Jq P_qe`, `Jq P_qq Jqᵀ`), which skips the identity rows of the general sandwich
    /// with its Jacobian.
    #[inline(always)]
    fn tangent_covariance(
        &self,
        x: &SVector<f64, N>,
        p: &SMatrix<f64, N, N>,
    ) -> SMatrix<f64, D, D> {
        let jq = self.rotation_of_quaternion(x);
        let mut out = SMatrix::<f64, D, D>::zeros();
        // Column by column over the Euclidean tangent indices (ambient `d` before the
        // quaternion, `d + 1` after it): the Euclidean rows copied, the rotation rows
        // `Jq P_qc`.
        for c in (0..AT).chain(AT + 3..D) {
            let ambient = if c < AT { c } else { c + 1 };
            let col = &p.as_slice()[ambient * N..][..N];
            let o = &mut out.as_mut_slice()[c * D..][..D];
            o[..AT].copy_from_slice(&col[..AT]);
            o[AT + 3..].copy_from_slice(&col[AT + 4..]);
            for k in 0..3 {
                o[AT + k] = (0..4).map(|m| jq[(k, m)] * col[AT + m]).sum();
            }
        }
        for c in (0..AT).chain(AT + 3..D) {
            for k in 0..3 {
                out[(c, AT + k)] = out[(AT + k, c)];
            }
        }
        let block = symmetrize(&(jq * p.fixed_view::<4, 4>(AT, AT) * jq.transpose()));
        out.fixed_view_mut::<3, 3>(AT, AT).copy_from(&block);
        out
    }

    /// Block by block: the Euclidean coordinates' weighted mean in one pass (the
    /// iteration moves them once, by exactly that), the Karcher iteration on the
    /// quaternion alone: its tests then run in radians, not masked by the round-off of a
    /// height in metres, and each pass costs one quaternion `⊟` per point.
    #[inline(always)]
    fn mean_and_deviations(
        &self,
        points: &[SVector<f64, N>],
        weights: &[f64],
        start: &SVector<f64, N>,
        relative: f64,
        deviations: &mut [SVector<f64, D>],
    ) -> SVector<f64, N> {
        let quaternion = |x: &SVector<f64, N>| Vector4::new(x[AT], x[AT + 1], x[AT + 2], x[AT + 3]);
        let rotation = QuaternionBlock::<0, 4, 3>;
        let mut write = |i: usize, d: &Vector3<f64>| {
            if let Some(dev) = deviations.get_mut(i) {
                dev.fixed_rows_mut::<3>(AT).copy_from(d);
            }
        };
        let point = |i: usize| quaternion(&points[i]);
        // The iteration starts from the chordal mean (the weighted sum of the points'
        // quaternions, signs aligned with the start's, normalised): nearer the Karcher
        // mean than `start`, so the iteration often needs a pass fewer.
        // When the weighted sum nearly cancels (negative weights, wide spreads) it points
        // nowhere in particular: then the start is kept.
        let q0 = quaternion(start);
        let mut chordal = Vector4::zeros();
        for (p, w) in points.iter().zip(weights) {
            let p = quaternion(p);
            chordal += if p.dot(&q0) < 0.0 { -p * *w } else { p * *w };
        }
        let norm = chordal.norm();
        let from = if norm > 0.5 && norm.is_finite() {
            chordal / norm
        } else {
            q0
        };
        let (q, settled) = karcher_iterate(
            &rotation,
            points.len(),
            point,
            weights,
            from,
            relative,
            &mut write,
        );
        if !settled {
            for i in 0..points.len() {
                write(i, &rotation.minus(&point(i), &q));
            }
        }
        let mut mu = *start;
        mu.fixed_rows_mut::<4>(AT).copy_from(&q);
        for a in (0..AT).chain(AT + 4..N) {
            let x0 = start[a];
            let offset: f64 = points
                .iter()
                .zip(weights)
                .map(|(p, w)| (p[a] - x0) * w)
                .sum();
            mu[a] = x0 + offset;
            let t = if a < AT { a } else { a - 1 };
            for (dev, p) in deviations.iter_mut().zip(points) {
                dev[t] = p[a] - mu[a];
            }
        }
        mu
    }

    fn normalize(&self, x: &mut SVector<f64, N>) {
        let n = (x[AT].powi(2) + x[AT + 1].powi(2) + x[AT + 2].powi(2) + x[AT + 3].powi(2)).sqrt();
        if n > 0.0 && n.is_finite() {
            for k in 0..4 {
                x[AT + k] /= n;
            }
        }
    }
}

/// `∂[(x ⊞_from δ) ⊟_to x]/∂δ` at `δ = 0`, by autodiff: maps tangent vectors of space
/// `from` (size `A`) at `x` to tangent vectors of space `to` (size `B`).
///
/// With `from = Euclidean` it turns an ambient covariance into a tangent one,
/// `P_D = J P_N Jᵀ`; with `to = Euclidean`, the reverse.
pub fn chart_jacobian<F, T, const N: usize, const A: usize, const B: usize>(
    from: &F,
    to: &T,
    x: &SVector<f64, N>,
) -> SMatrix<f64, B, A>
where
    F: StateSpace<N, A> + ?Sized,
    T: StateSpace<N, B> + ?Sized,
{
    jacobian(&SVector::<f64, A>::zeros(), |d| {
        let xd = lift::<Dual<A>, N>(x);
        to.minus(&from.plus(&xd, d), &xd)
    })
    .1
}

/// A tangent covariance `P_D` (`D×D`) at `x` written in the ambient coordinates (`N×N`),
/// for engines whose covariance is ambient (the additive EKF).
///
/// `E P_D Eᵀ` with `E` = [`StateSpace::ambient_of_tangent`] holds the same uncertainty,
/// but it is singular along the `N − D` ambient directions the tangent space does not have
/// (a quaternion's norm): a filter accepts it, yet an RTS smoother inverting a predicted
/// covariance along them returns garbage. So those directions get a variance too: with
/// `J` = [`StateSpace::tangent_of_ambient`] and `Π = I − E J` (the projection onto them
/// along the tangent directions; `Π = q qᵀ` on a unit quaternion's block),
///
/// `P_N = E P_D Eᵀ + s Π Πᵀ`, `s = Σᵢ (ΠΠᵀ)ᵢᵢ (E P_D Eᵀ)ᵢᵢ / Σᵢ (ΠΠᵀ)ᵢᵢ`,
///
/// the mean ambient variance of the coordinates those directions live in: `P_N` is then as
/// well conditioned as `P_D`, and reading it back in the tangent space gives `P_D` again
/// (`J P_N Jᵀ = P_D`, since `J Π = 0`). Euclidean spaces return `P_D` unchanged.
///
/// ```
/// use fusekit::manifold::{ambient_covariance, missing_direction_variance, QuaternionBlock, StateSpace};
/// use nalgebra::{SMatrix, SVector};
///
/// let space = QuaternionBlock::<0, 4, 3>;
/// let x = SVector::<f64, 4>::new(0.6, 0.0, 0.8, 0.0);
/// let p_tangent = SMatrix::<f64, 3, 3>::from_diagonal_element(0.01);
/// let p = ambient_covariance(&space, &x, &p_tangent);
/// assert!(p.cholesky().is_some()); // no singular direction
/// let back = space.tangent_covariance(&x, &p);
/// assert!((back - p_tangent).amax() < 1e-15);
/// assert!(missing_direction_variance(&space, &x, &p) > 0.1); // of order one
/// let e = space.ambient_of_tangent(&x);
/// assert!(missing_direction_variance(&space, &x, &(e * p_tangent * e.transpose())) < 1e-12);
/// ```
pub fn ambient_covariance<Sp, const N: usize, const D: usize>(
    space: &Sp,
    x: &SVector<f64, N>,
    p: &SMatrix<f64, D, D>,
) -> SMatrix<f64, N, N>
where
    Sp: StateSpace<N, D> + ?Sized,
{
    if Sp::EUCLIDEAN && N == D {
        return SMatrix::from_column_slice(p.as_slice());
    }
    let e = space.ambient_of_tangent(x);
    let tangent_part = symmetrize(&sparse_sandwich(&e, p));
    let (_, missing) = missing_directions(space, x);
    match weighted_mean_variance(&missing, &tangent_part) {
        Some(s) => tangent_part + missing * s,
        None => tangent_part,
    }
}

/// `Π = I − E J` at `x` (the projection onto the ambient directions the tangent space
/// lacks, along the tangent ones) and `Π Πᵀ`, symmetrised.
fn missing_directions<Sp, const N: usize, const D: usize>(
    space: &Sp,
    x: &SVector<f64, N>,
) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>)
where
    Sp: StateSpace<N, D> + ?Sized,
{
    let pi = SMatrix::<f64, N, N>::identity()
        - space.ambient_of_tangent(x) * space.tangent_of_ambient(x);
    let missing = symmetrize(&(pi * pi.transpose()));
    (pi, missing)
}

/// `Σᵢ (ΠΠᵀ)ᵢᵢ Pᵢᵢ / Σᵢ (ΠΠᵀ)ᵢᵢ`: the mean variance in `p` of the ambient coordinates the
/// missing directions live in, or `None` when there are none.
fn weighted_mean_variance<const N: usize>(
    missing: &SMatrix<f64, N, N>,
    p: &SMatrix<f64, N, N>,
) -> Option<f64> {
    let weight: f64 = missing.diagonal().sum();
    if weight.is_nan() || weight <= 0.0 {
        return None;
    }
    let sum: f64 = missing
        .diagonal()
        .iter()
        .zip(p.diagonal().iter())
        .map(|(w, v)| w * v)
        .sum();
    Some(sum / weight)
}

/// How much variance an ambient covariance `P` (`N×N`) at `x` holds along the `N − D`
/// directions the tangent space lacks (a quaternion's norm), relative to the mean variance
/// of the ambient coordinates they live in: `tr(Π P Πᵀ) / (tr(Π Πᵀ) s)` with `Π = I − E J`
/// and `s` the mean ambient variance of those coordinates in `P` (of order one for what
/// [`ambient_covariance`] writes; 0 for `E P Eᵀ`). `+∞` for a space without such
/// directions.
pub fn missing_direction_variance<Sp, const N: usize, const D: usize>(
    space: &Sp,
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
) -> f64
where
    Sp: StateSpace<N, D> + ?Sized,
{
    if Sp::EUCLIDEAN && N == D {
        return f64::INFINITY;
    }
    let (pi, missing) = missing_directions(space, x);
    match weighted_mean_variance(&missing, p) {
        Some(mean) => (pi * p * pi.transpose()).trace() / (missing.diagonal().sum() * mean),
        None => f64::INFINITY,
    }
}

/// The weighted mean of `points` on the manifold (the Karcher / Fréchet mean for
/// non-negative weights): starting from the point of largest weight, iterate
/// `μ ← μ ⊞ Σ wᵢ (χᵢ ⊟ μ)` to convergence ([`karcher_mean`]). Weights should sum to 1;
/// negative weights (e.g. a Merwe centre) are allowed.
///
/// For quaternions this is a rotation mean, not an average of components.
pub fn weighted_mean<Sp, const N: usize, const D: usize>(
    space: &Sp,
    points: &[SVector<f64, N>],
    weights: &[f64],
) -> SVector<f64, N>
where
    Sp: StateSpace<N, D> + ?Sized,
{
    let start = weights
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i);
    match points.get(start) {
        Some(mu) => karcher_mean(space, points, weights, *mu),
        None => SVector::zeros(),
    }
}

/// [`weighted_mean`] from a given starting point (a sigma-point set's centre, say).
///
/// Iterates `μ ← μ ⊞ Σ wᵢ (χᵢ ⊟ μ)` (at most 50 times) until the step is below 1e-13, or
/// the rate of the last two steps predicts the next one below 1e-13 (the iteration
/// converges linearly, at a rate of the order of the points' squared spread), or the step
/// stopped shrinking within a thousand ulps of the point's largest coordinate: the
/// round-off floor of coordinates far from zero (a height in metres carries ≈ 1e-12 of
/// round-off in each `⊟`, above any absolute tolerance). The first step is left out of
/// the last two tests: it carries the Euclidean coordinates' whole correction (they
/// converge in one step), not the manifold part's rate. A step that is not finite stops
/// the iteration (the mean is then not finite either).
pub fn karcher_mean<Sp, const N: usize, const D: usize>(
    space: &Sp,
    points: &[SVector<f64, N>],
    weights: &[f64],
    start: SVector<f64, N>,
) -> SVector<f64, N>
where
    Sp: StateSpace<N, D> + ?Sized,
{
    karcher_mean_within(space, points, weights, start, 0.0, None)
}

/// [`karcher_mean`] that may stop earlier, and that hands back the deviations: it stops
/// at a point `μ` where every tangent coordinate `j` of the step `Σ wᵢ (χᵢ ⊟ μ)` is at
/// most `relative` times the points' spread about the start in that coordinate,
/// `√(Σ |wᵢ| (χᵢ ⊟ μ₀)ⱼ²)`. That `μ` is returned as it is, so the deviations `χᵢ ⊟ μ` of
/// its pass are exact; they are written to `deviations` (one per point; recomputed at the
/// end when the iteration stopped by [`karcher_mean`]'s tests instead). `relative = 0`
/// is [`karcher_mean`].
///
/// The UKF uses `relative = 1e-12`: its mean then leaves a Karcher residual below 1e-12 of
/// the points' spread so defined (about the start, weights taken by magnitude), and the
/// pass that only confirms convergence is saved.
pub fn karcher_mean_within<Sp, const N: usize, const D: usize>(
    space: &Sp,
    points: &[SVector<f64, N>],
    weights: &[f64],
    start: SVector<f64, N>,
    relative: f64,
    deviations: Option<&mut [SVector<f64, D>]>,
) -> SVector<f64, N>
where
    Sp: StateSpace<N, D> + ?Sized,
{
    let mut devs = deviations;
    let (mu, settled) = karcher_iterate(
        space,
        points.len(),
        |i| points[i],
        weights,
        start,
        relative,
        |i, d| {
            if let Some(slot) = devs.as_deref_mut().and_then(|devs| devs.get_mut(i)) {
                *slot = *d;
            }
        },
    );
    if let (false, Some(devs)) = (settled, devs) {
        for (dev, pt) in devs.iter_mut().zip(points) {
            *dev = space.minus(pt, &mu);
        }
    }
    mu
}

/// The iteration of [`karcher_mean_within`] over `count` points read through `point`
/// (a space may average a part of its state): the mean, and whether it was settled at a
/// pass (then the deviations `sink(i, χᵢ ⊟ μ)` saw last are at that mean).
#[inline(always)]
fn karcher_iterate<Sp, F, const N: usize, const D: usize>(
    space: &Sp,
    count: usize,
    point: impl Fn(usize) -> SVector<f64, N>,
    weights: &[f64],
    start: SVector<f64, N>,
    relative: f64,
    mut sink: F,
) -> (SVector<f64, N>, bool)
where
    Sp: StateSpace<N, D> + ?Sized,
    F: FnMut(usize, &SVector<f64, D>),
{
    const TOLERANCE: f64 = 1e-13;
    let mut mu = start;
    let mut last: Option<f64> = None;
    // The points' spread about the start, per coordinate (it scales the `relative` test;
    // the mean moves by far less than the spread, so it is not recomputed).
    let mut spread = SVector::<f64, D>::zeros();
    for k in 0..50 {
        let mut step = SVector::<f64, D>::zeros();
        for (i, &w) in weights.iter().enumerate().take(count) {
            let d = space.minus(&point(i), &mu);
            step += d * w;
            // Only the `relative` test reads the spread.
            if k == 0 && relative > 0.0 {
                spread += d.component_mul(&d) * w.abs();
            }
            sink(i, &d);
        }
        // The deviations just seen are at `μ`: when the step is negligible, stop here.
        let settled = relative > 0.0
            && (0..D).all(|j| step[j].is_finite() && step[j].abs() <= relative * spread[j].sqrt());
        if settled {
            return (mu, true);
        }
        mu = space.plus(&mu, &step);
        let size = step.amax();
        // The round-off floor: a step that stopped shrinking, and is within a thousand
        // ulps of the point's largest coordinate (elsewhere a step that grows is slow
        // convergence, not noise, and the iteration goes on).
        let floor = 1e3 * f64::EPSILON * mu.amax().max(1.0);
        let done = !size.is_finite()
            || size < TOLERANCE
            || last.is_some_and(|last| {
                (size >= last && size < floor) || size * size < TOLERANCE * last
            });
        if done {
            break;
        }
        last = (k > 0).then_some(size);
    }
    (mu, false)
}

/// Hamilton product `a ⊗ b` of quaternions stored scalar first.
#[inline(always)]
pub fn quat_mul<S: Scalar>(a: &Vector4<S>, b: &Vector4<S>) -> Vector4<S> {
    Vector4::new(
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    )
}

/// `q ⊗ [0, w]`: the product with a pure quaternion (a rate or a small rotation vector),
/// without the products by its zero scalar part.
#[inline(always)]
pub fn quat_mul_pure<S: Scalar>(q: &Vector4<S>, w: &Vector3<S>) -> Vector4<S> {
    Vector4::new(
        -(q[1] * w[0] + q[2] * w[1] + q[3] * w[2]),
        q[0] * w[0] + q[2] * w[2] - q[3] * w[1],
        q[0] * w[1] - q[1] * w[2] + q[3] * w[0],
        q[0] * w[2] + q[1] * w[1] - q[2] * w[0],
    )
}

/// `m v` for a 3×3 matrix (a rotation, in model code), written out: nalgebra's general
/// product runs a `gemv` that multiplies by `α = 1` and `β` in the scalar's own
/// arithmetic, which with dual numbers costs a pass over every derivative lane each: a
/// large share of a model's Jacobian when it rotates vectors often.
#[inline(always)]
pub fn rotate<S: Scalar>(m: &Matrix3<S>, v: &Vector3<S>) -> Vector3<S> {
    Vector3::new(
        m[(0, 0)] * v[0] + m[(0, 1)] * v[1] + m[(0, 2)] * v[2],
        m[(1, 0)] * v[0] + m[(1, 1)] * v[1] + m[(1, 2)] * v[2],
        m[(2, 0)] * v[0] + m[(2, 1)] * v[1] + m[(2, 2)] * v[2],
    )
}

/// `mᵀ v` for a 3×3 matrix, written out (see [`rotate`]).
#[inline(always)]
pub fn rotate_transposed<S: Scalar>(m: &Matrix3<S>, v: &Vector3<S>) -> Vector3<S> {
    Vector3::new(
        m[(0, 0)] * v[0] + m[(1, 0)] * v[1] + m[(2, 0)] * v[2],
        m[(0, 1)] * v[0] + m[(1, 1)] * v[1] + m[(2, 1)] * v[2],
        m[(0, 2)] * v[0] + m[(1, 2)] * v[1] + m[(2, 2)] * v[2],
    )
}

/// `a × b`, written out (see [`rotate`]: nalgebra's `cross` stays out of line in dual
/// arithmetic).
#[inline(always)]
pub fn cross<S: Scalar>(a: &Vector3<S>, b: &Vector3<S>) -> Vector3<S> {
    Vector3::new(
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )
}

/// Conjugate (the inverse of a unit quaternion).
pub fn quat_conj<S: Scalar>(q: &Vector4<S>) -> Vector4<S> {
    Vector4::new(q[0], -q[1], -q[2], -q[3])
}

/// `q / |q|`.
pub fn quat_normalize<S: Scalar>(q: &Vector4<S>) -> Vector4<S> {
    q / q.dot(q).sqrt()
}

/// Exponential map: the unit quaternion of rotation vector `v` (angle `|v|` about `v/|v|`).
///
/// Below 0.2 rad a Taylor series is used (exact to round-off, and exact derivatives at
/// `v = 0`).
#[inline(always)]
pub fn quat_exp<S: Scalar>(v: &Vector3<S>) -> Vector4<S> {
    let theta2 = v.dot(v);
    if theta2.re() < EXP_SERIES_BELOW {
        // The Taylor series of cos(θ/2) and sin(θ/2)/θ in t = θ² to t⁵: below 0.2 rad the
        // next terms are below 3e-21, and they cost a fraction of a libm `sin_cos` (most
        // attitude errors and sigma-point spreads are below 0.2 rad).
        let t = theta2;
        let w = S::one()
            - t * (S::one()
                - t * (S::one() - t * (S::one() - t * (S::one() - t / 360.0) / 224.0) / 120.0)
                    / 48.0)
                / 8.0;
        let s = (S::one()
            - t * (S::one()
                - t * (S::one() - t * (S::one() - t * (S::one() - t / 440.0) / 288.0) / 168.0)
                    / 80.0)
                / 24.0)
            * 0.5;
        Vector4::new(w, v[0] * s, v[1] * s, v[2] * s)
    } else {
        let theta = theta2.sqrt();
        let (sin, cos) = (theta * 0.5).sin_cos();
        let s = sin / theta;
        Vector4::new(cos, v[0] * s, v[1] * s, v[2] * s)
    }
}

/// [`quat_exp`] uses its series below this `θ²` (0.2 rad).
const EXP_SERIES_BELOW: f64 = 0.04;

/// [`quat_log`] uses its series below this `τ = tan²(θ/2)` (θ ≈ 0.2 rad).
const LOG_SERIES_BELOW: f64 = 0.01;

/// Logarithm map: the shortest rotation vector (angle ≤ π) of a quaternion. The rotation
/// of `q` is read whatever its norm (the logarithm of `q / |q|`).
#[inline(always)]
pub fn quat_log<S: Scalar>(q: &Vector4<S>) -> Vector3<S> {
    // q and −q are the same rotation: take the one with a non-negative scalar part.
    let q = if q[0].re() < 0.0 { -q } else { *q };
    let v = Vector3::new(q[1], q[2], q[3]);
    let n2 = v.dot(&v);
    let w = q[0];
    if n2.re() < LOG_SERIES_BELOW * (w * w).re() {
        // θ/|v| = 2 atan(|v|/w)/|v| = (2/w) Σ (−τ)ᵏ/(2k + 1), τ = |v|²/w² = tan²(θ/2), to
        // τ⁸: below 0.2 rad the next term is below 6e-20 (an atan2 and a sqrt saved, see
        // `quat_exp`).
        let t = n2 / (w * w);
        let one = S::one();
        let series = one
            - t * (one / 3.0
                - t * (one / 5.0
                    - t * (one / 7.0
                        - t * (one / 9.0
                            - t * (one / 11.0 - t * (one / 13.0 - t * (one / 15.0 - t / 17.0)))))));
        v * (series * 2.0 / w)
    } else {
        let n = n2.sqrt();
        let theta = n.atan2(w) * 2.0;
        v * (theta / n)
    }
}

/// Direction cosine matrix of a unit quaternion (rotates vectors from the quaternion's
/// source frame to its target frame, e.g. body → NED).
#[inline(always)]
pub fn quat_to_dcm<S: Scalar>(q: &Vector4<S>) -> nalgebra::Matrix3<S> {
    let (a, b, c, d) = (q[0], q[1], q[2], q[3]);
    let (aa, bb, cc, dd) = (a * a, b * b, c * c, d * d);
    let (ab, ac, ad) = (a * b, a * c, a * d);
    let (bc, bd, cd) = (b * c, b * d, c * d);
    nalgebra::Matrix3::new(
        aa + bb - cc - dd,
        (bc - ad) * 2.0,
        (bd + ac) * 2.0,
        (bc + ad) * 2.0,
        aa - bb + cc - dd,
        (cd - ab) * 2.0,
        (bd - ac) * 2.0,
        (cd + ab) * 2.0,
        aa - bb - cc + dd,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SVector;

    #[test]
    fn exp_log_round_trip() {
        for v in [
            Vector3::new(0.3, -0.2, 1.1),
            Vector3::new(1e-8, 0.0, -2e-8),
            Vector3::new(0.0, 3.0, 0.0),
        ] {
            let back = quat_log(&quat_exp(&v));
            assert!((back - v).norm() < 1e-12, "{v:?} -> {back:?}");
        }
    }

    /// The series branches of `quat_exp` / `quat_log` are the closed forms to round-off,
    /// values and derivatives, on both sides of their thresholds.
    #[test]
    fn exp_and_log_series_are_the_closed_forms() {
        let axis = Vector3::new(0.48, -0.6, 0.64);
        // The exponential switches at θ = 0.2, the logarithm at θ = 2 atan(0.1) ≈ 0.19934.
        for theta in [
            1e-9, 1e-3, 0.05, 0.1, 0.15, 0.199, 0.1995, 0.1999, 0.2001, 0.3,
        ] {
            let v: Vector3<Dual<3>> = Vector3::from_fn(|i, _| Dual::variable(axis[i] * theta, i));
            let closed = {
                let t = v.dot(&v).sqrt();
                let (sin, cos) = (t * 0.5).sin_cos();
                Vector4::new(cos, v[0] * (sin / t), v[1] * (sin / t), v[2] * (sin / t))
            };
            let q = quat_exp(&v);
            for k in 0..4 {
                assert!(
                    (q[k].re() - closed[k].re()).abs() < 3e-16,
                    "exp {theta}: {k}"
                );
                for l in 0..3 {
                    let (a, b) = (q[k].eps[l], closed[k].eps[l]);
                    assert!((a - b).abs() < 1e-14, "exp' {theta}: {a} vs {b}");
                }
            }
            // The log of a non-unit quaternion of that rotation.
            let scaled: Vector4<Dual<3>> = closed.map(|c| c * 1.3);
            let back = quat_log(&scaled);
            let u = Vector3::new(scaled[1], scaled[2], scaled[3]);
            let n = u.dot(&u).sqrt();
            let angle = n.atan2(scaled[0]) * 2.0;
            for k in 0..3 {
                let c = scaled[k + 1] * (angle / n);
                assert!(
                    (back[k].re() - c.re()).abs() < 3e-17 + 3e-16 * theta,
                    "log {theta}"
                );
                assert!((back[k].re() - v[k].re()).abs() < 1e-15, "log {theta}");
                for l in 0..3 {
                    let (a, b) = (back[k].eps[l], c.eps[l]);
                    assert!((a - b).abs() < 1e-13, "log' {theta}: {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn quaternion_block_plus_minus() {
        let sp = QuaternionBlock::<1, 6, 5>;
        let q = quat_exp(&Vector3::new(0.4, 0.1, -0.7));
        let x = SVector::<f64, 6>::from_column_slice(&[5.0, q[0], q[1], q[2], q[3], -1.0]);
        let d = SVector::<f64, 5>::from_column_slice(&[0.5, 0.01, -0.2, 0.3, 2.0]);
        let y: SVector<f64, 6> = sp.plus(&x, &d);
        let back: SVector<f64, 5> = sp.minus(&y, &x);
        assert!((back - d).norm() < 1e-12);
        let qy = Vector4::new(y[1], y[2], y[3], y[4]);
        assert!((qy.norm() - 1.0).abs() < 1e-14);
    }

    /// A space that counts its `⊟` calls (`karcher_mean`'s iterations × points).
    struct Counting(std::cell::Cell<usize>);
    impl StateSpace<6, 5> for Counting {
        fn plus<S: Scalar>(&self, x: &SVector<S, 6>, d: &SVector<S, 5>) -> SVector<S, 6> {
            QuaternionBlock::<1, 6, 5>.plus(x, d)
        }
        fn minus<S: Scalar>(&self, y: &SVector<S, 6>, x: &SVector<S, 6>) -> SVector<S, 5> {
            self.0.set(self.0.get() + 1);
            QuaternionBlock::<1, 6, 5>.minus(y, x)
        }
    }

    #[test]
    fn karcher_mean_converges_and_stops_at_the_round_off_floor() {
        // Sigma-like points around a state whose Euclidean coordinates are far from zero
        // (a height of 12 km: ≈ 2e-12 of round-off per `⊟`, above the 1e-13 tolerance,
        // so that the absolute test alone would run all 50 rounds).
        let sp = Counting(std::cell::Cell::new(0));
        let q = quat_exp(&Vector3::new(0.4, 0.1, -0.7));
        let x = SVector::<f64, 6>::from_column_slice(&[12_345.678, q[0], q[1], q[2], q[3], 5e4]);
        let mut points = vec![x];
        for i in 0..5 {
            let mut d = SVector::<f64, 5>::zeros();
            d[i] = if i == 0 || i == 4 { 3.7 } else { 0.3 };
            points.push(sp.plus(&x, &d));
            points.push(sp.plus(&x, &(-d * 0.8)));
        }
        let weights = vec![1.0 / 11.0; 11];
        let mu = karcher_mean(&sp, &points, &weights, x);
        let rounds = sp.0.get() / points.len();
        assert!(rounds <= 8, "{rounds} iterations");
        // The Karcher condition Σ wᵢ (χᵢ ⊟ μ) = 0 holds to round-off.
        let residual = points
            .iter()
            .zip(&weights)
            .fold(SVector::<f64, 5>::zeros(), |acc, (p, w)| {
                acc + sp.minus(p, &mu) * *w
            });
        assert!(residual.fixed_rows::<3>(1).amax() < 1e-13, "{residual}");
        assert!(
            residual[0].abs() < 1e-10 && residual[4].abs() < 1e-10,
            "{residual}"
        );
        // The Euclidean coordinates are the weighted arithmetic means.
        let h: f64 = points.iter().zip(&weights).map(|(p, w)| p[0] * w).sum();
        assert!((mu[0] - h).abs() < 1e-10, "{} vs {h}", mu[0]);
    }

    /// Sigma-like points (a negative-weight centre, as Merwe's set has) around a state with
    /// a height-like coordinate, spread `scale` in every tangent direction.
    fn sigma_like(scale: f64) -> (Vec<SVector<f64, 6>>, Vec<f64>) {
        let sp = QuaternionBlock::<1, 6, 5>;
        let q = quat_exp(&Vector3::new(0.4, 0.1, -0.7));
        let x = SVector::<f64, 6>::from_column_slice(&[12_345.678, q[0], q[1], q[2], q[3], 5e4]);
        let mut points = vec![x];
        for i in 0..5 {
            let mut d = SVector::<f64, 5>::zeros();
            d[i] = scale * if i == 0 || i == 4 { 12.0 } else { 1.0 };
            // Asymmetric pairs: the mean is not the centre.
            d[(i + 1) % 5] += 0.3 * d[i];
            points.push(sp.plus(&x, &d));
            points.push(sp.plus(&x, &(-d * 0.7)));
        }
        let mut weights = vec![0.12; 11];
        weights[0] = 1.0 - 0.12 * 10.0;
        (points, weights)
    }

    /// The quaternion block's mean (Euclidean part in one pass, the Karcher iteration on
    /// the quaternion alone) is the general Karcher mean, and its deviations are `χᵢ ⊟ μ`.
    #[test]
    fn quaternion_block_mean_is_the_karcher_mean() {
        let sp = QuaternionBlock::<1, 6, 5>;
        for (scale, relative) in [
            (1e-4, 0.0),
            (0.05, 0.0),
            (0.4, 0.0),
            (0.05, 1e-8),
            (0.4, 1e-8),
            // The UKF's setting (below ≈ 3e-4 rad of spread its test cannot fire before the
            // round-off floor's, and the iteration ends as at 0).
            (1e-4, 1e-12),
            (0.05, 1e-12),
            (0.4, 1e-12),
        ] {
            let (points, weights) = sigma_like(scale);
            let reference = karcher_mean(&sp, &points, &weights, points[0]);
            let mut devs = vec![SVector::<f64, 5>::zeros(); points.len()];
            let mu = sp.mean_and_deviations(&points, &weights, &points[0], relative, &mut devs);
            let gap = sp.minus(&mu, &reference);
            let (rotation, position) = match relative {
                0.0 => (1e-13, 1e-11),
                1e-12 => (1e-12, 1e-10),
                _ => (1e-9, 1e-7),
            };
            assert!(gap.fixed_rows::<3>(1).amax() < rotation, "{scale}: {gap}");
            assert!(
                gap[0].abs() < position && gap[4].abs() < 1e-10,
                "{scale}: {gap}"
            );
            for (d, p) in devs.iter().zip(&points) {
                assert_eq!(*d, sp.minus(p, &mu), "{scale}, {relative}");
            }
        }
    }

    /// Settling at `relative`: the returned deviations are exactly those at the returned
    /// mean, its Karcher residual is within `relative` of the spread, and the confirming
    /// pass of a full convergence is saved.
    #[test]
    fn karcher_mean_within_settles_and_hands_back_its_deviations() {
        let counting = Counting(std::cell::Cell::new(0));
        let (points, weights) = sigma_like(0.05);
        let full = karcher_mean(&counting, &points, &weights, points[0]);
        let full_rounds = counting.0.replace(0) / points.len();
        let mut devs = vec![SVector::<f64, 5>::zeros(); points.len()];
        let mu = karcher_mean_within(
            &counting,
            &points,
            &weights,
            points[0],
            1e-8,
            Some(&mut devs),
        );
        let rounds = counting.0.get() / points.len();
        // The full mean's deviations would take one more pass at its mean.
        assert!(
            rounds <= full_rounds,
            "{rounds} vs {full_rounds} + 1 passes"
        );
        let sp = QuaternionBlock::<1, 6, 5>;
        let mut residual = SVector::<f64, 5>::zeros();
        let mut spread = SVector::<f64, 5>::zeros();
        for ((d, p), w) in devs.iter().zip(&points).zip(&weights) {
            assert_eq!(*d, sp.minus(p, &mu));
            residual += d * *w;
            spread += d.component_mul(d) * w.abs();
        }
        for j in 0..5 {
            assert!(
                residual[j].abs() <= 1.1e-8 * spread[j].sqrt(),
                "{j}: {residual}"
            );
        }
        let gap = sp.minus(&mu, &full);
        assert!(
            gap.fixed_rows::<3>(1).amax() < 1e-9 && gap.amax() < 1e-6,
            "{gap}"
        );
    }

    /// The quaternion block's structured tangent covariance equals the general sandwich.
    #[test]
    fn quaternion_tangent_covariance_is_the_sandwich() {
        let sp = QuaternionBlock::<2, 8, 7>;
        let q = quat_exp(&Vector3::new(0.4, 0.1, -0.7)) * 1.01;
        let x = SVector::<f64, 8>::from_column_slice(&[1.0, 2.0, q[0], q[1], q[2], q[3], 3.0, 4.0]);
        let b = SMatrix::<f64, 8, 8>::from_fn(|r, c| ((r * 5 + c * 3) % 11) as f64 / 11.0 - 0.4);
        let p = b * b.transpose() + SMatrix::<f64, 8, 8>::identity();
        let j = sp.tangent_of_ambient(&x);
        let want = symmetrize(&(j * p * j.transpose()));
        let got = sp.tangent_covariance(&x, &p);
        assert!((got - want).amax() < 1e-14 * want.amax(), "{got} vs {want}");
        assert_eq!(got, got.transpose());
    }

    /// The quaternion block's structured chart products equal the products with its
    /// chart Jacobians.
    #[test]
    fn quaternion_chart_products_are_the_jacobian_products() {
        let sp = QuaternionBlock::<2, 8, 7>;
        let q = quat_exp(&Vector3::new(0.4, 0.1, -0.7)) * 1.01;
        let x = SVector::<f64, 8>::from_column_slice(&[1.0, 2.0, q[0], q[1], q[2], q[3], 3.0, 4.0]);
        let m = SMatrix::<f64, 8, 5>::from_fn(|r, c| ((r * 5 + c * 3) % 11) as f64 / 11.0 - 0.4);
        let want = sp.tangent_of_ambient(&x) * m;
        let got = sp.tangent_of_ambient_left_product(&x, &m);
        assert!((got - want).amax() < 1e-15, "{got} vs {want}");
        let m = m.transpose();
        let want = m * sp.ambient_of_tangent(&x);
        let got = sp.ambient_of_tangent_right_product(&x, &m);
        assert!((got - want).amax() < 1e-15, "{got} vs {want}");
    }

    #[test]
    fn quaternion_tangent_of_ambient_is_the_chart_jacobian() {
        let sp = QuaternionBlock::<2, 8, 7>;
        let q = quat_exp(&Vector3::new(0.4, 0.1, -0.7)) * 1.01;
        let x = SVector::<f64, 8>::from_column_slice(&[1.0, 2.0, q[0], q[1], q[2], q[3], 3.0, 4.0]);
        let want: SMatrix<f64, 7, 8> = chart_jacobian(&Euclidean, &sp, &x);
        assert_eq!(sp.tangent_of_ambient(&x), want);
        let want: SMatrix<f64, 8, 7> = chart_jacobian(&sp, &Euclidean, &x);
        assert_eq!(sp.ambient_of_tangent(&x), want);
    }

    #[test]
    fn written_out_rotations_are_the_matrix_products() {
        let m = Matrix3::new(0.1, -0.4, 0.9, 0.3, 0.5, -0.2, -0.7, 0.6, 0.8);
        let v = Vector3::new(1.5, -0.25, 0.75);
        assert!((rotate(&m, &v) - m * v).amax() < 1e-15);
        assert!((rotate_transposed(&m, &v) - m.transpose() * v).amax() < 1e-15);
        let w = m.column(0).into_owned();
        assert_eq!(cross(&w, &v), w.cross(&v));
    }

    #[test]
    fn pure_product_is_the_hamilton_product() {
        let q = Vector4::new(0.3, -0.5, 0.7, 0.2);
        let w = Vector3::new(1.5, -0.25, 0.75);
        let full = quat_mul(&q, &Vector4::new(0.0, w[0], w[1], w[2]));
        assert!((quat_mul_pure(&q, &w) - full).amax() < 1e-15);
    }

    #[test]
    fn dcm_of_yaw() {
        let yaw = 0.3_f64;
        let q = Vector4::new((yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin());
        let r = quat_to_dcm(&q);
        let x = r * Vector3::new(1.0, 0.0, 0.0);
        assert!((x - Vector3::new(yaw.cos(), yaw.sin(), 0.0)).norm() < 1e-15);
    }

    /// `x` with its quaternion block (at 1..5 of a 6-state) negated: the same state.
    fn twin(x: &SVector<f64, 6>) -> SVector<f64, 6> {
        let mut t = *x;
        for k in 1..5 {
            t[k] = -t[k];
        }
        t
    }

    /// `q` and `−q` are one rotation, and every operation of the quaternion block treats
    /// them alike exactly: IEEE arithmetic is sign-symmetric (`(−a)·b = −(a·b)`, sums of
    /// negated terms are the negated sum), and the logarithm takes the representative
    /// with `q₀ ≥ 0`. So `⊟` on either side gives the same values, `⊞` the negated
    /// quaternion, the rotation matrix and the tangent covariance the same values. (Equal
    /// values, compared with `==`: `a − a` is `+0` whatever the signs, so a zero may come
    /// out with the other sign.)
    #[test]
    fn a_negated_quaternion_is_exactly_the_same_state() {
        let sp = QuaternionBlock::<1, 6, 5>;
        let d = SVector::<f64, 5>::from_column_slice(&[0.5, 0.01, -0.2, 0.3, 2.0]);
        for v in [
            Vector3::new(0.4, 0.1, -0.7),
            // Near a half-turn: q₀ ≈ 0.0125, so `⊞ d` crosses to q₀ < 0.
            Vector3::new(0.0, 0.0, std::f64::consts::PI - 0.025),
            // Past it: q₀ < 0 already.
            Vector3::new(0.0, 3.2, 0.0),
        ] {
            let q = quat_exp(&v);
            let x = SVector::<f64, 6>::from_column_slice(&[5.0, q[0], q[1], q[2], q[3], -1.0]);
            let y = sp.plus(&x, &d);
            let (xt, yt) = (twin(&x), twin(&y));
            let reference: SVector<f64, 5> = sp.minus(&y, &x);
            for (a, b) in [(&yt, &x), (&y, &xt), (&yt, &xt)] {
                assert_eq!(sp.minus(a, b), reference, "{v:?}");
            }
            // The same rotation read from either sign: what `x ⊟ x` reads (zero, to the
            // round-off of `q* ⊗ q`).
            assert_eq!(sp.minus(&xt, &x), sp.minus(&x, &x), "{v:?}");
            assert_eq!(sp.plus(&xt, &d), yt, "{v:?}");
            let quaternion = |x: &SVector<f64, 6>| Vector4::new(x[1], x[2], x[3], x[4]);
            assert_eq!(quat_to_dcm(&quaternion(&xt)), quat_to_dcm(&quaternion(&x)));
            // The twin's ambient covariance is `S P S` (`S` negates the quaternion's
            // coordinates, so their covariances with the others change sign): exactly the
            // same tangent covariance.
            let b = SMatrix::<f64, 6, 6>::from_fn(|r, c| ((r * 5 + c * 3) % 7) as f64 / 7.0 - 0.4);
            let p = b * b.transpose() + SMatrix::<f64, 6, 6>::identity();
            let s = SMatrix::<f64, 6, 6>::from_diagonal(&twin(&SVector::repeat(1.0)));
            assert_eq!(
                sp.tangent_covariance(&xt, &(s * p * s)),
                sp.tangent_covariance(&x, &p)
            );
        }
    }

    /// A set of points whose quaternions carry mixed signs (as sigma points around a
    /// half-turn do, some with `q₀ > 0`, some with `q₀ < 0`) has the mean and the
    /// deviations of the same set with one sign: exactly (`==`), on the UKF's path
    /// (`mean_and_deviations`) and the general one (`karcher_mean`).
    #[test]
    fn a_mean_does_not_see_its_points_quaternion_signs() {
        let sp = QuaternionBlock::<1, 6, 5>;
        let (points, weights) = sigma_like(0.05);
        // Odd points negated; the start (the centre) is kept.
        let mixed: Vec<_> = points
            .iter()
            .enumerate()
            .map(|(i, p)| if i % 2 == 1 { twin(p) } else { *p })
            .collect();
        let mut devs = vec![SVector::<f64, 5>::zeros(); points.len()];
        let mut mixed_devs = devs.clone();
        let mu = sp.mean_and_deviations(&points, &weights, &points[0], 1e-12, &mut devs);
        let mixed_mu = sp.mean_and_deviations(&mixed, &weights, &mixed[0], 1e-12, &mut mixed_devs);
        assert_eq!(mixed_mu, mu);
        for (a, b) in devs.iter().zip(&mixed_devs) {
            assert_eq!(a, b);
        }
        assert_eq!(
            karcher_mean(&sp, &mixed, &weights, mixed[0]),
            karcher_mean(&sp, &points, &weights, points[0])
        );
        // From the negated start the mean is the negated mean: the same rotation.
        assert_eq!(
            karcher_mean(&sp, &mixed, &weights, twin(&mixed[0])),
            twin(&karcher_mean(&sp, &points, &weights, points[0]))
        );
    }

    /// At exactly a half-turn between two quaternions the shortest rotation is not unique
    /// (π about `a` or about `−a`): `⊟` returns one of them, exactly π long, and either
    /// way `x ⊞ (y ⊟ x)` is `y`'s rotation.
    #[test]
    fn a_half_turn_difference_is_pi_long_and_lands_on_the_rotation() {
        let sp = QuaternionBlock::<0, 4, 3>;
        let x = SVector::<f64, 4>::new(1.0, 0.0, 0.0, 0.0);
        let y = SVector::<f64, 4>::new(0.0, 0.0, 0.0, 1.0);
        for y in [y, -y] {
            let d: SVector<f64, 3> = sp.minus(&y, &x);
            assert_eq!((d[0], d[1], d[2].abs()), (0.0, 0.0, std::f64::consts::PI));
            let back = sp.plus(&x, &d);
            let (got, want) = (quat_to_dcm(&back), quat_to_dcm(&y));
            // exp(π ẑ) = (cos π/2, 0, 0, sin π/2) with cos(π/2) = 6.1e-17 in f64, which
            // enters the matrix doubled.
            assert!((got - want).amax() < 4.0 * f64::EPSILON, "{got} vs {want}");
        }
    }
}
