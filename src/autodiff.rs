//! Jacobians by forward-mode automatic differentiation, and a finite-difference twin.
//!
//! One evaluation with [`Dual<N>`] inputs gives all `N` columns of a Jacobian. The
//! model-level helpers ([`state_jacobian`], [`input_jacobian`], [`measurement_jacobian`])
//! are what users call to inspect their models; engines use [`jacobian`] directly on the
//! maps they linearise.

use nalgebra::{SMatrix, SVector};

use crate::dual::Dual;
use crate::model::{MeasurementModel, ProcessModel};
use crate::scalar::lift;

/// Seeds `x` as `N` independent variables: element `i` carries a unit derivative in lane `i`.
pub fn seed<const N: usize>(x: &SVector<f64, N>) -> SVector<Dual<N>, N> {
    SVector::from_fn(|i, _| Dual::variable(x[i], i))
}

/// Value and Jacobian of `f` at `x`, from one evaluation with dual numbers.
///
/// ```
/// use fusekit::autodiff::jacobian;
/// use fusekit::Scalar;
/// use nalgebra::{SVector, Vector2};
///
/// let (y, j) = jacobian(&Vector2::new(2.0, 3.0), |x| SVector::<_, 1>::new(x[0] * x[1].sin()));
/// assert_eq!(y[0], 2.0 * 3.0f64.sin());
/// assert!((j[(0, 1)] - 2.0 * 3.0f64.cos()).abs() < 1e-15);
/// ```
pub fn jacobian<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    f: impl FnOnce(&SVector<Dual<N>, N>) -> SVector<Dual<N>, M>,
) -> (SVector<f64, M>, SMatrix<f64, M, N>) {
    let y = f(&seed(x));
    let value = y.map(|d| d.re);
    let jac = SMatrix::from_fn(|r, c| y[r].eps[c]);
    (value, jac)
}

/// Central-difference Jacobian of `f` at `x` (for tests and conformance checks).
///
/// The step for element `i` is `ε^{1/3}·max(1, |xᵢ|)`, which balances truncation and
/// round-off for central differences.
pub fn finite_difference<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    f: impl Fn(&SVector<f64, N>) -> SVector<f64, M>,
) -> SMatrix<f64, M, N> {
    let mut jac = SMatrix::<f64, M, N>::zeros();
    for i in 0..N {
        let h = f64::EPSILON.cbrt() * x[i].abs().max(1.0);
        let (mut xp, mut xm) = (*x, *x);
        xp[i] += h;
        xm[i] -= h;
        let col = (f(&xp) - f(&xm)) / (xp[i] - xm[i]);
        jac.set_column(i, &col);
    }
    jac
}

/// `F = ∂f/∂x` of a continuous process model at `(x, u, t)`.
pub fn state_jacobian<M, const N: usize, const U: usize>(
    model: &M,
    x: &SVector<f64, N>,
    u: &SVector<f64, U>,
    t: f64,
) -> SMatrix<f64, N, N>
where
    M: ProcessModel<N, U> + ?Sized,
{
    jacobian(x, |xd| model.derivative(xd, &lift(u), t)).1
}

/// `C = ∂f/∂u` of a continuous process model at `(x, u, t)`.
pub fn input_jacobian<M, const N: usize, const U: usize>(
    model: &M,
    x: &SVector<f64, N>,
    u: &SVector<f64, U>,
    t: f64,
) -> SMatrix<f64, N, U>
where
    M: ProcessModel<N, U> + ?Sized,
{
    jacobian(u, |ud| model.derivative(&lift(x), ud, t)).1
}

/// `H = ∂h/∂x` of a measurement model at `x`.
pub fn measurement_jacobian<H, const N: usize, const M: usize>(
    model: &H,
    x: &SVector<f64, N>,
) -> SMatrix<f64, M, N>
where
    H: MeasurementModel<N, M> + ?Sized,
{
    jacobian(x, |xd| model.measure(xd)).1
}
