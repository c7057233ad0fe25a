//! State spaces with a manifold structure: `x ⊞ δ` and `y ⊟ x`.
//!
//! A state lives in an ambient vector of size `N`; corrections and errors live in a tangent
//! space of size `D`. Euclidean states have `D = N`, `⊞ = +`, `⊟ = −`. A unit quaternion
//! block of four ambient elements has a three-element tangent (a rotation vector). Both
//! operations are generic over the scalar so that engines differentiate through them:
//! error-state Jacobians come from autodiff through `⊞`, never by hand.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector4};

use crate::autodiff::jacobian;
use crate::backend::{sparse_sandwich, symmetrize};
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

impl<const AT: usize, const N: usize, const D: usize> StateSpace<N, D>
    for QuaternionBlock<AT, N, D>
{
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

    fn minus<S: Scalar>(&self, y: &SVector<S, N>, x: &SVector<S, N>) -> SVector<S, D> {
        const { assert!(D + 1 == N && AT + 4 <= N, "QuaternionBlock needs D = N - 1") };
        let mut out = SVector::<S, D>::zeros();
        for i in 0..AT {
            out[i] = y[i] - x[i];
        }
        for i in AT + 4..N {
            out[i - 1] = y[i] - x[i];
        }
        let qx = quat_normalize(&Vector4::new(x[AT], x[AT + 1], x[AT + 2], x[AT + 3]));
        let qy = quat_normalize(&Vector4::new(y[AT], y[AT + 1], y[AT + 2], y[AT + 3]));
        let dtheta = quat_log(&quat_mul(&quat_conj(&qx), &qy));
        for k in 0..3 {
            out[AT + k] = dtheta[k];
        }
        out
    }

    /// The Euclidean rows are the identity; only the quaternion's four lanes are seeded
    /// through `⊟` (instead of `N`).
    fn tangent_of_ambient(&self, x: &SVector<f64, N>) -> SMatrix<f64, D, N> {
        let base = lift::<Dual<4>, N>(x);
        let mut moved = base;
        for k in 0..4 {
            moved[AT + k] = Dual::variable(x[AT + k], k);
        }
        let d = self.minus(&moved, &base);
        let mut j = SMatrix::<f64, D, N>::zeros();
        for i in 0..AT {
            j[(i, i)] = 1.0;
        }
        for i in AT + 4..N {
            j[(i - 1, i)] = 1.0;
        }
        for r in 0..3 {
            for k in 0..4 {
                j[(AT + r, AT + k)] = d[AT + r].eps[k];
            }
        }
        j
    }

    /// The Euclidean columns are the identity; only the rotation vector's three lanes are
    /// seeded through `⊞` (instead of `D`).
    fn ambient_of_tangent(&self, x: &SVector<f64, N>) -> SMatrix<f64, N, D> {
        let mut delta = SVector::<Dual<3>, D>::zeros();
        for k in 0..3 {
            delta[AT + k] = Dual::variable(0.0, k);
        }
        let moved = self.plus(&lift::<Dual<3>, N>(x), &delta);
        let mut e = SMatrix::<f64, N, D>::zeros();
        for i in 0..AT {
            e[(i, i)] = 1.0;
        }
        for i in AT + 4..N {
            e[(i, i - 1)] = 1.0;
        }
        for r in 0..4 {
            for k in 0..3 {
                e[(AT + r, AT + k)] = moved[AT + r].eps[k];
            }
        }
        e
    }

    /// Block by block: the Euclidean rows and columns of `P` are copied, the quaternion's
    /// are mapped by the 3×4 block `Jq` of [`StateSpace::tangent_of_ambient`]
    /// (`Jq P_qe`, `Jq P_qq Jqᵀ`). Half the instructions of the general sandwich with its
    /// Jacobian (measured on the INS: 3 008 against 5 930).
    fn tangent_covariance(
        &self,
        x: &SVector<f64, N>,
        p: &SMatrix<f64, N, N>,
    ) -> SMatrix<f64, D, D> {
        let jq: SMatrix<f64, 3, 4> = self
            .tangent_of_ambient(x)
            .fixed_view::<3, 4>(AT, AT)
            .into_owned();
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
    const TOLERANCE: f64 = 1e-13;
    let mut mu = start;
    let mut last: Option<f64> = None;
    for k in 0..50 {
        let mut step = SVector::<f64, D>::zeros();
        for (pt, w) in points.iter().zip(weights) {
            step += space.minus(pt, &mu) * *w;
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
    mu
}

/// Hamilton product `a ⊗ b` of quaternions stored scalar first.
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
/// arithmetic, which with dual numbers costs a pass over every derivative lane each
/// (measured: 29 % of the instructions of the INS model in its Jacobians).
pub fn rotate<S: Scalar>(m: &Matrix3<S>, v: &Vector3<S>) -> Vector3<S> {
    Vector3::new(
        m[(0, 0)] * v[0] + m[(0, 1)] * v[1] + m[(0, 2)] * v[2],
        m[(1, 0)] * v[0] + m[(1, 1)] * v[1] + m[(1, 2)] * v[2],
        m[(2, 0)] * v[0] + m[(2, 1)] * v[1] + m[(2, 2)] * v[2],
    )
}

/// `mᵀ v` for a 3×3 matrix, written out (see [`rotate`]).
pub fn rotate_transposed<S: Scalar>(m: &Matrix3<S>, v: &Vector3<S>) -> Vector3<S> {
    Vector3::new(
        m[(0, 0)] * v[0] + m[(1, 0)] * v[1] + m[(2, 0)] * v[2],
        m[(0, 1)] * v[0] + m[(1, 1)] * v[1] + m[(2, 1)] * v[2],
        m[(0, 2)] * v[0] + m[(1, 2)] * v[1] + m[(2, 2)] * v[2],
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
/// Below 0.01 rad a Taylor series is used (exact to round-off, and exact derivatives at
/// `v = 0`).
pub fn quat_exp<S: Scalar>(v: &Vector3<S>) -> Vector4<S> {
    let theta2 = v.dot(v);
    if theta2.re() < 1e-4 {
        // Below 0.01 rad (attitude errors, sigma-point spreads), the Taylor series of
        // cos(θ/2) and sin(θ/2)/θ to θ⁸: the next terms are below 1e-29, and they cost a
        // fraction of a libm `sin_cos`.
        let t = theta2;
        let w = S::one()
            - t * (S::one() - t * (S::one() - t * (S::one() - t / 224.0) / 120.0) / 48.0) / 8.0;
        let s = (S::one()
            - t * (S::one() - t * (S::one() - t * (S::one() - t / 288.0) / 168.0) / 80.0) / 24.0)
            * 0.5;
        Vector4::new(w, v[0] * s, v[1] * s, v[2] * s)
    } else {
        let theta = theta2.sqrt();
        let (sin, cos) = (theta * 0.5).sin_cos();
        let s = sin / theta;
        Vector4::new(cos, v[0] * s, v[1] * s, v[2] * s)
    }
}

/// Logarithm map of a unit quaternion: the shortest rotation vector (angle ≤ π).
pub fn quat_log<S: Scalar>(q: &Vector4<S>) -> Vector3<S> {
    // q and −q are the same rotation: take the one with a non-negative scalar part.
    let q = if q[0].re() < 0.0 { -q } else { *q };
    let v = Vector3::new(q[1], q[2], q[3]);
    let n2 = v.dot(&v);
    let w = q[0];
    if n2.re() < 1e-4 * (w * w).re() {
        // θ/|v| = 2 atan(|v|/w)/|v| = (2/w)(1 − τ/3 + τ²/5 − τ³/7 + τ⁴/9), τ = |v|²/w² =
        // tan²(θ/2) < 1e-4 (θ below ≈ 0.02 rad): the next term is below 1e-21 (an atan2
        // and a sqrt saved, see `quat_exp`).
        let t = n2 / (w * w);
        let k = (S::one()
            - t * (S::one() / 3.0 - t * (S::one() / 5.0 - t * (S::one() / 7.0 - t / 9.0))))
            * 2.0
            / w;
        v * k
    } else {
        let n = n2.sqrt();
        let theta = n.atan2(w) * 2.0;
        v * (theta / n)
    }
}

/// Direction cosine matrix of a unit quaternion (rotates vectors from the quaternion's
/// source frame to its target frame, e.g. body → NED).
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
        // which once kept the iteration going for all 50 rounds).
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
}
